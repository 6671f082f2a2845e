//! Bindings for `crate::dynamics` (runs of the control law under RK4 or Dormand–Prince) and
//! `crate::final_value` (predicted final formation). Conversion and validation only; see those
//! modules for the maths. Every result is a frozen, typed class.

use super::{
    contiguous, matrix_to_py, rank_decision_to_py, FormationError, NumericalError, ParameterError,
    PyFormation,
};
use crate::dynamics::{
    choose_step, AgentOrdering, BearingNoise, BearingOnlyLaw, BearingOperator, ControlLaw,
    IntegratorInfo, LaplacianBounds, LawKind, LawSpec, LeaderPath, LeaderSource, LinearBearingLaw,
    Maneuver, Method, RecordPlan, Records, Rk4Form, ScaleKind, SimOptions, Simulator, StepChoice,
    VectorField, DEFAULT_DIVERGENCE_FACTOR, DEFAULT_MAX_RECORDS, DEFAULT_RECORD_BYTES,
    DEFAULT_SIM_RTOL, DP5_HALF_DISK_RADIUS, MIN_RTOL, RK4_HALF_DISK_RADIUS,
};
use crate::final_value::{
    final_formation, FinalFormation, FinalValueFailure, DEFAULT_REAL_PART_RTOL,
    DEFAULT_SEMISIMPLE_TOL,
};
use crate::formation::Formation;
use crate::rank::DEFAULT_RTOL;
use faer::c64;
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayMethods, PyReadonlyArray2,
    PyUntypedArrayMethods,
};
use pyo3::create_exception;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyComplex, PyDict, PyInt};
use std::sync::{Arc, Mutex};
use std::time::Duration;

create_exception!(
    _core,
    NoFinalFormationError,
    NumericalError,
    "`FinalFormation.require()` when lim p(t) does not exist (or cannot be certified)."
);

fn configuration<'a>(
    f: &Formation,
    p: &'a PyReadonlyArray2<'_, f64>,
    what: &str,
) -> PyResult<&'a [f64]> {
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

/// "auto" | "identity" | "hilbert" | "rcm": the internal agent numbering (a memory layout
/// choice; results differ only by rounding).
pub(crate) fn parse_ordering(name: &str) -> PyResult<AgentOrdering> {
    AgentOrdering::from_name(name).ok_or_else(|| {
        ParameterError::new_err(format!(
            "ordering must be 'auto', 'identity', 'hilbert' or 'rcm'; got {name:?}"
        ))
    })
}

/// `max_seconds` of an `advance` call as a Duration: None or +inf = no limit; otherwise > 0
/// (values beyond what a Duration holds are clamped to its maximum, i.e. no limit).
fn wall_time_budget(max_seconds: Option<f64>) -> PyResult<Option<Duration>> {
    match max_seconds {
        None => Ok(None),
        Some(s) if s > 0.0 => Ok(Some(
            Duration::try_from_secs_f64(s).unwrap_or(Duration::MAX),
        )),
        Some(s) => Err(ParameterError::new_err(format!(
            "max_seconds must be > 0 (inf: no limit); got {s}"
        ))),
    }
}

/// A non-negative Python int as a step count (clamped to usize::MAX); anything else is a
/// ParameterError.
fn step_count(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<usize> {
    if obj.is_instance_of::<PyBool>() || !obj.is_instance_of::<PyInt>() {
        return Err(ParameterError::new_err(format!(
            "{what} must be an integer; got {obj}"
        )));
    }
    if let Ok(v) = obj.extract::<u64>() {
        return Ok(usize::try_from(v).unwrap_or(usize::MAX));
    }
    if obj.extract::<i64>().is_ok() || obj.lt(0)? {
        return Err(ParameterError::new_err(format!(
            "{what} must be >= 0; got {obj}"
        )));
    }
    Ok(usize::MAX)
}

fn optional_count(obj: Option<&Bound<'_, PyAny>>, what: &str) -> PyResult<Option<usize>> {
    obj.map(|v| step_count(v, what)).transpose()
}

/// Equality of the plain-data results: every field equal, NaN equal to NaN (a field that does
/// not apply is NaN on both sides). Compares the exact Debug renderings (shortest round-trip
/// form of every f64), so it can never raise.
macro_rules! data_eq {
    ($($t:ty),*) => {$(
        impl PartialEq for $t {
            fn eq(&self, other: &Self) -> bool {
                format!("{self:?}") == format!("{other:?}")
            }
        }
    )*};
}
data_eq!(PyLaplacianBounds, PyStepChoice, PyStepInfo);

/// Block-Gershgorin bounds on L_B (see `crate::dynamics::LaplacianBounds`).
#[pyclass(
    name = "LaplacianBounds",
    module = "bearingrs._core",
    frozen,
    eq,
    get_all
)]
#[derive(Clone, Debug)]
pub struct PyLaplacianBounds {
    /// max_i (||D_i||_2 + out-degree_i).
    row_bound: f64,
    /// max_j (||D_j||_2 + in-degree_j).
    column_bound: f64,
    /// min(row_bound, column_bound) >= the spectral radius of L_B.
    spectral_radius_bound: f64,
    /// sqrt(row_bound * column_bound) >= ||L_B||_2.
    norm_bound: f64,
}

impl From<&LaplacianBounds> for PyLaplacianBounds {
    fn from(b: &LaplacianBounds) -> Self {
        PyLaplacianBounds {
            row_bound: b.row_bound,
            column_bound: b.column_bound,
            spectral_radius_bound: b.spectral_radius_bound,
            norm_bound: b.norm_bound,
        }
    }
}

#[pymethods]
impl PyLaplacianBounds {
    fn __repr__(&self) -> String {
        format!(
            "LaplacianBounds(spectral_radius_bound={:.6e}, norm_bound={:.6e})",
            self.spectral_radius_bound, self.norm_bound
        )
    }
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let out = PyDict::new(py);
        out.set_item("row_bound", self.row_bound)?;
        out.set_item("column_bound", self.column_bound)?;
        out.set_item("spectral_radius_bound", self.spectral_radius_bound)?;
        out.set_item("norm_bound", self.norm_bound)?;
        Ok(out)
    }
}

