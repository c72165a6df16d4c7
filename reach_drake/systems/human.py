"""The simulated participant: a seated human with a 4-DoF right arm, as Drake systems.

The pure body model -- scene conventions, anthropometrics (Winter 2009), numpy
kinematics and gravity, strength, band, participant profiles, the static ground truth and
the minimum-jerk profile -- lives in :mod:`reach_drake.body` (no pydrake), whose module
docstring documents the frames and joint axes; this module re-exports those names so
``from reach_drake.systems.human import ...`` keeps working, and holds the SDFormat
generator, the plant builders and the systems (band, reference, motor controller).

* The torso frame T is welded to W with X_WT = identity (:func:`add_human_arm` does the
  weld in code, so the SDFormat model stays placeable).
* The table (:func:`add_table`) is centred at :data:`P_WTABLE` with its top at
  z = :data:`TABLE_TOP_Z`.

Two virtual links (``shoulder_abduction_link``, ``shoulder_flexion_link``, 10 g,
2e-3 kg m^2) sit between the shoulder joints so the mass matrix stays positive definite
where the abduction and rotation axes line up (flexion = +-90 deg); they are numerical
regularisation, not anatomy.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, EventStatus, LeafSystem
from pydrake.symbolic import MakeVectorVariable
from pydrake.systems.primitives import (
    Adder,
    Gain,
    MatrixGain,
    Multiplexer,
    Saturation,
    SymbolicVectorSystem,
)

from ..body import (  # noqa: F401  (re-exported: the pure body model's home is body.py)
    DEFAULT_BAND_DAMPING,
    DEFAULT_BAND_STIFFNESS,
    DEFAULT_BODY,
    DEFAULT_REST_POSTURE,
    DEFAULT_STRENGTH_NEGATIVE,
    DEFAULT_STRENGTH_POSITIVE,
    GRAVITY_W,
    HAND_BOX_SIZE,
    MIN_JERK_PEAK_VELOCITY,
    P_WSHOULDER,
    P_WTABLE,
    TABLE_TOP_Z,
    Band,
    FieldEnvelope,
    HumanBody,
    ParticipantProfile,
    Strength,
    _chain,
    _Chain,
    _joint_vector,
    _rot,
    feasible_setpoint,
    gravity_torques_np,
    hand_positions_np,
    holding_torques,
    min_jerk,
    reachable_ground_truth,
)
from ..space import BOUNDS_DEG, JOINT_NAMES, NUM_JOINTS, SPACE, JointSpace
from .parsing import make_parser, register_packages

PACKAGE_NAME = "reach_drake_models"
HUMAN_ARM_URL = f"package://{PACKAGE_NAME}/human_arm.sdf"
TABLE_URL = f"package://{PACKAGE_NAME}/table.sdf"
HUMAN_MODEL_NAME = "human_arm"
HAND_FRAME = "hand"
TORSO_BODY = "torso"
_VIRTUAL_MASS = 0.01  # kg, virtual shoulder links
_VIRTUAL_INERTIA = 2e-3  # kg m^2, virtual shoulder links
_EFFORT_LIMIT = 500.0  # Nm; the participant's strength limits live in the controller


def models_dir() -> Path:
    """The installed ``models/`` folder (``package.xml`` and the SDFormat files)."""
    from ..resources import models_dir as installed_models_dir

    return installed_models_dir()


def register_models(parser: Parser) -> None:
    """Make ``package://reach_drake_models/...`` resolvable by ``parser`` (idempotent)."""
    register_packages(parser)



# ------------------------------------------------------------------------ SDFormat
def _f(x: float) -> str:
    return f"{float(x):.12g}"


def _inertial(mass, com_z, ixx, iyy, izz, com_x=0.0) -> str:
    return (
        f"<inertial><pose>{_f(com_x)} 0 {_f(com_z)} 0 0 0</pose><mass>{_f(mass)}</mass>"
        f"<inertia><ixx>{_f(ixx)}</ixx><iyy>{_f(iyy)}</iyy><izz>{_f(izz)}</izz>"
        "<ixy>0</ixy><ixz>0</ixz><iyz>0</iyz></inertia></inertial>"
    )


