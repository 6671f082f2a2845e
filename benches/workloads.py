"""Benchmark workloads: k-nearest-neighbour sensing graphs on random points and lattices."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def random_points(n: int, d: int, seed: int = 0) -> np.ndarray:
    """n points uniform in a cube of side n^(1/d) (unit density), so neighbour distances are O(1)."""
    rng = np.random.default_rng(seed)
    return rng.random((n, d)) * n ** (1.0 / d)


def knn_digraph(p: np.ndarray, k: int) -> np.ndarray:
    """Directed k-NN sensing graph: agent i measures its k nearest neighbours, (n k, 2)."""
    _, idx = cKDTree(p).query(p, k=k + 1)
    tails = np.repeat(np.arange(len(p)), k)
    return np.column_stack([tails, idx[:, 1:].reshape(-1)]).astype(np.int64)


def knn_undirected_pairs(p: np.ndarray, k: int) -> np.ndarray:
    """Unordered pairs of the symmetrised k-NN graph, each listed once (for Formation.undirected)."""
    e = knn_digraph(p, k)
    pairs = np.sort(e, axis=1)
    return np.unique(pairs, axis=0)


def lattice(n: int, d: int) -> tuple[np.ndarray, np.ndarray]:
    """A cubic lattice of about n agents with directed edges to the +x, +y (, +z) neighbours and
    the +diagonal one (a triangulated, infinitesimally rigid lattice), positions slightly jittered."""
    side = max(2, int(round(n ** (1.0 / d))))
    grid = np.stack(np.meshgrid(*[np.arange(side)] * d, indexing="ij"), axis=-1).reshape(-1, d).astype(float)
    index = np.arange(len(grid)).reshape([side] * d)
    edges = []
    steps = [np.eye(d, dtype=int)[a] for a in range(d)] + [np.ones(d, dtype=int)]
    for step in steps:
        sl_from = tuple(slice(0, side - s) for s in step)
        sl_to = tuple(slice(s, side) for s in step)
        edges.append(np.column_stack([index[sl_from].ravel(), index[sl_to].ravel()]))
    rng = np.random.default_rng(1)
    return grid + 0.05 * rng.standard_normal(grid.shape), np.concatenate(edges).astype(np.int64)


def workload(kind: str, n: int, d: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, bool]:
    """(positions, edges, undirected) for kind in knn3, knn4, knn4-undirected, lattice."""
    if kind == "lattice":
        p, e = lattice(n, d)
        return p, e, False
    k = int(kind[3])
    p = random_points(n, d, seed)
    if kind.endswith("undirected"):
        return p, knn_undirected_pairs(p, k), True
    return p, knn_digraph(p, k), False
