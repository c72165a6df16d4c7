"""``reach-drake study arat``: ARAT-style adaptation to a person whose reach contracts (Fig. 6e analog).

A shelf (``models/shelf.sdf``, 0.37 m above the table as in the Action Research Arm
Test) and the table carry candidate cube positions (:func:`candidate_goals`: a grid on
both surfaces). The simulated person (generated test user 1 at strength 0.7) sits at the
table in a Drake Diagram (plant with the arm, table, shelf and a free 5 cm cube;
ResistanceBand with a tension input; HumanMotorController; PoseSensor). The band
tension follows a schedule that rises during the session (``--quick``: 1.0 then 4.0;
default: 1.0, 3.0, 4.5); the true envelope contracts with it (``truth_volume`` in the
results: the static ground truth on the 8^4 grid at each trial's tension, and the
attempts themselves).

Session: ``calibration`` active queries at the first tension (uniform prior), then per
trial: the cube is put at the estimated boundary -- the predicted-reachable candidate
(assistance.predicted_reachable on the posterior mean) farthest from the shoulder -- and
the person, choosing a posture within their TRUE capability at the current tension
(body.choose_posture), tries to take it; success is judged from the PoseSensor (FK of the
mean measured posture within 5 cm of the hand goal). The outcome updates the belief at
the configuration the estimate predicted for that spot. On a failure the robot asks
``queries_on_failure`` active queries (the person attempts each query posture; judged
within 3 deg as calibration trials), updates, and repositions the cube to the
predicted-reachable candidate nearest to the failed spot, which the person tries at once.
The robot's placement of the cube is not simulated here (the cube is set at the chosen
spot; the Panda's pick-and-place is the sandwich study's).

Methods, on the same schedule, participant, sensor seed and query rules: ``plain``
(BeliefConfig.forgetting = 1, evidence accumulates) and ``adaptive`` (forgetting 0.8:
stabilised forgetting, belief.py; old evidence weighs 0.8^t).

``OUT/results.json``: ``{"schedule": [tension per trial], "truth_volume": [...],
"methods": {NAME: {"trials": [...], "volume": [...], "iou": [...], "failures": int,
"time_to_readapt_s": float}}}``: ``volume`` is the estimated envelope's share of the 8^4
grid (posterior predictive >= 0.5) after each trial, ``iou`` its IoU with the truth at
that trial's tension, ``failures`` the failed cube attempts after the first tension rise,
``time_to_readapt_s`` the simulated seconds from each tension rise to the next
successful cube retrieval, summed over the rises (None if one never recovers).
``OUT/arat.png``: estimated volumes of both methods beside the true one, and IoU.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

SHELF_P_W = np.array([0.55, -0.25, 0.72])
SHELF_TOP_Z = 0.72 + 0.37
CUBE_HALF = 0.025
HAND_ABOVE = 0.03
REACH_TOLERANCE = 0.05
QUERY_TOLERANCE_DEG = 3.0
PARTICIPANT = {"index": 1, "strength_scale": 0.7}
METHODS = {"plain": 1.0, "adaptive": 0.8}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--quick", action="store_true", help="a short session (7 trials, one tension rise)")
    p.add_argument("--record", type=Path, default=None, metavar="FILE.html",
                   help="record the adaptive method's session in Meshcat as one HTML file")
    p.add_argument("--seed", type=int, default=0, help="sensor noise seed")
    p.add_argument("--no-progress", action="store_true", help="(accepted for symmetry; prints per trial)")


def schedule(quick: bool) -> list[float]:
    if quick:
        return [1.0] * 3 + [4.0] * 4
    return [1.0] * 6 + [3.0] * 6 + [4.5] * 6


def candidate_goals() -> np.ndarray:
    """Hand goals (C, 3) of the cube spots: a 4 x 5 grid on the shelf and on the table."""
    xs = np.array([0.42, 0.50, 0.58, 0.66])
    ys = np.array([-0.55, -0.42, -0.29, -0.16, -0.03])
    out = []
    for z in (SHELF_TOP_Z, 0.72):
        for x in xs:
            for y in ys:
                out.append([x, y, z + 2 * CUBE_HALF + HAND_ABOVE])
    return np.array(out)


class ArmRig:
    """The person at the table as a Drake Diagram, driven trial by trial."""

    def __init__(self, profile, *, seed: int, meshcat=None):
        from pydrake.geometry import CollisionFilterDeclaration, MeshcatVisualizer, MeshcatVisualizerParams, Role
        from pydrake.math import RigidTransform
        from ..systems.parsing import make_parser
        from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
        from pydrake.systems.analysis import Simulator
        from pydrake.systems.framework import DiagramBuilder
        from pydrake.systems.primitives import ConstantVectorSource

        from ..systems.human import PACKAGE_NAME, add_human_arm, add_participant, add_table, register_models
        from ..systems.sensors import PoseSensor

        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlant(
            MultibodyPlantConfig(time_step=0.004, discrete_contact_approximation="lagged"), builder)
        parser = make_parser(plant)
        register_models(parser)
        human = add_human_arm(plant, parser=parser)
        add_table(plant, parser=parser)
        (shelf,) = parser.AddModelsFromUrl(f"package://{PACKAGE_NAME}/shelf.sdf")
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("shelf", shelf), RigidTransform(SHELF_P_W))
        (cube,) = parser.AddModelsFromUrl(f"package://{PACKAGE_NAME}/cube.sdf")
        plant.Finalize()
        self.cube_body = plant.GetBodyByName("cube", cube)
        scene_graph.collision_filter_manager().Apply(CollisionFilterDeclaration().ExcludeBetween(
            plant.CollectRegisteredGeometries([plant.get_body(b) for b in plant.GetBodyIndices(human)]),
            plant.CollectRegisteredGeometries([self.cube_body])))
        parts = add_participant(builder, plant=plant, instance=human, profile=profile)
        self.tension = builder.AddSystem(ConstantVectorSource([profile.band.tension]))
        builder.Connect(self.tension.get_output_port(), parts.band.tension_input)
        self.target = builder.AddSystem(ConstantVectorSource(profile.band.rest.copy()))
        builder.Connect(self.target.get_output_port(), parts.controller.target_input)
        self.sensor = builder.AddSystem(PoseSensor(period=1 / 30, noise_std_deg=2.5, latency=0.1, seed=seed))
        builder.Connect(plant.get_state_output_port(human), self.sensor.state_input)
        self.visualizer = None
        if meshcat is not None:
            self.visualizer = MeshcatVisualizer.AddToBuilder(
                builder, scene_graph, meshcat,
                MeshcatVisualizerParams(publish_period=0.1, role=Role.kIllustration, prefix="illustration"))
        self.diagram = builder.Build()
        self.plant, self.profile = plant, profile
        self.simulator = Simulator(self.diagram)
        self.context = self.simulator.get_mutable_context()
        self.plant_context = plant.GetMyMutableContextFromRoot(self.context)
        plant.SetPositions(self.plant_context, human, profile.band.rest)
        self.place_cube(candidate_goals()[0])
        if self.visualizer is not None:
            self.visualizer.StartRecording(set_transforms_while_recording=False)
        self.simulator.Initialize()

    def _src(self, system):
        return system.get_mutable_source_value(system.GetMyMutableContextFromRoot(self.context))

    def set_tension(self, value: float) -> None:
        self._src(self.tension).set_value([float(value)])

    def place_cube(self, goal) -> None:
        from pydrake.math import RigidTransform

        p = np.asarray(goal, dtype=float) - [0.0, 0.0, CUBE_HALF + HAND_ABOVE]
        self.plant.SetFreeBodyPose(self.plant_context, self.cube_body, RigidTransform(p))

    @property
    def time(self) -> float:
        return self.context.get_time()

    def attempt(self, q_target, *, hold: float = 0.4, settle: float = 0.6, rest_time: float = 1.2,
                peak_speed: float = 3.0, min_duration: float = 0.4) -> np.ndarray:
        """Back to rest, then reach for q_target; returns the mean measured posture of the
        last ``hold`` seconds of the planned reach duration (the motor controller's
        minimum-jerk timing, max(min_duration, 1.875 max|dq| / peak_speed)) plus
        ``settle`` -- the calibration coordinator's judging rule."""
        rest = self.profile.band.rest
        self._src(self.target).set_value(rest.copy())
        self.simulator.AdvanceTo(self.time + rest_time)
        q_target = np.asarray(q_target, dtype=float)
        self._src(self.target).set_value(q_target)
        duration = max(min_duration, 1.875 * float(np.max(np.abs(q_target - rest))) / peak_speed)
        samples = []
        sensor_context = self.sensor.GetMyContextFromRoot(self.context)
        end = self.time + max(duration + settle, hold)
        while self.time < end - 1e-9:
            self.simulator.AdvanceTo(min(end, self.time + 0.04))
            if self.time > end - hold - 1e-9:
                samples.append(self.sensor.measured_q_output.Eval(sensor_context).copy())
        return np.mean(samples, axis=0)

    def recording_html(self, meshcat) -> str:
        self.visualizer.StopRecording()
        self.visualizer.PublishRecording()
        return meshcat.StaticHtml()


