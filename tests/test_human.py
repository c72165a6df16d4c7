"""Tests of the human models (models/) and reach_drake.systems.human.

Offline: the models never name package://drake_models. Drake 1.51's Parser constructor
refuses to run under DRAKE_ALLOW_NETWORK=none (its PackageMap registers the remote
drake_models package eagerly, and the download cache is empty here), so the parse test
builds its Parser first and then sets DRAKE_ALLOW_NETWORK=none for the parse itself; the
other tests unset the variable (whatever other modules set) and rely on the model files
holding no remote URL, which the first test checks.
"""


import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from reach_drake.field import FieldParams, evaluate
from reach_drake.space import BOUNDS_DEG, JOINT_NAMES, SPACE
from reach_drake.systems import human
from reach_drake.systems.human import (
    DEFAULT_BODY,
    P_WSHOULDER,
    Band,
    HumanBody,
    HumanMotorController,
    ParticipantProfile,
    ResistanceBand,
    Strength,
    add_human_arm,
    add_participant,
    add_table,
    feasible_setpoint,
    gravity_torques_np,
    hand_position,
    hand_positions_np,
    holding_torques,
    human_joints,
    reachable_ground_truth,
)

TIME_STEP = 0.004  # the Panda's scene step; the reference period 0.02 s is a multiple
deg = np.deg2rad


@pytest.fixture(autouse=True)
def network_unrestricted(monkeypatch):
    """Lets Drake build a PackageMap (see the module docstring)."""
    monkeypatch.delenv("DRAKE_ALLOW_NETWORK", raising=False)


def limited_field() -> FieldParams:
    """A moderately limited person: a box narrower than the joint space, less elbow
    extension at high flexion and less external rotation at high abduction."""
    return FieldParams(
        lower=deg([-20, -40, -70, 0]),
        upper=deg([120, 140, 70, 140]),
        weights=np.ones(4),
        centers=deg([[140, 0], [120, -70]]),
        scales=[[0.6, 0.8], [0.6, 0.6]],
        rotations=[0.0, 0.0],
        amplitudes=[0.6, 0.5],
        signs=[-1.0, -1.0],
        pairs=np.array([[1, 3], [0, 2]]),
    )


def human_plant(time_step=TIME_STEP, body=DEFAULT_BODY):
    plant = MultibodyPlant(time_step=time_step)
    instance = add_human_arm(plant, body=body)
    plant.Finalize()
    return plant, instance


# ------------------------------------------------------------------------ models
def test_model_files_hold_no_remote_urls():
    for path in human.models_dir().glob("*.sdf"):
        text = path.read_text()
        assert "drake_models" not in text, path
        assert "https://" not in text, path
        assert "http://" not in text.replace("http://drake.mit.edu", ""), path


def test_shipped_sdf_is_the_generated_default():
    shipped = (human.models_dir() / "human_arm.sdf").read_text()
    assert shipped == human.human_arm_sdf(DEFAULT_BODY), (
        "models/human_arm.sdf is stale: run `python -m reach_drake.systems.human`"
    )


def test_models_parse_offline_with_space_joints(monkeypatch):
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, time_step=TIME_STEP)
    parser = Parser(plant)
    monkeypatch.setenv("DRAKE_ALLOW_NETWORK", "none")
    instance = add_human_arm(plant, parser=parser)
    table = add_table(plant, parser=parser)
    plant.Finalize()

    assert plant.num_positions() == 4  # torso and table welded
    joints = human_joints(plant, instance)
    assert [j.name() for j in joints] == list(JOINT_NAMES)
    assert [j.position_start() for j in joints] == [0, 1, 2, 3]
    lower = np.array([j.position_lower_limits()[0] for j in joints])
    upper = np.array([j.position_upper_limits()[0] for j in joints])
    np.testing.assert_allclose(lower, deg(BOUNDS_DEG[:, 0]), atol=1e-12)
    np.testing.assert_allclose(upper, deg(BOUNDS_DEG[:, 1]), atol=1e-12)
    actuated = [plant.get_joint_actuator(i).joint().name() for i in plant.GetJointActuatorIndices(instance)]
    assert actuated == list(JOINT_NAMES)  # actuation order = space order

    context = plant.CreateDefaultContext()
    p_WShoulder = plant.GetFrameByName("shoulder", instance).CalcPoseInWorld(context).translation()
    np.testing.assert_allclose(p_WShoulder, P_WSHOULDER)
    p_WTop = plant.GetFrameByName("table_top", table).CalcPoseInWorld(context).translation()
    np.testing.assert_allclose(p_WTop, [0.75, -0.15, 0.72])
    assert plant.GetFrameByName(human.HAND_FRAME, instance).body().name() == "hand_link"
    welded = {b.name() for b in plant.GetBodiesWeldedTo(plant.world_body())}
    assert {"torso", "table"} <= welded


