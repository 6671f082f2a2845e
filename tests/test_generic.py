"""Generic bearing rigidity: pebble game vs exact modular rank vs SVD rank of R_B."""

import itertools

import numpy as np
import pytest
from bearingrs import BearingrsError, FormationError, ParameterError, ResourceLimitError
from bearingrs.generic import (
    DEFAULT_BOUND,
    GenericRigidity,
    ModularRank,
    generic_rigidity,
    is_generically_rigid,
    random_rank_mod_p,
    rigid_components,
)
from hypothesis import given
from hypothesis import strategies as st

# --- oracles -------------------------------------------------------------------------------------

SVD_RTOL = 1e-9  # relative cut for the numerical rank; every test also asserts a clear gap there
SVD_MIN_GAP = 1e3  # smallest kept singular value / largest dropped one


def bearing_rigidity_matrix(p, edges):
    """R_B = diag(P_gk / |e_k|) H̄ (paper, Lemma 1(a)), dense, straight from the definition."""
    n, d = p.shape
    rows = []
    for i, j in edges:
        e = p[j] - p[i]
        length = np.linalg.norm(e)
        g = e / length
        block = (np.eye(d) - np.outer(g, g)) / length
        row = np.zeros((d, n * d))
        row[:, j * d : (j + 1) * d] = block
        row[:, i * d : (i + 1) * d] = -block
        rows.append(row)
    return np.vstack(rows) if rows else np.zeros((0, n * d))


def svd_rank(p, edges):
    """Numerical rank of R_B with the cut and the singular values around it reported."""
    a = bearing_rigidity_matrix(p, edges)
    if a.shape[0] == 0:
        return 0
    s = np.linalg.svd(a, compute_uv=False)
    cut = SVD_RTOL * s[0]
    rank = int(np.sum(s > cut))
    kept = s[rank - 1] if rank else np.inf
    dropped = s[rank] if rank < len(s) else 0.0
    assert dropped == 0.0 or kept / dropped > SVD_MIN_GAP, (
        f"ambiguous numerical rank: cut {cut:.3e}, smallest kept {kept:.3e}, largest dropped {dropped:.3e}"
    )
    return rank


def induced(edges, vertices):
    index = {v: k for k, v in enumerate(vertices)}
    return [(index[i], index[j]) for i, j in edges if i in index and j in index]


# --- graph families ------------------------------------------------------------------------------


def cycle(n):
    return [(i, (i + 1) % n) for i in range(n)]


def complete(n):
    return list(itertools.combinations(range(n), 2))


K33 = [(i, j) for i in range(3) for j in range(3, 6)]
K4_MINUS_EDGE = [(0, 1), (0, 2), (1, 2), (1, 3), (2, 3)]
BOWTIE = [(0, 1), (1, 2), (2, 0), (2, 3), (3, 4), (4, 2)]


def henneberg(n, rng):
    """A Laman graph on n >= 2 vertices by random Henneberg type I / II moves (2n - 3 edges)."""
    edges = [(0, 1)]
    for v in range(2, n):
        if v >= 3 and rng.random() < 0.5:  # type II: split an edge xy, add v-x, v-y, v-c
            x, y = edges.pop(int(rng.integers(len(edges))))
            c = int(rng.choice([w for w in range(v) if w not in (x, y)]))
            edges += [(v, x), (v, y), (v, c)]
        else:  # type I: a new vertex on two old ones
            a, b = rng.choice(v, size=2, replace=False)
            edges += [(v, int(a)), (v, int(b))]
    return edges


# --- closed forms and known families ------------------------------------------------------------


def test_triangle_and_single_edge_are_rigid_in_every_dimension():
    for d in (2, 3, 4, 5):
        assert is_generically_rigid(3, complete(3), d)
        assert is_generically_rigid(2, [(0, 1)], d)
        assert generic_rigidity(3, complete(3), d)["rank"] == 3 * d - d - 1


@pytest.mark.parametrize("n", [3, 5, 9, 20])
def test_henneberg_laman_graphs_are_minimally_rigid_in_the_plane(n):
    rng = np.random.default_rng(n)
    edges = henneberg(n, rng)
    assert len(edges) == 2 * n - 3
    g = generic_rigidity(n, edges, 2)
    assert g["rigid"] and g["rank"] == 2 * n - 3 and len(g["redundant_edges"]) == 0
    assert g["components"] == [list(range(n))]
    assert random_rank_mod_p(n, edges, 2, seed=n)["rank"] == 2 * n - 3
    assert svd_rank(rng.normal(size=(n, 2)), edges) == 2 * n - 3
    # minimally rigid: dropping any one edge makes it flexible
    for k in range(len(edges)):
        assert not is_generically_rigid(n, edges[:k] + edges[k + 1 :], 2)
    # Laman graphs stay rigid in higher dimensions (Zhao, Sun, Zelazo, Trinh, Ahn 2017)
    for d in (3, 4):
        assert is_generically_rigid(n, edges, d)
        assert svd_rank(rng.normal(size=(n, d)), edges) == d * n - d - 1


