"""Bearing-only network localization: exact recovery, least squares vs the numpy reference,
localizability, bad input."""

import bearingrs as br
import numpy as np
import pytest
from bearingrs import reference as ref
from hypothesis import given
from hypothesis import strategies as st


def unit_bearings(p, edges):
    g = p[edges[:, 1]] - p[edges[:, 0]]
    return g / np.linalg.norm(g, axis=1, keepdims=True)


def knn_pairs(p, k):
    from scipy.spatial import cKDTree

    _, nbr = cKDTree(p).query(p, k=k + 1)
    return np.array(sorted({(min(i, j), max(i, j)) for i in range(len(p)) for j in nbr[i, 1:]}), dtype=np.int64)


@st.composite
def networks(draw, max_n=12):
    d = draw(st.sampled_from([2, 3]))
    n = draw(st.integers(3, max_n))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    p = rng.normal(size=(n, d))
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    keep = rng.random(len(pairs)) < draw(st.floats(0.3, 1.0))
    edges = np.array([e for e, k in zip(pairs, keep) if k], dtype=np.int64).reshape(-1, 2)
    if len(edges) == 0:
        edges = np.array([[0, 1]], dtype=np.int64)
    # Random orientation of each measured edge: direction is irrelevant.
    flip = rng.random(len(edges)) < 0.5
    edges[flip] = edges[flip][:, ::-1]
    anchors = rng.permutation(n)[: draw(st.integers(1, n - 1))]
    return p, edges, anchors, rng


@given(networks(), st.sampled_from([0.0, 1e-3, 0.05]))
def test_localize_matches_the_numpy_least_squares(case, noise):
    p, edges, anchors, rng = case
    g = unit_bearings(p, edges) + noise * rng.normal(size=(len(edges), p.shape[1]))
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    n = p.shape[0]
    loc = br.localize(edges, g, anchors, p[anchors], n=n, method="dense")
    lg = ref.symmetrized_bearing_laplacian(n, edges, g)
    l_ff, _ = ref.follower_blocks(lg, p.shape[1], anchors)
    s = np.linalg.svd(l_ff, compute_uv=False)
    if s[-1] > 1e-6 * s[0]:
        assert loc.localizable
        expected = ref.localize(edges, g, anchors, p[anchors], n=n)
        np.testing.assert_allclose(loc.positions, expected, atol=1e-8 * s[0] / s[-1] * (1 + np.abs(p).max()))
        # The residual is sqrt(sum_k |P_{g_k}(p_i - p_j)|^2) (= sqrt(p^T L(g) p)) at the estimate.
        e = loc.positions[edges[:, 0]] - loc.positions[edges[:, 1]]
        direct = np.sqrt(np.sum((e - g * np.sum(g * e, axis=1, keepdims=True)) ** 2))
        assert loc.residual == pytest.approx(direct, rel=1e-6, abs=1e-12)
        x = loc.positions.ravel()
        assert direct**2 == pytest.approx(x @ lg @ x, abs=1e-12 * (1 + np.abs(lg).max() * (x @ x)))
        if noise == 0.0:
            np.testing.assert_allclose(loc.positions, p, atol=1e-8 * s[0] / s[-1])
    elif s[-1] < 1e-13 * s[0]:
        assert not loc.localizable and loc.positions is None and loc.residual is None


@pytest.mark.parametrize("method", ["dense", "sparse"])
def test_exact_bearings_are_recovered_on_a_knn_network(method):
    rng = np.random.default_rng(1)
    p = rng.random((300, 2))
    edges = knn_pairs(p, 6)
    loc = br.localize(edges, unit_bearings(p, edges), [0, 1], p[[0, 1]], method=method)
    assert loc.localizable and not loc.decision.ambiguous
    np.testing.assert_allclose(loc.positions, p, atol=1e-9)
    assert loc.residual < 1e-10
    assert loc.n == 300 and loc.d == 2 and loc.m == len(edges)
    assert not loc.positions.flags.writeable


def test_single_anchor_is_not_localizable():
    rng = np.random.default_rng(2)
    p = rng.normal(size=(8, 3))
    edges = np.array([(i, j) for i in range(8) for j in range(i + 1, 8)])
    loc = br.localize(edges, unit_bearings(p, edges), [5], p[[5]])
    assert not loc.localizable and loc.positions is None and loc.residual is None
    assert loc.decision.rank == 7 * 3 - 1
    assert "NOT localizable" in loc.summary()


def test_noisy_bearings_least_squares_is_a_minimum():
    rng = np.random.default_rng(3)
    p = rng.random((40, 2))
    edges = knn_pairs(p, 5)
    g = unit_bearings(p, edges) + 0.02 * rng.normal(size=(len(edges), 2))
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    anchors = [0, 7, 13]
    loc = br.localize(edges, g, anchors, p[anchors])

    def objective(q):
        e = q[edges[:, 0]] - q[edges[:, 1]]
        proj = e - g * np.sum(g * e, axis=1, keepdims=True)
        return np.sqrt(np.sum(proj**2))

    assert loc.residual == pytest.approx(objective(loc.positions), rel=1e-9)
    free = [i for i in range(40) if i not in anchors]
    for _ in range(10):
        q = loc.positions.copy()
        q[free] += 1e-3 * rng.normal(size=(len(free), 2))
        assert objective(q) >= loc.residual
    np.testing.assert_allclose(loc.positions[anchors], p[anchors])


