"""End to end with the fast field and the wire settings: real agent processes, a tiny scene."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from test_reliability import TORCHRUN_RESTART, results
from test_train import TINY, metrics, run

from ddnerf import checkpoint
from ddnerf.comm import HEADER_BYTES
from ddnerf.comm.codecs import CodecSpec, wire_bytes
from ddnerf.comm.exchange import link_delay

pytestmark = pytest.mark.slow

# model=fast at test size: the procedural scene lies within radius 1.2 of the origin
FAST = [
    "+experiment=fast", "model.hash_levels=4", "model.hash_log2_table=10", "model.hash_max_res=32",
    "model.width=16", "model.n_coarse=24", "model.occ_resolution=16", "model.occ_every=4",
]
BASE = [o for o in TINY if o != "model=tiny"] + FAST + ["agents=2", "train.rounds=8"]
BASE += ["train.log_every=2", "comm.compress=int8", "train.checkpoint_every=3"]


def state(run_dir: Path, rank: int, rounds: int = 8) -> dict:
    """Agent ``rank``'s checkpoint after the last round."""
    return checkpoint.load(checkpoint.agent_path(run_dir, rounds, rank))


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> Path:
    """2 agents, model=fast at test size, int8 messages, 8 rounds."""
    run_dir = tmp_path_factory.mktemp("clean")
    proc = run(BASE, run_dir)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return run_dir


def test_fast_field_with_int8_counts_the_compressed_bytes(clean):
    res = results(clean)
    numel = res["model_bytes"] // 4
    message = HEADER_BYTES + wire_bytes(CodecSpec("int8"), numel)
    assert res["communication"]["message_bytes"] == message
    for agent in res["per_agent"]:  # 2 agents, one link: one message each way per round
        assert agent["bytes_sent"] == agent["bytes_received"] == 8 * message
        assert agent["psnr"] > 9.0
        assert agent["compute_s"] > 0 and agent["wait_s"] >= 0
    rows = metrics(clean)
    assert all(0 < r["occupied"] <= 1 and r["train_s"] > 0 for r in rows)
    # every agent measures its own field: the grids are buffers, never sent, and differ
    grids = [state(clean, r)["buffers"]["coarse.occupancy.density"] for r in (0, 1)]
    assert not torch.equal(grids[0], grids[1])


def test_emulated_link_and_overlap_end_to_end(tmp_path):
    link = ["comm.compress=none", "comm.bandwidth_mbps=2", "comm.latency_ms=50"]
    plain, hidden = tmp_path / "plain", tmp_path / "hidden"
    for run_dir, extra in ((plain, []), (hidden, ["comm.overlap=true"])):
        proc = run([*BASE, *link, *extra], run_dir)
        assert proc.returncode == 0, proc.stderr[-3000:]
    message = results(plain)["communication"]["message_bytes"]
    delay = link_delay(message, 2.0, 50.0)
    rounds = 8
    synchronous = sum(a["comm_s"] + a["wait_s"] for a in results(plain)["per_agent"]) / 2
    assert synchronous >= 0.9 * rounds * delay  # every round waited for its messages
    # overlapped: the same messages travel during the steps (and the last round's are drained)
    assert results(hidden)["per_agent"][0]["bytes_sent"] == rounds * message


def test_resume_under_compression_is_bit_identical(clean, tmp_path):
    """A killed agent under torchrun: the codec references and the occupancy grids come back
    from the checkpoint, so the run ends as the clean one."""
    killed = tmp_path / "killed"
    proc = run([*BASE, "fault.rank=1", "fault.kill_round=5"], killed, TORCHRUN_RESTART, 300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "resuming from round 3" in proc.stdout + proc.stderr
    assert results(killed)["resumed_from"] == [3]
    for rank in (0, 1):
        a, b = state(clean, rank), state(killed, rank)
        assert torch.equal(a["algorithm"]["params"], b["algorithm"]["params"])
        assert torch.equal(
            a["buffers"]["coarse.occupancy.density"], b["buffers"]["coarse.occupancy.density"]
        )
    assert [x["psnr"] for x in results(clean)["per_agent"]] == [
        x["psnr"] for x in results(killed)["per_agent"]
    ]
