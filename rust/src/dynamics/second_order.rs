//! Double-integrator agents: pddot = k_p f(t, p) - k_v pdot for any first-order law f (the
//! linear law (3), f = -L_B p, or the bearing-only law, with or without leaders), as one
//! [`VectorField`] on the state x = (p, v) ([`SecondOrder`]).
//!
//! Layout: x has 2 n d entries, the positions p (n x d, internal agent order) followed by the
//! velocities v (n x d, same order), so the field is x' = (v, k_p f(t, p) - k_v v). A sweep
//! visits 2n rows of d entries: rows 0..n are the position rows (derivative v_i), rows n..2n the
//! velocity rows (derivative k_p f_i - k_v v_i); every integrator sees rows of d entries exactly
//! as for a first-order law, so RK4 (classic form) and Dormand–Prince run it unchanged, and the
//! driver's records, budgets, divergence test (on |x| = |(p, v)|) and stop reasons apply. The
//! inner law reads its positions through the same [`Gather`] (rows 0..n of the stage input), and
//! the velocity of row i is row n + i.
//!
//! Leaders: their position and velocity rows of the field are 0 (as for [`super::WithLeaders`]);
//! the inner law reads their positions from the path at every stage time, and after every
//! accepted step the driver sets their positions to the path and their velocities to its
//! derivative ([`VectorField::prescribe_velocity`]: exact for the built-in maneuvers, finite
//! differences for other paths). Their velocities do not enter the followers' law here.
//!
//! Jacobian bounds: with J_1 the inner law's Jacobian, J = [[0, I], [k_p J_1, -k_v I]]. Its
//! blocks commute, so every eigenvalue mu solves mu^2 + k_v mu = k_p lambda for an eigenvalue
//! lambda of J_1: |mu| <= (k_v + sqrt(k_v^2 + 4 k_p |lambda|)) / 2; and
//! ||J||_2 <= sqrt(1 + k_v^2) + k_p ||J_1||_2 (the [[0, I], [0, -k_v I]] part has norm
//! sqrt(1 + k_v^2)).

use super::{BearingOperator, FieldBounds, FieldFault, Gather, VectorField};
use crate::error::{BearingError, Result};

/// The gains of the double integrator and the initial velocities.
#[derive(Debug, Clone, PartialEq)]
pub struct SecondOrderSpec {
    pub kp: f64,
    pub kv: f64,
    /// v(0) (n x d, user order); None: zero. Leaders' rows are replaced by their path's velocity.
    pub v0: Option<Vec<f64>>,
}

impl SecondOrderSpec {
    pub fn new(kp: f64, kv: f64) -> Self {
        SecondOrderSpec { kp, kv, v0: None }
    }

    /// k_p and k_v finite and > 0; v0 of n x d finite values.
    pub fn validate(&self, n: usize, d: usize) -> Result<()> {
        for (name, g) in [("kp", self.kp), ("kv", self.kv)] {
            if !(g.is_finite() && g > 0.0) {
                return Err(BearingError::parameter(format!(
                    "{name} (double-integrator gain) must be finite and > 0; got {g}"
                )));
            }
        }
        if let Some(v0) = &self.v0 {
            if v0.len() != n * d {
                return Err(BearingError::parameter(format!(
                    "v0 (initial velocities) must have shape ({n}, {d}); got {} values",
                    v0.len()
                )));
            }
            if let Some(k) = v0.iter().position(|v| !v.is_finite()) {
                return Err(BearingError::parameter(format!(
                    "v0 (initial velocities): agent {} has the non-finite component {}",
                    k / d.max(1),
                    v0[k]
                )));
            }
        }
        Ok(())
    }
}

/// Double-integrator agents running `inner` as their acceleration law (module docs).
#[derive(Debug)]
pub struct SecondOrder<F> {
    inner: F,
    kp: f64,
    kv: f64,
    /// v(0) in the internal order.
    v0: Vec<f64>,
    /// Per internal agent: a leader.
    leader: Vec<bool>,
    bounds: FieldBounds,
}