def test_segment_masses_follow_winter():
    plant, instance = human_plant()
    for body_name, segment in (("upper_arm", "upper_arm"), ("forearm", "forearm"), ("hand_link", "hand")):
        body = plant.GetBodyByName(body_name, instance)
        fraction = {"upper_arm": 0.028, "forearm": 0.016, "hand": 0.006}[segment]
        assert body.default_mass() == pytest.approx(fraction * 75.0)
        inertia: SpatialInertia = body.default_spatial_inertia()
        com = {"upper_arm": 0.436 * 0.186, "forearm": 0.430 * 0.146, "hand": 0.506 * 0.55 * 0.108}[segment]
        np.testing.assert_allclose(inertia.get_com(), [0, 0, -com * 1.75], atol=1e-12)
    assert DEFAULT_BODY.upper_arm_length == pytest.approx(0.3255)
    assert DEFAULT_BODY.forearm_length == pytest.approx(0.2555)


def test_zero_posture_and_joint_directions():
    q = deg(
        [
            [0, 0, 0, 0],  # hanging
            [90, 0, 0, 0],  # abducted: arm to the right
            [0, 90, 0, 0],  # flexed: arm forward
            [0, 0, 0, 90],  # elbow flexed: forearm forward
            [0, 0, 40, 90],  # + internal rotation: forearm toward the belly
        ]
    )
    p = hand_positions_np(q) - P_WSHOULDER
    reach = DEFAULT_BODY.upper_arm_length + DEFAULT_BODY.forearm_length + DEFAULT_BODY.p_WristHand
    np.testing.assert_allclose(p[0], [0, 0, -reach], atol=1e-12)
    np.testing.assert_allclose(p[1], [0, -reach, 0], atol=1e-12)
    np.testing.assert_allclose(p[2], [reach, 0, 0], atol=1e-12)
    assert p[3][0] > 0.3 and abs(p[3][1]) < 1e-12
    assert p[4][1] > 0.15 and p[4][0] < p[3][0]


@pytest.mark.parametrize("body", [DEFAULT_BODY, HumanBody(stature=1.60, body_mass=58.0)])
def test_numpy_kinematics_and_gravity_match_plant(body):
    plant, instance = human_plant(body=body)
    context = plant.CreateDefaultContext()
    q = SPACE.sample_uniform(np.random.default_rng(0), 100)
    p_plant = np.array([hand_position(plant, context, qi) for qi in q])
    np.testing.assert_allclose(hand_positions_np(q, body=body), p_plant, atol=1e-9)
    tau_plant = []
    for qi in q:
        plant.SetPositions(context, instance, qi)
        tau_plant.append(plant.CalcGravityGeneralizedForces(context))
    np.testing.assert_allclose(gravity_torques_np(q, body=body), np.array(tau_plant), atol=1e-9)


def test_hand_position_rejects_configurations_outside_the_space():
    plant, _ = human_plant()
    with pytest.raises(ValueError, match="shoulder_flexion"):
        hand_position(plant, plant.CreateDefaultContext(), deg([0, 200, 0, 0]))


