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

    /// One line: rank, the singular values at the cut, the cut and the gap.
    fn describe(&self) -> String {
        let r = &self.inner;
        let flag = if r.ambiguous { "  AMBIGUOUS" } else { "" };
        format!(
            "rank {} of {}x{}: smallest kept sigma {}, largest dropped {}, cut {:.3e} (rtol {}), gap {}{flag}",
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
            let digits = if x == 0.0 { 0 } else { (2 - x.abs().log10().floor() as i32).max(0) as usize };
            write!(f, "{x:.digits$}")
        }
    }
}

pub(crate) fn rank_decision_to_py<'py>(py: Python<'py>, r: &RankDecision) -> PyResult<Bound<'py, PyRankDecision>> {
    Bound::new(py, PyRankDecision { inner: r.clone() })
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyRankDecision>()
}

