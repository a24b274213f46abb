"""A 3-agent RGB-D mapping team reads one bag per robot (ROS 1, ROS 2 sqlite3, ROS 2 MCAP) and
scores as the same frames do from the Replica layout."""

from __future__ import annotations

import json

import pytest
from test_mapping import TINY_SDF
from test_train import run

from ddnerf.data.scenes.room import RoomConfig, generate_room
from ddnerf.data.scenes.room_bags import write_room_bags

pytestmark = pytest.mark.slow

TOPICS = [
    "dataset.color_topic=/camera/color/image_raw", "dataset.depth_topic=/camera/depth",
    "dataset.info_topic=/camera/camera_info", "dataset.pose_topic=/pose",
]


def test_three_bags_score_as_the_replica_layout(tmp_path):
    room = generate_room(tmp_path / "room", RoomConfig(resolution=16, frames=8))
    bags = write_room_bags(room, tmp_path / "bags")
    assert [b.name for b in bags][0].endswith(".bag") and len(bags) == 3
    team = [*TINY_SDF, "agents=3", "algorithm=cadmm", "dataset.hold_every=4"]
    mesh = f"dataset.gt_mesh={room / 'mesh.ply'}"
    replica = ["dataset=replica", f"dataset.root={room}", mesh]
    from_bags = ["dataset=rosbag", f"dataset.bags=[{','.join(map(str, bags))}]", mesh, *TOPICS]
    scores = []
    for name, args in (("replica", replica), ("bags", from_bags)):
        proc = run([*team, *args], tmp_path / name)
        assert proc.returncode == 0, proc.stderr[-3000:]
        scores.append(json.loads((tmp_path / name / "results.json").read_text())["per_agent"])
    for a, b in zip(*scores):
        assert len(a["train_views"]) == len(b["train_views"]) > 0
        assert a["psnr"] == pytest.approx(b["psnr"], abs=1e-3)
        assert a["depth_l1_cm"] == pytest.approx(b["depth_l1_cm"], abs=1e-3)
        ours, theirs = a["mesh"]["completion_ratio"], b["mesh"]["completion_ratio"]
        assert ours == pytest.approx(theirs, abs=0.5)


def test_bags_and_agents_must_agree(tmp_path):
    room = generate_room(tmp_path / "room", RoomConfig(resolution=16, frames=8))
    bags = write_room_bags(room, tmp_path / "bags")
    args = [*TINY_SDF, "agents=2", "dataset=rosbag", f"dataset.bags=[{','.join(map(str, bags))}]"]
    proc = run([*args, *TOPICS], tmp_path / "run")
    assert proc.returncode == 2
    errors = [x for x in proc.stderr.splitlines() if "ddnerf: error:" in x]
    assert len(errors) == 1 and "3 recordings (one per agent)" in errors[0]


def test_frames_arrive_at_the_pace_they_were_recorded(tmp_path):
    room = generate_room(tmp_path / "room", RoomConfig(resolution=16, frames=8))
    bags = write_room_bags(room, tmp_path / "bags")
    args = [*TINY_SDF, "agents=3", "dataset=rosbag", f"dataset.bags=[{','.join(map(str, bags))}]"]
    args += ["train.rounds=null", "train.round_s=0.5", "train.log_every=1"]
    proc = run([*args, *TOPICS], tmp_path / "run")
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = json.loads((tmp_path / "run" / "results.json").read_text())
    rows = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    frames = [r["frames"] for r in rows if r["agent"] == 0]
    assert frames == sorted(frames) and frames[-1] == len(results["per_agent"][0]["train_views"])
    assert results["rounds"] == len(frames)  # the budget: until the last frame has arrived
