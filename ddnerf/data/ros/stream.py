"""Frames arriving at the pace they were recorded: the online stream of a rosbag's frames.

# Shapes: N frames.

``stream.FrameStream`` hands each segment F frames per round. ``BagStream`` replays the bags'
time instead: one round stands for ``round_s`` seconds of recording, and frame n of a segment
arrives in round ``k_n = ⌊(t_n − t_0) / round_s⌋`` (``bag.arrivals``), with t_0 the stamp of
the segment's first frame, so every robot starts at round 0 whatever its bag's clock. A robot
that recorded fast delivers more frames per round, one that stood still fewer. The current
window is still the F newest frames held, and every K-th frame held is a keyframe, as in
``FrameStream``.
"""

from __future__ import annotations

import numpy as np

from ddnerf.data.ros.bag import arrivals
from ddnerf.data.stream import FrameStream


class BagStream(FrameStream):
    """``FrameStream`` whose frames arrive by their stamps (module doc).

    Args:
        segments: [start, end) frame ranges, one per bag (or per part of a bag) the agent owns.
        stamps: float64 [N] seconds of every frame of the views the segments index (e.g.
            ``BagScene.stamps``), ascending within each segment.
        round_s: seconds of recording per round, > 0.
        per_round: F, the current window: the newest frames held of each segment.
        keyframe_every: K, every K-th frame held of a segment (0, K, 2K, ...) is a keyframe.

    Raises:
        ValueError: ``round_s`` not > 0, or stamps that decrease within a segment.
    """

    def __init__(
        self,
        segments: list[tuple[int, int]],
        stamps: np.ndarray,
        round_s: float,
        per_round: int,
        keyframe_every: int,
    ) -> None:
        stamps = np.asarray(stamps, dtype=np.float64)
        self.arrive = {}
        for a, b in segments:
            t = stamps[a:b]
            if (np.diff(t) < 0).any():
                raise ValueError(f"stamps of frames {a}..{b - 1} are not in ascending order")
            self.arrive[(int(a), int(b))] = arrivals(t - t[0], round_s) if b > a else t
        super().__init__(segments, True, per_round, keyframe_every)

    def _held(self, a: int, b: int, k: int) -> int:
        """Frames of segment [a, b) that have arrived by round k."""
        return int(np.searchsorted(self.arrive[(a, b)], k, side="right"))

    def rounds_to_receive(self) -> int:
        """Rounds until the last frame has arrived: 1 + the largest arrival round."""
        return 1 + max((int(r[-1]) for r in self.arrive.values() if len(r)), default=0)
