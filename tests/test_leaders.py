"""Leader-follower algebra: L_ff, L_fl, the target, the tracking lag, localizability, stability."""

import json
import warnings
from fractions import Fraction

import bearingrs as br
import numpy as np
import pytest
from bearingrs import reference as ref
from hypothesis import given
from hypothesis import strategies as st
from strategies import formations, outputs_on_threads

SQUARE = np.array([[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]])
SQUARE_PAIRS = [(0, 1), (1, 2), (2, 3), (3, 0), (0, 2)]


def square():
    return br.Formation.undirected(SQUARE, SQUARE_PAIRS)


def rigid_undirected(n, d, seed):
    """A random undirected formation that is infinitesimally bearing rigid (complete graph)."""
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, d))
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    return br.Formation.undirected(p, pairs)


# --- Rust == numpy reference ---------------------------------------------------------------


@given(formations(max_n=12), st.integers(0, 2**32 - 1))
def test_blocks_match_reference(case, seed):
    p, edges, undirected = case
    f = br.Formation.undirected(p, edges) if undirected else br.Formation(p, edges)
    rng = np.random.default_rng(seed)
    n, d = p.shape
    k = int(rng.integers(1, n))
    leaders = rng.permutation(n)[:k]
    lf = f.with_leaders(leaders)
    lb = ref.bearing_laplacian(p, f.edges)
    l_ff, l_fl = ref.follower_blocks(lb, d, leaders)
    assert lf.followers.tolist() == ref.followers_of(n, leaders).tolist()
    assert lf.leaders.tolist() == [int(x) for x in leaders]
    np.testing.assert_allclose(lf.follower_laplacian().toarray(), l_ff, atol=1e-12)
    np.testing.assert_allclose(lf.coupling().toarray(), l_fl, atol=1e-12)
    directed_set = {tuple(e) for e in f.edges.tolist()}
    assert lf.symmetric == all((j, i) in directed_set for i, j in directed_set)


