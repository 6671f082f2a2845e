"""The bearing-only law u_i = -sum_j P_{g_ij(t)} g*_ij (law="bearing-only"): field against the
numpy reference, invariants, convergence, scipy, collisions, noise."""

import bearingrs as br
import numpy as np
import pytest
from bearingrs import _core, reference
from bearingrs.simulation import Trajectory
from hypothesis import given
from scipy.integrate import solve_ivp
from strategies import formations, outputs_on_threads

SQUARE = np.array([[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]])
# Fig. 4(a)'s graph made undirected: infinitesimally bearing rigid in R^2.
PAIRS = [(0, 3), (0, 1), (1, 2), (2, 3), (1, 3)]


def ibr_square():
    return br.Formation.undirected(SQUARE, PAIRS)


def ibr_3d():
    """An octahedron-like undirected IBR formation in R^3 (every pair of 5 random points)."""
    rng = np.random.default_rng(4)
    p = rng.normal(size=(5, 3))
    return br.Formation.undirected(p, [(i, j) for i in range(5) for j in range(i + 1, 5)])


def invariants(p):
    c = p.mean(axis=0)
    return c, float(((p - c) ** 2).sum())


def normalized(p):
    """p centred and scaled to unit scale sum (the bearing-only law's limit is the target up to these)."""
    c, s = invariants(p)
    return (p - c) / np.sqrt(s)


@given(formations(dims=(2, 3, 4), max_n=12))
def test_rust_field_equals_the_numpy_reference(case):
    p_target, edges, undirected = case
    f = br.Formation.undirected(p_target, edges) if undirected else br.Formation(p_target, edges)
    rng = np.random.default_rng(len(edges))
    scale = np.abs(p_target).max() + 1.0
    p = p_target + rng.normal(size=p_target.shape) * scale
    want = reference.bearing_only_field(p_target, f.edges, p)
    got = _core.bearing_only_field(f._core, p)
    assert np.allclose(got, want, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(want).max()))


def test_field_vanishes_at_the_target_and_at_its_scalings_and_translations():
    f = ibr_square()
    for p in [SQUARE, 3.0 * SQUARE + [1.0, -2.0]]:
        assert np.abs(_core.bearing_only_field(f._core, p)).max() < 1e-15


@pytest.mark.parametrize("method", ["rk4", "rk45"])
@pytest.mark.parametrize("target", [ibr_square, ibr_3d])
def test_centroid_and_scale_sum_are_invariant_and_the_target_is_reached(method, target):
    f = target()
    rng = np.random.default_rng(1)
    p0 = f.positions * 1.4 + 0.3 * rng.normal(size=f.positions.shape) + 0.5
    c0, s0 = invariants(p0)
    opts = dict(dt=0.01) if method == "rk4" else dict(rtol=1e-11, atol=1e-13)
    traj = br.simulate(f, p0, 150.0, law="bearing-only", method=method, **opts)
    assert traj.stop_reason == "t_end" and traj.law == "bearing-only"
    for frame in traj.positions:
        c, s = invariants(frame)
        assert np.abs(c - c0).max() < 1e-12
        # Linear invariants are kept by any Runge-Kutta method (to rounding); the quadratic one
        # to the method's accuracy (RK4 at dt = 0.01: ~1e-11 over 15000 steps).
        assert abs(s - s0) < 1e-10 * s0
    # Converged to the target up to the invariant centroid and scale.
    assert np.abs(normalized(traj.final_positions) - normalized(f.positions)).max() < 1e-6
    assert traj.final_bearing_error < 1e-6 * traj.bearing_error[0]


def test_rk45_run_matches_scipy_solve_ivp_at_tight_tolerance():
    f = ibr_3d()
    rng = np.random.default_rng(2)
    p0 = f.positions + 0.5 * rng.normal(size=f.positions.shape)
    n, d = p0.shape

    def rhs(_t, y):
        return reference.bearing_only_field(f.positions, f.edges, y.reshape(n, d)).ravel()

    t_eval = np.linspace(0.0, 6.0, 7)
    ref = solve_ivp(rhs, (0.0, 6.0), p0.ravel(), method="DOP853", rtol=1e-12, atol=1e-13, t_eval=t_eval)
    for method, opts in [("rk45", dict(rtol=1e-10, atol=1e-12)), ("rk4", dict(dt=2e-3))]:
        traj = br.simulate(f, p0, 6.0, law="bearing-only", method=method, **opts)
        assert np.abs(traj.final_positions.ravel() - ref.y[:, -1]).max() < 1e-8, method


