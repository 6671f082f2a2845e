//! Rigidity and persistence verdicts without any dense dn x dn matrix (for n up to ~10^5 in R^3).
//!
//! Both verdicts are nullities (Theorem 2: rigid iff rank R_B = dn - d - 1; Definition 3 with
//! Theorem 3: persistent iff rank L_B = rank R_B). They are decided on the *same matrices and with
//! the same policy* as the dense path (`analysis::analyze_dense`): singular values of R_B and of
//! L_B, cut at rtol * sigma_max, ambiguous when a singular value lies within a factor 100 of the
//! cut. Only the means differ: instead of an SVD, eigenvalue counts of the Jordan-Wielandt matrix
//! J(B) = [[0, B^T], [B, 0]] (eigenvalues +-sigma_i(B) and |rows - cols| zeros) from the inertia of
//! sparse LBL^T factorizations of J(B) - s I at the two ends of the ambiguity window
//! (`rank::InertiaDecision`, `inertia::InertiaCounter`). Neither R_B nor the non-symmetric L_B is
//! ever squared, counts are not limited in size (thousands of extra null vectors are counted like
//! one), and each count carries an a-posteriori backward-error estimate that must be small against
//! its shift for the verdict to be trusted.
//!
//! sigma_max is estimated by Lanczos on J(B). The bearing rigidity eigenvalue
//! lambda_{d+2}(M) / lambda_max(M) of M = R~^T R~ (R~ = diag(|e_k|) R_B), reported for rigid
//! formations, comes from shift-invert block Lanczos on a sparse Cholesky of M + tau I with the
//! trivial motions span{1 ⊗ I_d, p} deflated: there the nullity is already known to be d + 1, so
//! only a few eigenvalues are needed.

use crate::analysis::trivial_motions;
use crate::assembly::{bearing_laplacian, Csr};
use crate::error::{BearingError, Result};
use crate::formation::Formation;
use crate::inertia::{InertiaCounter, ShiftedCount, SymmetricLower};
use crate::kernels::projection_into;
use crate::rank::{InertiaDecision, AMBIGUITY_FACTOR, DEFAULT_RTOL};
use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Mat, Side};
use rayon::prelude::*;

/// Default relative cut on singular values: the dense path's.
pub const SPARSE_DEFAULT_RTOL: f64 = DEFAULT_RTOL;
/// Smallest accepted cut: the lower window shift rtol * sigma_max / 100 must stay well above the
/// ~1e-15 * sigma_max backward error of the factorizations.
pub const SPARSE_MIN_RTOL: f64 = 1e-12;
/// A count is certified when its backward error is at most this fraction of its shift.
pub const CERTIFY_FRACTION: f64 = 0.1;
/// Lanczos steps for sigma_max and lambda_max.
const LANCZOS_STEPS: usize = 30;
/// Smallest eigenvalues of M reported beyond the trivial ones.
const REPORTED_KEPT: usize = 3;
/// Shift of the Cholesky of M + tau I, relative to lambda_max(M).
const CHOLESKY_SHIFT: f64 = 1e-10;
/// Relative cut for the local rank of D_i = sum_{k in out(i)} P_k (collinear out-bearings).
const LOCAL_RTOL: f64 = 1e-10;

/// R̂_B = diag(Q_k^T / |e_k|) H̄ ((d - 1) m x dn), Q_k an orthonormal basis of g_k^⊥ (the last
/// d - 1 columns of the Householder reflector mapping g_k to a multiple of e_1). Since
/// P_k = Q_k Q_k^T, R_B = diag(Q_k) R̂_B with diag(Q_k) having orthonormal columns: R̂_B has
/// exactly the singular values of R_B, without R_B's m exact row dependencies (g_k^T P_k = 0),
/// which would put m exactly zero eigenvalues into J(R_B).
pub fn compressed_rigidity_matrix(f: &Formation) -> Csr {
    let d = f.d();
    let (m, n) = (f.m(), f.n());
    let rows = (d - 1) * m;
    let mut indptr = Vec::with_capacity(rows + 1);
    let mut indices = Vec::with_capacity(rows * 2 * d);
    let mut data = Vec::with_capacity(rows * 2 * d);
    indptr.push(0);
    let g = f.bearings();
    let len = f.edge_lengths();
    for k in 0..m {
        let gk = &g[k * d..(k + 1) * d];
        let sign = if gk[0] >= 0.0 { 1.0 } else { -1.0 };
        let mut v = gk.to_vec();
        v[0] += sign;
        let vv: f64 = v.iter().map(|x| x * x).sum();
        let [i, j] = f.edges()[k];
        for c in 1..d {
            // Column c of H = I - 2 v v^T / (v^T v).
            let q: Vec<f64> = (0..d).map(|a| if a == c { 1.0 } else { 0.0 } - 2.0 * v[a] * v[c] / vv).collect();
            let (lo, hi) = if i < j { ((i, -1.0), (j, 1.0)) } else { ((j, 1.0), (i, -1.0)) };
            for (agent, s) in [lo, hi] {
                for a in 0..d {
                    indices.push(agent * d + a);
                    data.push(s * q[a] / len[k]);
                }
            }
            indptr.push(indices.len());
        }
    }
    Csr { nrows: rows, ncols: d * n, indptr, indices, data }
}

