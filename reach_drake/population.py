"""Synthetic users: clinical anchors -> parameter perturbation -> plausible fields.

A generated user is a compositional field (:mod:`reach_drake.field`) built in four steps:

1. a condition (from :data:`reach_drake.anchors.CONDITIONS`) and a severity s;
2. the base box from the condition's ROM bounds at s, perturbed per joint (Gaussian,
   ``bound_noise_deg``), kept inside the joint space with a minimum span;
3. the healthy shoulder's coupled limits (:data:`reach_drake.anchors.COUPLED_LIMITS`:
   maximum elevation by plane of elevation, Haering 2015; the axial-rotation arc by
   elevation, Wang et al. 1998 / Vairo et al. 2012) as subtractive primitives on the
   pairs (abduction, flexion), (abduction, rotation) and (flexion, rotation): 2, 3 and 3
   of each pair's subtractive slots (:data:`COUPLED_PER_PAIR`), fitted once
   (deterministically, :func:`fit_coupled_templates`, shipped in
   ``data/coupled_templates.json``) to the published
   limit surfaces for the healthy box, then scaled per user about the neutral posture by
   the user's own per-joint limits relative to the healthy ones -- so an impairment that
   halves abduction also halves the elevation at which axial rotation is lost, instead of
   only moving a box edge (``coupled_limits=False`` turns this step off);
4. the condition's coupling patterns as strong subtractive primitives at their corner;
5. generic primitives on every joint pair (3 subtractive, 2 additive per pair by
   default): subtractive ones sit near a corner or edge of the pair's box and carve
   inward (coupled restrictions such as reduced elbow extension during shoulder flexion);
   additive ones sit just outside an edge and grow the envelope there. Amplitudes are
   relative to the box's size, so a carve does not cut the envelope in two except rarely.
   Each generic primitive is present with probability ``active_fraction``; an absent one
   has zero amplitude at the centre of its pair's box, so a user's field is a box with a
   few coupled restrictions, not 30 random bumps.

The in-distribution generator (:func:`generate`) draws conditions from the training table
with severities in [0, 1]. The out-of-distribution generator (:func:`generate_ood`) draws
(a) conditions never seen in training (:data:`~reach_drake.anchors.OOD_CONDITIONS`),
(b) mixtures of two training conditions (per-joint worst of both: a person with two
impairments), and (c) training conditions at severities outside [0, 1] (1 to 1.35), each a
third of the time, with 50% stronger generic primitives.

Everything is deterministic from the seed. Users whose envelope is (nearly) empty are
redrawn, and so (by default) are the few (about 4% of draws) whose envelope on the 16^4
grid falls into several pieces -- human reachability forms one connected region (paper
Sec. VI-A); how many were redrawn is reported in ``Population.redrawn``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

import json
from functools import lru_cache
from pathlib import Path

from .anchors import (
    ANCHOR_TABLE_VERSION,
    CONDITIONS,
    OOD_CONDITIONS,
    Condition,
    elevation_margin,
    humerus_elevation_plane,
    rotation_margin,
)
from .field import (
    DEFAULT_ALPHA,
    DEFAULT_NEGATIVE_PER_PAIR,
    DEFAULT_PER_PAIR,
    FieldParams,
    canonical_order,
    default_structure,
    occupancy_grid,
)
from .space import SPACE, JointSpace

POPULATION_VERSION = "1.2"

#: Seed of the generated test users (calibrate's participants, bench active's test
#: populations): never a training population's seed (0 by default).
TEST_POPULATION_SEED = 1_000_003


@dataclass
class GeneratorConfig:
    """Knobs of the generator (defaults are the shipped population's)."""

    per_pair: int = DEFAULT_PER_PAIR
    negative_per_pair: int = DEFAULT_NEGATIVE_PER_PAIR
    alpha: float = DEFAULT_ALPHA
    bound_noise_deg: float = 6.0
    min_span_deg: float = 25.0
    normal_fraction: float = 0.15
    weight_range: tuple[float, float] = (0.6, 1.6)
    neg_amplitude: tuple[float, float] = (0.05, 0.55)  # x half of the pair's smaller span
    pos_amplitude: tuple[float, float] = (0.02, 0.25)
    scale_range: tuple[float, float] = (0.15, 0.45)  # x the pair joint's span
    min_volume: float = 0.002  # fraction of the 16^4 grid; emptier users are redrawn
    require_connected: bool = True  # redraw users whose 16^4 envelope is in several pieces
    primitive_gain: float = 1.0  # OOD users use 1.5
    active_fraction: float = 0.2  # chance that a generic primitive is present
    # The healthy shoulder's coupled limits (step 3). On by default: the shipped model
    # (data/default_model.pt) is trained on this population, and 'in distribution'
    # (bench active, the studies' generated participants) means its training
    # distribution. coupled_limits=False gives the box-only population of version 1.0.
    coupled_limits: bool = True


@dataclass
class Population:
    """A batch of generated users."""

    params: FieldParams  # batch, canonical primitive order
    conditions: list[str]
    severity: np.ndarray
    seed: int
    kind: str
    redrawn: int = 0
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.conditions)

    def metadata(self) -> dict:
        return {
            "kind": self.kind,
            "seed": self.seed,
            "size": len(self),
            "population_version": POPULATION_VERSION,
            "anchor_table_version": ANCHOR_TABLE_VERSION,
            "redrawn": self.redrawn,
            **self.meta,
        }


