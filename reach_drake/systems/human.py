"""The simulated participant: a seated human with a 4-DoF right arm, as Drake systems.

Scene conventions (shared with the Panda model):

* World frame W: origin on the floor under the seat centre, +x forward (the direction the
  seated person faces), +y to the person's left, +z up.
* The torso frame T is welded to W with X_WT = identity (:func:`add_human_arm` does the
  weld in code, so the SDFormat model stays placeable). The right shoulder joint centre
  (the point all three shoulder axes pass through) is at :data:`P_WSHOULDER`.
* The table (:func:`add_table`) is centred at (0.75, -0.15) with its top at z = 0.72.

Arm kinematics (the chain order is the paper's joint order, :data:`space.JOINT_NAMES`).
Every link frame is parallel to W in the zero posture: arm hanging along -z, elbow
straight, palm facing the thigh (palm normal +y, thumb forward).

====  ==================== ========================  ==================================
 idx  joint                axis (in its child link)  + direction
====  ==================== ========================  ==================================
 0    shoulder_abduction   -x (= -x_W, torso-fixed)  raises the arm sideways to the
                                                     right (toward -y)
 1    shoulder_flexion     -y (after abduction)      raises the arm forward (+x)
 2    shoulder_rotation    +z (humerus long axis,    internal: with the elbow flexed the
                           elbow -> shoulder)        forearm turns toward the belly (+y)
 3    elbow_flexion        -y of the upper arm       bends the forearm up/forward
====  ==================== ========================  ==================================

With abduction proximal, flexion at 90 deg abduction is horizontal flexion (the
horizontal arm swings forward), and the abduction and rotation axes line up when the arm
points straight forward or back (flexion = +-90 deg), a representation singularity of
any 3-angle shoulder. Two virtual links (``shoulder_abduction_link``,
``shoulder_flexion_link``, 10 g, 2e-3 kg m^2) sit between the shoulder joints so the mass
matrix stays positive definite there; they are numerical regularisation, not anatomy.

Body segment parameters (:class:`HumanBody`, default a 75 kg, 1.75 m male) follow Winter,
*Biomechanics and Motor Control of Human Movement* (4th ed., 2009), Table 4.1: segment
lengths as fractions of stature (from Drillis & Contini 1966: upper arm 0.186 H, forearm
0.146 H, hand 0.108 H), mass fractions (upper arm 0.028, forearm 0.016, hand 0.006), centre
of mass from the proximal joint (0.436, 0.430, 0.506) and segment densities (1.07, 1.13,
1.16 kg/L), which set the radius of each solid-cylinder inertia. Lengths are between joint
centres, so the upper arm (0.3255 m) is shorter than the landmark length acromion-olecranon
(0.361 m, 50th percentile male, CLINICAL_NOTES.md), which includes the acromion above the
joint centre. The palm (wrist to third knuckle) is taken as 0.55 of the hand length
(estimate: about 0.105 of 0.19 m in adult male hand tables); the ``hand`` frame is the palm
centre, at the hand's centre of mass (0.506 of the palm length from the wrist).

The shoulder position p_WShoulder = (0, -0.20, 1.05) is consistent with a 0.46 m seat
and the same Drillis & Contini fractions for H = 1.75 m (shoulder 0.288 H = 0.50 m above
the hip joint, which sits about 0.09 m above the seat; half of the 0.259 H shoulder
breadth, less the deltoid, puts the joint centre 0.20 m from the midline).
"""

from __future__ import annotations

from dataclasses import dataclass, field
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

from .. import field as field_module
from ..space import BOUNDS_DEG, JOINT_NAMES, NUM_JOINTS, SPACE, JointSpace
from .parsing import make_parser, register_packages

# ---------------------------------------------------------------------------- scene
P_WSHOULDER = np.array([0.0, -0.20, 1.05])
"""Right shoulder joint centre in the world frame [m] (see the module docstring)."""

GRAVITY_W = np.array([0.0, 0.0, -9.81])
"""MultibodyPlant's default gravity [m/s^2]."""

P_WTABLE = np.array([0.75, -0.15, 0.0])
"""Origin of the table model frame (floor under the table-top centre) in W [m]."""

TABLE_TOP_Z = 0.72
"""Height of the table's upper surface [m]."""

