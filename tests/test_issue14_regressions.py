"""Issue 14 re-run (adversarial pass over the whole list, benches/results/hardening/README.md):
the bullets that had no regression test of their own, and the defects the re-run found."""

from __future__ import annotations

import json
import os
import sys
import textwrap
import warnings
from pathlib import Path

import bearingrs as br
import numpy as np
import pytest
import scipy.sparse as sp
from bearingrs.exact import estimate_cost
from bearingrs.sparse import count_eigenvalues_below
from strategies import assert_one_line_error, cli, interrupt_child

sys.path.insert(0, str(Path(__file__).parent))
from test_exact_modular import workload  # noqa: E402

SQUARE = [[-1, 1], [1, 1], [1, -1], [-1, -1]]
FIG4A = [(0, 3), (0, 1), (1, 2), (2, 3), (1, 3)]


def _analyze(f, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", br.AmbiguousRankWarning)
        return f.analyze(**kw)


# --- "Wrong answers without a flag": the undirected cases of the issue ---------------------------
@pytest.mark.parametrize("method", ["dense", "sparse"])
def test_undirected_nearly_collinear_triangle_is_persistent(method):
    # The undirected triangle (0,0), (1,0), (2,1e-6): was rank R_B 3, rank L_B 2, not
    # persistent, not flagged.
    f = br.Formation.undirected([(0, 0), (1, 0), (2, 1e-6)], [(0, 1), (0, 2), (1, 2)])
    a = _analyze(f, method=method)
    assert (a.rigidity_rank, a.laplacian_rank, a.persistent, a.ambiguous) == (3, 3, True, False), a.summary()


@pytest.mark.parametrize("squeeze", [1e-6, 1e-7, 1e-8])
def test_squeezed_undirected_formations_are_persistent_or_flagged(squeeze):
    # The issue's ~7 % of random undirected formations squeezed in one axis: an undirected
    # formation is persistent by construction (Null(L_B) = Null(R_B)), so "not persistent" is
    # always wrong; an ambiguous rank cut is flagged.
    wrong = []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        n = int(rng.integers(4, 8))
        p = rng.integers(-9, 10, size=(n, 2)).astype(float)
        p[:, 1] *= squeeze
        pairs = sorted(
            {
                tuple(sorted((i, int(j))))
                for i in range(n)
                for j in rng.choice([k for k in range(n) if k != i], size=int(rng.integers(1, 4)), replace=False)
            }
        )
        try:
            f = br.Formation.undirected(p, pairs)
        except br.FormationError:  # coincident agents
            continue
        for method in ("dense", "sparse"):
            a = _analyze(f, method=method)
            if not a.persistent or (not a.ambiguous and a.laplacian_rank != a.rigidity_rank):
                wrong.append((seed, method, a.rigidity_rank, a.laplacian_rank, a.ambiguous))
    assert not wrong, wrong


@pytest.mark.parametrize("scale", [1e-160, 1e-300, 1e154, 1e300])
def test_fig4a_spectrum_and_limit_at_extreme_scales(scale):
    # At 1e-160 final_formation claimed a negative eigenvalue; at 1e154 fig4a "diverged".
    f = br.Formation(np.array(SQUARE, dtype=float) * scale, FIG4A)
    report = f.stability()
    assert report.verdict == "stable"
    ref = br.Formation(SQUARE, FIG4A).stability()
    np.testing.assert_allclose(np.sort_complex(report.eigenvalues), np.sort_complex(ref.eigenvalues), atol=1e-12)
    q0 = np.random.default_rng(3).normal(size=(4, 2))
    ff = f.final_formation(q0 * scale)
    assert ff.converges and ff.failed_condition is None


# --- "Aborts and hangs": Ctrl-C inside an exact certificate -------------------------------------
_EXACT_SCRIPT = textwrap.dedent(
    """
    import sys, time
    sys.path.insert(0, {tests!r})
    import bearingrs as br
    from bearingrs.exact import certify_formation
    from test_exact_modular import workload
    p, edges = workload("float", 20)   # dn = 40, directed: a minute of Routh array in a dev build
    f = br.Formation(p, edges)
    print("started", flush=True)
    t0 = time.monotonic()
    try:
        certify_formation(f, progress=False)
        print("finished", time.monotonic(), time.monotonic() - t0, flush=True)
    except KeyboardInterrupt:
        print("KeyboardInterrupt", time.monotonic(), time.monotonic() - t0, flush=True)
    """
)


def test_ctrl_c_interrupts_the_exact_root_location():
    # The Routh array and the Sturm / Cauchy-index sequences had no checkpoint: a SIGINT during
    # them waited for their end (a minute at dn = 40 in a dev build).
    out, err, sent, code = interrupt_child(_EXACT_SCRIPT.format(tests=str(Path(__file__).parent)), 4.0, timeout=600)
    lines = out.strip().splitlines()
    assert lines, err
    word, *times = lines[-1].split()
    if word == "finished":
        pytest.skip(f"the certificate returned after {float(times[1]):.2f} s, before the signal")
    assert word == "KeyboardInterrupt", lines
    latency = float(times[0]) - sent
    bound = float(os.environ.get("BEARINGRS_TEST_INTERRUPT_LATENCY", "10.0"))
    assert latency < bound, f"KeyboardInterrupt {latency:.2f} s after SIGINT"


def test_exact_cost_estimate_counts_the_routh_array():
    # Directed float formations: the estimate was 2.9 s for dn = 40 (measured 74-124 s, dev
    # build) and 6.5 s for dn = 48 (324 s): it left out the content gcds of the Routh array.
    p, edges = workload("float", 20)
    assert estimate_cost(p.tolist(), edges)["seconds"] > 30
    p, edges = workload("float", 24)
    assert estimate_cost(p.tolist(), edges)["seconds"] > 100
    # integer positions stay cheap (int-48 takes about a second) and small cases are not refused
    p, edges = workload("int", 24)
    assert estimate_cost(p.astype(int).tolist(), edges)["seconds"] < 5
    p, edges = workload("float", 12)
    assert estimate_cost(p.tolist(), edges)["seconds"] < 60


# --- "Errors a user can act on": the generic command and message wording ------------------------
@pytest.mark.parametrize(
    "text, fragment",
    [
        ('{"n": 4, "edges": [[0, ' + "1" * 400 + "]]}", "out of range"),
        ('{"n": 4, "edges": [[0, ' + "1" * 5000 + "]]}", "5000 digits"),
        ('{"n": 4, "edges": [[0, ' + "1" * 30 + "]]}", "out of range"),
        ('{"n": 4, "edges": ' + "[" * 100000 + "]" * 100000 + "}", "nested too deeply"),
        ('{"n": ' + "1" * 400 + ', "edges": []}', "'n'"),
    ],
    ids=["400-digit index", "5000 digits", "30-digit index", "nesting", "400-digit n"],
)
def test_cli_generic_bad_json_is_one_line(tmp_path, capsys, text, fragment):
    path = tmp_path / "g.json"
    path.write_text(text)
    status, _, err = cli(["generic", path], capsys)
    assert_one_line_error(status, err, fragment)


def test_edge_range_messages_name_the_last_agent():
    # "agent 4, outside 0..4" read as if 4 were allowed (a Rust half-open range).
    with pytest.raises(br.FormationError, match=r"refers to agent 4, outside 0\.\.3 \(n = 4"):
        br.Formation(SQUARE, [(0, 4)])
    with pytest.raises(br.FormationError, match=r"outside 0\.\.2 \(n = 3"):
        br.generic_rigidity(3, [(0, 5)], 2)


def test_count_eigenvalues_below_refuses_complex_matrices():
    # The imaginary part was dropped (a numpy ComplexWarning only): [[2, 3i], [3i, 2]] has no
    # real eigenvalue, yet "0 below 0" was returned as if it were diag(2, 2).
    a = sp.csr_array(np.array([[2, 3j], [3j, 2]]))
    with pytest.raises(br.ParameterError, match="real matrix"):
        count_eigenvalues_below(a, 0.0)
    assert count_eigenvalues_below(sp.csr_array(np.eye(3, dtype=int) * 2), 2.5).negative == 3


def test_step_messages_print_floats_briefly():
    # dt = 1e300 was printed with all 301 digits.
    f = br.examples.paper("fig4a")
    with pytest.raises(br.ParameterError, match=r"dt = 1e300 is too large") as info:
        f.simulate(f.positions + 0.1, 1.0, dt=1e300)
    assert len(str(info.value)) < 400
    with pytest.raises(br.ParameterError, match=r"got 1e-300"):
        f.simulate(f.positions + 0.1, 1.0, method="rk45", rtol=1e-300)


# --- "Files" --------------------------------------------------------------------------------------
def test_save_into_a_missing_directory_names_the_file(tmp_path):
    # The error named the hidden temporary (".x.npz.<pid>.<hex>.tmp"), not the user's file.
    f = br.examples.paper("fig4a")
    traj = f.simulate(f.positions + 0.1, 0.1)
    target = tmp_path / "missing" / "x.npz"
    with pytest.raises(FileNotFoundError) as info:
        traj.save(target)
    assert str(target) in str(info.value) and ".tmp" not in str(info.value)
    with pytest.raises(FileNotFoundError, match="x.json"):
        f.to_json(tmp_path / "missing" / "x.json")


def test_cli_simulate_out_naming_a_file(tmp_path, capsys):
    path = tmp_path / "f.json"
    path.write_text(json.dumps({"positions": SQUARE, "edges": FIG4A}))
    existing = tmp_path / "file"
    existing.write_text("keep me")
    status, _, err = cli(["simulate", path, "--out", existing, "--no-plots", "--no-progress"], capsys)
    assert_one_line_error(status, err, "not a directory")
    assert existing.read_text() == "keep me"


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_cli_analyze_of_an_endless_file_is_one_line(capsys, monkeypatch):
    # /dev/zero never ends: the reader stops at its cap (lowered here to keep the test fast)
    from bearingrs import serialize

    monkeypatch.setattr(serialize, "MAX_JSON_BYTES", 1 << 26)
    status, _, err = cli(["analyze", "/dev/zero"], capsys)
    assert_one_line_error(status, err, "/dev/zero", "more than 64 MiB of JSON")


def test_json_files_beyond_the_cap_are_refused_and_below_it_read(tmp_path, monkeypatch):
    from bearingrs import serialize

    path = tmp_path / "f.json"
    path.write_text(json.dumps({"positions": [[0, 0], [1, 0]], "edges": [[0, 1]]}))
    size = path.stat().st_size
    assert serialize._read_capped(path, size) == path.read_bytes()
    with pytest.raises(br.FormationError, match="too large to parse"):
        serialize._read_capped(path, size - 1)
    monkeypatch.setattr(serialize, "_READ_CHUNK", 7)  # many chunks, joined in order
    assert serialize._read_capped(path, size) == path.read_bytes()
    assert serialize._json_size_cap() <= serialize.MAX_JSON_BYTES
