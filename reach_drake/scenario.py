"""Typed scenarios (``diagrams/*.yaml``) and the calibration-study Diagram built from them.

Style of Drake's ``examples/hardware_sim/hardware_sim.py``: a :class:`Scenario` dataclass
with a comment per field nests Drake's own configs (``SimulatorConfig``,
``MultibodyPlantConfig``) and the project's; :func:`load_scenario` reads YAML with
``pydrake.common.yaml.yaml_load_typed`` and the dataclasses' own field types (the only
type system; its errors are re-raised naming the file and the key); relative paths in a
file resolve against its folder; :func:`build_diagram` builds in a fixed order::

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
``pool.min_target_height`` above the table top, and (``pool.clear_path``) whose straight
joint-space path from the band's rest posture keeps the arm's collision geometry 1 cm
clear of the table top (:func:`reach_drake.body.path_clear_of_table`; 1,126 of the
default scene's 1,396 presentable cells: without it 26 of 800 real-arm queries inside
the envelope were missed because the hand caught on the table). (Measured with the PandaController's own
IK on 600 uniform configurations of the default scene: within 0.9 m of the shoulder and
above the table every target was presented, 0.9-1.0 m 41%, beyond 1.0 m none; about a
third of the joint space qualifies.) The (N, M) field values are those of the latent
model's decoded embeddings (followed, with ``references.enabled``, by the reference users
of :mod:`reach_drake.references`), computed with the separable grid path of
:func:`reach_drake.field.evaluate_grid` (the same values as ``LatentModel.field_values``
to ~1e-6, about 30 times faster).
"""

import copy
import dataclasses
import re
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pydrake.common.yaml import yaml_dump, yaml_load, yaml_load_typed
from pydrake.geometry import (
    CollisionFilterDeclaration,
    Meshcat,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Role,
)
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from .belief import BeliefConfig, CandidatePool
from .population import TEST_POPULATION_SEED
from .resources import DEFAULT_SCENARIO_NAME, diagrams_dir
from .results import UserError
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
from .systems.parsing import make_parser
from .systems.sensors import PoseSensor

#: The installed scenario folder (the repository's ``diagrams/``, package resource
#: ``reach_drake.diagrams``) and the default scenario in it.
DIAGRAMS_DIR = diagrams_dir()
DEFAULT_SCENARIO_FILE = DIAGRAMS_DIR / DEFAULT_SCENARIO_NAME

PARTICIPANT_SOURCES = ("population", "ood", "real")


class ScenarioError(UserError, ValueError):
    """A bad scenario file or value; the message names the file and the key."""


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
    # real: folder of learning-rom .mat files; null = envelopes.default_data_dir()
    # ($REACH_DRAKE_DATA_DIR, else ../shared/data/learning_rom of the working directory or
    # of the source checkout). A relative path in a scenario file is relative to that file.
    data_dir: str | None = None
    # Multiplier of the default (healthy adult man) joint strength; < 1 is weaker.
    strength_scale: float = 1.0
    # Resistance band tension (multiplier of the default band's stiffness and damping).
    band_tension: float = 1.0
    # Plain-language description of the participant's condition (e.g. "moderate frozen
    # shoulder"); non-empty starts the belief from the text prior (reach_drake.priors).
    description: str = ""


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
    # Lapse rate of the observation model in [0, 1) for a generated participant: the
    # chance that an attempt's outcome is a lapse whatever the envelope (BeliefConfig.lapse;
    # 0 = the paper's Eq. 2). 0: a generated participant is drawn from the bank's own
    # population and its simulated reaching misses almost no target inside its envelope
    # (3 of 400 judged outcomes in the Diagram), and the lapse measured no gain for
    # generated participants (README "A lapse for real participants only").
    lapse: float = 0.0
    # Which outcomes a lapse produces (BeliefConfig.lapse_mode): "coin" (successes and
    # failures, lapse / 2 each) or "miss" (failures only: a target the person can reach
    # may be missed, one beyond their range of motion is never reached).
    lapse_mode: str = "coin"
    # The lapse rate for a real participant (participant.source: real); null = lapse.
    # 0.05 (Wichmann & Hill 2001's range of fitted lapse rates, not tuned): a real
    # person's envelope is not in the bank, and the lapse raised the real arms' IoU in
    # the Diagram and in bench active (README "A lapse rate in the likelihood").
    lapse_real: float | None = 0.05
    # The lapse mode for a real participant; null = lapse_mode. "miss" raised the
    # default method on the real arms in bench active (paired, both outcome models, with
    # and without the references) and in the Diagram (with the references 0.482 ->
    # 0.504, the latent bank alone 0.116 -> 0.180) (README "A miss-only lapse").
    lapse_mode_real: str | None = "miss"
    # The pool's table of the likelihood's tails (BeliefConfig.tail_table): faster
    # updates, the same results; false saves its 8 N M bytes (90 MB for the default pool).
    tail_table: bool = True

    def config_fields(self, real: bool = False) -> dict:
        """These settings as BeliefConfig fields, for a generated participant or with
        ``real`` for a real one (``lapse_real`` / ``lapse_mode_real`` replace ``lapse`` /
        ``lapse_mode`` unless null)."""
        fields = dataclasses.asdict(self)
        lapse_real, mode_real = fields.pop("lapse_real"), fields.pop("lapse_mode_real")
        if real and lapse_real is not None:
            fields["lapse"] = lapse_real
        if real and mode_real is not None:
            fields["lapse_mode"] = mode_real
        return fields

    def to_config(self, real: bool = False) -> BeliefConfig:
        """The BeliefConfig for a generated participant, or with ``real`` for a real one."""
        return BeliefConfig(**self.config_fields(real))


