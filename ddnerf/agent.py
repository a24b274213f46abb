"""One agent's whole run: load its views, train with the chosen algorithm, evaluate, report.

Every rank runs ``run_agent``. Rank 0 also writes the run folder's shared files (metrics.jsonl,
results.json, plots) from what it gathers; the gathers are bookkeeping collectives, never the
algorithm's own traffic, which goes only through the exchange.

Each agent checkpoints every ``train.checkpoint_every`` rounds and resumes from the newest round
every agent has (``ddnerf.checkpoint``). It stops, with one line naming the cause, when a
neighbour stalls or leaves (exit code 3) or when its loss is not finite (exit code 4, with its
last good state on disk); bad input stops the run before training (exit code 2).
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import OmegaConf
from tqdm import tqdm

from ddnerf import checkpoint
from ddnerf.algorithms import ALGORITHMS, Algorithm
from ddnerf.algorithms.base import NonFiniteLoss, clone_state
from ddnerf.comm import dist
from ddnerf.comm.exchange import GlooExchange, PeerError
from ddnerf.comm.schedule import CommSchedule, build_schedule
from ddnerf.config import Config
from ddnerf.data import RayBatcher, Views, load_dataset, partition_views, prepare_scene
from ddnerf.data.load import room_root
from ddnerf.data.stream import FrameStream, RGBDBatcher
from ddnerf.eval import mapping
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
from ddnerf.faults import Faults
from ddnerf.models import NeRF, build_model, density_layers
from ddnerf.rendering import render_rays
from ddnerf.rendering.sdf import RGBDLossWeights, depth_guided_samples, rgbd_losses, total_loss

log = logging.getLogger("ddnerf")


class SetupError(Exception):
    """A bad input found before training; the message is one line for the user."""


@dataclass
class Setup:
    """What an agent holds before its first round.

    For RGB-D mapping (``model=sdf``) also: the [start, end) ranges of ``train`` that are its
    trajectories (one; all of them for the centralised server), the scene box, and, for the
    final evaluation only, every agent's training cameras and the ground-truth surface (read
    and culled before training, so that a bad mesh file stops the run before it starts).
    """

    train: Views
    test: Views
    schedule: CommSchedule
    partition: list[list[str]]
    raw: dict[str, Any]
    segments: list[tuple[int, int]] = field(default_factory=list)
    bounds: torch.Tensor | None = None
    cameras: Views | None = None
    gt_mesh: Path | None = None
    truth: mapping.GroundTruth | None = None


@dataclass
class Progress:
    """What the round loop carries from round to round besides the algorithm's state.

    Attributes:
        window: compute, communication and waiting seconds and bytes since the last logged
            round.
        totals: compute, communication and waiting seconds of the whole run.
        consensus: the consensus distance at the last logged round.
        train_s: seconds of training in earlier attempts of this run (before a resume).
        eval_s: seconds of those spent on test-view evaluations during training
            (``train.eval_every``), which metrics.jsonl's ``train_s`` leaves out.
        resumed_from: the rounds this run resumed from, in order.
    """

    window: dict[str, float] = field(default_factory=lambda: dict.fromkeys(WINDOW, 0))
    totals: dict[str, float] = field(default_factory=lambda: dict.fromkeys(TIMES, 0.0))
    consensus: float = float("nan")
    train_s: float = 0.0
    eval_s: float = 0.0
    resumed_from: list[int] = field(default_factory=list)


TIMES = ("compute_s", "comm_s", "wait_s")
WINDOW = (*TIMES, "bytes_sent", "bytes_received")


@dataclass
class Run:
    """One agent's run: its config and place in the group, data, algorithm and bookkeeping."""

    cfg: Config
    info: dist.DistInfo
    run_dir: Path
    setup: Setup
    algo: Algorithm
    gen: torch.Generator  # the agent's ray sampling
    faults: Faults
    t_start: float
    stream: FrameStream | None = None  # the frames held in each round (model=sdf)
    progress: Progress = field(default_factory=Progress)
    last_good: dict[str, Any] | None = None  # the snapshot at the start of the current round

    @cached_property
    def config(self) -> dict[str, Any]:
        """The resolved config as plain dicts (stored with every checkpoint)."""
        return _config_dict(self.cfg)

    @cached_property
    def identity(self) -> dict[str, Any]:
        """What a checkpoint must match to be resumed by this run."""
        return {
            "agents": self.info.world_size,
            "rank": self.info.rank,
            "algorithm": self.cfg.algorithm.name,
            "parameters": self.algo.flat.numel,
            "model": self.config["model"],
            "compress": self.cfg.comm.compress,
        }

    def elapsed(self) -> float:
        """Seconds of training so far, over every attempt of this run."""
        return self.progress.train_s + time.perf_counter() - self.t_start

    def snapshot(self, k: int) -> dict[str, Any]:
        """The checkpoint of this agent at the start of round k (copies, not views)."""
        return {
            "format": checkpoint.FORMAT,
            "identity": self.identity,
            "config": self.config,
            "round": k,
            # the tensors of the previous round's snapshot are reused: it is saved or dropped
            # before the next one is taken
            "algorithm": self.algo.state_dict(into=(self.last_good or {}).get("algorithm")),
            "buffers": clone_state(  # e.g. the occupancy grid
                dict(self.algo.model.named_buffers()), (self.last_good or {}).get("buffers")
            ),
            "rng": {"batches": self.gen.get_state(), "torch": torch.get_rng_state()},
            "ledger": self.algo.exchange.ledger.state_dict(),
            "codecs": self.algo.exchange.codec_state(),
            "progress": {**asdict(self.progress), "train_s": self.elapsed()},
        }

    def restore(self, state: dict[str, Any]) -> None:
        """Continues from a ``snapshot``."""
        self.algo.load_state_dict(state["algorithm"])
        checkpoint.load_buffers(self.algo.model, state.get("buffers", {}))
        self.gen.set_state(state["rng"]["batches"])
        torch.set_rng_state(state["rng"]["torch"])
        self.algo.exchange.ledger.load_state_dict(state["ledger"])
        self.algo.exchange.load_codec_state(state.get("codecs", {}))
        self.progress = Progress(**state["progress"])
        self.progress.resumed_from.append(int(state["round"]))
        self.t_start = time.perf_counter()


