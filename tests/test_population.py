"""Synthetic population: determinism, plausibility, spread, OOD, anchors."""

import numpy as np
import pytest

from reach_drake.anchors import CONDITIONS, OOD_CONDITIONS, anchor_vectors
from reach_drake.envelopes import count_islands_batch
from reach_drake.field import FieldParams, occupancy_grid, rom_bounds
from reach_drake.population import GeneratorConfig, generate, generate_ood


@pytest.fixture(scope="module")
def pop1000():
    return generate(1000, seed=123)


def test_deterministic_from_seed():
    a, b = generate(50, seed=7), generate(50, seed=7)
    for name in ("lower", "upper", "centers", "amplitudes"):
        np.testing.assert_array_equal(getattr(a.params, name), getattr(b.params, name))
    assert a.conditions == b.conditions
    c = generate(50, seed=8)
    assert not np.array_equal(a.params.lower, c.params.lower)


def test_connected_non_empty_and_spread(pop1000):
    occ = occupancy_grid(pop1000.params)
    islands = count_islands_batch(occ)
    assert (islands == 1).mean() >= 0.95
    vol = occ.mean(axis=1)
    assert vol.min() > 0
    # a spread of volumes from severe to mild
    assert np.percentile(vol, 5) < 0.02 and np.percentile(vol, 95) > 0.2
    assert np.percentile(vol, 95) / np.percentile(vol, 5) > 10


def test_without_the_connectivity_filter_most_are_still_connected():
    pop = generate(300, seed=5, config=GeneratorConfig(require_connected=False))
    assert (count_islands_batch(occupancy_grid(pop.params)) == 1).mean() >= 0.9


def test_conditions_shape_the_bounds(pop1000):
    bounds = rom_bounds(pop1000.params[:300])
    names = np.array(pop1000.conditions[:300])
    # severe rotator-cuff users lose flexion (Collin et al. 2014), normal users keep it
    rc = (names == "rotator_cuff_tear") & (pop1000.severity[:300] > 0.6)
    normal = names == "normal"
    assert rc.sum() > 3 and normal.sum() > 3
    assert np.median(bounds[rc, 4 + 1]) < np.median(bounds[normal, 4 + 1]) - 40
    # capsulitis loses external rotation (rotation lower bound rises toward 0)
    ac = (names == "adhesive_capsulitis") & (pop1000.severity[:300] > 0.6)
    assert np.median(bounds[ac, 2]) > np.median(bounds[normal, 2]) + 30


def test_ood_is_different_and_valid():
    ood = generate_ood(200, seed=3)
    names = set(ood.conditions)
    assert any(n in OOD_CONDITIONS for n in names)
    assert any("+" in n for n in names) and any(n.endswith("@extreme") for n in names)
    assert not names & set(CONDITIONS)
    assert isinstance(ood.params, FieldParams) and len(ood) == 200


def test_anchor_vectors_layout():
    a, names = anchor_vectors()
    assert a.shape == (3 * len(CONDITIONS), 8)
    assert np.all(a[:, :4] < a[:, 4:])
    assert set(names) == set(CONDITIONS)


def test_bad_size_is_named():
    with pytest.raises(ValueError, match="-3"):
        generate(-3)
