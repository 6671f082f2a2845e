"""Formations everybody starts from (`br.generate`): random and k-nearest-neighbour sensing
graphs, lattices, regular polygons, the Platonic solids and prisms in R^3, Henneberg (Laman)
constructions, and orientations of a graph. Every random generator takes a `seed` (an int or a
`numpy.random.Generator`; the same seed gives the same formation).

Conventions: agents are 0-based; a directed edge (i, j) means agent i measures agent j. The
`directed=False` variants return `Formation.undirected` (each pair listed once).

>>> import bearingrs as br
>>> f = br.generate.knn(30, 3, seed=1)            # each agent measures its 3 nearest agents
>>> f.n, f.m, f.is_undirected
(30, 90, False)
>>> br.generate.platonic("cube").m                 # 12 pairs, both directions
24
>>> g = br.generate.henneberg(8, seed=0)           # Laman: 2n - 3 pairs, minimally rigid in R^2
>>> g.m // 2, br.is_generically_rigid(g.n, g.edges[::2])
(13, True)
"""

from __future__ import annotations

import itertools
import numbers

import numpy as np

from ._core import FormationError, ParameterError
from .formation import Formation

__all__ = [
    "PLATONIC_SOLIDS",
    "acyclic_orientation",
    "henneberg",
    "knn",
    "lattice",
    "platonic",
    "polygon",
    "prism",
    "random",
    "random_orientation",
    "random_positions",
]

PLATONIC_SOLIDS: tuple[str, ...] = ("tetrahedron", "cube", "octahedron", "dodecahedron", "icosahedron")


def _int(value, what: str, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        raise ParameterError(f"{what} must be an integer >= {low}, got {value!r}")
    return int(value)


def _rng(seed) -> np.random.Generator:
    if isinstance(seed, np.random.Generator):
        return seed
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, numbers.Integral)):
        raise ParameterError(f"seed must be an integer, a numpy Generator or None, got {seed!r}")
    return np.random.default_rng(seed)


def _build(positions, pairs, directed: bool) -> Formation:
    pairs = sorted({(int(i), int(j)) for i, j in pairs})
    return Formation(positions, pairs) if directed else Formation.undirected(positions, pairs)


def _pairs_of(f: Formation) -> np.ndarray:
    """The unordered pairs of a formation (each once, in edge order)."""
    if not isinstance(f, Formation):
        raise FormationError(f"expected a bearingrs.Formation, got {type(f).__name__}")
    if f.is_undirected:
        return f.edges[::2].copy()
    seen, out = set(), []
    for i, j in f.edges.tolist():
        key = (min(i, j), max(i, j))
        if key not in seen:
            seen.add(key)
            out.append((i, j))
    return np.array(out, dtype=np.int64).reshape(-1, 2)


def random_positions(n: int, d: int = 2, *, seed=None, scale: float = 1.0) -> np.ndarray:
    """n points uniform in the cube [0, scale]^d, (n, d).

    >>> random_positions(3, seed=0).shape
    (3, 2)
    """
    n, d = _int(n, "n", 1), _int(d, "d", 2)
    if not (isinstance(scale, numbers.Real) and np.isfinite(scale) and scale > 0):
        raise ParameterError(f"scale must be a positive number, got {scale!r}")
    return _rng(seed).uniform(0.0, float(scale), size=(n, d))


def random(n: int, probability: float, d: int = 2, *, directed: bool = True, seed=None, positions=None) -> Formation:
    """Random sensing graph: each ordered pair (i, j), i != j, is an edge independently with
    `probability` (directed), or each unordered pair (undirected); agents at `positions` or
    uniform in [0, 1]^d.

    >>> f = random(20, 0.3, seed=2)
    >>> f.n, 0 < f.m < 20 * 19
    (20, True)
    """
    n = _int(n, "n", 2)
    if not (isinstance(probability, numbers.Real) and 0.0 <= probability <= 1.0):
        raise ParameterError(f"probability must be in [0, 1], got {probability!r}")
    rng = _rng(seed)
    p = random_positions(n, d, seed=rng) if positions is None else np.asarray(positions, dtype=float)
    mask = rng.random((n, n)) < probability
    np.fill_diagonal(mask, False)
    if not directed:
        mask = np.triu(mask, 1)
    i, j = np.nonzero(mask)
    return _build(p, zip(i, j), directed)


