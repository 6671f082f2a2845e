//! Adaptive integration of the control law (4), pdot = -L_B p, with the embedded
//! Dormand–Prince 5(4) pair (Dormand & Prince 1980; Hairer, Nørsett & Wanner, Solving ODEs I,
//! Sec. II.4/II.5): the method of scipy's `solve_ivp(method="RK45")` and of MATLAB's `ode45`.
//!
//! - Matrix-free on [`BearingOperator`] (internal agent order, see `crate::simulate`): each step
//!   is six passes over the edge data (FSAL: the seventh stage k7 = f(y_{n+1}) is the next step's
//!   k1). Every pass is fused: computing k_s = -L_B y_s agent by agent also forms that agent's
//!   next stage input y_{s+1} = x + h sum_j a_{s+1,j} k_j (it needs only the agent's own
//!   entries), the first stage input x + h a21 k1 is formed on the fly during the gather, and the
//!   last pass accumulates the error norm. No separate vector passes.
//! - Error control (as in scipy and Hairer's DOPRI5): err = h sum_j (b_j - bhat_j) k_j, weighted
//!   RMS norm ||err / (atol + rtol max(|x|, |x_new|))||_rms <= 1 accepts. This controls an
//!   *estimate* of the local error of the 4th-order solution per step (the 5th-order one is
//!   propagated, "local extrapolation"): neither a bound on the local error nor on the global one.
//! - Step-size controller: Gustafsson's PI controller in Hairer's DOPRI5 form,
//!   h_new = h * clamp(0.9 err^(-alpha) err_prev^beta, 1/5, 10), alpha = 1/5 - 0.75 beta, beta = 0.04;
//!   after a rejection the step is not enlarged.
//! - First step: Hairer's starting-step heuristic (the one scipy uses), capped so that the
//!   spectrum of -h L_B lies in a half-disk inside DP5's stability region:
//!   h_0 <= [`DP5_HALF_DISK_RADIUS`] / rho_bound (block-Gershgorin bound on the spectral radius).

use crate::error::{BearingError, Result};
use crate::formation::Formation;
use crate::simulate::{AgentOrdering, Axpy, BearingOperator, LaplacianBounds, Plain, Records, StopReason};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// Nodes c_i of the Dormand–Prince tableau.
pub const DP_C: [f64; 7] = [0.0, 1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0, 1.0, 1.0];
/// Coefficients a_ij (row i = stage i, j < i); row 6 equals the 5th-order weights (FSAL).
pub const DP_A: [[f64; 6]; 7] = [
    [0.0; 6],
    [1.0 / 5.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0],
    [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0],
    [19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0, 0.0, 0.0],
    [9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0, 49.0 / 176.0, -5103.0 / 18656.0, 0.0],
    [35.0 / 384.0, 0.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0],
];
/// Weights of the propagated 5th-order solution.
pub const DP_B: [f64; 7] = [35.0 / 384.0, 0.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0, 0.0];
/// Weights of the embedded 4th-order solution (used only for the error estimate).
pub const DP_B_HAT: [f64; 7] = [
    5179.0 / 57600.0,
    0.0,
    7571.0 / 16695.0,
    393.0 / 640.0,
    -92097.0 / 339200.0,
    187.0 / 2100.0,
    1.0 / 40.0,
];

/// Radius r of a half-disk {|z| <= r, Re z <= 0} inside DP5's stability region {|R(z)| <= 1},
/// R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24 + z^5/120 + z^6/600. The region reaches along the
/// imaginary axis only to |y| ~ 0.997 (along the real axis to -3.31), so no half-disk is much
/// larger; 0.9 is checked in the tests by a max-modulus argument.
pub const DP5_HALF_DISK_RADIUS: f64 = 0.9;

/// PI step-size controller constants (Hairer's DOPRI5 defaults).
const SAFETY: f64 = 0.9;
const MIN_FACTOR: f64 = 0.2;
const MAX_FACTOR: f64 = 10.0;
const PI_BETA: f64 = 0.04;

/// Smallest rtol accepted: below ~100 eps the error estimate is dominated by rounding.
pub const MIN_RTOL: f64 = 100.0 * f64::EPSILON;

/// |R(z)| of the propagated 5th-order solution (R from the tableau), z = re + i im.
pub fn dp5_amplification(re: f64, im: f64) -> f64 {
    polynomial_modulus(&stability_coefficients(&DP_B), re, im)
}

/// |sum_k c_k z^k| at z = re + i im.
fn polynomial_modulus(c: &[f64], re: f64, im: f64) -> f64 {
    // Horner in complex arithmetic, highest degree first.
    let (mut a, mut b) = (0.0f64, 0.0f64);
    for &ck in c.iter().rev() {
        let (na, nb) = (a * re - b * im + ck, a * im + b * re);
        a = na;
        b = nb;
    }
    a.hypot(b)
}

/// Coefficients c_0..c_7 of R(z) = 1 + sum_{k>=1} z^k w^T A^(k-1) 1 for weights w: the
/// polynomial a RK method applies to a linear system (c_k = 1/k! up to the order).
pub fn stability_coefficients(w: &[f64; 7]) -> [f64; 8] {
    let mut v = [1.0f64; 7];
    let mut c = [0.0f64; 8];
    c[0] = 1.0;
    for ck in c.iter_mut().skip(1) {
        *ck = w.iter().zip(&v).map(|(a, b)| a * b).sum();
        let mut next = [0.0f64; 7];
        for (i, row) in DP_A.iter().enumerate() {
            next[i] = row.iter().zip(&v).map(|(a, b)| a * b).sum();
        }
        v = next;
    }
    c
}