def test_k33_is_laman_and_rigid_in_the_plane():
    # 9 = 2·6 - 3 edges and every k-vertex subgraph has <= 2k - 3 edges: Laman
    for k in range(2, 7):
        for vs in itertools.combinations(range(6), k):
            assert len(induced(K33, vs)) <= 2 * k - 3
    g = generic_rigidity(6, K33, 2)
    assert g["rigid"] and g["rank"] == 9 and len(g["redundant_edges"]) == 0
    assert random_rank_mod_p(6, K33, 2, seed=3)["rank"] == 9
    assert svd_rank(np.random.default_rng(0).normal(size=(6, 2)), K33) == 9


def test_k4_and_k4_minus_an_edge():
    assert is_generically_rigid(4, K4_MINUS_EDGE, 2)
    g = generic_rigidity(4, complete(4), 2)
    assert g["rigid"] and g["rank"] == 5 and g["redundant_edges"].tolist() == [5]
    # removing a single edge of K4 - e breaks it in the plane
    assert not is_generically_rigid(4, K4_MINUS_EDGE[1:], 2)


@pytest.mark.parametrize("d", [2, 3, 4])
def test_two_triangles_sharing_a_vertex_are_flexible_with_two_components(d):
    # each triangle may scale about the shared agent: rank 2(2d - 1) < 5d - d - 1
    g = generic_rigidity(5, BOWTIE, d)
    assert not g["rigid"] and g["rank"] == 4 * d - 2 and g["expected_rank"] == 4 * d - 1
    assert g["components"] == [[0, 1, 2], [2, 3, 4]]
    assert rigid_components(5, BOWTIE, d) == g["components"]
    assert random_rank_mod_p(5, BOWTIE, d, seed=d)["rank"] == 4 * d - 2
    assert svd_rank(np.random.default_rng(d).normal(size=(5, d)), BOWTIE) == 4 * d - 2


def test_four_cycle_is_rigid_in_3d_but_not_in_the_plane():
    square = cycle(4)
    rng = np.random.default_rng(4)
    g2, g3 = generic_rigidity(4, square, 2), generic_rigidity(4, square, 3)
    assert (g2["rigid"], g2["rank"], g2["expected_rank"]) == (False, 4, 5)
    assert (g3["rigid"], g3["rank"], g3["expected_rank"]) == (True, 8, 8)
    # the plane 4-cycle has one rigid component per edge
    assert g2["components"] == [[0, 1], [0, 3], [1, 2], [2, 3]]
    assert g3["components"] == [[0, 1, 2, 3]]
    for seed in range(3):
        assert random_rank_mod_p(4, square, 2, seed=seed)["rank"] == 4
        assert random_rank_mod_p(4, square, 3, seed=seed)["rank"] == 8
    assert svd_rank(rng.normal(size=(4, 2)), square) == 4
    assert svd_rank(rng.normal(size=(4, 3)), square) == 8


def test_direction_and_duplicates_do_not_matter():
    rng = np.random.default_rng(7)
    edges = np.array(henneberg(8, rng))
    base = generic_rigidity(8, edges, 3)
    flipped = generic_rigidity(8, edges[:, ::-1], 3)
    assert (base["rank"], base["components"]) == (flipped["rank"], flipped["components"])
    doubled = np.vstack([edges, edges[:, ::-1]])
    g = generic_rigidity(8, doubled, 3)
    assert g["rank"] == base["rank"]
    # the second copy of every pair is redundant, on top of what already was (2 copies of 13 pairs
    # exceed 3·8 - 4 = 20 in R^3)
    expected = base["redundant_edges"].tolist() + list(range(len(edges), 2 * len(edges)))
    assert g["redundant_edges"].tolist() == expected
    assert len(base["redundant_edges"]) > 0 and base["rigid"]
    assert random_rank_mod_p(8, doubled, 3, seed=1)["rank"] == base["rank"]


def test_isolated_agents_are_singleton_components():
    g = generic_rigidity(5, [(0, 1), (1, 2), (2, 0)], 2)
    assert g["components"] == [[0, 1, 2], [3], [4]]
    assert not g["rigid"] and g["rank"] == 3
    assert generic_rigidity(3, [], 2)["components"] == [[0], [1], [2]]


