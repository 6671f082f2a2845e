"""Exact certificates (bearingrs.exact) against independent pure-Python Fraction arithmetic,
the paper's examples, and the floating-point path."""

from __future__ import annotations

import json
import time
from fractions import Fraction
from pathlib import Path

import bearingrs as br
import numpy as np
import pytest
from bearingrs import reference
from bearingrs.exact import EXACT_MAX_DIM, certify, certify_formation, rational_positions
from bearingrs.stability import stability
from hypothesis import given
from hypothesis import strategies as st

DATA = Path(__file__).parent / "data"


# --- independent oracle: L_B and its invariants from the definitions, in Fractions --------------


def fraction_laplacian(p, edges):
    """L_B of eq. (4) with P(e) = I - e e^T / (e^T e), entry by entry in Fractions."""
    n, d = len(p), len(p[0])
    L = [[Fraction(0)] * (d * n) for _ in range(d * n)]
    for i, j in edges:
        e = [p[j][a] - p[i][a] for a in range(d)]
        s = sum(x * x for x in e)
        for a in range(d):
            for b in range(d):
                v = (1 if a == b else 0) - e[a] * e[b] / s
                L[d * i + a][d * i + b] += v
                L[d * i + a][d * j + b] -= v
    return L


def fraction_rank(rows):
    a = [list(r) for r in rows]
    rank, cols = 0, len(a[0]) if a else 0
    for c in range(cols):
        piv = next((r for r in range(rank, len(a)) if a[r][c] != 0), None)
        if piv is None:
            continue
        a[rank], a[piv] = a[piv], a[rank]
        for r in range(len(a)):
            if r != rank and a[r][c] != 0:
                f = a[r][c] / a[rank][c]
                a[r] = [x - f * y for x, y in zip(a[r], a[rank])]
        rank += 1
    return rank


def faddeev_leverrier(A):
    """det(xI - A), lowest degree first, by the Faddeev-LeVerrier recursion (exact in Fractions)."""
    N = len(A)
    coeffs = [Fraction(0)] * (N + 1)
    coeffs[N] = Fraction(1)
    M = [[Fraction(0)] * N for _ in range(N)]
    for k in range(1, N + 1):
        # M_k = A M_{k-1} + c_{N-k+1} I
        AM = [[sum(A[r][t] * M[t][c] for t in range(N)) for c in range(N)] for r in range(N)]
        M = [[AM[r][c] + (coeffs[N - k + 1] if r == c else 0) for c in range(N)] for r in range(N)]
        AMk = [[sum(A[r][t] * M[t][c] for t in range(N)) for c in range(N)] for r in range(N)]
        coeffs[N - k] = -sum(AMk[r][r] for r in range(N)) / k
    return coeffs


def fraction_rigidity_rank(p, edges):
    n, d = len(p), len(p[0])
    rows = []
    for i, j in edges:
        e = [p[j][a] - p[i][a] for a in range(d)]
        s = sum(x * x for x in e)
        for a in range(d):
            row = [Fraction(0)] * (d * n)
            for b in range(d):
                v = (1 if a == b else 0) - e[a] * e[b] / s
                row[d * j + b] += v
                row[d * i + b] -= v
            rows.append(row)
    return fraction_rank(rows) if rows else 0


