"""Tests of the pure body model reach_drake.body (no pydrake)."""

import subprocess
import sys

import numpy as np
import pytest

from reach_drake import body
from reach_drake.body import (
    DEFAULT_BODY,
    MIN_JERK_PEAK_ACCELERATION,
    MIN_JERK_PEAK_VELOCITY,
    P_WSHOULDER,
    TABLE_TOP_Z,
    ParticipantProfile,
    SignedDistanceEnvelope,
    gravity_torques_np,
    hand_positions_np,
    min_jerk,
    reachable_ground_truth,
)
from reach_drake.field import FieldParams

deg = np.deg2rad


def box_field(lower_deg, upper_deg) -> FieldParams:
    """A box envelope with no coupling terms: f = distance inside the box [rad]."""
    return FieldParams(
        lower=deg(lower_deg),
        upper=deg(upper_deg),
        weights=np.ones(4),
        centers=np.zeros((2, 2)),
        scales=np.ones((2, 2)),
        rotations=np.zeros(2),
        amplitudes=np.zeros(2),
        signs=-np.ones(2),
        pairs=np.array([[1, 3], [0, 2]]),
    )


def test_importing_the_pure_modules_does_not_import_pydrake():
    code = (
        "import sys, reach_drake.body, reach_drake.assistance, reach_drake.stats, reach_drake.executor\n"
        "import reach_drake.envelopes  # assistance's top-mass selection imports it lazily\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] == 'pydrake')\n"
        "print(len(bad)); print(bad[:5])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.splitlines()[0] == "0", out.stdout


def test_systems_human_re_exports_the_same_objects():
    pytest.importorskip("pydrake")
    from reach_drake.systems import human

    for name in ("HumanBody", "DEFAULT_BODY", "P_WSHOULDER", "P_WTABLE", "TABLE_TOP_Z", "GRAVITY_W",
                 "hand_positions_np", "gravity_torques_np", "Strength", "Band", "FieldEnvelope",
                 "ParticipantProfile", "holding_torques", "reachable_ground_truth",
                 "feasible_setpoint", "min_jerk"):
        assert getattr(human, name) is getattr(body, name), name


def test_one_home_for_the_table_height_and_min_jerk_peak():
    pytest.importorskip("pydrake")
    from reach_drake.systems import panda

    assert panda.X_W_PANDA_BASE_DEFAULT.translation()[2] == body.TABLE_TOP_Z
    assert panda.PandaControllerConfig().table_top_z == body.TABLE_TOP_Z


def test_min_jerk_peaks_match_the_constants():
    tau = np.linspace(0.0, 1.0, 20001)
    prof = np.array([min_jerk(t) for t in tau])
    assert prof[0, 0] == 0.0 and prof[-1, 0] == pytest.approx(1.0)
    assert prof[:, 1].max() == pytest.approx(MIN_JERK_PEAK_VELOCITY, rel=1e-6)
    assert np.abs(prof[:, 2]).max() == pytest.approx(MIN_JERK_PEAK_ACCELERATION, rel=1e-6)
    # the velocity is the derivative of the position
    np.testing.assert_allclose(np.gradient(prof[:, 0], tau), prof[:, 1], atol=1e-4)


def test_hand_positions_in_known_postures():
    reach = DEFAULT_BODY.upper_arm_length + DEFAULT_BODY.forearm_length + DEFAULT_BODY.p_WristHand
    q = np.array([[0, 0, 0, 0], [0, deg(90), 0, 0], [deg(90), 0, 0, 0], [0, 0, 0, deg(90)]], dtype=float)
    p = hand_positions_np(q)
    np.testing.assert_allclose(p[0], P_WSHOULDER + [0, 0, -reach], atol=1e-12)  # hanging
    np.testing.assert_allclose(p[1], P_WSHOULDER + [reach, 0, 0], atol=1e-12)  # forward
    np.testing.assert_allclose(p[2], P_WSHOULDER + [0, -reach, 0], atol=1e-12)  # sideways right
    lu, lf = DEFAULT_BODY.upper_arm_length, DEFAULT_BODY.forearm_length + DEFAULT_BODY.p_WristHand
    np.testing.assert_allclose(p[3], P_WSHOULDER + [lf, 0, -lu], atol=1e-12)  # elbow bent 90


def test_gravity_torque_of_the_horizontal_arm_is_its_weight_moment():
    b = DEFAULT_BODY
    tau = gravity_torques_np(np.array([[0.0, deg(90), 0.0, 0.0]]))[0]
    moment = 9.81 * (
        b.mass("upper_arm") * b.com_distance("upper_arm")
        + b.mass("forearm") * (b.upper_arm_length + b.com_distance("forearm"))
        + b.mass("hand") * (b.upper_arm_length + b.forearm_length + b.com_distance("hand"))
    )
    # gravity pulls a forward-raised arm down: toward - flexion
    assert tau[1] == pytest.approx(-moment)
    assert tau[0] == pytest.approx(0.0, abs=1e-12)


def test_ground_truth_is_envelope_and_strength():
    profile = ParticipantProfile.from_field(box_field([-20, -40, -70, 0], [120, 140, 70, 140]))
    q = deg(np.array([[10.0, 10.0, 0.0, 95.0], [10.0, 150.0, 0.0, 95.0]]))
    np.testing.assert_array_equal(reachable_ground_truth(profile, q), [True, False])
    weak = ParticipantProfile.from_field(
        box_field([-20, -40, -70, 0], [120, 140, 70, 140]), strength=body.Strength(scale=0.01)
    )
    assert not reachable_ground_truth(weak, deg(np.array([[0.0, 90.0, 0.0, 0.0]])))[0]


class _Linear:
    """decision(q) = a . q + c: its signed distance is exactly (a . q + c) / |a|."""

    def __init__(self, a, c):
        self.a, self.c = np.asarray(a, dtype=float), float(c)

    def decision(self, q):
        return q @ self.a + self.c


def test_signed_distance_envelope_normalises_the_decision():
    env = _Linear([3.0, 0.0, 4.0, 0.0], -1.0)
    truth = SignedDistanceEnvelope(env)
    q = np.random.default_rng(0).uniform(-1, 1, size=(50, 4))
    np.testing.assert_allclose(truth(q), env.decision(q) / 5.0, atol=1e-9)
    np.testing.assert_array_equal(truth(q) >= 0, env.decision(q) >= 0)
    np.testing.assert_allclose(truth.f(q), truth(q))
    with pytest.raises(TypeError, match="decision"):
        SignedDistanceEnvelope(object())


# ---------------------------------------------------------------- task space
def test_hand_ik_solutions_put_the_hand_on_target_and_contain_the_original_posture():
    from reach_drake.body import hand_ik
    from reach_drake.space import SPACE

    rng = np.random.default_rng(3)
    qs = SPACE.sample_uniform(rng, 40)
    for q in qs:
        p = hand_positions_np(q[None])[0]
        Q, valid = hand_ik(p, n_swivel=720)
        assert Q.shape == (4 * 720, 4) and valid.shape == (4 * 720,)
        assert valid.any()
        np.testing.assert_allclose(hand_positions_np(Q[valid]), np.broadcast_to(p, (valid.sum(), 3)), atol=1e-6)
        assert SPACE.contains(Q[valid]).all()
        # the swivel sweep passes within a few degrees of the posture that made p
        # (0.5 deg swivel steps; more near the flexion = 90 deg singularity)
        assert np.max(np.abs(Q[valid] - q), axis=1).min() < deg(4.0)


def test_hand_ik_has_no_solution_out_of_the_arms_length():
    from reach_drake.body import hand_ik

    reach = DEFAULT_BODY.upper_arm_length + DEFAULT_BODY.forearm_length + DEFAULT_BODY.p_WristHand
    _, valid = hand_ik(P_WSHOULDER + [reach + 0.01, 0.0, 0.0])
    assert not valid.any()
    _, valid = hand_ik(P_WSHOULDER + [reach - 0.01, 0.0, 0.0])
    assert valid.any()
    _, valid = hand_ik(P_WSHOULDER + [0.0, 0.0, 0.02])  # elbow would need > 150 deg flexion
    assert not valid.any()
    with pytest.raises(ValueError, match="p_W"):
        hand_ik([0.0, 1.0])


def _profile(lower_deg, upper_deg, **kwargs):
    return ParticipantProfile.from_field(box_field(lower_deg, upper_deg), **kwargs)


def test_choose_posture_reaches_a_point_inside_the_envelope():
    from reach_drake.body import choose_posture

    profile = _profile([-20, -40, -70, 0], [120, 140, 70, 140])
    q_goal = deg(np.array([10.0, 50.0, 10.0, 60.0]))
    goal = hand_positions_np(q_goal[None])[0]
    choice = choose_posture(profile, goal)
    assert choice.reachable and choice.hand_error_m < 1e-6
    assert reachable_ground_truth(profile, choice.q[None])[0]
    # from a posture close to a solution the person takes the nearest one
    near = choose_posture(profile, goal, q_from=q_goal + deg(1.0))
    assert near.reachable
    assert np.max(np.abs(near.q - q_goal)) < deg(6.0)


def test_choose_posture_reaches_as_far_as_it_can_and_fails_beyond_the_envelope():
    from reach_drake.body import choose_posture

    # shoulder flexion capped at 30 deg: a point high in front is out of reach
    profile = _profile([-20, -40, -70, 0], [120, 30, 70, 140])
    goal = hand_positions_np(deg(np.array([[0.0, 100.0, 0.0, 10.0]])))[0]
    choice = choose_posture(profile, goal)
    assert not choice.reachable
    assert reachable_ground_truth(profile, choice.q[None])[0]
    p = hand_positions_np(choice.q[None])[0]
    assert choice.hand_error_m == pytest.approx(np.linalg.norm(p - goal))
    assert choice.hand_error_m > 0.05
    # nothing reachable comes closer: check against a dense sample of the joint space
    from reach_drake.space import SPACE

    qs = SPACE.sample_uniform(np.random.default_rng(0), 20000)
    ok = reachable_ground_truth(profile, qs)
    best = np.linalg.norm(hand_positions_np(qs[ok]) - goal, axis=1).min()
    assert choice.hand_error_m <= best + 0.01
    # a stronger band pulls the same person's reach shorter (tension in the truth)
    assert choose_posture(profile, goal, tension=0.0).hand_error_m <= choice.hand_error_m + 1e-9


def test_clear_of_table_checks_every_arm_point_over_the_table():
    from reach_drake.body import arm_points, clear_of_table

    q = np.deg2rad([[90.9, 105.0, 77.8, 80.0],   # palm 3 cm above the top, fingertips 10 cm below
                    [10.0, 90.0, 0.0, 0.0],       # arm straight forward at shoulder height
                    [0.0, 0.0, 0.0, 0.0]])        # hanging beside the seat, not over the table
    z = arm_points(q)[:, :, 2]
    assert z[0, 2] > TABLE_TOP_Z + 0.02 and z[0, 3] < TABLE_TOP_Z  # presentable, yet in the table
    np.testing.assert_array_equal(clear_of_table(q), [False, True, True])
    # the palm-centre point is the hand frame
    np.testing.assert_allclose(arm_points(q)[:, 2], hand_positions_np(q), atol=1e-12)


def test_path_clear_of_table_rejects_a_clear_target_whose_path_from_rest_dips_into_the_table():
    from reach_drake.body import DEFAULT_REST_POSTURE, arm_points, clear_of_table, path_clear_of_table

    target = np.deg2rad([[10.3, 75.0, 77.8, 0.0]])  # hand 0.89 m high over the table
    assert clear_of_table(target)[0]
    assert not path_clear_of_table(target)[0]
    s = np.linspace(0, 1, 16)[:, None]
    path = DEFAULT_REST_POSTURE + s * (target - DEFAULT_REST_POSTURE)
    assert (arm_points(path)[:, :, 2].min(axis=1) < TABLE_TOP_Z + 0.03).any()
    # a target reached by raising the straight arm forward from rest stays clear
    assert path_clear_of_table(np.deg2rad([[10.0, 90.0, 0.0, 95.0]]))[0]


def test_clear_of_table_keeps_each_segments_radius_from_the_table():
    """Subject0 healthy's remaining Diagram miss under the point check: the hand hangs just in
    front of the table's front edge (x = 0.22-0.26 m, edge 0.30) with the fingertips 10 cm
    below the top; the points are not over the top, the hand box (half width 4.25 cm)
    reaches under its edge."""
    from reach_drake.body import HAND_BOX_SIZE, P_WTABLE, TABLE_TOP_SIZE, arm_points, clear_of_table

    q = np.deg2rad([[90.9, 105.0, 77.8, 100.0]])
    pts = arm_points(q)[0]
    edge = P_WTABLE[0] - TABLE_TOP_SIZE[0] / 2
    assert (pts[1:, 0] < edge).all() and (edge - pts[1:, 0] < HAND_BOX_SIZE[0] / 2 + 0.05).all()
    assert pts[3, 2] < TABLE_TOP_Z
    assert not clear_of_table(q)[0]
    # without any free space asked for, lifting the same arm 10 cm higher everywhere is clear
    assert clear_of_table(np.deg2rad([[10.0, 90.0, 0.0, 0.0]]), clearance=0.0)[0]