/// The RK4 step a run uses and what it guarantees (see `crate::dynamics::StepChoice`).
#[pyclass(
    name = "Rk4StepChoice",
    module = "bearingrs._core",
    frozen,
    eq,
    get_all
)]
#[derive(Clone, Debug)]
pub struct PyStepChoice {
    dt: f64,
    steps: usize,
    max_stable_dt: f64,
    accuracy_dt: f64,
    rtol: f64,
    error_bound: f64,
    stability_radius: f64,
    bounds: PyLaplacianBounds,
}

fn laplacian_of(c: &StepChoice) -> PyLaplacianBounds {
    c.bounds.laplacian.as_ref().map_or(
        PyLaplacianBounds {
            row_bound: f64::NAN,
            column_bound: f64::NAN,
            spectral_radius_bound: c.bounds.spectral_radius_bound,
            norm_bound: c.bounds.lipschitz_bound,
        },
        PyLaplacianBounds::from,
    )
}

impl From<&StepChoice> for PyStepChoice {
    fn from(c: &StepChoice) -> Self {
        PyStepChoice {
            dt: c.dt,
            steps: c.steps,
            max_stable_dt: c.max_stable_dt,
            accuracy_dt: c.accuracy_dt,
            rtol: c.rtol,
            error_bound: c.error_bound,
            stability_radius: RK4_HALF_DISK_RADIUS,
            bounds: laplacian_of(c),
        }
    }
}

#[pymethods]
impl PyStepChoice {
    fn __repr__(&self) -> String {
        format!(
            "Rk4StepChoice(dt={:.6e}, steps={}, max_stable_dt={:.6e}, error_bound={:.3e})",
            self.dt, self.steps, self.max_stable_dt, self.error_bound
        )
    }
}

/// What a run's integrator did so far: both methods report the same fields (NaN / 0 where a
/// field does not apply, as documented per field in `bearingrs._core.pyi`).
#[pyclass(name = "StepInfo", module = "bearingrs._core", frozen, eq, get_all)]
#[derive(Clone, Debug)]
pub struct PyStepInfo {
    method: &'static str,
    ordering: &'static str,
    rtol: f64,
    atol: f64,
    dt: f64,
    steps: usize,
    accepted_steps: usize,
    rejected_steps: usize,
    evaluations: usize,
    max_stable_dt: f64,
    stability_radius: f64,
    accuracy_dt: f64,
    error_bound: f64,
    error_estimate: f64,
    first_step: f64,
    min_step: f64,
    max_step: f64,
    last_step: f64,
    max_error_norm: f64,
    bounds: PyLaplacianBounds,
    max_records: Option<usize>,
    record_every: Option<usize>,
    memory_limit: Option<u64>,
    divergence_threshold: f64,
}

#[pymethods]
impl PyStepInfo {
    fn __repr__(&self) -> String {
        format!(
            "StepInfo(method={:?}, accepted_steps={}, rejected_steps={}, dt={:.6e}, ordering={:?})",
            self.method, self.accepted_steps, self.rejected_steps, self.dt, self.ordering
        )
    }
}

fn step_info(sim: &Simulator<ControlLaw>) -> PyStepInfo {
    let ordering = sim.operator().ordering().name();
    let (max_records, record_every) = match sim.record_plan() {
        RecordPlan::Spread(k) => (Some(k), None),
        RecordPlan::Every(k) => (None, Some(k)),
        RecordPlan::Times(_) => (None, None),
    };
    let o = sim.options();
    let laplacian = sim.field().bounds().laplacian;
    let bounds = laplacian
        .as_ref()
        .map(PyLaplacianBounds::from)
        .unwrap_or(PyLaplacianBounds {
            row_bound: f64::NAN,
            column_bound: f64::NAN,
            spectral_radius_bound: sim.field().bounds().spectral_radius_bound,
            norm_bound: sim.field().bounds().lipschitz_bound,
        });
    let common = PyStepInfo {
        method: sim.method_name(),
        ordering,
        rtol: o.rtol,
        atol: f64::NAN,
        dt: f64::NAN,
        steps: 0,
        accepted_steps: sim.step(),
        rejected_steps: 0,
        evaluations: sim.evaluations(),
        max_stable_dt: f64::NAN,
        stability_radius: f64::NAN,
        accuracy_dt: f64::NAN,
        error_bound: f64::NAN,
        error_estimate: f64::NAN,
        first_step: f64::NAN,
        min_step: f64::NAN,
        max_step: f64::NAN,
        last_step: f64::NAN,
        max_error_norm: f64::NAN,
        bounds,
        max_records,
        record_every,
        memory_limit: sim.memory_limit(),
        divergence_threshold: sim.divergence_threshold(),
    };
    match sim.info() {
        IntegratorInfo::Rk4(c) => PyStepInfo {
            dt: c.dt,
            steps: c.steps,
            max_stable_dt: c.max_stable_dt,
            stability_radius: RK4_HALF_DISK_RADIUS,
            accuracy_dt: c.accuracy_dt,
            error_bound: c.error_bound,
            error_estimate: c.error_bound,
            first_step: c.dt,
            min_step: c.dt,
            max_step: c.dt,
            last_step: c.dt,
            ..common
        },
        IntegratorInfo::Dopri5(s) => {
            let some = |v: f64| if s.accepted > 0 { v } else { f64::NAN };
            let atol = match o.method {
                Method::Dopri5 { atol, .. } => atol,
                Method::Rk4 { .. } => f64::NAN,
            };
            PyStepInfo {
                atol,
                dt: if s.accepted > 0 {
                    sim.time() / s.accepted as f64
                } else {
                    f64::NAN
                },
                steps: s.accepted,
                rejected_steps: s.rejected,
                max_stable_dt: s.stable_first_step,
                stability_radius: DP5_HALF_DISK_RADIUS,
                error_estimate: s.error_estimate,
                first_step: s.first_step,
                min_step: some(s.min_step),
                max_step: some(s.max_step),
                last_step: some(s.last_step),
                max_error_norm: s.max_error_norm,
                ..common
            }
        }
    }
}

