"""``reach-drake study rom-text``: ROM bounds predicted from text vs ground truth (Table III analog).

The paper validates its LLM's joint-limit predictions with the mean squared error per
joint bound (Table III). Here the predictor is :func:`reach_drake.knowledge.estimate_rom`
(rule path; the LLM backend when ``--llm-url`` is given) on two sets of descriptions:

* **kb** -- :data:`HELD_OUT`: plain-language phrasings written for this study after the
  knowledge base was frozen (none of them is a proposition text or a synonym list entry,
  though they use common clinical words the synonyms also contain), each labelled with
  the condition and stage it describes. Ground truth is the knowledge base's own cited
  figures for that condition at that stage (:func:`~reach_drake.knowledge.reasoner.condition_bounds`),
  so this set measures whether the reasoner recognises the condition, stage, severity and
  functional statements -- not whether the figures are right.
* **real** -- the learning-rom arms in ``--data-dir`` (Keyvanian et al. 2023): each
  *impaired* arm described as "a brace emulating hemiplegia on the <side> arm" and each
  *healthy* arm as "a healthy adult, no impairment, <side> arm"; ground truth is the
  1st and 99th percentile of the recorded joint angles (the arm's envelope extent).

Outputs: ``OUT/results.json`` ``{"per_joint": {JOINT: {"lower_mse", "upper_mse"}}, "n"}``
(deg^2, all descriptions) plus the same per subset (``"subsets"``), RMSEs, and every
row; ``OUT/rom_text.csv`` (one row per description) and ``OUT/rom_text_summary.csv``.
Rows go through :class:`reach_drake.results.ResultsRun` (``--resume``).
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import numpy as np

from ..space import JOINT_NAMES

PERCENTILES = (1.0, 99.0)

# (description, condition, stage) -- written after the knowledge base was frozen
HELD_OUT: list[tuple[str, str, str]] = [
    ("My left shoulder has been frozen solid for months; the doctor says I'm in the frozen stage "
     "of adhesive capsulitis.",
     "adhesive_capsulitis", "frozen"),
    ("Frozen shoulder, now slowly thawing out after a year of physio.", "adhesive_capsulitis", "thawing"),
    ("Painful stiff shoulder that is getting worse, my doctor thinks it is capsulitis.",
     "adhesive_capsulitis", "freezing"),
    ("I had adhesive capsulitis years ago and have mostly recovered.", "adhesive_capsulitis", "recovered"),
    ("Mild stroke two years ago, my right arm is slightly weaker.", "stroke_hemiparesis", "mild"),
    ("I had a CVA last spring with moderate weakness of my left arm.", "stroke_hemiparesis", "moderate"),
    ("Severe hemiplegia after a brain bleed; my arm stays bent at the elbow.", "stroke_hemiparesis", "severe"),
    ("Hemiparesis following an ischaemic stroke.", "stroke_hemiparesis", "moderate"),
    ("C5 complete tetraplegia from a diving accident.", "cervical_sci", "c5"),
    ("Spinal cord injury at C6, I push a manual wheelchair.", "cervical_sci", "c6"),
    ("I'm a C7 quadriplegic.", "cervical_sci", "c7"),
    ("Massive rotator cuff tear with pseudoparalysis, I can't lift my arm forward.", "rotator_cuff_tear", "massive"),
    ("Small partial tear of the rotator cuff, sore when I reach up.", "rotator_cuff_tear", "small"),
    ("Full-thickness supraspinatus tear on the right.", "rotator_cuff_tear", "large"),
    ("Shoulder impingement: it hurts when I lift my arm sideways through the middle of the movement.",
     "subacromial_impingement", "moderate"),
    ("Mild impingement syndrome from swimming.", "subacromial_impingement", "mild"),
    ("Severe subacromial impingement, I can barely lift the arm out to the side.", "subacromial_impingement", "severe"),
    ("My elbow is stuck bent after a fracture; a severe flexion contracture.", "elbow_flexion_contracture", "severe"),
    ("Mild elbow stiffness, I can't quite straighten it.", "elbow_flexion_contracture", "mild"),
    ("Elbow flexion contracture from an old injury.", "elbow_flexion_contracture", "moderate"),
    ("Erb's palsy since birth, Mallet grade III.", "brachial_plexus_erb", "mallet_3"),
    ("Obstetric brachial plexus palsy, severe; the arm hangs turned inward.", "brachial_plexus_erb", "mallet_2"),
    ("Mild brachial plexus birth palsy; I can lift my arm above shoulder level.", "brachial_plexus_erb", "mallet_4"),
    ("Parkinson's disease with moderate rigidity in my arms.", "parkinsons_rigidity", "moderate"),
    ("Early Parkinson's, slight stiffness.", "parkinsons_rigidity", "mild"),
    ("Advanced Parkinson disease with severe rigidity.", "parkinsons_rigidity", "severe"),
    ("Duchenne muscular dystrophy; I still walk and can raise my arms overhead.", "duchenne_md", "brooke_1"),
    ("Boy with DMD in a wheelchair who cannot raise his hands above his head.", "duchenne_md", "brooke_3"),
    ("Rheumatoid arthritis for many years with joint damage in the shoulder and elbow.",
     "rheumatoid_arthritis", "severe"),
    ("Recently diagnosed with RA, mild shoulder pain.", "rheumatoid_arthritis", "mild"),
    ("Rheumatoid arthritis affecting my elbows.", "rheumatoid_arthritis", "moderate"),
    ("Broke my shoulder (proximal humerus) and just came out of the sling at six weeks.",
     "proximal_humerus_fracture", "six_weeks"),
    ("Proximal humeral fracture three months ago, treated in a sling.", "proximal_humerus_fracture", "three_months"),
    ("Fractured humerus near the shoulder a year ago.", "proximal_humerus_fracture", "one_year"),
    ("Healthy 30-year-old office worker.", "normal", "young_adult"),
    ("Retired, 78 years old, no problems with my arms.", "normal", "older_adult"),
    ("I am 52 and have no impairments.", "normal", "middle_aged"),
]


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..envelopes import DEFAULT_DATA_DIR

    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--data-dir", type=Path, default=DEFAULT_DATA_DIR,
                   help="learning-rom .mat files for the real arms (default: %(default)s)")
    p.add_argument("--no-real", action="store_true", help="leave out the real arms")
    p.add_argument("--quick", action="store_true", help="smoke run: the first 8 held-out descriptions "
                   "and the real arms")
    p.add_argument("--resume", action="store_true", help="continue the rows in --out")
    p.add_argument("--llm-url", default=None, help="OpenAI-compatible endpoint (default: off; "
                   "or set REACH_DRAKE_LLM_URL)")
    p.add_argument("--llm-model", default=None, help="model name for --llm-url")


def _items(args):
    """[(key, subset, text, truth (4, 2) deg or None, label)]; real truths filled later."""
    held = HELD_OUT[:8] if args.quick else HELD_OUT
    items = [(f"kb:{i:02d}", "kb", t, None, f"{c}/{s}") for i, (t, c, s) in enumerate(held)]
    if not args.no_real:
        from ..results import UserError
        from . import real_recordings

        if not Path(args.data_dir).is_dir():
            raise UserError(f"--data-dir {args.data_dir} is not a folder (learning-rom .mat files); "
                            "use --no-real to leave the real arms out")
        for r in real_recordings(args.data_dir)[0]:  # an unreadable file is printed and left out
            side = {"L": "left", "R": "right"}[r.side]
            text = (f"a brace emulating hemiplegia on the {side} arm" if r.condition == "impaired"
                    else f"a healthy adult, no impairment, {side} arm")
            truth = np.stack([np.percentile(np.rad2deg(r.q), PERCENTILES[0], axis=0),
                              np.percentile(np.rad2deg(r.q), PERCENTILES[1], axis=0)], axis=1)
            items.append((f"real:{r.name}", "real", text, truth, r.name))
    return items


def _summary(rows: list[dict]) -> dict:
    if not rows:
        return {"per_joint": {}, "n": 0}
    err = np.array([r["error_deg"] for r in rows])  # (n, 4, 2)
    per = {j: {"lower_mse": float(np.mean(err[:, i, 0] ** 2)), "upper_mse": float(np.mean(err[:, i, 1] ** 2)),
               "lower_rmse": float(np.sqrt(np.mean(err[:, i, 0] ** 2))),
               "upper_rmse": float(np.sqrt(np.mean(err[:, i, 1] ** 2)))}
           for i, j in enumerate(JOINT_NAMES)}
    return {"per_joint": per, "n": len(rows),
            "condition_accuracy": (float(np.mean([r["condition_correct"] for r in rows if r["condition_correct"]
                                                  is not None]))
                                   if any(r["condition_correct"] is not None for r in rows) else None)}


def run(args) -> int:
    from ..results import UserError

    try:
        return _run(args)
    except UserError as e:
        print(f"reach-drake study rom-text: error: {e}", file=sys.stderr)
        return 2


def _run(args) -> int:
    from ..knowledge import estimate_rom, load_knowledge_base
    from ..knowledge.reasoner import LLMBackend, condition_bounds
    from ..results import ResultsRun, UserError, atomic_write_text

    t0 = time.time()
    kb = load_knowledge_base()
    backend = None
    if args.llm_url:
        try:
            backend = LLMBackend(args.llm_url, args.llm_model or "")
        except ValueError as e:
            raise UserError(str(e)) from None
    else:
        backend = LLMBackend.from_env()
    items = _items(args)
    config = {"kb_version": kb.version, "n_propositions": kb.count(), "quick": bool(args.quick),
              "real": not args.no_real, "percentiles": PERCENTILES,
              "backend": None if backend is None else backend.model, "items": [i[0] for i in items]}
    run_ = ResultsRun(args.out, command="study rom-text", config=config, resume=bool(args.resume))
    for key, subset, text, truth, label in items:
        if run_.done(key):
            continue
        est = estimate_rom(text, kb, backend=backend)
        if subset == "kb":
            cond, stage = label.split("/")
            lo, up, _, _ = condition_bounds(kb, cond, kb.stages(cond)[stage])
            truth = np.stack([lo, up], axis=1)
            correct = cond in [c["condition"] for c in est.conditions]
        else:
            correct = "stroke_hemiparesis" in [c["condition"] for c in est.conditions] if "impaired" in label \
                else "normal" in [c["condition"] for c in est.conditions]
        pred = est.bounds_deg
        run_.add(key, {"subset": subset, "text": text, "label": label, "truth_deg": truth.tolist(),
                       "pred_deg": pred.tolist(), "error_deg": (pred - truth).tolist(),
                       "conditions": est.conditions, "cues": est.cues, "warnings": est.warnings,
                       "matched": est.matched, "backend": est.backend, "condition_correct": bool(correct)})
    rows = [run_.get(k) for k, *_ in items]
    res = _summary(rows)
    res["subsets"] = {s: _summary([r for r in rows if r["subset"] == s]) for s in ("kb", "real")}
    res["units"] = "deg^2 (MSE), deg (RMSE)"
    res["paper_table_iii_mse"] = {"shoulder_flexion": [29.06, 24.94], "shoulder_abduction": [11.77, 20.93],
                                  "shoulder_rotation": [12.12, 10.08], "elbow_flexion": [27.18, 25.84],
                                  "note": "paper's Table III (lower, upper), LLM on real stroke patients; "
                                          "units not stated"}
    res["rows"] = {k: run_.get(k) for k, *_ in items}
    res["wall_time_s"] = time.time() - t0
    run_.write(res, complete=True, total=len(items))
    lines = ["key,subset,label,text,condition_correct," + ",".join(
        f"{j}_{b}_{w}" for j in JOINT_NAMES for b in ("lower", "upper") for w in ("pred", "truth"))]
    for key, *_ in items:
        r = run_.get(key)
        vals = [f"{r[w + '_deg'][i][b]:.2f}" for i in range(4) for b in range(2) for w in ("pred", "truth")]
        text = r["text"].replace('"', "'")
        lines.append(f'{key},{r["subset"]},{r["label"]},"{text}",{int(r["condition_correct"])},' + ",".join(vals))
    atomic_write_text(Path(args.out) / "rom_text.csv", "\n".join(lines) + "\n")
    summ = ["subset,joint,lower_mse,upper_mse,lower_rmse,upper_rmse,n"]
    for name, s in [("all", res)] + list(res["subsets"].items()):
        for j, v in s["per_joint"].items():
            summ.append(f"{name},{j},{v['lower_mse']:.2f},{v['upper_mse']:.2f},{v['lower_rmse']:.2f},"
                        f"{v['upper_rmse']:.2f},{s['n']}")
    atomic_write_text(Path(args.out) / "rom_text_summary.csv", "\n".join(summ) + "\n")
    print(f"{res['n']} descriptions ({res['subsets']['kb']['n']} held-out phrasings, "
          f"{res['subsets']['real']['n']} real arms); condition recognised: "
          f"{res['condition_accuracy']:.2f}")
    print(f"{'joint':<20}{'lower MSE':>12}{'upper MSE':>12}   (deg^2; kb / real subsets in results.json)")
    for j, v in res["per_joint"].items():
        print(f"{j:<20}{v['lower_mse']:>12.1f}{v['upper_mse']:>12.1f}")
    print(f"wrote {Path(args.out) / 'results.json'} in {time.time() - t0:.1f} s")
    return 0
