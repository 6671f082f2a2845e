//! The laws a simulation can run, as one [`VectorField`] (dispatch once per sweep): the linear
//! law (3) and the bearing-only law, each with or without leaders.

use super::{
    AgentOrdering, BearingNoise, BearingOnlyLaw, BearingOperator, FieldBounds, FieldFault, Gather,
    LeaderPath, LinearBearingLaw, Maneuver, SecondOrder, SecondOrderSpec, TrackingLaw, VectorField,
    WithLeaders,
};
use crate::error::{BearingError, Result};
use crate::formation::Formation;
use std::borrow::Cow;

/// Which control law the followers run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LawKind {
    /// pdot_i = -sum_j P_{g*_ij}(p_i - p_j) (eq. (3)).
    Linear,
    /// pdot_i = -sum_j P_{g_ij(t)} g*_ij (bearing-only).
    BearingOnly,
    /// pdot_i = -K_i^{-1} sum_j P_{g*_ij} [k_p (p_i - p_j) - pdot_j] (maneuver tracking, needs
    /// leaders; [`TrackingLaw`]).
    Tracking,
}

impl LawKind {
    pub fn from_name(name: &str) -> Option<Self> {
        match name.to_ascii_lowercase().replace('_', "-").as_str() {
            "linear" => Some(LawKind::Linear),
            "bearing-only" => Some(LawKind::BearingOnly),
            "tracking" => Some(LawKind::Tracking),
            _ => None,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            LawKind::Linear => "linear",
            LawKind::BearingOnly => "bearing-only",
            LawKind::Tracking => "tracking",
        }
    }
}

/// Where the leaders go.
pub enum LeaderSource {
    /// A built-in maneuver from the leaders' rows of p0.
    Maneuver(Maneuver),
    /// Any path (absolute positions; the leaders start at path(0), replacing their p0 rows).
    Path(Box<dyn LeaderPath>),
}

/// What to build: the law, its leaders, its options.
pub struct LawSpec {
    pub kind: LawKind,
    pub leaders: Option<(Vec<usize>, LeaderSource)>,
    pub noise: Option<BearingNoise>,
    pub collision_distance: Option<f64>,
    /// Double-integrator agents with these gains (None: single integrators).
    pub second_order: Option<SecondOrderSpec>,
    /// k_p of the tracking law (None: 1).
    pub gain: Option<f64>,
}

impl LawSpec {
    pub fn linear() -> Self {
        LawSpec {
            kind: LawKind::Linear,
            leaders: None,
            noise: None,
            collision_distance: None,
            second_order: None,
            gain: None,
        }
    }
    pub fn bearing_only() -> Self {
        LawSpec {
            kind: LawKind::BearingOnly,
            ..Self::linear()
        }
    }
}

/// One of the laws (see the module docs).
#[derive(Debug)]
pub enum ControlLaw {
    Linear(LinearBearingLaw),
    BearingOnly(BearingOnlyLaw),
    LinearLed(WithLeaders<LinearBearingLaw>),
    BearingOnlyLed(WithLeaders<BearingOnlyLaw>),
    Tracking(Box<TrackingLaw>),
    /// Double-integrator agents running a first-order law as their acceleration.
    SecondOrder(Box<SecondOrder<ControlLaw>>),
}

macro_rules! each {
    ($self:expr, $f:ident => $e:expr) => {
        match $self {
            ControlLaw::Linear($f) => $e,
            ControlLaw::BearingOnly($f) => $e,
            ControlLaw::LinearLed($f) => $e,
            ControlLaw::BearingOnlyLed($f) => $e,
            ControlLaw::Tracking($f) => $e,
            ControlLaw::SecondOrder($f) => $e,
        }
    };
}

