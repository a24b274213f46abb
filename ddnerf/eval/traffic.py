"""What training cost on the wire, beside what sending the raw data to a server would cost.

The paper's Table II: bytes one agent receives per communication round and over the run, against
the centralised alternative of shipping every training image to one machine, counted both as the
paper counts it (float32 tensors) and as the compressed files on disk; and the break-even
point: the image size and frame count above which the team's weight traffic is smaller than
sending the image files, with the paper's scale as a labelled calculation.
"""

from __future__ import annotations

import math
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
        "raw_height": views.height,
        "raw_width": views.width,
        "raw_float32_bytes": pixels * channels * 4,
        "raw_files_bytes": files,
        "raw_has_depth": views.depths is not None,
    }


PAPER_SCALE = {
    "label": "paper scale (a calculation, not a run)",
    "agents": 3,
    "neighbours": 2,
    "message_bytes": 6_600_000,
    "frames": 100,
    "height": 800,
    "width": 800,
    "png_bytes_per_pixel": 1.2,
}
"""The assumptions of the paper-scale row: a 6.6 MB float32 model (the paper's), sent to 2
neighbours on a 3-agent ring, against 100 training frames of 800×800 (Blender's size) whose PNG
files take about 1.2 bytes per pixel (lego's 800×800 PNGs: about 0.75 MB each)."""


def break_even(team_bytes: float, frames: int, height: int, width: int, per_pixel: float) -> dict:
    """Where sending the images would cost as much as the team's traffic ``T`` (bytes summed
    over agents), for images costing ``b`` bytes per pixel:

    - frames at this resolution: ``N* = ⌈T / (b H W)⌉``;
    - resolution at this frame count: the aspect ratio kept, scaled by
      ``s = √(T / (b N H W))``: ``⌈s W⌉ × ⌈s H⌉``.

    Above either, the images are larger than the traffic. Returns None values when ``b`` is 0.
    """
    if per_pixel <= 0 or frames <= 0 or height <= 0 or width <= 0:
        return {"frames": None, "width": None, "height": None}
    scale = math.sqrt(team_bytes / (per_pixel * frames * height * width))
    return {
        "frames": math.ceil(team_bytes / (per_pixel * height * width)),
        "width": math.ceil(scale * width),
        "height": math.ceil(scale * height),
    }


def break_even_table(received: list[int], raw: dict[str, Any]) -> dict[str, Any]:
    """The ``break_even`` block: the team's received bytes against the raw data, per unit of
    raw data (file bytes, float32 bytes) and where the two meet (:func:`break_even`)."""
    team = float(sum(received))
    frames, h, w = raw["raw_views"], raw.get("raw_height", 0), raw.get("raw_width", 0)
    pixels = max(frames * h * w, 1)
    out: dict[str, Any] = {"team_received_bytes": int(team)}
    for kind, total in (("files", raw["raw_files_bytes"]), ("float32", raw["raw_float32_bytes"])):
        if total is None or not h:
            out[kind] = None
            continue
        per_pixel = total / pixels
        out[kind] = {
            "bytes": int(total),
            "bytes_per_pixel": per_pixel,
            "team_over_raw": team / total if total else None,
            **break_even(team, frames, h, w, per_pixel),
        }
    return out


