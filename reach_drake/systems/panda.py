"""The Franka Emika Panda that presents the target object to the person.

:func:`add_panda` adds the project's Panda model (``models/panda/panda.sdf``: Franka's
published kinematics, limits and identified inertias, primitive shapes, the Franka Hand
with its fingers welded around the target) to a plant, welded at ``X_WBase``.

:class:`PandaController` moves the gripper, and so the target it holds, to a commanded
position p_WTarget: on each new command it solves inverse kinematics, plans a smooth
joint trajectory (quintic, rest at the goal, durations from Franka's velocity and
acceleration limits) and tracks it by computed torque in Drake's C++ systems
(``InverseDynamics`` on a Panda-only control plant, PD on the joint error).
Decisions run at event rate (:attr:`PandaControllerConfig.planner_period`); per plant
step only a quintic polynomial is evaluated in Python.

Scene conventions (world frame W): x forward (the way the seated person faces), y to
the person's left, z up, origin on the floor under the seat. The Panda stands on the
table at p_WBase = (1.10, -0.20, 0.72), turned by yaw = pi to face the person.

Keeping clear of the person (what the IK enforces; the trajectory between two solutions
is checked against the same constraints, and routed through :data:`Q_READY` when the
straight joint-space path would break them):

- the person's torso, shoulders and head are a vertical cylinder (axis through
  ``person_axis_xy``, radius ``person_radius``); the robot's key points (elbow, forearm,
  wrist, flange, hand; not the held target itself) keep ``link_clearance`` (link
  half-thickness plus a margin) outside it;
- the same points stay ``table_clearance`` above the table top;
- optionally (``keep_out_boxes``, e.g. the ARAT study's shelf board) the same points
  stay ``box_clearance`` outside each axis-aligned box. This is not convex, so the IK
  checks it on each solution (a solution inside a box is rejected and the next
  initial guess tried) and the path check samples it.

The target itself is exempt: it is presented where the person's hand should go.
With ``tcp_clearance`` > 0 (an object carried at the tcp, e.g. the ARAT cube) the tcp
is checked on the trajectory too: ``tcp_clearance`` outside the person's cylinder and
the keep-out boxes and above the table top (the carried object's half height, less a
few mm, so that it can be set down on a surface).
"""

import logging
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.solvers import Solve
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Adder, MatrixGain, Saturation

from .parsing import make_parser
from ..body import MIN_JERK_PEAK_ACCELERATION, MIN_JERK_PEAK_VELOCITY, TABLE_TOP_Z

_log = logging.getLogger(__name__)

PANDA_PACKAGE_NAME = "reach_drake_panda"
PANDA_MODEL_URL = f"package://{PANDA_PACKAGE_NAME}/panda.sdf"
TARGET_MODEL_URL = f"package://{PANDA_PACKAGE_NAME}/target.sdf"

#: Names of the 7 actuated arm joints, base to flange.
ARM_JOINT_NAMES: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, 8))
NUM_ARM_JOINTS = 7

#: Frame at the grasp point between the finger pads (the held target's centre).
TCP_FRAME_NAME = "tcp"
BASE_FRAME_NAME = "panda_link0"
TARGET_MODEL_NAME = "panda_target"

#: Franka's "ready" posture (franka_ros / libfranka examples): upright, hand down.
Q_READY = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])

#: A presenting posture: tcp 0.65 m in front of the base at 0.33 m above it,
#: approaching 45 deg down (the IK solution for p_WTarget = (0.45, -0.20, 1.05) in the
#: default scene). An IK initial guess besides :data:`Q_READY` and the current posture.
Q_REACH = np.array([0.0, 0.1, 0.0, -2.26, 0.0, 3.09, np.pi / 4])

#: The scene's default Panda base position [m] in W (on the table top) and yaw [rad]
#: (pi: facing the person). A scenario's ``panda.base_xyz`` / ``panda.base_yaw`` move it.
PANDA_BASE_XYZ_DEFAULT = (1.10, -0.20, TABLE_TOP_Z)
PANDA_BASE_YAW_DEFAULT = np.pi
X_W_PANDA_BASE_DEFAULT = RigidTransform(RollPitchYaw(0.0, 0.0, PANDA_BASE_YAW_DEFAULT), list(PANDA_BASE_XYZ_DEFAULT))

#: Height [m] of panda_link2's origin (the shoulder, joint 2's centre) above the base
#: frame panda_link0 (Franka's DH parameter d1; models/panda/panda.sdf).
PANDA_SHOULDER_ABOVE_BASE = 0.333


def panda_shoulder_position(base_xyz=PANDA_BASE_XYZ_DEFAULT) -> np.ndarray:
    """p_WShoulder [m] of a Panda whose base (panda_link0) stands upright at ``base_xyz``
    (any yaw): where panda_link2 is at every arm posture (joint 1 turns about the base's
    vertical axis through it), without building a plant."""
    return np.asarray(base_xyz, dtype=float) + [0.0, 0.0, PANDA_SHOULDER_ABOVE_BASE]

