"""Entropy coding, a stage around any codec (``comm.entropy=zstd``): the inner codec's wire
bytes compressed losslessly, or sent as they are when that would not be smaller."""

from __future__ import annotations

import torch
import zstandard

from ddnerf.comm.codecs.base import Codec, CodecError, Stage, wire_as_bytes

ENTROPY_CODERS = ("none", "zstd")
"""``comm.entropy`` choices."""


class ZstdCodec(Stage):
    """The inner codec's wire bytes, compressed with zstd (lossless).

    Wire: flag 1 then one zstd frame that declares its content size, or flag 0 then the inner
    bytes as they are when the frame would not be shorter; at most ``1 + inner bytes``. A frame
    is checked to declare exactly the inner wire's size before it is decompressed, so a forged
    frame cannot make the receiver allocate more.
    """

    name = "zstd"
    RAW, PACKED = 0, 1

    def __init__(self, inner: Codec, level: int = 3, device: torch.device | None = None) -> None:
        super().__init__(inner, device)
        self.name = f"{inner.name}+zstd"
        self.level = level
        self._compressor = zstandard.ZstdCompressor(level=level, write_content_size=True)
        self._decompressor = zstandard.ZstdDecompressor()

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        inner_wire, decoded = self.inner.encode(x)
        raw = wire_as_bytes(inner_wire).cpu()
        packed = self._compressor.compress(raw.numpy().tobytes())
        if len(packed) < raw.numel():
            body = torch.frombuffer(bytearray(packed), dtype=torch.uint8)
            return self._flagged(self.PACKED, body), decoded
        return self._flagged(self.RAW, raw), decoded

    def decode(self, wire: torch.Tensor) -> torch.Tensor:
        flag, body = self._split(wire)
        if flag == self.RAW:
            raw = body
        elif flag == self.PACKED:
            raw = self._unpack(body.numpy().tobytes())
        else:
            raise CodecError(f"{self.name} wire: unknown flag {flag}")
        return self._inner_decode(raw)

    def _unpack(self, frame: bytes) -> torch.Tensor:
        try:
            size = zstandard.get_frame_parameters(frame).content_size
        except zstandard.ZstdError as e:
            raise CodecError(f"{self.name} wire: not a zstd frame ({e})") from None
        if not 0 < size <= self.inner_bytes:
            raise CodecError(
                f"{self.name} wire: the frame declares {size} bytes, not 1..{self.inner_bytes}"
            )
        try:
            out = self._decompressor.decompress(frame, max_output_size=size)
        except zstandard.ZstdError as e:
            raise CodecError(f"{self.name} wire: the frame cannot be decompressed ({e})") from None
        if len(out) != size:
            raise CodecError(f"{self.name} wire: the frame held {len(out)} bytes, not {size}")
        return torch.frombuffer(bytearray(out), dtype=torch.uint8)
