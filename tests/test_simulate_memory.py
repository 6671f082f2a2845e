"""Memory of br.simulate (issue 13): no duplicated target data in the Trajectory."""

import bearingrs as br
import numpy as np
from bearingrs import _core


def test_trajectory_shares_the_formations_read_only_arrays():
    f = br.examples.paper("fig4a")
    traj = br.simulate(f, f.positions * 1.1, t_end=1.0, record_positions=False)
    assert traj.edges is f.edges
    assert traj.target_positions is f.positions
    assert not traj.edges.flags.writeable
    again = traj.target()
    assert np.array_equal(again.edges, f.edges) and np.array_equal(again.positions, f.positions)


def test_a_core_formation_target_gets_its_own_copies():
    f = br.examples.paper("fig4a")
    core = _core.CoreFormation(np.ascontiguousarray(f.positions), np.ascontiguousarray(f.edges), False)
    traj = br.simulate(core, f.positions * 1.1, t_end=1.0, record_positions=False)
    assert np.array_equal(traj.edges, f.edges)
    assert traj.edges is not f.edges and traj.edges.flags.writeable


def test_final_positions_do_not_depend_on_the_target_bearing_cache():
    # the operator reads bearings from the positions, or from the cache when it was filled
    f = br.generate.knn(3000, 4, d=2, seed=0)
    p0 = f.positions + 0.01 * np.random.default_rng(1).standard_normal(f.positions.shape)
    a = br.simulate(f, p0, t_end=0.05, record_positions=False)
    g = br.generate.knn(3000, 4, d=2, seed=0)
    g.bearings()  # fills the core formation's bearing cache, if bearings() goes through it
    b = br.simulate(g, p0, t_end=0.05, record_positions=False)
    assert np.array_equal(a.final_positions, b.final_positions)
    assert np.array_equal(a.control_norm, b.control_norm)
