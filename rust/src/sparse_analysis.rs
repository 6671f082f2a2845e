//! Rigidity and persistence verdicts without any dense dn x dn matrix (for n up to ~10^5 in R^3).
//!
//! Two symmetric positive semidefinite sparse Gram matrices carry both verdicts:
//! - M = R~^T R~ = H̄^T diag(P_k) H̄ (R~ = diag(P_k) H̄ = diag(|e_k|) R_B), the symmetric bearing
//!   Laplacian of the underlying graph: Null(M) = Null(R_B), so the formation is infinitesimally
//!   rigid iff nullity(M) = d + 1 (Theorem 2);
//! - S = L_B^T D^+ L_B, D = blockdiag(D_i), D_i = sum_{k in out(i)} P_k the diagonal blocks of L_B.
//!   Row block i of L_B lies in range(D_i), so Null(S) = Null(D^{+1/2} L_B) = Null(L_B): the
//!   formation is persistent iff nullity(S) = nullity(M) (Definition 3, Theorem 3).
//!   S is assembled as the sum over agents of the local Grams l_i^T D_i^+ l_i (l_i = [D_i, -P_k..]
//!   on agents {i} ∪ heads), never as a product of sparse matrices. Equivalently
//!   S = R~^T (I - P_W) R~ with W = ker T ∩ ⊕ range P_k the block-local space of the issue's
//!   persistence analysis (T sums edge rows into their tail agent, L_B = -T R~): for y in ⊕ range P_k,
//!   ||(I - P_W) y||^2 = (T y)^T D^+ (T y). Its eigenvalues are those of the rectangular
//!   D^{+1/2} L_B squared, the same precision as M's, no worse.
//!
//! Nullities come from shift-invert block Lanczos: A + tau I (tau = the cut) is positive definite,
//! factored once by faer's supernodal sparse Cholesky with an AMD ordering; the exact trivial null
//! vectors span{1 ⊗ I_d, p} are deflated with the dense projector I - K K^T (K is dn x (d + 1));
//! the largest eigenvalues theta = 1 / (lambda + tau) of the deflated inverse give the smallest
//! eigenvalues lambda of A with residual bounds. The block size doubles until the number of
//! eigenvalues below the cut is smaller than the block, so multiple null vectors are all counted
//! (up to [`MAX_EXTRA_NULLITY`]). Each decision is a [`SpectralDecision`] with the values around the
//! cut, the gap and an ambiguity flag, like the dense path's `RankDecision`.

use crate::analysis::trivial_motions;
use crate::error::{BearingError, Result};
use crate::formation::Formation;
use crate::kernels::projection_into;
use crate::rank::{SpectralDecision, AMBIGUITY_FACTOR};
use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Mat, Side};
use rayon::prelude::*;

/// Default cut on normalized eigenvalues lambda / lambda_max of the Gram matrices (a singular
/// value cut of 1e-5 * sigma_max): 5 orders above their ~1e-15 rounding floor.
pub const SPARSE_DEFAULT_RTOL: f64 = 1e-10;
/// Smallest accepted cut: below it the Cholesky rounding floor makes the count meaningless.
pub const SPARSE_MIN_RTOL: f64 = 1e-13;
/// Largest number of non-trivial null vectors the Lanczos count resolves (block size cap).
pub const MAX_EXTRA_NULLITY: usize = 256;
/// Normalized eigenvalues reported beyond the null ones (the smallest kept ones).
const REPORTED_KEPT: usize = 3;
/// Relative cut for the local pseudo-inverse D_i^+ (collinear out-bearings make D_i singular).
const LOCAL_RTOL: f64 = 1e-10;

/// Symmetric sparse matrix with a d x d block pattern: full block rows for matvecs, and the
/// lower triangle in CSC form for the Cholesky.
pub struct BlockSymmetric {
    pub dim: usize,
    d: usize,
    /// Neighbour agents of each agent (including itself), sorted.
    nbr_ptr: Vec<usize>,
    nbr: Vec<usize>,
    /// Block (row agent nbr[t], column agent c) stored at t, row-major d x d.
    blocks: Vec<f64>,
}

impl BlockSymmetric {
    /// y = A x, parallel over block rows (A is symmetric, so block columns serve as rows).
    pub fn matvec(&self, x: &[f64]) -> Vec<f64> {
        let d = self.d;
        let mut y = vec![0.0; self.dim];
        y.par_chunks_mut(d).enumerate().for_each(|(c, yc)| {
            for t in self.nbr_ptr[c]..self.nbr_ptr[c + 1] {
                let r = self.nbr[t];
                let blk = &self.blocks[t * d * d..(t + 1) * d * d];
                // Block stored is A[r, c]; A[c, r] = A[r, c]^T.
                for a in 0..d {
                    let mut s = 0.0;
                    for b in 0..d {
                        s += blk[b * d + a] * x[r * d + b];
                    }
                    yc[a] += s;
                }
            }
        });
        y
    }

