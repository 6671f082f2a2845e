//! Formation dynamics: a control law (a [`VectorField`]) integrated by an [`Integrator`] under
//! one [`Simulator`] driver (records, stop reasons, budgets, `control_tol`, divergence,
//! wall-clock chunking).
//!
//! The two seams:
//! - [`VectorField`]: pdot = f(t, p) in the internal agent order, evaluated agent by agent in one
//!   pass over the sensing graph ([`VectorField::sweep`], so integrators can fuse their vector
//!   updates into the evaluation), with bounds on its Jacobian for the choice of step. Today's
//!   law is the linear law (3) of the paper, pdot_i = -sum_j P_{g*_ij}(p_i - p_j), i.e. pdot =
//!   -L_B p of eq. (4) ([`LinearBearingLaw`] over the matrix-free [`BearingOperator`]); nothing
//!   in the trait assumes linearity ([`VectorField::as_linear`] only unlocks linear fast paths).
//! - [`Integrator`]: fixed-step RK4 ([`Rk4`]: the Horner form of R(-h L_B) for linear laws, the
//!   classic four-stage scheme for any field) and adaptive Dormand–Prince 5(4) ([`Dopri5`]).
//!
//! Agents are renumbered internally for memory locality ([`AgentOrdering`], in
//! [`agent_order`]); every public result is in the user's agent order.

// The kernels index agents, coordinates and stages as the formulas do (i * d + a, stage q).
#![allow(clippy::needless_range_loop)]

pub(crate) mod agent_order;
mod bearing_only_law;
mod bearing_operator;
mod control_law;
pub mod dense_output;
mod dopri5;
mod driver;
mod leaders;
mod linear_law;
mod recording;
mod rk4;
mod second_order;
mod tracking_law;

pub use agent_order::{AgentOrdering, REORDER_MIN_AGENTS};
pub use bearing_only_law::{
    BearingNoise, BearingOnlyLaw, BOUND_EDGE_MARGIN, DEFAULT_COLLISION_RTOL,
};
pub use bearing_operator::{Axpy, BearingOperator, EdgeTerm, Gather, LaplacianBounds, Plain};
pub use control_law::{ControlLaw, LawKind, LawSpec, LeaderSource};
pub use dopri5::{
    dp5_amplification, stability_coefficients, AdaptiveStats, Dopri5, Dopri5Options,
    DP5_HALF_DISK_RADIUS, DP_A, DP_B, DP_B_HAT, DP_C, MIN_RTOL,
};
pub use driver::{Method, SimOptions, Simulator, StopReason, DEFAULT_DIVERGENCE_FACTOR};
pub use leaders::{check_leaders, LeaderPath, Maneuver, ManeuverPath, ScaleKind, WithLeaders};
pub use linear_law::LinearBearingLaw;
pub use recording::{
    memory_limit_bytes, RecordPlan, Records, DEFAULT_MAX_RECORDS, DEFAULT_RECORD_BYTES,
    MEMORY_LIMIT_ENV,
};
pub use rk4::{
    choose_step, rk4_amplification, rk4_remainder, Rk4, Rk4Form, StepChoice, DEFAULT_SIM_RTOL,
    RK4_HALF_DISK_RADIUS,
};
pub use second_order::{SecondOrder, SecondOrderSpec};
pub use tracking_law::{check_tracking_neighbours, TrackingLaw};

/// Bounds on the Jacobian J = df/dp of a vector field, for the choice of step: every
/// eigenvalue of J has modulus <= `spectral_radius_bound` and ||J||_2 <= `lipschitz_bound`
/// (for a nonlinear field: along the states the run visits, as the field documents).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FieldBounds {
    pub spectral_radius_bound: f64,
    pub lipschitz_bound: f64,
    /// The block-Gershgorin bounds when the field is -L_B p (they give the two numbers above).
    pub laplacian: Option<LaplacianBounds>,
}

