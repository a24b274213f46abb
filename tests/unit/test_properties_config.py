"""Property tests of config validation: ``to_config`` on drawn overrides of the defaults.

Property: a value out of its field's range, an unknown name for a registry choice, a value of
the wrong type or an unknown key raises ValueError with a one-line message that contains the
field's dotted name (the key, for an unknown key); values in range are accepted as given.
The ranges are those of the schemas' ``__post_init__`` (``ddnerf/config.py``, ``data/config.py``,
``models/config.py``, ``algorithms/config.py``, ``comm/topology.py``, ``comm/schedule.py``).
"""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ddnerf.algorithms import ALGORITHMS, OPTIMIZERS
from ddnerf.comm.topology import DYNAMIC_TOPOLOGIES, MIXING_WEIGHTS, TOPOLOGIES
from ddnerf.config import Config, to_config
from ddnerf.data import DATASETS
from ddnerf.data.partition import PARTITIONS


def fast(examples: int) -> settings:
    """Reproducible in CI (examples drawn from a hash of the test), no example database."""
    return settings(
        max_examples=examples,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.too_slow],
    )


# Smallest valid value of each integer field, with the other fields at their defaults
# (model.n_coarse: 3 since n_fine > 0; model.n_fine: 1 since fine=True).
INT_MINIMUM = {
    "agents": 1,
    "train.rounds": 1,
    "train.batch_rays": 1,
    "train.log_every": 1,
    "train.eval_every": 0,
    "train.threads": 1,
    "train.checkpoint_every": 0,
    "dataset.downscale": 1,
    "dataset.resolution": 8,
    "dataset.train_views": 1,
    "dataset.hold_every": 2,
    "dataset.num_views": 3,  # at least one view per agent (3 by default)
    "dataset.test_views": 1,
    "model.depth": 1,
    "model.width": 1,
    "model.pos_freqs": 0,
    "model.dir_freqs": 0,
    "model.n_coarse": 3,
    "model.n_fine": 1,
    "model.chunk": 1,
    "algorithm.primal_steps": 1,
    "topology.period": 1,
    "topology.rows": 1,
    "comm.every": 1,
}
# Valid interval (low, high, low included, high included) of each float field, defaults
# elsewhere (dataset.near < far = 6, dataset.far > near = 2).
INF = math.inf
FLOAT_RANGE = {
    "train.timeout_s": (0.0, INF, False, False),
    "dataset.near": (0.0, 6.0, False, False),
    "dataset.far": (2.0, INF, False, False),
    "model.raw_noise_std": (0.0, INF, True, False),
    "algorithm.rho": (0.0, INF, False, False),
    "algorithm.rho_growth": (0.0, INF, False, False),
    "algorithm.lr": (0.0, INF, False, False),
    "algorithm.lr_final": (0.0, INF, False, False),
    "topology.p": (0.0, 1.0, False, True),
    "topology.radius": (0.0, INF, False, True),  # inf: everyone within range, a complete graph
    "comm.drop_prob": (0.0, 1.0, True, False),
    "comm.timeout_s": (0.0, INF, False, False),
}
CHOICES = {
    "dataset.name": set(DATASETS),
    "dataset.partition": set(PARTITIONS),
    "algorithm.name": set(ALGORITHMS),
    "algorithm.optimizer": set(OPTIMIZERS),
    "algorithm.mixing": set(MIXING_WEIGHTS),
    "topology.name": set(TOPOLOGIES) | set(DYNAMIC_TOPOLOGIES),
}
IDENTIFIERS = st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,11}", fullmatch=True)
KIND = {
    "dataset.hold_every": {"name": "room"},  # not a setting of the default procedural scene
    "algorithm.mixing": {"name": "dsgd"},  # not a setting of the default C-ADMM
    "topology.period": {"name": "proximity"},  # each graph family has its own settings
    "topology.rows": {"name": "grid"},
    "topology.p": {"name": "erdos_renyi"},
    "topology.radius": {"name": "disk"},
}
"""Fields of a kind other than the default one: the kind their tests choose beside them."""


def nested(dotted: str, value: object) -> dict:
    """``{"a": {"b": value}}`` for ``"a.b"``: the overrides ``to_config`` takes (with the kind
    the field belongs to, for ``KIND``'s fields)."""
    out: object = value
    for key in reversed(dotted.split(".")):
        out = {key: out}
    if dotted in KIND:
        group = dotted.split(".")[0]
        out[group].update(KIND[dotted])
    return out


def field_of(cfg: Config, dotted: str) -> object:
    out: object = cfg
    for key in dotted.split("."):
        out = getattr(out, key)
    return out


