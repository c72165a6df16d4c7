"""One study Diagram, two Simulators (issue 10.7): every system keeps what it needs
between events in its Context, so advancing two sessions of the same Diagram in turn
gives each the trials it gets when run alone.

The two sessions differ (another belief prior and sensor seed in B's context), so state
leaking from one context into the other (a cache on a system object, the planner's
engine work state) would change B's or A's queries.
"""

import numpy as np
import pytest
import torch

from reach_drake.latent import Decoder, LatentModel, ParamCodec
from reach_drake.scenario import build_diagram, load_scenario, make_simulator

QUERIES = 3


@pytest.fixture(autouse=True)
def network_unrestricted(monkeypatch):
    monkeypatch.delenv("DRAKE_ALLOW_NETWORK", raising=False)


@pytest.fixture(scope="module")
def setup():
    torch.manual_seed(0)
    codec = ParamCodec()
    model = LatentModel(decoder=Decoder(codec.dim, hidden=32, blocks=1), codes=torch.randn(40, 16),
                        codec=codec)
    scenario = load_scenario(data=f"session: {{num_queries: {QUERIES}}}\npool: {{grid_n: 5}}")
    return scenario, build_diagram(scenario, model=model)


class Session:
    """A Simulator of the shared Diagram; variant B starts from another prior and seed."""

    def __init__(self, scenario, built, variant: str):
        self.built = built
        self.simulator = make_simulator(built, scenario=scenario)
        self.context = self.simulator.get_mutable_context()
        if variant == "B":
            rng = np.random.default_rng(12)
            built.belief.set_log_weights(self.sub(built.belief), 3.0 * rng.standard_normal(built.pool.n_fields))
            built.sensor.set_seed(self.sub(built.sensor), 7)
        self.simulator.Initialize()
        self.chunk = 5 * scenario.session.period

    def sub(self, system):
        return system.GetMyMutableContextFromRoot(self.context)

    @property
    def done(self) -> bool:
        return self.built.coordinator.done(self.built.coordinator.GetMyContextFromRoot(self.context))

    def step(self) -> None:
        assert self.context.get_time() < 120.0, "session did not end"
        self.simulator.AdvanceTo(self.context.get_time() + self.chunk)

    def outcome(self) -> dict:
        b = self.built
        return {
            "trials": b.coordinator.trials(b.coordinator.GetMyContextFromRoot(self.context)),
            "log_weights": b.belief.log_weights(b.belief.GetMyContextFromRoot(self.context)),
            "issued": b.planner.issued(b.planner.GetMyContextFromRoot(self.context)).tolist(),
            "time": self.context.get_time(),
        }


def run_alone(scenario, built, variant):
    s = Session(scenario, built, variant)
    while not s.done:
        s.step()
    return s.outcome()


def test_two_simulators_interleaved_give_the_trials_of_two_separate_runs(setup):
    scenario, built = setup
    alone = {v: run_alone(scenario, built, v) for v in "AB"}
    sessions = {v: Session(scenario, built, v) for v in "AB"}
    while not all(s.done for s in sessions.values()):
        for s in sessions.values():  # advance A, advance B, ...
            if not s.done:
                s.step()
    for v, s in sessions.items():
        together = s.outcome()
        assert together["trials"] == alone[v]["trials"], v
        np.testing.assert_array_equal(together["log_weights"], alone[v]["log_weights"])
        assert together["issued"] == alone[v]["issued"] and together["time"] == alone[v]["time"]
    # The sessions really are different (else the test would show nothing).
    assert alone["A"]["issued"] != alone["B"]["issued"]
    assert sum(t["observed"] for t in alone["A"]["trials"]) == QUERIES


def test_a_session_resumed_from_a_saved_context_gives_the_same_trials(setup):
    # Stop A mid-session, clone its Context (everything the systems need), run the
    # rest in a new Simulator: the same trials as the uninterrupted run.
    from pydrake.systems.analysis import InitializeParams, Simulator

    scenario, built = setup
    full = run_alone(scenario, built, "A")
    s = Session(scenario, built, "A")
    cc = built.coordinator.GetMyContextFromRoot(s.context)
    while built.coordinator.num_observations(cc) < 1:
        s.step()
    saved = s.context.Clone()
    while not s.done:  # the original goes on (and moves every workspace on with it)
        s.step()
    resumed = Simulator(built.diagram, saved)
    # A resumed run must not re-run the initialization events (the sensor would restart
    # its noise sequence, the Panda its hold plan).
    resumed.Initialize(InitializeParams(suppress_initialization_events=True))
    context = resumed.get_mutable_context()
    coordinator_context = built.coordinator.GetMyContextFromRoot(context)
    while not built.coordinator.done(coordinator_context):
        assert context.get_time() < 120.0, "session did not end"
        resumed.AdvanceTo(context.get_time() + s.chunk)
    assert built.coordinator.trials(coordinator_context) == full["trials"]
    np.testing.assert_array_equal(built.belief.log_weights(built.belief.GetMyContextFromRoot(context)),
                                  full["log_weights"])
