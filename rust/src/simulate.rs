//! Simulation of the control law (3), pdot_i = -sum_{j in N_i} P_{g*_ij}(p_i - p_j), i.e. the
//! linear system pdot = -L_B p of eq. (4), with fixed-step RK4.
//!
//! - [`BearingOperator`] applies L_B matrix-free: per out-edge, P_g x = x - g (g . x), with the
//!   target bearings stored once in agent order; parallel over agents (rayon) above a size cut.
//! - For a linear system RK4 is the degree-4 Taylor polynomial R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24
//!   of exp(z) at z = -h L_B. It is applied in Horner form with two work vectors:
//!   y = x - (h/4) L x; y = x - (h/3) L y; y = x - (h/2) L y; x <- x - h L y.
//! - Step size ([`choose_step`]): stability from the largest left half-disk inside RK4's stability
//!   region ([`RK4_HALF_DISK_RADIUS`], checked in the tests by a max-modulus argument) and a
//!   block-Gershgorin bound on the spectral radius of L_B; accuracy from the remainder of the
//!   Taylor series and a bound on ||L_B||_2 (see [`StepChoice::error_bound`] for what it guarantees).

use crate::error::{BearingError, Result};
use crate::formation::Formation;
use crate::kernels::euclidean_norm;
use nalgebra::DMatrix;
use rayon::prelude::*;
use std::time::{Duration, Instant};

/// Radius r of a half-disk {|z| <= r, Re z <= 0} that lies inside RK4's stability region
/// {|R(z)| <= 1}. The largest such radius is about 2.6157 (computed in the tests); 2.5 leaves a
/// margin of 4% against rounding in the spectral bound.
pub const RK4_HALF_DISK_RADIUS: f64 = 2.5;

/// Default relative accuracy of a simulation with `dt = None`: ||p_N - p(t_end)|| <= rtol ||p0||.
pub const DEFAULT_SIM_RTOL: f64 = 1e-6;

/// Below this many scalar edge operations per apply, threads cost more than they save.
const PARALLEL_WORK: usize = 16_384;

/// The bearing Laplacian L_B of a target formation, as an operator (no matrix is formed).
#[derive(Debug, Clone)]
pub struct BearingOperator {
    n: usize,
    d: usize,
    /// Out-edges of agent i are `offsets[i]..offsets[i + 1]` in `heads` / `bearings`.
    offsets: Vec<usize>,
    heads: Vec<usize>,
    /// Unit bearings g*_ij row-major, in the same order as `heads`.
    bearings: Vec<f64>,
}

/// Bounds on L_B from its d x d blocks (block Gershgorin / Feingold–Varga): every eigenvalue
/// lambda satisfies |lambda - mu| <= deg_i for some agent i and some eigenvalue mu of the PSD
/// diagonal block D_i = sum_j P_ij, hence |lambda| <= ||D_i||_2 + deg_i. The same holds for the
/// block columns with in-degrees (L_B^T has the same spectrum).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaplacianBounds {
    /// max_i (||D_i||_2 + out-degree_i): bounds rho(L_B) and ||L_B||_1-like block sums.
    pub row_bound: f64,
    /// max_j (||D_j||_2 + in-degree_j).
    pub column_bound: f64,
    /// min(row_bound, column_bound) >= spectral radius of L_B.
    pub spectral_radius_bound: f64,
    /// sqrt(row_bound * column_bound) >= ||L_B||_2 (Schur test on the block norms).
    pub norm_bound: f64,
}

impl BearingOperator {
    pub fn new(f: &Formation) -> Self {
        let (n, d) = (f.n(), f.d());
        let mut offsets = Vec::with_capacity(n + 1);
        offsets.push(0);
        let mut heads = Vec::with_capacity(f.m());
        let mut bearings = Vec::with_capacity(f.m() * d);
        for i in 0..n {
            for &k in f.out_edges(i) {
                heads.push(f.edges()[k][1]);
                bearings.extend_from_slice(f.bearing(k));
            }
            offsets.push(heads.len());
        }
        BearingOperator {
            n,
            d,
            offsets,
            heads,
            bearings,
        }
    }

    pub fn n(&self) -> usize {
        self.n
    }
    pub fn d(&self) -> usize {
        self.d
    }
    pub fn m(&self) -> usize {
        self.heads.len()
    }

    fn parallel(&self) -> bool {
        (self.m() + self.n) * self.d >= PARALLEL_WORK
    }

    /// Writes `scale * (L_B y)_i` subtracted from `base_i` into `out_i` for agent i, and returns
    /// |(L_B y)_i|^2. With base = None, writes (L_B y)_i itself.
    #[inline]
    fn agent_row(&self, i: usize, y: &[f64], base: Option<(&[f64], f64)>, out: &mut [f64]) -> f64 {
        // Fixed-size copies for the common dimensions let the compiler unroll the d-loops.
        match self.d {
            2 => self.agent_row_fixed::<2>(i, y, base, out),
            3 => self.agent_row_fixed::<3>(i, y, base, out),
            _ => self.agent_row_dynamic(i, y, base, out),
        }
    }

