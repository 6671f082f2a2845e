//! Sparse assembly of the paper's matrices straight into CSR (no COO, no sort), in parallel:
//! - the incidence matrix H (m x n), row k = edge (i, j): -1 at i, +1 at j, so e = H̄ p;
//! - the bearing rigidity matrix R_B = diag(P_{g_k} / |e_k|) H̄ (dm x dn, Lemma 1(a));
//! - the bearing Laplacian L_B (dn x dn, eq. (4)): [L_B]_ii = sum_{j in N_i} P_{g_ij},
//!   [L_B]_ij = -P_{g_ij} for (i, j) in E.
//!
//! Every row's column indices are sorted ascending; structural zeros of P are kept so the
//! pattern depends only on the graph.

use crate::error::{BearingError, Result};
use crate::formation::{edge_vector_into, large_vec, Formation, PARALLEL_CHUNK};
use crate::kernels::{projection_into, projection_rows};
use rayon::prelude::*;

/// Integer type of a CSR matrix's `indptr` and `indices` (usize for Rust users; i32 or i64 to
/// hand the arrays to numpy/scipy without a conversion pass).
pub trait CsrIndex: Copy + Send + Sync + PartialOrd + std::fmt::Debug + 'static {
    /// Largest value representable (as usize).
    const MAX: usize;
    fn from_usize(v: usize) -> Self;
    fn to_usize(self) -> usize;
}

macro_rules! csr_index {
    ($($t:ty),*) => {$(
        impl CsrIndex for $t {
            const MAX: usize = if (<$t>::MAX as u128) < (usize::MAX as u128) { <$t>::MAX as usize } else { usize::MAX };
            #[inline(always)]
            fn from_usize(v: usize) -> Self {
                v as $t
            }
            #[inline(always)]
            fn to_usize(self) -> usize {
                self as usize
            }
        }
    )*};
}
csr_index!(usize, u32, i32, i64);

/// Compressed sparse row matrix with sorted column indices per row.
#[derive(Debug, Clone, PartialEq)]
pub struct Csr<I: CsrIndex = usize> {
    pub nrows: usize,
    pub ncols: usize,
    pub indptr: Vec<I>,
    pub indices: Vec<I>,
    pub data: Vec<f64>,
}

impl<I: CsrIndex> Csr<I> {
    /// The dense copy (duplicates summed): the one sparse-to-dense conversion of the crate
    /// (`analysis::csr_to_dense` adds the dense path's size limit).
    pub fn to_mat(&self) -> faer::Mat<f64> {
        let mut m = faer::Mat::<f64>::zeros(self.nrows, self.ncols);
        for r in 0..self.nrows {
            for k in self.indptr[r].to_usize()..self.indptr[r + 1].to_usize() {
                m[(r, self.indices[k].to_usize())] += self.data[k];
            }
        }
        m
    }

    /// Row-major entries of [`Csr::to_mat`] (for small matrices and tests).
    pub fn to_dense(&self) -> Vec<f64> {
        let m = self.to_mat();
        (0..self.nrows)
            .flat_map(|r| (0..self.ncols).map(move |c| (r, c)))
            .map(|(r, c)| m[(r, c)])
            .collect()
    }

    /// y = A x.
    pub fn matvec(&self, x: &[f64]) -> Vec<f64> {
        (0..self.nrows)
            .into_par_iter()
            .with_min_len(PARALLEL_CHUNK)
            .map(|r| {
                (self.indptr[r].to_usize()..self.indptr[r + 1].to_usize())
                    .map(|k| self.data[k] * x[self.indices[k].to_usize()])
                    .sum()
            })
            .collect()
    }
}

/// A square CSR matrix stored with its unknowns relabelled (unknown u at `position_of[u]`), for
/// products whose gathers hit the caches: with a spatially local order of the agents the entries
/// of a row point to nearby unknowns. `matvec` takes and returns vectors in the original labels
/// (one gather each way), so it is a drop-in for [`Csr::matvec`]. Measured on L_ff of 10^6
/// kNN agents in R^2: a product in the input (random) order is a cache miss per block.
pub struct RelabelledCsr {
    position_of: Vec<usize>,
    unknown_at: Vec<usize>,
    /// u32 indices: a quarter fewer bytes streamed per product than usize ones.
    local: Csr<u32>,
}

