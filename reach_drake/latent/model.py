"""Auto-decoder (DeepSDF-style, paper Sec. IV-B): codes z in R^16 -> field parameters.

A learnable code per training user and a shared decoder of 3 residual blocks with 512
hidden units map z to the normalised parameter vector of :class:`ParamCodec`, which
decodes to a valid :class:`~reach_drake.field.FieldParams`.

Checkpoints are a ``torch.save`` of plain containers -- ``{"state_dict": ..., "codes":
tensor, "metadata_json": str}`` -- loaded with ``torch.load(weights_only=True)`` (no
pickled code runs), plus the same metadata as a JSON file beside the checkpoint.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .. import __version__
from ..field import FieldParams
from .codec import ParamCodec

LATENT_DIM = 16
HIDDEN = 512
BLOCKS = 3

DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[1] / "data" / "default_model.pt"
"""The model shipped with the package (trained by ``reach-drake train`` with its defaults)."""


class ResidualBlock(nn.Module):
    def __init__(self, width: int):
        super().__init__()
        self.norm = nn.LayerNorm(width)
        self.fc1 = nn.Linear(width, width)
        self.fc2 = nn.Linear(width, width)

    def forward(self, x):
        return x + self.fc2(torch.nn.functional.silu(self.fc1(self.norm(x))))


class Decoder(nn.Module):
    """z (..., latent_dim) -> y (..., codec.dim): 3 residual blocks of 512 units."""

    def __init__(self, out_dim: int, latent_dim: int = LATENT_DIM, hidden: int = HIDDEN,
                 blocks: int = BLOCKS):
        super().__init__()
        self.inp = nn.Linear(latent_dim, hidden)
        self.blocks = nn.Sequential(*[ResidualBlock(hidden) for _ in range(blocks)])
        self.norm = nn.LayerNorm(hidden)
        self.out = nn.Linear(hidden, out_dim)

    def forward(self, z):
        return self.out(self.norm(self.blocks(self.inp(z))))


@dataclass
class LatentModel:
    """A trained decoder plus the training embeddings (the belief's support)."""

    decoder: Decoder
    codes: torch.Tensor  # (N, latent_dim)
    codec: ParamCodec = field(default_factory=ParamCodec)
    metadata: dict = field(default_factory=dict)

    @property
    def num_embeddings(self) -> int:
        return int(self.codes.shape[0])

    @property
    def latent_dim(self) -> int:
        return int(self.codes.shape[1])

    @torch.no_grad()
    def decode(self, z=None) -> FieldParams:
        """Decode codes (default: all training embeddings) into a FieldParams batch."""
        z = self.codes if z is None else torch.as_tensor(np.asarray(z), dtype=torch.float32)
        self.decoder.eval()
        return self.codec.decode(self.decoder(z.float()).double())

    @torch.no_grad()
    def field_values(self, q, z=None, *, chunk: int = 64) -> np.ndarray:
        """(N, M) float32 field values of the decoded codes (default: all training
        embeddings) at configurations q (M, 4): the belief's precomputation, through
        :func:`reach_drake.field.evaluate_bank`."""
        from ..field import evaluate_bank

        return evaluate_bank(self.decode(z), np.asarray(q, dtype=float), chunk=chunk)

    # ------------------------------------------------------------ checkpoints
    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = dict(self.metadata)
        meta.setdefault("package_version", __version__)
        meta["codec"] = {"per_pair": self.codec.per_pair,
                         "negative_per_pair": self.codec.negative_per_pair,
                         "alpha": self.codec.alpha}
        meta["latent_dim"] = self.latent_dim
        meta["num_embeddings"] = self.num_embeddings
        payload = {"state_dict": {k: v.detach().cpu() for k, v in self.decoder.state_dict().items()},
                   "codes": self.codes.detach().cpu().float(),
                   "metadata_json": json.dumps(meta, sort_keys=True)}
        torch.save(payload, path)
        path.with_suffix(".json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
        self.metadata = meta
        return path

    @classmethod
    def load(cls, path: str | Path | None = None) -> "LatentModel":
        """Load a checkpoint (default: the shipped model). Clear errors on bad files."""
        path = Path(path) if path is not None else DEFAULT_CHECKPOINT
        if not path.is_file():
            hint = (" (the shipped default model is missing: run `reach-drake train` to "
                    "create it)") if path == DEFAULT_CHECKPOINT else ""
            raise FileNotFoundError(f"checkpoint not found: {path}{hint}")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # corrupt, truncated, or not a torch file
            first = (str(e).strip().splitlines() or [""])[0][:160]  # torch's are paragraphs
            raise ValueError(f"cannot read checkpoint {path}: not a torch checkpoint loadable "
                             f"with weights_only=True ({type(e).__name__}: {first})") from None
        if not isinstance(payload, dict) or not {"state_dict", "codes", "metadata_json"} <= set(payload):
            raise ValueError(f"checkpoint {path} is not a reach_drake latent model "
                             "(expected keys state_dict, codes, metadata_json)")
        try:
            meta = json.loads(payload["metadata_json"])
            codec = ParamCodec(**meta["codec"])
            latent_dim = int(meta["latent_dim"])
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"checkpoint {path} has bad metadata: {e}") from None
        codes = payload["codes"]
        if codes.ndim != 2 or codes.shape[1] != latent_dim:
            raise ValueError(f"checkpoint {path}: codes have shape {tuple(codes.shape)}, "
                             f"metadata says latent_dim={latent_dim}")
        decoder = Decoder(codec.dim, latent_dim=latent_dim,
                          hidden=int(meta.get("hidden", HIDDEN)), blocks=int(meta.get("blocks", BLOCKS)))
        try:
            decoder.load_state_dict(payload["state_dict"])
        except RuntimeError as e:
            raise ValueError(f"checkpoint {path} does not match the decoder architecture: {e}") from None
        decoder.eval()
        return cls(decoder=decoder, codes=codes.float(), codec=codec, metadata=meta)


def load_model(path: str | Path | None = None) -> LatentModel:
    """The latent model at ``path``, or the shipped default when ``path`` is None."""
    return LatentModel.load(path)


_LOADED: dict[str, LatentModel] = {}


def load_model_cached(path: str | Path | None = None) -> LatentModel:
    """:func:`load_model`, loaded once per process and path (a study's participants in
    one worker share it; callers must not modify the returned model)."""
    key = str(path)
    if key not in _LOADED:
        _LOADED[key] = load_model(path)
    return _LOADED[key]
