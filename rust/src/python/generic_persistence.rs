//! Bindings for `crate::generic_persistence` (generic bearing persistence): conversion only.

use super::generic::{count_arg, edge_pairs, u64_arg};
use crate::generic_persistence::{EdgeChange, GenericPersistence};
use numpy::{IntoPyArray, PyArray2, PyArrayMethods, PyReadonlyArray2};
use pyo3::exceptions::PyKeyError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// Generic persistence report (see `bearingrs.generic.generic_persistence`). Item access reads
/// the attribute of that name.
#[pyclass(name = "GenericPersistence", module = "bearingrs._core", frozen)]
pub struct PyGenericPersistence {
    inner: GenericPersistence,
}

const KEYS: [&str; 21] = [
    "n",
    "d",
    "edges",
    "rigidity_rank",
    "modular_rigidity_rank",
    "laplacian_rank",
    "rigidity_nullity",
    "laplacian_nullity",
    "defect",
    "rigid",
    "persistent",
    "defect_agents",
    "trials",
    "seed",
    "bound",
    "prime",
    "positions",
    "failure_probability_bound",
    "repair",
    "repaired_edges",
    "repaired",
];

fn pairs_list(e: &[[usize; 2]]) -> Vec<(usize, usize)> {
    e.iter().map(|&[i, j]| (i, j)).collect()
}

fn change_tuple(c: &EdgeChange) -> (&'static str, usize, usize) {
    match *c {
        EdgeChange::Reverse([i, j]) => ("reverse", i, j),
        EdgeChange::Add([i, j]) => ("add", i, j),
    }
}

