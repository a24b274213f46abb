"""The neighbour exchange among K agents that run as threads of one process: for tests and
simulation, with the semantics of the gloo exchange (``ddnerf.comm.gloo``)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import torch

from ddnerf.comm.exchange import Exchange
from ddnerf.comm.message import Arrival
from ddnerf.comm.topology import Graph


class LoopbackExchange(Exchange):
    """One agent's end of a :class:`LoopbackHub`; returned tensors are its own clones."""

    def __init__(self, hub: LoopbackHub, rank: int) -> None:
        super().__init__(hub.graph, rank)
        self._hub = hub

    def _start(
        self, out: dict[int, torch.Tensor], round: int, tags: dict[int, bytes] | None
    ) -> Any:
        self._hub._post(self.rank, out, round, tags)
        return out

    def _finish(self, handle: Any) -> tuple[dict[int, Arrival], float]:
        t0 = time.perf_counter()
        got = self._hub._collect(self.rank, handle)
        return got, time.perf_counter() - t0


class LoopbackHub:
    """In-process exchange among ``graph.n`` agents that run as threads.

    Same semantics as :class:`GlooExchange`: each agent posts a clone of what it sends to each
    peer (``start``), all wait at a barrier (``finish``), each reads (clones) its peers' posts,
    and all wait at a second barrier so that no post is replaced before everyone has read it.
    Every agent of the graph must call ``exchange`` the same number of times, with or without
    peers that round.
    A failing agent breaks the barriers, so the others raise instead of waiting forever.

    Args:
        graph: The communication graph.
        timeout_s: How long an agent waits for the others at a barrier, seconds.
    """

    def __init__(self, graph: Graph, timeout_s: float = 60.0) -> None:
        self.graph = graph
        self._barrier = threading.Barrier(graph.n, timeout=timeout_s)
        self._posts: dict[tuple[int, int], Arrival] = {}

    def exchange_for(self, rank: int) -> Exchange:
        """The exchange of agent ``rank``; create one per agent and use it from one thread."""
        return LoopbackExchange(self, rank)

    def _post(
        self,
        rank: int,
        out: dict[int, torch.Tensor],
        round: int,
        tags: dict[int, bytes] | None = None,
    ) -> None:
        try:
            for j, t in out.items():
                tag = None if tags is None else tags[j]
                self._posts[(rank, j)] = (round, t.detach().clone(), tag)
        except BaseException:
            self._barrier.abort()
            raise

    def _collect(self, rank: int, out: dict[int, torch.Tensor]) -> dict[int, Arrival]:
        try:
            self._barrier.wait()
            got = {}
            for j, t in out.items():
                sent_round, post, tag = self._posts[(j, rank)]
                got[j] = (sent_round, post.clone().to(t.device), tag)
            self._barrier.wait()
            return got
        except BaseException:
            self._barrier.abort()
            raise

    def run(self, fn: Callable[..., Any], *args: Any) -> list[Any]:
        """Runs ``fn(exchange, *args)`` for every agent, one thread each; results by rank.

        Raises:
            RuntimeError: some agent raised; chained to the first (lowest-rank) error that is
                not a broken barrier.
        """
        results: list[Any] = [None] * self.graph.n
        errors: list[BaseException | None] = [None] * self.graph.n
        self._barrier.reset()

        def target(rank: int) -> None:
            try:
                results[rank] = fn(self.exchange_for(rank), *args)
            except BaseException as err:
                errors[rank] = err
                self._barrier.abort()

        threads = [threading.Thread(target=target, args=(r,)) for r in range(self.graph.n)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        failed = [e for e in errors if e is not None]
        if failed:
            real = [e for e in failed if not isinstance(e, threading.BrokenBarrierError)]
            first = (real or failed)[0]
            raise RuntimeError(f"{len(failed)} of {self.graph.n} loopback agents failed") from first
        return results
