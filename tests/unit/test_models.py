"""Tests of the model config, positional encoding and NeRF field."""

import pytest
import torch

from ddnerf.models import NeRFConfig, NeRFField, PositionalEncoding, build_model

PAPER = dict(depth=8, width=256, skips=[4], pos_freqs=10, dir_freqs=4, use_viewdirs=True)


def n_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_config_defaults_are_valid() -> None:
    cfg = NeRFConfig()
    assert cfg.skips == [] and cfg.fine and cfg.n_fine > 0


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"depth": 0}, "depth"),
        ({"width": 0}, "width"),
        ({"depth": 8, "skips": [7]}, "skips"),
        ({"depth": 8, "skips": [-1]}, "skips"),
        ({"depth": 8, "skips": [4, 4]}, "skips"),
        ({"pos_freqs": -1}, "pos_freqs"),
        ({"dir_freqs": -2}, "dir_freqs"),
        ({"n_coarse": 1, "n_fine": 0, "fine": False}, "n_coarse"),
        ({"n_coarse": 2, "n_fine": 8, "fine": False}, "n_coarse"),
        ({"n_fine": -1, "fine": False}, "n_fine"),
        ({"n_fine": 0, "fine": True}, "fine"),
        ({"raw_noise_std": -0.1}, "raw_noise_std"),
        ({"chunk": 0}, "chunk"),
        ({"depth": 2.5}, "depth"),
    ],
)
def test_config_rejects_bad_values(overrides: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        NeRFConfig(**overrides)


def test_config_allows_hierarchical_pass_without_fine_network() -> None:
    cfg = NeRFConfig(fine=False, n_fine=32)
    assert build_model(cfg).fine is None


def test_encoding_hand_values() -> None:
    # x = 0.5, E = 2: γ = (0.5, sin 0.5, cos 0.5, sin 1, cos 1)
    #                   = (0.5, 0.479426, 0.877583, 0.841471, 0.540302)
    enc = PositionalEncoding(2)
    out = enc(torch.tensor([[0.5]]))
    expected = torch.tensor([[0.5, 0.479426, 0.877583, 0.841471, 0.540302]])
    assert enc.out_dim(1) == 5
    torch.testing.assert_close(out, expected, atol=1e-6, rtol=0)


def test_encoding_layout_for_3d_input() -> None:
    # Layout: x (3), sin(x) (3), cos(x) (3), sin(2x) (3), cos(2x) (3).
    x = torch.tensor([0.5, 0.0, -1.0])
    out = PositionalEncoding(2)(x)
    expected = torch.cat((x, x.sin(), x.cos(), (2 * x).sin(), (2 * x).cos()))
    torch.testing.assert_close(out, expected)
    assert PositionalEncoding(10).out_dim() == 63
    assert PositionalEncoding(4).out_dim() == 27
    assert PositionalEncoding(3, include_input=False).out_dim() == 18


def test_encoding_keeps_leading_dims_and_has_no_state() -> None:
    enc = PositionalEncoding(3)
    assert enc(torch.zeros(2, 4, 3)).shape == (2, 4, 21)
    assert len(enc.state_dict()) == 0 and n_params(enc) == 0


def test_field_output_shapes_and_ranges() -> None:
    torch.manual_seed(0)
    field = NeRFField(depth=3, width=32, skips=[1], pos_freqs=4, dir_freqs=2, use_viewdirs=True)
    points = 3 * torch.randn(2, 5, 3)
    dirs = torch.randn(2, 5, 3)
    rgb, sigma = field(points, dirs)
    assert rgb.shape == (2, 5, 3) and sigma.shape == (2, 5)
    assert bool(((rgb > 0) & (rgb < 1)).all())
    assert bool((sigma >= 0).all())


def test_field_normalises_directions() -> None:
    torch.manual_seed(1)
    field = NeRFField(depth=2, width=16, skips=[], pos_freqs=3, dir_freqs=2, use_viewdirs=True)
    points, dirs = torch.randn(7, 3), torch.randn(7, 3)
    rgb, sigma = field(points, dirs)
    rgb_scaled, sigma_scaled = field(points, 5.0 * dirs)
    torch.testing.assert_close(rgb, rgb_scaled)
    torch.testing.assert_close(sigma, sigma_scaled)
    # Colour does depend on the direction when view directions are on.
    rgb_other, _ = field(points, -dirs)
    assert not torch.allclose(rgb, rgb_other)


def test_field_without_viewdirs_ignores_directions() -> None:
    torch.manual_seed(2)
    field = NeRFField(depth=2, width=16, skips=[], pos_freqs=3, dir_freqs=2, use_viewdirs=False)
    points = torch.randn(7, 3)
    rgb_a, _ = field(points, torch.randn(7, 3))
    rgb_b, _ = field(points, torch.randn(7, 3))
    torch.testing.assert_close(rgb_a, rgb_b)


def test_build_model_is_deterministic_under_seed() -> None:
    cfg = NeRFConfig(name="tiny", depth=2, width=16, pos_freqs=3, dir_freqs=2)
    torch.manual_seed(3)
    a = build_model(cfg)
    torch.manual_seed(3)
    b = build_model(cfg)
    torch.manual_seed(4)
    c = build_model(cfg)
    for (name, pa), pb in zip(a.named_parameters(), b.parameters(), strict=True):
        assert torch.equal(pa, pb), name
    pairs = zip(a.parameters(), c.parameters(), strict=True)
    assert not all(torch.equal(pa, pc) for pa, pc in pairs)
    # The fine network is a second, independently initialised copy.
    assert a.fine is not None
    assert not torch.equal(a.coarse.trunk[0].weight, a.fine.trunk[0].weight)


def test_paper_architecture_parameter_count() -> None:
    # γ(x): 3 + 2·10·3 = 63, γ(d): 3 + 2·4·3 = 27. Hand count of the paper's coarse net:
    #   trunk layer 0        63·256 + 256 =  16,384
    #   trunk layers 1-4  4·(256·256 + 256) = 263,168
    #   trunk layer 5 (skip) (256+63)·256 + 256 = 81,920
    #   trunk layers 6-7  2·(256·256 + 256) = 131,584
    #   sigma head           256 + 1        =     257
    #   feature              256·256 + 256  =  65,792
    #   view layer           (256+27)·128 + 128 = 36,352
    #   rgb head             128·3 + 3      =     387
    #   total                               = 595,844 (the original NeRF coarse net)
    field = NeRFField(**PAPER)
    assert n_params(field) == 595_844
    in_features = [layer.in_features for layer in field.trunk]
    assert in_features == [63, 256, 256, 256, 256, 256 + 63, 256, 256]
    assert field.view_layer.in_features == 256 + 27 and field.view_layer.out_features == 128
    # Without view directions: trunk 493,056 + sigma 257 + rgb 256·3 + 3 = 494,084.
    assert n_params(NeRFField(**{**PAPER, "use_viewdirs": False})) == 494_084


def test_paper_model_has_two_networks() -> None:
    cfg = NeRFConfig(name="nerf", depth=8, width=256, skips=[4], n_coarse=64, n_fine=128)
    model = build_model(cfg)
    assert n_params(model) == 2 * 595_844


def test_skip_concatenation_feeds_the_encoding_again() -> None:
    # Zeroing layer 1's output leaves layer 2 with γ(x) only when skips=[1], so its output
    # still varies with x; without the skip it would be constant.
    torch.manual_seed(5)
    field = NeRFField(depth=3, width=8, skips=[1], pos_freqs=2, dir_freqs=1, use_viewdirs=False)
    with torch.no_grad():
        field.trunk[1].weight.zero_()
        field.trunk[1].bias.fill_(-1.0)
        field.sigma_head.bias.fill_(10.0)
    _, sigma = field(torch.randn(16, 3), torch.randn(16, 3))
    assert sigma.std() > 1e-3
