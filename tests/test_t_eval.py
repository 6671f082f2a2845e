"""`simulate(..., t_eval=...)`: records exactly at requested times, from the Dormand–Prince
continuous extension (rk45) or cubic Hermite interpolation (rk4), as `solve_ivp` users expect."""

import json

import bearingrs as br
import numpy as np
import pytest
from bearingrs.cli import main
from bearingrs.dense import as_t_eval, parse_t_eval
from scipy.integrate import solve_ivp
from scipy.linalg import expm

FIG4A = br.examples.paper("fig4a")
P0 = FIG4A.positions + np.array([[0.4, -0.3], [0.0, 0.5], [-0.6, 0.2], [0.3, 0.3]])


def closed_form(f, p0, times):
    """p(t) = expm(-t L_B) p0, (k, n, d)."""
    L = f.bearing_laplacian().toarray()
    return np.stack([(expm(-t * L) @ np.ravel(p0)).reshape(f.n, f.d) for t in times])


def test_times_are_exactly_t_eval_for_both_methods():
    times = np.array([0.0, 0.1, 0.1, 0.37, 1.0, 2.5, 3.0])  # duplicates allowed, as sorted input
    for method in ("rk4", "rk45"):
        traj = br.simulate(FIG4A, P0, 3.0, method=method, t_eval=times)
        assert np.array_equal(traj.t, times), method
        assert traj.positions.shape == (len(times), 4, 2)
        assert len(traj.control_norm) == len(traj.bearing_error) == len(times)
        assert np.array_equal(traj.positions[0], P0)  # t = 0 is the start itself
        assert np.array_equal(traj.positions[-1], traj.final_positions)  # t_end is the end state
        assert traj.stop_reason == "t_end"


def test_rk45_dense_output_matches_the_closed_form_between_steps():
    times = np.linspace(0.0, 6.0, 601)
    traj = br.simulate(FIG4A, P0, 6.0, method="rk45", rtol=1e-11, atol=1e-13, t_eval=times)
    # Far fewer steps than requested times: most points are interpolated.
    assert int(traj.info.accepted_steps) < len(times)
    err = np.abs(traj.positions - closed_form(FIG4A, P0, times)).max()
    assert err < 1e-9, err


def test_rk45_dense_output_is_as_accurate_as_scipy_dense_output():
    # Same tolerances, same pair: our interpolated points are no worse than solve_ivp's.
    times = np.linspace(0.0, 4.0, 41)
    L = FIG4A.bearing_laplacian().toarray()
    ref = solve_ivp(lambda t, y: -L @ y, (0.0, 4.0), P0.ravel(), method="RK45", t_eval=times, rtol=1e-6, atol=1e-9)
    exact = closed_form(FIG4A, P0, times)
    ours = br.simulate(FIG4A, P0, 4.0, method="rk45", rtol=1e-6, atol=1e-9, t_eval=times)
    err_scipy = np.abs(ref.y.T.reshape(-1, 4, 2) - exact).max()
    err_ours = np.abs(ours.positions - exact).max()
    assert err_ours < 1e-5 and err_ours < 10 * err_scipy, (err_ours, err_scipy)


def test_rk4_hermite_interpolation_is_fourth_order():
    # Midpoints of the steps (the worst place for the interpolant): error ~ dt^4.
    errors = []
    for dt in (0.1, 0.05):
        times = np.arange(dt / 2, 2.0, dt)
        traj = br.simulate(FIG4A, P0, 2.0, dt, t_eval=times)
        errors.append(np.abs(traj.positions - closed_form(FIG4A, P0, times)).max())
    ratio = errors[0] / errors[1]
    assert 10 < ratio < 24, errors  # 2^4 = 16
    tight = br.simulate(FIG4A, P0, 2.0, rtol=1e-11, t_eval=np.linspace(0, 1.9, 17) + 0.013)
    assert np.abs(tight.positions - closed_form(FIG4A, P0, tight.t)).max() < 1e-9


def _bearing_only_rhs(f):
    edges = f.edges
    gstar = f.bearings()

    def rhs(t, y):
        p = y.reshape(f.n, f.d)
        e = p[edges[:, 1]] - p[edges[:, 0]]
        g = e / np.linalg.norm(e, axis=1, keepdims=True)
        # u_i = -sum_j P_{g_ij} g*_ij = -sum_j (g* - g (g . g*))
        term = gstar - g * np.sum(g * gstar, axis=1, keepdims=True)
        u = np.zeros_like(p)
        np.add.at(u, edges[:, 0], -term)
        return u.ravel()

    return rhs


@pytest.mark.parametrize("method", ["rk45", "rk4"])
def test_nonlinear_law_at_requested_times_matches_solve_ivp(method):
    g = br.Formation.undirected(FIG4A.positions, [(0, 3), (0, 1), (1, 2), (2, 3), (1, 3)])
    start = g.positions * 1.5 + [0.3, -0.2]
    times = np.linspace(0.0, 3.0, 13) + 0.011
    times[-1] = 3.0
    ref = solve_ivp(
        _bearing_only_rhs(g), (0.0, 3.0), start.ravel(), method="DOP853", t_eval=times, rtol=1e-13, atol=1e-13
    )
    options = {"rtol": 1e-11, "atol": 1e-12} if method == "rk45" else {"dt": 0.005}
    traj = br.simulate(g, start, 3.0, method=method, law="bearing-only", t_eval=times, **options)
    assert np.array_equal(traj.t, times)
    assert np.abs(traj.positions - ref.y.T.reshape(-1, 4, 2)).max() < 1e-8


