"""Neighbour exchange: the one place where bytes cross between agents, and where they are counted.

An algorithm flattens what it sends into one contiguous 1-D buffer and calls
``exchange(buf, round, peers)``; it gets back each peer's buffer of the same round (a synchronous
snapshot). ``peers`` are the links up in that round (``comm.schedule``), a subset of the graph's
neighbours that both ends of every link agree on. Two implementations share these semantics:

- :class:`GlooExchange`: real processes, torch.distributed point-to-point messages.
- :class:`LoopbackHub`: K agents as threads of one process, for tests and simulation.
"""

# Shapes: P flat buffer elements, K neighbours of this agent

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch
import torch.distributed as dist

from ddnerf.comm.topology import Graph


@dataclass
class ByteLedger:
    """Bytes this agent sent to and received from its neighbours.

    Attributes:
        sent: Total bytes sent, summed over neighbours and calls.
        received: Total bytes received.
        seconds: Total wall-clock seconds spent inside ``exchange``.
        per_round: One ``(round, sent, received)`` entry per exchange call, in call order.
    """

    sent: int = 0
    received: int = 0
    seconds: float = 0.0
    per_round: list[tuple[int, int, int]] = field(default_factory=list)

    def record(self, round: int, sent: int, received: int, seconds: float = 0.0) -> None:
        """Adds one exchange call to the totals and to ``per_round``."""
        self.sent += sent
        self.received += received
        self.seconds += seconds
        self.per_round.append((round, sent, received))

    def by_round(self) -> dict[int, tuple[int, int]]:
        """``{round: (sent, received)}``, summing calls that share a round (e.g. DSGT's x and y)."""
        out: dict[int, tuple[int, int]] = {}
        for r, s, v in self.per_round:
            s0, v0 = out.get(r, (0, 0))
            out[r] = (s0 + s, v0 + v)
        return out


def _check_buffer(buf: torch.Tensor) -> None:
    if buf.dim() != 1 or not buf.is_contiguous():
        raise ValueError(
            f"exchange buffer must be 1-D and contiguous, got shape {tuple(buf.shape)} "
            f"(contiguous={buf.is_contiguous()})"
        )


def _nbytes(t: torch.Tensor) -> int:
    return t.numel() * t.element_size()


class Exchange(ABC):
    """One agent's link to its neighbours.

    Attributes:
        graph: The communication graph.
        rank: This agent's node in ``graph``.
        neighbors: Sorted neighbour ranks.
        ledger: Bytes sent and received so far.
    """

    def __init__(self, graph: Graph, rank: int) -> None:
        if not 0 <= rank < graph.n:
            raise ValueError(f"rank={rank} is not a node of a graph with n={graph.n}")
        self.graph = graph
        self.rank = rank
        self.neighbors = graph.neighbors(rank)
        self.ledger = ByteLedger()

    def exchange(
        self, buf: torch.Tensor, round: int, peers: list[int] | None = None
    ) -> dict[int, torch.Tensor]:
        """Sends ``buf`` (P,) to every peer and returns each peer's (P,) buffer.

        Synchronous snapshot: every agent sends its round-``round`` value and receives the
        peers' round-``round`` values; all peers must pass buffers of the same size and dtype.
        Counts ``P * element_size`` bytes per peer as sent and the same per peer as received.
        An agent without peers returns ``{}`` and records zeros.

        Args:
            buf: Flat contiguous 1-D buffer; it is not modified.
            round: Round index, recorded in the ledger.
            peers: The neighbours to talk to this round (default: all of them). Each end of a
                link must name the other, or both wait forever.

        Returns:
            ``{peer rank: tensor}``, tensors on ``buf``'s device. See the implementation
            for how long they stay valid.

        Raises:
            ValueError: a peer that is not a neighbour in the graph.

        Note:
            Blocks until every peer has made the matching call.
        """
        _check_buffer(buf)
        peers = self.neighbors if peers is None else sorted(peers)
        strangers = set(peers) - set(self.neighbors)
        if strangers:
            raise ValueError(
                f"agent {self.rank} was asked to exchange with {sorted(strangers)}, which are "
                f"not its neighbours {self.neighbors}"
            )
        start = time.perf_counter()
        received = self._exchange(buf, peers)
        self.ledger.record(
            round,
            sent=_nbytes(buf) * len(received),
            received=sum(_nbytes(t) for t in received.values()),
            seconds=time.perf_counter() - start,
        )
        return received

    @abstractmethod
    def _exchange(self, buf: torch.Tensor, peers: list[int]) -> dict[int, torch.Tensor]:
        """Moves the buffers to and from ``peers`` (possibly none)."""


