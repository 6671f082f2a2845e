//! Bindings for `stability`, `exact` and `explore`: conversion only. Results are plain dicts;
//! big rationals cross as (numerator, denominator) decimal-string pairs, which the Python layer
//! turns into `fractions.Fraction`.

use super::{rank_decision_to_py, PyFormation};
use crate::exact::{certify, ExactCertificate, RationalFormation, EXACT_MAX_COORD_BITS, EXACT_MAX_DIM};
use crate::explore::{certify_cases, explore_chunk, Case, ChunkResult, ExploreConfig};
use crate::rank::DEFAULT_RTOL;
use crate::stability::{stability, StabilityReport, DEFAULT_EIG_RTOL, EIGEN_MAX_DIM};
use faer::c64;
use num_rational::BigRational;
use numpy::IntoPyArray;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

fn rational_pair(x: &BigRational) -> (String, String) {
    (x.numer().to_string(), x.denom().to_string())
}

fn complex_array<'py>(py: Python<'py>, v: &[c64]) -> Bound<'py, numpy::PyArray1<c64>> {
    v.to_vec().into_pyarray(py)
}

fn report_to_py<'py>(py: Python<'py>, r: &StabilityReport) -> PyResult<Bound<'py, PyDict>> {
    let out = PyDict::new(py);
    out.set_item("eigenvalues", complex_array(py, &r.eigenvalues))?;
    out.set_item("min_real_part", r.min_real_part)?;
    out.set_item("min_nonzero_real_part", r.min_nonzero_real_part)?;
    out.set_item("rtol", r.rtol)?;
    out.set_item("scale", r.scale)?;
    out.set_item("tolerance", r.tolerance)?;
    out.set_item("zero_cluster", r.zero_cluster)?;
    out.set_item("zero_geometric_multiplicity", r.zero_geometric_multiplicity())?;
    out.set_item("laplacian_rank", rank_decision_to_py(py, &r.laplacian_rank)?)?;
    out.set_item("zero_semisimple", r.zero_semisimple)?;
    out.set_item("near_imaginary_axis", complex_array(py, &r.near_imaginary_axis))?;
    out.set_item("acyclic", r.acyclic)?;
    out.set_item("method", r.method)?;
    out.set_item("verdict", r.verdict.as_str())?;
    out.set_item("reason", r.reason.clone())?;
    match &r.unstable_mode {
        Some((z, v)) => {
            out.set_item(
                "unstable_eigenvalue",
                pyo3::types::PyComplex::from_doubles(py, z.re, z.im),
            )?;
            out.set_item("unstable_eigenvector", complex_array(py, v))?;
        }
        None => {
            out.set_item("unstable_eigenvalue", py.None())?;
            out.set_item("unstable_eigenvector", py.None())?;
        }
    }
    Ok(out)
}

fn certificate_to_py<'py>(py: Python<'py>, c: &ExactCertificate) -> PyResult<Bound<'py, PyDict>> {
    let out = PyDict::new(py);
    out.set_item("dim", c.dim)?;
    out.set_item("rigidity_rank", c.rigidity_rank)?;
    out.set_item("laplacian_rank", c.laplacian_rank)?;
    out.set_item("laplacian_squared_rank", c.laplacian_squared_rank)?;
    out.set_item("rigid_rank", c.rigid_rank)?;
    out.set_item("infinitesimally_rigid", c.infinitesimally_rigid)?;
    out.set_item("persistent", c.persistent)?;
    out.set_item("charpoly", c.charpoly.iter().map(rational_pair).collect::<Vec<_>>())?;
    out.set_item("scale", c.scale.to_string())?;
    out.set_item("zero_algebraic_multiplicity", c.zero_algebraic_multiplicity)?;
    out.set_item("zero_geometric_multiplicity", c.zero_geometric_multiplicity)?;
    out.set_item("zero_semisimple", c.zero_semisimple)?;
    out.set_item(
        "routh_first_column",
        c.routh.first_column.iter().map(rational_pair).collect::<Vec<_>>(),
    )?;
    out.set_item("routh_degenerate_at", c.routh.degenerate_at)?;
    out.set_item("routh_sign_changes", c.routh.sign_changes)?;
    let roots = PyDict::new(py);
    roots.set_item("degree", c.roots.degree)?;
    roots.set_item("left", c.roots.left)?;
    roots.set_item("zero", c.roots.zero)?;
    roots.set_item("imaginary", c.roots.imaginary)?;
    roots.set_item("right", c.roots.right)?;
    out.set_item("roots", roots)?;
    out.set_item("real_negative_eigenvalues", c.real_negative_eigenvalues)?;
    out.set_item("verdict", c.verdict.as_str())?;
    out.set_item("reason", c.reason.clone())?;
    Ok(out)
}

