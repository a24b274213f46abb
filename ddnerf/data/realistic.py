"""The pose and sensor settings applied to views and generated sequences (``config.PoseNoise``,
``config.Sensor``; the math is in ``pose_noise``).

# Shapes: N views, F frames per trajectory, H x W image.

Seeds: the perturbed cameras of a radiance scene draw from ``default_rng([pose_noise_seed])``;
a sequence's trajectory t draws its drift from ``default_rng([sensor_seed, 1, t])`` and its
frame offset from ``default_rng([sensor_seed, 2, t])``, and frame i its depth noise from
``default_rng([sensor_seed, 3, i])`` and its lost pixels from ``default_rng([sensor_seed, 4,
i])``, so one setting's draws never shift another's.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ddnerf.data.config import PoseNoise
from ddnerf.data.pose_noise import drift, frame_offset, lost_mask, noisy_depth, perturb_poses
from ddnerf.data.views import Views


def perturbed_training(train: Views, cfg: PoseNoise, scale: float | None = None) -> Views:
    """``train`` with every camera perturbed as ``cfg`` asks and its exact poses kept as
    ``true_poses``; ``train`` itself when both amplitudes are 0.

    Args:
        train: the training split, exact poses.
        cfg: a schema with ``PoseNoise``.
        scale: the distance (scene units) the shift is a fraction of; None: each camera's
            distance to the origin (the scene centre of object captures).
    """
    if not cfg.pose_noise_deg and not cfg.pose_noise_shift:
        return train
    exact = train.poses.astype(np.float64)
    dist = np.linalg.norm(exact[:, :3, 3], axis=1) if scale is None else float(scale)
    rng = np.random.default_rng([cfg.pose_noise_seed])
    given = perturb_poses(exact, cfg.pose_noise_deg, cfg.pose_noise_shift * dist, rng)
    return dataclasses.replace(train, poses=given.astype(np.float32), true_poses=train.poses)


def believed_poses(poses: np.ndarray, sensor: dict, frames: int) -> np.ndarray:
    """The poses a team of robots believes, float64 [T F, 4, 4], from the true ones (trajectory
    0's F frames, then 1's, ...): each trajectory drifted (``pose_noise.drift``), then put in a
    frame of its own (``pose_noise.frame_offset``), as the settings ``sensor``
    (``Sensor.sensor_settings``) ask; the true poses when they ask for neither."""
    out = np.array(poses, dtype=np.float64)
    moves = ("drift", "drift_bias", "drift_yaw", "frame_offset_m", "frame_offset_deg")
    if not any(sensor.get(k) for k in moves):
        return out
    seed = sensor["sensor_seed"]
    for t, first in enumerate(range(0, len(out), frames)):
        part = out[first : first + frames]
        rng = np.random.default_rng([seed, 1, t])
        part = drift(part, sensor["drift"], sensor["drift_yaw"], rng, sensor["drift_bias"])
        if t:
            rng = np.random.default_rng([seed, 2, t])
            part = frame_offset(part, sensor["frame_offset_m"], sensor["frame_offset_deg"], rng)
        out[first : first + frames] = part
    return out


def sensed_depth(depth: np.ndarray, sensor: dict, i: int) -> np.ndarray:
    """Frame i's z-depth [H, W] as the sensor ``sensor`` (``Sensor.sensor_settings``) returns
    it: with depth noise (``pose_noise.noisy_depth``) and lost pixels set to 0
    (``pose_noise.lost_mask``); ``depth`` itself when neither is on."""
    seed = sensor.get("sensor_seed", 0)
    if sensor.get("depth_noise_a") or sensor.get("depth_noise_b"):
        a, b, z0 = sensor["depth_noise_a"], sensor["depth_noise_b"], sensor["depth_noise_z0"]
        depth = noisy_depth(depth, a, b, z0, np.random.default_rng([seed, 3, i]))
    if sensor.get("lost_pixels"):
        rng = np.random.default_rng([seed, 4, i])
        depth = np.where(lost_mask(depth.shape, sensor["lost_pixels"], sensor["lost_blob_px"], rng),
                         0.0, depth)
    return depth
