"""`bearingrs simulate FILE ...` and the figures of `bearingrs paper --out DIR`.

Wired into `bearingrs.cli` by `add_simulate_parser(subparsers)` and, for `paper`,
`add_paper_out_argument(parser)` + `write_paper_figures_for_cli(out_dir)`.
"""

from __future__ import annotations

import sys
import zipfile
import zlib
from pathlib import Path

import numpy as np

from ._core import BearingrsError
from .cli_args import nonnegative_int, positive_int

DEFAULT_T_END = 20.0
# At most this many records when --record-every is not given (evenly spread, ends included).
TARGET_RECORDS = 2000


def _cli_error(message: str):
    from .cli import CliError

    return CliError(message)


def load_p0_file(path: str) -> np.ndarray:
    """Initial configuration from .npy, .npz (array 'p0' or 'positions', or the only array),
    .json (a list of rows or {"p0": rows}) or text (.txt/.csv: one agent per line)."""
    file = Path(path)
    if not file.is_file():
        raise _cli_error(f"cannot read {path}: no such file")
    suffix = file.suffix.lower()
    try:
        if suffix == ".npy":
            arr = np.load(file, allow_pickle=False)
        elif suffix == ".npz":
            with np.load(file, allow_pickle=False) as z:
                for key in ("p0", "positions"):
                    if key in z.files:
                        arr = z[key]
                        break
                else:
                    if len(z.files) != 1:
                        raise _cli_error(f"{path}: expected an array named 'p0' or 'positions', found {z.files}")
                    arr = z[z.files[0]]
        elif suffix == ".json":
            from .serialize import read_json

            data = read_json(file)
            if isinstance(data, dict):
                if "p0" not in data:
                    raise _cli_error(f"{path}: expected a list of rows or an object with key 'p0'")
                data = data["p0"]
            arr = data
        else:
            arr = np.loadtxt(file, delimiter="," if suffix == ".csv" else None, ndmin=2)
    except BearingrsError as exc:
        raise _cli_error(f"{path}: {exc}") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise _cli_error(f"cannot read initial configuration {path}: {exc}") from None
    from ._validation import as_positions

    try:
        return as_positions(arr, "the initial configuration")
    except BearingrsError as exc:
        raise _cli_error(f"{path}: {exc}") from None


def random_p0(target, seed: int) -> np.ndarray:
    """The target positions plus independent N(0, s^2) noise per coordinate, s = the RMS
    distance of the target's agents from their centroid (a perturbation as large as the formation)."""
    p = np.asarray(target.positions, dtype=float)
    s = float(np.sqrt(np.mean(np.sum((p - p.mean(axis=0)) ** 2, axis=1)))) or 1.0
    return p + s * np.random.default_rng(seed).standard_normal(p.shape)


