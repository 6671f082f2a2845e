"""Timing: bearingrs sparse verdicts (counts by inertia) vs the best scipy route, in R^3.

    python benches/sparse_verdicts.py [--families knn4,lattice] [--d 3] [--scipy-cap 500]
        [--ordering auto|nested_dissection|metis|amd] [--peers scipy,cholmod]
        [--out benches/results/sparse] [n ...]
        (default n: 10000 50000 100000; build with `pip install .` (release) first)

Families (benches/workloads.py): "knn4" (each agent measures its 4 nearest neighbours: not
persistent, L_B has thousands of extra null vectors at these sizes) and "lattice" (triangulated
cubic lattice, infinitesimally rigid).

bearingrs: `analyze_sparse` with eigenvalue=False (verdicts: LDL^T counts of M - s^2 I and
LBL^T counts of J(L_B) - s I, two factorizations each) and, separately, with the rigidity
eigenvalue (+ Cholesky of M + tau I and block Lanczos) when rigid.

scipy route, the strongest we know without CHOLMOD: eigsh shift-invert with an explicit
OPinv = SuperLU factorization with the symmetric MMD_AT_PLUS_A ordering (a fill-reducing
ordering for symmetric patterns, 7-25x faster than eigsh's default COLAMD here):
  - rigidity: the k smallest eigenvalues of M (sigma = -tau, M + tau I definite), k = nullity + 4;
  - persistence: the k eigenvalues of J(L_B) nearest a small shift c (the +-sigma_i), k =
    2 nullity(L_B) + 8, since J has two eigenvalues +-sigma per singular value.
CHOLMOD route (`--peers scipy,cholmod`; needs scikit-sparse, i.e. SuiteSparse, and an optimized
BLAS such as OpenBLAS: with the reference BLAS CHOLMOD is ~2x slower): the same eigsh on M, with
OPinv = CHOLMOD's supernodal Cholesky of M + tau I (METIS order, `--cholmod-ordering`); its
factorization time and entries in L are reported beside it, against our LBL^T counts of the same
M. It does not apply to persistence: J(L_B) is indefinite (CHOLMOD's LDL^T does not pivot) and the
Gram L_B^T L_B squares the condition, so sigma < rtol sigma_max (rtol 1e-10) sits below its rounding.
scipy cannot count without computing every eigenvalue it counts: k must exceed the nullity, which
it does not know (we hand it ours, favouring scipy). Above --scipy-cap wanted eigenvalues the scipy
run is skipped as infeasible (ARPACK with k in the hundreds needs k vectors of length 2dn and
O(k^2 dn) work per restart: at n = 1e4, k = 348 took 200 s) and reported as such.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bearingrs as br  # noqa: E402
from bearingrs.sparse import analyze_sparse  # noqa: E402
from workloads import workload  # noqa: E402


def formation(family: str, n: int, d: int = 3) -> br.Formation:
    kind = {"knn4": "knn4", "knn3": "knn3", "lattice": "lattice", "knn4-undirected": "knn4-undirected"}[family]
    p, e, undirected = workload(kind, n, d)
    return br.Formation.undirected(p, e) if undirected else br.Formation(p, e)


def shift_invert(a: sp.csc_array, shift: float) -> sla.LinearOperator:
    lu = sla.splu(
        (a - shift * sp.eye_array(a.shape[0], format="csc")).tocsc(),
        permc_spec="MMD_AT_PLUS_A",
        diag_pivot_thresh=0.0,
        options={"SymmetricMode": True},
    )
    return sla.LinearOperator(a.shape, matvec=lu.solve, dtype=float)


def scipy_rigidity(f: br.Formation, nullity: int, rtol: float):
    """rank R_B from the smallest eigenvalues of M = R~^T R~ (same cut as ours: sigma(R~) < rtol sigma_max),
    and the sigmas around our cut (`around_cut`)."""
    rt = sp.diags_array(np.repeat(f.edge_lengths(), f.d)) @ f.rigidity_matrix()
    m = (rt.T @ rt).tocsc()
    lmax = sla.eigsh(m, k=1, which="LA", return_eigenvectors=False, tol=1e-4)[0]
    tau = 1e-10 * lmax
    k = nullity + 4
    vals = sla.eigsh(m, k=k, sigma=-tau, which="LM", OPinv=shift_invert(m, -tau), return_eigenvectors=False)
    sig = np.sqrt(np.clip(np.sort(vals), 0.0, None) / lmax)
    return f.d * f.n - int(np.sum(sig < rtol)), around_cut(sig, nullity)


def around_cut(sig: np.ndarray, nullity: int) -> list[float]:
    """The peer's sigma_i / sigma_max for i = nullity - 1, nullity (ascending, 0-based): its values on
    either side of our count's cut. Through M = R~^T R~ they cannot fall below ~sqrt(eps) ~ 1e-8
    (eigsh resolves M's eigenvalues to ~eps lambda_max), so at rtol 1e-10 their rank is rounding."""
    return [float(sig[i]) for i in (nullity - 1, nullity) if 0 <= i < len(sig)]


def cholmod_rigidity(f: br.Formation, nullity: int, rtol: float, ordering: str):
    """`scipy_rigidity` with CHOLMOD's Cholesky of M + tau I as OPinv: (rank, sigmas around the cut,
    factorization s, entries in L)."""
    from sksparse.cholmod import cholesky

    rt = sp.diags_array(np.repeat(f.edge_lengths(), f.d)) @ f.rigidity_matrix()
    m = sp.csc_matrix((rt.T @ rt).tocsc())
    # scikit-sparse wants canonical csc with 32-bit indices
    m = sp.csc_matrix((m.data, m.indices.astype(np.int32), m.indptr.astype(np.int32)), shape=m.shape)
    m.sort_indices()
    lmax = sla.eigsh(m, k=1, which="LA", return_eigenvectors=False, tol=1e-4)[0]
    tau = 1e-10 * lmax
    t0 = time.perf_counter()
    factor = cholesky(m, beta=tau, ordering_method=ordering)
    t_factor = time.perf_counter() - t0
    op = sla.LinearOperator(m.shape, matvec=factor, dtype=float)
    vals = sla.eigsh(m, k=nullity + 4, sigma=-tau, which="LM", OPinv=op, return_eigenvectors=False)
    sig = np.sqrt(np.clip(np.sort(vals), 0.0, None) / lmax)
    return f.d * f.n - int(np.sum(sig < rtol)), around_cut(sig, nullity), t_factor, int(factor.L().nnz)


def scipy_persistence(f: br.Formation, nullity: int, rtol: float):
    """rank L_B from the eigenvalues of J(L_B) nearest a small shift (the +-sigma_i(L_B))."""
    lb = f.bearing_laplacian().tocsc()
    j = sp.block_array([[None, lb.T], [lb, None]], format="csc")
    smax = sla.svds(lb, k=1, return_singular_vectors=False, tol=1e-4)[0]
    c = rtol * smax
    k = 2 * nullity + 8
    vals = sla.eigsh(j, k=k, sigma=c, which="LM", OPinv=shift_invert(j, c), return_eigenvectors=False)
    return f.d * f.n - int(np.sum(np.abs(vals) < c)) // 2


def timed(fn, budget: float = 3.0, max_reps: int = 5):
    """(result, median time): repeated while the total stays under `budget` seconds (small cases
    are noisy on a shared 2-core machine; large ones run once)."""
    times = []
    while True:
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
        if sum(times) + times[-1] > budget or len(times) >= max_reps:
            return out, statistics.median(times)


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def fmt(t) -> str:
    return "-" if t is None else f"{t:.2f}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("sizes", nargs="*", type=int, default=[10_000, 50_000, 100_000])
    ap.add_argument("--families", default="knn4,lattice")
    ap.add_argument("--d", type=int, default=3)
    ap.add_argument("--scipy-cap", type=int, default=500, help="largest k handed to eigsh")
    ap.add_argument("--scipy-max-n", type=int, default=200_000, help="no scipy runs above this many agents (time)")
    ap.add_argument("--ordering", default="auto", choices=["auto", "nested_dissection", "metis", "amd"])
    ap.add_argument("--peers", default="scipy", help="comma-separated: scipy, cholmod (scikit-sparse)")
    ap.add_argument("--cholmod-ordering", default="metis", choices=["metis", "amd", "default", "best"])
    ap.add_argument("--out", type=Path, default=None, help="write results.md / results.json here")
    args = ap.parse_args()
    peers = set(args.peers.split(","))
    if not peers <= {"scipy", "cholmod"}:
        ap.error(f"unknown peers {sorted(peers - {'scipy', 'cholmod'})}")
    if "cholmod" in peers:
        try:
            import sksparse.cholmod  # noqa: F401
        except ImportError as e:
            ap.error(
                f"--peers cholmod needs scikit-sparse (SuiteSparse's CHOLMOD; benches/results/sparse-cholmod): {e}"
            )
    warnings.simplefilter("ignore", br.AmbiguousRankWarning)
    rows = []
    print(
        f"{'family':>8} {'n':>7} {'ours s':>7} {'+eig s':>7} {'scipy R s':>9} {'scipy L s':>9}  "
        "verdicts / counts / evidence",
        flush=True,
    )
    for n in args.sizes:
        for family in args.families.split(","):
            f = formation(family, n, args.d)
            rss0 = peak_rss_mb()
            _, t_rig = timed(lambda: analyze_sparse(f, persistence=False, eigenvalue=False, ordering=args.ordering))
            a, t_ours = timed(lambda: analyze_sparse(f, eigenvalue=False, ordering=args.ordering))
            rss1 = peak_rss_mb()
            print(f"  [{family} n={f.n}: ours rigidity only {t_rig:.2f} s, both verdicts {t_ours:.2f} s]", flush=True)
            t_eig = b = None
            if a.infinitesimally_rigid and not a.rigidity.ambiguous:
                b, t_eig = timed(lambda: analyze_sparse(f, ordering=args.ordering))
            rtol = a.rigidity.rtol
            out = []
            k_r = a.rigidity.nullity + 4
            rank_r = rank_l = t_r = t_l = sig_r = None
            rank_c = t_c = t_c_factor = c_entries = sig_c = None
            if f.n > args.scipy_max_n:
                out.append(f"peers skipped (n > --scipy-max-n {args.scipy_max_n})")
            elif k_r > args.scipy_cap:
                out.append(f"peers' R_B skipped (k = {k_r})")
            else:
                if "scipy" in peers:
                    (rank_r, sig_r), t_r = timed(lambda: scipy_rigidity(f, a.rigidity.nullity, rtol))
                    out.append(f"scipy rank R_B {rank_r} (sigma / sigma_max around the cut {sig_r})")
                if "cholmod" in peers:
                    (rank_c, sig_c, t_c_factor, c_entries), t_c = timed(
                        lambda: cholmod_rigidity(f, a.rigidity.nullity, rtol, args.cholmod_ordering)
                    )
                    out.append(
                        f"CHOLMOD rank R_B {rank_c} (around the cut {sig_c}), {t_c:.2f} s "
                        f"(factorization {t_c_factor:.2f} s, {c_entries:.2e} in L)"
                    )
            k_l = 2 * a.laplacian.nullity + 8
            if f.n > args.scipy_max_n or "scipy" not in peers:
                pass
            elif k_l <= args.scipy_cap:
                rank_l, t_l = timed(lambda: scipy_persistence(f, a.laplacian.nullity, rtol))
                out.append(f"scipy rank L_B {rank_l}")
            else:
                out.append(f"scipy L_B infeasible (k = {k_l} > cap)")
            r, lap = a.rigidity, a.laplacian
            row = {
                "family": family,
                "d": args.d,
                "n": f.n,
                "m": f.m,
                "ours_rigidity_s": t_rig,
                "ours_both_s": t_ours,
                "ours_with_eigenvalue_s": t_eig,
                "scipy_rigidity_s": t_r,
                "scipy_persistence_s": t_l,
                "scipy_rank_R": rank_r,
                "scipy_sigmas_around_cut": sig_r,
                "cholmod_rigidity_s": t_c,
                "cholmod_factorization_s": t_c_factor,
                "cholmod_factor_entries": c_entries,
                "cholmod_rank_R": rank_c,
                "cholmod_sigmas_around_cut": sig_c,
                "refined_singular_values": [float(v) for v in getattr(r, "refined_singular_values", [])],
                "scipy_rank_L": rank_l,
                "rank_R": r.rank,
                "rank_L": lap.rank,
                "rigid": a.infinitesimally_rigid,
                "persistent": a.persistent,
                "ambiguous": a.ambiguous,
                "null_R_window": [r.below_lower, r.below_upper],
                "null_L_window": [lap.below_lower, lap.below_upper],
                "certified": bool(r.certified and lap.certified),
                "max_backward_error_ratio": float(max(r.backward_error_ratios.max(), lap.backward_error_ratios.max())),
                "factorizations": a.factorizations,
                "max_factor_entries": a.max_factor_entries,
                "orderings": [str(o) for o in a.orderings],  # OrderingChoice -> its one-line summary
                "rigidity_eigenvalue": None if b is None else b.rigidity_eigenvalue,
                "peak_rss_mb": rss1,
                "rss_before_mb": rss0,
            }
            rows.append(row)
            if args.out is not None:
                write_results(rows, args.out)  # after every case: a long run keeps what it measured
            print(
                f"{family:>8} {f.n:>7} {t_ours:>7.2f} {fmt(t_eig):>7} {fmt(t_r):>9} {fmt(t_l):>9}  "
                f"rigid {a.infinitesimally_rigid}, persistent {a.persistent}, ambiguous {a.ambiguous}; "
                f"null R_B {r.below_lower}/{r.below_upper}, null L_B {lap.below_lower}/{lap.below_upper}; "
                f"max bw/shift {row['max_backward_error_ratio']:.1e}; "
                f"L entries {a.max_factor_entries:.2e}; "
                + (f"lambda_(d+2)/lambda_max {b.rigidity_eigenvalue:.3e}; " if b is not None else "")
                + "; ".join(out)
                + "; "
                + " | ".join(row["orderings"]),
                flush=True,
            )


def sig(r: dict, peer: str) -> str:
    return ", ".join(f"{v:.1e}" for v in r.get(f"{peer}_sigmas_around_cut") or [])


def write_results(rows: list[dict], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps({"cpus": os.cpu_count(), "results": rows}, indent=1))
    lines = [
        "# Sparse verdicts: bearingrs (inertia counts) vs eigsh shift-invert (SuperLU; CHOLMOD)",
        "",
        f"Machine: {os.cpu_count()} cores. Times in seconds; scipy is given our nullities (it cannot count without",
        "computing every eigenvalue it counts); '-' = infeasible (k above the cap) or not applicable.",
        "The peers' rigidity goes through the eigenvalues of M = R~^T R~, resolved to ~eps lambda_max: their",
        "sigma / sigma_max cannot fall below ~1e-8, so at rtol 1e-10 their rank counts rounding (a differing",
        "rank shows their sigmas on either side of our cut). Ours counts by certified inertia and places the",
        "small singular values it counts by Rayleigh-Ritz with R~ itself (`refined_singular_values` in the json).",
        "",
        "| family | d | n | ours: rigidity | ours: both verdicts | scipy: rigidity | scipy: persistence "
        "| rigidity ratio scipy/ours | CHOLMOD: rigidity (its factorization, entries in L) "
        "| rigidity ratio CHOLMOD/ours | verdicts (rigid, persistent, ambiguous) | null R_B / L_B window "
        "| certified | peak RSS MB | orderings |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ratio = "-" if r["scipy_rigidity_s"] is None else f"{r['scipy_rigidity_s'] / r['ours_rigidity_s']:.1f}x"
        same = (
            ""
            if r["scipy_rank_R"] in (None, r["rank_R"])
            else f" (scipy rank {r['scipy_rank_R']} differs; its sigmas around the cut: {sig(r, 'scipy')})"
        )
        c_s = r.get("cholmod_rigidity_s")
        cholmod = (
            "-"
            if c_s is None
            else (
                f"{c_s:.2f} ({r['cholmod_factorization_s']:.2f} s, {r['cholmod_factor_entries']:.2e})"
                + (
                    ""
                    if r["cholmod_rank_R"] == r["rank_R"]
                    else f" (CHOLMOD rank {r['cholmod_rank_R']} differs; its sigmas around the cut: {sig(r, 'cholmod')})"
                )
            )
        )
        c_ratio = "-" if c_s is None else f"{c_s / r['ours_rigidity_s']:.1f}x"
        lines.append(
            f"| {r['family']} | {r['d']} | {r['n']} | {r['ours_rigidity_s']:.2f} | {r['ours_both_s']:.2f} "
            f"| {fmt(r['scipy_rigidity_s'])} | {fmt(r['scipy_persistence_s'])} | {ratio}{same} "
            f"| {cholmod} | {c_ratio} "
            f"| {r['rigid']}, {r['persistent']}, {r['ambiguous']} "
            f"| {r['null_R_window']} / {r['null_L_window']} | {r['certified']} "
            f"({r['max_backward_error_ratio']:.2f}) | {r['peak_rss_mb']:.0f} | {'; '.join(r['orderings'])} |"
        )
    (out / "results.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
