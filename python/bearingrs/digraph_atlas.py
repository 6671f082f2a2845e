"""An atlas of all small sensing digraphs: generic rigidity and persistence, computed on Dask.

:func:`atlas` lists every digraph on n agents up to isomorphism (no self-loops; each pair of
agents has no edge, one direction or both: 3, 16, 218, 9 608, 1 540 944 classes for n = 2..6,
OEIS A000273) with its generic bearing rigidity (pebble game) and generic bearing persistence
(:func:`bearingrs.generic_persistence`, exact ranks modulo random primes), one row per class.

Enumeration (in Rust, ``rust/src/digraph_enum.rs``): every digraph is a bit mask over the
n(n - 1) ordered pairs (i, j), bit b for the b-th pair in lexicographic order. Its canonical form
is the smallest mask over all n! relabellings. The enumeration tests every mask 0..2^(n(n-1))
for being canonical, stopping at the first relabelling that gives a smaller mask (transpositions
first), in parallel over fixed blocks; n = 6 is 2^30 masks, 1 540 944 classes, 88 s on a loaded
two-core machine (release build). The classes are listed by (m, mask); ``edges`` is the canonical mask's edge list and
``mask`` the mask itself. n >= 7 (2^42 masks, 882 033 440 classes) is refused
(`ResourceLimitError`).

Computation: the class list is cut into partitions of ``partition_size`` consecutive classes
(independent of the number of workers, so the table is the same for any cluster); each partition
is one Dask task, one call into Rust (``_core.atlas_rows``) for all its classes.
``client=None`` starts an embedded ``dask.distributed.LocalCluster`` (2 worker processes, one
thread each) and closes it afterwards; a ``dask.distributed.Client`` runs the same tasks on its
cluster; ``client="synchronous"`` runs the partitions in this process (no Dask; the Rust batch
then uses all cores). Worker processes are spawned, so a script that calls
``atlas(..., client=None)`` must do so under ``if __name__ == "__main__":`` (the usual
multiprocessing rule).

:func:`write_atlas` writes the partitions as a Parquet dataset (a directory, ``part-00000.parquet``
...), each atomically (a temporary file renamed) as soon as its task finishes, in the client
process (so the workers need no shared file system); a rerun skips the partitions already
written, so an interrupted run resumes where it stopped. :func:`read_atlas` reads it back.

Needs the optional extra ``pip install bearingrs[atlas]`` (dask[distributed], pandas, pyarrow).

>>> import bearingrs as br
>>> t = br.atlas(3, 2, client="synchronous")
>>> len(t), int(t.generically_rigid.sum()), int(t.generically_persistent.sum())
(16, 7, 16)
"""

from __future__ import annotations

import functools
import json
import numbers
from pathlib import Path

import numpy as np

from . import _core
from ._core import ParameterError, ResourceLimitError
from ._files import atomic_write, atomic_write_text, save_figure
from .persistence import DEFAULT_BOUND, DEFAULT_TRIALS

__all__ = [
    "ATLAS_COLUMNS",
    "DEFAULT_PARTITION_SIZE",
    "MAX_ATLAS_AGENTS",
    "atlas",
    "atlas_summary",
    "canonical_digraphs",
    "plot_atlas_summary",
    "read_atlas",
    "write_atlas",
]

#: Largest n the enumeration accepts.
MAX_ATLAS_AGENTS = int(_core.MAX_ENUM_AGENTS)
#: Classes per partition (one Dask task, one Parquet file) unless told otherwise.
DEFAULT_PARTITION_SIZE = 16384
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
    "mask",
)
_ROW_COLUMNS = ATLAS_COLUMNS[1:8]
#: (seed, bound, trials) of every row: the defaults of `bearingrs.generic_persistence`.
_SEED = 0
_FORMAT = 1


def _check_n(n) -> int:
    if isinstance(n, bool) or not isinstance(n, numbers.Integral):
        raise ParameterError(f"n must be an integer; got {n!r}")
    n = int(n)
    if n < 2:
        raise ParameterError(f"n must be >= 2; got {n}")
    if n > MAX_ATLAS_AGENTS:
        raise ResourceLimitError(
            f"n = {n}: the enumeration handles n <= {MAX_ATLAS_AGENTS} (2^(n(n-1)) = 2^{n * (n - 1)} masks)"
        )
    return n


