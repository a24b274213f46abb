"""Generated apartments: mesh against depth, clearance, exploration, determinism, refusals."""

import json
from dataclasses import asdict

import numpy as np
import pytest
import torch
import trimesh

from ddnerf.data import camera_rays
from ddnerf.data.readers.replica import load_replica
from ddnerf.data.scenes.apartment import (
    ApartmentConfig,
    build_apartment,
    generate_apartment,
    read_apartment_scene,
)
from ddnerf.data.views import DatasetError

SMALL = ApartmentConfig(scene_seed=1, resolution=24, frames=4)  # 24 x 18


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return generate_apartment(tmp_path_factory.mktemp("apartment") / "apt", SMALL)


@pytest.fixture(scope="module")
def frames(scene):
    """Every frame in sequence order: (poses [N, 4, 4], depths [N, H, W], intrinsics [4])."""
    train, test = load_replica(scene, hold_every=2)
    order = np.argsort(test.names + train.names)
    poses = np.concatenate([test.poses, train.poses])[order]
    depths = np.concatenate([test.depths, train.depths])[order]
    return poses, depths, train.intrinsics[0]


def _triangles_hit(tri: np.ndarray, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Ray parameter t [M] of rays o + t d on the nearest of triangles [T, 3, 3], inf on a miss
    (Möller–Trumbore).

    For a triangle (a, b, c) with e1 = b − a, e2 = c − a, p = d × e2, det = e1·p, s = o − a:
    u = s·p / det, q = s × e1, v = d·q / det, t = e2·q / det; a hit needs u, v ≥ 0, u + v ≤ 1.
    """
    a, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    s = origin - a  # one origin for every ray
    q = np.cross(s, e1)
    t_num = np.einsum("ij,ij->i", e2, q)
    best = np.full(len(dirs), np.inf)
    for start in range(0, len(dirs), 16):
        d = dirs[start : start + 16, None, :]
        p = np.cross(d, e2)
        det = np.einsum("rij,ij->ri", p, e1)
        ok = np.abs(det) > 1e-12
        inv = 1.0 / np.where(ok, det, 1.0)
        u = np.einsum("rij,ij->ri", p, s) * inv
        v = (d * q).sum(-1) * inv
        t = t_num * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
        best[start : start + 16] = np.where(hit, t, np.inf).min(-1)
    return best


def _mesh_depth(mesh: trimesh.Trimesh, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Nearest ray parameter t [M] on the mesh: per connected part (a primitive), only the rays
    that meet its bounding box (slab test) are tested against its triangles."""
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, len(mesh.faces))
    best = np.full(len(dirs), np.inf)
    safe = np.where(np.abs(dirs) < 1e-12, 1e-12, dirs)
    for part in np.unique(labels):
        tri = mesh.triangles[labels == part]
        lo, hi = tri.reshape(-1, 3).min(0) - 1e-6, tri.reshape(-1, 3).max(0) + 1e-6
        ta, tb = (lo - origin) / safe, (hi - origin) / safe
        near, far = np.minimum(ta, tb).max(-1), np.maximum(ta, tb).min(-1)
        rays = np.flatnonzero((near <= far) & (far > 0) & (near < best))
        if len(rays):
            best[rays] = np.minimum(best[rays], _triangles_hit(tri, origin, dirs[rays]))
    return best


def _in_view(mesh: trimesh.Trimesh, pose: np.ndarray, k: np.ndarray, h: int, w: int):
    """The mesh without the triangles wholly outside one side of the view frustum (or behind
    the camera): camera coordinates q = Rᵀ (x − t) see |q_x| ≤ (c_x / f_x) (−q_z), ..."""
    q = (mesh.vertices - pose[:3, 3]) @ pose[:3, :3]
    depth = -q[:, 2]
    outside = [
        depth <= 0,
        q[:, 0] > depth * (w - k[2]) / k[0],
        -q[:, 0] > depth * k[2] / k[0],
        q[:, 1] > depth * k[3] / k[1],
        -q[:, 1] > depth * (h - k[3]) / k[1],
    ]
    keep = ~np.any([o[mesh.faces].all(axis=1) for o in outside], axis=0)
    return trimesh.Trimesh(mesh.vertices, mesh.faces[keep], process=False)


def test_ground_truth_mesh_agrees_with_the_depth_maps_within_2mm(scene, frames):
    poses, depths, k = frames
    mesh = trimesh.load(scene / "mesh.ply", process=False)
    h, w = depths.shape[1:]
    agree = []
    for n in (0, 5, 10):  # one frame of each trajectory
        pose = torch.tensor(poses[n], dtype=torch.float64)
        o, d = camera_rays(h, w, tuple(float(x) for x in k), pose)
        part = _in_view(mesh, poses[n].astype(np.float64), k.astype(np.float64), h, w)
        t = _mesh_depth(part, o[0, 0].numpy(), d.reshape(-1, 3).numpy()).reshape(h, w)
        # the camera rays have a z component of -1: t is the z-depth; open sky: no hit, depth 0
        t = np.where(np.isfinite(t), t, 0.0)
        z = depths[n]
        close = np.abs(t - z) < 2e-3
        # elsewhere only on silhouettes of spheres and cylinders (a jump of > 5 cm to a
        # neighbour), where the polygonal mesh and the exact surface may see different objects
        pad = np.pad(z, 1, mode="edge")
        jump = np.max([np.abs(pad[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] - z)
                       for dy in (-1, 0, 1) for dx in (-1, 0, 1)], axis=0)
        assert (close | (jump > 0.05)).all(), n
        agree.append(close.mean())
    assert np.mean(agree) > 0.97, agree


