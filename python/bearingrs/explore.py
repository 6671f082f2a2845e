"""Random search for directed formations whose bearing Laplacian has an eigenvalue with negative
real part (counterexamples to the conjecture of the paper's Sec. IV-C), with exact re-checks.

The search runs in the Rust core (`rust/src/explore.rs`), in parallel. Every sample has its own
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
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import _core
from ._core import FormationError
from .exact import ExactCertificate

__all__ = ["ExploreCase", "ExploreResult", "ExploreStats", "add_explore_parser", "explore", "parse_n_range"]


@dataclass(frozen=True)
class ExploreCase:
    """One accepted random formation: positions (n, d), directed edges, its floating-point
    verdict and eigenvalues, and (integer coordinates) its exact certificate."""

    n: int
    d: int
    seed: int
    sample: int
    positions: np.ndarray
    edges: tuple[tuple[int, int], ...]
    min_real_part: float
    verdict: str
    eigenvalues: np.ndarray
    integer_coordinates: bool
    exact: ExactCertificate | None

    def formation(self):
        """The case as a `bearingrs.Formation`."""
        from .formation import Formation

        return Formation(self.positions, list(self.edges))

    def to_dict(self) -> dict:
        pos = self.positions.astype(int).tolist() if self.integer_coordinates else self.positions.tolist()
        return {
            "n": self.n,
            "d": self.d,
            "seed": self.seed,
            "sample": self.sample,
            "positions": pos,
            "edges": [list(e) for e in self.edges],
            "directed": True,
            "min_real_part": self.min_real_part,
            "float_verdict": self.verdict,
            "eigenvalues": [[float(z.real), float(z.imag)] for z in self.eigenvalues],
            "exact": None if self.exact is None else self.exact.to_dict(),
        }


@dataclass
class ExploreStats:
    """Counts for one n: generated = rejected (a filter failed) + ambiguous (a rank decision
    was too close to call, so the filters could not be applied) + accepted; accepted = stable +
    unstable + undecided (floating-point verdicts)."""

    n: int
    generated: int = 0
    rejected: int = 0
    ambiguous: int = 0
    accepted: int = 0
    stable: int = 0
    unstable: int = 0
    undecided: int = 0
    certified_unstable: int = 0
    worst: list[ExploreCase] = field(default_factory=list)


@dataclass
class ExploreResult:
    config: dict
    per_n: dict[int, ExploreStats]

    def summary(self) -> str:
        c = self.config
        req = [name for name, key in (("rigid", "require_rigid"), ("persistent", "require_persistent"),
                                     ("Proposition 1", "require_proposition_1")) if c[key]]
        coords = f"integer coordinates in [-{c['coord_bound']}, {c['coord_bound']}]" if c["coord_bound"] else \
            "real coordinates in [-1, 1)"
        lines = [
            f"explored d = {c['d']}, {c['samples']} samples per n, seed {c['seed']}, out-degree "
            f"{c['min_out']}..{c['max_out']}, {coords}; required: {', '.join(req) or 'nothing'}",
            f"float verdicts with eigenvalue tolerance rtol = {c['eig_rtol']:g} * ||L_B||_inf",
            f"{'n':>3} {'accepted':>9} {'stable':>8} {'unstable':>9} {'undecided':>10} {'certified':>10}  worst min Re",
        ]
        for n, s in sorted(self.per_n.items()):
            worst = f"{s.worst[0].min_real_part:.6f}" if s.worst else "-"
            lines.append(f"{n:>3} {s.accepted:>9} {s.stable:>8} {s.unstable:>9} {s.undecided:>10} "
                         f"{s.certified_unstable:>10}  {worst}")
        lines.append("'certified' = worst cases kept whose instability the exact certificate confirms")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {
            "config": self.config,
            "per_n": {
                str(n): {k: getattr(s, k) for k in ("generated", "rejected", "ambiguous", "accepted", "stable",
                                                     "unstable", "undecided", "certified_unstable")}
                for n, s in sorted(self.per_n.items())
            },
        }

    def save(self, directory) -> list[Path]:
        """Write summary.json and one JSON file per kept case (loadable by `bearingrs analyze`)."""
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        written = [out / "summary.json"]
        written[0].write_text(json.dumps(self.to_dict(), indent=2))
        for n, s in sorted(self.per_n.items()):
            for rank, case in enumerate(s.worst):
                path = out / f"n{n}_worst{rank}_sample{case.sample}.json"
                path.write_text(json.dumps(case.to_dict(), indent=2))
                written.append(path)
        return written


def parse_n_range(text) -> list[int]:
    """"4..8" -> [4, 5, 6, 7, 8]; "5" -> [5]; an int or an iterable of ints passes through.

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
            raise FormationError(f"n must look like '4..8' or '5', got {text!r}") from None
    else:
        values = [int(v) for v in text]
    if not values or min(values) < 2:
        raise FormationError(f"n must be a non-empty range of integers >= 2, got {text!r}")
    return values


