"""A pytest plugin that records each test's CPU and wall seconds, for benchmarks/test_time.py.

    PYTHONPATH=benchmarks DDNERF_TEST_TIMES=/tmp/times python -m pytest -p cpu_times ...

A test's CPU time is the user + system time of the pytest process and of the processes it
waited for (agents, launchers, torchrun) while the test ran, setup and teardown included: a
module's shared run counts for its first test. On a busy machine the wall time grows with the
load and the CPU time much less. Each process (pytest-xdist's workers each have one) writes
``$DDNERF_TEST_TIMES.<worker>.json``: ``{test id: [cpu s, wall s]}``.
"""

from __future__ import annotations

import json
import os
import resource
import time
from pathlib import Path

import pytest

_times: dict[str, list[float]] = {}


def cpu_s() -> float:
    """User + system seconds of this process and of its finished children."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None):
    cpu0, wall0 = cpu_s(), time.perf_counter()
    yield
    _times[item.nodeid] = [cpu_s() - cpu0, time.perf_counter() - wall0]


def pytest_sessionfinish(session: pytest.Session) -> None:
    out = os.environ.get("DDNERF_TEST_TIMES")
    if out and _times:
        worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
        Path(f"{out}.{worker}.json").write_text(json.dumps(_times))
