"""Exact stability certificates (`Formation.stability(exact=True)`) at dn = 20, 24, 48, integer and
float positions (issue 13: dn = 48 at integer positions under 2 s, 12 agents at float positions
under 5 s; issue 14: no hours-long run on floats).

    python benches/exact_certificates.py                           # all cases, 300 s timeout each
    python benches/exact_certificates.py --cases int-48,float-24   # a subset
    python benches/exact_certificates.py --timeout 120 --out /tmp/exact

Workload (seeded, deterministic): n agents in R^2, each with two out-edges to distinct random
other agents (a directed graph with cycles, so the full Routh / Cauchy-index route runs, not the
symmetric shortcut); positions either distinct integers in [-10, 10]^2 ("int") or uniform floats
in [-1, 1)^2 taken at their exact binary value ("float": 53-bit mantissas, as a user's
simulation output would be). Each case runs in its own subprocess (RAYON_NUM_THREADS=2) with a
timeout; the time is the whole `f.stability(exact=True)` call (float analysis + certificate).
Build the extension in release mode first (``maturin develop --release`` or ``pip install .``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
CASES = ["int-20", "int-24", "int-48", "float-20", "float-24", "float-48"]


def workload(kind: str, dn: int, seed: int = 7):
    n = dn // 2
    rng = np.random.default_rng(seed + dn)
    if kind == "int":
        cells = rng.choice(21 * 21, size=n, replace=False)
        p = np.stack([cells // 21 - 10, cells % 21 - 10], axis=1).astype(float)
    else:
        p = rng.uniform(-1.0, 1.0, size=(n, 2))
    edges = []
    for i in range(n):
        for j in rng.choice([k for k in range(n) if k != i], size=2, replace=False):
            edges.append((i, int(j)))
    return p, edges


def run_case(name: str) -> dict:
    import bearingrs as br

    kind, dn = name.split("-")
    p, edges = workload(kind, int(dn))
    f = br.Formation(p, edges)
    t = time.perf_counter()
    try:
        r = f.stability(exact=True)
        out = {"verdict": r.verdict, "certified": r.certified}
        c = r.certificate
        out["coef_bits"] = max(max(x.numerator.bit_length(), x.denominator.bit_length()) for x in c.charpoly)
        out["roots"] = [c.roots_left, c.roots_zero, c.roots_imaginary, c.roots_right]
    except br.BearingrsError as e:
        out = {"error": f"{type(e).__name__}: {e}"}
    out["seconds"] = time.perf_counter() - t
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--timeout", type=float, default=300.0)
    ap.add_argument("--out", type=Path, default=None, help="write results.json here (a folder)")
    ap.add_argument("--label", default="", help="a tag stored with the results (e.g. before / after)")
    ap.add_argument("--case", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.case:
        print(json.dumps(run_case(args.case)))
        return
    env = dict(os.environ, RAYON_NUM_THREADS="2")
    results = {}
    for name in args.cases.split(","):
        t = time.perf_counter()
        try:
            proc = subprocess.run(
                [sys.executable, __file__, "--case", name],
                capture_output=True,
                text=True,
                timeout=args.timeout,
                env=env,
            )
            if proc.returncode != 0:
                res = {"error": proc.stderr.strip().splitlines()[-1:], "seconds": time.perf_counter() - t}
            else:
                res = json.loads(proc.stdout.strip().splitlines()[-1])
        except subprocess.TimeoutExpired:
            res = {"error": f"timeout after {args.timeout:.0f} s", "seconds": None}
        results[name] = res
        print(f"{name:10s} {json.dumps(res)}", flush=True)
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        meta = {"label": args.label, "python": platform.python_version(), "machine": platform.machine()}
        path = args.out / f"results{'-' + args.label if args.label else ''}.json"
        path.write_text(json.dumps({"meta": meta, "results": results}, indent=1))


if __name__ == "__main__":
    main()
