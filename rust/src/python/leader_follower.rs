//! Bindings for `crate::leader_follower`: the core leader-follower object (factorization cached
//! in Rust), its stability report, and bearing-only localization. Conversion only.

use super::exact::{fraction, rational_formation_of};
use super::rank::decision_to_py;
use super::{contiguous, csr_to_py, matrix_to_py, FormationError, PyFormation};
use crate::analysis::Method;
use crate::leader_follower::{
    exact_follower_stability, localize as core_localize, DecisionOptions, FollowerStability,
    FollowerVerdict, LeaderFollower, Localization, DENSE_DECISION_MAX_DIM, UNIT_NORM_TOL,
};
use crate::rank::DEFAULT_RTOL;
use crate::sparse_analysis::SPARSE_DEFAULT_WINDOW;
use crate::stability::DEFAULT_EIG_RTOL;
use faer::c64;
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};

fn options(rtol: Option<f64>, method: &str, window: Option<f64>) -> PyResult<DecisionOptions> {
    Ok(DecisionOptions {
        method: Method::parse(method)?,
        rtol: rtol.unwrap_or(DEFAULT_RTOL),
        window: window.unwrap_or(SPARSE_DEFAULT_WINDOW),
    })
}

fn slice1<'a, T: numpy::Element>(a: &'a PyReadonlyArray1<'_, T>, what: &str) -> PyResult<&'a [T]> {
    a.as_slice()
        .map_err(|_| FormationError::new_err(format!("{what} must be a C-contiguous array")))
}

fn usize_array<'py>(py: Python<'py>, v: &[usize]) -> Bound<'py, PyArray1<i64>> {
    v.iter()
        .map(|&i| i as i64)
        .collect::<Vec<_>>()
        .into_pyarray(py)
}

/// Leader-follower split of a formation (see `bearingrs.LeaderFollower` for the public API).
#[pyclass(name = "CoreLeaderFollower", module = "bearingrs._core", frozen)]
pub struct PyLeaderFollower {
    inner: LeaderFollower,
    formation: Py<PyFormation>,
    /// Exact coordinates (flat) the formation was built from, for `stability(exact=True)`.
    rational: Option<Py<PyAny>>,
}

#[pymethods]
impl PyLeaderFollower {
    #[new]
    #[pyo3(signature = (formation, leaders, rtol = None, method = "auto", window = None, rational = None))]
    fn new(
        py: Python<'_>,
        formation: Py<PyFormation>,
        leaders: PyReadonlyArray1<'_, i64>,
        rtol: Option<f64>,
        method: &str,
        window: Option<f64>,
        rational: Option<Py<PyAny>>,
    ) -> PyResult<Self> {
        let opts = options(rtol, method, window)?;
        let leaders = slice1(&leaders, "leaders")?;
        let f = &formation.get().inner;
        let inner = super::guard::run(py, || LeaderFollower::new(f, leaders, opts))??;
        Ok(PyLeaderFollower {
            inner,
            formation,
            rational,
        })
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
    fn leaders<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<i64>> {
        usize_array(py, self.inner.leaders())
    }
    #[getter]
    fn followers<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<i64>> {
        usize_array(py, self.inner.followers())
    }
    #[getter]
    fn symmetric(&self) -> bool {
        self.inner.symmetric()
    }
    #[getter]
    fn rtol(&self) -> f64 {
        self.inner.options().rtol
    }
    fn follower_laplacian<'py>(&self, py: Python<'py>) -> super::CsrParts<'py> {
        let a = super::guard::detach(py, || self.inner.follower_laplacian().clone());
        csr_to_py(py, a)
    }
    fn coupling<'py>(&self, py: Python<'py>) -> super::CsrParts<'py> {
        let a = super::guard::detach(py, || self.inner.coupling().clone());
        csr_to_py(py, a)
    }
    #[getter]
    fn localizable(&self, py: Python<'_>) -> PyResult<bool> {
        Ok(super::guard::run(py, || self.inner.localizable())??)
    }
    #[getter]
    fn decision(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        let d = super::guard::run(py, || self.inner.decision().cloned())??;
        decision_to_py(py, &d)
    }
    fn target<'py>(
        &self,
        py: Python<'py>,
        p_leaders: PyReadonlyArray2<'_, f64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let (nl, d) = (self.inner.leaders().len(), self.inner.d());
        if p_leaders.shape() != [nl, d] {
            return Err(FormationError::new_err(format!(
                "p_leaders must have shape ({nl}, {d}) (one row per leader, in the order of `leaders`); got {:?}",
                p_leaders.shape()
            )));
        }
        let p = contiguous(&p_leaders, "p_leaders")?;
        let out = super::guard::run(py, || self.inner.target(p))??;
        matrix_to_py(py, out, self.inner.n(), d)
    }
    fn tracking_lag<'py>(
        &self,
        py: Python<'py>,
        v: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let v = slice1(&v, "v")?;
        let out = super::guard::detach(py, || self.inner.tracking_lag(v))?;
        matrix_to_py(py, out, self.inner.followers().len(), self.inner.d())
    }
    #[pyo3(signature = (exact = false, tol = None, positions = None))]
    fn stability(
        &self,
        py: Python<'_>,
        exact: bool,
        tol: Option<f64>,
        positions: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<PyLeaderStability> {
        let rtol = tol.unwrap_or(DEFAULT_EIG_RTOL);
        let rational = if exact {
            let stored = self.rational.as_ref().map(|r| r.bind(py).clone());
            let given = positions.cloned().or(stored);
            Some(rational_formation_of(self.formation.get(), given.as_ref())?)
        } else {
            None
        };
        let inner = super::guard::run(py, || -> crate::Result<FollowerStability> {
            let mut report = self.inner.stability(rtol)?;
            if let Some(rf) = &rational {
                report.exact = Some(exact_follower_stability(rf, self.inner.followers())?);
            }
            Ok(report)
        })??;
        Ok(PyLeaderStability { inner })
    }
    fn __repr__(&self) -> String {
        format!(
            "CoreLeaderFollower(n={}, d={}, leaders={}, followers={}, symmetric={})",
            self.inner.n(),
            self.inner.d(),
            self.inner.leaders().len(),
            self.inner.followers().len(),
            if self.inner.symmetric() {
                "True"
            } else {
                "False"
            }
        )
    }
}

