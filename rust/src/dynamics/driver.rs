//! One driver for every integrator: records, stop reasons, `control_tol`, divergence, and
//! resumable chunks bounded by a step count or wall time (so the Python layer can poll Ctrl-C).

use super::dense_output::{check_t_eval_records, validate_t_eval, DenseOutput};
use super::recording::{memory_limit_bytes, plan_records, spread_step, RecordPlan, Records};
use super::{
    AdaptiveStats, AgentOrdering, BearingOperator, Collision, ControlLaw, Dopri5, Dopri5Options,
    FieldFault, Integrator, IntegratorInfo, LawSpec, LinearBearingLaw, Rk4, Rk4Form, StepChoice,
    StepOutcome, VectorField,
};
use crate::error::{BearingError, Result};
use crate::formation::Formation;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// A run stops as diverged once ||p(t)|| exceeds this factor times max(||p0||, ||p*||) (p* the
/// target positions), long before floating-point overflow.
pub const DEFAULT_DIVERGENCE_FACTOR: f64 = 1e6;

/// The integrator of a run and its own options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Method {
    /// Fixed-step RK4; `dt = None` chooses the step for stability and `rtol`.
    Rk4 { dt: Option<f64> },
    /// Adaptive Dormand–Prince 5(4) (rtol is the run's rtol).
    Dopri5 {
        atol: f64,
        first_step: Option<f64>,
        max_step: Option<f64>,
    },
}

/// What a simulation integrates, records, and when it stops.
#[derive(Debug, Clone, PartialEq)]
pub struct SimOptions {
    pub t_end: f64,
    pub method: Method,
    pub rtol: f64,
    /// Record every k-th step (t = 0 and the last state always); overrides `max_records`.
    pub record_every: Option<usize>,
    /// At most this many records, evenly spread (default [`super::DEFAULT_MAX_RECORDS`], fewer
    /// when the positions would exceed [`super::DEFAULT_RECORD_BYTES`]).
    pub max_records: Option<usize>,
    /// false: record only t, control_norm and bearing_error.
    pub record_positions: bool,
    /// Stop as soon as ||f(p(t))|| <= this (checked at every step, from the step's first pass).
    pub control_tol: Option<f64>,
    /// Bytes the records may take (None: [`super::memory_limit_bytes`]).
    pub memory_limit: Option<u64>,
    /// See [`DEFAULT_DIVERGENCE_FACTOR`].
    pub divergence_factor: f64,
    /// RK4 only: the Horner specialisation for linear laws (default) or the classic stages.
    pub rk4_form: Rk4Form,
    /// Record exactly at these times (sorted, in [0, t_end]) instead of at steps, by the
    /// integrator's continuous extension ([`super::dense_output`]); excludes `record_every` and
    /// `max_records`. A run stopped before t_end adds the state where it stopped.
    pub t_eval: Option<Vec<f64>>,
}

