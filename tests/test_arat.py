"""``reach-drake study arat``: the scenario file, the Panda's cube moves in the ARAT Diagram
(table and shelf spot, a recorded failure, the up-front spot exclusion), a --quick run's
results (the envelope contracts, failures agree with the trials, the placement records),
a faulted participant, resume after a kill."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from reach_drake.cli import main as cli_main
from reach_drake.scenario import ScenarioError
from reach_drake.studies.arat import (
    CUBE_HALF, FAULT_ENV, METHODS, arat_belief_config, candidate_goals, clear_of_scene, cube_centre, default_file,
    load_arat_scenario, path_clear, robot_servable, schedule_of, shelf_board_top,
)

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def network_unrestricted(monkeypatch):
    monkeypatch.delenv("DRAKE_ALLOW_NETWORK", raising=False)


def quick_scenario(tmp_path: Path) -> Path:
    """diagrams/arat.yaml with a second --quick participant (0) that the tests fault."""
    text = default_file().read_text().replace("  participants: [1]\n", "  participants: [0, 1]\n")
    assert "participants: [0, 1]" in text
    path = tmp_path / "arat.yaml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """--quick with participants 0 (faulted: its simulation raises) and 1."""
    base = tmp_path_factory.mktemp("arat")
    scenario = quick_scenario(base)
    out = base / "out"
    os.environ[FAULT_ENV] = "0"
    try:
        assert cli_main(["study", "arat", "--quick", "--scenario", str(scenario), "--out", str(out)]) == 0
    finally:
        del os.environ[FAULT_ENV]
    return out, scenario


def test_the_scenario_file_loads_and_bad_keys_are_named(tmp_path):
    s = load_arat_scenario()
    sched = schedule_of(s)
    assert sched[0] < sched[-1] and all(b >= a for a, b in zip(sched, sched[1:]))
    assert s.calibration_queries == 20 and 0 < s.forgetting < 1
    q = load_arat_scenario(quick=True)
    assert q.participants == [1] and len(schedule_of(q)) < len(sched)
    bad = tmp_path / "bad.yaml"
    bad.write_text("schedule:\n  tensons: [1.0, 2.0]\n")
    with pytest.raises(ScenarioError, match=r"bad.yaml: unknown key 'schedule.tensons'"):
        load_arat_scenario(bad)
    bad.write_text("schedule:\n  tensions: [3.0, 1.0]\n  trials: [2, 2]\n")
    with pytest.raises(ScenarioError, match=r"schedule.tensions must rise"):
        load_arat_scenario(bad)
    assert cli_main(["study", "arat", "--scenario", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "o")]) == 2


def test_the_tail_table_is_an_arat_scenario_key(tmp_path):
    """belief_tail_table reaches the session's BeliefConfig: on by default, off from a file,
    and a value that is not a bool is named."""
    on = arat_belief_config(load_arat_scenario())
    assert on.tail_table and on.method == "fast" and on.forgetting == 1.0
    f = tmp_path / "off.yaml"
    f.write_text("belief_tail_table: false\nbelief_method: dense\n")
    off = arat_belief_config(load_arat_scenario(f))
    assert not off.tail_table and off.method == "dense"
    f.write_text("belief_tail_table: maybe\n")
    with pytest.raises(ScenarioError, match=r"belief_tail_table"):
        load_arat_scenario(f)


def test_query_pool_keeps_the_arm_above_the_table():
    s = load_arat_scenario()
    under = np.deg2rad([[10.0, 40.0, 0.0, 0.0]])  # straight arm forward and down: hand in the table
    reach = np.deg2rad([[10.0, 60.0, 0.0, 30.0]])  # forward at shoulder height
    from reach_drake.body import DEFAULT_BODY, hand_positions_np

    assert hand_positions_np(under)[0, 2] < 0.72 and not clear_of_scene(under, s, DEFAULT_BODY)[0]
    assert clear_of_scene(reach, s, DEFAULT_BODY)[0] and path_clear(reach, s, DEFAULT_BODY)[0]


def test_query_pool_keeps_the_fingertips_above_the_table_edge():
    """Participant 2's calibration query 17 (latent-64 ARAT run): hand low in front of the
    body; its palm centre stays in front of the table but the fingertips (the hand's
    collision box, 13.6 cm beyond the palm centre) dip below the top at its front edge on
    the path from rest. In the plant the hand then caught on the edge on the way back to
    rest and stayed wedged there: every later reach started under the table and ended
    ~0.6 m from its shelf goal. Such a posture must not be in the query pool."""
    from reach_drake.body import (DEFAULT_BODY, DEFAULT_REST_POSTURE, P_WTABLE, TABLE_TOP_SIZE,
                                  TABLE_TOP_Z, _chain)
    from reach_drake.space import SPACE

    s = load_arat_scenario()
    wedging = np.array([[-0.289, -0.785, -0.115, 2.094], [0.180, -0.785, -0.115, 2.094],
                        [0.180, -0.785, 0.376, 2.094], [1.118, -0.785, 0.376, 1.745]])
    assert not path_clear(wedging, s, DEFAULT_BODY, rest=DEFAULT_REST_POSTURE).any()
    # every pool posture's path from rest keeps the fingertip above the top where over the table
    grid = SPACE.grid(8)
    keep = grid[path_clear(grid, s, DEFAULT_BODY, rest=DEFAULT_REST_POSTURE)]
    assert 1000 < len(keep) < len(grid)
    for f in np.linspace(0.0, 1.0, 16)[1:]:
        ch = _chain(DEFAULT_REST_POSTURE + f * (keep - DEFAULT_REST_POSTURE), DEFAULT_BODY)
        tip = ch.p_WWrist + DEFAULT_BODY.hand_length * (ch.R_WF @ np.array([0.0, 0.0, -1.0]))
        over = np.all(np.abs(tip[:, :2] - P_WTABLE[:2]) <= np.asarray(TABLE_TOP_SIZE) / 2 + 0.03, axis=1)
        assert np.all(tip[over, 2] >= TABLE_TOP_Z + 0.03 - 1e-9)


@pytest.fixture(scope="module")
def arat_session():
    """A --quick participant's ARAT Diagram (with the Panda) and a fresh Session on it."""
    from reach_drake.belief import BeliefConfig
    from reach_drake.scenario import ParticipantConfig, make_participant
    from reach_drake.studies.arat import Session, _bank, build_arat_diagram

    s = load_arat_scenario(quick=True)
    profile, _ = make_participant(ParticipantConfig(source="population", index=1, seed=s.population_seed,
                                                    strength_scale=s.strength_scale, band_tension=1.0))
    pool, _ = _bank(s, profile.body, rest=profile.band.rest)
    built = build_arat_diagram(s, profile, pool, BeliefConfig(method="fast", forgetting=1.0))
    return s, Session(built, s, seed=1)