#: Joint pairs that carry the healthy shoulder's coupled limits, and how many
#: subtractive slots of the pair each takes (of ``negative_per_pair``).
COUPLED_PAIRS: tuple[tuple[int, int], ...] = ((0, 1), (0, 2), (1, 2))
#: Subtractive slots each coupled pair's healthy limit takes: the elevation limit is two
#: corners, the axial arc three features (ER and IR limits that move in opposite ways).
#: Where a condition's own coupling falls on a full pair it replaces the template
#: primitive nearest its corner (the condition's restriction is the stronger there).
COUPLED_PER_PAIR: dict[tuple[int, int], int] = {(0, 1): 2, (0, 2): 3, (1, 2): 3}


def coupled_margin(pair: tuple[int, int], x, y) -> np.ndarray:
    """Healthy coupled-limit margin [rad] on a joint pair (>= 0 reachable), the other two
    joints at neutral: elevation vs plane on (abduction, flexion); the axial arc vs
    elevation on (abduction, rotation) and (flexion, rotation), where the humerus's
    elevation is |abduction| or |flexion| (:func:`reach_drake.anchors.humerus_elevation_plane`
    with the other shoulder angle at 0)."""
    if tuple(pair) == (0, 1):
        return elevation_margin(x, y)
    if tuple(pair) in ((0, 2), (1, 2)):
        return rotation_margin(np.abs(x), y)
    raise ValueError(f"no coupled limit on joint pair {pair}; pairs are {COUPLED_PAIRS}")


def _healthy_box() -> np.ndarray:
    return np.deg2rad(np.asarray(CONDITIONS["normal"].mild, float))  # (4, 2)


def _pair_base(x, y, lo, hi, alpha):
    from .field import _smin2_np, _sminn_np

    h = np.stack([_smin2_np(x - lo[0], hi[0] - x, alpha), _smin2_np(y - lo[1], hi[1] - y, alpha)], -1)
    return _sminn_np(h, alpha)


def _template_field(p, x, y, d, k, grad: bool = False):
    """d - sum_c g_c at (x, y) for k Gaussians p = (cx, cy, log sx, log sy, theta, log a)
    per primitive; with ``grad`` also d f / d p, (6k, M)."""
    g_all = 0.0
    jac = []
    for c in range(k):
        cx, cy, lsx, lsy, th, la = p[6 * c:6 * c + 6]
        ct, st = np.cos(th), np.sin(th)
        dx, dy = x - cx, y - cy
        u, v = ct * dx + st * dy, -st * dx + ct * dy
        isx, isy = np.exp(-2 * lsx), np.exp(-2 * lsy)
        g = np.exp(la) * np.exp(-(u * u * isx + v * v * isy))
        g_all = g_all + g
        if grad:
            # d f / d p = -d g / d p = g dQ/dp (Q the quadratic form), -g for log a
            jac += [g * (-2 * u * isx * ct + 2 * v * isy * st),
                    g * (-2 * u * isx * st - 2 * v * isy * ct),
                    g * (-2 * u * u * isx), g * (-2 * v * v * isy),
                    g * (2 * u * v * (isx - isy)), -g]
    f = d - g_all
    return (f, np.stack(jac)) if grad else f