#: Robot points kept clear of the person and the table: (frame, p_FP) pairs.
_CLEARANCE_POINTS: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("panda_link3", (0.0, 0.0, 0.0)),  # top of the upper arm
    ("panda_link4", (0.0, 0.0, 0.0)),  # elbow (joint 4)
    ("panda_link5", (0.0, 0.0, -0.2)),  # middle of the forearm
    ("panda_link5", (0.0, 0.0, 0.0)),  # wrist (joints 5 and 6)
    ("panda_link7", (0.0, 0.0, 0.0)),  # joint 7
    ("panda_hand", (0.0, 0.0, 0.0)),  # flange / hand
)


#: Extra points (frame, p_FP) kept outside the keep-out boxes (with the clearance
#: points): the forearm's length, joint 6, the hand's corners and the finger tips
#: (models/panda/panda.sdf; link radii <= 0.06 m, the hand 0.2 m wide), because a box's
#: edge can pass between the sparse clearance points. The finger tips (9 mm below the
#: tcp, 2 x 1.2 cm) keep only :data:`FINGER_TIP_CLEARANCE` (they go down to a cube
#: standing on a board).
FINGER_TIP_CLEARANCE = 0.01
_FINGER_TIPS: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("panda_hand", (0.0, 0.03, 0.112)),
    ("panda_hand", (0.0, -0.03, 0.112)),
)
_BOX_POINTS: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("panda_link5", (0.0, 0.0, -0.06)),
    ("panda_link5", (0.0, 0.0, -0.13)),
    ("panda_link5", (0.0, 0.0, -0.26)),
    ("panda_link6", (0.044, 0.0, 0.0)),
    ("panda_link7", (0.0, 0.0, 0.0535)),
    ("panda_hand", (0.0, 0.09, 0.03)),
    ("panda_hand", (0.0, -0.09, 0.03)),
)


def add_panda(
    plant: MultibodyPlant,
    *,
    parser: Parser | None = None,
    X_WBase: RigidTransform = X_W_PANDA_BASE_DEFAULT,
    with_target: bool = True,
) -> ModelInstanceIndex:
    """Adds the Panda (and the target it holds) to ``plant``; returns its instance.

    The base ``panda_link0`` is welded to the world at ``X_WBase``; with
    ``with_target`` the target sphere (model ``panda_target``) is welded at the
    ``tcp`` frame. The default positions are :data:`Q_READY`. The plant must not be
    finalized yet.

    Args:
        plant: the plant to add to.
        parser: a parser for ``plant`` (its package map gets ``reach_drake_panda``
            if missing); when None, a new one without the remote ``drake_models``
            package.
        X_WBase: pose of the base in the world.
        with_target: also add and weld the target object.
    """
    if plant.is_finalized():
        raise ValueError("add_panda needs a plant that is not finalized yet")
    # One recipe for every parser (offline, the project's packages): systems/parsing.py.
    try:
        parser = make_parser(plant, parser)
    except ValueError:
        raise ValueError("add_panda: `parser` was made for a different plant") from None
    (panda,) = parser.AddModelsFromUrl(PANDA_MODEL_URL)
    plant.WeldFrames(
        plant.world_frame(), plant.GetFrameByName(BASE_FRAME_NAME, panda), X_WBase
    )
    if with_target:
        (target,) = parser.AddModelsFromUrl(TARGET_MODEL_URL)
        plant.WeldFrames(
            plant.GetFrameByName(TCP_FRAME_NAME, panda),
            plant.GetBodyByName("target", target).body_frame(),
        )
    for name, q in zip(ARM_JOINT_NAMES, Q_READY):
        plant.GetJointByName(name, panda).set_default_angle(q)
    return panda


