"""Sparse verdicts (bearingrs.sparse.analyze_sparse) against the dense SVD path and closed forms."""

import numpy as np
import pytest
from hypothesis import given, strategies as st
from scipy.spatial import cKDTree

import bearingrs as br
from bearingrs.sparse import SPARSE_MIN_RTOL, analyze_sparse


def knn(n, d, k, seed):
    rng = np.random.default_rng(seed)
    p = rng.random((n, d))
    _, idx = cKDTree(p).query(p, k + 1)
    edges = np.column_stack([np.repeat(np.arange(n), k), idx[:, 1:].ravel()])
    return br.Formation(p, edges)


def agree(f):
    dense = f.analyze()
    sparse = analyze_sparse(f)
    if dense.ambiguous or sparse.ambiguous:
        return None
    assert sparse.rigidity_rank == dense.rigidity_rank
    assert sparse.laplacian_rank == dense.laplacian_rank
    assert sparse.infinitesimally_rigid == dense.infinitesimally_rigid
    assert sparse.persistent == dense.persistent
    return sparse


@pytest.mark.parametrize("name", ["fig1a", "fig4a", "fig4b", "fig5a", "fig5b"])
def test_paper_examples_match_dense(name):
    assert agree(br.examples.paper(name)) is not None


def test_fig5a_rigidity_eigenvalue_closed_form():
    # Normalized M of Fig. 5(a) has eigenvalues 2 -+ sqrt(2) etc.; compare with numpy.
    f = br.examples.paper("fig5a")
    rt = np.diag(np.repeat(f.edge_lengths(), 2)) @ f.rigidity_matrix().toarray()
    ev = np.linalg.eigvalsh(rt.T @ rt)
    a = analyze_sparse(f)
    assert a.rigidity_eigenvalue == pytest.approx(ev[3] / ev[-1], rel=1e-9)
    assert a.rigidity.scale == pytest.approx(ev[-1], rel=1e-9)


@pytest.mark.parametrize("n,d,k,seed", [(150, 2, 2, 0), (300, 2, 3, 1), (120, 3, 4, 2), (250, 3, 6, 5), (400, 2, 2, 4)])
def test_knn_near_threshold_match_dense(n, d, k, seed):
    # Lanczos path (dn > 3 * block); mixes rigid / non-rigid and persistent / non-persistent.
    assert agree(knn(n, d, k, seed)) is not None


@pytest.mark.filterwarnings("ignore::bearingrs.AmbiguousRankWarning")
def test_undirected_is_persistent_or_flagged():
    # L_B = M here, so S = M D^+ M squares M's spectrum: known limitation, it must be flagged.
    rng = np.random.default_rng(7)
    p = rng.random((30, 2))
    _, idx = cKDTree(p).query(p, 4)
    pairs = np.unique(np.sort(np.column_stack([np.repeat(np.arange(30), 3), idx[:, 1:].ravel()]), axis=1), axis=0)
    f = br.Formation.undirected(p, pairs)
    a = analyze_sparse(f)
    assert f.analyze().persistent
    assert a.persistent or a.ambiguous


@given(seed=st.integers(0, 10_000), n=st.integers(6, 40), d=st.integers(2, 3), prob=st.floats(0.05, 0.5))
def test_random_digraphs_match_dense(seed, n, d, prob):
    rng = np.random.default_rng(seed)
    p = rng.standard_normal((n, d))
    mask = rng.random((n, n)) < prob
    np.fill_diagonal(mask, False)
    f = br.Formation(p, np.argwhere(mask))
    try:
        agree(f)
    except br.NumericalError as e:  # more than MAX_EXTRA_NULLITY null vectors: documented limit
        assert "too large" in str(e)


def test_rigidity_only_and_result_fields():
    a = analyze_sparse(br.examples.paper("fig4a"), persistence=False)
    assert a.laplacian is None and a.persistent is None and a.infinitesimally_rigid
    assert a.rigidity_null_space is None and a.laplacian_null_space is None
    assert "sparse path" in a.summary() and a.to_dict()["rigidity_rank"] == 5


def test_rejects_bad_input():
    f = br.examples.paper("fig4a")
    with pytest.raises(ValueError):
        analyze_sparse(f, rtol=SPARSE_MIN_RTOL / 10)
    with pytest.raises(ValueError):
        analyze_sparse(f, rtol=float("nan"))
    with pytest.raises(TypeError):
        analyze_sparse("not a formation")


@pytest.mark.filterwarnings("ignore::bearingrs.AmbiguousRankWarning")
@pytest.mark.parametrize("n,d,k,seed", [(200, 3, 2, 3), (200, 3, 3, 3), (200, 3, 5, 3), (300, 2, 4, 6)])
def test_disagreement_with_dense_is_always_flagged(n, d, k, seed):
    # The Gram matrices resolve singular values only down to ~1e-5 relative (squared precision);
    # where the dense SVD sees smaller ones the sparse verdict must say it is ambiguous.
    f = knn(n, d, k, seed)
    dense, sparse = f.analyze(), analyze_sparse(f)
    assert not dense.ambiguous
    same = (sparse.rigidity_rank, sparse.laplacian_rank) == (dense.rigidity_rank, dense.laplacian_rank)
    assert same or sparse.ambiguous
