"""Tests of reach_drake.fit: fitting the compositional field to an occupancy."""

from dataclasses import replace

import numpy as np
import pytest

from reach_drake.envelopes import iou
from reach_drake.field import (
    FieldParams,
    default_structure,
    evaluate,
    evaluate_grid,
    occupancy_grid,
)
from reach_drake.fit import FitSettings, _GridField, both_signs_split, fit_occupancy
from reach_drake.space import SPACE

FAST = FitSettings(box_steps=60, steps=150, widths_cells=(2.0,), flip_fractions=(0.5, 1.0))
TINY = FitSettings(box_steps=20, steps=30, widths_cells=(2.0,), flip_fractions=(1.0,))


def _synthetic_field() -> FieldParams:
    """A box carved by a negative primitive on (flexion, elbow) and widened by a
    positive one on (abduction, rotation)."""
    lo = SPACE.lower + 0.25 * SPACE.span
    up = SPACE.upper - 0.2 * SPACE.span
    mid = (lo + up) / 2
    return FieldParams(
        lower=lo, upper=up, weights=np.array([1.0, 2.0, 0.7, 1.0]),
        centers=np.array([[up[1], up[3]], [up[0], mid[2]]]),
        scales=np.array([[0.8, 0.6], [0.5, 0.9]]),
        rotations=np.array([0.4, 0.0]),
        amplitudes=np.array([1.2, 0.4]),
        signs=np.array([-1.0, 1.0]), pairs=np.array([[1, 3], [0, 2]]),
    )


def test_recovers_a_known_synthetic_field():
    target = occupancy_grid(_synthetic_field())
    assert 0.05 < target.mean() < 0.5
    res = fit_occupancy(target, 2, 1, settings=FAST)
    assert res.iou > 0.9
    assert res.iou > res.iou_box  # the primitives earn their keep
    assert res.iou == pytest.approx(iou(occupancy_grid(res.params), target))
    assert res.params.num_primitives == 12


def test_box_only_fit_of_a_box():
    box = FieldParams.box(SPACE.lower + 0.2 * SPACE.span, SPACE.upper - 0.35 * SPACE.span)
    target = occupancy_grid(box)
    res = fit_occupancy(target, 0, 0, settings=FAST)
    assert res.params.num_primitives == 0
    assert res.iou > 0.97


def test_subtractive_only_and_determinism():
    target = occupancy_grid(_synthetic_field())
    a = fit_occupancy(target, 1, 1, seed=3, settings=TINY)
    b = fit_occupancy(target, 1, 1, seed=3, settings=TINY)
    assert np.all(a.params.signs == -1)
    np.testing.assert_array_equal(a.params.centers, b.params.centers)
    np.testing.assert_array_equal(a.params.lower, b.params.lower)
    assert a.iou == b.iou


def test_grid_field_matches_numpy_field():
    rng = np.random.default_rng(1)
    pairs, signs = default_structure(3, 2)
    k = len(signs)
    p = FieldParams(
        lower=SPACE.lower + 0.2 * SPACE.span, upper=SPACE.upper - 0.3 * SPACE.span,
        weights=np.array([0.3, 3.5, 1.0, 2.0]),
        centers=SPACE.lower[pairs] + rng.random((k, 2)) * SPACE.span[pairs],
        scales=0.2 + rng.random((k, 2)), rotations=rng.normal(size=k),
        amplitudes=rng.random(k), signs=signs, pairs=pairs,
    )
    model = _GridField(p, 16, SPACE, np.full((k, 2), 0.05))
    f = model.values(model.constrained()).detach().numpy().reshape(-1)
    np.testing.assert_allclose(f, evaluate(p, SPACE.grid(16)), atol=1e-9)
    np.testing.assert_allclose(f, evaluate_grid(p), atol=1e-9)


def test_both_signs_split():
    assert [both_signs_split(k) for k in range(6)] == [0, 1, 1, 2, 2, 3]
    with pytest.raises(ValueError):
        both_signs_split(-1)


def test_bad_targets():
    with pytest.raises(ValueError, match="empty"):
        fit_occupancy(np.zeros(16**4, bool), 1, 1)
    with pytest.raises(ValueError, match="shape"):
        fit_occupancy(np.ones(100, bool), 1, 1)
    with pytest.raises(ValueError, match="boolean"):
        fit_occupancy(np.ones(16**4), 1, 1)
    with pytest.raises(ValueError, match="negative_per_pair"):
        fit_occupancy(np.ones(16**4, bool), 1, 2)


def test_warm_start_keeps_the_smaller_model():
    target = occupancy_grid(_synthetic_field())
    small = fit_occupancy(target, 1, 1, settings=TINY)
    grown = fit_occupancy(target, 2, 1, init=small.params, settings=TINY)
    assert grown.params.num_primitives == 12
    assert grown.iou >= small.iou
    assert np.array_equal(grown.params.signs, np.tile([-1.0, 1.0], 6))
    with pytest.raises(ValueError, match="more primitives on pair"):
        fit_occupancy(target, 2, 0, init=small.params, settings=TINY)


