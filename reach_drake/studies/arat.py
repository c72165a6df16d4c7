"""``reach-drake study arat``: ARAT-style adaptation to a person whose reach contracts (Fig. 6e analog).

Scene and schedule come from ``diagrams/arat.yaml`` (:class:`AratScenario`, loaded with
the project's one loader :func:`reach_drake.scenario.load_scenario`; ``--scenario FILE``
for another). Per participant one Drake Diagram (:func:`build_arat_diagram`): plant with
the arm, table, the shelf (``models/shelf.sdf``, 0.37 m above the table as in the Action
Research Arm Test), a free 5 cm cube and the Panda that moves it; ResistanceBand with a
tension input; HumanMotorController; PoseSensor; BeliefSystem and QueryPlanner (the
belief lives in the Diagram's Context; the study loop writes observations and query
requests to source ports, as the calibration coordinator does, and reads the posterior
back); PandaController with a command source the study loop writes.

The robot (issue 12, item 5): the sandwich study's parts, reused. ``add_panda`` at the
scenario's ``panda.base_xyz`` / ``base_yaw`` (default (1.10, -0.20) on the table top,
yaw pi: the far side of the table facing the person, the calibration's and sandwich's
base; it stands beyond the shelf, so every shelf spot is 0.42-0.68 m in front of it and
above its shoulder, where a top-down grasp is easy, and the board never lies between
the robot and a shelf spot). The cube is an ``add_items`` item: one hand-cube SAP weld,
switched in the plant Context, on only when the tcp is within ``robot.grasp_tolerance``
of the cube's centre. The ``PandaController`` (IK with clearance from the person's
cylinder and the table, quintic plans, computed torque) gets the shelf's board and posts
as keep-out boxes (robot points 7 cm outside them, finger tips 1 cm; the carried cube's
centre 2 cm outside them, above the table and outside the person's cylinder) and
straight-line tcp descents where the straight joint-space path would cut a board edge.
A move (:meth:`Session.move_cube`), as the sandwich's TaskCoordinator sequences it: the
person is sent to rest; tcp above the cube (``approach_height``, at least
``transit_z``: above the shelf spots' approach, so a carried cube passes over the
board), down to its centre, weld on, up, over to above the spot, down until the cube's
bottom is ``release_height`` above its support, weld off, ``release_settle``, up, and
to the park (``robot.park_xyz``, clear of the person, where the robot also starts);
only then does the person reach. The cube's resting position is then read from the
plant (and 0.2 s later, for stillness). Each move is recorded in its trial
(``moves``: start, plan, rest, ``error_m``, ``robot_time_s``, ``success``, ``error``);
a failed one (no IK or clear path, grasp out of tolerance, no arrival, cube more than
``robot.placement_tolerance`` = 2 cm from the plan or still moving) puts a held cube back
down where it was, is recorded with its error, and the study loop then sets the cube at
the plan, recorded as ``fallback`` (so the trial's spot and truths stay as planned). The
session's first spot is set directly (the experimenter sets the cube down); every later
one is the robot's. Robot state (its plan, the weld's status, the command source) lives
in the Context, so the per-method clones clone it. The spot selection's simulated
attempts do not move the cube (the arm does not collide with it, so where it stands
does not change a reach).

Spots the Panda cannot serve are excluded from the candidates up front
(:func:`robot_servable`, through the planner's own IK and path checks: park -> above the
spot -> the cube's centre -> above -> the release point): spots under the shelf board (a
top-down grasp cannot go there), behind it as seen from the robot, beside its edges
where the forearm would hit it, and out of reach; so are spots whose centre is not on
the table or the board by 1 cm (:func:`candidate_goals`: x <= 0.30 and y <= -0.75 are
off the table or on its edge). Counts (default grid, the same for every participant):
of 299 table and 105 shelf grid spots, 76 table spots are off the table or in a post;
of the 223 table candidates the Panda serves 26 (x 0.80-0.85 beyond the board, and
(0.75, 0.30)), of the shelf spots all 105. They are in each participant's ``spots.grid``
(``robot_excluded``, ``robot_excluded_table``, ``robot_excluded_shelf``) and in the
README; in the default study no participant reaches any servable table spot, so every
chosen spot is on the shelf.

Participants: the scenario's generated test users (population indices, strength scale),
independent rows run through :func:`reach_drake.executor.run_tasks` (``--workers``,
``--ray``). The band tension follows ``schedule`` (default 1.0 for 4 trials, then 6.0
for 8 trials).

Cube spots (:func:`select_spots`, from the participant's own geometry, never from real
subjects): a grid on the table top and on the shelf board; the study's truth of a spot
at a tension is the one the simulation *realises*: the static truth
(``body.choose_posture`` at that tension: a posture within the person's envelope and
static strength) AND a simulated attempt of that posture from rest that ends with the
hand within ``reach_tolerance``. Chosen: up to ``spots.n_contracting`` spots realised
reachable at the first tension and not at the last (farthest-point order from the spot
nearest the hand at rest), and for each its nearest spot realised reachable at every
tension. Both truths of every chosen spot at every tension are in the results. A
participant with no such spot is recorded as ``untestable`` and left out of the
comparison.

Why "realised", and the shelf: the motor controller reaches along a straight joint-space
path from rest (HumanMotorController), and the shelf board is at shoulder height in front
of the person. With arm-shelf contact on (``arm_shelf_contact: true``) no shelf spot is
ever reached and most forward reaches stop at the board's underside although the static
truth says reachable: contact on the path, not a controller bug (with the shelf's
collisions filtered out the same reaches arrive within 1 mm). A person would go around
the board; the controller cannot, so by default the arm does not collide with the shelf
(the cube does rest on it), and the query pool keeps only configurations whose straight
path from rest keeps the arm's collision geometry clear of the table top
(:func:`path_clear`, :func:`reach_drake.body.clear_of_table`), so query outcomes are about
the person's capability.

Session: ``calibration_queries`` active queries at the first tension (uniform prior,
plain accumulation; the person attempts each query posture, reached when the mean
measured posture is within ``query_tolerance_deg`` of it). The calibrated Context is then
cloned once per method, so both start from the same posterior, Diagram state, sensor
noise stream and schedule. Per trial: the Panda carries the cube to the predicted-reachable spot
(``assistance.predicted_reachable`` on the posterior mean field) *nearest the estimated
boundary* (the smallest predicted margin); the person chooses a posture within their
TRUE capability at the current tension (``body.choose_posture``) and reaches; success is
judged from the PoseSensor (FK of the mean measured posture within ``reach_tolerance``).
A success updates the belief with y = 1 at the measured posture; a failure with y = 0 at
the posture the estimate predicted for the spot, then ``queries_on_failure`` active
queries, and the cube is moved to the predicted-reachable spot nearest the failed one
(possibly the same spot, if the belief still predicts it reachable), up to
``max_attempts`` attempts per trial. No spot predicted reachable: the best-scored one.

Methods (same participants, calibration, schedule and sensor seeds): ``plain``
(forgetting 1: evidence accumulates) and ``adaptive`` (``BeliefSystem.set_forgetting``
to ``forgetting`` after calibration: stabilised forgetting, belief.py; evidence t updates
old weighs lambda^t).

``OUT/results.json``: ``{"schedule": [tension per trial], "methods": {NAME: {"trials":
[...], "volume": [...], "iou": [...], "failures": int, "time_to_readapt_s": float}}}``
with ``trials`` every participant's trial records (each with its ``participant``),
``volume`` / ``iou`` the per-trial means over participants of the estimated envelope's
share of the query pool (posterior predictive >= 0.5) and its IoU with the static truth at
that trial's tension, ``failures`` the failed cube attempts after the tension rise summed
over participants, ``time_to_readapt_s`` the mean over participants of the simulated
seconds from the rise to the next successful retrieval (censored at the session's end
when none: ``readapted`` says which). Added: ``per_participant`` lists, ``truth_volume``,
``comparison`` (paired adaptive - plain differences: mean, 95% t interval, Wilcoxon p),
``participants`` (spots and their truths), ``wall_time_s`` and the ResultsRun markers;
per method ``placements`` (:func:`placement_summary`: the Panda's moves, succeeded,
failed, placement error, robot time) and per trial ``moves``.
``OUT/arat.png``: estimated volumes of both methods beside the true one, and IoU.

Start check (nothing else checks that a reach starts from rest; a hand caught on the
table's edge once left the arm wedged and every later reach of the session started under
the table): every attempt record (spot selection's simulated attempts, calibration and
on-failure queries, cube attempts) carries, from the plant at the moment the reach
starts (after the rest phase, ``Session.attempt``), ``start_from_rest_rad`` (largest joint difference
of the TRUE posture from rest, max-abs), ``start_from_rest_norm_rad`` (Euclidean),
``start_table_gap_m`` (smallest signed distance between the arm's links and the table)
and ``start_table_contact`` (gap <= ``CONTACT_GAP_M``). Summaries (:func:`start_check`):
``spots.start_check``, ``calibration.start_check`` and per method ``start_check`` in each
row; ``results["start_check"]`` for the study (:func:`study_start_check`: totals, by
phase, ``participants_off_rest``). Attempts that started more than ``OFF_REST_RAD`` =
0.2 rad off rest print a warning.

Memory: pydrake never frees a Diagram holding Python LeafSystems, so each participant's
Diagram, and with it its candidate pool and Belief workspaces (~0.9 GB with the
latent-64 bank), used to stay alive for the rest of the process; :func:`run_participant`
now clears what those systems refer to when the participant is done
(:func:`release_python_systems`).
"""


import argparse
import dataclasses
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydrake.multibody.plant import MultibodyPlantConfig

