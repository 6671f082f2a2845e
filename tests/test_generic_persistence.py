"""Generic bearing persistence: modular ranks vs float ranks at random positions, the paper's
figures, Proposition 1, the greedy repair, input validation and the CLI."""

import json

import bearingrs as br
import numpy as np
import pytest
from bearingrs import FormationError, ParameterError, ResourceLimitError, reference
from bearingrs.cli import main
from bearingrs.persistence import GenericPersistence, generic_persistence, is_generically_persistent

FIG4A = [(0, 3), (0, 1), (1, 2), (2, 3), (1, 3)]
FIG4B = [(0, 3), (1, 0), (1, 2), (2, 3)]
FIG5A = [(0, 3), (1, 0), (1, 2), (2, 3), (1, 3)]
FIG5B = [(0, 3), (0, 1), (2, 1), (2, 3)]


def float_nullities(n, edges, d, rng):
    """dim Null(R_B), dim Null(L_B) at random real positions (numpy SVD ranks, reference module)."""
    p = rng.standard_normal((n, d))
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    if len(e) == 0:
        return d * n, d * n
    r = reference.numerical_rank(reference.rigidity_matrix(p, e))
    l_rank = reference.numerical_rank(reference.bearing_laplacian(p, e))
    return d * n - r, d * n - l_rank


def test_paper_figures():
    r = generic_persistence(4, FIG4A)
    assert isinstance(r, GenericPersistence) and r.rigid and r.persistent and r.repair == []
    assert r.failure_probability_bound == 0.0 and r.defect == 0
    r = generic_persistence(4, FIG4B)
    assert r.persistent and not r.rigid and (r.rigidity_nullity, r.laplacian_nullity) == (4, 4)
    r = generic_persistence(4, FIG5A)
    assert r.rigid and not r.persistent and r.defect == 1 and r.defect_agents == [1]
    assert r.laplacian_nullity == r.rigidity_nullity + 1 == 4
    assert 0 < r.failure_probability_bound < 1e-9
    # Fig. 5(b) is non-persistent only at its collinear positions; generically out-degree 2 in R^2.
    assert is_generically_persistent(4, FIG5B)
    assert not br.examples.paper("fig5b").analyze().persistent


def test_matches_float_ranks_on_random_digraphs():
    rng = np.random.default_rng(5)
    for _ in range(60):
        n = int(rng.integers(2, 6))
        d = int(rng.integers(2, 4))
        edges = [(i, j) for i in range(n) for j in range(n) if i != j and rng.random() < 0.45]
        r = generic_persistence(n, edges, d, seed=int(rng.integers(0, 2**63)))
        assert (r.rigidity_nullity, r.laplacian_nullity) == float_nullities(n, edges, d, rng), (n, d, edges)
        assert r.rigidity_rank == br.generic_rigidity(n, edges, d).rank if edges else True
        assert r.defect == r.laplacian_nullity - r.rigidity_nullity
        assert r.persistent == (r.defect == 0) and (r.defect_agents == []) == r.persistent


def test_repair_is_greedy_and_certified():
    r = generic_persistence(4, FIG5A)
    assert r.repair == [("reverse", 1, 0)]
    fixed = r.repaired_edges
    assert (0, 1) in fixed and (1, 0) not in fixed
    again = generic_persistence(4, fixed)
    assert again.persistent and again.rigid
    # a star with four out-edges in R^2 needs several changes; the result is persistent
    star = [(0, 1), (0, 2), (0, 3), (0, 4)]
    r = generic_persistence(5, star)
    assert not r.persistent and r.defect_agents == [0] and r.repair
    assert is_generically_persistent(5, r.repaired_edges)
    assert generic_persistence(5, star, repair=False).repair is None


def test_undirected_always_persistent_and_proposition_1_r2():
    k4 = [(i, j) for i in range(4) for j in range(4) if i != j]
    for d in (2, 3, 5):
        assert is_generically_persistent(4, k4, d)
    # out-degree <= 2 in R^2 (Proposition 1) vs R^3, where a rigid such digraph can fail
    rng = np.random.default_rng(2)
    for _ in range(40):
        edges = []
        for i in range(5):
            others = [j for j in range(5) if j != i]
            k = int(rng.integers(0, 3))
            edges += [(i, int(j)) for j in rng.choice(others, size=k, replace=False)]
        assert is_generically_persistent(5, edges, 2)


def test_report_access_and_determinism():
    r = generic_persistence(4, FIG5A, seed=3)
    assert r["defect"] == r.defect and set(r.keys()) == set(r.to_dict())
    assert r == generic_persistence(4, FIG5A, seed=3)
    assert r.positions.shape == (4, 2) and r.positions.dtype == np.int64
    assert "persistent=False" in repr(r)
    with pytest.raises(KeyError):
        r["nope"]
    with pytest.raises(AttributeError):
        r.defect = 0  # frozen


def test_validation():
    with pytest.raises(ParameterError):
        generic_persistence(1, [])
    with pytest.raises(ParameterError):
        generic_persistence(3, [(0, 1)], d=1)
    with pytest.raises(ParameterError):
        generic_persistence(3, [(0, 1)], trials=0)
    with pytest.raises(ParameterError):
        generic_persistence(3, [(0, 1)], trials=10**30)
    with pytest.raises(ParameterError):
        generic_persistence(3, [(0, 1)], bound=1)
    with pytest.raises(ParameterError):
        generic_persistence(3, [(0, 1)], seed=-1)
    with pytest.raises(FormationError):
        generic_persistence(3, [(0, 0)])
    with pytest.raises(FormationError):
        generic_persistence(3, [(0, 7)])
    with pytest.raises(FormationError):
        generic_persistence(3, [(0, -1)])
    with pytest.raises((ResourceLimitError, ParameterError)):
        generic_persistence(2**58, [(0, 1)])


def test_cli_generic_reports_persistence_and_repair(tmp_path, capsys):
    path = tmp_path / "g.json"
    path.write_text(json.dumps({"n": 4, "edges": FIG5A}))
    assert main(["generic", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["generically_rigid"] and not out["generically_persistent"]
    assert out["persistence_defect"] == 1 and out["defect_agents"] == [1]
    assert out["repair"] == [["reverse", 1, 0]]
    assert main(["generic", str(path)]) == 0
    text = capsys.readouterr().out
    assert "generically bearing persistent (as a digraph): no" in text and "reverse (1, 0)" in text
    path.write_text(json.dumps({"n": 4, "edges": FIG4A}))
    assert main(["generic", str(path)]) == 0
    assert "generically bearing persistent (as a digraph): yes" in capsys.readouterr().out
