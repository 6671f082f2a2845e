//! Bindings for `crate::simulate` (RK4 runs of the control law) and `crate::final_value`
//! (predicted final formation). Conversion and validation only; see those modules for the maths.

use crate::adaptive::{AdaptiveOptions, AdaptiveSimulator, AdaptiveStats, DP5_HALF_DISK_RADIUS, MIN_RTOL};
use crate::simulate::Records;
use super::{contiguous, matrix_to_py, rank_decision_to_py, FormationError, PyFormation};
use crate::final_value::{final_formation, FinalValueFailure, DEFAULT_REAL_PART_RTOL, DEFAULT_SEMISIMPLE_TOL};
use crate::formation::Formation;
use crate::rank::DEFAULT_RTOL;
use crate::simulate::{
    choose_step, AgentOrdering, BearingOperator, LaplacianBounds, SimOptions, Simulator, StepChoice,
    DEFAULT_SIM_RTOL, RK4_HALF_DISK_RADIUS,
};
use numpy::{IntoPyArray, PyArray2, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::time::Duration;

fn configuration<'a>(f: &Formation, p: &'a PyReadonlyArray2<'_, f64>, what: &str) -> PyResult<&'a [f64]> {
    let shape = p.shape();
    if shape != [f.n(), f.d()] {
        return Err(FormationError::new_err(format!(
            "{what} must have shape ({}, {}) like the target formation; got {:?}",
            f.n(),
            f.d(),
            shape
        )));
    }
    contiguous(p, what)
}

/// "auto" | "identity" | "hilbert" | "rcm": the operator's internal agent numbering (a memory
/// layout choice; results differ only by rounding).
pub(crate) fn parse_ordering(name: &str) -> PyResult<AgentOrdering> {
    match name {
        "auto" => Ok(AgentOrdering::Auto),
        "identity" => Ok(AgentOrdering::Identity),
        "hilbert" => Ok(AgentOrdering::Hilbert),
        "rcm" => Ok(AgentOrdering::ReverseCuthillMcKee),
        other => Err(FormationError::new_err(format!(
            "ordering must be 'auto', 'identity', 'hilbert' or 'rcm'; got {other:?}"
        ))),
    }
}

pub(crate) fn ordering_name(o: AgentOrdering) -> &'static str {
    match o {
        AgentOrdering::Auto => "auto",
        AgentOrdering::Identity => "identity",
        AgentOrdering::Hilbert => "hilbert",
        AgentOrdering::ReverseCuthillMcKee => "rcm",
    }
}

fn bounds_to_py<'py>(py: Python<'py>, b: &LaplacianBounds) -> PyResult<Bound<'py, PyDict>> {
    let out = PyDict::new(py);
    out.set_item("row_bound", b.row_bound)?;
    out.set_item("column_bound", b.column_bound)?;
    out.set_item("spectral_radius_bound", b.spectral_radius_bound)?;
    out.set_item("norm_bound", b.norm_bound)?;
    Ok(out)
}

fn step_to_py<'py>(py: Python<'py>, c: &StepChoice) -> PyResult<Bound<'py, PyDict>> {
    let out = PyDict::new(py);
    out.set_item("dt", c.dt)?;
    out.set_item("steps", c.steps)?;
    out.set_item("max_stable_dt", c.max_stable_dt)?;
    out.set_item("accuracy_dt", c.accuracy_dt)?;
    out.set_item("rtol", c.rtol)?;
    out.set_item("error_bound", c.error_bound)?;
    out.set_item("stability_radius", RK4_HALF_DISK_RADIUS)?;
    out.set_item("bounds", bounds_to_py(py, &c.bounds)?)?;
    Ok(out)
}

/// `max_seconds` of an `advance` call as a Duration (None: no limit); must be finite and > 0.
fn wall_time_budget(max_seconds: Option<f64>) -> PyResult<Option<Duration>> {
    match max_seconds {
        None => Ok(None),
        Some(s) if s.is_finite() && s > 0.0 => Ok(Some(Duration::from_secs_f64(s))),
        Some(s) => Err(FormationError::new_err(format!("max_seconds must be finite and > 0; got {s}"))),
    }
}

/// A resumable RK4 run of pdot = -L_B p (see `bearingrs.simulate` for the public API).
#[pyclass(name = "Simulator", module = "bearingrs._core")]
pub struct PySimulator {
    inner: Simulator,
    n: usize,
    d: usize,
}

