"""Where does the lapse cost early queries on the real arms: in the picks or in the estimate?

    .venv/bin/python studies/lapse_split.py [DATA_DIR] [--setting real] [--seeds 5] [--out OUT.json]

``calibrate``'s real-participant belief (BALD, lapse 0.05, miss) is worse than the same
belief without the lapse at 5 and 10 queries and better from 20 on (bench active's real
setting). Two beliefs can run side by side on one session: one chooses the queries, the
other only reads the same outcomes and gives the estimate. Crossing the lapse of the
chooser with the lapse of the estimator (none / ``calibrate``'s) separates the two
effects: ``pick X, estimate Y`` asks BALD under lapse X for each query and reads the
estimate (posterior vote >= 1/2) off a belief under lapse Y updated with the same
outcomes. The diagonal entries are bench active's ``bald_references`` (no lapse) and
``calibrate`` (both value for value).

Protocol: bench active's real setting (every shared arm x ``--seeds`` outcome seeds, the
same pool, common random numbers, leave-one-subject-out references at the default
level). A diagnosis, nothing fitted; about 14 minutes on one core. ``--out`` is rewritten
atomically after each user with ``"complete": false`` until the last; ``--resume`` keeps
the users a killed run with the same arguments wrote there.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

COUNTS = (5, 10, 15, 20, 30)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data_dir", nargs="?", type=Path, default=Path("../shared/data/learning_rom"))
    ap.add_argument("--setting", default="real", choices=("real", "real_misspecified"))
    ap.add_argument("--seeds", type=int, default=5, help="outcome seeds per arm (default 5)")
    ap.add_argument("--out", type=Path, default=None, help="also write the results to this JSON file")
    ap.add_argument("--resume", action="store_true",
                    help="keep the users a killed run with the same arguments wrote to --out")
    a = ap.parse_args(argv)
    if a.seeds < 1:
        ap.error(f"--seeds must be >= 1; got {a.seeds}")
    from reach_drake.belief import Belief
    from reach_drake.results import atomic_write_json, finish_json
    from reach_drake.studies import bench_active as ba, check_out_file, resumed_json

    lapsed_cfg = ba.CalibrateRealSessions.belief_config()
    configs = {"none": replace(lapsed_cfg, lapse=0.0), "calibrate": lapsed_cfg}
    settings = {"data_dir": str(a.data_dir.resolve()), "setting": a.setting, "seeds": a.seeds,
                "counts": list(COUNTS), "belief": {k: vars(v) for k, v in configs.items()}}
    prev = resumed_json(ap, a.out, a.resume, settings)  # before minutes of work
    check_out_file(ap, a.out)

    t0 = time.time()
    real = ba.CalibrateRealSessions(a.data_dir, a.setting, a.seeds)
    users = real.users
    combos = [(p, e) for p in configs for e in configs]
    label = {c: f"pick {c[0]}, estimate {c[1]}" for c in combos}

    out = {"settings": settings, "setting": a.setting, "belief": settings["belief"], "counts": list(COUNTS),
           "users": [], "command": " ".join(["studies/lapse_split.py"] + (argv if argv is not None else sys.argv[1:])),
           "complete": False}
    curves = {label[c]: {} for c in combos}
    done = prev["users"] if prev else []
    for ui, (name, f_true, occ, env, subject) in enumerate(users):
        if ui < len(done):  # resumed: the killed run's row
            if done[ui]["name"] != name:
                ap.error(f"--resume: {a.out} holds {done[ui]['name']!r} as user {ui}, not {name!r}")
            for c in combos:
                curves[label[c]][ui] = done[ui][label[c]]
            out["users"].append(done[ui])
            continue
        pool, bits, _, prior = real.bank(subject)
        truth = ba.pack(occ)
        p_success, u = real.outcomes(ui)
        row = {"name": name, "subject": subject}
        for pick in configs:
            beliefs = {e: Belief(pool, configs[e], prior) for e in configs}
            for t in range(1, max(COUNTS) + 1):
                j = int(beliefs[pick].next_query()[0])
                y = int(u[j] < p_success[j])  # bench active's common random numbers
                for b in beliefs.values():
                    b.update(j, y)
                if t in COUNTS:
                    for e, b in beliefs.items():
                        row.setdefault(label[(pick, e)], []).append(
                            ba.iou_of(ba.posterior_vote(b.weights, bits, 16**4) >= 0.5, truth))
        for c in combos:
            curves[label[c]][ui] = row[label[c]]
        out["users"].append(row)
        print(f"{name}: " + " | ".join(f"{label[c]} @10 {row[label[c]][1]:.3f} @20 {row[label[c]][3]:.3f}"
                                       for c in combos), flush=True)
        if a.out is not None:
            atomic_write_json(a.out, out)
    base = label[("calibrate", "calibrate")]
    named = {("ours" if k == base else k): v for k, v in curves.items()}  # bootstrap_ci pairs against "ours"
    ci, diff = ba.bootstrap_ci(named, [u[4] for u in users], real.seed)
    out["mean"] = {k: [float(np.mean([c[i] for c in v.values()])) for i in range(len(COUNTS))] for k, v in curves.items()}
    out["ci95"] = {(base if k == "ours" else k): v for k, v in ci.items()}
    out["ci95_diff_vs_calibrate"] = diff
    print("mean IoU [95% CI, subjects resampled] at " + ", ".join(map(str, COUNTS)) + " queries:")
    for k, v in out["mean"].items():
        print(f"  {k:34s} " + " ".join(f"{m:.3f} [{lo:.3f}, {hi:.3f}]" for m, (lo, hi) in zip(v, out["ci95"][k])))
    for k, v in diff.items():
        print(f"  {k} - calibrate: " + " ".join(f"[{lo:+.3f}, {hi:+.3f}]" for lo, hi in v))
    finish_json(a.out, out, t0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
