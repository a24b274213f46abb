"""The pose variables: se(3)'s exponential against hand-built matrices and autograd, gradients of
a projection loss against finite differences, known offsets recovered by Adam, the odometry
prior's invariance, BARF's window on hand-worked values, and bad arguments refused."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ddnerf.data.pose_noise import perturb_poses
from ddnerf.eval.trajectory import position_errors, rotation_errors
from ddnerf.models.poses import (
    FrameCorrections,
    RobotFrame,
    coarse_to_fine_weights,
    odometry_prior,
    se3_exp,
    se3_log,
    so3_exp,
    so3_log,
)

F64 = torch.float64


def twists(n: int, scale: float = 0.8, seed: int = 0) -> torch.Tensor:
    return scale * torch.randn(n, 6, generator=torch.Generator().manual_seed(seed), dtype=F64)


def transform_points(poses: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """``T_b p`` for poses [B, 4, 4] and camera-frame points [B, P, 3]."""
    return points @ poses[:, :3, :3].transpose(1, 2) + poses[:, None, :3, 3]


def test_exp_of_zero_is_the_identity():
    assert torch.equal(
        se3_exp(torch.zeros(3, 6, dtype=F64)), torch.eye(4, dtype=F64).expand(3, 4, 4)
    )
    assert torch.equal(so3_exp(torch.zeros(2, 3)), torch.eye(3).expand(2, 3, 3))


@pytest.mark.parametrize("theta", [1e-4, 0.05, 0.7, 2.5])
def test_pure_rotation_about_z_and_x_matches_hand_built_matrices(theta):
    c, s = math.cos(theta), math.sin(theta)
    about_z = torch.tensor([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=F64)
    about_x = torch.tensor([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]], dtype=F64)
    xi = torch.tensor([[0, 0, theta, 0, 0, 0], [theta, 0, 0, 0, 0, 0]], dtype=F64)
    out = se3_exp(xi)
    torch.testing.assert_close(out[0], about_z, atol=1e-15, rtol=0)
    torch.testing.assert_close(out[1], about_x, atol=1e-15, rtol=0)


def test_pure_translation_is_v_and_rotation_first_in_the_twist():
    out = se3_exp(torch.tensor([[0.0, 0.0, 0.0, 0.1, -0.2, 0.3]], dtype=F64))[0]
    torch.testing.assert_close(out[:3, 3], torch.tensor([0.1, -0.2, 0.3], dtype=F64))
    torch.testing.assert_close(out[:3, :3], torch.eye(3, dtype=F64))


def test_exp_is_rigid_and_log_inverts_it():
    xi = torch.cat([twists(64), 1e-3 * twists(16, seed=1), 1e-9 * twists(4, seed=2)])
    t = se3_exp(xi)
    r = t[:, :3, :3]
    torch.testing.assert_close(r.transpose(1, 2) @ r, torch.eye(3, dtype=F64).expand_as(r))
    torch.testing.assert_close(torch.linalg.det(r), torch.ones(len(r), dtype=F64))
    assert torch.equal(t[:, 3], torch.tensor([0.0, 0, 0, 1], dtype=F64).expand(len(t), 4))
    torch.testing.assert_close(se3_log(t), xi, atol=1e-12, rtol=1e-10)
    torch.testing.assert_close(so3_log(r), xi[:, :3], atol=1e-12, rtol=1e-10)


@pytest.mark.parametrize("scale", [0.0, 1e-3, 0.8])
def test_gradcheck_exp_and_log(scale):
    xi = (twists(3) * scale).requires_grad_()
    assert torch.autograd.gradcheck(se3_exp, (xi,))
    assert torch.autograd.gradcheck(so3_exp, (xi[:, :3].detach().requires_grad_(),))
    t = se3_exp(xi.detach()).requires_grad_()
    assert torch.autograd.gradcheck(se3_log, (t,))


def test_projection_loss_gradient_matches_finite_differences():
    """Points projected by a pinhole (f = 100) through the corrected pose, squared distance to
    fixed targets: autograd's gradient in ξ against central differences (h = 1e-6)."""
    g = torch.Generator().manual_seed(3)
    poses = se3_exp(twists(2, 0.3, seed=4))
    world = torch.randn(2, 20, 3, generator=g, dtype=F64) * 0.3
    world = transform_points(poses, world + torch.tensor([0.0, 0.0, 2.0], dtype=F64))
    targets = 100 * torch.rand(2, 20, 2, generator=g, dtype=F64)
    corrections = FrameCorrections(2).double()
    index = torch.tensor([0, 1])

    def loss(xi: torch.Tensor) -> torch.Tensor:
        c = se3_exp(xi) @ poses
        cam = (world - c[:, None, :3, 3]) @ c[:, :3, :3]  # Rᵀ (x − t)
        pixels = 100 * cam[..., :2] / cam[..., 2:]
        return ((pixels - targets) ** 2).sum()

    with torch.no_grad():
        corrections.xi.copy_(twists(2, 0.02, seed=5))
    xi0 = corrections.xi.detach().clone()
    c = corrections(poses, index)
    torch.testing.assert_close(c, se3_exp(xi0) @ poses)
    loss(corrections.xi).backward()
    numeric = torch.zeros_like(xi0)
    h = 1e-6
    for k in range(2):
        for j in range(6):
            e = torch.zeros_like(xi0)
            e[k, j] = h
            numeric[k, j] = (loss(xi0 + e) - loss(xi0 - e)) / (2 * h)
    assert numeric.abs().max() > 1.0  # the loss does depend on ξ
    torch.testing.assert_close(corrections.xi.grad, numeric, rtol=1e-6, atol=1e-5)


