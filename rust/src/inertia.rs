//! Eigenvalue counts of sparse symmetric matrices by inertia (Sylvester's law of inertia).
//!
//! For a symmetric A and a shift s, every factorization A - s I = Q L B L^T Q^T with Q a
//! permutation, L unit lower triangular and B block diagonal (1 x 1 and 2 x 2 blocks) is a
//! congruence, so B has the inertia of A - s I: the number of eigenvalues of A below s equals the
//! number of negative eigenvalues of B (a 1 x 1 block by its sign, a 2 x 2 block by its
//! determinant and trace). No eigenvalue is computed and the count is not limited in size.
//!
//! The factorization is faer's supernodal "intranode" LBL^T: a fill-reducing AMD ordering, then
//! Bunch-Kaufman (rook) pivoting restricted to the diagonal block of each supernode. There is no
//! static pivot perturbation in it (faer 0.24.4 `cholesky_in_place`), but pivoting only inside a
//! supernode does not bound the growth of the off-diagonal part of L, so the computed factors are
//! the exact factors of A - s I + E for some E that is small only when growth is small. The count
//! is therefore certified a posteriori: ||E||_2 is estimated by power iteration on
//! E = Q L B L^T Q^T - (A - s I) (applied matrix-free), and the count is exact for a shift
//! somewhere in [s - ||E||, s + ||E||] (Weyl). Callers compare the estimate with the distance to
//! the next decision threshold and refuse to call a verdict when it is not small.
//!
//! The symbolic factor's structure does not depend on the shift (the diagonal is always stored),
//! so one symbolic analysis serves every shift.

use crate::error::{BearingError, Result};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::lblt::factor::{LbltParams, PivotingStrategy};
use faer::sparse::linalg::cholesky::supernodal::{self, SupernodalIntranodeLbltRef};
use faer::sparse::linalg::cholesky::{
    factorize_symbolic_cholesky, CholeskySymbolicParams, SymbolicCholesky, SymbolicCholeskyRaw,
    SymmetricOrdering,
};
use faer::sparse::linalg::SupernodalThreshold;
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Side, Spec};
use rayon::prelude::*;
use std::sync::{Mutex, OnceLock};

/// Multiply-adds of a factorization above which faer runs it in parallel, if it also has
/// `PARALLEL_MIN_FLOPS_PER_UNKNOWN` per unknown (see `InertiaCounter::parallelism`).
const PARALLEL_MIN_FLOPS: f64 = 2e9;
const PARALLEL_MIN_FLOPS_PER_UNKNOWN: f64 = 1e6;
/// Parts of the scatter products (a matvec from the lower triangle, the L pass of a backward
/// error): each part adds into its own full-length accumulator, and the accumulators are summed
/// in part order. A fixed number, not the thread count, so that the sums, the backward errors
/// and with them every count's evidence are the same on any machine (with one part per thread
/// the evidence of a pinned test case changed between 1, 2 and 4 threads).
const SCATTER_PARTS: usize = 4;
/// Power-iteration steps for the backward-error estimate of a factorization.
const BACKWARD_ERROR_STEPS: usize = 8;

/// Sparse symmetric matrix stored as its lower triangle (row >= column) in CSC form, with every
/// diagonal entry present (explicit zeros allowed) so that shifts keep the pattern.
#[derive(Debug, Clone)]
pub struct SymmetricLower {
    pub dim: usize,
    pub col_ptr: Vec<usize>,
    pub row_idx: Vec<usize>,
    pub vals: Vec<f64>,
}

impl SymmetricLower {
    /// Builds the lower triangle from (row, col, value) entries of the full symmetric matrix
    /// restricted to row >= col; duplicates are summed, rows sorted, the diagonal always stored.
    pub fn from_lower_entries(dim: usize, mut entries: Vec<(usize, usize, f64)>) -> Result<Self> {
        for &(r, c, v) in &entries {
            if r < c || r >= dim || !v.is_finite() {
                return Err(BearingError::invalid(format!(
                    "entry ({r}, {c}, {v}) is not a finite lower-triangle entry of a {dim} x {dim} matrix"
                )));
            }
        }
        entries.extend((0..dim).map(|i| (i, i, 0.0)));
        entries.par_sort_unstable_by_key(|&(r, c, _)| (c, r));
        let mut col_ptr = vec![0usize; dim + 1];
        let mut row_idx = Vec::with_capacity(entries.len());
        let mut vals: Vec<f64> = Vec::with_capacity(entries.len());
        let mut last = (usize::MAX, usize::MAX);
        for (r, c, v) in entries {
            if (r, c) == last {
                *vals.last_mut().expect("a previous entry") += v;
                continue;
            }
            last = (r, c);
            row_idx.push(r);
            vals.push(v);
            col_ptr[c + 1] += 1;
        }
        for c in 0..dim {
            col_ptr[c + 1] += col_ptr[c];
        }
        Ok(SymmetricLower {
            dim,
            col_ptr,
            row_idx,
            vals,
        })
    }

    /// From CSC arrays of the lower triangle that are already in this type's form (each column's
    /// rows strictly increasing, starting with its diagonal entry; finite values): checked in
    /// O(entries), no sort.
    pub fn from_lower_csc(
        dim: usize,
        col_ptr: Vec<usize>,
        row_idx: Vec<usize>,
        vals: Vec<f64>,
    ) -> Result<Self> {
        let bad = |what: &str| {
            Err(BearingError::invalid(format!(
                "lower-triangle CSC arrays of a {dim} x {dim} matrix: {what}"
            )))
        };
        if col_ptr.len() != dim + 1
            || col_ptr[0] != 0
            || col_ptr[dim] != row_idx.len()
            || row_idx.len() != vals.len()
            || col_ptr.windows(2).any(|w| w[0] > w[1])
        {
            return bad("column pointers do not match the entries");
        }
        for c in 0..dim {
            let rows = &row_idx[col_ptr[c]..col_ptr[c + 1]];
            if rows.first() != Some(&c)
                || rows.windows(2).any(|w| w[0] >= w[1])
                || rows.last().is_some_and(|&r| r >= dim)
            {
                return bad("a column's rows are not increasing from its diagonal entry");
            }
        }
        if vals.iter().any(|v| !v.is_finite()) {
            return bad("an entry is not finite");
        }
        Ok(SymmetricLower {
            dim,
            col_ptr,
            row_idx,
            vals,
        })
    }

    /// y = A x (both triangles): a scatter over columns, split into `SCATTER_PARTS` column ranges,
    /// each with its own accumulator (the ranges' partial products are then summed). The ranges hold
    /// equal numbers of entries, not of columns: a Jordan-Wielandt matrix's lower triangle has
    /// all its off-diagonal entries in its first half of columns.
    pub fn matvec(&self, x: &[f64]) -> Vec<f64> {
        let mut y = vec![0.0; self.dim];
        self.matvec_into(x, &mut y, &mut Vec::new());
        y
    }

    /// [`Self::matvec`] into `y`, with `partials` as the per-range accumulators: repeated
    /// products (a power iteration) reuse them instead of faulting in fresh pages every time.
    /// The partial products are summed in range order, so y does not depend on the thread count.
    pub fn matvec_into(&self, x: &[f64], y: &mut [f64], partials: &mut Vec<Vec<f64>>) {
        lower_matvec_into(&self.col_ptr, &self.row_idx, &self.vals, x, y, partials);
    }

    /// max_i sum_j |a_ij|: an upper bound on the spectral radius (Gershgorin).
    pub fn gershgorin_bound(&self) -> f64 {
        let mut rows = vec![0.0f64; self.dim];
        for c in 0..self.dim {
            for t in self.col_ptr[c]..self.col_ptr[c + 1] {
                let (r, v) = (self.row_idx[t], self.vals[t].abs());
                rows[r] += v;
                if r != c {
                    rows[c] += v;
                }
            }
        }
        rows.into_iter().fold(0.0, f64::max)
    }

    fn symbolic(&self) -> SymbolicSparseColMatRef<'_, usize> {
        SymbolicSparseColMatRef::new_checked(self.dim, self.dim, &self.col_ptr, None, &self.row_idx)
    }
}

/// y = A x for A given by its lower triangle in CSC arrays (rows in any order within a column;
/// the diagonal entry once): see [`SymmetricLower::matvec_into`].
fn lower_matvec_into(
    col_ptr: &[usize],
    row_idx: &[usize],
    vals: &[f64],
    x: &[f64],
    y: &mut [f64],
    partials: &mut Vec<Vec<f64>>,
) {
    let dim = col_ptr.len() - 1;
    let entries = col_ptr[dim];
    // Part k starts at the first column whose entries start at or after k / SCATTER_PARTS of them.
    let ranges = scatter_part_ranges(col_ptr, entries, dim);
    partials.resize_with(ranges.len(), Vec::new);
    ranges
        .par_iter()
        .zip(partials.par_iter_mut())
        .for_each(|(&(first, end), part)| {
            part.clear();
            with_len(part, dim);
            for c in first..end {
                let mut acc = 0.0;
                for t in col_ptr[c]..col_ptr[c + 1] {
                    let (r, v) = (row_idx[t], vals[t]);
                    part[r] += v * x[c];
                    if r != c {
                        acc += v * x[r];
                    }
                }
                part[c] += acc;
            }
        });
    sum_in_order(partials, y);
}

/// The `SCATTER_PARTS` ranges of items 0..len holding equal shares of `total` entries, given
/// the nondecreasing running counts `cumulative` (a column pointer, or each item's end): range
/// k starts at the first item whose count reaches k / SCATTER_PARTS of the total; empty ranges
/// are dropped and the last one ends at `len`.
fn scatter_part_ranges(cumulative: &[usize], total: usize, len: usize) -> Vec<(usize, usize)> {
    let bounds: Vec<usize> = (0..=SCATTER_PARTS)
        .map(|k| {
            cumulative
                .partition_point(|&p| p * SCATTER_PARTS < k * total)
                .min(len)
        })
        .collect();
    let mut ranges: Vec<(usize, usize)> = bounds.windows(2).map(|w| (w[0], w[1])).collect();
    if let Some(last) = ranges.last_mut() {
        last.1 = len;
    }
    ranges.retain(|&(a, b)| a < b);
    ranges
}

/// Positions of the unknowns when their groups are laid out one after the other in `order`
/// (`order[k]` = the k-th group), each group's members in index order: a relabelling that keeps a
/// group's unknowns together.
pub fn group_positions(group_of: &[usize], groups: usize, order: &[usize]) -> Vec<usize> {
    let mut size = vec![0usize; groups];
    for &g in group_of {
        size[g] += 1;
    }
    let mut next = vec![0usize; groups];
    let mut start = 0;
    for &g in order {
        next[g] = start;
        start += size[g];
    }
    group_of
        .iter()
        .map(|&g| {
            let p = next[g];
            next[g] += 1;
            p
        })
        .collect()
}

