"""Neighbour exchange: the one place where bytes cross between agents, and where they are counted.

An algorithm flattens what it sends into one contiguous 1-D buffer and calls
``exchange(buf, round, peers)``; it gets back each peer's buffer of the same round (a synchronous
snapshot). ``peers`` are the links up in that round (``comm.schedule``), a subset of the graph's
neighbours that both ends of every link agree on. ``start`` and ``finish`` split the call in two,
so that an agent can compute while its messages travel (``comm.overlap``). Two implementations
share these semantics:

- :class:`GlooExchange`: real processes, torch.distributed point-to-point messages.
- :class:`LoopbackHub`: K agents as threads of one process, for tests and simulation.

On the way out, each message can be compressed (``comm.compress``, ``ddnerf.comm.codecs``: one
codec per link and direction, so the stateful ones keep both ends in lock step), and delayed as if
it crossed a slow link (``comm.bandwidth_mbps``, ``comm.latency_ms``). A message is a 32-byte
header (format, round, element count, dtype), with a shared key (``comm.secret_file``,
``ddnerf.comm.auth``) a 32-byte HMAC-SHA256 tag, and the payload. A neighbour is not trusted: a
payload whose tag does not verify, of the wrong round, size or dtype, with a non-finite value, or
that its codec cannot decode, is rejected (never returned to the algorithm), logged and
counted in the ledger, and the round goes on as if that link were down. A neighbour that sends
nothing for ``timeout_s`` raises :class:`PeerTimeout`, one whose connection closes raises
:class:`PeerLost`; both name it.
"""

# Shapes: P flat buffer elements, K neighbours of this agent

from __future__ import annotations

import logging
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from datetime import timedelta
from typing import Any

import torch
import torch.distributed as dist

from ddnerf.comm import auth
from ddnerf.comm.codecs import Codec, CodecError, CodecSpec, build_codec
from ddnerf.comm.ledger import ByteLedger
from ddnerf.comm.schedule import CommConfig
from ddnerf.comm.topology import Graph

log = logging.getLogger("ddnerf")

HEADER_BYTES = 32
"""Bytes of a message header: four int64 (format, round, element count, dtype code)."""
FORMAT = 0x64646E01  # "ddn" and the wire-format version, 1
DTYPES: tuple[torch.dtype, ...] = (
    torch.float32, torch.float64, torch.float16, torch.bfloat16,
    torch.int8, torch.uint8, torch.int32, torch.int64,
)
"""Payload dtypes a header can name, by code (the index)."""

FORGED = (
    "its authentication tag does not verify: it was not signed with the team's key "
    "(comm.secret_file) or was altered on the way"
)
"""Why a message whose tag does not verify is rejected."""
Arrival = tuple[int, torch.Tensor, bytes | None]
"""A received message: ``(round its header names, payload, authentication tag or None)``."""
Outgoing = Callable[[int, int, torch.Tensor], torch.Tensor]
"""``(round, peer, wire) -> what is actually sent to peer``; for fault injection (ddnerf.faults)."""


class PeerError(RuntimeError):
    """A neighbour failed the exchange; ``peer`` is its rank. The message is one line."""

    def __init__(self, message: str, peer: int) -> None:
        super().__init__(message)
        self.peer = peer


class PeerTimeout(PeerError):
    """A neighbour sent nothing for ``timeout_s`` seconds: it stalled, or its link did."""


class PeerLost(PeerError):
    """A neighbour's connection closed: it crashed or stopped."""


class PeerRefused(PeerError):
    """A process cannot prove it holds the team's key (``comm.secret_file``), or this agent's
    own key file cannot be used (then ``peer`` is this agent)."""


def message_problem(
    got: torch.Tensor, got_round: int, want_numel: int, want_dtype: torch.dtype, round: int
) -> str | None:
    """Why a received payload must not be used, or None when it is fine.

    Checks, in order: the round it was sent for, its element count, its dtype, and (floating
    point) that every value is finite.
    """
    if got_round != round:
        return f"it is from round {got_round}, not {round}"
    if got.numel() != want_numel:
        return f"it holds {got.numel()} values, not {want_numel}"
    if got.dtype != want_dtype:
        return f"its dtype is {str(got.dtype).removeprefix('torch.')}, not " + str(
            want_dtype
        ).removeprefix("torch.")
    if got.is_floating_point():
        bad = int((~torch.isfinite(got)).sum())
        if bad:
            return f"{bad} of its {got.numel()} values are not finite"
    return None