def knn(n: int, k: int, d: int = 2, *, directed: bool = True, seed=None, positions=None) -> Formation:
    """k-nearest-neighbour sensing graph: each agent measures its k nearest other agents
    (Euclidean, ties by index). Directed: m = n k edges. Undirected: the union of the pairs.

    >>> f = knn(10, 2, seed=0)
    >>> f.m, bool((np.bincount(f.edges[:, 0]) == 2).all())
    (20, True)
    >>> knn(10, 2, seed=0, directed=False).is_undirected
    True
    """
    n = _int(n, "n", 2)
    k = _int(k, "k", 1)
    if k >= n:
        raise ParameterError(f"k must be < n = {n}, got {k}")
    p = random_positions(n, d, seed=seed) if positions is None else np.asarray(positions, dtype=float)
    if p.ndim != 2 or p.shape[0] != n:
        raise FormationError(f"positions must have shape (n={n}, d), got {p.shape}")
    try:
        from scipy.spatial import cKDTree

        _, idx = cKDTree(p).query(p, k=k + 1)
        nbrs = idx[:, 1:]
    except ImportError:  # pragma: no cover - scipy is a dependency
        dist = ((p[:, None, :] - p[None, :, :]) ** 2).sum(-1)
        np.fill_diagonal(dist, np.inf)
        nbrs = np.argsort(dist, axis=1, kind="stable")[:, :k]
    pairs = [(i, int(j)) for i in range(n) for j in nbrs[i]]
    if not directed:
        pairs = [(min(i, j), max(i, j)) for i, j in pairs]
    return _build(p, pairs, directed)


def lattice(rows: int, cols: int, *, diagonals: bool = True, directed: bool = False, spacing: float = 1.0) -> Formation:
    """rows x cols square grid in the plane, agent r * cols + c at (c, r) * spacing, with the
    horizontal and vertical neighbour pairs and (`diagonals`) one diagonal per cell, which
    makes it infinitesimally bearing rigid. `directed=True` orients every pair leader-first
    (see `acyclic_orientation`: agent 0 is the leader).

    >>> g = lattice(3, 3)
    >>> g.n, g.m // 2, g.is_infinitesimally_rigid()
    (9, 16, True)
    """
    rows, cols = _int(rows, "rows", 1), _int(cols, "cols", 1)
    if rows * cols < 2:
        raise ParameterError("a lattice needs at least 2 agents")
    idx = np.arange(rows * cols).reshape(rows, cols)
    pairs = [(idx[r, c], idx[r, c + 1]) for r in range(rows) for c in range(cols - 1)]
    pairs += [(idx[r, c], idx[r + 1, c]) for r in range(rows - 1) for c in range(cols)]
    if diagonals:
        pairs += [(idx[r, c], idx[r + 1, c + 1]) for r in range(rows - 1) for c in range(cols - 1)]
    cc, rr = np.meshgrid(np.arange(cols), np.arange(rows))
    p = np.column_stack([cc.ravel(), rr.ravel()]).astype(float) * float(spacing)
    g = _build(p, pairs, False)
    return acyclic_orientation(g) if directed else g


def polygon(k: int, *, radius: float = 1.0, directed: bool = True, fan: bool = False) -> Formation:
    """Regular k-gon on the circle of `radius`: agent i at angle 2 pi i / k, pairs (i, i+1 mod
    k) (a directed cycle when `directed`). `fan=True` adds the chords (0, j), which make it
    infinitesimally rigid (a bare cycle is rigid only for k = 3).

    >>> polygon(3).is_infinitesimally_rigid(), polygon(5).is_infinitesimally_rigid()
    (True, False)
    >>> polygon(5, fan=True, directed=False).is_infinitesimally_rigid()
    True
    """
    k = _int(k, "k", 3)
    a = 2 * np.pi * np.arange(k) / k
    p = float(radius) * np.column_stack([np.cos(a), np.sin(a)])
    pairs = [(i, (i + 1) % k) for i in range(k)]
    if fan:
        pairs += [(0, j) for j in range(2, k - 1)]
    return _build(p, pairs, directed)


