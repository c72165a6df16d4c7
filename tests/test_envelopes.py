"""Tests of reach_drake.envelopes: learning-rom loader, SVM envelopes, grid metrics."""

from pathlib import Path

import numpy as np
import pytest
import scipy.io

from reach_drake.envelopes import (
    LEARNING_ROM_COLUMNS,
    count_islands,
    count_islands_batch,
    fit_envelope,
    fit_envelopes,
    iou,
    load_learning_rom,
    load_learning_rom_dir,
    volume_fraction,
)
from reach_drake.space import JOINT_NAMES, SPACE

EXPECTED = {
    "ROM_Subject0_healthyR_Active": ("Subject0", "healthy", "R"),
    "ROM_Subject0_impairedR_Active": ("Subject0", "impaired", "R"),
    "ROM_Subject1_healthyL_Active": ("Subject1", "healthy", "L"),
    "ROM_Subject1_impairedR_Active": ("Subject1", "impaired", "R"),
}


def _write(tmp_path: Path, name: str, matrix, var: str | None = None) -> Path:
    path = tmp_path / f"{name}.mat"
    scipy.io.savemat(path, {var or name: np.asarray(matrix, dtype=float)})
    return path


# ------------------------------------------------------------------ loader
def test_loader_reads_shared_files_by_column_name(data_dir):
    recs = load_learning_rom_dir(data_dir)
    assert [r.name for r in recs] == sorted(EXPECTED)
    for r in recs:
        raw = scipy.io.loadmat(data_dir / f"{r.name}.mat")[r.name]
        assert (r.subject, r.condition, r.side) == EXPECTED[r.name]
        assert r.task == "Active"
        assert r.q.shape == (raw.shape[0] - r.n_dropped_nan, 4)
        assert r.n_dropped_nan == 0  # these four recordings hold no NaN
        # radians, in package order [ShAA, ShFE, ShRot, ElFE]
        np.testing.assert_allclose(r.q[:, JOINT_NAMES.index("shoulder_abduction")],
                                   np.deg2rad(raw[:, 1]))
        np.testing.assert_allclose(r.q[:, JOINT_NAMES.index("shoulder_flexion")],
                                   np.deg2rad(raw[:, 2]))
        np.testing.assert_allclose(r.q[:, JOINT_NAMES.index("shoulder_rotation")],
                                   np.deg2rad(raw[:, 0]))
        np.testing.assert_allclose(r.q[:, JOINT_NAMES.index("elbow_flexion")],
                                   np.deg2rad(raw[:, 3]))
        assert np.abs(r.q).max() < 2 * np.pi


def test_columns_are_mapped_by_name_not_position(tmp_path):
    # column c holds 10 * (c + 1) degrees: ShRot=10, ShAA=20, ShFE=30, ElFE=40, ...
    row = [10.0 * (LEARNING_ROM_COLUMNS[c] + 1) for c in LEARNING_ROM_COLUMNS]
    rec = load_learning_rom(_write(tmp_path, "ROM_Subject7_healthyR_Active", [row] * 3))
    np.testing.assert_allclose(rec.q, np.deg2rad([[20.0, 30.0, 10.0, 40.0]] * 3))


def test_left_arm_keeps_anatomical_signs(tmp_path):
    row = [-15.0, 40.0, 95.0, 60.0, 0.0, 0.0, 0.0]
    right = load_learning_rom(_write(tmp_path, "ROM_Subject7_healthyR_Active", [row]))
    left = load_learning_rom(_write(tmp_path, "ROM_Subject7_healthyL_Active", [row]))
    assert left.side == "L" and right.side == "R"
    np.testing.assert_allclose(left.q, right.q)


def test_nan_rows_are_dropped_and_counted(tmp_path):
    m = np.tile(np.arange(1.0, 8.0), (6, 1)) * 10
    m[1, 0] = np.nan  # ShRot: used
    m[3, 3] = np.nan  # ElFE: used
    m[4, :] = np.nan
    m[5, 6] = np.nan  # WrDev only: not used, the frame stays
    rec = load_learning_rom(_write(tmp_path, "ROM_Subject8_impairedR_Active", m))
    assert rec.n_dropped_nan == 3
    assert rec.q.shape == (3, 4)
    assert np.all(np.isfinite(rec.q))