def run_agent(cfg: Config, info: dist.DistInfo, run_dir: Path) -> int:
    """Runs this rank's agent to the end. Returns the process exit code (0 on success).

    Note:
        Blocks on every rank: setup, logging and evaluation end in collectives.
    """
    t_start = time.perf_counter()
    dist.set_threads(cfg.train.threads or dist.cpu_share(info.local_world_size))
    try:
        return _run(cfg, info, run_dir, t_start)
    except PeerError as e:  # a neighbour stalled or left, or the group broke
        dist.announce_stop(str(e))
        _error(f"{e}; stopping")
        return 3


def _run(cfg: Config, info: dist.DistInfo, run_dir: Path, t_start: float) -> int:
    setup = _agreed_setup(cfg, info, run_dir)
    if setup is None:
        return 2
    torch.manual_seed(cfg.seed)  # the same Θ⁰ on every agent
    run = _build(cfg, info, run_dir, setup, build_model(cfg.model, setup.bounds), t_start)
    start = _agreed_resume(run)
    if start is None:
        return 2
    run.faults.arm(resumed=start > 0)
    if info.is_main and run.stream is not None and run.stream.online:
        need = run.stream.rounds_to_receive()
        if cfg.train.rounds < need:
            log.warning(
                "train.rounds=%d ends before the last frames arrive (round %d at "
                "train.frames_per_round=%d): the rest are never trained on",
                cfg.train.rounds, need, cfg.train.frames_per_round,
            )  # fmt: skip
    if info.is_main:
        algo = run.algo
        log.info(
            "%s: %d agent(s), %s %s, %d parameters (%.2f MB per message)",
            cfg.algorithm.name, info.world_size, _topology_name(cfg, algo),
            "moving robots" if setup.schedule.robots else list(setup.schedule.potential.edges),
            algo.flat.numel, algo.message_bytes / 1e6,
        )  # fmt: skip
    try:
        _train(run, start)
    except NonFiniteLoss as e:
        _stop_non_finite(run, e)
        return 4
    _finish(run)
    # nobody leaves while rank 0 still writes: a peer closing its sockets early can abort
    # the others' gloo transport
    dist.guarded("the end of the run", dist.barrier)
    return 0


