"""The command line as a user types it: foreign keys refused before any agent starts (the team
size from torchrun and a run without leaked-resource warnings: test_train.py)."""

from __future__ import annotations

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