@dataclass
class PandaControllerConfig:
    """Parameters of :class:`PandaController` (loadable with ``yaml_load_typed``)."""

    # Computed-torque gains on the joint error, same for every joint: position
    # [1/s^2] and velocity [1/s] (critically damped: kd = 2 sqrt(kp)).
    kp: float = 100.0
    kd: float = 20.0
    # Period [s] at which a new command is detected and arrival is checked.
    planner_period: float = 0.02
    # Fraction of Franka's joint velocity and acceleration limits a trajectory may use
    # (slow near a person).
    speed_fraction: float = 0.4
    # Shortest duration [s] of a trajectory segment.
    min_duration: float = 0.5
    # The target counts as presented when the trajectory is over, the tcp is within
    # this distance [m] of the command and every joint is slower than arrival_speed.
    arrival_tolerance: float = 0.01
    arrival_speed: float = 0.05
    # Half-width [m] of the box the IK puts the tcp in around the commanded position.
    ik_position_tolerance: float = 1e-4
    # Margin [rad] kept from each joint's position limits.
    joint_limit_margin: float = 0.05
    # Soft IK costs: angle between the gripper's approach axis (tcp z) and the
    # direction from the base toward the target, horizontal then tilted down by
    # approach_tilt [rad] (weight * (1 - cos)); squared distance to the posture
    # Q_READY (weight per rad^2). The Panda's wrist (joint 6 <= 3.75 rad) reaches a
    # horizontal approach at shoulder height only at its limits; 45 deg down is a
    # natural hand-over pose.
    approach_weight: float = 1.0
    approach_tilt: float = np.pi / 4
    posture_weight: float = 0.01
    # The person's keep-out cylinder: vertical axis through (x, y) [m] in W and radius
    # [m] covering torso, shoulders and head.
    person_axis_xy: list[float] = field(default_factory=lambda: [-0.05, 0.0])
    person_radius: float = 0.22
    # Distance [m] robot key points keep outside the person's cylinder (link radius
    # 0.06 plus margin).
    link_clearance: float = 0.10
    # Table top height [m] and the height [m] robot key points keep above it.
    table_top_z: float = TABLE_TOP_Z
    table_clearance: float = 0.08
    # Samples per trajectory segment checked against the clearance constraints.
    num_path_checks: int = 20
    # Where the scene welds the Panda's base (panda_link0): position [m] in W and yaw
    # [rad] about W's z (build_diagram reads these; the controller reads the pose back
    # from the plant). The default stands at the far side of the table facing the person.
    base_xyz: list[float] = field(default_factory=lambda: list(PANDA_BASE_XYZ_DEFAULT))
    base_yaw: float = PANDA_BASE_YAW_DEFAULT
    # Axis-aligned boxes [xmin, ymin, zmin, xmax, ymax, zmax] [m] in W (furniture such
    # as a shelf board) that the key points (and more points along the forearm, hand
    # and fingers) keep box_clearance [m] outside of (checked on IK solutions and
    # sampled on paths; none by default). Link radius 0.06 plus 1 cm.
    keep_out_boxes: list[list[float]] = field(default_factory=list)
    box_clearance: float = 0.07
    # Clearance [m] of the tcp (a carried object's centre) from the person's cylinder
    # and the keep-out boxes and above the table top, checked on paths; 0: the tcp is
    # not checked (the calibration target is presented where the hand should go).
    tcp_clearance: float = 0.0
    # When neither the straight joint-space path nor the one via Q_READY is clear, try
    # IK solutions at this many points along the tcp's straight line (0: do not; the
    # ARAT study's vertical descents beside the shelf board need it).
    cartesian_steps: int = 0

    def base_pose(self) -> RigidTransform:
        """X_WBase from ``base_xyz`` and ``base_yaw``."""
        return RigidTransform(RollPitchYaw(0.0, 0.0, float(self.base_yaw)), [float(v) for v in self.base_xyz])

    def validate(self) -> None:
        """Raises ``ValueError`` naming the first bad field."""
        positive = (
            "kp", "kd", "planner_period", "speed_fraction", "min_duration",
            "arrival_tolerance", "arrival_speed", "ik_position_tolerance",
            "person_radius", "num_path_checks",
        )  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"PandaControllerConfig.{name} must be > 0; got {value!r}")
        non_negative = (
            "joint_limit_margin", "approach_weight", "approach_tilt", "posture_weight",
            "link_clearance", "table_clearance", "box_clearance", "tcp_clearance",
        )  # fmt: skip
        for name in non_negative:
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"PandaControllerConfig.{name} must be >= 0; got {value!r}")
        if self.speed_fraction > 1:
            raise ValueError(
                f"PandaControllerConfig.speed_fraction must be <= 1; got {self.speed_fraction!r}"
            )
        if not isinstance(self.cartesian_steps, int) or self.cartesian_steps < 0:
            raise ValueError(
                f"PandaControllerConfig.cartesian_steps must be an integer >= 0; got {self.cartesian_steps!r}")
        if len(self.base_xyz) != 3 or not np.all(np.isfinite(self.base_xyz)) or not np.isfinite(self.base_yaw):
            raise ValueError(
                f"PandaControllerConfig.base_xyz must be 3 finite numbers and base_yaw finite; "
                f"got {self.base_xyz!r}, {self.base_yaw!r}")
        for k, box in enumerate(self.keep_out_boxes):
            b = np.asarray(box, dtype=float)
            if b.shape != (6,) or not np.all(np.isfinite(b)) or np.any(b[3:] <= b[:3]):
                raise ValueError(
                    f"PandaControllerConfig.keep_out_boxes[{k}] must be [xmin, ymin, zmin, xmax, ymax, "
                    f"zmax] with max > min; got {box!r}")
        if len(self.person_axis_xy) != 2 or not np.all(np.isfinite(self.person_axis_xy)):
            raise ValueError(
                "PandaControllerConfig.person_axis_xy must be 2 finite numbers; "
                f"got {self.person_axis_xy!r}"
            )