def _agreed_setup(cfg: Config, info: dist.DistInfo, run_dir: Path) -> Setup | None:
    """Loads data and the graph on every rank; if any rank fails, rank 0 prints its message
    once and every rank returns None, so no rank is left waiting for the others."""
    error, setup = None, None
    data_dir = run_dir / "data"
    if info.local_rank == 0:  # the procedural scene is generated once per machine (a copy
        # published at the same moment by another machine sharing the folder is accepted)
        _, error = _try(lambda: prepare_scene(cfg.dataset, data_dir))
    dist.guarded("setup", dist.barrier)
    if error is None:
        setup, error = _try(lambda: _setup(cfg, info, data_dir))
    errors = [e for e in dist.guarded("setup", dist.all_gather_objects, error) if e is not None]
    if errors:
        if info.is_main:
            _error(errors[0])
        return None
    return setup


def _error(line: str) -> None:
    """``ddnerf: error: <line>`` on stderr in one write, so agents sharing a terminal or a log
    never interleave their lines."""
    sys.stderr.write(f"ddnerf: error: {line}\n")
    sys.stderr.flush()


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
    setup = Setup(train.subset(parts[info.rank]), test, schedule, names, raw_data_cost(train))
    if cfg.model.kind == "sdf":
        _mapping_setup(cfg, setup, train, info, data_dir)
    return setup


def _mapping_setup(
    cfg: Config, setup: Setup, train: Views, info: dist.DistInfo, data_dir: Path
) -> None:
    """The trajectories, scene box, evaluation cameras and ground truth of RGB-D mapping.

    The trajectories are the partition into ``cfg.agents`` parts, whoever trains: the
    centralised server holds them all, each arriving at its robot's pace.
    """
    if train.depths is None:
        raise ValueError(f"model=sdf needs depth images; dataset={cfg.dataset.name} has none")
    parts = partition_views(train.poses, cfg.agents, cfg.dataset.partition)
    owner = np.zeros(len(train), dtype=np.int64)
    for a, idx in enumerate(parts):
        owner[idx] = a
    mine = parts if cfg.algorithm.name == "centralized" else [parts[info.rank]]
    order = np.concatenate(mine)
    setup.train = train.subset(order)
    ends = np.cumsum([len(p) for p in mine])
    setup.segments = [(int(e - len(p)), int(e)) for p, e in zip(mine, ends)]
    setup.cameras, setup.gt_mesh = train, _gt_mesh_path(cfg, data_dir)
    if setup.gt_mesh is not None:
        mesh = mapping.load_gt_mesh(setup.gt_mesh)
        setup.truth = mapping.GroundTruth(mesh, train, owner, mapping.SAMPLES, cfg.seed)
    if cfg.model.bounds is None:  # identical on every agent: all read the same cameras
        pad = 2 * cfg.model.truncation
        setup.bounds = torch.from_numpy(mapping.scene_bounds(train, pad))


def _topology_name(cfg: Config, algo: Algorithm) -> str:
    return cfg.topology.name if algo.communicates else "none"


def make_rgbd_loss_fn(
    cfg: Config,
    model: NeRF,
    views: Views,
    gen: torch.Generator,
    stream: FrameStream,
    faults: Faults | None = None,
) -> Callable[[], torch.Tensor]:
    """The RGB-D mapping loss L_i (``model=sdf``): each call draws ``cfg.train.batch_rays``
    measured rays from the frames ``stream`` holds in its current round (``data.stream``),
    samples them around the measured depth and returns the weighted sum of the colour, depth,
    SDF and free-space losses (``rendering.sdf``)."""
    batcher = RGBDBatcher(views, cfg.train.batch_rays, gen)
    m, field_ = cfg.model, model.coarse
    weights = RGBDLossWeights(m.w_color, m.w_depth, m.w_sdf, m.w_free)

    def loss_fn() -> torch.Tensor:
        if stream.online:
            current, keys = stream.current
            batch = batcher.next(current, keys, cfg.train.current_fraction)
        else:
            batch = batcher.uniform()
        t = depth_guided_samples(
            batch.depth, views.near, m.truncation, m.n_coarse, m.n_surface, gen
        )
        s, rgb = field_(batch.origins[:, None, :] + t[..., None] * batch.dirs[:, None, :])
        losses = rgbd_losses(s, rgb, t, batch.rgb, batch.depth, m.truncation)
        loss = total_loss(losses, weights)
        return loss if faults is None else faults.loss(loss)

    return loss_fn


