"""Bad input gets a clear FormationError (a ValueError) naming the problem; never a crash."""

import bearingrs as br
import numpy as np
import pytest

SQUARE = [[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]]
CYCLE = [(0, 1), (1, 2), (2, 3), (3, 0)]


@pytest.mark.parametrize(
    "positions, edges, message",
    [
        ([[0.0, np.nan], [1.0, 0.0]], [(0, 1)], "agent 0 has a non-finite"),
        ([[0.0, 0.0], [np.inf, 0.0]], [(0, 1)], "agent 1 has a non-finite"),
        ([[0.0, 0.0], [0.0, 0.0], [1.0, 1.0]], [(0, 2), (1, 0)], r"edge 1 = \(1, 0\).*same point"),
        (SQUARE, [(0, 1), (2, 2)], r"edge 1 = \(2, 2\) is a self-loop"),
        (SQUARE, [(0, 1), (1, 2), (0, 1)], "edges 0 and 2 are both"),
        (SQUARE, [(0, 4)], r"refers to agent 4, outside 0\.\.3"),
        (SQUARE, [(-1, 2)], "refers to agent -1"),
        ([[0.0], [1.0]], [(0, 1)], "d >= 2"),
        ([[0.0, 1.0]], [], "at least n = 2"),
        (SQUARE, [(0, 1, 2)], r"shape \(m, 2\)"),
        (SQUARE, [0, 1], r"shape \(m, 2\)"),
        (SQUARE, [(0.0, 1.0)], "integers"),
        (SQUARE, [("a", "b")], "integers"),
        ([[0.0, 1.0], [1.0]], [(0, 1)], "rectangular"),
        ([0.0, 1.0, 2.0], [(0, 1)], "2-D"),
        ([[1j, 0], [0, 1]], [(0, 1)], "complex"),
        ([["a", "b"], ["c", "d"]], [(0, 1)], "numeric"),
        (SQUARE, [[0, 1], [2]], "rectangular"),
        ([[1e308, 0.0], [-1e308, 0.0]], [(0, 1)], "overflows"),
    ],
)
def test_bad_formations_are_rejected_clearly(positions, edges, message):
    with pytest.raises(br.FormationError, match=message) as info:
        br.Formation(positions, edges)
    assert isinstance(info.value, ValueError)


def test_undirected_rejects_a_pair_listed_twice():
    with pytest.raises(br.FormationError, match="duplicate"):
        br.Formation.undirected(SQUARE, [(0, 1), (1, 0)])


def test_unsigned_overflowing_indices():
    with pytest.raises(br.FormationError, match="out of range|outside"):
        br.Formation(SQUARE, np.array([[0, 2**63 + 5]], dtype=np.uint64))


def test_integer_and_non_contiguous_positions_are_converted():
    ints = np.array([[-1, 1], [1, 1], [1, -1], [-1, -1]])
    f = br.Formation(ints, CYCLE)
    assert f.positions.dtype == np.float64
    wide = np.zeros((4, 4))
    wide[:, ::2] = ints
    g = br.Formation(wide[:, ::2], CYCLE)  # non-contiguous view
    np.testing.assert_array_equal(g.positions, f.positions)
    h = br.Formation(np.asfortranarray(ints.astype(float)), np.asfortranarray(np.array(CYCLE)))
    np.testing.assert_array_equal(h.bearing_laplacian().toarray(), f.bearing_laplacian().toarray())


def test_empty_and_disconnected_graphs_are_valid_and_not_rigid():
    for edges in ([], np.zeros((0, 2), dtype=int), [(0, 1), (2, 3)]):
        f = br.Formation(SQUARE, edges)
        a = f.analyze()
        assert not a.infinitesimally_rigid
        assert not a.ambiguous


def test_positions_are_read_only():
    f = br.Formation(SQUARE, CYCLE)
    with pytest.raises(ValueError):
        f.positions[0, 0] = 5.0


@pytest.mark.parametrize("rtol", [0.0, -1.0, 1.0, float("nan")])
def test_bad_rtol(rtol):
    with pytest.raises(br.ParameterError, match="rtol"):
        br.Formation(SQUARE, CYCLE).analyze(rtol=rtol)