/// The records of a run: t (k,), steps (k,), positions (k, n, d) or None, control_norm (k,),
/// bearing_error (k,).
#[pyclass(
    name = "SimulationRecords",
    module = "bearingrs._core",
    frozen,
    get_all
)]
pub struct PyRecords {
    t: Py<PyArray1<f64>>,
    steps: Py<PyArray1<i64>>,
    positions: Option<Py<PyArray3<f64>>>,
    control_norm: Py<PyArray1<f64>>,
    bearing_error: Py<PyArray1<f64>>,
}

impl PyRecords {
    /// Moves the vectors into numpy arrays (no copy of the positions).
    fn from_records(
        py: Python<'_>,
        r: Records,
        with_positions: bool,
        n: usize,
        d: usize,
    ) -> PyResult<Self> {
        let k = r.t.len();
        let positions = if with_positions {
            Some(r.positions.into_pyarray(py).reshape([k, n, d])?.unbind())
        } else {
            None
        };
        Ok(PyRecords {
            t: r.t.into_pyarray(py).unbind(),
            steps: r
                .steps
                .into_iter()
                .map(|s| s as i64)
                .collect::<Vec<_>>()
                .into_pyarray(py)
                .unbind(),
            positions,
            control_norm: r.control_norm.into_pyarray(py).unbind(),
            bearing_error: r.bearing_error.into_pyarray(py).unbind(),
        })
    }
}

#[pymethods]
impl PyRecords {
    fn __len__(&self, py: Python<'_>) -> usize {
        self.t.bind(py).len()
    }
    fn __repr__(&self, py: Python<'_>) -> String {
        format!(
            "SimulationRecords(records={}, positions={})",
            self.t.bind(py).len(),
            if self.positions.is_some() {
                "recorded"
            } else {
                "None"
            }
        )
    }
    /// Element-wise equality of every array (False for other types; never raises).
    fn __eq__(&self, py: Python<'_>, other: &Bound<'_, PyAny>) -> bool {
        let Ok(other) = other.cast::<PyRecords>() else {
            return false;
        };
        let o = other.get();
        let same1 = |a: &Py<PyArray1<f64>>, b: &Py<PyArray1<f64>>| {
            a.bind(py).to_vec().ok() == b.bind(py).to_vec().ok()
        };
        let steps = self.steps.bind(py).to_vec().ok() == o.steps.bind(py).to_vec().ok();
        let positions = match (&self.positions, &o.positions) {
            (None, None) => true,
            (Some(a), Some(b)) => {
                a.bind(py).shape() == b.bind(py).shape()
                    && a.bind(py).to_vec().ok() == b.bind(py).to_vec().ok()
            }
            _ => false,
        };
        steps
            && positions
            && same1(&self.t, &o.t)
            && same1(&self.control_norm, &o.control_norm)
            && same1(&self.bearing_error, &o.bearing_error)
    }
}

/// A resumable run of the control law (3), pdot = -L_B p, with fixed-step RK4 or adaptive
/// Dormand–Prince 5(4) under one driver (see `bearingrs.simulate` for the public API).
#[pyclass(name = "Simulator", module = "bearingrs._core")]
pub struct PySimulator {
    inner: Simulator<ControlLaw>,
    n: usize,
    d: usize,
    /// The exception a Python `leader_positions` raised (re-raised as is).
    callback_error: Arc<Mutex<Option<PyErr>>>,
}

impl PySimulator {
    /// A core error, or the exception the leader callback raised that caused it.
    fn error(&self, e: crate::error::BearingError) -> PyErr {
        match self.callback_error.lock().ok().and_then(|mut g| g.take()) {
            Some(py_err) => py_err,
            None => e.into(),
        }
    }
}

/// Leader positions from a Python function t -> (n_l, d), called with the GIL at the stage
/// times; every result is checked (shape, finite) and a failure stops the run with a clear error.
struct PythonLeaderPath {
    func: Py<PyAny>,
    rows: usize,
    d: usize,
    error: Arc<Mutex<Option<PyErr>>>,
}

impl LeaderPath for PythonLeaderPath {
    fn positions(&self, t: f64, out: &mut [f64]) -> crate::error::Result<()> {
        Python::attach(|py| -> crate::error::Result<()> {
            let fail = |py_err: Option<PyErr>, message: String| {
                if let (Some(e), Ok(mut slot)) = (py_err, self.error.lock()) {
                    *slot = Some(e);
                }
                crate::error::BearingError::parameter(message)
            };
            let value = match self.func.bind(py).call1((t,)) {
                Ok(v) => v,
                Err(e) => {
                    let message = format!("leader_positions({t}) raised {e}");
                    return Err(fail(Some(e), message));
                }
            };
            let shape_error = |shape: String| {
                format!(
                    "leader_positions({t}) must return an array of shape ({}, {}) (one row per leader, in the \
                     order of `leaders`); got shape {shape}",
                    self.rows, self.d
                )
            };
            let array = py
                .import("numpy")
                .and_then(|np| {
                    let kwargs = PyDict::new(py);
                    kwargs.set_item("dtype", "float64")?;
                    np.call_method("asarray", (&value,), Some(&kwargs))
                })
                .map_err(|_| {
                    fail(
                        None,
                        format!(
                            "leader_positions({t}) must return an array of shape ({}, {}) of numbers; got {}",
                            self.rows,
                            self.d,
                            value.get_type()
                        ),
                    )
                })?;
            let shape = array
                .getattr("shape")
                .map(|s| s.to_string())
                .unwrap_or_default();
            let array = array
                .cast::<PyArray2<f64>>()
                .map_err(|_| fail(None, shape_error(shape.clone())))?;
            if array.shape() != [self.rows, self.d] {
                return Err(fail(None, shape_error(shape)));
            }
            let values = array
                .to_vec()
                .map_err(|_| fail(None, shape_error(String::new())))?;
            if let Some(k) = values.iter().position(|v| !v.is_finite()) {
                return Err(fail(
                    None,
                    format!(
                        "leader_positions({t}) returned the non-finite value {} (row {}, column {})",
                        values[k],
                        k / self.d.max(1),
                        k % self.d.max(1)
                    ),
                ));
            }
            out.copy_from_slice(&values);
            Ok(())
        })
    }
}

