//! Certified bounds on the smallest singular values of a sparse matrix B (rows x cols), for the
//! rank decisions the singular-value counts cannot resolve (`sparse_analysis`): faer's sparse
//! LBL^T counts singular values only down to ~1e-7 sigma_max, while the default cut is 1e-10.
//!
//! The subspace: shift-invert subspace iteration with an operator that acts on right vectors
//! like (B^T B + mu)^{-1} (given by the caller from one sparse factorization). Then Rayleigh-Ritz
//! with B itself (B is never squared in the bounds):
//! - upper bound (Courant-Fischer): for orthonormal Z (cols x a), the a-th smallest of B's cols
//!   "right" singular values (min(rows, cols) singular values plus cols - rows structural zeros)
//!   is at most ||B Z||_2 <= ||B Z||_F;
//! - lower bounds (Kahan's theorem for the symmetric J(B) = [[0, B^T], [B, 0]]): for orthonormal
//!   Ritz vectors y_j = [v_j; u_j] / sqrt 2 with Ritz values s_j and block residual R, there are
//!   distinct eigenvalues of J(B) within ||R||_2 <= ||R||_F of the s_j; positive ones are
//!   singular values of B.
//!
//! Rounding in the products B z and B^T u is covered by an allowance of
//! [`ROUNDING_ALLOWANCE`] sigma_max added to every bound.

use crate::assembly::Csr;
use crate::error::{BearingError, Result};
use crate::rng::SplitMix64;
use faer::Mat;
use rayon::prelude::*;

/// Allowance for rounding in the sparse products, relative to sigma_max (the default cut is
/// 1e-10 sigma_max, its window's lower end 1e-11: two orders of magnitude above).
pub const ROUNDING_ALLOWANCE: f64 = 1e-13;
/// Iterations of the subspace iteration before giving up.
pub const MAX_ITERATIONS: usize = 8;
/// Largest number of small singular values refined (the block has this plus oversampling).
pub const MAX_REFINED: usize = 96;

/// Ritz approximations of the `k` smallest right singular values of B with their bounds.
#[derive(Debug, Clone)]
pub struct SmallSingular {
    /// Ritz values (singular values of the Rayleigh quotient U^T B Z), ascending, `k` of them.
    pub values: Vec<f64>,
    /// Right Ritz vectors (cols x k), orthonormal, in the order of `values`.
    pub vectors: Mat<f64>,
    /// Iterations made.
    pub iterations: usize,
}

impl SmallSingular {
    /// ||B Z_a||_F + rounding allowance for the first `a` Ritz vectors: the a smallest right
    /// singular values of B are all at most this (Courant-Fischer).
    pub fn upper_bound(&self, b: &Csr, a: usize, sigma_max: f64) -> Result<f64> {
        if a == 0 {
            return Ok(0.0);
        }
        let z = orthonormal(self.vectors.subcols(0, a).to_owned())?;
        let bz = apply(b, &z, false);
        Ok(frobenius(&bz) + ROUNDING_ALLOWANCE * sigma_max)
    }

    /// Kahan bound for the Ritz values `from..k`: every one of them has its own singular value
    /// of B within the returned distance (distinct ones, counted with multiplicity).
    pub fn kahan_bound(&self, b: &Csr, from: usize, sigma_max: f64) -> Result<f64> {
        let k = self.values.len();
        if from >= k {
            return Ok(0.0);
        }
        let v = self.vectors.subcols(from, k - from).to_owned();
        let bv = apply(b, &v, false);
        let mut u = bv.clone();
        for (j, &s) in self.values[from..].iter().enumerate() {
            if s <= 0.0 {
                return Err(BearingError::numerical(
                    "a Ritz value above the cut is zero: no lower bound",
                ));
            }
            u.col_mut(j).iter_mut().for_each(|x| *x /= s);
        }
        let defect = orthonormality_defect(&v).max(orthonormality_defect(&u));
        if defect > 1e-8 {
            return Err(BearingError::numerical(format!(
                "Ritz vectors not orthonormal (defect {defect:.1e}): no lower bound"
            )));
        }
        let btu = apply(b, &u, true);
        let mut residual_sq = 0.0;
        for (j, &s) in self.values[from..].iter().enumerate() {
            for i in 0..v.nrows() {
                let r = btu[(i, j)] - s * v[(i, j)];
                residual_sq += r * r;
            }
            for i in 0..u.nrows() {
                let r = bv[(i, j)] - s * u[(i, j)];
                residual_sq += r * r;
            }
        }
        // [v; +-u] / sqrt 2 for each Ritz value: the +- pairs have equal residuals, so the block
        // residual's Frobenius norm is that of the one-sided sums; the orthonormality defect
        // perturbs the Ritz values by at most defect * s_max.
        let s_max = self.values[k - 1];
        Ok(residual_sq.sqrt() + defect * s_max + ROUNDING_ALLOWANCE * sigma_max)
    }
}

