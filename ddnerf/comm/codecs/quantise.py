"""Quantised changes: ``int8`` and ``int4``, one float32 scale per chunk of values.

- ``int8``: ``d = x − r``; per chunk ``s = max|d| / 127``, ``q = round(d / s)``, ``r ← r + q s``.
- ``int4``: the same with ``s = max|d| / 7``, two 4-bit values per byte.

``comm.int_levels = L`` narrows their values to ``[−L, L]`` (``s = max|d| / L``): coarser
steps, values that are mostly near 0, which an entropy coder then shrinks; error feedback
carries the coarser rounding into later rounds.
"""

# Shapes: P flat buffer elements, C = ⌈P / chunk⌉ chunks

from __future__ import annotations

import math
from typing import ClassVar

import torch

from ddnerf.comm.codecs.base import CodecError, as_bytes, from_bytes
from ddnerf.comm.codecs.delta import DeltaCodec


def check_level_range(name: str, levels: int | None, top: int) -> None:
    """Raises ValueError naming ``comm.int_levels`` unless it is None or an integer in
    ``[1, top]``, ``top`` the largest ``|q|`` of the int codec ``name``."""
    if levels is None:
        return
    if isinstance(levels, bool) or not isinstance(levels, int) or not 1 <= levels <= top:
        raise ValueError(
            f"comm.int_levels={levels!r} must be an integer in [1, {top}] for comm.compress={name}"
        )


def chunk_scales(d: torch.Tensor, chunk: int, levels: int = 127) -> torch.Tensor:
    """Per-chunk scales ``s_c = max_{i in c} |d_i| / levels`` as float32, shape [C]."""
    pad = (-d.numel()) % chunk
    amax = torch.nn.functional.pad(d.abs(), (0, pad)).view(-1, chunk).amax(dim=1)
    return (amax / levels).to(torch.float32)


def per_value(scales: torch.Tensor, numel: int, chunk: int, dtype: torch.dtype) -> torch.Tensor:
    """Each value's chunk scale, ``s_{⌊i / chunk⌋}``, shape [P], in ``dtype``."""
    return scales.to(dtype).repeat_interleave(chunk)[:numel]


def quantise(d: torch.Tensor, s: torch.Tensor, levels: int = 127) -> torch.Tensor:
    """``q_i = clamp(round(d_i / s_i), −levels, levels)`` as int8, and 0 where ``s_i = 0``."""
    safe = torch.where(s > 0, s, torch.ones_like(s))
    q = torch.round(d / safe).clamp(-levels, levels)
    return torch.where(s > 0, q, torch.zeros_like(q)).to(torch.int8)


class Int8Codec(DeltaCodec):
    """Per-chunk int8 quantisation of ``d = x − r`` with error feedback.

    Wire: C float32 scales then P int8 values, as bytes. ``|x − decoded| <= s/2`` per chunk.

    Args:
        levels: ``comm.int_levels``, the largest ``|q|`` (None: ``max_levels``).
    """

    name = "int8"
    max_levels: ClassVar[int] = 127

    def __init__(
        self, numel: int, initial: torch.Tensor | None = None, *, levels: int | None = None,
        **options,
    ) -> None:
        super().__init__(numel, initial, **options)
        check_level_range(self.name, levels, self.max_levels)
        self.levels = self.max_levels if levels is None else levels

    @classmethod
    def wire_spec(
        cls, numel: int, dtype: torch.dtype, *, fraction: float, chunk: int
    ) -> tuple[torch.dtype, int]:
        return torch.uint8, 4 * math.ceil(numel / chunk) + cls.packed_bytes(numel)

    @staticmethod
    def packed_bytes(numel: int) -> int:
        return numel

    def pack(self, q: torch.Tensor) -> torch.Tensor:
        """The quantised values [P] int8 as wire bytes."""
        return q.view(torch.uint8)

    def unpack(self, packed: torch.Tensor) -> torch.Tensor:
        """Wire bytes back to [P] int8 values."""
        return packed.view(torch.int8)

    def _apply(self, q: torch.Tensor, scales: torch.Tensor) -> torch.Tensor:
        """``r + q s``: the one update both ends compute."""
        return self._ref + q.to(self._ref.dtype) * per_value(
            scales, self.numel, self.chunk, self._ref.dtype
        )

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        d = self._start(x)
        scales = chunk_scales(d, self.chunk, self.levels)
        if not bool(torch.isfinite(scales).all()):
            raise ValueError(f"{self.name} codec: the change since the last message overflows")
        q = quantise(d, per_value(scales, self.numel, self.chunk, d.dtype), self.levels)
        decoded = self._commit(self._apply(q, scales), ValueError)
        return as_bytes(scales, self.pack(q)), decoded

    def decode(self, wire: torch.Tensor) -> torch.Tensor:
        self._check_wire(wire)
        n_scales = math.ceil(self.numel / self.chunk)
        scales = from_bytes(wire, 0, n_scales, torch.float32)
        q = self.unpack(from_bytes(wire, 4 * n_scales, self.packed_bytes(self.numel), torch.uint8))
        if not bool((torch.isfinite(scales) & (scales >= 0)).all()):
            raise CodecError(f"{self.name} wire: a scale is negative or not finite")
        if bool(((q < -self.levels) | (q > self.levels)).any()):  # abs(-128) overflows int8
            raise CodecError(
                f"{self.name} wire: a quantised value lies outside [-{self.levels}, {self.levels}]"
            )
        return self._commit(self._apply(q, scales), CodecError)


class Int4Codec(Int8Codec):
    """int8's scheme with 4-bit values: ``q ∈ [−7, 7]``, ``s_c = max |d| / 7``, two values per
    byte (``q + 8`` in each nibble, the first value in the low one).

    Wire: C float32 scales then ⌈P/2⌉ bytes: about 8x fewer bytes than float32. Error feedback
    carries the coarser rounding into the next messages.
    """

    name = "int4"
    max_levels = 7

    @staticmethod
    def packed_bytes(numel: int) -> int:
        return (numel + 1) // 2

    def pack(self, q: torch.Tensor) -> torch.Tensor:
        nibbles = torch.nn.functional.pad(q.to(torch.int16) + 8, (0, q.numel() % 2))
        pairs = nibbles.view(-1, 2)
        return (pairs[:, 0] | (pairs[:, 1] << 4)).to(torch.uint8)

    def unpack(self, packed: torch.Tensor) -> torch.Tensor:
        wide = packed.to(torch.int16)
        nibbles = torch.stack((wide & 15, wide >> 4), dim=1).reshape(-1)[: self.numel]
        return (nibbles - 8).to(torch.int8)
