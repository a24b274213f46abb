"""Real robots' poses: what drift and frame offsets cost the apartment maps, and what each
robot's pose refinement (``model.refine_poses``) wins back; the same for a radiance team on
lego with perturbed cameras.

Mapping jobs: ``python -m ddnerf.train +experiment=apartment algorithm=cadmm topology=ring``
on apartment s of the family (``dataset.scene_seed=s seed=s``), under each condition below,
with the given poses used as they are (``none``) and refined (``model.refine_poses=frames``,
``frames+frame`` where the robots' frames are offset) by either solver: ``refine``, the default
(Adam on the field's loss, with the field), and ``track`` (``model.pose_solver=track``,
Gauss–Newton tracking against the map; not where the frames are offset: it learns no frame).
The maps are scored against the ground truth from the true poses; each robot's absolute
trajectory error (ATE, raw: in the team's frame) is reported as given and as refined, and for a
robot whose frame was offset, the error of its frame (its first pose) as given and refined.

Radiance jobs (``--radiance``): lego at 100 x 100 (``dataset=blender dataset.downscale=2``, from
``--data``; 200 rounds, as benchmarks/foundation.py),
3 C-ADMM agents with ``+experiment=fast``, exact poses and every training camera turned by 3°
and moved by 5 % of its distance to the object, with and without refinement (and refined under
BARF's window on the hash grid's levels, ``model.coarse_to_fine=[0.1,0.5]``).

    python benchmarks/poses.py --seeds 0,1,2,3,4                # the mapping conditions
    python benchmarks/poses.py --seeds 0 --conditions exact,offset10 --basin
    python benchmarks/poses.py --radiance --data ../shared/data  # lego
    python benchmarks/poses.py --report                          # the finished jobs alone

The report is rewritten after every job (benchmarks/results/poses.md), so an interrupted run
leaves a true partial report.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from statistics import mean

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import (  # noqa: E402
    REPO,
    default_data_root,
    machine,
    machine_block,
    names_of,
    placeholders,
    report_tail,
    run_all,
    seeds_of,
)

from ddnerf.io import write_text

RUNS = REPO / "benchmarks" / "runs" / "poses"
RESULTS = REPO / "benchmarks" / "results" / "poses.md"

MAPPING = ["+experiment=apartment", "algorithm=cadmm", "topology=ring"]
REFINE = {"frames": ["model.refine_poses=frames"], "frame": ["model.refine_poses=frames+frame"]}
"""What ``refine`` and ``track`` refine: each frame's pose where only the trajectories are off,
and each robot's frame as well where the frames are."""
MODES = {"none": None, "refine": [], "track": ["model.pose_solver=track"]}
"""The given poses as they are; refined by the default solver (``joint``: Adam on the field's
loss); refined by Gauss–Newton tracking against the map (``track``)."""
SENSOR = ["dataset.depth_noise_a=0.0012", "dataset.depth_noise_b=0.0019"]
SENSOR += ["dataset.lost_pixels=0.05"]
CONDITIONS = {
    "exact": [],
    "drift1": ["dataset.drift=0.01", "dataset.drift_yaw=0.5", *SENSOR],
    "drift3": ["dataset.drift=0.03", "dataset.drift_yaw=1.5"],
    "offset10": ["dataset.frame_offset_m=0.1", "dataset.frame_offset_deg=3"],
}
"""The issue's conditions: exact poses; 1 % odometry drift (0.5°/m of yaw) with a structured-
light depth noise and 5 % of the pixels lost in blobs; 3 % drift (1.5°/m); every robot's frame
but robot 0's off by 10 cm and 3° in random directions."""
BASIN = {f"offset{round(100 * m)}": m for m in (0.02, 0.05)}
"""Smaller frame offsets (metres, with 30° per metre of turn: 2 cm and 0.6°, 5 cm and 1.5°),
refined (and as given, with ``--modes`` holding none): with offset10, where registration
converges, and whether it pays."""
DATA = {"--data": "DATA"}
"""How the report writes ``--data``'s value (no path of the machine it ran on)."""
RECOVERED = (1.0, 0.3)
"""A frame counts as recovered within 1 cm and 0.3°."""

