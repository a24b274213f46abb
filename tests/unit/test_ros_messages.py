"""Decoding ROS messages (images, depth, CameraInfo) and poses (tracks, the tf tree), on message
objects built by hand: the cases the bag tests do not reach."""

from __future__ import annotations

from types import SimpleNamespace as NS

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ddnerf.data.ros.messages import decode_color, decode_depth, read_calibration
from ddnerf.data.ros.poses import TfTree, Track
from ddnerf.data.views import DatasetError

IMAGE = "sensor_msgs/msg/Image"


def image(array: np.ndarray, encoding: str, pad: int = 0, big: bool = False) -> NS:
    """An Image of ``array`` [H, W(, C)] with ``pad`` bytes after each row."""
    h, w = array.shape[:2]
    rows = array.astype(array.dtype.newbyteorder(">" if big else "<")).reshape(h, -1).view(np.uint8)
    rows = np.concatenate([rows, np.full((h, pad), 7, np.uint8)], axis=1)
    return NS(height=h, width=w, encoding=encoding, is_bigendian=int(big), step=rows.shape[1],
              data=rows.reshape(-1))


def test_row_padding_and_channel_orders():
    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    np.testing.assert_array_equal(decode_color(image(rgb, "rgb8", pad=3), IMAGE, "w"), rgb)
    np.testing.assert_array_equal(decode_color(image(rgb[..., ::-1], "bgr8"), IMAGE, "w"), rgb)
    bgra = np.concatenate([rgb[..., ::-1], np.full((2, 3, 1), 9, np.uint8)], axis=2)
    np.testing.assert_array_equal(decode_color(image(bgra, "bgra8", pad=1), IMAGE, "w"), rgb)
    mono = decode_color(image(rgb[..., 0], "mono8"), IMAGE, "w")
    np.testing.assert_array_equal(mono, np.repeat(rgb[..., :1], 3, axis=2))


def test_short_data_names_the_step():
    msg = image(np.zeros((2, 3, 3), np.uint8), "rgb8")
    msg.step = 5
    with pytest.raises(DatasetError, match="w: image of 3x2 rgb8 has step 5"):
        decode_color(msg, IMAGE, "w")


def test_depth_units_byte_order_and_invalid_values():
    mm = np.array([[1000, 0], [2500, 65535]], dtype=np.uint16)
    for big in (False, True):
        z = decode_depth(image(mm, "16UC1", pad=2, big=big), IMAGE, "w")
        np.testing.assert_allclose(z, [[1.0, 0.0], [2.5, 65.535]], rtol=1e-6)
    metres = np.array([[1.5, np.nan], [-1.0, np.inf]], dtype=np.float32)
    np.testing.assert_array_equal(
        decode_depth(image(metres, "32FC1"), IMAGE, "w"), [[1.5, 0], [0, 0]]
    )
    with pytest.raises(DatasetError, match="w: depth 'rgb8' is not supported"):
        decode_depth(image(np.zeros((2, 2, 3), np.uint8), "rgb8"), IMAGE, "w")
    packed = NS(format="16UC1; compressedDepth png", data=np.zeros(4, np.uint8))
    with pytest.raises(DatasetError, match="compressedDepth png' is not supported"):
        decode_depth(packed, "sensor_msgs/msg/CompressedImage", "w")


def test_compressed_png_is_exact_and_other_formats_are_refused():
    rgb = np.random.default_rng(0).integers(0, 256, (4, 5, 3), dtype=np.uint8)
    png = cv2.imencode(".png", rgb[..., ::-1])[1].reshape(-1)
    got = decode_color(NS(format="rgb8; png compressed bgr8", data=png), "x/CompressedImage", "w")
    np.testing.assert_array_equal(got, rgb)
    with pytest.raises(DatasetError, match="format 'theora' is not supported"):
        decode_color(NS(format="theora", data=png), "x/CompressedImage", "w")
    with pytest.raises(DatasetError, match="does not decode"):
        decode_color(NS(format="jpeg", data=png[:20]), "x/CompressedImage", "w")