def _fit_gaussians(x0, cols, x, d, t, w, tau):
    """L-BFGS fit of Gaussians (6 numbers each, see :func:`_template_field`) whose pair
    coordinates are ``x[:, cols[c]]``: minimise the weighted mean of
    (tanh((d - sum g) / tau) - t)^2."""
    from scipy.optimize import minimize

    k = len(cols)
    wn = w / w.sum()

    def field(p):
        f, jac = d.copy(), []
        for c in range(k):
            fc, jc = _template_field(p[6 * c:6 * c + 6], x[:, cols[c][0]], x[:, cols[c][1]], 0.0, 1,
                                     grad=True)
            f += fc
            jac.append(jc)
        return f, np.concatenate(jac)

    def loss(p):
        f, jac = field(p)
        th = np.tanh(f / tau)
        r = wn * (th - t)
        return float(np.sum(r * (th - t))), jac @ (2 * r * (1 - th * th) / tau)

    bounds = []
    for c in range(k):
        lo, hi = x[:, list(cols[c])].min(0), x[:, list(cols[c])].max(0)
        span = hi - lo
        bounds += [(lo[0] - 0.5 * span[0], hi[0] + 0.5 * span[0]), (lo[1] - 0.5 * span[1], hi[1] + 0.5 * span[1]),
                   (np.log(0.02 * span[0]), np.log(2 * span[0])), (np.log(0.02 * span[1]), np.log(2 * span[1])),
                   (-np.pi, np.pi), (np.log(1e-3), np.log(float(span.max())))]
    x0 = np.clip(np.asarray(x0, float), [b[0] for b in bounds], [b[1] for b in bounds])
    p = minimize(loss, x0, jac=True, method="L-BFGS-B", bounds=bounds).x
    return p, field(p)[0]


def _kmeans_start(pts, wt, k):
    rng = np.random.default_rng(0)
    cen = pts[rng.choice(len(pts), k, replace=False, p=wt / wt.sum())]
    for _ in range(20):
        lab = np.argmin(((pts[:, None] - cen[None]) ** 2).sum(-1), 1)
        cen = np.stack([np.average(pts[lab == c], axis=0, weights=wt[lab == c])
                        if np.any(lab == c) else cen[c] for c in range(k)])
    x0 = []
    for c in range(k):
        sel = lab == c
        sd = np.sqrt(np.average((pts[sel] - cen[c]) ** 2, axis=0, weights=wt[sel])) + 0.05
        x0 += [cen[c, 0], cen[c, 1], np.log(1.5 * sd[0]), np.log(1.5 * sd[1]), 0.0,
               np.log(1.5 * wt[sel].max())]
    return x0


TEMPLATES_FILE = Path(__file__).resolve().parent / "data" / "coupled_templates.json"
"""The shipped result of :func:`fit_coupled_templates` (the fit takes ~40 CPU-s)."""


def _template_key(alpha, n2, n3, tau) -> dict:
    from .anchors import COUPLED_LIMITS, CONDITIONS as _C

    return {"alpha": float(alpha), "n2": int(n2), "n3": int(n3), "tau": float(tau),
            "anchor_table_version": ANCHOR_TABLE_VERSION,
            "facts": {k: [list(f.knots), list(f.values)] for k, f in COUPLED_LIMITS.items()},
            "healthy_box_deg": [list(map(float, b)) for b in _C["normal"].mild],
            "per_pair": {f"{i},{j}": k for (i, j), k in COUPLED_PER_PAIR.items()}}


