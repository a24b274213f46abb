"""dataset=rosbag: real bags written by rosbags' own writers from a generated room, read back and
compared with what the Replica reader gives for the same frames; every kind of bad input."""

from __future__ import annotations

import math
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ddnerf.cli import main
from ddnerf.data.readers.replica import load_replica
from ddnerf.data.ros.bag import RosbagConfig, arrivals, bag_parts, check_agents, read_bags
from ddnerf.data.scenes.room import RoomConfig, generate_room
from ddnerf.data.scenes.room_bags import (
    CAMERA_FRAME,
    COLOR,
    DEPTH,
    INFO,
    PERIOD,
    POSE,
    T0,
    BagSpec,
    BagWriter,
    write_room_bag,
)
from ddnerf.data.views import DatasetError

FRAMES, HOLD = 8, 4


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> Path:
    cfg = RoomConfig(resolution=24, frames=FRAMES)
    return generate_room(tmp_path_factory.mktemp("room") / "room", cfg)


@pytest.fixture(scope="module")
def replica(room):
    return load_replica(room, hold_every=HOLD)


def settings(bags: list[Path], **kw) -> RosbagConfig:
    base = dict(color_topic=COLOR, info_topic=INFO, depth_topic=DEPTH, pose_topic=POSE)
    base.update(hold_every=HOLD)
    base.update(kw)
    return RosbagConfig(bags=[str(b) for b in bags], **base)


def tf_settings(bags: list[Path], **kw) -> RosbagConfig:
    return settings(
        bags, **{"pose_topic": None, "world_frame": "map", "camera_frame": CAMERA_FRAME, **kw}
    )


def test_three_bags_of_three_storages_equal_the_replica_reader(room, replica, tmp_path):
    bags = [
        write_room_bag(tmp_path / "robot0.bag", room, range(0, 8), BagSpec("ros1", "rgb8")),
        write_room_bag(
            tmp_path / "robot1", room, range(8, 16), BagSpec("sqlite3", "jpeg", pose="odom")
        ),
        write_room_bag(tmp_path / "robot2", room, range(16, 24), BagSpec("mcap", "bgr8")),
    ]
    bags[2] = next(bags[2].glob("*.mcap"))  # a bare .mcap file reads as well as its folder
    scene = read_bags(settings(bags))
    for got, want in zip((scene.train, scene.test), replica):
        assert len(got) == len(want)
        assert np.abs(got.poses - want.poses).max() <= 1e-6
        np.testing.assert_array_equal(got.images, want.images)  # the room's JPEGs, decoded alike
        np.testing.assert_array_equal(got.depths, want.depths)
        np.testing.assert_array_equal(got.intrinsics, want.intrinsics)
        assert (got.near, got.far) == (want.near, want.far)
    # hold-out 0, 4, 8, ... of all 24 frames leaves each robot 6 training frames, in stamp order
    assert scene.segments == [(0, 6), (6, 12), (12, 18)]
    assert [p.tolist() for p in bag_parts(scene.segments)] == [
        list(range(a, b)) for a, b in scene.segments
    ]
    assert scene.train.names[:2] == ["robot0_000001", "robot0_000002"]
    assert scene.test.names[1] == "robot0_000004"
    np.testing.assert_allclose(scene.stamps[:6], [0.1, 0.2, 0.3, 0.5, 0.6, 0.7])
    assert (scene.train.file_bytes > 24 * 18 * 4).all()  # colour + float32 depth messages


