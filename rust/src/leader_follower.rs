//! Leader-follower algebra of the bearing Laplacian (Zhao & Zelazo, TAC 2016 / Automatica 2016;
//! `theory.md`, "Leader–follower and localization").
//!
//! Partition the agents into leaders l (positions given) and followers f, and order the
//! followers by agent index. With the rows and columns of L_B split accordingly,
//!
//! ```text
//!     pdot_f = -(L_ff p_f + L_fl p_l)
//! ```
//!
//! is the follower part of the control law (3). With fixed leaders it converges globally iff
//! -L_ff is Hurwitz, to p_f* = -L_ff^{-1} L_fl p_l; the target is *unique* given the leaders'
//! positions (the formation is "localizable") iff L_ff is nonsingular. For undirected formations
//! L_ff is symmetric positive semidefinite, so both conditions coincide; for an infinitesimally
//! rigid undirected formation it is positive definite with >= 2 leaders and singular with one
//! (scaling about the leader is a free motion). Leaders moving with a common velocity v are
//! followed with the steady-state lag e_ss = -L_ff^{-1} (1 ⊗ v).
//!
//! Bearing-only network localization ([`localize`]) is the same algebra on the *symmetrized*
//! Laplacian of measured bearings: minimizing sum_k |P_{g_k}(p_i - p_j)|^2 over the free nodes
//! with the anchors fixed gives the normal equations L_ff(g) p_f = -L_fa(g) p_a, i.e. the
//! leader-follower target of an undirected formation whose projections come from the
//! measurements. One type ([`LeaderFollower`]) serves both.
//!
//! Numerics:
//! - L_ff and L_fl are assembled as CSR (dense d x d blocks, explicit zeros kept), never dense.
//! - Localizability is a rank decision on L_ff with the library's evidence (`analysis::Decision`):
//!   a verified dense SVD (`rank::null_space`) when n_f d <= [`DENSE_DECISION_MAX_DIM`], else
//!   counts of singular values below the ends of the ambiguity window by the inertia of sparse
//!   LBL^T factorizations (`sparse_analysis::SingularValueCounter`): of L_ff itself when it is
//!   symmetric (its eigenvalues are its singular values), of the Jordan-Wielandt matrix
//!   [[0, L_ff^T], [L_ff, 0]] otherwise. Cut rtol * sigma_max(L_ff), window as on every path.
//!   For symmetric L_ff one Cholesky of L_ff - s I at the window's upper end s comes first: when
//!   it succeeds and is accurate, every eigenvalue exceeds s and the decision needs no count
//!   (the common localizable case; the counts decide otherwise), and that factor preconditions
//!   conjugate gradients for the solves. The factorization's elimination order keeps each
//!   follower's d unknowns together (AMD on the followers' graph or geometric nested dissection,
//!   the cheaper), analysed once for every factor of L_ff.
//! - Solves use a sparse Cholesky (symmetric) or a sparse LU with partial pivoting (directed),
//!   factored once and cached; each solution is checked by its residual (iterative refinement
//!   when needed) and refused when it is not accurate.

use crate::analysis::{Decision, Method};
use crate::assembly::{Csr, RelabelledCsr};
use crate::error::{try_vec, BearingError, Result};
use crate::exact::{ExactStability, IntMatrix, RationalFormation};
use crate::formation::Formation;
use crate::inertia::grouped_elimination_flops;
use crate::inertia::{InertiaCounter, SymmetricLower};
use crate::kernels::projection_into;
use crate::ordering::{amd_order, breadth_first_order, nested_dissection, AgentGraph};
use crate::rank::InertiaDecision;
use crate::rank::{null_space, CountRoute, DEFAULT_RTOL};
use crate::reductions::dot;
use crate::sparse_analysis::{
    jordan_wielandt, largest_abs_eigenvalue, SingularValueCounter, CERTIFY_FRACTION,
    SPARSE_DEFAULT_WINDOW,
};
use crate::sparse_llt::CheckedLlt;
use faer::c64;
use faer::linalg::solvers::Solve;
use faer::sparse::linalg::cholesky::{SymbolicCholesky, SymmetricOrdering};
use faer::sparse::linalg::solvers::{Lu, SymbolicLu};
use faer::sparse::linalg::LuError;
use faer::sparse::FaerError;
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{MatMut, Side};
use rayon::prelude::*;
use std::sync::Arc;
use std::sync::OnceLock;

/// Largest n_f d for which localizability is decided by a dense verified SVD of L_ff (its
/// singular values are then reported); above it the sparse inertia counts decide.
pub const DENSE_DECISION_MAX_DIM: usize = 600;
/// Largest n_f d for the dense eigen-solve of `stability()` (O((n_f d)^3)).
pub const STABILITY_MAX_DIM: usize = crate::stability::EIGEN_MAX_DIM;
/// A solution x of L_ff x = b is accepted when ||L_ff x - b||_inf <= this *
/// (||L_ff||_inf ||x||_inf + ||b||_inf) (backward-stable solves give ~eps times a modest growth).
pub const SOLVE_RESIDUAL_RTOL: f64 = 1e-10;
/// Lanczos steps for sigma_max.
const LANCZOS_STEPS: usize = 60;
/// From this many unknowns on, products with L_ff run on a copy of it in a spatially local
/// order ([`RelabelledCsr`]): in the followers' input order each product's gathers miss the
/// caches (at 10^6 agents in R^2 the 60 Lanczos products took ~11 s of one core).
const LOCAL_PRODUCT_MIN_DIM: usize = 1 << 17;
/// Power-iteration steps of the shifted factor's contraction estimate (as for the backward
/// error of the inertia counts).
const CONTRACTION_STEPS: usize = 8;
/// Most conjugate-gradient steps preconditioned by the shifted factor before L_ff itself is
/// factored.
const SHIFTED_REFINEMENT_STEPS: usize = 30;

/// Options of the localizability decision.
#[derive(Debug, Clone, Copy)]
pub struct DecisionOptions {
    /// Auto: dense SVD for n_f d <= [`DENSE_DECISION_MAX_DIM`], sparse counts above.
    pub method: Method,
    pub rtol: f64,
    pub window: f64,
}

impl Default for DecisionOptions {
    fn default() -> Self {
        DecisionOptions {
            method: Method::Auto,
            rtol: DEFAULT_RTOL,
            window: SPARSE_DEFAULT_WINDOW,
        }
    }
}

impl DecisionOptions {
    pub fn validate(&self) -> Result<()> {
        crate::analysis::validate_cut(self.rtol, self.window)
    }
}

enum Factor {
    /// Cholesky of L_ff - shift I. shift = 0: of L_ff itself. shift > 0: the factor that
    /// certified the localizability decision ([`LeaderFollower::decide_by_shifted_cholesky`]),
    /// reused as the preconditioner of the conjugate gradients in `solve` (no second
    /// factorization).
    Llt { llt: CheckedLlt, shift: f64 },
    /// LU of L_ff^T (the CSR arrays of L_ff read as CSC); L_ff x = b is its transpose solve.
    LuOfTranspose(Box<Lu<usize, f64>>),
}

/// Followers' block of the bearing Laplacian and its coupling to the leaders, with cached
/// localizability decision and factorization.
pub struct LeaderFollower {
    n: usize,
    d: usize,
    leaders: Vec<usize>,
    followers: Vec<usize>,
    /// L_ff is symmetric (undirected formation or symmetrized measurements).
    symmetric: bool,
    l_ff: Csr,
    l_fl: Csr,
    options: DecisionOptions,
    /// Followers' positions (row-major n_f x d) when known (a formation's, not measurements'):
    /// they give the geometric nested dissection, one candidate order of the Cholesky.
    follower_positions: Option<Vec<f64>>,
    decision: OnceLock<std::result::Result<Decision, BearingError>>,
    /// L_ff in a local order of the followers, for its products (None below
    /// `local_product_min_dim` unknowns).
    local_l_ff: OnceLock<std::result::Result<Option<RelabelledCsr>, BearingError>>,
    /// `LOCAL_PRODUCT_MIN_DIM` (the tests lower it to reach the local products on small L_ff).
    local_product_min_dim: usize,
    /// The symbolic Cholesky analysis of L_ff (its fill-reducing order), shared by the shifted
    /// and the unshifted factor.
    symbolic: OnceLock<std::result::Result<Arc<SymbolicCholesky<usize>>, BearingError>>,
    factor: OnceLock<std::result::Result<Factor, BearingError>>,
    /// The factorization of L_ff itself, made only when the conjugate gradients on the shifted
    /// factor did not converge (a breakdown, or more than SHIFTED_REFINEMENT_STEPS steps).
    unshifted_factor: OnceLock<std::result::Result<Factor, BearingError>>,
}

/// The value of `cell`, computed once; an interrupted computation is not cached (the next call
/// computes it again), every other error is.
fn cached<T>(
    cell: &OnceLock<std::result::Result<T, BearingError>>,
    compute: impl FnOnce() -> Result<T>,
) -> Result<&T> {
    if cell.get().is_none() {
        let value = compute();
        if matches!(value, Err(BearingError::Interrupted)) {
            return Err(BearingError::Interrupted);
        }
        let _ = cell.set(value);
    }
    cell.get()
        .expect("set above")
        .as_ref()
        .map_err(|e| e.clone())
}

/// Validated leaders (in the given order) and the sorted followers.
pub fn split_agents(n: usize, leaders: &[i64], what: &str) -> Result<(Vec<usize>, Vec<usize>)> {
    if leaders.is_empty() {
        return Err(BearingError::invalid(format!(
            "at least one {what} is needed (got none)"
        )));
    }
    let mut is_leader = vec![false; n];
    let mut out = Vec::with_capacity(leaders.len());
    for (k, &l) in leaders.iter().enumerate() {
        if l < 0 || l as u64 >= n as u64 {
            return Err(BearingError::invalid(format!(
                "{what} {k} is agent {l}, out of range 0..{n}"
            )));
        }
        let l = l as usize;
        if std::mem::replace(&mut is_leader[l], true) {
            return Err(BearingError::invalid(format!(
                "agent {l} is listed twice as a {what}"
            )));
        }
        out.push(l);
    }
    let followers: Vec<usize> = (0..n).filter(|&i| !is_leader[i]).collect();
    if followers.is_empty() {
        return Err(BearingError::invalid(format!(
            "every agent is a {what}: there are no followers to place"
        )));
    }
    Ok((out, followers))
}

