//! Leaders: agents whose positions are prescribed functions of time, while the other agents
//! (followers) run a control law ([`WithLeaders`] wraps any [`VectorField`]).
//!
//! How the integrators see them: the leader trajectory p_l(t) is a known function, so the
//! followers solve the non-autonomous ODE pdot_f = f_f(t, p_f, p_l(t)). [`WithLeaders::sweep`]
//! evaluates p_l at the stage time and reads the leader rows of every stage input from it (not
//! from the integrator's stage vector); the leader rows of the field's output are 0. An explicit
//! Runge–Kutta method applied this way is exactly that method applied to the non-autonomous
//! follower ODE, so it keeps its order (4 for RK4, 5 for Dormand–Prince; the tests measure it),
//! and after every accepted step the driver sets the leader rows of the state to p_l(t_new)
//! ([`VectorField::prescribe`]): leaders are on their path exactly, at every record. The control
//! norm of a run (and `control_tol`) is therefore the followers' velocity.
//!
//! Paths: [`Maneuver`] (built in: translation with constant velocity v and scaling about a centre
//! c at an exponential or linear rate, p_l(t) = c + v t + s(t) (p_l(0) - c) with s(t) = e^{r t}
//! or 1 + r t), or any [`LeaderPath`] (the Python binding implements one that calls a Python
//! function at the stage times).

use super::{BearingOperator, FieldBounds, FieldFault, Gather, VectorField};
use crate::error::{BearingError, Result};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

/// Leader positions as a function of time.
pub trait LeaderPath: Send + Sync {
    /// Writes p_l(t) (n_l x d row-major, in the order of the leader list) into `out`; an error
    /// (a path that cannot be evaluated) stops the run with it.
    fn positions(&self, t: f64, out: &mut [f64]) -> Result<()>;

    /// Writes the velocities p_l'(t) into `out` (as [`Self::positions`]). The default uses
    /// finite differences of the positions with h = eps^(1/3) max(1, |t|): central,
    /// (p(t + h) - p(t - h)) / 2h, or for t < h the one-sided second-order
    /// (-3 p(t) + 4 p(t + h) - p(t + 2h)) / 2h (no path is evaluated before t = 0); the error is
    /// O(h^2 |p'''|) plus rounding of order eps |p| / h.
    fn velocities(&self, t: f64, out: &mut [f64]) -> Result<()> {
        let h = f64::EPSILON.cbrt() * t.abs().max(1.0);
        let mut a = vec![0.0; out.len()];
        let mut b = vec![0.0; out.len()];
        if t >= h {
            self.positions(t + h, &mut a)?;
            self.positions(t - h, &mut b)?;
            for ((o, a), b) in out.iter_mut().zip(&a).zip(&b) {
                *o = (a - b) / (2.0 * h);
            }
        } else {
            let mut c = vec![0.0; out.len()];
            self.positions(t, &mut a)?;
            self.positions(t + h, &mut b)?;
            self.positions(t + 2.0 * h, &mut c)?;
            for (k, o) in out.iter_mut().enumerate() {
                *o = (-3.0 * a[k] + 4.0 * b[k] - c[k]) / (2.0 * h);
            }
        }
        Ok(())
    }
}

/// How a [`Maneuver`] scales.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScaleKind {
    /// s(t) = exp(rate t).
    Exponential,
    /// s(t) = 1 + rate t (must stay > 0 over the run; checked when the run starts).
    Linear,
}

/// A translation + scaling maneuver of the leaders: p_l(t) = c + v t + s(t) (p_l(0) - c).
#[derive(Debug, Clone, PartialEq)]
pub struct Maneuver {
    /// v (length d), or empty for none.
    pub velocity: Vec<f64>,
    pub rate: f64,
    pub kind: ScaleKind,
    /// c (length d); None: the centroid of the leaders' initial positions.
    pub center: Option<Vec<f64>>,
}