@dataclass
class ReferenceSettings:
    """Reference users in the belief's bank (reach_drake.references)."""

    # Add perturbed compositional fits of real envelopes to the latent model's
    # embeddings (prior uniform over all members), for every participant.
    enabled: bool = False
    # Add them whenever the participant is a real recording (participant.source: real),
    # even with enabled: false: measured to help real arms and to cost a little on
    # generated users (README, "Reference users").
    for_real_participants: bool = True
    # References file (.npz from `reach-drake references`); null = the shipped one. A
    # relative path in a scenario file is relative to that file.
    file: str | None = None
    # Bank members per reference (its fit and perturbations of it).
    per_reference: int = 500
    # Seed of the perturbations.
    seed: int = 0
    # SD [deg] of each perturbed copy's whole-boundary level shift (references.perturb
    # level_deg); null = references.DEFAULT_LEVEL_DEG (12; 0 = the bank before it).
    level_deg: float | None = None
    # Subjects whose references are left out; a "real" participant's own person is
    # always left out too (references.own_subjects: the reference fitted from the
    # participant's recording, and their other arms when the participant's folder is the
    # references' dataset).
    exclude_subjects: list[str] = field(default_factory=list)
    # The acquisition ("entropy" or "bald") while the bank holds the references; null =
    # belief.acquisition. BALD: measured better with the references (bench active,
    # generated and real users; the Diagram's real arms), while with the latent bank alone
    # it lowered the Diagram's generated participants, who keep belief.acquisition (README,
    # "BALD with the references").
    acquisition: str | None = "bald"


def participant_own_subjects(file, about: dict) -> set[str]:
    """The subjects of the references file ``file`` (None: shipped) that are the real
    participant ``about`` describes (:func:`reach_drake.references.own_subjects`, with
    the fingerprints of the participant's recording and of its folder); empty for a
    generated participant."""
    if about.get("source") != "real" or "subject" not in about:
        return set()
    from .envelopes import folder_fingerprints
    from .references import load_references, own_subjects

    own = [about["fingerprint"]] if about.get("fingerprint") else []
    folder = folder_fingerprints(Path(about["file"]).parent) if about.get("file") else []
    return own_subjects(load_references(file), about["subject"], own, folder)


def refs_in_bank(scenario) -> bool:
    """Whether the belief's bank gets the reference users: ``references.enabled``, or
    ``references.for_real_participants`` with a real participant."""
    refs = scenario.references
    return bool(refs.enabled or (refs.for_real_participants and scenario.participant.source == "real"))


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
    # Keep only candidates whose straight joint-space path from the band's rest posture
    # keeps the arm's collision geometry 1 cm clear of the table top
    # (reach_drake.body.path_clear_of_table): elsewhere the hand catches on the table and
    # the outcome is about the furniture, not the person.
    clear_path: bool = True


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


