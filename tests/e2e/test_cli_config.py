"""The command line as a user types it: foreign keys refused before any agent starts, the team
size from torchrun, and a run that ends without leaked-resource warnings."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]


def run(args: list[str], cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout, check=False
    )


@pytest.mark.parametrize(
    "args, line",
    [
        (["algorithm=dsgd", "algorithm.rho=0.5"], "algorithm.rho: not a setting of dsgd"),
        (["model=small", "model.w_depth=1"], "model.w_depth: not a setting of nerf"),
        (["-m", "model=small,sdf", "model.w_depth=1"], "model.w_depth: not a setting of nerf"),
    ],
)
def test_a_foreign_key_stops_the_command_in_one_line(tmp_path, args, line):
    out = run([sys.executable, "-m", "ddnerf.train", *args], tmp_path)
    assert out.returncode == 2
    errors = [x for x in out.stderr.splitlines() if x.strip()]
    assert errors == [errors[0]] and errors[0].startswith(f"ddnerf: error: {line}")
    assert not any(tmp_path.iterdir())  # no run folder, no multirun folder: nothing started


def test_torchrun_sets_the_team_size_and_the_run_ends_cleanly(tmp_path):
    run_dir = tmp_path / "run"
    args = ["model=tiny", "train.rounds=5", "train.progress=false", f"hydra.run.dir={run_dir}"]
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2"]
    out = run([*torchrun, "-m", "ddnerf.train", *args], tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    results = json.loads((run_dir / "results.json").read_text())
    assert results["agents"] == 2 and len(results["per_agent"]) == 2
    assert results["config"]["agents"] == 2
    refused = run([*torchrun, "-m", "ddnerf.train", "agents=3", *args[:-1]], tmp_path)
    assert refused.returncode != 0
    assert "agents=3 but torchrun started 2 processes" in refused.stderr


def test_a_self_spawned_run_leaves_no_leaked_resources(tmp_path):
    run_dir = tmp_path / "run"
    args = ["agents=2", "model=tiny", "train.rounds=3", f"hydra.run.dir={run_dir}"]
    out = run([sys.executable, "-m", "ddnerf.train", *args], tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "leaked" not in out.stderr and "resource_tracker" not in out.stderr
    assert not list(run_dir.glob(".store-*"))  # the rendezvous store is gone
