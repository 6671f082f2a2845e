//! Sparse assembly of the paper's matrices straight into CSR (no COO, no sort), in parallel:
//! - the incidence matrix H (m x n), row k = edge (i, j): -1 at i, +1 at j, so e = H̄ p;
//! - the bearing rigidity matrix R_B = diag(P_{g_k} / |e_k|) H̄ (dm x dn, Lemma 1(a));
//! - the bearing Laplacian L_B (dn x dn, eq. (4)): [L_B]_ii = sum_{j in N_i} P_{g_ij},
//!   [L_B]_ij = -P_{g_ij} for (i, j) in E.
//! Every row's column indices are sorted ascending; structural zeros of P are kept so the
//! pattern depends only on the graph.

use crate::formation::{Formation, PARALLEL_CHUNK};
use crate::kernels::projection_into;
use rayon::prelude::*;

/// Compressed sparse row matrix with sorted column indices per row.
#[derive(Debug, Clone, PartialEq)]
pub struct Csr {
    pub nrows: usize,
    pub ncols: usize,
    pub indptr: Vec<usize>,
    pub indices: Vec<usize>,
    pub data: Vec<f64>,
}

impl Csr {
    /// Row-major dense copy (for small matrices and tests).
    pub fn to_dense(&self) -> Vec<f64> {
        let mut out = vec![0.0; self.nrows * self.ncols];
        for r in 0..self.nrows {
            for k in self.indptr[r]..self.indptr[r + 1] {
                out[r * self.ncols + self.indices[k]] += self.data[k];
            }
        }
        out
    }

    /// y = A x.
    pub fn matvec(&self, x: &[f64]) -> Vec<f64> {
        (0..self.nrows)
            .into_par_iter()
            .with_min_len(PARALLEL_CHUNK)
            .map(|r| {
                (self.indptr[r]..self.indptr[r + 1])
                    .map(|k| self.data[k] * x[self.indices[k]])
                    .sum()
            })
            .collect()
    }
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
    Csr { nrows: m, ncols: f.n(), indptr: (0..=m).map(|k| 2 * k).collect(), indices, data }
}

/// R_B = diag(P_{g_k} / |e_k|) H̄: each scalar row has 2d entries, d in the tail block
/// (-P/|e|) and d in the head block (+P/|e|).
pub fn rigidity_matrix(f: &Formation) -> Csr {
    rigidity_like(f, true)
}

/// R~ = diag(P_{g_k}) H̄ = diag(|e_k|) R_B: same null space as R_B, scale-free entries.
pub fn unscaled_rigidity_matrix(f: &Formation) -> Csr {
    rigidity_like(f, false)
}

fn rigidity_like(f: &Formation, divide_by_length: bool) -> Csr {
    let (m, n, d) = (f.m(), f.n(), f.d());
    let per_edge = 2 * d * d;
    let mut indices = vec![0usize; m * per_edge];
    let mut data = vec![0.0f64; m * per_edge];
    indices
        .par_chunks_mut(per_edge)
        .zip(data.par_chunks_mut(per_edge))
        .with_min_len(PARALLEL_CHUNK / 4)
        .enumerate()
        .for_each(|(k, (idx, val))| {
            let [i, j] = f.edges()[k];
            let mut p = [0.0f64; 64];
            let mut heap;
            let p: &mut [f64] = if d * d <= 64 {
                &mut p[..d * d]
            } else {
                heap = vec![0.0; d * d];
                &mut heap
            };
            projection_into(&f.edge_vectors()[k * d..(k + 1) * d], p);
            let scale = if divide_by_length { 1.0 / f.edge_lengths()[k] } else { 1.0 };
            // Column blocks in ascending order: the lower agent index first.
            let (first, second, first_sign) = if i < j { (i, j, -1.0) } else { (j, i, 1.0) };
            for a in 0..d {
                let row = &mut idx[a * 2 * d..(a + 1) * 2 * d];
                let vals = &mut val[a * 2 * d..(a + 1) * 2 * d];
                for b in 0..d {
                    row[b] = first * d + b;
                    row[d + b] = second * d + b;
                    vals[b] = first_sign * scale * p[a * d + b];
                    vals[d + b] = -first_sign * scale * p[a * d + b];
                }
            }
        });
    Csr {
        nrows: d * m,
        ncols: d * n,
        indptr: (0..=d * m).map(|r| r * 2 * d).collect(),
        indices,
        data,
    }
}

