"""A set of posed images: the in-memory form every dataset reader returns.

# Shapes: N views, H image height, W image width.

Camera convention (Blender / OpenGL): ``poses[n]`` is a camera-to-world matrix whose
columns are the camera's x (right), y (up) and z (backwards) axes and its centre in
world coordinates; the camera looks down its own -z axis.

Intrinsics: pixel (u, v) has its centre at (u + ½, v + ½); a camera has focal lengths
(f_x, f_y) and principal point (c_x, c_y) in pixels. Most scenes have one focal length and
the principal point at the image centre; ``intrinsics`` holds the general case per view.

NDC (``ndc=True``, forward-facing LLFF scenes): rays are mapped into normalised device
coordinates of the camera frustum before sampling (``rays.ndc_rays``), so ``near``/``far``
are 0 and 1 and mean "the near plane" and "infinity".

Depth convention: ``depths[n, v, u]`` is the z-depth of the first surface seen
through pixel (u, v), i.e. the distance from the camera centre to the hit point
measured along the camera's -z (viewing) axis, not along the ray, in scene units.
A ray ``o + t d`` with ``d = R [x, y, -1]`` (see ``rays.camera_rays``) therefore hits
the surface at ``t = depth``. Pixels whose ray hits nothing have depth 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ddnerf.data.frames import EncodedFrames


class DatasetError(ValueError):
    """Bad dataset on disk; the message names the file and the problem, on one line.

    The message is shown to the user as one ``ddnerf: error:`` line, so line breaks and other
    unprintable characters (from file names or JSON strings quoted in it) are escaped.
    """

    def __init__(self, message: str) -> None:
        super().__init__("".join(c if c.isprintable() else ascii(c)[1:-1] for c in message))


@dataclass
class Views:
    """Posed images of one split of a scene.

    Attributes:
        images: float32 [N, H, W, 3] in [0, 1]; RGBA sources are composited on white
            when the reader was asked for a white background, on black otherwise. Either an
            array or a frame store (``frames.EncodedFrames``: uint8 decoded where read).
        poses: float32 [N, 4, 4] camera-to-world, Blender convention (see module doc).
        focal: focal length in pixels at this resolution (square pixels); f_x of view 0
            when ``intrinsics`` is given.
        height: image height H in pixels.
        width: image width W in pixels.
        near: near bound of the sampling interval along rays, in scene units.
        far: far bound of the sampling interval along rays, in scene units.
        names: one name per view, e.g. ``"r_0"`` (the file stem).
        depths: optional float32 [N, H, W] z-depth (see module doc), 0 = background; an array
            or a frame store (uint16 decoded where read).
        file_bytes: optional int64 [N], the size on disk of the files each view was read from
            (image plus depth map): what sending the raw data as files would cost.
        intrinsics: optional float32 [N, 4] (f_x, f_y, c_x, c_y) in pixels per view; None means
            (focal, focal, W/2, H/2) for every view.
        ndc: sample along rays in normalised device coordinates (see module doc).
        source: optional int64 [N], the recording each view comes from (e.g. robot b's bag);
            with several recordings, agent b holds exactly the views of recording b
            (``partition.agent_parts``).
        stamps: optional float64 [N], seconds of each view since its recording began (bags):
            online mapping can replay frames at the pace they were recorded (``train.round_s``).
        true_poses: optional float32 [N, 4, 4], the exact camera-to-world poses when ``poses``
            are what a robot believes or a perturbed guess (``config.PoseNoise``,
            ``config.Sensor``); None when the given poses are the true ones.
    """

    images: np.ndarray
    poses: np.ndarray
    focal: float
    height: int
    width: int
    near: float
    far: float
    names: list[str]
    depths: np.ndarray | None = None
    file_bytes: np.ndarray | None = None
    intrinsics: np.ndarray | None = None
    ndc: bool = False
    source: np.ndarray | None = None
    stamps: np.ndarray | None = None
    true_poses: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.names)
        if self.images.shape != (n, self.height, self.width, 3):
            raise ValueError(
                f"images has shape {self.images.shape}, expected {(n, self.height, self.width, 3)}"
            )
        if self.poses.shape != (n, 4, 4):
            raise ValueError(f"poses has shape {self.poses.shape}, expected {(n, 4, 4)}")
        if self.true_poses is not None and self.true_poses.shape != (n, 4, 4):
            raise ValueError(f"true_poses has shape {self.true_poses.shape}, expected {(n, 4, 4)}")
        if self.depths is not None and self.depths.shape != (n, self.height, self.width):
            raise ValueError(
                f"depths has shape {self.depths.shape}, expected {(n, self.height, self.width)}"
            )

        if self.intrinsics is not None:
            if self.intrinsics.shape != (n, 4):
                raise ValueError(f"intrinsics has shape {self.intrinsics.shape}, expected {(n, 4)}")
            k = self.intrinsics
            if not np.isfinite(k).all() or (k[:, :2] <= 0).any():
                raise ValueError("intrinsics must be finite with positive focal lengths")

    def __len__(self) -> int:
        return len(self.names)

    @property
    def centers(self) -> np.ndarray:
        """Camera centres in world coordinates, float32 [N, 3]."""
        return self.poses[:, :3, 3]

    def camera(self, n: int) -> tuple[float, float, float, float]:
        """(f_x, f_y, c_x, c_y) of view n, in pixels."""
        if self.intrinsics is None:
            return (self.focal, self.focal, 0.5 * self.width, 0.5 * self.height)
        fx, fy, cx, cy = (float(x) for x in self.intrinsics[n])
        return fx, fy, cx, cy

    def subset(self, idx: Sequence[int] | np.ndarray) -> Views:
        """The views at the given indices, in that order (arrays are copied)."""
        idx = np.asarray(idx, dtype=np.int64).reshape(-1)
        return Views(
            images=_take(self.images, idx),
            poses=self.poses[idx],
            focal=self.focal,
            height=self.height,
            width=self.width,
            near=self.near,
            far=self.far,
            names=[self.names[i] for i in idx],
            depths=None if self.depths is None else _take(self.depths, idx),
            file_bytes=None if self.file_bytes is None else self.file_bytes[idx],
            intrinsics=None if self.intrinsics is None else self.intrinsics[idx],
            ndc=self.ndc,
            source=None if self.source is None else self.source[idx],
            stamps=None if self.stamps is None else self.stamps[idx],
            true_poses=None if self.true_poses is None else self.true_poses[idx],
        )


def _take(frames: np.ndarray | EncodedFrames, idx: np.ndarray) -> np.ndarray | EncodedFrames:
    """Frames ``idx`` of an array (a copy) or of a frame store (still encoded)."""
    return frames.take(idx) if isinstance(frames, EncodedFrames) else frames[idx]
