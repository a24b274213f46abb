"""One agent's whole run: load its views, train with the chosen algorithm, evaluate, report.

Every rank runs ``run_agent``. Rank 0 also writes the run folder's shared files (metrics.jsonl,
results.json, plots) from what it gathers; the gathers are bookkeeping collectives, never the
algorithm's own traffic, which goes only through the exchange.
"""

from __future__ import annotations

import logging
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf
from tqdm import tqdm

from ddnerf.algorithms import ALGORITHMS, Algorithm
from ddnerf.comm import dist
from ddnerf.comm.exchange import GlooExchange
from ddnerf.comm.schedule import CommSchedule, build_schedule
from ddnerf.config import Config
from ddnerf.data import RayBatcher, Views, load_dataset, partition_views, prepare_scene
from ddnerf.eval.evaluate import evaluate, save_images
from ddnerf.eval.gradients import plot_gradients
from ddnerf.eval.metrics import consensus_distance, lpips_metric
from ddnerf.eval.report import (
    MetricsLog,
    format_table,
    mean_of,
    plot_curves,
    read_metrics,
    render_grid,
    write_json_atomic,
)
from ddnerf.eval.traffic import communication_summary, format_traffic, raw_data_cost
from ddnerf.models import build_model, density_layers
from ddnerf.rendering import render_rays

log = logging.getLogger("ddnerf")


class SetupError(Exception):
    """A bad input found before training; the message is one line for the user."""


@dataclass
class Setup:
    """What an agent holds before its first round."""

    train: Views
    test: Views
    schedule: CommSchedule
    partition: list[list[str]]
    raw: dict[str, Any]


def run_agent(cfg: Config, info: dist.DistInfo, run_dir: Path) -> int:
    """Runs this rank's agent to the end. Returns the process exit code (0 on success).

    Note:
        Blocks on every rank: setup, logging and evaluation end in collectives.
    """
    t_start = time.perf_counter()
    dist.set_threads(cfg.train.threads or dist.cpu_share(info.local_world_size))
    setup = _agreed_setup(cfg, info, run_dir)
    if setup is None:
        return 2
    torch.manual_seed(cfg.seed)  # the same Θ⁰ on every agent
    model = build_model(cfg.model)
    algo = _build_algorithm(cfg, info, setup, model)
    if info.is_main:
        log.info(
            "%s: %d agent(s), %s %s, %d parameters (%.2f MB per message)",
            cfg.algorithm.name, info.world_size, _topology_name(cfg, algo),
            "moving robots" if setup.schedule.robots else list(setup.schedule.potential.edges),
            algo.flat.numel, algo.message_bytes / 1e6,
        )  # fmt: skip
    cons = _train(cfg, info, run_dir, algo, setup)
    _finish(cfg, info, run_dir, algo, setup, cons, time.perf_counter() - t_start)
    # nobody leaves while rank 0 still writes: a peer closing its sockets early can abort
    # the others' gloo transport
    dist.barrier()
    return 0


def _agreed_setup(cfg: Config, info: dist.DistInfo, run_dir: Path) -> Setup | None:
    """Loads data and the graph on every rank; if any rank fails, rank 0 prints its message
    once and every rank returns None, so no rank is left waiting for the others."""
    error, setup = None, None
    data_dir = run_dir / "data"
    if info.is_main:  # the procedural scene is generated once, by rank 0
        _, error = _try(lambda: prepare_scene(cfg.dataset, data_dir))
    dist.barrier()
    if error is None:
        setup, error = _try(lambda: _setup(cfg, info, data_dir))
    errors = [e for e in dist.all_gather_objects(error) if e is not None]
    if errors:
        if info.is_main:
            print(f"ddnerf: error: {errors[0]}", file=sys.stderr)
        return None
    return setup


def _try(fn):
    """``(fn(), None)``, or ``(None, message)`` when fn fails on bad input."""
    try:
        return fn(), None
    except (ValueError, OSError) as e:
        return None, str(e)