def _hand_goal(s, x, y, shelf: bool) -> np.ndarray:
    from reach_drake.body import TABLE_TOP_Z

    z = (s.shelf_position[2] + shelf_board_top()) if shelf else TABLE_TOP_Z
    return np.array([x, y, z + 2 * CUBE_HALF + s.spots.hand_above])


def test_the_panda_carries_the_cube_to_a_shelf_spot_and_a_table_spot_and_it_stays(arat_session):
    s, session = arat_session
    table = cube_centre(_hand_goal(s, 0.75, 0.30, shelf=False), s)
    shelf = cube_centre(_hand_goal(s, 0.52, -0.32, shelf=True), s)
    session.set_cube(table)  # the session's first spot, set directly
    session.simulator.AdvanceTo(session.time + 0.3)
    rest_target = session.built.profile.band.rest
    for plan, support_z in ((shelf, s.shelf_position[2] + shelf_board_top()), (table, 0.72)):
        t0 = session.time
        move = session.move_cube(plan)
        assert move["success"] and move["error"] is None, move
        assert move["error_m"] <= s.robot.placement_tolerance
        assert move["robot_time_s"] == pytest.approx(session.time - t0) and move["robot_time_s"] > 2.0
        rest = session.cube_position()
        assert np.linalg.norm(rest - plan) <= s.robot.placement_tolerance, (rest, plan)
        assert abs(rest[2] - CUBE_HALF - support_z) < 3e-3  # standing on the board / the table: carried
        # the person waited at rest, the robot is parked and lets go
        target = session.built.target.get_source_value(
            session.built.target.GetMyContextFromRoot(session.context)).get_value()
        assert np.allclose(target, rest_target)
        plant = session.built.plant
        pc = plant.GetMyContextFromRoot(session.context)
        q_panda = plant.GetPositions(pc, session.built.panda)
        assert np.max(np.abs(q_panda - session.built.q_park)) < 0.05
        assert session.built.cube.grasped(plant, pc) is None
        session.simulator.AdvanceTo(session.time + 1.0)
        # and stays there (to the contact's creep: a cube set down directly on the table
        # creeps ~0.3 mm/s in this plant too, measured over 10 s)
        assert np.linalg.norm(session.cube_position() - rest) < 3e-3


