//! Bindings for `crate::generic` (generic bearing rigidity): conversion and validation only.
//!
//! Counts (n, d, seed, bound) arrive as arbitrary Python ints and are range-checked here, so a
//! negative or huge value (2**64, 10**30) is a `ParameterError` naming the argument, never an
//! `OverflowError` or a panic; sizes that are representable but do not fit in memory are refused
//! by the core (`ResourceLimitError`) before anything is allocated.

use super::{contiguous, FormationError, ParameterError};
use crate::generic::{generic_rigidity as core_generic_rigidity, GenericRigidity, ModularRank};
use num_bigint::BigInt;
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods,
};
use pyo3::exceptions::PyKeyError;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyInt, PyList};

/// A non-negative Python int that fits in u64, else `ParameterError` naming `what`.
pub(crate) fn u64_arg(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<u64> {
    if obj.is_instance_of::<PyBool>() || !obj.is_instance_of::<PyInt>() {
        // numpy integers are not PyInt subclasses: accept anything with __index__.
        let index = obj
            .call_method0("__index__")
            .ok()
            .filter(|_| !obj.is_instance_of::<PyBool>());
        return match index {
            Some(i) => u64_arg(&i, what),
            None => Err(ParameterError::new_err(format!(
                "{what} must be an integer; got {}",
                describe(obj)
            ))),
        };
    }
    let value: BigInt = obj.extract()?;
    u64::try_from(&value).map_err(|_| {
        ParameterError::new_err(format!("{what} must be in 0..2**64 - 1; got {value}"))
    })
}

fn describe(obj: &Bound<'_, PyAny>) -> String {
    let ty = obj
        .get_type()
        .name()
        .map_or_else(|_| "?".to_string(), |n| n.to_string());
    format!(
        "{} ({ty})",
        obj.repr()
            .map_or_else(|_| "?".to_string(), |r| r.to_string())
    )
}

/// A count argument: `u64_arg`, then it must fit in usize.
pub(super) fn count_arg(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<usize> {
    let v = u64_arg(obj, what)?;
    usize::try_from(v).map_err(|_| {
        ParameterError::new_err(format!(
            "{what} = {v} does not fit this machine's word size"
        ))
    })
}

/// (m, 2) int64 array -> index pairs; negative indices are rejected here, the rest by the core.
pub(super) fn edge_pairs(edges: &PyReadonlyArray2<'_, i64>) -> PyResult<Vec<[usize; 2]>> {
    let shape = edges.shape();
    if shape[0] == 0 {
        return Ok(Vec::new());
    }
    if shape[1] != 2 {
        return Err(FormationError::new_err(format!(
            "edges must have shape (m, 2); got {shape:?}"
        )));
    }
    let flat = contiguous(edges, "edges")?;
    flat.chunks_exact(2)
        .enumerate()
        .map(|(k, e)| {
            if e[0] < 0 || e[1] < 0 {
                Err(FormationError::new_err(format!(
                    "edge {k} = ({}, {}) has a negative agent index",
                    e[0], e[1]
                )))
            } else {
                Ok([e[0] as usize, e[1] as usize])
            }
        })
        .collect()
}

fn usize_array<'py>(py: Python<'py>, v: &[usize]) -> Bound<'py, PyArray1<i64>> {
    v.iter()
        .map(|&c| c as i64)
        .collect::<Vec<_>>()
        .into_pyarray(py)
}

/// Pebble-game result for generic bearing rigidity (see `bearingrs.generic.generic_rigidity`).
/// Item access (`g["rank"]`) reads the attribute of that name.
#[pyclass(name = "GenericRigidity", module = "bearingrs._core", frozen)]
pub struct PyGenericRigidity {
    inner: GenericRigidity,
}

const GENERIC_KEYS: [&str; 8] = [
    "n",
    "d",
    "rigid",
    "rank",
    "expected_rank",
    "independent_copies",
    "redundant_edges",
    "components",
];