/// Lower triangle of J(B) = [[0, B^T], [B, 0]]: unknowns (x (cols), y (rows)), B at (cols + r, c).
pub fn jordan_wielandt(b: &Csr) -> Result<SymmetricLower> {
    let mut entries = Vec::with_capacity(b.data.len());
    for r in 0..b.nrows {
        for t in b.indptr[r]..b.indptr[r + 1] {
            if b.data[t] != 0.0 {
                entries.push((b.ncols + r, b.indices[t], b.data[t]));
            }
        }
    }
    SymmetricLower::from_lower_entries(b.nrows + b.ncols, entries)
}

/// Count of J - s I at `shift` or, if that factorization breaks down or is not certified, at
/// shifts a few percent away (the window has a factor 100 of room); returns the best attempt.
fn count_near(counter: &InertiaCounter, shift: f64) -> Result<ShiftedCount> {
    let mut best: Option<ShiftedCount> = None;
    let mut last_error = None;
    for factor in [1.0, 1.05, 1.0 / 1.05] {
        match counter.count_below(shift * factor) {
            Ok(c) => {
                if c.backward_error <= CERTIFY_FRACTION * c.shift {
                    return Ok(c);
                }
                if best.as_ref().is_none_or(|b| c.backward_error / c.shift < b.backward_error / b.shift) {
                    best = Some(c);
                }
            }
            Err(e) => last_error = Some(e),
        }
    }
    best.ok_or_else(|| last_error.expect("an attempt was made"))
}

/// #{sigma_i < c} from a count of J(B) - c I: all of its eigenvalues -sigma_i and the
/// |rows - cols| structural zeros are below c > 0.
fn singular_values_below(c: &ShiftedCount, rows: usize, cols: usize) -> Result<usize> {
    c.below().checked_sub(rows.max(cols)).ok_or_else(|| {
        BearingError::numerical(format!(
            "J(B) - {:.3e} I has {} negative eigenvalues, fewer than the {} it must have: the \
             factorization is wrong (backward error {:.3e})",
            c.shift,
            c.below(),
            rows.max(cols),
            c.backward_error
        ))
    })
}

/// Rank of the sparse matrix `b` with the dense path's policy, from inertia (see the module docs).
/// `row_group[r]` / `col_group[c]` (< `groups`) say which unknowns of J(b) to keep in one pivot
/// block (an agent's columns with the rows it owns). Also returns the number of factorizations
/// and the factor size (entries of L).
pub fn sparse_rank(b: &Csr, rtol: f64, col_group: &[usize], row_group: &[usize], groups: usize) -> Result<(InertiaDecision, usize, usize)> {
    let (rows, cols) = (b.nrows, b.ncols);
    let jw = jordan_wielandt(b)?;
    let sigma_max = if rows.min(cols) == 0 {
        0.0
    } else {
        largest_abs_eigenvalue(jw.dim, &|x| jw.matvec(x), LANCZOS_STEPS)
    };
    if sigma_max == 0.0 {
        return Ok((InertiaDecision::zero(rows, cols, rtol)?, 0, 0));
    }
    let tolerance = rtol * sigma_max;
    let group_of: Vec<usize> = col_group.iter().chain(row_group).copied().collect();
    let counter = InertiaCounter::new_grouped(jw, &group_of, groups)?;
    let factor_entries = counter.factor_entries();
    let lower = count_near(&counter, tolerance / AMBIGUITY_FACTOR)?;
    let upper = count_near(&counter, tolerance * AMBIGUITY_FACTOR)?;
    let certified_count = |c: &ShiftedCount| c.backward_error <= CERTIFY_FRACTION * c.shift;
    let mut certified = certified_count(&lower) && certified_count(&upper);
    let below = (singular_values_below(&lower, rows, cols)?, singular_values_below(&upper, rows, cols)?);
    let mut backward_errors = vec![lower.backward_error, upper.backward_error];
    let mut factorizations = 2;
    let below_cut = if below.0 != below.1 {
        let at_cut = count_near(&counter, tolerance)?;
        certified &= certified_count(&at_cut);
        backward_errors.push(at_cut.backward_error);
        factorizations += 1;
        Some(singular_values_below(&at_cut, rows, cols)?)
    } else {
        None
    };
    let decision = InertiaDecision::from_counts(
        rows,
        cols,
        sigma_max,
        rtol,
        (lower.shift, upper.shift),
        below,
        below_cut,
        backward_errors,
        certified,
    )?;
    Ok((decision, factorizations, factor_entries))
}

