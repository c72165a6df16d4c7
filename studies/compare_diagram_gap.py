"""Paired difference of two ``studies/diagram_gap.py`` runs (e.g. ``--acquisition bald``
against entropy), cell by cell.

    .venv/bin/python studies/compare_diagram_gap.py A_OUT B_OUT [--out FILE.json]

Sessions are paired by their row key (pool, outcomes, bank, arm, reference seed, outcome
seed; the same arms and outcome draws in both runs). For each ``POOL/OUTCOMES/BANK`` cell
and query count: the means of A and B, the mean of B - A with a 95% percentile-bootstrap
interval over sessions (2,000 resamples) and over the arms' *subjects* (clusters; with two
subjects that is not an interval over people), and how many sessions B does better and
worse at the last count.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _rows(out: Path) -> dict:
    lines = (out / "rows.jsonl").read_text().splitlines()
    return {r["key"]: r["row"] for r in map(json.loads, lines) if "key" in r}


def _subject(arm: str) -> str:
    parts = arm.split("_")
    return parts[1] if len(parts) > 2 else arm


def compare(a: dict, b: dict, *, reps: int = 2000, seed: int = 0) -> dict:
    """Per cell: {count: {"a", "b", "diff", "ci95_sessions", "ci95_subjects"}, "better", "worse", "sessions"}."""
    rng = np.random.default_rng(seed)
    cells: dict[str, list] = {}
    for key in sorted(set(a) & set(b)):
        pname, outcome, bank, arm = key.split("/")[:4]
        cells.setdefault(f"{pname}/{outcome}/{bank}", []).append((arm, a[key]["curve"], b[key]["curve"]))
    out = {}
    for cell, rows in cells.items():
        counts = sorted(rows[0][1], key=int)
        res = {"sessions": len(rows)}
        subjects = np.array([_subject(arm) for arm, _, _ in rows])
        labels = sorted(set(subjects))
        for c in counts:
            va = np.array([r[1][c] for r in rows])
            vb = np.array([r[2][c] for r in rows])
            d = vb - va
            boot = d[rng.integers(0, len(d), size=(reps, len(d)))].mean(axis=1)
            sub = []
            for _ in range(reps):
                pick = rng.choice(labels, size=len(labels))
                sub.append(np.concatenate([d[subjects == s] for s in pick]).mean())
            res[c] = {"a": float(va.mean()), "b": float(vb.mean()), "diff": float(d.mean()),
                      "ci95_sessions": np.percentile(boot, [2.5, 97.5]).round(4).tolist(),
                      "ci95_subjects": np.percentile(sub, [2.5, 97.5]).round(4).tolist()}
        last = np.array([r[2][counts[-1]] - r[1][counts[-1]] for r in rows])
        res["better"], res["worse"] = int((last > 1e-12).sum()), int((last < -1e-12).sum())
        out[cell] = res
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path, help="first run's --out (the baseline)")
    ap.add_argument("b", type=Path, help="second run's --out")
    ap.add_argument("--out", type=Path, default=None, help="write the comparison to this JSON file")
    args = ap.parse_args(argv)
    for d in (args.a, args.b):
        if not (d / "rows.jsonl").is_file():
            ap.error(f"{d} holds no rows.jsonl of a diagram_gap.py run")
    res = compare(_rows(args.a), _rows(args.b))
    if not res:
        ap.error(f"{args.a} and {args.b} share no session")
    for cell, r in res.items():
        c = max((k for k in r if k.isdigit()), key=int)
        x = r[c]
        print(f"{cell:34s} @{c}: {x['a']:.3f} -> {x['b']:.3f}  {x['diff']:+.3f} "
              f"[{x['ci95_sessions'][0]:+.3f}, {x['ci95_sessions'][1]:+.3f}] sessions, "
              f"[{x['ci95_subjects'][0]:+.3f}, {x['ci95_subjects'][1]:+.3f}] subjects; "
              f"{r['better']} better / {r['worse']} worse of {r['sessions']}")
    if args.out:
        from reach_drake.results import atomic_write_json

        atomic_write_json(args.out, {"a": str(args.a), "b": str(args.b), "cells": res})
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
