//! Bindings for `crate::exact`: the `ExactCertificate` result type and the two entry points.
//! Rationals cross natively: Python `int` <-> `BigInt` (pyo3's num-bigint conversion, binary,
//! no digit limit) and `fractions.Fraction` <-> (numerator, denominator); never decimal strings.

use super::{contiguous, FormationError, PyFormation};
use crate::exact::{
    certify_with, ExactCertificate, RationalFormation, EXACT_MAX_COORD_BITS, EXACT_MAX_DIM,
};
use num_bigint::BigInt;
use num_rational::BigRational;
use numpy::{PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyInt, PyTuple, PyType};

static FRACTION: PyOnceLock<Py<PyType>> = PyOnceLock::new();

/// `fractions.Fraction(numerator, denominator)` of an exact rational.
pub(crate) fn fraction<'py>(py: Python<'py>, x: &BigRational) -> PyResult<Bound<'py, PyAny>> {
    FRACTION
        .import(py, "fractions", "Fraction")?
        .call1((x.numer(), x.denom()))
}

fn fractions<'py>(py: Python<'py>, xs: &[BigRational]) -> PyResult<Bound<'py, PyTuple>> {
    let items = xs
        .iter()
        .map(|x| fraction(py, x))
        .collect::<PyResult<Vec<_>>>()?;
    PyTuple::new(py, items)
}

/// A Python int or rational (`numerator` / `denominator` attributes, e.g. `Fraction`).
fn rational_arg(obj: &Bound<'_, PyAny>, k: usize) -> PyResult<(BigInt, BigInt)> {
    if obj.is_instance_of::<PyInt>() {
        return Ok((obj.extract()?, BigInt::from(1)));
    }
    let part = |name: &str| -> PyResult<BigInt> {
        obj.getattr(name)
            .and_then(|v| v.extract::<BigInt>())
            .map_err(|_| {
                FormationError::new_err(format!(
                    "coordinate {k}: {} is not an int or a Fraction",
                    obj.repr().map_or_else(|_| "?".into(), |r| r.to_string())
                ))
            })
    };
    Ok((part("numerator")?, part("denominator")?))
}

fn rationals_arg(values: &Bound<'_, PyAny>) -> PyResult<Vec<(BigInt, BigInt)>> {
    values
        .try_iter()?
        .enumerate()
        .map(|(k, v)| rational_arg(&v?, k))
        .collect()
}

pub(crate) fn flat_edges(edges: &PyReadonlyArray2<'_, i64>) -> PyResult<Vec<i64>> {
    let shape = edges.shape();
    if shape[0] == 0 {
        return Ok(Vec::new());
    }
    if shape[1] != 2 {
        return Err(FormationError::new_err(format!(
            "edges must have shape (m, 2); got {shape:?}"
        )));
    }
    Ok(contiguous(edges, "edges")?.to_vec())
}

/// The rational formation a certificate is about: `positions` (exact coordinates the caller
/// vouches for, flat row-major; they must round to the formation's floats) or the exact binary
/// values of the formation's floats.
pub(crate) fn rational_formation_of(
    formation: &PyFormation,
    positions: Option<&Bound<'_, PyAny>>,
) -> PyResult<RationalFormation> {
    let f = &formation.inner;
    Ok(match positions {
        None => RationalFormation::from_formation(f)?,
        Some(p) => {
            let pairs = rationals_arg(p)?;
            if let Some(k) = pairs.iter().position(|(_, den)| den == &BigInt::from(0)) {
                return Err(FormationError::new_err(format!(
                    "coordinate {k}: zero denominator"
                )));
            }
            let exact = pairs
                .into_iter()
                .map(|(a, b)| BigRational::new(a, b))
                .collect();
            RationalFormation::for_formation(exact, f)?
        }
    })
}

fn py_bool(b: bool) -> &'static str {
    if b {
        "True"
    } else {
        "False"
    }
}

