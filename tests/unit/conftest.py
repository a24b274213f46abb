"""Unit tests stay in the pytest process: starting a process here fails the test (real
processes belong in tests/e2e/, where every test is ``slow``)."""

from __future__ import annotations

import multiprocessing.process
import subprocess
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parent
TIMEOUT_S = 300  # a bound on a hang; the whole folder takes well under a minute


def _refuse(*args, **kwargs):
    raise RuntimeError("a unit test started a process; tests that do belong in tests/e2e/")


@pytest.fixture(autouse=True, scope="session")
def _font_list() -> None:
    """matplotlib lists the system's fonts on first use by running ``fc-list``: on a fresh
    machine (no font cache yet) that would trip the guard below, so it is done before it."""
    try:
        import matplotlib.font_manager  # noqa: F401
    except ImportError:
        pass


@pytest.fixture(autouse=True)
def _no_processes(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(subprocess, "Popen", _refuse)
    monkeypatch.setattr(multiprocessing.process.BaseProcess, "start", _refuse)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """A tighter bound on a hang than the e2e default (pyproject's ``timeout``)."""
    for item in items:
        if UNIT in item.path.parents and item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(TIMEOUT_S))
