"""Sparse verdicts (bearingrs.sparse) against SVDs of the same matrices and the dense path."""

import json
import sys
from pathlib import Path

import bearingrs as br
import numpy as np
import pytest
import scipy.sparse as sp
from bearingrs import _core
from bearingrs.sparse import (
    CERTIFY_FRACTION,
    SPARSE_MIN_RTOL,
    analyze_sparse,
    count_eigenvalues_below,
)
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial import cKDTree
from strategies import outputs_on_threads

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benches"))
from workloads import lattice  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::bearingrs.AmbiguousRankWarning")

#: A cut the counts resolve directly (the window [1e-7, 1e-5] sigma_max).
RESOLVABLE = {"rtol": 1e-6, "window": 10.0}


def knn(n, d, k, seed):
    rng = np.random.default_rng(seed)
    p = rng.random((n, d))
    _, idx = cKDTree(p).query(p, k + 1)
    edges = np.column_stack([np.repeat(np.arange(n), k), idx[:, 1:].ravel()])
    return br.Formation(p, edges)


def svd_of_counted_matrices(f):
    """Singular values of R_B (truncated to its (d - 1) m x dn rank structure) and of L_B,
    descending: the matrices both paths decide."""
    s_r = np.linalg.svd(f.rigidity_matrix().toarray(), compute_uv=False)[: min((f.d - 1) * f.m, f.d * f.n)]
    s_l = np.linalg.svd(f.bearing_laplacian().toarray(), compute_uv=False)
    return s_r, s_l


def check_counts(f, a):
    """Window counts are exactly the numbers of SVD singular values below the shifts used."""
    s_r, s_l = svd_of_counted_matrices(f)
    for dec, s in [(a.rigidity, s_r), (a.laplacian, s_l)]:
        if dec is None or (a.undirected and dec is a.laplacian):
            continue
        if dec.sigma_max == 0.0:  # zero matrix: every singular value is 0, rank 0
            assert np.all(s == 0.0) and dec.rank == 0 and dec.below_lower == dec.below_upper == len(s)
            continue
        assert dec.certified, dec.describe()
        # Failed attempts are listed too below the resolution, or above an uncertified upper end
        # (which then moved up to the first certified count, beyond the window's nominal end).
        if dec.resolution is None and not dec.upper_moved:
            assert max(dec.backward_error_ratios, default=0.0) <= CERTIFY_FRACTION
        assert dec.below_lower == int(np.sum(s < dec.lower_shift)), dec.describe()
        assert dec.below_upper == int(np.sum(s < dec.upper_shift)), dec.describe()
        if len(s):
            assert s[0] * (1 - 1e-3) < dec.sigma_max <= s[0] * (1 + 1e-12)


def agree(f, **options):
    """Counts always exact; verdicts equal to the dense path's when neither is ambiguous
    (default options: the default cut 1e-10; RESOLVABLE: cut 1e-6, window 10)."""
    sparse = analyze_sparse(f, **options)
    check_counts(f, sparse)
    dense = f.analyze(options.get("rtol"), method="dense")
    if dense.ambiguous or sparse.ambiguous:
        return None
    assert sparse.rigidity_rank == dense.rigidity_rank
    assert sparse.laplacian_rank == dense.laplacian_rank
    assert sparse.infinitesimally_rigid == dense.infinitesimally_rigid
    assert sparse.persistent == dense.persistent
    return sparse


@pytest.mark.parametrize("name", ["fig1a", "fig1b", "fig4a", "fig4b", "fig5a", "fig5b"])
def test_paper_examples_match_dense(name):
    assert agree(br.examples.paper(name), **RESOLVABLE) is not None
    agree(br.examples.paper(name))


def test_fig5a_rigidity_eigenvalue_against_numpy():
    f = br.examples.paper("fig5a")
    rt = np.repeat(f.edge_lengths(), 2)[:, None] * f.rigidity_matrix().toarray()
    ev = np.linalg.eigvalsh(rt.T @ rt)
    a = analyze_sparse(f)
    assert a.rigidity_eigenvalue == pytest.approx(ev[3] / ev[-1], rel=1e-3)
    assert a.rigidity_eigenvalues.lambda_max == pytest.approx(ev[-1], rel=1e-3)


