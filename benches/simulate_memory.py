"""Peak memory of ``br.simulate(..., record_positions=False)`` against the state + edge data it
integrates (issue 13's memory target: the peak RSS increase of the call within 2x of it), and
the same for the vectorized numpy/scipy RK4 peer (benches/peers.py: L_B as a scipy CSR array,
four matvecs per step).

    python benches/simulate_memory.py                          # n = 1e5 and 1e6, d = 2 and 3
    python benches/simulate_memory.py --sizes 1e5 --dims 2     # quick

Each case runs in its own subprocess. The kNN formation (k = 4, seed 0) and p0 are built first;
then the process's peak RSS is reset (``echo 5 > /proc/self/clear_refs``, which sets VmHWM to
the current RSS, so the formation generator's own peak does not count), and the call runs:

- `bearingrs`: ``br.simulate(f, p0, t_end, record_positions=False)`` (default dt, records,
  ordering), the whole call including the operator build and the returned Trajectory;
- `scipy peer`: ``peers.bearing_laplacian(p*, edges)`` (COO -> CSR) and ``peers.rk4`` with the
  same number of steps, nothing recorded.

`increase` = VmHWM after the call - VmRSS before it; `total peak` = VmHWM. State + edge data is
what the operator must hold: x (8 n d bytes) and the edges in CSR with u32 heads and f64 target
bearings, 4 (n + 1) + m (4 + 8 d) bytes, m the directed edge count.

Build the extension in release mode first (``maturin develop --release`` or ``pip install .``).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
OUT = HERE / "results" / "simulate-memory"
T_END = 0.2
TARGET = 2.0


def _status_mib(key: str) -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(key + ":"):
                return int(line.split()[1]) / 1024
    raise RuntimeError(f"{key} not in /proc/self/status")


def _reset_peak() -> None:
    with open("/proc/self/clear_refs", "w") as fh:
        fh.write("5")


def _case(kind: str, n: int, d: int, steps: int, dt: float) -> dict:
    import bearingrs as br

    f = br.generate.knn(n, 4, d=d, seed=0)
    p0 = f.positions + 0.01 * np.random.default_rng(1).standard_normal(f.positions.shape)
    undirected = bool(getattr(f, "is_undirected", False))
    m = int(f.edges.shape[0]) * (2 if undirected else 1)
    state_edge = (8 * n * d + 4 * (n + 1) + m * (4 + 8 * d)) / 2**20
    if kind == "peer":
        import peers

        pos = np.ascontiguousarray(f.positions)
        edges = np.asarray(f.edges)
        x0 = np.ascontiguousarray(p0).ravel()
        del f, p0
    gc.collect()
    before = _status_mib("VmRSS")
    _reset_peak()
    t = time.perf_counter()
    if kind == "peer":
        lap = peers.bearing_laplacian(pos, peers.directed(edges, undirected))
        x = peers.rk4(lap, x0, dt, steps)
        out = {"steps": steps, "dt": dt, "finite": bool(np.isfinite(x).all())}
    else:
        tr = br.simulate(f, p0, t_end=T_END, record_positions=False)
        out = {"steps": int(tr.steps[-1]), "dt": float(tr.dt), "records": len(tr.t)}
    seconds = time.perf_counter() - t
    peak = _status_mib("VmHWM")
    out.update(
        kind=kind,
        n=n,
        d=d,
        m=m,
        seconds=round(seconds, 2),
        rss_before_mib=round(before, 1),
        total_peak_mib=round(peak, 1),
        increase_mib=round(peak - before, 1),
        state_edge_mib=round(state_edge, 1),
        ratio=round((peak - before) / state_edge, 2),
    )
    return out


def _run(kind: str, n: int, d: int, steps: int = 0, dt: float = 0.0) -> dict:
    cmd = [sys.executable, __file__, "--case", kind, str(n), str(d), str(steps), repr(dt)]
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if res.returncode != 0:
        raise RuntimeError(f"{kind} n={n} d={d} failed:\n{res.stderr}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="1e5,1e6")
    ap.add_argument("--dims", default="2,3")
    ap.add_argument("--no-peer", action="store_true")
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument(
        "--peer-from", help="take the peer rows from this earlier results.json (the peer does not use the extension)"
    )
    ap.add_argument(
        "--before", help="an earlier results.json: its bearingrs rows go beside the new ones in a before / after table"
    )
    ap.add_argument("--case", nargs=5, metavar=("KIND", "N", "D", "STEPS", "DT"))
    args = ap.parse_args()
    if args.case:
        kind, n, d, steps, dt = args.case
        print(json.dumps(_case(kind, int(n), int(d), int(steps), float(dt))))
        return
    load = [round(v, 2) for v in os.getloadavg()]
    rows = []
    for n in (int(float(s)) for s in args.sizes.split(",")):
        for d in (int(s) for s in args.dims.split(",")):
            row = _run("bearingrs", n, d)
            print(row, flush=True)
            rows.append(row)
            if args.peer_from:
                old = json.loads(Path(args.peer_from).read_text())["rows"]
                rows += [r for r in old if r["kind"] == "peer" and (r["n"], r["d"]) == (n, d)]
            elif not args.no_peer:
                peer = _run("peer", n, d, row["steps"], row["dt"])
                print(peer, flush=True)
                rows.append(peer)
    before = json.loads(Path(args.before).read_text()) if args.before else None
    _write(rows, Path(args.out), " ".join(["python", "benches/simulate_memory.py", *sys.argv[1:]]), load, before)


BREAKDOWN = """## Where the memory goes (n = 10^6, d = 2, m = 4 10^6, RCM ordering)