# ---------------------------------------------------------------- profile, band
def test_profile_validates_its_parts():
    with pytest.raises(ValueError, match="f_true must map"):
        ParticipantProfile(f_true=lambda q: np.zeros((len(q), 2)))
    with pytest.raises(ValueError, match="strength.positive must have 4"):
        Strength(positive=[1.0, 2.0])
    with pytest.raises(ValueError, match="band.stiffness must be >= 0; shoulder_rotation"):
        Band(stiffness=[1.0, 1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match="band.rest"):
        Band(rest=deg([0, 0, 0, 170]))
    with pytest.raises(ValueError, match="single field"):
        ParticipantProfile.from_field(FieldParams.stack([limited_field(), limited_field()]))
    profile = ParticipantProfile.from_field(limited_field())
    grid = SPACE.grid(3)
    np.testing.assert_array_equal(profile.envelope(grid), evaluate(limited_field(), grid))


def test_resistance_band_output_follows_formula_and_tension():
    band = Band()
    system = ResistanceBand(band=band)
    context = system.CreateDefaultContext()
    q, v = deg([40, 70, -20, 30]), np.array([0.3, -0.2, 0.1, 0.5])
    system.state_input.FixValue(context, np.concatenate([q, v]))
    for tension in (1.0, 2.5, 0.0):
        system.tension_input.FixValue(context, [tension])
        expected = -tension * (band.stiffness * (q - band.rest) + band.damping * v)
        np.testing.assert_allclose(system.generalized_force_output.Eval(context), expected, atol=1e-12)
        np.testing.assert_allclose(band.torques(q[None], v[None], tension=tension)[0], expected, atol=1e-12)


def test_add_participant_embeds_the_band_into_a_larger_plant():
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, time_step=TIME_STEP)
    plant.AddRigidBody("free_box", SpatialInertia.SolidBoxWithMass(1.0, 0.1, 0.1, 0.1))
    instance = add_human_arm(plant)
    plant.Finalize()
    assert plant.num_velocities() == 10
    profile = ParticipantProfile.from_field(limited_field())
    parts = add_participant(builder, plant=plant, instance=instance, profile=profile)
    builder.Connect(builder.AddSystem(ConstantVectorSource(profile.band.rest)).get_output_port(),
                    parts.controller.target_input)
    builder.Connect(builder.AddSystem(ConstantVectorSource([2.0])).get_output_port(), parts.band.tension_input)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    q = deg([30, 50, 10, 60])
    plant.SetPositions(plant_context, instance, q)
    applied = plant.get_applied_generalized_force_input_port().Eval(plant_context)
    starts = [j.velocity_start() for j in human_joints(plant, instance)]
    np.testing.assert_allclose(applied[starts], profile.band.torques(q[None], tension=2.0)[0], atol=1e-12)
    assert np.count_nonzero(np.delete(applied, starts)) == 0


# ---------------------------------------------------------------- ground truth
def test_ground_truth_combines_envelope_and_static_strength():
    profile = ParticipantProfile.from_field(limited_field(), strength=Strength(scale=0.3), band=Band(tension=1.5))
    q = SPACE.sample_uniform(np.random.default_rng(1), 500)
    tau = holding_torques(profile, q)
    np.testing.assert_allclose(tau, -(gravity_torques_np(q) + profile.band.torques(q, tension=1.5)))
    strong = np.all((tau >= profile.strength.lower) & (tau <= profile.strength.upper), axis=1)
    gt = reachable_ground_truth(profile, q)
    np.testing.assert_array_equal(gt, (profile.envelope(q) >= 0) & strong)
    assert 0 < gt.sum() < (profile.envelope(q) >= 0).sum()  # strength removes some
    assert reachable_ground_truth(profile, q, tension=0.0).sum() > gt.sum()


def test_feasible_setpoint_walks_the_segment():
    f = lambda q: 1.0 - q[:, 0]  # feasible for q0 <= 1
    a, b = np.zeros(4), np.array([2.0, 2.0, 0.0, 0.0])
    np.testing.assert_allclose(feasible_setpoint(f, a, b), [1.0, 1.0, 0, 0], atol=1e-4)
    np.testing.assert_allclose(feasible_setpoint(f, a, 0.5 * b), 0.5 * b)
    np.testing.assert_allclose(feasible_setpoint(f, b, a), a)  # leaves an infeasible start
    np.testing.assert_allclose(feasible_setpoint(lambda q: -np.ones(len(q)), a, b), a)


def test_the_way_back_to_rest_is_not_limited_by_the_envelope():
    """A recorded envelope need not hold the rest posture (three of the four shared real
    arms do not): an arm inside its envelope must still get back to rest, or every later
    reach starts from the envelope's boundary; any other target still stops there."""
    from reach_drake.systems.human import ReachReference

    rest = Band().rest
    centre = rest + deg([60.0, 60.0, 0.0, -30.0])
    f = lambda q: 0.4 - np.max(np.abs(np.atleast_2d(q) - centre), axis=1)  # a box around centre
    assert f(rest[None])[0] < 0 < f(centre[None])[0]
    inside = centre + deg([5.0, -5.0, 3.0, 0.0])
    with_rest = ReachReference(f_true=f, rest=rest)
    np.testing.assert_array_equal(with_rest.setpoint(inside, rest), rest)
    assert abs(f(feasible_setpoint(f, inside, rest)[None])[0]) < 1e-3  # the old rule: stuck on the boundary
    elsewhere = rest + deg([0.0, 5.0, 0.0, 0.0])  # near rest, still outside the envelope
    stop = with_rest.setpoint(inside, elsewhere)
    assert abs(f(stop[None])[0]) < 1e-3 and not np.allclose(stop, elsewhere)
    without = ReachReference(f_true=f)  # no rest given: every target is an active reach
    assert abs(f(without.setpoint(inside, rest)[None])[0]) < 1e-3
    with pytest.raises(ValueError, match="rest"):
        ReachReference(f_true=f, rest=deg([500.0, 0.0, 0.0, 0.0]))


