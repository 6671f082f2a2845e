"""Simulation of the control law (3)/(4) and the predicted final formation.

The control law of the paper, pdot_i = -sum_{j in N_i} P_{g*_ij}(p_i - p_j) (eq. (3)), is the
linear system pdot = -L_B p (eq. (4)), with the bearings g* taken from the *target* formation.
`simulate` integrates it in the Rust core (matrix-free L_B, no Python in the loop, GIL released);
`final_formation` predicts lim p(t) without simulating. Two integrators:

- ``method="rk4"`` (the default): fixed-step RK4 with an a-priori error bound, described below.
  It stays the default because (i) its error bound is rigorous for undirected formations, and
  (ii) its steps lie inside RK4's stability half-disk, so errors in the fast modes are damped and
  ||pdot|| = ||L_B p|| is followed all the way down to rounding -- the decay the paper's Figs. 6
  and 7 show, and what `control_tol` stopping relies on.
- ``method="rk45"`` (``"RK45"`` is accepted too): adaptive Dormand–Prince 5(4), the method of
  scipy's ``solve_ivp(method="RK45")`` (its default) and MATLAB's ``ode45``, with the usual error
  control ||err / (atol + rtol max(|p|, |p_new|))||_rms <= 1 per step, a PI step-size controller
  and a first step capped by a stability bound. It takes a few dozen steps where RK4's a-priori
  step needs hundreds: use it to get p(t) at a given accuracy fast (large formations). Its
  accuracy is controlled through an *estimate* of each step's local error: there is no bound on
  the global error (`error_bound` is NaN); the trajectory reports `error_estimate`, the sum of
  the local error estimates relative to ||p0||, which is the global error only if errors neither
  grow nor decay after they are made (an estimate, not a bound). Quantities that tend to zero are
  resolved only to the tolerance: once the formation has converged, the steps sit at the
  stability limit and ||pdot|| levels off near atol * ||L_B|| instead of decaying further.

RK4 step size (`dt=None`): the core picks dt = t_end / N, the largest such step that is

- stable: dt <= 2.5 / rho_bound, where 2.5 is the radius of a left half-disk proven (in the Rust
  tests) to lie inside RK4's stability region and rho_bound >= rho(L_B) is a block-Gershgorin
  bound (max over agents of ||sum_j P_ij|| + out-degree, or the same with in-degrees);
- accurate: N * phi(dt * nu) <= rtol, with phi(x) = sum_{k>=5} x^k/k! the remainder of RK4's Taylor
  polynomial and nu >= ||L_B||_2 a block Schur-test bound. This bounds the relative error
  ||p_N - p(t_end)|| / ||p0|| rigorously for undirected formations; for directed ones it is an
  estimate that transient growth of exp(-t L_B) can exceed (reported as `error_bound`).

An explicit `dt` above the stability limit is rejected with the largest safe step in the message.

>>> import bearingrs as br
>>> from bearingrs.simulation import simulate
>>> f = br.examples.paper("fig4a")
>>> p0 = [[-1.5, 0.5], [0.5, 1.5], [1.8, -0.4], [-0.6, -1.6]]
>>> traj = simulate(f, p0, t_end=60.0)                     # fixed-step RK4 (default)
>>> bool(traj.bearing_error[-1] < 1e-6), bool(traj.error_bound <= 1e-6), int(traj.steps[-1]) > 1000
(True, True, True)
>>> fast = simulate(f, p0, t_end=8.0, method="rk45", rtol=1e-8)   # adaptive Dormand-Prince
>>> int(fast.steps[-1]) < 100, bool(np.abs(fast.final_positions - simulate(f, p0, 8.0).final_positions).max() < 1e-6)
(True, True)
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import _core
from ._core import FormationError, NumericalError
from ._validation import as_positions

__all__ = [
    "FinalFormation",
    "NoFinalFormationError",
    "SimulationDiverged",
    "SimulationInterrupted",
    "Trajectory",
    "final_formation",
    "simulate",
]

DEFAULT_SIM_RTOL: float = _core.DEFAULT_SIM_RTOL
RK4_HALF_DISK_RADIUS: float = _core.RK4_HALF_DISK_RADIUS
DP5_HALF_DISK_RADIUS: float = _core.DP5_HALF_DISK_RADIUS
METHODS = ("rk45", "rk4")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _core_of(target) -> "_core.CoreFormation":
    """The Rust formation behind a `Formation` (or a `CoreFormation` itself)."""
    if isinstance(target, _core.CoreFormation):
        return target
    core = getattr(target, "_core", None)
    if isinstance(core, _core.CoreFormation):
        return core
    raise FormationError(
        f"target must be a bearingrs.Formation, got {type(target).__name__}"
    )


def _is_undirected(target) -> bool:
    return bool(getattr(target, "is_undirected", False))


def _positive_int(value, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise FormationError(f"{what} must be a positive integer, got {value!r}")
    if value < 1:
        raise FormationError(f"{what} must be >= 1, got {value}")
    return int(value)


def _finite_float(value, what: str, *, positive: bool = True, allow_zero: bool = False) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise FormationError(f"{what} must be a number, got {value!r}") from None
    if not math.isfinite(x) or (positive and (x < 0 or (x == 0 and not allow_zero))):
        bound = ">= 0" if allow_zero else "> 0"
        raise FormationError(f"{what} must be finite and {bound}, got {value!r}")
    return x


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A simulated run of pdot = -L_B p (eq. (4)).

    Records are taken every `record_every` steps and always include t = 0 and the last step.

    - `t` (k,), `steps` (k,): record times and step indices;
    - `positions` (k, n, d), or None when the run recorded only the metrics;
    - `control_norm` (k,): ||pdot(t)|| = ||L_B p(t)|| (Figs. 6(c)/7(c));
    - `bearing_error` (k,): sum over edges of ||P_{g*_ij}(p_i(t) - p_j(t))|| (Figs. 6(d)/7(d));
    - `final_positions` (n, d): the state at the end of the run (kept even without `positions`);
    - `method`: "rk45" (adaptive Dormand–Prince) or "rk4" (fixed step); `rtol`, `atol` (NaN
      for rk4, which has only the relative target);
    - `dt`: the RK4 step, or for rk45 the mean accepted step t / steps; `max_stable_dt`: RK4's
      largest stable step, or for rk45 the stability cap on the first step;
    - `error_bound`: rk4's a-priori bound on ||p(t_end) error|| / ||p0|| (module docs); NaN for
      rk45, whose error control gives no bound;
    - `error_estimate`: rk45's sum of local error estimates / ||p0|| (an estimate, not a bound;
      module docs); for rk4 the a-priori value `error_bound`;
    - `rejected_steps`: rk45 steps rejected by the error test (0 for rk4);
    - `stop_reason`: "t_end", "converged" (control_norm <= control_tol), "interrupted"
      (Ctrl-C) or "diverged" (overflow: L_B has an eigenvalue with negative real part);
    - `target_positions`, `edges`, `undirected`: the target formation, for plots and files.
    """

    t: np.ndarray
    steps: np.ndarray
    positions: np.ndarray | None
    control_norm: np.ndarray
    bearing_error: np.ndarray
    final_positions: np.ndarray
    dt: float
    rtol: float
    error_bound: float
    max_stable_dt: float
    method: str
    stop_reason: str
    target_positions: np.ndarray
    edges: np.ndarray
    undirected: bool = False
    atol: float = math.nan
    error_estimate: float = math.nan
    rejected_steps: int = 0
    info: dict = field(default_factory=dict, repr=False)

    @property
    def n(self) -> int:
        return self.final_positions.shape[0]

    @property
    def d(self) -> int:
        return self.final_positions.shape[1]

    @property
    def final_control_norm(self) -> float:
        """||L_B p|| at the last record."""
        return float(self.control_norm[-1])

    @property
    def final_bearing_error(self) -> float:
        """sum_(i,j) ||P_{g*_ij}(p_i - p_j)|| at the last record."""
        return float(self.bearing_error[-1])

    def target(self):
        """The target formation as a `bearingrs.Formation`."""
        from .formation import Formation

        if self.undirected:
            pairs = self.edges[self.edges[:, 0] < self.edges[:, 1]]
            return Formation.undirected(self.target_positions, pairs)
        return Formation(self.target_positions, self.edges)

    def summary(self) -> str:
        tail = (f"final ||pdot|| = {self.final_control_norm:.3e}, "
                f"final bearing error = {self.final_bearing_error:.3e}")
        if self.method == "rk45":
            return (
                f"t_end {self.t[-1]:.6g} ({self.stop_reason}), {int(self.steps[-1])} adaptive RK45 steps "
                f"(+{self.rejected_steps} rejected, mean dt {self.dt:.4e}): {tail} "
                f"(rtol {self.rtol:.1e}, atol {self.atol:.1e}; estimated relative error {self.error_estimate:.1e}, "
                "an estimate, not a bound)"
            )
        return (
            f"t_end {self.t[-1]:.6g} ({self.stop_reason}), {int(self.steps[-1])} RK4 steps of dt {self.dt:.4e}: "
            f"{tail} (a-priori relative error bound {self.error_bound:.1e})"
        )

    def __repr__(self) -> str:
        k = len(self.t)
        return f"Trajectory(n={self.n}, d={self.d}, records={k}, t_end={self.t[-1]:.6g}, stop_reason={self.stop_reason!r})"

    # --- files ------------------------------------------------------------------------------
    def save(self, path) -> Path:
        """Writes a compressed `.npz` atomically: the data go to a temporary file in the same
        directory, are flushed to disk, and only then renamed over `path`, so a crash never
        leaves a half-written file under that name.

        >>> import bearingrs as br, tempfile, os
        >>> from bearingrs.simulation import Trajectory, simulate
        >>> traj = simulate(br.examples.paper("fig4a"), [[-1, 1], [1, 1.5], [1, -1], [-1, -1]], 1.0)
        >>> with tempfile.TemporaryDirectory() as d:
        ...     p = traj.save(os.path.join(d, "run.npz"))
        ...     back = Trajectory.load(p)
        >>> bool(np.array_equal(back.final_positions, traj.final_positions))
        True
        """
        path = Path(path)
        arrays = {
            "t": self.t,
            "steps": self.steps,
            "control_norm": self.control_norm,
            "bearing_error": self.bearing_error,
            "final_positions": self.final_positions,
            "target_positions": self.target_positions,
            "edges": self.edges,
            "undirected": np.array(self.undirected),
            "dt": np.array(self.dt),
            "rtol": np.array(self.rtol),
            "error_bound": np.array(self.error_bound),
            "max_stable_dt": np.array(self.max_stable_dt),
            "method": np.array(self.method),
            "stop_reason": np.array(self.stop_reason),
            "atol": np.array(self.atol),
            "error_estimate": np.array(self.error_estimate),
            "rejected_steps": np.array(self.rejected_steps),
        }
        if self.positions is not None:
            arrays["positions"] = self.positions
        directory = path.parent if str(path.parent) else Path(".")
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez_compressed(fh, **arrays)
                fh.flush()
                os.fsync(fh.fileno())
            os.chmod(tmp, 0o666 & ~_umask())  # mkstemp creates 0600; use the usual file mode
            os.replace(tmp, path)
        except BaseException:
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
            raise
        return path

    @classmethod
    def load(cls, path) -> "Trajectory":
        """Reads a file written by `save`."""
        try:
            z = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise FormationError(f"cannot read trajectory file {path}: {exc}") from None
        with z:
            need = ["t", "steps", "control_norm", "bearing_error", "final_positions", "target_positions", "edges"]
            missing = [k for k in need if k not in z.files]
            if missing:
                raise FormationError(f"{path} is not a bearingrs trajectory: missing {', '.join(missing)}")
            return cls(
                t=z["t"],
                steps=z["steps"],
                positions=z["positions"] if "positions" in z.files else None,
                control_norm=z["control_norm"],
                bearing_error=z["bearing_error"],
                final_positions=z["final_positions"],
                dt=float(z["dt"]),
                rtol=float(z["rtol"]),
                error_bound=float(z["error_bound"]),
                max_stable_dt=float(z["max_stable_dt"]),
                method=str(z["method"]),
                stop_reason=str(z["stop_reason"]),
                target_positions=z["target_positions"],
                edges=z["edges"],
                undirected=bool(z["undirected"]),
                # Files written before rk45 existed lack these.
                atol=float(z["atol"]) if "atol" in z.files else math.nan,
                error_estimate=float(z["error_estimate"]) if "error_estimate" in z.files else float(z["error_bound"]),
                rejected_steps=int(z["rejected_steps"]) if "rejected_steps" in z.files else 0,
            )