/// The smallest eigenvalues of M = R~^T R~ beyond the deflated trivial motions, normalized by
/// lambda_max(M), with their Lanczos residual bounds.
#[derive(Debug, Clone, PartialEq)]
pub struct RigidityEigenvalues {
    pub eigenvalues: Vec<f64>,
    pub residual_bounds: Vec<f64>,
    pub lambda_max: f64,
    pub solves: usize,
}

/// lambda_{d+2}(M), ... / lambda_max(M) by shift-invert block Lanczos on a sparse Cholesky of
/// M + tau I with the exact null vectors `k` deflated. Meant for formations already known to be
/// rigid (nullity d + 1): then the wanted eigenvalues are the smallest of the deflated operator.
pub fn rigidity_eigenvalues(f: &Formation, k: &Mat<f64>) -> Result<RigidityEigenvalues> {
    let m = symmetric_bearing_laplacian(f);
    let dim = m.dim;
    let lambda_max = largest_abs_eigenvalue(dim, &|x| m.matvec(x), LANCZOS_STEPS);
    let free = dim - k.ncols();
    if lambda_max == 0.0 || free == 0 {
        return Ok(RigidityEigenvalues { eigenvalues: vec![], residual_bounds: vec![], lambda_max, solves: 0 });
    }
    let block = 4;
    if 3 * block > free {
        let eigenvalues = dense_small_eigenvalues(&m, k, lambda_max, REPORTED_KEPT)?;
        let bound = dim as f64 * f64::EPSILON;
        let residual_bounds = vec![bound; eigenvalues.len()];
        return Ok(RigidityEigenvalues { eigenvalues, residual_bounds, lambda_max, solves: 0 });
    }
    let tau = CHOLESKY_SHIFT * lambda_max;
    let (col_ptr, row_idx, vals) = m.lower_csc(tau);
    let sym = SymbolicSparseColMatRef::new_checked(dim, dim, &col_ptr, None, &row_idx);
    let mat = SparseColMatRef::new(sym, &vals);
    let symbolic = SymbolicLlt::try_new(sym, Side::Lower)
        .map_err(|e| BearingError::numerical(format!("symbolic Cholesky failed: {e:?}")))?;
    let llt = Llt::try_new_with_symbolic(symbolic, mat, Side::Lower).map_err(|e| {
        BearingError::numerical(format!("sparse Cholesky of M + {tau:.3e} I failed: {e:?}"))
    })?;
    let (eigenvalues, residual_bounds, solves) = block_lanczos(&llt, k, dim, block, tau, lambda_max, REPORTED_KEPT)?;
    let keep = REPORTED_KEPT.min(eigenvalues.len());
    Ok(RigidityEigenvalues {
        eigenvalues: eigenvalues[..keep].to_vec(),
        residual_bounds: residual_bounds[..keep].to_vec(),
        lambda_max,
        solves,
    })
}

/// Local structure of L_B: kappa = sum_i (r_i (d - 1) - rank D_i) = dim(ker T ∩ ⊕ range P_k)
/// (T sums an agent's edge rows; L_B = -T R~), the room in which L_B can lose rank relative to
/// R_B, 0 exactly when every agent satisfies Proposition 1; and the agents whose local rank
/// decision on D_i was within a factor 100 of its cut.
pub struct LocalPersistence {
    pub kappa: usize,
    pub near_degenerate_agents: Vec<usize>,
}

