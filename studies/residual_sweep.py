"""The sweep that fixed the residual GP's hyper-parameters (reach_drake.residual.DEFAULT_RESIDUAL),
on GENERATED users only (no real recording is read).

    .venv/bin/python studies/residual_sweep.py [--users 12] [--out studies/results/residual_sweep.json]

Users: ``--users`` in-distribution and ``--users`` out-of-distribution generated users from
population seeds of their own (2,000,003 and 2,000,010: neither the training population's
nor bench active's test users). Each gets one ``ours`` session (the shipped model's
10,000-member bank, bench active's 4,096-candidate pool and belief, 100 queries, outcomes
u < sigmoid(f / gamma) with u per (user, candidate) from a seed of its own); the residual
estimate does not change the queries, so every configuration is scored on the same
sessions. Rule, fixed before the sweep ran: the configuration with the best mean IoU over
both settings at 20 and 100 queries; the belief's own estimate (no residual) is printed
beside it.
"""

import argparse
import itertools
import json
import time
from pathlib import Path

import numpy as np

from reach_drake.belief import Belief, BeliefConfig, CandidatePool
from reach_drake.field import evaluate, occupancy_grid
from reach_drake.latent import load_model
from reach_drake.population import generate, generate_ood
from reach_drake.residual import ResidualConfig, corrected_occupancy, vote_at
from reach_drake.space import SPACE
from reach_drake.studies import bench_active as ba

VARIANCES = (1.0, 4.0, 16.0)
LENGTHS = (0.1, 0.2, 0.35)
CLIPS = (2.0, 3.0, 5.0)
COUNTS = (10, 20, 50, 100)
SEEDS = {"in_distribution": 2_000_003, "out_of_distribution": 2_000_010}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--users", type=int, default=12, help="users per setting (default 12)")
    ap.add_argument("--out", type=Path, default=None, help="write the table as JSON here")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    t0 = time.time()
    model = load_model(None)
    pool_q = CandidatePool.sample_configs(4096, seed=0)
    pool = CandidatePool(pool_q, model.field_values(pool_q))
    bits = ba.pack(occupancy_grid(model.decode()))
    grid = SPACE.normalize(SPACE.grid(16))
    cfg = BeliefConfig()
    belief = Belief(pool, cfg)
    print(f"bank ready in {time.time() - t0:.0f} s", flush=True)
    sessions = []  # (setting, truth bits, {count: (vote, idx, ys)})
    for setting, seed in SEEDS.items():
        pop = (generate if setting == "in_distribution" else generate_ood)(args.users, seed=seed)
        occ = occupancy_grid(pop.params)
        for i in range(args.users):
            p = ba.success_probability(setting, evaluate(pop.params[i], pool_q), None, cfg.gamma)
            u = np.random.default_rng([77, seed, i]).random(4096)
            belief.reset()
            snaps = {}
            for t in range(1, max(COUNTS) + 1):
                j = belief.next_query()[0]
                belief.update(int(j), int(u[j] < p[j]))
                if t in COUNTS:
                    idx = np.array([ob.index for ob in belief.history])
                    ys = np.array([ob.y for ob in belief.history], float)
                    snaps[t] = (ba.posterior_vote(belief.weights, bits, 16**4), idx, ys,
                                vote_at(belief.weights, pool.F, idx))
            sessions.append((setting, ba.pack(occ[i]), snaps))
        print(f"{setting}: {args.users} sessions ({time.time() - t0:.0f} s)", flush=True)

    def score(config):
        out = {s: {c: [] for c in COUNTS} for s in SEEDS}
        for setting, truth, snaps in sessions:
            for c, (vote, idx, ys, qvote) in snaps.items():
                occ = (vote >= 0.5) if config is None else corrected_occupancy(
                    vote, grid, pool.normalized[idx], qvote, ys, config)
                out[setting][c].append(float(ba.iou_packed(ba.pack(occ)[None], truth)[0]))
        return {s: {c: float(np.mean(v)) for c, v in d.items()} for s, d in out.items()}

    table = [{"config": None, "iou": score(None)}]
    for v, l, m in itertools.product(VARIANCES, LENGTHS, CLIPS):
        table.append({"config": {"variance": v, "length": l, "mean_clip": m},
                      "iou": score(ResidualConfig(v, l, m))})
    for row in table:
        row["rule"] = float(np.mean([row["iou"][s][c] for s in SEEDS for c in (20, 100)]))
        name = "belief only" if row["config"] is None else "s2 {variance:>4} l {length:>4} clip {mean_clip}".format(**row["config"])
        cols = "  ".join(f"{s[:3]} " + "/".join(f"{row['iou'][s][c]:.3f}" for c in COUNTS) for s in SEEDS)
        print(f"{name:28s} {cols}  rule {row['rule']:.3f}", flush=True)
    best = max(table[1:], key=lambda r: r["rule"])
    print(f"best by the rule (mean IoU of both settings at 20 and 100): {best['config']} "
          f"{best['rule']:.3f} vs belief only {table[0]['rule']:.3f}; {time.time() - t0:.0f} s")
    if args.out:
        args.out.write_text(json.dumps({"counts": COUNTS, "users": args.users, "seeds": SEEDS,
                                        "table": table, "best": best}, indent=1))


if __name__ == "__main__":
    main()
