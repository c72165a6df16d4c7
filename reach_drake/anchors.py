"""Clinical anchors: a small, versioned table of ROM bounds per condition.

Each condition lists, per joint (in :data:`reach_drake.space.JOINT_NAMES` order and sign
convention, degrees), the active ROM bounds ``(lower, upper)`` at a *mild* and at a
*severe* end; a generated user of severity s in [0, 1] interpolates between them. Every
entry carries its source; values marked ``"E"`` in ``status`` are estimates that the
cited sources describe only qualitatively or that come from the curated notes in
``CLINICAL_NOTES.md`` without a number. These anchors play the role of the paper's
GraphRAG-derived bounds a_k in R^8 (Sec. IV-C, Eq. 10): :func:`anchor_vectors` turns the
table into the anchor variants that the latent model's triplet loss uses.

Sign convention reminder: rotation + is internal, so the *lower* rotation bound is minus
the external-rotation range (ER 90 deg -> lower = -90).

Coupling patterns (``couplings``) name joint pairs where the condition restricts one
joint as a function of another -- e.g. the flexor synergy of stroke (loading shoulder
abduction pulls the elbow into flexion, Dromerick et al. 2008) -- and are rendered by the
population generator as a subtractive primitive at that corner of the pair.

Coupled limits of the healthy shoulder (:data:`COUPLED_LIMITS`, each figure with its
source): maximum humeral elevation by plane of elevation (Haering 2015; the shape of the
shoulder sinus of Engin & Chen 1986) and the axial-rotation arc by elevation (Wang et
al. 1998, Vairo et al. 2012), mapped into this package's joints by
:func:`humerus_elevation_plane` (the arm model's own shoulder chain). The generator draws
them on the joint pairs (abduction, flexion), (abduction, rotation), (flexion, rotation)
and scales them with each user's limits (:mod:`reach_drake.population`, step 3).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .space import JOINT_NAMES

ANCHOR_TABLE_VERSION = "1.1"

NORKIN = "Norkin & White, Measurement of Joint Motion, Table A.1 (AAOS, AMA, Boone & Azen)"


@dataclass(frozen=True)
class Coupling:
    """A coupled restriction on a joint pair, drawn as a subtractive primitive.

    ``corner`` gives, per joint of the pair, which end of that joint's range the
    restriction sits at: +1 the upper end, -1 the lower end. ``strength`` in [0, 1] scales
    the primitive's amplitude relative to the base field.
    """

    pair: tuple[int, int]
    corner: tuple[int, int]
    strength: float
    source: str


@dataclass(frozen=True)
class Condition:
    name: str
    mild: tuple[tuple[float, float], ...]  # per joint (lower, upper), degrees
    severe: tuple[tuple[float, float], ...]
    source: str
    status: str  # "R" read in the source, "E" estimate from qualitative description
    couplings: tuple[Coupling, ...] = field(default_factory=tuple)

    def bounds_deg(self, severity: float) -> np.ndarray:
        """(4, 2) bounds at a severity (0 = mild, 1 = severe; > 1 extrapolates)."""
        m, s = np.asarray(self.mild, float), np.asarray(self.severe, float)
        return m + float(severity) * (s - m)


# Joint order: abduction, flexion, rotation (+IR / -ER), elbow flexion.
CONDITIONS: dict[str, Condition] = {
    c.name: c
    for c in [
        Condition(
            "normal",
            mild=((-30, 182), (-60, 178), (-100, 78), (-5, 148)),
            severe=((-20, 168), (-50, 165), (-88, 68), (0, 140)),
            source=NORKIN + "; spread between the AAOS, AMA and Boone & Azen columns",
            status="R",
        ),
        Condition(
            "adhesive_capsulitis",
            # mild = long-term residual ROM: flexion 161, abduction 149, ER 65 (R)
            # severe = frozen stage: flexion 90-120, abduction 60-90, ER 0-30 (E)
            mild=((-20, 149), (-50, 161), (-65, 60), (0, 145)),
            severe=((-10, 75), (-25, 100), (-15, 30), (0, 140)),
            source="Shaffer et al., JBJS 1992 (PubMed 1624489): loss in every plane, ER worst, "
            "residual flexion 161 / abduction 149 / ER 65; frozen-stage values from CLINICAL_NOTES (E)",
            status="R (mild) / E (severe)",
            couplings=(
                # ER is lost most with the arm abducted (capsular pattern)
                Coupling((0, 2), (+1, -1), 0.6, "Shaffer 1992: ER worst, then abduction (E for the coupling)"),
            ),
        ),
        Condition(
            "stroke_hemiparesis",
            # mild: ~10-20% loss; severe: flexion/abduction < 60, elbow held 60-110 (E)
            mild=((-20, 150), (-45, 150), (-75, 65), (10, 140)),
            severe=((-5, 55), (-15, 55), (-10, 40), (60, 110)),
            source="Dromerick et al. 2008 / PMC2827935: flexor synergy couples abduction and elbow "
            "flexion, reach area shrinks, ER lower on the paretic side (R); severity numbers E",
            status="R (pattern) / E (numbers)",
            couplings=(
                # abducting the shoulder pulls the elbow into flexion: high abd + extended elbow infeasible
                Coupling((0, 3), (+1, -1), 0.9, "Dromerick et al. 2008 (flexor synergy)"),
                Coupling((1, 3), (+1, -1), 0.5, "Dromerick et al. 2008 (flexor synergy)"),
            ),
        ),
        Condition(
            "cervical_sci",
            # C7 (mild): near-full shoulder; C5 (severe): abduction to ~90, no triceps
            mild=((-25, 165), (-50, 165), (-85, 70), (0, 145)),
            severe=((-10, 90), (-30, 100), (-80, 45), (20, 140)),
            source="Mateo et al., JNER 2015: C5 deltoid/biceps/infraspinatus give elbow flexion, ER "
            "and abduction to ~90 with no active elbow extension against gravity; C7 triceps active",
            status="R (weak source) / E (numbers)",
            couplings=(
                # without triceps the elbow cannot be extended with the arm raised against gravity
                Coupling((1, 3), (+1, -1), 0.9, "Mateo et al. 2015 (no triceps)"),
                Coupling((0, 3), (+1, -1), 0.6, "Mateo et al. 2015 (no triceps)"),
            ),
        ),
        Condition(
            "rotator_cuff_tear",
            # pseudoparalysis: active forward flexion <= 90, mean pre-op flexion 49 (R)
            mild=((-25, 120), (-50, 120), (-60, 70), (0, 148)),
            severe=((-15, 50), (-40, 49), (-20, 55), (0, 145)),
            source="Collin et al., JSES 2014: active flexion <= 90 with full passive, mean pre-operative "
            "flexion 49; infraspinatus/teres minor tears lose ER (R); abduction numbers E",
            status="R (flexion) / E (others)",
            couplings=(Coupling((0, 1), (+1, +1), 0.6, "Collin et al. 2014 (E for the coupling)"),),
        ),
    ]
}
"""In-distribution conditions (the training population)."""

OOD_CONDITIONS: dict[str, Condition] = {
    c.name: c
    for c in [
        Condition(
            "brachial_plexus_erb",
            mild=((-20, 90), (-40, 100), (-30, 70), (0, 100)),
            severe=((-10, 35), (-20, 45), (5, 70), (-5, 45)),
            source="Erb palsy (C5-C6), CLINICAL_NOTES: arm adducted and internally rotated, elbow "
            "extended; little active abduction, ER, elbow flexion (R qualitative, numbers E)",
            status="E",
        ),
        Condition(
            "elbow_flexion_contracture",
            mild=((-25, 170), (-50, 170), (-85, 70), (30, 130)),
            severe=((-25, 165), (-50, 160), (-80, 65), (55, 105)),
            source="Morrey et al., JBJS 1981: 30-130 functional arc (R); severe cut-off E",
            status="R (arc) / E",
        ),
        Condition(
            "duchenne_md",
            mild=((-20, 120), (-40, 120), (-70, 65), (5, 140)),
            severe=((-10, 70), (-20, 75), (-45, 55), (20, 120)),
            source="Janssen et al., JNER 2017: shoulder reach lost first; non-ambulatory "
            "flexion/abduction < 90 (R/E)",
            status="R / E",
            couplings=(Coupling((0, 1), (+1, +1), 0.7, "Janssen et al. 2017 (E for the coupling)"),),
        ),
    ]
}
"""Conditions held out of training (the out-of-distribution population)."""


# ----------------------------------------------------------- coupled joint limits
# Healthy adults' joint limits are coupled across joints: how far the humerus rotates about
# its axis depends on how high the arm is, and how high it can be raised depends on the
# direction (plane) it is raised in. Each fact below carries its source; the population
# generator (reach_drake.population) draws them with the field's primitives and scales them
# with a user's (impaired) per-joint limits, so impairments act on the coupled limits too.


@dataclass(frozen=True)
class CoupledFact:
    """A published coupled-limit figure: a named quantity tabulated at knots (degrees)."""

    name: str
    knots: tuple[float, ...]
    values: tuple[float, ...]
    source: str
    status: str  # "R" read (number from the source), "E" derived / estimated, as stated


COUPLED_LIMITS: dict[str, CoupledFact] = {
    f.name: f
    for f in [
        CoupledFact(
            # knots: plane of elevation [deg]: 0 = abduction (frontal plane), 90 = flexion
            # (forward), -90 = extension (behind the body), +-180 = across the body
            "max_elevation_by_plane",
            knots=(-180.0, -90.0, -50.0, 0.0, 90.0, 120.0, 140.0, 150.0, 180.0),
            values=(11.2, 73.3, 108.9, 174.9, 162.3, 145.9, 121.6, 75.9, 11.2),
            source="Haering, PhD thesis (2015), maximum humeral elevation per plane of "
            "elevation, union of 16 adults, 1-deg steps (CLINICAL_NOTES: transcribed values); "
            "-180 is given the +180 value (the plane is periodic). The boundary is the "
            "shoulder's joint sinus (Engin & Chen, J Biomech Eng 1986 / AAMRL-TR-87-011): a "
            "closed cone of humerus directions, here parametrised by plane and elevation.",
            status="R (values) / E (-180 knot)",
        ),
        CoupledFact(
            # knots: humeral elevation [deg]; values: external-rotation limit [deg]
            "external_rotation_by_elevation",
            knots=(0.0, 90.0, 180.0),
            values=(76.5, 98.8, 60.5),
            source="Vairo et al. 2012 (n = 622, doi 10.1186/1758-2555-4-33): active ER at the "
            "side 76.5, at 90 abduction 98.8 (R); at 180 (arm vertical): Wang et al. 1998's "
            "94 deg arc split in Vairo's 90-deg ER:IR ratio 98.8:54.7 (E)",
            status="R (0, 90) / E (180)",
        ),
        CoupledFact(
            # knots: humeral elevation [deg]; values: internal-rotation limit [deg]
            "internal_rotation_by_elevation",
            knots=(0.0, 90.0, 180.0),
            values=(80.5, 54.7, 33.5),
            source="Vairo et al. 2012: active IR at 90 abduction 54.7 (R); arm down: Wang et "
            "al., J Biomech 31:899 (1998), total axial arc ~157 deg, minus Vairo's ER at the "
            "side 76.5 (E); arm vertical: Wang's ~94 deg arc in Vairo's 90-deg ratio (E). "
            "Humphries et al., JSES 24:1974 (2015): IR, not ER, is what drops with elevation "
            "in the sagittal plane (R, qualitative)",
            status="R (90) / E (0, 180)",
        ),
    ]
}
"""Coupled limits of the healthy shoulder (degrees), with sources."""

WANG_AXIAL_ARC_DEG = (157.0, 94.0)
"""Total axial-rotation arc with the arm down and with the arm vertical (Wang et al.,
J Biomech 31:899, 1998; R via CLINICAL_NOTES). The generator's tests check against it."""

