//! The maneuver-tracking law of Zhao & Zelazo (TCNS 2017, "Translational and scaling formation
//! maneuver control via a bearing-based approach") for single-integrator followers with moving
//! leaders:
//!
//! ```text
//!     pdot_i = -K_i^{-1} sum_{j in N_i} P_{g*_ij} [k_p (p_i - p_j) - pdot_j],   K_i = sum_{j in N_i} P_{g*_ij}
//! ```
//!
//! Each follower uses its neighbours' relative positions and their current velocities (the
//! leaders' velocities are their paths' derivatives). It needs every K_i nonsingular, i.e. the
//! target bearings of each follower's neighbours are not all collinear
//! ([`check_tracking_neighbours`]).
//!
//! The velocities of neighbouring followers make the law implicit (an algebraic loop). Multiplied
//! by K_i and stacked over the followers it reads L_ff pdot_f + L_fl pdot_l =
//! -k_p (L_ff p_f + L_fl p_l): it has a unique solution iff L_ff is nonsingular (the target is
//! localizable), and then
//!
//! ```text
//!     pdot_f = -k_p (p_f - p_f*(t)) + pdot_f*(t),   p_f*(t) = -L_ff^{-1} L_fl p_l(t),
//! ```
//!
//! so the error p_f - p_f*(t) decays as e^{-k_p t} for any leader motion (translation, scaling,
//! any smooth path): no steady-state lag, unlike the proportional law's
//! -L_ff^{-1}(1 (x) v) for a common leader velocity v. [`TrackingLaw`] evaluates the law in this
//! solved form: per distinct stage time one sparse solve with the cached factor of L_ff
//! ([`LeaderFollower::target`] of k_p p_l(t) + pdot_l(t)), then pdot_i = -k_p p_i + w_i(t)
//! agent by agent. The Jacobian is -k_p on the follower rows (0 on the leader rows): spectral
//! radius and norm k_p.

use super::{check_leaders, BearingOperator, FieldBounds, FieldFault, Gather, LeaderPath};
use super::{AgentOrdering, VectorField};
use crate::error::{BearingError, Result};
use crate::formation::Formation;
use crate::leader_follower::{DecisionOptions, LeaderFollower};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

/// sin^2 of the angle between two target bearings below which they count as collinear.
const COLLINEAR_SIN2: f64 = 1e-12;

/// Refuses (InvalidInput) a follower whose K_i = sum_j P_{g*_ij} is singular: no out-neighbours,
/// or all its target bearings on one line (sin^2 of every angle to the first <= 1e-12).
pub fn check_tracking_neighbours(f: &Formation, leaders: &[usize]) -> Result<()> {
    let d = f.d();
    let mut is_leader = vec![false; f.n()];
    for &l in leaders {
        is_leader[l] = true;
    }
    for i in (0..f.n()).filter(|&i| !is_leader[i]) {
        let out = f.out_edges(i);
        let Some(&first) = out.first() else {
            return Err(BearingError::invalid(format!(
                "law='tracking' needs K_i = sum_j P_g*_ij nonsingular for every follower: follower {i} has no \
                 neighbours (K_i = 0)"
            )));
        };
        let g1 = f.bearing(first);
        let spread = out.iter().any(|&k| {
            let g = f.bearing(k);
            let dot: f64 = (0..d).map(|a| g[a] * g1[a]).sum();
            1.0 - dot * dot > COLLINEAR_SIN2
        });
        if !spread || d < 2 {
            return Err(BearingError::invalid(format!(
                "law='tracking' needs K_i = sum_j P_g*_ij nonsingular for every follower: the target bearings of \
                 follower {i}'s {} neighbour(s) are collinear, so K_i is singular (give it a neighbour off that line, \
                 or make it a leader)",
                out.len()
            )));
        }
    }
    Ok(())
}

/// The tracking law on the followers; the leaders follow a [`LeaderPath`] (module docs).
pub struct TrackingLaw {
    op: BearingOperator,
    lf: LeaderFollower,
    leaders: Vec<usize>,
    /// Per internal agent: a leader.
    leader: Vec<bool>,
    path: Box<dyn LeaderPath>,
    kp: f64,
    /// The forcing w(t) (internal order, leader rows 0) of the last stage times.
    cache: Mutex<Vec<(u64, Arc<Vec<f64>>)>>,
    faulted: AtomicBool,
    fault: Mutex<Option<FieldFault>>,
}

