"""The visual record of a run: each recorder's file, read back with its library's own reader.

The synthetic run: 2 agents, 3 rounds, 2 camera frames per agent per round (RGB-D), a link
graph whose only link is down in round 1 (every rank passes it; rank 0 records it), scalars per
agent per round, one test render per agent at the end, a box mesh and a point cloud per agent.
"""

from __future__ import annotations

import sys
import time

import numpy as np
import pytest
import trimesh

from ddnerf.comm.ledger import ByteLedger
from ddnerf.comm.schedule import CommConfig, CommSchedule
from ddnerf.comm.topology import Graph
from ddnerf.data.stream import FrameStream
from ddnerf.data.views import Views
from ddnerf.record import (
    RECORDERS,
    RecorderUnavailable,
    RecordSettings,
    arrivals,
    build_recorder,
    record_frames,
    round_links,
    row_scalars,
    sent_per_link,
    uniform_link_bytes,
)
from ddnerf.record.base import Recorder, points_of, to_uint8

AGENTS, ROUNDS, PER_ROUND, H, W = 2, 3, 2, 6, 8
INTRINSICS = (7.0, 7.5, 4.0, 3.0)


def frame_pose(agent: int, i: int) -> np.ndarray:
    """A camera at (agent, i, 0.5 i) turned by i·0.1 rad about +z."""
    c, s = np.cos(0.1 * i), np.sin(0.1 * i)
    pose = np.eye(4)
    pose[:2, :2] = [[c, -s], [s, c]]
    pose[:3, 3] = [agent, i, 0.5 * i]
    return pose


def frame_image(agent: int, i: int) -> np.ndarray:
    rng = np.random.default_rng([agent, i])
    return rng.integers(0, 256, (H, W, 3), dtype=np.uint8)


def links(k: int) -> tuple[list, list]:
    return ([], [(0, 1)]) if k == 1 else ([(0, 1)], [])


def loss_of(k: int, agent: int) -> float:
    return 1.0 / (k + 1) + 0.01 * agent


def record_run(kind: str, run_dir, start: int = 0, jpeg_quality: int = 0, offset: float = 0.0):
    """Runs the synthetic sequence through one recorder per rank; returns rank 0's."""
    recorders = []
    for rank in range(AGENTS):
        rec = build_recorder(RecordSettings(kind, record_jpeg_quality=jpeg_quality))
        rec.open(run_dir, rank, AGENTS, start=start)
        recorders.append(rec)
    for k in range(start, ROUNDS):
        for rank, rec in enumerate(recorders):
            for i in range(PER_ROUND * k, PER_ROUND * (k + 1)):
                depth = np.full((H, W), 1.0 + i, dtype=np.float32)
                rec.frame(k, rank, f"f{i}", frame_pose(rank, i), INTRINSICS,
                          frame_image(rank, i), depth)
        up, down = links(k)
        positions = np.array([frame_pose(a, PER_ROUND * k + 1)[:3, 3] for a in range(AGENTS)])
        for rank, rec in enumerate(recorders):
            rec.graph(k, up, down, uniform_link_bytes(up, 1000 + k), positions)
            row = {
                "round": k + 1,
                "agent": rank,
                "loss": loss_of(k, rank) + offset,
                "consensus_distance": 0.1 * k,
                "connected": True,
                "grad_data": [1.0],
            }
            rec.scalars(k, rank, row_scalars(row))
    for rank, rec in enumerate(recorders):
        rec.render(ROUNDS - 1, rank, "r_0", frame_image(9, rank), np.ones((H, W)))
        rec.geometry(ROUNDS - 1, rank, "mesh", trimesh.creation.box())
        rec.geometry(ROUNDS - 1, rank, "points", np.arange(12.0).reshape(4, 3))
    for rec in recorders:
        rec.close()
    return recorders[0]


# --- rerun ----------------------------------------------------------------------------------


def rrd_rows(path) -> dict[str, dict[str, list]]:
    """{entity: {component column: values}} of an .rrd, the timed values in round order."""
    import rerun as rr

    rows: dict[str, dict[str, list]] = {}
    for chunk in rr.chunk.RrdReader(path).stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        rounds = batch.column("round").to_pylist() if "round" in names else [-1] * len(batch)
        entity = rows.setdefault(str(chunk.entity_path), {})
        for name in (n for n in names if ":" in n):
            entity.setdefault(name, []).extend(zip(rounds, batch.column(name).to_pylist()))
    for entity in rows.values():
        for name, pairs in entity.items():
            entity[name] = [v for _, v in sorted(pairs, key=lambda p: p[0])]  # stable sort
    return rows


