//! Spectrum and stability of the directed bearing Laplacian, in floating point.
//!
//! The control law pdot = -L_B p (eq. (3)) converges (to a point of Null(L_B)) iff L_B is
//! *marginally stable* in the sense used here: its zero eigenvalue is semisimple (algebraic
//! multiplicity = dim Null(L_B), no Jordan block, else p(t) grows polynomially) and every other
//! eigenvalue has positive real part. The paper (Sec. IV-C) conjectures this for every directed
//! L_B; for digraphs with cycles it fails in general (see the explorer, `explore.rs`).
//!
//! Three routes to the verdict:
//! - **undirected formations** (every edge listed in both directions, detected from the edge
//!   set): L_B = sum over pairs of the PSD blocks [[P, -P], [-P, P]] is symmetric positive
//!   semidefinite, so its spectrum is real and >= 0 and the zero eigenvalue is semisimple: the
//!   verdict is `Stable` by construction (no tolerance involved); the eigenvalues come from the
//!   symmetric eigen-solver (`self_adjoint_eigenvalues`, accurate to eps ||L_B|| absolutely);
//! - **acyclic digraphs**: after a topological order L_B is block upper triangular, its diagonal
//!   blocks D_i = sum_{j in N_i} P_{g_ij} symmetric positive semidefinite, so the spectrum is the
//!   union of the d x d blocks' real nonnegative eigenvalues: no non-symmetric eigensolve;
//! - **otherwise**: faer's dense non-symmetric eigensolver on L_B (dn <= [`EIGEN_MAX_DIM`]).
//!
//! Tolerance policy (always reported): `tolerance = rtol * ||L_B||_inf` (max absolute row sum,
//! a bound on every |eigenvalue|), rtol defaulting to [`DEFAULT_EIG_RTOL`] = 1e-7. It is that
//! large because a defective zero eigenvalue (a Jordan block of size 2) is smeared by rounding
//! to ~sqrt(eps) ||L|| ~ 1e-8 ||L||. Eigenvalues with |lambda| <= tolerance form the *zero
//! cluster* (numerical algebraic multiplicity of 0); the geometric multiplicity is the nullity of
//! L_B from the SVD ([`crate::rank`], its own rtol). Verdicts:
//! - `Unstable`: some eigenvalue has Re < -tolerance (reported with its eigenvector);
//! - `Stable`: every eigenvalue outside the zero cluster has Re > tolerance, the SVD rank
//!   decision is unambiguous and dim Null(L_B) equals the size of the zero cluster;
//! - `Undecided` otherwise (an eigenvalue within the tolerance of the imaginary axis, or the
//!   zero cluster larger than the null space: a defective zero or tiny nonzero eigenvalues).
//!   The exact path ([`crate::exact`]) decides these for rational coordinates.

use crate::analysis::csr_to_dense;
use crate::assembly::{bearing_laplacian, Csr};
use crate::error::{BearingError, Result};
use crate::exact::{ExactCertificate, ExactVerdict};
use crate::formation::Formation;
use crate::kernels::projection_into;
use crate::rank::{null_space, RankDecision};
use faer::c64;

/// Largest dn for the dense non-symmetric eigensolver (O((dn)^3) time, O((dn)^2) memory). A guard
/// against accidental hour-long calls, not a measured bound.
pub const EIGEN_MAX_DIM: usize = 2000;
pub const DEFAULT_EIG_RTOL: f64 = 1e-7;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Stable,
    Unstable,
    Undecided,
}

