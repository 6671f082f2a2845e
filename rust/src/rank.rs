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
    /// A-posteriori bound on |sigma_i(A) - computed sigma_i| from the residuals of the computed
    /// singular vectors (None when not verified, e.g. for decisions built from given values).
    pub error_bound: Option<f64>,
    /// How the rank was decided when it was not simply the count above the cut (e.g. "rank L_B
    /// = rank R_B (undirected)"), or why the decision is ambiguous beyond the window rule.
    pub note: Option<String>,
}

impl RankDecision {
    pub fn from_singular_values(
        singular_values: Vec<f64>,
        rows: usize,
        cols: usize,
        rtol: f64,
    ) -> Result<Self> {
        if !(rtol.is_finite() && rtol > 0.0 && rtol < 1.0) {
            return Err(BearingError::parameter(format!(
                "rtol must be in (0, 1); got {rtol}"
            )));
        }
        if singular_values.iter().any(|s| !s.is_finite()) {
            return Err(BearingError::numerical(
                "the SVD returned non-finite singular values",
            ));
        }
        let sigma_max = singular_values.first().copied().unwrap_or(0.0);
        let tolerance = rtol * sigma_max;
        let rank = singular_values
            .iter()
            .take_while(|&&s| s > tolerance)
            .count();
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
            error_bound: None,
            note: None,
        })
    }

    /// The evidence of `singular_values` with the rank fixed by theory rather than by the cut
    /// (e.g. rank L_B = rank R_B for undirected formations): the cut is placed below the
    /// `rank`-th value; `ambiguous` is left to the caller.
    pub fn with_rank(
        singular_values: Vec<f64>,
        rows: usize,
        cols: usize,
        rtol: f64,
        rank: usize,
        note: String,
    ) -> Result<Self> {
        let mut d = Self::from_singular_values(singular_values, rows, cols, rtol)?;
        let rank = rank.min(rows.min(cols));
        d.rank = rank;
        d.smallest_kept = rank.checked_sub(1).map(|k| d.singular_values[k]);
        d.largest_dropped = match d.singular_values.get(rank) {
            Some(&s) => Some(s),
            None if cols > rank => Some(0.0),
            None => None,
        };
        d.gap = match (d.smallest_kept, d.largest_dropped) {
            (Some(k), Some(x)) if x > 0.0 => k / x,
            _ => f64::INFINITY,
        };
        d.ambiguous = false;
        d.note = Some(note);
        Ok(d)
    }

    pub fn nullity(&self) -> usize {
        self.cols - self.rank
    }

    /// The decision for `factor` times the matrix (the SVD was made on a scaled copy): every
    /// singular-value quantity multiplied by `factor`, same rank, gap and ambiguity.
    pub fn rescaled(mut self, factor: f64) -> Self {
        self.singular_values.iter_mut().for_each(|s| *s *= factor);
        self.tolerance *= factor;
        self.smallest_kept = self.smallest_kept.map(|s| s * factor);
        self.largest_dropped = self.largest_dropped.map(|s| s * factor);
        self.error_bound = self.error_bound.map(|s| s * factor);
        self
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
    /// Inertia of B - s I for a symmetric positive semidefinite B (its singular values are its
    /// eigenvalues; used for the follower block L_ff of undirected formations).
    Symmetric,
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
///   untrusted count the decision rests on makes it `ambiguous` with `certified = false`.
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
    /// factorization broke down or was not accurate enough; the upper end moved up to the first
    /// certified count above it when the count at the window's upper end was not certified).
    pub lower_shift: f64,
    pub upper_shift: f64,
    /// True when the count at the window's nominal upper end tolerance * window was not
    /// certified and the first certified count above it bounds the window instead (its shift is
    /// `upper_shift`; the uncertified attempts are in `backward_error_ratios`).
    pub upper_moved: bool,
    /// #{sigma_i < lower_shift} and #{sigma_i < upper_shift} among the min(rows, cols) singular values.
    pub below_lower: usize,
    pub below_upper: usize,
    /// #{sigma_i < tolerance}, counted only when the window counts differ.
    pub below_cut: Option<usize>,
    /// Estimated backward error / shift of each factorization in the order made (lower, upper,
    /// then cut if counted; uncertified attempts before a certified count at a larger shift
    /// are listed too).
    pub backward_error_ratios: Vec<f64>,
    pub certified: bool,
    pub ambiguous: bool,
    /// Singular values known to be zero to rounding without counting (exact null vectors such
    /// as the trivial motions); used when the window's lower end cannot be resolved.
    pub known_null: usize,
    /// The smallest shift (singular-value units) whose count was certified, when the window's
    /// lower end tolerance / window could not be: the counts cannot resolve singular values
    /// below it. None when the window itself was resolved. (Large factorizations start their
    /// search at a predicted resolution, not at the lower end: then it is the smallest shift
    /// certified from there.)
    pub resolution: Option<f64>,
    /// How the decision was reached when not from the two window counts, or why it is ambiguous.
    pub note: Option<String>,
    /// When the counts left singular values below `resolution` unplaced: their certified
    /// approximations (Rayleigh-Ritz with B, `small_singular`), ascending; else empty.
    pub refined_singular_values: Vec<f64>,
    /// When refined: the refined singular values below the window are all at most this
    /// (Courant-Fischer with the matrix itself).
    pub refined_upper_bound: Option<f64>,
    /// When refined: each refined value above the window has its own singular value within
    /// this distance (Kahan's theorem on J(B)); None when all were below.
    pub refined_distance_bound: Option<f64>,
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
            return Err(BearingError::parameter(format!(
                "rtol must be in (0, 1); got {rtol}"
            )));
        }
        if !(window.is_finite() && window > 1.0) {
            return Err(BearingError::parameter(format!(
                "window must be a finite factor > 1; got {window}"
            )));
        }
        let k = rows.min(cols);
        let (below_lower, below_upper) = below;
        if below_lower > below_upper
            || below_upper > k
            || below_cut.is_some_and(|c| c < below_lower || c > below_upper)
        {
            return Err(BearingError::numerical(format!(
                "inconsistent singular value counts (need {below_lower} <= {below_cut:?} <= {below_upper} <= {k}): \
                 the factorizations are not accurate enough"
            )));
        }
        let small = if below_lower == below_upper {
            below_lower
        } else {
            below_cut.ok_or_else(|| {
                BearingError::numerical("window counts differ but no count at the cut was made")
            })?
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
            upper_moved: false,
            below_lower,
            below_upper,
            below_cut,
            backward_error_ratios,
            certified,
            ambiguous: below_lower != below_upper || !certified,
            known_null: 0,
            resolution: None,
            note: None,
            refined_singular_values: Vec::new(),
            refined_upper_bound: None,
            refined_distance_bound: None,
        })
    }

    /// Multiplies every singular-value quantity by `factor` (the counts were made on a scaled
    /// copy of the matrix; same relative cut, same counts).
    pub fn rescaled(mut self, factor: f64) -> Self {
        self.sigma_max *= factor;
        self.tolerance *= factor;
        self.lower_shift *= factor;
        self.upper_shift *= factor;
        self.resolution = self.resolution.map(|r| r * factor);
        self.refined_singular_values
            .iter_mut()
            .for_each(|s| *s *= factor);
        self.refined_upper_bound = self.refined_upper_bound.map(|r| r * factor);
        self.refined_distance_bound = self.refined_distance_bound.map(|r| r * factor);
        self
    }

    /// A zero matrix (sigma_max = 0): rank 0, nothing near a cut; the counts are all
    /// min(rows, cols) singular values (exactly 0) and the shifts 0.
    pub fn zero(
        route: CountRoute,
        rows: usize,
        cols: usize,
        rtol: f64,
        window: f64,
    ) -> Result<Self> {
        let k = rows.min(cols);
        Self::from_counts(
            route,
            (rows, cols),
            0.0,
            (rtol, window),
            (0.0, 0.0),
            (k, k),
            None,
            vec![],
            true,
        )
    }

    pub fn nullity(&self) -> usize {
        self.cols - self.rank
    }
}