def _revolute(name, parent, child, axis, index, comment) -> str:
    lo, hi = np.deg2rad(BOUNDS_DEG[index])
    return f"""
    <!-- {comment}; limits = space.BOUNDS_DEG[{index}] = [{BOUNDS_DEG[index][0]:g}, {BOUNDS_DEG[index][1]:g}] deg. -->
    <joint name="{name}" type="revolute">
      <parent>{parent}</parent>
      <child>{child}</child>
      <axis>
        <xyz>{axis}</xyz>
        <limit><lower>{_f(lo)}</lower><upper>{_f(hi)}</upper><effort>{_f(_EFFORT_LIMIT)}</effort><velocity>10</velocity></limit>
        <dynamics><damping>0</damping></dynamics>
      </axis>
    </joint>"""


def human_arm_sdf(body: HumanBody = DEFAULT_BODY) -> str:
    """SDFormat text of the seated human for ``body``.

    ``models/human_arm.sdf`` is this text for :data:`DEFAULT_BODY` (a test keeps them
    equal; regenerate with ``python -m reach_drake.systems.human``).
    """
    lu, lf, lh, lp = body.upper_arm_length, body.forearm_length, body.hand_length, body.palm_length
    ru, rf = body.radius("upper_arm"), body.radius("forearm")
    sx, sy, sz = P_WSHOULDER
    virtual = _inertial(_VIRTUAL_MASS, 0.0, _VIRTUAL_INERTIA, _VIRTUAL_INERTIA, _VIRTUAL_INERTIA)
    seg = {
        s: _inertial(body.mass(s), -body.com_distance(s), *body.inertia(s))
        for s in ("upper_arm", "forearm", "hand")
    }
    skin = "<material><diffuse>0.87 0.72 0.60 1</diffuse></material>"
    cloth = "<material><diffuse>0.25 0.40 0.65 1</diffuse></material>"
    return f"""<?xml version="1.0"?>
<!--
  Seated human with a 4-DoF right arm for reach_drake. GENERATED by
  reach_drake.systems.human.human_arm_sdf(); edit the generator, then run
  `python -m reach_drake.systems.human` to rewrite this file.

  Body: stature {_f(body.stature)} m, mass {_f(body.body_mass)} kg. Segment lengths (joint centre to
  joint centre), mass fractions, centres of mass and densities from Winter, Biomechanics and
  Motor Control of Human Movement (2009), Table 4.1 / Fig. 4.1 (Drillis & Contini 1966):
    upper arm  0.186 H = {_f(lu)} m, 0.028 M = {_f(body.mass("upper_arm"))} kg, COM 0.436 from shoulder
    forearm    0.146 H = {_f(lf)} m, 0.016 M = {_f(body.mass("forearm"))} kg, COM 0.430 from elbow
    hand       0.108 H = {_f(lh)} m (wrist-fingertip), 0.006 M = {_f(body.mass("hand"))} kg,
               COM 0.506 of the palm ({_f(lp)} m = 0.55 hand length, estimate) from the wrist.
  Inertias: solid cylinders of the segment mass, length and density (1.07 / 1.13 / 1.16 kg/L):
  radii {_f(ru)} / {_f(rf)} / {_f(body.radius("hand"))} m.

  Frames: model frame = torso body frame T, on the floor under the seat centre; x forward,
  y to the person's left, z up. reach_drake.systems.human.add_human_arm() welds T to the
  world with X_WT = identity. Frame "shoulder" is the right glenohumeral joint centre at
  p_TShoulder = ({_f(sx)}, {_f(sy)}, {_f(sz)}). Every arm link frame is parallel to T in the zero
  posture (arm hanging along -z, elbow straight, palm facing the thigh: palm normal +y,
  thumb +x). Frame "hand" is the palm centre (at the hand COM), axes as the forearm's.

  Joints, in the paper's order (reach_drake.space.JOINT_NAMES); + directions:
    shoulder_abduction  axis -x: raises the arm sideways to the right (-y)
    shoulder_flexion    axis -y: raises the arm forward (+x)
    shoulder_rotation   axis +z along the humerus: internal rotation turns the flexed
                        forearm toward the belly (+y)
    elbow_flexion       axis -y: bends the forearm up
  Limits are the global joint-space box reach_drake.space.BOUNDS_DEG. No joint damping or
  springs (the resistance band is a separate system); effort {_f(_EFFORT_LIMIT)} Nm is a
  placeholder, the participant's strength is enforced by HumanMotorController.
  shoulder_abduction_link and shoulder_flexion_link are virtual (10 g, 2e-3 kg m^2 at the
  shoulder centre) so the mass matrix stays positive definite where the abduction and
  rotation axes align (flexion = +-90 deg).

  Collision: capsules for the segments, a box for the hand, boxes and a sphere for the
  trunk, head and thighs. Drake filters collisions between bodies joined by a joint; the
  group "human_self" below additionally filters every pair of this model's bodies, so
  the arm never collides with its own torso (self-contact limits are part of the
  participant's reachability field f_true, not of the contact model).
-->
<sdf version="1.9" xmlns:drake="http://drake.mit.edu">
  <model name="{HUMAN_MODEL_NAME}">
    <link name="{TORSO_BODY}">
      <!-- Trunk + head (Winter: 0.497 + 0.081 of M); welded, so dynamically inert. -->
      {_inertial(0.578 * body.body_mass, 0.85, 2.0, 2.0, 0.5, com_x=-0.02)}
      <visual name="trunk_visual">
        <pose>-0.02 0 0.80 0 0 0</pose>
        <geometry><box><size>0.22 0.34 0.62</size></box></geometry>
        {cloth}
      </visual>
      <collision name="trunk_collision">
        <pose>-0.02 0 0.80 0 0 0</pose>
        <geometry><box><size>0.22 0.34 0.62</size></box></geometry>
      </collision>
      <visual name="head_visual">
        <pose>0 0 1.27 0 0 0</pose>
        <geometry><sphere><radius>0.10</radius></sphere></geometry>
        {skin}
      </visual>
      <collision name="head_collision">
        <pose>0 0 1.27 0 0 0</pose>
        <geometry><sphere><radius>0.10</radius></sphere></geometry>
      </collision>
      <visual name="thighs_visual">
        <pose>0.17 0 0.535 0 0 0</pose>
        <geometry><box><size>0.46 0.32 0.15</size></box></geometry>
        <material><diffuse>0.20 0.22 0.28 1</diffuse></material>
      </visual>
      <collision name="thighs_collision">
        <pose>0.17 0 0.535 0 0 0</pose>
        <geometry><box><size>0.46 0.32 0.15</size></box></geometry>
      </collision>
      <!-- Resting left arm, visual only. -->
      <visual name="left_arm_visual">
        <pose>0 {_f(-sy)} {_f(sz - (lu + lf) / 2)} 0 0 0</pose>
        <geometry><capsule><radius>{_f(rf)}</radius><length>{_f(lu + lf - 2 * rf)}</length></capsule></geometry>
        {skin}
      </visual>
      <visual name="seat_visual">
        <pose>0 0 0.44 0 0 0</pose>
        <geometry><box><size>0.45 0.45 0.04</size></box></geometry>
        <material><diffuse>0.35 0.30 0.28 1</diffuse></material>
      </visual>
    </link>
    <frame name="shoulder" attached_to="{TORSO_BODY}">
      <pose relative_to="{TORSO_BODY}">{_f(sx)} {_f(sy)} {_f(sz)} 0 0 0</pose>
    </frame>

    <link name="shoulder_abduction_link">
      <pose relative_to="shoulder">0 0 0 0 0 0</pose>
      {virtual}
    </link>
    <link name="shoulder_flexion_link">
      <pose relative_to="shoulder_abduction_link">0 0 0 0 0 0</pose>
      {virtual}
    </link>
    <link name="upper_arm">
      <pose relative_to="shoulder_flexion_link">0 0 0 0 0 0</pose>
      {seg["upper_arm"]}
      <visual name="upper_arm_visual">
        <pose>0 0 {_f(-lu / 2)} 0 0 0</pose>
        <geometry><capsule><radius>{_f(ru)}</radius><length>{_f(lu - 2 * ru)}</length></capsule></geometry>
        {skin}
      </visual>
      <collision name="upper_arm_collision">
        <pose>0 0 {_f(-lu / 2)} 0 0 0</pose>
        <geometry><capsule><radius>{_f(ru)}</radius><length>{_f(lu - 2 * ru)}</length></capsule></geometry>
      </collision>
    </link>
    <link name="forearm">
      <pose relative_to="upper_arm">0 0 {_f(-lu)} 0 0 0</pose>
      {seg["forearm"]}
      <visual name="forearm_visual">
        <pose>0 0 {_f(-lf / 2)} 0 0 0</pose>
        <geometry><capsule><radius>{_f(rf)}</radius><length>{_f(lf - 2 * rf)}</length></capsule></geometry>
        {skin}
      </visual>
      <collision name="forearm_collision">
        <pose>0 0 {_f(-lf / 2)} 0 0 0</pose>
        <geometry><capsule><radius>{_f(rf)}</radius><length>{_f(lf - 2 * rf)}</length></capsule></geometry>
      </collision>
    </link>
    <link name="hand_link">
      <pose relative_to="forearm">0 0 {_f(-lf)} 0 0 0</pose>
      {seg["hand"]}
      <visual name="hand_visual">
        <pose>0 0 {_f(-lh / 2)} 0 0 0</pose>
        <geometry><box><size>{_f(HAND_BOX_SIZE[0])} {_f(HAND_BOX_SIZE[1])} {_f(lh)}</size></box></geometry>
        {skin}
      </visual>
      <collision name="hand_collision">
        <pose>0 0 {_f(-lh / 2)} 0 0 0</pose>
        <geometry><box><size>{_f(HAND_BOX_SIZE[0])} {_f(HAND_BOX_SIZE[1])} {_f(lh)}</size></box></geometry>
      </collision>
    </link>
    <frame name="{HAND_FRAME}" attached_to="hand_link">
      <pose relative_to="hand_link">0 0 {_f(-body.p_WristHand)} 0 0 0</pose>
    </frame>
{_revolute("shoulder_abduction", TORSO_BODY, "shoulder_abduction_link", "-1 0 0", 0, "+ raises the arm sideways to the right")}
{_revolute("shoulder_flexion", "shoulder_abduction_link", "shoulder_flexion_link", "0 -1 0", 1, "+ raises the arm forward")}
{_revolute("shoulder_rotation", "shoulder_flexion_link", "upper_arm", "0 0 1", 2, "+ internal rotation about the humerus")}
{_revolute("elbow_flexion", "upper_arm", "forearm", "0 -1 0", 3, "+ bends the forearm up")}
    <joint name="wrist" type="fixed">
      <parent>forearm</parent>
      <child>hand_link</child>
    </joint>

    <drake:collision_filter_group name="human_self">
      <drake:member>{TORSO_BODY}</drake:member>
      <drake:member>shoulder_abduction_link</drake:member>
      <drake:member>shoulder_flexion_link</drake:member>
      <drake:member>upper_arm</drake:member>
      <drake:member>forearm</drake:member>
      <drake:member>hand_link</drake:member>
      <drake:ignored_collision_filter_group>human_self</drake:ignored_collision_filter_group>
    </drake:collision_filter_group>
  </model>
</sdf>
"""