def test_each_trajectory_holds_out_its_own_frames(room, tmp_path):
    """dataset.trajectories (the mapping preset's one per robot): each bag, or each of T equal
    parts of one bag, holds out its own frames 0, k, 2k, ..., as the Replica reader does."""
    spec = BagSpec("ros1", "rgb8")
    bags = [write_room_bag(tmp_path / f"r{t}.bag", room, range(8 * t, 8 * t + 8), spec)
            for t in range(3)]
    one = write_room_bag(tmp_path / "all.bag", room, range(24), spec)
    want_train, want_test = load_replica(room, hold_every=3, trajectories=3)
    per_bag = read_bags(settings(bags, hold_every=3, trajectories=3))
    for scene in (per_bag, read_bags(settings([one], hold_every=3, trajectories=3))):
        # 8 frames a trajectory, k = 3: frames 0, 3, 6 of each are test views, 5 train
        assert (len(scene.train), len(scene.test)) == (15, 9)
        np.testing.assert_array_equal(scene.train.depths, want_train.depths)
        np.testing.assert_array_equal(scene.test.depths, want_test.depths)
    assert per_bag.segments == [(0, 5), (5, 10), (10, 15)]
    assert len(read_bags(settings(bags, hold_every=3)).test) == 8  # null: 0, 3, ..., 21 of all
    with pytest.raises(DatasetError, match="8 frame.s. cannot make dataset.trajectories=9"):
        read_bags(settings([bags[0]], trajectories=9))


def test_room_bags_command_writes_one_bag_per_robot(tmp_path, capsys):
    assert main(["room-bags", str(tmp_path / "out"), "--width", "16", "--frames", "4"]) == 0
    bags = sorted((tmp_path / "out" / "bags").iterdir())
    assert [b.name for b in bags] == ["bags.json", "robot0.bag", "robot1", "robot2"]
    assert any(f.suffix == ".db3" for f in bags[2].iterdir())
    assert any(f.suffix == ".mcap" for f in bags[3].iterdir())
    scene = read_bags(settings(bags[1:], hold_every=2))
    want = load_replica(tmp_path / "out" / "room", hold_every=2)
    assert np.abs(scene.train.poses - want[0].poses).max() <= 1e-6
    np.testing.assert_array_equal(scene.test.images, want[1].images)
    assert scene.segments == [(0, 2), (2, 4), (4, 6)]
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert "dataset=rosbag dataset.bags=[" in line and "agents=3" in line
    assert main(["room-bags", str(tmp_path / "out"), "--width", "16", "--frames", "4"]) == 0
    assert main(["room-bags", str(tmp_path / "out"), "--width", "16", "--frames", "1"]) == 2


@pytest.mark.parametrize("storage", ["ros1", "sqlite3", "mcap"])
def test_poses_from_tf_chain(room, replica, tmp_path, storage):
    path = tmp_path / ("b.bag" if storage == "ros1" else "b")
    bag = write_room_bag(path, room, range(FRAMES), BagSpec(storage, "png", pose="tf"))
    scene = read_bags(tf_settings([bag]))
    want_train = replica[0].subset(range(6))  # trajectory 0's training frames
    assert np.abs(scene.train.poses - want_train.poses).max() <= 1e-6
    np.testing.assert_array_equal(scene.train.images, want_train.images)  # PNG: lossless


def test_pose_of_the_robot_base_through_the_camera_mount(room, replica, tmp_path):
    bag = write_room_bag(tmp_path / "b.bag", room, range(FRAMES), BagSpec(pose="base"))
    s = settings([bag], pose_frame="base_link", camera_frame=CAMERA_FRAME)
    got = read_bags(s).train
    assert np.abs(got.poses - replica[0].poses[:6]).max() <= 1e-6
    wrong = read_bags(settings([bag])).train  # the base's pose taken for the camera's
    assert np.abs(wrong.poses - replica[0].poses[:6]).max() > 0.1


def test_arrivals_follow_the_bag_rhythm():
    stamps = np.array([0.0, 0.1, 0.2, 0.3, 0.5, 1.0])
    np.testing.assert_array_equal(arrivals(stamps, 0.25), [0, 0, 0, 1, 2, 4])
    with pytest.raises(ValueError, match="round_s=0"):
        arrivals(stamps, 0)


