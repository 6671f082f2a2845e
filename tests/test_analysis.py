"""One analysis result (`bearingrs.Analysis`) on both paths: typed evidence, one meaning of rtol,
the auto choice, the dense a-posteriori SVD check, undirected formations, scale invariance."""

import json
import subprocess
import sys
import warnings

import bearingrs as br
import numpy as np
import pytest
from bearingrs import _core
from bearingrs import reference as ref
from bearingrs.cli import main
from hypothesis import given
from scipy.spatial import cKDTree
from strategies import formations


def build(case):
    p, edges, undirected = case
    return br.Formation.undirected(p, edges) if undirected else br.Formation(p, edges)


SQUARE = [[-1, 1], [1, 1], [1, -1], [-1, -1]]
FIG4A = [(0, 3), (0, 1), (1, 2), (2, 3), (1, 3)]

pytestmark = pytest.mark.filterwarnings("ignore::bearingrs.AmbiguousRankWarning")


def knn(n, d, k, seed):
    rng = np.random.default_rng(seed)
    p = rng.random((n, d))
    _, idx = cKDTree(p).query(p, k + 1)
    edges = np.column_stack([np.repeat(np.arange(n), k), idx[:, 1:].ravel()])
    return br.Formation(p, edges)


def distance_to_span(basis, v):
    v = np.asarray(v, dtype=float)
    coeffs, *_ = np.linalg.lstsq(basis, v, rcond=None)
    return float(np.linalg.norm(basis @ coeffs - v))


# --- the typed results ---------------------------------------------------------------------------


def test_rank_decision_is_a_frozen_rust_type_with_the_old_attributes():
    a = br.examples.paper("fig5a").analyze()
    r = a.rigidity
    assert type(r) is br.RankDecision is _core.RankDecision
    assert isinstance(r.singular_values, np.ndarray) and r.singular_values.shape == (8,)
    assert r.shape == (10, 8) and r.rank == 5 and r.nullity == 3
    assert r.rtol == br.DEFAULT_RTOL and r.tolerance == pytest.approx(r.rtol * r.singular_values[0])
    assert r.smallest_kept == r.singular_values[4] and r.largest_dropped == r.singular_values[5]
    assert r.gap == pytest.approx(r.smallest_kept / r.largest_dropped)
    assert r.ambiguous is False
    assert "rank 5 of 10x8" in r.describe()
    d = r.to_dict()
    assert d["rank"] == 5 and d["shape"] == [10, 8] and len(d["singular_values"]) == 8
    json.dumps(d)
    with pytest.raises(AttributeError):
        r.rank = 3
    assert repr(r).startswith("RankDecision(rank=5, shape=(10, 8)") and len(repr(r)) < 120
    assert r == br.examples.paper("fig5a").analyze().rigidity
    assert r != a.laplacian and r != "x" and (r == None) is False  # noqa: E711 (== with None must not raise)


def test_one_analysis_type_on_both_paths():
    f = br.examples.paper("fig5a")
    # rtol 1e-6, window 10: a cut the sparse counts resolve (the extra null vector of L_B is an
    # exact zero, which at the default 1e-10 the counts cannot place: see the sparse tests).
    dense, sparse = f.analyze(1e-6, method="dense"), f.analyze(1e-6, method="sparse", window=10)
    assert type(dense) is type(sparse) is br.Analysis is _core.Analysis
    assert type(br.analyze_sparse(f)) is br.Analysis
    assert (dense.method, sparse.method) == ("dense", "sparse")
    for a in (dense, sparse):
        assert (a.n, a.d, a.m, a.rigidity_rank, a.laplacian_rank) == (4, 2, 5, 5, 4)
        assert a.infinitesimally_rigid and a.persistent is False and not a.ambiguous
        assert a.rigidity.rtol == a.laplacian.rtol == 1e-6
        assert a.stability is None and a.exact is None and a.certified is False
        assert a.trivial_motions.shape == (8, 3)
        json.dumps(a.to_dict())
        assert "infinitesimally bearing rigid: True" in a.summary()
        assert len(repr(a)) < 250 and "\n" not in repr(a)
    assert isinstance(sparse.rigidity, br.analysis.InertiaDecision)
    assert dense.rigidity_null_space.shape == (8, 3) and dense.null_space_reason is None
    # The sparse rigidity decision rests on the trivial motions: they are its null space; L_B's
    # four null vectors are counted at this resolvable cut, not computed.
    np.testing.assert_allclose(sparse.rigidity_null_space, sparse.trivial_motions)
    assert sparse.laplacian_null_space is None and "sparse" in sparse.null_space_reason
    assert all(isinstance(o, _core.OrderingChoice) for o in sparse.orderings)
    assert dense.orderings == () and dense.kappa is None