@pytest.mark.parametrize("n,d,k,seed", [(120, 3, 4, 2), (150, 3, 3, 1), (150, 2, 3, 5)])
def test_knn_digraphs_counts_exact_and_verdicts_agree(n, d, k, seed):
    # Non-rigid and non-persistent formations with many extra null vectors of L_B.
    agree(knn(n, d, k, seed), **RESOLVABLE)
    agree(knn(n, d, k, seed))


def test_many_extra_null_vectors_counted():
    # 3-NN digraph in R^3: dozens of null vectors of L_B beyond those of R_B, counted exactly.
    f = knn(200, 3, 3, 2)
    sparse = analyze_sparse(f, **RESOLVABLE)
    check_counts(f, sparse)
    assert sparse.laplacian.nullity - sparse.rigidity.nullity >= 20
    assert not sparse.infinitesimally_rigid
    dense = f.analyze(1e-6, method="dense")
    assert not dense.ambiguous and dense.persistent is False
    # R_B has kept singular values below sqrt(rtol) sigma_max, so the drop of L_B could be a
    # product of two small factors (issue 14); the sparse angle test (rust/src/sparse_persistence.rs)
    # certifies the 29 extra directions as intersections of range(R_B) with K: the dense verdict.
    assert not sparse.ambiguous and sparse.persistent is False
    assert (sparse.rigidity_rank, sparse.laplacian_rank) == (dense.rigidity_rank, dense.laplacian_rank)
    assert any("sparse angle test" in n for n in sparse.notes)


def test_lattice_is_rigid_with_eigenvalue():
    p, e = lattice(125, 3)
    f = br.Formation(p, e)
    a = agree(f, **RESOLVABLE)
    assert a is not None and a.infinitesimally_rigid
    rt = np.repeat(f.edge_lengths(), 3)[:, None] * f.rigidity_matrix().toarray()
    ev = np.linalg.eigvalsh(rt.T @ rt)
    assert a.rigidity_eigenvalue == pytest.approx(ev[4] / ev[-1], rel=1e-3)


@pytest.mark.parametrize("seed", [11, 12])
def test_near_the_size_threshold(seed):
    # R_B is 4800 x 1200 = 5.8e6 entries, near the dense limit of 9e6: both paths run. L_B is the
    # same matrix in both paths, so its counts are checked against the dense singular values.
    f = knn(400, 3, 4, seed)
    assert 0.5 * _core.DENSE_ENTRY_LIMIT < (f.d * f.m) * (f.d * f.n) <= _core.DENSE_ENTRY_LIMIT
    assert br.sparse.dense_path_fits(f) and not br.sparse.dense_path_fits(knn(600, 3, 4, seed))
    sparse, dense = analyze_sparse(f, **RESOLVABLE), f.analyze(method="dense")
    lap, s = sparse.laplacian, dense.laplacian.singular_values
    assert lap.certified and sparse.rigidity.certified and not dense.ambiguous
    assert (lap.below_lower, lap.below_upper) == (np.sum(s < lap.lower_shift), np.sum(s < lap.upper_shift))
    if seed == 11:
        # Three singular values of L_B lie in [1e-7, 1e-5] sigma_max: flagged, with both counts;
        # the dense nullity (cut 1e-10) lies between them.
        assert sparse.ambiguous and lap.below_upper - lap.below_lower == 3
        assert lap.below_lower <= dense.laplacian.nullity <= lap.below_upper
    else:
        assert not sparse.ambiguous
        assert (sparse.rigidity_rank, sparse.laplacian_rank) == (dense.rigidity_rank, dense.laplacian_rank)
        assert (sparse.infinitesimally_rigid, sparse.persistent) == (True, False)


def test_near_cut_singular_value_is_ambiguous_with_both_counts():
    # A triangle with one agent 2e-6 off the line of the others: a singular value of R_B inside
    # the window [1e-7, 1e-5] sigma_max.
    f = br.Formation(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 2e-6]]), np.array([[0, 1], [1, 2], [0, 2]]))
    with pytest.warns(br.AmbiguousRankWarning):
        a = analyze_sparse(f, **RESOLVABLE)
    check_counts(f, a)
    assert a.rigidity.ambiguous and a.ambiguous
    assert a.rigidity.below_upper == a.rigidity.below_lower + 1
    assert a.rigidity.below_cut is not None
    assert a.rigidity_eigenvalue is None


