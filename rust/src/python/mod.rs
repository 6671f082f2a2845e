//! The pyo3 boundary: converts numpy arrays to and from the core's types, maps `BearingError` to
//! Python exceptions, and releases the GIL around the numerical work. No mathematics here.
//!
//! Conventions for every binding file in this folder:
//! - inputs arrive as C-contiguous float64 / int64 arrays (the Python layer converts);
//! - every core call runs inside `guard::detach(py, ..)` (short calls) or `guard::run(py, ..)`
//!   (calls that can take over a second: Ctrl-C stops them at `crate::interrupt::check` points),
//!   never `py.detach` directly: both run on bearingrs' fork-safe pool with the GIL released;
//! - every error is a `BearingError`, turned into a Python exception by `From` below.

mod digraph_enum;
mod exact;
mod explore;
mod generic;
mod generic_persistence;
mod guard;
mod leader_follower;
mod rank;
mod simulate;
mod sparse;
mod stability;

pub(crate) use rank::rank_decision_to_py;

use crate::analysis::{self, AnalyzeOptions, Method};
use crate::assembly::{
    bearing_laplacian_into, bearing_laplacian_shape, incidence, index_fits, rigidity_matrix_into,
    rigidity_matrix_shape, Csr, CsrIndex,
};
use crate::error::BearingError;
use crate::formation::Formation;
use crate::rank::{AMBIGUITY_FACTOR, DEFAULT_RTOL};
use faer::Mat;
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods,
};
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use rayon::prelude::*;

create_exception!(
    _core,
    BearingrsError,
    PyValueError,
    "Base of every error bearingrs raises for a request it cannot carry out (a ValueError)."
);
create_exception!(
    _core,
    FormationError,
    BearingrsError,
    "Invalid formation input (positions, edges or a configuration); the message names the agent or edge."
);
create_exception!(
    _core,
    ParameterError,
    BearingrsError,
    "An invalid option that is not about the formation (tolerance, step, seed, ordering, budget)."
);
create_exception!(
    _core,
    ResourceLimitError,
    BearingrsError,
    "A valid request that would exceed memory or a documented size limit; the message names the size."
);
create_exception!(
    _core,
    NumericalError,
    BearingrsError,
    "A decomposition failed to converge or produced non-finite values."
);

impl From<BearingError> for PyErr {
    fn from(e: BearingError) -> PyErr {
        match e {
            BearingError::InvalidInput(m) => FormationError::new_err(m),
            BearingError::InvalidParameter(m) => ParameterError::new_err(m),
            BearingError::TooLarge(m) => ResourceLimitError::new_err(m),
            BearingError::Numerical(m) => NumericalError::new_err(m),
            BearingError::Interrupted => {
                pyo3::exceptions::PyKeyboardInterrupt::new_err("interrupted")
            }
        }
    }
}

pub(crate) fn contiguous<'a, T: numpy::Element>(
    a: &'a numpy::PyReadonlyArray<'_, T, numpy::Ix2>,
    what: &str,
) -> PyResult<&'a [T]> {
    a.as_slice()
        .map_err(|_| FormationError::new_err(format!("{what} must be a C-contiguous array")))
}

pub(crate) fn matrix_to_py<'py>(
    py: Python<'py>,
    data: Vec<f64>,
    rows: usize,
    cols: usize,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    data.into_pyarray(py).reshape([rows, cols])
}

pub(crate) fn faer_to_py<'py>(
    py: Python<'py>,
    m: &Mat<f64>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let (rows, cols) = (m.nrows(), m.ncols());
    let mut data = Vec::with_capacity(rows * cols);
    for r in 0..rows {
        for c in 0..cols {
            data.push(m[(r, c)]);
        }
    }
    matrix_to_py(py, data, rows, cols)
}

/// (indptr, indices, data, shape) for `scipy.sparse.csr_array((data, indices, indptr), shape)`.
/// The index arrays are int32 when the shape and nnz fit (scipy's own choice, so its constructor
/// neither converts nor copies them), else int64; each row's column indices are sorted and
/// unique (the assembly guarantees it), i.e. scipy's canonical format.
pub(crate) type CsrParts<'py> = (
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
    Bound<'py, PyArray1<f64>>,
    (usize, usize),
);

