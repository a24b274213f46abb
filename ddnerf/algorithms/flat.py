"""All parameters of a model as views into one flat buffer (and their gradients into another).

Every algorithm works on Θ as one vector: the exchange sends it as a single contiguous message,
the dual variable has its shape, and consensus terms are vector arithmetic. Re-pointing the
parameters into one buffer makes that vector free to read and write, with no copies per step.

# Shapes: P flat parameters
"""

from __future__ import annotations

import torch
from torch import nn


class FlatParameters:
    """Views every parameter into ``self.data`` [P] and its gradient into ``self.grad`` [P].

    Note:
        Optimisers must keep the gradient buffers alive: call ``zero_grad(set_to_none=False)``
        (``zero_grad`` below does it), otherwise autograd allocates fresh gradients that are not
        views of ``self.grad``.
    """

    def __init__(self, module: nn.Module) -> None:
        params = [p for p in module.parameters() if p.requires_grad]
        if not params:
            raise ValueError("model has no trainable parameters")
        total = sum(p.numel() for p in params)
        dtype, device = params[0].dtype, params[0].device
        self.data = torch.empty(total, dtype=dtype, device=device)
        self.grad = torch.zeros(total, dtype=dtype, device=device)
        offset = 0
        self._spans: dict[int, tuple[int, int]] = {}
        for p in params:
            n = p.numel()
            self.data[offset : offset + n].copy_(p.data.reshape(-1))
            p.data = self.data[offset : offset + n].view_as(p)
            p.grad = self.grad[offset : offset + n].view_as(p)
            self._spans[id(p)] = (offset, offset + n)
            offset += n
        self.params = params

    def span(self, param: nn.Parameter) -> tuple[int, int]:
        """``(start, stop)`` of ``param`` in the flat buffers."""
        if id(param) not in self._spans:
            raise ValueError("parameter is not part of this model's flat buffer")
        return self._spans[id(param)]

    @property
    def numel(self) -> int:
        return self.data.numel()

    @property
    def nbytes(self) -> int:
        return self.data.numel() * self.data.element_size()

    def zero_grad(self) -> None:
        self.grad.zero_()
