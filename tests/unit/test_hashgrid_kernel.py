"""The fused hash-grid operator against the reference encoding, and its fallback."""

import functools
import logging
import shutil
from pathlib import Path

import pytest
import torch

from ddnerf.models import hashgrid_kernel
from ddnerf.models.hashgrid import HashGrid

needs_fused = pytest.mark.skipif(
    not hashgrid_kernel.fused_available(), reason="no C++ toolchain: the fused kernel is off"
)

# (levels, features, log2_table, base_res, max_res): dense and hashed levels, and the feature
# widths with a compiled-in loop (1, 2, 4) and one with a run-time loop (3).
SIZES = [(4, 2, 12, 3, 24), (3, 1, 8, 2, 16), (3, 3, 10, 4, 64), (2, 4, 14, 16, 256)]


def pair(sizes: tuple, dtype: torch.dtype = torch.float32) -> tuple[HashGrid, HashGrid]:
    """A fused and a reference grid with the same random tables."""
    levels, features, log2_table, base_res, max_res = sizes
    kwargs = dict(
        levels=levels,
        features=features,
        log2_table=log2_table,
        base_res=base_res,
        max_res=max_res,
        init_scale=1.0,
    )
    fused = HashGrid(**kwargs, kernel="fused").to(dtype)
    reference = HashGrid(**kwargs, kernel="reference").to(dtype)
    reference.load_state_dict(fused.state_dict())
    return fused, reference


def points(n: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Random points plus the cube's corners and points outside it (clamped by HashGrid)."""
    extra = torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [1.0, 0.0, 0.5], [-0.3, 1.4, 0.2]])
    return torch.cat((torch.rand(n, 3), extra)).to(dtype)


@needs_fused
def test_default_kernel_is_fused() -> None:
    assert HashGrid(levels=1).kernel == "fused"
    assert HashGrid(levels=1, kernel="reference").kernel == "reference"


@needs_fused
@pytest.mark.parametrize("sizes", SIZES)
def test_values_match_reference(sizes: tuple) -> None:
    torch.manual_seed(0)
    fused, reference = pair(sizes)
    x = points(3000)
    torch.testing.assert_close(fused(x), reference(x), rtol=1e-5, atol=1e-6)


@needs_fused
@pytest.mark.parametrize("sizes", SIZES)
def test_gradients_match_reference(sizes: tuple) -> None:
    torch.manual_seed(1)
    fused, reference = pair(sizes)
    x = points(2000)
    out_grad = torch.randn(x.shape[0], fused.out_dim)
    grads = []
    for grid in (fused, reference):
        xg = x.clone().requires_grad_(True)
        grads.append(torch.autograd.grad(grid(xg), (grid.table, xg), out_grad))
    (table_f, x_f), (table_r, x_r) = grads
    torch.testing.assert_close(table_f, table_r, rtol=1e-5, atol=1e-5)
    # ∂/∂x sums N_l-scaled corner differences of unit-size entries: compare relative to scale.
    torch.testing.assert_close(x_f, x_r, rtol=1e-5, atol=1e-5 * x_r.abs().max().item())
    assert (x_f[-1] == 0).sum() == 2  # the outside point: zero gradient on its clamped axes


@needs_fused
def test_only_the_table_gradient_when_points_are_constant() -> None:
    torch.manual_seed(2)
    fused, reference = pair(SIZES[0])
    x = points(500)
    fused(x).square().sum().backward()
    reference(x).square().sum().backward()
    torch.testing.assert_close(fused.table.grad, reference.table.grad, rtol=1e-5, atol=1e-6)


@needs_fused
def test_gradcheck_float64() -> None:
    torch.manual_seed(3)
    fused, _ = pair((2, 3, 5, 2, 4), torch.float64)
    assert fused.dense == [True, False]
    # Points (k + u) / 4, u in [0.2, 0.8]: x · 4 and x · 2 stay away from the cell faces.
    cells = torch.randint(0, 4, (4, 3)).double()
    x = ((cells + 0.2 + 0.6 * torch.rand(4, 3, dtype=torch.float64)) / 4).requires_grad_(True)
    table = fused.table.detach().clone().requires_grad_(True)
    encode = functools.partial(hashgrid_kernel.fused_encode, layout=fused.layout)
    assert torch.autograd.gradcheck(encode, (x, table))
    assert torch.autograd.gradgradcheck(encode, (x, table))  # the backward under create_graph


def test_unknown_kernel_is_rejected() -> None:
    with pytest.raises(ValueError, match="kernel.*'cuda'"):
        HashGrid(levels=1, kernel="cuda")


def test_missing_toolchain_falls_back_with_one_warning(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    def no_compiler() -> None:
        raise RuntimeError("Error building extension: c++: command not found")

    monkeypatch.setattr(hashgrid_kernel, "_build", no_compiler)
    hashgrid_kernel.fused_available.cache_clear()
    try:
        with caplog.at_level(logging.WARNING, logger=hashgrid_kernel.__name__):
            assert hashgrid_kernel.fused_available() is False
            grids = [HashGrid(levels=3, log2_table=8, init_scale=1.0) for _ in range(3)]
        warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
        assert len(warnings) == 1 and "command not found" in warnings[0].getMessage()
        assert all(grid.kernel == "reference" for grid in grids)
        reference = HashGrid(levels=3, log2_table=8, kernel="reference")
        reference.load_state_dict(grids[0].state_dict())
        x = torch.rand(100, 3)
        assert torch.equal(grids[0](x), reference(x))
    finally:
        monkeypatch.undo()
        hashgrid_kernel.fused_available.cache_clear()


def test_build_leaves_nothing_in_the_source_tree() -> None:
    hashgrid_kernel.fused_available()
    package = Path(hashgrid_kernel.__file__).parent
    built = [p.name for p in package.iterdir() if p.suffix in {".so", ".o", ".ninja"}]
    assert built == [] and not (package / "build").exists()


def test_each_torch_installation_has_its_own_cache_entry(monkeypatch: pytest.MonkeyPatch) -> None:
    # the build command names torch's include folder, and two ninja versions do not read each
    # other's build log: a shared entry would be rebuilt on every switch between environments
    here = hashgrid_kernel._source_tag()
    assert hashgrid_kernel._source_tag() == here
    monkeypatch.setattr(torch, "__file__", "/elsewhere/site-packages/torch/__init__.py")
    assert hashgrid_kernel._source_tag() != here
    monkeypatch.undo()
    assert hashgrid_kernel._source_tag() == here
    monkeypatch.setattr(shutil, "which", lambda name: f"/another/env/bin/{name}")
    assert hashgrid_kernel._source_tag() != here  # another ninja: its own entry