impl SimOptions {
    /// RK4 to `t_end` with the defaults (chosen step, default records).
    pub fn rk4(t_end: f64, dt: Option<f64>) -> Self {
        SimOptions {
            t_end,
            method: Method::Rk4 { dt },
            rtol: super::DEFAULT_SIM_RTOL,
            record_every: None,
            max_records: None,
            record_positions: true,
            control_tol: None,
            memory_limit: None,
            divergence_factor: DEFAULT_DIVERGENCE_FACTOR,
            rk4_form: Rk4Form::Auto,
            t_eval: None,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    EndTime,
    Converged,
    /// ||p|| grew beyond the divergence threshold or stopped being finite (L_B has an
    /// eigenvalue with negative real part, or the law is otherwise unstable).
    Diverged,
    /// The adaptive step fell below 16 eps |t| without meeting the tolerance (the solution is
    /// blowing up, or rtol/atol ask for more than double precision gives).
    StepSizeUnderflow,
    /// Two neighbours came closer than the law's collision distance (the bearing-only law is
    /// undefined there); the state is the last one before it ([`Simulator::collision`]).
    Collision,
}

impl StopReason {
    pub fn as_str(&self) -> &'static str {
        match self {
            StopReason::EndTime => "t_end",
            StopReason::Converged => "converged",
            StopReason::Diverged => "diverged",
            StopReason::StepSizeUnderflow => "step_size_underflow",
            StopReason::Collision => "collision",
        }
    }
}

/// A resumable run of a [`VectorField`] under an [`Integrator`]: [`Simulator::advance`]
/// integrates in chunks, so a caller can report progress or stop between chunks; the records so
/// far stay valid at every point.
pub struct Simulator<F: VectorField + 'static = LinearBearingLaw> {
    field: F,
    integrator: Box<dyn Integrator<F>>,
    /// The state in the internal agent order.
    x: Vec<f64>,
    /// x in the user's order, made on demand (reset whenever x changes).
    user_state: OnceLock<Vec<f64>>,
    t: f64,
    step: usize,
    options: SimOptions,
    plan: RecordPlan,
    /// Spread plans: index j of the next record (fixed steps: its step; adaptive: its time).
    next_record: usize,
    /// The record whose metrics come out of the next step's first pass.
    pending: Option<usize>,
    last_recorded_step: Option<usize>,
    memory_limit: Option<u64>,
    /// Squared divergence threshold on ||x||.
    divergence_sq: f64,
    divergence_threshold: f64,
    stop: Option<StopReason>,
    records: Records,
    scratch: Vec<f64>,
    /// The state a step starts from, kept for fields that may fault.
    previous: Vec<f64>,
    collision: Option<Collision>,
    /// Records at requested times (`t_eval`).
    dense: Option<DenseOutput>,
}

impl<F: VectorField + 'static> std::fmt::Debug for Simulator<F> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Simulator")
            .field("method", &self.integrator.name())
            .field("t", &self.t)
            .field("step", &self.step)
            .field("stop", &self.stop)
            .finish_non_exhaustive()
    }
}

impl Simulator<LinearBearingLaw> {
    /// The linear law (3) towards `target` from `p0` (user order), default agent ordering.
    pub fn new(target: &Formation, p0: &[f64], options: SimOptions) -> Result<Self> {
        Self::with_ordering(target, p0, options, AgentOrdering::Auto)
    }

    /// [`Self::new`] with an explicit internal agent ordering (results differ only by rounding).
    pub fn with_ordering(
        target: &Formation,
        p0: &[f64],
        options: SimOptions,
        ordering: AgentOrdering,
    ) -> Result<Self> {
        target.check_configuration(p0, "p0 (initial configuration)")?;
        let target_norm = target.positions().iter().map(|v| v * v).sum::<f64>().sqrt();
        Self::with_field(
            LinearBearingLaw::new(target, ordering),
            target_norm,
            p0,
            options,
        )
    }
}

impl Simulator<ControlLaw> {
    /// A run of the law of `spec` (linear or bearing-only, with or without leaders) towards
    /// `target` from `p0` (user order; the leaders' rows are replaced by their path at t = 0).
    pub fn with_law(
        target: &Formation,
        p0: &[f64],
        options: SimOptions,
        ordering: AgentOrdering,
        spec: LawSpec,
    ) -> Result<Self> {
        let (law, start) = ControlLaw::build(target, ordering, p0, spec)?;
        let target_norm = target.positions().iter().map(|v| v * v).sum::<f64>().sqrt();
        Self::with_field(law, target_norm, &start, options)
    }
}

