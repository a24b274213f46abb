"""RGB-D mapping: a signed-distance map of a room from streaming frames (field ``sdf``).

Each agent's frames arrive along its trajectory (``train.mode=online``, ``data.stream``); its
data loss is Co-SLAM's weighted sum of colour, depth, SDF and free-space losses on rays sampled
around the measured depth (``rendering.sdf``). It is judged on held-out frames (depth L1, colour)
and by its mesh against the ground truth, including the parts only the other robots saw
(``eval.mapping``).

The trajectories are the partition of the training frames into ``agents`` parts, whoever
trains: the centralised server holds them all, each arriving at its robot's pace.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ddnerf import record
from ddnerf.data import Views, apartment_root, room_root
from ddnerf.data.ros.stream import BagStream
from ddnerf.data.stream import FrameStream, RGBDBatcher
from ddnerf.eval import mapping
from ddnerf.eval.evaluate import save_images
from ddnerf.eval.report import mean_of
from ddnerf.eval.trajectory import plot_registration
from ddnerf.faults import Faults
from ddnerf.rendering.sdf import RGBDLossWeights, depth_guided_samples, rgbd_losses, total_loss
from ddnerf.tasks.base import LossFn, Partition, Task
from ddnerf.tasks.refine import robot_refiner, true_posed
from ddnerf.tasks.register import FrameRegistration
from ddnerf.tasks.track import Tracker

log = logging.getLogger("ddnerf")

RESIDUAL_WARNING = 0.5
"""An agent warns that its poses did not converge when the median depth error of the map seen
from its own refined frames exceeds this fraction of ``model.truncation``."""

MESH_KEYS = ("accuracy_cm", "completion_cm", "completion_ratio", "chamfer_l1_cm", "fscore")


class MappingTask(Task):
    """RGB-D mapping (``model=sdf``, e.g. ``+experiment=room``).

    After ``prepare``: ``segments``, the [start, end) ranges of the agent's views that are its
    trajectories (one; all of them for the centralised server); ``stream``, the frames held in
    each round; ``cameras``, every agent's training views, and ``truth``, the ground-truth
    surface culled to them (read before training, so that a bad mesh file stops the run before
    it starts), both for the final evaluation only.
    """

    name = "mapping"
    on_device = False  # its batcher and depth-guided sampler draw on the CPU

    def prepare(self, train: Views, partition: Partition, data_dir: Path) -> Views:
        cfg = self.cfg
        if train.depths is None:
            raise ValueError(f"model=sdf needs depth images; dataset={cfg.dataset.name} has none")
        parts = partition.team
        owner = np.zeros(len(train), dtype=np.int64)
        for a, idx in enumerate(parts):
            owner[idx] = a
        self.server = partition.server  # holds every robot's trajectory
        mine = partition.held
        ends = np.cumsum([len(p) for p in mine])
        self.segments = [(int(e - len(p)), int(e)) for p, e in zip(mine, ends)]
        t = cfg.train
        views = train.subset(np.concatenate(mine))
        self.stream = self._stream(views, self.segments)
        # the evaluation knows the truth: what the cameras saw, from where they really were
        self.cameras, self.truth = true_posed(train), None
        self.gt_mesh = self._gt_mesh_path(data_dir)
        if self.gt_mesh is not None:
            mesh = mapping.load_gt_mesh(self.gt_mesh)
            self.truth = mapping.GroundTruth(
                mesh, self.cameras, owner, mapping.surface_samples(mesh), cfg.seed,
                culling=cfg.model.culling,
            )
        if cfg.model.bounds is None:  # identical on every agent: all read the same cameras
            pad = 2 * cfg.model.truncation
            self.bounds = torch.from_numpy(mapping.scene_bounds(train, pad))
        if self.rounds is None:  # every agent computes the same budget, from every trajectory
            if not self.stream.online:
                raise ValueError("train.rounds=null needs train.mode=online (frames that arrive)")
            ends = np.cumsum([len(p) for p in parts])
            team = [(int(e - len(p)), int(e)) for p, e in zip(parts, ends)]
            arrival = self._stream(train.subset(np.concatenate(parts)), team).rounds_to_receive()
            self.rounds = arrival + round(t.after_arrival * arrival)
        need = self.stream.rounds_to_receive()
        if self.rank == 0 and self.rounds < need:
            log.warning(
                "train.rounds=%d ends before the last frames arrive (round %d at "
                "train.frames_per_round=%d): the rest are never trained on",
                self.rounds, need, t.frames_per_round,
            )
        self.views = views
        self.tracker: Tracker | None = None
        """The Gauss–Newton tracking of the refined poses (``model.pose_solver=track``), once
        the loss is made; None: no refinement, or Adam's steps with the field's."""
        self.registration: FrameRegistration | None = None
        """A team robot's frame registered against its neighbours' maps
        (``refine_poses=frames+frame``), once the loss is made."""
        if cfg.model.refine_poses != "none":
            held = list(range(len(parts))) if self.server else [self.rank]
            self.refiner = robot_refiner(cfg, views, self.segments, held, len(parts), self.rounds)
        return views

    def _stream(self, views: Views, segments: list[tuple[int, int]]) -> FrameStream:
        """The frames held in each round: F per round, or by their stamps (``train.round_s``)."""
        t = self.cfg.train
        online = t.mode == "online"
        if online and t.round_s is not None:
            if views.stamps is None:
                raise ValueError(
                    f"train.round_s={t.round_s}: dataset={self.cfg.dataset.name} has no frame "
                    "stamps (bags do); use train.frames_per_round"
                )
            return BagStream(segments, views.stamps, t.round_s, t.frames_per_round,
                             t.keyframe_every)
        return FrameStream(segments, online, t.frames_per_round, t.keyframe_every)

    def _gt_mesh_path(self, data_dir: Path) -> Path | None:
        """The ground-truth mesh: ``dataset.gt_mesh``, or the generated room's or apartment's."""
        d = self.cfg.dataset
        if getattr(d, "gt_mesh", None):
            return Path(d.gt_mesh)
        if d.name == "room":
            return room_root(d, data_dir) / "mesh.ply"
        if d.name == "apartment":
            return apartment_root(d, data_dir) / "mesh.ply"
        return None

    @property
    def local_variables(self):
        """The tracker when the poses are tracked, else the refiner (or None); wrapped in the
        frame's registration where a team robot learns its frame."""
        inner = self.tracker if self.tracker is not None else self.refiner
        return self.registration if self.registration is not None else inner

    def loss_fn(self, model, views: Views, gen: torch.Generator, faults: Faults) -> LossFn:
        """Each call draws ``train.batch_rays`` measured rays from the frames the stream holds
        in its current round, samples them around the measured depth and returns the weighted
        sum of the colour, depth, SDF and free-space losses."""
        cfg, stream = self.cfg, self.stream
        batcher = RGBDBatcher(views, cfg.train.batch_rays, gen)
        m, field = cfg.model, model.coarse
        weights = RGBDLossWeights(m.w_color, m.w_depth, m.w_sdf, m.w_free)
        refiner = self.refiner
        tracked = refiner is not None and m.pose_solver == "track"
        if tracked:  # the poses take their own steps (tasks.track): the loss holds them still
            self.tracker = Tracker(refiner, field, batcher, stream)
        if refiner is not None:
            refiner.arrive(stream.ends(stream.round))
        if refiner is not None and refiner.registered:
            inner = self.tracker if tracked else refiner
            truth = views.true_poses
            first = None if truth is None else truth[self.segments[0][0]].astype(np.float64)
            self.registration = FrameRegistration(
                inner, refiner, model, field, batcher, stream, first
            )
            log.warning(
                "agent %d: its frame is registered against its neighbours' maps "
                "(model.refine_poses=frames+frame): measured to help only frames off by about "
                "10 cm or more, and to move frames off by 2 cm further off (docs/poses.md)",
                self.rank,
            )

        def loss() -> torch.Tensor:
            if stream.online:
                current, keys = stream.current
                batch = batcher.next(current, keys, cfg.train.current_fraction)
            else:
                batch = batcher.uniform()
            t = depth_guided_samples(
                batch.depth, views.near, m.truncation, m.n_coarse, m.n_surface, gen
            )
            origins, dirs = batch.origins, batch.dirs
            if refiner is not None:
                motions = refiner.motions()
                motions = motions.detach() if tracked else motions
                origins, dirs = refiner.move(origins, dirs, batch.frame, motions)
            s, rgb = field(origins[:, None, :] + t[..., None] * dirs[:, None, :])
            losses = rgbd_losses(s, rgb, t, batch.rgb, batch.depth, m.truncation)
            value = total_loss(losses, weights)
            if refiner is not None and not tracked:
                value = value + refiner.prior(motions)
            return faults.loss(value)

        return loss

    def start_round(self, k: int) -> None:
        self.stream.start_round(k)
        if self.refiner is not None:
            self.refiner.arrive(self.stream.ends(k))
        idx, segment = record.arrivals(self.stream, k)  # the frames that arrive now
        owner = segment if self.server else self.rank
        record.record_frames(self.recorder, k, self.views, idx, owner)

    def round_row(self, k: int, model) -> dict[str, Any]:
        return {"frames": self.stream.received(k)}

    def quick_eval(self, model, test: Views) -> dict[str, float]:
        test = true_posed(test)  # the map is judged where the held-out frames really were
        depths, images = mapping.render_rgbd(model.coarse, self.cfg.model, test)
        scores = mapping.view_scores(depths, images, test)
        return {"psnr": scores["psnr"], "depth_l1_cm": scores["depth_l1_cm"]}

    def evaluate(self, model, test: Views, run_dir: Path) -> dict[str, Any]:
        """Held-out view scores, the mesh (PLY and picture) and its metrics."""
        cfg, rank, field = self.cfg, self.rank, model.coarse
        test = true_posed(test)
        depths, images = mapping.render_rgbd(field, cfg.model, test)
        scores = mapping.view_scores(depths, images, test)
        save_images(run_dir / "renders" / f"agent_{rank}", test.names, images)
        last = self.rounds - 1
        for name, image, depth in zip(test.names, images, depths):
            self.recorder.render(last, rank, name, image, depth)
        mesh_dir = run_dir / "meshes"
        mesh = mapping.agent_mesh(field, cfg.model, mesh_dir / f"agent_{rank}.ply")
        self.recorder.geometry(last, rank, "mesh", mesh)
        box = field.bounds.numpy()
        mapping.save_overview(mesh, box, mesh_dir / f"agent_{rank}.png", self.cameras)
        scores["lpips"] = None  # not defined for this task's renders: see results["mapping"]
        scores["mesh"] = None
        if self.truth is not None:
            scores["mesh"] = self.truth.score(mesh, mapping.surface_samples(mesh), cfg.seed + 1)
            if rank == 0:
                mapping.save_overview(self.truth.mesh, box, mesh_dir / "gt.png", self.cameras)
        if self.refiner is not None:
            scores |= self.pose_results(run_dir)
            scores["own_depth_residual_cm"] = residual = own_residual(field, cfg.model, self)
            if self.registration is not None:
                scores["registration"] = fits = self.registration.outputs()
                last = fits["rounds"][-1]["residual_cm"] if fits["rounds"] else math.inf
                if not last <= 100 * RESIDUAL_WARNING * cfg.model.truncation:
                    log.warning(
                        "agent %d: its frame did not register: its depth misses its neighbours' "
                        "maps by %.1f cm (median, last round, > %.0f %% of the truncation); its "
                        "frame may lie outside the basin (docs/poses.md): give a closer "
                        "model.frame_start",
                        rank, last, 100 * RESIDUAL_WARNING,
                    )
            if residual > 100 * RESIDUAL_WARNING * cfg.model.truncation:
                log.warning(
                    "agent %d: its poses did not converge: the map misses its own frames' depth "
                    "by %.1f cm (median, > %.0f %% of the truncation); its frame may lie outside "
                    "the basin (docs/poses.md): give a closer model.frame_start",
                    rank, residual, 100 * RESIDUAL_WARNING,
                )
        return scores

    def summarize(self, run_dir: Path, per_agent: list[dict[str, Any]]) -> dict[str, Any]:
        """results.json's ``mapping``: the mode, the ground truth used, mean mesh metrics; and
        ``meshes.png``, every agent's mesh beside the ground truth."""
        cfg, gt_path = self.cfg, self.gt_mesh
        meshes = [a["mesh"] for a in per_agent]
        summary: dict[str, Any] = {
            "mode": cfg.train.mode,
            "frames_per_round": cfg.train.frames_per_round,
            "keyframe_every": cfg.train.keyframe_every,
            "threshold_cm": 100 * mapping.THRESHOLD,
            "gt_mesh": None if gt_path is None else str(gt_path),
            "mean": {k: mean_of([m[k] if m else None for m in meshes]) for k in MESH_KEYS},
            "depth_l1_cm": mean_of([a["depth_l1_cm"] for a in per_agent]),
            "segments": self.segments if self.server else None,
        }
        if gt_path is None:
            summary["mesh_metrics"] = "unavailable: no ground-truth mesh (set dataset.gt_mesh=PATH)"
        mapping.overview_figure(run_dir / "meshes", len(per_agent), run_dir / "meshes.png")
        plot_registration(per_agent, run_dir / "registration.png")
        return {"mapping": summary}

    def report(self, results: dict[str, Any]) -> list[str]:
        return [mapping.format_mapping(results)]


def own_residual(field, cfg, task: MappingTask, frames: int = 8) -> float:
    """The median depth error (cm) of the map seen from ``frames`` of the agent's own frames
    at their refined poses, over the pixels both measured and rendered: near the sensor's
    noise when the poses converged, of the order of a misplacement when they did not."""
    views, refiner = task.views, task.refiner
    pick = np.unique(np.linspace(0, len(views) - 1, min(frames, len(views))).round().astype(int))
    own = dataclasses.replace(views.subset(pick), poses=refiner.refined()[pick].astype(np.float32))
    with torch.no_grad():
        depths, _ = mapping.render_rgbd(field, cfg, own)
    measured = np.asarray(own.depths)
    both = (measured > 0) & (depths > 0)
    if not both.any():
        return float("inf")
    return float(100 * np.median(np.abs(depths - measured)[both]))
