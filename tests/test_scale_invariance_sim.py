"""Issue 14: `simulate` with the bearing-only law and with leaders gives the same run from 1e-300
to 1e300 (python/bearingrs/_scaling.py: positions scale by s; for the bearing-only law time
scales by s too, velocities do not)."""

import bearingrs as br
import numpy as np
import pytest
from bearingrs import _scaling

SCALES = [1e-300, 2.0**-990, 1e-200, 1e-160, 1e160, 1e200, 2.0**990, 1e300]


def fig4a():
    g = br.examples.paper("fig4a")
    rng = np.random.default_rng(3)
    p0 = g.positions * 1.2 + 0.1 * rng.standard_normal(g.positions.shape)
    return g, p0


def scaled(f, s):
    return br.Formation(f.positions * s, f.edges)


def same_run(ref, run, s, *, time_scales, velocity_scales, rtol):
    """`run` (made at scale s) is `ref` (made at scale 1) mapped by the law's symmetry."""
    ts = s if time_scales else 1.0
    assert run.stop_reason == ref.stop_reason
    assert len(run.t) == len(ref.t)
    np.testing.assert_allclose(run.t / ts, ref.t, rtol=rtol, atol=0)
    np.testing.assert_allclose(run.positions / s, ref.positions, rtol=rtol, atol=rtol * np.abs(ref.positions).max())
    np.testing.assert_allclose(run.final_positions / s, ref.final_positions, rtol=rtol, atol=rtol)
    np.testing.assert_allclose(run.bearing_error / s, ref.bearing_error, rtol=rtol, atol=rtol * ref.bearing_error.max())
    cn = s if velocity_scales else 1.0
    np.testing.assert_allclose(run.control_norm / cn, ref.control_norm, rtol=rtol, atol=rtol * ref.control_norm.max())
    assert np.isfinite(run.positions).all()


@pytest.mark.parametrize("method", ["rk45", "rk4"])
@pytest.mark.parametrize("s", SCALES)
def test_bearing_only_law_is_scale_invariant(method, s):
    g, p0 = fig4a()
    t_end = 3.0
    ref = br.simulate(g, p0, t_end, law="bearing-only", method=method, max_records=50)
    run = br.simulate(scaled(g, s), p0 * s, t_end * s, law="bearing-only", method=method, max_records=50)
    exact = np.log2(s) == int(np.log2(s))
    same_run(ref, run, s, time_scales=True, velocity_scales=False, rtol=1e-12 if exact else 1e-7)
    if exact:
        assert int(run.steps[-1]) == int(ref.steps[-1])
    # The user's units: the run ended at t_end * s, the time unit of the bearing-only law.
    assert run.t[-1] == pytest.approx(t_end * s, rel=1e-15)
    assert run.dt == pytest.approx(ref.dt * s, rel=1e-7)


@pytest.mark.parametrize("s", [1e-300, 1e-160, 1e160, 1e300])
def test_bearing_only_control_tol_and_collision_distance_in_user_units(s):
    g, p0 = fig4a()
    ref = br.simulate(g, p0, 50.0, law="bearing-only", method="rk45", control_tol=1e-3, max_records=20)
    run = br.simulate(
        scaled(g, s), p0 * s, 50.0 * s, law="bearing-only", method="rk45", control_tol=1e-3, max_records=20
    )
    assert ref.stop_reason == "converged" == run.stop_reason
    assert run.t[-1] / s == pytest.approx(ref.t[-1], rel=1e-6)
    # A collision distance larger than the nearest neighbours is refused up front at every
    # scale, with the distances in the user's units.
    with pytest.raises(br.FormationError, match=r"collision distance 1\.000e1"):
        br.simulate(g, p0, 1.0, law="bearing-only", collision_distance=10.0)
    with pytest.raises(br.FormationError) as err:
        br.simulate(scaled(g, s), p0 * s, 1.0 * s, law="bearing-only", collision_distance=10.0 * s)
    assert "collision distance" in str(err.value)


