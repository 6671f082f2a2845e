//! Numerical rank and null spaces from the SVD, with the tolerance always in the open.
//!
//! Policy (documented in the Python API as well):
//! - the cut is `tolerance = rtol * sigma_max` with `rtol` defaulting to [`DEFAULT_RTOL`]
//!   (1e-10): well above the O(eps * sigma_max) rounding floor of the dense SVD at the sizes the
//!   dense path accepts, and far below the singular values of any formation one would build on
//!   purpose;
//! - the decision reports the smallest kept and the largest dropped singular value and the gap
//!   (their ratio);
//! - it is flagged `ambiguous` when a singular value lies within a factor [`AMBIGUITY_FACTOR`] of
//!   the cut on either side, i.e. in [tolerance / 100, tolerance * 100]: then a slightly
//!   different tolerance would change the rank, and the caller must not trust the verdict.

use crate::error::{BearingError, Result};
use faer::{Mat, MatRef};

pub const DEFAULT_RTOL: f64 = 1e-10;
pub const AMBIGUITY_FACTOR: f64 = 100.0;

#[derive(Debug, Clone, PartialEq)]
pub struct RankDecision {
    /// Computed singular values, nonincreasing (min(rows, cols) of them).
    pub singular_values: Vec<f64>,
    /// max(rows, cols) - min(rows, cols) more are zero by shape when cols > rows.
    pub rows: usize,
    pub cols: usize,
    pub rank: usize,
    pub rtol: f64,
    /// Absolute cut: singular values > tolerance count towards the rank.
    pub tolerance: f64,
    pub smallest_kept: Option<f64>,
    /// Largest singular value at or below the cut (0.0 when the only ones dropped are the
    /// structural zeros of a wide matrix); `None` when nothing is dropped.
    pub largest_dropped: Option<f64>,
    /// smallest_kept / largest_dropped (infinite when the dropped ones are exactly zero).
    pub gap: f64,
    pub ambiguous: bool,
}

impl RankDecision {
    pub fn from_singular_values(singular_values: Vec<f64>, rows: usize, cols: usize, rtol: f64) -> Result<Self> {
        if !(rtol.is_finite() && rtol > 0.0 && rtol < 1.0) {
            return Err(BearingError::invalid(format!("rtol must be in (0, 1); got {rtol}")));
        }
        if singular_values.iter().any(|s| !s.is_finite()) {
            return Err(BearingError::numerical("the SVD returned non-finite singular values"));
        }
        let sigma_max = singular_values.first().copied().unwrap_or(0.0);
        let tolerance = rtol * sigma_max;
        let rank = singular_values.iter().take_while(|&&s| s > tolerance).count();
        let smallest_kept = rank.checked_sub(1).map(|k| singular_values[k]);
        let largest_dropped = match singular_values.get(rank) {
            Some(&s) => Some(s),
            None if cols > rank => Some(0.0),
            None => None,
        };
        let gap = match (smallest_kept, largest_dropped) {
            (Some(k), Some(d)) if d > 0.0 => k / d,
            (Some(_), Some(_)) => f64::INFINITY,
            _ => f64::INFINITY,
        };
        let ambiguous = sigma_max > 0.0
            && singular_values
                .iter()
                .any(|&s| s > tolerance / AMBIGUITY_FACTOR && s < tolerance * AMBIGUITY_FACTOR);
        Ok(RankDecision {
            singular_values,
            rows,
            cols,
            rank,
            rtol,
            tolerance,
            smallest_kept,
            largest_dropped,
            gap,
            ambiguous,
        })
    }

    pub fn nullity(&self) -> usize {
        self.cols - self.rank
    }
}

