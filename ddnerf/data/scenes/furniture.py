"""Seeded furniture for one room of a floor plan, boxes, cylinders and spheres, and the room's
shell: its floor slab and its wall strips cut at its doorways (``room_shell``).

# Shapes: 2-D footprints (x, y) lo and hi corners.

Each room gets, drawn from the seed: 1–2 pieces against its walls (a shelf, 1.6–1.9 m tall, or
a cabinet, 0.8–0.9 m), a table (a box or a cylinder, 0.75 m tall; with probability ½ a ball on
it) and, with probability 0.7, a column (floor to wall top), a stool or a ball on the floor.
Every footprint stays inside the room's walls, 0.1 m from every other footprint and out of the
1 m deep area in front of each doorway. A piece is tall when its top reaches the cameras' height
band (its z range meets ``band``): a tall piece keeps 2 ``reach`` + 0.05 m from every other
tall footprint, and a free-standing tall piece that far from the walls too, so the cameras can
pass between them. A piece that finds no place in 100 draws is left out.
"""

from __future__ import annotations

import numpy as np

from ddnerf.data.scenes.floorplan import HALF_WALL, Plan
from ddnerf.data.scenes.primitives import Primitive
from ddnerf.data.scenes.room import corner_box, furniture_look, two_tone

DOOR_AREA = 1.0
"""Depth of the area kept clear in front of (and behind) each doorway, metres."""
GAP = 0.1
"""Least distance between two footprints, and from a free-standing one to a wall, metres."""
TRIES = 100
WALL_HEIGHT, DOOR_HEIGHT = 2.5, 2.05


def _apart(a: tuple, b: tuple, gap: float) -> bool:
    """Footprints (lo, hi) at least ``gap`` apart along x or along y."""
    return bool((a[0] > b[1] + gap).any() or (b[0] > a[1] + gap).any())


def door_areas(plan: Plan, room: int) -> list[tuple]:
    """Footprints (lo, hi) kept clear around each of the room's doorways."""
    out = []
    for d in plan.doors:
        if room in d.rooms:
            along = (d.span[0] - 0.1, d.span[1] + 0.1)
            across = (d.at - DOOR_AREA, d.at + DOOR_AREA)
            lo, hi = (across[0], along[0]), (across[1], along[1])
            if d.axis == 1:
                lo, hi = lo[::-1], hi[::-1]
            out.append((np.array(lo), np.array(hi)))
    return out


class Layout:
    """Footprints placed so far in one room, and the rules a new one must keep (module doc)."""

    def __init__(self, plan: Plan, room: int, reach: float) -> None:
        x0, y0, x1, y1 = plan.rooms[room]
        self.lo = np.array([x0, y0]) + HALF_WALL
        self.hi = np.array([x1, y1]) - HALF_WALL
        self.doors = door_areas(plan, room)
        self.passage = 2 * reach + 0.05
        self.placed: list[tuple] = []  # (lo, hi, tall)

    def fits(self, lo: np.ndarray, hi: np.ndarray, tall: bool, against_wall: bool) -> bool:
        """Whether footprint [lo, hi] keeps every rule."""
        wall_gap = 0.0 if against_wall else (self.passage if tall else GAP)
        if (lo < self.lo + wall_gap - 1e-9).any() or (hi > self.hi - wall_gap + 1e-9).any():
            return False
        if not all(_apart((lo, hi), area, 0.0) for area in self.doors):
            return False
        for q_lo, q_hi, q_tall in self.placed:
            if not _apart((lo, hi), (q_lo, q_hi), self.passage if tall and q_tall else GAP):
                return False
        return True

    def add(self, lo: np.ndarray, hi: np.ndarray, tall: bool) -> None:
        self.placed.append((lo, hi, tall))


def _against_wall(layout: Layout, half: np.ndarray, rng: np.random.Generator) -> tuple:
    """Centre (x, y) of a footprint of half extents ``half`` (long side along the wall) flush
    against one of the room's four walls (2 cm off it), and the half extents rotated to fit."""
    side = int(rng.integers(4))
    half = half if side < 2 else half[::-1]
    lo, hi = layout.lo + half + 0.02, layout.hi - half - 0.02
    if (lo > hi).any():
        return None, half
    centre = rng.uniform(lo, hi)
    axis, end = (1, side % 2) if side < 2 else (0, side % 2)
    centre[axis] = hi[axis] if end else lo[axis]
    return centre, half


