"""Decision systems of a study session (thin adapters of belief.py).

:class:`QueryPlanner` chooses the next calibration query from the posterior: belief.py's
gated-entropy (or BALD) acquisition over the candidate pool, greedy under a minimum
distance to every earlier query (paper Sec. V-B).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem
from scipy.special import expit

from ..belief import Belief, BeliefConfig, CandidatePool, binary_entropy
from ..space import NUM_JOINTS


def check_event_system_args(pool, period: float, offset: float) -> None:
    """Validate the arguments shared by the event-driven belief systems."""
    if not isinstance(pool, CandidatePool):
        raise TypeError(f"pool must be a CandidatePool; got {type(pool).__name__}")
    if not (np.isfinite(period) and period > 0):
        raise ValueError(f"period must be a positive number of seconds; got {period!r}")
    if not (np.isfinite(offset) and offset >= 0):
        raise ValueError(f"offset must be a finite number of seconds >= 0; got {offset!r}")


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
    - ``query`` (4,): the chosen pool configuration [rad] (NaN before any request).
    - ``query_id`` (1,): the request id ``query`` answers (0 before any).
    - ``query_entropy`` (1,): H(p_bar) at ``query`` (Eq. 12, nats), the model's
      uncertainty about the outcome when it was chosen.

    The choice is belief.py's: a :class:`~reach_drake.belief.Belief` (kept only as a
    computation cache) is reset to log(posterior), every earlier query of this planner
    is excluded (``Belief.exclude``: candidates within ``config.min_distance``,
    normalised joint units), and ``Belief.select_queries(1)`` picks the candidate (gate
    ``|f_bar| <= delta`` with belief.py's fallbacks). "Earlier queries" are all queries
    this planner issued, including those that could not be presented (so an
    unpresentable target is not proposed again); with ``min_distance`` 0 a query may
    repeat.

    State: the answer (``query``, ``query_id``, ``query_entropy``: discrete) and the pool
    indices issued so far (abstract, a small int array). A periodic unrestricted
    update polls ``request`` every ``period`` s (``DidNothing`` when there is nothing
    new); a forced unrestricted update does the same.

    Attributes:
        pool, config: the candidate pool and belief configuration.
        select_seconds: wall-clock seconds of each selection (benchmark bookkeeping, not
            simulation state).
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
    ):
        super().__init__()
        check_event_system_args(pool, period, offset)
        self.pool = pool
        self.config = config if config is not None else BeliefConfig()
        self._cache = Belief(pool, cache_config(self.config))
        self.select_seconds: list[float] = []

        self.posterior_input = self.DeclareVectorInputPort("posterior", pool.n_fields)
        self.request_input = self.DeclareVectorInputPort("request", 1)
        self._query = self.DeclareDiscreteState(np.full(NUM_JOINTS, np.nan))
        self._query_id = self.DeclareDiscreteState(1)
        self._entropy = self.DeclareDiscreteState(1)
        self._issued = self.DeclareAbstractState(AbstractValue.Make(np.zeros(0, dtype=np.int64)))
        self.query_output = self.DeclareStateOutputPort("query", self._query)
        self.query_id_output = self.DeclareStateOutputPort("query_id", self._query_id)
        self.query_entropy_output = self.DeclareStateOutputPort("query_entropy", self._entropy)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, offset, self._poll)
        self.DeclareForcedUnrestrictedUpdateEvent(self._poll)

    # ----------------------------------------------------------------- access
    def issued(self, context) -> np.ndarray:
        """Pool indices issued so far in ``context`` (this system's), oldest first."""
        return np.array(context.get_abstract_state(self._issued).get_value(), copy=True)

    def select(self, weights, issued=()) -> tuple[int, float]:
        """The pool index to query next and H(p_bar) there, for posterior ``weights`` (N,)
        with the pool indices ``issued`` already used. Pure: what the events compute."""
        w = np.asarray(weights, dtype=float)
        if w.shape != (self.pool.n_fields,) or not np.all(np.isfinite(w)) or np.any(w < 0) or not w.sum() > 0:
            raise ValueError(
                f"QueryPlanner: posterior must be ({self.pool.n_fields},) finite non-negative "
                "weights with a positive sum"
            )
        with np.errstate(divide="ignore"):
            logits = np.log(w)  # zero weight -> -inf, which Belief.reset accepts
        belief = self._cache
        belief.reset(prior_logits=logits)
        for j in np.asarray(issued, dtype=np.int64):
            _exclude(belief, int(j))
        j = int(belief.select_queries(1)[0])
        p_bar = float(w @ expit(self.pool.FT[j].astype(np.float64) / self.config.gamma) / w.sum())
        return j, float(binary_entropy(p_bar))

    # ----------------------------------------------------------------- events
    def _poll(self, context, state):
        request = self.request_input.Eval(context)[0]
        answered = context.get_discrete_state(self._query_id).get_value()[0]
        if request == answered or request == 0:
            return EventStatus.DidNothing()
        start = time.perf_counter()
        issued = context.get_abstract_state(self._issued).get_value()
        j, entropy = self.select(self.posterior_input.Eval(context), issued)
        state.get_mutable_discrete_state(self._query).set_value(self.pool.configs[j])
        state.get_mutable_discrete_state(self._query_id).set_value([request])
        state.get_mutable_discrete_state(self._entropy).set_value([entropy])
        state.get_mutable_abstract_state(self._issued).set_value(np.append(issued, j))
        self.select_seconds.append(time.perf_counter() - start)
        return EventStatus.Succeeded()