def add_simulate_parser(subparsers):
    """Adds the `simulate` sub-command to an argparse sub-parser collection."""
    s = subparsers.add_parser(
        "simulate",
        help="simulate the control law pdot = -L_B p towards a target formation (JSON file)",
        description="Integrates the control law (3) of Zhao & Zelazo (CDC 2015) with RK4 towards the "
        "bearings of the target formation FILE, writes OUT/trajectory.npz (atomically) and the plots "
        "OUT/convergence.png and OUT/trajectory.png, and prints the final control norm and bearing error.",
    )
    s.add_argument("file", help='target formation JSON: {"positions": ..., "edges": ..., "directed": true}')
    src = s.add_mutually_exclusive_group()
    src.add_argument("--p0", metavar="FILE", help="initial configuration (n, d): .npy, .npz, .json, .txt or .csv")
    src.add_argument(
        "--seed",
        type=nonnegative_int,
        default=None,
        help="random initial configuration: target + N(0, s^2) noise, s = formation radius (default seed 0)",
    )
    s.add_argument("--t-end", type=float, default=DEFAULT_T_END, help=f"final time (default {DEFAULT_T_END:g})")
    s.add_argument(
        "--dt",
        type=float,
        default=None,
        help="fixed RK4 step (default: chosen for stability and --rtol); too large a step is refused",
    )
    s.add_argument(
        "--method",
        choices=("rk4", "rk45"),
        default="rk4",
        help="rk4: fixed step with an a-priori error bound (default); rk45: adaptive "
        "Dormand-Prince 5(4), far fewer steps, error estimated (not bounded)",
    )
    s.add_argument("--rtol", type=float, default=1e-6, help="relative accuracy (default 1e-6)")
    s.add_argument(
        "--atol",
        type=float,
        default=None,
        help="rk45 only: absolute tolerance (default rtol x the largest |coordinate| of p0)",
    )
    s.add_argument("--control-tol", type=float, default=None, help="stop once ||L_B p|| <= this")
    s.add_argument(
        "--record-every",
        type=positive_int,
        default=None,
        help=f"record every k-th step (default: at most {TARGET_RECORDS} records, evenly spread)",
    )
    s.add_argument(
        "--t-eval",
        metavar="TIMES",
        default=None,
        help="record exactly at these times: T1,T2,... or START:STOP:COUNT (evenly spaced, both ends included)",
    )
    s.add_argument(
        "--law",
        choices=("linear", "bearing-only", "tracking"),
        default="linear",
        help="linear: pdot_i = -sum_j P_g*_ij (p_i - p_j) (default); bearing-only: pdot_i = -sum_j P_g_ij(t) g*_ij; "
        "tracking (needs --leaders): zero-lag maneuver tracking, pdot_i = -K_i^-1 sum_j P_g*_ij [kp (p_i - p_j) - pdot_j]",
    )
    s.add_argument(
        "--dynamics",
        choices=("single-integrator", "double-integrator"),
        default="single-integrator",
        help="single-integrator: pdot = u (default); double-integrator: pddot = kp u - kv pdot, from rest",
    )
    s.add_argument("--kp", type=float, default=None, help="gain k_p (double-integrator or tracking; default 1)")
    s.add_argument("--kv", type=float, default=None, help="velocity damping k_v (double-integrator; default 2)")
    s.add_argument(
        "--leaders",
        metavar="I,J,...",
        default=None,
        help="comma-separated leader agents: they follow --maneuver (static without it), the others run the law",
    )
    s.add_argument(
        "--maneuver",
        metavar="SPEC",
        action="append",
        default=None,
        help="leader maneuver: translate:VX,VY[,VZ] (constant velocity) or scale:RATE[:CX,CY[,CZ]] (exponential "
        "scaling about a centre, default the leaders' centroid) or scale-linear:RATE[:C...] (s(t) = 1 + RATE t); "
        "give one translate and one scale to combine them",
    )
    s.add_argument(
        "--bearing-noise",
        type=float,
        default=None,
        metavar="SIGMA",
        help="bearing-only law, rk4: measured bearings normalize(g + SIGMA xi), xi standard normal",
    )
    s.add_argument(
        "--noise-seed",
        type=nonnegative_int,
        default=None,
        metavar="N",
        help="seed of the bearing noise (default: --seed, else 0; --seed alone seeds the random p0)",
    )
    s.add_argument(
        "--collision-distance",
        type=float,
        default=None,
        help="bearing-only law: stop with 'collision' when two neighbours come this close (default 1e-9 x radius)",
    )
    s.add_argument("--out", default="bearingrs-simulation", help="output directory (default ./bearingrs-simulation)")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.add_argument("--no-plots", action="store_true", help="write only the trajectory file")
    s.set_defaults(handler=run_simulate)
    return s