def test_reencoded_jpeg_mono_and_millimetre_depth(room, replica, tmp_path):
    want = replica[0].subset(range(6))
    jpeg = write_room_bag(
        tmp_path / "j.bag", room, range(FRAMES), BagSpec(image="jpeg90", depth="16UC1")
    )
    got = read_bags(settings([jpeg])).train
    error = np.abs(got.images - want.images)
    psnr = -10.0 * np.log10((error**2).mean())
    assert error.max() > 0 and psnr > 30.0  # re-encoded at JPEG quality 90: 32.7 dB at 24x18
    assert np.abs(got.depths - want.depths).max() <= 0.0005 + 1e-6  # rounded to millimetres
    mono = write_room_bag(
        tmp_path / "m.bag", room, range(FRAMES), BagSpec(image="mono8", depth=None)
    )
    got = read_bags(settings([mono], depth_topic=None)).train
    assert got.depths is None
    green = cv2.imread(str(room / "results" / "frame000001.jpg"))[..., 1] / np.float32(255)
    for channel in range(3):
        np.testing.assert_array_equal(got.images[0, ..., channel], green)


def test_downscale_matches_the_replica_reader(room, tmp_path):
    bag = write_room_bag(tmp_path / "d.bag", room, range(FRAMES), BagSpec())
    got = read_bags(settings([bag], downscale=2)).train
    want = load_replica(room, downscale=2, hold_every=HOLD)[0].subset(range(6))
    np.testing.assert_array_equal(got.images, want.images)
    np.testing.assert_array_equal(got.depths, want.depths)
    np.testing.assert_array_equal(got.intrinsics, want.intrinsics)


def room_camera_16() -> dict:
    """A 16x12 pinhole camera."""
    return {"w": 16, "h": 12, "fx": 10.0, "fy": 10.0, "cx": 7.5, "cy": 5.5}


def _synthetic_bag(
    path: Path, image_stamps, pose_stamps, poses, storage="ros1", encoding="rgb8", **info
):
    """A bag of 16x12 grey images at ``image_stamps``, PoseStamped ``poses`` at ``pose_stamps``."""
    w = BagWriter(path, storage)
    cam = room_camera_16()
    w.connect(INFO, "sensor_msgs/msg/CameraInfo")
    w.write(INFO, "sensor_msgs/msg/CameraInfo", T0, w.msgs.info(T0, cam, **info))
    for t, c2w in zip(pose_stamps, poses):
        w.write(POSE, "geometry_msgs/msg/PoseStamped", t, w.msgs.pose_stamped(t, c2w))
    channels = 1 if encoding == "mono8" else 3
    for t in image_stamps:
        image = np.full((12, 16, channels), 128, dtype=np.uint8)
        w.write(COLOR, "sensor_msgs/msg/Image", t, w.msgs.image(t, image, encoding))
    w.close()
    return path


def _yaw(deg: float, x: float) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = Rotation.from_euler("z", deg, degrees=True).as_matrix()
    out[0, 3] = x
    return out


def test_pose_interpolated_between_samples_and_skips_beyond_max_dt(tmp_path, caplog):
    # max_dt 80 ms; poses at 0 and 0.1 s; images at 0.025 s (interpolated between poses 25 and
    # 75 ms away), 0.13 s (the nearest, 30 ms away) and 0.3 s (200 ms from any pose: skipped)
    stamps = [T0 + 25_000_000, T0 + 130_000_000, T0 + 300_000_000]
    bag = _synthetic_bag(tmp_path / "i.bag", stamps, [T0, T0 + PERIOD], [_yaw(0, 0), _yaw(40, 1)])
    kw = {"depth_topic": None, "max_dt": 0.08}
    got = read_bags(settings([bag], hold_every=100, **kw)).test.poses  # frame 0
    got_all = read_bags(settings([bag], hold_every=2, **kw))
    # s = 0.25: yaw 10°, x 0.25; the Blender pose is the optical pose with y, z negated
    want = _yaw(10, 0.25) @ np.diag([1.0, -1.0, -1.0, 1.0])
    np.testing.assert_allclose(got[0], want, atol=1e-6)
    nearest = _yaw(40, 1) @ np.diag([1.0, -1.0, -1.0, 1.0])
    np.testing.assert_allclose(got_all.train.poses[0], nearest, atol=1e-6)
    assert len(got_all.train) + len(got_all.test) == 2
    assert "1 of 3 colour images have no pose (1)" in caplog.text
    assert f"{(T0 + 300_000_000) / 1e9:.9f}" in caplog.text


