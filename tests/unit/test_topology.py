"""Topology edge sets by hand, mixing-matrix properties, and validation messages."""

import numpy as np
import pytest

from ddnerf.comm.topology import (
    MIXING_WEIGHTS,
    TOPOLOGIES,
    TOPOLOGY_SCHEMAS,
    Graph,
    TopologyConfig,
    TopologyError,
    build_graph,
    components,
    metropolis_weights,
    topology_config,
    uniform_weights,
    validate_graph,
)


def edges(name: str, n: int, **kw) -> list[tuple[int, int]]:
    return list(build_graph(topology_config(name, **kw), n).edges)


@pytest.mark.parametrize(
    "name, n, kw, expected",
    [
        ("ring", 1, {}, []),
        ("ring", 2, {}, [(0, 1)]),
        ("ring", 4, {}, [(0, 1), (0, 3), (1, 2), (2, 3)]),
        ("line", 3, {}, [(0, 1), (1, 2)]),
        ("star", 4, {}, [(0, 1), (0, 2), (0, 3)]),
        ("complete", 4, {}, [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]),
        # 0 1 / 2 3
        ("grid", 4, {}, [(0, 1), (0, 2), (1, 3), (2, 3)]),
        # 0 1 2 / 3 4 5 (default rows for 6 is the most square factorisation, 2 x 3)
        ("grid", 6, {}, [(0, 1), (0, 3), (1, 2), (1, 4), (2, 5), (3, 4), (4, 5)]),
        ("grid", 6, {"rows": 2}, [(0, 1), (0, 3), (1, 2), (1, 4), (2, 5), (3, 4), (4, 5)]),
        # 0 1 / 2 3 / 4 : ragged last row
        ("grid", 5, {"rows": 3}, [(0, 1), (0, 2), (1, 3), (2, 3), (2, 4)]),
        ("grid", 5, {}, [(0, 1), (1, 2), (2, 3), (3, 4)]),  # prime n: one row
        ("custom", 3, {"edges": [[1, 0], [0, 1], [2, 1]]}, [(0, 1), (1, 2)]),
    ],
)
def test_edge_sets_by_hand(name, n, kw, expected):
    assert edges(name, n, **kw) == expected


def test_graph_neighbors_and_degree():
    g = build_graph(topology_config("star"), 4)
    assert g.neighbors(0) == [1, 2, 3] and g.neighbors(2) == [0]
    assert [g.degree(i) for i in range(4)] == [3, 1, 1, 1]
    assert g.edge_list() == [[0, 1], [0, 2], [0, 3]]


@pytest.mark.parametrize("name, kw", [("erdos_renyi", {"p": 0.6}), ("disk", {"radius": 0.7})])
def test_random_families_are_deterministic_per_seed(name, kw):
    seeds = [s for s in range(30) if _connected(name, 6, s, kw)]
    assert len(seeds) >= 2
    a, b = seeds[:2]
    assert edges(name, 6, seed=a, **kw) == edges(name, 6, seed=a, **kw)
    graphs = {tuple(edges(name, 6, seed=s, **kw)) for s in seeds}
    assert len(graphs) > 1, "different seeds should give different graphs"


def _connected(name, n, seed, kw) -> bool:
    try:
        build_graph(topology_config(name, seed=seed, **kw), n)
        return True
    except TopologyError:
        return False


def test_disk_edges_match_positions():
    cfg = topology_config("disk", radius=0.8, seed=1)
    g = build_graph(cfg, 5)
    pos = np.array(g.positions)
    assert pos.shape == (5, 2) and ((pos >= 0) & (pos <= 1)).all()
    for i in range(5):
        for j in range(i + 1, 5):
            close = np.linalg.norm(pos[i] - pos[j]) <= 0.8
            assert close == ((i, j) in g.edges)


def _all_graphs():
    for n in range(2, 7):
        for name in ["ring", "line", "star", "complete", "grid"]:
            yield f"{name}-{n}", build_graph(topology_config(name), n)
        for name, kw in [("erdos_renyi", {"p": 0.7}), ("disk", {"radius": 0.8})]:
            seed = next(s for s in range(50) if _connected(name, n, s, kw))
            yield f"{name}-{n}", build_graph(topology_config(name, seed=seed, **kw), n)


@pytest.mark.parametrize("weights", [metropolis_weights, uniform_weights])
def test_mixing_matrices_symmetric_doubly_stochastic(weights):
    for label, g in _all_graphs():
        w = weights(g)
        assert w.shape == (g.n, g.n), label
        np.testing.assert_allclose(w, w.T, err_msg=label)
        np.testing.assert_allclose(w.sum(axis=0), 1.0, err_msg=label)
        np.testing.assert_allclose(w.sum(axis=1), 1.0, err_msg=label)
        assert (w >= 0).all(), label
        off_graph = ~np.eye(g.n, dtype=bool)
        for i, j in g.edges:
            off_graph[i, j] = off_graph[j, i] = False
            assert w[i, j] > 0, label
        assert (w[off_graph] == 0).all(), label


def test_metropolis_weights_star_by_hand():
    # star on 4: deg = [3, 1, 1, 1]; W_0j = 1 / (1 + 3) = 1/4, W_00 = 1 - 3/4, W_jj = 3/4
    w = metropolis_weights(build_graph(topology_config("star"), 4))
    expected = np.array(
        [[0.25, 0.25, 0.25, 0.25], [0.25, 0.75, 0, 0], [0.25, 0, 0.75, 0], [0.25, 0, 0, 0.75]]
    )
    np.testing.assert_allclose(w, expected)


