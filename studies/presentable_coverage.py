"""Share of each real arm's envelope that the Diagram's candidate pool can present.

The Diagram's candidates are the 8^4 grid cells whose hand position the Panda can
present (``pool`` in diagrams/calibration.yaml: within ``max_reach`` of the Panda's
shoulder -- its joint-2 centre, 0.333 m above the base -- and ``min_target_height``
above the table). This script measures, for every learning-rom arm in DATA_DIR, how many
of the arm's envelope cells (one-class SVM, ``reach_drake.envelopes.fit_envelope``) are
presentable, and why the others are not (below the table top / out of the Panda's
reach), for the default base pose and a few alternatives along the table; and the same
shares for the pool the Diagram uses (``pool.clear_path``: the straight path from the
band's rest posture keeps the arm's geometry 1 cm clear of the table top,
``reach_drake.body.path_clear_of_table``), keys ending in " + clear path".

    .venv/bin/python studies/presentable_coverage.py [DATA_DIR] [--out OUT.json]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from reach_drake.envelopes import DEFAULT_DATA_DIR, fit_envelope, load_learning_rom_dir
from reach_drake.body import path_clear_of_table
from reach_drake.results import atomic_write_json
from reach_drake.scenario import presentable_mask
from reach_drake.space import SPACE
from reach_drake.systems.human import TABLE_TOP_Z, hand_positions_np
from reach_drake.systems.panda import panda_shoulder_position

BASES = {  # base position on the table [m]; the default is systems/panda.py's
    "default (1.10, -0.20)": (1.10, -0.20),
    "closer (0.90, -0.20)": (0.90, -0.20),
    "closer, lateral (0.90, -0.45)": (0.90, -0.45),
    "near (0.75, -0.35)": (0.75, -0.35),
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data_dir", nargs="?", type=Path, default=DEFAULT_DATA_DIR)
    ap.add_argument("--grid-n", type=int, default=8)
    ap.add_argument("--max-reach", type=float, default=0.93)
    ap.add_argument("--min-height", type=float, default=0.02)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    q = SPACE.grid(a.grid_n)
    p = hand_positions_np(q)
    above = p[:, 2] >= TABLE_TOP_Z + a.min_height
    out = {"grid_n": a.grid_n, "max_reach": a.max_reach, "min_height": a.min_height,
           "cells": int(len(q)), "above_table": int(above.sum()), "arms": {}}
    masks = {}
    for name, (x, y) in BASES.items():
        sh = panda_shoulder_position((x, y, TABLE_TOP_Z))
        masks[name] = presentable_mask(p, p_WShoulder=sh, max_reach=a.max_reach, min_height=a.min_height)
        out.setdefault("presentable", {})[name] = int(masks[name].sum())
    clear = path_clear_of_table(q)
    for name in list(masks):
        masks[f"{name} + clear path"] = masks[name] & clear
        out["presentable"][f"{name} + clear path"] = int(masks[f"{name} + clear path"].sum())
    print(f"{len(q)} cells; above the table: {above.sum()}; presentable: "
          + ", ".join(f"{k}: {v}" for k, v in out["presentable"].items()))
    for rec in load_learning_rom_dir(a.data_dir):
        env = fit_envelope(rec.q, name=rec.name)
        inside = env.decision(q) >= 0
        row = {"envelope_cells": int(inside.sum()),
               "below_table": float((inside & ~above).sum() / max(inside.sum(), 1))}
        for name, m in masks.items():
            row[name] = float((inside & m).sum() / max(inside.sum(), 1))
        out["arms"][rec.name] = row
        print(f"{rec.name}: {inside.sum()} cells; below the table {row['below_table']:.2f}; presentable "
              + ", ".join(f"{k} {row[k]:.2f}" for k in masks))
    if a.out:
        atomic_write_json(a.out, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