class SimulationInterrupted(KeyboardInterrupt):
    """Ctrl-C during `simulate`: a KeyboardInterrupt that carries the run so far as
    `.trajectory` (its last record is the state reached, stop_reason "interrupted")."""

    def __init__(self, trajectory: Trajectory):
        super().__init__(f"simulation interrupted at t = {trajectory.t[-1]:.6g}")
        self.trajectory = trajectory


class SimulationDiverged(NumericalError):
    """The state overflowed: L_B has an eigenvalue with negative real part (see
    `final_formation`). `.trajectory` holds the records up to the overflow."""

    def __init__(self, message: str, trajectory: Trajectory):
        super().__init__(message)
        self.trajectory = trajectory


def _build_trajectory(sim, core, target, stop_reason: str) -> Trajectory:
    rec = sim.records()
    info = sim.step_info()
    common = dict(
        t=rec["t"],
        steps=rec["steps"],
        positions=rec["positions"],
        control_norm=rec["control_norm"],
        bearing_error=rec["bearing_error"],
        final_positions=sim.state(),
        rtol=info["rtol"],
        stop_reason=stop_reason,
        target_positions=core.positions(),
        edges=core.edges(),
        undirected=_is_undirected(target),
        info=info,
    )
    if info.get("method") == "rk45":
        steps = info["accepted_steps"]
        return Trajectory(
            **common,
            dt=sim.time / steps if steps else math.nan,
            error_bound=math.nan,
            max_stable_dt=info["stable_first_step"],
            method="rk45",
            atol=info["atol"],
            error_estimate=info["error_estimate"],
            rejected_steps=info["rejected_steps"],
        )
    return Trajectory(
        **common,
        dt=info["dt"],
        error_bound=info["error_bound"],
        max_stable_dt=info["max_stable_dt"],
        method="rk4",
        error_estimate=info["error_bound"],
    )