# ------------------------------------------------------------------ plant builders
def add_human_arm(
    plant: MultibodyPlant, *, parser: Parser | None = None, body: HumanBody = DEFAULT_BODY
) -> ModelInstanceIndex:
    """Add the seated human to ``plant`` and weld its torso to the world (X_WT = I).

    The default body parses ``package://reach_drake_models/human_arm.sdf``; any other
    :class:`HumanBody` parses :func:`human_arm_sdf` text for it. Call before
    ``plant.Finalize()``.

    Args:
        plant: an unfinalized plant (registered with a SceneGraph for geometry).
        parser: a Parser of ``plant`` to reuse (its package map gets the models package);
            a new one when None.
        body: anthropometrics.
    Returns:
        The model instance (named :data:`HUMAN_MODEL_NAME`).
    """
    if not isinstance(body, HumanBody):
        raise TypeError(f"body must be a HumanBody; got {type(body).__name__}")
    parser = _parser_for(plant, parser)
    if body == DEFAULT_BODY:
        (instance,) = parser.AddModelsFromUrl(HUMAN_ARM_URL)
    else:
        (instance,) = parser.AddModelsFromString(human_arm_sdf(body), "sdf")
    plant.WeldFrames(
        plant.world_frame(), plant.GetFrameByName(TORSO_BODY, instance), RigidTransform()
    )
    return instance


