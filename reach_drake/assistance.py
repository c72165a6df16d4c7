"""Assistance from the reachability posterior (paper Sec. V-D, VI-D): the gain, task-space
reachability of an item and the placement policies of the studies. Pure (no pydrake).

API changes: none so far (the API is the one agreed in the assist brief: ``person`` is the
person's :class:`~reach_drake.body.HumanBody`, which the robot knows; ``table`` a
:class:`Table`).

Estimates. The belief is a categorical posterior over a bank of fields (belief.py); its
members' field values are tabulated on the candidate pool only, so at an arbitrary
configuration the estimate needs the members' field parameters.
:class:`PosteriorField` holds a FieldParams batch and weights (build it with
:meth:`PosteriorField.from_weights` from the bank's parameters -- ``model.decode()``,
plus any reference fits appended to the bank, in the bank's row order -- and the
belief's weights; only the members carrying ``mass`` = 0.999 of the posterior are kept,
:func:`reach_drake.envelopes.top_mass`, as the posterior occupancy does). It gives

* ``mean(q)`` = f_bar(q) = sum_i w_i f_i(q) (Sec. III-C; Eq. 15's f_bar),
* ``quantile(q, level)``: the posterior ``level``-quantile of f(q) (the rule of
  :meth:`reach_drake.belief.Belief.lower_bound`), a lower credible bound,
* ``p_reach(q)`` = sum_i w_i sigmoid(f_i(q) / gamma) (Eq. 11).

:class:`KnownField` wraps one field callable (all three statistics from it: a point
estimate, e.g. the truth, for tests and oracles); :class:`Shifted` adds a constant bias
to any estimate (the under- and over-predicting conditions).

Task-space reachability (:func:`predicted_reachable`). A hand position p is predicted
reachable when some arm configuration with the hand at p has statistic(q) >= 0. The set
of such configurations is one-dimensional (the elbow's swivel about the shoulder-hand
line; :func:`reach_drake.body.hand_ik` gives it in closed form); it is swept at
``n_swivel`` angles (default 36, every 10 deg; x 2 Euler branches x 2 elbow signs, of
which the ones inside the joint space count) and the statistic is evaluated for all
points and rows in one vectorised call. The score of p is the best row's statistic, so a
window of reachable swivel narrower than the step can be missed (a conservative error).
Cost: O(K n_swivel B) field evaluations for K points and B members (``reach-drake
bench assistance`` measures it; numbers in the README). A broad posterior keeps many
members (after 20 active queries, 1,000-2,000 of the shipped 10,000 carry 0.999 of the
mass), so a study should cap them with ``PosteriorField.from_weights(...,
max_members=500)``, which the benchmark shows moves the placements by millimetres.

Policies (:func:`plan_placement`), for an item whose hand goal (grasp point) is at
``item_p_W``; targets keep the item's height and stay on the table top (``table``):

* ``just_right``: leave the item where it is if it is predicted reachable (posterior
  mean); otherwise move it along the straight segment item -> comfortable spot to the
  first predicted-reachable point (a 10-point sweep, then two 8-point sub-sweeps of the
  bracket: ~1.2 mm on a 1 m segment), then ``inset_m`` (2 cm) further along the segment -- just inside the
  estimated boundary, so the person still makes the final effort; the inset absorbs the
  placement error of the robot (about 1 cm). If the comfortable spot itself is not
  predicted reachable, the nearest predicted-reachable point of a 5 cm grid on the table
  is used, else the comfortable spot.
* ``always_help``: always move the item to the comfortable spot.
* ``under_predict`` / ``over_predict``: just-right's rule on the posterior mean biased
  inward / outward: f_bar(q) - b and f_bar(q) + b with b = :data:`DEFAULT_BIAS` = 0.2 rad
  (11.5 deg of joint-space distance to the boundary). b = 4 gamma (gamma = 0.05 rad, the
  outcome model's softness): the biased boundary sits where the unbiased model predicts
  success with probability sigmoid(+-4) = 0.98 / 0.02, so under-predict moves items the
  estimate says are nearly surely reachable (over-assistance) and over-predict leaves
  items it says nearly surely fail (under-assistance). At the arm's ~0.3 m lever arms
  0.2 rad moves the hand by roughly 5-10 cm.
* ``conservative`` (beyond the paper, which leaves lower credible bounds to future work,
  Sec. V-D): just-right's rule on the lower credible bound, the posterior
  :data:`DEFAULT_LOWER_LEVEL` = 0.2 quantile of f.

The comfortable spot (:func:`comfortable_spot`) is in front of the shoulder at the
item's height, at a horizontal distance of 0.55 of the arm's reach (shoulder to palm
centre) -- elbow well bent, hand low -- moved onto the table if it falls short of the
near edge.
"""

