"""The compositional reachability field, paper Sec. IV-A, Eq. (4)-(6).

    d_base(q) = smin_a({ smin_a(q_i - l_i, w_i (u_i - q_i)) }_{i=1..4})          (4)
    g_k(q_ij) = a_k exp(-(q_ij - c_k)^T Sigma_k^{-1} (q_ij - c_k))                (5)
    f(q)      = d_base(q) + sum_k s_k g_k(q_(i_k, j_k))                            (6)

``smin_a(x) = -log(sum exp(-a x)) / a`` is the LogSumExp soft minimum. ``Sigma_k =
R(theta_k) diag(scale_k)^2 R(theta_k)^T`` on the joint pair (i_k, j_k), so a primitive
falls to ``a_k / e`` at one ``scale`` from its centre along its own axes. All angles are
radians; field values are in radians too (the base field is a soft distance to the box).

:class:`FieldParams` holds one field or a batch (leading dimension B on the continuous
arrays; ``pairs`` and ``signs`` are the structure shared by the batch). Evaluation comes
in three forms that agree to 1e-6:

* :func:`evaluate` -- numpy, arbitrary points;
* :func:`evaluate_torch` -- torch, differentiable, arbitrary points;
* :func:`evaluate_grid` / :func:`occupancy_grid` -- numpy fast path on the n^4 grid of
  :mod:`reach_drake.space`, which uses that the base field is separable per joint and
  every primitive lives on a 2-D joint pair (n^2 points instead of n^4).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Mapping

import numpy as np

from .space import DEFAULT_GRID_N, JOINT_PAIRS, NUM_JOINTS, SPACE, JointSpace

#: Version of the field's mathematics (Eq. 4-6 as evaluated here, and the grid). Whatever
#: is cached as a function of field parameters (the occupancy cache of ``calibrate``)
#: carries it in its key: bump it whenever a change makes the same parameters give other
#: values, so no stale cache is read.
FIELD_MATH_VERSION = 1

DEFAULT_ALPHA = 20.0
"""Default soft-min sharpness [1/rad]: the soft minimum of two equal terms lies
log(2)/alpha = 0.035 rad (2 deg) below them."""

DEFAULT_PER_PAIR = 5
DEFAULT_NEGATIVE_PER_PAIR = 3

_CONTINUOUS = ("lower", "upper", "weights", "centers", "scales", "rotations", "amplitudes")


def default_structure(
    per_pair: int = DEFAULT_PER_PAIR, negative_per_pair: int = DEFAULT_NEGATIVE_PER_PAIR
) -> tuple[np.ndarray, np.ndarray]:
    """Primitive layout: (pairs (K, 2) int, signs (K,) of +-1) in canonical order.

    For each joint pair of :data:`~reach_drake.space.JOINT_PAIRS`, ``negative_per_pair``
    subtractive primitives (s = -1) followed by the additive ones (s = +1). The paper's
    default is K = 30: 5 per pair, 3 negative and 2 positive.
    """
    if per_pair < 0 or not 0 <= negative_per_pair <= per_pair:
        raise ValueError(
            f"need 0 <= negative_per_pair <= per_pair; got per_pair={per_pair}, "
            f"negative_per_pair={negative_per_pair}"
        )
    pairs, signs = [], []
    for pair in JOINT_PAIRS:
        for k in range(per_pair):
            pairs.append(pair)
            signs.append(-1.0 if k < negative_per_pair else 1.0)
    return (
        np.asarray(pairs, dtype=np.int64).reshape(-1, 2),
        np.asarray(signs, dtype=float),
    )


@dataclass
class FieldParams:
    """Parameters of one compositional field, or of a batch of B fields.

    Attributes (shapes for one field; a batch prepends B to every continuous array):
        lower, upper: (4,) box bounds l_i < u_i [rad].
        weights: (4,) w_i > 0, asymmetric penalty rate toward the upper limit.
        centers: (K, 2) primitive centres on their joint pair [rad].
        scales: (K, 2) > 0, primitive extent along its rotated axes [rad].
        rotations: (K,) rotation theta of each primitive's axes [rad].
        amplitudes: (K,) >= 0.
        signs: (K,) in {-1, +1} (shared by a batch).
        pairs: (K, 2) int joint indices i < j (shared by a batch).
        alpha: soft-min sharpness > 0 [1/rad].

    Construction validates everything and raises ``ValueError`` naming the field.
    """

    lower: np.ndarray
    upper: np.ndarray
    weights: np.ndarray
    centers: np.ndarray
    scales: np.ndarray
    rotations: np.ndarray
    amplitudes: np.ndarray
    signs: np.ndarray
    pairs: np.ndarray
    alpha: float = DEFAULT_ALPHA

    def __post_init__(self):
        for name in _CONTINUOUS + ("signs",):
            setattr(self, name, np.asarray(getattr(self, name), dtype=float))
        self.pairs = np.asarray(self.pairs)
        self.alpha = float(self.alpha)
        self._validate()

    # ------------------------------------------------------------------ checks
    def _validate(self):
        lead = self.lower.shape[:-1]
        if self.lower.ndim not in (1, 2) or self.lower.shape[-1] != NUM_JOINTS:
            raise ValueError(f"lower must have shape (4,) or (B, 4); got {self.lower.shape}")
        if self.pairs.ndim != 2 or self.pairs.shape[1] != 2:
            raise ValueError(f"pairs must have shape (K, 2); got {self.pairs.shape}")
        if not np.issubdtype(self.pairs.dtype, np.integer):
            raise ValueError(f"pairs must be integers; got dtype {self.pairs.dtype}")
        k = self.pairs.shape[0]
        expected = {
            "upper": lead + (NUM_JOINTS,),
            "weights": lead + (NUM_JOINTS,),
            "centers": lead + (k, 2),
            "scales": lead + (k, 2),
            "rotations": lead + (k,),
            "amplitudes": lead + (k,),
            "signs": (k,),
        }
        for name, shape in expected.items():
            got = getattr(self, name).shape
            if got != shape:
                raise ValueError(f"{name} must have shape {shape}; got {got}")
        for name in _CONTINUOUS + ("signs",):
            a = getattr(self, name)
            if not np.all(np.isfinite(a)):
                bad = tuple(np.argwhere(~np.isfinite(a))[0])
                raise ValueError(f"{name} has a non-finite value at index {bad}")
        if not (np.isfinite(self.alpha) and self.alpha > 0):
            raise ValueError(f"alpha must be a finite positive number; got {self.alpha}")
        if np.any(self.lower >= self.upper):
            bad = tuple(np.argwhere(self.lower >= self.upper)[0])
            raise ValueError(
                f"lower must be < upper; lower{list(bad)} = {self.lower[bad]:.4f} >= "
                f"upper{list(bad)} = {self.upper[bad]:.4f}"
            )
        for name in ("weights", "scales"):
            a = getattr(self, name)
            if np.any(a <= 0):
                bad = tuple(np.argwhere(a <= 0)[0])
                raise ValueError(f"{name} must be > 0; {name}{list(bad)} = {a[bad]}")
        if np.any(self.amplitudes < 0):
            bad = tuple(np.argwhere(self.amplitudes < 0)[0])
            raise ValueError(f"amplitudes must be >= 0; amplitudes{list(bad)} = {self.amplitudes[bad]}")
        if not np.all(np.isin(self.signs, (-1.0, 1.0))):
            raise ValueError(f"signs must be -1 or +1; got {np.unique(self.signs)}")
        if np.any(self.pairs < 0) or np.any(self.pairs >= NUM_JOINTS) or np.any(
            self.pairs[:, 0] >= self.pairs[:, 1]
        ):
            bad = int(np.argmax((self.pairs[:, 0] >= self.pairs[:, 1]) | np.any(
                (self.pairs < 0) | (self.pairs >= NUM_JOINTS), axis=1)))
            raise ValueError(
                f"pairs must be joint indices 0 <= i < j < 4; pairs[{bad}] = {self.pairs[bad].tolist()}"
            )

    # --------------------------------------------------------------- structure
    @property
    def batch_shape(self) -> tuple[int, ...]:
        return self.lower.shape[:-1]

    @property
    def num_primitives(self) -> int:
        return self.pairs.shape[0]

    def __len__(self) -> int:
        if not self.batch_shape:
            raise TypeError("a single FieldParams has no len(); it is not a batch")
        return self.batch_shape[0]

    def __getitem__(self, idx) -> "FieldParams":
        """Select fields from a batch (an int gives a single field)."""
        if not self.batch_shape:
            raise TypeError("cannot index a single FieldParams")
        return replace(self, **{n: getattr(self, n)[idx] for n in _CONTINUOUS})

    @classmethod
    def box(
        cls,
        lower,
        upper,
        weights=None,
        *,
        alpha: float = DEFAULT_ALPHA,
        per_pair: int = 0,
        negative_per_pair: int = 0,
    ) -> "FieldParams":
        """A box field; primitives (if any are laid out) start with zero amplitude."""
        pairs, signs = default_structure(per_pair, negative_per_pair)
        k = len(signs)
        lower = np.asarray(lower, dtype=float)
        lead = lower.shape[:-1]
        centers = np.zeros(lead + (k, 2))
        if k:
            mid = (lower + np.asarray(upper, dtype=float)) / 2
            centers = np.stack([mid[..., pairs[:, 0]], mid[..., pairs[:, 1]]], axis=-1)
        return cls(
            lower=lower,
            upper=upper,
            weights=np.ones(lead + (NUM_JOINTS,)) if weights is None else weights,
            centers=centers,
            scales=np.full(lead + (k, 2), 0.3),
            rotations=np.zeros(lead + (k,)),
            amplitudes=np.zeros(lead + (k,)),
            signs=signs,
            pairs=pairs,
            alpha=alpha,
        )

    @staticmethod
    def stack(items: "list[FieldParams]") -> "FieldParams":
        """Stack single fields with the same structure into a batch."""
        if not items:
            raise ValueError("cannot stack an empty list of FieldParams")
        first = items[0]
        for i, p in enumerate(items):
            if p.batch_shape:
                raise ValueError(f"items[{i}] is already a batch")
            if not (np.array_equal(p.pairs, first.pairs) and np.array_equal(p.signs, first.signs)
                    and p.alpha == first.alpha):
                raise ValueError(f"items[{i}] has a different structure (pairs, signs or alpha)")
        return replace(first, **{n: np.stack([getattr(p, n) for p in items]) for n in _CONTINUOUS})

    def to_dict(self) -> dict:
        """JSON-friendly dict (lists)."""
        out = {f.name: np.asarray(getattr(self, f.name)).tolist() for f in fields(self)}
        out["alpha"] = self.alpha
        return out

    @classmethod
    def from_dict(cls, d: Mapping) -> "FieldParams":
        missing = [f.name for f in fields(cls) if f.name not in d and f.name != "alpha"]
        if missing:
            raise ValueError(f"field parameters are missing {missing}")
        kw = {f.name: d[f.name] for f in fields(cls) if f.name in d}
        kw["pairs"] = np.asarray(kw["pairs"], dtype=np.int64)
        return cls(**kw)

    def to_torch(self, dtype=None, device=None) -> dict:
        """Continuous parameters as torch tensors (for :func:`evaluate_torch`)."""
        import torch

        dtype = dtype or torch.float64
        return {n: torch.as_tensor(getattr(self, n), dtype=dtype, device=device) for n in _CONTINUOUS}


# ------------------------------------------------------------------- numpy path
def _smin2_np(a, b, alpha):
    m = np.minimum(a, b)
    return m - np.log(np.exp(-alpha * (a - m)) + np.exp(-alpha * (b - m))) / alpha


def _sminn_np(x, alpha, axis=-1):
    m = np.min(x, axis=axis, keepdims=True)
    s = np.sum(np.exp(-alpha * (x - m)), axis=axis, keepdims=True)
    return np.squeeze(m - np.log(s) / alpha, axis=axis)


def _batch_view(p: FieldParams):
    """Continuous arrays with a batch dimension (B=1 for a single field)."""
    single = not p.batch_shape
    arrs = {n: getattr(p, n)[None] if single else getattr(p, n) for n in _CONTINUOUS}
    return arrs, single


def evaluate(params: FieldParams, q, *, chunk: int = 256) -> np.ndarray:
    """Field values at configurations q (M, 4) [rad].

    Returns (M,) for a single field, (B, M) for a batch.
    """
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != NUM_JOINTS:
        raise ValueError(f"q must have shape (M, 4); got {q.shape}")
    a, single = _batch_view(params)
    alpha = params.alpha
    b_total = a["lower"].shape[0]
    out = np.empty((b_total, q.shape[0]))
    qp = q[:, params.pairs]  # (M, K, 2)
    for s in range(0, b_total, chunk):
        e = slice(s, s + chunk)
        lo, up, w = a["lower"][e, None], a["upper"][e, None], a["weights"][e, None]
        h = _smin2_np(q[None] - lo, w * (up - q[None]), alpha)  # (b, M, 4)
        base = _sminn_np(h, alpha)
        out[e] = base + _primitives_np(qp, a, e, params.signs)
    return out[0] if single else out


def _primitives_np(qp, a, e, signs):
    """sum_k s_k g_k at pair-projected points qp (M, K, 2) -> (b, M)."""
    if qp.shape[1] == 0:
        return 0.0
    d = qp[None] - a["centers"][e][:, None]  # (b, M, K, 2)
    c, s = np.cos(a["rotations"][e])[:, None], np.sin(a["rotations"][e])[:, None]
    u = c * d[..., 0] + s * d[..., 1]
    v = -s * d[..., 0] + c * d[..., 1]
    sc = a["scales"][e][:, None]
    quad = (u / sc[..., 0]) ** 2 + (v / sc[..., 1]) ** 2
    g = a["amplitudes"][e][:, None] * np.exp(-quad)
    return np.einsum("bmk,k->bm", g, signs)


# ------------------------------------------------------------------ grid path
def evaluate_grid(
    params: FieldParams, n: int = DEFAULT_GRID_N, *, space: JointSpace = SPACE
) -> np.ndarray:
    """Field values on the n^4 grid of ``space``: (n^4,) or (B, n^4), grid C order.

    Exact (not an approximation): uses separability of Eq. (4) and the 2-D support of
    every primitive, so the cost per field is O(n^4) additions instead of O(K n^4) exps.
    """
    a, single = _batch_view(params)
    out = np.concatenate(list(_grid_chunks(params, a, n, space, 64)), axis=0)
    return out[0] if single else out


def occupancy_grid(
    params: FieldParams, n: int = DEFAULT_GRID_N, *, space: JointSpace = SPACE, chunk: int = 64
) -> np.ndarray:
    """Boolean occupancy f >= 0 on the n^4 grid: (n^4,) or (B, n^4)."""
    a, single = _batch_view(params)
    out = np.concatenate([f >= 0 for f in _grid_chunks(params, a, n, space, chunk)], axis=0)
    return out[0] if single else out


def _grid_chunks(params, a, n, space, chunk):
    axes = np.stack(space.grid_axes(n))  # (4, n)
    alpha = params.alpha
    b_total = a["lower"].shape[0]
    pairs = params.pairs
    for s in range(0, b_total, chunk):
        e = slice(s, s + chunk)
        lo, up, w = a["lower"][e][..., None], a["upper"][e][..., None], a["weights"][e][..., None]
        h = _smin2_np(axes[None] - lo, w * (up - axes[None]), alpha)  # (b, 4, n)
        b = h.shape[0]
        # soft-min over the 4 joints as a tree of stable pairwise soft-mins (exact: the
        # LogSumExp soft-min is associative), so no shift can underflow
        s01 = _smin2_np(h[:, 0, :, None], h[:, 1, None, :], alpha)  # (b, n, n)
        s23 = _smin2_np(h[:, 2, :, None], h[:, 3, None, :], alpha)
        f = _smin2_np(s01[:, :, :, None, None], s23[:, None, None, :, :], alpha)
        if pairs.shape[0]:
            qi = axes[pairs[:, 0]]  # (K, n)
            qj = axes[pairs[:, 1]]
            dx = qi[None, :, :, None] - a["centers"][e][..., 0][..., None, None]  # (b,K,n,1)
            dy = qj[None, :, None, :] - a["centers"][e][..., 1][..., None, None]  # (b,K,1,n)
            c = np.cos(a["rotations"][e])[..., None, None]
            sn = np.sin(a["rotations"][e])[..., None, None]
            sc = a["scales"][e]
            u = (c * dx + sn * dy) / sc[..., 0][..., None, None]
            v = (-sn * dx + c * dy) / sc[..., 1][..., None, None]
            g = (params.signs[:, None, None] * a["amplitudes"][e][..., None, None]) * np.exp(
                -(u**2 + v**2)
            )  # (b, K, n, n)
            for pi, (i, j) in enumerate(JOINT_PAIRS):
                sel = np.flatnonzero((pairs[:, 0] == i) & (pairs[:, 1] == j))
                if sel.size == 0:
                    continue
                gp = g[:, sel].sum(axis=1)  # (b, n, n)
                shape = [b, 1, 1, 1, 1]
                shape[1 + i] = n
                shape[1 + j] = n
                f = f + gp.reshape(shape)
        yield f.reshape(b, -1)


# ------------------------------------------------------------------ torch path
def evaluate_torch(p: Mapping, q, *, signs, pairs, alpha: float = DEFAULT_ALPHA):
    """Differentiable field values.

    Args:
        p: mapping with tensors ``lower, upper, weights`` (..., 4), ``centers, scales``
           (..., K, 2), ``rotations, amplitudes`` (..., K) -- e.g.
           :meth:`FieldParams.to_torch` or a decoder's output. Leading dims broadcast.
        q: (M, 4) tensor of configurations.
        signs: (K,) +-1; pairs: (K, 2) ints (numpy or torch).
    Returns:
        (..., M) tensor.
    """
    import torch

    q = torch.as_tensor(q, dtype=p["lower"].dtype, device=p["lower"].device)
    signs = torch.as_tensor(np.asarray(signs), dtype=q.dtype, device=q.device)
    pairs = torch.as_tensor(np.asarray(pairs), dtype=torch.long, device=q.device)
    lo = p["lower"][..., None, :]
    up = p["upper"][..., None, :]
    w = p["weights"][..., None, :]
    inner = torch.stack(torch.broadcast_tensors(q - lo, w * (up - q)), dim=-1)
    h = -torch.logsumexp(-alpha * inner, dim=-1) / alpha  # (..., M, 4)
    f = -torch.logsumexp(-alpha * h, dim=-1) / alpha  # (..., M)
    if pairs.shape[0] == 0:
        return f
    qp = q[:, pairs]  # (M, K, 2)
    d = qp - p["centers"][..., None, :, :]  # (..., M, K, 2)
    c = torch.cos(p["rotations"])[..., None, :]
    s = torch.sin(p["rotations"])[..., None, :]
    sc = p["scales"][..., None, :, :]
    u = (c * d[..., 0] + s * d[..., 1]) / sc[..., 0]
    v = (-s * d[..., 0] + c * d[..., 1]) / sc[..., 1]
    g = p["amplitudes"][..., None, :] * torch.exp(-(u**2 + v**2))
    return f + (g * signs).sum(dim=-1)


# ------------------------------------------------------------- canonical order
def canonical_order(params: FieldParams) -> FieldParams:
    """Reorder primitives canonically: by joint pair, sign (negative first), then centre.

    The paper sorts ground-truth primitives "by joint pair and center location" so that
    the decoder's k-th output always regresses a comparable primitive. Absent primitives
    (zero amplitude) go last in their group. Works on a batch (each field sorted on its
    own; the shared structure must already be grouped).
    """
    key_struct = params.pairs[:, 0] * 10 + params.pairs[:, 1]
    order_struct = np.lexsort((params.signs, key_struct))
    if not np.array_equal(order_struct, np.arange(params.num_primitives)):
        raise ValueError("primitives must already be grouped by (pair, sign); use default_structure()")
    a, single = _batch_view(params)
    groups = {}
    for k in range(params.num_primitives):
        groups.setdefault((tuple(params.pairs[k]), params.signs[k]), []).append(k)
    perm = np.tile(np.arange(params.num_primitives), (a["lower"].shape[0], 1))
    for idx in groups.values():
        idx = np.asarray(idx)
        c = a["centers"][:, idx]  # (B, g, 2)
        absent = a["amplitudes"][:, idx] <= 0
        o = np.lexsort((c[..., 1], c[..., 0], absent), axis=-1)  # (B, g)
        perm[:, idx] = idx[o]
    new = {}
    for n in ("centers", "scales", "rotations", "amplitudes"):
        arr = a[n]
        new[n] = np.take_along_axis(arr, perm.reshape(perm.shape + (1,) * (arr.ndim - 2)), axis=1)
        if single:
            new[n] = new[n][0]
    return replace(params, **new)


# ------------------------------------------------------------------ ROM bounds
def rom_bounds(
    params: FieldParams, *, space: JointSpace = SPACE, coarse: int = 8, steps: int = 181
) -> np.ndarray:
    """Per-joint ROM bounds of the envelope by line search through the level set.

    For each field: start at the most feasible point of a coarse ``coarse^4`` grid (the
    envelope's "heart"), walk each joint's axis through it across the whole space in
    ``steps`` points, and take the ends of the feasible run (f >= 0) that contains the
    start (paper Sec. IV-C: "decode ROM bounds via line search through the level set").
    A crossing is refined by linear interpolation of f between the bracketing samples.

    Returns (8,) or (B, 8) in **degrees**: lower bounds of the 4 joints, then upper bounds
    (the layout of :func:`reach_drake.anchors.anchor_vectors`). A field empty at its
    heart gets the heart itself as both bounds.
    """
    a, single = _batch_view(params)
    fc = evaluate_grid(params, coarse, space=space).reshape(-1, coarse**NUM_JOINTS)
    grid = space.grid(coarse)
    heart = grid[np.argmax(fc, axis=1)]  # (B, 4)
    b = heart.shape[0]
    t = np.linspace(0.0, 1.0, steps)
    out = np.empty((b, 2 * NUM_JOINTS))
    for j in range(NUM_JOINTS):
        axis = space.lower[j] + t * space.span[j]  # (S,)
        pts = np.repeat(heart[:, None, :], steps, axis=1)  # (B, S, 4)
        pts[:, :, j] = axis
        f = np.stack([evaluate(params[i] if not single else params, pts[i]) for i in range(b)])
        start = np.clip(np.searchsorted(axis, heart[:, j]), 0, steps - 1)
        for i in range(b):
            fi, s0 = f[i], start[i]
            if fi[s0] < 0:
                out[i, j] = out[i, NUM_JOINTS + j] = np.rad2deg(heart[i, j])
                continue
            neg = np.flatnonzero(fi < 0)
            below, above = neg[neg < s0], neg[neg > s0]
            lo = space.lower[j] if below.size == 0 else _cross(axis, fi, below[-1], below[-1] + 1)
            hi = space.upper[j] if above.size == 0 else _cross(axis, fi, above[0] - 1, above[0])
            out[i, j], out[i, NUM_JOINTS + j] = np.rad2deg(lo), np.rad2deg(hi)
    return out[0] if single else out


def _cross(x, f, i0, i1):
    """Zero crossing of f between samples i0 and i1 by linear interpolation."""
    f0, f1 = f[i0], f[i1]
    return x[i0] + (x[i1] - x[i0]) * (f0 / (f0 - f1))


# ------------------------------------------------------------ bank evaluation
def evaluate_bank(params: FieldParams, q, *, chunk: int = 64, threads: int | None = None) -> np.ndarray:
    """Float32 values of a large batch of fields at shared configurations: (B, M).

    For the belief's precomputation (every embedding on the candidate pool). Each
    primitive's exponent is a quadratic polynomial in its pair's coordinates, so for all
    fields and primitives of a pair it is one matrix product of the pool's monomials
    [x^2, xy, y^2, x, y, 1] (centred on the pair's box of the space, in float64) with
    per-primitive coefficients; exponentials and the signed sums follow in float32.
    Agrees with :func:`evaluate` to about 1e-5 (float32) where f > -80 / alpha.

    ``chunk`` fields at a time: with 64 the per-pair intermediates (M x 5 chunk values)
    stay in cache; 10,000 fields on 4,096 points took 4.1 s against 13.9 s with 1,024
    (same values bit for bit).
    """
    import torch

    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != NUM_JOINTS:
        raise ValueError(f"q must have shape (M, 4); got {q.shape}")
    a, single = _batch_view(params)
    old = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        b_total = a["lower"].shape[0]
        out = np.empty((b_total, q.shape[0]), dtype=np.float32)
        mid = (SPACE.lower + SPACE.upper) / 2
        qc = q - mid  # centre to keep the expanded quadratic well conditioned
        qt = torch.as_tensor(qc, dtype=torch.float64)
        alpha = params.alpha
        groups = [(pi, np.flatnonzero((params.pairs[:, 0] == i) & (params.pairs[:, 1] == j)))
                  for pi, (i, j) in enumerate(JOINT_PAIRS)]
        mono = {}
        for pi, (i, j) in enumerate(JOINT_PAIRS):
            x, y = qt[:, i], qt[:, j]
            mono[pi] = torch.stack([x * x, x * y, y * y, x, y, torch.ones_like(x)], dim=1)  # (M, 6)
        for s in range(0, b_total, chunk):
            e = slice(s, s + chunk)
            lo = torch.as_tensor(a["lower"][e] - mid, dtype=torch.float32)[:, None, :]
            up = torch.as_tensor(a["upper"][e] - mid, dtype=torch.float32)[:, None, :]
            w = torch.as_tensor(a["weights"][e], dtype=torch.float32)[:, None, :]
            q32 = qt.float()[None]
            # Eq. (4) flattened: the nested LogSumExp soft-mins are one soft-min over all
            # 8 terms (associativity); exponents are capped at 80 so float32 cannot
            # overflow (this floors f at about -80 / alpha far outside the box)
            lim = torch.tensor(80.0)
            total = (torch.exp(torch.minimum(-alpha * (q32 - lo), lim))
                     + torch.exp(torch.minimum(-alpha * w * (up - q32), lim))).sum(-1)
            f = -torch.log(total) / alpha  # (b, M)
            for pi, sel in groups:
                if sel.size == 0:
                    continue
                i, j = JOINT_PAIRS[pi]
                c = a["centers"][e][:, sel] - mid[[i, j]]  # (b, k, 2)
                th = a["rotations"][e][:, sel]
                sc = a["scales"][e][:, sel]
                ct, st = np.cos(th), np.sin(th)
                ia, ib = 1.0 / sc[..., 0] ** 2, 1.0 / sc[..., 1] ** 2
                A = ct**2 * ia + st**2 * ib  # quad = A dx^2 + 2 Bq dx dy + C dy^2
                Bq = ct * st * (ia - ib)
                C = st**2 * ia + ct**2 * ib
                cx, cy = c[..., 0], c[..., 1]
                coef = np.stack([A, 2 * Bq, C, -2 * (A * cx + Bq * cy), -2 * (Bq * cx + C * cy),
                                 A * cx**2 + 2 * Bq * cx * cy + C * cy**2], axis=-1)  # (b, k, 6)
                bk = coef.shape[0] * coef.shape[1]
                quad = mono[pi] @ torch.as_tensor(coef.reshape(bk, 6).T)  # (M, b*k) float64
                g = torch.exp(-quad.float().clamp_min(0.0))
                amp = torch.as_tensor((params.signs[sel] * a["amplitudes"][e][:, sel]).reshape(bk),
                                      dtype=torch.float32)
                f = f + (g * amp).reshape(q.shape[0], coef.shape[0], coef.shape[1]).sum(-1).T
            out[e] = f.numpy()
    finally:
        torch.set_num_threads(old)
    return out[0] if single else out
