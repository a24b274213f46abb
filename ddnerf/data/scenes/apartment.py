"""Procedural apartments: seeded floor plans, furniture, exploring robots, exact RGB-D.

# Shapes: F frames per trajectory, T trajectories (one per zone), H x W image.

World: metres, z up, Blender-convention cameras, the plan in [0, X] x [0, Y] (``floorplan``:
rect, L or U outline up to 15 x 8 m, 2–6 rooms, maybe a corridor, doorways, T zones). Every
room has its own floor slab (top at z = 0) and its own 6 cm wall strips along its edges, 2.5 m
high, cut at its doorways (lintels from 2.05 m up), all in the room's colours and patterns
(stripes or checker walls, a checker floor); the top is open. Rooms other than the corridor
hold furniture from the seed (``furniture``): shelves and cabinets against walls, a square or
round table maybe with a ball on it, and maybe a column, a stool or a ball on the floor, none
in front of a doorway, and tall pieces leaving room for the cameras to pass.

Trajectory t explores zone t (``explore``): a coverage path through the zone's free space at
``clearance`` from every surface, F frames at equal arc length, looking around as it goes.
Frames are ray-cast exactly and written in the NICE-SLAM Replica layout (``sequence``) with
depth in millimetres (``DEPTH_SCALE`` = 1000, as NICE-SLAM's Apartment: 65 m fit a PNG), plus
``scene.json``: params, light, plan (rooms, corridor, doorways, zones), bounds, trajectories
([first, end) frame ranges), primitives.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import ClassVar, NamedTuple

import numpy as np

from ddnerf.data.config import RGBD, DatasetConfig, HoldOut, NearFar, Sensor, check_int
from ddnerf.data.readers.replica import load_replica
from ddnerf.data.scenes import explore
from ddnerf.data.scenes.floorplan import DOOR_JAMB, HALF_WALL, Plan, make_plan
from ddnerf.data.scenes.furniture import WALL_HEIGHT, room_furniture, room_shell
from ddnerf.data.scenes.generated import publish_generated, scene_root
from ddnerf.data.scenes.primitives import Primitive
from ddnerf.data.scenes.procedural import AMBIENT, LIGHT
from ddnerf.data.scenes.room import camera_pose
from ddnerf.data.scenes.sequence import (
    Camera,
    is_generated,
    read_scene,
    write_camera_and_mesh,
    write_frames,
)
from ddnerf.data.views import Views

FORMAT_VERSION = 1
DEPTH_SCALE = 1000.0
"""PNG depth units per metre (millimetres): the apartment's 17 m diagonal fits a uint16."""
MAX_SIZE = (15.0, 8.0)
OUTLINES = ("rect", "L", "U")
BOB = 0.15
"""Amplitude of the cameras' height oscillation, metres."""
SCENE_KEYS = ("params", "plan", "bounds", "zones", "trajectories", "primitives")


