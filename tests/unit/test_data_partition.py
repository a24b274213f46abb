"""View partitions among agents and farthest-point view selection."""

import itertools
import os
from pathlib import Path

import numpy as np
import pytest

from ddnerf.data import PARTITIONS, BlenderConfig, load_dataset, partition_views, select_views
from ddnerf.data.partition import hold_out


def _poses(centers) -> np.ndarray:
    poses = np.tile(np.eye(4), (len(centers), 1, 1))
    poses[:, :3, 3] = centers
    return poses


def _ring(azimuth_deg, radius=4.0, z=1.0) -> np.ndarray:
    a = np.radians(np.asarray(azimuth_deg, dtype=np.float64))
    return _poses(np.stack([radius * np.cos(a), radius * np.sin(a), np.full_like(a, z)], 1))


@pytest.mark.parametrize("mode", sorted(PARTITIONS))
@pytest.mark.parametrize("n_agents", [1, 2, 3, 4, 7, 10])
def test_partitions_are_disjoint_covering_and_balanced(mode, n_agents):
    rng = np.random.default_rng(0)
    poses = _poses(rng.normal(size=(10, 3)))
    parts = partition_views(poses, n_agents, mode)
    assert len(parts) == n_agents
    flat = np.concatenate(parts)
    assert sorted(flat.tolist()) == list(range(10))
    sizes = [len(p) for p in parts]
    assert min(sizes) >= 1 and max(sizes) - min(sizes) <= 1
    assert all(np.all(np.diff(p) > 0) for p in parts)


def test_interleave_and_contiguous_by_hand():
    poses = _ring(np.arange(7) * 10.0)
    assert [p.tolist() for p in partition_views(poses, 3, "interleave")] == [
        [0, 3, 6],
        [1, 4],
        [2, 5],
    ]
    assert [p.tolist() for p in partition_views(poses, 3, "contiguous")] == [
        [0, 1, 2],
        [3, 4],
        [5, 6],
    ]


def test_spatial_sectors_are_arcs_of_a_shuffled_ring():
    order = np.random.default_rng(1).permutation(12)
    position = np.empty(12, int)
    position[order] = np.arange(12)  # view v sits at ring slot position[v], azimuth 30 deg each
    poses = _ring(30.0 * position)
    parts = partition_views(poses, 4, "spatial")
    slots = [sorted(position[p].tolist()) for p in parts]
    for s in slots:
        assert len(s) == 3
        # one arc: three slots in a row modulo 12
        assert any({(k + i) % 12 for i in range(3)} == set(s) for k in range(12))
    assert sorted(np.concatenate(parts).tolist()) == list(range(12))


def test_spatial_starts_after_the_largest_gap():
    # ten cameras at 0..270 deg in steps of 30 (the gap 270 -> 360 is the largest)
    poses = _ring(np.arange(10) * 30.0)
    parts = partition_views(poses, 2, "spatial")
    assert [p.tolist() for p in parts] == [[0, 1, 2, 3, 4], [5, 6, 7, 8, 9]]
    # the same cameras stored in a rotated order give the same sectors of positions
    rolled = np.roll(np.arange(10), 3)
    parts = partition_views(poses[rolled], 2, "spatial")
    assert sorted(sorted(rolled[p].tolist()) for p in parts) == [[0, 1, 2, 3, 4], [5, 6, 7, 8, 9]]


def test_partition_errors_name_the_values():
    poses = _ring(np.arange(5) * 60.0)
    with pytest.raises(ValueError, match="n_agents must be >= 1, got 0"):
        partition_views(poses, 0, "spatial")
    with pytest.raises(ValueError, match="n_agents=6 exceeds the number of views 5"):
        partition_views(poses, 6, "interleave")
    with pytest.raises(ValueError, match="'random'.*contiguous.*interleave.*spatial"):
        partition_views(poses, 2, "random")


