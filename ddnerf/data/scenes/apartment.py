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
from typing import NamedTuple

import numpy as np

from ddnerf.data.scenes import explore
from ddnerf.data.scenes.floorplan import DOOR_JAMB, HALF_WALL, Plan, make_plan
from ddnerf.data.scenes.furniture import room_furniture
from ddnerf.data.scenes.primitives import Primitive
from ddnerf.data.scenes.procedural import AMBIENT, LIGHT, publish_generated
from ddnerf.data.scenes.room import camera_pose, corner_box, two_tone
from ddnerf.data.scenes.sequence import (
    Camera,
    is_generated,
    read_scene,
    write_camera_and_mesh,
    write_frames,
)

FORMAT_VERSION = 1
WALL_HEIGHT, DOOR_HEIGHT = 2.5, 2.05
DEPTH_SCALE = 1000.0
"""PNG depth units per metre (millimetres): the apartment's 17 m diagonal fits a uint16."""
MAX_SIZE = (15.0, 8.0)
OUTLINES = ("rect", "L", "U")
BOB = 0.15
"""Amplitude of the cameras' height oscillation, metres."""
SCENE_KEYS = ("params", "plan", "bounds", "zones", "trajectories", "primitives")


@dataclass(frozen=True)
class ApartmentSettings:
    """Everything that determines a generated apartment (same settings, same bytes).

    Attributes:
        seed: seed of the plan, furniture, colours and trajectories.
        rooms: number of rooms, 2..6 (a corridor counts as one); None draws it from the seed
            in max(2, trajectories)..6.
        outline: "rect", "L", "U" (needs 3 rooms or more) or "any" (drawn from the seed).
        size_x: extent of the outline along x, metres (3..15); None draws 2.0–2.6 m per room
            plus 1.5–3 m, within 6..15.
        size_y: extent along y, metres (3..8); None draws 5..8.
        corridor: cut a corridor (1.3–1.7 m wide) that the rooms open onto, when the plan has
            room for it (rect: 3 rooms or more, L: 3, U: 4); False never.
        trajectories: T robots, one per zone of connected rooms, 1..6 and at most ``rooms``.
        frames: F frames per trajectory (>= 2).
        width: image width W in pixels (>= 16).
        height: image height H in pixels (>= 12).
        fov: horizontal field of view, degrees (30..150); f_x = f_y = ½ W / tan(½ fov).
        clearance: least distance from every camera centre to every surface, metres (> 0).
        door_width: width of the doorways, metres (0.6..2.0).
        camera_height: mean camera height, metres (0.3..2.0); the cameras bob ±0.15 m around
            it, at least ``clearance`` above the floor.
    """

    seed: int = 0
    rooms: int | None = None
    outline: str = "any"
    size_x: float | None = None
    size_y: float | None = None
    corridor: bool = True
    trajectories: int = 3
    frames: int = 75
    width: int = 80
    height: int = 60
    fov: float = 90.0
    clearance: float = 0.3
    door_width: float = 1.0
    camera_height: float = 1.4

    def __post_init__(self) -> None:
        for name, low, high in (
            ("seed", -math.inf, math.inf),
            ("rooms", 2, 6),
            ("trajectories", 1, 6),
            ("frames", 2, math.inf),
            ("width", 16, math.inf),
            ("height", 12, math.inf),
        ):
            value = getattr(self, name)
            if value is None and name == "rooms":
                continue
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
                span = f">= {low}" if high == math.inf else f"in {low}..{high}"
                span = "an integer" if low == -math.inf else f"an integer {span}"
                raise ValueError(f"{name}={value!r} must be {span}")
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
                raise ValueError(f"{name}={value!r} must be a number in [{low}, {high}]")
        if self.outline not in OUTLINES + ("any",):
            raise ValueError(f"outline={self.outline!r} must be one of {OUTLINES + ('any',)}")
        if not isinstance(self.corridor, bool):
            raise ValueError(f"corridor={self.corridor!r} must be true or false")
        if self.rooms is not None and self.trajectories > self.rooms:
            raise ValueError(
                f"trajectories={self.trajectories} exceeds rooms={self.rooms} "
                "(each trajectory explores a zone of one room or more)"
            )
        if self.outline == "U" and self.rooms is not None and self.rooms < 3:
            raise ValueError(f"rooms={self.rooms}: a U outline has 3 rooms or more")
        if self.camera_height - BOB < self.clearance:
            raise ValueError(
                f"camera_height={self.camera_height}: the cameras bob ±{BOB} m and must stay "
                f"clearance={self.clearance} m above the floor"
            )

    def camera(self) -> Camera:
        """The pinhole camera: square pixels, principal point at the image centre."""
        focal = 0.5 * self.width / math.tan(math.radians(0.5 * self.fov))
        return Camera(self.width, self.height, focal, focal, 0.5 * self.width, 0.5 * self.height)