fn case_to_py<'py>(py: Python<'py>, c: &Case) -> PyResult<Bound<'py, PyDict>> {
    let out = PyDict::new(py);
    out.set_item("n", c.n)?;
    out.set_item("d", c.d)?;
    out.set_item("sample", c.sample)?;
    out.set_item("positions", super::matrix_to_py(py, c.positions.clone(), c.n, c.d)?)?;
    out.set_item("edges", c.edges.iter().map(|&[i, j]| (i, j)).collect::<Vec<_>>())?;
    out.set_item("min_real_part", c.min_real_part)?;
    out.set_item("verdict", c.verdict.as_str())?;
    out.set_item("eigenvalues", complex_array(py, &c.eigenvalues))?;
    out.set_item("integer_coordinates", c.integer_coordinates)?;
    Ok(out)
}

fn chunk_to_py<'py>(
    py: Python<'py>,
    r: &ChunkResult,
    certificates: Vec<Option<PyResult<Bound<'py, PyDict>>>>,
) -> PyResult<Bound<'py, PyDict>> {
    let out = PyDict::new(py);
    for (k, v) in [
        ("generated", r.generated),
        ("rejected", r.rejected),
        ("ambiguous", r.ambiguous),
        ("accepted", r.accepted),
        ("stable", r.stable),
        ("unstable", r.unstable),
        ("undecided", r.undecided),
    ] {
        out.set_item(k, v)?;
    }
    let worst = PyList::empty(py);
    for (case, cert) in r.worst.iter().zip(certificates) {
        let c = case_to_py(py, case)?;
        if let Some(cert) = cert {
            c.set_item("exact", cert?)?;
        }
        worst.append(c)?;
    }
    out.set_item("worst", worst)?;
    Ok(out)
}

/// Floating-point stability report of a CoreFormation (see `bearingrs.stability`).
#[pyfunction]
#[pyo3(signature = (formation, rtol = None, rank_rtol = None))]
fn stability_report<'py>(
    py: Python<'py>,
    formation: &PyFormation,
    rtol: Option<f64>,
    rank_rtol: Option<f64>,
) -> PyResult<Bound<'py, PyDict>> {
    let (rtol, rank_rtol) = (rtol.unwrap_or(DEFAULT_EIG_RTOL), rank_rtol.unwrap_or(DEFAULT_RTOL));
    let r = py.detach(|| stability(&formation.inner, rtol, rank_rtol))?;
    report_to_py(py, &r)
}

/// Exact certificate of a rational formation given as decimal numerator / denominator strings
/// (row-major n x d) and a flat edge list.
#[pyfunction]
fn exact_certificate<'py>(
    py: Python<'py>,
    numerators: Vec<String>,
    denominators: Vec<String>,
    d: usize,
    edges: Vec<i64>,
) -> PyResult<Bound<'py, PyDict>> {
    let c = py.detach(|| RationalFormation::parse(&numerators, &denominators, d, &edges).and_then(|f| certify(&f)))?;
    certificate_to_py(py, &c)
}

/// One chunk of the explorer: samples start..start + count of one n.
#[pyfunction]
#[pyo3(signature = (n, d, seed, min_out, max_out, require_rigid, require_persistent, require_proposition_1,
                    coord_bound, keep, start, count, certify_worst, eig_rtol = None, rank_rtol = None))]
#[allow(clippy::too_many_arguments)]
fn explore_samples<'py>(
    py: Python<'py>,
    n: usize,
    d: usize,
    seed: u64,
    min_out: usize,
    max_out: usize,
    require_rigid: bool,
    require_persistent: bool,
    require_proposition_1: bool,
    coord_bound: Option<i64>,
    keep: usize,
    start: u64,
    count: u64,
    certify_worst: bool,
    eig_rtol: Option<f64>,
    rank_rtol: Option<f64>,
) -> PyResult<Bound<'py, PyDict>> {
    let cfg = ExploreConfig {
        n,
        d,
        seed,
        min_out,
        max_out,
        require_rigid,
        require_persistent,
        require_proposition_1,
        coord_bound,
        keep,
        eig_rtol: eig_rtol.unwrap_or(DEFAULT_EIG_RTOL),
        rank_rtol: rank_rtol.unwrap_or(DEFAULT_RTOL),
    };
    let (r, certs) = py.detach(|| -> crate::Result<_> {
        let r = explore_chunk(&cfg, start, count)?;
        let certs = if certify_worst && coord_bound.is_some() {
            Some(certify_cases(&r.worst))
        } else {
            None
        };
        Ok((r, certs))
    })?;
    let converted = match certs {
        Some(list) => list
            .into_iter()
            .map(|c| Some(c.map_err(PyErr::from).and_then(|c| certificate_to_py(py, &c))))
            .collect(),
        None => (0..r.worst.len()).map(|_| None).collect(),
    };
    chunk_to_py(py, &r, converted)
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(stability_report, m)?)?;
    m.add_function(wrap_pyfunction!(exact_certificate, m)?)?;
    m.add_function(wrap_pyfunction!(explore_samples, m)?)?;
    m.add("EIGEN_MAX_DIM", EIGEN_MAX_DIM)?;
    m.add("DEFAULT_EIG_RTOL", DEFAULT_EIG_RTOL)?;
    m.add("EXACT_MAX_DIM", EXACT_MAX_DIM)?;
    m.add("EXACT_MAX_COORD_BITS", EXACT_MAX_COORD_BITS)?;
    Ok(())
}
