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
from reach_drake.systems.planners import QueryPlanner, cache_config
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


# ------------------------------------------------------------ state in the Context
def _narrowing_logits(pool, config, outcomes):
    """Log-weights after each of ``outcomes`` [(pool index, y)] (belief.py's updates)."""
    library = Belief(pool, config)
    out = []
    for j, y in outcomes:
        library.update(j, y)
        out.append(library.logits)
    return out


def test_predictive_is_a_function_of_the_context_alone(bank):
    # Two contexts of one BeliefSystem, evaluated in turn: each gets the bits a fresh
    # system gives for its log-weights (the workspace's history does not leak).
    _, pool = bank
    config = BeliefConfig()
    rng = np.random.default_rng(5)
    outcomes = [(int(j), int(y)) for j, y in zip(rng.choice(pool.size, 14, replace=False),
                                                 rng.integers(0, 2, 14))]
    logits = _narrowing_logits(pool, config, outcomes)
    belief = BeliefSystem(pool=pool, config=config)
    a, b = belief.CreateDefaultContext(), belief.CreateDefaultContext()
    seen_a, seen_b = [], []
    for la, lb in zip(logits, logits[::-1]):
        belief.set_log_weights(a, la)
        belief.set_log_weights(b, lb)
        seen_a.append(belief.predictive_output.Eval(a).copy())
        seen_b.append(belief.predictive_output.Eval(b).copy())
    for seen, ls in ((seen_a, logits), (seen_b, logits[::-1])):
        for p, l in zip(seen, ls):
            fresh = BeliefSystem(pool=pool, config=config)
            c = fresh.CreateDefaultContext()
            fresh.set_log_weights(c, l)
            np.testing.assert_array_equal(p, fresh.predictive_output.Eval(c))
            # ... which is a fresh library Belief's certified estimate, within its bound.
            library = Belief(pool, cache_config(config), prior_logits=l)  # no policy tree
            estimate, bound = library.predictive_estimate()
            np.testing.assert_array_equal(p, estimate)
            assert np.max(np.abs(p - library.predictive())) <= bound + 1e-12


def test_planner_keeps_its_engine_state_in_the_context_and_two_contexts_do_not_mix(bank):
    _, pool = bank
    config = BeliefConfig(min_distance=0.05)
    rng = np.random.default_rng(8)
    outcomes = [(int(j), int(y)) for j, y in zip(rng.choice(pool.size, 10, replace=False),
                                                 rng.integers(0, 2, 10))]
    posteriors = [np.exp(l - l.max()) / np.exp(l - l.max()).sum()
                  for l in _narrowing_logits(pool, config, outcomes)]

    def drive(planner, contexts_and_posteriors):
        """Answer requests 1, 2, ... in each context in turn; returns per context the
        answers (query, entropy bits) and engine states."""
        out = [[] for _ in contexts_and_posteriors]
        for k in range(len(contexts_and_posteriors[0][1])):
            for i, (c, ws) in enumerate(contexts_and_posteriors):
                planner.posterior_input.FixValue(c, ws[k])
                planner.request_input.FixValue(c, [k + 1.0])
                planner.ExecuteForcedEvents(c)
                out[i].append((planner.query_output.Eval(c).copy(),
                               planner.query_entropy_output.Eval(c)[0],
                               planner.engine_state(c)))
        return out

    def same(x, y):
        for (qx, hx, ex), (qy, hy, ey) in zip(x, y):
            np.testing.assert_array_equal(qx, qy)
            assert hx == hy
            assert (ex[0] is None) == (ey[0] is None) and ex[1:] == ey[1:]
            if ex[0] is not None:
                np.testing.assert_array_equal(ex[0], ey[0])

    planner = QueryPlanner(pool=pool, config=config)
    a, b = planner.CreateDefaultContext(), planner.CreateDefaultContext()
    together = drive(planner, [(a, posteriors), (b, posteriors[::-1])])
    fresh = QueryPlanner(pool=pool, config=config)
    alone_a = drive(fresh, [(fresh.CreateDefaultContext(), posteriors)])[0]
    fresh = QueryPlanner(pool=pool, config=config)
    alone_b = drive(fresh, [(fresh.CreateDefaultContext(), posteriors[::-1])])[0]
    same(together[0], alone_a)
    same(together[1], alone_b)
    # The engine's work state moved (it is state, not a constant) and the picks are
    # belief.py's, whatever that state.
    initial = QueryPlanner(pool=pool, config=config).engine_state(fresh.CreateDefaultContext())
    assert any(e[1:] != initial[1:] or e[0] is not None for _, _, e in together[0])
    issued = planner.issued(a)
    assert len(set(issued.tolist())) == len(posteriors)