/// A translation + scaling maneuver of the leaders, p_l(t) = c + v t + s(t) (p_l(0) - c) with
/// s(t) = exp(rate t) ("exponential") or 1 + rate t ("linear"); c = `center`, by default the
/// centroid of the leaders' initial positions (see `bearingrs.maneuver`).
#[pyclass(name = "Maneuver", module = "bearingrs._core", frozen)]
#[derive(Clone)]
pub struct PyManeuver {
    inner: Maneuver,
}

#[pymethods]
impl PyManeuver {
    #[new]
    #[pyo3(signature = (velocity = None, rate = 0.0, kind = "exponential", center = None))]
    fn new(
        velocity: Option<Vec<f64>>,
        rate: f64,
        kind: &str,
        center: Option<Vec<f64>>,
    ) -> PyResult<Self> {
        let kind = match kind {
            "exponential" => ScaleKind::Exponential,
            "linear" => ScaleKind::Linear,
            _ => {
                return Err(ParameterError::new_err(format!(
                    "kind must be 'exponential' (s(t) = exp(rate t)) or 'linear' (s(t) = 1 + rate t); got {kind:?}"
                )))
            }
        };
        let inner = Maneuver {
            velocity: velocity.unwrap_or_default(),
            rate,
            kind,
            center,
        };
        let finite = inner
            .velocity
            .iter()
            .chain(inner.center.iter().flatten())
            .all(|v| v.is_finite());
        if !finite || !rate.is_finite() {
            return Err(ParameterError::new_err(
                "the maneuver's velocity, rate and center must be finite",
            ));
        }
        Ok(PyManeuver { inner })
    }
    /// v, or None (no translation).
    #[getter]
    fn velocity<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray1<f64>>> {
        (!self.inner.velocity.is_empty()).then(|| self.inner.velocity.clone().into_pyarray(py))
    }
    #[getter]
    fn rate(&self) -> f64 {
        self.inner.rate
    }
    #[getter]
    fn kind(&self) -> &'static str {
        match self.inner.kind {
            ScaleKind::Exponential => "exponential",
            ScaleKind::Linear => "linear",
        }
    }
    /// c, or None (the centroid of the leaders' initial positions).
    #[getter]
    fn center<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray1<f64>>> {
        self.inner.center.clone().map(|c| c.into_pyarray(py))
    }
    /// s(t).
    fn scale_at(&self, t: f64) -> f64 {
        self.inner.scale_at(t)
    }
    /// p_l(t) for leaders starting at `start` (n_l, d).
    fn positions<'py>(
        &self,
        py: Python<'py>,
        start: PyReadonlyArray2<'_, f64>,
        t: f64,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let shape = start.shape();
        let (rows, d) = (shape[0], shape[1]);
        let values = start.as_array().iter().copied().collect::<Vec<f64>>();
        let path = self.inner.path(&values, d)?;
        let mut out = vec![0.0; rows * d];
        path.positions(t, &mut out)?;
        matrix_to_py(py, out, rows, d)
    }
    fn __repr__(&self) -> String {
        format!(
            "Maneuver(velocity={:?}, rate={}, kind={:?}, center={:?})",
            self.inner.velocity,
            self.inner.rate,
            self.kind(),
            self.inner.center
        )
    }
    fn __eq__(&self, other: &Bound<'_, PyAny>) -> bool {
        other
            .cast::<PyManeuver>()
            .is_ok_and(|o| o.get().inner == self.inner)
    }
    fn __hash__(&self) -> u64 {
        use std::hash::{Hash, Hasher};
        let mut h = std::collections::hash_map::DefaultHasher::new();
        format!("{:?}", self.inner).hash(&mut h);
        h.finish()
    }
}

/// Leader indices from a Python sequence of ints (negative or non-int: ParameterError).
fn leader_indices(obj: &Bound<'_, PyAny>) -> PyResult<Vec<usize>> {
    let mut out = Vec::new();
    for item in obj.try_iter().map_err(|_| {
        ParameterError::new_err(format!(
            "leaders must be a sequence of agent indices; got {obj}"
        ))
    })? {
        let item = item?;
        if item.is_instance_of::<PyBool>() {
            return Err(ParameterError::new_err(format!(
                "leaders must hold agent indices (ints); got {item}"
            )));
        }
        let v: i64 = item
            .call_method0("__index__")
            .and_then(|v| v.extract())
            .map_err(|_| {
                ParameterError::new_err(format!(
                    "leaders must hold agent indices (ints); got {item}"
                ))
            })?;
        if v < 0 {
            return Err(ParameterError::new_err(format!(
                "leader index {v} is out of range (indices are >= 0)"
            )));
        }
        out.push(usize::try_from(v).unwrap_or(usize::MAX));
    }
    Ok(out)
}

