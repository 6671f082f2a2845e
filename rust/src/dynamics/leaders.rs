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
