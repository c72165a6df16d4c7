"""How real envelopes differ in shape from generated users, beyond the fill ratio.

    .venv/bin/python studies/real_shape.py [DATA_DIR] [--users 3000] [--seed 11] [--out OUT.json]

Two measurements on the 16^4 grid (a diagnosis; nothing here is fitted or shipped):

1. *Pairwise structure.* For each envelope: its fill ratio (volume / bounding box), the
   fill of each of its six 2-D projections within the projected bounding box, and the IoU
   of the envelope with the intersection of its six projections (1 when the envelope is
   determined by pairwise constraints, lower the more it depends on three or four joints
   at once). The shared real arms (one-class SVM envelopes) against generated users of
   the default population.
2. *Would thinner generated users match real envelopes better?* The best single IoU with
   each real envelope among ``--users`` generated users, as generated and after
   intersecting each with a random correlated ellipsoid in its own box (centre offset
   U(-0.3, 0.3), a Haar-random rotation, semi-axes U(a, b) of the box half-widths, for
   three (a, b) ranges fixed before the run). The default population's best member is
   the ceiling any latent model trained on it approaches (README, "Generated users vs
   real arms").
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

PAIRS = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))
AXES = ((0.5, 1.2), (0.4, 1.0), (0.6, 1.5))


def pairwise_structure(occ: np.ndarray, n: int = 16) -> dict:
    """Fill ratio, 2-D projection fills and the pairwise-intersection IoU of one envelope."""
    from reach_drake.population import fill_ratio

    o = np.asarray(occ, bool).reshape((n,) * 4)
    if not o.any():
        raise ValueError("empty envelope")
    idx = np.argwhere(o)
    lo, hi = idx.min(0), idx.max(0)
    proj, inter = [], np.ones_like(o)
    for i, j in PAIRS:
        p = o.any(axis=tuple(k for k in range(4) if k not in (i, j)))
        proj.append(float(p[lo[i]:hi[i] + 1, lo[j]:hi[j] + 1].mean()))
        shape = [1] * 4
        shape[i] = shape[j] = n
        inter &= p.reshape(shape)
    return {"fill": float(fill_ratio(o.ravel())), "projection_fill": np.round(proj, 3).tolist(),
            "pairwise_intersection_iou": float((o & inter).sum() / (o | inter).sum())}


def ellipsoid_cut(occ: np.ndarray, lower: np.ndarray, upper: np.ndarray, q: np.ndarray, axes, rng) -> np.ndarray:
    """Each user's occupancy (B, n^4) intersected with a random correlated ellipsoid in its box."""
    from scipy.stats import special_ortho_group

    out = np.zeros_like(occ)
    for k in range(occ.shape[0]):
        c, h = (lower[k] + upper[k]) / 2, (upper[k] - lower[k]) / 2
        d = (q - c) / h - rng.uniform(-0.3, 0.3, 4)
        rot = special_ortho_group.rvs(4, random_state=rng)
        a = rot @ np.diag(1 / rng.uniform(*axes, 4) ** 2) @ rot.T
        out[k] = occ[k] & (np.einsum("ni,ij,nj->n", d, a, d) <= 1)
    return out


def best_iou(occ: np.ndarray, real: np.ndarray) -> np.ndarray:
    """Best IoU with each real envelope (R, n^4) over the users occ (B, n^4)."""
    inter = occ.astype(np.float32) @ real.T.astype(np.float32)
    union = occ.sum(1)[:, None] + real.sum(1)[None] - inter
    return (inter / np.maximum(union, 1)).max(0)


def main(argv=None) -> int:
    from reach_drake.envelopes import DEFAULT_DATA_DIR, fit_envelope, load_learning_rom_dir
    from reach_drake.field import occupancy_grid
    from reach_drake.population import fill_ratio, generate
    from reach_drake.results import atomic_write_json
    from reach_drake.space import SPACE

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data_dir", nargs="?", type=Path, default=DEFAULT_DATA_DIR)
    ap.add_argument("--users", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    if not a.data_dir.is_dir():
        raise SystemExit(f"real_shape: error: {a.data_dir} is not a folder of learning-rom .mat files")
    if a.users < 8:
        raise SystemExit(f"real_shape: error: --users must be >= 8; got {a.users}")
    q = SPACE.grid(16)
    real = {r.name: fit_envelope(r.q, name=r.name).decision(q) >= 0 for r in load_learning_rom_dir(a.data_dir)}
    names = list(real)
    R = np.stack([real[k] for k in names])
    out = {"users": a.users, "seed": a.seed, "real": {}, "generated_examples": [], "best_single_iou": {}}
    for k in names:
        out["real"][k] = pairwise_structure(real[k])
        print(k, out["real"][k], flush=True)
    pop = generate(a.users, seed=a.seed)
    occ = occupancy_grid(pop.params).reshape(a.users, -1)
    for k in range(8):
        if occ[k].any():
            out["generated_examples"].append(pairwise_structure(occ[k]))
    g = out["generated_examples"]
    print("generated (8 users): fill", [round(x["fill"], 3) for x in g], "pairwise-intersection IoU",
          [round(x["pairwise_intersection_iou"], 3) for x in g], flush=True)
    rng = np.random.default_rng(0)
    variants = [("as generated", occ)] + [
        (f"ellipsoid semi-axes U{ax}", ellipsoid_cut(occ, pop.params.lower, pop.params.upper, q, ax, rng))
        for ax in AXES]
    for label, o in variants:
        b = best_iou(o, R)
        fr = fill_ratio(o)
        out["best_single_iou"][label] = {"per_arm": dict(zip(names, np.round(b, 3).tolist())),
                                         "mean": round(float(b.mean()), 3),
                                         "fill_p5_p50_p95": np.percentile(fr[fr > 0], [5, 50, 95]).round(3).tolist()}
        print(f"{label}: best single IoU per arm {np.round(b, 3).tolist()}, mean {b.mean():.3f}; "
              f"fill p5/p50/p95 {out['best_single_iou'][label]['fill_p5_p50_p95']}", flush=True)
    if a.out:
        atomic_write_json(a.out, out)
        print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
