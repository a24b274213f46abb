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

import contextlib
import logging
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from ddnerf import checkpoint, record
from ddnerf.algorithms import ALGORITHMS, Algorithm
from ddnerf.algorithms.base import NonFiniteLoss
from ddnerf.comm import GlooExchange, PeerError, dist
from ddnerf.comm.checkin import announce_stop, checkin
from ddnerf.comm.schedule import build_schedule
from ddnerf.config import Config, Resolved
from ddnerf.data import load_dataset, prepare_scene
from ddnerf.eval.metrics import consensus_distance
from ddnerf.eval.report import MetricsLog
from ddnerf.eval.traffic import raw_data_cost
from ddnerf.eval.trajectory import given_pose_errors
from ddnerf.faults import Faults
from ddnerf.models import build_model, density_layers
from ddnerf.models.hashgrid_kernel import flush_denormal_in_pool
from ddnerf.outputs import write_outputs
from ddnerf.state import TIMES, AgentRun, Setup
from ddnerf.tasks import TASKS, Partition

log = logging.getLogger("ddnerf")


def run_agent(cfg: Config, info: dist.DistInfo, run_dir: Path) -> int:
    """Runs this rank's agent to the end. Returns the process exit code (0 on success).

    Note:
        Blocks on every rank: setup, logging and evaluation end in collectives.
    """
    t_start = time.perf_counter()
    dist.set_threads(cfg.train.threads or dist.cpu_share(info.local_world_size))
    on_device = TASKS[cfg.task].on_device
    info = dist.use_device(info, cfg.train.device if on_device else "cpu")
    if info.is_main and not on_device and cfg.train.device == "cuda":
        log.warning("model=%s trains on the CPU: train.device=cuda is ignored", cfg.model.name)
    try:
        return _run(cfg, info, run_dir, t_start)
    except PeerError as e:  # a neighbour stalled or left, or the group broke
        announce_stop(str(e))
        _error(f"{e}; stopping")
        return 3


def _run(cfg: Config, info: dist.DistInfo, run_dir: Path, t_start: float) -> int:
    setup = _agreed_setup(cfg, info, run_dir)
    if setup is None:
        return 2
    torch.manual_seed(cfg.seed)  # the same Θ⁰ on every agent (drawn on the CPU, then moved)
    model = build_model(cfg.model, setup.task.bounds, setup.task.contract).to(info.device)
    run = _build(cfg, info, run_dir, setup, model, t_start)
    start = _agreed_resume(run)
    if start is None:
        return 2
    run.faults.arm(resumed=start > 0)
    recorder = setup.task.recorder
    recorder.open(run_dir, info.rank, info.world_size, start)
    if info.is_main:
        algo = run.algo
        log.info(
            "%s: %d agent(s), %s %s, %d parameters (%.2f MB per message)",
            cfg.algorithm.name, info.world_size, _topology_name(cfg, algo),
            "moving robots" if setup.schedule.robots else list(setup.schedule.potential.edges),
            algo.flat.numel, algo.message_bytes / 1e6,
        )
    try:
        with subnormals_flushed():
            _train(run, start)
        _finish(run)
    except NonFiniteLoss as e:
        _stop_non_finite(run, e)
        return 4
    finally:
        recorder.close()
    # nobody leaves while rank 0 still writes: a peer closing its sockets early can abort
    # the others' gloo transport
    dist.guarded("the end of the run", dist.barrier)
    if info.is_main:
        recorder.merge()  # every rank has closed its part
    return 0


