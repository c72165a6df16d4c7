"""studies/protocol_users.py: a generated user recorded by the simulated range-of-motion
protocol stays inside the user's field, each individual-joint test reaches the user's limit
along its joint, and the recording is reproducible from its seed."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "studies"))
import protocol_users as pu  # noqa: E402

from reach_drake.field import evaluate, occupancy_grid  # noqa: E402
from reach_drake.population import generate  # noqa: E402
from reach_drake.space import SPACE  # noqa: E402


@pytest.fixture(scope="module")
def users():
    pop = generate(6, seed=21)
    return pop, occupancy_grid(pop.params).reshape(6, -1)


def test_frames_are_inside_the_field_and_q(users):
    pop, occ = users
    for k in range(6):
        q = pu.record_user(pop.params[k], occ[k], np.random.default_rng(k))
        assert q.shape[0] > 100 and q.shape[1] == 4
        assert np.all(evaluate(pop.params[k], q) >= 0)
        assert np.all(q >= SPACE.lower) and np.all(q <= SPACE.upper)


def test_each_test_reaches_the_limit_along_its_joint(users, monkeypatch):
    monkeypatch.setattr(pu, "SWAY_DEG", 0.0)  # no sway: a test moves its joint only
    pop, occ = users
    span = SPACE.upper - SPACE.lower
    checked = 0
    for k in range(6):
        p, inside_q = pop.params[k], SPACE.grid(16)[occ[k]]
        for joint, base_deg in pu.TESTS_DEG:
            path = pu.joint_test(p, joint, np.deg2rad(base_deg), inside_q, np.random.default_rng(k))
            others = [j for j in range(4) if j != joint]
            assert np.ptp(path[:, others], axis=0).max() < 1e-12  # the others stay put
            assert np.isclose(path[0, joint], path[-1, joint])  # and the test returns to its start
            step = span[joint] / np.ceil(span[joint] / np.deg2rad(pu.STEP_DEG))
            for i, sign in ((np.argmin(path[:, joint]), -1), (np.argmax(path[:, joint]), 1)):
                end = path[i]
                if evaluate(p, end[None])[0] < 0:
                    continue  # a start just outside the field, with no inside interval along this line
                beyond = end.copy()
                beyond[joint] += sign * step
                in_q = SPACE.lower[joint] - 1e-9 <= beyond[joint] <= SPACE.upper[joint] + 1e-9
                # one sample beyond the test's extreme is outside the field or outside Q
                assert not in_q or evaluate(p, beyond[None])[0] < 0, (k, joint, np.rad2deg(end))
                checked += 1
    assert checked >= 40  # most of the 6 users x 5 tests x 2 ends were checked


def test_reproducible_and_the_parts_add_up(users):
    pop, occ = users
    p, o = pop.params[0], occ[0]
    a = pu.record_user(p, o, np.random.default_rng(5))
    b = pu.record_user(p, o, np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    t = pu.record_user(p, o, np.random.default_rng(5), free=False)
    f = pu.record_user(p, o, np.random.default_rng(6), tests=False)
    assert 0 < t.shape[0] < a.shape[0] and 0 < f.shape[0] < a.shape[0]


def test_bad_input_is_named(users):
    pop, occ = users
    with pytest.raises(ValueError, match="empty"):
        pu.record_user(pop.params[0], np.zeros_like(occ[0]), np.random.default_rng(0))
    with pytest.raises(ValueError, match="tests or free"):
        pu.record_user(pop.params[0], occ[0], np.random.default_rng(0), tests=False, free=False)