/// A symmetric matrix relabelled (unknown u at `position_of[u]`) and stored as full rows, both
/// triangles, for row-parallel matvecs without accumulators. With a spatially local order (the
/// agents' nested dissection) the gathers of a matvec hit the caches: on a 10^6-agent kNN
/// formation in random agent order a matvec is ~5x faster so (measured with scipy's CSR
/// product, 2.3e7 entries: 0.144 s in random order, 0.029 s in grid order). Eigenvalues do not
/// depend on the labelling, so Lanczos estimates of sigma_max run on this copy.
pub struct RelabelledSymmetric {
    row_ptr: Vec<usize>,
    cols: Vec<usize>,
    vals: Vec<f64>,
}

impl RelabelledSymmetric {
    pub fn new(a: &SymmetricLower, position_of: &[usize]) -> Result<Self> {
        let dim = a.dim;
        if position_of.len() != dim {
            return Err(BearingError::invalid(format!(
                "a relabelling of {dim} unknowns needs {dim} positions, got {}",
                position_of.len()
            )));
        }
        // Counting sort of both triangles' entries by their new row.
        let mut row_ptr = vec![0usize; dim + 1];
        for c in 0..dim {
            for t in a.col_ptr[c]..a.col_ptr[c + 1] {
                let r = a.row_idx[t];
                row_ptr[position_of[r] + 1] += 1;
                if r != c {
                    row_ptr[position_of[c] + 1] += 1;
                }
            }
        }
        for i in 0..dim {
            row_ptr[i + 1] += row_ptr[i];
        }
        let entries = row_ptr[dim];
        let mut next = row_ptr[..dim].to_vec();
        let mut cols = crate::error::try_vec(0usize, entries, "relabelled matrix")?;
        let mut vals = crate::error::try_vec(0.0f64, entries, "relabelled matrix")?;
        for c in 0..dim {
            let pc = position_of[c];
            for t in a.col_ptr[c]..a.col_ptr[c + 1] {
                let (pr, v) = (position_of[a.row_idx[t]], a.vals[t]);
                cols[next[pr]] = pc;
                vals[next[pr]] = v;
                next[pr] += 1;
                if pr != pc {
                    cols[next[pc]] = pr;
                    vals[next[pc]] = v;
                    next[pc] += 1;
                }
            }
        }
        Ok(RelabelledSymmetric {
            row_ptr,
            cols,
            vals,
        })
    }

    pub fn dim(&self) -> usize {
        self.row_ptr.len() - 1
    }

    /// y = A x in the new labels.
    pub fn matvec(&self, x: &[f64]) -> Vec<f64> {
        let mut y = vec![0.0; self.dim()];
        y.par_iter_mut()
            .with_min_len(4096)
            .enumerate()
            .for_each(|(i, yi)| {
                *yi = (self.row_ptr[i]..self.row_ptr[i + 1])
                    .map(|t| self.vals[t] * x[self.cols[t]])
                    .sum();
            });
        y
    }
}

/// Inertia of a symmetric matrix: numbers of negative, zero and positive eigenvalues.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Inertia {
    pub negative: usize,
    pub zero: usize,
    pub positive: usize,
}

/// The count of eigenvalues of A below `shift`, with the evidence that it is exact.
#[derive(Debug, Clone, PartialEq)]
pub struct ShiftedCount {
    pub shift: f64,
    /// Inertia of A - shift I read off B.
    pub inertia: Inertia,
    /// Power-iteration estimate of ||Q L B L^T Q^T - (A - shift I)||_2: the count is the exact
    /// count of A below some shift within this distance of `shift`.
    pub backward_error: f64,
    /// Number of 2 x 2 pivots in B (0 means the factorization was an LDL^T).
    pub two_by_two_pivots: usize,
    /// max |L_ij| (element growth in the strictly lower part of L).
    pub max_l: f64,
}

impl ShiftedCount {
    /// Eigenvalues of A strictly below the shift (zero pivots never reach here, see `count_below`).
    pub fn below(&self) -> usize {
        self.inertia.negative
    }
}

/// One symbolic analysis of a symmetric pattern, reused for counts at many shifts.
pub struct InertiaCounter {
    matrix: SymmetricLower,
    symbolic: SymbolicCholesky<usize>,
    /// Name of the fill-reducing ordering used, and the multiply-adds of one factorization.
    ordering: &'static str,
    flops: f64,
    /// Buffers of finished factorizations, reused by the next counts: a factor of J(L_B) at 10^6
    /// agents in R^2 holds 1.3 GB, and faulting in fresh pages for it took ~2 s of the one core
    /// that runs the factorization (perf, session 16), more than faer's own zeroing of reused ones.
    spare: Mutex<Vec<FactorBuffers>>,
    /// The matrix in the symbolic analysis' fill-reducing order, made at the first factorization
    /// (faer's numeric factorization would otherwise permute it again for every count: ~1.5 s
    /// of one core per count of J(L_B) at 10^6 agents in R^2).
    permuted: OnceLock<PermutedLower>,
    /// Bytes a factorization may use; None: the machine's available memory, read at each
    /// factorization (tests set a small budget to reach the refusal).
    memory_budget: Option<u64>,
}

/// The lower triangle of Q^T A Q (Q the symbolic analysis' fill-reducing permutation) as faer's
/// numeric factorization would permute it (its own routine, columns' rows unsorted), and where
/// each column's diagonal entry sits.
struct PermutedLower {
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    vals: Vec<f64>,
    diagonal_at: Vec<usize>,
}

/// The arrays one numeric factorization writes (owned by a [`ShiftedFactor`] while it lives).
#[derive(Default)]
struct FactorBuffers {
    l_values: Vec<f64>,
    subdiag: Vec<f64>,
    fwd: Vec<usize>,
    inv: Vec<usize>,
    /// A - shift I (the matrix's values with the shift applied).
    shifted: Vec<f64>,
    /// faer's workspace for the numeric factorization.
    scratch: Option<MemBuffer>,
}

/// `buf.resize(len, 0.0)`, except that a buffer never allocated becomes a fresh zeroed
/// allocation that nothing has touched yet (its pages are faulted in by the factorization's own
/// first pass, not by a serial fill here). Ordinary pages, not huge ones: on the 2-core
/// benchmark machines a fresh 2 MiB page costs more kernel time than the 512 small pages it
/// replaces (10^5 kNN agents in R^3, J(L_B)'s 1.3 GB factor, one sequential count: 13.3 s
/// with huge pages, 11.1 s without; the whole analysis 10-11 s of system time against 6 s;
/// benches/results/sparse-3d/README.md, session 26), and the factorization's blocked access
/// gains nothing measurable from the larger pages.
fn with_len(buf: &mut Vec<f64>, len: usize) {
    if buf.capacity() == 0 {
        *buf = vec![0.0; len];
    } else {
        buf.resize(len, 0.0);
    }
}

/// Multiply-adds of a supernodal factorization with this symbolic structure: column j of a
/// supernode with c columns and r rows below it has (c - 1 - j) + r entries below the diagonal,
/// and eliminating it costs about (entries)(entries + 1) / 2 multiply-adds.
pub fn factorization_flops(symbolic: &SymbolicCholesky<usize>) -> f64 {
    let SymbolicCholeskyRaw::Supernodal(sym) = symbolic.raw() else {
        return f64::NAN;
    };
    let (begin, end, ptr) = (
        sym.supernode_begin(),
        sym.supernode_end(),
        sym.col_ptr_for_row_idx(),
    );
    (0..sym.n_supernodes())
        .map(|s| {
            let c = end[s] - begin[s];
            let r = ptr[s + 1] - ptr[s];
            (0..c)
                .map(|j| ((c - 1 - j + r) * (c - j + r)) as f64 / 2.0)
                .sum::<f64>()
        })
        .sum()
}

/// Multiply-adds of eliminating the unknowns group by group in the order `order` (`order[k]`
/// = the group eliminated k-th), each group's diagonal block dense, as `factorization_flops`
/// counts them for a supernodal factorization without amalgamated zeros. The groups' fill comes
/// from the row subtrees of the elimination tree of `quotient` (the groups' graph): row j of
/// the factor has an entry in column i when i reaches j in the tree from one of j's earlier
/// neighbours; each such entry adds `size[group j]` rows below the diagonal of column i's
/// unknowns. Time linear in the groups' fill, none of it stored.
pub fn grouped_elimination_flops(
    quotient: &crate::ordering::AgentGraph,
    order: &[usize],
    size: &[usize],
) -> f64 {
    const NONE: usize = usize::MAX;
    let groups = order.len();
    let mut position = vec![0usize; groups];
    for (k, &g) in order.iter().enumerate() {
        position[g] = k;
    }
    let (mut parent, mut visited) = (vec![NONE; groups], vec![NONE; groups]);
    // Unknown rows below the diagonal block of each position's group.
    let mut below = vec![0usize; groups];
    for (j, &g) in order.iter().enumerate() {
        visited[j] = j;
        for &h in &quotient.adj[quotient.ptr[g]..quotient.ptr[g + 1]] {
            let mut i = position[h];
            if i >= j {
                continue;
            }
            while visited[i] != j {
                visited[i] = j;
                below[i] += size[g];
                if parent[i] == NONE {
                    parent[i] = j;
                    break;
                }
                i = parent[i];
            }
        }
    }
    order
        .iter()
        .zip(&below)
        .map(|(&g, &r)| {
            let c = size[g];
            (0..c)
                .map(|t| ((c - 1 - t + r) * (c - t + r)) as f64 / 2.0)
                .sum::<f64>()
        })
        .sum()
}

impl InertiaCounter {
    /// AMD ordering of the unknowns, faer's supernodes.
    pub fn new(matrix: SymmetricLower) -> Result<Self> {
        let matrix = Self::with_off_diagonal(matrix)?;
        let symbolic = Self::symbolic_with(&matrix, SymmetricOrdering::Amd)?;
        let flops = factorization_flops(&symbolic);
        Ok(InertiaCounter {
            matrix,
            symbolic,
            ordering: "AMD",
            flops,
            spare: Mutex::new(Vec::new()),
            permuted: OnceLock::new(),
            memory_budget: None,
        })
    }

