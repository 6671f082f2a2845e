//! Rigidity and persistence verdicts without any dense dn x dn matrix (for n up to ~10^5 in R^3).
//!
//! Both verdicts are nullities (Theorem 2: rigid iff rank R_B = dn - d - 1; Definition 3 with
//! Theorem 3: persistent iff rank L_B = rank R_B), decided from *counts* of singular values below
//! the two ends of an ambiguity window around the cut rtol * sigma_max
//! (`rank::InertiaDecision`), each count read off the inertia of a sparse symmetric LBL^T
//! factorization (Sylvester's law of inertia, `inertia::InertiaCounter`). Counts are not limited in
//! size: thousands of extra null vectors are counted like one. No eigenvector is computed.
//!
//! - Rigidity: M = R~^T R~ = H̄^T diag(P_k) H̄ (R~ = diag(|e_k|) R_B, the Gram of a *rectangular*
//!   matrix, symmetric PSD) has Null(M) = Null(R_B) and eigenvalues sigma_i(R~)^2; the number of
//!   singular values of R~ below s is the number of eigenvalues of M below s^2, from the LDL^T of
//!   M - s^2 I. That factorization needs no pivoting (measured element growth of L ~ 4 at every
//!   shift); its backward error is ~1e-15 lambda_max at n = 1e4 and grows with n, so the
//!   default lower shift s^2 = 1e-14 lambda_max is at the edge of certification there.
//! - Persistence: L_B is square and non-symmetric and is never squared. Its singular values are
//!   the positive eigenvalues of the Jordan-Wielandt matrix J(L_B) = [[0, L_B^T], [L_B, 0]];
//!   #{sigma_i(L_B) < s} = #{eig J < s} - dn, from the LBL^T of J - s I.
//!
//! Accuracy, measured and enforced: faer's sparse LBL^T pivots only inside a supernode, so on
//! J - s I it must accept 1 x 1 pivots of size ~s with O(1) entries beside them; the element growth
//! is ~sigma_max / s and the backward error ~ eps (sigma_max / s) sigma_max. Each count is
//! therefore accepted only when its estimated backward error is below a tenth of its shift; on
//! kNN digraphs this holds for s >= ~1e-7 sigma_max. Hence the defaults: cut
//! `SPARSE_DEFAULT_RTOL` = 1e-6 on singular values of each matrix relative to its sigma_max, window
//! factor `SPARSE_DEFAULT_WINDOW` = 10 (shifts 1e-7 and 1e-5 sigma_max), for R~ and L_B alike.
//! The dense path cuts at 1e-10 with a window of 100, and resolves singular values the sparse path
//! cannot: where a singular value lies in [1e-7, 1e-5] sigma_max (kNN digraphs do have L_B
//! singular values down to ~1e-7), the sparse verdict says "ambiguous" and reports both counts.
//! The singular values are those of R~ (not R_B = diag(1/|e_k|) R~: same null space, different
//! values) and of L_B (the dense path's matrix).
//!
//! The bearing rigidity eigenvalue lambda_{d+2}(M) / lambda_max(M), reported for rigid formations,
//! comes from shift-invert block Lanczos on a sparse Cholesky of M + tau I with the trivial motions
//! span{1 ⊗ I_d, p} deflated: the nullity is then known to be d + 1, so only a few eigenvalues are
//! needed.

use crate::analysis::{
    is_undirected, rank_contradictions, trivial_motions, Analysis, AnalyzeOptions, Decision,
    Method, SparseDetails, UNDIRECTED_NOTE,
};
use crate::assembly::{bearing_laplacian, rigidity_matrix, Csr};
use crate::error::{BearingError, Result};
use crate::formation::Formation;
use crate::inertia::{group_positions, InertiaCounter, RelabelledSymmetric, SymmetricLower};
use crate::kernels::projection_into;
use crate::ordering::{metis_nested_dissection, nested_dissection, AgentGraph};
use crate::rank::{CountRoute, InertiaDecision, AMBIGUITY_FACTOR};
use crate::reductions::dot;
use crate::small_singular::{smallest_right_singular, SmallSingular, MAX_REFINED};
use crate::sparse_llt::CheckedLlt;
use faer::sparse::SymbolicSparseColMatRef;
use faer::{Mat, Side};
use rayon::prelude::*;

/// Default relative cut on singular values: the dense path's (one meaning of rtol everywhere).
pub const SPARSE_DEFAULT_RTOL: f64 = crate::rank::DEFAULT_RTOL;
/// Default ambiguity window factor: the dense path's [`AMBIGUITY_FACTOR`].
pub const SPARSE_DEFAULT_WINDOW: f64 = AMBIGUITY_FACTOR;
/// Smallest relative shift the counts typically certify directly on kNN formations; below it
/// decisions rest on the known null vectors (see `SingularValueCounter::decide`).
pub const SPARSE_MIN_RTOL: f64 = 1e-7;
/// A count is certified when its estimated backward error is at most this fraction of its shift.
pub const CERTIFY_FRACTION: f64 = 0.1;
/// Above this backward error / shift ratio a count is not retried at a nearby shift.
const RETRY_FRACTION: f64 = 1.25 * CERTIFY_FRACTION;
/// Lanczos steps for sigma_max and lambda_max.
const LANCZOS_STEPS: usize = 60;
/// Unknowns from which the Lanczos estimates run on a spatially local relabelling (vectors of
/// 1 MiB and more, the size of a core's L2 cache here).
const RELABEL_MIN_DIM: usize = 1 << 17;
/// Smallest eigenvalues of M reported beyond the trivial ones.
const REPORTED_KEPT: usize = 3;
/// Shift of the Cholesky of M + tau I, relative to lambda_max(M).
const CHOLESKY_SHIFT: f64 = 1e-10;
/// Relative cut for the local rank of D_i = sum_{k in out(i)} P_k (collinear out-bearings).
const LOCAL_RTOL: f64 = 1e-10;

/// Lower triangle of J(B) = [[0, B^T], [B, 0]]: unknowns (x (cols), y (rows)), B at (cols + r, c).
///
/// Built by a counting sort of B's nonzero entries by column (B^T in CSC), O(nnz): column c < cols
/// holds its diagonal (an explicit zero) and then the rows cols + r of B's column c, increasing
/// (repeated entries of B summed); the columns of y hold only their diagonal.
pub fn jordan_wielandt(b: &Csr) -> Result<SymmetricLower> {
    let (rows, cols) = (b.nrows, b.ncols);
    let dim = rows + cols;
    if b.indices.iter().any(|&c| c >= cols) {
        return Err(BearingError::invalid(format!(
            "a column index of the {rows} x {cols} matrix is out of range"
        )));
    }
    let nonzeros = || {
        (0..rows).flat_map(move |r| {
            (b.indptr[r]..b.indptr[r + 1])
                .filter(|&t| b.data[t] != 0.0)
                .map(move |t| (r, b.indices[t], b.data[t]))
        })
    };
    let mut slot = vec![0usize; cols + 1];
    for (_, c, _) in nonzeros() {
        slot[c + 1] += 1;
    }
    for c in 0..cols {
        slot[c + 1] += slot[c];
    }
    let mut by_column = vec![(0usize, 0.0f64); slot[cols]];
    for (r, c, v) in nonzeros() {
        by_column[slot[c]] = (r, v);
        slot[c] += 1;
    }
    // slot[c] is now the end of column c's entries (rows increasing: B was read row by row).
    let mut col_ptr = Vec::with_capacity(dim + 1);
    col_ptr.push(0usize);
    let mut row_idx = Vec::with_capacity(by_column.len() + dim);
    let mut vals = Vec::with_capacity(by_column.len() + dim);
    let mut begin = 0;
    for (c, &end) in slot[..cols].iter().enumerate() {
        row_idx.push(c);
        vals.push(0.0);
        for &(r, v) in &by_column[begin..end] {
            if row_idx.last() == Some(&(cols + r)) {
                *vals.last_mut().expect("an entry was pushed") += v;
            } else {
                row_idx.push(cols + r);
                vals.push(v);
            }
        }
        begin = end;
        col_ptr.push(row_idx.len());
    }
    for y in cols..dim {
        row_idx.push(y);
        vals.push(0.0);
        col_ptr.push(row_idx.len());
    }
    SymmetricLower::from_lower_csc(dim, col_ptr, row_idx, vals)
}

/// Counts of singular values of a rows x cols matrix B below a shift s, read off the inertia of a
/// symmetric matrix: the Gram B^T B - s^2 I or J(B) - s I.
pub struct SingularValueCounter {
    pub route: CountRoute,
    pub rows: usize,
    pub cols: usize,
    counter: InertiaCounter,
    /// `PREDICTED_START_MIN_FLOPS` (lowered by tests, so that small matrices take that path).
    predicted_start_min_flops: f64,
    /// Factor from the counted matrix's units to the units its decisions are reported in (the
    /// numbers in their notes; the fields are rescaled by `InertiaDecision::rescaled`).
    units: f64,
}

/// One certified-or-not count: #{sigma_i < shift}, the shift used, backward error / shift.
#[derive(Debug, Clone)]
struct Count {
    below: usize,
    shift: f64,
    ratio: f64,
    /// Why every attempt failed, when that does not depend on the shift (no memory for the
    /// factorization, or an interrupt): the search ends on it, and the decision's note names it.
    fatal: Option<BearingError>,
}

impl SingularValueCounter {
    pub fn new(route: CountRoute, rows: usize, cols: usize, counter: InertiaCounter) -> Self {
        SingularValueCounter {
            route,
            rows,
            cols,
            counter,
            predicted_start_min_flops: PREDICTED_START_MIN_FLOPS,
            units: 1.0,
        }
    }

    /// Notes report shifts and bounds multiplied by `units` (e.g. M counts scale * R_B, whose
    /// decision is reported in R_B's units).
    pub fn reported_in_units(mut self, units: f64) -> Self {
        self.units = units;
        self
    }

    pub fn factor_entries(&self) -> usize {
        self.counter.factor_entries()
    }

    /// "<ordering>, <flops> multiply-adds per factorization".
    pub fn ordering_summary(&self) -> String {
        let (name, flops) = self.counter.ordering();
        format!(
            "{name}, {flops:.2e} multiply-adds per factorization, {} entries in L",
            self.factor_entries()
        )
    }

    /// Eigenvalues of the symmetric matrix that lie below its shift whatever B is: the
    /// structural zeros of the Gram (cols > rows), or the -sigma_i and the zeros of J(B).
    fn offset(&self) -> usize {
        match self.route {
            CountRoute::Gram => self.cols - self.rows.min(self.cols),
            CountRoute::JordanWielandt => self.rows.max(self.cols),
            CountRoute::Symmetric => 0,
        }
    }

    /// #{sigma_i < shift}; if the factorization breaks down (an exactly zero pivot: the shift hit
    /// an eigenvalue, or faer's intranode pivoting met a singular leading block) or is just short
    /// of certification, retried at shifts a few percent away (irregular factors, so that a
    /// structured spectrum is not hit again); returns the best attempt.
    fn count(&self, shift: f64) -> Result<Count> {
        let mut best: Option<Count> = None;
        let mut last_error = None;
        for factor in SHIFT_PERTURBATIONS {
            let s = shift * factor;
            let t = match self.route {
                CountRoute::Gram => s * s,
                CountRoute::JordanWielandt | CountRoute::Symmetric => s,
            };
            match self.counter.count_below(t) {
                Ok(c) => {
                    let below = c.below().checked_sub(self.offset()).ok_or_else(|| {
                        BearingError::numerical(format!(
                            "{} eigenvalues below {t:.3e}, fewer than the {} there must be: the factorization is wrong \
                             (backward error {:.3e})",
                            c.below(),
                            self.offset(),
                            c.backward_error
                        ))
                    });
                    let ratio = c.backward_error / t;
                    match below {
                        Ok(below) if ratio <= CERTIFY_FRACTION => {
                            return Ok(Count {
                                below,
                                shift: s,
                                ratio,
                                fatal: None,
                            })
                        }
                        Ok(below) => {
                            if best.as_ref().is_none_or(|b| ratio < b.ratio) {
                                best = Some(Count {
                                    below,
                                    shift: s,
                                    ratio,
                                    fatal: None,
                                });
                            }
                            // The backward error hardly depends on a few percent change of the
                            // shift: a retry can only rescue a ratio just above the acceptance line.
                            if ratio > RETRY_FRACTION {
                                break;
                            }
                        }
                        Err(e) => last_error = Some(e),
                    }
                }
                // Neither depends on the shift: no retry.
                Err(e @ (BearingError::TooLarge(_) | BearingError::Interrupted)) => {
                    if best.is_none() {
                        return Err(e);
                    }
                    break;
                }
                Err(e) => last_error = Some(e),
            }
        }
        best.ok_or_else(|| last_error.expect("an attempt was made"))
    }

    /// The count at `shift`, or an uncertified stand-in when every factorization failed (with
    /// the error when it does not depend on the shift: `Count::fatal`).
    fn count_or_unresolved(&self, shift: f64) -> Count {
        self.count(shift).unwrap_or_else(|e| Count {
            below: 0,
            shift,
            ratio: f64::INFINITY,
            fatal: matches!(e, BearingError::TooLarge(_) | BearingError::Interrupted).then_some(e),
        })
    }

    /// The first certified count at `start` or above, continuing from the attempt `first` made
    /// there (its ratio already in `ratios`): the backward error / shift ratio falls like
    /// 1 / shift^2, so each step multiplies the shift by sqrt(ratio / RESOLUTION_TARGET) (at
    /// least 2; 10 after a breakdown), up to RESOLUTION_CEILING sigma_max. Appends every new
    /// attempt's ratio to `ratios`. Err when no count up to the ceiling was certified, with the
    /// fatal failure (`Count::fatal`) that ended the search early, if one did.
    fn certified_at_or_above(
        &self,
        first: Count,
        start: f64,
        sigma_max: f64,
        ratios: &mut Vec<f64>,
    ) -> std::result::Result<Count, Option<BearingError>> {
        if first.ratio <= CERTIFY_FRACTION {
            return Ok(first);
        }
        if first.fatal.is_some() {
            return Err(first.fatal);
        }
        let (mut attempt, mut shift) = (first, start);
        for _ in 0..RESOLUTION_SEARCH_STEPS {
            let factor = if attempt.ratio.is_finite() {
                (attempt.ratio / RESOLUTION_TARGET).sqrt().max(2.0)
            } else {
                10.0
            };
            shift *= factor;
            if shift >= RESOLUTION_CEILING * sigma_max {
                return Err(None);
            }
            attempt = self.count_or_unresolved(shift);
            ratios.push(attempt.ratio);
            if attempt.ratio <= CERTIFY_FRACTION {
                return Ok(attempt);
            }
            if attempt.fatal.is_some() {
                return Err(attempt.fatal);
            }
        }
        Err(None)
    }

    /// True when two factorizations of this counter fit in the available memory three times
    /// over (then two counts may run side by side).
    fn two_counts_fit(&self) -> bool {
        crate::generic::available_memory_bytes()
            .is_some_and(|a| 6.0 * self.counter.factorization_bytes() <= a as f64)
    }

    /// Predicted multiply-adds of one decision (two or three counts, each a factorization plus
    /// its backward-error estimate).
    pub fn predicted_flops(&self) -> f64 {
        2.5 * self.counter.ordering().1
    }

