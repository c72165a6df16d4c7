"""The belief of a calibration session as a Drake system (a thin adapter of belief.py).

:class:`BeliefSystem` holds the categorical posterior over the latent model's training
embeddings (paper Sec. V-A) as its state and applies each reach outcome once, with
:mod:`reach_drake.belief`'s own likelihood (Eq. 13) and tempered update (Eq. 14).
:class:`PredictiveEnvelope` turns its pool predictive into the hand-position point
cloud that :class:`~reach_drake.systems.visualization.ReachabilityVisualizer` draws.

State and caches. Everything the system needs between events is in its Context: the
log-weights l (N,) (abstract state, a numpy array: ``Value[object]`` deep-copies it on
every unrestricted update, drake#18655, which for N = 10,000 is an 80 kB copy) and the
id of the last applied observation (discrete); the forgetting factor lambda (numeric
parameter, ``BeliefConfig.forgetting`` by default) and the prior l_0 that forgetting
tempers toward (abstract parameter: parameters are not copied on every update as state
is). The large tables (the pool's field
values, the fast engine's sigmoid tables) are constants of the system, pure functions of
its construction arguments. A :class:`~reach_drake.belief.Belief` object is kept beside
the state only as a workspace for the pool predictive: each evaluation resets it to the
context's l and to the engine's initial work state (``Belief.set_engine_state``) before
computing, so the output is a function of l alone, whatever was computed before and in
whichever context (one Diagram may run in several Simulators).
Wall-clock timing goes to an optional :class:`~reach_drake.systems.profiling.
EventProfiler` passed in explicitly (write-only for the system).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from ..belief import Belief, BeliefConfig, CandidatePool, updated_logits
from ..space import NUM_JOINTS
from .planners import cache_config, check_event_id, check_event_system_args
from .profiling import EventProfiler, timed
from .visualization import ReachEnvelope

#: Size of the ``observation`` vector: q (4) [rad], y in {0, 1}, trial id.
OBSERVATION_SIZE = NUM_JOINTS + 2


def make_observation(q, y, trial_id) -> np.ndarray:
    """The ``observation`` vector [q (4), y, trial_id] of :class:`BeliefSystem`."""
    return np.concatenate([np.asarray(q, dtype=float).reshape(NUM_JOINTS), [float(y), float(trial_id)]])


class BeliefSystem(LeafSystem):
    """Categorical posterior over the training embeddings, updated by reach outcomes.

    .. pydrake_system::

        name: BeliefSystem
        input_ports:
        - observation
        output_ports:
        - posterior
        - predictive
        - applied_id

    - ``observation`` (6,): [q (4) rad, y, trial id]. A new id (different from the last
      applied one, and > 0) is applied exactly once: l <- l + eta log p(y | q, z_i)
      (belief.py's Eq. 13-14). Ids are whole numbers >= 0: anything else (NaN, inf,
      2.5, -1) raises ``ValueError`` at the next event. ``q`` equal to a pool candidate uses the pool's field
      values; any other q needs the pool's ``field_fn``. Id 0 means "nothing yet". When
      the port is not connected, nothing is ever applied.
    - ``posterior`` (N,): the weights p(z_i | D) = softmax(l) (sum to 1).
    - ``predictive`` (M,): p_bar (Eq. 11) on the pool's candidates. With the fast
      engine (``BeliefConfig.method="fast"``) this is the engine's certified estimate
      (``Belief.predictive_estimate``: within ~1e-4 of the exact value, without the
      O(N M) exact pass), computed from l and the engine's initial work state, so the
      same l gives the same bits in any context; with ``"dense"`` it is exact.
    - ``applied_id`` (1,): the id of the last applied observation (0 before any), so
      that a caller can wait until its observation is in the posterior.

    All outputs depend on state only (no direct feedthrough), so a planner reading
    ``posterior`` and feeding back into ``observation`` makes no algebraic loop.

    Events: a periodic unrestricted update every ``period`` seconds (at ``offset``)
    polls ``observation``; it returns ``EventStatus.DidNothing()`` when there is nothing
    new (Drake still hands the handler a copy of the state, 80 kB for N = 10,000, but
    writes nothing back and invalidates no cache: an idle tick measured ~0.015 ms). A
    forced unrestricted update does the same on ``ExecuteForcedEvents``.

    Forgetting: lambda is a numeric parameter of the Context (initially
    ``config.forgetting``; :meth:`set_forgetting` changes it, e.g. plain accumulation
    while calibrating and forgetting once the person may change) and l_0 an abstract
    parameter (the construction's prior; :meth:`set_log_weights` with ``as_prior=True``
    replaces it too). The same observations give the same log-weights as a library
    ``Belief(pool, config with forgetting = lambda, prior_logits=l_0)``.

    Attributes:
        pool: the :class:`~reach_drake.belief.CandidatePool`.
        config: the :class:`~reach_drake.belief.BeliefConfig` (its ``forgetting`` is
            the Context's initial lambda).
        prior_logits: (N,) initial log-weights (read-only copy).
        profiler: the optional :class:`~reach_drake.systems.profiling.EventProfiler`
            that receives the wall-clock duration of each applied update (handler body
            only) as ``"belief_update"``; never read by the system.
        observation_input, posterior_output, predictive_output, applied_id_output:
            the ports.
    """

    def __init__(
        self,
        *,
        pool: CandidatePool,
        config: BeliefConfig | None = None,
        prior_logits=None,
        period: float = 0.04,
        offset: float = 0.0,
        profiler: EventProfiler | None = None,
    ):
        super().__init__()
        check_event_system_args(pool, period, offset)
        self.pool = pool
        self.config = config if config is not None else BeliefConfig()
        self.profiler = profiler
        # Validates the prior (shape, no NaN, some finite entry) the way belief.py does.
        # A workspace, not state: reset to the context's l before every use.
        self._work = Belief(pool, cache_config(self.config), prior_logits)
        self._engine_state0 = self._work.engine_state()  # the engine's state as built
        self.prior_logits = self._work.logits
        self.prior_logits.setflags(write=False)

        self.observation_input = self.DeclareVectorInputPort("observation", OBSERVATION_SIZE)
        self._log_weights = self.DeclareAbstractState(AbstractValue.Make(self.prior_logits.copy()))
        self._applied = self.DeclareDiscreteState(1)
        self._forgetting = self.DeclareNumericParameter(BasicVector([float(self.config.forgetting)]))
        self._prior = self.DeclareAbstractParameter(AbstractValue.Make(self.prior_logits.copy()))
        state = {self.abstract_state_ticket(self._log_weights)}
        self.posterior_output = self.DeclareVectorOutputPort(
            "posterior", pool.n_fields, self._calc_posterior, prerequisites_of_calc=state
        )
        self.predictive_output = self.DeclareVectorOutputPort(
            "predictive", pool.size, self._calc_predictive, prerequisites_of_calc=state
        )
        self.applied_id_output = self.DeclareStateOutputPort("applied_id", self._applied)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, offset, self._poll)
        self.DeclareForcedUnrestrictedUpdateEvent(self._poll)

    # ----------------------------------------------------------------- access
    def log_weights(self, context) -> np.ndarray:
        """The unnormalised log-weights l (N,) in ``context`` (this system's; a copy)."""
        return np.array(context.get_abstract_state(self._log_weights).get_value(), copy=True)

    def weights(self, context) -> np.ndarray:
        """The posterior weights softmax(l) (N,) in ``context``."""
        return _softmax(context.get_abstract_state(self._log_weights).get_value())

    def set_log_weights(self, context, logits, *, as_prior: bool = True) -> None:
        """Replace the belief in ``context`` (e.g. an informed prior); clears nothing else.
        With ``as_prior`` (default) the logits also become the prior l_0 that forgetting
        tempers toward."""
        logits = np.array(logits, dtype=float)
        if logits.shape != (self.pool.n_fields,):
            raise ValueError(f"logits must have shape ({self.pool.n_fields},); got {logits.shape}")
        if np.isnan(logits).any() or np.isposinf(logits).any() or not np.isfinite(logits).any():
            raise ValueError("logits must be finite or -inf, with at least one finite entry")
        context.get_mutable_abstract_state(self._log_weights).set_value(logits)
        if as_prior:
            context.get_mutable_abstract_parameter(self._prior).set_value(logits.copy())

    def forgetting(self, context) -> float:
        """The forgetting factor lambda in ``context`` (1 = plain accumulation)."""
        return float(context.get_numeric_parameter(self._forgetting).GetAtIndex(0))

    def set_forgetting(self, context, value: float) -> None:
        """Use forgetting factor ``value`` in (0, 1] for later observations in ``context``."""
        value = float(value)
        if not (np.isfinite(value) and 0 < value <= 1):
            raise ValueError(f"BeliefSystem: forgetting must be in (0, 1]; got {value!r}")
        context.get_mutable_numeric_parameter(self._forgetting).SetAtIndex(0, value)

    def prior(self, context) -> np.ndarray:
        """The prior log-weights l_0 in ``context`` (a copy): where forgetting tempers to."""
        return np.array(context.get_abstract_parameter(self._prior).get_value(), copy=True)

    def applied_id(self, context) -> int:
        """Id of the last applied observation in ``context`` (0 before any)."""
        return int(context.get_discrete_state(self._applied).get_value()[0])

    def belief(self, context) -> Belief:
        """A library :class:`~reach_drake.belief.Belief` holding ``context``'s log-weights.

        A fresh object (its own history is empty): use it to query the posterior
        (``predictive``, ``mean_field``, ``lower_bound`` ...) outside the Diagram.
        Its config carries ``context``'s forgetting factor (it tempers toward the
        context's log-weights, its own prior).
        """
        config = dataclasses.replace(self.config, forgetting=self.forgetting(context))
        return Belief(self.pool, config, prior_logits=self.log_weights(context))

    # ----------------------------------------------------------------- events
    def _poll(self, context, state):
        if not self.observation_input.HasValue(context):
            return EventStatus.DidNothing()
        obs = self.observation_input.Eval(context)
        trial_id = check_event_id(obs[NUM_JOINTS + 1], "BeliefSystem: observation trial id")
        applied = context.get_discrete_state(self._applied).get_value()[0]
        if trial_id == applied or trial_id == 0:
            return EventStatus.DidNothing()
        with timed(self.profiler, "belief_update"):
            l = context.get_abstract_state(self._log_weights).get_value()
            lam = self.forgetting(context)
            config = self.config if lam == self.config.forgetting else \
                dataclasses.replace(self.config, forgetting=lam)
            prior = context.get_abstract_parameter(self._prior).get_value() if lam != 1.0 else None
            new = updated_logits(l, self._log_likelihood(obs[:NUM_JOINTS], obs[NUM_JOINTS]), config, prior)
            state.get_mutable_abstract_state(self._log_weights).set_value(new)
            state.get_mutable_discrete_state(self._applied).set_value([trial_id])
        return EventStatus.Succeeded()

    def _log_likelihood(self, q, y) -> np.ndarray:
        """log p(y | q, z_i) (N,) with belief.py's Eq. (13), pool values when q is a candidate."""
        if y not in (0.0, 1.0):
            raise ValueError(f"BeliefSystem: observation outcome y must be 0 or 1; got {y!r}")
        q = self.pool.space.validate(q, what="BeliefSystem observation q")
        j, f = self._work.locate(q)  # a candidate: its values and likelihood tails from the pool's tables
        return self._work.log_likelihood(f, int(y), tail=self._work.tail_at(j))

    # ---------------------------------------------------------------- outputs
    def _calc_posterior(self, context, output):
        output.SetFromVector(_softmax(context.get_abstract_state(self._log_weights).get_value()))

    def _calc_predictive(self, context, output):
        output.SetFromVector(self.predictive(context.get_abstract_state(self._log_weights).get_value()))

    def predictive(self, logits) -> np.ndarray:
        """What ``predictive`` outputs for log-weights ``logits`` (N,): a pure function of
        them (the workspace is reset to them and to the engine's initial state first)."""
        belief = self._work
        belief.reset(prior_logits=logits)
        if self.config.method == "fast":
            belief.set_engine_state(self._engine_state0)
            return belief.predictive_estimate()[0]
        return belief.predictive()


def _softmax(l: np.ndarray) -> np.ndarray:
    w = np.exp(l - np.max(l))
    return w / w.sum()


class PredictiveEnvelope(LeafSystem):
    """The pool predictive as a :class:`~reach_drake.systems.visualization.ReachEnvelope`.

    .. pydrake_system::

        name: PredictiveEnvelope
        input_ports:
        - predictive
        output_ports:
        - envelope

    ``predictive`` (M,): p_bar on the pool (``BeliefSystem.predictive``). ``envelope``
    (abstract ReachEnvelope): the hand positions p_W (M, 3) [m] of the pool's
    configurations (fixed, given at construction) with those p_bar, for
    ``ReachabilityVisualizer.envelope``.

    Attributes:
        p_W: (M, 3) hand positions of the candidates (read-only).
        predictive_input, envelope_output: the ports.
    """

    def __init__(self, *, p_W):
        super().__init__()
        p_W = np.array(p_W, dtype=float)
        if p_W.ndim != 2 or p_W.shape[1] != 3 or not np.all(np.isfinite(p_W)):
            raise ValueError(f"p_W must be a finite (M, 3) array; got shape {p_W.shape}")
        p_W.setflags(write=False)
        self.p_W = p_W
        self.predictive_input = self.DeclareVectorInputPort("predictive", len(p_W))
        self.envelope_output = self.DeclareAbstractOutputPort(
            "envelope",
            lambda: AbstractValue.Make(ReachEnvelope.empty()),
            self._calc,
            prerequisites_of_calc={self.input_port_ticket(self.predictive_input.get_index())},
        )

    def _calc(self, context, output):
        p = np.clip(self.predictive_input.Eval(context), 0.0, 1.0)
        output.set_value(ReachEnvelope(self.p_W, p))
