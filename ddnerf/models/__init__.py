"""Encodings and radiance fields (nn.Modules only; no distributed code)."""

from ddnerf.models.build import FIELDS, FieldKind, build_field, build_model, density_layers
from ddnerf.models.config import ModelConfig
from ddnerf.models.encoding import PositionalEncoding
from ddnerf.models.fast import FastField, FastFieldConfig
from ddnerf.models.nerf import NeRF, NeRFConfig, NeRFField
from ddnerf.models.sdf import SDFConfig, SDFField

__all__ = [
    "FIELDS",
    "FastField",
    "FastFieldConfig",
    "FieldKind",
    "ModelConfig",
    "NeRF",
    "NeRFConfig",
    "NeRFField",
    "PositionalEncoding",
    "SDFConfig",
    "SDFField",
    "build_field",
    "build_model",
    "density_layers",
]
