"""Building a model from its config: one registry of field kinds (``model.kind``)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from ddnerf.models.config import HashGridSettings, ModelConfig
from ddnerf.models.fast import FastField, FastFieldConfig
from ddnerf.models.hashgrid import HashGrid
from ddnerf.models.nerf import NeRF, NeRFConfig, NeRFField
from ddnerf.models.occupancy import OccupancyGrid
from ddnerf.models.sdf import SDFConfig, SDFField


def nerf_field(cfg: NeRFConfig, bounds: Tensor | None = None, contract: bool = False) -> NeRFField:
    """One NeRFField with the sizes of `cfg`."""
    return NeRFField(
        depth=cfg.depth,
        width=cfg.width,
        skips=list(cfg.skips),
        pos_freqs=cfg.pos_freqs,
        dir_freqs=cfg.dir_freqs,
        use_viewdirs=cfg.use_viewdirs,
    )


def hash_grid(cfg: HashGridSettings) -> HashGrid:
    """The hash-grid encoding with the ``hash_*`` sizes of `cfg`."""
    return HashGrid(
        levels=cfg.hash_levels,
        features=cfg.hash_features,
        log2_table=cfg.hash_log2_table,
        base_res=cfg.hash_base_res,
        max_res=cfg.hash_max_res,
        kernel=cfg.kernel,
    )


def fast_field(
    cfg: FastFieldConfig, bounds: Tensor | None = None, contract: bool = False
) -> FastField:
    """A FastField with the hash grid and occupancy grid of `cfg`, over the box
    [−``cfg.bound``, ``cfg.bound``]³ when set, else over `bounds` [2, 3] (the task's, from the
    cameras), else over [−1.5, 1.5]³ (a placeholder that a checkpoint's buffers replace);
    contracting space beyond it when `contract` (the task's decision)."""
    if cfg.bound is not None:
        bounds = torch.tensor([[-cfg.bound] * 3, [cfg.bound] * 3])
    elif bounds is None:
        bounds = torch.tensor([[-1.5] * 3, [1.5] * 3])
    grid = hash_grid(cfg)
    occupancy = OccupancyGrid(cfg.occ_resolution, cfg.occ_threshold, cfg.occ_decay, cfg.occ_every)
    return FastField(
        grid, occupancy, bounds, cfg.width, cfg.geo_features, cfg.dir_freqs, contract=contract,
        stop_below=cfg.stop_below,
    )


def sdf_field(cfg: SDFConfig, bounds: Tensor | None = None, contract: bool = False) -> SDFField:
    """An SDFField over ``cfg.bounds``, else over `bounds` [2, 3], else over the unit cube (a
    placeholder that a checkpoint's buffers replace)."""
    if cfg.bounds is not None:
        bounds = torch.tensor(cfg.bounds, dtype=torch.float32).reshape(2, 3)
    elif bounds is None:
        bounds = torch.tensor([[0.0] * 3, [1.0] * 3])
    return SDFField(
        hash_grid(cfg), bounds, cfg.blob_bins, cfg.width, cfg.geo_features, cfg.truncation
    )


@dataclass(frozen=True)
class FieldKind:
    """One kind of field: its settings' schema and the function that builds one field of it
    (with the scene box from the data, for the fields that take one)."""

    config: type[ModelConfig]
    build: Callable[..., nn.Module]


FIELDS: dict[str, FieldKind] = {
    "nerf": FieldKind(NeRFConfig, nerf_field),
    "hashgrid": FieldKind(FastFieldConfig, fast_field),
    "sdf": FieldKind(SDFConfig, sdf_field),
}
"""``model.kind`` -> its schema and builder; ``conf/model/*.yaml`` are presets of these."""


def build_field(
    cfg: ModelConfig, bounds: Tensor | None = None, contract: bool = False
) -> nn.Module:
    """One field of ``cfg.kind`` with the sizes of `cfg`."""
    return FIELDS[cfg.kind].build(cfg, bounds, contract)


def build_model(cfg: ModelConfig, bounds: Tensor | None = None, contract: bool = False) -> NeRF:
    """Build the coarse field, then (if `cfg.fine`) the fine field, in that order.

    Args:
        cfg: the model's config.
        bounds: [2, 3] the scene box from the data, for fields that need one and have no
            box of their own in `cfg` (``sdf`` without ``bounds``, ``hashgrid`` without
            ``bound``).
        contract: contract space beyond that box (``hashgrid``; the task decides).

    Note:
        Initialisation draws from torch's global generator, so agents that call
        `torch.manual_seed(s)` before this get identical Θ⁰.
    """
    coarse = build_field(cfg, bounds, contract)
    fine = build_field(cfg, bounds, contract) if getattr(cfg, "fine", False) else None
    return NeRF(coarse, fine)


def density_layers(model: NeRF) -> dict[str, list[nn.Parameter]]:
    """The layers that compute density, per field: ``{"coarse.0": [W, b], ...}``.

    These are the paper's "densityNet" layers (Fig. 6): for a NeRF field the trunk layers
    before the density head, in order; for a hash-grid field the hash tables ("grid") and the
    density MLP's layers; for an SDF field the hash tables and the SDF decoder's layers. For the
    coarse field and, when there is one, the fine field.
    """
    fields = {"coarse": model.coarse, "fine": model.fine}
    out = {}
    for name, field in fields.items():
        if isinstance(field, (FastField, SDFField)):
            out[f"{name}.grid"] = list(field.grid.parameters())
            net = field.density_net if isinstance(field, FastField) else field.sdf_net
            linears = [m for m in net if isinstance(m, nn.Linear)]
            out.update({f"{name}.{i}": list(m.parameters()) for i, m in enumerate(linears)})
        elif field is not None:
            out.update({f"{name}.{i}": list(m.parameters()) for i, m in enumerate(field.trunk)})
    return out
