"""Timing: `Formation.analyze()` with default arguments (method="auto") against both forced
paths, on kNN formations.

    python benches/analyze_defaults.py [--d 2] [--k 5] [--repeats 3] [--dense-max-n 1500]
        [--out benches/results/analyze-auto] [n ...]      (default n: 200 500 1000 2000 5000)

For each n: wall time of analyze() (auto), analyze(method="dense") (skipped above --dense-max-n or
the dense limit) and analyze(method="sparse"), the path auto chose, the ratio auto / faster of
the two forced paths (target <= 2), and whether the verdicts agree. Run serially on a quiet
machine (build with `pip install .`, release profile). Results are written after every case.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bearingrs as br
from workloads import knn_digraph, random_points


def best_of(fn, repeats):
    times, result = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t)
    return min(times), result


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sizes", nargs="*", type=int, default=[200, 500, 1000, 2000, 5000])
    ap.add_argument("--d", type=int, default=2)
    ap.add_argument("--k", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--dense-max-n", type=int, default=1500)
    ap.add_argument("--out", default="benches/results/analyze-auto")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    meta = {
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "d": args.d,
        "k": args.k,
        "repeats": args.repeats,
    }
    warnings.simplefilter("ignore", br.AmbiguousRankWarning)
    for n in args.sizes:
        p = random_points(n, args.d, seed=n)
        f = br.Formation(p, knn_digraph(p, args.k))
        row = {"n": n, "d": args.d, "m": f.m}
        t_auto, a = best_of(lambda: f.analyze(), args.repeats)  # noqa: B023
        row.update(
            auto_s=t_auto,
            auto_method=a.method,
            auto_verdicts=[a.infinitesimally_rigid, a.persistent],
            auto_ambiguous=a.ambiguous,
        )
        t_sparse, s = best_of(lambda: f.analyze(method="sparse"), args.repeats)  # noqa: B023
        row.update(
            sparse_s=t_sparse, sparse_verdicts=[s.infinitesimally_rigid, s.persistent], sparse_ambiguous=s.ambiguous
        )
        dense_fits = br.sparse.dense_path_fits(f)
        if n <= args.dense_max_n and dense_fits:
            t_dense, dn = best_of(lambda: f.analyze(method="dense"), 1 if n > 600 else args.repeats)  # noqa: B023
            row.update(
                dense_s=t_dense, dense_verdicts=[dn.infinitesimally_rigid, dn.persistent], dense_ambiguous=dn.ambiguous
            )
        else:
            row.update(
                dense_s=None,
                dense_skipped="does not fit DENSE_ENTRY_LIMIT" if not dense_fits else "above --dense-max-n",
            )
        fastest = min(t for t in (row["sparse_s"], row["dense_s"]) if t is not None)
        row["auto_over_fastest"] = t_auto / fastest
        rows.append(row)
        print(json.dumps(row), flush=True)
        (out / "results.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