def test_a_move_the_panda_cannot_finish_is_recorded_not_teleported(arat_session):
    s, session = arat_session
    start = cube_centre(_hand_goal(s, 0.75, 0.30, shelf=False), s)
    session.set_cube(start)
    session.simulator.AdvanceTo(session.time + 0.3)
    under_board = cube_centre(_hand_goal(s, 0.55, -0.25, shelf=False), s)  # no top-down way under the board
    move = session.move_cube(under_board)
    assert not move["success"] and "no IK solution or clear path" in move["error"], move
    assert move["error_m"] > 0.1 and np.allclose(move["rest"], session.cube_position())
    # not put there: the robot put it back down where it picked it up
    assert np.linalg.norm(session.cube_position() - start) < 0.02, session.cube_position()


def test_spots_the_panda_cannot_serve_are_excluded_up_front():
    s = load_arat_scenario(quick=True)
    goals = np.array([_hand_goal(s, 0.75, 0.30, False), _hand_goal(s, 0.52, -0.32, True),
                      _hand_goal(s, 0.55, -0.25, False),   # under the shelf board
                      _hand_goal(s, 0.35, -0.20, False)])  # behind the board, seen from the Panda
    ok, q_park = robot_servable(s, goals)
    assert q_park is not None and ok.tolist() == [True, True, False, False]
    all_goals, on_shelf = candidate_goals(s)
    assert not np.any(np.isclose(all_goals[:, 0], 0.25) & ~on_shelf)  # x 0.25: off the table (edge 0.30)


def test_quick_results_have_the_issue_shape_and_the_envelope_contracts(quick_run):
    out, _ = quick_run
    r = json.loads((out / "results.json").read_text())
    assert r["complete"] is True and r["progress"]["done"] == 2 and r["progress"]["failed"] == 1
    sched = r["schedule"]
    assert sched == schedule_of(load_arat_scenario(quick=True))
    assert set(r["methods"]) == set(METHODS)
    rise = next(i for i in range(1, len(sched)) if sched[i] > sched[i - 1])
    for name, m in r["methods"].items():
        assert {"trials", "volume", "iou", "failures", "time_to_readapt_s"} <= set(m)
        assert isinstance(m["failures"], int) and isinstance(m["time_to_readapt_s"], float)
        assert len(m["trials"]) == len(m["volume"]) == len(m["iou"]) == len(sched)  # one participant left
        assert all(0 <= v <= 1 for v in m["iou"] + m["volume"])
        # failures after the rise are the failed cube attempts of those trials
        assert m["failures"] == sum(1 - a["y"] for t in m["trials"][rise:] for a in t["attempts"])
        # the realised truth predicts the attempts: an attempt mostly succeeds exactly
        # at spots the person reached in the spot selection's simulated attempt at that
        # tension (same motion and judge; the start posture and the sensor noise differ,
        # so a hand ending near the 5 cm tolerance can go either way)
        attempts = [a for t in m["trials"] for a in t["attempts"]]
        agree = [a["y"] == int(a["realised_reachable"]) for a in attempts]
        assert np.mean(agree) >= 0.8
        assert all(a["hand_error_m"] <= 0.05 for a in attempts if a["y"] == 1)
    # The band's rising tension contracts the true envelope: in the static truth ...
    tv = r["truth_volume"]
    assert tv[-1] < 0.5 * tv[0]
    # ... and in attempts: the contracting spots were reached at the first tension and
    # not at the last, in the simulation and in the static truth.
    (p,) = r["participants"]
    spots, t1, tl = p["spots"], str(sched[0]), str(sched[-1])
    assert spots["contracting"] and len(spots["indices"]) == len(spots["goals"])
    for k in range(len(spots["contracting"])):
        assert spots["truth"][t1]["realised"][k] and not spots["truth"][tl]["realised"][k]
        assert spots["truth"][t1]["static"][k] and not spots["truth"][tl]["static"][k]
    # The cube's placements: the first set directly, every later one a Panda move,
    # each recorded with its placement error, robot time and success (a failed one
    # with its error and the recorded fallback).
    for name, m in r["methods"].items():
        moves = [mv for t in m["trials"] for mv in t.get("moves", [])]
        assert moves and moves[0]["kind"] == "initial" and all(mv["kind"] == "robot" for mv in moves[1:])
        robot = moves[1:]
        assert robot, "no Panda move in the quick run"
        for mv in robot:
            assert mv["robot_time_s"] > 0 and mv["error_m"] >= 0
            if mv["success"]:
                assert mv["error"] is None and mv["error_m"] <= 0.02 and mv["fallback"] is None
            else:
                assert mv["error"] and mv["fallback"]
        pl = m["placements"]
        assert pl["moves"] == len(robot) and pl["succeeded"] + pl["failed"] == pl["moves"]
        assert pl["succeeded"] == sum(mv["success"] for mv in robot)
        for t in m["trials"]:  # a move precedes an attempt only when the cube was elsewhere
            assert all(0 <= mv["attempt"] < len(t["attempts"]) for mv in t.get("moves", []))
    assert spots["grid"]["robot_excluded"] > 0 and spots["grid"]["robot_excluded_shelf"] == 0
    c = r["comparison"]["failures"]
    assert c["n"] == 1 and c["mean_difference"] == (r["methods"]["adaptive"]["failures"]
                                                   - r["methods"]["plain"]["failures"])
    assert (out / "arat.png").stat().st_size > 10_000


