"""Does refining the posterior's best members continuously beat the bank's vote on real arms?

    .venv/bin/python studies/refine_member.py [DATA_DIR] [--setting real] [--top 3] [--out OUT.json]

The references' bank is a sample of a 9-parameter family around each fitted arm
(``references.perturb``: four joint shifts, four stretches, one level shift). A finite
sample may miss the member that fits a person best, so this asks whether a continuous
search in that family, started at the posterior's best members, estimates a real arm
better than the belief's own estimate.

Protocol: ``bench active``'s real setting (every shared arm x 5 outcome seeds, the same
pool, common random numbers, leave-one-subject-out references at the default level) and
``calibrate``'s configuration (BALD, lapse 0.05, and since the miss-only lapse became the
real participants' default, its mode: ``refine_member_miss*.json``; the earlier
``refine_member.json`` / ``refine_member_misspecified.json`` used the coin lapse; the setup
is :class:`~reach_drake.studies.bench_active.CalibrateRealSessions`). After 10 and 20
queries, three estimates of the same session:

* ``vote``: the belief's estimate (posterior vote >= 1/2; equals ``bench active``'s
  ``calibrate`` value for value);
* ``map``: the bank's most probable member;
* ``refined``: for each of the ``--top`` most probable members, the draw z (9 standard
  normals, in units of the bank's spread: 6 deg, 0.1, 12 deg) of ``perturb_with`` applied
  to that member maximising the belief's tempered, lapsed log-likelihood of the session's
  outcomes plus log N(z; 0, I) (Powell's method from z = 0); the best of them.

Nothing here is tuned: the objective is the belief's own likelihood, the prior the bank's
own spread, the search settings fixed before the first run. About 7 minutes on one core
(most of it the Powell searches). ``--out`` is rewritten atomically after each user, with
``"complete": false`` until the last; ``--resume`` keeps the users a killed run with the
same arguments wrote there.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

COUNTS = (10, 20)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data_dir", nargs="?", type=Path, default=Path("../shared/data/learning_rom"))
    ap.add_argument("--setting", default="real", choices=("real", "real_misspecified"))
    ap.add_argument("--top", type=int, default=3, help="members refined (default 3)")
    ap.add_argument("--seeds", type=int, default=5, help="outcome seeds per arm (default 5)")
    ap.add_argument("--out", type=Path, default=None, help="also write the results to this JSON file")
    ap.add_argument("--resume", action="store_true",
                    help="keep the users a killed run with the same arguments wrote to --out")
    a = ap.parse_args(argv)
    if a.top < 1 or a.seeds < 1:
        ap.error(f"--top and --seeds must be >= 1; got {a.top}, {a.seeds}")
    from scipy.optimize import minimize
    from scipy.special import expit

    from reach_drake.belief import Belief, lapsed
    from reach_drake.field import FieldParams, evaluate, occupancy_grid
    from reach_drake.references import (DEFAULT_LEVEL_DEG, DEFAULT_PER_REFERENCE, DEFAULT_SHIFT_DEG,
                                        DEFAULT_STRETCH_SIGMA, perturb_with)
    from reach_drake.results import atomic_write_json, finish_json
    from reach_drake.studies import bench_active as ba, check_out_file, resumed_json

    cfg = ba.CalibrateRealSessions.belief_config()
    settings = {"data_dir": str(a.data_dir.resolve()), "setting": a.setting, "seeds": a.seeds, "top": a.top,
                "counts": list(COUNTS), "belief": vars(cfg)}
    prev = resumed_json(ap, a.out, a.resume, settings)  # before minutes of work
    check_out_file(ap, a.out)

    t0 = time.time()
    real = ba.CalibrateRealSessions(a.data_dir, a.setting, a.seeds)
    latent, users = real.latent, real.users
    spread = np.deg2rad([DEFAULT_SHIFT_DEG] * 4), DEFAULT_STRETCH_SIGMA, np.deg2rad(DEFAULT_LEVEL_DEG)  # the bank's

    def member(z, base):
        d, s, b = spread
        return perturb_with(base, (d * z[:4])[None], np.exp(s * z[4:8])[None], [[b * z[8]]])[0]

    def objective(z, base, x, y):
        p = lapsed(expit(evaluate(member(z, base), x) / cfg.gamma), cfg.lapse, cfg.lapse_mode)
        return -cfg.eta * float(np.where(y > 0, np.log(p), np.log1p(-p)).sum()) + 0.5 * float(z @ z)

    out = {"settings": settings, "setting": a.setting, "top": a.top, "belief": vars(cfg), "counts": list(COUNTS),
           "per_reference": DEFAULT_PER_REFERENCE, "level_deg": DEFAULT_LEVEL_DEG, "users": [],
           "command": " ".join(["studies/refine_member.py"] + (argv if argv is not None else sys.argv[1:])),
           "complete": False}
    curves = {"ours": {}, "map": {}, "refined": {}}  # "ours": the vote (bootstrap_ci's base name)
    pool_q = real.pool_q
    done = prev["users"] if prev else []
    for ui, (name, f_true, occ, env, subject) in enumerate(users):
        if ui < len(done):  # resumed: the killed run's row (its counts are JSON's string keys)
            if done[ui]["name"] != name:
                ap.error(f"--resume: {a.out} holds {done[ui]['name']!r} as user {ui}, not {name!r}")
            for k, key in (("ours", "vote"), ("map", "map"), ("refined", "refined")):
                curves[k][ui] = [done[ui][str(t)][key] for t in COUNTS]
            out["users"].append(done[ui])
            continue
        pool, bits, rp, prior = real.bank(subject)
        truth = ba.pack(occ)
        p_success, u = real.outcomes(ui)
        belief = Belief(pool, cfg, prior)
        hist, ys, row = [], [], {"name": name, "subject": subject}
        for t in range(1, max(COUNTS) + 1):
            j = int(belief.next_query()[0])
            y = int(u[j] < p_success[j])  # bench active's common random numbers
            belief.update(j, y)
            hist.append(j)
            ys.append(y)
            if t not in COUNTS:
                continue
            w = belief.weights
            top = np.argsort(-w)[:a.top]
            best = None
            for i in top:
                base = latent[int(i)] if i < len(latent) else rp[int(i) - len(latent)]
                r = minimize(objective, np.zeros(9), args=(base, pool_q[hist], np.array(ys, float)),
                             method="Powell", options={"maxiter": 3000, "xtol": 1e-3, "ftol": 1e-4})
                if best is None or r.fun < best[0]:
                    best = (float(r.fun), member(r.x, base), r.x)
            refined = ba.pack(occupancy_grid(FieldParams.stack([best[1]])))
            row[t] = {"vote": ba.iou_of(ba.posterior_vote(w, bits, 16**4) >= 0.5, truth),
                      "map": float(ba.iou_packed(bits[top[0]][None], truth)[0]),
                      "refined": float(ba.iou_packed(refined, truth)[0]),
                      "refined_z": np.round(best[2], 3).tolist()}
        for k, key in (("ours", "vote"), ("map", "map"), ("refined", "refined")):
            curves[k][ui] = [row[t][key] for t in COUNTS]
        out["users"].append(row)
        print(f"{name}: " + " | ".join(f"@{t} vote {row[t]['vote']:.3f} map {row[t]['map']:.3f} "
                                       f"refined {row[t]['refined']:.3f}" for t in COUNTS), flush=True)
        if a.out is not None:
            atomic_write_json(a.out, out)
    ci, diff = ba.bootstrap_ci(curves, [u[4] for u in users], real.seed)
    out["mean"] = {("vote" if k == "ours" else k): [float(np.mean([c[i] for c in v.values()])) for i in range(len(COUNTS))]
                   for k, v in curves.items()}
    out["ci95"] = {("vote" if k == "ours" else k): v for k, v in ci.items()}
    out["ci95_diff_vs_vote"] = diff
    for k, v in out["mean"].items():
        print(f"{k:8s} " + " ".join(f"@{t} {m:.3f} [{lo:.3f}, {hi:.3f}]"
                                    for t, m, (lo, hi) in zip(COUNTS, v, out["ci95"][k])))
    for k, v in diff.items():
        print(f"{k} - vote: " + " ".join(f"@{t} [{lo:+.3f}, {hi:+.3f}]" for t, (lo, hi) in zip(COUNTS, v)))
    finish_json(a.out, out, t0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
