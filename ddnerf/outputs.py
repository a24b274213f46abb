"""What rank 0 writes at the end of a run: results.json, the renders grid, the plots and the
printed tables, from every agent's final scores."""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

from ddnerf.eval.evaluate import save_images
from ddnerf.eval.gradients import plot_gradients
from ddnerf.eval.metrics import lpips_metric
from ddnerf.eval.report import format_table, mean_of, plot_curves, read_metrics, render_grid
from ddnerf.eval.traffic import communication_summary, format_traffic
from ddnerf.eval.trajectory import plot_trajectories
from ddnerf.io import write_json
from ddnerf.state import AgentRun
from ddnerf.tasks.refine import pose_lines


def write_outputs(run: AgentRun, per_agent: list[dict[str, Any]]) -> None:
    """Rank 0: results.json (``results``, plus the task's keys), renders.png, curves.png,
    gradients.png, and the final tables on stdout."""
    cfg, info, run_dir, setup = run.cfg, run.info, run.run_dir, run.setup
    renders = run_dir / "renders"
    save_images(renders / "gt", setup.test.names, setup.test.images)
    render_grid(renders, info.world_size, setup.test.names, run_dir / "renders.png")
    record = results(run, per_agent) | setup.task.summarize(run_dir, per_agent)
    write_json(run_dir / "results.json", record)
    plot_curves(run_dir / "metrics.jsonl", run_dir / "curves.png")
    rows = read_metrics(run_dir / "metrics.jsonl")
    plot_gradients({f"{cfg.algorithm.name}, agent 0": rows}, run_dir / "gradients.png")
    if (run_dir / "poses").is_dir():  # the agents refined their poses (model.refine_poses)
        plot_trajectories(run_dir / "poses", info.world_size, run_dir / "trajectories.png")
    print(format_table(record, lpips_metric()[1]), flush=True)
    for line in [*setup.task.report(record), *pose_lines(record)]:
        print(line, flush=True)
    print(format_traffic(record["communication"]), flush=True)
    print(f"results: {run_dir / 'results.json'}", flush=True)


def results(run: AgentRun, per_agent: list[dict[str, Any]]) -> dict[str, Any]:
    """results.json's keys every task shares (DESIGN §4's contract)."""
    cfg, info, setup, algo = run.cfg, run.info, run.setup, run.algo
    rounds = setup.resolved.rounds
    return {
        "config": run.config,
        "resolved": asdict(setup.resolved),
        "algorithm": cfg.algorithm.name,
        "agents": info.world_size,
        "topology": {
            "name": cfg.topology.name if algo.communicates else "none",
            "edges": setup.schedule.edges_used(rounds),
            "dynamic": setup.schedule.robots is not None,
        },
        "per_agent": per_agent,
        "mean": {key: mean_of([a[key] for a in per_agent]) for key in ("psnr", "ssim", "lpips")},
        "consensus_distance": run.progress.consensus,
        "iterations": rounds * cfg.algorithm.primal_steps,
        "rounds": rounds,
        "model_bytes": algo.flat.nbytes,
        # start of the agent to the end of training (final eval excluded), over every attempt
        "wall_s": run.progress.train_s,
        "resumed_from": run.progress.resumed_from,
        "test_views": setup.test.names,
        "communication": communication_summary(
            setup.schedule,
            rounds,
            algo.message_bytes,
            [a["bytes_received"] for a in per_agent],
            setup.raw,
            # what one message would have cost as float32, without codecs
            float32_bytes=algo.exchange.header_bytes + 4 * algo.message_numel,
        ),
    }
