"""Frames of a bag arriving at the pace they were recorded."""

from __future__ import annotations

import numpy as np
import pytest

from ddnerf.data.ros.stream import BagStream


def test_frames_arrive_by_their_stamps_from_each_segment_start():
    # segment 0 starts at 0 s, segment 1 at 10 s; 0.4 s per round:
    # arrival rounds 0, 0, 1, 2 and 0, 0, 1
    stamps = [0.0, 0.1, 0.5, 0.9, 10.0, 10.05, 10.6]
    stream = BagStream([(0, 4), (4, 7)], stamps, round_s=0.4, per_round=2, keyframe_every=2)
    assert stream.rounds_to_receive() == 3
    assert [stream.received(k) for k in range(4)] == [4, 6, 7, 7]
    current, keys = stream.frames(1)
    np.testing.assert_array_equal(current, [1, 2, 5, 6])
    np.testing.assert_array_equal(keys, [0, 2, 4, 6])
    stream.start_round(0)
    np.testing.assert_array_equal(stream.current[0], [0, 1, 4, 5])


def test_decreasing_stamps_and_bad_round_length_are_refused():
    with pytest.raises(ValueError, match="frames 0..2 are not in ascending order"):
        BagStream([(0, 3)], [0.0, 0.2, 0.1], round_s=1.0, per_round=1, keyframe_every=1)
    with pytest.raises(ValueError, match="round_s=0"):
        BagStream([(0, 2)], [0.0, 0.2], round_s=0, per_round=1, keyframe_every=1)