impl RelabelledCsr {
    /// P A P^T for the permutation u -> `position_of[u]` of A's rows and columns.
    pub fn new(a: &Csr, position_of: Vec<usize>) -> Result<Self> {
        let dim = a.nrows;
        if a.ncols != dim || position_of.len() != dim {
            return Err(BearingError::invalid(format!(
                "a relabelling needs a square matrix and one position per unknown: {} x {} and {} positions",
                a.nrows,
                a.ncols,
                position_of.len()
            )));
        }
        if !index_fits::<u32>(dim, a.indptr[dim]) {
            return Err(BearingError::too_large(format!(
                "a relabelled copy with 32-bit indices of a {dim} x {dim} matrix with {} entries",
                a.indptr[dim]
            )));
        }
        let mut unknown_at = crate::error::try_vec(usize::MAX, dim, "relabelled matrix")?;
        for (u, &i) in position_of.iter().enumerate() {
            if i >= dim || unknown_at[i] != usize::MAX {
                return Err(BearingError::invalid(
                    "the relabelling is not a permutation of the unknowns",
                ));
            }
            unknown_at[i] = u;
        }
        let mut indptr = crate::error::try_vec(0u32, dim + 1, "relabelled matrix")?;
        for (i, &u) in unknown_at.iter().enumerate() {
            indptr[i + 1] = indptr[i] + (a.indptr[u + 1] - a.indptr[u]) as u32;
        }
        let nnz = indptr[dim] as usize;
        let mut indices = crate::error::try_vec(0u32, nnz, "relabelled matrix")?;
        let mut data = crate::error::try_vec(0.0f64, nnz, "relabelled matrix")?;
        // Rows in chunks filled in parallel; each row's columns sorted again.
        let chunks: Vec<_> = row_chunks_mut(&mut indices, &indptr)
            .into_iter()
            .zip(row_chunks_mut(&mut data, &indptr))
            .map(|((rows, ci), (_, cd))| (rows, ci, cd))
            .collect();
        chunks.into_par_iter().for_each(|(rows, ci, cd)| {
            let mut at = 0;
            let mut row: Vec<(u32, f64)> = Vec::new();
            for i in rows {
                let u = unknown_at[i];
                row.clear();
                row.extend(
                    (a.indptr[u]..a.indptr[u + 1])
                        .map(|k| (position_of[a.indices[k]] as u32, a.data[k])),
                );
                row.sort_unstable_by_key(|e| e.0);
                for (k, &(c, v)) in row.iter().enumerate() {
                    ci[at + k] = c;
                    cd[at + k] = v;
                }
                at += row.len();
            }
        });
        Ok(RelabelledCsr {
            position_of,
            unknown_at,
            local: Csr {
                nrows: dim,
                ncols: dim,
                indptr,
                indices,
                data,
            },
        })
    }

    /// y = P A P^T x: the product in the new labels (for label-independent computations such
    /// as eigenvalue estimates).
    pub fn local_matvec(&self, x: &[f64]) -> Vec<f64> {
        self.local.matvec(x)
    }

    /// y = A x, both in the original labels.
    pub fn matvec(&self, x: &[f64]) -> Vec<f64> {
        let local_x: Vec<f64> = self.unknown_at.par_iter().map(|&u| x[u]).collect();
        let local_y = self.local.matvec(&local_x);
        self.position_of.par_iter().map(|&i| local_y[i]).collect()
    }
}

/// `values` split at the row boundaries `ptr` (CSR or CSC pointers) into chunks of
/// `PARALLEL_CHUNK` rows, each with its row range: for filling the rows in parallel.
pub(crate) fn row_chunks_mut<'a, T, I: CsrIndex>(
    values: &'a mut [T],
    ptr: &[I],
) -> Vec<(std::ops::Range<usize>, &'a mut [T])> {
    let rows = ptr.len() - 1;
    let mut chunks = Vec::with_capacity(rows.div_ceil(PARALLEL_CHUNK));
    let mut rest = values;
    for start in (0..rows).step_by(PARALLEL_CHUNK) {
        let end = (start + PARALLEL_CHUNK).min(rows);
        let (chunk, tail) = rest.split_at_mut(ptr[end].to_usize() - ptr[start].to_usize());
        chunks.push((start..end, chunk));
        rest = tail;
    }
    chunks
}

/// Whether a nrows x ncols matrix with nnz entries can be indexed by I (what scipy checks
/// when it picks int32 over int64).
pub fn index_fits<I: CsrIndex>(ncols: usize, nnz: usize) -> bool {
    ncols <= I::MAX && nnz <= I::MAX
}

/// The incidence matrix H (m x n) with the paper's sign convention e_k = p_j - p_i.
pub fn incidence(f: &Formation) -> Csr {
    let m = f.m();
    let mut indices = Vec::with_capacity(2 * m);
    let mut data = Vec::with_capacity(2 * m);
    for &[i, j] in f.edges() {
        if i < j {
            indices.extend_from_slice(&[i, j]);
            data.extend_from_slice(&[-1.0, 1.0]);
        } else {
            indices.extend_from_slice(&[j, i]);
            data.extend_from_slice(&[1.0, -1.0]);
        }
    }
    Csr {
        nrows: m,
        ncols: f.n(),
        indptr: (0..=m).map(|k| 2 * k).collect(),
        indices,
        data,
    }
}

