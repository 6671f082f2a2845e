"""`br.generate`: counts, closed forms, rigidity of the constructions, orientations, seeds."""

import doctest
import itertools

import bearingrs as br
import networkx as nx
import numpy as np
import pytest
from bearingrs import generate

SOLIDS = {  # name: (vertices, edges, degree)
    "tetrahedron": (4, 6, 3),
    "cube": (8, 12, 3),
    "octahedron": (6, 12, 4),
    "dodecahedron": (20, 30, 3),
    "icosahedron": (12, 30, 5),
}


@pytest.mark.parametrize("name", list(SOLIDS))
def test_platonic_solids_have_their_counts_equal_edges_and_lie_on_the_sphere(name):
    v, e, deg = SOLIDS[name]
    f = generate.platonic(name, radius=2.0)
    assert (f.n, f.d, f.m // 2) == (v, 3, e) and f.is_undirected
    np.testing.assert_allclose(np.linalg.norm(f.positions, axis=1), 2.0)
    lengths = f.edge_lengths()
    np.testing.assert_allclose(lengths, lengths[0])
    assert (np.bincount(f.edges[:, 0]) == deg).all()
    if name in ("tetrahedron", "octahedron", "icosahedron"):  # triangulated: rigid
        assert f.is_infinitesimally_rigid()


def test_unknown_solid_suggests_the_closest_name():
    with pytest.raises(br.ParameterError, match="did you mean 'icosahedron'"):
        generate.platonic("icosahedrn")


@pytest.mark.parametrize("seed", range(12))
def test_henneberg_is_minimally_rigid_in_the_plane(seed):
    n = 4 + seed
    g = generate.henneberg(n, seed=seed)
    pairs = g.edges[::2]
    assert len(pairs) == 2 * n - 3
    assert br.is_generically_rigid(n, pairs)
    a = g.analyze(method="dense")
    assert a.rigidity_rank == 2 * n - 3 == a.rigid_rank and a.infinitesimally_rigid
    # Minimal: dropping any pair loses generic rigidity.
    for k in range(len(pairs)):
        assert not br.is_generically_rigid(n, np.delete(pairs, k, axis=0))


def test_henneberg_with_only_type_one_or_only_type_two_moves():
    for prob in (0.0, 1.0):
        g = generate.henneberg(9, seed=5, split_probability=prob)
        assert g.m // 2 == 15 and g.is_infinitesimally_rigid()
    d = generate.henneberg(9, seed=5, directed=True)
    assert not d.is_undirected and nx.is_directed_acyclic_graph(d.to_networkx())


def test_knn_matches_a_brute_force_neighbour_search():
    f = generate.knn(40, 4, seed=7)
    p = f.positions
    dist = np.linalg.norm(p[:, None] - p[None], axis=-1)
    np.fill_diagonal(dist, np.inf)
    for i in range(f.n):
        got = set(f.edges[f.edges[:, 0] == i, 1].tolist())
        assert got == set(np.argsort(dist[i])[:4].tolist())
    u = generate.knn(40, 4, seed=7, directed=False)
    expect = {(min(i, j), max(i, j)) for i, j in f.edges.tolist()}
    assert {tuple(e) for e in u.edges[::2].tolist()} == expect
    assert np.array_equal(generate.knn(40, 4, seed=7).edges, f.edges)  # seeded
    assert not np.array_equal(generate.knn(40, 4, seed=8).positions, f.positions)
    with pytest.raises(br.ParameterError, match="k must be"):
        generate.knn(5, 5)


def test_random_graph_extremes_and_density():
    assert generate.random(6, 0.0, seed=1).m == 0
    full = generate.random(6, 1.0, seed=1)
    assert full.m == 30
    und = generate.random(6, 1.0, seed=1, directed=False)
    assert und.m == 30 and und.is_undirected
    big = generate.random(60, 0.2, seed=3)
    assert abs(big.m / (60 * 59) - 0.2) < 0.03
    with pytest.raises(br.ParameterError, match="probability"):
        generate.random(5, 1.5)
    with pytest.raises(br.ParameterError, match="seed"):
        generate.random(5, 0.5, seed="x")


def test_lattice_polygon_and_prism():
    g = generate.lattice(4, 5)
    assert g.n == 20 and g.m // 2 == 4 * 4 + 3 * 5 + 3 * 4 and g.is_infinitesimally_rigid()
    assert not generate.lattice(3, 3, diagonals=False).is_infinitesimally_rigid()  # squares flex (Fig. 4(b))
    d = generate.lattice(3, 3, directed=True)
    assert nx.is_directed_acyclic_graph(d.to_networkx()) and d.stability().stable
    for k in range(3, 9):
        poly = generate.polygon(k, radius=2.0)
        np.testing.assert_allclose(poly.edge_lengths(), 4 * np.sin(np.pi / k))
        assert poly.is_infinitesimally_rigid() == (k == 3)
        assert generate.polygon(k, fan=True).is_infinitesimally_rigid()
    pr = generate.prism(5, height=2.0)
    assert (pr.n, pr.d, pr.m // 2) == (10, 3, 15)
    np.testing.assert_allclose(pr.positions[5:, 2], 2.0)


def test_orientations():
    g = generate.lattice(3, 4)
    pairs = {tuple(sorted(e)) for e in g.edges[::2].tolist()}
    seen = set()
    for seed in range(4):
        r = generate.random_orientation(g, seed=seed)
        assert {tuple(sorted(e)) for e in r.edges.tolist()} == pairs and r.m == len(pairs)
        seen |= {tuple(e) for e in r.edges.tolist()}
    assert len(seen) > len(pairs)  # both directions occur
    order = np.random.default_rng(0).permutation(g.n)
    a = generate.acyclic_orientation(g, order=order)
    rank = np.argsort(order)
    assert (rank[a.edges[:, 0]] > rank[a.edges[:, 1]]).all()  # later agents measure earlier ones
    assert nx.is_directed_acyclic_graph(a.to_networkx())
    leader = order[0]
    assert leader not in a.edges[:, 0]
    assert a.stability().method == "block-triangular" and a.stability().stable
    with pytest.raises(br.ParameterError, match="permutation"):
        generate.acyclic_orientation(g, order=[0, 1])
    with pytest.raises(br.FormationError):
        generate.random_orientation("not a formation")


def test_validation_of_sizes():
    for call in (lambda: generate.polygon(2), lambda: generate.knn(1, 1), lambda: generate.lattice(1, 1)):
        with pytest.raises(br.ParameterError):
            call()
    with pytest.raises(br.ParameterError):
        generate.random_positions(3, d=True)
    assert list(itertools.islice(generate.PLATONIC_SOLIDS, 1)) == ["tetrahedron"]


def test_docstring_examples():
    result = doctest.testmod(generate, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 20 and result.failed == 0
