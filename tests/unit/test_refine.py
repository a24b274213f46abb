"""Pose refinement (tasks/refine.py): moved rays, gradients, the gauge, a known offset
recovered, the coarse-to-fine window, and bad settings refused."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import torch

from ddnerf.data.pose_noise import axis_angle, rigid
from ddnerf.data.rays import camera_rays
from ddnerf.eval.trajectory import position_errors, rotation_errors
from ddnerf.models.encoding import PositionalEncoding
from ddnerf.models.fast import FastFieldConfig
from ddnerf.models.hashgrid import HashGrid
from ddnerf.models.sdf import SDFConfig
from ddnerf.tasks.refine import PoseRefiner, frame_start

HALF = torch.tensor([2.0, 1.5, 1.2], dtype=torch.float64)
"""The toy room: the inside of the box [−HALF, HALF]."""


def room_sdf(x: torch.Tensor) -> torch.Tensor:
    """Distance to the nearest wall of the box (positive inside): every direction of motion and
    of turning changes some wall's distance, so a pose is determined by what it sees."""
    return (HALF.to(x) - x.abs()).min(dim=-1).values


def looking_around(n: int) -> np.ndarray:
    """n camera poses near the room's centre, each turned to a different heading."""
    poses = []
    for k in range(n):
        yaw = 2 * math.pi * k / n
        r = axis_angle(np.array([0.0, 0.0, 1.0]), yaw) @ axis_angle(np.array([1.0, 0, 0]), 1.4)
        poses.append(rigid(r, np.array([0.3 * math.cos(yaw), 0.2 * math.sin(yaw), 0.1])))
    return np.stack(poses)


