"""``reach-drake bench field``: field evaluation speed on the 16^4 grid.

Times one field on the n^4 grid (target <= 5 ms) and a batch of 1,000 fields (target
<= 10 s) with the separable grid path of :func:`reach_drake.field.evaluate_grid`, and the
belief's precomputation: every training embedding of the latent model decoded and
evaluated on a candidate pool (:meth:`~reach_drake.latent.model.LatentModel.field_values`;
10,000 x 4,096 for the shipped model, target <= 10 s; ``--no-bank`` skips it). Prints the
numbers; ``--out`` also writes them as JSON (``OUT/results.json``, checked writable before
the timings, written once and atomically at the end with ``"complete": true``; an
interrupted run writes nothing -- rerun it).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=None, help="folder for results.json (optional)")
    p.add_argument("--n", type=int, default=16, help="grid points per joint (default: %(default)s)")
    p.add_argument("--batch", type=int, default=1000, help="fields in the batch (default: %(default)s)")
    p.add_argument("--repeats", type=int, default=20, help="repeats of the single-field timing")
    p.add_argument("--model", type=Path, default=None,
                   help="latent checkpoint for the bank timing (default: shipped model)")
    p.add_argument("--pool", type=int, default=4096,
                   help="candidate configurations for the bank timing (default: %(default)s)")
    p.add_argument("--threads", type=int, default=2,
                   help="torch threads for the bank timing (default: %(default)s)")
    p.add_argument("--no-bank", action="store_true", help="skip the bank timing")


def run(args) -> int:
    import time

    import numpy as np

    from ..field import evaluate_grid, occupancy_grid
    from ..population import generate
    from ..results import UserError, atomic_write_json, prepare_out_dir

    if args.n < 2 or args.batch < 1 or args.repeats < 1 or args.pool < 1 or args.threads < 1:
        raise UserError(f"--n >= 2, --batch, --repeats, --pool, --threads >= 1 required; got "
                        f"{args.n}, {args.batch}, {args.repeats}, {args.pool}, {args.threads}")
    if args.out is not None:
        prepare_out_dir(args.out)
    model = None if args.no_bank else _load_bank_model(args)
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
    print(f"one field on {args.n}^4 = {args.n**4} points: {single_ms:.2f} ms "
          f"(median of {args.repeats}; target <= 5 ms)")
    print(f"{args.batch} fields on {args.n}^4: values {batch_s:.2f} s, occupancy {batch_occ_s:.2f} s (target <= 10 s)")
    if not args.no_bank:
        res.update(_bank_timing(args, model))
        print(f"bank precomputation: {res['bank_embeddings']} embeddings decoded and evaluated "
              f"on {res['bank_pool']} configurations in {res['bank_s']:.2f} s "
              f"({args.threads} torch threads; target <= 10 s)")
    if args.out is not None:
        res["complete"] = True
        path = atomic_write_json(args.out / "results.json", res)
        print(f"wrote {path}")
    return 0


def _load_bank_model(args):
    """The checkpoint of the bank timing, loaded before any timing (errors name it)."""
    from ..latent import load_model
    from ..results import UserError

    try:
        return load_model(args.model)
    except (FileNotFoundError, ValueError) as e:
        raise UserError(f"--model: {e}") from None


def _bank_timing(args, model) -> dict:
    """Time LatentModel.field_values over all training embeddings on a sampled pool."""
    import time

    import torch

    from ..belief import CandidatePool

    q = CandidatePool.sample_configs(args.pool, seed=0)
    old = torch.get_num_threads()
    torch.set_num_threads(args.threads)
    try:
        t0 = time.perf_counter()
        F = model.field_values(q)
        dt = time.perf_counter() - t0
    finally:
        torch.set_num_threads(old)
    return {"bank_s": dt, "bank_embeddings": int(F.shape[0]), "bank_pool": int(F.shape[1]),
            "bank_threads": int(args.threads)}
