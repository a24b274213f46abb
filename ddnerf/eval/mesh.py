"""Meshes from a signed-distance field: marching cubes, PLY files, surface samples, pictures.

# Shapes: M grid points per chunk, V vertices, F faces, H×W picture, C panels.

Sign convention: the SDF is negative inside surfaces and positive in free space, as in
Co-SLAM / NICE-SLAM; extracted faces are wound so that their normals point toward positive
SDF. Scene units are metres.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch
import trimesh
from torch import Tensor

from ddnerf.io import write_figure
from ddnerf.io import write_mesh as write_ply

log = logging.getLogger("ddnerf")

GREY = (160, 160, 160, 255)
"""RGBA vertex colour of a mesh extracted without a colour function."""


def grid_axes(bounds: np.ndarray, voxel_size: float) -> tuple[list[np.ndarray], np.ndarray]:
    """Sample positions along x, y, z of the smallest grid with spacing ≤ ``voxel_size``.

    Along each axis n = ⌈(max − min) / voxel_size⌉ + 1 samples, spacing h = (max − min)/(n − 1),
    so both corners of ``bounds`` are grid points.

    Returns:
        ([x [n_x], y [n_y], z [n_z]] float64, spacing h float64 [3]).
    """
    bounds = np.asarray(bounds, dtype=np.float64)
    if bounds.shape != (2, 3) or not np.isfinite(bounds).all():
        raise ValueError(f"bounds must be a finite [2, 3] array (min, max), got {bounds.tolist()}")
    extent = bounds[1] - bounds[0]
    if (extent <= 0).any():
        raise ValueError(f"bounds max must exceed min on every axis, got {bounds.tolist()}")
    if not voxel_size > 0:
        raise ValueError(f"voxel_size must be > 0, got {voxel_size}")
    counts = np.ceil(extent / voxel_size - 1e-9).astype(np.int64) + 1
    axes = [np.linspace(lo, hi, n) for lo, hi, n in zip(bounds[0], bounds[1], counts)]
    return axes, extent / (counts - 1)


def _evaluate(
    fn: Callable[[Tensor], Tensor], points: np.ndarray, width: int, chunk: int
) -> np.ndarray:
    """``fn`` on float32 ``points`` [M, 3] in chunks, without gradients; float32 [M, width]."""
    out = np.empty((len(points), width), dtype=np.float32)
    with torch.no_grad():
        for s in range(0, len(points), chunk):
            x = torch.from_numpy(np.ascontiguousarray(points[s : s + chunk], dtype=np.float32))
            y = fn(x).detach().to("cpu", torch.float32)
            if y.numel() != len(x) * width:
                raise ValueError(f"field returned shape {tuple(y.shape)} for {len(x)} points")
            out[s : s + len(x)] = y.reshape(len(x), width).numpy()
    return out


def sdf_volume(
    sdf_fn: Callable[[Tensor], Tensor], axes: list[np.ndarray], chunk: int = 65536
) -> np.ndarray:
    """The SDF at every grid point, float32 [n_x, n_y, n_z]; volume[i, j, k] = sdf(x_i, y_j, z_k).

    Grid points are built chunk by chunk, so memory is the volume plus one chunk.
    """
    shape = tuple(len(a) for a in axes)
    volume = np.empty(int(np.prod(shape)), dtype=np.float32)
    for s in range(0, volume.size, chunk):
        ijk = np.unravel_index(np.arange(s, min(s + chunk, volume.size)), shape)
        points = np.stack([a[i] for a, i in zip(axes, ijk)], axis=-1)
        volume[s : s + len(points)] = _evaluate(sdf_fn, points, 1, chunk)[:, 0]
    if not np.isfinite(volume).all():
        bad = int((~np.isfinite(volume)).sum())
        raise ValueError(f"sdf_fn returned {bad} non-finite values on the {shape} grid")
    return volume.reshape(shape)


def extract_mesh(
    sdf_fn: Callable[[Tensor], Tensor],
    bounds: np.ndarray,
    voxel_size: float,
    color_fn: Callable[[Tensor], Tensor] | None = None,
    chunk: int = 65536,
) -> trimesh.Trimesh:
    """The zero level set {x : sdf(x) = 0} inside ``bounds`` as a triangle mesh.

    The SDF is sampled on the grid of ``grid_axes`` (spacing h ≤ ``voxel_size``, corners
    included) and ``skimage.measure.marching_cubes`` places a vertex on each grid edge whose
    ends change sign, at the linear-interpolation zero x = x_a + h·s_a/(s_a − s_b); vertices are
    then shifted to world coordinates by bounds[0]. Faces are wound so that their normals point
    toward positive SDF (free space); degenerate faces are dropped.

    Args:
        sdf_fn: points float32 [M, 3] (CPU) -> signed distances [M]; called under no_grad.
        bounds: [2, 3] min and max corner, scene units.
        voxel_size: the largest allowed grid spacing, scene units.
        color_fn: vertices float32 [V, 3] -> RGB [V, 3] in [0, 1]; None gives ``GREY``.
        chunk: points per call of ``sdf_fn`` / ``color_fn``.

    Returns:
        A mesh with uint8 RGBA vertex colours; empty (with a warning) when the SDF has no zero
        crossing in the grid.

    Raises:
        ValueError: bad bounds or voxel size, a non-finite SDF or colour value.
    """
    from skimage.measure import marching_cubes

    axes, spacing = grid_axes(bounds, voxel_size)
    volume = sdf_volume(sdf_fn, axes, chunk)
    lo, hi = float(volume.min()), float(volume.max())
    if not lo < 0.0 < hi:
        log.warning(
            "no zero crossing of the SDF in the grid (range %.4g..%.4g): empty mesh", lo, hi
        )
        return trimesh.Trimesh(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3), dtype=np.int64))
    # gradient_direction="descent" winds faces toward increasing values: outward for an SDF.
    verts, faces, _, _ = marching_cubes(
        volume, level=0.0, spacing=tuple(spacing), gradient_direction="descent",
        allow_degenerate=False,
    )
    verts = verts.astype(np.float64) + np.array([a[0] for a in axes])
    return trimesh.Trimesh(
        vertices=verts,
        faces=faces.astype(np.int64),
        vertex_colors=vertex_colors(verts, color_fn, chunk),
        process=False,
    )


def vertex_colors(
    verts: np.ndarray, color_fn: Callable[[Tensor], Tensor] | None, chunk: int = 65536
) -> np.ndarray:
    """uint8 RGBA [V, 4]: round(255 · clip(color_fn(verts), 0, 1)) with alpha 255, or ``GREY``."""
    if color_fn is None:
        return np.tile(np.array(GREY, dtype=np.uint8), (len(verts), 1))
    rgb = _evaluate(color_fn, verts, 3, chunk)
    if not np.isfinite(rgb).all():
        raise ValueError(f"color_fn returned non-finite colours for {len(verts)} vertices")
    out = np.full((len(verts), 4), 255, dtype=np.uint8)
    out[:, :3] = np.round(np.clip(rgb, 0.0, 1.0) * 255.0).astype(np.uint8)
    return out


def write_mesh(mesh: trimesh.Trimesh, path: Path) -> None:
    """Writes ``mesh`` as binary PLY with its vertex colours, atomically (``ddnerf.io``)."""
    write_ply(path, mesh)


def sample_surface(mesh: trimesh.Trimesh, count: int, seed: int) -> np.ndarray:
    """``count`` points, float64 [count, 3], uniform by area on the faces (fixed by ``seed``).

    A face is chosen with probability area_f / Σ area, then a uniform point in it. An empty
    mesh gives [0, 3].
    """
    if count < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    if len(mesh.faces) == 0 or count == 0 or mesh.area <= 0:
        return np.zeros((0, 3), dtype=np.float64)
    points, _ = trimesh.sample.sample_surface(mesh, int(count), seed=seed)
    return np.asarray(points, dtype=np.float64)


def look_at(eye: npt.ArrayLike, target: npt.ArrayLike, up: npt.ArrayLike) -> np.ndarray:
    """World-to-camera rotation float64 [3, 3]: rows right r, up u, forward f.

    f = (target − eye)/|·|, r = f × up/|·|, u = r × f; camera coordinates are rows · (p − eye),
    so z is the depth along the viewing direction.
    """
    eye, target, up = (np.asarray(x, dtype=np.float64) for x in (eye, target, up))
    f = target - eye
    r = np.cross(f, up)
    if np.linalg.norm(f) == 0 or np.linalg.norm(r) == 0:
        raise ValueError(f"eye {eye.tolist()}, target and up {up.tolist()} give no camera frame")
    f, r = f / np.linalg.norm(f), r / np.linalg.norm(r)
    return np.stack([r, np.cross(r, f), f])


def _face_rgb(mesh: trimesh.Trimesh) -> np.ndarray:
    """Mean vertex colour of each face (or its face colour), float [F, 3] in [0, 1]."""
    visual = mesh.visual if mesh.visual.kind != "texture" else mesh.visual.to_color()
    if visual.kind == "face":
        return np.asarray(visual.face_colors[:, :3], dtype=np.float64) / 255.0
    colors = np.asarray(visual.vertex_colors[:, :3], dtype=np.float64) / 255.0
    return colors[np.asarray(mesh.faces)].mean(axis=1)


def render_mesh(
    mesh: trimesh.Trimesh,
    eye: npt.ArrayLike,
    target: npt.ArrayLike,
    up: npt.ArrayLike = (0.0, 0.0, 1.0),
    size: tuple[int, int] = (320, 240),
    fov_deg: float = 60.0,
    background: tuple[float, float, float] = (1.0, 1.0, 1.0),
) -> np.ndarray:
    """A perspective picture of ``mesh`` seen from ``eye`` looking at ``target``, uint8 [H, W, 3].

    With camera coordinates (x, y, z) from ``look_at`` and focal length
    f = (H/2) / tan(fov/2) (fov is vertical), a vertex lands at pixel coordinates
    (W/2 + f x/z, H/2 − f y/z). Each face is flat-shaded with a headlight:
    colour = mean vertex colour · (0.35 + 0.65 |n · l|), n the unit face normal and l the unit
    direction from the eye to the face centre. Faces are painted far to near (painter's
    algorithm by mean depth; no z-buffer, so intersecting faces may be drawn wrong); faces with
    a vertex behind the camera (z ≤ 1e-6) or wholly outside the picture are dropped.

    Args:
        size: (W, H) in pixels.
        background: RGB in [0, 1].
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import PolyCollection
    from matplotlib.figure import Figure

    width, height = (int(s) for s in size)
    rot = look_at(eye, target, up)
    tri = ((np.asarray(mesh.vertices, dtype=np.float64) - np.asarray(eye, float)) @ rot.T)[
        np.asarray(mesh.faces, dtype=np.int64)
    ].reshape(-1, 3, 3)  # [F, 3 corners, xyz]
    focal = 0.5 * height / math.tan(math.radians(fov_deg) / 2)
    z = tri[..., 2]
    front = (z > 1e-6).all(axis=1)
    safe_z = np.where(front[:, None], z, 1.0)
    xy = np.stack(
        [0.5 * width + focal * tri[..., 0] / safe_z, 0.5 * height - focal * tri[..., 1] / safe_z],
        axis=-1,
    )  # [F, 3, 2]
    on_screen = (
        (xy.max(1) >= 0).all(1) & (xy[..., 0].min(1) <= width) & (xy[..., 1].min(1) <= height)
    )
    keep = np.flatnonzero(front & on_screen)
    tri, xy = tri[keep], xy[keep]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    light = tri.mean(axis=1)
    cos = np.abs((normal * light).sum(-1)) / np.maximum(
        np.linalg.norm(normal, axis=-1) * np.linalg.norm(light, axis=-1), 1e-300
    )
    rgb = _face_rgb(mesh)[keep] * (0.35 + 0.65 * cos)[:, None] if len(keep) else np.zeros((0, 3))
    order = np.argsort(-z[keep].mean(axis=1), kind="stable")

    fig = Figure(figsize=(width / 100, height / 100), dpi=100, facecolor=tuple(background))
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_axis_off()
    ax.set_xlim(0, width)
    ax.set_ylim(height, 0)
    ax.add_collection(
        PolyCollection(
            xy[order], facecolors=np.clip(rgb[order], 0, 1), edgecolors="none", linewidths=0,
            antialiaseds=False,
        )
    )
    canvas.draw()
    image = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    if image.shape != (height, width, 3):
        raise RuntimeError(f"canvas gave a {image.shape} picture, expected {(height, width, 3)}")
    return image


def save_figure(panels: list[tuple[str, np.ndarray]], path: Path, columns: int) -> None:
    """A PNG grid of titled pictures (row-major, ``columns`` per row), written atomically.

    Args:
        panels: (title, uint8 [H, W, 3] picture) pairs, e.g. each agent's mesh and the ground truth.
        path: the PNG file; its folder is created.
        columns: pictures per row, ≥ 1.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not panels:
        raise ValueError("save_figure needs at least one panel")
    if columns < 1:
        raise ValueError(f"columns must be >= 1, got {columns}")
    columns = min(columns, len(panels))
    rows = math.ceil(len(panels) / columns)
    h, w = panels[0][1].shape[:2]
    cell_w = 3.2
    fig = Figure(figsize=(cell_w * columns, rows * (cell_w * h / w + 0.4)), dpi=100)
    FigureCanvasAgg(fig)
    for i, ax in enumerate(fig.subplots(rows, columns, squeeze=False).ravel()):
        ax.set_axis_off()
        if i < len(panels):
            ax.imshow(panels[i][1])
            ax.set_title(panels[i][0], fontsize=10)
    fig.tight_layout()
    write_figure(path, fig)