    /// Shift of a decision's first count: the window's lower end rtol sigma_max / window, or the
    /// predicted resolution `PREDICTED_RATIO_CONSTANT` when that lies above it and a
    /// factorization costs at least `PREDICTED_START_MIN_FLOPS` (then a count at the lower end
    /// would only measure how far below the resolution it is; the resolution search starts from
    /// the prediction instead, one factorization fewer). Symmetric counts always start at the
    /// lower end (their backward errors were not measured for the prediction).
    fn first_shift(&self, sigma_max: f64, rtol: f64, window: f64) -> f64 {
        let lower_end = rtol * sigma_max / window;
        let predicted =
            sigma_max * (PREDICTED_RATIO_CONSTANT * f64::EPSILON / RESOLUTION_TARGET).sqrt();
        let predicts = matches!(self.route, CountRoute::Gram | CountRoute::JordanWielandt)
            && self.counter.ordering().1 >= self.predicted_start_min_flops;
        if predicts && predicted > lower_end {
            predicted
        } else {
            lower_end
        }
    }

    /// The rank decision for the cut rtol * sigma_max and window factor `window`; also returns
    /// the number of factorizations made. `known_null` singular values are known to be zero to
    /// rounding (exact null vectors, e.g. the trivial motions).
    ///
    /// When the count at the window's lower end tolerance / window cannot be certified (faer's
    /// sparse LBL^T resolves singular values only down to ~1e-7 sigma_max, so for the default
    /// rtol 1e-10 it never can), the smallest certifiable shift s_c is searched upwards (the
    /// backward error / shift ratio falls like 1 / shift^2; for large factorizations the search
    /// starts at the predicted resolution instead of the lower end, `first_shift`, so s_c can be
    /// up to ~4x above the smallest certifiable shift): if exactly `known_null` singular
    /// values lie below s_c, there is none in [rounding level, s_c), hence none in the window
    /// below s_c, and the decision stays unambiguous; otherwise the extra small singular values
    /// cannot be placed relative to the cut and the decision is ambiguous, saying so.
    ///
    /// When a count at the window's upper end cannot be certified although one below it was
    /// (near the rounding level a certified count can be luck), the upper end moves to the first
    /// certified count above it (same search): equal counts there still prove that no singular
    /// value lies in the window; different counts leave the decision ambiguous. The note says so.
    pub fn decide(
        &self,
        sigma_max: f64,
        rtol: f64,
        window: f64,
        known_null: usize,
    ) -> Result<(InertiaDecision, usize)> {
        self.decide_from(None, sigma_max, rtol, window, known_null)
    }

    /// `decide`, given its first count (at `first_shift`) when it was already made (beside other
    /// work): the same counts, in the same order.
    fn decide_from(
        &self,
        lower: Option<Count>,
        sigma_max: f64,
        rtol: f64,
        window: f64,
        known_null: usize,
    ) -> Result<(InertiaDecision, usize)> {
        let (rows, cols) = (self.rows, self.cols);
        if sigma_max == 0.0 || rows.min(cols) == 0 {
            return Ok((
                InertiaDecision::zero(self.route, rows, cols, rtol, window)?,
                0,
            ));
        }
        let k = rows.min(cols);
        // Known null vectors beyond the structural zeros of a wide matrix are among the k counted.
        let known = known_null.saturating_sub(cols - k).min(k);
        let tolerance = rtol * sigma_max;
        let certified = |c: &Count| c.ratio <= CERTIFY_FRACTION;
        let shown = |x: f64| x * self.units;
        let first_shift = self.first_shift(sigma_max, rtol, window);
        let lower_end_skipped = first_shift > tolerance / window;
        let lower = match lower {
            Some(c) if c.shift == first_shift => c,
            _ => self.count_or_unresolved(first_shift),
        };
        // One ratio per factorization made, in order (their number is the second result).
        let mut ratios = vec![lower.ratio];
        if certified(&lower) && !lower_end_skipped {
            let first_upper = self.count_or_unresolved(tolerance * window);
            ratios.push(first_upper.ratio);
            // An uncertified upper count above a certified lower one is rounding luck at the
            // lower end (backward error / shift is noise near the rounding level), not a verdict:
            // the first certified count above the window's upper end bounds the window instead.
            let moved = !certified(&first_upper);
            let upper = self
                .certified_at_or_above(
                    first_upper.clone(),
                    tolerance * window,
                    sigma_max,
                    &mut ratios,
                )
                .unwrap_or_else(|_| first_upper.clone());
            let upper_below = upper.below.max(lower.below);
            let below_cut = if lower.below != upper_below || !certified(&upper) {
                let at_cut = self.count_or_unresolved(tolerance);
                ratios.push(at_cut.ratio);
                Some(at_cut.below.clamp(lower.below, upper_below))
            } else {
                None
            };
            let all_certified = if moved {
                certified(&upper) && ratios.last().is_some_and(|&r| r <= CERTIFY_FRACTION)
            } else {
                ratios.iter().all(|&r| r <= CERTIFY_FRACTION)
            };
            let mut decision = InertiaDecision::from_counts(
                self.route,
                (rows, cols),
                sigma_max,
                (rtol, window),
                (lower.shift, upper.shift),
                (lower.below, upper_below),
                below_cut,
                ratios,
                all_certified,
            )?;
            decision.known_null = known;
            decision.upper_moved = moved && certified(&upper);
            let factorizations = decision.backward_error_ratios.len();
            if moved {
                decision.note = Some(if certified(&upper) {
                    format!(
                        "window upper end {:.3e} not resolvable (backward error / shift {:.2e}); first certified count above \
                         it at {:.3e} = {:.1e} sigma_max",
                        shown(tolerance * window),
                        first_upper.ratio,
                        shown(upper.shift),
                        upper.shift / sigma_max
                    )
                } else {
                    format!(
                        "window upper end {:.3e} not resolvable (backward error / shift {:.2e}) at any shift up to {:.1e} \
                         sigma_max",
                        shown(tolerance * window),
                        first_upper.ratio,
                        RESOLUTION_CEILING
                    )
                });
            }
            return Ok((decision, factorizations));
        }
        // The window's lower end is below what the factorizations resolve: search upwards (from
        // the predicted resolution when the lower end was not counted).
        let resolved = self.certified_at_or_above(lower, first_shift, sigma_max, &mut ratios);
        let upper_shift = tolerance * window;
        let c = match resolved {
            Ok(c) => c,
            Err(Some(BearingError::Interrupted)) => return Err(BearingError::Interrupted),
            Err(fatal) => {
                let why = match fatal {
                    Some(e) => format!("the factorization failed at every shift: {e}"),
                    None => format!(
                        "no factorization was accurate enough at any shift up to {:.1e} sigma_max",
                        RESOLUTION_CEILING
                    ),
                };
                let factorizations = ratios.len();
                let decision = InertiaDecision {
                route: self.route,
                rows,
                cols,
                sigma_max,
                rank: k - known,
                rtol,
                window,
                tolerance,
                lower_shift: tolerance / window,
                upper_shift,
                upper_moved: false,
                below_lower: known,
                below_upper: known,
                below_cut: None,
                backward_error_ratios: ratios,
                certified: false,
                ambiguous: true,
                known_null: known,
                resolution: None,
                note: Some(format!(
                    "{why}: the counts decide nothing (rank assumed from the {known} known null vectors)"
                )),
                refined_singular_values: Vec::new(),
                refined_upper_bound: None,
            refined_distance_bound: None,
            };
                return Ok((decision, factorizations));
            }
        };
        let s_c = c.shift;
        let (s_c_u, tolerance_u, first_u) = (shown(s_c), shown(tolerance), shown(first_shift));
        let exact_only = c.below == known;
        let (below_upper, upper_at, upper_moved) = if s_c < upper_shift {
            let first_up = self.count_or_unresolved(upper_shift);
            ratios.push(first_up.ratio);
            // As above: an uncertified upper end moves to the first certified count above it.
            let moved_to =
                self.certified_at_or_above(first_up.clone(), upper_shift, sigma_max, &mut ratios);
            let moved = !certified(&first_up) && moved_to.is_ok();
            let up = moved_to.unwrap_or(first_up);
            (up.below.max(c.below), up.shift, moved)
        } else {
            (c.below, s_c, false)
        };
        let (small, ambiguous, note) = if exact_only && below_upper == c.below {
            let note = format!(
                "window lower end {:.3e} not resolvable; certified count at {s_c_u:.3e} = {} = the known null vectors, \
                 so no singular value lies in [rounding level, {s_c_u:.3e})",
                shown(tolerance / window),
                c.below
            );
            (known, false, note)
        } else if exact_only {
            // Nothing unexplained below s_c; some singular values in [s_c, upper): near the cut
            // if the cut is above s_c.
            let below_cut = if tolerance >= s_c {
                let at = self.count_or_unresolved(tolerance);
                ratios.push(at.ratio);
                at.below.clamp(c.below, below_upper)
            } else {
                c.below
            };
            let note = format!(
                "{} singular value(s) in [{s_c_u:.3e}, {:.3e}), within {window}x of the cut {tolerance_u:.3e}",
                below_upper - c.below,
                shown(upper_at)
            );
            (below_cut, true, note)
        } else {
            let note = format!(
                "{} singular value(s) below {s_c_u:.3e} = {:.1e} sigma_max (the smallest certified shift the search \
                 found here) beyond the {known} known null vectors: they cannot be placed relative to the cut \
                 {tolerance_u:.3e} (rtol {rtol:e}); counted as null. Use the dense path or a larger rtol",
                c.below - known.min(c.below),
                s_c / sigma_max
            );
            (c.below, true, note)
        };
        let note = if lower_end_skipped {
            format!(
                "{note}{PREDICTED_START_MARK} {first_u:.3e} = {:.1e} sigma_max (the window lower end is below it, not \
                 counted)",
                first_shift / sigma_max
            )
        } else {
            note
        };
        let all_certified = ratios.last().is_none_or(|&r| r <= CERTIFY_FRACTION) && certified(&c);
        let decision = InertiaDecision {
            route: self.route,
            rows,
            cols,
            sigma_max,
            rank: k - small.min(k),
            rtol,
            window,
            tolerance,
            lower_shift: s_c,
            upper_shift: upper_at,
            upper_moved,
            below_lower: c.below,
            below_upper,
            below_cut: None,
            backward_error_ratios: ratios,
            certified: all_certified,
            ambiguous: ambiguous || !all_certified,
            known_null: known,
            resolution: Some(s_c),
            note: Some(note),
            refined_singular_values: Vec::new(),
            refined_upper_bound: None,
            refined_distance_bound: None,
        };
        let factorizations = decision.backward_error_ratios.len();
        Ok((decision, factorizations))
    }
}

impl SingularValueCounter {
    /// Places the singular values a decision left below its resolution s_c (the counts say how
    /// many there are, not where): their subspace by shift-invert subspace iteration on one
    /// factorization of this counter's matrix, then certified bounds from Rayleigh-Ritz with `b`
    /// itself (`small_singular`). `b` is the counted matrix in the decision's units. Returns the
    /// decision (unchanged when there is nothing to place or it cannot be placed, with the reason
    /// in its note) and, when decided, an orthonormal basis of the right singular vectors below
    /// the cut.
    pub fn refine(
        &self,
        mut decision: InertiaDecision,
        b: &Csr,
    ) -> Result<(InertiaDecision, Option<Mat<f64>>)> {
        let Some(s_c) = decision.resolution else {
            return Ok((decision, None));
        };
        let (rows, cols) = (self.rows, self.cols);
        let structural = cols - rows.min(cols);
        let small = decision.below_lower;
        if !decision.ambiguous || small <= decision.known_null || b.ncols != cols {
            return Ok((decision, None));
        }
        let total = small + structural;
        let keep_reason = |mut d: InertiaDecision, why: String| {
            let note = d.note.take().unwrap_or_default();
            d.note = Some(format!("{note}; not refined: {why}"));
            (d, None)
        };
        if total > MAX_REFINED || total >= cols {
            return Ok(keep_reason(
                decision,
                format!("{total} small singular values (refinement is limited to {MAX_REFINED})"),
            ));
        }
        let sigma_max = decision.sigma_max;
        let (lower_end, upper_end) = (
            decision.tolerance / decision.window,
            decision.tolerance * decision.window,
        );
        // One factorization of B^T B + mu I (mu = s_c^2) for the inverse iteration. On the
        // Jordan-Wielandt route the counts' own factorization of J(B) - s I has element growth
        // ~ sigma_max / s (module docs), far too inaccurate for a subspace; the Gram's LDL^T has
        // none. Only the subspace comes from it: every bound is computed with B itself.
        // On the symmetric PSD route the counts' factorization of B itself serves: B + s_c I
        // has B^T B's eigenvectors in the same order.
        let own_gram;
        let (gram_counter, shift) = match self.route {
            CountRoute::Gram => (&self.counter, s_c * s_c),
            CountRoute::Symmetric => (&self.counter, s_c),
            CountRoute::JordanWielandt => {
                own_gram = match gram_lower(b).and_then(InertiaCounter::new) {
                    Ok(c) => c,
                    Err(e) => return Ok(keep_reason(decision, e.to_string())),
                };
                (&own_gram, s_c * s_c)
            }
        };
        let mut factor = None;
        for perturbation in SHIFT_PERTURBATIONS {
            if let Ok(f) = gram_counter.factor(-shift * perturbation) {
                factor = Some(f);
                break;
            }
        }
        let Some(factor) = factor else {
            return Ok(keep_reason(
                decision,
                "no shifted factorization succeeded".into(),
            ));
        };
        let inverse = |x: &mut Mat<f64>| -> Result<()> { factor.solve_in_place(x.as_mut()) };
        // (below the window, Courant-Fischer bound, Kahan bound, decided), from the products
        // with `b`; the last one made is kept, so the iteration that decides is not judged twice.
        let below_window = |r: &SmallSingular| r.values.iter().filter(|&&v| v < lower_end).count();
        let judged = std::cell::Cell::new(None::<(usize, Option<(usize, f64, f64, bool)>)>);
        let judge = |r: &SmallSingular| -> Option<(usize, f64, f64, bool)> {
            if let Some((iteration, j)) = judged.get() {
                if iteration == r.iterations {
                    return j;
                }
            }
            let a = below_window(r);
            let j = (|| {
                let upper = r.upper_bound(b, a, sigma_max).ok()?;
                let kahan = r.kahan_bound(b, a, sigma_max).ok()?;
                let rest_placed = r.values[a..]
                    .iter()
                    .all(|&v| v - kahan >= upper_end && v + kahan < s_c);
                Some((a, upper, kahan, upper <= lower_end && rest_placed))
            })();
            judged.set(Some((r.iterations, j)));
            j
        };
        // The bounds cost two or three products with `b` (10^5 agents in R^3: ~1 s each time);
        // an iteration they cannot decide is passed over without them. In exact arithmetic
        // ||B Z_a||_F is the root sum of squares of the first a Ritz values and each Kahan
        // interval contains its Ritz value, so the bounds fail when these fail by more than
        // rounding (twice the lower end; the Ritz values are accurate to ~1e-14 sigma_max).
        let hopeless = |r: &SmallSingular| {
            let a = below_window(r);
            let ritz_norm = r.values[..a].iter().map(|v| v * v).sum::<f64>().sqrt();
            ritz_norm > 2.0 * lower_end || r.values[a..].iter().any(|&v| v < upper_end || v >= s_c)
        };
        let refined = smallest_right_singular(b, total, (total / 2).clamp(4, 16), &inverse, &|r| {
            !hopeless(r) && judge(r).is_some_and(|j| j.3)
        });
        let refined = match refined {
            Ok(r) => r,
            Err(e) => return Ok(keep_reason(decision, e.to_string())),
        };
        let shown = |x: f64| x * self.units;
        let (s_c_u, lower_end_u, upper_end_u) = (shown(s_c), shown(lower_end), shown(upper_end));
        let values_text = |v: &[f64]| {
            v.iter()
                .map(|&x| format!("{:.2e}", shown(x)))
                .collect::<Vec<_>>()
                .join(", ")
        };
        decision.refined_singular_values = refined.values.clone();
        match judge(&refined) {
            Some((a, upper, kahan, true)) => {
                let below = a - structural.min(a);
                decision.refined_upper_bound = Some(upper);
                decision.refined_distance_bound = (a < refined.values.len()).then_some(kahan);
                decision.below_lower = below;
                decision.below_upper = below;
                decision.below_cut = None;
                decision.rank = rows.min(cols) - below.min(rows.min(cols));
                decision.ambiguous = !decision.certified;
                let above = &refined.values[a..];
                // The counts' own remark on where their search started stays.
                let started = decision
                    .note
                    .as_deref()
                    .and_then(|n| n.find(PREDICTED_START_MARK).map(|i| n[i..].to_string()))
                    .unwrap_or_default();
                decision.note = Some(format!(
                    "{small} singular value(s) below the resolution {s_c_u:.3e} of the counts placed by shift-invert \
                     subspace iteration and Rayleigh-Ritz with the matrix itself ({} iteration(s)): {below} of them are \
                     at most {:.2e} (Courant-Fischer), below the window's lower end {lower_end_u:.3e}{}{}",
                    refined.iterations,
                    shown(upper),
                    if above.is_empty() {
                        String::new()
                    } else {
                        format!(
                            "; the other {} are [{}] within {:.1e} (Kahan), above its upper end {upper_end_u:.3e}",
                            above.len(),
                            values_text(above),
                            shown(kahan)
                        )
                    },
                    started
                ));
                let basis = crate::small_singular::orthonormal_prefix(&refined, a)?;
                Ok((decision, Some(basis)))
            }
            judged => {
                let why = match judged {
                    Some((_, upper, kahan, _)) => format!(
                        "after {} iteration(s) the approximations [{}] (upper bound {:.1e} of those below the \
                         window, distance bound {:.1e}) do not separate from the window [{lower_end_u:.3e}, \
                         {upper_end_u:.3e}] and the resolution {s_c_u:.3e}",
                        refined.iterations,
                        values_text(&refined.values),
                        shown(upper),
                        shown(kahan)
                    ),
                    None => "the Ritz bounds could not be computed".into(),
                };
                Ok(keep_reason(decision, why))
            }
        }
    }
}