#[pymethods]
impl PySimulator {
    #[new]
    #[pyo3(signature = (target, p0, t_end, *, method = "rk4", dt = None, rtol = DEFAULT_SIM_RTOL, atol = None, first_step = None, max_step = None, record_every = None, max_records = None, record_positions = true, control_tol = None, ordering = "auto", memory_limit = None, divergence_factor = DEFAULT_DIVERGENCE_FACTOR, law = "linear", leaders = None, leader_positions = None, bearing_noise = None, seed = None, collision_distance = None, t_eval = None, dynamics = "single-integrator", kp = None, kv = None, v0 = None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        target: PyRef<'_, PyFormation>,
        p0: PyReadonlyArray2<'_, f64>,
        t_end: f64,
        method: &str,
        dt: Option<f64>,
        rtol: f64,
        atol: Option<f64>,
        first_step: Option<f64>,
        max_step: Option<f64>,
        record_every: Option<Bound<'_, PyAny>>,
        max_records: Option<Bound<'_, PyAny>>,
        record_positions: bool,
        control_tol: Option<f64>,
        ordering: &str,
        memory_limit: Option<Bound<'_, PyAny>>,
        divergence_factor: f64,
        law: &str,
        leaders: Option<Bound<'_, PyAny>>,
        leader_positions: Option<Bound<'_, PyAny>>,
        bearing_noise: Option<f64>,
        seed: Option<Bound<'_, PyAny>>,
        collision_distance: Option<f64>,
        t_eval: Option<Vec<f64>>,
        dynamics: &str,
        kp: Option<f64>,
        kv: Option<f64>,
        v0: Option<PyReadonlyArray2<'_, f64>>,
    ) -> PyResult<Self> {
        let kind = LawKind::from_name(law).ok_or_else(|| {
            ParameterError::new_err(format!(
                "law must be 'linear' (pdot_i = -sum_j P_g*_ij (p_i - p_j), the default), 'bearing-only' \
                 (pdot_i = -sum_j P_g_ij(t) g*_ij) or 'tracking' (zero-lag maneuver tracking with leaders); got {law:?}"
            ))
        })?;
        let second_order = match dynamics.to_ascii_lowercase().replace('_', "-").as_str() {
            "single-integrator" => {
                if kv.is_some() || v0.is_some() {
                    return Err(ParameterError::new_err(
                        "kv and v0 apply to dynamics='double-integrator'",
                    ));
                }
                None
            }
            "double-integrator" => {
                let v0 = match v0 {
                    None => None,
                    Some(v) => {
                        let shape = v.shape();
                        if shape != [target.inner.n(), target.inner.d()] {
                            return Err(ParameterError::new_err(format!(
                                "v0 (initial velocities) must have shape ({}, {}); got {:?}",
                                target.inner.n(),
                                target.inner.d(),
                                shape
                            )));
                        }
                        Some(v.as_array().iter().copied().collect::<Vec<f64>>())
                    }
                };
                Some(crate::dynamics::SecondOrderSpec {
                    kp: kp.unwrap_or(1.0),
                    kv: kv.unwrap_or(2.0),
                    v0,
                })
            }
            _ => {
                return Err(ParameterError::new_err(format!(
                    "dynamics must be 'single-integrator' (pdot = u, the default) or 'double-integrator' \
                     (pddot = k_p u - k_v pdot); got {dynamics:?}"
                )))
            }
        };
        let callback_error = Arc::new(Mutex::new(None));
        let leaders = match (leaders, leader_positions) {
            (None, None) => None,
            (None, Some(_)) => {
                return Err(ParameterError::new_err(
                    "leader_positions needs leaders (the indices of the agents it moves)",
                ))
            }
            (Some(l), source) => {
                let l = leader_indices(&l)?;
                let source = match source {
                    None => LeaderSource::Maneuver(Maneuver::hold()),
                    Some(obj) => {
                        if let Ok(m) = obj.cast::<PyManeuver>() {
                            LeaderSource::Maneuver(m.get().inner.clone())
                        } else if obj.is_callable() {
                            LeaderSource::Path(Box::new(PythonLeaderPath {
                                func: obj.unbind(),
                                rows: l.len(),
                                d: target.inner.d(),
                                error: callback_error.clone(),
                            }))
                        } else {
                            return Err(ParameterError::new_err(format!(
                                "leader_positions must be None (static leaders), a bearingrs.maneuver object or a \
                                 function t -> (n_leaders, d) array; got {}",
                                obj.get_type()
                            )));
                        }
                    }
                };
                Some((l, source))
            }
        };
        let noise = match (bearing_noise, seed) {
            (None, None) => None,
            (None, Some(_)) => {
                return Err(ParameterError::new_err(
                    "seed seeds the bearing noise: give bearing_noise=sigma too",
                ))
            }
            (Some(sigma), seed) => {
                let seed = match seed {
                    None => 0,
                    Some(s) => {
                        if s.is_instance_of::<PyBool>() || !s.is_instance_of::<PyInt>() {
                            return Err(ParameterError::new_err(format!(
                                "seed must be an integer in [0, 2^64); got {s}"
                            )));
                        }
                        s.extract::<u64>().map_err(|_| {
                            ParameterError::new_err(format!(
                                "seed must be an integer in [0, 2^64); got {s}"
                            ))
                        })?
                    }
                };
                let noise = BearingNoise { sigma, seed };
                noise.validate()?;
                Some(noise)
            }
        };
        let spec = LawSpec {
            kind,
            leaders,
            noise,
            collision_distance,
            gain: if second_order.is_some() { None } else { kp },
            second_order,
        };
        let ordering = parse_ordering(ordering)?;
        let f = &target.inner;
        let p = configuration(f, &p0, "p0 (initial configuration)")?;
        let lower = method.to_ascii_lowercase();
        // "rk4-classic": the same RK4 through the generic four-stage form (benchmarks of the
        // Horner specialisation; results differ only by rounding).
        let rk4_form = if lower == "rk4-classic" {
            Rk4Form::Classic
        } else {
            Rk4Form::Auto
        };
        let method = match lower.as_str() {
            "rk4" | "rk4-classic" => {
                for (name, v) in [("atol", atol), ("first_step", first_step), ("max_step", max_step)] {
                    if v.is_some() {
                        return Err(ParameterError::new_err(format!(
                            "{name} applies to method='rk45' only (rk4 uses dt and rtol)"
                        )));
                    }
                }
                Method::Rk4 { dt }
            }
            "rk45" => {
                if dt.is_some() {
                    return Err(ParameterError::new_err(
                        "dt is the fixed step of method='rk4'; method='rk45' chooses its own steps (bound them with \
                         first_step / max_step)",
                    ));
                }
                Method::Dopri5 {
                    atol: atol.unwrap_or_else(|| default_atol(f, p, rtol)),
                    first_step,
                    max_step,
                }
            }
            _ => {
                return Err(ParameterError::new_err(format!(
                    "method must be 'rk45' (adaptive Dormand-Prince) or 'rk4' (fixed step, the default); got {method:?}"
                )))
            }
        };
        let options = SimOptions {
            t_end,
            method,
            rtol,
            record_every: optional_count(record_every.as_ref(), "record_every")?,
            max_records: optional_count(max_records.as_ref(), "max_records")?,
            record_positions,
            control_tol,
            memory_limit: optional_count(memory_limit.as_ref(), "memory_limit")?.map(|b| b as u64),
            divergence_factor,
            rk4_form,
            t_eval,
        };
        let inner =
            match super::guard::detach(py, || Simulator::with_law(f, p, options, ordering, spec)) {
                Ok(s) => s,
                Err(e) => {
                    return Err(
                        match callback_error.lock().ok().and_then(|mut g| g.take()) {
                            Some(py_err) => py_err,
                            None => e.into(),
                        },
                    )
                }
            };
        Ok(PySimulator {
            inner,
            n: f.n(),
            d: f.d(),
            callback_error,
        })
    }

    /// Integrates up to `max_steps` accepted steps or `max_seconds` of wall time (None or inf:
    /// no limit), without the GIL. Returns True when the run is finished.
    #[pyo3(signature = (max_steps, max_seconds = None))]
    fn advance(
        &mut self,
        py: Python<'_>,
        max_steps: &Bound<'_, PyAny>,
        max_seconds: Option<f64>,
    ) -> PyResult<bool> {
        let steps = step_count(max_steps, "max_steps")?;
        let budget = wall_time_budget(max_seconds)?;
        let inner = &mut self.inner;
        super::guard::detach(py, move || inner.advance(steps, budget)).map_err(|e| self.error(e))
    }

    /// Appends the current state to the records unless it is already the last one.
    fn record_current(&mut self, py: Python<'_>) -> PyResult<()> {
        let inner = &mut self.inner;
        Ok(super::guard::detach(py, move || inner.record_current())?)
    }

    /// Accepted steps so far.
    #[getter]
    fn step(&self) -> usize {
        self.inner.step()
    }
    /// The planned number of steps (RK4), None for rk45.
    #[getter]
    fn total_steps(&self) -> Option<usize> {
        self.inner.planned_steps()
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
    fn method(&self) -> &'static str {
        self.inner.method_name()
    }
    #[getter]
    fn finished(&self) -> bool {
        self.inner.finished()
    }
    #[getter]
    fn stop_reason(&self) -> Option<&'static str> {
        self.inner.stop_reason().map(|s| s.as_str())
    }
    /// "linear" or "bearing-only".
    #[getter]
    fn law(&self) -> &'static str {
        self.inner.field().kind().name()
    }
    /// "single-integrator" or "double-integrator".
    #[getter]
    fn dynamics(&self) -> &'static str {
        match self.inner.field().second_order_gains() {
            Some(_) => "double-integrator",
            None => "single-integrator",
        }
    }
    /// (k_p, k_v) of double-integrator agents, (k_p, None) of the tracking law, else None.
    #[getter]
    fn gains(&self) -> Option<(f64, Option<f64>)> {
        let field = self.inner.field();
        match (field.second_order_gains(), field.tracking_gain()) {
            (Some((kp, kv)), _) => Some((kp, Some(kv))),
            (None, Some(kp)) => Some((kp, None)),
            _ => None,
        }
    }
    /// The current velocities (n, d) of double-integrator agents, None for single integrators.
    fn velocities<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyArray2<f64>>>> {
        match self.inner.velocity() {
            None => Ok(None),
            Some(v) => Ok(Some(matrix_to_py(py, v, self.n, self.d)?)),
        }
    }
    /// The leader agents (None without leaders).
    #[getter]
    fn leaders(&self) -> Option<Vec<usize>> {
        let l = self.inner.field().leaders();
        (!l.is_empty()).then(|| l.to_vec())
    }
    /// The bearing-only law's collision distance (None for the linear law).
    #[getter]
    fn collision_distance(&self) -> Option<f64> {
        self.inner.field().collision_distance()
    }
    /// (i, j, distance, t) of the collision that stopped the run, else None.
    #[getter]
    fn collision(&self) -> Option<(usize, usize, f64, f64)> {
        self.inner
            .collision()
            .map(|c| (c.agents[0], c.agents[1], c.distance, c.t))
    }
    fn step_info(&self) -> PyStepInfo {
        step_info(&self.inner)
    }
    fn state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        matrix_to_py(py, self.inner.state_vec(), self.n, self.d)
    }
    /// A copy of the records so far.
    fn records(&mut self, py: Python<'_>) -> PyResult<PyRecords> {
        let r = self.inner.records().clone();
        PyRecords::from_records(py, r, self.inner.options().record_positions, self.n, self.d)
    }
    /// The records so far, moved out without a copy (the simulator keeps none afterwards).
    fn take_records(&mut self, py: Python<'_>) -> PyResult<PyRecords> {
        let r = self.inner.take_records();
        PyRecords::from_records(py, r, self.inner.options().record_positions, self.n, self.d)
    }
    fn __repr__(&self) -> String {
        format!(
            "Simulator(method={:?}, n={}, d={}, t={:.6e}, step={}, stop_reason={:?})",
            self.inner.method_name(),
            self.n,
            self.d,
            self.inner.time(),
            self.inner.step(),
            self.inner.stop_reason().map(|s| s.as_str())
        )
    }
}

