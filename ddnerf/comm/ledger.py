"""The byte ledger: what one agent's exchange sent, received, rejected, and how long it took."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class ByteLedger:
    """Bytes this agent sent to and received from its neighbours, headers included.

    The bytes are those of the messages actually sent: compressed buffers when ``comm.compress``
    is on.

    Attributes:
        sent: Total bytes sent, summed over neighbours and calls.
        received: Total bytes received (rejected messages too: they did arrive).
        seconds: Total wall-clock seconds spent inside the exchange (posting, waiting, encoding,
            decoding, the emulated link delay).
        wait_s: The part of ``seconds`` spent blocked until a neighbour's message arrived.
        per_round: One ``(round, sent, received)`` entry per exchange call, in call order.
        rejected: One ``(round, peer, reason)`` entry per rejected message.
    """

    sent: int = 0
    received: int = 0
    seconds: float = 0.0
    wait_s: float = 0.0
    per_round: list[tuple[int, int, int]] = field(default_factory=list)
    rejected: list[tuple[int, int, str]] = field(default_factory=list)

    def record(
        self, round: int, sent: int, received: int, seconds: float = 0.0, wait_s: float = 0.0
    ) -> None:
        """Adds one exchange call to the totals and to ``per_round``."""
        self.sent += sent
        self.received += received
        self.seconds += seconds
        self.wait_s += wait_s
        self.per_round.append((round, sent, received))

    def by_round(self) -> dict[int, tuple[int, int]]:
        """``{round: (sent, received)}``, summing calls that share a round (e.g. DSGT's x and y)."""
        out: dict[int, tuple[int, int]] = {}
        for r, s, v in self.per_round:
            s0, v0 = out.get(r, (0, 0))
            out[r] = (s0 + s, v0 + v)
        return out

    def state_dict(self) -> dict[str, Any]:
        """Plain lists and numbers, for a checkpoint."""
        return {
            "sent": self.sent,
            "received": self.received,
            "seconds": self.seconds,
            "wait_s": self.wait_s,
            "per_round": [list(e) for e in self.per_round],
            "rejected": [list(e) for e in self.rejected],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores what ``state_dict`` returned."""
        self.sent, self.received = int(state["sent"]), int(state["received"])
        self.seconds = float(state["seconds"])
        self.wait_s = float(state.get("wait_s", 0.0))
        self.per_round = [tuple(e) for e in state["per_round"]]
        self.rejected = [tuple(e) for e in state["rejected"]]
