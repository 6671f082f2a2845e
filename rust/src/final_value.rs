//! Where the control law (3)/(4) ends: p(inf) = lim exp(-L_B t) p0 without simulating.
//!
//! The limit exists for every p0 iff (i) the zero eigenvalue of L_B is semisimple (its algebraic
//! and geometric multiplicities agree, i.e. Null(L_B) ∩ Range(L_B) = {0}) and (ii) every other
//! eigenvalue has positive real part. Then exp(-L_B t) tends to the spectral projector onto
//! Null(L_B) along Range(L_B), Pi = V (W^T V)^{-1} W^T with V, W bases of the right and left null
//! spaces (paper Sec. IV-C leaves this open for directed formations; for undirected ones L_B is
//! symmetric PSD, W = V and Pi is the orthogonal projection of Theorem 4's discussion).
//!
//! Numerically (dense, small formations):
//! - one SVD L_B = U S V^T gives the rank (policy of `rank.rs`), the right null space (last
//!   columns of V) and the left null space (last columns of U);
//! - (i) is measured by sigma_min(W^T V) in [0, 1] (the cosine of the largest principal angle
//!   between the two null spaces); it must exceed `semisimple_tol`;
//! - (ii) is checked on the nonzero spectrum, computed as the eigenvalues of the compression
//!   U_r^T L_B U_r onto Range(L_B) (an invariant subspace), so no eigenvalue has to be classified
//!   as "numerically zero": min Re lambda must exceed `real_part_rtol * sigma_max(L_B)`.

use crate::analysis::csr_to_dense;
use crate::assembly::bearing_laplacian;
use crate::error::{BearingError, Result};
use crate::formation::Formation;
use crate::rank::RankDecision;
use faer::Mat;

/// Default threshold on sigma_min(W^T V) for calling the zero eigenvalue semisimple.
pub const DEFAULT_SEMISIMPLE_TOL: f64 = 1e-8;
/// Default threshold, relative to sigma_max(L_B), on the real parts of the nonzero eigenvalues.
pub const DEFAULT_REAL_PART_RTOL: f64 = 1e-9;

#[derive(Debug, Clone, PartialEq)]
pub enum FinalValueFailure {
    /// sigma_min(W^T V) <= tol: Null and Range of L_B intersect, p(t) grows polynomially.
    ZeroEigenvalueNotSemisimple { sigma_min: f64, tol: f64 },
    /// A nonzero eigenvalue with Re lambda <= -tol: p(t) diverges exponentially.
    NegativeRealPart { re: f64, im: f64, tol: f64 },
    /// A nonzero eigenvalue with |Re lambda| < tol: on (or numerically at) the imaginary axis,
    /// p(t) oscillates forever or the verdict needs a finer computation.
    OnImaginaryAxis { re: f64, im: f64, tol: f64 },
}

impl FinalValueFailure {
    pub fn describe(&self) -> String {
        match *self {
            FinalValueFailure::ZeroEigenvalueNotSemisimple { sigma_min, tol } => format!(
                "the zero eigenvalue of L_B is not semisimple: sigma_min(W^T V) = {sigma_min:.3e} <= {tol:.1e} \
                 (Null(L_B) and Range(L_B) intersect, so p(t) grows without bound along a Jordan chain)"
            ),
            FinalValueFailure::NegativeRealPart { re, im, tol } => format!(
                "L_B has the eigenvalue {re:.6e} {im:+.6e}i with negative real part (below -{tol:.1e}): \
                 p(t) diverges for almost every p0"
            ),
            FinalValueFailure::OnImaginaryAxis { re, im, tol } => format!(
                "L_B has the nonzero eigenvalue {re:.6e} {im:+.6e}i with |Re| < {tol:.1e}, on or too close to \
                 the imaginary axis to decide convergence: p(t) may oscillate forever"
            ),
        }
    }
}

#[derive(Debug, Clone)]
pub struct FinalFormation {
    /// Rank decision on L_B (the nullity is the number of zero eigenvalues).
    pub laplacian: RankDecision,
    /// sigma_min(W^T V), 1.0 for orthogonal-projection cases, 0 when defective. None if L_B = I-like
    /// (no null space; cannot happen for formations, 1 ⊗ I_d is always in it).
    pub semisimplicity: Option<f64>,
    pub semisimple_tol: f64,
    /// Nonzero eigenvalues of L_B (re, im), from the compression onto Range(L_B).
    pub nonzero_eigenvalues: Vec<(f64, f64)>,
    /// The eigenvalue of smallest real part among them.
    pub min_real_part: Option<(f64, f64)>,
    /// Absolute threshold for the real parts: real_part_rtol * sigma_max(L_B).
    pub real_part_tol: f64,
    pub failure: Option<FinalValueFailure>,
    /// p(inf) = V (W^T V)^{-1} W^T p0, row-major (n, d); None when a condition fails.
    pub positions: Option<Vec<f64>>,
}