    /// Lower triangle (row >= col) as CSC arrays, with `shift` added to the diagonal.
    fn lower_csc(&self, shift: f64) -> (Vec<usize>, Vec<usize>, Vec<f64>) {
        let d = self.d;
        let n = self.dim / d;
        let mut col_ptr = Vec::with_capacity(self.dim + 1);
        col_ptr.push(0usize);
        let mut row_idx = Vec::new();
        let mut vals = Vec::new();
        for c in 0..n {
            for b in 0..d {
                for t in self.nbr_ptr[c]..self.nbr_ptr[c + 1] {
                    let r = self.nbr[t];
                    if r < c {
                        continue;
                    }
                    let blk = &self.blocks[t * d * d..(t + 1) * d * d];
                    for a in 0..d {
                        if r == c && a < b {
                            continue;
                        }
                        row_idx.push(r * d + a);
                        let v = blk[a * d + b] + if r == c && a == b { shift } else { 0.0 };
                        vals.push(v);
                    }
                }
                col_ptr.push(row_idx.len());
            }
        }
        (col_ptr, row_idx, vals)
    }

    pub fn nnz_blocks(&self) -> usize {
        self.nbr.len()
    }
}

/// Assembles sum over stars of local symmetric matrices. `star(i)` returns the local agents and
/// the local (d * len)^2 row-major matrix of agent i's star; `clique` says whether all pairs of
/// local agents couple (S) or only the centre with each other agent (M).
fn assemble<F>(n: usize, d: usize, stars_agents: &(dyn Fn(usize) -> Vec<usize> + Sync), clique: bool, local: F) -> BlockSymmetric
where
    F: Fn(usize) -> Vec<f64> + Sync,
{
    let mut lists: Vec<Vec<usize>> = (0..n).map(|i| vec![i]).collect();
    for i in 0..n {
        let ag = stars_agents(i);
        for (s, &a) in ag.iter().enumerate() {
            for (t, &b) in ag.iter().enumerate() {
                if s != t && (clique || s == 0 || t == 0) {
                    lists[b].push(a);
                }
            }
        }
    }
    let mut nbr_ptr = Vec::with_capacity(n + 1);
    nbr_ptr.push(0);
    let mut nbr = Vec::new();
    for l in lists.iter_mut() {
        l.sort_unstable();
        l.dedup();
        nbr.extend_from_slice(l);
        nbr_ptr.push(nbr.len());
    }
    drop(lists);
    let mut blocks = vec![0.0; nbr.len() * d * d];
    // Local matrices in parallel chunks, scattered serially (stars overlap).
    let chunk = 2048;
    for start in (0..n).step_by(chunk) {
        let end = (start + chunk).min(n);
        let locals: Vec<(Vec<usize>, Vec<f64>)> =
            (start..end).into_par_iter().map(|i| (stars_agents(i), local(i))).collect();
        for (ag, loc) in locals {
            let w = d * ag.len();
            for (s, &a) in ag.iter().enumerate() {
                for (t, &b) in ag.iter().enumerate() {
                    if !(clique || s == 0 || t == 0 || s == t) {
                        continue;
                    }
                    // Block (row a, column b) goes to column b's list at row a.
                    let list = &nbr[nbr_ptr[b]..nbr_ptr[b + 1]];
                    let pos = nbr_ptr[b] + list.binary_search(&a).expect("pattern covers the star");
                    let blk = &mut blocks[pos * d * d..(pos + 1) * d * d];
                    for x in 0..d {
                        for y in 0..d {
                            blk[x * d + y] += loc[(s * d + x) * w + t * d + y];
                        }
                    }
                }
            }
        }
    }
    BlockSymmetric { dim: n * d, d, nbr_ptr, nbr, blocks }
}

fn star_agents(f: &Formation, i: usize) -> Vec<usize> {
    let mut ag = vec![i];
    ag.extend(f.out_edges(i).iter().map(|&k| f.edges()[k][1]));
    ag
}

fn edge_projection(f: &Formation, k: usize) -> Vec<f64> {
    let d = f.d();
    let mut p = vec![0.0; d * d];
    projection_into(&f.edge_vectors()[k * d..(k + 1) * d], &mut p);
    p
}

/// M = R~^T R~: every edge (i, j) adds P at (i,i), (j,j) and -P at (i,j), (j,i); assembled per
/// tail agent's star.
pub fn symmetric_bearing_laplacian(f: &Formation) -> BlockSymmetric {
    let (n, d) = (f.n(), f.d());
    let agents = |i: usize| star_agents(f, i);
    assemble(n, d, &agents, false, |i| {
        let out = f.out_edges(i);
        let w = d * (out.len() + 1);
        let mut loc = vec![0.0; w * w];
        for (t, &k) in out.iter().enumerate() {
            let p = edge_projection(f, k);
            let s = t + 1;
            for a in 0..d {
                for b in 0..d {
                    let v = p[a * d + b];
                    loc[a * w + b] += v;
                    loc[(s * d + a) * w + s * d + b] += v;
                    loc[a * w + s * d + b] -= v;
                    loc[(s * d + a) * w + b] -= v;
                }
            }
        }
        loc
    })
}

