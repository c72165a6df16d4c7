"""The sweep that fixed ``bench active``'s gp_classifier kernel (GP_FIXED), on generated
TRAINING users only (population seed 0, the training population's; no test or real user).

    .venv/bin/python studies/gp_sweep.py      # prints mean IoU at 20 and 40 queries per kernel

6 users, the benchmark's 4,096-candidate pool (seed 0), min distance 0.1, outcomes
u < sigmoid(f / 0.05) with u drawn per (user, candidate) from a seed of its own. ``None`` is
the kernel fitted by marginal likelihood within GP_LENGTH_BOUNDS / GP_AMPLITUDE_BOUNDS.
Rule: the best mean of IoU@20 and IoU@40, ties broken by IoU@40.
"""

import time

import numpy as np

from reach_drake.belief import CandidatePool
from reach_drake.field import evaluate, occupancy_grid
from reach_drake.population import generate
from reach_drake.space import SPACE
from reach_drake.studies import bench_active as ba

CONFIGS = [None] + [(v, l) for v in (1.0, 10.0) for l in (0.1, 0.2, 0.35)] + [
    (10.0, 0.25), (100.0, 0.2), (100.0, 0.35), (10.0, 0.5)]


def main():
    pool_q = CandidatePool.sample_configs(4096, seed=0)
    pool = CandidatePool(pool_q, np.zeros((1, 4096), np.float32))
    nb = pool.neighbors(0.1)
    grid = SPACE.normalize(SPACE.grid(16))
    pop = generate(6, seed=0)
    occ = occupancy_grid(pop.params)
    for c in CONFIGS:
        t = time.time()
        cur = []
        for i in range(6):
            p = ba.success_probability("in_distribution", evaluate(pop.params[i], pool_q), None, 0.05)
            u = np.random.default_rng([99, i]).random(4096)
            cur.append(ba.gp_session(pool.normalized, p, u, nb, [20, 40], grid, ba.pack(occ[i]), fixed=c)[0])
        m = np.mean(cur, axis=0)
        print(f"(variance, length) {c}: IoU@20 {m[0]:.3f}, IoU@40 {m[1]:.3f}  ({time.time() - t:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
