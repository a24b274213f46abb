"""The ``train`` config group: the round loop's settings (``TrainConfig``).

Its ``record*`` keys are those of ``record.RecordSettings``, the schema it is built on. The keys
of online RGB-D mapping (``mode``, ``frames_per_round``, ...) are marked ``MAPPING``: a run whose
field another task trains refuses any of them that is not at its default
(``Config.__post_init__``), rather than let it pass unread.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import MappingProxyType

import torch

from ddnerf.record import RecordSettings

MAPPING = MappingProxyType({"task": "mapping"})
"""The metadata of the settings that only the RGB-D mapping task reads (``tasks.TASKS``)."""


def mapping_only(default: object) -> object:
    """A ``TrainConfig`` field read by RGB-D mapping alone (``MAPPING``)."""
    return field(default=default, metadata=MAPPING)


@dataclass
class TrainConfig(RecordSettings):
    """The training loop.

    Attributes:
        rounds: K, communication rounds. Every agent takes rounds × algorithm.primal_steps
            optimiser steps. Null (online RGB-D mapping only): as many rounds as the longest
            trajectory needs for its last frame to arrive (``frames_per_round`` per round),
            then ``after_arrival`` times as many again; the run's number is in
            ``config.Resolved``.
        after_arrival: mapping: with ``rounds`` null, the rounds that go on training on every
            frame held after the last one arrived, as a multiple of the rounds they took to
            arrive (>= 0; e.g. 1 doubles the run).
        batch_rays: rays per optimiser step per agent.
        log_every: rounds between lines in metrics.jsonl (loss, consensus distance, bytes, time).
        eval_every: rounds between test-view evaluations during training (0: only at the end).
        threads: torch threads per agent; null gives each agent its share of the machine's cores
            (cores // agents on this machine, at least 1), so agents do not oversubscribe.
        progress: show a progress bar on rank 0.
        timeout_s: seconds the group's set-up and final evaluation may wait for a slow agent
            before the run fails (waits for neighbours during training: ``comm.timeout_s``).
        checkpoint_every: rounds between checkpoints (0: none but the final one). A run started
            in a run folder that holds checkpoints resumes from the newest round every agent
            has (``ddnerf.checkpoint``).
        mode: mapping: ``offline``, every agent holds all of its frames from the start, or
            ``online``, frames arrive along each trajectory, ``frames_per_round`` per round
            (``data.stream``; RGB-D mapping with ``model=sdf``).
        frames_per_round: mapping, online: F, frames of each trajectory that arrive per round
            (paper: 5); with ``round_s``, the newest F frames held are the current window.
        round_s: mapping, online, for frames with stamps (bags): one round stands for this many
            seconds of recording and frames arrive at the pace they were recorded; null: F per
            round.
        keyframe_every: mapping, online: every such frame received is a keyframe.
        current_fraction: mapping, online: share of each batch's rays drawn from the newest F
            frames; the rest come from the keyframes.
        device: where each agent's model, rays, samplers and occupancy grid live: ``auto``
            (``cuda:<local_rank mod GPUs>`` where CUDA is available, else the CPU), ``cpu``, or
            ``cuda`` (refused, before any agent starts, on a machine without CUDA). Messages
            always travel through host memory, as gloo sends from there.

    The ``record``, ``record_jpeg_quality`` and ``record_world_up`` keys are
    ``record.RecordSettings``'.
    """

    rounds: int | None = 150
    after_arrival: float = mapping_only(0.0)
    batch_rays: int = 1024
    log_every: int = 10
    eval_every: int = 0
    threads: int | None = None
    progress: bool = True
    timeout_s: float = 600.0
    checkpoint_every: int = 50
    mode: str = mapping_only("offline")
    frames_per_round: int = mapping_only(5)
    round_s: float | None = mapping_only(None)
    keyframe_every: int = mapping_only(5)
    current_fraction: float = mapping_only(0.5)
    device: str = "auto"

    def __post_init__(self) -> None:
        super().__post_init__()  # the record keys (the recorder's package is checked at set-up)
        for name in ("rounds", "batch_rays", "log_every"):
            if name == "rounds" and self.rounds is None:
                continue
            if getattr(self, name) < 1:
                raise ValueError(f"train.{name}={getattr(self, name)} must be >= 1")
        if self.eval_every < 0:
            raise ValueError(f"train.eval_every={self.eval_every} must be >= 0")
        if isinstance(self.after_arrival, bool) or not 0.0 <= self.after_arrival < math.inf:
            raise ValueError(f"train.after_arrival={self.after_arrival!r} must be a number >= 0")
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"train.threads={self.threads} must be >= 1 or null")
        if not 0 < self.timeout_s < 1e9:
            raise ValueError(f"train.timeout_s={self.timeout_s} must be a finite number > 0")
        if self.checkpoint_every < 0:
            raise ValueError(f"train.checkpoint_every={self.checkpoint_every} must be >= 0")
        if self.mode not in ("offline", "online"):
            raise ValueError(f"train.mode={self.mode!r} must be offline or online")
        for name in ("frames_per_round", "keyframe_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"train.{name}={getattr(self, name)} must be >= 1")
        if self.round_s is not None and not 0.0 < self.round_s < math.inf:
            raise ValueError(f"train.round_s={self.round_s} must be null or a number > 0")
        if not 0.0 <= self.current_fraction <= 1.0:
            raise ValueError(f"train.current_fraction={self.current_fraction} must be in [0, 1]")
        check_device(self.device, torch.cuda.is_available())


DEVICES = ("auto", "cpu", "cuda")
"""The choices of ``train.device``."""


def check_device(device: str, cuda_available: bool) -> None:
    """Refuses a ``train.device`` that is not one of ``DEVICES``, or ``cuda`` without CUDA.

    Raises:
        ValueError: one line naming the setting and its value.
    """
    if device not in DEVICES:
        raise ValueError(f"train.device={device!r} must be one of {', '.join(DEVICES)}")
    if device == "cuda" and not cuda_available:
        raise ValueError(
            f"train.device=cuda but CUDA is not available here (torch {torch.__version__}); "
            "use train.device=auto or train.device=cpu"
        )