def assert_rejected(overrides: dict, *names: str) -> None:
    """``to_config(overrides)`` raises ValueError: one line that contains every one of ``names``."""
    with pytest.raises(ValueError) as info:
        to_config(overrides)
    message = str(info.value)
    assert message.splitlines() == [message], f"not one line: {message!r}"
    for name in names:
        assert name in message, f"{message!r} does not name {name}"


def in_range(x: float, low: float, high: float, low_in: bool, high_in: bool) -> bool:
    above = x >= low if low_in else x > low
    below = x <= high if high_in else x < high
    return above and below  # false for nan


@pytest.mark.parametrize("dotted", sorted(INT_MINIMUM))
@fast(6)
@given(data=st.data())
def test_integers_below_the_minimum_are_rejected(dotted: str, data: st.DataObject) -> None:
    low = INT_MINIMUM[dotted]
    value = data.draw(st.just(low - 1) | st.integers(max_value=low - 1), label="value")
    assert_rejected(nested(dotted, value), dotted)


@pytest.mark.parametrize("dotted", sorted(FLOAT_RANGE))
@fast(6)
@given(data=st.data())
def test_floats_out_of_range_are_rejected(dotted: str, data: st.DataObject) -> None:
    low, high, low_in, high_in = FLOAT_RANGE[dotted]
    edges = [x for x, inside in ((low, low_in), (high, high_in)) if not inside and x != INF]
    # +inf is left to test_infinity_is_rejected_where_it_is_meaningless
    outside = st.floats().filter(lambda x: x != INF and not in_range(x, *FLOAT_RANGE[dotted]))
    value = data.draw(st.sampled_from([math.nan, *edges]) | outside, label="value")
    assert_rejected(nested(dotted, value), dotted)


@pytest.mark.parametrize(
    "dotted",
    [
        "dataset.far",
        "model.raw_noise_std",
        "train.timeout_s",
        "comm.timeout_s",
        "fault.stall_s",
        *(f"algorithm.{name}" for name in ("rho", "rho_growth", "lr", "lr_final")),
    ],
)
def test_infinity_is_rejected_where_it_is_meaningless(dotted: str) -> None:
    # an infinite far bound, noise, learning rate or penalty turns the first step into nan;
    # an infinite timeout overflows datetime.timedelta when the process group is set up
    assert_rejected(nested(dotted, INF), dotted)


@pytest.mark.parametrize("dotted", sorted(CHOICES))
@fast(10)
@given(data=st.data())
def test_unknown_names_are_rejected_listing_the_valid_ones(
    dotted: str, data: st.DataObject
) -> None:
    valid = CHOICES[dotted]
    # "${...}" (interpolation) and "???" (missing) mean something else to OmegaConf
    unknown = (IDENTIFIERS | st.text(max_size=8)).filter(
        lambda s: s not in valid and "$" not in s and s != "???"
    )
    name = data.draw(unknown, label="name")
    assert_rejected(nested(dotted, name), dotted, *sorted(valid))


DEFAULTS = Config()
TOP_LEVEL = {f.name for f in dataclasses.fields(Config)}
GROUPS = {
    name: {f.name for f in dataclasses.fields(getattr(DEFAULTS, name))}
    for name in TOP_LEVEL
    if dataclasses.is_dataclass(getattr(DEFAULTS, name))
}
"""Field names of each config group (train, dataset, model, ...)."""


@fast(30)
@given(group=st.sampled_from(["", *sorted(GROUPS)]), key=IDENTIFIERS, value=st.integers())
def test_unknown_keys_are_rejected_naming_the_key(group: str, key: str, value: int) -> None:
    known = GROUPS[group] if group else TOP_LEVEL
    if key in known:
        return
    dotted = f"{group}.{key}" if group else key
    assert_rejected(nested(dotted, value), dotted if group else f"{key}:")


def not_parsed_by(parse) -> st.SearchStrategy[str]:
    """Strings that ``parse`` (int or float) rejects, which OmegaConf then cannot convert."""

    def rejected(s: str) -> bool:
        try:
            parse(s)
        except ValueError:
            return True
        return False

    return st.text(max_size=6).filter(rejected)


WRONG_FOR_INT = (
    st.booleans()
    | st.floats().filter(lambda x: not x.is_integer() if math.isfinite(x) else True)
    | not_parsed_by(int)
    | st.lists(st.integers(), max_size=2)
    | st.dictionaries(IDENTIFIERS, st.integers(), max_size=2)
)
WRONG_FOR_FLOAT = (
    st.booleans()
    | not_parsed_by(float)
    | st.lists(st.floats(), max_size=2)
    | st.dictionaries(IDENTIFIERS, st.floats(), max_size=2)
)


