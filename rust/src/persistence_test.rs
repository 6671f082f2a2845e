//! A persistence decision that does not compare two independently cut ranks.
//!
//! Cutting R_B and L_B at the same relative tolerance is unsound near a degeneracy: with
//! L_B = -T R~ (R~ = diag(P_gk) H̄, T sums each agent's out-edge rows), L_B's small singular
//! values are products of a small singular value of R~ and a small "angle" of T on range(R~),
//! so they scale like the square of R_B's (the directed triangle (0,0), (1,0), (2,1e-6) with
//! edges (0,1), (0,2), (1,2) has sigma(R_B) ~ 1e-7 but sigma(L_B) ~ 3e-13 sigma_max, and the
//! shared cut 1e-10 called it non-persistent; it is persistent exactly).
//!
//! The test here uses the structure instead. L_B x = 0 iff R~ x lies in
//! K = ker T ∩ ⊕_k range P_gk, and K is block-local: K = ⊕_i K_i with
//! K_i = {(w_k)_{k out of i} : w_k ⊥ g_k, sum_k w_k = 0}, the kernel of the d x r_i (d - 1)
//! matrix A_i = [B_k] (B_k an orthonormal basis of g_k^⊥). Hence
//! rank R_B - rank L_B = dim(range R~ ∩ K) = dim(range R_B ∩ Λ^{-1} K) (Λ = diag(|e_k| I_d),
//! R_B = Λ^{-1} R~), and
//! - every A_i of full row rank d·(out-degree ≥ 1 agents) with kappa = sum dim K_i = 0 decides
//!   persistence outright (each local rank is a well-conditioned d x r(d-1) SVD: its small
//!   singular values are angles between out-bearings, not their squares);
//! - otherwise the defect is the number of zero principal angles between range(R_B) (the left
//!   singular vectors of the dense SVD) and Λ^{-1} K: sines sigma((I - U U^T) Z). A computed
//!   range of R_B is off by at most (largest dropped + error bound) / smallest kept singular
//!   value of R_B (Wedin's sin theta theorem): sines at or below rtol count as zero, and the
//!   decision is ambiguous when a computed sine lies in the window [rtol / window, rtol x window]
//!   (the rule of every rank cut) or its interval of +- that allowance contains the cut.

use crate::error::{BearingError, Result};
use crate::formation::Formation;
use crate::rank::{RankDecision, VerifiedSvd};
use faer::Mat;
use rayon::prelude::*;

/// Per-agent structure of K_i.
#[derive(Debug, Clone)]
pub struct LocalDefects {
    /// kappa = sum_i dim K_i (the room in which L_B can lose rank relative to R_B).
    pub kappa: usize,
    /// Smallest ratio sigma_kept / sigma_max(A_i) over all agents (1 when no agent has edges):
    /// how close the nearest agent is to collinear out-bearings.
    pub smallest_kept_ratio: f64,
    /// The agent attaining `smallest_kept_ratio`.
    pub tightest_agent: Option<usize>,
    /// Smallest kept singular value of any A_i (absolute; +inf when no agent has edges): on
    /// ⊕ range P_gk, dist(y, K) <= ||T y|| / smallest_kept.
    pub smallest_kept: f64,
    /// Agents with a singular value of A_i within the ambiguity window of the local cut.
    pub ambiguous_agents: Vec<usize>,
    /// Basis of K (when requested): each column a list of (edge, w_k) with w_k ⊥ g_k.
    pub basis: Vec<Vec<(usize, Vec<f64>)>>,
}