@given(formations(dims=(2, 3), max_n=10), st.integers(0, 2**32 - 1), st.sampled_from(["dense", "sparse"]))
def test_target_and_lag_match_reference_when_localizable(case, seed, method):
    p, edges, undirected = case
    f = br.Formation.undirected(p, edges) if undirected else br.Formation(p, edges)
    n, d = p.shape
    rng = np.random.default_rng(seed)
    leaders = rng.permutation(n)[: int(rng.integers(1, n))]
    lf = f.with_leaders(leaders, method=method)
    lb = ref.bearing_laplacian(p, f.edges)
    l_ff, _ = ref.follower_blocks(lb, d, leaders)
    s = np.linalg.svd(l_ff, compute_uv=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", br.AmbiguousRankWarning)
        localizable = lf.localizable
    clear = s[-1] > 1e-6 * s[0] or s[-1] < 1e-13 * s[0]
    if clear and method == "dense":
        assert localizable == (s[-1] > 1e-10 * s[0])
    p_l = rng.normal(size=(len(leaders), d))
    if localizable and s[-1] > 1e-6 * s[0]:
        np.testing.assert_allclose(
            lf.target(p_l), ref.leader_follower_target(lb, d, leaders, p_l), atol=1e-8 * (1 + s[0] / s[-1])
        )
        v = rng.normal(size=d)
        np.testing.assert_allclose(
            lf.tracking_lag(v), ref.tracking_lag(lb, d, leaders, v), atol=1e-8 * (1 + s[0] / s[-1])
        )
    elif not localizable:
        with pytest.raises(br.NumericalError, match="not localizable"):
            lf.target(p_l)


# --- closed forms --------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["dense", "sparse"])
@pytest.mark.parametrize("n, d, leaders", [(6, 2, [0, 3]), (7, 3, [6, 1, 2]), (5, 2, [4, 0, 2, 1])])
def test_target_reproduces_rigid_undirected_formation(method, n, d, leaders):
    f = rigid_undirected(n, d, seed=n + d)
    lf = f.with_leaders(leaders, method=method)
    assert lf.localizable and not lf.decision.ambiguous
    p = f.positions
    np.testing.assert_allclose(lf.target(p[leaders]), p, atol=1e-11)
    # Same bearings under translation and scaling of the leaders: the whole target follows.
    np.testing.assert_allclose(lf.target(3.0 * p[leaders] + 1.5), 3.0 * p + 1.5, atol=1e-10)
    # -L_ff is Hurwitz (L_ff symmetric positive definite).
    s = lf.stability()
    assert s.verdict == "stable" and s.hurwitz is True and s.min_real_part > 0


@pytest.mark.parametrize("method", ["dense", "sparse"])
def test_single_leader_undirected_is_scale_free(method):
    f = rigid_undirected(6, 2, seed=3)
    lf = f.with_leaders([2], method=method)
    assert not lf.localizable
    assert lf.decision.rank == lf.follower_laplacian().shape[0] - 1
    # The free motion is scaling about the leader: L_ff (p_f - 1 ⊗ p_leader) = 0.
    p = f.positions
    x = (p[lf.followers] - p[2]).ravel()
    assert np.abs(lf.follower_laplacian() @ x).max() < 1e-12
    with pytest.raises(br.NumericalError, match="not localizable"):
        lf.target(p[[2]])
    with pytest.raises(br.NumericalError):
        lf.tracking_lag([1.0, 0.0])
    assert lf.stability().verdict == "singular" and lf.stability().hurwitz is False


def test_paper_fig4a_directed_with_two_leaders():
    f = br.examples.paper("fig4a")
    lf = f.with_leaders([2, 3])
    assert not lf.symmetric and lf.localizable
    np.testing.assert_allclose(lf.target(f.positions[[2, 3]]), f.positions, atol=1e-14)
    s = lf.stability()
    h = 1 / np.sqrt(2)
    np.testing.assert_allclose(s.eigenvalues.real, [1 - h, 1, 1, 1 + h], atol=1e-12)
    assert s.verdict == "stable"
    e = lf.stability(exact=True)
    assert e.certified and e.verdict == "stable" and e.zero_algebraic_multiplicity == 0
    # det(x I - L_ff) = (x - 1)^2 (x^2 - 2x + 1/2): coefficients lowest degree first.
    assert e.charpoly == (Fraction(1, 2), Fraction(-3), Fraction(11, 2), Fraction(-4), Fraction(1))
    # A leader set leaving an agent with a single out-edge as follower: L_ff singular.
    assert not f.with_leaders([3]).localizable


def test_exact_stability_of_a_singular_follower_block():
    f = br.Formation.undirected(
        [[Fraction(0), Fraction(0)], [Fraction(2), Fraction(0)], [Fraction(1), Fraction(3)]],
        [(0, 1), (1, 2), (2, 0)],
    )
    e = f.with_leaders([0]).stability(exact=True)
    assert e.certified and e.verdict == "singular" and e.zero_algebraic_multiplicity == 1
    assert f.with_leaders([0, 1]).stability(exact=True).verdict == "stable"


def test_tracking_lag_closed_form_single_follower():
    # One follower k seeing two leaders: L_ff = P_1 + P_2, so the lag is -(P_1 + P_2)^{-1} v.
    p = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    f = br.Formation(p, [(0, 1), (0, 2)])
    lf = f.with_leaders([1, 2])
    # P along x is diag(0, 1), along y diag(1, 0): L_ff = I, lag = -v.
    np.testing.assert_allclose(lf.tracking_lag([0.3, -0.7]), [[-0.3, 0.7]], atol=1e-15)


def test_large_undirected_knn_takes_the_sparse_path():
    rng = np.random.default_rng(5)
    n = 1500
    p = rng.random((n, 2))
    from scipy.spatial import cKDTree

    _, nbr = cKDTree(p).query(p, k=7)
    pairs = sorted({(min(i, j), max(i, j)) for i in range(n) for j in nbr[i, 1:]})
    f = br.Formation.undirected(p, pairs)
    lf = f.with_leaders([0, 1, 2])
    assert lf.decision.route == "symmetric"
    assert lf.localizable
    np.testing.assert_allclose(lf.target(p[[0, 1, 2]]), p, atol=1e-9)


def test_decisions_and_targets_are_the_same_on_any_number_of_threads(tmp_path):
    # 6000 agents: the Lanczos, CG and backward-error sums run in parallel chunks. The decision
    # (every field) and the target (every bit) must not change with the thread count (before:
    # sigma_max and the target differed in the last bits between 1 and 3 threads).
    script = (
        "import json, sys, numpy as np, bearingrs as br\n"
        "from scipy.spatial import cKDTree\n"
        "rng = np.random.default_rng(5); n = 6000; p = rng.random((n, 2))\n"
        "_, nbr = cKDTree(p).query(p, k=8)\n"
        "pairs = np.column_stack([np.repeat(np.arange(n), 7), nbr[:, 1:].ravel()])\n"
        "out = []\n"
        "for f in (br.Formation.undirected(p, np.unique(np.sort(pairs, axis=1), axis=0)),\n"
        "          br.Formation(p, pairs)):\n"
        "    lf = f.with_leaders(np.arange(0, n, 600))\n"
        "    t = lf.target(p[lf.leaders] * 1.5) if lf.localizable else None\n"
        "    out.append([lf.decision.to_dict(), lf.decision.sigma_max.hex(),\n"
        "                None if t is None else [float(x).hex() for x in t.ravel()]])\n"
        "json.dump(out, open(sys.argv[1], 'w'), default=str)\n"
    )
    first, other = (json.loads(out.read_text()) for out in outputs_on_threads(script, tmp_path))
    assert first[0][2] is not None, "the undirected formation is localizable"
    assert first == other


# --- bad input -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "leaders, match",
    [
        ([], "at least one"),
        ([4], "out of range"),
        ([-1], "out of range"),
        ([1, 1], "twice"),
        ([0, 1, 2, 3], "no followers"),
    ],
)
def test_bad_leaders(leaders, match):
    with pytest.raises(br.FormationError, match=match):
        square().with_leaders(leaders)


def test_bad_leader_types_and_options():
    with pytest.raises(br.FormationError):
        square().with_leaders([0.5, 1.0])
    with pytest.raises(br.FormationError):
        square().with_leaders([[0, 1]])
    with pytest.raises(br.ParameterError):
        square().with_leaders([0, 2], rtol=2.0)
    with pytest.raises(br.ParameterError):
        square().with_leaders([0, 2], method="fast")


def test_bad_leader_positions():
    lf = square().with_leaders([0, 2])
    with pytest.raises(br.FormationError, match="shape"):
        lf.target([[0.0, 0.0]])
    with pytest.raises(br.FormationError, match="shape"):
        lf.target([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    with pytest.raises(br.FormationError, match="not finite"):
        lf.target([[0.0, np.nan], [1.0, 1.0]])
    with pytest.raises(br.FormationError):
        lf.tracking_lag([1.0, 2.0, 3.0])
    with pytest.raises(br.FormationError):
        lf.tracking_lag([np.inf, 2.0])


def test_result_types_and_repr():
    lf = square().with_leaders([0, 2])
    assert "LeaderFollower(n=4" in repr(lf)
    s = lf.stability()
    assert isinstance(s, br.LeaderStability) and "LeaderStability(" in repr(s)
    assert s == lf.stability() and s != 1
    assert s.to_dict()["verdict"] == "stable" and "stable" in s.summary()
    assert lf.decision.describe()
