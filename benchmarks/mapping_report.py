"""Tables and figures of benchmarks/mapping.py, from the runs' results.json and mesh pictures."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ddnerf.eval.mesh import save_figure

MB = 1e6
REPLICA_PIXELS = 1200 * 680
MAIN = ("cadmm", "centralized", "independent")


def _f(x: float | None, digits: int = 2) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


def unseen(results: dict[str, Any], agent: int) -> float | None:
    """Completion (%) on the surface only the other trajectories saw, for trajectory `agent`:
    that agent's own map, or the server's map (it serves every trajectory)."""
    per = results["per_agent"]
    mesh = per[agent if len(per) > 1 else 0]["mesh"]
    return None if mesh is None else mesh["completion_unseen"][agent]


def trajectories(results: dict[str, Any]) -> int:
    return len(results["per_agent"][0]["mesh"]["completion_unseen"])


def per_agent_table(done: dict[str, dict], labels: dict[str, str], prefix: str = "") -> list[str]:
    lines = [
        "| method | agent | depth L1 (cm) | acc. (cm) | comp. (cm) | comp. ratio (%) | "
        "Chamfer-L1 (cm) | F-score (%) | comp. on unseen part (%) | colour PSNR (dB) | "
        "training (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name in (prefix + n for n in MAIN if prefix + n in done):
        res = done[name]
        for a in res["per_agent"]:
            m = a["mesh"]
            if len(res["per_agent"]) == 1:
                part = " / ".join(_f(unseen(res, t), 1) for t in range(trajectories(res)))
            else:
                part = _f(unseen(res, a["rank"]), 1)
            lines.append(
                f"| {labels[name]} | {a['rank']} | {_f(a['depth_l1_cm'])} | "
                f"{_f(m['accuracy_cm'])} | {_f(m['completion_cm'])} | "
                f"{_f(m['completion_ratio'], 1)} | {_f(m['chamfer_l1_cm'])} | "
                f"{_f(m['fscore'], 1)} | {part} | {_f(a['psnr'])} | {res['wall_s']:.0f} |"
            )
    return lines


def comm_table(done: dict[str, dict], labels: dict[str, str]) -> list[str]:
    any_run = next(iter(done.values()))
    c = any_run["communication"]
    lines = [
        "| what one agent needs | MB |",
        "|---|---|",
        f"| all raw RGB-D training frames as float32 tensors ({c['raw_views']} frames, RGB + "
        f"depth) | {c['raw_float32_bytes'] / MB:.2f} |",
        f"| the same frames as files (JPEG + 16-bit PNG) | {_f(c['raw_files_bytes'] / MB)} |",
        f"| the same number of frames at Replica's 1200 × 680, as float32 RGB-D (calculated: "
        f"frames × 1200 × 680 × 4 values × 4 bytes) | "
        f"{c['raw_views'] * REPLICA_PIXELS * 16 / MB:.0f} |",
        f"| one message: the field's weights | {any_run['model_bytes'] / MB:.3f} |",
    ]
    for name in ("cadmm", "cadmm_every2", "cadmm_every4"):
        if name not in done:
            continue
        res = done[name]
        comm = res["communication"]
        agents = len(comm["total_received"])
        per_round = sum(comm["per_round_received"]) / agents
        total = sum(comm["total_received"]) / agents
        lines.append(
            f"| {labels[name]}: received per round / in the run "
            f"({comm['rounds_communicated']} rounds), mean per agent | "
            f"{per_round / MB:.2f} / {total / MB:.2f} |"
        )
    return lines


def every_table(done: dict[str, dict]) -> list[str]:
    lines = [
        "| comm.every | rounds that communicate | received per agent (MB) | comp. ratio (%) | "
        "F-score (%) | comp. on unseen part (%) | depth L1 (cm) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, every in (("cadmm", 1), ("cadmm_every2", 2), ("cadmm_every4", 4)):
        if name not in done:
            continue
        res = done[name]
        comm, agents = res["communication"], len(res["per_agent"])
        mean = res["mapping"]["mean"]
        part = np.mean([unseen(res, a) for a in range(agents)])
        lines.append(
            f"| {every} | {comm['rounds_communicated']} | "
            f"{sum(comm['total_received']) / agents / MB:.1f} | "
            f"{_f(mean['completion_ratio'], 1)} | {_f(mean['fscore'], 1)} | {part:.1f} | "
            f"{_f(res['mapping']['depth_l1_cm'])} |"
        )
    return lines


def rho_table(done: dict[str, dict]) -> list[str]:
    lines = [
        "| ρ | comp. ratio (%) | F-score (%) | comp. on unseen part (%) | depth L1 (cm) | "
        "consensus distance |",
        "|---|---|---|---|---|---|",
    ]
    runs = [(n, done[n]["config"]["algorithm"]["rho"]) for n in done if n.startswith("cadmm")]
    runs = [(n, rho) for n, rho in runs if done[n]["config"]["dataset"]["scene_seed"] == 0]
    runs = [(n, rho) for n, rho in runs if done[n]["communication"]["every"] == 1]
    for name, rho in sorted(runs, key=lambda r: r[1]):
        res = done[name]
        mean, agents = res["mapping"]["mean"], len(res["per_agent"])
        part = np.mean([unseen(res, a) for a in range(agents)])
        lines.append(
            f"| {rho:g} | {_f(mean['completion_ratio'], 1)} | {_f(mean['fscore'], 1)} | "
            f"{part:.1f} | {_f(res['mapping']['depth_l1_cm'])} | "
            f"{res['consensus_distance']:.3f} |"
        )
    return lines


def mesh_figure(done: dict[str, dict], runs: Path, labels: dict[str, str], out: Path) -> bool:
    """Ground truth, then each main method's agents, each from the fixed overview viewpoint."""
    panels = []
    first = next((runs / n for n in MAIN if n in done), None)
    if first is None:
        return False
    gt = cv2.imread(str(first / "meshes" / "gt.png"))
    if gt is not None:
        panels.append(("ground truth", cv2.cvtColor(gt, cv2.COLOR_BGR2RGB)))
    for name in (n for n in MAIN if n in done):
        for a in range(len(done[name]["per_agent"])):
            image = cv2.imread(str(runs / name / "meshes" / f"agent_{a}.png"))
            if image is not None:
                title = labels[name] if name == "centralized" else f"{labels[name]}, agent {a}"
                panels.append((title, cv2.cvtColor(image, cv2.COLOR_BGR2RGB)))
    save_figure(panels, out, columns=4)
    return True


