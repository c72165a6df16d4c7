"""Tests of the Panda model (models/panda) and reach_drake.systems.panda.

Offline: the models must never reach for package://drake_models. Drake 1.51's
PackageMap constructor refuses to run when DRAKE_ALLOW_NETWORK excludes
``package_map`` (it registers the remote drake_models package eagerly), so a Parser
cannot be *built* under DRAKE_ALLOW_NETWORK=none. The parse test therefore builds its
Parser first and sets DRAKE_ALLOW_NETWORK=none for the parse itself; the others unset
the variable (whatever other test modules set) and rely on add_panda's own parsers
having no drake_models package and on the model files holding no remote URL, which
the first tests check.
"""

from pathlib import Path

import numpy as np
import pytest
from pydrake.geometry import Box
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (
    AddMultibodyPlantSceneGraph,
    CoulombFriction,
    MultibodyPlant,
)
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

import reach_drake.systems.parsing as parsing_module
from reach_drake.resources import models_dir
from reach_drake.systems.panda import (
    ARM_JOINT_NAMES,
    Q_READY,
    TCP_FRAME_NAME,
    X_W_PANDA_BASE_DEFAULT,
    PandaController,
    PandaControllerConfig,
    _quintic_to_rest,
    add_panda,
    panda_shoulder_position,
)

# Franka Emika, Panda datasheet / FCI "Limits for Panda".
Q_MIN = [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]
Q_MAX = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]
DQ_MAX = [2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100]
DDQ_MAX = [15, 7.5, 10, 12.5, 15, 20, 20]
TAU_MAX = [87, 87, 87, 87, 12, 12, 12]

TIME_STEP = 0.004


@pytest.fixture
def network_unrestricted(monkeypatch):
    """Lets Drake build a PackageMap (see the module docstring)."""
    monkeypatch.delenv("DRAKE_ALLOW_NETWORK", raising=False)


def test_model_files_hold_no_remote_urls():
    for path in (models_dir() / "panda").glob("*.sdf"):
        text = path.read_text()
        assert "drake_models" not in text, path
        assert "http://" not in text.replace("http://drake.mit.edu", ""), path
        assert "https://" not in text, path


def test_add_panda_makes_parsers_without_remote_packages(monkeypatch, network_unrestricted):
    made = []

    def recording_parser(plant):
        made.append(Parser(plant))
        return made[-1]

    monkeypatch.setattr(parsing_module, "Parser", recording_parser)  # the one recipe
    add_panda(MultibodyPlant(time_step=0.0))
    assert len(made) == 1
    assert not made[0].package_map().Contains("drake_models")
    assert made[0].package_map().Contains("reach_drake_panda")


def test_model_parses_offline_with_published_limits(monkeypatch, network_unrestricted):
    plant = MultibodyPlant(time_step=TIME_STEP)
    parser = Parser(plant)
    monkeypatch.setenv("DRAKE_ALLOW_NETWORK", "none")
    panda = add_panda(plant, parser=parser)
    plant.Finalize()

    assert plant.num_positions(panda) == 7
    assert plant.num_actuated_dofs(panda) == 7
    for k, name in enumerate(ARM_JOINT_NAMES):
        joint = plant.GetJointByName(name, panda)
        assert joint.position_lower_limits()[0] == pytest.approx(Q_MIN[k])
        assert joint.position_upper_limits()[0] == pytest.approx(Q_MAX[k])
        assert joint.velocity_upper_limits()[0] == pytest.approx(DQ_MAX[k])
        assert joint.acceleration_upper_limits()[0] == pytest.approx(DDQ_MAX[k])
        actuator = plant.GetJointActuatorByName(name, panda)
        assert actuator.effort_limit() == pytest.approx(TAU_MAX[k])
    # The gripper: a hand with two fingers, and the target held at the tcp.
    for body in ("panda_hand", "panda_leftfinger", "panda_rightfinger"):
        assert plant.HasBodyNamed(body, panda)
    assert plant.HasModelInstanceNamed("panda_target")
    total_mass = sum(plant.get_body(i).default_mass() for i in plant.GetBodyIndices(panda))
    assert 17.0 < total_mass < 19.5  # Franka: arm about 17.8 kg incl. base, hand 0.73


