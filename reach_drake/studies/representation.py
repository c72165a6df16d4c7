"""``reach-drake study representation``: Table I of the paper (Sec. VI-A).

Parametric vs implicit reachability representation, and the geometric-regularisation
ablation, on the same generated users:

* **Ours** -- the latent auto-decoder (:func:`reach_drake.latent.train.train`, default
  :class:`~reach_drake.latent.train.TrainConfig` but for population size and epochs);
* **Ours (no reg)** -- the same with ``geometric=False`` (no Hamming-distance,
  covariance or anchor terms);
* **Implicit** -- a FiLM-conditioned SIREN auto-decoder predicting the field directly
  (:mod:`reach_drake.latent.implicit`).

One call of :func:`reach_drake.population.generate` with ``--seed`` draws N + H users;
the first N train every method, the last H are held out. Held-out users get codes by
each method's own auto-decoder inference with its network frozen
(:func:`~reach_drake.latent.train.infer_codes` -- parameter regression;
:func:`~reach_drake.latent.implicit.infer_codes_implicit` -- field regression). Metrics,
all on the held-out users and the 16^4 grid of :data:`reach_drake.space.SPACE`:

* ``iou`` -- mean over users of IoU(decoded occupancy, true occupancy);
* ``islands`` -- mean number of face-connected components of the decoded occupancy
  (the true envelopes have exactly 1: the generator redraws split users);
* ``rho`` -- Spearman correlation between Euclidean distances of the inferred codes and
  Hamming distances of the TRUE occupancies, over the same random pairs (at most
  ``--pairs``) for every method; ``train_rho`` is the same on the training codes.

Outputs (rewritten atomically after each method, so a crash or Ctrl-C keeps what
finished): ``OUT/results.json`` shaped ``{"ours": {"iou", "islands", "rho", ...},
"no_reg": {...}, "implicit": {...}, "settings": {...}, "status": "running"|"complete",
"complete": bool, "progress": {"done": methods, "total": methods}, ...}``,
``OUT/representation.csv`` and ``OUT/rows.jsonl`` (one row per finished method,
:class:`reach_drake.results.ResultsRun`). ``--resume`` keeps the methods recorded there
and runs the others (the population is drawn again from the seed, so the same seed gives
the same final results as an uninterrupted run); a resume with other settings is
refused. A method that raises is recorded with ``"error"`` (metrics null) and the study
goes on; the exit code is then 1.
"""

from __future__ import annotations

import argparse
import math
import time
import traceback
from pathlib import Path

import numpy as np

METHODS: dict[str, str] = {"ours": "Ours", "no_reg": "Ours (no reg)", "implicit": "Implicit"}

#: Table I of the paper, for reference in the printed table and results.json.
PAPER_TABLE_I = {
    "ours": {"iou": 0.971, "islands": 1.32, "rho": 0.998},
    "no_reg": {"iou": 0.982, "islands": 1.31, "rho": 0.294},
    "implicit": {"iou": 0.827, "islands": 32.23, "rho": 0.844},
}

#: Full run: Ours and Ours (no reg) train TrainConfig's 100 epochs (the shipped model's;
#: ~2.5 s each on 2,000 users, 1 thread); Implicit 100 (~1.2 s each; its held-out IoU on
#: 500 users was 0.51 after 30 epochs and 0.71 after 120).
FULL = {"users": 2000, "held_out": 200, "epochs": 100, "implicit_epochs": 100}
QUICK = {"users": 300, "held_out": 60, "epochs": 8, "implicit_epochs": 20}

CSV_COLUMNS = ["method", "label", "iou", "islands", "rho", "train_rho", "iou_std", "islands_median",
               "single_island_fraction", "train_iou", "wall_time_s", "error"]


# ------------------------------------------------------------------- metrics
def sample_pairs(n: int, max_pairs: int, rng: np.random.Generator) -> np.ndarray:
    """Distinct unordered pairs (P, 2) of indices < n: all of them when there are at
    most ``max_pairs``, else ``max_pairs`` drawn without replacement."""
    if n < 2:
        raise ValueError(f"need at least 2 users for pairwise distances; got {n}")
    i, j = np.triu_indices(n, k=1)
    if i.size > max_pairs:
        sel = np.sort(rng.choice(i.size, size=int(max_pairs), replace=False))
        i, j = i[sel], j[sel]
    return np.stack([i, j], axis=1)