#[pymethods]
impl PyGenericRigidity {
    #[getter]
    fn n(&self) -> usize {
        self.inner.n
    }
    #[getter]
    fn d(&self) -> usize {
        self.inner.d
    }
    /// Generically infinitesimally bearing rigid: rank == expected_rank.
    #[getter]
    fn rigid(&self) -> bool {
        self.inner.rigid
    }
    /// Generic rank of R_B (independent edge copies of the (d, d+1) count matroid).
    #[getter]
    fn rank(&self) -> usize {
        self.inner.rank
    }
    /// dn - d - 1 (Theorem 2(c)).
    #[getter]
    fn expected_rank(&self) -> usize {
        self.inner.expected_rank
    }
    /// For each input edge, how many of its d - 1 copies are independent (int64 array).
    #[getter]
    fn independent_copies<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<i64>> {
        usize_array(py, &self.inner.independent_copies)
    }
    /// Input edges with no independent copy (int64 array).
    #[getter]
    fn redundant_edges<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<i64>> {
        usize_array(py, &self.inner.redundant_edges)
    }
    /// Maximal generically rigid vertex sets, sorted lists; isolated agents are singletons.
    #[getter]
    fn components<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        PyList::new(py, &self.inner.components)
    }
    fn keys(&self) -> Vec<&'static str> {
        GENERIC_KEYS.to_vec()
    }
    fn __getitem__<'py>(slf: &Bound<'py, Self>, key: &str) -> PyResult<Bound<'py, PyAny>> {
        if !GENERIC_KEYS.contains(&key) {
            return Err(PyKeyError::new_err(key.to_string()));
        }
        slf.getattr(key)
    }
    /// The fields as a dict (arrays as lists).
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let g = &self.inner;
        let out = PyDict::new(py);
        out.set_item("n", g.n)?;
        out.set_item("d", g.d)?;
        out.set_item("rigid", g.rigid)?;
        out.set_item("rank", g.rank)?;
        out.set_item("expected_rank", g.expected_rank)?;
        out.set_item("independent_copies", g.independent_copies.clone())?;
        out.set_item("redundant_edges", g.redundant_edges.clone())?;
        out.set_item("components", self.components(py)?)?;
        Ok(out)
    }
    fn __repr__(&self) -> String {
        let g = &self.inner;
        format!(
            "GenericRigidity(n={}, d={}, rigid={}, rank={}, expected_rank={}, components={}, redundant_edges={})",
            g.n,
            g.d,
            if g.rigid { "True" } else { "False" },
            g.rank,
            g.expected_rank,
            g.components.len(),
            g.redundant_edges.len()
        )
    }
    fn __eq__(&self, other: &Bound<'_, PyAny>) -> bool {
        other
            .cast::<PyGenericRigidity>()
            .is_ok_and(|o| o.get().inner == self.inner)
    }
}

/// Result of `bearingrs.generic.random_rank_mod_p`. Item access reads the attribute.
#[pyclass(name = "ModularRank", module = "bearingrs._core", frozen)]
pub struct PyModularRank {
    inner: ModularRank,
    n: usize,
    d: usize,
    seed: u64,
}

const MODULAR_KEYS: [&str; 8] = [
    "rank",
    "expected_rank",
    "rigid",
    "prime",
    "bound",
    "seed",
    "failure_probability_bound",
    "positions",
];

#[pymethods]
impl PyModularRank {
    #[getter]
    fn rank(&self) -> usize {
        self.inner.rank
    }
    #[getter]
    fn expected_rank(&self) -> usize {
        self.inner.expected_rank
    }
    /// rank == dn - d - 1: proves generic rigidity (the error is one-sided).
    #[getter]
    fn rigid(&self) -> bool {
        self.inner.rigid
    }
    /// The prime p in [2^47, 2^48).
    #[getter]
    fn prime(&self) -> u64 {
        self.inner.prime
    }
    #[getter]
    fn bound(&self) -> u64 {
        self.inner.bound
    }
    #[getter]
    fn seed(&self) -> u64 {
        self.seed
    }
    /// Upper bound on P(rank < generic rank).
    #[getter]
    fn failure_probability_bound(&self) -> f64 {
        self.inner.failure_probability_bound
    }
    /// The integer realization used, (n, d) int64.
    #[getter]
    fn positions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<i64>>> {
        self.inner
            .positions
            .clone()
            .into_pyarray(py)
            .reshape([self.n, self.d])
    }
    fn keys(&self) -> Vec<&'static str> {
        MODULAR_KEYS.to_vec()
    }
    fn __getitem__<'py>(slf: &Bound<'py, Self>, key: &str) -> PyResult<Bound<'py, PyAny>> {
        if !MODULAR_KEYS.contains(&key) {
            return Err(PyKeyError::new_err(key.to_string()));
        }
        slf.getattr(key)
    }
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let r = &self.inner;
        let out = PyDict::new(py);
        out.set_item("rank", r.rank)?;
        out.set_item("expected_rank", r.expected_rank)?;
        out.set_item("rigid", r.rigid)?;
        out.set_item("prime", r.prime)?;
        out.set_item("bound", r.bound)?;
        out.set_item("seed", self.seed)?;
        out.set_item("failure_probability_bound", r.failure_probability_bound)?;
        let rows: Vec<Vec<i64>> = r
            .positions
            .chunks(self.d.max(1))
            .map(|c| c.to_vec())
            .collect();
        out.set_item("positions", rows)?;
        Ok(out)
    }
    fn __repr__(&self) -> String {
        let r = &self.inner;
        format!(
            "ModularRank(rank={}, expected_rank={}, rigid={}, prime={}, seed={}, failure_probability_bound={:.3e})",
            r.rank,
            r.expected_rank,
            if r.rigid { "True" } else { "False" },
            r.prime,
            self.seed,
            r.failure_probability_bound
        )
    }
    fn __eq__(&self, other: &Bound<'_, PyAny>) -> bool {
        other.cast::<PyModularRank>().is_ok_and(|o| {
            let o = o.get();
            o.inner == self.inner && (o.n, o.d, o.seed) == (self.n, self.d, self.seed)
        })
    }
}

