"""C-ADMM over a real gloo group of processes ends where the loopback run ends."""

from __future__ import annotations

import numpy as np
from gloo import run_group
from quadratic import problem
from test_cadmm import loopback_run, make_agent, trajectory

from ddnerf.comm import GlooExchange
from ddnerf.comm.topology import TopologyConfig, build_graph


def gloo_agent(rank: int, world_size: int, topology: str) -> np.ndarray:
    graph = build_graph(TopologyConfig(name=topology), world_size)
    return trajectory(make_agent(rank, world_size, GlooExchange(graph, rank)))


def test_gloo_matches_loopback(tmp_path) -> None:
    n = 2
    gloo = run_group(gloo_agent, n, tmp_path, "ring")
    loop = loopback_run(n, "ring")
    _, _, optimum = problem(n)
    for rank in range(n):
        np.testing.assert_array_equal(gloo[rank], loop[rank])
        np.testing.assert_allclose(gloo[rank][-1], optimum, atol=1e-4)
