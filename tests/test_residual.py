"""The residual GP: Laplace classification with the bank's vote as prior mean."""

import numpy as np
import pytest
from scipy.optimize import minimize

from reach_drake.residual import (DEFAULT_RESIDUAL, ResidualConfig, ResidualGP, corrected_occupancy,
                                  prior_mean, rbf, vote_at)


def test_prior_mean_is_the_clipped_logit_of_the_vote():
    m = prior_mean([0.0, 0.5, 0.88, 1.0], 3.0)
    assert m[1] == pytest.approx(0.0)
    assert m[2] == pytest.approx(np.log(0.88 / 0.12))
    assert m[0] == pytest.approx(-3.0) and m[3] == pytest.approx(3.0)
    with pytest.raises(ValueError, match="1.5"):
        prior_mean([0.2, 1.5], 3.0)


def test_laplace_mode_matches_a_direct_optimisation():
    rng = np.random.default_rng(0)
    x = rng.random((12, 4))
    y = (rng.random(12) < 0.5).astype(float)
    m = rng.normal(0, 1.5, 12)
    cfg = ResidualConfig(variance=2.0, length=0.3, mean_clip=3.0)
    gp = ResidualGP(cfg).fit(x, y, m)
    K = rbf(x, x, cfg.variance, cfg.length) + 1e-8 * np.eye(12)
    Kinv = np.linalg.inv(K)

    def neg(f):
        g = m + f
        return -(np.sum(y * g - np.logaddexp(0, g)) - 0.5 * f @ Kinv @ f)

    f_hat = minimize(neg, np.zeros(12), method="BFGS", options={"gtol": 1e-10}).x
    # the latent at the training points is m + f_hat
    np.testing.assert_allclose(gp.latent(x, m), m + f_hat, atol=1e-4)


def test_without_observations_the_estimate_is_the_banks():
    vote = np.array([0.1, 0.49, 0.5, 0.9])
    grid = np.random.default_rng(1).random((4, 4))
    occ = corrected_occupancy(vote, grid, np.zeros((0, 4)), np.zeros(0), np.zeros(0))
    np.testing.assert_array_equal(occ, vote >= 0.5)


def test_failures_overrule_the_bank_by_its_confidence_and_locally_only():
    """One failure overrules a bank vote of 0.6 at that spot but not one of 0.95; eight
    failures there overrule 0.95 too; far away (> 4 length scales) the estimate stays the
    bank's; outcomes the bank explains change nothing where it is confident."""
    grid = np.stack(np.meshgrid(*[np.linspace(0, 1, 6)] * 4, indexing="ij"), -1).reshape(-1, 4)
    target = 0  # the grid's corner (0, 0, 0, 0)
    far = np.linalg.norm(grid - grid[target], axis=1) > 4 * DEFAULT_RESIDUAL.length
    assert far.any()
    one = np.zeros((1, 4))
    assert not corrected_occupancy(np.full(len(grid), 0.6), grid, one, [0.6], [0.0])[target]
    assert corrected_occupancy(np.full(len(grid), 0.95), grid, one, [0.95], [0.0])[target]
    xq = np.random.default_rng(0).normal(0.0, 0.01, (8, 4))
    vote = np.full(len(grid), 0.95)
    occ = corrected_occupancy(vote, grid, xq, np.full(8, 0.95), np.zeros(8), DEFAULT_RESIDUAL)
    assert not occ[target] and occ[far].all()
    assert corrected_occupancy(vote, grid, xq, np.full(8, 0.95), np.ones(8), DEFAULT_RESIDUAL).all()


def test_vote_at_counts_the_top_members_containing_each_candidate():
    F = np.array([[1.0, -1.0, 0.5], [-1.0, -1.0, 0.5], [1.0, 1.0, -0.5]])  # 3 members x 3 candidates
    w = np.array([0.5, 0.3, 0.2])
    np.testing.assert_allclose(vote_at(w, F, [0, 1, 2]), [0.7, 0.2, 0.8])
    # mass 0.5: only the heaviest member votes
    np.testing.assert_allclose(vote_at(w, F, [0, 1], mass=0.5), [1.0, 0.0])


def test_bad_inputs_name_the_value():
    gp = ResidualGP()
    with pytest.raises(ValueError, match="2.0"):
        gp.fit(np.zeros((2, 4)), [0, 2], [0, 0])
    with pytest.raises(ValueError, match="one row per observation"):
        gp.fit(np.zeros((2, 4)), [0, 1, 1], [0, 0])
    with pytest.raises(RuntimeError, match="before fit"):
        ResidualGP().latent(np.zeros((1, 4)), [0.0])
    with pytest.raises(ValueError, match="length"):
        ResidualConfig(length=-1.0).validate()
