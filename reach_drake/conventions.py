"""The learning-rom angles read through the toolbox's own convention, in this package's chain.

The loader (:func:`reach_drake.envelopes.load_learning_rom`) maps the toolbox's columns by
name (ShAA -> abduction, ShFE -> flexion, ShRot -> rotation), because files in that format
may already hold this package's angles (another lab's data converted to it). The published
learning-rom files do not: they hold ``rotm2eul`` (MATLAB's Z-Y-X) of the chest-to-upper-arm
rotation in Motive's bone frames with ``extractAngMot.m``'s "conventional zero" corrections
(penn-figueroa-lab/learning-rom, ``ROM_toolbox_23s/functions/extractAngMot.m``). This module
converts such angles into the package's chain; ``studies/toolbox_convention.py`` gives the
derivation and the measurements, and the README ("Read through the toolbox's own convention")
the numbers.

*The reading* (worked out from the toolbox's code and the columns' ranges, not fitted): with
the bone frames parallel in the calibration T-pose, the chest frame is X right, Y forward,
Z up and the upper arm's X lies along the humerus; then ShAA is the humeral elevation, ShRot
the plane of elevation and ShFE - 90 the axial rotation. A right arm's corrected angles give
R = Rz(ShRot) Ry(90 - ShAA) Rx(ShFE - 90); a left arm's Rz(-ShRot) Ry(ShAA - 90) Rx(ShFE - 90),
mirrored through the sagittal plane into a right arm.

*The conversion* (:func:`toolbox_to_chain`): that rotation in the package's world frame
(x forward, y left, z up), offset so that the T-pose with the palm down is the package's
(abduction 90, flexion 0, rotation 0), decomposed into the package's chain (of the
decomposition's two branches, the one inside the joint space Q, the |flexion| <= 90 one when
both are). The elbow column is kept. Frames whose posture has no representation in Q are
dropped.

The reference users (:mod:`reach_drake.references`) carry each shared arm in both readings,
so the belief has a real person's envelope in whichever convention a new person's data
arrive in.
"""

from __future__ import annotations

import numpy as np

#: the chest frame C (X right, Y forward, Z up) in the package's world frame W: columns X_C, Y_C, Z_C
P_WC = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])

#: what a reference's ``reading`` says: the loader's (columns by name) or this module's
READINGS: tuple[str, ...] = ("by_name", "toolbox")


def toolbox_rotation(raw_deg: np.ndarray, side: str) -> np.ndarray:
    """(M, 3, 3) chest-to-upper-arm rotations R_CU' of a right arm (a left arm mirrored) from
    the toolbox's corrected (ShRot, ShAA, ShFE) [deg] (the first three columns of ``raw_deg``)."""
    from .body import _rot

    if side not in ("L", "R"):
        raise ValueError(f"side must be 'L' or 'R'; got {side!r}")
    raw = np.deg2rad(np.asarray(raw_deg, float)[:, :3])
    shrot, shaa, shfe = raw[:, 0], raw[:, 1], raw[:, 2]
    if side == "R":
        a, b = shrot, np.pi / 2 - shaa
    else:
        a, b = -shrot, shaa - np.pi / 2
    R = _rot(2, 1.0, a) @ _rot(1, 1.0, b) @ _rot(0, 1.0, shfe - np.pi / 2)  # Rz Ry Rx
    if side == "L":
        M = np.diag([-1.0, 1.0, 1.0])  # mirror through the sagittal plane (X_C is lateral)
        R = M @ R @ M
    return R


def toolbox_to_chain(raw_deg: np.ndarray, side: str) -> tuple[np.ndarray, np.ndarray]:
    """This package's joint angles (M, 4) [rad] of learning-rom frames ``raw_deg`` (M, >= 4:
    ShRot, ShAA, ShFE, ElFE) [deg] read through the toolbox's convention (module docstring),
    and a mask of the frames whose posture lies inside the joint space Q (the others' rows
    are not meaningful)."""
    from .body import _rot, _rotation_to_angles, _wrap_into
    from .space import SPACE

    raw = np.asarray(raw_deg, float)
    if raw.ndim != 2 or raw.shape[1] < 4:
        raise ValueError(f"raw_deg must have shape (M, >= 4); got {raw.shape}")
    R_CU = toolbox_rotation(raw, side)
    # the package's upper arm at the T-pose, palm down: abduction 90 deg
    R_tpose = _rot(0, -1.0, np.array([np.pi / 2]))[0]
    R_WU = P_WC @ R_CU @ P_WC.T @ R_tpose
    elbow = np.deg2rad(raw[:, 3])
    lo, hi = SPACE.lower, SPACE.upper
    q = np.full((raw.shape[0], 4), np.nan)
    ok = np.zeros(raw.shape[0], bool)
    for branch in (1.0, -1.0):  # |flexion| <= 90 first
        qb = np.column_stack([_rotation_to_angles(R_WU, branch), elbow])
        inside = (qb[:, 3] >= lo[3]) & (qb[:, 3] <= hi[3])
        for j in range(3):
            qb[:, j], within = _wrap_into(qb[:, j], lo[j], hi[j])
            inside &= within
        take = inside & ~ok
        q[take] = qb[take]
        ok |= inside
    return q, ok


def toolbox_columns(q_rad: np.ndarray) -> np.ndarray:
    """The four learning-rom columns (M, 4: ShRot, ShAA, ShFE, ElFE) [deg] whose by-name
    reading is ``q_rad`` (M, 4) [rad, package order]: the loader's mapping inverted (its
    left-arm mirror is the identity)."""
    from .envelopes import JOINT_SOURCES, LEARNING_ROM_COLUMNS
    from .space import JOINT_NAMES

    q = np.asarray(q_rad, float)
    if q.ndim != 2 or q.shape[1] != 4:
        raise ValueError(f"q_rad must have shape (M, 4); got {q.shape}")
    out = np.zeros((q.shape[0], 4))
    for j, joint in enumerate(JOINT_NAMES):
        out[:, LEARNING_ROM_COLUMNS[JOINT_SOURCES[joint]]] = np.rad2deg(q[:, j])
    return out


def recording_in_chain(rec) -> tuple[np.ndarray, int]:
    """A learning-rom recording (:class:`~reach_drake.envelopes.RomRecording`, read by name)
    through the toolbox's convention: the package's angles (K, 4) [rad] of its frames that
    have a representation in Q, and how many frames had none."""
    q, ok = toolbox_to_chain(toolbox_columns(rec.q), rec.side)
    return q[ok], int((~ok).sum())


def converted_fingerprint(q_rad: np.ndarray) -> str:
    """The :func:`~reach_drake.envelopes.recording_fingerprint` of a file holding the
    converted angles ``q_rad`` in the loader's format (:func:`toolbox_columns`: what
    ``studies/toolbox_convention.py --write-dir`` writes), so a reference fitted from them
    is recognised as that recording's person when such a file is a participant's."""
    from .envelopes import recording_fingerprint

    return recording_fingerprint(toolbox_columns(q_rad))
