"""Reference users: compositional fits of real envelopes, perturbed into prior members.

The paper's compositional model "provides a compact parametric fit to observed
reachability data while enabling synthesis of new reachability profiles through
parameter perturbation" (Sec. IV-A, Fig. 3 middle). This module does exactly that with
the real recordings at hand: each learning-rom arm's one-class-SVM envelope
(:func:`reach_drake.envelopes.fit_envelope`) is fitted by the compositional field
(:func:`reach_drake.fit.fit_occupancy`, 5 primitives per pair, 3 negative, the box inside
the joint space, f pulled toward the envelope's signed distance so that the belief's
likelihood can use it, see ``REFERENCE_DISTANCE_WEIGHT``), and :func:`reference_bank`
perturbs every fit into many plausible neighbours. The belief can then carry those neighbours next to the latent model's
embeddings (``ours_references`` in ``reach-drake bench active``; ``belief.references``
in a scenario).

Why: generated users are built from ROM tables and a few coupling patterns, and real
joint-space envelopes are much more strongly coupled (they fill 7-29% of their bounding
box, generated users 37-70%). Measured leave-one-subject-out on the four shared arms
(``reach-drake bench active``; a real user's own subject is never among the
references): the best single bank member's IoU rises from 0.30 to 0.47 and the belief's
estimate from 0.127 to 0.332 after 20 queries and from 0.171 to 0.378 after 100 (see the
README, "Reference users").

Perturbation (:func:`perturb`; constants generic, not fitted to any subject): a random
shift of every joint by N(0, 6 deg) (the generator's ``bound_noise_deg``) and stretch by
a log-normal factor (sigma 0.1) about the box centre, applied to the whole field, so the
fitted coupling pattern keeps its shape, and a whole-boundary level shift b ~ N(0, 12
deg) (:data:`DEFAULT_LEVEL_DEG`: the same pattern reaching uniformly further or less far;
the reference fields are distance-like, so b moves the boundary by about b). As with
generated users, perturbations whose 16^4 envelope is empty (< 0.2% of the grid) or in
several pieces are redrawn.

Who is the user's own person (:func:`own_subjects`): the references record their
recordings' fingerprints, so a reference fitted from the user's recording is left out
whatever the file is called, and a person's other arms are left out by ``SubjectN`` only
within the references' own dataset.

The shipped file ``reach_drake/data/references.npz`` holds the fits of the four arms in
``../shared/data/learning_rom`` (Keyvanian et al., IEEE Humanoids 2023; public repository
penn-figueroa-lab/learning-rom), each in two readings (:attr:`Reference.reading`): the
loader's, columns by name, as a new participant's learning-rom file is read; and through
the toolbox's own convention into the package's chain (:mod:`reach_drake.conventions`), as
a recording already converted to this package's convention (another lab's data) reads.
A person's envelope may come in either, so the bank carries the real arms in both: on
the shared arms read by name the second reading costs a little, on the same arms in the
package's convention it is what lets the references help at all (README, "Both readings of
the references"). ``reach-drake references --data-dir DIR --out FILE`` rebuilds it or
builds one from other recordings (``--readings``, ``--reuse``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .field import FieldParams, occupancy_grid
from .space import SPACE, JointSpace

REFERENCES_VERSION = "1.0"
DEFAULT_REFERENCES = Path(__file__).parent / "data" / "references.npz"
DEFAULT_PER_REFERENCE = 500
DEFAULT_SHIFT_DEG = 6.0
"""Default SD of a perturbed copy's per-joint shift [deg] (:func:`perturb`; the
generator's ``bound_noise_deg``)."""
DEFAULT_STRETCH_SIGMA = 0.1
"""Default SD of the log of a perturbed copy's per-joint stretch (:func:`perturb`)."""
DEFAULT_LEVEL_DEG = 12.0
"""Default spread (SD) of the references' whole-boundary level shift (:func:`perturb`
``level_deg``) [deg]: a reference's copies are the recorded person's pattern reaching
uniformly further or less far, as people's limits differ. The value is the SD of a
uniform spread over the decline of mean active shoulder flexion across the adult age
span, about 40 deg (Gill et al., BMC Musculoskelet Disord 21:676, 2020, n = 2,404: -43
deg in men, -40.6 in women from the youngest to the oldest group; abduction -39.5 /
-36.9): 40 / sqrt(12) = 11.5, rounded to 12. Chosen before any benchmark of it ran, but
after a diagnosis on the shared arms showed that shifting the references' boundary
helps their oracle (README, "A level shift of the references"); 0 gives the earlier
bank."""
REFERENCE_DISTANCE_WEIGHT = 0.1
"""``FitSettings.distance_weight`` of the reference fits [1/rad^2]. The belief scores a
member by sigmoid(f / gamma), so f must be distance-like: fitted for their zero level set
alone, the real arms' fields reach a median |f| of 7 rad on the candidate pool (latent
members 0.6 rad, the real users' own first-order signed distance 1.1 rad), and one
wrong-side outcome then costs a reference ~70 nats: after 100 queries the posterior held
no mass on the references even where a reference matched the user far better than the
chosen latent member (IoU 0.60 vs 0.09). With this weight the median |f| is 0.9-1.4 rad
and the fit IoU 0.95 / 0.94 instead of 0.975 / 0.944 (Subject0's arms; chosen once, not
tuned on the benchmark)."""