def test_analysis_equality_never_raises():
    f = br.examples.paper("fig4a")
    a, b = f.analyze(), f.analyze()
    assert a == b and a == b
    assert a != f.analyze(method="sparse")
    assert a != 3 and a != None  # noqa: E711
    s1, s2 = f.analyze(stability=True), f.analyze(stability=True)
    assert isinstance(s1 == s2, bool)  # stability reports hold numpy arrays: == must not raise
    assert s1 != a


def test_null_spaces_are_read_only():
    a = br.examples.paper("fig4a").analyze()
    with pytest.raises(ValueError):
        a.rigidity_null_space[0, 0] = 1.0


def test_stability_only_when_asked():
    f = br.examples.paper("fig4a")
    assert f.analyze().stability is None
    s = f.analyze(stability=True)
    assert s.stability is not None and s.stability.stable is True
    assert "stable" in s.summary()


def test_exact_ranks_without_stability():
    f = br.examples.paper("fig5a")
    a = f.analyze(exact=True)
    assert a.certified and a.exact is not None and a.stability is None
    assert (a.infinitesimally_rigid, a.persistent) == (True, False)
    b = f.analyze(exact=True, stability=True)
    assert b.certified and b.stability is not None


def test_parameter_mistakes_raise_parameter_error():
    f = br.examples.paper("fig4a")
    for kwargs in [
        {"rtol": 0.0},
        {"rtol": 1.5},
        {"rtol": float("nan")},
        {"method": "svd"},
        {"ordering": "colamd"},
        {"window": 1.0},
        {"rtol": 0.1, "window": 100.0},
    ]:
        with pytest.raises(br.ParameterError):
            f.analyze(**kwargs)
    with pytest.raises(br.ParameterError):
        br.analyze_sparse(f, window=0.5)
    with pytest.raises(br.ParameterError):
        br.analyze_sparse(f, ordering="x")


# --- one meaning of rtol, no surprises at 1400 agents --------------------------------------------


@pytest.fixture(scope="module")
def knn1400():
    return knn(1400, 2, 5, 3)