/// Rank decision and an orthonormal basis (cols x nullity) of the right null space of `a`, from
/// an SVD whose result is verified a posteriori ([`verified_svd`]).
pub fn null_space(a: MatRef<'_, f64>, rtol: f64) -> Result<(RankDecision, Mat<f64>)> {
    let (decision, basis, _) = null_space_with_svd(a, rtol)?;
    Ok((decision, basis))
}

/// [`null_space`] that also returns the verified SVD it was decided from (None for an empty
/// matrix): the persistence test needs the range of R_B (its left singular vectors).
pub fn null_space_with_svd(
    a: MatRef<'_, f64>,
    rtol: f64,
) -> Result<(RankDecision, Mat<f64>, Option<VerifiedSvd>)> {
    null_space_of(a.nrows(), a.ncols(), rtol, || verified_svd(a))
}

/// [`null_space_with_svd`] of a matrix the caller no longer needs: moved to the interruptible
/// decomposition (`crate::offload`) instead of copied.
pub fn null_space_with_svd_owned(
    a: Mat<f64>,
    rtol: f64,
) -> Result<(RankDecision, Mat<f64>, Option<VerifiedSvd>)> {
    let (rows, cols) = (a.nrows(), a.ncols());
    null_space_of(rows, cols, rtol, move || verified_svd_owned(a))
}

