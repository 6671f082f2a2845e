//! Fixed-step classical RK4 and its a-priori step choice.
//!
//! - For a linear law f(p) = -L_B p, RK4 is the degree-4 Taylor polynomial
//!   R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24 of exp(z) at z = -h L_B, applied in Horner form with two
//!   work vectors: y = x - (h/4) L x; y = x - (h/3) L y; y = x - (h/2) L y; x <- x - h L y (one
//!   pass over the edge data per stage, four per step). The first pass also yields ||L_B x||
//!   (the control norm) and, when a record needs it, the bearing error of x.
//! - For any other field, the classic four stages k1..k4 with the stage inputs x + c k formed on
//!   the fly during the gathers and the update x + h/6 (k1 + 2 k2 + 2 k3 + k4) accumulated in the
//!   stage epilogues (four passes, three work vectors). For a linear field both forms are the same
//!   polynomial (they differ by rounding); the Horner form moves less memory per step.
//! - Step size ([`choose_step`]): stability from the largest left half-disk inside RK4's stability
//!   region ([`RK4_HALF_DISK_RADIUS`], checked in the tests by a max-modulus argument) and a bound
//!   on the spectral radius of the Jacobian (block Gershgorin for L_B); for a linear field,
//!   accuracy from the remainder of the Taylor series and a bound on ||L_B||_2 (see
//!   [`StepChoice::error_bound`] for what it guarantees).

use super::{
    Axpy, FieldBounds, Integrator, IntegratorInfo, Plain, StepOutcome, StepReport, VectorField,
};
use crate::error::{BearingError, Result};

/// Radius r of a half-disk {|z| <= r, Re z <= 0} that lies inside RK4's stability region
/// {|R(z)| <= 1}. The largest such radius is about 2.6157 (computed in the tests); 2.5 leaves a
/// margin of 4% against rounding in the spectral bound.
pub const RK4_HALF_DISK_RADIUS: f64 = 2.5;

/// Default relative accuracy of a simulation with `dt = None`: ||p_N - p(t_end)|| <= rtol ||p0||.
pub const DEFAULT_SIM_RTOL: f64 = 1e-6;

/// Largest number of RK4 steps a run may plan (t_end / dt).
const MAX_STEPS: f64 = 1e15;

/// |R(re + i im)| for RK4's stability polynomial R.
pub fn rk4_amplification(re: f64, im: f64) -> f64 {
    // Horner in complex arithmetic.
    let coeffs = [1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0, 1.0];
    let (mut a, mut b) = (0.0f64, 0.0f64);
    for c in coeffs {
        let (na, nb) = (a * re - b * im + c, a * im + b * re);
        a = na;
        b = nb;
    }
    a.hypot(b)
}

/// sum_{k >= 5} x^k / k!, the remainder of exp after RK4's Taylor polynomial (x >= 0), without
/// cancellation.
pub fn rk4_remainder(x: f64) -> f64 {
    let mut term = x.powi(5) / 120.0;
    let mut sum = 0.0;
    let mut k = 5.0;
    while term > sum * 1e-17 && term > 0.0 && sum.is_finite() {
        sum += term;
        k += 1.0;
        term *= x / k;
    }
    sum
}

/// The step a simulation uses and what it guarantees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepChoice {
    pub dt: f64,
    pub steps: usize,
    /// RK4_HALF_DISK_RADIUS / spectral_radius_bound: every larger step is rejected.
    pub max_stable_dt: f64,
    /// Largest step meeting `rtol` by the a-priori bound (infinite when L_B = 0; NaN for a
    /// nonlinear field, which has no such bound).
    pub accuracy_dt: f64,
    pub rtol: f64,
    /// A-priori bound on ||p_N - p(t_end)|| / ||p0||: steps * rk4_remainder(dt * norm_bound).
    /// It follows from e_N = sum_k R^(N-1-k) (R - E) E^k p0 with E = exp(-dt L_B) and
    /// ||R - E|| <= rk4_remainder(dt ||L_B||), and is rigorous when ||R^j|| and ||E^k|| <= 1, which
    /// holds for undirected formations (symmetric PSD L_B with dt <= max_stable_dt). For directed
    /// formations it is an estimate: it may be exceeded by the transient growth factor
    /// sup_t ||exp(-t L_B)||. NaN for a nonlinear field.
    pub error_bound: f64,
    pub bounds: FieldBounds,
}

