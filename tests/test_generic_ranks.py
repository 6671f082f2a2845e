"""Generic ranks after the near-linear pebble game and the sparse modular elimination: agreement
with float ranks of the bearing rigidity matrix (numpy SVD), with the pebble game with
components, and with PyRigi's Laman test in the plane (when installed)."""

import bearingrs as br
import numpy as np
import pytest
from bearingrs.generic import generic_rigidity, is_generically_rigid, random_rank_mod_p
from hypothesis import given, settings
from hypothesis import strategies as st


def float_bearing_rank(n, edges, d, positions):
    """rank of R_B = diag(P_g / |e|) H at float positions (numpy SVD, relative tolerance)."""
    rows = []
    for i, j in edges:
        e = positions[j] - positions[i]
        g = e / np.linalg.norm(e)
        proj = (np.eye(d) - np.outer(g, g)) / np.linalg.norm(e)
        block = np.zeros((d, d * n))
        block[:, d * j : d * j + d] = proj
        block[:, d * i : d * i + d] = -proj
        rows.append(block)
    if not rows:
        return 0
    m = np.vstack(rows)
    s = np.linalg.svd(m, compute_uv=False)
    return int((s > s[0] * 1e-9).sum())


@st.composite
def graphs(draw, max_n=9):
    n = draw(st.integers(2, max_n))
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    chosen = draw(st.lists(st.sampled_from(pairs), max_size=3 * n))
    flip = draw(st.lists(st.booleans(), min_size=len(chosen), max_size=len(chosen)))
    edges = [(j, i) if f else (i, j) for (i, j), f in zip(chosen, flip)]
    return n, edges


@settings(max_examples=60, deadline=None)
@given(graphs(), st.integers(2, 4), st.integers(0, 2**32))
def test_modular_rank_matches_float_rank_and_pebble_game(g, d, seed):
    n, edges = g
    r = random_rank_mod_p(n, edges, d, seed=seed)
    positions = np.asarray(r.positions, dtype=float)
    assert r.rank == float_bearing_rank(n, edges, d, positions)
    game = generic_rigidity(n, edges, d)
    assert r.rank == game.rank  # the failure probability (< 1e-10 here) is negligible
    assert is_generically_rigid(n, edges, d) == game.rigid == r.rigid


def henneberg_edges(n, seed):
    return np.asarray(br.generate.henneberg(n, seed=seed).edges)


@pytest.mark.parametrize("n", [50, 400])
def test_henneberg_and_knn_in_the_plane(n):
    for edges, rigid in [(henneberg_edges(n, 1), True), (np.asarray(br.generate.knn(n, 2, seed=0).edges), None)]:
        game = generic_rigidity(n, edges, 2)
        r = random_rank_mod_p(n, edges, 2, seed=5)
        assert r.rank == game.rank
        assert is_generically_rigid(n, edges, 2) == game.rigid
        if rigid is not None:
            assert game.rigid is rigid and r.rigid is rigid
        # removing one pair of a Laman graph leaves it flexible (the slow all-rows route)
    e = henneberg_edges(n, 2)
    pairs = np.unique(np.sort(e, axis=1), axis=0)[1:]
    assert not is_generically_rigid(n, pairs, 2)
    r = random_rank_mod_p(n, pairs, 2, seed=1)
    assert r.rank == 2 * n - 4 == generic_rigidity(n, pairs, 2).rank


def test_pyrigi_agrees_in_the_plane():
    pyrigi = pytest.importorskip("pyrigi")
    for n, seed in [(30, 0), (60, 1)]:
        edges = np.asarray(br.generate.knn(n, 2, seed=seed, directed=False).edges)
        g = pyrigi.Graph([(int(i), int(j)) for i, j in edges])
        g.add_vertices(range(n))
        assert bool(g.is_rigid(dim=2)) == is_generically_rigid(n, edges, 2)
