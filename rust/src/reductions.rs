//! Parallel floating-point sums whose value depends on neither the thread count nor the timing.
//!
//! rayon's `sum()` adds the pieces of an adaptive split tree, and the tree follows work
//! stealing, so two runs on the same input can differ in the last bits. Where those bits feed a
//! decision (a Lanczos estimate of sigma_max sets every shift of a rank decision; CG steps stop
//! on residual norms), the evidence would change from run to run. Here the input is cut into
//! fixed chunks, the chunks are summed in parallel and their partial sums added in chunk order.

use rayon::prelude::*;

/// Entries per chunk. Inputs of up to this length are summed left to right in one piece,
/// exactly as a sequential loop does.
pub const CHUNK: usize = 1 << 14;

/// sum_k f(k, items[k]) over fixed chunks of `items` (see the module docs).
pub fn sum_in_chunks<T: Sync>(items: &[T], f: impl Fn(usize, &T) -> f64 + Sync) -> f64 {
    if items.len() <= CHUNK {
        return items.iter().enumerate().map(|(k, x)| f(k, x)).sum();
    }
    let partial: Vec<f64> = items
        .par_chunks(CHUNK)
        .enumerate()
        .map(|(c, part)| {
            part.iter()
                .enumerate()
                .map(|(k, x)| f(c * CHUNK + k, x))
                .sum::<f64>()
        })
        .collect();
    partial.iter().sum()
}

/// a . b over fixed chunks (see the module docs); `a` and `b` have the same length.
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    debug_assert_eq!(a.len(), b.len());
    sum_in_chunks(a, |k, x| x * b[k])
}

/// ||v||_2 = sqrt(v . v) over fixed chunks (no scaling: for vectors whose squares neither
/// overflow nor underflow, such as unit-scale iterates).
pub fn norm(v: &[f64]) -> f64 {
    dot(v, v).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Values over 30 orders of magnitude with both signs: every change of the summation order
    /// changes the last bits.
    fn spread(n: usize) -> Vec<f64> {
        let mut state = 0x2545_F491_4F6C_DD1Du64;
        (0..n)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                let mantissa = (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
                mantissa * 10f64.powi((state % 31) as i32 - 15)
            })
            .collect()
    }

    fn in_pool<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("a thread pool")
            .install(f)
    }

    #[test]
    fn sums_are_the_same_on_any_number_of_threads_and_in_every_run() {
        let (a, b) = (spread(1_000_003), spread(1_000_003));
        // The reference: the definition, sequentially.
        let reference: f64 = a
            .chunks(CHUNK)
            .zip(b.chunks(CHUNK))
            .map(|(x, y)| x.iter().zip(y).map(|(p, q)| p * q).sum::<f64>())
            .sum();
        for threads in [1, 2, 3, 4] {
            for _ in 0..20 {
                let got = in_pool(threads, || dot(&a, &b));
                assert_eq!(got.to_bits(), reference.to_bits(), "{threads} threads");
            }
        }
        // The same data summed in another order does differ: the check above can fail.
        let reversed: f64 = a.iter().zip(&b).rev().map(|(p, q)| p * q).sum();
        assert_ne!(reversed.to_bits(), reference.to_bits());
    }

    #[test]
    fn short_inputs_are_summed_left_to_right() {
        let v = spread(CHUNK);
        let sequential: f64 = v.iter().map(|x| x * x).sum();
        assert_eq!(norm(&v).to_bits(), sequential.sqrt().to_bits());
        assert_eq!(sum_in_chunks(&v, |k, x| k as f64 * x), {
            v.iter().enumerate().map(|(k, x)| k as f64 * x).sum::<f64>()
        });
        assert_eq!(dot(&[], &[]), 0.0);
    }
}