def _min_pairwise(centers: np.ndarray) -> float:
    diff = centers[:, None] - centers[None]
    dist = np.linalg.norm(diff, axis=-1)
    return float(dist[np.triu_indices(len(centers), 1)].min())


def test_select_views_on_a_ring_is_optimal_and_deterministic():
    poses = _ring(np.arange(8) * 45.0)
    chosen = select_views(poses, 4)
    centers = poses[:, :3, 3]
    best = max(_min_pairwise(centers[list(c)]) for c in itertools.combinations(range(8), 4))
    assert _min_pairwise(centers[chosen]) == pytest.approx(best)  # every other camera: 4 sqrt 2
    assert best == pytest.approx(4.0 * np.sqrt(2.0))
    np.testing.assert_array_equal(select_views(poses, 4), chosen)
    assert np.all(np.diff(chosen) > 0)


def test_select_views_starts_near_the_mean_centre():
    # a ring at height 0 plus a top camera: the mean centre (0, 0, 0.8) is nearest the top one
    centers = np.array([[4.0, 0, 0], [0, 4.0, 0], [-4.0, 0, 0], [0, -4.0, 0], [0, 0, 4.0]])
    assert select_views(_poses(centers), 1).tolist() == [4]


def test_select_views_beats_random_picks_and_is_within_twice_the_optimum():
    rng = np.random.default_rng(3)
    centers = rng.normal(size=(12, 3))
    poses = _poses(centers)
    fps = _min_pairwise(centers[select_views(poses, 4)])
    best = max(_min_pairwise(centers[list(c)]) for c in itertools.combinations(range(12), 4))
    assert fps >= best / 2.0  # greedy farthest-point sampling is a 2-approximation
    random_picks = [_min_pairwise(centers[rng.choice(12, 4, replace=False)]) for _ in range(50)]
    assert fps > np.median(random_picks)


def test_select_views_never_repeats_duplicated_cameras():
    centers = np.array([[1.0, 0, 0], [1.0, 0, 0], [-1.0, 0, 0]])
    assert select_views(_poses(centers), 3).tolist() == [0, 1, 2]


def test_select_views_errors_name_both_numbers():
    poses = _ring(np.arange(5) * 60.0)
    with pytest.raises(ValueError, match=r"\[1, 5\].*got 6"):
        select_views(poses, 6)
    with pytest.raises(ValueError, match="got 0"):
        select_views(poses, 0)


LEGO = Path(os.environ.get("DDNERF_DATA", Path(__file__).parents[3] / "shared" / "data"))
LEGO = LEGO / "nerf_synthetic" / "lego"


@pytest.mark.skipif(not LEGO.is_dir(), reason="real lego scene not available")
@pytest.mark.parametrize("count", [4, 12])
def test_sparse_lego_views_are_spread_and_split_without_overlap(count):
    train, _ = load_dataset(BlenderConfig(name="blender", root=str(LEGO), downscale=4), "unused")
    chosen = select_views(train.poses, count)
    np.testing.assert_array_equal(chosen, select_views(train.poses, count))
    # cameras sit on a sphere of radius ~4: K spread views are at least a chord apart that the
    # 2-approximation bound allows (half the spacing of K points on the hemisphere's rim)
    bound = 0.5 * 2 * 4.0 * np.sin(np.pi / count)
    assert _min_pairwise(train.poses[chosen, :3, 3]) > bound
    parts = partition_views(train.poses[chosen], 2, "spatial")
    assert set(parts[0].tolist()).isdisjoint(parts[1].tolist())
    assert sorted(np.concatenate(parts).tolist()) == list(range(count))


def test_hold_out_takes_every_kth_image_as_test():
    train, test = hold_out(10, 8)
    assert test.tolist() == [0, 8]
    assert train.tolist() == [1, 2, 3, 4, 5, 6, 7, 9]
    with pytest.raises(ValueError, match="hold_every=1"):
        hold_out(10, 1)
