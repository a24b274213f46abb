"""The team's key: key files, message tags, and signed exchanges between loopback agents."""

from __future__ import annotations

import logging
import os

import pytest
import torch

from ddnerf.comm import HEADER_BYTES, LoopbackHub, PeerRefused, auth
from ddnerf.comm.message import FORGED
from ddnerf.comm.schedule import CommConfig
from ddnerf.comm.topology import TopologyConfig, build_graph

KEY = b"0123456789abcdef0123456789abcdef"


def key_file(tmp_path, data: bytes = KEY + b"\n", mode: int = 0o600, name: str = "key"):
    path = tmp_path / name
    path.write_bytes(data)
    path.chmod(mode)
    return path


def test_the_key_is_the_file_without_its_trailing_newline(tmp_path):
    assert auth.load_key(key_file(tmp_path)) == KEY


@pytest.mark.parametrize(
    "data, message",
    [(b"short\n", "holds 5 bytes; at least 16"), (b"", "holds 0 bytes"), (None, "cannot read")],
)
def test_an_unusable_key_file_is_refused_in_one_line_naming_it(tmp_path, data, message):
    path = tmp_path / "missing" if data is None else key_file(tmp_path, data)
    with pytest.raises(auth.KeyFileError, match=message) as e:
        auth.load_key(path)
    assert str(e.value).startswith(f"comm.secret_file={path}: ") and "\n" not in str(e.value)


def test_a_key_file_others_can_read_is_warned_about_without_the_key(tmp_path, caplog):
    with caplog.at_level(logging.WARNING, logger="ddnerf"):
        auth.load_key(key_file(tmp_path, mode=0o644))
    assert "can be read by other users (mode 0o644)" in caplog.text
    assert KEY.decode() not in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="ddnerf"):
        auth.load_key(key_file(tmp_path, name="private"))
    assert caplog.text == ""


def test_the_key_comes_from_the_config_or_else_the_environment(tmp_path, monkeypatch):
    monkeypatch.delenv(auth.KEY_ENV, raising=False)
    assert auth.signer_for(None) is None
    monkeypatch.setenv(auth.KEY_ENV, str(tmp_path / "absent"))
    with pytest.raises(auth.KeyFileError, match=f"^{auth.KEY_ENV}="):
        auth.signer_for(None)
    signer = auth.signer_for(str(key_file(tmp_path)))
    assert KEY.decode() not in repr(signer)


def test_a_blank_secret_file_setting_is_refused():
    with pytest.raises(ValueError, match="comm.secret_file=' ' must be a path or null"):
        CommConfig(secret_file=" ")


def test_a_tag_binds_the_payload_the_link_the_round_and_the_session():
    signer = auth.Signer(KEY, session=bytes(range(16)))
    x = torch.arange(6, dtype=torch.float32)
    tag = signer.message_tags(x, 0, [1], 3)[1]
    assert len(tag) == auth.TAG_BYTES and signer.message_ok(x, 0, 1, 3, tag)
    flipped = x.clone()
    flipped.view(torch.uint8)[5] ^= 1  # one bit of one value
    assert not signer.message_ok(flipped, 0, 1, 3, tag)
    assert not signer.message_ok(x.double(), 0, 1, 3, tag)  # same values, other dtype
    assert not signer.message_ok(x, 2, 1, 3, tag)  # another sender
    assert not signer.message_ok(x, 0, 2, 3, tag)  # another receiver
    assert not signer.message_ok(x, 0, 1, 4, tag)  # a replay in another round
    assert not auth.Signer(KEY, session=bytes(16)).message_ok(x, 0, 1, 3, tag)  # other attempt
    assert not auth.Signer(KEY[::-1]).message_ok(x, 0, 1, 3, tag)  # another key
    assert not signer.message_ok(x, 0, 1, 3, None) and not signer.message_ok(x, 0, 1, 3, b"")
    # one pass for many receivers gives each receiver's own tag
    tags = signer.message_tags(x, 0, [1, 2], 3)
    assert tags[1] == tag and tags[2] != tag and signer.message_ok(x, 0, 2, 3, tags[2])


