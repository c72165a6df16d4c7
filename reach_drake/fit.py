"""Fitting the compositional field (paper Sec. IV-A, Eq. 4-6) to a target occupancy.

This is the "model capacity validation" of the paper (Sec. IV-A, Fig. 3 right): given a
reference envelope as a boolean occupancy on the n^4 grid of
:data:`reach_drake.space.SPACE`, find :class:`~reach_drake.field.FieldParams` whose
zero super-level set ``f >= 0`` matches it, and report the IoU.

Method (deterministic from ``seed``; every constant is in :class:`FitSettings`, chosen
once as general defaults and not tuned per envelope):

1. **Box.** The box starts at a robust per-joint extent of the occupied cells (the
   ``box_quantile`` and ``1 - box_quantile`` quantiles of their centres, widened by half a
   cell) and is refined alone by gradient descent (stage 3's loss, box parameters only).
   The box is the person's per-joint limits [l_i, u_i], so by default it stays inside the
   joint space Q (``box_in_space``), as every generated user's does
   (:mod:`reach_drake.population`): l = Q.lower + |a|, u = Q.upper - |b| (a side reflects
   off Q's wall instead of saturating there; a sigmoid map made sides that start on the
   wall, as they do for envelopes spanning a joint's whole range, nearly immovable).
   Without that constraint a fit may move the box's sides radians beyond Q (seen: lower
   bounds near -5 rad on every joint), where the box stops meaning joint limits and
   becomes a large constant that subtractive primitives carve into any shape -- which is
   how subtractive-only models matched both-sign ones in earlier versions.
2. **Greedy placement on residuals.** Primitives are placed one at a time where they
   raise the IoU most, measured exactly on the grid: a primitive on joint pair (i, j)
   adds the same value h(q_i, q_j) to every cell of the column (q_i, q_j, ., .), so with
   the columns' field values sorted once, a candidate's true and false positives follow
   by binary search. Candidates: every cell centre of the pair's plane x
   ``widths_cells`` x amplitudes at the ``flip_fractions`` quantiles of |f| over the
   cells the primitive is meant to fix (false positives for a negative, s = -1; false
   negatives for a positive, s = +1). Slots of
   :func:`~reach_drake.field.default_structure` are filled lazily-greedily, best gain
   first, each by the best candidate of its pair and sign; a slot with nothing to fix
   starts dormant (``DORMANT_AMPLITUDE``).
3. **Joint refinement.** Stages 2 and 3 alternate in rounds: six slots (one per joint
   pair's worth) are placed, then everything placed so far is refined for
   ``round_steps`` steps, and after the last round for ``steps`` steps. Growing the
   model this way fits better than placing all slots on the bare box at once (on the
   four learning-rom envelopes at 5 per pair, with the box free to leave Q, mean IoU
   of subtractive-only models rose from 0.953 to 0.969; both-sign models stayed at
   0.97). The loss is the soft IoU of ``sigmoid(f / tau)`` plus a small class-balanced
   logistic term (which keeps gradients at cells far on the wrong side) and a small L2
   penalty on amplitudes, minimised with Adam. ``tau`` anneals from ``tau_start`` to
   ``tau_end`` radians (early steps see far-away errors, late steps the boundary) and
   the learning rate from ``lr`` to ``lr_end``. Positivity is by parametrisation: box as in stage 1 (or
   centre +- softplus half-span without ``box_in_space``), weights = exp of a bounded
   log (``LOG_WEIGHT_BOUND``), amplitudes = softplus, scales = ``min_scale`` + softplus
   with ``min_scale`` half a grid cell (a primitive cannot shrink below the grid's
   resolution to fit single cells). The iterate with the best hard IoU (checked every
   ``eval_every`` steps) is kept.

The field is evaluated on the grid with the same separable structure as
:func:`reach_drake.field.evaluate_grid` (per-joint base terms, 2-D primitive planes),
in float64, so one step over all 65,536 grid points costs a few milliseconds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .envelopes import iou as occupancy_iou
from .field import DEFAULT_ALPHA, FieldParams, default_structure, occupancy_grid
from .space import DEFAULT_GRID_N, JOINT_PAIRS, NUM_JOINTS, SPACE, JointSpace


@dataclass(frozen=True)
class FitSettings:
    """Hyper-parameters of :func:`fit_occupancy` (general defaults, not tuned per target).

    Attributes:
        box_steps: Adam steps on the box alone (stage 1).
        steps: Adam steps on all parameters after the last placement round (stage 3).
        round_steps: Adam steps after each earlier placement round; 0 places every
            primitive in one round.
        lr, lr_end: Adam learning rate at the first and last step, annealed
            geometrically (parameters are radians or log-radians, O(1)).
        tau_start, tau_end: logistic temperature [rad], annealed geometrically.
        amplitude_l2: weight of the mean squared amplitude [1/rad^2].
        logistic_weight: weight of the class-balanced logistic term next to the soft IoU.
        box_quantile: robust extent of the occupied cells for the initial box.
        widths_cells: candidate primitive widths (scale) in grid cells, for placement.
        flip_fractions: candidate amplitudes for placement, as quantiles of |f| over the
            misclassified cells a primitive is meant to fix.
        min_scale_cells: smallest primitive scale, in grid cells.
        eval_every: steps between hard-IoU checks (the best iterate is returned).
        box_in_space: keep the fitted box inside the joint space Q (see the module
            docstring, "Box"); False lets its sides go anywhere, as in earlier versions.
        distance_weight: weight [1/rad^2] of the mean squared difference between f and the
            target's signed distance (:func:`signed_distance`). 0 fits the zero level set
            only, and away from it |f| is free (fits of real envelopes reach |f| of
            several radians); > 0 also makes f distance-like, as the observation model
            sigmoid(f / gamma) of the belief assumes (used for reference users).
    """

    box_steps: int = 200
    steps: int = 1500
    round_steps: int = 300
    lr: float = 0.05
    lr_end: float = 0.005
    tau_start: float = 0.2
    tau_end: float = 0.02
    amplitude_l2: float = 1e-4
    logistic_weight: float = 0.1
    box_quantile: float = 0.005
    widths_cells: tuple[float, ...] = (1.0, 2.0, 4.0)
    flip_fractions: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0)
    min_scale_cells: float = 0.5
    eval_every: int = 25
    box_in_space: bool = True
    distance_weight: float = 0.0

    def __post_init__(self):
        for name in ("box_steps", "steps", "round_steps", "eval_every"):
            v = getattr(self, name)
            if int(v) != v or v < 0 or (name == "eval_every" and v < 1):
                raise ValueError(
                    f"{name} must be a non-negative integer (eval_every >= 1); got {v!r}")
        for name in ("lr", "lr_end", "tau_start", "tau_end", "min_scale_cells"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number; got {v!r}")
        if not 0 <= self.box_quantile < 0.5:
            raise ValueError(f"box_quantile must be in [0, 0.5); got {self.box_quantile}")
        if not (np.isfinite(self.distance_weight) and self.distance_weight >= 0):
            raise ValueError(f"distance_weight must be >= 0; got {self.distance_weight!r}")
        if self.amplitude_l2 < 0:
            raise ValueError(f"amplitude_l2 must be >= 0; got {self.amplitude_l2}")
        if not self.widths_cells or min(self.widths_cells) <= 0:
            raise ValueError(f"widths_cells must be positive; got {self.widths_cells}")
        if not self.flip_fractions or not all(0 < x <= 1 for x in self.flip_fractions):
            raise ValueError(f"flip_fractions must be in (0, 1]; got {self.flip_fractions}")


@dataclass
class FitResult:
    """Outcome of :func:`fit_occupancy`.

    Attributes:
        params: the fitted field.
        iou: IoU of ``occupancy_grid(params, n)`` against the target.
        iou_box: IoU of the box alone after stage 1 (the 0-primitive baseline).
        wall_time_s: time the fit took.
    """

    params: FieldParams
    iou: float
    iou_box: float
    wall_time_s: float


def both_signs_split(per_pair: int) -> int:
    """Negatives per pair for the "both signs" variant: ``round(0.6 * per_pair)``.

    Reproduces the paper's 3 negative / 2 positive at 5 per pair (Sec. IV-A) and leaves
    at least one positive once there are two primitives per pair: 0->0, 1->1, 2->1,
    3->2, 4->2, 5->3 (at 1 per pair "both" is a single negative, like subtractive-only).
    """
    if int(per_pair) != per_pair or per_pair < 0:
        raise ValueError(f"per_pair must be a non-negative integer; got {per_pair!r}")
    return int(round(0.6 * per_pair))


# ------------------------------------------------------------------ torch field
LOG_WEIGHT_BOUND = float(np.log(4.0))
"""Fitted weights w_i stay in [1/4, 4] (smoothly, w = exp(b tanh(r / b))). The zero
crossing of w_i (u_i - q_i) is u_i whatever w_i, so w_i only shapes the soft corners.
The bound also keeps :func:`reach_drake.field.occupancy_grid`, which scores the fit,
exact: its single shift per field underflows when one joint's term is far below the
others (e.g. w = 30 on a small box gives errors of several radians)."""


def _bounded_log_weight_inverse(w: np.ndarray) -> np.ndarray:
    b = LOG_WEIGHT_BOUND
    return b * np.arctanh(np.clip(np.log(w) / b, -0.999, 0.999))


def _inv_softplus(y: np.ndarray) -> np.ndarray:
    y = np.asarray(y, dtype=float)
    return y + np.log(-np.expm1(-y))


class _GridField:
    """Differentiable field on the n^4 grid with unconstrained parameters."""

    def __init__(self, init: FieldParams, n: int, space: JointSpace, min_scale: np.ndarray,
                 active: np.ndarray | None = None, box_in_space: bool = False):
        import torch

        t = lambda a: torch.tensor(np.asarray(a, dtype=float), dtype=torch.float64)  # noqa: E731
        self.torch = torch
        self.n = n
        self.alpha = init.alpha
        self.pairs = init.pairs
        self.signs = t(init.signs)
        # inactive slots (not placed yet) contribute nothing and get zero gradients
        self.active = t(np.ones(len(init.signs)) if active is None else active)
        self.axes = t(np.stack(space.grid_axes(n)))  # (4, n)
        self.min_scale = t(min_scale)
        self.box_in_space = box_in_space
        self.q_lower, self.q_upper = t(space.lower), t(space.upper)
        self.groups = [np.flatnonzero((init.pairs[:, 0] == i) & (init.pairs[:, 1] == j))
                       for i, j in JOINT_PAIRS]
        half = (init.upper - init.lower) / 2
        center = (init.upper + init.lower) / 2
        if box_in_space:  # lower = Q.lower + |a|, upper = Q.upper - |b| (see constrained())
            # (a side exactly on the wall starts 1e-9 rad inside: d|a|/da is 0 at a = 0)
            center = np.maximum(np.clip(init.lower, space.lower, space.upper) - space.lower, 1e-9)
            half = np.maximum(space.upper - np.clip(init.upper, space.lower, space.upper), 1e-9)
        raw_scale = _inv_softplus(np.maximum(init.scales - min_scale, 1e-6))
        self.raw = {
            "center": t(center),
            "half": t(half if box_in_space else _inv_softplus(half)),  # raw: see constrained()
            "logw": t(_bounded_log_weight_inverse(init.weights)),
            "centers": t(init.centers),
            "scales": t(raw_scale),
            "rotations": t(init.rotations),
            "amplitudes": t(_inv_softplus(np.maximum(init.amplitudes, 1e-6))),
        }
        for v in self.raw.values():
            v.requires_grad_(True)

    def constrained(self) -> dict:
        torch, b, r = self.torch, LOG_WEIGHT_BOUND, self.raw
        F = torch.nn.functional
        if self.box_in_space:
            # Each side reflects off Q's wall (|.|): no saturation at the wall, where real
            # envelopes often sit, so a side there can still move inward at full speed.
            span = self.q_upper - self.q_lower
            lo = self.q_lower + torch.minimum(r["center"].abs(), span)
            hi = self.q_upper - torch.minimum(r["half"].abs(), span)
            lower, upper = torch.minimum(lo, hi), torch.maximum(lo, hi)
        else:
            half = F.softplus(r["half"])
            lower, upper = r["center"] - half, r["center"] + half
        return {
            "lower": lower,
            "upper": upper,
            "weights": torch.exp(b * torch.tanh(r["logw"] / b)),
            "centers": r["centers"],
            "scales": self.min_scale + F.softplus(r["scales"]),
            "rotations": r["rotations"],
            "amplitudes": F.softplus(r["amplitudes"]),
        }

    def values(self, p: dict, *, with_primitives: bool = True):
        """Field on the grid, shape (n, n, n, n), C order like ``SPACE.grid``."""
        torch, a, n = self.torch, self.alpha, self.n
        x = self.axes
        inner = torch.stack([x - p["lower"][:, None],
                             p["weights"][:, None] * (p["upper"][:, None] - x)])
        h = -torch.logsumexp(-a * inner, dim=0) / a  # (4, n)
        e = -a * h
        # soft-min over the 4 joints as two stable pairwise log-sum-exps (exact)
        e01 = torch.logaddexp(e[0][:, None], e[1][None, :])  # (n, n)
        e23 = torch.logaddexp(e[2][:, None], e[3][None, :])
        f = -torch.logaddexp(e01[:, :, None, None], e23[None, None, :, :]) / a
        if not with_primitives or self.pairs.shape[0] == 0:
            return f
        pairs = self.pairs
        dx = x[pairs[:, 0]][:, :, None] - p["centers"][:, 0, None, None]  # (K, n, 1)
        dy = x[pairs[:, 1]][:, None, :] - p["centers"][:, 1, None, None]  # (K, 1, n)
        c = torch.cos(p["rotations"])[:, None, None]
        s = torch.sin(p["rotations"])[:, None, None]
        u = (c * dx + s * dy) / p["scales"][:, 0, None, None]
        v = (-s * dx + c * dy) / p["scales"][:, 1, None, None]
        amp = self.signs * self.active * p["amplitudes"]
        g = amp[:, None, None] * torch.exp(-(u**2 + v**2))  # (K, n, n)
        for (i, j), sel in zip(JOINT_PAIRS, self.groups):
            if sel.size:
                shape = [1] * NUM_JOINTS
                shape[i] = shape[j] = n
                f = f + g[sel].sum(dim=0).reshape(shape)
        return f

    def params(self, template: FieldParams) -> FieldParams:
        with self.torch.no_grad():
            p = {k: v.detach().numpy().copy() for k, v in self.constrained().items()}
        p["amplitudes"] = p["amplitudes"] * self.active.numpy()
        return FieldParams(signs=template.signs, pairs=template.pairs, alpha=template.alpha, **p)


# --------------------------------------------------------------------- fitting
def fit_occupancy(
    target,
    per_pair: int = 5,
    negative_per_pair: int = 3,
    *,
    init: FieldParams | None = None,
    n: int = DEFAULT_GRID_N,
    seed: int = 0,
    settings: FitSettings | None = None,
    alpha: float = DEFAULT_ALPHA,
    space: JointSpace = SPACE,
) -> FitResult:
    """Fit a compositional field with ``per_pair`` primitives per joint pair to ``target``.

    Args:
        target: boolean occupancy (n^4,) or (n, n, n, n) on ``space.grid(n)``.
        per_pair: primitives per joint pair (0 = box only).
        negative_per_pair: how many of them are subtractive (the rest additive); see
            :func:`~reach_drake.field.default_structure`.
        init: optional warm start, e.g. the fit with fewer primitives: its box and
            primitives are kept (each primitive goes to a slot of the same pair and
            sign, so every group of ``init`` must fit in the new structure), stage 1 is
            skipped and only the remaining slots are placed greedily. Placement only
            adds primitives that raise the IoU (the others start dormant, see
            ``DORMANT_AMPLITUDE``) and the best iterate is kept, so the result is as
            good as ``init`` or better (weights of ``init`` outside the fitted range
            ``LOG_WEIGHT_BOUND`` are clipped into it first).
        seed: breaks exact ties in the greedy placement; the fit is deterministic.
        settings: hyper-parameters (:class:`FitSettings` defaults if None).
        alpha: soft-min sharpness of the fitted field (not optimised; ignored with
            ``init``, whose alpha is kept).
    Returns:
        :class:`FitResult` with the fitted :class:`FieldParams` and its IoU, computed by
        :func:`reach_drake.field.occupancy_grid` against ``target``.
    Raises:
        ValueError: bad target shape, an empty target, a bad structure, or an ``init``
            that does not fit in it.

    Torch runs single-threaded here (restored afterwards): the tensors are small and
    extra threads only add contention on a shared machine.
    """
    import torch

    settings = settings or FitSettings()
    start = time.perf_counter()
    tgt = np.asarray(target)
    if tgt.dtype != bool:
        raise ValueError(f"target must be a boolean occupancy; got dtype {tgt.dtype}")
    if tgt.shape not in ((n**NUM_JOINTS,), (n,) * NUM_JOINTS):
        raise ValueError(
            f"target must have shape ({n**NUM_JOINTS},) or {(n,) * NUM_JOINTS}; got {tgt.shape}"
        )
    tgt = tgt.reshape((n,) * NUM_JOINTS)
    if not tgt.any():
        raise ValueError("target occupancy is empty; there is nothing to fit")
    pairs, signs = default_structure(per_pair, negative_per_pair)

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        rng = np.random.default_rng(seed)
        if init is None:  # stage 1: the box alone
            box = _initial_box(tgt, space, n, settings.box_quantile, alpha)
            box = _adam(_GridField(box, n, space, np.zeros((0, 2)), box_in_space=settings.box_in_space), box, tgt,
                        settings.box_steps, settings, box_only=True)
            base, free = _embed(box, pairs, signs)
        else:
            box = FieldParams.box(init.lower, init.upper, init.weights, alpha=init.alpha)
            base, free = _embed(init, pairs, signs)
        iou_box = occupancy_iou(occupancy_grid(box, n, space=space), tgt.reshape(-1))
        if len(signs) == 0:
            return FitResult(box, iou_box, iou_box, time.perf_counter() - start)
        # Stages 2 and 3, in rounds: greedy placement on the residuals, then everything
        # placed so far together.
        min_scale = settings.min_scale_cells * (space.span / n)[pairs]
        per_round = len(JOINT_PAIRS) if settings.round_steps else len(free)
        fitted = base
        while True:
            if free:
                fitted, free = _place_primitives(fitted, free, per_round, tgt, space, n,
                                                 settings, rng)
            active = np.ones(len(signs), dtype=bool)
            active[free] = False
            steps = settings.round_steps if free else settings.steps
            fitted = _adam(_GridField(fitted, n, space, min_scale, active,
                                   box_in_space=settings.box_in_space), fitted, tgt, steps,
                           settings, box_only=False)
            if not free:
                break
    finally:
        torch.set_num_threads(threads)
    score = occupancy_iou(occupancy_grid(fitted, n, space=space), tgt.reshape(-1))
    return FitResult(fitted, score, iou_box, time.perf_counter() - start)


def _embed(init: FieldParams, pairs: np.ndarray,
           signs: np.ndarray) -> tuple[FieldParams, list[int]]:
    """``init``'s box and primitives in the structure (pairs, signs); the free slots.

    Free slots get amplitude 0 (no effect) until placement fills them.
    """
    if init.batch_shape:
        raise ValueError("init must be a single field, not a batch")
    k = len(signs)
    centers = np.zeros((k, 2))
    scales = np.ones((k, 2))
    rotations = np.zeros(k)
    amplitudes = np.zeros(k)
    free = list(range(k))
    for src in range(init.num_primitives):
        key = _group(init.pairs, init.signs, src)
        dst = next((s for s in free if _group(pairs, signs, s) == key), None)
        if dst is None:
            raise ValueError(
                f"init has more primitives on pair {key[:2]} with sign {key[2]:+.0f} than "
                "the requested structure"
            )
        free.remove(dst)
        centers[dst], scales[dst] = init.centers[src], init.scales[src]
        rotations[dst], amplitudes[dst] = init.rotations[src], init.amplitudes[src]
    params = FieldParams(lower=init.lower, upper=init.upper, weights=init.weights,
                         centers=centers, scales=scales, rotations=rotations,
                         amplitudes=amplitudes, signs=signs, pairs=pairs, alpha=init.alpha)
    return params, free


def _initial_box(tgt: np.ndarray, space: JointSpace, n: int, q: float,
                 alpha: float) -> FieldParams:
    """Box spanning the [q, 1 - q] quantiles of the occupied cells along each joint."""
    axes = space.grid_axes(n)
    cell = space.span / n
    lower, upper = np.empty(NUM_JOINTS), np.empty(NUM_JOINTS)
    for j in range(NUM_JOINTS):
        counts = tgt.sum(axis=tuple(k for k in range(NUM_JOINTS) if k != j)).astype(float)
        cdf = np.cumsum(counts) / counts.sum()
        lower[j] = axes[j][int(np.searchsorted(cdf, q, side="right"))] - cell[j] / 2
        upper[j] = axes[j][int(np.searchsorted(cdf, 1 - q, side="left"))] + cell[j] / 2
    return FieldParams.box(lower, upper, alpha=alpha)


def _adam(model: _GridField, template: FieldParams, tgt: np.ndarray, steps: int,
          settings: FitSettings, *, box_only: bool) -> FieldParams:
    """Adam on the fitting loss; returns the iterate with the best hard IoU."""
    torch = model.torch
    t = torch.tensor(tgt, dtype=torch.float64)
    y = 2 * t - 1
    n_pos = float(tgt.sum())
    w = torch.where(y > 0, 0.5 / n_pos, 0.5 / max(tgt.size - n_pos, 1.0))
    names = ("center", "half", "logw") if box_only else tuple(model.raw)
    opt = torch.optim.Adam([model.raw[k] for k in names], lr=settings.lr)
    tgt_t = torch.tensor(tgt)
    dist = None
    if settings.distance_weight:
        cell = (model.q_upper - model.q_lower).numpy() / model.n
        dist = torch.tensor(signed_distance(tgt, cell), dtype=torch.float64)
    best_iou, best = -1.0, template
    for step in range(steps + 1):
        frac = step / max(steps, 1)
        tau = settings.tau_start * (settings.tau_end / settings.tau_start) ** frac
        for group in opt.param_groups:
            group["lr"] = settings.lr * (settings.lr_end / settings.lr) ** frac
        p = model.constrained()
        f = model.values(p, with_primitives=not box_only)
        if step % settings.eval_every == 0 or step == steps:
            with torch.no_grad():
                pred = f >= 0
                score = (pred & tgt_t).sum().item() / (pred | tgt_t).sum().item()
            if score > best_iou:
                best_iou, best = score, model.params(template)
        if step == steps:
            break
        loss = _loss(f, t, y, w, tau, settings)
        if not box_only and settings.amplitude_l2:
            loss = loss + settings.amplitude_l2 * (p["amplitudes"] ** 2).mean()
        if dist is not None:
            loss = loss + settings.distance_weight * ((f - dist) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return best


def signed_distance(occ: np.ndarray, cell: np.ndarray) -> np.ndarray:
    """Signed distance [rad] of each cell centre to the boundary of the occupied region
    (+ inside, - outside), Euclidean in joint angles, cells ``cell`` wide per joint.

    Inside cells: distance to the nearest empty cell centre minus half a (mean) cell;
    outside cells: minus the distance to the nearest occupied one, plus half a cell.
    """
    from scipy import ndimage

    occ = np.asarray(occ, dtype=bool)
    half = 0.5 * float(np.mean(cell))
    if occ.all() or not occ.any():
        raise ValueError("signed distance needs both occupied and empty cells")
    inside = ndimage.distance_transform_edt(occ, sampling=cell) - half
    outside = ndimage.distance_transform_edt(~occ, sampling=cell) - half
    return np.where(occ, inside, -outside)


def _loss(f, t, y, w, tau: float, settings: FitSettings):
    """Soft IoU (Jaccard) of sigmoid(f / tau) plus a class-balanced logistic term.

    The soft IoU is the quantity reported; the logistic term keeps gradients alive at
    cells far on the wrong side, where the sigmoid saturates.
    """
    import torch

    p = torch.sigmoid(f / tau)
    inter = (p * t).sum()
    soft_iou = inter / (p.sum() + t.sum() - inter)
    logistic = (w * torch.nn.functional.softplus(-y * f / tau)).sum()
    return (1.0 - soft_iou) + settings.logistic_weight * logistic


# ------------------------------------------------------------ greedy placement
def _place_primitives(base: FieldParams, free: list[int], count: int, tgt: np.ndarray,
                      space: JointSpace, n: int, settings: FitSettings,
                      rng: np.random.Generator) -> tuple[FieldParams, list[int]]:
    """Fill ``count`` of the ``free`` slots of ``base``, one by one, each with the candidate
    of largest IoU gain; returns the new field and the slots still free.

    Lazy greedy: every (pair, sign) group keeps the gain of its best candidate from the
    last time it was evaluated; the group on top is re-evaluated against the current
    field and placed if it still beats every other group's (possibly stale) gain. A slot
    whose best candidate would not raise the IoU gets that candidate's centre and width
    with a negligible amplitude (``DORMANT_AMPLITUDE``): it changes nothing yet and the
    joint refinement may grow it.
    """
    from .field import evaluate_grid

    pairs, signs = base.pairs, base.signs
    f = evaluate_grid(base, n, space=space).reshape((n,) * NUM_JOINTS)
    axes = space.grid_axes(n)
    cell = space.span / n
    centers, scales = base.centers.copy(), base.scales.copy()
    rotations, amplitudes = base.rotations.copy(), base.amplitudes.copy()
    free = list(free)
    stale: dict[tuple, float] = {}
    for _ in range(min(count, len(free))):
        groups = {_group(pairs, signs, s): s for s in reversed(free)}  # first free slot
        for key in groups:
            stale.setdefault(key, np.inf)
        while True:
            key = max(groups, key=lambda g: stale[g])
            slot = groups[key]
            gain, c, sc, amp = _best_candidate(f, tgt, pairs[slot], signs[slot], axes, cell,
                                               settings, rng)
            stale[key] = gain
            if all(gain >= stale[g] for g in groups):
                break
        if not gain > 0:
            amp = DORMANT_AMPLITUDE
        i, j = pairs[slot]
        centers[slot], scales[slot], rotations[slot], amplitudes[slot] = c, sc, 0.0, amp
        f = f + _bump(signs[slot] * amp, c, sc, axes[i], axes[j], i, j, n)
        free.remove(slot)
    placed = FieldParams(lower=base.lower, upper=base.upper, weights=base.weights,
                         centers=centers, scales=scales, rotations=rotations,
                         amplitudes=amplitudes, signs=signs, pairs=pairs, alpha=base.alpha)
    return placed, free


DORMANT_AMPLITUDE = 1e-3
"""Amplitude [rad] of a placed primitive that has nothing to fix yet."""


def _group(pairs: np.ndarray, signs: np.ndarray, slot: int) -> tuple:
    """(i, j, sign) of a slot; slots of one group are interchangeable."""
    return (int(pairs[slot, 0]), int(pairs[slot, 1]), float(signs[slot]))


def _bump(amp: float, c, sc, xi, xj, i: int, j: int, n: int) -> np.ndarray:
    """An axis-aligned primitive on pair (i, j), shaped to broadcast over the 4-D grid."""
    g = amp * np.exp(-(((xi[:, None] - c[0]) / sc[0]) ** 2 + ((xj[None, :] - c[1]) / sc[1]) ** 2))
    shape = [1] * NUM_JOINTS
    shape[i] = shape[j] = n
    return g.reshape(shape)


def _best_candidate(f, tgt, pair, sign, axes, cell, settings, rng):
    """(IoU gain, centre, scale, amplitude) of the best axis-aligned primitive of a group.

    Exact on the grid: a primitive on pair (i, j) adds the same value h(a, b) to every
    cell of the column (a, b, ., .), and a cell is occupied iff f + h >= 0; so with the
    columns' field values sorted once, the true and false positives for any candidate
    follow by binary search. Candidates: every cell centre of the pair's plane x
    ``widths_cells`` x amplitudes at the ``flip_fractions`` quantiles of |f| over the
    cells the bump would have to flip (inside cells for a negative, outside for a
    positive).
    """
    i, j = int(pair[0]), int(pair[1])
    n = f.shape[0]
    cols_f = np.moveaxis(f, (i, j), (0, 1)).reshape(n * n, -1)
    cols_t = np.moveaxis(tgt, (i, j), (0, 1)).reshape(n * n, -1)
    n_tgt = int(tgt.sum())
    iou0 = int(((f >= 0) & tgt).sum()) / (n_tgt + int(((f >= 0) & ~tgt).sum()))
    wrong = ((cols_f >= 0) & ~cols_t) if sign < 0 else ((cols_f < 0) & cols_t)
    to_flip = np.abs(cols_f[wrong])
    if to_flip.size == 0:  # nothing this sign could change: a harmless placeholder
        centre = np.array([axes[i][n // 2], axes[j][n // 2]])
        return (-np.inf, centre, np.array([cell[i], cell[j]]), 1e-3)
    amps = np.quantile(to_flip, settings.flip_fractions) + 1e-6
    in_target = _SortedColumns(cols_f, cols_t)
    empty = _SortedColumns(cols_f, ~cols_t)
    xi, xj = axes[i], axes[j]
    best = (-np.inf, None, None, None)
    for wc in settings.widths_cells:
        sc = np.array([wc * cell[i], wc * cell[j]])
        gi = np.exp(-(((xi[None, :] - xi[:, None]) / sc[0]) ** 2))  # (centre a, column a')
        gj = np.exp(-(((xj[None, :] - xj[:, None]) / sc[1]) ** 2))
        shape = (gi[:, None, :, None] * gj[None, :, None, :]).reshape(n * n, n * n)
        for amp in amps:
            thr = -sign * amp * shape  # a cell stays/becomes occupied iff f >= -h
            tp = in_target.count_ge(thr)
            fp = empty.count_ge(thr)
            score = tp / (n_tgt + fp) + 1e-12 * rng.random(tp.shape)  # seeded tie-break
            c_idx = int(np.argmax(score))
            if score[c_idx] > best[0]:
                a_idx, b_idx = divmod(c_idx, n)
                best = (float(score[c_idx]), np.array([xi[a_idx], xj[b_idx]]), sc, float(amp))
    return (best[0] - iou0, best[1], best[2], best[3])


class _SortedColumns:
    """The field values of a subset of each column's cells, sorted in one flat array.

    Column c's values are shifted by ``c * span`` (span > the value range) so one
    ``searchsorted`` answers a threshold per column for many candidates at once.
    """

    def __init__(self, values: np.ndarray, mask: np.ndarray):
        self.span = 2.0 * (float(np.abs(values).max()) + 1.0)
        self.offset = np.arange(values.shape[0]) * self.span
        self.flat = np.sort((values + self.offset[:, None])[mask])
        self.end = np.cumsum(mask.sum(axis=1))  # one past each column's block

    def count_ge(self, thr: np.ndarray) -> np.ndarray:
        """For each row of ``thr`` (C, columns): total #{value >= thr[row, column]}."""
        half = self.span / 2 - 1e-9
        idx = np.searchsorted(self.flat, np.clip(thr, -half, half) + self.offset, side="left")
        return (self.end[None, :] - idx).sum(axis=1)
