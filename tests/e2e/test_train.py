"""End to end: real agent processes train on a tiny procedural scene and write the run folder."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ddnerf.comm import HEADER_BYTES

REPO = Path(__file__).resolve().parents[2]
TINY_RUN = [
    "model=tiny",
    "dataset.test_views=2",
    "train.batch_rays=256",
    "train.log_every=5",
    "train.progress=false",
]
"""A tiny field and budget, for any dataset."""
TINY = [*TINY_RUN, "dataset.resolution=16", "dataset.train_views=8"]
"""The same on a tiny procedural scene (its own settings: other datasets refuse them)."""
# torchrun itself, with a free port (--standalone), two processes
TORCHRUN_2 = [
    sys.executable,
    "-m",
    "torch.distributed.run",
    "--standalone",
    "--nproc_per_node",
    "2",
]
TORCHRUN_2 += ["-m", "ddnerf.train"]


def run(args: list[str], run_dir: Path, launcher: list[str] | None = None, timeout: float = 240):
    cmd = (launcher or [sys.executable, "-m", "ddnerf.train"]) + args
    cmd.append(f"hydra.run.dir={run_dir}")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=timeout, env=env)


def metrics(run_dir: Path) -> list[dict]:
    return [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def two_agent_runs(tmp_path_factory) -> dict[str, Path | str]:
    """One C-ADMM and one independent run of 2 agents with the same seed and budget (the
    launcher spawns the agents); ``"<algo> stderr"`` holds what each printed there."""
    out = {}
    for algo in ("cadmm", "independent"):
        run_dir = tmp_path_factory.mktemp(algo)
        args = TINY + ["agents=2", f"algorithm={algo}", "train.rounds=40"]
        args += ["algorithm.rho=0.05"] if algo == "cadmm" else []  # ρ is C-ADMM's alone
        proc = run(args, run_dir)
        assert proc.returncode == 0, proc.stderr[-3000:]
        out[algo], out[f"{algo} stderr"] = run_dir, proc.stderr
    return out


def test_results_follow_the_output_contract(two_agent_runs) -> None:
    res = json.loads((two_agent_runs["cadmm"] / "results.json").read_text())
    for key in ("config", "algorithm", "agents", "topology", "per_agent", "mean"):
        assert key in res
    for key in ("consensus_distance", "iterations", "wall_s"):
        assert key in res
    assert res["agents"] == 2 and res["algorithm"] == "cadmm"
    assert res["topology"]["edges"] == [[0, 1]]
    assert res["iterations"] == 40 * res["config"]["algorithm"]["primal_steps"]
    assert res["resolved"] == {"rounds": 40, "rho": 0.05}  # what the run derived: given here
    assert res["config"]["train"]["rounds"] == 40 and res["config"]["algorithm"]["rho"] == 0.05
    views = [a["train_views"] for a in res["per_agent"]]
    assert len(views[0]) + len(views[1]) == 8 and not set(views[0]) & set(views[1])
    for a in res["per_agent"]:
        assert a["lpips"] is None  # no LPIPS weights here: null, never a made-up number
        assert 5 < a["psnr"] < 60 and 0 < a["ssim"] <= 1
        # 40 rounds, one neighbour: every round sends and receives the model and a header once
        message = res["model_bytes"] + HEADER_BYTES
        assert a["bytes_sent"] == a["bytes_received"] == 40 * message
        assert a["messages_rejected"] == 0 and a["rejections"] == []
    rows = metrics(two_agent_runs["cadmm"])
    assert {r["agent"] for r in rows} == {0, 1}
    assert sorted({r["round"] for r in rows}) == list(range(5, 41, 5))
    for agent in (0, 1):
        assert (two_agent_runs["cadmm"] / "renders" / f"agent_{agent}").is_dir()
    assert (two_agent_runs["cadmm"] / "curves.png").is_file()


def test_loss_and_consensus_distance_go_down(two_agent_runs) -> None:
    rows = metrics(two_agent_runs["cadmm"])
    for agent in (0, 1):
        mine = [r for r in rows if r["agent"] == agent]
        assert mine[-1]["loss"] < 0.7 * mine[0]["loss"]
    cons = [r["consensus_distance"] for r in rows if r["agent"] == 0]
    assert cons[-1] < max(cons)
    # independent agents drift apart; C-ADMM agents are pulled together
    alone = [r["consensus_distance"] for r in metrics(two_agent_runs["independent"])]
    assert cons[-1] < 0.5 * alone[-1]
    ind = json.loads((two_agent_runs["independent"] / "results.json").read_text())
    assert all(a["bytes_sent"] == 0 for a in ind["per_agent"])


def test_a_finished_run_folder_is_not_overwritten(two_agent_runs) -> None:
    run_dir = two_agent_runs["independent"]
    before = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    proc = run(TINY + ["agents=2", "train.rounds=2"], run_dir)
    assert proc.returncode != 0 and "already holds a finished run" in proc.stderr
    assert {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()} == before


def test_a_self_spawned_run_leaves_no_leaked_resources(two_agent_runs) -> None:
    for algo in ("cadmm", "independent"):
        stderr = two_agent_runs[f"{algo} stderr"]
        assert "leaked" not in stderr and "resource_tracker" not in stderr, stderr[-3000:]
        assert not list(two_agent_runs[algo].glob(".store-*"))  # the rendezvous store is gone


def test_torchrun_sets_the_team_size_and_its_agents_share_one_run_folder(tmp_path) -> None:
    # no agents=: the team size comes from torchrun; no hydra.run.dir: every rank must take
    # rank 0's timestamped folder
    cmd = TORCHRUN_2 + TINY + ["train.rounds=3"]
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(REPO))
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=240, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (folder,) = [p.parent for p in tmp_path.glob("outputs/*/*/results.json")]
    res = json.loads((folder / "results.json").read_text())
    assert res["agents"] == 2 and res["config"]["agents"] == 2
    assert [a["rank"] for a in res["per_agent"]] == [0, 1]
    assert [p.parent for p in tmp_path.glob("outputs/*/*/metrics.jsonl")] == [folder]
    refused = run(TINY + ["agents=3"], tmp_path / "run", TORCHRUN_2)
    assert refused.returncode != 0
    assert refused.stderr.count("ddnerf: error:") == 1, refused.stderr
    assert "agents=3 but torchrun started 2 processes" in refused.stderr
    assert not (tmp_path / "run" / "results.json").exists()


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["dataset=blender", "dataset.root=/nonexistent/lego"], "/nonexistent/lego"),
        (["algorithm=nonsense"], "algorithm=nonsense is unknown; valid: cadmm, centralized"),
        (["topology=nonsense"], "topology=nonsense is unknown; valid: complete, custom"),
        (["topology=custom", "topology.edges=[[0,1]]"], "agents=3"),
        (["train.rounds=0"], "train.rounds"),
    ],
)
def test_bad_input_is_one_clear_error(tmp_path, args, expected) -> None:
    base = TINY if "dataset=blender" not in args else TINY_RUN
    proc = run(base + ["agents=3", *args], tmp_path / "run")
    assert proc.returncode != 0
    assert expected in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    assert not (tmp_path / "run" / "results.json").exists()


def test_smoke_multirun_runs_one_team_per_job(tmp_path) -> None:
    args = ["-m", "agents=1,2", "algorithm=independent", *TINY, "train.rounds=3"]
    cmd = [sys.executable, "-m", "ddnerf.train", *args, f"hydra.sweep.dir={tmp_path}"]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    found = sorted(json.loads(p.read_text())["agents"] for p in tmp_path.glob("*/results.json"))
    assert found == [1, 2]


def test_sigterm_to_the_launcher_stops_its_agents(tmp_path) -> None:
    cmd = [sys.executable, "-m", "ddnerf.train", *TINY, "agents=2", "train.rounds=100000"]
    cmd.append(f"hydra.run.dir={tmp_path}")
    launcher = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while not (tmp_path / "metrics.jsonl").exists() and time.monotonic() < deadline:
            time.sleep(0.5)
        kids = Path(f"/proc/{launcher.pid}/task/{launcher.pid}/children").read_text().split()
        agents = [k for k in kids if b"spawn_main" in Path(f"/proc/{k}/cmdline").read_bytes()]
        assert len(agents) == 2
        launcher.terminate()
        assert launcher.wait(timeout=60) == 128 + 15
        assert not [k for k in agents if Path(f"/proc/{k}").exists()]
    finally:
        launcher.kill()


def test_missing_image_named_once(tmp_path) -> None:
    scene = tmp_path / "scene"
    scene.mkdir()
    frame = {
        "file_path": "./train/r_0",
        "transform_matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 4], [0, 0, 0, 1]],
    }
    for split in ("train", "test", "val"):
        (scene / f"transforms_{split}.json").write_text(
            json.dumps({"camera_angle_x": 0.69, "frames": [frame]})
        )
    args = TINY_RUN + ["agents=2", "dataset=blender", f"dataset.root={scene}"]
    proc = run(args, tmp_path / "run")
    assert proc.returncode != 0
    assert proc.stderr.count("ddnerf: error:") == 1, proc.stderr
    assert "r_0" in proc.stderr
    assert not (tmp_path / "run" / "results.json").exists()
