"""A real team with a neighbour that lies from the first round: agent 1 sends ten times its
weights from round 0 on. With ``algorithm.robust=auto`` both honest agents refuse every one of
its messages and nothing else, and end better off than the same team without the defence."""

from __future__ import annotations

import json
import statistics

import pytest
from test_train import TINY, run

pytestmark = pytest.mark.slow
TEAM = TINY + ["agents=3", "topology=ring", "train.rounds=12", "train.checkpoint_every=0"]
LIAR = ["fault.rank=1", "fault.byzantine=scale", "fault.byzantine_round=0"]
HONEST = (0, 2)


def honest(run_dir) -> tuple[float, list[list]]:
    """The honest agents' mean PSNR and the messages each refused, as (round, neighbour, test)."""
    results = json.loads((run_dir / "results.json").read_text())
    agents = [a for a in results["per_agent"] if a["rank"] in HONEST]
    for a in agents:
        assert a["messages_refused"] == len(a["refusals"])
    return statistics.mean(a["psnr"] for a in agents), [a["refusals"] for a in agents]


def test_honest_agents_refuse_exactly_the_liars_messages_from_round_0(tmp_path):
    runs = {}
    for rule in ("none", "auto"):
        proc = run(TEAM + LIAR + [f"algorithm.robust={rule}"], tmp_path / rule)
        assert proc.returncode == 0, proc.stderr[-3000:]
        runs[rule] = honest(tmp_path / rule)
    assert runs["none"][1] == [[], []]
    lies = [[k, 1, "size"] for k in range(12)]
    assert runs["auto"][1] == [lies, lies]
    assert runs["auto"][0] > runs["none"][0] + 0.5, runs  # ten times the weights hurt
