"""An atlas of all small sensing digraphs: generic rigidity and persistence, computed on Dask.

:func:`atlas` lists every digraph on n agents up to isomorphism (no self-loops; each pair of
agents has no edge, one direction or both: 3, 16, 218, 9 608 classes for n = 2..5, OEIS A000273)
with its generic bearing rigidity (pebble game) and generic bearing persistence
(:func:`bearingrs.generic_persistence`, exact ranks modulo random primes), one row per class.

Enumeration (decided for n <= 5, documented here): every digraph is a bit mask over the
n(n - 1) ordered pairs (i, j), bit b for the b-th pair in lexicographic order. Its canonical form
is the smallest mask over all n! relabellings (brute-force canonical labelling, vectorised with
numpy over all 2^(n(n-1)) masks by byte lookup tables; n = 5 is 2^20 masks × 120 permutations,
about a second). The classes are the distinct canonical masks, listed by (m, mask); ``edges`` is the
canonical mask's edge list. n >= 6 (2^30 masks) is refused (`ResourceLimitError`): it needs an
orderly generator or nauty (``geng`` + ``directg``), not implemented here.

Computation: the class list is cut into batches of ``batch_size`` classes (independent of the
number of workers, so the table is the same for any cluster) and each batch is one Dask task.
``client=None`` starts an embedded ``dask.distributed.LocalCluster`` (2 worker processes, one
thread each) and closes it afterwards; a ``dask.distributed.Client`` runs the same tasks on its
cluster; ``client="synchronous"`` runs the batches in this process (no Dask needed).
Worker processes are spawned, so a script that calls ``atlas(..., client=None)`` must do so under
``if __name__ == "__main__":`` (the usual multiprocessing rule).

Needs the optional extra ``pip install bearingrs[atlas]`` (dask[distributed], pandas).

>>> import bearingrs as br
>>> t = br.atlas(3, 2, client="synchronous")
>>> len(t), int(t.generically_rigid.sum()), int(t.generically_persistent.sum())
(16, 7, 16)
"""

from __future__ import annotations

import functools
import itertools
import numbers

import numpy as np

from . import _core
from ._core import ParameterError, ResourceLimitError
from .persistence import generic_persistence

__all__ = ["ATLAS_COLUMNS", "MAX_ATLAS_AGENTS", "atlas", "atlas_summary", "canonical_digraphs"]

#: Largest n the brute-force enumeration accepts.
MAX_ATLAS_AGENTS = 5
#: Columns of the table returned by :func:`atlas`.
ATLAS_COLUMNS = (
    "edges",
    "m",
    "generically_rigid",
    "generically_persistent",
    "max_out_degree",
    "rigidity_nullity",
    "laplacian_nullity",
    "acyclic",
)


def _check_n(n) -> int:
    if isinstance(n, bool) or not isinstance(n, numbers.Integral):
        raise ParameterError(f"n must be an integer; got {n!r}")
    n = int(n)
    if n < 2:
        raise ParameterError(f"n must be >= 2; got {n}")
    if n > MAX_ATLAS_AGENTS:
        raise ResourceLimitError(
            f"n = {n}: the brute-force enumeration handles n <= {MAX_ATLAS_AGENTS} (2^(n(n-1)) = 2^{n * (n - 1)} masks)"
        )
    return n


def _pairs(n: int) -> list[tuple[int, int]]:
    return [(i, j) for i in range(n) for j in range(n) if i != j]


def canonical_digraphs(n: int) -> np.ndarray:
    """The canonical masks of the digraphs on n agents up to isomorphism, sorted by (m, mask).

    Bit b of a mask is the b-th ordered pair (i, j), i != j, in lexicographic order; the canonical
    mask of a digraph is the smallest mask over all relabellings of the agents.

    >>> canonical_digraphs(3).size, canonical_digraphs(4).size
    (16, 218)
    """
    n = _check_n(n)
    pairs = _pairs(n)
    nbits = len(pairs)
    index = {p: b for b, p in enumerate(pairs)}
    masks = np.arange(1 << nbits, dtype=np.int64)
    canon = masks.copy()
    chunks = [(lo, min(8, nbits - lo)) for lo in range(0, nbits, 8)]
    for perm in itertools.permutations(range(n)):
        if perm == tuple(range(n)):
            continue
        target = [index[(perm[i], perm[j])] for (i, j) in pairs]
        image = np.zeros_like(masks)
        for lo, width in chunks:
            table = np.zeros(1 << width, dtype=np.int64)
            for v in range(1 << width):
                t = 0
                for k in range(width):
                    if v >> k & 1:
                        t |= 1 << target[lo + k]
                table[v] = t
            image |= table[(masks >> lo) & ((1 << width) - 1)]
        np.minimum(canon, image, out=canon)
    classes = np.unique(canon)
    m = np.array([int(x).bit_count() for x in classes])
    return classes[np.lexsort((classes, m))]


def _edges_of(mask: int, pairs: list[tuple[int, int]]) -> list[tuple[int, int]]:
    return [p for b, p in enumerate(pairs) if mask >> b & 1]


