"""The study's state machine after calibration: the sandwich task, condition by condition.

:class:`TaskCoordinator` runs in the same Diagram as the calibration's
:class:`~reach_drake.systems.coordinator.StudyCoordinator`. While the calibration runs it
forwards that coordinator's Panda command and human target; once the calibration is
``done`` it runs, for each condition (assistance policy) in its order, the four items:

1. plan: ask the :class:`~reach_drake.systems.assistance_planner.AssistancePlanner`
   (from the posterior the calibration left) whether to move the item and where;
2. pick and place (only when it moves the item): tcp above the item (``approach_height``),
   down to the item's centre, grasp (the weld switched on, only if the tcp is within
   ``grasp_tolerance`` of the item's centre), straight up, over to above the target, down
   until the item's bottom is ``release_height`` above the table, release, straight up,
   home. Every Panda motion goes through the PandaController's IK and path checks (key
   points outside the person's keep-out cylinder and above the table); the vertical
   approach and retreat keep the held item ``approach_height`` above the table while it
   moves sideways, and targets are kept outside the person's cylinder by the planner's
   caller. A failed IK or a timeout aborts the move (recorded; the person then tries the
   item where it is);
3. the person's attempts (at most ``max_attempts``): from rest, the participant's own
   posture choice for the item's hand goal (``choose_posture``: the participant's TRUE
   capability, body.choose_posture), a minimum-jerk reach, judged like a calibration
   trial from the PoseSensor: the mean measured posture over the last ``hold_time``,
   through the arm's forward kinematics, must put the hand within ``reach_tolerance``
   of the hand goal. A retrieved item goes onto the person's plate.

Between conditions the table is set again (every item back at its starting spot).
Weld switching, putting an item on the plate and re-setting the table change the
plant's Context, which a LeafSystem cannot do to another system: this system states
what it wants on its ``scene`` output and the study loop
(:func:`reach_drake.task_scenario.sync_scene`) applies it between simulator steps of
``period`` (the coordinator waits a tick for it to take effect).

Per item a record is kept in discrete state (:meth:`records`): condition, item, whether
it was moved, start / plan / rest positions, attempts, failures, success, the person's
reach distance, the robot's transport distance and the workload (time integral over
the attempts of sum_j (tau_j / tau_max_j)^2, tau_max the strength limit in the torque's
direction, from the motor controller's actuation).
"""


from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from ..space import NUM_JOINTS
from .assistance_planner import PLACEMENT_SIZE, REQUEST_SIZE
from ..start_check import OFF_REST_RAD


@dataclass
class TaskConfig:
    """Parameters of :class:`TaskCoordinator` (loadable with ``yaml_load_typed``)."""

    # Period [s] of the state machine (and of the study loop's scene sync).
    period: float = 0.04
    # Height [m] of the tcp above an item's centre before descending / after lifting.
    approach_height: float = 0.15
    # Height [m] of the item's bottom above the table when it is released.
    release_height: float = 0.02
    # The weld is switched on only when the tcp is within this distance [m] of the
    # item's centre.
    grasp_tolerance: float = 0.03
    # Longest wait [s] for one Panda motion.
    motion_timeout: float = 10.0
    # Time [s] the item is left to settle after release before the robot retreats.
    release_settle: float = 0.3
    # Attempts per item; an attempt is judged settle_time after the planned reach
    # duration max(min_duration, 1.875 max|dq| / peak_speed), from the mean measured
    # posture of the last hold_time s: reached when the hand is within reach_tolerance
    # [m] of the hand goal.
    max_attempts: int = 3
    reach_tolerance: float = 0.05
    hold_time: float = 0.4
    settle_time: float = 0.6
    peak_speed: float = 3.0
    min_duration: float = 0.4
    # The person's hand goal is the item's centre raised by its half height plus this
    # [m] (the palm just above the item).
    hand_above_item: float = 0.03
    # Before an attempt the person returns to rest: within rest_tolerance_deg on every
    # joint, or after rest_timeout s.
    rest_tolerance_deg: float = 10.0
    rest_timeout: float = 3.0

    def validate(self) -> None:
        for name in ("period", "approach_height", "grasp_tolerance", "motion_timeout",
                     "reach_tolerance", "hold_time", "peak_speed", "rest_tolerance_deg"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"TaskConfig.{name} must be > 0; got {value!r}")
        for name in ("release_height", "release_settle", "settle_time", "min_duration",
                     "hand_above_item", "rest_timeout"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"TaskConfig.{name} must be >= 0; got {value!r}")
        if not isinstance(self.max_attempts, int) or self.max_attempts < 1:
            raise ValueError(f"TaskConfig.max_attempts must be an integer >= 1; got {self.max_attempts!r}")