/// Two neighbours closer than the law's collision distance (the bearing between them is
/// undefined): agents in the user's numbering, their distance, and the stage time it was seen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Collision {
    pub agents: [usize; 2],
    pub distance: f64,
    pub t: f64,
}

/// Why a field could not be evaluated at some stage of the last step.
#[derive(Debug, Clone, PartialEq)]
pub enum FieldFault {
    /// The run stops with [`StopReason::Collision`] at the state the step started from.
    Collision(Collision),
    /// The run stops with this error (e.g. a leader path that returned NaN).
    Failed(crate::error::BearingError),
}

/// A control law pdot = f(t, p) on the agents of a target formation, in the internal agent
/// order of [`VectorField::target`].
///
/// Implementations evaluate f agent by agent: [`VectorField::sweep`] computes f(t, y)_i for
/// every agent i, reading y through a [`Gather`] (so y = x + c k can be formed on the fly), and
/// hands it to an epilogue that writes the agent's entries of up to two outputs and returns
/// three numbers summed over the agents in a fixed order (bitwise the same for any number of
/// threads). That is all an explicit Runge–Kutta method needs to fuse its vector updates.
pub trait VectorField: Sync {
    /// The target formation as the operator that holds the internal numbering, the sensing
    /// graph and the target bearings g*_ij (orderings, permutations, the bearing error metric).
    fn target(&self) -> &BearingOperator;

    /// Bounds on the Jacobian for the choice of step (stability and accuracy).
    fn bounds(&self) -> FieldBounds;

    /// `Some(L)` when f(t, p) = -L p with L the bearing Laplacian of [`Self::target`]: unlocks
    /// the linear specialisations (RK4 in Horner form, RK4's a-priori error bound). Default
    /// `None`: integrators then use only [`Self::sweep`].
    fn as_linear(&self) -> Option<&BearingOperator> {
        None
    }

    /// One pass: for every agent i, acc = f(t, y)_i with y read through `input`, then
    /// `epilogue(i, acc, a_i, b_i)`; returns the epilogue's numbers summed over the agents.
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
        E: Fn(usize, &[f64], &mut [f64], &mut [f64]) -> [f64; 3] + Sync;

    /// out = f(t, x) (internal order); returns ||f(t, x)||_2^2.
    fn eval(&self, t: f64, x: &[f64], out: &mut [f64]) -> f64 {
        self.sweep(t, &Plain(x), out, &mut [], |_, acc, o, _| {
            o.copy_from_slice(acc);
            [acc.iter().map(|v| v * v).sum(), 0.0, 0.0]
        })[0]
    }

    /// The fault seen by the sweeps since the last call (taken: a second call returns None).
    /// Fields that cannot fault keep the default.
    fn take_fault(&self) -> Option<FieldFault> {
        None
    }

    /// True when [`Self::take_fault`] can report something: the driver then keeps the state a
    /// step starts from, to restore it after a faulty step.
    fn may_fault(&self) -> bool {
        false
    }

    /// True when the field is random (measurement noise): only fixed-step methods may run it
    /// (an adaptive error control would compare stages with different noise).
    fn is_stochastic(&self) -> bool {
        false
    }

    /// Sets the prescribed rows of x (internal order) to their values at time t (leaders);
    /// called by the driver at the start and after every accepted step.
    fn prescribe(&self, _t: f64, _x: &mut [f64]) -> crate::error::Result<()> {
        Ok(())
    }

    /// User indices of the agents whose positions are prescribed (leaders); empty by default.
    fn leaders(&self) -> &[usize] {
        &[]
    }

    /// Sets the prescribed velocity rows of v (n x d, internal order) to their values at time
    /// t (leaders' velocities, for double-integrator agents); default: nothing prescribed.
    fn prescribe_velocity(&self, _t: f64, _v: &mut [f64]) -> crate::error::Result<()> {
        Ok(())
    }

    /// Entries of the state x: n d (positions) by default, 2 n d for double integrators
    /// ([`SecondOrder`]: positions then velocities). The first n d entries are always the
    /// positions (records, bearing error, `state()`).
    fn state_len(&self) -> usize {
        self.n() * self.d()
    }