/// A sweep epilogue behind a reference (see [`SecondOrder::sweep`]).
type DynEpilogue<'a> = dyn Fn(usize, &[f64], &mut [f64], &mut [f64]) -> [f64; 3] + Sync + 'a;

/// The largest d for which the per-agent work vectors live on the stack.
const STACK_D: usize = 8;

impl<F: VectorField> SecondOrder<F> {
    pub fn new(inner: F, spec: &SecondOrderSpec) -> Result<Self> {
        let (n, d) = (inner.n(), inner.d());
        spec.validate(n, d)?;
        let op = inner.target();
        let v0 = match &spec.v0 {
            Some(v) => op.to_internal(v),
            None => crate::error::try_vec(0.0, n * d, "initial velocities")?,
        };
        let mut leader = vec![false; n];
        for &l in inner.leaders() {
            leader[op.internal_index(l)] = true;
        }
        let b = inner.bounds();
        let (kp, kv) = (spec.kp, spec.kv);
        let bounds = FieldBounds {
            spectral_radius_bound: 0.5
                * (kv + (kv * kv + 4.0 * kp * b.spectral_radius_bound).sqrt()),
            lipschitz_bound: (1.0 + kv * kv).sqrt() + kp * b.lipschitz_bound,
            laplacian: None,
        };
        Ok(SecondOrder {
            inner,
            kp,
            kv,
            v0,
            leader,
            bounds,
        })
    }

    pub fn inner(&self) -> &F {
        &self.inner
    }
    pub fn gains(&self) -> (f64, f64) {
        (self.kp, self.kv)
    }
}

/// The two halves of a work vector of 2 n d entries (both empty for an empty vector).
fn halves(buf: &mut [f64], nd: usize) -> (&mut [f64], &mut [f64]) {
    if buf.is_empty() {
        let (a, b) = buf.split_at_mut(0);
        (a, b)
    } else {
        buf.split_at_mut(nd)
    }
}

fn row(buf: &mut [f64], i: usize, d: usize) -> &mut [f64] {
    if buf.is_empty() {
        buf
    } else {
        &mut buf[i * d..(i + 1) * d]
    }
}

impl<F: VectorField> VectorField for SecondOrder<F> {
    fn target(&self) -> &BearingOperator {
        self.inner.target()
    }

    fn bounds(&self) -> FieldBounds {
        self.bounds
    }

    fn sweep<G, E>(
        &self,
        t: f64,
        input: &G,
        out_a: &mut [f64],
        out_b: &mut [f64],
        epilogue: E,
    ) -> [f64; 3]
    where
        G: Gather,
        E: Fn(usize, &[f64], &mut [f64], &mut [f64]) -> [f64; 3] + Sync,
    {
        let (n, d) = (self.inner.n(), self.inner.d());
        let nd = n * d;
        let (ap, av) = halves(out_a, nd);
        let (bp, bv) = halves(out_b, nd);
        // Position rows: derivative v_i (0 for leaders). One sequential pass (fixed order).
        let mut sums = [0.0f64; 3];
        let mut v = vec![0.0f64; d];
        let zeros = vec![0.0f64; d];
        for i in 0..n {
            let acc: &[f64] = if self.leader[i] {
                &zeros
            } else {
                input.dynamic(n + i, &mut v);
                &v
            };
            let s = epilogue(i, acc, row(ap, i, d), row(bp, i, d));
            for c in 0..3 {
                sums[c] += s[c];
            }
        }
        // Velocity rows: k_p f_i - k_v v_i, fused into the inner law's pass. The epilogue is
        // type-erased so that a law built from `ControlLaw` instantiates finitely.
        let (kp, kv, leader) = (self.kp, self.kv, &self.leader[..]);
        let outer = &epilogue;
        let wrapped = move |i: usize, acc: &[f64], a: &mut [f64], b: &mut [f64]| -> [f64; 3] {
            let mut stack = [0.0f64; 2 * STACK_D];
            let mut heap = Vec::new();
            let (vi, w) = if d <= STACK_D {
                stack[..2 * d].split_at_mut(d)
            } else {
                heap.resize(2 * d, 0.0);
                heap.split_at_mut(d)
            };
            if leader[i] {
                w.iter_mut().for_each(|x| *x = 0.0);
            } else {
                input.dynamic(n + i, vi);
                for c in 0..d {
                    w[c] = kp * acc[c] - kv * vi[c];
                }
            }
            outer(n + i, w, a, b)
        };
        let erased: &DynEpilogue = &wrapped;
        let s = self.inner.sweep(t, input, av, bv, erased);
        [sums[0] + s[0], sums[1] + s[1], sums[2] + s[2]]
    }

