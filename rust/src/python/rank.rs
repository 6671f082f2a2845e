//! Typed rank-decision results (`bearingrs.RankDecision`): frozen wrappers of the core's
//! [`crate::rank::RankDecision`]; the getters only convert.

use crate::rank::RankDecision;
use numpy::{IntoPyArray, PyArray1};
use pyo3::prelude::*;
use pyo3::types::PyDict;

fn format_optional(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_string(), |x| format!("{x:.3e}"))
}

/// Numerical rank of a matrix from its singular values, with the evidence.
///
/// `rank` counts singular values > `tolerance` = `rtol` * sigma_max. `smallest_kept` and
/// `largest_dropped` are the singular values on either side of the cut and `gap` their ratio.
/// `ambiguous` is True when some singular value lies within a factor `AMBIGUITY_FACTOR` (100) of
/// the cut, i.e. when the rank would change for a tolerance within two orders of magnitude.
#[pyclass(frozen, name = "RankDecision", module = "bearingrs._core")]
pub struct PyRankDecision {
    pub(crate) inner: RankDecision,
}

#[pymethods]
impl PyRankDecision {
    /// Computed singular values, nonincreasing (min(rows, cols) of them; a wide matrix has
    /// cols - rows more that are zero by shape).
    #[getter]
    fn singular_values<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.singular_values.clone().into_pyarray(py)
    }
    #[getter]
    fn shape(&self) -> (usize, usize) {
        (self.inner.rows, self.inner.cols)
    }
    #[getter]
    fn rank(&self) -> usize {
        self.inner.rank
    }
    #[getter]
    fn rtol(&self) -> f64 {
        self.inner.rtol
    }
    #[getter]
    fn tolerance(&self) -> f64 {
        self.inner.tolerance
    }
    #[getter]
    fn smallest_kept(&self) -> Option<f64> {
        self.inner.smallest_kept
    }
    #[getter]
    fn largest_dropped(&self) -> Option<f64> {
        self.inner.largest_dropped
    }
    #[getter]
    fn gap(&self) -> f64 {
        self.inner.gap
    }
    #[getter]
    fn ambiguous(&self) -> bool {
        self.inner.ambiguous
    }
    /// cols - rank: the dimension of the (right) null space.
    #[getter]
    fn nullity(&self) -> usize {
        self.inner.nullity()
    }
    /// A-posteriori bound on the singular values' errors (residuals of all computed singular
    /// triplets and orthogonality of the bases); None for decisions built from given values.
    #[getter]
    fn error_bound(&self) -> Option<f64> {
        self.inner.error_bound
    }
    /// How the rank was decided when not simply by the cut, or why it is ambiguous.
    #[getter]
    fn note(&self) -> Option<String> {
        self.inner.note.clone()
    }

    /// One line: rank, the singular values at the cut, the cut and the gap.
    fn describe(&self) -> String {
        let r = &self.inner;
        let flag = if r.ambiguous { "  AMBIGUOUS" } else { "" };
        let note = r
            .note
            .as_deref()
            .map(|n| format!("; {n}"))
            .unwrap_or_default();
        format!(
            "rank {} of {}x{}: smallest kept sigma {}, largest dropped {}, cut {:.3e} (rtol {}), gap {}{flag}{note}",
            r.rank,
            r.rows,
            r.cols,
            format_optional(r.smallest_kept),
            format_optional(r.largest_dropped),
            r.tolerance,
            format_g(r.rtol),
            Sci3(r.gap),
        )
    }

    /// Plain-Python form (JSON-ready: the gap is None when infinite).
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let r = &self.inner;
        let out = PyDict::new(py);
        out.set_item("rank", r.rank)?;
        out.set_item("shape", vec![r.rows, r.cols])?;
        out.set_item("rtol", r.rtol)?;
        out.set_item("tolerance", r.tolerance)?;
        out.set_item("smallest_kept", r.smallest_kept)?;
        out.set_item("largest_dropped", r.largest_dropped)?;
        out.set_item("gap", r.gap.is_finite().then_some(r.gap))?;
        out.set_item("ambiguous", r.ambiguous)?;
        out.set_item("singular_values", r.singular_values.clone())?;
        out.set_item("error_bound", r.error_bound)?;
        out.set_item("note", r.note.clone())?;
        Ok(out)
    }

    fn __repr__(&self) -> String {
        let r = &self.inner;
        format!(
            "RankDecision(rank={}, shape=({}, {}), rtol={}, gap={}, ambiguous={})",
            r.rank,
            r.rows,
            r.cols,
            format_g(r.rtol),
            Sci3(r.gap),
            if r.ambiguous { "True" } else { "False" }
        )
    }

    fn __eq__(&self, other: &Self) -> bool {
        self.inner == other.inner
    }
}

