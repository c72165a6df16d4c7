"""Typed scenarios (``diagrams/*.yaml``) and the calibration-study Diagram built from them.

Style of Drake's ``examples/hardware_sim/hardware_sim.py``: a :class:`Scenario` dataclass
with a comment per field nests Drake's own configs (``SimulatorConfig``,
``MultibodyPlantConfig``) and the project's; :func:`load_scenario` reads YAML with
``pydrake.common.yaml.yaml_load_typed`` (after a schema check whose errors name the
offending key); :func:`build_diagram` builds in a fixed order::

    plant + SceneGraph -> human, table, Panda -> collision filters -> Finalize
    -> participant (band, motor controller) -> PoseSensor -> latent model
    (+ reference users), pool
    -> BeliefSystem, QueryPlanner -> PandaController -> StudyCoordinator
    -> (MeshcatVisualizer, ReachabilityVisualizer) -> Build

and :func:`make_simulator` makes the Simulator (``ApplySimulatorConfig``, initial
postures). Keyword-only arguments throughout.

The candidate pool. Queries are cell centres of a ``pool.grid_n``^4 grid of the joint
space, restricted (``pool.presentable_only``) to those whose hand position the Panda can
present: within ``pool.max_reach`` of the Panda's shoulder (its joint-2 centre) and
``pool.min_target_height`` above the table top. (Measured with the PandaController's own
IK on 600 uniform configurations of the default scene: within 0.9 m of the shoulder and
above the table every target was presented, 0.9-1.0 m 41%, beyond 1.0 m none; about a
third of the joint space qualifies.) The (N, M) field values are those of the latent
model's decoded embeddings (followed, with ``references.enabled``, by the reference users
of :mod:`reach_drake.references`), computed with the separable grid path of
:func:`reach_drake.field.evaluate_grid` (the same values as ``LatentModel.field_values``
to ~1e-6, about 30 times faster).
"""

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydrake.common.yaml import yaml_load, yaml_load_typed
from pydrake.geometry import (
    CollisionFilterDeclaration,
    Meshcat,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Role,
)
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from .belief import BeliefConfig, CandidatePool
from .space import SPACE
from .systems.belief_system import BeliefSystem, PredictiveEnvelope
from .systems.coordinator import CoordinatorConfig, StudyCoordinator
from .systems.human import (
    DEFAULT_BODY,
    TABLE_TOP_Z,
    Band,
    ParticipantProfile,
    ParticipantSystems,
    Strength,
    add_human_arm,
    add_participant,
    add_table,
    hand_positions_np,
)
from .systems.panda import PandaController, PandaControllerConfig, add_panda
from .systems.sensors import PoseSensor

#: The repository's scenario folder (``diagrams/``).
DIAGRAMS_DIR = Path(__file__).resolve().parents[1] / "diagrams"
DEFAULT_SCENARIO_FILE = DIAGRAMS_DIR / "calibration.yaml"

PARTICIPANT_SOURCES = ("population", "ood", "real")
#: Seed of the generated test users: never the training population's seed (0).
TEST_POPULATION_SEED = 1_000_003


# ----------------------------------------------------------------- dataclasses
@dataclass
class ParticipantConfig:
    """Who the simulated participant is (DESIGN.md, "A simulated participant")."""

    # Where the true envelope f_true comes from: "population" (an in-distribution
    # generated user), "ood" (an out-of-distribution generated user) or "real" (the
    # one-class SVM envelope of a learning-rom recording).
    source: str = "population"
    # population / ood: which generated user (0-based) of the test population `seed`.
    index: int = 0
    # population / ood: seed of the test population (not the training seed 0).
    seed: int = TEST_POPULATION_SEED
    # real: recording name (the .mat file stem) in data_dir.
    envelope: str = "ROM_Subject0_impairedR_Active"
    # real: folder of learning-rom .mat files (relative paths: to the working directory).
    data_dir: str = "../shared/data/learning_rom"
    # Multiplier of the default (healthy adult man) joint strength; < 1 is weaker.
    strength_scale: float = 1.0
    # Resistance band tension (multiplier of the default band's stiffness and damping).
    band_tension: float = 1.0


