"""``train.device=cuda`` on a machine without CUDA stops the command in one line, exit code 2,
before any agent starts."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA"),
]

ROOT = Path(__file__).resolve().parents[2]


def test_cuda_without_cuda_is_refused_in_one_line(tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "ddnerf.train", "train.device=cuda", "model=tiny"]
    out = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    errors = [x for x in out.stderr.splitlines() if x.strip()]
    assert errors == [
        "ddnerf: error: train.device=cuda but CUDA is not available here "
        f"(torch {torch.__version__}); use train.device=auto or train.device=cpu"
    ]
    assert not any(tmp_path.iterdir())  # nothing started
