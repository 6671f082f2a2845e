"""Fuzzing harness (issue 14, "Checks"): random and perturbed inputs to the public API and to
the command line's JSON files. The rule checked: every call returns a result or raises a
documented exception (the `BearingrsError` hierarchy; `ValueError`/`TypeError` subclasses it
documents), never a Rust panic (`pyo3_runtime.PanicException`, a `BaseException`), an abort (the
CLI runs in-process, so an abort fails the whole run) or a hang (each example runs under an
alarm). CI's "ci" hypothesis profile keeps the whole module to a few seconds; the local "dev"
and "thorough" profiles search harder (tests/conftest.py)."""

import contextlib
import json
import math
import signal
import warnings
from fractions import Fraction

import bearingrs as br
import numpy as np
import pytest
import scipy.sparse as sp
from bearingrs.cli import main
from bearingrs.simulation import Trajectory
from bearingrs.sparse import count_eigenvalues_below
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

#: Seconds one example may take before it counts as a hang.
HANG_SECONDS = 60

pytestmark = pytest.mark.filterwarnings("ignore::bearingrs.AmbiguousRankWarning")


class Hang(AssertionError):
    pass


@contextlib.contextmanager
def no_hang(seconds=HANG_SECONDS):
    def alarm(*_):
        raise Hang(f"the call took more than {seconds} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def documented(call, *args, **kwargs):
    """The call's result, or None when it raised a library error; anything else propagates."""
    with no_hang():
        try:
            return call(*args, **kwargs)
        except br.BearingrsError:
            return None


# --- leaves: numbers and the nonsense users pass ------------------------------------------------
NASTY_SCALARS = st.one_of(
    st.sampled_from([None, True, False, np.bool_(True), "1", b"1", [], {}, 1j, math.nan, math.inf, -math.inf]),
    st.sampled_from([2**63, -(2**63) - 1, 2**64, 10**30, 10**400, -(10**400), Fraction(1, 3), Fraction(10**400)]),
    st.integers(-5, 8),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e-300, 1e300, 5e-324, np.float32(1.5), np.int64(2), np.uint64(2**63)]),
)
SMALL_INDEX = st.integers(-2, 6)
COORDINATE = st.floats(-10, 10, allow_nan=False, width=64)


@st.composite
def perturbed_matrix(draw, rows, cols, good):
    """A rows x cols nested list of `good` leaves with some leaves, rows or the shape broken."""
    m = [[draw(good) for _ in range(cols)] for _ in range(rows)]
    for _ in range(draw(st.integers(0, 3))):
        how = draw(st.sampled_from(["leaf", "drop", "extend", "row", "wrap"]))
        if not m:
            break
        i = draw(st.integers(0, len(m) - 1))
        if how == "leaf" and isinstance(m[i], list) and m[i]:
            m[i][draw(st.integers(0, len(m[i]) - 1))] = draw(NASTY_SCALARS)
        elif how == "drop" and isinstance(m[i], list) and m[i]:
            m[i].pop()
        elif how == "extend" and isinstance(m[i], list):
            m[i].append(draw(good))
        elif how == "row":
            m[i] = draw(NASTY_SCALARS)
        elif how == "wrap":
            m = [m]
    return m


ARRAY_KINDS = st.sampled_from(["list", "array", "object", "fortran", "masked", "readonly", "tuple"])


def as_kind(m, kind):
    """The nested list `m` as another container (numpy may refuse: then the list itself)."""
    try:
        if kind == "list":
            return m
        if kind == "tuple":
            return tuple(tuple(r) if isinstance(r, list) else r for r in m)
        if kind == "object":
            return np.array(m, dtype=object)
        arr = np.array(m)
        if kind == "fortran":
            return np.asfortranarray(arr)
        if kind == "masked":
            return np.ma.masked_array(arr)
        arr.setflags(write=False)
        return arr
    except (ValueError, TypeError, OverflowError):
        return m


@st.composite
def formation_input(draw):
    n = draw(st.integers(0, 6))
    d = draw(st.integers(1, 3))
    m = draw(st.integers(0, 8))
    positions = draw(perturbed_matrix(n, d, COORDINATE))
    edges = draw(perturbed_matrix(m, 2, SMALL_INDEX))
    return as_kind(positions, draw(ARRAY_KINDS)), as_kind(edges, draw(ARRAY_KINDS)), draw(st.booleans())


def _consistent(f, undirected):
    assert f.positions.shape == (f.n, f.d) and f.edges.shape == (f.m, 2)
    assert f.positions.dtype == np.float64 and f.edges.dtype == np.int64
    assert np.all(np.isfinite(f.positions))
    assert f.edges.size == 0 or (f.edges.min() >= 0 and f.edges.max() < f.n)
    assert f.is_undirected == undirected