def _default_atol(p: np.ndarray, core, rtol: float) -> float:
    """rtol times the formation's size (largest |coordinate| of p0, else of the target, else 1):
    errors are measured against the size of the formation, so a coordinate that happens to be
    near 0 is not asked for more accuracy than the others."""
    scale = float(np.abs(p).max()) if p.size else 0.0
    if scale == 0.0:
        target = np.asarray(core.positions())
        scale = float(np.abs(target).max()) if target.size else 0.0
    return rtol * (scale if scale > 0.0 else 1.0)


def _resolve_method(method) -> str:
    name = method.lower() if isinstance(method, str) else method
    if name not in METHODS:
        raise FormationError(
            f"method must be 'rk45' (adaptive Dormand-Prince) or 'rk4' (fixed step, the default), got {method!r}"
        )
    return name


def simulate(
    target,
    p0,
    t_end: float,
    dt: float | None = None,
    *,
    method: str = "rk4",
    rtol: float = DEFAULT_SIM_RTOL,
    atol: float | None = None,
    first_step: float | None = None,
    max_step: float | None = None,
    record_every: int = 1,
    record_positions: bool = True,
    control_tol: float | None = None,
    progress: bool = False,
    chunk_seconds: float = 0.1,
    ordering: str = "auto",
) -> Trajectory:
    """Integrates the control law (3), pdot_i = -sum_j P_{g*_ij}(p_i - p_j), i.e. pdot = -L_B p
    (eq. (4)), from p(0) = `p0` (n, d) to `t_end`, the bearings g* being those of `target`.

    - `method`: "rk4" (fixed step, the default: a-priori error bound, resolves ||pdot|| -> 0) or
      "rk45" (adaptive Dormand–Prince 5(4), as scipy's ``solve_ivp`` default: far fewer steps
      for a given accuracy of p(t)); the module docs say what each guarantees and why.
    - rk45: `rtol` (in [MIN_RTOL, 1)) and `atol` (> 0; default rtol x the largest |coordinate|
      of p0, i.e. relative to the formation's size) set the per-step error test;
      `first_step` / `max_step` as in ``solve_ivp``. Records are taken at accepted steps.
    - rk4: `dt=None` chooses a step that is stable and meets `rtol` (module docs); an explicit
      `dt` larger than the stability limit raises FormationError naming the largest safe step.
      The run uses dt' = t_end / ceil(t_end / dt) <= dt so that it ends exactly at t_end.
    - `record_every`: keep every k-th step (t = 0 and the last step always);
      `record_positions=False` keeps only the metrics (memory independent of n).
    - `control_tol`: stop as soon as ||L_B p|| <= control_tol (stop_reason "converged").
    - `progress`: a tqdm progress bar. Ctrl-C raises `SimulationInterrupted` (a
      KeyboardInterrupt) whose `.trajectory` is the run so far; the core is polled every
      `chunk_seconds`.
    - `ordering`: the core's internal agent numbering for memory locality ("auto", "identity",
      "hilbert", "rcm"); results are in your agent order whatever it is and differ only by rounding.

    >>> import bearingrs as br
    >>> from bearingrs.simulation import simulate
    >>> f = br.examples.paper("fig5a")
    >>> traj = simulate(f, [[-1.5, 0.5], [0.5, 1.5], [1.8, -0.4], [-0.6, -1.6]], t_end=30.0)
    >>> bool(traj.control_norm[-1] < 1e-6), bool(traj.bearing_error[-1] > 0.1)   # Fig. 7
    (True, True)
    >>> fast = simulate(f, [[-1.5, 0.5], [0.5, 1.5], [1.8, -0.4], [-0.6, -1.6]], 5.0, method="rk45")
    >>> fast.method, int(fast.steps[-1]) < int(simulate(f, fast.positions[0], 5.0).steps[-1]) // 10
    ('rk45', True)
    """
    core = _core_of(target)
    method = _resolve_method(method)
    p = as_positions(p0, "p0")
    t_end = _finite_float(t_end, "t_end")
    rtol = _finite_float(rtol, "rtol")
    if not rtol < 1:
        raise FormationError(f"rtol must be in (0, 1), got {rtol!r}")
    record_every = _positive_int(record_every, "record_every")
    if control_tol is not None:
        control_tol = _finite_float(control_tol, "control_tol", allow_zero=True)
    chunk_seconds = _finite_float(chunk_seconds, "chunk_seconds")
    if not isinstance(ordering, str):
        raise FormationError(f"ordering must be a string, got {ordering!r}")
    if method == "rk45":
        if dt is not None:
            raise FormationError(
                "dt is the fixed step of method='rk4'; method='rk45' chooses its own steps "
                "(bound them with first_step / max_step)"
            )
        if rtol < _core.MIN_RTOL:
            raise FormationError(
                f"rtol must be >= {_core.MIN_RTOL:.1e} for method='rk45' (100 x machine epsilon), got {rtol!r}"
            )
        atol = _default_atol(p, core, rtol) if atol is None else _finite_float(atol, "atol")
        if first_step is not None:
            first_step = _finite_float(first_step, "first_step")
        if max_step is not None:
            max_step = float(max_step)
            if not (max_step > 0):
                raise FormationError(f"max_step must be > 0 (inf allowed), got {max_step!r}")
        sim = _core.AdaptiveSimulator(
            core, p, t_end, rtol, atol, first_step, max_step, record_every, bool(record_positions),
            control_tol, ordering,
        )
    else:
        for name, value in (("atol", atol), ("first_step", first_step), ("max_step", max_step)):
            if value is not None:
                raise FormationError(f"{name} applies to method='rk45' only (rk4 uses dt and rtol)")
        if dt is not None:
            dt = _finite_float(dt, "dt")
        sim = _core.Simulator(
            core, p, t_end, dt, rtol, record_every, bool(record_positions), control_tol, ordering
        )
    bar = None
    if progress:
        from tqdm.auto import tqdm

        if method == "rk45":
            bar = tqdm(total=t_end, unit="t", desc="RK45", leave=True)
        else:
            bar = tqdm(total=sim.total_steps, unit="step", desc="RK4", leave=True)
    try:
        last = 0.0
        while not sim.finished:
            sim.advance(2**62, chunk_seconds)
            if bar is not None:
                now = sim.time if method == "rk45" else sim.step
                bar.update(now - last)
                last = now
    except KeyboardInterrupt:
        sim.record_current()
        raise SimulationInterrupted(_build_trajectory(sim, core, target, "interrupted")) from None
    finally:
        if bar is not None:
            bar.close()
    traj = _build_trajectory(sim, core, target, sim.stop_reason)
    if sim.stop_reason == "diverged":
        raise SimulationDiverged(
            f"the state overflowed near t = {sim.time:.6g}: L_B has an eigenvalue with negative real part "
            "(see bearingrs.final_formation for the spectrum)",
            traj,
        )
    if sim.stop_reason == "step_size_underflow":
        raise SimulationDiverged(
            f"the adaptive step fell to rounding level near t = {sim.time:.6g} without meeting rtol = {rtol:.1e}, "
            f"atol = {atol:.1e}: the solution is blowing up (see bearingrs.final_formation for the spectrum) or "
            "the tolerances are below what double precision delivers",
            traj,
        )
    return traj


