//! Bindings for `crate::explore`: the `ExploreCase` / `ExploreStats` result types and one entry
//! point that runs the whole search for one n (chunks, merge, exact certificates of the worst
//! cases) in Rust, calling a Python progress callback between chunks.

use super::exact::PyExactCertificate;
use super::generic::u64_arg;
use crate::explore::{assemble, explore_n, Case, ChunkResult, ExploreConfig, ExploreStats};
use crate::rank::DEFAULT_RTOL;
use crate::stability::DEFAULT_EIG_RTOL;
use faer::c64;
use numpy::{IntoPyArray, PyArray1, PyArray2};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};

/// One accepted random formation: positions (n, d), directed edges, its floating-point verdict
/// and eigenvalues, and (integer coordinates, dn <= 48) its exact certificate.
#[pyclass(name = "ExploreCase", module = "bearingrs._core", frozen)]
pub struct PyExploreCase {
    inner: Case,
    seed: u64,
    exact: Option<Py<PyExactCertificate>>,
}

impl PyExploreCase {
    fn new(py: Python<'_>, mut inner: Case, seed: u64) -> PyResult<Self> {
        let exact = inner
            .exact
            .take()
            .map(|c| Py::new(py, PyExactCertificate { inner: c }))
            .transpose()?;
        Ok(PyExploreCase { inner, seed, exact })
    }
}

#[pymethods]
impl PyExploreCase {
    #[getter]
    fn n(&self) -> usize {
        self.inner.n
    }
    #[getter]
    fn d(&self) -> usize {
        self.inner.d
    }
    #[getter]
    fn seed(&self) -> u64 {
        self.seed
    }
    #[getter]
    fn sample(&self) -> u64 {
        self.inner.sample
    }
    /// (n, d) float array (integers when `integer_coordinates`).
    #[getter]
    fn positions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        super::matrix_to_py(py, self.inner.positions.clone(), self.inner.n, self.inner.d)
    }
    #[getter]
    fn edges<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        PyTuple::new(py, self.inner.edges.iter().map(|&[i, j]| (i, j)))
    }
    #[getter]
    fn min_real_part(&self) -> f64 {
        self.inner.min_real_part
    }
    /// The floating-point verdict: "stable", "unstable" or "undecided".
    #[getter]
    fn verdict(&self) -> &'static str {
        self.inner.verdict.as_str()
    }
    #[getter]
    fn eigenvalues<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<c64>> {
        self.inner.eigenvalues.clone().into_pyarray(py)
    }
    #[getter]
    fn integer_coordinates(&self) -> bool {
        self.inner.integer_coordinates
    }
    #[getter]
    fn exact(&self, py: Python<'_>) -> Option<Py<PyExactCertificate>> {
        self.exact.as_ref().map(|c| c.clone_ref(py))
    }

    /// The case as a `bearingrs.Formation`.
    fn formation<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let cls = py.import("bearingrs.formation")?.getattr("Formation")?;
        cls.call1((self.positions(py)?, self.edges(py)?.to_list()))
    }

    /// JSON-friendly dict (loadable by `bearingrs analyze`).
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let c = &self.inner;
        let out = PyDict::new(py);
        out.set_item("n", c.n)?;
        out.set_item("d", c.d)?;
        out.set_item("seed", self.seed)?;
        out.set_item("sample", c.sample)?;
        let rows = |k: usize| &c.positions[k * c.d..(k + 1) * c.d];
        if c.integer_coordinates {
            out.set_item(
                "positions",
                (0..c.n)
                    .map(|k| rows(k).iter().map(|&v| v as i64).collect::<Vec<_>>())
                    .collect::<Vec<_>>(),
            )?;
        } else {
            out.set_item(
                "positions",
                (0..c.n).map(|k| rows(k).to_vec()).collect::<Vec<_>>(),
            )?;
        }
        out.set_item(
            "edges",
            c.edges.iter().map(|&[i, j]| vec![i, j]).collect::<Vec<_>>(),
        )?;
        out.set_item("directed", true)?;
        out.set_item("min_real_part", c.min_real_part)?;
        out.set_item("float_verdict", c.verdict.as_str())?;
        out.set_item(
            "eigenvalues",
            c.eigenvalues
                .iter()
                .map(|z| vec![z.re, z.im])
                .collect::<Vec<_>>(),
        )?;
        match &self.exact {
            Some(e) => out.set_item("exact", e.get().to_dict(py)?)?,
            None => out.set_item("exact", py.None())?,
        }
        Ok(out)
    }

    fn __repr__(&self) -> String {
        format!(
            "ExploreCase(n={}, d={}, seed={}, sample={}, min_real_part={:.6e}, verdict='{}', certified={})",
            self.inner.n,
            self.inner.d,
            self.seed,
            self.inner.sample,
            self.inner.min_real_part,
            self.inner.verdict.as_str(),
            if self.exact.is_some() { "True" } else { "False" }
        )
    }

    fn __eq__(&self, other: &Bound<'_, PyAny>) -> bool {
        other.cast::<PyExploreCase>().is_ok_and(|o| {
            let o = o.get();
            let same_exact = match (&self.exact, &o.exact) {
                (None, None) => true,
                (Some(a), Some(b)) => a.get().inner == b.get().inner,
                _ => false,
            };
            let (a, b) = (&self.inner, &o.inner);
            self.seed == o.seed
                && same_exact
                && (
                    a.n,
                    a.d,
                    a.sample,
                    &a.positions,
                    &a.edges,
                    a.verdict,
                    a.integer_coordinates,
                ) == (
                    b.n,
                    b.d,
                    b.sample,
                    &b.positions,
                    &b.edges,
                    b.verdict,
                    b.integer_coordinates,
                )
                && a.min_real_part.to_bits() == b.min_real_part.to_bits()
                && a.eigenvalues == b.eigenvalues
        })
    }
}