# the start check's one home (reach_drake.start_check), under the names this module used
from ..start_check import OFF_REST_RAD  # noqa: F401
from ..start_check import event_summary as start_check
from ..start_check import merge as merge_start_checks
from ..start_check import study_line
from ..start_check import warning as start_warning
from ..systems.lifetime import release_python_systems  # noqa: F401  (its first home; re-exported)
from ..systems.panda import PandaControllerConfig

#: Environment variable naming participant indices (comma-separated) whose simulation
#: is made to fail (for testing the study's failure handling).
FAULT_ENV = "REACH_DRAKE_ARAT_FAULT"
CUBE_HALF = 0.025
#: The cube's default spot (x, y) [m] on the table: beside the Panda, out of the
#: person's way (each session sets its first spot directly, Session.set_cube).
CUBE_START_XY = (0.95, 0.30)
#: A cube spot's centre is at least this far [m] inside its support's edge (table top or
#: shelf board): the cube may overhang a little but stands.
SUPPORT_MARGIN = 0.01
METHODS = ("plain", "adaptive")
#: The arm counts as touching the table when one of its link geometries (upper arm,
#: forearm, hand) is within this distance [m] of one of the table's.
CONTACT_GAP_M = 0.002
#: The start check's fields of every attempt record (Session.start_state).
START_KEYS = ("start_from_rest_rad", "start_from_rest_norm_rad", "start_table_gap_m", "start_table_contact")
MAX_MEMBERS = 500  # posterior members used for placement decisions (as the sandwich study)


# ------------------------------------------------------------------ scenario
@dataclass
class AratSpots:
    """Candidate cube spots: grids (start, stop, step) [m, world] on the table and shelf."""

    # Table top grid: x and y ranges (start, stop inclusive, step).
    table_x: list[float] = field(default_factory=lambda: [0.25, 0.85, 0.05])
    table_y: list[float] = field(default_factory=lambda: [-0.80, 0.30, 0.05])
    # Shelf board grid (the board spans x 0.40-0.70, y -0.65-0.15 at the default pose).
    shelf_x: list[float] = field(default_factory=lambda: [0.42, 0.68, 0.04])
    shelf_y: list[float] = field(default_factory=lambda: [-0.62, 0.12, 0.05])
    # Spots realised reachable at the first tension and not at the last (at most).
    n_contracting: int = 6
    # Candidates tried (realised) per category before giving up.
    max_tries: int = 24
    # Hand goal above the cube's top [m].
    hand_above: float = 0.03


@dataclass
class AratSchedule:
    """Band tension per block of trials."""

    tensions: list[float] = field(default_factory=lambda: [1.0, 6.0])
    trials: list[int] = field(default_factory=lambda: [4, 8])


@dataclass
class AratRobot:
    """How the Panda moves the cube (the sandwich task's pick-and-place steps,
    ``TaskConfig``, with the shelf's transit height and a parked pose)."""

    # Height [m] of the tcp above the cube's centre before descending / after lifting;
    # never below ``transit_z`` (so a carried cube passes above the shelf board).
    approach_height: float = 0.15
    # Lowest tcp height [m, world] of a carry between two spots; null: the board's top
    # + the cube's half height + approach_height (above every shelf spot's approach).
    transit_z: float | None = None
    # Height [m] of the cube's bottom above its support when it is released.
    release_height: float = 0.02
    # The weld is switched on only when the tcp is within this distance [m] of the cube's centre.
    grasp_tolerance: float = 0.03
    # Longest wait [s] for one Panda motion.
    motion_timeout: float = 10.0
    # Time [s] the cube is left to settle after release before the robot retreats.
    release_settle: float = 0.3
    # A move succeeds when the cube rests within this distance [m] of the planned spot.
    placement_tolerance: float = 0.02
    # Where the robot waits while the person reaches: tcp position [m, world], clear of
    # the person (0.85 m in front of the person's shoulder line, above shoulder height).
    park_xyz: list[float] = field(default_factory=lambda: [0.85, -0.20, 1.30])


def _arat_panda() -> PandaControllerConfig:
    # The sandwich's grasp (gripper straight down so the welded cube hangs upright,
    # arrival within 3 cm for the held mass) plus the carried cube's clearance (its
    # half height less 5 mm: it may be set down) and straight-line descents beside the
    # shelf board. The base: the scene's default (far side of the table facing the
    # person), see the module docstring.
    return PandaControllerConfig(approach_tilt=float(np.pi / 2), arrival_tolerance=0.03,
                                 tcp_clearance=CUBE_HALF - 0.005, cartesian_steps=5)


@dataclass
class AratQuick:
    """What ``--quick`` changes (a cheap run for the test suite)."""

    participants: list[int] = field(default_factory=lambda: [1])
    bank_stride: int = 20
    calibration_queries: int = 8
    trials: list[int] = field(default_factory=lambda: [2, 3])
    n_contracting: int = 2
    max_tries: int = 8
    spot_step: float = 0.10


@dataclass
class AratScenario:
    """The ARAT study: scene, participants, belief and schedule (diagrams/arat.yaml)."""

    # Drake's MultibodyPlant settings.
    plant_config: MultibodyPlantConfig = field(default_factory=lambda: MultibodyPlantConfig(
        time_step=0.004, discrete_contact_approximation="lagged"))
    # Latent model checkpoint; null = the shipped default. Relative to the file.
    model: str | None = None
    # Generated test users (population indices of population_seed).
    participants: list[int] = field(default_factory=lambda: list(range(10)))
    population_seed: int = 1000003
    strength_scale: float = 0.7
    # Shelf model frame (on the table, under the board's centre) [m, world].
    shelf_position: list[float] = field(default_factory=lambda: [0.55, -0.25, 0.72])
    # Contact between the arm and the shelf. Off by default: the motor controller
    # reaches along a straight joint-space path from rest, which cannot go around the
    # board (at shoulder height in front of the person); with contact on, no shelf spot
    # is ever reached and most forward reaches stop at the board (module docstring).
    arm_shelf_contact: bool = False
    spots: AratSpots = field(default_factory=AratSpots)
    schedule: AratSchedule = field(default_factory=AratSchedule)
    # Pose sensor.
    sensor_rate: float = 30.0
    sensor_noise_deg: float = 2.5
    sensor_latency: float = 0.1
    # Belief: candidate grid (grid_n^4 of the joint space), every bank_stride-th
    # embedding of the model, engine method.
    pool_grid_n: int = 8
    bank_stride: int = 1
    belief_method: str = "fast"
    # The pool's table of the likelihood's tails (BeliefConfig.tail_table): faster
    # updates, the same results; false saves its 8 N M bytes (328 MB for the default
    # 8^4 pool and 10,000 embeddings).
    belief_tail_table: bool = True
    calibration_queries: int = 20
    queries_on_failure: int = 3
    max_attempts: int = 3
    # The adaptive method's forgetting factor lambda (after calibration).
    forgetting: float = 0.8
    # Judging (as the calibration and sandwich studies).
    reach_tolerance: float = 0.05
    query_tolerance_deg: float = 3.0
    hold_time: float = 0.4
    settle_time: float = 0.6
    rest_time: float = 1.2
    # The rest phase lasts at least rest_time and ends once every measured joint is within
    # rest_tolerance_deg of the rest posture, or at rest_timeout, whichever comes first
    # (as the calibration coordinator's): a return from a far posture takes longer than
    # rest_time (1.875 max|dq| / peak_speed: 1.76 s from 171 deg of abduction), and a
    # reach started mid-way does not start where the static truth assumes.
    rest_tolerance_deg: float = 10.0
    rest_timeout: float = 3.0
    peak_speed: float = 3.0
    min_duration: float = 0.4
    # The Panda that moves the cube: its controller (base pose ``panda.base_xyz`` /
    # ``panda.base_yaw``, IK clearances; the shelf board and posts are added to its
    # keep-out boxes) and the pick-and-place steps.
    panda: PandaControllerConfig = field(default_factory=_arat_panda)
    robot: AratRobot = field(default_factory=AratRobot)
    quick: AratQuick = field(default_factory=AratQuick)

    def validate(self) -> None:
        from ..scenario import _check

        try:
            self.panda.validate()
        except ValueError as e:
            raise ValueError(str(e).replace("PandaControllerConfig.", "panda.")) from None
        r = self.robot
        for name in ("approach_height", "grasp_tolerance", "motion_timeout", "placement_tolerance"):
            _check(np.isfinite(getattr(r, name)) and getattr(r, name) > 0, f"robot.{name}", "must be > 0",
                   getattr(r, name))
        for name in ("release_height", "release_settle"):
            _check(np.isfinite(getattr(r, name)) and getattr(r, name) >= 0, f"robot.{name}", "must be >= 0",
                   getattr(r, name))
        _check(len(r.park_xyz) == 3 and np.all(np.isfinite(r.park_xyz)), "robot.park_xyz", "must be [x, y, z]",
               r.park_xyz)
        _check(r.transit_z is None or np.isfinite(r.transit_z), "robot.transit_z", "must be a number or null",
               r.transit_z)

        _check(len(self.participants) >= 1 and all(i >= 0 for i in self.participants), "participants",
               "must be a non-empty list of indices >= 0", self.participants)
        _check(np.isfinite(self.strength_scale) and self.strength_scale > 0, "strength_scale", "must be > 0",
               self.strength_scale)
        s = self.schedule
        _check(len(s.tensions) == len(s.trials) and len(s.tensions) >= 2, "schedule",
               "needs as many trials as tensions, at least two blocks", dataclasses.asdict(s))
        _check(all(np.isfinite(t) and t >= 0 for t in s.tensions), "schedule.tensions", "must be >= 0", s.tensions)
        _check(all(b > a for a, b in zip(s.tensions, s.tensions[1:])), "schedule.tensions",
               "must rise block by block", s.tensions)
        for name in ("trials",):
            _check(all(int(n) >= 1 for n in getattr(s, name)), f"schedule.{name}", "must be >= 1", getattr(s, name))
        _check(all(int(n) >= 1 for n in self.quick.trials) and len(self.quick.trials) == len(s.tensions),
               "quick.trials", "must have one entry >= 1 per tension", self.quick.trials)
        for name in ("table_x", "table_y", "shelf_x", "shelf_y"):
            v = getattr(self.spots, name)
            _check(len(v) == 3 and v[2] > 0 and v[1] >= v[0], f"spots.{name}", "must be [start, stop, step > 0]", v)
        _check(len(self.shelf_position) == 3, "shelf_position", "must be [x, y, z]", self.shelf_position)
        for name in ("calibration_queries", "queries_on_failure"):
            _check(getattr(self, name) >= 0, name, "must be >= 0", getattr(self, name))
        for name in ("max_attempts", "bank_stride", "pool_grid_n"):
            _check(getattr(self, name) >= 1, name, "must be >= 1", getattr(self, name))
        _check(0 < self.forgetting <= 1, "forgetting", "must be in (0, 1]", self.forgetting)
        _check(self.belief_method in ("fast", "dense"), "belief_method", "must be fast or dense", self.belief_method)
        for name in ("reach_tolerance", "query_tolerance_deg", "hold_time", "peak_speed", "min_duration",
                     "sensor_rate"):
            _check(np.isfinite(getattr(self, name)) and getattr(self, name) > 0, name, "must be > 0",
                   getattr(self, name))
        _check(self.plant_config.time_step > 0, "plant_config.time_step", "must be > 0", self.plant_config.time_step)