/// Lower triangle of B^T B (for the refinement's inverse iteration), entries summed per row of B.
pub(crate) fn gram_lower(b: &Csr) -> Result<SymmetricLower> {
    let mut len = 0usize;
    for r in 0..b.nrows {
        let k = b.indptr[r + 1] - b.indptr[r];
        len = len.saturating_add(k * (k + 1) / 2);
    }
    let mut entries = Vec::new();
    entries.try_reserve_exact(len).map_err(|_| {
        BearingError::too_large(format!(
            "the Gram matrix B^T B: cannot allocate {len} entries"
        ))
    })?;
    for r in 0..b.nrows {
        let row = b.indptr[r]..b.indptr[r + 1];
        for s in row.clone() {
            for t in row.clone() {
                let (i, j) = (b.indices[s], b.indices[t]);
                if i >= j {
                    entries.push((i, j, b.data[s] * b.data[t]));
                }
            }
        }
    }
    SymmetricLower::from_lower_entries(b.ncols, entries)
}

/// Factors applied to a shift whose factorization broke down or was just short of certification.
pub(crate) const SHIFT_PERTURBATIONS: [f64; 6] =
    [1.0, 1.05, 1.0 / 1.05, 1.0871, 1.0 / 1.1213, 1.1523];
/// Aim of the resolution search: backward error / shift at this fraction (below CERTIFY_FRACTION).
const RESOLUTION_TARGET: f64 = 0.03;
const RESOLUTION_SEARCH_STEPS: usize = 10;
/// Measured (session 24, kNN and lattice formations of 2e3 to 2e5 agents in R^2 and R^3, M and
/// J(L_B)): the backward error / shift of a count at shift s is C eps (sigma_max / s)^2 with C
/// between 0.3 and 7.7 (at s = 1e-12 sigma_max). The predicted resolution takes C = 4:
/// certified at the first count for C up to 13, and at most 3.7x above the shift the search
/// would find (C = 0.3). Where the ratio falls slower than 1 / s^2 the prediction is not
/// certified and the search goes on from it, with as many counts as from the lower end (J(L_B)
/// of 10^6 kNN agents in R^2: 0.86 at the prediction, then 0.014).
const PREDICTED_RATIO_CONSTANT: f64 = 4.0;
/// Multiply-adds of one factorization from which a decision's first count is made at the
/// predicted resolution rather than at an unresolvable window lower end (`first_shift`).
const PREDICTED_START_MIN_FLOPS: f64 = 2e9;
/// Begins the remark of a decision whose counts started at the predicted resolution.
const PREDICTED_START_MARK: &str = "; the counts started at the predicted resolution";
/// The search gives up above this shift (relative to sigma_max).
const RESOLUTION_CEILING: f64 = 1e-2;

/// The counter of the Gram matrix G = (c R_B)^T (c R_B) (lower triangle; c = the shortest edge
/// length, so that G's entries are O(1) at any scale of the positions: R_B's own Gram would
/// under- or overflow for coordinates ~1e+-200). Rows = (d - 1) m: R_B has that rank structure
/// (P_k = Q_k Q_k^T with Q_k d x (d - 1)).
/// The counter of M = G and lambda_max(M).
fn rigidity_counter(
    f: &Formation,
    g: &BlockSymmetric,
    choice: SparseOrdering,
    orders: &AgentOrders,
) -> Result<(SingularValueCounter, f64)> {
    let gram = g.to_symmetric_lower()?;
    let d = f.d();
    let group_of: Vec<usize> = (0..g.dim).map(|u| u / d).collect();
    // The orderings and symbolic analyses run on one core; the Lanczos matvecs beside them (both
    // with checkpoints, so under the caller's token: `interrupt::join`).
    let (lambda_max, counter) = crate::interrupt::join(
        || largest_abs_eigenvalue_in_order(&gram, &group_of, f.n(), &orders.geometric),
        || {
            InertiaCounter::new_grouped_best(
                &gram,
                &group_of,
                f.n(),
                &ordering_candidates(choice, orders),
            )
        },
    );
    let (lambda_max, counter) = (lambda_max?, counter?);
    Ok((
        SingularValueCounter::new(CountRoute::Gram, (f.d() - 1) * f.m(), g.dim, counter),
        lambda_max,
    ))
}

/// The largest |eigenvalue| of `a` ([`largest_abs_eigenvalue`]), for `RELABEL_MIN_DIM` unknowns
/// and more on a copy whose unknowns are laid out group by group in `order` (the agents' nested
/// dissection: spatially local, so the matvecs' gathers hit the caches whatever the agents'
/// numbering; 10^6 kNN agents in R^2: the two estimates of both verdicts took 38 s, now ~12 s).
/// Smaller vectors fit in the caches anyway and keep the estimate of the input labelling (the
/// estimates of two labellings differ in the last bits, which moves every shift by as much).
fn largest_abs_eigenvalue_in_order(
    a: &SymmetricLower,
    group_of: &[usize],
    groups: usize,
    order: &[usize],
) -> Result<f64> {
    if a.dim < RELABEL_MIN_DIM {
        return largest_abs_eigenvalue(a.dim, &|x| a.matvec(x), LANCZOS_STEPS);
    }
    let local = RelabelledSymmetric::new(a, &group_positions(group_of, groups, order))?;
    largest_abs_eigenvalue(local.dim(), &|x| local.matvec(x), LANCZOS_STEPS)
}

/// Candidate elimination orders of the agents (`ordering`), shared by M and J(L_B).
struct AgentOrders {
    /// Geometric nested dissection (also the Lanczos estimates' spatially local layout).
    geometric: Vec<usize>,
    /// METIS nested dissection, when the choice asks for it (`metis_wanted`).
    metis: Option<Vec<usize>>,
    /// AMD on the agent graph, when the choice includes it. M and J(L_B) couple two agents
    /// exactly when an edge joins them, so this is the AMD order of either matrix's groups
    /// (their quotient graphs are this graph, sorted and deduplicated alike): computed once for
    /// both (10^6 agents in R^2: ~1.7 s of one core per AMD order).
    amd: Option<Vec<usize>>,
}

/// Whether METIS orders the agents: always for `SparseOrdering::Metis`; for `Auto` in R^3 and
/// up. Measured (benches/results/sparse-3d): 10^5 kNN agents in R^3, METIS's order needs 3.0x
/// (M) and 2.8x (J(L_B)) fewer flops than the geometric one; 10^6 in R^2, AMD beats both and
/// METIS would add ~9 s of one core.
fn metis_wanted(choice: SparseOrdering, d: usize) -> bool {
    match choice {
        SparseOrdering::Metis => true,
        SparseOrdering::Auto => d >= 3,
        SparseOrdering::NestedDissection | SparseOrdering::Amd => false,
    }
}

fn agent_orders(f: &Formation, choice: SparseOrdering) -> Result<AgentOrders> {
    let graph = AgentGraph::from_edges(f.n(), f.edges());
    // Each order is single-threaded: the AMD order beside the other two.
    let ((geometric, metis), amd) = crate::interrupt::join(
        || {
            let geometric = nested_dissection(f.positions(), f.d(), &graph);
            let metis = match choice {
                // Asked for: its errors (too large for METIS's 32-bit indices, no memory) are
                // the caller's.
                SparseOrdering::Metis => Some(metis_nested_dissection(&graph)),
                // One candidate among others: without it the other candidates still decide.
                _ if metis_wanted(choice, f.d()) => metis_nested_dissection(&graph).ok().map(Ok),
                _ => None,
            };
            (geometric, metis)
        },
        || {
            matches!(choice, SparseOrdering::Auto | SparseOrdering::Amd)
                .then(|| crate::ordering::amd_order(&graph))
        },
    );
    crate::interrupt::check()?;
    Ok(AgentOrders {
        geometric,
        metis: metis.transpose()?,
        amd: amd.transpose()?,
    })
}

/// Fill-reducing ordering of the sparse factorizations.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SparseOrdering {
    /// Geometric nested dissection and AMD (and in R^3 and up METIS, see `metis_wanted`) are
    /// analysed (symbolically) and the one whose factorization needs fewer flops is used, per
    /// matrix.
    Auto,
    /// Geometric nested dissection (`ordering::nested_dissection`).
    NestedDissection,
    /// METIS nested dissection (`ordering::metis_nested_dissection`).
    Metis,
    Amd,
}

/// Orders tried for a factorization, the cheaper (fewer flops) kept: geometric nested
/// dissection wins on lattices, METIS on large 3-D kNN formations, AMD often on irregular kNN
/// graphs in R^2.
fn ordering_candidates(
    choice: SparseOrdering,
    orders: &AgentOrders,
) -> Vec<(&'static str, Option<&[usize]>)> {
    let mut c = Vec::new();
    if matches!(
        choice,
        SparseOrdering::Auto | SparseOrdering::NestedDissection
    ) {
        c.push(("nested dissection", Some(orders.geometric.as_slice())));
    }
    if let (SparseOrdering::Auto | SparseOrdering::Metis, Some(metis)) = (choice, &orders.metis) {
        c.push(("METIS nested dissection", Some(metis.as_slice())));
    }
    if matches!(choice, SparseOrdering::Auto | SparseOrdering::Amd) {
        c.push(("AMD", orders.amd.as_deref()));
    }
    c
}

/// J(L_B) and its counter; each agent's unknowns and equations are kept in one pivot block.
fn laplacian_counter(
    f: &Formation,
    choice: SparseOrdering,
    orders: &AgentOrders,
) -> Result<(SingularValueCounter, f64)> {
    let (n, d) = (f.n(), f.d());
    let jw = jordan_wielandt(&bearing_laplacian(f))?;
    // Agent-level groups (x_a and y_a in one pivot block). Measured alternative: node-level
    // groups (x_a, y_a separately dissected) need ~2x fewer flops but their backward errors were
    // ~4x larger (kNN n = 1e4: 0.43 x the shift, uncertified, against 0.099), so not used.
    let group_of = jordan_wielandt_groups(n, d);
    // As for M: the Lanczos matvecs beside the single-threaded orderings.
    let (sigma_max, counter) = crate::interrupt::join(
        || largest_abs_eigenvalue_in_order(&jw, &group_of, n, &orders.geometric),
        || {
            InertiaCounter::new_grouped_best(
                &jw,
                &group_of,
                n,
                &ordering_candidates(choice, orders),
            )
        },
    );
    let (sigma_max, counter) = (sigma_max?, counter?);
    drop(jw);
    Ok((
        SingularValueCounter::new(CountRoute::JordanWielandt, d * n, d * n, counter),
        sigma_max,
    ))
}

/// The agent of each unknown of J(L_B) (x = the first d n, y = the last d n): x_a and y_a in
/// one group.
fn jordan_wielandt_groups(n: usize, d: usize) -> Vec<usize> {
    (0..2 * d * n).map(|u| (u % (d * n)) / d).collect()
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
pub fn rigidity_eigenvalues(
    m: &BlockSymmetric,
    k: &Mat<f64>,
    lambda_max: f64,
) -> Result<RigidityEigenvalues> {
    let dim = m.dim;
    let free = dim - k.ncols();
    if lambda_max == 0.0 || free == 0 {
        return Ok(RigidityEigenvalues {
            eigenvalues: vec![],
            residual_bounds: vec![],
            lambda_max,
            solves: 0,
        });
    }
    let block = 4;
    if 3 * block > free {
        let eigenvalues = dense_small_eigenvalues(m, k, lambda_max, REPORTED_KEPT)?;
        let bound = dim as f64 * f64::EPSILON;
        let residual_bounds = vec![bound; eigenvalues.len()];
        return Ok(RigidityEigenvalues {
            eigenvalues,
            residual_bounds,
            lambda_max,
            solves: 0,
        });
    }
    let tau = CHOLESKY_SHIFT * lambda_max;
    let (col_ptr, row_idx, vals) = m.lower_csc(tau);
    let sym = SymbolicSparseColMatRef::new_checked(dim, dim, &col_ptr, None, &row_idx);
    // Refused (TooLarge) before the numeric factorization when its factor cannot fit.
    let llt = CheckedLlt::new(sym, &vals, "M + tau I")?.map_err(|e| {
        BearingError::numerical(format!("sparse Cholesky of M + {tau:.3e} I failed: {e:?}"))
    })?;
    let (eigenvalues, residual_bounds, solves) =
        block_lanczos(&llt, k, dim, block, tau, lambda_max, REPORTED_KEPT)?;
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
            let near = eig
                .eigenvalues
                .iter()
                .any(|&l| l > cut / AMBIGUITY_FACTOR && l < cut * AMBIGUITY_FACTOR);
            ((out.len() * (d - 1)).saturating_sub(rank), near)
        })
        .collect();
    LocalPersistence {
        kappa: info.iter().map(|x| x.0).sum(),
        near_degenerate_agents: info
            .iter()
            .enumerate()
            .filter(|x| x.1 .1)
            .map(|x| x.0)
            .collect(),
    }
}

/// The fill-reducing ordering kept for one factored matrix, with its cost.
#[derive(Debug, Clone, PartialEq)]
pub struct OrderingChoice {
    /// "M" (the Gram of R_B) or "J(L_B)".
    pub matrix: &'static str,
    /// "nested dissection" or "AMD".
    pub ordering: &'static str,
    /// Multiply-adds of one factorization.
    pub flops: f64,
    /// Entries of the factor L.
    pub factor_entries: usize,
}