def test_forward_kinematics_matches_published_geometry(network_unrestricted):
    plant = MultibodyPlant(time_step=0.0)
    panda = add_panda(plant)
    plant.Finalize()
    context = plant.CreateDefaultContext()
    np.testing.assert_allclose(plant.GetPositions(context, panda), Q_READY)
    plant.SetPositions(context, panda, np.zeros(7))
    X_WBase = X_W_PANDA_BASE_DEFAULT
    # At q = 0 the arm stands upright: shoulder 0.333, elbow 0.333 + 0.316 up and
    # 0.0825 forward, wrist 0.384 higher on the base axis, flange 0.088 forward and
    # 0.107 down, tcp 0.1034 further down (base frame).
    expected_in_base = {
        "panda_link2": [0.0, 0.0, 0.333],
        "panda_link4": [0.0825, 0.0, 0.649],
        "panda_link5": [0.0, 0.0, 1.033],
        "panda_link8": [0.088, 0.0, 0.926],
        TCP_FRAME_NAME: [0.088, 0.0, 0.8226],
    }
    for frame_name, p_BaseF in expected_in_base.items():
        p_WF = plant.GetFrameByName(frame_name, panda).CalcPoseInWorld(context).translation()
        np.testing.assert_allclose(p_WF, X_WBase @ np.array(p_BaseF), atol=1e-9)


def test_shoulder_position_matches_the_plant_at_any_posture_and_base(network_unrestricted):
    """panda_shoulder_position (used by scripts that filter pools without a plant) is
    panda_link2's origin for a moved, turned base and random arm postures."""
    from pydrake.math import RollPitchYaw

    base = (0.9, -0.45, 0.74)
    plant = MultibodyPlant(time_step=0.0)
    panda = add_panda(plant, X_WBase=RigidTransform(RollPitchYaw(0.0, 0.0, 2.0), list(base)))
    plant.Finalize()
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(3)
    for q in rng.uniform(Q_MIN, Q_MAX, size=(5, 7)):
        plant.SetPositions(context, panda, q)
        p = plant.GetFrameByName("panda_link2", panda).CalcPoseInWorld(context).translation()
        np.testing.assert_allclose(panda_shoulder_position(base), p, atol=1e-9)


def test_quintic_meets_its_boundary_conditions():
    rng = np.random.default_rng(0)
    q0, v0, a0, q1 = rng.normal(size=(4, 7))
    T = 1.7
    c = _quintic_to_rest(q0, v0, a0, q1, T)
    powers = T ** np.arange(6)
    np.testing.assert_allclose(c[0], q0)
    np.testing.assert_allclose(powers @ c, q1)
    np.testing.assert_allclose(np.arange(1, 6) * powers[:5] @ c[1:], 0, atol=1e-12)
    np.testing.assert_allclose(
        (np.arange(2, 6) * np.arange(1, 5)) * powers[:4] @ c[2:], 0, atol=1e-12
    )
    np.testing.assert_allclose(c[1], v0)
    np.testing.assert_allclose(2 * c[2], a0)


def test_config_rejects_bad_values_by_name():
    with pytest.raises(ValueError, match="speed_fraction"):
        PandaControllerConfig(speed_fraction=1.5).validate()
    with pytest.raises(ValueError, match="kp"):
        PandaControllerConfig(kp=-1.0).validate()
    with pytest.raises(ValueError, match="person_axis_xy"):
        PandaControllerConfig(person_axis_xy=[0.0]).validate()
    with pytest.raises(ValueError, match=r"keep_out_boxes\[0\] must be .* got \[0, 0, 1, 1, 1, 0\]"):
        PandaControllerConfig(keep_out_boxes=[[0, 0, 1, 1, 1, 0]]).validate()
    with pytest.raises(ValueError, match="cartesian_steps"):
        PandaControllerConfig(cartesian_steps=-1).validate()