# ------------------------------------------------------------------- dynamics
class ReachAttempts:
    """One diagram and Simulator (human-only discrete plant with joint limits, band,
    controller); each attempt resets the context and starts from the rest posture."""

    def __init__(self, profile: ParticipantProfile, *, time_step=TIME_STEP, log=False):
        builder = DiagramBuilder()
        self.plant, _ = AddMultibodyPlantSceneGraph(builder, time_step=time_step)
        self.instance = add_human_arm(self.plant)
        self.plant.Finalize()
        parts = add_participant(builder, plant=self.plant, instance=self.instance, profile=profile)
        self.controller = parts.controller
        self.target = builder.AddSystem(ConstantVectorSource(profile.band.rest))
        builder.Connect(self.target.get_output_port(), parts.controller.target_input)
        self.tension = builder.AddSystem(ConstantVectorSource([profile.band.tension]))
        builder.Connect(self.tension.get_output_port(), parts.band.tension_input)
        self.logger = LogVectorOutput(self.plant.get_state_output_port(self.instance), builder, time_step) if log else None
        self.diagram = builder.Build()
        self.simulator = Simulator(self.diagram)
        self.profile = profile

    def attempt(self, target, *, tension=None, time_limit=3.0, chunk=0.25):
        """Reach for ``target`` from rest (band at ``tension``, default the profile's);
        returns the final configuration."""
        context = self.simulator.get_mutable_context()
        self.diagram.SetDefaultContext(context)  # also resets the sources' values
        context.SetTime(0.0)
        self.target.get_mutable_source_value(self.target.GetMyMutableContextFromRoot(context)).SetFromVector(target)
        if tension is not None:
            self.tension.get_mutable_source_value(self.tension.GetMyMutableContextFromRoot(context)).SetFromVector([tension])
        plant_context = self.plant.GetMyMutableContextFromRoot(context)
        self.plant.SetPositions(plant_context, self.instance, self.profile.band.rest)
        if self.logger is not None:
            self.logger.FindMutableLog(context).Clear()
        self.simulator.Initialize()
        previous = None
        while context.get_time() < time_limit - 1e-9:
            self.simulator.AdvanceTo(min(time_limit, context.get_time() + chunk))
            x = self.plant.GetPositionsAndVelocities(plant_context, self.instance)
            if previous is not None and np.max(np.abs(x[4:])) < 1e-3 and np.max(np.abs(x[:4] - previous)) < 1e-5:
                break  # settled
            previous = x[:4]
        return x[:4]

    def trajectory(self):
        log = self.logger.FindLog(self.simulator.get_context())
        return log.sample_times(), log.data()[:4].T


def test_controller_reaches_a_feasible_target():
    profile = ParticipantProfile.from_field(limited_field())
    attempts = ReachAttempts(profile, log=True)
    target = deg([60, 80, 30, 70])
    assert reachable_ground_truth(profile, target[None])[0]
    final = attempts.attempt(target, time_limit=2.0)
    np.testing.assert_allclose(final, target, atol=deg(1.0))
    t, q = attempts.trajectory()
    reached = t[np.argmax(np.max(np.abs(q - target), axis=1) < deg(2.0))]
    assert reached < 1.5
    # Unsaturated, equal gains: the path is the straight joint-space segment.
    delta = target - profile.band.rest
    s = (q - profile.band.rest) @ delta / (delta @ delta)
    assert np.max(np.abs(q - (profile.band.rest + s[:, None] * delta))) < deg(0.05)


