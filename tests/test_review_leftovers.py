"""Leftovers of the last review: one measure of available memory for the JSON reader's cap,
`Formation.stability`'s exact-certificate keywords, and the CLI's one-line error format."""

from __future__ import annotations

import os

import bearingrs as br
import pytest
from bearingrs import _core, serialize
from strategies import assert_one_line_error, cli

GIB, MIB = 1 << 30, 1 << 20


# --- 1. The JSON reader's size cap follows the library's available-memory measure ---------------
@pytest.mark.parametrize(
    ("available", "cap"),
    [
        (None, 2 * GIB),  # unknown: the ceiling
        (64 * GIB, 2 * GIB),  # plenty: the ceiling
        (4 * GIB + 2, 2 * GIB),  # half is 1 byte above the ceiling
        (3 * GIB, 1536 * MIB),  # half the available memory
        (1 * GIB + 7, 512 * MIB + 3),  # floor division
        (10 * MIB, 64 * MIB),  # at least 64 MiB
        (0, 64 * MIB),
    ],
)
def test_json_cap_follows_the_available_memory_binding(monkeypatch, available, cap):
    monkeypatch.setattr(_core, "available_memory_bytes", lambda: available)

    def no_sysconf(*_):
        raise AssertionError("the cap must not measure memory itself")

    monkeypatch.setattr(os, "sysconf", no_sysconf)
    assert serialize._json_size_cap() == cap


def test_available_memory_binding_reads_memavailable():
    got = _core.available_memory_bytes()
    try:
        with open("/proc/meminfo") as f:
            line = next(row for row in f if row.startswith("MemAvailable:"))
    except (OSError, StopIteration):
        assert got is None
        return
    expected = int(line.split()[1]) * 1024
    assert isinstance(got, int) and got > 0
    assert 0.5 * expected < got < 2 * expected  # the same quantity, read moments apart


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_cli_reader_stops_at_half_the_available_memory(capsys, monkeypatch):
    # 200 MiB available: the cap is 100 MiB (MAX_JSON_BYTES untouched), and /dev/zero stops there.
    monkeypatch.setattr(_core, "available_memory_bytes", lambda: 200 * MIB)
    status, _, err = cli(["analyze", "/dev/zero"], capsys)
    assert_one_line_error(status, err, "/dev/zero", "more than 100 MiB of JSON")


# --- 2. Formation.stability forwards the exact-certificate keywords -----------------------------
def _cycle_formation():
    # Directed, with cycles (no block-triangular shortcut), integer coordinates: 5 agents in R^2.
    p = [[0, 0], [3, 1], [2, 4], [-1, 3], [-2, 1]]
    edges = [(i, (i + 1) % 5) for i in range(5)] + [(i, (i + 2) % 5) for i in range(5)]
    return br.Formation(p, edges)


def test_formation_stability_honours_max_seconds_like_the_module_function():
    from bearingrs.stability import stability

    f = _cycle_formation()
    with pytest.raises(br.ResourceLimitError) as module:
        stability(f, exact=True, max_seconds=1e-12)
    with pytest.raises(br.ResourceLimitError) as method:
        f.stability(exact=True, max_seconds=1e-12)
    assert str(method.value) == str(module.value) and "estimated to take" in str(method.value)
    # A generous budget (inf: none) certifies, and agrees with the module function.
    r = f.stability(exact=True, max_seconds=60, progress=False)
    assert r.certified and r.verdict == stability(f, exact=True, max_seconds=60, progress=False).verdict
    assert f.stability(exact=True, max_seconds=float("inf")).to_dict() == r.to_dict()


@pytest.mark.parametrize("bad", [-1, 0, float("nan"), float("-inf"), "10", True])
def test_formation_stability_rejects_bad_max_seconds(bad):
    with pytest.raises(br.ParameterError, match="max_seconds"):
        _cycle_formation().stability(exact=True, max_seconds=bad)


def test_formation_stability_progress_and_positions_are_forwarded():
    from fractions import Fraction

    f = _cycle_formation()
    seen = []
    r = f.stability(exact=True, progress=lambda done, total: seen.append((done, total)))
    assert r.certified and seen and seen[-1][0] == seen[-1][1]
    with pytest.raises(br.ParameterError, match="progress"):
        f.stability(exact=True, progress="yes")
    # positions: exact coordinates the caller vouches for. Thirds of the coordinates do not round
    # to the floats, which only the forwarded positions can notice; values within a relative 1e-30 of the
    # floats do, and certify like the module function.
    thirds = [[Fraction(int(x), 3) for x in row] for row in f.positions]
    with pytest.raises(br.FormationError, match="exact positions do not match"):
        f.stability(exact=True, positions=thirds)
    near = [[Fraction(int(x)) * (1 + Fraction(1, 10**30)) for x in row] for row in f.positions]
    from bearingrs.stability import stability

    a = f.stability(exact=True, positions=near)
    assert a.certified and a.to_dict() == stability(f, exact=True, positions=near).to_dict()


def test_formation_stability_keywords_are_keyword_only():
    with pytest.raises(TypeError):
        _cycle_formation().stability(True, None, None)


# --- 3. Option errors are one line without an exception-class prefix, in every subcommand -------
def _write(path, data):
    import json

    path.write_text(json.dumps(data))
    return path


TRIANGLE = {"positions": [[0, 0], [1, 0], [0, 1]], "edges": [[0, 1], [1, 2], [2, 0]]}
LOCALIZATION = {
    "edges": [[0, 1], [1, 2], [2, 0]],
    "bearings": [[1, 0], [-(0.5**0.5), 0.5**0.5], [0, -1]],
    "anchors": [0, 1],
    "anchor_positions": [[0, 0], [1, 0]],
}


