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
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .space import JOINT_NAMES

ANCHOR_TABLE_VERSION = "1.0"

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


def _check_table():
    for c in all_conditions().values():
        for which in (c.mild, c.severe):
            if len(which) != len(JOINT_NAMES):
                raise ValueError(f"condition {c.name!r} must list {len(JOINT_NAMES)} joints")
            for j, (lo, hi) in enumerate(which):
                if not lo < hi:
                    raise ValueError(f"condition {c.name!r}: {JOINT_NAMES[j]} lower {lo} >= upper {hi}")


_check_table()
