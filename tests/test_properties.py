"""Property tests: the Rust core against the numpy reference and against the paper's theorems."""

import warnings
from fractions import Fraction

import bearingrs as br
import numpy as np
import pytest
from bearingrs import reference as ref
from hypothesis import assume, given
from hypothesis import strategies as st
from strategies import directed_edges, formations


def build(p, edges, undirected):
    return br.Formation.undirected(p, edges) if undirected else br.Formation(p, edges)


def quiet_analyze(f, rtol=None):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", br.AmbiguousRankWarning)
        return f.analyze(rtol)


@given(formations())
def test_matrices_match_reference(case):
    p, edges, undirected = case
    f = build(p, edges, undirected)
    e = directed_edges(edges, undirected)
    np.testing.assert_array_equal(f.edges, e)
    np.testing.assert_allclose(f.edge_vectors(), ref.edge_vectors(p, e), rtol=0, atol=1e-15 * np.abs(p).max())
    if len(e):
        np.testing.assert_allclose(f.bearings(), ref.bearings(p, e), rtol=0, atol=1e-14)
    np.testing.assert_array_equal(f.incidence().toarray(), ref.incidence(f.n, e))
    rb = ref.rigidity_matrix(p, e)
    np.testing.assert_allclose(
        f.rigidity_matrix().toarray(), rb, rtol=0, atol=1e-13 * max(1.0, np.abs(rb).max(initial=0))
    )
    np.testing.assert_allclose(f.bearing_laplacian().toarray(), ref.bearing_laplacian(p, e), rtol=0, atol=1e-14)


@given(formations())
def test_ranks_and_verdicts_match_reference(case):
    p, edges, undirected = case
    f = build(p, edges, undirected)
    a = quiet_analyze(f)
    assume(not a.ambiguous)
    e = directed_edges(edges, undirected)
    assert a.rigidity_rank == ref.numerical_rank(ref.rigidity_matrix(p, e))
    assert a.infinitesimally_rigid == ref.is_infinitesimally_rigid(p, e)
    if undirected:
        # L_B symmetric PSD with Null(L_B) = Null(R_B): rank L_B = rank R_B by theory (its own
        # singular values are squares of R~'s and may fall below the cut).
        assert a.persistent and a.laplacian_rank == a.rigidity_rank
    else:
        assert a.laplacian_rank == ref.numerical_rank(ref.bearing_laplacian(p, e))
        assert a.persistent == ref.is_persistent(p, e)
    np.testing.assert_allclose(
        a.rigidity.singular_values,
        ref.singular_values(ref.rigidity_matrix(p, e))[: len(a.rigidity.singular_values)],
        rtol=1e-9,
        atol=1e-12 * a.rigidity.singular_values.max(initial=1.0),
    )


@given(formations(max_n=12))
def test_rigidity_matrix_is_jacobian_of_bearing_function(case):
    # Lemma 1(a): R_B = dF_B/dp, checked by central differences.
    p, edges, undirected = case
    f = build(p, edges, undirected)
    assume(f.m > 0)
    e = f.edges
    scale = np.abs(p).max()
    h = 1e-6 * scale
    jac = np.empty((f.m * f.d, f.n * f.d))
    flat = p.reshape(-1)
    for c in range(flat.size):
        up, down = flat.copy(), flat.copy()
        up[c] += h
        down[c] -= h
        jac[:, c] = (ref.bearings(up.reshape(p.shape), e) - ref.bearings(down.reshape(p.shape), e)).reshape(-1) / (
            2 * h
        )
    rb = f.rigidity_matrix().toarray()
    # Central differences: error O(h^2 |F'''|) ~ (h / |e|)^2 / |e|, relative to |R_B| ~ 1 / |e|.
    shortest = f.edge_lengths().min()
    assume(shortest > 1e-2 * scale)
    np.testing.assert_allclose(jac, rb, rtol=0, atol=1e-4 * np.abs(rb).max())


@given(formations())
def test_null_space_chain_theorem_3(case):
    # span{1 ⊗ I_d, p} ⊆ Null(R_B) ⊆ Null(L_B) (Lemma 1(b), Theorem 3).
    p, edges, undirected = case
    f = build(p, edges, undirected)
    a = quiet_analyze(f)
    rb, lb = f.rigidity_matrix(), f.bearing_laplacian()
    assert np.abs(rb @ a.trivial_motions).max(initial=0) <= 1e-12 * max(1.0, np.abs(rb.toarray()).max(initial=0))
    assert np.abs(lb @ a.rigidity_null_space).max(initial=0) <= 1e-9
    assert a.rigidity.nullity >= a.trivial_motions.shape[1] == f.d + 1
    assert a.laplacian.nullity >= a.rigidity.nullity or a.ambiguous


@given(formations(undirected=True))
def test_undirected_laplacian_is_symmetric_psd_with_null_rb(case):
    # Theorem 2 of the paper (Section IV): L_B = R~^T R~, symmetric PSD, Null(L_B) = Null(R_B).
    p, edges, _ = case
    f = br.Formation.undirected(p, edges)
    lb = f.bearing_laplacian().toarray()
    np.testing.assert_allclose(lb, lb.T, rtol=0, atol=1e-15)
    assert np.linalg.eigvalsh(lb).min() >= -1e-12
    a = quiet_analyze(f)
    assume(not a.ambiguous)
    assert a.persistent and a.laplacian_rank == a.rigidity_rank
    basis = a.laplacian_null_space
    np.testing.assert_allclose(basis @ (basis.T @ a.rigidity_null_space), a.rigidity_null_space, atol=1e-9)


