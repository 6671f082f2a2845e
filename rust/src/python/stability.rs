//! Bindings for `crate::stability`: the `StabilityReport` result type and its entry point. The
//! exact certificate (bindings in `exact.rs`) is attached in Rust, so the combined verdict is
//! decided in one place (`StabilityReport::attach_certificate`).

use super::exact::{rational_formation_of, PyExactCertificate};
use super::PyFormation;
use crate::exact::certify_with;
use crate::rank::DEFAULT_RTOL;
use crate::stability::{stability_with_rank, StabilityReport, DEFAULT_EIG_RTOL, EIGEN_MAX_DIM};
use faer::c64;
use numpy::{IntoPyArray, PyArray1};
use pyo3::prelude::*;
use pyo3::types::{PyComplex, PyDict, PyList, PyTuple};

fn complex_array<'py>(py: Python<'py>, v: &[c64]) -> Bound<'py, PyArray1<c64>> {
    v.to_vec().into_pyarray(py)
}

fn pairs<'py>(py: Python<'py>, v: &[c64]) -> PyResult<Bound<'py, PyList>> {
    PyList::new(py, v.iter().map(|z| vec![z.re, z.im]))
}

/// Stability of pdot = -L_B p (see `bearingrs.stability` for the definitions and the policy).
#[pyclass(name = "StabilityReport", module = "bearingrs._core", frozen)]
pub struct PyStabilityReport {
    inner: StabilityReport,
    certificate: Option<Py<PyExactCertificate>>,
}

#[pymethods]
impl PyStabilityReport {
    /// All dn eigenvalues of L_B (floating point), sorted by real part, then imaginary part.
    #[getter]
    fn eigenvalues<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<c64>> {
        complex_array(py, &self.inner.eigenvalues)
    }
    #[getter]
    fn min_real_part(&self) -> f64 {
        self.inner.min_real_part
    }
    /// Smallest real part outside the zero cluster (None if every eigenvalue is in it).
    #[getter]
    fn min_nonzero_real_part(&self) -> Option<f64> {
        self.inner.min_nonzero_real_part
    }
    /// True / False / None (undecided).
    #[getter]
    fn stable(&self) -> Option<bool> {
        self.inner.stable()
    }
    /// "stable", "unstable", "undecided" or, certified only, "imaginary_axis".
    #[getter]
    fn verdict(&self) -> &'static str {
        self.inner.final_verdict()
    }
    /// The verdict comes from exact arithmetic.
    #[getter]
    fn certified(&self) -> bool {
        self.inner.certified()
    }
    /// rtol * scale, the cut of the floating-point verdict; None when certified.
    #[getter]
    fn tolerance(&self) -> Option<f64> {
        (!self.inner.certified()).then_some(self.inner.tolerance)
    }
    #[getter]
    fn rtol(&self) -> f64 {
        self.inner.rtol
    }
    /// ||L_B||_inf.
    #[getter]
    fn scale(&self) -> f64 {
        self.inner.scale
    }
    #[getter]
    fn zero_algebraic_multiplicity(&self) -> usize {
        self.inner.final_zero_algebraic_multiplicity()
    }
    #[getter]
    fn zero_geometric_multiplicity(&self) -> usize {
        self.inner.final_zero_geometric_multiplicity()
    }
    #[getter]
    fn zero_semisimple(&self) -> Option<bool> {
        self.inner.final_zero_semisimple()
    }
    #[getter]
    fn near_imaginary_axis<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<c64>> {
        complex_array(py, &self.inner.near_imaginary_axis)
    }
    #[getter]
    fn acyclic(&self) -> bool {
        self.inner.acyclic
    }
    /// Every edge has its reverse (an undirected formation): L_B symmetric PSD.
    #[getter]
    fn symmetric(&self) -> bool {
        self.inner.symmetric
    }
    /// "symmetric-eigen", "block-triangular" or "dense-eigen".
    #[getter]
    fn method(&self) -> &'static str {
        self.inner.method
    }
    #[getter]
    fn reason(&self) -> String {
        self.inner.final_reason().to_string()
    }
    /// The eigenvalue with the most negative real part when the float verdict is "unstable".
    #[getter]
    fn unstable_eigenvalue<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyComplex>> {
        self.inner
            .unstable_mode
            .as_ref()
            .map(|(z, _)| PyComplex::from_doubles(py, z.re, z.im))
    }
    /// Its unit eigenvector (largest entry real and positive).
    #[getter]
    fn unstable_eigenvector<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray1<c64>>> {
        self.inner
            .unstable_mode
            .as_ref()
            .map(|(_, v)| complex_array(py, v))
    }
    #[getter]
    fn float_verdict(&self) -> &'static str {
        self.inner.verdict.as_str()
    }
    #[getter]
    fn float_tolerance(&self) -> f64 {
        self.inner.tolerance
    }
    /// The `ExactCertificate` when `exact=True`.
    #[getter]
    fn certificate(&self, py: Python<'_>) -> Option<Py<PyExactCertificate>> {
        self.certificate.as_ref().map(|c| c.clone_ref(py))
    }
    #[getter]
    fn notes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        PyTuple::new(py, &self.inner.notes)
    }

    /// Human-readable report (what `bearingrs analyze` prints).
    fn summary(&self) -> String {
        let r = &self.inner;
        let label = match r.stable() {
            Some(true) => "stable",
            Some(false) => "NOT stable",
            None => "undecided",
        };
        let how = if r.certified() {
            "certified exactly".to_string()
        } else {
            format!("floating point, tolerance {:.3e}", r.tolerance)
        };
        let outside = r.min_nonzero_real_part.map_or(String::new(), |v| {
            format!("; outside the zero cluster: {v:.6e}")
        });
        let semisimple = match r.final_zero_semisimple() {
            Some(true) => "True",
            Some(false) => "False",
            None => "None",
        };
        let mut lines = vec![
            format!("stability of pdot = -L_B p: {label} ({}; {how})", r.final_verdict()),
            format!("  min real part of the eigenvalues of L_B: {:.6e}{outside}", r.min_real_part),
            format!(
                "  zero eigenvalue: algebraic multiplicity {}, geometric {}, semisimple: {semisimple}",
                r.final_zero_algebraic_multiplicity(),
                r.final_zero_geometric_multiplicity()
            ),
            format!(
                "  method: {}{}; {}",
                r.method,
                if r.acyclic { " (acyclic digraph)" } else { "" },
                r.final_reason()
            ),
        ];
        if let Some((z, _)) = &r.unstable_mode {
            lines.push(format!(
                "  offending eigenvalue {:.6e}{:+.6e}i (eigenvector in the report)",
                z.re, z.im
            ));
        }
        if let Some(c) = &self.certificate {
            lines.extend(c.get().summary().lines().map(|l| format!("  {l}")));
        }
        lines.extend(r.notes.iter().map(|n| format!("  note: {n}")));
        lines.join("\n")
    }

    /// JSON-friendly dict (complex numbers as [re, im] pairs).
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let r = &self.inner;
        let out = PyDict::new(py);
        out.set_item("stable", r.stable())?;
        out.set_item("verdict", r.final_verdict())?;
        out.set_item("certified", r.certified())?;
        out.set_item("tolerance", self.tolerance())?;
        out.set_item("rtol", r.rtol)?;
        out.set_item("scale", r.scale)?;
        out.set_item("min_real_part", r.min_real_part)?;
        out.set_item("min_nonzero_real_part", r.min_nonzero_real_part)?;
        out.set_item(
            "zero_algebraic_multiplicity",
            r.final_zero_algebraic_multiplicity(),
        )?;
        out.set_item(
            "zero_geometric_multiplicity",
            r.final_zero_geometric_multiplicity(),
        )?;
        out.set_item("zero_semisimple", r.final_zero_semisimple())?;
        out.set_item("acyclic", r.acyclic)?;
        out.set_item("symmetric", r.symmetric)?;
        out.set_item("method", r.method)?;
        out.set_item("reason", r.final_reason())?;
        out.set_item("eigenvalues", pairs(py, &r.eigenvalues)?)?;
        match &r.unstable_mode {
            Some((z, v)) => {
                out.set_item("unstable_eigenvalue", vec![z.re, z.im])?;
                out.set_item("unstable_eigenvector", pairs(py, v)?)?;
            }
            None => {
                out.set_item("unstable_eigenvalue", py.None())?;
                out.set_item("unstable_eigenvector", py.None())?;
            }
        }
        out.set_item("float_verdict", r.verdict.as_str())?;
        out.set_item("float_tolerance", r.tolerance)?;
        match &self.certificate {
            Some(c) => out.set_item("certificate", c.get().to_dict(py)?)?,
            None => out.set_item("certificate", py.None())?,
        }
        out.set_item("notes", r.notes.clone())?;
        Ok(out)
    }

    fn __repr__(&self) -> String {
        let r = &self.inner;
        format!(
            "StabilityReport(verdict='{}', certified={}, method='{}', dim={}, min_real_part={:.6e})",
            r.final_verdict(),
            if r.certified() { "True" } else { "False" },
            r.method,
            r.eigenvalues.len(),
            r.min_real_part
        )
    }

    fn __eq__(&self, other: &Bound<'_, PyAny>) -> bool {
        other
            .cast::<PyStabilityReport>()
            .is_ok_and(|o| o.get().inner == self.inner)
    }
}

