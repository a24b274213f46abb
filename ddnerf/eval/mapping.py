"""Evaluation of an RGB-D map (``model=sdf``): held-out views, the mesh, and what each agent
knows of the parts of the scene only others saw.

# Shapes: N views, H × W pixels, P surface points.

An agent's map is judged three ways:

- held-out views: depth L1 (cm) and colour PSNR/SSIM of the first surface along each pixel's
  ray (``rendering.sdf.surface_render``), over pixels with a depth measurement;
- the mesh (marching cubes of the SDF over the scene box) against the ground-truth mesh,
  both culled to what the training cameras could see: accuracy, completion, completion ratio,
  Chamfer-L1, F-score (``mesh_metrics``);
- for each trajectory a, the completion ratio on the ground-truth surface seen by other
  trajectories' cameras and by none of a's: for agent a, the rooms it never entered.

The culling uses every agent's training cameras and depth maps, as an evaluator with the whole
dataset would; training never reads another agent's frames.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import torch
import trimesh

from ddnerf.data.rays import view_rays
from ddnerf.data.views import Views
from ddnerf.eval.mesh import extract_mesh, render_mesh, sample_surface, save_figure, write_mesh
from ddnerf.eval.mesh_metrics import (
    VISIBLE_TOLERANCE,
    completion_ratio,
    culled_points,
    mesh_metrics,
    seen_only_by_others,
    visibility,
)
from ddnerf.eval.metrics import psnr, ssim
from ddnerf.io import write_png
from ddnerf.models.config import ModelConfig
from ddnerf.rendering.sdf import surface_render

log = logging.getLogger("ddnerf")

THRESHOLD = 0.05
"""Distance (scene units, metres) under which a point counts as reconstructed: 5 cm."""

SAMPLES = 200_000
"""The fewest points sampled on a mesh (before culling) for the mesh metrics: Co-SLAM's count."""

SAMPLES_PER_M2 = 1_500
"""Points sampled per square metre of a mesh's surface, up to ``MAX_SAMPLES``. Metrics on
points are only as fine as the points: a fixed count spreads thin over a large scene (200 000
points on a 527 m² apartment score the ground truth against a resampling of itself at 2.5 cm
accuracy and 95 % completion ratio; this density, at 1.3 cm and 100 %)."""

MAX_SAMPLES = 2_000_000
"""The most points sampled on one mesh (a field's mesh can hold large invented surfaces)."""


def surface_samples(mesh: trimesh.Trimesh) -> int:
    """Points to sample on ``mesh``: ``SAMPLES_PER_M2`` per square metre of its area, within
    [``SAMPLES``, ``MAX_SAMPLES``]."""
    return int(np.clip(round(SAMPLES_PER_M2 * float(mesh.area)), SAMPLES, MAX_SAMPLES))


def scene_bounds(views: Views, pad: float, per_view: int = 20_000) -> np.ndarray:
    """The box [2, 3] around every point the depth maps measure, padded by ``pad``.

    Back-projects about ``per_view`` pixels of every view (every s-th row and column) with
    depth > 0 (``o + D d``).
    """
    stride = max(1, int(np.sqrt(views.height * views.width / per_view)))
    points = []
    for n in range(len(views)):
        rays = view_rays(views, n)
        depth = torch.from_numpy(views.depths[n])[::stride, ::stride]
        valid = depth > 0
        o, d = rays.origins[::stride, ::stride][valid], rays.dirs[::stride, ::stride][valid]
        points.append((o + depth[valid][:, None] * d).numpy())
    points = np.concatenate(points) if points else np.zeros((0, 3))
    if not len(points):
        raise ValueError("no depth measurement in any training view: cannot bound the scene")
    return np.stack([points.min(0) - pad, points.max(0) + pad]).astype(np.float32)


@torch.no_grad()
def render_rgbd(field, cfg: ModelConfig, views: Views) -> tuple[np.ndarray, np.ndarray]:
    """Depth [N, H, W] and colour [N, H, W, 3] of the first surface through every pixel."""
    depths, images = [], []
    for n in range(len(views)):
        rays = view_rays(views, n)
        o, d = rays.origins.reshape(-1, 3), rays.dirs.reshape(-1, 3)
        depth, rgb = surface_render(
            field, o, d, views.near, views.far, cfg.eval_samples, cfg.chunk, field.bounds
        )
        depths.append(depth.reshape(views.height, views.width).numpy())
        images.append(rgb.clamp(0, 1).reshape(views.height, views.width, 3).numpy())
    return np.stack(depths), np.stack(images)