def test_metrics_are_those_of_the_interpolated_states_and_positions_are_optional():
    times = np.linspace(0.0, 3.0, 7) + 0.05
    full = br.simulate(FIG4A, P0, 3.2, method="rk45", t_eval=times)
    L = FIG4A.bearing_laplacian()
    for k in range(len(times)):
        p = full.positions[k]
        assert full.control_norm[k] == pytest.approx(np.linalg.norm(L @ p.ravel()), rel=1e-12)
        assert full.bearing_error[k] == pytest.approx(FIG4A.bearing_error(p), rel=1e-12, abs=1e-15)
    lean = br.simulate(FIG4A, P0, 3.2, method="rk45", t_eval=times, record_positions=False)
    assert lean.positions is None and np.array_equal(lean.t, times)
    assert np.array_equal(lean.control_norm, full.control_norm)
    assert np.array_equal(lean.final_positions, full.final_positions)


def test_requested_times_do_not_change_the_steps():
    plain = br.simulate(FIG4A, P0, 5.0, method="rk45", max_records=2)
    dense = br.simulate(FIG4A, P0, 5.0, method="rk45", t_eval=np.linspace(0, 5, 33))
    assert np.array_equal(plain.final_positions, dense.final_positions)
    assert plain.info.accepted_steps == dense.info.accepted_steps


def test_early_stop_keeps_the_times_reached_and_the_stop_state():
    times = np.linspace(0.0, 60.0, 13)
    traj = br.simulate(FIG4A, P0, 60.0, method="rk45", control_tol=1e-3, t_eval=times)
    assert traj.stop_reason == "converged"
    stop = traj.t[-1]
    assert np.array_equal(traj.t[:-1], times[times < stop])
    assert np.array_equal(traj.positions[-1], traj.final_positions)
    assert traj.control_norm[-1] <= 1e-3


def test_chunked_runs_give_the_same_records():
    times = np.linspace(0.0, 4.0, 50)
    one = br.simulate(FIG4A, P0, 4.0, t_eval=times)
    sim = br._core.Simulator(FIG4A._core, P0, 4.0, t_eval=times.tolist())
    while not sim.advance(7):  # budgets: a few steps per call
        pass
    rec = sim.take_records()
    assert np.array_equal(rec.t, one.t) and np.array_equal(rec.positions, one.positions)


def test_leaders_are_on_their_path_at_every_requested_time():
    move = br.maneuver.translate([0.5, 0.0])
    times = np.linspace(0.0, 4.0, 9) + 0.03
    run = br.simulate(FIG4A, P0, 4.1, method="rk45", leaders=[0, 2], leader_positions=move, t_eval=times)
    for k, t in enumerate(times):
        assert np.allclose(run.positions[k, [0, 2]], P0[[0, 2]] + [0.5 * t, 0.0], atol=1e-12)


@pytest.mark.parametrize(
    "t_eval, needle",
    [
        ([], "at least one"),
        ([0.5, 0.2], "sorted"),
        ([-0.1, 0.5], "outside"),
        ([0.5, 3.5], "outside"),
        ([0.0, float("nan")], "not finite"),
        ([[0.0, 1.0]], "1-D"),
        ("0,1", "1-D sequence"),
        (["a"], "real numbers"),
        (0.5, "1-D"),
    ],
)
def test_bad_t_eval_is_a_parameter_error(t_eval, needle):
    with pytest.raises(br.ParameterError, match=needle):
        br.simulate(FIG4A, P0, 3.0, t_eval=t_eval)


def test_t_eval_excludes_the_other_record_options_and_respects_the_memory_limit():
    with pytest.raises(br.ParameterError, match="record_every"):
        br.simulate(FIG4A, P0, 3.0, t_eval=[1.0], max_records=10)
    with pytest.raises(br.ParameterError, match="record_every"):
        br.simulate(FIG4A, P0, 3.0, t_eval=[1.0], record_every=2)
    with pytest.raises(br.ResourceLimitError, match="t_eval"):
        br.simulate(FIG4A, P0, 3.0, t_eval=np.linspace(0, 3, 10_000), memory_limit=10_000)


def test_a_saved_run_with_t_eval_round_trips(tmp_path):
    times = [0.0, 0.25, 1.5]
    traj = br.simulate(FIG4A, P0, 1.5, method="rk45", t_eval=times)
    back = br.Trajectory.load(traj.save(tmp_path / "run.npz"))
    assert back.t.tolist() == times and np.array_equal(back.positions, traj.positions)


def test_conversion_helpers():
    assert as_t_eval(np.arange(3)) == [0.0, 1.0, 2.0]
    assert parse_t_eval("0:2:3") == [0.0, 1.0, 2.0]
    assert parse_t_eval("1e-1,2") == [0.1, 2.0]
    for bad in ("0:1", "a,b", "0:1:0"):
        with pytest.raises(br.ParameterError, match="--t-eval"):
            parse_t_eval(bad)


def test_cli_records_at_the_requested_times(tmp_path, capsys):
    spec = tmp_path / "f.json"
    spec.write_text(
        json.dumps({"positions": FIG4A.positions.tolist(), "edges": FIG4A.edges.tolist(), "directed": True})
    )
    out = tmp_path / "run"
    assert (
        main(
            [
                "simulate",
                str(spec),
                "--t-end",
                "2",
                "--t-eval",
                "0:2:5",
                "--out",
                str(out),
                "--no-plots",
                "--no-progress",
            ]
        )
        == 0
    )
    traj = br.Trajectory.load(out / "trajectory.npz")
    assert traj.t.tolist() == [0.0, 0.5, 1.0, 1.5, 2.0]
    assert main(["simulate", str(spec), "--t-eval", "0:x:5", "--out", str(out), "--no-plots"]) != 0
    assert "--t-eval" in capsys.readouterr().err