/// rtol times the formation's size (largest |coordinate| of p0, else of the target, else 1):
/// errors are measured against the size of the formation, so a coordinate that happens to be
/// near 0 is not asked for more accuracy than the others.
fn default_atol(f: &Formation, p0: &[f64], rtol: f64) -> f64 {
    let largest = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let mut scale = largest(p0);
    if scale.is_nan() || scale <= 0.0 {
        scale = largest(f.positions());
    }
    rtol * if scale > 0.0 && scale.is_finite() {
        scale
    } else {
        1.0
    }
}

/// Block-Gershgorin bounds on the spectral radius and 2-norm of L_B.
#[pyfunction]
fn laplacian_bounds(py: Python<'_>, target: PyRef<'_, PyFormation>) -> PyLaplacianBounds {
    let f = &target.inner;
    // One-off uses keep the user's numbering: a renumbering would cost more than it saves.
    let b = super::guard::detach(py, || {
        BearingOperator::with_ordering(f, AgentOrdering::Identity).bounds()
    });
    PyLaplacianBounds::from(&b)
}

/// The RK4 step a run of length t_end would use (dt=None) or the checks on an explicit dt.
#[pyfunction]
#[pyo3(signature = (target, t_end, dt = None, rtol = DEFAULT_SIM_RTOL))]
fn choose_rk4_step(
    py: Python<'_>,
    target: PyRef<'_, PyFormation>,
    t_end: f64,
    dt: Option<f64>,
    rtol: f64,
) -> PyResult<PyStepChoice> {
    let f = &target.inner;
    let c = super::guard::detach(py, || {
        let law = LinearBearingLaw::new(f, AgentOrdering::Identity);
        choose_step(&law.bounds(), true, t_end, dt, rtol)
    })?;
    Ok(PyStepChoice::from(&c))
}