/// R_B = diag(P_{g_k} / |e_k|) H̄: each scalar row has 2d entries, d in the tail block
/// (-P/|e|) and d in the head block (+P/|e|).
pub fn rigidity_matrix(f: &Formation) -> Csr {
    rigidity_like(f, true).expect("usize indexes any matrix that fits in memory")
}

/// R_B with `I` indices, or None when its size does not fit in I (see `index_fits`).
pub fn rigidity_matrix_as<I: CsrIndex>(f: &Formation) -> Option<Csr<I>> {
    rigidity_like(f, true)
}

/// R~ = diag(P_{g_k}) H̄ = diag(|e_k|) R_B: same null space as R_B, scale-free entries.
pub fn unscaled_rigidity_matrix(f: &Formation) -> Csr {
    rigidity_like(f, false).expect("usize indexes any matrix that fits in memory")
}

/// Scratch for one d x d projection: on the stack for d <= 8.
struct Scratch {
    stack: [f64; 64 + 8],
    heap: Vec<f64>,
}

impl Scratch {
    fn new(d: usize) -> Self {
        let heap = if d <= 8 {
            Vec::new()
        } else {
            vec![0.0; d * d + d]
        };
        Scratch {
            stack: [0.0; 72],
            heap,
        }
    }
    /// (e, P) buffers of lengths d and d * d.
    #[inline(always)]
    fn split(&mut self, d: usize) -> (&mut [f64], &mut [f64]) {
        let buf: &mut [f64] = if d <= 8 {
            &mut self.stack[..d * d + d]
        } else {
            &mut self.heap
        };
        buf.split_at_mut(d)
    }
}

/// (rows, cols, nnz) of R_B (and R~): dm x dn with 2d entries per row.
pub fn rigidity_matrix_shape(f: &Formation) -> (usize, usize, usize) {
    let (m, n, d) = (f.m(), f.n(), f.d());
    (d * m, d * n, 2 * d * d * m)
}

/// (rows, cols, nnz) of L_B: dn x dn with d^2 (m + n) entries (every diagonal block is kept).
pub fn bearing_laplacian_shape(f: &Formation) -> (usize, usize, usize) {
    let (n, d, m) = (f.n(), f.d(), f.m());
    (d * n, d * n, d * d * (m + n))
}

fn allocate<I: CsrIndex>((rows, cols, nnz): (usize, usize, usize)) -> Option<Csr<I>> {
    index_fits::<I>(cols, nnz).then(|| Csr {
        nrows: rows,
        ncols: cols,
        indptr: large_vec(I::from_usize(0), rows + 1),
        indices: large_vec(I::from_usize(0), nnz),
        data: large_vec(0.0, nnz),
    })
}

fn check_buffers<I: CsrIndex>(
    what: &str,
    (rows, cols, nnz): (usize, usize, usize),
    indptr: &[I],
    indices: &[I],
    data: &[f64],
) -> Result<()> {
    if indptr.len() != rows + 1 || indices.len() != nnz || data.len() != nnz {
        return Err(BearingError::invalid(format!(
            "{what}: buffers must have lengths (indptr {}, indices {nnz}, data {nnz}); got ({}, {}, {})",
            rows + 1,
            indptr.len(),
            indices.len(),
            data.len()
        )));
    }
    if !index_fits::<I>(cols, nnz) {
        return Err(BearingError::invalid(format!(
            "{what}: {cols} columns and {nnz} entries do not fit the index type (max {})",
            I::MAX
        )));
    }
    Ok(())
}

/// Writes R_B (`divide_by_length`) or R~ into caller-provided CSR buffers of the lengths given
/// by `rigidity_matrix_shape` (e.g. arrays allocated by numpy, so that no copy follows).
pub fn rigidity_matrix_into<I: CsrIndex>(
    f: &Formation,
    divide_by_length: bool,
    indptr: &mut [I],
    indices: &mut [I],
    data: &mut [f64],
) -> Result<()> {
    check_buffers(
        "rigidity_matrix_into",
        rigidity_matrix_shape(f),
        indptr,
        indices,
        data,
    )?;
    fill_rigidity(f, divide_by_length, indptr, indices, data);
    Ok(())
}

fn rigidity_like<I: CsrIndex>(f: &Formation, divide_by_length: bool) -> Option<Csr<I>> {
    let mut a = allocate::<I>(rigidity_matrix_shape(f))?;
    fill_rigidity(
        f,
        divide_by_length,
        &mut a.indptr,
        &mut a.indices,
        &mut a.data,
    );
    Some(a)
}