def _place(layout: Layout, draw, band: tuple, against_wall: bool, rng, extra_top: float = 0.0):
    """Try ``draw(rng)`` -> half extents (x, y, z) up to ``TRIES`` times: (centre xy, half) of
    a footprint that fits, or None. Tall when ``2 half_z + extra_top`` reaches ``band``."""
    for _ in range(TRIES):
        half = np.asarray(draw(rng), dtype=np.float64)
        tall = 2 * half[2] + extra_top >= band[0]
        if against_wall:
            centre, xy = _against_wall(layout, half[:2], rng)
            if centre is None:
                continue
            half = np.array([xy[0], xy[1], half[2]])
        else:
            lo, hi = layout.lo + half[:2], layout.hi - half[:2]
            if (lo > hi).any():
                continue
            centre = rng.uniform(lo, hi)
        if layout.fits(centre - half[:2], centre + half[:2], tall, against_wall):
            layout.add(centre - half[:2], centre + half[:2], tall)
            return centre, half
    return None


def _shelf(rng) -> tuple:
    return rng.uniform(0.3, 0.5), rng.uniform(0.15, 0.2), rng.uniform(0.8, 0.95)


def _cabinet(rng) -> tuple:
    return rng.uniform(0.25, 0.4), rng.uniform(0.2, 0.25), rng.uniform(0.4, 0.45)


def _table(rng) -> tuple:
    return rng.uniform(0.3, 0.5), rng.uniform(0.25, 0.4), 0.375


def _round(low: float, high: float, hz: tuple):
    """Half extents (r, r, h) of a disc footprint; h drawn from a range, fixed, or r (None)."""

    def draw(rng) -> tuple:
        r = rng.uniform(low, high)
        h = r if hz is None else (rng.uniform(*hz) if isinstance(hz, tuple) else hz)
        return r, r, h

    return draw


def room_furniture(
    plan: Plan,
    room: int,
    hue: float,
    band: tuple[float, float],
    reach: float,
    rng: np.random.Generator,
) -> list[Primitive]:
    """The room's furniture (module doc); ``reach`` = the cameras' clearance plus margin."""
    layout = Layout(plan, room, reach)
    prims = []

    def look() -> tuple:
        return furniture_look(rng, hue + rng.uniform(0.2, 0.8))

    for _ in range(int(rng.integers(1, 3))):
        got = _place(layout, _shelf if rng.uniform() < 0.5 else _cabinet, band, True, rng)
        if got is not None:
            prims.append(_solid("box", got, *look()))
    round_table = rng.uniform() < 0.4
    ball = float(rng.uniform(0.08, 0.12)) if rng.uniform() < 0.5 else 0.0
    draw = _round(0.3, 0.45, 0.375) if round_table else _table
    got = _place(layout, draw, band, False, rng, extra_top=2 * ball)
    if got is not None:
        prims.append(_solid("cylinder" if round_table else "box", got, *look()))
        if ball:
            centre = (got[0][0], got[0][1], 2 * got[1][2] + ball)
            prims.append(_sphere(centre, ball, *look()))
    if rng.uniform() < 0.7:
        kind = str(rng.choice(["column", "stool", "ball"]))
        draw = {
            "column": _round(0.1, 0.18, WALL_HEIGHT / 2),
            "stool": _round(0.15, 0.22, (0.2, 0.3)),
            "ball": _round(0.2, 0.35, None),
        }[kind]
        got = _place(layout, draw, band, False, rng)
        if got is not None and kind == "ball":
            prims.append(_sphere((got[0][0], got[0][1], got[1][2]), got[1][2], *look()))
        elif got is not None:
            prims.append(_solid("cylinder", got, *look()))
    return prims


def _sphere(centre: tuple, r: float, colors, pattern: str, freq: float) -> Primitive:
    return Primitive("sphere", _r(centre), (round(float(r), 6),), colors, pattern, round(freq, 6))


def _r(values) -> tuple[float, ...]:
    return tuple(round(float(v), 6) for v in values)


def _solid(kind: str, got: tuple, colors, pattern: str, freq: float) -> Primitive:
    """A box or z-axis cylinder standing on the floor at ``got`` = (centre xy, half xyz)."""
    (x, y), half = got
    if kind == "box":
        return corner_box((x - half[0], y - half[1], 0.0), (x + half[0], y + half[1], 2 * half[2]),
                          colors, pattern, freq)
    return Primitive("cylinder", _r((x, y, half[2])), _r((half[0], half[2])), colors, pattern,
                     round(freq, 6))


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
