//! Adaptive integration of a [`VectorField`] (today the control law (4), pdot = -L_B p) with the embedded
//! Dormand–Prince 5(4) pair (Dormand & Prince 1980; Hairer, Nørsett & Wanner, Solving ODEs I,
//! Sec. II.4/II.5): the method of scipy's `solve_ivp(method="RK45")` and of MATLAB's `ode45`.
//!
//! - Through [`VectorField::sweep`] (internal agent order): each step is six passes over the
//!   edge data (FSAL: the seventh stage k7 = f(y_{n+1}) is the next step's k1). Every pass is fused: computing k_s = -L_B y_s agent by agent also forms that agent's
//!   next stage input y_{s+1} = x + h sum_j a_{s+1,j} k_j (it needs only the agent's own
//!   entries), the first stage input x + h a21 k1 is formed on the fly during the gather, and the
//!   last pass accumulates the error norm (the pass before it ||x_new||, for the divergence
//!   test). No separate vector passes.
//! - Error control (as in scipy and Hairer's DOPRI5): err = h sum_j (b_j - bhat_j) k_j, weighted
//!   RMS norm ||err / (atol + rtol max(|x|, |x_new|))||_rms <= 1 accepts. This controls an
//!   *estimate* of the local error of the 4th-order solution per step (the 5th-order one is
//!   propagated, "local extrapolation"): neither a bound on the local error nor on the global one.
//! - Step-size controller: Gustafsson's PI controller in Hairer's DOPRI5 form,
//!   h_new = h * clamp(0.9 err^(-alpha) err_prev^beta, 1/5, 10), alpha = 1/5 - 0.75 beta, beta = 0.04;
//!   after a rejection the step is not enlarged.
//! - First step: Hairer's starting-step heuristic (the one scipy uses), capped so that the
//!   spectrum of h J lies in a half-disk inside DP5's stability region:
//!   h_0 <= [`DP5_HALF_DISK_RADIUS`] / rho_bound ([`super::FieldBounds`]).

use super::{Axpy, Integrator, IntegratorInfo, Plain, StepOutcome, StepReport, VectorField};
use crate::error::{try_vec, BearingError, Result};

/// Nodes c_i of the Dormand–Prince tableau.
pub const DP_C: [f64; 7] = [0.0, 1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0, 1.0, 1.0];
/// Coefficients a_ij (row i = stage i, j < i); row 6 equals the 5th-order weights (FSAL).
pub const DP_A: [[f64; 6]; 7] = [
    [0.0; 6],
    [1.0 / 5.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0],
    [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0],
    [
        19372.0 / 6561.0,
        -25360.0 / 2187.0,
        64448.0 / 6561.0,
        -212.0 / 729.0,
        0.0,
        0.0,
    ],
    [
        9017.0 / 3168.0,
        -355.0 / 33.0,
        46732.0 / 5247.0,
        49.0 / 176.0,
        -5103.0 / 18656.0,
        0.0,
    ],
    [
        35.0 / 384.0,
        0.0,
        500.0 / 1113.0,
        125.0 / 192.0,
        -2187.0 / 6784.0,
        11.0 / 84.0,
    ],
];
/// Weights of the propagated 5th-order solution.
pub const DP_B: [f64; 7] = [
    35.0 / 384.0,
    0.0,
    500.0 / 1113.0,
    125.0 / 192.0,
    -2187.0 / 6784.0,
    11.0 / 84.0,
    0.0,
];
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

/// Most accepted steps a Dormand–Prince run may need, checked before the run
/// ([`check_step_cap`]): ~10^12 steps are days of work even on a 2-agent formation.
pub const MAX_ADAPTIVE_STEPS: f64 = 1e12;

/// Real-axis extent of DP5's stability region (|R(-3.31)| ~ 1): once the transient has decayed,
/// the adaptive step of a stiff run hovers near 3.31 / rho, so t_end rho / 3.31 estimates its
/// step count (from below when rho is the true spectral radius).
pub const DP5_REAL_STABILITY: f64 = 3.31;

