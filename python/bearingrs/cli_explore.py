"""`bearingrs explore`: the command line of the random search (`bearingrs.explore`).

`--scheduler ADDRESS` runs the samples as Dask tasks on that scheduler's cluster
(`--local-cluster`: an embedded 2-process LocalCluster); the result is the same as in-process.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys

from ._core import BearingrsError
from .cli_args import integer_in, nonnegative_int, positive_int
from .explore import explore

#: Largest --coord-bound (the core's limit on integer coordinates).
MAX_COORD_BOUND = 1_000_000

__all__ = ["add_explore_parser"]


def _cmd_explore(args) -> int:
    if args.scheduler and args.local_cluster:
        print("bearingrs: error: give --scheduler or --local-cluster, not both", file=sys.stderr)
        return 2
    with contextlib.ExitStack() as stack:
        client = None
        if args.scheduler:
            from dask.distributed import Client

            client = stack.enter_context(Client(args.scheduler))
        elif args.local_cluster:
            client = "local"
        return _run_explore(args, client)


def _run_explore(args, client) -> int:
    try:
        result = explore(
            n=args.n,
            d=args.d,
            samples=args.samples,
            seed=args.seed,
            min_out=args.min_out,
            max_out=args.max_out,
            require_rigid=not args.no_rigid,
            require_persistent=not args.no_persistent,
            require_proposition_1=args.prop1,
            coord_bound=None if args.real else args.coord_bound,
            keep=args.keep,
            progress=not args.no_progress and sys.stderr.isatty(),
            eig_rtol=args.eig_rtol,
            client=client,
            partition_size=args.partition_size,
        )
    except BearingrsError as exc:
        print(f"bearingrs: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
    else:
        print(result.summary())
        for n, s in sorted(result.per_n.items()):
            worst = s.worst
            if worst:
                c = worst[0]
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
    p.add_argument("--d", type=positive_int, default=2, help="dimension (default 2)")
    p.add_argument("--samples", type=positive_int, default=1000, help="random formations per n (default 1000)")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="random seed (default 0)")
    p.add_argument("--min-out", type=nonnegative_int, default=1, help="smallest out-degree (default 1)")
    p.add_argument("--max-out", type=nonnegative_int, default=2, help="largest out-degree (default 2)")
    p.add_argument("--no-rigid", action="store_true", help="do not require infinitesimal rigidity")
    p.add_argument("--no-persistent", action="store_true", help="do not require persistence")
    p.add_argument("--prop1", action="store_true", help="require Proposition 1's hypothesis (d = 2)")
    p.add_argument(
        "--coord-bound",
        type=integer_in(1, MAX_COORD_BOUND),
        default=10,
        help=f"integer coordinates in [-R, R], R <= {MAX_COORD_BOUND} (default 10)",
    )
    p.add_argument("--real", action="store_true", help="real coordinates in [-1, 1) (no exact re-check)")
    p.add_argument("--keep", type=nonnegative_int, default=5, help="worst cases kept per n (default 5)")
    p.add_argument("--eig-rtol", type=float, default=None, help="relative eigenvalue tolerance (default 1e-7)")
    p.add_argument("--out", default=None, help="directory for summary.json and the worst cases")
    p.add_argument("--json", action="store_true", help="machine-readable summary")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--scheduler", default=None, help="address of a Dask scheduler: run the samples as Dask tasks there")
    p.add_argument("--local-cluster", action="store_true", help="run on an embedded 2-process Dask LocalCluster")
    p.add_argument(
        "--partition-size",
        type=positive_int,
        default=10000,
        help="samples per Dask task (default 10000; results do not depend on it)",
    )
    p.set_defaults(handler=_cmd_explore)
    return p
