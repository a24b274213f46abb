"""Mesh quality against a ground-truth surface, as in Co-SLAM / NICE-SLAM's evaluation.

# Shapes: P points, Q points of the other set, N views, H×W depth maps.

Both surfaces are compared as point samples (``mesh.sample_surface``). Scene units are metres,
so distances are reported in centimetres (×100) and ratios in percent. Before scoring, both
surfaces are culled to what the cameras could see, by one of the protocols in ``CULLING``
(docs/mapping-evaluation.md compares them):

- "ddnerf": points sampled first, each kept if a view measured depth on the ray through it
  and the point is not behind that measurement (``visibility``, ``cull``);
- "nice-slam": NICE-SLAM's (and iMAP's) frustum culling: faces with a vertex inside some
  camera's viewing frustum are kept, occluded or not (``frustum_culled``), then sampled.
"""

from __future__ import annotations

import cv2
import numpy as np
import trimesh
from scipy.spatial import cKDTree

from ddnerf.data.views import Views
from ddnerf.eval.mesh import sample_surface

VISIBLE_TOLERANCE = 0.03
"""A surface point counts as seen in a view if it is at most this far behind the measured depth."""


def _as_points(points: np.ndarray, name: str) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{name} must have shape [P, 3], got {points.shape}")
    return points


