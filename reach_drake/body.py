"""The simulated person's body, as pure math (no pydrake): anthropometrics, kinematics,
gravity, capability (strength, band, envelope) and the static ground truth.

The Drake systems and the SDFormat model built from these live in
:mod:`reach_drake.systems.human` (which re-exports every name here); studies and the math
layers that must not build a Diagram import this module.

Scene conventions (shared with the Panda model):

* World frame W: origin on the floor under the seat centre, +x forward (the direction the
  seated person faces), +y to the person's left, +z up.
* The torso frame T is welded to W with X_WT = identity. The right shoulder joint centre
  (the point all three shoulder axes pass through) is at :data:`P_WSHOULDER`.
* The table is centred at (0.75, -0.15) (:data:`P_WTABLE`) with its top at
  z = :data:`TABLE_TOP_Z`; that constant is the table height everywhere (the Panda's base
  stands on it).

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
any 3-angle shoulder.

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

Minimum-jerk motion (Flash & Hogan 1985): :func:`min_jerk` and the peak speed and
acceleration of its unit profile, :data:`MIN_JERK_PEAK_VELOCITY` (15/8) and
:data:`MIN_JERK_PEAK_ACCELERATION` (10/sqrt(3)), used by the person's reference, the
coordinator's judging time and the Panda's trajectory timing.
"""

from dataclasses import dataclass, field
from typing import Callable, NamedTuple

import numpy as np

from . import field as field_module
from .space import NUM_JOINTS, SPACE, JOINT_NAMES

# ---------------------------------------------------------------------------- scene
P_WSHOULDER = np.array([0.0, -0.20, 1.05])
"""Right shoulder joint centre in the world frame [m] (see the module docstring)."""

GRAVITY_W = np.array([0.0, 0.0, -9.81])
"""MultibodyPlant's default gravity [m/s^2]."""

P_WTABLE = np.array([0.75, -0.15, 0.0])
"""Origin of the table model frame (floor under the table-top centre) in W [m]."""

TABLE_TOP_Z = 0.72
"""Height of the table's upper surface [m] (the one home of the table height)."""

TABLE_TOP_SIZE = (0.9, 1.2)
"""Extent of the table top along x and y [m] (``models/table.sdf``; a test keeps them equal)."""

MIN_JERK_PEAK_VELOCITY = 1.875
"""Peak of ds/dtau of the rest-to-rest minimum-jerk profile s(tau) (15/8): a move of
distance d in time T peaks at 1.875 d / T."""

MIN_JERK_PEAK_ACCELERATION = 10.0 / np.sqrt(3.0)
"""Peak of |d2s/dtau2| of the same profile (10/sqrt(3)): peak acceleration 5.77 d / T^2."""

# Winter (2009) Table 4.1 and Fig. 4.1 (Drillis & Contini 1966); see module docstring.
_LENGTH_FRACTION = {"upper_arm": 0.186, "forearm": 0.146, "hand": 0.108}
_MASS_FRACTION = {"upper_arm": 0.028, "forearm": 0.016, "hand": 0.006}
_COM_FRACTION = {"upper_arm": 0.436, "forearm": 0.430, "hand": 0.506}
_DENSITY = {"upper_arm": 1070.0, "forearm": 1130.0, "hand": 1160.0}  # kg/m^3
_PALM_FRACTION = 0.55  # palm (wrist to 3rd knuckle) / hand length; estimate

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


TABLE_CLEARANCE = 0.01
"""Free space [m] :func:`clear_of_table` asks for between the arm's collision geometry
and the table top."""

HAND_BOX_SIZE = (0.085, 0.03)
"""Width and thickness [m] of the hand's collision box (its length is ``hand_length``;
the one home of the model's hand box, ``systems/human.py``)."""