def make_loss_fn(
    cfg: Config, model: NeRF, views: Views, gen: torch.Generator, faults: Faults | None = None
) -> Callable[[], torch.Tensor]:
    """The data loss L_i of an agent holding ``views``: each call draws a fresh batch of
    ``cfg.train.batch_rays`` rays (from ``gen``) and returns its mean squared colour error
    (coarse + fine pass). Fields with a ``before_step`` hook (the occupancy grid) get it first."""
    batcher = RayBatcher(views, cfg.train.batch_rays, gen)
    near, far, white = views.near, views.far, cfg.dataset.white_background
    hooks = [f.before_step for f in (model.coarse, model.fine) if hasattr(f, "before_step")]

    def loss_fn() -> torch.Tensor:
        for hook in hooks:
            hook()
        batch = batcher.next()
        out = render_rays(
            batch.origins, batch.dirs, model, cfg.model, near, far, white, True, gen,
            batch.viewdirs,
        )  # fmt: skip
        loss = (out["rgb"] - batch.rgb).square().mean()
        if "rgb_coarse" in out:
            loss = loss + (out["rgb_coarse"] - batch.rgb).square().mean()
        return loss if faults is None else faults.loss(loss)

    return loss_fn


def _build(cfg: Config, info: dist.DistInfo, run_dir: Path, setup: Setup, model, t_start) -> Run:
    gen = torch.Generator().manual_seed(cfg.seed * 7919 + info.rank + 1)
    faults = Faults(cfg.fault, info.rank)
    stream = None
    if cfg.model.kind == "sdf":
        t = cfg.train
        stream = FrameStream(
            setup.segments, t.mode == "online", t.frames_per_round, t.keyframe_every
        )
        loss_fn = make_rgbd_loss_fn(cfg, model, setup.train, gen, stream, faults)
    else:
        loss_fn = make_loss_fn(cfg, model, setup.train, gen, faults)
    exchange = GlooExchange(setup.schedule.potential, info.rank, timeout_s=cfg.comm.timeout_s)
    exchange.configure(cfg.comm)
    exchange.outgoing = faults.outgoing
    cls = ALGORITHMS[cfg.algorithm.name]
    algo = cls(cfg.algorithm, model, loss_fn, exchange, cfg.train.rounds, setup.schedule)
    algo.watch(density_layers(model))
    return Run(cfg, info, run_dir, setup, algo, gen, faults, t_start, stream)


def _agreed_resume(run: Run) -> int | None:
    """The round to start from: 0, or the newest round every agent has a checkpoint of, with
    this agent's state restored from it. None (on every rank) when any rank cannot resume,
    after rank 0 printed why."""
    rank, run_dir = run.info.rank, run.run_dir
    found = dist.guarded(
        "the search for checkpoints",
        dist.all_gather_objects,
        (checkpoint.rounds_of(run_dir, rank), checkpoint.read_stopped(run_dir)),
    )
    stopped = next((s for _, s in found if s is not None), None)
    if stopped is not None:
        if run.info.is_main:
            _error(
                f"{run_dir / checkpoint.STOPPED}: this run was stopped "
                f"({stopped.get('reason', 'no reason recorded')}); not resuming it. Start a new "
                "run folder, or delete that file to resume from the last checkpoint anyway"
            )
        return None
    k = checkpoint.newest_common([rounds for rounds, _ in found])
    mine = found[rank][0]
    # without a common round, an agent's own files must still be this run's (a crash while the
    # first checkpoint was written), not another team's: those are never overwritten
    newest = k if k is not None else (max(mine) if mine else None)
    error, changed = None, []
    if newest is not None:
        path = checkpoint.agent_path(run_dir, newest, rank)
        try:
            state = checkpoint.load(path)
            checkpoint.check_identity(path, state["identity"], run.identity)
            if k is not None:
                run.restore(state)
                changed = checkpoint.changed_settings(state.get("config", {}), run.config)
        except (checkpoint.CheckpointError, KeyError, ValueError, RuntimeError) as e:
            error = str(e) if isinstance(e, checkpoint.CheckpointError) else f"{path}: {e}"
    errors = dist.guarded("the resume", dist.all_gather_objects, error)
    errors = [e for e in errors if e is not None]
    if errors:
        if run.info.is_main:
            _error(errors[0])
        return None
    if k is None:
        return 0
    if run.info.is_main:
        log.info("resuming from round %d (%s)", k, checkpoint.round_dir(run_dir, k))
        if changed:
            log.warning(
                "resuming with settings other than the checkpoint's: %s", "; ".join(changed)
            )
    return k