def unseen_figure(done: dict[str, dict], labels: dict[str, str], out: Path) -> None:
    """Per trajectory, each method's completion on the surface only the other robots saw."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n in (*MAIN, "cadmm_every2", "cadmm_every4") if n in done]
    count = trajectories(done[names[0]])
    fig, ax = plt.subplots(figsize=(7.5, 4.0))
    width = 0.8 / len(names)
    for i, name in enumerate(names):
        values = [unseen(done[name], a) or 0.0 for a in range(count)]
        ax.bar(np.arange(count) + (i - (len(names) - 1) / 2) * width, values, width,
               label=labels[name])
    ax.set_xticks(range(count), [f"agent {a}" for a in range(count)])
    ax.set(ylabel="completion ratio (%), < 5 cm", ylim=(0, 100))
    ax.set_title("the part of the room each agent never saw", fontsize=10)
    ax.legend(fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.1))
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def _job_time(res: dict[str, Any]) -> str:
    """The job's wall time, and when it ran if this report reused its results."""
    text = f"{res['job_wall_s']:.0f} s"
    return text + (f"; results of {res['reused']}" if "reused" in res else "")


def write_report(
    done: dict[str, dict],
    runs: Path,
    results: Path,
    machine: dict[str, str],
    setting: list[str],
    jobs: dict[str, list[str]],
    labels: dict[str, str],
) -> None:
    any_run = next(iter(done.values()))
    cfg = any_run["config"]
    d, m, t, alg = cfg["dataset"], cfg["model"], cfg["train"], cfg["algorithm"]
    lines = [
        "# Room-scale RGB-D mapping: C-ADMM vs centralized vs independent",
        "",
        "Produced by `python benchmarks/mapping.py` (each job is `python -m ddnerf.train "
        + " ".join(setting)
        + " <job overrides>`; the jobs are listed at the end).",
        "",
        "## Machine",
        "",
        *[f"- {k}: {v}" for k, v in machine.items()],
        "",
        "## Setting",
        "",
        f"- Procedural room (`dataset=room`, seed {d['scene_seed']}): 6 × 4 m, three zones "
        f"split by partition walls with doorways; {d['trajectories']} trajectories of "
        f"{d['frames']} frames at {d['resolution']} px wide, one per zone (every "
        f"{d['hold_every']}th frame held out for the depth L1). Downscaled from the paper's "
        "Replica rooms so that the whole benchmark fits 2 CPU cores.",
        f"- Field (`model=sdf`, CPU-sized in conf/experiment/room.yaml): {m['hash_levels']} hash "
        f"levels of 2^{m['hash_log2_table']} × {m['hash_features']}, {m['hash_base_res']}–"
        f"{m['hash_max_res']} cells along the room's longest side, {m['blob_bins']}-bin "
        f"one-blob, {m['width']}-unit decoders: **{any_run['model_bytes'] / MB:.3f} MB per "
        "message** (conf/model/sdf.yaml, Co-SLAM's sizes, is 6.85 MB; the paper's model 6.6 MB).",
        f"- Online: {t['frames_per_round']} frames of each trajectory arrive per round, "
        f"keyframe every {t['keyframe_every']} frames, {int(100 * t['current_fraction'])} % of "
        f"each batch's {t['batch_rays']} rays from the newest frames; {t['rounds']} rounds × "
        f"{alg['primal_steps']} steps; Adam {alg['lr']} → {alg['lr_final']}, ρ = {alg['rho']}.",
        f"- Metrics after culling to what the training cameras saw, 5 cm threshold, "
        f"{any_run['per_agent'][0]['mesh']['gt_points']} culled ground-truth points. "
        "**Comp. on unseen part**: completion ratio on the ground-truth surface seen by the "
        "other trajectories' cameras and by none of this agent's (for the centralized server, "
        "the same three parts, one per trajectory).",
        "",
        "## Per agent",
        "",
        *per_agent_table(done, labels),
        "",
    ]
    if mesh_figure(done, runs, labels, results / "meshes.png"):
        lines += ["![meshes](meshes.png)", ""]
    unseen_figure(done, labels, results / "unseen.png")
    lines += [
        "![unseen](unseen.png)",
        "",
        "## Communication (paper Table II for this setting)",
        "",
        *comm_table(done, labels),
        "",
        "## Communicating less often (paper Fig. 7)",
        "",
        *every_table(done),
        "",
        "## Choosing ρ",
        "",
        *rho_table(done),
        "",
        "## Another room (`dataset.scene_seed=1 seed=1`, ρ unchanged)",
        "",
        "ρ = 1e-2 was chosen on room 0 above; room 1 has other furniture, colours and "
        "trajectory phases.",
        "",
        *per_agent_table(done, labels, prefix="room1_"),
        "",
        "## Jobs",
        "",
        f"{len(done)} jobs, {sum(r['job_wall_s'] for r in done.values()) / 60:.0f} minutes in all "
        "(each job's wall time includes generating the room and the final evaluation).",
        "",
        *[f"- `{name}`: `{' '.join(jobs[name])}` ({_job_time(done[name])})" for name in done],
        "",
    ]
    (results / "report.md").write_text("\n".join(lines))