pub(crate) fn csr_to_py(py: Python<'_>, a: Csr) -> CsrParts<'_> {
    if index_fits::<i32>(a.ncols, a.indices.len()) {
        let narrow = |v: &[usize]| {
            let out = PyArray1::<i32>::zeros(py, v.len(), false);
            let mut w = out.readwrite();
            let w = w.as_slice_mut().expect("a fresh 1-d array is contiguous");
            guard::detach(py, || {
                w.par_iter_mut()
                    .with_min_len(1 << 16)
                    .zip(v)
                    .for_each(|(o, &x)| *o = x as i32)
            });
            out.into_any()
        };
        let (indptr, indices) = (narrow(&a.indptr), narrow(&a.indices));
        return (indptr, indices, a.data.into_pyarray(py), (a.nrows, a.ncols));
    }
    // usize -> i64 of the same size: `collect` reuses the allocation.
    let indptr: Vec<i64> = a.indptr.into_iter().map(|v| v as i64).collect();
    let indices: Vec<i64> = a.indices.into_iter().map(|v| v as i64).collect();
    (
        indptr.into_pyarray(py).into_any(),
        indices.into_pyarray(py).into_any(),
        a.data.into_pyarray(py),
        (a.nrows, a.ncols),
    )
}

/// The formation matrices that can be assembled straight into numpy arrays.
#[derive(Clone, Copy)]
pub(crate) enum FormationMatrix {
    BearingLaplacian,
    RigidityMatrix,
}

/// Assembles `which` directly into freshly allocated numpy arrays (no Rust-side copy, no index
/// conversion pass; numpy's large allocations are also backed by transparent huge pages where
/// the kernel allows, which halves the page-fault cost of the first write).
pub(crate) fn formation_matrix_to_py<'py>(
    py: Python<'py>,
    f: &Formation,
    which: FormationMatrix,
) -> PyResult<CsrParts<'py>> {
    let shape = match which {
        FormationMatrix::BearingLaplacian => bearing_laplacian_shape(f),
        FormationMatrix::RigidityMatrix => rigidity_matrix_shape(f),
    };
    if index_fits::<i32>(shape.1, shape.2) {
        fill_numpy_csr::<i32>(py, f, which, shape)
    } else {
        fill_numpy_csr::<i64>(py, f, which, shape)
    }
}

fn fill_numpy_csr<'py, I: CsrIndex + numpy::Element>(
    py: Python<'py>,
    f: &Formation,
    which: FormationMatrix,
    (rows, cols, nnz): (usize, usize, usize),
) -> PyResult<CsrParts<'py>> {
    let indptr = PyArray1::<I>::zeros(py, rows + 1, false);
    let indices = PyArray1::<I>::zeros(py, nnz, false);
    let data = PyArray1::<f64>::zeros(py, nnz, false);
    {
        let (mut ip, mut ix, mut dv) = (indptr.readwrite(), indices.readwrite(), data.readwrite());
        let contiguous = |e: numpy::AsSliceError| PyValueError::new_err(e.to_string());
        let (ip, ix, dv) = (
            ip.as_slice_mut().map_err(contiguous)?,
            ix.as_slice_mut().map_err(contiguous)?,
            dv.as_slice_mut().map_err(contiguous)?,
        );
        guard::detach(py, || match which {
            FormationMatrix::BearingLaplacian => bearing_laplacian_into(f, ip, ix, dv),
            FormationMatrix::RigidityMatrix => rigidity_matrix_into(f, true, ip, ix, dv),
        })?;
    }
    Ok((indptr.into_any(), indices.into_any(), data, (rows, cols)))
}

/// A validated formation held by the Rust core (see `bearingrs.Formation` for the public API).
#[pyclass(name = "CoreFormation", module = "bearingrs._core", frozen)]
pub struct PyFormation {
    pub(crate) inner: Formation,
}

#[pymethods]
impl PyFormation {
    #[new]
    #[pyo3(signature = (positions, edges, undirected = false))]
    fn new(
        py: Python<'_>,
        positions: PyReadonlyArray2<'_, f64>,
        edges: PyReadonlyArray2<'_, i64>,
        undirected: bool,
    ) -> PyResult<Self> {
        let d = positions.shape()[1];
        let pos = contiguous(&positions, "positions")?;
        let pos = {
            let mut owned = crate::formation::large_vec(0.0, pos.len());
            owned.copy_from_slice(pos);
            owned
        };
        // (0, 2) is "no edges"; (0, 3) or (3, 0) is not a list of pairs.
        if edges.shape()[1] != 2 {
            return Err(FormationError::new_err(format!(
                "edges must have shape (m, 2); got {:?}",
                edges.shape()
            )));
        }
        // Validation reads the edges in place (the formation keeps its own checked copy).
        let e = contiguous(&edges, "edges")?;
        let inner = guard::detach(py, move || {
            if undirected {
                Formation::new_undirected(pos, d, e)
            } else {
                Formation::new(pos, d, e)
            }
        })?;
        Ok(PyFormation { inner })
    }