/// Pseudo-inverse of the symmetric PSD d x d matrix `a`, the number of its eigenvalues treated
/// as zero, and whether one lies within [AMBIGUITY_FACTOR^-1, AMBIGUITY_FACTOR] of the local cut.
fn local_pinv(a: &[f64], d: usize) -> (Vec<f64>, usize, bool) {
    let m = nalgebra::DMatrix::from_row_slice(d, d, a);
    let eig = m.symmetric_eigen();
    let max = eig.eigenvalues.iter().cloned().fold(0.0f64, f64::max);
    let cut = LOCAL_RTOL * max;
    let mut out = vec![0.0; d * d];
    let (mut dropped, mut near) = (0, false);
    for (c, &l) in eig.eigenvalues.iter().enumerate() {
        if l > cut / AMBIGUITY_FACTOR && l < cut * AMBIGUITY_FACTOR {
            near = true;
        }
        if l <= cut {
            dropped += 1;
            continue;
        }
        for a in 0..d {
            for b in 0..d {
                out[a * d + b] += eig.eigenvectors[(a, c)] * eig.eigenvectors[(b, c)] / l;
            }
        }
    }
    (out, dropped, near)
}

/// Local data of the persistence Gram: per agent, dim W_i = r (d - 1) - rank D_i and whether the
/// local rank decision of D_i was close to its cut.
pub struct LocalPersistence {
    pub kappa: usize,
    pub near_degenerate_agents: Vec<usize>,
}

/// S = L_B^T D^+ L_B = sum_i l_i^T D_i^+ l_i, l_i = [D_i, -P_k1, ..., -P_kr] on {i, heads}.
pub fn persistence_gram(f: &Formation) -> (BlockSymmetric, LocalPersistence) {
    let (n, d) = (f.n(), f.d());
    let local = |i: usize| -> (Vec<f64>, usize, bool) {
        let out = f.out_edges(i);
        let w = d * (out.len() + 1);
        let mut l = vec![0.0; d * w];
        for (t, &k) in out.iter().enumerate() {
            let p = edge_projection(f, k);
            for a in 0..d {
                for b in 0..d {
                    l[a * w + b] += p[a * d + b];
                    l[a * w + (t + 1) * d + b] = -p[a * d + b];
                }
            }
        }
        let dblock: Vec<f64> = (0..d * d).map(|x| l[(x / d) * w + x % d]).collect();
        let (pinv, dropped, near) = local_pinv(&dblock, d);
        // loc = l^T pinv l.
        let mut pl = vec![0.0; d * w];
        for a in 0..d {
            for c in 0..w {
                pl[a * w + c] = (0..d).map(|b| pinv[a * d + b] * l[b * w + c]).sum();
            }
        }
        let mut loc = vec![0.0; w * w];
        for r in 0..w {
            for c in 0..w {
                loc[r * w + c] = (0..d).map(|a| l[a * w + r] * pl[a * w + c]).sum();
            }
        }
        let rank_d = if out.is_empty() { 0 } else { d - dropped };
        let kappa = out.len() * (d - 1) - rank_d;
        (loc, kappa, near)
    };
    let agents = |i: usize| star_agents(f, i);
    let gram = assemble(n, d, &agents, true, |i| local(i).0);
    let info: Vec<(usize, bool)> = (0..n).into_par_iter().map(|i| {
        let (_, k, near) = local(i);
        (k, near)
    }).collect();
    let kappa = info.iter().map(|x| x.0).sum();
    let near_degenerate_agents = info.iter().enumerate().filter(|x| x.1 .1).map(|x| x.0).collect();
    (gram, LocalPersistence { kappa, near_degenerate_agents })
}

/// Estimate of lambda_max by Lanczos with full reorthogonalization (matvecs only).
pub fn largest_eigenvalue(a: &BlockSymmetric, steps: usize) -> f64 {
    let n = a.dim;
    let steps = steps.min(n);
    let mut rng = XorShift(0x9E37_79B9_7F4A_7C15);
    let mut q: Vec<Vec<f64>> = Vec::new();
    let mut v: Vec<f64> = (0..n).map(|_| rng.next_f64() - 0.5).collect();
    normalize(&mut v);
    let mut alpha = Vec::new();
    let mut beta: Vec<f64> = Vec::new();
    for _ in 0..steps {
        let mut w = a.matvec(&v);
        let al = dot(&w, &v);
        q.push(v);
        for _pass in 0..2 {
            for qi in &q {
                let c = dot(&w, qi);
                axpy(-c, qi, &mut w);
            }
        }
        alpha.push(al);
        let b = dot(&w, &w).sqrt();
        if b <= 1e-14 * al.abs().max(1e-300) {
            break;
        }
        beta.push(b);
        v = w.into_iter().map(|x| x / b).collect();
    }
    let k = alpha.len();
    let t = Mat::from_fn(k, k, |r, c| {
        if r == c { alpha[r] } else if r + 1 == c { beta[r] } else if c + 1 == r { beta[c] } else { 0.0 }
    });
    let ev = t.self_adjoint_eigenvalues(Side::Lower).unwrap_or_else(|_| alpha.clone());
    ev.iter().cloned().fold(0.0, f64::max)
}