def project(points: np.ndarray, views: Views, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates and z-depths of world points in view n.

    With c2w = [R | t] and camera coordinates q = Rᵀ (p − t), the z-depth is d = −q_z and
    (inverting the ray d·R [(u′ − c_x)/f_x, −(v′ − c_y)/f_y, −1] of ``rays.camera_rays``)
    u′ = c_x + f_x q_x / d, v′ = c_y − f_y q_y / d; pixel (u, v) = (⌊u′⌋, ⌊v′⌋).

    Returns:
        (uv′ float64 [P, 2], only meaningful where d > 0; d float64 [P]).
    """
    q, depth = project_camera(points, views, n)
    fx, fy, cx, cy = views.camera(n)
    safe = np.where(depth > 0, depth, 1.0)
    uv = np.stack([cx + fx * q[:, 0] / safe, cy - fy * q[:, 1] / safe], axis=-1)
    return uv, depth


def visibility(
    points: np.ndarray, views: Views, tolerance: float, groups: np.ndarray | None = None
) -> np.ndarray:
    """Which views (or groups of views) saw each point: bool [P, N], or [P, G] with ``groups``.

    Point p is visible in view n when, with (u′, v′, d) from ``project`` and (u, v) = (⌊u′⌋, ⌊v′⌋):
    d > 0, 0 ≤ u < W, 0 ≤ v < H, a depth D was measured there (``measured_depth``: the
    surface's depth on the ray through p itself, not through the pixel's centre) and p is at
    most ``tolerance`` behind it along that ray: (d − D)·‖r(u′, v′)‖ ≤ tolerance, with r the
    ray's direction per unit of z-depth. Both matter for thin walls seen at a grazing angle:
    the pixel centre's depth, or a z-depth difference, would let the wall's back face through.

    Only the points of the blocks a view can reach (``Blocks.reachable``) are projected into
    it, and only those not behind the deepest of the 3×3 pixels around them are interpolated;
    both tests are conservative, so the answer is the same as testing every point fully.

    Args:
        points: float [P, 3] world points.
        views: views with ``depths``.
        tolerance: slack in scene units for points on (or just behind) the observed surface.
        groups: int [N] the column of each view (e.g. its trajectory): column g is true where
            some view of group g saw the point. None: one column per view.
    """
    points = _as_points(points, "points")
    if views.depths is None:
        raise ValueError("visibility needs views with depth maps (views.depths is None)")
    if not tolerance >= 0:
        raise ValueError(f"tolerance must be >= 0, got {tolerance}")
    groups = np.arange(len(views)) if groups is None else np.asarray(groups, dtype=np.int64)
    if groups.shape != (len(views),) or (len(groups) and groups.min() < 0):
        raise ValueError(f"groups must be [N={len(views)}] non-negative ints, got {groups.shape}")
    out = np.zeros((len(points), int(groups.max(initial=-1)) + 1), dtype=bool)
    blocks = Blocks(points)
    for n in range(len(views)):
        depths = np.asarray(views.depths[n])
        reach = float(depths.max(initial=0.0)) + tolerance  # no point beyond it passes
        near = np.flatnonzero(blocks.reachable(views, n, reach))
        if not len(near):
            continue
        uv, depth = project(points[near], views, n)
        inside = (
            (depth > 0)
            & (uv[:, 0] >= 0) & (uv[:, 0] < views.width)
            & (uv[:, 1] >= 0) & (uv[:, 1] < views.height)
        )
        idx = np.flatnonzero(inside)
        # the depth measured on p's ray is at most the deepest of the 3×3 pixels around p's
        # (``measured_depth`` reads 4 of them), so points behind that are occluded for sure
        deepest = cv2.dilate(depths.astype(np.float32), np.ones((3, 3), np.uint8))
        u, v = uv[idx, 0].astype(np.int64), uv[idx, 1].astype(np.int64)
        idx = idx[depth[idx] <= deepest[v, u] + tolerance]
        measured = measured_depth(depths, uv[idx])
        fx, fy, cx, cy = views.camera(n)
        ray = np.sqrt(1.0 + ((uv[idx, 0] - cx) / fx) ** 2 + ((uv[idx, 1] - cy) / fy) ** 2)
        seen = (measured > 0) & ((depth[idx] - measured) * ray <= tolerance)
        out[near[idx[seen]], groups[n]] = True
    return out


class Blocks:
    """Points bucketed into cubic blocks (``BLOCKS`` along the longest side of their box), each
    bounded by a sphere, so that a view projects only the points of blocks it can reach."""

    BLOCKS = 24

    def __init__(self, points: np.ndarray) -> None:
        lo = points.min(axis=0) if len(points) else np.zeros(3)
        side = max(float((points.max(axis=0) - lo).max()) if len(points) else 0.0, 1e-9)
        ijk = np.minimum(np.floor((points - lo) * (self.BLOCKS / side)), self.BLOCKS - 1)
        keys = (ijk.astype(np.int64) * [self.BLOCKS**2, self.BLOCKS, 1]).sum(axis=-1)
        _, self.block = np.unique(keys, return_inverse=True)
        self.block = self.block.reshape(-1)
        count = np.bincount(self.block)
        sums = np.stack([np.bincount(self.block, points[:, k]) for k in range(3)], axis=-1)
        self.centres = sums / np.maximum(count, 1)[:, None]
        reach = np.linalg.norm(points - self.centres[self.block], axis=-1)
        self.radii = np.zeros(len(count))
        np.maximum.at(self.radii, self.block, reach)

    def reachable(self, views: Views, n: int, max_depth: float) -> np.ndarray:
        """bool [P]: the points whose block's sphere meets view n's frustum up to z-depth
        ``max_depth``. With q the camera coordinates and d = −q_z, the frustum is the cone
        0 ≤ c_x d + f_x q_x ≤ W d, 0 ≤ c_y d − f_y q_y ≤ H d; a sphere (c, r) can meet a
        half-space a·q ≥ 0 only if a·c ≥ −r‖a‖."""
        centres, depth = project_camera(self.centres, views, n)
        fx, fy, cx, cy = views.camera(n)
        w, h = views.width, views.height
        planes = np.array(
            [[fx, 0.0, -cx], [-fx, 0.0, -(w - cx)], [0.0, -fy, -cy], [0.0, fy, -(h - cy)]]
        )
        margin = self.radii[:, None] * np.linalg.norm(planes, axis=-1)
        ok = (centres @ planes.T >= -margin).all(axis=-1)
        ok &= (depth + self.radii > 0) & (depth - self.radii <= max_depth)
        return ok[self.block]


def project_camera(points: np.ndarray, views: Views, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Camera coordinates q = Rᵀ (p − t) [P, 3] of world points in view n, and z-depths −q_z."""
    pose = np.asarray(views.poses[n], dtype=np.float64)
    q = (points - pose[:3, 3]) @ pose[:3, :3]
    return q, -q[:, 2]


def measured_depth(depth: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """The measured z-depth [P] at sub-pixel positions uv′ [P, 2] inside an H×W depth map.

    Inverse depth is interpolated bilinearly between the four nearest pixel centres (at
    u + ½, v + ½): exact on a plane, whose inverse depth is affine in (u′, v′). Where one of
    the four measured nothing, the pixel holding uv′ is taken as it is (0 when it measured
    nothing). Across an occluding edge the interpolation gives a depth between the two
    surfaces, so the far one loses at most a pixel's width there.
    """
    height, width = depth.shape
    u = np.floor(uv[:, 0]).astype(np.int64)
    v = np.floor(uv[:, 1]).astype(np.int64)
    nearest = depth[v, u].astype(np.float64)
    x = np.clip(uv[:, 0] - 0.5, 0.0, width - 1.0)
    y = np.clip(uv[:, 1] - 0.5, 0.0, height - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), width - 2) if width > 1 else np.zeros_like(u)
    y0 = np.minimum(np.floor(y).astype(np.int64), height - 2) if height > 1 else np.zeros_like(v)
    x1, y1 = np.minimum(x0 + 1, width - 1), np.minimum(y0 + 1, height - 1)
    corners = np.stack(
        [depth[y0, x0], depth[y0, x1], depth[y1, x0], depth[y1, x1]], axis=-1
    ).astype(np.float64)
    fx, fy = x - x0, y - y0
    weights = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], axis=-1)
    complete = (corners > 0).all(axis=-1)
    inverse = (weights / np.where(corners > 0, corners, 1.0)).sum(axis=-1)
    return np.where(complete, 1.0 / np.where(complete, inverse, 1.0), nearest)