@dataclass
class SensorConfig:
    """The PoseSensor (camera body-pose estimates)."""

    # Sample rate [Hz].
    rate: float = 30.0
    # Gaussian noise standard deviation per joint [deg].
    noise_std_deg: float = 2.5
    # Processing latency [s] (rounded to whole sample periods).
    latency: float = 0.1
    # Seed of the noise.
    seed: int = 0


@dataclass
class BeliefSettings:
    """The belief and acquisition (belief.BeliefConfig; see its docs for the units)."""

    # Boundary softness gamma of the observation model (Eq. 2) [rad].
    gamma: float = 0.05
    # Likelihood tempering eta (Eq. 14), 0 < eta <= 1.
    eta: float = 0.5
    # Entropy gate delta on |f_bar| [rad]; null disables it.
    delta: float | None = 0.3
    # Minimum distance between queries in normalised joint units ([0, 1] per joint).
    min_distance: float = 0.1
    # "entropy" (the paper's) or "bald".
    acquisition: str = "entropy"
    # "fast" (certified incremental engine) or "dense" (reference).
    method: str = "fast"

    def to_config(self) -> BeliefConfig:
        return BeliefConfig(**dataclasses.asdict(self))


@dataclass
class ReferenceSettings:
    """Reference users in the belief's bank (reach_drake.references)."""

    # Add perturbed compositional fits of real envelopes to the latent model's
    # embeddings (prior uniform over all members).
    enabled: bool = False
    # References file (.npz from `reach-drake references`); null = the shipped one.
    file: str | None = None
    # Bank members per reference (its fit and perturbations of it).
    per_reference: int = 500
    # Seed of the perturbations.
    seed: int = 0
    # Subjects whose references are left out; a "real" participant's own subject is
    # always left out too.
    exclude_subjects: list[str] = field(default_factory=list)


@dataclass
class PoolConfig:
    """The candidate queries (see the module docstring)."""

    # Candidates are cell centres of the grid_n^4 grid of the joint space.
    grid_n: int = 8
    # Keep only candidates whose hand position the Panda can present.
    presentable_only: bool = True
    # Largest distance [m] of a presentable target from the Panda's shoulder.
    max_reach: float = 0.93
    # Smallest height [m] of a presentable target above the table top.
    min_target_height: float = 0.02


@dataclass
class VisualizationSettings:
    """Meshcat (localhost only)."""

    # Start Meshcat and draw the scene (MeshcatVisualizer) and the session
    # (ReachabilityVisualizer: query, outcomes, estimated envelope).
    meshcat: bool = False
    # Record the session in Meshcat (saved as one HTML file by `reach-drake calibrate
    # --record`); implies meshcat.
    record: bool = False
    # Period [s] of the scene's frames (fewer frames: a smaller recording).
    publish_period: float = 0.05
    # Period [s] of the session drawings.
    reachability_period: float = 0.1


def _resolved_dataclass(cls):
    """A subclass of dataclass ``cls`` whose fields carry real types, not strings.

    ``yaml_load_typed`` reads ``dataclasses.fields(schema)[i].type``, which is a string
    when the class's module uses ``from __future__ import annotations`` (as
    systems/panda.py does), and then fails on every key. The subclass has the same
    fields, defaults and methods, and its instances are instances of ``cls``.
    """
    hints = typing.get_type_hints(cls)
    specs = []
    for f in dataclasses.fields(cls):
        default = {"default": f.default} if f.default is not dataclasses.MISSING else {}
        if f.default_factory is not dataclasses.MISSING:
            default = {"default_factory": f.default_factory}
        specs.append((f.name, hints[f.name], field(**default)))
    return dataclasses.make_dataclass(cls.__name__, specs, bases=(cls,),
                                      namespace={"__doc__": cls.__doc__, "__module__": __name__})


#: :class:`~reach_drake.systems.panda.PandaControllerConfig`, loadable from YAML.
PandaSettings = _resolved_dataclass(PandaControllerConfig)