    #[inline]
    fn agent_row_fixed<const D: usize>(
        &self,
        i: usize,
        y: &[f64],
        base: Option<(&[f64], f64)>,
        out: &mut [f64],
    ) -> f64 {
        let mut acc = [0.0f64; D];
        let yi: [f64; D] = y[i * D..(i + 1) * D].try_into().unwrap();
        for e in self.offsets[i]..self.offsets[i + 1] {
            let j = self.heads[e];
            let g = &self.bearings[e * D..(e + 1) * D];
            let yj = &y[j * D..(j + 1) * D];
            let mut diff = [0.0f64; D];
            let mut dot = 0.0;
            for a in 0..D {
                diff[a] = yi[a] - yj[a];
                dot += g[a] * diff[a];
            }
            for a in 0..D {
                acc[a] += diff[a] - g[a] * dot;
            }
        }
        let sq: f64 = acc.iter().map(|v| v * v).sum();
        match base {
            Some((x, c)) => {
                for a in 0..D {
                    out[a] = x[i * D + a] - c * acc[a];
                }
            }
            None => out.copy_from_slice(&acc),
        }
        sq
    }

    fn agent_row_dynamic(&self, i: usize, y: &[f64], base: Option<(&[f64], f64)>, out: &mut [f64]) -> f64 {
        let d = self.d;
        out.iter_mut().for_each(|v| *v = 0.0);
        let yi = &y[i * d..(i + 1) * d];
        for e in self.offsets[i]..self.offsets[i + 1] {
            let j = self.heads[e];
            let g = &self.bearings[e * d..(e + 1) * d];
            let yj = &y[j * d..(j + 1) * d];
            // P_g (y_i - y_j) = diff - g (g . diff)
            let mut dot = 0.0;
            for a in 0..d {
                dot += g[a] * (yi[a] - yj[a]);
            }
            for a in 0..d {
                out[a] += (yi[a] - yj[a]) - g[a] * dot;
            }
        }
        let sq: f64 = out.iter().map(|v| v * v).sum();
        if let Some((x, c)) = base {
            let xi = &x[i * d..(i + 1) * d];
            for a in 0..d {
                out[a] = xi[a] - c * out[a];
            }
        }
        sq
    }

    fn sweep(&self, y: &[f64], base: Option<(&[f64], f64)>, out: &mut [f64]) -> f64 {
        let d = self.d;
        if self.parallel() {
            out.par_chunks_mut(d)
                .enumerate()
                .with_min_len(256)
                .map(|(i, o)| self.agent_row(i, y, base, o))
                .sum()
        } else {
            out.chunks_mut(d)
                .enumerate()
                .map(|(i, o)| self.agent_row(i, y, base, o))
                .sum()
        }
    }

    /// out = L_B x. Returns ||L_B x||_2^2.
    pub fn apply(&self, x: &[f64], out: &mut [f64]) -> f64 {
        debug_assert_eq!(x.len(), self.n * self.d);
        self.sweep(x, None, out)
    }

    /// out = x - c L_B y (one Horner stage). Returns ||L_B y||_2^2.
    pub fn stage(&self, x: &[f64], y: &[f64], c: f64, out: &mut [f64]) -> f64 {
        self.sweep(y, Some((x, c)), out)
    }

    /// First Horner stage ya = x - (h/4) L_B x; returns ||L_B x||_2, the control norm ||pdot||
    /// at x, free of charge. x is untouched, so a caller may stop here.
    pub fn rk4_first_stage(&self, h: f64, x: &[f64], ya: &mut [f64]) -> f64 {
        self.stage(x, x, h / 4.0, ya).sqrt()
    }

    /// Remaining Horner stages after [`Self::rk4_first_stage`]: x <- R(-h L_B) x.
    pub fn rk4_finish_step(&self, h: f64, x: &mut Vec<f64>, ya: &mut [f64], yb: &mut Vec<f64>) {
        self.stage(x, ya, h / 3.0, yb);
        self.stage(x, yb, h / 2.0, ya);
        self.stage(x, ya, h, yb);
        std::mem::swap(x, yb);
    }

    /// One RK4 step x <- R(-h L_B) x, R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24, in Horner form with
    /// work vectors `ya`, `yb`. Returns ||L_B x|| at the start of the step.
    pub fn rk4_step(&self, h: f64, x: &mut Vec<f64>, ya: &mut [f64], yb: &mut Vec<f64>) -> f64 {
        let lx = self.rk4_first_stage(h, x, ya);
        self.rk4_finish_step(h, x, ya, yb);
        lx
    }

    /// The bearing error of Figs. 6(d)/7(d): sum over edges of |P_{g*_ij}(p_i - p_j)|.
    pub fn bearing_error(&self, p: &[f64]) -> f64 {
        let d = self.d;
        let agent = |i: usize| -> f64 {
            let mut tmp = [0.0f64; 16];
            let mut heap;
            let tmp: &mut [f64] = if d <= 16 {
                &mut tmp[..d]
            } else {
                heap = vec![0.0; d];
                &mut heap
            };
            let mut s = 0.0;
            for e in self.offsets[i]..self.offsets[i + 1] {
                let j = self.heads[e];
                let g = &self.bearings[e * d..(e + 1) * d];
                let dot: f64 = (0..d).map(|a| g[a] * (p[i * d + a] - p[j * d + a])).sum();
                for a in 0..d {
                    tmp[a] = (p[i * d + a] - p[j * d + a]) - g[a] * dot;
                }
                s += euclidean_norm(tmp);
            }
            s
        };
        if self.parallel() {
            (0..self.n).into_par_iter().with_min_len(256).map(agent).sum()
        } else {
            (0..self.n).map(agent).sum()
        }
    }

