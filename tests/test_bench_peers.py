"""The benchmark peers (benches/peers.py) compute the same matrices as bearingrs, so the speed
ratios in benches/ compare equal work."""

import sys
from pathlib import Path

import bearingrs as br
import numpy as np
import pytest
from bearingrs import reference as ref

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benches"))
import peers  # noqa: E402
import workloads  # noqa: E402


@pytest.mark.parametrize("kind", ["knn3", "knn4", "knn4-undirected", "lattice"])
@pytest.mark.parametrize("d", [2, 3])
def test_peers_match_bearingrs(kind, d):
    p, e, undirected = workloads.workload(kind, 300, d, seed=3)
    f = br.Formation.undirected(p, e) if undirected else br.Formation(p, e)
    de = peers.directed(e, undirected)
    np.testing.assert_array_equal(f.edges, de)
    lb = f.bearing_laplacian()
    np.testing.assert_allclose(peers.bearing_laplacian(p, de).toarray(), lb.toarray(), atol=1e-14)
    np.testing.assert_allclose(peers.rigidity_matrix(p, de).toarray(), f.rigidity_matrix().toarray(), atol=1e-12)


def test_peer_rk4_matches_matrix_exponential():
    from scipy.linalg import expm

    f = br.examples.paper("fig4a")
    lb = f.bearing_laplacian()
    x0 = np.arange(8.0)
    x = peers.rk4(lb, x0, 0.01, 100)
    np.testing.assert_allclose(x, expm(-lb.toarray()) @ x0, atol=1e-9)


def test_lattice_is_rigid():
    p, e, _ = workloads.workload("lattice", 30, 2)
    assert br.Formation(p, e).is_infinitesimally_rigid()
    assert ref.is_infinitesimally_rigid(p, e)
