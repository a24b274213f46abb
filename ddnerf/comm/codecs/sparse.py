"""Sparse changes: ``topk`` sends the ``k = ⌈f P⌉`` entries of ``d = x − r`` of largest
``|d|`` as (index, value) pairs, ``r[idx] ← r[idx] + d[idx]``."""

# Shapes: P flat buffer elements, k top-k entries sent

from __future__ import annotations

import math

import torch

from ddnerf.comm.codecs.base import CodecError, as_bytes, from_bytes
from ddnerf.comm.codecs.delta import DeltaCodec


def topk_count(numel: int, fraction: float) -> int:
    """Entries a top-k message carries: ``k = ⌈f P⌉``, clipped to ``[1, P]``.

    The product is rounded to 9 decimals first, so that e.g. ``0.7 · 10`` (7.000000000000001 in
    binary floating point) gives 7, not 8.
    """
    return min(numel, max(1, math.ceil(round(fraction * numel, 9))))


class TopkCodec(DeltaCodec):
    """The k largest entries of ``d = x − r`` with error feedback.

    Wire: k int32 indices (ascending) then k float32 values, as bytes (8k bytes).
    """

    name = "topk"

    def __init__(
        self, numel: int, initial: torch.Tensor | None = None, *, fraction: float = 0.1, **options
    ) -> None:
        if isinstance(numel, int) and numel >= 2**31:
            raise ValueError(f"topk codec: buffer length {numel} does not fit int32 indices")
        super().__init__(numel, initial, fraction=fraction, **options)
        self.k = topk_count(numel, fraction)

    @classmethod
    def wire_spec(
        cls, numel: int, dtype: torch.dtype, *, fraction: float, chunk: int
    ) -> tuple[torch.dtype, int]:
        return torch.uint8, 8 * topk_count(numel, fraction)

    def _apply(self, idx: torch.Tensor, vals: torch.Tensor) -> torch.Tensor:
        """``r`` with ``r[idx] += vals``, as a new tensor: the one update both ends compute."""
        new = self._ref.clone()
        new[idx] += vals.to(new.dtype)
        return new

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        d = self._start(x)
        idx = torch.topk(d.abs(), self.k, sorted=False).indices.sort().values
        vals = d[idx].to(torch.float32)
        if not bool(torch.isfinite(vals).all()):
            raise ValueError(f"{self.name} codec: the change since the last message overflows")
        idx = idx.to(torch.int32)
        decoded = self._commit(self._apply(idx.long(), vals), ValueError)
        return as_bytes(idx, vals), decoded

    def decode(self, wire: torch.Tensor) -> torch.Tensor:
        self._check_wire(wire)
        idx = from_bytes(wire, 0, self.k, torch.int32).long()
        vals = from_bytes(wire, 4 * self.k, self.k, torch.float32)
        if bool(((idx < 0) | (idx >= self.numel)).any()):
            raise CodecError(f"{self.name} wire: an index is outside [0, {self.numel})")
        if torch.unique(idx).numel() != self.k:
            raise CodecError(f"{self.name} wire: an index is repeated")
        if not bool(torch.isfinite(vals).all()):
            raise CodecError(f"{self.name} wire: a value is not finite")
        return self._commit(self._apply(idx, vals), CodecError)
