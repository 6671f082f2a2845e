//! Rust micro-benchmarks of the hot kernels (divan):
//!
//!     cargo bench --no-default-features --bench kernels
//!     cargo bench --no-default-features --bench kernels -- laplacian   # filter by name
//!
//! Workloads are synthetic and deterministic: n points uniform in a cube of unit density and a
//! directed sensing graph with 4 out-edges per agent to nearby indices (sorted by tail, as
//! sensing lists usually arrive; `formation_new_shuffled` takes the counting-sort path).
//! Absolute times on the shared 2-core machine are noisy; compare runs taken back to back.

use bearingrs::assembly::{
    bearing_laplacian, bearing_laplacian_as, rigidity_matrix, rigidity_matrix_as,
};
use bearingrs::dynamics::BearingOperator;
use bearingrs::kernels::projection_into;
use bearingrs::Formation;
use divan::counter::ItemsCount;
use divan::{black_box, Bencher};

fn main() {
    divan::main();
}

const SIZES: [usize; 3] = [1_000, 10_000, 100_000];

/// Deterministic uniform numbers in [0, 1) (SplitMix64).
fn uniform(seed: u64, count: usize) -> Vec<f64> {
    let mut state = seed;
    (0..count)
        .map(|_| {
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            (z ^ (z >> 31)) as f64 / 2f64.powi(64)
        })
        .collect()
}

/// Positions (n, d) at unit density and 4 out-edges per agent (i -> i+1, i+2, i+5, i+11 mod n).
fn workload(n: usize, d: usize) -> (Vec<f64>, Vec<i64>) {
    let side = (n as f64).powf(1.0 / d as f64);
    let p = uniform(n as u64 * 31 + d as u64, n * d)
        .into_iter()
        .map(|v| v * side)
        .collect();
    let mut e = Vec::with_capacity(8 * n);
    for i in 0..n {
        for step in [1, 2, 5, 11] {
            e.extend_from_slice(&[i as i64, ((i + step) % n) as i64]);
        }
    }
    (p, e)
}

fn formation(n: usize, d: usize) -> Formation {
    let (p, e) = workload(n, d);
    Formation::new(p, d, &e).expect("valid workload")
}

/// P(e) = I - g g^T for a batch of 1024 edge vectors (d = 2, 3 take the fixed-size path, 5 the
/// generic one).
#[divan::bench(consts = [2, 3, 5])]
fn projection_into_batch<const D: usize>(bencher: Bencher) {
    const BATCH: usize = 1024;
    let e: Vec<f64> = uniform(7, BATCH * D).into_iter().map(|v| v - 0.5).collect();
    let mut out = vec![0.0; D * D];
    bencher.counter(ItemsCount::new(BATCH)).bench_local(|| {
        for v in e.chunks_exact(D) {
            projection_into(black_box(v), &mut out);
            black_box(&out);
        }
    });
}

/// Formation::new: every validation (finite positions, index range, self-loops, duplicates,
/// coincident endpoints) plus the edge lengths and the grouping by tail.
#[divan::bench(args = SIZES)]
fn formation_new(bencher: Bencher, n: usize) {
    let (p, e) = workload(n, 2);
    bencher
        .counter(ItemsCount::new(e.len() / 2))
        .with_inputs(|| p.clone())
        .bench_local_values(|p| Formation::new(p, 2, black_box(&e)).unwrap());
}

/// Formation::new with the edges in a scrambled order (counting-sort grouping).
#[divan::bench(args = SIZES)]
fn formation_new_shuffled(bencher: Bencher, n: usize) {
    let (p, e) = workload(n, 2);
    let m = e.len() / 2;
    let mut pairs: Vec<[i64; 2]> = e.chunks_exact(2).map(|c| [c[0], c[1]]).collect();
    // A fixed permutation: k -> k * a mod m with a coprime to m.
    let a = (1..)
        .map(|x| 7919 * x + 1)
        .find(|&a: &usize| gcd(a, m) == 1)
        .unwrap();
    pairs = (0..m).map(|k| pairs[(k * a) % m]).collect();
    let e: Vec<i64> = pairs.into_iter().flatten().collect();
    bencher
        .counter(ItemsCount::new(m))
        .with_inputs(|| p.clone())
        .bench_local_values(|p| Formation::new(p, 2, black_box(&e)).unwrap());
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

#[divan::bench(args = SIZES, consts = [2, 3])]
fn laplacian_usize<const D: usize>(bencher: Bencher, n: usize) {
    let f = formation(n, D);
    bencher
        .counter(ItemsCount::new(f.m()))
        .bench_local(|| bearing_laplacian(black_box(&f)));
}

/// L_B with i32 indices (what the Python layer hands to scipy).
#[divan::bench(args = SIZES, consts = [2, 3])]
fn laplacian_i32<const D: usize>(bencher: Bencher, n: usize) {
    let f = formation(n, D);
    bencher
        .counter(ItemsCount::new(f.m()))
        .bench_local(|| bearing_laplacian_as::<i32>(black_box(&f)).unwrap());
}

#[divan::bench(args = SIZES, consts = [2, 3])]
fn rigidity_usize<const D: usize>(bencher: Bencher, n: usize) {
    let f = formation(n, D);
    bencher
        .counter(ItemsCount::new(f.m()))
        .bench_local(|| rigidity_matrix(black_box(&f)));
}

#[divan::bench(args = SIZES, consts = [2, 3])]
fn rigidity_i32<const D: usize>(bencher: Bencher, n: usize) {
    let f = formation(n, D);
    bencher
        .counter(ItemsCount::new(f.m()))
        .bench_local(|| rigidity_matrix_as::<i32>(black_box(&f)).unwrap());
}

/// One classic RK4 step x <- R(-h L_B) x through the public matrix-free operator.
#[divan::bench(args = SIZES, consts = [2, 3])]
fn rk4_step<const D: usize>(bencher: Bencher, n: usize) {
    let f = formation(n, D);
    let op = BearingOperator::new(&f);
    let mut x: Vec<f64> = uniform(3, n * D);
    let mut ya = vec![0.0; n * D];
    let mut yb = vec![0.0; n * D];
    // Small enough to stay stable for any number of iterations (spectral radius <= 2 * 4 + 1).
    let h = 0.05;
    bencher
        .counter(ItemsCount::new(f.m()))
        .bench_local(|| op.rk4_step(h, &mut x, &mut ya, &mut yb));
}