/// Python's `{:g}` for the tolerances users type (1e-10, 0.001): shortest round-trip form.
pub(crate) fn format_g(x: f64) -> String {
    let s = format!("{x:e}");
    // Rust prints 1e-10 as "1e-10" and 0.001 as "1e-3"; Python's repr would print 0.001.
    if (1e-4..1e16).contains(&x.abs()) {
        format!("{x}")
    } else {
        s
    }
}

/// `{:.3g}`-like display for a gap (may be infinite).
pub(crate) struct Sci3(pub f64);

impl std::fmt::Display for Sci3 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let x = self.0;
        if x.is_infinite() {
            write!(f, "{}", if x > 0.0 { "inf" } else { "-inf" })
        } else if x.is_nan() {
            write!(f, "nan")
        } else if x != 0.0 && !(1e-3..1e4).contains(&x.abs()) {
            write!(f, "{x:.2e}")
        } else {
            let digits = if x == 0.0 {
                0
            } else {
                (2 - x.abs().log10().floor() as i32).max(0) as usize
            };
            write!(f, "{x:.digits$}")
        }
    }
}

pub(crate) fn rank_decision_to_py<'py>(
    py: Python<'py>,
    r: &RankDecision,
) -> PyResult<Bound<'py, PyRankDecision>> {
    Bound::new(py, PyRankDecision { inner: r.clone() })
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyRankDecision>()
}

// ---------------------------------------------------------------------------------------------
// Sparse inertia decisions, orderings, eigenvalue results, the one Analysis type.

use crate::analysis::{Analysis, Decision, Method};
use crate::inertia::ShiftedCount;
use crate::rank::{CountRoute, InertiaDecision};
use crate::sparse_analysis::{OrderingChoice, RigidityEigenvalues};
use numpy::PyArray2;
use pyo3::types::PyTuple;

fn route_name(r: CountRoute) -> &'static str {
    match r {
        CountRoute::Gram => "gram",
        CountRoute::JordanWielandt => "jordan_wielandt",
        CountRoute::Symmetric => "symmetric",
    }
}

fn py_bool(b: bool) -> &'static str {
    if b {
        "True"
    } else {
        "False"
    }
}

/// Rank of a sparse matrix B (`shape` = rows x cols) from singular-value counts.
///
/// `below_lower` / `below_upper` are #{sigma_i < lower_shift} and #{sigma_i < upper_shift}
/// among the min(rows, cols) singular values; normally the shifts are tolerance / window and
/// tolerance * window (moved by a few percent if a factorization had to be redone), tolerance =
/// rtol * sigma_max (`sigma_max` is a Lanczos estimate, a lower bound within ~1e-4). When the
/// window's lower end cannot be resolved, `resolution` is the smallest certified shift (searched
/// from the predicted resolution ~1.7e-7 sigma_max for factorizations of 2e9 multiply-adds and
/// more, from the lower end otherwise) and
/// `lower_shift` equals it; the decision is then unambiguous only if the count there equals
/// `known_null` (exact null vectors such as the trivial motions). `rank` = min(rows, cols) -
/// (small singular values). `route` is "gram" (counts from B^T B - s^2 I), "symmetric" (B - s I, B symmetric PSD) or "jordan_wielandt"
/// (from [[0, B^T], [B, 0]] - s I). `backward_error_ratios` are the factorizations' estimated
/// backward errors divided by their shifts, in the order made; `certified` requires those of the
/// counts the decision rests on to be <= CERTIFY_FRACTION (attempts that failed before a certified
/// count at a larger shift are listed too: below the resolution, or above an uncertified upper end).
/// `note` explains a decision not made from the two window counts.
#[pyclass(frozen, name = "InertiaDecision", module = "bearingrs._core")]
pub struct PyInertiaDecision {
    pub(crate) inner: InertiaDecision,
}

