"""Hypothesis strategies for random formations shared by the test modules."""

import numpy as np
from hypothesis import strategies as st


@st.composite
def formations(draw, dims=(2, 3, 4), max_n=30, undirected=None, integer=False):
    """(positions (n, d), edges (m, 2), undirected flag): random digraph on random points."""
    d = draw(st.sampled_from(dims))
    n = draw(st.integers(2, max_n))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    if integer:
        p = rng.integers(-10, 11, size=(n, d)).astype(float)
        # distinct points so that every edge has a bearing
        while len({tuple(r) for r in p}) < n:
            p = rng.integers(-10, 11, size=(n, d)).astype(float)
    else:
        p = rng.normal(size=(n, d)) * draw(st.sampled_from([1e-3, 1.0, 1e3]))
    density = draw(st.floats(0.05, 0.9))
    is_undirected = draw(st.booleans()) if undirected is None else undirected
    pairs = [(i, j) for i in range(n) for j in range(n) if i != j and (not is_undirected or i < j)]
    mask = rng.random(len(pairs)) < density
    edges = np.array([e for e, keep in zip(pairs, mask) if keep], dtype=np.int64).reshape(-1, 2)
    return p, edges, is_undirected


def directed_edges(edges, undirected):
    """The directed edge list a formation built from `edges` has."""
    if not undirected:
        return edges
    out = np.empty((2 * len(edges), 2), dtype=np.int64)
    out[0::2] = edges
    out[1::2] = edges[:, ::-1]
    return out


def diagonal_grid(k=3):
    """A k x k grid with its diagonals, undirected and infinitesimally bearing rigid in R^2
    (agent y * k + x at (x, y))."""
    import bearingrs as br

    p = np.array([[x, y] for y in range(k) for x in range(k)], dtype=float)
    pairs = []
    for y in range(k):
        for x in range(k):
            i = y * k + x
            if x + 1 < k:
                pairs.append((i, i + 1))
            if y + 1 < k:
                pairs.append((i, i + k))
            if x + 1 < k and y + 1 < k:
                pairs.append((i, i + k + 1))
    return br.Formation.undirected(p, pairs)


def interrupt_child(script: str, delay: float, timeout: float = 60.0) -> tuple[str, str, float, int]:
    """Runs `script` in a new interpreter, waits for its "started" line, sends SIGINT `delay`
    seconds later; returns (stdout, stderr, time.monotonic() at the signal, returncode).
    time.monotonic is CLOCK_MONOTONIC: one clock for both processes."""
    import signal
    import subprocess
    import sys
    import time

    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = child.stdout.readline()
        assert line.strip() == "started", line + child.stderr.read()
        time.sleep(delay)
        sent = time.monotonic()
        child.send_signal(signal.SIGINT)
        out, err = child.communicate(timeout=timeout)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    return out, err, sent, child.returncode


def cli(argv, capsys):
    """(exit status, stdout, stderr) of `bearingrs argv` run in this process."""
    from bearingrs.cli import main

    try:
        status = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse's own errors
        status = exc.code
    out, err = capsys.readouterr()
    return status, out, err


def assert_one_line_error(status, err, *fragments):
    """The CLI's contract for bad input: exit 2, one line on stderr naming the problem."""
    assert status == 2, err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    for fragment in fragments:
        assert fragment in err, err


def outputs_on_threads(script: str, tmp_path, threads=("1", "3")) -> list:
    """Runs `script` in a new interpreter once per entry of `threads` (RAYON_NUM_THREADS), with
    the path of a fresh output file as sys.argv[1]; returns those paths, in that order."""
    import os
    import subprocess
    import sys

    outs = []
    for count in threads:
        out = tmp_path / f"out-{count}-threads"
        env = dict(os.environ, RAYON_NUM_THREADS=count)
        subprocess.run([sys.executable, "-c", script, str(out)], check=True, env=env)
        outs.append(out)
    return outs