@lru_cache(maxsize=None)
def coupled_templates(alpha: float = DEFAULT_ALPHA, n2: int = 48, n3: int = 24,
                      tau: float = 0.1) -> dict:
    """The healthy coupled-limit primitives (see :func:`fit_coupled_templates`): read from
    :data:`TEMPLATES_FILE` when it was fitted with these settings and the current facts,
    otherwise fitted now."""
    key = _template_key(alpha, n2, n3, tau)
    if TEMPLATES_FILE.exists():
        data = json.loads(TEMPLATES_FILE.read_text())
        if data.get("key") == key:
            return _templates_from_json(data)
    return fit_coupled_templates(alpha, n2, n3, tau)


def _templates_from_json(data: dict) -> dict:
    out = {"agreement": float(data["agreement"])}
    for name, v in data["pairs"].items():
        pair = tuple(int(t) for t in name.split(","))
        out[pair] = {k: np.asarray(a, float) for k, a in v.items()}
    return out


def write_coupled_templates(path=TEMPLATES_FILE, alpha: float = DEFAULT_ALPHA, n2: int = 48,
                            n3: int = 24, tau: float = 0.1) -> Path:
    """Fit the templates and write them (with the settings and facts they came from)."""
    from .results import atomic_write_json

    tpl = fit_coupled_templates(alpha, n2, n3, tau)
    data = {"key": _template_key(alpha, n2, n3, tau), "agreement": tpl["agreement"],
            "pairs": {f"{i},{j}": {k: np.asarray(a).tolist() for k, a in tpl[(i, j)].items()}
                      for (i, j) in COUPLED_PAIRS}}
    atomic_write_json(Path(path), data)
    return Path(path)


def fit_coupled_templates(alpha: float = DEFAULT_ALPHA, n2: int = 48, n3: int = 24,
                          tau: float = 0.1) -> dict:
    """Subtractive primitives that draw the healthy coupled limits on the coupled pairs.

    Target: the healthy shoulder's field with its coupled limits, min(d_box, elevation
    margin, axial-arc margin at the humerus's elevation) over the (abduction, flexion,
    rotation) box of the joint space (elbow out of it), where d_box is the soft distance
    to the healthy box (``CONDITIONS["normal"].mild``, unit weights) and the margins are
    :func:`reach_drake.anchors.elevation_margin` and :func:`~reach_drake.anchors.rotation_margin`.
    ``COUPLED_PER_PAIR[pair]`` Gaussians of the field's form (Eq. 5) per pair are fitted so
    that d_box - sum g matches it: least squares on tanh(f / tau), L-BFGS. Each pair is
    first fitted alone on an n2 x n2 grid of its plane (:func:`coupled_margin`, the third
    joint at neutral; start: weighted k-means of the carved cells, seed 0), then all
    together on an n3^3 grid of the three joints, so the two rotation pairs do not both
    carve the same neutral-posture limit. Deterministic.

    Returns {pair: dict(centers (k, 2), scales (k, 2), rotations (k,), amplitudes (k,))}
    and under ``"agreement"`` the share of the healthy box's n3^3 cells whose sign the fit
    gets right.
    """
    box = _healthy_box()
    x0, cols = [], []
    for pair in COUPLED_PAIRS:
        i, j = pair
        k = COUPLED_PER_PAIR[pair]
        xs = np.linspace(SPACE.lower[i], SPACE.upper[i], n2)
        ys = np.linspace(SPACE.lower[j], SPACE.upper[j], n2)
        x, y = (a.ravel() for a in np.meshgrid(xs, ys, indexing="ij"))
        d = _pair_base(x, y, box[[i, j], 0], box[[i, j], 1], alpha)
        m = coupled_margin(pair, x, y)
        carve = np.where(d > 0, np.maximum(d - m, 0.0), 0.0)
        start = _kmeans_start(np.stack([x, y], -1)[carve > 0], carve[carve > 0], k)
        p, _ = _fit_gaussians(start, [(0, 1)] * k, np.stack([x, y], -1), d,
                              np.tanh(np.minimum(d, m) / tau), (d > -0.05).astype(float), tau)
        x0 += list(p)
        cols += [pair] * k
    from .field import _smin2_np, _sminn_np

    axes = [np.linspace(SPACE.lower[j], SPACE.upper[j], n3) for j in range(3)]
    x = np.stack([a.ravel() for a in np.meshgrid(*axes, indexing="ij")], -1)
    d = _sminn_np(np.stack([_smin2_np(x[:, j] - box[j, 0], box[j, 1] - x[:, j], alpha)
                            for j in range(3)], -1), alpha)
    elev, _ = humerus_elevation_plane(x[:, 0], x[:, 1])
    m = np.minimum(elevation_margin(x[:, 0], x[:, 1]), rotation_margin(elev, x[:, 2]))
    t = np.tanh(np.minimum(d, m) / tau)
    p, f = _fit_gaussians(x0, cols, x, d, t, (d > -0.05).astype(float), tau)
    p = p.reshape(-1, 6)
    out = {"agreement": float(((f >= 0) == (t >= 0))[d > 0].mean())}
    for pair in COUPLED_PAIRS:
        sel = [c for c, pr in enumerate(cols) if pr == pair]
        q = p[sel]
        out[pair] = {"centers": q[:, :2].copy(), "scales": np.exp(q[:, 2:4]),
                     "rotations": (q[:, 4] + np.pi / 2) % np.pi - np.pi / 2,
                     "amplitudes": np.exp(q[:, 5])}
    return out