    /// Block-Gershgorin bounds on the spectrum and norm of L_B (see [`LaplacianBounds`]).
    pub fn bounds(&self) -> LaplacianBounds {
        let (n, d) = (self.n, self.d);
        let mut block_norm = vec![0.0f64; n];
        let mut in_degree = vec![0usize; n];
        for &j in &self.heads {
            in_degree[j] += 1;
        }
        for (i, norm_i) in block_norm.iter_mut().enumerate() {
            let deg = self.offsets[i + 1] - self.offsets[i];
            if deg == 0 {
                continue;
            }
            // D_i = deg I - sum g g^T is symmetric PSD: its 2-norm is deg - lambda_min(G),
            // G = sum_j g_j g_j^T (Gram of the out-bearings).
            let mut gram = DMatrix::<f64>::zeros(d, d);
            for e in self.offsets[i]..self.offsets[i + 1] {
                let g = &self.bearings[e * d..(e + 1) * d];
                for a in 0..d {
                    for b in 0..d {
                        gram[(a, b)] += g[a] * g[b];
                    }
                }
            }
            let lambda_min = gram
                .symmetric_eigenvalues()
                .iter()
                .copied()
                .fold(f64::INFINITY, f64::min);
            // Rounding can push lambda_min a hair below 0; the norm can never exceed deg.
            let norm = (deg as f64 - lambda_min.max(0.0)).clamp(0.0, deg as f64);
            // A relative nudge keeps the bound a bound despite the O(eps) eigenvalue error.
            *norm_i = (norm * (1.0 + 1e-12) + 1e-15).min(deg as f64);
        }
        let row_bound = (0..n)
            .map(|i| block_norm[i] + (self.offsets[i + 1] - self.offsets[i]) as f64)
            .fold(0.0, f64::max);
        let column_bound = (0..n).map(|j| block_norm[j] + in_degree[j] as f64).fold(0.0, f64::max);
        LaplacianBounds {
            row_bound,
            column_bound,
            spectral_radius_bound: row_bound.min(column_bound),
            norm_bound: (row_bound * column_bound).sqrt(),
        }
    }
}

/// R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24, RK4's amplification factor, at z = re + i im; returns |R|.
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
    /// Largest step meeting `rtol` by the a-priori bound (infinite when L_B = 0).
    pub accuracy_dt: f64,
    pub rtol: f64,
    /// A-priori bound on ||p_N - p(t_end)|| / ||p0||: steps * rk4_remainder(dt * norm_bound).
    /// It follows from e_N = sum_k R^(N-1-k) (R - E) E^k p0 with E = exp(-dt L_B) and
    /// ||R - E|| <= rk4_remainder(dt ||L_B||), and is rigorous when ||R^j|| and ||E^k|| <= 1, which
    /// holds for undirected formations (symmetric PSD L_B with dt <= max_stable_dt). For directed
    /// formations it is an estimate: it may be exceeded by the transient growth factor
    /// sup_t ||exp(-t L_B)||.
    pub error_bound: f64,
    pub bounds: LaplacianBounds,
}

/// Chooses the RK4 step for a run of length `t_end` (see [`StepChoice`]). With `dt = Some(h)`,
/// h must be positive and at most `max_stable_dt` (else the error names the largest safe step);
/// the run then takes N = ceil(t_end / h) equal steps of t_end / N <= h, so it ends exactly at t_end.
pub fn choose_step(op: &BearingOperator, t_end: f64, dt: Option<f64>, rtol: f64) -> Result<StepChoice> {
    if !(t_end.is_finite() && t_end > 0.0) {
        return Err(BearingError::invalid(format!(
            "t_end must be finite and > 0; got {t_end}"
        )));
    }
    if !(rtol.is_finite() && rtol > 0.0 && rtol < 1.0) {
        return Err(BearingError::invalid(format!("rtol must be in (0, 1); got {rtol}")));
    }
    let bounds = op.bounds();
    let rho = bounds.spectral_radius_bound;
    let nu = bounds.norm_bound;
    let max_stable_dt = if rho > 0.0 {
        RK4_HALF_DISK_RADIUS / rho
    } else {
        f64::INFINITY
    };
    // Accuracy: the smallest N with N * remainder((t_end / N) nu) <= rtol. The left side
    // decreases in N, so bisect on N (in floating point, N up to 2^53).
    let accuracy_dt = if nu > 0.0 {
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
        None => accuracy_dt.min(max_stable_dt).min(t_end),
        Some(h) => {
            if !(h.is_finite() && h > 0.0) {
                return Err(BearingError::invalid(format!("dt must be finite and > 0; got {h}")));
            }
            if h > max_stable_dt {
                return Err(BearingError::invalid(format!(
                    "dt = {h} is too large for RK4 on this formation: the largest safe step is {max_stable_dt:.6e} \
                     (= {RK4_HALF_DISK_RADIUS} / {rho:.6e}, the stability half-disk radius over the \
                     Gershgorin bound on the spectral radius of L_B)"
                )));
            }
            h
        }
    };
    let steps_f = (t_end / requested * (1.0 - 1e-14)).ceil().max(1.0);
    if steps_f > 1e15 {
        return Err(BearingError::invalid(format!(
            "t_end / dt = {steps_f:.3e} steps is more than this integrator runs; use a larger dt or a shorter t_end"
        )));
    }
    let steps = steps_f as usize;
    let dt = t_end / steps as f64;
    let error_bound = steps as f64 * rk4_remainder(dt * nu);
    Ok(StepChoice {
        dt,
        steps,
        max_stable_dt,
        accuracy_dt,
        rtol,
        error_bound,
        bounds,
    })
}

