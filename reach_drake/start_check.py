"""Where attempts started, against the rest posture: the start check of every study.

Every reach is meant to start from the band's rest posture. An arm that did not get
back (wedged on the table, stopped on its envelope's boundary, still on its way) starts
the next reach from the wrong place, and nothing else would notice. The calibration
Diagram (``systems.coordinator``, the measured posture), the sandwich task
(``systems.task_coordinator``) and the ARAT study (``studies.arat``, the true posture and
the arm-table gap) record each attempt's ``start_from_rest_rad`` (largest joint
difference from rest, rad); this module is the one home of their summaries, their merge
over participants or phases and the warning line. Pure Python and numpy.
"""

from __future__ import annotations

import numpy as np

#: An attempt that starts more than this far from the rest posture (largest joint
#: difference, rad) counts as started off rest (a wedged arm). Just above the calibration
#: coordinator's default ``rest_tolerance_deg`` (10 deg = 0.175 rad), so with the defaults
#: an attempt counted there is one that started because ``rest_timeout`` ran out, not
#: because the arm was back.
OFF_REST_RAD = 0.2

MEASURED = "largest joint difference |q - q_rest| of the measured (PoseSensor) posture when the reach starts"
"""``measure`` of a summary of measured postures (the calibration Diagram, the sandwich task)."""

TRUE = "largest joint difference |q - q_rest| of the true arm posture when the reach starts"
"""``measure`` of a summary of the plant's true postures (the ARAT study)."""


def summary(distances, threshold: float = OFF_REST_RAD) -> dict:
    """How far from rest attempts started: ``distances`` are ``start_from_rest_rad``
    values of the measured posture, one per attempt (None: not attempted, skipped)."""
    d = [float(v) for v in distances if v is not None and np.isfinite(v)]
    return summary_of_groups(d, [1] * len(d), [int(v > threshold) for v in d], threshold)


def summary_of_groups(maxima, attempts, off_rest, threshold: float = OFF_REST_RAD) -> dict:
    """:func:`summary`'s dict for attempts counted in groups (e.g. a task's items) that
    keep, per group, only the largest start distance ``maxima`` (None: none attempted),
    the number of ``attempts`` and how many of them started more than ``threshold`` from
    rest (``off_rest``, counted by the caller with the same threshold)."""
    maxima, attempts, off_rest = list(maxima), list(attempts), list(off_rest)
    if not len(maxima) == len(attempts) == len(off_rest):
        raise ValueError(f"summary_of_groups: {len(maxima)} maxima, {len(attempts)} attempt counts "
                         f"and {len(off_rest)} off-rest counts; one of each per group")
    d = np.array([v for v in maxima if v is not None and np.isfinite(v)], dtype=float)
    return {"threshold_rad": float(threshold), "measure": MEASURED,
            "attempts": int(sum(attempts)), "off_rest": int(sum(off_rest)),
            "max_start_from_rest_rad": float(d.max()) if d.size else None}


def event_summary(events: list[dict], threshold: float = OFF_REST_RAD) -> dict:
    """How far from rest the attempts of ``events`` started (dicts with
    ``start_from_rest_rad`` of the true posture, ``start_table_contact`` and any labels,
    e.g. participant, trial, attempt; events without ``start_from_rest_rad`` -- a query
    never attempted -- are skipped): ``attempts``, ``off_rest`` (started more than
    ``threshold`` rad from rest on some joint), ``in_table_contact`` (the arm touched the
    table at the start), the largest and median start distance, and the off-rest events
    themselves (``off_rest_events``, at most 50)."""
    ev = [e for e in events if e.get("start_from_rest_rad") is not None]
    d = np.array([e["start_from_rest_rad"] for e in ev], dtype=float)
    off = [e for e in ev if e["start_from_rest_rad"] > threshold]
    return {"threshold_rad": float(threshold), "measure": TRUE,
            "attempts": len(ev), "off_rest": len(off),
            "in_table_contact": int(sum(bool(e.get("start_table_contact")) for e in ev)),
            "max_start_from_rest_rad": float(d.max()) if d.size else None,
            "median_start_from_rest_rad": float(np.median(d)) if d.size else None,
            "off_rest_events": off[:50]}


def merge(checks: list[dict], threshold: float = OFF_REST_RAD, measure: str = TRUE) -> dict:
    """Summaries (of several participants or phases) as one: counts summed, the largest
    start distance, the table contacts and off-rest events concatenated (at most 50) of
    the summaries that have them (:func:`event_summary`; 0 and none for :func:`summary`'s);
    no median. Empty entries (None) are skipped."""
    checks = [c for c in checks if c]
    big = [c["max_start_from_rest_rad"] for c in checks if c.get("max_start_from_rest_rad") is not None]
    return {"threshold_rad": float(threshold), "measure": measure,
            "attempts": int(sum(c["attempts"] for c in checks)),
            "off_rest": int(sum(c["off_rest"] for c in checks)),
            "in_table_contact": int(sum(c.get("in_table_contact", 0) for c in checks)),
            "max_start_from_rest_rad": float(max(big)) if big else None,
            "off_rest_events": [e for c in checks for e in c.get("off_rest_events", [])][:50]}


def warning(check: dict, what: str) -> str | None:
    """A one-line warning when attempts of ``check`` (any summary here) started off rest,
    else None; it counts the starts with the arm on the table when the summary has them."""
    if not check or not check.get("off_rest"):
        return None
    table = f"; {check['in_table_contact']} with the arm on the table" if "in_table_contact" in check else ""
    return (f"WARNING: {what}: {check['off_rest']} of {check['attempts']} attempts started more than "
            f"{check['threshold_rad']} rad from the rest posture (largest "
            f"{check['max_start_from_rest_rad']:.2f} rad{table}): the arm may be wedged")


def study_line(check: dict) -> str:
    """The line a study prints when no attempt started off rest (else :func:`warning`'s)."""
    return warning(check, "study") or (f"start check: all {check['attempts']} attempts started within "
                                       f"{check['threshold_rad']} rad of rest (largest "
                                       f"{check['max_start_from_rest_rad'] or 0.0:.3f} rad)")