impl ControlLaw {
    /// Builds the law of `spec` towards `target` from p0 (user order). Returns the law and p0
    /// with the leaders' rows at their path's t = 0 positions.
    pub fn build<'a>(
        target: &Formation,
        ordering: AgentOrdering,
        p0: &'a [f64],
        spec: LawSpec,
    ) -> Result<(Self, Cow<'a, [f64]>)> {
        target.check_configuration(p0, "p0 (initial configuration)")?;
        let (n, d) = (target.n(), target.d());
        // p0 itself unless leaders replace rows (no n d copy held through the build).
        let mut start = Cow::Borrowed(p0);
        let leaders = match spec.leaders {
            None => None,
            Some((leaders, source)) => {
                let start = start.to_mut();
                super::check_leaders(&leaders, n)?;
                let rows: Vec<f64> = leaders
                    .iter()
                    .flat_map(|&l| p0[l * d..(l + 1) * d].iter().copied())
                    .collect();
                let path: Box<dyn LeaderPath> = match source {
                    LeaderSource::Maneuver(m) => Box::new(m.path(&rows, d)?),
                    LeaderSource::Path(p) => p,
                };
                let mut at0 = vec![0.0; rows.len()];
                path.positions(0.0, &mut at0)?;
                if let Some(k) = at0.iter().position(|v| !v.is_finite()) {
                    return Err(BearingError::parameter(format!(
                        "leader_positions at t = 0: leader {} has the non-finite coordinate {}",
                        leaders[k / d],
                        at0[k]
                    )));
                }
                for (k, &l) in leaders.iter().enumerate() {
                    start[l * d..(l + 1) * d].copy_from_slice(&at0[k * d..(k + 1) * d]);
                }
                Some((leaders, path))
            }
        };
        if spec.gain.is_some() && spec.kind != LawKind::Tracking && spec.second_order.is_none() {
            return Err(BearingError::parameter(
                "kp is a gain of law='tracking' or of dynamics='double-integrator'",
            ));
        }
        if spec.kind == LawKind::Tracking {
            if spec.second_order.is_some() {
                return Err(BearingError::parameter(
                    "law='tracking' runs single-integrator followers (dynamics='single-integrator'); its \
                     double-integrator form is not implemented",
                ));
            }
            if spec.noise.is_some() || spec.collision_distance.is_some() {
                return Err(BearingError::parameter(
                    "bearing_noise and collision_distance apply to law='bearing-only'",
                ));
            }
        }
        if let Some(so) = &spec.second_order {
            so.validate(n, d)?;
        }
        if spec.kind != LawKind::BearingOnly {
            if spec.noise.is_some_and(|n| n.sigma != 0.0)
                || spec.noise.is_some_and(|n| n.validate().is_err())
            {
                return Err(BearingError::parameter(
                    "bearing_noise applies to law='bearing-only': the linear law (3) uses relative positions \
                     and the target bearings, and measures no bearing",
                ));
            }
            if spec.collision_distance.is_some() {
                return Err(BearingError::parameter(
                    "collision_distance applies to law='bearing-only' (the linear law is defined everywhere)",
                ));
            }
        }
        let law = match (spec.kind, leaders) {
            (LawKind::Tracking, None) => {
                return Err(BearingError::parameter(
                    "law='tracking' needs leaders (it tracks the leaders' motion; without leaders use law='linear')",
                ))
            }
            (LawKind::Tracking, Some((l, path))) => ControlLaw::Tracking(Box::new(TrackingLaw::new(
                target,
                ordering,
                l,
                path,
                spec.gain.unwrap_or(1.0),
            )?)),
            (LawKind::Linear, None) => ControlLaw::Linear(LinearBearingLaw::new(target, ordering)),
            (LawKind::Linear, Some((l, path))) => ControlLaw::LinearLed(WithLeaders::new(
                LinearBearingLaw::new(target, ordering),
                l,
                path,
            )?),
            (LawKind::BearingOnly, leaders) => {
                let inner = BearingOnlyLaw::new(
                    target,
                    ordering,
                    &start,
                    spec.collision_distance,
                    spec.noise,
                )?;
                match leaders {
                    None => ControlLaw::BearingOnly(inner),
                    Some((l, path)) => {
                        ControlLaw::BearingOnlyLed(WithLeaders::new(inner, l, path)?)
                    }
                }
            }
        };
        let law = match spec.second_order {
            None => law,
            Some(so) => ControlLaw::SecondOrder(Box::new(SecondOrder::new(law, &so)?)),
        };
        Ok((law, start))
    }

    pub fn kind(&self) -> LawKind {
        match self {
            ControlLaw::Linear(_) | ControlLaw::LinearLed(_) => LawKind::Linear,
            ControlLaw::Tracking(_) => LawKind::Tracking,
            ControlLaw::SecondOrder(l) => l.inner().kind(),
            _ => LawKind::BearingOnly,
        }
    }

    /// (k_p, k_v) of double-integrator agents, None for single integrators.
    pub fn second_order_gains(&self) -> Option<(f64, f64)> {
        match self {
            ControlLaw::SecondOrder(l) => Some(l.gains()),
            _ => None,
        }
    }

    /// k_p of the tracking law.
    pub fn tracking_gain(&self) -> Option<f64> {
        match self {
            ControlLaw::Tracking(l) => Some(l.gain()),
            _ => None,
        }
    }

    /// The bearing-only law's collision distance (None for the linear law).
    pub fn collision_distance(&self) -> Option<f64> {
        match self {
            ControlLaw::BearingOnly(l) => Some(l.collision_distance()),
            ControlLaw::BearingOnlyLed(l) => Some(l.inner().collision_distance()),
            ControlLaw::SecondOrder(l) => l.inner().collision_distance(),
            _ => None,
        }
    }

    pub fn noise(&self) -> Option<BearingNoise> {
        match self {
            ControlLaw::BearingOnly(l) => l.noise(),
            ControlLaw::BearingOnlyLed(l) => l.inner().noise(),
            ControlLaw::SecondOrder(l) => l.inner().noise(),
            _ => None,
        }
    }
}

impl VectorField for ControlLaw {
    fn target(&self) -> &BearingOperator {
        each!(self, l => l.target())
    }
    fn bounds(&self) -> FieldBounds {
        each!(self, l => l.bounds())
    }
    fn as_linear(&self) -> Option<&BearingOperator> {
        each!(self, l => l.as_linear())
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
        each!(self, l => l.sweep(t, input, out_a, out_b, epilogue))
    }
    fn take_fault(&self) -> Option<FieldFault> {
        each!(self, l => l.take_fault())
    }
    fn may_fault(&self) -> bool {
        each!(self, l => l.may_fault())
    }
    fn is_stochastic(&self) -> bool {
        each!(self, l => l.is_stochastic())
    }
    fn prescribe(&self, t: f64, x: &mut [f64]) -> Result<()> {
        each!(self, l => l.prescribe(t, x))
    }
    fn leaders(&self) -> &[usize] {
        each!(self, l => l.leaders())
    }
    fn prescribe_velocity(&self, t: f64, v: &mut [f64]) -> Result<()> {
        each!(self, l => l.prescribe_velocity(t, v))
    }
    fn state_len(&self) -> usize {
        each!(self, l => l.state_len())
    }
    fn extend_state(&self, x: &mut Vec<f64>) {
        each!(self, l => l.extend_state(x))
    }
    fn step_from_linearization(&self) -> bool {
        each!(self, l => l.step_from_linearization())
    }
}