# --- predicted final formation ---------------------------------------------------------------

class NoFinalFormationError(NumericalError):
    """`FinalFormation.require()` when lim p(t) does not exist (or cannot be certified)."""


@dataclass(frozen=True, eq=False)
class FinalFormation:
    """The predicted limit p(inf) = lim exp(-L_B t) p0 of the control law (4).

    It exists for every p0 iff (i) the zero eigenvalue of L_B is semisimple and (ii) all other
    eigenvalues have positive real part; then p(inf) = V (W^T V)^{-1} W^T p0, the oblique
    projection onto Null(L_B) along Range(L_B) (V, W: right and left null-space bases). For
    undirected formations it is the orthogonal projection onto Null(L_B).

    - `positions` (n, d) or None when a condition fails; then `failed_condition` is
      "zero_eigenvalue_semisimple" or "nonzero_spectrum_in_open_right_half_plane" and `reason`
      says why, with the numbers;
    - `semisimplicity` = sigma_min(W^T V) in [0, 1] against `semisimple_tol`;
    - `nonzero_eigenvalues` (complex) and `min_real_part` against `real_part_tol`
      (= real_part_rtol * sigma_max(L_B));
    - `laplacian`: the rank decision on L_B (`nullity` zero eigenvalues).
    """

    positions: np.ndarray | None
    failed_condition: str | None
    reason: str | None
    laplacian: object
    semisimplicity: float | None
    semisimple_tol: float
    nonzero_eigenvalues: np.ndarray
    min_real_part: complex | None
    real_part_tol: float

    @property
    def converges(self) -> bool:
        return self.positions is not None

    @property
    def nullity(self) -> int:
        return self.laplacian.nullity

    def require(self) -> np.ndarray:
        """`positions`, or NoFinalFormationError with the failed condition."""
        if self.positions is None:
            raise NoFinalFormationError(self.reason)
        return self.positions

    def summary(self) -> str:
        lines = [f"dim Null(L_B) = {self.nullity} ({self.laplacian.describe()})"]
        if self.semisimplicity is not None:
            lines.append(f"zero eigenvalue semisimple: sigma_min(W^T V) = {self.semisimplicity:.3e} "
                         f"(needs > {self.semisimple_tol:.1e})")
        if self.min_real_part is not None:
            z = self.min_real_part
            lines.append(f"smallest real part of the nonzero eigenvalues: {z.real:.6e} {z.imag:+.3e}i "
                         f"(needs > {self.real_part_tol:.1e})")
        lines.append("p(inf) exists" if self.converges else f"no limit: {self.reason}")
        return "\n".join(lines)


