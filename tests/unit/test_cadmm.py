"""C-ADMM on a quadratic whose consensus optimum is known in closed form (see quadratic.py)."""

from __future__ import annotations

import numpy as np
import pytest
import quadratic
import torch
from quadratic import problem

from ddnerf.algorithms import AlgorithmConfig, CADMMConfig
from ddnerf.algorithms.cadmm import dual_update, penalty_grad, penalty_value
from ddnerf.comm import LoopbackHub
from ddnerf.comm.topology import TopologyConfig, build_graph

ALGO = CADMMConfig(
    name="cadmm", primal_steps=5, rho=0.5, optimizer="sgd", lr=0.05, lr_final=0.05
)
ROUNDS = 400


def make_agent(rank: int, n: int, exchange, algo_cfg=ALGO, rounds=ROUNDS):
    return quadratic.make_agent(rank, n, exchange, algo_cfg, rounds)


def trajectory(algo, rounds=ROUNDS) -> np.ndarray:
    return quadratic.trajectory(algo, rounds)


def loopback_run(n: int, topology: str, cfg: AlgorithmConfig = ALGO) -> list[np.ndarray]:
    hub = LoopbackHub(build_graph(TopologyConfig(name=topology), n))
    return hub.run(lambda exchange: trajectory(make_agent(exchange.rank, n, exchange, cfg)))


def test_dual_update_by_hand() -> None:
    # p = [1, 0], Θ_i = [1, 2], neighbours [0, 2] and [2, 2], ρ = 0.5:
    # Σ_j (Θ_i − Θ_j) = [1, 0] + [−1, 0] = [0, 0] → p stays [1, 0]
    p = torch.tensor([1.0, 0.0])
    theta = torch.tensor([1.0, 2.0])
    nsum = torch.tensor([0.0, 2.0]) + torch.tensor([2.0, 2.0])
    assert torch.allclose(dual_update(p, theta, nsum, 2, 0.5), torch.tensor([1.0, 0.0]))
    # one neighbour [0, 0]: p + 0.5·[1, 2] = [1.5, 1.0]
    assert torch.allclose(dual_update(p, theta, torch.zeros(2), 1, 0.5), torch.tensor([1.5, 1.0]))


def test_penalty_gradient_and_value_match_autograd() -> None:
    gen = torch.Generator().manual_seed(0)
    theta_k, p, x = (torch.randn(6, generator=gen, dtype=torch.float64) for _ in range(3))
    nbrs = [torch.randn(6, generator=gen, dtype=torch.float64) for _ in range(3)]
    rho = 0.7
    x.requires_grad_(True)
    value = x @ p + rho * sum((x - (theta_k + t) / 2).square().sum() for t in nbrs)
    (grad,) = torch.autograd.grad(value, x)
    anchors = sum((theta_k + t) / 2 for t in nbrs)  # Σ_j m_j
    assert torch.allclose(penalty_grad(x.detach(), p, anchors, len(nbrs), rho), grad)
    anchor_sq = sum(float(((theta_k + t) / 2).square().sum()) for t in nbrs)
    got = penalty_value(x.detach(), p, anchors, anchor_sq, len(nbrs), rho)
    assert got == pytest.approx(float(value.detach()), rel=1e-10)


def test_independent_agents_do_not_reach_it() -> None:
    # the control: without the exchange each agent stays at its own least-squares solution
    n = 3
    _, _, optimum = problem(n)
    cfg = AlgorithmConfig(
        name="independent", primal_steps=5, optimizer="sgd", lr=0.05, lr_final=0.05
    )
    hub = LoopbackHub(build_graph(TopologyConfig(name="ring"), n))
    theta = trajectory(make_agent(0, n, hub.exchange_for(0), cfg))[-1]
    assert np.linalg.norm(theta - optimum) > 0.1
