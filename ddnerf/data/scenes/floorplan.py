"""Seeded floor plans: an outline cut into rectangular rooms, doorways, and one zone per robot.

# Shapes: R rooms, T zones.

A plan lives in the rectangle [0, X] x [0, Y] (metres, x along the long side). Outlines:

- "rect": the whole rectangle;
- "L": a band along y = 0 of depth b plus one arm of width a above it, at the left or right end;
- "U": the band plus an arm at each end, leaving a notch in the middle.

With a corridor, a strip of width w runs along the band's top edge (for "rect", through the
middle), so the rooms below it, the arms and the rooms above open onto it. The remaining pieces
are cut, largest first, across their longer side at 35–65 % until there are R rooms, every side
at least ``min_side``. Two rooms whose shared wall is long enough get a doorway candidate; the
corridor opens onto every neighbour, a random spanning tree connects the rest, and each other
candidate becomes a doorway with probability ¼. Zones grow from T seed rooms far apart (in
doorway hops), the smallest zone (by floor area) taking a neighbouring room next, so every zone
is a set of rooms connected through its own doorways.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

HALF_WALL = 0.06
"""Thickness of each room's own wall strip, metres: walls between rooms are 0.12 m thick."""
DOOR_JAMB = 0.15
"""Least wall beside a doorway, metres, between it and the perpendicular wall."""
EXTRA_DOOR = 0.25
"""Probability of a doorway on a shared wall the spanning tree does not need."""

Rect = tuple[float, float, float, float]
"""(x0, y0, x1, y1), x0 < x1, y0 < y1: a room's footprint up to its walls' centre lines."""


@dataclass(frozen=True)
class Door:
    """A doorway in the wall between two rooms.

    Attributes:
        rooms: the two rooms (indices, ascending).
        axis: 0 when the wall is the line x = ``at`` (the opening spans y), 1 for y = ``at``.
        at: the wall's centre line.
        span: (start, end) of the opening along the wall.
    """

    rooms: tuple[int, int]
    axis: int
    at: float
    span: tuple[float, float]


@dataclass(frozen=True)
class Plan:
    """A floor plan: outline kind and size, rooms, the corridor's index (or None), doorways,
    and the rooms of each zone (one zone per trajectory)."""

    outline: str
    size: tuple[float, float]
    rooms: list[Rect]
    corridor: int | None
    doors: list[Door]
    zones: list[list[int]]


def _cut(total: float, lo: float, hi: float, need: tuple[float, float], rng) -> float:
    """A cut at a random fraction in [lo, hi] of ``total``, moved so that both parts keep at
    least ``need``; rounded to 1 cm. The caller checks ``total >= sum(need)``."""
    at = total * float(rng.uniform(lo, hi))
    return round(min(max(at, need[0]), total - need[1]), 2)


def outline_pieces(kind: str, size: tuple[float, float], min_side: float, rng) -> list[Rect]:
    """The outline as 1 ("rect"), 2 ("L") or 3 ("U") rectangles, each side >= ``min_side``.

    Raises:
        ValueError: the outline is too small for its arms (names ``outline``).
    """
    x, y = size
    if kind == "rect":
        return [(0.0, 0.0, x, y)]
    arms = 1 if kind == "L" else 2
    if x < (arms + 1) * min_side or y < 2 * min_side:
        raise ValueError(
            f"outline={kind!r}: a {x:.2f} x {y:.2f} m outline is too small for its arms "
            f"(each piece needs {min_side:.2f} m a side)"
        )
    b = _cut(y, 0.45, 0.6, (min_side, min_side), rng)
    width = [_cut(x / arms, 0.6, 0.8, (min_side, 0.0), rng) for _ in range(arms)]
    if arms == 2 and x - sum(width) < min_side:  # keep a notch between the arms
        width = [round((x - min_side) / 2, 2)] * 2
    pieces = [(0.0, 0.0, x, b), (0.0, b, width[0], y)]
    if arms == 2:
        pieces.append((round(x - width[1], 2), b, x, y))
    elif rng.uniform() < 0.5:  # the arm at the right end
        pieces[1] = (round(x - width[0], 2), b, x, y)
    return pieces


def cut_corridor(pieces: list[Rect], width: float, min_side: float) -> tuple[list[Rect], Rect]:
    """Split the first piece (the band, or the whole rectangle) into the part below a corridor
    of ``width``, the corridor, and (for "rect") the part above; None when it does not fit."""
    x0, y0, x1, y1 = pieces[0]
    if len(pieces) == 1:
        if y1 - y0 < 2 * min_side + width:
            return pieces, None
        low = round((y0 + y1 - width) / 2, 2)
        high = round(low + width, 2)
        return [(x0, y0, x1, low), (x0, high, x1, y1)], (x0, low, x1, high)
    if y1 - y0 < min_side + width:
        return pieces, None
    low = round(y1 - width, 2)
    return [(x0, y0, x1, low)] + pieces[1:], (x0, low, x1, y1)


def split_rooms(pieces: list[Rect], count: int, min_side: float, rng) -> list[Rect]:
    """Cut the largest piece that can be cut across its longer side until there are ``count``.

    Raises:
        ValueError: no piece is long enough to cut again (names ``rooms``).
    """
    rooms = list(pieces)
    while len(rooms) < count:
        cuttable = [r for r in rooms if max(r[2] - r[0], r[3] - r[1]) >= 2 * min_side]
        if not cuttable:
            sizes = ", ".join(f"{r[2] - r[0]:.1f} x {r[3] - r[1]:.1f}" for r in rooms)
            raise ValueError(
                f"rooms={count}: the plan holds only {len(rooms)} rooms of at least "
                f"{min_side:.2f} m a side (rooms {sizes} m)"
            )
        room = max(cuttable, key=lambda r: (r[2] - r[0]) * (r[3] - r[1]))
        rooms.remove(room)
        x0, y0, x1, y1 = room
        if x1 - x0 >= y1 - y0:
            at = round(x0 + _cut(x1 - x0, 0.35, 0.65, (min_side, min_side), rng), 2)
            rooms += [(x0, y0, at, y1), (at, y0, x1, y1)]
        else:
            at = round(y0 + _cut(y1 - y0, 0.35, 0.65, (min_side, min_side), rng), 2)
            rooms += [(x0, y0, x1, at), (x0, at, x1, y1)]
    return sorted(rooms, key=lambda r: (r[1], r[0]))


