"""`br.simulate` with default arguments (a fixed dt aside) against the bare stepping and the
vectorized numpy/scipy RK4 peer, at 2e5 agents (issue 9's target: >= 5x the peer, <= 1.3x the
bare stepping, peak memory reported).

    python benches/simulate_defaults.py                      # n = 2e5, d = 2, 20 and 200 steps
    python benches/simulate_defaults.py --n 20000 --dims 2   # smaller

Cases, each in its own subprocess (RAYON_NUM_THREADS=2, BLAS single-threaded) so that its peak
RSS (ru_maxrss) is its own:

- `default`: ``br.simulate(f, p0, t_end=steps * dt, dt=dt)``: default records (at most 1000
  frames of positions, metrics at every recorded step), the whole call timed (operator build and
  agent reordering, stepping, handing the records to numpy);
- `bare`: the same call recording only the end points (``max_records=2``): the stepping plus the
  same setup; `default / bare` is the cost of the default recording;
- `peer`: classic RK4 with scipy CSR matvecs (benches/peers.py: ``k1 = L @ x`` ...), L_B
  assembled by the vectorized peer outside the timing (reported separately), nothing recorded.

Build the extension in release mode first (``maturin develop --release`` or ``pip install .``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_case(spec: dict) -> dict:
    import bearingrs as br
    import peers
    import workloads

    p, e, undirected = workloads.workload("knn4", spec["n"], spec["d"])
    e = peers.directed(e, undirected)
    p0 = p + 0.1 * np.random.default_rng(7).standard_normal(p.shape)
    f = br.Formation(p, e)
    dt = 0.5 * br._core.choose_rk4_step(f._core, 1.0).max_stable_dt
    steps = spec["steps"]
    t_end = steps * dt
    baseline = _peak_rss_mb()
    out: dict = {**spec, "m": len(e), "dt": dt}
    times = []
    for _ in range(spec["repeats"]):
        if spec["impl"] == "peer":
            lap_start = time.perf_counter()
            lap = peers.bearing_laplacian(p, e)
            out["peer_assembly_s"] = time.perf_counter() - lap_start
            x0 = p0.reshape(-1)
            start = time.perf_counter()
            x = peers.rk4(lap, x0, dt, steps)
            times.append(time.perf_counter() - start)
            out["records"] = 0
            final = x.reshape(p.shape)
            del lap
        else:
            kwargs = {} if spec["impl"] == "default" else {"max_records": 2}
            start = time.perf_counter()
            traj = br.simulate(f, p0, t_end, dt, **kwargs)
            times.append(time.perf_counter() - start)
            assert traj.stop_reason == "t_end" and int(traj.steps[-1]) == steps
            out["records"] = len(traj.t)
            out["record_bytes"] = int(traj.positions.nbytes)
            final = traj.final_positions
            del traj
    out["median_s"] = statistics.median(times)
    out["times_s"] = times
    out["peak_rss_mb"] = _peak_rss_mb()
    out["rss_before_run_mb"] = baseline
    out["final_checksum"] = float(np.abs(final).sum())
    return out


def spawn(spec: dict, timeout: float) -> dict:
    env = dict(os.environ, RAYON_NUM_THREADS="2", OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    cmd = [sys.executable, str(Path(__file__).resolve()), "--case", json.dumps(spec)]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout, check=False)
    if res.returncode != 0:
        return {**spec, "failed": res.stderr.strip().splitlines()[-1:]}
    return json.loads(res.stdout.strip().splitlines()[-1])


def summarise(rows: list[dict]) -> str:
    lines = [
        "# br.simulate with default arguments (fixed dt) at scale",
        "",
        (
            f"Machine: {os.cpu_count()} cores, RAYON_NUM_THREADS=2. knn4 sensing graph on random points "
            "(benches/workloads.py), dt = half the largest stable RK4 step. Times are medians of the "
            "repeats, each case in its own process."
        ),
        "",
        (
            "| d | n | steps | default (s) | bare (s) | default / bare | scipy peer (s) | peer / default | "
            "peer L_B assembly (s) | records | record MB | peak RSS MB default / bare / peer |"
        ),
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    key = {(r["impl"], r["d"], r["n"], r["steps"]): r for r in rows if "failed" not in r}
    for d, n, steps in sorted({(r["d"], r["n"], r["steps"]) for r in rows}):
        dflt, bare, peer = (key.get((i, d, n, steps)) for i in ("default", "bare", "peer"))
        if not (dflt and bare and peer):
            lines.append(f"| {d} | {n:.0e} | {steps} | missing case(s) | | | | | | | | |")
            continue
        lines.append(
            f"| {d} | {n:.0e} | {steps} | {dflt['median_s']:.3f} | {bare['median_s']:.3f} | "
            f"{dflt['median_s'] / bare['median_s']:.2f} | {peer['median_s']:.3f} | "
            f"{peer['median_s'] / dflt['median_s']:.1f} | {peer['peer_assembly_s']:.3f} | {dflt['records']} | "
            f"{dflt['record_bytes'] / 1e6:.0f} | {dflt['peak_rss_mb']:.0f} / {bare['peak_rss_mb']:.0f} / "
            f"{peer['peak_rss_mb']:.0f} |"
        )
    failed = [r for r in rows if "failed" in r]
    if failed:
        lines += ["", "Failed:", ""] + [
            f"- {r['impl']} d={r['d']} n={r['n']} steps={r['steps']}: {r['failed']}" for r in failed
        ]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=200_000)
    parser.add_argument("--dims", default="2")
    parser.add_argument("--steps", default="20,200")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--timeout", type=float, default=1200.0)
    parser.add_argument("--out", default=str(HERE / "results" / "simulate-defaults"))
    parser.add_argument("--case", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.case:
        print(json.dumps(run_case(json.loads(args.case))))
        return 0
    rows = []
    for d in (int(v) for v in args.dims.split(",")):
        for steps in (int(v) for v in args.steps.split(",")):
            for impl in ("default", "bare", "peer"):
                spec = {"impl": impl, "n": args.n, "d": d, "steps": steps, "repeats": args.repeats}
                row = spawn(spec, args.timeout)
                print(json.dumps({k: v for k, v in row.items() if k != "times_s"}), flush=True)
                rows.append(row)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(rows, indent=1))
    (out / "results.md").write_text(summarise(rows))
    print(summarise(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
