"""Procedural room: three zones behind partition walls, exact RGB-D, one trajectory per agent.

# Shapes: F frames per trajectory, T trajectories, H x W image, M = H W rays of one view.

World: metres, z up, Blender-convention cameras. An open-top room, interior x ∈ [−3, 3],
y ∈ [−2, 2], z ∈ [0, 2.4]: a floor slab (top at z = 0), four 0.1 m walls just outside the
interior, and partition walls at x = ±1 (0.1 m thick, y from −2 to 0.6, leaving a doorway at
y ∈ [0.6, 2]) that cut it into the zones left, middle and right. Floor and long walls are one
box per zone, every zone with its own colours and pattern, and each zone holds 2–3 pieces of
furniture drawn from the seed (a table; a shelf or cabinet against a wall; maybe a stool or a
ball on the table), none touching another, a wall or a camera's 0.3 m neighbourhood.

Trajectory a explores zone a: F frames on a circle of radius 0.5 m around the zone's centre at
height 1.4 ± 0.1 m, each looking across the circle's centre (so the yaw sweeps 360°), pitched
down 25°. Horizontal field of view 90°: ``f_x = f_y = ½ W / tan 45° = ½ W``, H = ⌊0.75 W + ½⌋,
principal point at the image centre. Through the partitions, most of a zone is seen by its own
trajectory only (e.g. the part of the left end wall with y < 0.6 by trajectory 0 alone).

Frames are ray-cast exactly (``primitives``, rays as in ``rays.camera_rays`` so the nearest t is
the z-depth) with the view-independent Lambert shading of ``procedural``; pixels that see the
open top are black with depth 0. Written in the NICE-SLAM Replica layout of ``replica``::

    results/frame000000.jpg    colour, JPEG quality 95 (trajectory 0's frames, then 1's, ...)
    results/depth000000.png    uint16 round(z-depth x 6553.5)
    traj.txt                   per frame 16 numbers (%.9g): camera-to-world, OpenCV convention
    cam_params.json            Co-SLAM camera: w, h, fx, fy, cx = W/2 − ½, cy = H/2 − ½, scale
    mesh.ply                   ground truth: the primitives' meshes with vertex colours
    scene.json                 params, light, primitives, bounds, zones, trajectories (last)
"""

from __future__ import annotations

import colorsys
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from ddnerf.data.config import RGBD, DatasetConfig, HoldOut, NearFar, Sensor, check_int
from ddnerf.data.readers.replica import load_replica
from ddnerf.data.scenes.generated import publish_generated, scene_root
from ddnerf.data.scenes.primitives import PATTERNS, Primitive
from ddnerf.data.scenes.procedural import AMBIENT, LIGHT
from ddnerf.data.scenes.sequence import (
    Camera,
    is_generated,
    read_scene,
    render_view,
    write_camera_and_mesh,
    write_frames,
)
from ddnerf.data.views import Views

FORMAT_VERSION = 1
WALL_HEIGHT, THICK, DOOR_Y = 2.4, 0.1, 0.6
ZONES = (("left", -3.0, -1.05), ("middle", -0.95, 0.95), ("right", 1.05, 3.0))
"""Zone name and interior x range (y ∈ [−2, 2] for all)."""
SEGMENTS_X = (-3.1, -1.0, 1.0, 3.1)
"""x boundaries of each zone's floor and long-wall boxes (partition centre planes)."""
BOUNDS = ((-3.1, -2.1, -0.1), (3.1, 2.1, 2.5))
"""Interior (floor top, walls' inner faces, wall tops) padded by 0.1 m."""
LOOP_RADIUS, HEIGHT, BOB, PITCH_DEG = 0.5, 1.4, 0.1, 25.0
CLEARANCE = 0.3
DEPTH_SCALE = 6553.5
"""PNG depth units per metre (Replica's); 65535 units = 10 m, beyond the room's 7.6 m diagonal."""