    fn state_len(&self) -> usize {
        2 * self.inner.n() * self.inner.d()
    }

    fn extend_state(&self, x: &mut Vec<f64>) {
        x.extend_from_slice(&self.v0);
    }

    fn take_fault(&self) -> Option<FieldFault> {
        self.inner.take_fault()
    }

    fn may_fault(&self) -> bool {
        self.inner.may_fault()
    }

    fn is_stochastic(&self) -> bool {
        self.inner.is_stochastic()
    }

    fn prescribe(&self, t: f64, x: &mut [f64]) -> Result<()> {
        let nd = self.inner.n() * self.inner.d();
        if x.len() < 2 * nd {
            // A position-only vector (e.g. a record's interpolated positions): positions only.
            let len = nd.min(x.len());
            return self.inner.prescribe(t, &mut x[..len]);
        }
        let (p, v) = x.split_at_mut(nd);
        self.inner.prescribe(t, p)?;
        self.inner.prescribe_velocity(t, v)
    }

    fn leaders(&self) -> &[usize] {
        self.inner.leaders()
    }

    fn step_from_linearization(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::test_support::{fig4a, random_formation, Lcg};
    use crate::dynamics::{
        AgentOrdering, BearingOnlyLaw, LinearBearingLaw, Method, SimOptions, Simulator, StopReason,
    };
    use crate::formation::Formation;

    /// (v, -k_p L_B p - k_v v) straight from the definition, in the user's numbering.
    fn reference_linear(f: &Formation, kp: f64, kv: f64, p: &[f64], v: &[f64]) -> Vec<f64> {
        let d = f.d();
        let mut acc = vec![0.0; p.len()];
        for (k, &[i, j]) in f.edges().iter().enumerate() {
            let g = f.bearing(k);
            let e: Vec<f64> = (0..d).map(|a| p[i * d + a] - p[j * d + a]).collect();
            let dot: f64 = (0..d).map(|a| g[a] * e[a]).sum();
            for a in 0..d {
                acc[i * d + a] -= kp * (e[a] - g[a] * dot);
            }
        }
        for (a, vi) in acc.iter_mut().zip(v) {
            *a -= kv * vi;
        }
        v.iter().copied().chain(acc).collect()
    }

    fn user_field<F: VectorField>(law: &F, p: &[f64], v: &[f64]) -> Vec<f64> {
        let op = law.target();
        let mut x = op.to_internal(p);
        x.extend(op.to_internal(v));
        let mut out = vec![0.0; x.len()];
        law.eval(0.0, &x, &mut out);
        let nd = p.len();
        let mut user = op.to_user(&out[..nd]);
        user.extend(op.to_user(&out[nd..]));
        user
    }

    #[test]
    fn linear_double_integrator_field_matches_the_definition() {
        let mut rng = Lcg(21);
        for (n, d, undirected) in [(6, 2, false), (7, 3, true), (5, 4, false), (900, 2, true)] {
            let f = random_formation(&mut rng, n, d, if n > 50 { 0.01 } else { 0.5 }, undirected);
            let p: Vec<f64> = (0..n * d).map(|_| 2.0 * rng.next()).collect();
            let v: Vec<f64> = (0..n * d).map(|_| rng.next()).collect();
            for ordering in [AgentOrdering::Identity, AgentOrdering::ReverseCuthillMcKee] {
                let law = SecondOrder::new(
                    LinearBearingLaw::new(&f, ordering),
                    &SecondOrderSpec::new(1.7, 0.6),
                )
                .unwrap();
                let got = user_field(&law, &p, &v);
                let want = reference_linear(&f, 1.7, 0.6, &p, &v);
                let err = got
                    .iter()
                    .zip(&want)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max);
                assert!(err < 1e-12, "{n} {d}: {err}");
            }
        }
    }

