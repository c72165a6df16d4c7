"""Statistics of the within-subject studies (pure: numpy, scipy).

* :func:`friedman`: Friedman's test over k conditions measured on the same n
  participants (data (n, k)), with the tie correction (as
  :func:`scipy.stats.friedmanchisquare`), its chi-square p-value (df = k - 1), Kendall's
  W = chi2 / (n (k - 1)) and a permutation p-value.
* :func:`friedman_permutation_p`: the permutation p-value of the Friedman statistic,
  permuting the conditions within each participant (the null of exchangeable
  conditions). Given the ties of each row (which permutations keep), the tie-corrected
  statistic is an increasing function of the sum of squared rank sums S = sum_j R_j^2, so
  p = P(S >= S_obs). *Exact* when the distribution of the rank-sum vector fits in memory:
  it is built by convolution over participants (a dense array over the first k - 1 rank
  sums, in half-rank units; k = 4, n = 10 needs 81^3 cells), so every one of the
  (k!)^n within-row permutations is counted without enumerating them. Otherwise
  *Monte-Carlo*: ``n_resamples`` random within-row permutations from ``seed``,
  p = (1 + #{S >= S_obs}) / (n_resamples + 1).
* :func:`wilcoxon_posthoc`: Wilcoxon signed-rank tests for every pair of conditions
  (:func:`scipy.stats.wilcoxon`, two-sided, zero differences dropped; p = 1 when all
  differences are zero) with Holm's step-down correction (:func:`holm`).

The chi-square approximation is poor for n = 10 (the sandwich study's size), which is why
the permutation p-value is reported beside it.
"""

import itertools
import math
from collections import Counter

import numpy as np
from scipy import stats as _st

#: Largest dense rank-sum array (cells) of the exact permutation distribution.
MAX_EXACT_CELLS = 4_000_000