def add_table(plant: MultibodyPlant, *, parser: Parser | None = None) -> ModelInstanceIndex:
    """Add ``models/table.sdf`` to ``plant``, welded at p_WTable = :data:`P_WTABLE`.

    Its frame ``table_top`` is the centre of the upper surface (z = :data:`TABLE_TOP_Z`).
    """
    parser = _parser_for(plant, parser)
    (instance,) = parser.AddModelsFromUrl(TABLE_URL)
    plant.WeldFrames(
        plant.world_frame(), plant.GetFrameByName("table", instance), RigidTransform(P_WTABLE)
    )
    return instance


def _parser_for(plant: MultibodyPlant, parser: Parser | None) -> Parser:
    # One recipe for every parser (offline, the project's packages): systems/parsing.py.
    return make_parser(plant, parser)


def human_joints(plant: MultibodyPlant, instance: ModelInstanceIndex) -> list:
    """The human's four RevoluteJoints in :data:`space.JOINT_NAMES` order."""
    return [plant.GetJointByName(name, instance) for name in JOINT_NAMES]


def make_human_control_plant(body: HumanBody = DEFAULT_BODY) -> MultibodyPlant:
    """A finalized continuous plant holding only the human (for inverse dynamics).

    Its positions are the four arm joints in :data:`space.JOINT_NAMES` order.
    """
    plant = MultibodyPlant(time_step=0.0)
    instance = add_human_arm(plant, body=body)
    plant.Finalize()
    starts = [j.position_start() for j in human_joints(plant, instance)]
    if starts != list(range(NUM_JOINTS)):
        raise RuntimeError(f"human joint positions are not in space order: {starts}")
    return plant


