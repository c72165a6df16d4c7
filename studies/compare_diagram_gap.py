"""Paired difference of two ``studies/diagram_gap.py`` runs (e.g. ``--acquisition bald``
against entropy), cell by cell.

    .venv/bin/python studies/compare_diagram_gap.py A_OUT B_OUT [--out FILE.json]

Sessions are paired by their row key (pool, outcomes, bank, arm, reference seed, outcome
seed; the same arms and outcome draws in both runs). For each ``POOL/OUTCOMES/BANK`` cell
and query count: the means of A and B, the mean of B - A with a 95% percentile-bootstrap
interval over sessions and over the arms' *subjects* (``bench_active.bootstrap_ci``,
2,000 resamples; with two subjects the second is not an interval over people), and how
many sessions B does better and worse at the last count.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def _subject(arm: str) -> str:
    """The arm's subject from its recording name (the arm itself if the name is not one)."""
    from reach_drake.envelopes import parse_recording_name

    parts = parse_recording_name(arm)
    return arm if parts is None else parts["subject"]


def compare(a: dict, b: dict, *, seed: int = 0) -> dict:
    """Per cell: {count: {"a", "b", "diff", "ci95_sessions", "ci95_subjects"}, "better", "worse", "sessions"}.
    The intervals are ``bench_active.bootstrap_ci``'s paired ones, with sessions and with
    the arms' subjects as the resampled clusters."""
    from reach_drake.studies.bench_active import bootstrap_ci

    cells: dict[str, list] = {}
    for key in sorted(set(a) & set(b)):
        pname, outcome, bank, arm = key.split("/")[:4]
        cells.setdefault(f"{pname}/{outcome}/{bank}", []).append((arm, a[key]["curve"], b[key]["curve"]))
    out = {}
    for cell, rows in cells.items():
        counts = sorted(rows[0][1], key=int)
        curves = {"ours": {i: [r[1][c] for c in counts] for i, r in enumerate(rows)},
                  "b": {i: [r[2][c] for c in counts] for i, r in enumerate(rows)}}
        _, by_session = bootstrap_ci(curves, list(range(len(rows))), seed)
        _, by_subject = bootstrap_ci(curves, [_subject(arm) for arm, _, _ in rows], seed)
        res = {"sessions": len(rows)}
        for k, c in enumerate(counts):
            va = np.array([r[1][c] for r in rows])
            vb = np.array([r[2][c] for r in rows])
            res[c] = {"a": float(va.mean()), "b": float(vb.mean()), "diff": float((vb - va).mean()),
                      "ci95_sessions": by_session["b"][k], "ci95_subjects": by_subject["b"][k]}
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
    from reach_drake.results import read_rows

    res = compare(read_rows(args.a / "rows.jsonl"), read_rows(args.b / "rows.jsonl"))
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
