"""Adding a reader is one module, one registry entry and one preset: docs/data.md's worked
example ("Adding a reader"), run as the doc gives it, through ``load_dataset`` and the config
schema check of a composed command line."""

from __future__ import annotations

import importlib
import re
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from hydra.core.config_store import ConfigStore

from ddnerf.config import one_line, register, to_config
from ddnerf.data import DATASETS, DatasetKind, load_dataset
from ddnerf.data.config import DatasetConfig
from ddnerf.train import CONF_DIR

DOC = Path(__file__).resolve().parents[2] / "docs" / "data.md"


def doc_blocks() -> dict[str, str]:
    """The fenced blocks of the doc's "Adding a reader" section, by language."""
    section = DOC.read_text().split("## Adding a reader", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```(\w+)\n(.*?)```", section, flags=re.S)
    assert [lang for lang, _ in blocks] == ["python", "python", "yaml"]
    return {"module": blocks[0][1], "entry": blocks[1][1], "preset": blocks[2][1]}


@pytest.fixture
def flat(tmp_path, monkeypatch):
    """The doc's reader registered as the doc says; yields a conf/ tree with its preset."""
    blocks = doc_blocks()
    package = tmp_path / "flat_pkg"
    package.mkdir()
    (package / "flat.py").write_text(blocks["module"])
    monkeypatch.syspath_prepend(str(package))
    module = importlib.import_module("flat")
    entry = blocks["entry"].strip().rstrip(",")
    name, kind = entry.split(": ", 1)
    kind = eval(kind, {"DatasetKind": DatasetKind, "flat": module})
    monkeypatch.setitem(DATASETS, eval(name), kind)
    conf = tmp_path / "conf"
    shutil.copytree(CONF_DIR, conf)
    (conf / "dataset" / "flat.yaml").write_text(blocks["preset"])
    register()
    yield conf
    sys.modules.pop("flat", None)
    ConfigStore.instance().repo["dataset"].pop("schema_flat.yaml", None)


def composed(conf: Path, *overrides: str):
    with initialize_config_dir(str(conf), version_base="1.3"):
        return to_config(compose("config", overrides=list(overrides)))


def refusal(conf: Path, *overrides: str) -> str:
    with pytest.raises(Exception) as info:
        composed(conf, *overrides)
    return one_line(info.value)


def test_the_docs_reader_loads_through_load_dataset(flat, tmp_path):
    cfg = composed(flat, "dataset=flat", "dataset.views=6", "dataset.grey=0.25")
    assert type(cfg.dataset).__name__ == "FlatConfig" and isinstance(cfg.dataset, DatasetConfig)
    train, test = load_dataset(cfg.dataset, tmp_path / "cache")
    # 6 cameras: the odd ones train, the even ones test (the preset keeps every test view)
    assert train.names == ["flat_1", "flat_3", "flat_5"]
    assert test.names == ["flat_0", "flat_2", "flat_4"] and np.all(train.images == np.float32(0.25))
    assert (train.near, train.far) == (2.0, 6.0)  # NearFar's defaults


def test_load_dataset_applies_num_views_and_test_views(flat, tmp_path):
    cfg = to_config({"dataset": {"name": "flat", "views": 20, "num_views": 4, "test_views": 5}})
    train, test = load_dataset(cfg.dataset, tmp_path)
    assert len(train) == 4 and test.names == ["flat_0", "flat_4", "flat_8", "flat_12", "flat_16"]


def test_the_schema_check_refuses_in_one_line_and_runs_the_shared_checks(flat):
    assert refusal(flat, "dataset=flat", "dataset.grey=2") == "dataset.grey=2.0 must be in [0, 1]"
    assert refusal(flat, "dataset=flat", "dataset.views=1") == (
        "dataset.views=1 must be an integer >= 2"
    )
    assert refusal(flat, "dataset=flat", "dataset.near=5", "dataset.far=1") == (
        "dataset.near=5.0, dataset.far=1.0: need 0 < near < far < inf"
    )
    assert refusal(flat, "dataset=flat", "dataset.partition=rows").startswith(
        "dataset.partition='rows' is not valid"
    )
    assert refusal(flat, "dataset=flat", "+dataset.root2=x").startswith(
        "dataset.root2: not a setting of flat (its settings: "
    )


def test_a_reader_cannot_override_post_init_and_skip_the_shared_checks():
    with pytest.raises(TypeError, match="put its checks in a method 'check'"):

        class Careless(DatasetConfig):
            def __post_init__(self) -> None:
                pass


def test_generated_scenes_keep_their_cache_folder_names(tmp_path):
    """The folder names hash every generator setting; these are the names the settings had
    before the schemas became the generators' settings, so a cache stays valid."""
    from ddnerf.data import (
        ApartmentConfig,
        ProceduralConfig,
        RoomConfig,
        apartment_root,
        procedural_root,
        room_root,
    )

    procedural = ProceduralConfig(resolution=16, train_views=6, test_views=2)
    assert procedural_root(procedural, tmp_path).name == "procedural_s0_abe8db9e80"
    assert room_root(RoomConfig(resolution=16, frames=4), tmp_path).name == "room_s0_fe112bdbda"
    apartment = ApartmentConfig(scene_seed=1, resolution=16, frames=3)
    assert apartment_root(apartment, tmp_path).name == "apartment_s1_40eff102d4"
    assert apartment_root(ApartmentConfig(root="here"), tmp_path) == Path("here")
