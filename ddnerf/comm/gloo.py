"""The neighbour exchange between processes: torch.distributed point-to-point messages over
the gloo group (``ddnerf.comm.dist``)."""

# Shapes: P flat buffer elements, K neighbours of this agent

from __future__ import annotations

import time
from datetime import timedelta
from typing import Any

import torch
import torch.distributed as dist

from ddnerf.comm import auth
from ddnerf.comm.checkin import authenticate
from ddnerf.comm.errors import PeerError, PeerLost, PeerRefused, PeerTimeout
from ddnerf.comm.exchange import Exchange
from ddnerf.comm.message import DTYPES, FORMAT, Arrival
from ddnerf.comm.schedule import CommConfig
from ddnerf.comm.topology import Graph


def to_host(t: torch.Tensor) -> torch.Tensor:
    """``t`` in host memory for gloo: itself when it is already there, else a copy into pinned
    (page-locked) memory, which the GPU copies to directly. Bytes and values are unchanged."""
    if t.device.type == "cpu":
        return t.detach()
    host = torch.empty(t.shape, dtype=t.dtype, pin_memory=True)
    return host.copy_(t.detach())


def host_empty(numel: int, dtype: torch.dtype, pinned: bool) -> torch.Tensor:
    """An uninitialised host buffer for a received payload, pinned when it goes on to a GPU."""
    return torch.empty(numel, dtype=dtype, pin_memory=pinned)


