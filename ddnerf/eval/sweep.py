"""A sweep's run folders, read and grouped for ``ddnerf report`` (tables: ``sweep_tables``,
plots: ``sweep_plots``).

A run folder is any folder holding ``results.json`` (and usually ``metrics.jsonl``). Runs are
grouped by *scene* (dataset name, plus the basename of ``dataset.root``); within a scene a
*setting* is the agent count and topology, and a run's *label* its algorithm with the
communication conditions and the learning rate. Every algorithm may be run at several learning
rates; only the best run (highest final mean PSNR) per (scene, setting, algorithm) with full
communication (every=1, no drops) enters the comparison.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePath
from typing import Any

from ddnerf.algorithms import Role, role_of

DECENTRALISED = ("cadmm", "dsgd", "dsgt")
CENTRAL_SETTING = "1 agent (all views)"
_NUM = (int, float)
# dotted key -> the type its value must have (None: any value, null included)
REQUIRED: dict[str, type | tuple[type, ...] | None] = {
    "config.dataset.name": str,
    "config.algorithm": dict,
    "algorithm": str,
    "agents": int,
    "topology.name": str,
    "per_agent": list,
    "mean.psnr": None,
    "mean.ssim": None,
    "consensus_distance": None,
    "wall_s": _NUM,
    "communication.every": int,
    "communication.drop_prob": _NUM,
    "communication.per_round_received": list,
    "communication.total_received": list,
    "communication.links_dropped": int,
    "communication.disconnected_rounds": int,
    "communication.raw_views": int,
    "communication.raw_float32_bytes": _NUM,
    "communication.raw_files_bytes": None,  # null when the reader does not know the files
    "communication.raw_has_depth": bool,
}
AGENT_KEYS = ("psnr", "ssim", "bytes_received")


class SweepError(ValueError):
    """A folder or run file that cannot be reported; the message names it and the problem."""


@dataclass(frozen=True)
class Run:
    """One finished run.

    Attributes:
        path: The run folder (as found under the folder given on the command line).
        results: The parsed ``results.json``.
        rows: The parsed ``metrics.jsonl`` rows (empty when the file is absent).
        scene: E.g. ``blender:lego`` or ``procedural``.
        setting: E.g. ``3 agents, ring``; centralized runs: ``1 agent (all views)``.
        label: E.g. ``cadmm every=2 drop=0.1`` or ``dsgd lr=0.005``.
    """

    path: Path
    results: dict[str, Any]
    rows: list[dict[str, Any]]
    scene: str
    setting: str
    label: str

    @property
    def algorithm(self) -> str:
        return self.results["algorithm"]

    @property
    def agents(self) -> int:
        return self.results["agents"]

    @property
    def role(self) -> Role:
        return run_role(self.results)

    @property
    def every(self) -> int:
        return self.results["communication"]["every"]

    @property
    def drop(self) -> float:
        return self.results["communication"]["drop_prob"]

    @property
    def nominal(self) -> bool:
        """Full communication: every round, no dropped links."""
        return self.every == 1 and self.drop == 0

    @property
    def psnr(self) -> float | None:
        return self.results["mean"]["psnr"]

    @property
    def lr(self) -> float | None:
        return self.results["config"]["algorithm"].get("lr")

    def comm(self, key: str) -> Any:
        return self.results["communication"][key]


def scene_of(results: dict[str, Any]) -> str:
    """Dataset name, plus ``:<basename of dataset.root>`` when a root is set."""
    dataset = results["config"]["dataset"]
    root = dataset.get("root")
    return f"{dataset['name']}:{PurePath(root).name}" if root else dataset["name"]


def run_role(results: dict[str, Any]) -> Role:
    """What the run's algorithm made of the team (``algorithms.Role``), by the name results.json
    records; a name no longer in ``ALGORITHMS`` counts as a team's."""
    return role_of(results["algorithm"]) or Role.TEAM


def setting_of(results: dict[str, Any]) -> str:
    """``K agents, <topology>``, or ``1 agent (all views)`` for a server's run (centralized)."""
    if run_role(results) is Role.SERVER:
        return CENTRAL_SETTING
    n = results["agents"]
    return f"{n} agent{'' if n == 1 else 's'}, {results['topology']['name']}"


def label_of(results: dict[str, Any]) -> str:
    """Algorithm, plus ``every=c`` (c != 1), ``drop=p`` (p > 0) and ``lr=…`` (DSGD/DSGT)."""
    comm, parts = results["communication"], [results["algorithm"]]
    if comm["every"] != 1:
        parts.append(f"every={comm['every']}")
    if comm["drop_prob"] > 0:
        parts.append(f"drop={comm['drop_prob']:g}")
    if "lr" in results["config"]["algorithm"]:
        parts.append(f"lr={results['config']['algorithm']['lr']:g}")
    return " ".join(parts)


def _lookup(obj: Any, dotted: str) -> Any:
    for key in dotted.split("."):
        if not isinstance(obj, dict) or key not in obj:
            raise KeyError(dotted)
        obj = obj[key]
    return obj


