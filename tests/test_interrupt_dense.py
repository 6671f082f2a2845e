"""Issue 14, Ctrl-C inside one dense decomposition: a faer SVD has no checkpoint, so a SIGINT
during the dense path waited for its end (442 s measured on a 450-agent analysis). The
decompositions now run on a worker pool while the calling thread polls (rust/src/offload.rs):
KeyboardInterrupt within about a second, a later call is not blocked by the abandoned worker,
and the process exits cleanly while that worker still runs."""

import os
import textwrap

import pytest
from strategies import interrupt_child

LATENCY_BOUND = float(os.environ.get("BEARINGRS_TEST_INTERRUPT_LATENCY", "3.0"))

_SCRIPT = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    import bearingrs as br

    n, d, k = {n}, 3, {k}
    rng = np.random.default_rng(0)
    p = rng.standard_normal((n, d))
    edges = np.array([(i, (i + s) % n) for i in range(n) for s in range(1, k + 1)])
    f = br.Formation(p, edges)
    small = br.Formation(p[:30], edges[(edges < 30).all(axis=1)])
    small.analyze(method="dense")  # warm up (pool, imports)
    print("started", flush=True)
    t0 = time.monotonic()
    try:
        f.analyze(method="dense")
        print("finished", time.monotonic(), time.monotonic() - t0, flush=True)
    except KeyboardInterrupt:
        print("KeyboardInterrupt", time.monotonic(), time.monotonic() - t0, flush=True)
    # A later call while the abandoned decomposition may still run: not blocked by it.
    t1 = time.monotonic()
    small.analyze(method="dense")
    print("later", time.monotonic() - t1, flush=True)
    """
)


def _interrupt_dense(n: int, k: int, delay: float) -> tuple[list[str], float, int, str]:
    out, err, sent, code = interrupt_child(_SCRIPT.format(n=n, k=k), delay, timeout=120)
    return out.strip().splitlines(), sent, code, err


def test_ctrl_c_inside_the_dense_svd_raises_promptly():
    # dn = 750, dm = 2250: the verified SVD of R_B alone is ~1e10 multiply-adds (seconds even in
    # a release build on two cores; about a minute in a dev build).
    lines, sent, code, err = _interrupt_dense(250, 3, delay=1.0)
    assert lines, err
    word, *times = lines[0].split()
    if word == "finished":
        pytest.skip(f"the dense analysis returned after {float(times[1]):.2f} s, before the signal")
    assert word == "KeyboardInterrupt", lines
    latency = float(times[0]) - sent
    assert latency < LATENCY_BOUND, f"KeyboardInterrupt {latency:.2f} s after SIGINT"
    later = [x for x in lines if x.startswith("later")]
    assert later, lines
    assert float(later[0].split()[1]) < 30.0
    # The abandoned worker does not make the interpreter abort or hang at exit.
    assert code == 0, err
    assert "panicked" not in err and "Abort" not in err, err