@contextlib.contextmanager
def subnormals_flushed() -> Iterator[None]:
    """Within: subnormal floats count as zero on every thread that runs the training's ops.

    A trained field's step makes many (small gradients squared in Adam's second moments and
    sigmoids far from the surface can underflow into that range), and each takes a slow path
    through the CPU: a 1-thread RGB-D mapping step took 2.5-3.1 times as long with them
    (``benchmarks/step_time.py``). Nothing a field or its optimiser resolves lies
    below 1.2e-38. torch's flag covers the calling thread; a multi-threaded agent's other
    threads get it from the fused kernel's library where it is loaded (the hash-grid fields).
    Only the training loop: scipy's k-d tree, which the mesh metrics use, crashed with the flag
    on.
    """
    torch.set_flush_denormal(True)
    flush_denormal_in_pool(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)
        flush_denormal_in_pool(False)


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
    partition = Partition.of_run(cfg, train, info.rank)
    parts = [partition.views_of(rank) for rank in range(n)]
    names = [[train.names[i] for i in idx] for idx in parts]
    talks = ALGORITHMS[cfg.algorithm.name].communicates
    trajectories = [train.centers[idx] for idx in parts]  # capture order: each robot's path
    schedule = build_schedule(cfg.topology, cfg.comm, n, cfg.seed, trajectories, talks)
    task = TASKS[cfg.task](cfg, info.rank, info.device)
    task.recorder = record.build_recorder(cfg.train)  # a missing extra: exit 2
    mine = task.prepare(train, partition, data_dir)
    resolved = Resolved.of(cfg, task.rounds)
    return Setup(mine, test, schedule, names, raw_data_cost(train), task, resolved)


def _topology_name(cfg: Config, algo: Algorithm) -> str:
    return cfg.topology.name if algo.communicates else "none"


def _build(
    cfg: Config, info: dist.DistInfo, run_dir: Path, setup: Setup, model, t_start: float
) -> AgentRun:
    gen = torch.Generator(info.device).manual_seed(cfg.seed * 7919 + info.rank + 1)
    faults = Faults(cfg.fault, info.rank)
    loss_fn = setup.task.loss_fn(model, setup.train, gen, faults)
    exchange = GlooExchange(setup.schedule.potential, info.rank, timeout_s=cfg.comm.timeout_s)
    exchange.configure(cfg.comm)
    exchange.outgoing = faults.outgoing
    cls, resolved = ALGORITHMS[cfg.algorithm.name], setup.resolved
    options = {} if resolved.rho is None else {"rho": resolved.rho}
    algo = cls(cfg.algorithm, model, loss_fn, exchange, resolved.rounds, setup.schedule, **options)
    algo.watch(density_layers(model))
    algo.local = setup.task.local_variables  # the agent's own poses: stepped with Θ, never sent
    return AgentRun(cfg, info, run_dir, setup, algo, gen, faults, t_start)


def _agreed_resume(run: AgentRun) -> int | None:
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


def _save_checkpoint(run: AgentRun, state: dict[str, Any]) -> None:
    """Writes this agent's file of ``state``'s round; once every agent has, drops older rounds."""
    k = state["round"]
    checkpoint.save(checkpoint.agent_path(run.run_dir, k, run.info.rank), state)
    checkin(run.cfg.comm.timeout_s, f"round {k}'s checkpoint")
    checkpoint.prune(run.run_dir, run.info.rank, keep_from=k)


def _stop_non_finite(run: AgentRun, err: NonFiniteLoss) -> None:
    """Saves the state at the start of the failed round, marks the run stopped, says so."""
    k, rank = run.faults.round, run.info.rank
    path = checkpoint.agent_path(run.run_dir, k, rank)
    checkpoint.save(path, run.last_good)
    reason = f"agent {rank}: {err} in round {k}"
    announce_stop(reason)
    checkpoint.write_stopped(
        run.run_dir, {"agent": rank, "round": k, "reason": reason, "checkpoint": str(path)}
    )
    _error(
        f"{reason}; stopped. Its last good state (the start of round {k}) is {path}; "
        f"{checkpoint.STOPPED} keeps a restart from resuming this run"
    )