/// What an adaptive run records, and when it stops.
#[derive(Debug, Clone, PartialEq)]
pub struct AdaptiveOptions {
    pub t_end: f64,
    /// Relative tolerance, in [MIN_RTOL, 1).
    pub rtol: f64,
    /// Absolute tolerance (> 0), in the units of the positions.
    pub atol: f64,
    /// Initial step (default: Hairer's heuristic, stability-capped).
    pub first_step: Option<f64>,
    /// Largest step (default: unlimited).
    pub max_step: Option<f64>,
    /// Record every k-th accepted step (k >= 1); t = 0 and the last step are always recorded.
    pub record_every: usize,
    pub record_positions: bool,
    /// Stop as soon as ||L_B p|| <= this (checked at every accepted step).
    pub control_tol: Option<f64>,
}

impl AdaptiveOptions {
    pub fn validate(&self) -> Result<()> {
        let positive = |v: f64, what: &str| -> Result<()> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(BearingError::invalid(format!("{what} must be finite and > 0; got {v}")))
            }
        };
        positive(self.t_end, "t_end")?;
        if !(self.rtol.is_finite() && self.rtol >= MIN_RTOL && self.rtol < 1.0) {
            return Err(BearingError::invalid(format!(
                "rtol must be in [{MIN_RTOL:.1e}, 1) (100 x machine epsilon: smaller values ask for more than double \
                 precision can deliver); got {}",
                self.rtol
            )));
        }
        positive(self.atol, "atol")?;
        if let Some(h) = self.first_step {
            positive(h, "first_step")?;
            if h > self.t_end {
                return Err(BearingError::invalid(format!(
                    "first_step = {h} exceeds the run length t_end = {}",
                    self.t_end
                )));
            }
        }
        if let Some(h) = self.max_step {
            if !(h > 0.0) || h.is_nan() {
                return Err(BearingError::invalid(format!("max_step must be > 0 (inf allowed); got {h}")));
            }
        }
        if self.record_every == 0 {
            return Err(BearingError::invalid("record_every must be >= 1"));
        }
        if let Some(tol) = self.control_tol {
            if !(tol.is_finite() && tol >= 0.0) {
                return Err(BearingError::invalid(format!("control_tol must be finite and >= 0; got {tol}")));
            }
        }
        Ok(())
    }
}

/// Counters and what the error control achieved (an estimate, see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdaptiveStats {
    pub accepted: usize,
    pub rejected: usize,
    /// Applications of L_B (6 per attempted step, plus 2 at the start).
    pub evaluations: usize,
    pub first_step: f64,
    /// The Gershgorin stability cap on the first step, DP5_HALF_DISK_RADIUS / rho_bound.
    pub stable_first_step: f64,
    pub min_step: f64,
    pub max_step: f64,
    pub last_step: f64,
    /// Largest weighted RMS error estimate of an accepted step (<= 1 by the acceptance test).
    pub max_error_norm: f64,
    /// sum over accepted steps of ||err_k||_2 / ||p0||_2: the global error if local errors
    /// neither grew nor decayed after they were made. An estimate, not a bound.
    pub error_estimate: f64,
}

/// A resumable Dormand–Prince 5(4) run, the adaptive counterpart of [`crate::simulate::Simulator`].
#[derive(Debug, Clone)]
pub struct AdaptiveSimulator {
    op: BearingOperator,
    /// State, internal agent order.
    x: Vec<f64>,
    user_state: OnceLock<Vec<f64>>,
    /// Stage derivatives k_1..k_7 (k_1 = -L_B x).
    k: [Vec<f64>; 7],
    /// Ping-pong stage inputs; after a step, y[0] holds the new solution.
    y: [Vec<f64>; 2],
    t: f64,
    h: f64,
    control_norm: f64,
    p0_norm: f64,
    error_sum: f64,
    previous_error: f64,
    last_rejected: bool,
    stats: AdaptiveStats,
    bounds: LaplacianBounds,
    options: AdaptiveOptions,
    last_recorded: Option<usize>,
    stop: Option<StopReason>,
    records: Records,
}

fn rms_sum_to_norm(sum: f64, len: usize) -> f64 {
    if len == 0 {
        0.0
    } else {
        (sum / len as f64).sqrt()
    }
}

impl AdaptiveSimulator {
    pub fn new(target: &Formation, p0: &[f64], options: AdaptiveOptions) -> Result<Self> {
        Self::with_ordering(target, p0, options, AgentOrdering::Auto)
    }