def test_metropolis_and_uniform_line_by_hand():
    # line 0-1-2: deg = [1, 2, 1]; metropolis W_01 = W_12 = 1/3; uniform uses d_max = 2 -> 1/3
    g = build_graph(topology_config("line"), 3)
    third = 1.0 / 3.0
    expected = np.array([[2 * third, third, 0], [third, third, third], [0, third, 2 * third]])
    np.testing.assert_allclose(metropolis_weights(g), expected)
    np.testing.assert_allclose(uniform_weights(g), expected)
    # line 0-1-2-3: deg = [1, 2, 2, 1]; uniform W_ij = 1/3 everywhere on edges, W_00 = 2/3
    w = uniform_weights(build_graph(topology_config("line"), 4))
    np.testing.assert_allclose(np.diag(w), [2 * third, third, third, 2 * third])
    assert set(MIXING_WEIGHTS) == {"metropolis", "uniform"}


def test_single_agent_weights():
    g = build_graph(topology_config("ring"), 1)
    assert g.edges == () and g.neighbors(0) == []
    np.testing.assert_array_equal(metropolis_weights(g), [[1.0]])
    np.testing.assert_array_equal(uniform_weights(g), [[1.0]])


@pytest.mark.parametrize(
    "n, edge_list, words",
    [
        (3, [[0, 1], [1, 1], [1, 2]], ["edge (1, 1)", "self-loop"]),
        (3, [[0, 1], [1, 7]], ["node 7", "0..2"]),
        (3, [[0, 1], [-1, 2]], ["node -1", "0..2"]),
        (3, [[0, 1]], ["disconnected", "{0, 1} and {2}"]),
        (4, [[0, 1], [2, 3]], ["disconnected", "{0, 1} and {2, 3}"]),
        (0, [], ["at least one agent"]),
        (2, [[0, 1, 1]], ["[0, 1, 1]", "not a pair"]),
    ],
)
def test_validate_graph_errors_name_the_problem(n, edge_list, words):
    with pytest.raises(TopologyError) as err:
        validate_graph(n, edge_list)
    for word in words:
        assert word in str(err.value)


def test_validate_graph_merges_duplicates():
    g = validate_graph(3, [[1, 0], [0, 1], (2, 1), (1, 2)])
    assert g == Graph(n=3, edges=((0, 1), (1, 2)))


def test_custom_size_mismatch():
    with pytest.raises(TopologyError, match="custom topology has 4 nodes but agents=3"):
        build_graph(topology_config("custom", edges=[[0, 1], [1, 2], [2, 3]]), 3)
    with pytest.raises(TopologyError, match="custom topology has 2 nodes but agents=3"):
        build_graph(topology_config("custom", edges=[[0, 1]]), 3)


def test_random_disconnected_names_parameters():
    seed = next(s for s in range(50) if not _connected("erdos_renyi", 5, s, {"p": 0.3}))
    with pytest.raises(TopologyError) as err:
        build_graph(topology_config("erdos_renyi", p=0.3, seed=seed), 5)
    assert f"p=0.3, seed={seed}" in str(err.value) and "disconnected" in str(err.value)
    with pytest.raises(TopologyError, match=r"radius=0\.01.*disconnected"):
        build_graph(topology_config("disk", radius=0.01), 3)


def test_grid_rows_that_leave_an_empty_row():
    with pytest.raises(TopologyError, match=r"rows=4 .* \[1, 2, 3, 5\]"):
        build_graph(topology_config("grid", rows=4), 5)


@pytest.mark.parametrize(
    "name, kw, field",
    [
        ("rnig", {}, "name='rnig'"),
        ("erdos_renyi", {"p": 0.0}, "p=0.0"),
        ("erdos_renyi", {"p": 1.5}, "p=1.5"),
        ("disk", {"radius": -1.0}, "radius=-1.0"),
        ("proximity", {"radius": 0.0}, "radius=0.0"),
        ("grid", {"rows": 0}, "rows=0"),
        ("custom", {}, "edges"),
    ],
)
def test_config_validation_names_field(name, kw, field):
    with pytest.raises(ValueError, match=field):
        topology_config(name, **kw)


@pytest.mark.parametrize(
    "name, foreign",
    [("ring", {"edges": [[0, 1]]}), ("ring", {"p": 0.5}), ("disk", {"period": 5}),
     ("proximity", {"seed": 1}), ("erdos_renyi", {"rows": 2}), ("grid", {"radius": 0.5})],
)
def test_each_family_refuses_the_settings_of_the_others(name, foreign):
    with pytest.raises(TypeError, match=next(iter(foreign))):
        topology_config(name, **foreign)


def test_a_family_with_settings_needs_its_own_schema():
    for name, schema in TOPOLOGY_SCHEMAS.items():
        assert schema.__dataclass_fields__["name"].default == name or schema is TopologyConfig
    with pytest.raises(ValueError, match=r"topology.name='disk' takes the settings of DiskConfig"):
        TopologyConfig(name="disk")


def test_unknown_name_lists_valid_names():
    with pytest.raises(ValueError) as err:
        topology_config("rnig")
    for name in TOPOLOGIES:
        assert name in str(err.value)


def test_components():
    assert components(5, [(0, 3), (3, 4)]) == [[0, 3, 4], [1], [2]]
