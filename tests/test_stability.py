"""Floating-point stability reports (bearingrs.stability) against the numpy oracle, closed forms,
the exact certificates and the stored counterexample."""

from __future__ import annotations

import json
from pathlib import Path

import bearingrs as br
import numpy as np
import pytest
from bearingrs import reference
from bearingrs.stability import DEFAULT_EIG_RTOL, stability
from hypothesis import given
from strategies import directed_edges, formations

DATA = Path(__file__).parent / "data"


def counterexample():
    data = json.loads((DATA / "unstable_rigid_persistent_prop1.json").read_text())
    return br.Formation(data["positions"], data["edges"]), data


def assert_same_spectrum(a, b, atol):
    """Every eigenvalue of a is matched by a distinct one of b (greedy on sorted lists)."""
    remaining = list(b)
    for z in a:
        k = int(np.argmin([abs(z - w) for w in remaining]))
        assert abs(z - remaining[k]) < atol, (z, remaining[k])
        remaining.pop(k)


@given(formations(dims=(2, 3), max_n=8))
def test_eigenvalues_match_numpy_reference(case):
    p, edges, undirected = case
    f = br.Formation.undirected(p, edges) if undirected else br.Formation(p, edges)
    r = stability(f)
    L = reference.bearing_laplacian(p, directed_edges(edges, undirected))
    # A multiple eigenvalue of a non-normal matrix (e.g. a Jordan block) is computed only to about
    # eps^(1/k) times its condition number by any solver (numpy included), hence the loose bound;
    # a wrong eigenvalue would be off by O(1).
    assert_same_spectrum(r.eigenvalues, np.linalg.eigvals(L), atol=1e-4 * max(1.0, np.abs(L).sum(1).max()))
    assert r.min_real_part == pytest.approx(min(z.real for z in r.eigenvalues))
    assert r.tolerance == pytest.approx(DEFAULT_EIG_RTOL * np.abs(L).sum(1).max())
    # trace L_B = m (d - 1): every projection has trace d - 1.
    assert sum(z.real for z in r.eigenvalues) == pytest.approx(len(f.edges) * (f.d - 1), abs=1e-9)
    if undirected:
        assert r.stable is not False
        assert all(abs(z.imag) < 1e-9 and z.real > -1e-9 for z in r.eigenvalues)
    if r.stable is False:
        assert r.unstable_eigenvalue.real < -r.tolerance


@given(formations(dims=(2, 3), max_n=8, undirected=False))
def test_acyclic_digraphs_have_real_nonnegative_spectrum(case):
    p, edges, _ = case
    acyclic = edges[edges[:, 0] < edges[:, 1]]  # the order 0..n-1 is topological
    f = br.Formation(p, acyclic)
    r = stability(f)
    assert r.acyclic and r.method == "block-triangular"
    assert all(z.imag == 0 and z.real > -1e-12 for z in r.eigenvalues)
    assert_same_spectrum(r.eigenvalues, np.linalg.eigvals(reference.bearing_laplacian(p, acyclic)), atol=1e-4)
    assert r.stable is not False


def test_fig4a_block_triangular_closed_form():
    r = stability(br.examples.paper("fig4a"))
    s = 2**-0.5
    assert np.allclose(np.sort(r.eigenvalues.real), [0, 0, 0, 1 - s, 1, 1, 1, 1 + s], atol=1e-14)
    assert (r.zero_algebraic_multiplicity, r.zero_geometric_multiplicity, r.zero_semisimple) == (3, 3, True)
    assert r.stable is True and not r.certified and r.tolerance > 0


@pytest.mark.parametrize("name", br.examples.PAPER_FORMATIONS)
def test_paper_examples_float_and_exact_agree(name):
    f = br.examples.paper(name)
    fl, ex = stability(f), stability(f, exact=True)
    assert ex.certified and ex.tolerance is None and ex.certificate is not None
    assert fl.stable is True and ex.stable is True, (fl.reason, ex.reason)
    assert ex.zero_algebraic_multiplicity == fl.zero_algebraic_multiplicity


def test_counterexample_unstable_mode_is_an_eigenpair():
    f, data = counterexample()
    a = f.analyze()
    assert a.infinitesimally_rigid and a.persistent and f.satisfies_proposition_1()
    r = stability(f)
    assert r.stable is False and r.verdict == "unstable" and not r.acyclic
    z, v = r.unstable_eigenvalue, r.unstable_eigenvector
    assert z.real == pytest.approx(data["expected"]["negative_eigenvalue_approx"], rel=1e-9)
    assert abs(z.imag) < 1e-12 and np.linalg.norm(v) == pytest.approx(1.0)
    L = f.bearing_laplacian().toarray()
    assert np.linalg.norm(L @ v - z * v) < 1e-12
    # The mode is not a trivial motion: it grows, p(t) = exp(-L t) p0 diverges along it.
    assert np.linalg.norm(a.laplacian_null_space.T @ v) < 1 - 1e-3
    ex = stability(f, exact=True)
    assert ex.certified and ex.stable is False and ex.certificate.roots_left == 1
    assert "negative real part" in ex.summary()