def hand_position(plant: MultibodyPlant, context: Context, q, *, instance=None) -> np.ndarray:
    """p_WHand (3,) for the arm configuration ``q`` (4,) [rad, space order].

    Writes ``q`` into ``context`` (the plant's context) and evaluates the ``hand`` frame.
    ``instance`` defaults to the model instance named :data:`HUMAN_MODEL_NAME`.
    """
    q = SPACE.validate(np.asarray(q, dtype=float).reshape(-1), what="q")
    if instance is None:
        instance = plant.GetModelInstanceByName(HUMAN_MODEL_NAME)
    for joint, angle in zip(human_joints(plant, instance), q):
        joint.set_angle(context, angle)
    frame = plant.GetFrameByName(HAND_FRAME, instance)
    return plant.CalcPointsPositions(context, frame, np.zeros(3), plant.world_frame()).reshape(3)


# ------------------------------------------------------------------------ systems
class ResistanceBand(Diagram):
    """Band-like joint stiffness and damping about a rest posture, with variable tension.

    generalized_force = -tension (K (q - q_rest) + D v), for the human's four joints.

    Built from Drake C++ systems (a Multiplexer and a SymbolicVectorSystem), because it
    runs at the plant's rate. Measured on the project's 2-core machine (shared, so
    approximate), human arm on a 2 ms discrete plant: plant + this band 29-41 us per
    step, plant + the same formula as a Python LeafSystem 42-53 us.

    .. pydrake_system::

        name: ResistanceBand
        input_ports:
        - state
        - tension
        output_ports:
        - generalized_force

    ``state`` is the human's (q, v) (8,) in space order (e.g. the plant's state output
    port of the human model instance); ``tension`` (1,) is a unitless multiplier >= 0.

    Attributes:
        band: the :class:`Band` parameters.
        state_input, tension_input, generalized_force_output: the ports.
    """

    def __init__(self, *, band: Band):
        super().__init__()
        if not isinstance(band, Band):
            raise TypeError(f"band must be a Band; got {type(band).__name__}")
        self.band = band
        builder = DiagramBuilder()
        mux = builder.AddNamedSystem("mux", Multiplexer([2 * NUM_JOINTS, 1]))
        u = MakeVectorVariable(2 * NUM_JOINTS + 1, "u")
        q, v, tension = u[:NUM_JOINTS], u[NUM_JOINTS : 2 * NUM_JOINTS], u[2 * NUM_JOINTS]
        out = [
            -tension * (band.stiffness[i] * (q[i] - band.rest[i]) + band.damping[i] * v[i])
            for i in range(NUM_JOINTS)
        ]
        law = builder.AddNamedSystem("law", SymbolicVectorSystem(input=u, output=out))
        builder.Connect(mux.get_output_port(), law.get_input_port())
        builder.ExportInput(mux.get_input_port(0), "state")
        builder.ExportInput(mux.get_input_port(1), "tension")
        builder.ExportOutput(law.get_output_port(), "generalized_force")
        builder.BuildInto(self)
        self.set_name("resistance_band")
        self.state_input = self.GetInputPort("state")
        self.tension_input = self.GetInputPort("tension")
        self.generalized_force_output = self.GetOutputPort("generalized_force")