#[pymethods]
impl PySimulator {
    #[new]
    #[pyo3(signature = (target, p0, t_end, dt = None, rtol = DEFAULT_SIM_RTOL, record_every = 1, record_positions = true, control_tol = None, ordering = "auto"))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        target: PyRef<'_, PyFormation>,
        p0: PyReadonlyArray2<'_, f64>,
        t_end: f64,
        dt: Option<f64>,
        rtol: f64,
        record_every: usize,
        record_positions: bool,
        control_tol: Option<f64>,
        ordering: &str,
    ) -> PyResult<Self> {
        let ordering = parse_ordering(ordering)?;
        let f = &target.inner;
        let p = configuration(f, &p0, "p0 (initial configuration)")?;
        let options = SimOptions {
            t_end,
            dt,
            rtol,
            record_every,
            record_positions,
            control_tol,
        };
        let inner = py.detach(|| Simulator::with_ordering(f, p, options, ordering))?;
        Ok(PySimulator {
            inner,
            n: f.n(),
            d: f.d(),
        })
    }

    /// Integrates up to `max_steps` steps or `max_seconds` of wall time, without the GIL.
    /// Returns True when the run is finished.
    #[pyo3(signature = (max_steps, max_seconds = None))]
    fn advance(&mut self, py: Python<'_>, max_steps: usize, max_seconds: Option<f64>) -> PyResult<bool> {
        let budget = wall_time_budget(max_seconds)?;
        let inner = &mut self.inner;
        Ok(py.detach(move || inner.advance(max_steps, budget)))
    }

    /// Appends the current state to the records unless it is already the last one.
    fn record_current(&mut self, py: Python<'_>) {
        let inner = &mut self.inner;
        py.detach(move || inner.record_current());
    }

    #[getter]
    fn step(&self) -> usize {
        self.inner.step()
    }
    #[getter]
    fn total_steps(&self) -> usize {
        self.inner.choice().steps
    }
    #[getter]
    fn time(&self) -> f64 {
        self.inner.time()
    }
    #[getter]
    fn finished(&self) -> bool {
        self.inner.finished()
    }
    #[getter]
    fn stop_reason(&self) -> Option<&'static str> {
        self.inner.stop_reason().map(|s| s.as_str())
    }
    fn step_info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let out = step_to_py(py, self.inner.choice())?;
        out.set_item("ordering", ordering_name(self.inner.operator().ordering()))?;
        Ok(out)
    }
    fn state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        matrix_to_py(py, self.inner.state().to_vec(), self.n, self.d)
    }
    /// The records so far: t, steps, positions ((k, n, d) or None), control_norm, bearing_error.
    fn records<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        records_to_py(py, self.inner.records(), self.n, self.d)
    }
}

fn records_to_py<'py>(py: Python<'py>, r: &Records, n: usize, d: usize) -> PyResult<Bound<'py, PyDict>> {
    let out = PyDict::new(py);
    let k = r.t.len();
    out.set_item("t", r.t.clone().into_pyarray(py))?;
    out.set_item(
        "steps",
        r.steps.iter().map(|&s| s as i64).collect::<Vec<_>>().into_pyarray(py),
    )?;
    if r.positions.is_empty() {
        out.set_item("positions", py.None())?;
    } else {
        out.set_item("positions", r.positions.clone().into_pyarray(py).reshape([k, n, d])?)?;
    }
    out.set_item("control_norm", r.control_norm.clone().into_pyarray(py))?;
    out.set_item("bearing_error", r.bearing_error.clone().into_pyarray(py))?;
    Ok(out)
}

fn stats_to_py<'py>(py: Python<'py>, sim: &AdaptiveSimulator) -> PyResult<Bound<'py, PyDict>> {
    let s: AdaptiveStats = sim.stats();
    let o = sim.options();
    let out = PyDict::new(py);
    out.set_item("method", "rk45")?;
    out.set_item("rtol", o.rtol)?;
    out.set_item("atol", o.atol)?;
    out.set_item("accepted_steps", s.accepted)?;
    out.set_item("rejected_steps", s.rejected)?;
    out.set_item("evaluations", s.evaluations)?;
    out.set_item("first_step", s.first_step)?;
    out.set_item("stable_first_step", s.stable_first_step)?;
    out.set_item("stability_radius", DP5_HALF_DISK_RADIUS)?;
    out.set_item("min_step", if s.accepted > 0 { s.min_step } else { f64::NAN })?;
    out.set_item("max_step", if s.accepted > 0 { s.max_step } else { f64::NAN })?;
    out.set_item("last_step", if s.accepted > 0 { s.last_step } else { f64::NAN })?;
    out.set_item("max_error_norm", s.max_error_norm)?;
    out.set_item("error_estimate", s.error_estimate)?;
    out.set_item("bounds", bounds_to_py(py, sim.bounds())?)?;
    out.set_item("ordering", ordering_name(sim.operator().ordering()))?;
    Ok(out)
}

