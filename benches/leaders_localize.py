"""`LeaderFollower.target()` and `br.localize()` against scipy's sparse direct solvers on the same
follower block L_ff (issue 10: >= 3x the scipy solve at 1e6, log-log slope in n reported).

    python benches/leaders_localize.py                          # n = 1e4, 1e5, 1e6 (d = 2), 1e5 (d = 3)
    python benches/leaders_localize.py --sizes 10000 100000     # smaller
    python benches/leaders_localize.py --out /tmp/leaders        # elsewhere (default benches/results/leaders)

Workload: the undirected 8-nearest-neighbour graph on n random points (`workloads.workload(
"knn8-undirected", n, d)`, unit density), 10 leaders / anchors (agents 0..9, random positions in
the point cloud). Each case runs in its own subprocess (RAYON_NUM_THREADS=2, BLAS single-threaded)
so its peak RSS is its own. Timed, per case:

- `target`: `f.with_leaders(leaders)` (assembly of L_ff and L_fl), `lf.localizable` (the rank
  decision with its evidence: two or three sparse LBL^T inertia counts), the first
  `lf.target(p_l)` (sparse Cholesky of L_ff + solve + residual check; the decision is cached) and
  a second `lf.target(p_l)` (cached factor: solve only). The target is checked against the true
  positions;
- `localize`: the whole `br.localize(edges, bearings, anchors, anchor_positions)` call (validation,
  assembly, decision, factorization, solve, residual), bearings exact, recovery checked;
- `scipy`: on the same L_ff (csc) and right-hand side -L_fl p_l, `scipy.sparse.linalg.splu(L_ff,
  permc_spec=...)` + `solve` with the orderings COLAMD and, up to --mmd-max-n, MMD_AT_PLUS_A
  (minimum degree on A^T + A: less fill on a symmetric matrix, but the ordering itself is slow),
  the faster one counting as "scipy splu", and `spsolve(L_ff, b, permc_spec=<that ordering>)`
  (SuperLU: an LU, scipy has no sparse Cholesky); matrices built outside the timing.
  With `--peers metis`, also SuperLU with a METIS nested-dissection order of the follower graph
  (pymetis; NATURAL column order, symmetric mode, diagonal pivots: the "good ordering" of the
  issue, at every size); with `--peers cholmod`, CHOLMOD's supernodal Cholesky (scikit-sparse,
  needs SuiteSparse; give it an optimized BLAS such as OpenBLAS, the reference BLAS makes it
  ~2x slower) in its own subprocess.

Ratios are of the same run: scipy splu (factor + solve) / bearingrs (first target minus the
decision, i.e. factor + solve), and / (decision + factor + solve). Build the extension in release
mode first (``maturin develop --release`` or ``pip install .``).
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
sys.path.insert(0, str(HERE))

LEADERS = 10


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_case(spec: dict) -> dict:
    import bearingrs as br
    import workloads

    n, d = spec["n"], spec["d"]
    p, pairs, _ = workloads.workload("knn8-undirected", n, d)
    leaders = np.arange(LEADERS)
    out: dict = {**spec, "m_pairs": len(pairs)}
    if spec["impl"] == "cholmod":
        return {**out, **run_cholmod(spec, p, pairs)}
    if spec["impl"] == "target":
        f = br.Formation.undirected(p, pairs)
        t0 = time.perf_counter()
        lf = f.with_leaders(leaders)
        t1 = time.perf_counter()
        localizable = lf.localizable
        t2 = time.perf_counter()
        x = lf.target(p[leaders])
        t3 = time.perf_counter()
        x2 = lf.target(p[leaders] * 2.0)
        t4 = time.perf_counter()
        assert localizable
        out["error"] = float(np.abs(x - p).max())
        out["error_scaled"] = float(np.abs(x2 - 2.0 * p).max())
        out.update(
            assembly_s=t1 - t0,
            decision_s=t2 - t1,
            first_target_s=t3 - t2,
            cached_target_s=t4 - t3,
            decision=lf.decision.describe(),
            dim=lf.follower_laplacian().shape[0],
        )
    elif spec["impl"] == "localize":
        g = p[pairs[:, 1]] - p[pairs[:, 0]]
        g /= np.linalg.norm(g, axis=1, keepdims=True)
        t0 = time.perf_counter()
        loc = br.localize(pairs, g, leaders, p[leaders])
        t1 = time.perf_counter()
        assert loc.localizable
        out.update(localize_s=t1 - t0, error=float(np.abs(loc.positions - p).max()), residual=loc.residual)
    else:  # scipy on the same L_ff
        import scipy.sparse.linalg as spla

        a, b, truth = _follower_system(p, pairs)
        best = None
        for permc in spec.get("orderings", ["COLAMD"]):
            t0 = time.perf_counter()
            if permc == "METIS_ND":
                x, lu = _splu_metis_nd(a, b, d)
            else:
                lu = spla.splu(a, permc_spec=permc)
                x = lu.solve(b)
            t1 = time.perf_counter()
            out[f"splu_{permc}_s"] = t1 - t0
            out[f"splu_{permc}_fill"] = int(lu.L.nnz + lu.U.nnz)
            del lu
            if best is None or t1 - t0 < out["splu_s"]:
                best, xf = permc, x
                out.update(splu_s=t1 - t0, splu_ordering=permc, splu_fill=out[f"splu_{permc}_fill"])
        if spec.get("spsolve", True) and best != "METIS_ND":
            t2 = time.perf_counter()
            xs = spla.spsolve(a, b, permc_spec=best)
            out["spsolve_s"] = time.perf_counter() - t2
            out["spsolve_error"] = float(np.abs(xs - xf).max())
        out["error"] = float(np.abs(xf.reshape(-1, d) - truth).max())
    out["peak_rss_mb"] = _peak_rss_mb()
    return out


def _follower_system(p, pairs):
    """L_ff (csc), -L_fl p_l and the true follower positions of the workload, built outside any
    timing."""
    import bearingrs as br

    n = len(p)
    leaders = np.arange(LEADERS)
    lf = br.Formation.undirected(p, pairs).with_leaders(leaders)
    a = lf.follower_laplacian().tocsc()
    b = -(lf.coupling() @ p[leaders].ravel())
    return a, b, p[np.setdiff1d(np.arange(n), leaders)]


def _splu_metis_nd(a, b, d: int):
    """SuperLU with METIS nested dissection (pymetis) of the follower graph as a fixed symmetric
    order: the matrix is permuted by the agent order expanded to its d x d blocks and factored
    with NATURAL column order, symmetric mode and diagonal pivots (L_ff is symmetric positive
    definite here, so no pivoting is needed). Ordering, permutation and solve are timed."""
    import pymetis
    import scipy.sparse as sps
    import scipy.sparse.linalg as spla

    agents = sps.csr_matrix(a[::d, ::d])
    agents.setdiag(0)
    agents.eliminate_zeros()
    agents.sort_indices()
    perm, _ = pymetis.nested_dissection(xadj=agents.indptr, adjncy=agents.indices)
    perm = np.asarray(perm, dtype=np.int64)
    idx = (perm[:, None] * d + np.arange(d)).ravel()
    ap = a[idx][:, idx].tocsc()
    lu = spla.splu(ap, permc_spec="NATURAL", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    x = np.empty_like(b)
    x[idx] = lu.solve(b[idx])
    return x, lu


def run_cholmod(spec: dict, p, pairs) -> dict:
    """CHOLMOD (scikit-sparse: supernodal Cholesky, its default ordering choice, which tries AMD and
    METIS) on the same L_ff: factor + solve timed, like `target()` without the decision."""
    import scipy.sparse as sps
    from sksparse.cholmod import cholesky

    a, b, truth = _follower_system(p, pairs)
    # scikit-sparse wants canonical csc with 32-bit indices (converted outside the timing)
    a = sps.csc_matrix((a.data, a.indices.astype(np.int32), a.indptr.astype(np.int32)), shape=a.shape)
    a.sort_indices()
    t0 = time.perf_counter()
    factor = cholesky(a)
    x = factor(b)
    t1 = time.perf_counter()
    fill = int(factor.L().nnz)
    return {
        **spec,
        "cholmod_s": t1 - t0,
        "cholmod_fill": fill,
        "error": float(np.abs(x.reshape(-1, spec["d"]) - truth).max()),
        "peak_rss_mb": _peak_rss_mb(),
    }


def _subprocess(spec: dict, timeout: float) -> dict:
    env = {**os.environ, "RAYON_NUM_THREADS": "2", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    try:
        r = subprocess.run(
            [sys.executable, __file__, "--case", json.dumps(spec)],
            capture_output=True,
            text=True,
            env=env,
            timeout=timeout,
        )
    except subprocess.TimeoutExpired:
        return {**spec, "skipped": f"timeout after {timeout:.0f} s"}
    if r.returncode != 0:
        return {**spec, "skipped": f"failed: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode}"}
    return json.loads(r.stdout.strip().splitlines()[-1])


def _slope(ns, ts):
    pts = [(np.log(n), np.log(t)) for n, t in zip(ns, ts) if t is not None]
    if len(pts) < 2:
        return None
    x, y = np.array(pts).T
    return float(np.polyfit(x, y, 1)[0])


def _ordering(case: dict) -> str:
    others = [k[5:-2] for k in case if k.startswith("splu_") and k.endswith("_s") and k != "splu_s"]
    if "splu_ordering" not in case:
        return ""
    times = ", ".join(f"{o} {case[f'splu_{o}_s']:.2f}" for o in others)
    return f" ({times})"


def _table(rows: list[dict]) -> str:
    lines = [
        "| n | d | assembly s | decision s | target (factor+solve) s | cached target s | localize() s "
        "| scipy splu s | scipy spsolve s | splu / target | splu / (decision+target) | peak RSS MB (br / scipy) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        t, lo, s = r["target"], r["localize"], r["scipy"]

        def g(case, key, fmt="{:.3f}"):
            v = case.get(key)
            return fmt.format(v) if v is not None else case.get("skipped", "-")

        ratio = ratio2 = "-"
        if "splu_s" in s and "first_target_s" in t:
            ratio = f"{s['splu_s'] / t['first_target_s']:.1f}x"
            ratio2 = f"{s['splu_s'] / (t['first_target_s'] + t['decision_s']):.1f}x"
        lines.append(
            f"| {r['n']:.0e} | {r['d']} | {g(t, 'assembly_s')} | {g(t, 'decision_s')} | {g(t, 'first_target_s')} | "
            f"{g(t, 'cached_target_s')} | {g(lo, 'localize_s')} | {g(s, 'splu_s')}{_ordering(s)} | {g(s, 'spsolve_s')} | "
            f"{ratio} | {ratio2} | {g(t, 'peak_rss_mb', '{:.0f}')} / {g(s, 'peak_rss_mb', '{:.0f}')} |"
        )
    return "\n".join(lines)


def _peer_table(rows: list[dict]) -> str:
    """Factor + solve of every peer against bearingrs' target (factor + solve) and decision + target."""
    lines = [
        "| n | d | bearingrs target s | bearingrs decision + target s | peer | peer s | fill | peer / target "
        "| peer / (decision+target) | peak RSS MB |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        t = r["target"]
        peers = []
        s = r.get("scipy", {})
        for key in (k for k in s if k.startswith("splu_") and k.endswith("_s") and k != "splu_s"):
            peers.append((f"SuperLU {key[5:-2]}", s[key], s.get(key[:-2] + "_fill"), s.get("peak_rss_mb")))
        c = r.get("cholmod", {})
        if "cholmod_s" in c:
            peers.append(("CHOLMOD", c["cholmod_s"], c.get("cholmod_fill"), c.get("peak_rss_mb")))
        for name, sec, fill, rss in peers:
            ratio = ratio2 = "-"
            if "first_target_s" in t:
                ratio = f"{sec / t['first_target_s']:.2f}x"
                ratio2 = f"{sec / (t['first_target_s'] + t['decision_s']):.2f}x"
            both = f"{t['first_target_s'] + t['decision_s']:.3f}" if "first_target_s" in t else "-"
            lines.append(
                f"| {r['n']:.0e} | {r['d']} | {t.get('first_target_s', float('nan')):.3f} | {both} | {name} | "
                f"{sec:.3f} | {fill if fill is not None else '-'} | {ratio} | {ratio2} | "
                f"{rss:.0f} |"
            )
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", help=argparse.SUPPRESS)
    ap.add_argument("--sizes", type=int, nargs="*", default=[10_000, 100_000, 1_000_000])
    ap.add_argument("--sizes-3d", type=int, nargs="*", default=[100_000])
    ap.add_argument("--timeout", type=float, default=1800.0, help="per case (s)")
    ap.add_argument(
        "--scipy-max-n",
        type=int,
        default=200_000,
        help="largest n for the scipy SuperLU peer (its fill at 1e5 in R^2 is 4.4e7 entries, 1.2 GB peak; "
        "at 1e6 it would not fit a shared 23 GB machine)",
    )
    ap.add_argument("--mmd-max-n", type=int, default=10_000, help="largest n for the MMD_AT_PLUS_A ordering")
    ap.add_argument(
        "--peers",
        nargs="*",
        default=[],
        choices=["metis", "cholmod"],
        help="stronger peers: 'metis' adds SuperLU with a METIS nested-dissection order (pymetis) to the "
        "scipy orderings (at every size, --scipy-max-n does not apply to it); 'cholmod' runs CHOLMOD "
        "(scikit-sparse) on the same L_ff",
    )
    ap.add_argument("--out", default=str(HERE / "results" / "leaders"))
    ap.add_argument("--merge", action="store_true", help="keep rows of other sizes from an existing results.json")
    args = ap.parse_args(argv)
    if args.case:
        print(json.dumps(run_case(json.loads(args.case))))
        return 0
    rows = []
    for d, sizes in ((2, args.sizes), (3, args.sizes_3d)):
        for n in sizes:
            row = {"n": n, "d": d}
            impls = ("target", "localize", "scipy") + (("cholmod",) if "cholmod" in args.peers else ())
            for impl in impls:
                if impl == "scipy" and n > args.scipy_max_n and "metis" not in args.peers:
                    row[impl] = {"impl": impl, "n": n, "d": d, "skipped": f"n > --scipy-max-n {args.scipy_max_n}"}
                    continue
                spec = {"impl": impl, "n": n, "d": d}
                if impl == "scipy":
                    # MMD_AT_PLUS_A fills less than COLAMD on this symmetric L_ff, but SuperLU's
                    # minimum degree ordering itself is slow (5x COLAMD's total time at 1e4,
                    # > 5 min at 1e5 on the shared machine): only up to --mmd-max-n
                    spec["orderings"] = (["COLAMD"] if n <= args.scipy_max_n else []) + (
                        ["MMD_AT_PLUS_A"] if n <= args.mmd_max_n else []
                    )
                    spec["orderings"] += ["METIS_ND"] if "metis" in args.peers else []
                    spec["spsolve"] = d == 2
                row[impl] = _subprocess(spec, args.timeout)
                print(json.dumps(row[impl]), file=sys.stderr, flush=True)
            rows.append(row)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    previous = out / "results.json"
    if previous.exists() and args.merge:
        old = json.loads(previous.read_text())["rows"]
        keep = {(r["n"], r["d"]) for r in rows}
        rows = sorted([r for r in old if (r["n"], r["d"]) not in keep] + rows, key=lambda r: (r["d"], r["n"]))
    slopes = {}
    for d in (2, 3):
        sel = [r for r in rows if r["d"] == d]
        ns = [r["n"] for r in sel]
        for label, impl, key in (
            ("target (factor+solve)", "target", "first_target_s"),
            ("decision", "target", "decision_s"),
            ("localize()", "localize", "localize_s"),
            ("scipy splu", "scipy", "splu_s"),
        ):
            slopes[f"d={d} {label}"] = _slope(ns, [r[impl].get(key) for r in sel])
    meta = {
        "command": "python benches/leaders_localize.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "python": platform.python_version(),
        "load_average": os.getloadavg(),
    }
    (out / "results.json").write_text(json.dumps({"meta": meta, "rows": rows, "slopes": slopes}, indent=2))
    table = _table(rows) + "\n\n" + _peer_table(rows)
    print(table)
    print(json.dumps(slopes, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