def _coupled_primitives(pair, lo, hi, alpha):
    """The healthy templates of one pair scaled to a user's box about the neutral posture:
    each primitive's coordinates scale, per joint, by the user's limit on the side of 0
    where it sits relative to the healthy limit (an anisotropic homothety; the Gaussian's
    covariance transforms with it and its amplitude, a distance, by the geometric mean)."""
    tpl = coupled_templates(alpha)[pair]
    ref = _healthy_box()
    i, j = pair
    cs, ss, rs, amps = [], [], [], []
    for c, sc, th, a in zip(tpl["centers"], tpl["scales"], tpl["rotations"], tpl["amplitudes"]):
        kk = np.empty(2)
        for a_, jj in enumerate((i, j)):
            if c[a_] >= 0:
                kk[a_] = hi[jj] / ref[jj, 1]
            else:
                kk[a_] = lo[jj] / ref[jj, 0]
        kk = np.clip(kk, 0.05, 1.3)
        rmat = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        cov = kk[:, None] * (rmat @ np.diag(sc**2) @ rmat.T) * kk[None, :]
        ev, vec = np.linalg.eigh(cov)
        # keep the template's first axis first (continuity across users)
        first = int(np.argmax(np.abs(vec.T @ rmat[:, 0])))
        order = [first, 1 - first]
        ax = vec[:, order[0]]
        cs.append(kk * c)
        ss.append(np.sqrt(np.maximum(ev[order], 1e-12)))
        rs.append((np.arctan2(ax[1], ax[0]) + np.pi / 2) % np.pi - np.pi / 2)
        amps.append(a * np.sqrt(kk[0] * kk[1]))
    return np.asarray(cs), np.asarray(ss), np.asarray(rs), np.asarray(amps)