#[pymethods]
impl PyInertiaDecision {
    #[getter]
    fn route(&self) -> &'static str {
        route_name(self.inner.route)
    }
    #[getter]
    fn shape(&self) -> (usize, usize) {
        (self.inner.rows, self.inner.cols)
    }
    #[getter]
    fn sigma_max(&self) -> f64 {
        self.inner.sigma_max
    }
    #[getter]
    fn rank(&self) -> usize {
        self.inner.rank
    }
    #[getter]
    fn nullity(&self) -> usize {
        self.inner.nullity()
    }
    #[getter]
    fn rtol(&self) -> f64 {
        self.inner.rtol
    }
    #[getter]
    fn window(&self) -> f64 {
        self.inner.window
    }
    #[getter]
    fn tolerance(&self) -> f64 {
        self.inner.tolerance
    }
    #[getter]
    fn lower_shift(&self) -> f64 {
        self.inner.lower_shift
    }
    #[getter]
    fn upper_shift(&self) -> f64 {
        self.inner.upper_shift
    }
    #[getter]
    fn upper_moved(&self) -> bool {
        self.inner.upper_moved
    }
    #[getter]
    fn below_lower(&self) -> usize {
        self.inner.below_lower
    }
    #[getter]
    fn below_upper(&self) -> usize {
        self.inner.below_upper
    }
    #[getter]
    fn below_cut(&self) -> Option<usize> {
        self.inner.below_cut
    }
    #[getter]
    fn backward_error_ratios<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.backward_error_ratios.clone().into_pyarray(py)
    }
    #[getter]
    fn certified(&self) -> bool {
        self.inner.certified
    }
    #[getter]
    fn ambiguous(&self) -> bool {
        self.inner.ambiguous
    }
    #[getter]
    fn known_null(&self) -> usize {
        self.inner.known_null
    }
    #[getter]
    fn resolution(&self) -> Option<f64> {
        self.inner.resolution
    }
    #[getter]
    fn note(&self) -> Option<String> {
        self.inner.note.clone()
    }
    /// Certified approximations of the singular values below the counts' resolution, when the
    /// counts could not place them (ascending; empty otherwise).
    #[getter]
    fn refined_singular_values<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, &self.inner.refined_singular_values)
    }
    /// The refined values below the window are all at most this (Courant-Fischer).
    #[getter]
    fn refined_upper_bound(&self) -> Option<f64> {
        self.inner.refined_upper_bound
    }
    /// Each refined value above the window has its own singular value within this distance.
    #[getter]
    fn refined_distance_bound(&self) -> Option<f64> {
        self.inner.refined_distance_bound
    }

    fn describe(&self) -> String {
        let d = &self.inner;
        let flag = if d.ambiguous { "  AMBIGUOUS" } else { "" };
        let cert = if d.certified { "" } else { " (NOT certified)" };
        let cut = d
            .below_cut
            .map(|c| format!(", {c} below the cut"))
            .unwrap_or_default();
        let worst = d.backward_error_ratios.iter().cloned().fold(0.0, f64::max);
        let note = d
            .note
            .as_deref()
            .map(|n| format!("; {n}"))
            .unwrap_or_default();
        format!(
            "rank {} of {}x{} ({}): {} singular values < {:.3e}, {} < {:.3e}{cut}; cut {:.3e} (rtol {}, window {}), \
             sigma_max {:.4e}, max backward error / shift {worst:.2e}{cert}{flag}{note}",
            d.rank,
            d.rows,
            d.cols,
            route_name(d.route),
            d.below_lower,
            d.lower_shift,
            d.below_upper,
            d.upper_shift,
            d.tolerance,
            format_g(d.rtol),
            format_g(d.window),
            d.sigma_max,
        )
    }

    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = &self.inner;
        let out = PyDict::new(py);
        out.set_item("route", route_name(d.route))?;
        out.set_item("rank", d.rank)?;
        out.set_item("shape", vec![d.rows, d.cols])?;
        out.set_item("sigma_max", d.sigma_max)?;
        out.set_item("rtol", d.rtol)?;
        out.set_item("window", d.window)?;
        out.set_item("tolerance", d.tolerance)?;
        out.set_item("lower_shift", d.lower_shift)?;
        out.set_item("upper_shift", d.upper_shift)?;
        out.set_item("below_lower", d.below_lower)?;
        out.set_item("below_upper", d.below_upper)?;
        out.set_item("below_cut", d.below_cut)?;
        let ratios: Vec<Option<f64>> = d
            .backward_error_ratios
            .iter()
            .map(|r| r.is_finite().then_some(*r))
            .collect();
        out.set_item("backward_error_ratios", ratios)?;
        out.set_item("certified", d.certified)?;
        out.set_item("ambiguous", d.ambiguous)?;
        out.set_item("known_null", d.known_null)?;
        out.set_item("resolution", d.resolution)?;
        out.set_item("note", d.note.clone())?;
        out.set_item("refined_singular_values", d.refined_singular_values.clone())?;
        out.set_item("refined_upper_bound", d.refined_upper_bound)?;
        out.set_item("refined_distance_bound", d.refined_distance_bound)?;
        Ok(out)
    }

    fn __repr__(&self) -> String {
        let d = &self.inner;
        format!(
            "InertiaDecision(rank={}, shape=({}, {}), route='{}', rtol={}, certified={}, ambiguous={})",
            d.rank,
            d.rows,
            d.cols,
            route_name(d.route),
            format_g(d.rtol),
            py_bool(d.certified),
            py_bool(d.ambiguous)
        )
    }

    fn __eq__(&self, other: &Self) -> bool {
        self.inner == other.inner
    }
}