/// Orthonormal basis of g^⊥ (d x (d - 1), columns 1.. of the Householder reflector sending g to
/// a multiple of e_1); `g` is a unit vector.
fn complement_basis(g: &[f64]) -> Vec<Vec<f64>> {
    let d = g.len();
    // v = g + sign(g_0) e_0; H = I - 2 v v^T / v^T v; columns 1..d of H are orthonormal and ⊥ g.
    let mut v = g.to_vec();
    let sign = if g[0] >= 0.0 { 1.0 } else { -1.0 };
    v[0] += sign;
    let vv: f64 = v.iter().map(|x| x * x).sum();
    (1..d)
        .map(|c| {
            (0..d)
                .map(|r| {
                    let identity = if r == c { 1.0 } else { 0.0 };
                    identity - 2.0 * v[r] * v[c] / vv
                })
                .collect()
        })
        .collect()
}

/// The local structure K_i of every agent, rank decisions at `rtol` (relative to sigma_max(A_i))
/// with ambiguity `window`.
pub fn local_defects(f: &Formation, rtol: f64, window: f64, with_basis: bool) -> LocalDefects {
    let d = f.d();
    struct Agent {
        dim: usize,
        ratio: f64,
        kept: f64,
        ambiguous: bool,
        basis: Vec<Vec<(usize, Vec<f64>)>>,
    }
    let agents: Vec<Agent> = (0..f.n())
        .into_par_iter()
        .map(|i| {
            let out = f.out_edges(i);
            let q = out.len() * (d - 1);
            if out.is_empty() {
                return Agent {
                    dim: 0,
                    ratio: 1.0,
                    kept: f64::INFINITY,
                    ambiguous: false,
                    basis: vec![],
                };
            }
            let blocks: Vec<Vec<Vec<f64>>> = out
                .iter()
                .map(|&k| complement_basis(f.bearing(k)))
                .collect();
            let a = Mat::from_fn(d, q, |r, c| blocks[c / (d - 1)][c % (d - 1)][r]);
            let Ok(svd) = a.svd() else {
                // A d x q SVD that does not converge: treat the agent as undecided.
                return Agent {
                    dim: 0,
                    ratio: 0.0,
                    kept: 0.0,
                    ambiguous: true,
                    basis: vec![],
                };
            };
            let s: Vec<f64> = svd.S().column_vector().iter().copied().collect();
            let smax = s.first().copied().unwrap_or(0.0);
            let cut = rtol * smax;
            let rank = s.iter().filter(|&&x| x > cut).count();
            let ambiguous = s.iter().any(|&x| x > cut / window && x < cut * window);
            let ratio = if rank == 0 { 0.0 } else { s[rank - 1] / smax };
            let dim = q - rank;
            let basis = if with_basis {
                let v = svd.V();
                (rank..q)
                    .map(|c| {
                        out.iter()
                            .enumerate()
                            .map(|(t, &k)| {
                                let w: Vec<f64> = (0..d)
                                    .map(|r| {
                                        (0..d - 1)
                                            .map(|b| blocks[t][b][r] * v[(t * (d - 1) + b, c)])
                                            .sum()
                                    })
                                    .collect();
                                (k, w)
                            })
                            .collect()
                    })
                    .collect()
            } else {
                vec![]
            };
            Agent {
                dim,
                ratio,
                kept: if rank == 0 { 0.0 } else { s[rank - 1] },
                ambiguous,
                basis,
            }
        })
        .collect();
    let (mut smallest, mut tightest) = (1.0f64, None);
    for (i, a) in agents.iter().enumerate() {
        if f.out_degree(i) > 0 && a.ratio < smallest {
            smallest = a.ratio;
            tightest = Some(i);
        }
    }
    LocalDefects {
        kappa: agents.iter().map(|a| a.dim).sum(),
        smallest_kept_ratio: smallest,
        tightest_agent: tightest,
        smallest_kept: agents.iter().map(|a| a.kept).fold(f64::INFINITY, f64::min),
        ambiguous_agents: agents
            .iter()
            .enumerate()
            .filter(|x| x.1.ambiguous)
            .map(|x| x.0)
            .collect(),
        basis: agents.into_iter().flat_map(|a| a.basis).collect(),
    }
}