def _is(value: Any, kind: type | tuple[type, ...]) -> bool:
    """isinstance, except that a bool is no number (JSON true is not 1)."""
    return isinstance(value, kind) and (kind is bool or not isinstance(value, bool))


def check_results(results: Any, where: Path) -> None:
    """Raises SweepError naming ``where`` and the first missing key or mistyped value."""
    if not isinstance(results, dict):
        raise SweepError(f"{where}: expected a JSON object, got {type(results).__name__}")
    for key, kind in REQUIRED.items():
        try:
            value = _lookup(results, key)
        except KeyError:
            raise SweepError(f"{where}: required key '{key}' is missing") from None
        if kind is not None and not _is(value, kind):
            raise SweepError(f"{where}: '{key}' has the wrong type ({type(value).__name__})")
    if not results["per_agent"]:
        raise SweepError(f"{where}: 'per_agent' is empty")
    for i, agent in enumerate(results["per_agent"]):
        missing = [k for k in AGENT_KEYS if not isinstance(agent, dict) or k not in agent]
        if missing:
            raise SweepError(f"{where}: per_agent[{i}] lacks {', '.join(missing)}")
    if not isinstance(results["config"]["algorithm"].get("lr"), _NUM):
        raise SweepError(f"{where}: required key 'config.algorithm.lr' is missing")


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of a ``metrics.jsonl`` (none when it is absent); a broken line is an error."""
    if not path.exists():
        return []
    rows = []
    for n, line in enumerate(_read_text(path).splitlines(), start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as e:
            raise SweepError(f"{path}: line {n} is not valid JSON ({e.msg})") from None
        if not isinstance(row, dict) or "round" not in row or "agent" not in row:
            raise SweepError(f"{path}: line {n} lacks 'round' or 'agent'")
        rows.append(row)
    return rows


def _read_text(path: Path) -> str:
    try:
        return path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise SweepError(f"{path}: cannot be read ({e})") from None


def load_run(results_path: Path) -> Run:
    """Reads one run folder's results.json and metrics.jsonl; raises SweepError if unusable."""
    try:
        results = json.loads(_read_text(results_path))
    except json.JSONDecodeError as e:
        raise SweepError(f"{results_path}: not valid JSON ({e})") from None
    check_results(results, results_path)
    return Run(
        path=results_path.parent,
        results=results,
        rows=read_rows(results_path.parent / "metrics.jsonl"),
        scene=scene_of(results),
        setting=setting_of(results),
        label=label_of(results),
    )


def collect_runs(folders: Sequence[Path]) -> list[Run]:
    """Every run folder under the folders (recursively), sorted by path.

    Raises:
        SweepError: A folder does not exist, none holds a results.json, or one is unusable.
    """
    found: dict[Path, Path] = {}
    for folder in folders:
        if not folder.is_dir():
            raise SweepError(f"{folder}: {'not a folder' if folder.exists() else 'no such folder'}")
        for path in sorted(folder.rglob("results.json")):
            if path.is_file():
                found.setdefault(path.resolve(), path)
    if not found:
        raise SweepError(f"no results.json found under {', '.join(str(f) for f in folders)}")
    return [load_run(p) for p in sorted(found.values())]


def _score(run: Run) -> float:
    return -math.inf if run.psnr is None else run.psnr


def best_by(runs: Sequence[Run], key: Callable[[Run], Hashable]) -> dict[Hashable, Run]:
    """The run with the highest final mean PSNR per key (ties: the first in path order)."""
    best: dict[Hashable, Run] = {}
    for run in runs:
        k = key(run)
        if k not in best or _score(run) > _score(best[k]):
            best[k] = run
    return best


def order(run: Run) -> tuple[int, str]:
    return (run.agents, run.setting)


def comparison_groups(runs: Sequence[Run]) -> dict[str, list[Run]]:
    """Setting -> the runs it is compared with; centralized last under its own setting.

    Each decentralised setting gets the best full-communication run of cadmm, dsgd and dsgt, and
    the best independent run with the same agent count. Independent runs without a decentralised
    setting of their agent count keep their own setting.
    """
    best = best_by([r for r in runs if r.nominal], lambda r: (r.setting, r.algorithm))
    indep = best_by([r for r in best.values() if r.role is Role.ALONE], lambda r: r.agents)
    decentral = sorted((r for r in best.values() if r.algorithm in DECENTRALISED), key=order)
    groups: dict[str, list[Run]] = {}
    for run in decentral:
        if run.setting not in groups:
            group = [best[(run.setting, a)] for a in DECENTRALISED if (run.setting, a) in best]
            groups[run.setting] = group + ([indep[run.agents]] if run.agents in indep else [])
    compared = {r.agents for r in decentral}
    for run in sorted(indep.values(), key=order):
        if run.agents not in compared:
            groups[run.setting] = [run]
    servers = [r for r in best.values() if r.role is Role.SERVER]
    if servers:
        groups[CENTRAL_SETTING] = servers[:1]
    return groups