@dataclass
class Reference:
    """One real arm's compositional fit.

    Attributes:
        name: recording name, e.g. ``"ROM_Subject1_healthyL_Active"``.
        subject: the person, e.g. ``"Subject1"`` (used to leave a person's own arms out).
        params: the fitted field (single, the default 5-per-pair structure).
        fit_iou: IoU of the fit with the recording's SVM envelope on the 16^4 grid.
        fingerprint: the source recording's
            :func:`~reach_drake.envelopes.recording_fingerprint` ("" when unknown: files
            written before it was recorded); see :func:`own_subjects`. For the
            ``"toolbox"`` reading, the fingerprint of a file holding the converted angles
            (:func:`~reach_drake.conventions.converted_fingerprint`).
        reading: how the recording's angles were read: ``"by_name"`` (the loader's
            columns by name, as a participant's file in that format is read) or
            ``"toolbox"`` (through the toolbox's own convention into the package's chain,
            :mod:`reach_drake.conventions`); its name then ends in ``":toolbox"``.
    """

    name: str
    subject: str
    params: FieldParams
    fit_iou: float
    fingerprint: str = ""
    reading: str = "by_name"


_ARRAYS = ("lower", "upper", "weights", "centers", "scales", "rotations", "amplitudes")


def check_readings(readings) -> tuple[str, ...]:
    """``readings`` as a tuple, checked: distinct values of
    :data:`~reach_drake.conventions.READINGS`, at least one; else ``ValueError`` naming them."""
    from .conventions import READINGS

    readings = tuple(readings)
    if not readings or len(set(readings)) != len(readings) or any(r not in READINGS for r in readings):
        raise ValueError(f"readings must be distinct values of {', '.join(READINGS)}; got {list(readings)}")
    return readings


def reading_name(name: str, reading: str) -> str:
    """A reference's name: the recording's, with ``":toolbox"`` for that reading."""
    return name if reading == "by_name" else f"{name}:{reading}"