VAIRO_90_ABDUCTION_DEG = (98.8, 54.7)
"""Active ER and IR at 90 deg abduction (Vairo et al. 2012, n = 622; R)."""

SHULDRD_FILL = 0.515
"""Share of the shoulder's configuration-space box a healthy person reaches (SHULDRD,
arXiv 2409.13905; R via CLINICAL_NOTES)."""


def coupled_limit(name: str, x) -> np.ndarray:
    """A coupled-limit fact of :data:`COUPLED_LIMITS` at ``x`` [deg], linear between knots."""
    fact = COUPLED_LIMITS[name]
    return np.interp(np.asarray(x, float), fact.knots, fact.values)


def humerus_elevation_plane(abduction, flexion) -> tuple[np.ndarray, np.ndarray]:
    """Humeral elevation and plane of elevation [rad] of (abduction, flexion) [rad].

    This package's shoulder chain (``models/human_arm.sdf``, ``systems/human.py``):
    abduction about the torso's -x, then flexion about the abducted -y, arm hanging along
    -z at zero, so the humerus points along d = (sin f, -sin a cos f, -cos a cos f)
    (x forward, -y lateral for the right arm). Elevation = angle between d and straight
    down; plane = direction of d's horizontal part, 0 lateral (abduction), +90 forward
    (flexion), -90 backward, +-180 across the body.
    """
    a, f = np.asarray(abduction, float), np.asarray(flexion, float)
    elev = np.arccos(np.clip(np.cos(a) * np.cos(f), -1.0, 1.0))
    plane = np.arctan2(np.sin(f), np.sin(a) * np.cos(f))
    return elev, plane


