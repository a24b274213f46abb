"""One schema per kind: a key that is not a setting of the chosen kind is refused in one line.

Each dataset reader, field kind and algorithm has its own schema, found through its registry;
``conf/<group>/*.yaml`` presets start from their kind's schema. These tests compose the real
``conf/`` tree with Hydra's compose API (no processes) and build configs from dicts, as child
processes and checkpoints do.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from ddnerf.algorithms import ALGORITHMS
from ddnerf.comm.topology import TOPOLOGY_SCHEMAS
from ddnerf.config import KINDED, Resolved, one_line, register, schemas, to_config
from ddnerf.data import DATASETS
from ddnerf.models import FIELDS
from ddnerf.tasks import TASKS
from ddnerf.train import CONF_DIR, team_size

register()


def composed(*overrides: str):
    """The run's config as ``python -m ddnerf.train <overrides>`` composes and builds it."""
    with initialize_config_dir(CONF_DIR, version_base="1.3"):
        return to_config(compose("config", overrides=list(overrides)))


def refusal(*overrides: str) -> str:
    """The one line a bad command line gets."""
    with pytest.raises(Exception) as info:
        composed(*overrides)
    line = one_line(info.value)
    assert "\n" not in line
    return line


def test_a_foreign_key_on_the_command_line_is_refused_naming_the_kind_and_its_settings():
    line = refusal("algorithm=dsgd", "algorithm.rho=0.5")
    assert line.startswith("algorithm.rho: not a setting of dsgd (its settings: ")
    assert "lr, lr_final, mixing" in line and "rho" not in line.split("(", 1)[1]
    line = refusal("model=small", "model.w_depth=1")
    assert line.startswith("model.w_depth: not a setting of nerf (model=small)")
    assert "n_fine" in line and "w_depth" not in line.split("settings:", 1)[1]
    assert refusal("algorithm=independent", "algorithm.mixing=uniform").startswith(
        "algorithm.mixing: not a setting of independent"
    )
    assert refusal("dataset=llff", "dataset.root=x", "dataset.near=1").startswith(
        "dataset.near: not a setting of llff"
    )


@pytest.mark.parametrize(
    "settings, line",
    [
        ({"algorithm": {"name": "dsgd", "rho": 0.5}}, "algorithm.rho: not a setting of dsgd"),
        ({"model": {"name": "small", "w_depth": 1}}, "model.w_depth: not a setting of nerf"),
        ({"model": {"kind": "sdf", "skips": [1]}}, "model.skips: not a setting of sdf"),
        ({"dataset": {"name": "blender", "root": "x", "frames": 3}}, "dataset.frames: not a"),
        ({"model": {"kind": "grid"}}, "model.kind='grid' is unknown; valid: hashgrid, nerf, sdf"),
        ({"algorithm": {"name": "adm"}}, "algorithm.name='adm' is unknown; valid: cadmm,"),
        ({"topology": {"p": 0.3}}, "topology.p: not a setting of ring (it has no settings)"),
        ({"topology": {"name": "disk", "period": 5}}, "topology.period: not a setting of disk"),
        ({"topology": {"name": "grid", "radius": 1}}, "topology.radius: not a setting of grid"),
        ({"train": {"frames_per_round": 3}}, "train.frames_per_round=3 is read by RGB-D mapping"),
        ({"train": {"mode": "online"}}, "train.mode=online is read by RGB-D mapping only"),
        ({"train": {"round_s": 0.5}}, "train.round_s=0.5 is read by RGB-D mapping only"),
    ],
)
def test_a_foreign_key_in_a_settings_dict_is_refused_in_one_line(settings, line):
    with pytest.raises(ValueError) as info:
        to_config(settings)
    assert str(info.value).startswith(line) and "\n" not in str(info.value)


def test_a_kind_changed_under_its_preset_is_refused():
    line = refusal("+experiment=fast", "model.kind=sdf")
    assert line.startswith("model.kind='sdf' does not match the preset's schema")
    line = refusal("topology=ring", "topology.name=disk")
    assert line.startswith("topology.name='disk' does not match the preset's schema")


def test_each_topology_preset_takes_only_its_familys_settings():
    assert refusal("topology.radius=2").startswith("topology.radius: not a setting of ring")
    assert refusal("topology=disk", "topology.period=9").startswith(
        "topology.period: not a setting of disk (its settings: radius, seed)"
    )
    moving = composed("topology=proximity", "topology.radius=3")
    assert (moving.topology.radius, moving.topology.period) == (3.0, 50)


