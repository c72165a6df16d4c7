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


# ------------------------------------------------------------ coupled joint limits
from reach_drake.anchors import (  # noqa: E402
    COUPLED_LIMITS,
    VAIRO_90_ABDUCTION_DEG,
    WANG_AXIAL_ARC_DEG,
    coupled_limit,
    humerus_elevation_plane,
)
from reach_drake.field import evaluate  # noqa: E402
from reach_drake.population import coupled_templates, fill_ratio  # noqa: E402


@pytest.fixture(scope="module")
def healthy():
    """A healthy user without noise or generic primitives: only the box + coupled limits."""
    cfg = GeneratorConfig(bound_noise_deg=0.0, active_fraction=0.0, normal_fraction=1.0, coupled_limits=True)
    return generate(1, seed=0, config=cfg).params[0]


def _feasible_run(p, q_fixed, joint, lo_deg, hi_deg):
    t = np.deg2rad(np.linspace(lo_deg, hi_deg, 901))
    q = np.tile(np.deg2rad(q_fixed), (t.size, 1))
    q[:, joint] = t
    ok = t[evaluate(p, q) >= 0]
    assert ok.size, f"nothing feasible along joint {joint} at {q_fixed}"
    return np.rad2deg(ok.min()), np.rad2deg(ok.max())


def test_every_coupled_fact_cites_a_source():
    for f in COUPLED_LIMITS.values():
        assert len(f.knots) == len(f.values) >= 2 and np.all(np.diff(f.knots) > 0)
        assert any(name in f.source for name in ("Haering", "Vairo", "Wang"))
    # the cited figures, as tabulated
    assert coupled_limit("max_elevation_by_plane", 0.0) == pytest.approx(174.9)
    assert coupled_limit("max_elevation_by_plane", 90.0) == pytest.approx(162.3)
    assert coupled_limit("external_rotation_by_elevation", 90.0) == pytest.approx(VAIRO_90_ABDUCTION_DEG[0])
    assert coupled_limit("internal_rotation_by_elevation", 90.0) == pytest.approx(VAIRO_90_ABDUCTION_DEG[1])
    arc0 = sum(coupled_limit(n, 0.0) for n in ("external_rotation_by_elevation", "internal_rotation_by_elevation"))
    arc180 = sum(coupled_limit(n, 180.0) for n in ("external_rotation_by_elevation", "internal_rotation_by_elevation"))
    assert (arc0, arc180) == pytest.approx(WANG_AXIAL_ARC_DEG)


def test_humerus_elevation_matches_the_arm_model():
    from reach_drake.systems.human import DEFAULT_BODY, P_WSHOULDER, _chain

    rng = np.random.default_rng(0)
    q = rng.uniform([-0.5, -1.0, -1.0, 0.0], [3.0, 3.0, 1.0, 2.0], size=(50, 4))
    ch = _chain(q, DEFAULT_BODY)
    d = (ch.p_WElbow - P_WSHOULDER) / DEFAULT_BODY.upper_arm_length
    elev, plane = humerus_elevation_plane(q[:, 0], q[:, 1])
    np.testing.assert_allclose(np.cos(elev), -d[:, 2], atol=1e-9)
    np.testing.assert_allclose(np.arctan2(d[:, 0], -d[:, 1]), plane, atol=1e-9)


def test_healthy_rotation_arc_shrinks_with_elevation(healthy):
    # Wang et al. 1998: ~157 deg arm down, ~94 deg arm vertical; the generated healthy
    # user can elevate to ~170 (Haering), so compare arm down with the highest abduction
    lo0, hi0 = _feasible_run(healthy, [0, 0, 0, 70], 2, -105, 120)
    lo_hi, hi_hi = _feasible_run(healthy, [160, 0, 0, 70], 2, -105, 120)
    arc0, arc_hi = hi0 - lo0, hi_hi - lo_hi
    assert abs(arc0 - WANG_AXIAL_ARC_DEG[0]) < 15
    assert arc_hi < arc0 - 25
    assert arc_hi < coupled_limit("external_rotation_by_elevation", 160) + coupled_limit(
        "internal_rotation_by_elevation", 160) + 20


def test_healthy_rotation_at_90_abduction_near_vairo(healthy):
    lo, hi = _feasible_run(healthy, [90, 0, 0, 70], 2, -105, 120)
    er, ir = -lo, hi
    assert abs(er - VAIRO_90_ABDUCTION_DEG[0]) < 15
    assert abs(ir - VAIRO_90_ABDUCTION_DEG[1]) < 15
    # ER at 90 abduction exceeds IR, as in Vairo et al.
    assert er > ir + 15


def test_healthy_max_elevation_depends_on_the_plane(healthy):
    # Haering 2015: abduction 174.9 > flexion 162.3 > behind the body (plane -90) 73.3
    _, abd = _feasible_run(healthy, [0, 0, 0, 70], 0, 0, 185)
    _, flex = _feasible_run(healthy, [0, 0, 0, 70], 1, 0, 180)
    ext, _ = _feasible_run(healthy, [0, 0, 0, 70], 1, -60, 0)
    assert abs(abd - 174.9) < 20 and abs(flex - 162.3) < 20 and abs(-ext - 73.3) < 20
    assert abd > flex > -ext + 40
    # a box edge alone would allow abduction with the arm behind the body; the sinus does not
    assert evaluate(healthy, np.deg2rad([[150, -40, 0, 70]]))[0] < 0
    assert evaluate(healthy, np.deg2rad([[60, 40, 0, 70]]))[0] > 0


def test_impairment_acts_on_the_coupled_limits():
    # a user whose abduction is halved loses internal rotation at a lower abduction too
    cfg = GeneratorConfig(bound_noise_deg=0.0, active_fraction=0.0)
    from reach_drake.population import _coupled_primitives, _healthy_box

    box = _healthy_box()
    lo, hi = box[:, 0].copy(), box[:, 1].copy()
    c_full = _coupled_primitives((0, 2), lo, hi, cfg.alpha)[0]
    hi_half = hi.copy()
    hi_half[0] *= 0.5
    c_half = _coupled_primitives((0, 2), lo, hi_half, cfg.alpha)[0]
    pos = c_full[:, 0] > 0
    np.testing.assert_allclose(c_half[pos, 0], 0.5 * c_full[pos, 0])
    np.testing.assert_allclose(c_half[:, 1], c_full[:, 1])


def test_templates_fit_the_published_surfaces():
    assert coupled_templates()["agreement"] > 0.9


def test_coupled_limits_lower_the_fill_ratio():
    box_like = generate(150, seed=11, config=GeneratorConfig(coupled_limits=False))
    coupled = generate(150, seed=11, config=GeneratorConfig(coupled_limits=True))
    f0 = fill_ratio(occupancy_grid(box_like.params))
    f1 = fill_ratio(occupancy_grid(coupled.params))
    assert np.median(f1) < np.median(f0) - 0.04
    # the fill ratio of a box is 1 and of an L-shape 3/4
    occ = np.zeros((16,) * 4, bool)
    occ[2:6, 3:9, 1:4, 5:7] = True
    assert fill_ratio(occ.reshape(-1)) == pytest.approx(1.0)
    occ[2:4, 3:6] = False
    assert fill_ratio(occ.reshape(-1)) == pytest.approx(0.75)
