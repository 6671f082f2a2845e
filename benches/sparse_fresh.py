"""One fresh call of both sparse verdicts (no rigidity eigenvalue) on a benches/workloads.py workload.

    python benches/sparse_fresh.py N D [--family knn4] [--repeat K]

Prints the wall time of `analyze_sparse(f, eigenvalue=False)` on a freshly built Formation, the
process's peak RSS, both decisions (`describe()`, with the backward error / shift of every count)
and the orderings chosen; `--repeat K` makes K fresh calls in one process and adds each
decision's sigma_max, so that run-to-run differences of the evidence show. For before / after comparisons of two builds, run it with
`PYTHONPATH=<unpacked wheel>` per build, alternating (benches/results/sparse-2d/session14.md).
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bearingrs as br  # noqa: E402
from bearingrs.sparse import analyze_sparse  # noqa: E402
from workloads import workload  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("n", type=int)
    ap.add_argument("d", type=int)
    ap.add_argument("--family", default="knn4", choices=["knn3", "knn4", "knn4-undirected", "lattice"])
    ap.add_argument("--repeat", type=int, default=1, help="fresh calls in this process (default 1)")
    args = ap.parse_args()
    p, e, undirected = workload(args.family, args.n, args.d)
    warnings.simplefilter("ignore")  # the decisions are printed below, ambiguous or not
    for run in range(args.repeat):
        f = br.Formation.undirected(p, e) if undirected else br.Formation(p, e)
        start = time.perf_counter()
        a = analyze_sparse(f, eigenvalue=False)
        seconds = time.perf_counter() - start
        peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        label = f" (run {run + 1} of {args.repeat})" if args.repeat > 1 else ""
        print(f"{args.family} n={args.n} d={args.d}{label}: both verdicts {seconds:.1f} s, peak RSS {peak_mb:.0f} MB")
        for name, dec in (("R_B", a.rigidity), ("L_B", a.laplacian)):
            if dec is None:
                continue
            print(f"{name}: {dec.describe()}")
            print(f"  sigma_max {dec.sigma_max!r}, rank {dec.rank}")
            print(f"  backward error / shift per count: {[f'{r:.2g}' for r in dec.backward_error_ratios]}")
        print("orderings:", "; ".join(str(o) for o in a.orderings))


if __name__ == "__main__":
    main()
