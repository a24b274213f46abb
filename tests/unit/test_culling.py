"""Mesh culling protocols: ddnerf's visibility against the depth maps, NICE-SLAM's frustum."""

import numpy as np
import pytest
import trimesh

from ddnerf.data.views import Views
from ddnerf.eval import mapping
from ddnerf.eval.mesh_metrics import (
    CULLING,
    culled_points,
    frustum_culled,
    in_any_frustum,
    measured_depth,
    project,
    visibility,
)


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


def random_cameras(n: int, rng: np.random.Generator) -> Views:
    """n 24 x 18 cameras at random poses inside a 4 m box, with blocky depth maps (0 for
    pixels that measured nothing) that put steps between neighbouring pixels."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    for k in range(n):
        q, r = np.linalg.qr(rng.normal(size=(3, 3)))
        poses[k, :3, :3] = q * np.sign(np.diag(r)) * np.sign(np.linalg.det(q))
        poses[k, :3, 3] = rng.uniform(-2.0, 2.0, 3)
    blocks = rng.uniform(0.5, 4.0, (n, 6, 8)) * (rng.random((n, 6, 8)) > 0.15)
    depths = np.repeat(np.repeat(blocks, 3, axis=1), 3, axis=2)
    depths *= rng.uniform(0.97, 1.03, depths.shape)
    return Views(
        images=np.zeros((n, 18, 24, 3), np.float32), poses=poses.astype(np.float32),
        focal=12.0, height=18, width=24, near=0.1, far=6.0, names=[f"v{k}" for k in range(n)],
        depths=depths.astype(np.float32),
    )


def visible_one_by_one(points: np.ndarray, views: Views, tolerance: float) -> np.ndarray:
    """``visibility``'s rule applied to every point in every view, with no shortcut."""
    out = np.zeros((len(points), len(views)), dtype=bool)
    for n in range(len(views)):
        uv, depth = project(points, views, n)
        fx, fy, cx, cy = views.camera(n)
        for p in range(len(points)):
            (u, v), d = uv[p], depth[p]
            if d > 0 and 0 <= u < views.width and 0 <= v < views.height:
                measured = measured_depth(views.depths[n], uv[p : p + 1])[0]
                ray = np.sqrt(1.0 + ((u - cx) / fx) ** 2 + ((v - cy) / fy) ** 2)
                out[p, n] = measured > 0 and (d - measured) * ray <= tolerance
    return out


def test_visibility_skips_only_points_that_cannot_pass():
    """The block and 3×3-pixel shortcuts give the answer of testing every point in every view,
    for points anywhere in the box and points on (or just behind) what each view measured."""
    rng = np.random.default_rng(0)
    views = random_cameras(6, rng)
    anywhere = rng.uniform(-3.0, 3.0, (600, 3))
    on_surfaces = []
    for n in range(len(views)):  # pixels' measured points, pushed up to 5 cm along the ray
        v, u = rng.integers(0, 18, 120), rng.integers(0, 24, 120)
        uv = np.stack([u + rng.random(120), v + rng.random(120)], axis=-1)
        fx, fy, cx, cy = views.camera(n)
        d = views.depths[n][v, u] + rng.uniform(-0.05, 0.05, 120)
        q = np.stack([(uv[:, 0] - cx) / fx * d, -(uv[:, 1] - cy) / fy * d, -d], axis=-1)
        on_surfaces.append(q @ views.poses[n, :3, :3].T + views.poses[n, :3, 3])
    points = np.concatenate([anywhere, *on_surfaces])
    expected = visible_one_by_one(points, views, 0.03)
    assert 0.05 < expected.any(axis=1).mean() < 0.95  # both answers are common
    np.testing.assert_array_equal(visibility(points, views, 0.03), expected)
    groups = np.array([0, 0, 1, 2, 2, 2])  # a column per group: any of its views
    by_group = visibility(points, views, 0.03, groups)
    for g in range(3):
        np.testing.assert_array_equal(by_group[:, g], expected[:, groups == g].any(axis=1))
    with pytest.raises(ValueError, match="groups"):
        visibility(points, views, 0.03, groups[:5])


def test_surface_samples_follow_the_area():
    """1 500 points per square metre between 200 000 and 2 000 000: a 10 m square (100 m²)
    gets the minimum, a 25 m one (625 m²) 937 500, a 100 m one the maximum."""
    assert mapping.surface_samples(square(0.0, 5.0)) == 200_000
    assert mapping.surface_samples(square(0.0, 12.5)) == 937_500
    assert mapping.surface_samples(square(0.0, 50.0)) == 2_000_000