LEGO = ["+experiment=fast", "dataset=blender", "algorithm=cadmm", "agents=3"]
LEGO += ["dataset.downscale=2", "train.rounds=200"]  # 100 x 100, as benchmarks/foundation.py
PERTURBED = ["dataset.pose_noise_deg=3", "dataset.pose_noise_shift=0.05"]


def mapping_jobs(
    seeds: list[int], conditions: list[str], basin: bool, modes: list[str] | None = None
) -> list[tuple[str, list]]:
    jobs = []
    for s in seeds:
        scene = [f"dataset.scene_seed={s}", f"seed={s}"]
        if "exact" not in conditions:  # the reference of every F-point delta
            jobs.append((f"s{s}_exact_none", [*MAPPING, *scene]))
        for c in conditions:
            refine = REFINE["frame" if c.startswith("offset") else "frames"]
            for mode, extra in MODES.items():
                if modes is not None and mode not in modes:
                    continue
                if mode == "track" and c.startswith("offset"):
                    continue  # tracking learns no robot's frame (model.pose_solver's doc)
                poses = [] if extra is None else [*refine, *extra]
                jobs.append((f"s{s}_{c}_{mode}", [*MAPPING, *CONDITIONS[c], *poses, *scene]))
        for name, m in BASIN.items() if basin else ():
            offset = [f"dataset.frame_offset_m={m}", f"dataset.frame_offset_deg={30 * m:g}"]
            jobs.append((f"s{s}_{name}_refine", [*MAPPING, *offset, *REFINE["frame"], *scene]))
            if modes is None or "none" in modes:  # what the registration is measured against
                jobs.append((f"s{s}_{name}_none", [*MAPPING, *offset, *scene]))
    return jobs


def radiance_jobs(data: Path) -> list[tuple[str, list]]:
    base = [*LEGO, f"dataset.root={data / 'nerf_synthetic' / 'lego'}"]
    return [
        ("lego_exact_none", base),
        ("lego_perturbed_none", [*base, *PERTURBED]),
        ("lego_perturbed_refine", [*base, *PERTURBED, "model.refine_poses=frames"]),
        ("lego_perturbed_refine_window",  # BARF's window on the levels, the earlier default
         [*base, *PERTURBED, "model.refine_poses=frames", "model.coarse_to_fine=[0.1,0.5]"]),
    ]


def robots(res: dict) -> list[dict]:
    """Per robot: F, unseen completion, ATE given / refined (cm, °), frame error, residual."""
    out = []
    for a in res["per_agent"]:
        mesh = a.get("mesh") or {}
        row = {"f": mesh.get("fscore"), "unseen": mean(mesh.get("completion_unseen") or [0.0])}
        if "ate_given" in a:
            row["given"] = a["ate_given"]["raw"]
        if "ate_refined" in a:
            row["refined"] = a["ate_refined"]["raw"]
        for f in a.get("frame_error", []):
            row["frame_given"], row["frame_refined"] = f["given"], f["refined"]
        row["residual"] = a.get("own_depth_residual_cm")
        row["psnr"] = a["psnr"]
        out.append(row)
    return out


def cell(values: list[float], fmt: str = "{:.1f}", worst=min) -> str:
    """``mean / worst`` of the values, or n/a."""
    values = [v for v in values if v is not None]
    if not values:
        return "n/a"
    return f"{fmt.format(mean(values))} / {fmt.format(worst(values))}"


def errors(rows: list[dict], which: str, key: str) -> str:
    """``cell`` of the robots' ATE ``key`` of the ``which`` poses (worst: the largest)."""
    return cell([r[which][key] for r in rows if which in r], "{:.2f}", max)


def write_report(done, commands, missing, jobs, invocation, here, out=RESULTS) -> None:
    by_name = {jobs[i][0]: res for i, res in done}
    lines = [
        "# Real robots' poses: drift, frame offsets and pose refinement",
        "",
        f"Produced by `{invocation}` (benchmarks/poses.py). Each mapping job is "
        "`python -m ddnerf.train +experiment=apartment algorithm=cadmm topology=ring` on one "
        "apartment of the family, under a condition, with the given poses used as they are "
        "(**none**) or refined by each robot (`model.refine_poses=frames`, and `frames+frame` "
        "where the robots' frames are offset), by the default solver (**refine**: Adam on the "
        "field's loss, with the field) or by Gauss–Newton tracking against the map (**track**: "
        "`model.pose_solver=track`); the other pose settings at their defaults. Maps are "
        "scored against the ground truth from the true poses (docs/mapping-evaluation.md). A "
        "cell is `mean / worst` over every robot of every apartment run; ATE is raw (in the "
        "team's frame, robot 0's), RMSE over a robot's training frames.",
        "",
        "## Machine",
        "",
        machine_block(here),
        "",
    ]
    seeds = sorted({n.split("_")[0] for n in by_name if n.startswith("s")})
    if seeds:
        lines += mapping_tables(by_name, seeds)
    lego = {n: r for n, r in by_name.items() if n.startswith("lego")}
    if lego:
        lines += radiance_table(lego)
    lines += report_tail(missing, invocation, commands)
    write_text(out, "\n".join(lines) + "\n")