    #[getter]
    fn n(&self) -> usize {
        self.inner.n()
    }
    #[getter]
    fn d(&self) -> usize {
        self.inner.d()
    }
    #[getter]
    fn m(&self) -> usize {
        self.inner.m()
    }
    fn positions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        matrix_to_py(
            py,
            self.inner.positions().to_vec(),
            self.inner.n(),
            self.inner.d(),
        )
    }
    fn edges<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<i64>>> {
        let flat: Vec<i64> = self
            .inner
            .edges()
            .iter()
            .flat_map(|&[i, j]| [i as i64, j as i64])
            .collect();
        flat.into_pyarray(py).reshape([self.inner.m(), 2])
    }
    fn edge_vectors<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        matrix_to_py(
            py,
            self.inner.edge_vectors().to_vec(),
            self.inner.m(),
            self.inner.d(),
        )
    }
    fn edge_lengths<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.edge_lengths().to_vec().into_pyarray(py)
    }
    fn bearings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        matrix_to_py(
            py,
            self.inner.bearings().to_vec(),
            self.inner.m(),
            self.inner.d(),
        )
    }
    fn incidence<'py>(&self, py: Python<'py>) -> CsrParts<'py> {
        let a = guard::detach(py, || incidence(&self.inner));
        csr_to_py(py, a)
    }
    fn rigidity_matrix<'py>(&self, py: Python<'py>) -> PyResult<CsrParts<'py>> {
        formation_matrix_to_py(py, &self.inner, FormationMatrix::RigidityMatrix)
    }
    fn bearing_laplacian<'py>(&self, py: Python<'py>) -> PyResult<CsrParts<'py>> {
        formation_matrix_to_py(py, &self.inner, FormationMatrix::BearingLaplacian)
    }
    fn projected_edge_errors<'py>(
        &self,
        py: Python<'py>,
        p: PyReadonlyArray2<'_, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let p = contiguous(&p, "configuration")?;
        let errors = guard::detach(py, || self.inner.projected_edge_errors(p))?;
        Ok(errors.into_pyarray(py))
    }
    fn proposition_1_violations(&self, collinear_tol: f64) -> PyResult<Option<Vec<usize>>> {
        if !(collinear_tol.is_finite() && collinear_tol >= 0.0) {
            return Err(ParameterError::new_err(format!(
                "collinear_tol must be finite and >= 0; got {collinear_tol}"
            )));
        }
        Ok(self.inner.proposition_1_violations(collinear_tol))
    }
    /// The one analysis entry point (`Formation.analyze`); options validated in Rust.
    #[pyo3(signature = (rtol = None, method = "auto", window = None, ordering = "auto", persistence = true, eigenvalue = false))]
    #[allow(clippy::too_many_arguments)] // the Python keywords of Formation.analyze
    fn analyze(
        &self,
        py: Python<'_>,
        rtol: Option<f64>,
        method: &str,
        window: Option<f64>,
        ordering: &str,
        persistence: bool,
        eigenvalue: bool,
    ) -> PyResult<rank::PyAnalysis> {
        let options = AnalyzeOptions {
            method: Method::parse(method)?,
            rtol: rtol.unwrap_or(DEFAULT_RTOL),
            window: window.unwrap_or(AMBIGUITY_FACTOR),
            ordering: sparse::parse_ordering(ordering)?,
            persistence,
            rigidity_eigenvalue: eigenvalue,
        };
        let f = &self.inner;
        let a = guard::run(py, || analysis::analyze(f, options))??;
        rank::analysis_to_py(py, a, (f.n(), f.d(), f.m()))
    }
}

#[pymodule(gil_used = false)]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyFormation>()?;
    stability::register(m)?;
    rank::register(m)?;
    rank::register_results(m)?;
    m.add("BearingrsError", m.py().get_type::<BearingrsError>())?;
    m.add("FormationError", m.py().get_type::<FormationError>())?;
    m.add("ParameterError", m.py().get_type::<ParameterError>())?;
    m.add(
        "ResourceLimitError",
        m.py().get_type::<ResourceLimitError>(),
    )?;
    m.add("NumericalError", m.py().get_type::<NumericalError>())?;
    // ResourceLimitError is also a MemoryError (issue 14): an allocation the core refuses (a
    // budget, or a failed try_reserve) is caught by `except MemoryError` as well as by
    // `except BearingrsError` / `except ValueError`.
    let py = m.py();
    m.py().get_type::<ResourceLimitError>().setattr(
        "__bases__",
        pyo3::types::PyTuple::new(
            py,
            [
                py.get_type::<BearingrsError>().into_any(),
                py.get_type::<pyo3::exceptions::PyMemoryError>().into_any(),
            ],
        )?,
    )?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("DEFAULT_RTOL", DEFAULT_RTOL)?;
    m.add("AMBIGUITY_FACTOR", AMBIGUITY_FACTOR)?;
    m.add("DENSE_ENTRY_LIMIT", crate::analysis::DENSE_ENTRY_LIMIT)?;
    generic::register(m)?;
    generic_persistence::register(m)?;
    digraph_enum::register(m)?;
    sparse::register(m)?;
    simulate::register(m)?;
    leader_follower::register(m)?;
    Ok(())
}
