"""The command line: `bearingrs paper`, `bearingrs analyze FILE`, and their errors."""

import json
import subprocess
import sys

import pytest
from bearingrs.cli import main


def test_paper_table(capsys):
    assert main(["paper"]) == 0
    out = capsys.readouterr().out
    rows = {line.split()[0]: line.split() for line in out.splitlines() if line.startswith("fig")}
    # formation n m rankRB rankLB dimN(RB) dimN(LB) rigid persistent prop1 gap
    assert rows["fig4a"][1:10] == ["4", "5", "5", "5", "3", "3", "yes", "yes", "yes"]
    assert rows["fig4b"][1:10] == ["4", "4", "4", "4", "4", "4", "no", "yes", "yes"]
    assert rows["fig5a"][1:10] == ["4", "5", "5", "4", "3", "4", "yes", "no", "no"]
    assert rows["fig5b"][1:10] == ["4", "4", "4", "3", "4", "5", "no", "no", "no"]


def test_paper_json(capsys):
    assert main(["paper", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    by_name = {r["formation"]: r for r in rows}
    assert set(by_name) == {"fig1a", "fig1b", "fig4a", "fig4b", "fig5a", "fig5b"}
    assert by_name["fig5a"]["infinitesimally_rigid"] and not by_name["fig5a"]["persistent"]
    assert by_name["fig5a"]["laplacian"]["rank"] == 4


def test_analyze_file(tmp_path, capsys):
    path = tmp_path / "triangle.json"
    path.write_text(
        json.dumps({"positions": [[0, 0], [1, 0], [0, 1]], "edges": [[0, 1], [1, 2], [2, 0]], "directed": False})
    )
    assert main(["analyze", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["m"] == 6 and out["infinitesimally_rigid"] and out["persistent"]
    assert main(["analyze", str(path)]) == 0
    assert "infinitesimally bearing rigid: True" in capsys.readouterr().out


@pytest.mark.parametrize(
    "content, message",
    [
        ("{not json", "not valid JSON"),
        ("[1, 2]", "JSON object"),
        ('{"positions": [[0, 0], [1, 1]]}', "missing key(s) 'edges'"),
        ('{"positions": [[0, 0], [1, 1]], "edges": [[0, 5]]}', "agent 5"),
        ('{"positions": [[0, 0], [1, 1]], "edges": [[0, 1]], "directed": "yes"}', "'directed' must be"),
        ('{"positions": [[0, 0], [1]], "edges": [[0, 1]]}', "rectangular"),
    ],
)
def test_analyze_malformed_files(tmp_path, capsys, content, message):
    path = tmp_path / "bad.json"
    path.write_text(content)
    assert main(["analyze", str(path)]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_analyze_missing_file(capsys):
    assert main(["analyze", "/nonexistent/formation.json"]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_console_entry_points():
    out = subprocess.run(
        [sys.executable, "-m", "bearingrs", "paper"], capture_output=True, text=True, check=True
    ).stdout
    assert "fig5b" in out


def test_generic_command(tmp_path, capsys):
    path = tmp_path / "cycle.json"
    path.write_text(json.dumps({"n": 4, "edges": [[0, 1], [1, 2], [2, 3], [3, 0]]}))
    assert main(["generic", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert not out["generically_rigid"] and out["generic_rank"] == 4 == out["modular_rank"]
    assert main(["generic", str(path), "--d", "3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["generically_rigid"] and out["generic_rank"] == 8 == out["rigid_rank"]
    assert main(["generic", str(path)]) == 0
    assert "generically bearing rigid: no" in capsys.readouterr().out
    path.write_text(json.dumps({"edges": [[0, 1]]}))
    assert main(["generic", str(path)]) == 2
    assert "'n'" in capsys.readouterr().err
    path.write_text(json.dumps({"n": 3, "edges": [[0, 7]]}))
    assert main(["generic", str(path)]) == 2
    assert "7" in capsys.readouterr().err
