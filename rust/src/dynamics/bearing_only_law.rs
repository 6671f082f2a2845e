//! The bearing-only control law (Zhao & Zelazo, "Bearing rigidity and almost global bearing-only
//! formation stabilization", IEEE TAC 2016):
//!
//! u_i = -sum_{j in N_i} P_{g_ij(t)} g*_ij,   g_ij(t) = (p_j - p_i) / |p_j - p_i|,
//!
//! which needs measured bearings only (no distances or relative positions). It is nonlinear
//! ([`VectorField::as_linear`] is None) and undefined where two neighbours coincide.
//!
//! - Invariants (undirected targets): the pairwise terms cancel in sum_i u_i (P_{g_ij} = P_{g_ji},
//!   g*_ji = -g*_ij), so the centroid is invariant; (p_i - p_j)^T P_{g_ij} = 0 makes
//!   sum_i (p_i - c)^T u_i vanish, so the scale sum_i |p_i - c|^2 is invariant.
//! - Collisions: an edge whose current length is at most `collision_distance` makes the field
//!   undefined; the sweep then adds 0 for that edge and reports a [`FieldFault::Collision`]
//!   (the driver restores the state the step started from and stops with "collision"), so no
//!   NaN ever reaches a result.
//! - Jacobian bounds ([`FieldBounds`]): the derivative of e -> P_{e/|e|} g* has 2-norm exactly
//!   1/|e| (write g* = cos(th) g + sin(th) w, w a unit vector orthogonal to g: it maps w to
//!   (cos th w + sin th g)/|e|, vectors orthogonal to g and w to cos th v/|e|, and g to 0), so
//!   block Gershgorin over the rows gives rho(J) <= R = max_i 2 sum_{j in N_i} 1/|e_ij| and over
//!   the columns C = max_j (sum_{out} 1/|e_jk| + sum_{in} 1/|e_ij|); ||J||_2 <= sqrt(R C). The
//!   lengths are those of the initial state divided by [`BOUND_EDGE_MARGIN`]: the bounds hold
//!   along a run as long as no edge shrinks below half its initial length (RK4 with dt = None
//!   chooses its step from them once; Dormand–Prince adapts anyway).
//! - Measurement noise (optional): the measured bearing is normalize(g_ij + sigma xi), xi a
//!   standard normal vector drawn from a SplitMix64 stream keyed by (seed, the stage time's bits,
//!   the edge): a deterministic function of (seed, t, edge), so results do not depend on threads
//!   (and two stages at the same time see the same measurement). Fixed-step methods only.

use super::AgentOrdering;
use super::{BearingOperator, Collision, EdgeTerm, FieldBounds, FieldFault, Gather, VectorField};
use crate::error::{BearingError, Result};
use crate::formation::Formation;
use crate::rng::SplitMix64;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

/// The Jacobian bounds use the initial edge lengths divided by this margin.
pub const BOUND_EDGE_MARGIN: f64 = 2.0;

/// Default collision distance relative to the size of the initial formation (the RMS distance of
/// the agents from their centroid).
pub const DEFAULT_COLLISION_RTOL: f64 = 1e-9;

/// Multipliers that spread the noise keys (odd, from the golden ratio and a SplitMix constant).
const TIME_KEY: u64 = 0xD1B5_4A32_D192_ED03;
const EDGE_KEY: u64 = 0xABC9_8388_FB8F_AC03;

/// Seeded bearing measurement noise (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BearingNoise {
    pub sigma: f64,
    pub seed: u64,
}

impl BearingNoise {
    pub fn validate(&self) -> Result<()> {
        if !(self.sigma.is_finite() && self.sigma >= 0.0) {
            return Err(BearingError::parameter(format!(
                "bearing_noise must be finite and >= 0 (the standard deviation of the noise added to each unit \
                 bearing before it is renormalized); got {}",
                self.sigma
            )));
        }
        Ok(())
    }

