"""A team's run with ``train.record``: the recording holds each agent's frames, the links of
every round, the logged metrics and the test renders (read back with the library's reader)."""

from __future__ import annotations

import pytest
from test_record import rrd_rows
from test_train import TINY, run

pytestmark = pytest.mark.slow


def test_a_recorded_run_holds_frames_links_metrics_and_renders(tmp_path):
    pytest.importorskip("rerun")
    args = [*TINY, "agents=2", "train.rounds=4", "train.log_every=2", "train.record=rerun"]
    proc = run([*args, "train.record_jpeg_quality=0"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert not (tmp_path / "record").exists()  # the agents' parts are merged, then removed
    rows = rrd_rows(tmp_path / "record.rrd")
    for a in range(2):  # 8 training views, a spatial half each, all there from round 0
        assert len(rows[f"/world/agent_{a}/camera/rgb"]["Image:buffer"]) == 4
        assert len(rows[f"/metrics/loss/agent_{a}"]["Scalars:scalars"]) == 2  # rounds 2 and 4
        assert len(rows[f"/renders/agent_{a}/r_0"]["Image:buffer"]) == 1  # 2 test views
        assert len(rows[f"/renders/agent_{a}/r_1"]["Image:buffer"]) == 1
    assert [len(e) for e in rows["/comm/graph"]["GraphEdges:edges"]] == [1, 1, 1, 1]


def test_a_recorder_whose_package_is_missing_stops_the_run_in_one_line(tmp_path):
    try:
        import tensorboard  # noqa: F401

        pytest.skip("tensorboard is installed: the refusal is tested in tests/unit")
    except ImportError:
        pass
    proc = run([*TINY, "agents=1", "train.rounds=2", "train.record=tensorboard"], tmp_path)
    assert proc.returncode == 2
    assert 'pip install "ddnerf[tensorboard]"' in proc.stderr