/// What a simulation records, and when it stops.
#[derive(Debug, Clone, PartialEq)]
pub struct SimOptions {
    pub t_end: f64,
    pub dt: Option<f64>,
    pub rtol: f64,
    /// Record every k-th step (k >= 1); t = 0 and the last step are always recorded.
    pub record_every: usize,
    /// false: record only t, control_norm and bearing_error (memory O(records) instead of
    /// O(records * n * d)).
    pub record_positions: bool,
    /// Stop as soon as ||L_B p(t)|| <= this (checked every step).
    pub control_tol: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    EndTime,
    Converged,
    /// The state overflowed (possible only when L_B has eigenvalues with negative real part).
    Diverged,
}

impl StopReason {
    pub fn as_str(&self) -> &'static str {
        match self {
            StopReason::EndTime => "t_end",
            StopReason::Converged => "converged",
            StopReason::Diverged => "diverged",
        }
    }
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct Records {
    pub t: Vec<f64>,
    pub steps: Vec<usize>,
    /// (records, n, d) row-major, empty unless positions are recorded.
    pub positions: Vec<f64>,
    pub control_norm: Vec<f64>,
    pub bearing_error: Vec<f64>,
}

/// A resumable RK4 run: [`Simulator::advance`] integrates in chunks, so a caller can report
/// progress or stop between chunks; the records so far stay valid at every point.
#[derive(Debug, Clone)]
pub struct Simulator {
    op: BearingOperator,
    x: Vec<f64>,
    ya: Vec<f64>,
    yb: Vec<f64>,
    choice: StepChoice,
    options: SimOptions,
    step: usize,
    last_recorded: Option<usize>,
    stop: Option<StopReason>,
    records: Records,
}

impl Simulator {
    pub fn new(target: &Formation, p0: &[f64], options: SimOptions) -> Result<Self> {
        target.check_configuration(p0, "p0 (initial configuration)")?;
        if options.record_every == 0 {
            return Err(BearingError::invalid("record_every must be >= 1"));
        }
        if let Some(tol) = options.control_tol {
            if !(tol.is_finite() && tol >= 0.0) {
                return Err(BearingError::invalid(format!(
                    "control_tol must be finite and >= 0; got {tol}"
                )));
            }
        }
        let op = BearingOperator::new(target);
        let choice = choose_step(&op, options.t_end, options.dt, options.rtol)?;
        let len = p0.len();
        let mut sim = Simulator {
            op,
            x: p0.to_vec(),
            ya: vec![0.0; len],
            yb: vec![0.0; len],
            choice,
            options,
            step: 0,
            last_recorded: None,
            stop: None,
            records: Records::default(),
        };
        sim.record(None);
        Ok(sim)
    }

    pub fn choice(&self) -> &StepChoice {
        &self.choice
    }
    pub fn step(&self) -> usize {
        self.step
    }
    pub fn time(&self) -> f64 {
        self.time_of(self.step)
    }
    fn time_of(&self, step: usize) -> f64 {
        if step == self.choice.steps {
            self.options.t_end
        } else {
            step as f64 * self.choice.dt
        }
    }
    pub fn stop_reason(&self) -> Option<StopReason> {
        self.stop
    }
    pub fn finished(&self) -> bool {
        self.stop.is_some()
    }
    pub fn state(&self) -> &[f64] {
        &self.x
    }
    pub fn records(&self) -> &Records {
        &self.records
    }
    pub fn into_records(self) -> Records {
        self.records
    }
    pub fn operator(&self) -> &BearingOperator {
        &self.op
    }

    /// Records the current state (once per step index). `control_norm` may be passed when known.
    fn record(&mut self, control_norm: Option<f64>) {
        if self.last_recorded == Some(self.step) {
            return;
        }
        let cn = match control_norm {
            Some(c) => c,
            None => self.op.apply(&self.x, &mut self.ya).sqrt(),
        };
        self.records.t.push(self.time());
        self.records.steps.push(self.step);
        self.records.control_norm.push(cn);
        self.records.bearing_error.push(self.op.bearing_error(&self.x));
        if self.options.record_positions {
            self.records.positions.extend_from_slice(&self.x);
        }
        self.last_recorded = Some(self.step);
    }

    /// Makes sure the current state is the last record (for a run cut short from outside).
    pub fn record_current(&mut self) {
        self.record(None);
    }

