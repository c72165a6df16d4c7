"""Let the outcomes decide between the bank and a nonparametric classifier.

The belief's estimate is a mixture of its bank's members, so where no member resembles
the person (real recordings: the shipped bank's best member reaches IoU ~0.3 with the
shared arms) more queries stop helping. A GP classifier has no such ceiling but knows
nothing before its first outcomes (the ``gp_classifier`` baseline of ``bench active``).
The residual GP (:mod:`reach_drake.residual`) keeps the bank as prior mean and can only
bend it locally. Here the two are treated as competing *models* of the same outcomes and
averaged by their evidence (Bayesian model averaging with equal prior odds):

    P(bank | D) / P(GP | D) = p(D | bank) / p(D | GP),
    log p(D | model) = sum_t log p(y_t | q_t, D_<t, model)      (prequential; Dawid 1984)

Each term is the model's forecast of an outcome before seeing it:

* the bank's is the belief's own posterior predictive, sum_i w_i p(y_t | q_t, z_i) with
  the weights w of the (tempered) posterior after the first t - 1 outcomes and the full
  observation model (gamma and lapse of :class:`~reach_drake.belief.BeliefConfig`);
* the GP's is a zero-mean Laplace GP classifier on the first t - 1 outcomes, its
  logistic predictive averaged over the latent by the probit approximation.

The sum is a valid score of forecasts whatever chose the queries (the queries may depend
on past outcomes, not on the one forecast). The estimate is the averaged probability
that a configuration lies inside the envelope,

    P(x in E | D) = P(bank | D) vote(x) + P(GP | D) Phi(mu(x) / sigma(x)),

thresholded at 1/2, where vote(x) is the bank's posterior vote (the quantity whose 1/2
level set is the belief's estimate) and mu, sigma the GP latent's Laplace mean and
standard deviation. Before the first outcome both evidences are 0, the odds even, and
the estimate is the bank's (Phi(0) = 1/2).

*Measured, not adopted* (README "Active calibration"): with the belief's own queries the
bank's forecasts are 1/2 by construction (it asks where its predictive is 1/2), so its
evidence is t log 1/2 whatever the person, and the weights only say whether the GP beats
a coin at those queries. On the real arms it does (the bank is uninformed there), on
generated users it often does too, and the blurred average costs them about 0.1 IoU at
20 queries. A fair contest would need queries the bank did not choose.

Leave-one-out forecasts (:func:`bank_loo_log_predictive`, :func:`gp_loo_log_predictive`)
do not have that flaw: each outcome is forecast from all the others, so the bank's are
informed. :func:`gp_forecasts_better` compares the two; ``bench active``'s
``ours_hybrid`` uses it to hand the session to the GP (its queries and its estimate)
once the GP forecasts the held-out outcomes better.

The GP's hyper-parameters are those of the ``gp_classifier`` baseline (variance 10,
length 0.35 normalised joint units, chosen on generated users only:
``studies/results/gp_sweep.txt``); nothing here is fitted to recordings. Pure numpy; no
Drake.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import logsumexp, ndtr

from .belief import Belief, updated_logits
from .residual import ResidualConfig, ResidualGP

DEFAULT_GP = ResidualConfig(variance=10.0, length=0.35)
"""The competing GP's kernel: ``bench_active.GP_FIXED`` (the GP baseline's); the mean clip
is unused (zero prior mean)."""


def _fields_at(belief: Belief, ob) -> np.ndarray:
    """The bank's field values (N,) at an observation's query."""
    return belief.pool.FT[ob.index] if ob.index is not None else belief.pool.evaluate(ob.q[None])[:, 0]


def bank_log_predictive(belief: Belief) -> np.ndarray:
    """log p(y_t | q_t, D_<t) under the belief's bank for each of its observations (t,).

    Replays the belief's history from its prior with the belief's own update rule, so the
    forecast of outcome t uses exactly the posterior the belief held before it.
    """
    cfg = belief.config
    prior = belief.prior_logits
    l = prior.copy()
    out = np.empty(belief.n_observations)
    for t, ob in enumerate(belief.history):
        ll = belief.log_likelihood(_fields_at(belief, ob), ob.y)
        out[t] = logsumexp(l + ll) - logsumexp(l)
        l = updated_logits(l, ll, cfg, prior)
    return out


def _gp_log_forecasts(x, y, config: ResidualConfig, train) -> np.ndarray:
    """log p(y_t | x_t) of the zero-mean Laplace GP classifier fitted to the outcomes
    ``train(t, n)`` (an index array) for each t."""
    x = np.atleast_2d(np.asarray(x, dtype=float))
    y = np.asarray(y, dtype=float).reshape(-1)
    if len(x) != len(y):
        raise ValueError(f"x and y must have one row per observation; got {len(x)} and {len(y)}")
    out = np.empty(len(y))
    for t in range(len(y)):
        k = train(t, len(y))
        gp = ResidualGP(config).fit(x[k], y[k], np.zeros(len(k)))
        p1 = float(gp.predictive(x[t:t + 1], np.zeros(1))[0])
        out[t] = math.log(max(p1 if y[t] == 1 else 1.0 - p1, 1e-300))
    return out


def gp_log_predictive(x: np.ndarray, y: np.ndarray, config: ResidualConfig = DEFAULT_GP) -> np.ndarray:
    """log p(y_t | x_t, D_<t) of a zero-mean Laplace GP classifier, for t = 1..n (n,).

    x (n, 4) normalised configurations in the order observed, y (n,) outcomes in {0, 1}.
    The first forecast is the prior's, 1/2.
    """
    return _gp_log_forecasts(x, y, config, lambda t, n: np.arange(t))


def bank_probability(bank_log_evidence: float, gp_log_evidence: float) -> float:
    """P(bank | D) from the two log evidences with equal prior odds."""
    d = float(bank_log_evidence) - float(gp_log_evidence)
    if math.isnan(d):
        raise ValueError(f"log evidences must be numbers; got bank {bank_log_evidence!r}, GP {gp_log_evidence!r}")
    return 1.0 / (1.0 + math.exp(-d)) if d > -700 else 0.0


def averaged_occupancy(vote, grid_norm, x, y, bank_log_evidence: float,
                       config: ResidualConfig = DEFAULT_GP, gp_log_evidence: float | None = None):
    """The model-averaged estimate on a grid and the bank's posterior probability.

    vote (C,) the bank's posterior vote at the grid cells grid_norm (C, 4); x (n, 4), y (n,)
    the observed queries (normalised) and outcomes; bank_log_evidence the sum of
    :func:`bank_log_predictive`. ``gp_log_evidence`` defaults to the sum of
    :func:`gp_log_predictive` on (x, y). Returns (occupancy (C,) bool, P(bank | D)).
    """
    vote = np.asarray(vote, dtype=float)
    y = np.asarray(y, dtype=float).reshape(-1)
    if gp_log_evidence is None:
        gp_log_evidence = float(gp_log_predictive(x, y, config).sum())
    w_bank = bank_probability(bank_log_evidence, gp_log_evidence)
    if len(y) == 0:
        p_gp = np.full(len(vote), 0.5)
    else:
        gp = ResidualGP(config).fit(x, y, np.zeros(len(y)))
        mu = gp.latent(grid_norm, np.zeros(len(grid_norm)))
        sd = np.sqrt(gp.latent_variance(grid_norm))
        with np.errstate(divide="ignore", invalid="ignore"):
            p_gp = np.where(sd > 0, ndtr(mu / np.where(sd > 0, sd, 1.0)), (mu >= 0).astype(float))
    return w_bank * vote + (1.0 - w_bank) * p_gp >= 0.5, w_bank


# ------------------------------------------------------------ leave-one-out comparison
def bank_loo_log_predictive(belief: Belief) -> np.ndarray:
    """log p(y_t | q_t, D without t) under the bank for each observation (t,).

    The posterior without outcome t is the belief's with that outcome's tempered
    log-likelihood taken out (exact for the belief's update when ``forgetting`` is 1);
    its forecast is sum_i w_i p(y_t | q_t, z_i) as in :func:`bank_log_predictive`. Unlike
    the prequential forecasts, these are not 1/2 by construction at the belief's own
    queries: the other outcomes, later ones included, inform each.
    """
    cfg = belief.config
    if cfg.forgetting != 1.0:
        raise ValueError(f"leave-one-out needs forgetting = 1 (every outcome weighs the same); got {cfg.forgetting!r}")
    l = belief.logits
    out = np.empty(belief.n_observations)
    for t, ob in enumerate(belief.history):
        ll = belief.log_likelihood(_fields_at(belief, ob), ob.y)
        lm = l - cfg.eta * ll
        out[t] = logsumexp(lm + ll) - logsumexp(lm)
    return out


def gp_loo_log_predictive(x: np.ndarray, y: np.ndarray, config: ResidualConfig = DEFAULT_GP) -> np.ndarray:
    """log p(y_t | x_t, D without t) of the zero-mean Laplace GP classifier (n,), each from
    a fit to the other n - 1 outcomes."""
    return _gp_log_forecasts(x, y, config, lambda t, n: np.flatnonzero(np.arange(n) != t))


def gp_forecasts_better(belief: Belief, x: np.ndarray, config: ResidualConfig = DEFAULT_GP) -> bool:
    """Whether the GP classifier's mean leave-one-out log score on the belief's outcomes
    beats the bank's (x (n, 4): the observed queries, normalised, in the belief's order).
    No margin: the better forecaster of held-out outcomes wins."""
    ys = [ob.y for ob in belief.history]
    if not ys:
        return False
    return float(gp_loo_log_predictive(x, ys, config).mean()) > float(bank_loo_log_predictive(belief).mean())