@dataclass
class ApartmentConfig(DatasetConfig, NearFar, HoldOut, RGBD, Sensor):
    """A generated apartment (``dataset=apartment``): everything that determines it (same
    settings, same bytes), a seeded floor plan of 2-6 rooms with corridors, doorways and
    furniture, one exploring robot per zone, exact RGB-D and a ground-truth mesh (``gt_mesh``
    null), in the Replica layout; the sensor settings (``Sensor``) make its depth and poses a
    real robot's.

    Attributes:
        scene_seed: seed of the plan, furniture, colours and trajectories.
        rooms: number of rooms, 2..6 (a corridor counts as one); null draws it from the seed
            in max(2, trajectories)..6.
        outline: "rect", "L", "U" (needs 3 rooms or more) or "any" (drawn from the seed).
        size_x: extent of the outline along x, metres (3..15); null draws 2.0–2.6 m per room
            plus 1.5–3 m, within 6..15.
        size_y: extent along y, metres (3..8); null draws 5..8.
        corridor: cut a corridor (1.3–1.7 m wide) that the rooms open onto, when the plan has
            room for it (rect: 3 rooms or more, L: 3, U: 4); false never.
        trajectories: T robots, one per zone of connected rooms, 1..6 and at most ``rooms``;
            each holds out its own frames, so the "contiguous" partition gives robot t exactly
            its trajectory.
        frames: F frames per trajectory (>= 2).
        resolution: image width W in pixels (>= 16); height H = round(0.75 W).
        fov: horizontal field of view, degrees (30..150); f_x = f_y = ½ W / tan(½ fov).
        clearance: least distance from every camera centre to every surface, metres (> 0).
        door_width: width of the doorways, metres (0.6..2.0).
        camera_height: mean camera height, metres (0.3..2.0); the cameras bob ±0.15 m around
            it, at least ``clearance`` above the floor.
    """

    NEEDS_ROOT: ClassVar[bool] = False

    name: str = "apartment"
    partition: str = "contiguous"
    white_background: bool = False
    test_views: int | None = None
    near: float = 0.05
    far: float = 20.0
    scene_seed: int = 0
    rooms: int | None = None
    outline: str = "any"
    size_x: float | None = None
    size_y: float | None = None
    corridor: bool = True
    trajectories: int = 3
    frames: int = 75
    resolution: int = 80
    fov: float = 90.0
    clearance: float = 0.3
    door_width: float = 1.0
    camera_height: float = 1.4

    def check(self) -> None:
        check_int("resolution", self.resolution, 16)
        for name, low, high in (
            ("scene_seed", -math.inf, math.inf),
            ("rooms", 2, 6),
            ("trajectories", 1, 6),
            ("frames", 2, math.inf),
        ):
            value = getattr(self, name)
            if value is None and name == "rooms":
                continue
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
                span = f">= {low}" if high == math.inf else f"in {low}..{high}"
                span = "an integer" if low == -math.inf else f"an integer {span}"
                raise ValueError(f"dataset.{name}={value!r} must be {span}")
        for name, low, high in (
            ("size_x", 3.0, MAX_SIZE[0]),
            ("size_y", 3.0, MAX_SIZE[1]),
            ("fov", 30.0, 150.0),
            ("clearance", 1e-3, 3.0),
            ("door_width", 0.6, 2.0),
            ("camera_height", 0.3, 2.0),
        ):
            value = getattr(self, name)
            if value is None and name.startswith("size"):
                continue
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            if not ok or not low <= value <= high:
                raise ValueError(f"dataset.{name}={value!r} must be a number in [{low}, {high}]")
        self._check_plan()

    def _check_plan(self) -> None:
        if self.outline not in OUTLINES + ("any",):
            raise ValueError(
                f"dataset.outline={self.outline!r} must be one of {OUTLINES + ('any',)}"
            )
        if not isinstance(self.corridor, bool):
            raise ValueError(f"dataset.corridor={self.corridor!r} must be true or false")
        if self.rooms is not None and self.trajectories > self.rooms:
            raise ValueError(
                f"dataset.trajectories={self.trajectories} exceeds rooms={self.rooms} "
                "(each trajectory explores a zone of one room or more)"
            )
        if self.outline == "U" and self.rooms is not None and self.rooms < 3:
            raise ValueError(f"dataset.rooms={self.rooms}: a U outline has 3 rooms or more")
        if self.camera_height - BOB < self.clearance:
            raise ValueError(
                f"dataset.camera_height={self.camera_height}: the cameras bob ±{BOB} m and must "
                f"stay clearance={self.clearance} m above the floor"
            )


def apartment_params(cfg: ApartmentConfig) -> dict:
    """The JSON-ready parameters that fully determine the apartment (its folder's hash, its
    ``scene.json``); W x H from ``resolution``; "sensor" only when a sensor error is on."""
    own = ("rooms", "outline", "size_x", "size_y", "corridor", "trajectories", "frames")
    params = {"seed": cfg.scene_seed} | {n: getattr(cfg, n) for n in own}
    params |= {"width": cfg.resolution, "height": round(0.75 * cfg.resolution)}
    camera = ("fov", "clearance", "door_width", "camera_height")
    params |= {n: getattr(cfg, n) for n in camera}
    sensor = cfg.sensor_settings()
    return params | {"sensor": sensor} if sensor else params


def apartment_camera(params: dict) -> Camera:
    """The pinhole camera of ``apartment_params``: square pixels, principal point at the image
    centre."""
    width, height = params["width"], params["height"]
    focal = 0.5 * width / math.tan(math.radians(0.5 * params["fov"]))
    return Camera(width, height, focal, focal, 0.5 * width, 0.5 * height)