def test_a_faulted_participant_is_recorded_and_the_study_goes_on(quick_run):
    out, _ = quick_run
    r = json.loads((out / "results.json").read_text())
    (failure,) = r["progress"]["failures"]
    assert failure["participant"] == 0 and "fault injected" in failure["error"]
    rows = {x["key"]: x["row"] for x in map(json.loads, (out / "rows.jsonl").read_text().splitlines()[1:])}
    assert rows["participant_0"]["failed"] is True and "methods" in rows["participant_1"]


def test_resume_after_a_kill_gives_the_uninterrupted_results(quick_run, tmp_path, kill_after_first_row):
    done, scenario = quick_run
    out = tmp_path / "killed"
    env = dict(os.environ, **{FAULT_ENV: "0"})
    env.pop("DRAKE_ALLOW_NETWORK", None)
    cmd = [sys.executable, "-m", "reach_drake.cli", "study", "arat", "--quick", "--scenario", str(scenario),
           "--out", str(out)]
    rows_file = out / "rows.jsonl"
    # killed once participant 0's (failed) row is durable, while participant 1 runs
    kill_after_first_row(cmd, env, rows_file, REPO)
    assert json.loads((out / "results.json").read_text())["complete"] is False
    subprocess.run(cmd + ["--resume"], cwd=REPO, env=env, check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL, timeout=600)
    keys = [json.loads(x)["key"] for x in rows_file.read_text().splitlines()[1:]]
    assert sorted(keys) == ["participant_0", "participant_1"]  # nothing lost, nothing twice
    resumed = json.loads((out / "results.json").read_text())
    uninterrupted = json.loads((done / "results.json").read_text())
    assert resumed["complete"] is True
    for name in METHODS:  # the same seed gives the same results (participant 1 ran again)
        a, b = resumed["methods"][name], uninterrupted["methods"][name]
        assert a["trials"] == b["trials"] and a["failures"] == b["failures"] and a["iou"] == b["iou"]


@pytest.mark.ray
def test_ray_local_mode_gives_the_in_process_results(quick_run, tmp_path):
    """Ray's local cluster runs the same --quick study to the same results (optional
    extra: pip install '.[ray]', then python -m pytest -m ray)."""
    import ray

    done, scenario = quick_run
    out = tmp_path / "ray"
    os.environ[FAULT_ENV] = "0"
    try:
        assert cli_main(["study", "arat", "--quick", "--scenario", str(scenario), "--out", str(out),
                         "--ray", "local", "--workers", "2"]) == 0
    finally:
        del os.environ[FAULT_ENV]
        ray.shutdown()
    a, b = (json.loads((d / "results.json").read_text()) for d in (out, done))
    assert a["progress"]["failures"] == b["progress"]["failures"]
    for name in METHODS:
        assert a["methods"][name]["trials"] == b["methods"][name]["trials"]
        assert a["methods"][name]["volume"] == b["methods"][name]["volume"]


