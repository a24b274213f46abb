"""Per-layer gradient norms (paper Fig. 6): measured from the flat gradient, per watched layer."""

from __future__ import annotations

import math

import torch

from ddnerf.algorithms import ALGORITHMS
from ddnerf.algorithms.base import Algorithm, layer_norms
from ddnerf.algorithms.config import AlgorithmConfig
from ddnerf.comm import LoopbackHub
from ddnerf.comm.topology import Graph
from ddnerf.models import NeRFConfig, build_model, density_layers


def test_layer_norms_cover_each_span() -> None:
    grad = torch.tensor([3.0, 4.0, 1.0, 2.0, 2.0])
    spans = {"a": [(0, 2)], "b": [(2, 3), (3, 5)]}
    assert layer_norms(grad, spans) == {"a": 5.0, "b": 3.0}


def test_density_layers_are_the_trunks_of_both_fields() -> None:
    model = build_model(NeRFConfig(depth=3, width=8, n_coarse=4, n_fine=4, fine=True))
    layers = density_layers(model)
    assert list(layers) == ["coarse.0", "coarse.1", "coarse.2", "fine.0", "fine.1", "fine.2"]
    assert layers["fine.1"][0] is model.fine.trunk[1].weight


class PlusOne(Algorithm):
    """Adds 1 to every gradient entry: the objective's gradient is then g + 1."""

    def adjust_grad(self, grad: torch.Tensor) -> None:
        grad.add_(1.0)


def _setup(cls):
    torch.manual_seed(0)
    model = build_model(NeRFConfig(depth=2, width=8, n_coarse=4, n_fine=0, fine=False))
    points = torch.randn(16, 3)

    def loss_fn() -> torch.Tensor:
        rgb, sigma = model.coarse(points, points)
        return rgb.square().mean() + sigma.mean()

    exchange = LoopbackHub(Graph(1, ())).exchange_for(0)
    cfg = AlgorithmConfig(name="independent", primal_steps=1, lr=1e-3)
    algo = cls(cfg, model, loss_fn, exchange, total_rounds=4)
    algo.watch(density_layers(model))
    return algo, model, loss_fn


def test_round_reports_data_and_objective_norms_of_each_layer() -> None:
    algo, model, loss_fn = _setup(PlusOne)
    # the gradient at the current Θ, computed by hand before the step
    first = model.coarse.trunk[0]
    grads = torch.autograd.grad(loss_fn(), [first.weight, first.bias])
    data = math.sqrt(sum(float(g.square().sum()) for g in grads))
    shifted = math.sqrt(sum(float((g + 1).square().sum()) for g in grads))
    stats = algo.round(0, grad_norms=True)
    assert stats.grad_norms is not None
    assert math.isclose(stats.grad_norms["data"]["coarse.0"], data, rel_tol=1e-5)
    assert math.isclose(stats.grad_norms["objective"]["coarse.0"], shifted, rel_tol=1e-5)
    assert algo.round(1).grad_norms is None  # only when asked for


def test_without_extra_terms_both_norms_agree() -> None:
    algo, _, _ = _setup(ALGORITHMS["independent"])
    norms = algo.round(0, grad_norms=True).grad_norms
    assert norms["data"] == norms["objective"]
