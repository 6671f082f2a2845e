"""Every file bearingrs writes goes through `bearingrs._files.atomic_write` (issue 14, "Files"):
symbolic links are followed, non-regular targets refused, the directory is fsync'ed after the
rename, and a killed save leaves no temporary file behind after the next successful save."""

import json
import os
import re
import stat
from pathlib import Path

import bearingrs as br
import numpy as np
import pytest
from bearingrs import _files
from bearingrs._files import atomic_write, atomic_write_text, checked_target
from bearingrs.cli import main
from bearingrs.simulation import Trajectory

PACKAGE = Path(br.__file__).parent


@pytest.fixture(scope="module")
def traj():
    f = br.examples.paper("fig4a")
    return f.simulate(f.positions + 0.2, t_end=0.5)


def _temps(directory):
    return sorted(p.name for p in Path(directory).iterdir() if p.name.endswith(".tmp"))


# --- symbolic links -------------------------------------------------------------------------
def test_save_through_a_symlink_rewrites_the_target(tmp_path, traj):
    real = tmp_path / "data" / "run.npz"
    real.parent.mkdir()
    real.write_bytes(b"old run")
    link = tmp_path / "latest.npz"
    link.symlink_to(real)
    assert traj.save(link) == link
    assert link.is_symlink() and os.readlink(link) == str(real)
    back = Trajectory.load(real)
    assert np.array_equal(back.final_positions, traj.final_positions)
    assert _temps(tmp_path) == [] and _temps(real.parent) == []


def test_save_through_a_relative_symlink_chain(tmp_path):
    (tmp_path / "real.json").write_text("{}")
    os.symlink("real.json", tmp_path / "a.json")
    os.symlink("a.json", tmp_path / "b.json")
    br.examples.paper("fig4a").to_json(tmp_path / "b.json")
    assert (tmp_path / "a.json").is_symlink() and (tmp_path / "b.json").is_symlink()
    assert br.Formation.from_json(tmp_path / "real.json").m == 5


def test_dangling_symlink_creates_its_target(tmp_path):
    link = tmp_path / "link.json"
    link.symlink_to(tmp_path / "new.json")
    atomic_write_text(link, "[]")
    assert link.is_symlink() and (tmp_path / "new.json").read_text() == "[]"


def test_symlink_loop_is_a_parameter_error(tmp_path):
    os.symlink(tmp_path / "b", tmp_path / "a")
    os.symlink(tmp_path / "a", tmp_path / "b")
    with pytest.raises(br.ParameterError):
        atomic_write_text(tmp_path / "a", "x")


# --- non-regular targets -----------------------------------------------------------------------
@pytest.mark.skipif(not os.path.exists("/dev/null"), reason="needs /dev/null")
@pytest.mark.parametrize("device", ["/dev/null", "/dev/full"])
def test_devices_are_refused_and_kept(device, traj):
    if not os.path.exists(device):
        pytest.skip(f"no {device}")
    before = os.stat(device)
    with pytest.raises(br.ParameterError, match="character device"):
        traj.save(device)
    with pytest.raises(br.ParameterError, match="character device"):
        br.examples.paper("fig4a").to_json(device)
    after = os.stat(device)
    assert stat.S_ISCHR(after.st_mode) and after.st_rdev == before.st_rdev


def test_symlink_to_a_device_is_refused(tmp_path, traj):
    link = tmp_path / "out.npz"
    link.symlink_to("/dev/null")
    with pytest.raises(br.ParameterError, match=r"-> /dev/null"):
        traj.save(link)
    assert link.is_symlink()


def test_directory_and_fifo_targets_are_refused(tmp_path):
    (tmp_path / "dir").mkdir()
    with pytest.raises(br.ParameterError, match="a directory"):
        atomic_write_text(tmp_path / "dir", "x")
    os.mkfifo(tmp_path / "fifo")
    with pytest.raises(br.ParameterError, match="a FIFO"):
        atomic_write_text(tmp_path / "fifo", "x")
    assert stat.S_ISFIFO(os.stat(tmp_path / "fifo").st_mode)


def test_bad_path_types():
    with pytest.raises(br.ParameterError):
        checked_target("")
    with pytest.raises(br.ParameterError):
        checked_target(3.5)


# --- durability and temporary files ---------------------------------------------------------
def test_directory_is_fsynced_after_the_rename(tmp_path, monkeypatch):
    synced = []
    real_fsync = os.fsync

    def spy(fd):
        synced.append(stat.S_ISDIR(os.fstat(fd).st_mode))
        return real_fsync(fd)

    monkeypatch.setattr(_files.os, "fsync", spy)
    atomic_write_text(tmp_path / "x.json", "[]")
    assert synced == [False, True]  # the file's data, then the directory entry


def test_a_failing_writer_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "x.json"
    target.write_text("old")

    def boom(fh):
        fh.write(b"partial")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, boom)
    assert target.read_text() == "old" and _temps(tmp_path) == []


