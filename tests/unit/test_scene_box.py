"""The scene box from the cameras (``data.scene_box``) and the fast field over it."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from ddnerf.config import to_config
from ddnerf.data.cameras import look_at, spiral_poses
from ddnerf.data.scene_box import frustum_points, scene_box
from ddnerf.data.views import Views
from ddnerf.models import FastFieldConfig, build_model

SIZE, FOCAL = 40, 50.0  # half field of view atan(20 / 50) = 0.381 rad


def views_of(poses: np.ndarray, near: float = 2.0, far: float = 6.0, ndc: bool = False) -> Views:
    n = len(poses)
    return Views(
        images=np.zeros((n, SIZE, SIZE, 3), np.float32), poses=poses.astype(np.float32),
        focal=FOCAL, height=SIZE, width=SIZE, near=near, far=far,
        names=[f"v{i}" for i in range(n)], ndc=ndc,
    )


def moved(poses: np.ndarray, scale: float, shift: np.ndarray) -> np.ndarray:
    """The same cameras in other units: centres ``scale · c + shift``, same orientations."""
    out = poses.copy()
    out[:, :3, 3] = scale * poses[:, :3, 3] + shift
    return out


def forward_poses(n: int) -> np.ndarray:
    """Cameras on a small patch of the plane z = 0, all looking down −z (forward-facing)."""
    rng = np.random.default_rng(0)
    poses = np.repeat(np.eye(4)[None], n, axis=0)
    poses[:, :2, 3] = rng.uniform(-0.3, 0.3, (n, 2))
    return poses


def test_cameras_around_an_object_give_the_cube_that_fills_their_views():
    """Cameras at radius 4 looking at (1, −2, 0.5): the box is centred there, with a half-side
    of 1.1 · 4 · sin(atan(20 / 50))."""
    target = np.array([1.0, -2.0, 0.5])
    views = views_of(moved(spiral_poses(30, seed=0), 1.0, target))
    box, rule = scene_box(views)
    assert rule == "focus"
    np.testing.assert_allclose(box.mean(0), target, atol=1e-4)
    half = 1.1 * 4.0 * math.sin(math.atan(SIZE / 2 / FOCAL))
    np.testing.assert_allclose(0.5 * (box[1] - box[0]), [half] * 3, rtol=1e-4)


@pytest.mark.parametrize("poses", [spiral_poses(30, seed=1), forward_poses(12)])
@pytest.mark.parametrize("scale, shift", [(0.1, [0.0, 0.0, 0.0]), (7.5, [30.0, -4.0, 2.0])])
def test_the_box_moves_and_scales_with_the_cameras(poses, scale, shift):
    """The rule has no units: cameras (and near, far) in other units give the same box in
    those units, under either rule."""
    shift = np.asarray(shift)
    box, rule = scene_box(views_of(poses))
    other, other_rule = scene_box(views_of(moved(poses, scale, shift), 2.0 * scale, 6.0 * scale))
    assert other_rule == rule
    np.testing.assert_allclose(other, scale * box + shift, rtol=1e-4, atol=1e-4 * scale)


def test_forward_facing_cameras_get_the_box_of_everything_they_can_sample():
    views = views_of(forward_poses(12), near=1.0, far=5.0)
    box, rule = scene_box(views)
    assert rule == "frustum"
    points = frustum_points(views)
    assert (points >= box[0] - 1e-5).all() and (points <= box[1] + 1e-5).all()
    side = box[1] - box[0]
    np.testing.assert_allclose(side, side[0], rtol=1e-6)  # a cube
    assert box[:, 2].mean() == pytest.approx(-3.0, abs=1e-5)  # midway between near and far


def test_ndc_views_get_the_cube_around_their_ndc_frustums():
    """One camera: NDC's own [−1, 1]³ (the near plane to infinity); cameras beside it see
    past its frustum's sides in NDC, and the box grows to hold what they see."""
    box, rule = scene_box(views_of(np.eye(4)[None], near=0.0, far=1.0, ndc=True))
    assert rule == "ndc"
    np.testing.assert_allclose(box, [[-1.0] * 3, [1.0] * 3], atol=1e-5)
    wide, _ = scene_box(views_of(forward_poses(6), near=0.0, far=1.0, ndc=True))
    assert (wide[0, :2] < -1.01).all() and (wide[1, :2] > 1.01).all()