struct XorShift(u64);
impl XorShift {
    fn next_f64(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.par_iter().zip(b).with_min_len(8192).map(|(x, y)| x * y).sum()
}
fn axpy(c: f64, x: &[f64], y: &mut [f64]) {
    y.par_iter_mut().zip(x).with_min_len(8192).for_each(|(yi, xi)| *yi += c * xi);
}
fn normalize(v: &mut [f64]) {
    let s = dot(v, v).sqrt();
    v.iter_mut().for_each(|x| *x /= s);
}

/// Makes the columns of `x` orthonormal and orthogonal to the columns of `against` (two passes of
/// block classical Gram-Schmidt, then a column-wise pass); returns the coefficient block R of
/// x = Q R restricted to the new part (ncols x ncols), and Q.
fn orthonormalize(x: &mut Mat<f64>, against: &[&Mat<f64>]) -> Mat<f64> {
    for _ in 0..2 {
        for q in against {
            let c = q.transpose() * &*x;
            *x -= &**q * &c;
        }
    }
    let b = x.ncols();
    let before: Vec<f64> = (0..b).map(|j| x.col(j).norm_l2()).collect();
    let mut r = Mat::<f64>::zeros(b, b);
    for j in 0..b {
        for _ in 0..2 {
            for i in 0..j {
                let c: f64 = dot(x.col(i).try_as_col_major().unwrap().as_slice(), x.col(j).try_as_col_major().unwrap().as_slice());
                r[(i, j)] += c;
                let xi: Vec<f64> = x.col(i).iter().copied().collect();
                let col = x.col_mut(j).try_as_col_major_mut().unwrap().as_slice_mut();
                axpy(-c, &xi, col);
            }
        }
        let col = x.col_mut(j).try_as_col_major_mut().unwrap().as_slice_mut();
        let nrm = dot(col, col).sqrt();
        r[(j, j)] = nrm;
        if nrm > 1e-10 * before[j] && nrm > 0.0 {
            col.iter_mut().for_each(|v| *v /= nrm);
        } else {
            // The block lost rank (an invariant subspace was found): continue with a random
            // direction orthogonal to everything; the Krylov relation keeps the tiny R entry.
            let mut rng = XorShift(0x51_7CC1_B727_220A ^ (j as u64 + 1) ^ (x.nrows() as u64) << 20);
            let mut fresh = Mat::from_fn(x.nrows(), 1, |_, _| rng.next_f64() - 0.5);
            for _ in 0..2 {
                for q in against {
                    let c = q.transpose() * &fresh;
                    fresh -= &**q * &c;
                }
                for i in 0..j {
                    let c: f64 = (0..x.nrows()).map(|t| x[(t, i)] * fresh[(t, 0)]).sum();
                    for t in 0..x.nrows() {
                        fresh[(t, 0)] -= c * x[(t, i)];
                    }
                }
            }
            let fnrm: f64 = (0..x.nrows()).map(|t| fresh[(t, 0)].powi(2)).sum::<f64>().sqrt();
            for t in 0..x.nrows() {
                x[(t, j)] = fresh[(t, 0)] / fnrm;
            }
        }
    }
    r
}

/// Result of the shift-invert count on one Gram matrix.
pub struct NullCount {
    pub decision: SpectralDecision,
    /// Number of solves with the factorization (each one right-hand side).
    pub solves: usize,
    pub block_size: usize,
}

/// Smallest eigenvalues of the PSD matrix `a` beyond the exact null vectors `k` (orthonormal
/// columns), normalized by `scale`, and the count below the cut `rtol`.
pub fn count_small_eigenvalues(a: &BlockSymmetric, k: &Mat<f64>, scale: f64, rtol: f64) -> Result<NullCount> {
    let dim = a.dim;
    let known = k.ncols();
    if dim <= known {
        let decision = SpectralDecision::from_eigenvalues(vec![], vec![], dim, dim, scale, rtol)?;
        return Ok(NullCount { decision, solves: 0, block_size: 0 });
    }
    let tau = rtol * scale;
    let (col_ptr, row_idx, vals) = a.lower_csc(tau);
    let sym = SymbolicSparseColMatRef::new_checked(dim, dim, &col_ptr, None, &row_idx);
    let mat = SparseColMatRef::new(sym, &vals);
    let symbolic = SymbolicLlt::try_new(sym, Side::Lower)
        .map_err(|e| BearingError::numerical(format!("symbolic Cholesky failed: {e:?}")))?;
    let llt = Llt::try_new_with_symbolic(symbolic, mat, Side::Lower).map_err(|e| {
        BearingError::numerical(format!(
            "sparse Cholesky of the shifted Gram matrix (shift {tau:.3e}) failed: {e:?}; the matrix is \
             not numerically positive semidefinite at this tolerance"
        ))
    })?;
    let free = dim - known;
    let mut block = 4usize;
    let mut solves = 0usize;
    loop {
        if 3 * block > free {
            // The Krylov space would be most of the space: the problem is small, use a dense
            // eigensolver on the deflated matrix (dim <= ~1500 here).
            return dense_small_eigenvalues(a, k, scale, rtol, solves);
        }
        let (eigs, res, used) = block_lanczos(&llt, k, dim, block, tau, scale, rtol)?;
        solves += used;
        let below = eigs.iter().take_while(|&&l| l <= rtol).count();
        let capped = block >= free || block > MAX_EXTRA_NULLITY;
        if below < block.saturating_sub(1) || capped {
            if capped && below >= block.saturating_sub(1) && block < free {
                return Err(BearingError::numerical(format!(
                    "more than {MAX_EXTRA_NULLITY} eigenvalues below the cut: the nullity is too large for \
                     the sparse path (use the dense path for small formations)"
                )));
            }
            let keep = (below + REPORTED_KEPT).min(eigs.len());
            let decision = SpectralDecision::from_eigenvalues(
                eigs[..keep].to_vec(),
                res[..keep].to_vec(),
                dim,
                known,
                scale,
                rtol,
            )?;
            return Ok(NullCount { decision, solves, block_size: block });
        }
        block *= 2;
    }
}

/// Dense fallback for small matrices: eigenvalues of (I - K K^T) A (I - K K^T), dropping the
/// `known` deflated zeros; rounding bound dim * eps (normalized).
fn dense_small_eigenvalues(a: &BlockSymmetric, k: &Mat<f64>, scale: f64, rtol: f64, solves: usize) -> Result<NullCount> {
    let dim = a.dim;
    let known = k.ncols();
    let mut dense = Mat::<f64>::zeros(dim, dim);
    let mut e = vec![0.0; dim];
    for c in 0..dim {
        e[c] = 1.0;
        let col = a.matvec(&e);
        e[c] = 0.0;
        for r in 0..dim {
            dense[(r, c)] = col[r];
        }
    }
    let proj = Mat::<f64>::identity(dim, dim) - k * k.transpose();
    let deflated = &proj * &dense * &proj;
    let ev = deflated
        .self_adjoint_eigenvalues(Side::Lower)
        .map_err(|e| BearingError::numerical(format!("dense eigensolver failed: {e:?}")))?;
    let eigs: Vec<f64> = ev[known..].iter().map(|l| l / scale).collect();
    let below = eigs.iter().take_while(|&&l| l <= rtol).count();
    let keep = (below + REPORTED_KEPT).min(eigs.len());
    let bound = dim as f64 * f64::EPSILON;
    let decision = SpectralDecision::from_eigenvalues(eigs[..keep].to_vec(), vec![bound; keep], dim, known, scale, rtol)?;
    Ok(NullCount { decision, solves, block_size: 0 })
}

/// Block Lanczos with full reorthogonalization on B = (I - K K^T) (A + tau I)^{-1} (I - K K^T).
/// Returns normalized eigenvalues lambda / scale ascending (from the largest Ritz values), their
/// residual bounds, and the number of solves.
fn block_lanczos(
    llt: &Llt<usize, f64>,
    k: &Mat<f64>,
    dim: usize,
    b: usize,
    tau: f64,
    scale: f64,
    rtol: f64,
) -> Result<(Vec<f64>, Vec<f64>, usize)> {
    let free = dim - k.ncols();
    let max_blocks = (((160usize).max(3 * b)) / b).max(3).min(free.div_ceil(b));
    let mut rng = XorShift(0x2545_F491_4F6C_DD1D ^ (b as u64));
    let mut x = Mat::from_fn(dim, b, |_, _| rng.next_f64() - 0.5);
    orthonormalize(&mut x, &[k]);
    let mut basis: Vec<Mat<f64>> = vec![x];
    let mut h_cols: Vec<Mat<f64>> = Vec::new(); // V^T B V_j for every block j
    let mut solves = 0;
    let wanted = |below: usize| (below + REPORTED_KEPT).min(free);
    let mut result = (vec![], vec![]);
    for j in 0..max_blocks {
        let mut w = basis[j].clone();
        llt.solve_in_place(&mut w);
        solves += b;
        let c = k.transpose() * &w;
        w -= k * &c;
        // Column block j of V^T B V: inner products with every earlier block.
        let mut col = Mat::<f64>::zeros(b * (j + 1), b);
        for (i, v) in basis.iter().enumerate() {
            let c = v.transpose() * &w;
            for r in 0..b {
                for s in 0..b {
                    col[(i * b + r, s)] = c[(r, s)];
                }
            }
        }
        h_cols.push(col);
        let mut refs: Vec<&Mat<f64>> = basis.iter().collect();
        refs.push(k);
        let last_r = orthonormalize(&mut w, &refs);
        // Rayleigh-Ritz on the current space.
        let m = b * (j + 1);
        let h = Mat::from_fn(m, m, |r, c| {
            let (a, bb) = if r <= c { (r, c) } else { (c, r) };
            h_cols[bb / b][(a, bb % b)]
        });
        let evd = h.self_adjoint_eigen(Side::Upper)
            .map_err(|e| BearingError::numerical(format!("Ritz eigenproblem failed: {e:?}")))?;
        let s = evd.S().column_vector();
        let u = evd.U();
        // Descending theta -> ascending lambda.
        let mut lam = Vec::with_capacity(m);
        let mut res = Vec::with_capacity(m);
        for idx in (0..m).rev() {
            let theta = s[idx];
            // Residual ||B v - theta v|| = ||R_{j+1} * (last block of the Ritz vector)||.
            let mut rn = 0.0;
            for rr in 0..b {
                let mut acc = 0.0;
                for cc in 0..b {
                    acc += last_r[(rr, cc)] * u[(j * b + cc, idx)];
                }
                rn += acc * acc;
            }
            let rn = rn.sqrt();
            if theta <= 0.0 {
                lam.push(f64::INFINITY);
                res.push(f64::INFINITY);
                continue;
            }
            // lambda = 1/theta - tau; |d lambda| <= |d theta| / theta^2 (first order).
            lam.push((1.0 / theta - tau) / scale);
            res.push(rn / (theta * theta) / scale);
        }
        let below = lam.iter().take_while(|&&l| l <= rtol).count();
        let want = wanted(below).min(m);
        let converged = (0..want).all(|i| res[i] <= 1e-8 * lam[i].abs().max(rtol) );
        result = (lam, res);
        if converged && m > want {
            break;
        }
        if (basis.len() + 1) * b > free {
            break;
        }
        basis.push(w);
    }
    let (lam, res) = result;
    let keep = lam.iter().take_while(|l| l.is_finite()).count();
    Ok((lam[..keep].to_vec(), res[..keep].to_vec(), solves))
}

/// Sparse verdicts, the counterpart of `analysis::Analysis` without null-space bases.
#[derive(Debug, Clone)]
pub struct SparseAnalysis {
    /// Decision on M = R~^T R~ (nullity = dim Null(R_B)).
    pub rigidity: SpectralDecision,
    /// Decision on S = L_B^T D^+ L_B (nullity = dim Null(L_B)).
    pub laplacian: SpectralDecision,
    pub trivial_motions: Mat<f64>,
    pub rigid_rank: usize,
    pub infinitesimally_rigid: bool,
    pub persistent: bool,
    /// Smallest nonzero eigenvalue of M / lambda_max(M) when rigid (the bearing rigidity
    /// eigenvalue); None otherwise.
    pub rigidity_eigenvalue: Option<f64>,
    /// dim W = dim(ker T ∩ ⊕ range P_k), the space where L_B can lose rank relative to R_B.
    pub kappa: usize,
    pub ambiguous: bool,
    pub notes: Vec<String>,
    pub solves: usize,
}

pub fn analyze_sparse(f: &Formation, rtol: f64) -> Result<SparseAnalysis> {
    analyze_sparse_parts(f, rtol, true)
}

/// `with_persistence = false` skips S (rigidity only); then `laplacian` is `None`-like: a copy of
/// the rigidity decision is not made, the field holds an empty decision and `persistent` is false.
pub fn analyze_sparse_parts(f: &Formation, rtol: f64, with_persistence: bool) -> Result<SparseAnalysis> {
    if !(rtol.is_finite() && rtol >= SPARSE_MIN_RTOL && rtol < 1.0) {
        return Err(BearingError::invalid(format!(
            "sparse rtol (a cut on normalized eigenvalues of the Gram matrices) must be in \
             [{SPARSE_MIN_RTOL:e}, 1); got {rtol}"
        )));
    }
    let (n, d) = (f.n(), f.d());
    let rigid_rank = d * n - d - 1;
    let k = trivial_motions(f);
    let m_mat = symmetric_bearing_laplacian(f);
    let mut notes = Vec::new();
    let steps = 40;
    let scale_m = largest_eigenvalue(&m_mat, steps);
    let (rigidity, solves_m) = if scale_m > 0.0 {
        let c = count_small_eigenvalues(&m_mat, &k, scale_m, rtol)?;
        (c.decision, c.solves)
    } else {
        (SpectralDecision::from_eigenvalues(vec![], vec![], d * n, d * n, 0.0, rtol)?, 0)
    };
    if !with_persistence {
        let infinitesimally_rigid = rigidity.rank == rigid_rank;
        return Ok(SparseAnalysis {
            rigidity_eigenvalue: if infinitesimally_rigid { rigidity.smallest_kept } else { None },
            laplacian: rigidity.clone(),
            ambiguous: rigidity.ambiguous,
            rigidity,
            trivial_motions: k,
            rigid_rank,
            infinitesimally_rigid,
            persistent: false,
            kappa: 0,
            notes: vec!["persistence not computed (rigidity only)".into()],
            solves: solves_m,
        });
    }
    let (s_mat, local) = persistence_gram(f);
    let scale_s = largest_eigenvalue(&s_mat, steps);
    let (laplacian, solves_s) = if scale_s > 0.0 {
        let c = count_small_eigenvalues(&s_mat, &k, scale_s, rtol)?;
        (c.decision, c.solves)
    } else {
        (SpectralDecision::from_eigenvalues(vec![], vec![], d * n, d * n, 0.0, rtol)?, 0)
    };
    let infinitesimally_rigid = rigidity.rank == rigid_rank;
    let persistent = laplacian.rank == rigidity.rank;
    if rigidity.ambiguous {
        notes.push(format!(
            "rank of R_B (from M = R~^T R~) is ambiguous: a normalized eigenvalue lies within {}x of the cut {:.3e} \
             or its Lanczos bound crosses it",
            AMBIGUITY_FACTOR, rigidity.tolerance
        ));
    }
    if laplacian.ambiguous {
        notes.push(format!(
            "rank of L_B (from S = L_B^T D^+ L_B) is ambiguous: a normalized eigenvalue lies within {}x of the cut \
             {:.3e} or its Lanczos bound crosses it",
            AMBIGUITY_FACTOR, laplacian.tolerance
        ));
    }
    if !local.near_degenerate_agents.is_empty() {
        notes.push(format!(
            "{} agent(s) have nearly collinear out-bearings (local rank decision of D_i near its cut {LOCAL_RTOL:e}), \
             first: {:?}",
            local.near_degenerate_agents.len(),
            &local.near_degenerate_agents[..local.near_degenerate_agents.len().min(5)]
        ));
    }
    let contradiction = laplacian.rank > rigidity.rank || rigidity.rank > rigid_rank;
    if contradiction {
        notes.push(format!(
            "numerical ranks contradict Theorem 3 / Lemma 1 (rank L_B = {}, rank R_B = {}, bound {}): \
             the formation is too ill-conditioned for this tolerance",
            laplacian.rank, rigidity.rank, rigid_rank
        ));
    }
    let ambiguous = rigidity.ambiguous || laplacian.ambiguous || contradiction || !local.near_degenerate_agents.is_empty();
    let rigidity_eigenvalue = if infinitesimally_rigid { rigidity.smallest_kept } else { None };
    Ok(SparseAnalysis {
        rigidity,
        laplacian,
        trivial_motions: k,
        rigid_rank,
        infinitesimally_rigid,
        persistent,
        rigidity_eigenvalue,
        kappa: local.kappa,
        ambiguous,
        notes,
        solves: solves_m + solves_s,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::{analyze_dense, csr_to_dense};
    use crate::assembly::{bearing_laplacian, unscaled_rigidity_matrix};
    use crate::rank::DEFAULT_RTOL;

    const SQUARE: [f64; 8] = [-1.0, 1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0];

    fn dense_of(a: &BlockSymmetric) -> Mat<f64> {
        let n = a.dim;
        Mat::from_fn(n, n, |r, c| {
            let e: Vec<f64> = (0..n).map(|k| if k == c { 1.0 } else { 0.0 }).collect();
            a.matvec(&e)[r]
        })
    }

    fn max_abs_diff(a: &Mat<f64>, b: &Mat<f64>) -> f64 {
        let mut m = 0.0f64;
        for r in 0..a.nrows() {
            for c in 0..a.ncols() {
                m = m.max((a[(r, c)] - b[(r, c)]).abs());
            }
        }
        m
    }

    fn random_formation(seed: u64, n: usize, d: usize, edge_prob: f64) -> Formation {
        let mut rng = XorShift(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
        let p: Vec<f64> = (0..n * d).map(|_| rng.next_f64() * 2.0 - 1.0).collect();
        let mut e = Vec::new();
        for i in 0..n {
            for j in 0..n {
                if i != j && rng.next_f64() < edge_prob {
                    e.extend_from_slice(&[i as i64, j as i64]);
                }
            }
        }
        Formation::new(p, d, &e).unwrap()
    }

    fn assert_agrees_with_dense(f: &Formation) -> (Analysis, SparseAnalysis) {
        let dense = analyze_dense(f, DEFAULT_RTOL).unwrap();
        let sparse = analyze_sparse(f, SPARSE_DEFAULT_RTOL).unwrap();
        assert!(!dense.ambiguous && !sparse.ambiguous, "{:?} {:?} {:?} {:?}", dense.notes, sparse.notes, sparse.rigidity, sparse.laplacian);
        assert_eq!(sparse.rigidity.rank, dense.rigidity.rank, "rank R_B");
        assert_eq!(sparse.laplacian.rank, dense.laplacian.rank, "rank L_B");
        assert_eq!(sparse.infinitesimally_rigid, dense.infinitesimally_rigid);
        assert_eq!(sparse.persistent, dense.persistent);
        (dense, sparse)
    }
    use crate::analysis::Analysis;

    #[test]
    fn m_is_unscaled_rigidity_gram() {
        let f = random_formation(3, 7, 3, 0.4);
        let r = csr_to_dense(&unscaled_rigidity_matrix(&f)).unwrap();
        let expected = r.transpose() * &r;
        assert!(max_abs_diff(&dense_of(&symmetric_bearing_laplacian(&f)), &expected) < 1e-13);
    }

    #[test]
    fn s_is_laplacian_gram_with_block_pseudoinverse() {
        // Fig. 5(b) has an agent with collinear out-bearings, so D_i is singular there.
        let p = [0.0, 4.0, 8.0 / 3.0, 0.0, 0.0, 0.0, -8.0 / 3.0, 0.0];
        for f in [random_formation(5, 6, 2, 0.5), Formation::new(p.to_vec(), 2, &[0, 3, 0, 1, 2, 1, 2, 3]).unwrap()] {
            let (n, d) = (f.n(), f.d());
            let l = csr_to_dense(&bearing_laplacian(&f)).unwrap();
            let mut dplus = Mat::<f64>::zeros(d * n, d * n);
            for i in 0..n {
                let blk = Mat::from_fn(d, d, |a, b| l[(i * d + a, i * d + b)]);
                let svd = blk.svd().unwrap();
                for c in 0..d {
                    let s = svd.S().column_vector()[c];
                    if s > 1e-10 {
                        for a in 0..d {
                            for b in 0..d {
                                dplus[(i * d + a, i * d + b)] += svd.U()[(a, c)] * svd.V()[(b, c)] / s;
                            }
                        }
                    }
                }
            }
            let expected = l.transpose() * &dplus * &l;
            let (s, _) = persistence_gram(&f);
            assert!(max_abs_diff(&dense_of(&s), &expected) < 1e-12);
        }
    }

    #[test]
    fn paper_figures_match_dense() {
        let cases: [(&[f64], &[i64]); 3] = [
            (&SQUARE, &[0, 3, 0, 1, 1, 2, 2, 3, 1, 3]),
            (&SQUARE, &[0, 3, 1, 0, 1, 2, 2, 3, 1, 3]),
            (&SQUARE, &[0, 3, 1, 0, 1, 2, 2, 3]),
        ];
        let mut verdicts = vec![];
        for (p, e) in cases {
            let (_, s) = assert_agrees_with_dense(&Formation::new(p.to_vec(), 2, e).unwrap());
            verdicts.push((s.infinitesimally_rigid, s.persistent));
        }
        assert_eq!(verdicts, vec![(true, true), (true, false), (false, true)]);
        let p = [0.0, 4.0, 8.0 / 3.0, 0.0, 0.0, 0.0, -8.0 / 3.0, 0.0];
        let (_, s) = assert_agrees_with_dense(&Formation::new(p.to_vec(), 2, &[0, 3, 0, 1, 2, 1, 2, 3]).unwrap());
        assert!(!s.infinitesimally_rigid && !s.persistent);
        assert_eq!((s.rigidity.rank, s.laplacian.rank), (4, 3));
    }

    #[test]
    fn random_formations_match_dense() {
        let mut kinds = std::collections::HashSet::new();
        for seed in 0..40u64 {
            let d = 2 + (seed % 2) as usize;
            let n = 5 + (seed % 7) as usize;
            let prob = [0.15, 0.25, 0.4, 0.6][(seed % 4) as usize];
            let f = random_formation(seed, n, d, prob);
            let (_, s) = assert_agrees_with_dense(&f);
            kinds.insert((s.infinitesimally_rigid, s.persistent));
        }
        // The sample covers rigid/non-rigid and persistent/non-persistent formations.
        assert!(kinds.len() >= 3, "{kinds:?}");
    }

    #[test]
    fn rigidity_eigenvalue_is_smallest_nonzero_eigenvalue_of_normalized_m() {
        let f = random_formation(11, 9, 3, 0.5);
        let s = analyze_sparse(&f, SPARSE_DEFAULT_RTOL).unwrap();
        assert!(s.infinitesimally_rigid);
        let m = dense_of(&symmetric_bearing_laplacian(&f));
        let ev = m.self_adjoint_eigenvalues(Side::Lower).unwrap();
        let max = ev[ev.len() - 1];
        let expected = ev[f.d() + 1] / max;
        let got = s.rigidity_eigenvalue.unwrap();
        assert!((got - expected).abs() < 1e-6 * expected, "{got} vs {expected}");
        assert!((s.rigidity.scale - max).abs() < 1e-8 * max);
    }

    #[test]
    fn large_extra_nullity_is_counted() {
        // A path graph in R^3 on 12 agents: rank R_B = 2 * 11, nullity 36 - 22 = 14 > initial block.
        let mut rng = XorShift(77);
        let p: Vec<f64> = (0..36).map(|_| rng.next_f64()).collect();
        let e: Vec<i64> = (0..11).flat_map(|i| [i, i + 1]).collect();
        let (_, s) = assert_agrees_with_dense(&Formation::new(p, 3, &e).unwrap());
        assert_eq!(s.rigidity.nullity(), 14);
    }

    #[test]
    fn rejects_bad_rtol() {
        let f = Formation::new(SQUARE.to_vec(), 2, &[0, 1]).unwrap();
        assert!(analyze_sparse(&f, 1e-16).is_err());
        assert!(analyze_sparse(&f, f64::NAN).is_err());
        assert!(analyze_sparse(&f, 1.5).is_err());
    }
}