def corner_box(lo: tuple, hi: tuple, colors: tuple, pattern: str, frequency: float) -> Primitive:
    """Axis-aligned box from its corners."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    return Primitive(
        "box", _r((lo + hi) / 2), _r((hi - lo) / 2), colors, pattern, round(frequency, 6)
    )


def _r(values: object) -> tuple[float, ...]:
    """Rounded to 6 decimals, so that scene.json round-trips exactly."""
    return tuple(round(float(v), 6) for v in values)


def two_tone(hue: float, sat: tuple[float, float], val: tuple[float, float]) -> tuple:
    """A light and a dark albedo of one hue, for a pattern to alternate between."""
    light = colorsys.hsv_to_rgb(hue % 1.0, sat[0], val[0])
    dark = colorsys.hsv_to_rgb((hue + 0.04) % 1.0, sat[1], val[1])
    return _r(light), _r(dark)


def zone_shell(zone: int, hue: float, rng: np.random.Generator) -> list[Primitive]:
    """Zone ``zone``'s floor, long-wall, end-wall and partition-face boxes in its own colours."""
    xa, xb = SEGMENTS_X[zone], SEGMENTS_X[zone + 1]
    wall = two_tone(hue, (0.35, 0.55), (0.9, 0.6))
    pattern, freq = str(rng.choice(["checker", "stripes"])), float(rng.uniform(2.5, 4.0))
    boxes = [((xa, 2.0, 0.0), (xb, 2.1, WALL_HEIGHT)), ((xa, -2.1, 0.0), (xb, -2.0, WALL_HEIGHT))]
    if zone == 0:
        boxes.append(((-3.1, -2.0, 0.0), (-3.0, 2.0, WALL_HEIGHT)))
    if zone == 2:
        boxes.append(((3.0, -2.0, 0.0), (3.1, 2.0, WALL_HEIGHT)))
    for x in (xa, xb):  # this zone's half of each partition it borders
        if abs(x) == 1.0:
            near_x = x + (THICK / 2 if x == xa else -THICK / 2)
            boxes.append(((min(x, near_x), -2.0, 0.0), (max(x, near_x), DOOR_Y, WALL_HEIGHT)))
    prims = [corner_box(lo, hi, wall, pattern, freq) for lo, hi in boxes]
    floor = two_tone(hue + 0.5, (0.25, 0.45), (0.8, 0.45))
    tiles = float(rng.uniform(1.5, 2.5))
    prims.append(corner_box((xa, -2.1, -THICK), (xb, 2.1, 0.0), floor, "checker", tiles))
    return prims


FURNITURE_HALF = {
    "table": ((0.3, 0.45), (0.22, 0.32), (0.375, 0.375)),
    "cabinet": ((0.2, 0.3), (0.18, 0.25), (0.4, 0.45)),
    "shelf": ((0.3, 0.45), (0.12, 0.18), (0.8, 0.95)),
}
"""Half-extent ranges (x, y, z) of the box furniture, metres."""


def _footprint_ok(
    lo: np.ndarray, hi: np.ndarray, top: float, centre: np.ndarray, placed: list
) -> bool:
    """No other footprint within 0.1 m, and ≥ 0.3 m (+ 5 cm) from every camera of the zone:
    the camera circle lies at horizontal distance ≥ dist(centre, footprint) − 0.5 and height
    ≥ 1.3 from it."""
    if any((lo < q_hi + 0.1).all() and (q_lo < hi + 0.1).all() for q_lo, q_hi in placed):
        return False
    horizontal = np.linalg.norm(np.maximum(np.maximum(lo - centre, centre - hi), 0.0))
    low_enough = top <= HEIGHT - BOB - CLEARANCE - 0.05
    return low_enough or horizontal >= LOOP_RADIUS + CLEARANCE + 0.05