def arm_points(q, *, body: HumanBody = DEFAULT_BODY) -> np.ndarray:
    """(M, 4, 3) world positions [m] of the elbow, the wrist, the palm centre (the ``hand``
    frame) and the fingertip (the far end of the hand's collision box, ``hand_length``
    from the wrist) at configurations ``q`` (M, 4)."""
    ch = _chain(np.asarray(q, dtype=float), body)
    down = np.array([0.0, 0.0, -1.0])
    palm = ch.p_WWrist + body.p_WristHand * (ch.R_WF @ down)
    tip = ch.p_WWrist + body.hand_length * (ch.R_WF @ down)
    return np.stack([ch.p_WElbow, ch.p_WWrist, palm, tip], axis=1)


def clear_of_table(q, *, body: HumanBody = DEFAULT_BODY, clearance: float = TABLE_CLEARANCE,
                   samples: int = 6) -> np.ndarray:
    """Configurations q (M, 4) -> bool (M,): the arm's collision geometry keeps
    ``clearance`` [m] from the table top.

    Each segment (upper arm and forearm capsules, the hand box from wrist to fingertip) is
    checked at ``samples`` points from its proximal to its distal end, each as a sphere of
    the segment's radius (the hand: half its box width, the larger half-extent) plus
    ``clearance``: a point over the table's footprint widened by that radius must be that
    far above the top. A query posture inside the table, or hooked under its edge, is not
    an attempt at the person's reach (the plant's contact stops the arm first)."""
    pts = arm_points(q, body=body)
    elbow, wrist, tip = pts[:, 0], pts[:, 1], pts[:, 3]
    segments = ((np.broadcast_to(P_WSHOULDER, elbow.shape), elbow, body.radius("upper_arm")),
                (elbow, wrist, body.radius("forearm")),
                (wrist, tip, HAND_BOX_SIZE[0] / 2))
    half = np.asarray(TABLE_TOP_SIZE) / 2
    ok = np.ones(len(tip), dtype=bool)
    for a, b, radius in segments:
        m = radius + clearance
        for s in np.linspace(0.0, 1.0, int(samples)):
            p = a + s * (b - a)
            over = np.all(np.abs(p[:, :2] - P_WTABLE[:2]) <= half + m, axis=1)
            ok &= ~over | (p[:, 2] >= TABLE_TOP_Z + m)
    return ok


def path_clear(q, clear: Callable[[np.ndarray], np.ndarray], *, rest=None, steps: int = 16) -> np.ndarray:
    """Configurations q (M, 4) -> bool (M,): ``clear`` holds at ``steps`` points of the
    straight joint-space segment from ``rest`` (default :data:`DEFAULT_REST_POSTURE`) to q
    (its start excluded), the path the motor controller's reference follows from rest
    (:class:`~reach_drake.systems.human.ReachReference`)."""
    q = np.asarray(q, dtype=float)
    rest = DEFAULT_REST_POSTURE if rest is None else np.asarray(rest, dtype=float)
    ok = np.ones(len(q), dtype=bool)
    for s in np.linspace(0.0, 1.0, int(steps))[1:]:
        ok &= clear(rest + s * (q - rest))
    return ok


def path_clear_of_table(q, *, body: HumanBody = DEFAULT_BODY, rest=None, steps: int = 16,
                        clearance: float = TABLE_CLEARANCE) -> np.ndarray:
    """:func:`path_clear` with :func:`clear_of_table`: the straight path from rest keeps
    the arm clear of the table top. In the calibration Diagram (latent-64 model, 4 real
    arms x 5 seeds x 2 banks, 800 queries) every one of the 26 in-envelope targets the
    simulated person missed, by 4-43 deg, was one whose path fails this (the hand caught
    on the table), while the straight path itself stayed inside the envelope."""
    return path_clear(q, lambda x: clear_of_table(x, body=body, clearance=clearance), rest=rest, steps=steps)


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



