"""Pure-numpy (dense) reference implementation, written straight from the paper's formulas.

This module is the oracle the tests compare the Rust core against. It favours readability over
speed: every function is a line or two of the corresponding definition in Zhao & Zelazo,
"Bearing-Based Formation Stabilization with Directed Interaction Topologies" (CDC 2015).
Positions are (n, d) arrays, edges (m, 2) integer arrays with (i, j) = agent i measures agent j.

>>> import numpy as np
>>> p = np.array([[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]])
>>> edges = np.array([[0, 3], [0, 1], [1, 2], [2, 3], [1, 3]])    # Fig. 4(a)
>>> numerical_rank(rigidity_matrix(p, edges)), numerical_rank(bearing_laplacian(p, edges))
(5, 5)
"""

from __future__ import annotations

import numpy as np

DEFAULT_RTOL = 1e-10


def projection(x: np.ndarray) -> np.ndarray:
    """P(x) = I_d - x x^T / |x|^2 (Section II)."""
    x = np.asarray(x, dtype=float)
    return np.eye(x.size) - np.outer(x, x) / (x @ x)


def edge_vectors(p: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """e_ij = p_j - p_i for every edge, (m, d)."""
    return p[edges[:, 1]] - p[edges[:, 0]]


def bearings(p: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """g_ij = e_ij / |e_ij|, (m, d)."""
    e = edge_vectors(p, edges)
    return e / np.linalg.norm(e, axis=1, keepdims=True)


def incidence(n: int, edges: np.ndarray) -> np.ndarray:
    """H (m x n): row k of edge (i, j) has -1 at i and +1 at j, so e = (H ⊗ I_d) p."""
    h = np.zeros((len(edges), n))
    for k, (i, j) in enumerate(edges):
        h[k, i], h[k, j] = -1.0, 1.0
    return h


def rigidity_matrix(p: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """R_B = diag(P_{g_k} / |e_k|) (H ⊗ I_d) (Lemma 1(a)), dense (dm, dn)."""
    n, d = p.shape
    e = edge_vectors(p, edges)
    blocks = [projection(ek) / np.linalg.norm(ek) for ek in e]
    diag = np.zeros((d * len(edges), d * len(edges)))
    for k, b in enumerate(blocks):
        diag[d * k : d * k + d, d * k : d * k + d] = b
    return diag @ np.kron(incidence(n, edges), np.eye(d))


def bearing_laplacian(p: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """L_B of eq. (4): [L_B]_ii = sum_{j in N_i} P_{g_ij}, [L_B]_ij = -P_{g_ij} for (i, j) in E."""
    n, d = p.shape
    lb = np.zeros((d * n, d * n))
    for i, j in edges:
        pij = projection(p[j] - p[i])
        lb[d * i : d * i + d, d * i : d * i + d] += pij
        lb[d * i : d * i + d, d * j : d * j + d] -= pij
    return lb


def singular_values(a: np.ndarray) -> np.ndarray:
    return np.linalg.svd(a, compute_uv=False) if a.size else np.zeros(0)


def numerical_rank(a: np.ndarray, rtol: float = DEFAULT_RTOL) -> int:
    """Number of singular values above rtol * sigma_max (the core's documented policy)."""
    s = singular_values(a)
    return int(np.sum(s > rtol * s[0])) if s.size and s[0] > 0 else 0


def null_space(a: np.ndarray, rtol: float = DEFAULT_RTOL) -> np.ndarray:
    """Orthonormal basis (cols, nullity) of Null(a), same rank policy."""
    if a.shape[0] == 0:
        return np.eye(a.shape[1])
    _, _, vt = np.linalg.svd(a)
    return vt[numerical_rank(a, rtol) :].T


def trivial_motions(p: np.ndarray) -> np.ndarray:
    """The generators of span{1 ⊗ I_d, p} as columns, (dn, d + 1)."""
    n, d = p.shape
    return np.column_stack([np.kron(np.ones(n), np.eye(d)), p.reshape(-1)])


def is_infinitesimally_rigid(p: np.ndarray, edges: np.ndarray, rtol: float = DEFAULT_RTOL) -> bool:
    """Theorem 2: rank R_B = dn - d - 1."""
    n, d = p.shape
    return numerical_rank(rigidity_matrix(p, edges), rtol) == d * n - d - 1


def is_persistent(p: np.ndarray, edges: np.ndarray, rtol: float = DEFAULT_RTOL) -> bool:
    """Definition 3: Null(R_B) = Null(L_B); with Null(R_B) ⊆ Null(L_B) (Theorem 3), equal ranks."""
    return numerical_rank(bearing_laplacian(p, edges), rtol) == numerical_rank(rigidity_matrix(p, edges), rtol)


def edge_bearing_errors(p_target: np.ndarray, edges: np.ndarray, p: np.ndarray) -> np.ndarray:
    """|P_{g*_ij} (p_i - p_j)| per edge, g* from the target formation."""
    g = bearings(p_target, edges)
    e = edge_vectors(p, edges)
    projected = e - g * np.sum(g * e, axis=1, keepdims=True)
    return np.linalg.norm(projected, axis=1)


def bearing_error(p_target: np.ndarray, edges: np.ndarray, p: np.ndarray) -> float:
    """sum over edges of |P_{g*_ij} (p_i - p_j)| (the quantity of Figs. 6(d), 7(d))."""
    return float(np.sum(edge_bearing_errors(p_target, edges, p)))


def satisfies_proposition_1(p: np.ndarray, edges: np.ndarray, collinear_tol: float = 1e-9) -> bool:
    """Proposition 1's hypothesis in R^2: every agent has at most two outgoing edges, and two
    outgoing edges of one agent are never collinear."""
    if p.shape[1] != 2:
        return False
    g = bearings(p, edges)
    for i in range(p.shape[0]):
        out = g[edges[:, 0] == i]
        if len(out) > 2:
            return False
        if len(out) == 2 and abs(out[0, 0] * out[1, 1] - out[0, 1] * out[1, 0]) <= collinear_tol:
            return False
    return True


# --- leader-follower and localization (theory notes, "Leader–follower and localization") ------


def _block_indices(agents, d: int) -> np.ndarray:
    """Scalar indices k d + a of the agents' coordinates, agent by agent."""
    return np.array([d * i + a for i in agents for a in range(d)], dtype=int)


def followers_of(n: int, leaders) -> np.ndarray:
    """The agents that are not leaders, sorted."""
    return np.array(sorted(set(range(n)) - {int(i) for i in leaders}), dtype=int)


def follower_blocks(laplacian: np.ndarray, d: int, leaders) -> tuple[np.ndarray, np.ndarray]:
    """(L_ff, L_fl): follower rows of `laplacian` (dn, dn), follower columns (followers sorted)
    and leader columns (leaders in the given order)."""
    n = laplacian.shape[0] // d
    f = _block_indices(followers_of(n, leaders), d)
    ell = _block_indices(leaders, d)
    return laplacian[np.ix_(f, f)], laplacian[np.ix_(f, ell)]


def leader_follower_target(laplacian: np.ndarray, d: int, leaders, p_leaders) -> np.ndarray:
    """(n, d): leaders at p_leaders, followers at p_f* = -L_ff^{-1} L_fl p_l (dense solve)."""
    n = laplacian.shape[0] // d
    l_ff, l_fl = follower_blocks(laplacian, d, leaders)
    p_l = np.asarray(p_leaders, dtype=float).reshape(-1)
    p_f = -np.linalg.solve(l_ff, l_fl @ p_l)
    out = np.zeros((n, d))
    out[list(leaders)] = np.asarray(p_leaders, dtype=float).reshape(-1, d)
    out[followers_of(n, leaders)] = p_f.reshape(-1, d)
    return out


def tracking_lag(laplacian: np.ndarray, d: int, leaders, v) -> np.ndarray:
    """(n_f, d): e_ss = -L_ff^{-1} (1 ⊗ v), the lag of the proportional law behind leaders that
    move with the constant velocity v."""
    l_ff, _ = follower_blocks(laplacian, d, leaders)
    n_f = l_ff.shape[0] // d
    return -np.linalg.solve(l_ff, np.tile(np.asarray(v, dtype=float), n_f)).reshape(n_f, d)


def symmetrized_bearing_laplacian(n: int, edges: np.ndarray, bearings: np.ndarray) -> np.ndarray:
    """L(g) = sum_k (e_i - e_j)(e_i - e_j)^T ⊗ P_{g_k}: each measured edge adds P_g at (i, i),
    (j, j) and -P_g at (i, j), (j, i); sum_k |P_{g_k}(p_i - p_j)|^2 = p^T L(g) p."""
    d = bearings.shape[1]
    lg = np.zeros((d * n, d * n))
    for (i, j), g in zip(edges, bearings):
        pg = projection(g)
        for a, b, s in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
            lg[d * a : d * a + d, d * b : d * b + d] += s * pg
    return lg


def localize(edges, bearings, anchors, anchor_positions, n: int | None = None) -> np.ndarray:
    """Least-squares bearing-only localization: argmin sum_k |P_{g_k}(p_i - p_j)|^2 with the
    anchors fixed, by the dense normal equations L_ff(g) p_f = -L_fa(g) p_a."""
    edges = np.asarray(edges, dtype=int)
    bearings = np.asarray(bearings, dtype=float)
    if n is None:
        n = int(max(edges.max(initial=-1), max(anchors, default=-1))) + 1
    lg = symmetrized_bearing_laplacian(n, edges, bearings)
    return leader_follower_target(lg, bearings.shape[1], list(anchors), anchor_positions)


def bearing_only_field(p_target: np.ndarray, edges: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The bearing-only law u_i = -sum_{(i,j)} P_{g_ij} g*_ij (Zhao & Zelazo, TAC 2016), with
    g_ij the bearings of `p` and g*_ij those of `p_target`, (n, d).

    >>> import numpy as np
    >>> p = np.array([[0.0, 0.0], [1.0, 0.0]])
    >>> bearing_only_field(p, np.array([[0, 1]]), p).tolist()
    [[0.0, 0.0], [0.0, 0.0]]
    """
    g = bearings(p, edges)
    g_star = bearings(p_target, edges)
    u = np.zeros_like(np.asarray(p, dtype=float))
    for (i, _), gk, gs in zip(edges, g, g_star):
        u[i] -= projection(gk) @ gs
    return u


def double_integrator_field(
    p_target: np.ndarray, edges: np.ndarray, p: np.ndarray, v: np.ndarray, kp: float, kv: float, law: str = "linear"
) -> tuple[np.ndarray, np.ndarray]:
    """(pdot, vdot) of double-integrator agents, pddot = kp u(p) - kv pdot, with u the linear law
    -L_B p or the bearing-only field (`bearing_only_field`), each (n, d).

    >>> import numpy as np
    >>> p = np.array([[0.0, 0.0], [1.0, 0.0]])
    >>> pd, vd = double_integrator_field(p, np.array([[0, 1]]), p, np.ones((2, 2)), 1.0, 2.0)
    >>> pd.tolist(), vd.tolist()
    ([[1.0, 1.0], [1.0, 1.0]], [[-2.0, -2.0], [-2.0, -2.0]])
    """
    p = np.asarray(p, dtype=float)
    v = np.asarray(v, dtype=float)
    if law == "linear":
        u = -(bearing_laplacian(p_target, edges) @ p.ravel()).reshape(p.shape)
    else:
        u = bearing_only_field(p_target, edges, p)
    return v.copy(), kp * u - kv * v


def tracking_field(
    p_target: np.ndarray, edges: np.ndarray, leaders, p: np.ndarray, v_leaders: np.ndarray, kp: float
) -> np.ndarray:
    """The followers' velocities of the tracking law pdot_i = -K_i^{-1} sum_j P_{g*_ij}
    [kp (p_i - p_j) - pdot_j] (Zhao & Zelazo, TCNS 2017), solved densely as one linear system
    in the followers' velocities (the leaders' rows are `v_leaders`); (n, d).

    >>> import numpy as np
    >>> p = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    >>> e = np.array([[2, 0], [2, 1]])
    >>> tracking_field(p, e, [0, 1], p, np.array([[1.0, 0.0], [1.0, 0.0]]), 1.0).round(12).tolist()
    [[1.0, 0.0], [1.0, 0.0], [1.0, 0.0]]
    """
    p = np.asarray(p, dtype=float)
    n, d = p.shape
    g = bearings(p_target, edges)
    a = np.zeros((n * d, n * d))
    b = np.zeros(n * d)
    for (i, j), gk in zip(edges, g):
        pk = projection(gk)
        si, sj = slice(i * d, (i + 1) * d), slice(j * d, (j + 1) * d)
        a[si, si] += pk
        a[si, sj] -= pk
        b[si] -= kp * pk @ (p[i] - p[j])
    leaders = list(leaders)
    fol = _block_indices(followers_of(n, leaders), d)
    lea = _block_indices(leaders, d)
    rhs = b[fol] - a[np.ix_(fol, lea)] @ np.asarray(v_leaders, dtype=float).ravel()
    out = np.zeros(n * d)
    out[fol] = np.linalg.solve(a[np.ix_(fol, fol)], rhs)
    out[lea] = np.asarray(v_leaders, dtype=float).ravel()
    return out.reshape(n, d)
