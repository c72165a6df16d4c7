"""``reach-drake study sandwich --quick``: results files, a faulted trial, resume after a kill."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from reach_drake.cli import main as cli_main
from reach_drake.studies.sandwich import (
    CONDITIONS, FAULT_ENV, MAIN_CONDITIONS, MEASURES, friedman, latin_square_order, posthoc,
)

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def network_unrestricted(monkeypatch):
    monkeypatch.delenv("DRAKE_ALLOW_NETWORK", raising=False)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """Two participants; participant 0's simulation is made to fail."""
    out = tmp_path_factory.mktemp("sandwich")
    os.environ[FAULT_ENV] = "0"
    try:
        assert cli_main(["study", "sandwich", "--quick", "--out", str(out), "--no-progress"]) == 0
    finally:
        del os.environ[FAULT_ENV]
    return out


def test_quick_results_file_has_the_issue_shape(quick_run):
    r = json.loads((quick_run / "results.json").read_text())
    assert r["complete"] is True and r["progress"]["done"] == 2 and r["progress"]["failed"] == 1
    assert r["conditions"] == list(MAIN_CONDITIONS) and r["participants"] == 2
    assert set(r) == {"conditions", "participants", "measures", "friedman", "posthoc", "wall_time_s",
                      "complete", "progress", "config_hash"}
    assert set(r["measures"]) == set(MEASURES)
    for m in MEASURES:
        assert set(r["measures"][m]) == set(CONDITIONS)
        for c in CONDITIONS:
            cell = r["measures"][m][c]
            assert len(cell["values"]) == 1  # the faulted participant is left out
            assert cell["mean"] == pytest.approx(np.mean(cell["values"]))
    assert set(r["friedman"]) == set(MEASURES) and set(r["posthoc"]) == set(MEASURES)
    assert r["wall_time_s"] > 0
    # One item inside reach, one beyond: both retrieved under just-right, the far one moved.
    assert r["measures"]["success"]["just-right"]["values"] == [2.0]
    # always-help moves the bread although it was within reach: over-assistance.
    assert r["measures"]["over_assistance"]["always-help"]["values"][0] >= 1
    assert r["measures"]["over_assistance"]["just-right"]["values"] == [0.0]
    assert (r["measures"]["engagement"]["always-help"]["values"][0]
            < r["measures"]["engagement"]["just-right"]["values"][0])


def test_a_faulted_participant_is_recorded_and_the_study_goes_on(quick_run):
    r = json.loads((quick_run / "results.json").read_text())
    failures = r["progress"]["failures"]
    assert len(failures) == 1 and failures[0]["participant"] == 0
    assert "fault injected" in failures[0]["error"]
    lines = [json.loads(x) for x in (quick_run / "rows.jsonl").read_text().splitlines()[1:]]
    rows = {x["key"]: x["row"] for x in lines}
    assert rows["participant_0"]["failed"] is True
    assert "measures" in rows["participant_1"]