def elevation_margin(abduction, flexion) -> np.ndarray:
    """Maximum elevation in the posture's plane minus its elevation [rad] (>= 0 reachable
    by the healthy shoulder of Haering 2015, see :data:`COUPLED_LIMITS`)."""
    elev, plane = humerus_elevation_plane(abduction, flexion)
    emax = np.deg2rad(coupled_limit("max_elevation_by_plane", np.rad2deg(plane)))
    return emax - elev


def rotation_margin(elevation, rotation) -> np.ndarray:
    """Distance [rad] of a rotation (+ internal) inside the elevation-dependent axial arc
    of :data:`COUPLED_LIMITS` (negative outside). ``elevation`` [rad], >= 0."""
    e = np.rad2deg(np.abs(np.asarray(elevation, float)))
    er = np.deg2rad(coupled_limit("external_rotation_by_elevation", e))
    ir = np.deg2rad(coupled_limit("internal_rotation_by_elevation", e))
    r = np.asarray(rotation, float)
    return np.minimum(r + er, ir - r)


def all_conditions() -> dict[str, Condition]:
    return {**CONDITIONS, **OOD_CONDITIONS}


def anchor_vectors(
    conditions: dict[str, Condition] | None = None, severities=(0.0, 0.5, 1.0)
) -> tuple[np.ndarray, list[str]]:
    """Anchor variants a_k in R^8 (degrees: lower bounds then upper bounds, joint order).

    Returns (K, 8) anchors and the condition name of each row (several variants per
    condition, one per severity), the form Eq. (10) aggregates over.
    """
    conditions = CONDITIONS if conditions is None else conditions
    rows, names = [], []
    for c in conditions.values():
        for s in severities:
            b = c.bounds_deg(s)
            rows.append(np.concatenate([b[:, 0], b[:, 1]]))
            names.append(c.name)
    return np.asarray(rows), names