def cull(points: np.ndarray, views: Views, tolerance: float) -> np.ndarray:
    """The points visible in at least one view: points[any_n visibility[:, n]], [P′, 3]."""
    points = _as_points(points, "points")
    return points[visibility(points, views, tolerance, np.zeros(len(views), np.int64))[:, 0]]


def in_any_frustum(points: np.ndarray, views: Views) -> np.ndarray:
    """Which points lie inside at least one view's frustum: bool [P].

    With (u′, v′, d) from ``project``: d > 0 and ½ < u′ < W + ½, ½ < v′ < H + ½, which is
    NICE-SLAM's 0 < u < W, 0 < v < H in its pixel convention (centres at integers). No depth
    is consulted: points behind a wall that faces the camera are inside.
    """
    points = _as_points(points, "points")
    inside = np.zeros(len(points), dtype=bool)
    for n in range(len(views)):
        uv, depth = project(points, views, n)
        inside |= (
            (depth > 0)
            & (uv[:, 0] > 0.5) & (uv[:, 0] < views.width + 0.5)
            & (uv[:, 1] > 0.5) & (uv[:, 1] < views.height + 0.5)
        )
    return inside


def frustum_culled(mesh: trimesh.Trimesh, views: Views) -> trimesh.Trimesh:
    """The faces of ``mesh`` with at least one vertex in some view's frustum
    (``in_any_frustum``; a face is dropped only when all three vertices are outside all)."""
    keep = in_any_frustum(np.asarray(mesh.vertices), views)[mesh.faces].any(axis=1)
    part = mesh.copy()
    part.update_faces(keep)
    part.remove_unreferenced_vertices()
    return part


def _ddnerf_points(mesh: trimesh.Trimesh, views: Views, samples: int, seed: int) -> np.ndarray:
    return cull(sample_surface(mesh, samples, seed), views, VISIBLE_TOLERANCE)


def _nice_slam_points(mesh: trimesh.Trimesh, views: Views, samples: int, seed: int) -> np.ndarray:
    return sample_surface(frustum_culled(mesh, views), samples, seed)


CULLING = {"ddnerf": _ddnerf_points, "nice-slam": _nice_slam_points}
"""Culling protocols by name: (mesh, views, samples, seed) -> the culled points [P, 3]."""


def culled_points(
    mesh: trimesh.Trimesh, views: Views, samples: int, seed: int, protocol: str = "ddnerf"
) -> np.ndarray:
    """``samples`` points on ``mesh`` (fixed by ``seed``), culled to ``views`` by ``protocol``
    (a key of ``CULLING``; "ddnerf" samples and then culls, so fewer points remain;
    "nice-slam" culls faces and samples ``samples`` points on what is left).

    Raises:
        ValueError: an unknown protocol (naming the valid ones).
    """
    if protocol not in CULLING:
        raise ValueError(f"culling={protocol!r} is not one of {sorted(CULLING)}")
    return CULLING[protocol](mesh, views, samples, seed)