    /// Unknowns in groups (`group_of[i]` < `groups`) kept together: AMD orders the quotient graph
    /// of the groups, each group's unknowns are numbered consecutively and its diagonal block is
    /// stored dense (explicit zeros), so a group's columns form one supernode and Bunch-Kaufman
    /// can pair any two of its unknowns in a 2 x 2 pivot. For a Jordan-Wielandt matrix whose
    /// groups hold both an agent's unknowns and its equations, that keeps the pairs whose
    /// coupling is the agent's own block inside one pivot search.
    pub fn new_grouped(matrix: SymmetricLower, group_of: &[usize], groups: usize) -> Result<Self> {
        Self::new_grouped_best(&matrix, group_of, groups, &[("AMD (groups)", None)])
    }

    /// `new_grouped` trying several elimination orders of the groups (`(name, Some(order))`,
    /// `order[position] = group`, e.g. a nested dissection of the agents; `(name, None)` = AMD on
    /// the quotient graph) and keeping the one whose factorization needs the fewest flops.
    pub fn new_grouped_best(
        matrix: &SymmetricLower,
        group_of: &[usize],
        groups: usize,
        candidates: &[(&'static str, Option<&[usize]>)],
    ) -> Result<Self> {
        let n = matrix.dim;
        if group_of.len() != n || group_of.iter().any(|&g| g >= groups) {
            return Err(BearingError::invalid(
                "every unknown needs a group index below the number of groups",
            ));
        }
        // The matrix with dense diagonal blocks: the same for every candidate order, only the
        // symbolic analysis differs.
        let padded =
            Self::with_off_diagonal(Self::with_dense_group_blocks(matrix, group_of, groups)?)?;
        // The candidates' orderings are single-threaded: run them side by side (10^6 agents in
        // R^2: ~21 s of one core for both matrices' two candidates with their symbolic
        // analyses). They are compared by the multiply-adds of their group-level elimination
        // (`grouped_elimination_flops`, linear in the groups' fill); only the cheapest gets
        // faer's symbolic analysis of the unknowns (10^5 kNN agents in R^3: ~1.6 of 2.3
        // thread-s went to the analyses of orders not kept). The interrupt checkpoints stay
        // outside the rayon closures (see `interrupt`).
        crate::interrupt::check()?;
        let quotient = (candidates.len() > 1 || candidates.iter().any(|c| c.1.is_none()))
            .then(|| Self::quotient_graph(matrix, group_of, groups));
        let mut size = vec![0usize; groups];
        for &g in group_of {
            size[g] += 1;
        }
        let ordered: Vec<(Vec<usize>, &'static str, f64)> = candidates
            .par_iter()
            .map(|&(name, order)| {
                let g_fwd = match order {
                    Some(order) => {
                        let mut seen = vec![false; groups];
                        if order.len() != groups
                            || order
                                .iter()
                                .any(|&g| g >= groups || std::mem::replace(&mut seen[g], true))
                        {
                            return Err(BearingError::invalid(
                                "a group order must be a permutation of the groups",
                            ));
                        }
                        order.to_vec()
                    }
                    None => crate::ordering::amd_order(
                        quotient.as_ref().expect("built when AMD is a candidate"),
                    )?,
                };
                let estimate = match &quotient {
                    Some(q) if candidates.len() > 1 => grouped_elimination_flops(q, &g_fwd, &size),
                    _ => 0.0,
                };
                Ok((g_fwd, name, estimate))
            })
            .collect::<Result<_>>()?;
        crate::interrupt::check()?;
        // The cheapest; the first listed among equals (as a sequential loop would keep it).
        let mut best: Option<(Vec<usize>, &'static str, f64)> = None;
        for candidate in ordered {
            if best.as_ref().is_none_or(|b| candidate.2 < b.2) {
                best = Some(candidate);
            }
        }
        let (g_fwd, ordering, _) =
            best.ok_or_else(|| BearingError::invalid("no ordering candidates given"))?;
        let inv = group_positions(group_of, groups, &g_fwd);
        let mut fwd = vec![0usize; n];
        for (i, &pos) in inv.iter().enumerate() {
            fwd[pos] = i;
        }
        let perm = faer::perm::PermRef::new_checked(&fwd, &inv, n);
        let symbolic = Self::symbolic_with(&padded, SymmetricOrdering::Custom(perm))?;
        let flops = factorization_flops(&symbolic);
        Ok(InertiaCounter {
            matrix: padded,
            symbolic,
            ordering,
            flops,
            spare: Mutex::new(Vec::new()),
            permuted: OnceLock::new(),
            memory_budget: None,
        })
    }

    /// Name of the ordering in use and the multiply-adds of one factorization.
    pub fn ordering(&self) -> (&'static str, f64) {
        (self.ordering, self.flops)
    }

    /// The quotient graph of the groups: adjacent when an entry of `matrix` couples them.
    pub(crate) fn quotient_graph(
        matrix: &SymmetricLower,
        group_of: &[usize],
        groups: usize,
    ) -> crate::ordering::AgentGraph {
        let n = matrix.dim;
        // Quotient graph: the groups, adjacent when an entry couples them. A column's rows are
        // sorted, so a group's consecutive rows give one edge, not one per entry.
        let edges: Vec<[usize; 2]> = (0..n)
            .into_par_iter()
            .flat_map_iter(|c| {
                let gc = group_of[c];
                let mut last = gc;
                matrix.row_idx[matrix.col_ptr[c]..matrix.col_ptr[c + 1]]
                    .iter()
                    .filter_map(move |&r| {
                        let gr = group_of[r];
                        (gr != gc && gr != std::mem::replace(&mut last, gr)).then_some([gr, gc])
                    })
            })
            .collect();
        crate::ordering::AgentGraph::from_edges(groups, &edges)
    }

    /// faer picks its simplicial factorization for a pattern without off-diagonal entries (a
    /// diagonal matrix: no fill, flop ratio 0 / 0) whatever the threshold; one explicit zero at
    /// (1, 0) keeps it supernodal (the values are unchanged). A 1 x 1 matrix is counted directly.
    fn with_off_diagonal(matrix: SymmetricLower) -> Result<SymmetricLower> {
        if matrix.dim < 2 || matrix.row_idx.len() > matrix.dim {
            return Ok(matrix);
        }
        let mut entries: Vec<(usize, usize, f64)> = (0..matrix.dim)
            .map(|c| (c, c, matrix.vals[matrix.col_ptr[c]]))
            .collect();
        entries.push((1, 0, 0.0));
        SymmetricLower::from_lower_entries(matrix.dim, entries)
    }

    /// `matrix` with explicit zeros for every pair of unknowns inside a group (dense diagonal
    /// blocks, so each group's columns form one supernode): each column's rows merged with its
    /// group's later members (both sorted), no sort of the entries.
    fn with_dense_group_blocks(
        matrix: &SymmetricLower,
        group_of: &[usize],
        groups: usize,
    ) -> Result<SymmetricLower> {
        let n = matrix.dim;
        // Members of each group, in index order (sorted).
        let mut members: Vec<Vec<usize>> = vec![Vec::new(); groups];
        for (i, &g) in group_of.iter().enumerate() {
            members[g].push(i);
        }
        let mut col_ptr = Vec::with_capacity(n + 1);
        col_ptr.push(0usize);
        let mut row_idx = Vec::with_capacity(matrix.row_idx.len());
        let mut vals = Vec::with_capacity(matrix.vals.len());
        for c in 0..n {
            let span = matrix.col_ptr[c]..matrix.col_ptr[c + 1];
            let (rows, values) = (&matrix.row_idx[span.clone()], &matrix.vals[span]);
            let group = &members[group_of[c]];
            let mut extra = group[group.partition_point(|&i| i <= c)..]
                .iter()
                .peekable();
            for (&r, &v) in rows.iter().zip(values) {
                while let Some(&&e) = extra.peek() {
                    if e >= r {
                        break;
                    }
                    row_idx.push(e);
                    vals.push(0.0);
                    extra.next();
                }
                if extra.peek() == Some(&&r) {
                    extra.next();
                }
                row_idx.push(r);
                vals.push(v);
            }
            for &e in extra {
                row_idx.push(e);
                vals.push(0.0);
            }
            col_ptr.push(row_idx.len());
        }
        SymmetricLower::from_lower_csc(n, col_ptr, row_idx, vals)
    }

    fn symbolic_with(
        matrix: &SymmetricLower,
        ordering: SymmetricOrdering<'_, usize>,
    ) -> Result<SymbolicCholesky<usize>> {
        let params = CholeskySymbolicParams {
            // The simplicial variant of faer's intranode LBL^T is an LDL^T without pivoting.
            supernodal_flop_ratio_threshold: SupernodalThreshold::FORCE_SUPERNODAL,
            ..Default::default()
        };
        factorize_symbolic_cholesky(matrix.symbolic(), Side::Lower, ordering, params).map_err(|e| {
            BearingError::numerical(format!("symbolic sparse factorization failed: {e:?}"))
        })
    }

    pub fn matrix(&self) -> &SymmetricLower {
        &self.matrix
    }

    /// Entries of the factor L (its size in memory, in doubles).
    pub fn factor_entries(&self) -> usize {
        self.symbolic.len_val()
    }

    /// Factors A - shift I and counts its inertia; estimates the backward error. An exactly zero
    /// or non-finite pivot (shift on an eigenvalue, or breakdown) is a `Numerical` error: the
    /// caller picks another shift.
    pub fn count_below(&self, shift: f64) -> Result<ShiftedCount> {
        self.count_checked_against(shift, shift)
    }

    /// `count_below(shift)` with the backward error measured against A - reference_shift I
    /// (different from `shift` only to test the estimator).
    fn count_checked_against(&self, shift: f64, reference_shift: f64) -> Result<ShiftedCount> {
        if self.matrix.dim <= 1 {
            return self.count_scalar(shift);
        }
        let numeric = self.factor(shift)?;
        let factor = numeric.view()?;
        let (inertia, two_by_two_pivots, max_l) = factor.inertia();
        if inertia.zero > 0 {
            return Err(BearingError::numerical(format!(
                "A - {shift:.3e} I has {} exactly zero pivots: the shift is an eigenvalue to rounding",
                inertia.zero
            )));
        }
        let coordinates = match self.permuted.get() {
            Some(permuted) if self.matrix.dim >= FACTOR_ORDER_MIN_DIM => {
                Coordinates::FactorOrder(permuted)
            }
            _ => Coordinates::Original(&self.matrix),
        };
        let backward_error = factor.backward_error(coordinates, reference_shift);
        Ok(ShiftedCount {
            shift,
            inertia,
            backward_error,
            two_by_two_pivots,
            max_l,
        })
    }

    /// The count of a 0 x 0 or 1 x 1 matrix (no factorization needed; faer's symbolic analysis
    /// of it is simplicial).
    fn count_scalar(&self, shift: f64) -> Result<ShiftedCount> {
        if !shift.is_finite() {
            return Err(BearingError::invalid(format!(
                "inertia shift must be finite, got {shift}"
            )));
        }
        let mut inertia = Inertia {
            negative: 0,
            zero: 0,
            positive: 0,
        };
        if let Some(&a) = self.matrix.vals.first() {
            let v = a - shift;
            if v == 0.0 {
                return Err(BearingError::numerical(format!(
                    "A - {shift:.3e} I has 1 exactly zero pivots: the shift is an eigenvalue to rounding"
                )));
            }
            if v < 0.0 {
                inertia.negative = 1;
            } else {
                inertia.positive = 1;
            }
        }
        Ok(ShiftedCount {
            shift,
            inertia,
            backward_error: 0.0,
            two_by_two_pivots: 0,
            max_l: 0.0,
        })
    }

    /// Bytes of one numeric factorization ([`factor_bytes`] with faer's workspace for it), the
    /// amount `factor` checks against the available memory.
    pub fn factorization_bytes(&self) -> f64 {
        let scratch = self
            .symbolic
            .factorize_numeric_intranode_lblt_scratch::<f64>(self.parallelism(), lblt_params())
            .or(self
                .symbolic
                .solve_in_place_scratch::<f64>(1, self.parallelism()));
        factor_bytes(
            self.symbolic.len_val(),
            self.matrix.dim,
            self.matrix.vals.len(),
            scratch.size_bytes(),
        )
    }

    /// Factorizations refuse (`TooLarge`) above `bytes` instead of the available memory.
    #[cfg(test)]
    pub(crate) fn set_memory_budget(&mut self, bytes: u64) {
        self.memory_budget = Some(bytes);
    }

    /// The numeric LBL^T factorization of A - shift I (kept for solves: inverse iteration),
    /// refused (`TooLarge`) when its factor and workspace, known from the symbolic analysis
    /// ([`factor_bytes`]), exceed the available memory. An
    /// exactly zero or non-finite pivot is a `Numerical` error.
    pub fn factor(&self, shift: f64) -> Result<ShiftedFactor<'_>> {
        crate::interrupt::check()?; // Ctrl-C granularity of the sparse path: one factorization
        let a = &self.matrix;
        let n = a.dim;
        if !shift.is_finite() {
            return Err(BearingError::invalid(format!(
                "inertia shift must be finite, got {shift}"
            )));
        }
        let par = self.parallelism();
        let params = lblt_params();
        let SymbolicCholeskyRaw::Supernodal(sym) = self.symbolic.raw() else {
            return Err(BearingError::numerical(
                "expected a supernodal symbolic factorization",
            ));
        };
        let spare = self.spare.lock().ok().and_then(|mut s| s.pop());
        if spare.is_none() {
            crate::generic::check_working_memory_against(
                &format!(
                    "the sparse LBL^T factorization (n = {n}, {} entries in its factor L)",
                    self.symbolic.len_val()
                ),
                self.factorization_bytes(),
                self.memory_budget
                    .or_else(crate::generic::available_memory_bytes),
            )?;
        }
        let permuted = crate::once::get_or_compute(&self.permuted, || self.permute());
        let mut bufs = spare.unwrap_or_default();
        // A reused buffer already has every length below, so the resizes write nothing then.
        with_len(&mut bufs.shifted, permuted.vals.len());
        bufs.shifted
            .par_chunks_mut(1 << 16)
            .zip(permuted.vals.par_chunks(1 << 16))
            .for_each(|(to, from)| to.copy_from_slice(from));
        for &at in &permuted.diagonal_at {
            bufs.shifted[at] -= shift;
        }
        // faer zeroes L's values itself; only the lengths matter here.
        with_len(&mut bufs.l_values, self.symbolic.len_val());
        bufs.subdiag.resize(n, 0.0);
        bufs.subdiag.fill(0.0); // as a fresh factorization starts (faer writes every entry)
        bufs.fwd.resize(n, 0);
        bufs.inv.resize(n, 0);
        let mut scratch = match bufs.scratch.take() {
            Some(m) => m,
            None => {
                let req = supernodal::factorize_supernodal_numeric_intranode_lblt_scratch::<
                    usize,
                    f64,
                >(sym, par, params);
                MemBuffer::try_new(req).map_err(|_| {
                    BearingError::numerical("not enough memory for the sparse LBL^T factorization")
                })?
            }
        };
        let pattern = SymbolicSparseColMatRef::new_unsorted_checked(
            n,
            n,
            &permuted.col_ptr,
            None,
            &permuted.row_idx,
        );
        supernodal::factorize_supernodal_numeric_intranode_lblt(
            &mut bufs.l_values,
            &mut bufs.subdiag,
            &mut bufs.fwd,
            &mut bufs.inv,
            SparseColMatRef::new(pattern, &bufs.shifted),
            sym,
            par,
            MemStack::new(&mut scratch),
            params,
        );
        bufs.scratch = Some(scratch);
        let factor = ShiftedFactor {
            counter: self,
            shift,
            bufs,
        };
        if factor
            .bufs
            .l_values
            .par_iter()
            .chain(&factor.bufs.subdiag)
            .any(|v| !v.is_finite())
        {
            return Err(BearingError::numerical(format!(
                "the LBL^T factorization of A - {shift:.3e} I broke down (zero or non-finite pivot)"
            )));
        }
        Ok(factor)
    }

    /// The matrix permuted by the symbolic analysis' fill-reducing order, by faer's own routine
    /// (the input its numeric factorization would build for itself).
    /// Permutes the matrix into the fill-reducing order now, once (every factorization starts
    /// from that copy): called before two counts run side by side, so that they do not both
    /// build it.
    pub fn prepare(&self) {
        crate::once::get_or_compute(&self.permuted, || self.permute());
    }

    fn permute(&self) -> PermutedLower {
        let a = &self.matrix;
        let n = a.dim;
        let (mut col_ptr, mut row_idx, mut vals) = (
            vec![0usize; n + 1],
            crate::formation::large_vec(0usize, a.row_idx.len()),
            crate::formation::large_vec(0.0f64, a.vals.len()),
        );
        match self.symbolic.perm() {
            Some(perm) => {
                let mut mem = MemBuffer::new(faer::sparse::utils::permute_self_adjoint_scratch::<
                    usize,
                >(n));
                faer::sparse::utils::permute_self_adjoint_to_unsorted(
                    &mut vals,
                    &mut col_ptr,
                    &mut row_idx,
                    SparseColMatRef::new(a.symbolic(), &a.vals),
                    perm,
                    Side::Lower,
                    Side::Lower,
                    MemStack::new(&mut mem),
                );
            }
            None => {
                col_ptr.copy_from_slice(&a.col_ptr);
                row_idx.copy_from_slice(&a.row_idx);
                vals.copy_from_slice(&a.vals);
            }
        }
        // Every diagonal entry is stored (`SymmetricLower`), so each column has one.
        let diagonal_at = (0..n)
            .into_par_iter()
            .map(|c| {
                (col_ptr[c]..col_ptr[c + 1])
                    .find(|&t| row_idx[t] == c)
                    .expect("every diagonal entry is stored")
            })
            .collect();
        PermutedLower {
            col_ptr,
            row_idx,
            vals,
            diagonal_at,
        }
    }

    /// faer's parallel supernodal factorization costs far more than it saves on small
    /// supernodes (measured: 2-D kNN, n = 1e5, 8e7 multiply-adds: 0.11 s sequential, 0.9-2.2 s
    /// with 2 threads); parallelism only pays for large dense separators, i.e. many flops per
    /// unknown. Measured on 2 cores (session 14, kNN, sequential / parallel s per factorization):
    /// R^2 n = 1e6, 1.3e3 and 4.1e3 multiply-adds per unknown: 2.3-3.2 / 4.8-7.6 and 6.3-6.7 /
    /// 10.1-14.5; R^3 n = 5e4, 1.2e5 per unknown: 1.7 / 1.6 (even), 4e5: 11.1-11.9 / 7.5-9.7.
    /// Session 26 (J(L_B) of kNN-4 digraphs in R^3, one count alone, METIS order): n = 5e4,
    /// 1.4e5 per unknown: 2.7-3.3 / 6.7-8.4; n = 1e5, 3e5 per unknown: 9.0-11.1 / 16.9-21.1,
    /// with 14-32 s of system time in the parallel runs (idle workers spinning and waking for
    /// each supernode's small products). Parallel stays above 1e6 per unknown, where the dense
    /// top separators dominate; no factorization that large fits this machine's memory for J.
    fn parallelism(&self) -> faer::Par {
        if self.flops >= PARALLEL_MIN_FLOPS
            && self.flops >= PARALLEL_MIN_FLOPS_PER_UNKNOWN * self.matrix.dim as f64
        {
            faer::get_global_parallelism()
        } else {
            faer::Par::Seq
        }
    }
}

/// A numeric factorization A - shift I = Q L B L^T Q^T (owned values), for counts and solves.
pub struct ShiftedFactor<'a> {
    counter: &'a InertiaCounter,
    pub shift: f64,
    bufs: FactorBuffers,
}

impl Drop for ShiftedFactor<'_> {
    /// The buffers go back to the counter for its next factorization.
    fn drop(&mut self) {
        if let Ok(mut spare) = self.counter.spare.lock() {
            spare.push(std::mem::take(&mut self.bufs));
        }
    }
}

impl ShiftedFactor<'_> {
    fn view(&self) -> Result<Factor<'_>> {
        let SymbolicCholeskyRaw::Supernodal(sym) = self.counter.symbolic.raw() else {
            return Err(BearingError::numerical(
                "expected a supernodal symbolic factorization",
            ));
        };
        let b = &self.bufs;
        let n = b.fwd.len();
        Ok(Factor {
            lblt: SupernodalIntranodeLbltRef::new(sym, &b.l_values, &b.subdiag, unsafe {
                // fwd / inv are the inverse permutations faer's factorization wrote.
                faer::perm::PermRef::new_unchecked(&b.fwd, &b.inv, n)
            }),
            subdiag: &b.subdiag,
            fill: self.counter.symbolic.perm().map(|p| p.arrays().0.to_vec()),
            dynamic_fwd: &b.fwd,
        })
    }

    /// rhs <- (A - shift I)^{-1} rhs for every column (the computed factors' inverse).
    pub fn solve_in_place(&self, mut rhs: faer::MatMut<'_, f64>) -> Result<()> {
        let factor = self.view()?;
        let n = self.bufs.fwd.len();
        if rhs.nrows() != n {
            return Err(BearingError::invalid(format!(
                "right-hand side has {} rows, the factor {n}",
                rhs.nrows()
            )));
        }
        let k = rhs.ncols();
        let par = self.counter.parallelism();
        let mut z = faer::Mat::<f64>::zeros(n, k);
        for c in 0..k {
            for i in 0..n {
                z[(i, c)] = rhs[(factor.original_index(i), c)];
            }
        }
        let mut mem =
            MemBuffer::try_new(self.counter.symbolic.solve_in_place_scratch::<f64>(k, par))
                .map_err(|_| BearingError::numerical("not enough memory for the sparse solve"))?;
        factor.lblt.solve_in_place_no_numeric_permute_with_conj(
            faer::Conj::No,
            z.as_mut(),
            par,
            MemStack::new(&mut mem),
        );
        for c in 0..k {
            for i in 0..n {
                rhs[(factor.original_index(i), c)] = z[(i, c)];
            }
        }
        Ok(())
    }
}