/// Row-block of one follower: (column block, d x d row-major block), sorted, duplicates summed.
type BlockRow = Vec<(usize, Vec<f64>)>;

fn merge_blocks(mut row: BlockRow) -> BlockRow {
    row.sort_unstable_by_key(|b| b.0);
    let mut out: BlockRow = Vec::with_capacity(row.len());
    for (c, b) in row {
        match out.last_mut() {
            Some((lc, lb)) if *lc == c => lb.iter_mut().zip(&b).for_each(|(x, y)| *x += y),
            _ => out.push((c, b)),
        }
    }
    out
}

/// CSR of block rows (d rows per block row, every block dense d x d).
fn csr_from_block_rows(rows: &[BlockRow], d: usize, ncols: usize) -> Result<Csr> {
    let nrows = rows.len() * d;
    let blocks: usize = rows.iter().map(|r| r.len()).sum();
    let nnz = blocks
        .checked_mul(d * d)
        .ok_or_else(|| BearingError::too_large("L_ff has too many entries"))?;
    let mut indptr = try_vec(0usize, nrows + 1, "CSR row pointers")?;
    let mut indices = try_vec(0usize, nnz, "CSR column indices")?;
    let mut data = try_vec(0.0f64, nnz, "CSR values")?;
    let mut t = 0;
    for (r, row) in rows.iter().enumerate() {
        for a in 0..d {
            for (c, b) in row {
                for e in 0..d {
                    indices[t] = c * d + e;
                    data[t] = b[a * d + e];
                    t += 1;
                }
            }
            indptr[r * d + a + 1] = t;
        }
    }
    Ok(Csr {
        nrows,
        ncols,
        indptr,
        indices,
        data,
    })
}

impl LeaderFollower {
    /// L_ff and L_fl of `f`'s bearing Laplacian: every edge (i, j) adds P_{g_ij} at (i, i) and
    /// -P_{g_ij} at (i, j) (eq. (4)); only follower rows are kept.
    pub fn new(f: &Formation, leaders: &[i64], options: DecisionOptions) -> Result<Self> {
        options.validate()?;
        let (n, d) = (f.n(), f.d());
        // Every edge with its reverse (also true for an empty graph): L_ff is symmetric.
        let symmetric = crate::stability::is_symmetric_digraph(f);
        let mut lf = Self::assemble(n, d, leaders, symmetric, options, "leader", |i, push| {
            for &k in f.out_edges(i) {
                push(f.edges()[k][1], &f.edge_vectors()[k * d..(k + 1) * d]);
            }
        })?;
        if symmetric {
            let p = f.positions();
            let mut fp = try_vec(0.0, lf.followers.len() * d, "follower positions")?;
            for (r, &i) in lf.followers.iter().enumerate() {
                fp[r * d..(r + 1) * d].copy_from_slice(&p[i * d..(i + 1) * d]);
            }
            lf.follower_positions = Some(fp);
        }
        Ok(lf)
    }

    /// The symmetrized Laplacian of measured directions: edge k = (i, j) with direction g_k (any
    /// nonzero multiple) adds P_{g_k} to (i, i), (j, j) and -P_{g_k} to (i, j), (j, i). `edges`
    /// and `directions` must be validated by the caller (see [`localize`]).
    pub fn from_directions(
        n: usize,
        d: usize,
        edges: &[[usize; 2]],
        directions: &[f64],
        anchors: &[i64],
        options: DecisionOptions,
    ) -> Result<Self> {
        options.validate()?;
        // Undirected adjacency: for each node, (neighbour, edge) pairs, by counting sort.
        let mut start = try_vec(0usize, n + 1, "adjacency")?;
        for &[i, j] in edges {
            start[i + 1] += 1;
            start[j + 1] += 1;
        }
        for i in 0..n {
            start[i + 1] += start[i];
        }
        let mut fill = start.clone();
        let mut adj = try_vec((0usize, 0usize), 2 * edges.len(), "adjacency")?;
        for (k, &[i, j]) in edges.iter().enumerate() {
            adj[fill[i]] = (j, k);
            fill[i] += 1;
            adj[fill[j]] = (i, k);
            fill[j] += 1;
        }
        Self::assemble(n, d, anchors, true, options, "anchor", |i, push| {
            for &(j, k) in &adj[start[i]..start[i + 1]] {
                push(j, &directions[k * d..(k + 1) * d]);
            }
        })
    }

    fn assemble<F>(
        n: usize,
        d: usize,
        leaders: &[i64],
        symmetric: bool,
        options: DecisionOptions,
        what: &str,
        neighbours: F,
    ) -> Result<Self>
    where
        F: Fn(usize, &mut dyn FnMut(usize, &[f64])) + Sync,
    {
        let (leaders, followers) = split_agents(n, leaders, what)?;
        // Position of each agent among the followers (usize::MAX for leaders) and leaders.
        const LEADER: usize = usize::MAX;
        let mut follower_pos = try_vec(LEADER, n, "follower index")?;
        for (r, &i) in followers.iter().enumerate() {
            follower_pos[i] = r;
        }
        let mut leader_pos = try_vec(LEADER, n, "leader index")?;
        for (q, &l) in leaders.iter().enumerate() {
            leader_pos[l] = q;
        }
        let rows: Vec<(BlockRow, BlockRow)> = followers
            .par_iter()
            .enumerate()
            .map(|(r, &i)| {
                let mut diag = vec![0.0; d * d];
                let (mut ff, mut fl): (BlockRow, BlockRow) = (Vec::new(), Vec::new());
                let mut p = vec![0.0; d * d];
                neighbours(i, &mut |j, e| {
                    projection_into(e, &mut p);
                    diag.iter_mut().zip(&p).for_each(|(x, y)| *x += y);
                    let minus: Vec<f64> = p.iter().map(|v| -v).collect();
                    if follower_pos[j] != LEADER {
                        ff.push((follower_pos[j], minus));
                    } else {
                        fl.push((leader_pos[j], minus));
                    }
                });
                ff.push((r, diag));
                (merge_blocks(ff), merge_blocks(fl))
            })
            .collect();
        let (ff_rows, fl_rows): (Vec<BlockRow>, Vec<BlockRow>) = rows.into_iter().unzip();
        let l_ff = csr_from_block_rows(&ff_rows, d, followers.len() * d)?;
        drop(ff_rows);
        let l_fl = csr_from_block_rows(&fl_rows, d, leaders.len() * d)?;
        Ok(LeaderFollower {
            n,
            d,
            leaders,
            followers,
            symmetric,
            l_ff,
            l_fl,
            options,
            follower_positions: None,
            decision: OnceLock::new(),
            local_l_ff: OnceLock::new(),
            local_product_min_dim: LOCAL_PRODUCT_MIN_DIM,
            symbolic: OnceLock::new(),
            factor: OnceLock::new(),
            unshifted_factor: OnceLock::new(),
        })
    }

    pub fn n(&self) -> usize {
        self.n
    }
    pub fn d(&self) -> usize {
        self.d
    }
    pub fn leaders(&self) -> &[usize] {
        &self.leaders
    }
    pub fn followers(&self) -> &[usize] {
        &self.followers
    }
    pub fn symmetric(&self) -> bool {
        self.symmetric
    }
    pub fn options(&self) -> DecisionOptions {
        self.options
    }
    /// L_ff: (n_f d) x (n_f d), row k d + a = coordinate a of the k-th follower.
    pub fn follower_laplacian(&self) -> &Csr {
        &self.l_ff
    }
    /// L_fl: (n_f d) x (n_l d), leaders' column blocks in the order of [`Self::leaders`].
    pub fn coupling(&self) -> &Csr {
        &self.l_fl
    }
    fn dim(&self) -> usize {
        self.l_ff.nrows
    }

    /// The rank decision on L_ff (computed once).
    pub fn decision(&self) -> Result<&Decision> {
        cached(&self.decision, || self.decide())
    }

    /// L_ff nonsingular per [`Self::decision`].
    pub fn localizable(&self) -> Result<bool> {
        Ok(self.decision()?.rank() == self.dim())
    }

    fn decide(&self) -> Result<Decision> {
        let DecisionOptions {
            method,
            rtol,
            window,
        } = self.options;
        let dim = self.dim();
        let dense = match method {
            Method::Dense => true,
            Method::Sparse => false,
            Method::Auto => dim <= DENSE_DECISION_MAX_DIM,
        };
        if dense {
            let a = crate::analysis::csr_to_dense(&self.l_ff)?;
            let (decision, _) = null_space(a.as_ref(), rtol)?;
            return Ok(Decision::Dense(decision));
        }
        // For a symmetric PSD L_ff sigma_max = lambda_max (estimated once, also for the counts
        // when the shifted Cholesky does not decide); for J(L_ff) the largest |eigenvalue| is
        // sigma_max(L_ff).
        let mut symmetric_sigma_max = None;
        if self.symmetric {
            // The symbolic analysis (the two candidate orderings, side by side) needs no shift;
            // the Lanczos steps (matvecs) run beside it.
            let (sigma_max, symbolic) = crate::interrupt::join(
                || {
                    largest_abs_eigenvalue(
                        dim,
                        &|x| self.l_ff_product_in_any_labels(x),
                        LANCZOS_STEPS,
                    )
                },
                || self.symbolic().map(|_| ()),
            );
            symbolic?;
            let sigma_max = sigma_max?;
            if let Some(decision) = self.decide_by_shifted_cholesky(sigma_max, rtol, window)? {
                return Ok(Decision::Sparse(decision));
            }
            symmetric_sigma_max = Some(sigma_max);
        }
        let d = self.d;
        let (route, matrix, group_of, groups) = if self.symmetric {
            let lower = self.lower_entries();
            let m = SymmetricLower::from_lower_entries(dim, lower)?;
            let groups: Vec<usize> = (0..dim).map(|u| u / d).collect();
            (CountRoute::Symmetric, m, groups, dim / d)
        } else {
            let m = jordan_wielandt(&self.l_ff)?;
            // Each follower's unknowns and equations in one pivot block (as for J(L_B)).
            let groups: Vec<usize> = (0..2 * dim).map(|u| (u % dim) / d).collect();
            (CountRoute::JordanWielandt, m, groups, dim / d)
        };
        let sigma_max = match symmetric_sigma_max {
            Some(s) => s,
            None => largest_abs_eigenvalue(matrix.dim, &|x| matrix.matvec(x), LANCZOS_STEPS)?,
        };
        let counter = InertiaCounter::new_grouped(matrix, &group_of, groups)?;
        let counter = SingularValueCounter::new(route, dim, dim, counter);
        let (decision, _) = counter.decide(sigma_max, rtol, window, 0)?;
        Ok(Decision::Sparse(decision))
    }

