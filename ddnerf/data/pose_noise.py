"""Realistic errors for exact generated or read data: the pure functions behind the
``dataset.pose_noise_*`` and sensor settings (``config.PoseNoise``, ``config.Sensor``).

# Shapes: N poses, H x W image.

Poses are camera-to-world [N, 4, 4] (Blender convention, ``views``), float64 in and out; every
random draw comes from the ``np.random.Generator`` passed in, so a seed fixes the result and the
global random state is never touched. Every function is the identity when its amplitudes are 0.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

UP = np.array([0.0, 0.0, 1.0])
"""The vertical of the generated scenes (room, apartment: z up), the axis of yaw."""


def random_units(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` directions uniform on the unit sphere, float64 [n, 3]: normalised standard normal
    draws (3 per direction, in order)."""
    v = rng.standard_normal((n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation [3, 3] by ``angle`` radians about the unit ``axis`` (Rodrigues):
    ``R = I + sin θ K + (1 − cos θ) K²`` with ``K = [axis]×``."""
    x, y, z = axis
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def rotation_angle(r: np.ndarray) -> np.ndarray:
    """Angle in radians of rotation(s) [..., 3, 3]: ``θ = atan2(|v|, tr R − 1)`` with
    ``v = (R₃₂ − R₂₃, R₁₃ − R₃₁, R₂₁ − R₁₂) = 2 sin θ · axis`` and ``tr R − 1 = 2 cos θ``.
    Unlike ``arccos((tr R − 1) / 2)`` it stays accurate near 0: float32 poses (orthonormal to
    ~1e-7) read as ~1e-7 rad off, not ~3e-4."""
    v = np.stack(
        [r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1
    )
    return np.arctan2(np.linalg.norm(v, axis=-1), np.trace(r, axis1=-2, axis2=-1) - 1.0)


def rigid(r: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The 4x4 transform ``[R t; 0 1]``."""
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = r, t
    return out


def perturb_poses(
    poses: np.ndarray, degrees: float, shift: np.ndarray | float, rng: np.random.Generator
) -> np.ndarray:
    """BARF-style se(3) noise: each camera turned by exactly ``degrees`` about a uniformly random
    axis through its centre and moved by exactly ``shift[n]`` (scene units) in a uniformly
    random direction.

    ``R'_n = Rot(a_n, θ) R_n``, ``c'_n = c_n + s_n u_n``; the axes ``a`` [N, 3] are drawn first,
    then the directions ``u`` [N, 3]. So ``angle(R'_n R_nᵀ) = θ`` and ``|c'_n − c_n| = s_n``.
    """
    poses = np.asarray(poses, dtype=np.float64)
    n = len(poses)
    shift = np.broadcast_to(np.asarray(shift, dtype=np.float64), (n,))
    axes, dirs = random_units(rng, n), random_units(rng, n)
    theta = math.radians(degrees)
    out = poses.copy()
    for i in range(n):
        out[i, :3, :3] = axis_angle(axes[i], theta) @ poses[i, :3, :3]
        out[i, :3, 3] = poses[i, :3, 3] + shift[i] * dirs[i]
    return out


def drift(
    poses: np.ndarray,
    rate: float,
    yaw_deg_per_m: float,
    rng: np.random.Generator,
    bias: float = 0.0,
) -> np.ndarray:
    """One trajectory as an odometry integrates it: the true poses T [N, 4, 4] in, the believed
    poses G out, with ``G_0 = T_0`` and ``G_i = G_{i−1} Δ_i E_i``.

    ``Δ_i = T_{i−1}⁻¹ T_i`` is the true relative motion and ``d_i = |c_i − c_{i−1}|`` the
    distance it travels. The error ``E_i``, in camera i's frame, is a translation
    ``d_i (rate u_i + bias b)`` and a yaw ``σ_i ω d_i`` about the vertical (``UP`` seen from
    camera i), ω = ``yaw_deg_per_m`` in radians:

    - ``u_i`` is a fresh uniform direction each step and ``σ_i = ±1`` a fresh sign: random
      walks, so over N steps of length L/N the end is off by ``rate L / √N`` in RMS (and never
      more than ``rate L``);
    - ``b`` is one uniform direction for the whole trajectory, fixed in the camera frame: a bias,
      so on a straight path of length L without turning the end is off by exactly ``bias L``.

    Draws, in order: b (3), every u_i (3 each), every σ_i (1 each); none when every rate is 0
    (the identity).
    """
    true = np.asarray(poses, dtype=np.float64)
    if not rate and not yaw_deg_per_m and not bias:
        return true.copy()
    b = random_units(rng, 1)[0]
    u = random_units(rng, max(len(true) - 1, 0))
    sign = np.where(rng.uniform(size=len(u)) < 0.5, 1.0, -1.0)
    omega = math.radians(yaw_deg_per_m)
    out = true.copy()
    for i in range(1, len(true)):
        step = np.linalg.inv(true[i - 1]) @ true[i]
        d = float(np.linalg.norm(true[i, :3, 3] - true[i - 1, :3, 3]))
        up = true[i, :3, :3].T @ UP
        err = rigid(axis_angle(up, sign[i - 1] * omega * d), d * (rate * u[i - 1] + bias * b))
        out[i] = out[i - 1] @ step @ err
    return out


def frame_offset(
    poses: np.ndarray, meters: float, degrees: float, rng: np.random.Generator
) -> np.ndarray:
    """One trajectory [N, 4, 4] in a frame that is off by one rigid transform: rotated by
    exactly ``degrees`` about a uniformly random axis through its first camera's centre c_0, then
    moved by exactly ``meters`` in a uniformly random direction (the axis is drawn first).

    ``G_i = O T_i`` with ``O = [R, c_0 + m u − R c_0]``: the first centre moves by m, every
    camera turns by the angle, the trajectory's shape is kept.
    """
    poses = np.asarray(poses, dtype=np.float64)
    axis, direction = random_units(rng, 2)
    r = axis_angle(axis, math.radians(degrees))
    c0 = poses[0, :3, 3]
    return rigid(r, c0 + meters * direction - r @ c0) @ poses


def depth_sigma(z: np.ndarray, a: float, b: float, z0: float) -> np.ndarray:
    """Structured-light depth noise, standard deviation ``σ(z) = a + b (z − z0)²`` (z, a, σ in
    metres, b in metres per square metre; the issue's Kinect-class sensor: a = 1.2 mm,
    b = 1.9 mm/m², z0 = 0.4 m)."""
    return a + b * (z - z0) ** 2


def noisy_depth(
    depth: np.ndarray, a: float, b: float, z0: float, rng: np.random.Generator
) -> np.ndarray:
    """``z + σ(z) ε`` with ε standard normal (one draw per pixel, all pixels in order), on pixels
    with depth; 0 stays 0 (no return) and a noisy depth below 0 is clipped to 0."""
    eps = rng.standard_normal(depth.shape)
    out = np.where(depth > 0, depth + depth_sigma(depth, a, b, z0) * eps, 0.0)
    return np.maximum(out, 0.0)


def lost_mask(
    shape: tuple[int, int], fraction: float, blob_px: float, rng: np.random.Generator
) -> np.ndarray:
    """Pixels a sensor loses, in blobs: bool [H, W] with exactly ``round(fraction H W)`` True.

    White noise (one standard normal per pixel) blurred by a Gaussian of standard deviation
    ``blob_px`` pixels; the pixels of its largest values are lost, so they clump into blobs of
    about that radius.
    """
    h, w = shape
    count = int(round(fraction * h * w))
    field = rng.standard_normal((h, w))
    if blob_px > 0:
        field = cv2.GaussianBlur(field, (0, 0), sigmaX=blob_px, borderType=cv2.BORDER_REFLECT)
    mask = np.zeros(h * w, dtype=bool)
    if count:
        mask[np.argsort(-field.reshape(-1), kind="stable")[:count]] = True
    return mask.reshape(h, w)
