"""Bank vs GP classifier, averaged by prequential evidence (reach_drake.model_choice)."""

import math

import numpy as np
import pytest
from scipy.special import expit

from reach_drake.belief import Belief, BeliefConfig, CandidatePool
from reach_drake.model_choice import (DEFAULT_GP, averaged_occupancy, bank_log_predictive, bank_loo_log_predictive,
                                      gp_forecasts_better, gp_log_predictive, gp_loo_log_predictive)
from reach_drake.residual import ResidualConfig, ResidualGP, rbf
from reach_drake.space import SPACE


def _pool(F, seed=0):
    return CandidatePool(CandidatePool.sample_configs(F.shape[1], seed=seed), F)


@pytest.mark.parametrize("lapse", [0.0, 0.05])
def test_bank_forecasts_are_the_beliefs_own_before_each_outcome(lapse):
    """Each term is log sum_i w_i p(y | q, z_i) with the weights the belief held just before
    that outcome (checked against the live belief, update by update)."""
    rng = np.random.default_rng(3)
    F = rng.normal(0.0, 0.1, (40, 64)).astype(np.float32)
    cfg = BeliefConfig(lapse=lapse, method="dense", tree_depth=0)
    b = Belief(_pool(F), cfg)
    expected = []
    for _ in range(12):
        j = int(b.next_query()[0])
        y = int(rng.random() < 0.5)
        p1 = (1 - lapse) * expit(F[:, j].astype(float) / cfg.gamma) + lapse / 2
        p1 = float(b.weights @ p1)
        expected.append(math.log(p1 if y else 1 - p1))
        b.update(j, y)
    np.testing.assert_allclose(bank_log_predictive(b), expected, rtol=1e-10, atol=1e-12)


def test_gp_variance_and_first_forecast():
    """The first forecast is the prior's 1/2; the Laplace latent variance is
    k** - k*^T (K + W^-1)^-1 k* (R&W Eq. 3.24)."""
    rng = np.random.default_rng(0)
    x = rng.random((10, 4))
    y = (x[:, 0] > 0.5).astype(float)
    lp = gp_log_predictive(x, y)
    assert lp.shape == (10,) and lp[0] == pytest.approx(math.log(0.5))
    cfg = ResidualConfig(variance=2.0, length=0.4)
    gp = ResidualGP(cfg).fit(x, y, np.zeros(10))
    xs = rng.random((5, 4))
    pi = expit(gp.latent(x, np.zeros(10)))
    W = pi * (1 - pi)
    K = rbf(x, x, cfg.variance, cfg.length) + 1e-8 * np.eye(10)
    ks = rbf(x, xs, cfg.variance, cfg.length)
    direct = cfg.variance - np.einsum("ij,ij->j", ks, np.linalg.solve(K + np.diag(1 / W), ks))
    np.testing.assert_allclose(gp.latent_variance(xs), direct, rtol=1e-6, atol=1e-9)
    assert np.all(gp.latent_variance(xs) < cfg.variance)


def test_the_evidence_picks_the_model_that_forecast_better():
    """A bank of boxes that all miss the person (the truth is a half space no member
    resembles) loses to the GP once outcomes come in; a bank holding the truth keeps the
    evidence, and the averaged estimate is then its vote."""
    rng = np.random.default_rng(1)
    qn = rng.random((300, 4))
    q = SPACE.lower + qn * SPACE.span
    truth = 0.6 * (qn[:, 0] - 0.5)  # reachable where the first joint is past its middle
    wrong = np.stack([0.6 * (0.3 - np.abs(qn[:, k] - c)) for k in (1, 2, 3) for c in (0.2, 0.5, 0.8)])
    cfg = BeliefConfig(method="dense", tree_depth=0)
    order = rng.permutation(300)[:40]
    ys = (rng.random(40) < expit(truth[order] / cfg.gamma)).astype(int)
    ev = {}
    for name, F in (("wrong", wrong), ("right", np.vstack([wrong, truth[None]]))):
        b = Belief(CandidatePool(q, F.astype(np.float32)), cfg)
        for j, y in zip(order, ys):
            b.update(int(j), int(y))
        ev[name] = float(bank_log_predictive(b).sum())
    ev_gp = float(gp_log_predictive(qn[order], ys).sum())
    assert ev["wrong"] < ev_gp < ev["right"]
    grid = rng.random((500, 4))
    vote = (grid[:, 1] > 0.5).astype(float)  # any vote: the weight decides
    occ, w = averaged_occupancy(vote, grid, qn[order], ys, ev["right"])
    assert w > 0.99 and np.array_equal(occ, vote >= 0.5)
    occ, w = averaged_occupancy(vote, grid, qn[order], ys, ev["wrong"])
    assert w < 0.01
    # the GP's estimate: mostly the true half space
    assert np.mean(occ == (grid[:, 0] > 0.5)) > 0.85