def _distance(point: np.ndarray, prim: dict) -> float:
    """Exact distance from a point to a primitive, worked out per kind (0 inside)."""
    c, size = np.asarray(prim["center"]), prim["size"]
    if prim["kind"] == "box":
        return float(np.linalg.norm(np.maximum(np.abs(point - c) - np.asarray(size), 0.0)))
    if prim["kind"] == "sphere":
        return max(float(np.linalg.norm(point - c)) - size[0], 0.0)
    radial = max(float(np.linalg.norm(point[:2] - c[:2])) - size[0], 0.0)
    return float(np.hypot(radial, max(abs(point[2] - c[2]) - size[1], 0.0)))


def test_every_camera_keeps_its_distance_from_every_surface(scene, frames):
    info = read_apartment_scene(scene)
    assert info["trajectories"] == [[0, 4], [4, 8], [8, 12]]
    for c in frames[0][:, :3, 3]:
        assert min(_distance(c, p) for p in info["primitives"]) >= SMALL.clearance


def test_each_trajectory_explores_every_room_of_its_zone():
    apt = build_apartment(ApartmentConfig(scene_seed=5, frames=60))
    for zone, poses in zip(apt.plan.zones, apt.trajectories):
        xy = poses[:, :2, 3]
        for i in zone:
            x0, y0, x1, y1 = apt.plan.rooms[i]
            inside = (xy[:, 0] > x0) & (xy[:, 0] < x1) & (xy[:, 1] > y0) & (xy[:, 1] < y1)
            assert inside.sum() >= 3, (zone, i)
        # not a circle around one point: the path spans most of the zone's extent
        rooms = np.array([apt.plan.rooms[i] for i in zone])
        extent = rooms[:, 2:].max(0) - rooms[:, :2].min(0)
        assert (np.ptp(xy, axis=0) > 0.5 * extent - 1.0).all()
        yaw = np.unwrap(np.arctan2(-poses[:, 1, 2], -poses[:, 0, 2]))
        assert np.ptp(yaw) > np.pi  # it looks around


def test_same_seed_same_apartment_other_seed_another(scene, tmp_path):
    again = generate_apartment(tmp_path / "again", SMALL)
    for name in ("scene.json", "traj.txt", "results/depth000007.png", "results/frame000003.jpg"):
        assert (again / name).read_bytes() == (scene / name).read_bytes(), name
    other = build_apartment(ApartmentConfig(scene_seed=2, resolution=24, frames=4))
    mine = build_apartment(SMALL)
    assert other.prims != mine.prims
    assert [p.tolist() for p in mine.trajectories] == [
        p.tolist() for p in build_apartment(SMALL).trajectories
    ]


def test_layout_reuse_and_conflict(scene):
    camera = json.loads((scene / "cam_params.json").read_text())["camera"]
    # 90 degrees: fx = 12 / tan 45 = 12; file principal point (W/2 - 1/2, H/2 - 1/2); mm depth
    assert camera == pytest.approx(
        {"w": 24, "h": 18, "fx": 12.0, "fy": 12.0, "cx": 11.5, "cy": 8.5, "scale": 1000.0}
    )
    assert len((scene / "traj.txt").read_text().splitlines()) == 12
    stamp = (scene / "scene.json").stat().st_mtime_ns
    assert generate_apartment(scene, SMALL) == scene
    assert (scene / "scene.json").stat().st_mtime_ns == stamp
    with pytest.raises(DatasetError, match="not an apartment"):
        generate_apartment(scene, ApartmentConfig(scene_seed=1, resolution=24, frames=5))
    info = read_apartment_scene(scene)
    built = [asdict(p) for p in build_apartment(SMALL).prims]
    assert info["primitives"] == json.loads(json.dumps(built))


@pytest.mark.parametrize(
    "bad, message",
    [
        ({"rooms": 0}, r"^dataset\.rooms=0 must be an integer in 2\.\.6$"),
        ({"rooms": 2, "trajectories": 3}, r"^dataset\.trajectories=3 exceeds rooms=2"),
        ({"outline": "T"}, r"^dataset\.outline='T'"),
        ({"frames": 1}, r"^dataset\.frames=1"),
        ({"size_x": 16.0}, r"^dataset\.size_x=16.0"),
        ({"camera_height": 0.4}, r"^dataset\.camera_height=0.4"),
        ({"resolution": 8}, r"^dataset\.resolution=8 must be an integer >= 16$"),
    ],
)
def test_bad_settings_name_the_field(bad, message):
    with pytest.raises(ValueError, match=message):
        ApartmentConfig(**bad)


@pytest.mark.parametrize(
    "settings, message",
    [
        # a doorway of 2 m with its jambs needs 2.42 m of wall: 6 m holds two such rooms
        (
            {"rooms": 3, "door_width": 2.0, "size_x": 6.0, "size_y": 4.0, "outline": "rect"},
            r"^rooms=3: .*door_width=2\.0",
        ),
        # 0.6 m each side of the camera cannot pass a 0.9 m doorway between the zone's rooms
        (
            {"rooms": 4, "trajectories": 1, "clearance": 0.6, "door_width": 0.9},
            r"^clearance=0\.6: zone 0's rooms .* are not joined",
        ),
    ],
)
def test_unbuildable_apartments_are_refused_before_writing(tmp_path, settings, message):
    with pytest.raises(ValueError, match=message) as err:
        generate_apartment(tmp_path / "apt", ApartmentConfig(**settings))
    assert "\n" not in str(err.value)
    assert list(tmp_path.iterdir()) == []
