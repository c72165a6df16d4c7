"""The sandwich study's Diagram: calibration then the four-item task, in one Diagram.

Reuses :mod:`reach_drake.scenario` (participant, pool, belief, sensor, Panda and
calibration coordinator) and adds, in the same fixed order as its build:

    plant (SAP "lagged": the grasp welds need it) + human, table, Panda, items (each
    with an inactive hand-item weld) -> Finalize -> collision filters -> participant ->
    PoseSensor -> BeliefSystem, QueryPlanner -> PandaController (gripper pointing down:
    approach_tilt = pi/2, so a welded item hangs upright) -> StudyCoordinator
    (calibration) -> AssistancePlanner -> TaskCoordinator -> Meshcat (optional) -> Build

:func:`run_participant` runs it: the simulator advances in steps of the task
coordinator's period and, between steps, :func:`sync_scene` applies what the
coordinator's ``scene`` output asks of the plant Context (switch a weld, put a
retrieved item on the plate, set the table again).
"""

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role
from .systems.parsing import make_parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from . import scenario as sc
from .systems.assistance_planner import AssistancePlanner
from .systems.human import add_human_arm, add_table, hand_positions_np
from .systems.items import ITEM_HALF_HEIGHT, ITEM_NAMES, PLATE_XY, add_items, filter_item_collisions
from .systems.panda import PandaControllerConfig, add_panda
from .systems.task_coordinator import TaskConfig, TaskCoordinator

DEFAULT_SANDWICH_FILE = sc.DIAGRAMS_DIR / "sandwich.yaml"  # the installed diagrams/


def _sandwich_plant_config() -> MultibodyPlantConfig:
    # SAP: the hand-item weld constraints exist only for SAP ("lagged").
    return MultibodyPlantConfig(time_step=0.004, discrete_contact_approximation="lagged")


def _sandwich_panda() -> PandaControllerConfig:
    # Gripper straight down (items hang upright from the weld); a held item (up to
    # 0.25 kg, not in the controller's model) makes the tcp sag ~1.5 cm: arrival within 3 cm.
    return PandaControllerConfig(approach_tilt=float(np.pi / 2), arrival_tolerance=0.03)


@dataclass
class SandwichScenario(sc.Scenario):
    """A sandwich-study participant session: calibration (the Scenario's fields) then
    the task (``task``)."""

    # The task phase (TaskCoordinator).
    task: TaskConfig = field(default_factory=TaskConfig)


def default_sandwich_scenario() -> SandwichScenario:
    # the sandwich study's numbers (README) were measured without the belief's lapse rate,
    # for every participant (lapse_real null: a real one follows belief.lapse too)
    return SandwichScenario(plant_config=_sandwich_plant_config(), panda=_sandwich_panda(),
                            belief=sc.BeliefSettings(lapse=0.0, lapse_real=None))


def load_sandwich_scenario(filename: Path | str | None = None) -> SandwichScenario:
    """Read ``filename`` (default: the installed diagrams/sandwich.yaml) over the sandwich
    defaults with :func:`reach_drake.scenario.load_scenario` (the one loader: errors are
    one-line ``ScenarioError``s naming the file and key; relative paths are relative to
    the file's folder), then check the task settings and that the plant uses SAP."""
    filename = Path(filename) if filename is not None else DEFAULT_SANDWICH_FILE
    where = str(filename)
    scenario = sc.load_scenario(filename=filename, defaults=default_sandwich_scenario())
    try:
        scenario.task.validate()
    except ValueError as e:
        raise sc.ScenarioError(f"{where}: {e}") from None
    if scenario.plant_config.discrete_contact_approximation not in ("lagged", "similar", "sap"):
        raise sc.ScenarioError(
            f"{where}: plant_config.discrete_contact_approximation must be a SAP "
            "approximation (lagged, similar or sap): the grasp welds need it; got "
            f"{scenario.plant_config.discrete_contact_approximation!r}")
    return scenario