    /// Integrates up to `max_steps` more steps, or until `budget` of wall time has passed
    /// (checked every 64 steps). Returns true when the run is finished.
    pub fn advance(&mut self, max_steps: usize, budget: Option<Duration>) -> bool {
        let start = Instant::now();
        let mut done = 0usize;
        while self.stop.is_none() && done < max_steps {
            if self.step >= self.choice.steps {
                self.stop = Some(StopReason::EndTime);
                self.record(None);
                break;
            }
            let h = self.choice.dt;
            let control_norm = self.op.rk4_first_stage(h, &self.x, &mut self.ya);
            if !control_norm.is_finite() {
                // Only reachable when L_B has eigenvalues with negative real part.
                self.stop = Some(StopReason::Diverged);
                break;
            }
            if let Some(tol) = self.options.control_tol {
                if control_norm <= tol {
                    self.stop = Some(StopReason::Converged);
                    self.record(Some(control_norm));
                    break;
                }
            }
            self.op.rk4_finish_step(h, &mut self.x, &mut self.ya, &mut self.yb);
            self.step += 1;
            done += 1;
            if self.step % self.options.record_every == 0 || self.step == self.choice.steps {
                self.record(None);
            }
            if self.step == self.choice.steps {
                self.stop = Some(StopReason::EndTime);
                break;
            }
            if done % 64 == 0 {
                if let Some(b) = budget {
                    if start.elapsed() >= b {
                        break;
                    }
                }
            }
        }
        self.stop.is_some()
    }

    /// Runs to the end, calling `progress(step, total_steps)` between chunks of `chunk` steps;
    /// `progress` returning false stops the run early (records so far kept).
    pub fn run(&mut self, chunk: usize, mut progress: impl FnMut(usize, usize) -> bool) -> Option<StopReason> {
        let chunk = chunk.max(1);
        while !self.advance(chunk, None) {
            if !progress(self.step, self.choice.steps) {
                self.record_current();
                return None;
            }
        }
        progress(self.step, self.choice.steps);
        self.stop
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::analysis::csr_to_dense;
    use crate::assembly::bearing_laplacian;
    use faer::Mat;

    /// Deterministic pseudo-random numbers in [-1, 1) (tests only; no rand dependency).
    pub(crate) struct Lcg(pub u64);
    impl Lcg {
        pub(crate) fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        }
    }

    pub(crate) fn square() -> Vec<f64> {
        vec![-1.0, 1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0]
    }
    pub(crate) fn fig4a() -> Formation {
        Formation::new(square(), 2, &[0, 3, 0, 1, 1, 2, 2, 3, 1, 3]).unwrap()
    }
    pub(crate) fn fig5a() -> Formation {
        Formation::new(square(), 2, &[0, 3, 1, 0, 1, 2, 2, 3, 1, 3]).unwrap()
    }

    /// Random formation: n agents in R^d, each ordered pair an edge with probability `density`
    /// (both directions when `undirected`).
    pub(crate) fn random_formation(rng: &mut Lcg, n: usize, d: usize, density: f64, undirected: bool) -> Formation {
        let p: Vec<f64> = (0..n * d).map(|_| 2.0 * rng.next()).collect();
        let mut edges = vec![];
        for i in 0..n {
            for j in 0..n {
                if i == j || (undirected && j < i) {
                    continue;
                }
                if (rng.next() + 1.0) / 2.0 < density {
                    edges.extend_from_slice(&[i as i64, j as i64]);
                }
            }
        }
        if undirected {
            Formation::new_undirected(p, d, &edges).unwrap()
        } else {
            Formation::new(p, d, &edges).unwrap()
        }
    }

    /// exp(a) by scaling and squaring with a degree-30 Taylor polynomial (tests only; accurate to
    /// ~1e-15 relative for the small matrices used here).
    pub(crate) fn expm(a: &Mat<f64>) -> Mat<f64> {
        let n = a.nrows();
        let norm1 = (0..n)
            .map(|c| (0..n).map(|r| a[(r, c)].abs()).sum::<f64>())
            .fold(0.0, f64::max);
        let mut s = 0;
        while norm1 / 2f64.powi(s) > 0.25 {
            s += 1;
        }
        let scaled = a * faer::Scale(1.0 / 2f64.powi(s));
        let mut result = Mat::<f64>::identity(n, n);
        let mut term = Mat::<f64>::identity(n, n);
        for k in 1..=30 {
            term = &term * &scaled * faer::Scale(1.0 / k as f64);
            result = &result + &term;
        }
        for _ in 0..s {
            result = &result * &result;
        }
        result
    }

    pub(crate) fn exact_solution(f: &Formation, p0: &[f64], t: f64) -> Vec<f64> {
        let l = csr_to_dense(&bearing_laplacian(f)).unwrap();
        let e = expm(&(&l * faer::Scale(-t)));
        let x = Mat::from_fn(p0.len(), 1, |r, _| p0[r]);
        let y = &e * &x;
        (0..p0.len()).map(|r| y[(r, 0)]).collect()
    }

    fn dist(a: &[f64], b: &[f64]) -> f64 {
        a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt()
    }
    fn norm(a: &[f64]) -> f64 {
        a.iter().map(|x| x * x).sum::<f64>().sqrt()
    }

    fn options(t_end: f64, dt: Option<f64>) -> SimOptions {
        SimOptions {
            t_end,
            dt,
            rtol: DEFAULT_SIM_RTOL,
            record_every: 1,
            record_positions: true,
            control_tol: None,
        }
    }

    pub(crate) fn run_to_end(f: &Formation, p0: &[f64], opts: SimOptions) -> Simulator {
        let mut sim = Simulator::new(f, p0, opts).unwrap();
        while !sim.advance(usize::MAX, None) {}
        sim
    }

