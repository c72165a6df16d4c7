"""The *Implicit* baseline of Table I (paper Sec. VI-A): a FiLM-conditioned SIREN.

Instead of predicting the parameters of the compositional field (Sec. IV-B), the
implicit baseline predicts the field value at a configuration directly,

    f_hat(q; z_u) = W_out h_L + b_out,
    h_l = sin(omega_l * gamma_l(z_u) * (W_l h_{l-1} + b_l) + beta_l(z_u)),   h_0 = q~,

where ``q~ = 2 (q - Q.lower) / Q.span - 1`` is the configuration normalised to
[-1, 1]^4 by :data:`reach_drake.space.SPACE`, and ``(gamma_l, beta_l)`` are per-layer
FiLM frequencies and phase shifts (Perez et al. 2018, in the SIREN form of pi-GAN)
produced by a small MLP from the user's code z_u in R^16.

* SIREN (Sitzmann et al. 2020): sine activations, omega_0 = 30 on the first layer (and
  on the hidden layers, as in the reference implementation), first layer weights
  U(-1/n, 1/n), hidden and output weights U(-sqrt(6/n)/omega, sqrt(6/n)/omega).
* FiLM generator: z -> 128 -> 128 (LeakyReLU) -> 2 L H; its last layer starts small, so
  every code starts near gamma = 1, beta = 0 (a plain SIREN) yet still changes the field.
* Auto-decoder (DeepSDF, Park et al. 2019): one learnable code per training user
  (``nn.Embedding`` with SparseAdam, so a code only moves when its user is in the batch),
  initialised N(0, 0.1^2 I) -- codes and network are learned jointly.

Loss (our choice): smooth-L1 between tanh(f_hat / tau) and tanh(f / tau) of the true
field, tau = 0.1 rad -- the field-consistency term the parametric model also uses
(``latent.train.field_loss``), so both sides see the same supervision signal -- plus an
l2 code prior ``w_prior * mean ||z||^2``. Configurations are drawn afresh at every step
and shared by the users of a batch: half uniformly from Q, half from the base boxes
(widened by 15% per side) of random users of the batch, where the boundary is; the
envelopes fill only ~17% of Q, and this took held-out IoU from 0.46 to 0.51 at equal
cost (500 users, 30 epochs). 64 configurations per user and step (rather than 256) buys
4x more code updates for the same compute; codes matter more than per-step precision.
Held-out users get codes by the same loss with the network frozen
(:func:`infer_codes_implicit`). Occupancy is ``f_hat >= 0``.

Measured (2,000 training / 200 held-out users, 100 epochs, 1 thread, ~2.5 min):
held-out IoU 0.755, 1.00 islands.

Nothing here imports Drake.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from ..field import FieldParams, evaluate_torch
from ..space import DEFAULT_GRID_N, SPACE, JointSpace
from .losses import chunked_argmin


@dataclass
class ImplicitConfig:
    """Architecture and training of the implicit baseline (sized for 2 CPU cores).

    Attributes:
        latent_dim: code size (64, as the parametric model's ``TrainConfig``).
        hidden: width of each SIREN layer.
        layers: number of FiLM-modulated sine layers (the first one included).
        film_hidden: width of the FiLM generator's two hidden layers.
        first_omega, hidden_omega: SIREN frequency factors omega_0.
        epochs: passes over the training users.
        batch_users: users per step; points: configurations per user per step.
        lr_net, lr_codes: Adam (network) and SparseAdam (codes) learning rates; both
            follow a cosine decay to 1/20 over training.
        code_init_std: std of the initial codes.
        w_prior: weight of the l2 code prior (mean over the batch of ||z||^2).
        tau: tanh scale [rad] of the loss, as ``TrainConfig.field_tau``.
        infer_steps, infer_lr, infer_points: held-out code inference.
        box_fraction: share of each step's configurations drawn from (around) the base
            boxes of the batch's users rather than uniformly from Q.
        threads: torch threads. 1 by default: this network runs many small element-wise
            ops, and on a busy 2-core machine 2 OpenMP threads made a step 5-15x slower
            (threads wait for each other at every op).
    """

    latent_dim: int = 64
    hidden: int = 128
    layers: int = 3
    film_hidden: int = 128
    first_omega: float = 30.0
    hidden_omega: float = 30.0
    epochs: int = 100
    batch_users: int = 128
    points: int = 64
    lr_net: float = 3e-4
    lr_codes: float = 2e-2
    code_init_std: float = 0.1
    w_prior: float = 1e-4
    tau: float = 0.1
    box_fraction: float = 0.5
    infer_steps: int = 150
    infer_lr: float = 2e-2
    infer_points: int = 64
    seed: int = 0
    threads: int = 1


# --------------------------------------------------------------------- network
class FiLMSiren(nn.Module):
    """q~ in [-1, 1]^4 and codes z -> field values, see the module docstring.

    ``forward(qn, z)``: ``qn`` (M, 4) shared by all codes or (B, M, 4) per code, ``z``
    (B, latent_dim); returns (B, M).
    """

    def __init__(self, in_dim: int = 4, latent_dim: int = 16, hidden: int = 128, layers: int = 3,
                 film_hidden: int = 128, first_omega: float = 30.0, hidden_omega: float = 30.0):
        super().__init__()
        if layers < 1:
            raise ValueError(f"layers must be >= 1; got {layers}")
        self.hidden, self.layers = hidden, layers
        self.omegas = [float(first_omega)] + [float(hidden_omega)] * (layers - 1)
        self.linears = nn.ModuleList(
            [nn.Linear(in_dim, hidden)] + [nn.Linear(hidden, hidden) for _ in range(layers - 1)])
        self.out = nn.Linear(hidden, 1)
        self.film = nn.Sequential(
            nn.Linear(latent_dim, film_hidden), nn.LeakyReLU(0.2),
            nn.Linear(film_hidden, film_hidden), nn.LeakyReLU(0.2),
            nn.Linear(film_hidden, 2 * layers * hidden),
        )
        self._init()

    @torch.no_grad()
    def _init(self):
        # Sitzmann et al. 2020, Sec. 3.2 and their reference code.
        first = self.linears[0]
        first.weight.uniform_(-1.0 / first.in_features, 1.0 / first.in_features)
        for lin, omega in zip(list(self.linears[1:]) + [self.out], self.omegas[1:] + [self.omegas[-1]]):
            bound = math.sqrt(6.0 / lin.in_features) / omega
            lin.weight.uniform_(-bound, bound)
        for lin in self.linears:
            lin.bias.uniform_(-1.0 / math.sqrt(lin.in_features), 1.0 / math.sqrt(lin.in_features))
        self.out.bias.zero_()
        for m in self.film:
            if isinstance(m, nn.Linear):
                nn.init.kaiming_normal_(m.weight, a=0.2, nonlinearity="leaky_relu")
                m.bias.zero_()
        self.film[-1].weight.mul_(0.1)  # start near a plain SIREN (gamma = 1, beta = 0)

    def modulation(self, z):
        """Per-layer FiLM (gamma, beta), each (B, layers, hidden)."""
        g = self.film(z).view(z.shape[0], 2, self.layers, self.hidden)
        return 1.0 + g[:, 0], g[:, 1]

    def forward(self, qn, z):
        gamma, beta = self.modulation(z)
        h = qn if qn.ndim == 3 else qn[None]  # (B or 1, M, 4)
        for l, (lin, omega) in enumerate(zip(self.linears, self.omegas)):
            h = torch.sin(omega * gamma[:, None, l] * lin(h) + beta[:, None, l])
        return self.out(h)[..., 0]


def normalize_q(q, space: JointSpace = SPACE, dtype=torch.float32):
    """Configurations [rad] -> [-1, 1]^4 (torch tensor)."""
    q = torch.as_tensor(np.asarray(q) if not isinstance(q, torch.Tensor) else q, dtype=dtype)
    lo = torch.as_tensor(space.lower, dtype=dtype)
    span = torch.as_tensor(space.span, dtype=dtype)
    return 2.0 * (q - lo) / span - 1.0


# ----------------------------------------------------------------------- model
@dataclass
class ImplicitModel:
    """A trained FiLM-SIREN plus the training users' codes."""

    net: FiLMSiren
    codes: torch.Tensor  # (N, latent_dim)
    config: ImplicitConfig = field(default_factory=ImplicitConfig)
    space: JointSpace = SPACE
    metadata: dict = field(default_factory=dict)

    @property
    def num_embeddings(self) -> int:
        return int(self.codes.shape[0])

    @torch.no_grad()
    def field_values(self, q, z=None, *, chunk_users: int = 4, chunk_points: int = 4096) -> np.ndarray:
        """(B, M) predicted field values at configurations q (M, 4) [rad] for codes z
        (default: the training codes), computed in chunks of users and points (about
        16k configurations per chunk keeps the activations in cache)."""
        z = self.codes if z is None else torch.as_tensor(np.asarray(z), dtype=torch.float32)
        qn = normalize_q(q, self.space)
        out = np.empty((z.shape[0], qn.shape[0]), dtype=np.float32)
        self.net.eval()
        for s in range(0, z.shape[0], chunk_users):
            zs = z[s:s + chunk_users].float()
            for t in range(0, qn.shape[0], chunk_points):
                out[s:s + chunk_users, t:t + chunk_points] = self.net(qn[t:t + chunk_points], zs).numpy()
        return out

    def occupancy_grid(self, z=None, n: int = DEFAULT_GRID_N, **chunks) -> np.ndarray:
        """Boolean occupancy f_hat >= 0 on ``space.grid(n)`` (C order): (B, n^4)."""
        return self.field_values(self.space.grid(n), z, **chunks) >= 0


@dataclass
class ImplicitTrainResult:
    model: ImplicitModel
    history: list[dict] = field(default_factory=list)
    wall_time_s: float = 0.0


def _true_params(params: FieldParams):
    p = params.to_torch(dtype=torch.float32)
    return p, params.signs, params.pairs, params.alpha


def _field_loss(net, z, qn, f_true, tau):
    f_hat = net(qn, z)
    return torch.nn.functional.smooth_l1_loss(torch.tanh(f_hat / tau), torch.tanh(f_true / tau))


def _sample_q(space, m, gen, lower=None, upper=None, box_fraction=0.0, margin=0.15):
    """m configurations shared by a batch, and their normalised form. A share
    ``box_fraction`` is drawn uniformly from the base box [lower, upper] of a random user
    of the batch, widened by ``margin`` of its span per side (clipped to Q) -- where the
    envelope's boundary is -- and the rest uniformly from Q."""
    lo_q = torch.as_tensor(space.lower, dtype=torch.float32)
    span_q = torch.as_tensor(space.span, dtype=torch.float32)
    u = torch.rand(m, 4, generator=gen)
    nb = int(round(m * box_fraction)) if lower is not None else 0
    if nb:
        who = torch.randint(lower.shape[0], (nb,), generator=gen)
        lo, hi = lower[who], upper[who]
        w = hi - lo
        lo = torch.maximum(lo - margin * w, lo_q)
        hi = torch.minimum(hi + margin * w, lo_q + span_q)
        u[:nb] = (lo + u[:nb] * (hi - lo) - lo_q) / span_q
    return lo_q + u * span_q, 2.0 * u - 1.0


def _cosine(step, total, floor=0.05):
    return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * min(step, total) / max(total, 1)))