impl Verdict {
    pub fn as_str(&self) -> &'static str {
        match self {
            Verdict::Stable => "stable",
            Verdict::Unstable => "unstable",
            Verdict::Undecided => "undecided",
        }
    }
    /// Some(true) / Some(false) / None.
    pub fn as_bool(&self) -> Option<bool> {
        match self {
            Verdict::Stable => Some(true),
            Verdict::Unstable => Some(false),
            Verdict::Undecided => None,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct StabilityReport {
    /// All dn eigenvalues of L_B, sorted by real part, then imaginary part.
    pub eigenvalues: Vec<c64>,
    pub min_real_part: f64,
    /// Smallest real part among the eigenvalues outside the zero cluster (None if there are none).
    pub min_nonzero_real_part: Option<f64>,
    pub rtol: f64,
    /// ||L_B||_inf.
    pub scale: f64,
    /// rtol * scale.
    pub tolerance: f64,
    /// Eigenvalues with |lambda| <= tolerance: the numerical algebraic multiplicity of 0.
    pub zero_cluster: usize,
    /// SVD rank decision of L_B: its nullity is the geometric multiplicity of 0.
    pub laplacian_rank: RankDecision,
    pub zero_semisimple: Option<bool>,
    /// Eigenvalues outside the zero cluster with |Re| <= tolerance.
    pub near_imaginary_axis: Vec<c64>,
    pub acyclic: bool,
    /// Every edge (i, j) has its reverse (j, i): L_B symmetric PSD (an undirected formation).
    pub symmetric: bool,
    /// "symmetric-eigen" (undirected), "block-triangular" (acyclic) or "dense-eigen".
    pub method: &'static str,
    pub verdict: Verdict,
    pub reason: String,
    /// For `Unstable`: the eigenvalue with the most negative real part and a unit eigenvector
    /// (phase chosen so that its largest entry is real and positive).
    pub unstable_mode: Option<(c64, Vec<c64>)>,
    /// The exact certificate (with its stability part) when one was attached.
    pub certificate: Option<ExactCertificate>,
    pub notes: Vec<String>,
}

impl StabilityReport {
    pub fn zero_geometric_multiplicity(&self) -> usize {
        self.laplacian_rank.nullity()
    }

    /// Attaches an exact certificate (which must include its stability part): the verdict and
    /// multiplicities reported are then the certified ones, and a disagreement with the
    /// floating-point verdict is noted.
    pub fn attach_certificate(&mut self, certificate: ExactCertificate) -> Result<()> {
        let exact = certificate.exact_stability()?;
        let stable = exact.verdict == ExactVerdict::Stable;
        let disagree = (self.verdict == Verdict::Stable && !stable)
            || (self.verdict == Verdict::Unstable && stable);
        if disagree {
            self.notes.push(format!(
                "the floating-point verdict ({}, tolerance {:.3e}) disagrees with the exact one: the formation is \
                 numerically delicate",
                self.verdict.as_str(),
                self.tolerance
            ));
        } else if self.verdict == Verdict::Undecided {
            self.notes.push(
                "the floating-point verdict was undecided; the exact certificate settles it".into(),
            );
        }
        self.certificate = Some(certificate);
        Ok(())
    }

    fn exact(&self) -> Option<&crate::exact::ExactStability> {
        self.certificate.as_ref().and_then(|c| c.stability.as_ref())
    }

    /// Whether the verdict is certified in exact arithmetic.
    pub fn certified(&self) -> bool {
        self.exact().is_some()
    }

    /// The verdict reported: the certified one if any ("stable", "unstable", "imaginary_axis"),
    /// else the floating-point one ("stable", "unstable", "undecided").
    pub fn final_verdict(&self) -> &'static str {
        self.exact()
            .map_or(self.verdict.as_str(), |e| e.verdict.as_str())
    }

    /// Some(true) stable, Some(false) not stable, None undecided.
    pub fn stable(&self) -> Option<bool> {
        match self.exact() {
            Some(e) => Some(e.verdict == ExactVerdict::Stable),
            None => self.verdict.as_bool(),
        }
    }

    pub fn final_reason(&self) -> &str {
        self.exact()
            .map_or(self.reason.as_str(), |e| e.reason.as_str())
    }

    /// Algebraic multiplicity of 0: exact if certified, else the size of the zero cluster.
    pub fn final_zero_algebraic_multiplicity(&self) -> usize {
        self.exact()
            .map_or(self.zero_cluster, |e| e.zero_algebraic_multiplicity)
    }

    pub fn final_zero_geometric_multiplicity(&self) -> usize {
        self.exact()
            .map_or(self.zero_geometric_multiplicity(), |e| {
                e.zero_geometric_multiplicity
            })
    }

    pub fn final_zero_semisimple(&self) -> Option<bool> {
        self.exact()
            .map_or(self.zero_semisimple, |e| Some(e.zero_semisimple))
    }
}

/// Whether every edge (i, j) has its reverse (j, i): then L_B is symmetric (P_g depends on the
/// bearing only up to sign) and positive semidefinite.
pub fn is_symmetric_digraph(f: &Formation) -> bool {
    let edges = f.edges();
    edges.iter().all(|&[i, j]| {
        f.out_edges(j)
            .binary_search_by_key(&i, |&k| edges[k][1])
            .is_ok()
    })
}

/// A topological order of the agents (every edge i -> j has i before j), or None with a cycle.
pub fn topological_order(f: &Formation) -> Option<Vec<usize>> {
    let n = f.n();
    let mut indegree = vec![0usize; n];
    for &[_, j] in f.edges() {
        indegree[j] += 1;
    }
    let mut ready: Vec<usize> = (0..n).filter(|&i| indegree[i] == 0).collect();
    let mut order = Vec::with_capacity(n);
    while let Some(i) = ready.pop() {
        order.push(i);
        for &k in f.out_edges(i) {
            let j = f.edges()[k][1];
            indegree[j] -= 1;
            if indegree[j] == 0 {
                ready.push(j);
            }
        }
    }
    (order.len() == n).then_some(order)
}

fn infinity_norm(l: &Csr) -> f64 {
    (0..l.nrows)
        .map(|r| {
            l.data[l.indptr[r]..l.indptr[r + 1]]
                .iter()
                .map(|v| v.abs())
                .sum::<f64>()
        })
        .fold(0.0, f64::max)
}

/// Eigenvalues of the diagonal blocks D_i = sum_{j in N_i} P_{g_ij}: the spectrum of L_B
/// when the digraph is acyclic.
fn block_triangular_spectrum(f: &Formation) -> Vec<c64> {
    let d = f.d();
    let mut out = Vec::with_capacity(f.n() * d);
    let mut p = vec![0.0; d * d];
    for i in 0..f.n() {
        let mut block = vec![0.0; d * d];
        for &k in f.out_edges(i) {
            projection_into(&f.edge_vectors()[k * d..(k + 1) * d], &mut p);
            block.iter_mut().zip(&p).for_each(|(b, v)| *b += v);
        }
        let m = nalgebra::DMatrix::from_row_slice(d, d, &block);
        out.extend(m.symmetric_eigenvalues().iter().map(|&v| c64::new(v, 0.0)));
    }
    out
}

fn normalise_eigenvector(v: Vec<c64>) -> Vec<c64> {
    let norm = v.iter().map(|z| z.norm_sqr()).sum::<f64>().sqrt();
    let big = v.iter().copied().fold(
        c64::new(0.0, 0.0),
        |a, z| if z.norm() > a.norm() { z } else { a },
    );
    if norm == 0.0 || big.norm() == 0.0 {
        return v;
    }
    let phase = big.conj() / big.norm();
    v.into_iter().map(|z| z * phase / norm).collect()
}

/// Stability of pdot = -L_B p with eigen-tolerance `rtol` (see the module docs); the rank of
/// L_B uses `rank_rtol` (default [`crate::rank::DEFAULT_RTOL`]).
pub fn stability(f: &Formation, rtol: f64, rank_rtol: f64) -> Result<StabilityReport> {
    stability_with_rank(f, rtol, rank_rtol, None)
}

/// As [`stability`], reusing an SVD rank decision of L_B when the caller already has one.
pub fn stability_with_rank(
    f: &Formation,
    rtol: f64,
    rank_rtol: f64,
    laplacian_rank: Option<RankDecision>,
) -> Result<StabilityReport> {
    if !(rtol.is_finite() && rtol > 0.0 && rtol < 1.0) {
        return Err(BearingError::parameter(format!(
            "eigenvalue tol must be in (0, 1) (relative to ||L_B||_inf); got {rtol}"
        )));
    }
    let dim = f.n() * f.d();
    let lb = bearing_laplacian(f);
    let order = topological_order(f);
    let acyclic = order.is_some();
    let symmetric = !acyclic && is_symmetric_digraph(f);
    if !acyclic && dim > EIGEN_MAX_DIM {
        return Err(BearingError::too_large(format!(
            "the dense eigensolver is limited to dn <= {EIGEN_MAX_DIM}; this formation has dn = {dim}"
        )));
    }
    let dense = csr_to_dense(&lb)?;
    let laplacian_rank = match laplacian_rank {
        Some(r) => r,
        None => null_space(dense.as_ref(), rank_rtol)?.0,
    };
    let scale = infinity_norm(&lb);
    let tolerance = rtol * scale;

    let (mut eigenvalues, vectors) = if acyclic {
        (block_triangular_spectrum(f), None)
    } else if symmetric {
        // Interruptible (`crate::offload`): one faer call of up to minutes at EIGEN_MAX_DIM.
        let flops = crate::offload::symmetric_eigen_flops(dim, false);
        let values = crate::offload::dense(flops, dense.as_ref(), |a| {
            a.self_adjoint_eigenvalues(faer::Side::Lower).map_err(|e| {
                BearingError::numerical(format!("symmetric eigensolver did not converge: {e:?}"))
            })
        })?;
        (values.into_iter().map(|v| c64::new(v, 0.0)).collect(), None)
    } else {
        let evd = crate::offload::dense(
            crate::offload::eigen_flops(dim, true),
            dense.as_ref(),
            |a| {
                a.eigen().map_err(|e| {
                    BearingError::numerical(format!(
                        "non-symmetric eigensolver did not converge: {e:?}"
                    ))
                })
            },
        )?;
        let values: Vec<c64> = evd.S().column_vector().iter().copied().collect();
        (values, Some(evd))
    };
    if eigenvalues
        .iter()
        .any(|z| !(z.re.is_finite() && z.im.is_finite()))
    {
        return Err(BearingError::numerical(
            "the eigensolver returned non-finite eigenvalues",
        ));
    }
    // Sorting by index keeps the link to the eigenvector columns.
    let mut index: Vec<usize> = (0..eigenvalues.len()).collect();
    index.sort_by(|&a, &b| {
        let (x, y) = (eigenvalues[a], eigenvalues[b]);
        x.re.total_cmp(&y.re).then(x.im.total_cmp(&y.im))
    });
    let mode = |k: usize| -> Option<(c64, Vec<c64>)> {
        let evd = vectors.as_ref()?;
        let u = evd.U();
        Some((
            eigenvalues[k],
            normalise_eigenvector((0..dim).map(|r| u[(r, k)]).collect()),
        ))
    };
    let min_real_part = index.first().map_or(0.0, |&k| eigenvalues[k].re);
    let outside: Vec<usize> = index
        .iter()
        .copied()
        .filter(|&k| eigenvalues[k].norm() > tolerance)
        .collect();
    let zero_cluster = dim - outside.len();
    let min_nonzero_real_part = outside.first().map(|&k| eigenvalues[k].re);
    let near_imaginary_axis: Vec<c64> = outside
        .iter()
        .map(|&k| eigenvalues[k])
        .filter(|z| z.re.abs() <= tolerance)
        .collect();
    let nullity = laplacian_rank.nullity();
    let negative = outside
        .iter()
        .copied()
        .find(|&k| eigenvalues[k].re < -tolerance);

    let mut zero_semisimple = None;
    let mut notes = Vec::new();
    let (verdict, reason, unstable_mode) = if symmetric {
        // Not a numerical decision: x^T L_B x = sum over pairs of 2 |P_g (x_i - x_j)|^2 >= 0,
        // and a symmetric matrix is diagonalisable. Tolerances only affect the counts reported.
        zero_semisimple = Some(true);
        if nullity != zero_cluster || laplacian_rank.ambiguous {
            notes.push(format!(
                "numerical zero counts differ ({zero_cluster} eigenvalues within {tolerance:.3e} of 0, SVD nullity \
                 {nullity}{}); for a symmetric L_B both are the same number, the verdict does not depend on it",
                if laplacian_rank.ambiguous { ", ambiguous" } else { "" }
            ));
        }
        (
            Verdict::Stable,
            format!(
                "undirected formation (every edge in both directions): L_B is symmetric positive semidefinite, so \
                 its spectrum is real and >= 0 and the zero eigenvalue is semisimple; p(t) converges (smallest \
                 eigenvalue computed {min_real_part:.3e}, zero cluster {zero_cluster})"
            ),
            None,
        )
    } else if let Some(k) = negative {
        let z = eigenvalues[k];
        (
            Verdict::Unstable,
            format!(
                "eigenvalue {:.6e}{:+.6e}i has real part < -tolerance = {:.3e}",
                z.re, z.im, -tolerance
            ),
            mode(k),
        )
    } else if !near_imaginary_axis.is_empty() {
        let z = near_imaginary_axis[0];
        (
            Verdict::Undecided,
            format!(
                "{} nonzero eigenvalue(s) within the tolerance {tolerance:.3e} of the imaginary axis (e.g. \
                 {:.6e}{:+.6e}i); use exact=True for rational coordinates",
                near_imaginary_axis.len(),
                z.re,
                z.im
            ),
            None,
        )
    } else if laplacian_rank.ambiguous {
        (
            Verdict::Undecided,
            format!(
                "the SVD rank of L_B is ambiguous (a singular value within {}x of the cut {:.3e})",
                crate::rank::AMBIGUITY_FACTOR,
                laplacian_rank.tolerance
            ),
            None,
        )
    } else if nullity == zero_cluster {
        zero_semisimple = Some(true);
        (
            Verdict::Stable,
            format!(
                "zero eigenvalue semisimple (cluster of {zero_cluster} = dim Null(L_B)); all other eigenvalues have \
                 real part >= {:.6e} > tolerance {tolerance:.3e}",
                min_nonzero_real_part.unwrap_or(f64::INFINITY)
            ),
            None,
        )
    } else {
        (
            Verdict::Undecided,
            format!(
                "{zero_cluster} eigenvalues lie within {tolerance:.3e} of 0 but dim Null(L_B) = {nullity}: either the \
                 zero eigenvalue is defective (unstable) or some eigenvalues are tiny but nonzero; use exact=True"
            ),
            None,
        )
    };
    let sorted: Vec<c64> = index.iter().map(|&k| eigenvalues[k]).collect();
    eigenvalues = sorted;
    Ok(StabilityReport {
        eigenvalues,
        min_real_part,
        min_nonzero_real_part,
        rtol,
        scale,
        tolerance,
        zero_cluster,
        laplacian_rank,
        zero_semisimple,
        near_imaginary_axis,
        acyclic,
        symmetric,
        method: if acyclic {
            "block-triangular"
        } else if symmetric {
            "symmetric-eigen"
        } else {
            "dense-eigen"
        },
        verdict,
        reason,
        unstable_mode,
        certificate: None,
        notes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rank::DEFAULT_RTOL;

    const SQUARE: [f64; 8] = [-1.0, 1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0];

    fn report(p: &[f64], d: usize, edges: &[i64]) -> StabilityReport {
        stability(
            &Formation::new(p.to_vec(), d, edges).unwrap(),
            DEFAULT_EIG_RTOL,
            DEFAULT_RTOL,
        )
        .unwrap()
    }

    fn dense_eigenvalues(p: &[f64], d: usize, edges: &[i64]) -> Vec<c64> {
        let f = Formation::new(p.to_vec(), d, edges).unwrap();
        let mut v = csr_to_dense(&bearing_laplacian(&f))
            .unwrap()
            .eigenvalues()
            .unwrap();
        v.sort_by(|x, y| x.re.total_cmp(&y.re).then(x.im.total_cmp(&y.im)));
        v
    }

    #[test]
    fn acyclic_fig4a_closed_form_spectrum() {
        // Fig. 4(a): agent 1 (index 0) sees a horizontal and a vertical bearing: D_0 = I.
        // Agent 2 sees 3 (vertical) and 4 (diagonal): D_1 = diag(1, 0) + P_diag, eigenvalues
        // 1 +- 1/sqrt(2). Agent 3 sees 4 (horizontal): 0 and 1. Agent 4: 0, 0.
        let r = report(&SQUARE, 2, &[0, 3, 0, 1, 1, 2, 2, 3, 1, 3]);
        assert!(r.acyclic && r.method == "block-triangular");
        let s = 1.0 / 2f64.sqrt();
        let expected = [0.0, 0.0, 0.0, 1.0 - s, 1.0, 1.0, 1.0, 1.0 + s];
        for (z, e) in r.eigenvalues.iter().zip(expected) {
            assert!((z.re - e).abs() < 1e-14 && z.im == 0.0, "{z} vs {e}");
        }
        assert_eq!((r.zero_cluster, r.zero_geometric_multiplicity()), (3, 3));
        assert_eq!(r.verdict, Verdict::Stable);
        assert_eq!(r.zero_semisimple, Some(true));
    }

    #[test]
    fn block_triangular_spectrum_matches_dense_eigensolver() {
        let p = [0.3, -1.2, 2.0, 0.5, -0.7, 1.9, 1.1, -2.2, -1.5, -0.4];
        let edges = [0, 1, 0, 2, 1, 2, 1, 3, 2, 4, 3, 4, 0, 4];
        let r = report(&p, 2, &edges);
        assert!(r.acyclic);
        for (a, b) in r.eigenvalues.iter().zip(dense_eigenvalues(&p, 2, &edges)) {
            assert!((a - b).norm() < 1e-12, "{a} vs {b}");
        }
    }

    #[test]
    fn cyclic_triangle_spectrum_and_verdict() {
        // Fig. 1(a): directed 3-cycle. trace L_B = m (d - 1) = 3.
        let r = report(&[-2.0, -1.0, 0.0, 2.0, 2.0, -1.0], 2, &[0, 1, 1, 2, 2, 0]);
        assert!(!r.acyclic && r.method == "dense-eigen");
        let trace: f64 = r.eigenvalues.iter().map(|z| z.re).sum();
        assert!((trace - 3.0).abs() < 1e-12);
        assert_eq!(r.verdict, Verdict::Stable);
        for (a, b) in r.eigenvalues.iter().zip(dense_eigenvalues(
            &[-2.0, -1.0, 0.0, 2.0, 2.0, -1.0],
            2,
            &[0, 1, 1, 2, 2, 0],
        )) {
            assert!((a - b).norm() < 1e-12);
        }
    }

    #[test]
    fn undirected_laplacian_is_stable_with_real_spectrum() {
        let f =
            Formation::new_undirected(SQUARE.to_vec(), 2, &[0, 1, 1, 2, 2, 3, 3, 0, 0, 2]).unwrap();
        let r = stability(&f, DEFAULT_EIG_RTOL, DEFAULT_RTOL).unwrap();
        assert!(r.eigenvalues.iter().all(|z| z.im == 0.0 && z.re > -1e-12));
        assert_eq!(r.verdict, Verdict::Stable);
        assert_eq!(r.zero_cluster, 3);
        assert!(r.symmetric && r.method == "symmetric-eigen" && r.zero_semisimple == Some(true));
        // Same spectrum as the general solver; trace L_B = m (d - 1) = 10.
        let general = dense_eigenvalues(
            &SQUARE,
            2,
            &[0, 1, 1, 0, 1, 2, 2, 1, 2, 3, 3, 2, 3, 0, 0, 3, 0, 2, 2, 0],
        );
        for (a, b) in r.eigenvalues.iter().zip(&general) {
            assert!((a - b).norm() < 1e-12, "{a} vs {b}");
        }
        assert!((r.eigenvalues.iter().map(|z| z.re).sum::<f64>() - 10.0).abs() < 1e-12);
        // A directed formation with one missing reverse is not symmetric.
        let g = Formation::new(SQUARE.to_vec(), 2, &[0, 1, 1, 0, 1, 2]).unwrap();
        assert!(!is_symmetric_digraph(&g) && is_symmetric_digraph(&f));
    }

    #[test]
    fn undirected_collinear_chain_is_stable_not_undecided() {
        // Three collinear agents, undirected: L_B has a 5-dimensional null space (the chain can
        // bend) and tiny rounding eigenvalues; the verdict is stable by construction.
        let f = Formation::new_undirected(vec![0.0, 0.0, 1.0, 1e-9, 2.0, 0.0], 2, &[0, 1, 1, 2])
            .unwrap();
        let r = stability(&f, DEFAULT_EIG_RTOL, DEFAULT_RTOL).unwrap();
        assert_eq!((r.verdict, r.method), (Verdict::Stable, "symmetric-eigen"));
    }

    #[test]
    fn topological_order_respects_edges() {
        let f = Formation::new(SQUARE.to_vec(), 2, &[2, 1, 1, 0, 2, 0, 3, 2]).unwrap();
        let order = topological_order(&f).unwrap();
        let pos = |a: usize| order.iter().position(|&x| x == a).unwrap();
        assert!(f.edges().iter().all(|&[i, j]| pos(i) < pos(j)));
        let cyclic = Formation::new(SQUARE.to_vec(), 2, &[0, 1, 1, 2, 2, 0]).unwrap();
        assert!(topological_order(&cyclic).is_none());
    }

    #[test]
    fn collinear_two_cycle_is_undecided_never_wrong() {
        // 0 <-> 1 along x and 2 -> {0, 1} collinear with them: D_2 = 2 P_x, nonzero eigenvalues
        // real; the verdict must not be Unstable.
        let r = report(
            &[0.0, 0.0, 1.0, 0.0, 2.0, 0.0],
            2,
            &[0, 1, 1, 0, 2, 0, 2, 1],
        );
        assert_ne!(r.verdict, Verdict::Unstable);
    }

    #[test]
    fn rejects_bad_tolerance() {
        let f = Formation::new(SQUARE.to_vec(), 2, &[0, 1]).unwrap();
        assert!(matches!(
            stability(&f, 0.0, DEFAULT_RTOL),
            Err(BearingError::InvalidParameter(_))
        ));
        assert!(matches!(
            stability(&f, f64::NAN, DEFAULT_RTOL),
            Err(BearingError::InvalidParameter(_))
        ));
    }
}