def _train(run: AgentRun, start: int) -> None:
    """The round loop, from round ``start`` to the end; checkpoints along the way."""
    cfg, info, algo, setup = run.cfg, run.info, run.algo, run.setup
    rounds, every = setup.resolved.rounds, cfg.train.checkpoint_every
    path = run.run_dir / "metrics.jsonl"
    metrics = MetricsLog(path, keep_through=start if start else None) if info.is_main else None
    bar = tqdm(
        total=rounds, initial=start, desc="rounds", unit="round", dynamic_ncols=True,
        disable=not (info.is_main and cfg.train.progress), file=sys.stderr,
    )
    window = run.progress.window
    for k in range(start, rounds):
        run.last_good = run.snapshot(k)  # what a non-finite loss in round k falls back to
        if every and k > start and k % every == 0:
            _save_checkpoint(run, run.last_good)
        run.faults.at_round_start(k)
        setup.task.start_round(k)
        change = setup.schedule.connectivity_change(k) if algo.communicates else None
        if info.is_main and change is not None:
            (log.warning if change[0] else log.info)(change[1])
        last = k == rounds - 1
        logged = (k + 1) % cfg.train.log_every == 0 or last
        stats = algo.round(k, grad_norms=logged)
        if algo.communicates:
            _record_links(run, k)
        for key in window:
            window[key] += getattr(stats, key)
        for key in TIMES:
            run.progress.totals[key] += getattr(stats, key)
        bar.update(1)
        if not logged:
            continue
        checkin(cfg.comm.timeout_s, f"round {k + 1}'s metrics")
        row: dict[str, Any] = {"round": k + 1, "agent": info.rank, "loss": stats.loss}
        row["objective"] = stats.objective
        run.progress.consensus = dist.guarded(f"round {k + 1}'s metrics", _consensus, algo)
        row["consensus_distance"] = run.progress.consensus
        row.update(window, bytes_sent_total=algo.exchange.ledger.sent)
        row["bytes_received_total"] = algo.exchange.ledger.received
        row["messages_rejected"] = len(algo.exchange.ledger.rejected)
        row["messages_refused"] = len(algo.links_refused)
        row.update(setup.task.round_row(k, algo.model))
        row["edges_up"] = len(setup.schedule.graph(k).edges)
        row["connected"] = len(setup.schedule.components(k)) == 1
        if stats.grad_norms is not None:  # per density layer, mean over the round's steps
            row["grad_data"] = stats.grad_norms["data"]
            row["grad_objective"] = stats.grad_norms["objective"]
        if cfg.train.eval_every and ((k + 1) % cfg.train.eval_every == 0 or last):
            t_eval = time.perf_counter()
            row.update(setup.task.quick_eval(algo.model, setup.test))
            run.progress.eval_s += time.perf_counter() - t_eval
        row["train_s"] = run.elapsed() - run.progress.eval_s
        window.update(dict.fromkeys(window, 0))
        setup.task.recorder.scalars(k, info.rank, record.row_scalars(row))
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


def _record_links(run: AgentRun, k: int) -> None:
    """Round k's links, up and down, and the bytes this agent sent on each."""
    schedule, rank = run.setup.schedule, run.info.rank
    up, down = record.round_links(schedule, k)
    sent = record.sent_per_link(run.algo.exchange.ledger, schedule, k, rank)
    run.setup.task.recorder.graph(k, up, down, sent, record.robot_positions(schedule, k))


def _consensus(algo: Algorithm) -> float:
    """Mean over agents of ||Θ_i − Θ̄|| / ||Θ̄|| (two bookkeeping all-reduces)."""
    theta = algo.flat.data.detach()
    mine = consensus_distance(theta, dist.all_mean(theta.clone()))
    return float(dist.all_mean(torch.tensor([mine], dtype=torch.float64)))


def _finish(run: AgentRun) -> None:
    """Evaluates every agent on the same test views; rank 0 writes results.json and the table."""
    info, algo, setup = run.info, run.algo, run.setup
    scores = setup.task.evaluate(algo.model, setup.test, run.run_dir)
    per_view = scores.pop("per_view_psnr")
    mine = {
        "rank": info.rank,
        "train_views": setup.partition[info.rank],
        **given_pose_errors(setup.train.poses, setup.train.true_poses),
        **scores,
        "bytes_sent": algo.exchange.ledger.sent,
        "bytes_received": algo.exchange.ledger.received,
        "messages_rejected": len(algo.exchange.ledger.rejected),
        "rejections": [list(r) for r in algo.exchange.ledger.rejected],
        "messages_refused": len(algo.links_refused),
        "refusals": [list(r) for r in algo.links_refused],
        "screen": dict(algo.screen),
        **run.progress.totals,  # compute / communication / waiting seconds of training
        "per_view_psnr": per_view,
    }
    per_agent = dist.guarded("the final evaluation", dist.gather_objects, mine)
    if info.is_main:
        write_outputs(run, per_agent)