def _default_plant_config() -> MultibodyPlantConfig:
    # SAP with the "lagged" convex approximation (Drake's default): TAMSI, measured a
    # little faster here before (contacts are rare: the arm with the table), is
    # deprecated in Drake 1.51 and logs a DRAKE_DEPRECATED warning on every run. The
    # calibration job's real-time factor with "lagged" is in the README.
    return MultibodyPlantConfig(time_step=0.004, discrete_contact_approximation="lagged")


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
    # Latent model checkpoint; null = the shipped default model. A relative path in a
    # scenario file is relative to that file.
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
    panda: PandaControllerConfig = field(default_factory=PandaControllerConfig)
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
        lr = self.belief.lapse_real
        _check(lr is None or (np.isfinite(lr) and 0 <= lr < 1), "belief.lapse_real",
               "must be null or in [0, 1)", lr)
        _check(self.belief.lapse_mode_real in (None, "coin", "miss"), "belief.lapse_mode_real",
               "must be null, coin or miss", self.belief.lapse_mode_real)
        try:
            self.belief.to_config()  # a real participant's two fields are checked above
        except ValueError as e:
            raise ValueError(f"belief: {e}") from None
        _check(self.references.per_reference >= 1, "references.per_reference", "must be >= 1",
               self.references.per_reference)
        lv = self.references.level_deg
        _check(lv is None or (np.isfinite(lv) and lv >= 0), "references.level_deg",
               "must be null or >= 0", lv)
        _check(self.references.acquisition in (None, "entropy", "bald"), "references.acquisition",
               "must be null, entropy or bald", self.references.acquisition)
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
        approximations = ("", "sap", "similar", "lagged")  # not the deprecated "tamsi"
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

    ``pydrake.common.yaml.yaml_load_typed`` with the dataclasses' own field types is the
    only type system; keys left out keep their defaults and an empty file is all
    defaults. Relative paths in a file (``model``, ``participant.data_dir``,
    ``references.file``) are made relative to the file's folder (in ``data`` they stay
    relative to the working directory). Every error is a :class:`ScenarioError` (a
    ``UserError`` and a ``ValueError``) of one line naming the file and the key with its
    full path: a missing or unreadable file, a YAML syntax error, an unknown key
    (``participant.sorce``, with the known ones), a value Drake's loader rejects
    (``session.num_queries``, with Drake's message), then out-of-range values
    (:meth:`Scenario.validate`).
    """
    if (filename is None) == (data is None):
        raise ValueError("load_scenario needs exactly one of filename= or data=")
    where = str(filename) if filename is not None else "scenario data"
    if filename is not None:
        data = _read_text(Path(filename))
    defaults = Scenario() if defaults is None else defaults  # a Scenario subclass: its schema
    try:
        raw = yaml_load(data=data) if data.strip() else None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise ScenarioError(f"{where}: not valid YAML{at}: {problem}") from None
    if raw is None:  # an empty file (or only comments): every default
        raw = {}
    if not isinstance(raw, dict):
        raise ScenarioError(f"{where}: the scenario must be a mapping of Scenario fields; got "
                            f"{_short(raw)}")
    try:
        scenario = yaml_load_typed(schema=type(defaults), data=yaml_dump(raw),
                                   defaults=copy.deepcopy(defaults))
    except Exception as e:  # Drake's loader: name the key it rejected
        raise ScenarioError(f"{where}: {_explain(raw, defaults, e)}") from None
    if filename is not None:
        _resolve_paths(scenario, Path(filename).resolve().parent)
    try:
        scenario.validate()
    except ValueError as e:
        raise ScenarioError(f"{where}: {e}") from None
    return scenario


def _read_text(path: Path) -> str:
    if not path.is_file():
        raise ScenarioError(f"scenario file not found: {path}")
    try:
        return path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise ScenarioError(f"{path}: not a text (UTF-8) YAML file (byte {e.start})") from None
    except OSError as e:
        raise ScenarioError(f"{path}: cannot be read: {e.strerror or e}") from None


def _resolve_paths(scenario: Scenario, base: Path) -> None:
    """Relative paths of a scenario file are relative to its folder ``base``."""
    def resolved(value):
        if value is None or Path(value).is_absolute():
            return value
        return str(base / value)

    # (a study's own scenario dataclass, e.g. studies/arat.py's, may lack some of them)
    if hasattr(scenario, "model"):
        scenario.model = resolved(scenario.model)
    if hasattr(scenario, "participant"):
        scenario.participant.data_dir = resolved(scenario.participant.data_dir)
    if hasattr(scenario, "references"):
        scenario.references.file = resolved(scenario.references.file)


def _short(value, limit: int = 60) -> str:
    text = " ".join(repr(value).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _field_types(schema) -> dict[str, Any] | None:
    """Field name -> type of a dataclass or a pydrake config struct (None otherwise);
    only to name the key of a loading error."""
    if dataclasses.is_dataclass(schema):
        hints = typing.get_type_hints(schema)
        return {f.name: hints[f.name] for f in dataclasses.fields(schema)}
    fields = getattr(schema, "__fields__", None)
    if isinstance(fields, tuple) and all(hasattr(f, "name") and hasattr(f, "type") for f in fields):
        return {f.name: f.type for f in fields}
    return None


def _drake_text(error: Exception) -> str:
    text = " ".join(str(error).split()) or type(error).__name__
    return re.sub(r"<class '(?:[\w]+\.)*([\w]+)'>", r"\1", text)


def _explain(raw: dict, defaults: Scenario, error: Exception) -> str:
    """Which key of ``raw`` Drake's ``yaml_load_typed`` rejected, and why.

    Narrows the error down by loading single branches of ``raw`` with the same loader
    (no second type system): the first top-level key whose branch alone fails, then the
    first key inside it, and so on.
    """
    def fails(path: list, value) -> Exception | None:
        for key in reversed(path):
            value = {key: value}
        try:
            yaml_load_typed(schema=type(defaults), data=yaml_dump(value), defaults=copy.deepcopy(defaults))
        except Exception as e:
            return e
        return None

    schema, node, path, found = type(defaults), raw, [], None
    while isinstance(node, dict):
        fields = _field_types(schema)
        for key, value in node.items():
            dotted = ".".join(map(str, path + [key]))
            if fields is not None and key not in fields:
                return (f"unknown key {dotted!r}; {getattr(schema, '__name__', 'it')} has "
                        f"{', '.join(sorted(fields))}")
            e = fails(path + [key], value)
            if e is None:
                continue
            path.append(key)
            found = e
            sub = fields.get(key) if fields is not None else None
            if _field_types(sub) is not None and not isinstance(value, dict):
                return (f"{dotted} must be a mapping of {sub.__name__} fields; got {_short(value)}")
            schema, node = sub, value
            break
        else:
            break
    if found is None:
        return _drake_text(error)
    return f"{'.'.join(map(str, path))}: {_drake_text(found)}"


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
        from .envelopes import DATA_DIR_ENV, default_data_dir, fit_envelope, load_learning_rom

        folder = Path(config.data_dir) if config.data_dir is not None else default_data_dir()
        if not folder.is_dir():
            raise UserError(f"participant.data_dir {folder} is not a folder of learning-rom "
                            f"recordings (set participant.data_dir in the scenario or "
                            f"{DATA_DIR_ENV})")
        path = folder / f"{config.envelope}.mat"
        if not path.is_file():
            names = sorted(p.stem for p in folder.glob("*.mat"))
            raise UserError(f"participant.envelope {config.envelope!r}: no {path.name} in {folder} "
                            f"(there: {', '.join(names) or 'no .mat files'})")
        recording = load_learning_rom(path)
        envelope = fit_envelope(recording.q, name=recording.name)
        profile = ParticipantProfile(f_true=SignedDistanceEnvelope(envelope), strength=strength, band=band,
                                     name=_system_name(recording.name))
        about = {"source": "real", "envelope": recording.name, "file": str(path),
                 "subject": recording.subject, "condition": recording.condition,
                 "side": recording.side, "fingerprint": recording.fingerprint}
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


def pool_mask(q, *, config: PoolConfig, p_WShoulder, target_offset=(0.0, 0.0, 0.0),
              body=DEFAULT_BODY, rest=None) -> np.ndarray:
    """Which configurations q (M, 4) ``config`` keeps as candidates: presentable
    (``presentable_only``, :func:`presentable_mask`) and with a straight path from ``rest``
    (default: the band's default rest posture) clear of the table (``clear_path``,
    :func:`reach_drake.body.path_clear_of_table`)."""
    from .body import path_clear_of_table

    q = np.asarray(q, dtype=float)
    keep = np.ones(len(q), dtype=bool)
    if config.presentable_only:
        p_W = hand_positions_np(q, body=body) + np.asarray(target_offset, dtype=float)
        keep &= presentable_mask(p_W, p_WShoulder=p_WShoulder, max_reach=config.max_reach,
                                 min_height=config.min_target_height)
    if config.clear_path:
        keep &= path_clear_of_table(q, body=body, rest=rest)
    return keep


def make_pool(model, *, config: PoolConfig, p_WShoulder, target_offset=(0.0, 0.0, 0.0),
              body=DEFAULT_BODY, chunk: int = 1000, rest=None) -> tuple[CandidatePool, np.ndarray]:
    """The candidate pool of ``config`` for latent ``model`` and the targets p_W (M, 3)
    (:func:`pool_mask`; ``rest``: the participant's band rest posture)."""
    from .field import evaluate_grid

    q = SPACE.grid(config.grid_n)
    p_W = hand_positions_np(q, body=body) + np.asarray(target_offset, dtype=float)
    keep = pool_mask(q, config=config, p_WShoulder=p_WShoulder, target_offset=target_offset,
                     body=body, rest=rest)
    if not keep.any():
        raise ValueError("the candidate pool is empty: no grid configuration is presentable "
                         f"(pool.max_reach = {config.max_reach} m, pool.clear_path = {config.clear_path})")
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


def add_participant_and_sensor(builder: DiagramBuilder, *, plant, human, scenario: Scenario):
    """Add the participant of ``scenario`` (band at its tension, motor controller) and the
    pose sensor watching ``human``; returns (profile, about, ParticipantSystems, sensor).
    Shared by every study Diagram (calibration here, the sandwich task's)."""
    session = scenario.session
    profile, about = make_participant(scenario.participant)
    parts = add_participant(builder, plant=plant, instance=human, profile=profile,
                            peak_speed=session.peak_speed, min_duration=session.min_duration)
    tension = builder.AddNamedSystem("band_tension", ConstantVectorSource([scenario.participant.band_tension]))
    builder.Connect(tension.get_output_port(), parts.band.tension_input)
    s = scenario.sensor
    sensor = builder.AddNamedSystem("pose_sensor", PoseSensor(
        period=1.0 / s.rate, noise_std_deg=s.noise_std_deg, latency=s.latency, seed=s.seed))
    builder.Connect(plant.get_state_output_port(human), sensor.state_input)
    return profile, about, parts, sensor


def exclude_person_robot_contact(plant, scene_graph, human, panda) -> None:
    """Filter contact between the participant's arm and the Panda (with the target it
    holds). The participant's hand closes on the target between the Panda's fingers:
    contact between person and robot is not simulated (the IK keeps the robot clear of
    the torso; the arm is the participant's to move). ``plant`` must be finalized."""
    human_geometries = plant.CollectRegisteredGeometries(
        [plant.get_body(b) for b in plant.GetBodyIndices(human)])
    panda_geometries = plant.CollectRegisteredGeometries(
        [plant.get_body(b) for instance in (panda, plant.GetModelInstanceByName("panda_target"))
         for b in plant.GetBodyIndices(instance)])
    scene_graph.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeBetween(human_geometries, panda_geometries))


@dataclass
class CalibrationSystems:
    """What :func:`add_calibration` added."""

    model: Any  # LatentModel, or a references.ReferenceBank around it (refs_in_bank)
    pool: CandidatePool
    pool_p_W: np.ndarray
    belief: BeliefSystem
    planner: Any  # QueryPlanner
    panda_controller: PandaController
    coordinator: StudyCoordinator


def add_calibration(builder: DiagramBuilder, *, scenario: Scenario, plant, panda, profile, about,
                    sensor, model=None, profiler=None) -> CalibrationSystems:
    """Add ``scenario``'s calibration session: the belief's bank (``model``, default
    ``scenario.model``, with the reference users when :func:`refs_in_bank`), the pool the
    Panda can present (:func:`make_pool`), the BeliefSystem, QueryPlanner, Panda
    controller and StudyCoordinator, in that order, connected to each other and to
    ``sensor``. Shared by every study Diagram (calibration here, the sandwich task's).

    The coordinator's ``panda_command`` and ``human_target`` outputs are left to the
    caller: the calibration Diagram connects them to the Panda's and the participant's
    controllers, the sandwich Diagram routes them through its task coordinator.
    ``profiler``: see :func:`build_diagram`."""
    from .latent import load_model
    from .systems.planners import QueryPlanner

    session = scenario.session
    if model is None:
        model = load_model(scenario.model)
    refs = scenario.references
    with_refs = refs_in_bank(scenario)
    if with_refs:
        from .references import with_references

        exclude = set(refs.exclude_subjects) | participant_own_subjects(refs.file, about)
        model = with_references(model, file=refs.file, per_reference=refs.per_reference,
                                seed=refs.seed, exclude_subjects=sorted(exclude), level_deg=refs.level_deg)
    plant_context = plant.CreateDefaultContext()
    p_WShoulder = plant.GetFrameByName("panda_link2", panda).CalcPoseInWorld(plant_context).translation()
    pool, pool_p_W = make_pool(model, config=scenario.pool, p_WShoulder=p_WShoulder,
                               target_offset=session.target_offset, body=profile.body,
                               rest=profile.band.rest)
    belief_config = scenario.belief.to_config(real=scenario.participant.source == "real")
    if with_refs and refs.acquisition is not None:
        belief_config = dataclasses.replace(belief_config, acquisition=refs.acquisition)
    half = 0.5 * session.period
    belief = builder.AddNamedSystem("belief", BeliefSystem(
        pool=pool, config=belief_config, period=session.period, offset=half, profiler=profiler))
    planner = builder.AddNamedSystem("query_planner", QueryPlanner(
        pool=pool, config=belief_config, period=session.period, offset=half, profiler=profiler))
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
    ):
        builder.Connect(src, dst)
    return CalibrationSystems(model=model, pool=pool, pool_p_W=pool_p_W, belief=belief, planner=planner,
                              panda_controller=panda_controller, coordinator=coordinator)


