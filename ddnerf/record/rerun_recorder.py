"""``train.record=rerun``: a Rerun recording of the run, ``record.rrd`` in the run folder.

Each process writes its own part, ``record/agent_<rank>.<n>.rrd`` (n counts the attempts of a
resumed run), as a stream: a part stays readable up to its last complete message if the
process dies. All parts share one recording id, so ``rerun record/*.rrd`` shows them as one
recording while the run goes on. At the end rank 0 merges them into ``record.rrd`` (written to a
temporary file and renamed) with a default layout, and removes the parts once every agent's
part was there.

Entities (timeline ``round``, and Rerun's own wall-clock ``log_time``):

- ``world``: the 3-D scene (view coordinates from ``record_world_up``);
- ``world/agent_<a>/camera``: the agent's latest frame: pose (``Transform3D``), intrinsics
  (``Pinhole``, OpenGL camera axes: x right, y up, z backwards), ``camera/rgb`` (``Image``,
  or JPEG ``EncodedImage``) and ``camera/depth`` (``DepthImage``, float16 in scene units);
- ``world/agent_<a>/trajectory``: the camera centres received so far (``LineStrips3D``);
- ``world/agent_<a>/<name>``: final meshes (``Mesh3D``) and point clouds (``Points3D``);
- ``world/links/up`` and ``world/links/down``: the round's links in 3-D, when positions are given;
- ``comm/graph`` and ``comm/graph_down``: the round's links up and down (``GraphNodes`` and
  ``GraphEdges``, for a graph view);
- ``comm/links_up``, ``comm/links_down``, ``comm/bytes/<i>_to_<j>``: counts and bytes per
  directed link (``Scalars``);
- ``metrics/<name>/agent_<a>``: each agent's scalars (one plot per name, a line per agent);
- ``renders/agent_<a>/<view>`` and ``render_depths/agent_<a>/<view>``: test renders.
"""

from __future__ import annotations

import logging
import os
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ddnerf.record.base import (
    PALETTE,
    Link,
    Recorder,
    check_frame,
    check_scalars,
    points_of,
    to_uint8,
)

log = logging.getLogger("ddnerf")

APPLICATION_ID = "ddnerf"
PARTS = "record"  # the folder of the per-process parts
MERGED = "record.rrd"
MAX_RENDER_VIEWS = 8  # renders shown in the default layout (all are recorded)
FIRST_METRICS = ("loss", "psnr", "consensus_distance", "depth_l1_cm")  # the first tabs
UP = {
    "+x": rr.ViewCoordinates.RIGHT_HAND_X_UP,
    "-x": rr.ViewCoordinates.RIGHT_HAND_X_DOWN,
    "+y": rr.ViewCoordinates.RIGHT_HAND_Y_UP,
    "-y": rr.ViewCoordinates.RIGHT_HAND_Y_DOWN,
    "+z": rr.ViewCoordinates.RIGHT_HAND_Z_UP,
    "-z": rr.ViewCoordinates.RIGHT_HAND_Z_DOWN,
}
LINK_UP_COLOR, LINK_DOWN_COLOR = (40, 200, 80), (200, 60, 60)


def recording_id(run_dir: Path) -> str:
    """The recording id every rank derives from the run folder it was given (a UUID5 of its
    resolved path), so that the parts of one run are one recording."""
    return str(uuid.uuid5(uuid.NAMESPACE_URL, f"ddnerf:{Path(run_dir).resolve()}"))


def part_path(run_dir: Path, rank: int) -> Path:
    """``record/agent_<rank>.<n>.rrd`` with the first n not taken (one per attempt)."""
    folder = Path(run_dir) / PARTS
    n = 0
    while (folder / f"agent_{rank}.{n}.rrd").exists():
        n += 1
    return folder / f"agent_{rank}.{n}.rrd"


def agent_path(agent: int) -> str:
    return f"world/agent_{agent}"


