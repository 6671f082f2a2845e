"""CLI polish: broken pipes, strict keys with "did you mean", 1-based hint, bare `bearingrs`,
integer progress counts."""

import json
import subprocess
import sys

import bearingrs as br
from bearingrs.cli import main


def _run(*args, stdin=None):
    return subprocess.run([sys.executable, "-m", "bearingrs", *args], capture_output=True, text=True, timeout=300)


def _closed_pipe_run(*args):
    """Runs the CLI with stdout a pipe whose reader is already gone (`... | head` after head
    exits): every write raises BrokenPipeError."""
    import os

    read, write = os.pipe()
    os.close(read)
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "bearingrs", *args], stdout=write, stderr=subprocess.PIPE, timeout=300
        )
    finally:
        os.close(write)
    return proc


def test_broken_pipe_exits_without_a_traceback(tmp_path):
    path = br.examples.paper("fig4a").to_json(tmp_path / "f.json")
    for args in (["analyze", str(path)], ["analyze", str(path), "--json"], ["paper"]):
        proc = _closed_pipe_run(*args)
        err = proc.stderr.decode()
        assert "Traceback" not in err and "BrokenPipe" not in err, (args, err)
        assert proc.returncode == 1


def test_misspelt_key_says_did_you_mean(tmp_path, capsys):
    path = tmp_path / "f.json"
    path.write_text(json.dumps({"positions": [[0, 0], [1, 0], [0, 1]], "edges": [[0, 1]], "Directed": False}))
    assert main(["analyze", str(path)]) == 2
    err = capsys.readouterr().err
    assert "unknown key 'Directed' (did you mean 'directed'?)" in err and str(path) in err


def test_one_based_edges_get_a_hint(tmp_path, capsys):
    path = tmp_path / "f.json"
    path.write_text(json.dumps({"positions": [[0, 0], [1, 0], [0, 1]], "edges": [[1, 2], [2, 3], [3, 1]]}))
    assert main(["analyze", str(path)]) == 2
    assert "look 1-based" in capsys.readouterr().err


def test_version_field_is_accepted(tmp_path, capsys):
    path = br.examples.paper("fig4a").to_json(tmp_path / "f.json")
    assert json.loads(path.read_text())["version"] == 1
    assert main(["analyze", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["infinitesimally_rigid"] is True


def test_bare_bearingrs_runs_the_paper_demo(capsys):
    assert main([]) == 0
    bare = capsys.readouterr().out
    assert main(["paper"]) == 0
    assert bare == capsys.readouterr().out and "fig5a" in bare


def test_progress_counts_are_integers():
    f = br.examples.paper("fig4a")
    proc = _run("simulate", "--help")
    assert proc.returncode == 0
    import io

    from tqdm import tqdm

    buf = io.StringIO()
    orig = tqdm.__init__

    def spy(self, *a, **k):
        k["file"] = buf
        orig(self, *a, **k)

    tqdm.__init__ = spy
    try:
        f.simulate(f.positions + 0.3, 5.0, dt=0.01, progress=True)
        f.simulate(f.positions + 0.3, 5.0, method="rk45", progress=True)
    finally:
        tqdm.__init__ = orig
    text = buf.getvalue()
    assert "500/500" in text and "500.0" not in text
    assert "t = 5/5" in text