    /// Lower-triangle entries (row >= col) of the symmetric L_ff.
    fn lower_entries(&self) -> Vec<(usize, usize, f64)> {
        let a = &self.l_ff;
        (0..a.nrows)
            .into_par_iter()
            .flat_map_iter(|r| {
                (a.indptr[r]..a.indptr[r + 1])
                    .filter(move |&t| a.indices[t] <= r && a.data[t] != 0.0)
                    .map(move |t| (r, a.indices[t], a.data[t]))
            })
            .collect()
    }

    /// Symmetric L_ff, sparse path: one Cholesky of L_ff - s I at the window's upper end
    /// s = window * rtol * sigma_max. When it succeeds and the contraction
    /// rho = ||I - (L^T L)^{-1} (L_ff - s I)|| (power iteration; the similar symmetric matrix
    /// (LL^T)^{-1/2} E (LL^T)^{-1/2} of the factorization error E has the same spectrum) is at most
    /// `CERTIFY_FRACTION`, then L_ff - s I >= (1 - rho) L L^T is positive definite: every
    /// eigenvalue (= singular value) of L_ff exceeds s, so none lies below either end of the
    /// window and L_ff is nonsingular, decided with the full window as gap. This replaces the
    /// two LBL^T inertia counts for the common localizable case, and the factor is kept for the
    /// solves. None (the counts decide) when the factorization fails or is not accurate enough.
    fn decide_by_shifted_cholesky(
        &self,
        sigma_max: f64,
        rtol: f64,
        window: f64,
    ) -> Result<Option<InertiaDecision>> {
        let dim = self.dim();
        let tolerance = rtol * sigma_max;
        let shift = tolerance * window;
        if !(shift.is_finite() && shift > 0.0) {
            return Ok(None);
        }
        let Ok(llt) = self.cholesky(shift) else {
            return Ok(None);
        };
        let rho = self.shifted_contraction(&llt, shift);
        if rho.is_nan() || rho > CERTIFY_FRACTION {
            return Ok(None);
        }
        let mut decision = InertiaDecision::from_counts(
            CountRoute::Symmetric,
            (dim, dim),
            sigma_max,
            (rtol, window),
            (tolerance / window, shift),
            (0, 0),
            None,
            vec![rho],
            true,
        )?;
        decision.note = Some(format!(
            "the Cholesky factorization of L_ff - {shift:.3e} I (the window's upper end) succeeded with \
             ||I - (LL^T)^-1 (L_ff - sI)|| ~ {rho:.1e}: L_ff - sI is positive definite, so every singular \
             value of L_ff is above {shift:.3e}"
        ));
        // The decision's factor serves the solves; first come, first kept.
        let _ = self.factor.set(Ok(Factor::Llt { llt, shift }));
        Ok(Some(decision))
    }

    /// Power-iteration estimate of the spectral radius of I - (LL^T)^{-1} (L_ff - shift I).
    fn shifted_contraction(&self, llt: &CheckedLlt, shift: f64) -> f64 {
        let dim = self.dim();
        let mut rng = crate::rng::SplitMix64::new(0x5EED_1EAD ^ dim as u64);
        let mut v: Vec<f64> = (0..dim).map(|_| rng.unit() - 0.5).collect();
        let mut estimate = f64::INFINITY;
        for _ in 0..CONTRACTION_STEPS {
            let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            if norm == 0.0 {
                return 0.0;
            }
            if !norm.is_finite() {
                return f64::INFINITY;
            }
            v.iter_mut().for_each(|x| *x /= norm);
            let av = self.l_ff_product(&v);
            let mut w: Vec<f64> = av.iter().zip(&v).map(|(a, x)| a - shift * x).collect();
            llt.solve_in_place(MatMut::from_column_major_slice_mut(&mut w, dim, 1));
            let t: Vec<f64> = v.iter().zip(&w).map(|(x, y)| x - y).collect();
            estimate = t.iter().map(|x| x * x).sum::<f64>().sqrt();
            v = t;
        }
        estimate
    }

    /// Lower triangle of L_ff - shift I as CSC (symmetric L_ff): column c = the entries of CSR
    /// row c with col >= c, diagonal first (inserted when not stored), so the pattern does not
    /// depend on the shift.
    fn lower_triangle(&self, shift: f64) -> Result<(Vec<usize>, Vec<usize>, Vec<f64>)> {
        let a = &self.l_ff;
        let dim = a.nrows;
        let right_of = |c: usize| (a.indptr[c]..a.indptr[c + 1]).filter(move |&t| a.indices[t] > c);
        let lengths: Vec<usize> = (0..dim)
            .into_par_iter()
            .with_min_len(4096)
            .map(|c| 1 + right_of(c).count())
            .collect();
        let mut col_ptr = try_vec(0usize, dim + 1, "Cholesky pattern")?;
        for c in 0..dim {
            col_ptr[c + 1] = col_ptr[c] + lengths[c];
        }
        drop(lengths);
        let nnz = col_ptr[dim];
        let mut row_idx = try_vec(0usize, nnz, "Cholesky pattern")?;
        let mut vals = try_vec(0.0f64, nnz, "Cholesky pattern")?;
        let chunks: Vec<_> = crate::assembly::row_chunks_mut(&mut row_idx, &col_ptr)
            .into_iter()
            .zip(crate::assembly::row_chunks_mut(&mut vals, &col_ptr))
            .collect();
        chunks
            .into_par_iter()
            .for_each(|((columns, rows), (_, values))| {
                let mut at = 0;
                for c in columns {
                    let diagonal: f64 = (a.indptr[c]..a.indptr[c + 1])
                        .filter(|&t| a.indices[t] == c)
                        .map(|t| a.data[t])
                        .sum();
                    rows[at] = c;
                    values[at] = diagonal - shift;
                    at += 1;
                    for t in right_of(c) {
                        rows[at] = a.indices[t];
                        values[at] = a.data[t];
                        at += 1;
                    }
                }
            });
        Ok((col_ptr, row_idx, vals))
    }

    /// The symbolic Cholesky analysis of L_ff (computed once). Its elimination order keeps each
    /// follower's d unknowns together and orders the followers by the cheaper (fewer flops) of
    /// AMD on the followers' graph and, when their positions are known, geometric nested
    /// dissection (`ordering`), analysed side by side. Which wins depends on the graph (AMD on the
    /// 8-NN graph of 10^6 random agents in R^2: 7.8e9 against 9.1e9 multiply-adds; nested
    /// dissection on lattices and in R^3); ordering n_f agents is cheaper than AMD on the n_f d
    /// scalar unknowns.
    fn symbolic(&self) -> Result<&Arc<SymbolicCholesky<usize>>> {
        cached(&self.symbolic, || {
            crate::interrupt::check()?;
            let d = self.d;
            let (col_ptr, row_idx, _) = self.lower_triangle(0.0)?;
            let dim = self.dim();
            let pattern = SymbolicSparseColMatRef::new_checked(dim, dim, &col_ptr, None, &row_idx);
            let graph = self.follower_graph();
            // faer's symbolic analysis of the kept order (of each follower's d unknowns in turn).
            let analyse = |order: Vec<usize>| -> Result<SymbolicCholesky<usize>> {
                crate::interrupt::check()?;
                let fwd: Vec<usize> = order.iter().flat_map(|&g| (g * d)..((g + 1) * d)).collect();
                let mut inv = try_vec(0usize, dim, "Cholesky permutation")?;
                for (k, &u) in fwd.iter().enumerate() {
                    inv[u] = k;
                }
                let perm = faer::perm::PermRef::new_checked(&fwd, &inv, dim);
                CheckedLlt::symbolic(pattern, SymmetricOrdering::Custom(perm), "L_ff")
            };
            // Both candidates' orderings are single-threaded: side by side. They are compared by
            // their follower-level elimination count (L_ff's d x d blocks are stored dense, so
            // this is its unknowns' count without amalgamation); only the kept one gets faer's
            // symbolic analysis.
            let sizes = vec![d; graph.n()];
            let (amd, dissected) = crate::interrupt::join(
                || amd_order(&graph),
                || {
                    self.follower_positions
                        .as_ref()
                        .map(|p| nested_dissection(p, d, &graph))
                },
            );
            // AMD unless nested dissection needs fewer flops.
            let amd = amd?;
            let best = match dissected {
                Some(dissected)
                    if grouped_elimination_flops(&graph, &dissected, &sizes)
                        < grouped_elimination_flops(&graph, &amd, &sizes) =>
                {
                    dissected
                }
                _ => amd,
            };
            Ok(Arc::new(analyse(best)?))
        })
    }