def nearest_distances(queries: np.ndarray, points: np.ndarray) -> np.ndarray:
    """d_i = min_j |queries_i − points_j|, float64 [P] (inf for every query if points is empty)."""
    if len(points) == 0:
        return np.full(len(queries), np.inf)
    return cKDTree(points).query(queries, k=1, workers=-1)[0]


def _percent_within(distances: np.ndarray, threshold: float) -> float:
    """100 · mean_i [d_i < threshold] (0 for no distances)."""
    return 100.0 * float(np.mean(distances < threshold)) if len(distances) else 0.0


def mesh_metrics(
    pred_points: np.ndarray, gt_points: np.ndarray, threshold: float = 0.05
) -> dict[str, float]:
    """Accuracy, completion and F-score of a reconstruction sampled as points.

    With a_i = min_j |p_i − g_j| over predicted points p and c_j = min_i |g_j − p_i| over
    ground-truth points g, and τ = ``threshold`` (scene units):

        accuracy_cm      = 100 · mean_i a_i
        completion_cm    = 100 · mean_j c_j
        chamfer_l1_cm    = (accuracy_cm + completion_cm) / 2
        precision        = 100 · mean_i [a_i < τ]            (%)
        completion_ratio = recall = 100 · mean_j [c_j < τ]   (%)
        fscore           = 2 P R / (P + R)                   (%, 0 when P = R = 0)

    An empty prediction gives infinite distances and zero ratios.

    Raises:
        ValueError: empty ground truth, bad shapes, threshold ≤ 0.
    """
    pred = _as_points(pred_points, "pred_points")
    gt = _as_points(gt_points, "gt_points")
    if len(gt) == 0:
        raise ValueError("gt_points is empty: nothing to compare against")
    if not threshold > 0:
        raise ValueError(f"threshold must be > 0, got {threshold}")
    to_gt = nearest_distances(pred, gt)
    to_pred = nearest_distances(gt, pred)
    accuracy = 100.0 * float(to_gt.mean()) if len(pred) else float("inf")
    completion = 100.0 * float(to_pred.mean())
    precision, recall = _percent_within(to_gt, threshold), _percent_within(to_pred, threshold)
    total = precision + recall
    return {
        "accuracy_cm": accuracy,
        "completion_cm": completion,
        "completion_ratio": recall,
        "chamfer_l1_cm": 0.5 * (accuracy + completion),
        "precision": precision,
        "recall": recall,
        "fscore": 2.0 * precision * recall / total if total > 0 else 0.0,
    }


def completion_ratio(pred_points: np.ndarray, gt_points: np.ndarray, threshold: float) -> float:
    """100 · mean_j [min_i |g_j − p_i| < threshold] (%); nan for an empty ``gt_points``.

    Used on a subset of the ground truth, e.g. the surface seen only by other agents
    (``seen_only_by_others``), where an empty subset has no meaningful score.
    """
    pred = _as_points(pred_points, "pred_points")
    gt = _as_points(gt_points, "gt_points")
    if not threshold > 0:
        raise ValueError(f"threshold must be > 0, got {threshold}")
    if len(gt) == 0:
        return float("nan")
    return _percent_within(nearest_distances(gt, pred), threshold)


def seen_only_by_others(visible: np.ndarray, owner: np.ndarray, agent: int) -> np.ndarray:
    """Points another agent saw and ``agent`` never did, bool [P].

    seen_p = (∃ n: owner_n ≠ agent ∧ visible[p, n]) ∧ ¬(∃ n: owner_n = agent ∧ visible[p, n]).

    Args:
        visible: bool [P, N] from ``visibility``.
        owner: int [N], the agent whose training views include view n.
        agent: the agent to score.
    """
    visible = np.asarray(visible, dtype=bool)
    owner = np.asarray(owner).reshape(-1)
    if visible.ndim != 2 or visible.shape[1] != len(owner):
        raise ValueError(f"visible has shape {visible.shape}, expected [P, {len(owner)}] for owner")
    mine = owner == agent
    return visible[:, ~mine].any(axis=1) & ~visible[:, mine].any(axis=1)
