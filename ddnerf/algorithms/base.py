"""What every algorithm shares: B optimiser steps per round on the flat parameters.

An algorithm is built from the agent's model, a closure that returns the data loss on a fresh
ray batch, and the agent's exchange (its only way to talk to neighbours). ``round(k)`` runs
communication round k and returns the numbers worth logging.

# Shapes: P flat parameters
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn

from ddnerf.algorithms.config import AlgorithmConfig
from ddnerf.algorithms.flat import FlatParameters
from ddnerf.comm.exchange import Exchange

LossFn = Callable[[], torch.Tensor]
"""Samples a fresh batch and returns the (differentiable) data loss L_i on it."""

OPTIMIZERS: dict[str, type[torch.optim.Optimizer]] = {
    "adam": torch.optim.Adam,
    "sgd": torch.optim.SGD,
}


def log_linear_lr(lr: float, lr_final: float, step: int, total_steps: int) -> float:
    """``lr_t = lr · (lr_final / lr)^(t / T)``: straight on a log scale from lr to lr_final."""
    frac = min(step / max(total_steps - 1, 1), 1.0)
    return lr * math.exp(frac * math.log(lr_final / lr))


@dataclass
class RoundStats:
    """What one round reports.

    ``loss`` is the data loss averaged over the round's B steps; ``objective`` adds the
    algorithm's own terms (C-ADMM's Θᵀp + ρ Σ_j ||Θ − m_j||²) evaluated after the last step.
    """

    loss: float
    objective: float
    compute_s: float
    comm_s: float
    bytes_sent: int
    bytes_received: int


class Algorithm:
    """B steps of the chosen optimiser per round; subclasses add the communication.

    Subclasses override ``communicate`` (exchange and update their own state before the steps)
    and ``extra_grad`` (the gradient of whatever they add to the data loss).
    """

    def __init__(
        self,
        cfg: AlgorithmConfig,
        model: nn.Module,
        loss_fn: LossFn,
        exchange: Exchange,
        total_rounds: int,
    ) -> None:
        self.cfg = cfg
        self.model = model
        self.loss_fn = loss_fn
        self.exchange = exchange
        self.flat = FlatParameters(model)
        self.total_steps = total_rounds * cfg.primal_steps
        self.step_count = 0
        self.optimizer = self._new_optimizer()

    def _new_optimizer(self) -> torch.optim.Optimizer:
        lr = log_linear_lr(self.cfg.lr, self.cfg.lr_final, self.step_count, self.total_steps)
        return OPTIMIZERS[self.cfg.optimizer](self.flat.params, lr=lr)

    def communicate(self, k: int) -> None:
        """Exchange with neighbours and update algorithm state for round k (default: nothing)."""

    def extra_grad(self) -> torch.Tensor | None:
        """Gradient [P] of the non-data part of the objective at the current Θ (default: none)."""
        return None

    def extra_objective(self) -> float:
        """Value of the non-data part of the objective at the current Θ (default: 0)."""
        return 0.0

    def end_round(self, k: int) -> None:
        """Hook after the primal steps of round k (e.g. ρ growth)."""

    def round(self, k: int) -> RoundStats:
        sent0, recv0 = self.exchange.ledger.sent, self.exchange.ledger.received
        t0 = time.perf_counter()
        self.communicate(k)
        t1 = time.perf_counter()
        if self.cfg.reset_optimizer:
            self.optimizer = self._new_optimizer()
        total = 0.0
        for _ in range(self.cfg.primal_steps):
            total += self._step()
        objective = total / self.cfg.primal_steps + self.extra_objective()
        self.end_round(k)
        t2 = time.perf_counter()
        return RoundStats(
            loss=total / self.cfg.primal_steps,
            objective=objective,
            compute_s=t2 - t1,
            comm_s=t1 - t0,
            bytes_sent=self.exchange.ledger.sent - sent0,
            bytes_received=self.exchange.ledger.received - recv0,
        )

    def _step(self) -> float:
        lr = log_linear_lr(self.cfg.lr, self.cfg.lr_final, self.step_count, self.total_steps)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        self.flat.zero_grad()
        loss = self.loss_fn()
        loss.backward()
        extra = self.extra_grad()
        if extra is not None:
            self.flat.grad.add_(extra)
        self.optimizer.step()
        self.step_count += 1
        return float(loss.detach())
