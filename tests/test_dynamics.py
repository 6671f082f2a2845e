"""The simulation driver: record budgets, memory refusal, metrics at recorded steps,
divergence, parameter safety and the typed results (bearingrs.dynamics in the Rust core)."""

import json
import math
import subprocess
import sys
from pathlib import Path

import bearingrs as br
import numpy as np
import pytest
import scipy.linalg
from bearingrs import _core, reference
from bearingrs.simulation import SimulationDiverged, simulate

DATA = Path(__file__).parent / "data"
P0 = np.array([[-1.5, 0.5], [0.5, 1.5], [1.8, -0.4], [-0.6, -1.6]])


def unstable_case():
    spec = json.loads((DATA / "unstable_rigid_persistent_prop1.json").read_text())
    f = br.Formation(np.array(spec["positions"], float), spec["edges"])
    return f, spec["expected"]["negative_eigenvalue_approx"]


def expm_solution(f, p0, t):
    lb = reference.bearing_laplacian(f.positions, f.edges)
    return (scipy.linalg.expm(-t * lb) @ np.asarray(p0, float).ravel()).reshape(f.n, f.d)


# --- recording budget ---------------------------------------------------------------------


def test_default_records_are_at_most_1000_evenly_spread_with_both_ends():
    f = br.examples.paper("fig4a")
    traj = simulate(f, P0, 60.0)
    steps = int(traj.steps[-1])
    assert steps > 1000 and len(traj.t) == br.simulation.DEFAULT_MAX_RECORDS == 1000
    assert traj.steps[0] == 0 and traj.t[0] == 0.0 and traj.t[-1] == 60.0
    np.testing.assert_array_equal(traj.steps, (np.arange(1000) * steps) // 999)
    assert traj.positions.shape == (1000, 4, 2)
    np.testing.assert_array_equal(traj.positions[0], P0)
    np.testing.assert_array_equal(traj.positions[-1], traj.final_positions)
    assert traj.info.max_records == 1000 and traj.info.record_every is None
    # More frames on request, every k-th step on request, fewer steps than frames: all of them.
    assert len(simulate(f, P0, 60.0, max_records=2500).t) == 2500
    assert len(simulate(f, P0, 60.0, max_records=2).t) == 2
    every = simulate(f, P0, 60.0, record_every=1000)
    assert np.all(np.diff(every.steps)[:-1] == 1000) and every.steps[-1] == steps
    short = simulate(f, P0, 1.0, dt=0.01)
    np.testing.assert_array_equal(short.steps, np.arange(101))


def test_rk45_frames_are_capped_and_spread_in_time():
    f = br.examples.paper("fig5a")
    traj = simulate(f, P0, 40.0, method="rk45", rtol=1e-10, max_records=21)
    assert traj.info.accepted_steps > 100
    assert 15 <= len(traj.t) <= 21 and traj.t[0] == 0.0 and traj.t[-1] == 40.0
    # Each record is the first accepted step at or after a multiple of 40 / 20 = 2.
    grid = np.floor(traj.t[1:-1] / 2.0 + 1e-12)
    assert np.all(np.diff(grid) >= 1)


def test_oversized_records_are_refused_before_the_run_naming_the_size(monkeypatch):
    f = br.examples.paper("fig4a")
    with pytest.raises(br.ResourceLimitError, match=r"needs \d+ bytes .* memory limit of 1000000 bytes") as info:
        simulate(f, P0, 1e5, dt=0.01, record_every=1, memory_limit=10**6)
    assert "record_every" in str(info.value) and "max_records" in str(info.value)
    assert isinstance(info.value, br.BearingrsError)
    monkeypatch.setenv("BEARINGRS_MEMORY_LIMIT", "1M")
    with pytest.raises(br.ResourceLimitError, match="BEARINGRS_MEMORY_LIMIT"):
        simulate(f, P0, 1e5, dt=0.01, record_every=1)
    assert simulate(f, P0, 1.0).info.memory_limit == 1 << 20
    monkeypatch.setenv("BEARINGRS_MEMORY_LIMIT", "plenty")
    with pytest.raises(br.ParameterError, match="BEARINGRS_MEMORY_LIMIT"):
        simulate(f, P0, 1.0)


def test_the_default_cap_keeps_recorded_positions_under_256_mib():
    # 5e6 coordinates per frame (40 MB): the default cap drops to 6 frames.
    n = 2_500_000
    p = np.zeros((n, 2))
    p[:, 0] = np.arange(n)
    core = _core.CoreFormation(p, np.zeros((0, 2), dtype=np.int64))
    sim = _core.Simulator(core, p, 1.0, dt=0.5)
    assert sim.step_info().max_records == (1 << 28) // (8 * 2 * n)


# --- metrics at recorded steps --------------------------------------------------------------


@pytest.mark.parametrize("method", ["rk4", "rk45"])
def test_recorded_metrics_equal_the_numpy_reference(method):
    rng = np.random.default_rng(5)
    p = rng.normal(size=(7, 3))
    edges = [(i, j) for i in range(7) for j in range(7) if i != j and rng.random() < 0.5]
    f = br.Formation(p, edges)
    p0 = rng.normal(size=(7, 3))
    traj = simulate(f, p0, 3.0, method=method, max_records=9)
    lb = reference.bearing_laplacian(f.positions, f.edges)
    for q, cn, be in zip(traj.positions, traj.control_norm, traj.bearing_error):
        assert cn == pytest.approx(np.linalg.norm(lb @ q.ravel()), rel=1e-12, abs=1e-15)
        assert be == pytest.approx(reference.bearing_error(f.positions, f.edges, q), rel=1e-12, abs=1e-15)
    # And the single driver's two integrators both land on exp(-L_B t) p0.
    scale = np.linalg.norm(p0)
    for k in (0, len(traj.t) // 2, -1):
        exact = expm_solution(f, p0, traj.t[k])
        tol = 1e-6 if method == "rk4" else 1e-4
        assert np.linalg.norm(traj.positions[k] - exact) <= tol * scale


# --- divergence -------------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["rk4", "rk45"])
def test_the_unstable_regression_case_stops_as_diverged(method):
    f, eigenvalue = unstable_case()
    rng = np.random.default_rng(0)
    p0 = f.positions + rng.normal(size=f.positions.shape)
    with pytest.raises(SimulationDiverged) as info:
        simulate(f, p0, 3000.0, method=method)
    traj = info.value.trajectory
    assert traj.stop_reason == "diverged" and traj.t[-1] < 3000.0
    scale = max(np.linalg.norm(p0), np.linalg.norm(f.positions))
    assert np.linalg.norm(traj.final_positions) < 2e6 * scale
    assert np.all(np.isfinite(traj.positions)) and np.all(np.isfinite(traj.control_norm))
    assert math.isnan(traj.error_bound)
    message = str(info.value)
    assert f"eigenvalue {eigenvalue:.6g} with negative real part" in message, message
    assert "no error bound" in traj.summary() or method == "rk45"


def test_cli_exits_nonzero_on_divergence_without_a_traceback(tmp_path):
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "bearingrs",
        "simulate",
        str(DATA / "unstable_rigid_persistent_prop1.json"),
        "--t-end",
        "3000",
        "--out",
        str(out),
        "--no-progress",
        "--no-plots",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    assert res.returncode == 1, (res.stdout, res.stderr)
    assert "diverged" in res.stderr and "negative real part" in res.stderr
    assert "Traceback" not in res.stderr
    assert "a-priori relative error bound" not in res.stdout
    back = br.simulation.Trajectory.load(out / "trajectory.npz")
    assert back.stop_reason == "diverged" and back.t[-1] < 3000.0


# --- no panics from user-driven values --------------------------------------------------------


@pytest.mark.parametrize("chunk", [1e20, float("inf"), 1e-300])
def test_huge_and_tiny_chunk_seconds_run(chunk):
    traj = simulate(br.examples.paper("fig4a"), P0, 2.0, chunk_seconds=chunk)
    assert traj.stop_reason == "t_end"


def test_advance_takes_any_budget_without_panicking():
    f = br.examples.paper("fig4a")
    sim = _core.Simulator(f._core, P0, 5.0)
    assert sim.advance(3, 1e300) is False and sim.step == 3
    assert sim.advance(2**200, float("inf")) is True
    for bad_steps in (-1, 1.5, True, "3"):
        with pytest.raises(br.ParameterError):
            sim.advance(bad_steps)
    for bad_seconds in (0.0, -1.0, float("nan"), float("-inf")):
        with pytest.raises(br.ParameterError):
            sim.advance(1, bad_seconds)
    with pytest.raises(br.ParameterError):
        _core.Simulator(f._core, P0, 5.0, record_every=-1)
    assert _core.Simulator(f._core, P0, 5.0, memory_limit=2**80).step_info().memory_limit == 2**64 - 1
    with pytest.raises(br.ParameterError, match="steps is more than"):
        simulate(f, P0, 1e300, dt=0.01)


# --- typed results ---------------------------------------------------------------------------


def test_results_are_frozen_typed_classes_with_reprs_and_equality():
    f = br.examples.paper("fig4a")
    sim = _core.Simulator(f._core, P0, 1.0, dt=0.1)
    sim.advance(100)
    info = sim.step_info()
    assert isinstance(info, _core.StepInfo) and info.method == "rk4" and info.steps == 10
    assert isinstance(info.bounds, _core.LaplacianBounds)
    assert info == sim.step_info() and info != "x" and "StepInfo(" in repr(info)
    with pytest.raises(AttributeError):
        info.dt = 3.0
    rec = sim.records()
    assert isinstance(rec, _core.SimulationRecords) and len(rec) == 11 and rec == sim.records()
    assert rec != 3 and "records=11" in repr(rec)
    choice = _core.choose_rk4_step(f._core, 1.0)
    assert isinstance(choice, _core.Rk4StepChoice) and choice.bounds == _core.laplacian_bounds(f._core)
    assert set(choice.bounds.to_dict()) == {"row_bound", "column_bound", "spectral_radius_bound", "norm_bound"}
    pred = f.final_formation(P0)
    assert isinstance(pred, br.FinalFormation) and pred.converges and pred == f.final_formation(P0)
    assert pred != None and "FinalFormation(" in repr(pred)  # noqa: E711
    assert pred.nonzero_eigenvalues.dtype == np.complex128 and isinstance(pred.min_real_part, complex)
    assert "p(inf) exists" in pred.summary()
    assert not hasattr(_core, "stream_triad_bandwidth") and not hasattr(_core, "AdaptiveSimulator")


def test_stubtest_is_clean_for_the_simulation_classes():
    names = (
        "Simulator",
        "StepInfo",
        "Rk4StepChoice",
        "LaplacianBounds",
        "SimulationRecords",
        "FinalFormation",
        "NoFinalFormationError",
        "laplacian_bounds",
        "choose_rk4_step",
        "apply_bearing_laplacian",
        "final_formation",
        "DEFAULT_MAX_RECORDS",
        "DEFAULT_RECORD_BYTES",
        "DEFAULT_DIVERGENCE_FACTOR",
    )
    res = subprocess.run(
        [sys.executable, "-m", "mypy.stubtest", "bearingrs._core"],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    errors = [line for line in res.stdout.splitlines() if line.startswith("error: bearingrs._core.")]
    mine = [line for line in errors if line.split()[1].removeprefix("bearingrs._core.").split(".")[0] in names]
    assert not mine, "\n".join(mine)


def test_the_generic_rk4_form_is_the_same_method_as_the_horner_fast_path():
    # The classic k1..k4 stages through the VectorField seam (what a nonlinear law will use) and
    # the Horner form of the linear law: the same polynomial, so the same trajectory to rounding.
    f = br.examples.paper("fig5a")
    fast = simulate(f, P0, 3.0, 0.01, max_records=7)
    generic = simulate(f, P0, 3.0, 0.01, max_records=7, method="rk4-classic")
    np.testing.assert_array_equal(fast.steps, generic.steps)
    np.testing.assert_allclose(generic.positions, fast.positions, rtol=0, atol=1e-13)
    np.testing.assert_allclose(generic.control_norm, fast.control_norm, rtol=1e-12)
    np.testing.assert_allclose(generic.bearing_error, fast.bearing_error, rtol=1e-12)
    assert generic.info.evaluations == fast.info.evaluations == 4 * 300