def test_capacity_reports_the_better_of_scratch_and_warm_start():
    from reach_drake.studies.capacity import _fit_structure

    target = occupancy_grid(_synthetic_field())
    log: list = []
    small = _fit_structure(target, 1, 1, 0, TINY, log, "synthetic")
    assert [r["start"] for r in log] == ["scratch"]  # nothing to warm-start from
    grown = _fit_structure(target, 2, 1, 0, TINY, log, "synthetic", warm=small)
    assert [r["start"] for r in log] == ["scratch", "scratch", "warm"]
    assert grown.iou == max(log[1]["iou"], log[2]["iou"])
    assert grown.iou >= small.iou  # more primitives never score below the smaller model


def test_fitted_box_stays_in_the_joint_space():
    # a 4-D ball touching Q's walls: a subtractive-only fit with a free box moves its
    # sides radians beyond Q and carves the large constant inside (earlier protocol)
    u = (SPACE.grid(16) - SPACE.lower) / SPACE.span
    target = (((u - 0.5) / 0.55) ** 2).sum(axis=1) <= 1
    inside = fit_occupancy(target, 2, 2, settings=TINY)
    assert np.all(inside.params.lower >= SPACE.lower) and np.all(inside.params.upper <= SPACE.upper)
    assert inside.iou > 0.75
    free = fit_occupancy(target, 2, 2, settings=replace(TINY, box_in_space=False))
    assert np.any(free.params.lower < SPACE.lower - 1.0)


def test_box_in_space_parametrisation_round_trips():
    p = FieldParams.box(SPACE.lower + 0.1 * SPACE.span, SPACE.upper - 0.4 * SPACE.span)
    model = _GridField(p, 16, SPACE, np.zeros((0, 2)), box_in_space=True)
    c = model.constrained()
    np.testing.assert_allclose(c["lower"].detach().numpy(), p.lower, atol=1e-12)
    np.testing.assert_allclose(c["upper"].detach().numpy(), p.upper, atol=1e-12)
    wide = FieldParams.box(SPACE.lower - 1.0, SPACE.upper + 1.0)  # clipped into Q
    c = _GridField(wide, 16, SPACE, np.zeros((0, 2)), box_in_space=True).constrained()
    np.testing.assert_allclose(c["lower"].detach().numpy(), SPACE.lower, atol=1e-5)
    np.testing.assert_allclose(c["upper"].detach().numpy(), SPACE.upper, atol=1e-5)


def test_box_sides_on_the_wall_can_move_inward():
    # envelopes spanning a joint's whole range start with box sides on Q's walls; those
    # sides must get gradients (|a| has a zero derivative at a = 0, a sigmoid a tiny one)
    model = _GridField(FieldParams.box(SPACE.lower, SPACE.upper), 16, SPACE, np.zeros((0, 2)),
                       box_in_space=True)
    c = model.constrained()
    (c["lower"].sum() - c["upper"].sum()).backward()
    assert np.all(np.abs(model.raw["center"].grad.numpy()) == 1.0)
    assert np.all(np.abs(model.raw["half"].grad.numpy()) == 1.0)


def test_signed_distance_on_a_hand_made_grid():
    from reach_drake.fit import signed_distance

    occ = np.zeros((16,) * 4, dtype=bool)
    occ[4:12, 4:12, 4:12, 4:12] = True
    cell = np.full(4, 0.1)
    d = signed_distance(occ, cell)
    assert np.all(d[occ] > 0) and np.all(d[~occ] < 0)
    assert d[7, 7, 7, 7] == pytest.approx(4 * 0.1 - 0.05)  # 4 cells to the first empty one
    assert d[4, 7, 7, 7] == pytest.approx(0.05)  # on the edge: half a cell inside
    assert d[1, 7, 7, 7] == pytest.approx(-(3 * 0.1 - 0.05))
    assert d[2, 2, 7, 7] == pytest.approx(-(np.hypot(0.2, 0.2) - 0.05))  # Euclidean
    with pytest.raises(ValueError, match="both occupied and empty"):
        signed_distance(np.ones((16,) * 4, bool), cell)


def test_distance_weight_makes_the_fitted_field_distance_like():
    target = occupancy_grid(_synthetic_field())
    plain = fit_occupancy(target, 2, 1, settings=replace(TINY, amplitude_l2=0.0))
    calibrated = fit_occupancy(target, 2, 1, settings=replace(TINY, distance_weight=0.1))
    from reach_drake.fit import signed_distance

    d = signed_distance(target.reshape((16,) * 4), SPACE.span / 16).reshape(-1)
    err = [np.mean((evaluate_grid(r.params) - d) ** 2) for r in (plain, calibrated)]
    assert err[1] < err[0]
    assert calibrated.iou > 0.8
    with pytest.raises(ValueError, match="distance_weight"):
        FitSettings(distance_weight=-1.0)
