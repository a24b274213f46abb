"""Where generated scenes land: a cache folder whose name hashes every setting of the scene, and
an atomic publish (written into a temporary sibling, renamed when complete), so that a crash
never leaves a scene that looks whole and several processes may generate at once.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

from ddnerf.data.views import DatasetError


def scene_root(root: str | None, cache_dir: Path, kind: str, seed: int, params: dict) -> Path:
    """Folder of a generated scene: ``root`` when set, else ``cache_dir/<kind>_s<seed>_<first
    10 hex digits of the SHA-1 of params>``, so that different settings never share a folder."""
    if root:
        return Path(root)
    digest = hashlib.sha1(json.dumps(params, sort_keys=True).encode()).hexdigest()[:10]
    return Path(cache_dir) / f"{kind}_s{seed}_{digest}"


def publish_generated(
    root: Path,
    params: dict,
    is_done: Callable[[Path, dict], bool],
    write: Callable[[Path, dict], None],
    what: str,
) -> Path:
    """Generate a scene into ``root`` atomically, or reuse it: the one way generated data lands.

    ``write(folder, params)`` fills a temporary sibling ``root.name + ".tmp-*"``, which is
    renamed to ``root`` only when complete, so a crash never leaves a scene that looks whole.
    If ``is_done(root, params)`` already, ``root`` is reused as is; a copy that another process
    published at the same moment is accepted.

    Raises:
        DatasetError: ``root`` exists, is not empty and is not this scene (``what``).
    """
    if is_done(root, params):
        return root
    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise DatasetError(
            f"{root}: exists but is not {what} with parameters {params}; "
            "remove it or choose another folder"
        )
    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=root.name + ".tmp-", dir=root.parent))
    try:
        tmp.chmod(0o755)
        write(tmp, params)
        try:
            if root.is_dir():
                root.rmdir()
            os.rename(tmp, root)
        except OSError:
            if not is_done(root, params):
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return root
