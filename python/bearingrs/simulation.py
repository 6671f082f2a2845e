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

Records and memory. By default a run keeps at most `DEFAULT_MAX_RECORDS` = 1000 records (fewer
when the positions would exceed `DEFAULT_RECORD_BYTES` = 256 MiB), evenly spread in steps (rk4) or
in time (rk45), always including t = 0 and the end; ||pdot|| and the bearing error are computed
only at recorded steps, fused into the next step's first pass. Ask for more with
``max_records=k``, for every k-th step with ``record_every=k``, for metrics only with
``record_positions=False``. A request whose records would exceed the memory limit (half the
physical memory; ``memory_limit=`` bytes or the environment variable ``BEARINGRS_MEMORY_LIMIT``,
e.g. "8G", override it) raises `ResourceLimitError` naming the size, before anything is allocated.

Laws and leaders. ``law="bearing-only"`` runs u_i = -sum_j P_{g_ij(t)} g*_ij (Zhao & Zelazo, TAC
2016), which uses measured bearings g_ij(t) = (p_j - p_i)/|p_j - p_i| only. It is nonlinear: for
undirected targets it keeps the centroid and the scale sum_i |p_i - c|^2 invariant and converges
almost globally (up to them) for infinitesimally bearing rigid targets. It is undefined where two
neighbours coincide: a run in which two neighbours come within `collision_distance` (default 1e-9
x the RMS radius of p0) stops with stop_reason "collision" at the last state before it
(`Trajectory.collision` = (i, j, distance, t)), never with NaN. RK4's default step for it is the
accuracy step of the linear theory with the Jacobian bound sqrt(R C), R = max_i 2 sum_j 2/|e_ij|
(block Gershgorin with the edge lengths of p0 halved; an estimate, so `error_bound` is NaN), and
never above the stability limit 2.5 / rho_bound; ``method="rk45"`` adapts to it anyway.
``bearing_noise=sigma, seed=k`` (bearing-only law, rk4 only) measures normalize(g_ij + sigma xi)
with xi a standard normal vector that is a deterministic function of (seed, stage time, edge):
reproducible for any number of threads. The linear law measures no bearings, so noise is refused.

``leaders=[...]`` prescribes those agents' positions: `leader_positions` None (static at their p0
rows), a `bearingrs.maneuver` object (translation and scaling evaluated in the core) or a Python
function t -> (n_leaders, d) (called with the GIL at every stage time and checked each call:
shape and finite values, else ParameterError). The integrators treat the leader path as a known
function of time: every stage reads the leaders at the stage time, so RK4 keeps order 4 and
Dormand–Prince order 5 (tested), and the leaders are exactly on their path at every record. The
followers run the law; `control_norm` and `control_tol` are then the followers' velocity.

Divergence. A run stops with stop_reason "diverged" as soon as ||p(t)|| exceeds
`divergence_factor` (default 1e6) x max(||p0||, ||p*||) or stops being finite, and `simulate`
raises `SimulationDiverged` (its `.trajectory` keeps the run, with no error bound: NaN), naming
the unstable eigenvalue of L_B when the formation is small enough for `Formation.stability()`.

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
import numbers
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import _core, _scaling
from ._core import BearingrsError, FormationError, NumericalError, ParameterError
from ._validation import as_positions

__all__ = [
    "DEFAULT_MAX_RECORDS",
    "FinalFormation",
    "NoFinalFormationError",
    "SimulationDiverged",
    "SimulationInterrupted",
    "StepInfo",
    "Trajectory",
    "final_formation",
    "simulate",
]

DEFAULT_SIM_RTOL: float = _core.DEFAULT_SIM_RTOL
RK4_HALF_DISK_RADIUS: float = _core.RK4_HALF_DISK_RADIUS
DP5_HALF_DISK_RADIUS: float = _core.DP5_HALF_DISK_RADIUS
DEFAULT_MAX_RECORDS: int = _core.DEFAULT_MAX_RECORDS
DEFAULT_RECORD_BYTES: int = _core.DEFAULT_RECORD_BYTES
DEFAULT_DIVERGENCE_FACTOR: float = _core.DEFAULT_DIVERGENCE_FACTOR
METHODS = ("rk45", "rk4")
# Formations up to this many unknowns (dn) get the stability report in a divergence message.
STABILITY_REPORT_MAX_DIM = 400

StepInfo = _core.StepInfo
FinalFormation = _core.FinalFormation
NoFinalFormationError = _core.NoFinalFormationError