def train_implicit(population, config: ImplicitConfig | None = None, *, progress: bool = True,
                   space: JointSpace = SPACE) -> ImplicitTrainResult:
    """Train the FiLM-SIREN auto-decoder on a population (``Population`` or FieldParams
    batch). Deterministic from ``config.seed`` (on one machine, fixed thread count)."""
    from tqdm.auto import tqdm

    cfg = config or ImplicitConfig()
    t0 = time.time()
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    params = population.params if hasattr(population, "params") else population
    n = len(params)
    p_true, signs, pairs, alpha = _true_params(params)
    net = FiLMSiren(latent_dim=cfg.latent_dim, hidden=cfg.hidden, layers=cfg.layers,
                    film_hidden=cfg.film_hidden, first_omega=cfg.first_omega,
                    hidden_omega=cfg.hidden_omega)
    codes = nn.Embedding(n, cfg.latent_dim, sparse=True)
    nn.init.normal_(codes.weight, 0.0, cfg.code_init_std)
    opt_net = torch.optim.Adam(net.parameters(), lr=cfg.lr_net, fused=True)
    opt_codes = torch.optim.SparseAdam(list(codes.parameters()), lr=cfg.lr_codes)
    steps_per_epoch = max(1, math.ceil(n / cfg.batch_users))
    total = cfg.epochs * steps_per_epoch
    gen = torch.Generator().manual_seed(cfg.seed)
    history, step = [], 0
    bar = tqdm(range(cfg.epochs), desc="implicit", disable=not progress, unit="epoch")
    net.train()
    for epoch in bar:
        perm = torch.randperm(n, generator=gen)
        sums = {"field": 0.0, "prior": 0.0, "total": 0.0}
        for s in range(0, n, cfg.batch_users):
            idx = perm[s:s + cfg.batch_users]
            pb = {k: v[idx] for k, v in p_true.items()}
            q, qn = _sample_q(space, cfg.points, gen, pb["lower"], pb["upper"], cfg.box_fraction)
            with torch.no_grad():
                f_true = evaluate_torch(pb, q, signs=signs, pairs=pairs, alpha=alpha)
            z = codes(idx)
            l_field = _field_loss(net, z, qn, f_true, cfg.tau)
            l_prior = (z**2).sum(-1).mean()
            loss = l_field + cfg.w_prior * l_prior
            for o, lr in ((opt_net, cfg.lr_net), (opt_codes, cfg.lr_codes)):
                for gp in o.param_groups:
                    gp["lr"] = lr * _cosine(step, total)
                o.zero_grad(set_to_none=True)
            loss.backward()
            opt_net.step()
            opt_codes.step()
            step += 1
            w = len(idx) / n
            sums["field"] += float(l_field.detach()) * w
            sums["prior"] += float(l_prior.detach()) * w
            sums["total"] += float(loss.detach()) * w
        sums["epoch"] = epoch
        history.append(sums)
        bar.set_postfix(field=f"{sums['field']:.4f}")
    net.eval()
    meta = {"config": asdict(cfg), "wall_time_s": time.time() - t0,
            "final_losses": {k: v for k, v in history[-1].items() if k != "epoch"} if history else {}}
    if hasattr(population, "metadata"):
        meta["population"] = population.metadata()
    model = ImplicitModel(net=net, codes=codes.weight.detach().clone(), config=cfg, space=space,
                          metadata=meta)
    return ImplicitTrainResult(model=model, history=history, wall_time_s=time.time() - t0)