def info(model: str, d: list, **kw) -> NS:
    fields = dict(width=640, height=480, distortion_model=model, binning_x=0, binning_y=0,
                  roi=NS(x_offset=0, y_offset=0, width=0, height=0))
    fields.update(kw)
    return NS(k=[500.0, 0, 319.5, 0, 501.0, 239.5, 0, 0, 1], d=d, **fields)


def test_camerainfo_principal_point_and_lens_models():
    cal = read_calibration(info("plumb_bob", [0.0] * 5), "w")
    assert cal.camera == (500.0, 501.0, 320.0, 240.0) and cal.size == (640, 480)
    assert cal.lens.model == "pinhole"  # all-zero coefficients: nothing to undistort
    fisheye = read_calibration(info("equidistant", [0.1, 0.01, 0.0, 0.0]), "w").lens
    assert fisheye.model == "fisheye" and fisheye.coeffs == (0.1, 0.01, 0.0, 0.0)
    eight = read_calibration(info("rational_polynomial", [0.1] * 8), "w").lens
    assert eight.model == "opencv" and len(eight.coeffs) == 8
    with pytest.raises(DatasetError, match="distortion model 'double_sphere' is not supported"):
        read_calibration(info("double_sphere", [0.1]), "w")
    with pytest.raises(DatasetError, match="binning or a region of interest"):
        read_calibration(info("plumb_bob", [], binning_x=2), "w")
    with pytest.raises(DatasetError, match="positive focal lengths"):
        read_calibration(info("plumb_bob", [], width=0), "w")


def rigid(deg: float, x: float) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = Rotation.from_euler("z", deg, degrees=True).as_matrix()
    out[0, 3] = x
    return out


def test_track_exact_nearest_and_duplicate_stamps():
    track = Track([10, 0, 10], [rigid(0, 9), rigid(0, 0), rigid(90, 1)])  # stamp 10 twice: last
    assert len(track) == 2
    np.testing.assert_allclose(track.at(10, 0), rigid(90, 1))
    np.testing.assert_allclose(track.at(5, 5), rigid(45, 0.5), atol=1e-12)
    np.testing.assert_allclose(track.at(13, 3), rigid(90, 1))  # past the end: the nearest
    assert track.at(14, 3) is None and track.at(5, 4) is None
    empty = Track([], [])  # a pose topic without messages: no pose at any stamp
    assert len(empty) == 0 and empty.at(0, 10**9) is None


def tf_message(parent: str, child: str, t: np.ndarray, stamp: int = 0) -> NS:
    q = Rotation.from_matrix(t[:3, :3]).as_quat()
    header = NS(frame_id=parent, stamp=NS(sec=0, nanosec=stamp))
    transform = NS(translation=NS(x=t[0, 3], y=t[1, 3], z=t[2, 3]),
                   rotation=NS(x=q[0], y=q[1], z=q[2], w=q[3]))
    return NS(transforms=[NS(header=header, child_frame_id=child, transform=transform)])


def test_tf_lookup_both_ways_through_a_common_ancestor():
    tree = TfTree()
    tree.add(tf_message("map", "odom", rigid(30, 1)), static=True)
    tree.add(tf_message("/odom", "base", rigid(0, 0), stamp=0), static=False)
    tree.add(tf_message("odom", "base", rigid(0, 2), stamp=10), static=False)
    tree.add(tf_message("map", "landmark", rigid(-20, 3)), static=True)
    base = rigid(30, 1) @ rigid(0, 1)  # map <- odom <- base at stamp 5 (interpolated)
    np.testing.assert_allclose(tree.lookup("map", "base", 5, 5), base, atol=1e-12)
    np.testing.assert_allclose(tree.lookup("base", "map", 5, 5), np.linalg.inv(base), atol=1e-12)
    want = np.linalg.solve(rigid(-20, 3), base)  # landmark <- map <- ... <- base
    np.testing.assert_allclose(tree.lookup("landmark", "base", 5, 5), want, atol=1e-12)
    assert tree.lookup("map", "base", 30, 5) is None  # no /tf sample near stamp 30
    tree.add(tf_message("elsewhere", "cam", np.eye(4)), static=True)
    assert not tree.connected("map", "cam") and tree.lookup("map", "cam", 5, 5) is None
    assert tree.chain("base") == ["base", "odom", "map"]