def _core_of(target) -> _core.CoreFormation:
    """The Rust formation behind a `Formation` (or a `CoreFormation` itself)."""
    if isinstance(target, _core.CoreFormation):
        return target
    core = getattr(target, "_core", None)
    if isinstance(core, _core.CoreFormation):
        return core
    raise FormationError(f"target must be a bearingrs.Formation, got {type(target).__name__}")


def _target_arrays(target, core) -> tuple[np.ndarray, np.ndarray]:
    """The target's positions and edges for a `Trajectory`: a `Formation`'s own read-only
    arrays when `core` is its formation (no second (m, 2) int64 copy of the edges: at 10^6
    agents that copy alone is most of the state + edge data), else fresh copies from `core`."""
    if getattr(target, "_core", None) is core:
        return target.positions, target.edges
    return core.positions(), core.edges()


def _is_undirected(target) -> bool:
    return bool(getattr(target, "is_undirected", False))


def _number(value, what: str) -> float:
    """A real number (type conversion only: the core checks the value)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ParameterError(f"{what} must be a number, got {value!r}")
    try:
        return float(value)
    except OverflowError:  # an int beyond the float64 range
        raise ParameterError(f"{what} is beyond the float64 range") from None


def _optional_number(value, what: str) -> float | None:
    return None if value is None else _number(value, what)


def _optional_int(value, what: str) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ParameterError(f"{what} must be a positive integer, got {value!r}")
    return int(value)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A simulated run of pdot = -L_B p (eq. (4)).

    Records: by default at most 1000, evenly spread, always including t = 0 and the last state
    (module docs: `max_records`, `record_every`).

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
      rk45, whose error control gives no bound, and for a diverged run (no bound holds);
    - `error_estimate`: rk45's sum of local error estimates / ||p0|| (an estimate, not a bound;
      module docs); for rk4 the a-priori value `error_bound`; NaN for a diverged run;
    - `rejected_steps`: rk45 steps rejected by the error test (0 for rk4);
    - `stop_reason`: "t_end", "converged" (control_norm <= control_tol), "interrupted"
      (Ctrl-C), "diverged" (||p|| beyond `divergence_factor` x max(||p0||, ||p*||): L_B has an
      eigenvalue with negative real part), "step_size_underflow" (rk45) or "error" (an exception
      stopped the run mid-way: `simulate` re-raises it with the run so far as `.trajectory`);
    - `target_positions`, `edges`, `undirected`: the target formation, for plots and files;
    - `info`: the integrator's `StepInfo` (steps, evaluations, bounds, record plan); None for
      a trajectory read back from a file;
    - `law`: "linear" or "bearing-only"; `leaders`: the leader agents (int array) or None;
      `collision`: (i, j, distance, t) when the run stopped with "collision", else None;
    - `dynamics`: "single-integrator" or "double-integrator"; `gains`: (k_p, k_v) of a
      double-integrator run, (k_p, None) of ``law="tracking"``, else None;
      `final_velocities` (n, d): a double-integrator run's velocities at the end (None for
      single integrators). The records hold positions only, for every dynamics (`control_norm`
      of a double-integrator run is ||(pdot, pddot)||).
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
    info: StepInfo | None = None
    law: str = "linear"
    leaders: np.ndarray | None = None
    collision: tuple[int, int, float, float] | None = None
    dynamics: str = "single-integrator"
    gains: tuple[float, float | None] | None = None
    final_velocities: np.ndarray | None = None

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
        tail = f"final ||pdot|| = {self.final_control_norm:.3e}, final bearing error = {self.final_bearing_error:.3e}"
        if self.law != "linear":
            tail += f", law {self.law}"
        if self.dynamics != "single-integrator" and self.gains is not None:
            tail += f", {self.dynamics} (kp {self.gains[0]:g}, kv {self.gains[1]:g}; ||pdot|| is ||(pdot, pddot)||)"
        if self.leaders is not None:
            tail += f", leaders {self.leaders.tolist()} (||pdot|| of the followers)"
        if self.collision is not None:
            i, j, dist, t = self.collision
            tail += f"; stopped: agents {i} and {j} within {dist:.3e} of each other at t = {t:.6g}"
        if self.method == "rk45":
            return (
                f"t_end {self.t[-1]:.6g} ({self.stop_reason}), {int(self.steps[-1])} adaptive RK45 steps "
                f"(+{self.rejected_steps} rejected, mean dt {self.dt:.4e}): {tail} "
                f"(rtol {self.rtol:.1e}, atol {self.atol:.1e}; estimated relative error {self.error_estimate:.1e}, "
                "an estimate, not a bound)"
            )
        bound = (
            "no error bound: the run diverged"
            if self.stop_reason == "diverged"
            else "no a-priori error bound: the step is the linearized estimate"
            if math.isnan(self.error_bound)
            else f"a-priori relative error bound {self.error_bound:.1e}"
        )
        return (
            f"t_end {self.t[-1]:.6g} ({self.stop_reason}), {int(self.steps[-1])} RK4 steps of dt {self.dt:.4e}: "
            f"{tail} ({bound})"
        )

    def __repr__(self) -> str:
        k = len(self.t)
        return (
            f"Trajectory(n={self.n}, d={self.d}, records={k}, t_end={self.t[-1]:.6g}, stop_reason={self.stop_reason!r})"
        )

    def _repr_html_(self) -> str:
        """Jupyter: the summary table and the convergence plot (`bearingrs.display`)."""
        from .display import html

        return html(self)

    def plot(self, kind: str = "paths", **options):
        """`kind="paths"`: `bearingrs.plot.trajectory` (returns the Axes); `"convergence"`:
        `bearingrs.plot.convergence` (returns the two Axes). Options go to that function.

        >>> import matplotlib; matplotlib.use("Agg")
        >>> import bearingrs as br
        >>> f = br.examples.paper("fig4a")
        >>> traj = f.simulate(f.positions + 0.2, t_end=1.0)
        >>> traj.plot().get_xlabel(), traj.plot("convergence")[1].get_ylabel()
        ('x', 'bearing error')
        """
        from . import plot

        if kind == "paths":
            return plot.trajectory(self, **options)
        if kind == "convergence":
            return plot.convergence(self, **options)
        raise ParameterError(f"kind must be 'paths' or 'convergence', got {kind!r}")

    # --- files ------------------------------------------------------------------------------
    def save(self, path) -> Path:
        """Writes a compressed `.npz` atomically (`bearingrs._files.atomic_write`): the data go
        to a temporary file in the same directory, are flushed to disk, and only then renamed
        over `path`, so a crash never leaves a half-written file under that name. A symbolic
        link is followed (its target is rewritten); a target that is not a regular file (a
        directory, a device) raises `ParameterError`.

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
            "law": np.array(self.law),
        }
        if self.leaders is not None:
            arrays["leaders"] = np.asarray(self.leaders, dtype=np.int64)
        arrays["dynamics"] = np.array(self.dynamics)
        if self.gains is not None:  # (k_p, k_v); k_v None (the tracking law) is stored as NaN
            arrays["gains"] = np.array([math.nan if g is None else g for g in self.gains], dtype=float)
        if self.final_velocities is not None:
            arrays["final_velocities"] = np.asarray(self.final_velocities, dtype=float)
        if self.collision is not None:
            arrays["collision"] = np.array(self.collision, dtype=float)
        if self.positions is not None:
            arrays["positions"] = self.positions
        from ._files import atomic_write

        atomic_write(path, lambda fh: np.savez_compressed(fh, **arrays))
        return path

    @classmethod
    def load(cls, path) -> Trajectory:
        """Reads a file written by `save`; `FormationError` for a file that is not one (not a
        zip, a corrupt or missing array, an array of the wrong shape or dtype:
        `bearingrs._trajectory_file`)."""
        from ._trajectory_file import read_trajectory_arrays

        z = read_trajectory_arrays(path)
        return cls(
            t=z["t"],
            steps=z["steps"],
            positions=z.get("positions"),
            control_norm=z["control_norm"],
            bearing_error=z["bearing_error"],
            final_positions=z["final_positions"],
            dt=z["dt"],
            rtol=z["rtol"],
            error_bound=z["error_bound"],
            max_stable_dt=z["max_stable_dt"],
            method=z["method"],
            stop_reason=z["stop_reason"],
            target_positions=z["target_positions"],
            edges=z["edges"],
            undirected=z.get("undirected", False),
            # Files written before rk45 existed lack these.
            atol=z.get("atol", math.nan),
            error_estimate=z.get("error_estimate", z["error_bound"]),
            rejected_steps=z.get("rejected_steps", 0),
            law=z.get("law", "linear"),
            leaders=z.get("leaders"),
            collision=_collision_tuple(z["collision"]) if "collision" in z else None,
            dynamics=z.get("dynamics", "single-integrator"),
            gains=z.get("gains"),
            final_velocities=z.get("final_velocities"),
        )


