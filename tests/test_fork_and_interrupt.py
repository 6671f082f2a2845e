"""Regression tests for issue 14, "Aborts and hangs": fork safety of the thread pool and Ctrl-C
during long Rust calls. Every wait has a timeout, so a regression fails instead of hanging."""

import multiprocessing as mp
import os
import signal
import textwrap
import time

import bearingrs as br
import numpy as np
import pytest
from strategies import interrupt_child


def _work(seed: int) -> tuple:
    """Calls that run on the thread pool (assembly, sparse and dense analysis, the pebble game,
    a short simulation); sizes chosen so that rayon splits the work."""
    rng = np.random.default_rng(seed)
    n = 400
    p = rng.standard_normal((n, 3))
    edges = np.array([(i, (i + k) % n) for i in range(n) for k in (1, 2, 3, 5)])
    f = br.Formation(p, edges)
    sparse = f.analyze(method="sparse")
    small = br.Formation(p[:40], edges[(edges < 40).all(axis=1)])
    dense = small.analyze(method="dense")
    lap = f.bearing_laplacian()
    generic = br.generic_rigidity(n, edges, d=3)
    traj = br.simulate(small, small.positions + 0.01, t_end=0.5, record_positions=False)
    return (
        bool(sparse.infinitesimally_rigid),
        bool(dense.infinitesimally_rigid),
        lap.shape,
        bool(generic.rigid),
        traj.stop_reason,
    )


@pytest.mark.parametrize("context", ["fork", "forkserver", "spawn"])
def test_workers_call_bearingrs_after_a_parallel_call_in_the_parent(context):
    # Issue 14: after a parallel call in the parent, a forked worker that called bearingrs hung
    # forever (rayon's global pool has no threads in a forked child).
    if context not in mp.get_all_start_methods():
        pytest.skip(f"start method {context!r} not available")
    expected = _work(0)
    with mp.get_context(context).Pool(2) as pool:
        got = pool.map_async(_work, [0, 0]).get(timeout=120)
    assert got == [expected, expected]


def test_a_forked_child_of_a_forked_child_still_works():
    if "fork" not in mp.get_all_start_methods():
        pytest.skip("no fork")
    _work(1)
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: use bearingrs, fork again, and report both results
        try:
            first = _work(1)
            with mp.get_context("fork").Pool(1) as pool:
                second = pool.apply_async(_work, (1,)).get(timeout=60)
            os.write(w, b"ok" if first == second else b"mismatch")
        finally:
            os._exit(0)
    os.close(w)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        done, _ = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        time.sleep(0.1)
    else:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        pytest.fail("the forked child hung")
    assert os.read(r, 16) == b"ok"


# --- Ctrl-C --------------------------------------------------------------------------------

_PRELUDE = """
import sys, time
import numpy as np
import bearingrs as br
"""

# Each setup builds the input (not timed); CALL is the long call interrupted ~1 s after it starts.
_LONG_CALLS = {
    "sparse_analysis": (
        """
n = 12000
rng = np.random.default_rng(0)
p = rng.standard_normal((n, 3))
edges = np.array([(i, (i + k) % n) for i in range(n) for k in (1, 7, 49, 343)])
f = br.Formation(p, edges)
""",
        "f.analyze(method='sparse')",
    ),
    "generic_rigidity": (
        """
n = 20000
rng = np.random.default_rng(0)
edges = np.array([(i, int(j)) for i in range(n) for j in rng.integers(0, n, 2) if j != i])
""",
        "br.generic_rigidity(n, edges, d=3)",
    ),
    "random_rank_mod_p": (
        """
# random attachments: expander-like, so the elimination mod p fills (seconds even in release;
# a banded graph eliminates without fill and returns before the signal)
n = 30000
rng = np.random.default_rng(1)
edges = np.array([(i, int(j)) for i in range(n) for j in rng.integers(0, n, 2) if j != i])
""",
        "br.random_rank_mod_p(n, edges, d=2)",
    ),
}


LATENCY_BOUND = float(os.environ.get("BEARINGRS_TEST_INTERRUPT_LATENCY", "10.0"))


def _run_interrupted(setup: str, call: str, delay: float = 1.0) -> tuple[str, float, float]:
    """Runs `call` in a subprocess, sends SIGINT `delay` s after it started; returns the child's
    verdict ("KeyboardInterrupt" or "finished"), the latency from the signal to the exception,
    and the call's duration."""
    script = (
        _PRELUDE
        + textwrap.dedent(setup)
        + textwrap.dedent(
            f"""
        print("started", flush=True)
        t0 = time.monotonic()
        try:
            {call}
            print("finished", time.monotonic(), time.monotonic() - t0, flush=True)
        except KeyboardInterrupt:
            print("KeyboardInterrupt", time.monotonic(), time.monotonic() - t0, flush=True)
        """
        )
    )
    out, err, sent, _ = interrupt_child(script, delay)
    verdict = out.strip().splitlines()[-1] if out.strip() else err
    word, *times = verdict.split()
    if len(times) != 2:
        return word, float("nan"), float("nan")
    return word, float(times[0]) - sent, float(times[1])


@pytest.mark.parametrize("name", sorted(_LONG_CALLS))
def test_ctrl_c_interrupts_long_rust_calls(name):
    # Issue 14: long Rust calls ignored SIGINT until they returned (sparse analysis 18 s,
    # generic_rigidity 82 s). Each checks for signals in chunks and raises KeyboardInterrupt.
    setup, call = _LONG_CALLS[name]
    word, latency, took = _run_interrupted(setup, call)
    if word == "finished":
        pytest.skip(f"{name} returned after {took:.2f} s, before the signal (a fast machine): nothing to interrupt")
    assert word == "KeyboardInterrupt", word
    # ~0.1 s in a release build; the bound leaves room for a debug build on a loaded machine.
    assert latency < LATENCY_BOUND, f"{name}: KeyboardInterrupt {latency:.2f} s after SIGINT"


# --- rk45 step cap ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "options, named",
    [
        ({"t_end": 1e300}, "stability-limited steps"),
        ({"t_end": 1.0, "max_step": 1e-300}, "max_step"),
        ({"t_end": 1e300, "max_step": 1.0}, "max_step"),
    ],
)
def test_rk45_runs_that_cannot_finish_are_refused_up_front(options, named):
    # Issue 14: these ran until the process aborted (or forever), also without recorded positions.
    f = br.examples.paper("fig4a")
    t0 = time.monotonic()
    with pytest.raises(br.ResourceLimitError, match="MAX_ADAPTIVE_STEPS") as info:
        br.simulate(f, f.positions + 0.3, method="rk45", record_positions=False, **options)
    assert named in str(info.value)
    assert time.monotonic() - t0 < 5.0


def test_rk45_with_control_tol_may_run_to_a_huge_t_end():
    # With control_tol the run stops at convergence, so a huge t_end is not refused.
    f = br.examples.paper("fig4a")
    traj = br.simulate(f, f.positions + 0.3, 1e300, method="rk45", control_tol=1e-6, record_positions=False)
    assert traj.stop_reason == "converged"