class SignedDistanceEnvelope:
    """f_true of a real (recorded) envelope: its decision value as a first-order signed
    distance [rad], ``f(q) = d(q) / |grad d(q)|``.

    ``envelope`` is anything with ``decision(q (M, 4)) -> (M,)`` whose zero level is the
    boundary (e.g. :func:`reach_drake.envelopes.fit_envelope`'s SVM); the gradient is a
    central difference with step ``h`` [rad]. The sign (so the reachable set) is the
    decision's; the scale is that of the compositional field (radians to the boundary, to
    first order), so outcome models such as sigmoid(f / gamma) mean the same for real and
    generated people. One truth for the Diagram (``scenario.make_participant``) and the
    benchmarks (``bench active``'s ``RealTruth``).
    """

    def __init__(self, envelope, h: float = 1e-3):
        if not callable(getattr(envelope, "decision", None)):
            raise TypeError(f"envelope must have a decision(q) method; got {type(envelope).__name__}")
        if not (np.isfinite(h) and h > 0):
            raise ValueError(f"h must be a positive step [rad]; got {h!r}")
        self.env = envelope
        self.h = float(h)

    def __call__(self, q) -> np.ndarray:
        q = np.atleast_2d(np.asarray(q, dtype=float))
        d = self.env.decision(q)
        grads = np.empty_like(q)
        for j in range(q.shape[1]):
            e = np.zeros(q.shape[1])
            e[j] = self.h
            grads[:, j] = (self.env.decision(q + e) - self.env.decision(q - e)) / (2 * self.h)
        return d / np.maximum(np.linalg.norm(grads, axis=1), 1e-9)

    f = __call__  # bench active's RealTruth spelling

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


# --------------------------------------------------------------- motion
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
    """Minimum-jerk profile (Flash & Hogan 1985): s, ds/dtau, d2s/dtau2 at tau in [0, 1].

    ds/dtau peaks at :data:`MIN_JERK_PEAK_VELOCITY` (tau = 1/2)."""
    t = min(max(tau, 0.0), 1.0)
    return (
        t**3 * (10 - 15 * t + 6 * t**2),
        30 * t**2 * (1 - t) ** 2,
        60 * t * (1 - t) * (1 - 2 * t),
    )


# ---------------------------------------------------------- task-space goals
DEFAULT_N_SWIVEL = 72
"""Swivel samples of :func:`hand_ik` (every 5 deg)."""