def test_cameras_looking_away_from_each_other_do_not_take_a_focus():
    """Cameras near the origin looking outward (a robot turning on the spot): their axes meet
    behind them, so the frustum rule applies."""
    azimuth = np.linspace(0.0, 2.0 * np.pi, 8, endpoint=False)
    eyes = 0.1 * np.stack([np.cos(azimuth), np.sin(azimuth), np.zeros(8)], axis=1)
    outward = np.stack([look_at(e) for e in eyes])  # each looks at the origin ...
    outward[:, :3, 0] *= -1  # ... turned around: x and z flipped, still right-handed
    outward[:, :3, 2] *= -1
    _, rule = scene_box(views_of(outward, near=0.5, far=4.0))
    assert rule == "frustum"


def test_no_views_is_refused_in_one_line():
    with pytest.raises(ValueError, match="no training views"):
        scene_box(views_of(np.zeros((0, 4, 4))))


def test_lego_gets_the_box_it_is_usually_given_by_hand():
    from ddnerf.data.readers.blender import load_blender

    default = Path(__file__).resolve().parents[3] / "shared" / "data"
    root = Path(os.environ.get("DDNERF_DATA", default)) / "nerf_synthetic" / "lego"
    if not (root / "transforms_train.json").is_file():
        pytest.skip(f"lego not found at {root} (set DDNERF_DATA)")
    box, rule = scene_box(load_blender(root, "train", downscale=8))
    assert rule == "focus"
    np.testing.assert_allclose(box.mean(0), 0.0, atol=0.05)
    assert 0.5 * (box[1, 0] - box[0, 0]) == pytest.approx(1.5, abs=0.02)


FAST = FastFieldConfig(
    name="fast", kind="hashgrid", width=16, dir_freqs=2, n_coarse=32,
    hash_levels=4, hash_log2_table=10, hash_base_res=4, hash_max_res=32, geo_features=7,
    occ_resolution=8, occ_every=4,
)