PACKAGE_NAME = "reach_drake_models"
HUMAN_ARM_URL = f"package://{PACKAGE_NAME}/human_arm.sdf"
TABLE_URL = f"package://{PACKAGE_NAME}/table.sdf"
HUMAN_MODEL_NAME = "human_arm"
HAND_FRAME = "hand"
TORSO_BODY = "torso"

# Winter (2009) Table 4.1 and Fig. 4.1 (Drillis & Contini 1966); see module docstring.
_LENGTH_FRACTION = {"upper_arm": 0.186, "forearm": 0.146, "hand": 0.108}
_MASS_FRACTION = {"upper_arm": 0.028, "forearm": 0.016, "hand": 0.006}
_COM_FRACTION = {"upper_arm": 0.436, "forearm": 0.430, "hand": 0.506}
_DENSITY = {"upper_arm": 1070.0, "forearm": 1130.0, "hand": 1160.0}  # kg/m^3
_PALM_FRACTION = 0.55  # palm (wrist to 3rd knuckle) / hand length; estimate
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


# ----------------------------------------------------------------------------- body
@dataclass(frozen=True)
class HumanBody:
    """Anthropometrics of the simulated person, scaled from stature and body mass.

    Segment values are Winter's (2009) proportions (module docstring); every segment is a
    solid cylinder of its mass, length and density for the inertia.

    Attributes:
        stature: standing height H [m].
        body_mass: total body mass [kg].
    """

    stature: float = 1.75
    body_mass: float = 75.0

    def __post_init__(self):
        if not (np.isfinite(self.stature) and 1.0 <= self.stature <= 2.3):
            raise ValueError(f"stature must be in [1.0, 2.3] m; got {self.stature!r}")
        if not (np.isfinite(self.body_mass) and 25.0 <= self.body_mass <= 250.0):
            raise ValueError(f"body_mass must be in [25, 250] kg; got {self.body_mass!r}")

    # Lengths between joint centres [m].
    @property
    def upper_arm_length(self) -> float:
        """Shoulder to elbow joint centre."""
        return _LENGTH_FRACTION["upper_arm"] * self.stature

    @property
    def forearm_length(self) -> float:
        """Elbow to wrist joint centre."""
        return _LENGTH_FRACTION["forearm"] * self.stature

    @property
    def hand_length(self) -> float:
        """Wrist to fingertip."""
        return _LENGTH_FRACTION["hand"] * self.stature

    @property
    def palm_length(self) -> float:
        """Wrist to third knuckle (Winter's hand segment)."""
        return _PALM_FRACTION * self.hand_length

    @property
    def p_WristHand(self) -> float:
        """Distance from the wrist to the palm centre (the ``hand`` frame) [m]."""
        return _COM_FRACTION["hand"] * self.palm_length

    def segment_length(self, segment: str) -> float:
        """Length Winter's centre-of-mass fraction refers to [m] (the palm for the hand)."""
        return {
            "upper_arm": self.upper_arm_length,
            "forearm": self.forearm_length,
            "hand": self.palm_length,
        }[segment]

    def mass(self, segment: str) -> float:
        """Segment mass [kg]; ``segment`` in ``upper_arm, forearm, hand``."""
        return _MASS_FRACTION[segment] * self.body_mass

    def com_distance(self, segment: str) -> float:
        """Centre of mass distance from the segment's proximal joint [m]."""
        return _COM_FRACTION[segment] * self.segment_length(segment)

    def radius(self, segment: str) -> float:
        """Radius of the solid cylinder with the segment's mass, length and density [m].

        The hand's cylinder spans the whole hand (wrist to fingertip)."""
        length = self.hand_length if segment == "hand" else self.segment_length(segment)
        return float(np.sqrt(self.mass(segment) / (_DENSITY[segment] * np.pi * length)))

    def inertia(self, segment: str) -> tuple[float, float, float]:
        """(Ixx, Iyy, Izz) about the centre of mass, z along the segment [kg m^2]."""
        m, r = self.mass(segment), self.radius(segment)
        length = self.hand_length if segment == "hand" else self.segment_length(segment)
        transverse = m * (3 * r**2 + length**2) / 12
        return transverse, transverse, m * r**2 / 2


DEFAULT_BODY = HumanBody()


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
        <geometry><box><size>0.085 0.03 {_f(lh)}</size></box></geometry>
        {skin}
      </visual>
      <collision name="hand_collision">
        <pose>0 0 {_f(-lh / 2)} 0 0 0</pose>
        <geometry><box><size>0.085 0.03 {_f(lh)}</size></box></geometry>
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


