"""Simulations with leaders (leaders=, leader_positions=): exact leader paths, convergence to the
target, the steady-state lag of the linear law, scipy comparisons, bad input."""

import bearingrs as br
import numpy as np
import pytest
from bearingrs import reference
from scipy.integrate import solve_ivp
from strategies import diagonal_grid

SQUARE = np.array([[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]])
PAIRS = [(0, 3), (0, 1), (1, 2), (2, 3), (1, 3)]


def ibr_square():
    return br.Formation.undirected(SQUARE, PAIRS)


grid = diagonal_grid


def split(f, leaders):
    """L_ff, L_fl of the dense reference bearing Laplacian (agent order), follower indices."""
    n, d = f.positions.shape
    lb = reference.bearing_laplacian(f.positions, f.edges)
    followers = [i for i in range(n) if i not in set(leaders)]
    rows = lambda idx: np.concatenate([np.arange(i * d, (i + 1) * d) for i in idx])  # noqa: E731
    rf, rl = rows(followers), rows(leaders)
    return lb[np.ix_(rf, rf)], lb[np.ix_(rf, rl)], followers


MANEUVERS = [
    br.maneuver.translate([0.4, -0.3]),
    br.maneuver.scale(0.2, center=[0.5, 0.5]),
    br.maneuver.scale(-0.1, kind="linear"),
    br.maneuver.maneuver([0.1, 0.2], 0.15),
]


@pytest.mark.parametrize("law", ["linear", "bearing-only"])
@pytest.mark.parametrize("method", ["rk4", "rk45"])
@pytest.mark.parametrize("m", MANEUVERS, ids=repr)
def test_leaders_are_exactly_on_their_path_at_every_record(law, method, m):
    f = grid()
    p0 = f.positions * 1.2 + 0.1
    leaders = [0, 8]
    traj = br.simulate(f, p0, 3.0, law=law, method=method, leaders=leaders, leader_positions=m)
    assert traj.stop_reason == "t_end" and traj.leaders.tolist() == leaders
    start = p0[leaders]
    for t, frame in zip(traj.t, traj.positions):
        np.testing.assert_allclose(frame[leaders], m.positions(start, t), rtol=0, atol=1e-13 * (1 + t))


def test_a_python_callable_is_the_same_run_as_the_built_in_maneuver():
    f = grid()
    p0 = f.positions * 1.2 + 0.1
    m = br.maneuver.scale(0.2)
    start = p0[[0, 8]]
    calls = []

    def path(t):
        calls.append(t)
        return m.positions(start, t)

    a = br.simulate(f, p0, 2.0, leaders=[0, 8], leader_positions=m, dt=0.01)
    b = br.simulate(f, p0, 2.0, leaders=[0, 8], leader_positions=path, dt=0.01)
    assert np.abs(a.positions - b.positions).max() < 1e-13
    # Stage times only (t, t + h/2, t + h per RK4 step; repeated times are served from a cache).
    assert 200 <= len(calls) <= 3 * 200 + 2


def test_static_leaders_give_the_target_itself_for_an_ibr_target_with_two_leaders():
    f = grid()
    rng = np.random.default_rng(3)
    p0 = f.positions + 0.4 * rng.normal(size=f.positions.shape)
    leaders = [0, 8]  # smallest eigenvalue of L_ff 0.216 (with [0, 4] only 0.061: slow)
    p0[leaders] = f.positions[leaders]
    for law in ["linear", "bearing-only"]:
        traj = br.simulate(f, p0, 80.0, law=law, method="rk45", rtol=1e-10, leaders=leaders)
        assert np.abs(traj.final_positions - f.positions).max() < 1e-7, law
    # Leaders elsewhere: the followers go to p_f* = -L_ff^{-1} L_fl p_l (dense numpy).
    p_l = f.positions[leaders] * 2.0 + [1.0, -1.0]
    p0[leaders] = p_l
    lff, lfl, followers = split(f, leaders)
    want = -np.linalg.solve(lff, lfl @ p_l.ravel()).reshape(-1, 2)
    traj = br.simulate(f, p0, 80.0, method="rk45", rtol=1e-10, leaders=leaders)
    assert np.abs(traj.final_positions[followers] - want).max() < 1e-7
    # A pure scaling + translation of the target (a bearing-preserving motion): the followers
    # land on the same similar copy.
    assert np.abs(want - (f.positions[followers] * 2.0 + [1.0, -1.0])).max() < 1e-10


def test_steady_state_lag_of_the_linear_law_with_translating_leaders():
    # e_ss = -L_ff^{-1} (1 (x) v): the followers trail p_f*(t) = p_f*(0) + v t by it.
    f = grid()
    leaders = [0, 2, 6]
    v = np.array([0.3, -0.2])
    p0 = f.positions.copy()
    traj = br.simulate(
        f, p0, 60.0, method="rk45", rtol=1e-10, leaders=leaders, leader_positions=br.maneuver.translate(v)
    )
    lff, lfl, followers = split(f, leaders)
    t = traj.t[-1]
    p_l = f.positions[leaders] + v * t
    target_f = -np.linalg.solve(lff, lfl @ p_l.ravel()).reshape(-1, 2)
    lag = -np.linalg.solve(lff, np.tile(v, len(followers))).reshape(-1, 2)
    assert np.abs(traj.final_positions[followers] - target_f - lag).max() < 1e-7
    assert np.abs(lag).max() > 0.05  # the check is not vacuous