impl Maneuver {
    pub fn translate(velocity: Vec<f64>) -> Self {
        Maneuver {
            velocity,
            rate: 0.0,
            kind: ScaleKind::Exponential,
            center: None,
        }
    }
    pub fn scale(rate: f64, kind: ScaleKind, center: Option<Vec<f64>>) -> Self {
        Maneuver {
            velocity: Vec::new(),
            rate,
            kind,
            center,
        }
    }
    /// Static leaders.
    pub fn hold() -> Self {
        Self::translate(Vec::new())
    }

    pub fn validate(&self, d: usize) -> Result<()> {
        if !self.velocity.is_empty() && self.velocity.len() != d {
            return Err(BearingError::parameter(format!(
                "the maneuver's velocity has {} components; the formation lives in R^{d}",
                self.velocity.len()
            )));
        }
        if let Some(c) = &self.center {
            if c.len() != d {
                return Err(BearingError::parameter(format!(
                    "the maneuver's center has {} components; the formation lives in R^{d}",
                    c.len()
                )));
            }
        }
        let finite = self
            .velocity
            .iter()
            .chain(self.center.iter().flatten())
            .all(|v| v.is_finite());
        if !finite || !self.rate.is_finite() {
            return Err(BearingError::parameter(
                "the maneuver's velocity, rate and center must be finite",
            ));
        }
        Ok(())
    }

    /// s(t).
    pub fn scale_at(&self, t: f64) -> f64 {
        match self.kind {
            ScaleKind::Exponential => (self.rate * t).exp(),
            ScaleKind::Linear => 1.0 + self.rate * t,
        }
    }

    /// The path of leaders starting at `start` (n_l x d).
    pub fn path(&self, start: &[f64], d: usize) -> Result<ManeuverPath> {
        self.validate(d)?;
        let nl = start.len() / d.max(1);
        let center = match &self.center {
            Some(c) => c.clone(),
            None => (0..d)
                .map(|a| (0..nl).map(|k| start[k * d + a]).sum::<f64>() / nl.max(1) as f64)
                .collect(),
        };
        Ok(ManeuverPath {
            maneuver: self.clone(),
            start: start.to_vec(),
            center,
            d,
        })
    }
}

/// A [`Maneuver`] from given initial leader positions.
#[derive(Debug, Clone, PartialEq)]
pub struct ManeuverPath {
    maneuver: Maneuver,
    start: Vec<f64>,
    center: Vec<f64>,
    d: usize,
}

impl ManeuverPath {
    pub fn center(&self) -> &[f64] {
        &self.center
    }
}

impl LeaderPath for ManeuverPath {
    fn positions(&self, t: f64, out: &mut [f64]) -> Result<()> {
        let m = &self.maneuver;
        let s = m.scale_at(t);
        if !(s > 0.0 && s.is_finite()) {
            return Err(BearingError::parameter(format!(
                "the leaders' scale factor s(t) = {s:.6e} at t = {t} is not positive and finite (a linear \
                 scaling 1 + rate t must stay > 0 over the run)"
            )));
        }
        let d = self.d;
        for (k, row) in out.chunks_exact_mut(d).enumerate() {
            for a in 0..d {
                let v = m.velocity.get(a).copied().unwrap_or(0.0);
                row[a] = self.center[a] + v * t + s * (self.start[k * d + a] - self.center[a]);
            }
        }
        Ok(())
    }

    /// Exact: p_l'(t) = v + s'(t) (p_l(0) - c), s' = rate e^{rate t} or rate.
    fn velocities(&self, t: f64, out: &mut [f64]) -> Result<()> {
        let m = &self.maneuver;
        let ds = match m.kind {
            ScaleKind::Exponential => m.rate * (m.rate * t).exp(),
            ScaleKind::Linear => m.rate,
        };
        let d = self.d;
        for (k, row) in out.chunks_exact_mut(d).enumerate() {
            for a in 0..d {
                let v = m.velocity.get(a).copied().unwrap_or(0.0);
                row[a] = v + ds * (self.start[k * d + a] - self.center[a]);
            }
        }
        Ok(())
    }
}

const FOLLOWER: u32 = u32::MAX;

/// Reads leader rows from the prescribed positions and the other rows from the stage input.
struct Overlay<'a, G> {
    inner: &'a G,
    slot: &'a [u32],
    lead: &'a [f64],
}