/// Counts for one n: generated = rejected (a filter failed) + ambiguous (a rank decision was too
/// close to call) + accepted; accepted = stable + unstable + undecided (floating-point verdicts);
/// `certified_unstable` counts the kept worst cases the exact certificate calls unstable.
#[pyclass(name = "ExploreStats", module = "bearingrs._core", frozen)]
pub struct PyExploreStats {
    stats: ExploreStats,
    worst: Vec<Py<PyExploreCase>>,
}

#[pymethods]
impl PyExploreStats {
    #[getter]
    fn n(&self) -> usize {
        self.stats.n
    }
    #[getter]
    fn generated(&self) -> u64 {
        self.stats.generated
    }
    #[getter]
    fn rejected(&self) -> u64 {
        self.stats.rejected
    }
    #[getter]
    fn ambiguous(&self) -> u64 {
        self.stats.ambiguous
    }
    #[getter]
    fn accepted(&self) -> u64 {
        self.stats.accepted
    }
    #[getter]
    fn stable(&self) -> u64 {
        self.stats.stable
    }
    #[getter]
    fn unstable(&self) -> u64 {
        self.stats.unstable
    }
    #[getter]
    fn undecided(&self) -> u64 {
        self.stats.undecided
    }
    #[getter]
    fn certified_unstable(&self) -> u64 {
        self.stats.certified_unstable
    }
    /// The kept worst cases, by (min real part, sample index).
    #[getter]
    fn worst<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        PyList::new(py, self.worst.iter().map(|c| c.clone_ref(py)))
    }

    /// The counts as a dict (no cases).
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = &self.stats;
        let out = PyDict::new(py);
        for (k, v) in [
            ("generated", s.generated),
            ("rejected", s.rejected),
            ("ambiguous", s.ambiguous),
            ("accepted", s.accepted),
            ("stable", s.stable),
            ("unstable", s.unstable),
            ("undecided", s.undecided),
            ("certified_unstable", s.certified_unstable),
        ] {
            out.set_item(k, v)?;
        }
        Ok(out)
    }

    fn __repr__(&self) -> String {
        let s = &self.stats;
        format!(
            "ExploreStats(n={}, generated={}, accepted={}, stable={}, unstable={}, undecided={}, certified_unstable={}, kept={})",
            s.n,
            s.generated,
            s.accepted,
            s.stable,
            s.unstable,
            s.undecided,
            s.certified_unstable,
            self.worst.len()
        )
    }

    fn __eq__(&self, py: Python<'_>, other: &Bound<'_, PyAny>) -> bool {
        other.cast::<PyExploreStats>().is_ok_and(|o| {
            let (a, b) = (&self.stats, &o.get().stats);
            (
                a.n,
                a.seed,
                a.generated,
                a.rejected,
                a.ambiguous,
                a.accepted,
                a.stable,
                a.unstable,
                a.undecided,
                a.certified_unstable,
            ) == (
                b.n,
                b.seed,
                b.generated,
                b.rejected,
                b.ambiguous,
                b.accepted,
                b.stable,
                b.unstable,
                b.undecided,
                b.certified_unstable,
            ) && self.worst.len() == o.get().worst.len()
                && self
                    .worst
                    .iter()
                    .zip(&o.get().worst)
                    .all(|(x, y)| x.bind(py).get().__eq__(y.bind(py).as_any()))
        })
    }
}