def test_the_mapping_keys_pass_in_a_mapping_run_and_at_their_defaults_elsewhere():
    room = composed("+experiment=room", "train.frames_per_round=3", "train.round_s=0.5")
    assert (room.train.frames_per_round, room.train.round_s) == (3, 0.5)
    assert composed("train.frames_per_round=5").train.frames_per_round == 5  # the default


def test_the_kinds_come_from_the_registries():
    assert set(schemas("topology")) == set(TOPOLOGY_SCHEMAS)
    assert set(schemas("dataset")) == set(DATASETS)
    assert set(schemas("model")) == set(FIELDS)
    assert set(schemas("algorithm")) == set(ALGORITHMS)
    for kind in FIELDS.values():  # every field kind is trained by a registered task
        assert kind.config.TASK in TASKS


def test_every_preset_composes_to_its_kinds_schema():
    key = KINDED
    for group in KINDED:
        for preset in sorted(Path(CONF_DIR, group).glob("*.yaml")):
            extra = [] if group != "dataset" else ["dataset.root=x"]
            if preset.stem == "rosbag":  # a bag and where its poses come from
                extra = ["dataset.bags=[robot0.bag]", "dataset.pose_topic=/pose"]
            if preset.stem == "custom" and group == "topology":  # its edges: no default
                extra = ["topology.edges=[[0,1],[1,2],[0,2]]"]
            cfg = composed(f"{group}={preset.stem}", *extra)
            node = getattr(cfg, group)
            assert isinstance(node, schemas(group)[getattr(node, key[group])])


def test_presets_keep_their_values():
    fast = composed("+experiment=fast")
    assert (fast.model.width, fast.model.n_coarse, fast.model.hash_log2_table) == (64, 128, 14)
    assert (fast.algorithm.lr, rho(fast)) == (0.01, 1e-5)
    room = composed("+experiment=room")
    assert (room.model.hash_levels, room.model.chunk, room.algorithm.primal_steps) == (8, 4096, 20)
    assert rho(room) == 1e-2 and room.dataset.frames == 80
    small = composed("model=small")
    assert (small.model.depth, small.model.width, small.model.n_fine) == (4, 64, 32)
    assert rho(small) == 1e-3 and not small.model.fine
    assert composed("algorithm=dsgd").algorithm.reset_optimizer is False
    assert composed("model=fast").model.n_coarse_ndc == 32
    assert composed("model=fast").algorithm.betas == fast.algorithm.betas == [0.9, 0.99]
    assert small.algorithm.betas == [0.9, 0.999]


def test_every_algorithm_keeps_one_optimiser_unless_told_and_warms_its_momentum():
    """Training alone, DSGD and DSGT keep one Adam; C-ADMM keeps one on its data gradient
    (``primal=prox``) and rebuilds Adam each round only with ``primal=adam``. Training alone and
    C-ADMM warm β1 up over 30 % of the run; DSGD and DSGT keep their tuned β1 from the start."""
    for name in ("centralized", "independent", "dsgd", "dsgt"):
        assert composed(f"algorithm={name}").algorithm.reset_optimizer is False, name
    cadmm = composed("algorithm=cadmm").algorithm
    assert cadmm.primal == "prox" and cadmm.momentum_warmup == 0.3
    for name, warmup in (("centralized", 0.3), ("independent", 0.3), ("dsgd", 0.0)):
        assert composed(f"algorithm={name}").algorithm.momentum_warmup == warmup, name
    reset = composed("algorithm=centralized", "algorithm.reset_optimizer=true").algorithm
    assert reset.reset_optimizer is True


def rho(cfg) -> float | None:
    """The run's ρ (``config.Resolved``)."""
    return Resolved.of(cfg, rounds=1).rho


def test_rho_is_the_field_kinds_unless_given():
    assert composed("model=tiny").algorithm.rho is None  # the config keeps what was given
    assert rho(composed("model=tiny")) == FIELDS["nerf"].config.RHO
    assert rho(composed("model=fast")) == FIELDS["hashgrid"].config.RHO
    assert rho(composed("model=fast", "algorithm.rho=0.3")) == 0.3
    assert not hasattr(composed("algorithm=dsgd").algorithm, "rho")
    assert rho(composed("algorithm=dsgd")) is None


def test_every_schema_field_has_a_docstring_entry():
    for group in KINDED:
        for schema in set(schemas(group).values()):
            docs = "".join(c.__doc__ or "" for c in schema.__mro__)
            for f in dataclasses.fields(schema):
                assert f"{f.name}:" in docs, f"{schema.__name__}.{f.name} has no docstring"


