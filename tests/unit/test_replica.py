"""NICE-SLAM Replica / Apartment reader on tiny hand-made sequences: scales, poses, errors."""

import json
import logging
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from ddnerf.config import to_config
from ddnerf.data import DatasetError, ReplicaConfig, camera_rays, load_dataset, load_replica

W, H, N = 16, 12, 6
CAMERA = {"w": W, "h": H, "fx": 10.0, "fy": 11.0, "cx": 7.25, "cy": 5.5, "scale": 6553.5}
RGB = np.array([200, 100, 30], np.uint8)  # frame i has RGB + (0, 0, 10 i)


def opencv_pose(i: int) -> np.ndarray:
    """OpenCV camera-to-world: rotation 0.2 i about a tilted axis, translation (i, ½, −i/5)."""
    axis = np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2])
    rot, _ = cv2.Rodrigues(0.2 * i * axis)
    c2w = np.eye(4)
    c2w[:3, :3], c2w[:3, 3] = rot, (i, 0.5, -0.2 * i)
    return c2w


def depth_units(i: int) -> np.ndarray:
    """uint16 [H, W]: 6553 + 1000 i + 7 (v W + u), so every pixel differs."""
    v, u = np.mgrid[:H, :W]
    return (6553 + 1000 * i + 7 * (v * W + u)).astype(np.uint16)


def _write(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), image)


def _colour(i: int, w: int = W, h: int = H) -> np.ndarray:
    rgb = RGB + np.array([0, 0, 10 * i], np.uint8)
    return np.ascontiguousarray(np.broadcast_to(rgb[::-1], (h, w, 3)))  # cv2 writes BGR


def make_replica(root: Path, n: int = N, camera: dict | None = CAMERA) -> Path:
    for i in range(n):
        _write(root / "results" / f"frame{i:06d}.jpg", _colour(i))
        _write(root / "results" / f"depth{i:06d}.png", depth_units(i))
    lines = [" ".join(f"{x:.17g}" for x in opencv_pose(i).reshape(-1)) for i in range(n)]
    (root / "traj.txt").write_text("\n".join(lines) + "\n")
    if camera is not None:
        (root / "cam_params.json").write_text(json.dumps({"camera": camera}))
    return root


def make_apartment(root: Path, n: int = N, w: int = W, h: int = H, camera=CAMERA) -> Path:
    log = []
    for i in range(n):
        _write(root / "color" / f"{i:05d}.jpg", _colour(i, w, h))
        _write(root / "depth" / f"{i:05d}.png", np.full((h, w), 1500 + i, np.uint16))
        log.append(f"{i} {i} {i + 1}")
        log += [" ".join(f"{x:.17g}" for x in row) for row in opencv_pose(i)]
    (root / "scene").mkdir()
    (root / "scene" / "trajectory.log").write_text("\n".join(log) + "\n")
    if camera is not None:
        (root / "cam_params.json").write_text(json.dumps({"camera": camera}))
    return root


def test_depth_scale_colour_names_bytes_and_intrinsics(tmp_path):
    train, test = load_replica(make_replica(tmp_path), hold_every=8, near=0.1, far=9.0)
    assert test.names == ["frame000000"] and train.names == [f"frame{i:06d}" for i in range(1, 6)]
    assert train.depths.dtype == np.float32 and train.images.dtype == np.float32
    np.testing.assert_array_equal(train.depths[1], (depth_units(2) / 6553.5).astype(np.float32))
    # cv2 reads BGR: the reader must give RGB (JPEG of a flat colour is exact to a level or two)
    np.testing.assert_allclose(
        train.images[1], np.broadcast_to((200, 100, 50), (H, W, 3)) / 255, atol=3 / 255
    )
    # file cx, cy count pixel centres at integers; ddnerf's at u + 1/2
    np.testing.assert_allclose(train.intrinsics, [[10.0, 11.0, 7.75, 6.0]] * 5)
    assert train.focal == 10.0 and (train.height, train.width) == (H, W)
    assert (train.near, train.far) == (0.1, 9.0)
    size = lambda i: sum((tmp_path / "results" / f"{s}{i:06d}.{e}").stat().st_size  # noqa: E731
                         for s, e in (("frame", "jpg"), ("depth", "png")))
    assert train.file_bytes.tolist() == [size(i) for i in range(1, 6)]
    over, _ = load_replica(tmp_path, depth_scale=1000.0)
    np.testing.assert_array_equal(over.depths[0], (depth_units(1) / 1000.0).astype(np.float32))