class _PlantPositions(LeafSystem):
    """Adapter: item centres (3 K,) and the tcp position (3,) from the plant's body poses.

    .. pydrake_system::

        name: _PlantPositions
        input_ports:
        - body_poses
        output_ports:
        - item_positions
        - tcp_position

    ``body_poses`` is the plant's body-poses output (exercised by every sandwich run).
    """

    def __init__(self, plant, item_bodies, tcp_frame):
        super().__init__()
        self._indices = [b.index() for b in item_bodies]
        self._tcp_body = tcp_frame.body().index()
        self._X_BT = tcp_frame.GetFixedPoseInBodyFrame()

        self.poses_input = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate())
        self.items_output = self.DeclareVectorOutputPort("item_positions", 3 * len(self._indices), self._items)
        self.tcp_output = self.DeclareVectorOutputPort("tcp_position", 3, self._tcp)

    def _items(self, context, output):
        poses = self.poses_input.Eval(context)
        output.SetFromVector(np.concatenate([poses[int(i)].translation() for i in self._indices]))

    def _tcp(self, context, output):
        poses = self.poses_input.Eval(context)
        output.SetFromVector((poses[int(self._tcp_body)] @ self._X_BT).translation())


@dataclass
class SandwichDiagram:
    diagram: Any
    plant: Any
    scene_graph: Any
    human: Any
    panda: Any
    items: Any
    profile: Any
    participant: dict
    belief: Any
    calibration: Any
    assistance: Any
    task: Any
    panda_controller: Any
    pool: Any
    model: Any
    meshcat: Any = None
    meshcat_visualizer: Any = None


def build_sandwich_diagram(scenario: "SandwichScenario", *, conditions: list, policies: list,
                           decide_factory: Callable, model=None, meshcat=None,
                           item_names=ITEM_NAMES) -> SandwichDiagram:
    """The Diagram of one participant's session (module docstring).

    Args:
        conditions: policy indices (into ``policies``) in this participant's order.
        decide_factory: ``decide_factory(model, profile, pool) -> decide`` builds the
            AssistancePlanner's pure decision function.
    """
    scenario.validate()
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    parser = make_parser(plant)
    human = add_human_arm(plant, parser=parser)
    add_table(plant, parser=parser)
    panda = add_panda(plant, parser=parser, X_WBase=scenario.panda.base_pose())
    hand = plant.GetBodyByName("panda_hand", panda)
    tcp = plant.GetFrameByName("tcp", panda)
    items = add_items(plant, parser=parser, hand_body=hand, X_HandTcp=tcp.GetFixedPoseInBodyFrame(),
                      names=tuple(item_names))
    plant.Finalize()
    target_instance = plant.GetModelInstanceByName("panda_target")
    sc.exclude_person_robot_contact(plant, scene_graph, human, panda)
    filter_item_collisions(plant, scene_graph, items, others=[panda, target_instance, human])

    profile, about, parts, sensor = sc.add_participant_and_sensor(
        builder, plant=plant, human=human, scenario=scenario)

    # The calibration session (its Panda command and human target go through the task).
    cal = sc.add_calibration(builder, scenario=scenario, plant=plant, panda=panda, profile=profile,
                             about=about, sensor=sensor, model=model)
    belief, calibration, panda_controller = cal.belief, cal.coordinator, cal.panda_controller
    model, pool = cal.model, cal.pool

    # Assistance and the task.
    decide = decide_factory(model, profile, pool)
    assistance = builder.AddNamedSystem("assistance_planner", AssistancePlanner(
        num_members=pool.F.shape[0], policies=policies, decide=decide,
        period=scenario.task.period, offset=0.5 * scenario.task.period))
    builder.Connect(belief.posterior_output, assistance.posterior_input)
    home = panda_controller.control_plant.GetFrameByName("tcp").CalcPoseInWorld(
        panda_controller.control_plant.CreateDefaultContext()).translation()
    from .body import choose_posture

    def person_chooses(goal):
        return choose_posture(profile, goal, q_from=profile.band.rest).q

    def fk(q):
        return hand_positions_np(np.asarray(q, dtype=float)[None], body=profile.body)[0]

    task = builder.AddNamedSystem("task_coordinator", TaskCoordinator(
        config=scenario.task, conditions=conditions, item_names=items.names,
        item_half_heights=[ITEM_HALF_HEIGHT[n] for n in items.names], rest=profile.band.rest,
        home_p_W=home, choose_posture=person_chooses, hand_position=fk,
        strength_upper=profile.strength.upper, strength_lower=profile.strength.lower))
    positions = builder.AddNamedSystem("plant_positions", _PlantPositions(plant, items.bodies, tcp))
    builder.Connect(plant.get_body_poses_output_port(), positions.poses_input)
    for src, dst in (
        (calibration.done_output, task.calibration_done_input),
        (calibration.panda_command_output, task.calibration_panda_command_input),
        (calibration.human_target_output, task.calibration_human_target_input),
        (sensor.measured_q_output, task.measured_q_input),
        (panda_controller.presenting_output, task.presenting_input),
        (panda_controller.ik_success_output, task.ik_success_input),
        (panda_controller.command_id_output, task.command_id_input),
        (assistance.placement_output, task.placement_input),
        (positions.items_output, task.item_positions_input),
        (positions.tcp_output, task.tcp_position_input),
        (parts.controller.actuation_output, task.human_actuation_input),
        (task.panda_command_output, panda_controller.command_input),
        (task.human_target_output, parts.controller.target_input),
        (task.placement_request_output, assistance.placement_request_input),
    ):
        builder.Connect(src, dst)

    meshcat_visualizer = None
    if meshcat is not None:
        meshcat_visualizer = MeshcatVisualizer.AddToBuilder(
            builder, scene_graph, meshcat,
            MeshcatVisualizerParams(publish_period=scenario.visualization.publish_period,
                                    role=Role.kIllustration, prefix="illustration"))
    diagram = builder.Build()
    diagram.set_name("sandwich")
    return SandwichDiagram(diagram=diagram, plant=plant, scene_graph=scene_graph, human=human,
                           panda=panda, items=items, profile=profile, participant=about,
                           belief=belief, calibration=calibration, assistance=assistance,
                           task=task, panda_controller=panda_controller, pool=pool, model=model,
                           meshcat=meshcat, meshcat_visualizer=meshcat_visualizer)