/// The bearing-only field u_i = -sum_j P_{g_ij} g*_ij at positions p (n, d) (user order;
/// neighbours that coincide are a FormationError).
#[pyfunction]
fn bearing_only_field<'py>(
    py: Python<'py>,
    target: PyRef<'_, PyFormation>,
    p: PyReadonlyArray2<'_, f64>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let f = &target.inner;
    let ps = configuration(f, &p, "p")?;
    let out = super::guard::detach(py, || -> crate::error::Result<Vec<f64>> {
        let law = BearingOnlyLaw::new(f, AgentOrdering::Identity, ps, Some(0.0), None)?;
        let mut out = vec![0.0; ps.len()];
        law.eval(0.0, ps, &mut out);
        Ok(out)
    })?;
    matrix_to_py(py, out, f.n(), f.d())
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
    let out = super::guard::detach(py, || {
        let op = BearingOperator::with_ordering(f, AgentOrdering::Identity);
        let mut out = vec![0.0; xs.len()];
        op.apply(xs, &mut out);
        out
    });
    matrix_to_py(py, out, f.n(), f.d())
}

/// The predicted limit p(inf) = lim exp(-L_B t) p0 of the control law (4) (see
/// `bearingrs.simulation.final_formation` for the definitions).
#[pyclass(name = "FinalFormation", module = "bearingrs._core", frozen)]
pub struct PyFinalFormation {
    /// (n, d) or None when a condition fails.
    #[pyo3(get)]
    positions: Option<Py<PyArray2<f64>>>,
    /// "zero_eigenvalue_semisimple" | "nonzero_spectrum_in_open_right_half_plane" | None.
    #[pyo3(get)]
    failed_condition: Option<&'static str>,
    /// Why the limit does not exist, with the numbers (None when it does).
    #[pyo3(get)]
    reason: Option<String>,
    /// The rank decision on L_B (`bearingrs.analysis.RankDecision`).
    #[pyo3(get)]
    laplacian: Py<PyAny>,
    /// sigma_min(W^T V) in [0, 1], None without a null space.
    #[pyo3(get)]
    semisimplicity: Option<f64>,
    #[pyo3(get)]
    semisimple_tol: f64,
    /// Nonzero eigenvalues of L_B (complex, from the compression onto Range(L_B)).
    #[pyo3(get)]
    nonzero_eigenvalues: Py<PyArray1<c64>>,
    /// The one of smallest real part (None when L_B = 0).
    #[pyo3(get)]
    min_real_part: Option<Py<PyComplex>>,
    /// real_part_rtol * sigma_max(L_B).
    #[pyo3(get)]
    real_part_tol: f64,
    nullity: usize,
}

