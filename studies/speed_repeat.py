"""``reach-drake bench speed`` in several fresh processes: each bank's median rate and range.

    .venv/bin/python studies/speed_repeat.py --runs 5 --out OUT.json [-- BENCH_SPEED_OPTIONS ...]

One ``bench speed`` run times about a second of cycles per bank in one process, and on this
project's 2-core machines the rate is set per process: two passes in one process agree
within about 10%, two processes can be 2x apart (README, "On a quiet machine"). So a single
run says little about the target; the median over fresh processes says more. This runs
``python -m reach_drake.cli bench speed --quiet --out RUN_DIR`` ``--runs`` times, one after
the other, with the options after ``--`` passed through (e.g. ``-- --threads 1
--extra-banks model``), and summarises every bank's ``fast_hz`` and ``fast_hz_cpu``: median,
minimum, maximum and how many runs reached ``--target`` (default 2,000 cycles/s).

``--out`` is rewritten atomically after every run, with ``"complete": false`` until the
last. A run that fails is recorded with its error line and the others go on; the exit
status is 1 only if every run failed. The runs' own folders go to a temporary directory
(``--keep DIR`` keeps them there instead).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np


def summarise(runs: list[dict], target: float) -> dict:
    """{bank: {rate: {median, min, max, n, reached}}} over the runs that completed; the main
    bank is ``"main"``, the extra banks by their names."""
    rates: dict[str, dict[str, list[float]]] = {}
    for r in runs:
        res = r.get("results")
        if res is None:
            continue
        for bank, d in [("main", res)] + list(res.get("banks", {}).items()):
            for key in ("fast_hz", "fast_hz_cpu"):
                rates.setdefault(bank, {}).setdefault(key, []).append(float(d[key]))
    return {bank: {key: {"median": float(np.median(v)), "min": float(min(v)), "max": float(max(v)),
                         "n": len(v), "reached": int(sum(x >= target for x in v))}
                   for key, v in by.items()}
            for bank, by in rates.items()}


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    passthrough = argv[argv.index("--") + 1:] if "--" in argv else []
    own = argv[:argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 epilog="options after -- go to reach-drake bench speed")
    ap.add_argument("--runs", type=int, default=5, help="fresh processes (default: %(default)s)")
    ap.add_argument("--out", type=Path, required=True, help="JSON file for the runs and the summary")
    ap.add_argument("--target", type=float, default=2000.0,
                    help="rate counted as reached, cycles/s (default: %(default)s)")
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR",
                    help="keep each run's folder under DIR (default: a temporary directory)")
    a = ap.parse_args(own)
    if a.runs < 1:
        ap.error(f"--runs must be >= 1; got {a.runs}")
    for opt in ("--out", "--quiet"):
        if opt in passthrough:
            ap.error(f"{opt} after -- is set by this script; leave it out")

    from reach_drake.results import atomic_write_json
    from reach_drake.studies import check_out_file

    check_out_file(ap, a.out)
    runs: list[dict] = []
    # no temporary directory is made when --keep names where the runs go
    with (contextlib.nullcontext(str(a.keep)) if a.keep is not None else tempfile.TemporaryDirectory()) as tmp:
        base = Path(tmp)
        base.mkdir(parents=True, exist_ok=True)
        for k in range(a.runs):
            folder = base / f"run_{k}"
            cmd = [sys.executable, "-m", "reach_drake.cli", "bench", "speed", "--quiet", "--out", str(folder),
                   *passthrough]
            p = subprocess.run(cmd, capture_output=True, text=True)
            row: dict = {"run": k, "returncode": p.returncode}
            if p.returncode == 0:
                row["results"] = json.loads((folder / "results.json").read_text())
                shown = [f"main {row['results']['fast_hz']:.0f}"] + [
                    f"{b} {d['fast_hz']:.0f}" for b, d in row["results"].get("banks", {}).items()]
                print(f"run {k + 1}/{a.runs}: " + ", ".join(shown) + " cycles/s", flush=True)
            else:
                lines = p.stderr.strip().splitlines()
                row["error"] = lines[-1] if lines else f"exit status {p.returncode}"
                print(f"run {k + 1}/{a.runs}: failed: {row['error']}", flush=True)
            runs.append(row)
            atomic_write_json(a.out, {"argv": passthrough, "target": a.target, "runs": runs,
                                      "summary": summarise(runs, a.target), "complete": k == a.runs - 1,
                                      "progress": {"done": k + 1, "total": a.runs}})
    summary = summarise(runs, a.target)
    for bank, by in summary.items():
        s = by["fast_hz"]
        print(f"{bank:17s} median {s['median']:8.1f} cycles/s (min {s['min']:.1f}, max {s['max']:.1f}); "
              f">= {a.target:g} in {s['reached']} of {s['n']} runs; per CPU-second median "
              f"{by['fast_hz_cpu']['median']:.1f}")
    print(f"wrote {a.out}")
    return 0 if summary else 1


if __name__ == "__main__":
    sys.exit(main())