def fit_references(data_dir, *, seed: int = 0, settings=None, progress: bool = True,
                   log=None, readings=None, reuse=()) -> list[Reference]:
    """Fit every learning-rom recording in ``data_dir`` in each of ``readings`` (default
    both, :data:`~reach_drake.conventions.READINGS`; about 25 s per recording and reading):
    every recording of the first reading in file order, then of the next.

    ``settings``: :class:`~reach_drake.fit.FitSettings`; default: the fit's defaults with
    ``distance_weight = REFERENCE_DISTANCE_WEIGHT``. ``log``: a
    :class:`~reach_drake.results.ResultsRun` that records each fit as it finishes (key: the
    reference's name); fits it already holds are taken from it, not refitted. ``reuse``:
    references (e.g. an earlier file's) taken as they are, not refitted, where one has the
    same name, reading and fingerprint (so the same frames) as a fit this call would make.
    """
    from tqdm import tqdm

    from .conventions import READINGS, converted_fingerprint, recording_in_chain
    from .envelopes import fit_envelope, load_learning_rom_dir
    from .fit import FitSettings, fit_occupancy

    readings = check_readings(READINGS if readings is None else readings)
    settings = settings or FitSettings(distance_weight=REFERENCE_DISTANCE_WEIGHT)
    kept = {(r.name, r.reading, r.fingerprint): r for r in reuse if r.fingerprint}

    recs = load_learning_rom_dir(data_dir)
    out = []
    # reading-major: a file of the first reading alone keeps its references' indices, and so
    # their perturbations (reference_bank draws reference i's from the seed and i)
    jobs = [(rec, reading) for reading in readings for rec in recs]
    for rec, reading in tqdm(jobs, desc="references", unit="fit", disable=not progress):
        name = reading_name(rec.name, reading)
        q = rec.q if reading == "by_name" else recording_in_chain(rec)[0]
        fingerprint = rec.fingerprint if reading == "by_name" else converted_fingerprint(q)
        if (name, reading, fingerprint) in kept:
            out.append(kept[(name, reading, fingerprint)])
            continue
        if log is not None and log.done(name):
            row = log.get(name)
            out.append(Reference(name, rec.subject, _params_from_row(row["params"]),
                                 float(row["fit_iou"]), fingerprint, reading))
            continue
        env = fit_envelope(q, seed=seed, name=name)
        fr = fit_occupancy(env.occupancy(16), 5, 3, seed=seed, settings=settings)
        out.append(Reference(name, rec.subject, fr.params, float(fr.iou), fingerprint, reading))
        if log is not None:
            log.add(name, {"subject": rec.subject, "fit_iou": float(fr.iou), "reading": reading,
                           "params": _params_row(fr.params)})
            log.write({"fitted": [r.name for r in out]}, complete=False, total=len(jobs),
                      unit="fits", resumed=log.resumed)
    return out


def _params_row(params: FieldParams) -> dict:
    """A single field as JSON-able lists (floats round-trip exactly through JSON)."""
    row = {k: np.asarray(getattr(params, k)).tolist() for k in _ARRAYS + ("signs", "pairs")}
    row["alpha"] = float(params.alpha)
    return row


def _params_from_row(row: dict) -> FieldParams:
    return FieldParams(**{k: np.asarray(row[k], dtype=float) for k in _ARRAYS + ("signs",)},
                       pairs=np.asarray(row["pairs"], dtype=np.int64), alpha=row["alpha"])


def save_references(refs: list[Reference], path) -> Path:
    """Write ``refs`` to the ``.npz`` file ``path`` exactly (arrays stacked, names and
    metadata as JSON), atomically: a reader sees the old file or the new one. Returns
    the path written."""
    import io

    from .results import atomic_write_bytes

    if not refs:
        raise ValueError("no references to save")
    stacked = FieldParams.stack([r.params for r in refs])
    meta = {"version": REFERENCES_VERSION, "alpha": stacked.alpha,
            "names": [r.name for r in refs], "subjects": [r.subject for r in refs],
            "fit_iou": [r.fit_iou for r in refs], "fingerprints": [r.fingerprint for r in refs],
            "readings": [r.reading for r in refs]}
    buf = io.BytesIO()
    np.savez(buf, meta=json.dumps(meta), signs=stacked.signs, pairs=stacked.pairs,
             **{k: getattr(stacked, k) for k in _ARRAYS})
    return atomic_write_bytes(path, buf.getvalue())


