"""What one message between neighbours is: its header, the dtypes it can carry, and the checks a
received one must pass before an algorithm sees it.

A message is a 32-byte header (format, round, element count, dtype code), with a shared key
(``ddnerf.comm.auth``) a 32-byte HMAC-SHA256 tag, and the payload.
"""

# Shapes: P flat buffer elements

from __future__ import annotations

import torch

HEADER_BYTES = 32
"""Bytes of a message header: four int64 (format, round, element count, dtype code)."""
FORMAT = 0x64646E01  # "ddn" and the wire-format version, 1
DTYPES: tuple[torch.dtype, ...] = (
    torch.float32, torch.float64, torch.float16, torch.bfloat16,
    torch.int8, torch.uint8, torch.int32, torch.int64,
)
"""Payload dtypes a header can name, by code (the index)."""

FORGED = (
    "its authentication tag does not verify: it was not signed with the team's key "
    "(comm.secret_file) or was altered on the way"
)
"""Why a message whose tag does not verify is rejected."""
Arrival = tuple[int, torch.Tensor, bytes | None]
"""A received message: ``(round its header names, payload, authentication tag or None)``."""


def message_problem(
    got: torch.Tensor, got_round: int, want_numel: int, want_dtype: torch.dtype, round: int
) -> str | None:
    """Why a received payload must not be used, or None when it is fine.

    Checks, in order: the round it was sent for, its element count, its dtype, and (floating
    point) that every value is finite.
    """
    if got_round != round:
        return f"it is from round {got_round}, not {round}"
    if got.numel() != want_numel:
        return f"it holds {got.numel()} values, not {want_numel}"
    if got.dtype != want_dtype:
        return f"its dtype is {str(got.dtype).removeprefix('torch.')}, not " + str(
            want_dtype
        ).removeprefix("torch.")
    if got.is_floating_point():
        bad = int((~torch.isfinite(got)).sum())
        if bad:
            return f"{bad} of its {got.numel()} values are not finite"
    return None


def check_buffer(buf: torch.Tensor, what: str = "exchange buffer") -> None:
    """Raises ValueError naming ``what`` unless ``buf`` is 1-D, contiguous and of a dtype the
    header can name."""
    if buf.dim() != 1 or not buf.is_contiguous():
        raise ValueError(
            f"{what} must be 1-D and contiguous, got shape {tuple(buf.shape)} "
            f"(contiguous={buf.is_contiguous()})"
        )
    if buf.dtype not in DTYPES:
        raise ValueError(f"{what} has dtype {buf.dtype}; the wire format carries {DTYPES}")


def nbytes(t: torch.Tensor) -> int:
    """Bytes of ``t``'s values."""
    return t.numel() * t.element_size()