def test_a_collision_stops_the_run_with_its_time_and_no_nan():
    # Leader 0 translates straight into follower 1, whose bearing to it is already the
    # target's (so the follower stays put): they meet at t = 1.
    f = br.Formation.undirected([[-1.0, 0.0], [0.0, 0.0]], [(0, 1)])
    traj = br.simulate(
        f,
        f.positions,
        5.0,
        dt=1e-3,
        law="bearing-only",
        leaders=[0],
        leader_positions=br.maneuver.translate([1.0, 0.0]),
        collision_distance=1e-3,
    )
    assert traj.stop_reason == "collision"
    i, j, dist, t = traj.collision
    assert {i, j} == {0, 1} and dist <= 1e-3 and 0.99 <= t < 1.0
    assert traj.t[-1] <= t
    assert np.isfinite(traj.positions).all() and np.isfinite(traj.control_norm).all()
    assert "within" in traj.summary()
    # Coincident neighbours at the start are refused (the law is undefined there).
    with pytest.raises(br.FormationError, match="undefined"):
        br.simulate(f, [[0.0, 0.0], [0.0, 0.0]], 1.0, law="bearing-only")


def test_noise_is_seeded_and_independent_of_the_thread_count(tmp_path):
    f = ibr_square()
    p0 = SQUARE * 1.3 + 0.2
    run = lambda seed: (
        br.simulate(  # noqa: E731
            f, p0, 3.0, dt=0.01, law="bearing-only", bearing_noise=0.05, seed=seed
        ).final_positions
    )
    a, b, other = run(1), run(1), run(2)
    clean = br.simulate(f, p0, 3.0, dt=0.01, law="bearing-only").final_positions
    assert np.array_equal(a, b) and not np.array_equal(a, other)
    assert 1e-4 < np.abs(a - clean).max() < 0.5
    # A formation large enough for the parallel sweeps, run with 1 and with 2 threads.
    script = (
        "import bearingrs as br, numpy as np, sys\n"
        "n = 4000; t = np.linspace(0, 2 * np.pi, n, endpoint=False)\n"
        "p = np.c_[np.cos(t), np.sin(t)] * (1 + 0.1 * np.cos(7 * t))[:, None]\n"
        "pairs = [(i, (i + k) % n) for i in range(n) for k in (1, 2)]\n"
        "f = br.Formation.undirected(p, pairs)\n"
        "tr = br.simulate(f, p * 1.1 + 1e-4 * np.sin(np.arange(2 * n)).reshape(n, 2), 5e-4, dt=1e-4,\n"
        "                 law='bearing-only', bearing_noise=0.1, seed=7, max_records=2)\n"
        "np.save(open(sys.argv[1], 'wb'), tr.final_positions)\n"
    )
    outs = [np.load(out) for out in outputs_on_threads(script, tmp_path, ("1", "2"))]
    assert np.array_equal(outs[0], outs[1])


@pytest.mark.parametrize(
    "options, match",
    [
        (dict(law="bearing-only", bearing_noise=0.1, method="rk45"), "fixed-step"),
        (dict(law="bearing-only", bearing_noise=-0.1), "bearing_noise"),
        (dict(law="bearing-only", bearing_noise=float("nan")), "bearing_noise"),
        (dict(bearing_noise=0.1), "bearing-only"),
        (dict(law="bearing-only", seed=3), "seed"),
        (dict(law="bearing-only", bearing_noise=0.1, seed=-1), "seed"),
        (dict(law="bearing-only", collision_distance=-1.0), "collision_distance"),
        (dict(collision_distance=1e-3), "bearing-only"),
        (dict(law="bearing_only_typo"), "law"),
        (dict(law=3), "law"),
    ],
)
def test_bad_options_are_parameter_errors(options, match):
    with pytest.raises(br.ParameterError, match=match):
        br.simulate(ibr_square(), SQUARE * 1.2, 1.0, **options)


def test_default_rk4_step_and_reports_for_the_nonlinear_law():
    f = ibr_square()
    traj = br.simulate(f, SQUARE * 1.2 + 0.1, 2.0, law="bearing-only")
    assert np.isnan(traj.error_bound)  # no a-priori bound for a nonlinear field
    assert traj.dt <= traj.max_stable_dt
    info = traj.info
    assert np.isnan(info.bounds.row_bound) and info.bounds.spectral_radius_bound > 0


def test_trajectory_files_keep_law_leaders_and_collision(tmp_path):
    f = br.Formation.undirected([[-1.0, 0.0], [0.0, 0.0]], [(0, 1)])
    traj = br.simulate(
        f,
        f.positions,
        3.0,
        dt=1e-3,
        law="bearing-only",
        leaders=[0],
        leader_positions=br.maneuver.translate([1.0, 0.0]),
        collision_distance=1e-2,
    )
    assert traj.stop_reason == "collision"
    back = Trajectory.load(traj.save(tmp_path / "run.npz"))
    assert back.law == "bearing-only" and back.leaders.tolist() == [0]
    assert back.collision == traj.collision
    plain = br.simulate(f, f.positions * 1.1, 0.5)
    again = Trajectory.load(plain.save(tmp_path / "plain.npz"))
    assert again.law == "linear" and again.leaders is None and again.collision is None
