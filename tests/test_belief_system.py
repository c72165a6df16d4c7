"""BeliefSystem and QueryPlanner alone (tiny diagrams): they do what belief.py does."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Multiplexer

from reach_drake.belief import Belief, BeliefConfig, CandidatePool
from reach_drake.field import evaluate
from reach_drake.population import GeneratorConfig, generate
from reach_drake.space import SPACE
from reach_drake.systems.belief_system import BeliefSystem, PredictiveEnvelope, make_observation
from reach_drake.systems.planners import QueryPlanner
from reach_drake.systems.visualization import ReachEnvelope

PERIOD = 0.04


@pytest.fixture(scope="module")
def bank():
    """40 generated users as the embeddings, evaluated on 60 uniform candidates (box-like
    users without the coupled limits: the trials below need members feasible at q[42])."""
    params = generate(40, seed=11, config=GeneratorConfig(coupled_limits=False)).params
    q = SPACE.sample_uniform(np.random.default_rng(3), 60)
    F = evaluate(params, q)
    return params, CandidatePool(q, F, field_fn=lambda qs: evaluate(params, np.atleast_2d(qs)))


class BeliefRig:
    """ConstantVectorSource(observation) -> BeliefSystem, in a Simulator."""

    def __init__(self, pool, config=None):
        builder = DiagramBuilder()
        self.source = builder.AddSystem(ConstantVectorSource(np.zeros(6)))
        self.belief = builder.AddSystem(BeliefSystem(pool=pool, config=config, period=PERIOD))
        builder.Connect(self.source.get_output_port(), self.belief.observation_input)
        self.diagram = builder.Build()
        self.simulator = Simulator(self.diagram)
        self.context = self.simulator.get_mutable_context()
        self.simulator.Initialize()

    @property
    def belief_context(self):
        return self.belief.GetMyContextFromRoot(self.context)

    def observe(self, q, y, trial_id):
        self.source.get_mutable_source_value(
            self.source.GetMyMutableContextFromRoot(self.context)).SetFromVector(make_observation(q, y, trial_id))
        self.simulator.AdvanceTo(self.context.get_time() + PERIOD)


def test_observation_moves_the_posterior_as_belief_py_does(bank):
    _, pool = bank
    rig = BeliefRig(pool)
    library = Belief(pool)
    c = rig.belief_context
    np.testing.assert_array_equal(rig.belief.log_weights(c), library.logits)
    assert rig.belief.applied_id_output.Eval(c)[0] == 0

    for trial_id, (j, y) in enumerate([(5, 1), (17, 0), (42, 1)], start=1):
        rig.observe(pool.configs[j], y, trial_id)
        library.update(j, y)
        c = rig.belief_context
        np.testing.assert_array_equal(rig.belief.log_weights(c), library.logits)
        assert rig.belief.applied_id(c) == trial_id
        np.testing.assert_allclose(rig.belief.posterior_output.Eval(c), library.weights, rtol=1e-12)
    # The predictive is the fast engine's certified estimate of the exact p_bar.
    np.testing.assert_allclose(rig.belief.predictive_output.Eval(c), library.predictive(), atol=1e-3)

    # The same id again is not applied twice; the posterior has moved toward y = 1 at 42.
    before = rig.belief.log_weights(c)
    rig.observe(pool.configs[42], 1, 3)
    np.testing.assert_array_equal(rig.belief.log_weights(rig.belief_context), before)
    w = rig.belief.weights(rig.belief_context)
    assert w @ (pool.F[:, 42] >= 0) > np.mean(pool.F[:, 42] >= 0)


def test_observation_off_the_pool_uses_field_fn_and_bad_outcomes_raise(bank):
    params, pool = bank
    rig = BeliefRig(pool)
    q = np.deg2rad([30.0, 60.0, 10.0, 80.0])
    rig.observe(q, 0, 1)
    library = Belief(pool)
    library.update(q, 0)
    np.testing.assert_allclose(rig.belief.log_weights(rig.belief_context), library.logits, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="must be 0 or 1"):
        rig.observe(q, 0.5, 2)


def test_forced_event_applies_an_observation_and_dense_predictive_is_exact(bank):
    _, pool = bank
    config = BeliefConfig(method="dense")
    belief = BeliefSystem(pool=pool, config=config)
    context = belief.CreateDefaultContext()
    belief.observation_input.FixValue(context, make_observation(pool.configs[7], 1, 1))
    belief.ExecuteForcedEvents(context)
    library = Belief(pool, config)
    library.update(7, 1)
    np.testing.assert_array_equal(belief.log_weights(context), library.logits)
    np.testing.assert_allclose(belief.predictive_output.Eval(context), library.predictive(), rtol=1e-12)
    # A library Belief built from the context answers other questions about the posterior.
    np.testing.assert_allclose(belief.belief(context).mean_field(), library.mean_field(), rtol=1e-12)


def test_belief_and_planner_in_a_loop_build_and_the_envelope_adapter_works(bank):
    _, pool = bank
    builder = DiagramBuilder()
    belief = builder.AddSystem(BeliefSystem(pool=pool))
    planner = builder.AddSystem(QueryPlanner(pool=pool))
    builder.Connect(belief.posterior_output, planner.posterior_input)
    # Feed the planner's query straight back as an observation: state outputs on both
    # sides, so Build() finds no algebraic loop.
    mux = builder.AddSystem(Multiplexer([4, 1, 1]))
    builder.Connect(planner.query_output, mux.get_input_port(0))
    builder.Connect(planner.query_entropy_output, mux.get_input_port(1))
    builder.Connect(planner.query_id_output, mux.get_input_port(2))
    builder.Connect(mux.get_output_port(), belief.observation_input)
    request = builder.AddSystem(ConstantVectorSource([0.0]))
    builder.Connect(request.get_output_port(), planner.request_input)
    envelope = builder.AddSystem(PredictiveEnvelope(p_W=np.zeros((pool.size, 3))))
    builder.Connect(belief.predictive_output, envelope.predictive_input)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    value = envelope.envelope_output.Eval(envelope.GetMyContextFromRoot(context))
    assert isinstance(value, ReachEnvelope) and len(value.p_bar) == pool.size


def test_query_planner_output_is_in_the_pool_and_respects_min_distance(bank):
    _, pool = bank
    config = BeliefConfig(min_distance=0.25)
    builder = DiagramBuilder()
    weights = builder.AddSystem(ConstantVectorSource(np.full(pool.n_fields, 1.0 / pool.n_fields)))
    request = builder.AddSystem(ConstantVectorSource([0.0]))
    planner = builder.AddSystem(QueryPlanner(pool=pool, config=config, period=PERIOD))
    builder.Connect(weights.get_output_port(), planner.posterior_input)
    builder.Connect(request.get_output_port(), planner.request_input)
    simulator = Simulator(builder.Build())
    context = simulator.get_mutable_context()
    simulator.Initialize()
    pc = planner.GetMyContextFromRoot(context)
    assert np.all(np.isnan(planner.query_output.Eval(pc))) and planner.query_id_output.Eval(pc)[0] == 0

    def ask(request_id, w=None):
        if w is not None:
            weights.get_mutable_source_value(weights.GetMyMutableContextFromRoot(context)).SetFromVector(w)
        request.get_mutable_source_value(request.GetMyMutableContextFromRoot(context)).SetFromVector([request_id])
        simulator.AdvanceTo(context.get_time() + PERIOD)
        pc = planner.GetMyContextFromRoot(context)
        assert planner.query_id_output.Eval(pc)[0] == request_id
        q = planner.query_output.Eval(pc)
        (j,) = np.flatnonzero(np.all(pool.configs == q, axis=1))  # exactly a pool candidate
        return int(j), float(planner.query_entropy_output.Eval(pc)[0])

    # The first query is belief.py's first query.
    library = Belief(pool, config)
    j1, h1 = ask(1)
    assert j1 == library.next_query()[0]
    p1 = library.predictive()[j1]
    assert h1 == pytest.approx(-p1 * np.log(p1) - (1 - p1) * np.log(1 - p1), rel=1e-9)

    # After an outcome, it is belief.py's next query too (the observed one is excluded).
    library.update(j1, 0)
    j2, _ = ask(2, library.weights)
    assert j2 == library.next_query()[0]

    # The same posterior asked again (the target could not be presented): a new query,
    # at least min_distance from every earlier one.
    j3, _ = ask(3)
    issued = [j1, j2, j3]
    np.testing.assert_array_equal(planner.issued(planner.GetMyContextFromRoot(context)), issued)
    d = np.linalg.norm(pool.normalized[issued][:, None] - pool.normalized[issued][None], axis=-1)
    assert np.all(d[~np.eye(3, dtype=bool)] >= config.min_distance)

    # An unchanged request is not answered again.
    before = planner.issued(planner.GetMyContextFromRoot(context))
    simulator.AdvanceTo(context.get_time() + 3 * PERIOD)
    np.testing.assert_array_equal(planner.issued(planner.GetMyContextFromRoot(context)), before)


def test_constructors_validate_their_arguments(bank):
    _, pool = bank
    with pytest.raises(TypeError, match="CandidatePool"):
        BeliefSystem(pool=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="period"):
        QueryPlanner(pool=pool, period=0.0)
    with pytest.raises(ValueError, match="prior_logits"):
        BeliefSystem(pool=pool, prior_logits=np.zeros(3))
    planner = QueryPlanner(pool=pool)
    with pytest.raises(ValueError, match="posterior"):
        planner.select(np.zeros(pool.n_fields))
