"""Camera paths that explore a zone of a floor plan, keeping a distance from every surface.

# Shapes: G_y x G_x grid cells, K path points, F frames.

Free space is a grid of ``GRID`` = 5 cm cells over the plan [0, X] x [0, Y]. A primitive whose
height range comes within the clearance c of the cameras' heights [z_lo, z_hi] blocks the cells
whose centres lie in its footprint (box: its rectangle; sphere, cylinder: its disc); a lower or
higher one (a table under the cameras) is more than c away from every camera anyway. Cells
outside the rooms are blocked. A cell is free when its centre is at least c + ``MARGIN`` from
every blocked centre (``scipy.ndimage.distance_transform_edt``); the margin covers the grid's
error, and ``clearances`` checks the final cameras exactly.

Coverage: in every room of the zone (depth first through the zone's doorways), a lattice of
points ``SPACING`` apart over the room, each snapped to the nearest free cell, visited row by
row in alternating directions (boustrophedon); consecutive points are joined by shortest paths
over the zone's free cells (``scipy.sparse.csgraph.dijkstra``, 8-neighbour steps of length ℓ
weighted ``ℓ (1 + 2 exp(−(D − c)/0.3))`` with D the cell's distance to the nearest blocked
cell, so paths keep to the middle of free space). The path is smoothed (a Gaussian of σ = 0.3 m
along its arc length, halved until every smoothed point lies in a free cell) and the F camera
positions are taken at equal arc length along it.

Looking around: yaw ψ_k = heading of travel + 50° sin(2π k / 10 + φ₁), pitch
−20° + 12° sin(2π k / 14 + φ₂), height z̄ + b sin(2π k / 18 + φ₃); phases from the seed.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

from ddnerf.data.scenes.floorplan import Plan
from ddnerf.data.scenes.primitives import Primitive

GRID = 0.05
"""Grid cell size, metres."""
MARGIN = 2 * GRID
"""Extra distance a free cell keeps beyond the clearance, for the grid's discretisation."""
SPACING = 1.2
"""Distance between the lattice points a path visits in each room, metres."""
SMOOTHING = 0.3
"""σ of the Gaussian smoothing of the path along its arc length, metres."""


