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


def problem(
    n_agents: int, seed: int = 0, scene: bool = False, dim: int = DIM
) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """``(A_i, b_i, Θ*)`` with Θ of ``dim`` values (each A_i has 3/4 as many rows: alone it
    cannot pin Θ down); with ``scene``, every b_i measures one shared x (``b_i = A_i x`` plus a
    little noise), as robots that see one world do, instead of being drawn on its own."""
    rng = np.random.default_rng(seed)
    rows = ROWS * dim // DIM
    a = [rng.normal(size=(rows, dim)) for _ in range(n_agents)]
    b = [rng.normal(size=rows) for _ in range(n_agents)]
    if scene:
        x = rng.normal(size=dim)
        b = [ai @ x + 0.1 * bi for ai, bi in zip(a, b)]
    gram = sum(ai.T @ ai for ai in a)
    optimum = np.linalg.solve(gram, sum(ai.T @ bi for ai, bi in zip(a, b)))
    return a, b, optimum


class Vector(nn.Module):
    def __init__(self, dim: int = DIM) -> None:
        super().__init__()
        self.theta = nn.Parameter(torch.zeros(dim, dtype=torch.float64))


def make_agent(
    rank: int,
    n: int,
    exchange,
    cfg: AlgorithmConfig,
    rounds: int,
    schedule: CommSchedule | None = None,
    scene: bool = False,
    noise: float = 0.0,
    dim: int = DIM,
):
    """Agent ``rank`` of the n-agent problem (``problem``), running ``cfg.name`` over
    ``exchange``; ``noise`` adds a fresh N(0, noise²) vector to every gradient, as a batch of
    rays does to a field's."""
    a, b, _ = problem(n, scene=scene, dim=dim)
    model = Vector(dim)
    a_t, b_t = torch.from_numpy(a[rank]), torch.from_numpy(b[rank])
    gen = torch.Generator().manual_seed(rank)

    def loss_fn() -> torch.Tensor:
        loss = 0.5 * (a_t @ model.theta - b_t).square().sum()
        if noise:
            xi = torch.randn(dim, generator=gen, dtype=torch.float64)
            loss = loss + noise * torch.dot(xi, model.theta)
        return loss

    return ALGORITHMS[cfg.name](cfg, model, loss_fn, exchange, rounds, schedule)


def trajectory(algo, rounds: int) -> np.ndarray:
    """Θ after every round, [rounds, DIM]."""
    out = []
    for k in range(rounds):
        algo.round(k)
        out.append(algo.flat.data.detach().numpy().copy())
    return np.stack(out)
