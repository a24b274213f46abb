"""Poses from ROS messages: PoseStamped, Odometry, TransformStamped, and the tf tree.

# Shapes: N samples on a track.

Axes (ROS REP 103):
    An optical frame has x right, y down, z forward (OpenCV's camera); a body frame has x
    forward, y left, z up. ddnerf's Blender camera has x right, y up, z backwards, so
    ``c2w_blender = c2w_optical · diag(1, −1, −1, 1)`` and, for a body-frame pose,
    ``c2w_optical = c2w_body · R_bo`` with ``R_bo = [e_x_opt, e_y_opt, e_z_opt] =
    [[0, 0, 1], [−1, 0, 0], [0, −1, 0]]`` (columns: the optical axes in body coordinates).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ddnerf.data.ros.messages import stamp_ns

OPTICAL_TO_BLENDER = np.diag([1.0, -1.0, -1.0, 1.0])
BODY_TO_OPTICAL = np.array(
    [[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
"""``R_bo`` of the module doc as a 4x4: an optical frame's axes in its body frame."""


def rigid(translation: object, rotation: object) -> np.ndarray:
    """float64 [4, 4] from a Vector3/Point ``(x, y, z)`` and a quaternion ``(x, y, z, w)``
    (normalised first).

    Raises:
        ValueError: the quaternion is zero or not finite, or the translation is not finite.
    """
    q = np.array([rotation.x, rotation.y, rotation.z, rotation.w], dtype=np.float64)
    p = np.array([translation.x, translation.y, translation.z], dtype=np.float64)
    if not (np.isfinite(q).all() and np.isfinite(p).all() and np.linalg.norm(q) > 1e-12):
        raise ValueError(f"pose with translation {p.tolist()} and quaternion {q.tolist()}")
    out = np.eye(4)
    out[:3, :3] = Rotation.from_quat(q / np.linalg.norm(q)).as_matrix()
    out[:3, 3] = p
    return out


POSE_TYPES = (
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "nav_msgs/msg/Odometry",
    "geometry_msgs/msg/TransformStamped",
)


def pose_message(msg: object, msgtype: str) -> tuple[int, np.ndarray]:
    """(stamp ns, float64 [4, 4]) of a pose message of one of ``POSE_TYPES``."""
    if msgtype.endswith("TransformStamped"):
        return stamp_ns(msg.header), rigid(msg.transform.translation, msg.transform.rotation)
    pose = msg.pose if msgtype.endswith("PoseStamped") else msg.pose.pose
    return stamp_ns(msg.header), rigid(pose.position, pose.orientation)


class Track:
    """A rigid transform over time, sampled at sorted stamps.

    ``at(t)``: for ``t`` between samples ``t_0 ≤ t ≤ t_1`` with both within ``max_dt`` of t, the
    interpolation ``p = p_0 + s (p_1 − p_0)``, ``R = slerp(R_0, R_1, s)``, ``s = (t − t_0) /
    (t_1 − t_0)`` (exactly sample i when t = t_i); else the nearest sample when it is within
    ``max_dt``; else None.

    Args:
        stamps: int64 [N] nanoseconds (any order; equal stamps keep the last sample).
        matrices: float64 [N, 4, 4] rigid transforms.
    """

    def __init__(self, stamps: list[int], matrices: list[np.ndarray]) -> None:
        order = np.argsort(np.asarray(stamps, dtype=np.int64), kind="stable")
        t = np.asarray(stamps, dtype=np.int64)[order]
        keep = np.append(t[1:] != t[:-1], True) if len(t) else np.zeros(0, dtype=bool)
        self.stamps = t[keep]
        self.matrices = np.asarray(matrices, dtype=np.float64).reshape(-1, 4, 4)[order][keep]
        self.rotations = Rotation.from_matrix(self.matrices[:, :3, :3]) if len(t) else None

    def __len__(self) -> int:
        return len(self.stamps)

    def at(self, t: int, max_dt_ns: int) -> np.ndarray | None:
        """The transform at stamp ``t`` (class doc), or None."""
        i = int(np.searchsorted(self.stamps, t))
        if i < len(self.stamps) and self.stamps[i] == t:
            return self.matrices[i].copy()
        before = i - 1 if i > 0 and t - self.stamps[i - 1] <= max_dt_ns else None
        after = i if i < len(self.stamps) and self.stamps[i] - t <= max_dt_ns else None
        if before is None or after is None:
            j = before if after is None else after
            return None if j is None else self.matrices[j].copy()
        t0, t1 = int(self.stamps[before]), int(self.stamps[after])
        s = (t - t0) / (t1 - t0)
        out = np.eye(4)
        slerp = Slerp([0.0, 1.0], self.rotations[[before, after]])
        out[:3, :3] = slerp([s]).as_matrix()[0]
        p0, p1 = self.matrices[before, :3, 3], self.matrices[after, :3, 3]
        out[:3, 3] = p0 + s * (p1 - p0)
        return out


