"""Ray-cast RGB-D sequences of primitive scenes, written in NICE-SLAM's Replica layout.

# Shapes: F frames, H x W image, M = H W rays of one view.

The generated scenes (``room``, ``apartment``) share this writer, so both land on disk the same
way and are read back by ``replica.load_replica``::

    results/frame000000.jpg    colour, JPEG quality 95, in trajectory order
    results/depth000000.png    uint16 round(z-depth x scale), 0 = the ray hits nothing
    traj.txt                   per frame 16 numbers (%.9g): camera-to-world, OpenCV convention
    traj_true.txt              the same of the true poses, when traj.txt holds what the robots
                               believe (``config.Sensor``: drift, frame offsets)
    cam_params.json            Co-SLAM camera: w, h, fx, fy, cx − ½, cy − ½, scale
    mesh.ply                   ground truth: the primitives' meshes with vertex colours

A ``Camera`` is in ddnerf's convention (pixel centres at u + ½, so ``c_x = W/2`` is the image
centre); ``cam_params.json`` stores the file convention, ½ pixel less.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np
import trimesh

from ddnerf.data.readers.files import as_matrix, read_json
from ddnerf.data.realistic import believed_poses, sensed_depth
from ddnerf.data.scenes.primitives import Primitive, primitive_mesh, ray_cast
from ddnerf.data.scenes.procedural import AMBIENT, LIGHT
from ddnerf.data.views import DatasetError


class Camera(NamedTuple):
    """Pinhole camera of a generated sequence: size in pixels, focal lengths and principal
    point (ddnerf convention, pixel centres at u + ½) in pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float


def render_view(prims: list[Primitive], c2w: np.ndarray, camera: Camera) -> tuple[np.ndarray, ...]:
    """Ray-cast one view: (rgb float64 [H, W, 3] in [0, 1], z-depth float64 [H, W], 0 = miss).

    ``d = R [(u + ½ − c_x)/f_x, −(v + ½ − c_y)/f_y, −1]`` (``rays.camera_rays``), so the nearest
    hit ``t* = min_p t_p`` is the z-depth; missed pixels are black.
    """
    u = (np.arange(camera.width) + 0.5 - camera.cx) / camera.fx
    v = (np.arange(camera.height) + 0.5 - camera.cy) / camera.fy
    uu, vv = np.meshgrid(u, v, indexing="xy")
    d = np.stack([uu, -vv, -np.ones_like(uu)], -1).reshape(-1, 3) @ c2w[:3, :3].T
    o = np.broadcast_to(c2w[:3, 3], d.shape)
    rgb, t = ray_cast(prims, o, d, LIGHT, AMBIENT, background=0.0)
    depth = np.where(np.isfinite(t), t, 0.0)
    return rgb.reshape(camera.height, camera.width, 3), depth.reshape(camera.height, camera.width)


def _imwrite(path: Path, image: np.ndarray, flags: list[int]) -> None:
    if not cv2.imwrite(str(path), np.ascontiguousarray(image), flags):
        raise OSError(f"{path}: could not be written")