def default_arat_scenario() -> AratScenario:
    return AratScenario()


def default_file() -> Path:
    from ..scenario import DIAGRAMS_DIR

    return DIAGRAMS_DIR / "arat.yaml"


def load_arat_scenario(filename: Path | str | None = None, *, quick: bool = False) -> AratScenario:
    """Read ``filename`` (default: the installed diagrams/arat.yaml) over the defaults with
    :func:`reach_drake.scenario.load_scenario` (one-line ``ScenarioError`` naming the
    file and key; relative paths against the file's folder); ``quick`` applies the file's
    ``quick`` section."""
    from ..scenario import load_scenario

    filename = Path(filename) if filename is not None else default_file()
    scenario = load_scenario(filename=filename, defaults=default_arat_scenario())
    if not (scenario.rest_tolerance_deg > 0 and scenario.rest_timeout >= scenario.rest_time > 0):
        from ..scenario import ScenarioError

        raise ScenarioError(f"{filename}: need rest_tolerance_deg > 0 and rest_timeout >= rest_time > 0; got "
                            f"rest_tolerance_deg {scenario.rest_tolerance_deg}, rest_time {scenario.rest_time}, "
                            f"rest_timeout {scenario.rest_timeout}")
    if quick:
        q = scenario.quick
        scenario.participants = list(q.participants)
        scenario.bank_stride = q.bank_stride
        scenario.calibration_queries = q.calibration_queries
        scenario.schedule = AratSchedule(tensions=list(scenario.schedule.tensions), trials=list(q.trials))
        sp = scenario.spots
        scenario.spots = dataclasses.replace(
            sp, n_contracting=q.n_contracting, max_tries=q.max_tries,
            table_x=[sp.table_x[0], sp.table_x[1], q.spot_step], table_y=[sp.table_y[0], sp.table_y[1], q.spot_step],
            shelf_x=[sp.shelf_x[0], sp.shelf_x[1], q.spot_step], shelf_y=[sp.shelf_y[0], sp.shelf_y[1], q.spot_step])
    return scenario


def schedule_of(scenario: AratScenario) -> list[float]:
    s = scenario.schedule
    return [float(t) for t, n in zip(s.tensions, s.trials) for _ in range(int(n))]


def _grid(r) -> np.ndarray:
    start, stop, step = r
    return np.arange(start, stop + 1e-9, step)


def candidate_goals(scenario: AratScenario) -> tuple[np.ndarray, np.ndarray]:
    """Hand goals (C, 3) of the candidate cube spots and whether each is on the shelf:
    the scenario's grids without table spots where the cube would stand in a shelf post
    or whose centre is not at least ``SUPPORT_MARGIN`` inside the table top (the cube
    would fall off), and without such shelf spots off the board. (The Panda's own
    exclusions: :func:`robot_servable`.)"""
    from ..body import P_WTABLE, TABLE_TOP_SIZE, TABLE_TOP_Z

    sp = scenario.spots
    lift = 2 * CUBE_HALF + sp.hand_above
    shelf_top = scenario.shelf_position[2] + shelf_board_top()
    table = [[x, y, TABLE_TOP_Z + lift] for x in _grid(sp.table_x) for y in _grid(sp.table_y)]
    shelf = [[x, y, shelf_top + lift] for x in _grid(sp.shelf_x) for y in _grid(sp.shelf_y)]
    # no table spot where the cube would stand in one of the shelf's posts
    posts = np.asarray(scenario.shelf_position, dtype=float)[:2] + np.array(SHELF_POSTS_XY)
    clear = [min(np.max(np.abs(np.asarray(g[:2]) - c)) for c in posts) > CUBE_HALF + 0.01 + 0.02 for g in table]
    # the cube's centre on its support
    half_table = np.asarray(TABLE_TOP_SIZE) / 2 - SUPPORT_MARGIN
    on_table = [bool(np.all(np.abs(np.asarray(g[:2]) - P_WTABLE[:2]) <= half_table + 1e-9)) for g in table]
    half_board = np.asarray(SHELF_BOARD_SIZE_XY) / 2 - SUPPORT_MARGIN
    c = np.asarray(scenario.shelf_position, dtype=float)[:2]
    on_board = [bool(np.all(np.abs(np.asarray(g[:2]) - c) <= half_board + 1e-9)) for g in shelf]
    table = [g for g, ok, sup in zip(table, clear, on_table) if ok and sup]
    shelf = [g for g, ok in zip(shelf, on_board) if ok]
    goals = np.array(table + shelf, dtype=float)
    return goals, np.r_[np.zeros(len(table), bool), np.ones(len(shelf), bool)]


def cube_centre(goal, scenario: AratScenario) -> np.ndarray:
    """The cube's centre p_W (3,) when it rests at the spot of hand goal ``goal``."""
    return np.asarray(goal, dtype=float) - [0.0, 0.0, CUBE_HALF + scenario.spots.hand_above]


#: The shelf's posts (2 x 2 cm) in the shelf model frame, xy [m] (models/shelf.sdf).
SHELF_POSTS_XY = ((0.13, 0.39), (0.13, -0.39))


#: The board's size x, y [m] and thickness [m] (models/shelf.sdf).
SHELF_BOARD_SIZE_XY = (0.30, 0.80)
SHELF_BOARD_THICKNESS = 0.02


def shelf_board_top() -> float:
    """Height of the board's top above the shelf model frame [m] (models/shelf.sdf)."""
    return 0.37


def shelf_keep_out_boxes(scenario: AratScenario) -> list[list[float]]:
    """The shelf's board and posts as the Panda's keep-out boxes [xmin, ymin, zmin, xmax,
    ymax, zmax] in W (models/shelf.sdf at ``shelf_position``)."""
    c = np.asarray(scenario.shelf_position, dtype=float)
    hx, hy = np.asarray(SHELF_BOARD_SIZE_XY) / 2
    top = shelf_board_top()
    boxes = [[*(c + [-hx, -hy, top - SHELF_BOARD_THICKNESS]), *(c + [hx, hy, top])]]
    for px, py in SHELF_POSTS_XY:
        boxes.append([*(c + [px - 0.01, py - 0.01, 0.0]), *(c + [px + 0.01, py + 0.01, top])])
    return [[float(v) for v in b] for b in boxes]


def arat_panda_config(scenario: AratScenario) -> PandaControllerConfig:
    """The scenario's Panda config with the shelf's keep-out boxes added."""
    return dataclasses.replace(scenario.panda,
                               keep_out_boxes=[*scenario.panda.keep_out_boxes, *shelf_keep_out_boxes(scenario)])


def transit_z(scenario: AratScenario) -> float:
    """Lowest tcp height [m] of a carry (:attr:`AratRobot.transit_z`)."""
    r = scenario.robot
    if r.transit_z is not None:
        return float(r.transit_z)
    return float(scenario.shelf_position[2] + shelf_board_top() + CUBE_HALF + r.approach_height)


def pick_place_waypoints(start, target, scenario: AratScenario) -> dict:
    """The tcp positions [m, W] of one pick at cube centre ``start`` and place at cube
    centre ``target`` (pure): ``above_start`` (``approach_height`` above the cube, at
    least ``transit_z``), ``at_start`` (grasp), ``above_target``, ``release`` (the
    cube's bottom ``release_height`` above its support), then back to ``above_target``
    and the park."""
    r = scenario.robot
    start, target = np.asarray(start, dtype=float), np.asarray(target, dtype=float)
    zt = transit_z(scenario)

    def above(p):
        return np.array([p[0], p[1], max(zt, p[2] + r.approach_height)])

    return {"above_start": above(start), "at_start": start.copy(), "above_target": above(target),
            "release": target + [0.0, 0.0, r.release_height], "park": np.asarray(r.park_xyz, dtype=float)}


_SERVABLE_CACHE: dict = {}


