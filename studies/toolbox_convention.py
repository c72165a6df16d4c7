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

*The conversion* (:func:`reach_drake.conventions.toolbox_to_chain`): the rotation R_CU'
from the corrected angles (a left arm mirrored through the sagittal plane into a right one), expressed in the package's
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
import sys
from pathlib import Path

import numpy as np

from reach_drake.conventions import recording_in_chain, toolbox_columns


def write_converted(q_rad: np.ndarray, name: str, folder: Path) -> Path:
    """Write converted angles (M, 4) [rad, package order] as ``folder/name.mat`` in the
    loader's format (four columns ShRot, ShAA, ShFE, ElFE in degrees,
    :func:`reach_drake.conventions.toolbox_columns`: the file's fingerprint is then the
    converted reference's, :func:`reach_drake.conventions.converted_fingerprint`)."""
    import scipy.io

    out = toolbox_columns(q_rad)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.mat"
    tmp = folder / f".{name}.mat.tmp"
    scipy.io.savemat(tmp, {name: out}, appendmat=False)
    tmp.replace(path)  # a killed run leaves the earlier file or none, never half of one
    return path


def _arm(rec, bits, write_dir: Path | None = None) -> dict:
    """The row of one recording ``rec`` (read by name by the loader)."""
    from reach_drake.envelopes import fit_envelope
    from reach_drake.studies.bench_active import iou_packed, pack
    from real_convention import elevation_deg

    q, outside = recording_in_chain(rec)
    if write_dir is not None:
        write_converted(q, rec.name, write_dir)
    row = {"name": rec.name, "frames": int(rec.q.shape[0]), "converted_outside_Q": outside}
    for label, qq in (("by_name", rec.q), ("converted", q)):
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
        row = _arm(r, bits, a.write_dir)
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