def _one_user(rng, bounds_deg, couplings, cfg: GeneratorConfig, space: JointSpace):
    b = np.deg2rad(np.asarray(bounds_deg, float))
    b = b + rng.normal(0.0, np.deg2rad(cfg.bound_noise_deg), size=b.shape)
    lo = np.clip(b[:, 0], space.lower, space.upper)
    hi = np.clip(b[:, 1], space.lower, space.upper)
    min_span = np.deg2rad(cfg.min_span_deg)
    short = hi - lo < min_span
    mid = np.clip((lo + hi) / 2, space.lower + min_span / 2, space.upper - min_span / 2)
    lo = np.where(short, mid - min_span / 2, lo)
    hi = np.where(short, mid + min_span / 2, hi)
    w = np.exp(rng.uniform(*np.log(cfg.weight_range), size=4))

    pairs, signs = default_structure(cfg.per_pair, cfg.negative_per_pair)
    k = len(signs)
    centers = np.empty((k, 2))
    scales = np.empty((k, 2))
    rot = rng.uniform(-np.pi / 2, np.pi / 2, size=k)
    amp = np.empty(k)
    span = hi - lo
    coupled = {c.pair: c for c in couplings}
    used = set()
    anatomical = {}
    if cfg.coupled_limits:
        for pair in COUPLED_PAIRS:
            prims = list(zip(*_coupled_primitives(pair, lo, hi, cfg.alpha)))
            c = coupled.get(pair)
            if c is not None and len(prims) >= cfg.negative_per_pair:
                corner = np.where(np.asarray(c.corner) > 0, hi[list(pair)], lo[list(pair)])
                near = int(np.argmin([np.sum(((p[0] - corner) / span[list(pair)]) ** 2) for p in prims]))
                prims.pop(near)
            anatomical[pair] = prims[:cfg.negative_per_pair]
    for idx in range(k):
        i, j = pairs[idx]
        pspan = span[[i, j]]
        plo, phi = lo[[i, j]], hi[[i, j]]
        half = 0.5 * pspan.min()
        if signs[idx] < 0 and anatomical.get((i, j)):
            # the healthy coupled limit, scaled to this user (step 3); no random draws
            centers[idx], scales[idx], rot[idx], amp[idx] = anatomical[(i, j)].pop(0)
            continue
        scales[idx] = rng.uniform(*cfg.scale_range, size=2) * pspan
        active = rng.random() < cfg.active_fraction
        if not active and not (signs[idx] < 0 and (i, j) in coupled and (i, j) not in used):
            # an absent primitive: zero amplitude at a canonical place (carries no information)
            centers[idx] = (plo + phi) / 2
            scales[idx] = 0.3 * pspan
            rot[idx] = 0.0
            amp[idx] = 0.0
            continue
        if signs[idx] < 0:
            c = coupled.get((i, j))
            if c is not None and (i, j) not in used:
                # the condition's coupling: a strong carve at its corner
                used.add((i, j))
                corner = np.where(np.asarray(c.corner) > 0, phi, plo)
                centers[idx] = corner + rng.normal(0, 0.05, 2) * pspan
                amp[idx] = c.strength * half * rng.uniform(0.7, 1.1)
                scales[idx] = rng.uniform(0.3, 0.5, size=2) * pspan
                continue
            # generic carve: at a corner or an edge of the pair's box
            t = rng.uniform(0, 1, 2)
            snap = rng.random() < 0.6  # corner (both snapped) or edge (one snapped)
            axis = rng.integers(2)
            for a in range(2):
                if snap or a == axis:
                    t[a] = float(rng.integers(2))
            centers[idx] = plo + t * pspan
            amp[idx] = rng.uniform(*cfg.neg_amplitude) * half * cfg.primitive_gain
        else:
            # generic expansion just outside an edge of the pair's box
            t = rng.uniform(0.15, 0.85, 2)
            a = rng.integers(2)
            t[a] = float(rng.integers(2))
            out = np.zeros(2)
            out[a] = (1.0 if t[a] > 0.5 else -1.0) * rng.uniform(-0.05, 0.1) * pspan[a]
            centers[idx] = plo + t * pspan + out
            amp[idx] = rng.uniform(*cfg.pos_amplitude) * half * cfg.primitive_gain
    return FieldParams(
        lower=lo, upper=hi, weights=w, centers=centers, scales=scales, rotations=rot,
        amplitudes=amp, signs=signs, pairs=pairs, alpha=cfg.alpha,
    )


def _islands(occ: np.ndarray) -> np.ndarray:
    from .envelopes import count_islands_batch

    return count_islands_batch(occ)


def _draw(n, seed, sampler, cfg: GeneratorConfig, kind: str, space: JointSpace) -> Population:
    if int(n) != n or n < 1:
        raise ValueError(f"population size must be a positive integer; got {n!r}")
    rng = np.random.default_rng(seed)
    items, names, sev = [], [], []
    redrawn = 0
    while len(items) < n:
        need = n - len(items)
        batch, bn, bs = [], [], []
        for _ in range(need):
            name, bounds, couplings, s = sampler(rng)
            batch.append(_one_user(rng, bounds, couplings, cfg, space))
            bn.append(name)
            bs.append(s)
        stacked = FieldParams.stack(batch)
        occ = occupancy_grid(stacked, 16, space=space)
        vol = occ.mean(axis=1)
        ok = vol >= cfg.min_volume
        if cfg.require_connected:
            ok &= _islands(occ) == 1
        for p, name, s, good in zip(batch, bn, bs, ok):
            if good:
                items.append(p)
                names.append(name)
                sev.append(s)
            else:
                redrawn += 1
    params = canonical_order(FieldParams.stack(items))
    return Population(params=params, conditions=names, severity=np.asarray(sev), seed=int(seed),
                      kind=kind, redrawn=redrawn, meta={"generator": vars(cfg).copy()})


