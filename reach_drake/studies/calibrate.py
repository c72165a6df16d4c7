"""``reach-drake calibrate``: one simulated calibration session in the Drake Diagram.

The study Diagram of :func:`reach_drake.scenario.build_diagram` runs a session of T
queries (QueryPlanner -> Panda presents -> participant attempts -> PoseSensor ->
StudyCoordinator judges -> BeliefSystem updates). ``OUT/results.json`` is rewritten
atomically after every trial::

    {"trials": [{"query": [4 rad], "outcome": 0|1, "entropy": H, ...}, ...],
     "iou": [before the first trial, then after each trial],
     "final_iou": ..., "real_time_factor": ..., ...}

Each trial also carries ``observed``, ``status`` and ``reason`` (a target the Panda could
not present is a failed trial with outcome 0 that the belief never sees), the target
position, the judged error and its times; ``entropy`` is H(p_bar) at the query when it
was chosen (Eq. 12, nats) and ``posterior_entropy`` the entropy of the categorical
posterior after the trial.

Partial results. ``"complete"`` is false, and ``"progress"`` counts the observed outcomes
(``{"done": observed, "total": num_queries}``), until the session, the recording and the
overhead measurement are all finished; ``"done"`` is whether the session ended (and is
false again, with ``"error"``, when saving the recording failed). The output folder and a
``--record`` file are checked writable before the Diagram is built. A session is not
resumed: rerun it (same scenario and seed, same trials).

IoU. The participant's ground truth is
``systems.human.reachable_ground_truth(profile, SPACE.grid(16))`` (envelope and static
strength, on the 16^4 evaluation grid). The estimate is the posterior probability of
occupancy, ``sum_i w_i 1[f_i >= 0] >= 0.5`` over the embeddings carrying 99.9% of the
posterior mass (the definition of ``reach-drake bench active``), with each embedding's
occupancy computed on demand (:func:`reach_drake.field.occupancy_grid` of its decoded
parameters) and cached. With a uniform prior the first estimate needs every embedding
(about 4 ms each); later ones only the few that carry the mass.

Start check. Each trial's ``start_from_rest_rad`` is the largest joint difference of
the measured posture from the rest posture when the reach started (the coordinator
waits for rest, up to ``rest_timeout``); ``start_check`` counts the attempts that
started more than ``start_check.OFF_REST_RAD`` (0.2 rad) off rest, and the
session logs a warning when any did (a wedged arm).

Timing. ``real_time_factor`` is simulated time over the wall time spent inside
``Simulator.AdvanceTo`` (the IoU evaluation between trials is not part of it; its time
is reported separately). ``belief_overhead`` compares one BeliefSystem update inside a
Diagram (a periodic unrestricted-update event: Drake's dispatch, the state copy and the
handler) with the library's own ``Belief.update`` on the same observations.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

QUERY_SECONDS_LIMIT = 60.0  # simulated seconds allowed per trial before giving up


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", type=Path, default=None,
                   help="scenario YAML (default: the installed diagrams/calibration.yaml); "
                        "relative paths in it are relative to its folder")
    p.add_argument("--participant", default=None, metavar="SPEC",
                   help="who to calibrate: population:INDEX, ood:INDEX (generated test users of "
                        "the scenario's participant.seed), real:NAME (a learning-rom recording "
                        "in participant.data_dir, e.g. real:ROM_Subject0_impairedR_Active) or "
                        "real:PATH.mat (a recording file anywhere; its folder becomes the data dir)")
    p.add_argument("--data-dir", type=Path, default=None, metavar="DIR",
                   help="folder of learning-rom .mat recordings for real:NAME (overrides the "
                        "scenario's participant.data_dir)")
    p.add_argument("--queries", type=int, default=None, metavar="T",
                   help="outcomes to observe (overrides session.num_queries)")
    p.add_argument("--record", type=Path, default=None, metavar="OUT.html",
                   help="record the session in Meshcat and save it as one self-contained HTML file")
    p.add_argument("--model", type=Path, default=None, metavar="CKPT",
                   help="latent model checkpoint (overrides the scenario's; default: shipped model)")
    refs = p.add_mutually_exclusive_group()
    refs.add_argument("--references", action="store_true",
                      help="add reference users (fits of real envelopes, reach_drake.references) to "
                           "the belief's bank for any participant; a real participant's own subject "
                           "is left out (same as references.enabled in the scenario). A real "
                           "participant gets them by default (references.for_real_participants)")
    refs.add_argument("--no-references", action="store_true",
                      help="the latent model's embeddings only, also for a real participant "
                           "(references.enabled and references.for_real_participants false)")
    p.add_argument("--describe", default=None, metavar="TEXT",
                   help="describe the participant's condition in words; the session starts from the "
                        "text prior (sets participant.description)")
    p.add_argument("--out", type=Path, required=True, help="output folder (results.json)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def parse_participant(spec: str, config):
    """``config`` (a ParticipantConfig) with the selection of ``spec`` applied."""
    import dataclasses

    source, _, rest = spec.partition(":")
    source = source.strip()
    if source in ("population", "ood"):
        try:
            index = int(rest) if rest else 0
        except ValueError:
            raise ValueError(f"--participant {spec!r}: the index after '{source}:' must be an integer") from None
        if index < 0:
            raise ValueError(f"--participant {spec!r}: the index must be >= 0")
        return dataclasses.replace(config, source=source, index=index)
    if source == "real":
        if not rest:
            raise ValueError(f"--participant {spec!r}: give the recording, e.g. real:ROM_Subject0_impairedR_Active")
        if rest.lower().endswith(".mat"):  # a file: its folder is the data dir
            path = Path(rest).expanduser().absolute()
            return dataclasses.replace(config, source="real", envelope=path.stem, data_dir=str(path.parent))
        return dataclasses.replace(config, source="real", envelope=rest)
    raise ValueError(f"--participant {spec!r}: expected population:INDEX, ood:INDEX or real:NAME")


# --------------------------------------------------------------------- estimates
class PosteriorOccupancy:
    """The envelope estimate of a posterior on the n^4 grid (module docstring).

    Occupancies of embeddings are computed when first needed (a progress bar when many
    are: the first estimate, under a uniform prior, needs all of them) and kept packed
    (n^4 / 8 bytes each). With ``cache_dir`` they are also shared through the ``.npz``
    file :func:`occupancy_cache_file` names there, keyed by the content hash of the
    decoded embeddings (what the occupancies are a function of, so a different model or
    bank never reads another's), so later sessions with the same model skip the
    evaluation (10,000 embeddings: 82 MB, about 40 s to compute here); ``cache_file``
    names the file directly:

    * the file is written atomically (``results.atomic_write_bytes``: temporary file +
      rename), so a reader never sees half of one;
    * a large computation holds an exclusive lock (``fcntl.flock`` on ``FILE.lock``) and
      re-reads the file first, so of several processes started together one computes
      and the others load its result;
    * a damaged file (truncated, not an ``.npz``, wrong shapes) is reported once through
      ``log`` and recomputed.
    """

    #: Computations at least this large are shared through the cache file at once.
    SHARE_AT = 1000

    def __init__(self, model, *, n: int = 16, mass: float = 0.999, chunk: int = 256,
                 cache_dir: Path | None = None, cache_file: Path | None = None,
                 progress: bool = True, log=None):
        self.params = model.decode()
        self.n, self.mass, self.chunk = n, mass, chunk
        if cache_file is None and cache_dir is not None:
            cache_file = occupancy_cache_file(self.params, n=n, root=cache_dir)
        self.cells = n**4
        count = model.num_embeddings
        self._bits = np.zeros((count, self.cells // 8), dtype=np.uint8)
        self._have = np.zeros(count, dtype=bool)
        self.cache_file = None if cache_file is None else Path(cache_file)
        self.progress = progress
        self.log = log if log is not None else (lambda text: print(text, file=sys.stderr))
        self.damaged_reported = False
        self.evaluated = 0  # embeddings computed by this process
        self._unsaved = 0  # of which not yet in the cache file
        self.seconds = 0.0
        self._loaded = self._merge_from_file()

    # ------------------------------------------------------------ the cache file
    def _merge_from_file(self) -> int:
        """Take the occupancies the cache file has and this object lacks; returns how
        many. A damaged file is reported (once) and ignored (it is rewritten later)."""
        if self.cache_file is None or not self.cache_file.is_file():
            return 0
        import zipfile

        try:
            with np.load(self.cache_file, allow_pickle=False) as data:
                bits, have, n = data["bits"], data["have"], int(data["n"])
            if bits.shape != self._bits.shape or have.shape != self._have.shape or n != self.n:
                raise ValueError(f"shapes {bits.shape}/{have.shape}/n={n} are not this model's")
            if bits.dtype != np.uint8 or have.dtype != bool:
                raise ValueError(f"dtypes {bits.dtype}/{have.dtype}")
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
            if not self.damaged_reported:
                self.damaged_reported = True
                reason = " ".join(str(e).split()) or type(e).__name__
                self.log(f"occupancy cache {self.cache_file} is damaged ({type(e).__name__}: "
                         f"{reason}); recomputing it")
            return 0
        new = have & ~self._have
        self._bits[new] = bits[new]
        self._have |= new
        return int(new.sum())

    def _write_file(self) -> None:
        import io

        from ..results import atomic_write_bytes

        buffer = io.BytesIO()
        np.savez(buffer, bits=self._bits, have=self._have, n=self.n)
        self.cache_file.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(self.cache_file, buffer.getvalue())
        self._unsaved = 0

    def _locked(self):
        """An exclusive lock on the cache (a no-op without fcntl)."""
        import contextlib

        @contextlib.contextmanager
        def lock():
            try:
                import fcntl
            except ImportError:  # pragma: no cover - not POSIX
                yield
                return
            self.cache_file.parent.mkdir(parents=True, exist_ok=True)
            with open(self.cache_file.with_name(self.cache_file.name + ".lock"), "a") as fh:
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
                try:
                    yield
                finally:
                    fcntl.flock(fh.fileno(), fcntl.LOCK_UN)

        return lock()

    # ------------------------------------------------------------ estimates
    def top(self, w: np.ndarray) -> np.ndarray:
        """Indices of the highest-weight embeddings carrying ``mass`` of ``w``."""
        from ..envelopes import top_mass

        return top_mass(w, self.mass)

    def _compute(self, missing: np.ndarray) -> None:
        from tqdm.auto import tqdm

        from ..field import occupancy_grid

        bar = tqdm(total=len(missing), desc="occupancy of the embeddings (once per model)",
                   unit="embedding", file=sys.stderr,
                   disable=not self.progress or len(missing) < self.SHARE_AT)
        for s in range(0, len(missing), self.chunk):
            idx = np.sort(missing[s : s + self.chunk])
            self._bits[idx] = np.packbits(occupancy_grid(self.params[idx], self.n), axis=1)
            self._have[idx] = True
            bar.update(len(idx))
        bar.close()
        self.evaluated += len(missing)
        self._unsaved += len(missing)

    def occupancy(self, w) -> np.ndarray:
        from ..envelopes import weighted_vote

        start = time.perf_counter()
        w = np.asarray(w, dtype=float)
        top = self.top(w)
        missing = top[~self._have[top]]
        if self.cache_file is not None and len(missing) >= self.SHARE_AT:
            with self._locked():  # another process may have computed them meanwhile
                self._loaded += self._merge_from_file()
                missing = top[~self._have[top]]
                if len(missing):
                    self._compute(missing)
                    self._write_file()
        elif len(missing):
            self._compute(missing)
        occ = weighted_vote(w[top], self._bits[top], self.cells, chunk=self.chunk)
        self.seconds += time.perf_counter() - start
        return occ

    def save(self) -> bool:
        """Write the cache file (merged with what other processes wrote meanwhile) if
        this session computed anything not yet in it; returns whether."""
        if self.cache_file is None or self._unsaved == 0:
            return False
        with self._locked():
            self._merge_from_file()
            self._write_file()
        return True


def params_digest(params) -> str:
    """A content hash of a batch of field parameters (every array's dtype, shape and
    bytes, in field order)."""
    import dataclasses
    import hashlib

    digest = hashlib.sha256()
    for f in dataclasses.fields(params):
        a = np.ascontiguousarray(np.asarray(getattr(params, f.name)))
        digest.update(f"{f.name}:{a.dtype.str}:{a.shape};".encode())
        digest.update(a.tobytes())
    return digest.hexdigest()[:20]


def occupancy_cache_dir() -> Path | None:
    """The occupancy cache folder: ``$REACH_DRAKE_CACHE`` (default
    ``~/.cache/reach_drake``); None for ``REACH_DRAKE_CACHE=off`` (or none, 0, empty)."""
    import os

    root = os.environ.get("REACH_DRAKE_CACHE", str(Path.home() / ".cache" / "reach_drake"))
    if root.lower() in ("off", "none", "0", ""):
        return None
    return Path(root)


def occupancy_cache_file(params, *, n: int = 16, root: Path | None = None) -> Path:
    """The cache file of the occupancies of the decoded embeddings ``params`` on the n^4
    grid: named by their content hash (:func:`params_digest`) in ``root`` (default
    :func:`occupancy_cache_dir`), with the field's :data:`~reach_drake.field.FIELD_MATH_VERSION`
    (the same parameters under other field mathematics are another cache)."""
    from ..field import FIELD_MATH_VERSION

    root = occupancy_cache_dir() if root is None else Path(root)
    if root is None:
        raise ValueError("the occupancy cache is off (REACH_DRAKE_CACHE)")
    return root / f"occupancy_f{FIELD_MATH_VERSION}_{params_digest(params)}_{n}.npz"


def _categorical_entropy(w: np.ndarray) -> float:
    w = w[w > 0]
    return float(-(w * np.log(w)).sum())


# ---------------------------------------------------------------------- overhead
def measure_belief_overhead(pool, config, observations, *, period: float = 0.04) -> dict:
    """Per-observation cost [s] of a BeliefSystem update inside a Diagram vs the
    library's ``Belief.update``, on ``observations`` [(q (4,), y)] (module docstring)."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from ..belief import Belief
    from ..systems.belief_system import BeliefSystem, make_observation
    from ..systems.planners import cache_config
    from ..systems.profiling import EventProfiler

    if not observations:
        return {}
    profiler = EventProfiler()  # the handler's own time, kept outside the system
    builder = DiagramBuilder()
    source = builder.AddSystem(ConstantVectorSource(np.zeros(6)))
    belief = builder.AddSystem(BeliefSystem(pool=pool, config=config, period=period,
                                            profiler=profiler))
    builder.Connect(source.get_output_port(), belief.observation_input)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    value = source.get_mutable_source_value(source.GetMyMutableContextFromRoot(context))
    simulator.Initialize()
    simulator.AdvanceTo(0.5 * period)  # between ticks (events at whole periods)
    idle, applied = [], []
    for k, (q, y) in enumerate(observations):
        start = time.perf_counter()
        simulator.AdvanceTo((2 * k + 1.5) * period)  # one tick, nothing new
        idle.append(time.perf_counter() - start)
        value.SetFromVector(make_observation(q, y, k + 1))
        start = time.perf_counter()
        simulator.AdvanceTo((2 * k + 2.5) * period)  # one tick that applies the observation
        applied.append(time.perf_counter() - start)
    library = Belief(pool, cache_config(config))
    lib = []
    for q, y in observations:
        start = time.perf_counter()
        library.update(np.asarray(q, dtype=float), int(y))
        lib.append(time.perf_counter() - start)
    same = bool(np.allclose(library.logits, belief.log_weights(belief.GetMyContextFromRoot(context)),
                            rtol=0, atol=1e-12))
    return {
        "observations": len(observations),
        "diagram_tick_with_update_ms": 1e3 * float(np.median(applied)),
        "diagram_idle_tick_ms": 1e3 * float(np.median(idle)),
        "diagram_update_ms": 1e3 * float(np.median(applied) - np.median(idle)),
        "diagram_handler_ms": profiler.median_ms("belief_update"),
        "library_update_ms": 1e3 * float(np.median(lib)),
        "same_posterior": same,
    }


# ------------------------------------------------------------------------ session
def run_session(scenario, *, out: Path, model=None, record: Path | None = None,
                progress: bool = True, log=print, occupancy_cache: Path | None = None) -> dict:
    """Run one calibration session of ``scenario``; write and return the results.

    ``model`` overrides the scenario's checkpoint (a LatentModel); ``record`` saves the
    Meshcat recording there; ``occupancy_cache`` is the estimator's cache folder
    (:class:`PosteriorOccupancy`; default: none when ``model`` is given, else
    :func:`occupancy_cache_dir`). ``log`` receives the printed
    summary lines.
    """
    import torch

    from ..systems.lifetime import released_diagrams

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # decoding is not the bottleneck; leave cores to others
    try:  # the session's Diagram is released afterwards (pydrake never frees it)
        with released_diagrams() as held:
            return _run_session(scenario, out=out, model=model, record=record, progress=progress,
                                log=log, occupancy_cache=occupancy_cache, held=held)
    finally:
        torch.set_num_threads(threads)


def _run_session(scenario, *, out, model, record, progress, log, occupancy_cache, held) -> dict:
    import dataclasses

    from pydrake.common.yaml import yaml_dump_typed
    from tqdm.auto import tqdm

    from ..envelopes import iou, volume_fraction
    from ..results import UserError, atomic_write_json, check_writable_file, prepare_out_dir
    from ..scenario import build_diagram, make_simulator
    from ..space import SPACE
    from ..systems.human import reachable_ground_truth
    from ..systems.visualization import save_recording

    wall_start = time.perf_counter()
    out = prepare_out_dir(out)  # before any work: a bad --out loses nothing
    if record is not None:
        record = check_writable_file(record, option="--record")
        scenario = dataclasses.replace(
            scenario, visualization=dataclasses.replace(scenario.visualization, record=True))
    results_path = out / "results.json"

    if model is None and occupancy_cache is None:
        occupancy_cache = occupancy_cache_dir()
    from ..systems.profiling import EventProfiler

    profiler = EventProfiler()
    start = time.perf_counter()
    built = build_diagram(scenario, model=model, profiler=profiler)
    held.append(built)
    simulator = make_simulator(built, scenario=scenario)
    build_seconds = time.perf_counter() - start
    session = scenario.session
    coordinator, belief = built.coordinator, built.belief
    context = simulator.get_mutable_context()
    coordinator_context = coordinator.GetMyContextFromRoot(context)
    belief_context = belief.GetMyContextFromRoot(context)

    start = time.perf_counter()
    truth = reachable_ground_truth(built.profile, SPACE.grid(16))
    bank_key = getattr(built.model, "key", None)  # a ReferenceBank (references.enabled)
    estimator = PosteriorOccupancy(built.model, cache_dir=occupancy_cache, progress=progress, log=log)
    truth_seconds = time.perf_counter() - start
    log(f"participant {built.participant}; true reachable volume {volume_fraction(truth):.3f} of Q")
    kind = "presentable candidates" if scenario.pool.presentable_only else "candidates"
    log(f"model: {built.model.num_embeddings} embeddings; pool: {built.pool.size} {kind} "
        f"({scenario.pool.grid_n}^4 grid); built in {build_seconds:.1f} s")
    bc = built.belief.config
    log(f"belief: {bc.acquisition} queries, lapse {bc.lapse:g}" + (f" ({bc.lapse_mode})" if bc.lapse else ""))

    text_prior_info = None
    if scenario.participant.description:  # start from the text prior (reach_drake.priors)
        from ..priors import text_prior

        tp = text_prior(built.model, scenario.participant.description)
        belief.set_log_weights(belief_context, tp.logits)
        text_prior_info = tp.summary()
        log(f"text prior from {scenario.participant.description!r}: "
            f"{[c['condition'] for c in tp.estimate.conditions] or 'no condition (uniform)'}; "
            f"{text_prior_info['effective_members']:.0f} effective members")
    weights0 = belief.weights(belief_context)
    ious = [float(iou(estimator.occupancy(weights0), truth))]
    results = {
        "trials": [],
        "iou": ious,
        "final_iou": ious[0],
        "real_time_factor": None,
        "participant": built.participant,
        "true_volume": volume_fraction(truth),
        "model": {"checkpoint": scenario.model, "embeddings": built.model.num_embeddings,
                  "references": None if bank_key is None else {
                      "members": built.model.num_embeddings - built.model.num_latent,
                      "key": bank_key,
                      "sources": sorted(set(built.model.names))}},
        "pool": {"size": built.pool.size, "grid_n": scenario.pool.grid_n},
        # the belief as built (references.acquisition replaces belief.acquisition while
        # the references are in the bank; belief.lapse_real / belief.lapse_mode_real
        # replace belief.lapse / belief.lapse_mode for a real participant)
        "belief": {"acquisition": bc.acquisition, "lapse": bc.lapse, "lapse_mode": bc.lapse_mode},
        "num_queries": session.num_queries,
        "observed": 0,
        "unpresented": 0,
        "done": False,
        "end_reason": None,
        "recording": None,
        "scenario_yaml": yaml_dump_typed(scenario),
        "complete": False,
        "progress": {"done": 0, "total": session.num_queries},
        "text_prior": text_prior_info,
    }

    def write():
        results["wall_time_s"] = time.perf_counter() - wall_start
        results["progress"] = {"done": results["observed"], "total": session.num_queries}
        atomic_write_json(results_path, results)

    write()
    # Simulate in chunks shorter than any trial that ends with an observation (the
    # Panda's shortest motion plus the shortest reach), so the posterior read after a
    # chunk is the one right after that trial: exact, and cheaper than a per-step
    # monitor.
    chunk = 5 * session.period
    if built.meshcat_visualizer is not None and scenario.visualization.record:
        built.meshcat_visualizer.StartRecording(set_transforms_while_recording=False)
    sim_wall = sim_cpu = 0.0
    start, cpu = time.perf_counter(), time.process_time()
    simulator.Initialize()
    sim_wall += time.perf_counter() - start
    sim_cpu += time.process_time() - cpu
    seen, last_change = 0, 0.0
    bar = tqdm(total=session.num_queries, desc="calibrate", unit="query", disable=not progress,
               file=sys.stderr)
    while not coordinator.done(coordinator_context):
        start, cpu = time.perf_counter(), time.process_time()
        simulator.AdvanceTo(context.get_time() + chunk)
        sim_wall += time.perf_counter() - start
        sim_cpu += time.process_time() - cpu
        n = coordinator.num_trials(coordinator_context)
        if n == seen:
            if context.get_time() - last_change > QUERY_SECONDS_LIMIT:
                raise RuntimeError(
                    f"no trial finished within {QUERY_SECONDS_LIMIT} s of simulated time (phase "
                    f"{coordinator.phase(coordinator_context)!r} at t = {context.get_time():.2f} s)")
            continue
        last_change = context.get_time()
        trials = coordinator.trials(coordinator_context)
        new = trials[seen:n]
        if sum(t["observed"] for t in new) > 1:
            raise RuntimeError("two observed trials ended within one chunk; lower session.period")
        w = belief.weights(belief_context)
        for trial in new:
            trial["posterior_entropy"] = _categorical_entropy(w)
            # The participant's static ground truth at the query (the judged outcome
            # can differ near the boundary: sensor noise, tolerance, dynamics).
            trial["ground_truth"] = int(reachable_ground_truth(built.profile, np.array([trial["query"]]))[0])
            results["trials"].append(trial)
            ious.append(float(iou(estimator.occupancy(w), truth)) if trial["observed"] else ious[-1])
            if trial["observed"]:
                bar.update(1)
        seen = n
        results["final_iou"] = ious[-1]
        results["observed"] = coordinator.num_observations(coordinator_context)
        results["unpresented"] = sum(not t["observed"] for t in results["trials"])
        results["sim_time_s"] = context.get_time()
        results["sim_wall_time_s"] = sim_wall
        results["real_time_factor"] = context.get_time() / sim_wall
        # CPU time of this process inside AdvanceTo: what an unshared core would give.
        results["cpu_real_time_factor"] = context.get_time() / max(sim_cpu, 1e-9)
        results["done"] = coordinator.done(coordinator_context)
        write()
    bar.close()
    # A session can also end between trials (no eligible candidate left to ask).
    results["done"] = coordinator.done(coordinator_context)
    results["end_reason"] = coordinator.end_reason(coordinator_context)
    log(f"session ended: {results['end_reason']}")
    from ..start_check import summary as start_summary
    from ..start_check import warning as start_warning

    # where the attempts started (the measured posture against rest: a wedged arm)
    results["start_check"] = start_summary([t.get("start_from_rest_rad") for t in results["trials"]])
    warning = start_warning(results["start_check"], "calibration session")
    if warning:
        log(warning)

    if record is not None:
        try:
            path = save_recording(built.meshcat_visualizer, built.meshcat, record)
        except OSError as e:  # e.g. the disk filled up since the check
            results["done"] = False
            results["error"] = f"--record {record} could not be written: {e.strerror or e}"
            write()
            raise UserError(f"{results['error']} (the session's results are in {results_path})") from None
        results["recording"] = str(path)
        log(f"recording: {path} ({path.stat().st_size / 1e6:.1f} MB)")

    observations = [(t["query"], t["outcome"]) for t in results["trials"] if t["observed"]]
    overhead = measure_belief_overhead(built.pool, belief.config, observations, period=session.period)
    overhead["in_session_handler_ms"] = profiler.median_ms("belief_update")
    overhead["planner_select_ms"] = profiler.median_ms("planner_select")
    results["belief_overhead"] = overhead
    if estimator.save():
        log(f"cached the occupancy of {int(estimator._have.sum())} embeddings in {estimator.cache_file}")
    results["iou_wall_time_s"] = estimator.seconds + truth_seconds
    results["occupancy_cache"] = None if estimator.cache_file is None else str(estimator.cache_file)
    results["build_time_s"] = build_seconds
    results["complete"] = bool(results["done"])
    write()

    rtf = results["real_time_factor"]
    log(f"{results['observed']} outcomes in {len(results['trials'])} trials "
        f"({results['unpresented']} not presented); IoU {ious[0]:.3f} -> {ious[-1]:.3f}")
    log(f"real-time factor {rtf:.1f}x ({results['sim_time_s']:.1f} s simulated in "
        f"{sim_wall:.1f} s wall, {sim_cpu:.1f} s CPU: {results['cpu_real_time_factor']:.1f}x per CPU "
        f"second); IoU evaluation {results['iou_wall_time_s']:.1f} s, build "
        f"{build_seconds:.1f} s, total {results['wall_time_s']:.1f} s)")
    if overhead.get("observations"):
        log(f"BeliefSystem update in a Diagram: {overhead['diagram_update_ms']:.3f} ms per observation "
            f"(event tick {overhead['diagram_tick_with_update_ms']:.3f} ms vs idle "
            f"{overhead['diagram_idle_tick_ms']:.3f} ms; handler {overhead['diagram_handler_ms']:.3f} ms); "
            f"library Belief.update: {overhead['library_update_ms']:.3f} ms; "
            f"same posterior: {overhead['same_posterior']}")
        log(f"QueryPlanner selection: {overhead['planner_select_ms']:.1f} ms per query")
    log(f"results: {results_path}" + ("" if record is None else f"; recording: {record}"))
    return results


def run(args) -> int:
    import dataclasses

    from ..results import UserError, check_writable_file, prepare_out_dir

    if args.queries is not None:
        from ..systems.coordinator import MAX_QUERIES  # the most outcomes a session's state holds

        if args.queries > MAX_QUERIES:  # refused before anything is created (< 1: validate's rule)
            raise UserError(f"--queries {args.queries} is more than {MAX_QUERIES} (the most "
                            "outcomes a session's state holds)")
    # outputs next: nothing is loaded or simulated for an --out or --record that cannot
    # be written
    prepare_out_dir(args.out)
    if args.record is not None:
        check_writable_file(args.record, option="--record")

    from ..latent import load_model
    from ..scenario import DEFAULT_SCENARIO_FILE, load_scenario

    # No silent fallback: the default scenario is the installed diagrams/calibration.yaml
    # and a missing file is an error (load_scenario names it).
    scenario = load_scenario(filename=args.scenario if args.scenario is not None else DEFAULT_SCENARIO_FILE)
    try:
        if args.data_dir is not None:  # (before the spec: a real:PATH.mat names its own folder)
            scenario.participant = dataclasses.replace(scenario.participant, data_dir=str(args.data_dir.absolute()))
        if args.participant is not None:
            scenario.participant = parse_participant(args.participant, scenario.participant)
        if args.queries is not None:
            scenario.session = dataclasses.replace(scenario.session, num_queries=args.queries)
        if args.model is not None:
            scenario.model = str(args.model)
        if args.references:
            scenario.references = dataclasses.replace(scenario.references, enabled=True)
        if args.no_references:
            scenario.references = dataclasses.replace(scenario.references, enabled=False,
                                                      for_real_participants=False)
        if args.describe is not None:
            scenario.participant = dataclasses.replace(scenario.participant, description=args.describe)
        try:
            scenario.validate()
        except ValueError as e:
            if args.queries is not None and "num_queries" in str(e):
                raise ValueError(f"--queries {args.queries}: {e}") from None
            raise
        model = load_model(scenario.model)
    except UserError:
        raise
    except (ValueError, FileNotFoundError) as e:
        raise UserError(str(e)) from None
    cache = occupancy_cache_dir()  # keyed by the decoded embeddings' content
    try:
        run_session(scenario, out=args.out, model=model, record=args.record,
                    progress=not args.no_progress, occupancy_cache=cache)
    except UserError:
        raise
    except (ValueError, FileNotFoundError) as e:  # e.g. a bad references file
        raise UserError(str(e)) from None
    return 0