    /// `out` = normalize(g + sigma xi) for edge `e` at time `t` (g is a unit vector).
    #[inline]
    pub fn perturb(&self, t: f64, e: usize, g: &mut [f64]) {
        let mut rng =
            SplitMix64::for_keys(self.seed, &[(t.to_bits(), TIME_KEY), (e as u64, EDGE_KEY)]);
        let mut sq = 0.0;
        let mut a = 0;
        while a < g.len() {
            // Box–Muller: two normals per pair of uniforms (u1 in (0, 1]).
            let u1 = 1.0 - rng.unit();
            let u2 = rng.unit();
            let r = (-2.0 * u1.ln()).sqrt();
            let th = std::f64::consts::TAU * u2;
            for z in [r * th.cos(), r * th.sin()] {
                if a < g.len() {
                    g[a] += self.sigma * z;
                    sq += g[a] * g[a];
                    a += 1;
                }
            }
        }
        let norm = sq.sqrt();
        if norm > 0.0 && norm.is_finite() {
            g.iter_mut().for_each(|v| *v /= norm);
        }
    }
}

/// f(t, p)_i = -sum_j P_{g_ij(t)} g*_ij (module docs).
#[derive(Debug)]
pub struct BearingOnlyLaw {
    op: BearingOperator,
    bounds: FieldBounds,
    collision_sq: f64,
    collision_distance: f64,
    noise: Option<BearingNoise>,
    faulted: AtomicBool,
    fault: Mutex<Option<FieldFault>>,
}

/// Euclidean norm of `value(k)` over `keys`, scaled by the largest magnitude first, so that
/// it neither overflows nor underflows for entries anywhere in the double range.
fn safe_norm<K: Clone>(keys: impl Iterator<Item = K> + Clone, value: impl Fn(K) -> f64) -> f64 {
    let m = keys.clone().fold(0.0f64, |m, k| m.max(value(k).abs()));
    if m == 0.0 || !m.is_finite() {
        return m;
    }
    m * keys.map(|k| (value(k) / m).powi(2)).sum::<f64>().sqrt()
}

impl BearingOnlyLaw {
    /// The law towards `target`, with the bounds (and the default collision distance) taken
    /// from the initial state `p0` (user order, validated by the caller's configuration check).
    pub fn new(
        target: &Formation,
        ordering: AgentOrdering,
        p0: &[f64],
        collision_distance: Option<f64>,
        noise: Option<BearingNoise>,
    ) -> Result<Self> {
        target.check_configuration(p0, "p0 (initial configuration)")?;
        if let Some(n) = &noise {
            n.validate()?;
        }
        let op = BearingOperator::with_ordering(target, ordering);
        let (n, d) = (op.n(), op.d());
        let collision_distance = match collision_distance {
            Some(c) if c.is_finite() && c >= 0.0 => c,
            Some(c) => {
                return Err(BearingError::parameter(format!(
                    "collision_distance must be finite and >= 0; got {c}"
                )))
            }
            None => {
                let mut centroid = vec![0.0; d];
                for i in 0..n {
                    for a in 0..d {
                        centroid[a] += p0[i * d + a] / n as f64;
                    }
                }
                // Scale-safe (no overflow of the squares beyond ~1e154, no underflow below
                // ~1e-154): the default distance and the messages are in the user's units.
                let rms = safe_norm(
                    (0..n).flat_map(|i| (0..d).map(move |a| (i, a))),
                    |(i, a)| p0[i * d + a] - centroid[a],
                ) / (n.max(1) as f64).sqrt();
                DEFAULT_COLLISION_RTOL
                    * if rms > 0.0 && rms.is_finite() {
                        rms
                    } else {
                        1.0
                    }
            }
        };
        let x = op.to_internal(p0);
        // Inverse edge lengths at p0, per tail (row sums) and per head (column sums).
        let mut out_sum = vec![0.0f64; n];
        let mut in_sum = vec![0.0f64; n];
        let mut short: Option<(usize, usize, f64)> = None;
        op.for_each_edge(|_, i, j, _| {
            let len = safe_norm(0..d, |a| x[j * d + a] - x[i * d + a]);
            if len <= collision_distance && short.is_none() {
                short = Some((i, j, len));
            }
            let inv = BOUND_EDGE_MARGIN / len.max(f64::MIN_POSITIVE);
            out_sum[i] += inv;
            in_sum[j] += inv;
        });
        if let Some((i, j, len)) = short {
            return Err(BearingError::invalid(format!(
                "p0 (initial configuration): neighbours {} and {} are {len:.3e} apart (collision distance \
                 {collision_distance:.3e}): the bearing-only law needs the bearing between them, which is undefined \
                 where they coincide",
                op.user_index(i),
                op.user_index(j)
            )));
        }
        let row = out_sum.iter().fold(0.0f64, |m, &v| m.max(2.0 * v));
        let col = (0..n).fold(0.0f64, |m, k| m.max(out_sum[k] + in_sum[k]));
        let bounds = FieldBounds {
            spectral_radius_bound: row.min(col),
            lipschitz_bound: (row * col).sqrt(),
            laplacian: None,
        };
        Ok(BearingOnlyLaw {
            op,
            bounds,
            collision_sq: collision_distance * collision_distance,
            collision_distance,
            noise: noise.filter(|n| n.sigma > 0.0),
            faulted: AtomicBool::new(false),
            fault: Mutex::new(None),
        })
    }