/// Predicts p(inf) for pdot = -L_B p, p(0) = p0, from the dense L_B (see the module docs).
pub fn final_formation(
    f: &Formation,
    p0: &[f64],
    rank_rtol: f64,
    semisimple_tol: f64,
    real_part_rtol: f64,
) -> Result<FinalFormation> {
    f.check_configuration(p0, "p0 (initial configuration)")?;
    for (name, v) in [
        ("rtol", rank_rtol),
        ("semisimple_tol", semisimple_tol),
        ("real_part_rtol", real_part_rtol),
    ] {
        if !(v.is_finite() && v > 0.0 && v < 1.0) {
            return Err(BearingError::parameter(format!(
                "{name} must be in (0, 1); got {v}"
            )));
        }
    }
    let l = csr_to_dense(&bearing_laplacian(f))?;
    let dim = l.nrows();
    // Interruptible (`crate::offload`): the decompositions below are single faer calls.
    let svd = crate::offload::dense(crate::offload::svd_flops(dim, dim), l.as_ref(), |a| {
        a.thin_svd()
            .map_err(|e| BearingError::numerical(format!("SVD of L_B did not converge: {e:?}")))
    })?;
    let s: Vec<f64> = svd.S().column_vector().iter().copied().collect();
    let laplacian = RankDecision::from_singular_values(s.clone(), dim, dim, rank_rtol)?;
    let r = laplacian.rank;
    let k = dim - r;
    let (u, v) = (svd.U(), svd.V());
    let right = Mat::from_fn(dim, k, |a, b| v[(a, r + b)]);
    let left = Mat::from_fn(dim, k, |a, b| u[(a, r + b)]);
    let range = Mat::from_fn(dim, r, |a, b| u[(a, b)]);
    let sigma_max = s.first().copied().unwrap_or(0.0);
    let real_part_tol = real_part_rtol * sigma_max;

    // (i) semisimplicity.
    let wtv = left.transpose() * &right;
    let (semisimplicity, wtv_svd) = if k > 0 {
        let sv = wtv.thin_svd().map_err(|e| {
            BearingError::numerical(format!("SVD of W^T V did not converge: {e:?}"))
        })?;
        let smin = sv
            .S()
            .column_vector()
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        (Some(smin), Some(sv))
    } else {
        (None, None)
    };

    // (ii) nonzero spectrum via the compression onto Range(L_B).
    let nonzero_eigenvalues: Vec<(f64, f64)> = if r > 0 {
        let compressed = range.transpose() * &l * &range;
        let flops = crate::offload::eigen_flops(r, false);
        crate::offload::dense(flops, compressed.as_ref(), |a| {
            a.eigenvalues().map_err(|e| {
                BearingError::numerical(format!("eigenvalues of L_B did not converge: {e:?}"))
            })
        })?
        .into_iter()
        .map(|z| (z.re, z.im))
        .collect()
    } else {
        vec![]
    };
    let min_real_part =
        nonzero_eigenvalues
            .iter()
            .copied()
            .fold(None, |acc: Option<(f64, f64)>, z| match acc {
                Some(a) if a.0 <= z.0 => Some(a),
                _ => Some(z),
            });

    let mut failure = None;
    if let Some(smin) = semisimplicity {
        if smin <= semisimple_tol {
            failure = Some(FinalValueFailure::ZeroEigenvalueNotSemisimple {
                sigma_min: smin,
                tol: semisimple_tol,
            });
        }
    }
    if failure.is_none() {
        if let Some((re, im)) = min_real_part {
            if re <= -real_part_tol {
                failure = Some(FinalValueFailure::NegativeRealPart {
                    re,
                    im,
                    tol: real_part_tol,
                });
            } else if re < real_part_tol {
                failure = Some(FinalValueFailure::OnImaginaryAxis {
                    re,
                    im,
                    tol: real_part_tol,
                });
            }
        }
    }

    let positions = match (&failure, wtv_svd) {
        (None, Some(sv)) => {
            // a = (W^T V)^{-1} W^T p0 through the SVD of W^T V; p(inf) = V a.
            let p = Mat::from_fn(dim, 1, |a, _| p0[a]);
            let c = left.transpose() * &p;
            let ut_c = sv.U().transpose() * &c;
            let scaled = Mat::from_fn(k, 1, |a, _| ut_c[(a, 0)] / sv.S().column_vector()[a]);
            let coeffs = sv.V() * &scaled;
            let out = &right * &coeffs;
            Some((0..dim).map(|a| out[(a, 0)]).collect())
        }
        (None, None) => Some(vec![0.0; dim]), // no null space: everything decays to 0
        _ => None,
    };
    Ok(FinalFormation {
        laplacian,
        semisimplicity,
        semisimple_tol,
        nonzero_eigenvalues,
        min_real_part,
        real_part_tol,
        failure,
        positions,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::test_support::{
        exact_solution, fig4a, fig5a, random_formation, run_to_end, square, Lcg,
    };
    use crate::dynamics::SimOptions;
    use crate::rank::DEFAULT_RTOL;

    fn predict(f: &Formation, p0: &[f64]) -> FinalFormation {
        final_formation(
            f,
            p0,
            DEFAULT_RTOL,
            DEFAULT_SEMISIMPLE_TOL,
            DEFAULT_REAL_PART_RTOL,
        )
        .unwrap()
    }
    fn dist(a: &[f64], b: &[f64]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y) * (x - y))
            .sum::<f64>()
            .sqrt()
    }
    fn norm(a: &[f64]) -> f64 {
        a.iter().map(|x| x * x).sum::<f64>().sqrt()
    }
    fn p0() -> Vec<f64> {
        vec![-1.6, 0.3, 0.4, 1.8, 1.9, -0.2, -0.3, -1.5]
    }

    #[test]
    fn paper_examples_limit_matches_long_exact_solution() {
        for (f, nullity) in [(fig4a(), 3), (fig5a(), 4)] {
            let pred = predict(&f, &p0());
            assert_eq!(pred.laplacian.nullity(), nullity);
            assert!(pred.failure.is_none(), "{:?}", pred.failure);
            let p_inf = pred.positions.clone().unwrap();
            let late = exact_solution(&f, &p0(), 200.0);
            assert!(
                dist(&p_inf, &late) < 1e-10 * norm(&p0()),
                "{}",
                dist(&p_inf, &late)
            );
            // The limit is an equilibrium: L_B p(inf) = 0.
            let lp = crate::assembly::bearing_laplacian(&f).matvec(&p_inf);
            assert!(norm(&lp) < 1e-12);
        }
        // Fig. 4(a) (persistent): the limit is bearing equivalent to the target; Fig. 5(a) is not.
        let e4: f64 = fig4a()
            .projected_edge_errors(&predict(&fig4a(), &p0()).positions.unwrap())
            .unwrap()
            .iter()
            .sum();
        let e5: f64 = fig5a()
            .projected_edge_errors(&predict(&fig5a(), &p0()).positions.unwrap())
            .unwrap()
            .iter()
            .sum();
        assert!(e4 < 1e-12 && e5 > 1e-2, "bearing errors {e4} {e5}");
    }

    #[test]
    fn prediction_agrees_with_long_rk4_runs_on_random_formations() {
        let mut rng = Lcg(21);
        let mut checked = [0usize; 2];
        for trial in 0..24 {
            let undirected = trial % 3 == 0;
            let f = random_formation(&mut rng, 4 + trial % 3, 2 + trial % 2, 0.55, undirected);
            let p0: Vec<f64> = (0..f.n() * f.d()).map(|_| 2.0 * rng.next()).collect();
            let pred = predict(&f, &p0);
            let Some(p_inf) = pred.positions.clone() else {
                continue;
            };
            // Run until the slowest mode has decayed by ~1e-10.
            let slowest = pred.min_real_part.map(|z| z.0).unwrap_or(1.0);
            if slowest < 0.5 {
                continue; // slow modes need long runs: the Python tests cover them
            }
            let t_end = 25.0 / slowest;
            let opts = SimOptions {
                rtol: 1e-9,
                record_every: Some(usize::MAX),
                record_positions: false,
                ..SimOptions::rk4(t_end, None)
            };
            let sim = run_to_end(&f, &p0, opts);
            let rel = dist(sim.state(), &p_inf) / norm(&p0);
            assert!(rel < 1e-8, "trial {trial}: rk4 vs prediction {rel:e}");
            checked[undirected as usize] += 1;
        }
        assert!(checked[0] >= 3 && checked[1] >= 3, "{checked:?}");
    }

    #[test]
    fn undirected_limit_is_the_orthogonal_projection() {
        let mut rng = Lcg(4);
        for _ in 0..5 {
            let f = random_formation(&mut rng, 5, 2, 0.6, true);
            let p0: Vec<f64> = (0..10).map(|_| rng.next()).collect();
            let pred = predict(&f, &p0);
            assert!((pred.semisimplicity.unwrap() - 1.0).abs() < 1e-10);
            let p_inf = pred.positions.unwrap();
            // Orthogonal projection: the residual p0 - p(inf) is orthogonal to Null(L_B) and
            // p(inf) lies in it; and the centroid is kept.
            let l = crate::analysis::csr_to_dense(&crate::assembly::bearing_laplacian(&f)).unwrap();
            let (_, null) = crate::rank::null_space(l.as_ref(), DEFAULT_RTOL).unwrap();
            for c in 0..null.ncols() {
                let dot: f64 = (0..10).map(|r| null[(r, c)] * (p0[r] - p_inf[r])).sum();
                assert!(dot.abs() < 1e-12);
            }
            let lp = crate::assembly::bearing_laplacian(&f).matvec(&p_inf);
            assert!(norm(&lp) < 1e-12);
            for a in 0..2 {
                let c0: f64 = (0..5).map(|i| p0[i * 2 + a]).sum();
                let c1: f64 = (0..5).map(|i| p_inf[i * 2 + a]).sum();
                assert!((c0 - c1).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn reports_a_defective_zero_eigenvalue() {
        // Found by a search over small grid formations: the zero eigenvalue of this L_B has a
        // Jordan chain (Null(L_B) ∩ Range(L_B) != {0}). Agent 0's out-bearings to 1 and 2 and
        // agent 1's to 2 and 3 make the chain; see the Python test for the explicit chain vector.
        let p = vec![2.0, 0.0, 1.0, 0.0, 0.0, 2.0, 2.0, 2.0];
        let f = Formation::new(p, 2, &[0, 1, 0, 2, 1, 2, 1, 3, 3, 0]).unwrap();
        let pred = predict(&f, &[0.0, 1.0, 0.0, -1.0, 0.0, 0.5, 1.0, 1.0]);
        match pred.failure {
            Some(FinalValueFailure::ZeroEigenvalueNotSemisimple { sigma_min, .. }) => {
                assert!(sigma_min < 1e-12)
            }
            ref other => panic!("expected a semisimplicity failure, got {other:?}"),
        }
        assert!(pred.positions.is_none());
        assert!(pred.failure.unwrap().describe().contains("not semisimple"));
    }

    #[test]
    fn reports_eigenvalues_with_negative_real_part() {
        // Search random directed triangles/quads in R^2 for one with an eigenvalue of negative
        // real part (they exist, cf. the notes on the paper's conjecture); the verdict must then
        // be the NegativeRealPart failure with that eigenvalue.
        let mut rng = Lcg(99);
        let mut found = false;
        for _ in 0..4000 {
            let f = random_formation(&mut rng, 4, 2, 0.5, false);
            let p0: Vec<f64> = (0..8).map(|_| rng.next()).collect();
            let pred = predict(&f, &p0);
            let l = crate::analysis::csr_to_dense(&crate::assembly::bearing_laplacian(&f)).unwrap();
            let min_re = l
                .eigenvalues()
                .unwrap()
                .iter()
                .map(|z| z.re)
                .fold(f64::INFINITY, f64::min);
            if min_re < -1e-6 {
                found = true;
                match pred.failure {
                    Some(FinalValueFailure::NegativeRealPart { re, .. }) => {
                        assert!((re - min_re).abs() < 1e-8)
                    }
                    ref other => panic!("expected NegativeRealPart, got {other:?}"),
                }
                break;
            }
        }
        assert!(
            found,
            "no counterexample to the conjecture found among 4000 random formations"
        );
    }

    #[test]
    fn rejects_bad_input() {
        let f = fig4a();
        assert!(final_formation(&f, &[0.0; 4], DEFAULT_RTOL, 1e-8, 1e-9).is_err());
        assert!(final_formation(&f, &square(), DEFAULT_RTOL, 0.0, 1e-9).is_err());
        assert!(final_formation(&f, &square(), DEFAULT_RTOL, 1e-8, f64::NAN).is_err());
    }
}
