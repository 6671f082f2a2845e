"""`bearingrs atlas --n N --d D [--out DIR.parquet | FILE.csv] [--scheduler ADDRESS]`: the
digraph atlas (`bearingrs.atlas`) with its summary table (counts by m: classes, rigid,
persistent, both, Proposition 1's out-degree <= 2, and rigid classes with out-degree <= 2 that are
not persistent), printed and plotted.

`--out DIR` (any name not ending in .csv / .csv.gz, e.g. `atlas_n6_d2.parquet`) writes a Parquet
dataset directory with one file per partition, each as soon as it is computed
(`bearingrs.write_atlas`); rerunning the same command resumes an interrupted run. The summary is
then also written into the directory (`_summary.txt`, `_summary.png`: names starting with "_"
are ignored by Parquet readers). `--out FILE.csv[.gz]` writes the whole table as CSV.
`--plot FILE.png` saves the summary plot anywhere. `--scheduler` runs on an existing Dask
scheduler, `--synchronous` in this process; the default is an embedded 2-process LocalCluster.
A progress bar (tqdm, on stderr) shows the classes done; `--no-progress` hides it.
Exit status 0, or 2 for bad input.
"""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path

from ._core import BearingrsError
from ._files import atomic_write, atomic_write_text
from .cli_args import positive_int

__all__ = ["add_atlas_parser"]


def _cmd_atlas(args) -> int:
    from .digraph_atlas import (
        DEFAULT_PARTITION_SIZE,
        atlas,
        atlas_summary,
        plot_atlas_summary,
        read_atlas,
        write_atlas,
    )

    if args.scheduler and args.synchronous:
        raise BearingrsError("give --scheduler or --synchronous, not both")
    size = args.partition_size or DEFAULT_PARTITION_SIZE
    out = str(args.out) if args.out else None
    as_csv = out is not None and (out.endswith(".csv") or out.endswith(".csv.gz"))
    progress = not args.no_progress
    with contextlib.ExitStack() as stack:
        if args.scheduler:
            from dask.distributed import Client

            client = stack.enter_context(Client(args.scheduler))
        else:
            client = "synchronous" if args.synchronous else None
        if out is not None and not as_csv:
            info = write_atlas(args.n, args.d, out, client=client, partition_size=size, progress=progress)
            table = read_atlas(out, edges=False)
            note = (
                f"Parquet dataset {info['path']}: {info['partitions']} partitions "
                f"({info['written']} written now, {info['skipped']} already there)"
            )
        else:
            table = atlas(args.n, args.d, client=client, partition_size=size, progress=progress)
            note = None
    summary = atlas_summary(table)
    head = f"digraphs on n = {args.n} agents in R^{args.d}, up to isomorphism: {len(table)} classes"
    print(head)
    print(summary.to_string())
    plots = [Path(args.plot)] if args.plot else []
    if note is not None:
        atomic_write_text(Path(out, "_summary.txt"), head + "\n" + summary.to_string() + "\n")
        plots.append(Path(out, "_summary.png"))
        print(note)
    elif as_csv:
        compression = "gzip" if out.endswith(".gz") else None
        atomic_write(out, lambda fh: table.to_csv(fh, index=False, compression=compression))
        print(f"table written to {out}")
    for p in plots:
        plot_atlas_summary(summary, p, title=f"digraph atlas, n = {args.n}, R^{args.d}")
        print(f"summary plot written to {p}")
    return 0


def add_atlas_parser(subparsers) -> argparse.ArgumentParser:
    """Register `bearingrs atlas` on an argparse subparsers object."""
    p = subparsers.add_parser(
        "atlas",
        help="generic rigidity and persistence of every digraph on n <= 6 agents (on Dask)",
    )
    p.add_argument("--n", type=positive_int, required=True, help="number of agents (2..6)")
    p.add_argument("--d", type=positive_int, default=2, help="dimension (default 2)")
    p.add_argument(
        "--out",
        default=None,
        help="a Parquet dataset directory (resumable; e.g. atlas.parquet) or a .csv / .csv.gz file",
    )
    p.add_argument("--plot", default=None, help="save the summary plot (e.g. summary.png)")
    p.add_argument("--partition-size", type=positive_int, default=None, help="classes per partition (default 16384)")
    p.add_argument("--scheduler", default=None, help="address of a Dask scheduler (default: a local cluster)")
    p.add_argument("--synchronous", action="store_true", help="compute in this process (no Dask)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(handler=_cmd_atlas)
    return p
