"""C-ADMM still reaches the consensus optimum under each codec and with the overlapped link, over
hundreds of rounds (in one process, but too long for the fast loop)."""

from __future__ import annotations

import numpy as np
import pytest
import quadratic
from test_wire import ALGO

from ddnerf.comm import LoopbackHub
from ddnerf.comm.schedule import CommConfig, CommSchedule
from ddnerf.comm.topology import TopologyConfig, build_graph


def _cadmm(ex, comm: CommConfig, rounds: int) -> np.ndarray:
    ex.configure(comm)
    schedule = CommSchedule(ex.graph, comm)
    algo = quadratic.make_agent(ex.rank, ex.graph.n, ex, ALGO, rounds, schedule)
    out = quadratic.trajectory(algo, rounds)
    algo.finish_pending()
    return out


@pytest.mark.parametrize(
    "comm",
    [
        CommConfig(compress="topk", topk_fraction=0.25),
        CommConfig(compress="int8"),
        CommConfig(compress="fp16"),
        CommConfig(overlap=True),
        CommConfig(overlap=True, compress="fp16"),
    ],
    ids=["topk", "int8", "fp16", "overlap", "overlap-fp16"],
)
def test_cadmm_still_reaches_the_consensus_optimum(comm):
    n, rounds = 3, 600
    _, _, optimum = quadratic.problem(n)
    ring = build_graph(TopologyConfig(name="ring"), n)
    runs = LoopbackHub(ring).run(_cadmm, comm, rounds)
    for traj in runs:
        assert np.abs(traj[-1] - optimum).max() < 1e-3, np.abs(traj[-1] - optimum).max()