impl std::fmt::Debug for TrackingLaw {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TrackingLaw")
            .field("leaders", &self.leaders)
            .field("kp", &self.kp)
            .finish_non_exhaustive()
    }
}

impl TrackingLaw {
    /// Validates the leaders, k_p (finite, > 0), every K_i and the localizability of the target
    /// (L_ff nonsingular, decided as by `LeaderFollower::localizable`).
    pub fn new(
        target: &Formation,
        ordering: AgentOrdering,
        leaders: Vec<usize>,
        path: Box<dyn LeaderPath>,
        kp: f64,
    ) -> Result<Self> {
        if !(kp.is_finite() && kp > 0.0) {
            return Err(BearingError::parameter(format!(
                "kp (tracking gain) must be finite and > 0; got {kp}"
            )));
        }
        let n = target.n();
        check_leaders(&leaders, n)?;
        check_tracking_neighbours(target, &leaders)?;
        let as_i64: Vec<i64> = leaders.iter().map(|&l| l as i64).collect();
        let lf = LeaderFollower::new(target, &as_i64, DecisionOptions::default())?;
        if !lf.localizable()? {
            return Err(BearingError::invalid(
                "law='tracking' needs L_ff nonsingular (the target localizable from the leaders): otherwise the \
                 followers' velocities are not determined by the law (e.g. one leader of an undirected formation \
                 leaves the scale free); add leaders",
            ));
        }
        let op = BearingOperator::with_ordering(target, ordering);
        let mut leader = vec![false; n];
        for &l in &leaders {
            leader[op.internal_index(l)] = true;
        }
        Ok(TrackingLaw {
            op,
            lf,
            leaders,
            leader,
            path,
            kp,
            cache: Mutex::new(Vec::new()),
            faulted: AtomicBool::new(false),
            fault: Mutex::new(None),
        })
    }

    pub fn gain(&self) -> f64 {
        self.kp
    }

    fn compute_forcing(&self, t: f64) -> Result<Vec<f64>> {
        let d = self.op.d();
        let len = self.leaders.len() * d;
        let (mut p, mut v) = (vec![0.0; len], vec![0.0; len]);
        self.path.positions(t, &mut p)?;
        self.path.velocities(t, &mut v)?;
        let b: Vec<f64> = p.iter().zip(&v).map(|(p, v)| self.kp * p + v).collect();
        if let Some(k) = b.iter().position(|x| !x.is_finite()) {
            return Err(BearingError::parameter(format!(
                "leader_positions at t = {t}: leader {} has a non-finite position or velocity",
                self.leaders[k / d.max(1)]
            )));
        }
        let mut w = self.op.to_internal(&self.lf.target(&b)?);
        for i in (0..self.op.n()).filter(|&i| self.leader[i]) {
            w[i * d..(i + 1) * d].iter_mut().for_each(|x| *x = 0.0);
        }
        Ok(w)
    }

    /// w(t) = -L_ff^{-1} L_fl (k_p p_l + pdot_l) on the follower rows (cached for the last few
    /// stage times); on failure the fault is kept for the driver and w is NaN.
    fn forcing(&self, t: f64) -> Arc<Vec<f64>> {
        if let Ok(cache) = self.cache.lock() {
            if let Some((_, w)) = cache.iter().find(|(tc, _)| *tc == t.to_bits()) {
                return w.clone();
            }
        }
        match self.compute_forcing(t) {
            Ok(w) => {
                let w = Arc::new(w);
                if let Ok(mut cache) = self.cache.lock() {
                    if cache.len() >= 4 {
                        cache.remove(0);
                    }
                    cache.push((t.to_bits(), w.clone()));
                }
                w
            }
            Err(e) => {
                if !self.faulted.swap(true, Ordering::Relaxed) {
                    if let Ok(mut f) = self.fault.lock() {
                        f.get_or_insert(FieldFault::Failed(e));
                    }
                }
                Arc::new(vec![f64::NAN; self.op.n() * self.op.d()])
            }
        }
    }
}

impl VectorField for TrackingLaw {
    fn target(&self) -> &BearingOperator {
        &self.op
    }