def grid_centres(size: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """x [G_x] and y [G_y] of the cell centres over [0, X] x [0, Y]."""
    nx, ny = (int(math.ceil(s / GRID)) for s in size)
    return (np.arange(nx) + 0.5) * GRID, (np.arange(ny) + 0.5) * GRID


def in_rooms(plan: Plan, rooms: list[int]) -> np.ndarray:
    """bool [G_y, G_x]: cell centres inside one of ``rooms``' rectangles."""
    xs, ys = grid_centres(plan.size)
    out = np.zeros((len(ys), len(xs)), dtype=bool)
    for i in rooms:
        x0, y0, x1, y1 = plan.rooms[i]
        out[np.ix_((ys >= y0) & (ys <= y1), (xs >= x0) & (xs <= x1))] = True
    return out


def blocked_cells(plan: Plan, prims: list[Primitive], band: tuple[float, float]) -> np.ndarray:
    """bool [G_y, G_x]: outside the rooms, or in the footprint of a primitive whose z range
    meets ``band`` = (z_lo − c, z_hi + c)."""
    xs, ys = grid_centres(plan.size)
    gx, gy = np.meshgrid(xs, ys, indexing="xy")
    blocked = ~in_rooms(plan, list(range(len(plan.rooms))))
    for p in prims:
        lo, hi = p.bounds()
        if hi[2] < band[0] or lo[2] > band[1]:
            continue
        if p.kind == "box":
            blocked |= (gx >= lo[0]) & (gx <= hi[0]) & (gy >= lo[1]) & (gy <= hi[1])
        else:
            r = p.size[0]
            blocked |= (gx - p.center[0]) ** 2 + (gy - p.center[1]) ** 2 <= r * r
    return blocked


def _graph(free: np.ndarray, distance: np.ndarray, clearance: float) -> tuple:
    """Sparse 8-neighbour graph over the free cells (row-major node order), steps weighted as
    in the module doc: (matrix [n, n], node id [G_y, G_x] or −1)."""
    height, width = free.shape
    ids = np.full((height + 2, width + 2), -1)
    ids[1:-1, 1:-1][free] = np.arange(int(free.sum()))
    penalty = np.ones((height + 2, width + 2))
    penalty[1:-1, 1:-1] = 1.0 + 2.0 * np.exp(-(distance - clearance) / 0.3)
    a = ids[1:-1, 1:-1]
    rows, cols, weights = [], [], []
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        b = ids[1 + dy : 1 + dy + height, 1 + dx : 1 + dx + width]
        pen = penalty[1 + dy : 1 + dy + height, 1 + dx : 1 + dx + width]
        ok = (a >= 0) & (b >= 0)
        rows.append(a[ok])
        cols.append(b[ok])
        weights.append(GRID * math.hypot(dx, dy) * pen[ok])
    n = int(free.sum())
    matrix = sparse.csr_matrix(
        (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
    )
    return matrix, ids[1:-1, 1:-1]


def _room_order(plan: Plan, zone: list[int]) -> list[int]:
    """The zone's rooms depth first through its own doorways, from its first room."""
    order, stack = [], [zone[0]]
    while stack:
        i = stack.pop()
        if i in order:
            continue
        order.append(i)
        nbrs = sorted({j for d in plan.doors if i in d.rooms for j in d.rooms if j in zone})
        stack += [j for j in reversed(nbrs) if j not in order]
    return order


def _lattice(rect: tuple, reach: float) -> np.ndarray:
    """Boustrophedon lattice [K, 2] over ``rect`` shrunk by ``reach``: rows along the longer
    side, ``SPACING`` apart, alternating direction."""
    x0, y0, x1, y1 = rect
    lo = np.array([x0, y0]) + reach
    hi = np.maximum(np.array([x1, y1]) - reach, lo)
    long = int(np.argmax(hi - lo))
    counts = np.maximum(1, np.ceil((hi - lo) / SPACING).astype(int) + 1)
    along = np.linspace(lo[long], hi[long], counts[long])
    across = np.linspace(lo[1 - long], hi[1 - long], max(1, counts[1 - long] - 1))
    if len(across) == 1:
        across = np.array([(lo[1 - long] + hi[1 - long]) / 2])
    points = []
    for k, c in enumerate(across):
        for a in along if k % 2 == 0 else along[::-1]:
            p = np.empty(2)
            p[long], p[1 - long] = a, c
            points.append(p)
    return np.array(points)


def coverage_path(
    plan: Plan, zone_index: int, blocked: np.ndarray, clearance: float, field: str
) -> tuple[np.ndarray, np.ndarray]:
    """The zone's exploring path as cell-centre points [K, 2] (module doc), and the zone's
    free cells, bool [G_y, G_x].

    Raises:
        ValueError: the zone's rooms have no free space joined through their doorways at
            ``clearance`` from every surface (naming ``field`` and the value).
    """
    zone = plan.zones[zone_index]
    distance = ndimage.distance_transform_edt(~blocked) * GRID
    free = (distance >= clearance + MARGIN) & in_rooms(plan, zone)
    names = ", ".join(str(i) for i in zone)
    if not free.any():
        raise ValueError(
            f"{field}={clearance}: zone {zone_index} (rooms {names}) has no place "
            f"{clearance} m from every wall and piece of furniture"
        )
    matrix, _ = _graph(free, distance, clearance)
    _, label = csgraph.connected_components(matrix, directed=False)
    main = np.bincount(label).argmax()
    xs, ys = grid_centres(plan.size)
    cells = np.argwhere(free)  # (row, col) of node n, ids in row-major order
    points = np.stack([xs[cells[:, 1]], ys[cells[:, 0]]], -1)
    waypoints = []
    for i in _room_order(plan, zone):
        mine = (label == main) & in_rooms(plan, [i])[cells[:, 0], cells[:, 1]]
        if not mine.any():
            raise ValueError(
                f"{field}={clearance}: zone {zone_index}'s rooms {names} are not joined by "
                f"free space {clearance} m from every surface (room {i} is cut off: its "
                "doorways or the furniture leave too little room)"
            )
        nodes = np.flatnonzero(mine)
        dist, near = cKDTree(points[nodes]).query(_lattice(plan.rooms[i], clearance + MARGIN))
        for n in nodes[near[dist <= SPACING / 2]]:
            if not waypoints or waypoints[-1] != n:
                waypoints.append(int(n))
        if not waypoints or not mine[waypoints[-1]]:
            waypoints.append(int(nodes[len(nodes) // 2]))
    path = [waypoints[0]]
    for a, b in zip(waypoints[:-1], waypoints[1:]):
        _, pred = csgraph.dijkstra(matrix, directed=False, indices=a, return_predecessors=True)
        leg = [b]
        while leg[-1] != a:
            leg.append(int(pred[leg[-1]]))
        path += leg[::-1][1:]
    return points[path], free


def smooth_and_sample(path: np.ndarray, free: np.ndarray, frames: int) -> tuple[np.ndarray, ...]:
    """F positions [F, 2] at equal arc length along the smoothed path, and the heading of
    travel there [F] (radians; the previous one where the path does not move)."""
    dense = _resample(path, GRID / 2)
    sigma = SMOOTHING / (GRID / 2)
    while sigma >= 1.0:
        smooth = ndimage.gaussian_filter1d(dense, sigma, axis=0, mode="nearest")
        cols = np.clip((smooth[:, 0] / GRID).astype(int), 0, free.shape[1] - 1)
        rows = np.clip((smooth[:, 1] / GRID).astype(int), 0, free.shape[0] - 1)
        if free[rows, cols].all():
            dense = smooth
            break
        sigma /= 2
    step = np.diff(dense, axis=0)
    heading = np.arctan2(step[:, 1], step[:, 0]) if len(step) else np.zeros(0)
    moving = np.linalg.norm(step, axis=1) > 1e-9 if len(step) else np.zeros(0, bool)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(step, axis=1))])
    at = np.linspace(0.0, arc[-1], frames)
    k = np.clip(np.searchsorted(arc, at, side="right") - 1, 0, max(len(step) - 1, 0))
    xy = np.stack([np.interp(at, arc, dense[:, j]) for j in (0, 1)], -1)
    last, out = 0.0, np.zeros(frames)
    for f in range(frames):
        if len(step) and moving[k[f]]:
            last = heading[k[f]]
        out[f] = last
    return xy, out


def _resample(path: np.ndarray, step: float) -> np.ndarray:
    """Points [K', 2] every ``step`` along a polyline (its end included)."""
    if len(path) < 2:
        return path.astype(np.float64)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    at = np.append(np.arange(0.0, arc[-1], step), arc[-1])
    return np.stack([np.interp(at, arc, path[:, j]) for j in (0, 1)], -1)


def look_around(
    xy: np.ndarray, heading: np.ndarray, height: float, bob: float, phases: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Eyes [F, 3] and viewing directions [F, 3] (unit) of the F frames (module doc)."""
    k = np.arange(len(xy))
    yaw = heading + math.radians(50.0) * np.sin(2 * math.pi * k / 10 + phases[0])
    pitch = math.radians(-20.0) + math.radians(12.0) * np.sin(2 * math.pi * k / 14 + phases[1])
    z = height + bob * np.sin(2 * math.pi * k / 18 + phases[2])
    look = np.stack([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)], -1)
    return np.concatenate([xy, z[:, None]], -1), look


def clearances(points: np.ndarray, prims: list[Primitive]) -> np.ndarray:
    """Exact distance [K] from each point to the nearest primitive (0 inside one).

    Box: ``|max(lo − p, p − hi, 0)|``; sphere: ``max(|p − c| − r, 0)``; cylinder:
    ``|(max(|p_xy − c_xy| − r, 0), max(|p_z − c_z| − h, 0))|``.
    """
    points = np.asarray(points, dtype=np.float64)
    best = np.full(len(points), np.inf)
    for p in prims:
        c = np.asarray(p.center)
        if p.kind == "box":
            lo, hi = p.bounds()
            d = np.linalg.norm(np.maximum(np.maximum(lo - points, points - hi), 0.0), axis=1)
        elif p.kind == "sphere":
            d = np.maximum(np.linalg.norm(points - c, axis=1) - p.size[0], 0.0)
        else:
            radial = np.maximum(np.linalg.norm(points[:, :2] - c[:2], axis=1) - p.size[0], 0.0)
            d = np.hypot(radial, np.maximum(np.abs(points[:, 2] - c[2]) - p.size[1], 0.0))
        best = np.minimum(best, d)
    return best
