"""Encodings and radiance fields (nn.Modules only; no distributed code)."""

from ddnerf.models.build import FIELDS, build_field, build_model, density_layers
from ddnerf.models.config import ModelConfig
from ddnerf.models.encoding import PositionalEncoding
from ddnerf.models.fast import FastField
from ddnerf.models.nerf import NeRF, NeRFField
from ddnerf.models.sdf import SDFField

__all__ = [
    "FIELDS",
    "FastField",
    "ModelConfig",
    "NeRF",
    "NeRFField",
    "PositionalEncoding",
    "SDFField",
    "build_field",
    "build_model",
    "density_layers",
]
