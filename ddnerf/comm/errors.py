"""How a neighbour can fail an agent: each error names the neighbour and says what happened in
one line."""

from __future__ import annotations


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