/// Rank decision from the smallest eigenvalues of a symmetric positive semidefinite Gram matrix
/// A (dim x dim, e.g. M = R~^T R~), computed by shift-invert Lanczos without a full spectrum.
/// The sparse analogue of [`RankDecision`], with the same reporting policy, on eigenvalues
/// normalized by `scale` (an estimate of lambda_max(A)):
/// - `known_null` exact null vectors (the trivial motions) are deflated, not computed;
/// - an eigenvalue counts as zero when lambda / scale <= `rtol` (the cut, `tolerance`);
/// - `ambiguous` when a computed normalized eigenvalue lies in [rtol / 100, rtol * 100], or when
///   the Lanczos residual bound does not separate the eigenvalues from the cut.
/// Eigenvalues of a Gram matrix are squared singular values, so `rtol` = 1e-10 here corresponds
/// to a singular-value cut of 1e-5 * sigma_max: the eigenvalues are resolved only to about
/// 1e-15 * scale, so much smaller cuts are not meaningful.
#[derive(Debug, Clone, PartialEq)]
pub struct SpectralDecision {
    /// Normalized computed eigenvalues lambda_i / scale beyond the deflated ones, ascending.
    pub eigenvalues: Vec<f64>,
    /// Lanczos residual bound (normalized) of each computed eigenvalue.
    pub residual_bounds: Vec<f64>,
    pub dim: usize,
    pub known_null: usize,
    pub scale: f64,
    pub rank: usize,
    pub rtol: f64,
    pub tolerance: f64,
    pub smallest_kept: Option<f64>,
    pub largest_dropped: Option<f64>,
    pub gap: f64,
    pub ambiguous: bool,
}

impl SpectralDecision {
    /// `eigenvalues` normalized and ascending, all of them computed beyond `known_null`.
    pub fn from_eigenvalues(
        eigenvalues: Vec<f64>,
        residual_bounds: Vec<f64>,
        dim: usize,
        known_null: usize,
        scale: f64,
        rtol: f64,
    ) -> Result<Self> {
        if !(rtol.is_finite() && rtol > 0.0 && rtol < 1.0) {
            return Err(BearingError::invalid(format!("rtol must be in (0, 1); got {rtol}")));
        }
        if eigenvalues.iter().chain(&residual_bounds).any(|v| !v.is_finite()) || !scale.is_finite() {
            return Err(BearingError::numerical("the Lanczos iteration returned non-finite eigenvalues"));
        }
        let dropped = eigenvalues.iter().take_while(|&&l| l <= rtol).count();
        let nullity = known_null + dropped;
        let rank = dim - nullity.min(dim);
        let smallest_kept = eigenvalues.get(dropped).copied();
        let largest_dropped = if dropped > 0 {
            Some(eigenvalues[dropped - 1].max(0.0))
        } else if known_null > 0 {
            Some(0.0)
        } else {
            None
        };
        let gap = match (smallest_kept, largest_dropped) {
            (Some(k), Some(d)) if d > 0.0 => k / d,
            _ => f64::INFINITY,
        };
        let near_cut = eigenvalues
            .iter()
            .any(|&l| l > rtol / AMBIGUITY_FACTOR && l < rtol * AMBIGUITY_FACTOR);
        // The residual bound must not let any eigenvalue cross the cut.
        let unresolved = eigenvalues
            .iter()
            .zip(&residual_bounds)
            .any(|(&l, &r)| (l - rtol).abs() <= r);
        Ok(SpectralDecision {
            eigenvalues,
            residual_bounds,
            dim,
            known_null,
            scale,
            rank,
            rtol,
            tolerance: rtol,
            smallest_kept,
            largest_dropped,
            gap,
            ambiguous: near_cut || unresolved,
        })
    }

    pub fn nullity(&self) -> usize {
        self.dim - self.rank
    }
}

/// Rank decision and an orthonormal basis (cols x nullity) of the right null space of `a`.
pub fn null_space(a: MatRef<'_, f64>, rtol: f64) -> Result<(RankDecision, Mat<f64>)> {
    let (rows, cols) = (a.nrows(), a.ncols());
    if rows == 0 || cols == 0 {
        let decision = RankDecision::from_singular_values(vec![], rows, cols, rtol)?;
        return Ok((decision, Mat::identity(cols, cols)));
    }
    // A tall (or square) matrix's thin SVD already has the full V; a wide one needs the full SVD.
    let svd = if rows >= cols { a.thin_svd() } else { a.svd() }
        .map_err(|e| BearingError::numerical(format!("SVD did not converge: {e:?}")))?;
    let s: Vec<f64> = svd.S().column_vector().iter().copied().collect();
    let decision = RankDecision::from_singular_values(s, rows, cols, rtol)?;
    let v = svd.V();
    let basis = Mat::from_fn(cols, cols - decision.rank, |r, c| v[(r, decision.rank + c)]);
    Ok((decision, basis))
}