def hamming_pairs(occ: np.ndarray, pairs: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Hamming distances (P,) between rows of a boolean occupancy batch (B, C)."""
    occ = np.asarray(occ, dtype=bool)
    out = np.empty(len(pairs), dtype=np.int64)
    for s in range(0, len(pairs), chunk):
        p = pairs[s:s + chunk]
        out[s:s + chunk] = np.count_nonzero(occ[p[:, 0]] != occ[p[:, 1]], axis=1)
    return out


def latent_rho(codes, occ_true: np.ndarray, pairs: np.ndarray) -> float:
    """Latent smoothness: Spearman rho between ||z_i - z_j|| and Hamming(occ_i, occ_j)."""
    from scipy.stats import spearmanr

    z = np.asarray(codes, dtype=np.float64)
    if z.shape[0] != occ_true.shape[0]:
        raise ValueError(f"{z.shape[0]} codes but {occ_true.shape[0]} occupancies")
    dz = np.linalg.norm(z[pairs[:, 0]] - z[pairs[:, 1]], axis=1)
    dg = hamming_pairs(occ_true, pairs)
    rho = spearmanr(dz, dg).statistic
    return float(rho)


def occupancy_metrics(pred: np.ndarray, truth: np.ndarray) -> dict:
    """Mean/std IoU and island statistics of decoded vs true occupancies (B, n^4)."""
    from ..envelopes import count_islands_batch, iou

    if pred.shape != truth.shape:
        raise ValueError(f"decoded occupancy {pred.shape} vs truth {truth.shape}")
    ious = np.array([iou(a, b) for a, b in zip(pred, truth)])
    isl = count_islands_batch(pred)
    return {"iou": float(ious.mean()), "iou_std": float(ious.std()),
            "islands": float(isl.mean()), "islands_median": float(np.median(isl)),
            "single_island_fraction": float(np.mean(isl == 1)),
            "empty_fraction": float(np.mean(isl == 0))}


# ------------------------------------------------------------------- methods
def _parametric(geometric: bool, train_pop, held_params, s: dict, progress: bool):
    """Train Ours / Ours (no reg); return (held-out occupancy, held-out codes, train
    codes, train occupancy of the first users, extra)."""
    from ..field import occupancy_grid
    from ..latent.train import TrainConfig, infer_codes, train

    cfg = TrainConfig(population_size=len(train_pop), population_seed=s["seed"], seed=s["seed"],
                      epochs=s["epochs"], threads=s["threads"], **s.get("train_overrides", {}))
    res = train(train_pop, cfg, progress=progress, geometric=geometric)
    model = res.model
    z_held = infer_codes(model, held_params, seed=s["seed"], threads=cfg.threads)
    pred = occupancy_grid(model.decode(z_held))
    k = s["train_eval"]
    pred_train = occupancy_grid(model.decode(model.codes[:k])) if k else None
    extra = {"train_wall_time_s": res.wall_time_s, "final_losses": model.metadata.get("final_losses", {}),
             "config": {"epochs": cfg.epochs, "hidden": cfg.hidden, "geo_cells": cfg.geo_cells}}
    return pred, z_held.numpy(), model.codes.numpy(), pred_train, extra


def _implicit(train_pop, held_params, s: dict, progress: bool):
    from dataclasses import asdict

    from ..latent.implicit import ImplicitConfig, infer_codes_implicit, train_implicit

    cfg = ImplicitConfig(epochs=s["implicit_epochs"], seed=s["seed"], threads=s["threads"],
                         **s.get("implicit_overrides", {}))
    res = train_implicit(train_pop, cfg, progress=progress)
    model = res.model
    z_held = infer_codes_implicit(model, held_params, seed=s["seed"], progress=progress)
    pred = model.occupancy_grid(z_held)
    k = s["train_eval"]
    pred_train = model.occupancy_grid(model.codes[:k]) if k else None
    extra = {"train_wall_time_s": res.wall_time_s, "final_losses": model.metadata.get("final_losses", {}),
             "config": asdict(cfg)}
    return pred, z_held.numpy(), model.codes.numpy(), pred_train, extra


# ------------------------------------------------------------------- outputs
def _clean(x):
    """JSON-safe: non-finite floats -> None, numpy scalars -> Python."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, Path):
        return str(x)
    return x


def write_outputs(run, results: dict, *, methods) -> None:
    """results.json through ``run`` (a ResultsRun: atomic, with the complete/progress
    markers) and representation.csv (atomic too)."""
    import csv
    import io

    from ..results import atomic_write_text

    complete = results.get("status") == "complete"
    run.write(_clean(results), complete=complete, done=sum(m in results for m in methods),
              total=len(methods), unit="methods", resumed=run.resumed)
    with io.StringIO(newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        w.writeheader()
        for key in METHODS:
            if key in results:
                row = _clean(results[key])
                w.writerow({"method": key, **{c: row.get(c) for c in CSV_COLUMNS if c != "method"}})
        atomic_write_text(run.out / "representation.csv", f.getvalue())


def format_table(results: dict) -> str:
    """Table I layout: metrics as rows, methods as columns, paper values in brackets."""
    rows = [("IoU (up)", "iou", "{:.3f}"), ("# Islands (down)", "islands", "{:.2f}"),
            ("Latent smoothness rho (up)", "rho", "{:.3f}"), ("  rho on training codes", "train_rho", "{:.3f}")]
    head = f"{'Metric':<28}" + "".join(f"{METHODS[k]:>22}" for k in METHODS)
    lines = [head, "-" * len(head)]
    for name, key, fmt in rows:
        cells = []
        for m in METHODS:
            r = results.get(m, {})
            v = r.get(key)
            txt = "failed" if r.get("error") else ("-" if v is None or not np.isfinite(v) else fmt.format(v))
            ref = PAPER_TABLE_I[m].get(key)
            if ref is not None:
                txt += f" [{fmt.format(ref)}]"
            cells.append(f"{txt:>22}")
        lines.append(f"{name:<28}" + "".join(cells))
    lines.append("[paper Table I]")
    return "\n".join(lines)


# ---------------------------------------------------------------------- study
def run_study(out: Path, settings: dict, *, progress: bool = True, methods=tuple(METHODS),
              resume: bool = False) -> dict:
    """Run the study with resolved ``settings`` (see :func:`resolve_settings`); with
    ``resume``, methods already recorded in ``out`` are kept (module docstring)."""
    import torch
    from tqdm.auto import tqdm

    from ..envelopes import count_islands_batch
    from ..field import occupancy_grid
    from ..population import generate
    from ..results import ResultsRun

    t0 = time.time()
    methods = list(methods)
    settings = dict(settings)
    settings["train_eval"] = min(settings["train_eval"], settings["users"])
    run = ResultsRun(out, command="study representation", config=settings,
                     resume="always" if resume else "never")
    torch.set_num_threads(settings["threads"])
    n, h, seed = settings["users"], settings["held_out"], settings["seed"]
    results: dict = {"settings": settings, "paper_table_i": PAPER_TABLE_I, "status": "running"}
    for key in methods:
        if run.done(key):
            results[key] = run.get(key)
    if run.resumed and progress:
        tqdm.write(f"resuming: {', '.join(k for k in methods if run.done(k)) or 'none'} of "
                   f"{', '.join(methods)} already in {run.rows_path}")

    def save():
        write_outputs(run, results, methods=methods)

    save()
    todo = [k for k in methods if not run.done(k)]

    tqdm.write(f"generating {n} + {h} users (seed {seed}) ...") if progress else None
    pop = generate(n + h, seed=seed)
    train_pop = _subset(pop, np.arange(n), "train")
    held = pop.params[np.arange(n, n + h)]
    occ_held = occupancy_grid(held)
    k = settings["train_eval"]
    occ_train = occupancy_grid(train_pop.params)
    rng = np.random.default_rng(seed)
    pairs_held = sample_pairs(h, settings["pairs"], rng)
    pairs_train = sample_pairs(n, settings["pairs"], rng)
    results["population"] = {**pop.metadata(), "train_users": n, "held_out_users": h,
                             "held_out_true_islands_mean": float(count_islands_batch(occ_held).mean()),
                             "held_out_volume_fraction": float(occ_held.mean()),
                             "held_pairs": int(len(pairs_held)), "train_pairs": int(len(pairs_train))}
    results["setup_time_s"] = time.time() - t0
    save()

    runners = {
        "ours": lambda: _parametric(True, train_pop, held, settings, progress),
        "no_reg": lambda: _parametric(False, train_pop, held, settings, progress),
        "implicit": lambda: _implicit(train_pop, held, settings, progress),
    }
    bar = tqdm(todo, desc="methods", unit="method", disable=not progress)
    for key in bar:
        bar.set_postfix_str(METHODS[key])
        tm = time.time()
        entry: dict = {"label": METHODS[key]}
        try:
            pred, z_held, z_train, pred_train, extra = runners[key]()
            entry.update(occupancy_metrics(pred, occ_held))
            entry["rho"] = latent_rho(z_held, occ_held, pairs_held)
            entry["train_rho"] = latent_rho(z_train, occ_train, pairs_train)
            if pred_train is not None:
                entry["train_iou"] = occupancy_metrics(pred_train, occ_train[:k])["iou"]
            entry.update(extra)
        except Exception as e:  # a failed method is recorded; the study goes on
            entry.update({"iou": None, "islands": None, "rho": None,
                          "error": f"{type(e).__name__}: {e}",
                          "traceback": traceback.format_exc(limit=6)})
            tqdm.write(f"{METHODS[key]} failed: {type(e).__name__}: {e}")
        entry["wall_time_s"] = time.time() - tm
        entry = _clean(entry)
        run.add(key, entry)
        results[key] = entry
        results["wall_time_s"] = time.time() - t0
        save()
        if progress and "error" not in entry:
            tqdm.write(f"{METHODS[key]}: IoU {entry['iou']:.3f}, islands {entry['islands']:.2f}, "
                       f"rho {entry['rho']:.3f} ({entry['wall_time_s']:.0f} s)")
    results["status"] = "complete"
    results["wall_time_s"] = time.time() - t0
    save()
    return results


def _subset(pop, idx, kind: str):
    from ..population import Population

    return Population(params=pop.params[idx], conditions=[pop.conditions[i] for i in idx],
                      severity=pop.severity[idx], seed=pop.seed, kind=pop.kind,
                      redrawn=pop.redrawn, meta={**pop.meta, "split": kind})


def resolve_settings(args) -> dict:
    from ..results import UserError

    base = QUICK if args.quick else FULL
    s = {"quick": bool(args.quick), "seed": int(args.seed), "pairs": int(args.pairs),
         "train_eval": int(args.train_eval), "threads": int(args.threads)}
    for key in ("users", "held_out", "epochs", "implicit_epochs"):
        v = getattr(args, key)
        s[key] = int(base[key] if v is None else v)
    if args.quick:  # tiny networks: the numbers are not meaningful, only the pipeline
        s["train_overrides"] = {"hidden": 128, "geo_cells": 2048}
        s["implicit_overrides"] = {"hidden": 64, "film_hidden": 64, "infer_steps": 60}
    for key, lo in (("users", 2), ("held_out", 2), ("epochs", 1), ("implicit_epochs", 1), ("pairs", 10)):
        if s[key] < lo:
            raise UserError(f"--{key.replace('_', '-')} must be >= {lo}; got {s[key]}")
    if s["threads"] not in (1, 2):
        raise UserError(f"--threads must be 1 or 2 (a shared 2-core machine); got {s['threads']}")
    if s["train_eval"] < 0:
        raise UserError(f"--train-eval must be >= 0; got {s['train_eval']}")
    return s


# ------------------------------------------------------------------------ CLI
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, help="output folder (results.json, representation.csv)")
    p.add_argument("--quick", action="store_true",
                   help=f"pipeline smoke run ({QUICK['users']} users, {QUICK['held_out']} held out, "
                        f"{QUICK['epochs']} epochs, small networks; numbers not meaningful)")
    p.add_argument("--users", type=int, default=None,
                   help=f"training users (default: {FULL['users']}; quick: {QUICK['users']})")
    p.add_argument("--held-out", dest="held_out", type=int, default=None,
                   help=f"held-out users (default: {FULL['held_out']}; quick: {QUICK['held_out']})")
    p.add_argument("--epochs", type=int, default=None,
                   help=f"epochs of Ours and Ours (no reg) (default: {FULL['epochs']}; quick: {QUICK['epochs']})")
    p.add_argument("--implicit-epochs", dest="implicit_epochs", type=int, default=None,
                   help=f"epochs of Implicit (default: {FULL['implicit_epochs']}; quick: {QUICK['implicit_epochs']})")
    p.add_argument("--seed", type=int, default=0, help="population and training seed (default: %(default)s)")
    p.add_argument("--pairs", type=int, default=4000,
                   help="random user pairs for the Spearman rho (default: %(default)s)")
    p.add_argument("--train-eval", dest="train_eval", type=int, default=50,
                   help="training users also decoded for train_iou (default: %(default)s; 0 = skip)")
    p.add_argument("--methods", default=",".join(METHODS),
                   help="comma-separated subset of " + ", ".join(METHODS) + " (default: all)")
    p.add_argument("--threads", type=int, default=1, choices=(1, 2),
                   help="torch threads for every method (default: %(default)s; on a busy 2-core "
                        "machine 1 thread trained 5x faster than 2, which wait for each other)")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    p.add_argument("--resume", action="store_true",
                   help="keep the methods already recorded in OUT (rows.jsonl) and run the "
                        "others; refused when OUT holds a run of other settings")


def run(args) -> int:
    from ..results import UserError

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise UserError(f"--methods: unknown {bad}; choose from {list(METHODS)}")
    settings = resolve_settings(args)
    results = run_study(args.out, settings, progress=not args.no_progress, methods=methods,
                        resume=args.resume)
    print(format_table(results))
    out = Path(args.out)
    print(f"wall time {results['wall_time_s']:.1f} s; wrote {out / 'results.json'}, "
          f"{out / 'representation.csv'}; rows log {out / 'rows.jsonl'}")
    return 1 if any(results.get(m, {}).get("error") for m in methods) else 0