    #[test]
    fn bearing_only_double_integrator_field_matches_the_definition() {
        let mut rng = Lcg(8);
        let f = random_formation(&mut rng, 7, 3, 0.6, true);
        let p: Vec<f64> = (0..21).map(|_| 3.0 * rng.next()).collect();
        let v: Vec<f64> = (0..21).map(|_| rng.next()).collect();
        let inner = BearingOnlyLaw::new(&f, AgentOrdering::Identity, &p, None, None).unwrap();
        let mut first = vec![0.0; 21];
        inner.eval(0.0, &p, &mut first);
        let law = SecondOrder::new(inner, &SecondOrderSpec::new(2.0, 0.5)).unwrap();
        let got = user_field(&law, &p, &v);
        for k in 0..21 {
            assert_eq!(got[k], v[k]);
            assert!((got[21 + k] - (2.0 * first[k] - 0.5 * v[k])).abs() < 1e-14);
        }
    }

    #[test]
    fn gains_and_initial_velocities_are_validated() {
        let f = fig4a();
        for (kp, kv) in [
            (0.0, 1.0),
            (1.0, -1.0),
            (f64::NAN, 1.0),
            (1.0, f64::INFINITY),
        ] {
            let law = LinearBearingLaw::new(&f, AgentOrdering::Identity);
            assert!(matches!(
                SecondOrder::new(law, &SecondOrderSpec::new(kp, kv)),
                Err(BearingError::InvalidParameter(_))
            ));
        }
        let bad = SecondOrderSpec {
            v0: Some(vec![0.0; 3]),
            ..SecondOrderSpec::new(1.0, 1.0)
        };
        let law = LinearBearingLaw::new(&f, AgentOrdering::Identity);
        assert!(SecondOrder::new(law, &bad).is_err());
    }

    /// Undirected L_B = Q diag(lambda) Q^T: each mode solves q'' + k_v q' + k_p lambda q = 0.
    /// With v0 = 0 the null-space modes stay put, so p(t) -> the projection of p0 onto Null(L_B),
    /// the single integrator's final formation; both integrators reach it.
    #[test]
    fn undirected_run_converges_to_the_single_integrators_final_formation() {
        let mut rng = Lcg(3);
        let f = random_formation(&mut rng, 6, 2, 0.9, true);
        let p0: Vec<f64> = f.positions().iter().map(|v| v + 0.3 * rng.next()).collect();
        let single = |p0: &[f64]| {
            let mut s = Simulator::new(&f, p0, SimOptions::rk4(200.0, Some(0.02))).unwrap();
            s.run(1000, |_, _| true).unwrap();
            s.state().to_vec()
        };
        let want = single(&p0);
        for method in [
            Method::Rk4 { dt: Some(0.02) },
            Method::Dopri5 {
                atol: 1e-12,
                first_step: None,
                max_step: None,
            },
        ] {
            let law = SecondOrder::new(
                LinearBearingLaw::new(&f, AgentOrdering::Auto),
                &SecondOrderSpec::new(1.0, 1.5),
            )
            .unwrap();
            let mut options = SimOptions::rk4(200.0, Some(0.02));
            options.method = method;
            options.rtol = 1e-10;
            let mut s = Simulator::with_field(law, 1.0, &p0, options).unwrap();
            assert_eq!(s.run(1000, |_, _| true).unwrap(), Some(StopReason::EndTime));
            let got = s.state();
            let err = got
                .iter()
                .zip(&want)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(err < 1e-7, "{method:?}: {err}");
            assert!(s.velocity().unwrap().iter().all(|v| v.abs() < 1e-7));
            let rec = s.records();
            assert_eq!(rec.positions.len(), rec.t.len() * p0.len());
        }
    }
}