def _default_plant_config() -> MultibodyPlantConfig:
    # TAMSI was the faster contact solver in both measurements: the Panda scene (~13.6x
    # vs ~6-7x real time with SAP, Drake's default "lagged"), and this calibration scene,
    # where contacts are rare (the arm with the table): 21-22 vs 20-21 simulated seconds
    # per CPU second. Drake deprecates TAMSI (removal on or after 2026-09-01; it logs a
    # warning): then use "lagged".
    return MultibodyPlantConfig(time_step=0.004, discrete_contact_approximation="tamsi")


def _default_simulator_config() -> SimulatorConfig:
    # Every system is discrete: the integrator settings do not matter; as fast as
    # possible (no real-time pacing).
    return SimulatorConfig(target_realtime_rate=0.0, publish_every_time_step=False)


@dataclass
class Scenario:
    """A calibration session: the scene, the participant, the belief and the protocol."""

    # Drake's simulator settings (ApplySimulatorConfig).
    simulator_config: SimulatorConfig = field(default_factory=_default_simulator_config)
    # Drake's MultibodyPlant settings; time_step 0.004 s is the scene's step (the
    # controllers' 0.02 s and the coordinator's 0.04 s are multiples of it).
    plant_config: MultibodyPlantConfig = field(default_factory=_default_plant_config)
    # Latent model checkpoint; null = the shipped default model.
    model: str | None = None
    # The simulated participant.
    participant: ParticipantConfig = field(default_factory=ParticipantConfig)
    # The pose sensor.
    sensor: SensorConfig = field(default_factory=SensorConfig)
    # The belief and acquisition.
    belief: BeliefSettings = field(default_factory=BeliefSettings)
    # Reference users added to the belief's bank.
    references: ReferenceSettings = field(default_factory=ReferenceSettings)
    # The candidate queries.
    pool: PoolConfig = field(default_factory=PoolConfig)
    # The trial protocol (StudyCoordinator): T queries, tolerances, time limits. Its
    # period also sets the BeliefSystem's and QueryPlanner's polling (offset by half).
    session: CoordinatorConfig = field(default_factory=CoordinatorConfig)
    # The Panda's controller (IK clearances, speeds, gains).
    panda: PandaSettings = field(default_factory=PandaSettings)
    # Meshcat drawing and recording.
    visualization: VisualizationSettings = field(default_factory=VisualizationSettings)

    def validate(self) -> None:
        """Raises ``ValueError`` naming the first bad value (beyond its YAML type)."""
        p = self.participant
        if p.source not in PARTICIPANT_SOURCES:
            raise ValueError(f"participant.source must be one of {PARTICIPANT_SOURCES}; got {p.source!r}")
        _check(p.index >= 0, "participant.index", "must be >= 0", p.index)
        _check(p.seed >= 0, "participant.seed", "must be >= 0", p.seed)
        _check(np.isfinite(p.strength_scale) and p.strength_scale >= 0,
               "participant.strength_scale", "must be >= 0", p.strength_scale)
        _check(np.isfinite(p.band_tension) and p.band_tension >= 0,
               "participant.band_tension", "must be >= 0", p.band_tension)
        s = self.sensor
        _check(np.isfinite(s.rate) and s.rate > 0, "sensor.rate", "must be > 0", s.rate)
        _check(np.isfinite(s.noise_std_deg) and s.noise_std_deg >= 0, "sensor.noise_std_deg",
               "must be >= 0", s.noise_std_deg)
        _check(np.isfinite(s.latency) and s.latency >= 0, "sensor.latency", "must be >= 0", s.latency)
        _check(s.seed >= 0, "sensor.seed", "must be >= 0", s.seed)
        try:
            self.belief.to_config()
        except ValueError as e:
            raise ValueError(f"belief: {e}") from None
        _check(self.references.per_reference >= 1, "references.per_reference", "must be >= 1",
               self.references.per_reference)
        _check(self.pool.grid_n >= 2, "pool.grid_n", "must be >= 2", self.pool.grid_n)
        _check(np.isfinite(self.pool.max_reach) and self.pool.max_reach > 0, "pool.max_reach",
               "must be > 0", self.pool.max_reach)
        _check(np.isfinite(self.pool.min_target_height), "pool.min_target_height", "must be finite",
               self.pool.min_target_height)
        for name in ("publish_period", "reachability_period"):
            value = getattr(self.visualization, name)
            _check(np.isfinite(value) and value > 0, f"visualization.{name}", "must be > 0", value)
        for prefix, config in (("session", self.session), ("panda", self.panda)):
            try:
                config.validate()
            except ValueError as e:
                raise ValueError(f"{prefix}: {e}") from None
        approximations = ("", "tamsi", "sap", "similar", "lagged")
        _check(self.plant_config.discrete_contact_approximation in approximations,
               "plant_config.discrete_contact_approximation", f"must be one of {approximations}",
               self.plant_config.discrete_contact_approximation)
        models = ("point", "hydroelastic", "hydroelastic_with_fallback")
        _check(self.plant_config.contact_model in models, "plant_config.contact_model",
               f"must be one of {models}", self.plant_config.contact_model)
        _check(self.plant_config.time_step > 0, "plant_config.time_step",
               "must be > 0 (joint limits and the controllers need a discrete plant)",
               self.plant_config.time_step)