# --- randomized agreement --------------------------------------------------------------------


@st.composite
def graphs(draw, max_n=10):
    d = draw(st.sampled_from([2, 3, 4]))
    n = draw(st.integers(2, max_n))
    pairs = list(itertools.combinations(range(n), 2))
    chosen = draw(st.lists(st.sampled_from(pairs), max_size=3 * n))
    return n, chosen, d


@given(graphs(), st.integers(0, 2**64 - 1))
def test_pebble_game_agrees_with_modular_rank(graph, seed):
    n, edges, d = graph
    g = generic_rigidity(n, edges, d)
    r = random_rank_mod_p(n, edges, d, seed=seed)
    assert r["failure_probability_bound"] < 1e-9
    # rank mod p never exceeds the generic rank; equality is all but certain
    assert r["rank"] == g["rank"], (n, d, edges, r["prime"])
    assert r["rigid"] == g["rigid"] == is_generically_rigid(n, edges, d)
    # dropping the redundant edges keeps the rank
    keep = [e for k, e in enumerate(edges) if k not in set(g["redundant_edges"].tolist())]
    assert generic_rigidity(n, keep, d)["rank"] == g["rank"]
    # the independent copies add up to the rank
    assert int(g["independent_copies"].sum()) == g["rank"]
    # components are rigid, cover every agent and pairwise share at most one agent
    assert set().union(*map(set, g["components"])) == set(range(n))
    for comp in g["components"]:
        if len(comp) > 1:
            assert is_generically_rigid(len(comp), induced(edges, comp), d)
    for a, b in itertools.combinations(g["components"], 2):
        assert len(set(a) & set(b)) <= 1


@given(graphs(max_n=8), st.integers(0, 2**32 - 1))
def test_pebble_game_agrees_with_svd_rank_at_random_positions(graph, seed):
    n, edges, d = graph
    p = np.random.default_rng(seed).normal(size=(n, d))
    assert svd_rank(p, edges) == generic_rigidity(n, edges, d)["rank"]


def test_components_are_maximal_rigid_sets_by_brute_force():
    rng = np.random.default_rng(11)
    for trial in range(12):
        d = 2 + trial % 3
        n = int(rng.integers(4, 8))
        pairs = complete(n)
        edges = [pairs[k] for k in rng.choice(len(pairs), size=int(rng.integers(n, 2 * n)), replace=False)]
        rigid = [
            set(vs)
            for k in range(2, n + 1)
            for vs in itertools.combinations(range(n), k)
            if random_rank_mod_p(k, induced(edges, vs), d, seed=trial)["rigid"]
        ]
        maximal = sorted(sorted(a) for a in rigid if not any(a < b for b in rigid))
        covered = set().union(*rigid) if rigid else set()
        maximal += [[v] for v in range(n) if v not in covered]
        assert generic_rigidity(n, edges, d)["components"] == sorted(maximal), (n, d, edges)


def test_modular_rank_reports_its_realization_and_bound():
    r = random_rank_mod_p(4, K4_MINUS_EDGE, 2, seed=5, bound=1000)
    assert r["positions"].shape == (4, 2) and r["positions"].min() >= 1 and r["positions"].max() <= 1000
    assert 2**47 <= r["prime"] < 2**48 and r["seed"] == 5 and r["bound"] == 1000
    assert r["failure_probability_bound"] == pytest.approx(5 / 1000, rel=1e-6)
    # the same seed gives the same realization and prime, another seed another one
    again = random_rank_mod_p(4, K4_MINUS_EDGE, 2, seed=5, bound=1000)
    assert again["prime"] == r["prime"] and np.array_equal(again["positions"], r["positions"])
    other = random_rank_mod_p(4, K4_MINUS_EDGE, 2, seed=6, bound=1000)
    assert other["prime"] != r["prime"]
    # the realization it reports is bearing rigid numerically, as the exact rank says
    assert svd_rank(r["positions"].astype(float), K4_MINUS_EDGE) == r["rank"] == 5
    assert random_rank_mod_p(3, complete(3), 2)["bound"] == DEFAULT_BOUND


