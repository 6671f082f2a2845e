"""Benchmark cases: each names its workloads, its peers, a setup (not timed) and a timed run."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import bearingrs as br
import numpy as np
import peers
import workloads


@dataclass
class Case:
    kinds: tuple[str, ...]
    peers: tuple[str, ...]
    setup: Callable
    run: Callable
    bytes_per_agent: float  # rough peak memory per agent of the most memory-hungry impl

    def skip(self, impl: str, n: int, d: int, kind: str, budget_gb: float) -> str | None:
        need = self.bytes_per_agent * d * d * n / 1e9
        if need > budget_gb:
            return f"needs ~{need:.0f} GB, over the {budget_gb:.0f} GB budget"
        return None


def _timed(fn):
    start = time.perf_counter()
    value = fn()
    return time.perf_counter() - start, value


# --- assembly -------------------------------------------------------------------------------
def _setup_workload(impl, n, d, kind):
    p, e, undirected = workloads.workload(kind, n, d)
    return {"p": p, "e": peers.directed(e, undirected)}


def _run_laplacian(impl, s):
    if impl == "bearingrs":
        t, lb = _timed(lambda: br.Formation(s["p"], s["e"]).bearing_laplacian())
    else:
        t, lb = _timed(lambda: peers.bearing_laplacian(s["p"], s["e"]))
    return t, {"nnz": int(lb.nnz)}


def _run_rigidity(impl, s):
    if impl == "bearingrs":
        t, rb = _timed(lambda: br.Formation(s["p"], s["e"]).rigidity_matrix())
    else:
        t, rb = _timed(lambda: peers.rigidity_matrix(s["p"], s["e"]))
    return t, {"nnz": int(rb.nnz)}


# --- simulation ----------------------------------------------------------------------------
RK4_STEPS = {1_000: 200, 10_000: 100, 100_000: 30, 1_000_000: 10}


def _setup_rk4(impl, n, d, kind, ordering="auto"):
    import scipy.sparse.linalg  # noqa: F401  (import cost outside the timing)

    p, e, undirected = workloads.workload(kind, n, d)
    e = peers.directed(e, undirected)
    rng = np.random.default_rng(7)
    p0 = p + 0.1 * rng.standard_normal(p.shape)
    f = br.Formation(p, e)
    safe = br._core.choose_rk4_step(f._core, 1.0).max_stable_dt
    dt = 0.5 * safe
    steps = RK4_STEPS.get(n, 10)
    setup = {"f": f, "p0": p0, "dt": dt, "steps": steps, "n": n, "d": d, "m": len(e), "ordering": ordering}
    if impl != "bearingrs":
        setup["L"] = peers.bearing_laplacian(p, e)
        del setup["f"]
    return setup


def _rk4_bytes_per_step(n, d, m, index_bytes=4):
    """Bytes one fused RK4 step moves at least: 4 Horner stages, each streaming the out-edge
    data once (offsets and heads as u32 (index_bytes), bearings as d doubles per edge) and the
    state vectors (stage 1 reads x and writes y; stages 2-4 read x and y and write y'); the
    neighbour gathers are assumed to hit the cache, so this is a lower bound on the traffic and
    time / (bytes / bandwidth) >= 1 measures our distance to the limit."""
    edge_bytes = index_bytes * (n + 1) + m * (index_bytes + 8 * d)
    vector_bytes = 8 * d * n
    return 4 * edge_bytes + (2 + 3 * 3) * vector_bytes


def _run_rk4(impl, s):
    steps, dt = s["steps"], s["dt"]
    extra = {"steps": steps}
    if impl == "bearingrs":
        # The simulator (operator build, agent reordering, step bounds, state permuted in) is
        # built outside the per-step timing, as the peer's CSR matrix is; its cost is reported
        # as setup_s. Only the steps are timed (no records in between).
        t_setup, sim = _timed(
            lambda: br._core.Simulator(
                s["f"]._core,
                np.ascontiguousarray(s["p0"]),
                1e6 * steps * dt,
                dt=dt,
                record_every=2**62,
                record_positions=False,
                ordering=s["ordering"],
            )
        )
        t, _ = _timed(lambda: sim.advance(steps))
        assert sim.step == steps, sim.step
        extra["setup_s"] = t_setup
        extra["ordering"] = sim.step_info().ordering
    else:
        x0 = s["p0"].reshape(-1)
        t, _ = _timed(lambda: peers.rk4(s["L"], x0, dt, steps))
    per_step = t / steps
    if impl == "bearingrs":
        extra["bytes_per_step"] = _rk4_bytes_per_step(s["n"], s["d"], s["m"])
        extra["bandwidth_ratio"] = True
        extra["state_and_edge_bytes"] = 8 * s["d"] * s["n"] + 4 * (s["n"] + 1) + s["m"] * (4 + 8 * s["d"])
    return per_step, extra


def _setup_integrate(impl, n, d, kind):
    s = _setup_rk4(impl, n, d, kind)
    s["t_end"] = 2.0
    if impl != "bearingrs":
        s["L"] = s["L"].tocsr()
    return s


def _run_integrate(impl, s):
    """Integrate to t_end = 2 with rtol = 1e-6 and the same atol for both adaptive methods.

    bearingrs runs its adaptive Dormand-Prince 5(4) (simulate(method="rk45")), the method of
    solve_ivp's RK45, with the same error test, so the step counts are comparable; the timing
    includes building the operator (agent reordering, bounds), which the peers do untimed (their
    CSR matrix is built in the setup)."""
    x0 = s["p0"].reshape(-1)
    atol = 1e-9 * np.abs(x0).max()
    if impl == "bearingrs":
        # The same run as br.simulate(f, p0, t_end, method="rk45", rtol=1e-6, atol=atol,
        # record_positions=False), split to report the operator build (setup_s) separately.
        p0 = np.ascontiguousarray(s["p0"])
        t_setup, sim = _timed(
            lambda: br._core.Simulator(
                s["f"]._core,
                p0,
                s["t_end"],
                method="rk45",
                rtol=1e-6,
                atol=atol,
                record_every=2**62,
                record_positions=False,
            )
        )
        t_run, _ = _timed(lambda: sim.advance(2**62))
        assert sim.stop_reason == "t_end", sim.stop_reason
        info = sim.step_info()
        return t_setup + t_run, {
            "steps": info.accepted_steps,
            "rejected": info.rejected_steps,
            "evaluations": info.evaluations,
            "setup_s": t_setup,
            "integration_s": t_run,
        }
    if impl == "solve_ivp":
        from scipy.integrate import solve_ivp

        lap = s["L"]
        t, sol = _timed(
            lambda: solve_ivp(lambda _t, x: -(lap @ x), (0.0, s["t_end"]), x0, method="RK45", rtol=1e-6, atol=atol)
        )
        return t, {"steps": int(sol.t.size - 1), "evaluations": int(sol.nfev)}
    from scipy.sparse.linalg import expm_multiply

    t, _ = _timed(lambda: expm_multiply(-s["t_end"] * s["L"], x0))
    return t, {}


CASES: dict[str, Case] = {
    "rk4_step": Case(("knn4",), ("numpy-csr-rk4",), _setup_rk4, _run_rk4, 900.0),
    "integrate_t2": Case(("knn4",), ("solve_ivp", "expm_multiply"), _setup_integrate, _run_integrate, 900.0),
    "assembly_laplacian": Case(("knn4",), ("scipy-coo",), _setup_workload, _run_laplacian, 900.0),
    "assembly_rigidity": Case(("knn4",), ("scipy-coo",), _setup_workload, _run_rigidity, 1200.0),
}