def generate(n: int = 10_000, seed: int = 0, *, config: GeneratorConfig | None = None,
             space: JointSpace = SPACE) -> Population:
    """In-distribution users: training conditions, severity in [0, 1]."""
    cfg = config or GeneratorConfig()
    names = [c for c in CONDITIONS if c != "normal"]

    def sampler(rng):
        if rng.random() < cfg.normal_fraction:
            c = CONDITIONS["normal"]
        else:
            c = CONDITIONS[names[rng.integers(len(names))]]
        s = float(rng.random())
        return c.name, c.bounds_deg(s), c.couplings, s

    return _draw(n, seed, sampler, cfg, "in_distribution", space)


def _mixture(a: Condition, b: Condition, sa: float, sb: float):
    ba, bb = a.bounds_deg(sa), b.bounds_deg(sb)
    bounds = np.stack([np.maximum(ba[:, 0], bb[:, 0]), np.minimum(ba[:, 1], bb[:, 1])], axis=1)
    # keep a valid interval where the two disagree completely
    bad = bounds[:, 0] >= bounds[:, 1] - 10
    bounds[bad] = np.stack([ba[bad, 0], ba[bad, 1]], axis=1)
    return bounds, a.couplings + b.couplings


def generate_ood(n: int = 1_000, seed: int = 1, *, config: GeneratorConfig | None = None,
                 space: JointSpace = SPACE) -> Population:
    """Out-of-distribution users (see module docstring): unseen conditions, mixtures of two
    training conditions, and severities beyond the training range."""
    cfg = config or GeneratorConfig(primitive_gain=1.5)
    train = [c for c in CONDITIONS if c != "normal"]
    unseen = list(OOD_CONDITIONS)

    def sampler(rng):
        mode = rng.integers(3)
        if mode == 0:
            c = OOD_CONDITIONS[unseen[rng.integers(len(unseen))]]
            s = float(rng.random())
            return c.name, c.bounds_deg(s), c.couplings, s
        if mode == 1:
            i, j = rng.choice(len(train), size=2, replace=False)
            a, b = CONDITIONS[train[i]], CONDITIONS[train[j]]
            sa, sb = rng.random(2) * 0.8
            bounds, couplings = _mixture(a, b, sa, sb)
            return f"{a.name}+{b.name}", bounds, couplings, float(max(sa, sb))
        c = CONDITIONS[train[rng.integers(len(train))]]
        s = float(rng.uniform(1.0, 1.35))
        return c.name + "@extreme", c.bounds_deg(s), c.couplings, s

    return _draw(n, seed, sampler, cfg, "out_of_distribution", space)


def fill_ratio(occ, n: int = 16) -> np.ndarray:
    """Envelope volume / volume of its own bounding box, on the n^4 grid.

    ``occ``: boolean occupancy (n^4,) or (B, n^4) in grid C order. The bounding box is
    the smallest axis-aligned block of cells holding every occupied cell. A box-shaped
    envelope gives 1; coupled limits carve it and lower it (the shared real arms fill
    7-29% of theirs, README "Generated users vs real arms"). Empty envelopes give 0.
    """
    occ = np.asarray(occ, bool)
    single = occ.ndim == 1
    g = occ.reshape((-1,) + (n,) * 4)
    out = np.zeros(g.shape[0])
    for b in range(g.shape[0]):
        cells = g[b].sum()
        if cells == 0:
            continue
        ext = 1
        for ax in range(4):
            other = tuple(a for a in range(4) if a != ax)
            hit = np.flatnonzero(g[b].any(axis=other))
            ext *= hit[-1] - hit[0] + 1
        out[b] = cells / ext
    return out[0] if single else out
