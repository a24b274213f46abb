"""End to end: DSGD/DSGT, rare communication, dropped links and moving robots in real runs."""

from __future__ import annotations

import json

import pytest
from test_train import TINY, metrics, run

from ddnerf.comm import HEADER_BYTES

TWO = ["agents=2", "train.rounds=8", "train.log_every=2"]


def results(run_dir) -> dict:
    return json.loads((run_dir / "results.json").read_text())


@pytest.mark.parametrize(("algo", "copies"), [("dsgd", 1), ("dsgt", 2)])
def test_dsgd_and_dsgt_runs_count_their_messages(tmp_path, algo, copies) -> None:
    proc = run(TINY + TWO + [f"algorithm={algo}"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = results(tmp_path)
    comm = res["communication"]
    # DSGT sends x − αy and y in one message
    assert comm["message_bytes"] == copies * res["model_bytes"] + HEADER_BYTES
    for a in res["per_agent"]:  # 8 rounds, one neighbour
        assert a["bytes_received"] == 8 * comm["message_bytes"]
    assert comm["per_round_received"] == [comm["message_bytes"]] * 2
    # raw data: 8 procedural views of 16×16, RGB and depth as float32
    assert comm["raw_views"] == 8 and comm["raw_has_depth"]
    assert comm["raw_float32_bytes"] == 8 * 16 * 16 * 4 * 4
    assert 0 < comm["raw_files_bytes"]
    assert "received per communication round, per agent" in proc.stdout


def test_every_4_sends_a_quarter_and_logs_it(tmp_path) -> None:
    proc = run(TINY + TWO + ["comm.every=4"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = results(tmp_path)
    assert res["communication"]["rounds_communicated"] == 2  # rounds 0 and 4
    for a in res["per_agent"]:
        assert a["bytes_received"] == 2 * (res["model_bytes"] + HEADER_BYTES)
    rows = metrics(tmp_path)
    assert [r["bytes_received_total"] for r in rows if r["agent"] == 0] == [
        (res["model_bytes"] + HEADER_BYTES) * n for n in (1, 1, 2, 2)
    ]


def test_moving_robots_out_of_range_keep_training_and_say_so(tmp_path) -> None:
    # 8 views in 3 spatial groups: the robots come within 5.8 of each other only in rounds
    # k mod 6 = 2 and 4 (distances 4.2–5.7 there, 4.6–7.5 elsewhere)
    args = TINY + ["agents=3", "train.rounds=12", "topology=proximity", "topology.radius=5.8"]
    args += ["topology.period=6", "train.log_every=1"]
    proc = run(args, tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = results(tmp_path)
    assert res["topology"]["dynamic"] is True
    comm = res["communication"]
    assert comm["disconnected_rounds"] == 8, comm
    assert "the communication graph is disconnected" in proc.stderr
    assert "round 2: the communication graph is connected again" in proc.stderr
    rows = [r for r in metrics(tmp_path) if r["agent"] == 0]
    assert {r["connected"] for r in rows} == {True, False}
    assert all(0 <= r["edges_up"] <= 3 for r in rows)


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["comm.every=0"], "comm.every=0 must be >= 1"),
        (["comm.drop_prob=1.0"], "comm.drop_prob=1.0 must be in [0, 1)"),
        (["algorithm=dsgd", "algorithm.lr=0"], "algorithm.lr=0.0 must be a finite number > 0"),
        (["algorithm=dsgd", "algorithm.mixing=nonsense"], "algorithm.mixing='nonsense'"),
        (["topology=proximity", "topology.radius=-1"], "topology.radius=-1.0 must be > 0"),
        (["comm=nonsense"], "comm=nonsense is unknown; valid: default"),
    ],
)
def test_bad_comm_input_is_one_clear_error(tmp_path, args, expected) -> None:
    proc = run(TINY + ["agents=2", *args], tmp_path / "run")
    assert proc.returncode != 0
    assert proc.stderr.count("ddnerf: error:") == 1, proc.stderr
    assert expected in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    assert not (tmp_path / "run" / "results.json").exists()
