"""Hold-out per trajectory: every trajectory keeps its own training frames."""

import numpy as np
import pytest

from ddnerf.data.partition import (
    contiguous,
    hold_out,
    hold_out_by_trajectory,
    trajectory_labels,
)


def _shares(count: int, trajectories: int, train: np.ndarray) -> list[set[int]]:
    """The trajectories whose frames each agent's ``contiguous`` share holds."""
    labels = trajectory_labels(count, trajectories)
    parts = contiguous(np.zeros((len(train), 4, 4)), trajectories)
    return [set(labels[train[p]].tolist()) for p in parts]


def test_the_global_hold_out_moves_a_frame_of_trajectory_1_into_agent_0s_share():
    train, _ = hold_out(225, 8)
    assert _shares(225, 3, train)[0] == {0, 1}


@pytest.mark.parametrize(
    "count, trajectories, every",
    [(225, 3, 8), (226, 3, 8), (227, 3, 8), (120, 4, 5), (31, 2, 3), (10, 5, 2), (7, 1, 2)],
)
def test_per_trajectory_hold_out_keeps_each_share_in_its_trajectory(count, trajectories, every):
    labels = trajectory_labels(count, trajectories)
    train, test = hold_out_by_trajectory(labels, every)
    assert sorted(np.concatenate([train, test]).tolist()) == list(range(count))
    assert _shares(count, trajectories, train) == [{t} for t in range(trajectories)]
    for t in range(trajectories):  # local frames 0, k, 2k, ... of each trajectory are test
        first = int(np.flatnonzero(labels == t)[0])
        mine = test[labels[test] == t] - first
        assert mine.tolist() == list(range(0, int((labels == t).sum()), every))


def test_labels_and_refusals():
    assert trajectory_labels(7, 3).tolist() == [0, 0, 0, 1, 1, 2, 2]
    # frames 0 and 2 of trajectory 0 (start 0), frame 0 of trajectory 1 (start 3) and 2 (start 5)
    assert hold_out_by_trajectory(trajectory_labels(7, 3), 2)[1].tolist() == [0, 2, 3, 5]
    with pytest.raises(ValueError, match="trajectories=8"):
        trajectory_labels(7, 8)
    with pytest.raises(ValueError, match="hold_every=1"):
        hold_out_by_trajectory([0, 0, 1], 1)
    with pytest.raises(ValueError, match="non-decreasing"):
        hold_out_by_trajectory([0, 1, 0], 2)


def test_load_replica_holds_out_within_each_trajectory(tmp_path):
    from ddnerf.data import RoomConfig, generate_room, load_replica

    root = generate_room(tmp_path / "room", RoomConfig(resolution=16, frames=4))
    train, test = load_replica(root, hold_every=3, trajectories=3)
    assert test.names == [f"frame{i:06d}" for i in (0, 3, 4, 7, 8, 11)]
    assert train.names == [f"frame{i:06d}" for i in (1, 2, 5, 6, 9, 10)]
    _, global_test = load_replica(root, hold_every=3)
    assert global_test.names == [f"frame{i:06d}" for i in (0, 3, 6, 9)]