def test_ik_and_paths_keep_out_of_boxes(network_unrestricted):
    """A keep-out box over the target: no solution puts the hand in it; a box the
    straight path crosses makes the planner refuse, or route around (never through)."""
    target = np.array([0.55, -0.20, 0.90])
    free = PandaController(config=PandaControllerConfig(approach_tilt=np.pi / 2)).planner
    q = free.solve_ik(target)
    assert q is not None
    free._plant.SetPositions(free._context, q)
    p_hand = free._plant.GetFrameByName("panda_hand").CalcPoseInWorld(free._context).translation()
    box = [*(p_hand - 0.05), *(p_hand + 0.05)]  # around where the free solution has its hand
    boxed = PandaController(config=PandaControllerConfig(approach_tilt=np.pi / 2, keep_out_boxes=[box])).planner
    q_boxed = boxed.solve_ik(target)
    assert q_boxed is None or boxed._outside_boxes(q_boxed)
    assert not boxed._outside_boxes(q)  # the free solution is rejected


def _build_scene():
    """Panda on a table (a box at the scene's table pose), controller, command."""
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, time_step=TIME_STEP)
    panda = add_panda(plant)
    plant.RegisterCollisionGeometry(
        plant.world_body(), RigidTransform([0.75, -0.15, 0.70]), Box(0.9, 1.2, 0.04),
        "table_top", CoulombFriction(0.5, 0.5),
    )  # fmt: skip
    plant.Finalize()
    controller = PandaController.AddToBuilder(builder, plant=plant, panda_instance=panda)
    command = builder.AddSystem(ConstantVectorSource(np.zeros(4)))
    builder.Connect(command.get_output_port(), controller.command_input)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    return simulator, plant, controller, command


def _status(controller, context):
    c = controller.GetMyContextFromRoot(context)
    return tuple(
        float(port.Eval(c)[0])
        for port in (
            controller.presenting_output,
            controller.ik_success_output,
            controller.command_id_output,
        )
    )


def test_controller_presents_reachable_target_and_reports_unreachable(network_unrestricted):
    simulator, plant, controller, command = _build_scene()
    context = simulator.get_mutable_context()
    plant_context = plant.GetMyContextFromRoot(context)
    command_context = command.GetMyMutableContextFromRoot(context)
    tcp = plant.GetFrameByName(TCP_FRAME_NAME)

    assert _status(controller, context) == (0.0, 0.0, 0.0)  # no command yet

    p_WTarget = np.array([0.40, -0.20, 1.05])  # in front of the person's shoulder
    command.get_mutable_source_value(command_context).SetFromVector([*p_WTarget, 1])
    t0 = context.get_time()
    presented_at = None
    while context.get_time() < t0 + 5.0 and presented_at is None:
        simulator.AdvanceTo(context.get_time() + 0.1)
        if _status(controller, context)[0] == 1.0:
            presented_at = context.get_time() - t0
    assert presented_at is not None, "the target was not presented within 5 s"
    p_WTcp = tcp.CalcPoseInWorld(plant_context).translation()
    assert np.linalg.norm(p_WTcp - p_WTarget) < 0.01
    assert _status(controller, context) == (1.0, 1.0, 1.0)

    # 3 m away: IK fails, reported as such, and the robot keeps its posture.
    q_before = plant.GetPositions(plant_context).copy()
    command.get_mutable_source_value(command_context).SetFromVector([3.0, 0.0, 1.0, 2])
    simulator.AdvanceTo(context.get_time() + 1.0)
    assert _status(controller, context) == (0.0, 0.0, 2.0)
    np.testing.assert_allclose(plant.GetPositions(plant_context), q_before, atol=1e-3)


def test_controller_rejects_non_finite_command(network_unrestricted):
    simulator, _, controller, command = _build_scene()
    context = simulator.get_mutable_context()
    command.get_mutable_source_value(command.GetMyMutableContextFromRoot(context)).SetFromVector(
        [np.nan, 0.0, 1.0, 1]
    )
    with pytest.raises(ValueError, match="non-finite"):
        simulator.AdvanceTo(0.1)
