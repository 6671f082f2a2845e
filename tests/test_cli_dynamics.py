"""`bearingrs simulate --dynamics double-integrator --kp --kv` and `--law tracking` from the CLI."""

import subprocess
import sys

import bearingrs as br
import numpy as np

SQUARE = np.array([[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]])
PAIRS = [(0, 3), (0, 1), (1, 2), (2, 3), (1, 3)]


def run(tmp_path, *extra):
    f = br.Formation.undirected(SQUARE, PAIRS)
    path = tmp_path / "square.json"
    f.to_json(path)
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "bearingrs", "simulate", str(path), "--seed", "1", "--t-end", "20"]
    cmd += ["--method", "rk45", "--out", str(out), "--no-progress", "--no-plots", *extra]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    return res, out


def test_double_integrator_from_the_cli(tmp_path):
    res, out = run(tmp_path, "--dynamics", "double-integrator", "--kp", "1.5", "--kv", "2.5")
    assert res.returncode == 0, res.stderr
    assert "double-integrator (kp 1.5, kv 2.5" in res.stdout


def test_tracking_from_the_cli(tmp_path):
    res, out = run(tmp_path, "--law", "tracking", "--kp", "2", "--leaders", "0,2", "--maneuver", "translate:0.2,0")
    assert res.returncode == 0, res.stderr
    assert "law tracking" in res.stdout
    back = br.simulation.Trajectory.load(out / "trajectory.npz")
    assert back.law == "tracking"
    res, _ = run(tmp_path, "--law", "tracking", "--leaders", "0")
    assert res.returncode != 0 and "L_ff" in res.stderr and "Traceback" not in res.stderr
