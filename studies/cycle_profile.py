"""Where a calibration cycle's time goes: the fast engine on the shipped bank, by cycle index.

    .venv/bin/python studies/cycle_profile.py [--references] [--threads 1] [--reps 3]

``bench speed``'s protocol on its shipped bank (10 sessions of 100 cycles, the same
participants and outcome draws): the mean time of a cycle (pick + update) by its index in
the session, the minimum over ``--reps`` repetitions, with the engine's kept rows (the
compact table summed by each sync) and alive rows; then, for the late cycles (40-100), the
mean time per cycle in the engine's main steps (timed by wrapping them, so nested steps are
also inside their callers: ``argmax`` includes ``_verify64`` and the others it calls). A
diagnosis; a minute or two.
"""

from __future__ import annotations

import argparse
import collections
import functools
import sys
import time

import numpy as np

PHASES = ((0, 10), (10, 20), (20, 40), (40, 70), (70, 100))
STEPS = ("sync", "argmax", "_verify64", "_verify32", "_fbar_bounds", "_rows_of", "_keys", "_tighten",
         "_settle_gate", "_append", "_rebuild", "_scan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--references", action="store_true", help="the shipped bank with the references")
    ap.add_argument("--threads", type=int, default=1, help="BLAS threads (default 1)")
    ap.add_argument("--reps", type=int, default=3, help="repetitions of the 1,000 cycles (default 3)")
    a = ap.parse_args(argv)
    if a.threads < 1 or a.reps < 1:
        ap.error(f"--threads and --reps must be >= 1; got {a.threads}, {a.reps}")

    from scipy.special import expit
    from threadpoolctl import threadpool_limits

    from reach_drake.belief import Belief, BeliefConfig, CandidatePool
    from reach_drake.studies import bench_speed as bs

    threadpool_limits(a.threads)
    seed = 0
    bank = bs.shipped_bank(4096, seed, references=a.references)
    truth = bs.ground_truth_fields(10, bank.configs, seed + 1, population=True, progress=False)
    cfg = BeliefConfig(blas_threads=1)
    belief = Belief(CandidatePool(bank.configs, bank.F), cfg)  # the policy tree: outside the timing
    engine = belief._engine
    print(f"{bank.source}: N = {engine.n}, M = {engine.m}, {a.threads} thread(s)")

    def sessions(on_cycle=None):
        rng = np.random.default_rng(seed + 2)  # bench speed's outcome draws
        t = np.zeros((10, 100))
        for s in range(10):
            belief.reset()
            for c in range(100):
                t0 = time.perf_counter()
                j = int(belief.select_queries(1)[0])
                y = int(rng.random() < expit(float(truth[s][j]) / cfg.gamma))
                belief.update(j, y)
                t[s, c] = time.perf_counter() - t0
                if on_cycle:
                    on_cycle(s, c)
        return t

    kept, alive = np.zeros((10, 100)), np.zeros((10, 100))

    def rows(s, c):
        kept[s, c] = engine.n if engine.rows is None else engine.rows.size
        alive[s, c] = engine.alive.size if engine.alive is not None else engine.n
    t = np.min([sessions(rows if r == 0 else None) for r in range(a.reps)], axis=0)
    print(f"{1000 / t.sum():.0f} cycles/s (the minimum over {a.reps} repetitions, cycle by cycle)")
    for lo, hi in PHASES:
        print(f"  cycles {lo:3d}-{hi:3d}: {1e3 * t[:, lo:hi].mean():.3f} ms, kept rows {kept[:, lo:hi].mean():.0f}, "
              f"alive {alive[:, lo:hi].mean():.0f}")

    spent = collections.defaultdict(float)
    late = [False]

    def timed(name, f):
        @functools.wraps(f)
        def g(*args, **kw):
            t0 = time.perf_counter()
            try:
                return f(*args, **kw)
            finally:
                if late[0]:
                    spent[name] += time.perf_counter() - t0
        return g
    for name in STEPS:
        if hasattr(engine, name):
            setattr(engine, name, timed(name, getattr(engine, name)))
    belief._updated = timed("likelihood update", belief._updated)

    def mark(s, c):
        late[0] = 40 <= c + 1 < 100  # the next cycle of this session is c + 1
    late[0] = False
    sessions(mark)
    print("late cycles (40-100), mean us per cycle in each step:")
    for name, v in sorted(spent.items(), key=lambda kv: -kv[1]):
        print(f"  {name:18s} {1e6 * v / 600:7.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
