"""Configuration of the optimisation algorithm (the ``algorithm`` config group)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class AlgorithmConfig:
    """How each agent optimises its copy of the field.

    Attributes:
        name: ``cadmm`` (consensus ADMM over the communication graph), ``dsgd`` (decentralised
            SGD: mix with the neighbours, then descend), ``dsgt`` (gradient tracking),
            ``centralized`` (one agent holding every training view: the upper bound) or
            ``independent`` (every agent alone on its own views, no communication: the lower
            bound).
        primal_steps: B, optimiser steps per communication round, each on a fresh ray batch.
            Centralized and independent runs take the same rounds × B steps, so every comparison
            is at equal compute per agent.
        rho: ρ, the C-ADMM penalty and dual step. The data loss is the batch mean of
            ``||Ĉ(r) − C(r)||²``, so ρ does not depend on the batch size.
        rho_growth: ρ is multiplied by this after every round (DiNNO uses 1.0003–1.0004).
        optimizer: ``adam`` or ``sgd``, the optimiser of the primal steps.
        lr: learning rate (DSGD's and DSGT's step size α) at the first step.
        lr_final: learning rate at the last step; in between it decays log-linearly
            (``lr_t = lr · (lr_final / lr)^(t / T)`` over T = rounds × B steps).
        reset_optimizer: rebuild the optimiser (fresh Adam moments) at the start of every round,
            as DiNNO does; ``false`` keeps one persistent optimiser (the DSGD/DSGT default).
        mixing: DSGD/DSGT mixing weights: ``metropolis`` (``W_ij = 1/(1 + max(deg_i, deg_j))``)
            or ``uniform`` (``W_ij = 1/(1 + max degree)``: symmetric, and 1/(1 + deg) on regular
            graphs such as rings and complete graphs).
        robust: C-ADMM's defence against a neighbour that sends finite but wrong weights
            (``ddnerf.algorithms.robust``): ``none``, ``drop`` (a link whose consensus distance
            is over 3x its recent median is down for the round), ``clip`` (pulled in to that
            distance instead) or ``auto`` (the recommended rule: ``drop``).
    """

    name: str = "cadmm"
    primal_steps: int = 5
    rho: float = 1e-3
    rho_growth: float = 1.0
    optimizer: str = "adam"
    lr: float = 5e-3
    lr_final: float = 5e-4
    reset_optimizer: bool = True
    mixing: str = "metropolis"
    robust: str = "none"

    def __post_init__(self) -> None:
        from ddnerf.algorithms import ALGORITHMS, OPTIMIZERS  # registries live with the classes

        if self.name not in ALGORITHMS:
            raise ValueError(
                f"algorithm.name={self.name!r} is unknown; valid: {', '.join(sorted(ALGORITHMS))}"
            )
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(
                f"algorithm.optimizer={self.optimizer!r} is unknown; "
                f"valid: {', '.join(sorted(OPTIMIZERS))}"
            )
        from ddnerf.comm.topology import MIXING_WEIGHTS

        if self.mixing not in MIXING_WEIGHTS:
            raise ValueError(
                f"algorithm.mixing={self.mixing!r} is unknown; "
                f"valid: {', '.join(sorted(MIXING_WEIGHTS))}"
            )
        from ddnerf.algorithms.robust import ROBUST_RULES

        if self.robust not in ROBUST_RULES:
            raise ValueError(
                f"algorithm.robust={self.robust!r} is unknown; valid: {', '.join(ROBUST_RULES)}"
            )
        if self.primal_steps < 1:
            raise ValueError(f"algorithm.primal_steps={self.primal_steps} must be >= 1")
        for field_name in ("rho", "rho_growth", "lr", "lr_final"):
            value = getattr(self, field_name)
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"algorithm.{field_name}={value} must be a finite number > 0")