def link_delay(nbytes: int, bandwidth_mbps: float, latency_ms: float) -> float:
    """Seconds a message of ``nbytes`` takes over the emulated link:
    ``8 nbytes / (bandwidth_mbps · 10⁶) + latency_ms / 10³`` (no bandwidth term when 0)."""
    transfer = 8.0 * nbytes / (bandwidth_mbps * 1e6) if bandwidth_mbps > 0 else 0.0
    return transfer + latency_ms / 1e3


class Received(dict):
    """``{peer: value}`` of the accepted messages of one round, with what this agent sent.

    Attributes:
        round: The round the messages were sent in (one before the current round under
            ``comm.overlap``).
        own: ``{peer: value}``: this agent's buffer as that peer decodes it (``buf`` itself
            without compression). C-ADMM builds each link's dual from the pair, so that the two
            ends of a link agree on it even when a codec is lossy.
    """

    def __init__(self, round: int, values: dict[int, torch.Tensor], own: dict[int, torch.Tensor]):
        super().__init__(values)
        self.round = round
        self.own = own


@dataclass
class Pending:
    """An exchange that was started and not finished yet (``Exchange.start``)."""

    round: int
    wire: dict[int, torch.Tensor]  # what is sent to each peer
    own: dict[int, torch.Tensor]  # this agent's buffer as each peer will decode it
    numel: int  # of the buffer, and its dtype
    dtype: torch.dtype
    posted_at: float
    seconds: float  # spent in ``start``
    handle: Any  # the implementation's messages in flight


def _check_buffer(buf: torch.Tensor, what: str = "exchange buffer") -> None:
    if buf.dim() != 1 or not buf.is_contiguous():
        raise ValueError(
            f"{what} must be 1-D and contiguous, got shape {tuple(buf.shape)} "
            f"(contiguous={buf.is_contiguous()})"
        )
    if buf.dtype not in DTYPES:
        raise ValueError(f"{what} has dtype {buf.dtype}; the wire format carries {DTYPES}")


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


def _nbytes(t: torch.Tensor) -> int:
    return t.numel() * t.element_size()


