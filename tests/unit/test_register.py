"""A robot's frame registered against a neighbour's map (``tasks.register``): the search along
rays, the Jacobians against finite differences, the composition of steps, and a toy room where
a known frame offset is recovered."""

from __future__ import annotations

import math

import pytest
import torch

from ddnerf.models.poses import RobotFrame, about, se3_exp
from ddnerf.tasks.register import (
    compose_step,
    frame_jacobians,
    frame_step,
    registration_terms,
    surface_crossings,
)

UP = torch.tensor([0.0, 0.0, 1.0])
HALF = torch.tensor([2.0, 1.5, 1.25])
CENTRE = torch.tensor([0.0, 0.0, 1.25])


def room_distance(points: torch.Tensor) -> torch.Tensor:
    """Signed distance (metres, positive inside) of a 4 x 3 x 2.5 m box room: the distance to
    its nearest wall, floor or ceiling."""
    return (HALF - (points - CENTRE).abs()).min(-1).values


def rays_in_the_room(count: int, seed: int = 0):
    """Rays from 4 camera centres inside the room in random directions, with the depth at which
    each meets a wall (by bisection on the room's distance)."""
    gen = torch.Generator().manual_seed(seed)
    centres = torch.tensor([[-1.0, -0.5, 1.2], [1.0, 0.5, 1.0], [0.0, 0.8, 1.5], [0.5, -0.7, 0.8]])
    origins = centres[torch.arange(count) % len(centres)]
    dirs = torch.randn(count, 3, generator=gen)
    dirs = dirs / dirs.norm(dim=-1, keepdim=True)
    lo, hi = torch.zeros(count), torch.full((count,), 10.0)
    for _ in range(60):
        mid = (lo + hi) / 2
        inside = room_distance(origins + mid[:, None] * dirs) > 0
        lo, hi = torch.where(inside, mid, lo), torch.where(inside, hi, mid)
    return origins, dirs, (lo + hi) / 2


def test_the_search_finds_the_surface_near_the_measured_depth():
    origins, dirs, depth = rays_in_the_room(64)
    t, found = surface_crossings(room_distance, origins, dirs, depth + 0.1)  # measured 10 cm long
    assert bool(found.all())
    assert torch.allclose(t, depth, atol=2e-3)


def test_no_surface_within_the_window_is_not_found():
    origins, dirs, depth = rays_in_the_room(16)
    t, found = surface_crossings(room_distance, origins, dirs, depth - 0.5, window=0.3)
    assert not bool(found.any()) and torch.equal(t, depth - 0.5)


@pytest.mark.parametrize("kind", ["se3", "gravity-aligned"])
def test_frame_jacobians_match_finite_differences(kind):
    gen = torch.Generator().manual_seed(1)
    x = torch.randn(5, 3, generator=gen, dtype=torch.float64)
    n = torch.randn(5, 3, generator=gen, dtype=torch.float64)
    pivot = torch.tensor([0.3, -0.2, 0.5], dtype=torch.float64)
    up = UP.double()

    def residual(delta: torch.Tensor) -> torch.Tensor:
        frame = RobotFrame(None, kind, pivot=pivot).double()
        compose_step(frame, delta)
        g = frame.transform()
        return (n * (x @ g[:3, :3].T + g[:3, 3])).sum(-1)

    size = 6 if kind == "se3" else 4
    eps = 1e-6
    numeric = torch.stack([
        (residual(eps * e) - residual(-eps * e)) / (2 * eps) for e in torch.eye(size).double()
    ], -1)
    assert torch.allclose(frame_jacobians(x - pivot, n, kind, up), numeric, atol=1e-6)


@pytest.mark.parametrize("kind", ["se3", "gravity-aligned"])
def test_a_step_composes_on_the_left_about_the_pivot(kind):
    pivot = torch.tensor([1.0, 2.0, 0.5])
    frame = RobotFrame(None, kind, pivot=pivot)
    compose_step(frame, torch.tensor([0.1, 0.2, -0.1, 0.3, 0.0, 0.1][: 6 if kind == "se3" else 4]))
    before = frame.transform().detach().clone()
    delta = torch.tensor([0.05, -0.02, 0.03, 0.01, 0.02, -0.04][: 6 if kind == "se3" else 4])
    compose_step(frame, delta)
    if kind == "se3":
        step = se3_exp(delta[None].double()).float()
    else:  # a yaw about the up axis, then a translation
        c, s = math.cos(float(delta[0])), math.sin(float(delta[0]))
        step = torch.eye(4)[None].clone()
        step[0, :2, :2] = torch.tensor([[c, -s], [s, c]])
        step[0, :3, 3] = delta[1:]
    expected = about(step, pivot[None])[0] @ before
    assert torch.allclose(frame.transform(), expected, atol=1e-5)


@pytest.mark.parametrize("kind", ["se3", "gravity-aligned"])
def test_a_known_frame_offset_is_recovered_in_a_room(kind):
    """A robot whose frame is off by 6 cm and 2° of yaw (and, for se3, 1° of roll) registers
    its measured rays against the room's map: within 1 mm and 0.05° in 15 steps."""
    origins, dirs, depth = rays_in_the_room(2000)
    pivot = origins[0]
    roll = 0.0 if kind == "gravity-aligned" else math.radians(1.0)
    offset = about(se3_exp(torch.tensor([[roll, 0.0, math.radians(2.0), 0.05, -0.03, 0.01]])),
                   pivot[None])[0]
    if kind == "gravity-aligned":
        offset[2, 3] = 0.0
    # the robot's rays in its own frame: the truth moved by the inverse offset
    inv = torch.linalg.inv(offset)
    own_o, own_d = origins @ inv[:3, :3].T + inv[:3, 3], dirs @ inv[:3, :3].T
    frame = RobotFrame(None, kind, pivot=own_o[0])
    for _ in range(15):
        g = frame.transform().detach()
        o, d = own_o @ g[:3, :3].T + g[:3, 3], own_d @ g[:3, :3].T
        h, grad, r = registration_terms(room_distance, o, d, depth, frame.pivot, kind, UP)
        compose_step(frame, frame_step(h, grad, len(r), kind))
    error = frame.transform().detach() @ torch.linalg.inv(offset)
    cosine = (float(torch.trace(error[:3, :3])) - 1) / 2
    angle = math.degrees(math.acos(max(-1.0, min(1.0, cosine))))
    assert float(error[:3, 3].norm()) < 1e-3 and angle < 0.05


def test_no_step_from_too_few_points():
    h, g = torch.eye(6), torch.ones(6)
    assert torch.equal(frame_step(h, g, 10, "se3"), torch.zeros(6))
