"""Building a model from its config: one registry of field kinds (``model.kind``)."""

from __future__ import annotations

from collections.abc import Callable

from torch import nn

from ddnerf.models.config import ModelConfig
from ddnerf.models.fast import FastField
from ddnerf.models.hashgrid import HashGrid
from ddnerf.models.nerf import NeRF, NeRFField
from ddnerf.models.occupancy import OccupancyGrid


def nerf_field(cfg: ModelConfig) -> NeRFField:
    """One NeRFField with the sizes of `cfg`."""
    return NeRFField(
        depth=cfg.depth,
        width=cfg.width,
        skips=list(cfg.skips),
        pos_freqs=cfg.pos_freqs,
        dir_freqs=cfg.dir_freqs,
        use_viewdirs=cfg.use_viewdirs,
    )


def fast_field(cfg: ModelConfig) -> FastField:
    """A FastField with the hash grid and occupancy grid of `cfg`."""
    grid = HashGrid(
        levels=cfg.hash_levels,
        features=cfg.hash_features,
        log2_table=cfg.hash_log2_table,
        base_res=cfg.hash_base_res,
        max_res=cfg.hash_max_res,
    )
    occupancy = OccupancyGrid(
        cfg.occ_resolution, cfg.bound, cfg.occ_threshold, cfg.occ_decay, cfg.occ_every
    )
    return FastField(grid, occupancy, cfg.width, cfg.geo_features, cfg.dir_freqs)


FIELDS: dict[str, Callable[[ModelConfig], nn.Module]] = {"nerf": nerf_field, "hashgrid": fast_field}
"""``model.kind`` -> the function that builds one field of that kind."""


def build_field(cfg: ModelConfig) -> nn.Module:
    """One field of ``cfg.kind`` with the sizes of `cfg`."""
    return FIELDS[cfg.kind](cfg)


def build_model(cfg: ModelConfig) -> NeRF:
    """Build the coarse field, then (if `cfg.fine`) the fine field, in that order.

    Note:
        Initialisation draws from torch's global generator, so agents that call
        `torch.manual_seed(s)` before this get identical Θ⁰.
    """
    coarse = build_field(cfg)
    fine = build_field(cfg) if cfg.fine else None
    return NeRF(coarse, fine)


def density_layers(model: NeRF) -> dict[str, list[nn.Parameter]]:
    """The layers that compute density, per field: ``{"coarse.0": [W, b], ...}``.

    These are the paper's "densityNet" layers (Fig. 6): for a NeRF field the trunk layers
    before the density head, in order; for a hash-grid field the hash tables ("grid") and the
    density MLP's layers. For the coarse field and, when there is one, the fine field.
    """
    fields = {"coarse": model.coarse, "fine": model.fine}
    out = {}
    for name, field in fields.items():
        if isinstance(field, FastField):
            out[f"{name}.grid"] = list(field.grid.parameters())
            linears = [m for m in field.density_net if isinstance(m, nn.Linear)]
            out.update({f"{name}.{i}": list(m.parameters()) for i, m in enumerate(linears)})
        elif field is not None:
            out.update({f"{name}.{i}": list(m.parameters()) for i, m in enumerate(field.trunk)})
    return out