/// A resumable Dormand–Prince 5(4) run of pdot = -L_B p (see `bearingrs.simulate`).
#[pyclass(name = "AdaptiveSimulator", module = "bearingrs._core")]
pub struct PyAdaptiveSimulator {
    inner: AdaptiveSimulator,
    n: usize,
    d: usize,
}

#[pymethods]
impl PyAdaptiveSimulator {
    #[new]
    #[pyo3(signature = (target, p0, t_end, rtol, atol, first_step = None, max_step = None, record_every = 1, record_positions = true, control_tol = None, ordering = "auto"))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        target: PyRef<'_, PyFormation>,
        p0: PyReadonlyArray2<'_, f64>,
        t_end: f64,
        rtol: f64,
        atol: f64,
        first_step: Option<f64>,
        max_step: Option<f64>,
        record_every: usize,
        record_positions: bool,
        control_tol: Option<f64>,
        ordering: &str,
    ) -> PyResult<Self> {
        let ordering = parse_ordering(ordering)?;
        let f = &target.inner;
        let p = configuration(f, &p0, "p0 (initial configuration)")?;
        let options = AdaptiveOptions {
            t_end,
            rtol,
            atol,
            first_step,
            max_step,
            record_every,
            record_positions,
            control_tol,
        };
        let inner = py.detach(|| AdaptiveSimulator::with_ordering(f, p, options, ordering))?;
        Ok(PyAdaptiveSimulator {
            inner,
            n: f.n(),
            d: f.d(),
        })
    }

    /// Integrates up to `max_steps` accepted steps or `max_seconds` of wall time, without the
    /// GIL. Returns True when the run is finished.
    #[pyo3(signature = (max_steps, max_seconds = None))]
    fn advance(&mut self, py: Python<'_>, max_steps: usize, max_seconds: Option<f64>) -> PyResult<bool> {
        let budget = wall_time_budget(max_seconds)?;
        let inner = &mut self.inner;
        Ok(py.detach(move || inner.advance(max_steps, budget)))
    }

    fn record_current(&mut self, py: Python<'_>) {
        let inner = &mut self.inner;
        py.detach(move || inner.record_current());
    }

    #[getter]
    fn step(&self) -> usize {
        self.inner.step()
    }
    #[getter]
    fn time(&self) -> f64 {
        self.inner.time()
    }
    #[getter]
    fn t_end(&self) -> f64 {
        self.inner.options().t_end
    }
    #[getter]
    fn finished(&self) -> bool {
        self.inner.finished()
    }
    #[getter]
    fn stop_reason(&self) -> Option<&'static str> {
        self.inner.stop_reason().map(|s| s.as_str())
    }
    fn step_info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        stats_to_py(py, &self.inner)
    }
    fn state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        matrix_to_py(py, self.inner.state().to_vec(), self.n, self.d)
    }
    fn records<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        records_to_py(py, self.inner.records(), self.n, self.d)
    }
}

/// Block-Gershgorin bounds on the spectral radius and 2-norm of L_B.
#[pyfunction]
fn laplacian_bounds<'py>(py: Python<'py>, target: PyRef<'_, PyFormation>) -> PyResult<Bound<'py, PyDict>> {
    let f = &target.inner;
    // One-off uses keep the user's numbering: a renumbering would cost more than it saves.
    let b = py.detach(|| BearingOperator::with_ordering(f, AgentOrdering::Identity).bounds());
    bounds_to_py(py, &b)
}

/// The RK4 step a run of length t_end would use (dt=None) or the checks on an explicit dt.
#[pyfunction]
#[pyo3(signature = (target, t_end, dt = None, rtol = DEFAULT_SIM_RTOL))]
fn choose_rk4_step<'py>(
    py: Python<'py>,
    target: PyRef<'_, PyFormation>,
    t_end: f64,
    dt: Option<f64>,
    rtol: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let f = &target.inner;
    let c = py.detach(|| choose_step(&BearingOperator::with_ordering(f, AgentOrdering::Identity), t_end, dt, rtol))?;
    step_to_py(py, &c)
}