def test_linear_law_with_moving_leaders_matches_scipy():
    f = grid()
    leaders = [0, 8]
    m = br.maneuver.maneuver([0.2, 0.1], 0.1, center=[1.0, 1.0])
    rng = np.random.default_rng(5)
    p0 = f.positions + 0.3 * rng.normal(size=f.positions.shape)
    start = p0[leaders]
    lff, lfl, followers = split(f, leaders)

    def rhs(t, y):
        return -(lff @ y + lfl @ m.positions(start, t).ravel())

    ref = solve_ivp(rhs, (0.0, 5.0), p0[followers].ravel(), method="DOP853", rtol=1e-12, atol=1e-13)
    for method, opts in [("rk45", dict(rtol=1e-10, atol=1e-12)), ("rk4", dict(dt=1e-3))]:
        traj = br.simulate(f, p0, 5.0, method=method, leaders=leaders, leader_positions=m, **opts)
        assert np.abs(traj.final_positions[followers].ravel() - ref.y[:, -1]).max() < 1e-8, method


def test_bearing_only_law_with_moving_leaders_matches_scipy():
    f = grid()
    leaders = [0, 8]
    m = br.maneuver.translate([0.2, 0.1])
    rng = np.random.default_rng(6)
    p0 = f.positions + 0.2 * rng.normal(size=f.positions.shape)
    start = p0[leaders]
    n = len(p0)
    followers = [i for i in range(n) if i not in leaders]

    def rhs(t, y):
        p = np.empty((n, 2))
        p[followers] = y.reshape(-1, 2)
        p[leaders] = m.positions(start, t)
        return reference.bearing_only_field(f.positions, f.edges, p)[followers].ravel()

    ref = solve_ivp(rhs, (0.0, 4.0), p0[followers].ravel(), method="DOP853", rtol=1e-12, atol=1e-13)
    traj = br.simulate(
        f, p0, 4.0, law="bearing-only", method="rk45", rtol=1e-10, atol=1e-12, leaders=leaders, leader_positions=m
    )
    assert np.abs(traj.final_positions[followers].ravel() - ref.y[:, -1]).max() < 1e-8


def test_control_tol_applies_to_the_followers_velocity():
    f = grid()
    traj = br.simulate(f, f.positions * 1.3, 500.0, leaders=[0, 8], control_tol=1e-9)
    assert traj.stop_reason == "converged" and traj.final_control_norm <= 1e-9
    # Through Formation.simulate too.
    again = f.simulate(f.positions * 1.3, 500.0, leaders=[0, 8], control_tol=1e-9)
    assert np.array_equal(again.final_positions, traj.final_positions)


def raises_zero_division(t):
    return 1 / 0


@pytest.mark.parametrize(
    "options, error, match",
    [
        (dict(leaders=[9]), br.ParameterError, "out of range"),
        (dict(leaders=[-1]), br.ParameterError, "out of range"),
        (dict(leaders=[1, 1]), br.ParameterError, "repeated"),
        (dict(leaders=list(range(9))), br.ParameterError, "no followers"),
        (dict(leaders=[]), br.ParameterError, "empty"),
        (dict(leaders=[0.5]), br.ParameterError, "indices"),
        (dict(leaders=[True]), br.ParameterError, "indices"),
        (dict(leader_positions=br.maneuver.hold()), br.ParameterError, "needs leaders"),
        (dict(leaders=[0], leader_positions="north"), br.ParameterError, "leader_positions"),
        (dict(leaders=[0, 1], leader_positions=lambda t: np.zeros(4)), br.ParameterError, r"shape \(2, 2\)"),
        (dict(leaders=[0], leader_positions=lambda t: [["a", "b"]]), br.ParameterError, "numbers"),
        (dict(leaders=[0], leader_positions=lambda t: [[np.nan, 0.0]]), br.ParameterError, "non-finite"),
        (
            dict(leaders=[0], leader_positions=lambda t: [[0.0, 1.0 if t < 0.5 else np.inf]]),
            br.ParameterError,
            "non-finite",
        ),
        (dict(leaders=[0], leader_positions=raises_zero_division), ZeroDivisionError, "division"),
        (dict(leaders=[0], leader_positions=br.maneuver.translate([1.0, 2.0, 3.0])), br.ParameterError, r"R\^2"),
        (dict(leaders=[0], leader_positions=br.maneuver.scale(-1.0, kind="linear")), br.ParameterError, "scale"),
    ],
)
def test_bad_leader_input_is_a_clear_error(options, error, match):
    f = grid()
    with pytest.raises(error, match=match):
        br.simulate(f, f.positions * 1.1, 2.0, **options)