impl OrderingChoice {
    fn of(matrix: &'static str, c: &SingularValueCounter) -> Self {
        let (ordering, flops) = c.counter.ordering();
        OrderingChoice {
            matrix,
            ordering,
            flops,
            factor_entries: c.factor_entries(),
        }
    }
}

impl std::fmt::Display for OrderingChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: {}, {:.2e} multiply-adds per factorization, {} entries in L",
            self.matrix, self.ordering, self.flops, self.factor_entries
        )
    }
}

fn decision_note(what: &str, d: &InertiaDecision) -> Option<String> {
    let no_factorization = d.backward_error_ratios.iter().all(|r| r.is_infinite());
    if !d.certified && no_factorization {
        // Nothing was counted: no shifts or counts to report, only why.
        return Some(format!(
            "rank of {what} is not decided: no factorization could be made{}",
            d.note
                .as_deref()
                .map(|n| format!(" ({n})"))
                .unwrap_or_default()
        ));
    }
    if !d.certified {
        let worst = d.backward_error_ratios.iter().cloned().fold(0.0, f64::max);
        return Some(format!(
            "rank of {what} is not certified: a factorization's estimated backward error is {worst:.3e} x its shift \
             (at most {CERTIFY_FRACTION} is accepted; counted shifts [{:.3e}, {:.3e}]); the counts {} / {} may be wrong{}",
            d.lower_shift,
            d.upper_shift,
            d.below_lower,
            d.below_upper,
            d.note.as_deref().map(|n| format!(" ({n})")).unwrap_or_default()
        ));
    }
    if d.ambiguous {
        if let Some(note) = &d.note {
            return Some(format!("rank of {what} is ambiguous: {note}"));
        }
        return Some(format!(
            "rank of {what} is ambiguous: {} singular value(s) lie in [{:.3e}, {:.3e}), within {}x of the cut {:.3e} \
             (counts below the window ends: {} and {})",
            d.below_upper - d.below_lower,
            d.lower_shift,
            d.upper_shift,
            d.window,
            d.tolerance,
            d.below_lower,
            d.below_upper
        ));
    }
    None
}

/// What `analyze_sparse_with` computes beyond the rigidity verdict.
#[derive(Debug, Clone, Copy)]
pub struct SparseOptions {
    pub rtol: f64,
    pub window: f64,
    pub persistence: bool,
    pub rigidity_eigenvalue: bool,
    pub ordering: SparseOrdering,
}

impl Default for SparseOptions {
    fn default() -> Self {
        AnalyzeOptions {
            rigidity_eigenvalue: true,
            ..Default::default()
        }
        .into()
    }
}

impl From<AnalyzeOptions> for SparseOptions {
    fn from(o: AnalyzeOptions) -> Self {
        SparseOptions {
            rtol: o.rtol,
            window: o.window,
            persistence: o.persistence,
            rigidity_eigenvalue: o.rigidity_eigenvalue,
            ordering: o.ordering,
        }
    }
}

impl SparseOptions {
    fn validate(&self) -> Result<()> {
        AnalyzeOptions {
            method: Method::Sparse,
            rtol: self.rtol,
            window: self.window,
            ordering: self.ordering,
            persistence: self.persistence,
            rigidity_eigenvalue: self.rigidity_eigenvalue,
        }
        .validate()
    }
}

pub fn analyze_sparse(f: &Formation) -> Result<Analysis> {
    analyze_sparse_with(f, SparseOptions::default())
}

/// The shared first steps of the sparse path: the Gram of (c R_B), its lambda_max, the agents'
/// nested-dissection order and the rigidity counter; the J(L_B) counter too when `with_laplacian`
/// (the auto choice needs both flop counts; `analyze_sparse_with` builds J(L_B)'s after freeing
/// the first, to halve the peak memory on huge formations).
pub struct SparsePlan {
    options: SparseOptions,
    undirected: bool,
    gram: BlockSymmetric,
    /// c: G is the Gram of c R_B.
    scale: f64,
    lambda_max: f64,
    order: AgentOrders,
    rigidity: SingularValueCounter,
    laplacian: Option<(SingularValueCounter, f64)>,
}

impl SparsePlan {
    pub fn new(f: &Formation, options: SparseOptions) -> Result<Self> {
        Self::build(f, options, true)
    }

    fn build(f: &Formation, options: SparseOptions, with_laplacian: bool) -> Result<Self> {
        options.validate()?;
        let undirected = is_undirected(f);
        let (gram, scale) = rigidity_gram(f);
        crate::interrupt::check()?;
        let order = agent_orders(f, options.ordering)?;
        crate::interrupt::check()?;
        let (rigidity, lambda_max) = rigidity_counter(f, &gram, options.ordering, &order)?;
        crate::interrupt::check()?;
        let laplacian = if with_laplacian && options.persistence && !undirected {
            Some(laplacian_counter(f, options.ordering, &order)?)
        } else {
            None
        };
        Ok(SparsePlan {
            options,
            undirected,
            gram,
            scale,
            lambda_max,
            order,
            rigidity,
            laplacian,
        })
    }

    /// Predicted multiply-adds of the counts (the Lanczos and assembly work is O(nnz) and small).
    pub fn predicted_flops(&self) -> f64 {
        self.rigidity.predicted_flops()
            + self
                .laplacian
                .as_ref()
                .map_or(0.0, |l| l.0.predicted_flops())
    }

    pub fn run(self, f: &Formation) -> Result<Analysis> {
        let SparsePlan {
            options,
            undirected,
            gram,
            scale,
            lambda_max,
            order,
            rigidity: rigidity_count,
            laplacian,
        } = self;
        let SparseOptions { rtol, window, .. } = options;
        let (n, d) = (f.n(), f.d());
        let rigid_rank = d * n - d - 1;
        let k = trivial_motions(f);
        let known_null = k.ncols();
        let mut notes = Vec::new();
        drop(gram); // M's counter holds its own copy
        let wants_laplacian = options.persistence && !undirected;
        // J(L_B)'s counter (orderings, symbolic analysis, sigma_max) and its first count, at the
        // window's lower end, do not depend on the rigidity decision, so they run beside it: its
        // refinement and J's orderings each kept one core mostly idle (10^5 kNN agents in R^3:
        // ~14 s; 55-61 s -> 44-45 s). The first count waits for the later ones when two J
        // factorizations do not fit in memory three times over (then M's buffers go first).
        let (rigidity, laplacian_side) = crate::interrupt::join(
            || {
                rigidity_side(
                    f,
                    rigidity_count,
                    (scale, lambda_max),
                    (rtol, window),
                    wants_laplacian,
                    &k,
                )
            },
            || -> Result<Option<_>> {
                if !wants_laplacian {
                    return Ok(None);
                }
                let (counter, sigma_max) = match laplacian {
                    Some(c) => c,
                    None => laplacian_counter(f, options.ordering, &order)?,
                };
                let first = counter.two_counts_fit().then(|| {
                    counter.count_or_unresolved(counter.first_shift(sigma_max, rtol, window))
                });
                Ok(Some((counter, sigma_max, first)))
            },
        );
        let RigiditySide {
            structure,
            rigidity,
            mut factorizations,
            null_space: rigidity_null_space,
            has_small_kept: rigidity_has_small_kept,
            mut max_factor_entries,
            ordering,
        } = rigidity?;
        let mut orderings = vec![ordering];
        let laplacian_side = laplacian_side?;
        notes.extend(decision_note("R_B (from its Gram matrix)", &rigidity));
        let infinitesimally_rigid = rigidity.rank == rigid_rank;
        let mut ambiguous = rigidity.ambiguous;
        let lemma_1 = rank_contradictions(rigidity.rank, None, rigid_rank);
        ambiguous |= !lemma_1.is_empty();
        notes.extend(lemma_1);
        let mut refined_laplacian_null = None;
        let (laplacian, persistent, kappa) = if !options.persistence {
            notes.push("persistence not computed (rigidity only)".into());
            (None, None, 0)
        } else if undirected {
            let mut l = rigidity.clone();
            (l.rows, l.cols) = (d * n, d * n);
            l.note = Some("rank L_B = rank R_B (undirected)".into());
            notes.push(UNDIRECTED_NOTE.into());
            (Some(l), Some(true), 0)
        } else {
            let (counter, sigma_max, first) =
                laplacian_side.expect("made for directed formations with persistence");
            // Null(R_B) ⊆ Null(L_B) exactly: when R_B's null vectors are known to be exact (its
            // decision rests on the known null vectors or on structural zeros only), they are
            // known null vectors of L_B too.
            let exact_rigidity_null = !rigidity.ambiguous
                && rigidity.refined_upper_bound.is_none()
                && (rigidity.resolution.is_some()
                    || rigidity.rank == rigidity.rows.min(rigidity.cols));
            let known_l = if exact_rigidity_null {
                rigidity.nullity().max(known_null)
            } else {
                known_null
            };
            let (laplacian, count) =
                counter.decide_from(first, sigma_max, rtol, window, known_l)?;
            factorizations += count;
            let (mut laplacian, refined) = if laplacian.resolution.is_some() && laplacian.ambiguous
            {
                counter.refine(laplacian, &bearing_laplacian(f))?
            } else {
                (laplacian, None)
            };
            refined_laplacian_null = refined;
            max_factor_entries = max_factor_entries.max(counter.factor_entries());
            orderings.push(OrderingChoice::of("J(L_B)", &counter));
            drop(counter);
            notes.extend(decision_note("L_B (from J(L_B))", &laplacian));
            let local = local_persistence(f);
            if !local.near_degenerate_agents.is_empty() {
                notes.push(format!(
                    "{} agent(s) have nearly collinear out-bearings (local rank decision of D_i near its cut {LOCAL_RTOL:e}), \
                     first: {:?}",
                    local.near_degenerate_agents.len(),
                    &local.near_degenerate_agents[..local.near_degenerate_agents.len().min(5)]
                ));
            }
            let structure = structure.expect("computed for directed formations");
            let locally_ambiguous = !structure.ambiguous_agents.is_empty();
            let evidence = format!(
                "kappa = sum_i dim K_i = {}{}",
                structure.kappa,
                structure
                    .tightest_agent
                    .map(|i| format!(
                        ", nearest local degeneracy at agent {i}: smallest kept singular value of A_i = {:.3e} sigma_max(A_i)",
                        structure.smallest_kept_ratio
                    ))
                    .unwrap_or_default()
            );
            let structural_ambiguity;
            if structure.kappa == 0 {
                // K = {0}: L_B x = 0 iff R~ x = 0, rank L_B = rank R_B whatever the counts say.
                if laplacian.rank != rigidity.rank {
                    notes.push(format!(
                        "L_B: the count at the cut gives rank {} but K = ker T ∩ ⊕ range P_k = {{0}} ({evidence}): \
                         rank L_B = rank R_B (its small singular values are products of R_B's and the local angles)",
                        laplacian.rank
                    ));
                } else {
                    notes.push(format!(
                        "L_B: rank L_B = rank R_B by the local structure ({evidence})"
                    ));
                }
                laplacian.rank = rigidity.rank.min(laplacian.rows.min(laplacian.cols));
                laplacian.ambiguous = locally_ambiguous;
                structural_ambiguity = locally_ambiguous;
            } else {
                let mut suspicious = laplacian.rank < rigidity.rank && rigidity_has_small_kept;
                if suspicious {
                    // The sparse angle test (`sparse_persistence`) decides when the dropped
                    // directions are certified zero angles; otherwise the drop stays undecided.
                    let certificate = crate::sparse_persistence::certify_defect(
                        f,
                        rigidity.rank - laplacian.rank,
                        laplacian.cols - laplacian.rank,
                        laplacian.tolerance,
                        laplacian.sigma_max,
                        structure.smallest_kept,
                        rtol / window,
                    )?;
                    factorizations += 1;
                    let why = match certificate {
                        Ok(c) if c.decides(rtol, window) => {
                            suspicious = false;
                            notes.push(format!("L_B: {}", c.note()));
                            String::new()
                        }
                        Ok(c) => format!(
                            "; the sparse angle test bounds their sines only by {:.2e} (needs <= rtol / window)",
                            c.sine_bound
                        ),
                        Err(reason) => format!("; no sparse angle test: {reason}"),
                    };
                    if suspicious {
                        notes.push(format!(
                            "persistence undecided: the L_B count drops {} singular value(s), but R_B has kept singular values \
                             below sqrt(rtol) sigma_max, so they may be products of two small factors rather than zeros \
                             ({evidence}){why}; use method='dense' (principal angles) or exact=True",
                            rigidity.rank - laplacian.rank
                        ));
                    }
                }
                structural_ambiguity = suspicious || locally_ambiguous;
            }
            if locally_ambiguous {
                notes.push(format!(
                    "local rank of A_i (out-bearings of agent i) within {window}x of its cut at agent(s) {:?}",
                    &structure.ambiguous_agents[..structure.ambiguous_agents.len().min(5)]
                ));
            }
            // Lemma 1 was reported above; only the Theorem 3 note can be new here.
            let theorem_3 = rank_contradictions(rigidity.rank, Some(laplacian.rank), usize::MAX);
            let contradiction = !theorem_3.is_empty();
            notes.extend(theorem_3);
            // The D_i eigenvalue check (`local_persistence`) is superseded by the A_i singular
            // values of the structural test (D_i = A_i A_i^T squares them).
            let _ = &local.near_degenerate_agents;
            ambiguous |= laplacian.ambiguous || contradiction || structural_ambiguity;
            let persistent = laplacian.rank == rigidity.rank;
            (Some(laplacian), Some(persistent), local.kappa)
        };
        let rigidity_eigenvalues =
            if options.rigidity_eigenvalue && infinitesimally_rigid && !rigidity.ambiguous {
                // The bearing rigidity eigenvalue is defined on M = R~^T R~ (unit-bearing projections).
                let m = symmetric_bearing_laplacian(f);
                let m_max = largest_abs_eigenvalue(m.dim, &|x| m.matvec(x), LANCZOS_STEPS)?;
                Some(rigidity_eigenvalues(&m, &k, m_max)?)
            } else {
                None
            };
        // Null(L_B) = Null(R_B) when persistent (Null(R_B) ⊆ Null(L_B), equal dimensions).
        let laplacian_null_space = match (refined_laplacian_null, &laplacian) {
            (Some(basis), _) => Some(basis),
            (None, Some(l)) if !l.ambiguous && persistent == Some(true) => {
                rigidity_null_space.clone()
            }
            _ => None,
        };
        let null_space_reason = match (&rigidity_null_space, &laplacian_null_space) {
            (Some(_), Some(_)) => None,
            (Some(_), None) if laplacian.is_none() => Some("persistence not computed".into()),
            _ => Some(
                "the sparse path computes null vectors only when its decision is unambiguous and rests on the \
                 trivial motions or on the few small singular values it refined; use method='dense' where it fits"
                    .into(),
            ),
        };
        Ok(Analysis {
            method: Method::Sparse,
            rigidity: Decision::Sparse(rigidity),
            laplacian: laplacian.map(Decision::Sparse),
            rigidity_null_space,
            laplacian_null_space,
            null_space_reason,
            trivial_motions: k,
            rigid_rank,
            infinitesimally_rigid,
            persistent,
            undirected,
            ambiguous,
            notes,
            sparse: Some(SparseDetails {
                rigidity_eigenvalues,
                kappa,
                factorizations,
                max_factor_entries,
                orderings,
            }),
        })
    }
}