    pub fn operator(&self) -> &BearingOperator {
        &self.op
    }
    pub fn collision_distance(&self) -> f64 {
        self.collision_distance
    }
    pub fn noise(&self) -> Option<BearingNoise> {
        self.noise
    }

    #[cold]
    fn report_collision(&self, t: f64, i: usize, j: usize, distance: f64) {
        if !self.faulted.swap(true, Ordering::Relaxed) {
            if let Ok(mut slot) = self.fault.lock() {
                slot.get_or_insert(FieldFault::Collision(Collision {
                    agents: [self.op.user_index(i), self.op.user_index(j)],
                    distance,
                    t,
                }));
            }
        }
    }
}

/// The per-edge term -P_{g_ij} g*_ij at stage time t.
struct Term<'a> {
    law: &'a BearingOnlyLaw,
    t: f64,
}

impl EdgeTerm for Term<'_> {
    #[inline(always)]
    fn add_fixed<const D: usize>(
        &self,
        e: usize,
        i: usize,
        j: usize,
        yi: &[f64; D],
        yj: &[f64; D],
        gs: &[f64; D],
        acc: &mut [f64; D],
    ) {
        let mut g = [0.0f64; D];
        let mut sq = 0.0;
        for a in 0..D {
            g[a] = yj[a] - yi[a];
            sq += g[a] * g[a];
        }
        // NaN (a non-finite stage) counts as undefined too.
        if sq <= self.law.collision_sq || sq.is_nan() {
            self.law.report_collision(self.t, i, j, sq.sqrt());
            return;
        }
        let inv = 1.0 / sq.sqrt();
        for v in g.iter_mut() {
            *v *= inv;
        }
        if let Some(noise) = &self.law.noise {
            noise.perturb(self.t, e, &mut g);
        }
        let mut dot = 0.0;
        for a in 0..D {
            dot += g[a] * gs[a];
        }
        for a in 0..D {
            acc[a] -= gs[a] - g[a] * dot;
        }
    }

    fn add_dynamic(
        &self,
        e: usize,
        i: usize,
        j: usize,
        yi: &[f64],
        yj: &[f64],
        gs: &[f64],
        acc: &mut [f64],
    ) {
        let d = yi.len();
        let mut g: Vec<f64> = (0..d).map(|a| yj[a] - yi[a]).collect();
        let sq: f64 = g.iter().map(|v| v * v).sum();
        if sq <= self.law.collision_sq || sq.is_nan() {
            self.law.report_collision(self.t, i, j, sq.sqrt());
            return;
        }
        let inv = 1.0 / sq.sqrt();
        g.iter_mut().for_each(|v| *v *= inv);
        if let Some(noise) = &self.law.noise {
            noise.perturb(self.t, e, &mut g);
        }
        let dot: f64 = (0..d).map(|a| g[a] * gs[a]).sum();
        for a in 0..d {
            acc[a] -= gs[a] - g[a] * dot;
        }
    }
}