def test_maneuver_objects_validate_and_compare():
    with pytest.raises(br.ParameterError, match="kind"):
        br.maneuver.scale(0.1, kind="quadratic")
    with pytest.raises(br.ParameterError, match="finite"):
        br.maneuver.translate([np.nan, 0.0])
    assert br.maneuver.translate([1.0, 0.0]) == br.maneuver.translate([1.0, 0.0])
    assert br.maneuver.translate([1.0, 0.0]) != br.maneuver.scale(0.1)
    assert "Maneuver(" in repr(br.maneuver.scale(0.1))
    m = br.maneuver.scale(np.log(2.0), center=[0.0, 0.0])
    assert np.allclose(m.positions(np.array([[1.0, 2.0]]), 1.0), [[2.0, 4.0]])


def test_plots_draw_leaders_distinctly(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from bearingrs import plot

    f = grid()
    traj = br.simulate(
        f, f.positions * 1.2, 2.0, leaders=[0, 8], leader_positions=br.maneuver.translate([0.5, 0.0]), max_records=20
    )
    ax = plot.trajectory(traj)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert {"leader paths", "leaders"} <= set(labels)
    stars = [c for c in ax.collections if c.get_label() == "leaders"]
    assert len(stars) == 1 and np.allclose(stars[0].get_offsets(), traj.final_positions[[0, 8]])
    thick = [line for line in ax.lines if line.get_linewidth() > 2.0]
    assert len(thick) == 2
    plt.close(ax.figure)
    a, _ = plot.convergence(traj)
    assert "followers" in a.get_ylabel()
    plt.close(a.figure)
    assert plot.animate(traj, tmp_path / "led.gif", max_frames=4).stat().st_size > 1000
    # A leaderless trajectory has no leader entries.
    ax = plot.trajectory(br.simulate(f, f.positions * 1.2, 1.0))
    assert "leaders" not in [t.get_text() for t in ax.get_legend().get_texts()]
    plt.close(ax.figure)


@pytest.mark.parametrize("name", ["bearingrs.maneuver", "bearingrs.plot"])
def test_docstring_examples_of_the_maneuver_and_plot_modules(name):
    import doctest
    import importlib

    import matplotlib

    matplotlib.use("Agg")
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0


def _grid_file(tmp_path):
    import json

    f = grid()
    path = tmp_path / "grid.json"
    pairs = f.edges[f.edges[:, 0] < f.edges[:, 1]]
    path.write_text(json.dumps({"positions": f.positions.tolist(), "edges": pairs.tolist(), "directed": False}))
    return path


def test_cli_runs_leaders_maneuvers_laws_and_noise(tmp_path, capsys):
    from bearingrs.cli import main
    from bearingrs.simulation import Trajectory

    path = _grid_file(tmp_path)
    out = tmp_path / "run"
    argv = ["simulate", str(path), "--t-end", "2", "--no-progress", "--no-plots", "--out", str(out)]
    extra = ["--leaders", "0,8", "--maneuver", "translate:0.5,0", "--maneuver", "scale:0.1", "--law", "bearing-only"]
    assert main(argv + extra + ["--bearing-noise", "0.01", "--noise-seed", "3", "--dt", "0.01"]) == 0
    traj = Trajectory.load(out / "trajectory.npz")
    assert traj.law == "bearing-only" and traj.leaders.tolist() == [0, 8]
    p0 = traj.positions[0][[0, 8]]
    want = br.maneuver.maneuver([0.5, 0.0], 0.1).positions(p0, traj.t[-1])
    assert np.allclose(traj.final_positions[[0, 8]], want, atol=1e-12)
    assert "leaders [0, 8]" in capsys.readouterr().out
    # Static leaders, linear law, with plots.
    assert main(["simulate", str(path), "--t-end", "1", "--no-progress", "--out", str(out), "--leaders", "4"]) == 0
    assert (out / "trajectory.png").exists()


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--maneuver", "translate:1,0"], "--leaders"),
        (["--leaders", "0,x"], "agent indices"),
        (["--leaders", "0", "--maneuver", "spin:1"], "unknown maneuver"),
        (["--leaders", "0", "--maneuver", "translate:1,2,3"], "2 components"),
        (["--leaders", "0", "--maneuver", "translate:1,a"], "numbers"),
        (["--leaders", "0", "--maneuver", "scale:0.1", "--maneuver", "scale-linear:0.2"], "twice"),
        (["--leaders", "0", "--maneuver", "scale:0.1,0.2"], "one rate"),
        (["--leaders", "9"], "out of range"),
        (["--noise-seed", "3"], "--bearing-noise"),
        (["--bearing-noise", "0.1"], "bearing-only"),
        (["--law", "bearing-only", "--bearing-noise", "0.1", "--method", "rk45"], "fixed-step"),
    ],
)
def test_cli_errors_are_clear(tmp_path, capsys, extra, message):
    from bearingrs.cli import main

    path = _grid_file(tmp_path)
    argv = ["simulate", str(path), "--t-end", "1", "--no-progress", "--no-plots", "--out", str(tmp_path / "o")]
    assert main(argv + extra) == 2
    assert message in capsys.readouterr().err