def test_all_zero_depth_frames_are_skipped(tmp_path, caplog):
    w = BagWriter(tmp_path / "z.bag", "ros1")
    w.write(INFO, "sensor_msgs/msg/CameraInfo", T0, w.msgs.info(T0, room_camera_16()))
    for k in range(3):
        t = T0 + k * PERIOD
        depth = np.full((12, 16), 0.0 if k == 1 else 2.0, dtype=np.float32)
        w.write(POSE, "geometry_msgs/msg/PoseStamped", t, w.msgs.pose_stamped(t, np.eye(4)))
        w.write(
            COLOR,
            "sensor_msgs/msg/Image",
            t,
            w.msgs.image(t, np.zeros((12, 16, 3), np.uint8), "rgb8"),
        )
        w.write(DEPTH, "sensor_msgs/msg/Image", t, w.msgs.image(t, depth, "32FC1"))
    w.close()
    scene = read_bags(settings([tmp_path / "z.bag"], hold_every=2))
    assert scene.train.names + scene.test.names == ["z_000002", "z_000000"]  # image 1 skipped
    assert (scene.train.depths == 2.0).all() and "1 depth image(s) all zero" in caplog.text


def test_body_axes_pose_is_turned_into_the_optical_frame(tmp_path):
    bag = _synthetic_bag(tmp_path / "b.bag", [T0, T0 + PERIOD], [T0, T0 + PERIOD], [np.eye(4)] * 2)
    s = settings([bag], depth_topic=None, pose_axes="body", hold_every=2)
    got = read_bags(s).train.poses[0]
    # body x forward, z up: the camera looks along world +x (Blender -z) with world +z as up (y)
    np.testing.assert_allclose(got[:3, 2], [-1.0, 0.0, 0.0], atol=1e-7)
    np.testing.assert_allclose(got[:3, 1], [0.0, 0.0, 1.0], atol=1e-7)


def test_distorted_image_is_undistorted_with_the_camerainfo(tmp_path):
    """A bright dot drawn where the distorted lens images a point lands, after the reader,
    where the pinhole camera projects it."""
    d = (-0.4, 0.1, 0.0, 0.0, 0.0)
    w = BagWriter(tmp_path / "u.bag", "ros1")
    cam = {"w": 64, "h": 48, "fx": 40.0, "fy": 40.0, "cx": 31.5, "cy": 23.5}
    w.write(INFO, "sensor_msgs/msg/CameraInfo", T0, w.msgs.info(T0, cam, d=d))
    k = np.array([[40.0, 0, 31.5], [0, 40.0, 23.5], [0, 0, 1]])
    point = np.array([[0.6, 0.45, 1.0]])
    uv = cv2.projectPoints(point, np.zeros(3), np.zeros(3), k, np.array(d))[0].reshape(2)
    image = np.zeros((48, 64, 3), dtype=np.uint8)
    cv2.circle(image, (int(round(uv[0])), int(round(uv[1]))), 1, (255, 255, 255), -1)
    for t in (T0, T0 + PERIOD):
        w.write(POSE, "geometry_msgs/msg/PoseStamped", t, w.msgs.pose_stamped(t, np.eye(4)))
        w.write(COLOR, "sensor_msgs/msg/Image", t, w.msgs.image(t, image, "rgb8"))
    w.close()
    got = read_bags(settings([tmp_path / "u.bag"], depth_topic=None, hold_every=2)).train.images[0]
    v, u = np.unravel_index(np.argmax(got[..., 0]), got.shape[:2])
    pinhole = k @ point[0]
    assert abs(u - pinhole[0]) <= 1.5 and abs(v - pinhole[1]) <= 1.5
    assert math.hypot(*(uv - pinhole[:2])) > 4  # the distortion moved the dot


# ---- bad input: one line, DatasetError (exit code 2 at the command line) ----


def _one_line(err: pytest.ExceptionInfo) -> str:
    text = str(err.value)
    assert "\n" not in text
    return text