#[pymethods]
impl PyGenericPersistence {
    #[getter]
    fn n(&self) -> usize {
        self.inner.n
    }
    #[getter]
    fn d(&self) -> usize {
        self.inner.d
    }
    /// The distinct directed edges analysed, as (i, j) tuples.
    #[getter]
    fn edges(&self) -> Vec<(usize, usize)> {
        pairs_list(&self.inner.edges)
    }
    /// Generic rank of R_B (exact: pebble game).
    #[getter]
    fn rigidity_rank(&self) -> usize {
        self.inner.rigidity_rank
    }
    /// Rank of the integer R~ mod p at the witnessing realization (a cross-check).
    #[getter]
    fn modular_rigidity_rank(&self) -> usize {
        self.inner.modular_rigidity_rank
    }
    /// Largest rank mod p of the scaled L_B over the trials.
    #[getter]
    fn laplacian_rank(&self) -> usize {
        self.inner.laplacian_rank
    }
    #[getter]
    fn rigidity_nullity(&self) -> usize {
        self.inner.rigidity_nullity
    }
    #[getter]
    fn laplacian_nullity(&self) -> usize {
        self.inner.laplacian_nullity
    }
    /// dim Null(L_B) - dim Null(R_B) at generic positions.
    #[getter]
    fn defect(&self) -> usize {
        self.inner.defect
    }
    #[getter]
    fn rigid(&self) -> bool {
        self.inner.rigid
    }
    /// True is proved; False may be wrong with probability <= failure_probability_bound.
    #[getter]
    fn persistent(&self) -> bool {
        self.inner.persistent
    }
    /// Agents whose out-neighbourhoods carry the defect.
    #[getter]
    fn defect_agents(&self) -> Vec<usize> {
        self.inner.defect_agents.clone()
    }
    #[getter]
    fn trials(&self) -> u32 {
        self.inner.trials
    }
    #[getter]
    fn seed(&self) -> u64 {
        self.inner.seed
    }
    #[getter]
    fn bound(&self) -> u64 {
        self.inner.bound
    }
    #[getter]
    fn prime(&self) -> u64 {
        self.inner.prime
    }
    /// The integer realization of the witnessing trial, (n, d) int64.
    #[getter]
    fn positions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<i64>>> {
        self.inner
            .positions
            .clone()
            .into_pyarray(py)
            .reshape([self.inner.n, self.inner.d])
    }
    #[getter]
    fn failure_probability_bound(&self) -> f64 {
        self.inner.failure_probability_bound
    }
    /// Greedy repair as ("reverse" | "add", i, j) tuples; None when not attempted.
    #[getter]
    fn repair(&self) -> Option<Vec<(&'static str, usize, usize)>> {
        self.inner
            .repair
            .as_ref()
            .map(|r| r.iter().map(change_tuple).collect())
    }
    /// The edges after the repair (certified generically persistent); None without a repair.
    #[getter]
    fn repaired_edges(&self) -> Option<Vec<(usize, usize)>> {
        self.inner.repaired_edges.as_deref().map(pairs_list)
    }
    /// Whether a repair was computed (persistent digraphs need none).
    #[getter]
    fn repaired(&self) -> bool {
        self.inner.repaired_edges.is_some()
    }
    fn keys(&self) -> Vec<&'static str> {
        KEYS.to_vec()
    }
    fn __getitem__<'py>(slf: &Bound<'py, Self>, key: &str) -> PyResult<Bound<'py, PyAny>> {
        if !KEYS.contains(&key) {
            return Err(PyKeyError::new_err(key.to_string()));
        }
        slf.getattr(key)
    }
    /// The fields as a dict (positions as nested lists).
    fn to_dict<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyDict>> {
        let py = slf.py();
        let out = PyDict::new(py);
        for k in KEYS {
            let v = slf.getattr(k)?;
            if k == "positions" {
                out.set_item(k, v.call_method0("tolist")?)?;
            } else {
                out.set_item(k, v)?;
            }
        }
        Ok(out)
    }
    fn __repr__(&self) -> String {
        let g = &self.inner;
        let b = |x: bool| if x { "True" } else { "False" };
        format!(
            "GenericPersistence(n={}, d={}, m={}, rigid={}, persistent={}, defect={}, defect_agents={:?}, failure_probability_bound={:.3e})",
            g.n,
            g.d,
            g.edges.len(),
            b(g.rigid),
            b(g.persistent),
            g.defect,
            g.defect_agents,
            g.failure_probability_bound
        )
    }
    fn __eq__(&self, other: &Bound<'_, PyAny>) -> bool {
        other
            .cast::<PyGenericPersistence>()
            .is_ok_and(|o| o.get().inner == self.inner)
    }
}

/// Generic bearing persistence of a digraph (exact ranks modulo random primes).
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn generic_persistence(
    py: Python<'_>,
    n: &Bound<'_, PyAny>,
    edges: PyReadonlyArray2<'_, i64>,
    d: &Bound<'_, PyAny>,
    seed: &Bound<'_, PyAny>,
    bound: &Bound<'_, PyAny>,
    trials: &Bound<'_, PyAny>,
    repair: bool,
) -> PyResult<PyGenericPersistence> {
    let (n, d) = (count_arg(n, "n")?, count_arg(d, "d")?);
    let (seed, bound) = (u64_arg(seed, "seed")?, u64_arg(bound, "bound")?);
    let trials = u64_arg(trials, "trials")?;
    let trials = u32::try_from(trials).unwrap_or(u32::MAX);
    let e = edge_pairs(&edges)?;
    let inner = super::guard::run(py, || {
        crate::generic_persistence::generic_persistence(n, &e, d, seed, bound, trials, repair)
    })??;
    Ok(PyGenericPersistence { inner })
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyGenericPersistence>()?;
    m.add_function(wrap_pyfunction!(generic_persistence, m)?)?;
    m.add(
        "MAX_PERSISTENCE_TRIALS",
        crate::generic_persistence::MAX_TRIALS,
    )?;
    m.add(
        "MAX_REPAIR_COLUMNS",
        crate::generic_persistence::MAX_REPAIR_COLUMNS,
    )?;
    Ok(())
}
