"""End to end with comm=lean: real agent processes on a tiny scene, a killed agent resumed."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from test_reliability import TORCHRUN_RESTART, results
from test_train import TINY, run
from test_train_fast import FAST

from ddnerf import checkpoint
from ddnerf.comm import HEADER_BYTES

pytestmark = pytest.mark.slow

ROUNDS = 8
# comm=lean with the trigger on too, so that a resume restores every stage's state; a low
# threshold: at this size a round's relative change is small, and some rounds must send
LEAN = [o for o in TINY if o != "model=tiny"] + FAST + ["agents=2", f"train.rounds={ROUNDS}"]
LEAN += ["comm=lean", "comm.trigger=relative", "comm.trigger_threshold=0.02"]
LEAN += ["train.checkpoint_every=3"]


@pytest.fixture(scope="module")
def lean(tmp_path_factory) -> tuple[Path, str]:
    run_dir = tmp_path_factory.mktemp("lean")
    proc = run(LEAN, run_dir)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return run_dir, proc.stdout


def test_comm_lean_selects_the_stages_and_prints_the_break_even(lean):
    run_dir, stdout = lean
    res = results(run_dir)
    comm = res["communication"]
    assert (comm["compress"], comm["int_levels"], comm["entropy"]) == ("int4", 2, "zstd")
    assert comm["trigger"] == "relative"
    float32 = HEADER_BYTES + res["model_bytes"]
    for agent in res["per_agent"]:  # one link: ROUNDS messages each way, round 0 a skip
        assert agent["bytes_sent"] < ROUNDS * float32 / 8
        assert agent["bytes_sent"] >= ROUNDS * (HEADER_BYTES + 1)
    team = comm["break_even"]["team_received_bytes"]
    assert team == sum(a["bytes_received"] for a in res["per_agent"])
    assert comm["break_even"]["files"]["frames"] >= 1
    assert "break-even: the team received" in stdout
    assert "paper scale (a calculation, not a run)" in stdout


def test_a_killed_agent_resumes_bit_identically_under_comm_lean(lean, tmp_path):
    clean, _ = lean
    proc = run([*LEAN, "fault.rank=1", "fault.kill_round=5"], tmp_path, TORCHRUN_RESTART, 300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert results(tmp_path)["resumed_from"] == [3]
    for rank in (0, 1):
        a = checkpoint.load(checkpoint.agent_path(clean, ROUNDS, rank))
        b = checkpoint.load(checkpoint.agent_path(tmp_path, ROUNDS, rank))
        assert torch.equal(a["algorithm"]["params"], b["algorithm"]["params"])
        assert a["ledger"]["sent"] == b["ledger"]["sent"]
        for side in ("send", "recv"):
            for j, s in a["codecs"][side].items():
                assert all(torch.equal(s[k], b["codecs"][side][j][k]) for k in s)