def _acyclic(n: int, edges: list[tuple[int, int]]) -> bool:
    indeg = [0] * n
    for _, j in edges:
        indeg[j] += 1
    ready = [v for v in range(n) if indeg[v] == 0]
    seen = 0
    while ready:
        v = ready.pop()
        seen += 1
        for i, j in edges:
            if i == v:
                indeg[j] -= 1
                if indeg[j] == 0:
                    ready.append(j)
    return seen == n


def _atlas_batch(n: int, d: int, masks: list[int]) -> list[dict]:
    """One Dask task: the rows of a batch of canonical masks (module level, so it pickles)."""
    pairs = _pairs(n)
    rows = []
    for mask in masks:
        edges = _edges_of(int(mask), pairs)
        arr = np.array(edges, dtype=np.int64).reshape(-1, 2)
        r = generic_persistence(n, arr, d, repair=False)
        out = [0] * n
        for i, _ in edges:
            out[i] += 1
        rows.append(
            {
                "edges": edges,
                "m": len(edges),
                "generically_rigid": r.rigid,
                "generically_persistent": r.persistent,
                "max_out_degree": max(out),
                "rigidity_nullity": r.rigidity_nullity,
                "laplacian_nullity": r.laplacian_nullity,
                "acyclic": _acyclic(n, edges),
            }
        )
    return rows


def _run_on(client, task, batches: list[list[int]]) -> list[list[dict]]:
    futures = client.map(task, batches, pure=False)
    return client.gather(futures)


def atlas(n: int, d: int = 2, *, client=None, batch_size: int = 256):
    """Generic rigidity and persistence of every digraph on n agents in R^d, up to isomorphism.

    Parameters
    ----------
    n : number of agents, 2..5 (n = 6 and more: `ResourceLimitError`).
    d : dimension, 2..256.
    client : None (an embedded 2-worker ``LocalCluster`` with processes, closed afterwards), a
        ``dask.distributed.Client``, or ``"synchronous"`` (in this process, no Dask).
    batch_size : classes per Dask task (>= 1); the result does not depend on it.

    Returns
    -------
    a ``pandas.DataFrame``, one row per class sorted by (m, canonical mask), with the columns
    ``edges`` (canonical edge list of (i, j) tuples), ``m``, ``generically_rigid``,
    ``generically_persistent`` (True is proved, False holds with probability
    >= 1 - 1e-9 per row), ``max_out_degree``, ``rigidity_nullity``, ``laplacian_nullity``
    (generic dim Null(R_B) and dim Null(L_B)) and ``acyclic``.

    >>> t = atlas(3, 2, client="synchronous")
    >>> t.loc[t.m == 6, ["generically_rigid", "generically_persistent"]].values.tolist()
    [[True, True]]
    """
    n = _check_n(n)
    if isinstance(d, bool) or not isinstance(d, numbers.Integral) or not 2 <= int(d) <= _core.MAX_DIMENSION:
        raise ParameterError(f"d must be an integer in 2..{_core.MAX_DIMENSION}; got {d!r}")
    d = int(d)
    if isinstance(batch_size, bool) or not isinstance(batch_size, numbers.Integral) or batch_size < 1:
        raise ParameterError(f"batch_size must be a positive integer; got {batch_size!r}")
    if not (client is None or client == "synchronous" or (hasattr(client, "map") and hasattr(client, "gather"))):
        raise ParameterError(f"client must be None, 'synchronous' or a dask.distributed.Client; got {client!r}")
    try:
        import pandas as pd
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("bearingrs.atlas needs pandas: pip install 'bearingrs[atlas]'") from exc
    masks = [int(x) for x in canonical_digraphs(n)]
    batches = [masks[k : k + batch_size] for k in range(0, len(masks), batch_size)]
    task = functools.partial(_atlas_batch, n, d)
    if client == "synchronous":
        parts = [task(b) for b in batches]
    elif client is None:
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError(
                "bearingrs.atlas(client=None) needs dask.distributed: pip install 'bearingrs[atlas]' "
                "(or pass client='synchronous')"
            ) from exc
        with (
            LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
            Client(cluster) as own,
        ):
            parts = _run_on(own, task, batches)
    else:
        parts = _run_on(client, task, batches)
    rows = [row for part in parts for row in part]
    return pd.DataFrame(rows, columns=list(ATLAS_COLUMNS))


def atlas_summary(table):
    """Counts by m: classes, rigid, persistent, rigid and persistent, Proposition 1
    (max out-degree <= 2), and rigid classes with out-degree <= 2 that are not persistent.

    >>> s = atlas_summary(atlas(3, 2, client="synchronous"))
    >>> s.loc["total"].tolist()
    [16, 7, 16, 7, 16, 0]
    """
    import pandas as pd

    t = table
    prop1 = t.max_out_degree <= 2
    frame = pd.DataFrame(
        {
            "classes": 1,
            "rigid": t.generically_rigid.astype(int),
            "persistent": t.generically_persistent.astype(int),
            "rigid_and_persistent": (t.generically_rigid & t.generically_persistent).astype(int),
            "out_degree_le_2": prop1.astype(int),
            "rigid_out_degree_le_2_not_persistent": (t.generically_rigid & prop1 & ~t.generically_persistent).astype(
                int
            ),
            "m": t.m,
        }
    )
    out = frame.groupby("m").sum()
    out.loc["total"] = out.sum()
    return out
