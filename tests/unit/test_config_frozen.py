"""A validated config is read-only; what a run derives from it is a ``Resolved`` beside it, and
each algorithm's role (server, alone, team) is a property of its class."""

from __future__ import annotations

import copy
import dataclasses
import pickle

import numpy as np
import pytest

from ddnerf.algorithms import ALGORITHMS, Role, role_of
from ddnerf.config import Config, Resolved, to_config
from ddnerf.frozen import FrozenConfigError, is_frozen
from ddnerf.models import FIELDS
from ddnerf.tasks import Partition


@pytest.mark.parametrize(
    "path, value",
    [
        ("train.rounds", 5),
        ("algorithm.rho", 0.1),
        ("agents", 2),
        ("model.width", 8),
        ("dataset.far", 9.0),
        ("topology.name", "line"),
        ("comm.every", 2),
        ("seed", 1),
    ],
)
def test_writing_a_validated_config_raises_naming_the_field(path, value):
    cfg = to_config({})
    *parents, key = path.split(".")
    node = cfg
    for parent in parents:
        node = getattr(node, parent)
    with pytest.raises(FrozenConfigError, match=f"{key}: the config is read-only"):
        setattr(node, key, value)
    with pytest.raises(FrozenConfigError):
        delattr(node, key)


def test_a_frozen_config_equals_its_schema_and_copies_stay_frozen():
    cfg = to_config({"train": {"rounds": 7}})
    assert cfg == Config(train=dataclasses.replace(Config().train, rounds=7))
    assert isinstance(cfg.model, FIELDS["nerf"].config) and type(cfg).__name__ == "Config"
    for copied in (copy.deepcopy(cfg), pickle.loads(pickle.dumps(cfg))):
        assert copied == cfg and is_frozen(copied) and is_frozen(copied.train)
    again = dataclasses.replace(cfg.train, rounds=9)  # a new config, validated and frozen
    assert again.rounds == 9 and cfg.train.rounds == 7 and is_frozen(again)
    with pytest.raises(ValueError, match="train.rounds=0"):
        dataclasses.replace(cfg.train, rounds=0)


def test_resolved_holds_the_derived_values_and_records_them_in_the_config():
    cfg = to_config({"model": {"kind": "hashgrid"}, "train": {"rounds": 12}})
    resolved = Resolved.of(cfg, rounds=12)
    assert resolved == Resolved(rounds=12, rho=FIELDS["hashgrid"].config.RHO)
    assert cfg.algorithm.rho is None  # the config keeps what was given
    record = resolved.record(cfg)
    assert (record["train"]["rounds"], record["algorithm"]["rho"]) == (12, 1e-5)
    given = to_config({"algorithm": {"rho": 0.3}})
    assert Resolved.of(given, 150).rho == 0.3
    dsgd = to_config({"algorithm": {"name": "dsgd"}})
    assert (
        Resolved.of(dsgd, 150).rho is None
        and "rho" not in Resolved.of(dsgd, 150).record(dsgd)["algorithm"]
    )
    with pytest.raises(dataclasses.FrozenInstanceError):
        resolved.rounds = 3


def test_roles_are_properties_of_the_algorithms():
    assert role_of("centralized") is Role.SERVER and role_of("independent") is Role.ALONE
    assert {role_of(name) for name in ("cadmm", "dsgd", "dsgt")} == {Role.TEAM}
    assert role_of("nonsense") is None
    for cls in ALGORITHMS.values():
        assert cls.communicates == (cls.role is Role.TEAM)
    assert [name for name, cls in ALGORITHMS.items() if not cls.overlaps] == ["dsgt"]
    with pytest.raises(ValueError, match="algorithm=dsgt needs this round's values"):
        to_config({"algorithm": {"name": "dsgt"}, "comm": {"overlap": True}})
    server = to_config({"algorithm": {"name": "centralized"}, "agents": 4})
    assert (server.role, server.num_agents, server.agents) == (Role.SERVER, 1, 4)
    alone = to_config({"algorithm": {"name": "independent"}, "agents": 4})
    assert (alone.role, alone.num_agents) == (Role.ALONE, 4)


def test_the_partition_gives_the_server_every_view_and_each_agent_its_own():
    team = [np.array([0, 3]), np.array([1, 4]), np.array([2, 5])]
    server = Partition.of(team, rank=0, server=True)
    np.testing.assert_array_equal(server.mine, np.arange(6))  # the split's order
    assert [p.tolist() for p in server.held] == [[0, 3], [1, 4], [2, 5]]
    agent = Partition.of(team, rank=1)
    assert agent.mine.tolist() == [1, 4] and [p.tolist() for p in agent.held] == [[1, 4]]
    made = []
    lazy = Partition(6, lambda: made.append(1) or team, 0, server=True)
    lazy.mine  # noqa: B018 - the server of a radiance run never needs the team's parts
    assert made == []
    lazy.team, lazy.team  # noqa: B018
    assert made == [1]  # made once
