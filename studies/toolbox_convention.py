"""The learning-rom angles read through the toolbox's own convention, and the latent bank's oracle.

    .venv/bin/python studies/toolbox_convention.py [DATA_DIR] [--out OUT.json] [--write-dir CONV_DIR]

Does the latent bank express the real arms once their angles are read as the toolbox meant
them? A diagnosis (nothing is fitted, and the package's loader is not changed). The loader maps the
toolbox's columns by name (ShAA -> abduction, ShFE -> flexion, ShRot -> rotation), and
``studies/real_convention.py`` showed that the files are not in this package's chain. This
script reads them through a conversion derived from the toolbox's code
(penn-figueroa-lab/learning-rom, ``ROM_toolbox_23s/functions/extractAngMot.m`` and
``solve_raw2ROM.m``), then measures what the loader's reading measures.

*The derivation.* ``extractAngMot.m`` stores ``rotm2eul`` (Z-Y-X: R = Rz(a) Ry(b) Rx(c)) of the
chest-to-upper-arm rotation as (ShRot, ShAA, ShFE) = (a, b, c). The middle angle of that
sequence lies in [-90, 90] deg, but the published files' ShAA spans about 12-157 deg: so they
carry the file's "conventional zero" corrections, which its current version has commented
out: right arm ShAA = 90 - b and ShFE = c + 90; left arm ShAA = b + 90 and ShRot = -a. (The
left arm's ShFE also needs the + 90: it reaches 199 deg, beyond the +-180 of c.) Motive's
bone frames are taken to be parallel in the calibration T-pose, so R = I there (ShAA = 90:
abduction 90, as the correction intends). Then ShAA = 90 - b is the humeral elevation (0 arm
hanging, 180 overhead) only if the chest's Z axis points up and the upper arm's X axis along
the humerus, toward the subject's right (for both arms, which is what makes the two arms'
corrections of b opposite in sign); the chest frame is then X right, Y forward, Z up. In
that reading ShRot is the plane of elevation (0 frontal, + forward: both arms' medians,
25-39 deg, lie near the scapular plane) and ShFE - 90 the axial rotation about the humerus
(medians -28 to +18 deg). The other vertical axis (Motive's default Y up) would read a hanging
arm as ShAA = 90 and put most frames behind the body, so it is not the one. This reading was
worked out from the code and the columns' ranges and medians, before any IoU below was
computed; no variant of it was tried.

*The conversion* (:func:`toolbox_to_chain`): the rotation R_CU' from the corrected angles (a
left arm mirrored through the sagittal plane into a right one), expressed in the package's
world frame (x forward, y left, z up) and offset so that the T-pose with the palm down is
the package's (abduction 90, flexion 0, rotation 0), then decomposed into the package's
chain R_WU = Rx(-q0) Ry(-q1) Rz(q2) (of the decomposition's two branches, the one inside
the joint space Q, the |flexion| <= 90 branch when both are). The elbow column is kept.
Frames whose posture has no representation in Q are dropped and counted.

*The measurements*, per shared arm, read by name and converted: the humeral elevation range
of the frames (1st and 99th percentile), the envelope's fill of the 16^4 grid, and the
latent bank's oracle (the best IoU of any of the shipped model's 10,000 decoded training
embeddings with the one-class SVM envelope: bench active's ``oracle``). Half a minute.

``--write-dir CONV_DIR`` also writes each converted recording there as a ``.mat`` file the
loader reads (same name; columns ShRot, ShAA, ShFE, ElFE holding the package's rotation,
abduction, flexion and elbow angles in degrees; a left arm already mirrored, which the
loader's identity mirror keeps), so the whole pipeline can run on the converted arms:
``reach-drake references --data-dir CONV_DIR --out CONV.npz`` and ``reach-drake bench active
--data-dir CONV_DIR --references CONV.npz ...``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

# the chest frame C (X right, Y forward, Z up) in the package's world frame W: columns X_C, Y_C, Z_C
P_WC = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def toolbox_rotation(raw_deg: np.ndarray, side: str) -> np.ndarray:
    """(M, 3, 3) chest-to-upper-arm rotations R_CU' of a right arm (a left arm mirrored) from
    the toolbox's corrected (ShRot, ShAA, ShFE) [deg] (the first three columns of ``raw_deg``)."""
    from reach_drake.body import _rot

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
    """This package's joint angles (M, 4) [rad] of learning-rom frames ``raw_deg`` (M, >= 4)
    [deg] read through the toolbox's convention (module docstring), and a mask of the
    frames whose posture lies inside the joint space Q (the others' rows are not meaningful)."""
    from reach_drake.body import _rot, _rotation_to_angles, _wrap_into
    from reach_drake.space import SPACE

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