/// Exact (over Q) certificate of a rational formation: ranks of R_B and L_B (Theorem 2,
/// Definition 3) and, unless made with `stability=False`, the characteristic polynomial of L_B
/// and where its roots lie (see `bearingrs.exact`).
#[pyclass(name = "ExactCertificate", module = "bearingrs._core", frozen)]
pub struct PyExactCertificate {
    pub(crate) inner: ExactCertificate,
}

impl PyExactCertificate {
    fn part<T>(&self, get: impl FnOnce(&crate::exact::ExactStability) -> T) -> Option<T> {
        self.inner.stability.as_ref().map(get)
    }
}

#[pymethods]
impl PyExactCertificate {
    #[getter]
    fn dim(&self) -> usize {
        self.inner.dim
    }
    #[getter]
    fn rigidity_rank(&self) -> usize {
        self.inner.rigidity_rank
    }
    #[getter]
    fn laplacian_rank(&self) -> usize {
        self.inner.laplacian_rank
    }
    #[getter]
    fn rigid_rank(&self) -> usize {
        self.inner.rigid_rank
    }
    #[getter]
    fn infinitesimally_rigid(&self) -> bool {
        self.inner.infinitesimally_rigid
    }
    #[getter]
    fn persistent(&self) -> bool {
        self.inner.persistent
    }
    /// D = lcm of the squared primitive edge directions: D L_B is an integer matrix.
    #[getter]
    fn scale(&self) -> BigInt {
        self.inner.scale.clone()
    }
    /// Whether the stability part (characteristic polynomial, roots, verdict) was certified.
    #[getter]
    fn includes_stability(&self) -> bool {
        self.inner.stability.is_some()
    }
    #[getter]
    fn laplacian_squared_rank(&self) -> Option<usize> {
        self.part(|s| s.laplacian_squared_rank)
    }
    /// det(x I - L_B), lowest degree first, as Fractions.
    #[getter]
    fn charpoly<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyTuple>>> {
        self.inner
            .stability
            .as_ref()
            .map(|s| fractions(py, &s.charpoly))
            .transpose()
    }
    #[getter]
    fn zero_algebraic_multiplicity(&self) -> Option<usize> {
        self.part(|s| s.zero_algebraic_multiplicity)
    }
    /// dim Null(L_B) = dn - rank L_B.
    #[getter]
    fn zero_geometric_multiplicity(&self) -> usize {
        self.inner.dim - self.inner.laplacian_rank
    }
    #[getter]
    fn zero_semisimple(&self) -> Option<bool> {
        self.part(|s| s.zero_semisimple)
    }
    /// First column of the Routh array of q(-s), q = charpoly / x^k, as Fractions.
    #[getter]
    fn routh_first_column<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyTuple>>> {
        self.inner
            .stability
            .as_ref()
            .and_then(|s| s.routh.as_ref())
            .map(|r| fractions(py, &r.first_column))
            .transpose()
    }
    #[getter]
    fn routh_degenerate_at(&self) -> Option<usize> {
        self.part(|s| s.routh.as_ref().and_then(|r| r.degenerate_at))
            .flatten()
    }
    #[getter]
    fn routh_sign_changes(&self) -> Option<usize> {
        self.part(|s| s.routh.as_ref().and_then(|r| r.sign_changes))
            .flatten()
    }
    #[getter]
    fn roots_left(&self) -> Option<usize> {
        self.part(|s| s.roots.left)
    }
    #[getter]
    fn roots_zero(&self) -> Option<usize> {
        self.part(|s| s.roots.zero)
    }
    #[getter]
    fn roots_imaginary(&self) -> Option<usize> {
        self.part(|s| s.roots.imaginary)
    }
    #[getter]
    fn roots_right(&self) -> Option<usize> {
        self.part(|s| s.roots.right)
    }
    #[getter]
    fn real_negative_eigenvalues(&self) -> Option<usize> {
        self.part(|s| s.real_negative_eigenvalues)
    }
    /// L_B is exactly symmetric (undirected): roots located by the spectral theorem, no Routh
    /// array; None without the stability part.
    #[getter]
    fn symmetric(&self) -> Option<bool> {
        self.part(|s| s.symmetric)
    }
    /// "stable", "unstable" or "imaginary_axis"; None without the stability part.
    #[getter]
    fn verdict(&self) -> Option<&'static str> {
        self.part(|s| s.verdict.as_str())
    }
    #[getter]
    fn reason(&self) -> String {
        match &self.inner.stability {
            Some(s) => s.reason.clone(),
            None => {
                "exact ranks only (stability=False): the characteristic polynomial was not computed"
                    .into()
            }
        }
    }
    /// True / False from the certified verdict; None without the stability part.
    #[getter]
    fn stable(&self) -> Option<bool> {
        self.part(|s| s.verdict == crate::exact::ExactVerdict::Stable)
    }

    /// Human-readable report (what `bearingrs analyze --exact` prints).
    pub(crate) fn summary(&self) -> String {
        let c = &self.inner;
        let l2 = c.stability.as_ref().map_or(String::new(), |s| {
            format!(", rank L_B^2 = {}", s.laplacian_squared_rank)
        });
        let mut lines = vec![
            format!(
                "exact (over Q): rank R_B = {} (rigid iff {}), rank L_B = {}{l2}",
                c.rigidity_rank, c.rigid_rank, c.laplacian_rank
            ),
            format!(
                "  infinitesimally rigid: {}, persistent: {}",
                py_bool(c.infinitesimally_rigid),
                py_bool(c.persistent)
            ),
        ];
        match &c.stability {
            Some(s) => {
                let routh = match &s.routh {
                    None => "L_B symmetric PSD: real spectrum >= 0 by the spectral theorem (no Routh array needed)".to_string(),
                    Some(r) => match r.degenerate_at {
                        None => format!("Routh array of q(-s): {} sign change(s)", r.sign_changes.unwrap_or(0)),
                        Some(row) => format!("Routh array of q(-s): zero in the first column at row {row} (not strictly Hurwitz)"),
                    },
                };
                lines.push(format!(
                    "  eigenvalues of L_B: {} with Re < 0, {} zero (geometric multiplicity {}), {} nonzero with Re = 0, \
                     {} with Re > 0; {routh}",
                    s.roots.left, s.roots.zero, s.zero_geometric_multiplicity, s.roots.imaginary, s.roots.right
                ));
                lines.push(format!(
                    "  certified verdict: {} ({})",
                    s.verdict.as_str(),
                    s.reason
                ));
            }
            None => lines.push("  stability not certified (stability=False)".into()),
        }
        lines.join("\n")
    }

    /// JSON-friendly dict. Rationals are "p/q" strings here (made in Rust: no digit limit; the
    /// attributes themselves are Fractions).
    pub(crate) fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let c = &self.inner;
        let out = PyDict::new(py);
        out.set_item("dim", c.dim)?;
        out.set_item("rigidity_rank", c.rigidity_rank)?;
        out.set_item("laplacian_rank", c.laplacian_rank)?;
        out.set_item("rigid_rank", c.rigid_rank)?;
        out.set_item("infinitesimally_rigid", c.infinitesimally_rigid)?;
        out.set_item("persistent", c.persistent)?;
        out.set_item("scale", c.scale.to_string())?;
        out.set_item("includes_stability", c.stability.is_some())?;
        out.set_item(
            "zero_geometric_multiplicity",
            self.zero_geometric_multiplicity(),
        )?;
        let strings = |xs: &[BigRational]| xs.iter().map(|x| x.to_string()).collect::<Vec<_>>();
        let s = c.stability.as_ref();
        out.set_item(
            "laplacian_squared_rank",
            s.map(|s| s.laplacian_squared_rank),
        )?;
        out.set_item("charpoly", s.map(|s| strings(&s.charpoly)))?;
        out.set_item(
            "zero_algebraic_multiplicity",
            s.map(|s| s.zero_algebraic_multiplicity),
        )?;
        out.set_item("zero_semisimple", s.map(|s| s.zero_semisimple))?;
        let routh = s.and_then(|s| s.routh.as_ref());
        out.set_item(
            "routh_first_column",
            routh.map(|r| strings(&r.first_column)),
        )?;
        out.set_item("routh_degenerate_at", routh.and_then(|r| r.degenerate_at))?;
        out.set_item("routh_sign_changes", routh.and_then(|r| r.sign_changes))?;
        out.set_item("symmetric", s.map(|s| s.symmetric))?;
        out.set_item("roots_left", s.map(|s| s.roots.left))?;
        out.set_item("roots_zero", s.map(|s| s.roots.zero))?;
        out.set_item("roots_imaginary", s.map(|s| s.roots.imaginary))?;
        out.set_item("roots_right", s.map(|s| s.roots.right))?;
        out.set_item(
            "real_negative_eigenvalues",
            s.map(|s| s.real_negative_eigenvalues),
        )?;
        out.set_item("verdict", self.verdict())?;
        out.set_item("reason", self.reason())?;
        Ok(out)
    }

    fn __repr__(&self) -> String {
        let c = &self.inner;
        let verdict = c
            .stability
            .as_ref()
            .map_or("None".to_string(), |s| format!("'{}'", s.verdict.as_str()));
        format!(
            "ExactCertificate(dim={}, rigidity_rank={}, laplacian_rank={}, infinitesimally_rigid={}, persistent={}, verdict={verdict})",
            c.dim,
            c.rigidity_rank,
            c.laplacian_rank,
            py_bool(c.infinitesimally_rigid),
            py_bool(c.persistent)
        )
    }

    fn __eq__(&self, other: &Bound<'_, PyAny>) -> bool {
        other
            .cast::<PyExactCertificate>()
            .is_ok_and(|o| o.get().inner == self.inner)
    }
}

