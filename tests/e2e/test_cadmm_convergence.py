"""C-ADMM on the quadratic consensus problem, run for hundreds of rounds: every agent ends at the
optimum (in one process, but too long for the fast loop)."""

from __future__ import annotations

import numpy as np
import pytest
from quadratic import problem
from test_cadmm import loopback_run

from ddnerf.algorithms import CADMMConfig


@pytest.mark.parametrize("topology", ["ring", "line", "complete"])
def test_loopback_cadmm_reaches_consensus_optimum(topology: str) -> None:
    n = 4
    _, _, optimum = problem(n)
    finals = [traj[-1] for traj in loopback_run(n, topology)]
    for theta in finals:
        np.testing.assert_allclose(theta, optimum, atol=1e-4)


def test_adam_rebuilt_every_round_reaches_it() -> None:
    # the NeRF default: Adam with fresh moments each round and a decaying learning rate
    # (a persistent Adam carries momentum across dual updates and stalls ~0.1 away here)
    n = 4
    _, _, optimum = problem(n)
    cfg = CADMMConfig(
        name="cadmm", primal_steps=5, rho=0.5, optimizer="adam", lr=0.05, lr_final=1e-4
    )
    assert cfg.reset_optimizer
    for theta in (traj[-1] for traj in loopback_run(n, "ring", cfg)):
        np.testing.assert_allclose(theta, optimum, atol=1e-3)
