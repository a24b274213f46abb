"""Procedural room: layout, reuse, exact round trip through the Replica reader, cameras, zones."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from omegaconf import OmegaConf

from ddnerf.config import to_config
from ddnerf.data import (
    DatasetError,
    RoomConfig,
    camera_rays,
    generate_room,
    load_dataset,
    load_replica,
    partition_views,
    prepare_scene,
    read_room_scene,
)
from ddnerf.data.scenes import room
from ddnerf.data.scenes.primitives import Primitive

SMALL = {"seed": 0, "width": 16, "frames": 4, "trajectories": 3}
"""The room's parameters (``room.room_params``) of ``SMALL_CFG``."""
SMALL_CFG = RoomConfig(resolution=16, frames=4)


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    return generate_room(tmp_path_factory.mktemp("room") / "room", SMALL_CFG)


@pytest.fixture(scope="module")
def views(scene):
    """All 12 frames in sequence order (hold_every=2 splits, then merged back)."""
    train, test = load_replica(scene, hold_every=2)
    order = np.argsort(test.names + train.names)
    merged = [
        np.concatenate([test.poses, train.poses]),
        np.concatenate([test.depths, train.depths]),
    ]
    return train, test, [m[order] for m in merged]


def test_layout_camera_and_scene_files(scene):
    assert (scene / "results" / "frame000011.jpg").is_file()
    assert (scene / "results" / "depth000011.png").is_file()
    assert not (scene / "results" / "frame000012.jpg").exists()
    assert len((scene / "traj.txt").read_text().splitlines()) == 12
    camera = json.loads((scene / "cam_params.json").read_text())["camera"]
    # 16 wide, 90 degrees: fx = 8 / tan 45 = 8; height 12; file centre (W/2 - 1/2, H/2 - 1/2)
    assert camera == {"w": 16, "h": 12, "fx": 8.0, "fy": 8.0, "cx": 7.5, "cy": 5.5, "scale": 6553.5}
    assert room.image_size(80) == (60, 80) and room.image_size(18) == (14, 18)  # 13.5 rounds up
    info = read_room_scene(scene)
    assert info["trajectories"] == [[0, 4], [4, 8], [8, 12]] and info["params"] == SMALL
    assert info["bounds"] == [[-3.1, -2.1, -0.1], [3.1, 2.1, 2.5]]
    mesh = trimesh.load(scene / "mesh.ply")
    np.testing.assert_allclose(mesh.bounds, [[-3.1, -2.1, -0.1], [3.1, 2.1, 2.4]], atol=1e-6)
    assert mesh.visual.vertex_colors.shape == (len(mesh.vertices), 4)


def test_reuse_conflict_and_bad_parameters(scene, tmp_path):
    stamp = (scene / "scene.json").stat().st_mtime_ns
    assert room.room_params(SMALL_CFG) == SMALL
    assert generate_room(scene, SMALL_CFG) == scene
    assert (scene / "scene.json").stat().st_mtime_ns == stamp
    with pytest.raises(DatasetError, match="not a room"):
        generate_room(scene, RoomConfig(resolution=16, frames=4, trajectories=2))
    for bad, name in (({"resolution": 8}, "resolution=8"), ({"frames": 1}, "frames=1")):
        with pytest.raises(ValueError, match=name):
            generate_room(tmp_path / "r", RoomConfig(**bad))
    with pytest.raises(ValueError, match="trajectories=4 must be 1, 2 or 3"):
        generate_room(tmp_path / "r", RoomConfig(trajectories=4))
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(DatasetError, match="scene.json"):
        read_room_scene(tmp_path)


def test_reader_returns_the_rendered_poses_and_depths(scene, views):
    train, test, (poses, depths) = views
    assert len(train) == 6 and test.names == [f"frame{i:06d}" for i in (0, 2, 4, 6, 8, 10)]
    rendered = room.room_poses(0, 4, 3)
    np.testing.assert_allclose(poses, rendered, atol=1e-6)
    np.testing.assert_allclose(train.intrinsics, [[8.0, 8.0, 8.0, 6.0]] * 6)
    prims = [Primitive(**p) for p in read_room_scene(scene)["primitives"]]
    for n in range(12):
        _, exact = room.render_frame(prims, rendered[n], 16)
        # PNG units of 1/6553.5 m, rounded: half a unit, plus float32
        np.testing.assert_allclose(depths[n], exact, atol=0.5 / 6553.5 + 1e-6)
    assert (depths > 0).all()  # the open top is never in view at 25 degrees down