def test_team_size_is_torchruns_world_size_unless_given():
    assert team_size("cadmm", True, "2") == 2
    assert team_size("cadmm", False, "2") == 3  # without torchrun: the default
    assert team_size("centralized", True, "1") == 3  # the server trains for the default team
    assert composed().agents == 3 and composed("agents=5").agents == 5


def test_the_apartment_preset_derives_its_budget_and_hold_out_from_the_data():
    cfg = composed("+experiment=apartment")  # as the README gives it: no team size
    assert (cfg.dataset.name, cfg.dataset.trajectories, cfg.train.rounds) == ("apartment", 3, None)
    assert rho(cfg) == FIELDS["sdf"].config.RHO and cfg.task == "mapping"
    other = composed("+experiment=apartment", "agents=2", "dataset=replica", "dataset.root=x")
    assert other.dataset.trajectories == 2  # any Replica folder: one trajectory per robot
    server = composed("+experiment=apartment", "algorithm=centralized")
    assert server.dataset.trajectories == 3  # the server holds the default team's trajectories
    with pytest.raises(ValueError, match="dataset.rooms=0 must be an integer in 2..6"):
        to_config({"dataset": {"name": "apartment", "rooms": 0}})
    with pytest.raises(ValueError, match="model.culling='icp' is unknown"):
        to_config({"model": {"kind": "sdf", "culling": "icp"}})


def test_adams_betas_reach_the_optimiser_and_bad_ones_are_refused():
    from types import SimpleNamespace

    import torch
    from torch import nn

    from ddnerf.algorithms.base import Algorithm

    def optimiser(**settings):
        overrides = (f"algorithm.{k}={v}" for k, v in settings.items())
        cfg = composed("algorithm=centralized", "model=small", *overrides)
        flat = SimpleNamespace(params=[nn.Parameter(torch.zeros(3))])
        state = SimpleNamespace(cfg=cfg.algorithm, flat=flat, step_count=0, total_steps=10)
        state.optimizer_lr = lambda: Algorithm.optimizer_lr(state)
        return Algorithm._new_optimizer(state)

    assert optimiser().defaults["betas"] == (0.9, 0.999)
    assert optimiser(betas="[0.8,0.95]").defaults["betas"] == (0.8, 0.95)
    assert "betas" not in optimiser(optimizer="sgd").defaults
    for bad in ("[0.9,1.0]", "[0.9]", "[-0.1,0.99]"):
        with pytest.raises(ValueError, match=r"algorithm\.betas"):
            optimiser(betas=bad)


def test_a_liar_outside_the_team_is_refused_naming_the_field():
    lie = ["fault.byzantine=sign", "fault.byzantine_round=0", "fault.also_lying=[1,5]"]
    line = refusal("agents=3", *lie)
    assert "fault.also_lying=[1, 5]: [5] not agents of this run (agents 0..2)" in line


def test_momentum_warmup_raises_beta1_linearly_in_the_optimiser():
    import quadratic

    from ddnerf.algorithms.config import momentum_beta1
    from ddnerf.algorithms.local import LocalConfig
    from ddnerf.comm import LoopbackHub
    from ddnerf.comm.topology import TopologyConfig, build_graph

    assert [momentum_beta1(0.9, 0.3, s, 100) for s in (0, 15, 30, 90)] == pytest.approx(
        [0.0, 0.45, 0.9, 0.9]
    )
    assert momentum_beta1(0.9, 0.0, 0, 100) == 0.9
    cfg = LocalConfig(name="centralized", primal_steps=1, lr=0.05, lr_final=0.05,
                      momentum_warmup=0.5)
    hub = LoopbackHub(build_graph(TopologyConfig(name="ring"), 1))

    def run(exchange):
        algo = quadratic.make_agent(0, 2, exchange, cfg, 10)  # one of two agents' data
        seen = []
        for k in range(10):
            algo.round(k)
            seen.append(algo.optimizer.param_groups[0]["betas"])
        return seen

    (seen,) = hub.run(run)
    assert [b1 for b1, _ in seen] == pytest.approx([0.9 * min(1, s / 5) for s in range(10)])
    assert all(b2 == 0.999 for _, b2 in seen)
    with pytest.raises(ValueError, match=r"algorithm\.momentum_warmup=1.5"):
        LocalConfig(momentum_warmup=1.5)
    line = refusal("algorithm=centralized", "algorithm.momentum_warmup=-0.1")
    assert "momentum_warmup" in line