def sync_scene(built: SandwichDiagram, root_context, applied: dict) -> None:
    """Apply the task coordinator's ``scene`` request to the plant Context (module
    docstring). ``applied`` remembers what was applied (start with ``{}``)."""
    plant, items = built.plant, built.items
    scene = built.task.scene(built.task.GetMyContextFromRoot(root_context))
    held, resets, retrieved = int(scene[0]), int(scene[1]), scene[2:]
    plant_context = plant.GetMyMutableContextFromRoot(root_context)
    if applied.get("resets", 0) != resets:
        items.reset(plant, plant_context)
        applied["resets"] = resets
        applied["retrieved"] = np.zeros_like(retrieved)
    done = applied.setdefault("retrieved", np.zeros_like(retrieved))
    for k in np.flatnonzero((retrieved == 1) & (done == 0)):
        if held == k:
            continue
        items.place(plant, plant_context, int(k), PLATE_XY[items.names[k]])
        done[k] = 1
    if applied.get("held", None) != held:
        items.set_grasp(plant, plant_context, None if held < 0 else held)
        applied["held"] = held


def make_simulator(built: SandwichDiagram, *, scenario: SandwichScenario) -> Simulator:
    simulator = Simulator(built.diagram)
    ApplySimulatorConfig(scenario.simulator_config, simulator)
    context = simulator.get_mutable_context()
    plant_context = built.plant.GetMyMutableContextFromRoot(context)
    built.plant.SetPositions(plant_context, built.human, built.profile.band.rest)
    built.items.set_grasp(built.plant, plant_context, None)
    return simulator


def run_participant(built: SandwichDiagram, simulator: Simulator, *, max_time: float,
                    on_step: Callable | None = None) -> dict:
    """Advance until the task is done (or ``max_time`` simulated seconds); returns the
    calibration trials, the task records and timing."""
    import time

    context = simulator.get_mutable_context()
    period = built.task.config.period
    applied: dict = {"held": -1}
    simulator.Initialize()
    wall = time.perf_counter()
    task_context = built.task.GetMyContextFromRoot(context)
    while not built.task.done(task_context):
        t = context.get_time()
        if t > max_time:
            raise RuntimeError(f"the session did not finish within {max_time:g} simulated seconds "
                               f"(phase {built.task.phase(task_context)!r})")
        simulator.AdvanceTo(t + period)
        sync_scene(built, context, applied)
        if on_step is not None:
            on_step(context)
    cal_context = built.calibration.GetMyContextFromRoot(context)
    return {"calibration_trials": built.calibration.trials(cal_context),
            "records": built.task.records(task_context),
            "weights": built.belief.weights(built.belief.GetMyContextFromRoot(context)),
            "sim_time": context.get_time(), "wall_time": time.perf_counter() - wall}