/// Exact certificate of the rational formation with flat row-major `positions` (ints or
/// Fractions, n x d) and directed `edges` (m, 2).
#[pyfunction]
#[pyo3(signature = (positions, d, edges, stability = true))]
fn exact_certificate(
    py: Python<'_>,
    positions: &Bound<'_, PyAny>,
    d: usize,
    edges: PyReadonlyArray2<'_, i64>,
    stability: bool,
) -> PyResult<PyExactCertificate> {
    let pairs = rationals_arg(positions)?;
    let edges = flat_edges(&edges)?;
    let inner = super::guard::run(py, || {
        RationalFormation::from_pairs(pairs, d, &edges).and_then(|f| certify_with(&f, stability))
    })??;
    Ok(PyExactCertificate { inner })
}

/// Exact certificate of a CoreFormation at `positions` (flat exact coordinates that round to its
/// floats) or at the exact binary values of its floats.
#[pyfunction]
#[pyo3(signature = (formation, positions = None, stability = true))]
fn certify_formation(
    py: Python<'_>,
    formation: &PyFormation,
    positions: Option<&Bound<'_, PyAny>>,
    stability: bool,
) -> PyResult<PyExactCertificate> {
    let rational = rational_formation_of(formation, positions)?;
    let inner = super::guard::run(py, || certify_with(&rational, stability))??;
    Ok(PyExactCertificate { inner })
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyExactCertificate>()?;
    m.add_function(wrap_pyfunction!(exact_certificate, m)?)?;
    m.add_function(wrap_pyfunction!(certify_formation, m)?)?;
    m.add("EXACT_MAX_DIM", EXACT_MAX_DIM)?;
    m.add("EXACT_MAX_COORD_BITS", EXACT_MAX_COORD_BITS)?;
    Ok(())
}