def test_bad_configurations():
    f = br.Formation(SQUARE, CYCLE)
    with pytest.raises(br.FormationError, match=r"shape \(4, 2\)"):
        f.bearing_error(np.zeros((3, 2)))
    with pytest.raises(br.FormationError, match="non-finite"):
        f.bearing_error([[np.nan, 0]] + SQUARE[1:])
    with pytest.raises(br.ParameterError, match="rtol"):
        f.is_bearing_equivalent(SQUARE, rtol=2.0)
    with pytest.raises(br.ParameterError, match="collinear_tol"):
        f.satisfies_proposition_1(collinear_tol=-1.0)


def test_bearing_error_closed_form():
    f = br.Formation(SQUARE, [(0, 1)])  # horizontal bearing
    p = np.array(SQUARE)
    p[1] += [0.0, 0.25]  # agent 1 moves vertically by 0.25: the projected error is 0.25
    assert f.bearing_error(p) == pytest.approx(0.25, abs=1e-15)
    assert f.bearing_error(f.positions) == 0.0


def test_proposition_1_is_not_claimed_outside_the_plane():
    f = br.Formation([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [(0, 1), (0, 2)])
    assert f.proposition_1_violations() is None
    assert not f.satisfies_proposition_1()


def test_networkx_round_trip():
    nx = pytest.importorskip("networkx")
    f = br.examples.paper("fig5a")
    g = f.to_networkx()
    assert isinstance(g, nx.DiGraph) and g.number_of_edges() == 5
    back = br.Formation.from_networkx(g)
    np.testing.assert_array_equal(back.positions, f.positions)
    assert set(map(tuple, back.edges.tolist())) == set(map(tuple, f.edges.tolist()))
    undirected = nx.Graph([("a", "b"), ("b", "c")])
    nx.set_node_attributes(undirected, {"a": (0, 0), "b": (1, 0), "c": (0, 1)}, "xy")
    h = br.Formation.from_networkx(undirected, pos="xy")
    assert h.m == 4 and h.is_undirected
    del undirected.nodes["c"]["xy"]
    with pytest.raises(br.FormationError, match="'c' has no 'xy'"):
        br.Formation.from_networkx(undirected, pos="xy")


def test_too_large_for_the_dense_path_is_a_clear_error():
    n = 2000
    p = np.column_stack([np.arange(n), np.arange(n) ** 2 % 7]).astype(float)
    f = br.Formation(p, [(i, i + 1) for i in range(n - 1)])
    assert f.bearing_laplacian().shape == (2 * n, 2 * n)  # the sparse matrices are fine
    with pytest.raises(br.ResourceLimitError, match="dense path's limit"):
        f.analyze(method="dense")


def test_networkx_round_trips_keep_kind_order_and_orientation():
    nx = pytest.importorskip("networkx")
    undirected = br.Formation.undirected([[0, 0], [2, 0], [1, 2], [3, 3]], [(2, 0), (1, 2), (0, 1), (3, 1)])
    g = undirected.to_networkx()
    assert type(g) is nx.Graph and g.number_of_edges() == 4
    back = br.Formation.from_networkx(g)
    assert back.is_undirected
    np.testing.assert_array_equal(back.edges, undirected.edges)
    directed = br.Formation([[0, 0], [2, 0], [1, 2]], [(2, 0), (0, 1), (1, 2), (0, 2)])
    np.testing.assert_array_equal(br.Formation.from_networkx(directed.to_networkx()).edges, directed.edges)
    cycle = nx.cycle_graph(["a", "b", "c", "d"])
    f = br.Formation.from_networkx(cycle, pos=nx.circular_layout(cycle))  # the nx.draw convention
    assert f.n == 4 and f.m == 8 and f.is_undirected
    with pytest.raises(br.FormationError, match="no position for node 'd'"):
        br.Formation.from_networkx(cycle, pos={"a": (0, 0), "b": (1, 0), "c": (0, 1)})
    with pytest.raises(br.FormationError, match="mapping"):
        br.Formation.from_networkx(cycle, pos=3)
