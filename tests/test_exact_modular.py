"""Multi-modular exact certificates (issue 13: speed; issue 14: cost estimate, refusal, progress,
interruption). The certificate must stay a proof: the characteristic polynomial is compared with
independent exact computations (Fractions, Faddeev-LeVerrier) and with numpy."""

from __future__ import annotations

import time
from fractions import Fraction

import bearingrs as br
import numpy as np
import pytest
from bearingrs.exact import EXACT_MAX_SECONDS, certify, certify_formation, estimate_cost
from bearingrs.stability import stability


def workload(kind: str, n: int, seed: int = 7):
    """n agents in R^2 with two out-edges each (directed, with cycles)."""
    rng = np.random.default_rng(seed + 2 * n)
    if kind == "int":
        cells = rng.choice(21 * 21, size=n, replace=False)
        p = np.stack([cells // 21 - 10, cells % 21 - 10], axis=1).astype(float)
    else:
        p = rng.uniform(-1.0, 1.0, size=(n, 2))
    edges = [(i, int(j)) for i in range(n) for j in rng.choice([k for k in range(n) if k != i], size=2, replace=False)]
    return p, edges


def fraction_laplacian(p: list[list[Fraction]], edges) -> list[list[Fraction]]:
    n, d = len(p), len(p[0])
    L = [[Fraction(0)] * (n * d) for _ in range(n * d)]
    for i, j in edges:
        e = [p[j][a] - p[i][a] for a in range(d)]
        s = sum(x * x for x in e)
        for a in range(d):
            for b in range(d):
                v = (1 if a == b else 0) - e[a] * e[b] / s
                L[i * d + a][i * d + b] += v
                L[i * d + a][j * d + b] -= v
    return L


def faddeev_leverrier(A: list[list[Fraction]]) -> list[Fraction]:
    """det(x I - A), lowest degree first, in exact Fractions (independent of the Rust code)."""
    n = len(A)
    coeffs = [Fraction(0)] * (n + 1)
    coeffs[n] = Fraction(1)
    M = [[Fraction(0)] * n for _ in range(n)]
    for k in range(1, n + 1):
        # M_k = A M_{k-1} + c_{n-k+1} I
        M = [[sum(A[r][t] * M[t][c] for t in range(n)) for c in range(n)] for r in range(n)]
        for r in range(n):
            M[r][r] += coeffs[n - k + 1]
        AM = [[sum(A[r][t] * M[t][c] for t in range(n)) for c in range(n)] for r in range(n)]
        coeffs[n - k] = -sum(AM[r][r] for r in range(n)) / k
    return coeffs


@pytest.mark.parametrize("kind", ["int", "float"])
def test_charpoly_matches_independent_fraction_computation(kind):
    p, edges = workload(kind, 4)
    rows = [[Fraction(float(x)) for x in r] for r in p]
    c = certify(rows, edges)
    assert list(c.charpoly) == faddeev_leverrier(fraction_laplacian(rows, edges))
    # and the float polynomial
    L = br.Formation(p, edges).bearing_laplacian()
    L = L.toarray() if hasattr(L, "toarray") else np.asarray(L)
    assert np.allclose([float(x) for x in c.charpoly], np.poly(L)[::-1], atol=1e-9)


def test_float_positions_12_agents_fast_and_consistent():
    p, edges = workload("float", 12)
    f = br.Formation(p, edges)
    r = f.stability(exact=True)
    c = r.certificate
    assert r.certified and c.dim == 24 and not c.symmetric
    assert c.roots_left + c.roots_zero + c.roots_imaginary + c.roots_right == 24
    assert c.charpoly[-1] == 1 and c.charpoly[-2] == -len(edges)  # -trace L_B = -m (d - 1)
    if r.float_verdict != "undecided":
        assert (r.float_verdict == "stable") == (c.verdict == "stable")
    # Coefficients of det(x I - L_B) in floats against numpy's (different route entirely).
    assert np.allclose([float(x) for x in c.charpoly], np.poly(r.eigenvalues).real[::-1], rtol=1e-6, atol=1e-6)


def test_integer_positions_dn_48_certifies():
    p, edges = workload("int", 24)
    f = br.Formation(p, edges)
    r = f.stability(exact=True)
    c = r.certificate
    assert r.certified and c.dim == 48 and c.charpoly[-2] == -len(edges)
    assert c.roots_zero == c.zero_algebraic_multiplicity >= 3
    if r.float_verdict != "undecided":
        assert (r.float_verdict == "stable") == (c.verdict == "stable")


def test_cost_estimate_and_refusal_before_any_work():
    p, edges = workload("int", 5)
    e = estimate_cost(p.astype(int).tolist(), edges)
    assert e["dim"] == 10 and e["primes"] >= 1 and 0 < e["seconds"] < 1
    assert e["coefficient_bits"] > 0
    # Many out-edges per agent at 120-bit coordinates: huge coefficients, refused at once.
    rng = np.random.default_rng(1)
    big = [[Fraction(int(rng.integers(1, 2**62)) * 2**58 + 1, 2**60 + 2 * k + 1) for _ in range(2)] for k in range(24)]
    dense = [(i, j) for i in range(24) for j in range(24) if i != j]
    est = estimate_cost(big, dense)
    assert est["seconds"] > EXACT_MAX_SECONDS and est["coefficient_bits"] > 10**5
    t = time.perf_counter()
    with pytest.raises(br.ResourceLimitError, match="estimated to take about .* fewer bits"):
        certify(big, dense)
    with pytest.raises(br.ResourceLimitError, match="limit_denominator"):
        certify(p.astype(int).tolist(), edges, max_seconds=1e-12)
    assert time.perf_counter() - t < 10
    # The ranks alone are cheaper and are not refused at the same budget.
    assert certify(p.astype(int).tolist(), edges, stability=False, max_seconds=1e-3).verdict is None
    with pytest.raises(br.ParameterError, match="max_seconds"):
        certify(p.astype(int).tolist(), edges, max_seconds=-1)
    with pytest.raises(br.ParameterError, match="max_seconds"):
        stability(br.Formation(p, edges), exact=True, max_seconds=float("nan"))


def test_progress_callback_and_interruption():
    p, edges = workload("float", 8)
    seen = []
    c = certify_formation(br.Formation(p, edges), progress=lambda done, total: seen.append((done, total)))
    assert c.verdict in {"stable", "unstable", "imaginary_axis"}
    assert seen and seen[-1][0] == seen[-1][1] and all(a <= b for a, b in seen)
    assert [d for d, _ in seen] == sorted(d for d, _ in seen)

    def interrupt(done, total):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        certify_formation(br.Formation(p, edges), progress=interrupt)
    with pytest.raises(KeyboardInterrupt):
        stability(br.Formation(p, edges), exact=True, progress=interrupt)
    with pytest.raises(br.ParameterError, match="progress"):
        certify_formation(br.Formation(p, edges), progress="yes")
    # The default bar only appears after a second; progress=True forces it (tqdm on stderr).
    assert certify_formation(br.Formation(p, edges), progress=True) == c