class GlooExchange(Exchange):
    """Neighbour exchange over the current torch.distributed group, point to point.

    Each call posts, per peer, an ``isend`` of the header and of the payload and an ``irecv``
    of the peer's header; once a header arrives, an ``irecv`` of the payload it announces (gloo
    has no batched point-to-point, so the ops are posted one by one). No collective is
    involved. Receive buffers of the expected size and dtype are preallocated and alternate
    between two sets: the tensors returned by one call stay valid through the next call and may
    be overwritten by the call after that; clone them to keep them longer. CUDA buffers are
    staged through host memory, as gloo sends from host memory.

    Args:
        graph: The communication graph (its size must be the group's).
        rank: This process's rank (default: the group's).
        timeout_s: How long a call waits for any peer, seconds; None waits as long as the
            process group's own timeout.

    Note:
        The constructor is a barrier over the whole group (every rank must construct its
        exchange), so that the first batched point-to-point call never runs with only part of
        the group set up.
    """

    HEADER_TAG, PAYLOAD_TAG = 1, 2
    MAX_GROWTH = 4  # a header announcing more than 4x the expected bytes is unreadable

    def __init__(
        self, graph: Graph, rank: int | None = None, timeout_s: float | None = None
    ) -> None:
        if not dist.is_initialized():
            raise RuntimeError("GlooExchange needs an initialised process group (ddnerf.comm.dist)")
        rank = dist.get_rank() if rank is None else rank
        if graph.n != dist.get_world_size() or rank != dist.get_rank():
            raise ValueError(
                f"graph has n={graph.n} nodes and rank={rank}, but the process group has "
                f"world_size={dist.get_world_size()} and rank={dist.get_rank()}"
            )
        super().__init__(graph, rank)
        self.timeout_s = timeout_s
        self._buffers: dict[tuple[int, torch.dtype], list[dict[int, torch.Tensor]]] = {}
        self._turn: dict[tuple[int, torch.dtype], int] = {}
        dist.barrier()

    def configure(self, comm: CommConfig) -> None:
        """As :meth:`Exchange.configure`; with a key, also proves to the whole group that this
        agent holds it and checks that every other rank does (``checkin.authenticate``).

        Raises:
            PeerRefused: this agent's key file cannot be used, or a rank has no key or another.
            PeerTimeout: a rank did not take part in the key check within ``comm.timeout_s``.

        Note:
            Blocks until every rank with a key has called it.
        """
        try:
            super().configure(comm)
        except PeerRefused:
            authenticate(None, comm.timeout_s)  # the others learn at once: no key here
            raise
        authenticate(self.auth, comm.timeout_s)

    def _recv_buffers(
        self, numel: int, dtype: torch.dtype, pinned: bool = False
    ) -> dict[int, torch.Tensor]:
        key = (numel, dtype)
        if key not in self._buffers:
            self._buffers[key] = [
                {j: host_empty(numel, dtype, pinned) for j in self.neighbors} for _ in range(2)
            ]
            self._turn[key] = 0
        self._turn[key] ^= 1
        return self._buffers[key][self._turn[key]]

    def _start(
        self, out: dict[int, torch.Tensor], round: int, tags: dict[int, bytes] | None
    ) -> Any:
        send = {j: to_host(t) for j, t in out.items()}
        head_len = 4 + (auth.TAG_BYTES // 8 if self.auth is not None else 0)
        heads = {j: torch.empty(head_len, dtype=torch.int64) for j in send}
        send_works = []
        for j, t in send.items():
            head = torch.tensor([FORMAT, round, t.numel(), DTYPES.index(t.dtype)])
            if tags is not None:  # the tag rides in the header, as four more int64
                head = torch.cat([head, torch.frombuffer(bytearray(tags[j]), dtype=torch.int64)])
            send_works.append((j, self._post(dist.isend, head, j, self.HEADER_TAG, round)))
            send_works.append((j, self._post(dist.isend, t, j, self.PAYLOAD_TAG, round)))
        works = {j: self._post(dist.irecv, heads[j], j, self.HEADER_TAG, round) for j in send}
        return round, out, heads, works, send_works

    def _finish(self, handle: Any) -> tuple[dict[int, Arrival], float]:
        round, out, heads, works, send_works = handle
        if not out:
            return {}, 0.0
        deadline = None if self.timeout_s is None else time.monotonic() + self.timeout_s
        waited = 0.0
        for j, work in works.items():
            waited += self._wait(work, j, round, deadline)
        # the expected shape is what this agent sends itself (the same for every peer unless
        # a fault injection tampers with it)
        own = next(iter(out.values()))
        # variable-length wires are received into new tensors: a buffer per length would pile up
        pinned = own.device.type == "cuda"
        fixed = not self.variable_wires
        expected = self._recv_buffers(own.numel(), own.dtype, pinned) if fixed else {}
        payloads, works = {}, {}
        for j, head in heads.items():
            numel, dtype = self._read_header(head, j, round, self.longest_wire_bytes(own))
            fits = j in expected and numel == own.numel() and dtype == own.dtype
            payloads[j] = expected[j] if fits else host_empty(numel, dtype, pinned)
            works[j] = self._post(dist.irecv, payloads[j], j, self.PAYLOAD_TAG, round)
        for j, work in works.items():
            waited += self._wait(work, j, round, deadline)
        for j, work in send_works:
            self._wait(work, j, round, deadline)
        got = {}
        for j, payload in payloads.items():
            tag = heads[j][4:].numpy().tobytes() if len(heads[j]) > 4 else None
            got[j] = (int(heads[j][1]), payload.to(own.device), tag)
        return got, waited

    def _read_header(
        self, head: torch.Tensor, peer: int, round: int, expected_bytes: int
    ) -> tuple[int, torch.dtype]:
        """The announced payload (count, dtype). A header that cannot be honoured is fatal:
        the payload that follows it could not be drained."""
        fmt, _, numel, code = (int(v) for v in head[:4])
        readable = fmt == FORMAT and 0 <= code < len(DTYPES) and numel >= 0
        if readable:
            size = numel * torch.tensor([], dtype=DTYPES[code]).element_size()
            readable = size <= self.MAX_GROWTH * max(expected_bytes, 1024)
        if not readable:
            raise PeerError(
                f"agent {self.rank}: neighbour {peer} sent an unreadable message header in "
                f"round {round} (format {fmt:#x}, {numel} values, dtype code {code}); stopping, "
                "as what follows it cannot be read",
                peer,
            )
        return numel, DTYPES[code]

    def _post(self, op, tensor: torch.Tensor, peer: int, tag: int, round: int):
        """Posts one isend or irecv; a connection already closed names the peer."""
        try:
            return op(tensor, peer, tag=tag)
        except RuntimeError:
            raise self._lost(peer, round) from None

    def _lost(self, peer: int, round: int) -> PeerLost:
        return PeerLost(
            f"agent {self.rank}: neighbour {peer} left in round {round}: its connection "
            "closed (it crashed or stopped)",
            peer,
        )

    def _wait(self, work, peer: int, round: int, deadline: float | None) -> float:
        """Waits for one send or receive; returns the seconds it blocked. A timeout or a closed
        connection names the peer."""
        t0 = time.perf_counter()
        try:
            if deadline is None:
                work.wait()
            else:
                work.wait(timedelta(seconds=max(deadline - time.monotonic(), 0.001)))
            return time.perf_counter() - t0
        except RuntimeError as e:
            if "timed out" in str(e).lower():
                raise PeerTimeout(
                    f"agent {self.rank}: neighbour {peer} sent nothing for {self.timeout_s:g} s "
                    f"in round {round} (comm.timeout_s): it stalled or its link is down",
                    peer,
                ) from None
            raise self._lost(peer, round) from None
