"""RGB-D frames as they arrive along a robot's trajectory, and ray batches drawn from them.

# Shapes: N frames, B batch size, M measured pixels of all frames.

Offline (``train.mode=offline``) an agent holds all of its frames from the start. Online
(``train.mode=online``) its frames arrive in trajectory order, F = ``train.frames_per_round``
per communication round: in round k it holds the first min(n, F (k + 1)) frames of each of its
segments (one segment per trajectory it owns: an agent owns one, the centralised server all of
them, each arriving at the robots' pace). Every ``train.keyframe_every``-th frame it has received
is a keyframe; each batch draws ``train.current_fraction`` of its rays from the F newest frames
of each segment and the rest from the keyframes (Co-SLAM's mapping: the current window plus a
keyframe buffer, so old parts of the map keep being refreshed).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from ddnerf.data.frames import EncodedFrames
from ddnerf.data.rays import view_rays
from ddnerf.data.views import Views


class RGBDBatch(NamedTuple):
    """Training rays with a depth measurement: origins, dirs, rgb [B, 3], depth [B] (> 0), and
    the frame each ray is of, int64 [B] (its index in the batcher's views)."""

    origins: Tensor
    dirs: Tensor
    rgb: Tensor
    depth: Tensor
    frame: Tensor | None = None


class FrameStream:
    """Which frames an agent holds in each round, online or offline.

    Args:
        segments: [start, end) frame ranges of the agent's views, one per trajectory it owns,
            each in arrival order.
        online: frames arrive over the rounds; else every frame is there from round 0.
        per_round: F, frames of each segment that arrive per round.
        keyframe_every: every such frame received (0, K, 2K, ... within a segment) is a keyframe.
    """

    def __init__(
        self, segments: list[tuple[int, int]], online: bool, per_round: int, keyframe_every: int
    ) -> None:
        self.segments = [(int(a), int(b)) for a, b in segments]
        self.online, self.per_round, self.keyframe_every = online, per_round, keyframe_every
        self.start_round(0)

    def start_round(self, k: int) -> None:
        """Makes round k's frames ``current`` (the training loop calls this every round)."""
        self.round = k
        self.current = self.frames(k)

    def rounds_to_receive(self) -> int:
        """Rounds until the last frame has arrived (1 offline)."""
        if not self.online:
            return 1
        longest = max(b - a for a, b in self.segments)
        return -(-longest // self.per_round)

    def _held(self, a: int, b: int, k: int) -> int:
        """Frames of segment [a, b) that have arrived by round k."""
        return b - a if not self.online else min(b - a, self.per_round * (k + 1))

    def received(self, k: int) -> int:
        """Frames held in round k, over all segments."""
        return sum(self._held(a, b, k) for a, b in self.segments)

    def ends(self, k: int) -> list[int]:
        """Per segment, the end of the frames held in round k (its frames [a, end) arrived)."""
        return [a + self._held(a, b, k) for a, b in self.segments]

    def frames(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(current frames, keyframes) held in round k, as frame indices: the F newest of each
        segment, and every K-th (a segment's first frame arrives in round 0, so neither is ever
        empty).

        Offline, every frame is both: batches are uniform over all measured pixels.
        """
        if not self.online:
            every = np.concatenate([np.arange(a, b) for a, b in self.segments])
            return every, every
        current, keys = [], []
        for (a, _), end in zip(self.segments, self.ends(k)):
            current.append(np.arange(max(a, end - self.per_round), end))
            keys.append(np.arange(a, end, self.keyframe_every))
        return np.concatenate(current), np.concatenate(keys)


class PixelRays:
    """Every measured pixel's ray, colour and depth, precomputed as float32 (36 bytes each)."""

    def __init__(self, views: Views) -> None:
        origins, dirs, rgb, depth, counts = [], [], [], [], []
        for n in range(len(views)):
            rays = view_rays(views, n)
            valid = torch.from_numpy(views.depths[n] > 0)
            origins.append(rays.origins[valid])
            dirs.append(rays.dirs[valid])
            rgb.append(torch.from_numpy(views.images[n])[valid])
            depth.append(torch.from_numpy(views.depths[n])[valid])
            counts.append(int(valid.sum()))
        self.origins, self.dirs = torch.cat(origins), torch.cat(dirs)
        self.rgb, self.depth = torch.cat(rgb).float(), torch.cat(depth).float()
        self.counts = torch.tensor(counts, dtype=torch.int64)

    def take(self, idx: Tensor, frame: Tensor, within: Tensor) -> RGBDBatch:
        """The rays with flat indices ``idx`` (measured pixels of all frames in order)."""
        o, d = self.origins[idx], self.dirs[idx]
        return RGBDBatch(o, d, self.rgb[idx], self.depth[idx], frame)


class StoredRays:
    """Rays made per batch from a frame store (``frames.EncodedFrames`` colour and depth): only
    ``ends``, the running count of measured pixels over the rows of all frames in order (int64
    [N H]), is kept.

    Measured pixel i (of all frames, row-major, as ``PixelRays`` orders them) lies in the first
    row ρ = n H + r with ``ends[ρ] > i``, at the column where that row's running count of
    measured pixels first exceeds k = i − ``ends[ρ − 1]`` (column k when the whole row is
    measured: then the row is not even read); its ray is ``camera_rays``'
    ``d = R [(u + ½ − c_x)/f_x, −(v + ½ − c_y)/f_y, −1]``, ``o = t``.
    """

    def __init__(self, views: Views) -> None:
        self.images, self.depths = views.images, views.depths
        per_row = np.empty((len(views), views.height), dtype=np.int64)
        for n in range(len(views)):
            per_row[n] = (self.depths.encoded(n) > 0).sum(axis=1)
        self.counts = torch.from_numpy(per_row.sum(axis=1))
        self.ends = torch.from_numpy(np.cumsum(per_row.reshape(-1)))
        self.poses = torch.from_numpy(np.ascontiguousarray(views.poses, dtype=np.float32))
        k = [views.camera(n) for n in range(len(views))]
        self.k = torch.tensor(k, dtype=torch.float32).reshape(-1, 4)

    def take(self, idx: Tensor, frame: Tensor, within: Tensor) -> RGBDBatch:
        """The rays of measured pixels ``idx`` (``frame`` and ``within`` it are implied)."""
        flat = torch.searchsorted(self.ends, idx, right=True)
        before = torch.where(flat > 0, self.ends[(flat - 1).clamp(min=0)], 0)
        height, width = self.depths.shape[1:]
        f, r = (flat // height).numpy(), (flat % height).numpy()
        k = (idx - before).numpy()
        c = k.copy()  # a fully measured row: the k-th pixel is in column k
        partial = np.flatnonzero((self.ends[flat] - before).numpy() < width)
        if len(partial):
            running = np.cumsum(self.depths.encoded(f[partial], r[partial]) > 0, axis=1)
            c[partial] = np.argmax(running > k[partial, None], axis=1)
        depth = torch.from_numpy(self.depths.decode(self.depths.encoded(f, r, c)))
        rgb = torch.from_numpy(self.images.decode(self.images.encoded(f, r, c)))
        frame = torch.from_numpy(f)
        fx, fy, cx, cy = self.k[frame].unbind(1)
        u = (torch.from_numpy(c).to(torch.float32) + 0.5 - cx) / fx
        v = (torch.from_numpy(r).to(torch.float32) + 0.5 - cy) / fy
        d_cam = torch.stack([u, -v, -torch.ones_like(u)], dim=-1)
        pose = self.poses[frame]
        dirs = (d_cam[:, None, :] @ pose[:, :3, :3].transpose(1, 2))[:, 0]
        return RGBDBatch(pose[:, :3, 3].contiguous(), dirs, rgb, depth, frame)


class RGBDBatcher:
    """Random batches of measured rays (depth > 0) from a chosen set of frames.

    A batch picks frames uniformly from the set, then a measured pixel uniformly within each
    picked frame, so every frame counts the same whatever its number of valid pixels;
    ``uniform`` draws uniformly over all measured pixels instead. Views whose images and depths
    are a frame store (``frames.EncodedFrames``) make each batch's rays from it
    (``StoredRays``); others have every ray precomputed (``PixelRays``). Both give the same
    pixels for the same generator state.
    """

    def __init__(self, views: Views, batch_size: int, generator: torch.Generator) -> None:
        if views.depths is None:
            raise ValueError("model=sdf needs depth images: this dataset has none")
        stored = isinstance(views.depths, EncodedFrames) and isinstance(views.images, EncodedFrames)
        self.source = StoredRays(views) if stored else PixelRays(views)
        self.counts = self.source.counts
        self.offsets = torch.cumsum(self.counts, 0) - self.counts
        self.batch_size, self.generator = int(batch_size), generator

    def _take(self, idx: Tensor) -> RGBDBatch:
        frame = torch.searchsorted(torch.cumsum(self.counts, 0), idx, right=True)
        return self.source.take(idx, frame, idx - self.offsets[frame])

    def uniform(self) -> RGBDBatch:
        """B rays uniform over every measured pixel."""
        idx = torch.randint(int(self.counts.sum()), (self.batch_size,), generator=self.generator)
        return self._take(idx)

    def from_frames(self, frames: np.ndarray, count: int) -> Tensor:
        """``count`` ray indices: a frame uniformly from ``frames``, then a pixel within it."""
        frames = torch.as_tensor(frames, dtype=torch.int64)
        frames = frames[self.counts[frames] > 0]
        if not len(frames):
            raise ValueError("none of the frames to sample from has a measured pixel")
        pick = frames[torch.randint(len(frames), (count,), generator=self.generator)]
        within = (torch.rand(count, generator=self.generator) * self.counts[pick]).long()
        return self.offsets[pick] + torch.minimum(within, self.counts[pick] - 1)

    def per_frame(self, frames: np.ndarray, count: int) -> RGBDBatch:
        """``count`` measured pixels of each of ``frames`` (each with one at least), drawn
        uniformly within the frame: the rays a pose solver fits one frame at a time."""
        return self._take(torch.cat([self.from_frames(np.array([f]), count) for f in frames]))

    def next(
        self, current: np.ndarray, keyframes: np.ndarray, current_fraction: float
    ) -> RGBDBatch:
        """B rays: ``round(B · current_fraction)`` from ``current``, the rest from ``keyframes``."""
        n_current = round(self.batch_size * current_fraction)
        parts = [self.from_frames(current, n_current)] if n_current else []
        if self.batch_size - n_current:
            parts.append(self.from_frames(keyframes, self.batch_size - n_current))
        return self._take(torch.cat(parts))
