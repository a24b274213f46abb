"""The fused hash-grid encoding: a C++ CPU operator built at run time, with its autograd rule.

``hashgrid_kernel.cpp`` (next to this file) computes the whole encoding of `HashGrid` in one
pass per level: the corner rows h_l(c), the trilinear weights w_c(f) and the gather
y_l = Σ_c w_c θ_l[h_l(c)] for the forward; the scatter-add ∂/∂θ[h_l(c)] += w_c g and
∂/∂x_d = N_l Σ_c (∂w_c/∂f_d)(g · θ_l[h_l(c)]) for the backward. The reference in
`ddnerf.models.hashgrid` does the same with a dozen tensor ops per level, each a pass over
memory; here every point's cell is located once and its 8 corners are read once.

The operators are ``torch.ops.ddnerf_hashgrid.encode`` and ``...encode_backward`` (and
``...flush_denormal_in_pool``, see `flush_denormal_in_pool`), defined with
torch.library and compiled by `torch.utils.cpp_extension.load_inline` on first use into torch's
extensions cache (``$TORCH_EXTENSIONS_DIR``, default ``~/.cache/torch_extensions``), never into
the source tree. Later processes load the cached library. Without a working C++ compiler (or
ninja) the build fails; `fused_available` then returns False after logging one warning, and
`HashGrid` uses the reference.

Double backward (∂/∂x inside a loss, as in an eikonal term): the first backward is fused; when
autograd records it (``create_graph=True``) it is computed by the reference's differentiable
ops instead, so higher derivatives stay exact.
"""

from __future__ import annotations

import functools
import logging
from pathlib import Path

import torch
from torch import Tensor

from ddnerf.models.hashgrid_reference import GridLayout, reference_encode

LOG = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("hashgrid_kernel.cpp")
LIBRARY = "ddnerf_hashgrid"
BUILD_FLAGS = ("-O3", "-fopenmp")
"""Portable flags only: the cached library may be loaded on another CPU of the same machine
type, so no ``-march=native``. OpenMP is the runtime torch's CPU build already uses."""


def _build() -> None:
    """Compile and load the operators (a no-op when the cache already has this source)."""
    from torch.utils import cpp_extension

    cpp_extension.load_inline(
        name=f"{LIBRARY}_{_source_tag()}",
        cpp_sources=[SOURCE.read_text()],
        extra_cflags=list(BUILD_FLAGS),
        extra_ldflags=["-fopenmp"],
        is_python_module=False,
        verbose=False,
    )


def _source_tag() -> str:
    """A short hash of the C++ source, of the torch it is built against and of the ninja that
    builds it, so that an edited kernel, or another environment, gets its own cache entry.

    Two environments sharing one cache entry would each see the other's build as out of date
    and recompile the library (tens of seconds) on every switch between them: the build's
    command names torch's include folder, and two ninja versions (a venv's pip ninja, the
    system's) do not read each other's build log.
    """
    import hashlib
    import shutil

    where = f"{Path(torch.__file__).parent}|{torch.__version__}|{shutil.which('ninja')}"
    return hashlib.sha1(SOURCE.read_bytes() + where.encode()).hexdigest()[:10]


@functools.cache
def fused_available() -> bool:
    """Whether the fused operator is built and loaded (builds it on the first call).

    On failure logs ONE warning line (the reason) and returns False; never raises.
    """
    try:
        _build()
        _register_autograd()
    except Exception as err:  # any toolchain failure: compiler, ninja, headers, linker
        reason = " ".join(str(err).split())[:200]
        LOG.warning(
            "fused hash-grid kernel unavailable (%s: %s); using the reference encoding",
            type(err).__name__,
            reason,
        )
        return False
    return True


_REGISTERED = False


def _register_autograd() -> None:
    """Attach the backward rule (and the shape rule for tracing) to the loaded operator."""
    global _REGISTERED
    if _REGISTERED:
        return
    name = f"{LIBRARY}::encode"
    torch.library.register_fake(name)(_encode_fake)
    torch.library.register_autograd(name, _encode_backward, setup_context=_setup_context)
    _REGISTERED = True


def _encode_fake(x: Tensor, table: Tensor, resolutions, *_) -> Tensor:  # noqa: ANN001
    return table.new_empty(x.shape[0], len(resolutions) * table.shape[1])


def _setup_context(ctx, inputs, output) -> None:  # noqa: ANN001
    x, table, resolutions, offsets, sizes, dense = inputs
    ctx.save_for_backward(x, table)
    ctx.layout = GridLayout(list(resolutions), list(offsets), list(sizes), [bool(d) for d in dense])


def _encode_backward(ctx, grad: Tensor) -> tuple:  # noqa: ANN001
    x, table = ctx.saved_tensors
    need_x, need_table = ctx.needs_input_grad[0], ctx.needs_input_grad[1]
    if torch.is_grad_enabled():  # create_graph: keep the backward differentiable
        dx, dtable = _reference_vjp(x, table, grad, ctx.layout, need_x, need_table)
    else:
        dtable, dx = torch.ops.ddnerf_hashgrid.encode_backward(
            grad, x, table, *ctx.layout.op_args(), need_table, need_x
        )
    return (dx if need_x else None), (dtable if need_table else None), None, None, None, None


def _reference_vjp(
    x: Tensor, table: Tensor, grad: Tensor, layout: GridLayout, need_x: bool, need_table: bool
) -> tuple[Tensor | None, Tensor | None]:
    """(gᵀ ∂y/∂x, gᵀ ∂y/∂θ) from the reference encoding's differentiable ops."""
    wrt = [t for t, need in ((x, need_x), (table, need_table)) if need]
    out = reference_encode(x, table, layout)
    grads = iter(torch.autograd.grad(out, wrt, grad, create_graph=True, allow_unused=True))
    dx = next(grads) if need_x else None
    dtable = next(grads) if need_table else None
    return dx, dtable


def flush_denormal_in_pool(on: bool) -> int:
    """Sets (or clears) torch's flush-denormal flag on every thread of torch's OpenMP pool, the
    threads beside the caller that run the parts of a multi-threaded op; returns how many threads
    have it (0: the library is not loaded in this process, or the CPU has no such flag).

    ``torch.set_flush_denormal`` reaches the calling thread only, so with 2 threads half of
    every op's elements would still take the subnormal slow path.
    """
    if not _REGISTERED:
        return 0
    return int(torch.ops.ddnerf_hashgrid.flush_denormal_in_pool(on))


def fused_encode(x: Tensor, table: Tensor, layout: GridLayout) -> Tensor:
    """[y_0(x), ..., y_{L−1}(x)] [N, L · F] of points x [N, 3] in [0, 1]³ (not clamped here)
    from the tables θ [Σ_l T_l, F]; differentiable in both. Call `fused_available` first."""
    return torch.ops.ddnerf_hashgrid.encode(x, table, *layout.op_args())