def _config_dict(cfg: Config) -> dict[str, Any]:
    return OmegaConf.to_container(OmegaConf.structured(cfg))


def _save_checkpoint(run: Run, state: dict[str, Any]) -> None:
    """Writes this agent's file of ``state``'s round; once every agent has, drops older rounds."""
    k = state["round"]
    checkpoint.save(checkpoint.agent_path(run.run_dir, k, run.info.rank), state)
    dist.checkin(run.cfg.comm.timeout_s, f"round {k}'s checkpoint")
    checkpoint.prune(run.run_dir, run.info.rank, keep_from=k)


def _stop_non_finite(run: Run, err: NonFiniteLoss) -> None:
    """Saves the state at the start of the failed round, marks the run stopped, says so."""
    k, rank = run.faults.round, run.info.rank
    path = checkpoint.agent_path(run.run_dir, k, rank)
    checkpoint.save(path, run.last_good)
    reason = f"agent {rank}: {err} in round {k}"
    dist.announce_stop(reason)
    checkpoint.write_stopped(
        run.run_dir, {"agent": rank, "round": k, "reason": reason, "checkpoint": str(path)}
    )
    _error(
        f"{reason}; stopped. Its last good state (the start of round {k}) is {path}; "
        f"{checkpoint.STOPPED} keeps a restart from resuming this run"
    )


def _train(run: Run, start: int) -> None:
    """The round loop, from round ``start`` to the end; checkpoints along the way."""
    cfg, info, algo, setup = run.cfg, run.info, run.algo, run.setup
    rounds, every = cfg.train.rounds, cfg.train.checkpoint_every
    path = run.run_dir / "metrics.jsonl"
    metrics = MetricsLog(path, keep_through=start if start else None) if info.is_main else None
    bar = tqdm(
        total=rounds, initial=start, desc="rounds", unit="round", dynamic_ncols=True,
        disable=not (info.is_main and cfg.train.progress), file=sys.stderr,
    )  # fmt: skip
    window = run.progress.window
    for k in range(start, rounds):
        run.last_good = run.snapshot(k)  # what a non-finite loss in round k falls back to
        if every and k > start and k % every == 0:
            _save_checkpoint(run, run.last_good)
        run.faults.at_round_start(k)
        if run.stream is not None:
            run.stream.start_round(k)
        if info.is_main and algo.communicates:
            _log_connectivity(setup.schedule, k)
        last = k == rounds - 1
        logged = (k + 1) % cfg.train.log_every == 0 or last
        stats = algo.round(k, grad_norms=logged)
        for key in window:
            window[key] += getattr(stats, key)
        for key in TIMES:
            run.progress.totals[key] += getattr(stats, key)
        bar.update(1)
        if not logged:
            continue
        dist.checkin(cfg.comm.timeout_s, f"round {k + 1}'s metrics")
        row: dict[str, Any] = {"round": k + 1, "agent": info.rank, "loss": stats.loss}
        row["objective"] = stats.objective
        run.progress.consensus = dist.guarded(f"round {k + 1}'s metrics", _consensus, algo)
        row["consensus_distance"] = run.progress.consensus
        row.update(window, bytes_sent_total=algo.exchange.ledger.sent)
        row["bytes_received_total"] = algo.exchange.ledger.received
        row["messages_rejected"] = len(algo.exchange.ledger.rejected)
        if run.stream is not None:
            row["frames"] = run.stream.received(k)
        if hasattr(algo.model.coarse, "occupancy"):
            row["occupied"] = algo.model.coarse.occupancy.fraction()
        row["edges_up"] = len(setup.schedule.graph(k).edges)
        row["connected"] = len(setup.schedule.components(k)) == 1
        if stats.grad_norms is not None:  # per density layer, mean over the round's steps
            row["grad_data"] = stats.grad_norms["data"]
            row["grad_objective"] = stats.grad_norms["objective"]
        if cfg.train.eval_every and ((k + 1) % cfg.train.eval_every == 0 or last):
            t_eval = time.perf_counter()
            row.update(_quick_eval(cfg, algo, setup))
            run.progress.eval_s += time.perf_counter() - t_eval
        row["train_s"] = run.elapsed() - run.progress.eval_s
        window.update(dict.fromkeys(window, 0))
        rows = dist.guarded(f"round {k + 1}'s metrics", dist.gather_objects, row)
        if metrics is not None:
            metrics.write(rows)
            bar.set_postfix_str(" ".join(f"{r['loss']:.4f}" for r in rows), refresh=False)
    bar.close()
    algo.finish_pending()  # the last round's messages under comm.overlap: nobody uses them
    if metrics is not None:
        metrics.close()
    if start < rounds:  # the trained model, as a checkpoint of the end of the run
        _save_checkpoint(run, run.snapshot(rounds))
    run.progress.train_s = run.elapsed()
    run.t_start = time.perf_counter()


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