def test_rerun_recording_has_every_entity_with_its_counts(tmp_path):
    rr = pytest.importorskip("rerun")
    rec = record_run("rerun", tmp_path)
    out = rec.merge()
    assert out == tmp_path / "record.rrd"
    assert not (tmp_path / "record").exists()  # every agent's part merged, then removed
    rows = rrd_rows(out)
    frames = ROUNDS * PER_ROUND
    for a in range(AGENTS):
        camera = rows[f"/world/agent_{a}/camera"]
        translations = camera["Transform3D:translation"]
        assert len(translations) == frames
        assert np.allclose(translations[-1], frame_pose(a, frames - 1)[:3, 3])
        assert len(camera["Pinhole:image_from_camera"]) == frames
        k = np.array(camera["Pinhole:image_from_camera"][0]).reshape(3, 3).T  # column-major
        assert np.allclose(k, [[7.0, 0, 4.0], [0, 7.5, 3.0], [0, 0, 1]])
        rgb = rows[f"/world/agent_{a}/camera/rgb"]["Image:buffer"]
        assert len(rgb) == frames
        assert np.array_equal(np.array(rgb[-1], np.uint8).reshape(H, W, 3),
                              frame_image(a, frames - 1))
        depth = rows[f"/world/agent_{a}/camera/depth"]["DepthImage:buffer"]
        assert np.array(depth[2], np.uint8).view(np.float16).ravel().tolist() == [3.0] * (H * W)
        track = rows[f"/world/agent_{a}/trajectory"]["LineStrips3D:strips"]
        assert len(track) == frames and len(track[-1][0]) == frames
        loss = rows[f"/metrics/loss/agent_{a}"]
        assert [v[0] for v in loss["Scalars:scalars"]] == pytest.approx(
            [loss_of(k, a) for k in range(ROUNDS)]
        )
        assert "/metrics/connected/agent_0" not in rows and "/metrics/grad_data/agent_0" not in rows
        assert len(rows[f"/renders/agent_{a}/r_0"]["Image:buffer"]) == 1
        assert len(rows[f"/render_depths/agent_{a}/r_0"]["DepthImage:buffer"]) == 1
        mesh = rows[f"/world/agent_{a}/mesh"]
        assert len(mesh["Mesh3D:vertex_positions"][0]) == 8
        assert len(mesh["Mesh3D:triangle_indices"][0]) == 12
        assert len(rows[f"/world/agent_{a}/points"]["Points3D:positions"][0]) == 4
    graph = rows["/comm/graph"]
    assert [len(e) for e in graph["GraphEdges:edges"]] == [1, 0, 1]  # rank 0's only
    assert graph["GraphNodes:node_ids"][0] == ["0", "1"]
    assert [len(e) for e in rows["/comm/graph_down"]["GraphEdges:edges"]] == [0, 1, 0]
    for link in ("0_to_1", "1_to_0"):  # each from its sender's part
        assert [v[0] for v in rows[f"/comm/bytes/{link}"]["Scalars:scalars"]] == [1000.0, 1002.0]
    assert [v[0] for v in rows["/comm/links_down"]["Scalars:scalars"]] == [0.0, 1.0, 0.0]
    assert [len(s) for s in rows["/world/links/up"]["LineStrips3D:strips"]] == [1, 0, 1]
    assert [s.kind for s in rr.chunk.RrdReader(out).blueprints()] == ["blueprint"]


def test_rerun_jpeg_frames_decode_within_jpeg_error(tmp_path):
    pytest.importorskip("rerun")
    import cv2

    out = record_run("rerun", tmp_path, jpeg_quality=95).merge()
    rows = rrd_rows(out)["/world/agent_1/camera/rgb"]
    assert rows["EncodedImage:media_type"][0] == ["image/jpeg"]
    assert len(rows["EncodedImage:blob"]) == ROUNDS * PER_ROUND
    blob = np.array(rows["EncodedImage:blob"][0], np.uint8).ravel()
    bgr = cv2.imdecode(blob, cv2.IMREAD_COLOR)
    # random pixels are JPEG's worst case; the stored picture is exactly that of the frame's
    # own JPEG at that quality (and not the raw pixels: the frame is stored compressed)
    own = cv2.imencode(".jpg", frame_image(1, 0)[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])[1]
    assert np.array_equal(bgr, cv2.imdecode(own, cv2.IMREAD_COLOR))
    assert not np.array_equal(bgr[..., ::-1], frame_image(1, 0))


