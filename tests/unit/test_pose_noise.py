"""The noise math of the pose and sensor settings, on hand-worked cases: exact angles and
distances, drift of a known rate along a straight path, and the identity at zero settings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ddnerf.data.pose_noise import (
    axis_angle,
    depth_sigma,
    drift,
    frame_offset,
    lost_mask,
    noisy_depth,
    perturb_poses,
    random_units,
    rigid,
    rotation_angle,
)


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def ring(n: int = 12, radius: float = 4.0) -> np.ndarray:
    """Cameras on a circle, each turned about z by its azimuth."""
    out = []
    for k in range(n):
        phi = 2 * math.pi * k / n
        out.append(rigid(axis_angle(np.array([0.0, 0.0, 1.0]), phi),
                         radius * np.array([math.cos(phi), math.sin(phi), 0.5])))
    return np.stack(out)


def line(n: int, step: float) -> np.ndarray:
    """A straight path along x, ``n`` poses ``step`` apart, all with one orientation."""
    r = axis_angle(np.array([1.0, 0.0, 0.0]), math.pi / 2)  # camera looking along -y ... any
    return np.stack([rigid(r, np.array([k * step, 0.0, 1.0])) for k in range(n)])


def test_axis_angle_is_rodrigues_and_the_angle_reads_back():
    r = axis_angle(np.array([0.0, 0.0, 1.0]), math.pi / 2)
    np.testing.assert_allclose(r @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)
    for deg in (0.0, 0.5, 3.0, 90.0, 179.0):
        axis = random_units(rng(int(deg)), 1)[0]
        assert math.degrees(rotation_angle(axis_angle(axis, math.radians(deg)))) == pytest.approx(
            deg, abs=1e-6
        )


def test_random_units_are_unit_and_cover_the_sphere():
    u = random_units(rng(), 20000)
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0, rtol=1e-12)
    assert np.abs(u.mean(axis=0)).max() < 0.02  # uniform: mean 0, E[x²] = 1/3
    np.testing.assert_allclose((u**2).mean(axis=0), 1 / 3, atol=0.01)


def test_perturbed_cameras_are_off_by_exactly_the_angle_and_the_shift():
    poses = ring()
    shift = 0.05 * np.linalg.norm(poses[:, :3, 3], axis=1)
    out = perturb_poses(poses, 3.0, shift, rng(7))
    rel = out[:, :3, :3] @ np.swapaxes(poses[:, :3, :3], 1, 2)
    np.testing.assert_allclose(np.degrees(rotation_angle(rel)), 3.0, atol=1e-9)
    moved = np.linalg.norm(out[:, :3, 3] - poses[:, :3, 3], axis=1)
    np.testing.assert_allclose(moved, shift, rtol=1e-12)
    np.testing.assert_allclose(out[:, 3], poses[:, 3])  # still rigid transforms
    same_seed = perturb_poses(poses, 3.0, shift, rng(7))
    assert np.array_equal(out, same_seed)
    assert not np.array_equal(out, perturb_poses(poses, 3.0, shift, rng(8)))


def test_zero_settings_are_the_identity():
    poses = ring()
    assert np.array_equal(perturb_poses(poses, 0.0, 0.0, rng()), poses)
    assert np.array_equal(drift(poses, 0.0, 0.0, rng()), poses)
    assert np.array_equal(frame_offset(poses, 0.0, 0.0, rng()), poses)
    depth = np.array([[0.0, 1.0], [2.5, 0.4]])
    assert np.array_equal(noisy_depth(depth, 0.0, 0.0, 0.4, rng()), depth)
    assert not lost_mask((4, 5), 0.0, 2.0, rng()).any()


def test_drift_is_a_random_walk_of_steps_of_exactly_rate_times_their_length():
    poses = line(11, 0.5)  # 10 steps of 0.5 m: L = 5 m
    out = drift(poses, 0.02, 0.0, rng(3))
    assert np.array_equal(out[0], poses[0])  # the odometry starts where the robot is
    err = out[:, :3, 3] - poses[:, :3, 3]
    np.testing.assert_allclose(np.linalg.norm(np.diff(err, axis=0), axis=1), 0.02 * 0.5,
                               rtol=1e-9)
    assert np.linalg.norm(err[-1]) <= 0.02 * 5.0  # never more than rate L
    np.testing.assert_allclose(rotation_angle(out[:, :3, :3] @ poses[-1, :3, :3].T), 0, atol=1e-9)
    # E|e_end|² = rate² Σ d_i² (independent directions): 0.02² × 10 × 0.25 = 1e-3 m²
    ends = [drift(poses, 0.02, 0.0, rng(s))[-1, :3, 3] - poses[-1, :3, 3] for s in range(400)]
    assert np.mean(np.sum(np.square(ends), axis=1)) == pytest.approx(1e-3, rel=0.15)


def test_a_drift_bias_on_a_straight_path_ends_off_by_exactly_bias_times_its_length():
    poses = line(11, 0.5)
    out = drift(poses, 0.0, 0.0, rng(3), bias=0.01)
    err = np.linalg.norm(out[:, :3, 3] - poses[:, :3, 3], axis=1)
    np.testing.assert_allclose(err, 0.01 * 0.5 * np.arange(11), atol=1e-12)


def test_yaw_drift_turns_the_heading_by_rate_times_distance_each_step_about_the_vertical():
    poses = line(6, 1.0)
    out = drift(poses, 0.0, 0.4, rng(5))
    heading = out[:, :3, :3] @ np.swapaxes(poses[:, :3, :3], 1, 2)  # the world-frame error
    steps = heading[1:] @ np.swapaxes(heading[:-1], 1, 2)
    np.testing.assert_allclose(np.degrees(rotation_angle(steps)), 0.4, atol=1e-9)
    np.testing.assert_allclose(np.abs(steps[:, 2, 2]), 1.0, atol=1e-12)  # about the vertical
    # the first step is straight ahead of the true first pose, so only later positions drift
    np.testing.assert_allclose(out[1, :3, 3], poses[1, :3, 3], atol=1e-12)


def test_a_frame_offset_moves_the_first_camera_by_the_shift_and_turns_every_one():
    poses = ring(8)
    out = frame_offset(poses, 0.1, 3.0, rng(2))
    assert np.linalg.norm(out[0, :3, 3] - poses[0, :3, 3]) == pytest.approx(0.1, abs=1e-12)
    rel = out[:, :3, :3] @ np.swapaxes(poses[:, :3, :3], 1, 2)
    np.testing.assert_allclose(np.degrees(rotation_angle(rel)), 3.0, atol=1e-9)
    # rigid: distances between cameras are kept
    d_true = np.linalg.norm(poses[:, None, :3, 3] - poses[None, :, :3, 3], axis=-1)
    d_out = np.linalg.norm(out[:, None, :3, 3] - out[None, :, :3, 3], axis=-1)
    np.testing.assert_allclose(d_out, d_true, atol=1e-12)


def test_depth_sigma_is_the_structured_light_model():
    # a = 1.2 mm, b = 1.9 mm/m², z0 = 0.4 m: at 0.4 m 1.2 mm; at 2.4 m 1.2 + 1.9 × 4 = 8.8 mm
    sigma = depth_sigma(np.array([0.4, 2.4]), 0.0012, 0.0019, 0.4)
    np.testing.assert_allclose(sigma, [0.0012, 0.0088], rtol=1e-12)
    depth = np.full((200, 200), 2.4)
    depth[0, 0] = 0.0
    noisy = noisy_depth(depth, 0.0012, 0.0019, 0.4, rng(1))
    assert noisy[0, 0] == 0.0  # no return stays no return
    assert np.std(noisy[1:] - 2.4) == pytest.approx(0.0088, rel=0.02)


def test_lost_pixels_are_exactly_the_fraction_and_clump_into_blobs():
    mask = lost_mask((60, 80), 0.05, 3.0, rng(4))
    assert mask.sum() == round(0.05 * 60 * 80)
    # blobs: a lost pixel's right neighbour is far more often lost than the 5 % of chance
    assert (mask[:, :-1] & mask[:, 1:]).sum() / mask[:, :-1].sum() > 0.5
    scattered = lost_mask((60, 80), 0.05, 0.0, rng(4))  # no blur: scattered pixels
    assert (scattered[:, :-1] & scattered[:, 1:]).sum() / scattered[:, :-1].sum() < 0.2