#: Configurations at which :func:`nearest_codes_implicit` compares fields.
NEAREST_POINTS = 1024


def nearest_codes_implicit(model: ImplicitModel, params: FieldParams, *, points: int = NEAREST_POINTS,
                           seed: int = 0, chunk: int = 128) -> torch.Tensor:
    """Index (B,) of the training code whose predicted field is closest to each user's
    true field by the inference objective's field term (smooth-L1 of tanh(f / tau)) at
    ``points`` uniform configurations of Q shared by all users: the implicit counterpart
    of :func:`reach_drake.latent.train.nearest_codes`."""
    cfg = model.config
    if not params.batch_shape:
        params = FieldParams.stack([params])
    p_true, signs, pairs, alpha = _true_params(params)
    gen = torch.Generator().manual_seed(seed)
    q, qn = _sample_q(model.space, points, gen)
    net = model.net.eval()

    def block(s, e):  # (B, e - s): _field_loss's smooth-L1 of tanh(f / tau) per user and code
        t_code = torch.tanh(net(qn, model.codes[s:e]) / cfg.tau)[None]  # (1, C, P)
        t = t_true[:, None, :]  # (B, 1, P)
        return torch.nn.functional.smooth_l1_loss(t.expand(-1, t_code.shape[1], -1),
                                                  t_code.expand(t.shape[0], -1, -1),
                                                  reduction="none").mean(-1)

    with torch.no_grad():
        t_true = torch.tanh(evaluate_torch(p_true, q, signs=signs, pairs=pairs, alpha=alpha) / cfg.tau)
        return chunked_argmin(model.codes.shape[0], chunk, block)


