"""What the round loop hands a recorder, computed from the objects it already has.

# Shapes: N views, n agents.

These small functions turn a run's ``Views``, ``FrameStream``, ``CommSchedule`` and
``ByteLedger`` into the recorder's arguments, so the loop makes one call per event.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ddnerf.record.base import Link, Recorder


def arrivals(stream: Any, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(frame indices, segment of each) that arrive in round k of a ``data.stream.FrameStream``.

    Online, segment (a, b) receives frames ``a + F k .. a + F (k + 1) - 1`` (clipped to b) in
    round k; offline every frame arrives in round 0. The segment index is the robot for the
    centralised server (which holds every robot's segment) and 0 for an agent (its own).
    """
    idx, seg = [], []
    for s, (a, b) in enumerate(stream.segments):
        if stream.online:
            lo, hi = min(b, a + stream.per_round * k), min(b, a + stream.per_round * (k + 1))
        else:
            lo, hi = (a, b) if k == 0 else (a, a)
        idx.append(np.arange(lo, hi))
        seg.append(np.full(hi - lo, s))
    return np.concatenate(idx).astype(np.int64), np.concatenate(seg).astype(np.int64)


def record_frames(
    recorder: Recorder,
    k: int,
    views: Any,
    indices: Sequence[int],
    agents: Sequence[int] | int,
) -> None:
    """``recorder.frame`` for each view ``views[indices[m]]`` of ``data.views.Views``, taken by
    agent ``agents[m]`` (or one agent for all)."""
    owners = np.broadcast_to(np.asarray(agents), (len(indices),))
    for n, agent in zip(indices, owners):
        n = int(n)
        depth = None if views.depths is None else views.depths[n]
        recorder.frame(
            k, int(agent), views.names[n], views.poses[n], views.camera(n), views.images[n], depth
        )


def round_links(schedule: Any, k: int) -> tuple[list[Link], list[Link]]:
    """(up, down) links of round k of a ``comm.schedule.CommSchedule``.

    Up: the round's graph. Down: the other links the topology has (for moving robots, every
    link ever possible that is not up: out of range or dropped). No link is up in a round in
    which agents do not communicate (``comm.every``)."""
    possible = sorted(tuple(e) for e in schedule.potential.edges)
    up = sorted(tuple(e) for e in schedule.graph(k).edges) if schedule.communicates(k) else []
    taken = set(up)
    return up, [e for e in possible if e not in taken]


def sent_per_link(ledger: Any, schedule: Any, k: int, rank: int) -> dict[Link, int]:
    """``{(rank, j): bytes}`` this agent sent to each neighbour j in round k.

    The ``comm.ledger.ByteLedger`` counts what an agent sent in a round over all its
    neighbours; it is split evenly over the round's neighbours, which is exact when every
    message of the round has the same size (every codec sends the same size to each
    neighbour). Empty in a round without exchange, and until round k's exchange has finished
    (under ``comm.overlap`` that is in round k + 1).
    """
    peers = schedule.peers(k, rank) if schedule.communicates(k) else []
    recent = ledger.per_round[-8:]  # a round's calls (DSGT: two) are among the newest
    sent = sum(s for r, s, _ in recent if r == k)
    if not peers or not sent:
        return {}
    return {(rank, j): sent // len(peers) for j in peers}


def uniform_link_bytes(up: Sequence[Link], message_bytes: int) -> dict[Link, int]:
    """``message_bytes`` over each direction of every up link: what every link carries when
    each message has the same size (no compression that depends on the link)."""
    return {e: int(message_bytes) for i, j in up for e in ((i, j), (j, i))}


def robot_positions(schedule: Any, k: int) -> np.ndarray | None:
    """[n, 3] positions of moving robots in round k (``topology=proximity``), else None."""
    robots = getattr(schedule, "robots", None)
    if robots is None:
        return None
    return np.asarray(robots.positions(k), dtype=np.float64)