def _quick_eval(cfg: Config, algo: Algorithm, setup: Setup) -> dict[str, float]:
    """PSNR on the test views (and depth L1 for an RGB-D map), for metrics.jsonl."""
    if cfg.model.kind == "sdf":
        depths, images = mapping.render_rgbd(algo.model.coarse, cfg.model, setup.test)
        scores = mapping.view_scores(depths, images, setup.test)
        return {"psnr": scores["psnr"], "depth_l1_cm": scores["depth_l1_cm"]}
    white = cfg.dataset.white_background
    return {"psnr": evaluate(algo.model, cfg.model, setup.test, white, with_lpips=False).psnr}


def _finish(run: Run) -> None:
    """Evaluates every agent on the same test views; rank 0 writes results.json and the table."""
    cfg, info, run_dir, algo, setup = run.cfg, run.info, run.run_dir, run.algo, run.setup
    renders = run_dir / "renders"
    if cfg.model.kind == "sdf":
        scores = _evaluate_map(run, renders / f"agent_{info.rank}")
    else:
        res = evaluate(
            algo.model, cfg.model, setup.test, cfg.dataset.white_background,
            save_dir=renders / f"agent_{info.rank}",
        )  # fmt: skip
        scores = {"psnr": res.psnr, "ssim": res.ssim, "lpips": res.lpips}
        scores["per_view_psnr"] = res.per_view_psnr
    per_view = scores.pop("per_view_psnr")
    mine = {
        "rank": info.rank,
        "train_views": setup.partition[info.rank],
        **scores,
        "bytes_sent": algo.exchange.ledger.sent,
        "bytes_received": algo.exchange.ledger.received,
        "messages_rejected": len(algo.exchange.ledger.rejected),
        "rejections": [list(r) for r in algo.exchange.ledger.rejected],
        **run.progress.totals,  # compute / communication / waiting seconds of training
        "per_view_psnr": per_view,
    }
    per_agent = dist.guarded("the final evaluation", dist.gather_objects, mine)
    if not info.is_main:
        return
    save_images(renders / "gt", setup.test.names, setup.test.images)
    render_grid(renders, info.world_size, setup.test.names, run_dir / "renders.png")
    results = _results(run, per_agent)
    if cfg.model.kind == "sdf":
        results["mapping"] = _mapping_summary(run, per_agent)
    write_json_atomic(run_dir / "results.json", results)
    plot_curves(run_dir / "metrics.jsonl", run_dir / "curves.png")
    rows = read_metrics(run_dir / "metrics.jsonl")
    plot_gradients({f"{cfg.algorithm.name}, agent 0": rows}, run_dir / "gradients.png")
    print(format_table(results, lpips_metric()[1]), flush=True)
    if "mapping" in results:
        print(mapping.format_mapping(results), flush=True)
    print(format_traffic(results["communication"]), flush=True)
    print(f"results: {run_dir / 'results.json'}", flush=True)