# Phases.
(CALIBRATE, PLAN, MOVE, GRASP, RELEASE, REST, ATTEMPT, NEXT_ITEM, RESET, DONE) = range(10)
PHASE_NAMES = ("calibrate", "plan", "move", "grasp", "release", "rest", "attempt",
               "next_item", "reset", "done")
# Motion steps of a pick and place (MOVE phase), in order; GRASP / RELEASE between.
_ABOVE_ITEM, _AT_ITEM, _LIFT, _ABOVE_TARGET, _LOWER, _RETREAT, _HOME = range(7)

# Machine vector.
(_PHASE, _COND, _ITEM, _T_PHASE, _CMD_ID, _REQ_ID, _STEP, _ATTEMPTS, _FAILS, _LIMIT,
 _WORK, _MOVED, _ABORT, _RESET_N, _HELD, _T_ITEM) = range(16)
_TARGET = slice(16, 19)   # planned target p_W (hand goal)
_GOAL = slice(19, 22)     # the person's hand goal this attempt
_PRED = 22
_MACHINE = 23

# Record columns.
R_COND, R_ITEM, R_MOVED, R_ABORT, R_PRED, R_ATTEMPTS, R_FAILS, R_SUCCESS = range(8)
R_START = slice(8, 11)
R_PLAN = slice(11, 14)
R_FINAL = slice(14, 17)
R_WORK, R_T_START, R_T_END, R_HAND_ERR = range(17, 21)
# Start check of the item's attempts: the largest distance of the measured posture from
# the rest posture when a reach started (largest joint difference, rad), and how many
# attempts started more than OFF_REST_RAD from it.
R_START_REST_MAX, R_OFF_REST = 21, 22
RECORD_SIZE = 23


