"""The baselines sweep: twelve settings without a step size, run at each point of the grid by a
multirun override, plus the fixed-step-size experiments (links, moving robots): 55 jobs per
scene, the jobs the 48 per-step-size files and one glob used to give."""

from __future__ import annotations

import sys
from collections import Counter
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from ddnerf.config import register

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "benchmarks"))
import baselines  # noqa: E402

SETTINGS = [
    "baselines-centralized",
    "baselines-independent3",
    "baselines-independent4",
    *(
        f"baselines-{g}-{a}"
        for g in ("ring3", "ring4", "complete4")
        for a in ("cadmm", "dsgd", "dsgt")
    ),
]
GRID = [("5e-3", "5e-4"), ("1e-2", "1e-3"), ("2e-2", "2e-3"), ("4e-2", "4e-3")]
FIXED = [
    *(f"baselines-ring3-cadmm-{c}" for c in ("drop25", "drop50", "every2", "every4")),
    *(f"proximity3-{algo}" for algo in ("cadmm", "dsgd", "dsgt")),
]


def jobs(scene: str) -> Counter:
    """(experiment, overrides) -> how many jobs of the scene's multiruns run it."""
    return Counter(
        (name, run.overrides)
        for run in baselines.multiruns(scene)
        for name in baselines.experiments(run.experiments)
    )


def experiment(name: str) -> dict:
    return OmegaConf.to_container(OmegaConf.load(REPO / "conf" / "experiment" / f"{name}.yaml"))


def test_each_scene_runs_every_setting_at_every_step_size_and_the_fixed_ones_once() -> None:
    steps = [(f"algorithm.lr={lr}", f"algorithm.lr_final={f}") for lr, f in GRID]
    grid = {(name, step) for name in SETTINGS for step in steps}
    for scene in ("lego", "procedural"):
        found = jobs(scene)
        assert set(found) == grid | {(name, ()) for name in FIXED}
        assert set(found.values()) == {1} and sum(found.values()) == 55


def test_only_the_grid_sets_the_step_size_of_the_settings() -> None:
    for name in SETTINGS:
        assert "algorithm" not in experiment(name), name
    for name in FIXED:  # at the grid's middle point
        assert experiment(name)["algorithm"] == {"lr": 0.01, "lr_final": 0.001}, name


def test_every_grid_point_decays_tenfold_and_the_folders_differ() -> None:
    assert [(float(lr), float(f)) for lr, f in baselines.LR_GRID] == [
        (float(lr), float(f)) for lr, f in GRID
    ]
    for lr, final in baselines.LR_GRID:
        assert float(final) == pytest.approx(float(lr) / 10)
    folders = [run.folder for run in baselines.multiruns("lego")]
    assert len(set(folders)) == len(folders) == len(GRID) + 2


def test_a_grid_job_composes_with_the_grid_step_size() -> None:
    register()
    run = baselines.multiruns("procedural")[2]  # 2e-2
    shared = baselines.job_overrides("procedural", REPO, run)
    with initialize_config_dir(str(REPO / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=[*shared, "+experiment=baselines-ring4-dsgd"])
    assert (cfg.algorithm.name, cfg.topology.name, cfg.agents) == ("dsgd", "ring", 4)
    assert (cfg.algorithm.lr, cfg.algorithm.lr_final) == (0.02, 0.002)
    assert (cfg.model.name, cfg.train.rounds) == ("tiny", 150)


def test_a_finished_job_is_found_by_the_folder_hydra_names_it(tmp_path) -> None:
    register()
    run = baselines.multiruns("procedural")[0]
    shared = baselines.job_overrides("procedural", REPO, run)
    job = [*shared, "+experiment=baselines-ring3-cadmm", *baselines.quiet_jobs(shared, tmp_path)]
    with initialize_config_dir(str(REPO / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=job, return_hydra_config=True)
    folder = tmp_path / f"3_{cfg.hydra.job.override_dirname}"
    assert folder.name == "3_+experiment=baselines-ring3-cadmm"
    assert not baselines.finished(tmp_path, "baselines-ring3-cadmm")  # not finished yet
    folder.mkdir()
    (folder / "results.json").write_text("{}")
    assert baselines.finished(tmp_path, "baselines-ring3-cadmm")
    assert not baselines.finished(tmp_path, "baselines-ring3-cadmm-drop25")
    assert not baselines.finished(tmp_path, "ring3-cadmm")


def test_two_reports_match_below_the_header_whatever_the_run_folders(tmp_path, capsys) -> None:
    import baselines_check

    def report(header: str, psnr: str, folder: str) -> Path:
        path = tmp_path / f"{header}-{psnr}-{folder}.md"
        body = ["2 runs, 1 scene(s).", "", f"| cadmm | {psnr} |", "", "## Runs", ""]
        runs = [f"- `{folder}/a`: procedural, 3 agents, ring, cadmm lr=0.01"]
        runs.append(f"- `{folder}/b`: procedural, 3 agents, ring, dsgd lr=0.01")
        path.write_text("\n".join([f"# {header}", "", *body, *runs]) + "\n")
        return path

    baselines_check.compare_reports(report("old", "19.87", "x"), report("new", "19.87", "lr-1e-2"))
    assert "the reports match below their headers (4 lines, 2 runs)" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="line 3 below the header differs"):
        baselines_check.compare_reports(report("old", "19.87", "x"), report("old", "19.88", "x"))