def _gt_mesh_path(cfg: Config, data_dir: Path) -> Path | None:
    """The ground-truth mesh: ``dataset.gt_mesh``, or the generated room's."""
    if cfg.dataset.gt_mesh:
        return Path(cfg.dataset.gt_mesh)
    if cfg.dataset.name == "room":
        return room_root(cfg.dataset, data_dir) / "mesh.ply"
    return None


def _evaluate_map(run: Run, render_dir: Path) -> dict[str, Any]:
    """This agent's held-out view scores, mesh (PLY and picture) and mesh metrics."""
    cfg, setup, rank = run.cfg, run.setup, run.info.rank
    field_ = run.algo.model.coarse
    depths, images = mapping.render_rgbd(field_, cfg.model, setup.test)
    scores = mapping.view_scores(depths, images, setup.test)
    save_images(render_dir, setup.test.names, images)
    mesh_dir = run.run_dir / "meshes"
    mesh = mapping.agent_mesh(field_, cfg.model, mesh_dir / f"agent_{rank}.ply")
    box = field_.bounds.numpy()
    mapping.save_overview(mesh, box, mesh_dir / f"agent_{rank}.png", setup.cameras)
    scores["lpips"] = None  # not defined for this mode's renders: see results["mapping"]
    scores["mesh"] = None
    if setup.truth is not None:
        scores["mesh"] = setup.truth.score(mesh, mapping.SAMPLES, cfg.seed + 1)
        if run.info.is_main:
            mapping.save_overview(setup.truth.mesh, box, mesh_dir / "gt.png", setup.cameras)
    return scores


def _mapping_summary(run: Run, per_agent: list[dict[str, Any]]) -> dict[str, Any]:
    """results.json's ``mapping``: the mode, the ground truth used, mean mesh metrics; and
    ``meshes.png``, every agent's mesh beside the ground truth."""
    cfg, gt_path = run.cfg, run.setup.gt_mesh
    meshes = [a["mesh"] for a in per_agent]
    keys = ("accuracy_cm", "completion_cm", "completion_ratio", "chamfer_l1_cm", "fscore")
    summary: dict[str, Any] = {
        "mode": cfg.train.mode,
        "frames_per_round": cfg.train.frames_per_round,
        "keyframe_every": cfg.train.keyframe_every,
        "threshold_cm": 100 * mapping.THRESHOLD,
        "gt_mesh": None if gt_path is None else str(gt_path),
        "mean": {k: mean_of([m[k] if m else None for m in meshes]) for k in keys},
        "depth_l1_cm": mean_of([a["depth_l1_cm"] for a in per_agent]),
        "segments": run.setup.segments if cfg.algorithm.name == "centralized" else None,
    }
    if gt_path is None:
        summary["mesh_metrics"] = "unavailable: no ground-truth mesh (set dataset.gt_mesh=PATH)"
    mapping.overview_figure(run.run_dir / "meshes", len(per_agent), run.run_dir / "meshes.png")
    return summary


def _results(run: Run, per_agent: list[dict[str, Any]]) -> dict[str, Any]:
    cfg, info, setup, algo = run.cfg, run.info, run.setup, run.algo
    return {
        "config": run.config,
        "algorithm": cfg.algorithm.name,
        "agents": info.world_size,
        "topology": {
            "name": _topology_name(cfg, algo),
            "edges": setup.schedule.edges_used(cfg.train.rounds),
            "dynamic": setup.schedule.robots is not None,
        },
        "per_agent": per_agent,
        "mean": {key: mean_of([a[key] for a in per_agent]) for key in ("psnr", "ssim", "lpips")},
        "consensus_distance": run.progress.consensus,
        "iterations": cfg.train.rounds * cfg.algorithm.primal_steps,
        "rounds": cfg.train.rounds,
        "model_bytes": algo.flat.nbytes,
        # start of the agent to the end of training (final eval excluded), over every attempt
        "wall_s": run.progress.train_s,
        "resumed_from": run.progress.resumed_from,
        "test_views": setup.test.names,
        "communication": communication_summary(
            setup.schedule,
            cfg.train.rounds,
            algo.message_bytes,
            [a["bytes_received"] for a in per_agent],
            setup.raw,
        ),  # fmt: skip
    }