def _check_data(data) -> np.ndarray:
    a = np.asarray(data, dtype=float)
    if a.ndim != 2 or a.shape[0] < 2 or a.shape[1] < 2:
        raise ValueError(f"data must be (n participants >= 2, k conditions >= 2); got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        r, c = np.argwhere(~np.isfinite(a))[0]
        raise ValueError(f"data must be finite; row {r}, column {c} is {a[r, c]!r}")
    return a


def _ranks(a: np.ndarray) -> np.ndarray:
    """Within-row midranks (1..k)."""
    return np.apply_along_axis(_st.rankdata, 1, a)


def friedman_statistic(data) -> float:
    """Tie-corrected Friedman chi2 of data (n, k) (0 when every row is all ties)."""
    a = _check_data(data)
    n, k = a.shape
    r = _ranks(a)
    R = r.sum(axis=0)
    num = 12.0 / (n * k * (k + 1)) * float(np.sum(R**2)) - 3.0 * n * (k + 1)
    ties = sum(c**3 - c for row in a for c in Counter(row.tolist()).values())
    den = 1.0 - ties / (n * k * (k**2 - 1))
    return 0.0 if den <= 0 else num / den


def _exact_cells(n: int, k: int) -> int:
    return (2 * n * k + 1) ** (k - 1)


def friedman_permutation_p(data, *, n_resamples: int = 20_000, seed: int = 0,
                           exact: bool | None = None) -> tuple[float, str]:
    """Permutation p-value of Friedman's statistic (module docstring) and the method used
    (``"exact"`` or ``"monte_carlo"``). ``exact=None`` chooses exact when the rank-sum
    array has at most :data:`MAX_EXACT_CELLS` cells."""
    a = _check_data(data)
    n, k = a.shape
    r2 = np.rint(2 * _ranks(a)).astype(np.int64)  # doubled midranks: integers
    s_obs = int(np.sum(r2.sum(axis=0) ** 2))
    if exact is None:
        exact = _exact_cells(n, k) <= MAX_EXACT_CELLS
    if exact:
        if _exact_cells(n, k) > 4 * MAX_EXACT_CELLS:
            raise ValueError(f"exact permutation distribution too large for n = {n}, k = {k}")
        return _exact_p(r2, s_obs), "exact"
    if int(n_resamples) < 1:
        raise ValueError(f"n_resamples must be >= 1; got {n_resamples!r}")
    rng = np.random.default_rng(seed)
    hits = 0
    done = 0
    while done < n_resamples:
        b = min(4096, n_resamples - done)
        keys = rng.random((b, n, k))
        perm = np.argsort(keys, axis=2)
        shuffled = np.take_along_axis(np.broadcast_to(r2, (b, n, k)), perm, axis=2)
        s = np.sum(shuffled.sum(axis=1) ** 2, axis=1)
        hits += int(np.sum(s >= s_obs))
        done += b
    return (1 + hits) / (n_resamples + 1), "monte_carlo"


def _exact_p(r2: np.ndarray, s_obs: int) -> float:
    n, k = r2.shape
    size = 2 * n * k + 1
    dims = k - 1
    dist = np.zeros((size,) * dims)
    dist[(0,) * dims] = 1.0
    total = int(r2.sum())
    for row in r2:
        perms = Counter(itertools.permutations(row.tolist()))
        scale = 1.0 / math.factorial(k)
        new = np.zeros_like(dist)
        for perm, count in perms.items():
            shift = perm[:dims]
            dst = tuple(slice(s, size) for s in shift)
            src = tuple(slice(0, size - s) for s in shift)
            new[dst] += dist[src] * (count * scale)
        dist = new
    axes = np.meshgrid(*([np.arange(size)] * dims), indexing="ij", sparse=True)
    first = sum(x**2 for x in axes)
    last = total - sum(axes)
    s = first + last**2
    p = float(dist[(s >= s_obs) & (last >= 0)].sum())
    return min(max(p, 0.0), 1.0)


def friedman(data, *, n_resamples: int = 20_000, seed: int = 0, exact: bool | None = None) -> dict:
    """Friedman's test on data (n participants, k conditions).

    Returns ``{"chi2", "p", "p_permutation", "permutation_method", "kendall_w", "n", "k"}``
    (module docstring)."""
    a = _check_data(data)
    n, k = a.shape
    chi2 = friedman_statistic(a)
    p = float(_st.chi2.sf(chi2, k - 1))
    p_perm, method = friedman_permutation_p(a, n_resamples=n_resamples, seed=seed, exact=exact)
    return {"chi2": float(chi2), "p": p, "p_permutation": float(p_perm),
            "permutation_method": method, "kendall_w": float(chi2 / (n * (k - 1))),
            "n": int(n), "k": int(k)}


def holm(p_values) -> np.ndarray:
    """Holm's step-down adjusted p-values (same order as given)."""
    p = np.asarray(p_values, dtype=float).reshape(-1)
    if np.any((p < 0) | (p > 1)) or not np.all(np.isfinite(p)):
        raise ValueError(f"p-values must be in [0, 1]; got {p.tolist()}")
    m = p.size
    order = np.argsort(p, kind="stable")
    adj = np.minimum(1.0, (m - np.arange(m)) * p[order])
    adj = np.maximum.accumulate(adj)
    out = np.empty(m)
    out[order] = adj
    return out


def wilcoxon_posthoc(data, conditions) -> dict:
    """Pairwise Wilcoxon signed-rank tests with Holm correction.

    Args:
        data: (n, k) measurements, column j for ``conditions[j]``.
        conditions: k names.
    Returns:
        ``{"A_vs_B": {"statistic", "p", "p_holm"}}`` for every pair A before B in
        ``conditions`` order.
    """
    a = _check_data(data)
    conditions = list(conditions)
    if len(conditions) != a.shape[1]:
        raise ValueError(f"need {a.shape[1]} condition names; got {len(conditions)}")
    pairs, raw, stat = [], [], []
    for i, j in itertools.combinations(range(a.shape[1]), 2):
        d = a[:, i] - a[:, j]
        if np.all(d == 0):
            s, p = 0.0, 1.0
        else:
            res = _st.wilcoxon(a[:, i], a[:, j])
            s, p = float(res.statistic), float(res.pvalue)
        pairs.append(f"{conditions[i]}_vs_{conditions[j]}")
        raw.append(p)
        stat.append(s)
    adj = holm(raw) if raw else []
    return {name: {"statistic": s, "p": p, "p_holm": float(h)}
            for name, s, p, h in zip(pairs, stat, raw, adj)}
