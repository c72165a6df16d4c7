"""``reach-drake bench field``: field evaluation speed on the 16^4 grid.

Times one field on the n^4 grid (target <= 5 ms) and a batch of 1,000 fields (target
<= 10 s) with the separable grid path of :func:`reach_drake.field.evaluate_grid`, and
prints the numbers; ``--out`` also writes them as JSON.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=None, help="folder for results.json (optional)")
    p.add_argument("--n", type=int, default=16, help="grid points per joint (default: %(default)s)")
    p.add_argument("--batch", type=int, default=1000, help="fields in the batch (default: %(default)s)")
    p.add_argument("--repeats", type=int, default=20, help="repeats of the single-field timing")


def run(args) -> int:
    import time

    import numpy as np

    from ..field import evaluate_grid, occupancy_grid
    from ..population import generate

    if args.n < 2 or args.batch < 1 or args.repeats < 1:
        raise SystemExit(f"--n >= 2, --batch >= 1 and --repeats >= 1 required; got "
                         f"{args.n}, {args.batch}, {args.repeats}")
    pop = generate(args.batch, seed=0)
    one = pop.params[0]
    evaluate_grid(one, args.n)  # warm up
    t = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        evaluate_grid(one, args.n)
        t.append(time.perf_counter() - t0)
    single_ms = 1e3 * float(np.median(t))
    t0 = time.perf_counter()
    values = evaluate_grid(pop.params, args.n)
    batch_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    occupancy_grid(pop.params, args.n)
    batch_occ_s = time.perf_counter() - t0
    res = {"grid_points": int(args.n**4), "single_field_ms": single_ms, "batch": int(args.batch),
           "batch_values_s": batch_s, "batch_occupancy_s": batch_occ_s,
           "values_shape": list(values.shape)}
    print(f"one field on {args.n}^4 = {args.n**4} points: {single_ms:.2f} ms (median of {args.repeats}; target <= 5 ms)")
    print(f"{args.batch} fields on {args.n}^4: values {batch_s:.2f} s, occupancy {batch_occ_s:.2f} s (target <= 10 s)")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "results.json").write_text(json.dumps(res, indent=2) + "\n")
    return 0