def _aabb_distance(point: np.ndarray, prim: dict) -> float:
    """Distance from a point to a primitive's bounding box: a lower bound of the true one."""
    lo, hi = Primitive(**prim).bounds()
    return float(np.linalg.norm(np.maximum(np.maximum(lo - point, point - hi), 0.0)))


def test_cameras_stay_in_their_zone_clear_of_every_surface(scene, views):
    info = read_room_scene(scene)
    poses = views[2][0]
    for a, (first, end) in enumerate(info["trajectories"]):
        zone = info["zones"][a]
        centres = poses[first:end, :3, 3]
        assert (centres[:, :2] > zone["min"]).all() and (centres[:, :2] < zone["max"]).all()
        assert (1.3 - 1e-6 <= centres[:, 2]).all() and (centres[:, 2] <= 1.5 + 1e-6).all()
        # looking down 25 degrees: the viewing axis -z has elevation -25
        elevation = np.degrees(np.arcsin(-poses[first:end, 2, 2]))
        np.testing.assert_allclose(elevation, -25.0, atol=1e-4)
        for c in centres:
            assert min(_aabb_distance(c, p) for p in info["primitives"]) >= 0.3
    furniture = [p for p in info["primitives"] if p["center"][2] > 0 and p["size"][-1] < 1.0]
    assert 6 <= len(furniture) <= 9  # 2-3 per zone


def _seen_points(poses: np.ndarray, depths: np.ndarray) -> np.ndarray:
    """World points of every pixel with depth, [P, 3]: o + D d with the reader's intrinsics."""
    points = []
    for pose, depth in zip(poses, depths):
        o, d = camera_rays(12, 16, (8.0, 8.0, 8.0, 6.0), torch.tensor(pose, dtype=torch.float64))
        points.append((o + torch.from_numpy(depth.astype(np.float64))[..., None] * d).numpy())
    return np.concatenate(points).reshape(-1, 3)


def test_left_end_wall_behind_the_partition_is_seen_by_trajectory_0_only(views):
    """A line of sight from the middle or right zone (camera y <= 0.5) to x = -3, y < 0.6 would
    cross the partition at x = -1 below the doorway (y >= 0.6): only trajectory 0 sees it."""
    _, _, (poses, depths) = views
    for a in range(3):
        p = _seen_points(poses[4 * a : 4 * a + 4], depths[4 * a : 4 * a + 4])
        on_wall = (np.abs(p[:, 0] + 3.0) < 2e-3) & (p[:, 1] < 0.6)
        assert on_wall.sum() > 20 if a == 0 else not on_wall.any(), a


def test_load_dataset_room_gives_each_agent_its_trajectory(tmp_path):
    yaml = OmegaConf.to_container(OmegaConf.load("conf/dataset/room.yaml"))
    yaml.pop("defaults")  # the preset's schema: the name says which
    cfg = to_config({"dataset": yaml | {"resolution": 16, "frames": 4, "hold_every": 2}}).dataset
    assert (cfg.name, cfg.partition, cfg.near, cfg.far) == ("room", "contiguous", 0.05, 8.0)
    prepare_scene(cfg, tmp_path)
    assert [p.name.startswith("room_s0_") for p in tmp_path.iterdir()] == [True]
    train, test = load_dataset(cfg, tmp_path)
    assert (len(train), len(test), train.images.shape[1:]) == (6, 6, (12, 16, 3))
    for a, idx in enumerate(partition_views(train.poses, 3, "contiguous")):
        frames = [int(train.names[i][5:]) for i in idx]
        assert all(4 * a <= f < 4 * a + 4 for f in frames), (a, frames)
    other, _ = load_dataset(RoomConfig(**cfg.__dict__ | {"scene_seed": 1}), tmp_path)
    assert len(list(tmp_path.iterdir())) == 2 and not np.array_equal(other.images, train.images)


@pytest.mark.parametrize(
    "bad, field",
    [
        ({"resolution": 8}, "dataset.resolution"),
        ({"frames": 1}, "dataset.frames"),
        ({"trajectories": 0}, "dataset.trajectories"),
        ({"trajectories": 4}, "dataset.trajectories"),
    ],
)
def test_room_config_validation_names_the_field(bad, field):
    with pytest.raises(ValueError, match=field):
        RoomConfig(**bad)
