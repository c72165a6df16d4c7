"""Reference envelopes from real joint-angle data: loading, one-class SVM, grid metrics.

The real users of the benchmarks are the learning-rom recordings of Keyvanian, Johnson
and Figueroa, "Learning Realistic Joint Space Boundaries for Range of Motion Analysis of
Healthy and Impaired Human Arms", IEEE Humanoids 2023 (public repository
penn-figueroa-lab/learning-rom, folder ``solved_angles/2023-04-01``). Each ``.mat`` file
holds one matrix named like the file, one row per motion-capture frame, seven columns in
degrees in the toolbox order ``ShRot, ShAA, ShFE, ElFE, ElPS, WrFE, WrDev``
(``ROM_toolbox_23s/solve_raw2ROM.m``: "7DoF order : ShRot, ShAA, ShFE, ElFE, ElPS, WrFE,
WrDev"). Recordings converted from elsewhere may stop after the first four columns, the
only ones this package reads (:data:`MIN_COLUMNS`).

As in the paper (Sec. V, "one-class SVM envelopes fit to the data ... as calibrated
reference envelopes"), a recording becomes a reference envelope through a one-class SVM
(:func:`fit_envelope`); envelopes are compared on the n^4 grid of
:data:`reach_drake.space.SPACE` with :func:`iou`, :func:`count_islands` and
:func:`volume_fraction`.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .results import InputFileError, MissingInputError
from .space import DEFAULT_GRID_N, JOINT_NAMES, NUM_JOINTS, SPACE, JointSpace

#: Column of each toolbox angle in a learning-rom matrix (``solve_raw2ROM.m``).
LEARNING_ROM_COLUMNS: dict[str, int] = {
    "ShRot": 0,
    "ShAA": 1,
    "ShFE": 2,
    "ElFE": 3,
    "ElPS": 4,
    "WrFE": 5,
    "WrDev": 6,
}

#: A matrix may stop after the toolbox's first four columns (ShRot, ShAA, ShFE, ElFE): the
#: forearm and wrist angles after them are not used.
MIN_COLUMNS = 1 + max(LEARNING_ROM_COLUMNS[c] for c in ("ShRot", "ShAA", "ShFE", "ElFE"))

#: Toolbox angle that feeds each package joint (see :mod:`reach_drake.space`).
JOINT_SOURCES: dict[str, str] = {
    "shoulder_abduction": "ShAA",
    "shoulder_flexion": "ShFE",
    "shoulder_rotation": "ShRot",
    "elbow_flexion": "ElFE",
}

#: Sign applied to each package joint of a LEFT-arm recording to bring it into the
#: right-arm convention of :mod:`reach_drake.space`. All +1, because:
#:
#: * the toolbox already mirrors the left arm: ``functions/extractAngKin.m`` builds the
#:   left hip, sternum, shoulder and elbow frames as the mirror images of the right-arm
#:   ISB frames ("Bones Frames based on ISB recommendation: Right arm mirrored", with the
#:   x axes pointing backwards and the sternum/shoulder z axes pointing left), so the
#:   relative Euler angles it stores are anatomical (flexion, abduction, internal
#:   rotation positive on both sides);
#: * the data agree. 1st-99th percentiles [deg] of Subject 1's healthy LEFT arm vs
#:   Subject 0's healthy RIGHT arm (Active files): ShAA 16..152 vs 27..148, ShFE
#:   -72..184 vs -22..159, ShRot -62..108 vs -23..91, ElFE -5..149 vs -3..120. Every
#:   joint spans the same side of zero on both arms (means 27 vs 29 deg rotation, 63 vs
#:   51 deg abduction); a joint recorded with the opposite sign would show a mirrored
#:   range (e.g. rotation -108..62), and a negated elbow would be mostly negative.
LEFT_ARM_MIRROR: dict[str, float] = {name: 1.0 for name in JOINT_NAMES}

#: ``ROM_<subject>_<healthy|impaired><L|R>_<task>``. The learning-rom files name their
#: subjects ``Subject0``, ``Subject1``...; any identifier without an underscore (letters,
#: digits, ``-``) is accepted, so another dataset converted to this format may name its
#: people as it likes (``ROM_P07_impairedL_Active``). The subject is the person: a
#: subject's other arms are left out together in the leave-one-subject-out benchmarks.
_NAME_PATTERN = re.compile(
    r"^ROM_(?P<subject>[A-Za-z0-9-]+)_(?P<condition>healthy|impaired)(?P<side>[LR])_(?P<task>\w+)$"
)


def parse_recording_name(stem: str) -> dict[str, str] | None:
    """The parts of a learning-rom file stem (``subject``, ``condition``, ``side``,
    ``task``), e.g. ``"ROM_Subject1_healthyL_Active"`` -> ``{"subject": "Subject1", ...}``;
    None when the stem does not follow ``ROM_<subject>_<healthy|impaired><L|R>_<task>``
    (``<subject>``: letters, digits and ``-``, e.g. ``Subject1`` or ``P07``)."""
    m = _NAME_PATTERN.match(stem)
    return None if m is None else m.groupdict()


@dataclass(frozen=True)
class RomRecording:
    """One learning-rom recording in the package's joint order and units.

    Attributes:
        name: file stem, e.g. ``"ROM_Subject1_healthyL_Active"``.
        subject: e.g. ``"Subject1"``.
        condition: ``"healthy"`` or ``"impaired"`` (brace emulating hemiplegia).
        side: ``"R"`` or ``"L"``, the arm recorded (left arms are already in the
            right-arm convention, see :data:`LEFT_ARM_MIRROR`).
        task: e.g. ``"Active"``.
        q: (M, 4) joint angles [rad] in :data:`~reach_drake.space.JOINT_NAMES` order.
        n_dropped_nan: frames dropped because a used angle was NaN or infinite.
        fingerprint: :func:`recording_fingerprint` of the file's matrix: the same for
            the same recorded frames under any file name or folder, so a reference fitted
            from this recording is recognised as this person's even when another
            dataset reuses the name ``SubjectN`` (see
            :func:`reach_drake.references.own_subjects`).
    """

    name: str
    subject: str
    condition: str
    side: str
    task: str
    q: np.ndarray = field(repr=False)
    n_dropped_nan: int = 0
    fingerprint: str = ""


def recording_fingerprint(raw: np.ndarray) -> str:
    """A short hash (16 hex digits of SHA-256) of a recording's matrix as stored in its
    file (every column, in degrees, NaNs included, as float64): independent of the file
    name, of the MATLAB file's other contents and of how this package converts the
    angles, so it stays valid when the loader changes."""
    import hashlib

    a = np.ascontiguousarray(raw, dtype=np.float64)
    h = hashlib.sha256(str(a.shape).encode())
    h.update(a.tobytes())
    return h.hexdigest()[:16]


def load_learning_rom(path: str | Path) -> RomRecording:
    """Read one learning-rom ``.mat`` file (see module docstring for the format).

    Columns are mapped by name (:data:`LEARNING_ROM_COLUMNS` -> :data:`JOINT_SOURCES`),
    converted to radians and, for left arms, multiplied by :data:`LEFT_ARM_MIRROR`.
    Frames with a non-finite value in one of the four used columns are dropped and
    counted in ``n_dropped_nan`` (the wrist and forearm columns are not used, so a NaN
    there keeps the frame).

    Raises (both :class:`~reach_drake.results.UserError`, message naming the file):
        MissingInputError (a FileNotFoundError): the file does not exist.
        InputFileError (a ValueError): the name does not follow ``ROM_<subject>_
            <healthy|impaired><L|R>_<task>.mat``, the file is not a readable MATLAB file,
            holds no 2-D numeric matrix, the matrix has neither the 7 toolbox columns nor
            at least their first :data:`MIN_COLUMNS` (the ones used), or every frame is NaN.
    """
    import scipy.io

    path = Path(path)
    if not path.is_file():
        raise MissingInputError(f"learning-rom file not found: {path}")
    if path.suffix.lower() != ".mat":
        raise InputFileError(f"{path}: not a .mat file (suffix {path.suffix!r})")
    m = parse_recording_name(path.stem)
    if m is None:
        raise InputFileError(
            f"{path}: file name must look like ROM_Subject1_healthyL_Active.mat "
            "(ROM_<subject>_<healthy|impaired><L|R>_<task>, <subject> letters, digits or -) "
            "so the person, condition and arm side are known"
        )
    try:
        content = scipy.io.loadmat(path)
    except Exception as e:  # scipy raises several types for non-MATLAB content
        raise InputFileError(f"{path}: not a readable MATLAB .mat file ({e})") from None
    raw = _pick_matrix(content, path)
    if not MIN_COLUMNS <= raw.shape[1] <= len(LEARNING_ROM_COLUMNS):
        raise InputFileError(
            f"{path}: matrix has {raw.shape[1]} columns; expected "
            f"{len(LEARNING_ROM_COLUMNS)} ({', '.join(LEARNING_ROM_COLUMNS)}), or at least "
            f"the first {MIN_COLUMNS} of them in that order"
        )
    cols = [LEARNING_ROM_COLUMNS[JOINT_SOURCES[j]] for j in JOINT_NAMES]
    deg = raw[:, cols]
    finite = np.all(np.isfinite(deg), axis=1)
    if not finite.any():
        raise InputFileError(f"{path}: all {raw.shape[0]} frames are NaN in the used columns")
    q = np.deg2rad(deg[finite])
    if m["side"] == "L":
        q = q * np.array([LEFT_ARM_MIRROR[j] for j in JOINT_NAMES])
    return RomRecording(
        name=path.stem,
        subject=m["subject"],
        condition=m["condition"],
        side=m["side"],
        task=m["task"],
        q=q,
        n_dropped_nan=int((~finite).sum()),
        fingerprint=recording_fingerprint(raw),
    )


# (resolved path, size, mtime in ns) -> fingerprint, or None for a file that is not a
# readable recording: a study's sessions ask about the same folder once per participant
_FOLDER_PRINTS: dict[tuple[str, int, int], str | None] = {}


def folder_fingerprints(folder: str | Path) -> list[str]:
    """:func:`recording_fingerprint` of every readable recording in ``folder`` (files that
    are not readable recordings are skipped: this only asks which data the folder holds).
    Each file is read once per process while its size and modification time stay the same."""
    out = []
    for f in sorted(Path(folder).glob("*.mat")):
        try:
            st = f.stat()
        except OSError:
            continue
        k = (str(f.resolve()), st.st_size, st.st_mtime_ns)
        if k not in _FOLDER_PRINTS:
            try:
                _FOLDER_PRINTS[k] = load_learning_rom(f).fingerprint
            except InputFileError:
                _FOLDER_PRINTS[k] = None
        if _FOLDER_PRINTS[k] is not None:
            out.append(_FOLDER_PRINTS[k])
    return out


def _pick_matrix(content: dict, path: Path) -> np.ndarray:
    """The matrix named like the file, else the only 2-D numeric variable."""
    variables = {k: v for k, v in content.items() if not k.startswith("__")}
    if path.stem in variables:
        chosen = variables[path.stem]
    else:
        numeric = [
            v for v in variables.values()
            if isinstance(v, np.ndarray) and v.ndim == 2 and np.issubdtype(v.dtype, np.number)
        ]
        if len(numeric) != 1:
            raise InputFileError(
                f"{path}: no matrix named {path.stem!r} and {len(numeric)} other 2-D numeric "
                f"variables (found {sorted(variables)})"
            )
        chosen = numeric[0]
    if not (isinstance(chosen, np.ndarray) and chosen.ndim == 2
            and np.issubdtype(chosen.dtype, np.number)):
        raise InputFileError(f"{path}: variable {path.stem!r} is not a 2-D numeric matrix")
    if chosen.shape[0] == 0:
        raise InputFileError(f"{path}: matrix {path.stem!r} has no rows")
    return np.asarray(chosen, dtype=float)


def check_data_dir(folder: str | Path, *, option: str = "--data-dir",
                   validate: bool = False) -> list[Path]:
    """The ``*.mat`` files of a learning-rom folder, sorted by name, checked before any
    expensive work.

    Raises :class:`~reach_drake.results.MissingInputError` when ``folder`` does not exist
    and :class:`~reach_drake.results.InputFileError` when it is a file or holds no
    ``.mat`` file; with ``validate``, every file is also read
    (:func:`load_learning_rom`) and the first bad one raises its InputFileError, which
    names it. Messages start with ``option`` and name the folder or file.
    """
    folder = Path(folder)
    if not folder.exists():
        raise MissingInputError(
            f"{option} {folder} does not exist (learning-rom recordings: clone "
            "penn-figueroa-lab/learning-rom and pass its solved_angles/2023-04-01 folder)")
    if not folder.is_dir():
        raise InputFileError(f"{option} {folder} is a file, not a folder of .mat recordings")
    files = sorted(folder.glob("*.mat"))
    if not files:
        raise InputFileError(f"{option} {folder}: no .mat files in the folder")
    if validate:
        for f in files:
            try:
                load_learning_rom(f)
            except InputFileError as e:
                raise InputFileError(f"{option}: {e}") from None
    return files


def load_learning_rom_dir(folder: str | Path, *, option: str = "--data-dir") -> list[RomRecording]:
    """All ``*.mat`` recordings in ``folder``, sorted by file name.

    Raises :class:`~reach_drake.results.MissingInputError` (a ``FileNotFoundError``) if the
    folder does not exist and :class:`~reach_drake.results.InputFileError` (a
    ``ValueError``) if it holds no ``.mat`` file or one of them is bad (see
    :func:`check_data_dir` and :func:`load_learning_rom`); the message names it.
    """
    return [load_learning_rom(f) for f in check_data_dir(folder, option=option)]


def read_learning_rom_dir(folder: str | Path, *, option: str = "--data-dir"
                          ) -> tuple[list[RomRecording], dict[str, str]]:
    """The readable recordings of ``folder`` (sorted by file name) and {file stem: error}
    for the ``.mat`` files that are not (each error names its file): a study leaves a bad
    file out with its reason instead of refusing the whole folder.

    Raises as :func:`check_data_dir` for the folder itself, and
    :class:`~reach_drake.results.InputFileError` when no file in it is readable (the
    message lists every file's error).
    """
    recs, bad = [], {}
    for f in check_data_dir(folder, option=option):
        try:
            recs.append(load_learning_rom(f))
        except InputFileError as e:  # (MissingInputError too: a folder named like a .mat file)
            bad[f.stem] = str(e)
    if not recs:
        raise InputFileError(f"{option} {folder}: no readable recording (" + "; ".join(bad.values()) + ")")
    return recs, bad


# ---------------------------------------------------------------- one-class SVM
DEFAULT_DATA_DIR = Path("../shared/data/learning_rom")
"""Where the commands look for learning-rom recordings by default (relative paths resolve
against the working directory)."""

DATA_DIR_ENV = "REACH_DRAKE_DATA_DIR"
"""Environment variable naming the learning-rom folder (overrides the default search)."""


def default_data_dir() -> Path:
    """The learning-rom folder to use when none is given, wherever the command runs:
    ``$REACH_DRAKE_DATA_DIR`` when set; else :data:`DEFAULT_DATA_DIR` of the working
    directory when it exists (running from the repository); else the same path beside the
    source checkout this package was imported from (an editable install run from another
    folder) when it exists; else :data:`DEFAULT_DATA_DIR` itself, so the error names it."""
    env = os.environ.get(DATA_DIR_ENV)
    if env:
        return Path(env)
    if DEFAULT_DATA_DIR.is_dir():
        return DEFAULT_DATA_DIR
    checkout = Path(__file__).resolve().parents[1] / DEFAULT_DATA_DIR
    if checkout.is_dir():
        return checkout.resolve()
    return DEFAULT_DATA_DIR

DEFAULT_NU = 0.02
"""Default nu: upper bound on the fraction of frames treated as outliers (marker noise,
Euler-angle flips), and lower bound on the fraction of support vectors."""

DEFAULT_MAX_SAMPLES = 5000


@dataclass
class Envelope:
    """A reference envelope: a one-class SVM on joint angles normalised to the space box.

    Attributes:
        name: what it was fitted to (e.g. the recording name).
        svm: the fitted ``sklearn.svm.OneClassSVM``.
        space: the joint space whose box normalises the angles.
        nu, gamma: the SVM hyper-parameters actually used (gamma in normalised units).
        n_train: number of frames the SVM was fitted on.
    """

    name: str
    svm: object = field(repr=False)
    space: JointSpace = field(repr=False)
    nu: float
    gamma: float
    n_train: int
    _occupancy: dict = field(default_factory=dict, repr=False)

    def decision(self, q) -> np.ndarray:
        """Signed SVM decision values (M,) at configurations q (M, 4) [rad]; >= 0 inside."""
        q = np.asarray(q, dtype=float)
        if q.ndim != 2 or q.shape[1] != NUM_JOINTS:
            raise ValueError(f"q must have shape (M, {NUM_JOINTS}); got {q.shape}")
        return self.svm.decision_function(self.space.normalize(q))

    def occupancy(self, n: int = DEFAULT_GRID_N) -> np.ndarray:
        """Boolean occupancy (n^4,) on ``space.grid(n)`` (C order): decision >= 0."""
        if n not in self._occupancy:
            self._occupancy[n] = self.decision(self.space.grid(n)) >= 0
        return self._occupancy[n].copy()


def median_gamma(x: np.ndarray, *, max_points: int = 2000, seed: int = 0) -> float:
    """RBF gamma from the median heuristic: ``1 / median(||x_a - x_b||^2)``.

    The kernel ``exp(-gamma d^2)`` then falls to 1/e at the median pairwise distance of
    the data, a scale-free choice with no per-subject tuning. Uses at most
    ``max_points`` points (deterministic subsample).
    """
    from scipy.spatial.distance import pdist

    x = np.asarray(x, dtype=float)
    if x.shape[0] > max_points:
        x = x[np.random.default_rng(seed).choice(x.shape[0], max_points, replace=False)]
    d2 = pdist(x, "sqeuclidean")
    med = float(np.median(d2))
    if not med > 0:
        raise ValueError("cannot choose gamma: all points coincide")
    return 1.0 / med


def fit_envelope(
    q,
    *,
    nu: float = DEFAULT_NU,
    gamma: float | str = "median",
    max_samples: int = DEFAULT_MAX_SAMPLES,
    seed: int = 0,
    name: str = "envelope",
    space: JointSpace = SPACE,
) -> Envelope:
    """Fit a one-class SVM (RBF kernel) reference envelope to joint angles q (M, 4) [rad].

    Angles are normalised to the box of ``space`` (:meth:`JointSpace.normalize`) so the
    four joints count alike. Recordings longer than ``max_samples`` frames are subsampled
    uniformly at random with ``seed`` (consecutive mocap frames are nearly identical, and
    libsvm's cost grows quadratically with the number of points).

    Hyper-parameters are fixed rules, never tuned per subject:

    * ``nu`` (default 0.02): the fraction of frames allowed outside the envelope, i.e.
      the expected share of tracking glitches at the fringe of an active ROM recording.
    * ``gamma``: ``"median"`` (default, :func:`median_gamma` on the normalised data),
      or a number in normalised units (1 / (box fraction)^2).

    Raises ``ValueError`` for a bad shape, non-finite angles, too few frames or bad
    hyper-parameters.
    """
    from sklearn.svm import OneClassSVM

    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != NUM_JOINTS:
        raise ValueError(f"q must have shape (M, {NUM_JOINTS}); got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"q has non-finite values (row {int(np.argwhere(~np.isfinite(q))[0, 0])})")
    who = "" if name == "envelope" else f"{name}: "  # a recording's errors name it
    if q.shape[0] < 10:
        raise ValueError(f"{who}need at least 10 frames to fit an envelope; got {q.shape[0]}")
    if not 0 < nu <= 1:
        raise ValueError(f"nu must be in (0, 1]; got {nu}")
    if int(max_samples) != max_samples or max_samples < 10:
        raise ValueError(f"max_samples must be an integer >= 10; got {max_samples!r}")
    x = space.normalize(q)
    if x.shape[0] > max_samples:
        rng = np.random.default_rng(seed)
        x = x[np.sort(rng.choice(x.shape[0], int(max_samples), replace=False))]
    if isinstance(gamma, str):
        if gamma != "median":
            raise ValueError(f"gamma must be a positive number or 'median'; got {gamma!r}")
        try:
            gamma_value = median_gamma(x, seed=seed)
        except ValueError as e:  # every frame at one posture
            raise ValueError(f"{who}{e}") from None
    else:
        gamma_value = float(gamma)
        if not (np.isfinite(gamma_value) and gamma_value > 0):
            raise ValueError(f"gamma must be a positive number or 'median'; got {gamma!r}")
    svm = OneClassSVM(kernel="rbf", nu=nu, gamma=gamma_value).fit(x)
    return Envelope(name=name, svm=svm, space=space, nu=float(nu), gamma=gamma_value,
                    n_train=int(x.shape[0]))


# --------------------------------------------------------------------- metrics
def fit_envelopes(recordings, **kwargs) -> tuple[list, dict[str, str]]:
    """:func:`fit_envelope` of every :class:`RomRecording` that gives one (``kwargs`` go to
    it), and {name: error} for those that do not: too few frames, or every frame at one
    posture (its ValueError, which names the recording). A study leaves such an arm out
    with its reason instead of ending on it."""
    envs, skipped = [], {}
    for r in recordings:
        try:
            envs.append(fit_envelope(r.q, name=r.name, **kwargs))
        except ValueError as e:
            skipped[r.name] = str(e)
    return envs, skipped


def iou(a, b) -> float:
    """Intersection over union of two boolean occupancy arrays of the same shape.

    Two empty sets are identical, so their IoU is 1.0. Raises ``ValueError`` on a shape
    mismatch.
    """
    a = np.asarray(a, dtype=bool)
    b = np.asarray(b, dtype=bool)
    if a.shape != b.shape:
        raise ValueError(f"occupancy shapes differ: {a.shape} vs {b.shape}")
    union = np.count_nonzero(a | b)
    if union == 0:
        return 1.0
    return float(np.count_nonzero(a & b) / union)


def volume_fraction(occ) -> float:
    """Fraction of grid cells that are occupied."""
    occ = np.asarray(occ, dtype=bool)
    if occ.size == 0:
        raise ValueError("occupancy is empty (size 0)")
    return float(occ.mean())


def _as_grid(occ, n: int) -> np.ndarray:
    occ = np.asarray(occ, dtype=bool)
    shape = (n,) * NUM_JOINTS
    if occ.shape == (n**NUM_JOINTS,):
        return occ.reshape(shape)
    if occ.shape == shape:
        return occ
    raise ValueError(f"occupancy must have shape ({n**NUM_JOINTS},) or {shape}; got {occ.shape}")


def count_islands(occ, n: int = DEFAULT_GRID_N) -> int:
    """Connected components of occupied cells on the 4-D grid (face connectivity).

    Two cells are neighbours when they differ by one step in one joint (2 * 4
    neighbours). ``occ`` is flat (n^4,) in C order or shaped (n, n, n, n). An empty grid
    has 0 islands.
    """
    return _label(occ, n)[1]


def _label(occ, n: int):
    """Face-connected components of the occupied cells: (labels, count)."""
    from scipy import ndimage

    structure = ndimage.generate_binary_structure(NUM_JOINTS, 1)
    labels, count = ndimage.label(_as_grid(occ, n), structure=structure)
    return labels, int(count)


def largest_island_fraction(occ, n: int = DEFAULT_GRID_N) -> float:
    """Share of the occupied cells in the largest island (:func:`count_islands`); 0 if empty."""
    labels, count = _label(occ, n)
    if not count:
        return 0.0
    sizes = np.bincount(labels.ravel())[1:]
    return float(sizes.max() / sizes.sum())


def count_islands_batch(occ, n: int = DEFAULT_GRID_N) -> np.ndarray:
    """:func:`count_islands` for each row of a batch (B, n^4) or (B, n, n, n, n) -> (B,)."""
    occ = np.asarray(occ, dtype=bool)
    if occ.ndim not in (2, NUM_JOINTS + 1):
        raise ValueError(f"batch occupancy must be (B, n^4) or (B, n, n, n, n); got {occ.shape}")
    return np.array([count_islands(o, n) for o in occ], dtype=int)


def top_mass(w: np.ndarray, mass: float = 0.999) -> np.ndarray:
    """Indices of the highest weights of ``w`` that together carry ``mass`` of its sum."""
    w = np.asarray(w, dtype=float)
    order = np.argsort(-w, kind="stable")
    k = int(np.searchsorted(np.cumsum(w[order]), mass * w.sum()) + 1)
    return order[: min(k, len(w))]


def weighted_vote(w: np.ndarray, bits: np.ndarray, n_cells: int, *, chunk: int = 512) -> np.ndarray:
    """``sum_i w_i occ_i >= 0.5`` (weights normalised) over bit-packed occupancy rows
    ``bits`` (K, n_cells / 8), unpacked ``chunk`` rows at a time."""
    return weighted_fraction(w, bits, n_cells, chunk=chunk) >= 0.5


def weighted_fraction(w: np.ndarray, bits: np.ndarray, n_cells: int, *, chunk: int = 512) -> np.ndarray:
    """``sum_i w_i occ_i`` (weights normalised; float32 (n_cells,)) over bit-packed rows."""
    w = np.asarray(w, dtype=float)
    wt = (w / w.sum()).astype(np.float32)
    acc = np.zeros(n_cells, dtype=np.float32)
    for s in range(0, len(wt), chunk):
        acc += wt[s:s + chunk] @ np.unpackbits(bits[s:s + chunk], axis=1, count=n_cells).astype(np.float32)
    return acc


def systematic_resample(w: np.ndarray, k: int) -> np.ndarray:
    """``k`` indices drawn from weights ``w`` by systematic resampling (one offset of 1/2:
    deterministic, each index appears floor or ceil of k w_i / sum w times)."""
    w = np.asarray(w, dtype=float)
    c = np.cumsum(w / w.sum())
    c[-1] = 1.0
    return np.searchsorted(c, (np.arange(k) + 0.5) / k)


def expected_iou_levels(w: np.ndarray, bits: np.ndarray, n_cells: int, vote: np.ndarray, *,
                        levels: int = 100, mass: float = 0.999, samples: int = 512):
    """The posterior's expected IoU of each level set {vote >= t} of the vote.

    w, bits: the posterior weights of the members and their bit-packed occupancies
    (K, n_cells / 8); vote: sum_i w_i occ_i (n_cells,), e.g. :func:`weighted_fraction`.
    E[IoU(S_t, Z)] is taken over the members carrying ``mass`` of the posterior (their
    weights renormalised), by systematic resampling to ``samples`` members when more carry
    it, for t = j / levels, j = 1 .. levels. Returns (t, expected IoU), each (levels,).
    """
    top = top_mass(w, mass)
    wt = np.asarray(w, dtype=float)[top]
    if len(top) > samples:
        top = top[systematic_resample(wt, samples)]
        wt = np.ones(len(top))
    wt = wt / wt.sum()
    t = np.arange(1, levels + 1) / levels
    # the level bin of each cell: cell c is in S_t, t = j / levels, iff bin[c] >= j
    vote = np.asarray(vote, dtype=float)
    b = np.clip(np.floor(vote * levels + 1e-9).astype(np.int64), 0, levels)  # 0 .. levels
    n_at = np.bincount(b, minlength=levels + 1)  # cells per bin
    size = np.cumsum(n_at[::-1])[::-1]  # size[j] = #cells with bin >= j
    occ = np.unpackbits(bits[top], axis=1, count=n_cells).astype(bool)
    rows, cols = np.nonzero(occ)
    h = np.bincount(rows * (levels + 1) + b[cols], minlength=len(top) * (levels + 1)).reshape(len(top), levels + 1)
    inter = np.cumsum(h[:, ::-1], axis=1)[:, ::-1]  # inter[k, j] = |Z_k and bin >= j|
    z = occ.sum(1)[:, None]
    j = np.arange(1, levels + 1)
    s = size[j][None, :]
    i = inter[:, j]
    union = s + z - i
    e = (wt[:, None] * np.where(union > 0, i / np.maximum(union, 1), 1.0)).sum(0)
    return t, e


def expected_iou_estimate(w: np.ndarray, bits: np.ndarray, n_cells: int, vote: np.ndarray, **kw) -> np.ndarray:
    """The level set {vote >= t} of the posterior vote whose expected IoU under the
    posterior is largest (the decision that maximises expected IoU among level sets of
    the marginal, after Nowozin, "Optimal decisions from probabilistic models: the
    intersection-over-union case", CVPR 2014), instead of the fixed t = 1/2. Ties go to
    the t nearest 1/2. Returns the boolean occupancy (n_cells,)."""
    t, e = expected_iou_levels(w, bits, n_cells, vote, **kw)
    best = np.flatnonzero(e >= e.max() - 1e-12)
    tb = t[best[np.argmin(np.abs(t[best] - 0.5))]]
    return np.asarray(vote, dtype=float) >= tb - 1e-9
