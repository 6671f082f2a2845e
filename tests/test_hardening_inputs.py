"""Regression tests of issue 14 ("Errors a user can act on", "Accepts nonsense", the tiny-input
CLI aborts): every case is a library exception with a message naming the problem, or for the
command line one line on stderr and exit status 2, never a traceback, an abort or a silently
wrong reading."""

import json
import subprocess
import sys
from fractions import Fraction

import bearingrs as br
import numpy as np
import pytest
import scipy.sparse as sp
from bearingrs.simulation import Trajectory
from bearingrs.sparse import count_eigenvalues_below
from strategies import assert_one_line_error, cli

SQUARE = [[-1, 1], [1, 1], [1, -1], [-1, -1]]
FIG4A_EDGES = [[0, 3], [0, 1], [1, 2], [2, 3], [1, 3]]


# --- API: huge ints, None, booleans, masks, empty shapes --------------------------------------
@pytest.mark.parametrize("index", [2**63, 2**64, 10**30, -(2**63) - 1])
def test_huge_edge_index_is_a_formation_error(index):
    with pytest.raises(br.FormationError, match="out of range"):
        br.Formation(SQUARE, [[0, index]])
    # mixed with a negative index numpy would make the array float64: still named as the index
    with pytest.raises(br.FormationError, match="out of range") as info:
        br.Formation(SQUARE, [[0, index], [1, -1]])
    assert "dtype" not in str(info.value)


def test_huge_coordinate_is_a_formation_error_not_overflow():
    with pytest.raises(br.FormationError, match="float64 range"):
        br.Formation([[10**400, 0], [1, 1]], [[0, 1]])
    with pytest.raises(br.FormationError, match="float64 range"):
        br.Formation(np.array([[10**400, 0], [1, 1]], dtype=object), [[0, 1]])
    with pytest.raises(br.FormationError, match="float64 range"):
        br.Formation([[Fraction(10**400), 0], [1, 1]], [[0, 1]])


def test_none_coordinate_is_reported_as_none():
    with pytest.raises(br.FormationError, match=r"positions\[0\]\[1\] is None"):
        br.Formation([[0, None], [1, 1]], [[0, 1]])
    with pytest.raises(br.FormationError, match="is None"):
        br.Formation(np.array([[0, None], [1, 1]], dtype=object), [[0, 1]])
    f = br.examples.paper("fig4a")
    with pytest.raises(br.FormationError, match="is None"):
        f.simulate([[0, None], [1, 1], [1, -1], [-1, -1]], t_end=1.0)


@pytest.mark.parametrize(
    "edges",
    [[[True, 2]], np.array([[True, 2]], dtype=object), [[np.bool_(True), 2]], np.array([[True, False]])],
)
def test_booleans_are_not_agent_indices(edges):
    with pytest.raises(br.FormationError, match="boolean"):
        br.Formation(SQUARE, edges)
    with pytest.raises(br.FormationError, match="boolean"):
        br.generic_rigidity(4, edges, 2)


@pytest.mark.parametrize(
    "positions",
    [np.ones((4, 2), dtype=bool), [[True, 0], [1, 1], [1, -1], [-1, -1]], np.array(SQUARE, dtype=object) > 0],
)
def test_boolean_positions_are_refused(positions):
    with pytest.raises(br.FormationError, match="boolean"):
        br.Formation(positions, [[0, 1]])


def test_t_end_true_is_refused():
    f = br.examples.paper("fig4a")
    with pytest.raises(br.ParameterError, match="t_end"):
        f.simulate(f.positions + 0.1, t_end=True)


def test_masked_arrays_are_refused_with_a_message():
    masked = np.ma.masked_array(SQUARE, mask=[[1, 0], [0, 0], [0, 0], [0, 0]])
    with pytest.raises(br.FormationError, match="masked array"):
        br.Formation(masked, [[0, 1]])
    with pytest.raises(br.FormationError, match="masked array"):
        br.Formation(SQUARE, np.ma.masked_array([[0, 1]], mask=[[0, 1]]))


@pytest.mark.parametrize("edges", [np.zeros((3, 0), dtype=int), np.zeros((0, 3), dtype=int), [[]], [[], []]])
def test_empty_edge_arrays_of_the_wrong_shape_are_refused(edges):
    with pytest.raises(br.FormationError, match=r"shape \(m, 2\)"):
        br.Formation(SQUARE, edges)