class TaskCoordinator(LeafSystem):
    """Calibration hand-over, then per condition and item: plan -> pick and place ->
    attempts (module docstring).

    .. pydrake_system::

        name: TaskCoordinator
        input_ports:
        - calibration_done
        - calibration_panda_command
        - calibration_human_target
        - measured_q
        - presenting
        - ik_success
        - command_id
        - placement
        - item_positions
        - tcp_position
        - human_actuation
        output_ports:
        - panda_command
        - human_target
        - placement_request
        - scene
        - hand_goal

    Inputs: ``calibration_done`` (1,), ``calibration_panda_command`` (4,),
    ``calibration_human_target`` (4,) from the StudyCoordinator; ``measured_q`` (4,) from
    the PoseSensor; ``presenting``, ``ik_success``, ``command_id`` (1,) from the
    PandaController; ``placement`` (6,) from the AssistancePlanner; ``item_positions``
    (3 K,) item centres and ``tcp_position`` (3,) from the plant (via a small adapter);
    ``human_actuation`` (4,) the motor controller's torques.

    Outputs (discrete state, no feedthrough): ``panda_command`` (4,), ``human_target``
    (4,), ``placement_request`` (5,); ``scene`` (2 + K,) = [held item index (-1: none),
    table resets requested, retrieved flag per item] for the study loop;
    ``hand_goal`` (3,) the person's current hand goal (NaN when none).
    """

    def __init__(self, *, config: TaskConfig | None = None, conditions: Sequence[int],
                 item_names: Sequence[str], item_half_heights: Sequence[float],
                 rest, home_p_W, choose_posture: Callable, hand_position: Callable,
                 strength_upper, strength_lower):
        super().__init__()
        config = TaskConfig() if config is None else config
        config.validate()
        self.config = config
        self.conditions = [int(c) for c in conditions]
        self.item_names = tuple(item_names)
        self.K = len(self.item_names)
        self.half_heights = np.asarray(item_half_heights, dtype=float)
        self.rest = np.asarray(rest, dtype=float).copy()
        self.home = np.asarray(home_p_W, dtype=float).copy()
        self._choose = choose_posture
        self._fk = hand_position
        self._tau_up = np.asarray(strength_upper, dtype=float)
        self._tau_lo = -np.asarray(strength_lower, dtype=float)  # magnitudes
        self._window_length = max(1, int(round(config.hold_time / config.period)))
        self._rest_tol = np.deg2rad(config.rest_tolerance_deg)
        self.max_records = max(1, len(self.conditions) * self.K)
        n = NUM_JOINTS

        self.calibration_done_input = self.DeclareVectorInputPort("calibration_done", 1)
        self.calibration_panda_command_input = self.DeclareVectorInputPort("calibration_panda_command", 4)
        self.calibration_human_target_input = self.DeclareVectorInputPort("calibration_human_target", n)
        self.measured_q_input = self.DeclareVectorInputPort("measured_q", n)
        self.presenting_input = self.DeclareVectorInputPort("presenting", 1)
        self.ik_success_input = self.DeclareVectorInputPort("ik_success", 1)
        self.command_id_input = self.DeclareVectorInputPort("command_id", 1)
        self.placement_input = self.DeclareVectorInputPort("placement", PLACEMENT_SIZE)
        self.item_positions_input = self.DeclareVectorInputPort("item_positions", 3 * self.K)
        self.tcp_position_input = self.DeclareVectorInputPort("tcp_position", 3)
        self.human_actuation_input = self.DeclareVectorInputPort("human_actuation", n)

        machine = np.zeros(_MACHINE)
        machine[_HELD] = -1
        self._machine = self.DeclareDiscreteState(machine)
        self._window = self.DeclareDiscreteState(1 + self._window_length * n)
        self._records = self.DeclareDiscreteState(np.full(self.max_records * RECORD_SIZE, np.nan))
        self._command = self.DeclareDiscreteState(4)
        self._target = self.DeclareDiscreteState(self.rest.copy())
        self._request = self.DeclareDiscreteState(REQUEST_SIZE)
        scene = np.zeros(2 + self.K)
        scene[0] = -1
        self._scene = self.DeclareDiscreteState(scene)
        self._hand_goal = self.DeclareDiscreteState(np.full(3, np.nan))

        self.panda_command_output = self.DeclareStateOutputPort("panda_command", self._command)
        self.human_target_output = self.DeclareStateOutputPort("human_target", self._target)
        self.placement_request_output = self.DeclareStateOutputPort("placement_request", self._request)
        self.scene_output = self.DeclareStateOutputPort("scene", self._scene)
        self.hand_goal_output = self.DeclareStateOutputPort("hand_goal", self._hand_goal)
        self.DeclarePeriodicDiscreteUpdateEvent(config.period, 0.0, self._tick)

    # --------------------------------------------------------------- reading back
    def _m(self, context) -> np.ndarray:
        return context.get_discrete_state(self._machine).get_value()

    def phase(self, context) -> str:
        return PHASE_NAMES[int(self._m(context)[_PHASE])]

    def done(self, context) -> bool:
        return int(self._m(context)[_PHASE]) == DONE

    def records(self, context) -> np.ndarray:
        """(R, RECORD_SIZE) rows of the finished items (R <= conditions x items)."""
        rows = context.get_discrete_state(self._records).get_value().reshape(self.max_records, RECORD_SIZE)
        return rows[np.isfinite(rows[:, R_COND])].copy()

    def scene(self, context) -> np.ndarray:
        return context.get_discrete_state(self._scene).get_value().copy()

    def hand_goal_of(self, k: int, p_item) -> np.ndarray:
        """The person's hand goal for item k whose centre is at p_item."""
        return np.asarray(p_item, dtype=float) + [0.0, 0.0, self.half_heights[k] + self.config.hand_above_item]

    # ------------------------------------------------------------------- events
    def _tick(self, context, ds):
        t = context.get_time()
        m = self._m(context).copy()
        phase = int(m[_PHASE])
        if phase == DONE:
            return EventStatus.DidNothing()
        w = _W(self, ds, m)
        if phase == CALIBRATE:
            ds.set_value(self._command, self.calibration_panda_command_input.Eval(context))
            ds.set_value(self._target, self.calibration_human_target_input.Eval(context))
            if self.calibration_done_input.Eval(context)[0] == 1:
                ds.set_value(self._target, self.rest)
                self._start_item(w, context, t, condition=0, item=0, first=True)
        elif phase == PLAN:
            placement = self.placement_input.Eval(context)
            if placement[5] != m[_REQ_ID]:
                return EventStatus.DidNothing()
            m[_TARGET] = placement[1:4]
            m[_PRED] = placement[4]
            if placement[0] == 1:
                m[_MOVED] = 1
                self._motion(w, t, _ABOVE_ITEM, context)
            else:
                self._go_rest(w, t)
        elif phase == MOVE:
            self._check_motion(w, context, t)
        elif phase == GRASP:
            if t - m[_T_PHASE] >= 2 * self.config.period - 1e-9:
                self._motion(w, t, _LIFT, context)
        elif phase == RELEASE:
            if t - m[_T_PHASE] >= self.config.release_settle - 1e-9:
                self._motion(w, t, _RETREAT, context)
        elif phase == REST:
            measured = self.measured_q_input.Eval(context)
            at_rest = np.max(np.abs(measured - self.rest)) <= self._rest_tol
            if at_rest or t - m[_T_PHASE] >= self.config.rest_timeout:
                self._start_attempt(w, context, t, measured)
            else:
                return EventStatus.DidNothing()
        elif phase == ATTEMPT:
            self._judge(w, context, t)
        elif phase == NEXT_ITEM:
            if t - m[_T_PHASE] < 2 * self.config.period - 1e-9:
                return EventStatus.DidNothing()
            item, cond = int(m[_ITEM]) + 1, int(m[_COND])
            if item >= self.K:
                item, cond = 0, cond + 1
                if cond >= len(self.conditions):
                    m[_PHASE], m[_T_PHASE] = DONE, t
                    w.flush()
                    return EventStatus.Succeeded()
                scene = w.get(self._scene)
                scene[1] += 1  # set the table again
                scene[2:] = 0
                w.set(self._scene, scene)
                m[_PHASE], m[_T_PHASE], m[_COND], m[_ITEM] = RESET, t, cond, item
            else:
                self._start_item(w, context, t, condition=cond, item=item)
        elif phase == RESET:
            if t - m[_T_PHASE] < 2 * self.config.period - 1e-9:
                return EventStatus.DidNothing()
            self._start_item(w, context, t, condition=int(m[_COND]), item=0)
        w.flush()
        return EventStatus.Succeeded()

    def _item_position(self, context, k: int) -> np.ndarray:
        return self.item_positions_input.Eval(context)[3 * k : 3 * k + 3].copy()

    def _start_item(self, w, context, t, *, condition: int, item: int, first: bool = False):
        m = w.m
        m[_COND], m[_ITEM] = condition, item
        m[_ATTEMPTS] = m[_FAILS] = m[_WORK] = m[_MOVED] = m[_ABORT] = 0
        m[_STEP] = -1
        m[_T_ITEM] = t
        m[_REQ_ID] += 1
        p = self._item_position(context, item)
        goal = self.hand_goal_of(item, p)
        w.set(self._request, [*goal, self.conditions[condition], m[_REQ_ID]])
        row = np.full(RECORD_SIZE, np.nan)
        row[R_COND], row[R_ITEM] = condition, item
        row[R_START] = p
        row[R_T_START] = t
        self._write_record(w, row)
        m[_PHASE], m[_T_PHASE] = PLAN, t
        if first:
            self._command_panda(w, self.home)

    def _command_panda(self, w, p_W):
        w.m[_CMD_ID] += 1
        w.set(self._command, [*p_W, w.m[_CMD_ID]])

    def _motion_goal(self, step: int, w) -> np.ndarray:
        k = int(w.m[_ITEM])
        up = np.array([0.0, 0.0, self.config.approach_height])
        start = self._row(w)[R_START]
        target_goal = w.m[_TARGET]
        # The plan is a hand goal; the item's centre goes half height + hand_above_item below.
        target = target_goal - [0.0, 0.0, self.half_heights[k] + self.config.hand_above_item]
        if step == _ABOVE_ITEM:
            return start + up
        if step == _AT_ITEM:
            return start
        if step == _LIFT:
            return start + up
        if step == _ABOVE_TARGET:
            return target + up
        if step == _LOWER:
            return target + [0.0, 0.0, self.config.release_height]
        if step == _RETREAT:
            return target + up
        return self.home

    def _motion(self, w, t, step: int, context):
        m = w.m
        m[_STEP] = step
        m[_PHASE], m[_T_PHASE] = MOVE, t
        self._command_panda(w, self._motion_goal(step, w))

    def _check_motion(self, w, context, t):
        m = w.m
        cfg = self.config
        step = int(m[_STEP])
        arrived = False
        if self.command_id_input.Eval(context)[0] == m[_CMD_ID]:
            if self.ik_success_input.Eval(context)[0] == 0:
                return self._abort(w, context, t)
            arrived = self.presenting_input.Eval(context)[0] == 1
        if not arrived:
            if t - m[_T_PHASE] > cfg.motion_timeout:
                return self._abort(w, context, t)
            return
        if step == _AT_ITEM:
            tcp = self.tcp_position_input.Eval(context)
            p = self._item_position(context, int(m[_ITEM]))
            if np.linalg.norm(tcp - p) > cfg.grasp_tolerance:
                return self._abort(w, context, t)
            self._set_held(w, int(m[_ITEM]))
            m[_PHASE], m[_T_PHASE] = GRASP, t
        elif step == _LOWER:
            self._set_held(w, -1)
            m[_PHASE], m[_T_PHASE] = RELEASE, t
        elif step == _HOME:
            self._go_rest(w, t)
        else:
            self._motion(w, t, step + 1, context)

    def _abort(self, w, context, t):
        """A pick and place that cannot go on: drop nothing mid-air (release only once
        lowered), go home, and let the person try the item where it is."""
        m = w.m
        m[_ABORT] = 1
        held = int(m[_HELD])
        if held >= 0 and int(m[_STEP]) < _LOWER:
            # Holding it above the table: lower it where it is first.
            self._set_held(w, -1)
        m[_STEP] = _HOME
        m[_PHASE], m[_T_PHASE] = MOVE, t
        self._command_panda(w, self.home)

    def _set_held(self, w, k: int):
        w.m[_HELD] = k
        scene = w.get(self._scene)
        scene[0] = k
        w.set(self._scene, scene)

    def _go_rest(self, w, t):
        m = w.m
        m[_PHASE], m[_T_PHASE] = REST, t
        w.set(self._target, self.rest)
        w.set(self._hand_goal, np.full(3, np.nan))

    def _start_attempt(self, w, context, t, measured):
        m = w.m
        cfg = self.config
        k = int(m[_ITEM])
        p = self._item_position(context, k)
        goal = self.hand_goal_of(k, p)
        q = np.asarray(self._choose(goal), dtype=float).reshape(NUM_JOINTS)
        duration = max(cfg.min_duration, 1.875 * np.max(np.abs(q - measured)) / cfg.peak_speed)
        m[_LIMIT] = max(duration + cfg.settle_time, cfg.hold_time)
        m[_GOAL] = goal
        m[_PHASE], m[_T_PHASE] = ATTEMPT, t
        m[_ATTEMPTS] += 1
        w.set(self._target, q)
        w.set(self._hand_goal, goal)
        w.set(self._window, np.zeros(1 + self._window_length * NUM_JOINTS))
        row = self._row(w)
        if m[_ATTEMPTS] == 1:
            row[R_FINAL] = p
            row[R_START_REST_MAX], row[R_OFF_REST] = 0.0, 0.0
        start = float(np.max(np.abs(np.asarray(measured, dtype=float) - self.rest)))
        row[R_START_REST_MAX] = max(row[R_START_REST_MAX], start)
        row[R_OFF_REST] += float(start > OFF_REST_RAD)
        self._write_record(w, row)

    def _judge(self, w, context, t):
        m = w.m
        cfg = self.config
        tau = self.human_actuation_input.Eval(context)
        limit = np.where(tau >= 0, self._tau_up, self._tau_lo)
        m[_WORK] += cfg.period * float(np.sum((tau / np.maximum(limit, 1e-9)) ** 2))
        window = w.get(self._window)
        k, n = self._window_length, NUM_JOINTS
        count = int(window[0])
        slot = count % k
        window[1 + slot * n : 1 + (slot + 1) * n] = self.measured_q_input.Eval(context)
        window[0] = count + 1
        w.set(self._window, window)
        if t - m[_T_PHASE] < m[_LIMIT] - 1e-9:
            return
        mean = window[1:].reshape(k, n)[: min(count + 1, k)].mean(axis=0)
        error = float(np.linalg.norm(self._fk(mean) - m[_GOAL]))
        success = error <= cfg.reach_tolerance
        if not success:
            m[_FAILS] += 1
        if success or m[_ATTEMPTS] >= cfg.max_attempts:
            row = self._row(w)
            row[R_MOVED], row[R_ABORT], row[R_PRED] = m[_MOVED], m[_ABORT], m[_PRED]
            row[R_ATTEMPTS], row[R_FAILS], row[R_SUCCESS] = m[_ATTEMPTS], m[_FAILS], float(success)
            row[R_PLAN] = m[_TARGET]
            row[R_WORK], row[R_T_END], row[R_HAND_ERR] = m[_WORK], t, error
            self._write_record(w, row)
            if success:
                scene = w.get(self._scene)
                scene[2 + int(m[_ITEM])] = 1  # onto the plate
                w.set(self._scene, scene)
            m[_PHASE], m[_T_PHASE] = NEXT_ITEM, t
            w.set(self._target, self.rest)
            w.set(self._hand_goal, np.full(3, np.nan))
        else:
            self._go_rest(w, t)

    # ------------------------------------------------------------------ records
    def _record_index(self, m) -> int:
        return int(m[_COND]) * self.K + int(m[_ITEM])

    def _row(self, w) -> np.ndarray:
        """The record of the item in progress (this event's copy)."""
        i = self._record_index(w.m)
        return w.get_records()[i * RECORD_SIZE : (i + 1) * RECORD_SIZE].copy()

    def _write_record(self, w, row):
        records = w.get_records()
        i = self._record_index(w.m)
        records[i * RECORD_SIZE : (i + 1) * RECORD_SIZE] = row


class _W:
    """One event's writes to the coordinator's discrete state (``ds`` starts as a copy
    of the current state, so reads through it see this event's earlier writes)."""

    def __init__(self, system: TaskCoordinator, ds, m):
        self.s, self.ds, self.m = system, ds, m
        self._records = None

    def get(self, index) -> np.ndarray:
        return self.ds.get_value(index).copy()

    def set(self, index, value) -> None:
        self.ds.set_value(index, np.asarray(value, dtype=float))

    def get_records(self) -> np.ndarray:
        if self._records is None:
            self._records = self.ds.get_value(self.s._records).copy()
        return self._records

    def flush(self) -> None:
        if self._records is not None:
            self.ds.set_value(self.s._records, self._records)
        self.ds.set_value(self.s._machine, self.m)
