"""Paired comparison of two ``bench active`` runs of the same users, seeds and outcomes
(e.g. one belief setting against another): per setting and method, both means and the
mean paired difference B - A with its 95% bootstrap interval (users resampled, subjects
in the real settings, as ``bench active`` does), at each recorded query count.

    .venv/bin/python studies/compare_active_runs.py A_DIR B_DIR [--out OUT.json]

A and B must have run the same settings, users and seed (checked through the rows'
names); rows with an error are left out of both.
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
    args = ap.parse_args(argv)
    A, B = load_rows(args.a), load_rows(args.b)
    counts = json.loads((args.a / "results.json").read_text())["queries"]
    out = {"a": str(args.a), "b": str(args.b), "queries": counts, "settings": {}}
    for setting in sorted({k[0] for k in A}):
        for method in sorted({k[1] for k in A if k[0] == setting}):
            users = sorted(k[2] for k in A if k[:2] == (setting, method) and k in B)
            if not users:
                continue
            for u in users:
                if A[setting, method, u]["name"] != B[setting, method, u]["name"]:
                    raise SystemExit(f"{setting}/{method}/{u}: different users in A and B")
            clusters = {u: (A[setting, method, u].get("subject") if setting in REAL_SETTINGS else u)
                        for u in users}
            curves = {"ours": {u: A[setting, method, u]["curve"] for u in users},
                      "b": {u: B[setting, method, u]["curve"] for u in users}}
            ci, diff = bootstrap_ci(curves, [clusters.get(u) for u in range(max(users) + 1)], seed=0)
            a_mean = np.mean([curves["ours"][u] for u in users], axis=0)
            b_mean = np.mean([curves["b"][u] for u in users], axis=0)
            out["settings"].setdefault(setting, {})[method] = {
                "users": len(users), "a": a_mean.round(4).tolist(), "b": b_mean.round(4).tolist(),
                "diff": (b_mean - a_mean).round(4).tolist(), "diff_ci95": diff["b"]}
            print(f"{setting:20s} {method:16s} n={len(users):2d}  " + "  ".join(
                f"@{c}: {a:.3f} -> {b:.3f} ({d:+.3f} [{lo:+.3f}, {hi:+.3f}])"
                for c, a, b, d, (lo, hi) in zip(counts, a_mean, b_mean, b_mean - a_mean, diff["b"])
                if c in (10, 20)))
    if args.out:
        from reach_drake.results import atomic_write_json

        atomic_write_json(args.out, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
