"""A real team with a lying neighbour: agent 1 sends ten times its weights from round 10 on
(the first 10 messages of a link are used unjudged). With ``algorithm.robust=auto`` both honest
agents refuse every one of its lies and nothing else, and end better off than the same team
without the defence."""

from __future__ import annotations

import json
import statistics

import pytest
from test_train import TINY, run

from ddnerf import checkpoint

pytestmark = pytest.mark.slow
TEAM = TINY + ["agents=3", "topology=ring", "train.rounds=20", "train.checkpoint_every=0"]
LIAR = ["fault.rank=1", "fault.byzantine=scale", "fault.byzantine_round=10"]
HONEST = (0, 2)


def honest(run_dir) -> tuple[float, list[list]]:
    """The honest agents' mean PSNR and the messages each refused, as (round, neighbour)."""
    results = json.loads((run_dir / "results.json").read_text())
    psnr = statistics.mean(a["psnr"] for a in results["per_agent"] if a["rank"] in HONEST)
    refused = [
        checkpoint.load(checkpoint.agent_path(run_dir, 20, r))["algorithm"]["links_refused"]
        for r in HONEST
    ]
    return psnr, refused


def test_honest_agents_refuse_exactly_the_liars_messages(tmp_path):
    runs = {}
    for rule in ("none", "auto"):
        proc = run(TEAM + LIAR + [f"algorithm.robust={rule}"], tmp_path / rule)
        assert proc.returncode == 0, proc.stderr[-3000:]
        runs[rule] = honest(tmp_path / rule)
    assert runs["none"][1] == [[], []]
    lies = [(k, 1) for k in range(10, 20)]
    assert [list(map(tuple, r)) for r in runs["auto"][1]] == [lies, lies]
    assert runs["auto"][0] > runs["none"][0] + 0.5, runs  # ten times the weights hurt
