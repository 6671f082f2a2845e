"""Scaling benchmarks: bearingrs against the strongest numpy/scipy peers, side by side in one run.

    python benches/run.py            # full suite (n = 1e3 .. 1e6, d = 2, 3); tens of minutes
    python benches/run.py --quick    # smoke run (small n, one repetition); CI may run it

Build the extension in release mode first (`pip install .` or `maturin develop --release`): the
dev profile leaves the crate unoptimised and the numbers would mean nothing.

Every case runs in its own subprocess so that its peak memory (ru_maxrss) is its own, and with
RAYON_NUM_THREADS set, to report the 1 -> 2 thread speed-up. Cases that would exceed the memory
budget or the time cap are skipped with the reason printed. Results go to benches/results/
(results.json, results.md, one log-log PNG per operation with fitted slopes).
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

import cases  # noqa: E402


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_case(spec: dict) -> dict:
    """Run one case in this process and return its measurements."""
    case = cases.CASES[spec["op"]]
    baseline = _peak_rss_mb()
    setup = case.setup(spec["impl"], spec["n"], spec["d"], spec["kind"])
    after_setup = _peak_rss_mb()
    times = []
    budget = spec["min_time"]
    start = time.perf_counter()
    extra = {}
    while True:
        t, extra = case.run(spec["impl"], setup)
        times.append(t)
        if len(times) >= spec["max_reps"] or (time.perf_counter() - start > budget and len(times) >= spec["min_reps"]):
            break
    return {
        **spec,
        "median_s": statistics.median(times),
        "times_s": times,
        "peak_rss_mb": _peak_rss_mb(),
        "rss_after_setup_mb": after_setup,
        "rss_baseline_mb": baseline,
        **extra,
    }


def spawn(spec: dict, threads: int, timeout: float) -> dict:
    env = dict(os.environ, RAYON_NUM_THREADS=str(threads), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    cmd = [sys.executable, str(HERE / "run.py"), "--case", json.dumps(spec)]
    try:
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {**spec, "threads": threads, "skipped": f"exceeded the {timeout:.0f} s time cap"}
    if out.returncode != 0:
        tail = out.stderr.strip().splitlines()[-1:] or ["(no output)"]
        return {**spec, "threads": threads, "skipped": f"failed: {tail[0]}"}
    return {**json.loads(out.stdout.strip().splitlines()[-1]), "threads": threads}


def bandwidth(threads: int, quick: bool) -> float:
    """STREAM triad bandwidth (bytes/s) with `threads` threads (benches/stream.py, numpy)."""
    length, reps = (10_000_000, 3) if quick else (80_000_000, 7)
    cmd = [
        sys.executable,
        str(HERE / "stream.py"),
        "--length",
        str(length),
        "--repetitions",
        str(reps),
        "--threads",
        str(threads),
    ]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return float(out.stdout.strip())


def fitted_slope(ns, ts) -> float | None:
    pts = [(np.log(n), np.log(t)) for n, t in zip(ns, ts) if n >= 1e4 and t > 0]
    if len(pts) < 2:
        return None
    x, y = np.array(pts).T
    return float(np.polyfit(x, y, 1)[0])


def summarise(results: list[dict], bw: dict, out_dir: Path) -> str:
    ok = [r for r in results if "skipped" not in r]
    lines = [
        "# bearingrs benchmarks",
        "",
        f"Machine: {os.cpu_count()} cores. STREAM triad bandwidth: {bw[1] / 1e9:.2f} GB/s (1 thread), "
        f"{bw[2] / 1e9:.2f} GB/s (2 threads).",
        "",
        "| operation | workload | d | n | bearingrs (2 thr) | peer | peer / bearingrs | 1->2 thread speed-up | peak RSS MB | notes |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    keyed = {(r["op"], r["impl"], r["kind"], r["d"], r["n"], r["threads"]): r for r in ok}
    slopes = {}
    for op, case in cases.CASES.items():
        for kind in sorted({r["kind"] for r in ok if r["op"] == op}):
            for d in sorted({r["d"] for r in ok if r["op"] == op}):
                ns = sorted({r["n"] for r in ok if r["op"] == op and r["d"] == d and r["kind"] == kind})
                for n in ns:
                    ours = keyed.get((op, "bearingrs", kind, d, n, 2))
                    ours1 = keyed.get((op, "bearingrs", kind, d, n, 1))
                    for peer in case.peers:
                        theirs = keyed.get((op, peer, kind, d, n, 2))
                        t_ours = ours["median_s"] if ours else None
                        t_peer = theirs["median_s"] if theirs else None
                        ratio = f"{t_peer / t_ours:.1f}x" if t_ours and t_peer else "-"
                        speedup = f"{ours1['median_s'] / t_ours:.2f}" if ours1 and t_ours else "-"
                        notes = ours.get("note", "") if ours else ""
                        lines.append(
                            f"| {op} | {kind} | {d} | {n:.0e} | {t_ours and f'{t_ours:.4g} s' or '-'} | "
                            f"{peer}: {t_peer and f'{t_peer:.4g} s' or '-'} | {ratio} | {speedup} | "
                            f"{ours['peak_rss_mb']:.0f} | {notes} |"
                            if ours
                            else f"| {op} | {kind} | {d} | {n:.0e} | - | {peer}: {t_peer and f'{t_peer:.4g} s' or '-'} | - | - | - | |"
                        )
                for impl in ("bearingrs", *case.peers):
                    rows = [keyed.get((op, impl, kind, d, n, 2)) for n in ns]
                    pairs = [(r["n"], r["median_s"]) for r in rows if r]
                    if pairs:
                        slopes[(op, impl, kind, d)] = fitted_slope(*zip(*pairs))
    lines += ["", "Fitted log-log slopes of time vs n (n >= 1e4):", ""]
    for (op, impl, kind, d), s in slopes.items():
        lines.append(f"- {op} / {impl} / {kind} / d={d}: {'n/a' if s is None else f'{s:.2f}'}")
    extra = [r for r in ok if r.get("bandwidth_ratio") is not None and r["threads"] == 2]
    if extra:
        lines += ["", "RK4 step memory traffic vs the STREAM bound (2 threads):", ""]
        for r in extra:
            lines.append(
                f"- d={r['d']} n={r['n']:.0e}: {r['bytes_per_step'] / 1e6:.1f} MB/step, "
                f"{r['bytes_per_step'] / r['median_s'] / 1e9:.2f} GB/s achieved, "
                f"time / bandwidth-bound time = {r['median_s'] / (r['bytes_per_step'] / bw[2]):.2f}"
            )
    skipped = [r for r in results if "skipped" in r]
    if skipped:
        lines += ["", "Skipped:", ""]
        lines += [
            f"- {r['op']} {r['impl']} {r['kind']} d={r['d']} n={r['n']:.0e} ({r['threads']} thr): {r['skipped']}"
            for r in skipped
        ]
    plot(ok, slopes, out_dir)
    return "\n".join(lines) + "\n"


def plot(ok: list[dict], slopes: dict, out_dir: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for op in cases.CASES:
        rows = [r for r in ok if r["op"] == op and r["threads"] == 2]
        if not rows:
            continue
        fig, ax = plt.subplots(figsize=(6, 4.5))
        for key in sorted({(r["impl"], r["kind"], r["d"]) for r in rows}):
            pts = sorted((r["n"], r["median_s"]) for r in rows if (r["impl"], r["kind"], r["d"]) == key)
            s = slopes.get((op, *key))
            label = f"{key[0]} {key[1]} d={key[2]}" + (f" (slope {s:.2f})" if s is not None else "")
            ax.loglog(*zip(*pts), "o-" if key[0] == "bearingrs" else "s--", label=label)
        ax.set_xlabel("agents n")
        ax.set_ylabel("median time [s]")
        ax.set_title(op)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out_dir / f"{op}.png", dpi=120)
        plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="smoke run: small n, one repetition")
    parser.add_argument("--sizes", default=None, help="comma-separated n (default 1e3,1e4,1e5,1e6)")
    parser.add_argument("--dims", default="2,3")
    parser.add_argument("--ops", default=",".join(cases.CASES), help=f"subset of {','.join(cases.CASES)}")
    parser.add_argument(
        "--kinds",
        default=None,
        help="workloads (default: each operation's own, knn4); 'all' = knn3,knn4,knn4-undirected,lattice",
    )
    parser.add_argument("--time-cap", type=float, default=600.0, help="seconds per case before it is skipped")
    parser.add_argument("--memory-budget-gb", type=float, default=18.0)
    parser.add_argument("--out", default=str(HERE / "results"))
    parser.add_argument("--case", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.case:
        print(json.dumps(run_case(json.loads(args.case))))
        return 0
    sizes = [int(float(s)) for s in (args.sizes or ("1e3,1e4" if args.quick else "1e3,1e4,1e5,1e6")).split(",")]
    dims = [int(d) for d in args.dims.split(",")]
    kinds = None
    if args.kinds:
        kinds = ("knn3", "knn4", "knn4-undirected", "lattice") if args.kinds == "all" else tuple(args.kinds.split(","))
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    bw = {t: bandwidth(t, args.quick) for t in (1, 2)}
    print(f"STREAM triad: {bw[1] / 1e9:.2f} GB/s (1 thread), {bw[2] / 1e9:.2f} GB/s (2 threads)", flush=True)
    results = []
    for op in args.ops.split(","):
        case = cases.CASES[op]
        for d in dims:
            for n in sizes:
                for kind in kinds or case.kinds:
                    for impl in ("bearingrs", *case.peers):
                        spec = {
                            "op": op,
                            "impl": impl,
                            "n": n,
                            "d": d,
                            "kind": kind,
                            "min_reps": 1 if args.quick else 3,
                            "max_reps": 1 if args.quick else 7,
                            "min_time": 0.0 if args.quick else 1.0,
                        }
                        reason = case.skip(impl, n, d, kind, args.memory_budget_gb)
                        thread_counts = (2, 1) if impl == "bearingrs" else (2,)
                        for threads in thread_counts:
                            if reason:
                                r = {**spec, "threads": threads, "skipped": reason}
                            else:
                                r = spawn(spec, threads, args.time_cap)
                            results.append(r)
                            status = r.get("skipped") or f"{r['median_s']:.4g} s, peak {r['peak_rss_mb']:.0f} MB"
                            print(f"{op:<22} {impl:<16} {kind:<16} d={d} n={n:<8} thr={threads}: {status}", flush=True)
    (out_dir / "results.json").write_text(json.dumps({"bandwidth_bytes_per_s": bw, "results": results}, indent=1))
    report = summarise(results, bw, out_dir)
    (out_dir / "results.md").write_text(report)
    print(report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