/// Stability report of a CoreFormation: floating point, and with `exact` certified over Q at
/// `positions` (flat exact coordinates rounding to the formation's floats) or at the exact
/// binary values of its floats.
#[pyfunction]
#[pyo3(signature = (formation, rtol = None, rank_rtol = None, exact = false, positions = None))]
fn stability_report(
    py: Python<'_>,
    formation: &PyFormation,
    rtol: Option<f64>,
    rank_rtol: Option<f64>,
    exact: bool,
    positions: Option<&Bound<'_, PyAny>>,
) -> PyResult<PyStabilityReport> {
    let (rtol, rank_rtol) = (
        rtol.unwrap_or(DEFAULT_EIG_RTOL),
        rank_rtol.unwrap_or(DEFAULT_RTOL),
    );
    let rational = if exact {
        Some(rational_formation_of(formation, positions)?)
    } else {
        None
    };
    let inner = super::guard::run(py, || -> crate::Result<StabilityReport> {
        let mut report = stability_with_rank(&formation.inner, rtol, rank_rtol, None)?;
        if let Some(rational) = &rational {
            report.attach_certificate(certify_with(rational, true)?)?;
        }
        Ok(report)
    })??;
    let certificate = inner
        .certificate
        .clone()
        .map(|c| Py::new(py, PyExactCertificate { inner: c }))
        .transpose()?;
    Ok(PyStabilityReport { inner, certificate })
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyStabilityReport>()?;
    m.add_function(wrap_pyfunction!(stability_report, m)?)?;
    m.add("EIGEN_MAX_DIM", EIGEN_MAX_DIM)?;
    m.add("DEFAULT_EIG_RTOL", DEFAULT_EIG_RTOL)?;
    super::exact::register(m)?;
    super::explore::register(m)?;
    Ok(())
}