@given(seed=st.integers(0, 10_000), n=st.integers(3, 30), d=st.integers(2, 3), prob=st.floats(0.05, 0.5))
def test_random_digraphs_counts_exact(seed, n, d, prob):
    rng = np.random.default_rng(seed)
    p = rng.standard_normal((n, d))
    mask = rng.random((n, n)) < prob
    np.fill_diagonal(mask, False)
    agree(br.Formation(p, np.argwhere(mask)), **RESOLVABLE)


def test_moved_upper_end_is_flagged_and_its_count_is_exact():
    # A digraph found by search (seed 713, the only one of 4000 seeds): the count at the
    # window's upper end is not certified, so the first certified count above it bounds the window.
    # It hangs on the counts' last bits: those are the same on any thread count (the scatter
    # products have a fixed number of parts), but a change of the arithmetic can need a new search.
    rng = np.random.default_rng(713)
    n, d = int(rng.integers(4, 14)), int(rng.integers(2, 4))
    p = rng.standard_normal((n, d))
    edges = np.array([(i, j) for i in range(n) for j in range(n) if i != j and rng.random() < 0.35])
    f = br.Formation(p, edges)
    a = analyze_sparse(f)
    dec = a.laplacian
    assert dec.upper_moved, dec.describe()
    assert dec.upper_shift > 1.2 * dec.tolerance * dec.window
    # The uncertified attempt at the nominal upper end is listed with the others.
    assert max(dec.backward_error_ratios) > CERTIFY_FRACTION
    check_counts(f, a)
    assert not a.rigidity.upper_moved


def test_evidence_is_the_same_on_any_number_of_threads(tmp_path):
    # Large enough for the parallel paths (J(L_B) has 24 000 unknowns: chunked dot products, the
    # scatter products' parts). The counts' evidence, ratios and shifts included, must be the
    # same bits with 1 and with 3 threads (before: the last bits followed the threads). Not the
    # refinement's: its dense QR and SVD (faer, split by the thread count) move rounding-level
    # singular values (~1e-13 here) and the bound built on them in the last digits.
    script = (
        "import json, sys, warnings, numpy as np, bearingrs as br\n"
        "from scipy.spatial import cKDTree\n"
        "from bearingrs.sparse import analyze_sparse\n"
        "rng = np.random.default_rng(5); p = rng.random((6000, 2))\n"
        "_, idx = cKDTree(p).query(p, 5)\n"
        "f = br.Formation(p, np.column_stack([np.repeat(np.arange(6000), 4), idx[:, 1:].ravel()]))\n"
        "warnings.simplefilter('ignore')\n"
        "a = analyze_sparse(f, eigenvalue=False)\n"
        "refined = ('refined_singular_values', 'refined_upper_bound', 'refined_distance_bound')\n"
        "out = {k: {f: v for f, v in getattr(a, k).to_dict().items() if f not in refined}\n"
        "       for k in ('rigidity', 'laplacian')}\n"
        "out['ratios'] = [float(r).hex() for k in ('rigidity', 'laplacian')\n"
        "                 for r in getattr(a, k).backward_error_ratios]\n"
        "out['sigma_max'] = [getattr(a, k).sigma_max.hex() for k in ('rigidity', 'laplacian')]\n"
        "json.dump(out, open(sys.argv[1], 'w'), default=str)\n"
    )
    outs = [json.loads(out.read_text()) for out in outputs_on_threads(script, tmp_path)]
    assert outs[0]["ratios"], outs[0]
    assert outs[0] == outs[1]


def test_rigidity_only_and_result_fields():
    a = analyze_sparse(br.examples.paper("fig4a"), persistence=False, eigenvalue=False)
    assert a.laplacian is None and a.persistent is None and a.infinitesimally_rigid
    assert a.rigidity_eigenvalue is None
    assert a.rigidity_null_space.shape == (8, 3) and a.laplacian_null_space is None
    assert "persistence not computed" in a.null_space_reason
    d = a.to_dict()
    assert d["rigidity_rank"] == 5 and d["rigidity"]["route"] == "gram"
    assert "sparse path" in a.summary()
    b = analyze_sparse(br.examples.paper("fig4a"), rtol=1e-5, window=100)
    assert b.laplacian.route == "jordan_wielandt" and b.laplacian.window == 100
    assert b.laplacian.lower_shift == pytest.approx(1e-7 * b.laplacian.sigma_max, rel=0.11)