def test_without_outcomes_the_estimate_is_the_banks():
    vote = np.array([0.1, 0.49, 0.5, 0.9])
    occ, w = averaged_occupancy(vote, np.random.default_rng(0).random((4, 4)), np.zeros((0, 4)), [], 0.0)
    assert w == 0.5 and np.array_equal(occ, vote >= 0.5)


def test_the_competing_gp_is_the_baselines():
    from reach_drake.studies.bench_active import GP_FIXED

    assert (DEFAULT_GP.variance, DEFAULT_GP.length) == tuple(GP_FIXED)


def test_bad_inputs_name_the_value():
    with pytest.raises(ValueError, match="one row per observation"):
        gp_log_predictive(np.zeros((3, 4)), [0, 1])
    with pytest.raises(ValueError, match="nan"):
        averaged_occupancy(np.zeros(2), np.zeros((2, 4)), np.zeros((0, 4)), [], float("nan"))


def test_bank_leave_one_out_is_the_posterior_refitted_without_that_outcome():
    rng = np.random.default_rng(5)
    F = rng.normal(0.0, 0.1, (30, 48)).astype(np.float32)
    cfg = BeliefConfig(lapse=0.05, method="dense", tree_depth=0)
    pool = _pool(F)
    b = Belief(pool, cfg)
    obs = [(int(j), int(rng.random() < 0.5)) for j in rng.choice(48, 9, replace=False)]
    for j, y in obs:
        b.update(j, y)
    loo = bank_loo_log_predictive(b)
    for t, (j, y) in enumerate(obs):
        other = Belief(pool, cfg)
        for k, (j2, y2) in enumerate(obs):
            if k != t:
                other.update(j2, y2)
        p = float(other.weights @ np.exp(other.log_likelihood(F[:, j], y)))
        assert loo[t] == pytest.approx(math.log(p), rel=1e-9)
    with pytest.raises(ValueError, match="forgetting"):
        bank_loo_log_predictive(Belief(pool, BeliefConfig(forgetting=0.9, method="dense", tree_depth=0)))


def test_gp_leave_one_out_and_the_hand_over_test():
    """The GP's held-out forecasts beat a coin on a clean boundary; the hand-over test
    says the GP forecasts better than a bank whose members all miss the person, and not
    better than a bank holding the person's own field."""
    rng = np.random.default_rng(1)
    qn = rng.random((300, 4))
    q = SPACE.lower + qn * SPACE.span
    truth = 0.6 * (qn[:, 0] - 0.5)
    wrong = np.stack([0.6 * (0.3 - np.abs(qn[:, k] - c)) for k in (1, 2, 3) for c in (0.2, 0.5, 0.8)])
    cfg = BeliefConfig(method="dense", tree_depth=0)
    order = rng.permutation(300)[:40]
    ys = (rng.random(40) < expit(truth[order] / cfg.gamma)).astype(int)
    assert gp_loo_log_predictive(qn[order], ys).mean() > math.log(0.5)
    verdict = {}
    for name, F in (("wrong", wrong), ("right", np.vstack([wrong, truth[None]]))):
        b = Belief(CandidatePool(q, F.astype(np.float32)), cfg)
        assert not gp_forecasts_better(b, np.zeros((0, 4)))  # no outcome: the bank stays
        for j, y in zip(order, ys):
            b.update(int(j), int(y))
        verdict[name] = gp_forecasts_better(b, qn[order])
    assert verdict == {"wrong": True, "right": False}