def test_controller_stops_at_the_envelope_boundary():
    profile = ParticipantProfile.from_field(limited_field())
    attempts = ReachAttempts(profile, log=True)
    target = deg([20, 175, 0, 20])  # flexion beyond the person's 140 deg
    assert profile.envelope(target[None])[0] < -0.3
    final = attempts.attempt(target)
    _, q = attempts.trajectory()
    assert profile.envelope(q).min() >= -1e-3  # never enters f_true < 0
    assert abs(profile.envelope(final[None])[0]) < 5e-3  # and stops on the boundary
    expected = feasible_setpoint(profile.envelope, profile.band.rest, target)
    np.testing.assert_allclose(final, expected, atol=deg(0.2))


def test_weak_participant_cannot_hold_the_arm_raised():
    target = deg([0, 90, 0, 15])  # nearly straight arm held forward
    strong = ParticipantProfile.from_field(limited_field())
    weak = ParticipantProfile.from_field(limited_field(), strength=Strength(scale=0.12))
    assert reachable_ground_truth(strong, target[None])[0]
    assert not reachable_ground_truth(weak, target[None])[0]
    np.testing.assert_allclose(ReachAttempts(strong).attempt(target), target, atol=deg(1.0))
    final = ReachAttempts(weak).attempt(target)
    assert final[1] < target[1] - deg(30)  # gravity and band win


def test_raising_band_tension_stops_the_person_short():
    profile = ParticipantProfile.from_field(limited_field(), strength=Strength(scale=0.3))
    target = deg([20, 130, 0, 60])
    assert reachable_ground_truth(profile, target[None], tension=1.0)[0]
    assert not reachable_ground_truth(profile, target[None], tension=3.0)[0]
    attempts = ReachAttempts(profile)
    np.testing.assert_allclose(attempts.attempt(target), target, atol=deg(1.0))
    assert attempts.attempt(target, tension=3.0)[1] < target[1] - deg(10)


def test_controller_ports_and_target_validation():
    profile = ParticipantProfile.from_field(limited_field())
    controller = HumanMotorController(profile=profile)
    assert [controller.get_input_port(i).get_name() for i in range(3)] == ["target", "state", "band_force"]
    assert controller.actuation_output.get_name() == "actuation"
    assert controller.control_plant.num_positions() == 4
    with pytest.raises(ValueError, match="kp and kd must be positive"):
        HumanMotorController(profile=profile, kd=0.0)
    with pytest.raises(ValueError, match="target.*elbow_flexion"):
        ReachAttempts(profile).attempt(deg([0, 0, 0, 175]))


def test_ground_truth_agrees_with_dynamic_reach_attempts():
    """Static ground truth vs reach attempts from rest, on 200 uniform configurations.

    Reachable targets are reached exactly (the tracking is exact), so the judging
    tolerance only decides how far beyond the boundary a target may lie and still count
    as reached: disagreement is that shell (for this person about 1.5% at 2 deg, 3.5% at
    3 deg, 6% at 5 deg). A weak participant with a tight band makes strength matter.
    """
    profile = ParticipantProfile.from_field(limited_field(), strength=Strength(scale=0.3), band=Band(tension=1.5))
    q = SPACE.sample_uniform(np.random.default_rng(7), 200)
    truth = reachable_ground_truth(profile, q)
    assert 0.1 < truth.mean() < (profile.envelope(q) >= 0).mean()  # strength matters
    attempts = ReachAttempts(profile)
    error = np.array([np.max(np.abs(attempts.attempt(qi) - qi)) for qi in q])
    assert np.all(error[truth] < deg(0.5))
    assert np.mean((error <= deg(2.0)) == truth) >= 0.95


def test_arm_and_controller_follow_a_sequence_of_targets():
    # (Speed is measured by `reach-drake calibrate`'s real-time factor, not asserted here.)
    profile = ParticipantProfile.from_field(limited_field())
    attempts = ReachAttempts(profile)
    targets = [deg([60, 80, 30, 70]), profile.band.rest, deg([20, 175, 0, 20]), deg([100, 60, -40, 120])]
    attempts.attempt(targets[0], time_limit=0.1)
    context = attempts.simulator.get_mutable_context()
    source = attempts.target.get_mutable_source_value(attempts.target.GetMyMutableContextFromRoot(context))
    plant = attempts.plant
    for k in range(8):
        target = targets[k % len(targets)]
        before = np.abs(plant.GetPositions(plant.GetMyContextFromRoot(context)) - target).max()
        source.SetFromVector(target)
        attempts.simulator.AdvanceTo(context.get_time() + 1.5)
        q = plant.GetPositions(plant.GetMyContextFromRoot(context))
        assert np.all(np.isfinite(q))
        assert np.abs(q - target).max() < before  # moved toward each new target
