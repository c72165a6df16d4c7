"""AssistancePlanner: answers each placement request once, from the posterior it reads."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from reach_drake.systems.assistance_planner import AssistancePlanner

POLICIES = ("leave", "toward-person")


def decide(policy, p_W, weights):
    # A known rule: move toward the person (x -> 0.4) only if the first member's weight
    # is below one half, and only for the second policy.
    if policy == "toward-person" and weights[0] < 0.5:
        return True, np.array([0.4, p_W[1], p_W[2]]), True
    return False, p_W, weights[0] >= 0.5


def _diagram(weights, request):
    builder = DiagramBuilder()
    planner = builder.AddSystem(AssistancePlanner(num_members=len(weights), policies=POLICIES,
                                                  decide=decide, period=0.04, offset=0.0))
    posterior = builder.AddSystem(ConstantVectorSource(np.asarray(weights, dtype=float)))
    req = builder.AddSystem(ConstantVectorSource(np.asarray(request, dtype=float)))
    builder.Connect(posterior.get_output_port(), planner.posterior_input)
    builder.Connect(req.get_output_port(), planner.placement_request_input)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    return simulator, planner, req


def _answer(simulator, planner):
    return planner.placement_output.Eval(planner.GetMyContextFromRoot(simulator.get_context()))


def test_moves_the_item_toward_the_person_when_the_rule_says_so():
    simulator, planner, _ = _diagram([0.2, 0.8], [0.7, -0.1, 0.8, 1, 7])
    assert _answer(simulator, planner)[5] == 0  # nothing answered before an event
    simulator.AdvanceTo(0.05)
    move, x, y, z, predicted, rid = _answer(simulator, planner)
    assert (move, predicted, rid) == (1, 1, 7)
    np.testing.assert_allclose([x, y, z], [0.4, -0.1, 0.8])


def test_leaves_the_item_and_answers_each_request_once():
    simulator, planner, req = _diagram([0.9, 0.1], [0.7, -0.1, 0.8, 1, 3])
    simulator.AdvanceTo(0.05)
    answer = _answer(simulator, planner)
    assert answer[0] == 0 and answer[4] == 1 and answer[5] == 3
    np.testing.assert_allclose(answer[1:4], [0.7, -0.1, 0.8])  # stays where it is
    # The same id again: not re-answered even though the request's position changed.
    context = req.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    req.get_mutable_source_value(context).set_value([0.5, 0.0, 0.8, 1, 3])
    simulator.AdvanceTo(0.15)
    np.testing.assert_allclose(_answer(simulator, planner)[1:4], [0.7, -0.1, 0.8])
    req.get_mutable_source_value(context).set_value([0.5, 0.0, 0.8, 1, 4])
    simulator.AdvanceTo(0.25)
    np.testing.assert_allclose(_answer(simulator, planner)[1:4], [0.5, 0.0, 0.8])


def test_a_bad_policy_index_is_an_error_naming_it():
    simulator, planner, _ = _diagram([0.5, 0.5], [0.7, -0.1, 0.8, 5, 1])
    with pytest.raises(Exception, match="policy index 5"):
        simulator.AdvanceTo(0.05)
