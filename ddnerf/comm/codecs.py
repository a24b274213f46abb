"""Wire codecs: what one agent actually sends one neighbour each round (``comm.compress``).

Per link and direction the exchange holds two codec objects built from the same ``initial``
buffer: the sender's (only ``encode``) and the receiver's (only ``decode``). Stateful codecs
(``int8``, ``int4``, ``topk``) send the change since the last value sent, relative to a
reference ``r`` that both ends update with the very same float operations, so the two ends stay
bit-identical after every encode/decode pair. What a round leaves unsent stays in ``x − r``
and goes out in later rounds (error feedback).

- ``none``: the values themselves, lossless.
- ``fp16`` / ``bf16``: the values cast to float16 / bfloat16; stateless.
- ``int8``: ``d = x − r``; per chunk ``s = max|d| / 127``, ``q = round(d / s)``, ``r ← r + q s``.
- ``int4``: the same with ``s = max|d| / 7``, two 4-bit values per byte.
- ``topk``: ``d = x − r``; idx = the ``k = ⌈f P⌉`` entries of largest ``|d|``;
  ``r[idx] ← r[idx] + d[idx]``.

``comm.int_levels = L`` narrows int8's and int4's values to ``[−L, L]`` (``s = max|d| / L``):
coarser steps, values that are mostly near 0, which an entropy coder then shrinks; error
feedback carries the coarser rounding into later rounds.

Two stages can wrap any of them (:func:`build_codec`), outermost first:

- a trigger (``comm.trigger``): the link sends only when the change since the last value sent
  exceeds ``comm.trigger_threshold``; otherwise a one-byte "skip" message, and both ends keep
  the last value. The sender decides, the byte tells the receiver: no extra round trip.
- an entropy coder (``comm.entropy=zstd``): the inner codec's wire bytes compressed losslessly,
  or sent as they are when that would not be smaller.

Such wires have a variable length (``Codec.variable``), at most ``wire_numel`` bytes.
"""

# Shapes: P flat buffer elements, C = ⌈P / chunk⌉ int8 chunks, k top-k entries sent

from __future__ import annotations

import math
from collections.abc import Callable
from typing import ClassVar

import torch
import zstandard

FLOAT_DTYPES = (torch.float32, torch.float64, torch.float16, torch.bfloat16)


class CodecError(ValueError):
    """A wire buffer that cannot be decoded; the message is one line saying why."""


def check_options(numel: int, fraction: float, chunk: int) -> None:
    """Raises ValueError naming the config key when an option is out of range."""
    if isinstance(numel, bool) or not isinstance(numel, int) or numel < 1:
        raise ValueError(f"codec buffer length must be an integer >= 1, got {numel!r}")
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"comm.topk_fraction={fraction!r} must be in (0, 1]")
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise ValueError(f"comm.int8_chunk={chunk!r} must be an integer >= 1")


def topk_count(numel: int, fraction: float) -> int:
    """Entries a top-k message carries: ``k = ⌈f P⌉``, clipped to ``[1, P]``.

    The product is rounded to 9 decimals first, so that e.g. ``0.7 · 10`` (7.000000000000001 in
    binary floating point) gives 7, not 8.
    """
    return min(numel, max(1, math.ceil(round(fraction * numel, 9))))


def reference_dtype(dtype: torch.dtype) -> torch.dtype:
    """Dtype of a stateful codec's reference: float64 for float64 values, else float32."""
    return torch.float64 if dtype == torch.float64 else torch.float32


def as_bytes(*parts: torch.Tensor) -> torch.Tensor:
    """Concatenates the raw bytes of contiguous 1-D tensors into one uint8 tensor."""
    return torch.cat([p.contiguous().view(torch.uint8) for p in parts])


def from_bytes(wire: torch.Tensor, start: int, count: int, dtype: torch.dtype) -> torch.Tensor:
    """``count`` values of ``dtype`` read from ``wire[start:]`` bytes, as a new tensor.

    The clone makes the slice contiguous and aligned, which ``Tensor.view(dtype)`` needs.
    """
    size = torch.empty((), dtype=dtype).element_size()
    return wire[start : start + count * size].clone().view(dtype)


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


