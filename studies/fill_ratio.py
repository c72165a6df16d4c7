"""Fill ratio (envelope volume / its own bounding box, 16^4 grid) of generated users vs
real arms: how box-like the synthetic population is.

    .venv/bin/python studies/fill_ratio.py [DATA_DIR] [--users 1000] [--out OUT.json]

Prints and writes percentiles of ``reach_drake.population.fill_ratio`` for in-distribution
and out-of-distribution users with and without the coupled limits, and the value of every
learning-rom arm in DATA_DIR (one-class SVM envelope, ``envelopes.fit_envelope``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from reach_drake.envelopes import DEFAULT_DATA_DIR, fit_envelope, load_learning_rom_dir
from reach_drake.field import occupancy_grid
from reach_drake.population import GeneratorConfig, fill_ratio, generate, generate_ood
from reach_drake.results import atomic_write_json
from reach_drake.space import SPACE

PCT = (5, 25, 50, 75, 95)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data_dir", nargs="?", type=Path, default=DEFAULT_DATA_DIR)
    ap.add_argument("--users", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    out = {"percentiles": list(PCT), "generated": {}, "real": {}}
    for name, make, cfg in [
        ("in_distribution", generate, GeneratorConfig()),
        ("in_distribution_box_only", generate, GeneratorConfig(coupled_limits=False)),
        ("out_of_distribution", generate_ood, GeneratorConfig(primitive_gain=1.5)),
        ("out_of_distribution_box_only", generate_ood, GeneratorConfig(primitive_gain=1.5, coupled_limits=False)),
    ]:
        fr = fill_ratio(occupancy_grid(make(a.users, seed=a.seed, config=cfg).params))
        out["generated"][name] = np.percentile(fr, PCT).round(3).tolist()
        print(f"{name}: fill ratio percentiles {PCT}: {out['generated'][name]}", flush=True)
    if a.data_dir.is_dir():
        q = SPACE.grid(16)
        for rec in load_learning_rom_dir(a.data_dir):
            occ = fit_envelope(rec.q, name=rec.name).decision(q) >= 0
            out["real"][rec.name] = round(float(fill_ratio(occ)), 3)
            print(f"{rec.name}: {out['real'][rec.name]}", flush=True)
    if a.out:
        atomic_write_json(a.out, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
