"""The strongest plain numpy/scipy implementations we know of, used as peers in the benchmarks.

Everything here is vectorized (no Python loops over agents or edges): this is what a competent
scipy user would write, not a strawman. The tests check the peers compute the same numbers as
bearingrs, so the speed ratios compare equal work.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def directed(edges: np.ndarray, undirected: bool) -> np.ndarray:
    if not undirected:
        return edges
    both = np.empty((2 * len(edges), 2), dtype=edges.dtype)
    both[0::2], both[1::2] = edges, edges[:, ::-1]
    return both


def projections(p: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(m, d, d) stack of P_{g_ij} = I - g g^T."""
    e = p[edges[:, 1]] - p[edges[:, 0]]
    g = e / np.linalg.norm(e, axis=1, keepdims=True)
    d = p.shape[1]
    return np.eye(d)[None] - g[:, :, None] * g[:, None, :]


def bearing_laplacian(p: np.ndarray, edges: np.ndarray) -> sp.csr_array:
    """L_B by vectorized block construction and COO -> CSR (duplicates summed by scipy)."""
    n, d = p.shape
    proj = projections(p, edges)
    i, j = edges[:, 0], edges[:, 1]
    a = np.arange(d)
    rows = (d * i[:, None, None] + a[None, :, None]) + 0 * a[None, None, :]
    cols_ii = (d * i[:, None, None] + a[None, None, :]) + 0 * a[None, :, None]
    cols_ij = (d * j[:, None, None] + a[None, None, :]) + 0 * a[None, :, None]
    data = np.concatenate([proj.ravel(), -proj.ravel()])
    r = np.concatenate([rows.ravel(), rows.ravel()])
    c = np.concatenate([cols_ii.ravel(), cols_ij.ravel()])
    return sp.coo_array((data, (r, c)), shape=(d * n, d * n)).tocsr()


def rigidity_matrix(p: np.ndarray, edges: np.ndarray) -> sp.csr_array:
    """R_B = diag(P_k / |e_k|) (H ⊗ I_d), vectorized COO -> CSR."""
    n, d = p.shape
    m = len(edges)
    e = p[edges[:, 1]] - p[edges[:, 0]]
    length = np.linalg.norm(e, axis=1)
    proj = projections(p, edges) / length[:, None, None]
    a = np.arange(d)
    k = np.arange(m)
    rows = (d * k[:, None, None] + a[None, :, None]) + 0 * a[None, None, :]
    cols_i = (d * edges[:, 0][:, None, None] + a[None, None, :]) + 0 * a[None, :, None]
    cols_j = (d * edges[:, 1][:, None, None] + a[None, None, :]) + 0 * a[None, :, None]
    data = np.concatenate([-proj.ravel(), proj.ravel()])
    r = np.concatenate([rows.ravel(), rows.ravel()])
    c = np.concatenate([cols_i.ravel(), cols_j.ravel()])
    return sp.coo_array((data, (r, c)), shape=(d * m, d * n)).tocsr()


def rk4(laplacian: sp.csr_array, x0: np.ndarray, dt: float, steps: int) -> np.ndarray:
    """Classic RK4 for xdot = -L x with CSR matvecs and preallocated work arrays."""
    x = x0.copy()
    for _ in range(steps):
        k1 = laplacian @ x
        k2 = laplacian @ (x - 0.5 * dt * k1)
        k3 = laplacian @ (x - 0.5 * dt * k2)
        k4 = laplacian @ (x - dt * k3)
        x -= (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x