def robot_servable(scenario: AratScenario, goals: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Which cube spots the Panda can serve, checked up front through its planner's own
    IK and path checks (:meth:`PandaPlanner.plan_from_rest`): from the park, to above
    the spot, down to the cube's centre (grasp) and back up, and from above down to the
    release point. A spot under the shelf board (no top-down approach: the hand would be
    in the board) or out of reach fails. Returns (ok (C,), the park's joint positions or
    None when the park itself has no IK solution). Cached per scenario and goals (the
    check is the same for every participant)."""
    from ..systems.panda import PandaController, Q_READY

    config = arat_panda_config(scenario)
    key = (repr(config), repr(scenario.robot), repr(scenario.spots.hand_above), np.asarray(goals).tobytes())
    if key in _SERVABLE_CACHE:
        return _SERVABLE_CACHE[key]
    planner = PandaController(X_WBase=config.base_pose(), with_target=False, config=config).planner
    q_park = planner.solve_ik(np.asarray(scenario.robot.park_xyz, dtype=float), q_guess=Q_READY)
    ok = np.zeros(len(goals), dtype=bool)
    if q_park is not None:
        for k, g in enumerate(goals):
            c = cube_centre(g, scenario)
            w = pick_place_waypoints(c, c, scenario)
            q = q_park
            for p in (w["above_start"], w["at_start"], w["above_start"], w["release"]):
                q = planner.plan_from_rest(q, p)
                if q is None:
                    break
            ok[k] = q is not None
    _SERVABLE_CACHE[key] = (ok, q_park)
    return ok, q_park


# ------------------------------------------------------------------ truth
def static_reachable(profile, goals: np.ndarray, tension: float) -> np.ndarray:
    """``body.choose_posture(...).reachable`` for each goal, without its fallback search:
    some :func:`~reach_drake.body.hand_ik` solution is truly reachable at ``tension``."""
    from ..body import hand_ik, reachable_ground_truth

    out = np.zeros(len(goals), dtype=bool)
    for k, g in enumerate(goals):
        q, valid = hand_ik(g, body=profile.body)
        if valid.any():
            out[k] = bool(reachable_ground_truth(profile, q[valid], tension=tension).any())
    return out


# ------------------------------------------------------------------ diagram
@dataclass
class AratDiagram:
    diagram: Any
    plant: Any
    human: Any
    cube_body: Any
    cube: Any  # systems.items.ItemSet of the one cube (its hand weld)
    panda: Any
    panda_controller: Any
    panda_command: Any  # ConstantVectorSource (4,): [p_WTcp, command id]
    tcp: Any  # the Panda's tcp frame in the plant
    q_park: Any  # the Panda's parked joint positions (7,)
    profile: Any
    tension: Any
    target: Any
    observation: Any
    request: Any
    sensor: Any
    belief: Any
    planner: Any
    pool: Any
    visualizer: Any = None
    # Collision geometries of the arm's links (upper arm, forearm, hand) and of the table
    # (for the start check's contact test, Session.start_state).
    arm_geometries: tuple = ()
    table_geometries: tuple = ()


def build_arat_diagram(scenario: AratScenario, profile, pool, belief_config, *, meshcat=None) -> AratDiagram:
    """The participant at the table with the shelf, the cube and the Panda that moves
    it, the belief and the query planner, in one Diagram (module docstring).

    The Panda (``systems.panda.add_panda`` at ``panda.base_xyz`` / ``base_yaw``, no
    calibration target) holds the cube with the sandwich's weld grasp
    (``systems.items.add_items`` with the cube's name and half height: one inactive
    hand-cube weld, switched in the Context); its ``PandaController`` gets the scenario's
    config with the shelf's board and posts as keep-out boxes, and its command comes
    from the source ``panda_command`` the study loop writes. Collision filters as in
    the sandwich: the person's arm vs the Panda and vs the cube, the cube vs the Panda
    (the hand's grasp is the weld); with ``arm_shelf_contact`` off also arm vs shelf."""
    from pydrake.geometry import CollisionFilterDeclaration, MeshcatVisualizer, MeshcatVisualizerParams, Role
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import AddMultibodyPlant
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from ..systems.belief_system import OBSERVATION_SIZE, BeliefSystem
    from ..systems.human import PACKAGE_NAME, add_human_arm, add_participant, add_table, register_models
    from ..systems.items import add_items, filter_item_collisions
    from ..systems.panda import PandaController, add_panda
    from ..systems.parsing import make_parser
    from ..systems.planners import QueryPlanner
    from ..systems.sensors import PoseSensor

    if scenario.plant_config.discrete_contact_approximation not in ("lagged", "similar", "sap"):
        raise ValueError("arat: plant_config.discrete_contact_approximation must be a SAP approximation "
                         "(lagged, similar or sap): the Panda's weld grasp of the cube needs it; got "
                         f"{scenario.plant_config.discrete_contact_approximation!r}")
    config = arat_panda_config(scenario)
    _, q_park = robot_servable(scenario, np.zeros((0, 3)))
    if q_park is None:
        raise ValueError(f"arat: robot.park_xyz {scenario.robot.park_xyz} has no Panda IK solution from "
                         f"base {config.base_xyz} (yaw {config.base_yaw})")
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    parser = make_parser(plant)
    register_models(parser)
    human = add_human_arm(plant, parser=parser)
    table = add_table(plant, parser=parser)
    (shelf,) = parser.AddModelsFromUrl(f"package://{PACKAGE_NAME}/shelf.sdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("shelf", shelf),
                     RigidTransform(np.asarray(scenario.shelf_position, dtype=float)))
    panda = add_panda(plant, parser=parser, X_WBase=config.base_pose(), with_target=False)
    hand = plant.GetBodyByName("panda_hand", panda)
    tcp = plant.GetFrameByName("tcp", panda)
    cube = add_items(plant, parser=parser, hand_body=hand, X_HandTcp=tcp.GetFixedPoseInBodyFrame(),
                     names=("cube",), start_xy={"cube": CUBE_START_XY}, half_heights={"cube": CUBE_HALF})
    plant.Finalize()
    cube_body = cube.bodies[0]
    arm_geometries = tuple(g for name in ("upper_arm", "forearm", "hand_link")
                           for g in plant.GetCollisionGeometriesForBody(plant.GetBodyByName(name, human)))
    table_geometries = tuple(g for b in plant.GetBodyIndices(table)
                             for g in plant.GetCollisionGeometriesForBody(plant.get_body(b)))
    # The person's hand closes on the cube: hand-cube contact is not simulated (success
    # is judged from the hand's position, as in the sandwich study); nor is person-Panda
    # contact (the robot keeps clear by its IK and parks before the person reaches).
    arm = plant.CollectRegisteredGeometries([plant.get_body(b) for b in plant.GetBodyIndices(human)])
    panda_geometries = plant.CollectRegisteredGeometries([plant.get_body(b) for b in plant.GetBodyIndices(panda)])
    scene_graph.collision_filter_manager().Apply(CollisionFilterDeclaration().ExcludeBetween(arm, panda_geometries))
    filter_item_collisions(plant, scene_graph, cube, others=[panda, human])
    if not scenario.arm_shelf_contact:
        scene_graph.collision_filter_manager().Apply(CollisionFilterDeclaration().ExcludeBetween(
            arm, plant.CollectRegisteredGeometries([plant.GetBodyByName("shelf", shelf)])))
    panda_controller = PandaController.AddToBuilder(builder, plant=plant, panda_instance=panda, config=config)
    panda_command = builder.AddNamedSystem("panda_command", ConstantVectorSource(np.zeros(4)))
    builder.Connect(panda_command.get_output_port(), panda_controller.command_input)
    parts = add_participant(builder, plant=plant, instance=human, profile=profile,
                            peak_speed=scenario.peak_speed, min_duration=scenario.min_duration)
    tension = builder.AddNamedSystem("band_tension", ConstantVectorSource([profile.band.tension]))
    builder.Connect(tension.get_output_port(), parts.band.tension_input)
    target = builder.AddNamedSystem("human_target", ConstantVectorSource(profile.band.rest.copy()))
    builder.Connect(target.get_output_port(), parts.controller.target_input)
    sensor = builder.AddNamedSystem("pose_sensor", PoseSensor(
        period=1.0 / scenario.sensor_rate, noise_std_deg=scenario.sensor_noise_deg,
        latency=scenario.sensor_latency, seed=0))
    builder.Connect(plant.get_state_output_port(human), sensor.state_input)
    period = 0.04
    belief = builder.AddNamedSystem("belief", BeliefSystem(pool=pool, config=belief_config,
                                                           period=period, offset=0.5 * period))
    planner = builder.AddNamedSystem("query_planner", QueryPlanner(pool=pool, config=belief_config,
                                                                   period=period, offset=0.5 * period))
    observation = builder.AddNamedSystem("observation", ConstantVectorSource(np.zeros(OBSERVATION_SIZE)))
    request = builder.AddNamedSystem("query_request", ConstantVectorSource([0.0]))
    builder.Connect(observation.get_output_port(), belief.observation_input)
    builder.Connect(request.get_output_port(), planner.request_input)
    builder.Connect(belief.posterior_output, planner.posterior_input)
    visualizer = None
    if meshcat is not None:
        visualizer = MeshcatVisualizer.AddToBuilder(
            builder, scene_graph, meshcat,
            MeshcatVisualizerParams(publish_period=0.1, role=Role.kIllustration, prefix="illustration"))
    diagram = builder.Build()
    diagram.set_name("arat")
    return AratDiagram(diagram=diagram, plant=plant, human=human, cube_body=cube_body, cube=cube, panda=panda,
                       panda_controller=panda_controller, panda_command=panda_command, tcp=tcp,
                       q_park=np.asarray(q_park, dtype=float), profile=profile,
                       tension=tension, target=target, observation=observation, request=request,
                       sensor=sensor, belief=belief, planner=planner, pool=pool, visualizer=visualizer,
                       arm_geometries=arm_geometries, table_geometries=table_geometries)


class Session:
    """One Simulator on a Context of an :class:`AratDiagram`, driven trial by trial."""

    def __init__(self, built: AratDiagram, scenario: AratScenario, context=None, *, seed: int = 0):
        from pydrake.systems.analysis import Simulator

        self.built, self.scenario = built, scenario
        if context is None:
            self.simulator = Simulator(built.diagram)
            self.context = self.simulator.get_mutable_context()
            plant_context = built.plant.GetMyMutableContextFromRoot(self.context)
            built.plant.SetPositions(plant_context, built.human, built.profile.band.rest)
            built.plant.SetPositions(plant_context, built.panda, built.q_park)  # parked from the start
            built.cube.set_grasp(built.plant, plant_context, None)
            built.sensor.set_seed(built.sensor.GetMyMutableContextFromRoot(self.context), seed)
        else:
            self.simulator = Simulator(built.diagram, context)
            self.context = self.simulator.get_mutable_context()
        self.simulator.Initialize()
        self._ids = int(built.belief.applied_id(self.belief_context))
        self.last_start: dict | None = None  # start_state() of the latest attempt

    # ---- access
    @property
    def time(self) -> float:
        return self.context.get_time()

    @property
    def belief_context(self):
        return self.built.belief.GetMyContextFromRoot(self.context)

    def _src(self, system):
        return system.get_mutable_source_value(system.GetMyMutableContextFromRoot(self.context))

    def weights(self) -> np.ndarray:
        return self.built.belief.weights(self.belief_context)

    def predictive(self) -> np.ndarray:
        return self.built.belief.predictive_output.Eval(self.belief_context)

    def set_forgetting(self, value: float) -> None:
        self.built.belief.set_forgetting(self.built.belief.GetMyMutableContextFromRoot(self.context), value)

    def set_tension(self, value: float) -> None:
        self._src(self.built.tension).set_value([float(value)])

    def cube_position(self) -> np.ndarray:
        """The cube's centre p_W (3,) in the plant."""
        return self.built.cube_body.EvalPoseInWorld(self.built.plant.GetMyContextFromRoot(self.context)) \
            .translation().copy()

    def set_cube(self, centre) -> None:
        """Put the cube upright and still with its centre at ``centre`` (the session's
        first spot, set by the experimenter; every later spot is the robot's:
        :meth:`move_cube`)."""
        from pydrake.math import RigidTransform
        from pydrake.multibody.math import SpatialVelocity

        plant = self.built.plant
        plant_context = plant.GetMyMutableContextFromRoot(self.context)
        self.built.cube.set_grasp(plant, plant_context, None)
        plant.SetFreeBodyPose(plant_context, self.built.cube_body, RigidTransform(np.asarray(centre, dtype=float)))
        plant.SetFreeBodySpatialVelocity(plant_context, self.built.cube_body,
                                         SpatialVelocity(np.zeros(3), np.zeros(3)))

    def _grasp(self, held: bool) -> None:
        plant = self.built.plant
        self.built.cube.set_grasp(plant, plant.GetMyMutableContextFromRoot(self.context), 0 if held else None)

    def _panda_go(self, p_W, what: str) -> str | None:
        """Command the Panda's tcp to ``p_W`` and advance until it is there (None) or the
        command failed (its reason)."""
        built = self.built
        source = self._src(built.panda_command)
        command_id = float(source.get_value()[3]) + 1
        source.set_value(np.r_[np.asarray(p_W, dtype=float), command_id])
        controller = built.panda_controller
        cc = controller.GetMyContextFromRoot(self.context)
        end = self.time + self.scenario.robot.motion_timeout
        while self.time < end:
            self.simulator.AdvanceTo(self.time + 0.04)
            if controller.command_id_output.Eval(cc)[0] != command_id:
                continue
            if controller.ik_success_output.Eval(cc)[0] == 0:
                return f"no IK solution or clear path to {what} {np.round(p_W, 3).tolist()}"
            if controller.presenting_output.Eval(cc)[0] == 1:
                return None
        return f"did not arrive at {what} {np.round(p_W, 3).tolist()} within {self.scenario.robot.motion_timeout} s"

    def move_cube(self, target) -> dict:
        """The Panda picks the cube where it is and places it with its centre at
        ``target``, in this Session's Diagram and Context (module docstring): the person
        goes to rest first, the robot ends parked. Returns the move's record: start, plan
        and measured rest position [m], ``error_m`` (rest to plan), ``robot_time_s``
        (simulated), ``success`` (within ``robot.placement_tolerance`` and still) and the
        failure reason (``error``, None on success). A move that fails while the cube is
        held puts it back down at its start (released there; mid-air only if that
        fails too); the cube is never set by this method."""
        r = self.scenario.robot
        built = self.built
        self._src(built.target).set_value(built.profile.band.rest.copy())  # the person waits at rest
        t0 = self.time
        start = self.cube_position()
        target = np.asarray(target, dtype=float)
        w = pick_place_waypoints(start, target, self.scenario)
        error = None
        held = False
        steps = [("above_start", "above the cube"), ("at_start", "the cube"), ("grasp", None),
                 ("above_start", "above the cube"), ("above_target", "above the spot"),
                 ("release", "the release point"), ("open", None), ("above_target", "above the spot")]
        for key, what in steps:
            if key == "grasp":
                tcp = built.tcp.CalcPoseInWorld(built.plant.GetMyContextFromRoot(self.context)).translation()
                gap = float(np.linalg.norm(tcp - self.cube_position()))
                if gap > r.grasp_tolerance:
                    error = f"tcp {gap:.3f} m from the cube's centre at the grasp (tolerance {r.grasp_tolerance})"
                    break
                self._grasp(True)
                held = True
                self.simulator.AdvanceTo(self.time + 0.08)
                continue
            if key == "open":
                self._grasp(False)
                held = False
                self.simulator.AdvanceTo(self.time + r.release_settle)
                continue
            error = self._panda_go(w[key], what)
            if error is not None:
                break
        if held:  # a failed carry: put the cube back down where it was (nothing dropped
            # mid-air unless that fails too); where it lands is measured and recorded
            for key, p in (("above_start", w["above_start"]), ("start", start + [0.0, 0.0, r.release_height])):
                if self._panda_go(p, f"{key} (returning the cube)") is not None:
                    break
            self._grasp(False)
            self.simulator.AdvanceTo(self.time + r.release_settle)
        park_error = self._panda_go(w["park"], "the park")
        if error is None and park_error is not None:
            error = park_error
        # at rest: where it is now and 0.2 s later (SAP's contact velocity chatters at a
        # few cm/s on a resting box, so stillness is judged from the position)
        before = self.cube_position()
        self.simulator.AdvanceTo(self.time + 0.2)
        rest = self.cube_position()
        drift = float(np.linalg.norm(rest - before))
        err = float(np.linalg.norm(rest - target))
        if error is None and err > r.placement_tolerance:
            error = f"the cube rests {err:.3f} m from the plan (tolerance {r.placement_tolerance})"
        if error is None and drift > 0.002:
            error = f"the cube still moves after the robot parked ({drift:.4f} m in 0.2 s)"
        return {"from": start.tolist(), "to": target.tolist(), "rest": rest.tolist(), "error_m": err,
                "robot_time_s": float(self.time - t0), "success": error is None, "error": error}

    # ---- the loop's steps
    def _advance_until(self, done, what: str, limit: float = 2.0) -> None:
        end = self.time + limit
        while not done():
            if self.time > end:
                raise RuntimeError(f"arat: {what} did not happen within {limit} s")
            self.simulator.AdvanceTo(self.time + 0.04)

    def observe(self, q, y) -> None:
        """Write observation (q, y) with a new id and advance until the BeliefSystem applied it."""
        from ..space import SPACE
        from ..systems.belief_system import make_observation

        q = np.clip(np.asarray(q, dtype=float), SPACE.lower, SPACE.upper)
        self._ids += 1
        self._src(self.built.observation).set_value(make_observation(q, y, self._ids))
        ident = self._ids
        self._advance_until(lambda: self.built.belief.applied_id(self.belief_context) == ident, "belief update")

    def next_query(self) -> np.ndarray:
        """Request the QueryPlanner's next query and advance until it answers."""
        self._ids += 1
        ident = self._ids
        self._src(self.built.request).set_value([float(ident)])
        planner = self.built.planner
        pc = planner.GetMyContextFromRoot(self.context)
        self._advance_until(lambda: planner.query_id_output.Eval(pc)[0] == ident, "query")
        return planner.query_output.Eval(pc).copy()

    def arm_posture(self) -> np.ndarray:
        """The arm's TRUE joint positions (4,) in the plant (not the sensor's)."""
        plant = self.built.plant
        return plant.GetPositions(plant.GetMyContextFromRoot(self.context), self.built.human).copy()

    def arm_table_gap(self) -> float | None:
        """Smallest signed distance [m] between the arm's links and the table (negative:
        penetration); None when the Diagram has no such geometries."""
        built = self.built
        if not built.arm_geometries or not built.table_geometries:
            return None
        plant = built.plant
        query = plant.get_geometry_query_input_port().Eval(plant.GetMyContextFromRoot(self.context))
        return float(min(query.ComputeSignedDistancePairClosestPoints(a, b).distance
                         for a in built.arm_geometries for b in built.table_geometries))

    def start_state(self) -> dict:
        """Where the arm is now, against the rest posture: ``start_from_rest_rad`` (largest
        joint difference of the TRUE posture, max-abs, rad), ``start_from_rest_norm_rad``
        (Euclidean, rad), ``start_table_gap_m`` (:meth:`arm_table_gap`) and
        ``start_table_contact`` (gap <= :data:`CONTACT_GAP_M`)."""
        d = self.arm_posture() - self.built.profile.band.rest
        gap = self.arm_table_gap()
        return {"start_from_rest_rad": float(np.max(np.abs(d))),
                "start_from_rest_norm_rad": float(np.linalg.norm(d)),
                "start_table_gap_m": gap,
                "start_table_contact": None if gap is None else bool(gap <= CONTACT_GAP_M)}

    def attempt(self, q_target) -> np.ndarray:
        """Back to rest, then reach for q_target; the mean measured posture of the last
        ``hold_time`` s of the planned reach (minimum-jerk duration) plus ``settle_time``.
        The rest phase lasts ``rest_time``, longer while a measured joint is more than
        ``rest_tolerance_deg`` from rest, at most ``rest_timeout``. Where the arm was when
        the reach started:
        :attr:`last_start` (:meth:`start_state`)."""
        sc = self.scenario
        rest = self.built.profile.band.rest
        sensor = self.built.sensor
        sensor_context = sensor.GetMyContextFromRoot(self.context)
        self._src(self.built.target).set_value(rest.copy())
        t_rest = self.time
        self.simulator.AdvanceTo(t_rest + sc.rest_time)
        tolerance = np.deg2rad(sc.rest_tolerance_deg)
        while (self.time < t_rest + sc.rest_timeout - 1e-9 and np.max(np.abs(
                sensor.measured_q_output.Eval(sensor_context) - rest)) > tolerance):
            self.simulator.AdvanceTo(min(t_rest + sc.rest_timeout, self.time + 0.04))
        self.last_start = self.start_state()
        q_target = np.asarray(q_target, dtype=float)
        self._src(self.built.target).set_value(q_target)
        duration = max(sc.min_duration, 1.875 * float(np.max(np.abs(q_target - rest))) / sc.peak_speed)
        samples = []
        end = self.time + max(duration + sc.settle_time, sc.hold_time)
        while self.time < end - 1e-9:
            self.simulator.AdvanceTo(min(end, self.time + 0.04))
            if self.time > end - sc.hold_time - 1e-9:
                samples.append(sensor.measured_q_output.Eval(sensor_context).copy())
        return np.mean(samples, axis=0)

    def reach_for(self, goal, tension: float) -> dict:
        """The person reaches for hand goal ``goal`` with a posture within their TRUE
        capability at ``tension``; judged from the sensor. The cube is not touched (the
        caller puts it at the spot first: the arm does not collide with it, so where it
        stands does not change the reach)."""
        from ..body import choose_posture, hand_positions_np

        profile = self.built.profile
        choice = choose_posture(profile, goal, q_from=profile.band.rest, tension=tension)
        measured = self.attempt(choice.q)
        hand = hand_positions_np(measured[None], body=profile.body)[0]
        error = float(np.linalg.norm(hand - np.asarray(goal)))
        return {"y": int(error <= self.scenario.reach_tolerance), "hand_error_m": error,
                "static_reachable": bool(choice.reachable), "measured_q": measured, "t": self.time,
                **self.last_start}


# ------------------------------------------------------------------ spots
def select_spots(session: Session, scenario: AratScenario, goals: np.ndarray, on_shelf: np.ndarray,
                 participant: int | None = None) -> dict:
    """The participant's cube spots (module docstring) and both truths of each, from
    simulated attempts in ``session`` (a throwaway clone: its time and state are used up);
    ``start_check``: where those attempts started (:func:`start_check`)."""
    from ..body import hand_positions_np

    profile = session.built.profile
    tensions = [float(t) for t in scenario.schedule.tensions]
    t1, tl = tensions[0], tensions[-1]
    st1, stl = static_reachable(profile, goals, t1), static_reachable(profile, goals, tl)
    cache: dict = {}

    starts: list[dict] = []

    def realised(k, t):
        if (k, t) not in cache:
            session.set_tension(t)
            a = session.reach_for(goals[k], t)
            cache[(k, t)] = a["y"] == 1
            starts.append({"participant": participant, "spot": int(k), "tension": float(t),
                           **{key: a[key] for key in START_KEYS}})
        return cache[(k, t)]

    p_rest = hand_positions_np(profile.band.rest[None], body=profile.body)[0]
    contracting_pool = np.flatnonzero(st1 & ~stl)
    chosen: list[int] = []
    tries = 0
    remaining = list(contracting_pool)
    if remaining:
        first = min(remaining, key=lambda k: (np.linalg.norm(goals[k] - p_rest), k))
        order = [first]
        rest_ = [k for k in remaining if k != first]
        while rest_:  # farthest-point order
            d = [min(np.linalg.norm(goals[k] - goals[j]) for j in order) for k in rest_]
            order.append(rest_.pop(int(np.argmax(d))))
        for k in order:
            if len(chosen) >= scenario.spots.n_contracting or tries >= scenario.spots.max_tries:
                break
            tries += 1
            if realised(k, t1) and not realised(k, tl):
                chosen.append(int(k))
    staying: list[int] = []
    staying_pool = np.flatnonzero(stl & st1)
    for k in chosen:
        near = sorted(staying_pool, key=lambda j: (np.linalg.norm(goals[j] - goals[k]), j))
        for j in near[: scenario.spots.max_tries]:
            if int(j) in staying:
                continue
            if realised(j, tl) and realised(j, t1):
                staying.append(int(j))
                break
    spots = chosen + staying
    truth = {}
    for t in tensions:
        stat = static_reachable(profile, goals[spots], t) if spots else np.zeros(0, bool)
        truth[str(t)] = {"static": stat.tolist(), "realised": [bool(realised(k, t)) for k in spots]}
    return {"indices": spots, "goals": goals[spots].tolist(), "on_shelf": on_shelf[spots].tolist(),
            "contracting": chosen, "staying": staying, "truth": truth,
            "start_check": start_check(starts),
            "grid": {"spots": int(len(goals)), "shelf_spots": int(on_shelf.sum()),
                     "static_reachable_first": int(st1.sum()), "static_reachable_last": int(stl.sum()),
                     "shelf_static_reachable_first": int((st1 & on_shelf).sum()),
                     "shelf_realised_tried": int(sum(1 for (k, t) in cache if on_shelf[k])),
                     "shelf_realised_reached": int(sum(1 for (k, t), v in cache.items() if on_shelf[k] and v))}}


# ------------------------------------------------------------------ start check
def method_start_events(index: int, trials: list[dict]) -> list[dict]:
    """A method's attempts (cube attempts and their on-failure queries), labelled with
    participant, trial, and attempt or query, with their start check fields."""
    ev = []
    for t in trials:
        for j, a in enumerate(t["attempts"]):
            ev.append({"participant": index, "trial": t["trial"], "attempt": j, "kind": "cube",
                       **{k: a.get(k) for k in START_KEYS}})
        for j, q in enumerate(t.get("queries", [])):
            ev.append({"participant": index, "trial": t["trial"], "query": j, "kind": q["kind"],
                       **{k: q.get(k) for k in START_KEYS}})
    return ev


# ------------------------------------------------------------------ one participant
def clear_of_scene(q, scenario: AratScenario, body) -> np.ndarray:
    """Configurations q (M, 4) whose arm keeps clear of the table top
    (:func:`reach_drake.body.clear_of_table`: every segment's collision geometry 1 cm
    clear) and, with ``arm_shelf_contact``, whose elbow, wrist, palm centre and fingertip
    are 5 cm clear of the shelf's board (the query pool: a query posture inside the
    furniture is not an attempt at the person's reach).

    The fingertip (the far end of the hand's collision box, ``hand_length`` from the
    wrist, 13.6 cm beyond the palm centre for the default body) matters: without it, low
    postures in front of the table whose path from rest sweeps the fingers below the top
    at its front edge passed, and in the plant the hand caught on that edge on the way
    back to rest and stayed wedged, so every later reach of the session started under the
    table (participant 2 of the latent-64 run: all its ~0.6 m misses). The table check
    was then points 3 cm above the top (the capsules' radii are 3.6-4.4 cm, the hand box's
    half width 4.25 cm); it is now the segments' own geometry, shared with the calibration
    Diagram's pool, so the 8^4 pool is 2,662 configurations (2,833 with the point check)."""
    from ..body import arm_points, clear_of_table

    pts = arm_points(q, body=body)  # (M, 4, 3)
    c = np.asarray(scenario.shelf_position, dtype=float)
    lo = c + [-0.15 - 0.05, -0.40 - 0.05, shelf_board_top() - 0.02 - 0.05]
    hi = c + [0.15 + 0.05, 0.40 + 0.05, shelf_board_top() + 0.05]
    in_shelf = np.all((pts >= lo) & (pts <= hi), axis=2).any(axis=1) if scenario.arm_shelf_contact \
        else np.zeros(len(pts), dtype=bool)
    return clear_of_table(q, body=body) & ~in_shelf


def path_clear(q, scenario: AratScenario, body, rest=None, steps: int = 16) -> np.ndarray:
    """Configurations q (M, 4) whose straight joint-space path from the band's rest
    posture (the motor controller's path) stays :func:`clear_of_scene` at ``steps``
    points: the robot asks only for postures the person can reach without hitting the
    furniture (it knows the scene), so query outcomes are about the person's capability.
    (The calibration Diagram's pool makes the same table check,
    ``reach_drake.body.path_clear_of_table``.)"""
    from ..body import path_clear as _path_clear

    return _path_clear(q, lambda x: clear_of_scene(x, scenario, body), rest=rest, steps=steps)


def _bank(scenario: AratScenario, body, rest=None):
    """(pool, bank_params): the pool grid's configurations clear of the scene
    (:func:`clear_of_scene`) and every bank_stride-th embedding."""
    from ..belief import CandidatePool
    from ..field import evaluate, evaluate_grid
    from ..space import SPACE

    model = _model(scenario.model)
    params = model.decode()
    idx = np.arange(0, model.num_embeddings, int(scenario.bank_stride))
    bank = params[idx]
    n = int(scenario.pool_grid_n)
    grid = SPACE.grid(n)
    keep = path_clear(grid, scenario, body, rest=rest)
    F = np.concatenate([evaluate_grid(bank[s:s + 1000], n)[:, keep]
                        for s in range(0, len(idx), 1000)]).astype(np.float32)
    pool = CandidatePool(grid[keep], F, field_fn=lambda qs: evaluate(bank, np.atleast_2d(qs)))
    return pool, bank


def _model(path):
    from ..latent.model import load_model_cached

    return load_model_cached(path)


def run_participant(task: dict) -> dict:
    """One participant: spots, calibration, then both methods on clones of the
    calibrated Context. Pure data out; raises on failure. The participant's Diagram is
    released afterwards (:func:`release_python_systems`), also on failure."""
    from ..systems.lifetime import released_diagrams

    with released_diagrams() as held:
        return _run_participant(task, held)


def arat_belief_config(scenario: AratScenario):
    """The belief of an ARAT session: the scenario's engine and tail table, forgetting 1
    (the adaptive method sets ``forgetting`` in the Diagram after calibration)."""
    from ..belief import BeliefConfig

    return BeliefConfig(method=scenario.belief_method, forgetting=1.0, tail_table=scenario.belief_tail_table)


def _run_participant(task: dict, held: list) -> dict:
    from ..assistance import PosteriorField, predicted_reachable
    from ..body import reachable_ground_truth
    from ..scenario import ParticipantConfig, make_participant

    import gc

    gc.collect()  # the previous participant's Diagram (Python systems hold reference cycles)
    index = int(task["participant"])
    faults = [s.strip() for s in os.environ.get(FAULT_ENV, "").split(",") if s.strip()]
    if str(index) in faults:
        raise RuntimeError(f"fault injected for participant {index} ({FAULT_ENV})")
    scenario = load_arat_scenario(task["scenario"], quick=task["quick"])
    sched = schedule_of(scenario)
    tensions = [float(t) for t in scenario.schedule.tensions]
    profile, about = make_participant(ParticipantConfig(
        source="population", index=index, seed=scenario.population_seed,
        strength_scale=scenario.strength_scale, band_tension=tensions[0]))
    pool, bank = _bank(scenario, profile.body, rest=profile.band.rest)
    config = arat_belief_config(scenario)
    meshcat = None
    if task.get("record"):
        from ..systems.visualization import start_meshcat

        meshcat = start_meshcat()
    built = build_arat_diagram(scenario, profile, pool, config, meshcat=meshcat)
    held.append(built)
    seed = int(task["seed"]) * 100003 + index  # the sensor noise of this participant's key
    start = Session(built, scenario, seed=seed)
    initial = start.context.Clone()
    all_goals, all_on_shelf = candidate_goals(scenario)
    servable, _ = robot_servable(scenario, all_goals)
    goals, on_shelf = all_goals[servable], all_on_shelf[servable]
    spots = select_spots(Session(built, scenario, initial.Clone()), scenario, goals, on_shelf, participant=index)
    spots["grid"].update(robot_excluded=int((~servable).sum()),
                         robot_excluded_table=int((~servable & ~all_on_shelf).sum()),
                         robot_excluded_shelf=int((~servable & all_on_shelf).sum()))
    if not spots["contracting"]:  # recorded, left out of the comparison (not a failure)
        return {"participant": index, "about": about, "spots": spots,
                "untestable": f"no spot is realised reachable at tension {tensions[0]} and not at "
                              f"{tensions[-1]}: the contraction removes no cube spot of this person"}
    G = np.asarray(spots["goals"])
    if built.visualizer is not None:
        built.visualizer.StartRecording(set_transforms_while_recording=False)
    tol = np.deg2rad(scenario.query_tolerance_deg)

    def query(session, kind):
        q = session.next_query()
        if not np.all(np.isfinite(q)):
            return {"kind": kind, "q": None, "y": None, "t": session.time}
        measured = session.attempt(q)
        y = int(np.max(np.abs(measured - q)) <= tol)
        session.observe(q, y)
        return {"kind": kind, "q": q.tolist(), "y": y, "t": session.time, **session.last_start}

    calib = Session(built, scenario, initial)
    calib.set_tension(tensions[0])
    calibration = [query(calib, "calibration") for _ in range(int(scenario.calibration_queries))]
    calibration_start = start_check([{"participant": index, "query": i, **e} for i, e in enumerate(calibration)])
    calibrated = calib.context.Clone()
    truth_grid = pool.configs
    truth_by_t = {t: reachable_ground_truth(profile, truth_grid, tension=t) for t in tensions}

    def run_method(name):
        s = Session(built, scenario, calibrated.Clone())
        if name == "adaptive":
            s.set_forgetting(scenario.forgetting)

        def decide(near=None):
            est = PosteriorField.from_weights(bank, s.weights(), max_members=MAX_MEMBERS)
            ok, best_q, score = predicted_reachable(G, est, body=profile.body)
            if not ok.any():
                k = int(np.argmax(score))
            elif near is None:  # nearest the estimated boundary: the smallest margin
                idx = np.flatnonzero(ok)
                k = int(idx[np.argmin(score[idx])])
            else:
                idx = np.flatnonzero(ok)
                k = int(idx[np.argmin(np.linalg.norm(G[idx] - near, axis=1))])
            q = best_q[k] if np.all(np.isfinite(best_q[k])) else profile.band.rest
            return k, q, bool(ok[k]), float(score[k])

        def put_cube(k, record, attempt):
            """The cube to spot k: set directly for the session's first spot, else
            carried by the Panda unless it already rests there (recorded in ``moves``;
            a failed move is followed by setting the cube at the plan, recorded)."""
            target = cube_centre(G[k], scenario)
            if not moves_done:
                s.set_cube(target)
                moves_done.append(True)
                record.setdefault("moves", []).append({"attempt": attempt, "spot": k, "kind": "initial",
                                                       "to": target.tolist(), "success": True, "error": None})
                return
            if np.linalg.norm(s.cube_position() - target) <= scenario.robot.placement_tolerance:
                return
            move = s.move_cube(target)
            move.update(attempt=attempt, spot=k, kind="robot", fallback=None)
            if not move["success"]:
                s.set_cube(target)
                move["fallback"] = "set directly at the plan after the failed move"
            record.setdefault("moves", []).append(move)

        moves_done: list = []
        trials, volume, iou, truth_volume = [], [], [], []
        rise = next(i for i in range(1, len(sched)) if sched[i] > sched[i - 1])
        failures = failures_before = 0
        rise_time = readapt = None
        failures_to_readapt = None
        for i, tension in enumerate(sched):
            s.set_tension(tension)
            if i == rise:
                rise_time = s.time
            record = {"participant": index, "trial": i, "tension": tension, "attempts": []}
            k, q_pred, predicted, score = decide()
            for attempt in range(int(scenario.max_attempts)):
                put_cube(k, record, attempt)
                a = s.reach_for(G[k], tension)
                record["attempts"].append({
                    "spot": k, "goal": G[k].tolist(), "y": a["y"], "hand_error_m": a["hand_error_m"],
                    "static_reachable": a["static_reachable"],
                    "realised_reachable": bool(spots["truth"][str(tension)]["realised"][k]),
                    "predicted_reachable": predicted, "predicted_margin": score, "t": a["t"],
                    **{key: a[key] for key in START_KEYS}})
                if a["y"]:
                    s.observe(a["measured_q"], 1)
                    if i >= rise and readapt is None:
                        readapt = a["t"] - rise_time
                        failures_to_readapt = failures
                    break
                if i >= rise:
                    failures += 1
                else:
                    failures_before += 1
                s.observe(q_pred, 0)
                record.setdefault("queries", []).extend(
                    query(s, "on_failure") for _ in range(int(scenario.queries_on_failure)))
                k, q_pred, predicted, score = decide(near=G[k])
            truth = truth_by_t[tension]
            est = s.predictive() >= 0.5
            inter, union = np.sum(truth & est), np.sum(truth | est)
            volume.append(float(est.mean()))
            truth_volume.append(float(truth.mean()))
            iou.append(float(inter / union) if union else 1.0)
            record.update(volume=volume[-1], truth_volume=truth_volume[-1], iou=iou[-1])
            trials.append(record)
        html = None
        if name == "adaptive" and built.visualizer is not None:
            built.visualizer.StopRecording()
            built.visualizer.PublishRecording()
            html = meshcat.StaticHtml()
        readapted = readapt is not None
        return {"trials": trials, "volume": volume, "iou": iou, "truth_volume": truth_volume,
                "failures": failures, "failures_before_rise": failures_before,
                "failures_to_readapt": failures_to_readapt if readapted else failures,
                "time_to_readapt_s": float(readapt) if readapted else float(s.time - rise_time),
                "readapted": readapted, "sim_time_s": s.time,
                "start_check": start_check(method_start_events(index, trials))}, html

    wall = time.perf_counter()
    methods, html = {}, None
    for name in ("adaptive", "plain"):  # adaptive first: the recording is of its session
        methods[name], h = run_method(name)
        html = html or h
    if html is not None:
        from ..results import atomic_write_text

        atomic_write_text(task["record"], html)
    return {"participant": index, "about": about, "spots": spots,
            "calibration": {"queries": len(calibration), "reached": int(sum(c["y"] or 0 for c in calibration)),
                            "events": calibration, "start_check": calibration_start},
            "methods": {n: methods[n] for n in METHODS}, "wall_time_s": time.perf_counter() - wall}


# ------------------------------------------------------------------ results
def paired(a, b) -> dict:
    """Paired differences b - a: mean, 95% t interval, Wilcoxon signed-rank p."""
    from scipy import stats

    d = np.asarray(b, dtype=float) - np.asarray(a, dtype=float)
    out = {"n": int(d.size), "mean_difference": float(d.mean()) if d.size else None,
           "ci95": [None, None], "wilcoxon_p": None}
    if d.size >= 2:
        half = float(stats.t.ppf(0.975, d.size - 1) * d.std(ddof=1) / np.sqrt(d.size))
        out["ci95"] = [float(d.mean() - half), float(d.mean() + half)]
        if np.any(d != 0):
            out["wilcoxon_p"] = float(stats.wilcoxon(d).pvalue)
        else:
            out["wilcoxon_p"] = 1.0
    return out


def placement_summary(trials: list[dict]) -> dict:
    """The Panda's cube moves in ``trials``: how many, succeeded, failed (each then set
    at the plan, recorded), placement error of the successful ones [m] (mean, max) and
    the robot's simulated time per move [s] (mean, total)."""
    moves = [m for t in trials for m in t.get("moves", []) if m["kind"] == "robot"]
    good = [m["error_m"] for m in moves if m["success"]]
    times = [m["robot_time_s"] for m in moves]
    return {"moves": len(moves), "succeeded": len(good), "failed": len(moves) - len(good),
            "mean_error_m": float(np.mean(good)) if good else None,
            "max_error_m": float(np.max(good)) if good else None,
            "mean_robot_time_s": float(np.mean(times)) if times else None,
            "robot_time_s": float(np.sum(times)),
            "failures": [{"participant": t["participant"], "trial": t["trial"], "error": m["error"]}
                         for t in trials for m in t.get("moves", []) if m["kind"] == "robot" and not m["success"]]}


def summarise(rows: list[dict], sched: list[float], wall: float) -> dict:
    good = [r for r in rows if not r.get("failed") and not r.get("untestable")]
    results = {"schedule": sched, "methods": {}, "participants": [], "wall_time_s": wall,
               "untestable": [{"participant": r["participant"], "about": r["about"], "reason": r["untestable"]}
                              for r in rows if r.get("untestable")]}
    for name in METHODS:
        ms = [r["methods"][name] for r in good]
        results["methods"][name] = {
            "trials": [t for m in ms for t in m["trials"]],
            "volume": np.mean([m["volume"] for m in ms], axis=0).tolist() if ms else [],
            "iou": np.mean([m["iou"] for m in ms], axis=0).tolist() if ms else [],
            "failures": int(sum(m["failures"] for m in ms)),
            "time_to_readapt_s": float(np.mean([m["time_to_readapt_s"] for m in ms])) if ms else None,
            "placements": placement_summary([t for m in ms for t in m["trials"]]),
            "per_participant": {k: [m[k] for m in ms] for k in (
                "failures", "failures_before_rise", "failures_to_readapt", "time_to_readapt_s", "readapted",
                "volume", "iou")},
        }
    if good:
        results["truth_volume"] = np.mean([r["methods"]["plain"]["truth_volume"] for r in good], axis=0).tolist()
    pl, ad = results["methods"]["plain"]["per_participant"], results["methods"]["adaptive"]["per_participant"]
    results["comparison"] = {k: paired(pl[k], ad[k]) for k in ("failures", "time_to_readapt_s", "failures_before_rise")}
    results["comparison"]["note"] = "differences are adaptive - plain, paired by participant"
    results["start_check"] = study_start_check(rows)
    for r in good:
        results["participants"].append({"participant": r["participant"], "about": r["about"],
                                        "spots": r["spots"], "calibration": {k: r["calibration"][k]
                                                                             for k in ("queries", "reached")}})
    return results


def study_start_check(rows: list[dict]) -> dict:
    """The study's start check (:func:`start_check`) merged over the participants that
    ran (testable or not), by phase (``spot_selection``: the attempts that set the spots'
    realised truths; ``calibration``; ``methods``), with the totals of all phases and
    ``participants_off_rest`` (who had any attempt start off rest)."""
    ran = [r for r in rows if not r.get("failed")]
    phases = {"spot_selection": merge_start_checks([r["spots"].get("start_check") for r in ran if "spots" in r]),
              "calibration": merge_start_checks([r["calibration"].get("start_check") for r in ran
                                                 if "calibration" in r])}
    methods = {name: merge_start_checks([r["methods"][name].get("start_check") for r in ran if "methods" in r])
               for name in METHODS}
    total = merge_start_checks([*phases.values(), *methods.values()])
    who = sorted({e["participant"] for c in [*phases.values(), *methods.values()] for e in c["off_rest_events"]})
    return {**{k: total[k] for k in ("threshold_rad", "measure", "attempts", "off_rest", "in_table_contact",
                                     "max_start_from_rest_rad")},
            "participants_off_rest": who, **phases, "methods": methods}


# ------------------------------------------------------------------ command
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--quick", action="store_true",
                   help="a short run (the scenario's quick section: 1 participant, a small bank)")
    p.add_argument("--scenario", type=Path, default=None, help="scenario YAML (default diagrams/arat.yaml)")
    p.add_argument("--record", type=Path, default=None, metavar="FILE.html",
                   help="record the first participant's calibration and adaptive session in Meshcat")
    p.add_argument("--seed", type=int, default=0, help="study seed (sensor noise)")
    p.add_argument("--workers", type=int, default=0, help="local worker processes (0: in-process)")
    p.add_argument("--ray", default=None, metavar="ADDRESS", help="run participants on a Ray cluster")
    p.add_argument("--resume", action="store_true", help="continue the rows in OUT")
    p.add_argument("--no-progress", action="store_true", help="(accepted; per-participant lines go to stderr)")


def run(args) -> int:
    from ..results import UserError

    try:
        return _run(args)
    except UserError as e:
        print(f"reach-drake study arat: error: {e}", file=sys.stderr)
        return 2


def _run(args) -> int:
    from ..executor import run_tasks
    from ..results import ResultsRun, UserError, check_writable_file

    if args.workers < 0:
        raise UserError(f"--workers must be >= 0; got {args.workers}")
    scenario_file = Path(args.scenario) if args.scenario is not None else default_file()
    scenario = load_arat_scenario(scenario_file, quick=args.quick)  # ScenarioError is a UserError
    if args.record is not None:
        check_writable_file(args.record, option="--record")
    sched = schedule_of(scenario)
    config = {"quick": bool(args.quick), "seed": args.seed, "scenario": scenario_file.read_text()}
    run_ = ResultsRun(args.out, command="study arat", config=config, resume="always" if args.resume else "auto")
    keys = [f"participant_{i}" for i in scenario.participants]
    tasks = [(k, {"participant": i, "scenario": str(scenario_file), "quick": bool(args.quick), "seed": args.seed,
                  "record": str(args.record) if (args.record is not None and n == 0) else None})
             for n, (k, i) in enumerate(zip(keys, scenario.participants)) if not run_.done(k)]
    start = time.perf_counter()
    by_key = dict(tasks)

    def write(complete):
        rows = [run_.rows[k] for k in keys if run_.done(k)]
        results = summarise(rows, sched, time.perf_counter() - start)
        failures = [{"participant": r["participant"], "error": r["error"].splitlines()[0]}
                    for r in rows if r.get("failed")]
        run_.write(results, complete=complete, total=len(keys), failed=len(failures), failures=failures)
        return results

    def on_result(result):
        row = result.value if result.ok else {"failed": True, "participant": by_key[result.key]["participant"],
                                               "error": result.error}
        run_.add(result.key, row)
        write(False)
        warning = None if row.get("failed") else start_warning(study_start_check([row]), result.key)
        if warning:
            print(warning, file=sys.stderr)
        if row.get("failed"):
            print(f"{result.key}: FAILED: {row['error'].splitlines()[0]}", file=sys.stderr)
        elif row.get("untestable"):
            print(f"{result.key}: untestable: {row['untestable']}", file=sys.stderr)
        else:
            print(f"{result.key}: " + ", ".join(
                f"{n} failures {row['methods'][n]['failures']} readapt {row['methods'][n]['time_to_readapt_s']:.1f} s"
                for n in METHODS) + f" ({row['wall_time_s']:.0f} s wall)", file=sys.stderr)

    write(False)
    run_tasks(run_participant, tasks, workers=args.workers, ray_address=args.ray, progress=False,
              on_result=on_result)
    results = write(True)
    if any(not r.get("failed") for r in run_.rows.values()):
        plot(run_.out / "arat.png", results)
    for name, m in results["methods"].items():
        if m["time_to_readapt_s"] is None:
            continue
        print(f"{name}: failures after the rise {m['failures']} (per participant "
              f"{m['per_participant']['failures']}), mean time to re-adapt {m['time_to_readapt_s']:.1f} s, "
              f"final IoU {m['iou'][-1]:.3f}")
    c = results["comparison"]["failures"]
    if c["mean_difference"] is not None:
        print(f"adaptive - plain failures: {c['mean_difference']:+.2f} (95% CI {c['ci95'][0]}, {c['ci95'][1]}; "
              f"Wilcoxon p {c['wilcoxon_p']})")
    print(study_line(results["start_check"]))
    print(f"wall time {results['wall_time_s']:.1f} s; results in {run_.out / 'results.json'}")
    return 0


def plot(path: Path, results: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    t = np.arange(len(results["schedule"]))
    if "truth_volume" in results:  # (absent when no participant was testable)
        a.plot(t, results["truth_volume"], "k-", lw=2, label="true envelope (static)")
    for name, m in results["methods"].items():
        a.plot(t, m["volume"], "o-", label=f"{name} (failures after the rise {m['failures']})")
        b.plot(t, m["iou"], "o-", label=name)
    for ax in (a, b):
        for i in range(1, len(t)):
            if results["schedule"][i] != results["schedule"][i - 1]:
                ax.axvline(i - 0.5, color="grey", ls=":")
        ax.set_xlabel("trial (band tension rises at the dotted line)")
    n = len(results["participants"])
    a.set_ylabel(f"envelope volume (share of the grid), mean of {n}")
    b.set_ylabel("IoU with the true envelope")
    a.legend(fontsize=8)
    b.legend(fontsize=8)
    fig.tight_layout()
    from ..results import atomic_write_figure

    atomic_write_figure(path, fig, dpi=110)
    plt.close(fig)