@settings(suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(formation_input())
def test_formation_constructor_and_analysis(data):
    positions, edges, undirected = data
    build = br.Formation.undirected if undirected else br.Formation
    f = documented(build, positions, edges)
    if f is None:
        return
    _consistent(f, undirected)
    a = documented(f.analyze)
    if a is not None:
        assert 0 <= a.rigidity_rank <= f.d * f.n and 0 <= a.laplacian_rank <= f.d * f.n
    documented(f.analyze, method="sparse")
    documented(f.stability)
    documented(f.simulate, f.positions + 0.1, t_end=0.2)
    documented(br.Formation.from_dict, f.to_dict())


OPTION_VALUES = st.one_of(NASTY_SCALARS, st.sampled_from([1e-10, 0.5, "auto", "dense", "sparse", "nope", 0, 1, -1]))


@settings(suppress_health_check=[HealthCheck.too_slow])
@given(
    st.sampled_from(["analyze", "stability", "simulate", "final_formation"]),
    st.dictionaries(
        st.sampled_from(
            ["rtol", "method", "window", "ordering", "exact", "t_end", "dt", "record_every", "max_records"]
        ),
        OPTION_VALUES,
        max_size=3,
    ),
)
def test_options_of_the_formation_methods(name, options):
    f = br.examples.paper("fig4a")
    options = dict(options)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if name == "analyze":
            options = {k: v for k, v in options.items() if k in ("rtol", "method", "window", "exact")}
            documented(f.analyze, **options)
        elif name == "stability":
            documented(f.stability, **{k: v for k, v in options.items() if k in ("exact",)})
        elif name == "simulate":
            kw = {k: v for k, v in options.items() if k in ("dt", "record_every", "max_records", "rtol")}
            t_end = options.get("t_end", 0.5)
            if isinstance(t_end, (int, float)) and not isinstance(t_end, bool) and abs(t_end) > 100:
                t_end = 0.5  # long runs are the caps' business (another issue), not a fuzz target
            kw = {k: v for k, v in kw.items() if not (k == "dt" and isinstance(v, float) and 0 < v < 1e-4)}
            kw = {k: v for k, v in kw.items() if not (k == "rtol" and isinstance(v, float) and 0 < v < 1e-12)}
            documented(f.simulate, f.positions + 0.1, t_end=t_end, **kw)
        else:
            documented(br.final_formation, f, f.positions + 0.1, **{k: v for k, v in options.items() if k == "rtol"})


@given(st.integers(1, 7), st.integers(0, 6), st.one_of(st.integers(1, 4), NASTY_SCALARS), st.data())
def test_generic_functions(n, m, d, data):
    edges = as_kind(data.draw(perturbed_matrix(m, 2, SMALL_INDEX)), data.draw(ARRAY_KINDS))
    documented(br.generic_rigidity, n, edges, d)
    documented(br.is_generically_rigid, n, edges, d)
    documented(br.random_rank_mod_p, n, edges, d, seed=1)
    documented(br.generic_persistence, n, edges, d, seed=1)


@given(st.integers(1, 6), st.data())
def test_count_eigenvalues_below_matches_numpy(dim, data):
    """Random small symmetric matrices with many structural zeros and duplicates (diagonal
    patterns included): the inertia count equals numpy's, or the shift is flagged as too close
    to an eigenvalue."""
    k = data.draw(st.integers(0, 2 * dim))
    rows = data.draw(st.lists(st.integers(0, dim - 1), min_size=k, max_size=k))
    cols = data.draw(st.lists(st.integers(0, dim - 1), min_size=k, max_size=k))
    vals = data.draw(st.lists(st.sampled_from([-2.0, -1.0, 0.5, 1.0, 3.0]), min_size=k, max_size=k))
    a = sp.coo_array((vals, (rows, cols)), shape=(dim, dim)).tocsr()
    a = (a + a.T) / 2
    if data.draw(st.booleans()):
        a = a + sp.diags(data.draw(st.lists(st.sampled_from([0.0, 1.0, 2.0]), min_size=dim, max_size=dim)))
    shift = data.draw(st.sampled_from([-2.3, 0.3, 1.1, 2.7]))
    eig = np.linalg.eigvalsh(a.toarray())
    result = documented(count_eigenvalues_below, a, shift)
    if result is None:  # a documented refusal (e.g. the shift is an eigenvalue to rounding)
        return
    if np.min(np.abs(eig - shift)) > 1e-8:
        assert result.negative == int(np.sum(eig < shift))


# --- the command line's JSON ------------------------------------------------------------------
def _json_leaf():
    return st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-3, 6),
        st.sampled_from([10**30, -(10**30), 10**400, 2**63]),
        st.floats(-5, 5),
        st.text(max_size=3),
    )


