//! A STREAM-style triad kernel (a = b + s c) to measure the machine's attainable memory
//! bandwidth in the same process as the benchmarks, so kernel timings can be compared with the
//! physical limit. Counts 24 bytes per element (STREAM's convention: two reads, one write).

use rayon::prelude::*;
use std::time::Instant;

/// Best-of-`repetitions` triad bandwidth in bytes per second over arrays of `len` doubles,
/// using the current rayon pool.
pub fn triad_bandwidth(len: usize, repetitions: usize) -> f64 {
    let b = vec![1.0f64; len];
    let c = vec![2.0f64; len];
    let mut a = vec![0.0f64; len];
    let chunk = 1 << 16;
    let mut best = f64::INFINITY;
    for rep in 0..repetitions.max(1) {
        let s = 3.0 + rep as f64;
        let start = Instant::now();
        a.par_chunks_mut(chunk)
            .zip(b.par_chunks(chunk))
            .zip(c.par_chunks(chunk))
            .for_each(|((a, b), c)| {
                for ((x, y), z) in a.iter_mut().zip(b).zip(c) {
                    *x = y + s * z;
                }
            });
        best = best.min(start.elapsed().as_secs_f64());
        std::hint::black_box(&a);
    }
    (24 * len) as f64 / best
}

#[cfg(test)]
mod tests {
    #[test]
    fn triad_reports_a_positive_finite_bandwidth() {
        let bw = super::triad_bandwidth(1 << 16, 3);
        assert!(bw.is_finite() && bw > 1e6, "{bw}");
    }
}