pub fn local_persistence(f: &Formation) -> LocalPersistence {
    let d = f.d();
    let info: Vec<(usize, bool)> = (0..f.n())
        .into_par_iter()
        .map(|i| {
            let out = f.out_edges(i);
            if out.is_empty() {
                return (0, false);
            }
            let mut di = vec![0.0; d * d];
            for &k in out {
                let p = edge_projection(f, k);
                di.iter_mut().zip(&p).for_each(|(a, b)| *a += b);
            }
            let eig = nalgebra::DMatrix::from_row_slice(d, d, &di).symmetric_eigen();
            let max = eig.eigenvalues.iter().cloned().fold(0.0f64, f64::max);
            let cut = LOCAL_RTOL * max;
            let rank = eig.eigenvalues.iter().filter(|&&l| l > cut).count();
            let near = eig.eigenvalues.iter().any(|&l| l > cut / AMBIGUITY_FACTOR && l < cut * AMBIGUITY_FACTOR);
            (out.len() * (d - 1) - rank, near)
        })
        .collect();
    LocalPersistence {
        kappa: info.iter().map(|x| x.0).sum(),
        near_degenerate_agents: info.iter().enumerate().filter(|x| x.1 .1).map(|x| x.0).collect(),
    }
}

/// Sparse verdicts, the counterpart of `analysis::Analysis` without null-space bases.
#[derive(Debug, Clone)]
pub struct SparseAnalysis {
    /// Rank decision on R_B (the dense path's matrix).
    pub rigidity: InertiaDecision,
    /// Rank decision on L_B; None when persistence was not requested.
    pub laplacian: Option<InertiaDecision>,
    pub trivial_motions: Mat<f64>,
    pub rigid_rank: usize,
    pub infinitesimally_rigid: bool,
    pub persistent: Option<bool>,
    /// lambda_{d+2}(M) / lambda_max(M) and the next ones, when rigid and requested.
    pub rigidity_eigenvalues: Option<RigidityEigenvalues>,
    pub kappa: usize,
    pub ambiguous: bool,
    pub notes: Vec<String>,
    /// LBL^T factorizations made and the largest factor (entries of L).
    pub factorizations: usize,
    pub max_factor_entries: usize,
}

impl SparseAnalysis {
    /// The bearing rigidity eigenvalue lambda_{d+2}(M) / lambda_max(M), when computed.
    pub fn rigidity_eigenvalue(&self) -> Option<f64> {
        self.rigidity_eigenvalues.as_ref().and_then(|r| r.eigenvalues.first().copied())
    }
}

fn decision_note(what: &str, d: &InertiaDecision) -> Option<String> {
    if !d.certified {
        let worst = d.backward_errors.iter().cloned().fold(0.0, f64::max);
        return Some(format!(
            "rank of {what} is not certified: a factorization's estimated backward error ({worst:.3e}) exceeds \
             {CERTIFY_FRACTION} x its shift (shifts {:.3e}, {:.3e}); the counts {} / {} may be wrong",
            d.lower_shift, d.upper_shift, d.below_lower, d.below_upper
        ));
    }
    if d.below_lower != d.below_upper {
        return Some(format!(
            "rank of {what} is ambiguous: {} singular value(s) lie in [{:.3e}, {:.3e}), within {}x of the cut {:.3e} \
             (counts below the window ends: {} and {})",
            d.below_upper - d.below_lower,
            d.lower_shift,
            d.upper_shift,
            AMBIGUITY_FACTOR,
            d.tolerance,
            d.below_lower,
            d.below_upper
        ));
    }
    None
}

pub fn analyze_sparse(f: &Formation, rtol: f64) -> Result<SparseAnalysis> {
    analyze_sparse_parts(f, rtol, true, true)
}

