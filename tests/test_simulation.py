"""Simulation of the control law (3)/(4) and the predicted final formation."""

import argparse
import os
import signal
import threading

import bearingrs as br
import numpy as np
import pytest
import scipy.linalg
from bearingrs import _core
from bearingrs._reference_sim import bearing_error as ref_bearing_error
from bearingrs._reference_sim import bearing_laplacian_dense, rk4
from bearingrs.simulation import (
    NoFinalFormationError,
    SimulationDiverged,
    SimulationInterrupted,
    Trajectory,
    final_formation,
    simulate,
)
from hypothesis import given, settings
from hypothesis import strategies as st

P0 = np.array([[-1.5, 0.5], [0.5, 1.5], [1.8, -0.4], [-0.6, -1.6]])
PAPER = ["fig1a", "fig1b", "fig4a", "fig4b", "fig5a", "fig5b"]
# Found by a random search over small grid formations: L_B has the eigenvalue -0.1167
# (a counterexample to the conjecture of the paper's Sec. IV-C).
UNSTABLE = ([[-1.0, 3.0], [-1.0, -2.0], [1.0, 1.0], [3.0, 1.0]], [(0, 1), (1, 2), (2, 0), (2, 3), (3, 1)])
# Also found by search: the zero eigenvalue of this L_B is defective (Jordan chain).
DEFECTIVE = ([[2.0, 0.0], [1.0, 0.0], [0.0, 2.0], [2.0, 2.0]], [(0, 1), (0, 2), (1, 2), (1, 3), (3, 0)])


def exact(f, p0, t):
    L = bearing_laplacian_dense(f.positions, f.edges)
    return (scipy.linalg.expm(-L * t) @ np.asarray(p0, float).ravel()).reshape(f.n, f.d)


def random_formation(rng, n, d, density, undirected):
    p = rng.normal(size=(n, d)) * 2
    pairs = [(i, j) for i in range(n) for j in range(n) if i != j and (not undirected or i < j)]
    edges = [e for e in pairs if rng.random() < density]
    return br.Formation.undirected(p, edges) if undirected else br.Formation(p, edges)


# --- RK4 against exact solutions and the numpy reference ------------------------------------


@pytest.mark.parametrize("name", ["fig4a", "fig5a", "fig4b"])
def test_rk4_has_order_four_against_expm(name):
    f = br.examples.paper(name)
    ref = exact(f, P0, 2.0)
    errors = [np.linalg.norm(simulate(f, P0, 2.0, dt).final_positions - ref) for dt in (0.1, 0.05, 0.025, 0.0125)]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    # The observed order tends to 4 from the pre-asymptotic side.
    assert np.all(np.abs(orders - 4) < 0.25) and abs(orders[-1] - 4) < 0.06, (errors, orders)