class GlooExchange(Exchange):
    """Neighbour exchange over the current torch.distributed group, point to point.

    Each call posts one ``isend`` of ``buf`` and one ``irecv`` per neighbour in a single
    ``batch_isend_irecv`` and waits for all of them; no collective is involved. Receive buffers
    are preallocated per (size, dtype) and alternate between two sets: the tensors returned by
    one call stay valid through the next call and may be overwritten by the call after that
    (the second later call with the same size and dtype); clone them to keep them longer.
    CUDA buffers are staged through host memory, as gloo sends from host memory.

    Note:
        The constructor is a barrier over the whole group (every rank must construct its
        exchange), so that the first batched point-to-point call never runs with only part of
        the group set up.
    """

    def __init__(self, graph: Graph, rank: int | None = None) -> None:
        if not dist.is_initialized():
            raise RuntimeError("GlooExchange needs an initialised process group (ddnerf.comm.dist)")
        rank = dist.get_rank() if rank is None else rank
        if graph.n != dist.get_world_size() or rank != dist.get_rank():
            raise ValueError(
                f"graph has n={graph.n} nodes and rank={rank}, but the process group has "
                f"world_size={dist.get_world_size()} and rank={dist.get_rank()}"
            )
        super().__init__(graph, rank)
        self._buffers: dict[tuple[int, torch.dtype], list[dict[int, torch.Tensor]]] = {}
        self._turn: dict[tuple[int, torch.dtype], int] = {}
        dist.barrier()

    def _recv_buffers(self, numel: int, dtype: torch.dtype) -> dict[int, torch.Tensor]:
        key = (numel, dtype)
        if key not in self._buffers:
            self._buffers[key] = [
                {j: torch.empty(numel, dtype=dtype) for j in self.neighbors} for _ in range(2)
            ]
            self._turn[key] = 0
        self._turn[key] ^= 1
        return self._buffers[key][self._turn[key]]

    def _exchange(self, buf: torch.Tensor, peers: list[int]) -> dict[int, torch.Tensor]:
        if not peers:
            return {}
        send = buf.detach().cpu()
        recv = self._recv_buffers(send.numel(), send.dtype)
        ops = [dist.P2POp(dist.isend, send, j) for j in peers]
        ops += [dist.P2POp(dist.irecv, recv[j], j) for j in peers]
        for work in dist.batch_isend_irecv(ops):
            work.wait()
        return {j: recv[j].to(buf.device) for j in peers}


class LoopbackExchange(Exchange):
    """One agent's end of a :class:`LoopbackHub`; returned tensors are its own clones."""

    def __init__(self, hub: LoopbackHub, rank: int) -> None:
        super().__init__(hub.graph, rank)
        self._hub = hub

    def _exchange(self, buf: torch.Tensor, peers: list[int]) -> dict[int, torch.Tensor]:
        return self._hub._swap(self.rank, buf, peers)


class LoopbackHub:
    """In-process exchange among ``graph.n`` agents that run as threads.

    Same semantics as :class:`GlooExchange`: each agent posts a clone of its buffer, all wait at
    a barrier, each reads (clones) its peers' posts, and all wait at a second barrier so
    that no post is replaced before everyone has read it. Every agent of the graph must call
    ``exchange`` the same number of times, with or without peers that round.
    A failing agent breaks the barriers, so the others raise instead of waiting forever.

    Args:
        graph: The communication graph.
        timeout_s: How long an agent waits for the others at a barrier, seconds.
    """

    def __init__(self, graph: Graph, timeout_s: float = 60.0) -> None:
        self.graph = graph
        self._barrier = threading.Barrier(graph.n, timeout=timeout_s)
        self._posts: dict[int, torch.Tensor] = {}

    def exchange_for(self, rank: int) -> Exchange:
        """The exchange of agent ``rank``; create one per agent and use it from one thread."""
        return LoopbackExchange(self, rank)

    def _swap(self, rank: int, buf: torch.Tensor, peers: list[int]) -> dict[int, torch.Tensor]:
        try:
            self._posts[rank] = buf.detach().clone()
            self._barrier.wait()
            out = {}
            for j in peers:
                post = self._posts[j]
                if post.shape != buf.shape or post.dtype != buf.dtype:
                    raise ValueError(
                        f"agent {rank} sends {tuple(buf.shape)} {buf.dtype} but neighbour {j} "
                        f"sends {tuple(post.shape)} {post.dtype}"
                    )
                out[j] = post.clone().to(buf.device)
            self._barrier.wait()
            return out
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
