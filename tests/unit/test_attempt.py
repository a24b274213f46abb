"""The group-wide attempt id: every rank agrees on it, whatever each machine's restart count."""

from __future__ import annotations

import threading
import time

import torch.distributed as dist

from ddnerf.comm import PeerTimeout
from ddnerf.comm.rendezvous import agree_attempt


def attempt(store, ranks, world: int = 3, timeout_s: float = 20.0, delays=None) -> dict:
    """One attempt: the given ranks start as threads (rank r after ``delays[r]`` s); returns
    ``{rank: attempt id or the one-line error}``."""
    got = {}

    def one(r: int) -> None:
        time.sleep((delays or {}).get(r, 0.0))
        try:
            got[r] = agree_attempt(store, r, world, timeout_s)
        except PeerTimeout as e:
            got[r] = str(e)

    threads = [threading.Thread(target=one, args=(r,)) for r in ranks]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return got


def test_every_attempt_gets_one_number_on_every_rank_in_any_start_order():
    store = dist.HashStore()
    orders = [{0: 0.3}, {1: 0.3, 2: 0.3}, {2: 0.2}]  # rank 0 last, first, in between
    for n, delays in enumerate(orders, start=1):
        assert attempt(store, [0, 1, 2], delays=delays) == {0: n, 1: n, 2: n}


def test_a_rank_that_died_before_it_joined_catches_up_in_the_next_attempt():
    """Attempt 2 breaks before rank 2 joins (its process died at start). In attempt 3 rank 2
    starts first and takes generation 2, left over; once rank 0 opens 3, all agree on 3."""
    store = dist.HashStore()
    assert attempt(store, [0, 1, 2]) == {0: 1, 1: 1, 2: 1}
    broken = attempt(store, [0, 1], timeout_s=0.5)
    assert broken[0] == (
        "agent 0: agent 2 did not reach the agreement on the group's attempt within 0.5 s"
    )
    assert attempt(store, [0, 1, 2], delays={0: 0.5, 1: 0.5}) == {0: 3, 1: 3, 2: 3}