def test_matrix_with_another_name_is_found_if_unique(tmp_path):
    row = np.arange(1.0, 8.0)
    rec = load_learning_rom(_write(tmp_path, "ROM_Subject2_healthyL_Free", [row], var="rom"))
    assert rec.q.shape == (1, 4) and rec.task == "Free"


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="ROM_Subject0_healthyR_Nope"):
        load_learning_rom(tmp_path / "ROM_Subject0_healthyR_Nope.mat")


def test_not_a_mat_file(tmp_path):
    path = tmp_path / "ROM_Subject0_healthyR_Active.mat"
    path.write_text("this is not MATLAB\n")
    with pytest.raises(ValueError, match="not a readable MATLAB"):
        load_learning_rom(path)


def test_no_matrix(tmp_path):
    path = tmp_path / "ROM_Subject0_healthyR_Active.mat"
    scipy.io.savemat(path, {"note": "text only"})
    with pytest.raises(ValueError, match="ROM_Subject0_healthyR_Active"):
        load_learning_rom(path)


def test_short_columns(tmp_path):
    path = _write(tmp_path, "ROM_Subject0_healthyR_Active", np.ones((4, 3)))
    with pytest.raises(ValueError, match="3 columns; expected 7 .*or at least the first 4"):
        load_learning_rom(path)
    path = _write(tmp_path, "ROM_Subject0_healthyL_Active", np.ones((4, 9)))
    with pytest.raises(ValueError, match="9 columns; expected 7"):
        load_learning_rom(path)


@pytest.mark.parametrize("n_cols", [4, 5, 6])
def test_the_first_four_columns_are_enough(tmp_path, n_cols):
    """A converted recording may keep only the toolbox's first columns (ShRot, ShAA, ShFE,
    ElFE and optionally the next ones): the same angles as the full matrix, NaN handling
    included (a NaN in a wrist column keeps its frame)."""
    rng = np.random.default_rng(3)
    full = rng.uniform(-40, 120, size=(30, 7))
    full[4, 1] = np.nan  # a used column: dropped
    full[7, 6] = np.nan  # the wrist: kept (when present)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = load_learning_rom(_write(tmp_path / "a", "ROM_Subject0_impairedL_Active", full))
    b = load_learning_rom(_write(tmp_path / "b", "ROM_Subject0_impairedL_Active", full[:, :n_cols]))
    np.testing.assert_array_equal(a.q, b.q)
    assert a.n_dropped_nan == b.n_dropped_nan == 1 and a.side == b.side == "L"


def test_all_nan(tmp_path):
    path = _write(tmp_path, "ROM_Subject0_healthyR_Active", np.full((4, 7), np.nan))
    with pytest.raises(ValueError, match="all 4 frames are NaN"):
        load_learning_rom(path)


def test_unparseable_name(tmp_path):
    path = _write(tmp_path, "subject0", np.ones((4, 7)))
    with pytest.raises(ValueError, match="file name must look like"):
        load_learning_rom(path)


@pytest.mark.parametrize("stem", ["ROM_P_07_healthyR_Active", "ROM__healthyR_Active",
                                  "ROM_P07_healthyX_Active", "ROM_P07_braceR_Active"])
def test_bad_subject_condition_or_side_is_named(tmp_path, stem):
    with pytest.raises(ValueError, match="file name must look like"):
        load_learning_rom(_write(tmp_path, stem, np.ones((4, 7))))


def test_other_datasets_may_name_their_people(tmp_path):
    # another lab's data converted to this format need not call its people SubjectN
    for stem, subject in (("ROM_P07_impairedL_Active", "P07"), ("ROM_labB-3_healthyR_Free", "labB-3")):
        rec = load_learning_rom(_write(tmp_path, stem, np.ones((4, 7))))
        assert rec.subject == subject and rec.q.shape == (4, 4)
    recs = load_learning_rom_dir(tmp_path)
    assert [(r.subject, r.condition, r.side, r.task) for r in recs] == [
        ("P07", "impaired", "L", "Active"), ("labB-3", "healthy", "R", "Free")]


