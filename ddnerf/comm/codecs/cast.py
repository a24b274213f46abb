"""Codecs without state: the values themselves (``none``), or cast to float16 / bfloat16."""

# Shapes: P flat buffer elements

from __future__ import annotations

from typing import ClassVar

import torch

from ddnerf.comm.codecs.base import Codec


class NoneCodec(Codec):
    """Sends the values themselves."""

    name = "none"
    lossless = True

    @classmethod
    def wire_spec(
        cls, numel: int, dtype: torch.dtype, *, fraction: float, chunk: int
    ) -> tuple[torch.dtype, int]:
        return dtype, numel

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        self._check_input(x)
        wire = x.to(self.dtype).contiguous()
        return wire, wire

    def decode(self, wire: torch.Tensor) -> torch.Tensor:
        self._check_wire(wire)
        return wire.clone()


class _CastCodec(Codec):
    """Sends the values cast to ``wire_type``; stateless."""

    lossless = False
    wire_type: ClassVar[torch.dtype]

    @classmethod
    def wire_spec(
        cls, numel: int, dtype: torch.dtype, *, fraction: float, chunk: int
    ) -> tuple[torch.dtype, int]:
        return cls.wire_type, numel

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        self._check_input(x)
        wire = x.to(self.wire_type).contiguous()
        return wire, wire.to(self.dtype, copy=True)

    def decode(self, wire: torch.Tensor) -> torch.Tensor:
        self._check_wire(wire)
        return wire.to(self.dtype, copy=True)


class Fp16Codec(_CastCodec):
    """float16 values: relative error <= 2^-11 in range, inf beyond ±65504."""

    name = "fp16"
    wire_type = torch.float16


class Bf16Codec(_CastCodec):
    """bfloat16 values: relative error <= 2^-8, float32's range."""

    name = "bf16"
    wire_type = torch.bfloat16