class ReachReference(LeafSystem):
    """The participant's intent: a feasible, minimum-jerk reference toward each target.

    Event-rate Python (every ``period`` seconds): when ``target`` changes it reads the
    human's current configuration q0, computes the setpoint with
    :func:`feasible_setpoint` (the person cannot enter f_true < 0, so an infeasible target
    ends at the envelope boundary) and starts a minimum-jerk motion q0 -> setpoint of
    duration T = max(min_duration, c max|setpoint - q0| / peak_speed) (c = 1.875,
    :data:`~reach_drake.body.MIN_JERK_PEAK_VELOCITY`, the peak of ds/dtau). Between changes it
    samples that motion at the middle of each period
    (zero-order hold). A target equal to ``rest`` (the band's rest posture) is reached
    whatever the envelope: relaxing into the band is passive, not an active reach, and a
    recorded envelope need not hold the rest posture (for three of the four shared real
    arms the field is negative there, so before this rule an arm that had entered its
    envelope stopped at the boundary on the way back and started every later reach from
    there). The first plan is made by an initialization event from the state
    at Simulator.Initialize(), so ``target`` should start at the current posture (e.g.
    the band's rest posture) unless an immediate reach is meant. Choose ``period`` a
    multiple of the plant's time step (the default 0.02 s fits 1, 2, 4 and 5 ms) so its
    events add no simulator steps.

    .. pydrake_system::

        name: ReachReference
        input_ports:
        - target
        - state
        output_ports:
        - desired_state
        - desired_acceleration

    ``target`` (4,) [rad, space order] must lie in the joint space; ``state`` (8,) is the
    human's (q, v). ``desired_state`` (8,) = (q_ref, v_ref) and ``desired_acceleration``
    (4,) are discrete state (no direct feedthrough).
    """

    def __init__(
        self,
        *,
        f_true: Callable[[np.ndarray], np.ndarray],
        period: float = 0.02,
        peak_speed: float = 3.0,
        min_duration: float = 0.4,
        margin: float = 0.0,
        rest=None,
        space: JointSpace = SPACE,
    ):
        super().__init__()
        for name, value in (("period", period), ("peak_speed", peak_speed), ("min_duration", min_duration)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number; got {value!r}")
        self._f_true = f_true
        self._period = float(period)
        self._peak_speed = float(peak_speed)
        self._min_duration = float(min_duration)
        self._margin = float(margin)
        self._space = space
        self._rest = None if rest is None else space.validate(np.asarray(rest, dtype=float), what="rest")
        n = NUM_JOINTS
        self.target_input = self.DeclareVectorInputPort("target", n)
        self.state_input = self.DeclareVectorInputPort("state", 2 * n)
        self._reference = self.DeclareDiscreteState(2 * n)
        self._acceleration = self.DeclareDiscreteState(n)
        # target (4), start (4), goal (4), t0, duration
        self._plan = self.DeclareDiscreteState(3 * n + 2)
        self.desired_state_output = self.DeclareStateOutputPort("desired_state", self._reference)
        self.desired_acceleration_output = self.DeclareStateOutputPort(
            "desired_acceleration", self._acceleration
        )
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._update)

    def setpoint(self, q_from, target) -> np.ndarray:
        """The feasible setpoint for ``target`` from ``q_from`` (see :func:`feasible_setpoint`);
        the rest posture itself is always reached (class docstring)."""
        target = self._space.validate(target, what="target")
        if self._rest is not None and np.allclose(target, self._rest, rtol=0.0, atol=1e-9):
            return np.array(target, dtype=float)
        return feasible_setpoint(self._f_true, q_from, target, margin=self._margin)

    def _new_plan(self, context, target) -> np.ndarray:
        q0 = self.state_input.Eval(context)[:NUM_JOINTS]
        goal = self.setpoint(q0, target)
        duration = max(
            self._min_duration, MIN_JERK_PEAK_VELOCITY * np.max(np.abs(goal - q0)) / self._peak_speed
        )
        return np.concatenate([target, q0, goal, [context.get_time(), duration]])

    def _sample(self, plan, t, discrete_state):
        n = NUM_JOINTS
        start, goal, t0, duration = plan[n : 2 * n], plan[2 * n : 3 * n], plan[3 * n], plan[3 * n + 1]
        s, ds, dds = min_jerk((t - t0) / duration)
        delta = goal - start
        discrete_state.set_value(self._reference, np.concatenate([start + s * delta, ds / duration * delta]))
        discrete_state.set_value(self._acceleration, dds / duration**2 * delta)

    def _initialize(self, context, discrete_state):
        plan = self._new_plan(context, self.target_input.Eval(context))
        discrete_state.set_value(self._plan, plan)
        self._sample(plan, context.get_time(), discrete_state)

    def _update(self, context, discrete_state):
        plan = context.get_discrete_state(self._plan).get_value()
        target = self.target_input.Eval(context)
        t = context.get_time() + 0.5 * self._period
        if not np.array_equal(target, plan[:NUM_JOINTS]):
            plan = self._new_plan(context, target)
            discrete_state.set_value(self._plan, plan)
        elif t - self._period > plan[-2] + plan[-1]:
            return EventStatus.DidNothing()  # motion finished and already held
        self._sample(plan, t, discrete_state)


