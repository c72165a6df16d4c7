"""Decision systems of a study session (thin adapters of belief.py).

:class:`QueryPlanner` chooses the next calibration query from the posterior: belief.py's
gated-entropy (or BALD) acquisition over the candidate pool, greedy under a minimum
distance to every earlier query (paper Sec. V-B).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem
from scipy.special import expit

from ..belief import Belief, BeliefConfig, CandidatePool, binary_entropy
from ..space import NUM_JOINTS
from .profiling import EventProfiler, timed

#: Largest event id (trial, request): ids are kept in float64 state, exact below 2^53.
MAX_EVENT_ID = 2**53


def check_event_system_args(pool, period: float, offset: float) -> None:
    """Validate the arguments shared by the event-driven belief systems."""
    if not isinstance(pool, CandidatePool):
        raise TypeError(f"pool must be a CandidatePool; got {type(pool).__name__}")
    if not (np.isfinite(period) and period > 0):
        raise ValueError(f"period must be a positive number of seconds; got {period!r}")
    if not (np.isfinite(offset) and offset >= 0):
        raise ValueError(f"offset must be a finite number of seconds >= 0; got {offset!r}")


def check_event_id(value, what: str) -> float:
    """``value`` if it is a whole number in [0, 2^53) (an id on an event system's input
    port: 0 means "nothing yet"), else ``ValueError`` naming ``what`` and the value.

    A NaN id would differ from every id already handled and be handled on every tick;
    a fractional or negative one is a wiring bug upstream.
    """
    v = float(value)
    if not (np.isfinite(v) and v == np.floor(v) and 0 <= v < MAX_EVENT_ID):
        raise ValueError(f"{what} must be a whole number in [0, 2^53) (0 = nothing yet); got {v!r}")
    return v


def cache_config(config: BeliefConfig) -> BeliefConfig:
    """``config`` for a Belief used as a per-event computation cache: no policy tree.

    belief.py's policy tree (``tree_depth``) precomputes the picks of a session that
    starts from one prior; a cache reset to every new posterior would rebuild it each
    time. The picks are the same without it (the tree stores the engine's own picks).
    """
    if any(f.name == "tree_depth" for f in dataclasses.fields(config)):
        return dataclasses.replace(config, tree_depth=0)
    return config


def _exclude(belief: Belief, index: int) -> None:
    """Keep later picks ``min_distance`` away from pool candidate ``index``, a query
    that may have no outcome (a target that could not be presented).

    Uses ``Belief.exclude`` (belief.py's rule for earlier queries); with a belief.py
    that predates it, writes the same rule into the Belief's eligibility mask.
    """
    if hasattr(belief, "exclude"):
        belief.exclude(int(index))
        return
    mask = getattr(belief, "_eligible", None)
    if not isinstance(mask, np.ndarray) or mask.shape != (belief.pool.size,) or mask.dtype != bool:
        raise RuntimeError("QueryPlanner: belief.Belief offers no way to exclude a query "
                           "without an outcome (Belief.exclude)")
    mask[belief.pool.neighbors(belief.config.min_distance)[int(index)]] = False
    mask[int(index)] = False


class QueryPlanner(LeafSystem):
    """Answers query requests with the next calibration configuration.

    .. pydrake_system::

        name: QueryPlanner
        input_ports:
        - posterior
        - request
        output_ports:
        - query
        - query_id
        - query_entropy

    - ``posterior`` (N,): posterior weights over the embeddings (``BeliefSystem``'s
      ``posterior``).
    - ``request`` (1,): a request id; each new id > 0 is answered once, from the
      ``posterior`` seen at that event. The caller must make sure the posterior already
      holds every outcome it wants used (e.g. wait for ``BeliefSystem.applied_id``).
    - ``query`` (4,): the chosen pool configuration [rad] (NaN before any request, and
      NaN as the answer to a request when no eligible candidate is left: every pool
      candidate is within ``min_distance`` of an earlier query; the caller should end
      the session).
    - ``query_id`` (1,): the request id ``query`` answers (0 before any).
    - ``query_entropy`` (1,): H(p_bar) at ``query`` (Eq. 12, nats), the model's
      uncertainty about the outcome when it was chosen (NaN with a NaN query).

    Request ids are whole numbers >= 0; anything else (NaN, 2.5, -1) raises
    ``ValueError`` at the next event.

    The choice is belief.py's: a :class:`~reach_drake.belief.Belief` (kept only as a
    computation cache) is reset to log(posterior), every earlier query of this planner
    is excluded (``Belief.exclude``: candidates within ``config.min_distance``,
    normalised joint units), and ``Belief.select_queries(1)`` picks the candidate (gate
    ``|f_bar| <= delta`` with belief.py's fallbacks). "Earlier queries" are all queries
    this planner issued, including those that could not be presented (so an
    unpresentable target is not proposed again); with ``min_distance`` 0 a query may
    repeat (and the candidates never run out).

    State (everything the planner needs between events): the answer (``query``,
    ``query_id``, ``query_entropy``: discrete), the pool indices issued so far and the
    selection engine's work state (``Belief.engine_state``: the fast engine's compact
    table rows, a few kB to tens of kB) (abstract). Each selection puts the context's
    engine state into the workspace Belief before it starts and writes the new one
    back, so a selection is a function of the context alone (its compact table is a
    cache of that state's rows) and one Diagram can run in several Simulators. The
    large tables are constants of the system. A periodic unrestricted update polls
    ``request`` every ``period`` s (``DidNothing`` when there is nothing new); a forced
    unrestricted update does the same.

    Attributes:
        pool, config: the candidate pool and belief configuration.
        profiler: the optional :class:`~reach_drake.systems.profiling.EventProfiler`
            that receives the wall-clock duration of each selection as
            ``"planner_select"``; never read by the system.
        posterior_input, request_input, query_output, query_id_output,
        query_entropy_output: the ports.
    """

    def __init__(
        self,
        *,
        pool: CandidatePool,
        config: BeliefConfig | None = None,
        period: float = 0.04,
        offset: float = 0.0,
        profiler: EventProfiler | None = None,
    ):
        super().__init__()
        check_event_system_args(pool, period, offset)
        self.pool = pool
        self.config = config if config is not None else BeliefConfig()
        self.profiler = profiler
        self._work = Belief(pool, cache_config(self.config))  # a workspace, not state
        self._engine_state0 = self._work.engine_state()
        self._neighbors = pool.neighbors(self.config.min_distance)

        self.posterior_input = self.DeclareVectorInputPort("posterior", pool.n_fields)
        self.request_input = self.DeclareVectorInputPort("request", 1)
        self._query = self.DeclareDiscreteState(np.full(NUM_JOINTS, np.nan))
        self._query_id = self.DeclareDiscreteState(1)
        self._entropy = self.DeclareDiscreteState(1)
        self._issued = self.DeclareAbstractState(AbstractValue.Make(np.zeros(0, dtype=np.int64)))
        self._engine = self.DeclareAbstractState(AbstractValue.Make(self._engine_state0))
        self.query_output = self.DeclareStateOutputPort("query", self._query)
        self.query_id_output = self.DeclareStateOutputPort("query_id", self._query_id)
        self.query_entropy_output = self.DeclareStateOutputPort("query_entropy", self._entropy)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, offset, self._poll)
        self.DeclareForcedUnrestrictedUpdateEvent(self._poll)

    # ----------------------------------------------------------------- access
    def issued(self, context) -> np.ndarray:
        """Pool indices issued so far in ``context`` (this system's), oldest first."""
        return np.array(context.get_abstract_state(self._issued).get_value(), copy=True)

    def engine_state(self, context):
        """The selection engine's work state in ``context`` (see the class docstring)."""
        return context.get_abstract_state(self._engine).get_value()

    def eligible(self, issued=()) -> np.ndarray:
        """Mask (M,) of the pool candidates at least ``min_distance`` from every pool index
        in ``issued`` (belief.py's rule: ``CandidatePool.neighbors``)."""
        mask = np.ones(self.pool.size, dtype=bool)
        for j in np.asarray(issued, dtype=np.int64):
            mask[self._neighbors[int(j)]] = False
        return mask

    def select(self, weights, issued=(), engine_state=None) -> tuple[int, float]:
        """The pool index to query next and H(p_bar) there, for posterior ``weights`` (N,)
        with the pool indices ``issued`` already used, starting from ``engine_state``
        (default: the engine as built). Pure: what the events compute. Raises
        ``ValueError`` when no eligible candidate is left."""
        j, entropy, _ = self._choose(weights, issued, engine_state)
        if j is None:
            raise ValueError(f"QueryPlanner: no eligible candidate left: all {self.pool.size} are "
                             f"within min_distance {self.config.min_distance} of the "
                             f"{len(issued)} earlier queries")
        return j, entropy

    def _choose(self, weights, issued, engine_state):
        """(pool index or None when none is eligible, H(p_bar) there, new engine state)."""
        w = np.asarray(weights, dtype=float)
        if w.shape != (self.pool.n_fields,) or not np.all(np.isfinite(w)) or np.any(w < 0) or not w.sum() > 0:
            raise ValueError(
                f"QueryPlanner: posterior must be ({self.pool.n_fields},) finite non-negative "
                "weights with a positive sum"
            )
        engine_state = self._engine_state0 if engine_state is None else engine_state
        if not self.eligible(issued).any():
            return None, float("nan"), engine_state
        with np.errstate(divide="ignore"):
            logits = np.log(w)  # zero weight -> -inf, which Belief.reset accepts
        belief = self._work
        belief.reset(prior_logits=logits)
        belief.set_engine_state(engine_state)
        for j in np.asarray(issued, dtype=np.int64):
            _exclude(belief, int(j))
        j = int(belief.select_queries(1)[0])
        p_bar = float(w @ expit(self.pool.FT[j].astype(np.float64) / self.config.gamma) / w.sum())
        return j, float(binary_entropy(p_bar)), belief.engine_state()

    # ----------------------------------------------------------------- events
    def _poll(self, context, state):
        request = check_event_id(self.request_input.Eval(context)[0], "QueryPlanner: request id")
        answered = context.get_discrete_state(self._query_id).get_value()[0]
        if request == answered or request == 0:
            return EventStatus.DidNothing()
        with timed(self.profiler, "planner_select"):
            issued = context.get_abstract_state(self._issued).get_value()
            j, entropy, engine = self._choose(self.posterior_input.Eval(context), issued,
                                              self.engine_state(context))
            if j is None:  # nothing eligible left: a NaN answer (the caller ends the session)
                query = np.full(NUM_JOINTS, np.nan)
            else:
                query = self.pool.configs[j]
                state.get_mutable_abstract_state(self._issued).set_value(np.append(issued, j))
                state.get_mutable_abstract_state(self._engine).set_value(engine)
            state.get_mutable_discrete_state(self._query).set_value(query)
            state.get_mutable_discrete_state(self._query_id).set_value([request])
            state.get_mutable_discrete_state(self._entropy).set_value([entropy])
        return EventStatus.Succeeded()