/// Spectrum of L_ff and whether the followers converge (-L_ff Hurwitz), see
/// `bearingrs.leaders`.
#[pyclass(name = "LeaderStability", module = "bearingrs._core", frozen)]
pub struct PyLeaderStability {
    inner: FollowerStability,
}

fn hurwitz_of(v: FollowerVerdict) -> Option<bool> {
    match v {
        FollowerVerdict::Stable => Some(true),
        FollowerVerdict::Undecided => None,
        _ => Some(false),
    }
}

#[pymethods]
impl PyLeaderStability {
    /// Eigenvalues of L_ff (floating point), sorted by real part then imaginary part.
    #[getter]
    fn eigenvalues<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<c64>> {
        self.inner.eigenvalues.clone().into_pyarray(py)
    }
    #[getter]
    fn min_real_part(&self) -> f64 {
        self.inner.min_real_part
    }
    /// True when -L_ff is Hurwitz (followers converge), False when not, None when undecided.
    #[getter]
    fn hurwitz(&self) -> Option<bool> {
        hurwitz_of(self.inner.final_verdict().0)
    }
    /// "stable", "unstable", "singular", "undecided" or, certified only, "imaginary_axis".
    #[getter]
    fn verdict(&self) -> &'static str {
        self.inner.final_verdict().0.as_str()
    }
    #[getter]
    fn reason(&self) -> String {
        self.inner.final_verdict().1
    }
    #[getter]
    fn certified(&self) -> bool {
        self.inner.exact.is_some()
    }
    #[getter]
    fn rtol(&self) -> f64 {
        self.inner.rtol
    }
    /// ||L_ff||_inf.
    #[getter]
    fn scale(&self) -> f64 {
        self.inner.scale
    }
    /// rtol * scale, the cut of the floating-point verdict.
    #[getter]
    fn tolerance(&self) -> f64 {
        self.inner.tolerance
    }
    #[getter]
    fn symmetric(&self) -> bool {
        self.inner.symmetric
    }
    #[getter]
    fn float_verdict(&self) -> &'static str {
        self.inner.verdict.as_str()
    }
    /// det(x I - L_ff) (monic, lowest degree first) as Fractions when certified, else None.
    #[getter]
    fn charpoly<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyTuple>>> {
        match &self.inner.exact {
            None => Ok(None),
            Some(e) => {
                let items = e
                    .charpoly
                    .iter()
                    .map(|x| fraction(py, x))
                    .collect::<PyResult<Vec<_>>>()?;
                Ok(Some(PyTuple::new(py, items)?))
            }
        }
    }
    /// Certified algebraic multiplicity of the zero eigenvalue of L_ff (None if not certified).
    #[getter]
    fn zero_algebraic_multiplicity(&self) -> Option<usize> {
        self.inner
            .exact
            .as_ref()
            .map(|e| e.zero_algebraic_multiplicity)
    }
    fn summary(&self) -> String {
        let (v, reason) = self.inner.final_verdict();
        let how = if self.inner.exact.is_some() {
            "certified exactly".to_string()
        } else {
            format!("floating point, tolerance {:.3e}", self.inner.tolerance)
        };
        format!(
            "followers pdot_f = -(L_ff p_f + L_fl p_l): {} ({how})\n  min real part of the eigenvalues of L_ff: {:.6e}\n  {reason}",
            v.as_str(),
            self.inner.min_real_part
        )
    }
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let out = PyDict::new(py);
        out.set_item("verdict", self.verdict())?;
        out.set_item("hurwitz", self.hurwitz())?;
        out.set_item("certified", self.certified())?;
        out.set_item("reason", self.reason())?;
        out.set_item("rtol", self.inner.rtol)?;
        out.set_item("scale", self.inner.scale)?;
        out.set_item("tolerance", self.inner.tolerance)?;
        out.set_item("min_real_part", self.inner.min_real_part)?;
        out.set_item("symmetric", self.inner.symmetric)?;
        out.set_item("float_verdict", self.float_verdict())?;
        out.set_item(
            "eigenvalues",
            PyList::new(py, self.inner.eigenvalues.iter().map(|z| vec![z.re, z.im]))?,
        )?;
        Ok(out)
    }
    fn __repr__(&self) -> String {
        format!(
            "LeaderStability(verdict='{}', certified={}, dim={}, min_real_part={:.6e})",
            self.verdict(),
            if self.certified() { "True" } else { "False" },
            self.inner.eigenvalues.len(),
            self.inner.min_real_part
        )
    }
    fn __eq__(&self, other: &Bound<'_, PyAny>) -> bool {
        other
            .cast::<PyLeaderStability>()
            .is_ok_and(|o| o.get().inner == self.inner)
    }
}