def _check_d(d) -> int:
    if isinstance(d, bool) or not isinstance(d, numbers.Integral) or not 2 <= int(d) <= _core.MAX_DIMENSION:
        raise ParameterError(f"d must be an integer in 2..{_core.MAX_DIMENSION}; got {d!r}")
    return int(d)


def _check_partition_size(size) -> int:
    if isinstance(size, bool) or not isinstance(size, numbers.Integral) or size < 1:
        raise ParameterError(f"partition_size must be a positive integer; got {size!r}")
    return int(size)


def _check_client(client):
    if not (
        client is None
        or (isinstance(client, str) and client in ("synchronous", "local"))
        or (hasattr(client, "map") and hasattr(client, "gather"))
    ):
        raise ParameterError(
            f"client must be None, 'local', 'synchronous' or a dask.distributed.Client; got {client!r}"
        )


def _pandas():
    try:
        import pandas as pd
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("bearingrs.atlas needs pandas: pip install 'bearingrs[atlas]'") from exc
    return pd


def _pairs(n: int) -> list[tuple[int, int]]:
    return [(i, j) for i in range(n) for j in range(n) if i != j]


def canonical_digraphs(n: int) -> np.ndarray:
    """The canonical masks (int64) of the digraphs on n agents up to isomorphism, sorted by (m, mask).

    Bit b of a mask is the b-th ordered pair (i, j), i != j, in lexicographic order; the canonical
    mask of a digraph is the smallest mask over all relabellings of the agents.

    >>> canonical_digraphs(3).size, canonical_digraphs(4).size, canonical_digraphs(5).size
    (16, 218, 9608)
    """
    return _core.canonical_digraph_masks(_check_n(n))


def _edges_of(mask: int, pairs: list[tuple[int, int]]) -> list[tuple[int, int]]:
    return [p for b, p in enumerate(pairs) if mask >> b & 1]


def _partition_rows(n: int, d: int, parallel: bool, masks: np.ndarray):
    """One Dask task: the rows of a partition (module level, so it pickles), as a DataFrame with
    the columns of ATLAS_COLUMNS except ``edges``."""
    pd = _pandas()
    # an array unpickled on a Dask worker can be unaligned (a view into a message frame): copy
    masks = np.require(masks, dtype=np.int64, requirements=["C", "A"])
    cols = _core.atlas_rows(n, d, masks, seed=_SEED, bound=DEFAULT_BOUND, trials=DEFAULT_TRIALS, parallel=parallel)
    frame = pd.DataFrame({c: cols[c] for c in _ROW_COLUMNS})
    frame["mask"] = masks
    return frame


def _with_edges(frame, n: int):
    pairs = _pairs(n)
    edges = [_edges_of(int(x), pairs) for x in frame["mask"]]
    out = frame.assign(edges=edges)
    return out[list(ATLAS_COLUMNS)]


def _partitions(masks: np.ndarray, size: int) -> list[np.ndarray]:
    return [masks[k : k + size] for k in range(0, len(masks), size)]


def _run(n, d, client, parts: dict, on_done):
    """Computes the partitions {index: masks}, calling on_done(index, frame) as each finishes."""
    if not parts:
        return
    if isinstance(client, str) and client == "synchronous":
        task = functools.partial(_partition_rows, n, d, True)
        for k, masks in parts.items():
            on_done(k, task(masks))
        return
    task = functools.partial(_partition_rows, n, d, False)
    if client is None or (isinstance(client, str) and client == "local"):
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
            _run_on(own, task, parts, on_done)
    else:
        _run_on(client, task, parts, on_done)


def _run_on(client, task, parts: dict, on_done):
    keys = list(parts)
    futures = client.map(task, [parts[k] for k in keys], pure=False)
    try:
        from dask.distributed import Future, as_completed
    except ImportError:  # pragma: no cover - a duck-typed client without dask installed
        Future = None
    if Future is not None and futures and all(isinstance(f, Future) for f in futures):
        index = {f.key: k for f, k in zip(futures, keys)}
        try:
            for future, frame in as_completed(futures, with_results=True):
                on_done(index[future.key], frame)
        finally:
            client.cancel(futures)
        return
    for k, frame in zip(keys, client.gather(futures)):
        on_done(k, frame)


