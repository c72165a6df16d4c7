"""``reach-drake study sandwich``: the simulated sandwich-making user study (Fig. 6c analog).

Each participant is one Drake Diagram (:mod:`reach_drake.task_scenario`): calibration
by ``session.num_queries`` active queries from a uniform prior, then the four-ingredient
task under every condition -- under-predict, over-predict, always-help, just-right in a
counterbalanced order (balanced Latin square over participants), then conservative as a
fifth, reported separately. Participants are generated test users (population index i
of the scenario's test seed) with a band tension and strength drawn from the key
(seed, i): tension uniform in [0.5, 2.0], strength scale uniform in [0.7, 1.0].

Measures per participant and condition (all from the simulation):

* ``success``: items retrieved (of 4; of 2 with ``--quick``).
* ``over_assistance``: items the robot moved although the person could reach them where
  they were (ground truth: body.choose_posture of the participant's TRUE capability).
* ``under_assistance``: failed attempts at items the condition's estimate predicted
  reachable where the person tried them.
* ``engagement``: mean over the 4 items of the share of the item's final approach done
  by the person's own reach, d_person / (d_person + d_robot), d_person the distance from
  the hand at rest to the item's hand goal, d_robot how far the robot carried the item
  (0 when left); 0 for an item not retrieved.
* ``workload``: sum over the items of the time integral over the person's attempts of
  sum_j (tau_j / tau_max_j)^2 [s], tau the motor controller's joint torques and tau_max
  the participant's strength in that direction.

Statistics over the four main conditions (complete participants only): Friedman
chi-square with Kendall's W and a permutation p-value (condition labels shuffled within
participants, 10,000 draws of a seeded generator), Wilcoxon signed-rank post hoc with
Holm's correction.

``OUT/results.json``: ``{"conditions", "participants", "measures": {MEASURE: {CONDITION:
{"mean", "median", "values"}}}, "friedman": {MEASURE: {"chi2", "p", "p_permutation",
"kendall_w"}}, "posthoc": {MEASURE: {"A_vs_B": p_holm}}, "wall_time_s"}`` plus the
ResultsRun markers; ``OUT/rows.csv`` (one line per participant, condition and item) and
``OUT/sandwich.png``.

Start check (a wedged arm would start every later reach from the wrong place): per
item ``start_from_rest_max_rad`` (the largest joint difference of the measured posture
from rest when one of its attempts started) and ``off_rest_attempts`` (attempts that
started more than ``start_check.OFF_REST_RAD`` = 0.2 rad off rest), per row
``calibration.start_check`` and ``task_start_check``, and the study's totals in
``OUT/start_check.json`` (:func:`study_start_check`; results.json keeps exactly the
issue's keys); a warning is printed when any attempt started off rest.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

from ..assistance import Table

MAIN_CONDITIONS = ("under-predict", "over-predict", "always-help", "just-right")
EXTRA_CONDITIONS = ("conservative",)
CONDITIONS = MAIN_CONDITIONS + EXTRA_CONDITIONS
MEASURES = ("success", "over_assistance", "under_assistance", "engagement", "workload")
#: The posterior statistics use at most this many members (the highest-weight ones
#: within 99.9% of the mass, renormalised): a cap on the cost of a decision with a flat
#: early posterior (assistance.py's docstring; ``reach-drake bench assistance``).
MAX_MEMBERS = 500
#: Environment variable naming participant indices (comma-separated) whose simulation
#: is made to fail (for testing the study's failure handling).
FAULT_ENV = "REACH_DRAKE_SANDWICH_FAULT"
MAX_SIM_TIME = 2000.0
#: Where items may be put: the table top less 0.10 m at every edge (the items' footprint,
#: up to 0.05 m in radius, plus a margin: an item released at the edge can topple off).
TASK_TABLE = Table(margin=0.10)
#: --quick: calibration queries and items (one inside, one beyond a typical reach).
QUICK_QUERIES = 2
QUICK_ITEMS = ("bread", "mustard")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--participants", type=int, default=None, metavar="N",
                   help="simulated participants (default 10; --quick: 2)")
    p.add_argument("--seed", type=int, default=0, help="study seed (participants' tensions, strengths, noise)")
    p.add_argument("--quick", action="store_true",
                   help="a short run: 2 participants, 2 calibration queries, 2 items (bread, mustard)")
    p.add_argument("--scenario", type=Path, default=None,
                   help="scenario YAML (default diagrams/sandwich.yaml)")
    p.add_argument("--record-one", type=Path, default=None, metavar="FILE.html",
                   help="record participant 0's whole session in Meshcat as one HTML file")
    p.add_argument("--workers", type=int, default=0, help="local worker processes (0: in-process)")
    p.add_argument("--ray", default=None, metavar="ADDRESS", help="run participants on a Ray cluster")
    p.add_argument("--resume", action="store_true", help="continue the rows in OUT")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")


# ------------------------------------------------------------------ decisions
def make_decide(model, profile, pool):
    """The AssistancePlanner's pure decision ``decide(condition, p_W, weights)``:
    :func:`reach_drake.assistance.plan_placement` of the condition's policy on the
    posterior (:class:`~reach_drake.assistance.PosteriorField` of the bank's decoded
    fields and the belief's weights, the highest-weight members within 99.9% of the
    mass, at most :data:`MAX_MEMBERS`), for the participant's body, on the task's table
    (:data:`TASK_TABLE`)."""
    from ..assistance import PosteriorField, plan_placement

    params = model.decode()

    def decide(condition, p_W, weights):
        estimate = PosteriorField.from_weights(params, np.asarray(weights, dtype=float),
                                               max_members=MAX_MEMBERS)
        placement = plan_placement(condition.replace("-", "_"), np.asarray(p_W, dtype=float), estimate,
                                   person=profile.body, table=TASK_TABLE)
        return placement.move, placement.target_p_W, placement.predicted_reachable

    return decide


# ------------------------------------------------------------------ participants
def latin_square_order(i: int) -> list[str]:
    """Balanced Latin square row i (mod 4) of the four main conditions, then conservative."""
    n = len(MAIN_CONDITIONS)
    first = [0, 1, n - 1, 2]  # Williams design for n = 4: 0, 1, 3, 2
    row = [(first[j] + i) % n for j in range(n)]
    return [MAIN_CONDITIONS[k] for k in row] + list(EXTRA_CONDITIONS)


def participant_spec(i: int, seed: int) -> dict:
    rng = np.random.default_rng([seed, i])
    return {"index": i, "band_tension": float(rng.uniform(0.5, 2.0)),
            "strength_scale": float(rng.uniform(0.7, 1.0)), "sensor_seed": int(rng.integers(2**31))}


def _scenario_for(base, spec: dict, *, quick: bool):
    scenario = dataclasses.replace(
        base,
        participant=dataclasses.replace(base.participant, source="population", index=spec["index"],
                                        band_tension=spec["band_tension"],
                                        strength_scale=spec["strength_scale"]),
        sensor=dataclasses.replace(base.sensor, seed=spec["sensor_seed"]))
    if quick:
        scenario = dataclasses.replace(scenario, session=dataclasses.replace(
            scenario.session, num_queries=QUICK_QUERIES))
    return scenario


def run_one(task: dict) -> dict:
    """One participant's whole session -> its row (pure data). Raises on failure. The
    participant's Diagram is released afterwards, also on failure
    (:func:`reach_drake.systems.lifetime.release_python_systems`: pydrake never frees a
    Diagram holding Python systems, so each participant's would otherwise stay alive)."""
    from ..systems.lifetime import released_diagrams

    with released_diagrams() as held:
        return _run_one(task, held)


def _run_one(task: dict, held: list) -> dict:
    from ..body import choose_posture, hand_positions_np
    from ..task_scenario import build_sandwich_diagram, load_sandwich_scenario, make_simulator, run_participant
    from ..systems import task_coordinator as tc
    from ..systems.items import ITEM_NAMES

    spec = task["spec"]
    faults = [s for s in os.environ.get(FAULT_ENV, "").split(",") if s.strip()]
    if str(spec["index"]) in faults:
        raise RuntimeError(f"fault injected for participant {spec['index']} ({FAULT_ENV})")
    base = load_sandwich_scenario(task["scenario"])
    scenario = _scenario_for(base, spec, quick=task["quick"])
    order = latin_square_order(spec["index"])
    meshcat = None
    if task.get("record"):
        from ..systems.visualization import start_meshcat

        meshcat = start_meshcat()
    built = build_sandwich_diagram(scenario, conditions=[CONDITIONS.index(c) for c in order],
                                   policies=list(CONDITIONS), decide_factory=make_decide,
                                   model=_model(scenario.model), meshcat=meshcat,
                                   item_names=QUICK_ITEMS if task["quick"] else ITEM_NAMES)
    held.append(built)
    simulator = make_simulator(built, scenario=scenario)
    if meshcat is not None:
        built.meshcat_visualizer.StartRecording(set_transforms_while_recording=False)
    out = run_participant(built, simulator, max_time=MAX_SIM_TIME)
    if meshcat is not None:
        built.meshcat_visualizer.StopRecording()
        built.meshcat_visualizer.PublishRecording()
        from ..results import atomic_write_text

        atomic_write_text(task["record"], meshcat.StaticHtml())
    profile = built.profile
    p_rest = hand_positions_np(profile.band.rest[None], body=profile.body)[0]
    coordinator = built.task
    items = []
    for r in out["records"]:
        k = int(r[tc.R_ITEM])
        start_goal = coordinator.hand_goal_of(k, r[tc.R_START])
        final_goal = coordinator.hand_goal_of(k, r[tc.R_FINAL])
        truly = bool(choose_posture(profile, start_goal, q_from=profile.band.rest).reachable)
        moved = bool(r[tc.R_MOVED] == 1)
        d_robot = float(np.linalg.norm(r[tc.R_FINAL][:2] - r[tc.R_START][:2])) if moved else 0.0
        d_person = float(np.linalg.norm(final_goal - p_rest))
        success = bool(r[tc.R_SUCCESS] == 1)
        items.append({
            "condition": order[int(r[tc.R_COND])], "item": built.items.names[k],
            "moved": moved, "aborted": bool(r[tc.R_ABORT] == 1),
            "truly_reachable_at_start": truly, "predicted_reachable": bool(r[tc.R_PRED] == 1),
            "attempts": int(r[tc.R_ATTEMPTS]), "failed_attempts": int(r[tc.R_FAILS]),
            "success": success, "start": r[tc.R_START].tolist(), "plan": r[tc.R_PLAN].tolist(),
            "final": r[tc.R_FINAL].tolist(), "hand_error_m": float(r[tc.R_HAND_ERR]),
            "d_robot": d_robot, "d_person": d_person,
            "engagement": d_person / (d_person + d_robot) if success and d_person + d_robot > 0 else 0.0,
            "workload": float(r[tc.R_WORK]),
            "start_from_rest_max_rad": float(r[tc.R_START_REST_MAX]) if np.isfinite(r[tc.R_START_REST_MAX])
            else None,
            "off_rest_attempts": int(r[tc.R_OFF_REST]) if np.isfinite(r[tc.R_OFF_REST]) else 0,
        })
    measures = {}
    for c in CONDITIONS:
        rows = [x for x in items if x["condition"] == c]
        measures[c] = {
            "success": float(sum(x["success"] for x in rows)),
            "over_assistance": float(sum(x["moved"] and x["truly_reachable_at_start"] for x in rows)),
            "under_assistance": float(sum(x["failed_attempts"] for x in rows if x["predicted_reachable"])),
            "engagement": float(np.mean([x["engagement"] for x in rows])) if rows else float("nan"),
            "workload": float(sum(x["workload"] for x in rows)),
        }
    calib = out["calibration_trials"]
    from ..start_check import summary as start_summary
    from ..start_check import summary_of_groups

    task_starts = summary_of_groups([x["start_from_rest_max_rad"] for x in items],
                                    [x["attempts"] for x in items], [x["off_rest_attempts"] for x in items])
    return {"participant": spec, "order": order, "about": built.participant,
            "measures": measures, "items": items,
            "calibration": {"queries": len(calib), "reached": int(sum(t["outcome"] for t in calib)),
                            "observed": int(sum(t["observed"] for t in calib)),
                            "start_check": start_summary([t.get("start_from_rest_rad") for t in calib])},
            "task_start_check": task_starts,
            "sim_time_s": out["sim_time"], "wall_time_s": out["wall_time"]}


def _model(path):
    from ..latent.model import load_model_cached

    return load_model_cached(path)


# ------------------------------------------------------------------ statistics
def friedman(X: np.ndarray, *, seed: int = 0) -> dict:
    """:func:`reach_drake.stats.friedman` of X (n, k), reduced to the results fields;
    constant data (no differences at all) is chi2 0, p 1."""
    from .. import stats

    X = np.asarray(X, dtype=float)
    if np.all(X == X[:1, :1]) or np.all(X == X[:, :1]):
        n, k = X.shape
        return {"chi2": 0.0, "p": 1.0, "p_permutation": 1.0, "kendall_w": 0.0}
    f = stats.friedman(X, seed=seed)
    return {k: f[k] for k in ("chi2", "p", "p_permutation", "kendall_w", "permutation_method")}


def posthoc(X: np.ndarray, names) -> dict:
    """Holm-corrected Wilcoxon p per pair, {"A_vs_B": p_holm} (reach_drake.stats)."""
    from .. import stats

    return {pair: v["p_holm"] for pair, v in stats.wilcoxon_posthoc(np.asarray(X, dtype=float), names).items()}


def summarise(rows: list[dict], *, n_total: int, wall: float, tests: bool = True) -> dict:
    good = [r for r in rows if not r.get("failed")]
    # Exactly the keys; conservative (EXTRA_CONDITIONS) appears in "measures"
    # beside the four "conditions" but not in the tests. Failures: see failures_of.
    out = {"conditions": list(MAIN_CONDITIONS), "participants": n_total,
           "measures": {}, "friedman": {}, "posthoc": {}, "wall_time_s": wall}
    for m in MEASURES:
        out["measures"][m] = {}
        for c in CONDITIONS:
            v = [r["measures"][c][m] for r in good]
            out["measures"][m][c] = {"mean": float(np.mean(v)) if v else None,
                                     "median": float(np.median(v)) if v else None, "values": v}
        X = np.array([[r["measures"][c][m] for c in MAIN_CONDITIONS] for r in good], dtype=float)
        if tests and len(good) >= 2:
            out["friedman"][m] = friedman(X, seed=0)
            out["posthoc"][m] = posthoc(X, MAIN_CONDITIONS)
        else:
            out["friedman"][m] = {"chi2": None, "p": None, "p_permutation": None, "kendall_w": None}
            out["posthoc"][m] = {}
    return out


def study_start_check(rows: list[dict]) -> dict:
    """Where the attempts of the participants' rows started (the measured posture against
    rest, ``reach_drake.start_check.summary``): calibration and task attempts, counts
    summed over participants, the largest distance, and who had attempts start off rest."""
    from ..start_check import MEASURED, OFF_REST_RAD, merge

    out = {"threshold_rad": OFF_REST_RAD, "measure": MEASURED}
    for phase, get in (("calibration", lambda r: r["calibration"].get("start_check")),
                       ("task", lambda r: r.get("task_start_check"))):
        merged = merge([get(r) for r in rows], measure=MEASURED)
        out[phase] = {k: merged[k] for k in ("attempts", "off_rest", "max_start_from_rest_rad")}
    total = merge([out["calibration"], out["task"]], measure=MEASURED)
    out.update({k: total[k] for k in ("attempts", "off_rest", "max_start_from_rest_rad")})
    out["participants_off_rest"] = [r["participant"]["index"] for r in rows
                                    if (r["calibration"].get("start_check") or {}).get("off_rest")
                                    or (r.get("task_start_check") or {}).get("off_rest")]
    return out


def failures_of(rows: list[dict]) -> list[dict]:
    """[{"participant", "error"}] of the failed rows (first line of the error)."""
    return [{"participant": r["participant"]["index"], "error": r["error"].splitlines()[0]}
            for r in rows if r.get("failed")]


def write_csv(path: Path, rows: list[dict]) -> None:
    fields = ["participant", "condition", "position_in_order", "item", "moved", "aborted",
              "truly_reachable_at_start", "predicted_reachable", "attempts", "failed_attempts",
              "success", "engagement", "workload", "d_person", "d_robot", "hand_error_m",
              "start_x", "start_y", "final_x", "final_y"]
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in rows:
            if r.get("failed"):
                continue
            for x in r["items"]:
                w.writerow({"participant": r["participant"]["index"], "condition": x["condition"],
                            "position_in_order": r["order"].index(x["condition"]),
                            **{k: x[k] for k in fields if k in x},
                            "start_x": x["start"][0], "start_y": x["start"][1],
                            "final_x": x["final"][0], "final_y": x["final"][1]})
    os.replace(tmp, path)


def plot(path: Path, results: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(MEASURES), figsize=(4 * len(MEASURES), 3.6))
    for ax, m in zip(axes, MEASURES):
        means, errs = [], []
        for c in CONDITIONS:
            v = np.asarray(results["measures"][m][c]["values"], dtype=float)
            means.append(v.mean() if v.size else np.nan)
            errs.append(1.96 * v.std(ddof=1) / np.sqrt(v.size) if v.size > 1 else 0.0)
        colors = ["#c44e52", "#dd8452", "#8172b3", "#55a868", "#4c72b0"]
        ax.bar(range(len(CONDITIONS)), means, yerr=errs, color=colors, capsize=3)
        ax.set_xticks(range(len(CONDITIONS)), CONDITIONS, rotation=35, ha="right", fontsize=8)
        f = results["friedman"].get(m, {})
        title = m.replace("_", " ")
        if f.get("chi2") is not None:
            title += f"\nFriedman chi2={f['chi2']:.2f} p={f['p']:.3g}"
        ax.set_title(title, fontsize=9)
    n = len(results["measures"][MEASURES[0]][CONDITIONS[0]]["values"])
    fig.suptitle(f"Simulated sandwich study (n = {n}); "
                 "mean and 95% CI; conservative is outside the test", fontsize=10)
    fig.tight_layout()
    from ..results import atomic_write_figure

    atomic_write_figure(path, fig, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------ command
def check_study_scenario(scenario, where) -> None:
    """Keys of a sandwich scenario that the study would silently override or not use are
    an error naming the key: its participants are generated (participant.source
    population; it sets index, band tension, strength and the sensor seed itself), and it
    records one participant only through ``--record-one`` (visualization.meshcat /
    record)."""
    from ..results import UserError

    if scenario.participant.source != "population":
        raise UserError(f"{where}: participant.source must be population in a sandwich study "
                        f"(its participants are generated users, chosen by index); got "
                        f"{scenario.participant.source!r}")
    viz = scenario.visualization
    for key in ("meshcat", "record"):
        if getattr(viz, key):
            raise UserError(f"{where}: visualization.{key} is not used by the sandwich study; "
                            "record participant 0 with --record-one FILE.html")


def run(args) -> int:
    from ..results import ResultsRun, UserError, check_writable_file
    from ..task_scenario import DEFAULT_SANDWICH_FILE, load_sandwich_scenario

    try:
        return _run(args)
    except UserError as e:
        print(f"reach-drake study sandwich: error: {e}", file=sys.stderr)
        return 2


def _run(args) -> int:
    from ..executor import run_tasks
    from ..results import ResultsRun, UserError, check_writable_file
    from ..task_scenario import DEFAULT_SANDWICH_FILE, load_sandwich_scenario

    n = args.participants if args.participants is not None else (2 if args.quick else 10)
    if n < 1:
        raise UserError(f"--participants must be >= 1; got {n}")
    if args.workers < 0:
        raise UserError(f"--workers must be >= 0; got {args.workers}")
    scenario_file = Path(args.scenario) if args.scenario is not None else DEFAULT_SANDWICH_FILE
    try:
        base = load_sandwich_scenario(scenario_file)
    except ValueError as e:
        raise UserError(str(e)) from None
    check_study_scenario(base, scenario_file)
    if args.record_one is not None:
        check_writable_file(args.record_one, option="--record-one")
    config = {"participants": n, "seed": args.seed, "quick": bool(args.quick),
              "scenario": scenario_file.read_text(), "conditions": list(CONDITIONS)}
    run_ = ResultsRun(args.out, command="study sandwich", config=config,
                      resume="always" if args.resume else "auto")
    keys = [f"participant_{i}" for i in range(n)]
    tasks = [{"key": k, "spec": participant_spec(i, args.seed), "scenario": str(scenario_file),
              "quick": bool(args.quick),
              "record": str(args.record_one) if (args.record_one is not None and i == 0) else None}
             for i, k in enumerate(keys) if not run_.done(k)]
    start = time.perf_counter()
    progress = None
    if not args.no_progress and sys.stderr.isatty():
        from tqdm import tqdm

        progress = tqdm(total=n, initial=n - len(tasks), desc="participants")

    def write(complete):
        rows = [run_.rows[k] for k in keys if run_.done(k)]
        # The tests only once complete (partial results carry the measures so far).
        results = summarise(rows, n_total=n, wall=time.perf_counter() - start, tests=complete)
        run_.write(results, complete=complete, total=n,
                   failed=sum(1 for r in rows if r.get("failed")),
                   complete_participants=sum(1 for r in rows if not r.get("failed")),
                   failures=failures_of(rows))
        return results, rows

    def on_result(result):
        key = result.key
        row = result.value if result.ok else {"failed": True, "participant": tasks_by_key[key]["spec"],
                                               "error": result.error}
        run_.add(key, row)
        write(False)
        if progress is not None:
            progress.update(1)
        status = "FAILED: " + row["error"] if row.get("failed") else \
            f"{row['sim_time_s']:.0f} s simulated in {row['wall_time_s']:.0f} s"
        print(f"{key}: {status}", file=sys.stderr)
        if not row.get("failed"):
            from ..start_check import warning as start_warning

            warning = start_warning(study_start_check([row]), key)
            if warning:
                print(warning, file=sys.stderr)

    write(False)
    tasks_by_key = {t["key"]: t for t in tasks}
    run_tasks(run_one, [(t["key"], t) for t in tasks], workers=args.workers, ray_address=args.ray,
              progress=False, on_result=on_result)
    results, rows = write(True)
    write_csv(run_.out / "rows.csv", rows)
    # Where the attempts started (results.json keeps exactly the keys, so the
    # study's start check is a file of its own; each row in rows.jsonl has its part).
    from ..results import atomic_write_json

    sc = study_start_check([r for r in rows if not r.get("failed")])
    atomic_write_json(run_.out / "start_check.json", sc)
    if any(not r.get("failed") for r in rows):
        plot(run_.out / "sandwich.png", results)
    if progress is not None:
        progress.close()
    for m in MEASURES:
        line = ", ".join(f"{c} {results['measures'][m][c]['mean']:.2f}" for c in CONDITIONS
                         if results["measures"][m][c]["mean"] is not None)
        f = results["friedman"][m]
        stat = f" | Friedman chi2 {f['chi2']:.2f}, p {f['p']:.3g}, p_perm {f['p_permutation']:.3g}" \
            if f.get("chi2") is not None else ""
        print(f"{m}: {line}{stat}")
    from ..start_check import study_line

    print(study_line(sc))
    print(f"wall time {results['wall_time_s']:.1f} s; results in {run_.out / 'results.json'}")
    return 0
