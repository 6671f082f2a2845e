//! Shared fixtures of the dynamics tests (and of `crate::final_value`'s).

use super::{SimOptions, Simulator};
use crate::analysis::csr_to_dense;
use crate::assembly::bearing_laplacian;
use crate::formation::Formation;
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
pub(crate) fn random_formation(
    rng: &mut Lcg,
    n: usize,
    d: usize,
    density: f64,
    undirected: bool,
) -> Formation {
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

/// A ring with chords (n agents in R^d, edges i -> i+1, i+7), large enough for the parallel
/// path and for reordering; positions random so the user's order has no locality.
pub(crate) fn ring_with_chords(rng: &mut Lcg, n: usize, d: usize) -> Formation {
    let p: Vec<f64> = (0..n * d).map(|_| rng.next()).collect();
    let mut edges = vec![];
    for i in 0..n {
        for s in [1, 7] {
            edges.extend_from_slice(&[i as i64, ((i + s) % n) as i64]);
        }
    }
    Formation::new(p, d, &edges).unwrap()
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

/// exp(-t L_B) p0.
pub(crate) fn exact_solution(f: &Formation, p0: &[f64], t: f64) -> Vec<f64> {
    let l = csr_to_dense(&bearing_laplacian(f)).unwrap();
    let e = expm(&(&l * faer::Scale(-t)));
    let x = Mat::from_fn(p0.len(), 1, |r, _| p0[r]);
    let y = &e * &x;
    (0..p0.len()).map(|r| y[(r, 0)]).collect()
}

pub(crate) fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}
pub(crate) fn norm(a: &[f64]) -> f64 {
    a.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// RK4 options recording every step (the old default, for the record tests).
pub(crate) fn options(t_end: f64, dt: Option<f64>) -> SimOptions {
    SimOptions {
        record_every: Some(1),
        ..SimOptions::rk4(t_end, dt)
    }
}

pub(crate) fn run_to_end(f: &Formation, p0: &[f64], opts: SimOptions) -> Simulator {
    let mut sim = Simulator::new(f, p0, opts).unwrap();
    while !sim.advance(usize::MAX, None).unwrap() {}
    sim
}
