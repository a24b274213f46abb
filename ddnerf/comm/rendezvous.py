"""Where the ranks of a group meet through a store: the attempt every rank agrees on under
torchrun, a value agreed before any group exists, and the polling both rest on.

Nothing here sends an algorithm's values: those cross in ``ddnerf.comm.exchange`` only.
"""

from __future__ import annotations

import os
import time
from datetime import timedelta

import torch.distributed as dist

from ddnerf.comm.errors import PeerTimeout


def group_size() -> int:
    """The group's size; 1 without a group."""
    return dist.get_world_size() if dist.is_initialized() else 1


def group_rank() -> int:
    """This process's rank in the group; 0 without a group."""
    return dist.get_rank() if dist.is_initialized() else 0


def attempt_store(timeout: timedelta) -> dist.Store | None:
    """Under torchrun, torchrun's own store with a prefix for this attempt of the group.

    torchrun keeps one store for every attempt of a job; without a prefix, the ranks of a
    restarted group can read the addresses the killed group left there and fail to connect.
    The attempt is agreed by the whole group through the store (:func:`agree_attempt`), not
    taken from torchrun's restart count, which differs between machines when only one
    machine's agents failed (pytorch/pytorch#135712). None when torchrun does not share its
    store (plain ``env://``).
    """
    if os.environ.get("TORCHELASTIC_USE_AGENT_STORE") != "True":
        return None
    store = dist.TCPStore(
        os.environ["MASTER_ADDR"], int(os.environ["MASTER_PORT"]), is_master=False,
        timeout=timeout,
    )
    rank, world = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    attempt = agree_attempt(store, rank, world, timeout.total_seconds())
    return dist.PrefixStore(f"ddnerf/attempt-{attempt}", store)


AGREEMENT = "the agreement on the group's attempt"


def agree_attempt(store: dist.Store, rank: int, world: int, timeout_s: float) -> int:
    """The group-wide number of this attempt (1, 2, ...), the same on every rank.

    Relies on what torchrun guarantees: a new attempt's processes start only after every
    process of the attempt before stopped, on every machine. Rank 0 opens generation
    ``G = ++ddnerf/generation``, waits until every other rank joined G, and marks G ready.
    Rank r waits for a generation newer than the last one it joined (a count kept in the
    store), joins it and waits until it is ready. If meanwhile a newer one opens, the one it
    joined was left over from an attempt whose rank 0 is gone (the new rank 0 had not opened
    its own yet): it joins the newer one.

    Raises:
        PeerTimeout: the group did not agree within ``timeout_s`` (naming the missing ranks).
    """
    deadline = time.monotonic() + timeout_s

    def current() -> int:
        return int(store.add("ddnerf/generation", 0))

    def joined(gen: int, r: int) -> str:
        return f"ddnerf/generation-{gen}/joined/{r}"

    if rank == 0:
        gen = int(store.add("ddnerf/generation", 1))
        others = range(1, world)
        missing = lambda: [r for r in others if not store.check([joined(gen, r)])]  # noqa: E731
        poll_store(lambda: not missing(), deadline, timeout_s, missing, rank, AGREEMENT)
        store.set(f"ddnerf/generation-{gen}/ready", "1")
        return gen

    def ready(gen: int) -> bool:
        return store.check([f"ddnerf/generation-{gen}/ready"])

    last = int(store.add(f"ddnerf/last-joined/{rank}", 0))
    while True:
        newer = lambda seen=last: current() > seen  # noqa: E731
        poll_store(newer, deadline, timeout_s, lambda: [0], rank, AGREEMENT)
        gen = current()
        store.add(f"ddnerf/last-joined/{rank}", gen - last)
        last = gen
        store.set(joined(gen, rank), "1")
        settled = lambda g=gen: ready(g) or current() > g  # noqa: E731
        poll_store(settled, deadline, timeout_s, lambda: [0], rank, AGREEMENT)
        if ready(gen):
            return gen


def poll_store(
    ready, deadline: float, timeout_s: float, missing, rank: int, what: str, hint: str = ""
) -> None:
    """Polls ``ready()`` (1 ms, doubling to 50 ms) until it holds; past ``deadline`` raises
    PeerTimeout: ``agent <rank>: <missing()> did not reach <what> within <timeout_s> s<hint>``."""
    pause = 0.001
    while not ready():
        if time.monotonic() > deadline:
            who = missing()
            raise PeerTimeout(
                f"agent {rank}: {name_agents(who)} did not reach {what} within {timeout_s:g} s"
                + hint,
                who[0] if who else -1,
            )
        time.sleep(pause)
        pause = min(2 * pause, 0.05)


def name_agents(ranks: list[int]) -> str:
    """``agent 2`` or ``agents 1, 2``."""
    return ("agent " if len(ranks) == 1 else "agents ") + ", ".join(map(str, ranks))


def agree_under_torchrun(key: str, proposal: str, timeout_s: float = 300.0) -> str:
    """The first proposal made for ``key`` in torchrun's own store, returned on every rank.

    Needs no process group, so it can run before one exists (e.g. to agree on an output
    folder). Rank 0 proposes; the first value stored wins, so a restarted group reads the same
    value again. Other ranks block until it is there.
    """
    store = dist.TCPStore(
        os.environ["MASTER_ADDR"],
        int(os.environ["MASTER_PORT"]),
        is_master=False,
        timeout=timedelta(seconds=timeout_s),
    )
    if int(os.environ.get("RANK", "0")) == 0:
        store.compare_set(key, "", proposal)
    return store.get(key).decode()
