//! Bindings for the sparse verdicts (`sparse_analysis`) and eigenvalue counts by inertia
//! (`inertia`); conversion and validation only.

use super::{faer_to_py, PyFormation};
use crate::inertia::{InertiaCounter, SymmetricLower};
use crate::rank::{CountRoute, InertiaDecision};
use crate::sparse_analysis::{
    analyze_sparse_with, SparseOptions, SparseOrdering, CERTIFY_FRACTION, SPARSE_DEFAULT_RTOL, SPARSE_DEFAULT_WINDOW, SPARSE_MIN_RTOL,
};
use numpy::{IntoPyArray, PyReadonlyArray1};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

fn inertia_decision_to_py<'py>(py: Python<'py>, s: &InertiaDecision) -> PyResult<Bound<'py, PyDict>> {
    let out = PyDict::new(py);
    let route = match s.route {
        CountRoute::Gram => "gram",
        CountRoute::JordanWielandt => "jordan_wielandt",
    };
    out.set_item("route", route)?;
    out.set_item("shape", (s.rows, s.cols))?;
    out.set_item("sigma_max", s.sigma_max)?;
    out.set_item("rank", s.rank)?;
    out.set_item("rtol", s.rtol)?;
    out.set_item("window", s.window)?;
    out.set_item("tolerance", s.tolerance)?;
    out.set_item("lower_shift", s.lower_shift)?;
    out.set_item("upper_shift", s.upper_shift)?;
    out.set_item("below_lower", s.below_lower)?;
    out.set_item("below_upper", s.below_upper)?;
    out.set_item("below_cut", s.below_cut)?;
    out.set_item("backward_error_ratios", s.backward_error_ratios.clone().into_pyarray(py))?;
    out.set_item("certified", s.certified)?;
    out.set_item("ambiguous", s.ambiguous)?;
    Ok(out)
}

#[pyfunction(name = "analyze_sparse")]
#[pyo3(signature = (formation, rtol = None, window = None, persistence = true, eigenvalue = true, ordering = "auto"))]
fn py_analyze_sparse<'py>(
    py: Python<'py>,
    formation: &PyFormation,
    rtol: Option<f64>,
    window: Option<f64>,
    persistence: bool,
    eigenvalue: bool,
    ordering: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let ordering = match ordering {
        "auto" => SparseOrdering::Auto,
        "nested_dissection" => SparseOrdering::NestedDissection,
        "amd" => SparseOrdering::Amd,
        other => {
            return Err(PyValueError::new_err(format!(
                "ordering must be 'auto', 'nested_dissection' or 'amd', got {other:?}"
            )))
        }
    };
    let options = SparseOptions {
        rtol: rtol.unwrap_or(SPARSE_DEFAULT_RTOL),
        window: window.unwrap_or(SPARSE_DEFAULT_WINDOW),
        persistence,
        rigidity_eigenvalue: eigenvalue,
        ordering,
    };
    let a = py.detach(|| analyze_sparse_with(&formation.inner, options))?;
    let out = PyDict::new(py);
    out.set_item("rigidity", inertia_decision_to_py(py, &a.rigidity)?)?;
    match &a.laplacian {
        Some(l) => out.set_item("laplacian", inertia_decision_to_py(py, l)?)?,
        None => out.set_item("laplacian", py.None())?,
    }
    out.set_item("trivial_motions", faer_to_py(py, &a.trivial_motions)?)?;
    out.set_item("rigid_rank", a.rigid_rank)?;
    out.set_item("infinitesimally_rigid", a.infinitesimally_rigid)?;
    out.set_item("persistent", a.persistent)?;
    match &a.rigidity_eigenvalues {
        Some(r) => {
            let d = PyDict::new(py);
            d.set_item("eigenvalues", r.eigenvalues.clone().into_pyarray(py))?;
            d.set_item("residual_bounds", r.residual_bounds.clone().into_pyarray(py))?;
            d.set_item("lambda_max", r.lambda_max)?;
            d.set_item("solves", r.solves)?;
            out.set_item("rigidity_eigenvalues", d)?;
        }
        None => out.set_item("rigidity_eigenvalues", py.None())?,
    }
    out.set_item("kappa", a.kappa)?;
    out.set_item("ambiguous", a.ambiguous)?;
    out.set_item("notes", a.notes.clone())?;
    out.set_item("factorizations", a.factorizations)?;
    out.set_item("max_factor_entries", a.max_factor_entries)?;
    out.set_item("orderings", a.orderings.clone())?;
    Ok(out)
}

/// Inertia of A - shift I for the symmetric matrix whose lower triangle is given as COO arrays
/// (rows >= cols, duplicates summed).
#[pyfunction(name = "symmetric_inertia")]
fn py_symmetric_inertia<'py>(
    py: Python<'py>,
    dim: usize,
    rows: PyReadonlyArray1<'_, i64>,
    cols: PyReadonlyArray1<'_, i64>,
    vals: PyReadonlyArray1<'_, f64>,
    shift: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let (r, c, v) = (rows.as_slice()?, cols.as_slice()?, vals.as_slice()?);
    if r.len() != c.len() || r.len() != v.len() {
        return Err(PyValueError::new_err("rows, cols and vals must have the same length"));
    }
    let mut entries = Vec::with_capacity(r.len());
    for t in 0..r.len() {
        if r[t] < 0 || c[t] < 0 {
            return Err(PyValueError::new_err(format!("negative index at entry {t}")));
        }
        entries.push((r[t] as usize, c[t] as usize, v[t]));
    }
    let count = py.detach(|| -> crate::Result<_> {
        let counter = InertiaCounter::new(SymmetricLower::from_lower_entries(dim, entries)?)?;
        counter.count_below(shift)
    })?;
    let out = PyDict::new(py);
    out.set_item("shift", count.shift)?;
    out.set_item("negative", count.inertia.negative)?;
    out.set_item("zero", count.inertia.zero)?;
    out.set_item("positive", count.inertia.positive)?;
    out.set_item("backward_error", count.backward_error)?;
    out.set_item("two_by_two_pivots", count.two_by_two_pivots)?;
    out.set_item("max_l", count.max_l)?;
    Ok(out)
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