/// A computed factorization A - s I ~ Q L B L^T Q^T, Q = (fill-reducing) o (intranode pivoting).
struct Factor<'a> {
    lblt: SupernodalIntranodeLbltRef<'a, usize, f64>,
    subdiag: &'a [f64],
    fill: Option<Vec<usize>>,
    dynamic_fwd: &'a [usize],
}

impl Factor<'_> {
    /// Inertia of B, the number of its 2 x 2 blocks and max |L_ij| below the diagonal.
    fn inertia(&self) -> (Inertia, usize, f64) {
        let sym = self.lblt.symbolic();
        let subdiag = self.subdiag();
        let mut inertia = Inertia {
            negative: 0,
            zero: 0,
            positive: 0,
        };
        let (mut pairs, mut max_l) = (0usize, 0.0f64);
        for s in 0..sym.n_supernodes() {
            let node = self.lblt.supernode(s);
            let ls = node.val();
            let size = ls.ncols();
            for j in 0..size {
                for i in j + 1..ls.nrows() {
                    max_l = max_l.max(ls[(i, j)].abs());
                }
            }
            let mut j = 0;
            while j < size {
                let b = subdiag[node.start() + j];
                if b == 0.0 {
                    let d = ls[(j, j)];
                    match d.partial_cmp(&0.0) {
                        Some(std::cmp::Ordering::Less) => inertia.negative += 1,
                        Some(std::cmp::Ordering::Greater) => inertia.positive += 1,
                        _ => inertia.zero += 1,
                    }
                    j += 1;
                } else {
                    // [[a, b], [b, c]]: det < 0 -> one of each sign; det > 0 -> both of trace's sign.
                    let (a, c) = (ls[(j, j)], ls[(j + 1, j + 1)]);
                    let det = a * c - b * b;
                    if det < 0.0 {
                        inertia.negative += 1;
                        inertia.positive += 1;
                    } else if det > 0.0 {
                        if a + c < 0.0 {
                            inertia.negative += 2;
                        } else {
                            inertia.positive += 2;
                        }
                    } else {
                        inertia.zero += 1;
                        if a + c < 0.0 {
                            inertia.negative += 1;
                        } else {
                            inertia.positive += 1;
                        }
                    }
                    pairs += 1;
                    j += 2;
                }
            }
        }
        (inertia, pairs, max_l)
    }

    fn subdiag(&self) -> &[f64] {
        self.subdiag
    }

    /// Original index of the unknown at `position` of the factored ordering.
    fn original_index(&self, position: usize) -> usize {
        let p = self.dynamic_fwd[position];
        match &self.fill {
            Some(fill) => fill[p],
            None => p,
        }
    }

    /// y = Q L B L^T Q^T x; `original[i]` = the original index of position i of the factored
    /// ordering, `position` its inverse ([`Factor::positions`]); `work` holds the intermediate
    /// vectors (reused between the products of a power iteration).
    fn apply_into(
        &self,
        x: &[f64],
        original: &[usize],
        position: &[usize],
        work: &mut ApplyWork,
        y: &mut [f64],
    ) {
        let sym = self.lblt.symbolic();
        let n = sym.nrows();
        let inv = self.lblt.perm().arrays().1;
        let subdiag = self.subdiag();
        // z = Q^T x in the factored ordering.
        let ApplyWork { qx, partials } = work;
        qx.resize(n, 0.0);
        qx.par_iter_mut()
            .zip(original.par_iter())
            .for_each(|(z, &o)| *z = x[o]);
        let z: &[f64] = qx;
        let supernodes = sym.n_supernodes();
        // One pass over L: each supernode computes its slice w of B L^T z (it reads z only) and
        // at once scatters L w into its part's accumulator, while its columns are in cache. (This
        // product is ~2/3 of a count's estimate at 10^6 agents, perf; in two passes, its L^T sums
        // were one chain of additions per column, bound by the adder's latency.)
        // The parts are consecutive supernodes holding equal shares of L's entries (the top
        // separators' few supernodes hold much of the fill): fixed by the factor's structure,
        // so the sums, like the L pass's, do not depend on the thread count.
        let entries: Vec<usize> = (0..supernodes)
            .scan(0usize, |total, s| {
                let ls = self.lblt.supernode(s).val();
                *total += ls.nrows() * ls.ncols();
                Some(*total)
            })
            .collect();
        let total = entries.last().copied().unwrap_or(0);
        // Part k ends after the supernodes whose entries reach k / SCATTER_PARTS of them.
        let ranges = scatter_part_ranges(&entries, total, supernodes);
        partials.resize_with(ranges.len(), Vec::new);
        ranges
            .par_iter()
            .zip(partials.par_iter_mut())
            .for_each(|(&(first, end), acc)| {
                acc.clear();
                with_len(acc, n);
                let (mut local, mut below, mut w) = (Vec::new(), Vec::new(), Vec::new());
                for s in first..end {
                    let node = self.lblt.supernode(s);
                    let ls = node
                        .val()
                        .try_as_col_major()
                        .expect("faer stores a supernode's values by columns");
                    let (start, size, rows) = (node.start(), ls.ncols(), ls.nrows());
                    let column = |j: usize| ls.col(j).as_slice();
                    // The supernode's rows of z: its own unknowns, then the rows below its
                    // diagonal block (gathered once per supernode, not once per column).
                    local.clear();
                    local.extend_from_slice(&z[start..start + size]);
                    local.extend(node.pattern().iter().map(|&row| z[inv[row]]));
                    // w = L^T z on the supernode's columns, z_j + sum_{i > j} l_ij z_i in row
                    // order per column; four columns at a time share the loop over their
                    // common rows (four independent sums instead of one chain of additions).
                    w.clear();
                    let mut j = 0;
                    while j < size {
                        let group = (size - j).min(4);
                        let mut sums = [0.0f64; 4];
                        for (q, sum) in sums.iter_mut().enumerate().take(group) {
                            let c = column(j + q);
                            *sum = local[j + q];
                            for i in j + q + 1..j + group {
                                *sum += c[i] * local[i];
                            }
                        }
                        if group == 4 {
                            let (c0, c1, c2, c3) =
                                (column(j), column(j + 1), column(j + 2), column(j + 3));
                            for i in j + 4..rows {
                                let x = local[i];
                                sums[0] += c0[i] * x;
                                sums[1] += c1[i] * x;
                                sums[2] += c2[i] * x;
                                sums[3] += c3[i] * x;
                            }
                        } else {
                            // Narrow supernodes (most of a 2-D problem's): one column's sum
                            // split over four lanes instead.
                            for (q, sum) in sums.iter_mut().enumerate().take(group) {
                                let from = j + group;
                                *sum += dot_in_lanes(&column(j + q)[from..], &local[from..rows]);
                            }
                        }
                        w.extend_from_slice(&sums[..group]);
                        j += group;
                    }
                    // w <- B w: B's 2 x 2 blocks lie inside a supernode (intranode pivoting).
                    let mut j = 0;
                    while j < size {
                        let (d, b) = (column(j)[j], subdiag[start + j]);
                        if b == 0.0 {
                            w[j] *= d;
                            j += 1;
                        } else {
                            let (u, v, e) = (w[j], w[j + 1], column(j + 1)[j + 1]);
                            w[j] = d * u + b * v;
                            w[j + 1] = b * u + e * v;
                            j += 2;
                        }
                    }
                    // acc += L w, column by column: the rows below the diagonal block are summed
                    // contiguously, then scattered once per row (not once per column).
                    below.clear();
                    below.resize(rows - size, 0.0);
                    let own = &mut acc[start..start + size];
                    for (j, &wj) in w.iter().enumerate() {
                        let c = column(j);
                        own[j] += wj;
                        for (o, l) in own[j + 1..].iter_mut().zip(&c[j + 1..size]) {
                            *o += l * wj;
                        }
                        for (b, l) in below.iter_mut().zip(&c[size..]) {
                            *b += l * wj;
                        }
                    }
                    for (&row, b) in node.pattern().iter().zip(&below) {
                        acc[inv[row]] += b;
                    }
                }
            });
        // Q^T x is no longer needed: its vector takes the sum.
        sum_in_order(partials, qx);
        let lz: &[f64] = qx;
        y.par_iter_mut()
            .zip(position.par_iter())
            .for_each(|(y, &p)| *y = lz[p]);
    }

    /// `original[i]` = the original index of position i of the factored ordering, and its
    /// inverse (computed once per factorization for the backward-error products).
    fn positions(&self) -> (Vec<usize>, Vec<usize>) {
        let n = self.dynamic_fwd.len();
        let original: Vec<usize> = (0..n)
            .into_par_iter()
            .map(|i| self.original_index(i))
            .collect();
        with_inverse(original)
    }

    /// [`Self::positions`] relative to the fill-reducing order ([`PermutedLower`]'s unknowns):
    /// only the intranode pivoting, which moves unknowns within a supernode.
    fn pivot_positions(&self) -> (Vec<usize>, Vec<usize>) {
        with_inverse(self.dynamic_fwd.to_vec())
    }

    /// Power-iteration estimate of ||Q L B L^T Q^T - (A - s I)||_2: the largest ||E v|| over
    /// the iteration's unit vectors v, each a lower bound of ||E||_2. (In exact arithmetic the
    /// iterates' values rise monotonically; computed, E v is of the order of its own rounding
    /// and they scatter by factors of 2-3, so the last iterate alone can understate what an
    /// earlier one showed.)
    fn backward_error(&self, coordinates: Coordinates<'_>, shift: f64) -> f64 {
        let n = self.dynamic_fwd.len();
        let mut state = 0x9E37_79B9_7F4A_7C15u64 ^ n as u64;
        let mut v: Vec<f64> = (0..n)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
            })
            .collect();
        let (original, position) = match coordinates {
            Coordinates::Original(_) => self.positions(),
            Coordinates::FactorOrder(_) => self.pivot_positions(),
        };
        let (col_ptr, row_idx, vals) = match coordinates {
            Coordinates::Original(a) => (&a.col_ptr, &a.row_idx, &a.vals),
            Coordinates::FactorOrder(a) => (&a.col_ptr, &a.row_idx, &a.vals),
        };
        // Every vector of the iteration is allocated once (fresh pages for each product cost
        // more than the product at 10^6 unknowns).
        // A's product takes the L pass's accumulators (each use clears them).
        let mut work = ApplyWork::default();
        let (mut f, mut av, mut e) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        let mut estimate = 0.0;
        for _ in 0..BACKWARD_ERROR_STEPS {
            let norm = crate::reductions::norm(&v);
            if norm == 0.0 {
                return estimate;
            }
            v.par_iter_mut().for_each(|x| *x /= norm);
            self.apply_into(&v, &original, &position, &mut work, &mut f);
            lower_matvec_into(col_ptr, row_idx, vals, &v, &mut av, &mut work.partials);
            e.par_iter_mut()
                .zip(&f)
                .zip(&av)
                .zip(&v)
                .for_each(|(((e, f), a), x)| *e = f - (a - shift * x));
            estimate = f64::max(estimate, crate::reductions::norm(&e));
            std::mem::swap(&mut v, &mut e);
        }
        estimate
    }
}