/// Orthonormal basis (rows x rank) of the column space of `a`, with the same rank policy.
pub fn range_basis(a: MatRef<'_, f64>, rtol: f64) -> Result<(RankDecision, Mat<f64>)> {
    let (rows, cols) = (a.nrows(), a.ncols());
    let svd = a
        .thin_svd()
        .map_err(|e| BearingError::numerical(format!("SVD did not converge: {e:?}")))?;
    let s: Vec<f64> = svd.S().column_vector().iter().copied().collect();
    let decision = RankDecision::from_singular_values(s, rows, cols, rtol)?;
    let u = svd.U();
    Ok((decision.clone(), Mat::from_fn(rows, decision.rank, |r, c| u[(r, c)])))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rank_of_known_matrix_and_null_vector() {
        // rows (1, 2, 3) and (2, 4, 6) and (1, 0, 1): rank 2, null space spanned by (1, 1, -1).
        let a = Mat::from_fn(3, 3, |r, c| [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [1.0, 0.0, 1.0]][r][c]);
        let (dec, null) = null_space(a.as_ref(), DEFAULT_RTOL).unwrap();
        assert_eq!(dec.rank, 2);
        assert!(!dec.ambiguous);
        assert!(dec.gap > 1e10);
        let v: Vec<f64> = (0..3).map(|r| null[(r, 0)]).collect();
        let s = 1.0 / 3f64.sqrt();
        let sign = v[0].signum();
        for (x, y) in v.iter().zip([s, s, -s]) {
            assert!((x * sign - y).abs() < 1e-14);
        }
    }

    #[test]
    fn wide_matrix_counts_structural_zeros() {
        let a = Mat::from_fn(1, 3, |_, c| [1.0, 0.0, 0.0][c]);
        let (dec, null) = null_space(a.as_ref(), DEFAULT_RTOL).unwrap();
        assert_eq!((dec.rank, dec.nullity(), null.ncols()), (1, 2, 2));
        assert_eq!(dec.largest_dropped, Some(0.0));
        assert!(dec.gap.is_infinite());
    }

    #[test]
    fn near_cut_singular_value_is_flagged() {
        let dec = RankDecision::from_singular_values(vec![1.0, 1e-9, 1e-16], 3, 3, DEFAULT_RTOL).unwrap();
        assert_eq!(dec.rank, 2);
        assert!(dec.ambiguous, "1e-9 is within 100x of the 1e-10 cut");
        let dec = RankDecision::from_singular_values(vec![1.0, 1e-6, 1e-16], 3, 3, DEFAULT_RTOL).unwrap();
        assert!(!dec.ambiguous);
        assert!((dec.gap - 1e10).abs() < 1.0);
    }

    #[test]
    fn empty_and_zero_matrices() {
        let (dec, null) = null_space(Mat::<f64>::zeros(0, 4).as_ref(), DEFAULT_RTOL).unwrap();
        assert_eq!((dec.rank, null.ncols()), (0, 4));
        let (dec, null) = null_space(Mat::<f64>::zeros(2, 2).as_ref(), DEFAULT_RTOL).unwrap();
        assert_eq!((dec.rank, null.ncols(), dec.ambiguous), (0, 2, false));
    }

    #[test]
    fn rejects_bad_rtol() {
        assert!(RankDecision::from_singular_values(vec![1.0], 1, 1, 0.0).is_err());
        assert!(RankDecision::from_singular_values(vec![1.0], 1, 1, f64::NAN).is_err());
    }
}
