"""A Gaussian-process correction of the belief's estimate where the bank cannot express the person.

The belief (``belief.py``) can only return a mixture of its bank's members. When the
person's envelope is unlike every member (real recordings: the shipped bank's best
member reaches IoU ~0.3 with the shared arms, README "Active calibration"), more queries
stop helping however well they are chosen. A nonparametric classifier has no such
ceiling but knows nothing before its first queries (the ``gp_classifier`` baseline: IoU 0
until it has seen both outcomes). :class:`ResidualGP` combines the two: the bank's
posterior is the GP's prior *mean*, and a zero-mean GP on the residual lets the observed
outcomes overrule it locally,

    g(x) = m(x) + r(x),   r ~ GP(0, s2 * exp(-|x - x'|^2 / (2 l^2))),
    P(y = 1 | x) = sigmoid(g(x)),
    m(x) = clip(logit(p_bank(x)), -m_clip, m_clip),

where p_bank(x) is the posterior vote of the bank at x (the share of posterior mass on
members whose envelope contains x, the quantity whose >= 0.5 level set is the belief's
estimate) and x are joint angles normalised to the box Q (``JointSpace.normalize``). With
no observation, or with observations the bank already explains, the estimate is the
belief's; the clip bounds how strongly the bank can hold a region against the evidence
(|m| <= 5: p_bank is trusted up to 99.3%).

Inference is the Laplace approximation (Rasmussen & Williams, *Gaussian Processes for
Machine Learning*, 2006, Algorithm 3.1, with the prior mean added to the latent in the
likelihood): Newton iterations on the n observed points, O(n^3) with n <= a few hundred.
The estimate is P(y = 1 | x) >= 0.5, i.e. m(x) + E[r(x)] >= 0 (the probit-averaged
predictive of R&W Eq. 3.25 has the sign of its mean, so the predictive variance is not
needed for the estimate), with E[r(x*)] = k(x*, X) (y - pi_hat).

Hyper-parameters (s2, l, m_clip) = (1, 0.35, 5) are fixed, chosen on generated users only
(never on real recordings) by ``studies/residual_sweep.py``: 12 in-distribution and 12
out-of-distribution users of population seeds of their own, 3 x 3 x 3 grid, the best mean
IoU of both settings at 20 and 100 queries. Larger variances overfit the noisy boundary
outcomes of 100 active queries (s2 = 16 loses up to 0.2 IoU at 100 queries). Pure numpy;
no Drake.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ResidualConfig:
    """The residual GP's fixed hyper-parameters.

    variance: s2, the prior variance of the residual latent r (logit units).
    length: l, the RBF length scale in normalised joint units (1 = the whole range of a
        joint of Q).
    mean_clip: bound on |m(x)| (logit units) of the bank's prior mean.
    """

    variance: float = 1.0
    length: float = 0.35
    mean_clip: float = 5.0

    def validate(self) -> None:
        for name in ("variance", "length", "mean_clip"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"ResidualConfig.{name} must be a positive finite number; got {v!r}")


DEFAULT_RESIDUAL = ResidualConfig()


def prior_mean(p_bank, mean_clip: float) -> np.ndarray:
    """m(x) = clip(logit(p_bank), -mean_clip, mean_clip) for bank votes p_bank in [0, 1]."""
    p = np.asarray(p_bank, dtype=float)
    ok = np.isfinite(p) & (p >= -1e-5) & (p <= 1 + 1e-5)  # float32 sums may pass 1 by an ulp
    if not ok.all():
        bad = p[~ok][0]
        raise ValueError(f"bank votes must be probabilities in [0, 1]; got {bad!r}")
    eps = 1.0 / (1.0 + np.exp(mean_clip))
    p = np.clip(p, eps, 1.0 - eps)
    return np.log(p) - np.log1p(-p)


def rbf(a: np.ndarray, b: np.ndarray, variance: float, length: float) -> np.ndarray:
    """s2 exp(-|a - b|^2 / (2 l^2)) between the rows of a (n, d) and b (k, d)."""
    d2 = (np.sum(a * a, axis=1)[:, None] + np.sum(b * b, axis=1)[None, :] - 2.0 * a @ b.T)
    return variance * np.exp(-np.maximum(d2, 0.0) / (2.0 * length * length))


class ResidualGP:
    """Laplace GP classification of binary outcomes with the bank's vote as prior mean.

    ``fit(x, y, m)`` on the observed points (normalised joint angles x (n, 4), outcomes y
    in {0, 1}, prior means m (n,)); ``latent(x_star, m_star)`` gives m* + E[r*] at new
    points; ``estimate`` thresholds it at 0 (P >= 0.5).
    """

    def __init__(self, config: ResidualConfig = DEFAULT_RESIDUAL, *, max_iter: int = 50, tol: float = 1e-8):
        config.validate()
        self.config = config
        self.max_iter, self.tol = int(max_iter), float(tol)
        self._x = self._resid = None

    def fit(self, x, y, m) -> "ResidualGP":
        x = np.atleast_2d(np.asarray(x, dtype=float))
        y = np.asarray(y, dtype=float).reshape(-1)
        m = np.asarray(m, dtype=float).reshape(-1)
        if not (len(x) == len(y) == len(m)):
            raise ValueError(f"x, y and m must have one row per observation; got {len(x)}, {len(y)}, {len(m)}")
        if np.any((y != 0) & (y != 1)):
            raise ValueError(f"outcomes must be 0 or 1; got {y[(y != 0) & (y != 1)][0]!r}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(m))):
            raise ValueError("x and m must be finite")
        self._x = x
        if len(x) == 0:
            self._resid = np.zeros(0)
            return self
        c = self.config
        K = rbf(x, x, c.variance, c.length) + 1e-8 * np.eye(len(x))
        f = np.zeros(len(x))
        obj_old = -np.inf
        for _ in range(self.max_iter):
            pi = 1.0 / (1.0 + np.exp(-(m + f)))
            W = np.maximum(pi * (1.0 - pi), 1e-12)
            sw = np.sqrt(W)
            B = np.eye(len(x)) + sw[:, None] * K * sw[None, :]
            L = np.linalg.cholesky(B)
            b = W * f + (y - pi)
            v = np.linalg.solve(L, sw * (K @ b))
            a = b - sw * np.linalg.solve(L.T, v)
            f = K @ a
            g = m + f
            # log p(y | g) - a^T f / 2: the Laplace objective (R&W Alg. 3.1)
            obj = float(np.sum(y * g - np.logaddexp(0.0, g)) - 0.5 * a @ f)
            if abs(obj - obj_old) < self.tol * (1.0 + abs(obj)):
                break
            obj_old = obj
        pi = 1.0 / (1.0 + np.exp(-(m + f)))
        self._resid = y - pi  # E[r*] = k(x*, X) (y - pi_hat)
        # for the predictive variance (R&W Alg. 3.2): W and the Cholesky factor at the mode
        sw = np.sqrt(np.maximum(pi * (1.0 - pi), 1e-12))
        self._sw = sw
        self._L = np.linalg.cholesky(np.eye(len(x)) + sw[:, None] * K * sw[None, :])
        return self

    def latent(self, x_star, m_star, *, chunk: int = 16384) -> np.ndarray:
        """m* + E[r*] at x_star (k, 4) with prior means m_star (k,)."""
        if self._x is None:
            raise RuntimeError("ResidualGP.latent called before fit")
        x_star = np.atleast_2d(np.asarray(x_star, dtype=float))
        out = np.asarray(m_star, dtype=float).reshape(-1).copy()
        if len(out) != len(x_star):
            raise ValueError(f"m_star must have one value per point; got {len(out)} for {len(x_star)}")
        if len(self._x) == 0:
            return out
        c = self.config
        for s in range(0, len(x_star), chunk):
            out[s:s + chunk] += rbf(x_star[s:s + chunk], self._x, c.variance, c.length) @ self._resid
        return out

    def latent_variance(self, x_star, *, chunk: int = 16384) -> np.ndarray:
        """Var[r*] at x_star (k, 4) under the Laplace posterior (R&W Alg. 3.2):
        k(x*, x*) - v^T v, v = L \\ (W^1/2 k(X, x*)); the prior variance s2 before any fit
        point."""
        if self._x is None:
            raise RuntimeError("ResidualGP.latent_variance called before fit")
        x_star = np.atleast_2d(np.asarray(x_star, dtype=float))
        c = self.config
        out = np.full(len(x_star), c.variance)
        if len(self._x) == 0:
            return out
        from scipy.linalg import solve_triangular

        for s in range(0, len(x_star), chunk):
            ks = rbf(self._x, x_star[s:s + chunk], c.variance, c.length)  # (n, k)
            v = solve_triangular(self._L, self._sw[:, None] * ks, lower=True, check_finite=False)
            out[s:s + chunk] -= np.einsum("ij,ij->j", v, v)
        return np.maximum(out, 0.0)

    def predictive(self, x_star, m_star) -> np.ndarray:
        """P(y = 1 | x*): the logistic likelihood averaged over the latent's Laplace
        posterior by the probit approximation sigmoid(mu / sqrt(1 + pi var / 8))
        (MacKay 1992; R&W Sec. 3.4.2)."""
        mu = self.latent(x_star, m_star)
        var = self.latent_variance(x_star)
        return 1.0 / (1.0 + np.exp(-mu / np.sqrt(1.0 + np.pi * var / 8.0)))

    def estimate(self, x_star, m_star) -> np.ndarray:
        """Boolean estimate P(y = 1 | x*) >= 0.5."""
        return self.latent(x_star, m_star) >= 0.0


def corrected_occupancy(vote_grid, grid_norm, query_norm, query_vote, ys,
                        config: ResidualConfig = DEFAULT_RESIDUAL) -> np.ndarray:
    """The residual-corrected estimate on a grid.

    vote_grid (C,) the bank's posterior vote at every grid cell; grid_norm (C, 4) the cells'
    normalised centres; query_norm (n, 4) the observed queries (normalised), query_vote (n,)
    the bank's vote at each query itself (not at its cell: active queries sit on the
    estimated boundary, where a cell's vote and the point's differ most); ys (n,) the
    outcomes. Returns a boolean (C,) occupancy.
    """
    m_grid = prior_mean(vote_grid, config.mean_clip)
    if len(ys) == 0:
        return m_grid >= 0.0
    gp = ResidualGP(config).fit(query_norm, ys, prior_mean(query_vote, config.mean_clip))
    return gp.estimate(grid_norm, m_grid)


def vote_at(weights, F, index, *, mass: float = 0.999) -> np.ndarray:
    """The bank's posterior vote sum_i w_i [f_i(q_j) >= 0] at pool candidates ``index``,
    over the members carrying ``mass`` of the posterior (as the grid vote); F (N, M)."""
    from .envelopes import top_mass

    w = np.asarray(weights, dtype=float)
    top = top_mass(w, mass)
    wt = w[top] / w[top].sum()
    return wt @ (np.asarray(F)[np.ix_(top, np.asarray(index, dtype=int))] >= 0)