    /// y = L_ff x; from `LOCAL_PRODUCT_MIN_DIM` unknowns on, on the copy of L_ff in a local
    /// order of the followers (their Hilbert-curve order when their positions are known, else
    /// breadth-first), made at the first product. Same product up to the order of each row's
    /// sum (rounding).
    fn l_ff_product(&self, x: &[f64]) -> Vec<f64> {
        match self.local_l_ff() {
            Some(local) => local.matvec(x),
            None => self.l_ff.matvec(x),
        }
    }

    /// y = P L_ff P^T x for the local order P of [`Self::l_ff_product`] (or P = I): for
    /// computations that do not depend on the labels (the Lanczos estimate of sigma_max), without
    /// the two gathers.
    fn l_ff_product_in_any_labels(&self, x: &[f64]) -> Vec<f64> {
        match self.local_l_ff() {
            Some(local) => local.local_matvec(x),
            None => self.l_ff.matvec(x),
        }
    }

    /// The copy of L_ff in a local order (made once), None below `LOCAL_PRODUCT_MIN_DIM`
    /// unknowns or when there is no memory for it (then the products run in the input order).
    fn local_l_ff(&self) -> Option<&RelabelledCsr> {
        let local = cached(&self.local_l_ff, || {
            let dim = self.dim();
            if dim < self.local_product_min_dim {
                return Ok(None);
            }
            let (d, nf) = (self.d, self.followers.len());
            let order = match &self.follower_positions {
                Some(p) => crate::dynamics::agent_order::hilbert_order(p, nf, d),
                None => breadth_first_order(&self.follower_graph()),
            };
            let mut position_of = try_vec(0usize, dim, "local order")?;
            for (k, &g) in order.iter().enumerate() {
                for a in 0..d {
                    position_of[g * d + a] = k * d + a;
                }
            }
            RelabelledCsr::new(&self.l_ff, position_of).map(Some)
        });
        local.ok().and_then(Option::as_ref)
    }

    /// The followers' graph: u ~ v when L_ff has a block at (u, v).
    fn follower_graph(&self) -> AgentGraph {
        let (a, d) = (&self.l_ff, self.d);
        let nf = self.followers.len();
        // Row u d of L_ff holds a column of every block of follower u's block row.
        let pairs: Vec<[usize; 2]> = (0..nf)
            .into_par_iter()
            .flat_map_iter(|u| {
                let row = a.indptr[u * d]..a.indptr[u * d + 1];
                row.filter(move |&t| a.indices[t] % d == 0 && a.indices[t] / d > u)
                    .map(move |t| [u, a.indices[t] / d])
            })
            .collect();
        AgentGraph::from_edges(nf, &pairs)
    }

    /// Sparse Cholesky of L_ff - shift I (symmetric L_ff) on the shared symbolic analysis.
    fn cholesky(&self, shift: f64) -> Result<CheckedLlt> {
        let symbolic = self.symbolic()?.clone();
        let (col_ptr, row_idx, vals) = self.lower_triangle(shift)?;
        let dim = self.dim();
        let pattern = SymbolicSparseColMatRef::new_checked(dim, dim, &col_ptr, None, &row_idx);
        // Refused (TooLarge) before the numeric factorization when its factor cannot fit.
        CheckedLlt::with_symbolic(symbolic, pattern, &vals, "L_ff")?.map_err(|e| {
            BearingError::numerical(format!(
                "the sparse Cholesky of L_ff failed ({e:?}): L_ff is not numerically positive definite"
            ))
        })
    }

    fn factor(&self) -> Result<&Factor> {
        cached(&self.factor, || self.factorize())
    }

    fn unshifted_factor(&self) -> Result<&Factor> {
        cached(&self.unshifted_factor, || self.factorize())
    }

    fn factorize(&self) -> Result<Factor> {
        crate::interrupt::check()?; // Ctrl-C granularity: one sparse factorization
        let a = &self.l_ff;
        let dim = a.nrows;
        if self.symmetric {
            let llt = self.cholesky(0.0)?;
            Ok(Factor::Llt { llt, shift: 0.0 })
        } else {
            let sym = SymbolicSparseColMatRef::new_checked(dim, dim, &a.indptr, None, &a.indices);
            let symbolic = SymbolicLu::try_new(sym).map_err(|e| {
                BearingError::numerical(format!("symbolic LU of L_ff failed: {e:?}"))
            })?;
            let mat = SparseColMatRef::new(sym, &a.data);
            // The LU's fill is decided by its pivoting, so its size is not known up front (unlike
            // the Cholesky factors, checked before allocation): faer grows the factor with
            // try_reserve, and an allocation failure is a resource limit, not a numerical failure.
            let lu = Lu::try_new_with_symbolic(symbolic, mat).map_err(|e| match e {
                LuError::Generic(FaerError::OutOfMemory) => BearingError::too_large(format!(
                    "the sparse LU of L_ff ({dim} x {dim}, {} nonzeros) ran out of memory",
                    a.data.len()
                )),
                e => BearingError::numerical(format!("the sparse LU of L_ff failed: {e:?}")),
            })?;
            Ok(Factor::LuOfTranspose(Box::new(lu)))
        }
    }

    /// x with L_ff x = b, refused unless the decision says L_ff is nonsingular and the residual
    /// is small (conjugate gradients on a shifted factor, else up to 3 refinement steps).
    pub fn solve(&self, b: &[f64]) -> Result<Vec<f64>> {
        self.solve_with(b, SHIFTED_REFINEMENT_STEPS)
    }

    /// [`Self::solve`] with at most `pcg_steps` conjugate-gradient steps on the shifted factor.
    fn solve_with(&self, b: &[f64], pcg_steps: usize) -> Result<Vec<f64>> {
        let dim = self.dim();
        if b.len() != dim {
            return Err(BearingError::invalid(format!(
                "right-hand side has {} entries, expected {dim}",
                b.len()
            )));
        }
        self.require_localizable()?;
        let factor = self.factor()?;
        if let Factor::Llt { llt, shift } = factor {
            if *shift > 0.0 {
                // Conjugate gradients preconditioned by the decision's factor of L_ff - sI;
                // when they do not converge (L_ff's smallest eigenvalues crowd the shift),
                // factor L_ff itself on the same symbolic analysis.
                if let Some(x) = self.shifted_pcg(llt, b, pcg_steps)? {
                    return Ok(x);
                }
                return self.accepted(self.refine(self.unshifted_factor()?, b, 3)?);
            }
        }
        self.accepted(self.refine(factor, b, 3)?)
    }

    /// L_ff x = b by conjugate gradients preconditioned with the factor F = LL^T of L_ff - sI
    /// (symmetric positive definite L_ff). F^{-1} L_ff has the eigenvalues lambda / (lambda - s)
    /// (up to the factorization error): all near 1 but those of L_ff's few eigenvalues near s, so
    /// CG converges in a few steps where plain refinement contracts only by s / (lambda_min - s)
    /// per step (slow or divergent for an ill-conditioned L_ff with 10^6 unknowns and few leaders).
    /// The residual r is recomputed from x every step (no drift of the recurrence). The
    /// preconditioned residual z = F^{-1} r = (F^{-1} L_ff) e bounds the error e from above (the
    /// eigenvalues of F^{-1} L_ff are >= 1), while the error along L_ff's smallest eigenvectors
    /// hardly shows in r. Accepted when the relative residual
    /// ||r||_inf / (||L_ff||_inf ||x||_inf + ||b||_inf) is at rounding level (16 eps) and z is at
    /// rounding level of x or has stopped halving (it is then rounding noise, about
    /// eps cond(L_ff) ||x||; CG continued past that point loses its conjugacy and drifts
    /// away); x is then polished by one refinement step x + z. None (the caller factors L_ff
    /// itself) on a breakdown, or when `steps` do not do.
    fn shifted_pcg(&self, llt: &CheckedLlt, b: &[f64], steps: usize) -> Result<Option<Vec<f64>>> {
        let dim = self.dim();
        let precondition = |v: &mut [f64]| {
            llt.solve_in_place(MatMut::from_column_major_slice_mut(v, dim, 1));
        };
        let inf_norm = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let norm_a = infinity_norm(&self.l_ff);
        let norm_b = inf_norm(b);
        let mut x = b.to_vec();
        precondition(&mut x);
        let mut direction: Vec<f64> = Vec::new();
        let mut rz_previous = 0.0;
        // Smallest ||z||_inf so far, and the steps since it last halved.
        let (mut smallest_z, mut stalled) = (f64::INFINITY, 0usize);
        for _ in 0..steps {
            crate::interrupt::check()?;
            if x.iter().any(|v| !v.is_finite()) {
                return Ok(None);
            }
            let ax = self.l_ff_product(&x);
            let r: Vec<f64> = b.iter().zip(&ax).map(|(b, a)| b - a).collect();
            let norm_x = inf_norm(&x);
            let scale = norm_a * norm_x + norm_b;
            let relative = if scale > 0.0 {
                inf_norm(&r) / scale
            } else {
                0.0
            };
            if relative == 0.0 {
                return Ok(Some(x));
            }
            let mut z = r.clone();
            precondition(&mut z);
            let norm_z = inf_norm(&z);
            if norm_z > 0.5 * smallest_z {
                stalled += 1;
            } else {
                stalled = 0;
            }
            smallest_z = smallest_z.min(norm_z);
            if relative <= 16.0 * f64::EPSILON
                && (norm_z <= 4.0 * f64::EPSILON * norm_x || stalled >= 1)
            {
                // One refinement step with the z at hand polishes x at no cost.
                x.iter_mut().zip(&z).for_each(|(x, z)| *x += z);
                return Ok(Some(x));
            }
            if stalled >= 5 {
                return Ok(None);
            }
            let rz = dot(&r, &z);
            if direction.is_empty() {
                direction = z;
            } else {
                let beta = rz / rz_previous;
                direction
                    .par_iter_mut()
                    .zip(&z)
                    .for_each(|(p, z)| *p = z + beta * *p);
            }
            rz_previous = rz;
            let ap = self.l_ff_product(&direction);
            let curvature = dot(&direction, &ap);
            if !(curvature > 0.0 && rz > 0.0 && rz.is_finite()) {
                // A breakdown: F or L_ff not positive definite to working precision.
                return Ok(None);
            }
            let alpha = rz / curvature;
            x.par_iter_mut()
                .zip(&direction)
                .for_each(|(x, p)| *x += alpha * p);
        }
        Ok(None)
    }