def paper_scale(rounds: int, ratio: float = 1.0, scale: dict[str, Any] = PAPER_SCALE) -> dict:
    """The paper-scale calculation: the team's traffic over ``rounds`` rounds at this run's
    compression ``ratio`` (float32 bytes over bytes sent), ``T = n · |N| · R · M / ratio``,
    against the PNG files of its frames, ``F = N H W b``; and the rounds below which the
    traffic is smaller, ``R* = F ratio / (n |N| M)``."""
    per_round = scale["agents"] * scale["neighbours"] * scale["message_bytes"] / max(ratio, 1e-12)
    files = scale["frames"] * scale["height"] * scale["width"] * scale["png_bytes_per_pixel"]
    return {
        **scale,
        "rounds": rounds,
        "ratio": ratio,
        "team_bytes": per_round * rounds,
        "files_bytes": files,
        "break_even_rounds": files / per_round,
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
    float32_bytes: int | None = None,
) -> dict[str, Any]:
    """The ``communication`` block of results.json; ``received`` is each agent's total.

    Args:
        float32_bytes: one message's bytes (header included) had it been float32 without a
            codec; with it, ``ratio`` is what the codecs saved: ``float32_bytes · messages
            received / bytes received``, ``messages`` counted from the schedule.
    """
    stats = link_stats(schedule, rounds)
    n = max(stats["rounds_communicated"], 1)
    comm = schedule.comm
    summary = {
        "every": comm.every,
        "drop_prob": comm.drop_prob,
        "compress": comm.compress,
        "int_levels": comm.int_levels,
        "entropy": comm.entropy,
        "trigger": comm.trigger,
        "trigger_threshold": comm.trigger_threshold,
        "message_bytes": message_bytes,
        **stats,
        "per_round_received": [r / n for r in received],
        "total_received": list(received),
        **raw,
        "break_even": break_even_table(received, raw),
    }
    ratio = None
    if float32_bytes:
        plain = float32_bytes * messages_received(schedule, rounds)
        ratio = plain / sum(received) if sum(received) else None
    summary["float32_ratio"] = ratio
    summary["paper_scale"] = paper_scale(rounds, ratio or 1.0)
    return summary


def messages_received(schedule: CommSchedule, rounds: int) -> int:
    """Messages the whole team receives over the run: two per link up per communication round
    (an algorithm sending several buffers a round counts its first)."""
    return sum(2 * len(schedule.graph(k).edges) for k in range(rounds) if schedule.communicates(k))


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
    lines += format_break_even(comm)
    if comm["links_dropped"] or comm["disconnected_rounds"]:
        lines.append(
            f"links dropped: {comm['links_dropped']}; rounds with a disconnected graph: "
            f"{comm['disconnected_rounds']}"
        )
    return "\n".join(lines)


def format_break_even(comm: dict[str, Any]) -> list[str]:
    """The printed break-even lines: the team's traffic against its images, where they meet,
    and the paper-scale calculation."""
    table = comm.get("break_even")
    if not table:
        return []
    mb, team = 1e6, table["team_received_bytes"]
    if team == 0:  # a centralised or independent run: nothing to weigh against the images
        return ["break-even: no weights crossed between agents in this run"]
    lines = [f"break-even: the team received {team / mb:.4f} MB in all"]
    if comm.get("float32_ratio"):
        lines[0] += f", {comm['float32_ratio']:.1f}× fewer bytes than float32 messages"
    for kind, what in (("files", "image files"), ("float32", "float32 images")):
        row = table.get(kind)
        if row is None:
            lines.append(f"  {what}: n/a (the reader does not know the files)")
            continue
        side = "more" if team > row["bytes"] else "less"
        lines.append(
            f"  {what}: {row['bytes'] / mb:.4f} MB ({row['bytes_per_pixel']:.2f} B/pixel); "
            f"the traffic is {team / row['bytes']:.2f}× them ({side}); the images cost more "
            f"above {row['frames']} frames at {comm['raw_width']}×{comm['raw_height']}, or "
            f"above {row['width']}×{row['height']} at {comm['raw_views']} frames"
        )
    paper = comm.get("paper_scale")
    if paper:
        lines.append(
            f"  {paper['label']}: {paper['agents']} agents, {paper['message_bytes'] / mb:.1f} MB "
            f"model, {paper['frames']} frames of {paper['width']}×{paper['height']} "
            f"({paper['files_bytes'] / mb:.0f} MB of PNG): at this run's {paper['ratio']:.1f}× "
            f"the team sends less than the files for under {paper['break_even_rounds']:.0f} "
            f"rounds ({paper['rounds']} rounds: {paper['team_bytes'] / mb:.0f} MB)"
        )
    return lines
