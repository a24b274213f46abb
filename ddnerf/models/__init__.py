"""Encodings and radiance fields (nn.Modules only; no distributed code)."""

from ddnerf.models.config import ModelConfig
from ddnerf.models.encoding import PositionalEncoding
from ddnerf.models.nerf import NeRF, NeRFField, build_field, build_model, density_layers

__all__ = [
    "ModelConfig",
    "NeRF",
    "NeRFField",
    "PositionalEncoding",
    "build_field",
    "build_model",
    "density_layers",
]