class HumanMotorController(Diagram):
    """The simulated person's motor control: feasible intent + torque-limited tracking.

    * :class:`ReachReference` (Python, event rate) turns each ``target`` into a
      minimum-jerk reference that stops at the boundary of f_true >= 0.
    * Drake C++ systems track it: a ``MatrixGain`` forms the PD acceleration
      vd_cmd = a_ref + kp (q_ref - q) + kd (v_ref - v) and ``InverseDynamics`` on a
      human-only control plant turns it into tau_id = M(q) vd_cmd + C(q, v) v - tau_g(q).
      (``InverseDynamicsController`` is not used: its PID integrator adds continuous
      state, which makes the discrete plant's diagram integrate between steps.)
      kp and kd are the same on every joint, so an unsaturated motion from rest follows
      the straight joint-space segment of the reference.
    * The person feels the band and pushes against it: tau = tau_id - band_force.
    * ``Saturation`` at the participant's strength: band and gravity torques beyond it
      stop the arm short.

    Every high-rate part is a C++ system; only the reference runs Python (at 1/period).
    The control plant is built from ``profile.body``; the simulated plant's human must be
    the same body.

    .. pydrake_system::

        name: HumanMotorController
        input_ports:
        - target
        - state
        - band_force
        output_ports:
        - actuation

    ``target`` (4,) desired configuration [rad, space order]; ``state`` (8,) the human's
    (q, v); ``band_force`` (4,) the band's generalized force (:class:`ResistanceBand`'s
    output; fix to zeros without a band); ``actuation`` (4,) joint torques [Nm] for the
    human's actuation input port.

    Attributes:
        profile: the participant.
        reference: the :class:`ReachReference` subsystem.
        control_plant: the human-only MultibodyPlant used for inverse dynamics.
        target_input, state_input, band_force_input, actuation_output: the ports.
    """

    def __init__(
        self,
        *,
        profile: ParticipantProfile,
        kp: float = 400.0,
        kd: float = 40.0,
        reference_period: float = 0.02,
        peak_speed: float = 3.0,
        min_duration: float = 0.4,
        margin: float = 0.0,
    ):
        super().__init__()
        if not isinstance(profile, ParticipantProfile):
            raise TypeError(f"profile must be a ParticipantProfile; got {type(profile).__name__}")
        if not (kp > 0 and kd > 0):
            raise ValueError(f"kp and kd must be positive; got kp={kp!r}, kd={kd!r}")
        self.profile = profile
        self.control_plant = make_human_control_plant(profile.body)
        n = NUM_JOINTS
        builder = DiagramBuilder()
        self.reference = builder.AddNamedSystem(
            "reach_reference",
            ReachReference(
                f_true=profile.envelope,
                period=reference_period,
                peak_speed=peak_speed,
                min_duration=min_duration,
                margin=margin,
                rest=profile.band.rest,
            ),
        )
        # vd_cmd = a_ref + kp (q_ref - q) + kd (v_ref - v) on [x_ref, a_ref, x].
        eye = np.eye(n)
        gains = np.hstack([kp * eye, kd * eye, eye, -kp * eye, -kd * eye])
        stack = builder.AddNamedSystem("stack", Multiplexer([2 * n, n, 2 * n]))
        pd = builder.AddNamedSystem("pd_acceleration", MatrixGain(gains))
        inverse_dynamics = builder.AddNamedSystem(
            "inverse_dynamics", InverseDynamics(self.control_plant)
        )
        negate = builder.AddNamedSystem("negate_band", Gain(-1.0, n))
        add = builder.AddNamedSystem("push_against_band", Adder(2, n))
        limit = builder.AddNamedSystem(
            "strength", Saturation(profile.strength.lower, profile.strength.upper)
        )
        builder.Connect(self.reference.desired_state_output, stack.get_input_port(0))
        builder.Connect(self.reference.desired_acceleration_output, stack.get_input_port(1))
        builder.Connect(stack.get_output_port(), pd.get_input_port())
        builder.Connect(pd.get_output_port(), inverse_dynamics.get_input_port_desired_acceleration())
        builder.Connect(inverse_dynamics.get_output_port_generalized_force(), add.get_input_port(0))
        builder.Connect(negate.get_output_port(), add.get_input_port(1))
        builder.Connect(add.get_output_port(), limit.get_input_port())
        builder.ExportInput(self.reference.target_input, "target")
        builder.ExportInput(self.reference.state_input, "state")
        builder.ConnectInput("state", stack.get_input_port(2))
        builder.ConnectInput("state", inverse_dynamics.get_input_port_estimated_state())
        builder.ExportInput(negate.get_input_port(), "band_force")
        builder.ExportOutput(limit.get_output_port(), "actuation")
        builder.BuildInto(self)
        self.set_name(f"{profile.name}_motor_controller")
        self.target_input = self.GetInputPort("target")
        self.state_input = self.GetInputPort("state")
        self.band_force_input = self.GetInputPort("band_force")
        self.actuation_output = self.GetOutputPort("actuation")