fn usize_arg(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<usize> {
    usize::try_from(u64_arg(obj, what)?).map_err(|_| {
        super::ParameterError::new_err(format!("{what} does not fit this machine's word size"))
    })
}

/// The search configuration from the binding arguments (shared by `explore_formations` and
/// `explore_assemble`).
#[allow(clippy::too_many_arguments)]
fn config_from_args(
    n: &Bound<'_, PyAny>,
    d: &Bound<'_, PyAny>,
    seed: &Bound<'_, PyAny>,
    min_out: Option<&Bound<'_, PyAny>>,
    max_out: Option<&Bound<'_, PyAny>>,
    require_rigid: bool,
    require_persistent: bool,
    require_proposition_1: bool,
    coord_bound: Option<&Bound<'_, PyAny>>,
    keep: Option<&Bound<'_, PyAny>>,
    eig_rtol: Option<f64>,
    rank_rtol: Option<f64>,
) -> PyResult<ExploreConfig> {
    let coord_bound = coord_bound
        .map(|b| {
            let v = u64_arg(b, "coord_bound")?;
            i64::try_from(v).map_err(|_| {
                super::ParameterError::new_err(format!(
                    "coord_bound must be in 1..=1000000; got {v}"
                ))
            })
        })
        .transpose()?;
    Ok(ExploreConfig {
        n: usize_arg(n, "n")?,
        d: usize_arg(d, "d")?,
        seed: u64_arg(seed, "seed")?,
        min_out: min_out.map_or(Ok(1), |v| usize_arg(v, "min_out"))?,
        max_out: max_out.map_or(Ok(2), |v| usize_arg(v, "max_out"))?,
        require_rigid,
        require_persistent,
        require_proposition_1,
        coord_bound,
        keep: keep.map_or(Ok(5), |v| usize_arg(v, "keep"))?,
        eig_rtol: eig_rtol.unwrap_or(DEFAULT_EIG_RTOL),
        rank_rtol: rank_rtol.unwrap_or(DEFAULT_RTOL),
        parallel: true,
    })
}

/// Runs `samples` random formations of one n (in chunks of `chunk`; the results do not depend on
/// it), calling `progress(count)` after each chunk, and certifies the kept worst cases exactly
/// when `certify` and the coordinates are integers (dn <= 48). Every count and the seed are
/// checked here (`ParameterError`).
#[pyfunction]
#[pyo3(signature = (n, d, seed, samples, *, min_out = None, max_out = None, require_rigid = true,
                    require_persistent = true, require_proposition_1 = false, coord_bound = None, keep = None,
                    certify = true, chunk = None, start = None, eig_rtol = None, rank_rtol = None, progress = None,
                    parallel = true))]