impl VectorField for BearingOnlyLaw {
    fn target(&self) -> &BearingOperator {
        &self.op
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
        self.op
            .sweep_terms(&Term { law: self, t }, input, out_a, out_b, epilogue)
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

    fn is_stochastic(&self) -> bool {
        self.noise.is_some()
    }

    fn step_from_linearization(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::test_support::{fig4a, random_formation, Lcg};
    use crate::dynamics::Plain;

    /// The field computed edge by edge in the user's numbering, straight from the definition.
    fn reference(f: &Formation, p: &[f64]) -> Vec<f64> {
        let d = f.d();
        let mut u = vec![0.0; p.len()];
        for (k, &[i, j]) in f.edges().iter().enumerate() {
            let e: Vec<f64> = (0..d).map(|a| p[j * d + a] - p[i * d + a]).collect();
            let len = e.iter().map(|v| v * v).sum::<f64>().sqrt();
            let g: Vec<f64> = e.iter().map(|v| v / len).collect();
            let gs = f.bearing(k);
            let dot: f64 = (0..d).map(|a| g[a] * gs[a]).sum();
            for a in 0..d {
                u[i * d + a] -= gs[a] - g[a] * dot;
            }
        }
        u
    }

    #[test]
    fn field_matches_the_definition_in_every_dimension_and_ordering() {
        let mut rng = Lcg(5);
        for (n, d, undirected) in [(6, 2, false), (7, 3, true), (5, 4, false), (600, 2, true)] {
            let f = random_formation(&mut rng, n, d, if n > 50 { 0.02 } else { 0.5 }, undirected);
            let p: Vec<f64> = (0..n * d).map(|_| 3.0 * rng.next()).collect();
            for ordering in [AgentOrdering::Identity, AgentOrdering::ReverseCuthillMcKee] {
                let law = BearingOnlyLaw::new(&f, ordering, &p, None, None).unwrap();
                let x = law.target().to_internal(&p);
                let mut out = vec![0.0; x.len()];
                let sq = law.eval(0.0, &x, &mut out);
                let got = law.target().to_user(&out);
                let want = reference(&f, &p);
                let err = got
                    .iter()
                    .zip(&want)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max);
                assert!(err < 1e-13, "{n} {d}: {err}");
                assert!((sq - want.iter().map(|v| v * v).sum::<f64>()).abs() < 1e-12 * (1.0 + sq));
                assert!(law.take_fault().is_none());
            }
        }
    }

    #[test]
    fn field_vanishes_at_the_target_and_keeps_centroid_and_scale_rates_zero() {
        let mut rng = Lcg(9);
        let f = random_formation(&mut rng, 8, 3, 0.6, true);
        let law =
            BearingOnlyLaw::new(&f, AgentOrdering::Identity, f.positions(), None, None).unwrap();
        let mut out = vec![0.0; 24];
        assert!(law.eval(0.0, f.positions(), &mut out) < 1e-28);
        let p: Vec<f64> = (0..24).map(|_| rng.next()).collect();
        law.eval(0.0, &p, &mut out);
        let mut c = [0.0; 3];
        for i in 0..8 {
            for a in 0..3 {
                c[a] += p[i * 3 + a] / 8.0;
            }
        }
        let (mut sum, mut scale_rate) = ([0.0; 3], 0.0);
        for i in 0..8 {
            for a in 0..3 {
                sum[a] += out[i * 3 + a];
                scale_rate += (p[i * 3 + a] - c[a]) * out[i * 3 + a];
            }
        }
        assert!(sum.iter().all(|v| v.abs() < 1e-13), "{sum:?}");
        assert!(scale_rate.abs() < 1e-13, "{scale_rate}");
    }

    #[test]
    fn coincident_neighbours_are_reported_not_nan() {
        let f = fig4a();
        let mut p = f.positions().to_vec();
        assert!(matches!(
            BearingOnlyLaw::new(
                &f,
                AgentOrdering::Identity,
                &{
                    let mut q = p.clone();
                    q[2] = q[0];
                    q[3] = q[1];
                    q
                },
                None,
                None
            ),
            Err(BearingError::InvalidInput(_))
        ));
        let law = BearingOnlyLaw::new(&f, AgentOrdering::Identity, &p, None, None).unwrap();
        p[6] = p[4];
        p[7] = p[5];
        let mut out = vec![0.0; 8];
        let sq = law.eval(1.5, &p, &mut out);
        assert!(sq.is_finite() && out.iter().all(|v| v.is_finite()));
        match law.take_fault() {
            Some(FieldFault::Collision(c)) => {
                assert_eq!(c.t, 1.5);
                let mut a = c.agents;
                a.sort();
                assert_eq!(a, [2, 3]);
                assert_eq!(c.distance, 0.0);
            }
            other => panic!("{other:?}"),
        }
        assert!(law.take_fault().is_none(), "taken once");
    }

    #[test]
    fn noise_is_a_deterministic_unit_perturbation() {
        let noise = BearingNoise {
            sigma: 0.1,
            seed: 3,
        };
        let mut g1 = [0.6, 0.8];
        let mut g2 = [0.6, 0.8];
        noise.perturb(0.25, 7, &mut g1);
        noise.perturb(0.25, 7, &mut g2);
        assert_eq!(g1, g2);
        assert!(((g1[0] * g1[0] + g1[1] * g1[1]).sqrt() - 1.0).abs() < 1e-15);
        assert!(g1 != [0.6, 0.8]);
        let mut g3 = [0.6, 0.8];
        noise.perturb(0.25, 8, &mut g3);
        assert!(g3 != g1);
        // The spread of the perturbation matches sigma (angle std ~ sigma for small sigma).
        let mut sum_sq = 0.0;
        let trials = 20_000;
        for e in 0..trials {
            let mut g = [1.0, 0.0];
            noise.perturb(1.0, e, &mut g);
            sum_sq += g[1].atan2(g[0]).powi(2);
        }
        let std = (sum_sq / trials as f64).sqrt();
        assert!((std - 0.1).abs() < 0.005, "{std}");
        assert!(BearingNoise {
            sigma: -1.0,
            seed: 0
        }
        .validate()
        .is_err());
        assert!(BearingNoise {
            sigma: f64::NAN,
            seed: 0
        }
        .validate()
        .is_err());
    }

    #[test]
    fn bounds_dominate_the_jacobian_spectral_radius() {
        // Finite-difference Jacobian at p0 (fig4a, perturbed): its spectral radius and norm are
        // below the reported bounds.
        let f = fig4a();
        let p: Vec<f64> = f
            .positions()
            .iter()
            .enumerate()
            .map(|(k, v)| v + 0.1 * (k as f64).sin())
            .collect();
        let law = BearingOnlyLaw::new(&f, AgentOrdering::Identity, &p, None, None).unwrap();
        let b = law.bounds();
        let n = p.len();
        let mut jac = nalgebra::DMatrix::<f64>::zeros(n, n);
        let (mut up, mut dn) = (vec![0.0; n], vec![0.0; n]);
        for c in 0..n {
            let mut q = p.clone();
            q[c] += 1e-6;
            law.eval(0.0, &q, &mut up);
            q[c] -= 2e-6;
            law.eval(0.0, &q, &mut dn);
            for r in 0..n {
                jac[(r, c)] = (up[r] - dn[r]) / 2e-6;
            }
        }
        let norm = jac.singular_values().max();
        let rho = jac
            .complex_eigenvalues()
            .iter()
            .map(|z| z.norm())
            .fold(0.0, f64::max);
        assert!(
            rho <= b.spectral_radius_bound && norm <= b.lipschitz_bound,
            "{rho} {norm} {b:?}"
        );
        // Without the margin the bound is still a bound at p0 (margin 2: at least half of it).
        assert!(norm <= b.lipschitz_bound / BOUND_EDGE_MARGIN * 1.000001);
        let _ = Plain(&p[..]);
    }
}