    fn accepted(&self, (x, relative): (Vec<f64>, f64)) -> Result<Vec<f64>> {
        // NaN residuals are refused too.
        if relative <= SOLVE_RESIDUAL_RTOL {
            return Ok(x);
        }
        Err(BearingError::numerical(format!(
            "the solution of L_ff x = b has relative residual {relative:.3e} > {SOLVE_RESIDUAL_RTOL:e}: \
             L_ff is too ill-conditioned for an accurate target"
        )))
    }

    /// Iterative refinement x <- x + F^{-1}(b - L_ff x) with the factor F of L_ff itself, at most
    /// `steps` corrections. Returns the solution and its relative residual
    /// ||b - L_ff x||_inf / (||L_ff||_inf ||x||_inf + ||b||_inf), once that is at rounding level
    /// (16 eps) or the steps are used up.
    fn refine(&self, factor: &Factor, b: &[f64], steps: usize) -> Result<(Vec<f64>, f64)> {
        let dim = self.dim();
        let apply = |x: &mut [f64]| {
            let mat = MatMut::from_column_major_slice_mut(x, dim, 1);
            match factor {
                Factor::Llt { llt, .. } => llt.solve_in_place(mat),
                Factor::LuOfTranspose(lu) => lu.solve_transpose_in_place(mat),
            }
        };
        let mut x = b.to_vec();
        apply(&mut x);
        let norm_a = infinity_norm(&self.l_ff);
        let norm_b = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let mut relative = f64::INFINITY;
        for step in 0..steps {
            if x.iter().any(|v| !v.is_finite()) {
                return Err(BearingError::numerical(
                    "the solve with L_ff produced non-finite values (a zero pivot): L_ff is singular to working precision",
                ));
            }
            let ax = self.l_ff_product(&x);
            let mut r: Vec<f64> = b.iter().zip(&ax).map(|(b, a)| b - a).collect();
            let norm_x = x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let norm_r = r.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let scale = norm_a * norm_x + norm_b;
            relative = if scale > 0.0 { norm_r / scale } else { 0.0 };
            if relative <= f64::EPSILON * 16.0 || step + 1 == steps {
                break;
            }
            apply(&mut r);
            x.iter_mut().zip(&r).for_each(|(x, c)| *x += c);
        }
        Ok((x, relative))
    }

    fn require_localizable(&self) -> Result<()> {
        let decision = self.decision()?;
        let dim = self.dim();
        if decision.rank() == dim {
            return Ok(());
        }
        let what = if self.symmetric {
            "leaders (anchors)"
        } else {
            "leaders"
        };
        let note = match decision {
            Decision::Dense(r) => format!(
                "smallest singular value {:.3e} <= cut {:.3e}",
                r.largest_dropped.unwrap_or(0.0),
                r.tolerance
            ),
            Decision::Sparse(s) => format!(
                "{} singular value(s) below the cut {:.3e}{}",
                dim - s.rank,
                s.tolerance,
                s.note
                    .as_deref()
                    .map(|n| format!(" ({n})"))
                    .unwrap_or_default()
            ),
        };
        Err(BearingError::numerical(format!(
            "not localizable: L_ff is singular (numerical rank {} < {dim}; {note}), so the {what}' positions \
             do not determine the followers' (e.g. a single leader of an undirected formation leaves the scale free)",
            decision.rank()
        )))
    }

    /// p* (n x d, row-major): leaders at `p_leaders` (rows in the order of [`Self::leaders`]),
    /// followers at -L_ff^{-1} L_fl p_l.
    pub fn target(&self, p_leaders: &[f64]) -> Result<Vec<f64>> {
        let (n, d) = (self.n, self.d);
        let nl = self.leaders.len();
        if p_leaders.len() != nl * d {
            return Err(BearingError::invalid(format!(
                "leader positions must have shape ({nl}, {d}); got {} values",
                p_leaders.len()
            )));
        }
        if let Some(k) = p_leaders.iter().position(|v| !v.is_finite()) {
            return Err(BearingError::invalid(format!(
                "leader position of leader {} (agent {}) is not finite",
                k / d,
                self.leaders[k / d]
            )));
        }
        let b: Vec<f64> = self
            .l_fl
            .matvec(p_leaders)
            .into_iter()
            .map(|v| -v)
            .collect();
        let x = self.solve(&b)?;
        let mut out = try_vec(0.0, n * d, "target positions")?;
        for (q, &l) in self.leaders.iter().enumerate() {
            out[l * d..(l + 1) * d].copy_from_slice(&p_leaders[q * d..(q + 1) * d]);
        }
        for (r, &i) in self.followers.iter().enumerate() {
            out[i * d..(i + 1) * d].copy_from_slice(&x[r * d..(r + 1) * d]);
        }
        Ok(out)
    }

    /// e_ss = -L_ff^{-1} (1 ⊗ v), n_f x d row-major: the steady-state lag of the followers behind
    /// p_f*(t) when every leader moves with the constant velocity v.
    pub fn tracking_lag(&self, v: &[f64]) -> Result<Vec<f64>> {
        let d = self.d;
        if v.len() != d {
            return Err(BearingError::invalid(format!(
                "velocity must have {d} components; got {}",
                v.len()
            )));
        }
        if v.iter().any(|x| !x.is_finite()) {
            return Err(BearingError::invalid("velocity must be finite"));
        }
        let b: Vec<f64> = (0..self.dim()).map(|u| v[u % d]).collect();
        Ok(self.solve(&b)?.into_iter().map(|x| -x).collect())
    }

    /// Float spectrum of -L_ff's negative, i.e. of L_ff (dense, n_f d <= [`STABILITY_MAX_DIM`]).
    pub fn stability(&self, rtol: f64) -> Result<FollowerStability> {
        if !(rtol.is_finite() && rtol > 0.0 && rtol < 1.0) {
            return Err(BearingError::parameter(format!(
                "eigenvalue tol must be in (0, 1) (relative to ||L_ff||_inf); got {rtol}"
            )));
        }
        let dim = self.dim();
        if dim > STABILITY_MAX_DIM {
            return Err(BearingError::too_large(format!(
                "the dense eigensolver is limited to n_f d <= {STABILITY_MAX_DIM}; L_ff has dimension {dim}"
            )));
        }
        let dense = self.l_ff.to_mat();
        // Interruptible (`crate::offload`): one faer call of up to minutes at STABILITY_MAX_DIM.
        let failed = |e: faer::linalg::evd::EvdError| {
            BearingError::numerical(format!("eigensolver failed: {e:?}"))
        };
        let mut eigenvalues: Vec<c64> = if self.symmetric {
            let flops = crate::offload::symmetric_eigen_flops(dim, false);
            crate::offload::dense(flops, dense.as_ref(), move |a| {
                a.self_adjoint_eigenvalues(Side::Lower).map_err(failed)
            })?
            .into_iter()
            .map(|v| c64::new(v, 0.0))
            .collect()
        } else {
            let flops = crate::offload::eigen_flops(dim, false);
            crate::offload::dense(flops, dense.as_ref(), move |a| {
                a.eigenvalues().map_err(failed)
            })?
        };
        if eigenvalues
            .iter()
            .any(|z| !(z.re.is_finite() && z.im.is_finite()))
        {
            return Err(BearingError::numerical(
                "the eigensolver returned non-finite eigenvalues",
            ));
        }
        eigenvalues.sort_by(|x, y| x.re.total_cmp(&y.re).then(x.im.total_cmp(&y.im)));
        let scale = infinity_norm(&self.l_ff);
        let tolerance = rtol * scale;
        let min_real_part = eigenvalues.first().map_or(f64::INFINITY, |z| z.re);
        let localizable = self.localizable()?;
        let (verdict, reason) = if min_real_part < -tolerance {
            let z = eigenvalues[0];
            (
                FollowerVerdict::Unstable,
                format!(
                    "L_ff has the eigenvalue {:.6e}{:+.6e}i with real part < -tolerance = {:.3e}: -L_ff is not \
                     Hurwitz and the followers diverge",
                    z.re, z.im, -tolerance
                ),
            )
        } else if min_real_part > tolerance && localizable {
            (
                FollowerVerdict::Stable,
                format!(
                    "every eigenvalue of L_ff has real part >= {min_real_part:.6e} > tolerance {tolerance:.3e}: -L_ff \
                     is Hurwitz, the followers converge to p_f* = -L_ff^(-1) L_fl p_l"
                ),
            )
        } else if !localizable && !self.decision()?.ambiguous() {
            (
                FollowerVerdict::Singular,
                format!(
                    "L_ff is singular (rank decision: {} < {dim}): a zero eigenvalue, -L_ff is not Hurwitz and the \
                     followers' limit is not unique",
                    self.decision()?.rank()
                ),
            )
        } else {
            (
                FollowerVerdict::Undecided,
                format!(
                    "an eigenvalue of L_ff has real part within the tolerance {tolerance:.3e} of 0 (smallest {min_real_part:.3e}); \
                     use exact=True for rational coordinates"
                ),
            )
        };
        Ok(FollowerStability {
            eigenvalues,
            min_real_part,
            rtol,
            scale,
            tolerance,
            symmetric: self.symmetric,
            verdict,
            reason,
            exact: None,
        })
    }
}

