"""DSGD, DSGT and C-ADMM under the communication schedule, on the quadratic of quadratic.py.

Loopback threads and real gloo processes must agree exactly; dropped links and rare
communication must neither deadlock nor keep C-ADMM and DSGT from the consensus optimum.
"""

from __future__ import annotations

import numpy as np
import pytest
from quadratic import make_agent, problem, trajectory

from ddnerf.algorithms import AlgorithmConfig
from ddnerf.comm.exchange import HEADER_BYTES, LoopbackHub
from ddnerf.comm.schedule import CommConfig, CommSchedule
from ddnerf.comm.topology import TopologyConfig, build_graph

SGD = {"optimizer": "sgd", "reset_optimizer": False}
DSGT = AlgorithmConfig(name="dsgt", primal_steps=1, lr=0.05, lr_final=0.05, **SGD)
# DSGD with a constant step stalls O(α) away from Θ*; a decaying step closes the gap
DSGD = AlgorithmConfig(name="dsgd", primal_steps=1, lr=0.1, lr_final=1e-4, **SGD)
CADMM = AlgorithmConfig(
    name="cadmm", primal_steps=5, rho=0.5, optimizer="sgd", lr=0.05, lr_final=0.05
)
CASES = {"dsgt": (DSGT, 400, 1e-4), "dsgd": (DSGD, 1000, 0.08), "cadmm": (CADMM, 400, 1e-4)}


def schedule(n: int, topology: str = "ring", seed: int = 0, **comm) -> CommSchedule:
    return CommSchedule(build_graph(TopologyConfig(name=topology), n), CommConfig(**comm), seed)


def loopback_run(n: int, cfg: AlgorithmConfig, rounds: int, sched: CommSchedule):
    hub = LoopbackHub(sched.potential)
    return hub.run(lambda ex: trajectory(make_agent(ex.rank, n, ex, cfg, rounds, sched), rounds))


def worst_error(finals, optimum) -> float:
    return max(float(np.linalg.norm(f - optimum)) for f in finals)


@pytest.mark.parametrize("name", ["dsgd", "dsgt"])
@pytest.mark.parametrize("topology", ["ring", "line", "complete"])
def test_loopback_reaches_the_consensus_optimum(name, topology) -> None:
    cfg, rounds, tol = CASES[name]
    _, _, optimum = problem(4)
    trajs = loopback_run(4, cfg, rounds, schedule(4, topology))
    assert worst_error([t[-1] for t in trajs], optimum) < tol


def test_dsgd_with_a_constant_step_stalls_and_dsgt_does_not() -> None:
    # the reason gradient tracking exists: same constant α, same rounds
    _, _, optimum = problem(4)
    const = AlgorithmConfig(name="dsgd", primal_steps=1, lr=0.05, lr_final=0.05, **SGD)
    dsgd = loopback_run(4, const, 400, schedule(4))
    dsgt = loopback_run(4, DSGT, 400, schedule(4))
    assert worst_error([t[-1] for t in dsgd], optimum) > 0.05
    assert worst_error([t[-1] for t in dsgt], optimum) < 1e-4


def test_dsgt_with_several_steps_per_round_and_adam() -> None:
    _, _, optimum = problem(3)
    cfg = AlgorithmConfig(name="dsgt", primal_steps=5, lr=0.05, lr_final=1e-4, optimizer="adam",
                          reset_optimizer=False)  # fmt: skip
    trajs = loopback_run(3, cfg, 400, schedule(3))
    assert worst_error([t[-1] for t in trajs], optimum) < 1e-3


@pytest.mark.parametrize("name", ["cadmm", "dsgd", "dsgt"])
@pytest.mark.parametrize("comm", [{"drop_prob": 0.5}, {"every": 4}])
def test_dropped_links_and_rare_communication_still_reach_it(name, comm) -> None:
    cfg, rounds, tol = CASES[name]
    _, _, optimum = problem(4)
    trajs = loopback_run(4, cfg, rounds, schedule(4, "ring", seed=5, **comm))
    assert worst_error([t[-1] for t in trajs], optimum) < tol


def test_ledger_with_every_4_is_exactly_a_quarter() -> None:
    def sent(every: int) -> list[int]:
        sched = schedule(3, "ring", every=every)
        hub = LoopbackHub(sched.potential)

        def agent(ex):
            trajectory(make_agent(ex.rank, 3, ex, CADMM, 40, sched), 40)
            return ex.ledger.sent, ex.ledger.received

        return hub.run(agent)

    full, quarter = sent(1), sent(4)
    message = HEADER_BYTES + 4 * 8  # header and DIM float64
    assert full[0] == (40 * 2 * message, 40 * 2 * message)  # rounds × neighbours × message
    for a in range(3):
        assert quarter[a][0] * 4 == full[a][0] and quarter[a][1] * 4 == full[a][1]


def test_dsgt_sends_twice_the_bytes_of_dsgd() -> None:
    def received(cfg) -> int:
        sched = schedule(3)
        hub = LoopbackHub(sched.potential)

        def agent(ex):
            trajectory(make_agent(ex.rank, 3, ex, cfg, 10, sched), 10)
            return ex.ledger.received

        return hub.run(agent)[0]

    # one message per neighbour and round: DSGT's payload is twice DSGD's, the header the same
    assert received(DSGD) == 10 * 2 * (HEADER_BYTES + 4 * 8)
    assert received(DSGT) == 10 * 2 * (HEADER_BYTES + 2 * 4 * 8)
