"""The explorer (bearingrs.explore): determinism, filters, exact re-checks, CLI."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import bearingrs as br
import pytest
from bearingrs.cli_explore import add_explore_parser
from bearingrs.explore import ExploreCase, ExploreStats, explore, parse_n_range
from bearingrs.stability import stability

DATA = Path(__file__).parent / "data"

SCRIPT = """
import json, sys
from bearingrs.explore import explore
r = explore(n="4..5", samples=120, seed=11, keep=3, chunk=int(sys.argv[1]))
print(json.dumps([r.to_dict()["per_n"], [[c.sample for c in s.worst] for s in r.per_n.values()]]))
"""


def run_with_threads(threads: int, chunk: int) -> str:
    env = {**os.environ, "RAYON_NUM_THREADS": str(threads)}
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(chunk)], env=env, capture_output=True, text=True, check=True, timeout=300
    )
    return out.stdout


def test_deterministic_for_any_thread_count_and_chunking():
    assert run_with_threads(1, 120) == run_with_threads(2, 17)


def test_counts_add_up_and_kept_cases_pass_the_filters():
    r = explore(n=5, samples=150, seed=2, keep=4, require_proposition_1=True)
    s = r.per_n[5]
    assert s.generated == 150 == s.rejected + s.ambiguous + s.accepted
    assert s.accepted == s.stable + s.unstable + s.undecided
    assert len(s.worst) == min(4, s.accepted)
    assert [c.min_real_part for c in s.worst] == sorted(c.min_real_part for c in s.worst)
    for c in s.worst:
        f = c.formation()
        a = f.analyze()
        assert a.infinitesimally_rigid and a.persistent and f.satisfies_proposition_1()
        assert all(len([e for e in c.edges if e[0] == i]) in (1, 2) for i in range(c.n))
        assert (c.positions == c.positions.round()).all() and abs(c.positions).max() <= 10
        assert stability(f).verdict == c.verdict
        # The exact re-check agrees with every decided floating-point verdict.
        assert c.exact is not None and c.exact.infinitesimally_rigid and c.exact.persistent
        if c.verdict != "undecided":
            assert (c.verdict == "unstable") == (c.exact.verdict == "unstable")
    assert s.certified_unstable == sum(c.exact.verdict == "unstable" for c in s.worst)


def test_explorer_refinds_the_stored_counterexample():
    data = json.loads((DATA / "unstable_rigid_persistent_prop1.json").read_text())
    cfg = data["found_by"]
    r = br._core.explore_formations(
        cfg["n"],
        cfg["d"],
        cfg["seed"],
        1,
        min_out=cfg["min_out"],
        max_out=cfg["max_out"],
        require_rigid=cfg["require_rigid"],
        require_persistent=cfg["require_persistent"],
        require_proposition_1=cfg["require_proposition_1"],
        coord_bound=cfg["coord_bound"],
        keep=1,
        start=cfg["sample"],
    )
    (case,) = r.worst
    assert isinstance(case, ExploreCase) and isinstance(r, ExploreStats)
    assert case.positions.astype(int).tolist() == data["positions"]
    assert [list(e) for e in case.edges] == data["edges"]
    # Certified inside the Rust loop: a typed certificate with Fractions, no string round trip.
    assert case.verdict == "unstable" and case.exact.verdict == "unstable" and r.certified_unstable == 1
    assert list(case.exact.charpoly) == [Fraction(c) for c in data["expected"]["charpoly_low_degree_first"]]


def test_three_dimensional_and_real_coordinate_searches():
    r = explore(n=4, d=3, samples=60, seed=5, keep=2)
    assert r.per_n[4].generated == 60
    real = explore(n=4, samples=60, seed=5, keep=2, coord_bound=None)
    assert all(c.exact is None and not c.integer_coordinates for c in real.per_n[4].worst)


def test_bad_configuration_is_rejected():
    # Search options are parameters, not formation data: ParameterError throughout.
    with pytest.raises(br.ParameterError, match="Proposition 1"):
        explore(n=4, d=3, require_proposition_1=True)
    with pytest.raises(br.ParameterError, match="min_out"):
        explore(n=4, min_out=3, max_out=2, samples=5)
    with pytest.raises(br.ParameterError, match="samples"):
        explore(n=4, samples=0)
    with pytest.raises(br.ParameterError, match="n must"):
        parse_n_range("4-8")
    with pytest.raises(br.ParameterError, match="integer points"):
        explore(n=30, coord_bound=1, samples=1, d=2)
    assert parse_n_range("4..8") == [4, 5, 6, 7, 8]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"seed": -1}, "seed must be in"),
        ({"seed": 2**64}, "seed must be in"),
        ({"seed": 1.5}, "seed must be an integer"),
        ({"samples": 2**64}, "samples must be in"),
        ({"samples": -3}, "samples must be in"),
        ({"keep": -1}, "keep must be in"),
        ({"chunk": 0}, "chunk"),
        ({"coord_bound": 0}, "coord_bound"),
        ({"coord_bound": 2**70}, "coord_bound"),
        ({"n": 10**12}, "dn must be"),
        ({"n": 2**70}, "n must be in"),
        ({"eig_rtol": 2.0}, "eig_rtol"),
    ],
)
def test_counts_and_seeds_raise_parameter_error(kwargs, message):
    args = {"n": 4, "samples": 5, "seed": 0} | kwargs
    with pytest.raises(br.ParameterError, match=message):
        explore(**args)


def test_results_are_typed_and_comparable():
    a = explore(n=4, samples=60, seed=4, keep=2)
    b = explore(n=4, samples=60, seed=4, keep=2, chunk=9)
    s, t = a.per_n[4], b.per_n[4]
    assert s == t and (s == "x") is False and s.worst[0] == t.worst[0]
    assert "ExploreStats(n=4" in repr(s) and "ExploreCase(n=4" in repr(s.worst[0])
    with pytest.raises(AttributeError):
        s.accepted = 0
    d = s.worst[0].to_dict()
    assert d["exact"]["verdict"] == s.worst[0].exact.verdict and json.dumps(d)


def test_cli_writes_summary_and_loadable_cases(tmp_path, capsys):
    parser = argparse.ArgumentParser(prog="bearingrs")
    add_explore_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(
        [
            "explore",
            "--n",
            "4..5",
            "--samples",
            "80",
            "--seed",
            "1",
            "--keep",
            "2",
            "--prop1",
            "--out",
            str(tmp_path),
            "--no-progress",
        ]
    )
    assert args.handler(args) == 0
    out = capsys.readouterr().out
    assert "unstable" in out and "n=4 worst" in out
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary["per_n"]) == {"4", "5"}
    cases = sorted(tmp_path.glob("n4_worst*.json"))
    assert cases
    from bearingrs.cli import load_formation_file

    case = json.loads(cases[0].read_text())
    f = load_formation_file(str(cases[0]))
    assert stability(f).verdict == case["float_verdict"]
    assert case["exact"]["verdict"] in {"stable", "unstable", "imaginary_axis"}