fn null_space_of(
    rows: usize,
    cols: usize,
    rtol: f64,
    svd: impl FnOnce() -> Result<VerifiedSvd>,
) -> Result<(RankDecision, Mat<f64>, Option<VerifiedSvd>)> {
    if rows == 0 || cols == 0 {
        let decision = RankDecision::from_singular_values(vec![], rows, cols, rtol)?;
        return Ok((decision, Mat::identity(cols, cols), None));
    }
    let svd = svd()?;
    let mut decision =
        RankDecision::from_singular_values(svd.singular_values.clone(), rows, cols, rtol)?;
    decision.error_bound = Some(svd.error_bound);
    // A singular value whose error interval reaches into the ambiguity window around the cut
    // could lie on either side of it: the verdict is not trustworthy at this tolerance.
    let (low, high) = (
        decision.tolerance / AMBIGUITY_FACTOR,
        decision.tolerance * AMBIGUITY_FACTOR,
    );
    let reaches = |s: f64| s - svd.error_bound < high && s + svd.error_bound > low;
    if decision.tolerance > 0.0
        && decision.singular_values.iter().any(|&s| reaches(s))
        && !decision.ambiguous
    {
        decision.ambiguous = true;
        decision.note = Some(format!(
            "the SVD's a-posteriori error bound {:.3e} reaches the ambiguity window [{low:.3e}, {high:.3e}] around the cut{}",
            svd.error_bound,
            svd.note.as_deref().map(|n| format!(" ({n})")).unwrap_or_default()
        ));
    } else if let Some(n) = &svd.note {
        decision.note = Some(n.clone());
    }
    let basis = Mat::from_fn(cols, cols - decision.rank, |r, c| {
        svd.v[(r, decision.rank + c)]
    });
    Ok((decision, basis, Some(svd)))
}

/// Singular values (nonincreasing, min(rows, cols) of them) and the full right singular basis V,
/// with an a-posteriori bound on the singular values' errors.
pub struct VerifiedSvd {
    pub singular_values: Vec<f64>,
    pub v: Mat<f64>,
    /// The left singular vectors (rows x min(rows, cols)), same order as `singular_values`.
    pub u: Mat<f64>,
    /// |sigma_i(A) - singular_values[i]| <= error_bound for every i (to first order in the
    /// orthogonality defects): ||A V - U S||_F + sigma_max (||U^T U - I||_F + ||V^T V - I||_F).
    pub error_bound: f64,
    /// Which decomposition was kept when the first one failed its check.
    pub note: Option<String>,
}

/// A singular value decomposition is accepted when its error bound is at most this many
/// eps * sigma_max * sqrt(max(rows, cols)) (a backward-stable SVD has O(eps sigma_max)).
const SVD_ACCEPT_FACTOR: f64 = 1e3;

/// faer's SVD (full V), checked a posteriori: the residual A V - U S of *every* computed
/// singular triplet and the orthogonality of U and V give a rigorous (first-order) bound on the
/// errors of all singular values, so a wrong decomposition cannot pass unnoticed. faer 0.24
/// returns wrong triplets for some matrices (e.g. R_B of 4 agents in R^150: a singular value
/// reported as 5.7e-5 sigma_max whose true value is 1e-16, see tests); then the SVD is redone
/// on A^T (V and U swap roles), and if that fails too, by the eigen-decomposition of the Gram
/// matrix A^T A refined by one SVD of A V (its error bound is checked the same way); the
/// decomposition with the smallest bound is kept.
///
/// Interruptible (`crate::offload`): a Ctrl-C during one of faer's SVDs returns within ~0.1 s;
/// the abandoned decomposition stops at its next checkpoint (between the candidates).
pub fn verified_svd(a: MatRef<'_, f64>) -> Result<VerifiedSvd> {
    let flops = crate::offload::svd_flops(a.nrows(), a.ncols());
    crate::offload::dense(flops, a, verified_svd_inline)
}