def shared_walls(rooms: list[Rect], door_width: float) -> list[tuple]:
    """Walls two rooms share that can hold a doorway: (i, j, axis, at, lo, hi) with [lo, hi]
    the range where the opening may lie (``DOOR_JAMB`` plus the wall strips from each end)."""
    margin = HALF_WALL + DOOR_JAMB
    out = []
    for i, a in enumerate(rooms):
        for j in range(i + 1, len(rooms)):
            b = rooms[j]
            for axis in (0, 1):
                lo_k, hi_k = (1, 3) if axis == 0 else (0, 2)
                touch = [s for s in ((a[axis + 2], b[axis]), (b[axis + 2], a[axis])) if
                         abs(s[0] - s[1]) < 1e-6]
                lo, hi = max(a[lo_k], b[lo_k]) + margin, min(a[hi_k], b[hi_k]) - margin
                if touch and hi - lo >= door_width:
                    out.append((i, j, axis, touch[0][0], lo, hi))
    return out


def _find(parent: list[int], i: int) -> int:
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


def place_doors(rooms: list[Rect], corridor: int | None, door_width: float, rng) -> list[Door]:
    """Doorways: from the corridor to each neighbour, a random spanning tree over the rest, and
    each remaining shared wall with probability ``EXTRA_DOOR``.

    Raises:
        ValueError: the rooms cannot all be connected (names ``door_width``).
    """
    walls = shared_walls(rooms, door_width)
    order = sorted(range(len(walls)), key=lambda k: (corridor not in walls[k][:2], rng.uniform()))
    parent = list(range(len(rooms)))
    doors = []
    for k in order:
        i, j, axis, at, lo, hi = walls[k]
        joins = _find(parent, i) != _find(parent, j)
        if joins or corridor in (i, j) or rng.uniform() < EXTRA_DOOR:
            parent[_find(parent, i)] = _find(parent, j)
            start = round(float(rng.uniform(lo, hi - door_width)), 2)
            doors.append(Door((i, j), axis, at, (start, round(start + door_width, 2))))
    if len({_find(parent, i) for i in range(len(rooms))}) > 1:
        raise ValueError(
            f"door_width={door_width}: some rooms share no wall long enough for a doorway "
            f"(it needs door_width + {2 * (HALF_WALL + DOOR_JAMB):.2f} m)"
        )
    return doors


def _hops(doors: list[Door], count: int, start: int) -> np.ndarray:
    """Doorway hops from room ``start`` to every room (breadth-first)."""
    hops = np.full(count, -1)
    hops[start] = 0
    queue = deque([start])
    while queue:
        i = queue.popleft()
        for d in doors:
            if i in d.rooms:
                j = d.rooms[1] if d.rooms[0] == i else d.rooms[0]
                if hops[j] < 0:
                    hops[j] = hops[i] + 1
                    queue.append(j)
    return hops


def grow_zones(rooms: list[Rect], doors: list[Door], count: int, rng) -> list[list[int]]:
    """``count`` zones of connected rooms covering the plan (module doc); rooms ascending."""
    area = [(r[2] - r[0]) * (r[3] - r[1]) for r in rooms]
    seeds = [int(rng.integers(len(rooms)))]
    hops = [_hops(doors, len(rooms), seeds[0])]
    while len(seeds) < count:
        nearest = np.min(hops, axis=0).astype(float) + 1e-3 * np.asarray(area)
        nearest[seeds] = -1.0
        seeds.append(int(np.argmax(nearest)))
        hops.append(_hops(doors, len(rooms), seeds[-1]))
    zones = [[s] for s in seeds]
    owner = {s: z for z, s in enumerate(seeds)}
    while len(owner) < len(rooms):
        for z in sorted(range(count), key=lambda z: sum(area[i] for i in zones[z])):
            free = sorted({j for d in doors for j in d.rooms if j not in owner and
                           any(i in d.rooms for i in zones[z])})
            if free:
                owner[free[0]] = z
                zones[z].append(free[0])
                break
    return [sorted(z) for z in zones]


def make_plan(
    outline: str,
    size: tuple[float, float],
    rooms: int,
    zones: int,
    door_width: float,
    min_side: float,
    corridor_width: float | None,
    rng: np.random.Generator,
) -> Plan:
    """The plan of one apartment (module doc); ``corridor_width`` None: no corridor.

    Raises:
        ValueError: one line naming the setting that makes the plan impossible (``outline``,
            ``rooms`` or ``door_width``) and its value.
    """
    pieces = outline_pieces(outline, size, min_side, rng)
    corridor = None
    if corridor_width is not None and rooms >= len(pieces) + 1 + (outline == "rect"):
        pieces, corridor = cut_corridor(pieces, corridor_width, min_side)
    others = split_rooms(pieces, rooms - (corridor is not None), min_side, rng)
    plan_rooms = others + ([corridor] if corridor is not None else [])
    index = None if corridor is None else len(plan_rooms) - 1
    doors = place_doors(plan_rooms, index, door_width, rng)
    return Plan(outline, size, plan_rooms, index, doors, grow_zones(plan_rooms, doors, zones, rng))
