"""Faults injected into real runs: a killed agent, a stalled one, garbage, a non-finite loss.

Every test starts real agent processes through the normal entry point (``ddnerf.faults`` makes
one agent misbehave at a chosen round) and checks what the others and the run folder show.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import pytest
import torch
from test_train import TINY, metrics, run

from ddnerf import checkpoint

pytestmark = pytest.mark.slow

BASE = TINY + ["agents=2", "train.rounds=12", "train.checkpoint_every=5", "train.log_every=3"]
BASE += ["train.threads=1"]  # one agent per node (multi_node.sh) would take every core: other sums
"""The run that conftest.py's ``clean`` makes, and that each test here runs with a fault."""
TORCHRUN_RESTART = [sys.executable, "-m", "torch.distributed.run", "--standalone"]
TORCHRUN_RESTART += ["--nproc_per_node", "2", "--max-restarts", "1", "-m", "ddnerf.train"]
KILL = ["fault.kill_round=7", "fault.rank=1"]


def results(run_dir: Path) -> dict:
    return json.loads((run_dir / "results.json").read_text())


def final_params(run_dir: Path, rank: int) -> torch.Tensor:
    path = checkpoint.agent_path(run_dir, 12, rank)
    return checkpoint.load(path)["algorithm"]["params"]


def assert_same_run(run_dir: Path, clean: Path) -> None:
    """Bit-for-bit the clean run: final weights, metrics, evaluation, bytes."""
    got, want = results(run_dir), results(clean)
    for a, b in zip(got["per_agent"], want["per_agent"]):
        for key in ("psnr", "ssim", "per_view_psnr", "bytes_sent", "bytes_received"):
            assert a[key] == b[key], key
    assert got["consensus_distance"] == want["consensus_distance"]
    for rank in (0, 1):
        assert torch.equal(final_params(run_dir, rank), final_params(clean, rank))
    drop = {"compute_s", "comm_s", "wait_s", "train_s"}  # clocks
    strip = [{k: v for k, v in r.items() if k not in drop} for r in metrics(run_dir)]
    assert strip == [{k: v for k, v in r.items() if k not in drop} for r in metrics(clean)]


def test_agent_killed_under_torchrun_restarts_and_ends_as_a_clean_run(tmp_path, clean):
    proc = run(BASE + KILL, tmp_path, launcher=TORCHRUN_RESTART, timeout=300)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert "exitcode: -9" in proc.stderr  # torchrun saw the SIGKILL
    assert "resuming from round 5" in proc.stdout + proc.stderr
    assert results(tmp_path)["resumed_from"] == [5]
    assert_same_run(tmp_path, clean)


def test_a_run_started_again_in_its_folder_resumes_and_refuses_other_settings(tmp_path, clean):
    proc = run(BASE + KILL, tmp_path)
    assert proc.returncode != 0
    assert "neighbour 1 left in round 7" in proc.stderr
    assert not (tmp_path / "results.json").exists()
    assert [checkpoint.rounds_of(tmp_path, r) for r in (0, 1)] == [[5], [5]]
    for change, field in [(["model.width=24"], "model config"), (["agents=3"], "agents")]:
        other = run(BASE + change, tmp_path)
        assert other.returncode == 2, other.stderr[-3000:]
        errors = [ln for ln in other.stderr.splitlines() if ln.startswith("ddnerf: error:")]
        assert len(errors) == 1 and "agent-0.pt: written by a run with " + field in errors[0]
    proc = run(BASE + KILL, tmp_path)  # the same command again: the fault does not fire twice
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert results(tmp_path)["resumed_from"] == [5]
    assert_same_run(tmp_path, clean)