@given(formations(dims=(2, 3)), st.floats(-5, 5), st.floats(0.1, 10), st.integers(0, 2**32 - 1))
def test_invariance_under_similarity_transforms(case, shift, scale, seed):
    p, edges, undirected = case
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(p.shape[1], p.shape[1])))
    moved = scale * p @ q.T + shift
    f, g = build(p, edges, undirected), build(moved, edges, undirected)
    n = f.n
    big_q = np.kron(np.eye(n), q)
    # L_B is scale-free and rotates as (I ⊗ Q) L_B (I ⊗ Q)^T; R_B scales as 1/s.
    np.testing.assert_allclose(
        g.bearing_laplacian().toarray(), big_q @ f.bearing_laplacian().toarray() @ big_q.T, atol=1e-9
    )
    big_qm = np.kron(np.eye(f.m), q)
    np.testing.assert_allclose(
        scale * g.rigidity_matrix().toarray(),
        big_qm @ f.rigidity_matrix().toarray() @ big_q.T,
        atol=1e-7 * max(1.0, np.abs(f.rigidity_matrix().toarray()).max(initial=0)),
    )
    a, b = quiet_analyze(f), quiet_analyze(g)
    assume(not (a.ambiguous or b.ambiguous))
    assert (a.rigidity_rank, a.laplacian_rank, a.persistent) == (b.rigidity_rank, b.laplacian_rank, b.persistent)
    assert f.is_bearing_equivalent(scale * p + shift)


@st.composite
def proposition_1_formations(draw):
    n = draw(st.integers(3, 25))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    p = rng.normal(size=(n, 2))
    edges = []
    for i in range(n):
        k = int(rng.integers(0, 3))
        others = [j for j in range(n) if j != i]
        edges += [(i, int(j)) for j in rng.choice(others, size=k, replace=False)]
    return p, np.array(edges, dtype=np.int64).reshape(-1, 2)


@given(proposition_1_formations())
def test_proposition_1_implies_persistence(case):
    p, edges = case
    f = br.Formation(p, edges)
    assume(f.satisfies_proposition_1(collinear_tol=1e-3))
    a = quiet_analyze(f)
    assume(not a.ambiguous)
    assert a.persistent
    assert ref.satisfies_proposition_1(p, edges, 1e-3)


def exact_rank(rows):
    """Rank over Q by fraction-exact Gaussian elimination."""
    m = [list(r) for r in rows]
    rank, cols = 0, len(m[0]) if m else 0
    for c in range(cols):
        pivot = next((r for r in range(rank, len(m)) if m[r][c] != 0), None)
        if pivot is None:
            continue
        m[rank], m[pivot] = m[pivot], m[rank]
        for r in range(len(m)):
            if r != rank and m[r][c] != 0:
                factor = m[r][c] / m[rank][c]
                m[r] = [a - factor * b for a, b in zip(m[r], m[rank])]
        rank += 1
    return rank


def exact_laplacian_and_scaled_rigidity(p, edges):
    """L_B and |e|^2 R~ (same row space as R_B) over Q, for integer positions."""
    n, d = len(p), len(p[0])
    lb = [[Fraction(0)] * (d * n) for _ in range(d * n)]
    rows = []
    for i, j in edges:
        e = [Fraction(p[j][a] - p[i][a]) for a in range(d)]
        ee = sum(x * x for x in e)
        proj = [[(1 if a == b else 0) - e[a] * e[b] / ee for b in range(d)] for a in range(d)]
        for a in range(d):
            row = [Fraction(0)] * (d * n)
            for b in range(d):
                lb[d * i + a][d * i + b] += proj[a][b]
                lb[d * i + a][d * j + b] -= proj[a][b]
                row[d * i + b] -= ee * proj[a][b]
                row[d * j + b] += ee * proj[a][b]
            rows.append(row)
    return lb, rows


@given(formations(dims=(2, 3), max_n=6, integer=True))
def test_ranks_agree_with_exact_rational_arithmetic(case):
    p, edges, undirected = case
    f = build(p, edges, undirected)
    e = f.edges.tolist()
    pi = [[int(v) for v in row] for row in p]
    lb, rows = exact_laplacian_and_scaled_rigidity(pi, e)
    a = quiet_analyze(f)
    assert a.laplacian_rank == exact_rank(lb)
    assert a.rigidity_rank == (exact_rank(rows) if rows else 0)
    assert not a.ambiguous


def test_near_degenerate_formation_is_flagged():
    # A triangle whose third agent is 1e-11 off the line through the other two: the rigidity
    # rank depends on a singular value near the cut, and the analysis says so.
    p = [[0.0, 0.0], [1.0, 0.0], [0.5, 2e-11]]
    f = br.Formation.undirected(p, [(0, 1), (1, 2), (2, 0)])
    with pytest.warns(br.AmbiguousRankWarning):
        a = f.analyze()
    assert a.ambiguous and a.notes
    # A tolerance chosen away from that singular value gives a clear answer.
    clear = quiet_analyze(f, rtol=1e-14)
    assert clear.infinitesimally_rigid