/// sum_i a_i b_i over four interleaved partial sums (element i goes to sum i mod 4), added as
/// (s0 + s1) + (s2 + s3), then the remainder left to right: independent additions that the
/// compiler vectorizes, where one running sum waits for each addition in turn.
fn dot_in_lanes(a: &[f64], b: &[f64]) -> f64 {
    let mut lanes = [0.0f64; 4];
    let (head_a, tail_a) = a.split_at(a.len() - a.len() % 4);
    let (head_b, tail_b) = b.split_at(head_a.len());
    for (x, y) in head_a.chunks_exact(4).zip(head_b.chunks_exact(4)) {
        for k in 0..4 {
            lanes[k] += x[k] * y[k];
        }
    }
    let mut sum = (lanes[0] + lanes[1]) + (lanes[2] + lanes[3]);
    for (x, y) in tail_a.iter().zip(tail_b) {
        sum += x * y;
    }
    sum
}

/// Where the backward-error power iteration works: A's own unknowns, or the fill-reducing order
/// (the same ||E||; there the products gather from nearby unknowns, not from all over vectors
/// of 10^6 and more: ~40% of a count's estimate at 10^6 agents went to A's product in the input
/// order, perf, session 16).
#[derive(Clone, Copy)]
enum Coordinates<'m> {
    Original(&'m SymmetricLower),
    FactorOrder(&'m PermutedLower),
}

/// Unknowns from which the backward error is estimated in the fill-reducing order (vectors of
/// 1 MiB and more; smaller counts keep their estimates of earlier versions bit for bit).
const FACTOR_ORDER_MIN_DIM: usize = 1 << 17;

/// A permutation (`original[i]` = the unknown at position i) and its inverse.
fn with_inverse(original: Vec<usize>) -> (Vec<usize>, Vec<usize>) {
    let mut position = vec![0usize; original.len()];
    for (i, &o) in original.iter().enumerate() {
        position[o] = i;
    }
    (original, position)
}

/// The intermediate vectors of [`Factor::apply_into`].
#[derive(Default)]
struct ApplyWork {
    /// Q^T x in the factored ordering, then the sum of the L pass.
    qx: Vec<f64>,
    /// The L pass's per-part accumulators.
    partials: Vec<Vec<f64>>,
}

/// y = the sum of `partials` (all of y's length), added in their order: parallel over chunks of
/// y, so the result depends only on how many partials there are.
fn sum_in_order(partials: &[Vec<f64>], y: &mut [f64]) {
    y.par_chunks_mut(1 << 14).enumerate().for_each(|(k, out)| {
        let (from, len) = (k << 14, out.len());
        out.iter_mut().for_each(|o| *o = 0.0);
        for p in partials {
            out.iter_mut()
                .zip(&p[from..from + len])
                .for_each(|(o, x)| *o += x);
        }
    });
}

fn lblt_params() -> Spec<LbltParams, f64> {
    let mut params: Spec<LbltParams, f64> = Default::default();
    params.pivoting = PivotingStrategy::Rook;
    params
}

/// Bytes of one numeric LBL^T factorization of an n x n matrix with `matrix_entries` stored
/// entries: the factor's `factor_entries` values (the symbolic analysis gives their count before
/// anything is allocated), the 2x2-pivot subdiagonal and the two pivot permutations, the shifted
/// copy of the matrix, and faer's workspace.
pub fn factor_bytes(
    factor_entries: usize,
    n: usize,
    matrix_entries: usize,
    scratch_bytes: usize,
) -> f64 {
    8.0 * factor_entries as f64
        + (8.0 + 2.0 * std::mem::size_of::<usize>() as f64) * n as f64
        + 8.0 * matrix_entries as f64
        + scratch_bytes as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::Mat;

    fn xorshift(state: &mut u64) -> f64 {
        *state ^= *state << 13;
        *state ^= *state >> 7;
        *state ^= *state << 17;
        (*state >> 11) as f64 / (1u64 << 53) as f64
    }

    /// The group-level count equals brute-force symbolic elimination of the unknowns (boolean
    /// fill, groups consecutive in the order, dense diagonal and coupling blocks).
    #[test]
    fn grouped_elimination_flops_match_brute_force_elimination() {
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        for case in 0..40 {
            let groups = 2 + case % 13;
            let size: Vec<usize> = (0..groups)
                .map(|_| 1 + (xorshift(&mut state) * 3.0) as usize)
                .collect();
            let density = [0.1, 0.25, 0.5][case % 3];
            let mut edges = Vec::new();
            for a in 0..groups {
                for b in 0..a {
                    if xorshift(&mut state) < density {
                        edges.push([a, b]);
                    }
                }
            }
            let quotient = crate::ordering::AgentGraph::from_edges(groups, &edges);
            let mut order: Vec<usize> = (0..groups).collect();
            for i in (1..groups).rev() {
                order.swap(
                    i,
                    (xorshift(&mut state) * (i + 1) as f64) as usize % (i + 1),
                );
            }
            // Unknowns in elimination order: group order[k]'s unknowns consecutive.
            let mut group_of_unknown = Vec::new();
            for &g in &order {
                group_of_unknown.extend(std::iter::repeat_n(g, size[g]));
            }
            let n = group_of_unknown.len();
            let adjacent = |a: usize, b: usize| {
                a == b
                    || edges
                        .iter()
                        .any(|&[x, y]| (x, y) == (a, b) || (x, y) == (b, a))
            };
            let mut nz: Vec<Vec<bool>> = (0..n)
                .map(|r| {
                    (0..n)
                        .map(|c| adjacent(group_of_unknown[r], group_of_unknown[c]))
                        .collect()
                })
                .collect();
            let mut expected = 0.0;
            for k in 0..n {
                let rows: Vec<usize> = (k + 1..n).filter(|&r| nz[r][k]).collect();
                let e = rows.len() as f64;
                expected += e * (e + 1.0) / 2.0;
                for &r in &rows {
                    for &c in &rows {
                        nz[r][c] = true;
                    }
                }
            }
            assert_eq!(
                grouped_elimination_flops(&quotient, &order, &size),
                expected,
                "case {case}"
            );
        }
    }

    /// A random symmetric matrix with a full diagonal and off-diagonal entries of this density.
    fn random_symmetric(n: usize, density: f64, state: &mut u64) -> Mat<f64> {
        let mut a = Mat::<f64>::zeros(n, n);
        for c in 0..n {
            for r in c..n {
                if r == c || xorshift(state) < density {
                    let v = xorshift(state) * 2.0 - 1.0;
                    a[(r, c)] = v;
                    a[(c, r)] = v;
                }
            }
        }
        a
    }

    fn from_dense(a: &Mat<f64>) -> SymmetricLower {
        let n = a.nrows();
        let mut e = Vec::new();
        for c in 0..n {
            for r in c..n {
                if a[(r, c)] != 0.0 {
                    e.push((r, c, a[(r, c)]));
                }
            }
        }
        SymmetricLower::from_lower_entries(n, e).unwrap()
    }

    /// A random symmetric matrix whose lower triangle has all its off-diagonal entries in the
    /// first half of the columns (the shape of a Jordan-Wielandt matrix), as dense and sparse.
    fn jordan_wielandt_shaped(n: usize, seed: u64) -> (Mat<f64>, SymmetricLower) {
        let mut state = seed;
        let mut a = Mat::<f64>::zeros(2 * n, 2 * n);
        for i in 0..n {
            for j in 0..n {
                if xorshift(&mut state) < 0.3 {
                    let v = xorshift(&mut state) - 0.5;
                    a[(n + i, j)] = v;
                    a[(j, n + i)] = v;
                }
            }
        }
        a[(0, 0)] = 2.0;
        a[(2 * n - 1, 2 * n - 1)] = -1.0;
        let lower = from_dense(&a);
        (a, lower)
    }

    #[test]
    fn matvecs_match_the_dense_product_in_any_labelling() {
        for (n, seed) in [(1usize, 3u64), (9, 5), (40, 11)] {
            let (a, lower) = jordan_wielandt_shaped(n, seed);
            let dim = 2 * n;
            let mut state = seed ^ 0xABCD;
            let x: Vec<f64> = (0..dim).map(|_| xorshift(&mut state) - 0.5).collect();
            let exact: Vec<f64> = (0..dim)
                .map(|r| (0..dim).map(|c| a[(r, c)] * x[c]).sum())
                .collect();
            let close = |y: &[f64], z: &[f64]| y.iter().zip(z).all(|(u, v)| (u - v).abs() <= 1e-12);
            // The column ranges of the scatter (all the work in the first half), on any number of
            // threads: the same bits.
            let on = |threads: usize| {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                pool.install(|| lower.matvec(&x))
            };
            let first = on(1);
            assert!(close(&first, &exact));
            for threads in [2usize, 3, 5] {
                assert_eq!(on(threads), first, "{threads} threads");
            }
            // Relabelled by groups (unknown u and u + n of agent u / 1 together), in a
            // scrambled order of the groups: y is x's product in the new labels.
            let group_of: Vec<usize> = (0..dim).map(|u| u % n).collect();
            let order: Vec<usize> = (0..n).map(|k| (k * 7 + 3) % n).collect();
            let mut seen = vec![false; n];
            order.iter().for_each(|&g| seen[g] = true);
            if seen.iter().any(|s| !s) {
                continue; // 7 k + 3 is a permutation only when gcd(7, n) = 1
            }
            let position = group_positions(&group_of, n, &order);
            let mut taken = vec![false; dim];
            position.iter().for_each(|&p| taken[p] = true);
            assert!(taken.iter().all(|&t| t), "positions are a permutation");
            for u in 0..dim {
                // A group's unknowns are adjacent, in index order.
                let g = group_of[u];
                let first = order.iter().position(|&h| h == g).unwrap() * 2;
                assert_eq!(position[u], first + usize::from(u >= n));
            }
            let relabelled = RelabelledSymmetric::new(&lower, &position).unwrap();
            let mut x_new = vec![0.0; dim];
            for u in 0..dim {
                x_new[position[u]] = x[u];
            }
            let y_new = relabelled.matvec(&x_new);
            let y: Vec<f64> = (0..dim).map(|u| y_new[position[u]]).collect();
            assert!(close(&y, &exact));
            assert!(RelabelledSymmetric::new(&lower, &position[1..]).is_err());
        }
    }

    #[test]
    fn diagonal_zero_and_scalar_matrices_are_counted() {
        // A diagonal pattern (faer's symbolic analysis would be simplicial without the padding).
        let diag = |vals: &[f64]| {
            let e = vals.iter().enumerate().map(|(i, &v)| (i, i, v)).collect();
            InertiaCounter::new(SymmetricLower::from_lower_entries(vals.len(), e).unwrap()).unwrap()
        };
        assert_eq!(diag(&[1.0, 2.0, 3.0]).count_below(2.5).unwrap().below(), 2);
        assert_eq!(diag(&[0.0; 4]).count_below(0.5).unwrap().below(), 4);
        assert_eq!(diag(&[0.0; 4]).count_below(-0.5).unwrap().below(), 0);
        assert_eq!(diag(&[3.0]).count_below(4.0).unwrap().below(), 1);
        assert_eq!(diag(&[3.0]).count_below(2.0).unwrap().below(), 0);
        assert!(diag(&[3.0]).count_below(3.0).is_err());
        // Duplicates summing to a diagonal: 1 + 1 at (0, 0), 2 at (1, 1).
        let dup =
            SymmetricLower::from_lower_entries(2, vec![(0, 0, 1.0), (0, 0, 1.0), (1, 1, 2.5)])
                .unwrap();
        let c = InertiaCounter::new(dup).unwrap().count_below(2.2).unwrap();
        assert_eq!((c.below(), c.inertia.positive), (1, 1));
        // Grouped counters of a diagonal matrix with singleton groups.
        let m = SymmetricLower::from_lower_entries(3, vec![(0, 0, 1.0), (1, 1, 2.0), (2, 2, 3.0)])
            .unwrap();
        let g = InertiaCounter::new_grouped(m, &[0, 1, 2], 3).unwrap();
        assert_eq!(g.count_below(1.5).unwrap().below(), 1);
    }

    #[test]
    fn factor_size_is_known_before_the_numeric_factorization() {
        // A dense k x k block (all entries stored): L is dense, k (k + 1) / 2 entries at least
        // (a supernodal layout may store the full supernode, at most k^2).
        let k = 40;
        let mut e = vec![];
        for i in 0..k {
            for j in 0..=i {
                e.push((i, j, if i == j { k as f64 } else { 1.0 }));
            }
        }
        let counter =
            InertiaCounter::new(SymmetricLower::from_lower_entries(k, e).unwrap()).unwrap();
        let entries = counter.factor_entries();
        assert!((k * (k + 1) / 2..=k * k).contains(&entries), "{entries}");
        let bytes = factor_bytes(entries, k, k * (k + 1) / 2, 4096);
        let per_index = std::mem::size_of::<usize>() as f64;
        let expected = 8.0 * entries as f64
            + (8.0 + 2.0 * per_index) * k as f64
            + 8.0 * (k * (k + 1) / 2) as f64
            + 4096.0;
        assert_eq!(bytes, expected);
        // The check against a budget smaller than that refuses with the size; the count itself
        // still works under the real budget.
        let e =
            crate::generic::check_working_memory_against("LBL^T", bytes, Some(1000)).unwrap_err();
        assert!(matches!(e, BearingError::TooLarge(_)));
        assert_eq!(counter.count_below(0.0).unwrap().below(), 0);
    }

    #[test]
    fn path_laplacian_counts_match_closed_form() {
        // tridiag(-1, 2, -1) of size n: eigenvalues 2 - 2 cos(k pi / (n + 1)), k = 1..n.
        let n = 500;
        let mut e = Vec::new();
        for i in 0..n {
            e.push((i, i, 2.0));
            if i + 1 < n {
                e.push((i + 1, i, -1.0));
            }
        }
        let counter =
            InertiaCounter::new(SymmetricLower::from_lower_entries(n, e).unwrap()).unwrap();
        let eig: Vec<f64> = (1..=n)
            .map(|k| 2.0 - 2.0 * (k as f64 * std::f64::consts::PI / (n as f64 + 1.0)).cos())
            .collect();
        // 1.0 is an eigenvalue (k = 167) and the second leading minor of A - I is 0: a zero
        // pivot, reported as an error rather than a count.
        assert!(counter.count_below(1.0).is_err());
        for shift in [1e-6, 1e-3, 0.5, 1.01, 2.0 + 1e-9, 3.3, 3.99999] {
            let c = counter.count_below(shift).unwrap();
            let expected = eig.iter().filter(|&&l| l < shift).count();
            assert_eq!(c.below(), expected, "shift {shift}");
            assert_eq!(c.inertia.negative + c.inertia.positive, n);
            assert!(c.backward_error < 1e-12, "{}", c.backward_error);
        }
    }

    #[test]
    fn jordan_wielandt_counts_singular_values() {
        // [[0, B], [B^T, 0]] with B a scrambled diagonal of known singular values, several of them
        // zero: eigenvalues are +-sigma_i, so #eig in (-c, c) = 2 #(sigma_i < c).
        let k = 60;
        let mut state = 7u64;
        let sigma: Vec<f64> = (0..k)
            .map(|i| {
                if i % 7 == 0 {
                    0.0
                } else {
                    10f64.powf(-12.0 * xorshift(&mut state))
                }
            })
            .collect();
        let mut perm: Vec<usize> = (0..k).collect();
        for i in (1..k).rev() {
            perm.swap(
                i,
                (xorshift(&mut state) * (i + 1) as f64) as usize % (i + 1),
            );
        }
        // B[i, perm[i]] = sigma_i; the augmented unknowns are (x (k), y (k)).
        let e: Vec<(usize, usize, f64)> = (0..k)
            .filter(|&i| sigma[i] != 0.0)
            .map(|i| (k + perm[i], i, sigma[i]))
            .collect();
        let counter =
            InertiaCounter::new(SymmetricLower::from_lower_entries(2 * k, e).unwrap()).unwrap();
        for c in [1e-13, 3e-9, 1e-4, 0.5] {
            let hi = counter.count_below(c).unwrap();
            let lo = counter.count_below(-c).unwrap();
            assert!(hi.backward_error < 1e-15 && lo.backward_error < 1e-15);
            let below = sigma.iter().filter(|&&s| s < c).count();
            assert_eq!(hi.below() - lo.below(), 2 * below, "cut {c}");
        }
    }

    #[test]
    fn dense_group_blocks_add_exactly_the_missing_group_pairs() {
        let mut state = 7u64;
        for trial in 0..30 {
            let n = 3 + trial;
            let a = random_symmetric(n, 0.25, &mut state);
            let sparse = from_dense(&a);
            let groups = 1 + n / 3;
            let group_of: Vec<usize> = (0..n)
                .map(|_| (xorshift(&mut state) * groups as f64) as usize % groups)
                .collect();
            let padded =
                InertiaCounter::with_dense_group_blocks(&sparse, &group_of, groups).unwrap();
            // Reference: the entries plus a zero for every pair inside a group, sorted and summed.
            let mut entries = Vec::new();
            for c in 0..n {
                for t in sparse.col_ptr[c]..sparse.col_ptr[c + 1] {
                    entries.push((sparse.row_idx[t], c, sparse.vals[t]));
                }
            }
            for (i, &gi) in group_of.iter().enumerate() {
                for (j, &gj) in group_of.iter().enumerate().take(i) {
                    if gi == gj {
                        entries.push((i, j, 0.0));
                    }
                }
            }
            let reference = SymmetricLower::from_lower_entries(n, entries).unwrap();
            assert_eq!(padded.col_ptr, reference.col_ptr, "trial {trial}");
            assert_eq!(padded.row_idx, reference.row_idx, "trial {trial}");
            assert_eq!(padded.vals, reference.vals, "trial {trial}");
        }
    }

    #[test]
    fn lower_csc_arrays_are_checked() {
        let ok =
            SymmetricLower::from_lower_csc(2, vec![0, 2, 3], vec![0, 1, 1], vec![1.0, 2.0, 3.0]);
        assert!(ok.is_ok());
        for (ptr, rows, vals) in [
            (vec![0, 2, 3], vec![1, 0, 1], vec![1.0, 2.0, 3.0]), // diagonal not first
            (vec![0, 2, 3], vec![0, 0, 1], vec![1.0, 2.0, 3.0]), // repeated row
            (vec![0, 2, 3], vec![0, 2, 1], vec![1.0, 2.0, 3.0]), // row out of range
            (vec![0, 3, 2], vec![0, 1, 1], vec![1.0, 2.0, 3.0]), // pointers decrease
            (vec![0, 2, 3], vec![0, 1, 1], vec![1.0, f64::NAN, 3.0]),
        ] {
            assert!(SymmetricLower::from_lower_csc(2, ptr, rows, vals).is_err());
        }
    }

    #[test]
    fn random_symmetric_counts_match_dense_eigenvalues() {
        let mut state = 99u64;
        for trial in 0..20 {
            let n = 5 + trial * 3;
            let a = random_symmetric(n, 0.2, &mut state);
            let eig = a.self_adjoint_eigenvalues(Side::Lower).unwrap();
            let counter = InertiaCounter::new(from_dense(&a)).unwrap();
            for shift in [-0.7, -0.1, 0.0, 0.05, 0.3, 1.1] {
                if eig.iter().any(|&l| (l - shift).abs() < 1e-8) {
                    continue;
                }
                let c = counter.count_below(shift).unwrap();
                assert!(c.backward_error < 1e-10 * (1.0 + c.max_l), "{c:?}");
                assert_eq!(
                    c.below(),
                    eig.iter().filter(|&&l| l < shift).count(),
                    "trial {trial} shift {shift}"
                );
            }
        }
    }

    #[test]
    fn reused_factor_buffers_give_the_counts_of_fresh_ones() {
        // The counter keeps a finished factorization's buffers for its next count: stale values
        // (L, the 2 x 2 pivots, the permutations, the shifted matrix, faer's workspace) must not
        // leak into it. Each count must equal, bit for bit, the count of a fresh counter.
        let mut state = 7u64;
        for trial in 0..6 {
            let a = random_symmetric(40 + 25 * trial, 0.1, &mut state);
            let reused = InertiaCounter::new(from_dense(&a)).unwrap();
            for shift in [0.9, -0.4, 0.05, 0.9, 0.3] {
                let fresh = InertiaCounter::new(from_dense(&a)).unwrap();
                let (r, f) = (reused.count_below(shift), fresh.count_below(shift));
                match (r, f) {
                    (Ok(r), Ok(f)) => assert_eq!(r, f, "trial {trial} shift {shift}"),
                    (r, f) => assert_eq!(r.is_ok(), f.is_ok(), "trial {trial} shift {shift}"),
                }
                let (r, f) = (reused.factor(shift).unwrap(), fresh.factor(shift).unwrap());
                assert_eq!(r.bufs.l_values, f.bufs.l_values);
                assert_eq!(r.bufs.subdiag, f.bufs.subdiag);
                assert_eq!((&r.bufs.fwd, &r.bufs.inv), (&f.bufs.fwd, &f.bufs.inv));
            }
            // Two factorizations alive at once take two buffer sets; both go back to the pool.
            let (x, y) = (reused.factor(0.2).unwrap(), reused.factor(0.7).unwrap());
            assert_ne!(x.bufs.l_values, y.bufs.l_values);
            drop((x, y));
            assert_eq!(reused.spare.lock().unwrap().len(), 2);
        }
    }

    /// faer's own numeric LBL^T of A - shift I (it permutes A itself): L, subdiag, fwd, inv.
    fn faer_factor(c: &InertiaCounter, shift: f64) -> (Vec<f64>, Vec<f64>, Vec<usize>, Vec<usize>) {
        let a = &c.matrix;
        let n = a.dim;
        let mut shifted = a.vals.clone();
        for col in 0..n {
            shifted[a.col_ptr[col]] -= shift;
        }
        let (mut l, mut sub) = (vec![0.0; c.symbolic.len_val()], vec![0.0; n]);
        let (mut fwd, mut inv) = (vec![0usize; n], vec![0usize; n]);
        let par = c.parallelism();
        let mut mem = MemBuffer::new(
            c.symbolic
                .factorize_numeric_intranode_lblt_scratch::<f64>(par, lblt_params()),
        );
        let _ = c.symbolic.factorize_numeric_intranode_lblt(
            &mut l,
            &mut sub,
            &mut fwd,
            &mut inv,
            SparseColMatRef::new(a.symbolic(), &shifted),
            Side::Lower,
            par,
            MemStack::new(&mut mem),
            lblt_params(),
        );
        (l, sub, fwd, inv)
    }

    #[test]
    fn factoring_the_once_permuted_matrix_equals_faers_own_numeric_factorization() {
        // `factor` permutes A once per counter and calls the supernodal numeric factorization
        // itself; the factor must be bit for bit the one faer's full numeric path computes.
        let mut state = 5u64;
        for trial in 0..6 {
            let (_, lower) = jordan_wielandt_shaped(30 + 10 * trial, 40 + trial as u64);
            let n = lower.dim;
            let groups = n.div_ceil(2);
            let group_of: Vec<usize> = (0..n).map(|i| i / 2).collect();
            let amd = InertiaCounter::new(lower.clone()).unwrap();
            let grouped = InertiaCounter::new_grouped(lower, &group_of, groups).unwrap();
            for counter in [&amd, &grouped] {
                for _ in 0..3 {
                    let shift = 0.3 * xorshift(&mut state) - 0.1;
                    let ours = counter.factor(shift).unwrap();
                    let (l, sub, fwd, inv) = faer_factor(counter, shift);
                    assert_eq!(ours.bufs.l_values, l, "trial {trial}");
                    assert_eq!(ours.bufs.subdiag, sub);
                    assert_eq!((&ours.bufs.fwd, &ours.bufs.inv), (&fwd, &inv));
                }
            }
        }
    }

    #[test]
    fn matvec_into_clears_its_reused_accumulators() {
        let mut state = 11u64;
        let a = random_symmetric(300, 0.05, &mut state);
        let lower = from_dense(&a);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        pool.install(|| {
            let (mut partials, mut y) = (Vec::new(), vec![7.0; 300]);
            for _ in 0..3 {
                let x: Vec<f64> = (0..300).map(|_| xorshift(&mut state) - 0.5).collect();
                lower.matvec_into(&x, &mut y, &mut partials);
                assert_eq!(y, lower.matvec(&x));
                let exact: Vec<f64> = (0..300)
                    .map(|i| (0..300).map(|j| a[(i, j)] * x[j]).sum::<f64>())
                    .collect();
                assert!(y.iter().zip(&exact).all(|(u, v)| (u - v).abs() < 1e-12));
            }
        });
    }

    /// The fused product Q L B L^T Q^T v of the backward-error estimate on factors with wide
    /// supernodes (the four-column sums and their remainders) and 2 x 2 pivots: against the
    /// factored matrix E is rounding; against A - (s + 1e-6) I it is 1e-6 I.
    #[test]
    fn backward_error_of_wide_supernodes_and_two_by_two_pivots_is_rounding() {
        let (mut state, mut remainder_seen) = (5u64, false);
        for (n, density) in [(150, 0.5), (203, 0.3), (97, 0.9)] {
            let a = random_symmetric(n, density, &mut state);
            let counter = InertiaCounter::new(from_dense(&a)).unwrap();
            let SymbolicCholeskyRaw::Supernodal(sym) = counter.symbolic.raw() else {
                panic!("supernodal expected");
            };
            let widths: Vec<usize> = (0..sym.n_supernodes())
                .map(|s| sym.supernode_end()[s] - sym.supernode_begin()[s])
                .collect();
            assert!(widths.iter().any(|&w| w >= 9), "n {n}: widths {widths:?}");
            remainder_seen |= widths.iter().any(|&w| w > 4 && w % 4 != 0);
            let norm = a.norm_l2();
            let c = counter.count_below(0.01).unwrap();
            assert!(c.two_by_two_pivots > 0, "n {n}: {c:?}");
            assert!(c.backward_error < 1e-13 * norm, "n {n}: {c:?}");
            let off = counter
                .count_checked_against(0.01, 0.01 + 1e-6)
                .unwrap()
                .backward_error;
            assert!((off - 1e-6).abs() < 1e-9, "n {n}: {off}");
        }
        assert!(
            remainder_seen,
            "no wide supernode with a partial group of columns"
        );
    }

    #[test]
    fn backward_error_estimate_sees_a_wrong_factor() {
        // Factor A - 0.5 I but compare with A - (0.5 + 1e-6) I: E = 1e-6 I + (rounding), so the
        // power iteration must report 1e-6; against the right matrix it reports rounding only.
        let n = 40;
        let mut e = Vec::new();
        for i in 0..n {
            e.push((i, i, 3.0 + i as f64 / n as f64));
            if i + 2 < n {
                e.push((i + 2, i, 1.0));
            }
        }
        let counter =
            InertiaCounter::new(SymmetricLower::from_lower_entries(n, e).unwrap()).unwrap();
        assert!(counter.count_below(0.5).unwrap().backward_error < 1e-13);
        let off = counter
            .count_checked_against(0.5, 0.5 + 1e-6)
            .unwrap()
            .backward_error;
        assert!((off - 1e-6).abs() < 1e-9, "{off}");
    }

    /// A count's evidence (inertia, backward error) is the same bits on any number of threads:
    /// the scatter passes have a fixed number of parts, the norms fixed chunks.
    #[test]
    fn count_evidence_is_the_same_on_any_number_of_threads() {
        // More than two chunks of the chunked norms (2^14 entries each), and a narrow band, so
        // that the debug build of the test factors quickly.
        let mut state = 29u64;
        let n = 40_000;
        let mut e = Vec::new();
        for i in 0..n {
            e.push((i, i, 2.0 + xorshift(&mut state)));
            for gap in [1usize, 7, 23] {
                if i + gap < n {
                    e.push((i + gap, i, xorshift(&mut state) - 0.5));
                }
            }
        }
        let counter =
            InertiaCounter::new(SymmetricLower::from_lower_entries(n, e).unwrap()).unwrap();
        let on = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let c = counter.count_below(1.7).unwrap();
                (c.inertia.negative, c.backward_error.to_bits())
            })
        };
        let first = on(1);
        assert!(f64::from_bits(first.1) > 0.0 && first.0 > 0 && first.0 < n);
        for threads in [2usize, 3, 4, 2] {
            assert_eq!(on(threads), first, "{threads} threads");
        }
    }

    #[test]
    fn backward_error_in_the_fill_order_sees_the_same_wrong_factor() {
        // The estimate large counts make in the fill-reducing order (`Coordinates::FactorOrder`)
        // must see the same E = 1e-6 I as the one in A's own unknowns: a mismatch between the
        // permuted matrix and the factor's pivoting would show as an O(1) error instead.
        let mut state = 3u64;
        for trial in 0..8 {
            let a = random_symmetric(30 + 20 * trial, 0.15, &mut state);
            let counter = InertiaCounter::new(from_dense(&a)).unwrap();
            let factor = counter.factor(0.05).unwrap();
            let view = factor.view().unwrap();
            let permuted = counter.permuted.get().expect("made by factor");
            for coordinates in [
                Coordinates::Original(&counter.matrix),
                Coordinates::FactorOrder(permuted),
            ] {
                let growth = 1.0 + view.inertia().2;
                let right = view.backward_error(coordinates, 0.05);
                let off = view.backward_error(coordinates, 0.05 + 1e-6);
                assert!(right < 1e-12 * growth, "trial {trial}: {right}");
                assert!((off - 1e-6).abs() < 1e-8 * growth, "trial {trial}: {off}");
            }
        }
    }

    #[test]
    fn rejects_bad_entries() {
        assert!(SymmetricLower::from_lower_entries(3, vec![(0, 1, 1.0)]).is_err());
        assert!(SymmetricLower::from_lower_entries(3, vec![(3, 1, 1.0)]).is_err());
        assert!(SymmetricLower::from_lower_entries(3, vec![(1, 1, f64::NAN)]).is_err());
    }
}