def test_rk4_matches_the_numpy_reference_integrator_step_for_step():
    rng = np.random.default_rng(3)
    for _ in range(5):
        f = random_formation(rng, 6, 3, 0.5, undirected=False)
        p0 = rng.normal(size=(6, 3))
        traj = simulate(f, p0, 1.5, 0.01)
        ts, ps = rk4(bearing_laplacian_dense(f.positions, f.edges), p0, 1.5, 0.01)
        np.testing.assert_allclose(traj.t, ts, rtol=0, atol=1e-12)
        np.testing.assert_allclose(traj.positions.reshape(len(ts), -1), ps, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", PAPER)
@pytest.mark.parametrize("rtol", [1e-6, 1e-9])
def test_default_step_meets_rtol_on_the_paper_examples(name, rtol):
    f = br.examples.paper(name)
    p0 = f.positions + np.random.default_rng(len(name)).normal(size=f.positions.shape)
    traj = simulate(f, p0, 12.0, rtol=rtol, record_every=10**6, method="rk4")
    rel = np.linalg.norm(traj.final_positions - exact(f, p0, 12.0)) / np.linalg.norm(p0)
    assert rel <= rtol, (rel, traj.dt)
    assert traj.error_bound <= rtol * (1 + 1e-9)
    assert traj.dt <= traj.max_stable_dt


def test_too_large_step_is_rejected_with_the_largest_safe_step():
    f = br.examples.paper("fig4a")
    safe = _core.choose_rk4_step(f._core, 1.0).max_stable_dt
    bounds = _core.laplacian_bounds(f._core)
    assert safe == pytest.approx(2.5 / bounds.spectral_radius_bound)
    # The Gershgorin bound really bounds the spectral radius.
    rho = np.abs(np.linalg.eigvals(bearing_laplacian_dense(f.positions, f.edges))).max()
    assert rho <= bounds.spectral_radius_bound
    with pytest.raises(br.ParameterError, match="largest safe step is") as info:
        simulate(f, P0, 5.0, dt=1.01 * safe)
    stated = float(str(info.value).split("largest safe step is ")[1].split()[0])
    assert stated == pytest.approx(safe, rel=1e-6)
    traj = simulate(f, P0, 5.0, dt=safe)  # the limit itself is accepted and stays bounded
    assert np.all(np.isfinite(traj.final_positions))
    assert traj.control_norm[-1] < traj.control_norm[0]


# --- invariants ---------------------------------------------------------------------------


@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(3, 8),
    d=st.sampled_from([2, 3]),
    method=st.sampled_from(["rk4", "rk45"]),
)
@settings(max_examples=20)
def test_undirected_runs_keep_the_centroid_and_the_bearing_error_decays(seed, n, d, method):
    rng = np.random.default_rng(seed)
    f = random_formation(rng, n, d, 0.6, undirected=True)
    if f.m == 0:
        return
    p0 = rng.normal(size=(n, d)) * 3
    traj = simulate(f, p0, 5.0, record_every=5 if method == "rk4" else 1, method=method)
    # The centroid is a linear invariant (1 (x) I is in the left null space of L_B): every RK
    # method keeps it, whatever its steps.
    np.testing.assert_allclose(
        traj.positions.mean(axis=1), np.broadcast_to(p0.mean(axis=0), (len(traj.t), d)), atol=1e-12
    )
    # p^T L_B p = (1/2) sum_(i,j) |P(p_i - p_j)|^2 is nonincreasing (d/dt = -2 |L_B p|^2). RK4's
    # steps are inside its stability half-disk, so its energy never grows; an adaptive step may
    # probe the stability boundary, so for rk45 only the overall decay is asserted.
    energy = np.array([np.sum(f.edge_bearing_errors(p) ** 2) for p in traj.positions])
    if method == "rk4":
        assert np.all(np.diff(energy) <= 1e-12 * energy[0] + 1e-300)
    assert energy[-1] <= energy[0] * (1 + 1e-12) + 1e-300
    assert traj.bearing_error[-1] <= traj.bearing_error[0] + 1e-12


def test_recorded_metrics_are_their_definitions():
    f = br.examples.paper("fig5a")
    traj = simulate(f, P0, 3.0, record_every=7)
    L = f.bearing_laplacian()
    for p, cn, be in zip(traj.positions, traj.control_norm, traj.bearing_error):
        assert cn == pytest.approx(np.linalg.norm(L @ p.ravel()), rel=1e-12, abs=1e-15)
        assert be == pytest.approx(ref_bearing_error(f.positions, f.edges, p), rel=1e-12, abs=1e-15)
    assert traj.t[0] == 0.0 and traj.t[-1] == 3.0
    assert np.all(np.diff(traj.steps)[:-1] == 7) and traj.steps[-1] == round(3.0 / traj.dt)
    np.testing.assert_array_equal(traj.positions[0], P0)
    np.testing.assert_array_equal(traj.positions[-1], traj.final_positions)
    lean = simulate(f, P0, 3.0, record_every=7, record_positions=False)
    assert lean.positions is None
    np.testing.assert_array_equal(lean.bearing_error, traj.bearing_error)
    np.testing.assert_array_equal(lean.final_positions, traj.final_positions)


def test_control_tolerance_stops_the_run():
    f = br.examples.paper("fig4a")
    traj = simulate(f, P0, 500.0, control_tol=1e-5, record_every=50)
    assert len(traj.t) == 2 + int(traj.steps[-1]) // 50
    assert traj.stop_reason == "converged"
    assert traj.t[-1] < 500.0
    assert traj.control_norm[-1] <= 1e-5 < traj.control_norm[-2]


def test_ctrl_c_raises_keyboard_interrupt_with_the_run_so_far():
    f = br.examples.paper("fig4a")
    timer = threading.Timer(0.3, lambda: os.kill(os.getpid(), signal.SIGINT))
    timer.start()
    try:
        with pytest.raises(SimulationInterrupted) as info:
            simulate(f, P0, 1e7, dt=0.01, record_every=10**5, chunk_seconds=0.05)
    finally:
        timer.cancel()
    assert isinstance(info.value, KeyboardInterrupt)
    traj = info.value.trajectory
    assert traj.stop_reason == "interrupted"
    assert 0 < traj.t[-1] < 1e7
    np.testing.assert_array_equal(traj.positions[-1], traj.final_positions)


