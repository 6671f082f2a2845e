//! Caches filled on first use that a rayon worker may fill from inside a parallel loop.
//!
//! `OnceLock::get_or_init` blocks every other caller until the initializer returns. When the
//! initializer itself runs a parallel loop, the initializing worker, while it waits for that
//! loop's pieces, takes other queued jobs of the pool; one of those may call `get_or_init` on
//! the same cell: it then waits for itself, forever (seen: `Formation::bearings` first called
//! from the assembly's parallel loop over agents hung the sparse analysis with 3 threads).
//! [`get_or_compute`] computes outside the cell and stores the first value that finishes: a
//! nested or concurrent caller computes the (same) value again instead of waiting.

use std::sync::OnceLock;

/// The value of `cell`, computing it with `compute` when the cell is empty. `compute` must
/// return the same value whenever it is called (a pure function of the cell's owner): when two
/// computations race, the first stored wins and the other is dropped.
pub fn get_or_compute<T>(cell: &OnceLock<T>, compute: impl FnOnce() -> T) -> &T {
    if let Some(value) = cell.get() {
        return value;
    }
    let value = compute();
    let _ = cell.set(value);
    cell.get().expect("set above or by a racing caller")
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use rayon::prelude::*;
    use std::sync::mpsc;
    use std::time::Duration;

    /// Runs `work` on a pool of `threads` workers; panics when it has not finished in 20 s.
    pub(crate) fn finishes_in_a_pool(threads: usize, work: impl FnOnce() + Send + 'static) {
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(work);
            let _ = tx.send(());
        });
        assert!(
            rx.recv_timeout(Duration::from_secs(20)).is_ok(),
            "deadlock: the pool did not finish"
        );
    }

    #[test]
    fn a_parallel_initializer_called_from_a_parallel_loop_does_not_deadlock() {
        // The pattern that hung (see the module docs): a parallel initializer reached from the
        // items of a parallel loop. The hang needs a particular interleaving; with
        // `get_or_init` back in place these 100 trials did not hit it on a 2-core machine, so
        // this guards the contract (every item gets the one value, nothing waits), no more.
        let pause = || std::thread::sleep(Duration::from_micros(200));
        finishes_in_a_pool(4, move || {
            for trial in 0..100 {
                let cell: OnceLock<Vec<usize>> = OnceLock::new();
                let fill = || -> Vec<usize> {
                    (0..32usize)
                        .into_par_iter()
                        .with_max_len(1)
                        .map(|i| {
                            pause();
                            i
                        })
                        .collect()
                };
                let sums: Vec<usize> = (0..64)
                    .into_par_iter()
                    .with_max_len(1)
                    .map(|_| {
                        pause();
                        get_or_compute(&cell, fill).iter().sum()
                    })
                    .collect();
                assert!(sums.iter().all(|&s| s == 31 * 32 / 2), "trial {trial}");
            }
        });
    }

    #[test]
    fn the_first_value_is_kept() {
        let cell = OnceLock::new();
        assert_eq!(*get_or_compute(&cell, || 3), 3);
        assert_eq!(*get_or_compute(&cell, || 4), 3);
    }
}
