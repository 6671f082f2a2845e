"""Backward error / shift of each sparse decision's counts on benches/workloads.py formations.

    python benches/count_ratios.py [--sizes 2000,20000] [--dims 2,3] [--families knn4,knn3,lattice]

For every formation, both decisions (M = Gram of R_B, J(L_B)) at the default rtol: the ratios of
the counts in the order made, the constant C = r eps^-1 (s / sigma_max)^2 of the first count r at
shift s (the model r = C eps (sigma_max / s)^2 behind the predicted resolution,
`PREDICTED_RATIO_CONSTANT` in rust/src/sparse_analysis.rs), the resolution found relative to
sigma_max, and whether the decision is ambiguous. The table, with large factorizations counted
first at the prediction: benches/results/sparse-3d/count-ratios.md.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bearingrs as br  # noqa: E402
from bearingrs.sparse import analyze_sparse  # noqa: E402
from workloads import workload  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="2000,20000")
    ap.add_argument("--dims", default="2,3")
    ap.add_argument("--families", default="knn4,knn3,lattice")
    args = ap.parse_args()
    warnings.simplefilter("ignore")  # ambiguous decisions are reported in the table
    eps = np.finfo(float).eps
    print("| family | n | d | matrix | ratios per count | C of the first | resolution / sigma_max | ambiguous |")
    print("|---|---|---|---|---|---|---|---|")
    for family in args.families.split(","):
        for d in (int(x) for x in args.dims.split(",")):
            for n in (int(x) for x in args.sizes.split(",")):
                p, e, undirected = workload(family, n, d)
                f = br.Formation.undirected(p, e) if undirected else br.Formation(p, e)
                a = analyze_sparse(f, eigenvalue=False)
                for name, dec in (("M", a.rigidity), ("J(L_B)", a.laplacian)):
                    if dec is None:
                        continue
                    r = dec.backward_error_ratios
                    # The first count's shift relative to sigma_max: the predicted resolution
                    # (the note says so) or the window's lower end.
                    if "predicted resolution" in (dec.note or ""):
                        s_rel = np.sqrt(4 * eps / 0.03)
                    else:
                        s_rel = dec.tolerance / dec.window / dec.sigma_max
                    c = r[0] * s_rel**2 / eps if len(r) else float("nan")
                    res = f"{dec.resolution / dec.sigma_max:.2e}" if dec.resolution else "-"
                    ratios = ", ".join(f"{x:.2g}" for x in r)
                    print(
                        f"| {family} | {n} | {d} | {name} | {ratios} | {c:.2f} | {res} | {dec.ambiguous} |", flush=True
                    )


if __name__ == "__main__":
    main()