def _setup(cfg: Config, info: dist.DistInfo, data_dir: Path) -> Setup:
    train, test = load_dataset(cfg.dataset, data_dir)
    n = info.world_size
    parts = partition_views(train.poses, n, cfg.dataset.partition)
    names = [[train.names[i] for i in idx] for idx in parts]
    talks = ALGORITHMS[cfg.algorithm.name].communicates
    trajectories = [train.centers[idx] for idx in parts]  # capture order: each robot's path
    schedule = build_schedule(cfg.topology, cfg.comm, n, cfg.seed, trajectories, talks)
    return Setup(train.subset(parts[info.rank]), test, schedule, names, raw_data_cost(train))


def _topology_name(cfg: Config, algo: Algorithm) -> str:
    return cfg.topology.name if algo.communicates else "none"


def _build_algorithm(cfg: Config, info: dist.DistInfo, setup: Setup, model) -> Algorithm:
    gen = torch.Generator().manual_seed(cfg.seed * 7919 + info.rank + 1)
    batcher = RayBatcher(setup.train, cfg.train.batch_rays, gen)
    near, far, white = setup.train.near, setup.train.far, cfg.dataset.white_background

    def loss_fn() -> torch.Tensor:
        """L_i: mean squared colour error of a fresh batch (coarse + fine pass)."""
        batch = batcher.next()
        out = render_rays(
            batch.origins, batch.dirs, model, cfg.model, near, far, white, True, gen,
            batch.viewdirs,
        )  # fmt: skip
        loss = (out["rgb"] - batch.rgb).square().mean()
        if "rgb_coarse" in out:
            loss = loss + (out["rgb_coarse"] - batch.rgb).square().mean()
        return loss

    exchange = GlooExchange(setup.schedule.potential, info.rank)
    cls = ALGORITHMS[cfg.algorithm.name]
    algo = cls(cfg.algorithm, model, loss_fn, exchange, cfg.train.rounds, setup.schedule)
    algo.watch(density_layers(model))
    return algo


def _train(cfg: Config, info: dist.DistInfo, run_dir: Path, algo: Algorithm, setup: Setup):
    """The round loop. Returns the final consensus distance."""
    metrics = MetricsLog(run_dir / "metrics.jsonl") if info.is_main else None
    bar = tqdm(
        total=cfg.train.rounds, desc="rounds", unit="round", dynamic_ncols=True,
        disable=not (info.is_main and cfg.train.progress), file=sys.stderr,
    )  # fmt: skip
    window = {"compute_s": 0.0, "comm_s": 0.0, "bytes_sent": 0, "bytes_received": 0}
    cons = float("nan")
    for k in range(cfg.train.rounds):
        if info.is_main and algo.communicates:
            _log_connectivity(setup.schedule, k)
        last = k == cfg.train.rounds - 1
        logged = (k + 1) % cfg.train.log_every == 0 or last
        stats = algo.round(k, grad_norms=logged)
        for key in window:
            window[key] += getattr(stats, key)
        bar.update(1)
        if not logged:
            continue
        row: dict[str, Any] = {"round": k + 1, "agent": info.rank, "loss": stats.loss}
        row["objective"] = stats.objective
        cons = _consensus(algo)
        row["consensus_distance"] = cons
        row.update(window, bytes_sent_total=algo.exchange.ledger.sent)
        row["bytes_received_total"] = algo.exchange.ledger.received
        row["edges_up"] = len(setup.schedule.graph(k).edges)
        row["connected"] = len(setup.schedule.components(k)) == 1
        if stats.grad_norms is not None:  # per density layer, mean over the round's steps
            row["grad_data"] = stats.grad_norms["data"]
            row["grad_objective"] = stats.grad_norms["objective"]
        if cfg.train.eval_every and ((k + 1) % cfg.train.eval_every == 0 or last):
            row["psnr"] = _quick_psnr(cfg, algo, setup)
        window = dict.fromkeys(window, 0)
        rows = dist.gather_objects(row)
        if metrics is not None:
            metrics.write(rows)
            bar.set_postfix_str(" ".join(f"{r['loss']:.4f}" for r in rows), refresh=False)
    bar.close()
    if metrics is not None:
        metrics.close()
    return cons