def _check(ok: bool, key: str, what: str, value) -> None:
    if not ok:
        raise ValueError(f"{key} {what}; got {value!r}")


# ---------------------------------------------------------------------- loading
def load_scenario(*, filename=None, data: str | None = None,
                  defaults: Scenario | None = None) -> Scenario:
    """A :class:`Scenario` from a YAML file (or YAML text ``data``) over ``defaults``.

    Keys left out keep their defaults. Errors are ``ValueError`` naming the key with its
    full path: an unknown key (``participant.sorce``) with the known ones, or a value
    of the wrong type (``session.num_queries: expected an integer, got 'many'``), then
    out-of-range values (:meth:`Scenario.validate`).
    """
    if (filename is None) == (data is None):
        raise ValueError("load_scenario needs exactly one of filename= or data=")
    where = str(filename) if filename is not None else "scenario data"
    if filename is not None and not Path(filename).is_file():
        raise FileNotFoundError(f"scenario file not found: {filename}")
    defaults = Scenario() if defaults is None else defaults
    raw = yaml_load(filename=str(filename)) if filename is not None else yaml_load(data=data)
    if raw is None:
        raw = {}
    _check_schema(raw, Scenario, "", where)
    kwargs = {"filename": str(filename)} if filename is not None else {"data": data}
    try:
        scenario = yaml_load_typed(schema=Scenario, defaults=defaults, **kwargs)
    except Exception as e:  # anything the schema check did not foresee
        raise ValueError(f"{where}: {type(e).__name__}: {e}") from None
    try:
        scenario.validate()
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None
    return scenario


def _fields_of(schema) -> dict[str, Any] | None:
    """Field name -> type of a dataclass or a pydrake config struct (None otherwise)."""
    if dataclasses.is_dataclass(schema):
        hints = typing.get_type_hints(schema)
        return {f.name: hints[f.name] for f in dataclasses.fields(schema)}
    fields = getattr(schema, "__fields__", None)
    if isinstance(fields, tuple) and all(hasattr(f, "name") and hasattr(f, "type") for f in fields):
        return {f.name: f.type for f in fields}
    return None


def _check_schema(value, schema, path: str, where: str) -> None:
    fields = _fields_of(schema)
    if not isinstance(value, dict):
        raise ValueError(f"{where}: {path or 'the scenario'} must be a mapping of "
                         f"{schema.__name__} fields; got {value!r}")
    for key, item in value.items():
        dotted = f"{path}.{key}" if path else str(key)
        if key not in fields:
            raise ValueError(f"{where}: unknown key {dotted!r}; {schema.__name__} has "
                             f"{', '.join(sorted(fields))}")
        _check_value(item, fields[key], dotted, where)


_TYPE_WORDS = {float: "a number", int: "an integer", bool: "true or false", str: "a string"}