class Apartment(NamedTuple):
    """A built apartment: the plan, every primitive, and each trajectory's Blender poses
    float64 [F, 4, 4] (rounded to float32, what the reader returns)."""

    plan: Plan
    prims: list[Primitive]
    trajectories: list[np.ndarray]


def min_room_side(s: ApartmentSettings) -> tuple[float, str]:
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
    s: ApartmentSettings, min_side: float, rng: np.random.Generator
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


def _openings(plan: Plan, room: int, axis: int, at: float) -> list[tuple[float, float]]:
    """Doorway spans of ``room`` on its wall line (axis, at)."""
    return sorted(
        d.span for d in plan.doors if room in d.rooms and d.axis == axis and abs(d.at - at) < 1e-6
    )


def room_shell(plan: Plan, room: int, hue: float, rng: np.random.Generator) -> list[Primitive]:
    """The room's floor slab, its four wall strips (cut at its doorways) and lintels."""
    x0, y0, x1, y1 = plan.rooms[room]
    h = HALF_WALL
    wall = two_tone(hue, (0.35, 0.55), (0.9, 0.6))
    pattern, freq = str(rng.choice(["checker", "stripes"])), float(rng.uniform(2.5, 4.0))
    strips = [  # (axis, line, thickness range across it, extent along it)
        (1, y0, (y0, y0 + h), (x0, x1)),
        (1, y1, (y1 - h, y1), (x0, x1)),
        (0, x0, (x0, x0 + h), (y0 + h, y1 - h)),
        (0, x1, (x1 - h, x1), (y0 + h, y1 - h)),
    ]
    prims = []
    for axis, line, across, (start, end) in strips:
        cuts = [start]
        for a, b in _openings(plan, room, axis, line):
            cuts += [a, b]
        cuts.append(end)
        spans = [(cuts[k], cuts[k + 1], 0.0, WALL_HEIGHT) for k in range(0, len(cuts), 2)]
        spans += [(a, b, DOOR_HEIGHT, WALL_HEIGHT) for a, b in _openings(plan, room, axis, line)]
        for a, b, z0, z1 in spans:
            if b - a < 1e-6:
                continue
            lo = (across[0], a, z0) if axis == 0 else (a, across[0], z0)
            hi = (across[1], b, z1) if axis == 0 else (b, across[1], z1)
            prims.append(corner_box(lo, hi, wall, pattern, freq))
    floor = two_tone(hue + 0.5, (0.25, 0.45), (0.8, 0.45))
    prims.append(corner_box((x0, y0, -0.1), (x1, y1, 0.0), floor, "checker", rng.uniform(1.5, 2.5)))
    return prims


def build_apartment(s: ApartmentSettings) -> Apartment:
    """Plan, primitives and trajectories of the apartment ``s`` describes.

    Raises:
        ValueError: one line naming the setting and value that make it impossible (a plan
            too small for its rooms and doorways, rooms that share no wall long enough for a
            doorway, a zone whose trajectory cannot keep ``clearance``).
    """
    rng = np.random.default_rng([s.seed, 17])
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
    s: ApartmentSettings,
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
    s = ApartmentSettings(**params)
    camera = s.camera()
    poses = np.concatenate(apt.trajectories)
    write_frames(folder, apt.prims, poses, camera, DEPTH_SCALE, "apartment")
    write_camera_and_mesh(folder, apt.prims, camera, DEPTH_SCALE)
    plan = apt.plan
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
        "trajectories": [[t * s.frames, (t + 1) * s.frames] for t in range(len(plan.zones))],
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


def generate_apartment(root: str | Path, settings: ApartmentSettings) -> Path:
    """Generate the apartment into ``root`` (NICE-SLAM Replica layout) and return ``root``.

    Built first (so an impossible apartment is refused before anything is written), then
    written into a temporary sibling and renamed to ``root`` when complete; a ``root`` that
    already holds this apartment is reused as is.

    Raises:
        ValueError: the settings describe no buildable apartment (one line naming the setting).
        DatasetError: ``root`` exists, is not empty and is not this apartment.
    """
    params = asdict(settings)
    if _is_apartment(Path(root), params):
        return Path(root)
    apt = build_apartment(settings)

    def write(folder: Path, params: dict) -> None:
        write_apartment(folder, params, apt)

    return publish_generated(Path(root), params, _is_apartment, write, "an apartment")