fn fill_rigidity<I: CsrIndex>(
    f: &Formation,
    divide_by_length: bool,
    indptr: &mut [I],
    indices: &mut [I],
    data: &mut [f64],
) {
    let d = f.d();
    indptr
        .par_iter_mut()
        .with_min_len(4 * PARALLEL_CHUNK)
        .enumerate()
        .for_each(|(r, v)| *v = I::from_usize(r * 2 * d));
    match d {
        2 => fill_rigidity_fixed::<2, I>(f, divide_by_length, indices, data),
        3 => fill_rigidity_fixed::<3, I>(f, divide_by_length, indices, data),
        _ => fill_rigidity_dynamic(f, divide_by_length, indices, data),
    }
}

/// Column blocks in ascending order (the lower agent index first) and the sign of the first.
#[inline(always)]
fn ordered_blocks(i: usize, j: usize) -> (usize, usize, f64) {
    if i < j {
        (i, j, -1.0)
    } else {
        (j, i, 1.0)
    }
}

fn fill_rigidity_fixed<const D: usize, I: CsrIndex>(
    f: &Formation,
    divide_by_length: bool,
    indices: &mut [I],
    data: &mut [f64],
) {
    let (positions, edges, lengths) = (f.positions(), f.edges(), f.edge_lengths());
    let per_edge = 2 * D * D;
    let edges_per_task = PARALLEL_CHUNK / 4;
    indices
        .par_chunks_mut(per_edge * edges_per_task)
        .zip(data.par_chunks_mut(per_edge * edges_per_task))
        .enumerate()
        .for_each(|(c, (idx, val))| {
            let first_edge = c * edges_per_task;
            for (t, (idx, val)) in idx
                .chunks_exact_mut(per_edge)
                .zip(val.chunks_exact_mut(per_edge))
                .enumerate()
            {
                let k = first_edge + t;
                let [i, j] = edges[k];
                let e: [f64; D] =
                    std::array::from_fn(|a| positions[j * D + a] - positions[i * D + a]);
                let p = projection_rows::<D>(&e);
                let scale = if divide_by_length {
                    1.0 / lengths[k]
                } else {
                    1.0
                };
                let (first, second, first_sign) = ordered_blocks(i, j);
                for a in 0..D {
                    for b in 0..D {
                        idx[a * 2 * D + b] = I::from_usize(first * D + b);
                        idx[a * 2 * D + D + b] = I::from_usize(second * D + b);
                        val[a * 2 * D + b] = first_sign * scale * p[a][b];
                        val[a * 2 * D + D + b] = -first_sign * scale * p[a][b];
                    }
                }
            }
        });
}

fn fill_rigidity_dynamic<I: CsrIndex>(
    f: &Formation,
    divide_by_length: bool,
    indices: &mut [I],
    data: &mut [f64],
) {
    let d = f.d();
    let per_edge = 2 * d * d;
    let (positions, edges, lengths) = (f.positions(), f.edges(), f.edge_lengths());
    let edges_per_task = PARALLEL_CHUNK / 4;
    indices
        .par_chunks_mut(per_edge * edges_per_task)
        .zip(data.par_chunks_mut(per_edge * edges_per_task))
        .enumerate()
        .for_each(|(c, (idx, val))| {
            let mut scratch = Scratch::new(d);
            let (e, p) = scratch.split(d);
            for (t, (idx, val)) in idx
                .chunks_exact_mut(per_edge)
                .zip(val.chunks_exact_mut(per_edge))
                .enumerate()
            {
                let k = c * edges_per_task + t;
                let [i, j] = edges[k];
                edge_vector_into(positions, d, [i, j], e);
                projection_into(e, p);
                let scale = if divide_by_length {
                    1.0 / lengths[k]
                } else {
                    1.0
                };
                let (first, second, first_sign) = ordered_blocks(i, j);
                for a in 0..d {
                    let row = &mut idx[a * 2 * d..(a + 1) * 2 * d];
                    let vals = &mut val[a * 2 * d..(a + 1) * 2 * d];
                    for b in 0..d {
                        row[b] = I::from_usize(first * d + b);
                        row[d + b] = I::from_usize(second * d + b);
                        vals[b] = first_sign * scale * p[a * d + b];
                        vals[d + b] = -first_sign * scale * p[a * d + b];
                    }
                }
            }
        });
}

/// The directed bearing Laplacian L_B of eq. (4). Row block i holds the diagonal block and one
/// block per out-neighbour, merged in ascending column order; O(n + m) work, parallel over agents.
pub fn bearing_laplacian(f: &Formation) -> Csr {
    bearing_laplacian_as(f).expect("usize indexes any matrix that fits in memory")
}

/// L_B with `I` indices, or None when its size does not fit in I (see `index_fits`).
pub fn bearing_laplacian_as<I: CsrIndex>(f: &Formation) -> Option<Csr<I>> {
    let mut a = allocate::<I>(bearing_laplacian_shape(f))?;
    fill_laplacian(f, &mut a.indptr, &mut a.indices, &mut a.data);
    Some(a)
}