class Exchange(ABC):
    """One agent's link to its neighbours.

    Attributes:
        graph: The communication graph.
        rank: This agent's node in ``graph``.
        neighbors: Sorted neighbour ranks.
        ledger: Bytes sent and received so far, and the messages rejected.
        comm: The codec and the emulated link (``configure``); default: no compression, no delay.
        codec: ``comm``'s codec settings, passed whole to every codec this exchange builds.
        auth: Signs every message sent and verifies every message received (``configure``
            with a key); None: messages carry no tag.
        outgoing: Optional ``(round, peer, wire) -> tensor`` applied to what is sent, after the
            codec (fault injection); None sends the wire buffer itself.
    """

    def __init__(self, graph: Graph, rank: int) -> None:
        if not 0 <= rank < graph.n:
            raise ValueError(f"rank={rank} is not a node of a graph with n={graph.n}")
        self.graph = graph
        self.rank = rank
        self.neighbors = graph.neighbors(rank)
        self.ledger = ByteLedger()
        self.comm = CommConfig()
        self.codec = CodecSpec()
        self.outgoing: Outgoing | None = None
        self.auth: auth.Signer | None = None
        self._encoders: dict[int, Codec] = {}
        self._decoders: dict[int, Codec] = {}

    def configure(self, comm: CommConfig) -> None:
        """Uses ``comm``'s codec (``comm.codec``: ``compress`` and its options) on every link and
        emulates ``comm.bandwidth_mbps`` and ``comm.latency_ms``. Call before the first exchange.

        A stateful codec starts each link, at both ends, from the first buffer this agent
        exchanges: every agent starts from the same weights (the same seed), so its first
        message is every neighbour's first message too. With a key (``comm.secret_file`` or
        ``$DDNERF_SECRET_FILE``), every message is signed and verified.

        Raises:
            PeerRefused: the key file cannot be used (one line naming it).
        """
        self.comm = comm
        self.codec = comm.codec
        try:
            self.auth = auth.signer_for(comm.secret_file)
        except auth.KeyFileError as e:
            raise PeerRefused(f"agent {self.rank}: {e}", self.rank) from None

    @property
    def header_bytes(self) -> int:
        """Bytes before each payload: ``HEADER_BYTES``, plus the tag with a key."""
        return HEADER_BYTES + (auth.TAG_BYTES if self.auth is not None else 0)

    @property
    def compressed(self) -> bool:
        """Whether messages go through codecs (``comm.compress``, ``entropy`` or ``trigger``)."""
        return self.codec.encoded

    def longest_wire_bytes(self, own: torch.Tensor) -> int:
        """The longest payload a neighbour may announce, for a buffer like ``own`` (what this
        agent sends): its own size, or a variable-length codec's bound."""
        if not self.variable_wires:
            return _nbytes(own)
        codec = next(iter(self._decoders.values()))
        return max(_nbytes(own), codec.wire_numel * codec.wire_dtype.itemsize)

    @property
    def variable_wires(self) -> bool:
        """Whether messages have a variable length (an entropy coder or a trigger)."""
        return any(c.variable for c in self._decoders.values())

    def exchange(self, buf: torch.Tensor, round: int, peers: list[int] | None = None) -> Received:
        """Sends ``buf`` (P,) to every peer and returns each peer's (P,) buffer.

        Synchronous snapshot: every agent sends its round-``round`` value and receives the
        peers' round-``round`` values. A peer's payload of another round, size or dtype, with
        a non-finite value or that its codec cannot decode, is left out of the result (as if the
        link were down), logged, and recorded in ``ledger.rejected``. Counts ``HEADER_BYTES``
        plus the payload bytes per message as sent (compressed), sent and received. An agent
        without peers returns ``{}`` and records zeros.

        Args:
            buf: Flat contiguous 1-D buffer; it is not modified.
            round: Round index, sent in the header and recorded in the ledger.
            peers: The neighbours to talk to this round (default: all of them). Each end of a
                link must name the other, or both wait until the timeout.

        Returns:
            ``{peer rank: tensor}`` for the accepted messages, tensors on ``buf``'s device (see
            the implementation for how long they stay valid), with ``own``, this agent's buffer
            as each peer decodes it.

        Raises:
            ValueError: a peer that is not a neighbour in the graph.
            PeerTimeout: a peer sent nothing within the timeout.
            PeerLost: a peer's connection closed.

        Note:
            Blocks until every peer has made the matching call (or the timeout).
        """
        return self.finish(self.start(buf, round, peers))

    def start(self, buf: torch.Tensor, round: int, peers: list[int] | None = None) -> Pending:
        """Encodes ``buf`` for each peer and posts the messages; returns at once.

        Every ``start`` must be followed by its ``finish`` before the next ``start``. ``buf``
        (and, without compression, the tensor sent) must not change until then.
        """
        t0 = time.perf_counter()
        _check_buffer(buf)
        peers = self.neighbors if peers is None else sorted(peers)
        strangers = set(peers) - set(self.neighbors)
        if strangers:
            raise ValueError(
                f"agent {self.rank} was asked to exchange with {sorted(strangers)}, which are "
                f"not its neighbours {self.neighbors}"
            )
        wire, own = {}, {}
        for j in peers:
            wire[j], own[j] = self._encode(j, buf)
            wire[j] = self._outgoing(round, j, wire[j])
        tags = None
        if self.auth is not None:
            tags = {}
            for t in {id(t): t for t in wire.values()}.values():  # one pass per distinct buffer
                same = [j for j in wire if wire[j] is t]
                tags.update(self.auth.message_tags(t, self.rank, same, round))
        handle = self._start(wire, round, tags)
        # the emulated link's clock starts with the call: encoding is part of the transfer
        seconds = time.perf_counter() - t0
        return Pending(round, wire, own, buf.numel(), buf.dtype, t0, seconds, handle)

    def finish(self, pending: Pending) -> Received:
        """Waits for the peers' messages of ``pending``'s round and checks and decodes them."""
        t0 = time.perf_counter()
        round = pending.round
        arrived, wait_s = self._finish(pending.handle)
        incoming = [self.header_bytes + _nbytes(t) for _, t, _ in arrived.values()]
        accepted = {}
        for j, (got_round, got, tag) in arrived.items():
            if self.auth is None or self.auth.message_ok(got, j, self.rank, got_round, tag):
                value, problem = self._accept(j, got, got_round, pending)
            else:
                value, problem = None, FORGED
            if problem is None:
                accepted[j] = value
                continue
            self.ledger.rejected.append((round, j, problem))
            log.warning(
                "agent %d: round %d: rejected the message from neighbour %d (%s); the link "
                "counts as down this round", self.rank, round, j, problem,
            )
        delay = link_delay(max(incoming, default=0), self.comm.bandwidth_mbps, self.comm.latency_ms)
        if arrived and delay > 0:  # the messages travel in parallel, one link per neighbour
            time.sleep(max(pending.posted_at + delay - time.perf_counter(), 0.0))
        self.ledger.record(
            round,
            sent=sum(self.header_bytes + _nbytes(t) for t in pending.wire.values()),
            received=sum(incoming),
            seconds=pending.seconds + time.perf_counter() - t0,
            wait_s=wait_s,
        )
        own = {j: pending.own[j] for j in accepted}
        return Received(round, accepted, own)

    def _encode(self, peer: int, buf: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(wire, buf as the peer decodes it)``."""
        if not self.compressed:
            return buf, buf
        if not buf.is_floating_point():
            raise ValueError(f"comm.compress={self.codec.compress} needs a floating-point buffer")
        if not self._encoders:
            self._start_codecs(buf)
        return self._encoders[peer].encode(buf)

    def _start_codecs(self, first: torch.Tensor) -> None:
        """One encoder and one decoder per neighbour, all starting from ``first``."""
        for table in (self._encoders, self._decoders):
            for j in self.neighbors:
                table[j] = self._new_codec(first.numel(), first.detach())

    def _new_codec(self, numel: int, initial: torch.Tensor | None = None) -> Codec:
        return build_codec(self.codec, numel, initial)

    def _accept(
        self, peer: int, got: torch.Tensor, got_round: int, pending: Pending
    ) -> tuple[torch.Tensor | None, str | None]:
        """The decoded value of a peer's message, or why it is rejected."""
        codec = self._decoders.get(peer) if self.compressed else None
        if self.compressed and codec is None:
            return None, "it arrived before this agent's first message set up the codec"
        want_numel = pending.numel if codec is None else codec.accepts_numel(got.numel())
        want_dtype = pending.dtype if codec is None else codec.wire_dtype
        problem = message_problem(got, got_round, want_numel, want_dtype, pending.round)
        if problem is not None or codec is None:
            return got, problem
        try:
            return codec.decode(got), None
        except CodecError as e:
            return None, f"it cannot be decoded: {e}"

    def codec_state(self) -> dict[str, Any]:
        """The codecs' state per link and direction, for a checkpoint ({} before the first
        exchange or without compression)."""
        if not self._encoders:
            return {}
        return {
            "numel": next(iter(self._encoders.values())).numel,
            "send": {j: c.state_dict() for j, c in self._encoders.items()},
            "recv": {j: c.state_dict() for j, c in self._decoders.items()},
        }

    def load_codec_state(self, state: dict[str, Any]) -> None:
        """Restores what ``codec_state`` returned."""
        if not self.compressed or not state:
            return
        for key, table in (("send", self._encoders), ("recv", self._decoders)):
            for j, codec_state in state[key].items():
                table[int(j)] = self._new_codec(int(state["numel"]))
                table[int(j)].load_state_dict(codec_state)

    def _outgoing(self, round: int, peer: int, buf: torch.Tensor) -> torch.Tensor:
        if self.outgoing is None:
            return buf
        sent = self.outgoing(round, peer, buf)
        _check_buffer(sent, "an outgoing buffer")
        return sent

    @abstractmethod
    def _start(
        self, out: dict[int, torch.Tensor], round: int, tags: dict[int, bytes] | None
    ) -> Any:
        """Posts ``out[j]`` to each peer j (possibly none), with ``tags[j]`` when signed;
        returns what ``_finish`` needs."""

    @abstractmethod
    def _finish(self, handle: Any) -> tuple[dict[int, Arrival], float]:
        """``({j: (round, payload, tag or None)} as each peer's header announced them, seconds
        blocked waiting for them)``."""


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
        agent holds it and checks that every other rank does (``ddnerf.comm.dist.authenticate``).

        Raises:
            PeerRefused: this agent's key file cannot be used, or a rank has no key or another.
            PeerTimeout: a rank did not take part in the key check within ``comm.timeout_s``.

        Note:
            Blocks until every rank with a key has called it.
        """
        from ddnerf.comm import dist as ddist  # dist builds on this module

        try:
            super().configure(comm)
        except PeerRefused:
            ddist.authenticate(None, comm.timeout_s)  # the others learn at once: no key here
            raise
        ddist.authenticate(self.auth, comm.timeout_s)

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
