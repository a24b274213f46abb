"""Tables and figures of benchmarks/mapping.py, from the runs' results.json and mesh pictures.

``done`` maps (method, apartment seed) to that job's results.json. Every number is given as the
mean over the apartments and the worst apartment (the lowest of a "higher is better" number,
the highest of a "lower is better" one); a robot's number is its team's worst robot.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ddnerf.eval.mesh import save_figure

MB = 1e6
REPLICA_PIXELS = 1200 * 680
WIRES = {  # the fewer-bytes variants of C-ADMM
    "cadmm_lean": "comm=lean (conf/comm/lean.yaml at the jobs' commit)",
    "cadmm_int4zstd": "int4 + zstd, every round",
}
MAIN = ("centralized", "cadmm", "independent")
"""The main comparison: the methods whose jobs the 5-minute target is about."""
LABELS = {  # the methods of the per-method table
    "centralized": "centralized (server)",
    "cadmm": "C-ADMM",
    "independent": "independent",
    "cadmm_every2": "C-ADMM, comm.every=2",
    "cadmm_every4": "C-ADMM, comm.every=4",
    "cadmm_lean": "C-ADMM, comm=lean",
    "cadmm_int4zstd": "C-ADMM, int4 + zstd",
}
TARGETS = {  # the targets, as (text, higher is better, bound)
    "server_comp": ("server completion ratio ≥ 93 %", True, 93.0),
    "server_acc": ("server accuracy ≤ 2.5 cm", False, 2.5),
    "gap": ("every C-ADMM robot within 3 F-points of the server", False, 3.0),
    "unseen": ("every C-ADMM robot ≥ 85 % completion on the zones it never saw", True, 85.0),
    "minutes": ("at most 5 minutes per job (the apartment's slowest server, C-ADMM or robots-alone "
                "job)", False, 5.0),
}


def _f(x: float | None, digits: int = 1) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


def seeds(done: dict) -> list[int]:
    return sorted({s for _, s in done})


def mesh(res: dict[str, Any], agent: int) -> dict[str, Any]:
    return res["per_agent"][agent]["mesh"]


def agents(res: dict[str, Any]) -> int:
    return len(res["per_agent"])


def own_unseen(res: dict[str, Any], agent: int) -> float:
    """Completion (%) of agent's map on the surface only the other trajectories saw."""
    return mesh(res, agent)["completion_unseen"][agent]


def server_unseen(res: dict[str, Any]) -> float:
    """The server's map on those same parts, averaged over the trajectories."""
    return float(np.mean(mesh(res, 0)["completion_unseen"]))


def team_worst(res: dict[str, Any], key: str, higher_is_better: bool = True) -> float:
    values = [mesh(res, a)[key] for a in range(agents(res))]
    return min(values) if higher_is_better else max(values)


def team_unseen(res: dict[str, Any]) -> float:
    return min(own_unseen(res, a) for a in range(agents(res)))


def received_per_agent(res: dict[str, Any]) -> float:
    return sum(res["communication"]["total_received"]) / agents(res)


def seed_numbers(done: dict, seed: int) -> dict[str, float | None]:
    """The target numbers of one apartment (None where its jobs are missing)."""
    server, team = done.get(("centralized", seed)), done.get(("cadmm", seed))
    out: dict[str, float | None] = dict.fromkeys(TARGETS)
    if server:
        out["server_comp"] = mesh(server, 0)["completion_ratio"]
        out["server_acc"] = mesh(server, 0)["accuracy_cm"]
    if server and team:
        out["gap"] = mesh(server, 0)["fscore"] - team_worst(team, "fscore")
    if team:
        out["unseen"] = team_unseen(team)
    walls = [  # the main comparison's jobs only: the other sweeps may share the machine
        r["job_wall_s"] for (m, s), r in done.items()
        if s == seed and m in MAIN and "job_wall_s" in r
    ]
    out["minutes"] = max(walls) / 60 if walls else None
    return out


