"""reach_drake.conventions (and studies/toolbox_convention.py's converted files): the toolbox's corrected angles read as (plane of elevation,
elevation, axial rotation + 90) land on the package's chain where that geometry says: the
T-pose at abduction 90, the hanging arm at zero, and every posture's humerus along the
direction its plane and elevation give, for either arm."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "studies"))
import toolbox_convention as tc  # noqa: E402

from reach_drake import conventions as cv  # noqa: E402

from reach_drake.anchors import humerus_elevation_plane  # noqa: E402
from reach_drake.body import _chain  # noqa: E402
from reach_drake.body import DEFAULT_BODY  # noqa: E402


def _humerus(q):
    return _chain(q, DEFAULT_BODY).R_WU @ np.array([0.0, 0.0, -1.0])


@pytest.mark.parametrize("side", ["R", "L"])
def test_t_pose_and_hanging_arm(side):
    # (ShRot, ShAA, ShFE, ElFE): T-pose, then the arm lowered in the frontal plane
    raw = np.array([[0.0, 90.0, 90.0, 20.0], [0.0, 0.0, 90.0, 20.0]])
    q, ok = cv.toolbox_to_chain(raw, side)
    assert ok.all()
    np.testing.assert_allclose(np.rad2deg(q[0]), [90.0, 0.0, 0.0, 20.0], atol=1e-9)
    np.testing.assert_allclose(np.rad2deg(q[1]), [0.0, 0.0, 0.0, 20.0], atol=1e-9)


@pytest.mark.parametrize("side", ["R", "L"])
def test_humerus_follows_plane_and_elevation(side):
    rng = np.random.default_rng(0)
    raw = np.column_stack([rng.uniform(-60, 120, 500), rng.uniform(5, 175, 500),
                           rng.uniform(-60, 200, 500), rng.uniform(0, 140, 500)])
    q, ok = cv.toolbox_to_chain(raw, side)
    assert ok.mean() > 0.5  # most of these postures have a representation in Q
    plane, elev = np.deg2rad(raw[ok, 0]), np.deg2rad(raw[ok, 1])
    # x forward, -y lateral (right arm), z up: plane 0 lateral, +90 forward
    want = np.column_stack([np.sin(elev) * np.sin(plane), -np.sin(elev) * np.cos(plane), -np.cos(elev)])
    np.testing.assert_allclose(_humerus(q[ok]), want, atol=1e-9)
    e, p = humerus_elevation_plane(q[ok, 0], q[ok, 1])
    np.testing.assert_allclose(e, elev, atol=1e-7)
    np.testing.assert_allclose(q[ok, 3], np.deg2rad(raw[ok, 3]))


def test_the_two_arms_read_alike_and_axial_rotation_turns_about_the_humerus():
    raw = np.array([[30.0, 60.0, 90.0, 10.0]])
    qr, _ = cv.toolbox_to_chain(raw, "R")
    ql, _ = cv.toolbox_to_chain(raw, "L")
    np.testing.assert_allclose(qr, ql, atol=1e-9)  # the left arm is mirrored into a right one
    turned = raw + [0.0, 0.0, 25.0, 0.0]  # ShFE moves only the rotation about the humerus
    qt, _ = cv.toolbox_to_chain(turned, "R")
    np.testing.assert_allclose(_humerus(qt), _humerus(qr), atol=1e-9)
    assert abs(abs(np.rad2deg(qt[0, 2] - qr[0, 2])) - 25.0) < 1e-6


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="side must be 'L' or 'R'; got 'X'"):
        cv.toolbox_rotation(np.zeros((1, 3)), "X")
    with pytest.raises(ValueError, match=r"shape \(M, >= 4\); got \(2, 3\)"):
        cv.toolbox_to_chain(np.zeros((2, 3)), "R")


@pytest.mark.parametrize("side", ["R", "L"])
def test_written_recordings_read_back_as_the_converted_angles(tmp_path, side):
    from reach_drake.envelopes import load_learning_rom

    rng = np.random.default_rng(1)
    raw = np.column_stack([rng.uniform(-30, 90, 50), rng.uniform(20, 150, 50),
                           rng.uniform(40, 140, 50), rng.uniform(0, 120, 50)])
    q, ok = cv.toolbox_to_chain(raw, side)
    name = f"ROM_P07_impaired{side}_Active"
    path = tc.write_converted(q[ok], name, tmp_path / "conv")
    rec = load_learning_rom(path)
    assert rec.name == name and rec.side == side
    np.testing.assert_allclose(rec.q, q[ok], atol=1e-12)  # the loader's left-arm mirror is the identity
    assert sorted(p.name for p in (tmp_path / "conv").iterdir()) == [f"{name}.mat"]  # no temporary left


def test_a_recording_read_by_name_converts_as_its_raw_columns_and_fingerprints_as_its_file(tmp_path):
    from reach_drake.envelopes import load_learning_rom, recording_fingerprint
    import scipy.io

    rng = np.random.default_rng(4)
    raw = np.column_stack([rng.uniform(-30, 90, 80), rng.uniform(20, 150, 80),
                           rng.uniform(40, 140, 80), rng.uniform(0, 120, 80),
                           np.zeros((80, 3))])  # the toolbox's 7 columns
    src = tmp_path / "ROM_P3_healthyL_Active.mat"
    scipy.io.savemat(src, {src.stem: raw})
    rec = load_learning_rom(src)
    np.testing.assert_allclose(cv.toolbox_columns(rec.q), raw[:, :4], atol=1e-12)  # the loader inverted
    q, outside = cv.recording_in_chain(rec)
    q_raw, ok = cv.toolbox_to_chain(raw, "L")
    assert outside == int((~ok).sum()) and q.shape[0] == ok.sum()
    np.testing.assert_allclose(q, q_raw[ok], atol=1e-9)
    # the converted file the study script writes carries the converted reference's fingerprint
    path = tc.write_converted(q, src.stem, tmp_path / "conv")
    back = load_learning_rom(path)
    assert back.fingerprint == cv.converted_fingerprint(q) != rec.fingerprint
    assert recording_fingerprint(cv.toolbox_columns(q)) == back.fingerprint
    with pytest.raises(ValueError, match="shape"):
        cv.toolbox_columns(np.zeros((3, 5)))
