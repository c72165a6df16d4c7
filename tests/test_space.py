import numpy as np
import pytest

from reach_drake.space import BOUNDS_DEG, JOINT_NAMES, SPACE


def test_order_and_bounds():
    assert JOINT_NAMES == ("shoulder_abduction", "shoulder_flexion", "shoulder_rotation", "elbow_flexion")
    np.testing.assert_allclose(np.rad2deg(SPACE.lower), BOUNDS_DEG[:, 0])
    # covers normative healthy ROM (AAOS): flexion 180, abduction 180, elbow 150, ER 90
    assert np.rad2deg(SPACE.upper[1]) >= 180 and np.rad2deg(SPACE.upper[0]) >= 180
    assert np.rad2deg(SPACE.upper[3]) >= 150 and np.rad2deg(SPACE.lower[2]) <= -90


def test_grid_shape_and_order():
    g = SPACE.grid(3)
    assert g.shape == (81, 4)
    assert np.all(SPACE.contains(g))
    # C order: last joint fastest
    assert g[0, 3] < g[1, 3] and g[0, 0] == g[1, 0]
    np.testing.assert_array_equal(SPACE.grid_index(g, 3).reshape(3, 3, 3, 3, 4)[1, 2, 0, 1], [1, 2, 0, 1])


def test_validate_names_the_joint():
    q = np.zeros((2, 4))
    q[1, 3] = 4.0
    with pytest.raises(ValueError, match=r"q\[1\].*elbow_flexion"):
        SPACE.validate(q)
    with pytest.raises(ValueError, match="shape"):
        SPACE.validate(np.zeros(3))
    with pytest.raises(ValueError, match="non-finite"):
        SPACE.validate([np.nan, 0, 0, 0])
    with pytest.raises(ValueError, match="unknown joint"):
        SPACE.index("wrist")


def test_samplers_deterministic():
    a = SPACE.sample_uniform(np.random.default_rng(7), 10)
    b = SPACE.sample_uniform(np.random.default_rng(7), 10)
    np.testing.assert_array_equal(a, b)
    s = SPACE.sample_sobol(64, seed=1)
    assert np.all(SPACE.contains(s))
