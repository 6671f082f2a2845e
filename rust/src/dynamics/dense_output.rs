//! Records at requested times (`t_eval`, as in `scipy.integrate.solve_ivp`): the state between
//! two accepted steps from a continuous extension of the step, never from extra steps.
//!
//! - Dormand–Prince 5(4): its own continuous extension of order 4 (Dormand & Prince 1986;
//!   Hairer, Nørsett & Wanner, Solving ODEs I, Sec. II.6, the `CONTD5` of DOPRI5): with
//!   theta = (t - t_n) / h,
//!   y(theta) = y_n + theta (r2 + (1 - theta) (r3 + theta (r4 + (1 - theta) r5))),
//!   r2 = y_{n+1} - y_n, r3 = h k_1 - r2, r4 = r2 - h k_7 - r3, r5 = h sum_i d_i k_i
//!   ([`DP_DENSE_D`]). It uses only the stages of the step (k_7 = f(y_{n+1}) by FSAL): no extra
//!   evaluation of the field. Its weights b_i(theta) satisfy all eight order conditions up to
//!   order 4 for every theta (tested), so the interpolation error is O(h^5) per step, below the
//!   method's own error per unit time.
//! - RK4: the cubic Hermite interpolant of (y_n, f(y_n)) and (y_{n+1}, f(y_{n+1})), whose error
//!   O(h^4) is of the order of RK4's global error. It needs f at both ends of a step that holds
//!   a requested time (at most two evaluations per such step; f at the end is reused when the
//!   next step holds one too); steps without a requested time cost nothing.
//!
//! Leaders (prescribed agents) are put back on their path at every requested time, and the
//! metrics (||pdot||, bearing error) are evaluated at the interpolated state.

use super::{BearingOperator, VectorField};
use crate::error::{try_vec, BearingError, Result};

use super::recording::Records;

/// Coefficients d_1..d_7 of the order-4 continuous extension of Dormand–Prince 5(4) (d_2 = 0).
pub const DP_DENSE_D: [f64; 7] = [
    -12715105075.0 / 11282082432.0,
    0.0,
    87487479700.0 / 32700410799.0,
    -10690763975.0 / 1880347072.0,
    701980252875.0 / 199316789632.0,
    -1453857185.0 / 822651844.0,
    69997945.0 / 29380423.0,
];

/// Checks requested record times: at least one, finite, sorted (non-decreasing) and within
/// [0, t_end]. The message names the first offending entry.
pub fn validate_t_eval(times: &[f64], t_end: f64) -> Result<()> {
    if times.is_empty() {
        return Err(BearingError::parameter(
            "t_eval must hold at least one time (None: the default records)",
        ));
    }
    for (i, &t) in times.iter().enumerate() {
        if !t.is_finite() {
            return Err(BearingError::parameter(format!(
                "t_eval[{i}] = {t} is not finite"
            )));
        }
        if t < 0.0 || t > t_end {
            return Err(BearingError::parameter(format!(
                "t_eval[{i}] = {t} is outside the run [0, t_end = {t_end}]"
            )));
        }
        if i > 0 && t < times[i - 1] {
            return Err(BearingError::parameter(format!(
                "t_eval must be sorted (non-decreasing): t_eval[{i}] = {t} < t_eval[{}] = {}",
                i - 1,
                times[i - 1]
            )));
        }
    }
    Ok(())
}

/// Cubic Hermite interpolation at theta in [0, 1] of a step of size h from (y0, f0) to (y1, f1).
pub fn hermite_cubic(
    theta: f64,
    h: f64,
    y0: &[f64],
    f0: &[f64],
    y1: &[f64],
    f1: &[f64],
    out: &mut [f64],
) {
    let s = theta;
    let (s2, s3) = (s * s, s * s * s);
    let h00 = 2.0 * s3 - 3.0 * s2 + 1.0;
    let h10 = (s3 - 2.0 * s2 + s) * h;
    let h01 = 3.0 * s2 - 2.0 * s3;
    let h11 = (s3 - s2) * h;
    for (i, o) in out.iter_mut().enumerate() {
        *o = h00 * y0[i] + h10 * f0[i] + h01 * y1[i] + h11 * f1[i];
    }
}

