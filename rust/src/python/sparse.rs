//! Bindings for the sparse verdicts (`sparse_analysis`) and eigenvalue counts by inertia
//! (`inertia`); conversion and validation only.

use super::rank::{analysis_to_py, PyAnalysis, PyShiftedInertia};
use super::PyFormation;
use crate::analysis::{analyze, AnalyzeOptions, Method};
use crate::error::BearingError;
use crate::inertia::{InertiaCounter, SymmetricLower};
use crate::sparse_analysis::{
    SparseOrdering, CERTIFY_FRACTION, SPARSE_DEFAULT_RTOL, SPARSE_DEFAULT_WINDOW, SPARSE_MIN_RTOL,
};
use numpy::PyReadonlyArray1;
use pyo3::prelude::*;

pub(crate) fn parse_ordering(ordering: &str) -> Result<SparseOrdering, BearingError> {
    match ordering {
        "auto" => Ok(SparseOrdering::Auto),
        "nested_dissection" => Ok(SparseOrdering::NestedDissection),
        "metis" => Ok(SparseOrdering::Metis),
        "amd" => Ok(SparseOrdering::Amd),
        other => Err(BearingError::parameter(format!(
            "ordering must be 'auto', 'nested_dissection', 'metis' or 'amd', got {other:?}"
        ))),
    }
}

#[pyfunction(name = "analyze_sparse")]
#[pyo3(signature = (formation, rtol = None, window = None, persistence = true, eigenvalue = true, ordering = "auto"))]
fn py_analyze_sparse(
    py: Python<'_>,
    formation: &PyFormation,
    rtol: Option<f64>,
    window: Option<f64>,
    persistence: bool,
    eigenvalue: bool,
    ordering: &str,
) -> PyResult<PyAnalysis> {
    let options = AnalyzeOptions {
        method: Method::Sparse,
        rtol: rtol.unwrap_or(SPARSE_DEFAULT_RTOL),
        window: window.unwrap_or(SPARSE_DEFAULT_WINDOW),
        persistence,
        rigidity_eigenvalue: eigenvalue,
        ordering: parse_ordering(ordering)?,
    };
    let f = &formation.inner;
    let a = super::guard::run(py, || analyze(f, options))??;
    analysis_to_py(py, a, (f.n(), f.d(), f.m()))
}

/// Inertia of A - shift I for the symmetric matrix whose lower triangle is given as COO arrays
/// (rows >= cols, duplicates summed).
#[pyfunction(name = "symmetric_inertia")]
fn py_symmetric_inertia(
    py: Python<'_>,
    dim: usize,
    rows: PyReadonlyArray1<'_, i64>,
    cols: PyReadonlyArray1<'_, i64>,
    vals: PyReadonlyArray1<'_, f64>,
    shift: f64,
) -> PyResult<PyShiftedInertia> {
    let (r, c, v) = (rows.as_slice()?, cols.as_slice()?, vals.as_slice()?);
    if r.len() != c.len() || r.len() != v.len() {
        return Err(
            BearingError::parameter("rows, cols and vals must have the same length").into(),
        );
    }
    if !shift.is_finite() {
        return Err(BearingError::parameter(format!("shift must be finite, got {shift}")).into());
    }
    let mut entries = Vec::with_capacity(r.len());
    for t in 0..r.len() {
        if r[t] < 0 || c[t] < 0 {
            return Err(BearingError::parameter(format!("negative index at entry {t}")).into());
        }
        entries.push((r[t] as usize, c[t] as usize, v[t]));
    }
    let count = super::guard::run(py, || -> crate::Result<_> {
        let counter = InertiaCounter::new(SymmetricLower::from_lower_entries(dim, entries)?)?;
        counter.count_below(shift)
    })??;
    Ok(PyShiftedInertia { inner: count })
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(py_analyze_sparse, m)?)?;
    m.add_function(wrap_pyfunction!(py_symmetric_inertia, m)?)?;
    m.add("SPARSE_DEFAULT_RTOL", SPARSE_DEFAULT_RTOL)?;
    m.add("SPARSE_DEFAULT_WINDOW", SPARSE_DEFAULT_WINDOW)?;
    m.add("SPARSE_MIN_RTOL", SPARSE_MIN_RTOL)?;
    m.add("CERTIFY_FRACTION", CERTIFY_FRACTION)?;
    Ok(())
}