def test_rejects_bad_input():
    f = br.examples.paper("fig4a")
    for kwargs in [{"rtol": 0.0}, {"rtol": float("nan")}, {"rtol": 0.5}, {"window": 1.0}, {"window": 1e5}]:
        with pytest.raises(br.ParameterError):
            analyze_sparse(f, **kwargs)
    # Any rtol in (0, 1) is valid (one meaning on both paths), even below what the counts resolve.
    assert analyze_sparse(f, rtol=SPARSE_MIN_RTOL / 1000).infinitesimally_rigid
    with pytest.raises(TypeError):
        analyze_sparse("not a formation")


def test_inertia_of_path_laplacian_closed_form():
    n = 200
    a = sp.diags([np.full(n - 1, -1.0), np.full(n, 2.0), np.full(n - 1, -1.0)], [-1, 0, 1])
    eig = 2 - 2 * np.cos(np.arange(1, n + 1) * np.pi / (n + 1))
    for shift in [1e-5, 0.3, 1.7, 3.2, 3.9999]:
        c = count_eigenvalues_below(a, shift)
        assert isinstance(c, br.sparse.ShiftedInertia)
        assert c.negative == int(np.sum(eig < shift))
        assert c.negative + c.positive == n and c.zero == 0
        assert c.backward_error < 1e-12
        assert c.to_dict()["negative"] == c.negative


def test_inertia_of_jordan_wielandt_counts_singular_values():
    rng = np.random.default_rng(3)
    b = sp.random_array((40, 30), density=0.1, random_state=rng).toarray()
    b[:, :3] = 0.0  # three exact null vectors
    s = np.linalg.svd(b, compute_uv=False)
    j = sp.bmat([[None, sp.csr_array(b.T)], [sp.csr_array(b), None]])
    for c in [1e-3, 0.05, 0.3]:
        if np.min(np.abs(s - c)) < 1e-6:
            continue
        got = count_eigenvalues_below(j, c)
        assert got.backward_error <= CERTIFY_FRACTION * c
        # eig(J) < c: the 30 -sigma_i, the 10 structural zeros, and the sigma_i below c.
        assert got.negative - 40 == int(np.sum(s < c))


@given(seed=st.integers(0, 10_000), n=st.integers(2, 40), shift=st.floats(-2.0, 2.0))
def test_inertia_matches_numpy_eigenvalues(seed, n, shift):
    rng = np.random.default_rng(seed)
    a = np.where(rng.random((n, n)) < 0.2, rng.standard_normal((n, n)), 0.0)
    a = a + a.T + np.diag(rng.standard_normal(n))
    ev = np.linalg.eigvalsh(a)
    if np.min(np.abs(ev - shift)) < 1e-6:
        return
    try:
        c = count_eigenvalues_below(sp.csr_array(a), shift)
    except br.NumericalError:
        return  # an exactly zero pivot: reported, never a count
    if c.backward_error <= CERTIFY_FRACTION * np.min(np.abs(ev - shift)):
        assert c.negative == int(np.sum(ev < shift))


def test_inertia_rejects_bad_input():
    with pytest.raises(br.ParameterError):
        count_eigenvalues_below(sp.csr_array(np.array([[1.0, 2.0], [0.0, 1.0]])), 0.0)
    with pytest.raises(br.ParameterError):
        count_eigenvalues_below(sp.csr_array(np.ones((2, 3))), 0.0)
    with pytest.raises(br.ParameterError):
        count_eigenvalues_below(sp.eye(3), float("inf"))


def test_orderings_are_reported_and_do_not_change_verdicts():
    f = br.examples.paper("fig4b")
    results = {o: analyze_sparse(f, ordering=o) for o in ("auto", "nested_dissection", "metis", "amd")}
    verdicts = {(a.rigidity_rank, a.laplacian_rank, a.infinitesimally_rigid, a.persistent) for a in results.values()}
    assert len(verdicts) == 1
    amd, nd = results["amd"].orderings, results["nested_dissection"].orderings
    assert (amd[0].matrix, amd[0].ordering) == ("M", "AMD")
    assert (nd[1].matrix, nd[1].ordering) == ("J(L_B)", "nested dissection")
    assert [o.ordering for o in results["metis"].orderings] == ["METIS nested dissection"] * 2
    assert all("multiply-adds" in str(o) and o.flops > 0 for o in results["auto"].orderings)
    assert results["auto"].to_dict()["orderings"] == [str(o) for o in results["auto"].orderings]
    with pytest.raises(br.ParameterError, match="ordering"):
        analyze_sparse(f, ordering="colamd")