def _place(rng: np.random.Generator, kind: str, zone: int, placed: list) -> tuple:
    """Seeded position of one piece of furniture in the zone: (center, half extents)."""
    _, x0, x1 = ZONES[zone]
    centre = np.array([(x0 + x1) / 2, 0.0])
    for _ in range(500):
        if kind == "stool":
            r, hz = rng.uniform(0.15, 0.22), rng.uniform(0.2, 0.3)
            half = np.array([r, r, hz])
        else:
            half = np.array([rng.uniform(*span) for span in FURNITURE_HALF[kind]])
            if kind != "shelf" and rng.uniform() < 0.5:
                half[:2] = half[1::-1]
        x = rng.uniform(x0 + 0.05 + half[0], x1 - 0.05 - half[0])
        if kind in ("shelf", "cabinet"):  # against the front or back wall
            y = rng.choice([-1.0, 1.0]) * (2.0 - 0.02 - half[1])
        else:
            y = rng.uniform(-1.95 + half[1], 1.95 - half[1])
        lo, hi = np.array([x, y]) - half[:2], np.array([x, y]) + half[:2]
        if _footprint_ok(lo, hi, 2 * half[2], centre, placed):
            placed.append((lo, hi))
            return np.array([x, y, half[2]]), half
    raise RuntimeError(f"room: could not place a {kind} in zone {ZONES[zone][0]}")


def furniture_look(rng: np.random.Generator, hue: float) -> tuple:
    """Colours, pattern and frequency of one piece of furniture, as in ``procedural``."""
    pattern = str(rng.choice(PATTERNS))
    freq = 2.0 * int(rng.integers(2, 5)) if pattern == "sectors" else float(rng.uniform(4, 8))
    return two_tone(hue, (0.7, 0.55), (0.92, 0.45)), pattern, freq


def zone_furniture(zone: int, hue: float, rng: np.random.Generator) -> list[Primitive]:
    """2–3 pieces: a table, a shelf or cabinet, and with probability ½ a stool or a ball."""
    kinds = ["table", str(rng.choice(["shelf", "cabinet"]))]
    if rng.uniform() < 0.5:
        kinds.append(str(rng.choice(["stool", "ball"])))
    placed: list = []
    prims = []
    for kind in kinds:
        colors, pattern, freq = furniture_look(rng, hue + rng.uniform(0.2, 0.8))
        if kind == "ball":  # resting on the table, top ≤ 0.95 m: clear of the cameras
            table = prims[0]
            r = float(rng.uniform(0.08, 0.1))
            center = (table.center[0], table.center[1], 2 * table.size[2] + r)
            ball = Primitive("sphere", _r(center), (round(r, 6),), colors, pattern, round(freq, 6))
            prims.append(ball)
            continue
        center, half = _place(rng, kind, zone, placed)
        kw = {"colors": colors, "pattern": pattern, "frequency": round(freq, 6)}
        if kind == "stool":
            prims.append(Primitive("cylinder", _r(center), _r(half[1:]), **kw))
        else:
            prims.append(Primitive("box", _r(center), _r(half), **kw))
    return prims


def sample_room(seed: int) -> list[Primitive]:
    """Every primitive of room ``seed``: per zone its shell, then its furniture."""
    rng = np.random.default_rng([seed, 1])
    hue0 = float(rng.uniform())
    prims = []
    for zone in range(len(ZONES)):
        hue = hue0 + zone / len(ZONES)
        prims += zone_shell(zone, hue, rng) + zone_furniture(zone, hue, rng)
    return prims


