"""Where NICE-SLAM's Replica and Apartment layouts keep their files: the layout of a folder, its
(colour, depth) file pairs, its trajectory file and its camera (``replica``'s module doc).
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from ddnerf.data.readers.files import read_json, read_number, require_file
from ddnerf.data.views import DatasetError

CAMERA_KEYS = ("w", "h", "fx", "fy", "cx", "cy")


class Layout(NamedTuple):
    """Where one layout keeps its files, and its camera when there is no ``cam_params.json``."""

    name: str
    colour: str
    depth: str
    colour_prefix: str
    depth_prefix: str
    trajectory: str
    camera: dict


REPLICA = Layout(
    "NICE-SLAM Replica", "results/frame*.jpg", "results/depth*.png", "frame", "depth",
    "traj.txt", {"w": 1200, "h": 680, "fx": 600.0, "fy": 600.0, "cx": 599.5, "cy": 339.5,
                 "scale": 6553.5},
)
APARTMENT = Layout(
    # camera from NICE-SLAM's configs/Apartment/apartment.yaml (Azure Kinect, depth in mm)
    "NICE-SLAM Apartment", "color/*.jpg", "depth/*.png", "", "", "scene/trajectory.log",
    {"w": 1280, "h": 720, "fx": 607.4694213867188, "fy": 607.4534912109375,
     "cx": 636.9967041015625, "cy": 369.2689514160156, "scale": 1000.0},
)


def detect_layout(root: Path) -> Layout:
    """Replica when ``results/`` or ``traj.txt`` exists, Apartment for ``color/`` or ``scene/``.

    Raises:
        DatasetError: neither layout is there.
    """
    if (root / "results").is_dir() or (root / "traj.txt").is_file():
        return REPLICA
    if (root / "color").is_dir() or (root / "scene" / "trajectory.log").is_file():
        return APARTMENT
    raise DatasetError(
        f"{root}: found neither results/frame*.jpg, results/depth*.png and traj.txt (NICE-SLAM "
        "Replica) nor color/*.jpg, depth/*.png and scene/trajectory.log (NICE-SLAM Apartment)"
    )


def pair_files(root: Path, layout: Layout) -> list[tuple[Path, Path]]:
    """(colour, depth) paths of every frame, sorted by name; each file must have its partner.

    Raises:
        DatasetError: no colour image, or a colour image without its depth image or the reverse.
    """
    colours, depths = sorted(root.glob(layout.colour)), sorted(root.glob(layout.depth))
    if not colours:
        raise DatasetError(f"{root / layout.colour}: no colour images ({layout.name} layout)")
    key_c = {p.stem[len(layout.colour_prefix) :]: p for p in colours}
    key_d = {p.stem[len(layout.depth_prefix) :]: p for p in depths}
    counts = f"{len(colours)} colour images, {len(depths)} depth files"
    for keys, others, what, prefix, pattern in (
        (key_c, key_d, "depth file", layout.depth_prefix, layout.depth),
        (key_d, key_c, "colour image", layout.colour_prefix, layout.colour),
    ):
        unpaired = sorted(keys.keys() - others.keys())
        if unpaired:
            key = unpaired[0]
            missing = root / Path(pattern).parent / f"{prefix}{key}{Path(pattern).suffix}"
            raise DatasetError(f"{missing}: {what} does not exist (for {keys[key].name}; {counts})")
    return [(key_c[k], key_d[k]) for k in key_c]


def _numbers(path: Path, lineno: int, text: str, count: int) -> np.ndarray:
    """The ``count`` numbers on one line of a trajectory file, float64."""
    tokens = text.split()
    if len(tokens) != count:
        raise DatasetError(f"{path}: line {lineno} has {len(tokens)} numbers, expected {count}")
    values = []
    for token in tokens:
        try:
            values.append(float(token))
        except ValueError:
            raise DatasetError(f"{path}: line {lineno}: {token[:40]!r} is not a number") from None
    return np.array(values)


def _lines(path: Path) -> list[tuple[int, str]]:
    """(1-based line number, text) of the non-empty lines of a text file."""
    require_file(path, "trajectory")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise DatasetError(f"{path}: trajectory file could not be read ({err})") from err
    return [(i + 1, line) for i, line in enumerate(text.splitlines()) if line.strip()]


def read_trajectory(path: Path, layout: Layout) -> list[tuple[np.ndarray, str]]:
    """(OpenCV camera-to-world float64 [4, 4], "line 3") of every pose in the trajectory file.

    Raises:
        DatasetError: naming the file and line, for a line that is not a row of numbers, and for
            a trajectory.log whose non-empty lines are not blocks of 1 + 4.
    """
    lines = _lines(path)
    if layout is REPLICA:
        return [(_numbers(path, n, t, 16).reshape(4, 4), f"line {n}") for n, t in lines]
    if len(lines) % 5:
        raise DatasetError(
            f"{path}: {len(lines)} non-empty lines are not a multiple of 5 (per frame a header "
            "'id id fitness' and 4 lines of 4 numbers)"
        )
    poses = []
    for start in range(0, len(lines), 5):
        _numbers(path, *lines[start], 3)
        rows = [_numbers(path, n, t, 4) for n, t in lines[start + 1 : start + 5]]
        poses.append((np.stack(rows), f"lines {lines[start][0]}-{lines[start + 4][0]}"))
    return poses


TRUE_TRAJECTORY = "traj_true.txt"
"""Beside a Replica ``traj.txt`` that holds what the robots believe: the true poses, same format
(written by the generated scenes' sensor settings, ``config.Sensor``)."""


def read_true_trajectory(root: Path, layout: Layout, count: int) -> list[np.ndarray] | None:
    """OpenCV camera-to-world float64 [4, 4] of each of the ``count`` frames from
    ``traj_true.txt``, or None when the folder has none (the given poses are the true ones).

    Raises:
        DatasetError: naming the file (and line), as ``read_trajectory``, or when it holds
            another number of poses than ``count``.
    """
    path = root / TRUE_TRAJECTORY
    if layout is not REPLICA or not path.is_file():
        return None
    poses = read_trajectory(path, layout)
    if len(poses) != count:
        raise DatasetError(f"{path}: {len(poses)} poses for {count} frames (traj.txt)")
    return [c2w for c2w, _ in poses]


def read_camera(root: Path, layout: Layout) -> tuple[dict, str]:
    """Camera (w, h, fx, fy, cx, cy, scale) from ``cam_params.json`` in root or its parent,
    else the layout's default; and where it came from, for messages.

    Raises:
        DatasetError: the file is not Co-SLAM's format, or has a non-positive size, focal length
            or scale.
    """
    for folder in (root, root.parent):
        path = folder / "cam_params.json"
        if path.is_file():
            return _parse_camera(path, layout.camera["scale"]), str(path)
    return dict(layout.camera), f"the {layout.name} default camera"


def _parse_camera(path: Path, default_scale: float) -> dict:
    camera = read_json(path, "camera parameters").get("camera")
    if not isinstance(camera, dict):
        raise DatasetError(f"{path}: missing object 'camera' (Co-SLAM's cam_params.json format)")
    for key in CAMERA_KEYS:
        if key not in camera:
            raise DatasetError(f"{path}: 'camera' is missing key '{key}'")
    out = {k: read_number(camera[k], f"{path}: 'camera.{k}'") for k in CAMERA_KEYS}
    out["scale"] = read_number(camera.get("scale", default_scale), f"{path}: 'camera.scale'")
    for key in ("w", "h"):
        if out[key] != int(out[key]) or out[key] < 1:
            raise DatasetError(f"{path}: 'camera.{key}' must be an integer >= 1, got {out[key]}")
        out[key] = int(out[key])
    for key in ("fx", "fy", "scale"):
        if out[key] <= 0.0:
            raise DatasetError(f"{path}: 'camera.{key}' must be > 0, got {out[key]}")
    return out