def run_method(name: str, forgetting: float, *, quick: bool, seed: int, model, pool_parts, meshcat=None,
               log=print) -> dict:
    from ..assistance import PosteriorField, predicted_reachable
    from ..belief import Belief, BeliefConfig
    from ..body import P_WSHOULDER, choose_posture, hand_positions_np, reachable_ground_truth
    from ..scenario import ParticipantConfig, make_participant

    pool, params = pool_parts
    profile, _ = make_participant(ParticipantConfig(source="population", **PARTICIPANT))
    rig = ArmRig(profile, seed=seed, meshcat=meshcat)
    belief = Belief(pool, BeliefConfig(forgetting=forgetting, method="dense"))
    tol = np.deg2rad(QUERY_TOLERANCE_DEG)
    goals = candidate_goals()
    sched = schedule(quick)
    body = profile.body

    def query(kind):
        _, q = belief.next_query()
        measured = rig.attempt(q)
        y = int(np.max(np.abs(measured - q)) <= tol)
        belief.update(q, y)
        return {"kind": kind, "q": q.tolist(), "y": y, "t": rig.time}

    def estimate():
        return PosteriorField.from_weights(params, belief.weights, max_members=500)

    def boundary_goal(est, near=None):
        ok, best_q, score = predicted_reachable(goals, est, body=body)
        if not ok.any():
            return None, None
        idx = np.flatnonzero(ok)
        if near is None:
            k = idx[np.argmax(np.linalg.norm(goals[idx] - P_WSHOULDER, axis=1))]
        else:
            k = idx[np.argmin(np.linalg.norm(goals[idx] - near, axis=1))]
        return int(k), best_q[k]

    def cube_attempt(k, q_pred, tension, trial):
        rig.place_cube(goals[k])
        choice = choose_posture(profile, goals[k], q_from=profile.band.rest, tension=tension)
        measured = rig.attempt(choice.q)
        hand = hand_positions_np(measured[None], body=body)[0]
        error = float(np.linalg.norm(hand - goals[k]))
        y = int(error <= REACH_TOLERANCE)
        belief.update(np.asarray(q_pred, dtype=float), y)
        return {"kind": "cube", "trial": trial, "spot": k, "goal": goals[k].tolist(), "y": y,
                "hand_error_m": error, "truly_reachable": bool(choice.reachable), "t": rig.time}

    events = [query("calibration") for _ in range(4 if quick else 10)]
    truth_grid = pool.configs
    trials, volume, iou, truth_volume = [], [], [], []
    failures = 0
    rises = [i for i in range(1, len(sched)) if sched[i] > sched[i - 1]]
    rise_time, readapt, pending = {}, [], None
    for i, tension in enumerate(sched):
        rig.set_tension(tension)
        if i in rises:
            rise_time[i] = rig.time
            pending = i
        k, q_pred = boundary_goal(estimate())
        record = {"trial": i, "tension": tension, "attempts": []}
        if k is None:
            record["note"] = "no candidate predicted reachable"
        else:
            a = cube_attempt(k, q_pred, tension, i)
            record["attempts"].append(a)
            if not a["y"]:
                if i >= (rises[0] if rises else len(sched)):
                    failures += 1
                record["queries"] = [query("on_failure") for _ in range(3)]
                k2, q2 = boundary_goal(estimate(), near=goals[k])
                if k2 is not None:
                    a2 = cube_attempt(k2, q2, tension, i)
                    record["attempts"].append(a2)
                    if not a2["y"] and i >= (rises[0] if rises else len(sched)):
                        failures += 1
            if pending is not None and any(x["y"] for x in record["attempts"]):
                readapt.append(record["attempts"][-1]["t"] - rise_time[pending])
                pending = None
        truth = reachable_ground_truth(profile, truth_grid, tension=tension)
        est = belief.predictive() >= 0.5
        inter, union = np.sum(truth & est), np.sum(truth | est)
        volume.append(float(est.mean()))
        truth_volume.append(float(truth.mean()))
        iou.append(float(inter / union) if union else 1.0)
        record.update(volume=volume[-1], truth_volume=truth_volume[-1], iou=iou[-1])
        trials.append(record)
        log(f"{name} trial {i} tension {tension}: "
            + ", ".join(f"spot {x['spot']} {'ok' if x['y'] else 'FAIL'}" for x in record["attempts"])
            + f" | volume {volume[-1]:.3f} (true {truth_volume[-1]:.3f}) IoU {iou[-1]:.3f}")
    html = rig.recording_html(meshcat) if meshcat is not None else None
    complete = len(readapt) == len(rises)
    return {"trials": trials, "volume": volume, "iou": iou, "failures": failures,
            "time_to_readapt_s": float(sum(readapt)) if complete else None,
            "truth_volume": truth_volume, "calibration": events, "forgetting": forgetting,
            "sim_time_s": rig.time, "_html": html}