#[allow(clippy::too_many_arguments)]
fn explore_formations(
    py: Python<'_>,
    n: &Bound<'_, PyAny>,
    d: &Bound<'_, PyAny>,
    seed: &Bound<'_, PyAny>,
    samples: &Bound<'_, PyAny>,
    min_out: Option<&Bound<'_, PyAny>>,
    max_out: Option<&Bound<'_, PyAny>>,
    require_rigid: bool,
    require_persistent: bool,
    require_proposition_1: bool,
    coord_bound: Option<&Bound<'_, PyAny>>,
    keep: Option<&Bound<'_, PyAny>>,
    certify: bool,
    chunk: Option<&Bound<'_, PyAny>>,
    start: Option<&Bound<'_, PyAny>>,
    eig_rtol: Option<f64>,
    rank_rtol: Option<f64>,
    progress: Option<Py<PyAny>>,
    parallel: bool,
) -> PyResult<PyExploreStats> {
    let mut cfg = config_from_args(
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
        eig_rtol,
        rank_rtol,
    )?;
    cfg.parallel = parallel;
    let samples = u64_arg(samples, "samples")?;
    let chunk = chunk.map_or(Ok(2000), |v| u64_arg(v, "chunk"))?;
    let first = start.map_or(Ok(0), |v| u64_arg(v, "start"))?;
    let mut stats = super::guard::run(py, || {
        explore_n(
            &cfg,
            first,
            samples,
            chunk,
            certify,
            |count| -> PyResult<()> {
                // Runs on a pool worker under `guard::run`'s token (set on Ctrl-C).
                crate::interrupt::check()?;
                Python::attach(|py| {
                    if let Some(cb) = &progress {
                        cb.call1(py, (count,))?;
                    }
                    Ok(())
                })
            },
        )
    })??;
    let worst = std::mem::take(&mut stats.worst)
        .into_iter()
        .map(|c| Py::new(py, PyExploreCase::new(py, c, stats.seed)?))
        .collect::<PyResult<Vec<_>>>()?;
    Ok(PyExploreStats { stats, worst })
}

/// Reassembles a search run in parts (Dask tasks over disjoint sample ranges): `counts` =
/// (generated, rejected, ambiguous, accepted, stable, unstable, undecided) summed over the parts,
/// `worst_samples` = indices of the kept worst accepted samples; those are re-run, sorted, cut to
/// `keep` and certified (when `certify`), so the result equals `explore_formations` over the
/// whole range.
#[pyfunction]
#[pyo3(signature = (n, d, seed, counts, worst_samples, *, min_out = None, max_out = None, require_rigid = true,
                    require_persistent = true, require_proposition_1 = false, coord_bound = None, keep = None,
                    certify = true, eig_rtol = None, rank_rtol = None))]
#[allow(clippy::too_many_arguments)]
fn explore_assemble(
    py: Python<'_>,
    n: &Bound<'_, PyAny>,
    d: &Bound<'_, PyAny>,
    seed: &Bound<'_, PyAny>,
    counts: (u64, u64, u64, u64, u64, u64, u64),
    worst_samples: Vec<u64>,
    min_out: Option<&Bound<'_, PyAny>>,
    max_out: Option<&Bound<'_, PyAny>>,
    require_rigid: bool,
    require_persistent: bool,
    require_proposition_1: bool,
    coord_bound: Option<&Bound<'_, PyAny>>,
    keep: Option<&Bound<'_, PyAny>>,
    certify: bool,
    eig_rtol: Option<f64>,
    rank_rtol: Option<f64>,
) -> PyResult<PyExploreStats> {
    let cfg = config_from_args(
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
        eig_rtol,
        rank_rtol,
    )?;
    let (generated, rejected, ambiguous, accepted, stable, unstable, undecided) = counts;
    let total = ChunkResult {
        generated,
        rejected,
        ambiguous,
        accepted,
        stable,
        unstable,
        undecided,
        worst: Vec::new(),
    };
    let mut stats = super::guard::run(py, || assemble(&cfg, total, &worst_samples, certify))??;
    let worst = std::mem::take(&mut stats.worst)
        .into_iter()
        .map(|c| Py::new(py, PyExploreCase::new(py, c, stats.seed)?))
        .collect::<PyResult<Vec<_>>>()?;
    Ok(PyExploreStats { stats, worst })
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyExploreCase>()?;
    m.add_class::<PyExploreStats>()?;
    m.add_function(wrap_pyfunction!(explore_formations, m)?)?;
    m.add_function(wrap_pyfunction!(explore_assemble, m)?)?;
    Ok(())
}