def _check_value(value, typ, path: str, where: str) -> None:
    origin, args = typing.get_origin(typ), typing.get_args(typ)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return
        options = [a for a in args if a is not type(None)]
        errors = []
        for option in options:
            try:
                _check_value(value, option, path, where)
                return
            except ValueError as e:
                errors.append(str(e))
        raise ValueError(errors[0])
    if _fields_of(typ) is not None:
        _check_schema(value, typ, path, where)
        return
    if origin is list:
        if not isinstance(value, list):
            raise ValueError(f"{where}: {path}: expected a list, got {value!r}")
        for k, item in enumerate(value):
            _check_value(item, args[0] if args else Any, f"{path}[{k}]", where)
        return
    if typ is Any:
        return
    ok = False
    if typ is bool:
        ok = isinstance(value, bool)
    elif typ is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
        if isinstance(value, str):  # yaml_load_typed converts numeric strings
            try:
                int(value)
                ok = True
            except ValueError:
                pass
    elif typ is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        if isinstance(value, str):  # e.g. 4e-3, which YAML 1.1 reads as a string
            try:
                float(value)
                ok = True
            except ValueError:
                pass
    elif typ is str:
        ok = isinstance(value, str)
    else:
        ok = True  # a type this check does not know: leave it to yaml_load_typed
    if not ok:
        word = _TYPE_WORDS.get(typ, getattr(typ, "__name__", str(typ)))
        raise ValueError(f"{where}: {path}: expected {word}, got {value!r}")


# ------------------------------------------------------------------- participant
def make_participant(config: ParticipantConfig) -> tuple[ParticipantProfile, dict]:
    """The participant of ``config`` and a JSON-able description of who it is."""
    strength = Strength(scale=config.strength_scale)
    band = Band(tension=config.band_tension)
    if config.source in ("population", "ood"):
        from .population import generate, generate_ood

        make = generate if config.source == "population" else generate_ood
        users = make(config.index + 1, seed=config.seed)
        params = users.params[config.index]
        name = f"{config.source}_{config.seed}_{config.index}"
        profile = ParticipantProfile.from_field(params, strength=strength, band=band, name=_system_name(name))
        about = {"source": config.source, "seed": config.seed, "index": config.index,
                 "condition": users.conditions[config.index],
                 "severity": float(users.severity[config.index])}
    elif config.source == "real":
        from .body import SignedDistanceEnvelope
        from .envelopes import fit_envelope, load_learning_rom

        path = Path(config.data_dir) / f"{config.envelope}.mat"
        recording = load_learning_rom(path)
        envelope = fit_envelope(recording.q, name=recording.name)
        profile = ParticipantProfile(f_true=SignedDistanceEnvelope(envelope), strength=strength, band=band,
                                     name=_system_name(recording.name))
        about = {"source": "real", "envelope": recording.name, "file": str(path),
                 "subject": recording.subject, "condition": recording.condition,
                 "side": recording.side}
    else:
        raise ValueError(f"participant.source must be one of {PARTICIPANT_SOURCES}; got {config.source!r}")
    about.update(strength_scale=config.strength_scale, band_tension=config.band_tension)
    return profile, about


def _system_name(text: str) -> str:
    return "".join(c if c.isalnum() or c == "_" else "_" for c in text)


# -------------------------------------------------------------------------- pool
def presentable_mask(p_W, *, p_WShoulder, max_reach: float, min_height: float,
                     table_top_z: float = TABLE_TOP_Z) -> np.ndarray:
    """Targets p_W (M, 3) the Panda can present: within ``max_reach`` of its shoulder
    and ``min_height`` above the table top (see the module docstring)."""
    p_W = np.asarray(p_W, dtype=float)
    near = np.linalg.norm(p_W - np.asarray(p_WShoulder, dtype=float), axis=1) <= max_reach
    return near & (p_W[:, 2] >= table_top_z + min_height)


def make_pool(model, *, config: PoolConfig, p_WShoulder, target_offset=(0.0, 0.0, 0.0),
              body=DEFAULT_BODY, chunk: int = 1000) -> tuple[CandidatePool, np.ndarray]:
    """The candidate pool of ``config`` for latent ``model`` and the targets p_W (M, 3)."""
    from .field import evaluate_grid

    q = SPACE.grid(config.grid_n)
    p_W = hand_positions_np(q, body=body) + np.asarray(target_offset, dtype=float)
    keep = np.ones(len(q), dtype=bool)
    if config.presentable_only:
        keep = presentable_mask(p_W, p_WShoulder=p_WShoulder, max_reach=config.max_reach,
                                min_height=config.min_target_height)
    if not keep.any():
        raise ValueError("the candidate pool is empty: no grid configuration is presentable "
                         f"(pool.max_reach = {config.max_reach} m)")
    params = model.decode()
    n = model.num_embeddings
    F = np.empty((n, int(keep.sum())), dtype=np.float32)
    for s in range(0, n, chunk):
        idx = np.arange(s, min(n, s + chunk))
        F[idx] = evaluate_grid(params[idx], config.grid_n)[:, keep]

    def field_fn(qs):
        return model.field_values(qs)

    return CandidatePool(q[keep], F, field_fn=field_fn), p_W[keep]