class RerunRecorder(Recorder):
    """Logs to this process's part of the run's Rerun recording (see the module doc).

    Args:
        settings: ``ddnerf.record.RecordSettings`` (JPEG quality and the world's up axis).
    """

    name = "rerun"

    def __init__(self, settings: Any) -> None:
        self.settings = settings
        self.rec: rr.RecordingStream | None = None
        self.tracks: dict[int, list[np.ndarray]] = {}
        self.styled: set[str] = set()

    def open(self, run_dir: Path, rank: int, agents: int, start: int = 0) -> None:
        super().open(run_dir, rank, agents, start)
        path = part_path(self.run_dir, rank)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id(self.run_dir))
        self.rec.save(path)
        if rank == 0:
            self.rec.log("world", UP[self.settings.record_world_up], static=True)

    def _at(self, k: int, agent: int | None = None) -> rr.RecordingStream:
        """The stream at round k (after checking that this process records ``agent``)."""
        if agent is not None:
            self._own(agent)
        if self.rec is None:
            raise RuntimeError("the recorder is not open: call open(run_dir, rank, agents) first")
        self.rec.set_time("round", sequence=int(k))
        return self.rec

    def _image(self, image: np.ndarray, what: str) -> Any:
        """An ``Image``, or a JPEG ``EncodedImage`` when ``record_jpeg_quality`` > 0."""
        pixels = to_uint8(image, what)
        quality = self.settings.record_jpeg_quality
        if not quality:
            return rr.Image(pixels)
        ok, jpeg = cv2.imencode(
            ".jpg", cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
        )
        if not ok:
            raise ValueError(f"{what} could not be encoded as JPEG")
        return rr.EncodedImage(contents=jpeg.tobytes(), media_type="image/jpeg")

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
        check_frame(pose, intrinsics, image)
        rec, pose = self._at(k, agent), np.asarray(pose, dtype=np.float64)
        fx, fy, cx, cy = (float(v) for v in intrinsics)
        h, w = np.shape(image)[:2]
        camera = f"{agent_path(agent)}/camera"
        rec.log(camera, rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]))
        rec.log(
            camera,
            rr.Pinhole(
                focal_length=[fx, fy], principal_point=[cx, cy], resolution=[w, h],
                camera_xyz=rr.ViewCoordinates.RUB,
            ),
        )
        rec.log(f"{camera}/rgb", self._image(image, f"frame {name!r}"))
        if depth is not None:
            rec.log(f"{camera}/depth", rr.DepthImage(_depth16(depth, (h, w)), meter=1.0))
        track = self.tracks.setdefault(agent, [])
        track.append(pose[:3, 3].copy())
        color = PALETTE[agent % len(PALETTE)]
        rec.log(f"{agent_path(agent)}/trajectory", rr.LineStrips3D([track], colors=[color]))

    def graph(
        self,
        k: int,
        up: Sequence[Link],
        down: Sequence[Link] = (),
        link_bytes: Mapping[Link, int] | None = None,
        positions: np.ndarray | None = None,
    ) -> None:
        rec = self._at(k)
        for (i, j), nbytes in self._sent_by_me(link_bytes):
            rec.log(f"comm/bytes/{i}_to_{j}", rr.Scalars(float(nbytes)))
        if self.rank != 0:
            return
        nodes = [str(i) for i in range(self.agents)]
        labels = [f"agent {i}" for i in range(self.agents)]
        colors = PALETTE[np.arange(self.agents) % len(PALETTE)]
        for path, links in (("comm/graph", up), ("comm/graph_down", down)):
            rec.log(
                path,
                rr.GraphNodes(nodes, labels=labels, colors=colors),
                rr.GraphEdges([(str(i), str(j)) for i, j in links], graph_type="undirected"),
            )
        rec.log("comm/links_up", rr.Scalars(float(len(up))))
        rec.log("comm/links_down", rr.Scalars(float(len(down))))
        if positions is not None:
            p = np.asarray(positions, dtype=np.float64)
            if p.shape != (self.agents, 3):
                raise ValueError(f"positions has shape {p.shape}, expected {(self.agents, 3)}")
            for path, links, color in (
                ("world/links/up", up, LINK_UP_COLOR),
                ("world/links/down", down, LINK_DOWN_COLOR),
            ):
                rec.log(path, rr.LineStrips3D([p[[i, j]] for i, j in links], colors=[color]))

    def scalars(self, k: int, agent: int, values: Mapping[str, float]) -> None:
        rec = self._at(k, agent)
        for key, value in check_scalars(values).items():
            path = f"metrics/{rr.escape_entity_path_part(key)}/agent_{agent}"
            if path not in self.styled:  # one colour per agent in every plot
                color = PALETTE[agent % len(PALETTE)]
                rec.log(path, rr.SeriesLines(colors=[color], names=[f"agent {agent}"]), static=True)
                self.styled.add(path)
            rec.log(path, rr.Scalars(value))

    def render(
        self, k: int, agent: int, name: str, image: np.ndarray, depth: np.ndarray | None = None
    ) -> None:
        rec = self._at(k, agent)
        view = f"agent_{agent}/{rr.escape_entity_path_part(name)}"
        rec.log(f"renders/{view}", self._image(image, f"render {name!r}"))
        if depth is not None:  # beside, not below: a 2-D view of the colour shows no depth
            depth16 = _depth16(depth, np.shape(image)[:2])
            rec.log(f"render_depths/{view}", rr.DepthImage(depth16, meter=1.0))

    def geometry(self, k: int, agent: int, name: str, geometry: Any) -> None:
        vertices, faces, colors = points_of(geometry)
        rec = self._at(k, agent)
        path = f"{agent_path(agent)}/{rr.escape_entity_path_part(name)}"
        if faces is None:
            color = colors if colors is not None else [PALETTE[agent % len(PALETTE)]]
            rec.log(path, rr.Points3D(vertices, colors=color, radii=-1.5))  # 1.5 pixels
            return
        rec.log(
            path,
            rr.Mesh3D(
                vertex_positions=vertices, triangle_indices=faces, vertex_colors=colors,
                vertex_normals=_normals(geometry, vertices),
                albedo_factor=None if colors is not None else PALETTE[agent % len(PALETTE)],
            ),
        )

    def close(self) -> None:
        if self.rec is not None:
            self.rec.flush()
            self.rec.disconnect()
            self.rec = None

    def merge(self) -> Path | None:
        """Merges the parts (``merge_parts``); a part that cannot be read is said in one logged
        line and leaves every part in place (the run itself has finished)."""
        try:
            return merge_parts(self.run_dir, self.agents)
        except ValueError as e:
            log.error("%s; the parts stay in %s", e, self.run_dir / PARTS)
            return None


