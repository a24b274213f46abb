"""Radiance fields from RGB images: the paper's task (fields ``nerf`` and ``hashgrid``).

Each agent holds its share of the training views; its data loss is the mean squared colour error
of a batch of rays, ``L_i = mean_r ||Ĉ(r) − C(r)||²`` (plus the coarse pass's, for a NeRF with
a hierarchical pass); it is judged by PSNR, SSIM and LPIPS on the same held-out views as every
other agent.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from ddnerf.data import RayBatcher, Views
from ddnerf.data.rays import ndc_rays
from ddnerf.data.scene_box import reaches_beyond, scene_box
from ddnerf.eval.evaluate import evaluate
from ddnerf.faults import Faults
from ddnerf.models import FastFieldConfig, NeRF
from ddnerf.rendering import render_image, render_rays
from ddnerf.tasks.base import LossFn, Partition, Task
from ddnerf.tasks.refine import photo_refiner

log = logging.getLogger(__name__)


class RadianceTask(Task):
    """Radiance fields from RGB views (``model=tiny|small|nerf|fast``)."""

    name = "radiance"

    def prepare(self, train: Views, partition: Partition, data_dir: Path) -> Views:
        """This agent's views; for the fast field also the scene box from every training camera
        unless ``model.bound`` sets it, and whether to contract space beyond it unless
        ``model.contract`` says (``data.scene_box``: the same on every agent)."""
        views = super().prepare(train, partition, data_dir)
        m = self.cfg.model
        if m.refine_poses != "none":
            self.refiner = photo_refiner(self.cfg, views, self.rounds).to(self.device)
        if not isinstance(m, FastFieldConfig):
            return views
        if m.bound is None:
            box, rule = scene_box(train)
            self.bounds = torch.from_numpy(box)
        else:
            box, rule = np.array([[-m.bound] * 3, [m.bound] * 3], dtype=np.float32), "model.bound"
        self.contract = reaches_beyond(train, box) if m.contract is None else bool(m.contract)
        if self.rank == 0:
            centre, half = 0.5 * (box[0] + box[1]), 0.5 * float(box[1, 0] - box[0, 0])
            log.info(
                "scene box (%s): centre (%s), half-side %.3g%s; model.bound=B sets [-B, B]^3, "
                "model.contract=true|false overrides",
                rule, ", ".join(f"{c:.3g}" for c in centre), half,
                ", space beyond it contracted" if self.contract else "",
            )
        return views

    def rendering(self, model: NeRF, views: Views, train: bool) -> dict[str, Any]:
        """``render_rays``' keyword arguments for ``model`` over ``views``' ray segment: the
        sample counts of the field's settings (the fast field's ``n_coarse_ndc`` on NDC rays),
        jitter and density noise only in training."""
        m = self.cfg.model
        n_fine = getattr(m, "n_fine", 0)  # only the NeRF MLP has a hierarchical pass
        n_samples = m.n_coarse_ndc if views.ndc and isinstance(m, FastFieldConfig) else m.n_coarse
        return {
            "field": model.coarse,
            "fine_field": model.fine_or_coarse if n_fine else None,
            "near": views.near,
            "far": views.far,
            "n_samples": n_samples,
            "n_importance": n_fine,
            "perturb": train and m.perturb,
            "noise_std": m.raw_noise_std if train else 0.0,
            "white_background": self.cfg.dataset.white_background,
        }

    def loss_fn(self, model: NeRF, views: Views, gen: torch.Generator, faults: Faults) -> LossFn:
        """Each call draws ``train.batch_rays`` rays (from ``gen``) and returns their mean
        squared colour error (coarse + fine pass). Fields with a ``before_step`` hook (the
        occupancy grid) get it first."""
        refiner = self.refiner
        world = refiner is not None  # rays are moved in world space, then mapped to NDC
        batcher = RayBatcher(views, self.cfg.train.batch_rays, gen, device=self.device, world=world)
        rendering = self.rendering(model, views, train=True) | {"generator": gen}
        hooks = [f.before_step for f in (model.coarse, model.fine) if hasattr(f, "before_step")]
        encodings = position_encodings(model) if refiner is not None else []
        span = getattr(self.cfg.model, "coarse_to_fine", None)

        def loss() -> torch.Tensor:
            for hook in hooks:
                hook()
            for enc, levels in encodings:
                enc.window = refiner.window(levels, span)
            batch = batcher.next()
            origins, dirs, viewdirs = batch.origins, batch.dirs, batch.viewdirs
            if refiner is not None:
                origins, dirs = refiner.move(origins, dirs, batch.frame)
                viewdirs = dirs
                if views.ndc:
                    fx, fy = views.camera(0)[:2]
                    origins, dirs = ndc_rays(origins, dirs, views.height, views.width, fx, fy)
            out = render_rays(origins, dirs, viewdirs=viewdirs, **rendering)
            value = (out["rgb"] - batch.rgb).square().mean()
            if "rgb_coarse" in out:
                value = value + (out["rgb_coarse"] - batch.rgb).square().mean()
            return faults.loss(value)

        return loss

    def round_row(self, k: int, model: NeRF) -> dict[str, Any]:
        occupancy = getattr(model.coarse, "occupancy", None)  # the hash-grid field's
        return {} if occupancy is None else {"occupied": occupancy.fraction()}

    def renderer(self, model: NeRF, views: Views):
        """``(origins, dirs, viewdirs) -> rgb`` of whole views, deterministic; rays are moved to
        the agent's device and colours come back on the CPU."""
        rendering = self.rendering(model, views, train=False)
        dev = self.device

        def render(origins, dirs, viewdirs):
            out = render_image(
                origins.to(dev), dirs.to(dev), chunk=self.cfg.model.chunk,
                viewdirs=None if viewdirs is None else viewdirs.to(dev), **rendering,
            )
            return out["rgb"].cpu()

        return render

    def quick_eval(self, model: NeRF, test: Views) -> dict[str, float]:
        with eval_mode(model):
            return {"psnr": evaluate(self.renderer(model, test), test, with_lpips=False).psnr}

    def evaluate(self, model: NeRF, test: Views, run_dir: Path) -> dict[str, Any]:
        save_dir = run_dir / "renders" / f"agent_{self.rank}"
        with eval_mode(model):
            res = evaluate(self.renderer(model, test), test, save_dir=save_dir)
        for name, image in zip(test.names, res.images):
            self.recorder.render(self.rounds - 1, self.rank, name, image)
        scores = {"psnr": res.psnr, "ssim": res.ssim, "lpips": res.lpips}
        return scores | self.pose_results(run_dir) | {"per_view_psnr": res.per_view_psnr}


def position_encodings(model: NeRF) -> list[tuple[nn.Module, int]]:
    """The encodings of points (not of directions) in ``model``'s fields, each with its count of
    levels (hash-grid levels or octaves): where BARF's coarse-to-fine window applies."""
    out = []
    for f in dict.fromkeys(x for x in (model.coarse, model.fine) if x is not None):
        grid, octaves = getattr(f, "grid", None), getattr(f, "pos_enc", None)
        if grid is not None:
            out.append((grid, grid.levels))
        elif octaves is not None and octaves.num_freqs:
            out.append((octaves, octaves.num_freqs))
    return out


@contextmanager
def eval_mode(model: nn.Module) -> Iterator[None]:
    """``model.eval()`` inside the block, ``model.train()`` after it."""
    model.eval()
    try:
        yield
    finally:
        model.train()