class ParticipantSystems(NamedTuple):
    """What :func:`add_participant` added: connect ``band.tension_input`` and
    ``controller.target_input``."""

    band: ResistanceBand
    controller: HumanMotorController


def add_participant(
    builder: DiagramBuilder,
    *,
    plant: MultibodyPlant,
    instance: ModelInstanceIndex,
    profile: ParticipantProfile,
    **controller_kwargs,
) -> ParticipantSystems:
    """Add a participant's band and motor controller and wire them to the plant.

    Connects the human's state to both, the band's force to the controller and to the
    plant's applied generalized force input (embedded into the whole-plant vector when
    the plant holds more than the arm; that port must be free), and the actuation to the
    human's actuation input. ``controller_kwargs`` go to :class:`HumanMotorController`.
    Left for the caller: ``band.tension_input`` and ``controller.target_input``.
    """
    starts = [j.velocity_start() for j in human_joints(plant, instance)]
    band = builder.AddNamedSystem(f"{profile.name}_band", ResistanceBand(band=profile.band))
    controller = builder.AddNamedSystem(
        f"{profile.name}_motor_controller", HumanMotorController(profile=profile, **controller_kwargs)
    )
    state = plant.get_state_output_port(instance)
    builder.Connect(state, band.state_input)
    builder.Connect(state, controller.state_input)
    builder.Connect(band.generalized_force_output, controller.band_force_input)
    if plant.num_velocities() == NUM_JOINTS:
        builder.Connect(band.generalized_force_output, plant.get_applied_generalized_force_input_port())
    else:
        embed = np.zeros((plant.num_velocities(), NUM_JOINTS))
        embed[starts, np.arange(NUM_JOINTS)] = 1.0
        to_plant = builder.AddNamedSystem(f"{profile.name}_band_to_plant", MatrixGain(embed))
        builder.Connect(band.generalized_force_output, to_plant.get_input_port())
        builder.Connect(to_plant.get_output_port(), plant.get_applied_generalized_force_input_port())
    builder.Connect(controller.actuation_output, plant.get_actuation_input_port(instance))
    return ParticipantSystems(band=band, controller=controller)


if __name__ == "__main__":
    (models_dir() / "human_arm.sdf").write_text(human_arm_sdf())
    print(f"wrote {models_dir() / 'human_arm.sdf'}")
