"""Random search for directed formations whose bearing Laplacian has an eigenvalue with negative
real part (counterexamples to the conjecture of the paper's Sec. IV-C), with exact re-checks.

The search runs in the Rust core (`rust/src/explore.rs`), in parallel, including the exact
certificates of the kept worst cases (in the same Rust loop). Every sample has its own
random stream seeded by (seed, n, sample index), so the results do not depend on the number of
threads or on how the index range is chunked (the progress bar advances per chunk).

Sampling: positions uniform in [-1, 1)^d, or (default) integer points of [-R, R]^d
(`coord_bound` = R) so that the worst cases can be certified exactly; each agent draws an
out-degree uniformly in [min_out, max_out] and that many distinct out-neighbours. Filters:
infinitesimal rigidity (Theorem 2), persistence (Definition 3) and Proposition 1's hypothesis
(R^2 only). Accepted samples are classified by the floating-point stability verdict
(`bearingrs.stability`); the `keep` accepted samples with the smallest min real part per n are
kept and, with integer coordinates, certified exactly.

>>> from bearingrs.explore import explore
>>> r = explore(n=4, samples=200, seed=1, keep=1, require_proposition_1=True)
>>> s = r.per_n[4]
>>> s.generated == s.rejected + s.ambiguous + s.accepted
True
>>> s.worst[0].exact is not None      # integer coordinates: certified exactly
True
>>> s.certified_unstable == sum(c.exact.verdict == "unstable" for c in s.worst)
True

The command line (`bearingrs explore`) lives in `bearingrs.cli_explore`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import _core
from ._core import ParameterError

__all__ = ["ExploreCase", "ExploreResult", "ExploreStats", "explore", "parse_n_range"]

#: One accepted random formation (a frozen class defined in the Rust core): `n`, `d`, `seed`,
#: `sample`, `positions` (n, d), `edges`, `min_real_part`, `verdict` (floating point),
#: `eigenvalues`, `integer_coordinates`, `exact` (`ExactCertificate` or None); `formation()`
#: rebuilds it as a `bearingrs.Formation`, `to_dict()` gives the JSON form `save` writes.
ExploreCase = _core.ExploreCase
#: Counts for one n (a frozen class defined in the Rust core): generated = rejected (a filter
#: failed) + ambiguous (a rank decision was too close to call, so the filters could not be
#: applied) + accepted; accepted = stable + unstable + undecided (floating-point verdicts);
#: `certified_unstable` = kept worst cases the exact certificate calls unstable; `worst`.
ExploreStats = _core.ExploreStats


@dataclass(frozen=True)
class ExploreResult:
    """The search configuration and the `ExploreStats` of every n."""

    config: dict
    per_n: dict[int, ExploreStats] = field(default_factory=dict)

    def __repr__(self) -> str:
        counts = ", ".join(f"n={n}: {s.unstable} unstable of {s.accepted}" for n, s in sorted(self.per_n.items()))
        return f"ExploreResult(d={self.config.get('d')}, samples={self.config.get('samples')}, {counts or 'no n'})"

    def summary(self) -> str:
        c = self.config
        req = [
            name
            for name, key in (
                ("rigid", "require_rigid"),
                ("persistent", "require_persistent"),
                ("Proposition 1", "require_proposition_1"),
            )
            if c[key]
        ]
        coords = (
            f"integer coordinates in [-{c['coord_bound']}, {c['coord_bound']}]"
            if c["coord_bound"]
            else "real coordinates in [-1, 1)"
        )
        lines = [
            (
                f"explored d = {c['d']}, {c['samples']} samples per n, seed {c['seed']}, out-degree "
                f"{c['min_out']}..{c['max_out']}, {coords}; required: {', '.join(req) or 'nothing'}"
            ),
            f"float verdicts with eigenvalue tolerance rtol = {c['eig_rtol']:g} * ||L_B||_inf",
            f"{'n':>3} {'accepted':>9} {'stable':>8} {'unstable':>9} {'undecided':>10} {'certified':>10}  worst min Re",
        ]
        for n, s in sorted(self.per_n.items()):
            worst = s.worst
            first = f"{worst[0].min_real_part:.6f}" if worst else "-"
            lines.append(
                f"{n:>3} {s.accepted:>9} {s.stable:>8} {s.unstable:>9} {s.undecided:>10} "
                f"{s.certified_unstable:>10}  {first}"
            )
        lines.append("'certified' = worst cases kept whose instability the exact certificate confirms")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {"config": self.config, "per_n": {str(n): s.to_dict() for n, s in sorted(self.per_n.items())}}

    def save(self, directory) -> list[Path]:
        """Write summary.json and one JSON file per kept case (loadable by `bearingrs analyze`),
        each atomically (`bearingrs._files.atomic_write`); `ParameterError` when `directory`
        names an existing file or cannot be created."""
        from ._files import atomic_write_text

        out = Path(directory)
        if out.exists() and not out.is_dir():
            raise ParameterError(f"{out} exists and is not a directory: give a directory for the case files")
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ParameterError(f"cannot create the output directory {out}: {exc.strerror or exc}") from None
        written = [atomic_write_text(out / "summary.json", json.dumps(self.to_dict(), indent=2))]
        for n, s in sorted(self.per_n.items()):
            for rank, case in enumerate(s.worst):
                path = out / f"n{n}_worst{rank}_sample{case.sample}.json"
                written.append(atomic_write_text(path, json.dumps(case.to_dict(), indent=2)))
        return written


_COUNTS = ("generated", "rejected", "ambiguous", "accepted", "stable", "unstable", "undecided")


def _explore_part(n: int, d: int, seed: int, options: dict, chunk: int, start: int, count: int) -> dict:
    """One Dask task: samples start..start + count of one n, uncertified, as plain data (counts and
    the (min real part, sample) of its kept worst cases) so it pickles."""
    # one thread per task: the Dask scheduler already runs a task per worker thread
    s = _core.explore_formations(n, d, seed, count, **options, certify=False, chunk=chunk, start=start, parallel=False)
    return {
        "counts": [getattr(s, k) for k in _COUNTS],
        "worst": [(float(c.min_real_part), int(c.sample)) for c in s.worst],
    }


def _explore_distributed(ns, d, seed, samples, options, certify, chunk, client, partition_size, progress):
    import functools
    import math
    import numbers

    if isinstance(partition_size, bool) or not isinstance(partition_size, numbers.Integral) or partition_size < 1:
        raise ParameterError(f"partition_size must be a positive integer; got {partition_size!r}")
    if isinstance(samples, bool) or not isinstance(samples, numbers.Integral) or samples < 1:
        raise ParameterError(f"samples must be a positive integer; got {samples!r}")
    if not (client == "local" or (hasattr(client, "map") and hasattr(client, "gather"))):
        raise ParameterError(f"client must be None, 'local' or a dask.distributed.Client; got {client!r}")
    # validate the configuration once, here, before any task is sent
    for size in ns:
        _core.explore_formations(size, d, seed, 1, **options, certify=False, chunk=1, start=0)
    size = int(partition_size)
    jobs = [(n, start, min(size, samples - start)) for n in ns for start in range(0, samples, size)]
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=samples * len(ns), unit="formation", desc="explore")

    def run(c):
        futures = [
            c.submit(functools.partial(_explore_part, n, d, seed, options, chunk), start, count, pure=False)
            for n, start, count in jobs
        ]
        out = []
        try:
            for (_n, _s, count), f in zip(jobs, futures):
                out.append(f.result() if hasattr(f, "result") else c.gather(f))
                if bar is not None:
                    bar.update(count)
        finally:
            if hasattr(c, "cancel"):
                c.cancel(futures)
        return out

    try:
        if client == "local":
            from dask.distributed import Client, LocalCluster

            with (
                LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
                Client(cluster) as own,
            ):
                parts = run(own)
        else:
            parts = run(client)
    finally:
        if bar is not None:
            bar.close()
    per_n: dict[int, ExploreStats] = {}
    keep = options["keep"]
    for size_n in ns:
        mine = [p for (n, _s, _c), p in zip(jobs, parts) if n == size_n]
        counts = tuple(int(sum(p["counts"][k] for p in mine)) for k in range(len(_COUNTS)))
        # Rust's order (f64::total_cmp, then the sample): -0.0 before 0.0
        worst = sorted((w for p in mine for w in p["worst"]), key=lambda w: (w[0], math.copysign(1.0, w[0]), w[1]))
        worst = worst[:keep]
        per_n[size_n] = _core.explore_assemble(
            size_n, d, seed, counts, [s for _, s in worst], **options, certify=bool(certify)
        )
    return per_n


def parse_n_range(text) -> list[int]:
    """ "4..8" -> [4, 5, 6, 7, 8]; "5" -> [5]; an int or an iterable of ints passes through.

    >>> parse_n_range("4..6"), parse_n_range(7), parse_n_range(range(3, 5))
    ([4, 5, 6], [7], [3, 4])
    """
    if isinstance(text, (int, np.integer)):
        values = [int(text)]
    elif isinstance(text, str):
        try:
            if ".." in text:
                lo, hi = text.split("..")
                values = list(range(int(lo), int(hi) + 1))
            else:
                values = [int(text)]
        except ValueError:
            raise ParameterError(f"n must look like '4..8' or '5', got {text!r}") from None
    else:
        values = [int(v) for v in text]
    if not values or min(values) < 2:
        raise ParameterError(f"n must be a non-empty range of integers >= 2, got {text!r}")
    return values


def explore(
    n=(4, 5, 6, 7, 8),
    d: int = 2,
    samples: int = 1000,
    seed: int = 0,
    *,
    min_out: int = 1,
    max_out: int = 2,
    require_rigid: bool = True,
    require_persistent: bool = True,
    require_proposition_1: bool = False,
    coord_bound: int | None = 10,
    keep: int = 5,
    certify: bool = True,
    chunk: int = 2000,
    progress: bool = False,
    eig_rtol: float | None = None,
    rank_rtol: float | None = None,
    client=None,
    partition_size: int = 10000,
) -> ExploreResult:
    """Search `samples` random directed formations for each n (an int, "4..8", or an iterable)
    in R^d. `coord_bound=None` draws real coordinates (no exact re-check possible). Returns
    counts per n and the `keep` worst accepted cases per n, certified exactly (inside the Rust
    loop) when `certify` and the coordinates are integers (dn <= 48). `progress=True` shows a
    tqdm bar. Counts, seed and tolerances that are out of range raise `ParameterError`.

    `client`: None runs in this process (the Rust loop is parallel over the cores); a
    ``dask.distributed.Client`` (or ``"local"``: an embedded 2-process ``LocalCluster``, closed
    afterwards) splits every n's sample range into partitions of `partition_size` samples, one
    Dask task each; the client sums the counts, re-runs the `keep` worst samples and certifies
    them, so the result equals the in-process one for any number of workers (each sample is
    seeded by (seed, n, index) only).

    >>> from bearingrs.explore import explore
    >>> a = explore(n=4, samples=100, seed=3, keep=2, progress=False)
    >>> b = explore(n=4, samples=100, seed=3, keep=2, chunk=7)     # chunking changes nothing
    >>> [c.sample for c in a.per_n[4].worst] == [c.sample for c in b.per_n[4].worst]
    True
    """
    ns = parse_n_range(n)
    config = {
        "n": ns,
        "d": d,
        "samples": samples,
        "seed": seed,
        "min_out": min_out,
        "max_out": max_out,
        "require_rigid": require_rigid,
        "require_persistent": require_persistent,
        "require_proposition_1": require_proposition_1,
        "coord_bound": coord_bound,
        "keep": keep,
        "eig_rtol": eig_rtol if eig_rtol is not None else _core.DEFAULT_EIG_RTOL,
        "rank_rtol": rank_rtol if rank_rtol is not None else _core.DEFAULT_RTOL,
    }
    options = {
        "min_out": min_out,
        "max_out": max_out,
        "require_rigid": bool(require_rigid),
        "require_persistent": bool(require_persistent),
        "require_proposition_1": bool(require_proposition_1),
        "coord_bound": coord_bound,
        "keep": keep,
        "eig_rtol": eig_rtol,
        "rank_rtol": rank_rtol,
    }
    if client is not None:
        per_n = _explore_distributed(ns, d, seed, samples, options, certify, chunk, client, partition_size, progress)
        return ExploreResult(config=config, per_n=per_n)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=samples * len(ns), unit="formation", desc="explore")
    per_n: dict[int, ExploreStats] = {}
    try:
        for size in ns:
            per_n[size] = _core.explore_formations(
                size,
                d,
                seed,
                samples,
                **options,
                certify=bool(certify),
                chunk=chunk,
                progress=None if bar is None else bar.update,
            )
    finally:
        if bar is not None:
            bar.close()
    return ExploreResult(config=config, per_n=per_n)