def write_frames(
    folder: Path,
    prims: list[Primitive],
    poses: np.ndarray,
    camera: Camera,
    depth_scale: float,
    what: str,
    sensor: dict | None = None,
    frames: int | None = None,
) -> None:
    """Render every true Blender pose [T F, 4, 4] into ``folder/results`` and write ``traj.txt``.

    With ``sensor`` (``Sensor.sensor_settings``; None or {}: exact) the depth is what that sensor
    returns (``realistic.sensed_depth``) and ``traj.txt`` the poses the robots believe, each
    trajectory of ``frames`` frames on its own (``realistic.believed_poses``), beside the true
    ones in ``traj_true.txt`` when they differ.

    Raises:
        ValueError: a depth beyond ``65535 / depth_scale`` metres (naming ``what``).
    """
    (folder / "results").mkdir()
    sensor = sensor or {}
    for i, c2w in enumerate(poses):
        rgb, depth = render_view(prims, c2w, camera)
        depth = sensed_depth(depth, sensor, i)
        bgr = np.round(255.0 * np.clip(rgb, 0.0, 1.0)).astype(np.uint8)[..., ::-1]
        units = np.round(depth * depth_scale)
        if units.max() > np.iinfo(np.uint16).max:
            raise ValueError(f"{what}: depth {depth.max():.2f} m does not fit a uint16 PNG")
        _imwrite(folder / "results" / f"frame{i:06d}.jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])
        _imwrite(folder / "results" / f"depth{i:06d}.png", units.astype(np.uint16), [])
    given = believed_poses(poses, sensor, frames or len(poses))
    write_trajectory(folder / "traj.txt", given)
    if not np.array_equal(given, poses):
        write_trajectory(folder / "traj_true.txt", poses)


def write_trajectory(path: Path, poses: np.ndarray) -> None:
    """Blender poses [N, 4, 4] as a Replica ``traj.txt``: per pose one line of the 16 numbers
    (%.9g) of its OpenCV camera-to-world."""
    lines = []
    for c2w in poses:
        opencv = np.array(c2w, dtype=np.float64)
        opencv[:3, 1:3] *= -1.0  # Blender (y up, z backwards) -> OpenCV (y down, z forward)
        lines.append(" ".join(f"{x:.9g}" for x in opencv.reshape(-1)))
    path.write_text("\n".join(lines) + "\n")


def write_camera_and_mesh(
    folder: Path, prims: list[Primitive], camera: Camera, depth_scale: float
) -> None:
    """``cam_params.json`` (file convention: principal point ½ pixel less) and ``mesh.ply``."""
    params = {"w": camera.width, "h": camera.height, "fx": camera.fx, "fy": camera.fy}
    params.update(cx=camera.cx - 0.5, cy=camera.cy - 0.5, scale=depth_scale)
    (folder / "cam_params.json").write_text(json.dumps({"camera": params}, indent=1))
    trimesh.util.concatenate([primitive_mesh(p) for p in prims]).export(folder / "mesh.ply")


def is_generated(root: Path, params: dict, kind: str, version: int) -> bool:
    """Whether ``root`` holds a complete scene of ``kind`` generated with exactly ``params``
    (``scene.json`` is written last, so its presence means the rest is there)."""
    try:
        scene = json.loads((root / "scene.json").read_text())
    except (OSError, ValueError):
        return False
    if not isinstance(scene, dict):
        return False
    ours = scene.get("kind") == kind and scene.get("format_version") == version
    return ours and scene.get("params") == params


def read_scene(root: str | Path, kind: str, version: int, keys: tuple[str, ...]) -> dict:
    """The parsed ``scene.json`` of a generated scene, with its bounds and trajectories checked.

    ``bounds`` must be [[x, y, z]_min, [x, y, z]_max] and ``trajectories`` a non-empty list of
    [first, end) frame ranges.

    Raises:
        DatasetError: the file is missing, not JSON, not ``kind`` of this format version, misses
            one of ``keys``, or its bounds or trajectories are malformed.
    """
    path = Path(root) / "scene.json"
    scene = read_json(path, f"{kind} scene")
    if scene.get("kind") != kind or scene.get("format_version") != version:
        raise DatasetError(f"{path}: not a {kind} scene of format version {version}")
    for key in keys:
        if key not in scene:
            raise DatasetError(f"{path}: missing key '{key}'")
    bounds = as_matrix(scene["bounds"], (2, 3), path, "'bounds'")
    if not (bounds[0] < bounds[1]).all():
        raise DatasetError(f"{path}: 'bounds' minimum must be below its maximum on every axis")
    ranges = scene["trajectories"]
    ok = isinstance(ranges, list) and all(
        isinstance(r, list) and len(r) == 2 and all(type(i) is int for i in r) and 0 <= r[0] < r[1]
        for r in ranges
    )
    if not ok or not ranges:
        raise DatasetError(f"{path}: 'trajectories' must be a list of [first, end) frame ranges")
    return scene