def _log_connectivity(schedule: CommSchedule, k: int) -> None:
    """Says when the round's graph falls apart and when it is whole again."""
    if not schedule.communicates(k):
        return
    parts = schedule.components(k)
    before = None if k == 0 else len(schedule.components(k - 1))
    if len(parts) > 1 and before != len(parts):
        groups = " ".join("{" + ", ".join(map(str, c)) + "}" for c in parts)
        log.warning(
            "round %d: the communication graph is disconnected: %s; agents go on with the "
            "neighbours they can reach", k, groups,
        )  # fmt: skip
    elif len(parts) == 1 and before not in (None, 1):
        log.info("round %d: the communication graph is connected again", k)


def _consensus(algo: Algorithm) -> float:
    """Mean over agents of ||Θ_i − Θ̄|| / ||Θ̄|| (two bookkeeping all-reduces)."""
    theta = algo.flat.data.detach()
    mine = consensus_distance(theta, dist.all_mean(theta.clone()))
    return float(dist.all_mean(torch.tensor([mine], dtype=torch.float64)))


def _quick_psnr(cfg: Config, algo: Algorithm, setup: Setup) -> float:
    white = cfg.dataset.white_background
    return evaluate(algo.model, cfg.model, setup.test, white, with_lpips=False).psnr


def _finish(cfg, info, run_dir, algo, setup, cons, train_wall_s: float) -> None:
    """Evaluates every agent on the same test views; rank 0 writes results.json and the table."""
    renders = run_dir / "renders"
    res = evaluate(
        algo.model, cfg.model, setup.test, cfg.dataset.white_background,
        save_dir=renders / f"agent_{info.rank}",
    )  # fmt: skip
    mine = {
        "rank": info.rank,
        "train_views": setup.partition[info.rank],
        "psnr": res.psnr,
        "ssim": res.ssim,
        "lpips": res.lpips,
        "bytes_sent": algo.exchange.ledger.sent,
        "bytes_received": algo.exchange.ledger.received,
        "per_view_psnr": res.per_view_psnr,
    }
    per_agent = dist.gather_objects(mine)
    if not info.is_main:
        return
    save_images(renders / "gt", setup.test.names, setup.test.images)
    render_grid(renders, info.world_size, setup.test.names, run_dir / "renders.png")
    results = _results(cfg, info, setup, algo, per_agent, cons, train_wall_s)
    write_json_atomic(run_dir / "results.json", results)
    plot_curves(run_dir / "metrics.jsonl", run_dir / "curves.png")
    rows = read_metrics(run_dir / "metrics.jsonl")
    plot_gradients({f"{cfg.algorithm.name}, agent 0": rows}, run_dir / "gradients.png")
    print(format_table(results, lpips_metric()[1]), flush=True)
    print(format_traffic(results["communication"]), flush=True)
    print(f"results: {run_dir / 'results.json'}", flush=True)


def _results(cfg, info, setup, algo, per_agent, cons, wall_s) -> dict[str, Any]:
    return {
        "config": OmegaConf.to_container(OmegaConf.structured(cfg)),
        "algorithm": cfg.algorithm.name,
        "agents": info.world_size,
        "topology": {
            "name": _topology_name(cfg, algo),
            "edges": setup.schedule.edges_used(cfg.train.rounds),
            "dynamic": setup.schedule.robots is not None,
        },
        "per_agent": per_agent,
        "mean": {key: mean_of([a[key] for a in per_agent]) for key in ("psnr", "ssim", "lpips")},
        "consensus_distance": cons,
        "iterations": cfg.train.rounds * cfg.algorithm.primal_steps,
        "rounds": cfg.train.rounds,
        "model_bytes": algo.flat.nbytes,
        "wall_s": wall_s,  # start of the agent to the end of training (final eval excluded)
        "test_views": setup.test.names,
        "communication": communication_summary(
            setup.schedule,
            cfg.train.rounds,
            algo.message_bytes,
            [a["bytes_received"] for a in per_agent],
            setup.raw,
        ),  # fmt: skip
    }