class TfTree:
    """The frames of ``/tf`` and ``/tf_static``: per child frame its parent and its transform
    ``T_parent_child`` (a ``Track`` for /tf, one matrix for /tf_static).

    ``lookup(a, b, t)`` is ``T_a_b = T_r_a⁻¹ T_r_b`` through the frames' common ancestor r, each
    ``T_r_x`` the product of the edges from r down to x, dynamic edges taken at t.
    """

    def __init__(self) -> None:
        self.static: dict[str, tuple[str, np.ndarray]] = {}
        self.samples: dict[str, tuple[str, list[int], list[np.ndarray]]] = {}
        self.tracks: dict[str, tuple[str, Track]] = {}

    def add(self, msg: object, static: bool) -> None:
        """Add every TransformStamped of a TFMessage."""
        for tf in msg.transforms:
            child, parent = tf.child_frame_id.lstrip("/"), tf.header.frame_id.lstrip("/")
            matrix = rigid(tf.transform.translation, tf.transform.rotation)
            if static:
                self.static[child] = (parent, matrix)
            else:
                entry = self.samples.setdefault(child, (parent, [], []))
                entry[1].append(stamp_ns(tf.header))
                entry[2].append(matrix)

    def frames(self) -> set[str]:
        """Every frame named as parent or child."""
        names = set(self.static) | set(self.samples)
        return names | {p for p, _ in self.static.values()} | {p for p, *_ in self.samples.values()}

    def _parent(self, frame: str) -> str | None:
        if frame in self.samples:
            return self.samples[frame][0]
        return self.static[frame][0] if frame in self.static else None

    def chain(self, frame: str) -> list[str]:
        """``frame``, its parent, ..., up to the root (a cycle stops at its first repeat)."""
        out = [frame]
        while (parent := self._parent(out[-1])) is not None and parent not in out:
            out.append(parent)
        return out

    def _edge(self, child: str, t: int, max_dt_ns: int) -> np.ndarray | None:
        if child in self.samples:
            if child not in self.tracks:
                parent, stamps, mats = self.samples[child]
                self.tracks[child] = (parent, Track(stamps, mats))
            return self.tracks[child][1].at(t, max_dt_ns)
        return self.static[child][1]

    def _from_ancestor(self, chain: list[str], t: int, max_dt_ns: int) -> np.ndarray | None:
        """``T_r_x`` for ``chain = [x, ..., child of r]``."""
        out = np.eye(4)
        for child in chain:
            edge = self._edge(child, t, max_dt_ns)
            if edge is None:
                return None
            out = edge @ out
        return out

    def connected(self, a: str, b: str) -> bool:
        """Whether frames a and b share an ancestor."""
        return bool(set(self.chain(a)) & set(self.chain(b)))

    def lookup(self, a: str, b: str, t: int, max_dt_ns: int) -> np.ndarray | None:
        """``T_a_b`` at stamp t (class doc); None when a dynamic edge has no sample near t or the
        frames are not connected."""
        ca, cb = self.chain(a), self.chain(b)
        common = next((f for f in ca if f in cb), None)
        if common is None:
            return None
        ta = self._from_ancestor(ca[: ca.index(common)], t, max_dt_ns)
        tb = self._from_ancestor(cb[: cb.index(common)], t, max_dt_ns)
        return None if ta is None or tb is None else np.linalg.solve(ta, tb)