/// L_B x applied matrix-free, x of shape (n, d).
#[pyfunction]
fn apply_bearing_laplacian<'py>(
    py: Python<'py>,
    target: PyRef<'_, PyFormation>,
    x: PyReadonlyArray2<'_, f64>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let f = &target.inner;
    let xs = configuration(f, &x, "x")?;
    f.check_configuration(xs, "x")?;
    let out = py.detach(|| {
        let op = BearingOperator::with_ordering(f, AgentOrdering::Identity);
        let mut out = vec![0.0; xs.len()];
        op.apply(xs, &mut out);
        out
    });
    matrix_to_py(py, out, f.n(), f.d())
}

fn failure_to_py<'py>(py: Python<'py>, failure: &FinalValueFailure) -> PyResult<Bound<'py, PyDict>> {
    let out = PyDict::new(py);
    match *failure {
        FinalValueFailure::ZeroEigenvalueNotSemisimple { sigma_min, tol } => {
            out.set_item("condition", "zero_eigenvalue_semisimple")?;
            out.set_item("value", sigma_min)?;
            out.set_item("tolerance", tol)?;
        }
        FinalValueFailure::NegativeRealPart { re, im, tol } => {
            out.set_item("condition", "nonzero_spectrum_in_open_right_half_plane")?;
            out.set_item("kind", "negative_real_part")?;
            out.set_item("eigenvalue", (re, im))?;
            out.set_item("tolerance", tol)?;
        }
        FinalValueFailure::OnImaginaryAxis { re, im, tol } => {
            out.set_item("condition", "nonzero_spectrum_in_open_right_half_plane")?;
            out.set_item("kind", "on_imaginary_axis")?;
            out.set_item("eigenvalue", (re, im))?;
            out.set_item("tolerance", tol)?;
        }
    }
    out.set_item("message", failure.describe())?;
    Ok(out)
}

/// Predicted lim p(t) for pdot = -L_B p (dense; see `crate::final_value`).
#[pyfunction(name = "final_formation")]
#[pyo3(signature = (target, p0, rank_rtol = DEFAULT_RTOL, semisimple_tol = DEFAULT_SEMISIMPLE_TOL, real_part_rtol = DEFAULT_REAL_PART_RTOL))]
fn final_formation_py<'py>(
    py: Python<'py>,
    target: PyRef<'_, PyFormation>,
    p0: PyReadonlyArray2<'_, f64>,
    rank_rtol: f64,
    semisimple_tol: f64,
    real_part_rtol: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let f = &target.inner;
    let p = configuration(f, &p0, "p0 (initial configuration)")?;
    let r = py.detach(|| final_formation(f, p, rank_rtol, semisimple_tol, real_part_rtol))?;
    let out = PyDict::new(py);
    out.set_item("laplacian", rank_decision_to_py(py, &r.laplacian)?)?;
    out.set_item("semisimplicity", r.semisimplicity)?;
    out.set_item("semisimple_tol", r.semisimple_tol)?;
    out.set_item("nonzero_eigenvalues", r.nonzero_eigenvalues.clone())?;
    out.set_item("min_real_part", r.min_real_part)?;
    out.set_item("real_part_tol", r.real_part_tol)?;
    match &r.failure {
        Some(fail) => out.set_item("failure", failure_to_py(py, fail)?)?,
        None => out.set_item("failure", py.None())?,
    }
    match r.positions {
        Some(pos) => out.set_item("positions", matrix_to_py(py, pos, f.n(), f.d())?)?,
        None => out.set_item("positions", py.None())?,
    }
    Ok(out)
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PySimulator>()?;
    m.add_class::<PyAdaptiveSimulator>()?;
    m.add("DP5_HALF_DISK_RADIUS", DP5_HALF_DISK_RADIUS)?;
    m.add("MIN_RTOL", MIN_RTOL)?;
    m.add_function(wrap_pyfunction!(laplacian_bounds, m)?)?;
    m.add_function(wrap_pyfunction!(choose_rk4_step, m)?)?;
    m.add_function(wrap_pyfunction!(apply_bearing_laplacian, m)?)?;
    m.add_function(wrap_pyfunction!(final_formation_py, m)?)?;
    m.add("RK4_HALF_DISK_RADIUS", RK4_HALF_DISK_RADIUS)?;
    m.add("DEFAULT_SIM_RTOL", DEFAULT_SIM_RTOL)?;
    m.add("DEFAULT_SEMISIMPLE_TOL", DEFAULT_SEMISIMPLE_TOL)?;
    m.add("DEFAULT_REAL_PART_RTOL", DEFAULT_REAL_PART_RTOL)?;
    Ok(())
}