FLOAT_OPTION_CASES = [
    (command, option, name, value)
    for command, option, name, values in [
        ("analyze", "--rtol", "rtol", ["1e400", "-1e400", "2", "nan"]),
        ("localize", "--rtol", "rtol", ["1e400", "-1e400", "2", "nan"]),
        ("paper", "--rtol", "rtol", ["1e400", "2"]),
        ("simulate", "--rtol", "rtol", ["1e400", "-1e400", "2", "nan"]),
        ("simulate", "--t-end", "t_end", ["1e400", "-1e400", "0"]),
        ("simulate", "--dt", "dt", ["1e400"]),
    ]
    for value in values
]


@pytest.mark.parametrize(("command", "option", "name", "value"), FLOAT_OPTION_CASES)
def test_cli_float_option_errors_have_no_class_prefix(tmp_path, capsys, command, option, name, value):
    # "--rtol 1e400" parses to inf: refused by the library (ParameterError), shown like every
    # other one-line CLI error ("bearingrs: error: rtol must be ..."), without "ParameterError: ".
    argv = [command]
    if command in ("analyze", "simulate"):
        argv.append(_write(tmp_path / "f.json", TRIANGLE))
    elif command == "localize":
        argv.append(_write(tmp_path / "loc.json", LOCALIZATION))
    argv.append(f"{option}={value}")
    if command == "simulate":
        argv += ["--no-progress", "--no-plots", "--out", tmp_path / "out"]
    status, _, err = cli(argv, capsys)
    assert_one_line_error(status, err, f"bearingrs: error: {name} must be")
    assert "Error" not in err.replace("bearingrs: error:", "")


@pytest.mark.parametrize(
    ("spec", "fragment"),
    [("0:1e400:5", "START and STOP must be finite"), ("-1e308:1e308:3", "STOP - START overflows float64")],
)
def test_cli_t_eval_range_that_overflows_is_one_line(tmp_path, capsys, spec, fragment):
    # Was a numpy RuntimeWarning (two more lines) and "t_eval[0] = NaN is not finite".
    argv = ["simulate", _write(tmp_path / "f.json", TRIANGLE), f"--t-eval={spec}", "--no-progress", "--no-plots"]
    status, _, err = cli([*argv, "--out", tmp_path / "out"], capsys)
    assert_one_line_error(status, err, "bearingrs: error: --t-eval", fragment)
    assert "Warning" not in err and "NaN" not in err


def test_cli_localize_data_errors_keep_the_file_prefix(tmp_path, capsys):
    path = _write(tmp_path / "loc.json", {**LOCALIZATION, "n": -1})
    status, _, err = cli(["localize", path], capsys)
    assert_one_line_error(status, err, f"bearingrs: error: {path}: n must be")
    assert "FormationError" not in err


# --- 4. `bearingrs generic`: errors of the file's data carry the file name, like `analyze` -----
@pytest.mark.parametrize(
    ("edges", "analyze_fragment", "generic_fragment"),
    [
        ([[0, 1], [1, 5]], "edge 1 = (1, 5) refers to agent 5", "edge 1 = (1, 5) refers to an agent outside 0..2"),
        ([[0, 1], [1, 1]], "self-loop", "edge 1 = (1, 1) is a self-loop"),
        ([[0, 1], [1, -1]], "refers to agent -1", "edge 1 = (1, -1) has a negative agent index"),
        ([[1, 2], [2, 3]], "1-based", "(the edges look 1-based: agents are numbered 0..2"),
    ],
)
def test_cli_generic_edge_errors_name_the_file_like_analyze(
    tmp_path, capsys, edges, analyze_fragment, generic_fragment
):
    path = _write(tmp_path / "f.json", {"positions": TRIANGLE["positions"], "edges": edges})
    status, _, err = cli(["analyze", path], capsys)
    assert_one_line_error(status, err, f"bearingrs: error: {path}: ", analyze_fragment)
    status, _, err = cli(["generic", path], capsys)
    assert_one_line_error(status, err, f"bearingrs: error: {path}: ", generic_fragment)
    # The same with the agent count given as 'n' (no positions).
    path = _write(tmp_path / "n.json", {"n": 3, "edges": edges})
    status, _, err = cli(["generic", path], capsys)
    assert_one_line_error(status, err, f"bearingrs: error: {path}: ", generic_fragment)


def test_cli_generic_size_errors_name_the_file_and_option_errors_do_not(tmp_path, capsys):
    big = _write(tmp_path / "big.json", {"n": 10**12, "edges": [[0, 1]]})
    status, _, err = cli(["generic", big], capsys)
    assert_one_line_error(status, err, f"bearingrs: error: {big}: n = 1000000000000 agents")
    high = _write(tmp_path / "high.json", {"positions": [[0] * 300, [1] * 300], "edges": [[0, 1]]})
    status, _, err = cli(["generic", high], capsys)
    assert_one_line_error(status, err, f"bearingrs: error: {high}: d must be in 2..=")
    # --d is an option: its error is not about the file.
    n3 = _write(tmp_path / "n3.json", {"n": 3, "edges": [[0, 1]]})
    status, _, err = cli(["generic", n3, "--d", "1000"], capsys)
    assert_one_line_error(status, err, "bearingrs: error: d must be in 2..=")
    assert str(n3) not in err