    #[test]
    fn matrix_free_apply_matches_assembled_laplacian() {
        let mut rng = Lcg(7);
        for (n, d, undirected) in [(6, 2, false), (7, 3, true), (5, 4, false), (4, 17, false)] {
            let f = random_formation(&mut rng, n, d, 0.5, undirected);
            let op = BearingOperator::new(&f);
            let x: Vec<f64> = (0..n * d).map(|_| rng.next()).collect();
            let mut out = vec![0.0; n * d];
            let sq = op.apply(&x, &mut out);
            let expected = bearing_laplacian(&f).matvec(&x);
            assert!(dist(&out, &expected) < 1e-13 * (1.0 + norm(&expected)));
            assert!((sq.sqrt() - norm(&expected)).abs() < 1e-13 * (1.0 + norm(&expected)));
            // The bearing error agrees with the formation's own per-edge computation.
            let reference = f.projected_edge_errors(&x).unwrap();
            assert!((op.bearing_error(&x) - reference.iter().sum::<f64>()).abs() < 1e-12);
        }
    }

    #[test]
    fn parallel_and_serial_paths_agree() {
        // Large enough to cross PARALLEL_WORK: a ring with chords, n = 5000 in R^3.
        let n = 5000;
        let mut rng = Lcg(3);
        let p: Vec<f64> = (0..n * 3).map(|_| rng.next()).collect();
        let mut edges = vec![];
        for i in 0..n {
            for s in [1, 7] {
                edges.extend_from_slice(&[i as i64, ((i + s) % n) as i64]);
            }
        }
        let f = Formation::new(p, 3, &edges).unwrap();
        let op = BearingOperator::new(&f);
        assert!(op.parallel());
        let x: Vec<f64> = (0..n * 3).map(|_| rng.next()).collect();
        let mut par = vec![0.0; n * 3];
        op.apply(&x, &mut par);
        let mut serial = vec![0.0; n * 3];
        for (i, o) in serial.chunks_mut(3).enumerate() {
            op.agent_row(i, &x, None, o);
        }
        assert_eq!(
            par, serial,
            "each agent's row is computed by one thread: results are bitwise equal"
        );
    }

    #[test]
    fn fixed_size_and_dynamic_rows_agree() {
        let mut rng = Lcg(17);
        for d in [2, 3] {
            let f = random_formation(&mut rng, 7, d, 0.5, false);
            let op = BearingOperator::new(&f);
            let x: Vec<f64> = (0..7 * d).map(|_| rng.next()).collect();
            let y: Vec<f64> = (0..7 * d).map(|_| rng.next()).collect();
            for i in 0..7 {
                for base in [None, Some((&x[..], 0.3))] {
                    let (mut a, mut b) = (vec![0.0; d], vec![0.0; d]);
                    let sa = op.agent_row(i, &y, base, &mut a);
                    let sb = op.agent_row_dynamic(i, &y, base, &mut b);
                    assert!(dist(&a, &b) < 1e-15 && (sa - sb).abs() < 1e-15);
                }
            }
        }
    }