def test_rerun_resumed_run_adds_a_part_and_a_missing_agent_keeps_the_parts(tmp_path, caplog):
    pytest.importorskip("rerun")
    from ddnerf.record.rerun_recorder import merge_parts

    record_run("rerun", tmp_path)
    parts = tmp_path / "record"
    (parts / "agent_1.0.rrd").unlink()  # as if agent 1 wrote on another machine
    record_run("rerun", tmp_path, start=2, offset=1.0)  # the resumed attempt
    assert sorted(p.name for p in parts.iterdir()) == [
        "agent_0.0.rrd", "agent_0.1.rrd", "agent_1.0.rrd"
    ]
    merge_parts(tmp_path, AGENTS)
    rows = rrd_rows(tmp_path / "record.rrd")
    assert len(rows["/metrics/loss/agent_0"]["Scalars:scalars"]) == ROUNDS + 1  # 0, 1, 2, 2
    assert len(rows["/world/agent_1/camera"]["Transform3D:translation"]) == PER_ROUND
    assert "no recording of agent(s) [1]" not in caplog.text  # agent 1's resumed part is there
    assert not parts.exists()
    record_run("rerun", tmp_path)
    (parts / "agent_1.0.rrd").unlink()
    merge_parts(tmp_path, AGENTS)
    assert "no recording of agent(s) [1]" in caplog.text
    assert (parts / "agent_0.0.rrd").exists()


# --- tensorboard ----------------------------------------------------------------------------


def events(run_dir, run: str):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(
        str(run_dir / "tensorboard" / run), size_guidance={"scalars": 0, "images": 0, "tensors": 0}
    )
    return acc.Reload()


def test_tensorboard_events_have_every_series_with_its_counts(tmp_path):
    pytest.importorskip("tensorboard")
    rec = record_run("tensorboard", tmp_path)
    assert rec.merge() is None
    assert sorted(p.name for p in (tmp_path / "tensorboard").iterdir()) == [
        "agent_0", "agent_1", "team"
    ]
    for a in range(AGENTS):
        acc = events(tmp_path, f"agent_{a}")
        tags = acc.Tags()
        assert sorted(tags["scalars"]) == [f"comm/bytes_to/{1 - a}", "consensus_distance", "loss"]
        loss = acc.Scalars("loss")
        assert [e.step for e in loss] == list(range(ROUNDS))
        assert [e.value for e in loss] == pytest.approx([loss_of(k, a) for k in range(ROUNDS)])
        assert sorted(tags["images"]) == ["render/r_0", "render_depth/r_0"]
        image = acc.Images("render/r_0")
        assert [(e.step, e.width, e.height) for e in image] == [(ROUNDS - 1, W, H)]
        mesh = [t for t in tags["tensors"] if t.startswith("mesh_")]
        assert sorted(mesh) == ["mesh_FACE", "mesh_VERTEX"]
        assert [d.size for d in acc.Tensors("mesh_FACE")[0].tensor_proto.tensor_shape.dim] == [
            1, 12, 3
        ]
        assert "points_VERTEX" in tags["tensors"] and "points_FACE" not in tags["tensors"]
    sent = events(tmp_path, "agent_1").Scalars("comm/bytes_to/0")  # by agent 1's process
    assert [(e.step, e.value) for e in sent] == [(0, 1000.0), (2, 1002.0)]
    team = events(tmp_path, "team")
    assert [e.value for e in team.Scalars("comm/links_down")] == [0.0, 1.0, 0.0]
    text = team.Tensors("comm/links/text_summary")[1].tensor_proto.string_val[0].decode()
    assert text == "up: none; down: 0-1"


