"""Loss terms of the latent model (paper Sec. IV-B, IV-C).

* :func:`recon_loss` -- smooth-L1 on box and primitive parameters (Eq. 8);
* :func:`geometric_loss` -- mean-normalised latent vs Hamming distances (Eq. 9);
* :func:`covariance_loss` -- against dimensional collapse (variance hinge and
  off-diagonal covariance, in the style of VICReg);
* :func:`prior_loss` -- l2 toward the origin;
* :func:`soft_assignment` (Eq. 10) and :func:`triplet_loss` -- anchor structure with
  cosine distance and a margin, on confidently assigned samples only.

Every function takes plain tensors so each can be checked on a tiny hand-made batch.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F


def recon_loss(y_pred, y_true, box_dims: slice) -> tuple[torch.Tensor, torch.Tensor]:
    """(L_box, L_prim): smooth-L1 on the box block and on the primitive block."""
    box = F.smooth_l1_loss(y_pred[..., box_dims], y_true[..., box_dims])
    prim = F.smooth_l1_loss(y_pred[..., box_dims.stop:], y_true[..., box_dims.stop:])
    return box, prim


def chunked_argmin(n: int, chunk: int, block_loss) -> torch.Tensor:
    """Column index (B,) of each row's minimum of a (B, n) loss matrix that is built in
    blocks of at most ``chunk`` columns: ``block_loss(start, stop)`` returns the (B,
    stop - start) block. Ties go to the lower index. Used by the held-out code inference
    to find each user's nearest training code without holding all B x n losses."""
    best = arg = None
    for s in range(0, n, chunk):
        lo, idx = block_loss(s, min(s + chunk, n)).min(1)
        if best is None:
            best, arg = lo, idx + s
        else:
            better = lo < best
            best, arg = torch.where(better, lo, best), torch.where(better, idx + s, arg)
    return arg


def hamming(a: torch.Tensor, b: torch.Tensor | None = None) -> torch.Tensor:
    """Pairwise Hamming distances between binary signatures (B, C) (float 0/1)."""
    b = a if b is None else b
    return a.sum(1, keepdim=True) + b.sum(1)[None] - 2.0 * (a @ b.T)


def _pairs_upper(n: int, device=None):
    return torch.triu_indices(n, n, offset=1, device=device)


def geometric_loss(z: torch.Tensor, d_geo: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Eq. (9): mean over pairs of (d_z / mean d_z - d_geo / mean d_geo)^2.

    ``d_geo`` is the (B, B) matrix of geometric (Hamming) distances of the batch.
    """
    i, j = _pairs_upper(z.shape[0], z.device)
    dz = torch.sqrt(((z[i] - z[j]) ** 2).sum(-1) + eps)
    dg = d_geo[i, j]
    return ((dz / (dz.mean() + eps) - dg / (dg.mean() + eps)) ** 2).mean()


def covariance_loss(z: torch.Tensor, std_target: float = 1.0, eps: float = 1e-4) -> torch.Tensor:
    """Variance hinge (each latent dimension keeps std >= target) plus the squared
    off-diagonal covariance, normalised by the dimension."""
    zc = z - z.mean(0)
    var = zc.var(0) + eps
    hinge = F.relu(std_target - torch.sqrt(var)).mean()
    cov = zc.T @ zc / max(z.shape[0] - 1, 1)
    off = cov - torch.diag(torch.diag(cov))
    return hinge + (off**2).sum() / z.shape[1]


def prior_loss(z: torch.Tensor) -> torch.Tensor:
    return (z**2).sum(-1).mean()


def soft_assignment(bounds_deg: np.ndarray, anchors: np.ndarray, anchor_labels: list[str],
                    sigma_deg: float = 10.0) -> tuple[np.ndarray, list[str]]:
    """Eq. (10): p(c | i) from ROM bounds (N, 8) and anchor variants (K, 8), degrees.

    Returns (N, C) probabilities over the distinct conditions (in first-seen order) and
    the condition names. Computed in log space, so far-away samples do not underflow.
    """
    bounds_deg = np.asarray(bounds_deg, float)
    anchors = np.asarray(anchors, float)
    if bounds_deg.ndim != 2 or bounds_deg.shape[1] != anchors.shape[1]:
        raise ValueError(f"bounds must be (N, {anchors.shape[1]}); got {bounds_deg.shape}")
    names = list(dict.fromkeys(anchor_labels))
    logk = -((bounds_deg[:, None, :] - anchors[None]) ** 2).sum(-1) / (2 * sigma_deg**2)  # (N, K)
    m = logk.max(1, keepdims=True)
    k = np.exp(logk - m)
    lab = np.asarray([names.index(a) for a in anchor_labels])
    num = np.stack([k[:, lab == c].sum(1) for c in range(len(names))], axis=1)
    return num / num.sum(1, keepdims=True), names


def cosine_distance(a, b):
    return 1.0 - F.cosine_similarity(a, b, dim=-1)


def triplet_loss(z: torch.Tensor, labels: torch.Tensor, confident: torch.Tensor,
                 margin: float = 0.5, generator: torch.Generator | None = None) -> torch.Tensor:
    """Triplet loss with cosine distance over the confident samples of a batch.

    For every confident sample (anchor) a positive with the same label and a negative
    with another label are drawn at random among the confident samples of the batch;
    ``relu(d(a, p) - d(a, n) + margin)`` is averaged. Zero when no triplet exists.
    """
    idx = torch.nonzero(confident, as_tuple=True)[0]
    if idx.numel() < 3:
        return z.sum() * 0.0
    lab = labels[idx]
    same = lab[:, None] == lab[None]
    eye = torch.eye(len(idx), dtype=torch.bool, device=z.device)
    pos_ok, neg_ok = same & ~eye, ~same
    has = pos_ok.any(1) & neg_ok.any(1)
    if not has.any():
        return z.sum() * 0.0
    r = torch.rand(len(idx), len(idx), generator=generator, device=z.device)
    p = torch.where(pos_ok, r, -1.0).argmax(1)
    n = torch.where(neg_ok, r, -1.0).argmax(1)
    a = torch.nonzero(has, as_tuple=True)[0]
    za, zp, zn = z[idx[a]], z[idx[p[a]]], z[idx[n[a]]]
    return F.relu(cosine_distance(za, zp) - cosine_distance(za, zn) + margin).mean()