@pytest.mark.parametrize("edges", [[], (), np.zeros((0, 2), dtype=np.int64), np.zeros((0, 2))])
def test_no_edges_is_still_accepted(edges):
    f = br.Formation(SQUARE, edges)
    assert f.m == 0 and f.edges.shape == (0, 2)
    assert not f.analyze().infinitesimally_rigid


def test_core_formation_refuses_edge_arrays_of_the_wrong_width():
    p = np.asarray(SQUARE, dtype=float)
    with pytest.raises(br.FormationError, match="shape"):
        br._core.CoreFormation(p, np.zeros((0, 3), dtype=np.int64))


def test_localize_huge_n_is_a_library_error():
    with pytest.raises(br.BearingrsError):
        br.localize([[0, 1], [1, 2]], [[1, 0], [0, 1]], [0], [[0, 0]], n=10**30)


# --- Formation.undirected cites the user's pair numbers ---------------------------------------
def test_undirected_errors_use_the_pair_numbers():
    with pytest.raises(br.FormationError, match=r"edge 2 = \(2, 2\)"):
        br.Formation.undirected(SQUARE, [[0, 1], [1, 2], [2, 2]])
    with pytest.raises(br.FormationError, match=r"edge 2 = \(2, 7\)"):
        br.Formation.undirected(SQUARE, [[0, 1], [1, 2], [2, 7]])
    with pytest.raises(br.FormationError, match=r"edges 1 and 2 are \(1, 2\) and \(2, 1\)"):
        br.Formation.undirected(SQUARE, [[0, 1], [1, 2], [2, 1]])
    with pytest.raises(br.FormationError, match="edges 0 and 2 are both"):
        br.Formation.undirected(SQUARE, [[0, 1], [1, 2], [0, 1]])
    with pytest.raises(br.FormationError, match=r"edge 1 = \(1, 2\)"):  # coincident endpoints
        br.Formation.undirected([[0, 0], [1, 0], [1, 0]], [[0, 1], [1, 2]])


# --- count_eigenvalues_below on diagonal patterns ---------------------------------------------
def test_count_eigenvalues_below_diagonal_zero_and_duplicates():
    assert count_eigenvalues_below(sp.diags([1.0, 2.0, 3.0]), 2.5).negative == 2
    assert count_eigenvalues_below(sp.csr_array((3, 3)), 0.5).negative == 3
    assert count_eigenvalues_below(sp.csr_array((3, 3)), -0.5).negative == 0
    dup = sp.coo_array(([1.0, 1.0, 2.5], ([0, 0, 1], [0, 0, 1])), shape=(2, 2))  # 1 + 1 on (0, 0)
    assert count_eigenvalues_below(dup, 2.2).negative == 1
    assert count_eigenvalues_below(sp.csr_array(np.array([[3.0]])), 4.0).negative == 1
    # an entry and its negative cancelling off the diagonal: a diagonal matrix in effect
    cancel = sp.coo_array(([1.0, 2.0, 0.5, -0.5, 0.5, -0.5], ([0, 1, 1, 1, 0, 0], [0, 1, 0, 0, 1, 1])), shape=(2, 2))
    assert count_eigenvalues_below(cancel, 1.5).negative == 1
    with pytest.raises(br.NumericalError):  # the shift is an eigenvalue
        count_eigenvalues_below(sp.diags([1.0, 2.0]), 2.0)


def test_sparse_analysis_without_edges():
    a = br.Formation(SQUARE, []).analyze(method="sparse")
    assert a.rigidity_rank == 0 and a.laplacian_rank == 0 and not a.infinitesimally_rigid


# --- Trajectory.load on bad files --------------------------------------------------------------
@pytest.fixture
def saved_run(tmp_path):
    f = br.examples.paper("fig4a")
    traj = f.simulate(f.positions + 0.2, t_end=0.5)
    return traj, traj.save(tmp_path / "run.npz")


def _arrays(path):
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


@pytest.mark.parametrize(
    "change",
    [
        {"positions": np.zeros((2, 3))},
        {"final_positions": np.zeros(4)},
        {"target_positions": np.zeros((5, 2))},
        {"edges": np.zeros((3, 3), dtype=np.int64)},
        {"edges": np.array([[0, 9]])},
        {"edges": np.zeros((2, 2))},
        {"t": np.zeros((2, 2))},
        {"control_norm": np.zeros(1)},
        {"method": np.array(3.0)},
        {"dt": np.array(["x"])},
        {"collision": np.zeros(3)},
    ],
    ids=lambda c: next(iter(c)),
)
def test_trajectory_load_rejects_arrays_of_the_wrong_shape(saved_run, tmp_path, change):
    _, path = saved_run
    arrays = _arrays(path)
    arrays.update(change)
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    with pytest.raises(br.FormationError, match="bad.npz"):
        Trajectory.load(bad)