    #[test]
    fn horner_step_is_the_degree_4_taylor_polynomial() {
        // R(-hL) x = x - hLx + h^2/2 L^2 x - h^3/6 L^3 x + h^4/24 L^4 x, term by term.
        let f = fig5a();
        let op = BearingOperator::new(&f);
        let x0: Vec<f64> = vec![0.3, -1.2, 2.0, 0.7, -0.4, 1.1, 0.9, -2.2];
        let h = 0.17f64;
        let mut powers = vec![x0.clone()];
        for k in 0..4 {
            let mut out = vec![0.0; 8];
            op.apply(&powers[k], &mut out);
            powers.push(out);
        }
        let coef = [1.0, -h, h * h / 2.0, -h * h * h / 6.0, h.powi(4) / 24.0];
        let expected: Vec<f64> = (0..8).map(|r| (0..5).map(|k| coef[k] * powers[k][r]).sum()).collect();
        let (mut x, mut ya, mut yb) = (x0.clone(), vec![0.0; 8], vec![0.0; 8]);
        let lx = op.rk4_step(h, &mut x, &mut ya, &mut yb);
        assert!(dist(&x, &expected) < 1e-15 * 8.0);
        assert!((lx - norm(&powers[1])).abs() < 1e-15);
    }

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
                    let th = std::f64::consts::FRAC_PI_2 + k as f64 * std::f64::consts::PI / 20_000.0;
                    rk4_amplification(rad * th.cos(), rad * th.sin())
                })
                .fold(0.0, f64::max)
        };
        assert!(arc_max(2.61) <= 1.0 && arc_max(2.62) > 1.0);
    }

    #[test]
    fn gershgorin_bounds_hold_on_random_directed_formations() {
        let mut rng = Lcg(11);
        for trial in 0..30 {
            let (n, d) = (3 + trial % 6, 2 + trial % 3);
            let f = random_formation(&mut rng, n, d, 0.6, trial % 4 == 0);
            let b = BearingOperator::new(&f).bounds();
            let l = csr_to_dense(&bearing_laplacian(&f)).unwrap();
            let rho = l
                .eigenvalues()
                .unwrap()
                .iter()
                .map(|z| z.re.hypot(z.im))
                .fold(0.0, f64::max);
            let norm2 = l.singular_values().unwrap().first().copied().unwrap_or(0.0);
            assert!(rho <= b.spectral_radius_bound * (1.0 + 1e-12), "rho {rho} > {b:?}");
            assert!(norm2 <= b.norm_bound * (1.0 + 1e-12), "||L|| {norm2} > {b:?}");
            let max_out = (0..n).map(|i| f.out_degree(i)).max().unwrap() as f64;
            assert!(b.row_bound <= 2.0 * max_out);
        }
        // Fig. 4(a): agent 0 sees bearings e_x and -e_y: block P_x + P_y = I (norm 1, degree 2).
        // Agent 1 sees (0,-1) and (-1,-1)/sqrt2: Gram [[.5,.5],[.5,1.5]], lambda_min = 1 - 1/sqrt2,
        // block norm 1 + 1/sqrt2, row sum 3 + 1/sqrt2 - 1. Agent 3 has in-degree 3 and no block.
        let b = BearingOperator::new(&fig4a()).bounds();
        let r2 = std::f64::consts::FRAC_1_SQRT_2;
        assert!((b.row_bound - (2.0 + 1.0 + r2)).abs() < 1e-9, "{b:?}");
        assert!((b.column_bound - 3.0).abs() < 1e-9, "{b:?}");
        assert_eq!(b.spectral_radius_bound, b.column_bound);
    }

    #[test]
    fn rk4_converges_with_order_four_to_the_exact_solution() {
        let f = fig5a();
        let p0 = vec![0.3, -1.2, 2.0, 0.7, -0.4, 1.1, 0.9, -2.2];
        let t = 2.0;
        let exact = exact_solution(&f, &p0, t);
        let mut errors = vec![];
        for dt in [0.2, 0.1, 0.05, 0.025] {
            let sim = run_to_end(&f, &p0, options(t, Some(dt)));
            errors.push(dist(sim.state(), &exact));
        }
        for w in errors.windows(2) {
            let order = (w[0] / w[1]).log2();
            assert!((order - 4.0).abs() < 0.15, "observed order {order}, errors {errors:?}");
        }
    }

    #[test]
    fn default_step_meets_rtol_on_the_paper_examples_and_undirected_ones() {
        let p0 = vec![-1.6, 0.3, 0.4, 1.8, 1.9, -0.2, -0.3, -1.5];
        let undirected = Formation::new_undirected(square(), 2, &[0, 1, 1, 2, 2, 3, 3, 0, 0, 2]).unwrap();
        for f in [fig4a(), fig5a(), undirected] {
            for (t_end, rtol) in [(10.0, 1e-6), (30.0, 1e-9)] {
                let mut opts = options(t_end, None);
                opts.rtol = rtol;
                let sim = run_to_end(&f, &p0, opts);
                let c = sim.choice();
                assert!(c.dt <= c.max_stable_dt && c.error_bound <= rtol * (1.0 + 1e-9));
                let rel = dist(sim.state(), &exact_solution(&f, &p0, t_end)) / norm(&p0);
                assert!(rel <= rtol, "relative error {rel:e} > rtol {rtol:e} (dt {})", c.dt);
                assert_eq!(sim.stop_reason(), Some(StopReason::EndTime));
                assert_eq!(*sim.records().t.last().unwrap(), t_end);
            }
        }
    }

    #[test]
    fn too_large_dt_is_rejected_naming_the_safe_step() {
        let op = BearingOperator::new(&fig4a());
        let safe = choose_step(&op, 1.0, None, 1e-6).unwrap().max_stable_dt;
        assert!((safe - RK4_HALF_DISK_RADIUS / op.bounds().spectral_radius_bound).abs() < 1e-15);
        match choose_step(&op, 1.0, Some(safe * 1.01), 1e-6) {
            Err(BearingError::InvalidInput(m)) => assert!(m.contains(&format!("{safe:.6e}")), "{m}"),
            other => panic!("expected rejection, got {other:?}"),
        }
        assert!(choose_step(&op, 1.0, Some(safe), 1e-6).is_ok());
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(choose_step(&op, 1.0, Some(bad), 1e-6).is_err());
            assert!(choose_step(&op, bad, None, 1e-6).is_err());
        }
        assert!(choose_step(&op, 1.0, None, 0.0).is_err());
    }

    #[test]
    fn records_include_start_and_end_and_respect_decimation() {
        let f = fig4a();
        let p0 = square().iter().map(|v| v * 1.3 + 0.1).collect::<Vec<_>>();
        let mut opts = options(1.0, Some(0.03));
        opts.record_every = 7;
        let sim = run_to_end(&f, &p0, opts.clone());
        let steps = sim.choice().steps;
        assert_eq!(steps, 34);
        let rec = sim.records();
        assert_eq!(rec.steps, vec![0, 7, 14, 21, 28, 34]);
        assert_eq!(rec.t[0], 0.0);
        assert_eq!(*rec.t.last().unwrap(), 1.0);
        assert_eq!(rec.positions.len(), 6 * 8);
        assert_eq!(&rec.positions[..8], &p0[..]);
        assert_eq!(&rec.positions[40..], sim.state());
        // Metrics-only recording keeps the same times and values, no positions.
        opts.record_positions = false;
        let lean = run_to_end(&f, &p0, opts);
        assert!(lean.records().positions.is_empty());
        assert_eq!(lean.records().control_norm, rec.control_norm);
        assert_eq!(lean.records().bearing_error, rec.bearing_error);
        // The recorded metrics are the definitions evaluated at the recorded positions.
        let op = BearingOperator::new(&f);
        for (k, _) in rec.t.iter().enumerate() {
            let p = &rec.positions[k * 8..(k + 1) * 8];
            let mut lp = vec![0.0; 8];
            op.apply(p, &mut lp);
            assert!((rec.control_norm[k] - norm(&lp)).abs() < 1e-14);
            assert!((rec.bearing_error[k] - f.projected_edge_errors(p).unwrap().iter().sum::<f64>()).abs() < 1e-13);
        }
    }

    #[test]
    fn control_tolerance_stops_early_and_chunks_resume_exactly() {
        let f = fig4a();
        let p0 = vec![-1.6, 0.3, 0.4, 1.8, 1.9, -0.2, -0.3, -1.5];
        let mut opts = options(50.0, None);
        opts.control_tol = Some(1e-6);
        opts.record_every = 1000;
        let sim = run_to_end(&f, &p0, opts.clone());
        assert_eq!(sim.stop_reason(), Some(StopReason::Converged));
        assert!(sim.step() < sim.choice().steps);
        let cn = sim.records().control_norm.clone();
        assert!(*cn.last().unwrap() <= 1e-6);
        assert!(cn[..cn.len() - 1].iter().all(|&c| c > 1e-6));
        // Running in small chunks gives bitwise the same result as one go.
        let mut chunked = Simulator::new(&f, &p0, opts).unwrap();
        let mut calls = 0;
        chunked.run(37, |_, _| {
            calls += 1;
            true
        });
        assert!(calls > 10);
        assert_eq!(chunked.state(), sim.state());
        assert_eq!(chunked.records(), sim.records());
    }

    #[test]
    fn stopping_from_the_callback_keeps_the_current_state_recorded() {
        let f = fig4a();
        let mut opts = options(10.0, None);
        opts.record_every = 1_000_000;
        let mut sim = Simulator::new(&f, &square(), opts).unwrap();
        let stop = sim.run(100, |step, _| step < 300);
        assert_eq!(stop, None);
        assert_eq!(*sim.records().steps.last().unwrap(), 300);
        assert_eq!(sim.records().steps.len(), 2);
    }

    #[test]
    fn undirected_runs_keep_the_centroid_and_decrease_the_energy() {
        let mut rng = Lcg(5);
        for _ in 0..5 {
            let f = random_formation(&mut rng, 6, 3, 0.6, true);
            let p0: Vec<f64> = (0..18).map(|_| 3.0 * rng.next()).collect();
            let sim = run_to_end(&f, &p0, options(5.0, None));
            let centroid = |p: &[f64]| {
                (0..3)
                    .map(|a| (0..6).map(|i| p[i * 3 + a]).sum::<f64>() / 6.0)
                    .collect::<Vec<_>>()
            };
            assert!(dist(&centroid(sim.state()), &centroid(&p0)) < 1e-12);
            // p^T L_B p = (1/2) sum over directed edges |P(p_i - p_j)|^2 is nonincreasing.
            let rec = sim.records();
            let energy: Vec<f64> = (0..rec.t.len())
                .map(|k| {
                    f.projected_edge_errors(&rec.positions[k * 18..(k + 1) * 18])
                        .unwrap()
                        .iter()
                        .map(|e| e * e)
                        .sum()
                })
                .collect();
            assert!(energy.windows(2).all(|w| w[1] <= w[0] * (1.0 + 1e-12) + 1e-300));
        }
    }

    #[test]
    fn empty_edge_set_leaves_agents_in_place() {
        let f = Formation::new(square(), 2, &[]).unwrap();
        let sim = run_to_end(&f, &square(), options(3.0, None));
        assert_eq!(sim.choice().steps, 1);
        assert_eq!(sim.state(), &square()[..]);
        assert_eq!(sim.choice().error_bound, 0.0);
    }

    #[test]
    fn rejects_bad_options_and_shapes() {
        let f = fig4a();
        assert!(Simulator::new(&f, &[0.0; 6], options(1.0, None)).is_err());
        assert!(Simulator::new(&f, &[f64::NAN; 8], options(1.0, None)).is_err());
        let mut o = options(1.0, None);
        o.record_every = 0;
        assert!(Simulator::new(&f, &square(), o).is_err());
        let mut o = options(1.0, None);
        o.control_tol = Some(-1.0);
        assert!(Simulator::new(&f, &square(), o).is_err());
    }

    #[test]
    fn remainder_series_matches_direct_formula() {
        for x in [1e-3f64, 0.1, 0.5, 1.0, 2.5] {
            // Independent evaluation: terms summed from the smallest up, factorials as products.
            let expected: f64 = (5..40)
                .rev()
                .map(|k| x.powi(k) / (1..=k).map(|j| j as f64).product::<f64>())
                .sum();
            assert!((rk4_remainder(x) - expected).abs() <= 1e-14 * expected, "{x}");
            // And the closed form where it does not cancel.
            if x >= 1.0 {
                let direct = x.exp() - (1.0 + x + x * x / 2.0 + x.powi(3) / 6.0 + x.powi(4) / 24.0);
                assert!((rk4_remainder(x) - direct).abs() <= 1e-12 * direct);
            }
        }
        assert_eq!(rk4_remainder(0.0), 0.0);
    }
}
