"""The codec interface: one end of one direction of one link, and the bytes of its wires.

Per link and direction the exchange holds two codec objects built from the same ``initial``
buffer: the sender's (only ``encode``) and the receiver's (only ``decode``). Every wire is one
1-D contiguous tensor of ``wire_dtype``; :func:`wire_as_bytes` and :func:`bytes_to_wire` turn it
into raw bytes and back, for the stages that wrap a codec (``ddnerf.comm.codecs.stages``).
"""

# Shapes: P flat buffer elements

from __future__ import annotations

from typing import ClassVar

import torch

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


def as_bytes(*parts: torch.Tensor) -> torch.Tensor:
    """Concatenates the raw bytes of contiguous 1-D tensors into one uint8 tensor."""
    return torch.cat([p.contiguous().view(torch.uint8) for p in parts])


def from_bytes(wire: torch.Tensor, start: int, count: int, dtype: torch.dtype) -> torch.Tensor:
    """``count`` values of ``dtype`` read from ``wire[start:]`` bytes, as a new tensor.

    The clone makes the slice contiguous and aligned, which ``Tensor.view(dtype)`` needs.
    """
    size = torch.empty((), dtype=dtype).element_size()
    return wire[start : start + count * size].clone().view(dtype)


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


class Stage(Codec):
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