def _case(raw: dict, seed: int) -> ExploreCase:
    exact = raw.get("exact")
    return ExploreCase(
        n=raw["n"],
        d=raw["d"],
        seed=seed,
        sample=raw["sample"],
        positions=raw["positions"],
        edges=tuple(tuple(e) for e in raw["edges"]),
        min_real_part=raw["min_real_part"],
        verdict=raw["verdict"],
        eigenvalues=raw["eigenvalues"],
        integer_coordinates=raw["integer_coordinates"],
        exact=None if exact is None else ExactCertificate._from_core(exact),
    )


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
) -> ExploreResult:
    """Search `samples` random directed formations for each n (an int, "4..8", or an iterable)
    in R^d. `coord_bound=None` draws real coordinates (no exact re-check possible). Returns
    counts per n and the `keep` worst accepted cases per n, certified exactly when `certify` and
    the coordinates are integers. `progress=True` shows a tqdm bar.

    >>> from bearingrs.explore import explore
    >>> a = explore(n=4, samples=100, seed=3, keep=2, progress=False)
    >>> b = explore(n=4, samples=100, seed=3, keep=2, chunk=7)     # chunking changes nothing
    >>> [c.sample for c in a.per_n[4].worst] == [c.sample for c in b.per_n[4].worst]
    True
    """
    ns = parse_n_range(n)
    for name, value in (("samples", samples), ("chunk", chunk), ("keep", keep)):
        if int(value) != value or value < (0 if name == "keep" else 1):
            raise FormationError(f"{name} must be a positive integer, got {value!r}")
    if not (0 <= int(seed) < 2**64):
        raise FormationError(f"seed must be in 0..2**64 - 1, got {seed!r}")
    if require_proposition_1 and d != 2:
        raise FormationError(f"Proposition 1 is a statement about R^2; cannot require it with d = {d}")
    config = dict(n=ns, d=d, samples=samples, seed=seed, min_out=min_out, max_out=max_out,
                  require_rigid=require_rigid, require_persistent=require_persistent,
                  require_proposition_1=require_proposition_1, coord_bound=coord_bound, keep=keep,
                  eig_rtol=eig_rtol if eig_rtol is not None else _core.DEFAULT_EIG_RTOL,
                  rank_rtol=rank_rtol if rank_rtol is not None else _core.DEFAULT_RTOL)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=samples * len(ns), unit="formation", desc="explore")
    per_n: dict[int, ExploreStats] = {}
    try:
        for size in ns:
            stats = ExploreStats(n=size)
            worst: list[ExploreCase] = []
            for start in range(0, samples, chunk):
                count = min(chunk, samples - start)
                raw = _core.explore_samples(size, d, int(seed), min_out, max_out, require_rigid, require_persistent,
                                            require_proposition_1, coord_bound, keep, start, count, False,
                                            eig_rtol, rank_rtol)
                for key in ("generated", "rejected", "ambiguous", "accepted", "stable", "unstable", "undecided"):
                    setattr(stats, key, getattr(stats, key) + raw[key])
                worst += [_case(c, int(seed)) for c in raw["worst"]]
                # Same order as the Rust merge: (min real part, sample index).
                worst = sorted(worst, key=lambda c: (c.min_real_part, c.sample))[:keep]
                if bar is not None:
                    bar.update(count)
            if certify and coord_bound is not None:
                worst = [_certified(c) for c in worst]
                stats.certified_unstable = sum(1 for c in worst if c.exact is not None and c.exact.verdict == "unstable")
            stats.worst = worst
            per_n[size] = stats
    finally:
        if bar is not None:
            bar.close()
    return ExploreResult(config=config, per_n=per_n)