/// Writes L_B into caller-provided CSR buffers of the lengths given by `bearing_laplacian_shape`.
pub fn bearing_laplacian_into<I: CsrIndex>(
    f: &Formation,
    indptr: &mut [I],
    indices: &mut [I],
    data: &mut [f64],
) -> Result<()> {
    check_buffers(
        "bearing_laplacian_into",
        bearing_laplacian_shape(f),
        indptr,
        indices,
        data,
    )?;
    fill_laplacian(f, indptr, indices, data);
    Ok(())
}

fn fill_laplacian<I: CsrIndex>(
    f: &Formation,
    indptr: &mut [I],
    indices: &mut [I],
    data: &mut [f64],
) {
    let (n, d) = (f.n(), f.d());
    let nnz = indices.len();
    // Block row i has d rows of d * (out-degree + 1) entries, so it starts at d^2 (o_i + i) with
    // o_i = out_edge_offset(i) the number of edges leaving agents before i: no prefix sum needed.
    let block_start = |i: usize| d * d * (f.out_edge_offset(i) + i);
    indptr[d * n] = I::from_usize(nnz);
    indptr[..d * n]
        .par_chunks_mut(d)
        .with_min_len(PARALLEL_CHUNK)
        .enumerate()
        .for_each(|(i, rows)| {
            let row_len = d * (f.out_degree(i) + 1);
            for (a, r) in rows.iter_mut().enumerate() {
                *r = I::from_usize(block_start(i) + a * row_len);
            }
        });

    // Carve the output into one disjoint slice per chunk of agents, then fill them in parallel.
    let agents_per_task = PARALLEL_CHUNK / 4;
    let tasks = n.div_ceil(agents_per_task);
    let mut slices = Vec::with_capacity(tasks);
    let (mut rest_i, mut rest_v) = (indices, data);
    for c in 0..tasks {
        let (lo, hi) = (c * agents_per_task, ((c + 1) * agents_per_task).min(n));
        let len = block_start(hi) - block_start(lo);
        let (a, b) = std::mem::take(&mut rest_i).split_at_mut(len);
        let (v, w) = std::mem::take(&mut rest_v).split_at_mut(len);
        slices.push((lo..hi, a, v));
        rest_i = b;
        rest_v = w;
    }
    slices.into_par_iter().for_each(|(agents, idx, val)| {
        let offset = block_start(agents.start);
        match d {
            2 => fill_laplacian_rows_fixed::<2, I>(f, agents, offset, idx, val),
            3 => fill_laplacian_rows_fixed::<3, I>(f, agents, offset, idx, val),
            _ => {
                let (mut scratch, mut diag) = (Scratch::new(d), Scratch::new(d));
                for i in agents {
                    let (lo, hi) = (block_start(i) - offset, block_start(i + 1) - offset);
                    let (e, p) = scratch.split(d);
                    let (_, diag) = diag.split(d);
                    fill_laplacian_block_row(f, i, &mut idx[lo..hi], &mut val[lo..hi], e, p, diag);
                }
            }
        }
    });
}

/// Block rows of `agents` (whose output starts at entry `offset`) for a compile-time D.
fn fill_laplacian_rows_fixed<const D: usize, I: CsrIndex>(
    f: &Formation,
    agents: std::ops::Range<usize>,
    offset: usize,
    idx: &mut [I],
    val: &mut [f64],
) {
    let (positions, edges) = (f.positions(), f.edges());
    let mut at = 0;
    debug_assert_eq!(
        offset,
        D * D * (f.out_edge_offset(agents.start) + agents.start)
    );
    for i in agents {
        let out = f.out_edges(i);
        let row_len = D * (out.len() + 1);
        let len = D * row_len;
        let (idx, val) = (&mut idx[at..at + len], &mut val[at..at + len]);
        at += len;
        let pi: [f64; D] = std::array::from_fn(|a| positions[i * D + a]);
        let mut diag = [[0.0f64; D]; D];
        let diag_slot = out.iter().take_while(|&&k| edges[k][1] < i).count();
        for (t, &k) in out.iter().enumerate() {
            let j = edges[k][1];
            let slot = if t < diag_slot { t } else { t + 1 };
            let e: [f64; D] = std::array::from_fn(|a| positions[j * D + a] - pi[a]);
            let p = projection_rows::<D>(&e);
            for a in 0..D {
                let at = a * row_len + slot * D;
                for b in 0..D {
                    idx[at + b] = I::from_usize(j * D + b);
                    val[at + b] = -p[a][b];
                    diag[a][b] += p[a][b];
                }
            }
        }
        for (a, diag_row) in diag.iter().enumerate() {
            let at = a * row_len + diag_slot * D;
            for b in 0..D {
                idx[at + b] = I::from_usize(i * D + b);
                val[at + b] = diag_row[b];
            }
        }
    }
}