def _depth16(depth: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """z-depth [H, W] as float16 (about 3 significant digits: 2 mm at 4 m), half the bytes."""
    depth = np.asarray(depth)
    if depth.shape != tuple(shape):
        raise ValueError(f"depth has shape {depth.shape}, expected {tuple(shape)}")
    return depth.astype(np.float16)


def _normals(geometry: Any, vertices: np.ndarray) -> np.ndarray | None:
    """Per-vertex normals of a trimesh mesh (smooth shading in the viewer)."""
    normals = getattr(geometry, "vertex_normals", None)
    if normals is None or np.shape(normals) != vertices.shape:
        return None
    return np.asarray(normals, dtype=np.float32)


def merge_parts(run_dir: Path, agents: int) -> Path | None:
    """Merges the parts under ``record/`` into ``record.rrd`` with the default layout.

    The parts are removed once merged when every agent 0..agents-1 had one (a team on several
    machines leaves the others' parts on their machines: say which are missing and keep all).
    Returns the merged file, or None when there is no part.

    Raises:
        ValueError: a part is not a Rerun recording (one line naming it); nothing is written.
    """
    run_dir = Path(run_dir)
    parts = sorted((run_dir / PARTS).glob("agent_*.rrd"))
    if not parts:
        return None
    chunks = [c for p in parts for c in _read(p)]
    entities = sorted({str(c.entity_path) for c in chunks})
    out, tmp = run_dir / MERGED, run_dir / f".{MERGED}.tmp-{os.getpid()}"
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id(run_dir))
    try:
        rec.save(tmp, default_blueprint=blueprint(entities))
        rec.send_chunks(chunks)
        rec.flush()
        rec.disconnect()
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    ranks = {p.name.split(".")[0].removeprefix("agent_") for p in parts}
    missing = [a for a in range(agents) if str(a) not in ranks]
    if missing:
        log.warning("%s: no recording of agent(s) %s here; kept the parts", out, missing)
    else:
        for p in parts:
            p.unlink()
        if not any((run_dir / PARTS).iterdir()):
            (run_dir / PARTS).rmdir()
    return out


def _read(path: Path) -> list[Any]:
    """Every chunk of a part; a file that is no recording is refused in one line."""
    try:
        return list(rr.chunk.RrdReader(path).stream())
    except RuntimeError as e:  # rerun's reader names the file and what is wrong
        raise ValueError(str(e).splitlines()[0]) from None


def blueprint(entities: Sequence[str]) -> rrb.Blueprint:
    """The default layout: the team in 3-D and the link graph on the left; a tab per metric
    (and the bytes per link) and the first renders on the right."""
    parts = [e.strip("/").split("/") for e in entities]
    names = {p[1] for p in parts if p[0] == "metrics" and len(p) > 2}
    metrics = [m for m in FIRST_METRICS if m in names] + sorted(names - set(FIRST_METRICS))
    plots = [rrb.TimeSeriesView(name=m, origin=f"/metrics/{m}") for m in metrics]
    if any(p[:2] == ["comm", "bytes"] for p in parts):
        plots.append(rrb.TimeSeriesView(name="bytes per link", origin="/comm/bytes"))
    renders = sorted("/".join(p) for p in parts if p[0] == "renders" and len(p) == 3)
    views = [rrb.Spatial2DView(name=r.split("/", 1)[1], origin=f"/{r}") for r in renders]
    left = rrb.Vertical(
        rrb.Spatial3DView(name="team", origin="/world"),
        rrb.GraphView(name="links up", origin="/comm/graph"),
        row_shares=[3, 1],
    )
    right = [rrb.Tabs(*plots)] if plots else []
    if views:
        right.append(rrb.Grid(*views[:MAX_RENDER_VIEWS]))
    layout = rrb.Horizontal(left, rrb.Vertical(*right), column_shares=[3, 2]) if right else left
    # the side panels start folded, leaving the window to the views; the time panel stays
    panels = (rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"))
    return rrb.Blueprint(layout, *panels)