/// The evidence of a structural persistence decision.
#[derive(Debug, Clone)]
pub struct PersistenceTest {
    /// rank R_B - rank L_B.
    pub defect: usize,
    pub ambiguous: bool,
    pub kappa: usize,
    /// Sines of the principal angles between range(R_B) and Λ^{-1} K, ascending (empty when
    /// kappa = 0).
    pub sines: Vec<f64>,
    /// Sines at or below this (rtol) count as zero angles (intersections).
    pub cut: f64,
    /// The range's accuracy allowance (largest dropped + error bound) / smallest kept of R_B.
    pub allowance: f64,
    /// Null(L_B) \ Null(R_B) directions (dn x defect, orthonormal to Null(R_B) not enforced).
    pub extra_null_vectors: Mat<f64>,
    pub note: String,
}

/// The dense structural test: `rigidity` is the rank decision of c R_B and `svd` its verified
/// SVD (c > 0 any scale: ranges and ratios do not depend on it).
pub fn dense_persistence_test(
    f: &Formation,
    rigidity: &RankDecision,
    svd: Option<&VerifiedSvd>,
    rtol: f64,
    window: f64,
) -> Result<PersistenceTest> {
    let (d, n, m) = (f.d(), f.n(), f.m());
    let local = local_defects(f, rtol, window, true);
    let mut note = format!(
        "persistence from the local structure L_B = -T R~: kappa = sum_i dim K_i = {}",
        local.kappa
    );
    if let Some(i) = local.tightest_agent {
        note.push_str(&format!(
            "; nearest local degeneracy: agent {i}, smallest kept singular value of A_i = {:.3e} sigma_max(A_i)",
            local.smallest_kept_ratio
        ));
    }
    let mut ambiguous = !local.ambiguous_agents.is_empty();
    if ambiguous {
        note.push_str(&format!(
            "; local rank of A_i within {window}x of its cut at agent(s) {:?}",
            &local.ambiguous_agents[..local.ambiguous_agents.len().min(5)]
        ));
    }
    let rank = rigidity.rank;
    if local.kappa == 0 || rank == 0 {
        return Ok(PersistenceTest {
            defect: 0,
            ambiguous,
            kappa: local.kappa,
            sines: vec![],
            cut: 0.0,
            allowance: 0.0,
            extra_null_vectors: Mat::zeros(d * n, 0),
            note: note + "; no intersection of range(R_B) with K is possible",
        });
    }
    let svd =
        svd.ok_or_else(|| BearingError::numerical("persistence test needs the SVD of R_B"))?;
    let rows = d * m;
    // Z' = Λ^{-1} Z, orthonormalized.
    let lengths = f.edge_lengths();
    let kappa = local.basis.len();
    let mut z = Mat::<f64>::zeros(rows, kappa);
    for (c, col) in local.basis.iter().enumerate() {
        for (k, w) in col {
            for a in 0..d {
                z[(k * d + a, c)] = w[a] / lengths[*k];
            }
        }
    }
    // Interruptible (`crate::offload`): kappa can reach dn, then these are minutes-long calls.
    let flops = crate::offload::svd_flops(rows, kappa);
    let z = crate::offload::dense(flops, z.as_ref(), |z| Ok(z.qr().compute_thin_Q()))?;
    let u = svd.u.subcols(0, rank);
    let utz = u.transpose() * &z;
    let w = &z - u * &utz;
    let wsvd = crate::offload::dense(flops, w.as_ref(), |w| {
        w.thin_svd()
            .map_err(|e| BearingError::numerical(format!("SVD of the angle matrix failed: {e:?}")))
    })?;
    let mut sines: Vec<f64> = wsvd.S().column_vector().iter().copied().collect();
    let right = wsvd.V();
    // faer: nonincreasing; ascending order with their vectors.
    let order: Vec<usize> = (0..sines.len()).rev().collect();
    sines = order.iter().map(|&j| sines[j]).collect();
    let kept = rigidity.smallest_kept.unwrap_or(0.0);
    let allowance = if kept > 0.0 {
        (rigidity.largest_dropped.unwrap_or(0.0) + rigidity.error_bound.unwrap_or(0.0)) / kept
            + 64.0 * f64::EPSILON * (rows as f64).sqrt()
    } else {
        f64::INFINITY
    };
    // A sine is zero at tolerance rtol like a singular value at the cut, and flagged like one
    // when the computed value lies in the window [rtol / window, rtol * window]; each computed
    // sine is within `allowance` of the true one, so it is also ambiguous when
    // [s - allowance, s + allowance] contains the cut (the true sine may lie on either side).
    let cut = rtol;
    let defect = sines.iter().filter(|&&s| s <= cut).count();
    let near = sines.iter().any(|&s| {
        (s > cut / window && s < cut * window)
            || ((s - allowance).max(0.0) <= cut && s + allowance > cut)
    });
    if near {
        ambiguous = true;
    }
    note.push_str(&format!(
        "; sines of the principal angles between range(R_B) and K: smallest {:.3e} (cut rtol = {cut:.1e}, each sine within {allowance:.3e}, the accuracy of the computed range of R_B){}; rank L_B = rank R_B - {defect}",
        sines.first().copied().unwrap_or(1.0),
        if near { ", one within the ambiguity window" } else { "" }
    ));
    // Preimages x = R_B^+ z of the intersection directions z.
    let vr = svd.v.subcols(0, rank);
    let mut extra = Mat::<f64>::zeros(d * n, defect);
    for (t, &j) in order.iter().take(defect).enumerate() {
        crate::interrupt::check()?; // O(rank dn) per direction, sequential
        let zc = &z * right.col(j);
        let coeff = u.transpose() * &zc;
        let mut x = Mat::<f64>::zeros(d * n, 1);
        for r in 0..rank {
            let scale = coeff[r] / svd.singular_values[r];
            for row in 0..d * n {
                x[(row, 0)] += vr[(row, r)] * scale;
            }
        }
        let norm = x.col(0).norm_l2();
        for row in 0..d * n {
            extra[(row, t)] = if norm > 0.0 { x[(row, 0)] / norm } else { 0.0 };
        }
    }
    Ok(PersistenceTest {
        defect,
        ambiguous,
        kappa: local.kappa,
        sines,
        cut,
        allowance,
        extra_null_vectors: extra,
        note,
    })
}

