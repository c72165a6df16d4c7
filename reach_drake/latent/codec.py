"""The decoder's output space: a flat, normalised vector <-> valid field parameters.

Layout of one vector y (D = 12 + 6 K; K = 30 gives D = 192), all joint quantities
normalised by the joint space Q so every coordinate is O(1):

=================  ======  ==============================================  ==========
block              size    y                                               decoded
=================  ======  ==============================================  ==========
box centre         4       (c - Q.lower) / Q.span                          c
box span           4       log(span / Q.span - 1e-3)                       > 0
box weights        4       log w                                           exp(.) > 0
prim. centres      2K      (c_k - Q.lower[pair]) / Q.span[pair]            c_k
prim. scales       2K      log(scale_k / Q.span[pair] - 1e-3)              > 0
prim. rotation     K       theta_k / (pi / 2)                              any real
prim. amplitude    K       softplus^-1_beta(a_k)                            softplus_beta
=================  ======  ==============================================  ==========

This is the paper's "center-span representation" of the box (Sec. IV-B); decoding any
finite y yields valid parameters (l < u, positive weights and scales, a >= 0), so the
decoder cannot produce an invalid field. Primitive order and signs are the fixed
canonical structure (:func:`reach_drake.field.default_structure`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..field import DEFAULT_ALPHA, FieldParams, default_structure
from ..space import SPACE, JointSpace

AMP_BETA = 20.0
_MIN_SPAN = 1e-3  # fraction of Q's span
_MIN_SCALE = 1e-3


@dataclass(frozen=True)
class ParamCodec:
    per_pair: int = 5
    negative_per_pair: int = 3
    alpha: float = DEFAULT_ALPHA
    space: JointSpace = SPACE

    @property
    def structure(self):
        return default_structure(self.per_pair, self.negative_per_pair)

    @property
    def num_primitives(self) -> int:
        return 6 * self.per_pair

    @property
    def dim(self) -> int:
        return 12 + 6 * self.num_primitives

    def slices(self) -> dict[str, slice]:
        k = self.num_primitives
        sizes = [("box_center", 4), ("box_span", 4), ("box_weight", 4), ("centers", 2 * k),
                 ("scales", 2 * k), ("rotations", k), ("amplitudes", k)]
        out, s = {}, 0
        for name, n in sizes:
            out[name] = slice(s, s + n)
            s += n
        return out

    @property
    def box_dims(self) -> slice:
        return slice(0, 12)

    # ----------------------------------------------------------------- encode
    def encode(self, params: FieldParams) -> np.ndarray:
        """FieldParams (single or batch) -> y, (D,) or (B, D)."""
        pairs, signs = self.structure
        if not (np.array_equal(params.pairs, pairs) and np.array_equal(params.signs, signs)):
            raise ValueError("params do not have the codec's primitive structure "
                             f"({self.per_pair} per pair, {self.negative_per_pair} negative)")
        lo_q, span_q = self.space.lower, self.space.span
        c = (params.lower + params.upper) / 2
        span = params.upper - params.lower
        pspan = span_q[pairs]
        plo = lo_q[pairs]
        amp = np.maximum(params.amplitudes, 1e-6)
        parts = [
            (c - lo_q) / span_q,
            np.log(np.maximum(span / span_q - _MIN_SPAN, 1e-6)),
            np.log(params.weights),
            ((params.centers - plo) / pspan).reshape(params.batch_shape + (-1,)),
            np.log(np.maximum(params.scales / pspan - _MIN_SCALE, 1e-6)).reshape(params.batch_shape + (-1,)),
            params.rotations / (np.pi / 2),
            np.log(np.expm1(AMP_BETA * amp)) / AMP_BETA,
        ]
        return np.concatenate(parts, axis=-1)

    # ----------------------------------------------------------------- decode
    def decode_torch(self, y):
        """y (..., D) tensor -> dict of tensors accepted by ``evaluate_torch``."""
        import torch
        import torch.nn.functional as F

        pairs, _ = self.structure
        sl = self.slices()
        lo_q = torch.as_tensor(self.space.lower, dtype=y.dtype, device=y.device)
        span_q = torch.as_tensor(self.space.span, dtype=y.dtype, device=y.device)
        plo = lo_q[pairs]
        pspan = span_q[pairs]
        k = self.num_primitives
        lead = y.shape[:-1]
        c = lo_q + y[..., sl["box_center"]] * span_q
        span = span_q * (torch.exp(y[..., sl["box_span"]]) + _MIN_SPAN)
        return {
            "lower": c - span / 2,
            "upper": c + span / 2,
            "weights": torch.exp(y[..., sl["box_weight"]]),
            "centers": plo + y[..., sl["centers"]].reshape(lead + (k, 2)) * pspan,
            "scales": pspan * (torch.exp(y[..., sl["scales"]].reshape(lead + (k, 2))) + _MIN_SCALE),
            "rotations": y[..., sl["rotations"]] * (np.pi / 2),
            "amplitudes": F.softplus(y[..., sl["amplitudes"]], beta=AMP_BETA),
        }

    def decode(self, y) -> FieldParams:
        """y (D,) or (B, D) numpy/torch -> FieldParams (always valid for finite y)."""
        import torch

        t = torch.as_tensor(np.asarray(y) if not isinstance(y, torch.Tensor) else y.detach(),
                            dtype=torch.float64)
        if not torch.isfinite(t).all():
            raise ValueError("decoder output has non-finite values")
        d = {k: v.cpu().numpy() for k, v in self.decode_torch(t).items()}
        pairs, signs = self.structure
        return FieldParams(**d, signs=signs, pairs=pairs, alpha=self.alpha)
