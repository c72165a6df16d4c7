"""Categorical belief over training embeddings and active query selection (paper Sec. V).

The posterior is a categorical distribution over the N training embeddings z_1..z_N
(Sec. V-A), held as unnormalised log-weights ``l`` (softmax gives p(z_i | D)). Each
embedding's field f_i is known on a pool of M candidate configurations through the
(N, M) matrix ``F`` (:class:`CandidatePool`), and anywhere else through an optional
``field_fn``.

Observation model and update (Eq. 2, 13, 14)::

    p(y = 1 | q, z_i) = sigmoid(f_i(q) / gamma)
    l_i <- l_i + eta * log p(y | q, z_i)          (eta <= 1 tempers the likelihood)

Adaptation to a person who changes (``BeliefConfig.forgetting`` = lambda < 1, default 1):
each update first tempers the log-weights toward the prior, l <- l_0 + lambda (l - l_0),
so old evidence fades geometrically (:func:`updated_logits`; :meth:`Belief.discount`
applies the tempering without an observation).

Prediction and acquisition (Eq. 11, 12)::

    p_bar(q) = sum_i w_i sigmoid(f_i(q) / gamma)   (Bayesian model averaging)
    H(q)     = -p_bar log p_bar - (1 - p_bar) log(1 - p_bar)

gated to candidates with ``|f_bar(q)| <= delta`` (f_bar = sum_i w_i f_i(q), Sec. V-B) and
chosen greedily under a minimum distance (in normalised joint units,
:meth:`~reach_drake.space.JointSpace.normalize`) to earlier queries. BALD
(``H[p_bar] - sum_i w_i H[p_i]``) is the alternative acquisition.

Two engines choose the next query and agree on it:

* ``method="dense"`` (the reference) evaluates p_bar, f_bar (and for BALD the expected
  entropy) for every candidate from float64 tables: O(N M) per cycle.
* ``method="fast"`` (default) makes the same picks, at N = 10,000, M = 4,096 about
  70x faster (``reach-drake bench speed``):

  1. Pruning with a certificate. Embeddings far below the best in log-weight are left
     out of the sums, up to ``prune_mass`` of the posterior mass (the dropped mass is
     computed exactly); the kept ones live in a compact float32 table, so a cycle costs
     O(kept x M) instead of O(N x M). With float32 rounding bounded rigorously, every
     candidate's p_bar is known to lie in an interval.
  2. Verification. Candidates are taken best score bound first and their p_bar, f_bar
     computed over all N embeddings with rigorous error bounds, until no unverified
     candidate can beat the best verified one; the gate is decided on f_bar the same
     way. Candidates still tied are re-evaluated from the float64 definition, so the
     pick is the dense engine's. When the walk gets long (many candidates close to
     p_bar = 1/2 but outside the gate, or a posterior that puts every candidate outside
     it, as a latent bank often does late in a session), the gate is settled for all
     candidates at once from the heaviest rows of a row-major copy of F (the rest of
     the mass bounds the error), and the pruned rows are added back to the sums if
     their mass leaves too many candidates open; after a pick that fell back from the
     gate, the next one settles it first.
  3. A policy tree. From a fixed prior the first picks depend only on the outcomes, so
     the first ``tree_depth`` levels are precomputed once per prior, where the
     posterior is broadest and the sums most expensive.

Numbers: the bank ``F`` is stored in float32 (field values in rad; float32 carries 1e-7
relative precision) and both engines treat those float32 values as exact; log-weights,
weights and all sums are float64. Acquisition scores within 1e-12 nats of the best tie,
and the lowest pool index wins.

Memory (N = 10,000, M = 4,096): the pool keeps F once (164 MB, float32); the fast
engine adds two float32 tables of sigmoid(F / gamma), a row-major float32 copy of F and
a compact-table buffer (about 590 MB; BALD adds two more tables and a buffer); the
dense engine two float64 tables (656 MB). Updates at pool candidates read a float64 table
of the likelihood's log1p(exp(-|f / gamma|)) (328 MB, per pool and gamma, shared;
``BeliefConfig.tail_table``).
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import weakref
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.special import entr, expit

from .space import SPACE, JointSpace

FieldFn = Callable[[np.ndarray], np.ndarray]
"""``field_fn(q: (k, 4)) -> (N, k)``: the N embeddings' field values at configurations q."""

_U32 = 2.0**-24  # unit roundoff of float32
# float32 table entries and weights below this are stored as 0 (the error is bounded):
# products of two such numbers then stay >= 1e-38, clear of float32 subnormals, which
# slow every multiply-add that meets one by ~50x
_FLUSH = 1e-19
_TIE = 1e-12  # acquisition scores this close to the best [nats] tie; the lowest index wins
#: largest :meth:`CandidatePool.log_sigmoid_tails` table [bytes]; a larger pool computes
#: the likelihood's exp and log1p at every update instead
TAIL_TABLE_MAX_BYTES = 1 << 30
_METHODS = ("fast", "dense")
_ACQUISITIONS = ("entropy", "bald")
_LAPSE_MODES = ("coin", "miss")


# --------------------------------------------------------------------- elementwise math
def log_sigmoid(z, *, overwrite: bool = False, tail: np.ndarray | None = None) -> np.ndarray:
    """log sigmoid(z), stable for any finite z: min(z, 0) - log1p(exp(-|z|)).

    ``overwrite=True`` lets it reuse a float64 ``z`` as the output buffer. ``tail``: the
    term log1p(exp(-|z|)) already computed (:func:`log_sigmoid_tail`, the same bits; it
    is the same for z and -z), so only the minimum and the difference are left.
    """
    z = np.asarray(z, dtype=float)
    t = log_sigmoid_tail(z) if tail is None else tail
    m = np.minimum(z, 0.0, out=z if overwrite else None)
    return np.subtract(m, t, out=m)


