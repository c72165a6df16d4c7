"""Biomechanical anchors: single-DoF sweeps of the Drake arm under muscle weakness."""

import numpy as np
import pytest

from reach_drake.biomech_anchors import (MUSCLE_GROUPS, ArmStatics, biomechanical_anchor_set,
                                         weakened_strength)
from reach_drake.systems.human import Strength, gravity_torques_np


@pytest.fixture(scope="module")
def statics():
    return ArmStatics(steps=241)


def test_drake_gravity_torques_match_the_numpy_kinematics(statics):
    for j in range(4):
        np.testing.assert_allclose(statics.tau_g[j], gravity_torques_np(statics.q[j])[:, j], atol=1e-9)


@pytest.mark.parametrize("tension", [0.0, 1.0, 2.0])
def test_bounds_are_monotone_in_deficit_severity(statics, tension):
    healthy = statics.bounds_deg(Strength(), tension=tension)
    for group in MUSCLE_GROUPS:
        prev = healthy
        for s in np.linspace(0, 1, 11):
            b = statics.bounds_deg(weakened_strength(group, s), tension=tension)
            assert np.all(b[:, 0] >= prev[:, 0] - 1e-9) and np.all(b[:, 1] <= prev[:, 1] + 1e-9), (group, s)
            assert np.all(b[:, 0] <= b[:, 1])
            prev = b


def test_paralysis_shortens_the_movements_its_muscles_drive(statics):
    healthy = statics.bounds_deg(Strength())
    full = {g: statics.bounds_deg(weakened_strength(g, 1.0)) for g in MUSCLE_GROUPS}
    assert full["deltoid"][0, 1] < 45 < healthy[0, 1]  # cannot abduct against gravity
    assert full["rotator_cuff"][2, 0] > healthy[2, 0] + 30  # external rotation lost (band pulls in)
    assert full["triceps"][3, 0] > healthy[3, 0] + 30  # elbow held flexed by the band
    np.testing.assert_array_equal(full["triceps"][:3], healthy[:3])  # other joints untouched
    with pytest.raises(ValueError, match="unknown muscle group 'glutes'"):
        weakened_strength("glutes", 0.5)
    with pytest.raises(ValueError, match="severity"):
        weakened_strength("deltoid", 1.5)


def test_anchor_set_plugs_into_the_triplet_loss(statics):
    a = biomechanical_anchor_set(severities=(0.9, 1.0), statics=statics)
    assert a.kind == "biomechanical" and a.vectors.shape == (2 * len(MUSCLE_GROUPS), 8)
    assert sorted(set(a.labels)) == sorted(MUSCLE_GROUPS)
    assert np.all(a.vectors[:, :4] < a.vectors[:, 4:])


def test_the_shipped_anchor_file_is_a_fresh_simulation(tmp_path):
    from reach_drake.anchors import BIOMECH_ANCHORS_FILE, biomechanical_anchor_vectors
    from reach_drake.biomech_anchors import biomechanical_anchors, write_anchor_file

    shipped, labels = biomechanical_anchor_vectors()
    fresh, fresh_labels, _ = biomechanical_anchors()
    np.testing.assert_allclose(shipped, fresh, atol=1e-5)
    assert labels == fresh_labels
    # the writer round-trips, and a damaged file is an error naming it
    out = write_anchor_file(tmp_path / "a.json", severities=(1.0,))
    v, lab = biomechanical_anchor_vectors(out)
    assert v.shape == (len(MUSCLE_GROUPS), 8) and lab == list(MUSCLE_GROUPS)
    bad = tmp_path / "bad.json"
    bad.write_text('{"vectors": [[1, 2]], "labels": ["x"]}')
    with pytest.raises(ValueError, match="bad.json"):
        biomechanical_anchor_vectors(bad)
    assert BIOMECH_ANCHORS_FILE.name == "biomech_anchors.json"


def test_training_uses_both_anchor_kinds_by_default():
    from reach_drake.latent.train import TrainConfig, default_anchor_sets

    kinds = [a.kind for a in default_anchor_sets()]
    assert kinds == ["clinical", "biomechanical"]
    assert [a.kind for a in default_anchor_sets(TrainConfig(w_biomech=0.0))] == ["clinical"]