def camera_pose(eye: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """Blender camera-to-world [4, 4] at ``eye`` looking along ``forward``, image x horizontal.

    ``x = f × e_z / |f × e_z|``, ``y = x × f``, ``z = −f`` (so x × y = z, det 1).
    """
    f = forward / np.linalg.norm(forward)
    right = np.cross(f, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = right, np.cross(right, f), -f, eye
    return c2w


def trajectory_poses(zone: int, frames: int, phase: float) -> np.ndarray:
    """F Blender poses float64 [F, 4, 4] circling zone ``zone`` (module doc).

    ``θ_k = phase + 2πk/F``; eye ``(x_c + r cos θ, r sin θ, 1.4 + 0.1 sin 2θ)``, looking along
    ``(−cos θ cos p, −sin θ cos p, −sin p)`` with r = 0.5 m and pitch p = 25°. Values are rounded
    to float32, which is what the reader returns from ``traj.txt``.
    """
    _, x0, x1 = ZONES[zone]
    theta = phase + 2.0 * math.pi * np.arange(frames) / frames
    eye = np.stack(
        [(x0 + x1) / 2 + LOOP_RADIUS * np.cos(theta), LOOP_RADIUS * np.sin(theta),
         HEIGHT + BOB * np.sin(2.0 * theta)], -1
    )
    p = math.radians(PITCH_DEG)
    look = np.stack([-np.cos(theta) * math.cos(p), -np.sin(theta) * math.cos(p)], -1)
    look = np.concatenate([look, np.full((frames, 1), -math.sin(p))], -1)
    poses = np.stack([camera_pose(e, f) for e, f in zip(eye, look)])
    return poses.astype(np.float32).astype(np.float64)


def room_poses(seed: int, frames: int, trajectories: int) -> np.ndarray:
    """Trajectory 0's F poses, then 1's, ...: float64 [T F, 4, 4]; phases drawn from the seed."""
    phases = np.random.default_rng([seed, 2]).uniform(0.0, 2.0 * math.pi, len(ZONES))
    return np.concatenate([trajectory_poses(a, frames, phases[a]) for a in range(trajectories)])


def image_size(width: int) -> tuple[int, int]:
    """(H, W) = (⌊0.75 W + ½⌋, W)."""
    return int(math.floor(0.75 * width + 0.5)), int(width)


def room_camera(width: int) -> Camera:
    """Horizontal field of view 90°: ``f_x = f_y = ½ W``, principal point at the image centre."""
    height, width = image_size(width)
    return Camera(width, height, 0.5 * width, 0.5 * width, 0.5 * width, 0.5 * height)


def render_frame(prims: list[Primitive], c2w: np.ndarray, width: int) -> tuple[np.ndarray, ...]:
    """Ray-cast one view (``sequence.render_view`` with ``room_camera(width)``): rgb float64
    [H, W, 3] in [0, 1] and z-depth float64 [H, W], 0 = miss."""
    return render_view(prims, c2w, room_camera(width))


def _write_room(folder: Path, params: dict) -> None:
    """Write every file of the room into ``folder``; ``scene.json`` last."""
    prims = sample_room(params["seed"])
    frames, count = params["frames"], params["trajectories"]
    camera = room_camera(params["width"])
    poses = room_poses(params["seed"], frames, count)
    write_frames(folder, prims, poses, camera, DEPTH_SCALE, "room", params.get("sensor"), frames)
    write_camera_and_mesh(folder, prims, camera, DEPTH_SCALE)
    scene = {
        "format_version": FORMAT_VERSION,
        "kind": "room",
        "params": params,
        "light": LIGHT,
        "ambient": AMBIENT,
        "bounds": BOUNDS,
        "zones": [{"name": n, "min": [x0, -2.0], "max": [x1, 2.0]} for n, x0, x1 in ZONES],
        "trajectories": [[a * frames, (a + 1) * frames] for a in range(count)],
        "primitives": [asdict(p) for p in prims],
    }
    (folder / "scene.json").write_text(json.dumps(scene, indent=1))


@dataclass
class RoomConfig(DatasetConfig, NearFar, HoldOut, RGBD, Sensor):
    """The built-in three-zone room (``dataset=room``), generated from a seed in the Replica
    layout, with one trajectory per zone and its own ground-truth mesh (``gt_mesh`` null); the
    sensor settings (``Sensor``) make its depth and poses a real robot's.

    Attributes:
        resolution: image width W (>= 16; H = ⌊0.75 W + ½⌋).
        frames: frames per trajectory (>= 2); 40 at 80x60 generates in seconds. A ``frames``
            divisible by ``hold_every`` leaves every trajectory the same number of training
            views, so a "contiguous" partition gives each agent exactly its trajectory.
        trajectories: number of trajectories, 1..3, trajectory a exploring zone a (left,
            middle, right); one per agent with the "contiguous" partition.
        scene_seed: seed of the room's furniture, colours and trajectory phases.
    """

    NEEDS_ROOT: ClassVar[bool] = False

    name: str = "room"
    resolution: int = 80
    frames: int = 40
    trajectories: int = 3
    scene_seed: int = 0

    def check(self) -> None:
        check_int("resolution", self.resolution, 16)
        check_int("frames", self.frames, 2)
        check_int("trajectories", self.trajectories, 1)
        if self.trajectories > len(ZONES):
            raise ValueError(
                f"dataset.trajectories={self.trajectories!r} must be 1, 2 or 3 (one per room zone)"
            )


def room_params(cfg: RoomConfig) -> dict:
    """The JSON-ready parameters that fully determine a room (its folder's hash, its
    ``scene.json``); "sensor" only when a sensor error is on, so exact rooms keep their names."""
    params = {
        "seed": int(cfg.scene_seed),
        "width": int(cfg.resolution),
        "frames": int(cfg.frames),
        "trajectories": int(cfg.trajectories),
    }
    sensor = cfg.sensor_settings()
    return params | {"sensor": sensor} if sensor else params


def read_room_scene(root: str | Path) -> dict:
    """The parsed ``scene.json`` of a generated room (keys in ``_write_room``; ``bounds`` is
    [[x, y, z]_min, [x, y, z]_max] in metres, ``trajectories`` the [first, end) frame ranges).

    Raises:
        DatasetError: the file is missing, not JSON, not a room of this format version, or its
            bounds or trajectories are malformed.
    """
    return read_scene(root, "room", FORMAT_VERSION, SCENE_KEYS)


SCENE_KEYS = ("params", "bounds", "zones", "trajectories", "primitives")


def _is_room(root: Path, params: dict) -> bool:
    """Whether ``root`` holds a complete room generated with exactly ``params``."""
    return is_generated(root, params, "room", FORMAT_VERSION)


def generate_room(root: str | Path, cfg: RoomConfig) -> Path:
    """Generate the room ``cfg`` describes into ``root`` (NICE-SLAM Replica layout) and return
    ``root``.

    Written into a temporary sibling ``root.name + ".tmp-*"`` and renamed to ``root`` only when
    complete; a ``root`` that already holds this room is reused as is (several processes may
    call this at once).

    Raises:
        DatasetError: ``root`` exists, is not empty and is not this room.
    """
    return publish_generated(Path(root), room_params(cfg), _is_room, _write_room, "a room")


def room_root(cfg: RoomConfig, cache_dir: Path) -> Path:
    """Folder of the generated room: ``cfg.root`` or ``cache_dir/room_s<seed>_<hash>`` (the hash
    covers every room parameter, ``room_params``)."""
    return scene_root(cfg.root, cache_dir, "room", cfg.scene_seed, room_params(cfg))


def generate(cfg: RoomConfig, cache_dir: Path) -> Path:
    """Generate (or reuse) the room and return its folder."""
    return generate_room(room_root(cfg, cache_dir), cfg)


def read(cfg: RoomConfig, cache_dir: Path) -> tuple[Views, Views]:
    """(train, test) of the generated room, generated first if need be."""
    # the room's PNGs are written with its own scale, so a depth scale does not apply
    return load_replica(
        generate(cfg, cache_dir), cfg.downscale, cfg.hold_every, cfg.near, cfg.far,
        frame_store=cfg.frame_store,
    )
