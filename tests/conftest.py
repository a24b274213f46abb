"""Shared by tests/unit and tests/e2e.

Layout: ``tests/unit/`` runs in the pytest process alone (no subprocess, no process group) and
is the fast loop, ``python -m pytest -m "not slow"``; ``tests/e2e/`` starts real processes
(gloo groups, ``python -m ddnerf.train``, torchrun) or runs an algorithm for hundreds of rounds
(``*_convergence.py``), and every test there is marked ``slow``.
The helpers ``gloo.py`` (``run_group``) and ``quadratic.py`` sit here and import as top-level
modules from both folders (pyproject's ``pythonpath``), as do the test modules themselves.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

E2E = Path(__file__).resolve().parent / "e2e"

# Tests use small tensors: one torch thread each avoids the slowdown of threads competing for
# the cores (on 2 shared cores, 2 threads made one test 13x slower than 1).
torch.set_num_threads(1)


def shared_fixture(item: pytest.Item) -> str | None:
    """Where the suite's own module- or session-scoped fixtures that ``item`` uses are defined
    (the module or conftest folder of a run or a process group that several tests assert on;
    the first such place if several); else None."""
    shared = [
        defs[-1].baseid
        for defs in item._fixtureinfo.name2fixturedefs.values()
        if defs and defs[-1].scope != "function" and defs[-1].baseid  # baseid "": pytest's own
    ]
    return min(shared, default=None)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Every test under tests/e2e is ``slow``, marked or not. Under pytest-xdist
    (``--dist loadgroup``), the tests that share a fixture's run go to one worker, which then
    makes that run once."""
    xdist = config.pluginmanager.hasplugin("xdist")
    for item in items:
        if E2E in item.path.parents:
            item.add_marker(pytest.mark.slow)
        group = shared_fixture(item) if xdist else None
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