/// An orthonormal basis of the first `a` Ritz vectors (dn x a; 0 columns for a = 0).
pub fn orthonormal_prefix(r: &SmallSingular, a: usize) -> Result<Mat<f64>> {
    if a == 0 {
        return Ok(Mat::zeros(r.vectors.nrows(), 0));
    }
    orthonormal(r.vectors.subcols(0, a).to_owned())
}

/// The `k` smallest right singular values of B by subspace iteration with `inverse` (which
/// replaces a cols x b block X by an approximation of (B^T B + mu)^{-1} X for a small mu),
/// `oversample` extra vectors, Rayleigh-Ritz with B. `done` is asked after every iteration
/// whether the approximations decide what the caller needs.
pub fn smallest_right_singular(
    b: &Csr,
    k: usize,
    oversample: usize,
    inverse: &dyn Fn(&mut Mat<f64>) -> Result<()>,
    done: &dyn Fn(&SmallSingular) -> bool,
) -> Result<SmallSingular> {
    let cols = b.ncols;
    if k == 0 || k > cols {
        return Err(BearingError::numerical(format!(
            "cannot refine {k} singular values of a matrix with {cols} columns"
        )));
    }
    let block = (k + oversample).min(cols);
    let mut rng = SplitMix64::new(0x5EED_0000 ^ cols as u64);
    let mut x = Mat::from_fn(cols, block, |_, _| {
        (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    });
    let mut last = None;
    for iteration in 1..=MAX_ITERATIONS {
        crate::interrupt::check()?; // one block solve per iteration (seconds on huge formations)
        inverse(&mut x)?;
        if x.col_iter().flat_map(|c| c.iter()).any(|v| !v.is_finite()) {
            return Err(BearingError::numerical(
                "inverse iteration produced non-finite vectors",
            ));
        }
        let z = orthonormal(x)?;
        let (values, vectors) = rayleigh_ritz(b, &z)?;
        let current = SmallSingular {
            values: values[..k].to_vec(),
            vectors: vectors.subcols(0, k).to_owned(),
            iterations: iteration,
        };
        x = vectors;
        if done(&current) {
            return Ok(current);
        }
        last = Some(current);
    }
    last.ok_or_else(|| BearingError::numerical("no iteration was made"))
}

/// Ritz values (ascending) and right Ritz vectors of B on the orthonormal block Z: the SVD of
/// C = U^T B Z with U an orthonormal basis of B Z (so C's singular values are B Z's).
fn rayleigh_ritz(b: &Csr, z: &Mat<f64>) -> Result<(Vec<f64>, Mat<f64>)> {
    let bz = apply(b, z, false);
    let thin_r = r_factor(bz.as_ref());
    // B Z may have fewer rows than Z has columns (a wide B): pad R with zero rows to a square so
    // the SVD returns a full V (the extra Ritz values are B Z's zero singular values).
    let m = z.ncols();
    let r = Mat::from_fn(m, m, |i, j| {
        if i < thin_r.nrows() {
            thin_r[(i, j)]
        } else {
            0.0
        }
    });
    let svd = r
        .thin_svd()
        .map_err(|e| BearingError::numerical(format!("small SVD failed: {e:?}")))?;
    let s = svd.S().column_vector();
    let v = svd.V();
    // faer orders singular values nonincreasingly: reverse for ascending.
    let values: Vec<f64> = (0..m).rev().map(|j| s[j]).collect();
    let v_asc = Mat::from_fn(m, m, |i, j| v[(i, m - 1 - j)]);
    Ok((values, z * &v_asc))
}

/// Rows per block of the tall-skinny QR in `r_factor`.
const TSQR_ROWS: usize = 16384;

/// The R factor of a QR factorization of a tall X (min(rows, cols) x cols, upper trapezoidal), by
/// tall-skinny QR: the R factors of fixed blocks of rows (in parallel), stacked, then factored
/// again. It is R of X up to the signs of its rows, as stable as one Householder QR, and never
/// forms Q. The Rayleigh-Ritz step needs only R's SVD: one Householder QR of R~ Z (10^5 agents in
/// R^3, 800000 x 48) took ~1.3 s of one core, mostly in its passes over a fresh 300 MB copy.
/// The blocks do not depend on the number of threads, so neither do the bits of the result.
fn r_factor(x: faer::MatRef<'_, f64>) -> Mat<f64> {
    let (rows, cols) = (x.nrows(), x.ncols());
    if rows <= 2 * TSQR_ROWS.max(cols) {
        return x.qr().thin_R().to_owned();
    }
    let blocks: Vec<Mat<f64>> = (0..rows.div_ceil(TSQR_ROWS))
        .into_par_iter()
        .map(|k| {
            let start = k * TSQR_ROWS;
            x.subrows(start, TSQR_ROWS.min(rows - start))
                .qr()
                .thin_R()
                .to_owned()
        })
        .collect();
    let stacked_rows = blocks.iter().map(|r| r.nrows()).sum();
    let mut stacked = Mat::<f64>::zeros(stacked_rows, cols);
    let mut at = 0;
    for r in &blocks {
        stacked.as_mut().subrows_mut(at, r.nrows()).copy_from(r);
        at += r.nrows();
    }
    r_factor(stacked.as_ref())
}

/// B X (or B^T X) for a block X, in one pass over B's entries per group of `GROUP` columns of X
/// (the group's rows gathered contiguously: 10^5 agents in R^3, 2.4 MB per column of X, so a
/// group stays in the L3 cache while B streams). One pass per column read B once per column:
/// the refinement of 32 singular values of R~ there (48 columns, 11 products) took ~10 s.
/// Every column's sums are those of a product with that column alone, in the same order.
pub(crate) fn apply(b: &Csr, x: &Mat<f64>, transpose: bool) -> Mat<f64> {
    if transpose {
        rows_times(&transposed(b), x)
    } else {
        rows_times(b, x)
    }
}

/// Columns of X per pass over B (one cache line of gathered values per entry of B).
const GROUP: usize = 8;
/// Rows of the block product per task of the parallel loops.
const ROWS_PER_TASK: usize = 1024;

/// B X with B in CSR (its rows' entries summed in stored order for each column of X).
fn rows_times(b: &Csr, x: &Mat<f64>) -> Mat<f64> {
    let k = x.ncols();
    assert_eq!(x.nrows(), b.ncols, "B X needs X with B's columns as rows");
    let mut out = Mat::<f64>::zeros(b.nrows, k);
    let mut gathered = vec![[0.0; GROUP]; b.ncols];
    for first in (0..k).step_by(GROUP) {
        let width = GROUP.min(k - first);
        gathered
            .par_chunks_mut(ROWS_PER_TASK)
            .enumerate()
            .for_each(|(task, chunk)| {
                for (local, g) in chunk.iter_mut().enumerate() {
                    let i = task * ROWS_PER_TASK + local;
                    for (jj, v) in g.iter_mut().enumerate() {
                        *v = if jj < width { x[(i, first + jj)] } else { 0.0 };
                    }
                }
            });
        // Each task sums its rows and writes them into the group's columns of `out` itself.
        out.as_mut()
            .subcols_mut(first, width)
            .par_row_chunks_mut(ROWS_PER_TASK)
            .enumerate()
            .for_each(|(task, mut rows)| {
                for local in 0..rows.nrows() {
                    let r = task * ROWS_PER_TASK + local;
                    let mut acc = [0.0; GROUP];
                    for t in b.indptr[r]..b.indptr[r + 1] {
                        let (v, g) = (b.data[t], &gathered[b.indices[t]]);
                        for (a, &gv) in acc.iter_mut().zip(g) {
                            *a += v * gv;
                        }
                    }
                    for (jj, &v) in acc[..width].iter().enumerate() {
                        rows[(local, jj)] = v;
                    }
                }
            });
    }
    out
}

/// B^T in CSR (each row's entries in increasing column of B: the order in which a scatter over
/// B's rows adds them).
fn transposed(b: &Csr) -> Csr {
    let mut indptr = vec![0usize; b.ncols + 1];
    for &c in &b.indices {
        indptr[c + 1] += 1;
    }
    for c in 0..b.ncols {
        indptr[c + 1] += indptr[c];
    }
    let mut fill = indptr.clone();
    let nnz = b.indices.len();
    let (mut indices, mut data) = (vec![0usize; nnz], vec![0.0; nnz]);
    for r in 0..b.nrows {
        for t in b.indptr[r]..b.indptr[r + 1] {
            let c = b.indices[t];
            indices[fill[c]] = r;
            data[fill[c]] = b.data[t];
            fill[c] += 1;
        }
    }
    Csr {
        nrows: b.ncols,
        ncols: b.nrows,
        indptr,
        indices,
        data,
    }
}

/// An orthonormal basis of the span of x's columns (Householder QR: Q is orthonormal to rounding
/// even when x is numerically rank deficient, as after a strong inverse-iteration step; the extra
/// directions are then arbitrary, which the Rayleigh-Ritz step tolerates).
fn orthonormal(x: Mat<f64>) -> Result<Mat<f64>> {
    Ok(x.qr().compute_thin_Q())
}

pub(crate) fn frobenius(x: &Mat<f64>) -> f64 {
    x.col_iter()
        .flat_map(|c| c.iter().copied())
        .map(|v| v * v)
        .sum::<f64>()
        .sqrt()
}

/// ||X^T X - I||_F.
fn orthonormality_defect(x: &Mat<f64>) -> f64 {
    let g = x.transpose() * x;
    let mut s = 0.0;
    for i in 0..g.nrows() {
        for j in 0..g.ncols() {
            let e = g[(i, j)] - if i == j { 1.0 } else { 0.0 };
            s += e * e;
        }
    }
    s.sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// B = diag(s) (square) as a CSR matrix, rotated by a fixed permutation of the columns.
    fn diagonal(s: &[f64]) -> Csr {
        let n = s.len();
        Csr {
            nrows: n,
            ncols: n,
            indptr: (0..=n).collect(),
            indices: (0..n).map(|i| (i * 7 + 3) % n).collect(),
            data: s.to_vec(),
        }
    }

    /// Exact (B^T B + mu)^{-1} for the diagonal test matrix.
    fn exact_inverse(s: &[f64], mu: f64) -> impl Fn(&mut Mat<f64>) -> Result<()> + '_ {
        move |x: &mut Mat<f64>| {
            let n = s.len();
            for (i, &si) in s.iter().enumerate() {
                let c = (i * 7 + 3) % n;
                for j in 0..x.ncols() {
                    x[(c, j)] /= si * si + mu;
                }
            }
            Ok(())
        }
    }

    #[test]
    fn bounds_bracket_known_small_singular_values() {
        // Three exact zeros, one 3e-9, then a gap to 1e-3 .. 1.
        let mut s = vec![0.0, 0.0, 0.0, 3e-9];
        s.extend((0..40).map(|i| 1e-3 + i as f64 * 0.025));
        let b = diagonal(&s);
        let inv = exact_inverse(&s, 1e-14);
        let r = smallest_right_singular(&b, 4, 4, &inv, &|_| false).unwrap();
        assert!(r.values[..3].iter().all(|&v| v < 1e-13), "{:?}", r.values);
        assert!((r.values[3] - 3e-9).abs() < 1e-12, "{:?}", r.values);
        let upper = r.upper_bound(&b, 3, 1.0).unwrap();
        assert!(upper < 1e-12, "{upper}");
        let kahan = r.kahan_bound(&b, 3, 1.0).unwrap();
        assert!(kahan < 1e-11, "{kahan}");
        // The bound could fail: 3e-9 must lie within kahan of the Ritz value.
        assert!((r.values[3] - 3e-9).abs() <= kahan);
    }

    /// The blocked R factor (three blocks and a short one) is upper trapezoidal, R^T R = X^T X,
    /// and its singular values, from 1 down to 1e-13, are those of one Householder QR of the
    /// same X to 1e-13 (both backward stable, with errors ~sqrt(rows) eps ||X||: the smallest
    /// value comes out as 5e-15 blocked and 0 from the single QR).
    #[test]
    fn tall_skinny_r_factor_keeps_the_singular_values() {
        let (rows, cols) = (3 * TSQR_ROWS + 123, 10);
        let mut rng = SplitMix64::new(0x7A11);
        let random = Mat::from_fn(rows, cols, |_, _| rng.unit() - 0.5);
        let u = random.qr().compute_thin_Q();
        let s: Vec<f64> = (0..cols)
            .map(|j| 10f64.powf(-(j as f64) * 13.0 / 9.0))
            .collect();
        let rotation = Mat::from_fn(cols, cols, |_, _| rng.unit() - 0.5)
            .qr()
            .compute_thin_Q();
        let x = &u * Mat::from_fn(cols, cols, |i, j| if i == j { s[i] } else { 0.0 }) * rotation;
        let r = r_factor(x.as_ref());
        assert_eq!((r.nrows(), r.ncols()), (cols, cols));
        for j in 0..cols {
            for i in j + 1..cols {
                assert_eq!(r[(i, j)], 0.0);
            }
        }
        let gram_error = frobenius(&(r.transpose() * &r - x.transpose() * &x));
        assert!(gram_error <= 1e-14, "{gram_error:e}");
        let values = |m: &Mat<f64>| -> Vec<f64> {
            m.thin_svd()
                .unwrap()
                .S()
                .column_vector()
                .iter()
                .copied()
                .collect()
        };
        let (blocked, direct) = (values(&r), values(&x.qr().thin_R().to_owned()));
        for ((a, b), want) in blocked.iter().zip(&direct).zip(&s) {
            assert!((a - b).abs() <= 1e-13, "{a:e} vs {b:e}");
            assert!((a - want).abs() <= 1e-12, "{a:e} vs {want:e}");
        }
    }

    #[test]
    fn block_products_are_the_products_of_each_column_bit_for_bit() {
        // A 7 x 5 matrix with an empty row, an empty column and a repeated column in one row.
        let b = Csr {
            nrows: 7,
            ncols: 5,
            indptr: vec![0, 2, 2, 5, 6, 8, 9, 11],
            indices: vec![0, 3, 1, 1, 4, 2, 0, 4, 3, 1, 0],
            data: vec![
                0.3,
                -1.7,
                2.5,
                1e-9,
                0.7,
                -0.1,
                4.0,
                1.0 / 3.0,
                0.9,
                -2.2,
                1.1,
            ],
        };
        // 11 columns: a full group of GROUP = 8 and a partial one.
        let x = Mat::from_fn(5, 11, |i, j| ((i * 3 + j) as f64 * 0.37).sin());
        let y = Mat::from_fn(7, 11, |i, j| ((i * 5 + j) as f64 * 0.61).cos());
        let bx = apply(&b, &x, false);
        let bty = apply(&b, &y, true);
        let dense = b.to_mat();
        for j in 0..11 {
            // One column at a time, in the stored order (rows) / scattered over the rows (B^T).
            let xj: Vec<f64> = x.col(j).iter().copied().collect();
            let col = b.matvec(&xj);
            let mut scatter = [0.0; 5];
            for r in 0..7 {
                for t in b.indptr[r]..b.indptr[r + 1] {
                    scatter[b.indices[t]] += b.data[t] * y[(r, j)];
                }
            }
            for i in 0..7 {
                assert_eq!(
                    bx[(i, j)].to_bits() | (1 << 63),
                    col[i].to_bits() | (1 << 63)
                );
                let reference: f64 = (0..5).map(|c| dense[(i, c)] * x[(c, j)]).sum();
                assert!((bx[(i, j)] - reference).abs() < 1e-14);
            }
            for c in 0..5 {
                assert_eq!(bty[(c, j)].to_bits(), scatter[c].to_bits());
            }
        }
        assert_eq!(apply(&b, &Mat::zeros(5, 0), false).ncols(), 0);
    }

    #[test]
    fn upper_bound_is_not_fooled_by_an_unconverged_subspace() {
        // One iteration with a useless operator (identity): Ritz values are upper bounds only.
        let mut s = vec![0.0, 0.0];
        s.extend((0..30).map(|i| 0.5 + i as f64 * 0.01));
        let b = diagonal(&s);
        let r = smallest_right_singular(&b, 2, 2, &|_: &mut Mat<f64>| Ok(()), &|_| true).unwrap();
        let upper = r.upper_bound(&b, 2, 1.0).unwrap();
        // Courant-Fischer: the bound holds (>= the true 0), and here it is large, not tiny.
        assert!(upper >= 0.0 && r.values[0] >= 0.0);
        assert!(
            upper > 1e-3,
            "a random block cannot look like the null space: {upper}"
        );
    }
}
