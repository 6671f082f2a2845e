"""One RK4 step of the bearing-only law u_i = -sum_j P_{g_ij} g*_ij in R^2 at 10^4, 10^5, 10^6
agents: the Rust core (``law="bearing-only"``, classic four-stage RK4 through the edge-term sweep)
against a strong vectorized numpy step (gathers by fancy indexing, per-agent sums by
``np.bincount``, no Python loop over agents or edges).

    python benches/bearing_only_step.py                 # n = 1e4, 1e5, 1e6
    python benches/bearing_only_step.py --sizes 10000   # quick

Workload: the undirected triangulated lattice of benches/workloads.py (edges to +x, +y and the
+diagonal neighbour, both directions: about 6 directed edges per agent), the start a 10%
perturbation of the target. The Rust time per step is (time of advance(K + 1) - time of
advance(1)) / K on one prepared `_core.Simulator` (no setup, nothing recorded between), the
numpy time the median of K steps. Both use the same dt; the final states agree to rounding
(checked). Ratios and the log-log slope of time against n are reported. Build the extension in
release mode first (``maturin develop --release``). Results: benches/results/bearing-only/.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def numpy_field(p, tails, heads, g_star, n):
    """u = -sum over out-edges of (g* - g (g . g*)), vectorized."""
    e = p[heads] - p[tails]
    g = e / np.sqrt(np.einsum("ij,ij->i", e, e))[:, None]
    dot = np.einsum("ij,ij->i", g, g_star)
    term = g_star - g * dot[:, None]
    return -np.column_stack([np.bincount(tails, weights=term[:, a], minlength=n) for a in range(p.shape[1])])


def numpy_rk4_step(p, h, tails, heads, g_star, n):
    k1 = numpy_field(p, tails, heads, g_star, n)
    k2 = numpy_field(p + (h / 2) * k1, tails, heads, g_star, n)
    k3 = numpy_field(p + (h / 2) * k2, tails, heads, g_star, n)
    k4 = numpy_field(p + h * k3, tails, heads, g_star, n)
    return p + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)


def case(n: int, steps: int) -> dict:
    import bearingrs as br
    import workloads

    p, e = workloads.lattice(n, 2)
    n = len(p)
    pairs = np.unique(np.sort(e, axis=1), axis=0)
    f = br.Formation.undirected(p, pairs)
    p0 = p + 0.1 * np.random.default_rng(7).standard_normal(p.shape)
    edges = f.edges
    tails, heads = edges[:, 0].copy(), edges[:, 1].copy()
    g_star = p[heads] - p[tails]
    g_star /= np.linalg.norm(g_star, axis=1)[:, None]
    dt = 1e-3
    reps = 3
    t_end = (reps * steps + 1) * dt
    sim = br._core.Simulator(f._core, p0, t_end, dt=dt, law="bearing-only", max_records=2, record_positions=False)
    t0 = time.perf_counter()
    sim.advance(1)
    t1 = time.perf_counter()
    first = t1 - t0
    chunks = []
    for _ in range(reps):  # median of `reps` chunks of `steps` steps (a noisy, shared machine)
        a = time.perf_counter()
        sim.advance(steps)
        chunks.append((time.perf_counter() - a) / steps)
    rust_step = statistics.median(chunks)
    # numpy
    x = p0.copy()
    times = []
    for _ in range(reps * steps + 1):
        s = time.perf_counter()
        x = numpy_rk4_step(x, dt, tails, heads, g_star, n)
        times.append(time.perf_counter() - s)
    numpy_step = statistics.median(times[1:])
    diff = float(np.abs(sim.state() - x).max())
    return {
        "n": n,
        "m_directed": len(edges),
        "steps": steps,
        "rust_step_s": rust_step,
        "rust_first_step_s": first,
        "numpy_step_s": numpy_step,
        "speedup": numpy_step / rust_step,
        "max_state_difference": diff,
    }


def slope(rows, key):
    ns = np.log([r["n"] for r in rows])
    ts = np.log([r[key] for r in rows])
    return float(np.polyfit(ns, ts, 1)[0]) if len(rows) > 1 else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000, 1_000_000])
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--out", default=str(HERE / "results" / "bearing-only"))
    args = ap.parse_args()
    rows = []
    for n in args.sizes:
        row = case(n, args.steps)
        rows.append(row)
        print(
            f"n={row['n']:>8}: rust {row['rust_step_s'] * 1e3:9.3f} ms/step, numpy {row['numpy_step_s'] * 1e3:9.3f} "
            f"ms/step, speedup {row['speedup']:6.1f}x (states differ by {row['max_state_difference']:.1e})",
            flush=True,
        )
    result = {
        "command": "python benches/bearing_only_step.py " + " ".join(sys.argv[1:]),
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "rayon_threads": os.environ.get("RAYON_NUM_THREADS", "default"),
        },
        "load_average_at_end": os.getloadavg(),
        "rows": rows,
        "slope_rust": slope(rows, "rust_step_s"),
        "slope_numpy": slope(rows, "numpy_step_s"),
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        "# One bearing-only RK4 step in R^2: Rust core vs vectorized numpy",
        "",
        f"Command: `{result['command']}` (release build; {result['machine']['cpus']} CPUs, "
        f"RAYON_NUM_THREADS={result['machine']['rayon_threads']}). Workload and method: see the docstring of "
        "benches/bearing_only_step.py.",
        "",
        "| n | directed edges | Rust ms/step | numpy ms/step | speedup |",
        "|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['n']} | {r['m_directed']} | {r['rust_step_s'] * 1e3:.3f} | {r['numpy_step_s'] * 1e3:.3f} | "
            f"{r['speedup']:.1f}x |"
        )
    lines += [
        "",
        f"Log-log slope of time per step against n: Rust {result['slope_rust']:.3f}, numpy "
        f"{result['slope_numpy']:.3f}.",
        "",
    ]
    big = [r for r in rows if r["n"] >= 900_000]
    if big:
        r = big[-1]
        verdict = "met" if r["speedup"] >= 5.0 else "not met"
        lines += [
            f"Target of issue 10 (>= 5x the numpy step at 1e6 agents): {verdict} ({r['speedup']:.1f}x at n = {r['n']}).",
            "",
        ]
    (out / "README.md").write_text("\n".join(lines))
    print(f"slopes: rust {result['slope_rust']:.3f}, numpy {result['slope_numpy']:.3f}; wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