@pytest.mark.parametrize("content", [b"", b"garbage", b"PK\x03\x04 truncated zip"])
def test_trajectory_load_of_a_non_npz_file(tmp_path, content):
    path = tmp_path / "x.npz"
    path.write_bytes(content)
    with pytest.raises(br.FormationError, match="x.npz"):
        Trajectory.load(path)


def test_trajectory_load_of_a_corrupt_member(saved_run, tmp_path):
    _, path = saved_run
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 64] = bytes(64)  # zero out part of a compressed member
    bad = tmp_path / "corrupt.npz"
    bad.write_bytes(bytes(data))
    with pytest.raises(br.FormationError, match="corrupt.npz"):
        Trajectory.load(bad)


def test_trajectory_load_missing_key_and_missing_file(saved_run, tmp_path):
    _, path = saved_run
    arrays = _arrays(path)
    del arrays["method"]
    np.savez(tmp_path / "nomethod.npz", **arrays)
    with pytest.raises(br.FormationError, match="missing method"):
        Trajectory.load(tmp_path / "nomethod.npz")
    with pytest.raises(br.FormationError, match="cannot read"):
        Trajectory.load(tmp_path / "absent.npz")


def test_trajectory_round_trip_still_exact(saved_run):
    traj, path = saved_run
    back = Trajectory.load(path)
    assert np.array_equal(back.positions, traj.positions)
    assert back.method == traj.method and back.stop_reason == traj.stop_reason and back.dt == traj.dt


# --- command line: one line, exit 2 ------------------------------------------------------------
def _formation_text(first="-1"):
    return '{"positions": [[' + first + ', 1], [1, 1], [1, -1], [-1, -1]], "edges": [[0, 3], [0, 1], [1, 2]]}'


@pytest.mark.parametrize(
    "text, fragment",
    [
        (_formation_text("1" * 400), "float64 range"),
        (_formation_text("1" * 400 + ".5"), "float64 range"),
        (_formation_text("1" * 5000), "5000 digits"),
        (_formation_text("-" + "1" * 5000), "5000 digits"),
        (json.dumps({"positions": SQUARE}).rstrip("}") + ', "edges": [[0, ' + "1" * 30 + "]]}", "out of range"),
        ('{"positions": ' + "[" * 100000 + "]" * 100000 + ', "edges": []}', "nested too deeply"),
        (json.dumps({"positions": SQUARE, "edges": [[True, 2]]}), "boolean"),
        ('{"positions": [[0, null], [1, 1]], "edges": [[0, 1]]}', "None"),
        (json.dumps({"positions": SQUARE, "edges": [[]]}), "shape"),
    ],
    ids=["400-digit int", "400-digit float", "5000 digits", "-5000 digits", "30-digit edge", "nesting", "bool",
         "null", "[[]]"],
)  # fmt: skip
def test_cli_bad_json_is_one_line(tmp_path, capsys, text, fragment):
    path = tmp_path / "f.json"
    path.write_text(text)
    for command in (["analyze", path], ["simulate", path, "--out", tmp_path / "o", "--no-plots", "--t-end", "0.1"]):
        status, _, err = cli(command, capsys)
        assert_one_line_error(status, err, fragment)


def test_cli_non_utf8_file(tmp_path, capsys):
    path = tmp_path / "f.json"
    path.write_bytes(b'{"positions": [[0, 0], [1, 1]], "edges": [[0, 1]], "name": "\xff\xfe"}')
    for command in ("analyze", "generic"):
        status, _, err = cli([command, path], capsys)
        assert_one_line_error(status, err, "UTF-8")


def test_cli_utf8_with_bom_is_read(tmp_path, capsys):
    path = tmp_path / "f.json"
    path.write_bytes(b"\xef\xbb\xbf" + json.dumps({"positions": SQUARE, "edges": FIG4A_EDGES}).encode())
    assert cli(["analyze", path], capsys)[0] == 0