/// Bearing-only network localization result, see `bearingrs.localize`.
#[pyclass(name = "Localization", module = "bearingrs._core", frozen)]
pub struct PyLocalization {
    inner: Localization,
    decision: Py<PyAny>,
    positions: Option<Py<PyAny>>,
}

#[pymethods]
impl PyLocalization {
    #[getter]
    fn n(&self) -> usize {
        self.inner.n
    }
    #[getter]
    fn d(&self) -> usize {
        self.inner.d
    }
    #[getter]
    fn m(&self) -> usize {
        self.inner.m
    }
    #[getter]
    fn anchors<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<i64>> {
        usize_array(py, &self.inner.anchors)
    }
    /// (n, d) least-squares positions (read-only), None when not localizable.
    #[getter]
    fn positions(&self, py: Python<'_>) -> Option<Py<PyAny>> {
        self.positions.as_ref().map(|p| p.clone_ref(py))
    }
    #[getter]
    fn localizable(&self) -> bool {
        self.inner.localizable
    }
    /// The rank decision on L_ff (a RankDecision or an InertiaDecision).
    #[getter]
    fn decision(&self, py: Python<'_>) -> Py<PyAny> {
        self.decision.clone_ref(py)
    }
    /// sqrt(sum_k |P_{g_k}(p_i - p_j)|^2) at the estimate; None when not localizable.
    #[getter]
    fn residual(&self) -> Option<f64> {
        self.inner.residual
    }
    fn summary(&self) -> String {
        let l = &self.inner;
        let head = format!(
            "bearing-only localization: n = {}, d = {}, m = {} bearings, {} anchors",
            l.n,
            l.d,
            l.m,
            l.anchors.len()
        );
        let verdict = if l.localizable {
            format!(
                "  localizable (L_ff nonsingular, rank {}); residual sqrt(sum |P_g (p_i - p_j)|^2) = {:.3e}",
                l.decision.rank(),
                l.residual.unwrap_or(f64::NAN)
            )
        } else {
            format!(
                "  NOT localizable: L_ff is singular (rank {} < {}); no unique positions",
                l.decision.rank(),
                (l.n - l.anchors.len()) * l.d
            )
        };
        let amb = if l.decision.ambiguous() {
            "\n  note: the rank decision is ambiguous (a singular value near the cut)"
        } else {
            ""
        };
        format!("{head}\n{verdict}{amb}")
    }
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let out = PyDict::new(py);
        let l = &self.inner;
        out.set_item("n", l.n)?;
        out.set_item("d", l.d)?;
        out.set_item("m", l.m)?;
        out.set_item("anchors", l.anchors.clone())?;
        out.set_item("localizable", l.localizable)?;
        out.set_item("residual", l.residual)?;
        out.set_item(
            "positions",
            l.positions
                .as_ref()
                .map(|p| p.chunks(l.d).map(|r| r.to_vec()).collect::<Vec<_>>()),
        )?;
        out.set_item("decision", self.decision.bind(py).call_method0("to_dict")?)?;
        Ok(out)
    }
    fn __repr__(&self) -> String {
        let l = &self.inner;
        format!(
            "Localization(n={}, d={}, m={}, anchors={}, localizable={}, residual={})",
            l.n,
            l.d,
            l.m,
            l.anchors.len(),
            if l.localizable { "True" } else { "False" },
            l.residual
                .map_or_else(|| "None".to_string(), |r| format!("{r:.3e}"))
        )
    }
    fn __eq__(&self, py: Python<'_>, other: &Bound<'_, PyAny>) -> bool {
        let Ok(o) = other.cast::<PyLocalization>() else {
            return false;
        };
        let o = o.get();
        let (a, b) = (&self.inner, &o.inner);
        a.n == b.n
            && a.d == b.d
            && a.m == b.m
            && a.anchors == b.anchors
            && a.positions == b.positions
            && a.decision == b.decision
            && a.residual == b.residual
            && self
                .decision
                .bind(py)
                .eq(o.decision.bind(py))
                .unwrap_or(false)
    }
}

