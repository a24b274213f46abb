"""Restarts across machines: two launches on localhost stand in for two nodes; only one node's
agent is killed, and both torchruns restart their agents. The group agrees on one attempt id
through the store (``dist.agree_attempt``) and resumes bit-identically. (Under torch 2.13 on one
machine the test also passes with per-machine restart counts as keys: it guards the restart,
while tests/unit/test_attempt.py checks the agreement itself.)"""

from __future__ import annotations

import pytest
from test_reliability import BASE, KILL, assert_same_run, launch_two_nodes, results
from test_train import run

pytestmark = pytest.mark.slow
SAME = BASE + ["train.threads=1"]  # one node's agent alone would take every core: other sums


def test_one_node_restarted_and_the_team_resumes_bit_identically(tmp_path):
    clean = tmp_path / "clean"
    proc = run(SAME, clean)
    assert proc.returncode == 0, proc.stderr[-3000:]
    killed = tmp_path / "killed"
    procs, outs = launch_two_nodes(killed, SAME + KILL, max_restarts=1)
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0, err[-3000:]
    errs = [err for _, err in outs]
    assert sum("exitcode: -9" in err for err in errs) == 1  # one node saw its agent killed
    assert results(killed)["resumed_from"] == [5]
    assert_same_run(killed, clean)
