"""Realistic inputs through the readers: perturbed training cameras (``PoseNoise``) and a robot's
sensor (``Sensor``) on the generated sequences, off by default (the same views bit for bit and
the same cache folders), with the true poses beside the given ones, and bad settings refused in
one line."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from ddnerf.config import one_line, register, to_config
from ddnerf.data import LLFFConfig, ProceduralConfig, RoomConfig, load_dataset, room_root
from ddnerf.data.config import PoseNoise, Sensor
from ddnerf.data.pose_noise import rotation_angle
from ddnerf.data.readers.llff import BOUND_MARGIN
from ddnerf.eval.trajectory import trajectory_errors
from ddnerf.train import CONF_DIR
from tests.unit.test_data_llff import make_llff

register()
SMALL_ROOM = {"resolution": 16, "frames": 4, "test_views": None}
PROCEDURAL = {"resolution": 16, "train_views": 6, "test_views": 2}


def assert_same_views(a, b) -> None:
    for field in dataclasses.fields(a):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if isinstance(x, np.ndarray):
            assert np.array_equal(x, y), field.name
        else:
            assert x == y, field.name


def angles_and_shifts(train) -> tuple[np.ndarray, np.ndarray]:
    given, true = train.poses.astype(np.float64), train.true_poses.astype(np.float64)
    rel = given[:, :3, :3] @ np.swapaxes(true[:, :3, :3], 1, 2)
    shift = np.linalg.norm(given[:, :3, 3] - true[:, :3, 3], axis=1)
    return np.degrees(rotation_angle(rel)), shift


def test_perturbed_procedural_cameras_keep_the_truth_and_the_test_views(tmp_path):
    exact_train, exact_test = load_dataset(ProceduralConfig(**PROCEDURAL), tmp_path)
    assert exact_train.true_poses is None and exact_test.true_poses is None
    cfg = ProceduralConfig(**PROCEDURAL, pose_noise_deg=3.0, pose_noise_shift=0.05)
    train, test = load_dataset(cfg, tmp_path)
    assert len(list(tmp_path.iterdir())) == 1  # the same scene on disk, perturbed when read
    assert np.array_equal(train.true_poses, exact_train.poses)
    assert np.array_equal(train.images, exact_train.images)
    assert_same_views(test, exact_test)
    angle, shift = angles_and_shifts(train)
    np.testing.assert_allclose(angle, 3.0, atol=0.01)  # float32 poses
    np.testing.assert_allclose(shift, 0.05 * np.linalg.norm(train.true_poses[:, :3, 3], axis=1),
                               rtol=1e-4)
    again, _ = load_dataset(cfg, tmp_path)
    assert np.array_equal(again.poses, train.poses)
    other, _ = load_dataset(dataclasses.replace(cfg, pose_noise_seed=1), tmp_path)
    assert not np.array_equal(other.poses, train.poses)


def test_perturbed_llff_cameras_move_by_a_fraction_of_the_nearest_bound(tmp_path):
    root = make_llff(tmp_path / "s")
    exact = LLFFConfig(root=str(root), downscale=2, test_views=None)
    (exact_train, exact_test) = load_dataset(exact, tmp_path)
    train, test = load_dataset(dataclasses.replace(exact, pose_noise_deg=1.0,
                                                   pose_noise_shift=0.1), tmp_path)
    assert np.array_equal(train.true_poses, exact_train.poses)
    assert_same_views(test, exact_test)
    angle, shift = angles_and_shifts(train)
    np.testing.assert_allclose(angle, 1.0, atol=0.01)
    np.testing.assert_allclose(shift, 0.1 / BOUND_MARGIN, rtol=1e-4)


def test_default_sensor_keeps_the_room_and_its_folder(tmp_path):
    assert room_root(RoomConfig(**SMALL_ROOM), tmp_path).name == "room_s0_fe112bdbda"
    seed_only = RoomConfig(**SMALL_ROOM, sensor_seed=5, depth_noise_z0=1.0)
    assert room_root(seed_only, tmp_path).name == "room_s0_fe112bdbda"  # no error is on
    assert Sensor().sensor_settings() == {}
    drifting = room_root(RoomConfig(**SMALL_ROOM, drift=0.01), tmp_path).name
    assert drifting.startswith("room_s0_") and drifting != "room_s0_fe112bdbda"


def test_a_robots_sensor_gives_noisy_depth_and_believed_poses_beside_the_truth(tmp_path):
    exact_train, exact_test = load_dataset(RoomConfig(**SMALL_ROOM, partition="contiguous"),
                                           tmp_path)
    assert exact_train.true_poses is None
    sensor = {"depth_noise_a": 0.0012, "depth_noise_b": 0.0019, "lost_pixels": 0.05,
              "drift": 0.03, "drift_yaw": 1.0, "frame_offset_m": 0.05, "frame_offset_deg": 2.0}
    cfg = RoomConfig(**SMALL_ROOM, partition="contiguous", **sensor)
    train, test = load_dataset(cfg, tmp_path)
    folder = room_root(cfg, tmp_path)
    assert (folder / "traj_true.txt").is_file()
    assert not (room_root(RoomConfig(**SMALL_ROOM), tmp_path) / "traj_true.txt").exists()
    for views, exact in ((train, exact_train), (test, exact_test)):
        assert np.array_equal(views.true_poses, exact.poses)
        assert np.array_equal(views.images, exact.images)  # colour is rendered from the truth
        valid = exact.depths > 0
        lost = valid & (views.depths == 0)
        assert 0.02 < lost.sum() / valid.sum() < 0.1  # ~5 % lost, in blobs
        kept = valid & (views.depths > 0)
        err = np.abs(views.depths[kept] - exact.depths[kept])
        assert 0.0 < err.mean() < 0.02
    errors = trajectory_errors(test.poses, test.true_poses)
    assert errors["raw"]["rotation_deg"] > 1.0  # the frame offset's 2° and the drift
    assert errors["raw"]["translation_cm"] > 1.0


def test_each_trajectory_but_the_first_starts_off_by_exactly_its_frame_offset(tmp_path):
    # hold_every = frames: the test split is the first frame of each trajectory
    cfg = RoomConfig(**SMALL_ROOM, hold_every=4, frame_offset_m=0.1, frame_offset_deg=3.0)
    train, firsts = load_dataset(cfg, tmp_path)
    assert firsts.names == ["frame000000", "frame000004", "frame000008"]
    angle, _ = angles_and_shifts(train)  # 3 training frames per trajectory
    np.testing.assert_allclose(angle, [0.0] * 3 + [3.0] * 6, atol=0.01)
    angle, first_shift = angles_and_shifts(firsts)
    np.testing.assert_allclose(angle, [0.0, 3.0, 3.0], atol=0.01)  # robot 0's is the team's
    np.testing.assert_allclose(first_shift, [0.0, 0.1, 0.1], atol=1e-5)


def composed(*overrides: str):
    with initialize_config_dir(CONF_DIR, version_base="1.3"):
        return to_config(compose("config", overrides=list(overrides)))


@pytest.mark.parametrize(
    ("overrides", "line"),
    [
        (("dataset=room", "dataset.pose_noise_deg=1"),
         "dataset.pose_noise_deg: not a setting of room (its settings: "),
        (("dataset=blender", "dataset.root=x", "dataset.drift=0.01"),
         "dataset.drift: not a setting of blender (its settings: "),
        (("dataset=room", "dataset.drift=-0.01"),
         "dataset.drift=-0.01 must be a number >= 0 and finite"),
        (("dataset=apartment", "dataset.lost_pixels=1.5"),
         "dataset.lost_pixels=1.5 must be a number in [0, 1)"),
        (("dataset=procedural", "dataset.pose_noise_deg=200"),
         "dataset.pose_noise_deg=200.0 must be a number in [0, 180)"),
    ],
)
def test_bad_or_foreign_settings_are_refused_in_one_line(overrides, line):
    with pytest.raises(Exception) as info:
        composed(*overrides)
    message = one_line(info.value)
    assert "\n" not in message and message.startswith(line), message


def test_the_settings_compose_on_the_readers_they_apply_to():
    assert composed("dataset=room", "dataset.drift=0.01").dataset.drift == 0.01
    assert composed("dataset=apartment", "dataset.frame_offset_deg=2").dataset.frame_offset_deg == 2
    assert composed("dataset.pose_noise_deg=3").dataset.pose_noise_deg == 3.0
    assert issubclass(LLFFConfig, PoseNoise) and not issubclass(RoomConfig, PoseNoise)
