"""Latent reachability model: auto-decoder z in R^16 -> compositional field parameters.

Names are imported lazily so that importing ``reach_drake.latent.train`` for the command
line's ``--help`` does not load torch.
"""

import importlib

_EXPORTS = {
    "ParamCodec": ".codec",
    "Decoder": ".model",
    "LatentModel": ".model",
    "load_model": ".model",
    "DEFAULT_CHECKPOINT": ".model",
}

__all__ = list(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
