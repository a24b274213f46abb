"""Trajectory metrics on hand-computed cases: a known offset gives exactly that error raw and
none once aligned; rotations of a known angle; bad shapes refused in one line."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ddnerf.data.pose_noise import axis_angle, rigid
from ddnerf.eval.trajectory import (
    aligned,
    ate,
    given_pose_errors,
    position_errors,
    rigid_alignment,
    rotation_errors,
    trajectory_errors,
)

Z = np.array([0.0, 0.0, 1.0])


def square_loop() -> np.ndarray:
    """Eight cameras around a 2 m x 1 m rectangle at two heights (not collinear)."""
    corners = [(0, 0, 1), (1, 0, 1.2), (2, 0, 1), (2, 1, 1.2), (1, 1, 1), (0, 1, 1.2),
               (0.5, 0.5, 1.4), (1.5, 0.5, 0.8)]
    return np.stack([rigid(axis_angle(Z, 0.3 * k), np.array(c, float))
                     for k, c in enumerate(corners)])


def test_exact_poses_have_no_error():
    poses = square_loop()
    errors = trajectory_errors(poses, poses)
    assert errors["raw"] == {"translation_cm": 0.0, "rotation_deg": 0.0}
    assert errors["aligned"] == pytest.approx({"translation_cm": 0.0, "rotation_deg": 0.0},
                                              abs=1e-9)


def test_a_known_offset_is_that_error_raw_and_none_aligned():
    true = square_loop()
    shifted = true.copy()
    shifted[:, :3, 3] += [0.03, 0.0, 0.04]  # 5 cm
    errors = trajectory_errors(shifted, true)
    assert errors["raw"]["translation_cm"] == pytest.approx(5.0, abs=1e-12)
    assert errors["raw"]["rotation_deg"] == 0.0
    assert errors["aligned"]["translation_cm"] == pytest.approx(0.0, abs=1e-9)
    assert errors["aligned"]["rotation_deg"] == pytest.approx(0.0, abs=1e-6)


def test_a_rigid_frame_offset_of_2_degrees_is_removed_by_alignment():
    true = square_loop()
    offset = rigid(axis_angle(np.array([0.0, 0.6, 0.8]), math.radians(2.0)), [0.1, -0.05, 0.0])
    given = offset @ true
    errors = trajectory_errors(given, true)
    assert errors["raw"]["rotation_deg"] == pytest.approx(2.0, abs=1e-9)
    assert errors["raw"]["translation_cm"] > 5.0
    assert errors["aligned"]["translation_cm"] == pytest.approx(0.0, abs=1e-9)
    assert errors["aligned"]["rotation_deg"] == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_allclose(rigid_alignment(given[:, :3, 3], true[:, :3, 3]),
                               np.linalg.inv(offset), atol=1e-12)


def test_rotation_errors_of_known_angles_and_their_rms():
    true = square_loop()[:2]
    given = true.copy()
    given[0, :3, :3] = axis_angle(np.array([1.0, 0.0, 0.0]), math.radians(3.0)) @ true[0, :3, :3]
    given[1, :3, :3] = axis_angle(Z, math.radians(4.0)) @ true[1, :3, :3]
    np.testing.assert_allclose(rotation_errors(given, true), [3.0, 4.0], atol=1e-9)
    assert ate(given, true)["rotation_deg"] == pytest.approx(math.sqrt((9 + 16) / 2), abs=1e-9)
    assert ate(given, true)["translation_cm"] == 0.0


def test_position_errors_and_their_rms_in_cm():
    true = square_loop()[:2]
    given = true.copy()
    given[0, 0, 3] += 0.03
    given[1, 1, 3] -= 0.04
    np.testing.assert_allclose(position_errors(given, true), [0.03, 0.04], atol=1e-15)
    assert ate(given, true)["translation_cm"] == pytest.approx(100 * math.sqrt(0.0025 / 2))


def test_alignment_is_a_rotation_never_a_reflection():
    true = square_loop()
    mirrored = true.copy()
    mirrored[:, 2, 3] *= -1.0  # the centres mirrored in z = 0: no rotation maps them back
    a = rigid_alignment(mirrored[:, :3, 3], true[:, :3, 3])
    assert np.linalg.det(a[:3, :3]) == pytest.approx(1.0)
    assert aligned(mirrored, true).shape == true.shape


def test_bad_shapes_are_refused_in_one_line():
    with pytest.raises(ValueError, match=r"need two \[N, 4, 4\] with the same N >= 1"):
        ate(np.zeros((3, 4, 4)), np.zeros((2, 4, 4)))


def test_an_agents_given_pose_errors_only_when_its_views_carry_true_poses():
    true = square_loop()
    assert given_pose_errors(true, None) == {}
    shifted = true.copy()
    shifted[:, 0, 3] += 0.02
    out = given_pose_errors(shifted, true)
    assert out["ate_given"]["raw"]["translation_cm"] == pytest.approx(2.0, abs=1e-12)
    assert set(out["ate_given"]) == {"raw", "aligned"}
