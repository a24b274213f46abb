"""Stateful codecs' common part: the change since the last value sent, with error feedback.

A delta codec sends ``d = x − r``, relative to a reference ``r`` that both ends update with the
very same float operations, so the two ends stay bit-identical after every encode/decode pair.
What a round leaves unsent stays in ``x − r`` and goes out in later rounds (error feedback).
"""

# Shapes: P flat buffer elements

from __future__ import annotations

import torch

from ddnerf.comm.codecs.base import Codec


def reference_dtype(dtype: torch.dtype) -> torch.dtype:
    """Dtype of a stateful codec's reference: float64 for float64 values, else float32."""
    return torch.float64 if dtype == torch.float64 else torch.float32


class DeltaCodec(Codec):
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