def test_envelope_errors_name_the_recording():
    with pytest.raises(ValueError, match="ROM_X_healthyR_Active: need at least 10 frames to fit an envelope; got 5"):
        fit_envelope(np.zeros((5, 4)), name="ROM_X_healthyR_Active")
    with pytest.raises(ValueError, match="ROM_X_healthyR_Active: cannot choose gamma: all points coincide"):
        fit_envelope(np.tile([0.3, 0.5, 0.1, 1.0], (20, 1)), name="ROM_X_healthyR_Active")
    with pytest.raises(ValueError, match="^need at least 10 frames"):  # no name given
        fit_envelope(np.zeros((5, 4)))


def test_fit_envelopes_keeps_the_fittable_and_names_the_rest(tmp_path):
    rng = np.random.default_rng(0)
    ok = load_learning_rom(_write(tmp_path, "ROM_A1_healthyR_Active", rng.uniform(0, 90, (40, 7))))
    few = load_learning_rom(_write(tmp_path, "ROM_B2_impairedL_Active", rng.uniform(0, 90, (5, 7))))
    still = load_learning_rom(_write(tmp_path, "ROM_C3_healthyR_Active", np.full((30, 7), 20.0)))
    envs, skipped = fit_envelopes([ok, few, still])
    assert [e.name for e in envs] == ["ROM_A1_healthyR_Active"]
    assert skipped == {"ROM_B2_impairedL_Active": "ROM_B2_impairedL_Active: need at least 10 frames to fit an envelope; got 5",
                       "ROM_C3_healthyR_Active": "ROM_C3_healthyR_Active: cannot choose gamma: all points coincide"}


def test_empty_folder(tmp_path):
    with pytest.raises(ValueError, match="no .mat files"):
        load_learning_rom_dir(tmp_path)
    with pytest.raises(FileNotFoundError):
        load_learning_rom_dir(tmp_path / "absent")


# ------------------------------------------------------------------- metrics
def test_iou_hand_made():
    a = np.array([1, 1, 0, 0], dtype=bool)
    b = np.array([1, 0, 1, 0], dtype=bool)
    assert iou(a, b) == pytest.approx(1 / 3)
    assert iou(a, a) == 1.0
    assert iou(np.zeros(4, bool), np.zeros(4, bool)) == 1.0
    assert iou(a, np.zeros(4, bool)) == 0.0
    with pytest.raises(ValueError, match="shapes differ"):
        iou(a, np.zeros(5, bool))


def test_volume_fraction():
    occ = np.zeros(16**4, bool)
    occ[:16**3] = True
    assert volume_fraction(occ) == pytest.approx(1 / 16)


def test_islands_face_connectivity():
    n = 4
    g = np.zeros((n,) * 4, bool)
    assert count_islands(g, n) == 0
    g[0, 0, 0, 0] = g[1, 0, 0, 0] = True  # face neighbours: one island
    assert count_islands(g, n) == 1
    g[3, 3, 3, 3] = True
    assert count_islands(g, n) == 2
    g[2, 1, 0, 0] = True  # touches (1,0,0,0) only diagonally: a third island
    assert count_islands(g.reshape(-1), n) == 3
    g[2, 0, 0, 0] = True  # bridges it by a face
    assert count_islands(g, n) == 2
    batch = np.stack([g.reshape(-1), np.zeros(n**4, bool), np.ones(n**4, bool)])
    np.testing.assert_array_equal(count_islands_batch(batch, n), [2, 0, 1])
    with pytest.raises(ValueError, match="shape"):
        count_islands(np.zeros(10, bool), n)