def test_tensorboard_resumed_run_replaces_the_rounds_it_redoes(tmp_path, monkeypatch):
    pytest.importorskip("tensorboard")
    record_run("tensorboard", tmp_path)
    # the resumed attempt starts later: its event files sort after the first attempt's
    # (TensorBoard orders a run's files by the time in their names, in seconds)
    later = time.time() + 10
    monkeypatch.setattr(time, "time", lambda: later)
    record_run("tensorboard", tmp_path, start=1, offset=5.0)
    loss = events(tmp_path, "agent_1").Scalars("loss")
    assert [e.step for e in loss] == [0, 1, 2]
    assert [e.value for e in loss] == pytest.approx(
        [loss_of(0, 1), loss_of(1, 1) + 5.0, loss_of(2, 1) + 5.0]
    )


# --- choosing a recorder, bad input ---------------------------------------------------------


@pytest.mark.parametrize(
    ("kind", "module", "extra"),
    [("rerun", "rerun", "viz"), ("tensorboard", "tensorboard", "tensorboard")],
)
def test_a_missing_package_names_the_extra_in_one_line(monkeypatch, kind, module, extra):
    monkeypatch.setitem(sys.modules, module, None)  # import fails as if it were not installed
    with pytest.raises(RecorderUnavailable) as err:
        build_recorder(kind)
    message = str(err.value)
    assert message.endswith(f'pip install "ddnerf[{extra}]"') and "\n" not in message
    assert message.startswith(f"train.record={kind} needs the ")
    assert isinstance(err.value, ValueError)  # the run's set-up reports it as bad input


def test_settings_refuse_bad_values_naming_them():
    assert sorted(RECORDERS) == ["none", "rerun", "tensorboard"]
    with pytest.raises(ValueError, match=r"train.record='rrun' is unknown; valid: none, rerun, "):
        RecordSettings("rrun")
    with pytest.raises(ValueError, match="jpeg_quality=101"):
        RecordSettings("none", record_jpeg_quality=101)
    with pytest.raises(ValueError, match="world_up='up'"):
        RecordSettings("none", record_world_up="up")


def test_none_records_nothing(tmp_path):
    rec = build_recorder("none")
    assert type(rec) is Recorder
    rec.open(tmp_path, 0, 1)
    rec.frame(0, 0, "f", np.eye(4), INTRINSICS, frame_image(0, 0))
    rec.scalars(0, 0, {"loss": 1.0})
    rec.close()
    assert rec.merge() is None and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("kind", ["rerun", "tensorboard"])
def test_bad_frames_and_scalars_are_refused(tmp_path, kind):
    pytest.importorskip("rerun" if kind == "rerun" else "tensorboard")
    rec = build_recorder(kind)
    rec.open(tmp_path, 0, 2)
    with pytest.raises(ValueError, match="scalar 'loss' must be a number, got str"):
        rec.scalars(0, 0, {"loss": "low"})
    with pytest.raises(ValueError, match="a face names vertex 9 of 3"):
        rec.geometry(0, 0, "mesh", trimesh.Trimesh(np.eye(3), [[0, 1, 9]], process=False))
    with pytest.raises(ValueError, match="rank 0 records agent 0 only, not agent 1"):
        rec.scalars(0, 1, {"loss": 1.0})
    if kind == "rerun":
        with pytest.raises(ValueError, match=r"pose must be a finite \[4, 4\]"):
            rec.frame(0, 0, "f", np.eye(3), INTRINSICS, frame_image(0, 0))
        with pytest.raises(ValueError, match="intrinsics must be"):
            rec.frame(0, 0, "f", np.eye(4), (0.0, 1.0, 2.0, 2.0), frame_image(0, 0))
        with pytest.raises(ValueError, match=r"image has shape \(6, 8\)"):
            rec.frame(0, 0, "f", np.eye(4), INTRINSICS, np.zeros((H, W)))
    rec.close()


def test_helpers():
    assert to_uint8(np.array([[[0.0, 0.5, 2.0]]])).tolist() == [[[0, 128, 255]]]
    row = {"round": 3, "agent": 1, "loss": 0.5, "frames": 4, "connected": False, "psnr": None}
    assert row_scalars(row) == {"loss": 0.5, "frames": 4.0}
    assert uniform_link_bytes([(0, 2)], 7) == {(0, 2): 7, (2, 0): 7}
    v, f, c = points_of(trimesh.PointCloud(np.zeros((3, 3)), colors=[[1, 2, 3, 255]] * 3))
    assert f is None and c.tolist() == [[1, 2, 3]] * 3
    assert points_of(trimesh.creation.box())[2] is None  # trimesh's default grey is left out