/// `with_persistence = false` skips L_B; `with_eigenvalue = false` skips the rigidity eigenvalue.
pub fn analyze_sparse_parts(f: &Formation, rtol: f64, with_persistence: bool, with_eigenvalue: bool) -> Result<SparseAnalysis> {
    if !(rtol.is_finite() && (SPARSE_MIN_RTOL..1e-2).contains(&rtol)) {
        return Err(BearingError::invalid(format!(
            "sparse rtol (a relative cut on singular values, as in the dense path) must be in \
             [{SPARSE_MIN_RTOL:e}, 1e-2); got {rtol}"
        )));
    }
    let (n, d) = (f.n(), f.d());
    let rigid_rank = d * n - d - 1;
    let k = trivial_motions(f);
    let mut notes = Vec::new();
    // Group an agent's d unknowns with the rows it owns: its d equations of L_B, and the d rows of
    // R_B of each edge it measures.
    let agent_cols: Vec<usize> = (0..d * n).map(|c| c / d).collect();
    let edge_rows: Vec<usize> = (0..(d - 1) * f.m()).map(|r| f.edges()[r / (d - 1)][0]).collect();
    let (rigidity, mut factorizations, mut max_factor_entries) =
        sparse_rank(&compressed_rigidity_matrix(f), rtol, &agent_cols, &edge_rows, n)?;
    notes.extend(decision_note("R_B", &rigidity));
    let infinitesimally_rigid = rigidity.rank == rigid_rank;
    let mut ambiguous = rigidity.ambiguous;
    let (laplacian, persistent, kappa) = if with_persistence {
        let (laplacian, count, entries) = sparse_rank(&bearing_laplacian(f), rtol, &agent_cols, &agent_cols, n)?;
        factorizations += count;
        max_factor_entries = max_factor_entries.max(entries);
        notes.extend(decision_note("L_B", &laplacian));
        let local = local_persistence(f);
        if !local.near_degenerate_agents.is_empty() {
            notes.push(format!(
                "{} agent(s) have nearly collinear out-bearings (local rank decision of D_i near its cut {LOCAL_RTOL:e}), \
                 first: {:?}",
                local.near_degenerate_agents.len(),
                &local.near_degenerate_agents[..local.near_degenerate_agents.len().min(5)]
            ));
        }
        let contradiction = laplacian.rank > rigidity.rank;
        if contradiction {
            notes.push(format!(
                "numerical ranks contradict Theorem 3 (rank L_B = {} > rank R_B = {}): the formation is too \
                 ill-conditioned for this tolerance",
                laplacian.rank, rigidity.rank
            ));
        }
        ambiguous |= laplacian.ambiguous || contradiction || !local.near_degenerate_agents.is_empty();
        let persistent = laplacian.rank == rigidity.rank;
        (Some(laplacian), Some(persistent), local.kappa)
    } else {
        notes.push("persistence not computed (rigidity only)".into());
        (None, None, 0)
    };
    if rigidity.rank > rigid_rank {
        notes.push(format!(
            "numerical rank of R_B ({}) exceeds dn - d - 1 = {rigid_rank} (Lemma 1): too ill-conditioned for this tolerance",
            rigidity.rank
        ));
        ambiguous = true;
    }
    let rigidity_eigenvalues =
        if with_eigenvalue && infinitesimally_rigid && !rigidity.ambiguous { Some(rigidity_eigenvalues(f, &k)?) } else { None };
    Ok(SparseAnalysis {
        rigidity,
        laplacian,
        trivial_motions: k,
        rigid_rank,
        infinitesimally_rigid,
        persistent,
        rigidity_eigenvalues,
        kappa,
        ambiguous,
        notes,
        factorizations,
        max_factor_entries,
    })
}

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

}