/// Refuses, before anything runs, an adaptive run that cannot finish: more than
/// [`MAX_ADAPTIVE_STEPS`] steps of at most `max_step` (a strict lower bound on the count), or,
/// unless `control_tol` may stop the run at convergence (`may_converge`), about that many
/// stability-limited steps (t_end rho_bound / 3.31; also when t + max_step == t, i.e. no
/// progress in double precision).
pub fn check_step_cap(
    t_end: f64,
    max_step: Option<f64>,
    rho_bound: f64,
    may_converge: bool,
) -> Result<()> {
    if let Some(h) = max_step {
        let steps = t_end / h;
        if steps > MAX_ADAPTIVE_STEPS || t_end + h == t_end {
            return Err(BearingError::too_large(format!(
                "method='rk45' with t_end = {t_end:e} and max_step = {h:e} needs at least {steps:.3e} steps, more \
                 than the cap of {MAX_ADAPTIVE_STEPS:.0e} adaptive steps (dynamics::dopri5::MAX_ADAPTIVE_STEPS): raise \
                 max_step or lower t_end"
            )));
        }
    }
    if !may_converge && rho_bound.is_finite() && rho_bound > 0.0 {
        let steps = t_end * rho_bound / DP5_REAL_STABILITY;
        if steps > MAX_ADAPTIVE_STEPS {
            return Err(BearingError::too_large(format!(
                "method='rk45' to t_end = {t_end:e} needs about {steps:.3e} stability-limited steps (t_end x \
                 spectral radius bound {rho_bound:.3e} / {DP5_REAL_STABILITY}), more than the cap of \
                 {MAX_ADAPTIVE_STEPS:.0e} adaptive steps (dynamics::dopri5::MAX_ADAPTIVE_STEPS): lower t_end, or pass \
                 control_tol so that the run stops once the formation has converged"
            )));
        }
    }
    Ok(())
}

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

/// Counters and what the error control achieved (an estimate, see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdaptiveStats {
    pub accepted: usize,
    pub rejected: usize,
    /// Applications of the field (6 per attempted step, plus 2 at the start).
    pub evaluations: usize,
    pub first_step: f64,
    /// The stability cap on the first step, DP5_HALF_DISK_RADIUS / rho_bound.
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

/// The tolerances and step limits of a Dormand–Prince run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dopri5Options {
    /// Relative tolerance, in [MIN_RTOL, 1).
    pub rtol: f64,
    /// Absolute tolerance (> 0), in the units of the positions.
    pub atol: f64,
    /// Initial step (default: Hairer's heuristic, stability-capped).
    pub first_step: Option<f64>,
    /// Largest step (default: unlimited).
    pub max_step: Option<f64>,
}

impl Dopri5Options {
    pub fn validate(&self, t_end: f64) -> Result<()> {
        let positive = |v: f64, what: &str| -> Result<()> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(BearingError::parameter(format!(
                    "{what} must be finite and > 0; got {v}"
                )))
            }
        };
        if !(self.rtol.is_finite() && self.rtol >= MIN_RTOL && self.rtol < 1.0) {
            return Err(BearingError::parameter(format!(
                "rtol must be in [{MIN_RTOL:.1e}, 1) for method='rk45' (100 x machine epsilon: smaller values ask for \
                 more than double precision can deliver); got {:?}",
                self.rtol
            )));
        }
        positive(self.atol, "atol")?;
        if let Some(h) = self.first_step {
            positive(h, "first_step")?;
            if h > t_end {
                return Err(BearingError::parameter(format!(
                    "first_step = {h} exceeds the run length t_end = {t_end}"
                )));
            }
        }
        if let Some(h) = self.max_step {
            if h.is_nan() || h <= 0.0 {
                return Err(BearingError::parameter(format!(
                    "max_step must be > 0 (inf allowed); got {h}"
                )));
            }
        }
        Ok(())
    }
}

/// Adaptive Dormand–Prince 5(4) with FSAL, PI step control and a stability-capped first step.
#[derive(Debug, Clone)]
pub struct Dopri5 {
    options: Dopri5Options,
    /// Stage derivatives k_1..k_7 (k_1 = f(x)).
    k: [Vec<f64>; 7],
    /// Ping-pong stage inputs; after a step, y[0] holds the new solution.
    y: [Vec<f64>; 2],
    h: f64,
    control_norm: f64,
    p0_norm: f64,
    error_sum: f64,
    previous_error: f64,
    last_rejected: bool,
    stats: AdaptiveStats,
}