class Apartment(NamedTuple):
    """A built apartment: the plan, every primitive, and each trajectory's Blender poses
    float64 [F, 4, 4] (rounded to float32, what the reader returns)."""

    plan: Plan
    prims: list[Primitive]
    trajectories: list[np.ndarray]


def min_room_side(s: ApartmentConfig) -> tuple[float, str]:
    """The least side of a room, metres, and why: a doorway with its jambs and wall strips, or
    the cameras' free width with a 0.6 m shelf beside it; never below 2 m."""
    door = s.door_width + 2 * (DOOR_JAMB + HALF_WALL)
    path = 2 * (s.clearance + explore.MARGIN + HALF_WALL) + 0.6
    why = f"a doorway of door_width={s.door_width} m and {DOOR_JAMB + HALF_WALL:.2f} m of wall "
    why += "each side"
    if path > door:
        why = f"clearance={s.clearance} m each side of the camera path, beside a shelf"
    return max(door, path, 2.0), why


def draw_layout(
    s: ApartmentConfig, min_side: float, rng: np.random.Generator
) -> tuple[str, int, tuple]:
    """(outline, rooms, (X, Y)): the settings' values, or drawn from the seed where unset; an
    outline drawn for "any" is one whose arms fit (``floorplan.outline_pieces``)."""
    rooms = s.rooms if s.rooms is not None else int(rng.integers(max(2, s.trajectories), 7))
    size_x = s.size_x
    if size_x is None:
        size_x = float(np.clip(rng.uniform(2.0, 2.6) * rooms + rng.uniform(1.5, 3.0), 6.0, 15.0))
    size_y = s.size_y if s.size_y is not None else float(rng.uniform(5.0, 8.0))
    outline = s.outline
    if outline == "any":
        arms = {"rect": 0, "L": 1, "U": 2}
        kinds = [
            k
            for k in OUTLINES
            if k == "rect" or (rooms > arms[k] and size_x >= (arms[k] + 1) * min_side
                               and size_y >= 2 * min_side)
        ]
        outline = str(rng.choice(kinds))
    return outline, rooms, (round(size_x, 2), round(size_y, 2))


def build_apartment(s: ApartmentConfig) -> Apartment:
    """Plan, primitives and trajectories of the apartment ``s`` describes.

    Raises:
        ValueError: one line naming the setting and value that make it impossible (a plan
            too small for its rooms and doorways, rooms that share no wall long enough for a
            doorway, a zone whose trajectory cannot keep ``clearance``).
    """
    rng = np.random.default_rng([s.scene_seed, 17])
    side, why = min_room_side(s)
    outline, rooms, size = draw_layout(s, side, rng)
    corridor = None
    if s.corridor:
        need = 2 * (s.clearance + explore.MARGIN + HALF_WALL) + 0.1
        corridor = round(max(float(rng.uniform(1.3, 1.7)), need), 2)
    try:
        plan = make_plan(outline, size, rooms, s.trajectories, s.door_width, side, corridor, rng)
    except ValueError as err:
        if str(err).startswith("rooms="):
            raise ValueError(f"{err}; a side must hold {why}") from None
        raise
    hue0 = float(rng.uniform())
    band = (s.camera_height - BOB - s.clearance, s.camera_height + BOB + s.clearance)
    prims = []
    for i in range(len(plan.rooms)):
        hue = hue0 + 0.618034 * i
        prims += room_shell(plan, i, hue, rng)
        if i != plan.corridor:
            prims += room_furniture(plan, i, hue, band, s.clearance + explore.MARGIN, rng)
    blocked = explore.blocked_cells(plan, prims, band)
    trajectories = [
        zone_poses(s, plan, z, blocked, prims, rng.uniform(0, 2 * math.pi, 3))
        for z in range(len(plan.zones))
    ]
    return Apartment(plan, prims, trajectories)


def zone_poses(
    s: ApartmentConfig,
    plan: Plan,
    zone: int,
    blocked: np.ndarray,
    prims: list[Primitive],
    phases: np.ndarray,
) -> np.ndarray:
    """Zone ``zone``'s F Blender poses [F, 4, 4] (``explore``), checked exactly: every camera
    centre at least ``clearance`` from every primitive."""
    path, free = explore.coverage_path(plan, zone, blocked, s.clearance, "clearance")
    xy, heading = explore.smooth_and_sample(path, free, s.frames)
    eyes, looks = explore.look_around(xy, heading, s.camera_height, BOB, phases)
    poses = np.stack([camera_pose(e, f) for e, f in zip(eyes, looks)])
    poses = poses.astype(np.float32).astype(np.float64)
    nearest = explore.clearances(poses[:, :3, 3], prims)
    if nearest.min() < s.clearance:
        raise RuntimeError(
            f"apartment: a camera of zone {zone} came {nearest.min():.3f} m from a surface, "
            f"below clearance={s.clearance} (the free-space grid missed it)"
        )
    return poses