class SimulationInterrupted(KeyboardInterrupt):
    """Ctrl-C during `simulate`: a KeyboardInterrupt that carries the run so far as
    `.trajectory` (its last record is the state reached, stop_reason "interrupted")."""

    def __init__(self, trajectory: Trajectory):
        super().__init__(f"simulation interrupted at t = {trajectory.t[-1]:.6g}")
        self.trajectory = trajectory


class SimulationDiverged(NumericalError):
    """The state grew without bound (stop_reason "diverged": ||p|| beyond `divergence_factor` x
    max(||p0||, ||p*||)) or, for rk45, the step fell to rounding level ("step_size_underflow"):
    L_B has an eigenvalue with negative real part (see `Formation.stability()`). `.trajectory`
    holds the records up to the stop (no error bound: NaN)."""

    def __init__(self, message: str, trajectory: Trajectory):
        super().__init__(message)
        self.trajectory = trajectory


def _collision_tuple(values) -> tuple[int, int, float, float]:
    i, j, dist, t = (float(v) for v in values)
    return (int(i), int(j), dist, t)


def _build_trajectory(sim, core, target, stop_reason: str, scale=None) -> Trajectory:
    """The run as a `Trajectory`; `scale` (`_scaling.RunScale`) takes the normalized run's
    lengths and times back to the user's units."""
    scale = _scaling.RunScale() if scale is None else scale
    rec = sim.take_records()
    info = sim.step_info()
    diverged = stop_reason in ("diverged", "step_size_underflow")
    rk45 = info.method == "rk45"
    back = scale.user_length
    # ||L_B p|| (linear law) is a length; the bearing-only ||u|| is a velocity.
    back_control = scale.user_velocity if sim.law == "bearing-only" else back

    target_positions, edges = _target_arrays(target, core)
    return Trajectory(
        t=scale.user_time(rec.t),
        steps=rec.steps,
        positions=back(rec.positions),
        control_norm=back_control(rec.control_norm),
        bearing_error=back(rec.bearing_error),
        final_positions=back(sim.state()),
        dt=scale.user_time(info.dt),
        rtol=info.rtol,
        error_bound=math.nan if diverged or rk45 else info.error_bound,
        max_stable_dt=scale.user_time(info.max_stable_dt),
        method=info.method,
        stop_reason=stop_reason,
        target_positions=target_positions,
        edges=edges,
        undirected=_is_undirected(target),
        atol=back(info.atol),
        error_estimate=math.nan if diverged else info.error_estimate,
        rejected_steps=info.rejected_steps,
        info=info,
        law=sim.law,
        leaders=None if sim.leaders is None else np.asarray(sim.leaders, dtype=np.int64),
        collision=scale.user_collision(sim.collision),
        dynamics=sim.dynamics,
        gains=sim.gains,
        # Only linear-law double-integrator runs are rescaled (positions and velocities by the
        # same factor, time unchanged), so velocities go back like lengths.
        final_velocities=back(sim.velocities()),
    )


