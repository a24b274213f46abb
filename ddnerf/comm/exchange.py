"""The neighbour exchange: the one place where bytes cross between agents, and where they are
counted. Nothing else sends an algorithm's values to another agent (``ddnerf.comm.dist``'s
collectives carry bookkeeping only).

An algorithm flattens what it sends into one contiguous 1-D buffer and calls
``exchange(buf, round, peers)``; it gets back each peer's buffer of the same round (a synchronous
snapshot). ``peers`` are the links up in that round (``comm.schedule``), a subset of the graph's
neighbours that both ends of every link agree on. ``start`` and ``finish`` split the call in two,
so that an agent can compute while its messages travel (``comm.overlap``). Two implementations
share the semantics of :class:`Exchange`, held together by a bit-for-bit parity test:

- ``GlooExchange`` (``ddnerf.comm.gloo``): real processes, torch.distributed point-to-point
  messages.
- ``LoopbackHub`` (``ddnerf.comm.loopback``): K agents as threads of one process, for tests and
  simulation.

On the way out, each message can be compressed (``comm.compress``, ``ddnerf.comm.codecs``: one
codec per link and direction, so the stateful ones keep both ends in lock step), and delayed as if
it crossed a slow link (``comm.bandwidth_mbps``, ``comm.latency_ms``). A message is a 32-byte
header (format, round, element count, dtype), with a shared key (``comm.secret_file``,
``ddnerf.comm.auth``) a 32-byte HMAC-SHA256 tag, and the payload (``ddnerf.comm.message``).
A neighbour is not trusted: a
payload whose tag does not verify, of the wrong round, size or dtype, with a non-finite value, or
that its codec cannot decode, is rejected (never returned to the algorithm), logged and
counted in the ledger, and the round goes on as if that link were down. A neighbour that sends
nothing for ``timeout_s`` raises ``PeerTimeout``, one whose connection closes raises
``PeerLost``; both name it (``ddnerf.comm.errors``).
"""

# Shapes: P flat buffer elements, K neighbours of this agent

from __future__ import annotations

import logging
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from ddnerf.comm import auth
from ddnerf.comm.codecs import Codec, CodecError, CodecSpec, build_codec
from ddnerf.comm.errors import PeerRefused
from ddnerf.comm.ledger import ByteLedger
from ddnerf.comm.message import (
    FORGED,
    HEADER_BYTES,
    Arrival,
    check_buffer,
    message_problem,
    nbytes,
)
from ddnerf.comm.schedule import CommConfig
from ddnerf.comm.topology import Graph

log = logging.getLogger("ddnerf")

Outgoing = Callable[[int, int, torch.Tensor], torch.Tensor]
"""``(round, peer, wire) -> what is actually sent to peer``; for fault injection (ddnerf.faults)."""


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
            return nbytes(own)
        codec = next(iter(self._decoders.values()))
        return max(nbytes(own), codec.wire_numel * codec.wire_dtype.itemsize)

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
        check_buffer(buf)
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
        incoming = [self.header_bytes + nbytes(t) for _, t, _ in arrived.values()]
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
            sent=sum(self.header_bytes + nbytes(t) for t in pending.wire.values()),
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
        check_buffer(sent, "an outgoing buffer")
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