/// [`verified_svd`] of a matrix the caller gives away (no copy when offloaded).
pub fn verified_svd_owned(a: Mat<f64>) -> Result<VerifiedSvd> {
    let flops = crate::offload::svd_flops(a.nrows(), a.ncols());
    crate::offload::run(flops, a, |a| verified_svd_inline(a.as_ref()))
}

fn verified_svd_inline(a: MatRef<'_, f64>) -> Result<VerifiedSvd> {
    let (rows, cols) = (a.nrows(), a.ncols());
    let acceptable =
        |smax: f64| SVD_ACCEPT_FACTOR * f64::EPSILON * smax * (rows.max(cols) as f64).sqrt();
    crate::interrupt::check()?; // also stops an abandoned (offloaded) run early
    let first = svd_of(a)?;
    crate::interrupt::check()?;
    if first.error_bound <= acceptable(first.singular_values.first().copied().unwrap_or(0.0)) {
        return Ok(first);
    }
    let mut candidates = vec![first];
    crate::interrupt::check()?;
    if let Ok(t) = svd_of_transpose(a) {
        let ok = t.error_bound <= acceptable(t.singular_values.first().copied().unwrap_or(0.0));
        candidates.push(t);
        if !ok {
            crate::interrupt::check()?;
            if let Ok(g) = svd_by_gram_refinement(a) {
                candidates.push(g);
            }
        }
    }
    let first_bound = candidates[0].error_bound;
    let (best, _) = candidates
        .into_iter()
        .enumerate()
        .min_by(|x, y| x.1.error_bound.total_cmp(&y.1.error_bound))
        .map(|(i, c)| (c, i))
        .expect("at least one candidate");
    let mut best = best;
    let what = best.note.take().unwrap_or_else(|| "faer's SVD of A".into());
    best.note = Some(format!(
        "faer's SVD of A failed its a-posteriori check (error bound {first_bound:.3e}); kept: {what} (error bound {:.3e})",
        best.error_bound
    ));
    Ok(best)
}

fn frobenius(m: MatRef<'_, f64>) -> f64 {
    m.norm_l2()
}

/// ||Q^T Q - I||_F for a matrix with orthonormal columns in exact arithmetic.
fn orthogonality_defect(q: MatRef<'_, f64>) -> f64 {
    let mut g = q.transpose() * q;
    for i in 0..g.nrows() {
        g[(i, i)] -= 1.0;
    }
    frobenius(g.as_ref())
}

/// Error bound of (U, S, V) as an SVD of A: A V - [U S, 0] and the orthogonality defects.
fn triplet_error_bound(
    a: MatRef<'_, f64>,
    u: MatRef<'_, f64>,
    s: &[f64],
    v: MatRef<'_, f64>,
) -> f64 {
    let mut residual = a * v;
    for (j, &sj) in s.iter().enumerate() {
        for r in 0..residual.nrows() {
            residual[(r, j)] -= u[(r, j)] * sj;
        }
    }
    let smax = s.first().copied().unwrap_or(0.0);
    let bound =
        frobenius(residual.as_ref()) + smax * (orthogonality_defect(u) + orthogonality_defect(v));
    if bound.is_finite() {
        bound
    } else {
        f64::INFINITY
    }
}

fn svd_failed(e: impl std::fmt::Debug) -> BearingError {
    BearingError::numerical(format!("SVD did not converge: {e:?}"))
}

fn svd_of(a: MatRef<'_, f64>) -> Result<VerifiedSvd> {
    let (rows, cols) = (a.nrows(), a.ncols());
    let k = rows.min(cols);
    // A tall (or square) matrix's thin SVD already has the full V; a wide one needs the full SVD.
    let svd = if rows >= cols { a.thin_svd() } else { a.svd() }.map_err(svd_failed)?;
    let s: Vec<f64> = svd.S().column_vector().iter().copied().collect();
    if s.iter().any(|x| !x.is_finite()) {
        return Err(BearingError::numerical(
            "the SVD returned non-finite singular values",
        ));
    }
    let u = svd.U().subcols(0, k).to_owned();
    let v = svd.V().to_owned();
    let error_bound = triplet_error_bound(a, u.as_ref(), &s, v.as_ref());
    Ok(VerifiedSvd {
        singular_values: s,
        v,
        u,
        error_bound,
        note: None,
    })
}

