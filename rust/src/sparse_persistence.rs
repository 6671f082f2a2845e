//! A sparse form of the angle test of `persistence_test`: certifies that a rank drop of L_B
//! counted by the sparse path is a genuine intersection of range(R_B) with the local kernels K,
//! not a product of two small factors.
//!
//! With L_B = -T R~ (R~ = diag(P_gk) H̄, rows y_k = P_gk (x_i - x_j) in range P_gk) and
//! V = ⊕_k range P_gk, T restricted to V is, agent by agent, the d x r_i (d - 1) matrix A_i of
//! `persistence_test` in the orthonormal coordinates B_k. Writing y in V as B c, with A_i's
//! singular values s_j and right vectors v_j, ||A_i c||^2 = sum_j s_j^2 (v_j . c)^2, so the part
//! of c off the computed kernel (the v_j with kept s_j) satisfies
//!
//!   dist(y, K) <= ||T y|| / s_kept,   s_kept = min_i (smallest kept singular value of A_i).
//!
//! Take the nullity(L_B) smallest right singular vectors Z of L_B (shift-invert subspace
//! iteration on one factorization of L_B^T L_B + mu I, `small_singular`), and of span Z the
//! delta = rank R_B - rank L_B directions Z' on which R~ is largest (the SVD of R~ Z). For every
//! unit x in span Z', with y = R~ x,
//!
//!   sin angle(y, K) = dist(y, K) / ||y|| <= ||L_B Z'||_2 / (s_kept sigma_min(R~ Z')),
//!
//! so range(R~) contains a delta-dimensional subspace within that angle of K, and by the minimax
//! characterization the delta smallest principal angles between range(R~) and K are at most it.
//! Mapped to the dense path's metric (range(R_B) = Λ^{-1} range(R~) against Λ^{-1} K,
//! Λ = diag(|e_k| I_d)) a sine grows by at most cond(Λ) = max |e_k| / min |e_k|; the returned
//! bound includes that factor, so it bounds the sines `dense_persistence_test` would compute.
//! When it is below rtol / window the delta directions are zero angles at tolerance rtol (the
//! dense test's cut) and the count's rank drop is decided. The products rounding adds to
//! ||L_B Z'|| and sigma_min(R~ Z') are covered by `small_singular::ROUNDING_ALLOWANCE` times a
//! bound on the norm of the matrix.
//!
//! The test needs only one factorization (of L_B's Gram) and a dn x (nullity + oversampling)
//! block; it is limited to nullity(L_B) <= `small_singular::MAX_REFINED`.

use crate::assembly::{bearing_laplacian, rigidity_matrix};
use crate::error::Result;
use crate::formation::Formation;
use crate::inertia::InertiaCounter;
use crate::small_singular::{
    apply, frobenius, smallest_right_singular, SmallSingular, MAX_REFINED, ROUNDING_ALLOWANCE,
};
use crate::sparse_analysis::{gram_lower, SHIFT_PERTURBATIONS};
use faer::Mat;
use std::cell::Cell;

/// The evidence of a certified (or not) rank drop of L_B.
#[derive(Debug, Clone)]
pub struct DefectCertificate {
    /// delta = rank R_B - rank L_B, the number of directions tested.
    pub defect: usize,
    /// Upper bound on the delta smallest sines of the principal angles between range(R_B) and
    /// Λ^{-1} K (the dense test's quantity); +inf when it could not be computed.
    pub sine_bound: f64,
    /// ||L_B Z'||_F + allowance, sigma_min(R~ Z') - allowance, s_kept, cond(Λ).
    pub laplacian_residual: f64,
    pub sigma_min: f64,
    pub smallest_kept: f64,
    pub length_ratio: f64,
    /// Subspace iterations made.
    pub iterations: usize,
}

impl DefectCertificate {
    /// Whether the bound decides the delta directions as zero angles at `rtol` outside the
    /// ambiguity window.
    pub fn decides(&self, rtol: f64, window: f64) -> bool {
        self.sine_bound <= rtol / window
    }