# ----------------------------------------------------------- numpy kinematics
def _rot(axis: int, sign: float, angle: np.ndarray) -> np.ndarray:
    """(M, 3, 3) rotations by ``angle`` about ``sign`` * unit axis ``axis``."""
    c, s = np.cos(angle), sign * np.sin(angle)
    r = np.zeros(angle.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r[..., axis, axis] = 1.0
    r[..., i, i] = c
    r[..., j, j] = c
    r[..., i, j] = -s
    r[..., j, i] = s
    return r


class _Chain(NamedTuple):
    R_WU: np.ndarray  # (M, 3, 3) upper arm
    R_WF: np.ndarray  # forearm (and hand)
    axes_W: np.ndarray  # (M, 4, 3) joint axes in W
    p_WElbow: np.ndarray  # (M, 3)
    p_WWrist: np.ndarray  # (M, 3)


def _chain(q: np.ndarray, body: HumanBody) -> _Chain:
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != NUM_JOINTS:
        raise ValueError(f"q must have shape (M, 4); got {q.shape}")
    R_WA = _rot(0, -1.0, q[:, 0])
    R_WB = R_WA @ _rot(1, -1.0, q[:, 1])
    R_WU = R_WB @ _rot(2, 1.0, q[:, 2])
    R_WF = R_WU @ _rot(1, -1.0, q[:, 3])
    minus_x, minus_y, plus_z = np.array([-1.0, 0, 0]), np.array([0, -1.0, 0]), np.array([0, 0, 1.0])
    axes = np.stack(
        [
            np.broadcast_to(minus_x, (q.shape[0], 3)),
            R_WA @ minus_y,
            R_WB @ plus_z,
            R_WU @ minus_y,
        ],
        axis=1,
    )
    down = np.array([0.0, 0.0, -1.0])
    p_WElbow = P_WSHOULDER + body.upper_arm_length * (R_WU @ down)
    p_WWrist = p_WElbow + body.forearm_length * (R_WF @ down)
    return _Chain(R_WU, R_WF, axes, p_WElbow, p_WWrist)


def hand_positions_np(q, *, body: HumanBody = DEFAULT_BODY) -> np.ndarray:
    """p_WHand for configurations ``q`` (M, 4) [rad, space order] -> (M, 3) [m].

    Pure numpy; agrees with the plant's ``hand`` frame (see tests).
    """
    ch = _chain(q, body)
    return ch.p_WWrist + body.p_WristHand * (ch.R_WF @ np.array([0.0, 0.0, -1.0]))


def gravity_torques_np(q, *, body: HumanBody = DEFAULT_BODY) -> np.ndarray:
    """Generalized gravity forces tau_g(q) (M, 4) [Nm], as ``CalcGravityGeneralizedForces``.

    Drake's sign: M(q) vdot + C(q, v) v = tau_g(q) + tau, so holding still needs
    tau = -tau_g. tau_g_j = sum over bodies b distal to joint j of
    a_j . ((p_WBcm - p_WJ) x m_b g). The virtual shoulder links sit on every shoulder axis
    and contribute nothing.
    """
    ch = _chain(q, body)
    down = np.array([0.0, 0.0, -1.0])
    coms = {
        "upper_arm": P_WSHOULDER + body.com_distance("upper_arm") * (ch.R_WU @ down),
        "forearm": ch.p_WElbow + body.com_distance("forearm") * (ch.R_WF @ down),
        "hand": ch.p_WWrist + body.com_distance("hand") * (ch.R_WF @ down),
    }
    tau = np.zeros((ch.R_WU.shape[0], NUM_JOINTS))
    for segment, p_WBcm in coms.items():
        f_W = body.mass(segment) * GRAVITY_W
        for j in range(NUM_JOINTS):
            if j == 3 and segment == "upper_arm":
                continue
            origin = ch.p_WElbow if j == 3 else P_WSHOULDER
            moment = np.cross(p_WBcm - origin, f_W)
            tau[:, j] += np.einsum("mi,mi->m", ch.axes_W[:, j], moment)
    return tau


# ------------------------------------------------------------ participant profile
#: Default maximum voluntary torques of a healthy adult man [Nm], space order, for the
#: + direction of each joint (abduction, flexion, internal rotation, elbow flexion).
#: Flexion 68.6: static shoulder flexion of men at 45 deg (89.9 at 0 deg; the lower value
#: is used for the whole range). Elbow flexion 0.78 Nm/kg x 75 kg (Lategan 2003,
#: isokinetic, young men). Abduction 50 and internal rotation 40 are estimates inside the
#: reported ranges (40-60, 35-50) that respect the measured order
#: adduction > extension > flexion > abduction > IR > ER (Arch Phys Med Rehabil 1985).
DEFAULT_STRENGTH_POSITIVE = np.array([50.0, 68.6, 40.0, 58.5])
#: The - directions (adduction, extension, external rotation, elbow extension) [Nm].
#: Adduction 67.9 (Holzbaur et al., J Biomech 2007). Extension >= flexion by the same
#: order; the flexion value is used. External rotation from IR:ER = 3:2 (same 1985
#: source). Elbow extension 0.67 Nm/kg x 75 kg (Lategan 2003).
DEFAULT_STRENGTH_NEGATIVE = np.array([67.9, 68.6, 26.7, 50.25])

#: Band rest posture [rad]: seated, upper arm nearly vertical, forearm forward and a little
#: up, hand just above the near table edge (p_WHand = (0.35, -0.24, 0.81)).
DEFAULT_REST_POSTURE = np.deg2rad([10.0, 10.0, 0.0, 95.0])
#: Band stiffness [Nm/rad] and damping [Nms/rad] at tension 1 (estimates: a light
#: elastic band, about 15 Nm when the shoulder is stretched 140 deg from rest).
DEFAULT_BAND_STIFFNESS = np.array([6.0, 6.0, 3.0, 3.0])
DEFAULT_BAND_DAMPING = np.array([0.6, 0.6, 0.3, 0.3])


def _joint_vector(value, what: str, *, positive: bool = False) -> np.ndarray:
    a = np.array(value, dtype=float).reshape(-1)
    if a.shape != (NUM_JOINTS,):
        raise ValueError(f"{what} must have {NUM_JOINTS} entries (one per joint); got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be finite; got {a.tolist()}")
    if positive and np.any(a < 0):
        j = int(np.argmax(a < 0))
        raise ValueError(f"{what} must be >= 0; {JOINT_NAMES[j]} = {a[j]}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Strength:
    """Joint torque limits of the participant [Nm].

    Attributes:
        positive: (4,) maximum torque toward + (abduction, flexion, internal rotation,
            elbow flexion), before ``scale``.
        negative: (4,) maximum torque magnitude toward - (adduction, extension, external
            rotation, elbow extension), before ``scale``.
        scale: multiplier for weaker (< 1) or stronger people.
    """

    positive: np.ndarray = field(default_factory=lambda: DEFAULT_STRENGTH_POSITIVE)
    negative: np.ndarray = field(default_factory=lambda: DEFAULT_STRENGTH_NEGATIVE)
    scale: float = 1.0

    def __post_init__(self):
        object.__setattr__(self, "positive", _joint_vector(self.positive, "strength.positive", positive=True))
        object.__setattr__(self, "negative", _joint_vector(self.negative, "strength.negative", positive=True))
        if not (np.isfinite(self.scale) and self.scale >= 0):
            raise ValueError(f"strength.scale must be a finite number >= 0; got {self.scale!r}")

    @property
    def upper(self) -> np.ndarray:
        """Largest actuation torque per joint [Nm]."""
        return self.scale * self.positive

    @property
    def lower(self) -> np.ndarray:
        """Smallest (most negative) actuation torque per joint [Nm]."""
        return -self.scale * self.negative


@dataclass(frozen=True, eq=False)
class Band:
    """Resistance band: joint-space spring and damper about a rest posture.

    The band applies tau_band = -tension (K (q - q_rest) + D v).

    Attributes:
        stiffness: (4,) K [Nm/rad] at tension 1.
        damping: (4,) D [Nms/rad] at tension 1.
        rest: (4,) q_rest [rad, space order].
        tension: the tension the participant starts with (and the default of
            :func:`reachable_ground_truth`); the ``tension`` input of
            :class:`ResistanceBand` can change it during a session.
    """

    stiffness: np.ndarray = field(default_factory=lambda: DEFAULT_BAND_STIFFNESS)
    damping: np.ndarray = field(default_factory=lambda: DEFAULT_BAND_DAMPING)
    rest: np.ndarray = field(default_factory=lambda: DEFAULT_REST_POSTURE)
    tension: float = 1.0

    def __post_init__(self):
        object.__setattr__(self, "stiffness", _joint_vector(self.stiffness, "band.stiffness", positive=True))
        object.__setattr__(self, "damping", _joint_vector(self.damping, "band.damping", positive=True))
        object.__setattr__(self, "rest", _joint_vector(self.rest, "band.rest"))
        SPACE.validate(self.rest, what="band.rest")
        if not (np.isfinite(self.tension) and self.tension >= 0):
            raise ValueError(f"band.tension must be a finite number >= 0; got {self.tension!r}")

    def torques(self, q, v=None, *, tension: float | None = None) -> np.ndarray:
        """tau_band (M, 4) [Nm] at configurations q (M, 4) and velocities v (zero if None)."""
        q = np.asarray(q, dtype=float)
        s = self.tension if tension is None else float(tension)
        tau = self.stiffness * (q - self.rest)
        if v is not None:
            tau = tau + self.damping * np.asarray(v, dtype=float)
        return -s * tau


class FieldEnvelope:
    """f_true from compositional field parameters: ``f(q) = field.evaluate(params, q)``."""

    def __init__(self, params: field_module.FieldParams):
        if not isinstance(params, field_module.FieldParams):
            raise TypeError(f"params must be FieldParams; got {type(params).__name__}")
        if params.batch_shape:
            raise ValueError(f"params must be a single field, not a batch of shape {params.batch_shape}")
        self.params = params

    def __call__(self, q) -> np.ndarray:
        return field_module.evaluate(self.params, q)


@dataclass(frozen=True, eq=False)
class ParticipantProfile:
    """One simulated participant: body plus capability (DESIGN.md, "A simulated participant").

    Attributes:
        f_true: callable (M, 4) [rad] -> (M,) float; f >= 0 where the person's envelope
            allows the configuration (e.g. ``FieldEnvelope(params)``).
        body: anthropometrics (must match the plant's human model).
        strength: joint torque limits.
        band: resistance band (stiffness, damping, rest posture, initial tension).
        name: label used for system names.
    """

    f_true: Callable[[np.ndarray], np.ndarray]
    body: HumanBody = DEFAULT_BODY
    strength: Strength = field(default_factory=Strength)
    band: Band = field(default_factory=Band)
    name: str = "participant"

    def __post_init__(self):
        if not callable(self.f_true):
            raise TypeError(f"f_true must be callable (M, 4) -> (M,); got {type(self.f_true).__name__}")
        for attr, kind in (("body", HumanBody), ("strength", Strength), ("band", Band)):
            if not isinstance(getattr(self, attr), kind):
                raise TypeError(f"{attr} must be a {kind.__name__}; got {type(getattr(self, attr)).__name__}")
        self.envelope(self.band.rest[None])  # fail early on a malformed f_true

    @classmethod
    def from_field(cls, params: field_module.FieldParams, **kwargs) -> "ParticipantProfile":
        """A participant whose f_true is the compositional field ``params``."""
        return cls(f_true=FieldEnvelope(params), **kwargs)

    def envelope(self, q) -> np.ndarray:
        """f_true(q) (M,) for q (M, 4), with its output checked."""
        q = np.asarray(q, dtype=float)
        f = np.asarray(self.f_true(q), dtype=float)
        if f.shape != (q.shape[0],):
            raise ValueError(f"f_true must map (M, 4) to (M,); got {f.shape} for input {q.shape}")
        if not np.all(np.isfinite(f)):
            raise ValueError(f"f_true returned a non-finite value at q = {q[~np.isfinite(f)][0].tolist()}")
        return f


def holding_torques(profile: ParticipantProfile, q, *, tension: float | None = None) -> np.ndarray:
    """Actuation (M, 4) [Nm] that holds configurations q (M, 4) still.

    tau = -(tau_g(q) + tau_band(q, v=0)): the person's muscles cancel gravity and the band.
    """
    q = np.asarray(q, dtype=float)
    return -(gravity_torques_np(q, body=profile.body) + profile.band.torques(q, tension=tension))


def reachable_ground_truth(
    profile: ParticipantProfile, q, *, tension: float | None = None
) -> np.ndarray:
    """The participant's true reachable set at configurations q (M, 4) -> bool (M,).

    q is reachable iff f_true(q) >= 0 and the static holding torque is within strength
    on every joint: ``strength.lower <= -(tau_g(q) + tau_band(q)) <= strength.upper``.

    Static assumptions: zero velocity and acceleration at q (no inertial or band-damping
    torques), band at ``tension`` (default ``profile.band.tension``), strength independent
    of posture and speed and of the other joints, and no dependence on the path taken to
    q (a dynamic attempt from another posture may stall where the path needs more torque
    than the goal, or stop where the straight path leaves the envelope; see
    :class:`HumanMotorController`). Uses numpy kinematics consistent with the plant.
    """
    q = SPACE.validate(q, what="q")
    if q.ndim != 2:
        raise ValueError(f"q must have shape (M, 4); got {q.shape}")
    tau = holding_torques(profile, q, tension=tension)
    strong = np.all((tau >= profile.strength.lower) & (tau <= profile.strength.upper), axis=1)
    return (profile.envelope(q) >= 0) & strong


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


def feasible_setpoint(
    f_true: Callable[[np.ndarray], np.ndarray],
    q_from,
    q_to,
    *,
    margin: float = 0.0,
    resolution: float = np.deg2rad(0.5),
    refinements: int = 12,
) -> np.ndarray:
    """Where a person walking the straight joint-space segment q_from -> q_to stops.

    The segment is sampled every ``resolution`` [rad] of the largest joint change. The
    person skips an infeasible start (f < margin: they move out of it toward the target),
    then follows the first feasible run; at its end they stop at the last point with
    f >= margin, located by ``refinements`` bisections. If no sample is feasible they stay
    at q_from; if the whole rest of the segment is feasible they reach q_to.
    """
    q_from = np.asarray(q_from, dtype=float)
    delta = np.asarray(q_to, dtype=float) - q_from
    n = max(2, int(np.ceil(np.max(np.abs(delta)) / resolution)) + 1)
    s = np.linspace(0.0, 1.0, n)
    ok = f_true(q_from + s[:, None] * delta) >= margin
    if not ok.any():
        return q_from.copy()
    first = int(np.argmax(ok))
    blocked = ~ok[first:]
    if not blocked.any():
        return q_from + delta
    exit_ = first + int(np.argmax(blocked))
    lo, hi = s[exit_ - 1], s[exit_]
    for _ in range(refinements):
        mid = 0.5 * (lo + hi)
        if f_true((q_from + mid * delta)[None])[0] >= margin:
            lo = mid
        else:
            hi = mid
    return q_from + lo * delta


def min_jerk(tau: float) -> tuple[float, float, float]:
    """Minimum-jerk profile (Flash & Hogan 1985): s, ds/dtau, d2s/dtau2 at tau in [0, 1]."""
    t = min(max(tau, 0.0), 1.0)
    return (
        t**3 * (10 - 15 * t + 6 * t**2),
        30 * t**2 * (1 - t) ** 2,
        60 * t * (1 - t) * (1 - 2 * t),
    )


class ReachReference(LeafSystem):
    """The participant's intent: a feasible, minimum-jerk reference toward each target.

    Event-rate Python (every ``period`` seconds): when ``target`` changes it reads the
    human's current configuration q0, computes the setpoint with
    :func:`feasible_setpoint` (the person cannot enter f_true < 0, so an infeasible target
    ends at the envelope boundary) and starts a minimum-jerk motion q0 -> setpoint of
    duration T = max(min_duration, 1.875 max|setpoint - q0| / peak_speed) (1.875 is the
    peak of ds/dtau). Between changes it samples that motion at the middle of each period
    (zero-order hold). The first plan is made by an initialization event from the state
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
        """The feasible setpoint for ``target`` from ``q_from`` (see :func:`feasible_setpoint`)."""
        target = self._space.validate(target, what="target")
        return feasible_setpoint(self._f_true, q_from, target, margin=self._margin)

    def _new_plan(self, context, target) -> np.ndarray:
        q0 = self.state_input.Eval(context)[:NUM_JOINTS]
        goal = self.setpoint(q0, target)
        duration = max(self._min_duration, 1.875 * np.max(np.abs(goal - q0)) / self._peak_speed)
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