# ---------------------------------------------------------------- envelopes
def test_svm_envelope_contains_its_data(data_dir):
    rec = load_learning_rom(data_dir / "ROM_Subject1_impairedR_Active.mat")
    env = fit_envelope(rec.q, max_samples=1500, seed=0, name=rec.name)
    assert env.n_train == 1500
    inside = env.decision(rec.q) >= 0
    assert inside.mean() > 0.9  # nu = 0.02 of the training frames may fall outside
    occ = env.occupancy(16)
    assert occ.shape == (16**4,) and occ.dtype == bool
    assert 0 < occ.mean() < 0.5
    assert count_islands(occ) >= 1
    # the lower corner of Q (full adduction, extension, external rotation,
    # hyperextension) is nowhere near this impaired arm's data
    assert env.decision(SPACE.lower[None])[0] < 0
    again = fit_envelope(rec.q, max_samples=1500, seed=0)
    np.testing.assert_array_equal(again.occupancy(16), occ)


def test_fit_envelope_rejects_bad_input():
    with pytest.raises(ValueError, match="shape"):
        fit_envelope(np.zeros((20, 3)))
    q = SPACE.sample_uniform(np.random.default_rng(0), 50)
    with pytest.raises(ValueError, match="nu"):
        fit_envelope(q, nu=0.0)
    with pytest.raises(ValueError, match="gamma"):
        fit_envelope(q, gamma=-1.0)
    q[3, 2] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        fit_envelope(q)


def _brute_expected_iou(w, occ, vote, t):
    S = vote >= t - 1e-9
    wn = np.asarray(w, float) / np.sum(w)
    return sum(wn[k] * ((S & occ[k]).sum() / max((S | occ[k]).sum(), 1) if (S | occ[k]).any() else 1.0)
               for k in range(len(occ)))


def test_expected_iou_of_level_sets_matches_the_definition():
    from reach_drake.envelopes import expected_iou_levels, weighted_fraction

    rng = np.random.default_rng(0)
    occ = rng.random((30, 800)) < rng.uniform(0.1, 0.6, (30, 1))
    w = rng.random(30) ** 4
    bits = np.packbits(occ, axis=1)
    vote = weighted_fraction(w, bits, 800)
    t, e = expected_iou_levels(w, bits, 800, vote, mass=1.0)
    assert len(t) == 100 and t[0] == pytest.approx(0.01) and t[-1] == pytest.approx(1.0)
    for j in (1, 5, 30, 50, 77, 100):
        assert e[j - 1] == pytest.approx(_brute_expected_iou(w, occ, vote, t[j - 1]), abs=1e-12)
    # more members than ``samples``: systematic resampling, close to the exact value
    t, e_s = expected_iou_levels(w, bits, 800, vote, mass=1.0, samples=20)
    assert np.abs(e_s - e).max() < 0.05 and not np.allclose(e_s, e)


def test_expected_iou_estimate_decides_from_the_posterior():
    from reach_drake.envelopes import expected_iou_estimate, systematic_resample, weighted_fraction

    rng = np.random.default_rng(1)
    occ = rng.random((8, 512)) < 0.4
    bits = np.packbits(occ, axis=1)
    # one member holds all the mass: every level set is that member, the estimate is it
    w = np.zeros(8)
    w[3] = 1.0
    np.testing.assert_array_equal(expected_iou_estimate(w, bits, 512, weighted_fraction(w, bits, 512)), occ[3])
    # random posteriors: the chosen level set's expected IoU (by the definition) is never
    # below the 1/2 level set's, and above it for some posteriors (then it is another set)
    better = 0
    for seed in range(20):
        r = np.random.default_rng(seed)
        occ = r.random((12, 512)) < r.uniform(0.05, 0.7, (12, 1))
        bits = np.packbits(occ, axis=1)
        w = r.random(12) ** 3
        vote = weighted_fraction(w, bits, 512)
        est = expected_iou_estimate(w, bits, 512, vote, mass=1.0)
        t_est = vote[est].min() if est.any() else 1.0
        e_est = _brute_expected_iou(w, occ, vote, t_est)
        e_half = _brute_expected_iou(w, occ, vote, 0.5)
        assert e_est >= e_half - 1e-9
        better += e_est > e_half + 1e-6
    assert better >= 3
    # systematic resampling: each index floor or ceil of k w_i times
    w = rng.random(10)
    counts = np.bincount(systematic_resample(w, 37), minlength=10)
    expect = 37 * w / w.sum()
    assert counts.sum() == 37 and np.all(counts >= np.floor(expect)) and np.all(counts <= np.ceil(expect))