def test_store_entries_verify_only_unchanged_and_under_their_label():
    signer = auth.Signer(KEY, session=b"s" * 16)
    entry = signer.sign_entry("stopped/1", "agent 1: non-finite loss in round 3")
    assert signer.open_entry("stopped/1", entry) == "agent 1: non-finite loss in round 3"
    assert signer.open_entry("stopped/2", entry) is None
    assert signer.open_entry("stopped/1", entry.replace("round 3", "round 4")) is None
    assert signer.open_entry("stopped/1", "agent 1: forged") is None
    assert auth.Signer(KEY, session=b"t" * 16).open_entry("stopped/1", entry) is None


def _signed_rounds(ex, rounds: int = 3):
    out = []
    for k in range(rounds):
        got = ex.exchange(torch.full((5,), 10.0 * ex.rank + k), k)
        out.append({j: t.tolist() for j, t in got.items()})
    return out, ex.ledger.rejected, ex.ledger.sent


def _configured(hub: LoopbackHub, path, keys: dict[int, bytes] | None = None):
    def agent(ex):
        ex.configure(CommConfig(secret_file=str(path)))
        if keys and ex.rank in keys:
            ex.auth = auth.Signer(keys[ex.rank])
        return _signed_rounds(ex)

    return hub.run(agent)


def test_signed_loopback_agents_hear_each_other_and_count_the_tag(tmp_path):
    path = key_file(tmp_path)
    results = _configured(LoopbackHub(build_graph(TopologyConfig(name="ring"), 3)), path)
    for rank, (got, rejected, sent) in enumerate(results):
        assert rejected == []
        neighbours = [j for j in range(3) if j != rank]
        assert got == [{j: [10.0 * j + k] * 5 for j in neighbours} for k in range(3)]
        assert sent == 3 * 2 * (HEADER_BYTES + auth.TAG_BYTES + 5 * 4)


def test_a_forged_message_is_rejected_and_counted_and_the_link_is_down(tmp_path):
    """Agent 2 signs with a key that is not the team's: its neighbours drop every message."""
    path = key_file(tmp_path)
    hub = LoopbackHub(build_graph(TopologyConfig(name="ring"), 3))
    results = _configured(hub, path, keys={2: b"not the team key, 32 bytes long!"})
    for rank in (0, 1):
        got, rejected, _ = results[rank]
        assert all(2 not in r for r in got) and all(len(r) == 1 for r in got)
        assert rejected == [(k, 2, FORGED) for k in range(3)]


def test_a_message_altered_on_the_way_is_rejected(tmp_path, monkeypatch):
    path = key_file(tmp_path)
    hub = LoopbackHub(build_graph(TopologyConfig(name="line"), 2))
    real = hub._collect

    def tamper(rank, out):
        got = real(rank, out)
        if rank == 1:
            k, payload, tag = got[0]
            got[0] = (k, payload + 1e-7 * (k == 1), tag)  # changes round 1's values only
        return got

    monkeypatch.setattr(hub, "_collect", tamper)
    got, rejected, _ = _configured(hub, path)[1]
    assert [list(r) for r in got] == [[0], [], [0]] and rejected == [(1, 0, FORGED)]


def test_an_unusable_key_file_stops_the_agent_in_one_line(tmp_path):
    hub = LoopbackHub(build_graph(TopologyConfig(name="line"), 2))
    ex = hub.exchange_for(0)
    with pytest.raises(PeerRefused, match=r"^agent 0: comm.secret_file=.*cannot read"):
        ex.configure(CommConfig(secret_file=str(tmp_path / "nope")))


def test_the_environment_key_is_used_when_the_config_names_none(tmp_path, monkeypatch):
    monkeypatch.setenv(auth.KEY_ENV, str(key_file(tmp_path)))
    ex = LoopbackHub(build_graph(TopologyConfig(name="line"), 2)).exchange_for(0)
    ex.configure(CommConfig())
    assert ex.auth is not None and ex.header_bytes == HEADER_BYTES + auth.TAG_BYTES
    assert os.environ[auth.KEY_ENV] != KEY.decode()