/// What the rigidity side of `SparsePlan::run` hands on to the persistence decision.
struct RigiditySide {
    /// The structural persistence test's local kernels (directed formations with persistence).
    structure: Option<crate::persistence_test::LocalDefects>,
    /// rank R_B, in R_B's units.
    rigidity: InertiaDecision,
    factorizations: usize,
    /// Null(R_B): the trivial motions when the decision rests on them, else the refined basis.
    null_space: Option<Mat<f64>>,
    /// R_B has a kept singular value below sqrt(rtol) sigma_max (only asked when kappa > 0).
    has_small_kept: bool,
    max_factor_entries: usize,
    ordering: OrderingChoice,
}

/// The rigidity decision of `SparsePlan::run` from M's counter (M = G, the Gram of scale * R_B),
/// its refinement, and the structural persistence count on M when `with_structure`. Consumes the
/// counter, so that its factorizations' memory goes when the decision is made.
fn rigidity_side(
    f: &Formation,
    rigidity_count: SingularValueCounter,
    (scale, lambda_max): (f64, f64),
    (rtol, window): (f64, f64),
    with_structure: bool,
    k: &Mat<f64>,
) -> Result<RigiditySide> {
    let known_null = k.ncols();
    // The decision is reported in R_B's units (`rescaled` below), its notes too.
    let rigidity_count = rigidity_count.reported_in_units(1.0 / scale);
    // The structural persistence test (`persistence_test`): the local kernels K_i
    // decide outright when kappa = 0; otherwise a dropped L_B count is trusted only
    // when R_B has no kept singular value below sqrt(rtol) sigma_max (else L_B's small
    // values may be products of R_B's and the local angles, not zeros). That count on
    // M does not depend on the rank decision: it runs beside it when memory allows
    // (large formations factor on one core).
    let structure =
        with_structure.then(|| crate::persistence_test::local_defects(f, rtol, window, false));
    let persistence_shift = rtol.sqrt() * lambda_max.sqrt();
    let needs_persistence_count = structure.as_ref().is_some_and(|l| l.kappa > 0);
    let (decided, mut persistence_count) =
        if needs_persistence_count && rigidity_count.two_counts_fit() {
            rigidity_count.counter.prepare();
            let (decided, count) = crate::interrupt::join(
                || rigidity_count.decide(lambda_max.sqrt(), rtol, window, known_null),
                || rigidity_count.count_or_unresolved(persistence_shift),
            );
            (decided, Some(count))
        } else {
            (
                rigidity_count.decide(lambda_max.sqrt(), rtol, window, known_null),
                None,
            )
        };
    let (rigidity, mut factorizations) = decided?;
    let (rigidity, refined_rigidity_null) = if rigidity.resolution.is_some() && rigidity.ambiguous {
        let mut scaled = rigidity_matrix(f);
        scaled.data.iter_mut().for_each(|x| *x *= scale);
        rigidity_count.refine(rigidity, &scaled)?
    } else {
        (rigidity, None)
    };
    // Back to R_B's units (G is the Gram of scale * R_B).
    let rigidity = rigidity.rescaled(1.0 / scale);
    // Null(R_B): the trivial motions when the decision rests on them, else the refined basis.
    let rigidity_null_space = match refined_rigidity_null {
        Some(basis) => Some(basis),
        None if !rigidity.ambiguous && rigidity.nullity() == known_null => Some(k.clone()),
        None => None,
    };
    let rigidity_has_small_kept = match &structure {
        Some(l) if l.kappa > 0 && rigidity.rank > 0 => {
            let k = rigidity.rows.min(rigidity.cols);
            let c = persistence_count
                .take()
                .unwrap_or_else(|| rigidity_count.count_or_unresolved(persistence_shift));
            factorizations += 1;
            c.ratio > CERTIFY_FRACTION || c.below > k - rigidity.rank.min(k)
        }
        _ => false,
    };
    let max_factor_entries = rigidity_count.factor_entries();
    let ordering = OrderingChoice::of("M", &rigidity_count);
    Ok(RigiditySide {
        structure,
        rigidity,
        factorizations,
        null_space: rigidity_null_space,
        has_small_kept: rigidity_has_small_kept,
        max_factor_entries,
        ordering,
    })
}

/// Sparse verdicts: singular values of R_B and L_B counted by inertia (module docs). The cut
/// `rtol` and the window mean what they mean on the dense path (relative to sigma_max of R_B and
/// L_B); cuts the factorizations cannot resolve give ambiguous decisions that say so.
pub fn analyze_sparse_with(f: &Formation, options: SparseOptions) -> Result<Analysis> {
    SparsePlan::build(f, options, false)?.run(f)
}