def write_converted(q_rad: np.ndarray, name: str, folder: Path) -> Path:
    """Write converted angles (M, 4) [rad, package order] as ``folder/name.mat`` in the
    loader's format (four columns ShRot, ShAA, ShFE, ElFE in degrees)."""
    import scipy.io

    from reach_drake.envelopes import JOINT_SOURCES, LEARNING_ROM_COLUMNS
    from reach_drake.space import JOINT_NAMES

    deg = np.rad2deg(np.asarray(q_rad, float))
    out = np.zeros((deg.shape[0], 4))
    for j, joint in enumerate(JOINT_NAMES):
        out[:, LEARNING_ROM_COLUMNS[JOINT_SOURCES[joint]]] = deg[:, j]
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.mat"
    tmp = folder / f".{name}.mat.tmp"
    scipy.io.savemat(tmp, {name: out}, appendmat=False)
    tmp.replace(path)  # a killed run leaves the earlier file or none, never half of one
    return path


def _arm(rec, path: Path, bits, write_dir: Path | None = None) -> dict:
    """The row of one recording ``rec`` (read by name from ``path``)."""
    import scipy.io

    from reach_drake.envelopes import _pick_matrix, fit_envelope
    from reach_drake.studies.bench_active import iou_packed, pack
    from real_convention import elevation_deg

    raw = _pick_matrix(scipy.io.loadmat(path), path)
    raw = raw[np.all(np.isfinite(raw[:, :4]), axis=1)]
    q, ok = toolbox_to_chain(raw, rec.side)
    if write_dir is not None:
        write_converted(q[ok], rec.name, write_dir)
    row = {"name": rec.name, "frames": int(raw.shape[0]), "converted_outside_Q": int((~ok).sum())}
    for label, qq in (("by_name", rec.q), ("converted", q[ok])):
        env = fit_envelope(qq, name=rec.name)
        occ = env.occupancy(16)
        el = elevation_deg(qq)
        row[label] = {"elevation_p1_p99_deg": [float(np.percentile(el, 1)), float(np.percentile(el, 99))],
                      "fill": float(occ.mean()),
                      "latent_oracle": float(iou_packed(bits, pack(occ)).max())}
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data_dir", nargs="?", type=Path, default=Path("../shared/data/learning_rom"),
                    help="folder of learning-rom .mat files (default: %(default)s)")
    ap.add_argument("--out", type=Path, default=None, help="write the rows and means to this JSON file")
    ap.add_argument("--write-dir", type=Path, default=None, metavar="CONV_DIR",
                    help="also write the converted recordings there, in the loader's format")
    a = ap.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parent))

    from reach_drake.envelopes import load_learning_rom_dir
    from reach_drake.field import occupancy_grid
    from reach_drake.latent.model import load_model
    from reach_drake.results import atomic_write_json
    from reach_drake.studies.bench_active import pack

    recs = load_learning_rom_dir(a.data_dir)
    model = load_model(None)
    bits = pack(occupancy_grid(model.decode()))
    rows = []
    for r in recs:
        row = _arm(r, a.data_dir / f"{r.name}.mat", bits, a.write_dir)
        rows.append(row)
        b, c = row["by_name"], row["converted"]
        print(f"{row['name']}: elevation p1-p99 {b['elevation_p1_p99_deg'][0]:.0f}-{b['elevation_p1_p99_deg'][1]:.0f}"
              f" -> {c['elevation_p1_p99_deg'][0]:.0f}-{c['elevation_p1_p99_deg'][1]:.0f} deg, fill {b['fill']:.3f}"
              f" -> {c['fill']:.3f}, latent oracle {b['latent_oracle']:.3f} -> {c['latent_oracle']:.3f}"
              f" ({row['converted_outside_Q']} of {row['frames']} converted frames outside Q)", flush=True)
    mean = {k: float(np.mean([r[k]["latent_oracle"] for r in rows])) for k in ("by_name", "converted")}
    print(f"mean latent oracle: by name {mean['by_name']:.3f}, converted {mean['converted']:.3f}")
    if a.out is not None:
        atomic_write_json(a.out, {"rows": rows, "mean_latent_oracle": mean, "data_dir": str(a.data_dir),
                                  "complete": True})
        print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