def fit(module: torch.nn.Module, residual, steps: int = 400, lr: float = 1e-2) -> float:
    """Adam, learning rate decaying 100-fold over the steps; the last loss."""
    opt = torch.optim.Adam(module.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 0.01 ** (s / steps))
    for _ in range(steps):
        loss = residual()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    with torch.no_grad():
        return float(residual())


def cameras(n: int, seed: int = 6) -> torch.Tensor:
    """Cameras within about a metre of the origin, random orientations."""
    return se3_exp(twists(n, 0.6, seed=seed))


def test_frame_corrections_recover_a_3_degree_5_cm_offset():
    given = cameras(4)
    true = torch.from_numpy(perturb_poses(given.numpy(), 3.0, 0.05, np.random.default_rng(0)))
    points = torch.randn(4, 50, 3, generator=torch.Generator().manual_seed(7), dtype=F64)
    targets = transform_points(true, points)
    corrections = FrameCorrections(4).double()
    index = torch.arange(4)
    assert position_errors(given.numpy(), true.numpy()).min() > 0.049

    def residual() -> torch.Tensor:
        return ((transform_points(corrections(given, index), points) - targets) ** 2).mean()

    fit(corrections, residual)
    refined = corrections(given, index).detach().numpy()
    assert np.radians(rotation_errors(refined, true.numpy())).max() < 1e-3
    assert position_errors(refined, true.numpy()).max() < 1e-4


def test_gravity_aligned_frame_recovers_yaw_and_translation_but_not_roll():
    given = cameras(6)
    points = torch.randn(6, 30, 3, generator=torch.Generator().manual_seed(8), dtype=F64)
    yaw = so3_exp(torch.tensor([[0.0, 0.0, math.radians(3)]], dtype=F64))[0]
    offset = torch.eye(4, dtype=F64)
    offset[:3, :3], offset[:3, 3] = yaw, torch.tensor([0.06, -0.03, 0.02], dtype=F64)
    start = torch.eye(4, dtype=F64)
    start[:3, 3] = torch.tensor([0.01, 0.0, 0.0], dtype=F64)  # a starting guess 1 cm off
    frame = RobotFrame(start, kind="gravity-aligned").double()
    assert frame.xi.shape == (4,)
    targets = transform_points(offset @ given, points)

    def residual() -> torch.Tensor:
        return ((transform_points(frame(given), points) - targets) ** 2).mean()

    fit(frame, residual)
    f = frame.transform().detach()
    assert float(so3_log((f[:3, :3] @ yaw.T)[None]).norm()) < 1e-3
    assert float((f[:3, 3] - offset[:3, 3]).norm()) < 1e-4
    with torch.no_grad():
        frame.xi.copy_(torch.tensor([0.4, 0.1, 0.2, 0.3]))
    up = torch.tensor([0.0, 0.0, 1.0], dtype=F64)
    torch.testing.assert_close(frame.transform()[:3, :3] @ up, up)
    roll = torch.eye(4, dtype=F64)
    roll[:3, :3] = so3_exp(torch.tensor([[math.radians(3), 0.0, 0.0]], dtype=F64))[0]
    targets = transform_points(roll @ given, points)
    assert fit(frame, residual) > 1e-3  # 3° of roll about x: centimetres of residual left


def test_full_frame_recovers_an_se3_offset_from_its_starting_guess():
    given = cameras(5)
    points = torch.randn(5, 30, 3, generator=torch.Generator().manual_seed(9), dtype=F64)
    offset = se3_exp(torch.tensor([[0.03, -0.04, 0.02, 0.05, 0.08, -0.02]], dtype=F64))[0]
    start = se3_exp(torch.tensor([[0.02, -0.03, 0.0, 0.04, 0.05, 0.0]], dtype=F64))[0]
    frame = RobotFrame(start.numpy()).double()
    targets = transform_points(offset @ given, points)
    fit(frame, lambda: ((transform_points(frame(given), points) - targets) ** 2).mean())
    torch.testing.assert_close(frame.transform().detach(), offset, atol=1e-5, rtol=0)


