"""The recorder interface: what a run shows as it goes, whichever viewer records it.

# Shapes: H, W image height and width; V mesh vertices, F faces; P points; n agents.

A recorder receives, in round order:

- ``frame``: a camera frame as an agent receives it (camera-to-world pose in the project's
  OpenGL convention, x right, y up, z backwards; intrinsics (f_x, f_y, c_x, c_y) in pixels;
  the colour image and, for RGB-D, the z-depth);
- ``graph``: the round's communication graph (links up and down, bytes per directed link);
- ``scalars``: one agent's numbers of a round (loss, PSNR, consensus distance, ...);
- ``render``: a rendered test view;
- ``geometry``: a mesh or point cloud, e.g. an agent's final map.

Every method takes the round k and, where it is about one agent, that agent's index. Each
process records its own agent (rank == agent), so that no two processes write the same series
and a resumed run can replace the rounds it redoes. The graph is the team's: rank 0 records
its links, and each process the bytes its own agent sent over them (so every rank makes the
call, with what it knows). A team of one process (the centralised server) records every
robot's frames. The base class records nothing (``train.record=none``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

Link = tuple[int, int]

# A metrics.jsonl row's entries that are not measurements of the round.
ROW_KEYS_SKIPPED = ("round", "agent")

# One colour per agent (RGB, 0-255), repeating after ten agents.
PALETTE = np.array(
    [
        (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
        (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
    ],
    dtype=np.uint8,
)


class Recorder:
    """Records nothing: the ``none`` recorder, and the interface every recorder implements.

    Call order: ``open`` once, then any of the logging methods, then ``close`` on every rank;
    then ``merge`` on rank 0 once every rank has closed (after a barrier).
    """

    name = "none"
    run_dir: Path | None = None
    rank, agents, start = 0, 1, 0

    def open(self, run_dir: Path, rank: int, agents: int, start: int = 0) -> None:
        """Starts this process's recording in ``run_dir``.

        Args:
            run_dir: The run folder every rank agreed on.
            rank: This process's rank.
            agents: The number of agent processes (the world size).
            start: The round the run starts from (> 0 when it resumes from a checkpoint).
        """
        self.run_dir, self.rank, self.agents, self.start = Path(run_dir), rank, agents, start

    def _sent_by_me(self, link_bytes: Mapping[Link, int] | None) -> list[tuple[Link, int]]:
        """The entries of ``link_bytes`` this process records: its own agent's, sorted."""
        mine = self.agents == 1
        return sorted(
            (e, int(b)) for e, b in (link_bytes or {}).items() if mine or e[0] == self.rank
        )

    def _own(self, agent: int) -> None:
        """Refuses a call about another process's agent (see the module doc)."""
        if self.run_dir is None:
            raise RuntimeError("the recorder is not open: call open(run_dir, rank, agents) first")
        if self.agents > 1 and agent != self.rank:
            raise ValueError(
                f"rank {self.rank} records agent {self.rank} only, not agent {agent}: each "
                "process records its own agent"
            )

    def frame(
        self,
        k: int,
        agent: int,
        name: str,
        pose: np.ndarray,
        intrinsics: Sequence[float],
        image: np.ndarray,
        depth: np.ndarray | None = None,
    ) -> None:
        """A camera frame that agent ``agent`` received in round k.

        Args:
            pose: [4, 4] camera-to-world, OpenGL convention (the camera looks down its -z).
            intrinsics: (f_x, f_y, c_x, c_y) in pixels.
            image: [H, W, 3] colour, float in [0, 1] or uint8.
            depth: optional [H, W] z-depth in scene units, 0 where nothing was measured.
        """

    def graph(
        self,
        k: int,
        up: Sequence[Link],
        down: Sequence[Link] = (),
        link_bytes: Mapping[Link, int] | None = None,
        positions: np.ndarray | None = None,
    ) -> None:
        """The communication graph of round k (every rank calls it once per round).

        Rank 0 records ``up``, ``down`` and ``positions``; every process records the entries of
        ``link_bytes`` that its own agent sent (i == rank; all of them in a team of one).

        Args:
            up: Undirected links ``(i, j)``, i < j, that carried messages.
            down: Links of the topology that were down (dropped, or out of the robots' range).
            link_bytes: Bytes sent over directed links ``(i, j)``, i to j, in this round
                (``feed.sent_per_link``).
            positions: optional [n, 3] agent positions in the world (e.g. the moving robots'
                positions), for drawing the links in 3-D.
        """

    def scalars(self, k: int, agent: int, values: Mapping[str, float]) -> None:
        """Agent ``agent``'s numbers of round k, e.g. ``{"loss": ..., "psnr": ...}``."""

    def render(
        self, k: int, agent: int, name: str, image: np.ndarray, depth: np.ndarray | None = None
    ) -> None:
        """Agent ``agent``'s render of test view ``name`` in round k ([H, W, 3]; depth [H, W])."""

    def geometry(self, k: int, agent: int, name: str, geometry: Any) -> None:
        """A mesh (``trimesh.Trimesh``) or point cloud (``trimesh.PointCloud`` or [P, 3] array)
        of agent ``agent`` at round k, e.g. its final map (``name="mesh"``)."""

    def close(self) -> None:
        """Writes out what is buffered and ends this process's recording."""

    def merge(self) -> Path | None:
        """On rank 0 after every rank closed: one file for the team, if the format needs it.
        Returns its path (None when there is nothing to merge)."""
        return None