@dataclass(frozen=True)
class _JointPlan:
    """A piecewise-quintic joint trajectory; holds ``q_final`` after the last break.

    Segment k spans [breaks[k], breaks[k+1]] with q(t) = sum_i coeffs[k, i] tau^i,
    tau = t - breaks[k].
    """

    breaks: np.ndarray  # (K+1,)
    coeffs: np.ndarray  # (K, 6, 7)
    q_final: np.ndarray  # (7,)

    def __post_init__(self):
        for array in (self.breaks, self.coeffs, self.q_final):
            array.setflags(write=False)

    def __deepcopy__(self, memo) -> "_JointPlan":
        # Immutable, so sharing is safe; spares a copy at every unrestricted update.
        return self

    @staticmethod
    def hold(q: np.ndarray) -> "_JointPlan":
        return _JointPlan(np.zeros(1), np.zeros((0, 6, NUM_ARM_JOINTS)), q.copy())

    @property
    def end_time(self) -> float:
        return float(self.breaks[-1])

    def evaluate(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, v, vdot) at time t."""
        k = int(np.searchsorted(self.breaks, t, side="right")) - 1
        if k < 0 or k >= len(self.coeffs):
            zero = np.zeros(NUM_ARM_JOINTS)
            return self.q_final, zero, zero
        c = self.coeffs[k]
        s = t - self.breaks[k]
        q = c[0] + s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * c[5]))))
        v = c[1] + s * (2 * c[2] + s * (3 * c[3] + s * (4 * c[4] + s * 5 * c[5])))
        a = 2 * c[2] + s * (6 * c[3] + s * (12 * c[4] + s * 20 * c[5]))
        return q, v, a


def _quintic_to_rest(q0, v0, a0, q1, T) -> np.ndarray:
    """Coefficients (6, n) of the quintic from (q0, v0, a0) at 0 to (q1, 0, 0) at T."""
    d = q1 - q0
    return np.stack(
        [
            q0,
            v0,
            a0 / 2,
            (20 * d - 12 * v0 * T - 3 * a0 * T**2) / (2 * T**3),
            (-30 * d + 16 * v0 * T + 3 * a0 * T**2) / (2 * T**4),
            (12 * d - 6 * v0 * T - a0 * T**2) / (2 * T**5),
        ]
    )


class PandaPlanner(LeafSystem):
    """Turns position commands into joint trajectories (IK + quintic), at event rate.

    Every ``planner_period`` it reads ``command``; when its id (element 3) differs from
    the last one handled and is not 0, it solves IK for the tcp at p_WTarget (elements
    0-2) from the current reference and, on success, replaces the trajectory with one
    that starts from the current reference (position, velocity, acceleration) and
    comes to rest at the solution. It also sets ``presenting`` once the robot has
    arrived. ``desired_state`` and ``desired_acceleration`` evaluate the trajectory at
    the context time (they depend on time and state only).

    .. pydrake_system::

        name: PandaPlanner
        input_ports:
        - command
        - panda_state
        output_ports:
        - desired_state
        - desired_acceleration
        - presenting
        - ik_success
        - command_id

    - ``command`` (4,): [p_WTarget (3) in m, command id]. Change the id (e.g. count
      up) for each new command; 0 means "no command yet".
    - ``panda_state`` (14,): the Panda's measured [q; v].
    - ``desired_state`` (14,): reference [q_d; v_d]; ``desired_acceleration`` (7,).
    - ``presenting`` (1,): 1 when the IK of the last command succeeded, its trajectory
      is over and the tcp rests within ``arrival_tolerance`` of p_WTarget; else 0.
    - ``ik_success`` (1,): 1 when the IK of the last handled command succeeded (the
      robot moves there), 0 when it failed (the robot stays where it was) or before
      any command.
    - ``command_id`` (1,): the id of the last handled command, so that a caller knows
      which command ``ik_success`` and ``presenting`` refer to.
    """

    def __init__(
        self,
        *,
        control_plant: MultibodyPlant,
        config: PandaControllerConfig,
    ):
        super().__init__()
        config.validate()
        if control_plant.num_positions() != NUM_ARM_JOINTS:
            raise ValueError(
                "PandaPlanner needs a plant holding only the Panda (7 positions); got "
                f"{control_plant.num_positions()} positions"
            )
        self._plant = control_plant
        self._context = control_plant.CreateDefaultContext()
        self._config = config
        world = control_plant.world_frame()
        self._tcp = control_plant.GetFrameByName(TCP_FRAME_NAME)
        X_WBase = control_plant.GetFrameByName(BASE_FRAME_NAME).CalcPoseInWorld(
            self._context
        )
        self._p_WBase = X_WBase.translation()
        self._base_forward = X_WBase.rotation().matrix()[:, 0]
        self._clearance_points = [
            (control_plant.GetFrameByName(name), np.array(p)) for name, p in _CLEARANCE_POINTS
        ]
        margin = config.joint_limit_margin
        self._q_lower = control_plant.GetPositionLowerLimits() + margin
        self._q_upper = control_plant.GetPositionUpperLimits() - margin
        self._v_max = control_plant.GetVelocityUpperLimits() * config.speed_fraction
        self._a_max = control_plant.GetAccelerationUpperLimits() * config.speed_fraction
        self._world = world
        self._boxes = [np.asarray(b, dtype=float) for b in config.keep_out_boxes]
        self._box_points = [
            (control_plant.GetFrameByName(name), np.array(p)) for name, p in _BOX_POINTS
        ]
        self._finger_tips = [
            (control_plant.GetFrameByName(name), np.array(p)) for name, p in _FINGER_TIPS
        ]

        self.command_input = self.DeclareVectorInputPort("command", 4)
        self.panda_state_input = self.DeclareVectorInputPort("panda_state", 2 * NUM_ARM_JOINTS)

        self._plan_index = self.DeclareAbstractState(
            AbstractValue.Make(_JointPlan.hold(Q_READY))
        )
        self._target_index = self.DeclareDiscreteState(3)
        self._presenting_index = self.DeclareDiscreteState(1)
        self._ik_success_index = self.DeclareDiscreteState(1)
        self._command_id_index = self.DeclareDiscreteState(1)

        tickets = {self.time_ticket(), self.abstract_state_ticket(self._plan_index)}
        self.desired_state_output = self.DeclareVectorOutputPort(
            "desired_state", 2 * NUM_ARM_JOINTS, self._calc_desired_state,
            prerequisites_of_calc=tickets,
        )  # fmt: skip
        self.desired_acceleration_output = self.DeclareVectorOutputPort(
            "desired_acceleration", NUM_ARM_JOINTS, self._calc_desired_acceleration,
            prerequisites_of_calc=tickets,
        )  # fmt: skip
        self.presenting_output = self.DeclareStateOutputPort(
            "presenting", self._presenting_index
        )
        self.ik_success_output = self.DeclareStateOutputPort(
            "ik_success", self._ik_success_index
        )
        self.command_id_output = self.DeclareStateOutputPort(
            "command_id", self._command_id_index
        )

        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            period_sec=config.planner_period, offset_sec=0.0, update=self._update
        )

    # ------------------------------------------------------------------ outputs
    def _plan(self, context) -> _JointPlan:
        return context.get_abstract_state(self._plan_index).get_value()

    def _calc_desired_state(self, context, output):
        q, v, _ = self._plan(context).evaluate(context.get_time())
        output.SetFromVector(np.concatenate([q, v]))

    def _calc_desired_acceleration(self, context, output):
        output.SetFromVector(self._plan(context).evaluate(context.get_time())[2])

    # ------------------------------------------------------------------- events
    def _initialize(self, context, state):
        q = self.panda_state_input.Eval(context)[:NUM_ARM_JOINTS]
        state.get_mutable_abstract_state(self._plan_index).set_value(_JointPlan.hold(q))

    def _update(self, context, state):
        t = context.get_time()
        command = self.command_input.Eval(context)
        command_id = command[3]
        plan = self._plan(context)
        last_id = context.get_discrete_state(self._command_id_index).get_value()[0]
        if command_id != last_id and command_id != 0:
            p_WTarget = command[:3]
            if not np.all(np.isfinite(command)):
                raise ValueError(
                    f"PandaPlanner: command {command_id} has a non-finite value: {command}"
                )
            new_plan = self._plan_motion(p_WTarget, plan, t)
            state.get_mutable_discrete_state(self._command_id_index).set_value([command_id])
            state.get_mutable_discrete_state(self._target_index).set_value(p_WTarget)
            state.get_mutable_discrete_state(self._presenting_index).set_value([0.0])
            state.get_mutable_discrete_state(self._ik_success_index).set_value(
                [float(new_plan is not None)]
            )
            if new_plan is not None:
                state.get_mutable_abstract_state(self._plan_index).set_value(new_plan)
            return
        ik_success = context.get_discrete_state(self._ik_success_index).get_value()[0]
        presenting = 0.0
        if ik_success and t >= plan.end_time:
            x = self.panda_state_input.Eval(context)
            p_WTarget = context.get_discrete_state(self._target_index).get_value()
            self._plant.SetPositions(self._context, x[:NUM_ARM_JOINTS])
            p_WTcp = self._tcp.CalcPoseInWorld(self._context).translation()
            arrived = np.linalg.norm(p_WTcp - p_WTarget) <= self._config.arrival_tolerance
            settled = np.max(np.abs(x[NUM_ARM_JOINTS:])) <= self._config.arrival_speed
            presenting = float(arrived and settled)
        state.get_mutable_discrete_state(self._presenting_index).set_value([presenting])

    # ----------------------------------------------------------------- planning
    def _plan_motion(self, p_WTarget, plan: _JointPlan, t: float) -> _JointPlan | None:
        """A trajectory from the reference at t to an IK solution; None on failure."""
        q0, v0, a0 = plan.evaluate(t)
        return self._plan_from(t, q0, v0, a0, np.asarray(p_WTarget, dtype=float))

    def _plan_from(self, t, q0, v0, a0, p_WTarget) -> _JointPlan | None:
        """The first clear candidate: straight to the IK solution, via :data:`Q_READY`,
        then (``cartesian_steps`` > 0) through IK solutions along the tcp's straight line."""
        q_goal = self.solve_ik(p_WTarget, q_guess=q0)
        if q_goal is None:
            return None
        for waypoints in ([q_goal], [Q_READY, q_goal]):
            candidate = self._quintic_plan(t, q0, v0, a0, waypoints)
            if self._path_is_clear(candidate):
                return candidate
        if self._config.cartesian_steps > 0:
            waypoints = self._cartesian_waypoints(q0, p_WTarget)
            if waypoints is not None:
                candidate = self._quintic_plan(t, q0, v0, a0, waypoints)
                if self._path_is_clear(candidate):
                    return candidate
        _log.info(
            "PandaPlanner: no clear path to p_WTarget = %s (direct, via Q_READY or along a line)",
            np.array2string(p_WTarget, precision=3),
        )
        return None

    def _cartesian_waypoints(self, q0, p_WTarget) -> list | None:
        """IK solutions at ``cartesian_steps`` points evenly along the straight line from
        the tcp at q0 to p_WTarget (each from the previous one), or None."""
        self._plant.SetPositions(self._context, q0)
        p0 = self._tcp.CalcPoseInWorld(self._context).translation()
        waypoints, q_prev = [], q0
        for s in np.linspace(0.0, 1.0, self._config.cartesian_steps + 1)[1:]:
            q = self.solve_ik(p0 + s * (p_WTarget - p0), q_guess=q_prev)
            if q is None:
                return None
            waypoints.append(q)
            q_prev = q
        return waypoints

    def plan_from_rest(self, q_from, p_WTarget) -> np.ndarray | None:
        """The joint positions the planner would end at when commanded to p_WTarget with
        the robot at rest at ``q_from`` (the same IK and path checks as a command), or
        None when it would refuse (the IK failed or no candidate path is clear)."""
        zero = np.zeros(NUM_ARM_JOINTS)
        plan = self._plan_from(0.0, np.asarray(q_from, dtype=float), zero, zero,
                               np.asarray(p_WTarget, dtype=float).reshape(3))
        return None if plan is None else plan.q_final.copy()

    def solve_ik(self, p_WTarget, *, q_guess=None) -> np.ndarray | None:
        """Joint positions putting the tcp at p_WTarget under the clearance and limit
        constraints (see the module docstring), or None when none is found.

        Tries ``q_guess`` (if given), :data:`Q_REACH` and :data:`Q_READY` as initial
        guesses and keeps the lowest-cost success.
        """
        cfg = self._config
        p_WTarget = np.asarray(p_WTarget, dtype=float).reshape(3)
        ik = InverseKinematics(self._plant, with_joint_limits=False)
        q = ik.q()
        prog = ik.get_mutable_prog()
        prog.AddBoundingBoxConstraint(self._q_lower, self._q_upper, q)
        tol = cfg.ik_position_tolerance
        ik.AddPositionConstraint(
            frameB=self._tcp, p_BQ=np.zeros(3), frameA=self._world,
            p_AQ_lower=p_WTarget - tol, p_AQ_upper=p_WTarget + tol,
        )  # fmt: skip
        if cfg.approach_weight > 0:
            ik.AddAngleBetweenVectorsCost(
                frameA=self._world, na_A=self._approach_direction(p_WTarget),
                frameB=self._tcp, nb_B=np.array([0.0, 0.0, 1.0]), c=cfg.approach_weight,
            )  # fmt: skip
        if cfg.posture_weight > 0:
            prog.AddQuadraticErrorCost(
                cfg.posture_weight * np.eye(NUM_ARM_JOINTS), Q_READY, q
            )
        axis_point = np.array([*cfg.person_axis_xy, 0.0])
        z_min = cfg.table_top_z + cfg.table_clearance
        for frame, p_FP in self._clearance_points:
            ik.AddPointToLineDistanceConstraint(
                frame_point=frame, p_B1P=p_FP, frame_line=self._world, p_B2Q=axis_point,
                n_B2=np.array([0.0, 0.0, 1.0]),
                distance_lower=cfg.person_radius + cfg.link_clearance, distance_upper=np.inf,
            )  # fmt: skip
            ik.AddPositionConstraint(
                frameB=frame, p_BQ=p_FP, frameA=self._world,
                p_AQ_lower=np.array([-np.inf, -np.inf, z_min]), p_AQ_upper=np.full(3, np.inf),
            )  # fmt: skip
        guesses = [Q_REACH, Q_READY] if q_guess is None else [q_guess, Q_REACH, Q_READY]
        best, best_cost = None, np.inf
        for guess in guesses:
            prog.SetInitialGuess(q, np.clip(guess, self._q_lower, self._q_upper))
            result = Solve(prog)
            if result.is_success() and result.get_optimal_cost() < best_cost:
                solution = result.GetSolution(q)
                if not self._outside_boxes(solution):
                    continue  # a key point in a keep-out box: try the next guess
                best, best_cost = solution, result.get_optimal_cost()
        if best is None:
            _log.info(
                "PandaPlanner: IK found no configuration for p_WTarget = %s",
                np.array2string(p_WTarget, precision=3),
            )
        return best

    def _approach_direction(self, p_WTarget: np.ndarray) -> np.ndarray:
        """Unit vector from the base toward the target, horizontally, tilted down by
        ``approach_tilt``."""
        horizontal = p_WTarget - self._p_WBase
        horizontal[2] = 0.0
        norm = np.linalg.norm(horizontal)
        # A target right above the base: use the base's forward direction.
        horizontal = horizontal / norm if norm > 1e-3 else self._base_forward
        tilt = self._config.approach_tilt
        return np.cos(tilt) * horizontal - np.sin(tilt) * np.array([0.0, 0.0, 1.0])

    def _segment_duration(self, delta: np.ndarray) -> float:
        d = np.abs(delta)
        t_v = np.max(MIN_JERK_PEAK_VELOCITY * d / self._v_max)
        t_a = np.max(np.sqrt(MIN_JERK_PEAK_ACCELERATION * d / self._a_max))
        return max(self._config.min_duration, t_v, t_a)

    def _quintic_plan(self, t0, q0, v0, a0, waypoints) -> _JointPlan:
        breaks, coeffs = [t0], []
        q_start, v_start, a_start = q0, v0, a0
        for q_next in waypoints:
            T = self._segment_duration(q_next - q_start)
            coeffs.append(_quintic_to_rest(q_start, v_start, a_start, q_next, T))
            breaks.append(breaks[-1] + T)
            q_start, v_start, a_start = q_next, np.zeros_like(v0), np.zeros_like(a0)
        return _JointPlan(np.array(breaks), np.array(coeffs), waypoints[-1].copy())

    def _outside_boxes(self, q: np.ndarray, *, slack: float = 0.0) -> bool:
        """Whether every key point at q keeps ``box_clearance`` (less ``slack``) outside
        every keep-out box (and, with ``tcp_clearance`` > 0, the tcp ``tcp_clearance``)."""
        cfg = self._config
        if not cfg.keep_out_boxes:
            return True
        self._plant.SetPositions(self._context, q)
        points = [(frame, p_FP, cfg.box_clearance) for frame, p_FP in self._clearance_points + self._box_points]
        points += [(frame, p_FP, FINGER_TIP_CLEARANCE) for frame, p_FP in self._finger_tips]
        if cfg.tcp_clearance > 0:
            points.append((self._tcp, np.zeros(3), cfg.tcp_clearance))
        for frame, p_FP, margin in points:
            p_WP = self._plant.CalcPointsPositions(self._context, frame, p_FP, self._world).ravel()
            for box in self._boxes:
                if np.all(p_WP > box[:3] - margin + slack) and np.all(p_WP < box[3:] + margin - slack):
                    return False
        return True

    def _path_is_clear(self, plan: _JointPlan) -> bool:
        cfg = self._config
        n = cfg.num_path_checks * len(plan.coeffs)
        radius = cfg.person_radius + cfg.link_clearance
        z_min = cfg.table_top_z + cfg.table_clearance
        slack = 2 * cfg.ik_position_tolerance  # the end points satisfy the IK's bounds
        for t in np.linspace(plan.breaks[0], plan.end_time, n + 1)[1:]:
            q = np.clip(plan.evaluate(t)[0], self._q_lower - slack, self._q_upper + slack)
            self._plant.SetPositions(self._context, q)
            for frame, p_FP in self._clearance_points:
                p_WP = self._plant.CalcPointsPositions(
                    self._context, frame, p_FP, self._world
                ).ravel()
                if np.hypot(*(p_WP[:2] - cfg.person_axis_xy)) < radius - slack:
                    return False
                if p_WP[2] < z_min - slack:
                    return False
            if cfg.tcp_clearance > 0:
                p_WT = self._tcp.CalcPoseInWorld(self._context).translation()
                if np.hypot(*(p_WT[:2] - cfg.person_axis_xy)) < cfg.person_radius + cfg.tcp_clearance - slack:
                    return False
                if p_WT[2] < cfg.table_top_z + cfg.tcp_clearance - slack:
                    return False
            if not self._outside_boxes(q, slack=slack):
                return False
        return True