fn infinity_norm(a: &Csr) -> f64 {
    (0..a.nrows)
        .map(|r| {
            a.data[a.indptr[r]..a.indptr[r + 1]]
                .iter()
                .map(|v| v.abs())
                .sum::<f64>()
        })
        .fold(0.0, f64::max)
}

/// Whether the followers converge: -L_ff Hurwitz.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FollowerVerdict {
    /// Every eigenvalue of L_ff has positive real part: the followers converge to p_f*.
    Stable,
    /// An eigenvalue with negative real part: the followers diverge.
    Unstable,
    /// L_ff is singular (a zero eigenvalue): no unique limit.
    Singular,
    /// Nonzero eigenvalues on the imaginary axis, none with negative real part (exact only):
    /// persistent oscillation.
    ImaginaryAxis,
    /// The floating-point verdict cannot tell (an eigenvalue within the tolerance of the axis).
    Undecided,
}

impl FollowerVerdict {
    pub fn as_str(&self) -> &'static str {
        match self {
            FollowerVerdict::Stable => "stable",
            FollowerVerdict::Unstable => "unstable",
            FollowerVerdict::Singular => "singular",
            FollowerVerdict::ImaginaryAxis => "imaginary_axis",
            FollowerVerdict::Undecided => "undecided",
        }
    }
}

/// Spectrum of L_ff and whether -L_ff is Hurwitz, with the exact certificate when asked for.
#[derive(Debug, Clone, PartialEq)]
pub struct FollowerStability {
    /// Eigenvalues of L_ff (floating point), sorted by real part then imaginary part.
    pub eigenvalues: Vec<c64>,
    pub min_real_part: f64,
    pub rtol: f64,
    /// ||L_ff||_inf.
    pub scale: f64,
    pub tolerance: f64,
    pub symmetric: bool,
    /// The floating-point verdict.
    pub verdict: FollowerVerdict,
    pub reason: String,
    /// The exact stability of L_ff (characteristic polynomial, root location) when certified.
    pub exact: Option<ExactStability>,
}

impl FollowerStability {
    /// The certified verdict when there is one, else the floating-point one.
    pub fn final_verdict(&self) -> (FollowerVerdict, String) {
        match &self.exact {
            None => (self.verdict, self.reason.clone()),
            Some(e) => exact_verdict(e),
        }
    }
}

fn exact_verdict(e: &ExactStability) -> (FollowerVerdict, String) {
    let r = &e.roots;
    if r.left > 0 {
        (
            FollowerVerdict::Unstable,
            format!(
                "certified: L_ff has {} eigenvalue(s) with negative real part: the followers diverge",
                r.left
            ),
        )
    } else if e.zero_algebraic_multiplicity > 0 {
        (
            FollowerVerdict::Singular,
            format!(
                "certified: L_ff is singular (zero eigenvalue of algebraic multiplicity {}): -L_ff is not Hurwitz",
                e.zero_algebraic_multiplicity
            ),
        )
    } else if r.imaginary > 0 {
        (
            FollowerVerdict::ImaginaryAxis,
            format!(
                "certified: {} eigenvalue(s) of L_ff on the imaginary axis: -L_ff is not Hurwitz",
                r.imaginary
            ),
        )
    } else {
        (
            FollowerVerdict::Stable,
            format!(
                "certified: all {} eigenvalues of L_ff have positive real part{}: -L_ff is Hurwitz",
                r.degree,
                if e.symmetric {
                    " (symmetric positive definite)"
                } else {
                    " (Routh array of q(-s) / Cauchy index)"
                }
            ),
        )
    }
}

/// Exact stability of L_ff for rational coordinates: the follower rows and columns of D L_B
/// (integer, `RationalFormation::laplacian_scaled`) certified by the same routine as
/// `Formation.stability(exact=True)`.
pub fn exact_follower_stability(
    rf: &RationalFormation,
    followers: &[usize],
) -> Result<ExactStability> {
    let d = rf.d();
    let (m, scale) = rf.laplacian_scaled();
    let idx: Vec<usize> = followers
        .iter()
        .flat_map(|&i| (0..d).map(move |a| i * d + a))
        .collect();
    let k = idx.len();
    let mut sub = IntMatrix::zeros(k, k);
    for (r, &i) in idx.iter().enumerate() {
        for (c, &j) in idx.iter().enumerate() {
            sub.data[r * k + c] = m.at(i, j).clone();
        }
    }
    let rank = sub.rank()?;
    crate::exact::certify_stability(&sub, &scale, rank)
}

// ---------------------------------------------------------------------------------------------
// Bearing-only network localization.

/// Measured bearings are accepted as unit vectors when ||g| - 1| <= this (they are normalized
/// before use, so the tolerance only catches data that are not bearings at all).
pub const UNIT_NORM_TOL: f64 = 1e-6;

/// Result of [`localize`].
#[derive(Debug)]
pub struct Localization {
    pub n: usize,
    pub d: usize,
    pub m: usize,
    pub anchors: Vec<usize>,
    /// (n x d, row-major) least-squares positions, None when not localizable.
    pub positions: Option<Vec<f64>>,
    pub decision: Decision,
    pub localizable: bool,
    /// sqrt(sum_k |P_{g_k}(p_i - p_j)|^2) at the estimate (0 for exact bearings), None when not
    /// localizable.
    pub residual: Option<f64>,
}

/// Bearing-only localization: the positions minimizing sum over edges (i, j) of
/// |P_{g_ij}(p_i - p_j)|^2 with the anchors at `anchor_positions` (the normal equations
/// L_ff(g) p_f = -L_fa(g) p_a of the symmetrized bearing Laplacian). `edges` (m x 2, flat),
/// `bearings` (m x d, flat), `anchors` (n_a), `anchor_positions` (n_a x d, flat). `n` defaults
/// to 1 + the largest index in `edges` and `anchors`.
pub fn localize(
    n: Option<usize>,
    d: usize,
    edges: &[i64],
    bearings: &[f64],
    anchors: &[i64],
    anchor_positions: &[f64],
    options: DecisionOptions,
) -> Result<Localization> {
    if d < 2 {
        return Err(BearingError::invalid(format!(
            "bearings must have dimension d >= 2; got d = {d}"
        )));
    }
    if !edges.len().is_multiple_of(2) {
        return Err(BearingError::invalid("edges must have shape (m, 2)"));
    }
    let m = edges.len() / 2;
    if bearings.len() != m * d {
        return Err(BearingError::invalid(format!(
            "bearings must have shape ({m}, {d}) (one per edge); got {} values",
            bearings.len()
        )));
    }
    let largest = edges
        .iter()
        .chain(anchors)
        .copied()
        .max()
        .unwrap_or(-1)
        .max(-1);
    let n = match n {
        Some(n) => n,
        None => usize::try_from(largest + 1).unwrap_or(0),
    };
    let mut pairs = Vec::with_capacity(m);
    for k in 0..m {
        let (i, j) = (edges[2 * k], edges[2 * k + 1]);
        if i < 0 || j < 0 || i as u64 >= n as u64 || j as u64 >= n as u64 {
            return Err(BearingError::invalid(format!(
                "edge {k} = ({i}, {j}) has a node out of range 0..{n}"
            )));
        }
        if i == j {
            return Err(BearingError::invalid(format!(
                "edge {k} = ({i}, {j}) is a self-loop"
            )));
        }
        pairs.push([i as usize, j as usize]);
    }
    for k in 0..m {
        let g = &bearings[k * d..(k + 1) * d];
        if g.iter().any(|v| !v.is_finite()) {
            return Err(BearingError::invalid(format!("bearing {k} is not finite")));
        }
        let norm = g.iter().map(|v| v * v).sum::<f64>().sqrt();
        if (norm - 1.0).abs() > UNIT_NORM_TOL {
            return Err(BearingError::invalid(format!(
                "bearing {k} has norm {norm:.9}, not a unit vector (tolerance {UNIT_NORM_TOL:e})"
            )));
        }
    }
    let lf = LeaderFollower::from_directions(n, d, &pairs, bearings, anchors, options)?;
    let nl = lf.leaders().len();
    if anchor_positions.len() != nl * d {
        return Err(BearingError::invalid(format!(
            "anchor_positions must have shape ({nl}, {d}); got {} values",
            anchor_positions.len()
        )));
    }
    if let Some(k) = anchor_positions.iter().position(|v| !v.is_finite()) {
        return Err(BearingError::invalid(format!(
            "anchor position {} is not finite",
            k / d
        )));
    }
    let localizable = lf.localizable()?;
    let decision = lf.decision()?.clone();
    let (positions, residual) = if localizable {
        let p = lf.target(anchor_positions)?;
        let residual = projected_residual(d, &pairs, bearings, &p);
        (Some(p), Some(residual))
    } else {
        (None, None)
    };
    Ok(Localization {
        n,
        d,
        m,
        anchors: lf.leaders().to_vec(),
        positions,
        decision,
        localizable,
        residual,
    })
}

