"""Orbit cameras of the procedural scene, in the Blender convention (world +z up).

# Shapes: V views.

Poses are camera-to-world [4, 4]: columns x (right), y (up), z (backwards) and the
centre; the camera looks down its -z axis.
"""

from __future__ import annotations

import math

import numpy as np

CAMERA_RADIUS = 4.0
TRAIN_ELEVATION_DEG = (-5.0, 45.0)  # low enough that each side is seen only from that side
TEST_ELEVATION_DEG = 20.0


def look_at(eye: np.ndarray) -> np.ndarray:
    """Camera-to-world [4, 4] at ``eye`` looking at the origin, world +z up (Blender).

    ``z_cam = eye / |eye|`` (the camera looks down −z), ``x_cam = up × z_cam`` normalised,
    ``y_cam = z_cam × x_cam``.
    """
    z = eye / np.linalg.norm(eye)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = x, np.cross(z, x), z, eye
    return pose


def orbit_poses(azimuth: np.ndarray, elevation: np.ndarray, radius: float) -> np.ndarray:
    """Poses [V, 4, 4] at ``radius (cos e cos a, cos e sin a, sin e)`` looking at the origin."""
    eyes = radius * np.stack(
        [
            np.cos(elevation) * np.cos(azimuth),
            np.cos(elevation) * np.sin(azimuth),
            np.sin(elevation),
        ],
        -1,
    )
    return np.stack([look_at(e) for e in eyes])


def spiral_poses(n: int, seed: int) -> np.ndarray:
    """Golden-angle spiral: ``sin e_i`` uniform over the band (equal area), ``a_i = iγ + φ``."""
    rng = np.random.default_rng([seed, 1])
    lo, hi = (math.sin(math.radians(e)) for e in TRAIN_ELEVATION_DEG)
    frac = (np.arange(n) + 0.5 + rng.uniform(-0.25, 0.25, n)) / n
    elevation = np.arcsin(lo + (hi - lo) * frac)
    golden = math.pi * (3.0 - math.sqrt(5.0))
    azimuth = golden * np.arange(n) + rng.uniform(0.0, 2.0 * math.pi)
    return orbit_poses(azimuth, elevation, CAMERA_RADIUS)


def ring_poses(n: int) -> np.ndarray:
    """``n`` cameras at azimuths ``2πi/n`` and elevation ``TEST_ELEVATION_DEG``."""
    azimuth = 2.0 * math.pi * np.arange(n) / n
    return orbit_poses(azimuth, np.full(n, math.radians(TEST_ELEVATION_DEG)), CAMERA_RADIUS)