/// The fill-reducing ordering kept for one factored matrix ("M" = Gram of R_B, or "J(L_B)"),
/// with the multiply-adds of one factorization and the entries of its factor L.
#[pyclass(frozen, name = "OrderingChoice", module = "bearingrs._core")]
pub struct PyOrderingChoice {
    inner: OrderingChoice,
}

#[pymethods]
impl PyOrderingChoice {
    #[getter]
    fn matrix(&self) -> &'static str {
        self.inner.matrix
    }
    #[getter]
    fn ordering(&self) -> &'static str {
        self.inner.ordering
    }
    #[getter]
    fn flops(&self) -> f64 {
        self.inner.flops
    }
    #[getter]
    fn factor_entries(&self) -> usize {
        self.inner.factor_entries
    }
    fn __str__(&self) -> String {
        self.inner.to_string()
    }
    fn __repr__(&self) -> String {
        format!(
            "OrderingChoice(matrix='{}', ordering='{}', flops={:.3e}, factor_entries={})",
            self.inner.matrix, self.inner.ordering, self.inner.flops, self.inner.factor_entries
        )
    }
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let out = PyDict::new(py);
        out.set_item("matrix", self.inner.matrix)?;
        out.set_item("ordering", self.inner.ordering)?;
        out.set_item("flops", self.inner.flops)?;
        out.set_item("factor_entries", self.inner.factor_entries)?;
        Ok(out)
    }
    fn __eq__(&self, other: &Self) -> bool {
        self.inner == other.inner
    }
}

/// lambda_{d+2}(M), ... / lambda_max(M) for M = R~^T R~ (the bearing rigidity eigenvalue and the
/// next ones), with Lanczos residual bounds, lambda_max and the number of solves.
#[pyclass(frozen, name = "RigidityEigenvalues", module = "bearingrs._core")]
pub struct PyRigidityEigenvalues {
    inner: RigidityEigenvalues,
}

#[pymethods]
impl PyRigidityEigenvalues {
    #[getter]
    fn eigenvalues<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.eigenvalues.clone().into_pyarray(py)
    }
    #[getter]
    fn residual_bounds<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.residual_bounds.clone().into_pyarray(py)
    }
    #[getter]
    fn lambda_max(&self) -> f64 {
        self.inner.lambda_max
    }
    #[getter]
    fn solves(&self) -> usize {
        self.inner.solves
    }
    fn __repr__(&self) -> String {
        format!(
            "RigidityEigenvalues(first={}, count={}, lambda_max={:.4e})",
            self.inner
                .eigenvalues
                .first()
                .map_or("None".into(), |x| format!("{x:.6e}")),
            self.inner.eigenvalues.len(),
            self.inner.lambda_max
        )
    }
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let out = PyDict::new(py);
        out.set_item("eigenvalues", self.inner.eigenvalues.clone())?;
        out.set_item("residual_bounds", self.inner.residual_bounds.clone())?;
        out.set_item("lambda_max", self.inner.lambda_max)?;
        out.set_item("solves", self.inner.solves)?;
        Ok(out)
    }
    fn __eq__(&self, other: &Self) -> bool {
        self.inner == other.inner
    }
}

/// Inertia of A - shift I from one sparse LBL^T factorization, with the evidence:
/// `backward_error` estimates ||Q L B L^T Q^T - (A - shift I)||_2 (the counts are exact for some
/// shift within that distance), `two_by_two_pivots` and `max_l` (element growth of L).
#[pyclass(frozen, name = "ShiftedInertia", module = "bearingrs._core")]
pub struct PyShiftedInertia {
    pub(crate) inner: ShiftedCount,
}