def run_simulate(args) -> int:
    """Handler of `bearingrs simulate`. Returns the exit status (130 after Ctrl-C, with the
    partial trajectory written)."""
    from .cli import load_formation_file
    from .simulation import SimulationDiverged, SimulationInterrupted, simulate

    target = load_formation_file(args.file)
    p0 = load_p0_file(args.p0) if args.p0 else random_p0(target, 0 if args.seed is None else args.seed)
    if p0.shape != (target.n, target.d):
        raise _cli_error(
            f"initial configuration has shape {p0.shape}, but the target formation has n = {target.n} agents in "
            f"R^{target.d}: expected ({target.n}, {target.d})"
        )
    if args.method == "rk45":
        if args.dt is not None:
            raise _cli_error("--dt is for --method rk4; rk45 chooses its own steps (use --rtol / --atol)")
        method_options = {"method": "rk45", "atol": args.atol}
    else:
        if args.atol is not None:
            raise _cli_error("--atol is for --method rk45; rk4's accuracy is set by --rtol or --dt")
        method_options = {}
    records = {"record_every": args.record_every} if args.record_every is not None else {"max_records": TARGET_RECORDS}
    if getattr(args, "t_eval", None) is not None:
        from .dense import parse_t_eval

        if args.record_every is not None:
            raise _cli_error("--t-eval sets the record times: give it without --record-every")
        try:
            records = {"t_eval": parse_t_eval(args.t_eval)}
        except BearingrsError as exc:
            raise _cli_error(str(exc)) from None
    law_options = law_options_from_args(args, target.d)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise _cli_error(f"{out} exists and is not a directory: give a directory for the run's files") from None
    except OSError as exc:
        raise _cli_error(f"cannot create output directory {out}: {exc.strerror}") from None
    status = 0
    try:
        traj = simulate(
            target,
            p0,
            args.t_end,
            args.dt,
            rtol=args.rtol,
            control_tol=args.control_tol,
            progress=not args.no_progress,
            **records,
            **method_options,
            **law_options,
        )
    except SimulationInterrupted as exc:
        traj, status = exc.trajectory, 130
        print(f"interrupted at t = {traj.t[-1]:.6g}; writing the trajectory so far", file=sys.stderr)
    except SimulationDiverged as exc:
        traj, status = exc.trajectory, 1
        print(f"bearingrs: {exc}", file=sys.stderr)
    except (BearingrsError, MemoryError) as exc:  # invalid options, records over the memory limit, ...
        partial = getattr(exc, "trajectory", None)
        if partial is None:
            if isinstance(exc, MemoryError) and not isinstance(exc, BearingrsError):
                raise _cli_error(f"out of memory: {exc}") from None
            raise _cli_error(str(exc)) from None
        # Stopped mid-run: write what there is, then fail (the run's stop_reason is "error").
        traj, status = partial, 1
        message = " ".join(str(exc).split()) or type(exc).__name__
        print(f"bearingrs: stopped at t = {traj.t[-1]:.6g}: {message}; writing the trajectory so far", file=sys.stderr)
    if traj.stop_reason == "collision":
        i, j, dist, t = traj.collision
        print(
            f"bearingrs: stopped at t = {traj.t[-1]:.6g}: agents {i} and {j} came within {dist:.3e} of each other "
            f"(near t = {t:.6g}), where the bearing-only law is undefined",
            file=sys.stderr,
        )
        status = 1
    path = traj.save(out / "trajectory.npz")
    written = [path]
    if not args.no_plots:
        written += write_run_plots(traj, out)
    if (
        traj.method == "rk45"
        or traj.stop_reason == "diverged"
        or traj.law != "linear"
        or traj.leaders is not None
        or traj.dynamics != "single-integrator"
    ):
        print(traj.summary())
    else:
        print(
            f"dt = {traj.dt:.6e} ({int(traj.steps[-1])} steps, stop: {traj.stop_reason}; "
            f"largest stable dt {traj.max_stable_dt:.4e}; a-priori relative error bound {traj.error_bound:.1e})"
        )
    print(f"final control norm ||L_B p|| = {traj.final_control_norm:.6e}")
    print(f"final bearing error sum ||P_g*(p_i - p_j)|| = {traj.final_bearing_error:.6e}")
    for p in written:
        print(f"wrote {p}")
    return status


