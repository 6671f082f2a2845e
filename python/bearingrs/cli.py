"""Command line: `bearingrs paper` (the paper's examples) and `bearingrs analyze FILE`."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import warnings

from . import __version__, examples
from ._core import BearingrsError, ParameterError
from .analysis import AmbiguousRankWarning
from .cli_args import OneLineErrorParser, nonnegative_int, positive_int
from .cli_atlas import add_atlas_parser
from .cli_examples import add_examples_parser
from .cli_explore import add_explore_parser
from .cli_localize import add_localize_parser
from .cli_simulate import add_paper_out_argument, add_simulate_parser
from .formation import Formation, FormationError


class CliError(Exception):
    """A user-facing error: printed without a traceback, exit status 2."""


def _yes_no(flag: bool | None) -> str:
    return {True: "yes", False: "no", None: "n/a"}[flag]


def paper_rows(rtol: float | None = None) -> list[dict]:
    rows = []
    for name in examples.PAPER_FORMATIONS:
        f = examples.paper(name)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", AmbiguousRankWarning)
            a = f.analyze(rtol, stability=True)
        row = {"formation": name, "description": examples.describe(name)}
        row.update(a.to_dict())
        row["proposition_1"] = f.satisfies_proposition_1() if f.d == 2 else None
        row["stable"] = None if a.stability is None else a.stability.stable
        for key in ("rigidity", "laplacian"):
            row[key].pop("singular_values")
        rows.append(row)
    return rows


def format_table(rows: list[dict]) -> str:
    headers = [
        "formation",
        "n",
        "m",
        "rank R_B",
        "rank L_B",
        "dim N(R_B)",
        "dim N(L_B)",
        "rigid",
        "persistent",
        "Prop. 1",
        "stable",
        "min gap",
    ]
    table = []
    for r in rows:
        gaps = [g for g in (r["rigidity"]["gap"], r["laplacian"]["gap"]) if g is not None]
        gap = f"{min(gaps):.1e}" if gaps else "inf"
        table.append(
            [
                r["formation"],
                str(r["n"]),
                str(r["m"]),
                str(r["rigidity_rank"]),
                str(r["laplacian_rank"]),
                str(r["rigidity_nullity"]),
                str(r["laplacian_nullity"]),
                _yes_no(r["infinitesimally_rigid"]) + ("?" if r["ambiguous"] else ""),
                _yes_no(r["persistent"]) + ("?" if r["ambiguous"] else ""),
                _yes_no(r["proposition_1"]),
                {True: "yes", False: "NO", None: "?"}[r.get("stable")],
                gap,
            ]
        )
    widths = [max(len(h), *(len(row[k]) for row in table)) for k, h in enumerate(headers)]
    line = lambda cells: "  ".join(c.rjust(w) if k else c.ljust(w) for k, (c, w) in enumerate(zip(cells, widths)))
    out = [line(headers), line(["-" * w for w in widths])]
    out += [line(row) for row in table]
    return "\n".join(out)


def _write_figures(args) -> None:
    from .cli_simulate import write_paper_figures_for_cli

    if args.json:  # keep stdout pure JSON
        with contextlib.redirect_stdout(sys.stderr):
            write_paper_figures_for_cli(args.out)
    else:
        write_paper_figures_for_cli(args.out)


def _cmd_paper(args) -> int:
    rows = paper_rows(args.rtol)
    if args.json:
        print(json.dumps(rows, indent=2))
        if args.out is not None:
            _write_figures(args)
        return 0
    print("Zhao & Zelazo, CDC 2015: the paper's formations (agents 0-based in the API, 1-based in the paper)")
    print(format_table(rows))
    print(
        "rank cut: sigma > rtol * sigma_max, rtol = "
        f"{rows[0]['rigidity']['rtol']:g}; 'min gap' = smallest kept / largest dropped singular value; "
        "'stable': pdot = -L_B p converges (zero eigenvalue semisimple, others Re > 0)"
    )
    for r in rows:
        print(f"  {r['formation']}: {r['description']}")
    if args.out is not None:
        print()
        _write_figures(args)
    return 0


def load_formation_file(path: str) -> Formation:
    """Read a formation JSON file: {"version": 1, "positions": [[x, y], ...], "edges": [[i, j],
    ...], "directed": true} (`bearingrs.serialize`: `version` and `directed` optional, strict
    keys with a "did you mean" hint, a hint for 1-based edges)."""
    from .serialize import load_json

    try:
        return load_json(path)
    except FormationError as exc:
        message = str(exc)
        if not message.startswith(str(path)):
            message = f"{path}: {message}"
        raise CliError(message) from None


def _cmd_analyze(args) -> int:
    f = load_formation_file(args.file)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", AmbiguousRankWarning)
            a = f.analyze(args.rtol, method=args.method, exact=args.exact, stability=args.stability)
    except BearingrsError as exc:  # a bad option or a request beyond a limit: one line, exit 2
        raise CliError(str(exc)) from None
    prop1 = f.satisfies_proposition_1() if f.d == 2 else None
    if args.json:
        out = a.to_dict()
        out["proposition_1"] = prop1
        print(json.dumps(out, indent=2))
        return 0
    print(a.summary())
    print(f"Proposition 1 hypothesis: {_yes_no(prop1)}")
    return 0


def _load_json_object(path: str) -> dict:
    from .serialize import read_json

    try:
        data = read_json(path)
    except FormationError as exc:
        raise CliError(str(exc)) from None
    if not isinstance(data, dict):
        raise CliError(f"{path}: expected a JSON object")
    return data


def _generic_size(path: str, data: dict, d_option: int | None) -> tuple[int, int]:
    """(n, d) of a `bearingrs generic` file: 'n' (an integer >= 1) and / or 'positions' (an
    (n, d) array of numbers, which also gives d unless --d does); they must agree."""
    from ._validation import as_count, as_positions

    try:
        n = as_count(data["n"], "'n'", 1) if "n" in data else None
        positions = as_positions(data["positions"]) if "positions" in data else None
    except BearingrsError as exc:
        raise CliError(f"{path}: {exc}") from None
    if positions is not None:
        if n is not None and n != positions.shape[0]:
            raise CliError(f"{path}: 'n' = {n} but 'positions' lists {positions.shape[0]} agents")
        n = positions.shape[0]
    if n is None:
        raise CliError(f"{path}: give the number of agents as 'n' (or a 'positions' list)")
    if d_option is not None:
        if positions is not None and positions.shape[1] != d_option:
            raise CliError(f"{path}: --d {d_option} but the positions are in R^{positions.shape[1]}")
        return n, d_option
    return n, positions.shape[1] if positions is not None else 2


def _cmd_generic(args) -> int:
    from .generic import generic_rigidity, random_rank_mod_p

    data = _load_json_object(args.file)
    if "edges" not in data:
        raise CliError(f"{args.file}: missing key 'edges'")
    n, d = _generic_size(args.file, data, args.d)
    from .persistence import generic_persistence
    from .serialize import one_based_hint

    try:
        pebble = generic_rigidity(n, data["edges"], d)
        check = random_rank_mod_p(n, data["edges"], d, seed=args.seed)
        # Generic persistence of the digraph as directed (edge (i, j): agent i measures j).
        gp = generic_persistence(n, data["edges"], d, seed=args.seed)
    except BearingrsError as exc:
        if isinstance(exc, ParameterError) and args.d is not None:  # --d, not the file's data
            raise
        # The file's edges, size or dimension: named with the file, like analyze's file errors.
        raise CliError(f"{args.file}: {exc}{one_based_hint(n, data['edges'])}") from None
    out = {
        "n": n,
        "d": d,
        "generically_rigid": pebble["rigid"],
        "generic_rank": pebble["rank"],
        "rigid_rank": pebble["expected_rank"],
        "components": [list(map(int, c)) for c in pebble["components"]],
        "redundant_edges": [int(k) for k in pebble["redundant_edges"]],
        "modular_rank": check["rank"],
        "modular_failure_probability_bound": check["failure_probability_bound"],
    }
    out.update(
        {
            "generically_persistent": gp.persistent,
            "laplacian_nullity": gp.laplacian_nullity,
            "rigidity_nullity": gp.rigidity_nullity,
            "persistence_defect": gp.defect,
            "defect_agents": gp.defect_agents,
            "persistence_failure_probability_bound": gp.failure_probability_bound,
            "repair": [list(c) for c in gp.repair] if gp.repair is not None else None,
            "repaired_edges": [list(e) for e in gp.repaired_edges] if gp.repaired_edges is not None else None,
        }
    )
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(
        f"n = {n}, d = {d}: generically bearing rigid: {_yes_no(out['generically_rigid'])} "
        f"(pebble game rank {out['generic_rank']} vs dn - d - 1 = {out['rigid_rank']})"
    )
    print(
        f"cross-check: exact rank mod a random prime at a random integer realization = "
        f"{out['modular_rank']} (a too-low rank has probability <= {out['modular_failure_probability_bound']:.2e})"
    )
    print(
        f"rigid components ({len(out['components'])}): "
        + "; ".join("{" + ", ".join(map(str, c)) + "}" for c in out["components"])
    )
    if out["generically_persistent"]:
        print("generically bearing persistent (as a digraph): yes (proved: rank L_B = generic rank R_B)")
    else:
        print(
            f"generically bearing persistent (as a digraph): no; dim Null(L_B) - dim Null(R_B) = "
            f"{out['persistence_defect']} (wrong with probability <= "
            f"{out['persistence_failure_probability_bound']:.2e}); the defect is carried by the "
            f"out-edges of agent(s) {', '.join(map(str, out['defect_agents'])) or '(none found)'}"
        )
        if out["repair"] is None:
            print("repair: not attempted (d n > 256)")
        else:
            steps = "; ".join(
                f"{op} ({i}, {j})" if op == "add" else f"reverse ({i}, {j})" for op, i, j in out["repair"]
            )
            print(f"greedy repair ({len(out['repair'])} change(s), certified persistent afterwards): {steps}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineErrorParser(
        prog="bearingrs",
        description="Bearing rigidity and persistence of multi-agent formations (Zhao & Zelazo, CDC 2015).",
    )
    parser.add_argument("--version", action="version", version=f"bearingrs {__version__}")
    sub = parser.add_subparsers(dest="command", required=False)
    p = sub.add_parser("paper", help="analyse the paper's example formations (the default demo)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--rtol", type=float, default=None, help="relative rank tolerance (default 1e-10)")
    p.set_defaults(handler=_cmd_paper)
    add_paper_out_argument(p)
    a = sub.add_parser("analyze", help="analyse a formation JSON file (positions, edges, optional directed)")
    a.add_argument("file")
    a.add_argument("--json", action="store_true", help="machine-readable output")
    a.add_argument("--rtol", type=float, default=None, help="relative rank tolerance (default 1e-10)")
    a.add_argument(
        "--method",
        choices=("auto", "dense", "sparse"),
        default="auto",
        help="dense SVD, sparse eigenvalue path, or auto by predicted cost (default)",
    )
    a.add_argument(
        "--stability", action="store_true", help="also compute the spectrum of L_B (stability of pdot = -L_B p)"
    )
    a.add_argument(
        "--exact",
        action="store_true",
        help="certify rigidity and persistence exactly, with --stability also stability (rational coordinates, dn <= 48)",
    )
    a.set_defaults(handler=_cmd_analyze)
    add_explore_parser(sub)
    add_simulate_parser(sub)
    add_localize_parser(sub)
    add_examples_parser(sub)
    add_atlas_parser(sub)
    g = sub.add_parser(
        "generic",
        help="generic bearing rigidity (pebble game + modular rank) and generic persistence of a digraph, with a greedy repair",
    )
    g.add_argument("file", help='JSON with "edges" and "n" (or a "positions" list)')
    g.add_argument("--d", type=positive_int, default=None, help="dimension (default: from positions, else 2)")
    g.add_argument("--seed", type=nonnegative_int, default=0, help="seed of the random realization of the cross-check")
    g.add_argument("--json", action="store_true", help="machine-readable output")
    g.set_defaults(handler=_cmd_generic)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv:  # bare `bearingrs`: the paper demo
        argv = ["paper"]
    args = build_parser().parse_args(argv)
    try:
        status = args.handler(args)
        sys.stdout.flush()  # a broken pipe surfaces here rather than at interpreter exit
        return status
    except (CliError, BearingrsError) as exc:
        print(f"bearingrs: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `bearingrs analyze F | head`: the reader left; exit quietly
        _silence_stdout()
        return 1
    except MemoryError as exc:  # an allocation the budgets did not foresee: one line, no traceback
        print(f"bearingrs: error: out of memory{': ' + str(exc) if str(exc) else ''}", file=sys.stderr)
        return 1


def _silence_stdout() -> None:
    """After a broken pipe, point stdout at devnull so the interpreter's final flush does not
    raise again (the recipe of the Python docs, "Note on SIGPIPE")."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # no real stdout (captured): nothing to silence
        pass
