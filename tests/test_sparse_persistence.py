"""Issue 14: the sparse path's persistence verdict is the dense one where the dense path decides,
or flagged; a rank drop of L_B is decided by the sparse angle test
(rust/src/sparse_persistence.rs) instead of being flagged whenever R_B has a kept singular value
below sqrt(rtol) sigma_max."""

import bearingrs as br
import numpy as np
import pytest
from bearingrs.sparse import analyze_sparse
from scipy.spatial import cKDTree

pytestmark = pytest.mark.filterwarnings("ignore::bearingrs.AmbiguousRankWarning")

RESOLVABLE = {"rtol": 1e-6, "window": 10.0}
SQUARE = np.array([[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]])
FIG5A = np.array([[0, 3], [1, 0], [1, 2], [2, 3], [1, 3]])


def out_degree_three(n, seed, squeeze):
    """A digraph in R^2 in which every agent has three out-neighbours (kappa = n > 0), squeezed
    by `squeeze` in the second axis."""
    rng = np.random.default_rng(seed)
    p = rng.random((n, 2)) * [1.0, squeeze]
    edges = np.array([(i, (i + k) % n) for i in range(n) for k in (1, 2, 4)])
    return br.Formation(p, edges)


@pytest.mark.parametrize("squeeze", [1.0, 1e-2, 1e-3])
def test_squeezed_fig5a_is_decided_non_persistent(squeeze):
    # Fig. 5(a) (rank R_B 5, rank L_B 4: agent 1's three out-edges give a genuine intersection)
    # squeezed in one axis: R_B's smallest kept singular value falls below sqrt(rtol) sigma_max,
    # which used to flag the verdict; the angle test certifies the drop.
    f = br.Formation(SQUARE * [1.0, squeeze], FIG5A)
    dense = f.analyze(RESOLVABLE["rtol"], method="dense")
    sparse = analyze_sparse(f, **RESOLVABLE)
    assert not dense.ambiguous and dense.persistent is False
    assert not sparse.ambiguous and sparse.persistent is False
    assert (sparse.rigidity_rank, sparse.laplacian_rank) == (5, 4)
    if squeeze < 1e-2:
        assert any("sparse angle test" in n for n in sparse.notes), sparse.notes


def knn(n, d, k, seed, squeeze=1.0):
    rng = np.random.default_rng(seed)
    p = rng.random((n, d))
    _, idx = cKDTree(p).query(p, k + 1)
    edges = np.column_stack([np.repeat(np.arange(n), k), idx[:, 1:].ravel()])
    p[:, -1] *= squeeze
    return br.Formation(p, edges)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("squeeze", [1.0, 1e-2])
def test_right_or_flagged_against_dense(seed, squeeze):
    # 3-NN digraphs in R^3: L_B drops 8 to 12 singular values below R_B's, and R_B has kept
    # singular values below sqrt(rtol) sigma_max (the case the old rule always flagged).
    f = knn(80, 3, 3, seed, squeeze)
    dense = f.analyze(RESOLVABLE["rtol"], method="dense")
    sparse = analyze_sparse(f, **RESOLVABLE)
    assert sparse.laplacian_rank < sparse.rigidity_rank
    assert any("sparse angle test" in n for n in sparse.notes), sparse.notes
    if not dense.ambiguous:
        # Where the dense path decides, the sparse path decides the same (seeds 0 and 4 unsqueezed).
        assert sparse.persistent is dense.persistent
        if squeeze == 1.0:
            assert not sparse.ambiguous
            assert (sparse.rigidity_rank, sparse.laplacian_rank) == (dense.rigidity_rank, dense.laplacian_rank)
    if not sparse.ambiguous:
        assert sparse.persistent is dense.persistent


def test_unsqueezed_knn_digraphs_are_decided():
    decided = [not analyze_sparse(knn(80, 3, 3, seed), **RESOLVABLE).ambiguous for seed in range(5)]
    assert sum(decided) >= 4, decided


def test_default_cut_stays_right_or_flagged():
    # At the default cut 1e-10 the bound (rounding allowance 1e-13 sigma_max) cannot reach
    # rtol / window = 1e-12: the verdict stays flagged rather than guessed.
    f = knn(80, 3, 3, 0)
    sparse = analyze_sparse(f)
    assert sparse.persistent is False or sparse.ambiguous