Sizes below in MB = 10^6 bytes (state + edge data = 100 MB = 95.4 MiB at d = 2, 140 MB = 133.5
MiB at d = 3). Held while the run steps (the floor of this design, session 11):

| what | bytes | MB, d = 2 | MB, d = 3 |
|---|---|---|---|
| operator target bearings (f64, internal CSR order) | 8 m d | 64 | 96 |
| operator heads (u32) + offsets (u32) | 4 m + 4 (n + 1) | 20 | 20 |
| agent order + inverse (u32) | 8 n | 8 | 8 |
| state x | 8 n d | 16 | 24 |
| RK4 work vectors (Horner form: 2) | 16 n d | 32 | 48 |
| total | | 140 (1.40x) | 196 (1.40x) |

The metrics of the last record use an RK4 work vector as scratch (no buffer of their own), and
the work vectors are freed when the run stops, before the final positions are copied out in
the user's order (8 n d): the end of the run no longer adds two n d vectors to the floor.
Build transients, all freed before the state is allocated: the RCM work arrays in u32
(adjacency 2 m, degrees, offsets, seeds, order: about 50 MB; was 105 MB in usize with a stable-sort
buffer), the operator offsets now built directly in u32 (the usize copy, 8 MB, is gone), and
p0 is no longer copied by the law build unless leaders replace rows (16 MB).

Measured in session 11 against this floor: 170.7 MiB at d = 2 (floor 133.5 MiB, +37 MiB) and
254.3 MiB at d = 3 (floor 186.9 MiB, +67 MiB). The remainder is not attributed (not
instrumented for lack of time); candidates, unmeasured: glibc heap fragmentation (after numpy
frees its 16 MB p0 temporaries the dynamic mmap threshold rises, so the 4-24 MB build and state
buffers come from the brk heap, whose freed holes stay resident) and rayon's per-thread arenas.
The seconds column was measured at load average 5-8 (other builds running): it is no RK4 step
benchmark (the step kernels are unchanged by session 11).

Session 11 changes (commit on branch h17), each bitwise neutral: the RCM order is the same in
u32 and usize (Rust test `rcm_u32_and_usize_give_the_order_of_the_usize_reference` against the
former implementation), the operator is unchanged (its arrays and kernels are untouched), the
run's steps do not read the borrowed work vector
(`metrics_between_steps_borrow_the_rk4_work_vector_without_changing_the_run`). u32 is used only
when it holds every index (n and 2 m for RCM: `rcm_fits_u32`; n, m < 2^32 for the operator),
usize otherwise; a u32 conversion out of range panics, never wraps.

