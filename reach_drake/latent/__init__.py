"""Latent reachability model: auto-decoder z in R^16 -> compositional field parameters."""

from .codec import ParamCodec
from .model import DEFAULT_CHECKPOINT, Decoder, LatentModel, load_model

__all__ = ["ParamCodec", "Decoder", "LatentModel", "load_model", "DEFAULT_CHECKPOINT"]
