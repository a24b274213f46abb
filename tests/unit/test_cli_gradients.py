"""``ddnerf gradients``: metrics.jsonl of run folders in, one side-by-side PNG out."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ddnerf.cli import main


def make_run(folder: Path, algorithm: str, agents: int, with_grads: bool = True) -> Path:
    folder.mkdir(parents=True)
    rows = []
    for k in (5, 10):
        for a in range(agents):
            row = {"round": k, "agent": a, "loss": 0.1}
            if with_grads:
                row["grad_data"] = {"coarse.0": 0.1 * k, "coarse.1": 0.01 * k}
                row["grad_objective"] = {"coarse.0": 0.2 * k, "coarse.1": 0.02 * k}
            rows.append(row)
    (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (folder / "results.json").write_text(json.dumps({"algorithm": algorithm, "agents": agents}))
    return folder


def test_two_runs_side_by_side(tmp_path, capsys) -> None:
    one = make_run(tmp_path / "central", "centralized", 1)
    two = make_run(tmp_path / "team", "cadmm", 2)
    out = tmp_path / "fig6.png"
    assert main(["gradients", str(one), str(two), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "2 run(s)" in capsys.readouterr().out
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


@pytest.mark.parametrize(
    ("setup", "expected"),
    [
        (lambda t: t / "nowhere", "no metrics.jsonl"),
        (lambda t: make_run(t / "old", "cadmm", 2, with_grads=False), "no gradient norms"),
        (lambda t: make_run(t / "solo", "centralized", 1), "no rows of agent 1"),
    ],
)
def test_bad_runs_are_one_error_line_and_no_png(tmp_path, capsys, setup, expected) -> None:
    run = setup(tmp_path)
    out = tmp_path / "fig.png"
    assert main(["gradients", str(run), "--out", str(out), "--agent", "1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("ddnerf: error:") and expected in err and err.count("\n") == 1
    assert not out.exists()