impl<F: VectorField + 'static> Simulator<F> {
    /// A run of any field; `target_norm` = ||p*|| sets the divergence scale with ||p0||.
    /// p0 in the user's order (validated: length n d, finite).
    pub fn with_field(field: F, target_norm: f64, p0: &[f64], options: SimOptions) -> Result<Self> {
        if p0.len() != field.n() * field.d() {
            return Err(BearingError::invalid(format!(
                "p0 (initial configuration) must have {} x {} values; got {}",
                field.n(),
                field.d(),
                p0.len()
            )));
        }
        if let Some(k) = p0.iter().position(|v| !v.is_finite()) {
            return Err(BearingError::invalid(format!(
                "p0 (initial configuration): agent {} has a non-finite coordinate {}",
                k / field.d().max(1),
                p0[k]
            )));
        }
        if !(options.t_end.is_finite() && options.t_end > 0.0) {
            return Err(BearingError::parameter(format!(
                "t_end must be finite and > 0; got {}",
                options.t_end
            )));
        }
        if let Some(tol) = options.control_tol {
            if !(tol.is_finite() && tol >= 0.0) {
                return Err(BearingError::parameter(format!(
                    "control_tol must be finite and >= 0; got {tol}"
                )));
            }
        }
        let factor = options.divergence_factor;
        if !(factor.is_finite() && factor > 1.0) {
            return Err(BearingError::parameter(format!(
                "divergence_factor must be finite and > 1; got {factor}"
            )));
        }
        let memory_limit = match options.memory_limit {
            Some(0) => return Err(BearingError::parameter("memory_limit must be > 0 bytes")),
            Some(b) => Some(b),
            None => memory_limit_bytes()?,
        };
        if field.is_stochastic() && matches!(options.method, Method::Dopri5 { .. }) {
            return Err(BearingError::parameter(
                "bearing noise needs a fixed-step method: use method='rk4' (an adaptive error control would compare \
                 stages measured with different noise)",
            ));
        }
        let mut x = field.target().to_internal(p0);
        field.extend_state(&mut x);
        debug_assert_eq!(x.len(), field.state_len());
        field.prescribe(0.0, &mut x)?;
        let integrator: Box<dyn Integrator<F>> = match options.method {
            Method::Rk4 { dt } => Box::new(Rk4::with_form(
                &field,
                options.t_end,
                dt,
                options.rtol,
                options.rk4_form,
            )?),
            Method::Dopri5 {
                atol,
                first_step,
                max_step,
            } => Box::new(Dopri5::new_capped(
                options.control_tol.is_some(),
                &field,
                &x,
                options.t_end,
                Dopri5Options {
                    rtol: options.rtol,
                    atol,
                    first_step,
                    max_step,
                },
            )?),
        };
        let frame = if options.record_positions {
            p0.len()
        } else {
            0
        };
        let (plan, count, dense) = match &options.t_eval {
            Some(times) => {
                validate_t_eval(times, options.t_end)?;
                if options.record_every.is_some() || options.max_records.is_some() {
                    return Err(BearingError::parameter(
                        "t_eval sets the record times: give it without record_every / max_records",
                    ));
                }
                check_t_eval_records(times.len(), frame, memory_limit)?;
                let dense = DenseOutput::new(times.clone(), x.len(), options.record_positions)?;
                (RecordPlan::Times(times.len()), dense.count(), Some(dense))
            }
            None => {
                let (plan, count) = plan_records(
                    options.record_every,
                    options.max_records,
                    integrator.planned_steps(),
                    frame,
                    memory_limit,
                )?;
                (plan, count, None)
            }
        };
        let mut records = Records::default();
        records.reserve(count, frame)?;
        let p0_norm = p0.iter().map(|v| v * v).sum::<f64>().sqrt();
        let scale = p0_norm.max(target_norm);
        let divergence_threshold = factor * if scale > 0.0 { scale } else { 1.0 };
        let mut sim = Simulator {
            field,
            integrator,
            x,
            user_state: OnceLock::new(),
            t: 0.0,
            step: 0,
            options,
            plan,
            next_record: 1,
            pending: None,
            last_recorded_step: None,
            memory_limit,
            divergence_sq: divergence_threshold * divergence_threshold,
            divergence_threshold,
            stop: None,
            records,
            scratch: Vec::new(),
            previous: Vec::new(),
            collision: None,
            dense,
        };
        match sim.dense.as_mut() {
            Some(dense) => {
                if dense.emit_at_start(&sim.field, 0.0, &sim.x, &mut sim.records, memory_limit)? {
                    sim.last_recorded_step = Some(0);
                }
            }
            None => sim.record_pending()?,
        }
        Ok(sim)
    }

    pub fn field(&self) -> &F {
        &self.field
    }
    pub fn operator(&self) -> &BearingOperator {
        self.field.target()
    }
    pub fn options(&self) -> &SimOptions {
        &self.options
    }
    pub fn method_name(&self) -> &'static str {
        self.integrator.name()
    }
    pub fn info(&self) -> IntegratorInfo {
        self.integrator.info()
    }
    /// The RK4 step choice (None for adaptive runs).
    pub fn choice(&self) -> Option<StepChoice> {
        match self.integrator.info() {
            IntegratorInfo::Rk4(c) => Some(c),
            IntegratorInfo::Dopri5(_) => None,
        }
    }
    /// The adaptive counters (None for RK4).
    pub fn stats(&self) -> Option<AdaptiveStats> {
        match self.integrator.info() {
            IntegratorInfo::Dopri5(s) => Some(s),
            IntegratorInfo::Rk4(_) => None,
        }
    }
    pub fn planned_steps(&self) -> Option<usize> {
        self.integrator.planned_steps()
    }
    pub fn evaluations(&self) -> usize {
        self.integrator.evaluations()
    }
    pub fn record_plan(&self) -> RecordPlan {
        self.plan
    }
    pub fn memory_limit(&self) -> Option<u64> {
        self.memory_limit
    }
    /// ||p|| above this stops the run as diverged.
    pub fn divergence_threshold(&self) -> f64 {
        self.divergence_threshold
    }
    /// Accepted steps so far.
    pub fn step(&self) -> usize {
        self.step
    }
    pub fn time(&self) -> f64 {
        self.t
    }
    pub fn stop_reason(&self) -> Option<StopReason> {
        self.stop
    }
    /// The collision that stopped the run (stop reason [`StopReason::Collision`]).
    pub fn collision(&self) -> Option<Collision> {
        self.collision
    }
    pub fn finished(&self) -> bool {
        self.stop.is_some()
    }
    /// The current state in the user's agent order.
    pub fn state(&self) -> &[f64] {
        let nd = self.positions_len();
        if self.field.target().ordering() == AgentOrdering::Identity {
            return &self.x[..nd];
        }
        crate::once::get_or_compute::<Vec<f64>>(&self.user_state, || {
            self.field.target().to_user(&self.x[..nd])
        })
    }
    /// A copy of [`Simulator::state`] (one n d buffer, without filling the user-order cache).
    pub fn state_vec(&self) -> Vec<f64> {
        let nd = self.positions_len();
        match self.user_state.get() {
            Some(s) => s.clone(),
            None if self.field.target().ordering() == AgentOrdering::Identity => {
                self.x[..nd].to_vec()
            }
            None => self.field.target().to_user(&self.x[..nd]),
        }
    }
    /// The current velocities in the user's agent order, for fields whose state holds them
    /// after the positions (double integrators); None for first-order laws.
    pub fn velocity(&self) -> Option<Vec<f64>> {
        let nd = self.positions_len();
        (self.x.len() >= 2 * nd).then(|| self.field.target().to_user(&self.x[nd..2 * nd]))
    }
    fn positions_len(&self) -> usize {
        self.field.n() * self.field.d()
    }
    /// The records so far, every metric filled (see [`Self::record_current`] for the current
    /// state).
    pub fn records(&mut self) -> &Records {
        self.fill_pending();
        &self.records
    }
    /// Moves the records out (what is left is empty); for handing a finished run to a caller
    /// without copying.
    pub fn take_records(&mut self) -> Records {
        self.fill_pending();
        std::mem::take(&mut self.records)
    }

    fn at_end(&self) -> bool {
        match self.integrator.planned_steps() {
            Some(n) => self.step >= n,
            None => self.t >= self.options.t_end,
        }
    }

    /// Whether the state just reached is recorded by the plan.
    fn due(&mut self) -> bool {
        match self.plan {
            RecordPlan::Times(_) => false,
            RecordPlan::Every(k) => self.step.is_multiple_of(k),
            RecordPlan::Spread(frames) => match self.integrator.planned_steps() {
                Some(steps) => {
                    if self.next_record < frames
                        && self.step >= spread_step(self.next_record, frames, steps)
                    {
                        self.next_record += 1;
                        true
                    } else {
                        false
                    }
                }
                None => {
                    let dt = self.options.t_end / (frames - 1) as f64;
                    if self.t >= self.next_record as f64 * dt {
                        // Skip every grid time this step has passed.
                        self.next_record = ((self.t / dt).floor() as usize).saturating_add(1);
                        true
                    } else {
                        false
                    }
                }
            },
        }
    }

    /// Records the current state with its metrics still to come.
    fn record_pending(&mut self) -> Result<()> {
        if self.last_recorded_step == Some(self.step) {
            return Ok(());
        }
        let nd = self.positions_len();
        let positions = self
            .options
            .record_positions
            .then(|| (self.field.target(), &self.x[..nd]));
        let index = self
            .records
            .push_pending(self.t, self.step, positions, self.memory_limit)?;
        self.pending = Some(index);
        self.last_recorded_step = Some(self.step);
        Ok(())
    }

    /// The metrics of the current state computed directly (one evaluation of the field and one
    /// bearing-error pass): used only for the last record of a run.
    fn current_metrics(&mut self) -> (f64, f64) {
        let len = self.x.len();
        // The integrator's work vector when it lends one (no n d buffer of the driver's own);
        // only the returned norm is used, not the buffer's contents.
        let out = match self.integrator.scratch().filter(|w| w.len() == len) {
            Some(w) => w,
            None => {
                if self.scratch.len() != len {
                    self.scratch = vec![0.0; len];
                }
                &mut self.scratch[..]
            }
        };
        let control = self.field.eval(self.t, &self.x, out).sqrt();
        // A collision seen here is already reported by the stop (the record stays finite).
        let _ = self.field.take_fault();
        let nd = self.positions_len();
        (
            control,
            self.field.target().bearing_error_internal(&self.x[..nd]),
        )
    }

    fn fill_pending(&mut self) {
        if let Some(index) = self.pending.take() {
            let (c, b) = self.current_metrics();
            self.records.set_metrics(index, c, b);
        }
    }

    /// Makes sure the current state is the last record, metrics filled (for a run cut short from
    /// outside, and at every stop).
    pub fn record_current(&mut self) -> Result<()> {
        self.record_pending()?;
        self.fill_pending();
        Ok(())
    }

    fn finish(&mut self, reason: StopReason) -> Result<()> {
        self.stop = Some(reason);
        let recorded = if self.dense.is_some() && reason == StopReason::EndTime {
            // Every requested time is recorded; the end state is only a record if asked for.
            self.fill_pending();
            Ok(())
        } else {
            self.record_current()
        };
        // The run never steps again: its work vectors go before the caller copies the final
        // state out (which would otherwise peak at one n d vector more).
        self.integrator.release_work();
        self.scratch = Vec::new();
        self.previous = Vec::new();
        recorded
    }

    /// Integrates up to `max_steps` more accepted steps, or until `budget` of wall time has
    /// passed (checked after every step). Returns true when the run is finished. Fails only
    /// when the records would exceed the memory limit (adaptive runs with `record_every`).
    pub fn advance(&mut self, max_steps: usize, budget: Option<Duration>) -> Result<bool> {
        let start = Instant::now();
        let mut done = 0usize;
        let t_end = self.options.t_end;
        while self.stop.is_none() && done < max_steps {
            if self.at_end() {
                self.finish(StopReason::EndTime)?;
                break;
            }
            let want_bearing_error = self.pending.is_some();
            let guarded = self.field.may_fault();
            if guarded {
                self.previous.clone_from(&self.x);
            }
            let t_start = self.t;
            if let Some(dense) = self.dense.as_mut() {
                dense.before_step(t_start, &self.x);
            }
            let report = self.integrator.step(
                &self.field,
                self.t,
                &mut self.x,
                t_end,
                self.options.control_tol,
                want_bearing_error,
            );
            if let Some(index) = self.pending.take() {
                // Every integrator reports the start state's bearing error when asked (x may already
                // be the next state here).
                debug_assert!(report.start_bearing_error.is_some());
                let be = report.start_bearing_error.unwrap_or(f64::NAN);
                self.records
                    .set_metrics(index, report.start_control_norm, be);
            }
            if guarded {
                if let Some(fault) = self.field.take_fault() {
                    // The step used an undefined field somewhere: back to where it started.
                    std::mem::swap(&mut self.x, &mut self.previous);
                    self.user_state = OnceLock::new();
                    match fault {
                        FieldFault::Collision(c) => {
                            self.collision = Some(c);
                            self.finish(StopReason::Collision)?;
                            break;
                        }
                        FieldFault::Failed(e) => {
                            self.record_current()?;
                            return Err(e);
                        }
                    }
                }
            }
            match report.outcome {
                StepOutcome::Converged => {
                    self.finish(StopReason::Converged)?;
                    break;
                }
                StepOutcome::NonFinite => {
                    self.finish(StopReason::Diverged)?;
                    break;
                }
                StepOutcome::StepSizeUnderflow => {
                    self.finish(StopReason::StepSizeUnderflow)?;
                    break;
                }
                StepOutcome::Rejected { .. } => {}
                StepOutcome::Accepted { t, norm_sq, .. } => {
                    self.step += 1;
                    done += 1;
                    self.t = self.integrator.time_of_step(self.step).unwrap_or(t);
                    self.user_state = OnceLock::new();
                    if let Err(e) = self.field.prescribe(self.t, &mut self.x) {
                        self.record_current()?;
                        return Err(e);
                    }
                    if norm_sq.is_nan() || norm_sq > self.divergence_sq {
                        self.finish(StopReason::Diverged)?;
                        break;
                    }
                    if self.due() {
                        self.record_pending()?;
                    }
                    if let Some(dense) = self.dense.as_mut().filter(|d| d.pending()) {
                        let last = match self.integrator.planned_steps() {
                            Some(n) => self.step >= n,
                            None => self.t >= t_end,
                        };
                        if dense.after_step(
                            &self.field,
                            self.integrator.dense_stages(),
                            self.t,
                            self.step,
                            &self.x,
                            last,
                            &mut self.records,
                            self.memory_limit,
                        )? {
                            self.last_recorded_step = Some(self.step);
                        }
                    }
                    if self.at_end() {
                        self.finish(StopReason::EndTime)?;
                        break;
                    }
                }
            }
            if let Some(b) = budget {
                if start.elapsed() >= b {
                    break;
                }
            }
        }
        Ok(self.stop.is_some())
    }

    /// Runs to the end, calling `progress(step, time)` between chunks of `chunk` steps;
    /// `progress` returning false stops the run early (records so far kept, current state
    /// recorded).
    pub fn run(
        &mut self,
        chunk: usize,
        mut progress: impl FnMut(usize, f64) -> bool,
    ) -> Result<Option<StopReason>> {
        let chunk = chunk.max(1);
        while !self.advance(chunk, None)? {
            if !progress(self.step, self.t) {
                self.record_current()?;
                return Ok(None);
            }
        }
        progress(self.step, self.t);
        Ok(self.stop)
    }
}
