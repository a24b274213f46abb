"""Restarts across machines: two launches of launch/multi_node.sh on localhost stand in for two
nodes (the one test of that script: the team forms across the nodes, trains and ends).

Node 0's agent is busy (stalled in round 7) when node 1's agent is killed. Node 1's torchrun
restarts its agent and counts a restart; node 0's torchrun restarts its healthy agent to let
node 1 back in and does not count one, since torchrun counts only the restarts a machine's own
agents caused (pytorch/pytorch#108158, #135712). The two agents of the new attempt thus see
restart counts 0 and 1. Keyed by that count, node 0 would read the addresses the old group left
in the store and fail to connect; the attempt id the group agrees on through the store
(``rendezvous.agree_attempt``) brings both into one group, and the team resumes bit-identically.
tests/unit/test_attempt.py checks the agreement itself.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_reliability import BASE, assert_same_run, results
from test_train import REPO

from ddnerf import checkpoint

pytestmark = pytest.mark.slow
BUSY = ["fault.stall_round=7", "fault.rank=0", "fault.stall_s=60"]  # node 0, in round 7


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def node_env(run_dir: Path, max_restarts: int = 0) -> dict:
    """The environment of launch/multi_node.sh for two nodes of a c10d rendezvous on
    127.0.0.1 (NODE_RANK is added per node)."""
    env = dict(os.environ, OMP_NUM_THREADS="1", GLOO_SOCKET_IFNAME="lo", NNODES="2")
    env.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(_free_port()), RUN_DIR=str(run_dir))
    env.update(MAX_RESTARTS=str(max_restarts), RDZV_ID=f"test-{os.getpid()}-{time.time_ns()}")
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env['PATH']}"  # this torchrun
    return env


def start_node(env: dict, node: int, args: list[str]) -> subprocess.Popen:
    """launch/multi_node.sh as node ``node``."""
    args = [a for a in args if not a.startswith("agents=")]  # the script sets agents
    return subprocess.Popen(
        ["bash", str(REPO / "launch" / "multi_node.sh"), *args],
        cwd=REPO,
        env=dict(env, NODE_RANK=str(node)),
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def logged_round(run_dir) -> int:
    """The last round in the run's metrics (both agents' lines are written together)."""
    try:
        lines = (run_dir / "metrics.jsonl").read_text().splitlines()
        return max((json.loads(x)["round"] for x in lines if x.strip()), default=-1)
    except (OSError, json.JSONDecodeError):  # not there yet, or being written
        return -1


def wait_for(done, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not done():
        assert time.monotonic() < deadline, f"no {what} within {timeout_s} s"
        time.sleep(0.2)


def test_one_node_restarted_and_the_team_resumes_bit_identically(tmp_path, clean):
    killed = tmp_path / "killed"
    env = node_env(killed, max_restarts=1)
    nodes = [start_node(env, node, BASE + BUSY) for node in (0, 1)]
    ckpt = [checkpoint.agent_path(killed, 5, r) for r in (0, 1)]
    wait_for(lambda: all(p.exists() for p in ckpt), 300, "checkpoint of round 5")
    wait_for(lambda: logged_round(killed) >= 6, 300, "metrics of round 6")
    time.sleep(3)  # node 0's agent is in its stall by now; node 1's waits for it
    agents = subprocess.run(["pgrep", "-P", str(nodes[1].pid)], capture_output=True, text=True)
    for pid in agents.stdout.split():  # node 1's agent, not its torchrun
        os.kill(int(pid), signal.SIGKILL)
    outs = [p.communicate(timeout=400) for p in nodes]
    for p, (_, err) in zip(nodes, outs):
        assert p.returncode == 0, err[-3000:]
    assert "exitcode: -9" in outs[1][1]  # node 1 saw its agent killed ...
    assert "exitcode" not in outs[0][1]  # ... node 0's agent never failed
    res = results(killed)
    assert res["agents"] == 2 and [a["rank"] for a in res["per_agent"]] == [0, 1]
    assert res["resumed_from"] == [5]
    assert_same_run(killed, clean)