    pub fn with_ordering(
        target: &Formation,
        p0: &[f64],
        options: AdaptiveOptions,
        ordering: AgentOrdering,
    ) -> Result<Self> {
        target.check_configuration(p0, "p0 (initial configuration)")?;
        options.validate()?;
        let op = BearingOperator::with_ordering(target, ordering);
        let bounds = op.bounds();
        let len = p0.len();
        let x = op.to_internal(p0);
        let mut k: [Vec<f64>; 7] = std::array::from_fn(|_| vec![0.0; len]);
        let y: [Vec<f64>; 2] = std::array::from_fn(|_| vec![0.0; len]);
        // k1 = -L_B x, and the control norm ||L_B x||.
        let control_sq = op.sweep(&Plain(&x), &mut k[0], &mut [], |_, acc, o, _| {
            let mut sq = 0.0;
            for (v, a) in o.iter_mut().zip(acc) {
                *v = -a;
                sq += a * a;
            }
            [sq, 0.0, 0.0]
        })[0];
        let rho = bounds.spectral_radius_bound;
        let stable_first_step = if rho > 0.0 { DP5_HALF_DISK_RADIUS / rho } else { f64::INFINITY };
        let mut sim = AdaptiveSimulator {
            op,
            x,
            user_state: OnceLock::new(),
            k,
            y,
            t: 0.0,
            h: 0.0,
            control_norm: control_sq.sqrt(),
            p0_norm: p0.iter().map(|v| v * v).sum::<f64>().sqrt(),
            error_sum: 0.0,
            previous_error: 1e-4,
            last_rejected: false,
            stats: AdaptiveStats {
                accepted: 0,
                rejected: 0,
                evaluations: 1,
                first_step: 0.0,
                stable_first_step,
                min_step: f64::INFINITY,
                max_step: 0.0,
                last_step: 0.0,
                max_error_norm: 0.0,
                error_estimate: 0.0,
            },
            bounds,
            options,
            last_recorded: None,
            stop: None,
            records: Records::default(),
        };
        let max_step = sim.options.max_step.unwrap_or(f64::INFINITY);
        // An explicit first step is taken as given (capped by max_step only).
        let h0 = match sim.options.first_step {
            Some(h) => h.min(max_step),
            None => sim.initial_step().min(stable_first_step).min(max_step).min(sim.options.t_end),
        };
        sim.h = h0;
        sim.stats.first_step = h0;
        sim.record();
        Ok(sim)
    }

    /// Hairer's starting step (HNW I, Sec. II.4; scipy's select_initial_step): from
    /// d0 = ||x||, d1 = ||f(x)|| and a difference quotient d2 ~ ||f'|| ||f|| in the weighted RMS
    /// norm, h = min(100 h0, (0.01 / max(d1, d2))^(1/5)) with h0 = 0.01 d0 / d1.
    fn initial_step(&mut self) -> f64 {
        let (rtol, atol) = (self.options.rtol, self.options.atol);
        let len = self.x.len();
        let (mut s0, mut s1) = (0.0, 0.0);
        for (x, f) in self.x.iter().zip(&self.k[0]) {
            let sc = atol + rtol * x.abs();
            s0 += (x / sc).powi(2);
            s1 += (f / sc).powi(2);
        }
        let (d0, d1) = (rms_sum_to_norm(s0, len), rms_sum_to_norm(s1, len));
        let h0 = if d0 < 1e-5 || d1 < 1e-5 { 1e-6 } else { 0.01 * d0 / d1 };
        let h0 = h0.min(self.options.t_end);
        let d = self.op.d();
        let x = &self.x;
        let (first, rest) = self.k.split_first_mut().unwrap();
        let (k1, scratch) = (&first[..], &mut rest[0]);
        let s2 = self.op.sweep(&Axpy { x, c: h0, k: k1 }, scratch, &mut [], |i, acc, o, _| {
            let mut s = 0.0;
            for a in 0..d {
                let idx = i * d + a;
                o[a] = -acc[a];
                let sc = atol + rtol * x[idx].abs();
                s += ((o[a] - k1[idx]) / sc).powi(2);
            }
            [s, 0.0, 0.0]
        })[0];
        self.stats.evaluations += 1;
        let d2 = rms_sum_to_norm(s2, len) / h0;
        let h1 = if d1 <= 1e-15 && d2 <= 1e-15 {
            (h0 * 1e-3).max(1e-6)
        } else {
            (0.01 / d1.max(d2)).powf(1.0 / 5.0)
        };
        (100.0 * h0).min(h1)
    }

    pub fn options(&self) -> &AdaptiveOptions {
        &self.options
    }
    pub fn stats(&self) -> AdaptiveStats {
        let mut s = self.stats;
        s.error_estimate = if self.p0_norm > 0.0 { self.error_sum / self.p0_norm } else { 0.0 };
        s
    }
    pub fn bounds(&self) -> &LaplacianBounds {
        &self.bounds
    }
    pub fn step(&self) -> usize {
        self.stats.accepted
    }
    pub fn time(&self) -> f64 {
        self.t
    }
    /// The step the next attempt will use (before clipping at t_end).
    pub fn next_step(&self) -> f64 {
        self.h
    }
    pub fn stop_reason(&self) -> Option<StopReason> {
        self.stop
    }
    pub fn finished(&self) -> bool {
        self.stop.is_some()
    }
    pub fn operator(&self) -> &BearingOperator {
        &self.op
    }
    pub fn records(&self) -> &Records {
        &self.records
    }
    /// The current state in the user's agent order.
    pub fn state(&self) -> &[f64] {
        if self.op.ordering() == AgentOrdering::Identity {
            return &self.x;
        }
        self.user_state.get_or_init(|| self.op.to_user(&self.x))
    }

