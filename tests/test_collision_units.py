"""Issue 14: collision refusals and collision stops of `simulate` quote the user's units at
extreme scales (bearing-only runs are made at a canonical size, python/bearingrs/_scaling.py;
the core's distances are computed without overflow or underflow of their squares)."""

import re

import bearingrs as br
import numpy as np
import pytest

_REFUSAL = re.compile(r"are (\S+) apart \(collision distance (\S+)\)")


def _fig4a():
    g = br.examples.paper("fig4a")
    rng = np.random.default_rng(3)
    return g, g.positions * 1.2 + 0.1 * rng.standard_normal(g.positions.shape)


def _refusal_numbers(target, p0, t_end, **options) -> tuple[float, float, str]:
    with pytest.raises(br.FormationError) as err:
        br.simulate(target, p0, t_end, law="bearing-only", **options)
    text = str(err.value)
    match = _REFUSAL.search(text)
    assert match, text
    return float(match.group(1)), float(match.group(2)), text


@pytest.mark.parametrize("s", [1e-300, 1e-200, 1e200, 1e300])
def test_a_collision_refusal_quotes_distances_in_the_users_units(s):
    g, p0 = _fig4a()
    gap, distance, _ = _refusal_numbers(g, p0, 1.0, collision_distance=10.0)
    scaled = br.Formation(g.positions * s, g.edges)
    gap_s, distance_s, text = _refusal_numbers(scaled, p0 * s, 1.0 * s, collision_distance=10.0 * s)
    assert distance_s == pytest.approx(distance * s, rel=1e-3), text
    assert gap_s == pytest.approx(gap * s, rel=1e-3), text


@pytest.mark.parametrize("s", [1e-200, 1e200])
def test_the_default_collision_distance_scales_with_the_formation(s):
    # Two agents 1e-12 x the formation's size apart: closer than the default distance
    # (1e-9 x the RMS radius) at every scale, and the message says how far apart, in the user's
    # units (it said 0 apart / distance 1e-9 at 1e-200 and passed the check at 1e200).
    g, p0 = _fig4a()
    p0 = p0.copy()
    p0[1] = p0[0] + 1e-12
    gap, distance, _ = _refusal_numbers(g, p0, 1.0)
    scaled = br.Formation(g.positions * s, g.edges)
    gap_s, distance_s, text = _refusal_numbers(scaled, p0 * s, 1.0 * s)
    assert distance_s == pytest.approx(distance * s, rel=1e-6), text
    assert gap_s == pytest.approx(gap * s, rel=1e-3), text


@pytest.mark.parametrize("s", [1e-200, 1.0, 1e200])
def test_a_collision_stop_reports_the_users_distance_and_time(s):
    # Leader 0 translates into follower 1 at unit speed (velocities do not scale for the
    # bearing-only law; lengths and times do): they meet at t = s.
    f = br.Formation.undirected([[-s, 0.0], [0.0, 0.0]], [(0, 1)])
    traj = br.simulate(
        f,
        f.positions,
        5.0 * s,
        dt=1e-3 * s,
        law="bearing-only",
        leaders=[0],
        leader_positions=br.maneuver.translate([1.0, 0.0]),
        collision_distance=1e-3 * s,
    )
    assert traj.stop_reason == "collision"
    i, j, dist, t = traj.collision
    assert {i, j} == {0, 1}
    assert 0 < dist <= 1e-3 * s * (1 + 1e-9)
    assert 0.99 * s <= t < 1.0 * s
    summary = traj.summary()
    quoted = float(re.search(r"within (\S+) of each other at t = (\S+)", summary).group(1))
    assert quoted == pytest.approx(dist, rel=1e-3), summary