JSON_VALUES = st.recursive(
    _json_leaf(), lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=4), c, max_size=3), max_leaves=12
)
VALID = {"positions": [[-1, 1], [1, 1], [1, -1], [-1, -1]], "edges": [[0, 3], [0, 1], [1, 2], [2, 3], [1, 3]]}


@st.composite
def perturbed_json(draw):
    doc = json.loads(json.dumps(VALID))
    for _ in range(draw(st.integers(1, 3))):
        how = draw(st.sampled_from(["leaf", "key", "drop", "value", "directed", "n", "row"]))
        if how == "leaf":
            key = draw(st.sampled_from(["positions", "edges"]))
            rows = doc.get(key)
            if isinstance(rows, list) and rows and isinstance(rows[0], list) and rows[0]:
                i = draw(st.integers(0, len(rows) - 1))
                if isinstance(rows[i], list) and rows[i]:
                    rows[i][draw(st.integers(0, len(rows[i]) - 1))] = draw(JSON_VALUES)
        elif how == "key":
            doc[draw(st.sampled_from(["Directed", "version", "edge", "name", "seed"]))] = draw(JSON_VALUES)
        elif how == "drop":
            doc.pop(draw(st.sampled_from(["positions", "edges"])), None)
        elif how == "value":
            doc[draw(st.sampled_from(["positions", "edges"]))] = draw(JSON_VALUES)
        elif how == "directed":
            doc["directed"] = draw(JSON_VALUES)
        elif how == "n":
            doc["n"] = draw(JSON_VALUES)
        elif how == "row":
            key = draw(st.sampled_from(["positions", "edges"]))
            if isinstance(doc.get(key), list):
                doc[key].append(draw(JSON_VALUES))
    return doc


def _run(argv, capsys):
    with no_hang():
        try:
            status = main(argv)
        except SystemExit as exc:
            status = exc.code
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    assert status in (0, 1, 2), (status, err)
    if status == 2:
        assert len([line for line in err.splitlines() if line.strip()]) == 1, err
    return status


@settings(suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(perturbed_json(), st.sampled_from(["analyze", "generic"]))
def test_cli_json_files(tmp_path, capsys, doc, command):
    path = tmp_path / "f.json"
    path.write_text(json.dumps(doc))
    _run([command, str(path), "--json"], capsys)


@settings(suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(st.binary(max_size=200) | st.text(max_size=200).map(str.encode), st.sampled_from(["analyze", "generic"]))
def test_cli_arbitrary_bytes(tmp_path, capsys, content, command):
    path = tmp_path / "f.json"
    path.write_bytes(content)
    _run([command, str(path)], capsys)


@settings(suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(st.integers(0, 400), st.integers(0, 255))
def test_cli_truncated_and_flipped_json(tmp_path, capsys, cut, byte):
    text = json.dumps(VALID).encode()
    cut = min(cut, len(text))
    data = bytearray(text[:cut] if cut < len(text) else text)
    if data:
        data[min(cut, len(data) - 1)] = byte
    path = tmp_path / "f.json"
    path.write_bytes(bytes(data))
    _run(["analyze", str(path)], capsys)


@pytest.fixture(scope="module")
def saved_run(tmp_path_factory):
    f = br.examples.paper("fig4a")
    path = tmp_path_factory.mktemp("fuzz") / "run.npz"
    f.simulate(f.positions + 0.2, t_end=0.5).save(path)
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


@settings(suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(st.data())
def test_trajectory_load_of_perturbed_files(tmp_path, saved_run, data):
    arrays = dict(saved_run)
    for _ in range(data.draw(st.integers(1, 3))):
        key = data.draw(st.sampled_from(sorted(arrays)))
        how = data.draw(st.sampled_from(["drop", "scalar", "string", "reshape", "bool", "float"]))
        if how == "drop":
            arrays.pop(key)
        elif how == "scalar":
            arrays[key] = np.array(data.draw(st.floats(allow_nan=True)))
        elif how == "string":
            arrays[key] = np.array("x")
        elif how == "reshape":
            arrays[key] = np.atleast_1d(arrays[key]).ravel()[:3]
        elif how == "bool":
            arrays[key] = np.atleast_1d(arrays[key]).astype(bool)
        else:
            arrays[key] = np.atleast_1d(arrays[key]).astype(float) if arrays[key].dtype.kind != "U" else arrays[key]
    path = tmp_path / "p.npz"
    np.savez(path, **arrays)
    traj = documented(Trajectory.load, path)
    if traj is not None:
        k, (n, d) = traj.t.shape[0], traj.final_positions.shape
        assert traj.control_norm.shape == (k,) and traj.target_positions.shape == (n, d)
        assert traj.positions is None or traj.positions.shape == (k, n, d)