def _numbers(text: str, what: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise _cli_error(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if not all(np.isfinite(values)):
        raise _cli_error(f"{what}: the numbers must be finite, got {text!r}")
    return values


def parse_leaders(text: str) -> list[int]:
    """'0,3' -> [0, 3]."""
    try:
        return [int(v) for v in text.split(",") if v.strip() != ""]
    except ValueError:
        raise _cli_error(f"--leaders: expected comma-separated agent indices like 0,3, got {text!r}") from None


def parse_maneuver(specs: list[str], d: int):
    """--maneuver values ('translate:VX,VY', 'scale:RATE[:CX,CY]', 'scale-linear:RATE[:C]') as one
    `bearingrs.maneuver` object."""
    from . import maneuver

    velocity, rate, kind, center = None, 0.0, "exponential", None
    seen = set()
    for spec in specs:
        name, _, rest = spec.partition(":")
        name = name.strip().lower()
        if name in seen or (name.startswith("scale") and any(s.startswith("scale") for s in seen)):
            raise _cli_error(f"--maneuver: {name} given twice (one translate and one scale at most)")
        seen.add(name)
        if name == "translate":
            velocity = _numbers(rest, "--maneuver translate")
            if len(velocity) != d:
                raise _cli_error(
                    f"--maneuver translate: the velocity needs {d} components (R^{d}), got {len(velocity)}"
                )
        elif name in ("scale", "scale-linear"):
            rate_text, _, center_text = rest.partition(":")
            values = _numbers(rate_text, f"--maneuver {name}")
            if len(values) != 1:
                raise _cli_error(f"--maneuver {name}: expected one rate, like {name}:0.1")
            rate, kind = values[0], "linear" if name == "scale-linear" else "exponential"
            if center_text:
                center = _numbers(center_text, f"--maneuver {name} centre")
                if len(center) != d:
                    raise _cli_error(f"--maneuver {name}: the centre needs {d} components (R^{d}), got {len(center)}")
        else:
            raise _cli_error(
                f"--maneuver: unknown maneuver {spec!r}; use translate:VX,VY, scale:RATE[:CX,CY] or scale-linear:RATE"
            )
    return maneuver.maneuver(velocity, rate, kind=kind, center=center)


def law_options_from_args(args, d: int) -> dict:
    """The `simulate` keywords of --law, --leaders, --maneuver, --bearing-noise, --noise-seed."""
    options: dict = {"law": args.law}
    if args.dynamics != "single-integrator":
        options["dynamics"] = args.dynamics
    for name in ("kp", "kv"):
        if getattr(args, name) is not None:
            options[name] = getattr(args, name)
    if args.leaders is not None:
        options["leaders"] = parse_leaders(args.leaders)
        if args.maneuver:
            options["leader_positions"] = parse_maneuver(args.maneuver, d)
    elif args.maneuver:
        raise _cli_error("--maneuver moves the leaders: give them with --leaders I,J,...")
    if args.bearing_noise is not None:
        options["bearing_noise"] = args.bearing_noise
        seed = args.noise_seed if args.noise_seed is not None else args.seed
        options["seed"] = 0 if seed is None else seed
    elif args.noise_seed is not None:
        raise _cli_error("--noise-seed seeds the bearing noise: give --bearing-noise SIGMA too")
    if args.collision_distance is not None:
        options["collision_distance"] = args.collision_distance
    return options


def write_run_plots(traj, out: Path) -> list[Path]:
    """convergence.png (and trajectory.png when positions are 2-D or 3-D) into `out`."""
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "cairo"):
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from . import plot
    from ._files import save_figure

    paths = []
    a, _ = plot.convergence(traj)
    a.figure.suptitle(
        f"final ||pdot|| = {traj.final_control_norm:.2e}, final bearing error = {traj.final_bearing_error:.2e}",
        fontsize=10,
    )
    save_figure(a.figure, out / "convergence.png", dpi=120)
    plt.close(a.figure)
    paths.append(out / "convergence.png")
    if traj.positions is not None and traj.d in (2, 3):
        ax = plot.trajectory(traj)
        save_figure(ax.figure, out / "trajectory.png", dpi=120)
        plt.close(ax.figure)
        paths.append(out / "trajectory.png")
    return paths


def add_paper_out_argument(parser):
    """Adds `--out DIR` to the `paper` sub-command."""
    parser.add_argument(
        "--out", metavar="DIR", default=None, help="also write the paper's Figs. 1, 4, 5, 6, 7 as PNG files into DIR"
    )
    return parser


def write_paper_figures_for_cli(out_dir) -> int:
    """Writes the paper's figures and prints the summary (final bearing errors of Figs. 6, 7)."""
    from .figures import write_paper_figures

    try:
        result = write_paper_figures(out_dir)
    except OSError as exc:
        raise _cli_error(f"cannot write figures to {out_dir}: {exc.strerror or exc}") from None
    print(result.summary())
    return 0


__all__ = [
    "add_paper_out_argument",
    "add_simulate_parser",
    "law_options_from_args",
    "load_p0_file",
    "parse_leaders",
    "parse_maneuver",
    "random_p0",
    "run_simulate",
    "write_paper_figures_for_cli",
    "write_run_plots",
]