# --- input validation ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "call, error, message",
    [
        (lambda: generic_rigidity(1, [], 2), ParameterError, "n must be >= 2"),
        (lambda: generic_rigidity(3, [(0, 1)], 1), ParameterError, "d must be in"),
        (lambda: generic_rigidity(3, [(0, 1)], 1000), ParameterError, "d must be in"),
        (lambda: generic_rigidity(3.0, [(0, 1)], 2), ParameterError, "n must be an integer"),
        (lambda: generic_rigidity(True, [(0, 1)], 2), ParameterError, "n must be an integer"),
        (lambda: generic_rigidity(3, [(0, 3)], 2), FormationError, "edge 0 = (0, 3) refers to an agent outside"),
        (lambda: generic_rigidity(3, [(0, 1), (2, 2)], 2), FormationError, "edge 1 = (2, 2) is a self-loop"),
        (lambda: generic_rigidity(3, [(0, -1)], 2), FormationError, "negative agent index"),
        (lambda: generic_rigidity(3, [(0.0, 1.0)], 2), FormationError, "edges must be integers"),
        (lambda: generic_rigidity(3, [0, 1, 2], 2), FormationError, "shape (m, 2)"),
        (lambda: generic_rigidity(3, [(0, 1, 2)], 2), FormationError, "shape (m, 2)"),
        (lambda: is_generically_rigid(3, [(0, 5)], 3), FormationError, "outside 0..2"),
        (lambda: random_rank_mod_p(3, [(0, 1)], 2, seed=-1), ParameterError, "seed must be in"),
        (lambda: random_rank_mod_p(3, [(0, 1)], 2, seed=2**64), ParameterError, "seed must be in"),
        (lambda: random_rank_mod_p(3, [(0, 1)], 2, bound=1), ParameterError, "bound must be in"),
        (lambda: random_rank_mod_p(3, [(0, 1)], 2, bound=2**61), ParameterError, "bound must be in"),
        (lambda: random_rank_mod_p(3, [(0, 1)], 2, seed=1.5), ParameterError, "seed must be an integer"),
    ],
)
def test_bad_input_raises_the_right_error(call, error, message):
    with pytest.raises(error) as info:
        call()
    assert message in str(info.value)
    assert isinstance(info.value, BearingrsError) and isinstance(info.value, ValueError)


# Huge agent counts: a clear exception before anything is allocated, never a PanicException
# (capacity overflow) or an aborted interpreter (failed allocation of 8 TB).
HUGE = [
    (2**62, ParameterError, "impossible"),
    (2**64 - 1, ParameterError, "impossible"),
    (2**64, ParameterError, "n must be in"),
    (10**30, ParameterError, "n must be in"),
    (-1, ParameterError, "n must be in"),
    (10**12, ResourceLimitError, "bytes"),
]


@pytest.mark.parametrize("n, error, message", HUGE)
@pytest.mark.parametrize(
    "call",
    [
        lambda n: is_generically_rigid(n, [(0, 1)], 2),
        lambda n: generic_rigidity(n, [(0, 1)], 2),
        lambda n: rigid_components(n, [(0, 1)], 3),
        lambda n: random_rank_mod_p(n, [(0, 1)], 2),
    ],
    ids=["is_generically_rigid", "generic_rigidity", "rigid_components", "random_rank_mod_p"],
)
def test_huge_n_raises_a_clear_error(call, n, error, message):
    with pytest.raises(error, match=message):
        call(n)


def test_large_but_feasible_n_still_works():
    # 10^5 agents and one edge: every other agent is a singleton component.
    g = generic_rigidity(100_000, [(0, 1)], 2)
    assert (g.rank, g.rigid, len(g.components)) == (1, False, 99_999)
    assert random_rank_mod_p(100_000, [(0, 1)], 2, seed=1).rank == 1


def test_results_are_typed_frozen_and_comparable():
    g = generic_rigidity(4, K4_MINUS_EDGE, 2)
    assert isinstance(g, GenericRigidity) and g.rigid and g["rank"] == g.rank == 5
    assert g == generic_rigidity(4, K4_MINUS_EDGE, 2) and g != generic_rigidity(4, cycle(4), 2)
    assert (g == "not a result") is False and g != 3
    assert "GenericRigidity(n=4" in repr(g) and len(repr(g)) < 200
    assert g.to_dict()["components"] == g.components and set(g.keys()) == set(g.to_dict())
    with pytest.raises(AttributeError):
        g.rank = 3
    with pytest.raises(KeyError):
        g["nope"]
    r = random_rank_mod_p(4, K4_MINUS_EDGE, 2, seed=2)
    assert isinstance(r, ModularRank) and r == random_rank_mod_p(4, K4_MINUS_EDGE, 2, seed=2)
    assert r != random_rank_mod_p(4, K4_MINUS_EDGE, 2, seed=3) and (r == g) is False
    assert r["prime"] == r.prime and r.to_dict()["positions"] == r.positions.tolist()
    assert "ModularRank(rank=5" in repr(r)


def test_docstring_examples():
    import doctest

    import bearingrs.generic

    result = doctest.testmod(bearingrs.generic, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
