"""Checkpoints: each agent's whole state on disk, written atomically, and the rule for resuming.

Layout in the run folder::

    checkpoints/round-000050/agent-0.pt     the state agent 0 starts round 50 with
    checkpoints/round-000050/agent-1.pt
    checkpoints/round-000150/agent-0.pt     after the last round: the trained model
    stopped.json                            written when an agent stopped on a non-finite loss

A file holds the format version, what it belongs to (agents, algorithm, model and its parameter
count, the agent's rank), the config and what the run resolved from it (``config.Resolved``:
its rounds and ρ), the round, the algorithm's state (Θ, duals or trackers, optimiser
state, step count), the random-number generators, the byte ledger and the metric
accumulators: enough to continue bit for bit. Files are written to a temporary name, flushed
and renamed, so a crash mid-write never leaves a corrupt checkpoint under a real name. They
hold only tensors, numbers, strings and lists, and load with ``torch.load(weights_only=True)``.

A run resumes from the newest round for which every agent has a file (agents agree on it over
the group, so this works when each machine keeps its own run folder).
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ddnerf.io import write_json, write_torch

FORMAT = 3
"""Version of the checkpoint layout; a file of another version is refused. 2: the run's
``resolved`` values and every codec setting (``comm.<field>``) in the identity. 3: C-ADMM's
screen (Θ⁰, each link's earlier pairs, the refusals with their tests) instead of its distance
histories."""
STOPPED = "stopped.json"
_ROUND = re.compile(r"round-(\d+)")


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: unreadable, another format, or another run's."""


def round_dir(run_dir: Path, round: int) -> Path:
    """``<run>/checkpoints/round-<round, 6 digits>``."""
    return Path(run_dir) / "checkpoints" / f"round-{round:06d}"


def agent_path(run_dir: Path, round: int, rank: int) -> Path:
    """The file of agent ``rank`` for ``round``."""
    return round_dir(run_dir, round) / f"agent-{rank}.pt"


def save(path: Path, state: dict[str, Any]) -> None:
    """Writes ``state`` to ``path`` atomically (``ddnerf.io.write_torch``)."""
    write_torch(path, state)


def load(path: Path) -> dict[str, Any]:
    """Reads a checkpoint with ``weights_only=True`` and checks its format version.

    Raises:
        CheckpointError: the file cannot be read, or is not a ddnerf checkpoint of this format.
    """
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # a truncated or foreign file: pickle, zip and torch errors alike
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise CheckpointError(f"{path}: not a readable checkpoint ({first})") from None
    if not isinstance(state, dict) or "format" not in state:
        raise CheckpointError(f"{path}: not a ddnerf checkpoint (no format version)")
    if state["format"] != FORMAT:
        raise CheckpointError(
            f"{path}: checkpoint format {state['format']}, this ddnerf reads format {FORMAT}"
        )
    return state


def check_identity(path: Path, stored: dict[str, Any], expected: dict[str, Any]) -> None:
    """Refuses a checkpoint written by another team, algorithm or model.

    Raises:
        CheckpointError: one line naming the file and the first field that differs.
    """
    labels = {
        "agents": "agents",
        "rank": "agent rank",
        "algorithm": "algorithm.name",
        "model": "model config",
        "parameters": "model parameters",
        # the codec's settings, each named as in the config (CodecSpec.identity)
        **{key: key for key in expected if key.startswith("comm.")},
    }
    for key, label in labels.items():
        if stored.get(key) != expected.get(key):
            have, want = stored.get(key), expected.get(key)
            if key == "model":
                diff = sorted(
                    k for k in set(have or {}) | set(want) if (have or {}).get(k) != want.get(k)
                )
                have = {k: (have or {}).get(k) for k in diff}
                want = {k: want.get(k) for k in diff}
            raise CheckpointError(
                f"{path}: written by a run with {label} {have}, but this run has {want}; "
                "resume with the same settings, or pick another hydra.run.dir"
            )


IGNORED_ON_RESUME = ("fault.", "train.progress", "train.timeout_s", "comm.timeout_s")
"""Settings a resumed run may change without a word: faults, the progress bar, waits."""


def changed_settings(stored: dict[str, Any], now: dict[str, Any]) -> list[str]:
    """``key: old -> new`` for each setting of the nested configs that differs, in key order,
    leaving out ``IGNORED_ON_RESUME``."""

    def flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
        out = {}
        for key, value in d.items():
            if isinstance(value, dict):
                out.update(flat(value, f"{prefix}{key}."))
            else:
                out[f"{prefix}{key}"] = value
        return out

    old, new = flat(stored), flat(now)
    return [
        f"{key}: {old.get(key)} -> {new.get(key)}"
        for key in sorted(set(old) | set(new))
        if old.get(key) != new.get(key) and not key.startswith(IGNORED_ON_RESUME)
    ]


def rounds_of(run_dir: Path, rank: int) -> list[int]:
    """The rounds for which agent ``rank`` has a checkpoint file, ascending."""
    root = Path(run_dir) / "checkpoints"
    if not root.is_dir():
        return []
    found = []
    for d in root.iterdir():
        m = _ROUND.fullmatch(d.name)
        if m and (d / f"agent-{rank}.pt").is_file():
            found.append(int(m.group(1)))
    return sorted(found)


def newest_common(rounds_per_agent: list[list[int]]) -> int | None:
    """The newest round every agent has a checkpoint of, or None."""
    common = set(rounds_per_agent[0]).intersection(*map(set, rounds_per_agent[1:]))
    return max(common) if common else None


def prune(run_dir: Path, rank: int, keep_from: int) -> None:
    """Deletes agent ``rank``'s checkpoints of rounds before ``keep_from`` (and empty folders).

    Call it only once every agent has written round ``keep_from``: until then an older round
    may be the newest common one.
    """
    for k in rounds_of(run_dir, rank):
        if k < keep_from:
            agent_path(run_dir, k, rank).unlink(missing_ok=True)
            try:
                round_dir(run_dir, k).rmdir()
            except OSError:
                pass  # another agent's file is still there, or it is already gone


def write_stopped(run_dir: Path, record: dict[str, Any]) -> Path:
    """Marks the run as stopped by an agent (``stopped.json``): a restart must not resume it."""
    path = Path(run_dir) / STOPPED
    write_json(path, record)
    return path


def read_stopped(run_dir: Path) -> dict[str, Any] | None:
    """The record ``write_stopped`` left, or None."""
    path = Path(run_dir) / STOPPED
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {"reason": f"{path} exists but cannot be read"}


def load_model(path: Path) -> nn.Module:
    """The trained field stored in a checkpoint, as an ``nn.Module`` (e.g. the final round's).

    Example::

        model = load_model("outputs/run/checkpoints/round-000150/agent-0.pt")
    """
    from ddnerf.algorithms.flat import FlatParameters
    from ddnerf.models import FIELDS, build_model

    state = load(path)
    settings = state["identity"]["model"]
    model = build_model(FIELDS[settings["kind"]].config(**settings))
    flat = FlatParameters(model)
    params = state["algorithm"]["params"]
    if params.numel() != flat.numel:
        raise CheckpointError(
            f"{path}: holds {params.numel()} parameters, its model has {flat.numel}"
        )
    with torch.no_grad():
        flat.data.copy_(params)
    load_buffers(model, state.get("buffers", {}))
    return model


def load_buffers(model: nn.Module, buffers: dict[str, torch.Tensor]) -> None:
    """Copies a checkpoint's buffers (e.g. an occupancy grid) into ``model``'s, by name."""
    own = dict(model.named_buffers())
    for name, value in buffers.items():
        if name not in own or own[name].shape != value.shape:
            raise CheckpointError(f"the checkpoint's buffer {name} does not fit this model")
        own[name].copy_(value)