impl<G: Gather> Gather for Overlay<'_, G> {
    #[inline(always)]
    fn fixed<const D: usize>(&self, j: usize) -> [f64; D] {
        match self.slot[j] {
            FOLLOWER => self.inner.fixed::<D>(j),
            s => std::array::from_fn(|a| self.lead[s as usize * D + a]),
        }
    }
    #[inline(always)]
    unsafe fn fixed_unchecked<const D: usize>(&self, j: usize) -> [f64; D] {
        // SAFETY: (j + 1) D <= len (the caller's contract) and slot has len / D entries.
        match unsafe { *self.slot.get_unchecked(j) } {
            FOLLOWER => unsafe { self.inner.fixed_unchecked::<D>(j) },
            s => std::array::from_fn(|a| self.lead[s as usize * D + a]),
        }
    }
    fn dynamic(&self, j: usize, out: &mut [f64]) {
        match self.slot[j] {
            FOLLOWER => self.inner.dynamic(j, out),
            s => {
                let d = out.len();
                out.copy_from_slice(&self.lead[s as usize * d..(s as usize + 1) * d]);
            }
        }
    }
    fn len(&self) -> usize {
        self.inner.len()
    }
}

/// A law run by the followers while the leaders follow a [`LeaderPath`] (module docs).
pub struct WithLeaders<F> {
    inner: F,
    /// Leader agents (user indices, in the order of the path's rows).
    leaders: Vec<usize>,
    /// Per internal agent: its row in the path, or FOLLOWER.
    slot: Vec<u32>,
    path: Box<dyn LeaderPath>,
    /// The last evaluation of the path (t, positions): stages at the same time reuse it.
    cache: Mutex<Option<(f64, Vec<f64>)>>,
    faulted: AtomicBool,
    fault: Mutex<Option<FieldFault>>,
}

impl<F> std::fmt::Debug for WithLeaders<F> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WithLeaders")
            .field("leaders", &self.leaders)
            .finish_non_exhaustive()
    }
}

/// Checks a leader list against n agents: in range, no repeats, at least one follower.
pub fn check_leaders(leaders: &[usize], n: usize) -> Result<()> {
    if leaders.is_empty() {
        return Err(BearingError::parameter(
            "leaders is empty: give at least one leader index (or leaders=None for the leaderless law)",
        ));
    }
    let mut seen = vec![false; n];
    for &l in leaders {
        if l >= n {
            return Err(BearingError::parameter(format!(
                "leader index {l} is out of range for a formation of {n} agents"
            )));
        }
        if seen[l] {
            return Err(BearingError::parameter(format!(
                "leader index {l} is repeated in leaders"
            )));
        }
        seen[l] = true;
    }
    if leaders.len() == n {
        return Err(BearingError::parameter(format!(
            "all {n} agents are leaders: there are no followers to run the control law"
        )));
    }
    Ok(())
}

impl<F: VectorField> WithLeaders<F> {
    pub fn new(inner: F, leaders: Vec<usize>, path: Box<dyn LeaderPath>) -> Result<Self> {
        let n = inner.n();
        check_leaders(&leaders, n)?;
        let op = inner.target();
        let mut slot = vec![FOLLOWER; n];
        for (k, &l) in leaders.iter().enumerate() {
            slot[op.internal_index(l)] = u32::try_from(k)
                .map_err(|_| BearingError::too_large("more than 2^32 - 1 leaders"))?;
        }
        Ok(WithLeaders {
            inner,
            leaders,
            slot,
            path,
            cache: Mutex::new(None),
            faulted: AtomicBool::new(false),
            fault: Mutex::new(None),
        })
    }

    pub fn inner(&self) -> &F {
        &self.inner
    }
    pub fn leaders(&self) -> &[usize] {
        &self.leaders
    }