def test_stale_temporaries_of_a_killed_save_are_removed(tmp_path, traj):
    target = tmp_path / "run.npz"
    dead = tmp_path / ".run.npz.999999999.deadbeef.tmp"  # pid beyond pid_max: that process is gone
    alive = tmp_path / f".run.npz.{os.getppid()}.cafe0001.tmp"  # a live process may still write it
    legacy = tmp_path / ".run.npz.ab12cd34.tmp"  # mkstemp name of older versions, an hour old
    other = tmp_path / ".other.npz.999999999.deadbeef.tmp"  # another target's: not ours to remove
    for p in (dead, alive, legacy, other):
        p.write_bytes(b"half a file")
    os.utime(legacy, (os.path.getmtime(legacy) - 3600,) * 2)
    traj.save(target)
    assert _temps(tmp_path) == sorted([alive.name, other.name])


def test_modes_new_file_and_kept_mode(tmp_path):
    mask = os.umask(0)
    os.umask(mask)
    atomic_write_text(tmp_path / "new.json", "[]")
    assert stat.S_IMODE(os.stat(tmp_path / "new.json").st_mode) == 0o666 & ~mask
    target = tmp_path / "kept.json"
    target.write_text("old")
    os.chmod(target, 0o640)
    atomic_write_text(target, "new")
    assert stat.S_IMODE(os.stat(target).st_mode) == 0o640 and target.read_text() == "new"


# --- the command line's outputs -----------------------------------------------------------------
def test_cli_simulate_output_through_a_symlink(tmp_path, capsys):
    target = tmp_path / "f.json"
    br.examples.paper("fig4a").to_json(target)
    out = tmp_path / "out"
    out.mkdir()
    real = tmp_path / "kept.npz"
    real.write_bytes(b"old")
    (out / "trajectory.npz").symlink_to(real)
    argv = ["simulate", str(target), "--out", str(out), "--t-end", "0.5", "--no-progress", "--no-plots"]
    assert main(argv) == 0
    capsys.readouterr()
    assert (out / "trajectory.npz").is_symlink()
    assert Trajectory.load(real).t[-1] == pytest.approx(0.5)


def test_cli_localize_out_to_a_device_is_one_line(tmp_path, capsys):
    path = tmp_path / "loc.json"
    path.write_text(
        json.dumps(
            {
                "edges": [[0, 1], [1, 2], [2, 0]],
                "bearings": [[1, 0], [0, 1], [-0.6, -0.8]],
                "anchors": [0, 1],
                "anchor_positions": [[0, 0], [3, 0]],
            }
        )
    )
    assert main(["localize", str(path), "--out", "/dev/null"]) == 2
    err = capsys.readouterr().err
    assert "character device" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert main(["localize", str(path), "--out", str(tmp_path / "p.npy")]) == 0
    assert np.load(tmp_path / "p.npy").shape == (3, 2)


def test_explore_save_is_atomic_and_follows_links(tmp_path):
    from bearingrs.explore import explore

    result = explore(n=4, samples=20, seed=1, keep=1)
    real = tmp_path / "elsewhere.json"
    real.write_text("old")
    out = tmp_path / "cases"
    out.mkdir()
    (out / "summary.json").symlink_to(real)
    written = result.save(out)
    assert (out / "summary.json").is_symlink() and json.loads(real.read_text())["config"]["n"] == [4]
    assert len(written) == 1 + len(result.per_n[4].worst) and _temps(out) == []


def test_figures_go_through_the_writer(tmp_path, traj):
    from bearingrs.cli_simulate import write_run_plots

    real = tmp_path / "real.png"
    real.write_bytes(b"old")
    (tmp_path / "convergence.png").symlink_to(real)
    write_run_plots(traj, tmp_path)
    assert real.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and (tmp_path / "convergence.png").is_symlink()


# --- one writer ----------------------------------------------------------------------------------
WRITER_CALLS = re.compile(r"\.savefig\(|\.write_text\(|\.write_bytes\(|np\.save\(|np\.savez|\.to_csv\(|\.to_parquet\(|"
                          r"os\.replace\(|open\([^)]*['\"][wax]b?['\"]|\.save\(str\(")  # fmt: skip


def test_every_writer_goes_through_atomic_write():
    """No module of the package writes a file itself (figures into memory buffers excepted)."""
    offenders = []
    for module in sorted(PACKAGE.glob("*.py")):
        if module.name == "_files.py":
            continue
        for number, line in enumerate(module.read_text().splitlines(), 1):
            code = line.split("#")[0]
            if code.lstrip().startswith((">>>", "...")):
                continue
            if WRITER_CALLS.search(code) and "lambda fh" not in code and "buf" not in code and "fh," not in code:
                offenders.append(f"{module.name}:{number}: {line.strip()}")
    assert offenders == []
