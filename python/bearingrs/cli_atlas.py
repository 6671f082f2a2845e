"""`bearingrs atlas --n N --d D [--out FILE] [--scheduler ADDRESS]`: the digraph atlas
(`bearingrs.atlas`) with its summary table (counts by m: classes, rigid, persistent, both,
Proposition 1's out-degree <= 2, and rigid classes with out-degree <= 2 that are not persistent).

`--out` writes the table (.csv, .csv.gz, or .parquet when pyarrow is installed); `--scheduler`
runs on an existing Dask scheduler, `--synchronous` in this process; the default is an embedded
2-process LocalCluster. Exit status 0, or 2 for bad input.
"""

from __future__ import annotations

import argparse

from ._core import BearingrsError
from .cli_args import positive_int

__all__ = ["add_atlas_parser"]


def _cmd_atlas(args) -> int:
    from .digraph_atlas import atlas, atlas_summary

    if args.scheduler and args.synchronous:
        raise BearingrsError("give --scheduler or --synchronous, not both")
    if args.scheduler:
        from dask.distributed import Client

        with Client(args.scheduler) as client:
            table = atlas(args.n, args.d, client=client)
    else:
        table = atlas(args.n, args.d, client="synchronous" if args.synchronous else None)
    summary = atlas_summary(table)
    print(f"digraphs on n = {args.n} agents in R^{args.d}, up to isomorphism: {len(table)} classes")
    print(summary.to_string())
    if args.out:
        from ._files import atomic_write

        out = str(args.out)
        if out.endswith(".parquet"):
            try:
                flat = table.assign(edges=table.edges.map(lambda e: [list(x) for x in e]))
                atomic_write(out, lambda fh: flat.to_parquet(fh))
            except ImportError as exc:
                raise BearingrsError(f"writing {out} needs pyarrow: {exc}") from None
        else:
            compression = "gzip" if out.endswith(".gz") else None
            atomic_write(out, lambda fh: table.to_csv(fh, index=False, compression=compression))
        print(f"table written to {out}")
    return 0


def add_atlas_parser(subparsers) -> argparse.ArgumentParser:
    """Register `bearingrs atlas` on an argparse subparsers object."""
    p = subparsers.add_parser(
        "atlas",
        help="generic rigidity and persistence of every digraph on n <= 5 agents (on Dask)",
    )
    p.add_argument("--n", type=positive_int, required=True, help="number of agents (2..5)")
    p.add_argument("--d", type=positive_int, default=2, help="dimension (default 2)")
    p.add_argument("--out", default=None, help="write the table (.csv, .csv.gz or .parquet)")
    p.add_argument("--scheduler", default=None, help="address of a Dask scheduler (default: a local cluster)")
    p.add_argument("--synchronous", action="store_true", help="compute in this process (no Dask)")
    p.set_defaults(handler=_cmd_atlas)
    return p
