"""The training loop's flag: subnormal floats count as zero within it, and only within it."""

import pytest
import torch

from ddnerf.agent import subnormals_flushed
from ddnerf.models import hashgrid_kernel

TINY = 1e-39  # below float32's smallest normal number (1.2e-38)


def halved() -> float:
    return float(torch.tensor([TINY], dtype=torch.float32)[0] * 0.5)


def test_subnormals_are_zero_within_and_kept_after() -> None:
    assert halved() > 0
    with subnormals_flushed():
        assert halved() == 0.0
    assert halved() > 0


def test_the_flag_is_cleared_when_training_raises() -> None:
    with pytest.raises(RuntimeError), subnormals_flushed():
        raise RuntimeError("a non-finite loss")
    assert halved() > 0


def zeros_of_halving(n: int = 1 << 20) -> float:
    """The share of n subnormals that a multi-threaded op halves to zero."""
    return float((torch.full((n,), TINY) * 0.5 == 0).float().mean())


@pytest.mark.skipif(  # built at collection: unit tests may not start the compiler later
    not hashgrid_kernel.fused_available(), reason="no C++ toolchain: the fused kernel is off"
)
def test_every_thread_of_a_multi_threaded_op_flushes() -> None:
    """torch's flag alone leaves the pool's other threads keeping subnormals (half of a 2-thread
    op's elements); with the fused kernel's library loaded, every thread flushes."""
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        assert zeros_of_halving() == 0.0
        with subnormals_flushed():
            assert zeros_of_halving() == 1.0
        assert zeros_of_halving() == 0.0
    finally:
        torch.set_num_threads(threads)