    pub fn note(&self) -> String {
        format!(
            "the {} extra null direction(s) of L_B are intersections of range(R_B) with K (sparse angle test): \
             sines of their principal angles <= {:.2e} = ||L_B Z'|| {:.2e} / (s_kept(A_i) {:.2e} x sigma_min(R~ Z') {:.2e}) \
             x cond(Λ) {:.3}, after {} subspace iteration(s)",
            self.defect,
            self.sine_bound,
            self.laplacian_residual,
            self.smallest_kept,
            self.sigma_min,
            self.length_ratio,
            self.iterations
        )
    }
}

/// The sparse angle test for a counted rank drop `defect` = rank R_B - rank L_B with
/// `nullity` = dn - rank L_B; `cut` is L_B's cut (singular-value units, its decision's
/// tolerance), `sigma_max` L_B's largest singular value, `smallest_kept` the
/// `LocalDefects::smallest_kept`, `target` the sine bound that decides (rtol / window: the
/// iteration stops once reached). `Ok(Err(reason))` when the test does not apply.
pub fn certify_defect(
    f: &Formation,
    defect: usize,
    nullity: usize,
    cut: f64,
    sigma_max: f64,
    smallest_kept: f64,
    target: f64,
) -> Result<std::result::Result<DefectCertificate, String>> {
    let dn = f.d() * f.n();
    if defect == 0 || nullity < defect || nullity >= dn {
        return Ok(Err(format!(
            "nothing to test (defect {defect}, nullity {nullity})"
        )));
    }
    if nullity > MAX_REFINED {
        return Ok(Err(format!(
            "L_B has {nullity} small singular values (the sparse angle test is limited to {MAX_REFINED})"
        )));
    }
    if !(smallest_kept.is_finite() && smallest_kept > 0.0 && cut > 0.0 && cut.is_finite()) {
        return Ok(Err("no local kernel scale or cut".into()));
    }
    let laplacian = bearing_laplacian(f);
    let mut r_tilde = rigidity_matrix(f);
    // R~ = Λ R_B: block row k times |e_k|.
    let lengths = f.edge_lengths();
    let d = f.d();
    for row in 0..r_tilde.nrows {
        let scale = lengths[row / d];
        for t in r_tilde.indptr[row]..r_tilde.indptr[row + 1] {
            r_tilde.data[t] *= scale;
        }
    }
    let (lmin, lmax) = lengths
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(a, b), &l| (a.min(l), b.max(l)));
    let length_ratio = lmax / lmin;
    // ||R~||_2 <= ||H̄||_2 <= sqrt(2 max degree) (P_gk are orthogonal projections).
    let mut degree = vec![0usize; f.n()];
    for e in f.edges() {
        degree[e[0]] += 1;
        degree[e[1]] += 1;
    }
    let r_norm = (2.0 * degree.iter().copied().max().unwrap_or(0) as f64).sqrt();
    let gram = match gram_lower(&laplacian).and_then(InertiaCounter::new) {
        Ok(c) => c,
        Err(e) => return Ok(Err(format!("no Gram factorization of L_B: {e}"))),
    };
    let mu = cut * cut;
    let mut factor = None;
    for p in SHIFT_PERTURBATIONS {
        if let Ok(fa) = gram.factor(-mu * p) {
            factor = Some(fa);
            break;
        }
    }
    let Some(factor) = factor else {
        return Ok(Err("no shifted factorization of L_B^T L_B succeeded".into()));
    };
    let inverse = |x: &mut Mat<f64>| -> Result<()> { factor.solve_in_place(x.as_mut()) };
    let evaluate = |r: &SmallSingular| -> Option<DefectCertificate> {
        let z = &r.vectors;
        let y = apply(&r_tilde, z, false);
        let svd = y.thin_svd().ok()?;
        let w = svd.V();
        let s = svd.S().column_vector();
        if s.nrows() < defect {
            return None;
        }
        let sigma_min = s[defect - 1] - ROUNDING_ALLOWANCE * r_norm;
        let z_prime = z * w.subcols(0, defect);
        let residual =
            frobenius(&apply(&laplacian, &z_prime, false)) + ROUNDING_ALLOWANCE * sigma_max;
        let sine_bound = if sigma_min > 0.0 {
            residual / (smallest_kept * sigma_min) * length_ratio
        } else {
            f64::INFINITY
        };
        Some(DefectCertificate {
            defect,
            sine_bound,
            laplacian_residual: residual,
            sigma_min,
            smallest_kept,
            length_ratio,
            iterations: r.iterations,
        })
    };
    let best = Cell::new(None::<DefectCertificate>);
    let refined = smallest_right_singular(
        &laplacian,
        nullity,
        (nullity / 2).clamp(4, 16),
        &inverse,
        &|r| match evaluate(r) {
            Some(c) => {
                let done = c.sine_bound <= target;
                let keep = best.take();
                best.set(Some(match keep {
                    Some(b) if b.sine_bound <= c.sine_bound => b,
                    _ => c,
                }));
                done
            }
            None => false,
        },
    );
    if let Err(e) = refined {
        return Ok(Err(format!("subspace iteration failed: {e}")));
    }
    crate::interrupt::check()?;
    Ok(best
        .take()
        .ok_or_else(|| "the bounds could not be computed".to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::persistence_test::local_defects;
    use crate::rank::DEFAULT_RTOL;

    /// L_B x = -T R~ x (the identity the bound rests on), on a random digraph.
    #[test]
    fn laplacian_is_minus_t_times_r_tilde() {
        let mut rng = crate::rng::SplitMix64::new(7);
        let (n, d) = (7, 3);
        let p: Vec<f64> = (0..n * d)
            .map(|_| (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
            .collect();
        let edges: Vec<i64> = vec![0, 1, 0, 2, 1, 2, 1, 3, 2, 4, 3, 5, 4, 6, 5, 6, 6, 0, 3, 0];
        let f = Formation::new(p, d, &edges).unwrap();
        let x: Vec<f64> = (0..n * d).map(|i| (i as f64 * 0.37).sin()).collect();
        let lx = bearing_laplacian(&f).matvec(&x);
        let rx = rigidity_matrix(&f).matvec(&x);
        let mut t_rx = vec![0.0; n * d];
        for (k, e) in f.edges().iter().enumerate() {
            for a in 0..d {
                t_rx[e[0] * d + a] += f.edge_lengths()[k] * rx[k * d + a];
            }
        }
        for (a, b) in lx.iter().zip(&t_rx) {
            assert!((a + b).abs() < 1e-12, "{a} vs {b}");
        }
    }

    /// Fig. 5(a) of the paper (rank R_B 5, rank L_B 4: a genuine intersection) is certified
    /// with a sine bound near rounding; the persistent near-degenerate triangle has no drop to
    /// certify.
    #[test]
    fn certifies_the_paper_non_persistent_square() {
        let p = vec![-1.0, 1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0];
        let f = Formation::new(p, 2, &[0, 3, 1, 0, 1, 2, 2, 3, 1, 3]).unwrap();
        let local = local_defects(&f, DEFAULT_RTOL, 100.0, false);
        let sigma_max = 4.0;
        let c = certify_defect(
            &f,
            1,
            4,
            1e-10 * sigma_max,
            sigma_max,
            local.smallest_kept,
            1e-12,
        )
        .unwrap()
        .unwrap();
        assert!(c.sine_bound < 1e-11, "{c:?}");
        assert!(c.decides(DEFAULT_RTOL, 100.0));
        // A claimed drop of 2 cannot be certified: R~ is injective on at most one extra direction.
        let c = certify_defect(
            &f,
            2,
            5,
            1e-10 * sigma_max,
            sigma_max,
            local.smallest_kept,
            1e-12,
        )
        .unwrap()
        .unwrap();
        assert!(!c.decides(DEFAULT_RTOL, 100.0), "{c:?}");
    }

    /// The issue-14 triangle (exactly persistent): if a count dropped L_B's rank there, the
    /// test would not certify it (its small L_B singular value is a product, not a zero angle).
    #[test]
    fn does_not_certify_a_product_of_small_factors() {
        let f =
            Formation::new(vec![0.0, 0.0, 1.0, 0.0, 2.0, 1e-6], 2, &[0, 1, 0, 2, 1, 2]).unwrap();
        let local = local_defects(&f, DEFAULT_RTOL, 100.0, false);
        // rank R_B 3, dn 6; a wrong count says rank L_B 2 (nullity 4).
        let sigma_max = 3.0;
        let out = certify_defect(
            &f,
            1,
            4,
            1e-10 * sigma_max,
            sigma_max,
            local.smallest_kept,
            1e-12,
        )
        .unwrap();
        if let Ok(c) = out {
            assert!(!c.decides(DEFAULT_RTOL, 100.0), "{c:?}");
        }
    }
}
