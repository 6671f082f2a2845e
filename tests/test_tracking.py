"""The maneuver-tracking law (law="tracking", Zhao & Zelazo TCNS 2017): zero steady-state error for
moving leaders where the proportional law lags by LeaderFollower.tracking_lag(v), the implicit law
against the numpy reference, scipy, bad input."""

import bearingrs as br
import numpy as np
import pytest
from bearingrs import reference
from scipy.integrate import solve_ivp
from strategies import diagonal_grid

grid = diagonal_grid


LEADERS = [0, 2, 6]


@pytest.mark.parametrize("method", ["rk4", "rk45"])
def test_translation_is_tracked_with_zero_error_where_the_linear_law_lags(method):
    f = grid()
    v = np.array([0.3, -0.2])
    p0 = f.positions + 0.2 * np.sin(np.arange(18.0)).reshape(9, 2)
    lf = f.with_leaders(LEADERS)
    followers = lf.followers
    step = {"dt": 0.01} if method == "rk4" else {}
    kw = dict(method=method, rtol=1e-10, leaders=LEADERS, leader_positions=br.maneuver.translate(v), **step)
    track = br.simulate(f, p0, 30.0, law="tracking", kp=1.5, **kw)
    prop = br.simulate(f, p0, 60.0, **kw)
    assert track.law == "tracking" and track.gains == (1.5, None)
    t = track.t[-1]
    want = lf.target(p0[LEADERS] + v * t)
    assert np.abs(track.final_positions - want).max() < 1e-8
    # The proportional law trails the moving target by tracking_lag(v) (not vacuous: > 0.05).
    lag = lf.tracking_lag(v)
    want_prop = lf.target(p0[LEADERS] + v * prop.t[-1])[followers]
    assert np.abs(prop.final_positions[followers] - want_prop - lag).max() < 1e-7
    assert np.abs(lag).max() > 0.05


def test_error_decays_as_exp_minus_kp_t_for_any_leader_motion():
    # pdot_f = -kp (p_f - p_f*(t)) + pdot_f*(t): the error is e^{-kp t} times the initial one.
    f = grid()
    kp = 0.7
    m = br.maneuver.maneuver([0.1, 0.2], 0.15)
    p0 = f.positions * 1.1 + 0.3
    traj = br.simulate(
        f, p0, 4.0, method="rk45", rtol=1e-11, law="tracking", kp=kp, leaders=LEADERS, leader_positions=m
    )
    lf = f.with_leaders(LEADERS)
    start = p0[LEADERS]
    errs = np.array([traj.positions[k] - lf.target(m.positions(start, t)) for k, t in enumerate(traj.t)])
    for k in range(0, len(traj.t), 97):
        assert np.abs(errs[k] - np.exp(-kp * traj.t[k]) * errs[0]).max() < 1e-8


def test_velocities_solve_the_implicit_law_and_the_run_matches_scipy():
    # The numpy reference solves K_i pdot_i = sum_j P_g*_ij [pdot_j - kp (p_i - p_j)] densely.
    f = grid()
    kp = 1.2
    vel = np.array([0.4, 0.1])
    p0 = f.positions + 0.15 * np.cos(np.arange(18.0)).reshape(9, 2)
    start = p0[LEADERS]

    def rhs(t, y):
        p = y.reshape(9, 2).copy()
        p[LEADERS] = start + vel * t
        u = reference.tracking_field(f.positions, f.edges, LEADERS, p, np.tile(vel, (3, 1)), kp)
        u[LEADERS] = 0.0
        return u.ravel()

    sol = solve_ivp(rhs, (0.0, 3.0), p0.ravel(), method="DOP853", rtol=1e-12, atol=1e-13)
    want = sol.y[:, -1].reshape(9, 2)
    want[LEADERS] = start + vel * 3.0
    traj = br.simulate(
        f, p0, 3.0, method="rk45", rtol=1e-11, law="tracking", kp=kp, leaders=LEADERS,
        leader_positions=br.maneuver.translate(vel),
    )  # fmt: skip
    assert np.abs(traj.final_positions - want).max() < 1e-8


def test_callable_leaders_are_tracked_through_finite_difference_velocities():
    f = grid()
    start = f.positions[LEADERS]
    traj = br.simulate(
        f, f.positions, 20.0, law="tracking", kp=2.0, leaders=LEADERS,
        leader_positions=lambda t: start + [np.sin(0.2 * t), 0.1 * t],
    )  # fmt: skip
    lf = f.with_leaders(LEADERS)
    want = lf.target(start + [np.sin(4.0), 2.0])
    assert np.abs(traj.final_positions - want).max() < 1e-6


def test_conditions_are_checked():
    f = grid()
    with pytest.raises(br.ParameterError, match="needs leaders"):
        br.simulate(f, f.positions, 1.0, law="tracking")
    with pytest.raises(br.FormationError, match="L_ff"):
        br.simulate(f, f.positions, 1.0, law="tracking", leaders=[0])
    # Three agents on a line: the middle follower's neighbours are collinear, K_1 singular.
    line = br.Formation.undirected([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [1.0, 1.0]], [(0, 1), (1, 2), (3, 0), (3, 2)])
    with pytest.raises(br.FormationError, match="follower 1"):
        br.simulate(line, line.positions, 1.0, law="tracking", leaders=[0, 2])
    for kp in [0.0, -1.0, float("nan")]:
        with pytest.raises(br.ParameterError, match="kp"):
            br.simulate(f, f.positions, 1.0, law="tracking", leaders=LEADERS, kp=kp)
    with pytest.raises(br.ParameterError, match="bearing-only"):
        br.simulate(f, f.positions, 1.0, law="tracking", leaders=LEADERS, collision_distance=0.1)