    fn record(&mut self) {
        if self.last_recorded == Some(self.stats.accepted) {
            return;
        }
        let be = self.op.bearing_error_internal(&self.x);
        let (op, x, cache) = (&self.op, &self.x, &self.user_state);
        let positions = self.options.record_positions.then(|| -> &[f64] {
            if op.ordering() == AgentOrdering::Identity {
                x
            } else {
                cache.get_or_init(|| op.to_user(x))
            }
        });
        self.records.push(self.t, self.stats.accepted, self.control_norm, be, positions);
        self.last_recorded = Some(self.stats.accepted);
    }

    /// Makes sure the current state is the last record (for a run cut short from outside).
    pub fn record_current(&mut self) {
        self.record();
    }

    /// One attempted step of size h from (t, x): fills k_2..k_7 and y[0] = x_new.
    /// Returns (weighted RMS error norm, ||L_B x_new||^2, ||err||_2^2).
    fn attempt(&mut self, h: f64) -> (f64, f64, f64) {
        let op = &self.op;
        let x = &self.x[..];
        let (rtol, atol) = (self.options.rtol, self.options.atol);
        let [ya, yb] = &mut self.y;
        for q in 1..7 {
            // Stage q (0-based) computes k_q = -L_B y_q; stages 1..5 also form y_{q+1}.
            let (done, rest) = self.k.split_at_mut(q);
            let kq = &mut rest[0];
            // y_q lives in ya for even q, yb for odd q >= 3 (y_1 is formed on the fly).
            let (src, dst): (&[f64], &mut [f64]) = if q % 2 == 0 { (&ya[..], &mut yb[..]) } else { (&yb[..], &mut ya[..]) };
            // The earlier stages with a nonzero coefficient, as fixed-size arrays (no heap, no
            // double indirection in the per-agent loop).
            let mut ks: [&[f64]; 6] = [&[]; 6];
            let mut cs = [0.0f64; 6];
            let mut count = 0;
            let coefficient = |j: usize| if q < 6 { DP_A[q + 1][j] } else { DP_B[j] - DP_B_HAT[j] };
            for j in 0..q {
                if coefficient(j) != 0.0 {
                    ks[count] = &done[j][..];
                    cs[count] = h * coefficient(j);
                    count += 1;
                }
            }
            let (ks, cs) = (&ks[..count], &cs[..count]);
            if q < 6 {
                let own = h * DP_A[q + 1][q];
                let epilogue = |i: usize, acc: &[f64], ko: &mut [f64], yo: &mut [f64]| {
                    // d from acc's length: a constant once inlined into the fixed-size kernel.
                    let d = acc.len();
                    let base = i * d;
                    let xi = &x[base..base + d];
                    for a in 0..d {
                        ko[a] = -acc[a];
                        yo[a] = xi[a] - own * acc[a];
                    }
                    for (k, &c) in ks.iter().zip(cs) {
                        let kj = &k[base..base + d];
                        for a in 0..d {
                            yo[a] += c * kj[a];
                        }
                    }
                    [0.0; 3]
                };
                if q == 1 {
                    op.sweep(&Axpy { x, c: h * DP_A[1][0], k: &done[0] }, kq, dst, epilogue);
                } else {
                    op.sweep(&Plain(src), kq, dst, epilogue);
                }
            } else {
                // Last stage: k_7 = f(x_new) (FSAL) and the error estimate.
                let e7 = h * (DP_B[6] - DP_B_HAT[6]);
                let y_new = src;
                let sums = op.sweep(&Plain(y_new), kq, &mut [], |i, acc, ko, _| {
                    let d = acc.len();
                    let base = i * d;
                    let (xi, yi) = (&x[base..base + d], &y_new[base..base + d]);
                    let (mut small, mut large);
                    let err: &mut [f64] = if d <= 16 {
                        small = [0.0f64; 16];
                        &mut small[..d]
                    } else {
                        large = vec![0.0f64; d];
                        &mut large
                    };
                    for a in 0..d {
                        ko[a] = -acc[a];
                        err[a] = -e7 * acc[a];
                    }
                    for (k, &c) in ks.iter().zip(cs) {
                        let kj = &k[base..base + d];
                        for a in 0..d {
                            err[a] += c * kj[a];
                        }
                    }
                    let (mut w, mut c, mut u) = (0.0, 0.0, 0.0);
                    for a in 0..d {
                        let inv = 1.0 / (atol + rtol * xi[a].abs().max(yi[a].abs()));
                        w += (err[a] * inv) * (err[a] * inv);
                        c += acc[a] * acc[a];
                        u += err[a] * err[a];
                    }
                    [w, c, u]
                });
                self.stats.evaluations += 6;
                return (rms_sum_to_norm(sums[0], x.len()), sums[1], sums[2]);
            }
        }
        unreachable!("the loop returns at the last stage")
    }

