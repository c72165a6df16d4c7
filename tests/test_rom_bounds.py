import numpy as np

from reach_drake.field import FieldParams, rom_bounds


def test_box_bounds_recovered_by_line_search():
    lo, up = np.deg2rad([0, 10, -50, 10]), np.deg2rad([90, 120, 40, 120])
    b = rom_bounds(FieldParams.box(lo, up, alpha=100.0))
    np.testing.assert_allclose(b, np.rad2deg(np.concatenate([lo, up])), atol=1.5)


def test_carve_on_pair_shrinks_the_bound_through_the_heart():
    lo, up = np.deg2rad([0, 10, -50, 10]), np.deg2rad([90, 120, 40, 120])
    p = FieldParams(lower=lo, upper=up, weights=np.ones(4), centers=[[lo[0] + 0.1, up[3]]],
                    scales=[[3.0, 0.4]], rotations=[0.0], amplitudes=[1.0], signs=[-1.0],
                    pairs=[[0, 3]], alpha=100.0)
    b = rom_bounds(p)
    assert b[4 + 3] < 110  # elbow upper bound pulled down by the carve
    assert abs(b[4 + 1] - 120) < 2  # flexion untouched