BIOMECH_ANCHORS_FILE = Path(__file__).resolve().parent / "data" / "biomech_anchors.json"
"""Biomechanical anchors simulated with the Drake arm (:mod:`reach_drake.biomech_anchors`,
which writes this file: ``python -m reach_drake.biomech_anchors --write``), shipped so
that training reads them without building a Drake plant."""


def biomechanical_anchor_vectors(path: Path | str = BIOMECH_ANCHORS_FILE) -> tuple[np.ndarray, list[str]]:
    """(K, 8) biomechanical anchor vectors (degrees, the layout of :func:`anchor_vectors`)
    and the muscle group of each row, read from the shipped file."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
        vectors = np.asarray(data["vectors"], float)
        labels = [str(x) for x in data["labels"]]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"biomechanical anchor file {path} is unreadable ({e}); rewrite it with "
                         "`python -m reach_drake.biomech_anchors --write`") from e
    if vectors.ndim != 2 or vectors.shape[1] != 2 * len(JOINT_NAMES) or len(labels) != len(vectors):
        raise ValueError(f"biomechanical anchor file {path}: expected (K, {2 * len(JOINT_NAMES)}) vectors "
                         f"and K labels; got {vectors.shape} and {len(labels)}")
    return vectors, labels


def _check_table():
    for c in all_conditions().values():
        for which in (c.mild, c.severe):
            if len(which) != len(JOINT_NAMES):
                raise ValueError(f"condition {c.name!r} must list {len(JOINT_NAMES)} joints")
            for j, (lo, hi) in enumerate(which):
                if not lo < hi:
                    raise ValueError(f"condition {c.name!r}: {JOINT_NAMES[j]} lower {lo} >= upper {hi}")


_check_table()