@pytest.mark.parametrize("s", [1e-3, 4.0, 1e5])
def test_bearing_only_refusals_quote_the_users_units(s):
    # The bearing-only run is made at the canonical size; a refusal is re-asked with the user's
    # inputs so that its numbers are the user's.
    g, p0 = fig4a()
    with pytest.raises(br.FormationError) as err:
        br.simulate(scaled(g, s), p0 * s, 1.0 * s, law="bearing-only", collision_distance=10.0 * s)
    assert f"(collision distance {10.0 * s:.3e}".replace("e+0", "e").replace("e-0", "e-") in str(err.value)


@pytest.mark.parametrize("law", ["linear", "bearing-only"])
@pytest.mark.parametrize("s", SCALES)
def test_leader_runs_are_scale_invariant(law, s):
    g, p0 = fig4a()
    t_end = 2.0
    ts = s if law == "bearing-only" else 1.0
    moves = br.maneuver.maneuver([0.3, -0.1], 0.2)
    ref = br.simulate(g, p0, t_end, law=law, leaders=[0, 2], leader_positions=moves, method="rk45", max_records=30)
    # The same maneuver in the user's units at scale s: velocity (length / time) scales by s / ts,
    # the rate (1 / time) by 1 / ts.
    moves_s = br.maneuver.maneuver([0.3 * s / ts, -0.1 * s / ts], 0.2 / ts)
    run = br.simulate(
        scaled(g, s),
        p0 * s,
        t_end * ts,
        law=law,
        leaders=[0, 2],
        leader_positions=moves_s,
        method="rk45",
        max_records=30,
    )
    exact = np.log2(s) == int(np.log2(s))
    same_run(
        ref, run, s, time_scales=law == "bearing-only", velocity_scales=law == "linear", rtol=1e-11 if exact else 1e-6
    )


@pytest.mark.parametrize("s", [1e-300, 1e300])
def test_leader_path_function_is_called_in_user_units(s):
    g, p0 = fig4a()
    start = p0[[0, 2]]
    seen = []

    def path(t):
        seen.append(t)
        return start + np.array([[0.2, 0.0]]) * t

    def path_s(t):
        seen.append(t / s)
        return (start + np.array([[0.2, 0.0]]) * (t / s)) * s

    ref = br.simulate(g, p0, 1.0, law="bearing-only", leaders=[0, 2], leader_positions=path, method="rk45")
    n_ref = len(seen)
    run = br.simulate(
        scaled(g, s), p0 * s, 1.0 * s, law="bearing-only", leaders=[0, 2], leader_positions=path_s, method="rk45"
    )
    assert max(seen[n_ref:]) == pytest.approx(1.0, rel=1e-12)  # the user's times, not the run's
    same_run(ref, run, s, time_scales=True, velocity_scales=False, rtol=1e-6)


def test_unstable_linear_run_diverges_at_every_scale():
    # The linear law's normalization (earlier work) still holds with the shared helper.
    g, p0 = fig4a()
    for s in [1e-300, 1e300]:
        a = br.simulate(scaled(g, s), p0 * s, 5.0, max_records=10)
        b = br.simulate(g, p0, 5.0, max_records=10)
        assert a.stop_reason == b.stop_reason
        np.testing.assert_allclose(a.final_positions / s, b.final_positions, rtol=1e-7, atol=1e-9)


def test_run_scale_helpers():
    s = _scaling.choose("bearing-only", np.array([[1e300]]), np.array([[1.0]]), 1.0, False)
    assert s.position == s.time == 1e-300 == 1.0 / 1e300
    assert _scaling.choose("linear", np.array([[1e300]]), np.array([[1.0]]), 1.0, False).position == 2.0**-997
    assert _scaling.choose("linear", np.array([[1e300]]), np.array([[1.0]]), 1.0, False).time == 1.0
    # Tiny coordinates and a huge t_end: the rescaled t_end would overflow; no normalization.
    assert _scaling.choose("bearing-only", np.array([[1e-300]]), np.array([[1e-300]]), 1e300, False).trivial
    # The bearing-only law always runs at the canonical size; the linear law only outside the safe range.
    assert _scaling.choose("bearing-only", np.array([[4.0]]), np.array([[1.0]]), 1.0, False).position == 0.25
    assert _scaling.choose("bearing-only", np.array([[1.0]]), np.array([[0.5]]), 1.0, False).trivial
    assert _scaling.choose("linear", np.array([[3.0]]), np.array([[1.0]]), 1.0, False).trivial
