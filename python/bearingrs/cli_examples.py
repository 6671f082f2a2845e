"""`bearingrs examples --out DIR`: runnable examples of leaders, laws and localization (issue 10),
each writing a PNG figure and returning the numbers it prints.

- `leader_maneuver(d)` -> ``leaders-2d.png`` / ``leaders-3d.png``: an undirected, infinitesimally
  bearing rigid formation (a wheel of 7 agents in R^2, a cube with its face diagonals in R^3)
  with two leaders that first translate with a constant velocity v, then scale the formation by
  `SCALE_FACTOR` about their centroid, then stop. The followers run the linear law (3). Checked
  numbers: during the translation the followers lag behind the moving target
  p_f*(t) = -L_ff^{-1} L_fl p_l(t) by e_ss = -L_ff^{-1}(1 ⊗ v) (`LeaderFollower.tracking_lag`);
  after the leaders stop, the followers converge to the target of the leaders' final positions
  (a translated and scaled copy of the formation).
- `law_comparison()` -> ``laws.png``: the linear law pdot = -L_B p and the bearing-only law
  u_i = -sum_j P_{g_ij(t)} g*_ij from the same initial condition, for the 2-D wheel. Both keep
  the centroid c (undirected target). The bearing-only law also keeps the scale
  s^2 = sum_i |p_i - c|^2 and converges to c0 + s0 / s* (p* - c*); the linear law converges to
  the orthogonal projection of p0 onto Null(L_B) = span{1 ⊗ I_d, p*}, c0 + alpha (p* - c*) with
  alpha = <p0 - c0, p* - c*> / |p* - c*|^2 (the scale shrinks). Both limits are checked.
- `noisy_localization(n)` -> ``localization.png``: `bearingrs.localize` on the undirected
  8-nearest-neighbour graph of n random points (unit density in a square) with `ANCHORS` random
  anchors, from bearings normalize(g_ij + sigma xi) (xi standard normal, seeded) at several noise
  levels sigma. Checked numbers: exact recovery at sigma = 0, and an RMS position error (in units
  of the median edge length) that grows about linearly with sigma.

>>> import matplotlib; matplotlib.use("Agg")
>>> import tempfile
>>> from bearingrs.cli_examples import law_comparison
>>> with tempfile.TemporaryDirectory() as d:
...     r = law_comparison(d, t_end=20.0)
...     r.path.name
'laws.png'
>>> r.numbers["bearing-only scale drift"] < 1e-6 and r.numbers["linear scale ratio"] < 1.0
True
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._core import ParameterError
from ._files import save_figure
from .cli_args import positive_int
from .formation import Formation
from .simulation import simulate

__all__ = [
    "ANCHORS",
    "NOISE_LEVELS",
    "SCALE_FACTOR",
    "ExampleResult",
    "add_examples_parser",
    "example_formation",
    "law_comparison",
    "leader_maneuver",
    "noisy_localization",
    "write_examples",
]

SCALE_FACTOR = 1.5
ANCHORS = 10
NOISE_LEVELS = (0.0, 1e-3, 3e-3, 1e-2, 3e-2, 1e-1)
EXAMPLES = ("leaders", "laws", "localization")


@dataclass(frozen=True)
class ExampleResult:
    """One example: its figure, the numbers behind it and a printable summary."""

    name: str
    path: Path
    numbers: dict[str, float]
    lines: list[str] = field(default_factory=list)

    def summary(self) -> str:
        return "\n".join([f"{self.name}: wrote {self.path}", *("  " + s for s in self.lines)])


def _agg():
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "cairo"):
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _out_dir(out) -> Path:
    path = Path(out)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ParameterError(f"cannot create the output directory {path}: {exc.strerror or exc}") from None
    return path


def example_formation(d: int) -> tuple[Formation, list[int]]:
    """The examples' undirected, infinitesimally bearing rigid formation and its two leaders:
    d = 2, a wheel (a regular hexagon of radius 2 with its centre, ring and spoke edges, agent 6
    the centre), leaders 0 and 3 (opposite rim agents); d = 3, the cube [-1, 1]^3 with its 12
    edges and one diagonal per face, leaders 0 and 7 (opposite corners).

    >>> from bearingrs.cli_examples import example_formation
    >>> f, leaders = example_formation(3)
    >>> f.n, f.d, leaders, f.analyze().infinitesimally_rigid
    (8, 3, [0, 7], True)
    """
    if d == 2:
        ang = np.arange(6) * np.pi / 3
        p = np.vstack([2.0 * np.c_[np.cos(ang), np.sin(ang)], [[0.0, 0.0]]])
        pairs = [(i, (i + 1) % 6) for i in range(6)] + [(i, 6) for i in range(6)]
        return Formation.undirected(p, pairs), [0, 3]
    if d == 3:
        p = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])
        pairs = [(i, j) for i in range(8) for j in range(i + 1, 8) if np.abs(p[i] - p[j]).sum() == 2.0]
        pairs += [(0, 3), (4, 7), (0, 5), (2, 7), (0, 6), (1, 7)]  # one diagonal per face
        return Formation.undirected(p, pairs), [0, 7]
    raise ParameterError(f"the leader example is in R^2 or R^3: d must be 2 or 3, got {d!r}")


def _leader_path(p_l0: np.ndarray, v: np.ndarray, t1: float, t2: float, factor: float):
    """Translate with v on [0, t1], scale linearly by `factor` about the leaders' centroid on
    [t1, t2], then hold."""
    c1 = p_l0.mean(axis=0) + v * t1

    def path(t: float) -> np.ndarray:
        if t <= t1:
            return p_l0 + v * t
        s = 1.0 + (factor - 1.0) * min(t - t1, t2 - t1) / (t2 - t1)
        return c1 + s * (p_l0 + v * t1 - c1)

    return path


def leader_maneuver(out, d: int = 2, *, settle: float = 12.0) -> ExampleResult:
    """Leaders translating, then scaling, then holding; the followers run the linear law (module
    docs). Writes ``leaders-{d}d.png``. `settle` sets each phase's length in units of the slowest
    follower time constant 1 / min Re(eig L_ff).

    Numbers: "lag error" = max |(p_f - p_f*)(t1) - e_ss| / max |e_ss| at the end t1 of the
    translation, "final error" = max |p(t_end) - target(p_l(t_end))| / (radius of the target),
    "final bearing error".
    """
    if not (isinstance(settle, (int, float)) and math.isfinite(settle) and settle > 0):
        raise ParameterError(f"settle must be a positive number, got {settle!r}")
    f, leaders = example_formation(d)
    lf = f.with_leaders(leaders)
    lam = float(lf.stability().min_real_part)
    tau = 1.0 / lam
    v = np.array([1.0, 0.5, 0.25][:d])
    t1 = settle * tau
    t2 = t1 + 0.5 * settle * tau
    t_end = t2 + settle * tau
    p_l0 = f.positions[leaders]
    path = _leader_path(p_l0, v, t1, t2, SCALE_FACTOR)
    rng = np.random.default_rng(10 + d)
    p0 = f.positions + 0.3 * rng.standard_normal(f.positions.shape)
    traj = simulate(f, p0, t_end, leaders=leaders, leader_positions=path, max_records=2000)
    followers = lf.followers
    # the lag at the last record of the translation phase
    k1 = int(np.searchsorted(traj.t, t1, side="right")) - 1
    lag_pred = lf.tracking_lag(v)
    lag_meas = traj.positions[k1][followers] - lf.target(path(float(traj.t[k1])))[followers]
    lag_error = float(np.abs(lag_meas - lag_pred).max() / np.abs(lag_pred).max())
    final_target = lf.target(path(t_end))
    radius = float(np.linalg.norm(final_target - final_target.mean(axis=0), axis=1).max())
    final_error = float(np.abs(traj.final_positions - final_target).max() / radius)
    err_t = np.array([np.abs(p - lf.target(path(float(t)))).max() for t, p in zip(traj.t, traj.positions)])

    plt = _agg()
    from . import plot

    fig = plt.figure(figsize=(10, 4.2), layout="constrained")
    ax = fig.add_subplot(1, 2, 1, projection="3d" if d == 3 else None)
    plot.trajectory(traj, ax)
    ax.set_title(f"leaders {leaders}: translate, scale x{SCALE_FACTOR:g}, hold")
    ax2 = fig.add_subplot(1, 2, 2)
    ax2.semilogy(traj.t, np.maximum(err_t, 1e-16), color="C0", label=r"$\max|p(t) - p^*(p_l(t))|$")
    ax2.axhline(np.abs(lag_pred).max(), color="C1", ls="--", label=r"$\max|L_{ff}^{-1}(1\otimes v)|$ (predicted lag)")
    for tt in (t1, t2):
        ax2.axvline(tt, color="0.6", lw=0.8)
    ax2.set_xlabel("t")
    ax2.set_ylabel("error vs the moving target")
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=8)
    fig.suptitle(f"Leader-follower maneuver in R^{d} (linear law (3))", fontsize=11)
    path_png = _out_dir(out) / f"leaders-{d}d.png"
    save_figure(fig, path_png, dpi=120)
    plt.close(fig)
    numbers = {
        "lag error": lag_error,
        "final error": final_error,
        "final bearing error": traj.final_bearing_error,
        "predicted lag": float(np.abs(lag_pred).max()),
        "min Re eig L_ff": lam,
    }
    lines = [
        f"n = {f.n}, leaders {leaders}, v = {v.tolist()}, phases: translate [0, {t1:.3g}], "
        f"scale x{SCALE_FACTOR:g} [{t1:.3g}, {t2:.3g}], hold to {t_end:.3g} (min Re eig L_ff = {lam:.3g})",
        f"lag at t = {traj.t[k1]:.4g}: max |e_ss| = {numbers['predicted lag']:.4g}, "
        f"measured vs -L_ff^-1 (1 x v): relative difference {lag_error:.2e}",
        f"final error vs the target of the leaders' final positions: {final_error:.2e} x radius; "
        f"final bearing error {traj.final_bearing_error:.2e}",
    ]
    return ExampleResult(f"leaders-{d}d", path_png, numbers, lines)


def _centroid_scale(p: np.ndarray) -> tuple[np.ndarray, float]:
    c = p.mean(axis=0)
    return c, float(((p - c) ** 2).sum())


def law_comparison(out, *, t_end: float = 30.0, seed: int = 3) -> ExampleResult:
    """The linear and the bearing-only law side by side (module docs). Writes ``laws.png``.

    Numbers: "<law> limit error" = max |p(t_end) - predicted limit| / radius, "<law> centroid
    drift" = max |c(t) - c(0)| / radius over the records, "bearing-only scale drift" =
    max |s^2(t) / s^2(0) - 1|, "linear scale ratio" = s^2(t_end) / s^2(0), final bearing errors.
    """
    if not (isinstance(t_end, (int, float)) and math.isfinite(t_end) and t_end > 0):
        raise ParameterError(f"t_end must be a positive number, got {t_end!r}")
    f, _ = example_formation(2)
    rng = np.random.default_rng(seed)
    p0 = f.positions + 0.8 * rng.standard_normal(f.positions.shape)
    c0, s0 = _centroid_scale(p0)
    cs, ss = _centroid_scale(f.positions)
    q = f.positions - cs
    limits = {
        "bearing-only": c0 + math.sqrt(s0 / ss) * q,
        "linear": c0 + float(((p0 - c0) * q).sum() / (q * q).sum()) * q,
    }
    radius = math.sqrt(s0 / f.n)
    runs = {law: simulate(f, p0, t_end, law=law) for law in ("linear", "bearing-only")}
    numbers: dict[str, float] = {}
    series = {}
    for law, traj in runs.items():
        cent = np.array([_centroid_scale(p)[0] for p in traj.positions])
        scale = np.array([_centroid_scale(p)[1] for p in traj.positions]) / s0
        series[law] = scale
        numbers[f"{law} limit error"] = float(np.abs(traj.final_positions - limits[law]).max() / radius)
        numbers[f"{law} centroid drift"] = float(np.abs(cent - c0).max() / radius)
        numbers[f"{law} final bearing error"] = traj.final_bearing_error
    numbers["bearing-only scale drift"] = float(np.abs(series["bearing-only"] - 1.0).max())
    numbers["linear scale ratio"] = float(series["linear"][-1])

    plt = _agg()
    from . import plot

    fig, axes = plt.subplots(2, 2, figsize=(9, 8), layout="constrained")
    for ax, (law, traj) in zip(axes[0], runs.items()):
        plot.trajectory(traj, ax)
        ax.set_title(f"{law} law")
    for law, traj in runs.items():
        axes[1, 0].semilogy(traj.t, np.maximum(traj.bearing_error, 1e-16), label=law)
        axes[1, 1].plot(traj.t, series[law], label=law)
    axes[1, 0].set_ylabel(r"bearing error $\sum\|P_{g^*_{ij}}(p_i - p_j)\|$")
    axes[1, 1].set_ylabel(r"scale $\sum_i |p_i - c|^2$ / its value at t = 0")
    for ax in axes[1]:
        ax.set_xlabel("t")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Linear law (3) vs bearing-only law, same target and initial condition", fontsize=11)
    path_png = _out_dir(out) / "laws.png"
    save_figure(fig, path_png, dpi=120)
    plt.close(fig)
    lines = [
        f"wheel of {f.n} agents, t_end = {t_end:g}, p0 = target + 0.8 N(0, 1) (seed {seed})",
        *(
            f"{law:>12}: final bearing error {numbers[f'{law} final bearing error']:.2e}, limit vs closed form "
            f"{numbers[f'{law} limit error']:.2e} x radius, centroid drift {numbers[f'{law} centroid drift']:.1e}"
            for law in runs
        ),
        f"scale sum |p_i - c|^2: bearing-only keeps it (max relative drift {numbers['bearing-only scale drift']:.1e}); "
        f"the linear law ends at {numbers['linear scale ratio']:.3f} x its initial value",
    ]
    return ExampleResult("laws", path_png, numbers, lines)


def _knn_pairs(p: np.ndarray, k: int) -> np.ndarray:
    from scipy.spatial import cKDTree

    _, idx = cKDTree(p).query(p, k=k + 1)
    pairs = np.sort(np.column_stack([np.repeat(np.arange(len(p)), k), idx[:, 1:].ravel()]), axis=1)
    return np.unique(pairs, axis=0).astype(np.int64)


def noisy_localization(out, n: int = 10_000, *, noise_levels=NOISE_LEVELS, seed: int = 0) -> ExampleResult:
    """Localization of an n-node network from noisy bearings (module docs). Writes
    ``localization.png``.

    Numbers: "rms error sigma=<s>" (RMS error of the non-anchor positions / median edge length),
    "slope" (log-log slope of the RMS error against sigma over the positive noise levels),
    "seconds" (the slowest `localize` call).
    """
    from .localization import localize

    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2 * ANCHORS:
        raise ParameterError(f"n must be an integer >= {2 * ANCHORS}, got {n!r}")
    sigmas = [float(s) for s in noise_levels]
    if not sigmas or any(not math.isfinite(s) or s < 0 for s in sigmas):
        raise ParameterError(f"noise_levels must be finite numbers >= 0, got {noise_levels!r}")
    n = int(n)
    rng = np.random.default_rng(seed)
    p = rng.uniform(0.0, math.sqrt(n), size=(n, 2))
    pairs = _knn_pairs(p, 8)
    anchors = rng.choice(n, size=ANCHORS, replace=False)
    free = np.setdiff1d(np.arange(n), anchors)
    e = p[pairs[:, 1]] - p[pairs[:, 0]]
    length = float(np.median(np.linalg.norm(e, axis=1)))
    g = e / np.linalg.norm(e, axis=1, keepdims=True)
    rms, seconds, estimates = [], 0.0, {}
    for s in sigmas:
        noisy = g + s * rng.standard_normal(g.shape)
        noisy /= np.linalg.norm(noisy, axis=1, keepdims=True)
        t0 = time.perf_counter()
        loc = localize(pairs, noisy, anchors, p[anchors], n=n)
        seconds = max(seconds, time.perf_counter() - t0)
        if not loc.localizable:
            raise ParameterError(f"the example network is not localizable: {loc.decision.describe()}")
        err = loc.positions[free] - p[free]
        rms.append(float(np.sqrt((err**2).sum(axis=1).mean()) / length))
        estimates[s] = loc.positions
    positive = [(s, r) for s, r in zip(sigmas, rms) if s > 0 and r > 0]
    slope = (
        float(np.polyfit(np.log([s for s, _ in positive]), np.log([r for _, r in positive]), 1)[0])
        if len(positive) >= 2
        else math.nan
    )

    plt = _agg()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4.4), layout="constrained")
    ax1.loglog([s for s, _ in positive], [r for _, r in positive], "o-", color="C0", label="RMS error")
    if positive:
        s_ref, r_ref = positive[0]
        ax1.loglog(
            [s for s, _ in positive], [r_ref * s / s_ref for s, _ in positive], "--", color="0.5", label="slope 1"
        )
    ax1.set_xlabel(r"bearing noise $\sigma$")
    ax1.set_ylabel("RMS position error / median edge length")
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend(fontsize=8)
    ax1.set_title(f"n = {n}, {len(pairs)} measured pairs, {ANCHORS} anchors")
    show = sorted(s for s in sigmas if s > 0)
    s_show = show[len(show) // 2] if show else sigmas[0]
    est = estimates[s_show]
    err = np.linalg.norm(est - p, axis=1) / length
    sc = ax2.scatter(est[:, 0], est[:, 1], c=err, s=2, cmap="viridis")
    ax2.scatter(p[anchors, 0], p[anchors, 1], marker="*", s=160, c="crimson", edgecolors="black", label="anchors")
    fig.colorbar(sc, ax=ax2, label="position error / median edge length")
    ax2.set_aspect("equal")
    ax2.legend(fontsize=8, loc="upper right")
    ax2.set_title(rf"estimate at $\sigma$ = {s_show:g}")
    path_png = _out_dir(out) / "localization.png"
    save_figure(fig, path_png, dpi=120)
    plt.close(fig)
    numbers = {f"rms error sigma={s:g}": r for s, r in zip(sigmas, rms)}
    numbers.update(slope=slope, seconds=seconds)
    lines = [
        f"n = {n} random points (unit density), 8-NN graph with {len(pairs)} pairs, {ANCHORS} anchors; "
        f"slowest localize() {seconds:.2f} s",
        "RMS error / median edge length: " + ", ".join(f"sigma {s:g}: {r:.2e}" for s, r in zip(sigmas, rms)),
        f"log-log slope of the error against sigma: {slope:.2f} (1 = linear in the noise)",
    ]
    return ExampleResult("localization", path_png, numbers, lines)


def write_examples(out, which=EXAMPLES, *, n: int = 10_000) -> list[ExampleResult]:
    """Runs the examples named in `which` ("leaders" = R^2 and R^3, "laws", "localization" with
    n nodes) into the directory `out`."""
    unknown = sorted(set(which) - set(EXAMPLES))
    if unknown:
        raise ParameterError(f"unknown example(s) {', '.join(unknown)}; choose from {', '.join(EXAMPLES)}")
    results = []
    if "leaders" in which:
        results += [leader_maneuver(out, 2), leader_maneuver(out, 3)]
    if "laws" in which:
        results.append(law_comparison(out))
    if "localization" in which:
        results.append(noisy_localization(out, n))
    return results


def _cmd_examples(args) -> int:
    which = tuple(w.strip() for w in args.only.split(",") if w.strip()) if args.only else EXAMPLES
    for r in write_examples(args.out, which, n=args.n):
        print(r.summary(), flush=True)
    return 0


def add_examples_parser(subparsers) -> argparse.ArgumentParser:
    """Register `bearingrs examples` on an argparse subparsers object."""
    p = subparsers.add_parser(
        "examples",
        help="leader-follower maneuvers (R^2, R^3), linear vs bearing-only law, noisy localization: PNGs + numbers",
        description=(__doc__ or "").split("\n\n")[0],
    )
    p.add_argument("--out", metavar="DIR", default="bearingrs-examples", help="directory for the PNG files")
    p.add_argument("--only", default=None, help=f"comma-separated subset of {','.join(EXAMPLES)}")
    p.add_argument("--n", type=positive_int, default=10_000, help="nodes of the localization example (default 10000)")
    p.set_defaults(handler=_cmd_examples)
    return p


if __name__ == "__main__":  # pragma: no cover
    sys.exit(_cmd_examples(argparse.Namespace(out="bearingrs-examples", only=None, n=10_000)))