/// The SVD of A^T: A = (V' S U'^T) with A^T = U' S V'^T; the right basis of A is U' (full).
fn svd_of_transpose(a: MatRef<'_, f64>) -> Result<VerifiedSvd> {
    let (rows, cols) = (a.nrows(), a.ncols());
    let k = rows.min(cols);
    let at = a.transpose().to_owned();
    // A^T is cols x rows; its full left basis (cols x cols) is A's right basis.
    let svd = at.svd().map_err(svd_failed)?;
    let s: Vec<f64> = svd.S().column_vector().iter().copied().collect();
    if s.iter().any(|x| !x.is_finite()) {
        return Err(BearingError::numerical(
            "the SVD returned non-finite singular values",
        ));
    }
    let v = svd.U().to_owned();
    let u = svd.V().subcols(0, k).to_owned();
    let error_bound = triplet_error_bound(a, u.as_ref(), &s, v.as_ref());
    Ok(VerifiedSvd {
        singular_values: s,
        v,
        u,
        error_bound,
        note: Some("faer's SVD of A^T".into()),
    })
}

/// V from the symmetric eigen-decomposition of A^T A (an orthonormal basis whatever its
/// accuracy), then the SVD of the rows x cols matrix A V = U S W^T gives A = U S (V W)^T: the
/// singular values are those of A V, whose columns are nearly orthogonal already.
fn svd_by_gram_refinement(a: MatRef<'_, f64>) -> Result<VerifiedSvd> {
    let (rows, cols) = (a.nrows(), a.ncols());
    let k = rows.min(cols);
    let gram = a.transpose() * a;
    let evd = gram
        .self_adjoint_eigen(faer::Side::Lower)
        .map_err(|e| BearingError::numerical(format!("eigen-decomposition failed: {e:?}")))?;
    // Descending eigenvalues first.
    let q = Mat::from_fn(cols, cols, |r, c| evd.U()[(r, cols - 1 - c)]);
    let aq = a * &q;
    let svd = if rows >= cols {
        aq.thin_svd()
    } else {
        aq.svd()
    }
    .map_err(svd_failed)?;
    let s: Vec<f64> = svd.S().column_vector().iter().copied().collect();
    if s.iter().any(|x| !x.is_finite()) {
        return Err(BearingError::numerical(
            "the SVD returned non-finite singular values",
        ));
    }
    let v = q.as_ref() * svd.V();
    let u = svd.U().subcols(0, k).to_owned();
    let error_bound = triplet_error_bound(a, u.as_ref(), &s, v.as_ref());
    Ok(VerifiedSvd {
        singular_values: s,
        v,
        u,
        error_bound,
        note: Some("SVD of A Q, Q from the eigenvectors of A^T A".into()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rank_of_known_matrix_and_null_vector() {
        // rows (1, 2, 3) and (2, 4, 6) and (1, 0, 1): rank 2, null space spanned by (1, 1, -1).
        let a = Mat::from_fn(3, 3, |r, c| {
            [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [1.0, 0.0, 1.0]][r][c]
        });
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
        let dec =
            RankDecision::from_singular_values(vec![1.0, 1e-9, 1e-16], 3, 3, DEFAULT_RTOL).unwrap();
        assert_eq!(dec.rank, 2);
        assert!(dec.ambiguous, "1e-9 is within 100x of the 1e-10 cut");
        let dec =
            RankDecision::from_singular_values(vec![1.0, 1e-6, 1e-16], 3, 3, DEFAULT_RTOL).unwrap();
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
        let d = InertiaDecision::from_counts(
            jw,
            (5, 3),
            2.0,
            policy,
            (2e-7, 2e-5),
            (1, 1),
            None,
            vec![0.0; 2],
            true,
        )
        .unwrap();
        assert_eq!((d.rank, d.nullity(), d.ambiguous), (2, 1, false));
        assert!((d.tolerance - 2e-6).abs() < 1e-20);
        // Wide 2 x 4: two structural null vectors on top of the counted one.
        let d = InertiaDecision::from_counts(
            jw,
            (2, 4),
            1.0,
            policy,
            (1e-7, 1e-5),
            (1, 1),
            None,
            vec![],
            true,
        )
        .unwrap();
        assert_eq!((d.rank, d.nullity()), (1, 3));
        // Counts differ: ambiguous, rank from the cut count.
        let d = InertiaDecision::from_counts(
            jw,
            (4, 4),
            1.0,
            policy,
            (1e-7, 1e-5),
            (1, 2),
            Some(2),
            vec![],
            true,
        )
        .unwrap();
        assert_eq!((d.rank, d.ambiguous), (2, true));
        // Uncertified counts are ambiguous even when equal.
        let d = InertiaDecision::from_counts(
            jw,
            (4, 4),
            1.0,
            policy,
            (1e-7, 1e-5),
            (0, 0),
            None,
            vec![],
            false,
        )
        .unwrap();
        assert!(d.ambiguous);
        // Non-monotone counts are a numerical error, not a rank.
        assert!(InertiaDecision::from_counts(
            jw,
            (4, 4),
            1.0,
            policy,
            (1e-7, 1e-5),
            (2, 1),
            None,
            vec![],
            true
        )
        .is_err());
        assert!(InertiaDecision::from_counts(
            jw,
            (4, 4),
            1.0,
            policy,
            (1e-7, 1e-5),
            (1, 2),
            None,
            vec![],
            true
        )
        .is_err());
        assert!(InertiaDecision::from_counts(
            jw,
            (4, 4),
            1.0,
            (1e-6, 1.0),
            (1e-7, 1e-5),
            (0, 0),
            None,
            vec![],
            true
        )
        .is_err());
        let z = InertiaDecision::zero(CountRoute::Gram, 3, 6, 1e-6, 10.0).unwrap();
        assert_eq!((z.rank, z.nullity(), z.ambiguous), (0, 6, false));
    }

    #[test]
    fn rejects_bad_rtol() {
        assert!(RankDecision::from_singular_values(vec![1.0], 1, 1, 0.0).is_err());
        assert!(RankDecision::from_singular_values(vec![1.0], 1, 1, f64::NAN).is_err());
    }
}

/// Upstream reproducer and scan of faer's SVD failure (run with
/// `cargo test --no-default-features --lib faer_svd_scan -- --ignored --nocapture` after writing
/// positions with numpy: `np.savetxt("/tmp/r{d}.txt", np.random.default_rng(1).normal(size=(4, d)).ravel())`).
#[cfg(test)]
mod faer_reproducer {
    use crate::assembly::rigidity_matrix;
    use crate::formation::Formation;
    use faer::Mat;

    #[test]
    #[ignore]
    fn faer_svd_scan() {
        for d in [20usize, 50, 100, 150, 200] {
            let Ok(text) = std::fs::read_to_string(format!("/tmp/r{d}.txt")) else {
                continue;
            };
            let p: Vec<f64> = text
                .split_whitespace()
                .map(|t| t.parse().unwrap())
                .collect();
            let f = Formation::new(p, d, &[0, 1, 1, 2, 2, 0, 3, 0]).unwrap();
            let a: Mat<f64> = rigidity_matrix(&f).to_mat();
            for (label, m) in [
                ("R_B", a.clone()),
                ("c R_B", {
                    let c = f
                        .edge_lengths()
                        .iter()
                        .cloned()
                        .fold(f64::INFINITY, f64::min);
                    Mat::from_fn(a.nrows(), a.ncols(), |r, k| a[(r, k)] * c)
                }),
            ] {
                let svd = m.thin_svd().unwrap();
                let s: Vec<f64> = svd.S().column_vector().iter().copied().collect();
                let rank = s.iter().filter(|&&x| x > 1e-10 * s[0]).count();
                let v = svd.V();
                let av = &m * v;
                // true rank 3d - 2 (numpy: 448 at d = 150): index 3d - 2 is the first dropped value
                let true_rank = 3 * d - 2;
                let idx = true_rank;
                let res: f64 = (0..m.nrows())
                    .map(|r| av[(r, idx)].powi(2))
                    .sum::<f64>()
                    .sqrt();
                let checked = super::verified_svd(m.as_ref()).unwrap();
                let checked_rank = checked
                    .singular_values
                    .iter()
                    .filter(|&&x| x > 1e-10 * s[0])
                    .count();
                println!(
                    "    verified_svd: rank {checked_rank}, error bound / s0 {:.2e}, {:?}",
                    checked.error_bound / s[0],
                    checked.note
                );
                println!(
                    "d = {d:4} {label:6}: faer rank {rank} (true {true_rank}), s[{idx}]/s0 = {:.3e}, ||A v_{idx}||/s0 = {:.3e}",
                    s[idx] / s[0],
                    res / s[0]
                );
            }
        }
    }
}