def _platonic_vertices(name: str) -> np.ndarray:
    phi = (1 + 5**0.5) / 2
    if name == "tetrahedron":
        return np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float)
    if name == "cube":
        return np.array(list(itertools.product([-1, 1], repeat=3)), dtype=float)
    if name == "octahedron":
        return np.vstack([np.eye(3), -np.eye(3)])
    if name == "icosahedron":
        out = []
        for a, b in itertools.product([-1, 1], repeat=2):
            out += [[0, a, b * phi], [a, b * phi, 0], [b * phi, 0, a]]
        return np.array(out, dtype=float)
    if name == "dodecahedron":
        out = [list(v) for v in itertools.product([-1, 1], repeat=3)]
        for a, b in itertools.product([-1, 1], repeat=2):
            out += [[0, a / phi, b * phi], [a / phi, b * phi, 0], [b * phi, 0, a / phi]]
        return np.array(out, dtype=float)
    import difflib

    close = difflib.get_close_matches(str(name), PLATONIC_SOLIDS, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise ParameterError(f"unknown Platonic solid {name!r}{hint}; choose one of {', '.join(PLATONIC_SOLIDS)}")


def _shortest_pairs(p: np.ndarray) -> list[tuple[int, int]]:
    dist = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
    np.fill_diagonal(dist, np.inf)
    edge = dist.min()
    i, j = np.nonzero(np.triu(np.isclose(dist, edge, rtol=1e-9), 1))
    return list(zip(i.tolist(), j.tolist()))


def platonic(name: str, *, directed: bool = False, radius: float = 1.0) -> Formation:
    """The Platonic solid `name` (one of `PLATONIC_SOLIDS`) in R^3, vertices on the sphere of
    `radius`, with its edges (the pairs at the shortest distance). `directed=True` orients them
    leader-first (`acyclic_orientation`).

    >>> [(s, platonic(s).n, platonic(s).m // 2) for s in ("tetrahedron", "octahedron")]
    [('tetrahedron', 4, 6), ('octahedron', 6, 12)]
    >>> platonic("icosahedron").is_infinitesimally_rigid()
    True
    """
    p = _platonic_vertices(name)
    p = float(radius) * p / np.linalg.norm(p[0])
    g = _build(p, _shortest_pairs(p), False)
    return acyclic_orientation(g) if directed else g


def prism(k: int, *, height: float = 1.0, radius: float = 1.0, directed: bool = False) -> Formation:
    """The k-gonal prism in R^3: two regular k-gons (agents 0..k-1 at z = 0, k..2k-1 at z =
    `height`) with their sides and the k vertical pairs (i, i + k).

    >>> f = prism(4)
    >>> f.n, f.d, f.m // 2
    (8, 3, 12)
    """
    k = _int(k, "k", 3)
    a = 2 * np.pi * np.arange(k) / k
    ring = float(radius) * np.column_stack([np.cos(a), np.sin(a)])
    p = np.vstack([np.column_stack([ring, np.zeros(k)]), np.column_stack([ring, np.full(k, float(height))])])
    pairs = [(i, (i + 1) % k) for i in range(k)] + [(k + i, k + (i + 1) % k) for i in range(k)]
    pairs += [(i, i + k) for i in range(k)]
    g = _build(p, pairs, False)
    return acyclic_orientation(g) if directed else g


def henneberg(n: int, *, seed=None, split_probability: float = 0.5, directed: bool = False) -> Formation:
    """A random Laman graph on n >= 2 agents in the plane, built by Henneberg moves from one pair:
    type I adds an agent joined to two existing agents; type II (with `split_probability`,
    once there are 3 agents) removes a pair (a, b) and joins the new agent to a, b and a third
    agent c. The result has 2n - 3 pairs and is minimally generically rigid in R^2 (for bearing
    rigidity as for distance rigidity); agents are placed uniformly at random in [0, 1]^2, which
    is a generic realization with probability one. `directed=True` orients leader-first.

    >>> g = henneberg(10, seed=3)
    >>> g.m // 2 == 2 * 10 - 3, g.is_infinitesimally_rigid()
    (True, True)
    """
    n = _int(n, "n", 2)
    if not (isinstance(split_probability, numbers.Real) and 0.0 <= split_probability <= 1.0):
        raise ParameterError(f"split_probability must be in [0, 1], got {split_probability!r}")
    rng = _rng(seed)
    pairs: list[tuple[int, int]] = [(0, 1)]
    for v in range(2, n):
        if v >= 3 and rng.random() < split_probability:
            a, b = pairs.pop(int(rng.integers(len(pairs))))
            others = [u for u in range(v) if u not in (a, b)]
            c = others[int(rng.integers(len(others)))]
            pairs += [(a, v), (b, v), (c, v)]
        else:
            a, b = rng.choice(v, size=2, replace=False).tolist()
            pairs += [(a, v), (b, v)]
    p = rng.uniform(0.0, 1.0, size=(n, 2))
    g = _build(p, [(min(i, j), max(i, j)) for i, j in pairs], False)
    return acyclic_orientation(g) if directed else g


def random_orientation(f: Formation, *, seed=None) -> Formation:
    """A directed formation with each pair of `f` (undirected pairs, or the directed edges with
    mutual pairs merged) oriented independently at random, each way with probability 1/2.

    >>> g = lattice(2, 3)
    >>> d = random_orientation(g, seed=0)
    >>> d.is_undirected, d.m == g.m // 2
    (False, True)
    """
    pairs = _pairs_of(f)
    flip = _rng(seed).random(len(pairs)) < 0.5
    oriented = np.where(flip[:, None], pairs[:, ::-1], pairs)
    return Formation(f.positions, oriented)


def acyclic_orientation(f: Formation, order=None) -> Formation:
    """Leader-first orientation: with agents ranked by `order` (a permutation of 0..n-1, default
    0, 1, ..., n-1), every pair is oriented from the later agent to the earlier one, so the
    first agent is a leader measuring nobody and the digraph is acyclic (L_B is then block
    triangular and pdot = -L_B p stable; see `bearingrs.stability`).

    >>> d = acyclic_orientation(polygon(4, directed=False))
    >>> sorted(d.edges.tolist())
    [[1, 0], [2, 1], [3, 0], [3, 2]]
    """
    pairs = _pairs_of(f)
    n = f.n
    if order is None:
        rank = np.arange(n)
    else:
        order = np.asarray(order)
        if order.shape != (n,) or order.dtype.kind not in "iu" or sorted(order.tolist()) != list(range(n)):
            raise ParameterError(f"order must be a permutation of 0..{n - 1}")
        rank = np.empty(n, dtype=np.int64)
        rank[order] = np.arange(n)
    later_first = rank[pairs[:, 0]] < rank[pairs[:, 1]]
    oriented = np.where(later_first[:, None], pairs[:, ::-1], pairs)
    return Formation(f.positions, oriented)