def mean_worst(values: list[float | None], higher_is_better: bool) -> tuple[float | None, ...]:
    values = [v for v in values if v is not None]
    if not values:
        return None, None
    return float(np.mean(values)), (min(values) if higher_is_better else max(values))


def targets_table(done: dict) -> list[str]:
    lines = [
        "| target | mean over the apartments | worst apartment | met on the mean | met on the "
        "worst |",
        "|---|---|---|---|---|",
    ]
    per_seed = [seed_numbers(done, s) for s in seeds(done)]
    for key, (text, higher, bound) in TARGETS.items():
        mean, worst = mean_worst([p[key] for p in per_seed], higher)
        met = [_met(x, higher, bound) for x in (mean, worst)]
        lines.append(f"| {text} | {_f(mean, 2)} | {_f(worst, 2)} | {met[0]} | {met[1]} |")
    return lines


def _met(x: float | None, higher_is_better: bool, bound: float) -> str:
    if x is None:
        return "n/a"
    return "yes" if (x >= bound if higher_is_better else x <= bound) else "**no**"


def method_table(done: dict) -> list[str]:
    """Per method: mean and worst over the apartments of the (team's worst robot's) numbers."""
    lines = [
        "| method | F-score (%) | comp. ratio (%) | acc. (cm) | comp. (cm) | comp. on unseen "
        "part (%) | received per agent (MB) | job (min) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for method in LABELS:
        runs = [done[method, s] for s in seeds(done) if (method, s) in done]
        if not runs:
            continue
        cells = []
        for key, higher in (("fscore", True), ("completion_ratio", True),
                            ("accuracy_cm", False), ("completion_cm", False)):
            cells.append(mean_worst([team_worst(r, key, higher) for r in runs], higher))
        if method == "centralized":
            cells.append(mean_worst([server_unseen(r) for r in runs], True))
        else:
            cells.append(mean_worst([team_unseen(r) for r in runs], True))
        received = [received_per_agent(r) / MB for r in runs]
        minutes = mean_worst([r.get("job_wall_s", r["wall_s"]) / 60 for r in runs], False)
        text = " | ".join(f"{_f(m)} / {_f(w)}" for m, w in cells)
        lines.append(
            f"| {LABELS[method]} | {text} | {np.mean(received):.1f} | "
            f"{_f(minutes[0])} / {_f(minutes[1])} |"
        )
    return lines


def plan_text(run_dir: Path) -> str:
    """"L, 3 rooms, 10.3 × 5.5 m" from the generated apartment's scene.json."""
    found = sorted((run_dir / "data").glob("apartment_s*/scene.json"))
    if not found:
        return "n/a"
    scene = json.loads(found[0].read_text())
    plan, (lo, hi) = scene["plan"], np.asarray(scene["bounds"])[:, :2]
    size = hi - lo - 0.2  # the bounds hold the walls' 10 cm margin on each side
    corridor = ", corridor" if plan.get("corridor") else ""
    rooms = len(plan["rooms"])
    return f"{plan['outline']}, {rooms} rooms{corridor}, {size[0]:.1f} × {size[1]:.1f} m"


def seed_table(done: dict, runs: Path) -> list[str]:
    lines = [
        "| apartment | plan | server comp. / acc. / F | C-ADMM F per robot | C-ADMM unseen per "
        "robot | independent unseen per robot |",
        "|---|---|---|---|---|---|",
    ]
    for seed in seeds(done):
        server, team, alone = (done.get((m, seed)) for m in ("centralized", "cadmm", "independent"))
        any_run = next(m for m in LABELS if (m, seed) in done)
        plan = plan_text(runs / f"s{seed}_{any_run}")
        s = "n/a"
        if server:
            m = mesh(server, 0)
            s = f"{m['completion_ratio']:.1f} / {m['accuracy_cm']:.2f} / {m['fscore']:.1f}"

        def per_robot(res: dict | None, what) -> str:
            return "n/a" if res is None else " / ".join(
                f"{what(res, a):.1f}" for a in range(agents(res))
            )

        def f_of(res: dict, a: int) -> float:
            return mesh(res, a)["fscore"]

        lines.append(
            f"| {seed} | {plan} | {s} | {per_robot(team, f_of)} | "
            f"{per_robot(team, own_unseen)} | {per_robot(alone, own_unseen)} |"
        )
    return lines


def sampling_table(done: dict, runs: Path) -> list[str]:
    """Per apartment, what the point sampling alone costs: the ground truth scored against an
    independent resampling of itself, and the server's mesh, each with Co-SLAM's fixed 200 000
    points per mesh and with the points per m² the runs use (``mapping.surface_samples``)."""
    import trimesh

    from ddnerf.config import to_config
    from ddnerf.data import load_dataset
    from ddnerf.data.partition import agent_parts
    from ddnerf.eval import mapping

    lines = [
        "| apartment | ground-truth surface (m²) | points per mesh | ground-truth points | "
        "ground truth vs its resampling: acc. (cm) / comp. ratio (%) | server: acc. (cm) / "
        "comp. ratio (%) |",
        "|---|---|---|---|---|---|",
    ]
    for seed in seeds(done):
        res = done.get(("centralized", seed))
        if res is None:
            continue
        cfg, run_dir = to_config(res["config"]), runs / f"s{seed}_centralized"
        train, _ = load_dataset(cfg.dataset, run_dir / "data")
        owner = np.zeros(len(train), dtype=np.int64)
        for a, idx in enumerate(agent_parts(train, res["agents"], cfg.dataset.partition)):
            owner[idx] = a
        found = sorted((run_dir / "data").glob("apartment_s*/mesh.ply"))
        if not found:
            continue
        gt = mapping.load_gt_mesh(found[0])
        server = trimesh.load(run_dir / "meshes" / "agent_0.ply", process=False)
        for label, count in (
            ("200 000 (fixed)", lambda _: mapping.SAMPLES),
            ("1 500 per m²", mapping.surface_samples),
        ):
            n_gt = count(gt)
            truth = mapping.GroundTruth(gt, train, owner, n_gt, seed)
            itself = truth.score(gt, n_gt, seed + 1)
            mine = truth.score(server, count(server), seed + 1)
            lines.append(
                f"| {seed} | {gt.area:.0f} | {label} | {n_gt:,} | {itself['accuracy_cm']:.2f} / "
                f"{itself['completion_ratio']:.1f} | {mine['accuracy_cm']:.2f} / "
                f"{mine['completion_ratio']:.1f} |"
            )
    return lines


ABLATION = {
    "centralized": "the preset",
    "centralized_keyframe5": "keyframe every 5th frame (not every frame)",
    "centralized_truncation10": "truncation 10 cm (not 5 cm)",
    "centralized_no_after": "no rounds after the last frame arrives (not as many again)",
}


def not_run(methods) -> list[str]:  # noqa: ANN001
    """The line a section shows instead of its table when its jobs are not in this report."""
    return [f"Not run for this report (`python benchmarks/mapping.py --methods "
            f"{','.join(methods)}`)."]


def ablation_table(done: dict) -> list[str]:
    """The server with each choice of the preset undone, on the apartments where all ran."""
    lines = [
        "| server | apartments | comp. ratio (%) | acc. (cm) | F-score (%) | comp. on unseen "
        "part (%) | job (min) |",
        "|---|---|---|---|---|---|---|",
    ]
    family = [s for s in seeds(done) if all((m, s) in done for m in ABLATION)]
    if not family:  # every row on the same apartments: those where every variant ran
        return not_run(ABLATION)
    for method, text in ABLATION.items():
        runs = [done[method, s] for s in family]
        cells = [
            mean_worst([mesh(r, 0)["completion_ratio"] for r in runs], True),
            mean_worst([mesh(r, 0)["accuracy_cm"] for r in runs], False),
            mean_worst([mesh(r, 0)["fscore"] for r in runs], True),
            mean_worst([server_unseen(r) for r in runs], True),
            mean_worst([r.get("job_wall_s", r["wall_s"]) / 60 for r in runs], False),
        ]
        digits = (1, 2, 1, 1, 1)
        text_cells = " | ".join(f"{_f(m, k)} / {_f(w, k)}" for (m, w), k in zip(cells, digits))
        lines.append(f"| {text} | {', '.join(map(str, family))} | {text_cells} |")
    return lines


def every_table(done: dict) -> list[str]:
    lines = [
        "| comm.every | rounds that communicate | received per agent (MB) | F-score (%) | "
        "comp. on unseen part (%) | depth L1 (cm) |",
        "|---|---|---|---|---|---|",
    ]
    sweep = {"cadmm": 1, "cadmm_every2": 2, "cadmm_every4": 4}
    if not any((m, s) in done for m in ("cadmm_every2", "cadmm_every4") for s in seeds(done)):
        return not_run(sweep)
    for method, every in sweep.items():
        runs = [done[method, s] for s in seeds(done) if (method, s) in done]
        if not runs:
            continue
        rounds = sorted({r["communication"]["rounds_communicated"] for r in runs})
        received = np.mean([received_per_agent(r) / MB for r in runs])
        f = mean_worst([team_worst(r, "fscore") for r in runs], True)
        part = mean_worst([team_unseen(r) for r in runs], True)
        depth = mean_worst([r["mapping"]["depth_l1_cm"] for r in runs], False)
        lines.append(
            f"| {every} | {', '.join(map(str, rounds))} | {received:.1f} | "
            f"{_f(f[0])} / {_f(f[1])} | {_f(part[0])} / {_f(part[1])} | "
            f"{_f(depth[0], 2)} / {_f(depth[1], 2)} |"
        )
    return lines


LEAN_BYTES, LEAN_F = 8.0, 1.0
"""The fewer-bytes target on mapping: at least 8x fewer bytes than float32 C-ADMM, at most 1
F-point lost (the mean over the apartments of each apartment's difference, the team's worst
robot)."""


def wire_table(done: dict) -> list[str]:
    """Each fewer-bytes variant against float32 C-ADMM, on the apartments where both ran."""
    lines = [
        "| wire | apartments | received per agent, float32 / this (MB) | × fewer bytes | "
        "F-points lost | unseen-part completion points lost | target |",
        "|---|---|---|---|---|---|---|",
    ]
    for method, text in WIRES.items():
        family = [s for s in seeds(done) if ("cadmm", s) in done and (method, s) in done]
        if not family:
            continue
        plain = [done["cadmm", s] for s in family]
        wire = [done[method, s] for s in family]
        ratio = [received_per_agent(a) / received_per_agent(b) for a, b in zip(plain, wire)]
        f_loss = [team_worst(a, "fscore") - team_worst(b, "fscore") for a, b in zip(plain, wire)]
        unseen = [team_unseen(a) - team_unseen(b) for a, b in zip(plain, wire)]
        (mean_r, worst_r), (mean_f, worst_f) = mean_worst(ratio, True), mean_worst(f_loss, False)
        mean_u, worst_u = mean_worst(unseen, False)
        met = mean_r >= LEAN_BYTES and mean_f <= LEAN_F
        lines.append(
            f"| {text} | {', '.join(map(str, family))} | "
            f"{np.mean([received_per_agent(r) for r in plain]) / MB:.1f} / "
            f"{np.mean([received_per_agent(r) for r in wire]) / MB:.2f} | "
            f"{mean_r:.1f} / {worst_r:.1f} | {mean_f:+.2f} / {worst_f:+.2f} | "
            f"{mean_u:+.2f} / {worst_u:+.2f} | {'met' if met else '**not met**'} |"
        )
    if len(lines) == 2:
        return not_run(("cadmm", *WIRES))
    return lines + [
        "",
        f"Each cell: mean / worst apartment; a loss is float32's number minus the variant's, for "
        f"the team's worst robot. Target: ≥ {LEAN_BYTES:g}× fewer bytes at ≤ {LEAN_F:g} F-point "
        "lost, on the mean.",
    ]


def comm_table(done: dict) -> list[str]:
    first = next(r for (m, _), r in done.items() if m == "cadmm") if any(
        m == "cadmm" for m, _ in done) else next(iter(done.values()))
    c = first["communication"]
    lines = [
        "| what one agent needs (first apartment) | MB |",
        "|---|---|",
        f"| all raw RGB-D training frames as float32 tensors ({c['raw_views']} frames, RGB + "
        f"depth) | {c['raw_float32_bytes'] / MB:.2f} |",
        f"| the same frames as files (JPEG + 16-bit PNG) | {_f(c['raw_files_bytes'] / MB, 2)} |",
        f"| the same number of frames at Replica's 1200 × 680, as float32 RGB-D (calculated: "
        f"frames × 1200 × 680 × 4 values × 4 bytes) | "
        f"{c['raw_views'] * REPLICA_PIXELS * 16 / MB:.0f} |",
        f"| one message: the field's weights | {first['model_bytes'] / MB:.3f} |",
    ]
    if c["rounds_communicated"]:
        per_round = sum(c["per_round_received"]) / agents(first)
        total = sum(c["total_received"]) / agents(first)
        lines.append(
            f"| C-ADMM: received per round / in the run ({c['rounds_communicated']} rounds), "
            f"mean per agent | {per_round / MB:.2f} / {total / MB:.2f} |"
        )
    return lines


def mesh_figure(done: dict, runs: Path, seed: int, out: Path) -> bool:
    """Ground truth, the server's map, then every robot's of C-ADMM and of independent."""
    panels = []
    for method in ("centralized", "cadmm", "independent"):
        if (method, seed) not in done:
            continue
        folder = runs / f"s{seed}_{method}" / "meshes"
        if not panels:
            gt = cv2.imread(str(folder / "gt.png")) if (folder / "gt.png").exists() else None
            if gt is not None:
                panels.append(("ground truth", cv2.cvtColor(gt, cv2.COLOR_BGR2RGB)))
        for a in range(agents(done[method, seed])):
            path = folder / f"agent_{a}.png"
            image = cv2.imread(str(path)) if path.exists() else None
            if image is not None:
                title = LABELS[method]
                title += "" if method == "centralized" else f", robot {a}"
                panels.append((title, cv2.cvtColor(image, cv2.COLOR_BGR2RGB)))
    if not panels:
        return False
    save_figure(panels, out, columns=4)
    return True


def _job_time(res: dict[str, Any]) -> str:
    text = f"{res['job_wall_s']:.0f} s" if "job_wall_s" in res else f"{res['wall_s']:.0f} s"
    return text + (f"; results of {res['reused']}" if "reused" in res else "")


def write_report(
    done: dict,
    runs: Path,
    results: Path,
    machine: dict[str, str],
    setting: list[str],
    jobs: dict[str, list[str]],
) -> None:
    teams = [r for (m, _), r in done.items() if m == "cadmm"]
    any_run = teams[0] if teams else next(iter(done.values()))  # its ρ as well
    cfg = any_run["config"]
    d, m, t, alg = cfg["dataset"], cfg["model"], cfg["train"], cfg["algorithm"]
    family = seeds(done)
    lines = [
        "# Apartment-scale RGB-D mapping over a family of generated apartments",
        "",
        "Produced by `python benchmarks/mapping.py` (each job is `python -m ddnerf.train "
        + " ".join(setting)
        + " <job overrides>`; the jobs are listed at the end). Every number is the mean over "
        f"the {len(family)} apartments and, after the slash, the worst apartment; a team's "
        "number is its worst robot's.",
        "",
        "## Machine",
        "",
        *[f"- {k}: {v}" for k, v in machine.items()],
        "",
        "## Setting",
        "",
        f"- The family: `dataset=apartment` with `dataset.scene_seed` (and `seed`) "
        f"{', '.join(map(str, family))}; each draws its outline (rect, L or U), 2–6 rooms, "
        "a corridor where it fits, doorways, furniture and textures, and one exploring robot "
        f"per zone ({d['trajectories']} robots × {d['frames']} frames at {d['resolution']} px "
        f"wide, every {d['hold_every']}th frame of each trajectory held out). The plans are in "
        "the table per apartment.",
        f"- Field (`model=sdf`, CPU-sized in conf/experiment/apartment.yaml): "
        f"{m['hash_levels']} hash levels of 2^{m['hash_log2_table']} × {m['hash_features']}, "
        f"{m['hash_base_res']}–{m['hash_max_res']} cells along the scene box's longest side, "
        f"truncation {100 * m['truncation']:.0f} cm, {m['width']}-unit decoders: "
        f"**{any_run['model_bytes'] / MB:.3f} MB per message**.",
        f"- Online: {t['frames_per_round']} frames of each trajectory arrive per round, "
        f"keyframe every {t['keyframe_every']} frame(s), "
        f"{int(100 * t['current_fraction'])} % of each batch's {t['batch_rays']} rays from the "
        f"newest frames; the budget from the frame count: the rounds until the last frame "
        f"arrives, then {t['after_arrival']:g} × as many again ({any_run['rounds']} rounds × "
        f"{alg['primal_steps']} steps here); Adam {alg['lr']} → {alg['lr_final']}, "
        f"ρ = {alg.get('rho', 'n/a')}.",
        "- Metrics (docs/mapping-evaluation.md): both meshes culled to what the training "
        "cameras saw (occlusion along each point's own ray against the measured depth), 5 cm "
        "threshold. **Comp. on unseen part**: completion ratio on the ground-truth surface "
        "seen by the other robots' cameras and by none of this robot's (for the server, the "
        "mean over the three parts).",
        "",
        "## Targets",
        "",
        *targets_table(done),
        "",
        "## Per method",
        "",
        "Each cell: mean / worst apartment; for a team, its worst robot in each apartment.",
        "",
        *method_table(done),
        "",
        "## Per apartment",
        "",
        *seed_table(done, runs),
        "",
    ]
    lines += [
        "## What the point sampling costs",
        "",
        "The metrics compare point samples, so a perfect map still lies some way from the "
        "nearest ground-truth sample. With a fixed count that floor grows with the scene; the "
        "runs sample each mesh at 1 500 points per m² (at least 200 000; "
        "docs/mapping-evaluation.md). The server's mesh below is each apartment's "
        "`centralized` job, scored both ways (the per-m² rows are the numbers above).",
        "",
        *sampling_table(done, runs),
        "",
    ]
    for seed in family:
        name = f"meshes_s{seed}.png"
        if mesh_figure(done, runs, seed, results / name):
            lines += [f"![apartment {seed}]({name})", ""]
    lines += [
        "## Ablation: each choice of the preset undone, on the server",
        "",
        *ablation_table(done),
        "",
        "## Communicating less often (paper Fig. 7)",
        "",
        *every_table(done),
        "",
        "## Fewer bytes: compressed messages against float32 ones",
        "",
        *wire_table(done),
        "",
        "## Communication (paper Table II for this setting)",
        "",
        *comm_table(done),
        "",
        "## Jobs",
        "",
        f"{len(done)} jobs, {sum(r.get('job_wall_s', 0.0) for r in done.values()) / 60:.0f} "
        "minutes in all (each job's wall time includes generating the apartment and the final "
        "evaluation).",
        "",
        *[f"- `{name}`: `{' '.join(jobs[name])}` ({_job_time(done[m, s])})"
          for (m, s), name in zip(done, jobs)],
        "",
    ]
    (results / "report.md").write_text("\n".join(lines))