def test_large_formation_same_type_same_default_rtol(knn1400):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", br.AmbiguousRankWarning)
        a = knn1400.analyze()
        b = knn1400.analyze(rtol=br.DEFAULT_RTOL)
    assert type(a) is br.Analysis and a.rigidity.rtol == br.DEFAULT_RTOL
    assert a.method == "sparse"  # R_B (2 * 7000 x 2800) does not fit the dense limit
    assert (a.rigidity_rank, a.laplacian_rank) == (b.rigidity_rank, b.laplacian_rank)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_rtol_1e8_never_raises_on_knn_1400(seed):
    f = knn(1400, 2, 5, seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", br.AmbiguousRankWarning)
        a = f.analyze(rtol=1e-8)
    assert a.rigidity.rtol == 1e-8 and a.laplacian.rtol == 1e-8


def test_cli_analyze_large_formation_rtol_1e8_no_traceback(tmp_path, knn1400, capsys):
    path = tmp_path / "f.json"
    path.write_text(json.dumps({"positions": knn1400.positions.tolist(), "edges": knn1400.edges.tolist()}))
    assert main(["analyze", str(path), "--rtol", "1e-8", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["method"] == "sparse" and out["rigidity"]["rtol"] == 1e-8
    assert main(["analyze", str(path), "--rtol", "-1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bearingrs: error: rtol must be in (0, 1)") and err.count("\n") == 1


def test_cli_subprocess_has_no_traceback(tmp_path):
    path = tmp_path / "f.json"
    path.write_text(json.dumps({"positions": SQUARE, "edges": FIG4A}))
    r = subprocess.run(
        [sys.executable, "-m", "bearingrs", "analyze", str(path), "--rtol", "2"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr and r.stderr.count("\n") == 1


@pytest.mark.parametrize("scale", [1e200, 1e-200, 1.0])
def test_scaled_fig4a_same_verdicts_on_both_paths(scale):
    f = br.Formation(np.array(SQUARE, dtype=float) * scale, FIG4A)
    for method in ("dense", "sparse"):
        a = f.analyze(method=method)
        assert (a.rigidity_rank, a.laplacian_rank) == (5, 5), (method, a.summary())
        assert a.infinitesimally_rigid and a.persistent and not a.ambiguous, a.summary()


def test_sparse_decision_rests_on_known_null_vectors_when_the_window_is_unresolvable():
    # Default rtol 1e-10: window [1e-12, 1e-8] sigma_max, below what the factorizations certify.
    a = knn(300, 2, 5, 1).analyze(method="sparse")
    r = a.rigidity
    assert r.resolution is not None and r.resolution > r.tolerance / r.window
    assert r.known_null == 3 and r.certified
    if not r.ambiguous:
        assert r.below_lower == r.known_null and a.infinitesimally_rigid


def test_sparse_near_cut_value_is_ambiguous_not_silently_decided():
    # A triangle with one agent almost on the line: R_B has a singular value ~1e-6 sigma_max;
    # with rtol 1e-6 it is inside the window on both paths.
    f = br.Formation([[0, 0], [1, 0], [2, 2e-6]], [(0, 1), (1, 2), (0, 2)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", br.AmbiguousRankWarning)
        for method in ("dense", "sparse"):
            assert f.analyze(rtol=1e-6, method=method).rigidity.ambiguous, method


@given(formations(max_n=12))
def test_dense_and_sparse_agree_where_both_are_unambiguous(case):
    f = build(case)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", br.AmbiguousRankWarning)
        d, s = f.analyze(method="dense"), f.analyze(method="sparse")
    if d.ambiguous or s.ambiguous:
        return
    assert (d.rigidity_rank, d.laplacian_rank) == (s.rigidity_rank, s.laplacian_rank)
    assert (d.infinitesimally_rigid, d.persistent) == (s.infinitesimally_rigid, s.persistent)


@given(formations(max_n=10))
def test_dense_ranks_match_the_numpy_reference(case):
    f = build(case)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", br.AmbiguousRankWarning)
        a = f.analyze(method="dense")
    if a.ambiguous:
        return
    p, e = f.positions, f.edges
    assert a.rigidity_rank == ref.numerical_rank(ref.rigidity_matrix(p, e))
    if not f.is_undirected:
        assert a.laplacian_rank == ref.numerical_rank(ref.bearing_laplacian(p, e))
    assert np.linalg.norm(f.rigidity_matrix() @ a.rigidity_null_space) <= 1e-9 * max(
        1.0, a.rigidity.singular_values.max(initial=0.0)
    )


# --- undirected formations ------------------------------------------------------------------------


@given(formations(max_n=14, undirected=True))
def test_undirected_formations_are_persistent_without_laplacian_warnings(case):
    f = build(case)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        a = f.analyze(method="dense")
        s = f.analyze(method="sparse")
    assert a.undirected == s.undirected == (f.m > 0)
    assert a.persistent is True and s.persistent is True
    assert a.laplacian_rank == a.rigidity_rank and s.laplacian_rank == s.rigidity_rank
    assert not any("rank of L_B" in str(w.message) for w in caught)
    assert a.laplacian.ambiguous == a.rigidity.ambiguous


def test_undirected_laplacian_evidence_is_its_spectrum():
    g = br.Formation.undirected(SQUARE, [(0, 1), (1, 2), (2, 3), (3, 0), (0, 2)])
    a = g.analyze()
    lb = g.bearing_laplacian().toarray()
    np.testing.assert_allclose(a.laplacian.singular_values, np.sort(np.abs(np.linalg.eigvalsh(lb)))[::-1], atol=1e-12)
    assert a.laplacian_rank == a.rigidity_rank == 5 and a.persistent


# --- the dense a-posteriori check -----------------------------------------------------------------


def r150_case():
    p = np.random.default_rng(1).normal(size=(4, 150))
    return br.Formation(p, [(0, 1), (1, 2), (2, 0), (3, 0)])


def test_r150_flex_is_not_missed():
    f = r150_case()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", br.AmbiguousRankWarning)
        a = f.analyze(method="dense")
    assert not (a.infinitesimally_rigid and not a.ambiguous), a.summary()
    assert a.rigidity_rank == 448, a.rigidity.describe()
    # The flex: agent 3 slides along its edge to agent 0.
    flex = np.zeros(4 * 150)
    flex[3 * 150 :] = f.positions[3] - f.positions[0]
    assert distance_to_span(a.rigidity_null_space, flex) < 1e-8 * np.linalg.norm(flex)
    r = f.rigidity_matrix().toarray()
    assert np.linalg.norm(r @ a.rigidity_null_space) < 1e-10 * a.rigidity.singular_values[0]
    assert a.rigidity.error_bound < 1e-10 * a.rigidity.singular_values[0]


def test_every_dense_decision_carries_its_error_bound():
    a = br.examples.paper("fig4a").analyze()
    for dec in (a.rigidity, a.laplacian):
        assert 0.0 <= dec.error_bound < 1e-13 * dec.singular_values[0]