    /// Integrates up to `max_steps` more accepted steps, or until `budget` of wall time has
    /// passed (checked every step). Returns true when the run is finished.
    pub fn advance(&mut self, max_steps: usize, budget: Option<Duration>) -> bool {
        let start = Instant::now();
        let mut done = 0usize;
        let t_end = self.options.t_end;
        let max_step = self.options.max_step.unwrap_or(f64::INFINITY);
        while self.stop.is_none() && done < max_steps {
            if !self.control_norm.is_finite() {
                self.stop = Some(StopReason::Diverged);
                break;
            }
            if let Some(tol) = self.options.control_tol {
                if self.control_norm <= tol {
                    self.stop = Some(StopReason::Converged);
                    self.record();
                    break;
                }
            }
            if self.t >= t_end {
                self.stop = Some(StopReason::EndTime);
                self.record();
                break;
            }
            let mut h = self.h.min(max_step);
            // The last step ends exactly at t_end (and a sliver of a step is merged into it).
            let last = self.t + h * (1.0 + 1e-12) >= t_end;
            if last {
                h = t_end - self.t;
            }
            let min_step = 16.0 * f64::EPSILON * self.t.abs().max(h.abs()).max(f64::MIN_POSITIVE);
            if h < min_step {
                self.stop = Some(StopReason::StepSizeUnderflow);
                self.record();
                break;
            }
            let (err, control_sq, err_sq) = self.attempt(h);
            if err.is_finite() && err <= 1.0 {
                // Accept: x <- y_new, k1 <- k7 (FSAL).
                std::mem::swap(&mut self.x, &mut self.y[0]);
                self.k.swap(0, 6);
                self.user_state = OnceLock::new();
                self.t = if last { t_end } else { self.t + h };
                self.control_norm = control_sq.sqrt();
                self.error_sum += err_sq.sqrt();
                let s = &mut self.stats;
                s.accepted += 1;
                s.min_step = s.min_step.min(h);
                s.max_step = s.max_step.max(h);
                s.last_step = h;
                s.max_error_norm = s.max_error_norm.max(err);
                // PI controller (Hairer's DOPRI5): fac = err^-alpha * err_prev^beta.
                let alpha = 0.2 - 0.75 * PI_BETA;
                let fac = if err == 0.0 {
                    MAX_FACTOR
                } else {
                    (SAFETY * err.powf(-alpha) * self.previous_error.powf(PI_BETA)).clamp(MIN_FACTOR, MAX_FACTOR)
                };
                let fac = if self.last_rejected { fac.min(1.0) } else { fac };
                self.previous_error = err.max(1e-4);
                self.last_rejected = false;
                self.h = h * fac;
                done += 1;
                if !self.control_norm.is_finite() || !self.x.iter().all(|v| v.is_finite()) {
                    self.stop = Some(StopReason::Diverged);
                    break;
                }
                if self.stats.accepted % self.options.record_every == 0 || self.t >= t_end {
                    self.record();
                }
                if self.t >= t_end {
                    self.stop = Some(StopReason::EndTime);
                    break;
                }
            } else {
                // Reject: shrink (no PI memory), never by less than MIN_FACTOR.
                self.stats.rejected += 1;
                let fac = if err.is_finite() {
                    (SAFETY * err.powf(-0.2)).clamp(MIN_FACTOR, 1.0)
                } else {
                    MIN_FACTOR
                };
                self.h = h * fac;
                self.last_rejected = true;
            }
            if let Some(b) = budget {
                if start.elapsed() >= b {
                    break;
                }
            }
        }
        self.stop.is_some()
    }