class PandaController(Diagram):
    """Moves the Panda's gripper (holding the target) to commanded positions.

    A :class:`PandaPlanner` (IK and quintic trajectories at event rate) feeds a
    computed-torque controller built from Drake's C++ systems: tau = ID(q, v, vd_d +
    kp (q_d - q) + kd (v_d - v)) with ``InverseDynamics`` on a Panda-only control
    plant, clipped to Franka's effort limits by ``Saturation``.

    .. pydrake_system::

        name: PandaController
        input_ports:
        - command
        - panda_state
        output_ports:
        - actuation
        - presenting
        - ik_success
        - command_id

    See :class:`PandaPlanner` for ``command``, ``presenting``, ``ik_success`` and
    ``command_id``. ``panda_state`` (14,) is the Panda instance's state output of the
    plant; ``actuation`` (7,) goes to the plant's actuation input for the Panda.

    Attributes:
        control_plant: the Panda-only plant used for IK and inverse dynamics.
        planner: the :class:`PandaPlanner` inside.
    """

    def __init__(
        self,
        *,
        X_WBase: RigidTransform = X_W_PANDA_BASE_DEFAULT,
        with_target: bool = True,
        config: PandaControllerConfig | None = None,
    ):
        super().__init__()
        config = PandaControllerConfig() if config is None else config
        config.validate()
        self.control_plant = MultibodyPlant(time_step=0.0)
        add_panda(self.control_plant, X_WBase=X_WBase, with_target=with_target)
        self.control_plant.Finalize()

        builder = DiagramBuilder()
        self.planner = builder.AddNamedSystem(
            "planner", PandaPlanner(control_plant=self.control_plant, config=config)
        )
        # Computed torque: tau = ID(q, v, vd_d + kp (q_d - q) + kd (v_d - v)), from C++
        # parts. (InverseDynamicsController computes the same but carries a PID
        # integrator, 7 continuous states even with ki = 0, which makes the Simulator
        # integrate the whole diagram between the plant's discrete steps.)
        n = NUM_ARM_JOINTS
        K = np.hstack([config.kp * np.eye(n), config.kd * np.eye(n)])
        feedforward = builder.AddNamedSystem("pd_reference", MatrixGain(K))
        feedback = builder.AddNamedSystem("pd_measured", MatrixGain(-K))
        vd_command = builder.AddNamedSystem("vd_command", Adder(3, n))
        inverse_dynamics = builder.AddNamedSystem(
            "inverse_dynamics",
            InverseDynamics(
                self.control_plant, InverseDynamics.InverseDynamicsMode.kInverseDynamics
            ),
        )
        tau_max = np.array(
            [
                self.control_plant.get_joint_actuator(i).effort_limit()
                for i in self.control_plant.GetJointActuatorIndices()
            ]
        )
        saturation = builder.AddNamedSystem("effort_limits", Saturation(-tau_max, tau_max))

        builder.ExportInput(self.planner.command_input, "command")
        builder.ExportInput(self.planner.panda_state_input, "panda_state")
        builder.ConnectInput("panda_state", feedback.get_input_port())
        builder.ConnectInput("panda_state", inverse_dynamics.get_input_port_estimated_state())
        builder.Connect(self.planner.desired_state_output, feedforward.get_input_port())
        builder.Connect(self.planner.desired_acceleration_output, vd_command.get_input_port(0))
        builder.Connect(feedforward.get_output_port(), vd_command.get_input_port(1))
        builder.Connect(feedback.get_output_port(), vd_command.get_input_port(2))
        builder.Connect(
            vd_command.get_output_port(), inverse_dynamics.get_input_port_desired_acceleration()
        )
        builder.Connect(
            inverse_dynamics.get_output_port_generalized_force(), saturation.get_input_port()
        )
        builder.ExportOutput(saturation.get_output_port(), "actuation")
        builder.ExportOutput(self.planner.presenting_output, "presenting")
        builder.ExportOutput(self.planner.ik_success_output, "ik_success")
        builder.ExportOutput(self.planner.command_id_output, "command_id")
        builder.BuildInto(self)

        self.command_input = self.GetInputPort("command")
        self.panda_state_input = self.GetInputPort("panda_state")
        self.actuation_output = self.GetOutputPort("actuation")
        self.presenting_output = self.GetOutputPort("presenting")
        self.ik_success_output = self.GetOutputPort("ik_success")
        self.command_id_output = self.GetOutputPort("command_id")

    @staticmethod
    def AddToBuilder(
        builder: DiagramBuilder,
        *,
        plant: MultibodyPlant,
        panda_instance: ModelInstanceIndex,
        config: PandaControllerConfig | None = None,
        name: str = "panda_controller",
    ) -> "PandaController":
        """Adds a controller for ``panda_instance`` of the (finalized) ``plant`` and
        wires ``panda_state`` and ``actuation``; ``command`` is left to the caller.

        The base pose and whether the target is held are read from ``plant``.
        """
        if not plant.is_finalized():
            raise ValueError("PandaController.AddToBuilder needs a finalized plant")
        context = plant.CreateDefaultContext()
        X_WBase = plant.GetFrameByName(BASE_FRAME_NAME, panda_instance).CalcPoseInWorld(
            context
        )
        controller = builder.AddNamedSystem(
            name,
            PandaController(
                X_WBase=X_WBase,
                with_target=plant.HasModelInstanceNamed(TARGET_MODEL_NAME),
                config=config,
            ),
        )
        builder.Connect(plant.get_state_output_port(panda_instance), controller.panda_state_input)
        builder.Connect(
            controller.actuation_output, plant.get_actuation_input_port(panda_instance)
        )
        return controller