/// Assembles a sum over stars of local symmetric matrices: `stars_agents(i)` returns agent i and
/// its out-neighbours, `local(i)` the (d * len)^2 row-major local matrix, which couples only the
/// centre with each neighbour.
fn assemble<F>(n: usize, d: usize, stars_agents: &(dyn Fn(usize) -> Vec<usize> + Sync), local: F) -> BlockSymmetric
where
    F: Fn(usize) -> Vec<f64> + Sync,
{
    let mut lists: Vec<Vec<usize>> = (0..n).map(|i| vec![i]).collect();
    for i in 0..n {
        let ag = stars_agents(i);
        for (s, &a) in ag.iter().enumerate() {
            for (t, &b) in ag.iter().enumerate() {
                if s != t && (s == 0 || t == 0) {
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
                    if !(s == 0 || t == 0 || s == t) {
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
    assemble(n, d, &agents, |i| {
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

/// Estimate of the largest |eigenvalue| of a symmetric operator by Lanczos with full
/// reorthogonalization (matvecs only); a lower bound that converges fast for extreme eigenvalues.
pub fn largest_abs_eigenvalue(n: usize, matvec: &dyn Fn(&[f64]) -> Vec<f64>, steps: usize) -> f64 {
    let steps = steps.min(n);
    let mut rng = XorShift(0x9E37_79B9_7F4A_7C15);
    let mut q: Vec<Vec<f64>> = Vec::new();
    let mut v: Vec<f64> = (0..n).map(|_| rng.next_f64() - 0.5).collect();
    normalize(&mut v);
    let mut alpha = Vec::new();
    let mut beta: Vec<f64> = Vec::new();
    for _ in 0..steps {
        let mut w = matvec(&v);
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
    ev.iter().fold(0.0, |m: f64, x| m.max(x.abs()))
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

/// Dense fallback for small matrices: the `wanted` smallest eigenvalues of
/// (I - K K^T) A (I - K K^T) beyond the `known` deflated zeros, normalized by `scale`.
fn dense_small_eigenvalues(a: &BlockSymmetric, k: &Mat<f64>, scale: f64, wanted: usize) -> Result<Vec<f64>> {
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
    Ok(ev[known..].iter().take(wanted).map(|l| l / scale).collect())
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
    wanted: usize,
) -> Result<(Vec<f64>, Vec<f64>, usize)> {
    let free = dim - k.ncols();
    let max_blocks = (160 / b).max(3).min(free.div_ceil(b));
    let mut rng = XorShift(0x2545_F491_4F6C_DD1D ^ (b as u64));
    let mut x = Mat::from_fn(dim, b, |_, _| rng.next_f64() - 0.5);
    orthonormalize(&mut x, &[k]);
    let mut basis: Vec<Mat<f64>> = vec![x];
    let mut h_cols: Vec<Mat<f64>> = Vec::new(); // V^T B V_j for every block j
    let mut solves = 0;
    let wanted = wanted.min(free);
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
        let want = wanted.min(m);
        let converged = (0..want).all(|i| res[i] <= 1e-8 * lam[i].abs());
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::{analyze_dense, csr_to_dense, Analysis};
    use crate::assembly::unscaled_rigidity_matrix;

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

    /// Each agent measures its `k` nearest neighbours (brute force).
    fn knn_formation(seed: u64, n: usize, d: usize, k: usize) -> Formation {
        let mut rng = XorShift(seed.wrapping_mul(0x2545_F491_4F6C_DD1D) | 1);
        let p: Vec<f64> = (0..n * d).map(|_| rng.next_f64()).collect();
        let mut e = Vec::new();
        for i in 0..n {
            let mut dist: Vec<(f64, usize)> = (0..n)
                .filter(|&j| j != i)
                .map(|j| ((0..d).map(|a| (p[i * d + a] - p[j * d + a]).powi(2)).sum::<f64>(), j))
                .collect();
            dist.sort_by(|a, b| a.0.partial_cmp(&b.0).unwrap());
            for &(_, j) in dist.iter().take(k) {
                e.extend_from_slice(&[i as i64, j as i64]);
            }
        }
        Formation::new(p, d, &e).unwrap()
    }

    fn assert_agrees_with_dense(f: &Formation) -> (Analysis, SparseAnalysis) {
        let dense = analyze_dense(f, DEFAULT_RTOL).unwrap();
        let sparse = analyze_sparse(f, SPARSE_DEFAULT_RTOL).unwrap();
        assert!(!dense.ambiguous && !sparse.ambiguous, "{:?} {:?} {:?}", dense.notes, sparse.notes, sparse.rigidity);
        let lap = sparse.laplacian.as_ref().unwrap();
        assert_eq!(sparse.rigidity.rank, dense.rigidity.rank, "rank R_B");
        assert_eq!(lap.rank, dense.laplacian.rank, "rank L_B");
        assert_eq!(sparse.infinitesimally_rigid, dense.infinitesimally_rigid);
        assert_eq!(sparse.persistent, Some(dense.persistent));
        // The window counts bracket the dense singular values.
        for (dec, sv) in [(&sparse.rigidity, &dense.rigidity.singular_values), (lap, &dense.laplacian.singular_values)] {
            assert_eq!(dec.below_lower, sv.iter().filter(|&&s| s < dec.lower_shift).count());
            assert_eq!(dec.below_upper, sv.iter().filter(|&&s| s < dec.upper_shift).count());
            let smax = sv[0];
            assert!((dec.sigma_max - smax).abs() < 1e-6 * smax, "{} vs {smax}", dec.sigma_max);
        }
        (dense, sparse)
    }

    #[test]
    fn compressed_rigidity_matrix_has_the_singular_values_of_r_b() {
        for (seed, d) in [(1u64, 2usize), (2, 3)] {
            let f = random_formation(seed, 8, d, 0.4);
            let full = csr_to_dense(&crate::assembly::rigidity_matrix(&f)).unwrap().singular_values().unwrap();
            let comp = csr_to_dense(&compressed_rigidity_matrix(&f)).unwrap().singular_values().unwrap();
            for (a, b) in full.iter().zip(&comp) {
                assert!((a - b).abs() < 1e-13 * full[0], "{a} vs {b}");
            }
            // The remaining singular values of the full matrix are the dropped exact zeros.
            assert!(full[comp.len().min(full.len())..].iter().all(|&s| s < 1e-13 * full[0]) || comp.len() >= full.len());
        }
    }

    #[test]
    fn m_is_unscaled_rigidity_gram() {
        let f = random_formation(3, 7, 3, 0.4);
        let r = csr_to_dense(&unscaled_rigidity_matrix(&f)).unwrap();
        let expected = r.transpose() * &r;
        assert!(max_abs_diff(&dense_of(&symmetric_bearing_laplacian(&f)), &expected) < 1e-13);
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
        assert_eq!(verdicts, vec![(true, Some(true)), (true, Some(false)), (false, Some(true))]);
        let p = [0.0, 4.0, 8.0 / 3.0, 0.0, 0.0, 0.0, -8.0 / 3.0, 0.0];
        let (_, s) = assert_agrees_with_dense(&Formation::new(p.to_vec(), 2, &[0, 3, 0, 1, 2, 1, 2, 3]).unwrap());
        assert!(!s.infinitesimally_rigid && s.persistent == Some(false));
        assert_eq!((s.rigidity.rank, s.laplacian.unwrap().rank), (4, 3));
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
    fn knn_digraphs_with_many_extra_null_vectors_match_dense() {
        // 3-NN and 4-NN digraphs in R^3: L_B has dozens of extra null vectors.
        for (seed, n, k) in [(1u64, 150usize, 3usize), (2, 200, 4), (3, 120, 2)] {
            let f = knn_formation(seed, n, 3, k);
            let (dense, s) = assert_agrees_with_dense(&f);
            assert!(dense.laplacian.nullity() > dense.rigidity.nullity(), "not a persistence-breaking case");
            assert!(s.laplacian.unwrap().nullity() > 20);
        }
    }

    #[test]
    fn rigidity_eigenvalue_is_smallest_nonzero_eigenvalue_of_normalized_m() {
        for f in [random_formation(11, 9, 3, 0.5), knn_formation(4, 150, 2, 4)] {
            let s = analyze_sparse(&f, SPARSE_DEFAULT_RTOL).unwrap();
            assert!(s.infinitesimally_rigid, "{:?}", s.rigidity);
            let m = dense_of(&symmetric_bearing_laplacian(&f));
            let ev = m.self_adjoint_eigenvalues(Side::Lower).unwrap();
            let max = ev[ev.len() - 1];
            let expected = ev[f.d() + 1] / max;
            let got = s.rigidity_eigenvalue().unwrap();
            assert!((got - expected).abs() < 1e-6 * expected, "{got} vs {expected}");
            let r = s.rigidity_eigenvalues.unwrap();
            assert!((r.lambda_max - max).abs() < 1e-8 * max);
        }
    }

    #[test]
    fn kappa_counts_local_room() {
        // Fig. 5(a): agent 2 (index 1) has out-neighbours 1 and 3 (two bearings: rank D = 2,
        // 2 (d - 1) = 2): kappa 0 everywhere. Fig. 5(b): agent 3 sees 2 and 4 collinearly:
        // rank D_3 = 1, kappa 1.
        let fig5a = Formation::new(SQUARE.to_vec(), 2, &[0, 3, 1, 0, 1, 2, 2, 3, 1, 3]).unwrap();
        assert_eq!(local_persistence(&fig5a).kappa, 1);
        let p = [0.0, 4.0, 8.0 / 3.0, 0.0, 0.0, 0.0, -8.0 / 3.0, 0.0];
        let fig5b = Formation::new(p.to_vec(), 2, &[0, 3, 0, 1, 2, 1, 2, 3]).unwrap();
        assert_eq!(local_persistence(&fig5b).kappa, 1);
    }

    #[test]
    fn near_cut_singular_value_is_ambiguous_with_both_counts() {
        // Two agents far apart plus one nearly on their line: R_B has a singular value ~1e-10 of
        // sigma_max, inside the window; the sparse path must say so and report both counts.
        let eps = 3e-10;
        let p = vec![0.0, 0.0, 1.0, 0.0, 2.0, eps];
        let f = Formation::new(p, 2, &[0, 1, 1, 2, 0, 2]).unwrap();
        let dense = analyze_dense(&f, DEFAULT_RTOL).unwrap();
        let s = analyze_sparse(&f, SPARSE_DEFAULT_RTOL).unwrap();
        assert!(dense.rigidity.ambiguous);
        assert!(s.rigidity.ambiguous && s.ambiguous);
        assert_eq!(s.rigidity.below_upper, s.rigidity.below_lower + 1);
        assert_eq!(s.rigidity.rank, dense.rigidity.rank);
        assert!(s.notes.iter().any(|n| n.contains("ambiguous")), "{:?}", s.notes);
    }

    #[test]
    fn rejects_bad_rtol() {
        let f = Formation::new(SQUARE.to_vec(), 2, &[0, 1]).unwrap();
        assert!(analyze_sparse(&f, 1e-16).is_err());
        assert!(analyze_sparse(&f, f64::NAN).is_err());
        assert!(analyze_sparse(&f, 0.5).is_err());
    }

    #[test]
    fn empty_graph_is_flexible_and_unambiguous() {
        let f = Formation::new(SQUARE.to_vec(), 2, &[]).unwrap();
        let s = analyze_sparse(&f, SPARSE_DEFAULT_RTOL).unwrap();
        assert_eq!((s.rigidity.rank, s.laplacian.as_ref().unwrap().rank), (0, 0));
        assert!(!s.infinitesimally_rigid && s.persistent == Some(true) && !s.ambiguous);
    }
}
#[cfg(test)]
mod probe {
    use super::*;
    #[test]
    fn probe_jw() {
        let f = tests_knn(2, 200, 3, 4);
        let n = f.n(); let d = 3;
        let agent: Vec<usize> = (0..d * n).map(|c| c / d).collect();
        let b = bearing_laplacian(&f);
        let g: Vec<usize> = agent.iter().chain(&agent).copied().collect();
        let jw = jordan_wielandt(&b).unwrap();
        let smax = largest_abs_eigenvalue(jw.dim, &|x| jw.matvec(x), 30);
        for grouped in [false, true] {
            let jw = jordan_wielandt(&b).unwrap();
            let c = if grouped { InertiaCounter::new_grouped(jw, &g, n).unwrap() } else { InertiaCounter::new(jw).unwrap() };
            for s in [1e-12, 1e-10, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3] {
                let r = c.count_below(s * smax).unwrap();
                eprintln!("L_B grouped {grouped} shift {s:e}: below {} bw/shift {:.3e} 2x2 {} maxl {:.3e}", r.below() as i64 - 600, r.backward_error / (s * smax), r.two_by_two_pivots, r.max_l);
            }
        }
        let m = symmetric_bearing_laplacian(&f);
        let (cp, ri, v) = m.lower_csc(0.0);
        let mut e = vec![];
        for c in 0..m.dim { for t in cp[c]..cp[c+1] { e.push((ri[t], c, v[t])); } }
        let ms = SymmetricLower::from_lower_entries(m.dim, e).unwrap();
        let lmax = largest_abs_eigenvalue(ms.dim, &|x| ms.matvec(x), 30);
        let c = InertiaCounter::new(ms).unwrap();
        for s in [1e-16, 1e-14, 1e-13, 1e-12, 1e-10, 1e-8, 1e-6] {
            let r = c.count_below(s * lmax).unwrap();
            eprintln!("M shift {s:e}: below {} bw/shift {:.3e} 2x2 {} maxl {:.3e}", r.below(), r.backward_error / (s * lmax), r.two_by_two_pivots, r.max_l);
        }
    }
    fn tests_knn(seed: u64, n: usize, d: usize, k: usize) -> Formation {
        let mut rng = XorShift(seed.wrapping_mul(0x2545_F491_4F6C_DD1D) | 1);
        let p: Vec<f64> = (0..n * d).map(|_| rng.next_f64()).collect();
        let mut e = Vec::new();
        for i in 0..n {
            let mut dist: Vec<(f64, usize)> = (0..n).filter(|&j| j != i)
                .map(|j| ((0..d).map(|a| (p[i * d + a] - p[j * d + a]).powi(2)).sum::<f64>(), j)).collect();
            dist.sort_by(|a, b| a.0.partial_cmp(&b.0).unwrap());
            for &(_, j) in dist.iter().take(k) { e.extend_from_slice(&[i as i64, j as i64]); }
        }
        Formation::new(p, d, &e).unwrap()
    }
}