@fast(40)
@given(data=st.data())
def test_values_of_the_wrong_type_are_rejected_naming_the_field(data: st.DataObject) -> None:
    dotted = data.draw(st.sampled_from(sorted(INT_MINIMUM) + sorted(FLOAT_RANGE)), label="field")
    wrong = WRONG_FOR_INT if dotted in INT_MINIMUM else WRONG_FOR_FLOAT
    value = data.draw(wrong, label="value")
    assert_rejected(nested(dotted, value), dotted)


@fast(20)
@given(
    depth=st.integers(1, 8),
    skips=st.lists(st.integers(-3, 10) | st.booleans() | st.lists(st.integers(), max_size=1)),
)
def test_model_skips_outside_the_trunk_or_repeated_are_rejected(depth: int, skips: list) -> None:
    valid = all(type(s) is int and 0 <= s <= depth - 2 for s in skips)
    if valid and len(set(skips)) == len(skips):
        assert to_config({"model": {"depth": depth, "skips": skips}}).model.skips == skips
    else:
        assert_rejected({"model": {"depth": depth, "skips": skips}}, "model.skips")


@pytest.mark.parametrize("group", ["model", "train"])
def test_a_group_given_a_scalar_names_the_group(group: str) -> None:
    # OmegaConf: "Merge error: int is not a subclass of ModelConfig. value: 3", no field name
    assert_rejected({group: 3}, f"{group}:")


@st.composite
def valid_overrides(draw: st.DrawFn) -> dict[str, object]:
    """A few in-range values at once, keeping the cross-field rules (near < far, views >= agents,
    skips within the trunk)."""
    flat: dict[str, object] = {}
    ints = sorted(set(INT_MINIMUM) - set(KIND))  # the default kinds' fields, drawn together
    for dotted in draw(st.sets(st.sampled_from(ints), max_size=6)):
        low = INT_MINIMUM[dotted]
        flat[dotted] = draw(st.integers(low, low + 1000))
    for dotted in draw(st.sets(st.sampled_from(sorted(set(FLOAT_RANGE) - set(KIND))), max_size=6)):
        low, high, low_in, high_in = FLOAT_RANGE[dotted]
        inside = st.floats(low, high if high < INF else 1e6, allow_nan=False)
        flat[dotted] = draw(inside.filter(lambda x, r=FLOAT_RANGE[dotted]: in_range(x, *r)))
    if "dataset.near" in flat or "dataset.far" in flat:
        near = draw(st.floats(1e-3, 1e3))
        flat["dataset.near"], flat["dataset.far"] = near, near + draw(st.floats(1e-3, 1e3))
    if "dataset.num_views" in flat:
        flat["dataset.num_views"] = flat.get("agents", 3) + draw(st.integers(0, 100))
    if flat.get("model.depth", 0) >= 2 and draw(st.booleans()):
        flat["model.skips"] = draw(st.lists(st.integers(0, flat["model.depth"] - 2), unique=True))
    for dotted in CHOICES:
        kinds = ("dataset.name", "algorithm.name", "topology.name")  # each has its own settings
        if dotted not in (*kinds, *KIND) and draw(st.booleans()):
            flat[dotted] = draw(st.sampled_from(sorted(CHOICES[dotted])))
    return flat


def merged(flat: dict[str, object]) -> dict:
    out: dict = {}
    for dotted, value in flat.items():
        *parents, key = dotted.split(".")
        node = out
        for parent in parents:
            node = node.setdefault(parent, {})
        node[key] = value
    return out


@pytest.mark.parametrize("group", ["dataset", "algorithm"])
def test_every_kind_is_accepted_with_its_own_settings(group: str) -> None:
    for kind in sorted(CHOICES[f"{group}.name"]):
        settings = {"name": kind, "root": "x"} if group == "dataset" else {"name": kind}
        if kind == "rosbag":  # a bag and where its poses come from
            settings = {"name": kind, "bags": ["robot0.bag"], "pose_topic": "/pose"}
        assert getattr(to_config({group: settings}), group).name == kind
    for mixing in sorted(MIXING_WEIGHTS):
        assert to_config(nested("algorithm.mixing", mixing)).algorithm.mixing == mixing


@fast(40)
@given(flat=valid_overrides())
def test_values_in_range_are_accepted_as_given(flat: dict[str, object]) -> None:
    cfg = to_config(merged(flat))
    for dotted, value in flat.items():
        assert field_of(cfg, dotted) == value, dotted
