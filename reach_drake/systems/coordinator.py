"""The trial state machine of a calibration session (DESIGN.md, "The study Diagram").

A calibration trial: the :class:`~reach_drake.systems.planners.QueryPlanner` proposes
q_t; the Panda presents the target at the hand position of q_t (forward kinematics of
the human model, :func:`~reach_drake.systems.human.hand_positions_np`); the participant,
back at rest, attempts q_t; the attempt is judged from the
:class:`~reach_drake.systems.sensors.PoseSensor`'s estimates; the outcome goes to the
:class:`~reach_drake.systems.belief_system.BeliefSystem`, and the next trial starts once
the belief holds it. A target the Panda cannot present (its IK or path check fails, or
it does not arrive in time) is recorded as a failed trial with the reason, is not an
observation, and the session goes on with a new query.
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from ..space import NUM_JOINTS, SPACE, JointSpace
from .belief_system import OBSERVATION_SIZE
from ..body import DEFAULT_BODY, MIN_JERK_PEAK_VELOCITY, HumanBody, hand_positions_np
from .visualization import ReachOutcomes
# the start check (reach_drake.start_check), re-exported under the names this module had
from ..start_check import OFF_REST_RAD  # noqa: F401
from ..start_check import summary as start_summary  # noqa: F401
from ..start_check import warning as start_warning  # noqa: F401


#: Largest ``num_queries`` and ``max_unpresented``: the trial table (13 numbers per
#: trial) lives in the Context and is copied at every event, so it must stay small
#: (2 x 10,000 trials: 2.1 MB). No study here asks for more than a few hundred.
MAX_QUERIES = 10_000


@dataclass
class CoordinatorConfig:
    """Parameters of :class:`StudyCoordinator` (loadable with ``yaml_load_typed``)."""

    # Outcomes to observe: the session's query budget T (at most 10,000). The session
    # ends earlier when the planner has no eligible candidate left.
    num_queries: int = 20
    # Trials whose target cannot be presented (they are not observations and do not
    # count toward num_queries) that the session tolerates; one more ends it early
    # (at most 10,000).
    max_unpresented: int = 20
    # Period [s] of the state machine's events; a multiple of the plant's time step
    # adds no simulator steps.
    period: float = 0.04
    # An attempt is judged once, settle_time seconds after the participant's planned
    # reach duration max(min_duration, 1.875 max_j |q_j - q_start_j| / peak_speed) (the
    # motor controller's minimum-jerk timing; keep these equal to its settings): reached
    # when the mean of the measured joint angles over the last hold_time seconds is
    # within tolerance_deg of the query on every joint. One decision per attempt, on a
    # mean of ~10 camera samples (~0.8 deg noise for the sensor's 2.5 deg), so noise
    # neither turns a stop a few degrees short into a success nor a reach into a miss;
    # the tolerance is the width of the shell beyond the true boundary that still counts
    # as reached (compare the belief's gamma, 0.05 rad = 2.9 deg).
    tolerance_deg: float = 3.0
    hold_time: float = 0.4
    peak_speed: float = 3.0
    min_duration: float = 0.4
    settle_time: float = 0.6
    # Longest wait [s] for the Panda to present a commanded target.
    present_timeout: float = 10.0
    # An attempt starts when the Panda presents and the participant is back at rest
    # (every measured joint within rest_tolerance_deg of the rest posture), or
    # rest_timeout seconds after the target was commanded, whichever comes first.
    rest_tolerance_deg: float = 10.0
    rest_timeout: float = 3.0
    # p_WTarget = p_WHand(q) + target_offset [m]: zero puts the centre of the held
    # target where the palm centre (the human model's `hand` frame) is at q.
    target_offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])

    def validate(self) -> None:
        """Raises ``ValueError`` naming the first bad field."""
        for name, least in (("num_queries", 1), ("max_unpresented", 0)):  # one rule each
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < least:
                raise ValueError(f"CoordinatorConfig.{name} must be an integer >= {least}; got {value!r}")
            if value > MAX_QUERIES:
                raise ValueError(
                    f"CoordinatorConfig.{name} = {value} is more than the limit of {MAX_QUERIES} "
                    "(the trial table lives in the Context)")
        for name in ("period", "tolerance_deg", "hold_time", "peak_speed", "present_timeout",
                     "rest_tolerance_deg"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"CoordinatorConfig.{name} must be > 0; got {value!r}")
        for name in ("min_duration", "settle_time", "rest_timeout"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"CoordinatorConfig.{name} must be >= 0; got {value!r}")
        offset = np.asarray(self.target_offset, dtype=float)
        if offset.shape != (3,) or not np.all(np.isfinite(offset)):
            raise ValueError(
                f"CoordinatorConfig.target_offset must be 3 finite numbers; got {self.target_offset!r}"
            )


# Phases of the state machine.
START, REQUEST, PRESENT, ATTEMPT, OBSERVE, DONE = range(6)
PHASE_NAMES = ("start", "request", "present", "attempt", "observe", "done")

# Why a session ended (``end_reason``).
END_BUDGET, END_UNPRESENTED, END_NO_CANDIDATE = 1, 2, 3
END_REASONS = {
    END_BUDGET: "num_queries outcomes were observed",
    END_UNPRESENTED: "more than max_unpresented targets could not be presented",
    END_NO_CANDIDATE: "no eligible candidate was left: every candidate is within the belief's "
                      "min_distance of an earlier query",
}

# Trial outcomes (``status`` of a trial record).
REACHED, MISSED, NOT_PRESENTED, PRESENT_TIMEOUT = 1, 2, 3, 4
STATUS_NAMES = {REACHED: "reached", MISSED: "missed", NOT_PRESENTED: "not_presented",
                PRESENT_TIMEOUT: "present_timeout"}
REASONS = {
    REACHED: "the participant was at the target posture when the attempt was judged",
    MISSED: "the participant was not at the target posture when the attempt was judged",
    NOT_PRESENTED: "the Panda could not present the target (no IK solution or no clear path)",
    PRESENT_TIMEOUT: "the Panda did not present the target within present_timeout",
}

# Layout of the machine vector (_START_REST: the attempt's start distance from rest).
_PHASE, _N_OBS, _N_UNPRESENTED, _N_TRIALS, _T_PHASE, _REQ_ID, _CMD_ID = range(7)
_Q = slice(7, 7 + NUM_JOINTS)  # current query
_ENTROPY, _Y, _T_REQUEST, _T_PRESENT, _T_ATTEMPT, _LIMIT, _ERROR, _END, _START_REST = range(11, 20)
_MACHINE_SIZE = 20

# Layout of a trial record.
_R_Q = slice(0, NUM_JOINTS)
_R_Y, _R_STATUS, _R_ENTROPY, _R_T_REQUEST, _R_T_PRESENT, _R_T_ATTEMPT, _R_T_END, _R_ERROR, _R_START_REST = range(4, 13)
_RECORD_SIZE = 13


class StudyCoordinator(LeafSystem):
    """The calibration session: request -> present -> attempt -> judge -> observe.

    .. pydrake_system::

        name: StudyCoordinator
        input_ports:
        - query
        - query_id
        - query_entropy
        - measured_q
        - presenting
        - ik_success
        - command_id
        - belief_applied_id
        output_ports:
        - query_request
        - panda_command
        - human_target
        - observation
        - query_position
        - outcomes
        - done

    Inputs: ``query`` (4,), ``query_id`` (1,), ``query_entropy`` (1,) from the
    QueryPlanner; ``measured_q`` (4,) from the PoseSensor; ``presenting``,
    ``ik_success``, ``command_id`` (1,) from the PandaController;
    ``belief_applied_id`` (1,) from the BeliefSystem (optional: when unconnected the
    next trial does not wait for the belief).

    Outputs (all state, no direct feedthrough): ``query_request`` (1,) a request id for
    the planner; ``panda_command`` (4,) [p_WTarget (3) m, command id] for the
    PandaController; ``human_target`` (4,) for the HumanMotorController (the query
    during an attempt, else the rest posture); ``observation`` (6,) [q, y, trial id]
    for the BeliefSystem; ``query_position`` (3,) p_WTarget of the trial in progress
    (NaN between trials) and ``outcomes`` (abstract ReachOutcomes: hand positions and
    outcomes of the observed trials) for the ReachabilityVisualizer; ``done`` (1,) is 1
    once the session is over.

    A trial (events every ``config.period`` s, discrete update):

    1. request: a new request id; wait for the planner's answer (``query_id``). A NaN
       query (the planner has no eligible candidate left) ends the session.
    2. present: command the Panda to p_WTarget = p_WHand(q) + target_offset; the
       participant goes back to rest meanwhile. ``ik_success`` = 0 for this command
       records the trial as ``not_presented`` (no outcome, next trial); no presentation
       within ``present_timeout`` records ``present_timeout``.
    3. attempt: once the target is presented and the participant is at rest (or after
       ``rest_timeout``), ``human_target`` = q. The attempt is judged once, at the
       planned reach duration + ``settle_time``: reached when the mean measured posture
       of the last ``hold_time`` s is within ``tolerance_deg`` of q on every joint.
    4. observe: ``observation`` = [q, y, trial id]; the trial ends when
       ``belief_applied_id`` equals the trial id.

    The session ends (``done``) after ``num_queries`` outcomes, when more than
    ``max_unpresented`` targets could not be presented, or when the planner has no
    eligible candidate left; :meth:`end_reason` says which. Every trial is recorded in a
    small discrete-state table (query, outcome, status, entropy, times, error):
    :meth:`trials` reads it back as dicts.

    Attributes:
        config: the :class:`CoordinatorConfig`.
        rest: (4,) the participant's rest posture [rad].
        body: the human model's anthropometrics (for the hand kinematics).
        max_trials: rows of the trial table (num_queries + max_unpresented + 1).
        the ports, as ``<name>_input`` / ``<name>_output``.
    """

    def __init__(
        self,
        *,
        config: CoordinatorConfig | None = None,
        rest,
        body: HumanBody = DEFAULT_BODY,
        space: JointSpace = SPACE,
    ):
        super().__init__()
        config = CoordinatorConfig() if config is None else config
        config.validate()
        self.config = config
        self.space = space
        rest = np.array(rest, dtype=float)
        if rest.shape != (NUM_JOINTS,):
            raise ValueError(f"rest must be a posture of {NUM_JOINTS} joint angles; got shape {rest.shape}")
        self.rest = space.validate(rest, what="rest")
        self.rest.setflags(write=False)
        self.body = body
        self._offset = np.asarray(config.target_offset, dtype=float)
        self._tolerance = np.deg2rad(config.tolerance_deg)
        self._rest_tolerance = np.deg2rad(config.rest_tolerance_deg)
        self._window_length = max(1, int(round(config.hold_time / config.period)))
        self.max_trials = config.num_queries + config.max_unpresented + 1

        n = NUM_JOINTS
        self.query_input = self.DeclareVectorInputPort("query", n)
        self.query_id_input = self.DeclareVectorInputPort("query_id", 1)
        self.query_entropy_input = self.DeclareVectorInputPort("query_entropy", 1)
        self.measured_q_input = self.DeclareVectorInputPort("measured_q", n)
        self.presenting_input = self.DeclareVectorInputPort("presenting", 1)
        self.ik_success_input = self.DeclareVectorInputPort("ik_success", 1)
        self.command_id_input = self.DeclareVectorInputPort("command_id", 1)
        self.belief_applied_id_input = self.DeclareVectorInputPort("belief_applied_id", 1)

        machine = np.zeros(_MACHINE_SIZE)
        machine[_Q] = np.nan
        self._machine = self.DeclareDiscreteState(machine)
        self._window = self.DeclareDiscreteState(1 + self._window_length * n)
        self._records = self.DeclareDiscreteState(self.max_trials * _RECORD_SIZE)
        self._request = self.DeclareDiscreteState(1)
        self._command = self.DeclareDiscreteState(4)
        self._target = self.DeclareDiscreteState(self.rest.copy())
        self._observation = self.DeclareDiscreteState(OBSERVATION_SIZE)
        self._query_position = self.DeclareDiscreteState(np.full(3, np.nan))

        self.query_request_output = self.DeclareStateOutputPort("query_request", self._request)
        self.panda_command_output = self.DeclareStateOutputPort("panda_command", self._command)
        self.human_target_output = self.DeclareStateOutputPort("human_target", self._target)
        self.observation_output = self.DeclareStateOutputPort("observation", self._observation)
        self.query_position_output = self.DeclareStateOutputPort("query_position", self._query_position)
        self.outcomes_output = self.DeclareAbstractOutputPort(
            "outcomes",
            lambda: AbstractValue.Make(ReachOutcomes.empty()),
            self._calc_outcomes,
            prerequisites_of_calc={self.discrete_state_ticket(self._records)},
        )
        # (1,) 1 once the session is over, else 0: lets a later phase (the task
        # coordinator of a study) take over from the calibration.
        self.done_output = self.DeclareVectorOutputPort(
            "done", 1, lambda context, output: output.SetFromVector([float(self.done(context))]),
            prerequisites_of_calc={self.discrete_state_ticket(self._machine)})
        self.DeclarePeriodicDiscreteUpdateEvent(config.period, 0.0, self._tick)

    # ------------------------------------------------------------ reading back
    def _machine_value(self, context) -> np.ndarray:
        return context.get_discrete_state(self._machine).get_value()

    def phase(self, context) -> str:
        """Name of the current phase in ``context`` (this system's)."""
        return PHASE_NAMES[int(self._machine_value(context)[_PHASE])]

    def done(self, context) -> bool:
        """True once the session is over."""
        return int(self._machine_value(context)[_PHASE]) == DONE

    def end_reason(self, context) -> str | None:
        """Why the session ended (a sentence of ``END_REASONS``), None while it runs."""
        return END_REASONS.get(int(self._machine_value(context)[_END]))

    def num_trials(self, context) -> int:
        """Trials finished so far (observed or not)."""
        return int(self._machine_value(context)[_N_TRIALS])

    def num_observations(self, context) -> int:
        """Outcomes observed so far."""
        return int(self._machine_value(context)[_N_OBS])

    def trials(self, context) -> list[dict]:
        """The finished trials, oldest first: dicts with ``query`` (4 rad), ``outcome``
        (0/1; 0 for an unpresented target), ``observed``, ``status``, ``reason``,
        ``entropy`` (H(p_bar) at the query when chosen, nats), ``p_W_target`` [m],
        ``error_deg`` (largest joint error of the judged mean posture; None if not
        attempted), ``start_from_rest_rad`` (largest joint difference of the measured
        posture from the rest posture when the reach started; None if not attempted)
        and the times [s] ``t_request``, ``t_presented``, ``t_attempt``,
        ``t_end`` (None when the step did not happen)."""
        rows = self._record_rows(context)[: self.num_trials(context)]
        out = []
        for r in rows:
            status = int(r[_R_STATUS])
            q = r[_R_Q].copy()

            def opt(v):
                return None if not np.isfinite(v) else float(v)

            out.append({
                "query": q.tolist(),
                "outcome": int(r[_R_Y]),
                "observed": status in (REACHED, MISSED),
                "status": STATUS_NAMES[status],
                "reason": REASONS[status],
                "entropy": float(r[_R_ENTROPY]),
                "p_W_target": self.target_position(q).tolist(),
                "error_deg": opt(np.rad2deg(r[_R_ERROR])),
                "start_from_rest_rad": opt(r[_R_START_REST]),
                "t_request": float(r[_R_T_REQUEST]),
                "t_presented": opt(r[_R_T_PRESENT]),
                "t_attempt": opt(r[_R_T_ATTEMPT]),
                "t_end": float(r[_R_T_END]),
            })
        return out

    def target_position(self, q) -> np.ndarray:
        """p_WTarget (3,) [m] the Panda is asked to present for query q (4,)."""
        q = np.asarray(q, dtype=float).reshape(1, NUM_JOINTS)
        return hand_positions_np(q, body=self.body)[0] + self._offset

    def _record_rows(self, context) -> np.ndarray:
        return context.get_discrete_state(self._records).get_value().reshape(self.max_trials, _RECORD_SIZE)

    def _calc_outcomes(self, context, output):
        rows = self._record_rows(context)[: self.num_trials(context)]
        rows = rows[np.isin(rows[:, _R_STATUS], (REACHED, MISSED))]
        if len(rows) == 0:
            output.set_value(ReachOutcomes.empty())
            return
        p_W = hand_positions_np(rows[:, _R_Q], body=self.body) + self._offset
        output.set_value(ReachOutcomes(p_W, rows[:, _R_Y]))

    # ------------------------------------------------------------------ events
    def _tick(self, context, discrete_state):
        t = context.get_time()
        m = self._machine_value(context).copy()
        phase = int(m[_PHASE])
        if phase == DONE:
            return EventStatus.DidNothing()
        s = _Writer(self, discrete_state, m)
        if phase == START:
            self._request_query(s, t)
        elif phase == REQUEST:
            if self.query_id_input.Eval(context)[0] != m[_REQ_ID]:
                return EventStatus.DidNothing()
            if np.isnan(self.query_input.Eval(context)).any():  # nothing left to ask
                m[_PHASE], m[_T_PHASE], m[_END] = DONE, t, END_NO_CANDIDATE
            else:
                self._present(s, context, t)
        elif phase == PRESENT:
            if not self._check_presentation(s, context, t):
                return EventStatus.DidNothing()
        elif phase == ATTEMPT:
            self._judge(s, context, t)
        elif phase == OBSERVE:
            port = self.belief_applied_id_input
            if port.HasValue(context) and port.Eval(context)[0] != m[_N_TRIALS] + 1:
                return EventStatus.DidNothing()
            m[_N_OBS] += 1
            self._finish_trial(s, t, REACHED if m[_Y] == 1 else MISSED)
        s.flush()
        return EventStatus.Succeeded()

    def _request_query(self, s: "_Writer", t: float):
        m = s.m
        m[_PHASE], m[_T_PHASE], m[_T_REQUEST] = REQUEST, t, t
        m[_REQ_ID] += 1
        m[_Q], m[_ENTROPY], m[_Y] = np.nan, np.nan, 0.0
        m[_T_PRESENT] = m[_T_ATTEMPT] = m[_ERROR] = m[_START_REST] = np.nan
        s.set(self._request, [m[_REQ_ID]])

    def _present(self, s: "_Writer", context, t: float):
        m = s.m
        q = self.space.validate(self.query_input.Eval(context), what="StudyCoordinator: query")
        p_WTarget = self.target_position(q)
        m[_Q] = q
        m[_ENTROPY] = self.query_entropy_input.Eval(context)[0]
        m[_CMD_ID] += 1
        m[_PHASE], m[_T_PHASE] = PRESENT, t
        s.set(self._command, [*p_WTarget, m[_CMD_ID]])
        s.set(self._target, self.rest)
        s.set(self._query_position, p_WTarget)

    def _check_presentation(self, s: "_Writer", context, t: float) -> bool:
        """PRESENT: returns whether anything changed."""
        m = s.m
        cfg = self.config
        if self.command_id_input.Eval(context)[0] == m[_CMD_ID]:
            if self.ik_success_input.Eval(context)[0] == 0:
                m[_N_UNPRESENTED] += 1
                self._finish_trial(s, t, NOT_PRESENTED)
                return True
            if self.presenting_input.Eval(context)[0] == 1:
                measured = self.measured_q_input.Eval(context)
                at_rest = np.max(np.abs(measured - self.rest)) <= self._rest_tolerance
                if at_rest or t - m[_T_PHASE] >= cfg.rest_timeout:
                    self._start_attempt(s, t, measured)
                    return True
                if not np.isfinite(m[_T_PRESENT]):
                    m[_T_PRESENT] = t  # presented; the participant is not back at rest yet
                    return True
        if t - m[_T_PHASE] > cfg.present_timeout:
            m[_N_UNPRESENTED] += 1
            self._finish_trial(s, t, PRESENT_TIMEOUT)
            return True
        return False

    def _start_attempt(self, s: "_Writer", t: float, measured: np.ndarray):
        m = s.m
        cfg = self.config
        q = m[_Q]
        duration = max(cfg.min_duration, MIN_JERK_PEAK_VELOCITY * np.max(np.abs(q - measured)) / cfg.peak_speed)
        m[_PHASE], m[_T_PHASE], m[_T_ATTEMPT] = ATTEMPT, t, t
        m[_START_REST] = float(np.max(np.abs(np.asarray(measured) - self.rest)))
        if not np.isfinite(m[_T_PRESENT]):
            m[_T_PRESENT] = t
        m[_LIMIT] = max(duration + cfg.settle_time, cfg.hold_time)
        s.set(self._target, q)
        s.set(self._window, np.zeros(1 + self._window_length * NUM_JOINTS))

    def _judge(self, s: "_Writer", context, t: float):
        m = s.m
        window = s.get(self._window)
        k, n = self._window_length, NUM_JOINTS
        count = int(window[0])
        slot = count % k
        window[1 + slot * n : 1 + (slot + 1) * n] = self.measured_q_input.Eval(context)
        window[0] = count + 1
        s.set(self._window, window)
        if t - m[_T_ATTEMPT] < m[_LIMIT] - 1e-9:
            return
        mean = window[1:].reshape(k, n)[: min(count + 1, k)].mean(axis=0)  # filled slots
        error = float(np.max(np.abs(mean - m[_Q])))
        m[_Y] = 1.0 if error <= self._tolerance else 0.0
        m[_ERROR] = error
        m[_PHASE], m[_T_PHASE] = OBSERVE, t
        s.set(self._observation, [*m[_Q], m[_Y], m[_N_TRIALS] + 1])
        s.set(self._target, self.rest)
        s.set(self._query_position, np.full(3, np.nan))

    def _finish_trial(self, s: "_Writer", t: float, status: int):
        m = s.m
        row = np.full(_RECORD_SIZE, np.nan)
        row[_R_Q] = m[_Q]
        row[_R_Y] = m[_Y] if status in (REACHED, MISSED) else 0.0
        row[_R_STATUS] = status
        row[_R_ENTROPY] = m[_ENTROPY]
        row[_R_T_REQUEST], row[_R_T_PRESENT] = m[_T_REQUEST], m[_T_PRESENT]
        row[_R_T_ATTEMPT], row[_R_T_END], row[_R_ERROR] = m[_T_ATTEMPT], t, m[_ERROR]
        row[_R_START_REST] = m[_START_REST]
        records = s.get(self._records)
        i = int(m[_N_TRIALS])
        records[i * _RECORD_SIZE : (i + 1) * _RECORD_SIZE] = row
        s.set(self._records, records)
        m[_N_TRIALS] += 1
        s.set(self._query_position, np.full(3, np.nan))
        s.set(self._target, self.rest)
        if m[_N_OBS] >= self.config.num_queries:
            m[_PHASE], m[_T_PHASE], m[_END] = DONE, t, END_BUDGET
        elif m[_N_UNPRESENTED] > self.config.max_unpresented:
            m[_PHASE], m[_T_PHASE], m[_END] = DONE, t, END_UNPRESENTED
        else:
            self._request_query(s, t)


class _Writer:
    """Collects one event's changes to the coordinator's discrete state."""

    def __init__(self, system: StudyCoordinator, discrete_state, machine: np.ndarray):
        self._system = system
        self._state = discrete_state
        self.m = machine

    def get(self, index) -> np.ndarray:
        return self._state.get_value(index).copy()

    def set(self, index, value) -> None:
        self._state.set_value(index, np.asarray(value, dtype=float))

    def flush(self) -> None:
        self._state.set_value(self._system._machine, self.m)
