"""End to end: sparse views of an LLFF scene split between agents, with per-layer gradient norms."""

from __future__ import annotations

import json

import pytest
from test_data_llff import make_llff
from test_train import TINY_RUN, metrics, run


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return make_llff(tmp_path_factory.mktemp("llff") / "scene", n=10, factor=2)


def _llff(scene) -> list[str]:
    return ["dataset=llff", f"dataset.root={scene}", "dataset.downscale=2"]


def test_sparse_views_split_without_overlap_and_log_gradients(tmp_path, scene) -> None:
    args = TINY_RUN + _llff(scene) + ["agents=2", "dataset.num_views=4", "train.rounds=4"]
    proc = run(args + ["train.log_every=2", "dataset.test_views=null"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads((tmp_path / "results.json").read_text())
    views = [a["train_views"] for a in res["per_agent"]]
    assert [len(v) for v in views] == [2, 2]
    assert set(views[0]).isdisjoint(views[1])
    assert set(views[0] + views[1]).isdisjoint(res["test_views"])
    assert res["test_views"] == ["img000", "img008"]  # every 8th image
    rows = metrics(tmp_path)
    assert [r["round"] for r in rows] == [2, 2, 4, 4]
    for row in rows:  # model=tiny: a coarse field with a 2-layer trunk
        for kind in ("grad_data", "grad_objective"):
            assert sorted(row[kind]) == ["coarse.0", "coarse.1"]
            assert all(v > 0 for v in row[kind].values())
        # C-ADMM's penalty changes the step direction once agents have heard each other
    assert any(r["grad_objective"] != r["grad_data"] for r in rows)
    assert (tmp_path / "gradients.png").is_file()


@pytest.mark.parametrize(
    ("extra", "expected"),
    [
        (["agents=2", "dataset.num_views=9"], "dataset.num_views=9 exceeds the 8 views"),
        (["agents=3", "dataset.num_views=2"], "dataset.num_views=2 is fewer than the 3 agents"),
    ],
)
def test_bad_view_counts_are_one_clear_error(tmp_path, scene, extra, expected) -> None:
    proc = run(TINY_RUN + _llff(scene) + extra + ["train.rounds=2"], tmp_path / "run")
    assert proc.returncode != 0
    assert expected in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "run" / "results.json").exists()