#[pymethods]
impl PyFinalFormation {
    /// True when p(inf) exists (`positions` is not None).
    #[getter]
    fn converges(&self) -> bool {
        self.positions.is_some()
    }
    /// dim Null(L_B).
    #[getter]
    fn nullity(&self) -> usize {
        self.nullity
    }
    /// `positions`, or NoFinalFormationError with the failed condition.
    fn require<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        match &self.positions {
            Some(p) => Ok(p.bind(py).clone()),
            None => Err(NoFinalFormationError::new_err(
                self.reason.clone().unwrap_or_default(),
            )),
        }
    }
    fn summary(&self, py: Python<'_>) -> PyResult<String> {
        let describe: String = self
            .laplacian
            .bind(py)
            .call_method0("describe")?
            .extract()?;
        let mut lines = vec![format!("dim Null(L_B) = {} ({describe})", self.nullity)];
        if let Some(s) = self.semisimplicity {
            lines.push(format!(
                "zero eigenvalue semisimple: sigma_min(W^T V) = {s:.3e} (needs > {:.1e})",
                self.semisimple_tol
            ));
        }
        if let Some(z) = &self.min_real_part {
            let z = z.bind(py);
            lines.push(format!(
                "smallest real part of the nonzero eigenvalues: {:.6e} {:+.3e}i (needs > {:.1e})",
                z.real(),
                z.imag(),
                self.real_part_tol
            ));
        }
        lines.push(match &self.reason {
            None => "p(inf) exists".to_string(),
            Some(r) => format!("no limit: {r}"),
        });
        Ok(lines.join("\n"))
    }
    fn __repr__(&self) -> String {
        format!(
            "FinalFormation(converges={}, nullity={}, failed_condition={:?})",
            self.positions.is_some(),
            self.nullity,
            self.failed_condition
        )
    }
    /// Same verdict, numbers and positions (False for other types; never raises).
    fn __eq__(&self, py: Python<'_>, other: &Bound<'_, PyAny>) -> bool {
        let Ok(other) = other.cast::<PyFinalFormation>() else {
            return false;
        };
        let o = other.get();
        let positions = match (&self.positions, &o.positions) {
            (None, None) => true,
            (Some(a), Some(b)) => a.bind(py).to_vec().ok() == b.bind(py).to_vec().ok(),
            _ => false,
        };
        positions
            && self.failed_condition == o.failed_condition
            && self.reason == o.reason
            && self.semisimplicity == o.semisimplicity
            && self.nullity == o.nullity
            && self.nonzero_eigenvalues.bind(py).to_vec().ok()
                == o.nonzero_eigenvalues.bind(py).to_vec().ok()
    }
}

fn failed_condition(failure: &FinalValueFailure) -> &'static str {
    match failure {
        FinalValueFailure::ZeroEigenvalueNotSemisimple { .. } => "zero_eigenvalue_semisimple",
        FinalValueFailure::NegativeRealPart { .. } | FinalValueFailure::OnImaginaryAxis { .. } => {
            "nonzero_spectrum_in_open_right_half_plane"
        }
    }
}

fn final_to_py(
    py: Python<'_>,
    r: FinalFormation,
    n: usize,
    d: usize,
) -> PyResult<PyFinalFormation> {
    let laplacian = rank_decision_to_py(py, &r.laplacian)?.into_any().unbind();
    let eigenvalues: Vec<c64> = r
        .nonzero_eigenvalues
        .iter()
        .map(|&(re, im)| c64::new(re, im))
        .collect();
    Ok(PyFinalFormation {
        positions: match r.positions {
            Some(p) => Some(matrix_to_py(py, p, n, d)?.unbind()),
            None => None,
        },
        failed_condition: r.failure.as_ref().map(failed_condition),
        reason: r.failure.as_ref().map(|f| f.describe()),
        laplacian,
        semisimplicity: r.semisimplicity,
        semisimple_tol: r.semisimple_tol,
        nonzero_eigenvalues: eigenvalues.into_pyarray(py).unbind(),
        min_real_part: r
            .min_real_part
            .map(|(re, im)| PyComplex::from_doubles(py, re, im).unbind()),
        real_part_tol: r.real_part_tol,
        nullity: r.laplacian.nullity(),
    })
}

/// Predicted lim p(t) for pdot = -L_B p (dense; see `crate::final_value`).
#[pyfunction(name = "final_formation")]
#[pyo3(signature = (target, p0, rank_rtol = DEFAULT_RTOL, semisimple_tol = DEFAULT_SEMISIMPLE_TOL, real_part_rtol = DEFAULT_REAL_PART_RTOL))]
fn final_formation_py(
    py: Python<'_>,
    target: PyRef<'_, PyFormation>,
    p0: PyReadonlyArray2<'_, f64>,
    rank_rtol: f64,
    semisimple_tol: f64,
    real_part_rtol: f64,
) -> PyResult<PyFinalFormation> {
    let f = &target.inner;
    let p = configuration(f, &p0, "p0 (initial configuration)")?;
    let r = super::guard::run(py, || {
        final_formation(f, p, rank_rtol, semisimple_tol, real_part_rtol)
    })??;
    final_to_py(py, r, f.n(), f.d())
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PySimulator>()?;
    m.add_class::<PyManeuver>()?;
    m.add_class::<PyStepInfo>()?;
    m.add_class::<PyStepChoice>()?;
    m.add_class::<PyLaplacianBounds>()?;
    m.add_class::<PyRecords>()?;
    m.add_class::<PyFinalFormation>()?;
    m.add(
        "NoFinalFormationError",
        m.py().get_type::<NoFinalFormationError>(),
    )?;
    m.add("DP5_HALF_DISK_RADIUS", DP5_HALF_DISK_RADIUS)?;
    m.add("MIN_RTOL", MIN_RTOL)?;
    m.add_function(wrap_pyfunction!(laplacian_bounds, m)?)?;
    m.add_function(wrap_pyfunction!(choose_rk4_step, m)?)?;
    m.add_function(wrap_pyfunction!(apply_bearing_laplacian, m)?)?;
    m.add_function(wrap_pyfunction!(bearing_only_field, m)?)?;
    m.add_function(wrap_pyfunction!(final_formation_py, m)?)?;
    m.add("RK4_HALF_DISK_RADIUS", RK4_HALF_DISK_RADIUS)?;
    m.add("DEFAULT_SIM_RTOL", DEFAULT_SIM_RTOL)?;
    m.add("DEFAULT_MAX_RECORDS", DEFAULT_MAX_RECORDS)?;
    m.add("DEFAULT_RECORD_BYTES", DEFAULT_RECORD_BYTES)?;
    m.add("DEFAULT_DIVERGENCE_FACTOR", DEFAULT_DIVERGENCE_FACTOR)?;
    m.add("MEMORY_LIMIT_ENV", crate::dynamics::MEMORY_LIMIT_ENV)?;
    m.add("DEFAULT_SEMISIMPLE_TOL", DEFAULT_SEMISIMPLE_TOL)?;
    m.add("DEFAULT_REAL_PART_RTOL", DEFAULT_REAL_PART_RTOL)?;
    Ok(())
}