def measured_points(
    poses: np.ndarray, size: int = 12, focal: float = 0.8
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per pose, the ray origins, dirs and depths to the walls (sphere-traced on the exact SDF):
    what a depth camera at the true pose measures (focal length ``focal · size`` pixels)."""
    rays = []
    for pose in torch.from_numpy(poses):
        o, d = camera_rays(size, size, focal * size, pose)
        o, d = o.reshape(-1, 3), d.reshape(-1, 3)
        t = torch.zeros(len(o), dtype=o.dtype)
        for _ in range(60):
            t = t + room_sdf(o + t[:, None] * d) / d.norm(dim=-1)
        rays.append((o, d, t))
    return rays


def test_moved_rays_are_the_rays_of_the_corrected_pose():
    given = looking_around(3)
    refiner = PoseRefiner(given, [(0, 3)], 10, 1e-3, "none", [True]).double()
    with torch.no_grad():
        refiner.corrections.xi.copy_(torch.tensor(np.random.default_rng(0).normal(0, 0.05, (3, 6))))
        refiner.frames[0].xi.copy_(torch.tensor([0.02, -0.01, 0.03, 0.1, 0.0, -0.05]))
    corrected = refiner.poses().detach()
    for k in range(3):
        o, d = camera_rays(4, 5, 3.0, torch.from_numpy(given[k]))
        o2, d2 = refiner.move(o.reshape(-1, 3), d.reshape(-1, 3), torch.full((20,), k))
        o_ref, d_ref = camera_rays(4, 5, 3.0, corrected[k])
        torch.testing.assert_close(o2, o_ref.reshape(-1, 3))
        torch.testing.assert_close(d2, d_ref.reshape(-1, 3))
    # a correction of pure rotation turns its camera in place: the centre does not move
    turn = PoseRefiner(given, [(0, 3)], 10, 1e-3, "none", [False]).double()
    with torch.no_grad():
        turn.corrections.xi[1, :3] = torch.tensor([0.1, -0.2, 0.05])
    np.testing.assert_allclose(turn.refined()[1, :3, 3], given[1, :3, 3], atol=1e-6)
    assert not np.allclose(turn.refined()[1, :3, :3], given[1, :3, :3])


def test_pose_gradients_match_finite_differences():
    given = looking_around(2)
    refiner = PoseRefiner(given, [(0, 2)], 10, 1e-3, "first", [True], prior=10.0).double()
    rng = np.random.default_rng(1)
    with torch.no_grad():
        refiner.frames[0].xi.copy_(torch.tensor(rng.normal(0, 0.02, 6)))
        refiner.corrections.xi.copy_(torch.tensor(rng.normal(0, 0.02, (2, 6))))
    o, d, t = measured_points(given, size=4)[1]
    idx = torch.ones(len(o), dtype=torch.int64)

    def loss() -> torch.Tensor:
        moved_o, moved_d = refiner.move(o, d, idx)
        return room_sdf(moved_o + t[:, None] * moved_d).square().mean() + refiner.prior()

    refiner.zero_grad()
    loss().backward()
    for param in (refiner.frames[0].xi, refiner.corrections.xi):
        flat = param.data.view(-1)
        numeric = torch.empty_like(flat)
        for i in range(len(flat)):
            keep = float(flat[i])
            with torch.no_grad():
                flat[i] = keep + 1e-6
                up = float(loss())
                flat[i] = keep - 1e-6
                down = float(loss())
                flat[i] = keep
            numeric[i] = (up - down) / 2e-6
        torch.testing.assert_close(param.grad.view(-1), numeric, atol=1e-6, rtol=1e-4)
    # the anchored first frame gets no gradient; frame 1's does
    assert torch.equal(refiner.corrections.xi.grad[0], torch.zeros(6, dtype=torch.float64))


def test_a_known_frame_offset_is_recovered_from_depth_alone():
    true = looking_around(8)
    offset = rigid(axis_angle(np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8]),
                              math.radians(3.0)), np.array([0.06, -0.04, 0.05]))
    given = offset @ true  # the robot's odometry frame is off by 3° and 9 cm
    believed = []  # each frame's measured rays as the robot casts them: from its given pose
    for k, (o, d, t) in enumerate(measured_points(true, size=8)):
        g = torch.from_numpy(given[k] @ np.linalg.inv(true[k]))
        believed.append((o @ g[:3, :3].T + g[:3, 3], d @ g[:3, :3].T, t, torch.full((len(o),), k)))
    o, d, t, idx = (torch.cat(parts) for parts in zip(*believed))
    # the prior keeps the trajectory's shape: one frame alone can slide along the walls it sees
    refiner = PoseRefiner(given, [(0, 8)], 300, 3e-3, "first", [True], prior=10.0).double()
    for _ in range(300):
        refiner.zero_grad()
        moved_o, moved_d = refiner.move(o, d, idx)
        (room_sdf(moved_o + t[:, None] * moved_d).square().mean() + refiner.prior()).backward()
        refiner.step()
    refined = refiner.refined()
    start_cm = 100 * position_errors(given, true).max()  # 9 cm off at the start, 3° turned
    err_cm = 100 * position_errors(refined, true).max()
    err_deg = rotation_errors(refined, true).max()
    assert start_cm > 5 and err_cm < 0.01 and err_deg < 0.01, (err_cm, err_deg)


def test_the_gauge_holds_first_frames_or_the_mean():
    given = looking_around(4)
    first = PoseRefiner(given, [(0, 2), (2, 4)], 10, 1e-2, "first", [False, True]).double()
    mean = PoseRefiner(given, [(0, 4)], 10, 1e-2, "mean", [False]).double()
    for refiner in (first, mean):
        with torch.no_grad():
            refiner.corrections.xi.copy_(torch.arange(24.0).reshape(4, 6) / 100)
    twists = first.corrections.twists()
    assert torch.equal(twists[[0, 2]], torch.zeros(2, 6, dtype=twists.dtype))
    assert twists[[1, 3]].abs().min() > 0
    assert [f.fixed for f in first.frames] == [True, False]
    torch.testing.assert_close(mean.corrections.twists().mean(0), torch.zeros(6).double())


def test_the_prior_is_zero_for_a_rigidly_moved_trajectory_and_positive_for_a_bent_one():
    given = looking_around(5)
    refiner = PoseRefiner(given, [(0, 5)], 10, 1e-2, "none", [True], prior=100.0).double()
    with torch.no_grad():
        refiner.frames[0].xi.copy_(torch.tensor([0.1, 0.2, -0.1, 0.3, 0.0, 0.2]))
    assert float(refiner.prior().detach()) == pytest.approx(0.0, abs=1e-12)
    with torch.no_grad():
        refiner.corrections.xi[2] = torch.tensor([0.0, 0.0, 0.0, 0.01, 0.0, 0.0])
    assert float(refiner.prior().detach()) > 0


def test_frames_not_held_yet_take_their_trajectorys_newest_correction():
    given = looking_around(6)
    refiner = PoseRefiner(given, [(0, 3), (3, 6)], 10, 1e-2, "first", [False, False]).double()
    newest = torch.tensor([0.02, -0.01, 0.03, 0.05, -0.04, 0.02], dtype=torch.float64)
    with torch.no_grad():
        refiner.corrections.xi[1] = newest
        refiner.corrections.xi[4] = -newest
    before = refiner.poses().detach().clone()
    refiner.arrive([2, 5])  # frames [0, 2) and [3, 5) held
    motions = refiner.motions().detach()
    # frames 2 and 5 now move by the same rigid motion in the world as frames 1 and 4 ...
    torch.testing.assert_close(motions[2], motions[1])
    torch.testing.assert_close(motions[5], motions[4])
    # ... and nothing held moved
    torch.testing.assert_close(refiner.poses().detach()[[0, 1, 3, 4]], before[[0, 1, 3, 4]])
    # trajectories held whole are left as they are
    held = refiner.corrections.xi.detach().clone()
    refiner.arrive([3, 6])
    torch.testing.assert_close(refiner.corrections.xi.detach(), held)


def test_the_state_round_trips_and_the_step_size_decays():
    given = looking_around(3)
    a = PoseRefiner(given, [(0, 3)], 4, 1e-2, "first", [True])
    for _ in range(2):
        a.zero_grad()
        (a.poses()[:, :3, 3].sum() + a.poses()[:, 0, 0].sum()).backward()
        a.step()
    assert a.optimizer.param_groups[0]["lr"] < 1e-2
    b = PoseRefiner(given, [(0, 3)], 4, 1e-2, "first", [True])
    b.load_state(a.state())
    np.testing.assert_array_equal(a.refined(), b.refined())
    assert b.steps == 2 and b.progress == 0.5


def test_the_window_silences_fine_levels_until_they_fade_in():
    grid = HashGrid(levels=4, features=2, log2_table=8, base_res=4, max_res=32, kernel="reference")
    x = torch.rand(16, 3)
    full = grid(x)
    refiner = PoseRefiner(looking_around(2), [(0, 2)], 100, 1e-3, "mean", [False])
    refiner.steps = 30  # progress 0.3 of a [0.1, 0.5] window: levels 0 and 1 in
    grid.window = refiner.window(4, [0.1, 0.5])
    out = grid(x).view(16, 4, 2)
    torch.testing.assert_close(out[:, :2], full.view(16, 4, 2)[:, :2])
    assert out[:, 2:].abs().max() == 0
    enc = PositionalEncoding(3)
    enc.window = torch.tensor([1.0, 0.0, 0.0])
    y = enc(torch.rand(5, 3))
    assert y[:, 9:].abs().max() == 0 and y[:, 3:9].abs().max() > 0
    assert refiner.window(4, None) is None


@pytest.mark.parametrize(
    ("make", "line"),
    [
        (lambda: SDFConfig(refine_poses="all"), "model.refine_poses='all' is unknown"),
        (lambda: FastFieldConfig(refine_poses="frames+frame"),
         "model.refine_poses='frames+frame' is unknown for model.kind=hashgrid; valid: "
         "['none', 'frames']"),
        (lambda: FastFieldConfig(pose_lr=-1.0), "model.pose_lr must be a finite number > 0"),
        (lambda: SDFConfig(pose_lr=0.0), "model.pose_lr must be a finite number > 0"),
        (lambda: SDFConfig(pose_solver="lm"), "model.pose_solver='lm' is unknown"),
        (lambda: SDFConfig(pose_solver="track", refine_poses="frames+frame"),
         "model.pose_solver=track refines each frame's pose only"),
        (lambda: SDFConfig(pose_prior=float("nan")), "model.pose_prior must be a finite number"),
        (lambda: SDFConfig(robot_frame="yaw"), "model.robot_frame='yaw' is unknown"),
        (lambda: SDFConfig(frame_start=[[0, 0, 0]]), "model.frame_start must be null or one"),
        (lambda: FastFieldConfig(coarse_to_fine=[0.6, 0.2]), "model.coarse_to_fine must be null"),
    ],
)
def test_bad_pose_settings_are_refused_in_one_line(make, line):
    with pytest.raises(ValueError, match="^" + re.escape(line)) as err:
        make()
    assert "\n" not in str(err.value)


def test_a_frame_start_is_a_yaw_and_a_translation():
    f = frame_start([1.0, 2.0, 0.5, 90.0])
    np.testing.assert_allclose(f[:3, 3], [1.0, 2.0, 0.5])
    np.testing.assert_allclose(f[:3, :3] @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    assert frame_start(None) is None


def test_world_rays_of_ndc_views_map_to_the_ndc_batches():
    """Refined NDC views draw world rays, move them, then map them to NDC: with no correction
    that is the batch the NDC batcher draws for the same generator state."""
    from ddnerf.data.rays import RayBatcher, ndc_rays
    from ddnerf.data.views import Views

    poses = looking_around(2).astype(np.float32)
    poses[:, :3, :3] = np.eye(3)  # forward-facing: both look down -z
    poses[:, :3, 3] = [[0.0, 0.0, 0.0], [0.1, 0.05, 0.0]]
    images = np.random.default_rng(0).random((2, 4, 5, 3), dtype=np.float32)
    views = Views(images, poses, 3.0, 4, 5, 0.0, 1.0, ["a", "b"], ndc=True)
    ndc = RayBatcher(views, 32, torch.Generator().manual_seed(3)).next()
    world = RayBatcher(views, 32, torch.Generator().manual_seed(3), world=True).next()
    refiner = PoseRefiner(poses, [(0, 2)], 10, 1e-3, "mean", [False])
    o, d = refiner.move(world.origins, world.dirs, world.frame)
    o, d = ndc_rays(o, d, 4, 5, 3.0, 3.0)
    torch.testing.assert_close(o, ndc.origins)
    torch.testing.assert_close(d, ndc.dirs)
    torch.testing.assert_close(world.dirs, ndc.viewdirs)  # the field still sees world directions


def test_a_radiance_agent_refines_its_perturbed_views_in_its_loss(tmp_path):
    """The radiance task's loss moves each ray by its view's correction under the window: one
    backward reaches the pose variables, and the agent reports its views' errors."""
    from hydra import compose, initialize_config_dir

    from ddnerf.config import register, to_config
    from ddnerf.data import load_dataset, prepare_scene
    from ddnerf.faults import Faults
    from ddnerf.models import build_model
    from ddnerf.tasks import TASKS, Partition
    from ddnerf.train import CONF_DIR

    register()
    overrides = ["dataset.resolution=16", "dataset.train_views=8", "dataset.test_views=2",
                 "dataset.pose_noise_deg=3", "dataset.pose_noise_shift=0.05", "train.rounds=4",
                 "train.batch_rays=64", "model.refine_poses=frames",
                 "model.coarse_to_fine=[0.1,0.5]"]  # the fast field's default is off
    with initialize_config_dir(CONF_DIR, version_base="1.3"):
        cfg = to_config(compose("config", overrides=overrides))
    prepare_scene(cfg.dataset, tmp_path)
    train, _ = load_dataset(cfg.dataset, tmp_path)
    task = TASKS[cfg.task](cfg, 0)
    views = task.prepare(train, Partition.of([np.arange(len(train))]), tmp_path)
    model = build_model(cfg.model, task.bounds, task.contract)
    loss = task.loss_fn(model, views, torch.Generator().manual_seed(0), Faults(cfg.fault, 0))
    refiner = task.refiner
    refiner.steps = 3 * refiner.total_steps // 10  # 30 % of the run: half the levels are in
    loss().backward()
    assert model.coarse.grid.window.tolist() == [1.0] * 4 + [0.0] * 4
    assert float(refiner.corrections.xi.grad.abs().sum()) > 0  # the loss reaches the poses
    out = task.pose_results(tmp_path)
    assert out["ate_refined"]["raw"]["rotation_deg"] == pytest.approx(3.0, abs=1e-3)  # unmoved
    assert (tmp_path / "poses" / "agent_0.npz").exists()


def test_the_commands_of_docs_poses_compose_to_valid_configs():
    """Every ``python -m ddnerf.train`` line of docs/poses.md, as a user would copy it, is a
    config that is accepted (the comment after ``#`` dropped)."""
    import shlex
    from pathlib import Path

    from hydra import compose, initialize_config_dir

    from ddnerf.config import register, to_config
    from ddnerf.train import CONF_DIR

    doc = Path(__file__).resolve().parents[2] / "docs" / "poses.md"
    lines = [x.split("#")[0] for x in doc.read_text().splitlines()
             if x.startswith("python -m ddnerf.train")]
    assert len(lines) == 4
    register()
    for line in lines:
        overrides = shlex.split(line)[3:]
        with initialize_config_dir(CONF_DIR, version_base="1.3"):
            cfg = to_config(compose("config", overrides=overrides))
        assert cfg.model.refine_poses in ("frames", "frames+frame")
