"""StudyCoordinator's trial state machine in a tiny diagram with fake planner, robot and arm."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.primitives import Demultiplexer

from reach_drake.systems.coordinator import (
    END_BUDGET,
    END_NO_CANDIDATE,
    END_REASONS,
    END_UNPRESENTED,
    MAX_QUERIES,
    CoordinatorConfig,
    StudyCoordinator,
)
from reach_drake.systems.human import DEFAULT_REST_POSTURE, hand_positions_np
from reach_drake.systems.visualization import ReachOutcomes

deg = np.deg2rad
QUERIES = deg([[40, 60, 0, 60], [20, 150, 30, 20], [60, 90, -20, 90], [30, 45, 10, 100]])
UNREACHABLE = 1  # the arm stops 20 deg short of query 1


class ScriptedPlanner(LeafSystem):
    """Answers request k with QUERIES[(k - 1) % 4] (as the QueryPlanner's ports); from
    request ``left + 1`` on with NaN (the QueryPlanner's "no eligible candidate left")."""

    def __init__(self, left=np.inf):
        super().__init__()
        self.left = left
        self.request_input = self.DeclareVectorInputPort("request", 1)
        self._q = self.DeclareDiscreteState(np.full(4, np.nan))
        self._id = self.DeclareDiscreteState(1)
        self._h = self.DeclareDiscreteState([0.5])
        self.query_output = self.DeclareStateOutputPort("query", self._q)
        self.query_id_output = self.DeclareStateOutputPort("query_id", self._id)
        self.query_entropy_output = self.DeclareStateOutputPort("query_entropy", self._h)
        self.DeclarePeriodicDiscreteUpdateEvent(0.04, 0.02, self._update)

    def _update(self, context, state):
        k = self.request_input.Eval(context)[0]
        if k == context.get_discrete_state(self._id).get_value()[0]:
            return EventStatus.DidNothing()
        state.set_value(self._q, QUERIES[(int(k) - 1) % len(QUERIES)] if k <= self.left
                        else np.full(4, np.nan))
        state.set_value(self._id, [k])


class FakePanda(LeafSystem):
    """The PandaController's status ports: IK fails for the command ids in ``fail``;
    other targets are presented ``delay`` s after their command (never if inf)."""

    def __init__(self, *, fail=(), delay=0.3):
        super().__init__()
        self.fail, self.delay = set(fail), delay
        self.command_input = self.DeclareVectorInputPort("command", 4)
        self._presenting = self.DeclareDiscreteState(1)
        self._ik = self.DeclareDiscreteState(1)
        self._id = self.DeclareDiscreteState(1)
        self._t = self.DeclareDiscreteState(1)
        self.presenting_output = self.DeclareStateOutputPort("presenting", self._presenting)
        self.ik_success_output = self.DeclareStateOutputPort("ik_success", self._ik)
        self.command_id_output = self.DeclareStateOutputPort("command_id", self._id)
        self.commands = []
        self.DeclarePeriodicDiscreteUpdateEvent(0.02, 0.0, self._update)

    def _update(self, context, state):
        command = self.command_input.Eval(context)
        t = context.get_time()
        if command[3] != context.get_discrete_state(self._id).get_value()[0] and command[3] != 0:
            self.commands.append(command.copy())
            state.set_value(self._id, [command[3]])
            state.set_value(self._ik, [0.0 if int(command[3]) in self.fail else 1.0])
            state.set_value(self._presenting, [0.0])
            state.set_value(self._t, [t])
            return
        if context.get_discrete_state(self._ik).get_value()[0] == 1:
            ready = t - context.get_discrete_state(self._t).get_value()[0] >= self.delay
            state.set_value(self._presenting, [float(ready)])


class FakeArm(LeafSystem):
    """A noiseless 'sensor' of an arm that moves toward its target at 3 rad/s and stops
    20 deg short (on shoulder flexion) of query UNREACHABLE."""

    def __init__(self):
        super().__init__()
        self.target_input = self.DeclareVectorInputPort("target", 4)
        self._q = self.DeclareDiscreteState(DEFAULT_REST_POSTURE.copy())
        self.measured_q_output = self.DeclareStateOutputPort("measured_q", self._q)
        self.DeclarePeriodicDiscreteUpdateEvent(1 / 30, 0.0, self._update)

    def _update(self, context, state):
        target = self.target_input.Eval(context).copy()
        if np.allclose(target, QUERIES[UNREACHABLE]):
            target[1] -= deg(20)
        q = context.get_discrete_state(self._q).get_value()
        step = np.clip(target - q, -0.1, 0.1)
        state.set_value(self._q, q + step)


def build(config, panda, planner=None, arm=None):
    builder = DiagramBuilder()
    coordinator = builder.AddSystem(StudyCoordinator(config=config, rest=DEFAULT_REST_POSTURE))
    planner = builder.AddSystem(planner if planner is not None else ScriptedPlanner())
    panda = builder.AddSystem(panda)
    arm = builder.AddSystem(arm if arm is not None else FakeArm())
    ack = builder.AddSystem(Demultiplexer(6, 1))  # the "belief" applies at once: id = element 5
    for src, dst in (
        (planner.query_output, coordinator.query_input),
        (planner.query_id_output, coordinator.query_id_input),
        (planner.query_entropy_output, coordinator.query_entropy_input),
        (arm.measured_q_output, coordinator.measured_q_input),
        (panda.presenting_output, coordinator.presenting_input),
        (panda.ik_success_output, coordinator.ik_success_input),
        (panda.command_id_output, coordinator.command_id_input),
        (ack.get_output_port(5), coordinator.belief_applied_id_input),
        (coordinator.query_request_output, planner.request_input),
        (coordinator.panda_command_output, panda.command_input),
        (coordinator.human_target_output, arm.target_input),
        (coordinator.observation_output, ack.get_input_port()),
    ):
        builder.Connect(src, dst)
    simulator = Simulator(builder.Build())
    simulator.Initialize()
    return simulator, coordinator, panda


def run_until_done(simulator, coordinator, limit=60.0):
    context = simulator.get_mutable_context()
    cc = coordinator.GetMyContextFromRoot(context)
    targets = []
    while not coordinator.done(cc) and context.get_time() < limit:
        simulator.AdvanceTo(context.get_time() + 0.04)
        if coordinator.phase(cc) == "attempt":
            targets.append(coordinator.human_target_output.Eval(cc).copy())
    assert coordinator.done(cc), f"not done after {limit} s; phase {coordinator.phase(cc)}"
    return cc, targets


def test_session_records_reached_missed_and_ik_failure_and_goes_on():
    config = CoordinatorConfig(num_queries=3, tolerance_deg=3.0, hold_time=0.2, settle_time=0.4)
    simulator, coordinator, panda = build(config, FakePanda(fail={3}))
    cc, targets = run_until_done(simulator, coordinator)

    trials = coordinator.trials(cc)
    assert [t["status"] for t in trials] == ["reached", "missed", "not_presented", "reached"]
    assert [t["outcome"] for t in trials] == [1, 0, 0, 1]
    assert [t["observed"] for t in trials] == [True, True, False, True]
    assert "IK" in trials[2]["reason"] and trials[2]["t_attempt"] is None
    assert coordinator.num_observations(cc) == 3 and coordinator.num_trials(cc) == 4
    assert coordinator.end_reason(cc) == END_REASONS[END_BUDGET]
    np.testing.assert_allclose([t["query"] for t in trials], QUERIES)
    assert trials[0]["error_deg"] < 3.0 and trials[1]["error_deg"] == pytest.approx(20.0, abs=0.5)
    for t in trials:
        assert t["t_request"] <= t["t_end"]
        if t["observed"]:
            assert t["t_request"] < t["t_presented"] <= t["t_attempt"] < t["t_end"]
            assert t["entropy"] == 0.5

    # The Panda was asked for the hand position of each query, with a fresh id.
    commands = np.array(panda.commands)
    np.testing.assert_array_equal(commands[:, 3], [1, 2, 3, 4])
    np.testing.assert_allclose(commands[:, :3], hand_positions_np(QUERIES), atol=1e-12)
    # The human was sent each presented query (never the unpresented one), then rest.
    sent = {tuple(np.round(t, 9)) for t in targets}
    assert tuple(np.round(QUERIES[2], 9)) not in sent
    assert {tuple(np.round(QUERIES[k], 9)) for k in (0, 1, 3)} <= sent
    np.testing.assert_allclose(coordinator.human_target_output.Eval(cc), DEFAULT_REST_POSTURE)

    # The last observation, the visualizer's outcomes, and no query on display.
    np.testing.assert_allclose(coordinator.observation_output.Eval(cc), [*QUERIES[3], 1, 4])
    outcomes = coordinator.outcomes_output.Eval(cc)
    assert isinstance(outcomes, ReachOutcomes)
    np.testing.assert_array_equal(outcomes.y, [1, 0, 1])
    np.testing.assert_allclose(outcomes.p_W, hand_positions_np(QUERIES[[0, 1, 3]]))
    assert np.all(np.isnan(coordinator.query_position_output.Eval(cc)))


def test_unpresented_targets_time_out_and_end_the_session():
    config = CoordinatorConfig(num_queries=2, max_unpresented=1, present_timeout=0.5)
    simulator, coordinator, _ = build(config, FakePanda(delay=np.inf))
    cc, targets = run_until_done(simulator, coordinator)
    trials = coordinator.trials(cc)
    assert [t["status"] for t in trials] == ["present_timeout", "present_timeout"]
    assert coordinator.num_observations(cc) == 0 and targets == []
    assert coordinator.end_reason(cc) == END_REASONS[END_UNPRESENTED]
    assert trials[0]["t_end"] - trials[0]["t_request"] == pytest.approx(0.5, abs=0.1)


def test_session_ends_with_a_reason_when_the_planner_has_no_candidate_left():
    # Budget 10, but the planner runs out after 2 queries (issue 11.2: it used to ask
    # the same query forever).
    config = CoordinatorConfig(num_queries=10, hold_time=0.2, settle_time=0.4)
    simulator, coordinator, panda = build(config, FakePanda(), ScriptedPlanner(left=2))
    cc = coordinator.GetMyContextFromRoot(simulator.get_context())
    assert coordinator.end_reason(cc) is None
    cc, _ = run_until_done(simulator, coordinator)
    assert [t["status"] for t in coordinator.trials(cc)] == ["reached", "missed"]
    assert coordinator.num_observations(cc) == 2 and coordinator.num_trials(cc) == 2
    assert coordinator.end_reason(cc) == END_REASONS[END_NO_CANDIDATE]
    assert "no eligible candidate" in coordinator.end_reason(cc)
    assert len(panda.commands) == 2  # the NaN answer is never sent to the robot
    # Done means done: nothing changes any more.
    t_end = coordinator.trials(cc)[-1]["t_end"]
    simulator.AdvanceTo(simulator.get_context().get_time() + 1.0)
    assert coordinator.done(cc) and coordinator.num_trials(cc) == 2 and len(panda.commands) == 2
    assert coordinator.trials(cc)[-1]["t_end"] == t_end


@pytest.mark.parametrize("name", ["num_queries", "max_unpresented"])
@pytest.mark.parametrize("value", [MAX_QUERIES + 1, 10_000_000, 1_000_000_000])
def test_budgets_beyond_the_state_limit_are_refused_naming_value_and_limit(name, value):
    with pytest.raises(ValueError, match=f"{name} = {value} is more than the limit of {MAX_QUERIES}"):
        CoordinatorConfig(**{name: value}).validate()


def test_the_largest_budget_builds():
    coordinator = StudyCoordinator(config=CoordinatorConfig(num_queries=MAX_QUERIES,
                                                            max_unpresented=MAX_QUERIES),
                                   rest=DEFAULT_REST_POSTURE)
    assert coordinator.max_trials == 2 * MAX_QUERIES + 1


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="num_queries"):
        CoordinatorConfig(num_queries=0).validate()
    with pytest.raises(ValueError, match="tolerance_deg"):
        CoordinatorConfig(tolerance_deg=-1.0).validate()
    with pytest.raises(ValueError, match="target_offset"):
        CoordinatorConfig(target_offset=[0.0, 1.0]).validate()
    with pytest.raises(ValueError, match="rest"):
        StudyCoordinator(rest=np.zeros(3))


# ------------------------------------------------------------ whole sessions (issue 11.2)
@pytest.fixture
def network_unrestricted(monkeypatch):
    monkeypatch.delenv("DRAKE_ALLOW_NETWORK", raising=False)


def test_a_session_with_fewer_candidates_than_its_budget_ends_with_the_reason(tmp_path, network_unrestricted):
    import json

    import torch

    from reach_drake.latent import Decoder, LatentModel, ParamCodec
    from reach_drake.scenario import load_scenario
    from reach_drake.studies.calibrate import run_session

    torch.manual_seed(0)
    codec = ParamCodec()
    model = LatentModel(decoder=Decoder(codec.dim, hidden=32, blocks=1), codes=torch.randn(20, 16),
                        codec=codec)
    # 2^4 = 16 candidates, at most a few presentable, each excluding its neighbours.
    scenario = load_scenario(data="session: {num_queries: 30}\npool: {grid_n: 2}")
    results = run_session(scenario, out=tmp_path, model=model, progress=False, log=lambda *a: None)
    on_disk = json.loads((tmp_path / "results.json").read_text())
    assert on_disk["done"] and on_disk["end_reason"] == END_REASONS[END_NO_CANDIDATE]
    assert on_disk["end_reason"] == results["end_reason"]
    queries = [tuple(t["query"]) for t in on_disk["trials"]]
    assert 0 < len(queries) <= on_disk["pool"]["size"] < 30
    assert len(set(queries)) == len(queries)  # never the same query again
    assert on_disk["observed"] < 30


@pytest.mark.parametrize("value", ["10000000", "1000000000"])
def test_cli_refuses_a_budget_beyond_the_limit_up_front(tmp_path, value):
    import subprocess
    import sys

    out = tmp_path / "out"
    run = subprocess.run([sys.executable, "-m", "reach_drake.cli", "calibrate", "--out", str(out),
                          "--queries", value], capture_output=True, text=True, timeout=300)
    assert run.returncode != 0
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in run.stderr, run.stderr
    assert f"--queries {value}" in lines[0] and str(MAX_QUERIES) in lines[0]
    assert not out.exists()  # refused before any work


def test_a_scenario_file_with_a_budget_beyond_the_limit_is_refused_naming_the_file(tmp_path):
    from reach_drake.scenario import load_scenario

    path = tmp_path / "big.yaml"
    path.write_text("session: {num_queries: 10000000}\n")
    with pytest.raises(ValueError, match=r"big\.yaml.*num_queries = 10000000 is more than the limit of 10000"):
        load_scenario(filename=path)


class WedgedArm(FakeArm):
    """A FakeArm that never gets back to rest: once it has left rest for a query it stays
    where the last query took it when sent to rest (a wedged arm)."""

    def _update(self, context, state):
        if np.allclose(self.target_input.Eval(context), DEFAULT_REST_POSTURE):
            return EventStatus.DidNothing()
        return super()._update(context, state)


def test_each_trial_records_how_far_from_rest_its_reach_started():
    from reach_drake.systems.coordinator import OFF_REST_RAD, start_summary, start_warning

    config = CoordinatorConfig(num_queries=3, hold_time=0.2, settle_time=0.4, rest_timeout=0.5)
    simulator, coordinator, _ = build(config, FakePanda(fail={3}))
    cc, _ = run_until_done(simulator, coordinator)
    trials = coordinator.trials(cc)
    assert [t["start_from_rest_rad"] is None for t in trials] == [False, False, True, False]  # 3rd: not presented
    assert all(t["start_from_rest_rad"] < 0.01 for t in trials if t["observed"])  # the arm was back at rest
    summary = start_summary([t["start_from_rest_rad"] for t in trials])
    assert summary["attempts"] == 3 and summary["off_rest"] == 0 and start_warning(summary, "s") is None

    # the same session with an arm that never returns to rest: every reach after the
    # first starts where the previous one ended (after rest_timeout), and is flagged
    simulator, coordinator, _ = build(config, FakePanda(fail={3}), arm=WedgedArm())
    cc, _ = run_until_done(simulator, coordinator)
    trials = [t for t in coordinator.trials(cc) if t["observed"]]
    assert trials[0]["start_from_rest_rad"] < 0.01
    for t in trials[1:]:
        assert t["start_from_rest_rad"] > OFF_REST_RAD
        assert t["t_attempt"] - t["t_request"] >= config.rest_timeout - 0.05  # it waited, then went
    summary = start_summary([t["start_from_rest_rad"] for t in coordinator.trials(cc)])
    assert summary["attempts"] == 3 and summary["off_rest"] == 2
    assert "2 of 3 attempts" in start_warning(summary, "calibration session")
