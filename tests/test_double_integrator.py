"""Double-integrator agents (dynamics="double-integrator"): closed forms of the linear law,
invariants of the bearing-only law, scipy solve_ivp at tight tolerances, the numpy reference,
leaders, bad input."""

import bearingrs as br
import numpy as np
import pytest
from bearingrs import reference
from scipy.integrate import solve_ivp

SQUARE = np.array([[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]])
PAIRS = [(0, 3), (0, 1), (1, 2), (2, 3), (1, 3)]
P0 = np.array([[-1.5, 0.5], [0.5, 1.5], [1.8, -0.4], [-0.6, -1.6]])
V0 = np.array([[0.2, -0.1], [0.0, 0.3], [-0.4, 0.1], [0.1, 0.2]])


def square():
    return br.Formation.undirected(SQUARE, PAIRS)


def scipy_run(f, p0, v0, kp, kv, t_end, law="linear", leaders=None, leader_path=None, leader_vel=None):
    n, d = p0.shape

    def rhs(t, y):
        p, v = y[: n * d].reshape(n, d).copy(), y[n * d :].reshape(n, d).copy()
        if leaders is not None:
            p[leaders] = leader_path(t)
        pd, vd = reference.double_integrator_field(f.positions, f.edges, p, v, kp, kv, law)
        if leaders is not None:
            pd[leaders] = 0.0
            vd[leaders] = 0.0
        return np.concatenate([pd.ravel(), vd.ravel()])

    y0 = np.concatenate([p0.ravel(), v0.ravel()])
    sol = solve_ivp(rhs, (0.0, t_end), y0, method="DOP853", rtol=1e-12, atol=1e-13)
    y = sol.y[:, -1]
    p, v = y[: n * d].reshape(n, d), y[n * d :].reshape(n, d)
    if leaders is not None:
        p[leaders] = leader_path(t_end)
        v[leaders] = leader_vel(t_end)
    return p, v


@pytest.mark.parametrize("method", ["rk4", "rk45"])
def test_undirected_linear_run_converges_to_the_projection_of_p0_plus_v0_over_kv(method):
    # Each mode of L_B obeys q'' + kv q' + kp lambda q = 0: the null-space part of p0 + v0/kv stays.
    f = square()
    kp, kv = 1.3, 1.7
    lb = reference.bearing_laplacian(f.positions, f.edges)
    null = reference.null_space(lb)
    proj = null @ null.T
    # rk4 with dt=None takes the (small) accuracy step of the linearization for rtol: give dt.
    step = {"dt": 0.01} if method == "rk4" else {}
    traj = br.simulate(
        f, P0, 80.0, method=method, rtol=1e-10, dynamics="double-integrator", kp=kp, kv=kv, v0=V0, **step
    )
    want = (proj @ (P0 + V0 / kv).ravel()).reshape(4, 2)
    assert traj.dynamics == "double-integrator" and traj.gains == (kp, kv)
    assert np.abs(traj.final_positions - want).max() < 1e-7
    assert np.abs(traj.final_velocities).max() < 1e-7
    # v0 = 0: the single integrator's final formation.
    rest = br.simulate(f, P0, 80.0, method=method, rtol=1e-10, dynamics="double-integrator", kp=kp, kv=kv, **step)
    single = br.simulate(f, P0, 80.0, method=method, rtol=1e-10)
    assert np.abs(rest.final_positions - single.final_positions).max() < 1e-7
    assert single.dynamics == "single-integrator" and single.final_velocities is None


@pytest.mark.parametrize("law", ["linear", "bearing-only"])
def test_centroid_follows_its_closed_form(law):
    # Undirected: the agents' law sums to 0, so cddot = -kv cdot: c(t) = c0 + cdot0 (1 - e^{-kv t}) / kv.
    f = square()
    kv = 0.8
    traj = br.simulate(
        f, P0, 6.0, method="rk45", rtol=1e-11, law=law, dynamics="double-integrator", kp=2.0, kv=kv, v0=V0
    )
    c0, w0 = P0.mean(axis=0), V0.mean(axis=0)
    want = c0 + np.outer((1 - np.exp(-kv * traj.t)) / kv, w0)
    assert np.abs(traj.positions.mean(axis=1) - want).max() < 1e-8
    assert traj.positions.shape == (len(traj.t), 4, 2)


@pytest.mark.parametrize("law", ["linear", "bearing-only"])
@pytest.mark.parametrize("method", ["rk4", "rk45"])
def test_matches_scipy_solve_ivp_at_tight_tolerances(law, method):
    f = square()
    kp, kv = 1.5, 0.7
    traj = br.simulate(
        f,
        P0,
        5.0,
        method=method,
        rtol=1e-11,
        dt=0.002 if method == "rk4" else None,
        law=law,
        dynamics="double-integrator",
        kp=kp,
        kv=kv,
        v0=V0,
    )
    p, v = scipy_run(f, P0, V0, kp, kv, 5.0, law)
    assert np.abs(traj.final_positions - p).max() < 1e-8
    assert np.abs(traj.final_velocities - v).max() < 1e-8