def log_sigmoid_tail(z: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """log1p(exp(-|z|)) of a float64 ``z``, elementwise (the part of :func:`log_sigmoid`
    that costs an exp and a log1p); into ``out`` when given."""
    t = np.abs(z, out=out)
    np.negative(t, out=t)
    np.exp(t, out=t)
    return np.log1p(t, out=t)


def binary_entropy(p) -> np.ndarray:
    """Binary entropy in nats (Eq. 12), 0 at p in {0, 1}; p is clipped into [0, 1]."""
    p = np.clip(np.asarray(p, dtype=float), 0.0, 1.0)
    return entr(p) + entr(1.0 - p)


def lapsed(p, lapse: float, mode: str = "coin"):
    """The success probability with a lapse rate (p unchanged at lapse 0).

    ``mode`` ``"coin"``: lapse / 2 + (1 - lapse) p, a coin flip with probability ``lapse``
    (increasing in p and fixed at 1/2). ``"miss"``: (1 - lapse) p, a reachable target
    missed with probability ``lapse`` and an unreachable one never reached beyond the
    sigmoid's shell. Both are increasing in p, so they map an interval of p to one."""
    if not lapse:
        return p
    guess = lapse / 2 if mode == "coin" else 0.0
    return guess + (1.0 - lapse) * np.asarray(p, dtype=float)


def lapse_peak(lapse: float, mode: str = "coin") -> float:
    """The lapse-free p at which the lapsed outcome is a fair coin (its entropy's peak):
    1/2 for ``"coin"``, 1 / (2 (1 - lapse)) for ``"miss"``."""
    if not lapse or mode == "coin":
        return 0.5
    return min(0.5 / (1.0 - lapse), 1.0)


def _entropy_interval(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounds (min, max) of the binary entropy over p in [lo, hi] (H is unimodal at 1/2)."""
    lo = np.clip(lo, 0.0, 1.0)
    hi = np.clip(hi, 0.0, 1.0)
    h_lo, h_hi = binary_entropy(lo), binary_entropy(hi)
    upper = np.where(hi < 0.5, h_hi, np.where(lo > 0.5, h_lo, math.log(2.0)))
    return np.minimum(h_lo, h_hi), upper


def _scaled(f: np.ndarray, gamma: float) -> np.ndarray:
    """f / gamma in float64. Every code path divides the same way, so engines agree bitwise."""
    return np.divide(f, gamma, dtype=np.float64)


class _BlasThreads:
    """Get and set the BLAS libraries' thread counts cheaply.

    The libraries are found once with ``threadpoolctl``; for OpenBLAS with its own
    thread pool the raw ``openblas_{get,set}_num_threads`` functions are called directly
    (about 1 us per switch, against 13 us for a ``threadpoolctl`` context). That skips
    threadpoolctl's guard against Python threads fighting over OpenBLAS's process-wide
    pool: beliefs are used from one thread.
    """

    def __init__(self):
        self.funcs: list[tuple[Callable[[], int], Callable[[int], None]]] = []
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:  # pragma: no cover - threadpoolctl comes with scikit-learn
            return
        for lib in ThreadpoolController().select(user_api="blas").lib_controllers:
            get = set_ = None
            if getattr(lib, "threading_layer", None) != "openmp" and hasattr(lib, "_get_symbol"):
                get = lib._get_symbol("openblas_get_num_threads")
                set_ = lib._get_symbol("openblas_set_num_threads")
            if get is None or set_ is None:
                get, set_ = lib.get_num_threads, lib.set_num_threads
            self.funcs.append((get, set_))

    @contextlib.contextmanager
    def _limit(self, n: int):
        old = [get() for get, _ in self.funcs]
        try:
            for _, set_ in self.funcs:
                set_(n)
            yield old[0] if old else None
        finally:
            for (_, set_), o in zip(self.funcs, old):
                set_(o)

    def limit(self, n: int | None):
        """Context running its block with n BLAS threads, restoring the previous counts;
        it yields the count before the block (None without BLAS). n = None: unchanged."""
        if n is None or not self.funcs:
            return contextlib.nullcontext(self.funcs[0][0]() if self.funcs else None)
        return self._limit(int(n))


_BLAS: _BlasThreads | None = None


def _blas_threads(n: int | None):
    """Context running its block with n BLAS threads (None: unchanged); yields the count
    the process had before it."""
    global _BLAS
    if _BLAS is None:
        _BLAS = _BlasThreads()
    return _BLAS.limit(n)


# --------------------------------------------------------------------------- config
@dataclass(frozen=True)
class BeliefConfig:
    """Hyperparameters of the belief and of the fast engine.

    Field values are in radians (the base field is a soft distance to the box), so:

    Attributes:
        gamma: boundary softness of Eq. (2) [rad]. 0.05 rad (2.9 deg): an attempt
            0.1 rad inside the envelope succeeds with p = 0.88, 0.1 rad outside with 0.12.
        eta: likelihood tempering of Eq. (14), 0 < eta <= 1 (1 = plain Bayes). 0.5 halves
            each observation's log-likelihood, so a contradicted embedding keeps
            sqrt(p) of its weight rather than p (no collapse on one noisy outcome).
        delta: entropy gate of Sec. V-B [rad]: only candidates with |f_bar| <= delta
            compete. 0.3 rad (17 deg) keeps the band where the boundary is uncertain;
            None disables the gate. If no eligible candidate passes, the gate is dropped
            for that pick (plain entropy over the eligible candidates).
        min_distance: minimum Euclidean distance in normalised joint units ([0, 1] per
            joint) between a new query and every earlier query (and the other picks of a
            batch). 0.1 (10% of each joint's range) excludes about two neighbours of
            each query in a 4,096-point uniform pool. If every candidate is excluded the
            constraint is dropped for that pick.
        acquisition: ``"entropy"`` (Eq. 12, the paper's) or ``"bald"``.
        method: ``"fast"`` (pruned, certified engine) or ``"dense"`` (reference).
        prune_mass: fast engine only: the running sums may leave out the embeddings with
            the largest log-weight gaps up to this fraction of the posterior mass (the
            dropped mass is computed exactly and widens every candidate's interval).
            Within it the cut balances the rows summed (O(M) each) against the candidates
            the wider intervals make it verify (O(N) each, counted as it runs). The pick is
            the dense engine's for any value. 0.3 was the fastest of 0.02-0.6 in the
            N = 10,000 benchmark (about 4 candidates verified per pick).
        block_rows: fast engine only: rows per float32 partial sum (the rounding bound,
            (block_rows + 2) * 2^-24 of the mass, is proportional to it; partial sums are
            accumulated in float64).
        tree_depth: fast engine only: after a reset, the picks of the first
            ``tree_depth`` cycles depend only on the prior and the outcomes, so they are
            precomputed for all 2^tree_depth - 1 outcome histories (a policy tree, built
            once per prior) and a session that follows the tree pays one O(N) update per
            cycle there. 10 (1,023 picks, ~2.5 s of setup at N = 10,000, once per prior)
            covers the cycles where the posterior is broadest and a cycle costs most
            (1-4 ms just after the tree); 0 disables.
        forgetting: adaptation to a person who changes (e.g. fatigue, a rising band
            tension): the forgetting factor lambda in (0, 1] of exponential discounting of
            old evidence. Each update first tempers the posterior toward the prior,
            l <- l_0 + lambda (l - l_0), then adds the new term (Eq. 14), so an
            observation made t updates ago counts lambda^t and the evidence is a moving
            window of about 1 / (1 - lambda) observations; equivalently
            p_t(z) ~ p_{t-1}(z)^lambda p_0(z)^(1 - lambda) p(y_t | q_t, z)^eta, the
            "stabilised forgetting" of Kulhavy & Zarrop (Int. J. Control 58(4), 1993),
            which keeps the prior as the fall-back instead of flattening the posterior.
            1 (default) is plain accumulation, computed exactly as before (the same
            floating-point operations). Below 1 the log-weights rise as well as fall,
            so the fast engine rescans its pruning at every sync (its picks stay the
            dense engine's). :meth:`Belief.discount` applies the same tempering without
            an observation (e.g. per elapsed time).
        lapse: lapse rate epsilon in [0, 1) of the observation model (default 0, the
            paper's Eq. 2): p(y = 1 | q, z) = epsilon / 2 + (1 - epsilon) sigmoid(f(q) / gamma),
            an attempt's outcome is a coin flip with probability epsilon whatever the
            envelope (a slip, a reach that stalls on its path, a judging error), so one
            contradicting outcome costs a member at most log(2 / epsilon) nats before
            tempering instead of growing with its distance to the boundary. The predictive
            p_bar is an affine map of the lapse-free one (about 1/2), so the entropy
            acquisition's picks and the p_bar >= 1/2 estimate do not change; only the
            update does. Psychophysics fits put lapse rates at 0-0.06 (Wichmann & Hill,
            Percept. Psychophys. 63(8), 2001). With BALD the lapse enters the score,
            H[p_bar_eps] - E_i H[p_i_eps] (p_eps = epsilon / 2 + (1 - epsilon) p): the
            members' outcome entropies no longer vanish far from their boundaries, so
            BALD's picks do change.
        lapse_mode: which outcomes a lapse produces. ``"coin"`` (default, above): both,
            epsilon / 2 each. ``"miss"``: only failures, p(y = 1 | q, z) = (1 - epsilon)
            sigmoid(f(q) / gamma): a person may miss a target they can reach (a stall, a
            slip, fatigue) but cannot reach one beyond their range of motion, so an
            observed success outside a member's envelope costs it the full sigmoid
            penalty (growing with the distance) and an observed failure inside at most
            log(1 / epsilon) nats. In Wichmann & Hill's psychometric function
            gamma_g + (1 - gamma_g - lambda) F this is guess rate 0 and lapse rate
            epsilon (``"coin"``: both epsilon / 2). The entropy acquisition stays on the
            lapse-free p_bar (Eq. 12: the boundary's uncertainty, where p_bar = 1/2);
            BALD scores the lapsed outcome, whose fair-coin point is then
            p_bar = 1 / (2 (1 - epsilon)) (:func:`lapse_peak`).
        blas_threads: BLAS threads while an engine works (restored afterwards); None
            leaves the process setting. 1 by default: most of the fast engine's products
            are small and latency-bound, and a second thread on a shared 2-core machine
            mostly waits (a 128-row product took 20 ms instead of 0.05 ms with 2 threads
            under load). Its large, bandwidth-bound products (running sums over >= 256
            rows, verification batches of >= 16 candidates) use the process's setting.
        tail_table: updates at pool candidates (either engine, and the policy tree) read
            log1p(exp(-|f / gamma|)) from the pool's table
            (:meth:`CandidatePool.log_sigmoid_tails`: 8 N M bytes, 328 MB at 10,000 x
            4,096, made once per pool and gamma in about 0.7 s, shared by the beliefs on
            that pool) instead of computing that exp and log1p over all N members at every
            update; the same bits either way (tested). False saves the memory.
    """

    gamma: float = 0.05
    eta: float = 0.5
    delta: float | None = 0.3
    min_distance: float = 0.1
    acquisition: str = "entropy"
    method: str = "fast"
    prune_mass: float = 0.3
    block_rows: int = 256
    tree_depth: int = 10
    blas_threads: int | None = 1
    forgetting: float = 1.0
    lapse: float = 0.0
    lapse_mode: str = "coin"
    tail_table: bool = True

    def __post_init__(self):
        if not (np.isfinite(self.gamma) and self.gamma > 0):
            raise ValueError(f"gamma must be a finite positive number; got {self.gamma!r}")
        if not (np.isfinite(self.eta) and 0 < self.eta <= 1):
            raise ValueError(f"eta must be in (0, 1]; got {self.eta!r}")
        if self.delta is not None and not (self.delta > 0):
            raise ValueError(f"delta must be positive or None; got {self.delta!r}")
        if not (np.isfinite(self.min_distance) and self.min_distance >= 0):
            raise ValueError(f"min_distance must be finite and >= 0; got {self.min_distance!r}")
        if self.acquisition not in _ACQUISITIONS:
            raise ValueError(f"acquisition must be one of {_ACQUISITIONS}; "
                             f"got {self.acquisition!r}")
        if self.method not in _METHODS:
            raise ValueError(f"method must be one of {_METHODS}; got {self.method!r}")
        if not (0 < self.prune_mass < 1):
            raise ValueError(f"prune_mass must be in (0, 1); got {self.prune_mass!r}")
        if int(self.block_rows) != self.block_rows or self.block_rows < 1:
            raise ValueError(f"block_rows must be a positive integer; got {self.block_rows!r}")
        if int(self.tree_depth) != self.tree_depth or not 0 <= self.tree_depth <= 16:
            raise ValueError(f"tree_depth must be an integer in [0, 16]; got {self.tree_depth!r}")
        if not (np.isfinite(self.forgetting) and 0 < self.forgetting <= 1):
            raise ValueError(f"forgetting must be in (0, 1]; got {self.forgetting!r}")
        if not (np.isfinite(self.lapse) and 0 <= self.lapse < 1):
            raise ValueError(f"lapse must be in [0, 1); got {self.lapse!r}")
        if self.lapse_mode not in _LAPSE_MODES:
            raise ValueError(f"lapse_mode must be one of {_LAPSE_MODES}; got {self.lapse_mode!r}")
        if self.blas_threads is not None and (int(self.blas_threads) != self.blas_threads
                                              or self.blas_threads < 1):
            raise ValueError(f"blas_threads must be a positive integer or None; "
                             f"got {self.blas_threads!r}")


# ---------------------------------------------------------------------- candidate pool
class CandidatePool:
    """M candidate configurations and the (N, M) field values of the N embeddings there.

    Args:
        configs: (M, 4) configurations in ``space`` [rad].
        F: (N, M) field values f_i(q_j) [rad], finite; stored as float32 (transposed,
            candidate-major, so one candidate's N values are contiguous).
        field_fn: optional ``field_fn(q (k, 4)) -> (N, k)`` for configurations outside
            the pool (updates and predictions at arbitrary q).
        space: the joint space (default :data:`~reach_drake.space.SPACE`).

    Raises ``ValueError`` on wrong shapes, configurations outside the space, or a
    non-finite field value (naming its index).
    """

    def __init__(self, configs, F, *, field_fn: FieldFn | None = None, space: JointSpace = SPACE):
        configs = np.asarray(configs, dtype=float)
        if configs.ndim != 2:
            raise ValueError(f"configs must have shape (M, {space.dim}); got {configs.shape}")
        configs = space.validate(configs, what="configs")
        F = np.asarray(F)
        if F.ndim != 2 or F.shape[1] != configs.shape[0] or F.shape[0] < 1:
            raise ValueError(f"F must have shape (N, M) = (N, {configs.shape[0]}) with N >= 1; "
                             f"got {F.shape}")
        _check_finite(F, "F")
        self._configs = configs.copy()
        self._configs.setflags(write=False)
        self._normalized = space.normalize(configs)
        self._normalized.setflags(write=False)
        self._FT = np.ascontiguousarray(F.T, dtype=np.float32)
        _check_finite(self._FT, "F (after conversion to float32)")
        self._FT.setflags(write=False)
        self.field_fn = field_fn
        self.space = space
        self._neighbors: dict[float, list[np.ndarray]] = {}
        self._F_rows: np.ndarray | None = None
        self._tables: weakref.WeakValueDictionary = weakref.WeakValueDictionary()  # engine tables
        self._abs_max: np.ndarray | None = None

    def __getstate__(self) -> dict:
        """Pickled without the engines' caches (remade on first use where it is unpickled)."""
        state = dict(self.__dict__)
        state.update(_F_rows=None, _abs_max=None, _tables=None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._tables = weakref.WeakValueDictionary()

    @staticmethod
    def sample_configs(m: int = 4096, seed: int = 0, *, space: JointSpace = SPACE) -> np.ndarray:
        """m configurations drawn uniformly from ``space`` with ``seed``, shape (m, 4)."""
        if int(m) != m or m < 1:
            raise ValueError(f"m must be a positive integer; got {m!r}")
        return space.sample_uniform(np.random.default_rng(seed), int(m))

    @classmethod
    def from_field_fn(cls, field_fn: FieldFn, m: int = 4096, seed: int = 0, *,
                      space: JointSpace = SPACE, chunk: int = 512) -> "CandidatePool":
        """Sample m uniform configurations and evaluate ``field_fn`` there (in chunks)."""
        configs = cls.sample_configs(m, seed, space=space)
        parts = [np.asarray(field_fn(configs[s:s + chunk])) for s in range(0, len(configs), chunk)]
        for k, part in enumerate(parts):
            if part.ndim != 2 or part.shape[1] != len(configs[k * chunk:(k + 1) * chunk]):
                raise ValueError(f"field_fn must return (N, k) arrays; got {part.shape}")
        return cls(configs, np.concatenate(parts, axis=1), field_fn=field_fn, space=space)

    @property
    def configs(self) -> np.ndarray:
        """(M, 4) candidate configurations [rad] (read-only)."""
        return self._configs

    @property
    def normalized(self) -> np.ndarray:
        """(M, 4) candidates in normalised joint units [0, 1]^4 (read-only)."""
        return self._normalized

    @property
    def F(self) -> np.ndarray:
        """(N, M) float32 field values (a read-only transposed view)."""
        return self._FT.T

    @property
    def FT(self) -> np.ndarray:
        """(M, N) float32 field values, candidate-major (read-only, C-contiguous)."""
        return self._FT

    @property
    def F_rows(self) -> np.ndarray:
        """(N, M) float32 field values, embedding-major (read-only, C-contiguous): a copy
        of :attr:`FT` transposed, made on first use and then shared by every engine on
        this pool (N M 4 bytes: 164 MB for 10,000 x 4,096)."""
        if self._F_rows is None:
            rows = np.empty(self._FT.shape[::-1], np.float32)
            step = max(1, (1 << 22) // max(self.n_fields, 1))
            for s in range(0, self.size, step):  # in slabs: a whole transpose at once thrashes
                rows[:, s:s + step] = self._FT[s:s + step].T
            rows.setflags(write=False)
            self._F_rows = rows
        return self._F_rows

    @property
    def abs_max(self) -> np.ndarray:
        """(M,) largest |f_i| at each candidate over the N embeddings (float32 values as
        float64, read-only; computed on first use)."""
        if self._abs_max is None:
            step = max(1, (1 << 22) // max(self.n_fields, 1))
            out = np.empty(self.size)
            for s in range(0, self.size, step):
                out[s:s + step] = np.abs(self._FT[s:s + step]).max(axis=1)
            out.setflags(write=False)
            self._abs_max = out
        return self._abs_max

    def _engine_tables(self, gamma: float, lapse: float, lapse_mode: str, bald: bool) -> tuple:
        """The fast engine's float32 tables on this pool: (S, ST) = sigmoid(F / gamma)
        embedding- and candidate-major, with entries below ``_FLUSH`` set to 0, and for
        ``bald`` (H, HT) = the binary entropy of the lapsed sigmoid, flushed alike (else
        None, None). Read-only, and shared while any engine holds them: engines with the same
        gamma share S and ST, and with the same lapse too H and HT (held weakly here, so
        they go with the last engine that uses them)."""
        lapse_key = (float(lapse), lapse_mode) if lapse else (0.0, "coin")  # lapse 0: no mode
        keys = [("S", gamma), ("ST", gamma)] + ([("H", gamma, *lapse_key), ("HT", gamma, *lapse_key)] if bald else [])
        have = {k: self._tables.get(k) for k in keys}
        missing = [k for k, v in have.items() if v is None]
        if missing:
            n, m = self.n_fields, self.size
            new = {k: np.empty((n, m) if k[0] in ("S", "H") else (m, n), np.float32) for k in missing}
            want_h = any(k[0] in ("H", "HT") for k in missing)
            step = max(1, (1 << 22) // n)
            for s in range(0, m, step):
                sig = expit(_scaled(self._FT[s:s + step], gamma))
                h = binary_entropy(lapsed(sig, lapse, lapse_mode)) if want_h else None
                sig[sig < _FLUSH] = 0.0
                if h is not None:
                    h[h < _FLUSH] = 0.0
                for k, a in new.items():
                    v = sig if k[0] in ("S", "ST") else h
                    if k[0] in ("ST", "HT"):
                        a[s:s + step] = v
                    else:
                        a[:, s:s + step] = v.T
            for k, a in new.items():
                a.setflags(write=False)
                self._tables[k] = a
                have[k] = a
        out = [have[k] for k in keys]
        return tuple(out) if bald else (out[0], out[1], None, None)

    def log_sigmoid_tails(self, gamma: float) -> np.ndarray | None:
        """(M, N) float64 table of :func:`log_sigmoid_tail` (F / gamma), candidate-major:
        with it the likelihood update at a pool candidate needs no exp or log1p
        (:meth:`Belief.log_likelihood`; the same bits as computing it there, for either
        outcome, since the tail is even in f). Made on first use per gamma (about 0.7 s
        and 8 N M bytes: 328 MB for 10,000 x 4,096) and shared like the engines' tables
        (held weakly, read-only); None when it would exceed :data:`TAIL_TABLE_MAX_BYTES`."""
        n, m = self.n_fields, self.size
        if 8 * n * m > TAIL_TABLE_MAX_BYTES:
            return None
        key = ("T", float(gamma))
        table = self._tables.get(key)
        if table is None:
            table = np.empty((m, n))
            step = max(1, (1 << 20) // max(n, 1))
            for s in range(0, m, step):  # slabs: the same elementwise ufuncs as one row at a time
                log_sigmoid_tail(_scaled(self._FT[s:s + step], gamma), out=table[s:s + step])
            table.setflags(write=False)
            self._tables[key] = table
        return table

    @property
    def n_fields(self) -> int:
        return self._FT.shape[1]

    @property
    def size(self) -> int:
        return self._FT.shape[0]

    def __len__(self) -> int:
        return self.size

    def near(self, qn: np.ndarray, radius: float) -> np.ndarray:
        """Mask (M,) of candidates closer than ``radius`` to qn (4,) in normalised units."""
        d = self._normalized - qn
        return np.einsum("ij,ij->i", d, d) < radius * radius

    def neighbors(self, radius: float) -> list[np.ndarray]:
        """For each candidate, the indices of candidates closer than ``radius`` (normalised).

        Same rule as :meth:`near` (strict, squared distances computed alike); built once
        per radius with a k-d tree and cached.
        """
        if radius not in self._neighbors:
            from scipy.spatial import cKDTree

            x = self._normalized
            balls = cKDTree(x).query_ball_point(x, r=radius) if radius > 0 else [[]] * len(x)
            out = []
            for j, ball in enumerate(balls):
                idx = np.asarray(ball, dtype=np.intp)
                d = x[idx] - x[j]
                out.append(np.sort(idx[np.einsum("ij,ij->i", d, d) < radius * radius]))
            self._neighbors[radius] = out
        return self._neighbors[radius]

    def evaluate(self, q) -> np.ndarray:
        """(N, k) field values at configurations q (k, 4) or (4,) via ``field_fn``."""
        if self.field_fn is None:
            raise ValueError("this pool has no field_fn, so it knows fields only at its own "
                             "candidates; pass a pool index or build the pool with field_fn")
        q = np.atleast_2d(self.space.validate(q))
        if q.ndim != 2:
            raise ValueError(f"q must have shape (k, 4) or (4,); got {q.shape}")
        f = np.asarray(self.field_fn(q), dtype=np.float64)
        if f.shape != (self.n_fields, q.shape[0]):
            raise ValueError(f"field_fn returned shape {f.shape}; expected "
                             f"(N, k) = {(self.n_fields, q.shape[0])}")
        _check_finite(f, "field_fn output")
        return f


def _check_finite(a: np.ndarray, what: str) -> None:
    if not np.all(np.isfinite(a)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
        raise ValueError(f"{what} has a non-finite value {a[bad]!r} at index {bad}")


# ---------------------------------------------------------------- exact column stats
def _active_rows(w: np.ndarray, z: float, rel: float = 1e-15) -> np.ndarray:
    """Rows carrying all but at most ``rel`` of the mass z (each dropped row has w <= rel z / N)."""
    return np.flatnonzero(w > rel * z / w.size)


def _exact_columns(FT: np.ndarray, cols: np.ndarray, w: np.ndarray, z: float, gamma: float,
                   *, rows: np.ndarray | None = None, bald: bool = False, var: bool = False,
                   lapse: float = 0.0, lapse_mode: str = "coin", chunk: int = 256) -> dict[str, np.ndarray]:
    """p_bar, f_bar (and E_i H[p_i], Var f) at pool columns ``cols`` from the definition.

    p_bar is the lapse-free predictive; E_i H[p_i] is of each member's outcome probability
    with the lapse rate ``lapse`` of kind ``lapse_mode`` (:func:`lapsed`)."""
    out = {"p": np.empty(len(cols)), "f": np.empty(len(cols))}
    if bald:
        out["e"] = np.empty(len(cols))
    if var:
        out["var"] = np.empty(len(cols))
    wr = w if rows is None else w[rows]
    for s in range(0, len(cols), chunk):
        c = cols[s:s + chunk]
        f = FT[c].astype(np.float64) if rows is None else FT[np.ix_(c, rows)].astype(np.float64)
        sig = expit(_scaled(f, gamma))
        out["p"][s:s + chunk] = (sig @ wr) / z
        fb = (f @ wr) / z
        out["f"][s:s + chunk] = fb
        if bald:
            out["e"][s:s + chunk] = (binary_entropy(lapsed(sig, lapse, lapse_mode)) @ wr) / z
        if var:
            out["var"][s:s + chunk] = np.maximum(((f - fb[:, None]) ** 2) @ wr / z, 0.0)
    return out


def _first_best(scores: np.ndarray) -> int:
    """The lowest index whose score is within ``_TIE`` of the maximum.

    Scores that close are equal up to rounding (e.g. BALD ~ 1e-15 everywhere once the
    posterior sits on one embedding); a fixed rule keeps both engines' picks identical.
    """
    return int(np.argmax(scores >= scores.max() - _TIE))


def _score(p, e, cfg: BeliefConfig) -> np.ndarray:
    """Ungated acquisition score from p_bar (and E_i H[p_i] for BALD): entropy H[p_bar], or
    BALD's mutual information of the outcome, lapse included. The entropy leaves the lapse
    out: a coin lapse maps p_bar affinely about 1/2, so the order is the same; with a miss
    lapse the entropy stays the paper's H[p_bar], the boundary's uncertainty
    (:class:`BeliefConfig` ``lapse_mode``)."""
    if cfg.acquisition == "bald":
        return binary_entropy(lapsed(p, cfg.lapse, cfg.lapse_mode)) - e
    return binary_entropy(p)


def _acquisition(p, f, e, eligible, cfg: BeliefConfig) -> np.ndarray:
    """Gated acquisition scores with -inf for excluded candidates (gate fallback included)."""
    s = np.where(eligible, _score(p, e, cfg), -np.inf)
    if cfg.delta is not None:
        gated = np.where(np.abs(f) <= cfg.delta, s, -np.inf)
        if np.isfinite(gated).any():
            return gated
    return s


# --------------------------------------------------------------------------- engines
class _DenseEngine:
    """Reference: every candidate's p_bar, f_bar (and E H[p_i]) from float64 tables, O(N M)."""

    def __init__(self, pool: CandidatePool, cfg: BeliefConfig):
        self.cfg = cfg
        self.FT64 = pool.FT.astype(np.float64)
        self.ST64 = np.empty_like(self.FT64)
        self.HT64 = np.empty_like(self.FT64) if cfg.acquisition == "bald" else None
        for s in range(0, pool.size, 256):
            self.ST64[s:s + 256] = expit(_scaled(self.FT64[s:s + 256], cfg.gamma))
            if self.HT64 is not None:
                self.HT64[s:s + 256] = binary_entropy(lapsed(self.ST64[s:s + 256], cfg.lapse, cfg.lapse_mode))
        self._stats = None

    def sync(self, l: np.ndarray, monotone: bool = False) -> None:
        w = np.exp(l - l.max())
        z = w.sum()
        p = (self.ST64 @ w) / z
        f = (self.FT64 @ w) / z
        e = (self.HT64 @ w) / z if self.HT64 is not None else None
        self._stats = (p, f, e)

    def argmax(self, eligible: np.ndarray) -> int:
        p, f, e = self._stats
        return _first_best(_acquisition(p, f, e, eligible, self.cfg))

    def predictive_estimate(self) -> tuple[np.ndarray, float]:
        return self._stats[0].copy(), 0.0

    def new_session(self) -> None:
        """Nothing to forget (see _FastEngine.new_session)."""

    def speed_state(self) -> None:
        """Nothing is carried from one sync to the next (see _FastEngine.speed_state)."""
        return None

    def set_speed_state(self, state) -> None:
        if state is not None:
            raise ValueError(f"the dense engine has no speed state; got {state!r}")


@dataclass
class SelectionInfo:
    """Diagnostics of the last pick (``Belief.last_selection``).

    Attributes:
        index: the chosen pool index.
        p_bar: the fast engine's verified p_bar at the pick: float64 sums over the rows
            within ``_FastEngine._DEAD_NATS`` of the best (relative error <= 2^-24 from
            the float32 table; the rows left out weigh at most e^-20 of the best each),
            or from the definition when it decided a tie; None for tree and dense picks.
        from_tree: looked up in the precomputed policy tree (no other work done).
        verified: candidates whose score was computed over all N embeddings, with a
            rigorous rounding bound, for this pick (fast engine).
        exact_ties: candidates re-evaluated from the float64 definition (float32 ties).
        active_rows: embeddings in the fast engine's running sums.
        bound: largest half-width of the bulk p_bar intervals.
        gate_fallback: no eligible candidate passed the gate.
    """

    index: int
    p_bar: float | None = None
    from_tree: bool = False
    verified: int = 0
    exact_ties: int = 0
    active_rows: int = 0
    bound: float = 0.0
    gate_fallback: bool = False


class _FastEngine:
    """Certified engine over a pruned, compacted active set (see the module docstring).

    Tables (float32): S (N, M) = sigmoid(F / gamma) row-major for the sums, ST (M, N)
    candidate-major for verification, and for BALD the same two for the per-embedding
    entropy H[sigmoid(F / gamma)].

    Each sync prunes by log-weight gap. Gaps are binned (``_BINS_PER_NAT`` bins per nat);
    the mass and row count per bin price every possible cut: rows summed (M each)
    against the candidates the dropped mass makes verify (4 N each, ``rho`` per unit of
    dropped mass, estimated as it runs), with at most ``prune_mass`` dropped. The kept
    rows (plus one nat of slack) live in a compact table: rows that become needed are
    appended, and the table is rebuilt smaller once the rows summed needlessly since
    the last rebuild would have paid for the copy (ski rental); while most rows are
    needed, S is used in place. Then ``u = sum_kept w_i S_i`` in float32 blocks of
    ``block_rows`` rows summed in float64, so every candidate's p_bar lies in
    ``[(u - r) / Z, (u + m_out + r) / Z]`` with m_out the dropped mass (computed
    exactly) and r the float32 rounding bound. Rows more than ``_DEAD_NATS`` below the
    best are not even looked at between rescans (log-weights only fall under
    observations, so their mass stays below a bound that is added to r).

    Verification (:meth:`argmax`) uses float32 products over all N rows with rigorous
    bounds, float64 sums for candidates still tied, and the float64 definition for ties
    at float32 precision.
    """

    _BINS_PER_NAT = 2
    # rows more than 15.5 nats below the best are always dropped: each weighs at most
    # e^-15.5 = 1.9e-7 of the best, so even 10,000 of them widen the intervals by 2e-3
    # of it at most (and the sums never need them)
    _NBINS = 32
    _COPY_COST = 4.0  # copying a row into the compact table costs about 4 row-sums (measured)
    _SLACK_BINS = 2  # kept beyond the cut: one nat, so small weight shifts need no append
    # rows this far below the best are skipped until a rescan (the bins' 16 nats plus 4:
    # the best log-weight may fall 3 nats before a rescan; was 48 with 40 nats of bins,
    # which kept 2-5x more rows "alive" for each sync's O(alive) bookkeeping; paired on
    # the shipped bank, 1.10 [1.04, 1.16] times the cycle rate, the same picks:
    # studies/results/speed_ab_dead20_model.json)
    _DEAD_NATS = 20.0
    # sums over this many rows are bandwidth-bound: a second core makes them ~1.8x faster
    # (on a quiet machine; 600 rows x 4,096: 387 -> 214 us)
    _PARALLEL_ROWS = 256
    # first verifications sum the rows within this many nats of the best, the rest's mass
    # bounding them (with _DEAD_NATS 20 that is every alive row; paired on the shipped
    # bank, 12 nats was no faster, 1.000 [0.991, 1.009], and 8 slower, 0.961 [0.929, 0.984])
    _NEAR_NATS = 20.0
    _NEAR_MIN_ALIVE = 512  # below this many alive rows all of them are read anyway

    def __init__(self, pool: CandidatePool, cfg: BeliefConfig):
        self.cfg = cfg
        self.FT = pool.FT
        n, m = pool.n_fields, pool.size
        self.n, self.m = n, m
        self.bald = cfg.acquisition == "bald"
        # read-only tables, shared with the other engines on this pool that need the same
        self.S, self.ST, self.H, self.HT = pool._engine_tables(cfg.gamma, cfg.lapse, cfg.lapse_mode, self.bald)
        self.colmax = pool.abs_max  # largest |F| per candidate: bounds f_bar rounding
        self.Fr = pool.F_rows  # F row-major, shared by the pool's engines: settles the gate
        # the smallest outcome entropy a member can have: 0, or H(lapse / 2) with a coin
        # lapse (below every float32 table entry); a miss lapse leaves p = 0 at 0
        coin = cfg.lapse_mode == "coin"
        self.h_floor = float(binary_entropy(cfg.lapse / 2)) * (1 - 4 * _U32) if self.bald and coin else 0.0
        self.p_peak = lapse_peak(cfg.lapse, cfg.lapse_mode)  # where the lapsed outcome is a coin
        self.m_slack = 0.0
        self.rows: np.ndarray | None = None  # kept rows in table order; None = all rows
        self._cap = int(0.6 * n)  # compact table capacity (rows); more kept rows use S itself
        self._buf: list[np.ndarray] | None = None
        self._rebuild(np.arange(n))
        self.rho = 150.0  # verifications per unit of dropped mass (running estimate)
        self.alive: np.ndarray | None = None  # rows within _DEAD_NATS of the best
        self.l: np.ndarray | None = None  # the log-weights of the last sync
        self.rescan = True
        self.last: SelectionInfo | None = None
        self.fell_back = False  # the last pick found no candidate inside the gate
        # BLAS threads for large products (the process's setting, which Belief passes in;
        # the rest runs with BeliefConfig.blas_threads)
        self.threads: int | None = None

    # ---- running sums
    def _rebuild(self, rows: np.ndarray) -> None:
        """Keep exactly ``rows`` (sorted): all rows through views, or a compact copy."""
        self.waste = 0.0
        if rows.size > self._cap:
            self.rows, self.SC, self.HC = None, self.S, self.H
            self.kept = np.ones(self.n, dtype=bool)
            return
        if self._buf is None:
            # one buffer for the engine's lifetime, touched once: fresh allocations of this
            # size cost page faults that dwarf the copy itself
            self._buf = [np.ones((self._cap, self.m), np.float32) for _ in range(1 + self.bald)]
        self.SC = self._buf[0]
        np.take(self.S, rows, axis=0, out=self.SC[:rows.size], mode="clip")
        if self.bald:
            self.HC = self._buf[1]
            np.take(self.H, rows, axis=0, out=self.HC[:rows.size], mode="clip")
        self.rows = rows
        self.kept = np.zeros(self.n, dtype=bool)
        self.kept[rows] = True

    def release(self) -> None:
        """Drop the compact table (the next sync starts from the full tables)."""
        self._rebuild(np.arange(self.n))

    def new_session(self) -> None:
        """A reset: the last pick's gate fallback says nothing about the next session."""
        self.fell_back = False

    def speed_state(self) -> tuple:
        """What a sync after a reset takes from earlier work, besides l and its arguments:
        (rows of the compact table in table order, or None for the full tables; the ski
        rental's waste; rho; whether the last pick fell back from the gate, so the next
        one settles the gate first). Picks are the dense engine's whatever this is (only cost
        depends on it); estimates and rounding also depend on it, so a Drake system
        keeps it in its Context (:meth:`set_speed_state` puts it back). The compact table
        itself is a cache: S[rows], rebuilt from the rows when they differ."""
        rows = None if self.rows is None else self.rows.astype(np.int32)
        return rows, float(self.waste), float(self.rho), bool(self.fell_back)

    def set_speed_state(self, state) -> None:
        """Continue from a :meth:`speed_state` (the next sync rescans l)."""
        rows, waste, rho, fell_back = state
        if rows is None:
            if self.rows is not None:
                self._rebuild(np.arange(self.n))
        else:
            rows = np.asarray(rows, dtype=np.intp)
            if rows.ndim != 1 or rows.size > self._cap or (rows.size and not (
                    0 <= rows.min() and rows.max() < self.n)):
                raise ValueError(f"speed state rows must be at most {self._cap} row indices "
                                 f"in [0, {self.n}); got shape {rows.shape}")
            if self.rows is None or not np.array_equal(self.rows, rows):
                self._rebuild(rows)
        self.waste, self.rho, self.fell_back = float(waste), float(rho), bool(fell_back)
        self.alive, self.rescan = None, True

    def _append(self, extra: np.ndarray) -> None:
        """Add rows to the compact table (the full tables once it would overflow)."""
        n0, n1 = self.rows.size, self.rows.size + extra.size
        if n1 > self._cap or extra.size > self.n // 4:  # cheaper to sum S in place for now
            self._rebuild(np.arange(self.n))
            return
        np.take(self.S, extra, axis=0, out=self.SC[n0:n1], mode="clip")
        if self.bald:
            np.take(self.H, extra, axis=0, out=self.HC[n0:n1], mode="clip")
        self.rows = np.concatenate([self.rows, extra])
        self.kept[extra] = True

    def _scan(self, l: np.ndarray) -> None:
        """Find the alive rows (within ``_DEAD_NATS`` of the best log-weight): O(N)."""
        c = float(l.max())
        self.alive = np.flatnonzero(l >= c - self._DEAD_NATS)
        self.c_scan = c
        self.n_dead = self.n - self.alive.size
        self.w = np.zeros(self.n)  # dead rows keep weight 0 here (their mass is bounded)
        self.w32 = np.zeros(self.n, np.float32)
        self.kbin = np.full(self.n, self._NBINS - 1, dtype=np.intp)

    def sync(self, l: np.ndarray, monotone: bool = False) -> None:
        """Prune, update the compact table if needed, and recompute the sums for l.

        ``monotone``: l only decreased since the last sync (observations, no reset), so
        rows found dead stay negligible until the best log-weight falls by
        ``_DEAD_NATS - _NBINS / _BINS_PER_NAT``; only the alive rows are looked at.
        """
        nb, per = self._NBINS, self._BINS_PER_NAT
        self.l = l  # (read only by an exact tie decision before the next sync)
        if not monotone or self.alive is None or self.rescan:
            self._scan(l)
            self.rescan = False
        alive = self.alive
        la = l[alive]
        c = float(la.max())
        if c < self.c_scan - (self._DEAD_NATS - nb / per - 1):
            self._scan(l)  # dead rows could come back within the bins: look again
            alive, la = self.alive, l[self.alive]
        gap = np.subtract(c, la)
        wa = np.exp(-gap)
        za = float(wa.sum())
        # every dead row is >= _DEAD_NATS below c_scan, so beyond the last bin below c
        m_dead = self.n_dead * math.exp(self.c_scan - self._DEAD_NATS - c)
        if np.count_nonzero(gap > self._DEAD_NATS) > 0.5 * alive.size:
            self.rescan = True  # most alive rows have died since: rescan next time
        np.multiply(gap, per, out=gap)
        ka = np.minimum(gap, nb - 1, out=gap).astype(np.intp)
        self.kbin[alive] = ka
        mass = np.bincount(ka, weights=wa, minlength=nb)
        cm = np.cumsum(mass)  # (the cost model's view; the dropped mass is recomputed below)
        frac = (cm[-1] - cm + m_dead) / za  # dropped by a cut at b
        counts = np.cumsum(np.bincount(ka, minlength=nb))  # rows kept by a cut at b
        # cost of a cut: summing its rows vs verifying the candidates its interval admits
        cost = counts * float(self.m) + self.rho * frac * (4.0 * self.n)
        cost[frac > self.cfg.prune_mass] = np.inf
        cost[nb - 1] = np.inf
        cut = int(np.argmin(cost))
        wide = min(cut + self._SLACK_BINS, nb - 2)
        n_need, n_wide = int(counts[cut]), int(counts[wide])
        if self.rows is not None and int(np.count_nonzero(self.kbin[self.rows] <= cut)) < n_need:
            extra = alive[(ka <= wide) & ~self.kept[alive]]
            self._append(extra)  # needed rows were outside the table
        n_kept = self.n if self.rows is None else self.rows.size
        # ski rental: compact once the rows summed needlessly would have paid for the copy
        self.waste += n_kept - n_wide
        if self.waste > self._COPY_COST * n_wide and n_wide < 0.6 * n_kept and n_wide <= self._cap:
            self._rebuild(alive[ka <= wide])
        w, w32 = self.w, self.w32
        w[alive] = wa
        wa32 = wa.astype(np.float32)
        np.multiply(wa32, wa32 >= _FLUSH, out=wa32)  # flush to 0
        w32[alive] = wa32
        # verification reads only the alive rows once they are few (dead rows weigh 0)
        self.vrows = alive if alive.size < self.n // 4 else None
        self.vw, self.vw32 = (wa, wa32) if self.vrows is not None else (w, w32)
        # near rows (within _NEAR_NATS of the best) for the first float64 verifications;
        # the rest weighs m_rest (exact up to float64 summation, plus the dead rows)
        # (worth it only while they are few: gathers from scattered rows cost more)
        if self.vrows is None or alive.size < self._NEAR_MIN_ALIVE:
            self.nrows, self.nw, self.m_rest = self.vrows, self.vw, m_dead
        else:
            near = ka < self._NEAR_NATS * per
            self.nrows, self.nw = alive[near], wa[near]
            self.m_rest = (max(za - float(self.nw.sum()), 0.0) + 2 * self.n * 2.0**-53 * za
                           + m_dead)
        wk = w if self.rows is None else w[self.rows]
        wk32 = w32 if self.rows is None else w32[self.rows]
        b = int(self.cfg.block_rows)
        sc = self.SC[:wk.size]
        hc = self.HC[:wk.size] if self.bald else None
        u = np.zeros(self.m)
        ue = np.zeros(self.m) if self.bald else None
        with _blas_threads(self.threads if wk.size >= self._PARALLEL_ROWS else None):
            for s in range(0, wk.size, b):
                u += wk32[s:s + b] @ sc[s:s + b]
                if self.bald:
                    ue += wk32[s:s + b] @ hc[s:s + b]
        wsum = float(wk.sum())
        self.rnd = self._sum_bound(min(b, wk.size), wsum, wk.size, m_dead)
        # dropped mass; float64 sums of N terms are exact to N * 2^-53 relative
        self.m_slack = 2 * self.n * 2.0**-53 * za  # m_out's allowance for rounding
        self.m_out = 0.0 if self.rows is None else max(za - wsum, 0.0) + self.m_slack
        self.m_dead = m_dead
        self.u, self.ue, self.z = u, ue, za

    def _tighten(self) -> None:
        """Add the alive rows outside the compact table to the running sums: the bulk
        intervals then carry no dropped mass (as if the sync had kept every row)."""
        out = self.alive[~self.kept[self.alive]]
        b = int(self.cfg.block_rows)
        w32 = self.w32[out]
        with _blas_threads(self.threads if out.size >= self._PARALLEL_ROWS else None):
            for s in range(0, out.size, b):
                self.u += w32[s:s + b] @ self.S[out[s:s + b]]
                if self.bald:
                    self.ue += w32[s:s + b] @ self.H[out[s:s + b]]
        # sync's bound, for all alive rows (blocks of at most b rows)
        wsum = float(self.w[self.rows].sum()) + float(self.w[out].sum())
        self.rnd = self._sum_bound(min(b, max(self.rows.size, out.size)), wsum,
                                   self.rows.size + out.size, self.m_dead)
        self.m_out = 0.0

    @staticmethod
    def _sum_bound(block: int, wsum: float, rows: int, m_dead: float) -> float:
        """Absolute error bound of the running sums: float32 blocks of at most ``block``
        rows (relative (block + 2) 2^-24: the terms, the conversion of w to float32 and
        the float32 table entries) of total weight ``wsum``; flushed entries and weights
        over ``rows`` rows and the dead rows' mass ``m_dead`` (absolute)."""
        kk = block + 2
        return kk * _U32 / (1 - kk * _U32) * wsum + _FLUSH * (wsum + rows) + 2 * m_dead

    # ---- bounds
    def _bulk_bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """p_bar interval (lo, hi) of every candidate and, for BALD, lower bounds of E H[p_i]."""
        z, r = self.z, self.rnd
        lo = (self.u - r) / z
        hi = (self.u + self.m_out + r) / z
        elo = None
        if self.bald:  # the dropped rows hold E H >= their mass x the table's floor
            elo = (self.ue - r + self.h_floor * max(self.m_out - 2 * self.m_slack, 0.0)) / z
        return lo, hi, elo

    @property
    def half_width(self) -> float:
        """Half-width of every candidate's bulk p_bar interval."""
        return (0.5 * self.m_out + self.rnd) / self.z

    def predictive_estimate(self) -> tuple[np.ndarray, float]:
        """Bulk p_bar on the pool (interval midpoint) and the interval's half-width."""
        lo, hi, _ = self._bulk_bounds()
        return np.clip(0.5 * (lo + hi), 0.0, 1.0), self.half_width

    # ---- selection: minimise a loss; entropy: |p_bar - 1/2|, BALD: -(H[p_bar] - E H[p_i])
    def _keys(self, eligible: np.ndarray) -> np.ndarray:
        """Every candidate's sort key (inf where not eligible): a monotone transform of the
        lower bound of its loss from the bulk intervals; :meth:`_key_of` maps a loss to
        the key scale.

        Entropy: p_bar - 1/2 lies in [(a - r) / z, (a + m_out + r) / z] with a = u - z / 2,
        so the loss bound is max(|u - c0| - m_out / 2 - r, 0) / z with c0 = (z - m_out) / 2
        and the key is |u - c0| (two passes over the pool). BALD: the bound itself.
        """
        if not self.bald:
            k = np.subtract(self.u, 0.5 * (self.z - self.m_out))
            np.abs(k, out=k)
        else:
            lo, hi, elo = self._bulk_bounds()
            k = elo - binary_entropy(lapsed(np.clip(self.p_peak, lo, hi), self.cfg.lapse, self.cfg.lapse_mode))
        k[~eligible] = np.inf
        return k

    def _key_of(self, loss: float) -> float:
        """The key at which a candidate's loss lower bound equals ``loss`` (>= 0)."""
        if self.bald:
            return loss
        return loss * self.z + 0.5 * self.m_out + self.rnd

    def _loss_interval(self, plo, phi, elo=None, ehi=None) -> tuple[np.ndarray, np.ndarray]:
        """Loss interval from intervals of p_bar (and of E H[p_i] for BALD)."""
        if not self.bald:  # |p - 1/2| over [plo, phi]
            a, b = plo - 0.5, phi - 0.5
            lo = np.maximum(np.maximum(a, -b), 0.0)
            hi = np.maximum(-a, b)  # = max(|a|, |b|) as a <= b
            return lo, hi
        eps, mode = self.cfg.lapse, self.cfg.lapse_mode  # lapsed() is increasing: it maps the interval of p_bar
        hlo, hhi = _entropy_interval(lapsed(np.clip(plo, 0.0, 1.0), eps, mode),
                                     lapsed(np.clip(phi, 0.0, 1.0), eps, mode))
        return elo - hhi, ehi - hlo

    def _verify32(self, cols: np.ndarray):
        """Loss intervals and f_bar intervals at ``cols``: float32 products over all N rows.

        Rounding: a float32 sum of N non-negative terms is within (N + 2) 2^-24 relative
        (with the float32 rounding of w and of the table); f_bar's error is bounded by the
        same factor times the column's largest |F|.
        """
        z = self.z
        rel = (self.n + 2) * _U32 / (1 - (self.n + 2) * _U32)
        tiny = 2 * _FLUSH * (1 + self.n / z) + self.m_dead / z  # flushed entries, dead rows
        w32 = self.vw32
        p = (self._rows_of(self.ST, cols, self.vrows) @ w32).astype(np.float64) / z
        f = (self._rows_of(self.FT, cols, self.vrows) @ w32).astype(np.float64) / z
        if self.bald:
            e = (self._rows_of(self.HT, cols, self.vrows) @ w32).astype(np.float64) / z
            lo, hi = self._loss_interval(p * (1 - rel) - tiny, p * (1 + rel) + tiny,
                                         e * (1 - rel) - tiny, e * (1 + rel) + tiny)
        else:
            lo, hi = self._loss_interval(p * (1 - rel) - tiny, p * (1 + rel) + tiny)
        # f_bar's dead rows count twice (missing terms, and mass missing from z), with
        # either sign: one more m_dead / z than p_bar needs
        return lo, hi, f, (rel + tiny + self.m_dead / z) * self.colmax[cols], p

    def _verify64(self, cols: np.ndarray, near: bool = False):
        """As :meth:`_verify32` with float64 sums (error: the tables' float32 rounding).

        ``near``: sum only the rows within ``_NEAR_NATS`` of the best (a few hundred once
        the posterior has narrowed); the others' mass m_rest widens the intervals: p_bar
        (and E H[p_i]) by [0, m_rest / z], f_bar by m_rest / z times the column's |F| max.
        """
        z = self.z
        if near:
            rows, w, rest = self.nrows, self.nw, self.m_rest / z
        else:
            rows, w, rest = self.vrows, self.vw, self.m_dead / z  # dead rows
        rel = _U32 + self.n * 2.0**-52
        tiny = 2 * _FLUSH  # flushed table entries
        p = (self._rows_of(self.ST, cols, rows).astype(np.float64) @ w) / z
        f = (self._rows_of(self.FT, cols, rows).astype(np.float64) @ w) / z  # F exact in float32
        if self.bald:
            e = (self._rows_of(self.HT, cols, rows).astype(np.float64) @ w) / z
            lo, hi = self._loss_interval(p * (1 - rel) - tiny, (p + rest) * (1 + rel) + tiny,
                                         e * (1 - rel) - tiny, (e + rest) * (1 + rel) + tiny)
        else:
            lo, hi = self._loss_interval(p * (1 - rel) - tiny, (p + rest) * (1 + rel) + tiny)
        # (f_bar: the dead rows once more, as in _verify32)
        return lo, hi, f, (self.n * 2.0**-52 + tiny + rest + self.m_dead / z) * self.colmax[cols], p

    @staticmethod
    def _rows_of(table: np.ndarray, cols: np.ndarray, rows: np.ndarray | None) -> np.ndarray:
        """table[cols] restricted to ``rows`` (None: all rows)."""
        if rows is None:
            return table[cols]
        # one take with flat indices: about half the cost of table[np.ix_(cols, rows)]
        return table.reshape(-1).take(np.asarray(cols)[:, None] * table.shape[1] + rows)

    # rows for settling the gate carry all but this fraction of the mass: f_bar's interval
    # widens by it times the column's |F| max (~1e-6 rad), so few candidates stay unsure
    _SETTLE_REST = 1e-6

    def _fbar_bounds(self, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """f_bar at ``cols`` and a rigorous bound on its error, from the heaviest rows.

        Used to settle the gate for many candidates at once. The rows carrying all but
        ``_SETTLE_REST`` of the mass (a few hundred once the posterior has narrowed,
        instead of all N) are summed in float32 from the row-major table; the rest widens
        the interval by its mass over z times the column's largest |F| and the dead rows
        by twice theirs (missing terms and mass missing from z), float32 rounding by
        (k + 2) 2^-24 relative (k rows summed, the conversion of w and the table entries).
        """
        z = self.z
        rows, w = (self.vrows, self.vw) if self.vrows is not None else (None, self.w)
        order = np.argsort(w)[::-1]  # heaviest first
        tail = np.cumsum(w[order][::-1])[::-1]  # tail[k]: mass of order[k:]
        k = max(int(np.count_nonzero(tail > self._SETTLE_REST * z)), 1)
        keep = np.sort(order[:k])
        rest = float(tail[k]) if k < tail.size else 0.0
        wk = w[keep]
        if k > self.n // 4:  # most rows: one product over the whole table beats a gather
            wk, k, rest = w, w.size, 0.0  # every row with a weight (dead ones weigh 0)
            w32 = np.zeros(self.n, np.float32)
            w32[rows if rows is not None else slice(None)] = w
            f = (w32 @ self.Fr)[cols].astype(np.float64) / z
        else:
            table = self.Fr[keep if rows is None else rows[keep]]  # whole rows: contiguous
            f = (wk.astype(np.float32) @ table)[cols].astype(np.float64) / z
        kk = k + 2
        rel = kk * _U32 / (1 - kk * _U32) * float(wk.sum()) / z
        # the dead rows twice: missing terms of either sign and mass missing from z
        df = rel + 2 * _FLUSH * (1 + k / z) + (rest * (1 + self.n * 2.0**-52) + 2 * self.m_dead) / z
        return f, df * self.colmax[cols]

    def _settle_gate(self, key: np.ndarray, live: np.ndarray, gate: float) -> None:
        """Rule out (key = inf) the ``live`` candidates certainly outside the gate; the
        unsure ones stay and are verified one by one."""
        f, df = self._fbar_bounds(live)
        key[live[np.abs(f) - df > gate]] = np.inf

    def argmax(self, eligible: np.ndarray) -> int:
        """The dense engine's pick, certified.

        Candidates are verified (float32 products over all N rows, rigorous error bounds)
        in order of their bulk loss lower bound until none left can beat the best
        verified one; the gate uses the verified f_bar interval (float64 where it
        straddles delta). Verified candidates still tied with the best are refined with
        float64 sums and, if still tied, decided from the float64 definition.
        """
        cfg = self.cfg
        # candidates whose score may be within _TIE of the best count as tied: in |p - 1/2|
        # that is sqrt(_TIE / 2) at most (H(1/2 + d) - H(1/2 + d + e) >= 2 e^2)
        margin = _TIE if self.bald else math.sqrt(_TIE)
        key = self._keys(eligible)
        width = 2 * self.half_width  # before any tightening: the cost model's view
        gate, fallback, settled, tightened = cfg.delta, False, False, False
        if gate is not None and self.fell_back:
            # the last pick found no candidate inside the gate: likely again, so settle
            # the gate for all candidates first instead of walking through them
            self._settle_gate(key, np.flatnonzero(key < np.inf), gate)
            settled = True
        best_hi, n_ver, batch = np.inf, 0, 2
        found: list[tuple[np.ndarray, ...]] = []  # verified gate-passing (cols, loss lo, p_bar)
        while True:
            if n_ver == 0:  # first batch: the two best bounds, straight from the full array
                i = int(np.argmin(key))
                k0, key[i] = key[i], np.inf
                j = int(np.argmin(key))
                key[i] = k0
                live = np.asarray([i, j] if j != i else [i])
                live = live[key[live] < np.inf]
            elif found:
                live = np.flatnonzero(key <= self._key_of(best_hi + margin))
            else:
                live = np.flatnonzero(key < np.inf)
            if live.size > 64 and n_ver >= 64 and not tightened and self.m_out > 0:
                # the pruned mass leaves too many candidates open: sum the rest of the
                # alive rows (O(M) each, far cheaper than O(N) verifications) and re-key
                self._tighten()
                tightened = True
                key = np.where(np.isfinite(key), self._keys(eligible), np.inf)
                continue
            if live.size and gate is not None and not found and n_ver >= 64 and not settled:
                # a long walk through gated-out candidates: settle the gate for all at once
                self._settle_gate(key, live, gate)
                live, settled = live[np.isfinite(key[live])], True
            if live.size == 0:
                if not found and gate is not None:
                    # no eligible candidate passes the gate: drop it (as the dense engine)
                    gate, fallback, n_ver = None, True, 0
                    key = self._keys(eligible)
                    continue
                break
            n = min(live.size, batch)
            cols = live[np.argpartition(key[live], n - 1)[:n]] if live.size > n else live
            batch = min(2 * batch, 64)
            # small batches (the likely winners) in float64 at once: no tie refinement later
            small = cols.size <= 4 or self.n >= 2**20
            if small:
                lo, hi, f, df, p = self._verify64(cols, near=True)
            else:  # 2 x cols x N products: large batches are worth the process's threads
                with _blas_threads(self.threads if cols.size >= 16 else None):
                    lo, hi, f, df, p = self._verify32(cols)
            n_ver += cols.size
            key[cols] = np.inf
            if gate is not None:
                ok = np.abs(f) + df <= gate  # certainly inside the gate
                unsure = ~ok & (np.abs(f) - df <= gate)
                if unsure.any():  # the float32 interval straddles delta: decide in float64
                    ok[unsure] = np.abs(self._verify64(cols[unsure])[2]) <= gate
                cols, lo, hi, p = cols[ok], lo[ok], hi[ok], p[ok]
            if cols.size:
                found.append((cols, lo, p, small))
                best_hi = min(best_hi, float(hi.min()))
        if len(found) == 1:  # the usual case late in a session: no concatenation
            cols, lo, p, small = found[0]
            precise = np.full(cols.size, small)
        else:
            cols, lo, p = (np.concatenate(a) for a in list(zip(*found))[:3])
            precise = np.concatenate([np.full(c.size, sm) for c, _, _, sm in found])
        tied = lo <= best_hi + margin
        ties, p = cols[tied], p[tied]
        n_ties = 0
        if ties.size > 1 or not precise[tied].all():  # refine with float64 sums
            lo, hi, _, _, p = self._verify64(ties)
            tied = lo <= float(hi.min()) + margin
            ties, p = ties[tied], p[tied]
        if ties.size > 1:  # equal to float32 precision: decide from the float64 definition
            ties = np.sort(ties)
            w, z, rows = self.w, self.z, self.vrows
            if self.n_dead:  # over every row, as the dense engine: at _TIE the dead rows'
                # mass (up to n_dead e^-_DEAD_NATS of the best) can order the tied scores
                w = np.exp(self.l - self.l.max())
                z, rows = float(w.sum()), None
            ex = _exact_columns(self.FT, ties, w, z, cfg.gamma, bald=self.bald,
                                rows=rows, lapse=cfg.lapse, lapse_mode=cfg.lapse_mode)
            score = _score(ex["p"], ex.get("e"), cfg)
            n_ties, i = int(ties.size), _first_best(score)
            ties, p = ties[[i]], ex["p"][[i]]
        best = int(ties[0])
        if width > 1e-6:  # the pruning cost model's estimate of rho, a running average
            self.rho = min(max(0.8 * self.rho + 0.2 * max(n_ver - 2, 0) / width, 10.0), 1e4)
        self.fell_back = fallback
        self.last = SelectionInfo(index=best, p_bar=float(p[0]), verified=n_ver,
                                  exact_ties=n_ties, bound=self.half_width,
                                  active_rows=self.n if self.rows is None else int(self.rows.size),
                                  gate_fallback=fallback)
        return best


# ------------------------------------------------------------------------ update rule
def tempered_logits(l: np.ndarray, prior: np.ndarray, factor: float) -> np.ndarray:
    """l_0 + factor (l - l_0) (a new array), -inf where the prior l_0 is -inf."""
    finite = np.isfinite(prior)
    out = np.full_like(l, -np.inf, dtype=np.float64)
    out[finite] = prior[finite] + factor * (l[finite] - prior[finite])
    return out


def updated_logits(l: np.ndarray, log_lik: np.ndarray, config: BeliefConfig,
                   prior: np.ndarray | None = None) -> np.ndarray:
    """The belief's update (Eq. 14 with ``config.forgetting``, see :class:`BeliefConfig`):
    ``l + eta log_lik`` when forgetting is 1, else
    ``l_0 + lambda (l - l_0) + eta log_lik``. ``log_lik`` (N,) is log p(y | q, z_i) and
    is overwritten; ``prior`` l_0 is needed only when forgetting < 1. One home for the
    rule (the Belief and any system holding log-weights in a Context)."""
    ll = np.multiply(log_lik, config.eta, out=log_lik)
    if config.forgetting != 1.0:
        if prior is None:
            raise ValueError("forgetting < 1 tempers toward the prior: give prior (the initial log-weights)")
        l = tempered_logits(l, prior, config.forgetting)
    return np.add(l, ll, out=ll)


# ---------------------------------------------------------------------------- belief
@dataclass(frozen=True)
class Observation:
    """One calibration outcome: configuration q [rad], its pool index (or None), y in {0, 1}."""

    q: np.ndarray
    index: int | None
    y: int


class Belief:
    """Categorical posterior over the pool's N embeddings (Sec. V-A) with active selection.

    Args:
        pool: the candidate pool (configurations and the (N, M) field values).
        config: hyperparameters (:class:`BeliefConfig`).
        prior_logits: (N,) prior log-weights (finite or -inf, at least one finite);
            default zeros (uniform prior, as in the paper).

    Typical cycle::

        j = belief.select_queries(1)[0]     # next query (pool index)
        belief.update(j, y)                 # outcome y in {0, 1} of the attempt
    """

    def __init__(self, pool: CandidatePool, config: BeliefConfig | None = None, prior_logits=None):
        self.pool = pool
        self.config = config if config is not None else BeliefConfig()
        engine = _FastEngine if self.config.method == "fast" else _DenseEngine
        self._engine = engine(pool, self.config)
        self._nbrs = pool.neighbors(self.config.min_distance)
        self._trees: dict[bytes, dict[tuple[int, ...], int]] = {}
        self._tails: np.ndarray | bool | None = None  # the pool's likelihood tails, on first use
        self._last: SelectionInfo | None = None
        self.reset(prior_logits)

    # ---------------------------------------------------------------- state
    def reset(self, prior_logits=None) -> None:
        """Forget all observations and start again from ``prior_logits`` (default uniform).

        With the fast engine and ``tree_depth > 0`` this builds the policy tree for the
        prior the first time the prior is seen (cached for up to four priors).
        """
        n = self.pool.n_fields
        if prior_logits is None:
            l = np.zeros(n)
        else:
            l = np.array(prior_logits, dtype=float)
            if l.shape != (n,):
                raise ValueError(f"prior_logits must have shape ({n},); got {l.shape}")
            if np.isnan(l).any() or np.isposinf(l).any():
                bad = int(np.flatnonzero(np.isnan(l) | np.isposinf(l))[0])
                raise ValueError(f"prior_logits[{bad}] = {l[bad]!r} is not a valid log-weight")
            if not np.isfinite(l).any():
                raise ValueError("prior_logits gives every embedding zero weight (all -inf)")
        self._l = l
        self._prior = l.copy()
        self._history: list[Observation] = []
        self._eligible = np.ones(self.pool.size, dtype=bool)
        self._synced = self._monotone = False  # monotone: l only decreased since the last sync
        self._tree, self._path = None, None
        if self.config.method == "fast" and self.config.tree_depth > 0:
            key = hashlib.sha1(l.tobytes()).digest()
            if key not in self._trees:
                if len(self._trees) >= 4:
                    self._trees.pop(next(iter(self._trees)))
                self._trees[key] = self._build_tree(self.config.tree_depth)
            self._tree, self._path = self._trees[key], ()
        self._engine.new_session()  # after the tree, whose picks set the engine's fallback

    def _build_tree(self, depth: int) -> dict[tuple[int, ...], int]:
        """Picks for every outcome history of length < depth from the current (prior) state."""
        tree: dict[tuple[int, ...], int] = {}
        l0, e0 = self._l, self._eligible

        def visit(path: tuple[int, ...], l: np.ndarray, eligible: np.ndarray) -> None:
            self._l, self._eligible, self._synced, self._monotone = l, eligible, False, False
            j = int(self._select(1)[0])
            tree[path] = j
            if len(path) + 1 < depth:
                f = self.pool.FT[j]
                after = eligible.copy()
                after[self._nbrs[j]] = False
                for y in (0, 1):
                    visit(path + (y,), self._updated(l, f, y, j), after)

        try:
            visit((), l0, e0)
        finally:
            self._l, self._eligible, self._synced, self._monotone = l0, e0, False, False
            self._engine.release()  # leave the tables as a session's start expects them
        return tree

    @property
    def n_observations(self) -> int:
        return len(self._history)

    @property
    def history(self) -> tuple[Observation, ...]:
        return tuple(self._history)

    @property
    def logits(self) -> np.ndarray:
        """The unnormalised log-weights l (a copy)."""
        return self._l.copy()

    @property
    def log_weights(self) -> np.ndarray:
        """Normalised log posterior log p(z_i | D) = l_i - logsumexp(l)."""
        c = self._l.max()
        return self._l - (c + math.log(np.exp(self._l - c).sum()))

    @property
    def weights(self) -> np.ndarray:
        """Posterior p(z_i | D) = softmax(l), sums to 1."""
        w = np.exp(self._l - self._l.max())
        return w / w.sum()

    @property
    def last_selection(self) -> SelectionInfo | None:
        """Diagnostics of the last pick (None before the first)."""
        return self._last

    # --------------------------------------------------------------- update
    def log_likelihood(self, f, y, *, tail: np.ndarray | None = None) -> np.ndarray:
        """log p(y | q, z_i) of Eq. (13) for field values f (N,) at q: log sigmoid(+-f / gamma),
        with a lapse rate epsilon (``BeliefConfig.lapse``) log(epsilon / 2 + (1 - epsilon)
        sigmoid(+-f / gamma)); with ``lapse_mode="miss"`` log((1 - epsilon) sigmoid(f / gamma))
        for a success and log(epsilon + (1 - epsilon) sigmoid(-f / gamma)) for a failure.
        ``tail``: :func:`log_sigmoid_tail` (f / gamma) when known (a row of
        :meth:`CandidatePool.log_sigmoid_tails`; the same result, without its exp and log1p)."""
        y = _check_outcome(y)
        z = _scaled(f, self.config.gamma if y == 1 else -self.config.gamma)
        ll = log_sigmoid(z, overwrite=True, tail=tail)
        eps = self.config.lapse
        if eps > 0:
            if self.config.lapse_mode == "coin":
                ll = np.logaddexp(ll + math.log1p(-eps), math.log(eps / 2), out=ll)
            elif y == 1:
                ll = np.add(ll, math.log1p(-eps), out=ll)
            else:
                ll = np.logaddexp(ll + math.log1p(-eps), math.log(eps), out=ll)
        return ll

    @property
    def prior_logits(self) -> np.ndarray:
        """The log-weights l_0 of the last reset (a copy): where forgetting tempers to."""
        return self._prior.copy()

    def _updated(self, l: np.ndarray, f: np.ndarray, y: int, index: int | None = None) -> np.ndarray:
        """Eq. (14) with forgetting: :func:`updated_logits` (a new array); at a pool
        candidate ``index`` with the pool's table of likelihood tails."""
        return updated_logits(l, self.log_likelihood(f, y, tail=self.tail_at(index)), self.config,
                              self._prior)

    def tail_at(self, index: int | None) -> np.ndarray | None:
        """The ``tail`` of :meth:`log_likelihood` at pool candidate ``index``: a row of the
        pool's :meth:`~CandidatePool.log_sigmoid_tails` (made on first use), or None (no
        index, ``BeliefConfig.tail_table`` off, or a pool too large for the table)."""
        if index is None or not self.config.tail_table:
            return None
        if self._tails is None:
            self._tails = self.pool.log_sigmoid_tails(self.config.gamma)
            if self._tails is None:
                self._tails = False  # too large for the table: compute at every update
        return None if self._tails is False else self._tails[index]

    def _tempered(self, l: np.ndarray, factor: float) -> np.ndarray:
        return tempered_logits(l, self._prior, factor)

    def discount(self, factor: float) -> None:
        """Temper the posterior toward the prior without an observation:
        l <- l_0 + factor (l - l_0), ``factor`` in (0, 1] (1: no change; e.g.
        ``forgetting ** (elapsed / period)`` for forgetting by time). The history and the
        excluded candidates are kept."""
        if not (np.isfinite(factor) and 0 < factor <= 1):
            raise ValueError(f"factor must be in (0, 1]; got {factor!r}")
        if factor == 1.0:
            return
        self._l = self._tempered(self._l, float(factor))
        self._path = None  # the policy tree assumed plain updates from the prior
        self._synced = self._monotone = False

    def update(self, q_or_index, y) -> None:
        """Tempered Bayes update of Eq. (14) with outcome y in {0, 1} observed at a query.

        ``q_or_index`` is a pool index (int) or a configuration (4,) [rad]; a configuration
        equal to a pool candidate uses the pool's values, any other needs the pool's
        ``field_fn``. Raises ``ValueError`` for y not in {0, 1}, an index out of range or a
        configuration outside the joint space.
        """
        y = _check_outcome(y)
        index, q, f = self._resolve(q_or_index)
        if self._path is not None:
            on_tree = index is not None and self._tree.get(self._path) == index
            self._path = self._path + (y,) if on_tree else None
        self._l = self._updated(self._l, f, y, index)
        self._history.append(Observation(q=q, index=index, y=y))
        self._exclude(index, q)
        self._synced = False
        if self.config.forgetting != 1.0:
            self._monotone = False  # tempering raises log-weights toward the prior

    def exclude(self, q_or_index) -> None:
        """Exclude the candidates within ``min_distance`` of a query without an outcome.

        For a query that was proposed but never attempted (e.g. a target the robot could
        not present): later picks keep their distance from it as from an observed query;
        the posterior is unchanged. Same arguments and errors as :meth:`update`.
        """
        index, q, _ = self._resolve(q_or_index, need_field=False)
        self._path = None  # the policy tree assumed only observed queries
        self._exclude(index, q)

    def _exclude(self, index: int | None, q: np.ndarray) -> None:
        if index is not None:
            self._eligible[self._nbrs[index]] = False
        else:
            qn = self.pool.space.normalize(q)
            self._eligible &= ~self.pool.near(qn, self.config.min_distance)

    def _resolve(self, q_or_index, need_field: bool = True
                 ) -> tuple[int | None, np.ndarray, np.ndarray | None]:
        pool = self.pool
        if isinstance(q_or_index, (int, np.integer)) and not isinstance(q_or_index, bool):
            j = int(q_or_index)
            if not 0 <= j < pool.size:
                raise ValueError(f"pool index {j} out of range [0, {pool.size})")
            return j, pool.configs[j].copy(), pool.FT[j]
        q = np.asarray(q_or_index, dtype=float)
        if q.shape != (pool.space.dim,):
            raise ValueError(f"q must be a pool index or a configuration of shape "
                             f"({pool.space.dim},); got {q_or_index!r}")
        q = pool.space.validate(q)
        j, f = self.locate(q, need_field)
        return j, q.copy(), f

    def locate(self, q: np.ndarray, need_field: bool = True) -> tuple[int | None, np.ndarray | None]:
        """A validated configuration ``q`` (dim,) in the pool: its candidate index and the
        bank's values there from the pool's table, or (None, the values evaluated at q)
        when q is no candidate (values None if not ``need_field``). With :meth:`tail_at`
        of that index, what :meth:`log_likelihood` needs at q."""
        pool = self.pool
        hit = np.flatnonzero(np.all(pool.configs == q, axis=1))
        if hit.size:
            return int(hit[0]), pool.FT[int(hit[0])]
        return None, pool.evaluate(q)[:, 0] if need_field else None

    # ----------------------------------------------------------- selection
    def select_queries(self, k: int = 1) -> np.ndarray:
        """Greedy batch of k pool indices maximising the gated acquisition (Eq. 12).

        Each pick is the best candidate at least ``min_distance`` (normalised units) from
        every earlier query and every earlier pick of the batch; the posterior is not
        updated between picks. Fallbacks: if no eligible candidate passes the gate the
        gate is dropped for that pick; if no candidate is eligible the distance
        constraint is dropped (a batch never repeats a candidate). Scores within 1e-12
        nats of the best count as tied and the lowest pool index wins, so rounding noise
        never decides (both engines follow this rule).
        """
        if int(k) != k or not 1 <= k <= self.pool.size:
            raise ValueError(f"k must be an integer in [1, {self.pool.size}]; got {k!r}")
        if k == 1 and self._path is not None and self._path in self._tree:
            j = self._tree[self._path]
            self._last = SelectionInfo(index=j, from_tree=True)
            return np.asarray([j], dtype=np.int64)
        return self._select(int(k))

    def _select(self, k: int) -> np.ndarray:
        self._sync()
        with _blas_threads(self.config.blas_threads) as outer:
            self._engine.threads = outer
            return self._select_unlimited(k)

    def _select_unlimited(self, k: int) -> np.ndarray:
        self._sync()
        if k == 1:
            mask = self._eligible if self._eligible.any() else np.ones(self.pool.size, dtype=bool)
            j = self._engine.argmax(mask)
            self._last = getattr(self._engine, "last", None) or SelectionInfo(index=j)
            return np.asarray([j], dtype=np.int64)
        eligible = self._eligible.copy()
        picked = np.zeros(self.pool.size, dtype=bool)
        out = []
        for _ in range(k):
            mask = eligible & ~picked
            if not mask.any():
                mask = ~picked
            j = self._engine.argmax(mask)
            out.append(j)
            picked[j] = True
            eligible[self._nbrs[j]] = False
        self._last = getattr(self._engine, "last", None) or SelectionInfo(index=out[-1])
        return np.asarray(out, dtype=np.int64)

    def next_query(self) -> tuple[int, np.ndarray]:
        """The next query: (pool index, configuration (4,) [rad])."""
        j = int(self.select_queries(1)[0])
        return j, self.pool.configs[j].copy()

    def acquisition_scores(self) -> np.ndarray:
        """(M,) gated acquisition scores on the pool from the definition (-inf = excluded)."""
        st = self._pool_stats(bald=self.config.acquisition == "bald")
        return _acquisition(st["p"], st["f"], st.get("e"), self._eligible, self.config)

    # ------------------------------------------------------- posterior summaries
    def predictive(self, q=None) -> np.ndarray:
        """p_bar of Eq. (11) on the pool (M,), or at configurations q (k, 4) via field_fn."""
        if q is None:
            return self._pool_stats()["p"]
        w = self.weights
        return w @ expit(_scaled(self.pool.evaluate(q), self.config.gamma))

    def mean_field(self, q=None) -> np.ndarray:
        """Posterior mean field f_bar = sum_i w_i f_i (Sec. III-C), pool (M,) or at q (k,)."""
        if q is None:
            return self._pool_stats()["f"]
        return self.weights @ self.pool.evaluate(q)

    def field_variance(self, q=None) -> np.ndarray:
        """Posterior variance of f, sum_i w_i (f_i - f_bar)^2, pool (M,) or at q (k,)."""
        if q is None:
            return self._pool_stats(var=True)["var"]
        f = self.pool.evaluate(q)
        w = self.weights
        fb = w @ f
        return np.maximum(w @ (f - fb) ** 2, 0.0)

    def lower_bound(self, level: float = 0.05, q=None) -> np.ndarray:
        """Lower credible bound of f: the posterior ``level``-quantile of f(q) (pool or q).

        The quantile of the categorical posterior: the smallest value t among the f_i(q)
        with sum_{i: f_i(q) <= t} w_i >= level, so P(f(q) < bound) < level under the
        belief. On the pool, embeddings carrying less than 1e-15 of the mass in total are
        left out (the level is exact to that amount). Cost O(M n log n) for n embeddings
        with non-negligible weight.
        """
        if not (np.isfinite(level) and 0 < level < 1):
            raise ValueError(f"level must be in (0, 1); got {level!r}")
        w = np.exp(self._l - self._l.max())
        z = w.sum()
        if q is None:
            rows = _active_rows(w, z)
            vals = self.pool.FT  # (M, N), rows picked per chunk
        else:
            rows = np.arange(w.size)
            vals = self.pool.evaluate(q).T  # (k, N)
        wr = w[rows] / z
        out = np.empty(vals.shape[0])
        for s in range(0, vals.shape[0], 256):
            v = vals[s:s + 256][:, rows].astype(np.float64)
            order = np.argsort(v, axis=1, kind="stable")
            cum = np.cumsum(wr[order], axis=1)
            k = np.minimum((cum < level).sum(axis=1), v.shape[1] - 1)
            idx = np.take_along_axis(order, k[:, None], axis=1)
            out[s:s + 256] = np.take_along_axis(v, idx, axis=1)[:, 0]
        return out

    def _pool_stats(self, *, bald: bool = False, var: bool = False) -> dict[str, np.ndarray]:
        w = np.exp(self._l - self._l.max())
        z = float(w.sum())
        rows = _active_rows(w, z)
        return _exact_columns(self.pool.FT, np.arange(self.pool.size), w, z, self.config.gamma,
                              rows=None if rows.size == w.size else rows, bald=bald, var=var,
                              lapse=self.config.lapse, lapse_mode=self.config.lapse_mode)

    def engine_state(self):
        """The selection engine's carried-over work (the fast engine's compact-table rows,
        ski-rental count and cost estimate; None for the dense engine): a small value.

        After :meth:`reset`, picks, :meth:`predictive_estimate` and selection diagnostics
        are a function of the log-weights, the exclusions and this state, so a Drake
        system that keeps it in its Context (and puts it back with
        :meth:`set_engine_state` before each use) computes from its Context alone.
        """
        return self._engine.speed_state()

    def set_engine_state(self, state) -> None:
        """Continue from an :meth:`engine_state` (the next query re-syncs the engine)."""
        self._engine.set_speed_state(state)
        self._synced = self._monotone = False

    def predictive_estimate(self) -> tuple[np.ndarray, float]:
        """The engine's own p_bar on the pool and a rigorous bound on its error.

        Returns (p (M,), bound) with |p - p_bar| <= bound for every candidate: the fast
        engine's bulk estimate (no O(N M) work), or the dense engine's float64 values with
        bound 0. Cheaper than :meth:`predictive`, which evaluates the definition.
        """
        self._sync()
        return self._engine.predictive_estimate()

    def _sync(self) -> None:
        if not self._synced:
            with _blas_threads(self.config.blas_threads) as outer:
                self._engine.threads = outer
                self._engine.sync(self._l, self._monotone)
            self._synced = self._monotone = True


def _check_outcome(y) -> int:
    if isinstance(y, (bool, np.bool_)):
        return int(y)
    try:
        v = float(y)
    except (TypeError, ValueError):
        raise ValueError(f"y must be 0 or 1; got {y!r}") from None
    if v not in (0.0, 1.0):
        raise ValueError(f"y must be 0 or 1; got {y!r}")
    return int(v)