/// One block row for a run-time d (scratch buffers from the caller).
fn fill_laplacian_block_row<I: CsrIndex>(
    f: &Formation,
    i: usize,
    idx: &mut [I],
    val: &mut [f64],
    e: &mut [f64],
    p: &mut [f64],
    diag: &mut [f64],
) {
    let d = f.d();
    let out = f.out_edges(i);
    let row_len = d * (out.len() + 1);
    let (positions, edges) = (f.positions(), f.edges());
    diag.fill(0.0);
    // Position of the diagonal block among the sorted column blocks.
    let diag_slot = out.iter().take_while(|&&k| edges[k][1] < i).count();
    for (t, &k) in out.iter().enumerate() {
        let j = edges[k][1];
        let slot = if t < diag_slot { t } else { t + 1 };
        edge_vector_into(positions, d, [i, j], e);
        projection_into(e, p);
        for a in 0..d {
            let at = a * row_len + slot * d;
            for b in 0..d {
                idx[at + b] = I::from_usize(j * d + b);
                val[at + b] = -p[a * d + b];
                diag[a * d + b] += p[a * d + b];
            }
        }
    }
    for a in 0..d {
        let at = a * row_len + diag_slot * d;
        for b in 0..d {
            idx[at + b] = I::from_usize(i * d + b);
            val[at + b] = diag[a * d + b];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_relabelled_matrix_is_the_symmetric_permutation_and_multiplies_alike() {
        // L_B of Fig. 4(a) (8 x 8, unsymmetric) under a permutation spanning several chunks' worth
        // of rows would need a large matrix; the permutation logic is the same for any size.
        let f = fig4a();
        let a = bearing_laplacian(&f);
        let position_of = vec![5, 2, 7, 0, 3, 6, 1, 4];
        let r = RelabelledCsr::new(&a, position_of.clone()).unwrap();
        let dense = a.to_mat();
        let x: Vec<f64> = (0..8).map(|i| (i as f64 * 0.37).sin() + 0.1).collect();
        // In the original labels: A x.
        let y = r.matvec(&x);
        let expected = a.matvec(&x);
        assert!(y.iter().zip(&expected).all(|(u, v)| (u - v).abs() < 1e-15));
        // In its own labels: (P A P^T)[p(i), p(j)] = A[i, j], rows sorted.
        let local = r.local.to_mat();
        for i in 0..8 {
            for j in 0..8 {
                assert_eq!(local[(position_of[i], position_of[j])], dense[(i, j)]);
            }
        }
        for row in 0..8 {
            let cols =
                &r.local.indices[r.local.indptr[row] as usize..r.local.indptr[row + 1] as usize];
            assert!(cols.windows(2).all(|w| w[0] < w[1]), "{cols:?}");
        }
        let mut local_x = vec![0.0; 8];
        for (u, &i) in position_of.iter().enumerate() {
            local_x[i] = x[u];
        }
        let local_y = r.local_matvec(&local_x);
        for (u, &i) in position_of.iter().enumerate() {
            assert!((local_y[i] - expected[u]).abs() < 1e-15);
        }
        // Not a permutation, wrong length, not square: errors.
        assert!(RelabelledCsr::new(&a, vec![0, 0, 1, 2, 3, 4, 5, 6]).is_err());
        assert!(RelabelledCsr::new(&a, vec![0, 1, 2]).is_err());
        assert!(RelabelledCsr::new(&a, vec![0, 1, 2, 3, 4, 5, 6, 8]).is_err());
        assert!(RelabelledCsr::new(&rigidity_matrix(&f), (0..8).collect()).is_err());
    }

    #[test]
    fn row_chunks_cover_the_rows_in_order() {
        let rows = 3 * PARALLEL_CHUNK + 5;
        let ptr: Vec<usize> = (0..=rows).map(|r| r * 2).collect();
        let mut values: Vec<usize> = vec![0; 2 * rows];
        let chunks = row_chunks_mut(&mut values, &ptr);
        assert_eq!(chunks.len(), 4);
        let mut next = 0;
        for (range, chunk) in chunks {
            assert_eq!(range.start, next);
            assert_eq!(chunk.len(), 2 * range.len());
            for (k, v) in chunk.iter_mut().enumerate() {
                *v = 2 * range.start + k;
            }
            next = range.end;
        }
        assert_eq!(next, rows);
        assert!(values.iter().enumerate().all(|(k, &v)| k == v));
    }

    fn fig4a() -> Formation {
        // Paper Fig. 4(a), 0-based: 1->4, 1->2, 2->3, 3->4, 2->4.
        let p = vec![-1.0, 1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0];
        Formation::new(p, 2, &[0, 3, 0, 1, 1, 2, 2, 3, 1, 3]).unwrap()
    }

    fn dense_rigidity_by_definition(f: &Formation) -> Vec<f64> {
        // diag(P_k/|e_k|) (H ⊗ I_d), entry by entry.
        let (m, n, d) = (f.m(), f.n(), f.d());
        let mut out = vec![0.0; d * m * d * n];
        for (k, &[i, j]) in f.edges().iter().enumerate() {
            let mut p = vec![0.0; d * d];
            projection_into(&f.edge_vectors()[k * d..(k + 1) * d], &mut p);
            for a in 0..d {
                for b in 0..d {
                    let v = p[a * d + b] / f.edge_lengths()[k];
                    out[(k * d + a) * d * n + i * d + b] -= v;
                    out[(k * d + a) * d * n + j * d + b] += v;
                }
            }
        }
        out
    }

    /// A deterministic scattered formation in R^d: agent i sees i+1, i+3 and i+7 (mod n), and
    /// every fifth agent none (rows of zeros), listed in a scrambled order.
    fn scattered(n: usize, d: usize) -> Formation {
        let p: Vec<f64> = (0..n * d)
            .map(|k| ((k * 7919 % 1009) as f64) / 101.0 - 4.0 + (k % d) as f64 * 0.37)
            .collect();
        let mut e = Vec::new();
        for t in 0..n {
            let i = (t * 5 + 2) % n; // scrambled tails
            if i % 5 == 4 {
                continue;
            }
            for s in [7, 1, 3] {
                e.extend_from_slice(&[i as i64, ((i + s) % n) as i64]);
            }
        }
        Formation::new(p, d, &e).unwrap()
    }

    fn dense_laplacian_by_definition(f: &Formation) -> Vec<f64> {
        // [L_B]_ii = sum_j P_ij, [L_B]_ij = -P_ij, entry by entry from projection_into.
        let (n, d) = (f.n(), f.d());
        let mut out = vec![0.0; d * n * d * n];
        for (k, &[i, j]) in f.edges().iter().enumerate() {
            let mut p = vec![0.0; d * d];
            projection_into(&f.edge_vectors()[k * d..(k + 1) * d], &mut p);
            for a in 0..d {
                for b in 0..d {
                    out[(i * d + a) * d * n + i * d + b] += p[a * d + b];
                    out[(i * d + a) * d * n + j * d + b] -= p[a * d + b];
                }
            }
        }
        out
    }

    fn max_diff(a: &[f64], b: &[f64]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn fixed_and_generic_dimensions_match_the_definition() {
        // d = 2, 3 take the compile-time kernels, d = 4 the run-time one.
        for d in [2, 3, 4] {
            let f = scattered(23, d);
            let l = bearing_laplacian(&f);
            assert!(
                max_diff(&l.to_dense(), &dense_laplacian_by_definition(&f)) < 1e-14,
                "L_B, d = {d}"
            );
            let r = rigidity_matrix(&f);
            assert!(
                max_diff(&r.to_dense(), &dense_rigidity_by_definition(&f)) < 1e-14,
                "R_B, d = {d}"
            );
            for a in [&l, &r] {
                for row in 0..a.nrows {
                    let cols = &a.indices[a.indptr[row]..a.indptr[row + 1]];
                    assert!(
                        cols.windows(2).all(|w| w[0] < w[1]),
                        "d = {d}, row {row}: {cols:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn index_types_give_identical_matrices() {
        for d in [2, 3, 5] {
            let f = scattered(31, d);
            let (l, l32) = (
                bearing_laplacian(&f),
                bearing_laplacian_as::<i32>(&f).unwrap(),
            );
            assert_eq!(
                l.indices,
                l32.indices.iter().map(|&v| v as usize).collect::<Vec<_>>()
            );
            assert_eq!(
                l.indptr,
                l32.indptr.iter().map(|&v| v as usize).collect::<Vec<_>>()
            );
            assert_eq!(l.data, l32.data);
            let (r, r64) = (rigidity_matrix(&f), rigidity_matrix_as::<i64>(&f).unwrap());
            assert_eq!(
                r.indices,
                r64.indices.iter().map(|&v| v as usize).collect::<Vec<_>>()
            );
            assert_eq!(r.data, r64.data);
            // The _into variants fill caller buffers with the same bits.
            let (rows, _, nnz) = bearing_laplacian_shape(&f);
            let (mut ip, mut ix, mut dv) = (vec![0u32; rows + 1], vec![0u32; nnz], vec![0.0; nnz]);
            bearing_laplacian_into(&f, &mut ip, &mut ix, &mut dv).unwrap();
            assert_eq!(dv, l.data);
            assert_eq!(
                ix.iter().map(|&v| v as usize).collect::<Vec<_>>(),
                l.indices
            );
        }
    }

    #[test]
    fn into_rejects_wrong_buffers_and_narrow_indices() {
        let f = fig4a();
        let (rows, _, nnz) = rigidity_matrix_shape(&f);
        let (mut ip, mut ix, mut dv) = (vec![0i64; rows + 1], vec![0i64; nnz], vec![0.0; nnz - 1]);
        let err = rigidity_matrix_into(&f, true, &mut ip, &mut ix, &mut dv)
            .unwrap_err()
            .to_string();
        assert!(err.contains("buffers must have lengths"), "{err}");
        assert!(index_fits::<i32>(1000, i32::MAX as usize));
        assert!(!index_fits::<i32>(1000, i32::MAX as usize + 1));
        assert!(!index_fits::<u32>(u32::MAX as usize + 1, 10));
        assert!(index_fits::<usize>(usize::MAX, usize::MAX));
    }

    #[test]
    fn csr_is_well_formed() {
        let f = fig4a();
        for a in [rigidity_matrix(&f), bearing_laplacian(&f), incidence(&f)] {
            assert_eq!(a.indptr.len(), a.nrows + 1);
            assert_eq!(*a.indptr.last().unwrap(), a.indices.len());
            for r in 0..a.nrows {
                let cols = &a.indices[a.indptr[r]..a.indptr[r + 1]];
                assert!(
                    cols.windows(2).all(|w| w[0] < w[1]),
                    "row {r} not sorted: {cols:?}"
                );
                assert!(cols.iter().all(|&c| c < a.ncols));
            }
        }
    }

    #[test]
    fn rigidity_matrix_matches_definition() {
        let f = fig4a();
        let r = rigidity_matrix(&f).to_dense();
        let expected = dense_rigidity_by_definition(&f);
        assert!(r.iter().zip(&expected).all(|(a, b)| (a - b).abs() < 1e-15));
    }

    #[test]
    fn laplacian_is_minus_t_times_unscaled_rigidity() {
        // L_B = -T R~, T summing the rows of each edge into its tail agent.
        let f = fig4a();
        let (n, d) = (f.n(), f.d());
        let rt = unscaled_rigidity_matrix(&f).to_dense();
        let mut expected = vec![0.0; d * n * d * n];
        for (k, &[i, _]) in f.edges().iter().enumerate() {
            for a in 0..d {
                for c in 0..d * n {
                    expected[(i * d + a) * d * n + c] -= rt[(k * d + a) * d * n + c];
                }
            }
        }
        let l = bearing_laplacian(&f).to_dense();
        assert!(l.iter().zip(&expected).all(|(a, b)| (a - b).abs() < 1e-15));
    }

    #[test]
    fn laplacian_closed_form_entries_fig4a() {
        // Agent 1 (index 0) sees 2 (horizontal bearing) and 4 (vertical): its diagonal block is
        // P_x + P_y = I, off-diagonal blocks -diag(0, 1) and -diag(1, 0).
        let l = bearing_laplacian(&fig4a()).to_dense();
        let at = |r: usize, c: usize| l[r * 8 + c];
        assert_eq!(
            [at(0, 0), at(0, 1), at(1, 0), at(1, 1)],
            [1.0, 0.0, 0.0, 1.0]
        );
        assert_eq!(
            [at(0, 2), at(0, 3), at(1, 2), at(1, 3)],
            [0.0, 0.0, 0.0, -1.0]
        );
        assert_eq!(
            [at(0, 6), at(0, 7), at(1, 6), at(1, 7)],
            [-1.0, 0.0, 0.0, 0.0]
        );
        // Agent 4 has no out-edges: its rows are zero.
        assert!((6..8).all(|r| (0..8).all(|c| at(r, c) == 0.0)));
    }

    #[test]
    fn trivial_motions_are_in_both_null_spaces() {
        let f = fig4a();
        let (r, l) = (rigidity_matrix(&f), bearing_laplacian(&f));
        let ones_x: Vec<f64> = (0..8).map(|k| if k % 2 == 0 { 1.0 } else { 0.0 }).collect();
        for v in [ones_x, f.positions().to_vec()] {
            assert!(r.matvec(&v).iter().all(|x| x.abs() < 1e-14));
            assert!(l.matvec(&v).iter().all(|x| x.abs() < 1e-14));
        }
    }

    #[test]
    fn incidence_gives_edge_vectors() {
        let f = fig4a();
        let h = incidence(&f);
        for a in 0..2 {
            let coord: Vec<f64> = (0..4).map(|i| f.positions()[i * 2 + a]).collect();
            let e = h.matvec(&coord);
            for (k, ek) in e.iter().enumerate().take(f.m()) {
                assert_eq!(*ek, f.edge_vectors()[k * 2 + a]);
            }
        }
    }

    #[test]
    fn high_dimension_general_path() {
        let p: Vec<f64> = (0..15).map(|k| ((k * 7 % 11) as f64) - 5.0).collect();
        let f = Formation::new(p, 5, &[0, 1, 1, 2, 2, 0]).unwrap();
        let r = rigidity_matrix(&f).to_dense();
        let expected = dense_rigidity_by_definition(&f);
        assert!(r.iter().zip(&expected).all(|(a, b)| (a - b).abs() < 1e-15));
    }
}
