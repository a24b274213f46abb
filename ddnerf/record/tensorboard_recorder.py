"""``train.record=tensorboard``: scalars, renders and meshes in TensorBoard event files.

One TensorBoard run per agent, ``tensorboard/agent_<a>``, written by that agent's process, so
every plot has a line per agent, and ``tensorboard/team``, written by rank 0, for the
communication graph. The step is the round. A resumed run drops what the earlier attempt wrote
after the round it resumes from (``purge_step``: this is why each run has one writer per
attempt; a second writer's purge would drop the first one's new events).

Tags:

- ``<name>``: each agent's scalars (``loss``, ``psnr``, ``consensus_distance``, ...);
- ``render/<view>`` and ``render_depth/<view>``: test renders (depth scaled to its maximum);
- ``<name>`` in the mesh dashboard: meshes and point clouds;
- ``comm/bytes_to/<j>``: the bytes the agent sent to neighbour j in the round;
- team: ``comm/links_up``, ``comm/links_down`` and the text ``comm/links`` listing the links
  up and down.

Camera frames and trajectories are not recorded here (TensorBoard has no 3-D scene view): use
``train.record=rerun`` to watch them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from torch.utils.tensorboard import SummaryWriter

from ddnerf.record.base import Link, Recorder, check_scalars, points_of, to_uint8

FOLDER = "tensorboard"
TEAM = "team"


class TensorBoardRecorder(Recorder):
    """Writes this process's share of the run's TensorBoard runs (see the module doc).

    Args:
        settings: ``ddnerf.record.RecordSettings`` (no option applies here but ``record``).
    """

    name = "tensorboard"

    def __init__(self, settings: Any) -> None:
        self.settings = settings
        self.writers: dict[str, SummaryWriter] = {}

    def _writer(self, run: str) -> SummaryWriter:
        if self.run_dir is None:
            raise RuntimeError("the recorder is not open: call open(run_dir, rank, agents) first")
        if run not in self.writers:
            self.writers[run] = SummaryWriter(
                log_dir=str(self.run_dir / FOLDER / run),
                purge_step=self.start or None,
                filename_suffix=f".rank{self.rank}",
            )
        return self.writers[run]

    def scalars(self, k: int, agent: int, values: Mapping[str, float]) -> None:
        self._own(agent)
        writer = self._writer(f"agent_{agent}")
        for key, value in check_scalars(values).items():
            writer.add_scalar(key, value, int(k))

    def graph(
        self,
        k: int,
        up: Sequence[Link],
        down: Sequence[Link] = (),
        link_bytes: Mapping[Link, int] | None = None,
        positions: np.ndarray | None = None,
    ) -> None:
        for (i, j), nbytes in self._sent_by_me(link_bytes):
            self._writer(f"agent_{i}").add_scalar(f"comm/bytes_to/{j}", nbytes, int(k))
        if self.rank != 0:
            return
        writer = self._writer(TEAM)
        writer.add_scalar("comm/links_up", len(up), int(k))
        writer.add_scalar("comm/links_down", len(down), int(k))
        writer.add_text("comm/links", links_text(up, down), int(k))

    def render(
        self, k: int, agent: int, name: str, image: np.ndarray, depth: np.ndarray | None = None
    ) -> None:
        self._own(agent)
        writer = self._writer(f"agent_{agent}")
        writer.add_image(f"render/{name}", to_uint8(image, f"render {name!r}"), int(k),
                         dataformats="HWC")
        if depth is not None:
            d = np.asarray(depth, dtype=np.float32)
            scale = float(d.max()) if d.size and d.max() > 0 else 1.0
            writer.add_image(f"render_depth/{name}", d / scale, int(k), dataformats="HW")

    def geometry(self, k: int, agent: int, name: str, geometry: Any) -> None:
        self._own(agent)
        vertices, faces, colors = points_of(geometry)
        self._writer(f"agent_{agent}").add_mesh(
            name,
            vertices=vertices[None],
            colors=None if colors is None else colors[None],
            faces=None if faces is None else faces.astype(np.int32)[None],
            global_step=int(k),
        )

    def close(self) -> None:
        for writer in self.writers.values():
            writer.close()
        self.writers.clear()


def links_text(up: Sequence[Link], down: Sequence[Link]) -> str:
    """``up: 0-1, 1-2; down: 0-2`` (``none`` for an empty list)."""

    def names(links: Sequence[Link]) -> str:
        return ", ".join(f"{i}-{j}" for i, j in links) or "none"

    return f"up: {names(up)}; down: {names(down)}"