/// Chooses the RK4 step for a run of length `t_end` (see [`StepChoice`]). With `dt = Some(h)`,
/// h must be positive and at most `max_stable_dt` (else the error names the largest safe step);
/// the run then takes N = ceil(t_end / h) equal steps of t_end / N <= h, so it ends exactly at
/// t_end. `linear`: the field is -L_B p, whose Taylor remainder gives the accuracy step and the
/// a-priori bound; otherwise `dt = None` takes the stability limit and reports no bound.
pub fn choose_step(
    bounds: &FieldBounds,
    linear: bool,
    t_end: f64,
    dt: Option<f64>,
    rtol: f64,
) -> Result<StepChoice> {
    if !(t_end.is_finite() && t_end > 0.0) {
        return Err(BearingError::parameter(format!(
            "t_end must be finite and > 0; got {t_end}"
        )));
    }
    if !(rtol.is_finite() && rtol > 0.0 && rtol < 1.0) {
        return Err(BearingError::parameter(format!(
            "rtol must be in (0, 1); got {rtol}"
        )));
    }
    let rho = bounds.spectral_radius_bound;
    let nu = bounds.lipschitz_bound;
    let max_stable_dt = if rho > 0.0 {
        RK4_HALF_DISK_RADIUS / rho
    } else {
        f64::INFINITY
    };
    // Accuracy: the smallest N with N * remainder((t_end / N) nu) <= rtol. The left side
    // decreases in N, so bisect on N (in floating point, N up to 2^53).
    let accuracy_dt = if !linear {
        f64::NAN
    } else if nu > 0.0 {
        let total = |steps: f64| steps * rk4_remainder(t_end / steps * nu);
        let (mut lo, mut hi) = (1.0f64, 1.0f64);
        while total(hi) > rtol && hi < 9.0e15 {
            hi *= 2.0;
        }
        while hi - lo > 1.0 {
            let mid = ((lo + hi) / 2.0).floor();
            if total(mid) > rtol {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let steps = if total(lo) <= rtol { lo } else { hi };
        t_end / steps
    } else {
        f64::INFINITY
    };
    let requested = match dt {
        None if linear => accuracy_dt.min(max_stable_dt).min(t_end),
        None => max_stable_dt.min(t_end),
        Some(h) => {
            if !(h.is_finite() && h > 0.0) {
                return Err(BearingError::parameter(format!(
                    "dt must be finite and > 0; got {h:?}"
                )));
            }
            if h > max_stable_dt {
                return Err(BearingError::parameter(format!(
                    "dt = {h:?} is too large for RK4 on this formation: the largest safe step is {max_stable_dt:.6e} \
                     (= {RK4_HALF_DISK_RADIUS} / {rho:.6e}, the stability half-disk radius over the \
                     Gershgorin bound on the spectral radius of the law's Jacobian, L_B for the linear law)"
                )));
            }
            h
        }
    };
    let steps_f = (t_end / requested * (1.0 - 1e-14)).ceil().max(1.0);
    if steps_f.is_nan() || steps_f > MAX_STEPS {
        return Err(BearingError::parameter(format!(
            "t_end / dt = {steps_f:.3e} steps is more than this integrator runs (at most {MAX_STEPS:.0e}); use a larger dt \
             or a shorter t_end"
        )));
    }
    let steps = steps_f as usize;
    let dt = t_end / steps as f64;
    let error_bound = if linear {
        steps as f64 * rk4_remainder(dt * nu)
    } else {
        f64::NAN
    };
    Ok(StepChoice {
        dt,
        steps,
        max_stable_dt,
        accuracy_dt,
        rtol,
        error_bound,
        bounds: *bounds,
    })
}

/// Which RK4 form a run uses (the same method: they differ only by rounding).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rk4Form {
    /// Horner form for a linear field (two work vectors, measured faster), classic otherwise.
    Auto,
    /// The classic k1..k4 stages through [`VectorField::sweep`] (any field).
    Classic,
}

/// Fixed-step RK4 with an a-priori step choice (module docs).
#[derive(Debug, Clone)]
pub struct Rk4 {
    choice: StepChoice,
    t_end: f64,
    horner: bool,
    /// Work vectors (internal order): Horner uses a, b; the classic form a, b and s.
    a: Vec<f64>,
    b: Vec<f64>,
    s: Vec<f64>,
    evaluations: usize,
}

impl Rk4 {
    /// RK4 for `field` over [0, t_end] with step `dt` (None: chosen for stability and `rtol`).
    pub fn new<F: VectorField>(field: &F, t_end: f64, dt: Option<f64>, rtol: f64) -> Result<Self> {
        Self::with_form(field, t_end, dt, rtol, Rk4Form::Auto)
    }

    pub fn with_form<F: VectorField>(
        field: &F,
        t_end: f64,
        dt: Option<f64>,
        rtol: f64,
        form: Rk4Form,
    ) -> Result<Self> {
        let linear = field.as_linear().is_some();
        let estimate = !linear && field.step_from_linearization();
        let mut choice = choose_step(&field.bounds(), linear || estimate, t_end, dt, rtol)?;
        if estimate {
            // The linear theory's accuracy step is only an estimate for a nonlinear or
            // non-autonomous field: no a-priori bound is claimed.
            choice.error_bound = f64::NAN;
        }
        let len = field.state_len();
        let horner = linear && form == Rk4Form::Auto;
        let work = |what| crate::error::try_vec(0.0f64, len, what);
        Ok(Rk4 {
            choice,
            t_end,
            horner,
            a: work("RK4 work vector")?,
            b: work("RK4 work vector")?,
            s: if horner {
                Vec::new()
            } else {
                work("RK4 work vector")?
            },
            evaluations: 0,
        })
    }

    pub fn choice(&self) -> &StepChoice {
        &self.choice
    }

    /// True when the Horner form of the linear law is used.
    pub fn is_horner(&self) -> bool {
        self.horner
    }

    /// The classic stages: k1 = f(x) (a), k2 = f(x + h/2 k1) (b), k3 = f(x + h/2 k2) (a),
    /// k4 = f(x + h k3), with s = x + h/6 k1 + h/3 k2 + h/3 k3 + h/6 k4 accumulated on the way.
    /// Returns ||k1||^2 (after the first pass `converged` may stop it: then None).
    fn classic_step<F: VectorField>(
        &mut self,
        field: &F,
        t: f64,
        x: &mut Vec<f64>,
        stop: impl Fn(f64) -> bool,
    ) -> (f64, Option<f64>) {
        let h = self.choice.dt;
        let (a, b, s) = (&mut self.a, &mut self.b, &mut self.s);
        let xs = &x[..];
        let k1_sq = field.sweep(t, &Plain(xs), a, s, |i, acc, ka, sb| {
            let d = acc.len();
            let xi = &xs[i * d..(i + 1) * d];
            let mut sq = 0.0;
            for c in 0..d {
                ka[c] = acc[c];
                sb[c] = xi[c] + h / 6.0 * acc[c];
                sq += acc[c] * acc[c];
            }
            [sq, 0.0, 0.0]
        })[0];
        self.evaluations += 1;
        if stop(k1_sq.sqrt()) {
            return (k1_sq, None);
        }
        field.sweep(
            t + h / 2.0,
            &Axpy {
                x: xs,
                c: h / 2.0,
                k: a,
            },
            b,
            s,
            |_, acc, kb, sb| {
                kb.copy_from_slice(acc);
                for (s, a) in sb.iter_mut().zip(acc) {
                    *s += h / 3.0 * a;
                }
                [0.0; 3]
            },
        );
        field.sweep(
            t + h / 2.0,
            &Axpy {
                x: xs,
                c: h / 2.0,
                k: b,
            },
            a,
            s,
            |_, acc, ka, sb| {
                ka.copy_from_slice(acc);
                for (s, a) in sb.iter_mut().zip(acc) {
                    *s += h / 3.0 * a;
                }
                [0.0; 3]
            },
        );
        let new_sq = field.sweep(
            t + h,
            &Axpy { x: xs, c: h, k: a },
            s,
            &mut [],
            |_, acc, sa, _| {
                let mut sq = 0.0;
                for c in 0..acc.len() {
                    sa[c] += h / 6.0 * acc[c];
                    sq += sa[c] * sa[c];
                }
                [sq, 0.0, 0.0]
            },
        )[0];
        self.evaluations += 3;
        std::mem::swap(x, s);
        (k1_sq, Some(new_sq))
    }
}

impl<F: VectorField> Integrator<F> for Rk4 {
    fn name(&self) -> &'static str {
        "rk4"
    }
    fn info(&self) -> IntegratorInfo {
        IntegratorInfo::Rk4(self.choice)
    }
    fn planned_steps(&self) -> Option<usize> {
        Some(self.choice.steps)
    }
    fn time_of_step(&self, step: usize) -> Option<f64> {
        Some(if step >= self.choice.steps {
            self.t_end
        } else {
            step as f64 * self.choice.dt
        })
    }
    fn evaluations(&self) -> usize {
        self.evaluations
    }
    fn scratch(&mut self) -> Option<&mut [f64]> {
        // Every step writes `a` in full before it reads it (both forms).
        (!self.a.is_empty()).then_some(&mut self.a[..])
    }
    fn release_work(&mut self) {
        self.a = Vec::new();
        self.b = Vec::new();
        self.s = Vec::new();
    }

    fn step(
        &mut self,
        field: &F,
        t: f64,
        x: &mut Vec<f64>,
        _t_end: f64,
        control_tol: Option<f64>,
        want_bearing_error: bool,
    ) -> StepReport {
        let h = self.choice.dt;
        let len = field.state_len();
        if self.a.len() != len {
            // After release_work (not reached by the driver, which stops stepping first).
            self.a = vec![0.0; len];
            self.b = vec![0.0; len];
            if !self.horner {
                self.s = vec![0.0; len];
            }
        }
        let converged = |norm: f64| control_tol.is_some_and(|tol| norm <= tol);
        let (start_control_norm, start_bearing_error, new_sq) =
            match field.as_linear().filter(|_| self.horner) {
                Some(op) => {
                    let (norm, be) = op.rk4_first_stage(h, x, &mut self.a, want_bearing_error);
                    self.evaluations += 1;
                    if converged(norm) || !norm.is_finite() {
                        (norm, be, None)
                    } else {
                        let new_sq = op.rk4_finish_step(h, x, &mut self.a, &mut self.b);
                        self.evaluations += 3;
                        (norm, be, Some(new_sq))
                    }
                }
                None => {
                    let be = want_bearing_error.then(|| {
                        field
                            .target()
                            .bearing_error_internal(&x[..field.n() * field.d()])
                    });
                    let (k1_sq, new_sq) =
                        self.classic_step(field, t, x, |norm| converged(norm) || !norm.is_finite());
                    (k1_sq.sqrt(), be, new_sq)
                }
            };
        let outcome = match new_sq {
            None if converged(start_control_norm) => StepOutcome::Converged,
            None => StepOutcome::NonFinite,
            Some(sq) if sq.is_finite() => StepOutcome::Accepted {
                t: t + h,
                h,
                norm_sq: sq,
            },
            Some(_) => {
                // Roll back to the last finite state (both forms leave it in their last buffer).
                if self.horner {
                    std::mem::swap(x, &mut self.b);
                } else {
                    std::mem::swap(x, &mut self.s);
                }
                StepOutcome::NonFinite
            }
        };
        StepReport {
            start_control_norm,
            start_bearing_error,
            outcome,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::test_support::{dist, fig4a, norm, ring_with_chords, Lcg};
    use crate::dynamics::{AgentOrdering, LinearBearingLaw};

    #[test]
    fn half_disk_radius_is_inside_the_rk4_stability_region() {
        // Max modulus principle: R is a polynomial, so |R| <= 1 on the boundary of the half-disk
        // {|z| <= r, Re z <= 0} implies it inside. Boundary part 1, the imaginary segment:
        // |R(iy)|^2 = 1 - y^6/72 + y^8/576 <= 1 iff y^2 <= 8, and r^2 = 6.25 <= 8.
        let r = RK4_HALF_DISK_RADIUS;
        assert!(r * r <= 8.0);
        for k in 0..=1000 {
            let y = r * k as f64 / 1000.0;
            let closed = (1.0 - y.powi(6) / 72.0 + y.powi(8) / 576.0).sqrt();
            assert!((rk4_amplification(0.0, y) - closed).abs() < 1e-13);
        }
        // Part 2, the arc z = r e^{i theta}, theta in [pi/2, 3pi/2]: sample with spacing delta;
        // |d/dtheta R(r e^{i theta})| <= r (1 + r + r^2/2 + r^3/6) = lip, so between samples
        // |R| exceeds the sampled maximum by at most lip * delta / 2.
        let lip = r * (1.0 + r + r * r / 2.0 + r.powi(3) / 6.0);
        let samples = 200_000;
        let delta = std::f64::consts::PI / samples as f64;
        let max_sampled = (0..=samples)
            .map(|k| {
                let th = std::f64::consts::FRAC_PI_2 + k as f64 * delta;
                rk4_amplification(r * th.cos(), r * th.sin())
            })
            .fold(0.0, f64::max);
        assert!(
            max_sampled + lip * delta / 2.0 + 1e-12 < 1.0,
            "max |R| on the arc = {max_sampled}"
        );
        // The largest admissible radius, for the record: about 2.6157 (so 2.5 has a 4% margin),
        // and just beyond it |R| > 1 somewhere on the arc.
        let arc_max = |rad: f64| {
            (0..=20_000)
                .map(|k| {
                    let th =
                        std::f64::consts::FRAC_PI_2 + k as f64 * std::f64::consts::PI / 20_000.0;
                    rk4_amplification(rad * th.cos(), rad * th.sin())
                })
                .fold(0.0, f64::max)
        };
        assert!(arc_max(2.61) <= 1.0 && arc_max(2.62) > 1.0);
    }

    #[test]
    fn remainder_series_matches_direct_formula() {
        for x in [1e-3f64, 0.1, 0.5, 1.0, 2.5] {
            // Independent evaluation: terms summed from the smallest up, factorials as products.
            let expected: f64 = (5..40)
                .rev()
                .map(|k| x.powi(k) / (1..=k).map(|j| j as f64).product::<f64>())
                .sum();
            assert!(
                (rk4_remainder(x) - expected).abs() <= 1e-14 * expected,
                "{x}"
            );
            // And the closed form where it does not cancel.
            if x >= 1.0 {
                let direct = x.exp() - (1.0 + x + x * x / 2.0 + x.powi(3) / 6.0 + x.powi(4) / 24.0);
                assert!((rk4_remainder(x) - direct).abs() <= 1e-12 * direct);
            }
        }
        assert_eq!(rk4_remainder(0.0), 0.0);
    }
    #[test]
    fn too_large_dt_is_rejected_naming_the_safe_step() {
        let law = LinearBearingLaw::new(&fig4a(), AgentOrdering::Auto);
        let b = law.bounds();
        let safe = choose_step(&b, true, 1.0, None, 1e-6)
            .unwrap()
            .max_stable_dt;
        assert!((safe - RK4_HALF_DISK_RADIUS / b.spectral_radius_bound).abs() < 1e-15);
        match choose_step(&b, true, 1.0, Some(safe * 1.01), 1e-6) {
            Err(BearingError::InvalidParameter(m)) => {
                assert!(m.contains(&format!("{safe:.6e}")), "{m}")
            }
            other => panic!("expected rejection, got {other:?}"),
        }
        assert!(choose_step(&b, true, 1.0, Some(safe), 1e-6).is_ok());
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(matches!(
                choose_step(&b, true, 1.0, Some(bad), 1e-6),
                Err(BearingError::InvalidParameter(_))
            ));
            assert!(matches!(
                choose_step(&b, true, bad, None, 1e-6),
                Err(BearingError::InvalidParameter(_))
            ));
        }
        assert!(choose_step(&b, true, 1.0, None, 0.0).is_err());
        // More steps than the integrator runs: refused, not overflowed.
        assert!(matches!(
            choose_step(&b, true, 1e300, Some(safe), 1e-6),
            Err(BearingError::InvalidParameter(_))
        ));
        // A nonlinear field: the stability step, no bound.
        let c = choose_step(&b, false, 1.0, None, 1e-6).unwrap();
        assert!(c.dt <= safe && c.error_bound.is_nan() && c.accuracy_dt.is_nan());
    }

    #[test]
    fn horner_and_classic_forms_are_the_same_method_through_one_driver() {
        // The classic k1..k4 form through the generic VectorField seam and the Horner form of
        // the linear law agree to rounding, step by step (same records), on a reordered
        // formation large enough for the parallel path.
        let mut rng = Lcg(47);
        let n = 2600;
        let f = ring_with_chords(&mut rng, n, 3);
        let p0: Vec<f64> = f.positions().iter().map(|v| v + 0.3 * rng.next()).collect();
        let law = LinearBearingLaw::new(&f, AgentOrdering::Auto);
        let mut horner = Rk4::new(&law, 0.4, Some(0.02), 1e-6).unwrap();
        let mut classic = Rk4::with_form(&law, 0.4, Some(0.02), 1e-6, Rk4Form::Classic).unwrap();
        assert!(horner.is_horner() && !classic.is_horner());
        let mut xh = law.target().to_internal(&p0);
        let mut xc = xh.clone();
        for k in 0..20 {
            let t = k as f64 * 0.02;
            let rh = Integrator::<LinearBearingLaw>::step(
                &mut horner,
                &law,
                t,
                &mut xh,
                0.4,
                None,
                true,
            );
            let rc = Integrator::<LinearBearingLaw>::step(
                &mut classic,
                &law,
                t,
                &mut xc,
                0.4,
                None,
                true,
            );
            assert!(
                (rh.start_control_norm - rc.start_control_norm).abs()
                    <= 1e-12 * rh.start_control_norm
            );
            assert!(
                (rh.start_bearing_error.unwrap() - rc.start_bearing_error.unwrap()).abs()
                    <= 1e-12 * rh.start_bearing_error.unwrap()
            );
            assert!(matches!(rh.outcome, StepOutcome::Accepted { .. }));
            assert!(dist(&xh, &xc) <= 1e-13 * norm(&xh), "step {k}");
        }
        assert_eq!(Integrator::<LinearBearingLaw>::evaluations(&horner), 80);
        assert_eq!(Integrator::<LinearBearingLaw>::evaluations(&classic), 80);
    }
}