#[pymethods]
impl PyShiftedInertia {
    #[getter]
    fn shift(&self) -> f64 {
        self.inner.shift
    }
    #[getter]
    fn negative(&self) -> usize {
        self.inner.inertia.negative
    }
    #[getter]
    fn zero(&self) -> usize {
        self.inner.inertia.zero
    }
    #[getter]
    fn positive(&self) -> usize {
        self.inner.inertia.positive
    }
    #[getter]
    fn backward_error(&self) -> f64 {
        self.inner.backward_error
    }
    #[getter]
    fn two_by_two_pivots(&self) -> usize {
        self.inner.two_by_two_pivots
    }
    #[getter]
    fn max_l(&self) -> f64 {
        self.inner.max_l
    }
    fn __repr__(&self) -> String {
        let c = &self.inner;
        format!(
            "ShiftedInertia(shift={:e}, negative={}, zero={}, positive={}, backward_error={:.3e})",
            c.shift, c.inertia.negative, c.inertia.zero, c.inertia.positive, c.backward_error
        )
    }
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let c = &self.inner;
        let out = PyDict::new(py);
        out.set_item("shift", c.shift)?;
        out.set_item("negative", c.inertia.negative)?;
        out.set_item("zero", c.inertia.zero)?;
        out.set_item("positive", c.inertia.positive)?;
        out.set_item("backward_error", c.backward_error)?;
        out.set_item("two_by_two_pivots", c.two_by_two_pivots)?;
        out.set_item("max_l", c.max_l)?;
        Ok(out)
    }
    fn __eq__(&self, other: &Self) -> bool {
        self.inner == other.inner
    }
}

fn readonly_matrix<'py>(py: Python<'py>, m: &faer::Mat<f64>) -> PyResult<Py<PyAny>> {
    let a: Bound<'py, PyArray2<f64>> = super::faer_to_py(py, m)?;
    let kwargs = PyDict::new(py);
    kwargs.set_item("write", false)?;
    a.call_method("setflags", (), Some(&kwargs))?;
    Ok(a.into_any().unbind())
}

pub(crate) fn decision_to_py(py: Python<'_>, d: &Decision) -> PyResult<Py<PyAny>> {
    Ok(match d {
        Decision::Dense(r) => Bound::new(py, PyRankDecision { inner: r.clone() })?
            .into_any()
            .unbind(),
        Decision::Sparse(s) => Bound::new(py, PyInertiaDecision { inner: s.clone() })?
            .into_any()
            .unbind(),
    })
}

/// Python objects `==` that never raises (numpy arrays inside a report make `==` ambiguous).
fn py_equal(py: Python<'_>, a: &Option<Py<PyAny>>, b: &Option<Py<PyAny>>) -> bool {
    match (a, b) {
        (None, None) => true,
        (Some(a), Some(b)) => a.is(b) || a.bind(py).eq(b.bind(py)).unwrap_or(false),
        _ => false,
    }
}

/// Bearing rigidity and persistence of a formation, from either path (`method`):
///
/// - `infinitesimally_rigid`: rank R_B = dn - d - 1 (Definition 2, Theorem 2);
/// - `persistent`: Null(R_B) = Null(L_B) (Definition 3), decided as rank L_B = rank R_B because
///   Null(R_B) ⊆ Null(L_B) always holds (Theorem 3); True by construction for undirected
///   formations (L_B symmetric PSD, Null(L_B) = Null(R_B)); None when not computed;
/// - `rigidity` / `laplacian`: the evidence, a `RankDecision` (dense: verified SVD) or an
///   `InertiaDecision` (sparse: singular-value counts), with the same `rank`, `nullity`, `rtol`,
///   `tolerance`, `ambiguous`, `describe()`, `to_dict()`;
/// - `rigidity_null_space` / `laplacian_null_space`: orthonormal bases (dn, k) on the dense path,
///   None on the sparse path (`null_space_reason` says why); `trivial_motions` spans {1 ⊗ I_d, p};
/// - `stability` (a `StabilityReport`) and `exact` (an `ExactCertificate`, verdicts then
///   certified and `certified` True) only when asked for (`Formation.analyze(stability=True,
///   exact=True)`); sparse extras (`kappa`, `factorizations`, `orderings`,
///   `rigidity_eigenvalues`) are None / empty on the dense path.
///
/// A verdict built on an ambiguous rank decision has `ambiguous = True` and the reason in `notes`.
#[pyclass(frozen, name = "Analysis", module = "bearingrs._core")]
pub struct PyAnalysis {
    inner: Analysis,
    n: usize,
    d: usize,
    m: usize,
    rigidity: Py<PyAny>,
    laplacian: Option<Py<PyAny>>,
    rigidity_null_space: Option<Py<PyAny>>,
    laplacian_null_space: Option<Py<PyAny>>,
    trivial_motions: Py<PyAny>,
    stability: Option<Py<PyAny>>,
    exact: Option<Py<PyAny>>,
    certified: bool,
}