def test_fixed_variables_have_no_trainable_parameters():
    poses = cameras(3)
    corrections = FrameCorrections(3, fixed=True).double()
    assert not [p for p in corrections.parameters() if p.requires_grad]
    assert torch.equal(corrections(poses, torch.arange(3)), poses)
    start = se3_exp(torch.tensor([[0.1, 0.0, 0.0, 0.0, 0.2, 0.0]], dtype=F64))[0]
    gauge = RobotFrame(start, fixed=True).double()
    assert not [p for p in gauge.parameters() if p.requires_grad]
    torch.testing.assert_close(gauge(poses), start @ poses)
    assert len(list(RobotFrame().parameters())) == 1


def test_odometry_prior_constrains_shape_not_placement():
    given = cameras(8)
    common = se3_exp(torch.tensor([[0.3, -0.2, 0.5, 1.0, -2.0, 0.5]], dtype=F64))
    assert float(odometry_prior(common @ given, given, 100.0)) < 1e-20
    warped = given.clone()
    warped[4:] = se3_exp(torch.tensor([[0.0, 0.0, 0.02, 0.01, 0.0, 0.0]], dtype=F64)) @ given[4:]
    assert float(odometry_prior(warped, given, 100.0)) > 1e-3
    at_zero = given.clone().requires_grad_()
    odometry_prior(at_zero, given, 100.0).backward()
    assert torch.isfinite(at_zero.grad).all()


def test_odometry_prior_hand_worked_weights():
    """A 2 m step along x believed, 2.1 m corrected: the residual is (0, 0, 0, 0.1, 0, 0), so the
    prior is (λ / 2) · 0.1² = 0.02 for λ = 4 per metre; a 1 mm step counts as eps = 1 cm."""
    given = torch.eye(4, dtype=F64).repeat(2, 1, 1)
    given[1, 0, 3] = 2.0
    corrected = given.clone()
    corrected[1, 0, 3] = 2.1
    torch.testing.assert_close(odometry_prior(corrected, given, 4.0), torch.tensor(0.02, dtype=F64))
    given[1, 0, 3], corrected[1, 0, 3] = 0.001, 0.101
    torch.testing.assert_close(odometry_prior(corrected, given, 4.0), torch.tensor(4.0, dtype=F64))
    assert float(odometry_prior(given[:1], given[:1], 4.0)) == 0.0


def test_coarse_to_fine_weights_hand_worked():
    """L = 4 levels, start 0.1, end 0.5: β = (α − 0.1) / 0.4 · 4."""

    def w(alpha: float) -> list[float]:
        return coarse_to_fine_weights(alpha, 4, 0.1, 0.5).tolist()

    assert w(0.0) == w(0.1) == [0.0, 0.0, 0.0, 0.0]
    # β = 0.25: (1 − cos(π/4)) / 2 = 0.1464466
    assert w(0.125) == pytest.approx([0.14644661, 0.0, 0.0, 0.0])
    assert w(0.15) == pytest.approx([0.5, 0.0, 0.0, 0.0])  # β = 0.5
    assert w(0.2) == pytest.approx([1.0, 0.0, 0.0, 0.0])  # β = 1
    assert w(0.35) == pytest.approx([1.0, 1.0, 0.5, 0.0])  # β = 2.5
    assert w(0.5) == w(0.8) == w(1.0) == [1.0, 1.0, 1.0, 1.0]
    assert coarse_to_fine_weights(0.375, 4, 0.0, 1.0).tolist() == pytest.approx([1, 0.5, 0, 0])


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: se3_exp(torch.zeros(3, 5)), "xi"),
        (lambda: se3_exp(torch.zeros(6)), "xi"),
        (lambda: so3_exp(torch.zeros(2, 4)), "omega"),
        (lambda: se3_log(torch.zeros(2, 3, 4)), "t"),
        (lambda: FrameCorrections(0), "n_frames"),
        (lambda: FrameCorrections(2)(torch.eye(4)[None], torch.tensor([0, 1])), "index"),
        (lambda: FrameCorrections(2)(torch.eye(3)[None], torch.tensor([0])), "poses"),
        (lambda: RobotFrame(torch.eye(3)), "start"),
        (lambda: RobotFrame(torch.full((4, 4), math.nan)), "start"),
        (lambda: RobotFrame(2 * torch.eye(4)), "start"),
        (lambda: RobotFrame(kind="yaw"), "kind"),
        (lambda: RobotFrame(up=(0.0, 0.0, 0.0)), "up"),
        (lambda: odometry_prior(torch.eye(4)[None], torch.eye(4).repeat(2, 1, 1), 1.0), "given"),
        (lambda: odometry_prior(torch.eye(4)[None], torch.eye(4)[None], math.inf), "weight_"),
        (lambda: odometry_prior(torch.eye(4)[None], torch.eye(4)[None], 1.0, 0.0), "eps"),
        (lambda: coarse_to_fine_weights(0.5, 0), "n_levels"),
        (lambda: coarse_to_fine_weights(0.5, 4, 0.5, 0.5), "start"),
        (lambda: coarse_to_fine_weights(math.nan, 4), "progress"),
        (lambda: coarse_to_fine_weights(1.5, 4), "progress"),
    ],
)
def test_bad_arguments_name_the_argument(call, name):
    with pytest.raises(ValueError, match=name):
        call()
