"""Every benchmark script imports: a name the package no longer has fails here, not in a
long run (bytes.py and fast_step.py once did, after a module moved)."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"
SCRIPTS = sorted(p.stem for p in BENCHMARKS.glob("*.py"))


def test_the_scripts_are_found():
    assert {"bytes", "common", "default_run", "mapping"} <= set(SCRIPTS)


@pytest.mark.parametrize("name", SCRIPTS)
def test_benchmark_script_imports(name, monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    before = set(sys.modules)
    try:
        module = importlib.import_module(name)
        assert Path(module.__file__).parent == BENCHMARKS
    finally:  # the scripts' own modules (common, ...) must not shadow anything later
        for added in set(sys.modules) - before:
            if getattr(sys.modules[added], "__file__", "") and str(BENCHMARKS) in str(
                sys.modules[added].__file__
            ):
                del sys.modules[added]