def test_unstable_formation_diverges_with_the_records_kept():
    f = br.Formation(*UNSTABLE)
    pred = final_formation(f, P0)
    assert pred.failed_condition == "nonzero_spectrum_in_open_right_half_plane"
    assert pred.min_real_part.real == pytest.approx(np.linalg.eigvals(bearing_laplacian_dense(*UNSTABLE)).real.min())
    assert pred.positions is None and "negative real part" in pred.reason
    with pytest.raises(SimulationDiverged) as info:
        simulate(f, P0, 20000.0, dt=0.05, record_every=1000)
    traj = info.value.trajectory
    assert traj.stop_reason == "diverged" and np.all(np.isfinite(traj.bearing_error))
    # Stopped as soon as ||p|| passed 1e6 x max(||p0||, ||p*||), long before overflow.
    scale = max(np.linalg.norm(P0), np.linalg.norm(f.positions))
    assert 1e6 * scale < np.linalg.norm(traj.final_positions) < 2e6 * scale
    assert np.isnan(traj.error_bound) and np.isnan(traj.error_estimate)
    assert "eigenvalue -0.11669" in str(info.value) and "negative real part" in str(info.value)


# --- predicted final formation --------------------------------------------------------------


@pytest.mark.parametrize("name", PAPER)
def test_final_formation_of_the_paper_examples_matches_a_long_run(name):
    f = br.examples.paper(name)
    pred = final_formation(f, P0 if f.n == 4 else P0[:3])
    p0 = P0 if f.n == 4 else P0[:3]
    assert pred.converges, pred.summary()
    traj = simulate(f, p0, 100.0, rtol=1e-9, max_records=2)
    assert np.linalg.norm(pred.positions - traj.final_positions) <= 1e-8 * np.linalg.norm(p0)
    # p(inf) is an equilibrium.
    assert np.linalg.norm(f.bearing_laplacian() @ pred.positions.ravel()) < 1e-12


def test_persistence_decides_whether_the_limit_is_bearing_equivalent():
    for name, equivalent in (("fig4a", True), ("fig5a", False)):
        f = br.examples.paper(name)
        err = f.bearing_error(final_formation(f, P0).positions)
        assert (err < 1e-12) == equivalent, (name, err)


@given(seed=st.integers(0, 2**32 - 1), undirected=st.booleans(), d=st.sampled_from([2, 3]))
@settings(max_examples=15)
def test_final_formation_agrees_with_long_rk4_runs_on_random_formations(seed, undirected, d):
    rng = np.random.default_rng(seed)
    f = random_formation(rng, int(rng.integers(3, 6)), d, float(rng.uniform(0.3, 0.8)), undirected)
    p0 = rng.normal(size=(f.n, f.d))
    pred = final_formation(f, p0)
    if not pred.converges or pred.min_real_part is None:
        return
    slowest = pred.min_real_part.real
    if slowest < 0.2:
        return  # needs a run too long for a unit test
    t_end = 23.0 / slowest
    traj = simulate(f, p0, t_end, rtol=1e-9, record_every=10**9, record_positions=False)
    rel = np.linalg.norm(traj.final_positions - pred.positions) / np.linalg.norm(p0)
    assert rel < 1e-8, (rel, pred.summary())
    # The prediction is also the exact solution's limit.
    late = exact(f, p0, 4 * t_end)
    assert np.linalg.norm(late - pred.positions) < 1e-9 * np.linalg.norm(p0)


def test_persistent_and_non_persistent_random_formations_are_both_covered():
    # Directed random formations, persistent or not (non-persistent ones are rare among random
    # digraphs: about 1 in 30 here), whose limit exists: the prediction matches long RK4 runs, and
    # the limit is bearing equivalent to the target exactly for the persistent ones.
    rng = np.random.default_rng(12)
    seen = {True: 0, False: 0}
    for _ in range(600):
        n = int(rng.integers(4, 6))
        f = random_formation(rng, n, 2, 0.6, undirected=False)
        persistent = f.is_persistent()
        if seen[persistent] >= 3:
            continue
        p0 = rng.normal(size=(n, 2))
        pred = final_formation(f, p0)
        if not pred.converges or pred.min_real_part is None or pred.min_real_part.real < 0.2:
            continue
        traj = simulate(f, p0, 23.0 / pred.min_real_part.real, rtol=1e-9, record_every=10**9)
        assert np.linalg.norm(traj.final_positions - pred.positions) < 1e-8 * np.linalg.norm(p0)
        assert (f.bearing_error(pred.positions) < 1e-10) == persistent
        seen[persistent] += 1
        if min(seen.values()) >= 3:
            break
    assert min(seen.values()) >= 3, seen