def view_scores(depths: np.ndarray, images: np.ndarray, views: Views) -> dict[str, Any]:
    """Depth L1 (cm) over measured pixels, where a pixel with no surface counts as depth 0,
    and colour PSNR / SSIM over the whole image."""
    valid = views.depths > 0
    l1 = np.abs(depths - views.depths)[valid]
    per_view = {name: psnr(p, g) for name, p, g in zip(views.names, images, views.images)}
    return {
        "depth_l1_cm": 100.0 * float(l1.mean()) if l1.size else None,
        "psnr": float(np.mean(list(per_view.values()))),
        "ssim": float(np.mean([ssim(p, g) for p, g in zip(images, views.images)])),
        "per_view_psnr": per_view,
        "no_surface_pct": 100.0 * float((depths[valid] == 0).mean()) if l1.size else None,
    }


def agent_mesh(field, cfg: ModelConfig, path: Path) -> trimesh.Trimesh:
    """Marching cubes of the field's SDF over its scene box, written to ``path`` as PLY."""
    field.eval()
    bounds = field.bounds.numpy().astype(np.float64)
    mesh = extract_mesh(field.sdf, bounds, cfg.mesh_voxel, color_fn=field.color, chunk=cfg.chunk)
    field.train()
    write_mesh(mesh, path)
    return mesh


class GroundTruth:
    """The ground-truth surface, sampled and culled once, with who saw each point.

    Args:
        mesh: the ground-truth mesh.
        cameras: every training view of every agent (poses, intrinsics, depth maps).
        owner: [N] the trajectory (agent) each of those views belongs to.
        samples: points sampled on the mesh (before culling, for "ddnerf").
        seed: the sampling seed.
        culling: the protocol that culls both surfaces (``mesh_metrics.CULLING``). Who saw a
            point (``unseen_by``) is always decided by ``visibility``.
    """

    def __init__(
        self,
        mesh: trimesh.Trimesh,
        cameras: Views,
        owner: np.ndarray,
        samples: int,
        seed: int,
        culling: str = "ddnerf",
    ) -> None:
        ours = culling == "ddnerf"  # its culling is the visibility: test each point once
        if ours:
            points = sample_surface(mesh, samples, seed)
        else:
            points = culled_points(mesh, cameras, samples, seed, culling)
        seen = visibility(points, cameras, VISIBLE_TOLERANCE, np.asarray(owner, dtype=np.int64))
        if ours:
            keep = seen.any(axis=1)
            points, seen = points[keep], seen[keep]
        self.points, self.culling = points, culling
        self.seen = seen  # [P, agents]: which trajectories saw each point
        self.mesh, self.cameras = mesh, cameras

    def unseen_by(self, agent: int) -> np.ndarray:
        """Mask [P]: points seen by another trajectory's cameras and none of ``agent``'s."""
        return seen_only_by_others(self.seen, np.arange(self.seen.shape[1]), agent)

    def score(self, mesh: trimesh.Trimesh, samples: int, seed: int) -> dict[str, Any]:
        """Mesh metrics of ``mesh`` (culled to the cameras) and, per trajectory a, the
        completion ratio on the surface only the other trajectories saw."""
        pred = culled_points(mesh, self.cameras, samples, seed, self.culling)
        out: dict[str, Any] = mesh_metrics(pred, self.points, THRESHOLD)
        agents = self.seen.shape[1]
        out["completion_unseen"] = [
            _or_none(completion_ratio(pred, self.points[self.unseen_by(a)], THRESHOLD))
            for a in range(agents)
        ]
        out["unseen_points"] = [int(self.unseen_by(a).sum()) for a in range(agents)]
        out["gt_points"] = len(self.points)
        out["mesh_faces"] = len(mesh.faces)
        return out


def _or_none(x: float) -> float | None:
    return None if not np.isfinite(x) else float(x)


def load_gt_mesh(path: Path) -> trimesh.Trimesh:
    """The ground-truth mesh at ``path`` (one mesh, even if the file holds a scene)."""
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as e:  # trimesh raises many kinds for a damaged file
        raise ValueError(f"{path}: cannot be read as a mesh ({e})") from None
    if not isinstance(mesh, trimesh.Trimesh) or not len(mesh.faces):
        raise ValueError(f"{path}: holds no triangles")
    return mesh


