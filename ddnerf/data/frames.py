"""A frame store: colour uint8 and depth uint16 kept as read, decoded to float32 where used.

# Shapes: N frames, H x W pixels; colour frames [H, W, 3], depth frames [H, W].

Replica's frames are 1200 x 680. As float32 colour and depth they cost 16 bytes a pixel (2000
frames: 26 GB); kept as read, 5 bytes (8.2 GB), in memory or in a file that is unlinked as soon
as it is written (nothing is left on disk, whatever happens to the process) and read back with
``os.pread``, just the pixels or rows asked for. The file is not memory-mapped on purpose: a page
fault on a mapped file maps up to 64 KB around it into the process, so random pixel reads would
soon make the whole file resident; read with ``pread``, it stays in the kernel's page cache,
which does not count towards the process's resident set.

``EncodedFrames`` stands where ``Views.images`` / ``Views.depths`` hold a float32 array: the
value is ``raw / scale`` (colour: float32 division by 255, exactly what ``read_rgba`` returns;
depth: float64 division then float32, as ``read_depth``); indexing decodes only what it selects.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import weakref
from pathlib import Path

import numpy as np
from numpy.lib.mixins import NDArrayOperatorsMixin


class FileFrames:
    """Frames [M, ...] of one dtype in an (unlinked) file, read with ``os.pread``; the file
    descriptor is closed when this object goes."""

    def __init__(self, fd: int, shape: tuple, dtype) -> None:
        self.fd, self.shape, self.dtype = fd, tuple(shape), np.dtype(dtype)
        self.row_bytes = int(np.prod(self.shape[2:], dtype=np.int64)) * self.dtype.itemsize
        self.pixel_bytes = self.row_bytes // self.shape[2]
        self.frame_bytes = self.row_bytes * self.shape[1]
        self._close = weakref.finalize(self, os.close, fd)

    def __len__(self) -> int:
        return self.shape[0]

    def _read(self, offsets: np.ndarray, size: int, shape: tuple) -> np.ndarray:
        data = b"".join(os.pread(self.fd, size, int(o)) for o in offsets.reshape(-1))
        return np.frombuffer(data, self.dtype).reshape(shape)

    def __getitem__(self, key) -> np.ndarray:
        """``frames[n]``, ``frames[idx]``, ``frames[idx, rows]``, ``frames[idx, rows, cols]``
        (integer arrays of one length) as numpy would index an array of ``shape``."""
        key = key if isinstance(key, tuple) else (key,)
        frames = np.asarray(key[0], dtype=np.int64)
        base = frames * self.frame_bytes
        if len(key) == 1:
            return self._read(base, self.frame_bytes, frames.shape + self.shape[1:])
        rows = np.asarray(key[1], dtype=np.int64)
        base = base + rows * self.row_bytes
        if len(key) == 2:
            return self._read(base, self.row_bytes, base.shape + self.shape[2:])
        base = base + np.asarray(key[2], dtype=np.int64) * self.pixel_bytes
        return self._read(base, self.pixel_bytes, base.shape + self.shape[3:])


class EncodedFrames(NDArrayOperatorsMixin):
    """Array-like float32 [N, H, W(, 3)] over encoded frames ``raw[index]``.

    ``frames[i]``, ``frames[i, v, u]``, ``frames[idx]`` decode just those frames (ndarray);
    ``np.asarray(frames)``, arithmetic and comparisons decode them all; ``take`` selects frames
    without decoding. Other ndarray attributes (``.max()``, ``.mean()``...) decode everything
    first: fine for a test split, not for a long sequence.

    Args:
        raw: uint8 or uint16 [M, H, W(, 3)]: an array, or ``FileFrames``.
        scale: decoded value = raw / scale.
        index: int64 [N] frames of ``raw`` this array shows, in order (None: all).
        wide: divide in float64, then round to float32 (else divide in float32).
    """

    def __init__(
        self, raw: np.ndarray | FileFrames, scale: float, index=None, wide: bool = False
    ) -> None:
        self.raw, self.scale, self.wide = raw, float(scale), wide
        self.index = np.arange(len(raw)) if index is None else np.asarray(index, dtype=np.int64)

    @property
    def shape(self) -> tuple[int, ...]:
        return (len(self.index),) + tuple(self.raw.shape[1:])

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(np.float32)

    @property
    def encoded_dtype(self) -> np.dtype:
        """uint8 or uint16: how a value is kept."""
        return np.dtype(self.raw.dtype)

    @property
    def ndim(self) -> int:
        return len(self.raw.shape)

    @property
    def nbytes_encoded(self) -> int:
        """Bytes of the encoded frames this array shows."""
        return len(self.index) * int(np.prod(self.raw.shape[1:])) * self.encoded_dtype.itemsize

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
        one_frame = out.ndim < self.ndim  # an integer picked one frame
        return out[rest] if one_frame else out[(slice(None),) + rest]

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        out = self.decode(self.raw[self.index])
        return out if dtype is None else out.astype(dtype)

    def __array_ufunc__(self, ufunc, method, *inputs, **kwargs):
        args = [np.asarray(x) if isinstance(x, EncodedFrames) else x for x in inputs]
        return getattr(ufunc, method)(*args, **kwargs)

    def __getattr__(self, name: str):
        if name.startswith("_") or name in ("raw", "index", "scale", "wide"):
            raise AttributeError(name)
        return getattr(np.asarray(self), name)

    def take(self, idx) -> EncodedFrames:
        """The frames ``idx`` (in that order), still encoded, sharing ``raw``."""
        idx = np.asarray(idx, dtype=np.int64).reshape(-1)
        return EncodedFrames(self.raw, self.scale, self.index[idx], self.wide)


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
        """The first ``n`` frames, decoded as ``raw / scale`` (``EncodedFrames``); a file is
        unlinked and read through its descriptor from now on."""
        if self.memory is not None:
            return EncodedFrames(self.memory[:n], scale, wide=wide)
        os.ftruncate(self.fd, n * self.frame_bytes)
        raw = FileFrames(self.fd, (int(n),) + self.shape[1:], self.dtype)
        self.fd = None  # now raw's
        self.close()
        return EncodedFrames(raw, scale, wide=wide)

    def close(self) -> None:
        """Remove the file (an open descriptor keeps reading it) and its folder."""
        if self.tmp is not None:
            if self.fd is not None:
                os.close(self.fd)
            shutil.rmtree(self.tmp, ignore_errors=True)
            self.tmp = None

    def __enter__(self) -> FrameBuffer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