def test_csv_and_chart(quick_run):
    with open(quick_run / "rows.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(CONDITIONS) * 2  # participant 1: 5 conditions x 2 items
    assert {r["condition"] for r in rows} == set(CONDITIONS)
    assert (quick_run / "sandwich.png").stat().st_size > 10_000


def test_resume_after_a_kill_gives_the_uninterrupted_rows(quick_run, tmp_path, kill_after_first_row):
    out = tmp_path / "killed"
    env = dict(os.environ, **{FAULT_ENV: "0"})
    env.pop("DRAKE_ALLOW_NETWORK", None)
    cmd = [sys.executable, "-m", "reach_drake.cli", "study", "sandwich", "--quick", "--out", str(out),
           "--no-progress"]
    rows_file = out / "rows.jsonl"
    kill_after_first_row(cmd, env, rows_file, REPO)  # the first row is durable: kill mid-run
    partial = json.loads((out / "results.json").read_text())
    assert partial["complete"] is False
    subprocess.run(cmd + ["--resume"], cwd=REPO, env=env, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=600)
    keys = [json.loads(x)["key"] for x in rows_file.read_text().splitlines()[1:]]
    assert sorted(keys) == ["participant_0", "participant_1"]  # nothing lost, nothing twice
    resumed = json.loads((out / "results.json").read_text())
    uninterrupted = json.loads((quick_run / "results.json").read_text())
    assert resumed["complete"] is True
    assert resumed["measures"] == uninterrupted["measures"]
    assert resumed["friedman"] == uninterrupted["friedman"]


def test_counterbalanced_order():
    rows = [latin_square_order(i)[:4] for i in range(4)]
    for j in range(4):  # every condition once in every position
        assert sorted(r[j] for r in rows) == sorted(MAIN_CONDITIONS)
    assert all(latin_square_order(i)[4] == "conservative" for i in range(4))


def test_friedman_and_posthoc_on_a_known_table():
    from scipy import stats

    X = np.array([[1, 2, 3, 4], [1, 3, 2, 4], [2, 1, 3, 4], [1, 2, 4, 3], [1, 2, 3, 4.0]])
    f = friedman(X)
    expected = stats.friedmanchisquare(*X.T)
    assert f["chi2"] == pytest.approx(expected.statistic)
    assert f["p"] == pytest.approx(expected.pvalue)
    assert 0 < f["p_permutation"] < 0.05 and f["kendall_w"] == pytest.approx(f["chi2"] / (5 * 3))
    flat = friedman(np.ones((5, 4)))
    assert flat["chi2"] == 0 and flat["p"] == 1.0
    holm = posthoc(X, ["a", "b", "c", "d"])
    assert set(holm) == {"a_vs_b", "a_vs_c", "a_vs_d", "b_vs_c", "b_vs_d", "c_vs_d"}
    assert all(0 < p <= 1 for p in holm.values())


@pytest.mark.slow  # two more quick studies (~3 CPU-minutes)
def test_the_process_pool_gives_the_in_process_results(tmp_path):
    a, b = tmp_path / "inproc", tmp_path / "pool"
    assert cli_main(["study", "sandwich", "--quick", "--out", str(a), "--no-progress"]) == 0
    assert cli_main(["study", "sandwich", "--quick", "--out", str(b), "--workers", "2", "--no-progress"]) == 0
    ra, rb = (json.loads((d / "results.json").read_text()) for d in (a, b))
    assert ra["measures"] == rb["measures"] and ra["friedman"] == rb["friedman"]


def test_the_task_records_how_far_from_rest_each_items_reaches_started():
    """TaskCoordinator alone, driven port by port: the first attempt starts at rest
    (~0); the measured posture then stays at the reach's end (a wedged arm), so the
    second attempt starts after rest_timeout ~0.6 rad off rest and is counted."""
    from pydrake.systems.analysis import Simulator

    from reach_drake.systems.coordinator import OFF_REST_RAD
    from reach_drake.systems.task_coordinator import (R_ATTEMPTS, R_OFF_REST, R_START_REST_MAX, TaskConfig,
                                                      TaskCoordinator)

    rest, q_star = np.deg2rad([10.0, 10.0, 0.0, 95.0]), np.deg2rad([20.0, 40.0, 0.0, 60.0])
    item = np.array([0.5, -0.2, 0.75])
    goal = item + [0.0, 0.0, 0.02 + 0.03]
    system = TaskCoordinator(config=TaskConfig(rest_timeout=0.5), conditions=[0], item_names=["bread"],
                             item_half_heights=[0.02], rest=rest, home_p_W=np.array([0.8, -0.2, 1.2]),
                             choose_posture=lambda g: q_star,
                             hand_position=lambda q: goal if np.allclose(q, q_star, atol=1e-3) else goal + 0.3,
                             strength_upper=np.full(4, 50.0), strength_lower=np.full(4, -50.0))
    simulator = Simulator(system)
    context = simulator.get_mutable_context()
    fixed = {"calibration_done": [1.0], "calibration_panda_command": np.zeros(4), "calibration_human_target": rest,
             "measured_q": rest, "presenting": [0.0], "ik_success": [1.0], "command_id": [0.0],
             "placement": np.zeros(6), "item_positions": item, "tcp_position": np.zeros(3),
             "human_actuation": np.zeros(4)}
    for name, value in fixed.items():
        system.GetInputPort(name).FixValue(context, np.asarray(value, dtype=float))

    def run_until(phase):
        while system.phase(context) != phase:
            assert context.get_time() < 20.0, system.phase(context)
            simulator.AdvanceTo(context.get_time() + 0.04)

    run_until("plan")
    request = system.placement_request_output.Eval(context)
    system.GetInputPort("placement").FixValue(context, np.r_[0.0, request[:3], 1.0, request[4]])  # leave it
    run_until("attempt")
    (row,) = system.records(context)
    assert row[R_START_REST_MAX] < 1e-9 and row[R_OFF_REST] == 0  # from rest
    run_until("rest")  # judged a miss (measured still at rest)
    system.GetInputPort("measured_q").FixValue(context, q_star)  # the arm stays out there
    run_until("done")
    (row,) = system.records(context)
    assert row[R_ATTEMPTS] == 2 and row[R_OFF_REST] == 1
    assert row[R_START_REST_MAX] == pytest.approx(np.max(np.abs(q_star - rest))) and row[R_START_REST_MAX] > OFF_REST_RAD


def test_quick_results_record_where_the_attempts_started(quick_run):
    sc = json.loads((quick_run / "start_check.json").read_text())
    assert sc["threshold_rad"] == 0.2 and sc["attempts"] > 0
    assert sc["calibration"]["attempts"] == 2 and sc["task"]["attempts"] >= 2 * 5  # 2 items x 5 conditions
    assert sc["off_rest"] == 0 and sc["participants_off_rest"] == [] and sc["max_start_from_rest_rad"] < 0.2
    rows = [json.loads(line) for line in (quick_run / "rows.jsonl").read_text().splitlines()[1:]]
    good = [x["row"] for x in rows if not x["row"].get("failed")]
    assert len(good) == 1
    for item in good[0]["items"]:
        assert 0.0 <= item["start_from_rest_max_rad"] < 0.2 and item["off_rest_attempts"] == 0


def test_the_sandwich_diagram_takes_the_reference_users_when_the_scenario_asks():
    """The sandwich Diagram builds its calibration with the calibration Diagram's
    add_calibration, so ``references.enabled`` adds the reference users to its bank
    (before, the sandwich builder had its own copy that ignored the key); the
    assistance planner's posterior covers them."""
    import dataclasses

    from reach_drake.latent import load_model
    from reach_drake.references import load_references
    from reach_drake.studies.sandwich import make_decide
    from reach_drake.task_scenario import build_sandwich_diagram, load_sandwich_scenario

    base = load_sandwich_scenario()
    n_refs = len(load_references())
    for enabled, extra in ((False, 0), (True, 3 * n_refs)):
        scenario = dataclasses.replace(base, references=dataclasses.replace(
            base.references, enabled=enabled, per_reference=3))
        model = load_model(base.model)
        model.codes = model.codes[:100]
        built = build_sandwich_diagram(scenario, conditions=[0], policies=list(CONDITIONS),
                                       decide_factory=make_decide, model=model, item_names=["bread"])
        assert built.model.num_embeddings == 100 + extra and built.pool.F.shape[0] == 100 + extra
        assert built.assistance.posterior_input.size() == 100 + extra  # the posterior's weights


def test_scenario_keys_the_study_would_override_are_errors(tmp_path, capsys):
    """A sandwich scenario whose participant is not generated, or that asks for Meshcat
    itself, is refused with the key named (the study would override or ignore it), and
    nothing is written."""
    base = (REPO / "diagrams" / "sandwich.yaml").read_text()
    for change, key in (("participant:\n  source: population", "participant.source"),
                        ("visualization:\n  publish_period: 0.1", "visualization.meshcat")):
        bad = base.replace(change, {"participant.source": "participant:\n  source: real\n  envelope: ROM_Subject0_impairedR_Active",
                                    "visualization.meshcat": "visualization:\n  meshcat: true\n  publish_period: 0.1"}[key])
        assert bad != base
        f = tmp_path / f"{key}.yaml"
        f.write_text(bad)
        out = tmp_path / f"out_{key}"
        assert cli_main(["study", "sandwich", "--quick", "--scenario", str(f), "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert key in err and str(f) in err and not out.exists()