/// Orthonormal basis of span[a, b] (a orthonormal already, b's columns in general position).
pub fn join_bases(a: &Mat<f64>, b: &Mat<f64>) -> Mat<f64> {
    if b.ncols() == 0 {
        return a.clone();
    }
    let rows = a.nrows();
    let joined = Mat::from_fn(rows, a.ncols() + b.ncols(), |r, c| {
        if c < a.ncols() {
            a[(r, c)]
        } else {
            b[(r, c - a.ncols())]
        }
    });
    joined.qr().compute_thin_Q()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::analyze_dense;
    use crate::rank::DEFAULT_RTOL;

    #[test]
    fn complement_basis_is_orthonormal_and_orthogonal_to_g() {
        for g in [
            vec![1.0, 0.0],
            vec![-0.6, 0.8],
            vec![0.0, 0.0, 1.0],
            vec![-1.0 / 3f64.sqrt(); 3],
        ] {
            let b = complement_basis(&g);
            for x in &b {
                let dot: f64 = x.iter().zip(&g).map(|(a, c)| a * c).sum();
                assert!(dot.abs() < 1e-15);
                for y in &b {
                    let xy: f64 = x.iter().zip(y).map(|(a, c)| a * c).sum();
                    let expect = if std::ptr::eq(x, y) { 1.0 } else { 0.0 };
                    assert!((xy - expect).abs() < 1e-15);
                }
            }
        }
    }

    #[test]
    fn kappa_counts_out_degree_three_in_the_plane() {
        // Agent 0 with three out-edges in R^2: A_0 is 2 x 3, kappa = 1.
        let p = vec![0.0, 0.0, 1.0, 0.0, 0.0, 1.0, -1.0, -1.0];
        let f = Formation::new(p, 2, &[0, 1, 0, 2, 0, 3]).unwrap();
        let l = local_defects(&f, DEFAULT_RTOL, 100.0, true);
        assert_eq!(l.kappa, 1);
        assert!(l.ambiguous_agents.is_empty());
        // The kernel vector: w_k ⊥ g_k, sum w_k = 0.
        let col = &l.basis[0];
        let mut sum = [0.0, 0.0];
        for (k, w) in col {
            let g = f.bearing(*k);
            assert!((g[0] * w[0] + g[1] * w[1]).abs() < 1e-14);
            sum[0] += w[0];
            sum[1] += w[1];
        }
        assert!(sum[0].abs() < 1e-14 && sum[1].abs() < 1e-14);
    }

    fn verdict(p: &[f64], edges: &[i64]) -> (bool, bool, usize, usize) {
        let f = Formation::new(p.to_vec(), 2, edges).unwrap();
        let a = analyze_dense(&f, DEFAULT_RTOL).unwrap();
        (
            a.persistent.unwrap(),
            a.ambiguous,
            a.rigidity.rank(),
            a.laplacian.as_ref().unwrap().rank(),
        )
    }

    /// Issue 14 reproducers (exactly persistent, by `exact::certify`): nearly collinear
    /// out-bearings made the shared cut report rank L_B = rank R_B - 1.
    #[test]
    fn nearly_collinear_triangle_and_chain_are_persistent() {
        let tri = verdict(&[0.0, 0.0, 1.0, 0.0, 2.0, 1e-6], &[0, 1, 0, 2, 1, 2]);
        assert_eq!(tri, (true, false, 3, 3));
        let chain = verdict(
            &[0.0, 0.0, 1.0, 1e-6, 2.0, 0.0, 3.0, 1e-6],
            &[0, 1, 0, 2, 1, 2, 1, 3, 2, 3],
        );
        assert_eq!(chain, (true, false, 5, 5));
        for squeeze in [1e-4, 1e-6, 1e-7] {
            let v = verdict(&[0.0, 0.0, 1.0, 0.0, 2.0, squeeze], &[0, 1, 0, 2, 1, 2]);
            assert!(v.0 && !v.1, "{squeeze}: {v:?}");
        }
        // At 1e-8 R_B's own smallest kept singular value is within the window of its cut:
        // right (persistent) and flagged.
        let v = verdict(&[0.0, 0.0, 1.0, 0.0, 2.0, 1e-8], &[0, 1, 0, 2, 1, 2]);
        assert!(v.0 && v.1, "{v:?}");
    }

    #[test]
    fn paper_non_persistent_examples_keep_their_defect() {
        const SQUARE: [f64; 8] = [-1.0, 1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0];
        // Fig. 5(a): rank R_B 5, rank L_B 4.
        assert_eq!(
            verdict(&SQUARE, &[0, 3, 1, 0, 1, 2, 2, 3, 1, 3]),
            (false, false, 5, 4)
        );
        // Fig. 5(a) squeezed in one axis by 1e-6: still non-persistent (exact arithmetic agrees:
        // agent 1's three out-edges keep their kernel and its image stays in range R_B).
        let squeezed: Vec<f64> = SQUARE
            .iter()
            .enumerate()
            .map(|(i, &x)| if i % 2 == 1 { x * 1e-3 } else { x })
            .collect();
        let v = verdict(&squeezed, &[0, 3, 1, 0, 1, 2, 2, 3, 1, 3]);
        assert!(v.1 || (!v.0 && v.3 == 4), "{v:?}");
    }
}