/// The directed bearing Laplacian L_B of eq. (4). Row block i holds the diagonal block and one
/// block per out-neighbour, merged in ascending column order; O(n + m) work, parallel over agents.
pub fn bearing_laplacian(f: &Formation) -> Csr {
    let (n, d) = (f.n(), f.d());
    // Scalar entries per row of block i: d * (out-degree + 1).
    let mut indptr = Vec::with_capacity(d * n + 1);
    indptr.push(0usize);
    let mut block_start = Vec::with_capacity(n + 1);
    block_start.push(0usize);
    for i in 0..n {
        let row_len = d * (f.out_degree(i) + 1);
        for _ in 0..d {
            let last = *indptr.last().unwrap();
            indptr.push(last + row_len);
        }
        block_start.push(*indptr.last().unwrap());
    }
    let nnz = *indptr.last().unwrap();
    let mut indices = vec![0usize; nnz];
    let mut data = vec![0.0f64; nnz];

    // Carve the output into one disjoint slice per agent, then fill the agents in parallel.
    let mut slices = Vec::with_capacity(n);
    let (mut rest_i, mut rest_v) = (indices.as_mut_slice(), data.as_mut_slice());
    for i in 0..n {
        let len = block_start[i + 1] - block_start[i];
        let (a, b) = rest_i.split_at_mut(len);
        let (c, e) = rest_v.split_at_mut(len);
        slices.push((i, a, c));
        rest_i = b;
        rest_v = e;
    }
    slices
        .into_par_iter()
        .with_min_len(PARALLEL_CHUNK / 4)
        .for_each(|(i, idx, val)| fill_laplacian_block_row(f, i, idx, val));

    Csr { nrows: d * n, ncols: d * n, indptr, indices, data }
}

fn fill_laplacian_block_row(f: &Formation, i: usize, idx: &mut [usize], val: &mut [f64]) {
    let d = f.d();
    let out = f.out_edges(i);
    let blocks = out.len() + 1;
    let row_len = d * blocks;
    let mut diag = vec![0.0f64; d * d];
    let mut p = vec![0.0f64; d * d];
    // Position of the diagonal block among the sorted column blocks.
    let diag_slot = out.iter().take_while(|&&k| f.edges()[k][1] < i).count();
    for (t, &k) in out.iter().enumerate() {
        let j = f.edges()[k][1];
        let slot = if t < diag_slot { t } else { t + 1 };
        projection_into(&f.edge_vectors()[k * d..(k + 1) * d], &mut p);
        for a in 0..d {
            for b in 0..d {
                idx[a * row_len + slot * d + b] = j * d + b;
                val[a * row_len + slot * d + b] = -p[a * d + b];
                diag[a * d + b] += p[a * d + b];
            }
        }
    }
    for a in 0..d {
        for b in 0..d {
            idx[a * row_len + diag_slot * d + b] = i * d + b;
            val[a * row_len + diag_slot * d + b] = diag[a * d + b];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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

    #[test]
    fn csr_is_well_formed() {
        let f = fig4a();
        for a in [rigidity_matrix(&f), bearing_laplacian(&f), incidence(&f)] {
            assert_eq!(a.indptr.len(), a.nrows + 1);
            assert_eq!(*a.indptr.last().unwrap(), a.indices.len());
            for r in 0..a.nrows {
                let cols = &a.indices[a.indptr[r]..a.indptr[r + 1]];
                assert!(cols.windows(2).all(|w| w[0] < w[1]), "row {r} not sorted: {cols:?}");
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
        assert_eq!([at(0, 0), at(0, 1), at(1, 0), at(1, 1)], [1.0, 0.0, 0.0, 1.0]);
        assert_eq!([at(0, 2), at(0, 3), at(1, 2), at(1, 3)], [0.0, 0.0, 0.0, -1.0]);
        assert_eq!([at(0, 6), at(0, 7), at(1, 6), at(1, 7)], [-1.0, 0.0, 0.0, 0.0]);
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
            for k in 0..f.m() {
                assert_eq!(e[k], f.edge_vectors()[k * 2 + a]);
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
