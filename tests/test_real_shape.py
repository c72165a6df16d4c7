"""studies/real_shape.py: the pairwise-structure measures on shapes whose answers are known."""

import runpy
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "studies" / "real_shape.py"


def test_pairwise_structure_of_a_box_a_ball_and_a_diagonal():
    ns = runpy.run_path(str(SCRIPT))
    ps = ns["pairwise_structure"]
    n = 16
    g = np.indices((n,) * 4).reshape(4, -1).T
    box = np.all((g >= 3) & (g <= 10), axis=1)
    r = ps(box)
    assert r["fill"] == 1.0 and r["projection_fill"] == [1.0] * 6 and r["pairwise_intersection_iou"] == 1.0
    c = (g - 7.5) / 8.0
    ball = (c**2).sum(1) <= 1.0
    r = ps(ball)
    assert r["fill"] == pytest.approx(np.pi**2 / 32, abs=0.04)  # 4-ball / its cube
    assert 0.7 < r["projection_fill"][0] < 0.85  # a disc in its square: pi / 4
    assert r["pairwise_intersection_iou"] < 1.0  # a ball is not the product of its shadows
    # the 4-D diagonal band |sum x - const| small: every 2-D shadow is full, the body thin
    band = np.abs(g.sum(1) - 30) <= 2  # 5 of the 61 levels of the sum: about 21% of the cube
    r = ps(band)
    assert r["projection_fill"] == [1.0] * 6 and r["fill"] < 0.25
    assert r["pairwise_intersection_iou"] == pytest.approx(r["fill"])  # the shadows say nothing
    with pytest.raises(ValueError, match="empty"):
        ps(np.zeros(n**4, bool))


def test_best_iou_and_ellipsoid_cut():
    ns = runpy.run_path(str(SCRIPT))
    occ = np.array([[1, 1, 0, 0], [1, 1, 1, 1]], bool)
    real = np.array([[1, 1, 1, 0]], bool)
    assert ns["best_iou"](occ, real) == pytest.approx([3 / 4])
    q = np.random.default_rng(0).uniform(-1, 1, (500, 4))
    full = np.ones((3, 500), bool)
    cut = ns["ellipsoid_cut"](full, -np.ones((3, 4)), np.ones((3, 4)), q, (0.5, 1.0), np.random.default_rng(1))
    assert cut.shape == full.shape and not (cut & ~full).any() and 0 < cut.mean() < 0.5