fn rms_sum_to_norm(sum: f64, len: usize) -> f64 {
    if len == 0 {
        0.0
    } else {
        (sum / len as f64).sqrt()
    }
}

impl Dopri5 {
    /// Prepares a run of `field` from x0 (internal order) at t = 0 towards `t_end`: k1 = f(x0)
    /// and the first step.
    pub fn new<F: VectorField>(
        field: &F,
        x0: &[f64],
        t_end: f64,
        options: Dopri5Options,
    ) -> Result<Self> {
        if !(t_end.is_finite() && t_end > 0.0) {
            return Err(BearingError::parameter(format!(
                "t_end must be finite and > 0; got {t_end}"
            )));
        }
        options.validate(t_end)?;
        let len = x0.len();
        let mut k: [Vec<f64>; 7] = Default::default();
        for v in k.iter_mut() {
            *v = try_vec(0.0, len, "Dormand-Prince stage vector")?;
        }
        let mut y: [Vec<f64>; 2] = Default::default();
        for v in y.iter_mut() {
            *v = try_vec(0.0, len, "Dormand-Prince stage vector")?;
        }
        let control_sq = field.eval(0.0, x0, &mut k[0]);
        let rho = field.bounds().spectral_radius_bound;
        let stable_first_step = if rho > 0.0 {
            DP5_HALF_DISK_RADIUS / rho
        } else {
            f64::INFINITY
        };
        let mut dp = Dopri5 {
            options,
            k,
            y,
            h: 0.0,
            control_norm: control_sq.sqrt(),
            p0_norm: x0.iter().map(|v| v * v).sum::<f64>().sqrt(),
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
        };
        let max_step = options.max_step.unwrap_or(f64::INFINITY);
        // An explicit first step is taken as given (capped by max_step only).
        let h0 = match options.first_step {
            Some(h) => h.min(max_step),
            None => dp
                .initial_step(field, x0, t_end)
                .min(stable_first_step)
                .min(max_step)
                .min(t_end),
        };
        dp.h = h0;
        dp.stats.first_step = h0;
        Ok(dp)
    }

    /// [`Self::new`] after [`check_step_cap`] (`may_converge`: a control_tol may end the run).
    pub fn new_capped<F: VectorField>(
        may_converge: bool,
        field: &F,
        x0: &[f64],
        t_end: f64,
        options: Dopri5Options,
    ) -> Result<Self> {
        options.validate(t_end)?;
        check_step_cap(
            t_end,
            options.max_step,
            field.bounds().spectral_radius_bound,
            may_converge,
        )?;
        Self::new(field, x0, t_end, options)
    }

    pub fn options(&self) -> &Dopri5Options {
        &self.options
    }

    pub fn stats(&self) -> AdaptiveStats {
        let mut s = self.stats;
        s.error_estimate = if self.p0_norm > 0.0 {
            self.error_sum / self.p0_norm
        } else {
            0.0
        };
        s
    }

    /// The step the next attempt will use (before clipping at t_end).
    pub fn next_step(&self) -> f64 {
        self.h
    }

    /// Hairer's starting step (HNW I, Sec. II.4; scipy's select_initial_step): from
    /// d0 = ||x||, d1 = ||f(x)|| and a difference quotient d2 ~ ||f'|| ||f|| in the weighted RMS
    /// norm, h = min(100 h0, (0.01 / max(d1, d2))^(1/5)) with h0 = 0.01 d0 / d1.
    fn initial_step<F: VectorField>(&mut self, field: &F, x: &[f64], t_end: f64) -> f64 {
        let (rtol, atol) = (self.options.rtol, self.options.atol);
        let len = x.len();
        let (mut s0, mut s1) = (0.0, 0.0);
        for (x, f) in x.iter().zip(&self.k[0]) {
            let sc = atol + rtol * x.abs();
            s0 += (x / sc).powi(2);
            s1 += (f / sc).powi(2);
        }
        let (d0, d1) = (rms_sum_to_norm(s0, len), rms_sum_to_norm(s1, len));
        let h0 = if d0 < 1e-5 || d1 < 1e-5 {
            1e-6
        } else {
            0.01 * d0 / d1
        };
        let h0 = h0.min(t_end);
        let d = field.d();
        let (first, rest) = self.k.split_first_mut().expect("seven stage vectors");
        let (k1, scratch) = (&first[..], &mut rest[0]);
        let s2 = field.sweep(
            h0,
            &Axpy { x, c: h0, k: k1 },
            scratch,
            &mut [],
            |i, acc, o, _| {
                let mut s = 0.0;
                for a in 0..d {
                    let idx = i * d + a;
                    o[a] = acc[a];
                    let sc = atol + rtol * x[idx].abs();
                    s += ((o[a] - k1[idx]) / sc).powi(2);
                }
                [s, 0.0, 0.0]
            },
        )[0];
        self.stats.evaluations += 1;
        let d2 = rms_sum_to_norm(s2, len) / h0;
        let h1 = if d1 <= 1e-15 && d2 <= 1e-15 {
            (h0 * 1e-3).max(1e-6)
        } else {
            (0.01 / d1.max(d2)).powf(1.0 / 5.0)
        };
        (100.0 * h0).min(h1)
    }

