"""Held-out IoU of trained checkpoints with each start of the code inference.

    .venv/bin/python studies/heldout_starts.py [CHECKPOINT ...] [--users 200] [--time-generation]
        [--out OUT.json]

For every checkpoint (default: the shipped model) prints one JSON line: the held-out IoU
and islands of the test-seed generated users (``population.TEST_POPULATION_SEED``, the
users ``reach-drake train`` evaluates) decoded from codes inferred by
``latent.train.evaluate_heldout`` with ``start="mean"`` (the earlier protocol) and
``start="nearest"`` (the default), and the seconds each took. ``--time-generation`` also
times generating the default training population (10,000 users, seed 0) -- the part of
``reach-drake train``'s wall time that is not training. Generated users only, never real
arms. With ``--out`` the lines are also written to OUT.json as
``{"rows": [...], "complete": bool}``, atomically after each checkpoint (``"complete":
false`` until the last).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="*", type=Path, help="checkpoints (.pt); default: the shipped model")
    ap.add_argument("--users", type=int, default=200, help="test-seed users (default: %(default)s)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default: %(default)s)")
    ap.add_argument("--time-generation", action="store_true",
                    help="also time generating the default training population")
    ap.add_argument("--out", type=Path, default=None,
                    help="also write the rows to this JSON file (atomically, as they are produced)")
    a = ap.parse_args(argv)
    if a.users < 1:
        ap.error(f"--users must be >= 1; got {a.users}")

    import torch

    from reach_drake.latent.model import load_model
    from reach_drake.latent.train import TrainConfig, evaluate_heldout
    from reach_drake.population import TEST_POPULATION_SEED, generate
    from reach_drake.results import atomic_write_json

    rows = []

    def emit(row, complete=False):
        rows.append(row)
        print(json.dumps(row), flush=True)
        if a.out is not None:
            atomic_write_json(a.out, {"rows": rows, "complete": complete})

    torch.set_num_threads(a.threads)
    if a.time_generation:
        cfg = TrainConfig()
        t = time.perf_counter()
        generate(cfg.population_size, seed=cfg.population_seed)
        emit({"generate_training_population_s": time.perf_counter() - t, "users": cfg.population_size})
    t = time.perf_counter()
    held = generate(a.users, seed=TEST_POPULATION_SEED)
    gen_s = time.perf_counter() - t
    paths = a.checkpoints or [None]
    for k, path in enumerate(paths):
        model = load_model(path)
        row = {"checkpoint": str(path or "shipped"), "latent_dim": model.latent_dim,
               "users": a.users, "generate_s": gen_s}
        for start in ("mean", "nearest"):
            t = time.perf_counter()
            m = evaluate_heldout(model, held, threads=a.threads, start=start)
            row[start] = {"heldout_iou": m["heldout_iou"], "heldout_islands": m["heldout_islands"],
                          "seconds": time.perf_counter() - t}
        emit(row, complete=k == len(paths) - 1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