from dataclasses import dataclass, field
from typing import Callable, NamedTuple

import numpy as np
from scipy.special import expit

from . import field as field_module
from .body import DEFAULT_BODY, P_WSHOULDER, P_WTABLE, TABLE_TOP_SIZE, HumanBody, hand_ik

POLICIES = ("just_right", "always_help", "under_predict", "over_predict", "conservative")
"""The placement policies (the study's four conditions and the conservative fifth)."""

DEFAULT_GAMMA = 0.05
"""gamma of the outcome model [rad] (``BeliefConfig().gamma``; a test keeps them equal)."""

DEFAULT_GAMMA_ASSIST = DEFAULT_GAMMA
"""gamma_assist of Eq. 15 [rad]. The paper gives no value; the outcome model's softness
makes alpha(q) = 1 - sigmoid(f_bar / gamma), the point-estimate probability of failing."""

DEFAULT_BIAS = 4 * DEFAULT_GAMMA
"""Bias b [rad of field value] of the under-/over-predicting estimates (module docstring)."""

DEFAULT_LOWER_LEVEL = 0.2
"""Posterior quantile of the conservative policy's lower credible bound."""

DEFAULT_N_SWIVEL = 36
"""Swivel samples per task-space point in :func:`predicted_reachable` (every 10 deg)."""

STATISTICS = ("mean", "lower")


# ---------------------------------------------------------------------------- gain
def assistance_gain(f_bar, gamma_assist: float = DEFAULT_GAMMA_ASSIST) -> np.ndarray:
    """Eq. 15: alpha = sigmoid(-f_bar / gamma_assist), elementwise; ~0 where predicted
    reachable (f_bar >> 0), ~1 where predicted infeasible."""
    if not (np.isfinite(gamma_assist) and gamma_assist > 0):
        raise ValueError(f"gamma_assist must be a positive number [rad]; got {gamma_assist!r}")
    return expit(-np.asarray(f_bar, dtype=float) / gamma_assist)


# ----------------------------------------------------------------------- estimates
def _check_level(level: float) -> float:
    if not (np.isfinite(level) and 0 < level < 1):
        raise ValueError(f"level must be in (0, 1); got {level!r}")
    return float(level)


