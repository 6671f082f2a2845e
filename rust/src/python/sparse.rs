//! Bindings for the sparse verdicts (`sparse_analysis`): `analyze_sparse(core_formation, rtol)`
//! returns a dict; conversion only.

use super::{faer_to_py, PyFormation};
use crate::rank::SpectralDecision;
use crate::sparse_analysis::{analyze_sparse_parts, MAX_EXTRA_NULLITY, SPARSE_DEFAULT_RTOL, SPARSE_MIN_RTOL};
use numpy::IntoPyArray;
use pyo3::prelude::*;
use pyo3::types::PyDict;

fn spectral_decision_to_py<'py>(py: Python<'py>, s: &SpectralDecision) -> PyResult<Bound<'py, PyDict>> {
    let out = PyDict::new(py);
    out.set_item("eigenvalues", s.eigenvalues.clone().into_pyarray(py))?;
    out.set_item("residual_bounds", s.residual_bounds.clone().into_pyarray(py))?;
    out.set_item("dim", s.dim)?;
    out.set_item("known_null", s.known_null)?;
    out.set_item("scale", s.scale)?;
    out.set_item("rank", s.rank)?;
    out.set_item("rtol", s.rtol)?;
    out.set_item("tolerance", s.tolerance)?;
    out.set_item("smallest_kept", s.smallest_kept)?;
    out.set_item("largest_dropped", s.largest_dropped)?;
    out.set_item("gap", s.gap)?;
    out.set_item("ambiguous", s.ambiguous)?;
    Ok(out)
}

#[pyfunction(name = "analyze_sparse")]
#[pyo3(signature = (formation, rtol = None, persistence = true))]
fn py_analyze_sparse<'py>(py: Python<'py>, formation: &PyFormation, rtol: Option<f64>, persistence: bool) -> PyResult<Bound<'py, PyDict>> {
    let rtol = rtol.unwrap_or(SPARSE_DEFAULT_RTOL);
    let a = py.detach(|| analyze_sparse_parts(&formation.inner, rtol, persistence))?;
    let out = PyDict::new(py);
    out.set_item("rigidity", spectral_decision_to_py(py, &a.rigidity)?)?;
    if persistence {
        out.set_item("laplacian", spectral_decision_to_py(py, &a.laplacian)?)?;
    } else {
        out.set_item("laplacian", py.None())?;
    }
    out.set_item("trivial_motions", faer_to_py(py, &a.trivial_motions)?)?;
    out.set_item("rigid_rank", a.rigid_rank)?;
    out.set_item("infinitesimally_rigid", a.infinitesimally_rigid)?;
    out.set_item("persistent", a.persistent)?;
    out.set_item("rigidity_eigenvalue", a.rigidity_eigenvalue)?;
    out.set_item("kappa", a.kappa)?;
    out.set_item("ambiguous", a.ambiguous)?;
    out.set_item("notes", a.notes.clone())?;
    out.set_item("solves", a.solves)?;
    Ok(out)
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(py_analyze_sparse, m)?)?;
    m.add("SPARSE_DEFAULT_RTOL", SPARSE_DEFAULT_RTOL)?;
    m.add("SPARSE_MIN_RTOL", SPARSE_MIN_RTOL)?;
    m.add("MAX_EXTRA_NULLITY", MAX_EXTRA_NULLITY)?;
    Ok(())
}
