"""Splitting training views among agents, and choosing sparse view subsets.

# Shapes: N views, A agents, K selected views.

Every partition returns A disjoint, non-empty, ascending index arrays that together
cover ``0..N-1``, with sizes that differ by at most one.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ddnerf.data.views import Views


def _check(poses: np.ndarray, n_agents: int) -> int:
    """Validate the arguments shared by every partition; returns N."""
    if poses.ndim != 3 or poses.shape[1:] not in ((4, 4), (3, 4)):
        raise ValueError(f"poses must have shape [N, 4, 4] or [N, 3, 4], got {poses.shape}")
    n_views = poses.shape[0]
    if n_agents < 1:
        raise ValueError(f"n_agents must be >= 1, got {n_agents}")
    if n_agents > n_views:
        raise ValueError(f"n_agents={n_agents} exceeds the number of views {n_views}")
    return n_views


def interleave(poses: np.ndarray, n_agents: int) -> list[np.ndarray]:
    """View v goes to agent ``v mod A``."""
    n_views = _check(poses, n_agents)
    return [np.arange(a, n_views, n_agents) for a in range(n_agents)]


def contiguous(poses: np.ndarray, n_agents: int) -> list[np.ndarray]:
    """Consecutive chunks of the view order (a robot's trajectory), equal counts ±1."""
    n_views = _check(poses, n_agents)
    return list(np.array_split(np.arange(n_views), n_agents))


def camera_azimuths(poses: np.ndarray) -> np.ndarray:
    """Azimuth of each camera centre around the mean centre, in the world x-y plane (z up).

    ``φ_v = atan2(y_v − ȳ, x_v − x̄)`` in (−π, π].
    """
    centers = poses[:, :3, 3].astype(np.float64)
    rel = centers - centers.mean(0)
    return np.arctan2(rel[:, 1], rel[:, 0])


def spatial(poses: np.ndarray, n_agents: int) -> list[np.ndarray]:
    """Each agent gets one arc of camera azimuths (``camera_azimuths``), equal counts ±1.

    Views are ordered by azimuth starting just after the largest angular gap between
    neighbouring cameras (the first such gap on ties), then cut into A consecutive
    sectors. Starting at the gap makes the cut independent of where azimuth 0 happens
    to lie, and keeps a sector from straddling the emptiest part of the circle.
    """
    _check(poses, n_agents)
    phi = camera_azimuths(poses)
    order = np.argsort(phi, kind="stable")
    sorted_phi = phi[order]
    gaps = np.diff(np.append(sorted_phi, sorted_phi[0] + 2.0 * np.pi))
    # Rounding makes near-equal gaps (an even ring) tie exactly, so the first one wins.
    start = (int(np.argmax(np.round(gaps, 9))) + 1) % len(order)
    ring = np.roll(order, -start)
    return [np.sort(chunk) for chunk in np.array_split(ring, n_agents)]


PARTITIONS: dict[str, Callable[[np.ndarray, int], list[np.ndarray]]] = {
    "interleave": interleave,
    "contiguous": contiguous,
    "spatial": spatial,
}


def partition_views(poses: np.ndarray, n_agents: int, mode: str) -> list[np.ndarray]:
    """Split views among ``n_agents`` agents with the partition named ``mode``.

    Args:
        poses: float [N, 4, 4] camera-to-world matrices, in view order.
        n_agents: number of agents A, 1 <= A <= N.
        mode: a key of ``PARTITIONS``: "interleave", "contiguous" or "spatial".

    Returns:
        A int64 index arrays into the N views: disjoint, covering, none empty.

    Raises:
        ValueError: unknown mode, A < 1 or A > N.
    """
    if mode not in PARTITIONS:
        raise ValueError(f"unknown partition mode {mode!r}; valid: {sorted(PARTITIONS)}")
    return [np.asarray(p, dtype=np.int64) for p in PARTITIONS[mode](np.asarray(poses), n_agents)]


def hold_out(count: int, every: int) -> tuple[np.ndarray, np.ndarray]:
    """(train, test) indices of ``count`` images when every ``every``-th one (0, k, 2k, ...) is
    a test view: the LLFF custom, with k = 8.

    Raises:
        ValueError: ``every`` < 2.
    """
    if every < 2:
        raise ValueError(f"hold_every={every} must be >= 2")
    idx = np.arange(count)
    return idx[idx % every != 0], idx[::every]


def select_views(poses: np.ndarray, num_views: int) -> np.ndarray:
    """Choose ``num_views`` well-spread views by farthest-point sampling of camera centres.

    Start from the view whose centre is nearest the mean centre (the middle of the rig:
    the top view of an orbit, the central one of a forward-facing set), then repeatedly
    add ``argmax_{v ∉ S} min_{s ∈ S} |c_v − c_s|``. Ties go to the lowest index, so the result
    depends only on the poses.

    Args:
        poses: float [N, 4, 4] camera-to-world matrices.
        num_views: K, 1 <= K <= N.

    Returns:
        int64 [K] ascending view indices.

    Raises:
        ValueError: K < 1 or K > N.
    """
    centers = np.asarray(poses)[:, :3, 3].astype(np.float64)
    n_views = len(centers)
    if not 1 <= num_views <= n_views:
        raise ValueError(
            f"num_views must be in [1, {n_views}] (the number of views), got {num_views}"
        )
    # Rounding lets distances equal up to float noise tie, so the lowest index wins.
    first = int(np.argmin(np.round(np.linalg.norm(centers - centers.mean(0), axis=1), 9)))
    chosen = [first]
    dist = np.linalg.norm(centers - centers[first], axis=1)
    dist[first] = -np.inf
    for _ in range(num_views - 1):
        nxt = int(np.argmax(np.round(dist, 9)))
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(centers - centers[nxt], axis=1))
        dist[chosen] = -np.inf
    return np.sort(np.asarray(chosen, dtype=np.int64))


def agent_parts(views: Views, n_agents: int, mode: str) -> list[np.ndarray]:
    """The views each of ``n_agents`` agents holds: with several recordings (``views.source``,
    e.g. one bag per robot), agent b holds recording b's; otherwise ``partition_views``.

    Raises:
        ValueError: the recordings are not one per agent.
    """
    sources = None if views.source is None else np.unique(views.source)
    if sources is None or len(sources) < 2 or n_agents == 1:  # one agent holds them all
        return partition_views(views.poses, n_agents, mode)
    if len(sources) != n_agents:
        raise ValueError(
            f"the dataset holds {len(sources)} recordings (one per agent) but the team has "
            f"{n_agents} agents: set agents={len(sources)}"
        )
    return [np.flatnonzero(views.source == s).astype(np.int64) for s in sources]