    fn bounds(&self) -> FieldBounds {
        FieldBounds {
            spectral_radius_bound: self.kp,
            lipschitz_bound: self.kp,
            laplacian: None,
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
        let (n, d) = (self.op.n(), self.op.d());
        let w = self.forcing(t);
        let mut y = vec![0.0; d];
        let mut acc = vec![0.0; d];
        let mut sums = [0.0; 3];
        for i in 0..n {
            if self.leader[i] {
                acc.iter_mut().for_each(|x| *x = 0.0);
            } else {
                input.dynamic(i, &mut y);
                for c in 0..d {
                    acc[c] = -self.kp * y[c] + w[i * d + c];
                }
            }
            let a = if out_a.is_empty() {
                &mut [][..]
            } else {
                &mut out_a[i * d..(i + 1) * d]
            };
            let b = if out_b.is_empty() {
                &mut [][..]
            } else {
                &mut out_b[i * d..(i + 1) * d]
            };
            let s = epilogue(i, &acc, a, b);
            for c in 0..3 {
                sums[c] += s[c];
            }
        }
        sums
    }

    fn prescribe(&self, t: f64, x: &mut [f64]) -> Result<()> {
        let d = self.op.d();
        let mut lead = vec![0.0; self.leaders.len() * d];
        self.path.positions(t, &mut lead)?;
        if let Some(k) = lead.iter().position(|v| !v.is_finite()) {
            return Err(BearingError::parameter(format!(
                "leader_positions at t = {t}: leader {} has the non-finite coordinate {}",
                self.leaders[k / d.max(1)],
                lead[k]
            )));
        }
        for (k, &l) in self.leaders.iter().enumerate() {
            let i = self.op.internal_index(l);
            x[i * d..(i + 1) * d].copy_from_slice(&lead[k * d..(k + 1) * d]);
        }
        Ok(())
    }

    fn prescribe_velocity(&self, t: f64, v: &mut [f64]) -> Result<()> {
        let d = self.op.d();
        let mut vel = vec![0.0; self.leaders.len() * d];
        self.path.velocities(t, &mut vel)?;
        for (k, &l) in self.leaders.iter().enumerate() {
            let i = self.op.internal_index(l);
            v[i * d..(i + 1) * d].copy_from_slice(&vel[k * d..(k + 1) * d]);
        }
        Ok(())
    }

    fn take_fault(&self) -> Option<FieldFault> {
        if !self.faulted.swap(false, Ordering::Relaxed) {
            return None;
        }
        self.fault.lock().ok().and_then(|mut f| f.take())
    }

    fn may_fault(&self) -> bool {
        true
    }

    fn leaders(&self) -> &[usize] {
        &self.leaders
    }

    fn step_from_linearization(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::test_support::{random_formation, Lcg};
    use crate::dynamics::{Maneuver, Method, SimOptions, Simulator, StopReason};
    use crate::kernels::projection_into;

    fn setup(seed: u64) -> (Formation, Vec<usize>) {
        let mut rng = Lcg(seed);
        let f = random_formation(&mut rng, 7, 2, 1.0, true);
        (f, vec![0, 3])
    }

    #[test]
    fn solved_field_satisfies_the_implicit_law_agent_by_agent() {
        let (f, leaders) = setup(11);
        let (n, d) = (f.n(), f.d());
        let start: Vec<f64> = leaders
            .iter()
            .flat_map(|&l| f.positions()[l * d..(l + 1) * d].to_vec())
            .collect();
        let m = Maneuver {
            velocity: vec![0.4, -0.2],
            rate: 0.3,
            kind: crate::dynamics::ScaleKind::Exponential,
            center: None,
        };
        let path = m.path(&start, d).unwrap();
        let (kp, t) = (1.7, 0.8);
        let mut vl = vec![0.0; start.len()];
        path.velocities(t, &mut vl).unwrap();
        let mut pl = vec![0.0; start.len()];
        path.positions(t, &mut pl).unwrap();
        let law = TrackingLaw::new(
            &f,
            AgentOrdering::ReverseCuthillMcKee,
            leaders.clone(),
            Box::new(path),
            kp,
        )
        .unwrap();
        let mut rng = Lcg(2);
        let mut p: Vec<f64> = (0..n * d).map(|_| 2.0 * rng.next()).collect();
        for (k, &l) in leaders.iter().enumerate() {
            p[l * d..(l + 1) * d].copy_from_slice(&pl[k * d..(k + 1) * d]);
        }
        let x = law.target().to_internal(&p);
        let mut out = vec![0.0; x.len()];
        law.eval(t, &x, &mut out);
        let mut u = law.target().to_user(&out);
        for (k, &l) in leaders.iter().enumerate() {
            u[l * d..(l + 1) * d].copy_from_slice(&vl[k * d..(k + 1) * d]);
        }
        // K_i u_i = sum_j P_g*_ij (u_j - k_p (p_i - p_j)) for every follower.
        let mut proj = vec![0.0; d * d];
        for i in (0..n).filter(|i| !leaders.contains(i)) {
            let (mut lhs, mut rhs) = (vec![0.0; d], vec![0.0; d]);
            for &k in f.out_edges(i) {
                let j = f.edges()[k][1];
                projection_into(f.bearing(k), &mut proj);
                for a in 0..d {
                    for b in 0..d {
                        lhs[a] += proj[a * d + b] * u[i * d + b];
                        rhs[a] +=
                            proj[a * d + b] * (u[j * d + b] - kp * (p[i * d + b] - p[j * d + b]));
                    }
                }
            }
            for a in 0..d {
                assert!((lhs[a] - rhs[a]).abs() < 1e-10, "{i}: {lhs:?} {rhs:?}");
            }
        }
    }

    #[test]
    fn translation_is_tracked_without_lag_by_both_integrators() {
        let (f, leaders) = setup(11);
        let d = f.d();
        let v = [0.5, 0.25];
        let mut p0 = f.positions().to_vec();
        p0.iter_mut()
            .enumerate()
            .for_each(|(k, x)| *x += 0.1 * ((k as f64).sin()));
        for method in [
            Method::Rk4 { dt: Some(0.01) },
            Method::Dopri5 {
                atol: 1e-12,
                first_step: None,
                max_step: None,
            },
        ] {
            let start: Vec<f64> = leaders
                .iter()
                .flat_map(|&l| p0[l * d..(l + 1) * d].to_vec())
                .collect();
            let path = Maneuver::translate(v.to_vec()).path(&start, d).unwrap();
            let law = TrackingLaw::new(
                &f,
                AgentOrdering::Auto,
                leaders.clone(),
                Box::new(path),
                2.0,
            )
            .unwrap();
            let mut options = SimOptions::rk4(12.0, None);
            options.method = method;
            options.rtol = 1e-10;
            let mut s = Simulator::with_field(law, 1.0, &p0, options).unwrap();
            assert_eq!(s.run(1000, |_, _| true).unwrap(), Some(StopReason::EndTime));
            // The target translated by v t_end (leaders at their p0 rows + v t_end).
            let shift: Vec<f64> = start
                .iter()
                .enumerate()
                .map(|(k, x)| x + v[k % d] * 12.0)
                .collect();
            let lf = LeaderFollower::new(&f, &[0, 3], DecisionOptions::default()).unwrap();
            let want = lf.target(&shift).unwrap();
            let err = s
                .state()
                .iter()
                .zip(&want)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            // e^{-2 * 12} ~ 4e-11 of the initial error.
            assert!(err < 1e-8, "{method:?}: {err}");
        }
    }

    #[test]
    fn singular_k_i_and_non_localizable_targets_are_refused() {
        // A path graph 0 - 1 - 2 on a line: follower 1's neighbours are collinear.
        let f = Formation::new_undirected(
            vec![0.0, 0.0, 1.0, 0.0, 2.0, 0.0, 1.0, 1.0],
            2,
            &[0, 1, 1, 2, 3, 0, 3, 2],
        )
        .unwrap();
        let m = Maneuver::hold().path(&[0.0, 0.0, 2.0, 0.0], 2).unwrap();
        match TrackingLaw::new(&f, AgentOrdering::Identity, vec![0, 2], Box::new(m), 1.0) {
            Err(BearingError::InvalidInput(msg)) => assert!(msg.contains("follower 1"), "{msg}"),
            other => panic!("{other:?}"),
        }
        // One leader of an undirected rigid formation: the scale is free.
        let (f, _) = setup(11);
        let m = Maneuver::hold().path(&f.positions()[..2], 2).unwrap();
        match TrackingLaw::new(&f, AgentOrdering::Identity, vec![0], Box::new(m), 1.0) {
            Err(BearingError::InvalidInput(msg)) => assert!(msg.contains("L_ff"), "{msg}"),
            other => panic!("{other:?}"),
        }
        let m = Maneuver::hold().path(&f.positions()[..4], 2).unwrap();
        assert!(matches!(
            TrackingLaw::new(&f, AgentOrdering::Identity, vec![0, 1], Box::new(m), 0.0),
            Err(BearingError::InvalidParameter(_))
        ));
    }
}