def overview_camera(bounds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(eye, target) of the fixed overview: above the box's −y side, looking down at its
    centre, far enough back for the whole box to fit a 60° view."""
    lo, hi = np.asarray(bounds, dtype=np.float64)
    centre, size = 0.5 * (lo + hi), hi - lo
    reach = float(max(size[0], size[1]))
    eye = np.array([centre[0], lo[1] - 0.35 * reach, hi[2] + 0.7 * reach])
    return eye, np.array([centre[0], centre[1], lo[2]])


PICTURE_EDGE = 0.1
"""Faces longer than this (scene units) are split before a picture: the painter's algorithm of
``render_mesh`` and the per-face culling both need small faces (a box wall is two triangles)."""


def small_faces(mesh: trimesh.Trimesh, max_edge: float = PICTURE_EDGE) -> trimesh.Trimesh:
    """``mesh`` with every face split until no edge exceeds ``max_edge``, colours kept."""
    edges = np.linalg.norm(np.diff(mesh.triangles, axis=1, append=mesh.triangles[:, :1]), axis=-1)
    if not len(mesh.faces) or edges.max() <= max_edge:
        return mesh
    colors = np.asarray(mesh.visual.face_colors)
    fine, index = mesh.subdivide_to_size(max_edge, max_iter=20, return_index=True)
    fine.visual.face_colors = colors[index]
    return fine


PICTURE_CAMERAS = 60
"""At most this many of the training cameras (evenly spaced) decide what a picture shows."""


def visible_part(mesh: trimesh.Trimesh, cameras: Views) -> trimesh.Trimesh:
    """The faces of ``mesh`` whose centre one of (at most ``PICTURE_CAMERAS`` of) the cameras
    saw (``visibility``): for pictures, what the metrics judge, without the surfaces a field
    invents behind walls or outside the room."""
    mesh = small_faces(mesh)
    if not len(mesh.faces):
        return mesh
    step = -(-len(cameras) // PICTURE_CAMERAS)
    some = cameras.subset(np.arange(0, len(cameras), step))
    one = np.zeros(len(some), dtype=np.int64)  # a single column: seen by any of them
    keep = visibility(mesh.triangles_center, some, VISIBLE_TOLERANCE, one)[:, 0]
    part = mesh.copy()
    part.update_faces(keep)
    part.remove_unreferenced_vertices()
    return part


def save_overview(
    mesh: trimesh.Trimesh, bounds: np.ndarray, path: Path, cameras: Views | None = None
) -> None:
    """A picture of ``mesh`` (its ``visible_part`` when ``cameras`` are given) from
    ``overview_camera(bounds)``, as PNG."""
    import cv2

    if cameras is not None:
        mesh = visible_part(mesh, cameras)
    eye, target = overview_camera(bounds)
    image = render_mesh(mesh, eye, target, size=(480, 360))
    path.parent.mkdir(parents=True, exist_ok=True)
    write_png(path, cv2.cvtColor(image, cv2.COLOR_RGB2BGR))


def overview_figure(mesh_dir: Path, agents: int, out_path: Path) -> None:
    """Every agent's overview picture beside the ground truth's, in one PNG."""
    import cv2

    names = [("ground truth", "gt.png")] + [(f"agent {a}", f"agent_{a}.png") for a in range(agents)]
    panels = []
    for title, name in names:
        if not (mesh_dir / name).exists():  # no ground truth: no gt.png
            continue
        image = cv2.imread(str(mesh_dir / name))
        if image is not None:
            panels.append((title, cv2.cvtColor(image, cv2.COLOR_BGR2RGB)))
    if panels:
        save_figure(panels, out_path, columns=min(len(panels), 4))


def format_mapping(results: dict[str, Any]) -> str:
    """The per-agent mapping table printed at the end of a run."""
    head = (
        f"{'agent':>5}  {'depth L1 cm':>11}  {'acc cm':>7}  {'comp cm':>7}  {'comp %':>7}  "
        f"{'F %':>6}  {'unseen comp %':>13}"
    )
    lines = [head, "-" * len(head)]
    for a in results["per_agent"]:
        m = a.get("mesh")
        depth = "n/a" if a["depth_l1_cm"] is None else f"{a['depth_l1_cm']:.2f}"
        if m is None:
            lines.append(f"{a['rank']:>5}  {depth:>11}  (no ground-truth mesh)")
            continue
        unseen = m["completion_unseen"]
        mine = unseen[a["rank"]] if len(results["per_agent"]) > 1 else None
        text = "n/a" if mine is None else f"{mine:.1f}"
        if len(results["per_agent"]) == 1:  # the server: every trajectory's "unseen" part
            text = "/".join("n/a" if u is None else f"{u:.0f}" for u in unseen)
        lines.append(
            f"{a['rank']:>5}  {depth:>11}  {m['accuracy_cm']:>7.2f}  {m['completion_cm']:>7.2f}  "
            f"{m['completion_ratio']:>7.1f}  {m['fscore']:>6.1f}  {text:>13}"
        )
    note = results["mapping"].get("mesh_metrics")
    if note:
        lines.append(f"mesh metrics {note}")
    lines.append(
        "unseen comp: completion ratio on the ground-truth surface that only other agents' "
        "cameras saw (the server: for each trajectory in turn)"
    )
    return "\n".join(lines)