def to_uint8(image: np.ndarray, what: str = "image") -> np.ndarray:
    """[H, W, 3] uint8 from float colours in [0, 1] (``round(255 clip(x, 0, 1))``) or uint8."""
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"{what} has shape {image.shape}, expected [H, W, 3]")
    if image.dtype == np.uint8:
        return image
    return np.round(255.0 * np.clip(image, 0.0, 1.0)).astype(np.uint8)


def check_frame(pose: np.ndarray, intrinsics: Sequence[float], image: np.ndarray) -> None:
    """Refuses a frame whose pose is not a finite [4, 4] or whose intrinsics are not four
    finite numbers with positive focal lengths."""
    pose = np.asarray(pose)
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        raise ValueError(f"pose must be a finite [4, 4] matrix, got shape {pose.shape}")
    k = np.asarray(intrinsics, dtype=np.float64)
    if k.shape != (4,) or not np.isfinite(k).all() or (k[:2] <= 0).any():
        raise ValueError(f"intrinsics must be (f_x, f_y, c_x, c_y) with f > 0, got {k.tolist()}")
    to_uint8(image)


def check_scalars(values: Mapping[str, float]) -> dict[str, float]:
    """The values as floats; a value that is not a number (or is a bool) is refused, naming it.
    NaN is kept: it marks a round where the quantity was not measured."""
    out = {}
    for key, value in values.items():
        if not is_number(value):
            raise ValueError(f"scalar {key!r} must be a number, got {type(value).__name__}")
        out[str(key)] = float(value)
    return out


def is_number(value: Any) -> bool:
    """An int or float (numpy's too), not a bool."""
    return not isinstance(value, bool) and isinstance(value, (int, float, np.integer, np.floating))


def row_scalars(row: Mapping[str, Any]) -> dict[str, float]:
    """The numbers of a metrics.jsonl row: every int or float entry except round and agent
    (lists, strings, flags and missing values are left out)."""
    return {k: float(v) for k, v in row.items() if k not in ROW_KEYS_SKIPPED and is_number(v)}


def points_of(geometry: Any) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """(vertices [V, 3], faces [F, 3] or None, colours [V, 3] uint8 or None) of a trimesh
    mesh, a trimesh point cloud or a [P, 3] array."""
    if isinstance(geometry, np.ndarray):
        vertices, faces, colors = geometry, None, None
    else:
        vertices = np.asarray(geometry.vertices)
        faces = np.asarray(geometry.faces) if hasattr(geometry, "faces") else None
        colors = _vertex_colors(geometry, len(vertices))
    vertices = np.asarray(vertices, dtype=np.float32)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or not np.isfinite(vertices).all():
        raise ValueError(f"geometry vertices must be finite [V, 3], got shape {vertices.shape}")
    if faces is not None:
        faces = np.asarray(faces, dtype=np.uint32).reshape(-1, 3)
        if len(faces) and faces.max() >= len(vertices):
            raise ValueError(f"a face names vertex {faces.max()} of {len(vertices)}")
    return vertices, faces, colors


def _vertex_colors(geometry: Any, n: int) -> np.ndarray | None:
    """Per-vertex RGB uint8 of a trimesh object, when it was given colours (a mesh without
    any reports trimesh's default grey, which is left out)."""
    visual = getattr(geometry, "visual", None)
    if getattr(visual, "kind", None) != "vertex":
        return None
    colors = np.asarray(visual.vertex_colors)
    if colors.ndim != 2 or colors.shape[0] != n or colors.shape[1] < 3:
        return None
    return colors[:, :3].astype(np.uint8)