def _t_eval_list(t_eval) -> list[float] | None:
    """`t_eval` as a list of floats (type and shape only: the core checks the values)."""
    if t_eval is None:
        return None
    from .dense import as_t_eval

    return as_t_eval(t_eval)


def _law_name(law) -> str:
    if not isinstance(law, str):
        raise ParameterError(f"law must be 'linear', 'bearing-only' or 'tracking', got {law!r}")
    return law


def _dynamics_name(dynamics) -> str:
    if not isinstance(dynamics, str):
        raise ParameterError(f"dynamics must be 'single-integrator' or 'double-integrator', got {dynamics!r}")
    return dynamics


def _velocities(v0, shape, scale: float) -> np.ndarray:
    """v0 as a finite float (n, d) array (ParameterError otherwise), in the run's units."""
    try:
        v = np.array(v0, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(f"v0 (initial velocities) must be an ({shape[0]}, {shape[1]}) array of numbers") from None
    if v.shape != tuple(shape):
        raise ParameterError(f"v0 (initial velocities) must have shape {tuple(shape)}; got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ParameterError("v0 (initial velocities) must be finite")
    return v * scale


def _leader_list(leaders) -> list[int] | None:
    """Leader indices as a list of ints (the core checks range, repeats and followers)."""
    if leaders is None:
        return None
    if isinstance(leaders, numbers.Integral) and not isinstance(leaders, bool):
        return [int(leaders)]
    arr = np.asarray(leaders)
    if arr.ndim != 1 or (arr.size and not np.issubdtype(arr.dtype, np.integer)):
        raise ParameterError(f"leaders must be a sequence of agent indices (ints), got {leaders!r}")
    return [int(v) for v in arr]


def _unstable_mode(target, core) -> str:
    """The stability report's unstable eigenvalue, when the formation is small enough to ask
    (never fails: a report that cannot be made is replaced by a pointer to it)."""
    hint = "see Formation.stability() for the spectrum of L_B"
    if core.n * core.d > STABILITY_REPORT_MAX_DIM:
        return hint
    try:
        from .stability import stability

        report = stability(target if hasattr(target, "_core") else core)
        z = report.unstable_eigenvalue
    except Exception:  # noqa: BLE001 - the message must not fail because the report did
        return hint
    if z is None:
        return f"the stability report finds no unstable eigenvalue ({report.verdict}): {hint}"
    value = f"{z.real:.6g}" if z.imag == 0 else f"{z.real:.6g} {z.imag:+.3g}i"
    return (
        f"L_B has the eigenvalue {value} with negative real part, an unstable mode of pdot = -L_B p "
        "(Formation.stability())"
    )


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
    record_every: int | None = None,
    max_records: int | None = None,
    record_positions: bool = True,
    control_tol: float | None = None,
    progress: bool = False,
    chunk_seconds: float = 0.1,
    ordering: str = "auto",
    memory_limit: int | None = None,
    divergence_factor: float = DEFAULT_DIVERGENCE_FACTOR,
    law: str = "linear",
    leaders=None,
    leader_positions=None,
    bearing_noise: float | None = None,
    seed: int | None = None,
    collision_distance: float | None = None,
    t_eval=None,
    dynamics: str = "single-integrator",
    kp: float | None = None,
    kv: float | None = None,
    v0=None,
) -> Trajectory:
    """Integrates the control law (3), pdot_i = -sum_j P_{g*_ij}(p_i - p_j), i.e. pdot = -L_B p
    (eq. (4)), from p(0) = `p0` (n, d) to `t_end`, the bearings g* being those of `target`.

    - `law`: "linear" (above, the default) or "bearing-only", pdot_i = -sum_j P_{g_ij(t)} g*_ij
      with the current bearings g_ij(t) (module docs: invariants, "collision" stops,
      `collision_distance`, `bearing_noise` / `seed`).
    - `leaders`: agent indices whose positions follow `leader_positions` (None: static at
      their p0 rows; a `bearingrs.maneuver` object; or a function t -> (n_leaders, d) array,
      the leaders then starting at its t = 0 value); the other agents run the law.
    - `law="tracking"` (needs `leaders`): the maneuver-tracking law of Zhao & Zelazo (TCNS 2017),
      pdot_i = -K_i^{-1} sum_j P_{g*_ij} [kp (p_i - p_j) - pdot_j], K_i = sum_j P_{g*_ij}, which
      uses the neighbours' velocities (leaders: their path's derivative, exact for
      `bearingrs.maneuver` objects, finite differences for a function). It needs every K_i
      nonsingular (a follower's target bearings not all collinear) and L_ff nonsingular (the
      target localizable from the leaders), else FormationError. Solved for the followers'
      velocities: pdot_f = -kp (p_f - p_f*(t)) + pdot_f*(t), p_f*(t) = -L_ff^{-1} L_fl p_l(t), so
      the followers converge to the moving target as e^{-kp t} with no steady-state lag
      (the linear law lags by `LeaderFollower.tracking_lag(v)` behind leaders moving with
      velocity v). One sparse solve with L_ff per stage time. `kp` default 1.
    - `dynamics="double-integrator"`: agents with state (p, v), pddot = kp u(p) - kv pdot, u
      the chosen law (linear: pddot = -kp L_B p - kv pdot; bearing-only:
      pddot_i = -kp sum_j P_{g_ij} g*_ij - kv pdot_i), with leaders as above (their velocities
      set to the path's derivative after every step; they do not enter the followers' law).
      Gains `kp` (default 1) and `kv` (default 2), finite and > 0; `v0` (n, d) initial
      velocities (default 0; leaders' rows replaced). Linear law, undirected target: each mode
      of L_B = sum lambda q q^T obeys q'' + kv q' + kp lambda q = 0, so p(t) converges to the
      orthogonal projection of p0 + v0 / kv onto Null(L_B) (with v0 = 0 the single
      integrator's final formation; the centroid moves by mean(v0) (1 - e^{-kv t}) / kv). For
      directed targets a mode with eigenvalue lambda = a + ib of L_B decays iff
      kv^2 a > kp b^2. Both methods run it (RK4 in its classic form).

    - `method`: "rk4" (fixed step, the default: a-priori error bound, resolves ||pdot|| -> 0) or
      "rk45" (adaptive Dormand–Prince 5(4), as scipy's ``solve_ivp`` default: far fewer steps
      for a given accuracy of p(t)); the module docs say what each guarantees and why.
    - rk45: `rtol` (in [MIN_RTOL, 1)) and `atol` (> 0; default rtol x the largest |coordinate|
      of p0, i.e. relative to the formation's size) set the per-step error test;
      `first_step` / `max_step` as in ``solve_ivp``.
    - rk4: `dt=None` chooses a step that is stable and meets `rtol` (module docs); an explicit
      `dt` larger than the stability limit raises ParameterError naming the largest safe step.
      The run uses dt' = t_end / ceil(t_end / dt) <= dt so that it ends exactly at t_end.
    - Records (module docs): at most `max_records` (default 1000, fewer if the positions would
      pass 256 MiB), evenly spread, t = 0 and the end always; `record_every=k` keeps every k-th
      step instead; `record_positions=False` keeps only the metrics. Records that would not fit
      under `memory_limit` (bytes; default half the physical memory or $BEARINGRS_MEMORY_LIMIT)
      raise ResourceLimitError before the run.
    - `t_eval`: record exactly at these times (1-D, sorted, within [0, t_end]), as
      ``solve_ivp(t_eval=...)``: ``traj.t`` equals `t_eval` (a run stopped early adds the state
      where it stopped). Between steps the state comes from the Dormand–Prince continuous
      extension (rk45, order 4, no extra evaluations) or cubic Hermite interpolation (rk4, error
      O(dt^4) like the method's own); the steps themselves are unchanged. Replaces
      `max_records` / `record_every`. Module `bearingrs.dense` has the details.
    - `control_tol`: stop as soon as ||L_B p|| <= control_tol (stop_reason "converged").
    - `divergence_factor`: stop as "diverged" once ||p|| > factor x max(||p0||, ||p*||), and
      raise `SimulationDiverged` (with `.trajectory`).
    - `progress`: a tqdm progress bar. Ctrl-C raises `SimulationInterrupted` (a
      KeyboardInterrupt) whose `.trajectory` is the run so far; the core is polled every
      `chunk_seconds` (> 0; inf polls only at the end).
    - `ordering`: the core's internal agent numbering for memory locality ("auto", "identity",
      "hilbert", "rcm"); results are in your agent order whatever it is and differ only by rounding.

    Option mistakes raise `ParameterError`; a `p0` of the wrong shape or with non-finite values
    raises `FormationError`.

    >>> import bearingrs as br
    >>> from bearingrs.simulation import simulate
    >>> f = br.examples.paper("fig5a")
    >>> traj = simulate(f, [[-1.5, 0.5], [0.5, 1.5], [1.8, -0.4], [-0.6, -1.6]], t_end=30.0)
    >>> bool(traj.control_norm[-1] < 1e-6), bool(traj.bearing_error[-1] > 0.1)   # Fig. 7
    (True, True)
    >>> len(traj.t), int(traj.steps[-1]) > 1000                 # at most 1000 records by default
    (1000, True)
    >>> fast = simulate(f, [[-1.5, 0.5], [0.5, 1.5], [1.8, -0.4], [-0.6, -1.6]], 5.0, method="rk45")
    >>> fast.method, int(fast.steps[-1]) < int(simulate(f, fast.positions[0], 5.0).steps[-1]) // 10
    ('rk45', True)

    Leaders translating while the followers run the bearing-only law:

    >>> g = br.examples.paper("fig4a")
    >>> run = simulate(g, g.positions * 1.2, 4.0, law="bearing-only", leaders=[0, 2],
    ...                leader_positions=br.maneuver.translate([0.5, 0.0]), method="rk45")
    >>> bool(np.allclose(run.final_positions[[0, 2]], g.positions[[0, 2]] * 1.2 + [2.0, 0.0]))
    True
    >>> run.law, run.leaders.tolist()
    ('bearing-only', [0, 2])
    """
    core = _core_of(target)
    if not isinstance(method, str):
        raise ParameterError(f"method must be 'rk45' or 'rk4', got {method!r}")
    if not isinstance(ordering, str):
        raise ParameterError(f"ordering must be a string, got {ordering!r}")
    p = as_positions(p0, "p0")
    chunk_seconds = _number(chunk_seconds, "chunk_seconds")
    if not chunk_seconds > 0:  # also NaN
        raise ParameterError(f"chunk_seconds must be > 0 (inf: poll only at the end), got {chunk_seconds!r}")
    user_core = core
    scale = _scaling.RunScale()
    # A bearing-only double integrator has gains with units (k_p an acceleration, k_v a rate),
    # which the time rescaling of `_scaling` would change: it runs unscaled.
    second_order_bearing_only = law == "bearing-only" and dynamics == "double-integrator"
    if law in ("linear", "bearing-only") and not second_order_bearing_only:
        scale = _scaling.choose(law, p, core.positions(), t_end, leaders is not None)

    def build(
        core, p, t_end, dt, atol, first_step, max_step, control_tol, collision_distance, t_eval, leader_positions, v0
    ):
        return _core.Simulator(
            core,
            p,
            _number(t_end, "t_end"),
            method=method,
            dt=_optional_number(dt, "dt"),
            rtol=_number(rtol, "rtol"),
            atol=_optional_number(atol, "atol"),
            first_step=_optional_number(first_step, "first_step"),
            max_step=_optional_number(max_step, "max_step"),
            record_every=_optional_int(record_every, "record_every"),
            max_records=_optional_int(max_records, "max_records"),
            record_positions=bool(record_positions),
            control_tol=_optional_number(control_tol, "control_tol"),
            ordering=ordering,
            memory_limit=_optional_int(memory_limit, "memory_limit"),
            divergence_factor=_number(divergence_factor, "divergence_factor"),
            law=_law_name(law),
            leaders=_leader_list(leaders),
            leader_positions=leader_positions,
            bearing_noise=_optional_number(bearing_noise, "bearing_noise"),
            seed=_optional_int(seed, "seed"),
            collision_distance=_optional_number(collision_distance, "collision_distance"),
            t_eval=_t_eval_list(t_eval),
            dynamics=_dynamics_name(dynamics),
            kp=_optional_number(kp, "kp"),
            kv=_optional_number(kv, "kv"),
            v0=v0,
        )

    user_args = {
        "core": core,
        "p": p,
        "t_end": t_end,
        "dt": dt,
        "atol": atol,
        "first_step": first_step,
        "max_step": max_step,
        "control_tol": control_tol,
        "collision_distance": collision_distance,
        "t_eval": t_eval,
        "leader_positions": leader_positions,
        "v0": None if v0 is None else _velocities(v0, p.shape, 1.0),
    }
    run_args = dict(user_args)
    if not scale.trivial:
        # The same run in normalized units (`_scaling`).
        c = scale.position
        run_args["core"] = core = _core.CoreFormation(core.positions() * c, core.edges(), False)
        run_args["p"] = p * c
        run_args["atol"] = None if atol is None else _number(atol, "atol") * c
        if control_tol is not None:
            to_run = scale.run_velocity if law == "bearing-only" else scale.run_length
            run_args["control_tol"] = to_run(_number(control_tol, "control_tol"))
        run_args["t_end"] = scale.run_time(_number(t_end, "t_end"))
        for key in ("dt", "first_step", "max_step"):
            run_args[key] = scale.run_time(_optional_number(user_args[key], key))
        run_args["collision_distance"] = scale.run_length(_optional_number(collision_distance, "collision_distance"))
        if t_eval is not None:
            run_args["t_eval"] = [scale.run_time(v) for v in _t_eval_list(t_eval)]
        run_args["leader_positions"] = scale.leader_source(leader_positions)
        if v0 is not None:  # linear law only (see above): velocities scale like positions
            run_args["v0"] = user_args["v0"] * c
    try:
        sim = build(**run_args)
    except BearingrsError as exc:
        if scale.trivial:
            raise
        # The same refusal with the numbers in the user's units (the message quotes distances,
        # steps and times): ask the core again with the user's inputs.
        try:
            build(**user_args)
        except BearingrsError as user_exc:
            raise user_exc from None
        raise exc from None
    rk45 = sim.method == "rk45"
    bar = None
    if progress:
        from tqdm.auto import tqdm

        if rk45:
            fmt = "{desc}: {percentage:3.0f}%|{bar}| t = {n:.4g}/{total:.4g} [{elapsed}<{remaining}]"
            bar = tqdm(total=sim.t_end, unit="t", desc="RK45", leave=True, bar_format=fmt)
        else:
            bar = tqdm(total=sim.total_steps, unit="step", desc="RK4", leave=True)
    try:
        last = 0.0 if rk45 else 0  # integer step counts for RK4 (no "1824.0/1824")
        while not sim.finished:
            sim.advance(2**62, chunk_seconds)
            if bar is not None:
                now = sim.time if rk45 else sim.step
                bar.update(now - last)
                last = now
    except KeyboardInterrupt:
        sim.record_current()
        raise SimulationInterrupted(_build_trajectory(sim, user_core, target, "interrupted", scale)) from None
    except Exception as exc:
        # A failure mid-run (a leader path that raised, a budget, an allocation): the run so far
        # travels with the exception as `.trajectory` (stop_reason "error"), best effort.
        try:
            sim.record_current()
            exc.trajectory = _build_trajectory(sim, user_core, target, "error", scale)
        except Exception:  # noqa: BLE001, S110 - the original error is what the caller must see
            pass
        raise
    finally:
        if bar is not None:
            bar.close()
    traj = _build_trajectory(sim, user_core, target, sim.stop_reason, scale)
    if sim.stop_reason == "diverged":
        threshold = scale.user_length(traj.info.divergence_threshold)
        raise SimulationDiverged(
            f"the simulation diverged near t = {scale.user_time(sim.time):.6g}: ||p|| passed {threshold:.3e} "
            f"(divergence_factor {divergence_factor:g} x max(||p0||, ||p*||)); {_unstable_mode(target, core)}",
            traj,
        )
    if sim.stop_reason == "step_size_underflow":
        raise SimulationDiverged(
            f"the adaptive step fell to rounding level near t = {scale.user_time(sim.time):.6g} without meeting rtol = {traj.rtol:.1e}, "
            f"atol = {traj.atol:.1e}: the solution is blowing up ({_unstable_mode(target, core)}) or "
            "the tolerances are below what double precision delivers",
            traj,
        )
    return traj


# --- predicted final formation ---------------------------------------------------------------


def final_formation(
    target,
    p0,
    *,
    rtol: float | None = None,
    semisimple_tol: float = _core.DEFAULT_SEMISIMPLE_TOL,
    real_part_rtol: float = _core.DEFAULT_REAL_PART_RTOL,
) -> FinalFormation:
    """Predicts where the control law (4) takes p0, without simulating (dense; small n).

    The limit p(inf) = lim exp(-L_B t) p0 exists for every p0 iff (i) the zero eigenvalue of L_B
    is semisimple and (ii) all other eigenvalues have positive real part; then
    p(inf) = V (W^T V)^{-1} W^T p0, the oblique projection onto Null(L_B) along Range(L_B) (V, W:
    right and left null-space bases); for undirected formations the orthogonal projection onto
    Null(L_B). The result (`FinalFormation`) has `positions` (n, d) or None when a condition
    fails, `failed_condition` ("zero_eigenvalue_semisimple" or
    "nonzero_spectrum_in_open_right_half_plane") and `reason` with the numbers, `semisimplicity`
    = sigma_min(W^T V) against `semisimple_tol`, `nonzero_eigenvalues` and `min_real_part`
    against `real_part_tol` (= real_part_rtol * sigma_max(L_B)), `laplacian` (the rank decision
    on L_B), `converges`, `nullity`, `require()` and `summary()`.

    `rtol` is the rank tolerance for Null(L_B) (default `bearingrs.DEFAULT_RTOL`, 1e-10);
    `semisimple_tol` the cut on sigma_min(W^T V); `real_part_rtol` the cut, relative to
    sigma_max(L_B), on the real parts of the nonzero eigenvalues.

    >>> import bearingrs as br, numpy as np
    >>> from bearingrs.simulation import final_formation, simulate
    >>> f = br.examples.paper("fig4a")
    >>> p0 = np.array([[-1.5, 0.5], [0.5, 1.5], [1.8, -0.4], [-0.6, -1.6]])
    >>> pred = final_formation(f, p0)
    >>> traj = simulate(f, p0, t_end=60.0, rtol=1e-9, max_records=2)
    >>> bool(np.allclose(pred.positions, traj.final_positions, atol=1e-8))
    True
    """
    core = _core_of(target)
    p = as_positions(p0, "p0")
    rank_rtol = _core.DEFAULT_RTOL if rtol is None else _number(rtol, "rtol")
    return _core.final_formation(
        core, p, rank_rtol, _number(semisimple_tol, "semisimple_tol"), _number(real_part_rtol, "real_part_rtol")
    )