def _progress_bar(total: int, enabled: bool, desc: str):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, unit="class", desc=desc)


def atlas(n: int, d: int = 2, *, client=None, partition_size: int = DEFAULT_PARTITION_SIZE, progress: bool = False):
    """Generic rigidity and persistence of every digraph on n agents in R^d, up to isomorphism.

    Parameters
    ----------
    n : number of agents, 2..6 (n >= 7: `ResourceLimitError`). n = 6 holds 1 540 944 rows with
        their edge lists in memory (a few GB); :func:`write_atlas` writes them in partitions.
    d : dimension, 2..256.
    client : None or ``"local"`` (an embedded 2-worker ``LocalCluster`` with processes, closed
        afterwards), a ``dask.distributed.Client``, or ``"synchronous"`` (in this process, no Dask).
    partition_size : classes per Dask task (>= 1); the result does not depend on it.
    progress : show a tqdm progress bar (classes done).

    Returns
    -------
    a ``pandas.DataFrame``, one row per class sorted by (m, canonical mask), with the columns
    ``edges`` (canonical edge list of (i, j) tuples), ``m``, ``generically_rigid``,
    ``generically_persistent`` (True is proved, False holds with probability
    >= 1 - 1e-9 per row), ``max_out_degree``, ``rigidity_nullity``, ``laplacian_nullity``
    (generic dim Null(R_B) and dim Null(L_B)), ``acyclic`` and ``mask`` (the canonical mask:
    bit b set when the b-th ordered pair (i, j), i != j, in lexicographic order is an edge).

    >>> t = atlas(3, 2, client="synchronous")
    >>> t.loc[t.m == 6, ["generically_rigid", "generically_persistent"]].values.tolist()
    [[True, True]]
    """
    n, d = _check_n(n), _check_d(d)
    size = _check_partition_size(partition_size)
    _check_client(client)
    pd = _pandas()
    masks = canonical_digraphs(n)
    parts = dict(enumerate(_partitions(masks, size)))
    done: dict[int, object] = {}
    bar = _progress_bar(len(masks), progress, f"atlas n={n} d={d}")

    def on_done(k, frame):
        done[k] = frame
        if bar is not None:
            bar.update(len(frame))

    try:
        _run(n, d, client, parts, on_done)
    finally:
        if bar is not None:
            bar.close()
    frames = [done[k] for k in sorted(done)]
    table = pd.concat(frames, ignore_index=True) if frames else _partition_rows(n, d, True, masks[:0])
    return _with_edges(table, n)


def _part_name(k: int) -> str:
    return f"part-{k:05d}.parquet"


def write_atlas(
    n: int,
    d: int,
    out,
    *,
    client=None,
    partition_size: int = DEFAULT_PARTITION_SIZE,
    progress: bool = False,
    max_partitions: int | None = None,
) -> dict:
    """Compute the atlas into the Parquet dataset directory ``out`` (created; a name ending in
    ``.parquet`` is fine), one file ``part-KKKKK.parquet`` per partition of ``partition_size``
    classes (partition k = classes k·size .. (k+1)·size - 1 of the (m, mask) order), each written
    atomically as soon as it is computed. A rerun skips the partitions already written (resume);
    ``_atlas.json`` records (n, d, partition_size, classes) and a rerun with other values raises
    `ParameterError`. ``max_partitions`` computes at most that many missing partitions (a
    partial run). The files hold the columns of :func:`atlas`, ``edges`` as lists of [i, j].

    Returns {"path", "classes", "partitions", "written", "skipped"}.

    >>> import tempfile, os
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     info = write_atlas(3, 2, os.path.join(tmp, "a3.parquet"), client="synchronous", partition_size=5)
    ...     (info["partitions"], info["written"], len(read_atlas(info["path"])))
    (4, 4, 16)
    """
    n, d = _check_n(n), _check_d(d)
    size = _check_partition_size(partition_size)
    _check_client(client)
    if max_partitions is not None and (
        isinstance(max_partitions, bool) or not isinstance(max_partitions, numbers.Integral) or max_partitions < 0
    ):
        raise ParameterError(f"max_partitions must be None or an integer >= 0; got {max_partitions!r}")
    try:
        import pyarrow  # noqa: F401
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("writing the atlas as Parquet needs pyarrow: pip install 'bearingrs[atlas]'") from exc
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise ParameterError(f"{path} exists and is not a directory (the atlas is a Parquet dataset directory)")
    masks = canonical_digraphs(n)
    meta = {"format": _FORMAT, "n": n, "d": d, "partition_size": size, "classes": int(len(masks))}
    meta.update(seed=_SEED, bound=DEFAULT_BOUND, trials=DEFAULT_TRIALS)
    path.mkdir(parents=True, exist_ok=True)
    meta_file = path / "_atlas.json"
    if meta_file.exists():
        old = json.loads(meta_file.read_text())
        if old != meta:
            raise ParameterError(f"{path} holds another atlas ({old}); this run is {meta}: use another directory")
    else:
        atomic_write_text(meta_file, json.dumps(meta, indent=1))
    parts = _partitions(masks, size)
    missing = {k: p for k, p in enumerate(parts) if not (path / _part_name(k)).exists()}
    skipped = len(parts) - len(missing)
    if max_partitions is not None:
        missing = dict(list(missing.items())[: int(max_partitions)])
    bar = _progress_bar(sum(len(p) for p in missing.values()), progress, f"atlas n={n} d={d}")
    written = 0

    def on_done(k, frame):
        nonlocal written
        _write_partition(path / _part_name(k), _with_edges(frame, n))
        written += 1
        if bar is not None:
            bar.update(len(frame))

    try:
        _run(n, d, client, missing, on_done)
    finally:
        if bar is not None:
            bar.close()
    return {"path": path, "classes": int(len(masks)), "partitions": len(parts), "written": written, "skipped": skipped}