def test_stalled_neighbour_stops_its_peer_within_the_timeout(tmp_path):
    start = time.monotonic()
    args = BASE + ["fault.stall_round=3", "fault.rank=1", "fault.stall_s=120", "comm.timeout_s=2"]
    proc = run(args, tmp_path)
    elapsed = time.monotonic() - start
    assert proc.returncode != 0
    assert "ddnerf: error: agent 0: neighbour 1 sent nothing for 2 s in round 3" in proc.stderr
    assert elapsed < 60  # not the 120 s stall
    assert not (tmp_path / "results.json").exists()
    assert checkpoint.rounds_of(tmp_path, 0) == []  # nothing reached round 5


def test_garbage_from_a_neighbour_is_rejected_and_the_run_goes_on(tmp_path, clean):
    proc = run(BASE + ["fault.garbage_round=3", "fault.rank=1"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = results(tmp_path)
    victim, sender = res["per_agent"]
    assert victim["messages_rejected"] == 1 and sender["messages_rejected"] == 0
    assert victim["rejections"] == [
        [3, 1, f"{res['model_bytes'] // 4} of its {res['model_bytes'] // 4} values are not finite"]
    ]
    assert "rejected the message from neighbour 1" in proc.stderr
    assert [r["messages_rejected"] for r in metrics(tmp_path) if r["agent"] == 0] == [0, 1, 1, 1]
    for a, b in zip(res["per_agent"], results(clean)["per_agent"]):
        assert abs(a["psnr"] - b["psnr"]) < 1.0  # one lost message: close to the clean run
    assert all(torch.isfinite(final_params(tmp_path, r)).all() for r in (0, 1))


def test_non_finite_loss_stops_with_the_last_good_state_and_no_resume(tmp_path):
    proc = run(BASE + ["fault.nan_loss_round=4", "fault.rank=1"], tmp_path)
    assert proc.returncode != 0
    assert "ddnerf: error: agent 1: non-finite loss (nan) at optimiser step 20 in round 4" in (
        proc.stderr
    )
    # agent 0 stops at once, naming agent 1 (in the exchange, or at a checkpoint's check-in)
    assert "agent 0: neighbour 1 left" in proc.stderr or "agent 0: agent 1 stopped (" in proc.stderr
    assert not (tmp_path / "results.json").exists()
    stopped = json.loads((tmp_path / checkpoint.STOPPED).read_text())
    assert stopped["agent"] == 1 and stopped["round"] == 4
    good = checkpoint.load(checkpoint.agent_path(tmp_path, 4, 1))
    assert good["round"] == 4 and good["algorithm"]["step_count"] == 20
    assert torch.isfinite(good["algorithm"]["params"]).all()
    again = run(BASE, tmp_path)
    assert again.returncode == 2
    assert "stopped.json: this run was stopped (agent 1: non-finite loss" in again.stderr


def test_a_benchmark_job_that_diverges_is_a_result_and_is_reused(tmp_path, monkeypatch, capsys):
    """benchmarks/common.run_job with ``stopped_ok`` (what byzantine.py's undefended attacks
    need): a run that stopped on a non-finite loss is returned as ``{"stopped": …}``, found
    again by ``reuse``, and reported as diverged."""
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[2] / "benchmarks"))
    import byzantine
    import common

    job = TINY + ["agents=1", "algorithm=centralized", "train.rounds=3", "train.threads=1"]
    job += ["fault.nan_loss_round=1", "fault.rank=0", "train.checkpoint_every=0"]
    res = common.run_job(job, tmp_path / "kept", stopped_ok=True)
    assert res["stopped"]["agent"] == 0 and res["stopped"]["round"] == 1
    assert common.stopped_as(tmp_path / "kept", job)
    assert not common.stopped_as(tmp_path / "kept", [*job[:-1], "train.checkpoint_every=1"])
    capsys.readouterr()
    again = common.run_job(job, tmp_path / "kept", reuse=True, stopped_ok=True)
    assert "(stopped)" in capsys.readouterr().out  # read, not run again
    assert again["stopped"] == res["stopped"]
    assert byzantine.summary(again) == {"stopped": 1}
    assert byzantine.cell([-0.5], [1]) == "diverged (1 run(s), round 1); others -0.50 / -0.50"
