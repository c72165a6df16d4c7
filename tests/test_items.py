"""Items as free bodies and the Panda's weld grasp: pick, place, rest at the plan."""

import numpy as np
import pytest
from pydrake.math import RollPitchYaw
from reach_drake.systems.parsing import make_parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from reach_drake.systems.human import DEFAULT_REST_POSTURE, TABLE_TOP_Z, add_human_arm, add_table
from reach_drake.systems.items import (
    ITEM_HALF_HEIGHT, ITEM_NAMES, ITEM_START_XY, add_items, filter_item_collisions,
    item_rest_position,
)
from reach_drake.systems.panda import PandaController, PandaControllerConfig, add_panda


def _scene():
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=0.004, discrete_contact_approximation="lagged"), builder)
    parser = make_parser(plant)
    human = add_human_arm(plant, parser=parser)
    add_table(plant, parser=parser)
    panda = add_panda(plant, parser=parser)
    hand = plant.GetBodyByName("panda_hand", panda)
    X_HandTcp = plant.GetFrameByName("tcp", panda).GetFixedPoseInBodyFrame()
    items = add_items(plant, parser=parser, hand_body=hand, X_HandTcp=X_HandTcp)
    plant.Finalize()
    filter_item_collisions(plant, scene_graph, items,
                           others=[panda, plant.GetModelInstanceByName("panda_target"), human])
    controller = PandaController.AddToBuilder(
        builder, plant=plant, panda_instance=panda,
        config=PandaControllerConfig(approach_tilt=np.pi / 2, arrival_tolerance=0.03))
    source = builder.AddSystem(ConstantVectorSource(np.zeros(4)))
    builder.Connect(source.get_output_port(), controller.command_input)
    builder.ExportInput(plant.get_actuation_input_port(human), "human_actuation")
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.get_input_port(0).FixValue(context, np.zeros(4))
    plant_context = plant.GetMyMutableContextFromRoot(context)
    plant.SetPositions(plant_context, human, DEFAULT_REST_POSTURE)
    items.set_grasp(plant, plant_context, None)
    return simulator, plant, plant_context, panda, controller, source, items


def test_items_rest_on_the_table_at_their_spots():
    simulator, plant, plant_context, _, _, _, items = _scene()
    simulator.Initialize()
    simulator.AdvanceTo(1.0)
    p = items.positions(plant, plant_context)
    for k, name in enumerate(ITEM_NAMES):
        expected = item_rest_position(name, ITEM_START_XY[name])
        assert np.linalg.norm(p[k] - expected) < 3e-3, (name, p[k], expected)
        assert p[k][2] - ITEM_HALF_HEIGHT[name] > TABLE_TOP_Z - 2e-3  # not sinking


def test_pick_and_place_moves_the_item_to_the_plan_and_it_stays():
    simulator, plant, plant_context, panda, controller, source, items = _scene()
    context = simulator.get_mutable_context()
    source_context = source.GetMyMutableContextFromRoot(context)
    controller_context = controller.GetMyContextFromRoot(context)
    simulator.Initialize()
    ids = iter(range(1, 100))

    def go(p_W):
        command_id = next(ids)
        source.get_mutable_source_value(source_context).set_value(np.r_[p_W, command_id])
        t0 = context.get_time()
        while context.get_time() - t0 < 10.0:
            simulator.AdvanceTo(context.get_time() + 0.04)
            if controller.command_id_output.Eval(controller_context)[0] != command_id:
                continue
            assert controller.ik_success_output.Eval(controller_context)[0] == 1, p_W
            if controller.presenting_output.Eval(controller_context)[0] == 1:
                return
        pytest.fail(f"the Panda did not arrive at {p_W}")

    k = items.index("mustard")
    start = items.positions(plant, plant_context)[k]
    plan = item_rest_position("mustard", (0.50, -0.28))
    others_before = np.delete(items.positions(plant, plant_context), k, axis=0)
    lift = np.array([0.0, 0.0, 0.15])
    go(start + lift)
    go(start)
    items.set_grasp(plant, plant_context, k)
    go(start + lift)
    moving = items.positions(plant, plant_context)[k]
    assert moving[2] > start[2] + 0.10  # really carried: the item left the table
    go(plan + lift)
    go(plan + [0.0, 0.0, 0.02])
    items.set_grasp(plant, plant_context, None)
    go(plan + lift)
    simulator.AdvanceTo(context.get_time() + 0.5)
    rest = items.positions(plant, plant_context)[k]
    assert np.linalg.norm(rest - plan) < 0.02, (rest, plan)  # at the plan (2 cm)
    rpy = RollPitchYaw(items.bodies[k].EvalPoseInWorld(plant_context).rotation()).vector()
    assert abs(rpy[0]) < 0.05 and abs(rpy[1]) < 0.05  # upright
    simulator.AdvanceTo(context.get_time() + 2.0)
    later = items.positions(plant, plant_context)[k]
    assert np.linalg.norm(later - rest) < 1e-3  # and stays there
    others_after = np.delete(items.positions(plant, plant_context), k, axis=0)
    assert np.max(np.abs(others_after - others_before)) < 3e-3  # nothing else disturbed