def test_an_attempt_from_rest_starts_at_rest_and_a_wedged_one_is_flagged(arat_session):
    """The start check (Session.start_state) reads the TRUE arm posture and the arm-table
    gap from the plant when the reach starts: ~0 rad and no contact from rest; after the
    posture that wedged participant 2's hand on the table's front edge (see the test
    above; it is no longer in the query pool, attempted here on purpose), the next reach
    starts ~0.5 rad off rest with the arm on the table, and start_check counts it."""
    from reach_drake.studies.arat import OFF_REST_RAD, START_KEYS, Session, start_check, start_warning

    s, fixture_session = arat_session
    session = Session(fixture_session.built, s, seed=2)  # its own Context
    reach = np.deg2rad([10.0, 60.0, 0.0, 30.0])
    session.attempt(reach)
    normal = dict(session.last_start)
    assert set(normal) == set(START_KEYS)
    assert normal["start_from_rest_rad"] < 0.05 and normal["start_from_rest_norm_rad"] < 0.05
    assert normal["start_table_contact"] is False and normal["start_table_gap_m"] > 0.01
    session.attempt(reach)  # back at rest after a clear reach
    assert session.last_start["start_from_rest_rad"] < 0.05
    session.attempt(np.array([-0.289, -0.785, -0.115, 2.094]))  # the wedging posture
    session.attempt(reach)
    wedged = dict(session.last_start)
    assert wedged["start_from_rest_rad"] > OFF_REST_RAD and wedged["start_table_contact"] is True
    check = start_check([{"attempt": 0, **normal}, {"attempt": 1, **wedged},
                         {"attempt": 2, "start_from_rest_rad": None}])  # never attempted: skipped
    assert check["attempts"] == 2 and check["off_rest"] == 1 and check["in_table_contact"] == 1
    assert check["off_rest_events"][0]["attempt"] == 1
    assert check["max_start_from_rest_rad"] == wedged["start_from_rest_rad"]
    assert "1 of 2 attempts" in start_warning(check, "participant_1")
    assert start_warning(start_check([normal]), "participant_1") is None


def test_the_rest_phase_waits_for_the_arm_to_get_back():
    """A return from a far posture takes longer than rest_time (1.875 max|dq| /
    peak_speed: 1.76 s from participant 6's 171 deg of abduction, a calibration query of
    the full study). The rest phase now lasts until every measured joint is within
    rest_tolerance_deg of rest (at most rest_timeout); cut to rest_time, the next reach
    starts half a radian off rest, as 8 of the study's calibration queries did."""
    import dataclasses

    from reach_drake.belief import BeliefConfig
    from reach_drake.scenario import ParticipantConfig, make_participant
    from reach_drake.studies.arat import OFF_REST_RAD, Session, _bank, build_arat_diagram

    s = load_arat_scenario(quick=True)
    profile, _ = make_participant(ParticipantConfig(source="population", index=6, seed=s.population_seed,
                                                    strength_scale=s.strength_scale, band_tension=1.0))
    pool, _ = _bank(s, profile.body, rest=profile.band.rest)
    built = build_arat_diagram(s, profile, pool, BeliefConfig(method="fast", forgetting=1.0))
    far, near = np.array([2.99, 0.79, -0.61, 1.4]), np.deg2rad([10.0, 60.0, 0.0, 30.0])
    starts = {}
    for name, sc in (("waited", s), ("cut", dataclasses.replace(s, rest_timeout=s.rest_time))):
        session = Session(built, sc, seed=2)
        reached = session.attempt(far)
        assert 1.875 * np.max(np.abs(reached - profile.band.rest)) / sc.peak_speed > sc.rest_time
        session.attempt(near)
        starts[name] = session.last_start["start_from_rest_rad"]
    assert starts["waited"] <= np.deg2rad(s.rest_tolerance_deg)
    assert starts["cut"] > OFF_REST_RAD
    with pytest.raises(ValueError, match="rest_timeout >= rest_time"):
        load_arat_scenario_from_text("rest_time: 2.0\nrest_timeout: 1.0\n")