@st.composite
def integer_formations(draw, max_n=5, dims=(2, 3)):
    d = draw(st.sampled_from(dims))
    n = draw(st.integers(2, min(max_n, EXACT_MAX_DIM // d)))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    p = rng.integers(-6, 7, size=(n, d))
    while len({tuple(r) for r in p}) < n:
        p = rng.integers(-6, 7, size=(n, d))
    pairs = [(i, j) for i in range(n) for j in range(n) if i != j]
    mask = rng.random(len(pairs)) < draw(st.floats(0.2, 0.8))
    edges = [e for e, keep in zip(pairs, mask) if keep]
    return p.tolist(), edges


# --- tests -----------------------------------------------------------------------------------


@given(integer_formations())
def test_charpoly_and_ranks_match_independent_fraction_arithmetic(case):
    p, edges = case
    c = certify(p, edges)
    P = [[Fraction(v) for v in r] for r in p]
    L = fraction_laplacian(P, edges)
    assert list(c.charpoly) == faddeev_leverrier(L)
    assert c.laplacian_rank == fraction_rank(L)
    L2 = [[sum(L[r][t] * L[t][k] for t in range(len(L))) for k in range(len(L))] for r in range(len(L))]
    assert c.laplacian_squared_rank == fraction_rank(L2)
    assert c.rigidity_rank == fraction_rigidity_rank(P, edges)
    assert c.zero_semisimple == (c.laplacian_rank == c.laplacian_squared_rank)
    # Root counts add up, zero roots are the trailing zero coefficients.
    assert c.roots_left + c.roots_zero + c.roots_imaginary + c.roots_right == c.dim
    assert c.roots_zero == c.zero_algebraic_multiplicity == next(k for k, a in enumerate(c.charpoly) if a != 0)


@given(integer_formations(max_n=6))
def test_exact_and_float_verdicts_agree_on_random_integer_formations(case):
    p, edges = case
    f = br.Formation(p, edges)
    c = certify(p, edges)
    a = f.analyze()
    if not a.ambiguous:
        assert (a.rigidity_rank, a.laplacian_rank) == (c.rigidity_rank, c.laplacian_rank)
    # numpy oracle: eigenvalues of the reference L_B; a clear sign must match the certificate.
    eig = np.linalg.eigvals(reference.bearing_laplacian(np.array(p, float), np.array(edges).reshape(-1, 2)))
    nonzero = eig[np.abs(eig) > 1e-6]
    if nonzero.size and nonzero.real.min() < -1e-6:
        assert c.verdict == "unstable" and c.roots_left >= 1
    if c.roots_left:
        assert eig.real.min() < 0
    r = stability(f)
    if r.stable is True:
        assert c.verdict == "stable"
    if r.stable is False:
        assert c.verdict == "unstable"


@pytest.mark.parametrize("name", br.examples.PAPER_FORMATIONS)
def test_paper_examples_exact_equals_float(name):
    f = br.examples.paper(name)
    a = f.analyze()
    c = certify_formation(f)
    assert (c.rigidity_rank, c.laplacian_rank) == (a.rigidity_rank, a.laplacian_rank)
    assert (c.infinitesimally_rigid, c.persistent) == (a.infinitesimally_rigid, a.persistent)


def test_paper_fig5b_with_exact_thirds():
    # Fig. 5(b) has coordinates 1/3 and -7/3: the exact certificate uses them as Fractions.
    p = [[-1, 1], [Fraction(1, 3), -1], [-1, -1], [Fraction(-7, 3), -1]]
    c = certify(p, [(0, 3), (0, 1), (2, 1), (2, 3)])
    assert (c.rigidity_rank, c.laplacian_rank) == (4, 3)
    assert not c.infinitesimally_rigid and not c.persistent
    # Agent 2 (index 2) sees 1 and 3 along one line: collinear, one zero eigenvalue of its block.
    assert c.verdict == "stable" and c.zero_semisimple


def test_paper_section_iv_a_closed_form_charpoly_fig4a():
    # Fig. 4(a) is acyclic: det(xI - L_B) is the product of the diagonal blocks' polynomials:
    # D_0 = I: (x-1)^2; D_1 = diag(1,0) + P_diag: x^2 - 2x + 1/2; D_2: x(x-1); D_3 = 0: x^2.
    c = certify([[-1, 1], [1, 1], [1, -1], [-1, -1]], [(0, 3), (0, 1), (1, 2), (2, 3), (1, 3)])
    expected = np.polynomial.polynomial.polyfromroots([1, 1, 0, 1, 0, 0, 1 - 2**-0.5, 1 + 2**-0.5])
    assert np.allclose([float(x) for x in c.charpoly], expected, atol=1e-12)
    assert c.charpoly[:4] == (0, 0, 0, Fraction(-1, 2))  # x^3 (x-1)^3 (x^2 - 2x + 1/2)
    assert c.verdict == "stable" and c.routh_sign_changes == 0


def test_regression_counterexample_is_certified_unstable():
    data = json.loads((DATA / "unstable_rigid_persistent_prop1.json").read_text())
    c = certify(data["positions"], data["edges"])
    assert c.infinitesimally_rigid and c.persistent
    assert c.verdict == "unstable" and c.roots_left == 1 and c.real_negative_eigenvalues == 1
    assert list(c.charpoly) == [Fraction(s) for s in data["expected"]["charpoly_low_degree_first"]]
    # Routh array of q(-s) without degeneracy: exactly one sign change = one eigenvalue with Re < 0.
    assert c.routh_degenerate_at is None and c.routh_sign_changes == 1
    # Independent check of the negative real root: q changes sign on a rational interval.
    q = [x for x in c.charpoly[c.zero_algebraic_multiplicity :]]
    value = lambda x: sum(a * x**k for k, a in enumerate(q))
    assert value(Fraction(-11, 100)) * value(Fraction(-12, 100)) < 0


def test_floats_are_taken_at_their_exact_binary_value():
    assert rational_positions([[0.1, 2]])[0][0] == Fraction(3602879701896397, 36028797018963968)
    c = certify([[0.1, 0.0], [1.0, 0.3], [0.0, 1.0]], [(0, 1), (1, 2), (2, 0)])
    assert c.dim == 6 and c.verdict in {"stable", "unstable", "imaginary_axis"}


def test_bad_input_fails_fast_and_clearly():
    with pytest.raises(br.ResourceLimitError, match="dn <= 48"):
        certify([[k, k * k] for k in range(25)], [(0, 1)])
    with pytest.raises(br.ResourceLimitError, match="dn <= 48"):
        certify_formation(br.Formation([[k, k * k] for k in range(25)], [(0, 1)]))
    t = time.perf_counter()
    with pytest.raises(br.ResourceLimitError, match="bits"):
        certify([[Fraction(1, 3**100), 0], [1, 0]], [(0, 1)])
    assert time.perf_counter() - t < 1.0
    with pytest.raises(br.FormationError, match="same point"):
        certify([[0, 0], [0, 0]], [(0, 1)])
    with pytest.raises(br.FormationError, match="non-finite"):
        certify([[float("nan"), 0], [1, 0]], [(0, 1)])
    with pytest.raises(br.FormationError, match="not a rational"):
        certify([["x", 0], [1, 0]], [(0, 1)])
    with pytest.raises(br.FormationError, match="booleans"):
        certify([[True, 0], [1, 0]], [(0, 1)])
    with pytest.raises(br.FormationError, match="agent 5"):
        certify([[0, 0], [1, 0]], [(0, 5)])
    with pytest.raises(br.FormationError, match="rectangular"):
        certify([[0, 0], [1]], [(0, 1)])
    f = br.examples.paper("fig4a")
    with pytest.raises(br.FormationError, match="do not match"):
        certify_formation(f, positions=[[0, 0], [1, 1], [2, 0], [3, 3]])


def test_undirected_certificate_has_real_nonnegative_spectrum():
    p = [[0, 0], [3, 1], [1, 4], [-2, 2]]
    c = certify(p, [(0, 1), (1, 2), (2, 3), (3, 0), (0, 2)], undirected=True)
    # Symmetric PSD L_B: no eigenvalue off the positive real axis except the semisimple zero.
    assert c.verdict == "stable" and c.roots_left == 0 and c.roots_imaginary == 0
    assert c.zero_algebraic_multiplicity == c.zero_geometric_multiplicity == 3


def test_regression_defective_zero_eigenvalue_is_certified_unstable():
    data = json.loads((DATA / "defective_zero_rigid_persistent.json").read_text())
    f = br.Formation(data["positions"], data["edges"])
    a = f.analyze()
    assert a.infinitesimally_rigid and a.persistent
    c = certify(data["positions"], data["edges"])
    assert list(c.charpoly) == [Fraction(s) for s in data["expected"]["charpoly_low_degree_first"]]
    assert (c.laplacian_rank, c.laplacian_squared_rank) == (7, 6)
    assert (c.zero_algebraic_multiplicity, c.zero_geometric_multiplicity, c.zero_semisimple) == (4, 3, False)
    assert c.roots_left == 0 and c.verdict == "unstable" and "not semisimple" in c.reason
    # Independent: a Jordan chain exists, L x = v with L v = 0 and v != 0 (rank L^2 < rank L), in Fractions.
    L = fraction_laplacian([[Fraction(v) for v in r] for r in data["positions"]], data["edges"])
    L2 = [[sum(L[r][t] * L[t][k] for t in range(10)) for k in range(10)] for r in range(10)]
    assert fraction_rank(L) == 7 and fraction_rank(L2) == 6
    # The float path cannot tell a Jordan block from a tiny eigenvalue, and says so.
    r = stability(f)
    assert r.stable is None and r.zero_algebraic_multiplicity == 4 and r.zero_geometric_multiplicity == 3
    assert stability(f, exact=True).stable is False


# --- rationals cross the boundary natively (no decimal strings, no 4300-digit limit) -------------


def grid_4x4(directed: bool):
    """A triangulated 4 x 4 grid (rigid in the plane) at 6-digit integer positions: the exact
    characteristic polynomial of L_B then has coefficients with thousands of digits."""
    rng = np.random.default_rng(9)
    p = [
        [100_000 * (1 + i) + int(rng.integers(0, 50_000)), 100_000 * (1 + j) + int(rng.integers(0, 50_000))]
        for i in range(4)
        for j in range(4)
    ]
    pairs = []
    for i in range(4):
        for j in range(4):
            k = 4 * i + j
            if j < 3:
                pairs.append((k, k + 1))
            if i < 3:
                pairs.append((k, k + 4))
            if i < 3 and j < 3:
                pairs.append((k, k + 5))
    if directed:  # every pair one way, orientation at random, plus a few reversed copies
        pairs = [(b, a) if rng.random() < 0.5 else (a, b) for a, b in pairs]
        f = br.Formation(p, pairs + [(b, a) for a, b in pairs[:8]])
    else:
        f = br.Formation.undirected(p, pairs)
    return f


@pytest.mark.parametrize("directed", [False, True])
def test_grid_at_six_digit_positions_certifies_ranks(directed):
    f = grid_4x4(directed)
    c = certify_formation(f, stability=False)
    a = f.analyze()
    assert c.rigidity_rank == a.rigidity_rank == 29 and c.laplacian_rank == a.laplacian_rank
    assert c.persistent == a.persistent and (directed or c.persistent)
    assert c.infinitesimally_rigid and c.includes_stability is False
    assert c.verdict is None and c.charpoly is None and c.stable is None
    # The scale D (lcm of the squared primitive directions) is a Python int, however large.
    assert isinstance(c.scale, int) and c.scale.bit_length() > 300
    assert c.zero_geometric_multiplicity == 32 - c.laplacian_rank


def test_grid_at_six_digit_positions_certifies_stability():
    # Undirected: L_B exactly symmetric, so the certificate locates the roots by the spectral
    # theorem (the Routh / Sturm steps on ~28 000-bit coefficients would take minutes).
    f = grid_4x4(False)
    r = f.stability(exact=True)
    c = r.certificate
    assert r.certified and c.includes_stability and len(c.charpoly) == 33 and c.symmetric
    assert all(type(x) is Fraction for x in c.charpoly) and type(c.scale) is int
    # Invariants of det(x I - L_B): monic, -trace = -m (d - 1), zero roots = trailing zeros.
    assert c.charpoly[-1] == 1 and c.charpoly[-2] == -f.m
    assert c.roots_zero == c.zero_algebraic_multiplicity == next(k for k, x in enumerate(c.charpoly) if x != 0)
    assert c.roots_zero == 32 - c.laplacian_rank == 3 and c.zero_semisimple
    assert c.verdict == "stable" and c.roots_left == 0 and c.roots_imaginary == 0 and c.routh_sign_changes is None
    assert r.float_verdict == "stable" and r.method == "symmetric-eigen"
    # All 29 nonzero eigenvalues are positive: Descartes, the coefficients of det(x I - L_B)
    # alternate in sign from x^3 up (an independent check of the spectral-theorem counts).
    signs = [(-1) ** (32 - k) for k in range(3, 33)]
    assert all(x * s > 0 for x, s in zip(c.charpoly[3:], signs))
    json.dumps(r.to_dict())  # "p/q" strings made in Rust: no digit limit either


def test_directed_certificate_with_huge_coefficients():
    # A directed 6-agent formation with 37-digit coordinates: the polynomial coefficients exceed
    # 4300 digits with the full Routh route (dn = 12 keeps it fast).
    rng = np.random.default_rng(3)
    p = [[int(rng.integers(1, 10**18)) * 10**19 + int(rng.integers(1, 10**18)) for _ in range(2)] for _ in range(6)]
    edges = [(0, 1), (1, 2), (2, 0), (2, 3), (3, 4), (4, 0), (1, 3), (4, 2), (5, 0), (5, 1), (0, 5)]
    c = certify(p, edges)
    r = stability(br.Formation(np.array(p, dtype=float), edges))
    # Far beyond Python's 4300-digit int/str conversion limit, crossed as binary ints.
    values = c.charpoly + c.routh_first_column
    digits = max(max(x.numerator.bit_length(), x.denominator.bit_length()) for x in values) * 0.30103
    assert digits > 4300 and not c.symmetric and c.routh_first_column is not None
    assert c.roots_left + c.roots_zero + c.roots_imaginary + c.roots_right == 12
    assert c.charpoly[-2] == -len(edges) and c.verdict in {"stable", "unstable", "imaginary_axis"}
    if r.float_verdict != "undecided":
        assert (r.float_verdict == "stable") == (c.verdict == "stable")


@pytest.mark.parametrize("directed", [False, True])
def test_analyze_exact_end_to_end_on_the_grid_ranks_only(directed):
    a = grid_4x4(directed).analyze(exact=True)
    assert a.certified and a.infinitesimally_rigid and a.persistent == (not directed)


def test_analyze_exact_end_to_end_on_the_undirected_grid():
    # Formation.analyze(exact=True) (today: through stability(exact=True)) on the typed certificate.
    a = grid_4x4(False).analyze(exact=True)
    assert a.certified and a.infinitesimally_rigid and a.persistent


def test_ranks_only_certificate_matches_the_full_one():
    data = json.loads((DATA / "unstable_rigid_persistent_prop1.json").read_text())
    full = certify(data["positions"], data["edges"])
    ranks = certify(data["positions"], data["edges"], stability=False)
    for key in (
        "dim",
        "rigidity_rank",
        "laplacian_rank",
        "rigid_rank",
        "infinitesimally_rigid",
        "persistent",
        "scale",
        "zero_geometric_multiplicity",
    ):
        assert getattr(ranks, key) == getattr(full, key), key
    assert full != ranks and full == certify(data["positions"], data["edges"]) and (full == "x") is False
    assert "stability not certified" in ranks.summary() and ranks.to_dict()["charpoly"] is None
    assert repr(full).startswith("ExactCertificate(dim=8") and "verdict='unstable'" in repr(full)
    with pytest.raises(AttributeError):
        full.verdict = "stable"


def test_certificate_values_are_ints_and_fractions():
    c = certify([[-1, 1], [1, 1], [1, -1], [-1, -1]], [(0, 3), (0, 1), (1, 2), (2, 3), (1, 3)])
    assert all(type(x) is Fraction for x in c.charpoly + c.routh_first_column)
    assert type(c.scale) is int and c.to_dict()["charpoly"][3] == "-1/2"