    /// One attempted step of size h from (t, x): fills k_2..k_7 and y[0] = x_new.
    /// Returns (weighted RMS error norm, ||f(x_new)||^2, ||err||_2^2, ||x_new||^2).
    fn attempt<F: VectorField>(
        &mut self,
        field: &F,
        t: f64,
        x: &[f64],
        h: f64,
    ) -> (f64, f64, f64, f64) {
        let (rtol, atol) = (self.options.rtol, self.options.atol);
        let [ya, yb] = &mut self.y;
        let mut new_sq = 0.0;
        for q in 1..7 {
            // Stage q (0-based) computes k_q = f(y_q); stages 1..5 also form y_{q+1}.
            let (done, rest) = self.k.split_at_mut(q);
            let kq = &mut rest[0];
            // y_q lives in ya for even q, yb for odd q >= 3 (y_1 is formed on the fly).
            let (src, dst): (&[f64], &mut [f64]) = if q % 2 == 0 {
                (&ya[..], &mut yb[..])
            } else {
                (&yb[..], &mut ya[..])
            };
            // The earlier stages with a nonzero coefficient, as fixed-size arrays (no heap, no
            // double indirection in the per-agent loop).
            let mut ks: [&[f64]; 6] = [&[]; 6];
            let mut cs = [0.0f64; 6];
            let mut count = 0;
            let coefficient = |j: usize| {
                if q < 6 {
                    DP_A[q + 1][j]
                } else {
                    DP_B[j] - DP_B_HAT[j]
                }
            };
            for j in 0..q {
                if coefficient(j) != 0.0 {
                    ks[count] = &done[j][..];
                    cs[count] = h * coefficient(j);
                    count += 1;
                }
            }
            let (ks, cs) = (&ks[..count], &cs[..count]);
            let tq = t + DP_C[q] * h;
            if q < 6 {
                let own = h * DP_A[q + 1][q];
                let epilogue = |i: usize, acc: &[f64], ko: &mut [f64], yo: &mut [f64]| {
                    // d from acc's length: a constant once inlined into the fixed-size kernel.
                    let d = acc.len();
                    let base = i * d;
                    let xi = &x[base..base + d];
                    for a in 0..d {
                        ko[a] = acc[a];
                        yo[a] = xi[a] + own * acc[a];
                    }
                    for (k, &c) in ks.iter().zip(cs) {
                        let kj = &k[base..base + d];
                        for a in 0..d {
                            yo[a] += c * kj[a];
                        }
                    }
                    // y_6 (formed at q = 5) is the new solution (row 6 of A = b): its norm.
                    [
                        if q == 5 {
                            yo.iter().map(|v| v * v).sum()
                        } else {
                            0.0
                        },
                        0.0,
                        0.0,
                    ]
                };
                let sums = if q == 1 {
                    field.sweep(
                        tq,
                        &Axpy {
                            x,
                            c: h * DP_A[1][0],
                            k: &done[0],
                        },
                        kq,
                        dst,
                        epilogue,
                    )
                } else {
                    field.sweep(tq, &Plain(src), kq, dst, epilogue)
                };
                if q == 5 {
                    new_sq = sums[0];
                }
            } else {
                // Last stage: k_7 = f(x_new) (FSAL) and the error estimate.
                let e7 = h * (DP_B[6] - DP_B_HAT[6]);
                let y_new = src;
                let sums = field.sweep(tq, &Plain(y_new), kq, &mut [], |i, acc, ko, _| {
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
                        ko[a] = acc[a];
                        err[a] = e7 * acc[a];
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
                return (rms_sum_to_norm(sums[0], x.len()), sums[1], sums[2], new_sq);
            }
        }
        unreachable!("the loop returns at the last stage")
    }
}

impl<F: VectorField> Integrator<F> for Dopri5 {
    fn name(&self) -> &'static str {
        "rk45"
    }
    fn info(&self) -> IntegratorInfo {
        IntegratorInfo::Dopri5(self.stats())
    }
    fn planned_steps(&self) -> Option<usize> {
        None
    }
    fn time_of_step(&self, _step: usize) -> Option<f64> {
        None
    }
    fn evaluations(&self) -> usize {
        self.stats.evaluations
    }
    fn dense_stages(&self) -> Option<[&[f64]; 7]> {
        // After an accepted step k[0] holds k_7 = f(x_new) and k[6] the step's k_1 (FSAL swap).
        let k = &self.k;
        Some([
            &k[6][..],
            &k[1][..],
            &k[2][..],
            &k[3][..],
            &k[4][..],
            &k[5][..],
            &k[0][..],
        ])
    }

    fn step(
        &mut self,
        field: &F,
        t: f64,
        x: &mut Vec<f64>,
        t_end: f64,
        control_tol: Option<f64>,
        want_bearing_error: bool,
    ) -> StepReport {
        let start_control_norm = self.control_norm;
        let start_bearing_error = want_bearing_error.then(|| {
            field
                .target()
                .bearing_error_internal(&x[..field.n() * field.d()])
        });
        let report = |outcome| StepReport {
            start_control_norm,
            start_bearing_error,
            outcome,
        };
        if !start_control_norm.is_finite() {
            return report(StepOutcome::NonFinite);
        }
        if control_tol.is_some_and(|tol| start_control_norm <= tol) {
            return report(StepOutcome::Converged);
        }
        let max_step = self.options.max_step.unwrap_or(f64::INFINITY);
        let mut h = self.h.min(max_step);
        // The last step ends exactly at t_end (and a sliver of a step is merged into it).
        let last = t + h * (1.0 + 1e-12) >= t_end;
        if last {
            h = t_end - t;
        }
        let min_step = 16.0 * f64::EPSILON * t.abs().max(h.abs()).max(f64::MIN_POSITIVE);
        if h.is_nan() || h < min_step {
            return report(StepOutcome::StepSizeUnderflow);
        }
        let (err, control_sq, err_sq, new_sq) = self.attempt(field, t, x, h);
        if err.is_finite() && err <= 1.0 && new_sq.is_finite() && control_sq.is_finite() {
            // Accept: x <- y_new, k1 <- k7 (FSAL).
            std::mem::swap(x, &mut self.y[0]);
            self.k.swap(0, 6);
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
                (SAFETY * err.powf(-alpha) * self.previous_error.powf(PI_BETA))
                    .clamp(MIN_FACTOR, MAX_FACTOR)
            };
            let fac = if self.last_rejected {
                fac.min(1.0)
            } else {
                fac
            };
            self.previous_error = err.max(1e-4);
            self.last_rejected = false;
            self.h = h * fac;
            let t_new = if last { t_end } else { t + h };
            report(StepOutcome::Accepted {
                t: t_new,
                h,
                norm_sq: new_sq,
            })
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
            report(StepOutcome::Rejected { h })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tableau_satisfies_the_order_conditions_and_fsal() {
        // Row sums are the nodes; both weight vectors sum to 1; FSAL row = 5th-order weights.
        for i in 0..7 {
            assert!(
                (DP_A[i].iter().sum::<f64>() - DP_C[i]).abs() < 1e-14,
                "row {i}"
            );
        }
        assert!((DP_B.iter().sum::<f64>() - 1.0).abs() < 1e-15);
        assert!((DP_B_HAT.iter().sum::<f64>() - 1.0).abs() < 1e-15);
        assert_eq!(&DP_A[6][..], &DP_B[..6]);
        // Nonlinear order conditions of order <= 4 (b^T c^(k-1) = 1/k, b^T A c = 1/6, ...) for
        // both; 5th-order ones for b only.
        let dot = |w: &[f64; 7], v: &[f64; 7]| w.iter().zip(v).map(|(a, b)| a * b).sum::<f64>();
        let ac: [f64; 7] = std::array::from_fn(|i| (0..6).map(|j| DP_A[i][j] * DP_C[j]).sum());
        let ac2: [f64; 7] =
            std::array::from_fn(|i| (0..6).map(|j| DP_A[i][j] * DP_C[j] * DP_C[j]).sum());
        let aac: [f64; 7] = std::array::from_fn(|i| (0..6).map(|j| DP_A[i][j] * ac[j]).sum());
        for w in [&DP_B, &DP_B_HAT] {
            for k in 1..=4 {
                let ck: [f64; 7] = std::array::from_fn(|i| DP_C[i].powi(k - 1));
                assert!(
                    (dot(w, &ck) - 1.0 / k as f64).abs() < 1e-14,
                    "b^T c^{} ",
                    k - 1
                );
            }
            assert!((dot(w, &ac) - 1.0 / 6.0).abs() < 1e-14);
            let c_ac: [f64; 7] = std::array::from_fn(|i| DP_C[i] * ac[i]);
            assert!((dot(w, &c_ac) - 1.0 / 8.0).abs() < 1e-14);
            assert!((dot(w, &ac2) - 1.0 / 12.0).abs() < 1e-14);
            assert!((dot(w, &aac) - 1.0 / 24.0).abs() < 1e-14);
        }
        let c4: [f64; 7] = std::array::from_fn(|i| DP_C[i].powi(4));
        assert!((dot(&DP_B, &c4) - 0.2).abs() < 1e-14);
        assert!(
            (dot(&DP_B_HAT, &c4) - 0.2).abs() > 1e-4,
            "the embedded solution is only 4th order"
        );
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
        assert!(
            (sq[0] - 1.0).abs() < 1e-15 && sq[1..6].iter().all(|v| v.abs() < 1e-14),
            "{sq:?}"
        );
        let q: Vec<f64> = (6..15).step_by(2).map(|k| sq[k]).collect();
        let q_at = |s: f64| q.iter().rev().fold(0.0, |acc, &a| acc * s + a);
        let r2 = r * r;
        let q_lip: f64 = q
            .iter()
            .enumerate()
            .skip(1)
            .map(|(k, a)| k as f64 * a.abs() * r2.powi(k as i32 - 1))
            .sum();
        let samples = 100_000;
        let q_max = (0..=samples)
            .map(|k| q_at(r2 * k as f64 / samples as f64))
            .fold(f64::NEG_INFINITY, f64::max);
        assert!(
            q_max + q_lip * r2 / samples as f64 / 2.0 < 0.0,
            "q_max {q_max}"
        );
        // Part 2, the arc z = r e^{i theta}, theta in [pi/2, 3pi/2]: |d/dtheta R| <= lip.
        let lip = r
            * (1..8)
                .map(|k| k as f64 * c[k].abs() * r.powi(k as i32 - 1))
                .sum::<f64>();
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
}

#[cfg(test)]
mod step_cap_tests {
    use super::*;

    #[test]
    fn step_cap_refuses_runs_that_cannot_finish() {
        assert!(check_step_cap(10.0, None, 4.0, false).is_ok());
        assert!(check_step_cap(10.0, Some(1e-3), 4.0, false).is_ok());
        for (t_end, max_step, may_converge) in [
            (1e300, None, false),
            (1.0, Some(1e-300), true),
            (1e300, Some(1.0), true),
            (1e20, Some(1e4), false), // t + h == t
        ] {
            match check_step_cap(t_end, max_step, 4.0, may_converge) {
                Err(BearingError::TooLarge(m)) => assert!(m.contains("MAX_ADAPTIVE_STEPS"), "{m}"),
                other => panic!("{t_end} {max_step:?}: {other:?}"),
            }
        }
        // control_tol may end the run: only the strict max_step bound applies.
        assert!(check_step_cap(1e300, None, 4.0, true).is_ok());
    }
}
