"""The assistance decision as a Drake system: move an item or leave it, and where to.

:class:`AssistancePlanner` answers placement requests of the task coordinator from the
current posterior (the BeliefSystem's ``posterior`` weights over the bank's members):
for an item at p_W and a policy it calls a pure ``decide(policy, p_W, weights)``
function -- :func:`reach_drake.studies.sandwich.make_decide` wraps
:func:`reach_drake.assistance.plan_placement` -- and holds the answer in its discrete
state until the next request.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
from pydrake.systems.framework import EventStatus, LeafSystem

#: ``placement_request`` layout: [p_W (3), policy index, request id].
REQUEST_SIZE = 5
#: ``placement`` layout: [move (0/1), target p_W (3), predicted reachable at the item's
#: final spot (0/1), request id].
PLACEMENT_SIZE = 6


class AssistancePlanner(LeafSystem):
    """Decides from the posterior whether to move an item and where (event rate).

    .. pydrake_system::

        name: AssistancePlanner
        input_ports:
        - posterior
        - placement_request
        output_ports:
        - placement

    - ``posterior`` (N,): weights over the belief's members (``BeliefSystem.posterior``).
    - ``placement_request`` (5,): [p_W of the item's hand goal (3) m, policy index into
      ``policies``, request id]. A new id (> 0, different from the last answered one) is
      answered once, at the next periodic event.
    - ``placement`` (6,): [move, target p_W (3), predicted_reachable, request id] for
      the last answered request (discrete state, no feedthrough). With move = 0 the
      target is the item's own position.

    ``decide(policy_name, p_W (3,), weights (N,)) -> (move: bool, target (3,),
    predicted_reachable: bool)`` is pure (no Drake).
    """

    def __init__(self, *, num_members: int, policies: Sequence[str],
                 decide: Callable, period: float = 0.04, offset: float = 0.02):
        super().__init__()
        if not (np.isfinite(period) and period > 0):
            raise ValueError(f"AssistancePlanner: period must be > 0; got {period!r}")
        if not policies:
            raise ValueError("AssistancePlanner: give at least one policy")
        self.policies = tuple(policies)
        self._decide = decide
        self.posterior_input = self.DeclareVectorInputPort("posterior", int(num_members))
        self.placement_request_input = self.DeclareVectorInputPort("placement_request", REQUEST_SIZE)
        self._placement = self.DeclareDiscreteState(np.zeros(PLACEMENT_SIZE))
        self.placement_output = self.DeclareStateOutputPort("placement", self._placement)
        self.DeclarePeriodicDiscreteUpdateEvent(period, offset, self._update)

    def _update(self, context, discrete_state):
        request = self.placement_request_input.Eval(context)
        request_id = request[4]
        last = context.get_discrete_state(self._placement).get_value()[5]
        if request_id == 0 or request_id == last:
            return EventStatus.DidNothing()
        k = int(request[3])
        if not 0 <= k < len(self.policies):
            raise ValueError(f"AssistancePlanner: policy index {k} is not one of "
                             f"0..{len(self.policies) - 1} ({', '.join(self.policies)})")
        p_W = np.asarray(request[:3], dtype=float)
        weights = self.posterior_input.Eval(context)
        move, target, predicted = self._decide(self.policies[k], p_W, weights)
        target = np.asarray(target, dtype=float).reshape(3)
        if not np.all(np.isfinite(target)):
            raise ValueError(f"AssistancePlanner: policy {self.policies[k]!r} gave a non-finite "
                             f"target {target.tolist()} for the item at {p_W.tolist()}")
        discrete_state.set_value(self._placement, np.array(
            [float(bool(move)), *target, float(bool(predicted)), request_id]))
        return EventStatus.Succeeded()