def test_inferred_n_and_isolated_nodes():
    g = np.array([[1.0, 0.0], [0.0, 1.0], [-0.6, -0.8]])
    loc = br.localize([[0, 1], [1, 2], [2, 0]], g, [0, 1], [[0, 0], [3, 0]])
    assert loc.n == 3
    np.testing.assert_allclose(loc.positions, [[0, 0], [3, 0], [3, 4]], atol=1e-12)
    # An extra node without measurements cannot be localized.
    assert not br.localize([[0, 1], [1, 2], [2, 0]], g, [0, 1], [[0, 0], [3, 0]], n=4).localizable


def test_result_type():
    g = np.array([[1.0, 0.0], [0.0, 1.0], [-0.6, -0.8]])
    loc = br.localize([[0, 1], [1, 2], [2, 0]], g, [0, 1], [[0, 0], [3, 0]])
    assert isinstance(loc, br.Localization)
    assert "Localization(n=3" in repr(loc) and "localizable" in loc.summary()
    assert loc == br.localize([[0, 1], [1, 2], [2, 0]], g, [0, 1], [[0, 0], [3, 0]]) and loc != 0
    d = loc.to_dict()
    assert d["localizable"] and len(d["positions"]) == 3 and d["decision"]["rank"] == 2


# --- bad input -----------------------------------------------------------------------------

G3 = np.array([[1.0, 0.0], [0.0, 1.0], [-0.6, -0.8]])
E3 = [[0, 1], [1, 2], [2, 0]]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"bearings": G3 * 1.01}, "not a unit vector"),
        ({"bearings": G3[:2]}, "one row per edge"),
        ({"bearings": [[1.0, 0.0], [0.0, np.nan], [-0.6, -0.8]]}, "not finite"),
        ({"edges": [[0, 1], [1, 1], [2, 0]]}, "self-loop"),
        ({"edges": [[0, 1], [1, 5], [2, 0]], "n": 3}, "out of range"),
        ({"edges": [[0, 1], [1, -2], [2, 0]]}, "out of range"),
        ({"anchors": []}, "at least one"),
        ({"anchors": [0, 0], "anchor_positions": [[0, 0], [0, 0]]}, "twice"),
        ({"anchors": [0, 1, 2], "anchor_positions": [[0, 0], [3, 0], [3, 4]]}, "no followers"),
        ({"anchor_positions": [[0, 0]]}, "anchor_positions"),
        ({"anchor_positions": [[0, 0, 0], [3, 0, 0]]}, "anchor_positions"),
        ({"anchor_positions": [[0, np.inf], [3, 0]]}, "not finite"),
        ({"bearings": [[1.0], [1.0], [1.0]]}, "d >= 2"),
        ({"n": -1}, "nonnegative"),
    ],
)
def test_bad_input(kwargs, match):
    args = {"edges": E3, "bearings": G3, "anchors": [0, 1], "anchor_positions": [[0, 0], [3, 0]]}
    args.update(kwargs)
    with pytest.raises(br.FormationError, match=match):
        br.localize(**args)


def test_bad_options():
    with pytest.raises(br.ParameterError):
        br.localize(E3, G3, [0, 1], [[0, 0], [3, 0]], rtol=0.0)
    with pytest.raises(br.ParameterError):
        br.localize(E3, G3, [0, 1], [[0, 0], [3, 0]], method="nope")


# --- CLI and docs --------------------------------------------------------------------------


def _write(tmp_path, data):
    import json

    path = tmp_path / "net.json"
    path.write_text(json.dumps(data))
    return str(path)


def test_cli_localize_writes_positions(tmp_path, capsys):
    import json

    from bearingrs.cli import main

    data = {"edges": E3, "bearings": G3.tolist(), "anchors": [0, 1], "anchor_positions": [[0, 0], [3, 0]]}
    out = tmp_path / "p.json"
    assert main(["localize", _write(tmp_path, data), "--out", str(out)]) == 0
    assert "localizable" in capsys.readouterr().out
    np.testing.assert_allclose(json.loads(out.read_text())["positions"], [[0, 0], [3, 0], [3, 4]], atol=1e-12)
    npy = tmp_path / "p.npy"
    assert main(["localize", _write(tmp_path, {**data, "n": 3}), "--out", str(npy)]) == 0
    np.testing.assert_allclose(np.load(npy), [[0, 0], [3, 0], [3, 4]], atol=1e-12)
    capsys.readouterr()
    assert main(["localize", _write(tmp_path, data), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["localizable"] is True


def test_cli_localize_errors(tmp_path, capsys):
    from bearingrs.cli import main

    data = {"edges": E3, "bearings": G3.tolist(), "anchors": [0], "anchor_positions": [[0, 0]]}
    assert main(["localize", _write(tmp_path, data)]) == 1  # one anchor: not localizable
    assert "NOT localizable" in capsys.readouterr().out
    assert main(["localize", _write(tmp_path, {**data, "extra": 1})]) == 2
    assert "unknown key" in capsys.readouterr().err
    assert main(["localize", _write(tmp_path, {"edges": E3})]) == 2
    assert "missing key" in capsys.readouterr().err
    assert main(["localize", _write(tmp_path, {**data, "bearings": (2 * G3).tolist()})]) == 2
    assert "unit vector" in capsys.readouterr().err
    assert main(["localize", str(tmp_path / "nope.json")]) == 2


@pytest.mark.parametrize("name", ["bearingrs.leaders", "bearingrs.localization"])
def test_docstring_examples(name):
    import doctest
    import importlib

    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