def _certified(case: ExploreCase) -> ExploreCase:
    from .exact import certify

    cert = certify(case.positions.astype(int).tolist(), list(case.edges))
    return ExploreCase(**{**case.__dict__, "exact": cert})


# --- command line -------------------------------------------------------------------------

def _cmd_explore(args) -> int:
    try:
        result = explore(
            n=args.n, d=args.d, samples=args.samples, seed=args.seed, min_out=args.min_out, max_out=args.max_out,
            require_rigid=not args.no_rigid, require_persistent=not args.no_persistent,
            require_proposition_1=args.prop1, coord_bound=None if args.real else args.coord_bound,
            keep=args.keep, progress=not args.no_progress and sys.stderr.isatty(), eig_rtol=args.eig_rtol,
        )
    except FormationError as exc:
        print(f"bearingrs: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
    else:
        print(result.summary())
        for n, s in sorted(result.per_n.items()):
            if s.worst:
                c = s.worst[0]
                exact = "" if c.exact is None else f", exact: {c.exact.verdict}"
                print(f"  n={n} worst: sample {c.sample}, min Re = {c.min_real_part:.6f} ({c.verdict}{exact})")
    if args.out:
        written = result.save(args.out)
        print(f"wrote {len(written)} files to {args.out}", file=sys.stderr)
    return 0


def add_explore_parser(subparsers) -> argparse.ArgumentParser:
    """Register `bearingrs explore` on an argparse subparsers object."""
    p = subparsers.add_parser(
        "explore",
        help="search random directed formations for unstable bearing Laplacians",
        description="Random search (parallel, deterministic per seed) for formations whose L_B has an "
                    "eigenvalue with negative real part; the worst cases are certified exactly.",
    )
    p.add_argument("--n", default="4..8", help="agent counts, e.g. 4..8 or 6 (default 4..8)")
    p.add_argument("--d", type=int, default=2, help="dimension (default 2)")
    p.add_argument("--samples", type=int, default=1000, help="random formations per n (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--min-out", type=int, default=1, help="smallest out-degree (default 1)")
    p.add_argument("--max-out", type=int, default=2, help="largest out-degree (default 2)")
    p.add_argument("--no-rigid", action="store_true", help="do not require infinitesimal rigidity")
    p.add_argument("--no-persistent", action="store_true", help="do not require persistence")
    p.add_argument("--prop1", action="store_true", help="require Proposition 1's hypothesis (d = 2)")
    p.add_argument("--coord-bound", type=int, default=10, help="integer coordinates in [-R, R] (default 10)")
    p.add_argument("--real", action="store_true", help="real coordinates in [-1, 1) (no exact re-check)")
    p.add_argument("--keep", type=int, default=5, help="worst cases kept per n (default 5)")
    p.add_argument("--eig-rtol", type=float, default=None, help="relative eigenvalue tolerance (default 1e-7)")
    p.add_argument("--out", default=None, help="directory for summary.json and the worst cases")
    p.add_argument("--json", action="store_true", help="machine-readable summary")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(handler=_cmd_explore)
    return p