@pytest.mark.parametrize("seed", range(5))
def test_undirected_limit_is_the_orthogonal_projection(seed):
    rng = np.random.default_rng(seed)
    f = random_formation(rng, 6, 2, 0.5, undirected=True)
    p0 = rng.normal(size=(6, 2))
    pred = final_formation(f, p0)
    N = scipy.linalg.null_space(f.bearing_laplacian().toarray(), rcond=1e-10)
    np.testing.assert_allclose(pred.positions.ravel(), N @ (N.T @ p0.ravel()), atol=1e-12)
    assert pred.semisimplicity == pytest.approx(1.0)


def test_failed_conditions_are_reported_not_computed():
    f = br.Formation(*DEFECTIVE)
    pred = final_formation(f, P0)
    assert pred.positions is None and not pred.converges
    assert pred.failed_condition == "zero_eigenvalue_semisimple"
    assert pred.semisimplicity < pred.semisimple_tol
    assert "not semisimple" in pred.reason and "sigma_min" in pred.summary()
    # The defect is real: a long exact solution keeps growing (secular term t * v).
    growth = [np.linalg.norm(exact(f, P0, t)) for t in (50.0, 100.0, 200.0)]
    assert growth[0] < growth[1] < growth[2]
    with pytest.raises(NoFinalFormationError, match="not semisimple"):
        pred.require()


# --- files and validation ---------------------------------------------------------------------


