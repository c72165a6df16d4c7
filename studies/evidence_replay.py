"""Why does model averaging by evidence fail? The bank's and the GP's prequential evidence.

    .venv/bin/python studies/evidence_replay.py [DATA_DIR] [--users 8] [--queries 20] [--out OUT.json [--resume]]

Replays ``bench active``'s ``ours`` sessions (latent bank only, the same users, seeds and
common-random-number outcomes) for ``--users`` users of the in-distribution and the real
setting, and prints for each user the two log evidences of
``reach_drake.model_choice`` after ``--queries`` queries, their mean per query over the
second half of the session, the bank's posterior probability P(bank | D), and the two
mean leave-one-out log scores (``bank_loo``, ``gp_loo``: each outcome forecast from all
the others, the comparison ``ours_hybrid`` makes before handing over). A
diagnosis of the ``ours_bma`` result (README, "Letting the outcomes choose between the
bank and a GP"); nothing is fitted or shipped. About a minute; ``--out`` is rewritten
atomically after every user (``"complete": false`` until the last); ``--resume`` keeps the
users a killed run with the same data and settings (its ``"settings"``) already wrote.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data_dir", nargs="?", type=Path, default=Path("../shared/data/learning_rom"))
    ap.add_argument("--users", type=int, default=8, help="users per setting (default: %(default)s)")
    ap.add_argument("--queries", type=int, default=20, help="queries per session (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="also write the rows to this JSON file")
    ap.add_argument("--resume", action="store_true", help="keep the users already in --out (same data and settings)")
    a = ap.parse_args(argv)
    if a.users < 1 or a.queries < 2:
        ap.error(f"--users must be >= 1 and --queries >= 2; got {a.users} and {a.queries}")

    from threadpoolctl import threadpool_limits

    from reach_drake.belief import Belief, BeliefConfig, CandidatePool
    from reach_drake.envelopes import fit_envelope, load_learning_rom_dir
    from reach_drake.latent import load_model
    from reach_drake.model_choice import (bank_log_predictive, bank_loo_log_predictive, bank_probability,
                                          gp_log_predictive, gp_loo_log_predictive)
    from reach_drake.results import atomic_write_json
    from reach_drake.studies import bench_active as ba
    from reach_drake.studies import resumed_json

    threadpool_limits(1)
    t0 = time.time()
    recs = load_learning_rom_dir(a.data_dir)
    settings = {"data": sorted(r.name for r in recs), "users": a.users, "queries": a.queries, "seed": a.seed}
    previous = resumed_json(ap, a.out, a.resume, settings)
    rows = [] if previous is None else list(previous.get("rows", []))
    if previous is not None:
        print(f"resuming: {len(rows)} of {2 * a.users} users already in {a.out}", flush=True)
    done = {(r["setting"], r["user"]) for r in rows}
    if len(done) >= 2 * a.users:
        return 0  # every user is in the file already
    real_envs = [fit_envelope(r.q, name=r.name) for r in recs]
    real_subject = {r.name: r.subject for r in recs}
    model = load_model(None)
    pool_q = CandidatePool.sample_configs(4096, seed=a.seed)  # bench active's pool
    pool = CandidatePool(pool_q, model.field_values(pool_q))
    cfg = BeliefConfig()
    belief = Belief(pool, cfg)
    half = a.queries // 2
    for setting in ("in_distribution", "real"):
        users = ba._users(setting, a.users, a.seed, real_envs, real_subject)
        for ui in range(a.users):
            if (setting, ui) in done:
                continue
            name, f_true, _, env, _ = users[ui]
            member = env.decision(pool_q) >= 0 if env is not None else None
            p = ba.success_probability(setting, np.asarray(f_true(pool_q), float), member, cfg.gamma)
            u = ba.outcome_uniforms(a.seed, setting, ui, pool.size)
            belief.reset()
            for _ in range(a.queries):
                j = int(belief.next_query()[0])
                belief.update(j, int(u[j] < p[j]))
            lb = bank_log_predictive(belief)
            idx = [ob.index for ob in belief.history]
            ys = [ob.y for ob in belief.history]
            lg = gp_log_predictive(pool.normalized[idx], ys)
            row = {"setting": setting, "user": ui, "name": name, "bank_log_evidence": float(lb.sum()),
                   "gp_log_evidence": float(lg.sum()), "bank_per_query_late": float(lb[half:].mean()),
                   "gp_per_query_late": float(lg[half:].mean()),
                   "p_bank": bank_probability(lb.sum(), lg.sum()),
                   "bank_loo": float(bank_loo_log_predictive(belief).mean()),
                   "gp_loo": float(gp_loo_log_predictive(pool.normalized[idx], ys).mean())}
            rows.append(row)
            print(f"{setting:16s} {name:36s} bank {row['bank_log_evidence']:7.2f}  GP {row['gp_log_evidence']:7.2f}"
                  f"  per query {half + 1}-{a.queries}: bank {row['bank_per_query_late']:.3f} GP "
                  f"{row['gp_per_query_late']:.3f}  P(bank | D) {row['p_bank']:.3f}  leave-one-out: bank "
                  f"{row['bank_loo']:.3f} GP {row['gp_loo']:.3f}", flush=True)
            if a.out:  # rewritten after every user; "complete" only after the last
                atomic_write_json(a.out, {"rows": rows, "settings": settings, **settings,
                                          "complete": len(rows) == 2 * a.users, "wall_s": time.time() - t0})
    print(f"log(1/2) x {a.queries} = {a.queries * math.log(0.5):.2f}; {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
