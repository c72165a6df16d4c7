"""Would wider perturbations of the reference users express the real arms better?

    .venv/bin/python studies/reference_spread.py [DATA_DIR] [--members 1000] [--out OUT.json [--resume]]

The reference bank (``reach_drake.references.reference_bank``) perturbs each reference
fit by a per-joint shift N(0, 6 deg) and stretch exp(N(0, 0.1)). This measures, leave one
subject out as ``bench active`` does (a real arm's own subject is never among its
references), the best IoU any single member reaches with each real arm -- the bank's
oracle -- for the shipped spread and three wider ones, fixed before the run, with banks
of ``reach_drake.references.DEFAULT_PER_REFERENCE`` and of ``--members`` members per
reference (``reference_bank`` itself: the fit and its non-empty, one-piece
perturbations; no whole-boundary level shift, ``level_deg = 0``, the bank when this
ran; ``studies/level_shift_oracle.py`` measures that one). A diagnosis; nothing is fitted or shipped. ``--out`` is rewritten
atomically after each spread (``"complete": false`` until the last); ``--resume`` keeps
the spreads a killed run of the same data, members and seed (its ``"settings"``) already
wrote (``reach_drake.results.resume_json``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

#: (shift [deg], stretch sigma), the shipped one first.
SPREADS = ((6.0, 0.1), (12.0, 0.2), (20.0, 0.3), (30.0, 0.4))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data_dir", nargs="?", type=Path, default=Path("../shared/data/learning_rom"))
    ap.add_argument("--members", type=int, default=1000, help="perturbations per reference (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="also write the rows to this JSON file")
    ap.add_argument("--resume", action="store_true", help="keep the spreads already in --out (same data, members, seed)")
    a = ap.parse_args(argv)
    from reach_drake.references import DEFAULT_PER_REFERENCE

    if a.members < DEFAULT_PER_REFERENCE:
        ap.error(f"--members must be >= {DEFAULT_PER_REFERENCE}; got {a.members}")

    from reach_drake.envelopes import fit_envelope, load_learning_rom_dir
    from reach_drake.field import occupancy_grid
    from reach_drake.references import load_references, own_subjects_in_folder, reference_bank
    from reach_drake.results import atomic_write_json
    from reach_drake.studies import resumed_json
    from reach_drake.studies.bench_active import iou_packed, pack

    t0 = time.time()
    recs = load_learning_rom_dir(a.data_dir)
    refs = load_references()
    data = sorted(r.name for r in recs)
    settings = {"members": a.members, "seed": a.seed, "data": data}
    previous = resumed_json(ap, a.out, a.resume, settings)
    rows = []
    if previous is not None:
        rows = [r for r in previous.get("rows", []) if (r["shift_deg"], r["stretch_sigma"]) in SPREADS]
        print(f"resuming: {len(rows)} of {len(SPREADS)} spreads already in {a.out}", flush=True)
    done = {(r["shift_deg"], r["stretch_sigma"]) for r in rows}
    if len(done) < len(SPREADS):
        truths = {r.name: pack(fit_envelope(r.q, name=r.name).occupancy(16)[None])[0] for r in recs}
    for shift, stretch in SPREADS:
        if (shift, stretch) in done:
            continue
        per_arm = {r.name: {} for r in recs}
        for subject in sorted({r.subject for r in recs}):
            for col, n in (("500", DEFAULT_PER_REFERENCE), ("all", a.members)):
                params, _ = reference_bank(refs, n, seed=a.seed,
                                           exclude_subjects=own_subjects_in_folder(refs, recs, subject),
                                           shift_deg=shift, stretch_sigma=stretch,
                                           level_deg=0.0)  # shift and stretch only (as committed)
                bits = pack(occupancy_grid(params, 16))
                for r in recs:
                    if r.subject == subject:
                        per_arm[r.name][col] = float(iou_packed(bits, truths[r.name]).max())
        row = {"shift_deg": shift, "stretch_sigma": stretch, "per_arm": per_arm,
               "oracle_500": float(np.mean([v["500"] for v in per_arm.values()])),
               "oracle_all": float(np.mean([v["all"] for v in per_arm.values()]))}
        rows.append(row)
        print(f"shift {shift:4.0f} deg, stretch {stretch:.1f}: mean oracle {row['oracle_500']:.3f} "
              f"({DEFAULT_PER_REFERENCE} per reference), {row['oracle_all']:.3f} ({a.members}); per arm "
              + ", ".join(f"{k.split('_')[1]}_{k.split('_')[2]} {v['all']:.3f}" for k, v in per_arm.items()),
              flush=True)
        if a.out:
            atomic_write_json(a.out, {"rows": rows, "settings": settings, **settings,
                                      "complete": len(rows) == len(SPREADS),
                                      "wall_s": time.time() - t0})
    return 0


if __name__ == "__main__":
    sys.exit(main())
