"""Pure numpy reference integrator for the control law (3)/(4): a test oracle, independent of
the Rust core (its own L_B from the definition, classic five-vector RK4 with k1..k4).

>>> import numpy as np
>>> from bearingrs._reference_sim import bearing_laplacian_dense, rk4
>>> square = np.array([[-1., 1.], [1., 1.], [1., -1.], [-1., -1.]])
>>> L = bearing_laplacian_dense(square, [(0, 3), (0, 1), (1, 2), (2, 3), (1, 3)])
>>> bool(np.allclose(L @ square.ravel(), 0))   # p* is an equilibrium
True
>>> ts, ps = rk4(L, square.ravel() + 0.1, t_end=1.0, dt=0.01)
>>> ps.shape
(101, 8)
"""

from __future__ import annotations

import numpy as np


def bearing_laplacian_dense(positions, edges) -> np.ndarray:
    """L_B of eq. (4) from its definition: [L_B]_ij = -P_{g_ij}, [L_B]_ii = sum_j P_{g_ij}."""
    p = np.asarray(positions, dtype=float)
    n, d = p.shape
    L = np.zeros((n * d, n * d))
    for i, j in np.asarray(edges, dtype=int).reshape(-1, 2):
        g = p[j] - p[i]
        g = g / np.linalg.norm(g)
        P = np.eye(d) - np.outer(g, g)
        L[i * d : (i + 1) * d, i * d : (i + 1) * d] += P
        L[i * d : (i + 1) * d, j * d : (j + 1) * d] -= P
    return L


def rk4(L: np.ndarray, p0, t_end: float, dt: float):
    """Classic RK4 for pdot = -L p with N = ceil(t_end / dt) equal steps; returns (t, states)."""
    steps = int(np.ceil(t_end / dt - 1e-12))
    h = t_end / steps
    x = np.asarray(p0, dtype=float).ravel().copy()
    out = [x.copy()]
    f = lambda y: -(L @ y)
    for _ in range(steps):
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x.copy())
    return np.linspace(0.0, t_end, steps + 1), np.array(out)


def bearing_error(positions, edges, p) -> float:
    """sum over edges of |P_{g*_ij}(p_i - p_j)| with g* from `positions`."""
    target = np.asarray(positions, dtype=float)
    q = np.asarray(p, dtype=float).reshape(target.shape)
    total = 0.0
    for i, j in np.asarray(edges, dtype=int).reshape(-1, 2):
        g = target[j] - target[i]
        g = g / np.linalg.norm(g)
        e = q[i] - q[j]
        total += np.linalg.norm(e - g * (g @ e))
    return total