Session 10 (before): the operator build no longer fills the formation's lazily computed
(m, d) bearing cache (8 m d, held twice), `Trajectory.edges` / `target_positions` are the
Formation's own read-only arrays, and `Simulator.state()` copies once (350 -> 212 MiB at d = 2).

Not cut: the numpy/scipy peer needs COO triplets (int64 rows and columns and f64 values of the
2 m d^2 block entries) before CSR, hence its 18-30x.
"""


def _before_after(rows: list, before: dict) -> list:
    """Markdown lines: the bearingrs rows of `before` (an earlier results.json) beside `rows`."""
    old = {(r["n"], r["d"]): r for r in before["rows"] if r["kind"] == "bearingrs"}
    lines = [
        "## Before / after",
        "",
        f"Before: `{before['command']}`"
        + (f" (load average {before['load_average']})" if "load_average" in before else ""),
        "",
        "| n | d | increase MiB before | after | ratio before | after | seconds before | after |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        b = old.get((r["n"], r["d"]))
        if r["kind"] != "bearingrs" or b is None:
            continue
        lines.append(
            f"| {r['n']} | {r['d']} | {b['increase_mib']} | {r['increase_mib']} | {b['ratio']}x | {r['ratio']}x | "
            f"{b['seconds']} | {r['seconds']} |"
        )
    return [*lines, ""]


def _write(rows: list, out: Path, command: str, load: list | None = None, before: dict | None = None) -> None:
    out.mkdir(parents=True, exist_ok=True)
    ours = [r for r in rows if r["kind"] == "bearingrs"]
    worst = max(ours, key=lambda r: r["ratio"])
    met = all(r["ratio"] <= TARGET for r in ours)
    big = [r for r in ours if r["n"] >= 10**6]
    met_1e6 = bool(big) and all(r["ratio"] <= TARGET for r in big)
    verdict = (
        f"{'MET' if met_1e6 else 'NOT MET'} at 10^6 agents "
        f"(target: peak RSS increase <= {TARGET:g}x state + edge data; "
        f"worst bearingrs case n = {worst['n']}, d = {worst['d']}: {worst['ratio']}x"
        f"{'' if met else ', some case over the target'})"
    )
    (out / "results.json").write_text(
        json.dumps(
            {
                "command": command,
                "load_average": load,
                "t_end": T_END,
                "target_ratio": TARGET,
                "verdict": verdict,
                "rows": rows,
            },
            indent=1,
        )
        + "\n"
    )
    lines = [
        "# Simulation memory: peak RSS of `br.simulate(record_positions=False)` vs state + edge data",
        "",
        "Issue 13 target: a 10^6-agent simulation recording only metrics within 2x of state + edge data.",
        "Generated by `benches/simulate_memory.py` (its docstring defines every column). kNN formations",
        f"(k = 4, seed 0), p0 = p* + 0.01 N(0, 1), t_end = {T_END}, default dt; each case in its own",
        "subprocess, the formation built before the peak is reset (`/proc/self/clear_refs`).",
        "",
        "```",
        command,
        "```",
        "",
        f"Load average (1, 5, 15 min) when the run started: {load} (2 cores, shared)." if load else "",
        "",
        "| case | n | d | m (directed) | steps | state + edge MiB | RSS before MiB | increase MiB | total peak MiB | increase / (state + edge) | seconds |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['kind']} | {r['n']} | {r['d']} | {r['m']} | {r['steps']} | {r['state_edge_mib']} | "
            f"{r['rss_before_mib']} | {r['increase_mib']} | {r['total_peak_mib']} | {r['ratio']}x | {r['seconds']} |"
        )
    lines += ["", f"**Verdict: {verdict}.**", ""]
    if before is not None:
        lines += _before_after(rows, before)
    lines.append(BREAKDOWN)
    (out / "README.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
