"""The team's key over real gloo processes: who may join, forged store entries, forged messages."""

from __future__ import annotations

import re
import time

import pytest
import torch
from gloo import run_group

from ddnerf.comm import GlooExchange, PeerRefused, auth, checkin
from ddnerf.comm.message import FORGED
from ddnerf.comm.schedule import CommConfig
from ddnerf.comm.topology import TopologyConfig, build_graph

pytestmark = pytest.mark.slow

TEAM = b"team key: 32 bytes, from a file!"
OTHER = b"another team's key, also 32 byte"


def _join(rank: int, world_size: int, keys: dict[int, str | None]) -> dict:
    ring = build_graph(TopologyConfig(name="ring"), world_size)
    ex = GlooExchange(ring, rank, timeout_s=20)
    try:
        ex.configure(CommConfig(secret_file=keys[rank], timeout_s=20))
    except PeerRefused as e:
        return {"error": str(e), "peer": e.peer}
    return {"error": None}


def _key_files(tmp_path, keys: dict[int, bytes | None]) -> dict[int, str | None]:
    paths = {}
    for rank, key in keys.items():
        if key is not None:
            (tmp_path / f"key{rank}").write_bytes(key)
            (tmp_path / f"key{rank}").chmod(0o600)
        paths[rank] = None if key is None else str(tmp_path / f"key{rank}")
    return paths


@pytest.mark.parametrize("rogue_key, why", [(OTHER, "does not hold the key"), (None, "has no key")])
def test_a_process_without_the_key_is_refused_by_name(tmp_path, monkeypatch, rogue_key, why):
    monkeypatch.delenv(auth.KEY_ENV, raising=False)
    keys = _key_files(tmp_path, {0: TEAM, 1: TEAM, 2: rogue_key})
    res = run_group(_join, 3, tmp_path, keys, timeout_s=90)
    for rank in (0, 1):
        assert res[rank]["peer"] == 2, res[rank]
        assert res[rank]["error"].startswith(f"agent {rank}: agent 2 (host ")
        assert res[rank]["error"].endswith(
            f") {why} of this team (comm.secret_file): refusing to run with it"
        )


def _forged_entries(rank: int, world_size: int, key: str | None) -> dict:
    """A rogue with the store's address but not the key (played by rank 0's process before
    anyone checks in) writes a stop notice in agent 1's name and check-ins of agent 2. (One
    written after agent 2's real check-in would replace it: the others would wait for agent 2
    until the timeout. The key stops forgeries, not a denial of service.)"""
    if rank == 0:
        forged = auth.Signer(OTHER)
        checkin._store.set("stopped", "agent 1: forged stop")
        checkin._store.set("stopped/1", forged.sign_entry("stopped/1", "agent 1: forged stop"))
        for n in range(1, 4):
            checkin._store.set(f"checkin/{n}/2", "1")
    ex = GlooExchange(build_graph(TopologyConfig(name="ring"), world_size), rank, timeout_s=20)
    ex.configure(CommConfig(secret_file=key, timeout_s=20))  # after the forgeries (a barrier)
    try:
        for n in range(1, 4):
            if rank == 1:  # late, so that the others are waiting when they read the store
                time.sleep(1.0)
            checkin.checkin(20, f"meeting {n}")
    except Exception as e:
        return {"error": str(e)}
    got = ex.exchange(torch.full((4,), float(rank)), 0)
    return {"error": None, "got": {j: t.tolist() for j, t in got.items()}}


def test_forged_store_entries_are_ignored_with_the_key_and_stop_the_team_without(tmp_path):
    keys = _key_files(tmp_path, {0: TEAM})
    signed = run_group(_forged_entries, 3, tmp_path, keys[0], timeout_s=90)
    for rank, res in enumerate(signed):
        assert res["error"] is None, res
        assert res["got"] == {j: [float(j)] * 4 for j in range(3) if j != rank}
    unsigned = run_group(_forged_entries, 3, tmp_path, None, timeout_s=90)
    # without a key the forged notice is believed: the agents waiting for the late agent 1 at
    # the first meeting stop there (a notice ends a wait; one who arrives last has none)
    for rank in (0, 2):
        stopped = rf"agent {rank}: agent 1 stopped \(forged stop\) before meeting 1$"
        assert re.search(stopped, unsigned[rank]["error"]), unsigned[rank]


def _forged_messages(rank: int, world_size: int, key: str) -> dict:
    """Agent 1 passed the key check but signs its messages with another key (as a process that
    took its place on the wire would): its neighbours reject them, the others' go through."""
    ex = GlooExchange(build_graph(TopologyConfig(name="ring"), world_size), rank, timeout_s=20)
    ex.configure(CommConfig(secret_file=key, timeout_s=20))
    if rank == 1:
        ex.auth = auth.Signer(OTHER, ex.auth.session)
    out = []
    for k in range(2):
        got = ex.exchange(torch.full((3,), 10.0 * rank + k), k)
        out.append(sorted(got))
    return {"heard": out, "rejected": ex.ledger.rejected}


def test_forged_messages_over_gloo_are_rejected_and_the_link_is_down(tmp_path):
    keys = _key_files(tmp_path, {0: TEAM})
    res = run_group(_forged_messages, 3, tmp_path, keys[0], timeout_s=90)
    for rank in (0, 2):
        assert res[rank]["heard"] == [[2 - rank]] * 2
        assert res[rank]["rejected"] == [(0, 1, FORGED), (1, 1, FORGED)]
    assert res[1]["heard"] == [[], []]  # its own checks fail too: the others sign with TEAM
