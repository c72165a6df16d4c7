"""Prior log-weights for the belief: uniform, grid and text priors (paper Sec. VI-B, Table II).

The belief (:class:`reach_drake.belief.Belief`) is a categorical distribution over a bank
of members -- the latent model's training embeddings, optionally followed by reference
users (:class:`reach_drake.references.ReferenceBank`). A prior is a vector of
log-weights over that bank.

* **Uniform** -- zeros (the paper's default).
* **Grid** -- the uniform prior updated with the outcomes of 6 fixed, grid-sampled
  queries (:func:`grid_queries`). Which 6: the cell centres of a 3^4 grid over Q (levels
  at 1/6, 1/2 and 5/6 of each joint's range) on which the *uniform* prior's predictive
  p_bar(q) is most uncertain (largest binary entropy), taken greedily at least
  ``GRID_MIN_DISTANCE`` apart in normalised joint units, so the six probe different
  regions where the population disagrees. The design is chosen from the bank before any
  user is seen -- it is not adaptive -- and each point is snapped to the nearest
  candidate of the belief's pool.
* **Text** -- a description -> :func:`reach_drake.knowledge.estimate_rom` -> per-joint
  ROM bounds t (degrees) with uncertainties sigma -> **inversion through the decoder**
  (:func:`invert_bounds`): z* minimising

      0.5 sum_k ((b_k(z) - t_k) / sigma_k)^2 + 0.5 lambda (z - mu)^T diag(1/v) (z - mu)

  where b(z) are the decoded box bounds (the codec's ``lower``/``upper``, degrees) and
  (mu, v) the mean and variance of the training embeddings (the latent prior as
  regulariser); Adam from the training embedding whose box is closest to t. The decoded
  bounds b(z*) are the text's bounds projected onto what the model can represent. Every
  bank member i -- latent embedding or reference alike -- then gets the log-weight of a
  Gaussian likelihood of its own box bounds B_i given b(z*):

      l_i = -0.5 sum_k ((B_ik - b_k(z*)) / (tau sigma_k))^2

  with temperature ``tau`` (``TEXT_PRIOR_TEMPERATURE``). An unmatched or empty
  description (the reasoner's population prior) gives the uniform prior.

Torch is used for the inversion only; no pydrake.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .space import SPACE, JointSpace

GRID_QUERIES = 6
GRID_LEVELS = (1 / 6, 1 / 2, 5 / 6)
GRID_MIN_DISTANCE = 0.5
"""Minimum distance between two grid queries in normalised joint units ([0, 1] per joint):
two grid cells apart on one joint (2/3) or one apart on two joints (0.47 -> excluded)."""

TEXT_PRIOR_TEMPERATURE = 2.0
"""tau: the prior's kernel width as a multiple of the reasoner's per-bound sigma. 1 would
trust the text's figures as if they were measurements of this person; the KB's figures
are population figures (a stage's range, not the person's) and a generated user's box
is the condition's bounds plus 6 deg noise per bound, so the kernel is widened twofold.
Set a priori, not tuned on any study's users (``reach-drake study prior --temperature``
measures other values)."""

INVERSION_PRIOR_WEIGHT = 1.0
INVERSION_STEPS = 150
INVERSION_LR = 0.05


def uniform_logits(n: int) -> np.ndarray:
    """The uniform prior over ``n`` members."""
    if int(n) != n or n < 1:
        raise ValueError(f"bank size must be a positive integer; got {n!r}")
    return np.zeros(int(n))


# ------------------------------------------------------------------------- grid
def grid_design(space: JointSpace = SPACE, levels=GRID_LEVELS) -> np.ndarray:
    """All len(levels)^4 cell centres (radians)."""
    axes = [space.lower[j] + np.asarray(levels) * space.span[j] for j in range(space.dim)]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.reshape(-1) for m in mesh], axis=-1)


def grid_queries(bank_field_values, design: np.ndarray | None = None, *, k: int = GRID_QUERIES,
                 gamma: float = 0.05, min_distance: float = GRID_MIN_DISTANCE,
                 space: JointSpace = SPACE) -> np.ndarray:
    """The ``k`` design points (radians, (k, 4)) chosen as in the module docstring.

    ``bank_field_values`` is a callable q (M, 4) -> (N, M) field values of the bank (e.g.
    ``model.field_values``), or the (N, M) values on ``design`` already.
    """
    from scipy.special import expit

    from .belief import binary_entropy

    design = grid_design(space) if design is None else np.asarray(design, float)
    F = bank_field_values(design) if callable(bank_field_values) else np.asarray(bank_field_values)
    p = expit(np.asarray(F, dtype=float) / gamma).mean(axis=0)
    h = binary_entropy(p)
    xn = space.normalize(design)
    chosen: list[int] = []
    for i in np.argsort(-h, kind="stable"):
        if all(np.linalg.norm(xn[i] - xn[c]) >= min_distance for c in chosen):
            chosen.append(int(i))
        if len(chosen) == k:
            break
    for i in np.argsort(-h, kind="stable"):  # fewer than k far enough apart: fill by entropy
        if len(chosen) == k:
            break
        if int(i) not in chosen:
            chosen.append(int(i))
    return design[chosen]


def snap_to_pool(pool, q: np.ndarray) -> np.ndarray:
    """Indices of the pool candidates nearest (normalised distance) to each row of q,
    without repeats."""
    qn = SPACE.normalize(np.atleast_2d(q))
    used: list[int] = []
    for row in qn:
        d = np.linalg.norm(pool.normalized - row, axis=1)
        d[used] = np.inf
        used.append(int(np.argmin(d)))
    return np.asarray(used)


# ------------------------------------------------------------------------- text
def _latent_model(bank):
    """The LatentModel behind a bank (a LatentModel or a ReferenceBank)."""
    return getattr(bank, "model", bank) if not hasattr(bank, "decoder") else bank


def member_box_bounds_deg(bank) -> np.ndarray:
    """(N, 8) box bounds in degrees (lower then upper) of every bank member."""
    params = bank.decode()
    return np.rad2deg(np.concatenate([params.lower, params.upper], axis=-1))


@dataclass
class Inversion:
    """Result of :func:`invert_bounds`."""

    z: np.ndarray  # (latent_dim,)
    bounds_deg: np.ndarray  # (8,) decoded box bounds of z
    target_deg: np.ndarray  # (8,)
    sigma_deg: np.ndarray  # (8,)
    loss: float
    init_index: int
    history: list = field(default_factory=list)

    @property
    def error_deg(self) -> np.ndarray:
        return self.bounds_deg - self.target_deg


def invert_bounds(model, target_deg, sigma_deg=None, *, steps: int = INVERSION_STEPS,
                  lr: float = INVERSION_LR, prior_weight: float = INVERSION_PRIOR_WEIGHT,
                  init_bounds_deg=None) -> Inversion:
    """z whose decoded box bounds match ``target_deg`` (8,: lower bounds then upper
    bounds, degrees), regularised by the latent prior (module docstring). ``model`` is
    a LatentModel (or a bank wrapping one); sizes are read from it. ``init_bounds_deg``
    may pass the (N, 8) decoded box bounds of the training embeddings (rows beyond N,
    e.g. reference members, are ignored) to save decoding them for the warm start."""
    import torch

    model = _latent_model(model)
    t = np.asarray(target_deg, dtype=float).reshape(-1)
    if t.shape != (8,) or not np.all(np.isfinite(t)):
        raise ValueError(f"target bounds must be 8 finite degrees (lower x4, upper x4); got {target_deg!r}")
    s = np.full(8, 10.0) if sigma_deg is None else np.broadcast_to(np.asarray(sigma_deg, float), (8,))
    if not np.all(s > 0):
        raise ValueError(f"sigma must be positive; got {sigma_deg!r}")
    codes = model.codes.detach().float()
    n = codes.shape[0]
    mu, var = codes.mean(0), codes.var(0).clamp_min(1e-6)
    # warm start: the training embedding whose decoded box is closest to the target
    if init_bounds_deg is not None and np.shape(init_bounds_deg)[0] >= n:
        B = np.asarray(init_bounds_deg, float)[:n]
    else:
        B = member_box_bounds_deg(model)
    i0 = int(np.argmin((((B - t) / s) ** 2).sum(-1)))
    z = codes[i0].clone().requires_grad_(True)
    tt, ss = torch.tensor(t, dtype=torch.float32), torch.tensor(s, dtype=torch.float32)
    mu, var = mu.float(), var.float()
    opt = torch.optim.Adam([z], lr=lr)
    hist = []

    def bounds(zz):
        d = model.codec.decode_torch(model.decoder(zz[None]))
        return torch.rad2deg(torch.cat([d["lower"], d["upper"]], dim=-1))[0]

    model.decoder.eval()
    for it in range(int(steps)):
        opt.zero_grad()
        fit = 0.5 * (((bounds(z) - tt) / ss) ** 2).sum()
        loss = fit + 0.5 * prior_weight * (((z - mu) ** 2) / var).sum()
        loss.backward()
        opt.step()
        if it % 50 == 0 or it == steps - 1:
            hist.append(float(loss.detach()))
    with torch.no_grad():
        b = bounds(z).double().numpy()
        loss = float(0.5 * (((b - t) / s) ** 2).sum()
                     + 0.5 * prior_weight * (((z - mu) ** 2) / var).sum().item())
    return Inversion(z=z.detach().numpy().copy(), bounds_deg=b, target_deg=t, sigma_deg=np.asarray(s, float),
                     loss=loss, init_index=i0, history=hist)


def box_likelihood_logits(member_bounds_deg: np.ndarray, center_deg, sigma_deg,
                          temperature: float = TEXT_PRIOR_TEMPERATURE) -> np.ndarray:
    """l_i = -0.5 sum_k ((B_ik - c_k) / (tau sigma_k))^2, shifted so max = 0."""
    B = np.asarray(member_bounds_deg, float)
    s = temperature * np.broadcast_to(np.asarray(sigma_deg, float), (8,))
    l = -0.5 * (((B - np.asarray(center_deg, float)) / s) ** 2).sum(axis=1)
    return l - l.max()


@dataclass
class TextPrior:
    """A text prior: the log-weights and how they were made."""

    logits: np.ndarray
    estimate: object  # knowledge.RomEstimate
    inversion: Inversion | None
    uniform: bool  # True when the description was empty or unmatched

    def summary(self) -> dict:
        w = np.exp(self.logits - self.logits.max())
        w /= w.sum()
        out = {"uniform": self.uniform, "effective_members": float(1.0 / np.sum(w**2)),
               "estimate": self.estimate.to_dict()}
        if self.inversion is not None:
            out["inversion"] = {"decoded_bounds_deg": self.inversion.bounds_deg.tolist(),
                                "error_deg": self.inversion.error_deg.tolist(),
                                "loss": self.inversion.loss}
        return out


def text_prior(bank, description: str | None, *, kb=None, backend=None, invert: bool = True,
               temperature: float = TEXT_PRIOR_TEMPERATURE, member_bounds_deg=None) -> TextPrior:
    """Prior log-weights over ``bank`` (LatentModel or ReferenceBank) from a description.

    ``invert=False`` centres the kernel on the reasoner's bounds directly (ablation).
    ``member_bounds_deg`` may pass precomputed :func:`member_box_bounds_deg`.
    """
    from .knowledge import estimate_rom

    est = estimate_rom(description, kb, backend=backend)
    n = int(bank.num_embeddings)
    if not est.matched:
        return TextPrior(uniform_logits(n), est, None, True)
    B = member_box_bounds_deg(bank) if member_bounds_deg is None else np.asarray(member_bounds_deg)
    if B.shape != (n, 8):
        raise ValueError(f"member bounds must have shape ({n}, 8); got {B.shape}")
    inv = invert_bounds(bank, est.vector, est.sigma_deg, init_bounds_deg=B) if invert else None
    center = inv.bounds_deg if inv is not None else est.vector
    return TextPrior(box_likelihood_logits(B, center, est.sigma_deg, temperature), est, inv, False)
