"""Runs that tests in several modules of tests/e2e compare with."""

from __future__ import annotations

from pathlib import Path

import pytest
from test_reliability import BASE
from test_train import run


@pytest.fixture(scope="session")
def clean(tmp_path_factory) -> Path:
    """The uninterrupted 2-agent run of ``test_reliability.BASE`` that every faulty run (a
    killed agent, a restarted node, garbage on the wire) is compared with."""
    run_dir = tmp_path_factory.mktemp("clean")
    proc = run(BASE, run_dir)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return run_dir