def write_apartment(folder: Path, params: dict, apt: Apartment) -> None:
    """Write every file of the built apartment ``apt`` (of settings ``params``) into
    ``folder``; ``scene.json`` last."""
    camera = apartment_camera(params)
    poses = np.concatenate(apt.trajectories)
    plan, frames = apt.plan, params["frames"]
    write_frames(folder, apt.prims, poses, camera, DEPTH_SCALE, "apartment", params.get("sensor"),
                 frames)
    write_camera_and_mesh(folder, apt.prims, camera, DEPTH_SCALE)
    x, y = plan.size
    scene = {
        "format_version": FORMAT_VERSION,
        "kind": "apartment",
        "params": params,
        "light": LIGHT,
        "ambient": AMBIENT,
        "plan": {
            "outline": plan.outline,
            "size": list(plan.size),
            "rooms": [list(r) for r in plan.rooms],
            "corridor": plan.corridor,
            "doors": [asdict(d) for d in plan.doors],
        },
        "bounds": [[-0.1, -0.1, -0.2], [x + 0.1, y + 0.1, WALL_HEIGHT + 0.1]],
        "zones": [{"rooms": z} for z in plan.zones],
        "trajectories": [[t * frames, (t + 1) * frames] for t in range(len(plan.zones))],
        "primitives": [asdict(p) for p in apt.prims],
    }
    (folder / "scene.json").write_text(json.dumps(scene, indent=1))


def read_apartment_scene(root: str | Path) -> dict:
    """The parsed ``scene.json`` of a generated apartment (keys in ``_write_apartment``).

    Raises:
        DatasetError: missing, not JSON, not an apartment of this format version, or with
            malformed bounds or trajectories.
    """
    return read_scene(root, "apartment", FORMAT_VERSION, SCENE_KEYS)


def _is_apartment(root: Path, params: dict) -> bool:
    return is_generated(root, params, "apartment", FORMAT_VERSION)


def generate_apartment(root: str | Path, cfg: ApartmentConfig) -> Path:
    """Generate the apartment ``cfg`` describes into ``root`` (NICE-SLAM Replica layout) and
    return ``root``.

    Built first (so an impossible apartment is refused before anything is written), then
    written into a temporary sibling and renamed to ``root`` when complete; a ``root`` that
    already holds this apartment is reused as is.

    Raises:
        ValueError: the settings describe no buildable apartment (one line naming the setting).
        DatasetError: ``root`` exists, is not empty and is not this apartment.
    """
    params = apartment_params(cfg)
    if _is_apartment(Path(root), params):
        return Path(root)
    apt = build_apartment(cfg)

    def write(folder: Path, params: dict) -> None:
        write_apartment(folder, params, apt)

    return publish_generated(Path(root), params, _is_apartment, write, "an apartment")


def apartment_root(cfg: ApartmentConfig, cache_dir: Path) -> Path:
    """Folder of the generated apartment: ``cfg.root`` or ``cache_dir/apartment_s<seed>_<hash>``
    (the hash covers every setting of the generator, ``apartment_params``)."""
    return scene_root(cfg.root, cache_dir, "apartment", cfg.scene_seed, apartment_params(cfg))


def generate(cfg: ApartmentConfig, cache_dir: Path) -> Path:
    """Generate (or reuse) the apartment and return its folder."""
    return generate_apartment(apartment_root(cfg, cache_dir), cfg)


def read(cfg: ApartmentConfig, cache_dir: Path) -> tuple[Views, Views]:
    """(train, test) of the generated apartment, generated first if need be; each trajectory
    holds out its own frames."""
    return load_replica(
        generate(cfg, cache_dir), cfg.downscale, cfg.hold_every, cfg.near, cfg.far,
        trajectories=cfg.trajectories, frame_store=cfg.frame_store,
    )
