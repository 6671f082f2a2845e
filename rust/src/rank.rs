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

/// How an [`InertiaDecision`] counted singular values.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CountRoute {
    /// Inertia of G - s^2 I for the Gram matrix G = B^T B (symmetric PSD; its LDL^T needs no
    /// pivoting and stays accurate down to s^2 ~ 1e-14 lambda_max).
    Gram,
    /// Inertia of J(B) - s I for the Jordan-Wielandt matrix J(B) = [[0, B^T], [B, 0]]
    /// (eigenvalues +-sigma_i and |rows - cols| zeros; B is never squared).
    JordanWielandt,
}

/// Rank of a sparse matrix B (rows x cols) from *counts* of its singular values below two
/// shifts, the sparse analogue of [`RankDecision`]: the cut is `tolerance = rtol * sigma_max`
/// and the window [tolerance / window, tolerance * window] plays the role of the dense path's
/// ambiguity window (factor [`AMBIGUITY_FACTOR`] there).
/// - equal counts at the window ends: no singular value in [lower_shift, upper_shift), the rank
///   is unambiguous;
/// - different counts: `below_upper - below_lower` singular values are near the cut: `ambiguous`,
///   and the rank comes from a third count at the cut itself (`below_cut`);
/// - every count comes from a symmetric factorization whose backward error is estimated; a count
///   is trusted only when that error is at most a tenth of the factorization's shift (then it is
///   the exact count at a shift within 10% of the nominal one, by Weyl's inequality). One
///   untrusted count makes the decision `ambiguous` with `certified = false`.
#[derive(Debug, Clone, PartialEq)]
pub struct InertiaDecision {
    pub route: CountRoute,
    pub rows: usize,
    pub cols: usize,
    /// Lanczos estimate of the largest singular value (a lower bound, within ~1e-4 relative).
    pub sigma_max: f64,
    pub rank: usize,
    pub rtol: f64,
    pub window: f64,
    pub tolerance: f64,
    /// Window ends actually used, in singular-value units (moved by a few percent when a
    /// factorization broke down or was not accurate enough).
    pub lower_shift: f64,
    pub upper_shift: f64,
    /// #{sigma_i < lower_shift} and #{sigma_i < upper_shift} among the min(rows, cols) singular values.
    pub below_lower: usize,
    pub below_upper: usize,
    /// #{sigma_i < tolerance}, counted only when the window counts differ.
    pub below_cut: Option<usize>,
    /// Estimated backward error / shift of each factorization (lower, upper, then cut if counted).
    pub backward_error_ratios: Vec<f64>,
    pub certified: bool,
    pub ambiguous: bool,
}

impl InertiaDecision {
    #[allow(clippy::too_many_arguments)]
    pub fn from_counts(
        route: CountRoute,
        (rows, cols): (usize, usize),
        sigma_max: f64,
        (rtol, window): (f64, f64),
        shifts: (f64, f64),
        below: (usize, usize),
        below_cut: Option<usize>,
        backward_error_ratios: Vec<f64>,
        certified: bool,
    ) -> Result<Self> {
        if !(rtol.is_finite() && rtol > 0.0 && rtol < 1.0) {
            return Err(BearingError::invalid(format!("rtol must be in (0, 1); got {rtol}")));
        }
        if !(window.is_finite() && window > 1.0) {
            return Err(BearingError::invalid(format!("window must be a finite factor > 1; got {window}")));
        }
        let k = rows.min(cols);
        let (below_lower, below_upper) = below;
        if below_lower > below_upper || below_upper > k || below_cut.is_some_and(|c| c < below_lower || c > below_upper) {
            return Err(BearingError::numerical(format!(
                "inconsistent singular value counts (need {below_lower} <= {below_cut:?} <= {below_upper} <= {k}): \
                 the factorizations are not accurate enough"
            )));
        }
        let small = if below_lower == below_upper {
            below_lower
        } else {
            below_cut.ok_or_else(|| BearingError::numerical("window counts differ but no count at the cut was made"))?
        };
        Ok(InertiaDecision {
            route,
            rows,
            cols,
            sigma_max,
            rank: k - small,
            rtol,
            window,
            tolerance: rtol * sigma_max,
            lower_shift: shifts.0,
            upper_shift: shifts.1,
            below_lower,
            below_upper,
            below_cut,
            backward_error_ratios,
            certified,
            ambiguous: below_lower != below_upper || !certified,
        })
    }

    /// A zero matrix (sigma_max = 0): rank 0, nothing near a cut; the counts are all
    /// min(rows, cols) singular values (exactly 0) and the shifts 0.
    pub fn zero(route: CountRoute, rows: usize, cols: usize, rtol: f64, window: f64) -> Result<Self> {
        let k = rows.min(cols);
        Self::from_counts(route, (rows, cols), 0.0, (rtol, window), (0.0, 0.0), (k, k), None, vec![], true)
    }

    pub fn nullity(&self) -> usize {
        self.cols - self.rank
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
    fn inertia_decision_from_counts() {
        let jw = CountRoute::JordanWielandt;
        let policy = (1e-6, 10.0);
        // 5 x 3 matrix, window counts equal: rank 3 - 1, unambiguous.
        let d = InertiaDecision::from_counts(jw, (5, 3), 2.0, policy, (2e-7, 2e-5), (1, 1), None, vec![0.0; 2], true).unwrap();
        assert_eq!((d.rank, d.nullity(), d.ambiguous), (2, 1, false));
        assert!((d.tolerance - 2e-6).abs() < 1e-20);
        // Wide 2 x 4: two structural null vectors on top of the counted one.
        let d = InertiaDecision::from_counts(jw, (2, 4), 1.0, policy, (1e-7, 1e-5), (1, 1), None, vec![], true).unwrap();
        assert_eq!((d.rank, d.nullity()), (1, 3));
        // Counts differ: ambiguous, rank from the cut count.
        let d = InertiaDecision::from_counts(jw, (4, 4), 1.0, policy, (1e-7, 1e-5), (1, 2), Some(2), vec![], true).unwrap();
        assert_eq!((d.rank, d.ambiguous), (2, true));
        // Uncertified counts are ambiguous even when equal.
        let d = InertiaDecision::from_counts(jw, (4, 4), 1.0, policy, (1e-7, 1e-5), (0, 0), None, vec![], false).unwrap();
        assert!(d.ambiguous);
        // Non-monotone counts are a numerical error, not a rank.
        assert!(InertiaDecision::from_counts(jw, (4, 4), 1.0, policy, (1e-7, 1e-5), (2, 1), None, vec![], true).is_err());
        assert!(InertiaDecision::from_counts(jw, (4, 4), 1.0, policy, (1e-7, 1e-5), (1, 2), None, vec![], true).is_err());
        assert!(InertiaDecision::from_counts(jw, (4, 4), 1.0, (1e-6, 1.0), (1e-7, 1e-5), (0, 0), None, vec![], true).is_err());
        let z = InertiaDecision::zero(CountRoute::Gram, 3, 6, 1e-6, 10.0).unwrap();
        assert_eq!((z.rank, z.nullity(), z.ambiguous), (0, 6, false));
    }

    #[test]
    fn rejects_bad_rtol() {
        assert!(RankDecision::from_singular_values(vec![1.0], 1, 1, 0.0).is_err());
        assert!(RankDecision::from_singular_values(vec![1.0], 1, 1, f64::NAN).is_err());
    }
}
