"""Issue 14, "Wrong answers without a flag": persistence near degeneracy, extreme coordinates,
thread-count independence. Exact certificates (`bearingrs.exact`) are the oracle where they apply."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from fractions import Fraction
from pathlib import Path

import bearingrs as br
import numpy as np
import pytest
from bearingrs import exact
from hypothesis import given, settings
from hypothesis import strategies as st

DATA = Path(__file__).parent / "data"
SQUARE = np.array([[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]])
FIG4A = [(0, 3), (0, 1), (1, 2), (2, 3), (1, 3)]


def _analyze(f, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", br.AmbiguousRankWarning)
        return f.analyze(**kw)


# --- persistence near degeneracy ------------------------------------------------------------------

TRIANGLE = ([(0, 0), (1, 0), (2, Fraction(1, 10**6))], [(0, 1), (0, 2), (1, 2)])
CHAIN = (
    [(0, 0), (1, Fraction(1, 10**6)), (2, 0), (3, Fraction(1, 10**6))],
    [(0, 1), (0, 2), (1, 2), (1, 3), (2, 3)],
)


@pytest.mark.parametrize("case", [TRIANGLE, CHAIN], ids=["triangle", "chain"])
@pytest.mark.parametrize("method", ["dense", "sparse"])
def test_nearly_collinear_out_bearings_are_persistent(case, method):
    positions, edges = case
    cert = exact.certify(positions, edges, stability=False)
    assert cert.persistent and cert.infinitesimally_rigid
    f = br.Formation(np.array(positions, dtype=float), edges)
    a = _analyze(f, method=method)
    # Right, or flagged: never a silent wrong verdict.
    assert a.ambiguous or a.persistent == cert.persistent, a.summary()
    if method == "dense":
        assert not a.ambiguous and a.persistent and a.laplacian_rank == cert.laplacian_rank
        assert "kappa" in a.laplacian.describe() or any("kappa" in n for n in a.notes)


def _squeezed(seed: int, squeeze: float):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(4, 7))
    p = rng.integers(-9, 10, size=(n, 2)).astype(object)
    edges = set()
    for i in range(n):
        for j in rng.choice([k for k in range(n) if k != i], size=int(rng.integers(1, 4)), replace=False):
            edges.add((i, int(j)))
    edges = sorted(edges)
    exact_p = [[Fraction(int(x)), Fraction(int(y)) * Fraction(squeeze)] for x, y in p]
    return exact_p, edges


@pytest.mark.parametrize("squeeze", [1e-6, 1e-7, 1e-8])
def test_squeezed_random_digraphs_are_right_or_flagged(squeeze):
    wrong = []
    for seed in range(25):
        exact_p, edges = _squeezed(seed, squeeze)
        pts = np.array([[float(x), float(y)] for x, y in exact_p])
        if len({tuple(r) for r in pts}) < len(pts):
            continue
        try:
            f = br.Formation(pts, edges)
        except br.FormationError:
            continue
        cert = exact.certify(exact_p, edges, stability=False)
        for method in ("dense", "sparse"):
            a = _analyze(f, method=method)
            # Rank R_B at rtol may legitimately differ from the exact rank (a singular value
            # below rtol sigma_max is zero at that tolerance); persistence is what is tested here.
            if a.rigidity_rank != cert.rigidity_rank:
                continue
            if not a.ambiguous and a.persistent != cert.persistent:
                wrong.append((seed, method, a.persistent, cert.persistent))
    assert not wrong, wrong


def test_paper_non_persistent_figures_keep_their_verdict():
    f = br.examples.paper("fig5a")
    for method in ("dense", "sparse"):
        a = _analyze(f, method=method)
        assert not a.ambiguous and a.persistent is False and a.laplacian_rank == 4
    a = _analyze(f, method="dense")
    lb = f.bearing_laplacian().toarray()
    assert a.laplacian_null_space.shape[1] == 4
    assert np.linalg.norm(lb @ a.laplacian_null_space) < 1e-12


# --- extreme coordinates --------------------------------------------------------------------------

SCALES = [2.0**-990, 1e-300, 1e-160, 1e-154, 1.0, 1e154, 1e200, 1e300]


def _unstable_case():
    spec = json.loads((DATA / "unstable_rigid_persistent_prop1.json").read_text())
    return np.array(spec["positions"], dtype=float), [tuple(e) for e in spec["edges"]]


@pytest.mark.parametrize("scale", SCALES)
def test_verdicts_do_not_depend_on_the_scale(scale):
    p, edges = _unstable_case()
    f = br.Formation(p * scale, edges)
    for method in ("dense", "sparse"):
        a = _analyze(f, method=method)
        assert (a.infinitesimally_rigid, a.persistent, a.ambiguous) == (True, True, False), (scale, method)
    assert f.stability().verdict == "unstable"
    assert not f.final_formation(p * scale * 1.1).converges
    g = br.Formation(SQUARE * scale, FIG4A)
    q0 = np.random.default_rng(0).normal(size=(4, 2))
    ff = g.final_formation(q0 * scale)
    ref = br.Formation(SQUARE, FIG4A).final_formation(q0)
    assert ff.converges and ff.nullity == ref.nullity
    np.testing.assert_allclose(np.asarray(ff.positions) / scale, ref.positions, atol=1e-12)


@pytest.mark.parametrize("scale", SCALES)
@pytest.mark.parametrize("method", ["rk4", "rk45"])
def test_simulate_is_scale_equivariant(scale, method):
    g = br.Formation(SQUARE * scale, FIG4A)
    q0 = np.random.default_rng(0).normal(size=(4, 2))
    ref = br.Formation(SQUARE, FIG4A).simulate(q0, 5.0, method=method)
    t = g.simulate(q0 * scale, 5.0, method=method)
    assert t.stop_reason == ref.stop_reason == "t_end"
    np.testing.assert_allclose(t.positions[-1] / scale, ref.positions[-1], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(t.t, ref.t)
    np.testing.assert_allclose(t.control_norm / scale, ref.control_norm, rtol=1e-9, atol=1e-12)


def test_unstable_case_diverges_at_every_scale():
    p, edges = _unstable_case()
    p0 = p + np.random.default_rng(0).normal(size=p.shape)
    times = set()
    for scale in (1e-300, 1.0, 1e154, 1e300):
        f = br.Formation(p * scale, edges)
        with pytest.raises(br.SimulationDiverged) as info:
            f.simulate(p0 * scale, 3000.0)
        traj = info.value.trajectory
        assert traj.stop_reason == "diverged" and np.all(np.isfinite(traj.final_positions))
        times.add(float(traj.t[-1]))
    assert len(times) == 1, times


@settings(max_examples=15, deadline=None)
@given(
    exponent=st.integers(min_value=-300, max_value=300),
    seed=st.integers(min_value=0, max_value=2**16),
)
def test_scale_invariance_property(exponent, seed):
    scale = 10.0**exponent
    rng = np.random.default_rng(seed)
    n = 5
    p = rng.normal(size=(n, 2))
    edges = sorted(
        {(i, int(j)) for i in range(n) for j in rng.choice([k for k in range(n) if k != i], 2, replace=False)}
    )
    ref = br.Formation(p, edges)
    f = br.Formation(p * scale, edges)
    for method in ("dense", "sparse"):
        a, b = _analyze(ref, method=method), _analyze(f, method=method)
        assert (a.rigidity_rank, a.laplacian_rank, a.persistent, a.ambiguous) == (
            b.rigidity_rank,
            b.laplacian_rank,
            b.persistent,
            b.ambiguous,
        ), (scale, method)
    assert ref.stability().verdict == f.stability().verdict
    q0 = rng.normal(size=(n, 2))
    fa, fb = ref.final_formation(q0), f.final_formation(q0 * scale)
    assert fa.converges == fb.converges and fa.failed_condition == fb.failed_condition
    if fa.converges:
        np.testing.assert_allclose(np.asarray(fb.positions) / scale, fa.positions, rtol=1e-8, atol=1e-8)


# --- thread count ---------------------------------------------------------------------------------

_R150 = """
import warnings, numpy as np, bearingrs as br
warnings.simplefilter("ignore")
p = np.random.default_rng(1).normal(size=(4, 150))
a = br.Formation(p, [(0, 1), (1, 2), (2, 0), (3, 0)]).analyze(method="dense")
print(a.rigidity_rank, a.infinitesimally_rigid, a.persistent)
"""


def test_r150_dense_verdict_does_not_depend_on_the_thread_count():
    out = set()
    for threads in ("1", "2"):
        env = dict(os.environ, RAYON_NUM_THREADS=threads)
        r = subprocess.run([sys.executable, "-c", _R150], env=env, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        out.add(r.stdout.strip())
    assert out == {"448 False True"}, out