class Codec:
    """Base class: one end of one direction of one link.

    Args:
        numel: P, the length of every buffer on this link.
        initial: [P] floating-point buffer both ends start from (None: float32 zeros). Decoded
            values have its dtype.
        fraction: ``comm.topk_fraction``, share of entries a ``topk`` message carries.
        chunk: ``comm.int8_chunk``, values sharing one ``int8`` scale.

    Attributes:
        numel: P.
        dtype: Dtype of decoded values.
        wire_dtype: Dtype of every wire tensor.
        wire_numel: Element count of every wire tensor.
    """

    name: ClassVar[str]
    lossless: ClassVar[bool]
    variable: ClassVar[bool] = False  # wires of any length in [1, wire_numel]

    def __init__(
        self,
        numel: int,
        initial: torch.Tensor | None = None,
        *,
        fraction: float = 0.1,
        chunk: int = 1024,
    ) -> None:
        check_options(numel, fraction, chunk)
        if initial is None:
            initial = torch.zeros(numel, dtype=torch.float32)
        if initial.shape != (numel,) or initial.dtype not in FLOAT_DTYPES:
            raise ValueError(
                f"{self.name} codec: initial must be a [{numel}] float tensor, "
                f"got {list(initial.shape)} of {initial.dtype}"
            )
        self.numel = numel
        self.fraction = fraction
        self.chunk = chunk
        self.dtype = initial.dtype
        self.wire_dtype, self.wire_numel = self.wire_spec(
            numel, self.dtype, fraction=fraction, chunk=chunk
        )

    @classmethod
    def wire_spec(
        cls, numel: int, dtype: torch.dtype, *, fraction: float, chunk: int
    ) -> tuple[torch.dtype, int]:
        """``(wire dtype, wire element count)`` for buffers of ``numel`` values of ``dtype``."""
        raise NotImplementedError

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Encodes one message; updates the sender's state.

        Args:
            x: [P] floating-point values to send.

        Returns:
            ``(wire, decoded)``: the 1-D contiguous wire tensor, and the [P] values the receiver
            will decode from it.
        """
        raise NotImplementedError

    def decode(self, wire: torch.Tensor) -> torch.Tensor:
        """Decodes one message into a new [P] tensor; updates the receiver's state.

        Raises:
            CodecError: The wire is malformed; the state is then unchanged.
        """
        raise NotImplementedError

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Copies of the codec's state tensors; ``{}`` for stateless codecs."""
        return {}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Restores what :meth:`state_dict` returned."""
        if state:
            raise ValueError(f"{self.name} codec is stateless, got keys {sorted(state)}")

    def _check_input(self, x: torch.Tensor) -> None:
        if x.shape != (self.numel,) or not x.is_floating_point():
            raise ValueError(
                f"{self.name} codec: expected a [{self.numel}] float tensor to encode, "
                f"got {list(x.shape)} of {x.dtype}"
            )

    def accepts_numel(self, numel: int) -> int:
        """The element count a wire of ``numel`` elements must have: ``wire_numel``, or for
        variable-length codecs ``numel`` itself when it lies in ``[1, wire_numel]``."""
        if self.variable and 1 <= numel <= self.wire_numel:
            return numel
        return self.wire_numel

    def _check_wire(self, wire: torch.Tensor) -> None:
        want = self.accepts_numel(wire.numel())
        if wire.dim() != 1 or wire.numel() != want or wire.dtype != self.wire_dtype:
            raise CodecError(
                f"{self.name} wire: expected {'at most ' if self.variable else ''}"
                f"{self.wire_numel} values of {self.wire_dtype}, "
                f"got shape {list(wire.shape)} of {wire.dtype}"
            )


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


class _DeltaCodec(Codec):
    """A codec that sends changes against a reference ``r`` kept identically at both ends."""

    lossless = False

    def __init__(self, numel: int, initial: torch.Tensor | None = None, **options) -> None:
        super().__init__(numel, initial, **options)
        start = torch.zeros(numel) if initial is None else initial.detach()
        self._ref = start.to(reference_dtype(self.dtype), copy=True).contiguous()

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"reference": self._ref.clone()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        ref = state.get("reference")
        if set(state) != {"reference"} or ref.shape != self._ref.shape:
            raise ValueError(f"{self.name} codec: expected a [{self.numel}] 'reference' state")
        self._ref = ref.to(self._ref.dtype, copy=True).contiguous()

    def _start(self, x: torch.Tensor) -> torch.Tensor:
        """Checks ``x`` and returns ``d = x − r`` in the reference dtype."""
        self._check_input(x)
        if not bool(torch.isfinite(x).all()):
            raise ValueError(f"{self.name} codec: values to encode are not all finite")
        return x.to(self._ref.dtype) - self._ref

    def _commit(self, new_ref: torch.Tensor, exc: type[ValueError]) -> torch.Tensor:
        """Adopts ``new_ref`` as ``r`` if it is finite; returns a decoded copy."""
        if not bool(torch.isfinite(new_ref).all()):
            raise exc(f"{self.name}: the updated reference would not be finite")
        self._ref = new_ref
        return new_ref.to(self.dtype, copy=True)


class Int8Codec(_DeltaCodec):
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
        check_levels(self.name, levels)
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


class TopkCodec(_DeltaCodec):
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


CODECS: dict[str, type[Codec]] = {
    "none": NoneCodec,
    "fp16": Fp16Codec,
    "bf16": Bf16Codec,
    "int8": Int8Codec,
    "int4": Int4Codec,
    "topk": TopkCodec,
}
"""Codecs by their ``comm.compress`` name."""


def wire_as_bytes(wire: torch.Tensor) -> torch.Tensor:
    """Any 1-D contiguous wire tensor as its raw bytes (uint8), without a copy for uint8."""
    return wire if wire.dtype == torch.uint8 else as_bytes(wire)


def bytes_to_wire(raw: torch.Tensor, codec: Codec) -> torch.Tensor:
    """Raw bytes back to ``codec``'s wire tensor (its dtype), or CodecError when the byte count
    does not make a wire it accepts."""
    size = torch.empty((), dtype=codec.wire_dtype).element_size()
    numel = raw.numel() // size
    if raw.numel() % size or codec.accepts_numel(numel) != numel:
        raise CodecError(
            f"{codec.name} wire: {raw.numel()} bytes do not make a wire of "
            f"{codec.wire_numel} {codec.wire_dtype} values"
        )
    return raw if codec.wire_dtype == torch.uint8 else from_bytes(raw, 0, numel, codec.wire_dtype)


class _Stage(Codec):
    """A stage around an inner codec: same buffers, a uint8 wire of variable length that starts
    with one flag byte. Stage wires are host memory (what gloo sends); the inner codec's wires
    and the decoded values are on ``device``, that of the first buffer."""

    variable = True

    def __init__(self, inner: Codec, device: torch.device | None = None) -> None:
        # the inner codec has checked the options
        self.inner = inner
        self.device = torch.device("cpu") if device is None else device
        self.numel, self.dtype = inner.numel, inner.dtype
        self.fraction, self.chunk = inner.fraction, inner.chunk
        self.lossless = inner.lossless
        inner_bytes = inner.wire_numel * torch.empty((), dtype=inner.wire_dtype).element_size()
        self.wire_dtype, self.wire_numel = torch.uint8, 1 + inner_bytes

    @property
    def inner_bytes(self) -> int:
        """The inner codec's longest wire, in bytes."""
        return self.wire_numel - 1

    def _flagged(self, flag: int, body: torch.Tensor | None = None) -> torch.Tensor:
        head = torch.tensor([flag], dtype=torch.uint8)
        return head if body is None else torch.cat([head, body.cpu()])

    def _split(self, wire: torch.Tensor) -> tuple[int, torch.Tensor]:
        """``(flag, body bytes in host memory)`` of a checked wire."""
        self._check_wire(wire)
        return int(wire[0]), wire[1:].cpu()

    def _inner_decode(self, raw: torch.Tensor) -> torch.Tensor:
        """The inner codec's decoding of its wire's bytes ``raw``."""
        return self.inner.decode(bytes_to_wire(raw, self.inner).to(self.device))

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {f"inner.{k}": v for k, v in self.inner.state_dict().items()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        inner = {k.removeprefix("inner."): v for k, v in state.items() if k.startswith("inner.")}
        self.inner.load_state_dict(inner)


class ZstdCodec(_Stage):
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

ENTROPY_CODERS = ("none", "zstd")
"""``comm.entropy`` choices."""


class TriggeredCodec(_Stage):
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


def check_stages(entropy: str, level: int, trigger: str, threshold: float) -> None:
    """Raises ValueError naming the config key of a bad stage setting."""
    if entropy not in ENTROPY_CODERS:
        raise ValueError(f"comm.entropy={entropy!r} is not one of {', '.join(ENTROPY_CODERS)}")
    lo, hi = 1, zstandard.MAX_COMPRESSION_LEVEL
    if isinstance(level, bool) or not isinstance(level, int) or not lo <= level <= hi:
        raise ValueError(f"comm.zstd_level={level!r} must be an integer in [{lo}, {hi}]")
    if trigger not in TRIGGERS:
        raise ValueError(f"comm.trigger={trigger!r} is not one of {', '.join(TRIGGERS)}")
    check_threshold(threshold)


def check_levels(name: str, levels: int | None) -> None:
    """Raises ValueError naming ``comm.int_levels`` unless it is None, or an integer in
    ``[1, max_levels]`` of the int codec ``name``."""
    if levels is None:
        return
    top = getattr(_lookup(name), "max_levels", None)
    if top is None:
        ints = " or ".join(n for n, cls in CODECS.items() if hasattr(cls, "max_levels"))
        raise ValueError(
            f"comm.int_levels={levels!r} applies to comm.compress={ints} only, not {name}"
        )
    if isinstance(levels, bool) or not isinstance(levels, int) or not 1 <= levels <= top:
        raise ValueError(
            f"comm.int_levels={levels!r} must be an integer in [1, {top}] for comm.compress={name}"
        )


def _lookup(name: str) -> type[Codec]:
    if name not in CODECS:
        raise ValueError(f"comm.compress={name!r} is not one of {', '.join(CODECS)}")
    return CODECS[name]


def build_codec(
    name: str,
    numel: int,
    initial: torch.Tensor | None = None,
    *,
    fraction: float = 0.1,
    chunk: int = 1024,
    entropy: str = "none",
    level: int = 3,
    trigger: str = "none",
    threshold: float = 0.0,
    levels: int | None = None,
) -> Codec:
    """One end of one link direction: ``comm.compress=name``, then the entropy coder, then the
    trigger around both; see :class:`Codec`.

    Raises:
        ValueError: Unknown name (the message lists the valid ones) or an option out of range.
    """
    check_stages(entropy, level, trigger, threshold)
    check_levels(name, levels)
    narrowed = {} if levels is None else {"levels": levels}
    codec = _lookup(name)(numel, initial, fraction=fraction, chunk=chunk, **narrowed)
    if entropy == "zstd":
        codec = ZstdCodec(codec, level, None if initial is None else initial.device)
    change = TRIGGERS[trigger]
    if change is not None:
        codec = TriggeredCodec(codec, change, threshold, initial)
    return codec


def wire_bytes(
    name: str,
    numel: int,
    *,
    fraction: float = 0.1,
    chunk: int = 1024,
    entropy: str = "none",
    trigger: str = "none",
    **_stage_options: float,
) -> int:
    """Payload bytes of one message of ``numel`` float32 values, without the header; with an
    entropy coder or a trigger, the most a message can take (one flag byte per stage more).

    ``none``: 4P; ``fp16``/``bf16``: 2P; ``int8``: 4⌈P / chunk⌉ + P; ``int4``:
    4⌈P / chunk⌉ + ⌈P / 2⌉; ``topk``: 8⌈f P⌉.
    """
    cls = _lookup(name)
    check_options(numel, fraction, chunk)
    dtype, count = cls.wire_spec(numel, torch.float32, fraction=fraction, chunk=chunk)
    stages = (entropy != "none") + (trigger != "none")
    return count * torch.empty((), dtype=dtype).element_size() + stages