def run(args) -> int:
    from ..results import UserError

    try:
        return _run(args)
    except UserError as e:
        print(f"reach-drake study arat: error: {e}", file=sys.stderr)
        return 2


def _run(args) -> int:
    from ..latent import load_model
    from ..results import ResultsRun, atomic_write_text, check_writable_file
    from ..scenario import PoolConfig, make_pool

    if args.record is not None:
        check_writable_file(args.record, option="--record")
    start = time.perf_counter()
    config = {"quick": bool(args.quick), "seed": args.seed, "methods": METHODS, "participant": PARTICIPANT}
    run_ = ResultsRun(args.out, command="study arat", config=config, resume="auto")
    model = load_model(None)
    pool, _ = make_pool(model, config=PoolConfig(grid_n=8, presentable_only=False), p_WShoulder=np.zeros(3))
    params = model.decode()
    meshcat = None
    results = {"schedule": schedule(args.quick), "methods": {}}
    for name, forgetting in METHODS.items():
        if run_.done(name):
            results["methods"][name] = run_.get(name)
            continue
        if args.record is not None and name == "adaptive":
            from ..systems.visualization import start_meshcat

            meshcat = start_meshcat()
        out = run_method(name, forgetting, quick=args.quick, seed=args.seed, model=model,
                         pool_parts=(pool, params), meshcat=meshcat if name == "adaptive" else None,
                         log=lambda s: print(s, file=sys.stderr))
        html = out.pop("_html")
        if html is not None:
            atomic_write_text(args.record, html)
        run_.add(name, out)
        results["methods"][name] = out
        results["truth_volume"] = out["truth_volume"]
        run_.write(results, complete=False, total=len(METHODS))
    results["truth_volume"] = next(iter(results["methods"].values()))["truth_volume"]
    results["wall_time_s"] = time.perf_counter() - start
    run_.write(results, complete=True, total=len(METHODS))
    plot(run_.out / "arat.png", results)
    for name, m in results["methods"].items():
        print(f"{name}: failures {m['failures']}, time to re-adapt {m['time_to_readapt_s']} s, "
              f"final IoU {m['iou'][-1]:.3f}, final volume {m['volume'][-1]:.3f} "
              f"(true {results['truth_volume'][-1]:.3f})")
    return 0


def plot(path: Path, results: dict) -> None:
    import os

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    t = np.arange(len(results["schedule"]))
    a.plot(t, results["truth_volume"], "k-", lw=2, label="true envelope")
    for name, m in results["methods"].items():
        a.plot(t, m["volume"], "o-", label=f"{name} (failures {m['failures']})")
        b.plot(t, m["iou"], "o-", label=name)
    for ax in (a, b):
        for i in range(1, len(t)):
            if results["schedule"][i] != results["schedule"][i - 1]:
                ax.axvline(i - 0.5, color="grey", ls=":")
        ax.set_xlabel("trial (band tension rises at the dotted lines)")
    a.set_ylabel("envelope volume (share of the 8^4 grid)")
    b.set_ylabel("IoU with the true envelope")
    a.legend(fontsize=8)
    b.legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)
