"""PyRigi interop (optional extra): round trip, and in R^2 infinitesimal bearing rigidity equals
PyRigi's infinitesimal (distance) rigidity."""

import bearingrs as br
import numpy as np
import pytest

pyrigi = pytest.importorskip("pyrigi")


def test_round_trip_keeps_positions_pairs_and_labels():
    g = br.generate.lattice(2, 3)
    F = g.to_pyrigi(labels=list("abcdef"))
    assert set(F.graph.nodes) == set("abcdef") and F.graph.number_of_edges() == g.m // 2
    back, labels = br.Formation.from_pyrigi(F, return_labels=True)
    assert labels == list("abcdef") and back.is_undirected
    np.testing.assert_allclose(back.positions, g.positions)
    assert {frozenset(e) for e in back.edges.tolist()} == {frozenset(e) for e in g.edges.tolist()}
    with pytest.raises(br.FormationError):
        br.Formation.from_pyrigi("not a framework")


@pytest.mark.parametrize(
    "f",
    [
        br.generate.henneberg(7, seed=2),
        br.generate.polygon(5, directed=False),
        br.generate.polygon(5, fan=True, directed=False),
        br.generate.lattice(3, 3, diagonals=False),
        br.generate.knn(12, 2, seed=4, directed=False),
        br.examples.paper("fig4a"),
    ],
)
def test_planar_bearing_rigidity_equals_distance_rigidity(f):
    assert f.to_pyrigi().is_inf_rigid() == f.is_infinitesimally_rigid()