def infer_codes_implicit(model: ImplicitModel, params: FieldParams, *, steps: int | None = None,
                         lr: float | None = None, points: int | None = None, seed: int = 0,
                         progress: bool = False, start: str = "nearest") -> torch.Tensor:
    """Codes (B, latent_dim) for unseen users: the training loss (tanh field smooth-L1 +
    l2 prior) minimised over the codes only, network frozen, all users together, fresh
    uniform configurations every step. ``start``: ``"nearest"`` (default) starts each
    code at its nearest training code (:func:`nearest_codes_implicit`), ``"mean"`` at the
    mean training code (the earlier protocol), as the parametric model's
    :func:`~reach_drake.latent.train.infer_codes` does. ``lr`` defaults to
    ``config.infer_lr``."""
    from tqdm.auto import tqdm

    if start not in ("nearest", "mean"):
        raise ValueError(f"start must be 'nearest' or 'mean'; got {start!r}")
    cfg = model.config
    steps = cfg.infer_steps if steps is None else steps
    lr = cfg.infer_lr if lr is None else lr
    points = cfg.infer_points if points is None else points
    torch.set_num_threads(cfg.threads)
    if not params.batch_shape:
        params = FieldParams.stack([params])
    p_true, signs, pairs, alpha = _true_params(params)
    b = len(params)
    gen = torch.Generator().manual_seed(seed)
    if start == "nearest":
        z0 = model.codes[nearest_codes_implicit(model, params, seed=seed)].clone()
    else:
        z0 = model.codes.mean(0, keepdim=True).repeat(b, 1)
    z = nn.Parameter(z0 + 0.01 * torch.randn(z0.shape, generator=gen))
    opt = torch.optim.Adam([z], lr=lr)
    net = model.net.eval()
    req = [p.requires_grad for p in net.parameters()]
    for p in net.parameters():
        p.requires_grad_(False)
    try:
        for it in tqdm(range(steps), desc="implicit codes", disable=not progress, unit="step"):
            q, qn = _sample_q(model.space, points, gen, p_true["lower"], p_true["upper"], cfg.box_fraction)
            with torch.no_grad():
                f_true = evaluate_torch(p_true, q, signs=signs, pairs=pairs, alpha=alpha)
            for gp in opt.param_groups:
                gp["lr"] = lr * _cosine(it, steps)
            # per-user sum, so each code's step does not depend on how many users share it
            loss = (_field_loss(net, z, qn, f_true, cfg.tau) + cfg.w_prior * (z**2).sum(-1).mean()) * b
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
    finally:
        for p, r in zip(net.parameters(), req):
            p.requires_grad_(r)
    return z.detach()