/// The continuous extension of a Dormand–Prince 5(4) step of size h from y0 to y1 with stages
/// k = [k_1, ..., k_7] (k_7 = f(y1)), at theta in [0, 1] (module docs).
pub fn dopri5_dense(theta: f64, h: f64, y0: &[f64], y1: &[f64], k: [&[f64]; 7], out: &mut [f64]) {
    let s = theta;
    let s1 = 1.0 - s;
    for (i, o) in out.iter_mut().enumerate() {
        let r2 = y1[i] - y0[i];
        let r3 = h * k[0][i] - r2;
        let r4 = r2 - h * k[6][i] - r3;
        let mut r5 = 0.0;
        for (j, &dj) in DP_DENSE_D.iter().enumerate() {
            if dj != 0.0 {
                r5 += dj * k[j][i];
            }
        }
        *o = y0[i] + s * (r2 + s1 * (r3 + s * (r4 + s1 * h * r5)));
    }
}

/// Bytes per record besides the positions (as in `recording`).
const METRIC_BYTES: u64 = 32;

/// Refuses (ResourceLimitError) `count` records of `frame` coordinates above `limit` bytes.
pub(crate) fn check_t_eval_records(count: usize, frame: usize, limit: Option<u64>) -> Result<()> {
    let bytes = (count as u64).saturating_mul(frame as u64 * 8 + METRIC_BYTES);
    if let Some(limit) = limit {
        if bytes > limit {
            return Err(BearingError::too_large(format!(
                "recording the {count} times of t_eval needs {bytes} bytes, above the memory limit of {limit} bytes \
                 (memory_limit or ${}): ask for fewer times or record_positions=False",
                super::MEMORY_LIMIT_ENV
            )));
        }
    }
    Ok(())
}

/// The state of a run with requested record times: the times, the next one due, and the step's
/// start state and derivatives for the interpolation.
#[derive(Debug, Clone)]
pub(crate) struct DenseOutput {
    times: Vec<f64>,
    next: usize,
    record_positions: bool,
    t_start: f64,
    start: Vec<f64>,
    /// f(t_start, start) when `f_start_valid` (Hermite only).
    f_start: Vec<f64>,
    f_start_valid: bool,
    /// f(t_end_of_step, x_new) when computed by the last emission (reused as the next f_start).
    f_end: Vec<f64>,
    f_end_valid: bool,
    y: Vec<f64>,
    scratch: Vec<f64>,
}

impl DenseOutput {
    pub(crate) fn new(times: Vec<f64>, len: usize, record_positions: bool) -> Result<Self> {
        let buffer = |what| try_vec(0.0, len, what);
        Ok(DenseOutput {
            times,
            next: 0,
            record_positions,
            t_start: 0.0,
            start: buffer("t_eval start state")?,
            f_start: buffer("t_eval derivative")?,
            f_start_valid: false,
            f_end: buffer("t_eval derivative")?,
            f_end_valid: false,
            y: buffer("t_eval interpolated state")?,
            scratch: buffer("t_eval scratch")?,
        })
    }

    /// How many records the run will keep (at most).
    pub(crate) fn count(&self) -> usize {
        self.times.len()
    }

    /// True while some requested time is still to come.
    pub(crate) fn pending(&self) -> bool {
        self.next < self.times.len()
    }

    /// Records the requested times equal to the start time `t` (state x, internal order).
    /// Returns true when it recorded something.
    pub(crate) fn emit_at_start<F: VectorField>(
        &mut self,
        field: &F,
        t: f64,
        x: &[f64],
        records: &mut Records,
        limit: Option<u64>,
    ) -> Result<bool> {
        let mut any = false;
        while self.pending() && self.times[self.next] <= t {
            let te = self.times[self.next];
            self.push(field, te, 0, x, records, limit)?;
            self.next += 1;
            any = true;
        }
        Ok(any)
    }

    /// Before a step from (t, x): keeps the start state while a requested time is to come.
    pub(crate) fn before_step(&mut self, t: f64, x: &[f64]) {
        if !self.pending() {
            return;
        }
        self.start.copy_from_slice(x);
        // f at the end of the previous step is f at the start of this one.
        self.f_start_valid = self.f_end_valid && self.t_start < t;
        if self.f_start_valid {
            std::mem::swap(&mut self.f_start, &mut self.f_end);
        }
        self.f_end_valid = false;
        self.t_start = t;
    }

