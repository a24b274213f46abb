"""Mesh extraction, mesh files and pictures, and mesh metrics on shapes with known answers."""

from __future__ import annotations

import logging
import math
import os

import cv2
import numpy as np
import pytest
import torch
import trimesh

from ddnerf.data.views import Views
from ddnerf.eval.mesh import (
    GREY,
    extract_mesh,
    render_mesh,
    sample_surface,
    save_figure,
    write_mesh,
)
from ddnerf.eval.mesh_metrics import (
    completion_ratio,
    cull,
    mesh_metrics,
    seen_only_by_others,
    visibility,
)

R, VOXEL = 0.5, 0.02
CENTRE = np.array([0.1, -0.2, 0.3])
BOUNDS = np.stack([CENTRE - 0.6, CENTRE + 0.6])


def sphere_sdf(points: torch.Tensor) -> torch.Tensor:
    return (points - torch.as_tensor(CENTRE, dtype=points.dtype)).norm(dim=-1) - R


@pytest.fixture(scope="module")
def sphere() -> trimesh.Trimesh:
    return extract_mesh(sphere_sdf, BOUNDS, VOXEL, color_fn=lambda p: (p + 1.0) / 2.5)


def fibonacci_sphere(count: int, radius: float, centre=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Near-uniform points on a sphere: heights z_i = 1 − (2i + 1)/count are uniform in
    [−1, 1] (Archimedes: equal heights, equal areas), longitudes step by the golden angle."""
    i = np.arange(count)
    z = 1.0 - (2.0 * i + 1.0) / count
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    rho = np.sqrt(1.0 - z**2)
    unit = np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=-1)
    return np.asarray(centre) + radius * unit


# --- extract_mesh -----------------------------------------------------------------------------


def test_sphere_vertices_lie_on_the_sphere(sphere):
    radius = np.linalg.norm(sphere.vertices - CENTRE, axis=1)
    # |x − c| − r is convex, so the linear interpolant along a grid edge lies above it and its
    # zero is never outside the sphere (float32 rounding aside). Inward, a vertex sits on a
    # voxel edge (a chord of length ≤ h), at most about the sagitta h²/(8r) = 1e-4 inside;
    # measured: 9.6e-5. The brief's bound is h/2 = 1e-2.
    assert radius.max() - R < 1e-6
    assert R - radius.min() < 1.05 * VOXEL**2 / (8 * R)
    assert abs(radius.mean() - R) < 1e-4  # measured −3.3e-5
    assert len(sphere.faces) > 20000 and sphere.is_watertight


def defined_normals(mesh: trimesh.Trimesh) -> np.ndarray:
    """Faces whose normal trimesh can compute. Where the sphere passes within float32 rounding
    of a grid point, marching cubes leaves slivers of area ~1e-14 around it (they keep the
    mesh watertight); trimesh gives them a zero normal. Their total area must be negligible."""
    ok = np.linalg.norm(mesh.face_normals, axis=1) > 0.5
    assert mesh.area_faces[~ok].sum() < 1e-9 * mesh.area
    return ok


def test_sphere_normals_point_outward_toward_positive_sdf(sphere):
    outward = np.einsum("ij,ij->i", sphere.face_normals, sphere.triangles_center - CENTRE)
    assert (outward[defined_normals(sphere)] > 0).all()


def test_inverted_sdf_gives_inward_normals():
    # Positive inside: free space is inside, so normals must point to the centre.
    mesh = extract_mesh(lambda p: -sphere_sdf(p), BOUNDS, VOXEL)
    inward = np.einsum("ij,ij->i", mesh.face_normals, mesh.triangles_center - CENTRE)
    assert len(mesh.faces) > 0 and (inward[defined_normals(mesh)] < 0).all()


def test_vertex_colours_come_from_color_fn(sphere):
    expected = np.round(np.clip((sphere.vertices + 1.0) / 2.5, 0, 1) * 255)
    colors = sphere.visual.vertex_colors
    assert np.abs(colors[:, :3].astype(float) - expected).max() <= 1  # float32 evaluation
    assert (colors[:, 3] == 255).all()


def test_without_color_fn_the_mesh_is_grey():
    mesh = extract_mesh(sphere_sdf, BOUNDS, 0.1)
    assert (mesh.visual.vertex_colors == np.array(GREY, dtype=np.uint8)).all()


def test_grid_covers_bounds_inclusive_and_maps_to_world():
    # A plane z = 0.37 is linear, so marching cubes puts vertices exactly on it. Bounds x 1.0
    # long with voxel 0.3 need ⌈1/0.3⌉ + 1 = 5 samples (spacing 0.25 ≤ 0.3); the mesh spans
    # the whole box from its min to its max corner.
    bounds = np.array([[-1.0, 2.0, 0.1], [0.0, 2.5, 1.1]])
    mesh = extract_mesh(lambda p: p[:, 2] - 0.37, bounds, 0.3)
    np.testing.assert_allclose(mesh.vertices[:, 2], 0.37, atol=1e-6)
    np.testing.assert_allclose(mesh.vertices[:, :2].min(0), bounds[0, :2], atol=1e-9)
    np.testing.assert_allclose(mesh.vertices[:, :2].max(0), bounds[1, :2], atol=1e-9)
    assert (mesh.face_normals[:, 2] > 0.99).all()  # toward z > 0.37, where the SDF is positive
    np.testing.assert_allclose(mesh.area, 1.0 * 0.5, rtol=1e-6)


def test_sdf_is_called_in_chunks_without_gradients():
    sizes = []

    def sdf(p: torch.Tensor) -> torch.Tensor:
        sizes.append(len(p))
        assert not torch.is_grad_enabled() and p.dtype == torch.float32
        return sphere_sdf(p)

    extract_mesh(sdf, BOUNDS, 0.1, chunk=500)  # 13³ = 2197 points
    assert sizes == [500, 500, 500, 500, 197]


def test_no_zero_crossing_gives_empty_mesh_and_warning(caplog):
    with caplog.at_level(logging.WARNING, logger="ddnerf"):
        mesh = extract_mesh(lambda p: torch.ones(len(p)), BOUNDS, 0.1)
    assert len(mesh.vertices) == 0 and len(mesh.faces) == 0
    assert "no zero crossing" in caplog.text


def test_non_finite_sdf_raises():
    def sdf(p: torch.Tensor) -> torch.Tensor:
        d = sphere_sdf(p)
        d[0] = float("nan")
        return d

    with pytest.raises(ValueError, match="non-finite"):
        extract_mesh(sdf, BOUNDS, 0.1)


def test_bad_bounds_raise():
    with pytest.raises(ValueError, match="max must exceed min"):
        extract_mesh(sphere_sdf, np.array([[0, 0, 0], [1, 0, 1.0]]), 0.1)
    with pytest.raises(ValueError, match="voxel_size"):
        extract_mesh(sphere_sdf, BOUNDS, 0.0)


# --- write_mesh, sample_surface ---------------------------------------------------------------


def test_write_mesh_round_trip(sphere, tmp_path):
    path = tmp_path / "new" / "mesh.ply"
    write_mesh(sphere, path)
    back = trimesh.load(path, process=False)
    np.testing.assert_allclose(back.vertices, sphere.vertices, atol=1e-6)
    assert (back.faces == sphere.faces).all()
    assert (back.visual.vertex_colors == sphere.visual.vertex_colors).all()
    assert sorted(p.name for p in path.parent.iterdir()) == ["mesh.ply"]


@pytest.mark.parametrize("broken", ["export", "fsync"])
def test_failed_write_leaves_no_file(sphere, tmp_path, monkeypatch, broken):
    def fail(*args, **kwargs):
        raise OSError("disk full")

    if broken == "export":
        monkeypatch.setattr(trimesh.Trimesh, "export", fail)
    else:  # after the bytes went into the temporary file
        monkeypatch.setattr(os, "fsync", fail)
    with pytest.raises(OSError, match="disk full"):
        write_mesh(sphere, tmp_path / "mesh.ply")
    assert list(tmp_path.iterdir()) == []


def test_sample_surface_is_seeded_uniform_and_on_the_mesh(sphere):
    a = sample_surface(sphere, 5000, seed=3)
    assert a.shape == (5000, 3) and a.dtype == np.float64
    np.testing.assert_array_equal(a, sample_surface(sphere, 5000, seed=3))
    assert not np.array_equal(a, sample_surface(sphere, 5000, seed=4))
    radius = np.linalg.norm(a - CENTRE, axis=1)
    assert (radius <= R + 1e-6).all() and (radius > R - 1e-3).all()  # flat faces: chord depth
    # Area-uniform on a sphere: the height z is uniform in [−r, r] (Archimedes), mean 0 and
    # variance r²/3; with 5000 samples the mean's standard error is r/√(3·5000) ≈ 0.004.
    z = a[:, 2] - CENTRE[2]
    assert abs(z.mean()) < 0.02 and abs(z.var() - R**2 / 3) < 0.01


def test_sample_surface_of_empty_mesh():
    empty = trimesh.Trimesh(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3), dtype=np.int64))
    assert sample_surface(empty, 100, seed=0).shape == (0, 3)


# --- render_mesh, save_figure -----------------------------------------------------------------


@pytest.fixture(scope="module")
def red_ball() -> trimesh.Trimesh:
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    ball.visual.vertex_colors = np.tile([255, 0, 0, 255], (len(ball.vertices), 1))
    return ball


def test_render_mesh_draws_the_sphere_in_the_middle(red_ball):
    img = render_mesh(red_ball, eye=(0, -3, 0), target=(0, 0, 0), size=(320, 240))
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    # The face at the centre faces the eye: |n·l| ≈ 1, so it is full red.
    assert np.abs(img[120, 160].astype(int) - [255, 0, 0]).max() <= 3
    # Limb faces are seen edge-on, darker red: shade 0.35 + 0.65|n·l| < 1.
    row = img[120]
    reds = np.flatnonzero((row[:, 1] < 50) & (row[:, 0] > 50))
    assert row[reds[0], 0] < 200 and row[reds[-1], 0] < 200
    for corner in [(0, 0), (0, -1), (-1, 0), (-1, -1)]:
        assert (img[corner] == 255).all()
    # Apparent radius: focal f = 120 / tan 30° ≈ 207.8 px and the sphere's silhouette has
    # angular radius asin(0.5/3), so its radius is f·tan(asin(1/6)) ≈ 35.1 px.
    assert abs(len(reds) / 2 - 35.1) < 2


def test_render_mesh_is_deterministic_and_drops_what_is_behind(red_ball):
    kwargs = {"eye": (0.3, -2.5, 0.4), "target": (0, 0, 0), "size": (64, 48)}
    a, b = render_mesh(red_ball, **kwargs), render_mesh(red_ball, **kwargs)
    np.testing.assert_array_equal(a, b)
    behind = render_mesh(red_ball, eye=(0, -3, 0), target=(0, -6, 0), size=(64, 48))
    assert (behind == 255).all()


def test_render_empty_mesh_is_background():
    empty = trimesh.Trimesh(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3), dtype=np.int64))
    img = render_mesh(empty, eye=(0, -3, 0), target=(0, 0, 0), size=(40, 30), background=(0, 0, 0))
    assert img.shape == (30, 40, 3) and (img == 0).all()


def test_save_figure_writes_a_png_grid(tmp_path):
    black = np.zeros((30, 40, 3), dtype=np.uint8)
    path = tmp_path / "figs" / "meshes.png"
    save_figure([("gt", black), ("agent 0", black), ("agent 1", black)], path, columns=2)
    img = cv2.imread(str(path))
    assert img is not None and img.shape[1] > img.shape[0]  # 2 columns of 4:3 panels, 2 rows
    assert sorted(p.name for p in path.parent.iterdir()) == ["meshes.png"]


def test_save_figure_failure_leaves_no_file(tmp_path, monkeypatch):
    def fail(fd):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", fail)
    with pytest.raises(OSError):
        save_figure([("gt", np.zeros((3, 4, 3), np.uint8))], tmp_path / "a.png", columns=1)
    assert list(tmp_path.iterdir()) == []


# --- mesh metrics -----------------------------------------------------------------------------

N_SPHERE = 100_000


def test_concentric_spheres_are_s_apart():
    # The nearest point of a concentric sphere is straight out along the radius, distance s;
    # a finite sample only adds ~ρ²/(2s) for a sample spacing ρ ≈ 0.003 (≈ 1e-4 m).
    s = 0.05
    pred = fibonacci_sphere(N_SPHERE, R)
    gt = fibonacci_sphere(N_SPHERE, R + s)
    m = mesh_metrics(pred, gt, threshold=0.01)
    assert m["accuracy_cm"] == pytest.approx(100 * s, abs=0.02)
    assert m["completion_cm"] == pytest.approx(100 * s, abs=0.02)
    assert m["chamfer_l1_cm"] == pytest.approx(100 * s, abs=0.02)
    assert m["precision"] == m["recall"] == m["fscore"] == 0.0  # s = 5 cm > τ = 1 cm


def test_shifted_sphere_mean_distance_is_half_the_shift():
    # A point p = c + r n of the sphere, against the sphere moved by s e, lies at distance
    # | |r n − s e| − r | = s |n·e| + O(s²/r), and the O(s²/r) term cancels between n and −n,
    # leaving O(s³/r²). Area-uniform on a sphere, cos θ = n·e is uniform on [−1, 1], so
    # E|cos θ| = ∫₀¹ u du = 1/2: the mean distance is s/2 in both directions.
    s = 0.05
    pred = fibonacci_sphere(N_SPHERE, R)
    gt = fibonacci_sphere(N_SPHERE, R, centre=(0.0, 0.0, s))
    m = mesh_metrics(pred, gt)
    assert m["accuracy_cm"] == pytest.approx(100 * s / 2, rel=0.02)
    assert m["completion_cm"] == pytest.approx(100 * s / 2, rel=0.02)


def plane_patch(spacing: float = 0.01, z: float = 0.0) -> np.ndarray:
    g = np.arange(0.0, 1.0 + 1e-9, spacing)
    x, y = np.meshgrid(g, g, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=-1)


def test_plane_patch_shifted_along_its_normal():
    # The same samples moved by s along z: each point's nearest is the one straight across
    # (distance s; the next is √(s² + 0.01²) away), so every distance is exactly s.
    s = 0.02
    pred, gt = plane_patch(), plane_patch(z=s)
    m = mesh_metrics(pred, gt, threshold=0.05)
    assert m["accuracy_cm"] == pytest.approx(2.0) and m["completion_cm"] == pytest.approx(2.0)
    assert m["completion_ratio"] == m["precision"] == m["fscore"] == 100.0
    below = mesh_metrics(pred, gt, threshold=0.9 * s)
    assert below["completion_ratio"] == below["precision"] == below["fscore"] == 0.0
    above = mesh_metrics(pred, gt, threshold=1.1 * s)
    assert above["completion_ratio"] == above["recall"] == above["fscore"] == 100.0
    assert completion_ratio(pred, gt, 0.9 * s) == 0.0
    assert completion_ratio(pred, gt, 1.1 * s) == 100.0


def test_fscore_of_partial_overlap():
    # Pred is the gt samples with x ≤ 0.5 (51 of the 101 columns): every pred point is on gt
    # (precision 100 %), and since τ is below the 0.01 spacing, only those 51 columns of gt
    # have a pred point within τ (recall 51/101).
    gt = plane_patch()
    pred = gt[gt[:, 0] <= 0.5 + 1e-9]
    m = mesh_metrics(pred, gt, threshold=0.005)
    recall = 100.0 * 51 / 101
    assert m["precision"] == 100.0 and m["recall"] == pytest.approx(recall)
    assert m["fscore"] == pytest.approx(2 * 100.0 * recall / (100.0 + recall))


def test_identical_point_sets():
    pts = fibonacci_sphere(2000, R)
    m = mesh_metrics(pts, pts)
    assert m["accuracy_cm"] == m["completion_cm"] == m["chamfer_l1_cm"] == 0.0
    assert m["precision"] == m["recall"] == m["fscore"] == m["completion_ratio"] == 100.0


def test_empty_sets():
    gt = plane_patch(0.1)
    m = mesh_metrics(np.zeros((0, 3)), gt)
    assert m["accuracy_cm"] == m["completion_cm"] == m["chamfer_l1_cm"] == math.inf
    assert m["precision"] == m["recall"] == m["fscore"] == m["completion_ratio"] == 0.0
    with pytest.raises(ValueError, match="gt_points is empty"):
        mesh_metrics(gt, np.zeros((0, 3)))
    assert math.isnan(completion_ratio(gt, np.zeros((0, 3)), 0.05))
    assert completion_ratio(np.zeros((0, 3)), gt, 0.05) == 0.0


# --- visibility -------------------------------------------------------------------------------

W, H, F = 8, 6, 4.0  # c = (4, 3): u′ = 4 + 4 q_x/d, v′ = 3 − 4 q_y/d


@pytest.fixture
def two_cameras() -> Views:
    """Camera 0 at the origin looking down −z; camera 1 at the origin turned 90° about y,
    looking down −x (its axes: x → −z, y → y, z → +x). Each sees a wall at z-depth 2, except
    that camera 0 has no measurement at pixel (u=0, v=0) and a nearer obstacle (depth 1) at
    pixel (u=5, v=1)."""
    turn = np.eye(4, dtype=np.float32)
    turn[:3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]
    depths = np.full((2, H, W), 2.0, dtype=np.float32)
    depths[0, 0, 0] = 0.0
    depths[0, 1, 5] = 1.0
    return Views(
        images=np.zeros((2, H, W, 3), np.float32),
        poses=np.stack([np.eye(4, dtype=np.float32), turn]),
        focal=F, height=H, width=W, near=0.1, far=5.0, names=["a", "b"], depths=depths,
    )


def test_visibility_on_a_wall(two_cameras):
    points = np.array(
        [
            [0.0, 0.0, -2.0],  # cam 0 centre pixel, on its wall; cam 1: d = 0 → not in front
            [0.0, 0.0, -2.04],  # just behind the wall, within tolerance 0.05
            [0.0, 0.0, -2.1],  # behind the wall
            [0.0, 0.0, -1.5],  # in front of the wall
            [3.0, 0.0, -2.0],  # cam 0: u′ = 4 + 4·3/2 = 10 ≥ W, outside the image
            [0.5, 0.3, 2.0],  # behind cam 0 (d = −2), though u′ = 4 − 1 = 3 is inside
            [-1.75, 1.25, -2.0],  # cam 0: u′ = 0.5, v′ = 0.5 → pixel (0, 0), no measurement
            [0.75, 1.0, -2.0],  # cam 0: u′ = 5.5, v′ = 1 → pixel (5, 1), obstacle at depth 1
            [0.75, 0.9, -2.0],  # cam 0: v′ = 1.2 → pixel (5, 1) as well
            # cam 0: v′ = 0.2 → pixel (5, 0), wall at 2, nearer row 0's centres than the
            # obstacle's row (at v′ = 0.8 the depth on its ray would be 1/(0.7/2 + 0.3/1))
            [0.75, 1.4, -2.0],
            # cam 1: q = (−z, y, x) = (−0.4, 0.5, −2): d = 2, u′ = 3.2, v′ = 2 → pixel (3, 2)
            [-2.0, 0.5, 0.4],
            [-2.0, 0.0, 0.0],  # cam 1 centre; cam 0: d = 0
            # cam 0: 0.04 behind the wall in z-depth, but u′ = 7.92 so the ray is
            # √(1 + 0.98²) = 1.40 long per unit of z-depth: 0.056 behind along it
            [2.0, 0.0, -2.04],
        ]
    )
    expected = np.array(
        [
            [True, False],
            [True, False],
            [False, False],
            [True, False],
            [False, False],
            [False, False],
            [False, False],
            [False, False],
            [False, False],
            [True, False],
            [False, True],
            [False, True],
            [False, False],
        ]
    )
    np.testing.assert_array_equal(visibility(points, two_cameras, tolerance=0.05), expected)
    np.testing.assert_array_equal(cull(points, two_cameras, 0.05), points[expected.any(1)])


def test_the_back_of_a_thin_wall_seen_at_a_grazing_angle_is_hidden():
    """A 6 cm wall along the camera's line of sight: its front face at x = 0.5 is seen from
    z-depth 1 to 4, its back face at x = 0.56 never. At 80 px and 90° a pixel's centre ray hits
    the front face up to a few cm of z-depth nearer than a back-face point projecting into the
    same pixel, within a 3 cm z-depth slack: the pixel centre's depth lets it through."""
    width, height, f = 80, 60, 40.0
    rows, cols = np.mgrid[0:height, 0:width] + 0.5
    x_per_depth = (cols - 40.0) / f  # camera looking down -z: a ray's x per unit z-depth
    depth = np.where(x_per_depth > 0, 0.5 / np.maximum(x_per_depth, 1e-9), 0.0)
    depth = np.where((depth > 1.0) & (depth < 4.0), depth, 0.0).astype(np.float32)
    views = Views(
        images=np.zeros((1, height, width, 3), np.float32), poses=np.eye(4, dtype=np.float32)[None],
        focal=f, height=height, width=width, near=0.1, far=5.0, names=["a"], depths=depth[None],
    )
    z = -np.linspace(1.2, 3.5, 200)  # the four pixels around each projection measured
    front = np.stack([np.full_like(z, 0.5), np.zeros_like(z), z], axis=1)
    back = front + [0.06, 0.0, 0.0]
    assert visibility(front, views, 0.03).all()
    assert not visibility(back, views, 0.03).any()


def test_visibility_needs_depths(two_cameras):
    two_cameras.depths = None
    with pytest.raises(ValueError, match="depth maps"):
        visibility(np.zeros((1, 3)), two_cameras, 0.05)


def test_seen_only_by_others():
    visible = np.array(
        [
            [True, False, False],  # only agent 0's view
            [False, True, False],  # only agent 1's view
            [True, True, False],  # both
            [False, False, False],  # nobody
            [False, False, True],  # agent 1's other view
        ]
    )
    owner = np.array([0, 1, 1])
    np.testing.assert_array_equal(
        seen_only_by_others(visible, owner, 0), [False, True, False, False, True]
    )
    np.testing.assert_array_equal(
        seen_only_by_others(visible, owner, 1), [True, False, False, False, False]
    )
    with pytest.raises(ValueError, match="owner"):
        seen_only_by_others(visible, owner[:2], 0)