def test_round_links_follow_the_schedule():
    ring = Graph(4, ((0, 1), (0, 3), (1, 2), (2, 3)))
    schedule = CommSchedule(ring, CommConfig(every=2, drop_prob=0.5), seed=3)
    seen_down = False
    for k in range(12):
        up, down = round_links(schedule, k)
        assert sorted(up + down) == list(ring.edges)
        if k % 2:
            assert up == []  # agents do not talk in this round
        else:
            assert up == list(schedule.graph(k).edges)
            seen_down |= bool(down)
    assert seen_down


def test_arrivals_follow_the_frame_stream():
    online = FrameStream([(0, 5), (5, 12)], online=True, per_round=3, keyframe_every=2)
    seen = []
    for k in range(4):
        idx, seg = arrivals(online, k)
        held = np.concatenate([np.arange(a, min(b, a + 3 * (k + 1))) for a, b in online.segments])
        seen.extend(idx.tolist())
        assert sorted(seen) == held.tolist()  # what the stream holds in round k, no repeats
        assert seg.tolist() == [0 if i < 5 else 1 for i in idx]
    assert arrivals(online, 0)[0].tolist() == [0, 1, 2, 5, 6, 7]
    offline = FrameStream([(0, 4)], online=False, per_round=3, keyframe_every=2)
    assert arrivals(offline, 0)[0].tolist() == [0, 1, 2, 3] and len(arrivals(offline, 1)[0]) == 0


def test_sent_per_link_splits_the_round_over_the_neighbours():
    ring = Graph(3, ((0, 1), (0, 2), (1, 2)))
    schedule = CommSchedule(ring, CommConfig(every=2))
    ledger = ByteLedger()
    ledger.record(0, sent=200, received=200)
    ledger.record(0, sent=100, received=100)  # a second call in the round (DSGT's y)
    assert sent_per_link(ledger, schedule, 0, 2) == {(2, 0): 150, (2, 1): 150}
    assert sent_per_link(ledger, schedule, 1, 2) == {}  # no exchange in round 1
    assert sent_per_link(ledger, schedule, 2, 2) == {}  # round 2 not exchanged yet


def test_record_frames_passes_each_view(tmp_path):
    class Frames(Recorder):
        def __init__(self):
            self.got = []

        def frame(self, k, agent, name, pose, intrinsics, image, depth=None):
            self.got.append((k, agent, name, pose[0, 3], intrinsics, image[0, 0, 0], depth))

    poses = np.stack([frame_pose(0, i) for i in range(3)]).astype(np.float32)
    images = np.stack([np.full((H, W, 3), i / 4, np.float32) for i in range(3)])
    views = Views(images, poses, 7.0, H, W, 0.1, 5.0, ["a", "b", "c"])
    rec = Frames()
    record_frames(rec, 4, views, [2, 0], [1, 0])
    record_frames(rec, 5, views, [1], 3)
    assert rec.got == [
        (4, 1, "c", 0.0, (7.0, 7.0, 4.0, 3.0), 0.5, None),
        (4, 0, "a", 0.0, (7.0, 7.0, 4.0, 3.0), 0.0, None),
        (5, 3, "b", 0.0, (7.0, 7.0, 4.0, 3.0), 0.25, None),
    ]


def test_merge_command_merges_parts_and_refuses_a_bad_one(tmp_path, capsys):
    pytest.importorskip("rerun")
    from ddnerf.record.__main__ import main

    assert main(["merge", str(tmp_path)]) == 2
    assert "no agent_*.rrd to merge" in capsys.readouterr().err
    for rank in range(AGENTS):  # a run that stopped before merging
        rec = build_recorder(RecordSettings("rerun", record_jpeg_quality=0))
        rec.open(tmp_path, rank, AGENTS)
        rec.scalars(0, rank, {"loss": 1.0 + rank})
        rec.close()
    (tmp_path / "record" / "agent_2.0.rrd").write_bytes(b"not a recording")
    assert main(["merge", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "agent_2.0.rrd" in err and err.count("\n") == 1
    assert not (tmp_path / "record.rrd").exists()
    (tmp_path / "record" / "agent_2.0.rrd").unlink()
    assert main(["merge", str(tmp_path), "--agents", "2"]) == 0
    rows = rrd_rows(tmp_path / "record.rrd")
    assert [rows[f"/metrics/loss/agent_{a}"]["Scalars:scalars"] for a in (0, 1)] == [
        [[1.0]],
        [[2.0]],
    ]