/// Bearing-only localization (validated in Rust): `edges` (m, 2) int64, `bearings` (m, d) unit
/// vectors, `anchors` (n_a,) int64, `anchor_positions` (n_a, d).
#[pyfunction]
#[pyo3(signature = (edges, bearings, anchors, anchor_positions, n = None, rtol = None, method = "auto", window = None))]
#[allow(clippy::too_many_arguments)]
fn localize(
    py: Python<'_>,
    edges: PyReadonlyArray2<'_, i64>,
    bearings: PyReadonlyArray2<'_, f64>,
    anchors: PyReadonlyArray1<'_, i64>,
    anchor_positions: PyReadonlyArray2<'_, f64>,
    n: Option<usize>,
    rtol: Option<f64>,
    method: &str,
    window: Option<f64>,
) -> PyResult<PyLocalization> {
    let opts = options(rtol, method, window)?;
    let m = edges.shape()[0];
    if m > 0 && edges.shape()[1] != 2 {
        return Err(FormationError::new_err(format!(
            "edges must have shape (m, 2); got {:?}",
            edges.shape()
        )));
    }
    let d = bearings.shape()[1];
    if d < 2 {
        return Err(FormationError::new_err(format!(
            "bearings must have dimension d >= 2; got d = {d}"
        )));
    }
    if bearings.shape()[0] != m {
        return Err(FormationError::new_err(format!(
            "bearings must have one row per edge: shape ({m}, d); got {:?}",
            bearings.shape()
        )));
    }
    if anchor_positions.shape()[1] != d && anchor_positions.shape()[0] > 0 {
        return Err(FormationError::new_err(format!(
            "anchor_positions must have shape (n_anchors, {d}) (the bearings' dimension); got {:?}",
            anchor_positions.shape()
        )));
    }
    let e = if m == 0 {
        &[][..]
    } else {
        contiguous(&edges, "edges")?
    };
    let g = contiguous(&bearings, "bearings")?;
    let a = slice1(&anchors, "anchors")?;
    let pa = contiguous(&anchor_positions, "anchor_positions")?;
    let inner = super::guard::run(py, || core_localize(n, d, e, g, a, pa, opts))??;
    let decision = decision_to_py(py, &inner.decision)?;
    let positions = match &inner.positions {
        None => None,
        Some(p) => {
            let arr = matrix_to_py(py, p.clone(), inner.n, inner.d)?;
            let kwargs = PyDict::new(py);
            kwargs.set_item("write", false)?;
            arr.call_method("setflags", (), Some(&kwargs))?;
            Some(arr.into_any().unbind())
        }
    };
    Ok(PyLocalization {
        inner,
        decision,
        positions,
    })
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyLeaderFollower>()?;
    m.add_class::<PyLeaderStability>()?;
    m.add_class::<PyLocalization>()?;
    m.add_function(wrap_pyfunction!(localize, m)?)?;
    m.add("DENSE_DECISION_MAX_DIM", DENSE_DECISION_MAX_DIM)?;
    m.add("UNIT_NORM_TOL", UNIT_NORM_TOL)?;
    Ok(())
}