def load_arat_scenario_from_text(text: str):
    import tempfile

    from reach_drake.studies.arat import default_file

    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "arat.yaml"
        f.write_text(default_file().read_text() + text)
        return load_arat_scenario(f)


def test_study_start_check_merges_the_phases_and_names_the_participants():
    from reach_drake.studies.arat import start_check, study_start_check

    def ev(d, p):
        return {"participant": p, "start_from_rest_rad": d, "start_from_rest_norm_rad": d,
                "start_table_gap_m": 0.03, "start_table_contact": False}

    rows = [{"participant": p, "spots": {"start_check": start_check([ev(0.0, p)])},
             "calibration": {"start_check": start_check([ev(0.01, p), ev(0.5 if p == 3 else 0.0, p)])},
             "methods": {m: {"start_check": start_check([ev(0.02, p)])} for m in METHODS}}
            for p in (1, 3)]
    rows.append({"participant": 4, "failed": True, "error": "x"})
    sc = study_start_check(rows)
    assert sc["attempts"] == 2 * (1 + 2 + len(METHODS)) and sc["off_rest"] == 1
    assert sc["participants_off_rest"] == [3] and sc["calibration"]["off_rest"] == 1
    assert sc["max_start_from_rest_rad"] == 0.5 and sc["methods"]["plain"]["off_rest"] == 0


def test_quick_results_record_where_every_attempt_started(quick_run):
    out, _ = quick_run
    r = json.loads((out / "results.json").read_text())
    sc = r["start_check"]
    assert sc["threshold_rad"] == 0.2 and sc["off_rest"] == 0 and sc["participants_off_rest"] == []
    assert sc["attempts"] > 0 and sc["max_start_from_rest_rad"] < 0.2
    n = 0
    for m in r["methods"].values():
        for t in m["trials"]:
            for a in t["attempts"]:
                assert 0.0 <= a["start_from_rest_rad"] < 0.2 and a["start_table_contact"] is False
                n += 1
    queries = sum(q.get("start_from_rest_rad") is not None
                  for m in r["methods"].values() for t in m["trials"] for q in t.get("queries", []))
    assert n + queries == sum(sc["methods"][name]["attempts"] for name in METHODS)


def test_a_released_diagram_lets_go_of_what_its_python_systems_held():
    """pydrake keeps a Diagram's Python systems alive for good (their callbacks); after
    release_python_systems, what they referred to (here an array standing in for a
    participant's pool) is freed."""
    import gc
    import weakref

    from pydrake.systems.framework import DiagramBuilder

    from reach_drake.body import DEFAULT_REST_POSTURE
    from reach_drake.studies.arat import release_python_systems
    from reach_drake.systems.coordinator import StudyCoordinator

    builder = DiagramBuilder()
    system = builder.AddSystem(StudyCoordinator(rest=DEFAULT_REST_POSTURE))
    big = np.zeros(1000)
    system.held = big
    ref = weakref.ref(big)
    diagram = builder.Build()
    del big
    assert release_python_systems(diagram) == 1 and not system.__dict__
    del system, diagram, builder
    gc.collect()
    assert ref() is None


def test_released_diagrams_releases_on_the_way_out_even_after_an_error():
    """The context every per-session loop uses (ARAT, sandwich, calibrate.run_session)."""
    from types import SimpleNamespace

    from pydrake.systems.framework import DiagramBuilder

    from reach_drake.body import DEFAULT_REST_POSTURE
    from reach_drake.systems.coordinator import StudyCoordinator
    from reach_drake.systems.lifetime import released_diagrams

    builder = DiagramBuilder()
    system = builder.AddSystem(StudyCoordinator(rest=DEFAULT_REST_POSTURE))
    system.held = np.zeros(10)
    built = SimpleNamespace(diagram=builder.Build())
    with pytest.raises(RuntimeError, match="session failed"):
        with released_diagrams() as held:
            held.append(built)
            assert system.__dict__  # still usable inside the block
            raise RuntimeError("session failed")
    assert not system.__dict__ and not held
