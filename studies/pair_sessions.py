"""Pair two sets of ``reach-drake calibrate`` sessions by participant: mean final IoU of
each, the paired difference (B - A) with a 95% bootstrap interval over participants.

    .venv/bin/python studies/pair_sessions.py A_DIR B_DIR [--out OUT.json] [--seed 0]

A_DIR and B_DIR each hold one folder per session (``A_DIR/*/results.json``, as written
by ``reach-drake calibrate --out A_DIR/NAME``). Sessions are matched by their
participant (``results.json["participant"]``: source, index or recording, seed); a
participant present in only one set is named in an error. The interval resamples
participants (2,000 resamples, ``--seed``). ``--out`` is written atomically::

    {"a": A_DIR, "b": B_DIR, "participants": [...], "a_final_iou": [...], "b_final_iou": [...],
     "mean_a": m, "mean_b": m, "paired_mean": d, "ci95_bootstrap_participants": [lo, hi],
     "better": n, "worse": n}
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

BOOTSTRAP = 2000


def _who(participant: dict) -> str:
    """A participant's identity across runs of other settings (not its outcomes)."""
    keys = ("source", "index", "envelope", "recording", "seed")
    return "/".join(f"{k}={participant[k]}" for k in keys if k in participant)


def load_sessions(folder: Path) -> dict[str, float]:
    """{participant: final IoU} of every ``folder/*/results.json``."""
    files = sorted(Path(folder).glob("*/results.json"))
    if not files:
        raise SystemExit(f"{folder}: no */results.json (a folder of `reach-drake calibrate --out` sessions)")
    out: dict[str, float] = {}
    for f in files:
        d = json.loads(f.read_text())
        if "participant" not in d or "final_iou" not in d:
            raise SystemExit(f"{f}: not a calibrate session's results (no participant / final_iou)")
        who = _who(d["participant"])
        if who in out:
            raise SystemExit(f"{f}: participant {who} appears twice in {folder}")
        out[who] = float(d["final_iou"])
    return out


def pair(a: dict[str, float], b: dict[str, float], seed: int = 0) -> dict:
    """The paired comparison of two {participant: final IoU} maps with the same keys; the
    interval is ``bench_active.bootstrap_ci``'s paired one, each participant a cluster."""
    from reach_drake.studies.bench_active import bootstrap_ci

    if set(a) != set(b):
        only = sorted(set(a) ^ set(b))
        raise SystemExit(f"the two sets hold different participants: {only}")
    names = sorted(a)
    xa, xb = np.array([a[n] for n in names]), np.array([b[n] for n in names])
    d = xb - xa
    curves = {"ours": {i: [x] for i, x in enumerate(xa)}, "b": {i: [x] for i, x in enumerate(xb)}}
    _, diff = bootstrap_ci(curves, list(range(len(names))), seed, BOOTSTRAP)
    return {"participants": names, "a_final_iou": xa.tolist(), "b_final_iou": xb.tolist(),
            "mean_a": float(xa.mean()), "mean_b": float(xb.mean()), "paired_mean": float(d.mean()),
            "ci95_bootstrap_participants": diff["b"][0],
            "better": int((d > 0).sum()), "worse": int((d < 0).sum())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path, help="folder of the first set of sessions")
    ap.add_argument("b", type=Path, help="folder of the second set (the difference is b - a)")
    ap.add_argument("--out", type=Path, default=None, help="also write the comparison to this JSON file")
    ap.add_argument("--seed", type=int, default=0, help="bootstrap seed (default 0)")
    args = ap.parse_args(argv)
    res = {"a": str(args.a), "b": str(args.b), **pair(load_sessions(args.a), load_sessions(args.b), args.seed)}
    lo, hi = res["ci95_bootstrap_participants"]
    print(f"{len(res['participants'])} participants: {res['mean_a']:.3f} -> {res['mean_b']:.3f}, "
          f"{res['paired_mean']:+.3f} [{lo:+.3f}, {hi:+.3f}], {res['better']} better / {res['worse']} worse")
    if args.out is not None:
        from reach_drake.results import atomic_write_json

        atomic_write_json(args.out, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
