//! Bindings for `crate::generic` (generic bearing rigidity): conversion and validation only.

use super::{contiguous, FormationError};
use crate::generic::{generic_rigidity as core_generic_rigidity, random_rank_mod_p as core_random_rank_mod_p};
use numpy::{IntoPyArray, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// (m, 2) int64 array -> validated-later index pairs; negative indices are rejected here.
fn edge_pairs(edges: &PyReadonlyArray2<'_, i64>) -> PyResult<Vec<[usize; 2]>> {
    let shape = edges.shape();
    if shape[0] == 0 {
        return Ok(Vec::new());
    }
    if shape[1] != 2 {
        return Err(FormationError::new_err(format!("edges must have shape (m, 2); got {shape:?}")));
    }
    let flat = contiguous(edges, "edges")?;
    flat.chunks_exact(2)
        .enumerate()
        .map(|(k, e)| {
            if e[0] < 0 || e[1] < 0 {
                Err(FormationError::new_err(format!("edge {k} = ({}, {}) has a negative agent index", e[0], e[1])))
            } else {
                Ok([e[0] as usize, e[1] as usize])
            }
        })
        .collect()
}

fn non_negative(value: i64, what: &str) -> PyResult<usize> {
    usize::try_from(value).map_err(|_| FormationError::new_err(format!("{what} must be >= 0; got {value}")))
}

/// Whether the graph is generically bearing rigid in R^d (pebble game).
#[pyfunction]
fn is_generically_rigid(py: Python<'_>, n: i64, edges: PyReadonlyArray2<'_, i64>, d: i64) -> PyResult<bool> {
    let (n, d) = (non_negative(n, "n")?, non_negative(d, "d")?);
    let e = edge_pairs(&edges)?;
    Ok(py.detach(|| core_generic_rigidity(n, &e, d))?.rigid)
}

/// Pebble-game result as a dict.
#[pyfunction]
fn generic_rigidity<'py>(py: Python<'py>, n: i64, edges: PyReadonlyArray2<'_, i64>, d: i64) -> PyResult<Bound<'py, PyDict>> {
    let (n, d) = (non_negative(n, "n")?, non_negative(d, "d")?);
    let e = edge_pairs(&edges)?;
    let g = py.detach(|| core_generic_rigidity(n, &e, d))?;
    let out = PyDict::new(py);
    out.set_item("n", g.n)?;
    out.set_item("d", g.d)?;
    out.set_item("rigid", g.rigid)?;
    out.set_item("rank", g.rank)?;
    out.set_item("expected_rank", g.expected_rank)?;
    let copies: Vec<i64> = g.independent_copies.iter().map(|&c| c as i64).collect();
    out.set_item("independent_copies", copies.into_pyarray(py))?;
    let redundant: Vec<i64> = g.redundant_edges.iter().map(|&c| c as i64).collect();
    out.set_item("redundant_edges", redundant.into_pyarray(py))?;
    out.set_item("components", g.components)?;
    Ok(out)
}

/// Rank of a bearing rigidity matrix at a random integer realization modulo a random prime.
#[pyfunction]
fn random_rank_mod_p<'py>(
    py: Python<'py>,
    n: i64,
    edges: PyReadonlyArray2<'_, i64>,
    d: i64,
    seed: u64,
    bound: i64,
) -> PyResult<Bound<'py, PyDict>> {
    let (n, d) = (non_negative(n, "n")?, non_negative(d, "d")?);
    let bound = non_negative(bound, "bound")? as u64;
    let e = edge_pairs(&edges)?;
    let r = py.detach(|| core_random_rank_mod_p(n, &e, d, seed, bound))?;
    let out = PyDict::new(py);
    out.set_item("rank", r.rank)?;
    out.set_item("expected_rank", r.expected_rank)?;
    out.set_item("rigid", r.rigid)?;
    out.set_item("prime", r.prime)?;
    out.set_item("bound", r.bound)?;
    out.set_item("seed", seed)?;
    out.set_item("failure_probability_bound", r.failure_probability_bound)?;
    out.set_item("positions", r.positions.into_pyarray(py).reshape([n, d])?)?;
    Ok(out)
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(is_generically_rigid, m)?)?;
    m.add_function(wrap_pyfunction!(generic_rigidity, m)?)?;
    m.add_function(wrap_pyfunction!(random_rank_mod_p, m)?)?;
    m.add("MAX_DIMENSION", crate::generic::MAX_DIMENSION)?;
    m.add("MAX_COORDINATE_BOUND", crate::generic::MAX_BOUND)?;
    Ok(())
}
