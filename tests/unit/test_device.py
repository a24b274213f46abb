"""train.device on a machine without a GPU: the choice of device, the refusal of ``cuda``, the
host staging of the exchange, rays on the batcher's device, and the default run's field."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from ddnerf.comm.dist import DistInfo, choose_device, use_device
from ddnerf.comm.gloo import host_empty, to_host
from ddnerf.config import Resolved, TrainConfig, check_device, register, to_config
from ddnerf.data.rays import RayBatcher
from ddnerf.data.views import Views
from ddnerf.train import CONF_DIR

register()
no_cuda = pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")


def composed(*overrides: str):
    with initialize_config_dir(CONF_DIR, version_base="1.3"):
        return to_config(compose("config", overrides=list(overrides)))


@pytest.mark.parametrize(
    "setting, local_rank, gpus, want",
    [
        ("cpu", 0, 2, "cpu"),
        ("auto", 1, 0, "cpu"),
        ("auto", 1, 2, "cuda:1"),
        ("auto", 3, 2, "cuda:1"),  # more agents than GPUs: round robin
        ("cuda", 2, 1, "cuda:0"),
    ],
)
def test_choose_device(setting, local_rank, gpus, want):
    assert choose_device(setting, local_rank, gpus) == torch.device(want)


def test_choose_device_refuses_cuda_without_gpus():
    with pytest.raises(ValueError, match="train.device=cuda"):
        choose_device("cuda", 0, 0)


def test_check_device_refuses_in_one_line():
    check_device("cuda", cuda_available=True)
    check_device("auto", cuda_available=False)
    with pytest.raises(ValueError, match=r"^train.device=cuda but CUDA is not available") as e:
        check_device("cuda", cuda_available=False)
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="train.device='gpu' must be one of auto, cpu, cuda"):
        TrainConfig(device="gpu")


@no_cuda
def test_cuda_refused_at_config_time_without_cuda():
    with pytest.raises(ValueError, match="train.device=cuda but CUDA is not available"):
        composed("train.device=cuda")
    info = DistInfo(0, 1, 0, 1, torch.device("cpu"))
    assert use_device(info, "auto").device == torch.device("cpu")


def test_to_host_keeps_host_tensors_and_values():
    t = torch.arange(6, dtype=torch.float32)
    staged = to_host(t)
    assert staged.data_ptr() == t.data_ptr()  # no copy on the CPU
    buf = host_empty(5, torch.float16, pinned=False)
    assert buf.shape == (5,) and buf.dtype == torch.float16 and not buf.is_pinned()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_to_host_stages_gpu_tensors_in_pinned_memory():
    t = torch.arange(6, dtype=torch.float32, device="cuda")
    staged = to_host(t)
    assert staged.device.type == "cpu" and staged.is_pinned()
    assert torch.equal(staged, t.cpu())


def _views(n: int = 2, size: int = 4) -> Views:
    rng = np.random.default_rng(0)
    poses = np.tile(np.eye(4, dtype=np.float32), (n, 1, 1))
    poses[:, 2, 3] = 4.0
    images = rng.uniform(size=(n, size, size, 3)).astype(np.float32)
    names = [f"v{i}" for i in range(n)]
    return Views(images, poses, float(size), size, size, 2.0, 6.0, names)


def test_batcher_lives_on_its_generators_device():
    gen = torch.Generator().manual_seed(0)
    batcher = RayBatcher(_views(), 8, gen)
    batch = batcher.next()
    assert batcher.device == torch.device("cpu") and batch.rgb.device == torch.device("cpu")
    with pytest.raises(ValueError, match="generator is on cpu, its rays on meta"):
        RayBatcher(_views(), 8, gen, device="meta")


def test_same_batches_whatever_the_device_argument():
    a = RayBatcher(_views(), 8, torch.Generator().manual_seed(3)).next()
    b = RayBatcher(_views(), 8, torch.Generator().manual_seed(3), device="cpu").next()
    assert torch.equal(a.origins, b.origins) and torch.equal(a.rgb, b.rgb)


def test_default_run_is_the_fast_field_with_its_step_sizes():
    cfg = composed()
    assert cfg.model.name == "fast" and cfg.train.device == "auto"
    rho = Resolved.of(cfg, cfg.train.rounds).rho
    assert (cfg.algorithm.lr, cfg.algorithm.lr_final, rho) == (1e-2, 1e-3, 1e-5)


@pytest.mark.parametrize(
    "overrides, lr",
    [
        (["model=small"], 5e-3),
        (["model=nerf", "algorithm=dsgd"], 5e-3),
        (["model=small", "+experiment=fast"], 1e-2),
        (["algorithm.lr=0.02"], 0.02),
        (["algorithm=dsgt", "algorithm.lr=0.03"], 0.03),
    ],
)
def test_step_sizes_follow_the_field_unless_overridden(overrides, lr):
    assert composed(*overrides).algorithm.lr == lr


def test_restored_algorithm_state_follows_the_parameters_device():
    from ddnerf.algorithms.base import to_device

    state = {"dual": torch.ones(3), "links": {1: torch.zeros(2)}, "pair": (torch.ones(1), 4)}
    moved = to_device(state, "meta")
    assert moved["dual"].device.type == "meta" and moved["links"][1].device.type == "meta"
    assert moved["pair"][0].device.type == "meta" and moved["pair"][1] == 4
    assert to_device(state, "cpu")["dual"].device.type == "cpu"


def test_a_generator_state_of_another_device_kind_reseeds():
    from ddnerf.state import set_generator_state

    gen = torch.Generator().manual_seed(5)
    saved = gen.get_state()
    first = torch.rand(3, generator=gen)
    assert set_generator_state(gen, saved, fallback_seed=9)
    assert torch.equal(torch.rand(3, generator=gen), first)  # restored exactly
    philox = torch.zeros(16, dtype=torch.uint8)  # the size of a CUDA generator's state
    assert not set_generator_state(gen, philox, fallback_seed=9)
    assert torch.equal(
        torch.rand(3, generator=gen), torch.rand(3, generator=torch.Generator().manual_seed(9))
    )
