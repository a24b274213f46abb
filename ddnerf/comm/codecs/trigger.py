"""Event-triggered sending, a stage around any codec (``comm.trigger``): the link sends only when
the change since the last value sent exceeds ``comm.trigger_threshold``; otherwise a one-byte
"skip" message, and both ends keep the last value. The sender decides, the byte tells the
receiver: no extra round trip.
"""

# Shapes: P flat buffer elements

from __future__ import annotations

import math
from collections.abc import Callable

import torch

from ddnerf.comm.codecs.base import Codec, CodecError, Stage, wire_as_bytes


def relative_change(x: torch.Tensor, last: torch.Tensor) -> float:
    """``||x − x̂||₂ / ||x̂||₂`` (float64), with ``x̂`` the last value sent; ``inf`` when
    ``x̂ = 0`` and ``x ≠ x̂``, 0 when both are 0."""
    diff = float(torch.linalg.vector_norm(x.double() - last.double()))
    base = float(torch.linalg.vector_norm(last.double()))
    if base > 0:
        return diff / base
    return 0.0 if diff == 0 else math.inf


def max_change(x: torch.Tensor, last: torch.Tensor) -> float:
    """``max_i |x_i − x̂_i|`` (float64), with ``x̂`` the last value sent."""
    return float((x.double() - last.double()).abs().max()) if x.numel() else 0.0


TRIGGERS: dict[str, Callable[[torch.Tensor, torch.Tensor], float] | None] = {
    "none": None,
    "relative": relative_change,
    "max": max_change,
}
"""Event triggers by their ``comm.trigger`` name: the change a link compares with
``comm.trigger_threshold`` (None: send every round)."""


class TriggeredCodec(Stage):
    """Sends only when ``change(x, x̂) > threshold``, with ``x̂`` the value both ends last agreed
    on (the first buffer before any message).

    Wire: flag 1 then the inner wire's bytes (a message), or the single byte 0 (a skip: both
    ends keep ``x̂``, and the inner codec's state does not move). What a skipped round left out
    stays in ``x − x̂`` and is sent once it has grown past the threshold.
    """

    name = "trigger"
    SKIP, SEND = 0, 1

    def __init__(
        self,
        inner: Codec,
        change: Callable[[torch.Tensor, torch.Tensor], float],
        threshold: float,
        initial: torch.Tensor | None = None,
    ) -> None:
        super().__init__(inner, None if initial is None else initial.device)
        check_threshold(threshold)
        self.name = f"{inner.name}+trigger"
        self.change, self.threshold = change, threshold
        self.lossless = inner.lossless and threshold == 0  # 0 skips only exact repeats
        start = torch.zeros(self.numel) if initial is None else initial.detach()
        self._last = start.to(self.dtype, copy=True).contiguous()
        self.skipped = 0  # messages this end skipped (sender) or saw skipped (receiver)

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        self._check_input(x)
        if self.change(x, self._last) <= self.threshold:
            self.skipped += 1
            return self._flagged(self.SKIP), self._last.clone()
        inner_wire, decoded = self.inner.encode(x)
        self._last = decoded.to(self.dtype, copy=True)
        return self._flagged(self.SEND, wire_as_bytes(inner_wire)), decoded

    def decode(self, wire: torch.Tensor) -> torch.Tensor:
        flag, body = self._split(wire)
        if flag == self.SKIP and body.numel() == 0:
            self.skipped += 1
            return self._last.clone()
        if flag != self.SEND:
            raise CodecError(f"{self.name} wire: flag {flag} with {body.numel()} bytes after it")
        decoded = self._inner_decode(body)
        self._last = decoded.to(self.dtype, copy=True)
        return decoded

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {
            **super().state_dict(),
            "last": self._last.clone(),
            "skipped": torch.tensor(self.skipped),
        }

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        last = state.get("last")
        if last is None or last.shape != self._last.shape or "skipped" not in state:
            raise ValueError(f"{self.name} codec: expected a [{self.numel}] 'last' state")
        super().load_state_dict(state)
        self._last = last.to(self.dtype, copy=True).contiguous()
        self.skipped = int(state["skipped"])


def check_threshold(threshold: float) -> None:
    """Raises ValueError naming ``comm.trigger_threshold`` unless it is finite and >= 0."""
    if isinstance(threshold, bool) or not 0.0 <= threshold < math.inf:
        raise ValueError(f"comm.trigger_threshold={threshold!r} must be a finite number >= 0")