fn pebble_game(
    py: Python<'_>,
    n: &Bound<'_, PyAny>,
    edges: &PyReadonlyArray2<'_, i64>,
    d: &Bound<'_, PyAny>,
) -> PyResult<GenericRigidity> {
    let (n, d) = (count_arg(n, "n")?, count_arg(d, "d")?);
    let e = edge_pairs(edges)?;
    Ok(super::guard::run(py, || core_generic_rigidity(n, &e, d))??)
}

/// Whether the graph is generically bearing rigid in R^d (pebble game).
#[pyfunction]
fn is_generically_rigid(
    py: Python<'_>,
    n: &Bound<'_, PyAny>,
    edges: PyReadonlyArray2<'_, i64>,
    d: &Bound<'_, PyAny>,
) -> PyResult<bool> {
    let (n, d) = (count_arg(n, "n")?, count_arg(d, "d")?);
    let e = edge_pairs(&edges)?;
    Ok(py.detach(|| crate::generic::is_generically_rigid(n, &e, d))?)
}

/// Pebble-game analysis of generic bearing rigidity.
#[pyfunction]
fn generic_rigidity(
    py: Python<'_>,
    n: &Bound<'_, PyAny>,
    edges: PyReadonlyArray2<'_, i64>,
    d: &Bound<'_, PyAny>,
) -> PyResult<PyGenericRigidity> {
    Ok(PyGenericRigidity {
        inner: pebble_game(py, n, &edges, d)?,
    })
}

/// Rank of a bearing rigidity matrix at a random integer realization modulo a random prime.
#[pyfunction]
fn random_rank_mod_p(
    py: Python<'_>,
    n: &Bound<'_, PyAny>,
    edges: PyReadonlyArray2<'_, i64>,
    d: &Bound<'_, PyAny>,
    seed: &Bound<'_, PyAny>,
    bound: &Bound<'_, PyAny>,
) -> PyResult<PyModularRank> {
    let (n, d) = (count_arg(n, "n")?, count_arg(d, "d")?);
    let (seed, bound) = (u64_arg(seed, "seed")?, u64_arg(bound, "bound")?);
    let e = edge_pairs(&edges)?;
    let inner = super::guard::run(py, || {
        crate::generic::random_rank_mod_p(n, &e, d, seed, bound)
    })??;
    Ok(PyModularRank { inner, n, d, seed })
}

/// MemAvailable of /proc/meminfo in bytes (the library's one measure of available memory, used
/// by its working-memory checks); None where it cannot be read (not Linux).
#[pyfunction]
fn available_memory_bytes(py: Python<'_>) -> Option<u64> {
    super::guard::detach(py, crate::generic::available_memory_bytes)
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyGenericRigidity>()?;
    m.add_class::<PyModularRank>()?;
    m.add_function(wrap_pyfunction!(is_generically_rigid, m)?)?;
    m.add_function(wrap_pyfunction!(generic_rigidity, m)?)?;
    m.add_function(wrap_pyfunction!(random_rank_mod_p, m)?)?;
    m.add_function(wrap_pyfunction!(available_memory_bytes, m)?)?;
    m.add("MAX_DIMENSION", crate::generic::MAX_DIMENSION)?;
    m.add("MAX_COORDINATE_BOUND", crate::generic::MAX_BOUND)?;
    Ok(())
}