    /// p_l(t) (cached for repeated stage times); on failure the fault is kept for the driver
    /// and the positions are NaN.
    fn leader_positions(&self, t: f64) -> Vec<f64> {
        let len = self.leaders.len() * self.inner.d();
        if let Ok(cache) = self.cache.lock() {
            if let Some((tc, p)) = cache.as_ref() {
                if tc.to_bits() == t.to_bits() {
                    return p.clone();
                }
            }
        }
        let mut out = vec![0.0; len];
        let result = self.path.positions(t, &mut out).and_then(|_| {
            match out.iter().position(|v| !v.is_finite()) {
                None => Ok(()),
                Some(k) => Err(BearingError::parameter(format!(
                    "leader_positions at t = {t}: leader {} has the non-finite coordinate {}",
                    self.leaders[k / self.inner.d().max(1)],
                    out[k]
                ))),
            }
        });
        match result {
            Ok(()) => {
                if let Ok(mut cache) = self.cache.lock() {
                    *cache = Some((t, out.clone()));
                }
            }
            Err(e) => {
                if !self.faulted.swap(true, Ordering::Relaxed) {
                    if let Ok(mut f) = self.fault.lock() {
                        f.get_or_insert(FieldFault::Failed(e));
                    }
                }
                out.iter_mut().for_each(|v| *v = f64::NAN);
            }
        }
        out
    }
}

impl<F: VectorField> VectorField for WithLeaders<F> {
    fn target(&self) -> &BearingOperator {
        self.inner.target()
    }

    /// The inner law's bounds: the Jacobian of the wrapped field has zero leader rows, so its
    /// spectrum is that of the follower block plus zeros, and block-Gershgorin / Schur bounds of
    /// a principal block never exceed those of the whole.
    fn bounds(&self) -> FieldBounds {
        let b = self.inner.bounds();
        FieldBounds {
            laplacian: None,
            ..b
        }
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
        let lead = self.leader_positions(t);
        let zeros = vec![0.0f64; self.inner.d()];
        let slot = &self.slot[..];
        let overlay = Overlay {
            inner: input,
            slot,
            lead: &lead,
        };
        self.inner.sweep(t, &overlay, out_a, out_b, |i, acc, a, b| {
            if slot[i] == FOLLOWER {
                epilogue(i, acc, a, b)
            } else {
                epilogue(i, &zeros, a, b)
            }
        })
    }

    fn prescribe(&self, t: f64, x: &mut [f64]) -> Result<()> {
        let lead = self.leader_positions(t);
        if let Some(FieldFault::Failed(e)) = self.take_own_fault() {
            return Err(e);
        }
        let d = self.inner.d();
        let op = self.inner.target();
        for (k, &l) in self.leaders.iter().enumerate() {
            let i = op.internal_index(l);
            x[i * d..(i + 1) * d].copy_from_slice(&lead[k * d..(k + 1) * d]);
        }
        Ok(())
    }

    fn prescribe_velocity(&self, t: f64, v: &mut [f64]) -> Result<()> {
        let d = self.inner.d();
        let mut vel = vec![0.0; self.leaders.len() * d];
        self.path.velocities(t, &mut vel)?;
        if let Some(k) = vel.iter().position(|x| !x.is_finite()) {
            return Err(BearingError::parameter(format!(
                "the velocity of leader {} at t = {t} is not finite ({})",
                self.leaders[k / d.max(1)],
                vel[k]
            )));
        }
        let op = self.inner.target();
        for (k, &l) in self.leaders.iter().enumerate() {
            let i = op.internal_index(l);
            v[i * d..(i + 1) * d].copy_from_slice(&vel[k * d..(k + 1) * d]);
        }
        Ok(())
    }

    fn take_fault(&self) -> Option<FieldFault> {
        self.take_own_fault().or_else(|| self.inner.take_fault())
    }

    /// Always: a leader path can fail (a Python function raising, a linear scaling reaching 0).
    fn may_fault(&self) -> bool {
        true
    }

    fn is_stochastic(&self) -> bool {
        self.inner.is_stochastic()
    }

    fn step_from_linearization(&self) -> bool {
        true
    }

    fn leaders(&self) -> &[usize] {
        &self.leaders
    }
}