def test_counterexample_trajectory_diverges():
    # pdot = -L_B p integrated exactly via the eigen-decomposition: |p(t)| grows like exp(0.1146 t).
    f, _ = counterexample()
    L = f.bearing_laplacian().toarray()
    w, V = np.linalg.eig(L)
    p0 = f.positions.ravel() + 0.01 * np.arange(8)
    c = np.linalg.solve(V, p0)
    norms = [np.linalg.norm((V * np.exp(-w * t)) @ c) for t in (0.0, 50.0, 100.0)]
    assert norms[2] > 100 * norms[0] and norms[2] > norms[1] > norms[0]


def test_tolerance_is_used_and_reported():
    f, _ = counterexample()
    r = stability(f, tol=1e-3)
    assert r.rtol == 1e-3 and r.tolerance == pytest.approx(1e-3 * r.scale)
    # A cut above |Re lambda| = 0.1146 can no longer call the mode unstable.
    wide = stability(f, tol=0.5 / stability(f).scale * 1.0)
    assert wide.stable is not False
    for bad in (0.0, -1.0, 1.0, float("nan")):
        with pytest.raises(br.ParameterError, match="tol"):
            stability(f, tol=bad)
    with pytest.raises(br.FormationError, match="Formation"):
        stability("not a formation")


def test_report_serialises():
    r = stability(counterexample()[0], exact=True)
    d = r.to_dict()
    json.dumps(d)
    assert d["verdict"] == "unstable" and d["certified"] and d["certificate"]["roots_left"] == 1
    assert "NOT stable" in r.summary() and "certified exactly" in r.summary()


# --- undirected formations: L_B symmetric PSD, stable by construction ---------------------------


@given(formations(dims=(2, 3), max_n=10, undirected=True))
def test_undirected_formations_are_stable_never_undecided(case):
    p, edges, _ = case
    f = br.Formation.undirected(p, edges)
    r = stability(f)
    L = reference.bearing_laplacian(p, directed_edges(edges, True))
    assert np.array_equal(L, L.T)
    assert r.verdict == "stable" and r.stable is True and r.zero_semisimple is True
    if len(edges):
        assert r.symmetric and r.method == "symmetric-eigen" and not r.acyclic
    assert np.all(r.eigenvalues.imag == 0) and r.unstable_eigenvalue is None
    # The symmetric solver against numpy's: real spectrum, >= 0 up to rounding.
    w = np.linalg.eigvalsh(L)
    scale = max(1.0, np.abs(L).sum(1).max())
    assert np.allclose(np.sort(r.eigenvalues.real), w, atol=1e-10 * scale)
    assert w.min() > -1e-10 * scale


def test_undirected_collinear_formation_is_stable_not_undecided():
    # A collinear undirected chain: many zero eigenvalues and rounding noise around them, which
    # made the directed route answer "undecided"; the symmetric route answers stable.
    p = [[0.0, 0.0], [1.0, 1e-9], [2.0, 0.0], [3.0, 2e-9]]
    r = stability(br.Formation.undirected(p, [(0, 1), (1, 2), (2, 3)]))
    assert (r.verdict, r.method) == ("stable", "symmetric-eigen")


# Directed verdicts (and the route that decides them) stay as they were.
DIRECTED_CASES = [(name, "stable") for name in br.examples.PAPER_FORMATIONS] + [
    ("unstable_rigid_persistent_prop1.json", "unstable"),
    ("defective_zero_rigid_persistent.json", "undecided"),
]


@pytest.mark.parametrize("name, verdict", DIRECTED_CASES)
def test_directed_verdicts_are_unchanged(name, verdict):
    if name.endswith(".json"):
        data = json.loads((DATA / name).read_text())
        f = br.Formation(data["positions"], data["edges"])
    else:
        f = br.examples.paper(name)
    r = stability(f)
    assert r.verdict == verdict and r.float_verdict == verdict
    expected_method = "block-triangular" if r.acyclic else "dense-eigen"
    assert r.method == expected_method and not (r.symmetric and not f.is_undirected)


def test_report_is_typed_frozen_and_comparable():
    f = br.examples.paper("fig4a")
    r = stability(f)
    assert isinstance(r, br.StabilityReport) and r == stability(f) and (r == 1) is False
    assert r != stability(f, tol=1e-3)
    assert repr(r).startswith("StabilityReport(verdict='stable'") and len(repr(r)) < 200
    with pytest.raises(AttributeError):
        r.verdict = "unstable"