def load_references(path=None) -> list[Reference]:
    """References from ``path`` (default: the shipped ``reach_drake/data/references.npz``).

    Raises :class:`~reach_drake.results.MissingInputError` (a FileNotFoundError) for a
    missing file and :class:`~reach_drake.results.InputFileError` (a ValueError) for one
    that is not a references file of this version (not an .npz, pickled object arrays,
    missing arrays, bad metadata or shapes); the message names the file. Never unpickles.
    """
    from .results import InputFileError, MissingInputError

    path = Path(path) if path is not None else DEFAULT_REFERENCES
    if not path.is_file():
        raise MissingInputError(f"references file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {k: z[k] for k in _ARRAYS}
            signs, pairs = z["signs"], z["pairs"]
    except KeyError as e:
        raise InputFileError(f"{path}: not a references file (missing {e})") from None
    except Exception as e:  # not a zip, object arrays (pickle refused), truncated, bad JSON
        raise InputFileError(f"{path}: not a readable references file "
                             f"({type(e).__name__}: {e})") from None
    if not isinstance(meta, dict) or meta.get("version") != REFERENCES_VERSION:
        version = meta.get("version") if isinstance(meta, dict) else None
        raise InputFileError(f"{path}: references version {version!r}, expected "
                             f"{REFERENCES_VERSION!r}")
    try:
        batch = FieldParams(signs=signs, pairs=pairs, alpha=meta["alpha"], **arrays)
        prints = meta.get("fingerprints", [""] * len(meta["names"]))  # absent in older files
        if len(prints) != len(meta["names"]) or not all(isinstance(f, str) for f in prints):
            raise ValueError(f"{len(prints)} fingerprints for {len(meta['names'])} references")
        from .conventions import READINGS

        readings = meta.get("readings", ["by_name"] * len(meta["names"]))  # absent in older files
        if len(readings) != len(meta["names"]) or not all(r in READINGS for r in readings):
            raise ValueError(f"readings must be {len(meta['names'])} values of {', '.join(READINGS)}; "
                             f"got {readings!r}")
        return [Reference(n, s, batch[i], float(iou), fp, rd)
                for i, (n, s, iou, fp, rd) in enumerate(zip(meta["names"], meta["subjects"], meta["fit_iou"],
                                                            prints, readings))]
    except (KeyError, TypeError, ValueError, IndexError) as e:
        raise InputFileError(f"{path}: bad references file ({type(e).__name__}: {e})") from None


def own_subjects(refs: list[Reference], subject: str | None, fingerprints=(),
                 folder_fingerprints=()) -> set[str]:
    """The subjects of ``refs`` that are the participant's own person, to leave out of
    their bank (leave-one-subject-out).

    ``subject``: the participant's recording's ``SubjectN`` (None for a generated user:
    nothing is left out); ``fingerprints``: the fingerprints of the participant's
    recordings; ``folder_fingerprints``: those of every recording in the folder the
    participant's data came from.

    A reference is the participant's person when it was fitted from one of the
    participant's own recordings (same fingerprint), or when it carries the participant's
    ``SubjectN`` and the participant's folder is the references' dataset: one of its
    recordings is one a reference was fitted from. Another lab's data that reuses the
    names ``Subject0``, ``Subject1``... for other people therefore keeps every shipped
    reference, while the shared learning-rom folder (or the whole learning-rom release)
    leaves a person's other arms out as before. References without a fingerprint
    (files written before it was recorded) fall back to the name alone.
    """
    if subject is None:
        return set()
    mine = set(fingerprints)
    out = {r.subject for r in refs if r.fingerprint and r.fingerprint in mine}
    known = {r.fingerprint for r in refs if r.fingerprint}
    if any(not r.fingerprint for r in refs) or known & (mine | set(folder_fingerprints)):
        out.add(subject)
    return out


def subjects_left_out(refs: list[Reference], subjects) -> list[str]:
    """The subjects of ``refs`` among ``subjects`` (sorted): what excluding ``subjects``
    takes out of a bank of ``refs``. A name no reference carries (e.g. a participant's own
    ``SubjectN`` in another dataset) takes out nothing, so two exclusions with the same
    result name the same bank."""
    return sorted(set(subjects) & {r.subject for r in refs})


def own_subjects_in_folder(refs: list[Reference], recordings, subject: str | None) -> set[str]:
    """:func:`own_subjects` for ``subject``, one of the people of a folder whose
    recordings (:class:`~reach_drake.envelopes.RomRecording`) are ``recordings``."""
    return own_subjects(refs, subject, [r.fingerprint for r in recordings if r.subject == subject],
                        [r.fingerprint for r in recordings])


def perturb(params: FieldParams, n: int, rng: np.random.Generator, *,
            shift_deg: float = DEFAULT_SHIFT_DEG, stretch_sigma: float = DEFAULT_STRETCH_SIGMA,
            level_deg: float = 0.0,
            space: JointSpace = SPACE) -> FieldParams:
    """``n`` copies of one field under random per-joint shifts and stretches (a batch).

    Copy k maps joint angle q_j to c_j + s_j (q_j - c_j) + d_j, with c_j the centre of the
    field's box, d_j ~ N(0, ``shift_deg``) and log s_j ~ N(0, ``stretch_sigma``): the same
    coupling pattern in a person whose ranges sit a little elsewhere or are a little
    wider or narrower. The box and every primitive are mapped exactly (a Gaussian's
    covariance B S B^T, B = diag(s_i, s_j), re-expressed as rotation and scales);
    amplitudes and weights are kept, so cancelling primitives stay cancelling (jittering
    the parameters one by one instead breaks most fits of real envelopes into pieces).
    ``level_deg`` > 0 also moves each copy's boundary as a whole, by b ~ N(0,
    ``level_deg``) outward (b < 0: inward): the base field's box sides move by b (lower)
    and b / w_j (upper), which adds b to every soft distance of Eq. (4) and so to the
    field, and a distance-like field's zero level set (a reference's, see
    :data:`REFERENCE_DISTANCE_WEIGHT`) grows or shrinks by about b everywhere: the same
    pattern in a person who reaches uniformly further or less far. Exact away from the
    edges of Q. Drawn after the other draws, so ``level_deg = 0`` gives the same copies
    as before it existed.
    Box sides are then kept inside Q with a span of at least 0.05 rad.
    """
    if not level_deg >= 0:
        raise ValueError(f"level_deg must be >= 0; got {level_deg!r}")
    n = int(n)
    d = rng.normal(0.0, np.deg2rad(shift_deg), (n, 4))
    st = np.exp(rng.normal(0.0, stretch_sigma, (n, 4)))
    b = rng.normal(0.0, np.deg2rad(level_deg), (n, 1)) if level_deg > 0 else None
    return perturb_with(params, d, st, b, space=space)


def perturb_with(params: FieldParams, shifts, stretches, levels=None, *,
                 space: JointSpace = SPACE) -> FieldParams:
    """:func:`perturb`'s map with given draws: copy k of the single field ``params`` under
    per-joint shifts ``shifts[k]`` [rad] and stretch factors ``stretches[k]`` (both (n, 4))
    and, unless ``levels`` is None, the level shift ``levels[k]`` [rad] ((n, 1)).
    :func:`perturb` is this map at random draws."""
    if params.batch_shape:
        raise ValueError("perturb takes a single field, not a batch")
    d = np.atleast_2d(np.asarray(shifts, dtype=float))
    st = np.atleast_2d(np.asarray(stretches, dtype=float))
    n = d.shape[0]
    if d.shape != (n, 4) or st.shape != (n, 4) or not np.all(st > 0):
        raise ValueError(f"shifts and stretches must be (n, 4), stretches > 0; got shapes "
                         f"{d.shape}, {st.shape}")
    c = (params.lower + params.upper) / 2
    lo = c + st * (params.lower - c) + d
    hi = c + st * (params.upper - c) + d
    if levels is not None:
        b = np.asarray(levels, dtype=float)
        if b.size != n:
            raise ValueError(f"levels must hold one level per copy ({n}); got shape {b.shape}")
        b = b.reshape(n, 1)
        lo, hi = lo - b, hi + b / params.weights
    lo = np.clip(lo, space.lower, space.upper - 0.05)
    hi = np.clip(hi, lo + 0.05, space.upper)
    i, j = params.pairs[:, 0], params.pairs[:, 1]
    ci, cj = c[i], c[j]
    centers = np.stack([ci + st[:, i] * (params.centers[:, 0] - ci) + d[:, i],
                        cj + st[:, j] * (params.centers[:, 1] - cj) + d[:, j]], axis=-1)
    # covariance of each primitive's exponent: R diag(scale^2) R^T, then B . B
    th = params.rotations
    ct, sn = np.cos(th), np.sin(th)
    a2, b2 = params.scales[:, 0] ** 2, params.scales[:, 1] ** 2
    sxx = ct**2 * a2 + sn**2 * b2
    syy = sn**2 * a2 + ct**2 * b2
    sxy = ct * sn * (a2 - b2)
    sxx, syy, sxy = st[:, i] ** 2 * sxx, st[:, j] ** 2 * syy, st[:, i] * st[:, j] * sxy
    half_tr, diff = (sxx + syy) / 2, (sxx - syy) / 2
    root = np.sqrt(diff**2 + sxy**2)
    rot = 0.5 * np.arctan2(2 * sxy, sxx - syy)  # angle of the first axis
    scales = np.sqrt(np.stack([half_tr + root, np.maximum(half_tr - root, 1e-12)], axis=-1))
    return FieldParams(lower=lo, upper=hi, weights=np.broadcast_to(params.weights, (n, 4)),
                       centers=centers, scales=scales, rotations=rot,
                       amplitudes=np.broadcast_to(params.amplitudes, (n, len(th))),
                       signs=params.signs, pairs=params.pairs, alpha=params.alpha)


MAX_DRAW_ROUNDS = 20


def _concat(batches: list[FieldParams]) -> FieldParams:
    first = batches[0]
    return replace(first, **{k: np.concatenate([getattr(b, k) for b in batches]) for k in _ARRAYS})


def reference_bank(refs: list[Reference], per_reference: int = DEFAULT_PER_REFERENCE, *,
                   seed: int = 0, exclude_subjects=(), min_volume: float = 0.002,
                   shift_deg: float = DEFAULT_SHIFT_DEG, stretch_sigma: float = DEFAULT_STRETCH_SIGMA,
                   level_deg: float = DEFAULT_LEVEL_DEG,
                   space: JointSpace = SPACE) -> tuple[FieldParams, list[str]]:
    """``per_reference`` members per reference whose subject is not in
    ``exclude_subjects`` -- the fit itself and ``per_reference - 1`` non-empty, one-piece
    perturbations of it; returns the batch and each member's source name.

    "In one piece": the largest connected region on the 16^4 grid holds at least 99% of
    the occupied cells (a sub-cell shift of a thin real envelope leaves a few stray cells
    that a strict one-island rule would reject). Deterministic from ``seed``; a
    reference's perturbations do not depend on which other references are excluded.
    Raises ``ValueError`` if every reference is excluded. ``shift_deg``,
    ``stretch_sigma`` and ``level_deg`` are :func:`perturb`'s spread (the defaults are the shipped one).
    """
    from .envelopes import largest_island_fraction

    if int(per_reference) != per_reference or per_reference < 1:
        raise ValueError(f"per_reference must be a positive integer; got {per_reference!r}")
    exclude = set(exclude_subjects)
    kept = [(i, r) for i, r in enumerate(refs) if r.subject not in exclude]
    if not kept:
        raise ValueError(f"every reference is excluded (subjects {sorted(exclude)})")
    batches, names = [], []
    for i, ref in kept:
        rng = np.random.default_rng([seed, i])
        got = [FieldParams.stack([ref.params])]  # the fit itself, then its neighbours
        for _ in range(MAX_DRAW_ROUNDS):  # redraw empty or fragmented perturbations
            cand = perturb(ref.params, per_reference, rng, shift_deg=shift_deg,
                           stretch_sigma=stretch_sigma, level_deg=level_deg, space=space)
            occ = occupancy_grid(cand, 16, space=space)
            whole = np.array([largest_island_fraction(o) for o in occ])
            ok = (occ.mean(axis=1) >= min_volume) & (whole >= 0.99)
            got.append(cand[np.flatnonzero(ok)])
            if sum(len(g) for g in got) >= per_reference:
                break
        n_ok = sum(len(g) for g in got)
        if n_ok < per_reference:
            raise ValueError(f"reference {ref.name}: only {n_ok} of {per_reference} "
                             "perturbations are non-empty and in one piece")
        batches.append(_concat(got)[np.arange(per_reference)])
        names.extend([ref.name] * per_reference)
    return _concat(batches), names


# ------------------------------------------------------------------ command line
def add_arguments(parser) -> None:
    """Options of ``reach-drake references``."""
    from .envelopes import DEFAULT_DATA_DIR

    parser.add_argument("--data-dir", type=Path, default=DEFAULT_DATA_DIR,
                        metavar="DIR", help="folder of learning-rom .mat files (default: %(default)s)")
    parser.add_argument("--out", type=Path, default=DEFAULT_REFERENCES, metavar="FILE",
                        help="output .npz file, written exactly there (an existing folder gets "
                             "FOLDER/references.npz; a name not ending in .npz is refused); "
                             "checked writable before fitting (default: the shipped %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of SVM subsampling and fits")
    parser.add_argument("--readings", default="by_name,toolbox",
                        help="comma list of how each recording's angles are read: by_name (the "
                             "loader's columns by name) and toolbox (the toolbox's own convention, "
                             "converted into the package's chain: reach_drake.conventions); one "
                             "reference per recording and reading (default: %(default)s)")
    parser.add_argument("--reuse", type=Path, default=None, metavar="FILE",
                        help="a references file whose fits of the same recordings (same frames, "
                             "name and reading) are taken as they are, whatever seed made them, "
                             "instead of refitted")
    parser.add_argument("--resume", action="store_true",
                        help="continue an interrupted run: arms already fitted in FILE.parts/ "
                             "(kept while the run goes on) are not fitted again; refused when "
                             "it holds a run of other settings")


def output_file(out) -> Path:
    """Where ``references --out OUT`` writes: OUT itself when it names an ``.npz`` file,
    ``OUT/references.npz`` when OUT is an existing folder. Any other name is refused (numpy
    would silently append ``.npz``), as is a path that cannot be written -- before the
    fitting starts. Raises :class:`~reach_drake.results.UserError`."""
    from .results import UserError, check_writable_file

    out = Path(out)
    if out.is_dir():
        out = out / "references.npz"
    elif out.suffix != ".npz":
        raise UserError(f"--out {out}: give a file name ending in .npz (or an existing folder)")
    return check_writable_file(out)


def run(args) -> int:
    """Fit every recording of ``--data-dir`` and write the references file. Inputs and the
    output are checked before the fitting (about 30 s per recording); the file is written
    once, atomically, at the end, so an interrupted run leaves any earlier file intact,
    and its fitted arms in :func:`parts_folder` for ``--resume``."""
    import shutil

    from .envelopes import check_data_dir
    from .results import ResultsRun, UserError

    files = check_data_dir(args.data_dir, validate=True)
    try:  # before any output is made
        readings = list(check_readings(r for r in str(args.readings).split(",") if r))
    except ValueError as e:
        raise UserError(f"--readings {args.readings!r}: {e}") from None
    reuse = load_references(args.reuse) if args.reuse is not None else []
    out = output_file(args.out)
    parts = parts_folder(out)
    config = {"version": REFERENCES_VERSION, "seed": args.seed,
              "data_dir": str(Path(args.data_dir).resolve()), "files": [f.name for f in files],
              "distance_weight": REFERENCE_DISTANCE_WEIGHT, "readings": readings}
    log = ResultsRun(parts, command="references", config=config,
                     resume="always" if args.resume else "never")
    if log.resumed:
        print(f"resuming: {log.resumed} of {len(files) * len(readings)} fits already made in {parts}")
    refs = fit_references(args.data_dir, seed=args.seed, log=log, readings=readings, reuse=reuse)
    save_references(refs, out)
    shutil.rmtree(parts, ignore_errors=True)  # the file holds everything now
    for r in refs:
        print(f"{r.name:<44} subject {r.subject:<10} fit IoU {r.fit_iou:.3f}")
    print(f"wrote {out} ({len(refs)} references)")
    return 0


def parts_folder(out: Path) -> Path:
    """Where ``references --out FILE`` logs each fitted arm while it runs
    (``FILE.parts/``: rows.jsonl and a results.json marked incomplete); removed once FILE
    is written, kept by an interrupted run for ``--resume``."""
    return Path(out).with_name(Path(out).name + ".parts")


def prior_logits(n_latent: int, n_extra: int, share: float | None = None) -> np.ndarray:
    """Prior log-weights of a bank of ``n_latent`` latent members followed by ``n_extra``
    reference members.

    ``share`` is the prior probability that the person resembles one of the references
    (their members' total mass), spread evenly over each group; ``None`` keeps every member
    equally likely (the references then hold ``n_extra / (n_latent + n_extra)``)."""
    n_latent, n_extra = int(n_latent), int(n_extra)
    if n_latent < 1 or n_extra < 0:
        raise ValueError(f"need n_latent >= 1 and n_extra >= 0; got {n_latent}, {n_extra}")
    if share is None or n_extra == 0:
        return np.zeros(n_latent + n_extra)
    share = float(share)
    if not 0.0 < share < 1.0:
        raise ValueError(f"reference share must be in (0, 1); got {share!r}")
    return np.concatenate([np.full(n_latent, math.log((1.0 - share) / n_latent)),
                           np.full(n_extra, math.log(share / n_extra))])


# ------------------------------------------------------------- the belief's bank
class ReferenceBank:
    """A latent model's decoded embeddings followed by reference users.

    Duck-types the parts of :class:`~reach_drake.latent.LatentModel` that the calibration
    Diagram and its estimator use (``num_embeddings``, ``decode()``, ``field_values(q)``),
    so a scenario with ``references.enabled`` gives the BeliefSystem one bank of
    ``model.num_embeddings + len(names)`` members, prior uniform over all of them.

    Args:
        model: the latent model.
        extra: the reference members (a batch, e.g. from :func:`reference_bank`) in the
            model's primitive structure and alpha.
        names: each extra member's source reference.
        key: a string naming this bank's contents (cache files use it).
    """

    def __init__(self, model, extra: FieldParams, names: list[str], key: str):
        latent = model.decode()
        if not (np.array_equal(extra.pairs, latent.pairs) and np.array_equal(extra.signs, latent.signs)
                and extra.alpha == latent.alpha):
            raise ValueError("reference members do not have the latent model's primitive structure "
                             "and alpha")
        if len(names) != extra.batch_shape[0]:
            raise ValueError(f"{len(names)} names for {extra.batch_shape[0]} reference members")
        self.model = model
        self.num_latent = int(model.num_embeddings)
        self.extra, self.names, self.key = extra, list(names), key
        self._params = _concat([latent, extra])

    @property
    def num_embeddings(self) -> int:
        return self.num_latent + len(self.names)

    def decode(self) -> FieldParams:
        return self._params

    def field_values(self, q) -> np.ndarray:
        from .field import evaluate_bank

        F = self.model.field_values(q)
        return np.concatenate([F, evaluate_bank(self.extra, q).astype(F.dtype)])


def with_references(model, *, file=None, per_reference: int = DEFAULT_PER_REFERENCE, seed: int = 0,
                    exclude_subjects=(), level_deg: float | None = None) -> ReferenceBank:
    """``model``'s bank extended by the references of ``file`` (default: shipped) whose
    subject is not excluded; see :func:`reference_bank` (``level_deg`` None: its
    default, :data:`DEFAULT_LEVEL_DEG`)."""
    import hashlib

    level = DEFAULT_LEVEL_DEG if level_deg is None else float(level_deg)
    path = Path(file) if file is not None else DEFAULT_REFERENCES
    refs = load_references(path)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:12]
    gone = subjects_left_out(refs, exclude_subjects)  # equal banks, equal keys
    key = f"refs_{digest}_{per_reference}_{seed}_" + "-".join(gone)
    if level:  # the bank's members depend on it (the key names cached occupancies)
        key += f"_level{level:g}"
    if key not in _BANKS:  # deterministic from the key: drawn once per process
        if len(_BANKS) >= 4:
            _BANKS.pop(next(iter(_BANKS)))
        _BANKS[key] = reference_bank(refs, per_reference, seed=seed, exclude_subjects=gone, level_deg=level)
    extra, names = _BANKS[key]
    return ReferenceBank(model, extra, names, key)


# with_references' reference members by bank key (the file's content hash and every
# argument of the draw), so a study's sessions of the same bank draw it once: drawing the
# shipped references takes ~10 s (the one-piece check of every perturbation)
_BANKS: dict[str, tuple[FieldParams, list[str]]] = {}