def test_save_load_roundtrip_and_atomic_write(tmp_path, monkeypatch):
    traj = simulate(br.examples.paper("fig5a"), P0, 2.0, record_every=3)
    path = traj.save(tmp_path / "run.npz")
    back = Trajectory.load(path)
    for key in ("t", "steps", "positions", "control_norm", "bearing_error", "final_positions", "edges"):
        np.testing.assert_array_equal(getattr(back, key), getattr(traj, key))
    assert (back.dt, back.stop_reason, back.undirected) == (traj.dt, traj.stop_reason, False)
    assert back.target().bearing_error(P0) == pytest.approx(traj.bearing_error[0])
    before = path.read_bytes()

    def crash(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", crash)
    with pytest.raises(OSError, match="disk full"):
        traj.save(path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.npz"]


def test_load_rejects_foreign_files(tmp_path):
    np.savez(tmp_path / "x.npz", a=np.zeros(3))
    with pytest.raises(br.FormationError, match="not a bearingrs trajectory"):
        Trajectory.load(tmp_path / "x.npz")
    (tmp_path / "y.npz").write_text("garbage")
    with pytest.raises(br.FormationError, match="not a readable bearingrs trajectory"):
        Trajectory.load(tmp_path / "y.npz")


@pytest.mark.parametrize(
    "kwargs, message, error",
    [
        ({"p0": np.zeros((3, 2))}, r"shape \(4, 2\)", br.FormationError),
        ({"p0": np.zeros((4, 3))}, r"shape \(4, 2\)", br.FormationError),
        ({"p0": [[np.nan, 0]] * 4}, "non-finite", br.FormationError),
        ({"t_end": 0.0}, "t_end", None),
        ({"t_end": float("inf")}, "t_end", None),
        ({"t_end": "1"}, "t_end must be a number", None),
        ({"dt": -0.1}, "dt", None),
        ({"rtol": 0.0}, "rtol", None),
        ({"record_every": 0}, "record_every", None),
        ({"record_every": -3}, "record_every", None),
        ({"record_every": 1.5}, "record_every", None),
        ({"record_every": True}, "record_every", None),
        ({"max_records": 1}, "max_records must be >= 2", None),
        ({"max_records": 2.0}, "max_records", None),
        ({"memory_limit": 0}, "memory_limit", None),
        ({"divergence_factor": 0.5}, "divergence_factor", None),
        ({"control_tol": -1.0}, "control_tol", None),
        ({"chunk_seconds": 0.0}, "chunk_seconds", None),
        ({"chunk_seconds": -1.0}, "chunk_seconds", None),
        ({"chunk_seconds": float("nan")}, "chunk_seconds", None),
        ({"method": "dopri5"}, "method must be 'rk45'", None),
        ({"method": 4}, "method must be", None),
        ({"method": "rk45", "dt": 0.1}, "chooses its own steps", None),
        ({"method": "rk45", "rtol": 1e-17}, r"rtol must be in \[", None),
        ({"method": "rk45", "atol": 0.0}, "atol must be finite and > 0", None),
        ({"method": "rk45", "atol": -1e-9}, "atol must be finite and > 0", None),
        ({"method": "RK45", "atol": float("nan")}, "atol must be finite and > 0", None),
        ({"method": "rk45", "first_step": 0.0}, "first_step", None),
        ({"method": "rk45", "first_step": 2.0}, "first_step = 2 exceeds the run length", None),
        ({"method": "rk45", "max_step": 0.0}, "max_step", None),
        ({"method": "rk45", "max_step": float("nan")}, "max_step", None),
        ({"atol": 1e-9}, "atol applies to method='rk45' only", None),
        ({"dt": 0.1, "max_step": 0.1}, "max_step applies to method='rk45' only", None),
        ({"ordering": "morton"}, "ordering must be", None),
        ({"ordering": 3}, "ordering must be a string", None),
    ],
)
def test_bad_input_is_rejected_clearly(kwargs, message, error):
    args = {"target": br.examples.paper("fig4a"), "p0": P0, "t_end": 1.0}
    args.update(kwargs)
    with pytest.raises(br.ParameterError if error is None else error, match=message):
        simulate(**args)


def test_target_must_be_a_formation():
    with pytest.raises(br.FormationError, match="Formation"):
        simulate("fig4a", P0, 1.0)
    with pytest.raises(br.FormationError, match=r"shape \(4, 2\)"):
        final_formation(br.examples.paper("fig4a"), P0[:2])


def test_core_formation_is_accepted_directly():
    core = _core.CoreFormation(np.ascontiguousarray(P0), np.array([[0, 1], [1, 2]], dtype=np.int64))
    traj = simulate(core, P0, 1.0)
    assert traj.bearing_error[0] < 1e-15 and traj.t[-1] == 1.0


# --- command line -----------------------------------------------------------------------------


def _run_cli(argv):
    from bearingrs.cli_simulate import add_simulate_parser

    parser = argparse.ArgumentParser()
    add_simulate_parser(parser.add_subparsers())
    args = parser.parse_args(["simulate", *argv])
    return args.handler(args)


@pytest.fixture
def target_file(tmp_path):
    path = tmp_path / "fig5a.json"
    path.write_text('{"positions": [[-1,1],[1,1],[1,-1],[-1,-1]], "edges": [[0,3],[1,0],[1,2],[2,3],[1,3]]}')
    return path


def test_cli_simulate_writes_trajectory_and_plots(tmp_path, target_file, capsys):
    p0 = tmp_path / "p0.npy"
    np.save(p0, P0)
    out = tmp_path / "out"
    assert _run_cli([str(target_file), "--p0", str(p0), "--t-end", "30", "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    traj = Trajectory.load(out / "trajectory.npz")
    assert f"final bearing error sum ||P_g*(p_i - p_j)|| = {traj.final_bearing_error:.6e}" in text
    assert f"final control norm ||L_B p|| = {traj.final_control_norm:.6e}" in text
    assert traj.final_bearing_error > 0.1 and traj.final_control_norm < 1e-6
    for name in ("convergence.png", "trajectory.png"):
        assert (out / name).stat().st_size > 10_000


@pytest.mark.parametrize("suffix", [".txt", ".csv", ".json", ".npz"])
def test_cli_reads_p0_in_several_formats(tmp_path, target_file, suffix, capsys):
    path = tmp_path / f"p0{suffix}"
    if suffix == ".txt":
        np.savetxt(path, P0)
    elif suffix == ".csv":
        np.savetxt(path, P0, delimiter=",")
    elif suffix == ".json":
        path.write_text(f'{{"p0": {P0.tolist()}}}')
    else:
        np.savez(path, p0=P0)
    out = tmp_path / "o"
    assert (
        _run_cli(
            [str(target_file), "--p0", str(path), "--t-end", "1", "--out", str(out), "--no-progress", "--no-plots"]
        )
        == 0
    )
    np.testing.assert_array_equal(Trajectory.load(out / "trajectory.npz").positions[0], P0)


def test_cli_seed_is_reproducible(tmp_path, target_file, capsys):
    for k in range(2):
        _run_cli(
            [
                str(target_file),
                "--seed",
                "7",
                "--t-end",
                "1",
                "--out",
                str(tmp_path / str(k)),
                "--no-progress",
                "--no-plots",
            ]
        )
    a, b = (Trajectory.load(tmp_path / str(k) / "trajectory.npz") for k in range(2))
    np.testing.assert_array_equal(a.positions, b.positions)


def test_cli_errors_are_clear(tmp_path, target_file):
    from bearingrs.cli import CliError

    bad_shape = tmp_path / "p.npy"
    np.save(bad_shape, np.zeros((3, 2)))
    with pytest.raises(CliError, match=r"expected \(4, 2\)"):
        _run_cli([str(target_file), "--p0", str(bad_shape), "--out", str(tmp_path / "o")])
    with pytest.raises(CliError, match="largest safe step"):
        _run_cli([str(target_file), "--dt", "5", "--out", str(tmp_path / "o")])
    with pytest.raises(CliError, match="no such file"):
        _run_cli([str(target_file), "--p0", str(tmp_path / "missing.npy"), "--out", str(tmp_path / "o")])
    garbage = tmp_path / "g.txt"
    garbage.write_text("1 2\n3\n")
    with pytest.raises(CliError, match="cannot read initial configuration"):
        _run_cli([str(target_file), "--p0", str(garbage), "--out", str(tmp_path / "o")])
    with pytest.raises(CliError):
        _run_cli([str(tmp_path / "nope.json"), "--out", str(tmp_path / "o")])


# --- adaptive Dormand-Prince 5(4) -----------------------------------------------------------

TWO_AGENTS = ([[0.0, 0.0], [1.0, 0.0]], [(0, 1)])


def test_rk45_two_agents_follow_the_closed_form():
    # One edge 0 -> 1 along e_x: P = diag(0, 1), so agent 0's y offset from agent 1 decays like
    # exp(-t) and nothing else moves.
    f = br.Formation(*TWO_AGENTS)
    p0 = np.array([[0.3, 2.0], [1.5, -0.5]])
    for t in (0.5, 3.0, 10.0):
        traj = simulate(f, p0, t, rtol=1e-10, method="rk45")
        expected = p0.copy()
        expected[0, 1] = p0[1, 1] + (p0[0, 1] - p0[1, 1]) * np.exp(-t)
        np.testing.assert_allclose(traj.final_positions, expected, rtol=0, atol=1e-9)
        assert traj.method == "rk45" and traj.t[-1] == t


@pytest.mark.parametrize("name", ["fig4a", "fig5a", "fig4b", "fig1a"])
@pytest.mark.parametrize("rtol", [1e-4, 1e-6, 1e-8, 1e-10])
def test_rk45_meets_the_tolerance_against_expm(name, rtol):
    f = br.examples.paper(name)
    p0 = f.positions + np.random.default_rng(len(name)).normal(size=f.positions.shape)
    traj = simulate(f, p0, 8.0, rtol=rtol, record_every=10**6, method="rk45")
    rel = np.linalg.norm(traj.final_positions - exact(f, p0, 8.0)) / np.linalg.norm(p0)
    # Tolerance proportionality: the global error follows rtol (a factor 10 of slack: the
    # control is per step and an estimate, module docs).
    assert rel <= 10 * rtol, (rel, traj.summary())
    assert np.isnan(traj.error_bound) and 0 < traj.error_estimate
    assert traj.info.max_error_norm <= 1.0
    assert traj.info.evaluations == 2 + 6 * (traj.info.accepted_steps + traj.rejected_steps)


def test_rk45_random_formations_against_expm():
    rng = np.random.default_rng(8)
    for trial in range(10):
        f = random_formation(rng, int(rng.integers(3, 7)), int(rng.integers(2, 4)), 0.6, undirected=trial % 2 == 0)
        p0 = rng.normal(size=(f.n, f.d))
        traj = simulate(f, p0, 3.0, rtol=1e-8, method="rk45")
        rel = np.linalg.norm(traj.final_positions - exact(f, p0, 3.0)) / np.linalg.norm(p0)
        assert rel < 1e-7, (trial, rel)


def test_rk45_propagates_a_fifth_order_solution():
    # Forced equal steps (first_step = max_step = h, tolerances so loose that nothing is
    # rejected): the global error falls like h^5.
    f = br.examples.paper("fig4a")
    ref = exact(f, P0, 2.0)
    errors = []
    for h in (0.2, 0.1, 0.05, 0.025):
        traj = simulate(f, P0, 2.0, rtol=0.5, atol=1e3, first_step=h, max_step=h, method="rk45")
        assert traj.rejected_steps == 0 and int(traj.steps[-1]) == round(2.0 / h)
        errors.append(np.linalg.norm(traj.final_positions - ref))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    # The observed order tends to 5 from the pre-asymptotic side.
    assert np.all(np.abs(orders - 5) < 0.45) and abs(orders[-1] - 5) < 0.15, (errors, orders)


def test_rk45_step_counts_scale_like_rtol_to_the_minus_one_fifth_and_match_solve_ivp():
    from scipy.integrate import solve_ivp

    f = br.examples.paper("fig4a")
    L = bearing_laplacian_dense(f.positions, f.edges)
    counts, theirs = [], []
    for rtol in (1e-5, 1e-7, 1e-9, 1e-11):
        atol = rtol * np.abs(P0).max()
        traj = simulate(f, P0, 10.0, rtol=rtol, atol=atol, method="rk45")
        sol = solve_ivp(lambda _t, x: -(L @ x), (0, 10.0), P0.ravel(), method="RK45", rtol=rtol, atol=atol)
        counts.append(traj.info.accepted_steps)
        theirs.append(sol.t.size - 1)
        # Same method, same error test: both land equally close to the exact solution.
        ref = exact(f, P0, 10.0).ravel()
        ours_err = np.linalg.norm(traj.final_positions.ravel() - ref)
        their_err = np.linalg.norm(sol.y[:, -1] - ref)
        assert ours_err <= 10 * their_err + 1e-14, (rtol, ours_err, their_err)
    counts, theirs = np.array(counts), np.array(theirs)
    assert np.all(counts <= 1.3 * theirs + 2) and np.all(counts >= 0.5 * theirs), (counts, theirs)
    slope = np.polyfit(np.log([1e-5, 1e-7, 1e-9, 1e-11]), np.log(counts), 1)[0]
    assert -0.25 < slope < -0.15, (counts, slope)


def _knn_formation(n, d, k=4, seed=0):
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    p = rng.random((n, d)) * n ** (1 / d)
    _, idx = cKDTree(p).query(p, k=k + 1)
    edges = np.column_stack([np.repeat(np.arange(n), k), idx[:, 1:].ravel()])
    return br.Formation(p, edges), p + 0.2 * rng.standard_normal(p.shape)


def test_rk45_on_a_large_reordered_formation_matches_expm_multiply_in_the_users_order():
    from scipy.sparse.linalg import expm_multiply

    f, p0 = _knn_formation(3000, 2)
    exact_big = expm_multiply(-1.5 * f.bearing_laplacian(), p0.ravel()).reshape(p0.shape)
    runs = {
        o: simulate(f, p0, 1.5, rtol=1e-8, record_positions=False, ordering=o, method="rk45")
        for o in ("auto", "identity", "rcm")
    }
    assert runs["auto"].info.ordering != "identity" and runs["identity"].info.ordering == "identity"
    for o, traj in runs.items():
        rel = np.linalg.norm(traj.final_positions - exact_big) / np.linalg.norm(p0)
        assert rel < 1e-7, (o, rel)
        # Renumbering changes only the rounding, not the step sequence.
        assert traj.info.accepted_steps == runs["identity"].info.accepted_steps
        np.testing.assert_allclose(
            traj.final_positions, runs["identity"].final_positions, rtol=0, atol=1e-12 * np.abs(p0).max()
        )
    # And far fewer steps than the a-priori RK4 step at the same accuracy.
    rk4_steps = _core.choose_rk4_step(f._core, 1.5, None, 1e-8).steps
    assert runs["auto"].info.accepted_steps * 10 < rk4_steps


def test_rk4_with_reordering_matches_the_unpermuted_run_and_the_numpy_reference():
    f, p0 = _knn_formation(2500, 3)
    import scipy.sparse as sp

    L = sp.csr_array(f.bearing_laplacian())
    runs = {o: simulate(f, p0, 0.3, 0.02, record_every=5, ordering=o) for o in ("auto", "hilbert", "rcm", "identity")}
    assert runs["auto"].info.ordering == "rcm"
    base = runs["identity"]
    # The numpy reference integrator (classic k1..k4 RK4), with the sparse L_B.
    x = p0.ravel().copy()
    h = 0.3 / 15
    ref = [x.copy()]
    for _ in range(15):
        k1 = -(L @ x)
        k2 = -(L @ (x + h / 2 * k1))
        k3 = -(L @ (x + h / 2 * k2))
        k4 = -(L @ (x + h * k3))
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        ref.append(x.copy())
    ref = np.array(ref)[[0, 5, 10, 15]].reshape(4, *p0.shape)
    scale = np.abs(p0).max()
    for o, traj in runs.items():
        np.testing.assert_array_equal(traj.positions[0], p0)  # records are in the user's order
        np.testing.assert_allclose(traj.positions, ref, rtol=0, atol=1e-12 * scale, err_msg=o)
        np.testing.assert_allclose(traj.positions, base.positions, rtol=0, atol=1e-13 * scale, err_msg=o)
        np.testing.assert_allclose(traj.control_norm, base.control_norm, rtol=1e-12)
        np.testing.assert_allclose(traj.bearing_error, base.bearing_error, rtol=1e-12)


def test_rk45_default_atol_is_relative_to_the_formation_size():
    f = br.examples.paper("fig4a")
    a = simulate(f, P0, 2.0, rtol=1e-7, method="rk45")
    assert a.atol == pytest.approx(1e-7 * np.abs(P0).max())
    b = simulate(f, 1000 * P0, 2.0, rtol=1e-7, method="rk45")
    # Scale invariance: the same steps for a scaled copy of the problem.
    assert b.info.accepted_steps == a.info.accepted_steps
    np.testing.assert_allclose(b.final_positions, 1000 * a.final_positions, rtol=1e-12, atol=1e-9)


def test_rk45_records_metrics_stops_and_roundtrips(tmp_path):
    f = br.examples.paper("fig5a")
    traj = simulate(f, P0, 40.0, rtol=1e-8, control_tol=1e-5, record_every=2, method="rk45")
    assert traj.stop_reason == "converged" and traj.t[-1] < 40.0
    assert traj.control_norm[-1] <= 1e-5 < traj.control_norm[-2]
    L = f.bearing_laplacian()
    for p, cn, be in zip(traj.positions, traj.control_norm, traj.bearing_error):
        assert cn == pytest.approx(np.linalg.norm(L @ p.ravel()), rel=1e-12, abs=1e-15)
        assert be == pytest.approx(ref_bearing_error(f.positions, f.edges, p), rel=1e-12, abs=1e-15)
    assert np.all(np.diff(traj.t) > 0) and np.all(traj.steps[1:-1] % 2 == 0)
    back = Trajectory.load(traj.save(tmp_path / "rk45.npz"))
    assert (back.method, back.rejected_steps, back.atol) == ("rk45", traj.rejected_steps, traj.atol)
    assert back.error_estimate == traj.error_estimate and np.isnan(back.error_bound)
    assert "an estimate, not a bound" in traj.summary()


def test_rk45_unstable_formation_raises_with_the_records_kept():
    f = br.Formation(*UNSTABLE)
    with pytest.raises(SimulationDiverged) as info:
        simulate(f, P0, 1e5, record_every=100, method="rk45")
    traj = info.value.trajectory
    assert traj.stop_reason == "diverged" and traj.t[-1] < 1e5
    assert np.all(np.isfinite(traj.t))


def test_cli_rk45_matches_the_exact_solution_and_rejects_rk4_options(tmp_path, target_file, capsys):
    from bearingrs.cli import CliError

    p0 = tmp_path / "p0.npy"
    np.save(p0, P0)
    out = tmp_path / "rk45"
    argv = [
        str(target_file),
        "--p0",
        str(p0),
        "--t-end",
        "3",
        "--method",
        "rk45",
        "--rtol",
        "1e-8",
        "--out",
        str(out),
        "--no-progress",
        "--no-plots",
    ]
    assert _run_cli(argv) == 0
    text = capsys.readouterr().out
    assert "adaptive RK45 steps" in text and "an estimate, not a bound" in text
    traj = Trajectory.load(out / "trajectory.npz")
    lb = br.examples.paper("fig5a").bearing_laplacian().toarray()
    exact = (scipy.linalg.expm(-3.0 * lb) @ P0.reshape(-1)).reshape(P0.shape)
    np.testing.assert_allclose(traj.positions[-1], exact, rtol=0, atol=1e-6 * np.abs(P0).max())
    with pytest.raises(CliError, match="--dt is for --method rk4"):
        _run_cli([str(target_file), "--method", "rk45", "--dt", "0.1", "--out", str(tmp_path / "o")])
    with pytest.raises(CliError, match="--atol is for --method rk45"):
        _run_cli([str(target_file), "--atol", "1e-9", "--out", str(tmp_path / "o")])