def final_formation(
    target,
    p0,
    *,
    rtol: float | None = None,
    semisimple_tol: float = _core.DEFAULT_SEMISIMPLE_TOL,
    real_part_rtol: float = _core.DEFAULT_REAL_PART_RTOL,
) -> FinalFormation:
    """Predicts where the control law (4) takes p0, without simulating (dense; small n).

    `rtol` is the rank tolerance for Null(L_B) (default `bearingrs.DEFAULT_RTOL`, 1e-10);
    `semisimple_tol` the cut on sigma_min(W^T V); `real_part_rtol` the cut, relative to
    sigma_max(L_B), on the real parts of the nonzero eigenvalues. See `FinalFormation`.

    >>> import bearingrs as br, numpy as np
    >>> from bearingrs.simulation import final_formation, simulate
    >>> f = br.examples.paper("fig4a")
    >>> p0 = np.array([[-1.5, 0.5], [0.5, 1.5], [1.8, -0.4], [-0.6, -1.6]])
    >>> pred = final_formation(f, p0)
    >>> traj = simulate(f, p0, t_end=60.0, rtol=1e-9, record_every=10**9)
    >>> bool(np.allclose(pred.positions, traj.final_positions, atol=1e-8))
    True
    """
    core = _core_of(target)
    p = as_positions(p0, "p0")
    rank_rtol = _core.DEFAULT_RTOL if rtol is None else _finite_float(rtol, "rtol")
    r = _core.final_formation(core, p, rank_rtol, float(semisimple_tol), float(real_part_rtol))
    eig = np.array([complex(a, b) for a, b in r["nonzero_eigenvalues"]], dtype=complex)
    failure = r["failure"]
    mrp = r["min_real_part"]
    return FinalFormation(
        positions=r["positions"],
        failed_condition=None if failure is None else failure["condition"],
        reason=None if failure is None else failure["message"],
        laplacian=r["laplacian"],
        semisimplicity=r["semisimplicity"],
        semisimple_tol=r["semisimple_tol"],
        nonzero_eigenvalues=eig,
        min_real_part=None if mrp is None else complex(*mrp),
        real_part_tol=r["real_part_tol"],
    )
