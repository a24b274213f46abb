"""The one atomic writer: every file ddnerf writes appears whole or not at all.

A run's files (results.json, metrics.jsonl, checkpoints, meshes, figures, reports) are written to
a temporary file in the destination's folder, flushed to disk and renamed over the destination,
so a crash, a full disk or a kill never leaves half a file under the final name, and a reader
never sees one.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np


def write_atomic(path: Path, write: Callable[[BinaryIO], None], sync_dir: bool = False) -> None:
    """Runs ``write`` on a temporary file in ``path``'s folder, fsyncs it and renames it to path.

    The folder is created if needed; on any failure the temporary file is removed, so ``path``
    is either untouched or complete. ``sync_dir`` also fsyncs the folder, so that the rename
    itself survives a power cut (checkpoints).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with tmp.open("wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if sync_dir:
        _fsync_dir(path.parent)


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_text(path: Path, text: str) -> None:
    """Writes ``text`` (UTF-8) atomically."""
    write_atomic(path, lambda f: f.write(text.encode()))


def write_json(path: Path, obj: Any) -> None:
    """``obj`` as indented JSON, written atomically (numpy scalars and paths as plain values)."""
    write_text(path, json.dumps(obj, indent=2, default=jsonable) + "\n")


def write_torch(path: Path, obj: Any) -> None:
    """``torch.save(obj)``, written atomically, the folder fsynced too."""
    import torch

    write_atomic(path, lambda f: torch.save(obj, f), sync_dir=True)


def write_mesh(path: Path, mesh: Any) -> None:
    """A trimesh mesh as binary PLY with its vertex colours, written atomically."""
    data = mesh.export(file_type="ply", encoding="binary")
    write_atomic(path, lambda f: f.write(data))


def write_figure(path: Path, fig: Any, dpi: int | None = None) -> None:
    """A matplotlib figure as PNG, written atomically."""
    write_atomic(path, lambda f: fig.savefig(f, format="png", dpi=dpi))


def jsonable(x: Any) -> Any:
    """``json.dumps``' ``default``: numpy scalars and paths as plain values."""
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"cannot write {type(x).__name__} to JSON")


def write_png(path: Path, image: np.ndarray) -> None:
    """An 8-bit image (H × W × 3 in OpenCV's BGR order, or H × W) as PNG, written atomically."""
    import cv2

    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"{path}: could not encode the image as PNG")
    write_atomic(path, lambda f: f.write(data.tobytes()))
