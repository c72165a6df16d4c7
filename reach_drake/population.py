"""Synthetic users: clinical anchors -> parameter perturbation -> plausible fields.

A generated user is a compositional field (:mod:`reach_drake.field`) built in four steps:

1. a condition (from :data:`reach_drake.anchors.CONDITIONS`) and a severity s;
2. the base box from the condition's ROM bounds at s, perturbed per joint (Gaussian,
   ``bound_noise_deg``), kept inside the joint space with a minimum span;
3. the condition's coupling patterns as strong subtractive primitives at their corner;
4. generic primitives on every joint pair (3 subtractive, 2 additive per pair by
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

from .anchors import ANCHOR_TABLE_VERSION, CONDITIONS, OOD_CONDITIONS, Condition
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

POPULATION_VERSION = "1.0"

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
    for idx in range(k):
        i, j = pairs[idx]
        pspan = span[[i, j]]
        plo, phi = lo[[i, j]], hi[[i, j]]
        half = 0.5 * pspan.min()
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
