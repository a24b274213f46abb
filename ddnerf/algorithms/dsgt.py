"""Decentralised stochastic gradient tracking (DSGT).

Each agent keeps its iterate x_i and a tracker y_i of the team's average gradient:
  x_i ← Σ_j W_ij (x_j − α y_j)
  y_i ← Σ_j W_ij y_j + g_i(x_i^new) − g_i(x_i^old),   y_i⁰ = g_i(x⁰),
with W_ij including j = i. An agent sends x_j − α y_j and y_j (one message of 2P values, so
twice DSGD's bytes). A round runs B steps: the first mixes, the other B − 1 use W = I (a local
step that still updates the tracker), which keeps Σ_i y_i = Σ_i g_i exactly; so do rounds
without communication (``comm.every``) and dropped links (W of the links that are up).
"x − α y" is one optimiser step with y as the gradient: ``optimizer=sgd`` is the textbook
method, ``adam`` preconditions the tracked direction.

# Shapes: P flat parameters
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ddnerf.algorithms.dsgd import DSGD, DSGDConfig, mix


@dataclass
class DSGTConfig(DSGDConfig):
    """DSGT's settings (``algorithm=dsgt``): DSGD's, whose mixing it shares."""

    name: str = "dsgt"


class DSGT(DSGD):
    """Gradient tracking on top of DSGD's mixing.

    ``flat.data`` holds x − α y after each step (what is sent); the mixing at the start of the
    next round turns it into the new x.
    """

    Config = DSGTConfig
    state_fields = ("tracker", "last_grad")
    overlaps = False  # the tracker needs this round's values (no ``comm.overlap``)

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.tracker = torch.zeros_like(self.flat.data)  # y; y⁰ = g⁰ after the first step
        self.last_grad = torch.zeros_like(self.flat.data)

    @property
    def message_numel(self) -> int:
        return 2 * self.flat.numel  # x − α y and y, one message

    def communicate(self, k: int) -> None:
        p = self.flat.numel
        heard = self.heard(k, torch.cat([self.flat.data.detach(), self.tracker]))
        if not heard:
            return
        row, rank = self.mixing_row(heard.round, heard), self.exchange.rank
        weights = {j: b[:p] for j, b in heard.items()}  # the weights half of each message
        self.tell_local(heard.round, weights)
        self.flat.data.copy_(mix(self.flat.data.detach(), weights, row, rank))
        self.tracker = mix(self.tracker, {j: b[p:] for j, b in heard.items()}, row, rank)

    def adjust_grad(self, grad: torch.Tensor) -> None:
        """``y ← y + g_new − g_old``, then the step descends along y."""
        self.tracker += grad
        self.tracker -= self.last_grad
        self.last_grad.copy_(grad)
        grad.copy_(self.tracker)
