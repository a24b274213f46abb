"""A frame store: colour uint8 and depth uint16 kept as read, decoded to float32 where used.

# Shapes: N frames, H x W pixels; colour frames [H, W, 3], depth frames [H, W].

Replica's frames are 1200 x 680. As float32 colour and depth they cost 16 bytes a pixel (2000
frames: 26 GB); kept as read, 5 bytes (8.2 GB), in memory or in a file that is mapped read-only
and unlinked at once (so nothing is left on disk, whatever happens to the process). The pages
of a mapped file that a process has touched count towards its resident set until it lets them
go (``EncodedFrames.release``); the kernel keeps them cached either way.

``EncodedFrames`` stands where ``Views.images`` / ``Views.depths`` hold a float32 array: the
value is ``raw / scale`` (colour: float32 division by 255, exactly what ``read_rgba`` returns;
depth: float64 division then float32, as ``read_depth``); indexing decodes only what it selects.
"""

from __future__ import annotations

import mmap
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
from numpy.lib.mixins import NDArrayOperatorsMixin


class EncodedFrames(NDArrayOperatorsMixin):
    """Array-like float32 [N, H, W(, 3)] over encoded frames ``raw[index]``.

    ``frames[i]``, ``frames[i, v, u]``, ``frames[idx]`` decode just those frames (ndarray);
    ``np.asarray(frames)``, arithmetic and comparisons decode them all; ``take`` selects frames
    without decoding. Other ndarray attributes (``.max()``, ``.mean()``...) decode everything
    first: fine for a test split, not for a long sequence.

    Args:
        raw: uint8 or uint16 [M, H, W(, 3)], in memory or mapped (read-only).
        scale: decoded value = raw / scale.
        index: int64 [N] frames of ``raw`` this array shows, in order (None: all).
        wide: divide in float64, then round to float32 (else divide in float32).
        mapping: the ``mmap`` that ``raw`` lies in, if any (for ``release``).
    """

    def __init__(
        self,
        raw: np.ndarray,
        scale: float,
        index: np.ndarray | None = None,
        wide: bool = False,
        mapping: mmap.mmap | None = None,
    ) -> None:
        self.raw, self.scale, self.wide, self.mapping = raw, float(scale), wide, mapping
        self.index = np.arange(len(raw)) if index is None else np.asarray(index, dtype=np.int64)

    @property
    def shape(self) -> tuple[int, ...]:
        return (len(self.index),) + tuple(self.raw.shape[1:])

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(np.float32)

    @property
    def ndim(self) -> int:
        return self.raw.ndim

    @property
    def nbytes_encoded(self) -> int:
        """Bytes of the encoded frames this array shows."""
        return len(self.index) * int(np.prod(self.raw.shape[1:])) * self.raw.itemsize

    def __len__(self) -> int:
        return len(self.index)

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    def decode(self, raw: np.ndarray) -> np.ndarray:
        """float32 values of encoded pixels: ``raw / scale``."""
        if self.wide:
            return (raw.astype(np.float64) / self.scale).astype(np.float32)
        return raw.astype(np.float32) / np.float32(self.scale)

    def encoded(self, frames, rows=None, cols=None) -> np.ndarray:
        """The raw values at ``raw[index[frames], rows, cols]`` (None: every row / column)."""
        key = (self.index[frames],)
        if rows is not None:
            key += (rows,) if cols is None else (rows, cols)
        return self.raw[key]

    def __getitem__(self, key) -> np.ndarray:
        head, rest = (key[0], key[1:]) if isinstance(key, tuple) else (key, ())
        out = self.decode(self.raw[self.index[head]])
        if not rest:
            return out
        one_frame = out.ndim < self.raw.ndim  # an integer picked one frame
        return out[rest] if one_frame else out[(slice(None),) + rest]

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        out = self.decode(self.raw[self.index])
        return out if dtype is None else out.astype(dtype)

    def __array_ufunc__(self, ufunc, method, *inputs, **kwargs):
        args = [np.asarray(x) if isinstance(x, EncodedFrames) else x for x in inputs]
        return getattr(ufunc, method)(*args, **kwargs)

    def __getattr__(self, name: str):
        if name.startswith("_") or name in ("raw", "index", "scale", "wide", "mapping"):
            raise AttributeError(name)
        return getattr(np.asarray(self), name)

    def take(self, idx) -> EncodedFrames:
        """The frames ``idx`` (in that order), still encoded, sharing ``raw``."""
        idx = np.asarray(idx, dtype=np.int64).reshape(-1)
        return EncodedFrames(self.raw, self.scale, self.index[idx], self.wide, self.mapping)

    def release(self) -> None:
        """Let the pages of a mapped file go from this process's resident set (they are read
        back from the page cache or the disk when touched again); nothing in memory."""
        if self.mapping is not None:
            self.mapping.madvise(mmap.MADV_DONTNEED)


class FrameBuffer:
    """Collects up to ``count`` encoded frames of one shape, in memory or in a file under
    ``folder`` (written with plain writes, so the pages never count as this process's).

    Use as a context manager: on an error the file is removed. ``finish(n)`` returns the
    first n frames as ``EncodedFrames``.
    """

    def __init__(
        self, count: int, frame_shape: tuple, dtype, folder: str | Path | None = None
    ) -> None:
        self.shape, self.dtype = (int(count),) + tuple(frame_shape), np.dtype(dtype)
        self.frame_bytes = int(np.prod(frame_shape)) * self.dtype.itemsize
        self.folder = None if folder is None else Path(folder)
        self.memory = None
        self.tmp = None
        if self.folder is None:
            self.memory = np.empty(self.shape, self.dtype)
        else:
            self.folder.mkdir(parents=True, exist_ok=True)
            self.tmp = Path(tempfile.mkdtemp(prefix="frames-", dir=self.folder))
            self.path = self.tmp / "frames.raw"
            self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)

    def put(self, i: int, frame: np.ndarray) -> None:
        """Store frame i (any order)."""
        frame = np.ascontiguousarray(frame, dtype=self.dtype)
        if frame.shape != self.shape[1:]:
            raise ValueError(f"frame has shape {frame.shape}, expected {self.shape[1:]}")
        if self.memory is not None:
            self.memory[i] = frame
        else:
            os.pwrite(self.fd, frame.tobytes(), i * self.frame_bytes)

    def finish(self, n: int, scale: float, wide: bool) -> EncodedFrames:
        """The first ``n`` frames, decoded as ``raw / scale`` (``EncodedFrames``)."""
        if self.memory is not None:
            return EncodedFrames(self.memory[:n], scale, wide=wide)
        shape = (int(n),) + self.shape[1:]
        size = max(n * self.frame_bytes, 1)
        os.ftruncate(self.fd, size)
        mapping = mmap.mmap(self.fd, size, access=mmap.ACCESS_READ)
        raw = np.frombuffer(mapping, self.dtype, count=int(np.prod(shape))).reshape(shape)
        self.close()
        return EncodedFrames(raw, scale, wide=wide, mapping=mapping)

    def close(self) -> None:
        """Remove the file (a mapping of it stays valid) and its folder."""
        if self.tmp is not None:
            os.close(self.fd)
            shutil.rmtree(self.tmp, ignore_errors=True)
            self.tmp = None

    def __enter__(self) -> FrameBuffer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
