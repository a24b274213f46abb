"""DSGD, DSGT and C-ADMM on the quadratic consensus problem, run for hundreds of rounds, with
dropped links and rare exchanges (in one process, but too long for the fast loop)."""

from __future__ import annotations

import pytest
from quadratic import problem
from test_decentralized import CASES, DSGT, SGD, loopback_run, schedule, worst_error

from ddnerf.algorithms import DSGDConfig, DSGTConfig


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
    const = DSGDConfig(name="dsgd", primal_steps=1, lr=0.05, lr_final=0.05, **SGD)
    dsgd = loopback_run(4, const, 400, schedule(4))
    dsgt = loopback_run(4, DSGT, 400, schedule(4))
    assert worst_error([t[-1] for t in dsgd], optimum) > 0.05
    assert worst_error([t[-1] for t in dsgt], optimum) < 1e-4


def test_dsgt_with_several_steps_per_round_and_adam() -> None:
    _, _, optimum = problem(3)
    cfg = DSGTConfig(name="dsgt", primal_steps=5, lr=0.05, lr_final=1e-4, optimizer="adam",
                          reset_optimizer=False)
    trajs = loopback_run(3, cfg, 400, schedule(3))
    assert worst_error([t[-1] for t in trajs], optimum) < 1e-3


@pytest.mark.parametrize("name", ["cadmm", "dsgd", "dsgt"])
@pytest.mark.parametrize("comm", [{"drop_prob": 0.5}, {"every": 4}])
def test_dropped_links_and_rare_communication_still_reach_it(name, comm) -> None:
    cfg, rounds, tol = CASES[name]
    _, _, optimum = problem(4)
    trajs = loopback_run(4, cfg, rounds, schedule(4, "ring", seed=5, **comm))
    assert worst_error([t[-1] for t in trajs], optimum) < tol
