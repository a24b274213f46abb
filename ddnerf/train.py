"""ddnerf's entry point: compose the config, start the agents, let each train and report.

    torchrun --nproc_per_node 3 -m ddnerf.train            # one process per agent, torchrun
    python -m ddnerf.train agents=3                        # the same; ddnerf starts the processes
    python -m ddnerf.train -m agents=1,3 algorithm=cadmm,independent   # a Hydra sweep

Every rank must write into the same run folder. Under torchrun each rank is its own Hydra app,
so rank 0 picks the folder before Hydra starts and hands it to the others; without torchrun
Hydra resolves it once in the launching process.
"""

from __future__ import annotations

import io
import logging
import os
import sys
from datetime import datetime
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from ddnerf.algorithms import Role, role_of
from ddnerf.comm import dist
from ddnerf.comm.rendezvous import agree_under_torchrun
from ddnerf.config import DEFAULT_AGENTS, one_line, register, to_config

log = logging.getLogger("ddnerf")
CONF_DIR = str(Path(__file__).resolve().parent.parent / "conf")


def _env_rank() -> int:
    """This process's rank as torchrun announced it (0 without torchrun)."""
    return int(os.environ.get("RANK", "0"))


def fail(message: str, is_main: bool = True) -> None:
    """One clear line on stderr (from rank 0 only) and a non-zero exit."""
    if is_main:
        print(f"ddnerf: error: {message}", file=sys.stderr, flush=True)
    raise SystemExit(2)


def team_size(algorithm: str, torchrun: bool, world_size: str | None) -> int:
    """The team size when ``agents`` is not given: torchrun's WORLD_SIZE under torchrun (a
    server's one process, ``Role.SERVER``, trains for the default team, whose trajectories it
    holds), else ``DEFAULT_AGENTS``."""
    if torchrun and role_of(algorithm) is not Role.SERVER and world_size:
        return int(world_size)
    return DEFAULT_AGENTS


@hydra.main(config_path=CONF_DIR, config_name="config", version_base="1.3")
def _hydra_main(raw: DictConfig) -> None:
    sys.stderr = sys.__stderr__  # ranks > 0 kept quiet while Hydra composed the config
    torchrun = dist.launched_by_torchrun()
    is_main = not torchrun or _env_rank() == 0
    if raw.agents is None:
        raw.agents = team_size(raw.algorithm.name, torchrun, os.environ.get("WORLD_SIZE"))
    try:
        cfg = to_config(raw)
    except ValueError as e:
        fail(str(e), is_main)
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    _refuse_finished(run_dir, is_main)  # also a run folder chosen in the config files
    if torchrun:
        info = dist.init_from_env(timeout_s=cfg.train.timeout_s)
        if info.world_size != cfg.num_agents:
            what = f"agents={cfg.agents}"
            if cfg.role is Role.SERVER:
                what = f"algorithm={cfg.algorithm.name} runs 1 agent"
            fail(
                f"{what} but torchrun started {info.world_size} processes (WORLD_SIZE); "
                f"make them agree, e.g. --nproc_per_node {cfg.num_agents}",
                info.is_main,
            )
        from ddnerf.agent import run_agent

        code = run_agent(cfg, info, run_dir)
        dist.destroy()
    else:
        from ddnerf.launch import run_local

        cfg_dict = OmegaConf.to_container(raw, resolve=True)
        code = run_local(cfg_dict, run_dir, cfg.num_agents, cfg.train.timeout_s)
    if code:
        raise SystemExit(code)


GROUPS = ("dataset", "model", "algorithm", "topology", "comm", "experiment")


def _check_group_choices(argv: list[str]) -> None:
    """``algorithm=nonsense`` gets one line listing the valid names (before Hydra's own report)."""
    for arg in argv:
        group, sep, value = arg.partition("=")
        group = group.lstrip("+")
        if not sep or group not in GROUPS or "(" in value:  # glob(...): Hydra resolves it
            continue
        valid = sorted(p.stem for p in (Path(CONF_DIR) / group).glob("*.yaml"))
        for choice in value.split(","):  # a multirun sweep lists several
            if choice not in valid:
                fail(f"{group}={choice} is unknown; valid: {', '.join(valid)}", _env_rank() == 0)


def _check_overrides(argv: list[str]) -> None:
    """Composes the config of every job the command line asks for (each job of a multirun)
    before Hydra starts any, so that a key that is not a setting of its kind, or a value of the
    wrong type, gets one line and exit code 2 instead of Hydra's report."""
    from hydra import compose, initialize_config_dir
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser

    multirun = any(a in ("-m", "--multirun") for a in argv)
    overrides = [a for a in argv if not a.startswith("-") and not _hydra_setting(a)]
    with initialize_config_dir(CONF_DIR, version_base="1.3"):
        jobs = [overrides]
        if multirun:
            parser = OverridesParser.create(config_loader=GlobalHydra.instance().config_loader())
            try:
                jobs = BasicSweeper.split_arguments(parser.parse_overrides(overrides), None)[0]
            except Exception as e:  # a malformed override: Hydra's own message, in one line
                fail(one_line(e), _env_rank() == 0)
        for job in jobs:
            try:
                to_config(compose("config", overrides=job))
            except Exception as e:
                fail(one_line(e), _env_rank() == 0)


def _hydra_setting(arg: str) -> bool:
    """Whether a command-line override sets Hydra itself (``hydra.run.dir=``, ...)."""
    return arg.lstrip("+~").startswith(("hydra.", "hydra/"))


def _refuse_finished(run_dir: Path, is_main: bool) -> None:
    """A run folder that holds a finished run (results.json) is never written into again."""
    if (run_dir / "results.json").exists():
        fail(f"{run_dir} already holds a finished run (results.json); pick another "
             "hydra.run.dir", is_main)


def _check_run_dir_is_free(argv: list[str]) -> None:
    """Refuse a given run folder that holds a finished run, before Hydra writes into it."""
    for arg in argv:
        if arg.startswith("hydra.run.dir="):
            _refuse_finished(Path(arg.partition("=")[2]), _env_rank() == 0)


def _agree_on_run_dir() -> None:
    """Under torchrun, make every rank use rank 0's run folder (unless one was given)."""
    if not dist.launched_by_torchrun():
        return
    if any(a in ("-m", "--multirun") for a in sys.argv):
        fail(
            "Hydra multirun is not available under torchrun; use python -m ddnerf.train -m ...",
            _env_rank() == 0,
        )
    if not any(a.startswith("hydra.run.dir=") for a in sys.argv):
        stamp = datetime.now().strftime("%Y-%m-%d/%H-%M-%S")
        run_dir = agree_under_torchrun("ddnerf/run_dir", f"outputs/{stamp}")
        sys.argv.append(f"hydra.run.dir={run_dir}")
    if _env_rank() != 0:
        # one copy of Hydra's own files and log in the shared folder, written by rank 0
        sys.argv += ["hydra.output_subdir=null", "hydra/job_logging=none"]
        sys.stderr = io.StringIO()  # a bad override is reported once, by rank 0


def main() -> None:
    register()
    _check_group_choices(sys.argv[1:])
    _check_overrides(sys.argv[1:])
    _check_run_dir_is_free(sys.argv[1:])
    _agree_on_run_dir()
    _hydra_main()


if __name__ == "__main__":
    main()
