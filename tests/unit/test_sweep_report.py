"""``ddnerf report``: fabricated run folders in, Markdown tables and PNG plots out."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ddnerf.eval.sweep import SweepError, collect_runs, comparison_groups
from ddnerf.eval.sweep_plots import psnr_curve
from ddnerf.eval.sweep_tables import (
    comparison_sentences,
    comparison_table,
    traffic_table,
    tuning_table,
)

REPO = Path(__file__).resolve().parents[2]
MESSAGE = 15440  # bytes of one model to one neighbour
RAW_F32, RAW_FILES = 1_769_472, 420_000


def make_run(folder: Path, algorithm: str = "cadmm", psnr: float = 22.0, **kw) -> Path:
    """Writes a run folder like a finished run's; returns it.

    Agents' PSNRs are ``psnr`` + (-0.5, 0, +0.5) for 3 agents, so their mean is ``psnr``. Each
    communicating agent (ring: 2 neighbours) receives 2 × MESSAGE bytes per communication round.
    """
    agents, topology = kw.get("agents", 3), kw.get("topology", "ring")
    every, drop, rounds = kw.get("every", 1), kw.get("drop", 0.0), kw.get("rounds", 8)
    if algorithm == "centralized":
        agents, topology = 1, "none"
    silent = algorithm in ("centralized", "independent")
    topology = "none" if silent else topology
    per_round = 0.0 if silent else 2.0 * MESSAGE
    total = int(per_round * (rounds // every))
    offsets = [0.5 * (a - (agents - 1) / 2) for a in range(agents)]
    config = {
        "agents": agents,
        "seed": 0,
        "dataset": {"name": "blender", "root": kw.get("root", "data/nerf_synthetic/lego")},
        "model": {"name": "tiny"},
        "algorithm": {"name": algorithm, "lr": kw.get("lr", 0.005), "rho": 0.001},
        "topology": {"name": topology},
        "comm": {"every": every, "drop_prob": drop},
        "train": {"rounds": rounds, "eval_every": 2},
    }
    per_agent = [
        {"rank": a, "train_views": [f"r_{a}"], "psnr": psnr + offsets[a], "ssim": 0.8}
        | {"lpips": None, "bytes_sent": total, "bytes_received": total, "per_view_psnr": []}
        for a in range(agents)
    ]
    comm = {"every": every, "drop_prob": drop, "message_bytes": 0 if silent else MESSAGE}
    comm |= {"rounds_communicated": 0 if silent else rounds // every}
    comm |= {"per_round_received": [per_round] * agents, "total_received": [total] * agents}
    comm |= {"links_dropped": kw.get("links_dropped", 0), "disconnected_rounds": 0}
    comm |= {"raw_views": 36, "raw_float32_bytes": RAW_F32, "raw_files_bytes": RAW_FILES}
    comm |= {"raw_has_depth": True}
    results = {"config": config, "algorithm": algorithm, "agents": agents}
    results |= {"topology": {"name": topology, "edges": [], "dynamic": False}}
    results |= {"per_agent": per_agent, "mean": {"psnr": psnr, "ssim": 0.8, "lpips": None}}
    results |= {"consensus_distance": kw.get("consensus", 0.01), "iterations": rounds * 5}
    results |= {"rounds": rounds, "model_bytes": MESSAGE, "wall_s": kw.get("wall_s", 10.0)}
    results |= {"test_views": ["r_0"], "communication": comm}
    rows = []
    for k in range(1, rounds + 1):
        for a in range(agents):
            row = {"round": k, "agent": a, "loss": 0.01, "consensus_distance": 0.1 / k}
            row["bytes_received_total"] = per_round * (k // every)
            if k % 2 == 0:  # the final round is evaluated and reaches the final PSNR
                row["psnr"] = psnr - (rounds - k) + offsets[a]
            rows.append(row)
    folder.mkdir(parents=True)
    (folder / "results.json").write_text(json.dumps(results))
    (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return folder


@pytest.fixture
def sweep(tmp_path: Path) -> Path:
    """A 3-agent ring sweep: C-ADMM (every 1, 4, and with drops), DSGD at 3 lrs, DSGT, baselines."""
    root = tmp_path / "multirun" / "2026-12-12" / "19-30-00"
    make_run(root / "0_cadmm", "cadmm", 22.0)
    make_run(root / "1_cadmm_every4", "cadmm", 30.0, every=4)  # better but not full comm
    make_run(root / "2_cadmm_drop", "cadmm", 21.0, drop=0.1, links_dropped=5)
    make_run(root / "3_dsgd_lr0.001", "dsgd", 19.0, lr=0.001)
    make_run(root / "4_dsgd_lr0.01", "dsgd", 21.0, lr=0.01)
    make_run(root / "5_dsgd_lr0.1", "dsgd", 15.0, lr=0.1)
    make_run(root / "6_dsgt", "dsgt", 20.5, lr=0.005)
    make_run(root / "7_independent", "independent", 18.0)
    make_run(tmp_path / "multirun" / "central" / "nested" / "0", "centralized", 22.5)
    return tmp_path / "multirun"


def test_collect_finds_nested_runs_in_path_order(sweep: Path) -> None:
    (sweep / "no_results").mkdir()
    (sweep / "no_results" / "metrics.jsonl").write_text("")
    runs = collect_runs([sweep])
    names = [str(r.path.relative_to(sweep)) for r in runs]
    assert names == sorted(names) and len(names) == 9
    assert "central/nested/0" in names
    by_name = {r.path.name: r for r in runs}
    assert by_name["0"].setting == "1 agent (all views)"
    assert by_name["0_cadmm"].scene == "blender:lego"
    assert by_name["0_cadmm"].setting == "3 agents, ring"
    assert by_name["2_cadmm_drop"].label == "cadmm drop=0.1 lr=0.005"
    assert by_name["1_cadmm_every4"].label == "cadmm every=4 lr=0.005"
    assert by_name["4_dsgd_lr0.01"].label == "dsgd lr=0.01"
    assert len(by_name["0_cadmm"].rows) == 8 * 3
    assert len(collect_runs([sweep, sweep / "central"])) == 9  # a run found twice counts once


def test_best_lr_is_the_one_with_the_highest_final_psnr(sweep: Path) -> None:
    runs = collect_runs([sweep])
    dsgd = [r for r in comparison_groups(runs)["3 agents, ring"] if r.algorithm == "dsgd"]
    assert [r.lr for r in dsgd] == [0.01]
    table = tuning_table(runs)
    bold = [line for line in table if "**" in line and "dsg" in line]
    assert bold == [
        "| 3 agents, ring | dsgd | **0.01** | **21.00** |",
        "| 3 agents, ring | dsgt | **0.005** | **20.50** |",
    ]
    # every algorithm is tuned alike: the one C-ADMM run is its own best
    assert "| 3 agents, ring | cadmm | **0.005** | **22.00** |" in table
    assert "| 3 agents, ring | dsgd | 0.1 | 15.00 |" in table


def test_comparison_table_numbers_and_sentence(sweep: Path) -> None:
    groups = comparison_groups(collect_runs([sweep]))
    assert list(groups) == ["3 agents, ring", "1 agent (all views)"]
    names = [(r.algorithm, r.every, r.drop) for r in groups["3 agents, ring"]]
    # the every=4 and drop runs (30.0 and 21.0 dB) stay out; cadmm is the every=1 run
    assert names == [(a, 1, 0.0) for a in ("cadmm", "dsgd", "dsgt", "independent")]
    table = comparison_table(groups)
    # cadmm: agents 21.5 / 22 / 22.5; 8 rounds × 2 neighbours × 15440 B = 247040 B = 0.247 MB
    assert (
        table[2]
        == "| 3 agents, ring | cadmm (lr=0.005) | 22.00 | 21.50 | 22.50 | 0.800 | 1.00e-02 | 0.247 "
        "| 10.0 |"
    )
    assert table[3].startswith("| 3 agents, ring | dsgd (lr=0.01) | 21.00 | 20.50 | 21.50 |")
    assert table[5].startswith(
        "| 3 agents, ring | independent (lr=0.005) | 18.00 | 17.50 | 18.50 |"
    )
    assert table[5].endswith("| 0.000 | 10.0 |")
    assert table[6] == (
        "| 1 agent (all views) | centralized (lr=0.005) | 22.50 | 22.50 | 22.50 | 0.800 | 1.00e-02 "
        "| 0.000 | 10.0 |"
    )
    assert len(table) == 2 + 5
    assert comparison_sentences(groups) == [
        "3 agents, ring: cadmm (lr=0.005) has the highest mean PSNR, 22.00 dB, 1.00 dB above "
        "dsgd (lr=0.01) at 21.00 dB; it is 0.50 dB below centralized at 22.50 dB."
    ]


def test_traffic_table_uses_the_every_runs_and_marks_a_missing_one(sweep: Path) -> None:
    runs = [r for r in collect_runs([sweep]) if r.algorithm == "cadmm"]
    table = traffic_table(runs)
    assert table[2] == (
        "| Centralised: all raw training data as float32 tensors (36 views, with depth) "
        "| 1.769 | 1.0× |"
    )
    # 420000 B; 1769472 / 420000 = 4.21
    assert table[3] == "| Centralised: the same data as the image files on disk | 0.420 | 4.2× |"
    # 2 × 15440 = 30880 B per round; 1769472 / 30880 = 57.30
    assert table[4] == (
        "| Per communication round, per agent (C-ADMM, 3 agents, ring) | 0.031 | 57.3× |"
    )
    # every=1: 8 rounds → 247040 B (7.16×); every=4: 2 rounds → 61760 B (28.65×)
    assert table[5] == "| Total per agent at 100% frequency (every=1) | 0.247 | 7.2× |"
    assert table[6] == "| Total per agent at 50% frequency (every=2) | not run | — |"
    assert table[7] == "| Total per agent at 25% frequency (every=4) | 0.062 | 28.7× |"
    assert len(table) == 8


def test_psnr_curve_means_over_agents_at_evaluated_rounds() -> None:
    rows = [
        {"round": 1, "agent": 0, "bytes_received_total": 1e6},
        {"round": 1, "agent": 1, "bytes_received_total": 1e6},
        {"round": 2, "agent": 0, "psnr": 20.0, "bytes_received_total": 2e6},
        {"round": 2, "agent": 1, "psnr": 22.0, "bytes_received_total": 4e6},
        {"round": 4, "agent": 0, "psnr": None, "bytes_received_total": 5e6},
        {"round": 4, "agent": 1, "psnr": 23.0, "bytes_received_total": 7e6},
    ]
    assert psnr_curve(rows) == [(2, 21.0, 3.0), (4, None, 6.0)]


def test_an_unreadable_run_is_never_skipped(tmp_path: Path) -> None:
    make_run(tmp_path / "a", "cadmm")
    (make_run(tmp_path / "b", "dsgd") / "results.json").write_text("[]")
    with pytest.raises(SweepError, match=r"b/results.json: expected a JSON object"):
        collect_runs([tmp_path])