    /// Runs to the end, calling `progress(t, t_end)` between chunks of `chunk` accepted steps;
    /// `progress` returning false stops the run early (records so far kept).
    pub fn run(&mut self, chunk: usize, mut progress: impl FnMut(f64, f64) -> bool) -> Option<StopReason> {
        let chunk = chunk.max(1);
        while !self.advance(chunk, None) {
            if !progress(self.t, self.options.t_end) {
                self.record_current();
                return None;
            }
        }
        progress(self.t, self.options.t_end);
        self.stop
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simulate::tests::{exact_solution, fig4a, fig5a, random_formation, ring_with_chords, square, Lcg};
    use crate::simulate::{SimOptions, Simulator};

    fn dist(a: &[f64], b: &[f64]) -> f64 {
        a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt()
    }
    fn norm(a: &[f64]) -> f64 {
        a.iter().map(|x| x * x).sum::<f64>().sqrt()
    }

    fn options(t_end: f64, rtol: f64, atol: f64) -> AdaptiveOptions {
        AdaptiveOptions {
            t_end,
            rtol,
            atol,
            first_step: None,
            max_step: None,
            record_every: 1,
            record_positions: true,
            control_tol: None,
        }
    }

    fn run(f: &Formation, p0: &[f64], opts: AdaptiveOptions) -> AdaptiveSimulator {
        let mut sim = AdaptiveSimulator::new(f, p0, opts).unwrap();
        while !sim.advance(usize::MAX, None) {}
        sim
    }

    #[test]
    fn tableau_satisfies_the_order_conditions_and_fsal() {
        // Row sums are the nodes; both weight vectors sum to 1; FSAL row = 5th-order weights.
        for i in 0..7 {
            assert!((DP_A[i].iter().sum::<f64>() - DP_C[i]).abs() < 1e-14, "row {i}");
        }
        assert!((DP_B.iter().sum::<f64>() - 1.0).abs() < 1e-15);
        assert!((DP_B_HAT.iter().sum::<f64>() - 1.0).abs() < 1e-15);
        assert_eq!(&DP_A[6][..], &DP_B[..6]);
        // Nonlinear order conditions of order <= 4 (b^T c^(k-1) = 1/k, b^T A c = 1/6, ...) for
        // both; 5th-order ones for b only.
        let dot = |w: &[f64; 7], v: &[f64; 7]| w.iter().zip(v).map(|(a, b)| a * b).sum::<f64>();
        let ac: [f64; 7] = std::array::from_fn(|i| (0..6).map(|j| DP_A[i][j] * DP_C[j]).sum());
        let ac2: [f64; 7] = std::array::from_fn(|i| (0..6).map(|j| DP_A[i][j] * DP_C[j] * DP_C[j]).sum());
        let aac: [f64; 7] = std::array::from_fn(|i| (0..6).map(|j| DP_A[i][j] * ac[j]).sum());
        for w in [&DP_B, &DP_B_HAT] {
            for k in 1..=4 {
                let ck: [f64; 7] = std::array::from_fn(|i| DP_C[i].powi(k as i32 - 1));
                assert!((dot(w, &ck) - 1.0 / k as f64).abs() < 1e-14, "b^T c^{} ", k - 1);
            }
            assert!((dot(w, &ac) - 1.0 / 6.0).abs() < 1e-14);
            let c_ac: [f64; 7] = std::array::from_fn(|i| DP_C[i] * ac[i]);
            assert!((dot(w, &c_ac) - 1.0 / 8.0).abs() < 1e-14);
            assert!((dot(w, &ac2) - 1.0 / 12.0).abs() < 1e-14);
            assert!((dot(w, &aac) - 1.0 / 24.0).abs() < 1e-14);
        }
        let c4: [f64; 7] = std::array::from_fn(|i| DP_C[i].powi(4));
        assert!((dot(&DP_B, &c4) - 0.2).abs() < 1e-14);
        assert!((dot(&DP_B_HAT, &c4) - 0.2).abs() > 1e-4, "the embedded solution is only 4th order");
        // On a linear system: R(z) = Taylor to z^5 plus z^6/600 (5th order), and the embedded
        // polynomial matches exp only to z^4.
        let c = stability_coefficients(&DP_B);
        let mut fact = 1.0;
        for k in 0..=5 {
            if k > 0 {
                fact *= k as f64;
            }
            assert!((c[k] - 1.0 / fact).abs() < 1e-15, "c_{k}");
        }
        assert!((c[6] - 1.0 / 600.0).abs() < 1e-16 && c[7].abs() < 1e-16);
        let ch = stability_coefficients(&DP_B_HAT);
        assert!((ch[5] - 1097.0 / 120000.0).abs() < 1e-16 && (ch[7] - 1.0 / 24000.0).abs() < 1e-17);
    }

    #[test]
    fn half_disk_radius_is_inside_the_dp5_stability_region() {
        let r = DP5_HALF_DISK_RADIUS;
        let c = stability_coefficients(&DP_B);
        // Boundary part 1, the imaginary segment: |R(iy)|^2 is a polynomial in y^2; its
        // coefficients up to y^4 vanish (order 5) and |R(iy)|^2 - 1 = y^6 q(y^2). Check q < 0 on
        // [0, r^2] by samples plus a Lipschitz bound on q.
        let (mut re, mut im) = ([0.0f64; 8], [0.0f64; 8]);
        for k in 0..8 {
            let sign = if k % 4 < 2 { 1.0 } else { -1.0 };
            if k % 2 == 0 {
                re[k] = sign * c[k];
            } else {
                im[k] = sign * c[k];
            }
        }
        let mut sq = [0.0f64; 15];
        for a in 0..8 {
            for b in 0..8 {
                sq[a + b] += re[a] * re[b] + im[a] * im[b];
            }
        }
        assert!((sq[0] - 1.0).abs() < 1e-15 && sq[1..6].iter().all(|v| v.abs() < 1e-14), "{sq:?}");
        let q: Vec<f64> = (6..15).step_by(2).map(|k| sq[k]).collect();
        let q_at = |s: f64| q.iter().rev().fold(0.0, |acc, &a| acc * s + a);
        let r2 = r * r;
        let q_lip: f64 = q.iter().enumerate().skip(1).map(|(k, a)| k as f64 * a.abs() * r2.powi(k as i32 - 1)).sum();
        let samples = 100_000;
        let q_max = (0..=samples).map(|k| q_at(r2 * k as f64 / samples as f64)).fold(f64::NEG_INFINITY, f64::max);
        assert!(q_max + q_lip * r2 / samples as f64 / 2.0 < 0.0, "q_max {q_max}");
        // Part 2, the arc z = r e^{i theta}, theta in [pi/2, 3pi/2]: |d/dtheta R| <= lip.
        let lip = r * (1..8).map(|k| k as f64 * c[k].abs() * r.powi(k as i32 - 1)).sum::<f64>();
        let samples = 1_000_000;
        let delta = std::f64::consts::PI / samples as f64;
        let arc = (0..=samples)
            .map(|k| {
                let th = std::f64::consts::FRAC_PI_2 + k as f64 * delta;
                polynomial_modulus(&c, r * th.cos(), r * th.sin())
            })
            .fold(0.0, f64::max);
        assert!(arc + lip * delta / 2.0 < 1.0, "arc max {arc}");
        // The imaginary axis leaves the region just below 1, so the radius cannot be much larger;
        // the real axis reaches about -3.31.
        assert!(dp5_amplification(0.0, 1.0) > 1.0);
        assert!(dp5_amplification(-3.3, 0.0) <= 1.0 && dp5_amplification(-3.32, 0.0) > 1.0);
    }

    #[test]
    fn matches_the_exact_solution_within_the_tolerance() {
        let p0 = vec![-1.6, 0.3, 0.4, 1.8, 1.9, -0.2, -0.3, -1.5];
        let undirected = Formation::new_undirected(square(), 2, &[0, 1, 1, 2, 2, 3, 3, 0, 0, 2]).unwrap();
        for f in [fig4a(), fig5a(), undirected] {
            for rtol in [1e-4, 1e-6, 1e-8, 1e-10] {
                let sim = run(&f, &p0, options(10.0, rtol, rtol * 1e-3));
                let exact = exact_solution(&f, &p0, 10.0);
                let rel = dist(sim.state(), &exact) / norm(&p0);
                // Tolerance proportionality: the global error tracks rtol (within a factor 10 here).
                assert!(rel <= 10.0 * rtol, "rtol {rtol:e}: relative error {rel:e}");
                let s = sim.stats();
                assert!(s.max_error_norm <= 1.0 && s.accepted >= 1);
                assert_eq!(sim.stop_reason(), Some(StopReason::EndTime));
                assert_eq!(sim.time(), 10.0);
                assert_eq!(s.evaluations, 2 + 6 * (s.accepted + s.rejected));
            }
        }
    }

    #[test]
    fn step_count_scales_like_rtol_to_the_minus_one_fifth() {
        // Local error ~ h^5 per step: N ~ rtol^(-1/5) when accuracy (not stability) limits h.
        let f = fig4a();
        let p0 = vec![-1.6, 0.3, 0.4, 1.8, 1.9, -0.2, -0.3, -1.5];
        let steps: Vec<f64> = [1e-6, 1e-11]
            .iter()
            .map(|&rtol| run(&f, &p0, options(5.0, rtol, rtol)).stats().accepted as f64)
            .collect();
        let slope = (steps[1] / steps[0]).ln() / (1e5f64).ln();
        assert!((slope - 0.2).abs() < 0.05, "steps {steps:?}, slope {slope}");
    }

    #[test]
    fn two_agents_follow_the_closed_form() {
        // Agents at (0,0) and (1,0), one edge 0 -> 1: g = e_x, P = diag(0, 1). Only agent 0 moves,
        // its y-offset from agent 1 decays like exp(-t); x coordinates never change.
        let f = Formation::new(vec![0.0, 0.0, 1.0, 0.0], 2, &[0, 1]).unwrap();
        let p0 = [0.3, 2.0, 1.5, -0.5];
        let sim = run(&f, &p0, options(3.0, 1e-9, 1e-12));
        let s = sim.state();
        let dy = (p0[1] - p0[3]) * (-3.0f64).exp();
        assert_eq!((s[0], s[2], s[3]), (0.3, 1.5, -0.5));
        assert!((s[1] - (p0[3] + dy)).abs() < 1e-9 * 2.0, "{} vs {}", s[1], p0[3] + dy);
    }

    #[test]
    fn agrees_with_fixed_step_rk4_on_a_large_reordered_formation() {
        // Large enough for the Hilbert/RCM reordering and the parallel path: the adaptive and the
        // fixed-step runs agree within their tolerances, and in the user's order.
        let mut rng = Lcg(41);
        let n = 3000;
        let f = ring_with_chords(&mut rng, n, 2);
        let p0: Vec<f64> = f.positions().iter().map(|v| v + 0.3 * rng.next()).collect();
        let mut o = options(0.5, 1e-8, 1e-10);
        o.record_positions = false;
        let adaptive = run(&f, &p0, o);
        assert_ne!(adaptive.operator().ordering(), AgentOrdering::Identity);
        let mut fixed = Simulator::new(
            &f,
            &p0,
            SimOptions {
                t_end: 0.5,
                dt: None,
                rtol: 1e-9,
                record_every: usize::MAX,
                record_positions: false,
                control_tol: None,
            },
        )
        .unwrap();
        while !fixed.advance(usize::MAX, None) {}
        let rel = dist(adaptive.state(), fixed.state()) / norm(&p0);
        assert!(rel < 1e-7, "{rel:e}");
        let identity = {
            let mut o = options(0.5, 1e-8, 1e-10);
            o.record_positions = false;
            let mut s = AdaptiveSimulator::with_ordering(&f, &p0, o, AgentOrdering::Identity).unwrap();
            while !s.advance(usize::MAX, None) {}
            s
        };
        assert_eq!(identity.stats().accepted, adaptive.stats().accepted);
        assert!(dist(identity.state(), adaptive.state()) < 1e-12 * norm(&p0));
        assert!(adaptive.stats().accepted < fixed.choice().steps / 3);
    }

    #[test]
    fn first_step_respects_the_stability_cap_and_options() {
        let f = fig4a();
        let p0 = vec![-1.6, 0.3, 0.4, 1.8, 1.9, -0.2, -0.3, -1.5];
        let sim = AdaptiveSimulator::new(&f, &p0, options(100.0, 1e-3, 1e-3)).unwrap();
        let s = sim.stats();
        let cap = DP5_HALF_DISK_RADIUS / BearingOperator::new(&f).bounds().spectral_radius_bound;
        assert!((s.stable_first_step - cap).abs() < 1e-15 && s.first_step <= cap);
        let mut o = options(100.0, 1e-3, 1e-3);
        o.first_step = Some(0.01);
        o.max_step = Some(0.005);
        let mut sim = AdaptiveSimulator::new(&f, &p0, o).unwrap();
        assert_eq!(sim.stats().first_step, 0.005);
        sim.advance(50, None);
        assert!(sim.stats().max_step <= 0.005);
    }

    #[test]
    fn records_control_tolerance_and_chunks() {
        let f = fig4a();
        let p0 = vec![-1.6, 0.3, 0.4, 1.8, 1.9, -0.2, -0.3, -1.5];
        let mut o = options(200.0, 1e-8, 1e-10);
        o.control_tol = Some(1e-6);
        o.record_every = 3;
        let sim = run(&f, &p0, o.clone());
        assert_eq!(sim.stop_reason(), Some(StopReason::Converged));
        let rec = sim.records();
        assert!(*rec.control_norm.last().unwrap() <= 1e-6);
        assert!(rec.control_norm[..rec.control_norm.len() - 1].iter().all(|&c| c > 1e-6));
        assert!(rec.steps.windows(2).all(|w| w[1] > w[0]));
        assert!(rec.steps[1..rec.steps.len() - 1].iter().all(|s| s % 3 == 0));
        // Recorded metrics are their definitions at the recorded positions.
        let op = BearingOperator::new(&f);
        for (k, _) in rec.t.iter().enumerate() {
            let p = &rec.positions[k * 8..(k + 1) * 8];
            let mut lp = vec![0.0; 8];
            assert!((rec.control_norm[k] - op.apply(p, &mut lp).sqrt()).abs() < 1e-13);
            assert!((rec.bearing_error[k] - f.projected_edge_errors(p).unwrap().iter().sum::<f64>()).abs() < 1e-13);
        }
        let mut chunked = AdaptiveSimulator::new(&f, &p0, o).unwrap();
        let mut calls = 0;
        chunked.run(2, |_, _| {
            calls += 1;
            true
        });
        assert!(calls > 3);
        assert_eq!(chunked.state(), sim.state());
        assert_eq!(chunked.records(), sim.records());
    }

    #[test]
    fn unstable_formation_diverges_or_underflows_instead_of_hanging() {
        // L_B with an eigenvalue of negative real part (the counterexample of the Python tests).
        let f = Formation::new(vec![-1.0, 3.0, -1.0, -2.0, 1.0, 1.0, 3.0, 1.0], 2, &[0, 1, 1, 2, 2, 0, 2, 3, 3, 1])
            .unwrap();
        let p0 = vec![-1.5, 0.5, 0.5, 1.5, 1.8, -0.4, -0.6, -1.6];
        let mut o = options(1e5, 1e-6, 1e-6);
        o.record_every = 1000;
        let sim = run(&f, &p0, o);
        assert!(
            matches!(sim.stop_reason(), Some(StopReason::Diverged) | Some(StopReason::StepSizeUnderflow)),
            "{:?}",
            sim.stop_reason()
        );
        assert!(sim.time() < 1e5);
    }

    #[test]
    fn rejects_bad_options() {
        let f = fig4a();
        let p0 = square();
        let bad = [
            AdaptiveOptions { t_end: 0.0, ..options(1.0, 1e-6, 1e-9) },
            AdaptiveOptions { t_end: f64::NAN, ..options(1.0, 1e-6, 1e-9) },
            options(1.0, 0.0, 1e-9),
            options(1.0, 1e-16, 1e-9),
            options(1.0, 1.0, 1e-9),
            options(1.0, f64::NAN, 1e-9),
            options(1.0, 1e-6, 0.0),
            options(1.0, 1e-6, -1.0),
            options(1.0, 1e-6, f64::INFINITY),
            AdaptiveOptions { first_step: Some(0.0), ..options(1.0, 1e-6, 1e-9) },
            AdaptiveOptions { first_step: Some(2.0), ..options(1.0, 1e-6, 1e-9) },
            AdaptiveOptions { max_step: Some(0.0), ..options(1.0, 1e-6, 1e-9) },
            AdaptiveOptions { max_step: Some(f64::NAN), ..options(1.0, 1e-6, 1e-9) },
            AdaptiveOptions { record_every: 0, ..options(1.0, 1e-6, 1e-9) },
            AdaptiveOptions { control_tol: Some(-1.0), ..options(1.0, 1e-6, 1e-9) },
        ];
        for o in bad {
            match AdaptiveSimulator::new(&f, &p0, o.clone()) {
                Err(BearingError::InvalidInput(_)) => {}
                other => panic!("{o:?} accepted: {:?}", other.map(|s| s.stats())),
            }
        }
        assert!(AdaptiveSimulator::new(&f, &p0[..6], options(1.0, 1e-6, 1e-9)).is_err());
        assert!(AdaptiveSimulator::new(&f, &[f64::NAN; 8], options(1.0, 1e-6, 1e-9)).is_err());
        let ok = AdaptiveOptions { max_step: Some(f64::INFINITY), ..options(1.0, 1e-6, 1e-9) };
        assert!(AdaptiveSimulator::new(&f, &p0, ok).is_ok());
    }

    #[test]
    fn random_directed_formations_meet_the_tolerance() {
        let mut rng = Lcg(43);
        for trial in 0..12 {
            let (n, d) = (3 + trial % 5, 2 + trial % 2);
            let f = random_formation(&mut rng, n, d, 0.6, trial % 3 == 0);
            let p0: Vec<f64> = (0..n * d).map(|_| 2.0 * rng.next()).collect();
            let sim = run(&f, &p0, options(3.0, 1e-8, 1e-10));
            let rel = dist(sim.state(), &exact_solution(&f, &p0, 3.0)) / norm(&p0);
            assert!(rel < 1e-7, "trial {trial}: {rel:e}");
        }
    }
}
