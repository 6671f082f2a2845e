"""`bearingrs localize FILE`: bearing-only network localization from a JSON file
(`bearingrs.localize`).

The file is a JSON object with exactly these keys ("n" optional):

    {"n": 4,
     "edges": [[0, 1], [1, 2], ...],            # measured pairs (m, 2)
     "bearings": [[1.0, 0.0], [0.0, 1.0], ...], # unit bearing of each edge, from i to j (m, d)
     "anchors": [0, 1],                          # nodes with known positions
     "anchor_positions": [[0, 0], [2, 0]]}       # their positions (n_anchors, d)

It prints a summary; `--out FILE` writes the positions as JSON ({"positions": [[...], ...]}) or,
for a name ending in ".npy", as a numpy array; `--json` prints the whole result as JSON.
Exit status 0 when localized, 1 when the network is not localizable, 2 for bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from ._core import BearingrsError, ParameterError

__all__ = ["add_localize_parser", "load_localization_file"]

_KEYS = {"n", "edges", "bearings", "anchors", "anchor_positions"}
_REQUIRED = ("edges", "bearings", "anchors", "anchor_positions")


class _InputError(Exception):
    pass


def load_localization_file(path: str) -> dict:
    """The validated top level of a localization JSON file (see the module docs)."""
    from ._core import FormationError
    from .serialize import read_json

    try:
        data = read_json(path)
    except FormationError as exc:
        raise _InputError(str(exc)) from None
    if not isinstance(data, dict):
        raise _InputError(f"{path}: expected a JSON object with keys {', '.join(_REQUIRED)}")
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        raise _InputError(
            f"{path}: unknown key(s) {', '.join(map(repr, unknown))} (allowed: {', '.join(sorted(_KEYS))})"
        )
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise _InputError(f"{path}: missing key(s) {', '.join(map(repr, missing))}")
    n = data.get("n")
    if n is not None and (isinstance(n, bool) or not isinstance(n, int)):
        raise _InputError(f"{path}: 'n' must be an integer, got {n!r}")
    return data


def _cmd_localize(args) -> int:
    from ._files import atomic_write, atomic_write_text
    from .localization import localize

    try:
        data = load_localization_file(args.file)
        loc = localize(
            data["edges"],
            data["bearings"],
            data["anchors"],
            data["anchor_positions"],
            n=data.get("n"),
            rtol=args.rtol,
            method=args.method,
        )
    except _InputError as exc:
        print(f"bearingrs: error: {exc}", file=sys.stderr)
        return 2
    except ParameterError as exc:  # an option (--rtol, --method), not the file's data
        print(f"bearingrs: error: {exc}", file=sys.stderr)
        return 2
    except BearingrsError as exc:
        print(f"bearingrs: error: {args.file}: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(loc.to_dict(), indent=2))
    else:
        print(loc.summary())
        print(f"  evidence: {loc.decision.describe()}")
    positions = loc.positions
    if not loc.localizable or positions is None:
        return 1
    if args.out:
        out = Path(args.out)
        try:
            if out.suffix == ".npy":
                atomic_write(out, lambda fh: np.save(fh, positions))
            else:
                atomic_write_text(out, json.dumps({"positions": positions.tolist()}))
        except OSError as exc:
            print(f"bearingrs: error: cannot write {out}: {exc.strerror or exc}", file=sys.stderr)
            return 2
        except BearingrsError as exc:
            print(f"bearingrs: error: {exc}", file=sys.stderr)
            return 2
        print(f"wrote {loc.n} positions to {out}", file=sys.stderr)
    return 0


def add_localize_parser(subparsers) -> argparse.ArgumentParser:
    """Register `bearingrs localize` on an argparse subparsers object."""
    p = subparsers.add_parser(
        "localize",
        help="bearing-only network localization from measured bearings and anchors (JSON file)",
        description="Least-squares positions from unit bearings of the edges and the anchors' positions: "
        'a JSON object with "edges", "bearings", "anchors", "anchor_positions" and optionally "n".',
    )
    p.add_argument("file")
    p.add_argument("--out", default=None, help="write the positions to this file (.npy, else JSON)")
    p.add_argument("--json", action="store_true", help="print the whole result as JSON")
    p.add_argument("--rtol", type=float, default=None, help="relative rank tolerance of the decision (default 1e-10)")
    p.add_argument(
        "--method", choices=("auto", "dense", "sparse"), default="auto", help="how localizability is decided"
    )
    p.set_defaults(handler=_cmd_localize)
    return p