def test_box_shaped_objects_rest_flat_and_still_on_the_table_and_the_shelf():
    """Box items touch their support at small spheres (a grid on the bottom face): with the
    box itself as collision geometry, Drake's box-box point contact gave one contact
    point, so a resting box rocked and walked (cube 0.26 mm/s, bread and cheese tilted
    0.5-0.9 deg); with spheres at the corners only, a cube overhanging the shelf's edge
    tipped off it."""
    from pydrake.math import RigidTransform

    from reach_drake.systems.human import PACKAGE_NAME
    from reach_drake.systems.items import ITEM_URL

    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=0.004, discrete_contact_approximation="lagged"), builder)
    parser = make_parser(plant)
    add_table(plant, parser=parser)
    (shelf,) = parser.AddModelsFromUrl(f"package://{PACKAGE_NAME}/shelf.sdf")
    board_top = TABLE_TOP_Z + 0.37  # models/shelf.sdf, welded on the table top
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("shelf", shelf),
                     RigidTransform([0.55, -0.25, TABLE_TOP_Z]))
    spots = {"bread": (0.40, 0.10, TABLE_TOP_Z, 0.02), "cheese": (0.40, 0.30, TABLE_TOP_Z, 0.015),
             "cube": (0.40, -0.60, TABLE_TOP_Z, 0.025)}
    bodies = {}
    for name, (x, y, z, half) in spots.items():
        (inst,) = parser.AddModelsFromUrl(ITEM_URL.format(name=name))
        bodies[name] = plant.GetBodyByName(name, inst)
        plant.SetDefaultFloatingBaseBodyPose(bodies[name], RigidTransform([x, y, z + half]))
    parser.SetAutoRenaming(True)  # a second cube, on the shelf
    (inst,) = parser.AddModelsFromUrl(ITEM_URL.format(name="cube"))
    on_shelf = plant.GetBodyByName("cube", inst)
    plant.SetDefaultFloatingBaseBodyPose(on_shelf, RigidTransform([0.55, -0.25, board_top + 0.025]))
    bodies["cube on the shelf"] = on_shelf
    # a cube spot may be 1 cm from the board's front edge (arat.SUPPORT_MARGIN): 1.5 cm overhang
    (inst,) = parser.AddModelsFromUrl(ITEM_URL.format(name="cube"))
    at_edge = plant.GetBodyByName("cube", inst)
    plant.SetDefaultFloatingBaseBodyPose(at_edge, RigidTransform([0.40 + 0.01, -0.10, board_top + 0.025]))
    bodies["cube at the shelf's edge"] = at_edge
    plant.Finalize()
    simulator = Simulator(builder.Build())
    plant_context = plant.GetMyContextFromRoot(simulator.get_context())
    simulator.AdvanceTo(1.0)  # settle
    before = {k: b.EvalPoseInWorld(plant_context) for k, b in bodies.items()}
    simulator.AdvanceTo(6.0)
    for name, body in bodies.items():
        X = body.EvalPoseInWorld(plant_context)
        moved = np.linalg.norm(X.translation() - before[name].translation())
        tilt = np.degrees(np.arccos(np.clip(X.rotation().matrix()[2, 2], -1.0, 1.0)))
        assert moved < 2e-5, (name, moved)  # < 0.02 mm in 5 s (the box contact: 1.3 mm for the cube)
        assert tilt < 0.05, (name, tilt)