def build_diagram(scenario: Scenario, *, model=None, meshcat: Meshcat | None = None,
                  profiler=None) -> CalibrationDiagram:
    """Build the calibration-study Diagram of ``scenario`` (fixed order: module docstring).

    Args:
        scenario: the scenario (validated here).
        model: a :class:`~reach_drake.latent.LatentModel` to use instead of loading
            ``scenario.model`` (the shipped default when that is null).
        meshcat: a Meshcat to draw in; when None and the scenario asks for Meshcat,
            one is started on localhost.
        profiler: an optional :class:`~reach_drake.systems.profiling.EventProfiler` that
            the BeliefSystem and QueryPlanner report their handlers' wall-clock time to.
    """
    from .systems.visualization import ReachabilityVisualizer, set_scene_camera, start_meshcat

    scenario.validate()
    session = scenario.session
    builder = DiagramBuilder()

    # Plant and models.
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    parser = make_parser(plant)  # offline; the project's packages (systems/parsing.py)
    human = add_human_arm(plant, parser=parser)
    table = add_table(plant, parser=parser)
    panda = add_panda(plant, parser=parser, X_WBase=scenario.panda.base_pose())
    plant.Finalize()
    exclude_person_robot_contact(plant, scene_graph, human, panda)

    # The participant and the sensing.
    profile, about, parts, sensor = add_participant_and_sensor(
        builder, plant=plant, human=human, scenario=scenario)

    # Belief and queries, the robot and the session.
    cal = add_calibration(builder, scenario=scenario, plant=plant, panda=panda, profile=profile,
                          about=about, sensor=sensor, model=model, profiler=profiler)
    belief, planner, coordinator = cal.belief, cal.planner, cal.coordinator
    panda_controller, pool, pool_p_W, model = cal.panda_controller, cal.pool, cal.pool_p_W, cal.model
    builder.Connect(coordinator.panda_command_output, panda_controller.command_input)
    builder.Connect(coordinator.human_target_output, parts.controller.target_input)

    # Visualization.
    viz = scenario.visualization
    meshcat_visualizer = reachability = None
    if viz.meshcat or viz.record or meshcat is not None:
        meshcat = meshcat if meshcat is not None else start_meshcat()
        set_scene_camera(meshcat)  # person, table and Panda fill the view at load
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