def test_opencv_pose_becomes_blender_and_a_known_point_lands_on_its_pixel(tmp_path):
    root = make_replica(tmp_path)
    # the point X seen at pixel (u, v) = (3, 7) of frame 1, at depth 16384 units, in OpenCV terms:
    # x_cam = ((u - cx) z / fx, (v - cy) z / fy, z) with the file's integer-centre cx, cy
    units = depth_units(1)
    units[7, 3] = 16384
    _write(root / "results" / "depth000001.png", units)
    z = 16384 / 6553.5
    x_cam = np.array([(3 - 7.25) * z / 10.0, (7 - 5.5) * z / 11.0, z])
    c2w = opencv_pose(1)
    point = c2w[:3, :3] @ x_cam + c2w[:3, 3]
    train, _ = load_replica(root)
    expected = c2w.copy()
    expected[:3, 1:3] *= -1  # y and z columns flipped, translation kept
    np.testing.assert_allclose(train.poses[0], expected, atol=1e-6)
    pose = torch.tensor(train.poses[0], dtype=torch.float64)
    o, d = camera_rays(H, W, tuple(train.intrinsics[0].tolist()), pose)
    hit = (o[7, 3] + float(train.depths[0, 7, 3]) * d[7, 3]).numpy()
    np.testing.assert_allclose(hit, point, atol=1e-5)


def test_hold_every_split_keeps_sequence_order(tmp_path):
    train, test = load_replica(make_replica(tmp_path), hold_every=3)
    assert test.names == ["frame000000", "frame000003"]
    assert train.names == ["frame000001", "frame000002", "frame000004", "frame000005"]
    np.testing.assert_allclose(test.poses[1, :3, 3], [3.0, 0.5, -0.6], atol=1e-6)