pub(crate) fn analysis_to_py(
    py: Python<'_>,
    a: Analysis,
    (n, d, m): (usize, usize, usize),
) -> PyResult<PyAnalysis> {
    Ok(PyAnalysis {
        rigidity: decision_to_py(py, &a.rigidity)?,
        laplacian: a
            .laplacian
            .as_ref()
            .map(|l| decision_to_py(py, l))
            .transpose()?,
        rigidity_null_space: a
            .rigidity_null_space
            .as_ref()
            .map(|m| readonly_matrix(py, m))
            .transpose()?,
        laplacian_null_space: a
            .laplacian_null_space
            .as_ref()
            .map(|m| readonly_matrix(py, m))
            .transpose()?,
        trivial_motions: readonly_matrix(py, &a.trivial_motions)?,
        inner: a,
        n,
        d,
        m,
        stability: None,
        exact: None,
        certified: false,
    })
}

impl PyAnalysis {
    fn decision_describe(py: Python<'_>, d: &Py<PyAny>) -> PyResult<String> {
        d.bind(py).call_method0("describe")?.extract()
    }
}

#[pymethods]
impl PyAnalysis {
    #[getter]
    fn method(&self) -> &'static str {
        self.inner.method.as_str()
    }
    #[getter]
    fn n(&self) -> usize {
        self.n
    }
    #[getter]
    fn d(&self) -> usize {
        self.d
    }
    #[getter]
    fn m(&self) -> usize {
        self.m
    }
    #[getter]
    fn rigidity(&self, py: Python<'_>) -> Py<PyAny> {
        self.rigidity.clone_ref(py)
    }
    #[getter]
    fn laplacian(&self, py: Python<'_>) -> Option<Py<PyAny>> {
        self.laplacian.as_ref().map(|l| l.clone_ref(py))
    }
    #[getter]
    fn rigidity_rank(&self) -> usize {
        self.inner.rigidity.rank()
    }
    #[getter]
    fn laplacian_rank(&self) -> Option<usize> {
        self.inner.laplacian.as_ref().map(|l| l.rank())
    }
    #[getter]
    fn rigidity_nullity(&self) -> usize {
        self.inner.rigidity.nullity()
    }
    #[getter]
    fn laplacian_nullity(&self) -> Option<usize> {
        self.inner.laplacian.as_ref().map(|l| l.nullity())
    }
    #[getter]
    fn rigidity_null_space(&self, py: Python<'_>) -> Option<Py<PyAny>> {
        self.rigidity_null_space.as_ref().map(|x| x.clone_ref(py))
    }
    #[getter]
    fn laplacian_null_space(&self, py: Python<'_>) -> Option<Py<PyAny>> {
        self.laplacian_null_space.as_ref().map(|x| x.clone_ref(py))
    }
    #[getter]
    fn null_space_reason(&self) -> Option<String> {
        self.inner.null_space_reason.clone()
    }
    #[getter]
    fn trivial_motions(&self, py: Python<'_>) -> Py<PyAny> {
        self.trivial_motions.clone_ref(py)
    }
    #[getter]
    fn rigid_rank(&self) -> usize {
        self.inner.rigid_rank
    }
    #[getter]
    fn infinitesimally_rigid(&self) -> bool {
        self.inner.infinitesimally_rigid
    }
    #[getter]
    fn persistent(&self) -> Option<bool> {
        self.inner.persistent
    }
    #[getter]
    fn undirected(&self) -> bool {
        self.inner.undirected
    }
    #[getter]
    fn ambiguous(&self) -> bool {
        self.inner.ambiguous
    }
    #[getter]
    fn notes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        PyTuple::new(py, &self.inner.notes)
    }
    #[getter]
    fn stability(&self, py: Python<'_>) -> Option<Py<PyAny>> {
        self.stability.as_ref().map(|x| x.clone_ref(py))
    }
    #[getter]
    fn exact(&self, py: Python<'_>) -> Option<Py<PyAny>> {
        self.exact.as_ref().map(|x| x.clone_ref(py))
    }
    #[getter]
    fn certified(&self) -> bool {
        self.certified
    }
    #[getter]
    fn kappa(&self) -> Option<usize> {
        self.inner.sparse.as_ref().map(|s| s.kappa)
    }
    #[getter]
    fn factorizations(&self) -> usize {
        self.inner.sparse.as_ref().map_or(0, |s| s.factorizations)
    }
    #[getter]
    fn max_factor_entries(&self) -> usize {
        self.inner
            .sparse
            .as_ref()
            .map_or(0, |s| s.max_factor_entries)
    }
    #[getter]
    fn orderings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let items: Vec<PyOrderingChoice> = self
            .inner
            .sparse
            .as_ref()
            .map(|s| {
                s.orderings
                    .iter()
                    .map(|o| PyOrderingChoice { inner: o.clone() })
                    .collect()
            })
            .unwrap_or_default();
        PyTuple::new(py, items)
    }
    #[getter]
    fn rigidity_eigenvalues(&self) -> Option<PyRigidityEigenvalues> {
        self.inner
            .sparse
            .as_ref()?
            .rigidity_eigenvalues
            .as_ref()
            .map(|r| PyRigidityEigenvalues { inner: r.clone() })
    }
    /// lambda_{d+2}(M) / lambda_max(M) when computed (sparse path, `eigenvalue=True`, rigid).
    #[getter]
    fn rigidity_eigenvalue(&self) -> Option<f64> {
        self.inner
            .sparse
            .as_ref()?
            .rigidity_eigenvalues
            .as_ref()?
            .eigenvalues
            .first()
            .copied()
    }

    /// A copy with the stability report and/or the exact certificate attached; with a
    /// certificate the verdicts become the certified ones (`rigid`, `persistent`), `ambiguous`
    /// False and `certified` True, and a disagreement with the floating-point verdicts is noted.
    #[pyo3(signature = (stability = None, exact = None, certified_verdicts = None))]
    fn with_reports(
        &self,
        py: Python<'_>,
        stability: Option<Py<PyAny>>,
        exact: Option<Py<PyAny>>,
        certified_verdicts: Option<(bool, bool)>,
    ) -> PyResult<PyAnalysis> {
        let mut inner = self.inner.clone();
        let mut certified = self.certified;
        if let Some((rigid, persistent)) = certified_verdicts {
            if (rigid, Some(persistent)) != (inner.infinitesimally_rigid, inner.persistent) {
                inner.notes.push(format!(
                    "the floating-point verdicts (rigid {}, persistent {}) differ from the certified ones",
                    py_bool(inner.infinitesimally_rigid),
                    inner.persistent.map_or("None", py_bool)
                ));
            }
            inner.infinitesimally_rigid = rigid;
            inner.persistent = Some(persistent);
            inner.ambiguous = false;
            certified = true;
        }
        Ok(PyAnalysis {
            inner,
            n: self.n,
            d: self.d,
            m: self.m,
            rigidity: self.rigidity.clone_ref(py),
            laplacian: self.laplacian.as_ref().map(|x| x.clone_ref(py)),
            rigidity_null_space: self.rigidity_null_space.as_ref().map(|x| x.clone_ref(py)),
            laplacian_null_space: self.laplacian_null_space.as_ref().map(|x| x.clone_ref(py)),
            trivial_motions: self.trivial_motions.clone_ref(py),
            stability: stability.or_else(|| self.stability.as_ref().map(|x| x.clone_ref(py))),
            exact: exact.or_else(|| self.exact.as_ref().map(|x| x.clone_ref(py))),
            certified,
        })
    }

    fn summary(&self, py: Python<'_>) -> PyResult<String> {
        let a = &self.inner;
        let path = match a.method {
            Method::Sparse => " (sparse path, counts by inertia)",
            _ => " (dense path, verified SVDs)",
        };
        let mut lines = vec![
            format!(
                "n = {}, d = {}, m = {} directed edges{}{path}",
                self.n,
                self.d,
                self.m,
                if a.undirected { ", undirected" } else { "" }
            ),
            format!("R_B: {}", Self::decision_describe(py, &self.rigidity)?),
            format!(
                "L_B: {}",
                match &self.laplacian {
                    Some(l) => Self::decision_describe(py, l)?,
                    None => "not computed".into(),
                }
            ),
            format!(
                "infinitesimally bearing rigid: {} (rank R_B {} vs dn - d - 1 = {})",
                py_bool(a.infinitesimally_rigid),
                a.rigidity.rank(),
                a.rigid_rank
            ),
        ];
        if let (Some(p), Some(l)) = (a.persistent, &a.laplacian) {
            lines.push(format!(
                "bearing persistent: {} (dim Null(L_B) {} vs dim Null(R_B) {})",
                py_bool(p),
                l.nullity(),
                a.rigidity.nullity()
            ));
        }
        if let Some(e) = self.rigidity_eigenvalue() {
            lines.push(format!(
                "bearing rigidity eigenvalue lambda_(d+2)(M)/lambda_max(M): {e:.6e}"
            ));
        }
        if self.certified {
            lines.push("verdicts certified by exact rational arithmetic (no tolerance)".into());
        }
        if let Some(s) = &self.stability {
            lines.push(s.bind(py).call_method0("summary")?.extract()?);
        }
        if let Some(s) = &a.sparse {
            lines.extend(s.orderings.iter().map(|o| format!("ordering: {o}")));
        }
        lines.extend(a.notes.iter().map(|n| format!("note: {n}")));
        Ok(lines.join("\n"))
    }

    /// Plain-Python form (JSON-ready; null-space bases are left out, `stability` is its
    /// `to_dict()`).
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let a = &self.inner;
        let out = PyDict::new(py);
        out.set_item("method", a.method.as_str())?;
        out.set_item("n", self.n)?;
        out.set_item("d", self.d)?;
        out.set_item("m", self.m)?;
        out.set_item("rigidity_rank", a.rigidity.rank())?;
        out.set_item("laplacian_rank", self.laplacian_rank())?;
        out.set_item("rigid_rank", a.rigid_rank)?;
        out.set_item("rigidity_nullity", a.rigidity.nullity())?;
        out.set_item("laplacian_nullity", self.laplacian_nullity())?;
        out.set_item("infinitesimally_rigid", a.infinitesimally_rigid)?;
        out.set_item("persistent", a.persistent)?;
        out.set_item("undirected", a.undirected)?;
        out.set_item("ambiguous", a.ambiguous)?;
        out.set_item("notes", a.notes.clone())?;
        out.set_item("rigidity", self.rigidity.bind(py).call_method0("to_dict")?)?;
        out.set_item(
            "laplacian",
            match &self.laplacian {
                Some(l) => l.bind(py).call_method0("to_dict")?.unbind(),
                None => py.None(),
            },
        )?;
        out.set_item("null_space_reason", a.null_space_reason.clone())?;
        out.set_item("certified", self.certified)?;
        out.set_item(
            "stability",
            match &self.stability {
                Some(s) => s.bind(py).call_method0("to_dict")?.unbind(),
                None => py.None(),
            },
        )?;
        if let Some(s) = &a.sparse {
            out.set_item("kappa", s.kappa)?;
            out.set_item("factorizations", s.factorizations)?;
            out.set_item("max_factor_entries", s.max_factor_entries)?;
            out.set_item(
                "orderings",
                s.orderings
                    .iter()
                    .map(|o| o.to_string())
                    .collect::<Vec<_>>(),
            )?;
            out.set_item("rigidity_eigenvalue", self.rigidity_eigenvalue())?;
        }
        Ok(out)
    }

    fn __repr__(&self) -> String {
        let a = &self.inner;
        format!(
            "Analysis(method='{}', n={}, d={}, m={}, rigidity_rank={}, laplacian_rank={}, infinitesimally_rigid={}, \
             persistent={}, ambiguous={}{})",
            a.method.as_str(),
            self.n,
            self.d,
            self.m,
            a.rigidity.rank(),
            self.laplacian_rank().map_or("None".into(), |r| r.to_string()),
            py_bool(a.infinitesimally_rigid),
            a.persistent.map_or("None", py_bool),
            py_bool(a.ambiguous),
            if self.certified { ", certified=True" } else { "" }
        )
    }

    fn __eq__(&self, py: Python<'_>, other: &Self) -> bool {
        let (a, b) = (&self.inner, &other.inner);
        let same_mat = |x: &Option<faer::Mat<f64>>, y: &Option<faer::Mat<f64>>| match (x, y) {
            (None, None) => true,
            (Some(x), Some(y)) => x.nrows() == y.nrows() && x.ncols() == y.ncols() && x == y,
            _ => false,
        };
        (self.n, self.d, self.m, self.certified) == (other.n, other.d, other.m, other.certified)
            && a.method == b.method
            && a.rigidity == b.rigidity
            && a.laplacian == b.laplacian
            && a.rigid_rank == b.rigid_rank
            && a.infinitesimally_rigid == b.infinitesimally_rigid
            && a.persistent == b.persistent
            && a.undirected == b.undirected
            && a.ambiguous == b.ambiguous
            && a.notes == b.notes
            && a.sparse == b.sparse
            && same_mat(&a.rigidity_null_space, &b.rigidity_null_space)
            && same_mat(&a.laplacian_null_space, &b.laplacian_null_space)
            && py_equal(py, &self.stability, &other.stability)
            && py_equal(py, &self.exact, &other.exact)
    }
}

pub(crate) fn register_results(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyInertiaDecision>()?;
    m.add_class::<PyOrderingChoice>()?;
    m.add_class::<PyRigidityEigenvalues>()?;
    m.add_class::<PyShiftedInertia>()?;
    m.add_class::<PyAnalysis>()?;
    Ok(())
}