# ------------------------------------------------------------------------ diagram
@dataclass
class CalibrationDiagram:
    """What :func:`build_diagram` built (the Diagram and handles to its parts)."""

    diagram: Any
    plant: Any
    scene_graph: Any
    human: Any  # ModelInstanceIndex
    panda: Any
    table: Any
    profile: ParticipantProfile
    participant: dict  # description (make_participant)
    participant_systems: ParticipantSystems
    sensor: PoseSensor
    belief: BeliefSystem
    planner: Any  # QueryPlanner
    panda_controller: PandaController
    coordinator: StudyCoordinator
    pool: CandidatePool
    pool_p_W: np.ndarray
    model: Any  # LatentModel, or a references.ReferenceBank around it (references.enabled)
    meshcat: Meshcat | None = None
    meshcat_visualizer: MeshcatVisualizer | None = None
    reachability_visualizer: Any = None


def build_diagram(scenario: Scenario, *, model=None, meshcat: Meshcat | None = None) -> CalibrationDiagram:
    """Build the calibration-study Diagram of ``scenario`` (fixed order: module docstring).

    Args:
        scenario: the scenario (validated here).
        model: a :class:`~reach_drake.latent.LatentModel` to use instead of loading
            ``scenario.model`` (the shipped default when that is null).
        meshcat: a Meshcat to draw in; when None and the scenario asks for Meshcat,
            one is started on localhost.
    """
    from .latent import load_model
    from .systems.planners import QueryPlanner
    from .systems.visualization import ReachabilityVisualizer, start_meshcat

    scenario.validate()
    session = scenario.session
    builder = DiagramBuilder()

    # Plant and models.
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    parser = Parser(plant)
    # Offline by construction (the remote drake_models package would download).
    parser.package_map().Remove("drake_models")
    human = add_human_arm(plant, parser=parser)
    table = add_table(plant, parser=parser)
    panda = add_panda(plant, parser=parser)
    plant.Finalize()
    # The participant's hand closes on the target between the Panda's fingers:
    # contact between person and robot is not simulated (the IK keeps the robot clear
    # of the torso; the arm is the participant's to move).
    human_geometries = plant.CollectRegisteredGeometries(
        [plant.get_body(b) for b in plant.GetBodyIndices(human)])
    panda_geometries = plant.CollectRegisteredGeometries(
        [plant.get_body(b) for instance in (panda, plant.GetModelInstanceByName("panda_target"))
         for b in plant.GetBodyIndices(instance)])
    scene_graph.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeBetween(human_geometries, panda_geometries))

    # The participant.
    profile, about = make_participant(scenario.participant)
    parts = add_participant(builder, plant=plant, instance=human, profile=profile,
                            peak_speed=session.peak_speed, min_duration=session.min_duration)
    tension = builder.AddNamedSystem("band_tension", ConstantVectorSource([scenario.participant.band_tension]))
    builder.Connect(tension.get_output_port(), parts.band.tension_input)

    # Sensing.
    s = scenario.sensor
    sensor = builder.AddNamedSystem("pose_sensor", PoseSensor(
        period=1.0 / s.rate, noise_std_deg=s.noise_std_deg, latency=s.latency, seed=s.seed))
    builder.Connect(plant.get_state_output_port(human), sensor.state_input)

    # Belief and queries.
    if model is None:
        model = load_model(scenario.model)
    refs = scenario.references
    if refs.enabled:
        from .references import with_references

        exclude = set(refs.exclude_subjects) | ({about["subject"]} if "subject" in about else set())
        model = with_references(model, file=refs.file, per_reference=refs.per_reference,
                                seed=refs.seed, exclude_subjects=sorted(exclude))
    plant_context = plant.CreateDefaultContext()
    p_WShoulder = plant.GetFrameByName("panda_link2", panda).CalcPoseInWorld(plant_context).translation()
    pool, pool_p_W = make_pool(model, config=scenario.pool, p_WShoulder=p_WShoulder,
                               target_offset=session.target_offset, body=profile.body)
    belief_config = scenario.belief.to_config()
    half = 0.5 * session.period
    belief = builder.AddNamedSystem("belief", BeliefSystem(
        pool=pool, config=belief_config, period=session.period, offset=half))
    planner = builder.AddNamedSystem("query_planner", QueryPlanner(
        pool=pool, config=belief_config, period=session.period, offset=half))
    builder.Connect(belief.posterior_output, planner.posterior_input)

    # The robot.
    panda_controller = PandaController.AddToBuilder(builder, plant=plant, panda_instance=panda,
                                                    config=scenario.panda)

    # The session.
    coordinator = builder.AddNamedSystem("coordinator", StudyCoordinator(
        config=session, rest=profile.band.rest, body=profile.body))
    for src, dst in (
        (planner.query_output, coordinator.query_input),
        (planner.query_id_output, coordinator.query_id_input),
        (planner.query_entropy_output, coordinator.query_entropy_input),
        (sensor.measured_q_output, coordinator.measured_q_input),
        (panda_controller.presenting_output, coordinator.presenting_input),
        (panda_controller.ik_success_output, coordinator.ik_success_input),
        (panda_controller.command_id_output, coordinator.command_id_input),
        (belief.applied_id_output, coordinator.belief_applied_id_input),
        (coordinator.query_request_output, planner.request_input),
        (coordinator.observation_output, belief.observation_input),
        (coordinator.panda_command_output, panda_controller.command_input),
        (coordinator.human_target_output, parts.controller.target_input),
    ):
        builder.Connect(src, dst)

    # Visualization.
    viz = scenario.visualization
    meshcat_visualizer = reachability = None
    if viz.meshcat or viz.record or meshcat is not None:
        meshcat = meshcat if meshcat is not None else start_meshcat()
        meshcat_visualizer = MeshcatVisualizer.AddToBuilder(
            builder, scene_graph, meshcat,
            MeshcatVisualizerParams(publish_period=viz.publish_period, role=Role.kIllustration,
                                    prefix="illustration"))
        reachability = builder.AddNamedSystem("reachability_visualizer", ReachabilityVisualizer(
            meshcat=meshcat, publish_period=viz.reachability_period,
            max_outcomes=session.num_queries + session.max_unpresented + 1))
        envelope = builder.AddNamedSystem("predictive_envelope", PredictiveEnvelope(p_W=pool_p_W))
        builder.Connect(belief.predictive_output, envelope.predictive_input)
        builder.Connect(envelope.envelope_output, reachability.envelope_input)
        builder.Connect(coordinator.query_position_output, reachability.query_position_input)
        builder.Connect(coordinator.outcomes_output, reachability.outcomes_input)

    diagram = builder.Build()
    diagram.set_name("calibration")
    return CalibrationDiagram(
        diagram=diagram, plant=plant, scene_graph=scene_graph, human=human, panda=panda,
        table=table, profile=profile, participant=about, participant_systems=parts,
        sensor=sensor, belief=belief, planner=planner, panda_controller=panda_controller,
        coordinator=coordinator, pool=pool, pool_p_W=pool_p_W, model=model, meshcat=meshcat,
        meshcat_visualizer=meshcat_visualizer, reachability_visualizer=reachability)


def make_simulator(built: CalibrationDiagram, *, scenario: Scenario) -> Simulator:
    """A Simulator for ``built`` (ApplySimulatorConfig; the participant at rest, the
    Panda in its ready posture). Not yet initialized."""
    simulator = Simulator(built.diagram)
    ApplySimulatorConfig(scenario.simulator_config, simulator)
    context = simulator.get_mutable_context()
    plant_context = built.plant.GetMyMutableContextFromRoot(context)
    built.plant.SetPositions(plant_context, built.human, built.profile.band.rest)
    return simulator