def _as_q(q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.ndim == 1:
        q = q[None]
    if q.ndim != 2 or q.shape[1] != 4:
        raise ValueError(f"q must have shape (M, 4); got {q.shape}")
    return q


def weighted_quantile(values: np.ndarray, weights: np.ndarray, level: float) -> np.ndarray:
    """Per column of ``values`` (B, M): the smallest value t among the B entries with
    sum_{i: v_i <= t} w_i >= level (``weights`` (B,) normalised) -> (M,)."""
    order = np.argsort(values, axis=0, kind="stable")
    cum = np.cumsum(weights[order], axis=0)
    k = np.minimum((cum < level - 1e-12).sum(axis=0), values.shape[0] - 1)
    idx = np.take_along_axis(order, k[None], axis=0)
    return np.take_along_axis(values, idx, axis=0)[0]


class Estimate:
    """What the policies read: f statistics at configurations q (M, 4) -> (M,)."""

    gamma: float = DEFAULT_GAMMA

    def mean(self, q) -> np.ndarray:
        raise NotImplementedError

    def quantile(self, q, level: float) -> np.ndarray:
        raise NotImplementedError

    def p_reach(self, q) -> np.ndarray:
        raise NotImplementedError

    def score(self, q, statistic: str = "mean", level: float = DEFAULT_LOWER_LEVEL) -> np.ndarray:
        """``mean(q)`` or ``quantile(q, level)`` (``statistic`` "mean" or "lower")."""
        if statistic == "mean":
            return self.mean(q)
        if statistic == "lower":
            return self.quantile(q, level)
        raise ValueError(f"statistic must be one of {STATISTICS}; got {statistic!r}")


class PosteriorField(Estimate):
    """The posterior over fields as weights on a FieldParams batch (module docstring).

    Args:
        params: a FieldParams batch of B members.
        weights: (B,) nonnegative weights (normalised here; at least one positive).
        gamma: outcome softness of ``p_reach`` [rad].
    Attributes:
        members: indices of the members in the bank they came from (``from_weights``),
            else ``arange(B)``.
        dropped_mass: posterior mass left out by ``from_weights`` (0 otherwise).
    """

    def __init__(self, params: field_module.FieldParams, weights, *, gamma: float = DEFAULT_GAMMA):
        if not isinstance(params, field_module.FieldParams) or len(params.batch_shape) != 1:
            raise ValueError("params must be a FieldParams batch (B members)")
        w = np.asarray(weights, dtype=float).reshape(-1)
        if w.shape != params.batch_shape:
            raise ValueError(f"weights must have shape {params.batch_shape}; got {w.shape}")
        if not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
            raise ValueError("weights must be finite, >= 0 and not all zero")
        if not (np.isfinite(gamma) and gamma > 0):
            raise ValueError(f"gamma must be positive [rad]; got {gamma!r}")
        self.params = params
        self.weights = w / w.sum()
        self.gamma = float(gamma)
        self.members = np.arange(w.size)
        self.dropped_mass = 0.0

    @classmethod
    def from_weights(cls, bank_params: field_module.FieldParams, weights, *, mass: float = 0.999,
                     max_members: int | None = None, gamma: float = DEFAULT_GAMMA) -> "PosteriorField":
        """The members of ``bank_params`` (B_bank fields, the belief's bank in row order)
        that carry ``mass`` of the posterior ``weights`` (B_bank,), renormalised.

        ``max_members`` caps their number (the highest weights are kept; the mass left
        out is ``dropped_mass``): the cost of every statistic is proportional to it. A
        broad posterior (e.g. 20 queries) can keep thousands of the 10,000 members.
        """
        from .envelopes import top_mass

        w = np.asarray(weights, dtype=float).reshape(-1)
        if w.shape != bank_params.batch_shape:
            raise ValueError(f"weights must have one entry per bank member {bank_params.batch_shape}; "
                             f"got {w.shape}")
        if not (0 < mass <= 1):
            raise ValueError(f"mass must be in (0, 1]; got {mass!r}")
        top = top_mass(w, mass)  # highest weight first
        if max_members is not None:
            if int(max_members) < 1:
                raise ValueError(f"max_members must be >= 1 or None; got {max_members!r}")
            top = top[: int(max_members)]
        top = np.sort(top)
        out = cls(bank_params[top], w[top], gamma=gamma)
        out.members = top
        out.dropped_mass = float(max(1.0 - w[top].sum() / w.sum(), 0.0))
        return out

    @classmethod
    def from_belief(cls, belief, bank_params: field_module.FieldParams, **kwargs) -> "PosteriorField":
        """:meth:`from_weights` with a :class:`~reach_drake.belief.Belief`'s weights;
        ``bank_params`` are its pool's N fields in row order."""
        if bank_params.batch_shape != (belief.pool.n_fields,):
            raise ValueError(f"bank_params must hold the belief's {belief.pool.n_fields} fields; "
                             f"got batch {bank_params.batch_shape}")
        return cls.from_weights(bank_params, belief.weights, gamma=belief.config.gamma, **kwargs)

    def values(self, q) -> np.ndarray:
        """(B, M) member field values at q (M, 4).

        Large batches (B M >= 20,000) use :func:`reach_drake.field.evaluate_bank` (float32,
        agrees with :func:`~reach_drake.field.evaluate` to ~1e-5 rad and ~10x faster; one
        torch thread), small ones the float64 :func:`~reach_drake.field.evaluate`."""
        q = _as_q(q)
        if self.weights.size * q.shape[0] >= 20_000:
            # one torch thread: these products are small, and on a shared machine a second
            # thread mostly waits (the bench ran ~20x slower with 2 threads under load)
            return field_module.evaluate_bank(self.params, q, threads=1).astype(np.float64)
        return field_module.evaluate(self.params, q)

    def mean(self, q) -> np.ndarray:
        return self.weights @ self.values(q)

    def quantile(self, q, level: float) -> np.ndarray:
        return weighted_quantile(self.values(q), self.weights, _check_level(level))

    def p_reach(self, q) -> np.ndarray:
        return self.weights @ expit(self.values(q) / self.gamma)

    def score(self, q, statistic: str = "mean", level: float = DEFAULT_LOWER_LEVEL) -> np.ndarray:
        if statistic not in STATISTICS:
            raise ValueError(f"statistic must be one of {STATISTICS}; got {statistic!r}")
        return super().score(q, statistic, level)


class KnownField(Estimate):
    """A point estimate: one field ``f(q (M, 4)) -> (M,)``; every quantile is f itself."""

    def __init__(self, f: Callable[[np.ndarray], np.ndarray], *, gamma: float = DEFAULT_GAMMA):
        if not callable(f):
            raise TypeError(f"f must be callable (M, 4) -> (M,); got {type(f).__name__}")
        self.f, self.gamma = f, float(gamma)

    def mean(self, q) -> np.ndarray:
        return np.asarray(self.f(_as_q(q)), dtype=float)

    def quantile(self, q, level: float) -> np.ndarray:
        _check_level(level)
        return self.mean(q)

    def p_reach(self, q) -> np.ndarray:
        return expit(self.mean(q) / self.gamma)


class Shifted(Estimate):
    """``estimate`` with every field value shifted by ``bias`` [rad] (f + bias)."""

    def __init__(self, estimate: Estimate, bias: float):
        if not isinstance(estimate, Estimate):
            raise TypeError(f"estimate must be an Estimate; got {type(estimate).__name__}")
        if not np.isfinite(bias):
            raise ValueError(f"bias must be finite [rad]; got {bias!r}")
        self.estimate, self.bias, self.gamma = estimate, float(bias), estimate.gamma

    def mean(self, q) -> np.ndarray:
        return self.estimate.mean(q) + self.bias

    def quantile(self, q, level: float) -> np.ndarray:
        return self.estimate.quantile(q, level) + self.bias

    def p_reach(self, q) -> np.ndarray:
        if isinstance(self.estimate, PosteriorField):
            est = self.estimate
            return est.weights @ expit((est.values(q) + self.bias) / self.gamma)
        return expit(self.mean(q) / self.gamma)


# -------------------------------------------------------------- task-space reach
def predicted_reachable(p_W, estimate: Estimate, *, statistic: str = "mean",
                        level: float = DEFAULT_LOWER_LEVEL, body: HumanBody = DEFAULT_BODY,
                        n_swivel: int = DEFAULT_N_SWIVEL) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Whether hand positions p_W (K, 3) are predicted reachable (module docstring).

    Returns:
        ``(reachable (K,) bool, best_q (K, 4), score (K,))``: score is the best statistic
        over the IK configurations at each point (-inf and best_q NaN where the arm cannot
        put the hand there inside the joint space); reachable = score >= 0.
    """
    p_W = np.asarray(p_W, dtype=float)
    if p_W.ndim == 1:
        p_W = p_W[None]
    if p_W.ndim != 2 or p_W.shape[1] != 3:
        raise ValueError(f"p_W must have shape (K, 3); got {p_W.shape}")
    rows, owner = [], []
    for k, p in enumerate(p_W):
        q, valid = hand_ik(p, body=body, n_swivel=n_swivel)
        rows.append(q[valid])
        owner.append(np.full(int(valid.sum()), k))
    K = p_W.shape[0]
    score = np.full(K, -np.inf)
    best_q = np.full((K, 4), np.nan)
    q_all = np.concatenate(rows) if rows else np.zeros((0, 4))
    if q_all.shape[0]:
        own = np.concatenate(owner)
        s = np.asarray(estimate.score(q_all, statistic, level), dtype=float)
        order = np.lexsort((-s, own))  # by owner, best score first
        first = np.ones(order.size, dtype=bool)
        first[1:] = own[order][1:] != own[order][:-1]
        pick = order[first]
        score[own[pick]] = s[pick]
        best_q[own[pick]] = q_all[pick]
    return score >= 0.0, best_q, score


# ------------------------------------------------------------------- workspace
@dataclass(frozen=True)
class Table:
    """Where items may be put: the table top's rectangle less ``margin`` [m] on each side.

    Attributes:
        center_xy: table-top centre in W [m] (default :data:`~reach_drake.body.P_WTABLE`).
        size_xy: table-top extent along x and y [m] (default
            :data:`~reach_drake.body.TABLE_TOP_SIZE`).
        margin: distance kept from the edges [m] (items have a footprint).
    """

    center_xy: tuple = field(default_factory=lambda: tuple(P_WTABLE[:2].tolist()))
    size_xy: tuple = field(default_factory=lambda: tuple(TABLE_TOP_SIZE))
    margin: float = 0.05

    @property
    def lower(self) -> np.ndarray:
        return np.asarray(self.center_xy) - np.asarray(self.size_xy) / 2 + self.margin

    @property
    def upper(self) -> np.ndarray:
        return np.asarray(self.center_xy) + np.asarray(self.size_xy) / 2 - self.margin

    def contains(self, p_W) -> np.ndarray:
        """Whether points (K, 3) lie over the usable rectangle (x, y only)."""
        xy = np.atleast_2d(np.asarray(p_W, dtype=float))[:, :2]
        return np.all((xy >= self.lower - 1e-9) & (xy <= self.upper + 1e-9), axis=1)

    def clip(self, p_W) -> np.ndarray:
        """p_W (3,) moved onto the usable rectangle (height kept)."""
        p = np.array(p_W, dtype=float)
        p[:2] = np.clip(p[:2], self.lower, self.upper)
        return p

    def grid(self, z: float, step: float = 0.05) -> np.ndarray:
        """(G, 3) points of a ``step`` grid over the usable rectangle at height z."""
        xs = np.arange(self.lower[0], self.upper[0] + 1e-9, step)
        ys = np.arange(self.lower[1], self.upper[1] + 1e-9, step)
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        return np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, float(z))])


DEFAULT_TABLE = Table()


def comfortable_spot(z: float, *, body: HumanBody = DEFAULT_BODY, table: Table = DEFAULT_TABLE,
                     fraction: float = 0.55) -> np.ndarray:
    """A spot near the person at height z: in front of the shoulder at a horizontal
    distance of ``fraction`` of the arm's reach (shoulder to palm centre), on the table."""
    reach = body.upper_arm_length + body.forearm_length + body.p_WristHand
    p = np.array([P_WSHOULDER[0] + fraction * reach, P_WSHOULDER[1], float(z)])
    return table.clip(p)


# --------------------------------------------------------------------- policies
class Placement(NamedTuple):
    """A policy's decision for one item.

    Attributes:
        move: whether the robot moves the item.
        target_p_W: (3,) where the item's hand goal ends up (the item's own position when
            not moved).
        reason: one line saying why.
        policy: the policy name.
        predicted_reachable: the policy's own estimate says the final spot is reachable.
        score_item, score_target: the policy's statistic (best over the IK set) at the
            item's position and at the final spot [rad].
        q_target: (4,) the best-scoring arm configuration at the final spot (NaN if none).
    """

    move: bool
    target_p_W: np.ndarray
    reason: str
    policy: str
    predicted_reachable: bool
    score_item: float
    score_target: float
    q_target: np.ndarray


def policy_estimate(policy: str, estimate: Estimate, *, bias: float = DEFAULT_BIAS,
                    level: float = DEFAULT_LOWER_LEVEL) -> tuple[Estimate, str]:
    """The estimate and statistic a policy reads: (estimate, "mean" | "lower")."""
    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {POLICIES}; got {policy!r}")
    if policy == "under_predict":
        return Shifted(estimate, -abs(bias)), "mean"
    if policy == "over_predict":
        return Shifted(estimate, abs(bias)), "mean"
    if policy == "conservative":
        return estimate, "lower"
    return estimate, "mean"


def plan_placement(policy: str, item_p_W, estimate: Estimate, *, person: HumanBody = DEFAULT_BODY,
                   table: Table = DEFAULT_TABLE, comfort_p_W=None, bias: float = DEFAULT_BIAS,
                   level: float = DEFAULT_LOWER_LEVEL, n_swivel: int = DEFAULT_N_SWIVEL,
                   inset_m: float = 0.02, sweep: int = 10, refine_points: int = 8,
                   refine_rounds: int = 2, grid_step: float = 0.05) -> Placement:
    """Where ``policy`` puts the item whose hand goal is at ``item_p_W`` (module docstring).

    Args:
        policy: one of :data:`POLICIES`.
        item_p_W: (3,) the item's hand goal (grasp point) in W [m].
        estimate: the posterior (:class:`PosteriorField`) or another :class:`Estimate`.
        person: the person's body (for the arm's IK).
        table: where items may be put.
        comfort_p_W: the comfortable spot (default :func:`comfortable_spot` at the item's
            height).
        bias: b of under-/over-predict [rad]; level: the conservative quantile.
        n_swivel: swivel samples per point; inset_m: distance moved past the estimated
            boundary toward the comfortable spot [m]; sweep, bisections: the boundary
            search along the segment (a ``sweep``-point sweep, then ``refine_rounds``
            sub-sweeps of ``refine_points`` points in the bracket: 1/(10 x 9 x 9) of the
            segment, ~1.2 mm on 1 m, in 1 + 3 batched calls); grid_step: the fallback grid
            on the table [m].
    """
    item = np.asarray(item_p_W, dtype=float).reshape(-1)
    if item.shape != (3,) or not np.all(np.isfinite(item)):
        raise ValueError(f"item_p_W must be a finite 3-vector [m]; got {np.asarray(item_p_W).tolist()}")
    if not (np.isfinite(inset_m) and inset_m >= 0):
        raise ValueError(f"inset_m must be >= 0 [m]; got {inset_m!r}")
    est, statistic = policy_estimate(policy, estimate, bias=bias, level=level)
    comfort = comfortable_spot(item[2], body=person, table=table) if comfort_p_W is None \
        else np.asarray(comfort_p_W, dtype=float).reshape(3)

    def judge(points):
        return predicted_reachable(np.atleast_2d(points), est, statistic=statistic, level=level,
                                   body=person, n_swivel=n_swivel)

    ok_item, q_item, s_item = judge(item)
    s_item0 = float(s_item[0])

    def done(move, target, reason):
        if move:
            ok, q, s = judge(target)
            return Placement(True, np.asarray(target, dtype=float), reason, policy, bool(ok[0]),
                             s_item0, float(s[0]), q[0])
        return Placement(False, item.copy(), reason, policy, bool(ok_item[0]), s_item0, s_item0, q_item[0])

    if policy == "always_help":
        return done(True, comfort, "always-help: brought to the comfortable spot")
    if ok_item[0]:
        return done(False, None, f"predicted reachable where it is ({statistic} f = {s_item0:+.3f} rad)")

    seg = comfort - item
    length = float(np.linalg.norm(seg))
    ts = np.linspace(0.0, 1.0, sweep + 1)[1:]
    ok_seg, _, _ = judge(item + ts[:, None] * seg)
    if ok_seg.any():
        i = int(np.argmax(ok_seg))
        lo, hi = (ts[i - 1] if i > 0 else 0.0), ts[i]
        for _ in range(refine_rounds):  # the first predicted-reachable point in (lo, hi]
            sub = np.linspace(lo, hi, refine_points + 2)[1:-1]
            ok_sub, _, _ = judge(item + sub[:, None] * seg)
            j = int(np.argmax(ok_sub)) if ok_sub.any() else sub.size
            lo, hi = (sub[j - 1] if j > 0 else lo), (sub[j] if j < sub.size else hi)
        t = min(1.0, hi + (inset_m / length if length > 0 else 0.0))
        target = table.clip(item + t * seg)
        return done(True, target, f"moved {t * length:.3f} m toward the person, just inside the "
                                  f"estimated boundary ({statistic})")
    grid = table.grid(item[2], grid_step)
    ok_grid, _, _ = judge(grid)
    if ok_grid.any():
        cand = grid[ok_grid]
        target = cand[np.argmin(np.linalg.norm(cand - item, axis=1))]
        return done(True, target, "no predicted-reachable spot toward the person: nearest "
                                  f"predicted-reachable spot on the table ({statistic})")
    return done(True, comfort, f"nothing on the table predicted reachable ({statistic}): "
                               "brought to the comfortable spot")