    /// After an accepted step to (t_new, x_new) numbered `step`: records every requested time
    /// in (t_start, t_new] (every remaining one when `last`, the run ending here), from the
    /// Dormand–Prince `stages` when given, else by Hermite interpolation. Returns true when the
    /// last record made is the state x_new itself.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn after_step<F: VectorField>(
        &mut self,
        field: &F,
        stages: Option<[&[f64]; 7]>,
        t_new: f64,
        step: usize,
        x_new: &[f64],
        last: bool,
        records: &mut Records,
        limit: Option<u64>,
    ) -> Result<bool> {
        let mut at_end = false;
        let h = t_new - self.t_start;
        while self.pending() && (self.times[self.next] <= t_new || last) {
            let te = self.times[self.next];
            if te >= t_new || h <= 0.0 {
                self.push(field, te, step, x_new, records, limit)?;
                at_end = true;
            } else {
                let theta = ((te - self.t_start) / h).clamp(0.0, 1.0);
                let mut y = std::mem::take(&mut self.y);
                match stages {
                    Some(k) => dopri5_dense(theta, h, &self.start, x_new, k, &mut y),
                    None => {
                        if !self.f_start_valid {
                            field.eval(self.t_start, &self.start, &mut self.f_start);
                            let _ = field.take_fault();
                            self.f_start_valid = true;
                        }
                        if !self.f_end_valid {
                            field.eval(t_new, x_new, &mut self.f_end);
                            let _ = field.take_fault();
                            self.f_end_valid = true;
                        }
                        hermite_cubic(
                            theta,
                            h,
                            &self.start,
                            &self.f_start,
                            x_new,
                            &self.f_end,
                            &mut y,
                        );
                    }
                }
                let prescribed = field.prescribe(te, &mut y);
                let pushed =
                    prescribed.and_then(|_| self.push(field, te, step, &y, records, limit));
                self.y = y;
                pushed?;
                at_end = false;
            }
            self.next += 1;
        }
        Ok(at_end)
    }

    /// One record at time `te` of the state y (internal order), metrics evaluated at y.
    fn push<F: VectorField>(
        &mut self,
        field: &F,
        te: f64,
        step: usize,
        y: &[f64],
        records: &mut Records,
        limit: Option<u64>,
    ) -> Result<()> {
        let op: &BearingOperator = field.target();
        let positions = self.record_positions.then_some((op, y));
        let index = records.push_pending(te, step, positions, limit)?;
        let control = field.eval(te, y, &mut self.scratch).sqrt();
        // A collision at an interpolated state is the step's business (already reported).
        let _ = field.take_fault();
        records.set_metrics(index, control, op.bearing_error_internal(y));
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::{DP_A, DP_B, DP_C};

    /// The weights b_i(theta) of the continuous extension: y(theta) = y0 + h sum_i b_i k_i.
    fn dense_weights(theta: f64) -> [f64; 7] {
        let mut b = [0.0; 7];
        for j in 0..7 {
            // The extension is linear in the stages: apply it to unit stages with y1 - y0 = h B k.
            let mut k = [[0.0f64; 1]; 7];
            k[j][0] = 1.0;
            let y1 = [DP_B[j]];
            let refs: [&[f64]; 7] = std::array::from_fn(|i| &k[i][..]);
            let mut out = [0.0];
            dopri5_dense(theta, 1.0, &[0.0], &y1, refs, &mut out);
            b[j] = out[0];
        }
        b
    }

    #[test]
    fn dopri5_extension_meets_every_order_condition_up_to_four() {
        let c = DP_C;
        let ac = |v: &[f64; 7]| -> [f64; 7] {
            std::array::from_fn(|i| (0..i.min(6)).map(|j| DP_A[i][j] * v[j]).sum())
        };
        let c2: [f64; 7] = std::array::from_fn(|i| c[i] * c[i]);
        let a_c = ac(&c);
        let a_c2 = ac(&c2);
        let a_a_c = ac(&a_c);
        // Row sums of A are the nodes c (the tableau is consistent).
        let ones = [1.0; 7];
        let row = ac(&ones);
        for i in 0..7 {
            assert!((row[i] - c[i]).abs() < 1e-14);
        }
        for theta in [0.0, 0.1, 0.37, 0.5, 0.81, 1.0] {
            let b = dense_weights(theta);
            let dot = |v: &[f64; 7]| b.iter().zip(v).map(|(x, y)| x * y).sum::<f64>();
            let t = theta;
            let conditions = [
                (dot(&ones), t),
                (dot(&c), t * t / 2.0),
                (dot(&c2), t.powi(3) / 3.0),
                (dot(&a_c), t.powi(3) / 6.0),
                (dot(&std::array::from_fn(|i| c[i].powi(3))), t.powi(4) / 4.0),
                (
                    dot(&std::array::from_fn(|i| c[i] * a_c[i])),
                    t.powi(4) / 8.0,
                ),
                (dot(&a_c2), t.powi(4) / 12.0),
                (dot(&a_a_c), t.powi(4) / 24.0),
            ];
            for (q, (got, want)) in conditions.iter().enumerate() {
                assert!(
                    (got - want).abs() < 1e-12,
                    "theta {theta}, condition {q}: {got} vs {want}"
                );
            }
        }
        // The ends: theta = 1 is the 5th-order solution itself.
        let b1 = dense_weights(1.0);
        for j in 0..7 {
            assert!((b1[j] - DP_B[j]).abs() < 1e-14);
        }
    }

    #[test]
    fn hermite_is_exact_for_cubics() {
        // y(t) = t^3 - 2t^2 + 0.5 on [0.2, 0.7].
        let y = |t: f64| t.powi(3) - 2.0 * t * t + 0.5;
        let dy = |t: f64| 3.0 * t * t - 4.0 * t;
        let (t0, t1) = (0.2, 0.7);
        for theta in [0.0, 0.25, 0.5, 0.9, 1.0] {
            let mut out = [0.0];
            hermite_cubic(
                theta,
                t1 - t0,
                &[y(t0)],
                &[dy(t0)],
                &[y(t1)],
                &[dy(t1)],
                &mut out,
            );
            let t = t0 + theta * (t1 - t0);
            assert!((out[0] - y(t)).abs() < 1e-15, "{theta}");
        }
    }

    #[test]
    fn runs_record_exactly_the_requested_times_close_to_the_exact_solution() {
        use crate::dynamics::test_support::{dist, exact_solution, fig4a, norm, run_to_end};
        use crate::dynamics::{Method, SimOptions};
        let f = fig4a();
        let p0: Vec<f64> = f
            .positions()
            .iter()
            .enumerate()
            .map(|(k, v)| v + 0.1 * (k as f64 + 1.0).sin())
            .collect();
        let times = vec![0.0, 0.013, 0.5, 0.5, 1.37, 2.9, 3.0];
        let dp = SimOptions {
            method: Method::Dopri5 {
                atol: 1e-13,
                first_step: None,
                max_step: None,
            },
            rtol: 1e-11,
            t_eval: Some(times.clone()),
            ..SimOptions::rk4(3.0, None)
        };
        let rk4 = SimOptions {
            rtol: 1e-11,
            t_eval: Some(times.clone()),
            ..SimOptions::rk4(3.0, None)
        };
        for (opts, tol) in [(dp, 1e-9), (rk4, 1e-9)] {
            let mut sim = run_to_end(&f, &p0, opts);
            let rec = sim.records().clone();
            assert_eq!(rec.t, times);
            assert_eq!(rec.steps.len(), times.len());
            let frame = p0.len();
            for (k, &t) in times.iter().enumerate() {
                let got = &rec.positions[k * frame..(k + 1) * frame];
                let want = exact_solution(&f, &p0, t);
                let err = dist(got, &want) / norm(&p0);
                assert!(err < tol, "t = {t}: {err:e}");
                assert!(rec.control_norm[k].is_finite() && rec.bearing_error[k].is_finite());
            }
            assert_eq!(&rec.positions[..frame], &p0[..]);
        }
    }

    #[test]
    fn requested_times_are_validated_naming_the_entry() {
        assert!(validate_t_eval(&[0.0, 0.5, 0.5, 2.0], 2.0).is_ok());
        for (times, needle) in [
            (&[][..], "at least one"),
            (&[0.0, f64::NAN][..], "t_eval[1]"),
            (&[-0.1][..], "outside"),
            (&[2.5][..], "outside"),
            (&[1.0, 0.5][..], "sorted"),
        ] {
            match validate_t_eval(times, 2.0) {
                Err(BearingError::InvalidParameter(m)) => assert!(m.contains(needle), "{m}"),
                other => panic!("{times:?}: {other:?}"),
            }
        }
    }
}
