"""Does moving the references' whole boundary express the real arms better?

    .venv/bin/python studies/level_shift_oracle.py [DATA_DIR] [--out OUT.json [--resume]]

Leave one subject out as ``bench active`` does, the best IoU any single member of the
reference bank reaches with each real arm (the bank's oracle; the shipped spread of
``reference_bank``, 500 members per reference, seed 0):

* ``fixed``: every member's field plus one constant b (rad), for b in :data:`SHIFTS` --
  the whole boundary b further out (b < 0: in); the diagnosis that motivated
  ``references.perturb``'s ``level_deg``;
* ``random``: banks drawn with ``level_deg`` = 0 (the bank before it) and
  ``references.DEFAULT_LEVEL_DEG`` (each copy its own b ~ N(0, level_deg)).

About 2.5 minutes; a diagnosis, nothing is fitted or shipped. ``--out`` is rewritten
atomically after each arm, with ``"complete": false`` until the last; ``--resume`` keeps the
arms a killed run with the same data and settings (its ``"settings"``) already wrote.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

#: constant boundary shifts [rad] of the diagnosis, fixed before it ran
SHIFTS = (-0.3, -0.2, -0.1, -0.05, 0.0, 0.05, 0.1, 0.2)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data_dir", nargs="?", type=Path, default=Path("../shared/data/learning_rom"))
    ap.add_argument("--out", type=Path, default=None, help="also write the results to this JSON file")
    ap.add_argument("--resume", action="store_true", help="keep the arms already in --out (same data and settings)")
    a = ap.parse_args(argv)

    from reach_drake.envelopes import fit_envelope, load_learning_rom_dir
    from reach_drake.field import evaluate_grid, occupancy_grid
    from reach_drake.references import (DEFAULT_LEVEL_DEG, DEFAULT_PER_REFERENCE, load_references,
                                        own_subjects_in_folder, reference_bank)
    from reach_drake.results import atomic_write_json, finish_json
    from reach_drake.studies import resumed_json
    from reach_drake.studies.bench_active import iou_packed, pack

    t0 = time.time()
    recs = load_learning_rom_dir(a.data_dir)
    refs = load_references(None)
    levels = sorted({0.0, float(DEFAULT_LEVEL_DEG)})
    out = {"shifts_rad": list(SHIFTS), "levels_deg": levels, "per_reference": DEFAULT_PER_REFERENCE,
           "arms": {}, "command": " ".join(["studies/level_shift_oracle.py"] + (argv or sys.argv[1:])),
           "complete": False}
    out["settings"] = {"data": sorted(r.name for r in recs), "shifts_rad": out["shifts_rad"],
                       "levels_deg": levels, "per_reference": DEFAULT_PER_REFERENCE}
    previous = resumed_json(ap, a.out, a.resume, out["settings"])
    if previous is not None:
        out["arms"] = previous.get("arms", {})
        print(f"resuming: {len(out['arms'])} of {len(recs)} arms already in {a.out}", flush=True)
    for r in recs:
        if r.name in out["arms"]:
            continue
        truth = pack(fit_envelope(r.q, name=r.name).occupancy(16)[None])[0]
        left_out = own_subjects_in_folder(refs, recs, r.subject)
        row = {"fixed": {}, "random": {}}
        for lv in levels:  # 0 first: its fields also give the fixed shifts
            params, _ = reference_bank(refs, DEFAULT_PER_REFERENCE, seed=0, exclude_subjects=left_out, level_deg=lv)
            if lv == 0.0:
                f = evaluate_grid(params, 16)
                for b in SHIFTS:
                    row["fixed"][f"{b:g}"] = float(iou_packed(pack(f + b >= 0), truth).max())
                del f
                row["random"]["0"] = row["fixed"]["0"]  # the same bank, unshifted
            else:
                row["random"][f"{lv:g}"] = float(iou_packed(pack(occupancy_grid(params, 16)), truth).max())
        out["arms"][r.name] = row
        if a.out is not None:
            atomic_write_json(a.out, out)
        print(f"{r.name}: fixed " + " ".join(f"{k}:{v:.3f}" for k, v in row["fixed"].items())
              + " | random " + " ".join(f"{k} deg:{v:.3f}" for k, v in row["random"].items()), flush=True)
    arms = out["arms"].values()
    out["mean"] = {"fixed": {k: float(np.mean([x["fixed"][k] for x in arms])) for k in next(iter(arms))["fixed"]},
                   "best_fixed_per_arm": float(np.mean([max(x["fixed"].values()) for x in arms])),
                   "random": {k: float(np.mean([x["random"][k] for x in arms])) for k in next(iter(arms))["random"]}}
    print("mean: fixed " + " ".join(f"{k}:{v:.3f}" for k, v in out["mean"]["fixed"].items())
          + f" | best fixed per arm {out['mean']['best_fixed_per_arm']:.3f} | random "
          + " ".join(f"{k} deg:{v:.3f}" for k, v in out["mean"]["random"].items()))
    finish_json(a.out, out, t0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