def test_the_fast_field_is_the_same_field_in_other_units():
    """Two fields with the same weights over a box and over that box scaled by 5 and shifted:
    the same features and a fifth of the density (per scene unit) at corresponding points, so
    the same opacities along the same rays, and the same cells skipped."""
    torch.manual_seed(0)
    box = torch.tensor([[-1.5] * 3, [1.5] * 3])
    shift = torch.tensor([10.0, -3.0, 2.0])
    a = build_model(FAST, box).coarse
    torch.manual_seed(0)
    b = build_model(FAST, 5.0 * box + shift).coarse
    x = torch.rand(500, 3) * 3.6 - 1.8  # some outside the box
    sigma_a, geo_a = a.features(x)
    sigma_b, geo_b = b.features(5.0 * x + shift)
    torch.testing.assert_close(sigma_b, sigma_a / 5.0, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(geo_b, geo_a, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(b.unit(5.0 * x + shift), a.unit(x), rtol=1e-5, atol=1e-5)
    torch.manual_seed(1)
    a.occupancy.update(a.box_density)
    torch.manual_seed(1)
    b.occupancy.update(b.box_density)
    torch.testing.assert_close(b.occupancy.density, a.occupancy.density, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(b.occupancy.cutoff, a.occupancy.cutoff, rtol=1e-4, atol=1e-6)
    assert (b.occupied(5.0 * x + shift) == a.occupied(x)).all()


def test_model_bound_picks_the_box_over_the_cameras():
    """``model.bound`` set: [−bound, bound]³ whatever the task derived; null: the task's box."""
    task_box = torch.tensor([[0.0, 1.0, 2.0], [4.0, 5.0, 6.0]])
    fixed = build_model(FastFieldConfig(**{**FAST.__dict__, "bound": 2.0}), task_box).coarse
    torch.testing.assert_close(fixed.bounds, torch.tensor([[-2.0] * 3, [2.0] * 3]))
    derived = build_model(FAST, task_box).coarse
    torch.testing.assert_close(derived.bounds, task_box)
    assert "coarse.bounds" in build_model(FAST, task_box).state_dict()  # checkpoints keep it


@pytest.mark.parametrize("bad", [0, -1.0, "inf"])
def test_a_bad_bound_is_refused_naming_it(bad):
    with pytest.raises(ValueError, match="model.bound"):
        to_config({"model": {"kind": "hashgrid", "bound": float(bad)}})


def test_every_agent_derives_the_same_box_from_every_training_camera():
    """Each agent holds a third of the views (agent 0 the near cameras, the others cameras
    twice as far) but builds its field over the box of all of them; with ``model.bound`` set,
    over that box instead."""
    from ddnerf.tasks import Partition
    from ddnerf.tasks.radiance import RadianceTask

    poses = spiral_poses(30, seed=2)
    poses[10:, :3, 3] *= 2.0
    train = views_of(poses, far=12.0)
    parts = [np.arange(10 * i, 10 * i + 10) for i in range(3)]
    cfg = to_config({"model": {"kind": "hashgrid", "name": "fast"}})
    boxes = []
    for rank in range(3):
        task = RadianceTask(cfg, rank)
        task.prepare(train, Partition.of(parts, rank), Path("."))
        boxes.append(task.bounds)
    torch.testing.assert_close(boxes[1], boxes[0])
    torch.testing.assert_close(boxes[2], boxes[0])
    torch.testing.assert_close(boxes[0], torch.from_numpy(scene_box(train)[0]))
    own = torch.from_numpy(scene_box(train.subset(parts[0]))[0])
    assert not torch.allclose(own, boxes[0])
    fixed = RadianceTask(to_config({"model": {"kind": "hashgrid", "bound": 1.5}}), 0)
    fixed.prepare(train, Partition.of(parts), Path("."))
    assert fixed.bounds is None  # the field's own [-1.5, 1.5]^3


# --- space beyond the box: contraction and the samples that go with it


def test_contraction_keeps_the_box_and_folds_everything_else_into_a_shell():
    from ddnerf.models.fast import contract, uncontract

    gen = torch.Generator().manual_seed(0)
    u = torch.randn(4000, 3, generator=gen) * torch.logspace(-1, 3, 4000)[:, None]
    v = contract(u)
    n_u, n_v = u.abs().amax(-1), v.abs().amax(-1)
    inside = n_u <= 1.0
    torch.testing.assert_close(v[inside], 0.5 * u[inside])  # the box: linear, in [-1/2, 1/2]^3
    assert (n_v[~inside] > 0.5).all() and (n_v < 1.0).all()  # the rest: the shell, never out
    assert (torch.diff(n_v[n_u.argsort()]) >= -1e-6).all()  # farther stays farther
    torch.testing.assert_close(uncontract(v[n_u < 100]), u[n_u < 100], rtol=1e-4, atol=1e-5)
    edge = torch.tensor([[1.0, 0.3, -0.2]])  # continuous across the box's face
    torch.testing.assert_close(contract(edge * (1 + 1e-6)), contract(edge), atol=1e-5, rtol=0)


def test_contracted_samples_are_linear_in_the_box_and_sparser_away_from_it():
    from ddnerf.rendering.sampling import box_span, contracted_samples, unwarp_depth, warp_depth

    bounds = torch.tensor([[-1.0] * 3, [1.0] * 3])
    origins = torch.tensor([[0.0, 0.0, -4.0], [0.0, -5.0, 0.0]])
    dirs = torch.tensor([[0.0, 0.0, 1.0], [0.1, 1.0, 0.0]])
    t = contracted_samples(origins, dirs, 0.1, 100.0, 64, bounds)
    assert (torch.diff(t, dim=-1) > 0).all() and (t >= 0.1).all() and (t <= 100.0).all()
    t_in, t_out = box_span(origins, dirs, bounds)
    torch.testing.assert_close(t_in, torch.tensor([3.0, 4.0]))
    for row, a, b in zip(t, t_in, t_out):
        step = torch.diff(row)
        inside = (row[:-1] >= a) & (row[1:] <= b)
        torch.testing.assert_close(step[inside], step[inside][:1].expand(int(inside.sum())))
        assert inside.sum() > 64 * 2 / 99.9 * 5  # far more than a uniform spacing's share
        assert step[~inside].max() > 10 * step[inside][0]  # sparse far away
    g = torch.linspace(0.0, 20.0, 50)
    a, b = torch.tensor(3.0), torch.tensor(5.0)
    torch.testing.assert_close(unwarp_depth(warp_depth(g, a, b, 1.0), a, b, 1.0), g, rtol=1e-4,
                               atol=1e-4)


def test_the_far_plane_decides_whether_space_beyond_the_box_is_contracted():
    from ddnerf.data.scene_box import reaches_beyond

    poses = spiral_poses(30, seed=0)
    box, _ = scene_box(views_of(poses, 2.0, 6.0))
    assert not reaches_beyond(views_of(poses, 2.0, 6.0), box)  # lego-like: the object alone
    capture = views_of(poses, 0.1, 100.0)  # a capture whose background goes on and on
    assert reaches_beyond(capture, scene_box(capture)[0])
    ndc = views_of(forward_poses(4), 0.0, 1.0, ndc=True)
    assert not reaches_beyond(ndc, scene_box(ndc)[0])


def test_the_task_decides_contraction_unless_model_contract_says():
    from ddnerf.tasks import Partition
    from ddnerf.tasks.radiance import RadianceTask

    train = views_of(spiral_poses(30, seed=0), 0.1, 100.0)
    parts = [np.arange(i, 30, 3) for i in range(3)]
    decided = {}
    for setting in (None, False, True):
        model = {"kind": "hashgrid", "name": "fast", "contract": setting}
        task = RadianceTask(to_config({"model": model}), 0)
        task.prepare(train, Partition.of(parts), Path("."))
        decided[setting] = task.contract
    assert decided == {None: True, False: False, True: True}


def test_a_contracted_field_has_density_beyond_its_box_and_a_checkpoint_keeps_it():
    box = torch.tensor([[-1.0] * 3, [1.0] * 3])
    torch.manual_seed(0)
    field = build_model(FAST, box, contract=True).coarse
    far = torch.tensor([[30.0, 0.0, 0.0], [0.0, -200.0, 5.0]])
    assert field.occupied(far).all() and (field.density(far) > 0).all()
    torch.manual_seed(0)
    plain = build_model(FAST, box).coarse
    assert not plain.occupied(far).any()
    field.occupancy.update(field.box_density)  # measured where each contracted cell really is
    u = field.occupancy.cell_centers()[:5]
    from ddnerf.models.fast import uncontract

    x = field.center + field.half * uncontract(u)
    torch.testing.assert_close(field.unit(x), u, rtol=1e-4, atol=1e-5)
    plain.load_state_dict(field.state_dict())
    assert plain.contract and plain.occupied(far).all()


def test_the_occupancy_grid_weighs_density_beyond_the_box_by_the_depth_a_sample_stands_for():
    """Beyond a contracted box a step in contracted coordinates covers r² times the depth it
    covers inside, and ``contracted_samples`` are spaced to match: the grid measures σ times
    that stretch, so a faint background that is opaque along a ray is not skipped."""
    from ddnerf.models.fast import contract, contraction_stretch, uncontract

    u = torch.tensor([[0.3, -0.2, 0.1], [1.5, 0.2, 0.0], [0.0, -4.0, 1.0], [30.0, 2.0, -3.0]])
    v = contract(u)
    n = (2.0 * v).abs().amax(-1)
    h = 1e-4
    radial = (uncontract(0.5 * (2.0 * v) * (n + h)[:, None] / n[:, None]).abs().amax(-1)
              - u.abs().amax(-1)) / h  # d‖u‖∞ / d‖2v‖∞ along the ray from the centre
    torch.testing.assert_close(contraction_stretch(v), radial, rtol=1e-2, atol=1e-3)
    assert contraction_stretch(v)[0] == 1.0 and contraction_stretch(v)[3] > 800.0

    box = torch.tensor([[-1.0] * 3, [1.0] * 3])
    torch.manual_seed(0)
    field = build_model(FAST, box, contract=True).coarse
    with torch.no_grad():  # a field of one faint density: σ·half = 0.05 everywhere
        last = field.density_net[-1]
        last.weight.zero_()
        last.bias.zero_()
        last.bias[0] = math.log(0.05)
    field.occupancy.update(field.box_density, jitter=False)
    centres = field.occupancy.cell_centers()
    stretch = contraction_stretch(centres)
    kept = field.occupancy.occupied(centres)
    assert not kept[stretch < 5.0].any()  # in and near the box: faint, skipped
    assert kept[stretch > 15.0].all()  # far out a sample spans 15 box depths: opaque, kept


def test_ndc_rays_take_the_fast_fields_ndc_sample_count():
    """On NDC views the fast field samples ``n_coarse_ndc`` depths per ray, elsewhere
    ``n_coarse``; a NeRF MLP takes ``n_coarse`` on both."""
    from ddnerf.tasks.radiance import RadianceTask

    ndc = views_of(forward_poses(4), 0.0, 1.0, ndc=True)
    metric = views_of(spiral_poses(8, seed=0), 2.0, 6.0)
    fast = {"kind": "hashgrid", "name": "fast", "n_coarse": 96, "n_coarse_ndc": 40}
    nerf = {"kind": "nerf", "name": "small", "n_coarse": 24}
    counts = {}
    for kind, model in (("fast", fast), ("nerf", nerf)):
        cfg = to_config({"model": model})
        for views in (ndc, metric):
            rendering = RadianceTask(cfg, 0).rendering(build_model(cfg.model), views, train=True)
            counts[kind, views.ndc] = rendering["n_samples"]
    assert counts == {
        ("fast", True): 40, ("fast", False): 96, ("nerf", True): 24, ("nerf", False): 24
    }
    with pytest.raises(ValueError, match="n_coarse_ndc"):
        to_config({"model": {**fast, "n_coarse_ndc": 0}})