def test_cli_sparse_with_tiny_rtol(tmp_path, capsys):
    path = tmp_path / "f.json"
    path.write_text(json.dumps({"positions": SQUARE, "edges": FIG4A_EDGES}))
    for rtol in ("1e-10", "1e-300", "0", "nan"):
        status, out, err = cli(["analyze", path, "--method", "sparse", "--rtol", rtol], capsys)
        assert "Traceback" not in err
        if status != 0:
            assert_one_line_error(status, err)


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--seed", "-5"], "--seed"),
        (["--record-every", "0"], "--record-every"),
        (["--record-every", "-3"], "--record-every"),
        (["--seed", "1.5"], "--seed"),
    ],
)
def test_cli_simulate_option_errors(tmp_path, capsys, args, fragment):
    path = tmp_path / "f.json"
    path.write_text(json.dumps({"positions": SQUARE, "edges": FIG4A_EDGES}))
    status, _, err = cli(["simulate", path, "--out", tmp_path / "o", "--no-plots", *args], capsys)
    assert_one_line_error(status, err, fragment)
    assert not (tmp_path / "o").exists()


def test_cli_simulate_record_every_is_honoured(tmp_path, capsys):
    path = tmp_path / "f.json"
    path.write_text(json.dumps({"positions": SQUARE, "edges": FIG4A_EDGES}))
    out = tmp_path / "o"
    status, _, err = cli(["simulate", path, "--out", out, "--no-plots", "--no-progress", "--t-end", "1",
                          "--dt", "0.01", "--record-every", "10"], capsys)  # fmt: skip
    assert status == 0, err
    assert Trajectory.load(out / "trajectory.npz").t.shape == (11,)


def test_cli_explore_out_naming_a_file(tmp_path, capsys):
    existing = tmp_path / "file"
    existing.write_text("keep me")
    status, _, err = cli(["explore", "--n", "4", "--samples", "3", "--no-progress", "--out", existing], capsys)
    assert_one_line_error(status, err, "not a directory")
    assert existing.read_text() == "keep me"


@pytest.mark.parametrize("bound", ["1e20", "100000000000000000000", "0", "-3", "2.5"])
def test_cli_explore_coord_bound_out_of_range(capsys, bound):
    status, _, err = cli(["explore", "--n", "4", "--samples", "3", "--coord-bound", bound], capsys)
    assert_one_line_error(status, err, "--coord-bound")


def test_cli_explore_coord_bound_written_as_a_number(capsys):
    status, out, _ = cli(["explore", "--n", "4", "--samples", "3", "--coord-bound", "1e3", "--json"], capsys)
    assert status == 0 and json.loads(out)["config"]["coord_bound"] == 1000


@pytest.mark.parametrize(
    "content, fragment",
    [
        ({"positions": [1, 2, 3], "edges": [[0, 1]]}, "2-D"),
        ({"n": True, "edges": [[0, 1]]}, "'n'"),
        ({"n": 10**400, "edges": [[0, 1]]}, "'n'"),
        ({"n": 3, "positions": SQUARE, "edges": [[0, 1]]}, "4 agents"),
        ({"n": 3, "edges": [[True, 2]]}, "boolean"),
        ({"n": 0, "edges": []}, "'n'"),
    ],
)
def test_cli_generic_input_errors(tmp_path, capsys, content, fragment):
    path = tmp_path / "g.json"
    path.write_text(json.dumps(content))
    status, _, err = cli(["generic", path], capsys)
    assert_one_line_error(status, err, fragment)


def test_cli_generic_positions_give_n_and_d(tmp_path, capsys):
    path = tmp_path / "g.json"
    path.write_text(json.dumps({"positions": [[0, 0, 0], [1, 0, 0], [0, 1, 0]], "edges": [[0, 1]]}))
    status, out, _ = cli(["generic", path, "--json"], capsys)
    assert status == 0 and json.loads(out)["d"] == 3 and json.loads(out)["n"] == 3


def test_argparse_errors_are_one_line(capsys):
    status, _, err = cli(["analyze"], capsys)
    assert_one_line_error(status, err, "bearingrs analyze: error")


# --- tiny input, huge allocation: a clear error before allocating (in a subprocess: an abort
# would take the test runner down) ----------------------------------------------------------------
def _run_cli(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "bearingrs", *map(str, args)], capture_output=True, text=True, timeout=120, cwd=cwd
    )


def test_cli_generic_two_billion_agents_is_a_clear_error(tmp_path):
    path = tmp_path / "g.json"
    path.write_text('{"n": 2000000000, "edges": [[0, 1]]}')
    assert len(path.read_bytes()) < 50
    r = _run_cli("generic", path, cwd=tmp_path)
    assert_one_line_error(r.returncode, r.stderr, "bytes")


def test_cli_explore_huge_dimension_is_a_clear_error(tmp_path):
    r = _run_cli("explore", "--n", "4", "--d", "100000", "--samples", "1", cwd=tmp_path)
    assert_one_line_error(r.returncode, r.stderr, "100000")
