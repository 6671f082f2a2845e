"""Formation dicts / JSON files (the CLI's format) and networkx labels: round trips, strict keys."""

import json

import bearingrs as br
import networkx as nx
import numpy as np
import pytest
from bearingrs import serialize
from hypothesis import given, settings
from strategies import formations


@settings(max_examples=40, deadline=None)
@given(formations(max_n=12))
def test_dict_and_json_round_trips_are_lossless(data):
    p, edges, undirected = data
    f = br.Formation.undirected(p, edges) if undirected else br.Formation(p, edges)
    d = f.to_dict()
    assert d["version"] == serialize.FORMAT_VERSION and set(d) == set(serialize.KEYS)
    back = br.Formation.from_dict(json.loads(json.dumps(d)))
    assert back.is_undirected == f.is_undirected
    np.testing.assert_array_equal(back.edges, f.edges)
    np.testing.assert_array_equal(back.positions, f.positions)  # repr of floats is exact in JSON
    G = f.to_networkx()
    assert type(G) is (nx.Graph if undirected else nx.DiGraph)
    nxback = br.Formation.from_networkx(G)
    assert np.array_equal(nxback.edges, f.edges) and nxback.is_undirected == f.is_undirected


def test_json_file_round_trip_is_what_the_cli_reads(tmp_path, capsys):
    from bearingrs.cli import main

    g = br.generate.lattice(2, 3)
    path = g.to_json(tmp_path / "g.json")
    back = br.Formation.from_json(path)
    assert back.is_undirected and np.array_equal(back.edges, g.edges)
    assert main(["analyze", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["m"] == g.m


@pytest.mark.parametrize(
    "bad, message",
    [
        ({"Directed": False}, "unknown key 'Directed' (did you mean 'directed'?)"),
        ({"postions": 1}, "unknown key 'postions'"),
        ({"edge": []}, "did you mean 'edges'"),
        ({"version": 2}, "unsupported format version 2"),
        ({"directed": "no"}, "'directed' must be true or false"),
    ],
)
def test_strict_keys(bad, message):
    data = {"positions": [[0, 0], [1, 0], [0, 1]], "edges": [[0, 1]], **bad}
    with pytest.raises(br.FormationError) as info:
        br.Formation.from_dict(data)
    assert message in str(info.value)


def test_one_based_edges_get_a_hint_and_0_based_errors_do_not():
    with pytest.raises(br.FormationError, match="look 1-based"):
        br.Formation.from_dict({"positions": [[0, 0], [1, 0], [0, 1]], "edges": [[1, 2], [2, 3]]})
    with pytest.raises(br.FormationError) as info:
        br.Formation.from_dict({"positions": [[0, 0], [1, 0], [0, 1]], "edges": [[0, 5]]})
    assert "1-based" not in str(info.value)
    with pytest.raises(br.FormationError, match="missing key"):
        br.Formation.from_dict({"positions": [[0, 0]]})
    with pytest.raises(br.FormationError, match="JSON object"):
        br.Formation.from_dict([1, 2])


def test_networkx_labels_round_trip_with_the_mapping():
    G = nx.Graph()
    G.add_edges_from([("b", "a"), ("a", "c"), ("c", "b"), ("c", "d")])
    f, labels = br.Formation.from_networkx(G, pos=nx.circular_layout(G, scale=2), return_labels=True)
    assert labels == list(G.nodes)
    H = f.to_networkx(labels=labels)
    assert set(H.nodes) == set(G.nodes) and {frozenset(e) for e in H.edges} == {frozenset(e) for e in G.edges}
    np.testing.assert_allclose(H.nodes["c"]["pos"], nx.circular_layout(G, scale=2)["c"])
    again, labels2 = br.Formation.from_networkx(H, return_labels=True)
    assert labels2 == labels and np.array_equal(again.edges, f.edges)
    D = nx.DiGraph([(("x", 1), ("y", 2)), (("y", 2), ("z", 3))])
    fd, lab = br.Formation.from_networkx(D, pos={v: (k, k * k) for k, v in enumerate(D)}, return_labels=True)
    assert list(fd.to_networkx(labels=lab).edges) == list(D.edges)
    with pytest.raises(br.FormationError, match="distinct"):
        f.to_networkx(labels=["a", "a", "b", "c"])
    with pytest.raises(br.FormationError, match="4 distinct"):
        f.to_networkx(labels=["a"])


def test_explore_case_files_still_load(tmp_path):
    from bearingrs.explore import explore

    r = explore(n=(4,), samples=40, seed=3, require_persistent=False)
    paths = [p for p in r.save(tmp_path) if p.name != "summary.json"]
    assert paths
    for path in paths:
        f = br.Formation.from_json(path)
        assert f.n == 4
