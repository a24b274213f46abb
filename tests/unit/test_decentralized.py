"""DSGD, DSGT and C-ADMM under the communication schedule, on the quadratic of quadratic.py.

Loopback threads and real gloo processes must agree exactly; dropped links and rare
communication must neither deadlock nor keep C-ADMM and DSGT from the consensus optimum.
"""

from __future__ import annotations

import numpy as np
from quadratic import make_agent, trajectory

from ddnerf.algorithms import AlgorithmConfig, CADMMConfig, DSGDConfig, DSGTConfig
from ddnerf.comm import HEADER_BYTES, LoopbackHub
from ddnerf.comm.schedule import CommConfig, CommSchedule
from ddnerf.comm.topology import TopologyConfig, build_graph

SGD = {"optimizer": "sgd", "reset_optimizer": False}
DSGT = DSGTConfig(name="dsgt", primal_steps=1, lr=0.05, lr_final=0.05, **SGD)
# DSGD with a constant step stalls O(α) away from Θ*; a decaying step closes the gap
DSGD = DSGDConfig(name="dsgd", primal_steps=1, lr=0.1, lr_final=1e-4, **SGD)
CADMM = CADMMConfig(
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