/// G = (c R_B)^T (c R_B) with c the shortest edge length, and c (1 for an empty graph).
pub fn rigidity_gram(f: &Formation) -> (BlockSymmetric, f64) {
    let lengths = f.edge_lengths();
    let c = lengths.iter().cloned().fold(f64::INFINITY, f64::min);
    let c = if c.is_finite() && c > 0.0 { c } else { 1.0 };
    let weights: Vec<f64> = lengths.iter().map(|&l| (c / l) * (c / l)).collect();
    (weighted_bearing_gram(f, &weights), c)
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

    /// The lower triangle as a `SymmetricLower` (the inertia counter's input).
    pub fn to_symmetric_lower(&self) -> Result<SymmetricLower> {
        let (col_ptr, row_idx, vals) = self.lower_csc(0.0);
        SymmetricLower::from_lower_csc(self.dim, col_ptr, row_idx, vals)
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

/// P_k of edge k, row-major.
fn edge_projection(f: &Formation, k: usize) -> Vec<f64> {
    let d = f.d();
    let mut p = vec![0.0; d * d];
    // From the unit bearing: e e^T / |e|^2 of the raw edge vector under- or overflows for
    // coordinates ~1e+-200.
    projection_into(&f.bearings()[k * d..(k + 1) * d], &mut p);
    p
}

/// M = R~^T R~: every edge (i, j) adds P at (i,i), (j,j) and -P at (i,j), (j,i) (assembled by
/// `weighted_bearing_gram`).
pub fn symmetric_bearing_laplacian(f: &Formation) -> BlockSymmetric {
    weighted_bearing_gram(f, &vec![1.0; f.m()])
}

/// sum_k w_k (e_i - e_j)(e_i - e_j)^T ⊗ P_k: the Gram of diag(sqrt(w_k)) R~.
///
/// Assembled column by column of agents, in parallel: column c's blocks come from c's out-edges
/// and in-edges, so no two columns write the same block. Within a block the contributions are
/// added in the order of the tail agents (a tail's own out-edges summed first), the order of a
/// star-by-star assembly, so every entry is the same float sum whatever the thread count.
fn weighted_bearing_gram(f: &Formation, weights: &[f64]) -> BlockSymmetric {
    let (n, d) = (f.n(), f.d());
    let edges = f.edges();
    // In-edges of each agent, ordered by tail, then by the tail's out-edge order (counting sort).
    let mut in_ptr = vec![0usize; n + 1];
    for e in edges {
        in_ptr[e[1] + 1] += 1;
    }
    for i in 0..n {
        in_ptr[i + 1] += in_ptr[i];
    }
    let mut in_edges = vec![0usize; edges.len()];
    let mut next = in_ptr.clone();
    for i in 0..n {
        for &k in f.out_edges(i) {
            let j = edges[k][1];
            in_edges[next[j]] = k;
            next[j] += 1;
        }
    }
    drop(next);
    let ins = |c: usize| &in_edges[in_ptr[c]..in_ptr[c + 1]];
    // Column c's block rows: c, its out-neighbours and in-neighbours, sorted, once each.
    let pattern_into = |c: usize, rows: &mut Vec<usize>| {
        rows.clear();
        rows.push(c);
        rows.extend(f.out_edges(c).iter().map(|&k| edges[k][1]));
        rows.extend(ins(c).iter().map(|&k| edges[k][0]));
        rows.sort_unstable();
        rows.dedup();
    };
    let sizes: Vec<usize> = (0..n)
        .into_par_iter()
        .with_min_len(1024)
        .map_init(Vec::new, |rows, c| {
            pattern_into(c, rows);
            rows.len()
        })
        .collect();
    let mut nbr_ptr = Vec::with_capacity(n + 1);
    nbr_ptr.push(0usize);
    for &size in &sizes {
        nbr_ptr.push(nbr_ptr.last().copied().unwrap_or(0) + size);
    }
    drop(sizes);
    let total = nbr_ptr[n];
    let (dd, chunk) = (d * d, 4096usize);
    let mut nbr = vec![0usize; total];
    let mut blocks = vec![0.0; total * dd];
    // Disjoint slices of `nbr` and `blocks` per chunk of columns.
    let mut pieces = Vec::with_capacity(n.div_ceil(chunk));
    let (mut nbr_rest, mut blocks_rest) = (nbr.as_mut_slice(), blocks.as_mut_slice());
    for c0 in (0..n).step_by(chunk) {
        let len = nbr_ptr[(c0 + chunk).min(n)] - nbr_ptr[c0];
        let (a, rest) = std::mem::take(&mut nbr_rest).split_at_mut(len);
        let (b, brest) = std::mem::take(&mut blocks_rest).split_at_mut(len * dd);
        pieces.push((c0, a, b));
        nbr_rest = rest;
        blocks_rest = brest;
    }
    pieces
        .into_par_iter()
        .for_each(|(c0, nbr_piece, block_piece)| {
            let (mut p, mut own, mut rows) = (vec![0.0; dd], vec![0.0; dd], Vec::new());
            for c in c0..(c0 + chunk).min(n) {
                let base = nbr_ptr[c];
                let len = nbr_ptr[c + 1] - base;
                let col_rows = &mut nbr_piece[base - nbr_ptr[c0]..][..len];
                let col_blocks = &mut block_piece[(base - nbr_ptr[c0]) * dd..][..len * dd];
                pattern_into(c, &mut rows);
                col_rows.copy_from_slice(&rows);
                let slot = |r: usize| {
                    col_rows
                        .binary_search(&r)
                        .expect("the pattern holds every neighbour")
                };
                let diag = slot(c);
                // Adds -w_k P_k to block (r, c) and, for an in-edge, w_k P_k to the diagonal block.
                let add_edge =
                    |blocks: &mut [f64], k: usize, r: usize, to_diag: bool, p: &mut [f64]| {
                        projection_into(f.bearing(k), p);
                        let at = slot(r);
                        for (x, &v) in p.iter().enumerate() {
                            let v = weights[k] * v;
                            blocks[at * dd + x] += 0.0 - v;
                            if to_diag {
                                blocks[diag * dd + x] += v;
                            }
                        }
                    };
                let in_c = ins(c);
                let split = in_c.partition_point(|&k| edges[k][0] < c);
                for &k in &in_c[..split] {
                    add_edge(col_blocks, k, edges[k][0], true, &mut p);
                }
                // Agent c's own star: its out-edges' P summed first, then added to the diagonal.
                own.iter_mut().for_each(|v| *v = 0.0);
                for &k in f.out_edges(c) {
                    add_edge(col_blocks, k, edges[k][1], false, &mut p);
                    for (o, &v) in own.iter_mut().zip(p.iter()) {
                        *o += weights[k] * v;
                    }
                }
                for (x, &v) in own.iter().enumerate() {
                    col_blocks[diag * dd + x] += v;
                }
                for &k in &in_c[split..] {
                    add_edge(col_blocks, k, edges[k][0], true, &mut p);
                }
            }
        });
    BlockSymmetric {
        dim: n * d,
        d,
        nbr_ptr,
        nbr,
        blocks,
    }
}

/// Estimate of the largest |eigenvalue| of a symmetric operator by the Lanczos three-term
/// recurrence (matvecs only, three vectors of memory). In floating point the Ritz values stay
/// inside the spectrum's hull (to rounding) even without reorthogonalization, so the estimate is a
/// lower bound that converges fast for the extreme eigenvalues; lost orthogonality only produces
/// repeated copies of converged Ritz values, which do not change the maximum. One interrupt
/// checkpoint per step (a matvec: ~0.1 s at 10^6 agents).
pub fn largest_abs_eigenvalue(
    n: usize,
    matvec: &dyn Fn(&[f64]) -> Vec<f64>,
    steps: usize,
) -> Result<f64> {
    let steps = steps.min(n);
    let mut rng = XorShift(0x9E37_79B9_7F4A_7C15);
    let mut v: Vec<f64> = (0..n).map(|_| rng.next_f64() - 0.5).collect();
    normalize(&mut v);
    let mut previous = vec![0.0; n];
    let mut alpha = Vec::new();
    let mut beta: Vec<f64> = Vec::new();
    for _ in 0..steps {
        crate::interrupt::check()?;
        let mut w = matvec(&v);
        if let Some(&b) = beta.last() {
            axpy(-b, &previous, &mut w);
        }
        let al = dot(&w, &v);
        axpy(-al, &v, &mut w);
        alpha.push(al);
        let b = dot(&w, &w).sqrt();
        if b <= 1e-14 * al.abs().max(1e-300) {
            break;
        }
        beta.push(b);
        w.iter_mut().for_each(|x| *x /= b);
        previous = std::mem::replace(&mut v, w);
    }
    let k = alpha.len();
    let t = Mat::from_fn(k, k, |r, c| {
        if r == c {
            alpha[r]
        } else if r + 1 == c {
            beta[r]
        } else if c + 1 == r {
            beta[c]
        } else {
            0.0
        }
    });
    let ev = t
        .self_adjoint_eigenvalues(Side::Lower)
        .unwrap_or_else(|_| alpha.clone());
    Ok(ev.iter().fold(0.0, |m: f64, x| m.max(x.abs())))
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

fn axpy(c: f64, x: &[f64], y: &mut [f64]) {
    y.par_iter_mut()
        .zip(x)
        .with_min_len(8192)
        .for_each(|(yi, xi)| *yi += c * xi);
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
                let c: f64 = dot(
                    x.col(i).try_as_col_major().unwrap().as_slice(),
                    x.col(j).try_as_col_major().unwrap().as_slice(),
                );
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
            let fnrm: f64 = (0..x.nrows())
                .map(|t| fresh[(t, 0)].powi(2))
                .sum::<f64>()
                .sqrt();
            for t in 0..x.nrows() {
                x[(t, j)] = fresh[(t, 0)] / fnrm;
            }
        }
    }
    r
}

/// Dense fallback for small matrices: the `wanted` smallest eigenvalues of
/// (I - K K^T) A (I - K K^T) beyond the `known` deflated zeros, normalized by `scale`.
fn dense_small_eigenvalues(
    a: &BlockSymmetric,
    k: &Mat<f64>,
    scale: f64,
    wanted: usize,
) -> Result<Vec<f64>> {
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
    llt: &CheckedLlt,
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
        crate::interrupt::check()?;
        let mut w = basis[j].clone();
        llt.solve_in_place(w.as_mut());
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
        let evd = h
            .self_adjoint_eigen(Side::Upper)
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
    use crate::analysis::{analyze_dense, csr_to_dense};
    use crate::assembly::{rigidity_matrix, unscaled_rigidity_matrix};

    fn inertia(d: &Decision) -> &InertiaDecision {
        match d {
            Decision::Sparse(s) => s,
            Decision::Dense(_) => panic!("expected a sparse decision"),
        }
    }
    fn rig(a: &Analysis) -> &InertiaDecision {
        inertia(&a.rigidity)
    }
    fn lap(a: &Analysis) -> &InertiaDecision {
        inertia(a.laplacian.as_ref().expect("laplacian decided"))
    }
    fn details(a: &Analysis) -> &SparseDetails {
        a.sparse.as_ref().expect("sparse details")
    }
    /// The old sparse defaults (cut 1e-6, window 10): counts resolvable directly.
    fn resolvable() -> SparseOptions {
        SparseOptions {
            rtol: 1e-6,
            window: 10.0,
            ..Default::default()
        }
    }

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

    /// The shared AMD order (`AgentOrders::amd`) is the one each matrix's own quotient AMD
    /// would give: the quotient graphs of M and J(L_B) are the agent graph, list for list.
    #[test]
    fn quotient_graphs_of_m_and_j_are_the_agent_graph() {
        for (seed, d) in [(3, 2), (4, 3), (5, 2)] {
            let f = random_formation(seed, 14, d, 0.15);
            let agents = AgentGraph::from_edges(f.n(), f.edges());
            let (g, _) = rigidity_gram(&f);
            let m = g.to_symmetric_lower().unwrap();
            let m_groups: Vec<usize> = (0..m.dim).map(|u| u / d).collect();
            let jw = jordan_wielandt(&bearing_laplacian(&f)).unwrap();
            let j_groups = jordan_wielandt_groups(f.n(), d);
            for (matrix, groups) in [(&m, &m_groups), (&jw, &j_groups)] {
                let q = InertiaCounter::quotient_graph(matrix, groups, f.n());
                assert_eq!((&q.ptr, &q.adj), (&agents.ptr, &agents.adj), "seed {seed}");
            }
            let amd = crate::ordering::amd_order(&agents).unwrap();
            let orders = agent_orders(&f, SparseOrdering::Auto).unwrap();
            assert_eq!(orders.amd.as_deref(), Some(amd.as_slice()));
        }
    }

    /// Each agent measures its `k` nearest neighbours (brute force).
    fn knn_formation(seed: u64, n: usize, d: usize, k: usize) -> Formation {
        let mut rng = XorShift(seed.wrapping_mul(0x2545_F491_4F6C_DD1D) | 1);
        let p: Vec<f64> = (0..n * d).map(|_| rng.next_f64()).collect();
        let mut e = Vec::new();
        for i in 0..n {
            let mut dist: Vec<(f64, usize)> = (0..n)
                .filter(|&j| j != i)
                .map(|j| {
                    (
                        (0..d)
                            .map(|a| (p[i * d + a] - p[j * d + a]).powi(2))
                            .sum::<f64>(),
                        j,
                    )
                })
                .collect();
            dist.sort_by(|a, b| a.0.partial_cmp(&b.0).unwrap());
            for &(_, j) in dist.iter().take(k) {
                e.extend_from_slice(&[i as i64, j as i64]);
            }
        }
        Formation::new(p, d, &e).unwrap()
    }

    /// Jittered side^3 lattice with edges to the +x, +y, +z and +diagonal neighbours.
    fn lattice_formation(side: usize, seed: u64) -> Formation {
        let mut rng = XorShift(seed | 1);
        let id = |x: usize, y: usize, z: usize| ((x * side + y) * side + z) as i64;
        let (mut p, mut e) = (Vec::new(), Vec::new());
        for x in 0..side {
            for y in 0..side {
                for z in 0..side {
                    p.extend([x, y, z].map(|c| c as f64 + 0.05 * (rng.next_f64() - 0.5)));
                    for (dx, dy, dz) in [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1)] {
                        if x + dx < side && y + dy < side && z + dz < side {
                            e.extend([id(x, y, z), id(x + dx, y + dy, z + dz)]);
                        }
                    }
                }
            }
        }
        Formation::new(p, 3, &e).unwrap()
    }

    #[test]
    fn orderings_give_the_same_counts_and_auto_takes_the_cheaper() {
        let analyses: Vec<(SparseOrdering, Analysis)> = [
            SparseOrdering::NestedDissection,
            SparseOrdering::Amd,
            SparseOrdering::Auto,
            SparseOrdering::Metis,
        ]
        .into_iter()
        .map(|ordering| {
            let options = SparseOptions {
                ordering,
                rigidity_eigenvalue: false,
                ..resolvable()
            };
            (
                ordering,
                analyze_sparse_with(&lattice_formation(6, 3), options).unwrap(),
            )
        })
        .collect();
        let counts = |a: &Analysis| {
            (
                rig(a).below_lower,
                rig(a).below_upper,
                lap(a).below_lower,
                lap(a).below_upper,
            )
        };
        let flops = |a: &Analysis, k: usize| details(a).orderings[k].flops;
        let (nd, amd, auto, metis) = (
            &analyses[0].1,
            &analyses[1].1,
            &analyses[2].1,
            &analyses[3].1,
        );
        assert_eq!(counts(nd), counts(amd));
        assert_eq!(counts(nd), counts(auto));
        assert_eq!(counts(nd), counts(metis));
        assert!(
            details(nd).orderings[1].ordering == "nested dissection"
                && details(amd).orderings[1].ordering == "AMD"
                && details(metis).orderings[1].ordering == "METIS nested dissection"
        );
        for k in 0..2 {
            // The lattice is in R^3: Auto analyses METIS's order too.
            assert_eq!(
                flops(auto, k),
                flops(nd, k).min(flops(amd, k)).min(flops(metis, k)),
                "{:?}",
                details(auto).orderings
            );
        }
    }

    #[test]
    fn nested_dissection_is_cheaper_for_the_jordan_wielandt_matrix_of_a_large_lattice() {
        // Symbolic analyses only (n = 20^3): measured 2.4x fewer flops at n = 1e4, 4x at 1e5.
        let f = lattice_formation(20, 5);
        let (n, d) = (f.n(), f.d());
        let jw = jordan_wielandt(&bearing_laplacian(&f)).unwrap();
        let group_of = jordan_wielandt_groups(n, d);
        let order = agent_orders(&f, SparseOrdering::Auto).unwrap();
        let cost = |choice| jordan_wielandt_ordering(&jw, &group_of, n, &order, choice).1;
        let (nd, amd) = (
            cost(SparseOrdering::NestedDissection),
            cost(SparseOrdering::Amd),
        );
        assert!(
            nd < 0.8 * amd,
            "nested dissection {nd:.3e} vs AMD {amd:.3e}"
        );
    }

    /// The ordering `choice` keeps for J(L_B) and its multiply-adds (symbolic analyses only).
    fn jordan_wielandt_ordering(
        jw: &SymmetricLower,
        group_of: &[usize],
        n: usize,
        orders: &AgentOrders,
        choice: SparseOrdering,
    ) -> (&'static str, f64) {
        InertiaCounter::new_grouped_best(jw, group_of, n, &ordering_candidates(choice, orders))
            .unwrap()
            .ordering()
    }

    #[test]
    fn a_lower_end_count_made_beside_the_rigidity_decision_is_the_one_decide_would_make() {
        let (_, counter, sigma_max) = knn4_laplacian_counter(400, 7);
        let (rtol, window, known) = (1e-10, 100.0, 4);
        let lower_end = rtol * sigma_max / window;
        let (plain, made) = counter.decide(sigma_max, rtol, window, known).unwrap();
        let first = counter.count_or_unresolved(lower_end);
        let (early, made_early) = counter
            .decide_from(Some(first), sigma_max, rtol, window, known)
            .unwrap();
        assert_eq!((early, made_early), (plain.clone(), made));
        // The given count is the one used (a certified one, made up, decides the lower end) ...
        let made_up = Count {
            below: known + 5,
            shift: lower_end,
            ratio: 0.0,
            fatal: None,
        };
        let (used, _) = counter
            .decide_from(Some(made_up.clone()), sigma_max, rtol, window, known)
            .unwrap();
        assert_eq!(used.below_lower, known + 5);
        // ... but not a count at another shift.
        let elsewhere = Count {
            shift: 2.0 * lower_end,
            ..made_up
        };
        let (ignored, _) = counter
            .decide_from(Some(elsewhere), sigma_max, rtol, window, known)
            .unwrap();
        assert_eq!(ignored, plain);
    }

    #[test]
    fn a_search_started_at_the_predicted_resolution_saves_the_lower_end_count_and_counts_exactly() {
        let (f, mut counter, sigma_max) = knn4_laplacian_counter(300, 5);
        let (rtol, window, known) = (1e-10, 100.0, 4);
        let lower_end = rtol * sigma_max / window;
        // Small factorizations start at the lower end, which is not resolvable here.
        assert_eq!(counter.first_shift(sigma_max, rtol, window), lower_end);
        let (plain, made) = counter.decide(sigma_max, rtol, window, known).unwrap();
        assert!(
            plain.backward_error_ratios[0] > CERTIFY_FRACTION,
            "{plain:?}"
        );
        counter.predicted_start_min_flops = 0.0;
        let predicted = counter.first_shift(sigma_max, rtol, window);
        let expected =
            sigma_max * (PREDICTED_RATIO_CONSTANT * f64::EPSILON / RESOLUTION_TARGET).sqrt();
        assert_eq!(predicted, expected);
        assert!(predicted > lower_end);
        let (early, made_early) = counter.decide(sigma_max, rtol, window, known).unwrap();
        // One factorization fewer, certified, and the search's resolution at or above the
        // prediction, never below it.
        assert_eq!(made_early + 1, made, "{early:?}\n{plain:?}");
        assert!(early.certified && early.resolution.is_some_and(|r| r >= predicted / 1.2));
        assert!(early
            .note
            .as_deref()
            .unwrap()
            .contains("predicted resolution"));
        // The counts are the exact numbers of singular values below their shifts.
        let sv = singular_values(&bearing_laplacian(&f));
        let below = |s: f64| sv.iter().filter(|&&x| x < s).count();
        assert_eq!(early.below_lower, below(early.lower_shift), "{early:?}");
        assert_eq!(early.below_upper, below(early.upper_shift), "{early:?}");
        assert_eq!(plain.below_lower, below(plain.lower_shift), "{plain:?}");
        // Same verdict as the search from the lower end, when nothing lies between their
        // resolutions.
        let (r_plain, r_early) = (plain.resolution.unwrap(), early.resolution.unwrap());
        if below(r_plain) == below(r_early) {
            assert_eq!(
                (early.rank, early.ambiguous, early.certified),
                (plain.rank, plain.ambiguous, plain.certified)
            );
        }
        // Placing the small singular values keeps the remark on where the counts started.
        let (refined, _) = counter
            .refine(early.clone(), &bearing_laplacian(&f))
            .unwrap();
        assert!(
            refined
                .note
                .as_deref()
                .unwrap()
                .contains("predicted resolution"),
            "{refined:?}"
        );
        // A first count made beforehand at the predicted shift is the one used.
        let first = counter.count_or_unresolved(predicted);
        let (given, made_given) = counter
            .decide_from(Some(first), sigma_max, rtol, window, known)
            .unwrap();
        assert_eq!((given, made_given), (early, made_early));
    }

    #[test]
    fn an_interrupt_during_the_counts_ends_the_decision_without_retries() {
        // Interrupted (like a factorization that does not fit in memory) does not depend on the
        // shift: the first failed count ends the search, and the error reaches the caller
        // (before: every retry and search step failed too, and an ambiguous decision came back).
        let (_, counter, sigma_max) = knn4_laplacian_counter(200, 3);
        let stop = || true;
        let decided =
            crate::interrupt::with_interrupt(&stop, || counter.decide(sigma_max, 1e-10, 100.0, 4));
        assert_eq!(decided, Err(BearingError::Interrupted));
        // Not stale afterwards: the same counter decides once the interrupt is gone.
        assert!(
            counter
                .decide(sigma_max, 1e-10, 100.0, 4)
                .unwrap()
                .0
                .certified
        );
    }

    #[test]
    fn a_factorization_refused_for_memory_ends_the_search_and_the_note_says_why() {
        // TooLarge does not depend on the shift either: one refused attempt, no search steps
        // (at 2e5 lattice agents in R^3, J(L_B) needs 2.5e10 bytes; every retry was refused
        // the same way before), and the note names the refusal instead of counts never made.
        let (_, mut counter, sigma_max) = knn4_laplacian_counter(200, 3);
        counter.counter.set_memory_budget(1000);
        let (decision, made) = counter.decide(sigma_max, 1e-10, 100.0, 4).unwrap();
        assert_eq!(made, 1, "{decision:?}");
        assert!(!decision.certified && decision.ambiguous, "{decision:?}");
        let note = decision_note("L_B (from J(L_B))", &decision).unwrap();
        assert!(
            note.contains("no factorization could be made")
                && note.contains("bytes of working memory")
                && !note.contains("counted shifts"),
            "{note}"
        );
    }

    #[test]
    fn rigidity_notes_give_shifts_in_the_units_of_r_b() {
        // Shortest edge ~1e-2 here: M counts scale * R_B, its decision is reported in R_B's units,
        // and so are the numbers in its note (they were in M's units).
        for f in [knn4_cube_formation(300, 5), lattice_formation(4, 3)] {
            let (_, scale) = rigidity_gram(&f);
            let a = analyze_sparse(&f).unwrap();
            let r = rig(&a);
            let note = r.note.as_deref().unwrap();
            let resolution = r.resolution.expect("default rtol: below the resolution");
            assert!(note.contains(&format!("{resolution:.3e}")), "{note}");
            assert!(
                !note.contains(&format!("{:.3e}", resolution * scale)),
                "{note}"
            );
            if note.contains("lower end") {
                assert!(
                    note.contains(&format!("{:.3e}", r.tolerance / r.window)),
                    "{note}"
                );
            }
        }
    }

    /// The J(L_B) counter of `knn4_cube_formation(n, seed)` (default ordering), and sigma_max.
    fn knn4_laplacian_counter(n: usize, seed: u64) -> (Formation, SingularValueCounter, f64) {
        let f = knn4_cube_formation(n, seed);
        let orders = agent_orders(&f, SparseOrdering::Auto).unwrap();
        let (counter, sigma_max) = laplacian_counter(&f, SparseOrdering::Auto, &orders).unwrap();
        (f, counter, sigma_max)
    }

    /// Random points in the unit cube, each agent sensing its 4 nearest (benches' knn4).
    fn knn4_cube_formation(n: usize, seed: u64) -> Formation {
        let mut rng = XorShift(seed | 1);
        let p: Vec<f64> = (0..3 * n).map(|_| rng.next_f64()).collect();
        let mut e = Vec::new();
        for i in 0..n {
            let mut near: Vec<(f64, usize)> = (0..n)
                .filter(|&j| j != i)
                .map(|j| {
                    let d2: f64 = (0..3).map(|a| (p[3 * i + a] - p[3 * j + a]).powi(2)).sum();
                    (d2, j)
                })
                .collect();
            near.select_nth_unstable_by(3, |a, b| a.0.total_cmp(&b.0));
            for &(_, j) in &near[..4] {
                e.extend([i as i64, j as i64]);
            }
        }
        Formation::new(p, 3, &e).unwrap()
    }

    #[test]
    fn metis_orders_a_3d_knn_digraph_with_fewer_flops_than_nested_dissection_and_amd() {
        // Symbolic analyses only. Measured for J(L_B): n = 1e4, METIS 1.40e9 multiply-adds
        // against AMD's 2.45e9 (the geometric order more); n = 1e5, 1.63e11 against 4.80e11.
        let f = knn4_cube_formation(6000, 11);
        let (n, d) = (f.n(), f.d());
        let orders = agent_orders(&f, SparseOrdering::Metis).unwrap();
        let metis = orders.metis.as_ref().unwrap();
        let mut seen = vec![false; n];
        assert!(metis
            .iter()
            .all(|&a| !std::mem::replace(&mut seen[a], true)));
        let jw = jordan_wielandt(&bearing_laplacian(&f)).unwrap();
        let group_of = jordan_wielandt_groups(n, d);
        let cost = |choice| jordan_wielandt_ordering(&jw, &group_of, n, &orders, choice);
        let (metis, nd, amd) = (
            cost(SparseOrdering::Metis),
            cost(SparseOrdering::NestedDissection),
            cost(SparseOrdering::Amd),
        );
        assert_eq!(metis.0, "METIS nested dissection");
        assert!(
            metis.1 < 0.8 * nd.1.min(amd.1),
            "METIS {:.3e}, nested dissection {:.3e}, AMD {:.3e}",
            metis.1,
            nd.1,
            amd.1
        );
        // Auto in R^3 includes METIS's order and keeps it here.
        assert_eq!(cost(SparseOrdering::Auto), metis);
    }

    #[test]
    fn sparse_lattice_ranks_match_the_dense_svd() {
        let f = lattice_formation(5, 8);
        let options = SparseOptions {
            ordering: SparseOrdering::NestedDissection,
            ..resolvable()
        };
        let s = analyze_sparse_with(&f, options).unwrap();
        assert_counts_match_svd(&f, &s);
        let s = analyze_sparse(&f).unwrap();
        assert_counts_match_svd(&f, &s);
    }

    fn singular_values(b: &Csr) -> Vec<f64> {
        csr_to_dense(b).unwrap().singular_values().unwrap()
    }

    /// The counts equal the numbers of dense singular values of R_B and L_B below the shifts
    /// actually used (exact check of the counting), and certified counts are exact.
    fn assert_counts_match_svd(f: &Formation, s: &Analysis) {
        let d = f.d();
        let mut rb = singular_values(&rigidity_matrix(f));
        rb.truncate(((d - 1) * f.m()).min(d * f.n()));
        let lb = singular_values(&bearing_laplacian(f));
        let mut decisions = vec![(rig(s), rb)];
        if let Some(Decision::Sparse(l)) = &s.laplacian {
            if !s.undirected {
                decisions.push((l, lb));
            }
        }
        for (dec, sv) in decisions {
            assert!(dec.certified, "{dec:?}");
            let count = |shift: f64| sv.iter().filter(|&&x| x < shift).count();
            assert_eq!(
                (dec.below_lower, dec.below_upper),
                (count(dec.lower_shift), count(dec.upper_shift)),
                "{dec:?} {sv:?}"
            );
            if let Some(smax) = sv.first() {
                // Lanczos lower bound; the cut only needs it to ~1e-3 (the window is a factor 10).
                assert!(
                    dec.sigma_max <= smax * (1.0 + 1e-12) && dec.sigma_max > smax * (1.0 - 1e-3),
                    "{} vs {smax}",
                    dec.sigma_max
                );
            }
            if !dec.ambiguous {
                let structural = dec.cols.min(dec.rows) - sv.len().min(dec.cols.min(dec.rows));
                assert_eq!(
                    dec.rank,
                    sv.len() - count(dec.tolerance).min(sv.len()) - structural,
                    "{dec:?}"
                );
            }
        }
    }

    /// Counts exact, and the verdicts equal the dense path's whenever neither is ambiguous.
    /// Returns whether the verdicts were compared.
    fn check_against_dense(f: &Formation) -> bool {
        let mut compared = false;
        for options in [SparseOptions::default(), resolvable()] {
            let sparse = analyze_sparse_with(f, options).unwrap();
            assert_counts_match_svd(f, &sparse);
            let dense = analyze_dense(f, options.rtol).unwrap();
            if dense.ambiguous || sparse.ambiguous {
                continue;
            }
            assert_eq!(sparse.rigidity.rank(), dense.rigidity.rank(), "rank R_B");
            assert_eq!(
                sparse.laplacian.as_ref().unwrap().rank(),
                dense.laplacian.as_ref().unwrap().rank(),
                "rank L_B"
            );
            assert_eq!(sparse.infinitesimally_rigid, dense.infinitesimally_rigid);
            assert_eq!(sparse.persistent, dense.persistent);
            compared = true;
        }
        compared
    }

    #[test]
    fn lanczos_estimate_is_a_tight_lower_bound_of_the_largest_abs_eigenvalue() {
        // Path Laplacian tridiag(-1, 2, -1) of size n: lambda_max = 2 + 2 cos(pi / (n + 1)); and a
        // diagonal matrix whose largest |eigenvalue| is negative and nearly repeated.
        let n = 3000;
        let path = |x: &[f64]| -> Vec<f64> {
            (0..n)
                .map(|i| {
                    2.0 * x[i]
                        - if i > 0 { x[i - 1] } else { 0.0 }
                        - if i + 1 < n { x[i + 1] } else { 0.0 }
                })
                .collect()
        };
        let exact = 2.0 + 2.0 * (std::f64::consts::PI / (n as f64 + 1.0)).cos();
        let est = largest_abs_eigenvalue(n, &path, LANCZOS_STEPS).unwrap();
        assert!(
            est <= exact * (1.0 + 1e-12) && est > exact * (1.0 - 1e-3),
            "{est} vs {exact}"
        );
        let diag: Vec<f64> = (0..n)
            .map(|i| -3.0 + 5.0 * (i as f64 / n as f64).powi(3))
            .collect();
        let est = largest_abs_eigenvalue(
            n,
            &|x: &[f64]| x.iter().zip(&diag).map(|(a, b)| a * b).collect(),
            LANCZOS_STEPS,
        )
        .unwrap();
        // A clustered end converges slower: 60 steps still give 2e-4 here (the cut needs ~1e-2).
        assert!(
            est <= 3.0 * (1.0 + 1e-12) && est > 3.0 * (1.0 - 1e-3),
            "{est}"
        );
    }

    /// The Gram's parallel loop over agents is the first to ask a fresh formation for its
    /// bearings, whose cache fills with a parallel loop of its own: with `OnceLock::get_or_init`
    /// a worker that re-entered it from a stolen piece of the outer loop waited for itself
    /// (the Python sparse analysis of this formation hung in 2 of 4 runs with 3 threads; gdb
    /// showed that stack). The hang depends on the scheduling: this test did not hit it in the
    /// few runs made with `get_or_init` back in place, so it guards, it does not reproduce.
    #[test]
    fn the_gram_of_a_fresh_formation_does_not_deadlock() {
        crate::once::tests::finishes_in_a_pool(3, || {
            let n = 12_000usize;
            let mut state = 7u64;
            let positions: Vec<f64> = (0..3 * n)
                .map(|_| {
                    state ^= state << 13;
                    state ^= state >> 7;
                    state ^= state << 17;
                    (state >> 11) as f64 / (1u64 << 53) as f64
                })
                .collect();
            let edges: Vec<i64> = (0..n as i64)
                .flat_map(|i| {
                    [1, 7, 49, 343]
                        .into_iter()
                        .flat_map(move |k| [i, (i + k) % n as i64])
                })
                .collect();
            for _ in 0..12 {
                let f = Formation::new(positions.clone(), 3, &edges).unwrap();
                let (gram, _) = rigidity_gram(&f);
                assert_eq!(gram.dim, 3 * n);
            }
        });
    }

    /// sigma_max sets every shift of a rank decision, so its estimate must not change with the
    /// thread count or from run to run (rayon's own `sum()` follows work stealing: the dot
    /// products of 200 000 entries did, in the last bits, and the evidence with them).
    #[test]
    fn lanczos_estimate_is_the_same_on_any_number_of_threads() {
        let n = 200_000;
        let diag: Vec<f64> = (0..n)
            .map(|i| 1.0 + ((i * 7919) % n) as f64 / n as f64)
            .collect();
        let matvec = |x: &[f64]| -> Vec<f64> {
            (0..n)
                .map(|i| diag[i] * x[i] - 0.3 * (x[(i + 1) % n] + x[(i + n - 1) % n]))
                .collect()
        };
        let estimate = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| largest_abs_eigenvalue(n, &matvec, LANCZOS_STEPS).unwrap())
        };
        let first = estimate(1);
        for threads in [1, 2, 3, 2, 3] {
            assert_eq!(
                estimate(threads).to_bits(),
                first.to_bits(),
                "{threads} threads"
            );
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
    fn jordan_wielandt_of_laplacian_has_plus_minus_singular_values() {
        let f = random_formation(8, 6, 2, 0.5);
        let lb = bearing_laplacian(&f);
        let jw = jordan_wielandt(&lb).unwrap();
        let dense = Mat::from_fn(jw.dim, jw.dim, |r, c| {
            let e: Vec<f64> = (0..jw.dim)
                .map(|k| if k == c { 1.0 } else { 0.0 })
                .collect();
            jw.matvec(&e)[r]
        });
        let ev = dense.self_adjoint_eigenvalues(Side::Lower).unwrap();
        let sv = singular_values(&lb);
        let half = sv.len();
        for (i, s) in sv.iter().enumerate() {
            assert!((ev[2 * half - 1 - i] - s).abs() < 1e-12 && (ev[i] + s).abs() < 1e-12);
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
            let f = Formation::new(p.to_vec(), 2, e).unwrap();
            assert!(check_against_dense(&f));
            let s = analyze_sparse(&f).unwrap();
            verdicts.push((s.infinitesimally_rigid, s.persistent));
        }
        assert_eq!(
            verdicts,
            vec![(true, Some(true)), (true, Some(false)), (false, Some(true))]
        );
        let p = [0.0, 4.0, 8.0 / 3.0, 0.0, 0.0, 0.0, -8.0 / 3.0, 0.0];
        let f = Formation::new(p.to_vec(), 2, &[0, 3, 0, 1, 2, 1, 2, 3]).unwrap();
        assert!(check_against_dense(&f));
        let s = analyze_sparse(&f).unwrap();
        assert!(!s.infinitesimally_rigid && s.persistent == Some(false));
        assert_eq!((s.rigidity.rank(), s.laplacian.unwrap().rank()), (4, 3));
    }

    /// A decision must not hinge on the last bits of sigma_max: near the rounding level a count
    /// is certified or not by luck (fig4b's J(L_B) at 1e-12 sigma_max: backward error / shift
    /// between 0.1 and 1e7 from one float of sigma_max to the next). Under the old rules (an
    /// uncertified upper count ended the decision; 6 search steps) 26 of these 1201 neighbours
    /// of sigma_max were not certified.
    #[test]
    fn fig4b_decision_does_not_depend_on_the_last_bits_of_sigma_max() {
        let f = Formation::new(SQUARE.to_vec(), 2, &[0, 3, 1, 0, 1, 2, 2, 3]).unwrap();
        let order = agent_orders(&f, SparseOrdering::Auto).unwrap();
        let (counter, sigma_max) = laplacian_counter(&f, SparseOrdering::Auto, &order).unwrap();
        for k in (-3000i32..=3000).step_by(5) {
            let s = sigma_max * (1.0 + f64::from(k) * f64::EPSILON);
            for (rtol, window) in [(1e-10, 100.0), (1e-6, 10.0)] {
                let (d, _) = counter.decide(s, rtol, window, 4).unwrap();
                assert!(d.certified && !d.ambiguous && d.rank == 4, "k = {k}: {d:?}");
                assert!(d
                    .backward_error_ratios
                    .iter()
                    .any(|&r| r <= CERTIFY_FRACTION));
                // The typed flag says when the upper end moved: then it is above the nominal
                // one and the note says why; otherwise every count of a resolved window was
                // certified.
                if d.upper_moved {
                    assert!(d.upper_shift > d.tolerance * d.window * 1.2, "{d:?}");
                    assert!(d
                        .note
                        .as_deref()
                        .is_some_and(|n| n.contains("first certified count above")));
                } else if d.resolution.is_none() {
                    assert!(
                        d.backward_error_ratios
                            .iter()
                            .all(|&r| r <= CERTIFY_FRACTION),
                        "{d:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn random_formations_match_dense() {
        let mut kinds = std::collections::HashSet::new();
        let mut compared = 0;
        for seed in 0..40u64 {
            let d = 2 + (seed % 2) as usize;
            let n = 5 + (seed % 7) as usize;
            let prob = [0.15, 0.25, 0.4, 0.6][(seed % 4) as usize];
            let f = random_formation(seed, n, d, prob);
            if check_against_dense(&f) {
                compared += 1;
                let s = analyze_sparse(&f).unwrap();
                kinds.insert((s.infinitesimally_rigid, s.persistent));
            }
        }
        assert!(compared >= 36, "only {compared} of 40 unambiguous");
        // The sample covers rigid/non-rigid and persistent/non-persistent formations.
        assert!(kinds.len() >= 3, "{kinds:?}");
    }

    #[test]
    fn knn_digraphs_with_many_extra_null_vectors_match_dense() {
        // k-NN digraphs in R^3: L_B has null vectors beyond R_B's. Counts are always checked
        // against the SVD; verdicts wherever neither path is ambiguous (a genuine singular value
        // of L_B in [1e-7, 1e-5] sigma_max happens on such graphs).
        let mut compared_with_extra = 0;
        for (seed, n, k) in [
            (1u64, 100usize, 3usize),
            (2, 120, 4),
            (7, 110, 4),
            (9, 120, 3),
        ] {
            let f = knn_formation(seed, n, 3, k);
            if check_against_dense(&f) {
                let s = analyze_sparse_with(&f, resolvable()).unwrap();
                if s.laplacian.unwrap().nullity() >= s.rigidity.nullity() + 3 {
                    compared_with_extra += 1;
                }
            }
        }
        assert!(compared_with_extra >= 1, "{compared_with_extra}");
    }

    #[test]
    fn rigidity_eigenvalue_is_smallest_nonzero_eigenvalue_of_normalized_m() {
        for f in [random_formation(11, 9, 3, 0.5), knn_formation(4, 150, 2, 6)] {
            let s = analyze_sparse(&f).unwrap();
            assert!(s.infinitesimally_rigid, "{:?}", s.rigidity);
            let got = details(&s)
                .rigidity_eigenvalues
                .as_ref()
                .unwrap()
                .eigenvalues[0];
            let m = dense_of(&symmetric_bearing_laplacian(&f));
            let ev = m.self_adjoint_eigenvalues(Side::Lower).unwrap();
            let max = ev[ev.len() - 1];
            let expected = ev[f.d() + 1] / max;
            // Normalized by the Lanczos estimate of lambda_max (a lower bound within ~1e-4).
            assert!(
                (got - expected).abs() < 1e-3 * expected,
                "{got} vs {expected}"
            );
            let r = details(&s).rigidity_eigenvalues.clone().unwrap();
            assert!(
                r.lambda_max <= max * (1.0 + 1e-12) && r.lambda_max > max * (1.0 - 1e-3),
                "{} vs {max}",
                r.lambda_max
            );
        }
    }

    #[test]
    fn kappa_counts_local_room() {
        // Fig. 5(a): agent 2 (index 1) has three out-neighbours in R^2 (3 (d - 1) - rank D = 1),
        // the others one each (kappa 0): kappa = 1. Fig. 5(b): agent 1 sees 2 and 4, agent 3
        // sees 2 and 4 collinearly (rank D_3 = 1): kappa = 0 + 1.
        let fig5a = Formation::new(SQUARE.to_vec(), 2, &[0, 3, 1, 0, 1, 2, 2, 3, 1, 3]).unwrap();
        assert_eq!(local_persistence(&fig5a).kappa, 1);
        let p = [0.0, 4.0, 8.0 / 3.0, 0.0, 0.0, 0.0, -8.0 / 3.0, 0.0];
        let fig5b = Formation::new(p.to_vec(), 2, &[0, 3, 0, 1, 2, 1, 2, 3]).unwrap();
        assert_eq!(local_persistence(&fig5b).kappa, 1);
    }

    #[test]
    fn near_cut_singular_value_is_ambiguous_with_both_counts() {
        // A triangle with one agent almost on the line of the other two: R_B has a singular value
        // ~1e-6 of sigma_max, inside the window [1e-7, 1e-5]; reported with both counts.
        let p = vec![0.0, 0.0, 1.0, 0.0, 2.0, 2e-6];
        let f = Formation::new(p, 2, &[0, 1, 1, 2, 0, 2]).unwrap();
        let s = analyze_sparse_with(&f, resolvable()).unwrap();
        assert_counts_match_svd(&f, &s);
        assert!(rig(&s).ambiguous && s.ambiguous);
        assert_eq!(rig(&s).below_upper, rig(&s).below_lower + 1);
        assert!(rig(&s).below_cut.is_some());
        assert!(
            s.notes.iter().any(|n| n.contains("ambiguous")),
            "{:?}",
            s.notes
        );
        assert!(details(&s).rigidity_eigenvalues.is_none());
        // At the default cut 1e-10 the value is far above the window: unambiguous, kept.
        let s = analyze_sparse(&f).unwrap();
        assert!(
            !rig(&s).ambiguous && s.infinitesimally_rigid,
            "{:?}",
            s.notes
        );
    }

    #[test]
    fn rejects_bad_options() {
        let f = Formation::new(SQUARE.to_vec(), 2, &[0, 1]).unwrap();
        for (rtol, window) in [
            (0.0, 10.0),
            (f64::NAN, 10.0),
            (0.5, 10.0),
            (1e-6, 1.0),
            (1e-6, f64::INFINITY),
        ] {
            let options = SparseOptions {
                rtol,
                window,
                ..Default::default()
            };
            assert!(analyze_sparse_with(&f, options).is_err(), "{rtol} {window}");
        }
    }

    #[test]
    fn empty_graph_is_flexible_and_unambiguous() {
        let f = Formation::new(SQUARE.to_vec(), 2, &[]).unwrap();
        let s = analyze_sparse(&f).unwrap();
        assert_eq!(
            (s.rigidity.rank(), s.laplacian.as_ref().unwrap().rank()),
            (0, 0)
        );
        assert!(!s.infinitesimally_rigid && s.persistent == Some(true) && !s.ambiguous);
    }

    #[test]
    fn default_rtol_is_decided_from_the_known_null_vectors() {
        // rtol 1e-10, window 100: the window [1e-12, 1e-8] sigma_max is below what the
        // factorizations certify; a rigid persistent formation is still decided unambiguously.
        let f = Formation::new(SQUARE.to_vec(), 2, &[0, 3, 0, 1, 1, 2, 2, 3, 1, 3]).unwrap();
        let s = analyze_sparse(&f).unwrap();
        for dec in [rig(&s), lap(&s)] {
            assert!(!dec.ambiguous && dec.certified, "{dec:?}");
            assert!(dec.known_null <= 3);
            assert!(dec.resolution.is_some_and(|r| r > dec.tolerance), "{dec:?}");
        }
        assert!(s.infinitesimally_rigid && s.persistent == Some(true));
    }

    #[test]
    fn a_flex_below_the_resolution_is_placed_by_the_refinement() {
        // A complete digraph on the square plus agent 4 hanging on one edge: one flex beyond the
        // trivial motions among the counted singular values (R_B is 13 x 10), an exact zero the
        // counts cannot place relative to 1e-10 (never silently decided from the counts); the
        // refinement bounds it below the window.
        let mut p = SQUARE.to_vec();
        p.extend([3.0, 0.5]);
        let mut e = Vec::new();
        for i in 0..4i64 {
            for j in 0..4i64 {
                if i != j {
                    e.extend([i, j]);
                }
            }
        }
        e.extend([4, 0]);
        let f = Formation::new(p, 2, &e).unwrap();
        let s = analyze_sparse(&f).unwrap();
        // The counts cannot place it; the refinement does: four values at rounding level.
        let r = rig(&s);
        assert!(
            !r.ambiguous
                && r.note
                    .as_deref()
                    .is_some_and(|n| n.contains("placed by shift-invert")),
            "{r:?}"
        );
        assert_eq!(s.rigidity.rank(), 6);
        assert_eq!(r.refined_singular_values.len(), 4);
        assert!(r.refined_upper_bound.unwrap() < r.tolerance / r.window);
        // The basis is R_B's null space: orthonormal, and R_B annihilates it to rounding.
        let basis = s
            .rigidity_null_space
            .as_ref()
            .expect("null space from the refinement");
        assert_eq!(basis.ncols(), 4);
        let rb = crate::assembly::rigidity_matrix(&f).to_mat();
        assert!((&rb * basis).norm_l2() < 1e-12 * rb.norm_l2());
        assert!((basis.transpose() * basis - Mat::<f64>::identity(4, 4)).norm_l2() < 1e-12);
        let auto = crate::analysis::analyze(&f, Default::default()).unwrap();
        assert!(auto.method == Method::Dense && !auto.ambiguous && !auto.infinitesimally_rigid);
    }

    #[test]
    fn default_cut_on_knn_digraphs_is_decided_where_the_dense_path_decides() {
        // The counts alone cannot place L_B's extra null vectors relative to rtol = 1e-10 on
        // these digraphs; with the refinement the sparse verdicts must be as decisive as the
        // dense ones and equal to them, and the null spaces must be the dense path's.
        let mut decided = 0;
        for (seed, n, k) in [(3u64, 60usize, 3usize), (5, 80, 4), (8, 70, 5), (13, 90, 3)] {
            let f = knn_formation(seed, n, 2, k);
            let dense = analyze_dense(&f, crate::rank::DEFAULT_RTOL).unwrap();
            let sparse = analyze_sparse(&f).unwrap();
            if dense.ambiguous {
                continue;
            }
            assert!(!sparse.ambiguous, "seed {seed}: {:?}", sparse.notes);
            assert_eq!(sparse.rigidity.rank(), dense.rigidity.rank());
            let (sl, dl) = (
                sparse.laplacian.as_ref().unwrap(),
                dense.laplacian.as_ref().unwrap(),
            );
            assert_eq!(sl.rank(), dl.rank(), "seed {seed}");
            assert_eq!(sparse.persistent, dense.persistent);
            for (s, d) in [
                (&sparse.rigidity_null_space, &dense.rigidity_null_space),
                (&sparse.laplacian_null_space, &dense.laplacian_null_space),
            ] {
                let (s, d) = (s.as_ref().expect("sparse null space"), d.as_ref().unwrap());
                assert_eq!(s.ncols(), d.ncols());
                // Same subspace: projecting one basis onto the other loses nothing.
                let residual = s - d * (d.transpose() * s);
                assert!(
                    residual.norm_l2() < 1e-6,
                    "seed {seed}: {}",
                    residual.norm_l2()
                );
            }
            decided += 1;
        }
        assert!(decided >= 3, "{decided}");
    }

    #[test]
    fn a_small_singular_value_in_the_window_stays_ambiguous_and_is_bracketed() {
        // Agent 4 between agents 0 and 1, off their line by delta, sensing only them: one singular
        // value of R_B proportional to delta. Where the dense SVD puts it in the window the sparse
        // decision must be ambiguous; elsewhere it must agree; refined values bracket the SVD's.
        for delta in [1e-4, 1e-7, 1e-9, 1e-11, 0.0] {
            let mut p = SQUARE.to_vec();
            p.extend([0.0, 1.0 + delta]);
            let mut e = Vec::new();
            for i in 0..4i64 {
                for j in 0..4i64 {
                    if i != j {
                        e.extend([i, j]);
                    }
                }
            }
            e.extend([4, 0, 4, 1]);
            let f = Formation::new(p, 2, &e).unwrap();
            let dense = analyze_dense(&f, crate::rank::DEFAULT_RTOL).unwrap();
            let sparse = analyze_sparse(&f).unwrap();
            let r = rig(&sparse);
            if dense.rigidity.ambiguous() {
                assert!(r.ambiguous, "delta {delta}: {r:?}");
            } else if !r.ambiguous {
                assert_eq!(
                    sparse.rigidity.rank(),
                    dense.rigidity.rank(),
                    "delta {delta}"
                );
            }
            if delta == 0.0 {
                // An exact flex below the counts' resolution: placed by the refinement.
                assert!(!r.ambiguous && r.refined_upper_bound.is_some(), "{r:?}");
                assert_eq!(sparse.rigidity.rank(), 6);
            }
            let sv = singular_values(&rigidity_matrix(&f));
            let mut ascending = sv.clone();
            ascending.reverse();
            if let Some(up) = r.refined_upper_bound {
                let below = r
                    .refined_singular_values
                    .iter()
                    .filter(|&&v| v < r.tolerance / r.window)
                    .count();
                assert!(
                    ascending[..below].iter().all(|&v| v <= up * (1.0 + 1e-6)),
                    "delta {delta}"
                );
            }
            if let Some(dist) = r.refined_distance_bound {
                for &v in r
                    .refined_singular_values
                    .iter()
                    .filter(|&&v| v >= r.tolerance / r.window)
                {
                    assert!(
                        ascending.iter().any(|&s| (s - v).abs() <= dist + 1e-15),
                        "delta {delta}: {v}"
                    );
                }
            }
        }
    }

    #[test]
    fn scaled_positions_give_the_same_counts() {
        let edges = [0, 3, 0, 1, 1, 2, 2, 3, 1, 3];
        for scale in [1e200, 1e-200, 1e-30] {
            let p: Vec<f64> = SQUARE.iter().map(|x| x * scale).collect();
            let f = Formation::new(p, 2, &edges).unwrap();
            let s = analyze_sparse(&f).unwrap();
            assert!(
                !s.ambiguous && s.infinitesimally_rigid && s.persistent == Some(true),
                "{scale}: {:?}",
                s.notes
            );
            let sigma = rig(&s).sigma_max;
            assert!(sigma.is_finite() && sigma > 0.0);
        }
    }

    #[test]
    fn undirected_formations_need_no_laplacian_count() {
        let f = Formation::new_undirected(SQUARE.to_vec(), 2, &[0, 1, 1, 2, 2, 3, 3, 0]).unwrap();
        let s = analyze_sparse(&f).unwrap();
        assert!(s.undirected && s.persistent == Some(true));
        assert_eq!(s.laplacian.as_ref().unwrap().rank(), s.rigidity.rank());
        assert_eq!(details(&s).orderings.len(), 1);
    }

    fn star_agents(f: &Formation, i: usize) -> Vec<usize> {
        let mut ag = vec![i];
        ag.extend(f.out_edges(i).iter().map(|&k| f.edges()[k][1]));
        ag
    }

    /// Assembles a sum over stars of local symmetric matrices: `stars_agents(i)` returns agent i and
    /// its out-neighbours, `local(i)` the (d * len)^2 row-major local matrix, which couples only the
    /// centre with each neighbour.
    fn assemble_by_stars<F>(
        n: usize,
        d: usize,
        stars_agents: &(dyn Fn(usize) -> Vec<usize> + Sync),
        local: F,
    ) -> BlockSymmetric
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
            let locals: Vec<(Vec<usize>, Vec<f64>)> = (start..end)
                .into_par_iter()
                .map(|i| (stars_agents(i), local(i)))
                .collect();
            for (ag, loc) in locals {
                let w = d * ag.len();
                for (s, &a) in ag.iter().enumerate() {
                    for (t, &b) in ag.iter().enumerate() {
                        if !(s == 0 || t == 0 || s == t) {
                            continue;
                        }
                        // Block (row a, column b) goes to column b's list at row a.
                        let list = &nbr[nbr_ptr[b]..nbr_ptr[b + 1]];
                        let pos =
                            nbr_ptr[b] + list.binary_search(&a).expect("pattern covers the star");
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
        BlockSymmetric {
            dim: n * d,
            d,
            nbr_ptr,
            nbr,
            blocks,
        }
    }

    /// The star-by-star assembly the column assembly replaced (serial scatter of per-star dense
    /// blocks): the reference its entries must equal bitwise.
    fn gram_by_stars(f: &Formation, weights: &[f64]) -> BlockSymmetric {
        let (n, d) = (f.n(), f.d());
        let agents = |i: usize| star_agents(f, i);
        assemble_by_stars(n, d, &agents, |i| {
            let out = f.out_edges(i);
            let w = d * (out.len() + 1);
            let mut loc = vec![0.0; w * w];
            for (t, &k) in out.iter().enumerate() {
                let p = edge_projection(f, k);
                let s = t + 1;
                for a in 0..d {
                    for b in 0..d {
                        let v = weights[k] * p[a * d + b];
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

    #[test]
    fn column_assembly_equals_the_star_by_star_assembly_bitwise() {
        let mut checked = 0;
        for seed in 0..24u64 {
            let d = 2 + (seed % 3) as usize;
            let f = if seed % 2 == 0 {
                random_formation(
                    seed,
                    6 + (seed % 9) as usize,
                    d,
                    [0.2, 0.45, 0.8][(seed % 3) as usize],
                )
            } else {
                knn_formation(seed, 60 + 7 * seed as usize, d, 3 + (seed % 3) as usize)
            };
            let weights: Vec<f64> = (0..f.m()).map(|k| 0.5 + (k % 7) as f64 / 3.0).collect();
            let (new, old) = (
                weighted_bearing_gram(&f, &weights),
                gram_by_stars(&f, &weights),
            );
            assert_eq!((new.dim, new.d), (old.dim, old.d));
            assert_eq!(new.nbr_ptr, old.nbr_ptr, "seed {seed}");
            assert_eq!(new.nbr, old.nbr, "seed {seed}");
            let same = new
                .blocks
                .iter()
                .zip(&old.blocks)
                .all(|(a, b)| a.to_bits() == b.to_bits());
            assert!(same && new.blocks.len() == old.blocks.len(), "seed {seed}");
            checked += usize::from(f.m() > 0);
        }
        assert!(checked >= 20);
    }

    #[test]
    fn jordan_wielandt_by_counting_sort_equals_the_sorted_entries() {
        let mut rng = XorShift(17);
        for trial in 0..40usize {
            let (rows, cols) = (1 + trial % 7, 1 + (trial * 5) % 9);
            let (mut indptr, mut indices, mut data) = (vec![0usize], Vec::new(), Vec::new());
            for _ in 0..rows {
                for c in 0..cols {
                    let u = rng.next_f64();
                    // Some zeros, some repeated entries (summed), unsorted within a row.
                    if u < 0.3 {
                        indices.push(cols - 1 - c);
                        data.push(if u < 0.05 { 0.0 } else { u - 0.15 });
                    }
                    if u < 0.08 {
                        indices.push(cols - 1 - c);
                        data.push(0.5);
                    }
                }
                indptr.push(indices.len());
            }
            let b = Csr {
                nrows: rows,
                ncols: cols,
                indptr,
                indices,
                data,
            };
            let mut entries = Vec::new();
            for r in 0..rows {
                for t in b.indptr[r]..b.indptr[r + 1] {
                    if b.data[t] != 0.0 {
                        entries.push((cols + r, b.indices[t], b.data[t]));
                    }
                }
            }
            let reference = SymmetricLower::from_lower_entries(rows + cols, entries).unwrap();
            let jw = jordan_wielandt(&b).unwrap();
            assert_eq!(jw.col_ptr, reference.col_ptr, "trial {trial}");
            assert_eq!(jw.row_idx, reference.row_idx, "trial {trial}");
            assert_eq!(jw.vals, reference.vals, "trial {trial}");
        }
        let bad = Csr {
            nrows: 1,
            ncols: 2,
            indptr: vec![0, 1],
            indices: vec![2],
            data: vec![1.0],
        };
        assert!(jordan_wielandt(&bad).is_err());
    }
}