def mapping_tables(by_name: dict, seeds: list[str]) -> list[str]:
    lines = [
        "## Mapping (apartments " + ", ".join(s[1:] for s in seeds) + ")",
        "",
        "| condition | poses | robots' F % | unseen comp. % | ATE cm given → refined | "
        "ATE ° given → refined | frame cm / ° given → refined | own-frame depth residual cm "
        "| training min | job min |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    names = [*CONDITIONS, *BASIN]
    exact_f = {s: [r["f"] for r in robots(by_name[f"{s}_exact_none"])]
               for s in seeds if f"{s}_exact_none" in by_name}
    deltas: dict[tuple[str, str], list[float]] = {}
    for c in names:
        for mode in MODES:
            runs = [(s, by_name[f"{s}_{c}_{mode}"]) for s in seeds if f"{s}_{c}_{mode}" in by_name]
            if not runs:
                continue
            rows = [r for _, res in runs for r in robots(res)]
            for s, res in runs:
                if s in exact_f:
                    d = [r["f"] - e for r, e in zip(robots(res), exact_f[s])]
                    deltas.setdefault((c, mode), []).extend(d)
            given_cm = errors(rows, "given", "translation_cm")
            ref_cm = errors(rows, "refined", "translation_cm")
            given_deg = errors(rows, "given", "rotation_deg")
            ref_deg = errors(rows, "refined", "rotation_deg")
            fg = [r["frame_given"] for r in rows if "frame_given" in r]
            fr = [r["frame_refined"] for r in rows if "frame_refined" in r]
            frame = "n/a"
            if fr:
                frame = (
                    f"{cell([f['translation_cm'] for f in fg], '{:.2f}', max)} cm, "
                    f"{cell([f['rotation_deg'] for f in fg], '{:.2f}', max)}° → "
                    f"{cell([f['translation_cm'] for f in fr], '{:.2f}', max)} cm, "
                    f"{cell([f['rotation_deg'] for f in fr], '{:.2f}', max)}°"
                )
            wall = cell([res.get("job_wall_s", 0) / 60 for _, res in runs], worst=max)
            train = cell([res["wall_s"] / 60 for _, res in runs], "{:.2f}", max)
            lines.append(
                f"| {c} | {mode} | {cell([r['f'] for r in rows])} | "
                f"{cell([r['unseen'] for r in rows])} | "
                f"{given_cm} → {ref_cm if mode != 'none' else 'n/a'} | "
                f"{given_deg} → {ref_deg if mode != 'none' else 'n/a'} | {frame} | "
                f"{cell([r['residual'] for r in rows], '{:.2f}', max)} | {train} | {wall} |"
            )
    lines += ["", "F-points against the exact-pose run of the same apartment (each robot against "
              "itself; mean / worst):", "", "| condition | " + " | ".join(MODES) + " |",
              "|---|" + "---|" * len(MODES)]
    for c in names:
        got = [deltas.get((c, mode)) for mode in MODES]
        if any(got):
            lines.append(f"| {c} | " + " | ".join(cell(d or [], "{:+.2f}") for d in got) + " |")
    lines += ["", "Per apartment: the robots' F % (mean / worst robot):", "",
              "| condition | poses | " + " | ".join(f"apartment {s[1:]}" for s in seeds) + " |",
              "|---|---|" + "---|" * len(seeds)]
    for c in names:
        for mode in MODES:
            per = [by_name.get(f"{s}_{c}_{mode}") for s in seeds]
            if any(per):
                cells = [cell([r["f"] for r in robots(res)]) if res else "n/a" for res in per]
                lines.append(f"| {c} | {mode} | " + " | ".join(cells) + " |")
    basin = []
    for c in ["offset10", *BASIN]:
        fr = [r for s in seeds if f"{s}_{c}_refine" in by_name
              for r in robots(by_name[f"{s}_{c}_refine"]) if "frame_refined" in r]
        if fr:
            ok = sum(r["frame_refined"]["translation_cm"] <= RECOVERED[0]
                     and r["frame_refined"]["rotation_deg"] <= RECOVERED[1] for r in fr)
            basin.append(f"| {c} | {len(fr)} | {ok} ({100 * ok / len(fr):.0f} %) |")
    if basin:
        lines += ["", f"The basin: robots' frames recovered within {RECOVERED[0]:g} cm and "
                  f"{RECOVERED[1]:g}° (robot 0's frame is the team's and never offset):", "",
                  "| offset | robots | recovered |", "|---|---|---|", *basin]
    lines.append("")
    return lines


def radiance_table(lego: dict) -> list[str]:
    lines = ["## Radiance: lego 100×100, 3 C-ADMM agents, `+experiment=fast`, 200 rounds", "",
             "| run | agents' PSNR dB (mean / worst) | rotation error ° given → refined (worst "
             "agent) | position error cm given → refined (worst agent) | job min |",
             "|---|---|---|---|---|"]
    for name, res in lego.items():
        rows = robots(res)
        rot = pos = "n/a"
        if "given" in rows[0]:
            g = max(r["given"]["rotation_deg"] for r in rows)
            rr = max(r["refined"]["rotation_deg"] for r in rows) if "refined" in rows[0] else None
            rot = f"{g:.2f} → {'n/a' if rr is None else f'{rr:.2f}'}"
            gp = max(r["given"]["translation_cm"] for r in rows)
            rp = max(r["refined"]["translation_cm"] for r in rows) if "refined" in rows[0] else None
            pos = f"{gp:.2f} → {'n/a' if rp is None else f'{rp:.2f}'}"
        wall = res.get("job_wall_s", 0) / 60
        lines.append(f"| {name[5:]} | {cell([r['psnr'] for r in rows], '{:.2f}')} | {rot} | "
                     f"{pos} | {wall:.1f} |")
    lines.append("")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0,1,2,3,4", help="apartments of the family")
    parser.add_argument("--conditions", default=",".join(CONDITIONS), help="comma-separated")
    parser.add_argument("--basin", action="store_true", help="also the larger frame offsets")
    parser.add_argument("--radiance", action="store_true", help="also the lego jobs")
    parser.add_argument("--no-mapping", action="store_true", help="only the lego jobs")
    parser.add_argument("--data", type=Path, default=None, help="folder with nerf_synthetic/")
    parser.add_argument("--reuse", action="store_true", help="reuse finished runs")
    parser.add_argument("--modes", default=",".join(MODES), help="comma-separated poses modes")
    parser.add_argument("--out", type=Path, default=RESULTS, help="the report's file")
    parser.add_argument("--report", action="store_true", help="start no job: report what ran")
    args = parser.parse_args()
    conditions = names_of(args.conditions, CONDITIONS, "condition")
    modes = names_of(args.modes, MODES, "mode")
    seeds = seeds_of(args.seeds)
    jobs = [] if args.no_mapping else mapping_jobs(seeds, conditions, args.basin, modes)
    if args.radiance or args.no_mapping:
        data = args.data or default_data_root()
        if not (data / "nerf_synthetic" / "lego").is_dir():
            sys.exit(f"--data={data}: no nerf_synthetic/lego there")
        first = sum(name.startswith(f"s{seeds[0]}_") for name, _ in jobs)
        jobs[first:first] = radiance_jobs(data)  # after the first apartment: a cut run has both
    invocation = shlex.join(["python", "benchmarks/poses.py", *placeholders(sys.argv[1:], DATA)])
    here = machine()

    def write(done, commands, missing):
        if args.radiance or args.no_mapping:  # the lego jobs' folder, as --data's placeholder
            commands = [c.replace(str(data), DATA["--data"]) for c in commands]
        write_report(done, commands, missing, jobs, invocation, here, args.out)

    run_all(jobs, RUNS, write, reuse=args.reuse, report_only=args.report)
    print(f"report: {args.out}")


if __name__ == "__main__":
    main()
