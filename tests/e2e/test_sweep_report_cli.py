"""``ddnerf report`` as a user runs it, in its own process: the report and its plots, and one
error line for bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from test_sweep_report import REPO, make_run, sweep  # noqa: F401 (sweep: a fixture)


def cli(*args: str | Path) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "ddnerf.cli", *map(str, args)]
    return subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)


def test_cli_writes_the_report_and_its_plots(sweep: Path, tmp_path: Path) -> None:  # noqa: F811
    out = tmp_path / "report"
    proc = cli("report", sweep, "--out", out, "--title", "Lego sweep")
    assert proc.returncode == 0, proc.stderr
    assert f"9 runs -> {out / 'report.md'} (2 plots)" in proc.stdout
    text = (out / "report.md").read_text()
    assert text.startswith("# Lego sweep\n")
    links = [line.split("](")[1].rstrip(")") for line in text.splitlines() if line.startswith("![")]
    assert links == [
        "blender-lego-3-agents-ring.png",
        "blender-lego-3-agents-ring-lr-0-005-comm.png",
    ]
    for name in links:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    headings = [line for line in text.splitlines() if line.startswith("### ")]
    assert headings == [
        "### Learning-rate tuning",
        "### Comparison",
        "### Communication conditions (C-ADMM)",
        "### Communication against sending the data (cf. Table II)",
        "### Plots",
    ]
    assert "| 3 agents, ring, lr=0.005 | 1 | 0.1 | 21.00 | 20.50 | 0.247 | 5 | 0 |" in text


def test_cli_help_lists_report() -> None:
    proc = cli("--help")
    assert proc.returncode == 0 and "report" in proc.stdout


def _broken_json(root: Path) -> Path:
    (make_run(root / "0", "cadmm") / "results.json").write_text('{"algorithm": ')
    return root / "0" / "results.json"


def _missing_key(root: Path) -> Path:
    path = make_run(root / "0", "cadmm") / "results.json"
    results = json.loads(path.read_text())
    del results["communication"]["total_received"]
    path.write_text(json.dumps(results))
    return path


def _broken_metrics(root: Path) -> Path:
    make_run(root / "1", "dsgd")
    with (make_run(root / "0", "cadmm") / "metrics.jsonl").open("a") as f:
        f.write("{not json\n")
    return root / "0" / "metrics.jsonl"


@pytest.mark.parametrize(
    "make, problem",
    [
        (lambda root: root, "no such folder"),
        (lambda root: root.mkdir() or root, "no results.json found"),
        (_broken_json, "not valid JSON"),
        (_missing_key, "'communication.total_received' is missing"),
        (_broken_metrics, "line 25 is not valid JSON"),
    ],
    ids=["missing-folder", "empty-folder", "broken-json", "missing-key", "broken-metrics"],
)
def test_bad_input_is_one_error_line_exit_2_and_no_report(tmp_path: Path, make, problem) -> None:
    root = tmp_path / "sweep"
    named = make(root)
    out = tmp_path / "out"
    proc = cli("report", root, "--out", out)
    assert proc.returncode == 2
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("ddnerf: error: ")
    assert str(named) in lines[0] and problem in lines[0]
    assert not out.exists()