def test_missing_topic_lists_the_bag_topics(room, tmp_path):
    bag = write_room_bag(tmp_path / "a.bag", room, range(3), BagSpec(depth=None))
    with pytest.raises(DatasetError) as err:
        read_bags(settings([bag], hold_every=2))
    text = _one_line(err)
    assert (
        f"{bag}: no topic {DEPTH}; the bag has: " in text
        and f"{COLOR} (sensor_msgs/msg/Image)" in text
    )


def test_unsupported_encoding(tmp_path):
    bag = _synthetic_bag(tmp_path / "e.bag", [T0], [T0], [np.eye(4)], encoding="yuv422")
    with pytest.raises(DatasetError) as err:
        read_bags(settings([bag], depth_topic=None))
    assert f"{bag}: {COLOR}" in _one_line(err) and "'yuv422' is not supported" in str(err.value)


def test_no_camerainfo(room, tmp_path):
    bag = write_room_bag(tmp_path / "n.bag", room, range(3), BagSpec(info=False))
    with pytest.raises(DatasetError) as err:
        read_bags(settings([bag], hold_every=2))
    assert _one_line(err) == f"{bag}: {INFO}: no CameraInfo message on the topic"


def test_too_many_images_without_pose(tmp_path):
    stamps = [T0 + i * PERIOD for i in range(4)]
    bag = _synthetic_bag(tmp_path / "p.bag", stamps, [T0 + 3 * PERIOD], [np.eye(4)])
    with pytest.raises(DatasetError) as err:
        read_bags(settings([bag], depth_topic=None, max_skipped=0.5))
    text = _one_line(err)
    assert "3 of 4 colour images have no pose (3)" in text and f"{T0 / 1e9:.9f} s" in text


@pytest.mark.parametrize("storage", ["ros1", "mcap"])
def test_truncated_bag(room, tmp_path, storage):
    full = write_room_bag(tmp_path / f"full_{storage}", room, range(4), BagSpec(storage))
    source = full if storage == "ros1" else next(full.glob("*.mcap"))
    path = tmp_path / f"half{'.bag' if storage == 'ros1' else '.mcap'}"
    data = source.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError) as err:
        read_bags(settings([path], hold_every=2))
    assert _one_line(err).startswith(f"{path}: ")


def test_not_a_bag_and_missing_bag(tmp_path):
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"not a bag at all")
    for path, message in (
        (junk, "cannot be read as a ROS 1 bag"),
        (tmp_path / "x.bag", "does not exist"),
    ):
        with pytest.raises(DatasetError, match=message):
            read_bags(settings([path]))
    with pytest.raises(DatasetError, match="no metadata.yaml"):
        read_bags(settings([tmp_path]))


def test_agents_must_equal_the_number_of_bags():
    s = RosbagConfig(bags=["a.bag", "b.bag", "c.bag"], pose_topic=POSE)
    check_agents(s, 3)
    check_agents(RosbagConfig(bags=["a.bag"], pose_topic=POSE), 5)  # one bag: partitioned
    with pytest.raises(DatasetError, match="dataset.bags has 3 bags .* but agents=2"):
        check_agents(s, 2)


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"bags": []}, "dataset.bags"),
        ({"pose_topic": None}, "dataset.pose_topic is null"),
        ({"max_dt": 0}, "dataset.max_dt=0"),
        ({"max_skipped": 1.5}, "dataset.max_skipped=1.5"),
        ({"hold_every": 1}, "dataset.hold_every=1"),
        ({"downscale": 0}, "dataset.downscale=0"),
        ({"pose_axes": "enu"}, "dataset.pose_axes='enu'"),
        ({"pose_frame": "base_link"}, "dataset.pose_frame='base_link' needs"),
        ({"near": 2.0, "far": 1.0}, "dataset.near=2.0"),
        ({"color_topic": ""}, "dataset.color_topic=''"),
        ({"pose_topic": ""}, "dataset.pose_topic='' must be null or a name"),
        ({"info_topic": "/cam", "depth_topic": "/cam"}, "pose_topic must differ"),
        ({"bags": ["a", "b"], "trajectories": 3},
         "dataset.trajectories=3 must be null or 2, the number of bags"),
        ({"trajectories": 0}, "dataset.trajectories=0 must be null or >= 1"),
    ],
)
def test_settings_name_the_bad_field(kw, field):
    base = {"bags": ["a.bag"], "pose_topic": POSE}
    base.update(kw)
    with pytest.raises(ValueError, match=field.replace(".", r"\.").replace("(", r"\(")):
        RosbagConfig(**base)


