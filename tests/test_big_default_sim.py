"""Issue 14: a 100 000-agent `simulate` with default arguments aborted with SIGABRT (and
`bearingrs simulate` then wrote nothing). Every such call must return or raise a Python
exception: run in a subprocess so that an abort fails the test instead of killing the suite.
The full size runs with BEARINGRS_SLOW_TESTS=1; CI runs a 20 000-agent version and one under a
small memory budget. ResourceLimitError is also a MemoryError (allocation refusals)."""

import os
import subprocess
import sys
import textwrap

import bearingrs as br
import pytest

SLOW = os.environ.get("BEARINGRS_SLOW_TESTS") == "1"

_SCRIPT = """
import sys
import numpy as np
import bearingrs as br
from scipy.spatial import cKDTree
n, t_end, memory_limit = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
rng = np.random.default_rng(0)
p = rng.random((n, 3))
_, idx = cKDTree(p).query(p, 5)
edges = np.column_stack([np.repeat(np.arange(n), 4), idx[:, 1:].ravel()])
f = br.Formation(p, edges)
p0 = p + 0.01 * rng.standard_normal(p.shape)
kwargs = {} if memory_limit == "default" else {"memory_limit": int(memory_limit)}
try:
    traj = br.simulate(f, p0, t_end, **kwargs)
    print("returned", traj.stop_reason, len(traj.t), traj.positions is None)
except MemoryError as exc:
    print("raised", type(exc).__name__, isinstance(exc, br.BearingrsError), str(exc).splitlines()[0][:200])
"""


def _run(n, t_end, memory_limit="default", timeout=1800):
    out = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(_SCRIPT), str(n), str(t_end), str(memory_limit)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert out.returncode == 0, f"exit {out.returncode}: {out.stderr[-2000:]}"
    return out.stdout.split()


def test_resource_limit_error_is_a_memory_error():
    assert issubclass(br.ResourceLimitError, MemoryError)
    assert issubclass(br.ResourceLimitError, br.BearingrsError) and issubclass(br.ResourceLimitError, ValueError)
    with pytest.raises(MemoryError):
        raise br.ResourceLimitError("x")


def test_default_run_returns_at_twenty_thousand_agents():
    words = _run(20000, 0.01)
    assert words[:2] == ["returned", "t_end"], words


def test_small_memory_budget_shrinks_the_records():
    # 20 000 agents in R^3: the default 1000 records of positions (480 MB) do not fit in 16 MiB;
    # the run keeps as many as fit.
    words = _run(20000, 0.01, memory_limit=16 * 2**20)
    assert words[:2] == ["returned", "t_end"] and 2 <= int(words[2]) * 20000 * 3 * 8 <= 16 * 2**20, words


def test_tiny_memory_budget_refuses_with_a_memory_error():
    # Not even the state fits in 64 KiB: a ResourceLimitError, caught as MemoryError, raised
    # before the run, never an abort.
    words = _run(20000, 0.01, memory_limit=2**16)
    assert words[:3] == ["raised", "ResourceLimitError", "True"], words


@pytest.mark.skipif(not SLOW, reason="100 000 agents: set BEARINGRS_SLOW_TESTS=1")
def test_default_run_returns_or_raises_at_one_hundred_thousand_agents():
    words = _run(100000, 0.01)
    assert words[0] in ("returned", "raised"), words
