"""Mesh culling protocols: ddnerf's visibility against the depth maps, NICE-SLAM's frustum."""

import numpy as np
import pytest
import trimesh

from ddnerf.data.views import Views
from ddnerf.eval import mapping
from ddnerf.eval.mesh_metrics import CULLING, culled_points, frustum_culled, in_any_frustum


def one_camera() -> Views:
    """A 16 x 16 camera at the origin looking down −z (90°), seeing a wall at depth 2."""
    return Views(
        images=np.zeros((1, 16, 16, 3), np.float32), poses=np.eye(4, dtype=np.float32)[None],
        focal=8.0, height=16, width=16, near=0.1, far=5.0, names=["v0"],
        depths=np.full((1, 16, 16), 2.0, np.float32),
    )


def square(z: float, half: float = 1.0) -> trimesh.Trimesh:
    """The square |x|, |y| ≤ half of the plane at height z, two triangles."""
    v = [[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]]
    return trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], process=False)


# on the wall (seen), behind it (inside the frustum, hidden), behind the camera (outside)
SCENE = trimesh.util.concatenate([square(-2.0), square(-3.0), square(1.0)])


def test_ddnerf_keeps_what_the_depth_maps_saw_nice_slam_the_whole_frustum():
    views = one_camera()
    ours = culled_points(SCENE, views, 30_000, 0, "ddnerf")
    theirs = culled_points(SCENE, views, 30_000, 0, "nice-slam")
    assert np.allclose(ours[:, 2], -2.0)  # the hidden square is behind the measured 2 m
    assert 9_000 < len(ours) < 11_000  # a third of the samples, the rest culled after sampling
    assert len(theirs) == 30_000 and set(np.round(theirs[:, 2], 6)) == {-2.0, -3.0}
    assert abs((theirs[:, 2] == -3.0).mean() - 0.5) < 0.02  # equal areas


def test_nice_slam_keeps_a_face_with_one_vertex_in_a_frustum():
    # vertex (0, 0, -2) is on the optical axis; the two others are behind the camera
    one_in = trimesh.Trimesh([[0, 0, -2.0], [5, 0, 1.0], [0, 5, 1.0]], [[0, 1, 2]], process=False)
    none_in = trimesh.Trimesh([[0, 0, 1.0], [5, 0, 1.0], [0, 5, 1.0]], [[0, 1, 2]], process=False)
    views = one_camera()
    assert in_any_frustum(one_in.vertices, views).tolist() == [True, False, False]
    assert len(frustum_culled(one_in, views).faces) == 1
    assert len(frustum_culled(none_in, views).faces) == 0
    # at depth 1, u′ = 8 + 8 x must lie in (½, 16 + ½): x in (−0.9375, 1.0625), NICE-SLAM's
    # 0 < u < W with its pixel centres at integers; v′ = 8 − 8 y likewise: y in (−1.0625, 0.9375)
    xs, ys = [-0.95, -0.93, 1.05, 1.07], [-1.07, -1.05, 0.93, 0.95]
    edge = np.array([[x, 0.0, -1.0] for x in xs] + [[0.0, y, -1.0] for y in ys])
    assert in_any_frustum(edge, views).tolist() == [False, True, True, False] * 2


def test_ground_truth_scores_with_the_chosen_protocol():
    views, owner = one_camera(), np.array([0])
    ours = mapping.GroundTruth(SCENE, views, owner, 30_000, 0)
    theirs = mapping.GroundTruth(SCENE, views, owner, 30_000, 0, culling="nice-slam")
    wall = square(-2.0)  # a map of what the camera saw, nothing behind the wall
    assert ours.score(wall, 30_000, 1)["completion_ratio"] > 99.0
    assert theirs.score(wall, 30_000, 1)["completion_ratio"] == pytest.approx(50.0, abs=2.0)
    assert theirs.seen[:, 0].mean() == pytest.approx(0.5, abs=0.02)  # who saw what: visibility
    with pytest.raises(ValueError, match=r"culling='co-slam' is not one of \['ddnerf', 'nice-sl"):
        mapping.GroundTruth(SCENE, views, owner, 100, 0, culling="co-slam")
    assert sorted(CULLING) == ["ddnerf", "nice-slam"]
