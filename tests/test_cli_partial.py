"""Issue 14, "the CLI writes what it has": `bearingrs simulate --out D` interrupted by Ctrl-C, or
stopped mid-run by an error, writes the partial trajectory (atomically, with its stop_reason)
and exits non-zero with a one-line message; `simulate` attaches the run so far to a mid-run
exception."""

import json
import os
import signal
import subprocess
import sys
import time

import bearingrs as br
import numpy as np
import pytest
from bearingrs.cli import main


def _formation_file(tmp_path, n=3000):
    rng = np.random.default_rng(0)
    p = rng.standard_normal((n, 2))
    edges = [[i, (i + k) % n] for i in range(n) for k in (1, 2, 3)]
    path = tmp_path / "f.json"
    path.write_text(json.dumps({"positions": p.tolist(), "edges": edges}))
    return path


def test_ctrl_c_writes_the_partial_trajectory(tmp_path):
    f = _formation_file(tmp_path)
    out = tmp_path / "run"
    child = subprocess.Popen(
        [sys.executable, "-m", "bearingrs", "simulate", str(f), "--t-end", "1e7", "--dt", "0.01"]
        + ["--out", str(out), "--no-plots", "--no-progress"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # Wait until the run is under way (the core is imported and the simulator built).
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not out.exists():
            time.sleep(0.05)
        time.sleep(2.0)
        assert child.poll() is None, child.communicate()
        child.send_signal(signal.SIGINT)
        stdout, stderr = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert child.returncode == 130, stderr
    assert "Traceback" not in stderr
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("interrupted at t = "), stderr
    traj = br.Trajectory.load(out / "trajectory.npz")
    assert traj.stop_reason == "interrupted"
    assert 0 < traj.t[-1] < 1e7 and traj.final_positions.shape == (3000, 2)
    assert f"wrote {out / 'trajectory.npz'}" in stdout
    # Atomic: no temporary file is left next to the result.
    assert sorted(os.listdir(out)) == ["trajectory.npz"]


def test_mid_run_error_travels_with_the_run_so_far():
    g = br.examples.paper("fig4a")
    calls = []

    def path(t):
        calls.append(t)
        if t > 0.5:
            raise br.ParameterError("the leader path gave up")
        return g.positions[[0, 2]]

    with pytest.raises(br.ParameterError, match="gave up") as info:
        br.simulate(g, g.positions * 1.1, 2.0, leaders=[0, 2], leader_positions=path, method="rk45")
    traj = info.value.trajectory
    assert traj.stop_reason == "error"
    assert 0 < traj.t[-1] <= 0.5 + 1e-12
    assert np.isfinite(traj.final_positions).all()


def test_cli_writes_the_run_so_far_on_a_mid_run_error(tmp_path, monkeypatch, capsys):
    # The CLI path of a mid-run failure, via a simulate that fails like the core does mid-run.
    import bearingrs.simulation as simulation

    real = simulation.simulate

    def failing(*args, **kwargs):
        kwargs = dict(kwargs, max_records=5)
        kwargs.pop("record_every", None)
        traj = real(*args, **kwargs)
        exc = br.ResourceLimitError("the records would pass the memory budget\n(details)")
        exc.trajectory = traj
        raise exc

    monkeypatch.setattr(simulation, "simulate", failing)
    f = _formation_file(tmp_path, n=30)
    out = tmp_path / "run"
    status = main(["simulate", str(f), "--t-end", "1", "--out", str(out), "--no-plots", "--no-progress"])
    captured = capsys.readouterr()
    assert status == 1
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert len(lines) == 1 and "stopped at t = 1" in lines[0] and "memory budget (details)" in lines[0], lines
    assert br.Trajectory.load(out / "trajectory.npz").t[-1] == pytest.approx(1.0)


def test_cli_memory_error_is_one_line(tmp_path, monkeypatch, capsys):
    import bearingrs.simulation as simulation

    def oom(*args, **kwargs):
        raise MemoryError

    monkeypatch.setattr(simulation, "simulate", oom)
    f = _formation_file(tmp_path, n=30)
    status = main(["simulate", str(f), "--t-end", "1", "--out", str(tmp_path / "o"), "--no-plots", "--no-progress"])
    err = capsys.readouterr().err
    assert status == 2 and err.strip().count("\n") == 0 and "out of memory" in err, err
