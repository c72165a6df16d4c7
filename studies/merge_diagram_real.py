"""Merge ``studies/diagram_real.py`` runs and pair them with another model's sessions.

``diagram_real.py`` is often run as one process per subject or variant (two cores, one
session per core). This script joins such runs into one summary (the same
``diagram_real.summarise``: mean final IoU per variant, 95% bootstrap CI over subjects)
and, with ``--previous``, pairs each session with the same variant, arm and seed of an
earlier run (e.g. the previous shipped model's): mean difference (this - previous), its
95% CI by bootstrap over sessions and over subjects, and how many sessions got better or
worse. A session present in two runs must have the same final IoU in both.

    .venv/bin/python studies/merge_diagram_real.py RUN_DIR [RUN_DIR ...] --out OUT.json
        [--previous PREV ...] [--note TEXT]

RUN_DIR is a ``diagram_real.py --out`` folder (its rows.jsonl). PREV is such a folder or
a results JSON holding ``{VARIANT: {"per_arm": {ARM: [final IoU per seed]}}}`` (the
format of ``studies/results/diagram_real.json``; seeds 0, 1, ... in list order). Failed
sessions (no final IoU) are left out of everything.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from diagram_real import VARIANTS, _bootstrap, _subject, summarise  # noqa: E402


def load_sessions(source: Path) -> dict[str, dict]:
    """key ``VARIANT/ARM/SEED`` -> row (with ``final_iou``) of a run folder or results JSON."""
    from reach_drake.results import read_rows

    source = Path(source)
    if source.is_dir():
        rows_file = source / "rows.jsonl"
        if not rows_file.is_file():
            raise SystemExit(f"merge_diagram_real: error: {source} has no rows.jsonl (not a diagram_real.py --out folder)")
        return {k: r for k, r in read_rows(rows_file).items() if r}
    if not source.is_file():
        raise SystemExit(f"merge_diagram_real: error: {source}: no such file or folder")
    found = _sessions_in(json.loads(source.read_text()))
    if not found:
        raise SystemExit(f"merge_diagram_real: error: {source} holds no diagram_real sessions")
    return found


def _sessions_in(data: dict) -> dict[str, dict]:
    """Sessions of a results JSON: a ``"sessions"`` map, per-arm lists per variant (at the
    top or under ``"variants"``), or several such results under ``"runs"``."""
    if isinstance(data.get("sessions"), dict):
        return {k: dict(r) for k, r in data["sessions"].items()}
    found = {}
    for v in VARIANTS:
        block = data.get(v) or (data.get("variants") or {}).get(v)
        for arm, vals in (block or {}).get("per_arm", {}).items():
            for s, x in enumerate(vals):
                found[f"{v}/{arm}/{s}"] = {"final_iou": x}
    for run in (data.get("runs") or {}).values() if isinstance(data.get("runs"), dict) else ():
        found.update(_sessions_in(run))
    return found


def merge(sources) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for src in sources:
        for k, r in load_sessions(src).items():
            if k in out and out[k].get("final_iou") != r.get("final_iou"):
                raise SystemExit(f"merge_diagram_real: error: session {k} differs between runs "
                                 f"({out[k].get('final_iou')} vs {r.get('final_iou')} in {src})")
            out[k] = r
    return out


def _parts(key: str) -> tuple[str, str, int]:
    v, arm, s = key.split("/")
    return v, arm, int(s)


def paired(new: dict[str, dict], old: dict[str, dict], seed: int = 0, reps: int = 2000) -> dict:
    """Per variant: this - previous over the sessions both hold."""
    rng = np.random.default_rng(seed)
    out = {}
    for v in VARIANTS:
        keys = sorted(k for k in new if k.startswith(v + "/") and k in old
                      and new[k].get("final_iou") is not None and old[k].get("final_iou") is not None)
        if not keys:
            continue
        d = np.array([new[k]["final_iou"] - old[k]["final_iou"] for k in keys])
        boot = [d[rng.integers(d.size, size=d.size)].mean() for _ in range(reps)]
        by_subject: dict[str, list[float]] = {}
        for k, x in zip(keys, d):
            by_subject.setdefault(_subject(_parts(k)[1]), []).append(float(x))
        out[v] = {"pairs": len(keys), "mean": float(d.mean()),
                  "ci95_over_sessions": [float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))],
                  "ci95_over_subjects": _bootstrap({s: np.asarray(x) for s, x in by_subject.items()}, rng),
                  "better": int((d > 0).sum()), "worse": int((d < 0).sum()),
                  "this_final_iou": float(np.mean([new[k]["final_iou"] for k in keys])),
                  "previous_final_iou": float(np.mean([old[k]["final_iou"] for k in keys]))}
    return out


def main(argv=None) -> int:
    from reach_drake.results import atomic_write_json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="diagram_real.py --out folders")
    ap.add_argument("--out", type=Path, required=True, help="merged results JSON")
    ap.add_argument("--previous", nargs="+", type=Path, default=None,
                    help="another model's run folders or results JSON, paired session by session")
    ap.add_argument("--note", default=None, help="free text kept in the output (model, scenario)")
    a = ap.parse_args(argv)
    rows = merge(a.runs)
    if not rows:
        raise SystemExit("merge_diagram_real: error: the runs hold no sessions")
    parts = [_parts(k) for k in rows]
    variants = [v for v in VARIANTS if any(p[0] == v for p in parts)]
    arms = sorted({p[1] for p in parts})
    seeds = sorted({p[2] for p in parts})
    out = {"runs": [str(r) for r in a.runs], "note": a.note,
           **summarise(rows, arms, seeds, variants),
           "sessions": {k: {"final_iou": r.get("final_iou"), **({"error": r["error"]} if r.get("error") else {})}
                        for k, r in sorted(rows.items())}}
    if a.previous:
        out["previous"] = [str(p) for p in a.previous]
        out["paired_vs_previous"] = paired(rows, merge(a.previous))
    atomic_write_json(a.out, out)
    for v, s in out["variants"].items():
        print(f"{v}: final IoU {s['final_iou']:.3f} [{s['ci95'][0]:.3f}, {s['ci95'][1]:.3f}] "
              f"over {s['sessions']} sessions")
    for v, p in out.get("paired_vs_previous", {}).items():
        print(f"{v} vs previous: {p['previous_final_iou']:.3f} -> {p['this_final_iou']:.3f}, "
              f"{p['mean']:+.3f} [{p['ci95_over_sessions'][0]:+.3f}, {p['ci95_over_sessions'][1]:+.3f}] "
              f"over sessions, {p['better']} better / {p['worse']} worse of {p['pairs']}")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
