"""The Diagram's calibration session on every real arm x several seeds, with and without
reference users: mean final IoU and 95% bootstrap CIs (resampling subjects).

Each row is one ``reach-drake calibrate`` session (``reach_drake.studies.calibrate.
run_session``) of the scenario file (default diagrams/calibration.yaml) with
``participant = real:ARM``, ``sensor.seed = SEED`` (and ``references.seed = SEED``),
``--queries Q``; a real participant's own subject is always left out of the references.
Rows go to OUT/rows.jsonl as they finish (``--resume`` continues a killed run) and
OUT/results.json holds, per variant ("latent", "references"), the mean final IoU, the IoU
after each query and their 95% CIs::

    {"variants": {"latent": {"final_iou": m, "ci95": [lo, hi], "sessions": n,
                             "iou_by_query": [...], "per_arm": {ARM: [iou per seed]}},
                  "references": {...}},
     "paired_difference": {"mean": d, "ci95": [lo, hi]}, ...}

    .venv/bin/python studies/diagram_real.py --out OUT [--seeds 5] [--queries 20]
        [--first-seed 0] [--data-dir DIR] [--arms A,B] [--variants latent,references]
        [--resume]

A failed session is recorded with its error and left out of the means.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import traceback
from pathlib import Path

import numpy as np

from reach_drake.results import ResultsRun

VARIANTS = ("latent", "references")


def _bootstrap(values_by_subject: dict[str, list[float]], rng, reps: int = 2000):
    subjects = sorted(values_by_subject)
    if not subjects:
        return [None, None]
    means = []
    for _ in range(reps):
        pick = rng.integers(len(subjects), size=len(subjects))
        vals = np.concatenate([values_by_subject[subjects[i]] for i in pick])
        means.append(vals.mean())
    return [float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))]


def _subject(arm: str) -> str:
    return arm.split("_")[1] if arm.count("_") >= 2 else arm


def summarise(rows: dict, arms, seeds, variants) -> dict:
    rng = np.random.default_rng(0)
    out = {"variants": {}}
    finals = {}
    for v in variants:
        per_arm, by_subject, curves = {}, {}, []
        for arm in arms:
            vals = []
            for s in seeds:
                r = rows.get(f"{v}/{arm}/{s}")
                if r and r.get("final_iou") is not None:
                    vals.append(r["final_iou"])
                    curves.append(r["iou"])
                    finals[(v, arm, s)] = r["final_iou"]
            per_arm[arm] = vals
            if vals:
                by_subject.setdefault(_subject(arm), []).extend(vals)
        allv = [x for vs in per_arm.values() for x in vs]
        length = min((len(c) for c in curves), default=0)
        out["variants"][v] = {
            "final_iou": float(np.mean(allv)) if allv else None,
            "ci95": _bootstrap({k: np.asarray(x) for k, x in by_subject.items()}, rng),
            "sessions": len(allv), "per_arm": per_arm,
            "iou_by_query": np.mean([c[:length] for c in curves], axis=0).tolist() if curves else [],
        }
    if len(variants) == 2:
        a, b = variants
        diffs = {}
        for arm in arms:
            for s in seeds:
                if (a, arm, s) in finals and (b, arm, s) in finals:
                    diffs.setdefault(_subject(arm), []).append(finals[(b, arm, s)] - finals[(a, arm, s)])
        allv = [x for vs in diffs.values() for x in vs]
        out["paired_difference"] = {"of": f"{b} - {a}", "mean": float(np.mean(allv)) if allv else None,
                                    "ci95": _bootstrap({k: np.asarray(x) for k, x in diffs.items()}, rng),
                                    "pairs": len(allv)}
    return out


def main(argv=None) -> int:
    from reach_drake.envelopes import DEFAULT_DATA_DIR
    from reach_drake.latent import load_model
    from reach_drake.scenario import DEFAULT_SCENARIO_FILE, load_scenario
    from reach_drake.studies.calibrate import occupancy_cache_dir, run_session

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO_FILE)
    ap.add_argument("--seeds", type=int, default=5, help="number of sensor seeds (default: %(default)s)")
    ap.add_argument("--first-seed", type=int, default=0, help="seeds FIRST..FIRST+N-1 (default: %(default)s)")
    ap.add_argument("--queries", type=int, default=20)
    ap.add_argument("--data-dir", type=Path, default=DEFAULT_DATA_DIR)
    ap.add_argument("--arms", default=None, help="comma-separated recordings (default: every *_Active.mat)")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--resume", action="store_true")
    a = ap.parse_args(argv)
    variants = tuple(v for v in a.variants.split(",") if v)
    for v in variants:
        if v not in VARIANTS:
            raise SystemExit(f"diagram_real: error: unknown variant {v!r}; variants are {list(VARIANTS)}")
    if a.seeds < 1 or a.queries < 1:
        raise SystemExit(f"diagram_real: error: --seeds and --queries must be >= 1; got {a.seeds}, {a.queries}")
    if not a.data_dir.is_dir():
        raise SystemExit(f"diagram_real: error: --data-dir {a.data_dir} is not a folder")
    arms = a.arms.split(",") if a.arms else sorted(p.stem for p in a.data_dir.glob("*_Active.mat"))
    if not arms:
        raise SystemExit(f"diagram_real: error: no *_Active.mat recordings in {a.data_dir}")
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    base = load_scenario(filename=a.scenario)
    config = {"scenario": str(a.scenario), "queries": a.queries, "arms": arms, "seeds": seeds,
              "variants": list(variants), "model": base.model, "data_dir": str(a.data_dir)}
    run = ResultsRun(a.out, command="studies/diagram_real.py", config=config, resume="always" if a.resume else "never")
    model = load_model(base.model)
    cache = occupancy_cache_dir()  # keyed by the bank's content: latent and reference banks apart
    keys = [(v, arm, s) for s in seeds for arm in arms for v in variants]
    for v, arm, s in keys:
        key = f"{v}/{arm}/{s}"
        if run.done(key):
            continue
        sc = load_scenario(filename=a.scenario)
        sc.participant = dataclasses.replace(sc.participant, source="real", envelope=arm,
                                             data_dir=str(a.data_dir))
        sc.sensor = dataclasses.replace(sc.sensor, seed=s)
        sc.session = dataclasses.replace(sc.session, num_queries=a.queries)
        sc.references = dataclasses.replace(sc.references, enabled=(v == "references"),
                                            for_real_participants=(v == "references"), seed=s)
        try:
            sc.validate()
            res = run_session(sc, out=a.out / "sessions" / v / f"{arm}_seed{s}", model=model,
                              progress=False, log=lambda *x: None, occupancy_cache=cache)
            row = {"final_iou": res.get("final_iou"), "iou": res.get("iou"),
                   "presented": sum(1 for t in res.get("trials", []) if t.get("observed")),
                   "real_time_factor": res.get("real_time_factor")}
        except Exception as e:  # a failed session is recorded and the run goes on
            row = {"final_iou": None, "error": f"{type(e).__name__}: {e}",
                   "traceback": traceback.format_exc(limit=3)}
        run.add(key, row)
        print(f"{key}: final IoU {row['final_iou']}", flush=True)
        run.write(summarise(run.rows, arms, seeds, variants), complete=False, total=len(keys))
    run.write(summarise(run.rows, arms, seeds, variants), complete=True, total=len(keys))
    print(summarise(run.rows, arms, seeds, variants)["variants"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
