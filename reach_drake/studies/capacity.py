"""``reach-drake study capacity``: model capacity on real envelopes (paper Fig. 3, right).

The paper (Sec. IV-A, "Model capacity validation") fits the compositional field to real
reachability data and reports that both-sign primitives reconstruct better than
subtractive-only ones and that error falls with the number of primitives per joint pair.
Here the real data are the learning-rom recordings (Keyvanian et al., IEEE Humanoids
2023), each turned into a one-class SVM reference envelope
(:func:`reach_drake.envelopes.fit_envelope`); the compositional field is fitted to the
envelope's occupancy on the 16^4 grid of :data:`reach_drake.space.SPACE`
(:func:`reach_drake.fit.fit_occupancy`) and scored by IoU against it.

Variants, for k primitives per joint pair:

* ``both``: ``round(0.6 k)`` subtractive and the rest additive
  (:func:`reach_drake.fit.both_signs_split`; 3/2 at k = 5 as in the paper; at k <= 1
  this is the same structure as ``subtractive`` and is fitted once);
* ``subtractive``: all k subtractive.

Both variants get the same fitting protocol and :class:`reach_drake.fit.FitSettings`. The
fitted box is a person's joint limits and stays inside the joint space Q (``--free-box``
lifts that; then a subtractive-only model can push its box far beyond Q and carve the
resulting large constant into any shape, and the two variants tie on these envelopes).
Capacity is the best fit a structure reaches, so each (envelope, k >= 2, variant) is fitted
twice, deterministically: from scratch, and warm-started from the same variant's fit with
k - 1 per pair (its primitives kept, the new slots placed greedily; every variant's
structure at k - 1 fits in the one at k); the better IoU is reported. A structure with more
primitives thus never scores below a smaller one it contains (``--scratch-only`` fits once
from scratch, as in earlier versions). Both fits are logged under ``fits`` (``start``).

Outputs in ``--out``: ``results.json`` (rewritten atomically after every envelope, with
:class:`reach_drake.results.ResultsRun`)::

    {"envelopes": {NAME: {"both": {"0": iou, ..., "5": iou}, "subtractive": {...}}},
     "mean": {"both": {...}, "subtractive": {...}},   # over envelopes with a value
     "failed": {NAME: {WHAT: error}}, "envelope_info": {...}, "fits": [...],
     "settings": {...}, "wall_time_s": ...,
     "complete": false|true, "progress": {"done": envelopes recorded, "total": files,
     "unit": "envelopes", "resumed": envelopes taken from the resumed log}, "config_hash": ...}

Until ``"complete"`` is true the means are over the envelopes done so far. ``rows.jsonl``
holds one row per finished envelope; ``--resume`` continues a killed run from it (the
envelope it was on is fitted again) and, every row depending only on its file and the
settings, ends with the same results as an uninterrupted run. At the end come
``capacity.csv`` (one row per envelope, variant and k, and the means) and
``capacity.png`` (IoU vs primitives per pair; thick lines are means, thin lines single
envelopes). A failing envelope or fit is recorded under ``failed`` and the study goes on.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

VARIANTS = ("both", "subtractive")
QUICK_PER_PAIR = (0, 2)
QUICK_FIT = {"box_steps": 50, "round_steps": 50, "steps": 100, "eval_every": 20,
             "widths_cells": (2.0,), "flip_fractions": (0.5, 1.0)}
QUICK_SVM_SAMPLES = 2000


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``reach-drake study capacity``."""
    from ..envelopes import DEFAULT_DATA_DIR

    parser.add_argument(
        "--data-dir", type=Path, default=DEFAULT_DATA_DIR, metavar="DIR",
        help="folder of learning-rom .mat files (relative paths are resolved against the "
             "current directory; default: %(default)s)",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="OUT",
                        help="output folder for results.json, capacity.csv, capacity.png")
    parser.add_argument(
        "--quick", action="store_true",
        help=f"smoke run: primitives per pair {list(QUICK_PER_PAIR)}, short fits "
             f"({QUICK_FIT['steps']} steps), SVMs on {QUICK_SVM_SAMPLES} frames",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of SVM subsampling and fits")
    parser.add_argument("--scratch-only", action="store_true",
                        help="fit every structure once from scratch (no warm start from the "
                             "fit with one primitive fewer per pair)")
    parser.add_argument("--free-box", action="store_true",
                        help="let the fitted box leave the joint space Q (earlier versions' "
                             "protocol; see reach_drake.fit, 'Box')")
    parser.add_argument("--max-per-pair", type=int, default=5, metavar="K",
                        help="largest number of primitives per joint pair (default: %(default)s)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in OUT (its rows.jsonl): envelopes already "
                             "recorded are kept, the rest are fitted; refused when OUT holds a "
                             "run of other settings")


def run(args: argparse.Namespace) -> int:
    """Run the study; returns 0 on success, 1 if every envelope failed. Bad arguments
    raise :class:`~reach_drake.results.UserError` (the CLI prints one line, exit 2)."""
    from ..envelopes import check_data_dir
    from ..results import ResultsRun, UserError

    data_dir = args.data_dir if args.data_dir.is_absolute() else Path.cwd() / args.data_dir
    data_dir = data_dir.resolve()
    files = check_data_dir(data_dir)
    if args.max_per_pair < 0:
        raise UserError(f"--max-per-pair must be >= 0; got {args.max_per_pair}")

    import dataclasses

    from tqdm import tqdm

    from ..envelopes import DEFAULT_MAX_SAMPLES
    from ..fit import FitSettings, both_signs_split
    from ..space import DEFAULT_GRID_N

    out = args.out
    if args.quick:
        ks = [k for k in QUICK_PER_PAIR if k <= args.max_per_pair]
        settings = FitSettings(**QUICK_FIT, box_in_space=not args.free_box)
        max_samples = QUICK_SVM_SAMPLES
    else:
        ks = list(range(args.max_per_pair + 1))
        settings = FitSettings(box_in_space=not args.free_box)
        max_samples = DEFAULT_MAX_SAMPLES
    split = {"both": both_signs_split, "subtractive": lambda k: k}
    study_settings = {
        "data_dir": str(data_dir),
        "quick": bool(args.quick),
        "seed": args.seed,
        "grid_n": DEFAULT_GRID_N,
        "per_pair": ks,
        "negative_per_pair": {v: {str(k): split[v](k) for k in ks} for v in VARIANTS},
        "svm_max_samples": max_samples,
        "warm_start": not args.scratch_only,
        "fit": dataclasses.asdict(settings),
    }
    # One row per envelope (its info, IoUs, failures and fits); a killed run redoes only
    # the envelope it was on. Everything that decides a row's values is in the config.
    config = {**study_settings, "files": [f.name for f in files]}
    run_log = ResultsRun(out, command="study capacity", config=config,
                         resume="always" if args.resume else "never")
    names = [f.stem for f in files]

    start = time.perf_counter()
    results: dict = {}

    def save(complete: bool = False) -> None:
        rows = run_log.rows
        results.clear()
        results.update(_assemble(rows, names, ks, study_settings))
        results["wall_time_s"] = time.perf_counter() - start
        run_log.write(results, complete=complete, done=len(rows), total=len(files),
                      unit="envelopes", resumed=run_log.resumed)

    save()
    if run_log.resumed:
        print(f"resuming: {run_log.resumed} of {len(files)} envelopes already in "
              f"{run_log.rows_path}", file=sys.stderr)
    n_structures = len({(k, split[v](k)) for k in ks for v in VARIANTS})
    todo = [f for f in files if not run_log.done(f.stem)]
    with tqdm(total=len(todo) * n_structures, desc="capacity", unit="fit", file=sys.stderr) as bar:
        for path in todo:
            run_log.add(path.stem, _envelope_row(path, ks, split, args, settings, max_samples, bar))
            save()
    save(complete=True)
    csv_path, png_path = out / "capacity.csv", out / "capacity.png"
    _write_csv(csv_path, results, ks)
    _plot(png_path, results, ks)
    print(_summary(results, ks))
    print(f"wrote {run_log.results_path} ({len(results['envelopes'])} of {len(files)} envelopes "
          f"fitted), {csv_path}, {png_path}; rows log {run_log.rows_path}")
    return 0 if results["envelopes"] else 1


def _envelope_row(path: Path, ks, split, args, settings, max_samples: int, bar) -> dict:
    """Everything the study records for one envelope: its info, IoU per variant and k,
    failures and the fit log. Depends only on the file and the settings (not on other
    envelopes), so a resumed run gives the same rows."""
    from ..envelopes import count_islands, fit_envelope, load_learning_rom, volume_fraction
    from ..space import DEFAULT_GRID_N

    name = path.stem
    n_structures = len({(k, split[v](k)) for k in ks for v in VARIANTS})
    row: dict = {"iou": None, "info": None, "failed": {}, "fits": []}
    try:
        rec = load_learning_rom(path)
        env = fit_envelope(rec.q, max_samples=max_samples, seed=args.seed, name=name)
        target = env.occupancy(DEFAULT_GRID_N)
    except Exception as e:  # record and go on with the next envelope
        row["failed"]["envelope"] = f"{type(e).__name__}: {e}"
        bar.update(n_structures)
        return row
    row["info"] = {
        "subject": rec.subject, "condition": rec.condition, "side": rec.side,
        "n_frames": int(rec.q.shape[0]), "n_dropped_nan": rec.n_dropped_nan,
        "svm_nu": env.nu, "svm_gamma": env.gamma, "svm_n_train": env.n_train,
        "volume_fraction": volume_fraction(target), "islands": count_islands(target),
    }
    entry = row["iou"] = {v: {} for v in VARIANTS}
    done: dict[tuple[int, int], object] = {}  # k <= 1: both == subtractive
    for k in ks:
        for variant in VARIANTS:
            neg = split[variant](k)
            if (k, neg) not in done:
                bar.set_postfix_str(f"{name} k={k} neg={neg}")
                warm = None  # the same variant's fit with one primitive fewer per pair
                if k >= 2 and not args.scratch_only:
                    warm = done.get((k - 1, split[variant](k - 1)))
                try:
                    done[(k, neg)] = _fit_structure(target, k, neg, args.seed, settings,
                                                    row["fits"], name, warm=warm)
                except Exception as e:  # record and go on
                    done[(k, neg)] = None
                    row["failed"][f"per_pair={k},neg={neg}"] = f"{type(e).__name__}: {e}"
                bar.update(1)
            if done[(k, neg)] is not None:
                entry[variant][str(k)] = done[(k, neg)].iou
    return row


def _assemble(rows: dict, names: list[str], ks: list[int], settings: dict) -> dict:
    """results.json (module docstring) from the recorded rows, in file order."""
    results: dict = {"envelopes": {}, "mean": {v: {} for v in VARIANTS}, "failed": {},
                     "envelope_info": {}, "fits": [], "settings": settings}
    for name in names:
        row = rows.get(name)
        if row is None:
            continue
        if row["failed"]:
            results["failed"][name] = row["failed"]
        if row["info"] is not None:
            results["envelope_info"][name] = row["info"]
            results["envelopes"][name] = row["iou"]
        results["fits"].extend(row["fits"])
    _update_means(results, ks)
    return results


def _fit_structure(target, k: int, neg: int, seed: int, settings, log: list, name: str,
                   warm=None):
    """Fit the structure (k per pair, ``neg`` negative) from scratch and, given ``warm`` (a
    FitResult of a structure it contains), from it too; the better fit (the scratch one on
    a tie). Appends a record per fit to ``log``."""
    from ..fit import fit_occupancy

    best = None
    for start, init in (("scratch", None), ("warm", warm)):
        if start == "warm" and init is None:
            continue
        fr = fit_occupancy(target, k, neg, init=None if init is None else init.params,
                           seed=seed, settings=settings)
        log.append({
            "envelope": name, "per_pair": k, "negative_per_pair": neg, "start": start,
            "iou": fr.iou, "iou_box": fr.iou_box, "wall_time_s": fr.wall_time_s,
        })
        if best is None or fr.iou > best.iou:
            best = fr
    return best


def _update_means(results: dict, ks: list[int]) -> None:
    """Mean IoU over the envelopes that have a value, per variant and k."""
    for variant in VARIANTS:
        for k in ks:
            vals = [e[variant][str(k)] for e in results["envelopes"].values()
                    if str(k) in e[variant]]
            if vals:
                results["mean"][variant][str(k)] = sum(vals) / len(vals)


def _write_csv(path: Path, results: dict, ks: list[int]) -> None:
    import csv
    import io

    from ..results import atomic_write_text

    with io.StringIO(newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["envelope", "variant", "per_pair", "negative_per_pair", "iou"])
        neg = results["settings"]["negative_per_pair"]
        rows = list(results["envelopes"].items()) + [("mean", results["mean"])]
        for name, entry in rows:
            for variant in VARIANTS:
                for k in ks:
                    if str(k) in entry[variant]:
                        w.writerow([name, variant, k, neg[variant][str(k)],
                                    f"{entry[variant][str(k)]:.6f}"])
        atomic_write_text(path, fh.getvalue())


def _plot(path: Path, results: dict, ks: list[int]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"both": "tab:blue", "subtractive": "tab:orange"}
    labels = {"both": "additive + subtractive", "subtractive": "subtractive only"}
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for variant in VARIANTS:
        for entry in results["envelopes"].values():
            xs = [k for k in ks if str(k) in entry[variant]]
            ax.plot(xs, [entry[variant][str(k)] for k in xs], color=colors[variant],
                    lw=0.8, alpha=0.35)
        xs = [k for k in ks if str(k) in results["mean"][variant]]
        ax.plot(xs, [results["mean"][variant][str(k)] for k in xs], color=colors[variant],
                lw=2.2, marker="o", label=f"{labels[variant]} (mean)")
    ax.set_xlabel("primitives per joint pair")
    ax.set_ylabel("IoU with SVM envelope (16$^4$ grid)")
    ax.set_xticks(ks)
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    ax.set_title(f"Model capacity, {len(results['envelopes'])} learning-rom envelopes")
    fig.tight_layout()
    from ..results import atomic_write_figure

    atomic_write_figure(path, fig, dpi=150)
    plt.close(fig)


def _summary(results: dict, ks: list[int]) -> str:
    lines = [f"{'mean IoU':<12}" + "".join(f"{'k=' + str(k):>7}" for k in ks)]
    for variant in VARIANTS:
        m = results["mean"][variant]
        lines.append(f"{variant:<12}" + "".join(
            f"{m[str(k)]:>7.3f}" if str(k) in m else f"{'-':>7}" for k in ks))
    if results["failed"]:
        lines.append(f"failed: {results['failed']}")
    return "\n".join(lines)