def _write_partition(target: Path, table) -> None:
    frame = table.assign(edges=[[list(e) for e in edges] for edges in table["edges"]])
    atomic_write(target, lambda fh: frame.to_parquet(fh, index=False))


def read_atlas(path, *, edges: bool = True):
    """The table of a Parquet dataset written by :func:`write_atlas` (all its finished
    partitions, in partition order), with ``edges`` as lists of (i, j) tuples like :func:`atlas`;
    ``edges=False`` leaves that column out (much faster for n = 6).

    A missing directory or one without ``_atlas.json`` raises `ParameterError`.
    """
    pd = _pandas()
    path = Path(path)
    meta_file = path / "_atlas.json"
    if not meta_file.is_file():
        raise ParameterError(f"{path} is not an atlas written by write_atlas (no _atlas.json)")
    files = sorted(path.glob("part-*.parquet"))
    columns = list(ATLAS_COLUMNS) if edges else list(ATLAS_COLUMNS[1:])
    frames = [pd.read_parquet(f, columns=columns) for f in files]
    if not frames:
        return pd.DataFrame(columns=columns)
    table = pd.concat(frames, ignore_index=True)
    if edges:
        table["edges"] = [[(int(e[0]), int(e[1])) for e in row] for row in table["edges"]]
    return table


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


def plot_atlas_summary(summary, path=None, *, title: str | None = None):
    """Plot a summary of :func:`atlas_summary` (counts by m, log scale) and return the
    matplotlib Figure; with ``path`` it is also saved there (e.g. a PNG).

    >>> fig = plot_atlas_summary(atlas_summary(atlas(3, 2, client="synchronous")))
    >>> [line.get_label() for line in fig.axes[0].get_lines()][:2]
    ['classes', 'rigid']
    """
    from matplotlib.figure import Figure

    s = summary.drop(index="total", errors="ignore")
    m = np.array([int(x) for x in s.index])
    fig = Figure(figsize=(7, 4.2))
    ax = fig.subplots()
    for col, style in (
        ("classes", "k-"),
        ("rigid", "C0-o"),
        ("persistent", "C1-s"),
        ("rigid_and_persistent", "C2-^"),
        ("out_degree_le_2", "C3--"),
    ):
        values = s[col].to_numpy(dtype=float)
        ax.plot(m, np.where(values > 0, values, np.nan), style, label=col, markersize=4)
    ax.set_yscale("log")
    ax.set_xlabel("number of edges m")
    ax.set_ylabel("classes (up to isomorphism)")
    ax.set_title(title or "digraph atlas: counts by m")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    if path is not None:
        save_figure(fig, path, dpi=110)
    return fig