@pytest.mark.parametrize("d", [2, 3])
def test_downscale_averages_colour_and_keeps_the_centre_depth(tmp_path, d):
    root = make_replica(tmp_path)
    colour = np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8)
    _write(root / "results" / "frame000001.jpg", colour)
    full, _ = load_replica(root)
    small, _ = load_replica(root, downscale=d)
    h, w = H // d, W // d  # 3: 12x16 -> 4x5, cropping the last column
    assert small.images.shape == (5, h, w, 3) and small.depths.shape == (5, h, w)
    blocks = full.images[0, : h * d, : w * d].reshape(h, d, w, d, 3).mean((1, 3))
    np.testing.assert_allclose(small.images[0], blocks, atol=1e-6)
    # nearest pixel to each block's centre: d v + d // 2 (2: one of the four central pixels)
    np.testing.assert_array_equal(small.depths, full.depths[:, d // 2 :: d, d // 2 :: d][:, :h, :w])
    np.testing.assert_allclose(
        small.intrinsics[0], np.array([10.0, 11.0, 7.75, 6.0]) / d, rtol=1e-6
    )


def test_apartment_layout_with_its_default_camera_and_depth_scale(tmp_path):
    train, test = load_replica(make_apartment(tmp_path, n=3, w=1280, h=720, camera=None))
    assert train.names == ["00001", "00002"] and test.names == ["00000"]
    k = [607.4694213867188, 607.4534912109375, 636.9967041015625 + 0.5, 369.2689514160156 + 0.5]
    np.testing.assert_allclose(train.intrinsics[0], k, rtol=1e-7)
    np.testing.assert_allclose(train.depths[1], 1.502, rtol=1e-6)  # millimetres
    expected = opencv_pose(2)
    expected[:3, 1:3] *= -1
    np.testing.assert_allclose(train.poses[1], expected, atol=1e-6)


def test_a_single_frame_leaves_no_training_view(tmp_path):
    with pytest.raises(DatasetError, match="1 frame.* no training view with hold_every=8"):
        load_replica(make_replica(tmp_path, n=1))


def test_cam_params_in_the_parent_folder(tmp_path):
    (tmp_path / "cam_params.json").write_text(json.dumps({"camera": CAMERA | {"scale": 100.0}}))
    train, _ = load_replica(make_replica(tmp_path / "room0", camera=None))
    np.testing.assert_array_equal(train.depths[0], (depth_units(1) / 100.0).astype(np.float32))


def _replace_line(path: Path, n: int, text: str) -> None:
    lines = path.read_text().splitlines()
    lines[n - 1] = text
    path.write_text("\n".join(lines) + "\n")


def _unlink(name: str):
    return lambda root: (root / "results" / name).unlink()


def _image(name: str, image: np.ndarray):
    return lambda root: _write(root / "results" / name, image)


def _garbage(name: str, data: bytes):
    return lambda root: (root / "results" / name).write_bytes(data)


def _camera(meta: dict):
    return lambda root: (root / "cam_params.json").write_text(json.dumps(meta))


def _traj_line(n: int, edit):
    """Line n (1-based) of traj.txt becomes pose n - 1's 16 numbers after ``edit``."""
    text = "" if edit is None else " ".join(edit([f"{x:.17g}" for x in opencv_pose(n - 1).ravel()]))
    return lambda root: _replace_line(root / "traj.txt", n, text)


def _scaled(values: list[str]) -> list[str]:
    """Rotation rows scaled by 1.01: det 1.03, not a rotation."""
    return [f"{1.01 * float(x):.17g}" if i % 4 < 3 else x for i, x in enumerate(values)]


BAD_REPLICA = {  # case: (edit of the good sequence, substrings of the one-line message)
    "missing depth": (_unlink("depth000002.png"), ["depth000002.png", "does not exist"]),
    "missing colour": (
        _unlink("frame000004.jpg"),
        ["frame000004.jpg", "does not exist", "5 colour images, 6 depth files"],
    ),
    "extra depth": (
        _image("depth000099.png", depth_units(0)),
        ["frame000099.jpg", "6 colour images, 7 depth files"],
    ),
    "undecodable colour": (
        _garbage("frame000001.jpg", b"not a jpeg"),
        ["frame000001.jpg", "decod"],
    ),
    "undecodable depth": (_garbage("depth000003.png", b"\x89PNG"), ["depth000003.png", "decod"]),
    "8-bit depth": (
        _image("depth000003.png", np.ones((H, W), np.uint8)),
        ["depth000003.png", "16-bit"],
    ),
    "depth size": (
        _image("depth000001.png", depth_units(1)[:8, :10]),
        ["depth000001.png", "10x8", "frame000001.jpg is 16x12"],
    ),
    "colour size": (
        _image("frame000003.jpg", _colour(3, 20, 12)),
        ["frame000003.jpg", "20x12", "frame000000.jpg is 16x12"],
    ),
    "camera size": (
        _camera({"camera": CAMERA | {"w": 20}}),
        ["frame000000.jpg", "16x12", "cam_params.json says 20x12"],
    ),
    "camera format": (_camera({"cam": CAMERA}), ["cam_params.json", "'camera'"]),
    "short trajectory": (_traj_line(6, None), ["traj.txt", "5 poses for 6 frames"]),
    "15 numbers": (
        _traj_line(3, lambda v: v[:15]),
        ["traj.txt", "line 3 has 15 numbers, expected 16"],
    ),
    "not a number": (
        _traj_line(2, lambda v: v[:4] + ["abc"] + v[5:]),
        ["traj.txt", "line 2", "'abc' is not a number"],
    ),
    "non-finite": (
        _traj_line(4, lambda v: v[:3] + ["nan"] + v[4:]),
        ["traj.txt", "line 4", "non-finite"],
    ),
    "not a rotation": (_traj_line(5, _scaled), ["traj.txt", "line 5", "not a rotation"]),
}


@pytest.mark.parametrize("case", sorted(BAD_REPLICA))
def test_bad_replica_input_is_one_line_naming_the_file(tmp_path, case):
    edit, expected = BAD_REPLICA[case]
    root = make_replica(tmp_path)
    edit(root)
    with pytest.raises(DatasetError) as info:
        load_replica(root)
    message = str(info.value)
    assert message.splitlines() == [message]
    for part in expected:
        assert part in message, (part, message)


BAD_LOG = {  # case: (edit of the lines of a good 6-frame log, substrings of the message)
    "29 lines": (lambda lines: lines[:-1], ["trajectory.log", "29 non-empty lines", "of 5"]),
    "header": (
        lambda lines: lines[:5] + ["1 1"] + lines[6:],
        ["trajectory.log", "line 6 has 2 numbers, expected 3"],
    ),
    "row": (lambda lines: lines[:7] + ["1 0 x 0"] + lines[8:], ["trajectory.log", "line 8", "'x'"]),
}


@pytest.mark.parametrize("case", sorted(BAD_LOG))
def test_malformed_trajectory_log_names_file_and_line(tmp_path, case):
    edit, expected = BAD_LOG[case]
    root = make_apartment(tmp_path)
    log = root / "scene" / "trajectory.log"
    log.write_text("\n".join(edit(log.read_text().splitlines())) + "\n")
    with pytest.raises(DatasetError) as info:
        load_replica(root)
    for part in expected:
        assert part in str(info.value), (part, str(info.value))


def test_neither_layout_names_root_and_what_was_looked_for(tmp_path):
    with pytest.raises(DatasetError, match=r"results/frame\*\.jpg.*color/\*\.jpg") as info:
        load_replica(tmp_path)
    assert str(info.value).startswith(str(tmp_path))


def test_all_zero_depth_frame_is_skipped_with_a_warning(tmp_path, caplog):
    root = make_replica(tmp_path)
    _write(root / "results" / "depth000002.png", np.zeros((H, W), np.uint16))
    with caplog.at_level(logging.WARNING, logger="ddnerf"):
        train, test = load_replica(root, hold_every=3)
    assert any("depth000002.png" in r.getMessage() for r in caplog.records)
    # split of the 5 kept frames 0 1 3 4 5: kept positions 0 and 3 are test
    assert test.names == ["frame000000", "frame000004"]
    assert train.names == ["frame000001", "frame000003", "frame000005"]
    for i in range(N):
        _write(root / "results" / f"depth{i:06d}.png", np.zeros((H, W), np.uint16))
    with pytest.raises(DatasetError, match="every depth image is all zero"):
        load_replica(root)


def test_replica_config_yaml_and_depth_scale_validation(tmp_path):
    yaml = OmegaConf.to_container(OmegaConf.load("conf/dataset/replica.yaml"))
    yaml.pop("defaults")  # the preset's schema: the name says which
    with pytest.raises(ValueError, match="dataset.root"):
        to_config({"dataset": yaml})
    cfg = to_config(
        {"dataset": yaml | {"root": str(make_replica(tmp_path)), "depth_scale": 1000.0}}
    )
    assert (cfg.dataset.partition, cfg.dataset.near, cfg.dataset.far) == ("contiguous", 0.05, 12.0)
    train, test = load_dataset(cfg.dataset, tmp_path / "cache")
    assert len(train) + len(test) == N and test.names == ["frame000000"]
    np.testing.assert_array_equal(train.depths[0], (depth_units(1) / 1000.0).astype(np.float32))
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="dataset.depth_scale"):
            ReplicaConfig(root=str(tmp_path), depth_scale=bad)
