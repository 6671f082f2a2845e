//! The laws a simulation can run, as one [`VectorField`] (dispatch once per sweep): the linear
//! law (3) and the bearing-only law, each with or without leaders.

use super::{
    AgentOrdering, BearingNoise, BearingOnlyLaw, BearingOperator, FieldBounds, FieldFault, Gather,
    LeaderPath, LinearBearingLaw, Maneuver, VectorField, WithLeaders,
};
use crate::error::{BearingError, Result};
use crate::formation::Formation;

/// Which control law the followers run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LawKind {
    /// pdot_i = -sum_j P_{g*_ij}(p_i - p_j) (eq. (3)).
    Linear,
    /// pdot_i = -sum_j P_{g_ij(t)} g*_ij (bearing-only).
    BearingOnly,
}

impl LawKind {
    pub fn from_name(name: &str) -> Option<Self> {
        match name.to_ascii_lowercase().replace('_', "-").as_str() {
            "linear" => Some(LawKind::Linear),
            "bearing-only" => Some(LawKind::BearingOnly),
            _ => None,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            LawKind::Linear => "linear",
            LawKind::BearingOnly => "bearing-only",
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
}

impl LawSpec {
    pub fn linear() -> Self {
        LawSpec {
            kind: LawKind::Linear,
            leaders: None,
            noise: None,
            collision_distance: None,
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
}

macro_rules! each {
    ($self:expr, $f:ident => $e:expr) => {
        match $self {
            ControlLaw::Linear($f) => $e,
            ControlLaw::BearingOnly($f) => $e,
            ControlLaw::LinearLed($f) => $e,
            ControlLaw::BearingOnlyLed($f) => $e,
        }
    };
}

impl ControlLaw {
    /// Builds the law of `spec` towards `target` from p0 (user order). Returns the law and p0
    /// with the leaders' rows at their path's t = 0 positions.
    pub fn build(
        target: &Formation,
        ordering: AgentOrdering,
        p0: &[f64],
        spec: LawSpec,
    ) -> Result<(Self, Vec<f64>)> {
        target.check_configuration(p0, "p0 (initial configuration)")?;
        let (n, d) = (target.n(), target.d());
        let mut start = p0.to_vec();
        let leaders = match spec.leaders {
            None => None,
            Some((leaders, source)) => {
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
        if spec.kind == LawKind::Linear {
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
        Ok((law, start))
    }

    pub fn kind(&self) -> LawKind {
        match self {
            ControlLaw::Linear(_) | ControlLaw::LinearLed(_) => LawKind::Linear,
            _ => LawKind::BearingOnly,
        }
    }

    /// The bearing-only law's collision distance (None for the linear law).
    pub fn collision_distance(&self) -> Option<f64> {
        match self {
            ControlLaw::BearingOnly(l) => Some(l.collision_distance()),
            ControlLaw::BearingOnlyLed(l) => Some(l.inner().collision_distance()),
            _ => None,
        }
    }

    pub fn noise(&self) -> Option<BearingNoise> {
        match self {
            ControlLaw::BearingOnly(l) => l.noise(),
            ControlLaw::BearingOnlyLed(l) => l.inner().noise(),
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
    fn step_from_linearization(&self) -> bool {
        each!(self, l => l.step_from_linearization())
    }
}
