"""A consensus problem with a closed-form optimum, for the algorithm tests.

Agent i holds f_i(Θ) = ½ ||A_i Θ − b_i||²; the minimiser of Σ_i f_i subject to consensus is
Θ* = (Σ_i A_iᵀ A_i)⁻¹ Σ_i A_iᵀ b_i, which no single agent can find from its own data alone.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ddnerf.algorithms import ALGORITHMS, AlgorithmConfig
from ddnerf.comm.schedule import CommSchedule

DIM, ROWS = 4, 3  # each agent's A_i is 3×4: rank-deficient alone, full rank together


def problem(n_agents: int, seed: int = 0) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    rng = np.random.default_rng(seed)
    a = [rng.normal(size=(ROWS, DIM)) for _ in range(n_agents)]
    b = [rng.normal(size=ROWS) for _ in range(n_agents)]
    gram = sum(ai.T @ ai for ai in a)
    optimum = np.linalg.solve(gram, sum(ai.T @ bi for ai, bi in zip(a, b)))
    return a, b, optimum


class Vector(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.theta = nn.Parameter(torch.zeros(DIM, dtype=torch.float64))


def make_agent(
    rank: int,
    n: int,
    exchange,
    cfg: AlgorithmConfig,
    rounds: int,
    schedule: CommSchedule | None = None,
):
    """Agent ``rank`` of the n-agent problem, running ``cfg.name`` over ``exchange``."""
    a, b, _ = problem(n)
    model = Vector()
    a_t, b_t = torch.from_numpy(a[rank]), torch.from_numpy(b[rank])

    def loss_fn() -> torch.Tensor:
        return 0.5 * (a_t @ model.theta - b_t).square().sum()

    return ALGORITHMS[cfg.name](cfg, model, loss_fn, exchange, rounds, schedule)


def trajectory(algo, rounds: int) -> np.ndarray:
    """Θ after every round, [rounds, DIM]."""
    out = []
    for k in range(rounds):
        algo.round(k)
        out.append(algo.flat.data.detach().numpy().copy())
    return np.stack(out)
