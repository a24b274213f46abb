"""Decentralised SGD (DSGD): average with the neighbours, then descend.

Round k of agent i with neighbours N_i:
  1. send θ_i to N_i, receive θ_j;
  2. mix:  θ_i ← W_ii θ_i + Σ_j W_ij θ_j  (W: Metropolis, ``W_ij = 1/(1 + max(deg_i, deg_j))``,
     or ``uniform`` max-degree weights);
  3. B optimiser steps on the agent's own data loss L_i at the mixed weights.
B = 1 with ``optimizer=sgd`` is the textbook method; B > 1 takes the same gradient steps per round
as C-ADMM for the same messages. W is the mixing matrix of the links up in the round (Metropolis
of that graph), so the weights renormalise around a dropped link and every row still sums to 1.
Rounds without communication (``comm.every``) skip the mixing (W = I): averaging with the same
old values again would pull the agent back towards them every round.

# Shapes: P flat parameters, n agents
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ddnerf.algorithms.base import Algorithm
from ddnerf.algorithms.config import AlgorithmConfig
from ddnerf.comm.topology import MIXING_WEIGHTS, Graph


@dataclass
class DSGDConfig(AlgorithmConfig):
    """DSGD's settings (``algorithm=dsgd``; DSGT's too).

    Attributes:
        mixing: the mixing weights, a key of ``comm.topology.MIXING_WEIGHTS``: ``metropolis``
            (``W_ij = 1/(1 + max(deg_i, deg_j))``) or ``uniform`` (``W_ij = 1/(1 + max
            degree)``: symmetric, and 1/(1 + deg) on regular graphs such as rings and complete
            graphs).
    """

    name: str = "dsgd"
    reset_optimizer: bool = False
    mixing: str = "metropolis"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.mixing not in MIXING_WEIGHTS:
            raise ValueError(
                f"algorithm.mixing={self.mixing!r} is unknown; "
                f"valid: {', '.join(sorted(MIXING_WEIGHTS))}"
            )


def mix(own: torch.Tensor, heard: dict[int, torch.Tensor], row: list[float], rank: int):
    """``W_ii x_i + Σ_j W_ij x_j`` for one row of W; returns a new tensor like ``own``."""
    out = own * row[rank]
    for j, x_j in heard.items():
        out.add_(x_j, alpha=row[j])
    return out


class DSGD(Algorithm):
    """Mix with the neighbours' weights once per round, then B local steps."""

    Config = DSGDConfig

    def mixing_row(self, k: int, heard: dict[int, torch.Tensor]) -> list[float]:
        """Row ``rank`` of the mixing matrix of round k's graph, less the links whose message
        was rejected (as if they were down: the row still sums to 1)."""
        graph, rank = self.schedule.graph(k), self.exchange.rank
        unheard = set(graph.neighbors(rank)) - set(heard)
        if unheard:
            keep = tuple(e for e in graph.edges if not (rank in e and set(e) & unheard))
            graph = Graph(graph.n, keep)
        w = MIXING_WEIGHTS[self.cfg.mixing](graph)
        return [float(v) for v in w[rank]]

    def communicate(self, k: int) -> None:
        theta = self.flat.data
        heard = self.heard(k, theta.detach())
        if heard:
            row = self.mixing_row(heard.round, heard)  # the round they were sent in (comm.overlap)
            self.tell_local(heard.round, dict(heard))
            theta.copy_(mix(theta.detach(), heard, row, self.exchange.rank))