@pytest.mark.parametrize("storage", ["ros1", "mcap"])
def test_a_pose_topic_without_messages_names_the_bag_and_topic(tmp_path, storage):
    bag = tmp_path / ("empty.bag" if storage == "ros1" else "empty")
    w = BagWriter(bag, storage)
    w.write(INFO, "sensor_msgs/msg/CameraInfo", T0, w.msgs.info(T0, room_camera_16()))
    w.connect(POSE, "geometry_msgs/msg/PoseStamped")  # the topic is there, with no message
    image = np.full((12, 16, 3), 128, dtype=np.uint8)
    w.write(COLOR, "sensor_msgs/msg/Image", T0, w.msgs.image(T0, image, "rgb8"))
    w.close()
    with pytest.raises(DatasetError) as err:
        read_bags(settings([bag], depth_topic=None))
    assert _one_line(err) == f"{bag}: {POSE}: no pose messages on the topic"


def test_zero_quaternion_names_the_topic_and_stamp(tmp_path):
    w = BagWriter(tmp_path / "q.bag", "ros1")
    w.write(INFO, "sensor_msgs/msg/CameraInfo", T0, w.msgs.info(T0, room_camera_16()))
    msg = w.msgs.pose_stamped(T0, np.eye(4))
    msg.pose.orientation.w = 0.0
    w.write(POSE, "geometry_msgs/msg/PoseStamped", T0, msg)
    w.write(
        COLOR,
        "sensor_msgs/msg/Image",
        T0,
        w.msgs.image(T0, np.zeros((12, 16, 3), np.uint8), "rgb8"),
    )
    w.close()
    with pytest.raises(DatasetError) as err:
        read_bags(settings([tmp_path / "q.bag"], depth_topic=None))
    assert _one_line(err).startswith(f"{tmp_path / 'q.bag'}: {POSE}: at stamp {T0 / 1e9:.9f} s: ")
    assert "quaternion [0.0, 0.0, 0.0, 0.0]" in str(err.value)


def test_tf_frame_missing_lists_the_frames(room, tmp_path):
    bag = write_room_bag(tmp_path / "f.bag", room, range(3), BagSpec(pose="tf"))
    with pytest.raises(DatasetError) as err:
        read_bags(tf_settings([bag], world_frame="world", hold_every=2))
    assert "no frame dataset.world_frame='world'; frames: base_link, camera_color" in _one_line(err)


def test_bag_info_lists_topics_and_suggests_overrides(room, tmp_path, capsys):
    bags = [
        write_room_bag(tmp_path / "r0.bag", room, range(4), BagSpec()),
        write_room_bag(tmp_path / "r1", room, range(4), BagSpec("sqlite3", pose="tf")),
    ]
    assert main(["bag-info", *map(str, bags)]) == 0
    out = capsys.readouterr().out
    assert f"{bags[0]}: ROS 1, 16 messages, 0.300 s" in out
    assert f"{bags[1]}: ROS 2 sqlite3, 18 messages" in out
    assert re.search(rf"{COLOR} +sensor_msgs/msg/Image +4 +10\.00 +rgb8 24x18, frame camera_c", out)
    line = out.strip().splitlines()[-1].split()
    assert line[:3] == ["dataset=rosbag", f"dataset.bags=[{bags[0]},{bags[1]}]", "agents=2"]
    assert f"dataset.color_topic={COLOR}" in line and f"dataset.depth_topic={DEPTH}" in line
    assert f"dataset.info_topic={INFO}" in line and f"dataset.pose_topic={POSE}" in line
    assert "r1 suggests other settings" in out and "'world_frame': 'map'" in out


def test_bag_info_bad_bag_is_one_line_and_exit_2(tmp_path, capsys):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n garbage")
    assert main(["bag-info", str(junk)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"ddnerf: error: {junk}: cannot be read")
