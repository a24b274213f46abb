"""What training cost on the wire, beside what sending the raw data to a server would cost.

The paper's Table II: bytes one agent receives per communication round and over the run, against
the centralised alternative of shipping every training image to one machine, counted both as the
paper counts it (float32 tensors) and as the compressed files on disk.
"""

from __future__ import annotations

from typing import Any

from ddnerf.comm.schedule import CommSchedule
from ddnerf.data import Views


def raw_data_cost(views: Views) -> dict[str, Any]:
    """Bytes of every training view as float32 tensors (RGB, plus depth where there is depth)
    and as the files they were read from (None when the reader does not know the files)."""
    pixels = len(views) * views.height * views.width
    channels = 3 + (1 if views.depths is not None else 0)
    files = None if views.file_bytes is None else int(views.file_bytes.sum())
    return {
        "raw_views": len(views),
        "raw_float32_bytes": pixels * channels * 4,
        "raw_files_bytes": files,
        "raw_has_depth": views.depths is not None,
    }


def link_stats(schedule: CommSchedule, rounds: int) -> dict[str, int]:
    """Communication rounds, links dropped and rounds whose graph was disconnected."""
    talked = [k for k in range(rounds) if schedule.communicates(k)]
    return {
        "rounds_communicated": len(talked),
        "links_dropped": sum(schedule.links_dropped(k) for k in talked),
        "disconnected_rounds": sum(len(schedule.components(k)) > 1 for k in talked),
    }


def communication_summary(
    schedule: CommSchedule,
    rounds: int,
    message_bytes: int,
    received: list[int],
    raw: dict[str, Any],
) -> dict[str, Any]:
    """The ``communication`` block of results.json; ``received`` is each agent's total."""
    stats = link_stats(schedule, rounds)
    n = max(stats["rounds_communicated"], 1)
    return {
        "every": schedule.comm.every,
        "drop_prob": schedule.comm.drop_prob,
        "message_bytes": message_bytes,
        **stats,
        "per_round_received": [r / n for r in received],
        "total_received": list(received),
        **raw,
    }


def format_traffic(comm: dict[str, Any]) -> str:
    """The printed Table II of one run, MB = 10⁶ bytes, per-agent values as the agents' mean."""
    mb = 1e6
    agents = max(len(comm["total_received"]), 1)
    per_round = sum(comm["per_round_received"]) / agents
    total = sum(comm["total_received"]) / agents
    depth = " + depth" if comm["raw_has_depth"] else ""
    raw = comm["raw_float32_bytes"]
    rows = [
        (f"all raw training data, float32 ({comm['raw_views']} views{depth})", raw / mb),
        (
            "all raw training data, files on disk",
            None if comm["raw_files_bytes"] is None else comm["raw_files_bytes"] / mb,
        ),
        ("received per communication round, per agent", per_round / mb),
        (f"received in the run, per agent ({comm['rounds_communicated']} rounds)", total / mb),
    ]
    lines = [f"{'communication':<60}{'MB':>12}"]
    for name, value in rows:
        lines.append(f"{name:<60}{'n/a' if value is None else f'{value:.4f}':>12}")
    if total:
        lines.append(f"raw float32 data / received per agent: {raw / total:.1f}×")
    if comm["links_dropped"] or comm["disconnected_rounds"]:
        lines.append(
            f"links dropped: {comm['links_dropped']}; rounds with a disconnected graph: "
            f"{comm['disconnected_rounds']}"
        )
    return "\n".join(lines)
