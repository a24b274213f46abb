"""A visual record of a run: camera frames, the communication graph, metrics, renders, maps.

``train.record`` picks the recorder from ``RECORDERS``:

- ``none``: nothing (the default; no extra package);
- ``rerun``: ``record.rrd`` in the run folder, opened with ``rerun record.rrd`` (the extra
  ``ddnerf[viz]``, package ``rerun-sdk``);
- ``tensorboard``: event files under ``tensorboard/`` in the run folder, one run per agent,
  opened with ``tensorboard --logdir <run>/tensorboard`` (the extra ``ddnerf[tensorboard]``).

A recorder whose package is missing is refused when it is built, with one line naming the extra
to install. See ``ddnerf.record.base.Recorder`` for what is recorded and in which order.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from ddnerf.record.base import Recorder, row_scalars
from ddnerf.record.feed import (
    arrivals,
    record_frames,
    robot_positions,
    round_links,
    sent_per_link,
    uniform_link_bytes,
)


class RecorderUnavailable(ValueError):
    """The package a recorder needs is not installed; the message names the extra."""


UP_AXES = ("+x", "-x", "+y", "-y", "+z", "-z")


@dataclass
class RecordSettings:
    """What a run records for watching it: the ``train`` group's ``record*`` keys
    (``TrainConfig`` is built on this schema, so they are written once, here).

    Attributes:
        record: a visual record of the run, a key of ``RECORDERS``: ``none``, ``rerun``
            (``record.rrd`` in the run folder; extra ``ddnerf[viz]``) or ``tensorboard`` (extra
            ``ddnerf[tensorboard]``); docs/watching.md. A missing extra is refused at set-up.
        record_jpeg_quality: JPEG quality (1-100) of the camera frames and renders stored in a
            rerun recording; 0 stores raw pixels (exact, about 10x larger). 90 keeps a
            recording of a few hundred 640x480 frames in the tens of MB.
        record_world_up: the world axis that points up, so the viewer's 3-D view starts
            upright: ``+z`` for the procedural scene and Blender scenes (``+y`` for most SLAM
            data).
    """

    record: str = "none"
    record_jpeg_quality: int = 90
    record_world_up: str = "+z"

    def __post_init__(self) -> None:
        if self.record not in RECORDERS:
            raise ValueError(
                f"train.record={self.record!r} is unknown; valid: {', '.join(sorted(RECORDERS))}"
            )
        quality = self.record_jpeg_quality
        if not 0 <= quality <= 100 or isinstance(quality, bool):
            raise ValueError(f"train.record_jpeg_quality={quality} must be 0 (raw) or 1..100")
        if self.record_world_up not in UP_AXES:
            raise ValueError(
                f"train.record_world_up={self.record_world_up!r} is unknown; "
                f"valid: {', '.join(UP_AXES)}"
            )


def _rerun(settings: RecordSettings) -> Recorder:
    _require("rerun", "rerun", "rerun-sdk", "viz")
    from ddnerf.record.rerun_recorder import RerunRecorder

    return RerunRecorder(settings)


def _tensorboard(settings: RecordSettings) -> Recorder:
    _require("tensorboard", "tensorboard", "tensorboard", "tensorboard")
    from ddnerf.record.tensorboard_recorder import TensorBoardRecorder

    return TensorBoardRecorder(settings)


RECORDERS = {
    "none": lambda settings: Recorder(),
    "rerun": _rerun,
    "tensorboard": _tensorboard,
}


def _require(kind: str, module: str, package: str, extra: str) -> None:
    """Imports ``module``, or raises one line naming the extra that installs it."""
    try:
        importlib.import_module(module)
    except ImportError:
        raise RecorderUnavailable(
            f"train.record={kind} needs the {package} package, which is not installed: "
            f'pip install "ddnerf[{extra}]"'
        ) from None


def build_recorder(settings: RecordSettings | str) -> Recorder:
    """The recorder ``settings`` names (a bare name uses the default options).

    Raises:
        ValueError: an unknown name or option (one line naming it).
        RecorderUnavailable: the recorder's package is missing (one line naming the extra).
    """
    if isinstance(settings, str):
        settings = RecordSettings(record=settings)
    return RECORDERS[settings.record](settings)


__all__ = [
    "RECORDERS",
    "RecordSettings",
    "Recorder",
    "RecorderUnavailable",
    "arrivals",
    "build_recorder",
    "record_frames",
    "robot_positions",
    "round_links",
    "row_scalars",
    "sent_per_link",
    "uniform_link_bytes",
]
