"""A whole run with the team's key while a rogue process, which knows where the group's store
is but not the key, writes forged entries into it: the run ends bit-identical to a clean one."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_reliability import BASE, assert_same_run
from test_train import run

from ddnerf.comm.auth import KEY_ENV

pytestmark = pytest.mark.slow

KEY = "9f3a1c0e7b2d4f6a8c1e3b5d7f9a2c4e"

ROGUE = r"""
import glob, sys, time
import torch.distributed as dist
run_dir = sys.argv[1]
deadline = time.monotonic() + 120
while not glob.glob(run_dir + "/.store-*") and time.monotonic() < deadline:
    time.sleep(0.05)
path = glob.glob(run_dir + "/.store-*")[0]
store = dist.PrefixStore("ddnerf/", dist.FileStore(path, 1000))
for key in ("stopped", "stopped/0", "stopped/1"):  # both forms of a stop notice
    store.set(key, "agent 1: told to stop by a stranger " + "0" * 64)
print("rogue wrote", path, flush=True)
"""


def keyed_run(
    tmp_path: Path, run_dir: Path, rogue: bool
) -> tuple[subprocess.CompletedProcess, str]:
    key = tmp_path / "team.key"
    key.write_text(KEY + "\n")
    key.chmod(0o600)
    os.environ[KEY_ENV] = str(key)
    try:
        proc = None
        if rogue:
            proc = subprocess.Popen(
                [sys.executable, "-c", ROGUE, str(run_dir)], stdout=subprocess.PIPE, text=True
            )
            time.sleep(0.5)  # it watches the run folder before the run starts
        done = run(BASE, run_dir, timeout=300)
        said = proc.communicate(timeout=60)[0] if proc else ""
    finally:
        del os.environ[KEY_ENV]
    return done, said


def test_a_rogue_without_the_key_changes_nothing(tmp_path):
    clean, _ = keyed_run(tmp_path, tmp_path / "clean", rogue=False)
    assert clean.returncode == 0, clean.stderr[-3000:]
    attacked, said = keyed_run(tmp_path, tmp_path / "attacked", rogue=True)
    assert attacked.returncode == 0, attacked.stderr[-3000:]
    assert said.startswith("rogue wrote"), said
    assert "ignored a stop notice in agent 1's name in the group's store" in attacked.stderr
    assert_same_run(tmp_path / "attacked", tmp_path / "clean")
    for path in (tmp_path / "attacked").rglob("*"):  # the key is in no file of the run
        assert not path.is_file() or KEY.encode() not in path.read_bytes(), path
    assert KEY not in attacked.stdout + attacked.stderr