    /// Appends the entries of the state after the positions (internal order) to x, which holds
    /// the initial positions; default: none.
    fn extend_state(&self, _x: &mut Vec<f64>) {}

    /// For a nonlinear field: let RK4 with dt = None take the accuracy step of the linear
    /// theory with ||J|| <= lipschitz_bound (an estimate, reported with no error bound) instead
    /// of the stability limit alone.
    fn step_from_linearization(&self) -> bool {
        false
    }

    /// Agents n and dimension d.
    fn n(&self) -> usize {
        self.target().n()
    }
    fn d(&self) -> usize {
        self.target().d()
    }
}

/// What an integrator reports for one call of [`Integrator::step`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    /// ||f(t, x)||_2 at the state the step started from (the control norm ||pdot||).
    pub start_control_norm: f64,
    /// The bearing error of the start state, when it was asked for.
    pub start_bearing_error: Option<f64>,
    pub outcome: StepOutcome,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StepOutcome {
    /// ||f|| at the start was <= control_tol: nothing was integrated.
    Converged,
    /// The state advanced to `t` by a step of `h`; `norm_sq` = ||x_new||_2^2 (for divergence).
    Accepted { t: f64, h: f64, norm_sq: f64 },
    /// The attempt of size `h` was rejected (adaptive methods); the state is unchanged.
    Rejected { h: f64 },
    /// The step fell below rounding level (adaptive methods); the state is unchanged.
    StepSizeUnderflow,
    /// The new state was not finite: the state was left at the last finite one.
    NonFinite,
}

/// What an integrator can say about its steps (for reports).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum IntegratorInfo {
    Rk4(StepChoice),
    Dopri5(AdaptiveStats),
}

/// A time-stepping method driven by [`Simulator`]. The driver owns the state x (internal
/// order) and the time; the integrator owns its work vectors and step control. Integrators are
/// built from the field and the initial state (e.g. [`Rk4::new`], [`Dopri5::new`]).
pub trait Integrator<F: VectorField>: Send + Sync {
    /// "rk4" or "rk45".
    fn name(&self) -> &'static str;
    fn info(&self) -> IntegratorInfo;
    /// The total number of steps when fixed in advance (RK4), else None.
    fn planned_steps(&self) -> Option<usize>;
    /// The time reached after `step` accepted steps, when the steps are fixed in advance.
    fn time_of_step(&self, step: usize) -> Option<f64>;
    /// One step (or one attempt) from (t, x) towards `t_end`; x is replaced by the new state
    /// when accepted. With `control_tol` and ||f(t, x)|| <= control_tol it stops before
    /// integrating (Converged). `want_bearing_error`: report the bearing error of the start
    /// state (fused into the step's first pass where the method allows).
    fn step(
        &mut self,
        field: &F,
        t: f64,
        x: &mut Vec<f64>,
        t_end: f64,
        control_tol: Option<f64>,
        want_bearing_error: bool,
    ) -> StepReport;
    /// Applications of the field (passes over the graph) so far.
    fn evaluations(&self) -> usize;
    /// After an accepted step, the stages k_1..k_7 of a Dormand–Prince step (k_7 = f(x_new)) for
    /// its continuous extension; None (the default): records at requested times use Hermite
    /// interpolation ([`dense_output`]).
    fn dense_stages(&self) -> Option<[&[f64]; 7]> {
        None
    }
    /// A work vector of the state's length whose contents do not carry from one step to the
    /// next, lent between steps as scratch (the driver's metrics of the last record use it
    /// instead of a buffer of their own); None (the default): the driver allocates one.
    fn scratch(&mut self) -> Option<&mut [f64]> {
        None
    }
    /// Frees the work vectors once the run is over (the driver calls it when the run stops and
    /// never steps again; a step after it allocates them again).
    fn release_work(&mut self) {}
}

#[cfg(test)]
pub(crate) mod test_support;
#[cfg(test)]
mod tests;
