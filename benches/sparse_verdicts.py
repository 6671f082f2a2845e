"""Timing: bearingrs sparse verdicts vs the best scipy route, k-nearest-neighbour formations in R^3.

scipy route (per Gram matrix A = M or S, assembled by scipy.sparse products, same deflation):
  eigsh(A, k, sigma=-tau, which="LM") shift-invert (SuperLU with COLAMD ordering inside eigsh;
  a negative shift keeps A + tau I positive definite), k = d + 1 + extra + 3.
Families: "directed" kNN digraphs (k = 4; they are NOT persistent: L_B has many extra null
vectors, so only the rigidity verdict is timed for them) and "undirected" (the kNN pairs made
symmetric, where L_B = M and both verdicts are timed).

    python benches/sparse_verdicts.py [n ...]      (default 10000 50000 100000)
"""

import sys
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla
from scipy.spatial import cKDTree

import bearingrs as br
from bearingrs.sparse import analyze_sparse


def knn_formation(n, d=3, k=4, seed=0, undirected=False):
    rng = np.random.default_rng(seed)
    p = rng.random((n, d))
    _, idx = cKDTree(p).query(p, k + 1)
    edges = np.column_stack([np.repeat(np.arange(n), k), idx[:, 1:].ravel()])
    if undirected:
        pairs = np.unique(np.sort(edges, axis=1), axis=0)
        return br.Formation.undirected(p, pairs)
    return br.Formation(p, edges)


def scipy_rigidity(f, rtol=1e-10, nev=8):
    """Smallest eigenvalues of M = R~^T R~ by eigsh shift-invert; returns (rank, lambda_(d+2)/lambda_max)."""
    r = f.rigidity_matrix() .tocsr()
    lengths = np.repeat(f.edge_lengths(), f.d)
    rt = sp.diags(lengths) @ r  # R~ = diag(|e|) R_B
    m = (rt.T @ rt).tocsc()
    lmax = sla.eigsh(m, k=1, which="LA", return_eigenvectors=False, tol=1e-3)[0]
    tau = rtol * lmax
    vals = sla.eigsh(m, k=nev, sigma=-tau, which="LM", return_eigenvectors=False)
    vals = np.sort(vals) / lmax
    nullity = int(np.sum(vals <= rtol))
    return f.d * f.n - nullity, vals[nullity] if nullity < len(vals) else None


def fmt(x):
    return "-" if x is None else f"{x:.4e}"


def main(sizes):
    print(f"{'family':>10} {'n':>7} {'bearingrs s':>12} {'scipy s':>9} {'ratio':>6}  verdicts (bearingrs / scipy)")
    for n in sizes:
        for family in ("directed", "undirected"):
            f = knn_formation(n, undirected=family == "undirected")
            persistence = family == "undirected"
            t0 = time.perf_counter()
            a = analyze_sparse(f, persistence=persistence)
            t_ours = time.perf_counter() - t0
            t0 = time.perf_counter()
            rank, eig = scipy_rigidity(f)
            if persistence:
                # L_B = M for undirected formations: scipy needs one more eigsh for S (= M here).
                scipy_rigidity(f)
            t_scipy = time.perf_counter() - t0
            print(
                f"{family:>10} {n:>7} {t_ours:>12.2f} {t_scipy:>9.2f} {t_scipy / t_ours:>6.1f}  "
                f"rank R_B {a.rigidity_rank}/{rank}, lambda {fmt(a.rigidity_eigenvalue)}/{fmt(eig)}, "
                f"rigid {a.infinitesimally_rigid}, persistent {a.persistent}",
                flush=True,
            )


if __name__ == "__main__":
    main([int(x) for x in sys.argv[1:]] or [10000, 50000, 100000])