def test_planner_answers_nan_when_no_eligible_candidate_is_left(bank):
    # min_distance 2 (more than the normalised space's diagonal): one query excludes all.
    _, pool = bank
    planner = QueryPlanner(pool=pool, config=BeliefConfig(min_distance=2.5))
    c = planner.CreateDefaultContext()
    planner.posterior_input.FixValue(c, np.full(pool.n_fields, 1.0 / pool.n_fields))
    planner.request_input.FixValue(c, [1.0])
    planner.ExecuteForcedEvents(c)
    first = planner.query_output.Eval(c).copy()
    assert np.all(np.isfinite(first)) and planner.query_id_output.Eval(c)[0] == 1
    assert not planner.eligible(planner.issued(c)).any()
    planner.request_input.FixValue(c, [2.0])
    planner.ExecuteForcedEvents(c)
    assert planner.query_id_output.Eval(c)[0] == 2
    assert np.all(np.isnan(planner.query_output.Eval(c)))
    assert np.isnan(planner.query_entropy_output.Eval(c)[0])
    assert len(planner.issued(c)) == 1
    with pytest.raises(ValueError, match="no eligible candidate left"):
        planner.select(np.full(pool.n_fields, 1.0), planner.issued(c))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -1.0, 2.5])
def test_bad_trial_and_request_ids_are_rejected(bank, bad):
    # Issue 11.7: a NaN trial id used to apply the same observation on every tick.
    _, pool = bank
    rig = BeliefRig(pool)
    before = rig.belief.log_weights(rig.belief_context)
    with pytest.raises(ValueError, match=r"BeliefSystem: observation trial id must be a whole number.*got"):
        rig.observe(pool.configs[3], 1, bad)
    np.testing.assert_array_equal(rig.belief.log_weights(rig.belief_context), before)
    planner = QueryPlanner(pool=pool)
    c = planner.CreateDefaultContext()
    planner.posterior_input.FixValue(c, np.full(pool.n_fields, 1.0))
    planner.request_input.FixValue(c, [bad])
    with pytest.raises(ValueError, match="QueryPlanner: request id must be a whole number"):
        planner.ExecuteForcedEvents(c)


def test_handler_times_go_to_an_explicit_profiler(bank):
    from reach_drake.systems.profiling import EventProfiler

    _, pool = bank
    profiler = EventProfiler()
    belief = BeliefSystem(pool=pool, profiler=profiler)
    planner = QueryPlanner(pool=pool, profiler=profiler)
    assert not hasattr(belief, "update_seconds") and not hasattr(planner, "select_seconds")
    c = belief.CreateDefaultContext()
    for k in (1, 1, 2):  # the repeated id is not applied, so not timed
        belief.observation_input.FixValue(c, make_observation(pool.configs[k], 1, k))
        belief.ExecuteForcedEvents(c)
    pc = planner.CreateDefaultContext()
    planner.posterior_input.FixValue(pc, belief.weights(c))
    planner.request_input.FixValue(pc, [1.0])
    planner.ExecuteForcedEvents(pc)
    assert len(profiler.samples("belief_update")) == 2 and len(profiler.samples("planner_select")) == 1
    assert profiler.median_ms("belief_update") >= 0 and profiler.median_ms("nothing") is None


def test_forgetting_in_the_context_matches_the_library_belief(bank):
    """BeliefConfig.forgetting inside the Diagram: the same observations give the library
    Belief's log-weights with forgetting, and plain accumulation when it is off; the
    factor is a Context parameter that can change mid-session (state stays in the Context)."""
    params, pool = bank
    obs = [(5, 1), (17, 0), (42, 1), (8, 0), (23, 1)]
    prior = np.linspace(-1.0, 0.0, pool.n_fields)  # an informed prior: forgetting tempers to it
    forgetful = BeliefRig(pool, BeliefConfig(forgetting=0.7))
    plain = BeliefRig(pool)
    for rig in (forgetful, plain):
        rig.belief.set_log_weights(rig.belief.GetMyMutableContextFromRoot(rig.context), prior)
    lib_forget = Belief(pool, BeliefConfig(forgetting=0.7), prior_logits=prior)
    lib_plain = Belief(pool, BeliefConfig(), prior_logits=prior)
    assert forgetful.belief.forgetting(forgetful.belief_context) == 0.7
    for trial_id, (j, y) in enumerate(obs, start=1):
        for rig in (forgetful, plain):
            rig.observe(pool.configs[j], y, trial_id)
        lib_forget.update(j, y)
        lib_plain.update(j, y)
        np.testing.assert_allclose(forgetful.belief.log_weights(forgetful.belief_context), lib_forget.logits,
                                   rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(plain.belief.log_weights(plain.belief_context), lib_plain.logits)
    # forgetting really changed something (the two differ)
    assert np.max(np.abs(lib_forget.logits - lib_plain.logits)) > 0.1
    # Switched on mid-session: plain for the first two observations, then lambda = 0.5,
    # l <- l_0 + 0.5 (l - l_0) + eta log p(y | q, z) with l_0 the uniform prior.
    rig = BeliefRig(pool)
    lib = Belief(pool, BeliefConfig())
    for trial_id, (j, y) in enumerate(obs, start=1):
        before = rig.belief.log_weights(rig.belief_context)
        if trial_id >= 3:
            rig.belief.set_forgetting(rig.belief.GetMyMutableContextFromRoot(rig.context), 0.5)
            expected = 0.5 * before + lib.config.eta * lib.log_likelihood(pool.F[:, j], y)
        else:
            lib.update(j, y)
            expected = lib.logits
        rig.observe(pool.configs[j], y, trial_id)
        np.testing.assert_allclose(rig.belief.log_weights(rig.belief_context), expected, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="forgetting must be in"):
        rig.belief.set_forgetting(rig.belief.GetMyMutableContextFromRoot(rig.context), 1.5)