def test_with_translating_leaders_matches_scipy():
    f = square()
    leaders = [0, 2]
    vel = np.array([0.3, -0.2])
    start = P0[leaders]
    kp, kv = 2.0, 1.5
    traj = br.simulate(
        f,
        P0,
        4.0,
        method="rk45",
        rtol=1e-11,
        leaders=leaders,
        leader_positions=br.maneuver.translate(vel),
        dynamics="double-integrator",
        kp=kp,
        kv=kv,
    )
    p, v = scipy_run(
        f,
        P0,
        np.zeros_like(P0),
        kp,
        kv,
        4.0,
        leaders=leaders,
        leader_path=lambda t: start + vel * t,
        leader_vel=lambda t: np.tile(vel, (2, 1)),
    )
    assert np.abs(traj.final_positions - p).max() < 1e-8
    # Leaders: on their path, with the path's velocity (exact for a maneuver object).
    assert np.allclose(traj.positions[:, leaders], start + vel * traj.t[:, None, None], atol=1e-12)
    assert np.allclose(traj.final_velocities[leaders], vel, atol=1e-14)
    assert np.abs(traj.final_velocities - v).max() < 1e-8


def test_callable_leaders_get_finite_difference_velocities():
    f = square()
    traj = br.simulate(
        f,
        P0,
        1.0,
        leaders=[1],
        leader_positions=lambda t: [[0.5 + np.sin(t), 1.5]],
        dynamics="double-integrator",
    )
    assert abs(traj.final_velocities[1, 0] - np.cos(1.0)) < 1e-8
    assert abs(traj.final_velocities[1, 1]) < 1e-8


def test_rust_field_matches_the_numpy_reference_through_one_rk4_step():
    # One tiny classic RK4 step from (p, v): x1 = x0 + h f(x0) + O(h^2); compare f by differences.
    f = br.Formation(np.random.default_rng(3).normal(size=(6, 3)), [(i, (i + k) % 6) for i in range(6) for k in (1, 2)])
    rng = np.random.default_rng(4)
    p0, v0 = rng.normal(size=(6, 3)), rng.normal(size=(6, 3))
    for law in ["linear", "bearing-only"]:
        h = 1e-6
        traj = br.simulate(f, p0, h, dt=h, law=law, dynamics="double-integrator", kp=0.9, kv=1.1, v0=v0)
        pd, vd = reference.double_integrator_field(f.positions, f.edges, p0, v0, 0.9, 1.1, law)
        assert np.abs((traj.final_positions - p0) / h - (pd + 0.5 * h * vd)).max() < 1e-6
        assert np.abs((traj.final_velocities - v0) / h - vd).max() < 1e-4


def test_bad_input_is_refused():
    f = square()
    for kw in [
        {"kp": 0.0},
        {"kp": -1.0},
        {"kv": float("nan")},
        {"kv": float("inf")},
        {"v0": np.zeros((3, 2))},
        {"v0": np.full((4, 2), np.nan)},
    ]:
        with pytest.raises(br.ParameterError):
            br.simulate(f, P0, 1.0, dynamics="double-integrator", **kw)
    with pytest.raises(br.ParameterError, match="dynamics"):
        br.simulate(f, P0, 1.0, dynamics="triple-integrator")
    with pytest.raises(br.ParameterError, match="kv and v0"):
        br.simulate(f, P0, 1.0, kv=1.0)
    with pytest.raises(br.ParameterError, match="kp"):
        br.simulate(f, P0, 1.0, kp=1.0)
    with pytest.raises(br.ParameterError, match="tracking"):
        br.simulate(f, P0, 1.0, law="tracking", leaders=[0, 2], dynamics="double-integrator")


def test_save_load_keeps_dynamics_gains_and_final_velocities(tmp_path):
    f = square()
    traj = br.simulate(f, P0, 2.0, dt=0.01, dynamics="double-integrator", kp=1.3, kv=1.7, v0=V0)
    back = br.Trajectory.load(traj.save(tmp_path / "di.npz"))
    assert back.dynamics == "double-integrator" and back.gains == (1.3, 1.7)
    assert np.array_equal(back.final_velocities, traj.final_velocities)
    assert np.abs(traj.final_velocities).max() > 1e-3  # a run still moving: the field is not vacuous
    # The tracking law has no k_v: stored as NaN, read back as None.
    grid_f = br.Formation.undirected(
        np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]), [(0, 1), (0, 2), (1, 3), (2, 3), (0, 3)]
    )
    track = br.simulate(grid_f, grid_f.positions + 0.1, 1.0, dt=0.01, law="tracking", kp=2.0, leaders=[0, 3])
    back = br.Trajectory.load(track.save(tmp_path / "tr.npz"))
    assert back.gains == (2.0, None) and back.law == "tracking" and back.final_velocities is None
    # A single-integrator file reads back as one (and files from before dynamics existed too).
    single = br.Trajectory.load(br.simulate(f, P0, 1.0).save(tmp_path / "s.npz"))
    assert single.dynamics == "single-integrator" and single.gains is None and single.final_velocities is None


def test_load_refuses_velocities_of_the_wrong_shape(tmp_path):
    traj = br.simulate(square(), P0, 1.0, dt=0.01, dynamics="double-integrator", v0=V0)
    path = traj.save(tmp_path / "di.npz")
    z = dict(np.load(path))
    z["final_velocities"] = np.zeros((3, 2))
    np.savez(tmp_path / "bad.npz", **z)
    with pytest.raises(br.FormationError, match="final_velocities"):
        br.Trajectory.load(tmp_path / "bad.npz")
