"""Paired comparison of two ``bench active`` runs of the same users, seeds and outcomes
(e.g. one belief setting against another): per setting and method, both means and the
mean paired difference B - A with its 95% bootstrap interval (users resampled, subjects
in the real settings, as ``bench active`` does), at each recorded query count.

    .venv/bin/python studies/compare_active_runs.py A_DIR B_DIR [--out OUT.json]

A and B must have run the same settings, users and seed (checked through the rows'
names); rows with an error are left out of both.

``--pairs A_METHOD:B_METHOD,...`` compares method A_METHOD of A with method B_METHOD of B
instead of each method with itself; with A = B it pairs two methods of one run, e.g. an
estimate derived from a method's sessions against that method's own:

    .venv/bin/python studies/compare_active_runs.py OUT OUT --pairs ours:ours_eiou
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def load_rows(folder: Path) -> dict:
    """(setting, method, user) -> row of a bench active run, rows with an error left out."""
    from reach_drake.results import read_rows

    return {(r["setting"], r["method"], r["user"]): r for r in read_rows(folder / "rows.jsonl").values()
            if r and "curve" in r and not r.get("error")}


def main(argv=None) -> int:
    from reach_drake.studies.bench_active import REAL_SETTINGS, bootstrap_ci

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--pairs", default=None, metavar="A_METHOD:B_METHOD,...",
                    help="compare these methods of A with these of B (default: each method with itself)")
    args = ap.parse_args(argv)
    A, B = load_rows(args.a), load_rows(args.b)
    pairs = None
    if args.pairs:
        pairs = []
        for item in args.pairs.split(","):
            a_m, sep, b_m = item.partition(":")
            if not sep or not a_m or not b_m:
                raise SystemExit(f"--pairs: {item!r} is not A_METHOD:B_METHOD")
            pairs.append((a_m, b_m))
    counts = json.loads((args.a / "results.json").read_text())["queries"]
    out = {"a": str(args.a), "b": str(args.b), "queries": counts, "settings": {}}
    for setting in sorted({k[0] for k in A}):
        for method, b_method in pairs or [(m, m) for m in sorted({k[1] for k in A if k[0] == setting})]:
            users = sorted(k[2] for k in A if k[:2] == (setting, method) and (setting, b_method, k[2]) in B)
            if not users:
                continue
            for u in users:
                if A[setting, method, u]["name"] != B[setting, b_method, u]["name"]:
                    raise SystemExit(f"{setting}/{method}/{u}: different users in A and B")
            clusters = {u: (A[setting, method, u].get("subject") if setting in REAL_SETTINGS else u)
                        for u in users}
            curves = {"ours": {u: A[setting, method, u]["curve"] for u in users},
                      "b": {u: B[setting, b_method, u]["curve"] for u in users}}
            ci, diff = bootstrap_ci(curves, [clusters.get(u) for u in range(max(users) + 1)], seed=0)
            a_mean = np.mean([curves["ours"][u] for u in users], axis=0)
            b_mean = np.mean([curves["b"][u] for u in users], axis=0)
            entry = {"users": len(users), "a": a_mean.round(4).tolist(), "b": b_mean.round(4).tolist(),
                     "diff": (b_mean - a_mean).round(4).tolist(), "diff_ci95": diff["b"]}
            if pairs:
                entry = {"a_method": method, "b_method": b_method, **entry}
            out["settings"].setdefault(setting, {})[b_method if pairs else method] = entry
            label = f"{method}->{b_method}" if pairs else method
            print(f"{setting:20s} {label:16s} n={len(users):2d}  " + "  ".join(
                f"@{c}: {a:.3f} -> {b:.3f} ({d:+.3f} [{lo:+.3f}, {hi:+.3f}])"
                for c, a, b, d, (lo, hi) in zip(counts, a_mean, b_mean, b_mean - a_mean, diff["b"])
                if c in (10, 20)))
    if args.out:
        from reach_drake.results import atomic_write_json

        atomic_write_json(args.out, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