/// sqrt(sum_k |P_{g_k}(p_i - p_j)|^2).
pub fn projected_residual(d: usize, edges: &[[usize; 2]], directions: &[f64], p: &[f64]) -> f64 {
    crate::reductions::sum_in_chunks(edges, |k, &[i, j]| {
        let g = &directions[k * d..(k + 1) * d];
        let gg: f64 = g.iter().map(|v| v * v).sum();
        let e: Vec<f64> = (0..d).map(|a| p[i * d + a] - p[j * d + a]).collect();
        let ge: f64 = g.iter().zip(&e).map(|(a, b)| a * b).sum::<f64>() / gg;
        e.iter()
            .zip(g)
            .map(|(x, y)| (x - ge * y).powi(2))
            .sum::<f64>()
    })
    .sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    const SQUARE: [f64; 8] = [-1.0, 1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0];

    fn undirected_square() -> Formation {
        // The square with a diagonal: infinitesimally bearing rigid.
        Formation::new_undirected(SQUARE.to_vec(), 2, &[0, 1, 1, 2, 2, 3, 3, 0, 0, 2]).unwrap()
    }

    fn options(method: Method) -> DecisionOptions {
        DecisionOptions {
            method,
            ..Default::default()
        }
    }

    #[test]
    fn blocks_are_the_follower_rows_of_the_bearing_laplacian() {
        let f = undirected_square();
        let lb = crate::assembly::bearing_laplacian(&f).to_mat();
        let lf = LeaderFollower::new(&f, &[2, 0], DecisionOptions::default()).unwrap();
        assert_eq!(lf.followers(), &[1, 3]);
        assert_eq!(lf.leaders(), &[2, 0]);
        let ff = lf.follower_laplacian().to_mat();
        let fl = lf.coupling().to_mat();
        let fidx = [2, 3, 6, 7];
        let lidx = [4, 5, 0, 1];
        for (r, &i) in fidx.iter().enumerate() {
            for (c, &j) in fidx.iter().enumerate() {
                assert!((ff[(r, c)] - lb[(i, j)]).abs() < 1e-15);
            }
            for (c, &j) in lidx.iter().enumerate() {
                assert!((fl[(r, c)] - lb[(i, j)]).abs() < 1e-15);
            }
        }
    }

    #[test]
    fn two_leaders_reproduce_the_target_on_both_paths() {
        let f = undirected_square();
        for method in [Method::Dense, Method::Sparse] {
            let lf = LeaderFollower::new(&f, &[0, 2], options(method)).unwrap();
            assert!(lf.localizable().unwrap(), "{method:?}");
            assert!(!lf.decision().unwrap().ambiguous());
            let p = lf.target(&[-1.0, 1.0, 1.0, -1.0]).unwrap();
            for (a, b) in p.iter().zip(SQUARE) {
                assert!((a - b).abs() < 1e-12, "{p:?}");
            }
            // Translating and scaling the leaders moves the followers the same way.
            let p = lf.target(&[-2.0 + 5.0, 2.0, 2.0 + 5.0, -2.0]).unwrap();
            for (k, (a, b)) in p.iter().zip(SQUARE).enumerate() {
                let shift = if k % 2 == 0 { 5.0 } else { 0.0 };
                assert!((a - (2.0 * b + shift)).abs() < 1e-12);
            }
        }
    }

    /// A jittered k x k grid with right, up and diagonal edges (undirected): infinitesimally
    /// bearing rigid, so L_ff is nonsingular with two leaders.
    fn triangulated_grid(k: usize) -> (Vec<f64>, Formation) {
        let mut state = 0x1234_5678u64;
        let mut p = Vec::new();
        for r in 0..k {
            for c in 0..k {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let jitter = (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
                p.extend([c as f64 + 0.2 * jitter, r as f64 - 0.15 * jitter]);
            }
        }
        let e: Vec<i64> = crate::test_graphs::triangulated_grid(k, false)
            .into_iter()
            .flat_map(|[i, j]| [i as i64, j as i64])
            .collect();
        let f = Formation::new_undirected(p.clone(), 2, &e).unwrap();
        (p, f)
    }

    fn leader_rows(p: &[f64], leaders: &[usize]) -> Vec<f64> {
        leaders
            .iter()
            .flat_map(|&l| [p[2 * l], p[2 * l + 1]])
            .collect()
    }

    #[test]
    fn products_in_the_local_order_give_the_same_decision_and_target() {
        // The copy of L_ff in a local order is made from LOCAL_PRODUCT_MIN_DIM unknowns on; here
        // the threshold is lowered so a 12 x 12 grid uses it, with positions (Hilbert order) and
        // without (breadth-first: localization from measured directions).
        let (p, f) = triangulated_grid(12);
        let leaders = [0usize, 143];
        let reference = LeaderFollower::new(&f, &[0, 143], options(Method::Sparse)).unwrap();
        let q_ref = reference.target(&leader_rows(&p, &leaders)).unwrap();
        assert!(reference.local_l_ff().is_none());
        // Each undirected edge once (the formation lists both directions): the same L_ff.
        let once: Vec<usize> = (0..f.m())
            .filter(|&k| f.edges()[k][0] < f.edges()[k][1])
            .collect();
        let edges: Vec<[usize; 2]> = once.iter().map(|&k| f.edges()[k]).collect();
        let directions: Vec<f64> = once
            .iter()
            .flat_map(|&k| f.edge_vectors()[2 * k..2 * k + 2].to_vec())
            .collect();
        let measured = LeaderFollower::from_directions(
            144,
            2,
            &edges,
            &directions,
            &[0, 143],
            options(Method::Sparse),
        )
        .unwrap();
        for mut lf in [
            LeaderFollower::new(&f, &[0, 143], options(Method::Sparse)).unwrap(),
            measured,
        ] {
            lf.local_product_min_dim = 0;
            let local = lf.local_l_ff().expect("the local copy is made");
            // Its product is L_ff's, and in its own labels it is a symmetric permutation of it.
            let x: Vec<f64> = (0..lf.dim())
                .map(|i| ((i * 7919) % 101) as f64 - 50.0)
                .collect();
            let (y, y_ref) = (local.matvec(&x), lf.l_ff.matvec(&x));
            assert!(
                y.iter().zip(&y_ref).all(|(a, b)| (a - b).abs() < 1e-12),
                "{y:?}"
            );
            let Decision::Sparse(s) = lf.decision().unwrap() else {
                panic!("sparse decision expected")
            };
            assert_eq!((s.rank, s.below_lower, s.below_upper), (lf.dim(), 0, 0));
            assert!(s.certified && !s.ambiguous, "{s:?}");
            let Decision::Sparse(r) = reference.decision().unwrap() else {
                panic!("sparse decision expected")
            };
            // Lanczos from another start (the local labels): an estimate from below of the same
            // lambda_max, converged as far as the reference's.
            let lambda_max = lf
                .l_ff
                .to_mat()
                .self_adjoint_eigenvalues(Side::Lower)
                .unwrap()
                .iter()
                .fold(0.0f64, |m, &v| m.max(v));
            for sigma in [s.sigma_max, r.sigma_max] {
                assert!(
                    sigma <= lambda_max * (1.0 + 1e-12) && sigma > 0.99 * lambda_max,
                    "{sigma} {lambda_max}"
                );
            }
            let q = lf.target(&leader_rows(&p, &leaders)).unwrap();
            for ((a, b), c) in q.iter().zip(&p).zip(&q_ref) {
                assert!((a - b).abs() < 1e-10 && (a - c).abs() < 1e-10);
            }
        }
    }

    #[test]
    fn one_shifted_cholesky_decides_and_its_factor_serves_the_target() {
        let (p, f) = triangulated_grid(12);
        let leaders = [0usize, 143];
        let lf = LeaderFollower::new(&f, &[0, 143], options(Method::Sparse)).unwrap();
        let Decision::Sparse(s) = lf.decision().unwrap() else {
            panic!("sparse decision expected")
        };
        assert_eq!((s.rank, s.below_lower, s.below_upper), (lf.dim(), 0, 0));
        assert!(!s.ambiguous && s.certified, "{s:?}");
        assert!(s.note.as_deref().unwrap().contains("Cholesky"), "{s:?}");
        assert!(s.backward_error_ratios[0] < 1e-6, "{s:?}");
        assert!(matches!(lf.factor.get(), Some(Ok(Factor::Llt { shift, .. })) if *shift > 0.0));
        // Exact recovery of the grid from its corners, as on the dense path.
        let q = lf.target(&leader_rows(&p, &leaders)).unwrap();
        let dense = LeaderFollower::new(&f, &[0, 143], options(Method::Dense)).unwrap();
        let q_dense = dense.target(&leader_rows(&p, &leaders)).unwrap();
        for ((a, b), c) in q.iter().zip(&p).zip(&q_dense) {
            assert!((a - b).abs() < 1e-10 && (a - c).abs() < 1e-10);
        }
        // The unshifted factorization was not needed.
        assert!(lf.unshifted_factor.get().is_none());
    }

    #[test]
    fn a_shift_near_the_smallest_eigenvalue_converges_or_falls_back_to_l_ff_itself() {
        let (p, f) = triangulated_grid(6);
        let leaders = [0usize, 35];
        let base = LeaderFollower::new(&f, &[0, 35], options(Method::Dense)).unwrap();
        let eig = base
            .follower_laplacian()
            .to_mat()
            .self_adjoint_eigenvalues(Side::Lower)
            .unwrap();
        let (lambda_min, lambda_max) = (eig[0], eig[eig.len() - 1]);
        assert!(lambda_min > 1e-3 * lambda_max);
        let window = SPARSE_DEFAULT_WINDOW;
        // shift / lambda_min: 0.05 (plain refinement would contract ~0.05 per step), 0.45 (0.8
        // per step), 0.9 and 0.999 (it would diverge): conjugate gradients on the shifted factor
        // give the exact target in every case; with no CG steps allowed, the unshifted factor
        // (on the same symbolic analysis) does.
        for (fraction, pcg_steps, falls_back) in [
            (0.05, SHIFTED_REFINEMENT_STEPS, false),
            (0.45, SHIFTED_REFINEMENT_STEPS, false),
            (0.9, SHIFTED_REFINEMENT_STEPS, false),
            (0.999, SHIFTED_REFINEMENT_STEPS, false),
            (0.45, 0, true),
        ] {
            let shift = fraction * lambda_min;
            let opts = DecisionOptions {
                method: Method::Sparse,
                rtol: shift / (window * lambda_max),
                window,
            };
            let lf = LeaderFollower::new(&f, &[0, 35], opts).unwrap();
            assert!(lf.localizable().unwrap());
            let rhs: Vec<f64> = lf
                .coupling()
                .matvec(&leader_rows(&p, &leaders))
                .into_iter()
                .map(|v| -v)
                .collect();
            let q = lf.solve_with(&rhs, pcg_steps).unwrap();
            let truth: Vec<f64> = lf
                .followers()
                .iter()
                .flat_map(|&i| p[2 * i..2 * i + 2].to_vec())
                .collect();
            for (a, b) in q.iter().zip(&truth) {
                assert!((a - b).abs() < 1e-9, "fraction {fraction}: {a} vs {b}");
            }
            assert_eq!(
                lf.unshifted_factor.get().is_some(),
                falls_back,
                "fraction {fraction}"
            );
        }
        // Above lambda_min the Cholesky fails and the inertia counts decide (lambda_min is then
        // inside the window: ambiguous, with the counts as evidence).
        let opts = DecisionOptions {
            method: Method::Sparse,
            rtol: 2.0 * lambda_min / (window * lambda_max),
            window,
        };
        let lf = LeaderFollower::new(&f, &[0, 35], opts).unwrap();
        let Decision::Sparse(s) = lf.decision().unwrap() else {
            panic!("sparse decision expected")
        };
        assert!(
            !s.note.as_deref().unwrap_or("").contains("Cholesky"),
            "{s:?}"
        );
        assert!(s.below_upper >= 1, "{s:?}");
    }

    /// A braced ladder of `rungs` squares (jittered), anchored at one end: a long cantilever whose
    /// L_ff has lambda_min / lambda_max ~ rungs^-4 (bending), i.e. an ill-conditioned target.
    fn ladder(rungs: usize) -> (Vec<f64>, Formation) {
        let mut p = Vec::new();
        for i in 0..=rungs {
            let jitter = 0.1 * ((i * 7919) % 13) as f64 / 13.0;
            p.extend([i as f64 + jitter, 0.0, i as f64 - jitter, 1.0 + jitter]);
        }
        let mut e: Vec<i64> = Vec::new();
        for i in 0..=rungs as i64 {
            e.extend([2 * i, 2 * i + 1]);
            if i < rungs as i64 {
                e.extend([2 * i, 2 * i + 2, 2 * i + 1, 2 * i + 3, 2 * i, 2 * i + 3]);
            }
        }
        let f = Formation::new_undirected(p.clone(), 2, &e).unwrap();
        (p, f)
    }

    #[test]
    fn shifted_refinement_converges_in_the_solution_not_only_in_the_residual() {
        // Ill-conditioned L_ff (cond ~ 1e6): the error along the smallest eigenvector barely moves
        // the residual, so stopping at a small residual leaves it unconverged. The target must
        // agree with the direct dense solve to rounding level, with the shift at 5% of lambda_min.
        let (p, f) = ladder(40);
        let leaders = [0usize, 1];
        let dense = LeaderFollower::new(&f, &[0, 1], options(Method::Dense)).unwrap();
        let eig = dense
            .follower_laplacian()
            .to_mat()
            .self_adjoint_eigenvalues(Side::Lower)
            .unwrap();
        let (lambda_min, lambda_max) = (eig[0], eig[eig.len() - 1]);
        assert!(lambda_min < 1e-5 * lambda_max, "{lambda_min} {lambda_max}");
        let q_dense = dense.target(&leader_rows(&p, &leaders)).unwrap();
        let window = SPARSE_DEFAULT_WINDOW;
        let opts = DecisionOptions {
            method: Method::Sparse,
            rtol: 0.05 * lambda_min / (window * lambda_max),
            window,
        };
        let lf = LeaderFollower::new(&f, &[0, 1], opts).unwrap();
        let q = lf.target(&leader_rows(&p, &leaders)).unwrap();
        assert!(
            lf.unshifted_factor.get().is_none(),
            "the shifted factor must do"
        );
        let worst = q
            .iter()
            .zip(&q_dense)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f64, f64::max);
        let worst_exact = q
            .iter()
            .zip(&p)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f64, f64::max);
        // The dense direct solve is itself off the exact target by ~eps cond ||x||.
        let dense_exact = q_dense
            .iter()
            .zip(&p)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f64, f64::max);
        assert!(
            worst_exact < 1e-9 && worst < dense_exact + 1e-9,
            "vs dense {worst:e} (dense vs exact {dense_exact:e}), vs exact {worst_exact:e}"
        );
    }

    #[test]
    fn one_leader_is_not_localizable_and_target_refuses() {
        let f = undirected_square();
        for method in [Method::Dense, Method::Sparse] {
            let lf = LeaderFollower::new(&f, &[1], options(method)).unwrap();
            assert!(!lf.localizable().unwrap(), "{method:?}");
            assert_eq!(lf.decision().unwrap().rank(), 5);
            match lf.target(&[1.0, 1.0]) {
                Err(BearingError::Numerical(m)) => assert!(m.contains("not localizable"), "{m}"),
                other => panic!("expected a numerical error, got {other:?}"),
            }
        }
    }

    #[test]
    fn directed_fig4a_with_two_leaders() {
        // Fig. 4(a) (acyclic): agents 2 and 3 (0-based) sink agents; leaders {2, 3}.
        let f = Formation::new(SQUARE.to_vec(), 2, &[0, 3, 0, 1, 1, 2, 2, 3, 1, 3]).unwrap();
        for method in [Method::Dense, Method::Sparse] {
            let lf = LeaderFollower::new(&f, &[2, 3], options(method)).unwrap();
            assert!(!lf.symmetric());
            assert!(lf.localizable().unwrap());
            let p = lf.target(&SQUARE[4..]).unwrap();
            for (a, b) in p.iter().zip(SQUARE) {
                assert!((a - b).abs() < 1e-12, "{p:?}");
            }
        }
        let lf = LeaderFollower::new(&f, &[2, 3], DecisionOptions::default()).unwrap();
        let s = lf.stability(1e-7).unwrap();
        assert_eq!(s.verdict, FollowerVerdict::Stable);
        // Acyclic: the spectrum is that of the followers' diagonal blocks D_0 = I and
        // D_1 = diag(1, 0) + P_diag (eigenvalues 1 +- 1/sqrt(2)).
        let h = 1.0 / 2f64.sqrt();
        let expected = [1.0 - h, 1.0, 1.0, 1.0 + h];
        for (z, e) in s.eigenvalues.iter().zip(expected) {
            assert!((z.re - e).abs() < 1e-12 && z.im.abs() < 1e-12);
        }
        let rf = RationalFormation::from_integers(
            &[-1, 1, 1, 1, 1, -1, -1, -1],
            2,
            &[0, 3, 0, 1, 1, 2, 2, 3, 1, 3],
        )
        .unwrap();
        let e = exact_follower_stability(&rf, lf.followers()).unwrap();
        assert_eq!(exact_verdict(&e).0, FollowerVerdict::Stable);
    }

    #[test]
    fn tracking_lag_solves_the_lag_equation() {
        let f = undirected_square();
        let lf = LeaderFollower::new(&f, &[0, 2], DecisionOptions::default()).unwrap();
        let lag = lf.tracking_lag(&[0.5, -1.0]).unwrap();
        let back = lf.follower_laplacian().matvec(&lag);
        for (u, x) in back.iter().enumerate() {
            let v = [0.5, -1.0][u % 2];
            assert!((x + v).abs() < 1e-12);
        }
    }

    #[test]
    fn localization_recovers_exact_bearings_and_rejects_bad_input() {
        let p = SQUARE;
        let edges = [0i64, 1, 1, 2, 2, 3, 3, 0, 0, 2];
        let mut g = Vec::new();
        for k in 0..5 {
            let (i, j) = (edges[2 * k] as usize, edges[2 * k + 1] as usize);
            let e = [p[2 * j] - p[2 * i], p[2 * j + 1] - p[2 * i + 1]];
            let l = (e[0] * e[0] + e[1] * e[1]).sqrt();
            g.extend([e[0] / l, e[1] / l]);
        }
        for method in [Method::Dense, Method::Sparse] {
            let loc = localize(
                None,
                2,
                &edges,
                &g,
                &[1, 3],
                &[1.0, 1.0, -1.0, -1.0],
                options(method),
            )
            .unwrap();
            assert!(loc.localizable);
            for (a, b) in loc.positions.as_ref().unwrap().iter().zip(p) {
                assert!((a - b).abs() < 1e-12);
            }
            assert!(loc.residual.unwrap() < 1e-12);
        }
        let one = localize(
            None,
            2,
            &edges,
            &g,
            &[1],
            &[1.0, 1.0],
            DecisionOptions::default(),
        )
        .unwrap();
        assert!(!one.localizable && one.positions.is_none());
        let mut bad = g.clone();
        bad[0] *= 1.1;
        assert!(matches!(
            localize(
                None,
                2,
                &edges,
                &bad,
                &[1, 3],
                &[1.0; 4],
                DecisionOptions::default()
            ),
            Err(BearingError::InvalidInput(_))
        ));
        assert!(localize(
            None,
            2,
            &edges,
            &g[..8],
            &[1, 3],
            &[1.0; 4],
            DecisionOptions::default()
        )
        .is_err());
        assert!(localize(
            None,
            2,
            &[0, 0],
            &[1.0, 0.0],
            &[1],
            &[1.0; 2],
            DecisionOptions::default()
        )
        .is_err());
    }

    #[test]
    fn bad_leaders_are_formation_errors() {
        let f = undirected_square();
        for leaders in [&[][..], &[4][..], &[-1][..], &[1, 1][..], &[0, 1, 2, 3][..]] {
            assert!(matches!(
                LeaderFollower::new(&f, leaders, DecisionOptions::default()),
                Err(BearingError::InvalidInput(_))
            ));
        }
        let lf = LeaderFollower::new(&f, &[0, 2], DecisionOptions::default()).unwrap();
        assert!(lf.target(&[1.0, 2.0]).is_err());
        assert!(lf.target(&[1.0, 2.0, f64::NAN, 0.0]).is_err());
        let bad = DecisionOptions {
            rtol: 2.0,
            ..Default::default()
        };
        assert!(matches!(
            LeaderFollower::new(&f, &[0, 2], bad),
            Err(BearingError::InvalidParameter(_))
        ));
    }
}