def _wrap_into(angle: np.ndarray, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """The representative of ``angle`` (mod 2 pi) in [lo, hi] and whether one exists."""
    a = lo + np.mod(angle - lo, 2 * np.pi)
    a = np.where(np.isclose(a, lo + 2 * np.pi, atol=1e-12), lo, a)
    return a, a <= hi + 1e-12


def _rotation_to_angles(R: np.ndarray, cos_flexion_sign: float) -> np.ndarray:
    """(q0, q1, q2) of R_WU = Rx(-q0) Ry(-q1) Rz(q2) for one of the two Euler branches.

    With beta = -q1: R[0, 2] = sin beta, R[1, 2] = -sin a cos beta, R[2, 2] = cos a cos beta,
    R[0, 0] = cos beta cos g, R[0, 1] = -cos beta sin g (a = -q0, g = q2); the branch is the
    sign of cos beta.
    """
    cb = cos_flexion_sign * np.sqrt(np.clip(1.0 - R[:, 0, 2] ** 2, 0.0, 1.0))
    beta = np.arctan2(R[:, 0, 2], cb)
    s = np.where(cb >= 0, 1.0, -1.0)
    alpha = np.arctan2(-s * R[:, 1, 2], s * R[:, 2, 2])
    gamma = np.arctan2(-s * R[:, 0, 1], s * R[:, 0, 0])
    return np.stack([-alpha, -beta, gamma], axis=1)


def hand_ik(p_W, *, body: HumanBody = DEFAULT_BODY, swivel=None, n_swivel: int = DEFAULT_N_SWIVEL,
            space=SPACE, tol: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Every arm configuration with the hand (palm centre, as :func:`hand_positions_np`)
    at the world point ``p_W`` (3,), swept along the arm's one redundant DoF.

    Closed form. The hand sits on the forearm's axis (fixed wrist), so the distance
    |p_W - p_WShoulder| fixes the elbow angle (law of cosines with the upper arm l_u and
    the elbow-to-hand length l_f + p_WristHand); the elbow then lies on a circle about
    the shoulder-hand line, and the *swivel* angle phi picks the point on it: phi = 0 puts
    the elbow lowest (the natural posture; when the hand is straight above or below the
    shoulder, phi = 0 puts it toward +x), phi > 0 turns it about the shoulder-to-hand
    direction n by the right-hand rule. Each elbow position gives the upper arm's rotation
    R_WU (upper arm along shoulder -> elbow, forearm in the plane of the triangle), which
    decomposes into (abduction, flexion, rotation) in two Euler branches (cos flexion
    >= 0 or <= 0); a slightly hyper-extended elbow (|q3| within the space's negative
    limit) adds the mirrored solution with q3 < 0. Angles are wrapped by 2 pi into the
    joint space.

    Args:
        p_W: (3,) hand target in W [m].
        body: anthropometrics (default :data:`DEFAULT_BODY`).
        swivel: (S,) swivel angles [rad]; default ``n_swivel`` angles evenly over
            [-pi, pi).
        space: the joint space the solutions must lie in.
        tol: a row is valid only if its forward kinematics puts the hand within ``tol``
            [m] of ``p_W`` (this drops rows lost to the shoulder's representation
            singularity at flexion = +-90 deg).
    Returns:
        ``(q, valid)``: q (4 S, 4) [rad, space order] -- rows ``k * S + i`` are swivel i in
        branch k (k = 2 e + b: elbow sign e in {+, -}, Euler branch b) -- and valid (4 S,)
        bool: inside ``space`` and on target. Invalid rows hold finite but meaningless
        angles. All rows are invalid when p_W is out of the arm's length range.
        Cost: vectorised numpy, ~3 ms for 72 swivels (4 x 72 rows; measured on the
        shared 2-core machine under load).
    """
    p_W = np.asarray(p_W, dtype=float).reshape(-1)
    if p_W.shape != (3,) or not np.all(np.isfinite(p_W)):
        raise ValueError(f"p_W must be a finite 3-vector [m]; got {p_W.tolist()}")
    if swivel is None:
        if int(n_swivel) < 1:
            raise ValueError(f"n_swivel must be >= 1; got {n_swivel!r}")
        swivel = np.linspace(-np.pi, np.pi, int(n_swivel), endpoint=False)
    phi = np.asarray(swivel, dtype=float).reshape(-1)
    S = phi.size
    lu, lf = body.upper_arm_length, body.forearm_length + body.p_WristHand
    r = p_W - P_WSHOULDER
    dist = float(np.linalg.norm(r))
    lo, hi = space.lower, space.upper
    q = np.zeros((4 * S, NUM_JOINTS))
    valid = np.zeros(4 * S, dtype=bool)
    cos_elbow = (dist**2 - lu**2 - lf**2) / (2 * lu * lf)
    if dist < 1e-9 or abs(cos_elbow) > 1.0 + 1e-12:
        return q, valid
    elbow = float(np.arccos(np.clip(cos_elbow, -1.0, 1.0)))  # >= 0
    n = r / dist
    down = np.array([0.0, 0.0, -1.0])
    a = down - (down @ n) * n
    if np.linalg.norm(a) < 1e-6:
        x = np.array([1.0, 0.0, 0.0])
        a = x - (x @ n) * n
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    w = np.cos(phi)[:, None] * a + np.sin(phi)[:, None] * b  # (S, 3) elbow offset direction
    cos_beta = np.clip((lu**2 + dist**2 - lf**2) / (2 * lu * dist), -1.0, 1.0)
    sin_beta = np.sqrt(1.0 - cos_beta**2)
    d_u = cos_beta * n + sin_beta * w  # upper arm direction, shoulder -> elbow
    z_col = -d_u
    for e, sign in enumerate((1.0, -1.0)):
        q3 = sign * elbow
        x_col = sign * (sin_beta * n - cos_beta * w)
        y_col = np.cross(z_col, x_col)
        R = np.stack([x_col, y_col, z_col], axis=2)  # columns
        for br, cb_sign in enumerate((1.0, -1.0)):
            rows = slice((2 * e + br) * S, (2 * e + br + 1) * S)
            angles = _rotation_to_angles(R, cb_sign)
            ok = np.ones(S, dtype=bool)
            for j in range(3):
                angles[:, j], inside = _wrap_into(angles[:, j], lo[j], hi[j])
                ok &= inside
            q[rows, :3] = angles
            q[rows, 3] = q3
            ok &= (lo[3] - 1e-12 <= q3 <= hi[3] + 1e-12)
            valid[rows] = ok
    if valid.any():
        err = np.linalg.norm(hand_positions_np(q, body=body) - p_W, axis=1)
        valid &= err <= tol
    return q, valid


class PostureChoice(NamedTuple):
    """What :func:`choose_posture` picked.

    Attributes:
        q: (4,) the posture [rad, space order].
        reachable: whether it puts the hand at the goal within the person's true
            capability (:func:`reachable_ground_truth`).
        hand_error_m: distance from the hand at ``q`` to the goal [m] (about 0 when
            reachable; how far the person falls short otherwise).
    """

    q: np.ndarray
    reachable: bool
    hand_error_m: float


def _best_comfort(profile, q, ok, q_from, tension) -> int:
    """Index into q of the preferred posture among rows ``ok`` (see choose_posture)."""
    idx = np.flatnonzero(ok)
    margin = profile.envelope(q[idx])
    if q_from is None:
        return int(idx[np.argmax(margin)])
    change = np.max(np.abs(q[idx] - q_from), axis=1)
    best = np.flatnonzero(change <= change.min() + 1e-9)
    return int(idx[best[np.argmax(margin[best])]])


def choose_posture(profile: ParticipantProfile, p_W, *, q_from=None, tension: float | None = None,
                   n_swivel: int = DEFAULT_N_SWIVEL, n_fallback: int = 4096,
                   seed: int = 0) -> PostureChoice:
    """The posture a participant picks to put the hand at ``p_W``, within their TRUE
    capability (:func:`reachable_ground_truth`: envelope and static strength against
    gravity and the band at ``tension``).

    Reachable goal: among the :func:`hand_ik` solutions (``n_swivel`` swivel samples)
    that are truly reachable, the person takes the most comfortable one: without
    ``q_from``, the largest envelope margin f_true(q) (deepest inside their own range);
    with ``q_from`` (the current posture), the smallest largest-joint change
    max_j |q_j - q_from_j| -- the quickest minimum-jerk reach, whose duration is
    proportional to it -- ties broken by the margin.

    Unreachable goal (no IK solution is truly reachable): the person reaches as far as
    they can and fails. The posture is the truly reachable one whose hand comes closest
    to ``p_W``, searched over (a) hand_ik solutions at points on the straight line from
    ``p_W`` to the hand at the band's rest posture (the first reachable point, by a
    20-step sweep then 20 bisections), (b) ``n_fallback`` Sobol samples of the joint
    space that are truly reachable, and (c) a local random search (``seed``) from the
    four closest of those, accepting joint steps (8 -> 0.25 deg) that stay truly
    reachable and bring the hand closer. The closest wins; among postures equally close,
    the rule above.

    Cost (measured on the shared 2-core machine, under load, a compositional-field
    profile): ~10 ms for a reachable goal, ~0.15 s for an unreachable one. If nothing is reachable (e.g. the rest
    posture itself is not), the person stays at ``q_from`` (or the rest posture).

    Returns:
        :class:`PostureChoice`.
    """
    if not isinstance(profile, ParticipantProfile):
        raise TypeError(f"profile must be a ParticipantProfile; got {type(profile).__name__}")
    body = profile.body
    goal = np.asarray(p_W, dtype=float).reshape(-1)
    if q_from is not None:
        q_from = SPACE.validate(np.asarray(q_from, dtype=float).reshape(-1), what="q_from")

    def reachable_ik(p):
        q, valid = hand_ik(p, body=body, n_swivel=n_swivel)
        ok = valid.copy()
        if ok.any():
            ok[ok] = reachable_ground_truth(profile, q[ok], tension=tension)
        return q, ok

    q, ok = reachable_ik(goal)
    if ok.any():
        k = _best_comfort(profile, q, ok, q_from, tension)
        err = float(np.linalg.norm(hand_positions_np(q[k][None], body=body)[0] - goal))
        return PostureChoice(q[k].copy(), True, err)

    candidates = []
    # (a) along the line to the hand at the band's rest posture
    p_rest = hand_positions_np(profile.band.rest[None], body=body)[0]
    t_grid = np.linspace(0.0, 1.0, 21)[1:]
    found = None
    for t in t_grid:
        qt, okt = reachable_ik(goal + t * (p_rest - goal))
        if okt.any():
            found = t
            break
    if found is not None:
        lo_t, hi_t = found - t_grid[0], found
        for _ in range(20):
            mid = 0.5 * (lo_t + hi_t)
            if reachable_ik(goal + mid * (p_rest - goal))[1].any():
                hi_t = mid
            else:
                lo_t = mid
        qt, okt = reachable_ik(goal + hi_t * (p_rest - goal))
        candidates.append(qt[okt])
    # (b) joint-space samples
    if n_fallback > 0:
        qs = SPACE.sample_sobol(int(n_fallback), seed=seed)
        candidates.append(qs[reachable_ground_truth(profile, qs, tension=tension)])
    if reachable_ground_truth(profile, profile.band.rest[None], tension=tension)[0]:
        candidates.append(profile.band.rest[None])
    qc = np.concatenate(candidates) if candidates else np.zeros((0, NUM_JOINTS))
    if qc.shape[0] == 0:
        q_stay = profile.band.rest if q_from is None else q_from
        err = float(np.linalg.norm(hand_positions_np(q_stay[None], body=body)[0] - goal))
        return PostureChoice(np.array(q_stay, dtype=float), False, err)
    err = np.linalg.norm(hand_positions_np(qc, body=body) - goal, axis=1)
    # (c) local refinement of the closest few: accept random joint steps that stay truly
    # reachable and bring the hand closer, with the step shrinking from 8 to 0.25 deg
    rng = np.random.default_rng(seed)
    order = np.argsort(err)[: min(4, err.size)]
    refined = []
    for k in order:
        q_best, e_best = qc[k].copy(), err[k]
        for step in np.deg2rad(np.geomspace(8.0, 0.25, 24)):
            trial = np.clip(q_best + step * rng.standard_normal((32, NUM_JOINTS)), SPACE.lower, SPACE.upper)
            ok = reachable_ground_truth(profile, trial, tension=tension)
            if ok.any():
                e = np.linalg.norm(hand_positions_np(trial[ok], body=body) - goal, axis=1)
                if e.min() < e_best:
                    q_best, e_best = trial[ok][np.argmin(e)], e.min()
        refined.append(q_best)
    qc = np.concatenate([qc, np.array(refined)])
    err = np.linalg.norm(hand_positions_np(qc, body=body) - goal, axis=1)
    close = err <= err.min() + 1e-6
    k = _best_comfort(profile, qc, close, q_from, tension)
    return PostureChoice(qc[k].copy(), False, float(err[k]))
