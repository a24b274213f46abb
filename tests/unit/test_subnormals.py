"""The training loop's flag: subnormal floats count as zero within it, and only within it."""

import pytest
import torch

from ddnerf.agent import subnormals_flushed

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