impl<F> WithLeaders<F> {
    fn take_own_fault(&self) -> Option<FieldFault> {
        if !self.faulted.swap(false, Ordering::Relaxed) {
            return None;
        }
        self.fault.lock().ok().and_then(|mut f| f.take())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::test_support::{dist, fig4a, random_formation, Lcg};
    use crate::dynamics::{
        AgentOrdering, LawKind, LawSpec, LeaderSource, Method, SimOptions, Simulator, StopReason,
    };
    use crate::formation::Formation;

    fn dp(t_end: f64, rtol: f64) -> SimOptions {
        SimOptions {
            method: Method::Dopri5 {
                atol: rtol * 1e-2,
                first_step: None,
                max_step: None,
            },
            rtol,
            ..SimOptions::rk4(t_end, None)
        }
    }

    fn led(kind: LawKind, leaders: Vec<usize>, m: Maneuver) -> LawSpec {
        LawSpec {
            kind,
            leaders: Some((leaders, LeaderSource::Maneuver(m))),
            noise: None,
            collision_distance: None,
            ..LawSpec::linear()
        }
    }

    fn run(
        f: &Formation,
        p0: &[f64],
        o: SimOptions,
        spec: LawSpec,
    ) -> Simulator<crate::dynamics::ControlLaw> {
        let mut sim = Simulator::with_law(f, p0, o, AgentOrdering::Auto, spec).unwrap();
        sim.run(1 << 40, |_, _| true).unwrap();
        sim
    }

    fn maneuver() -> Maneuver {
        Maneuver {
            velocity: vec![0.3, -0.2],
            rate: 0.1,
            kind: ScaleKind::Exponential,
            center: Some(vec![0.5, 0.0]),
        }
    }

    #[test]
    fn leaders_are_exactly_on_their_path_at_every_record() {
        let f = fig4a();
        let p0: Vec<f64> = f.positions().iter().map(|v| 1.3 * v + 0.2).collect();
        let m = maneuver();
        for kind in [LawKind::Linear, LawKind::BearingOnly] {
            for o in [SimOptions::rk4(3.0, Some(0.01)), dp(3.0, 1e-8)] {
                let sim = &mut run(&f, &p0, o, led(kind, vec![0, 2], m.clone()));
                assert_eq!(sim.stop_reason(), Some(StopReason::EndTime));
                let rows = [p0[0], p0[1], p0[4], p0[5]];
                let path = m.path(&rows, 2).unwrap();
                let r = sim.records().clone();
                let mut want = [0.0; 4];
                for (k, &t) in r.t.iter().enumerate() {
                    path.positions(t, &mut want).unwrap();
                    let frame = &r.positions[k * 8..(k + 1) * 8];
                    let got = [frame[0], frame[1], frame[4], frame[5]];
                    assert!(dist(&got, &want) <= 1e-14 * (1.0 + t), "{kind:?} t={t}");
                }
                assert_eq!(sim.field().leaders(), &[0, 2]);
            }
        }
    }

    /// The follower ODE for fig4a with leaders {0, 2} on an exponential maneuver, integrated by
    /// RK4 at dt and dt/2: the error against a fine Dormand–Prince run falls by ~2^4.
    #[test]
    fn rk4_keeps_order_four_with_moving_leaders() {
        let f = fig4a();
        let p0: Vec<f64> = f.positions().iter().map(|v| 0.8 * v - 0.3).collect();
        let reference = run(
            &f,
            &p0,
            dp(2.0, 1e-12),
            led(LawKind::Linear, vec![0, 2], maneuver()),
        );
        let exact = reference.state().to_vec();
        let err = |dt: f64| {
            let sim = run(
                &f,
                &p0,
                SimOptions::rk4(2.0, Some(dt)),
                led(LawKind::Linear, vec![0, 2], maneuver()),
            );
            dist(sim.state(), &exact)
        };
        let (e1, e2) = (err(0.1), err(0.05));
        let order = (e1 / e2).log2();
        assert!(
            (3.7..4.4).contains(&order),
            "order {order} ({e1:.3e}, {e2:.3e})"
        );
    }

    #[test]
    fn static_leaders_at_target_positions_give_the_target() {
        // Undirected and infinitesimally bearing rigid (fig4a's graph made undirected), two
        // leaders at their target positions: the followers converge to the target itself.
        let f = Formation::new_undirected(
            crate::dynamics::test_support::square(),
            2,
            &[0, 3, 0, 1, 1, 2, 2, 3, 1, 3],
        )
        .unwrap();
        let mut p0: Vec<f64> = f.positions().iter().map(|v| 1.7 * v + 0.4).collect();
        p0[0..2].copy_from_slice(&f.positions()[0..2]);
        p0[4..6].copy_from_slice(&f.positions()[4..6]);
        for kind in [LawKind::Linear, LawKind::BearingOnly] {
            let sim = run(
                &f,
                &p0,
                dp(60.0, 1e-10),
                led(kind, vec![0, 2], Maneuver::hold()),
            );
            assert!(dist(sim.state(), f.positions()) < 1e-6, "{kind:?}");
        }
    }

    #[test]
    fn control_tol_is_the_followers_velocity() {
        let f = fig4a();
        let p0: Vec<f64> = f.positions().iter().map(|v| 1.2 * v).collect();
        // Leaders translate forever: the full velocity never vanishes, the followers' may not
        // either, but with static leaders the followers settle and the run converges.
        let mut o = SimOptions::rk4(200.0, None);
        o.control_tol = Some(1e-8);
        let sim = run(
            &f,
            &p0,
            o,
            led(LawKind::Linear, vec![0, 1], Maneuver::hold()),
        );
        assert_eq!(sim.stop_reason(), Some(StopReason::Converged));
    }

    #[test]
    fn bad_leader_lists_and_failing_paths_are_parameter_errors() {
        let f = fig4a();
        let p0 = f.positions().to_vec();
        for bad in [vec![], vec![4], vec![1, 1], vec![0, 1, 2, 3]] {
            let e = Simulator::with_law(
                &f,
                &p0,
                SimOptions::rk4(1.0, None),
                AgentOrdering::Auto,
                led(LawKind::Linear, bad.clone(), Maneuver::hold()),
            )
            .unwrap_err();
            assert!(
                matches!(e, BearingError::InvalidParameter(_)),
                "{bad:?}: {e:?}"
            );
        }
        // A linear scaling that reaches 0 at t = 2 fails mid-run with a clear error.
        let m = Maneuver::scale(-0.5, ScaleKind::Linear, None);
        let mut sim = Simulator::with_law(
            &f,
            &p0,
            SimOptions::rk4(4.0, Some(0.01)),
            AgentOrdering::Auto,
            led(LawKind::Linear, vec![0, 1], m),
        )
        .unwrap();
        let e = sim.run(1 << 40, |_, _| true).unwrap_err();
        assert!(format!("{e}").contains("scale factor"), "{e}");
        assert!(sim.time() <= 2.0 && sim.state().iter().all(|v| v.is_finite()));
        // A velocity of the wrong dimension.
        let e = Simulator::with_law(
            &f,
            &p0,
            SimOptions::rk4(1.0, None),
            AgentOrdering::Auto,
            led(
                LawKind::Linear,
                vec![0],
                Maneuver::translate(vec![1.0, 2.0, 3.0]),
            ),
        )
        .unwrap_err();
        assert!(matches!(e, BearingError::InvalidParameter(_)));
    }

    #[test]
    fn bearing_only_runs_keep_centroid_and_scale_under_both_integrators() {
        let mut rng = Lcg(21);
        let f = random_formation(&mut rng, 12, 2, 0.5, true);
        let p0: Vec<f64> = f.positions().iter().map(|v| v + 0.3 * rng.next()).collect();
        let invariants = |p: &[f64]| {
            let n = p.len() / 2;
            let c = [0, 1].map(|a| (0..n).map(|i| p[2 * i + a]).sum::<f64>() / n as f64);
            let s: f64 = (0..n)
                .map(|i| (p[2 * i] - c[0]).powi(2) + (p[2 * i + 1] - c[1]).powi(2))
                .sum();
            (c, s)
        };
        let (c0, s0) = invariants(&p0);
        for o in [SimOptions::rk4(5.0, None), dp(5.0, 1e-11)] {
            let mut sim = run(&f, &p0, o, LawSpec::bearing_only());
            assert_eq!(sim.stop_reason(), Some(StopReason::EndTime));
            let r = sim.records().clone();
            for k in 0..r.len() {
                let (c, s) = invariants(&r.positions[k * 24..(k + 1) * 24]);
                assert!((c[0] - c0[0]).abs() < 1e-12 && (c[1] - c0[1]).abs() < 1e-12);
                assert!((s - s0).abs() < 1e-8 * s0, "{} vs {s0}", s);
            }
            // The bearing error decreased.
            assert!(r.bearing_error[r.len() - 1] < 0.5 * r.bearing_error[0]);
            assert!(sim.choice().is_none_or(|c| c.error_bound.is_nan()));
        }
    }

    #[test]
    fn collisions_stop_the_run_at_the_last_good_state() {
        // A leader translating straight into a follower whose bearing to it is already the
        // target's (so the follower does not move): they meet at t = 1.
        let f = Formation::new_undirected(vec![-1.0, 0.0, 0.0, 0.0], 2, &[0, 1]).unwrap();
        let p0 = f.positions().to_vec();
        let mut adaptive = dp(10.0, 1e-8);
        if let Method::Dopri5 { max_step, .. } = &mut adaptive.method {
            *max_step = Some(1e-3);
        }
        for o in [SimOptions::rk4(10.0, Some(1e-3)), adaptive] {
            let mut spec = led(
                LawKind::BearingOnly,
                vec![0],
                Maneuver::translate(vec![1.0, 0.0]),
            );
            spec.collision_distance = Some(1e-3);
            let mut sim = Simulator::with_law(&f, &p0, o, AgentOrdering::Auto, spec).unwrap();
            sim.run(1 << 40, |_, _| true).unwrap();
            assert_eq!(sim.stop_reason(), Some(StopReason::Collision));
            let c = sim.collision().unwrap();
            let mut agents = c.agents;
            agents.sort();
            assert_eq!(agents, [0, 1]);
            assert!(
                c.distance <= 1e-3 && c.t >= sim.time() && (0.99..1.0).contains(&c.t),
                "{c:?}"
            );
            let r = sim.records().clone();
            assert!(r
                .control_norm
                .iter()
                .chain(&r.positions)
                .all(|v| v.is_finite()));
            assert!(sim.state().iter().all(|v| v.is_finite()));
            assert_eq!(*r.t.last().unwrap(), sim.time());
        }
    }

    #[test]
    fn noise_is_refused_with_rk45_and_reproducible_with_rk4() {
        let f = fig4a();
        let p0: Vec<f64> = f.positions().iter().map(|v| 1.2 * v).collect();
        let noisy = || LawSpec {
            noise: Some(crate::dynamics::BearingNoise {
                sigma: 0.05,
                seed: 9,
            }),
            ..LawSpec::bearing_only()
        };
        assert!(matches!(
            Simulator::with_law(&f, &p0, dp(1.0, 1e-6), AgentOrdering::Auto, noisy()),
            Err(BearingError::InvalidParameter(_))
        ));
        let a = run(&f, &p0, SimOptions::rk4(2.0, Some(0.01)), noisy());
        let b = run(&f, &p0, SimOptions::rk4(2.0, Some(0.01)), noisy());
        let clean = run(
            &f,
            &p0,
            SimOptions::rk4(2.0, Some(0.01)),
            LawSpec::bearing_only(),
        );
        assert_eq!(a.state(), b.state());
        assert!(dist(a.state(), clean.state()) > 1e-4);
        let lin = LawSpec {
            noise: Some(crate::dynamics::BearingNoise {
                sigma: 0.05,
                seed: 9,
            }),
            ..LawSpec::linear()
        };
        assert!(Simulator::with_law(
            &f,
            &p0,
            SimOptions::rk4(1.0, None),
            AgentOrdering::Auto,
            lin
        )
        .is_err());
    }
}
