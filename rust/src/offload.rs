//! Interruptible dense decompositions: a faer SVD or eigen-decomposition is one call with no
//! checkpoint inside (minutes for the largest matrices the dense path accepts), so a Ctrl-C that
//! arrives during it used to wait for its end (measured: 442 s on a 450-agent dense analysis).
//!
//! [`run`] moves the decomposition's inputs (owned data) to a fresh rayon pool of the same size
//! as the current one and, on the calling thread, polls the interrupt token (`crate::interrupt`)
//! every [`POLL`]. When the token says stop, the caller returns `Err(Interrupted)` at once and
//! the decomposition is *abandoned*, not killed (a thread cannot be killed safely):
//!
//! - it keeps running on its own pool with the data it owns, until its next checkpoint (its work
//!   runs under a cancellation token, so the `interrupt::check` calls *between* its
//!   decompositions stop it) or, inside one faer call, until that call returns. The CPU cost of a
//!   Ctrl-C is therefore at most the rest of the decomposition that was running, on as many
//!   threads as the pool had; its memory (the copied matrix and faer's workspace) is freed when
//!   it ends. Every interrupted call leaves at most one such worker behind;
//! - nothing waits for it: bearingrs' own pool is free, so a later call runs at once (sharing the
//!   cores with the abandoned worker until it ends), and the abandoned pool is used by nobody
//!   else, so no later job can queue behind it;
//! - at process exit it is simply stopped with the process (it holds no Python object, no lock
//!   another thread needs and no file); a forked child does not inherit it (only the forking
//!   thread exists in the child, and nothing of bearingrs refers to the abandoned pool).
//!
//! Results are identical to an inline run: faer's `Par::rayon(0)` splits the work by the number
//! of threads of the current pool, and the fresh pool has exactly as many threads as the pool of
//! the caller. Below [`OFFLOAD_MIN_FLOPS`] (a few milliseconds of work), when no interrupt token
//! is installed (Rust callers, tests), or when no thread can be started, the work runs inline.
//!
//! ```
//! use bearingrs::interrupt::{with_interrupt, Flag};
//! use bearingrs::offload;
//! let m = faer::Mat::<f64>::from_fn(200, 200, |i, j| ((i * 7 + j * 3) % 11) as f64);
//! let inline = offload::dense(0.0, m.as_ref(), |a| Ok(a.singular_values().unwrap()))?;
//! let stop = Flag::new();
//! let offloaded = with_interrupt(&stop, || {
//!     offload::dense(1e12, m.as_ref(), |a| Ok(a.singular_values().unwrap()))
//! })?;
//! assert_eq!(inline, offloaded);
//! # Ok::<(), bearingrs::BearingError>(())
//! ```

use crate::error::{BearingError, Result};
use crate::interrupt::{self, Flag};
use faer::{Mat, MatRef};
use std::panic::{catch_unwind, resume_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{mpsc, Arc};
use std::time::Duration;

/// Decompositions predicted below this many multiply-adds run inline (about 5 ms in a release
/// build; starting the pool costs ~0.1 ms).
pub const OFFLOAD_MIN_FLOPS: f64 = 2e7;

/// How often the caller of an offloaded decomposition reads its interrupt token.
pub const POLL: Duration = Duration::from_millis(50);

/// Abandoned decompositions still running (for diagnostics and tests).
static ABANDONED: AtomicUsize = AtomicUsize::new(0);

/// How many interrupted decompositions are still running in the background.
pub fn abandoned_running() -> usize {
    ABANDONED.load(Ordering::Acquire)
}

/// Multiply-adds of an SVD with the full right basis of a rows x cols matrix (Golub-Kahan:
/// bidiagonalization plus the accumulation of the bases).
pub fn svd_flops(rows: usize, cols: usize) -> f64 {
    let (r, c) = (rows.max(cols) as f64, rows.min(cols) as f64);
    4.0 * r * c * c + 12.0 * c * c * c
}

/// Multiply-adds of the eigenvalues of a symmetric n x n matrix (tridiagonalization; x3 with
/// the eigenvectors).
pub fn symmetric_eigen_flops(n: usize, vectors: bool) -> f64 {
    let n = n as f64;
    if vectors {
        4.0 * n * n * n
    } else {
        1.4 * n * n * n
    }
}

/// Multiply-adds of a nonsymmetric n x n eigen-decomposition (Hessenberg QR; x2.5 with the
/// eigenvectors).
pub fn eigen_flops(n: usize, vectors: bool) -> f64 {
    let n = n as f64;
    if vectors {
        25.0 * n * n * n
    } else {
        10.0 * n * n * n
    }
}

/// Whether [`run`] would offload work of `flops` multiply-adds on this thread.
pub fn worth_offloading(flops: f64) -> bool {
    flops >= OFFLOAD_MIN_FLOPS && interrupt::active()
}

/// `work(input)`, interruptible within [`POLL`] by the current thread's interrupt token even
/// while `work` is inside one long call without checkpoints (module docs: what happens to the
/// abandoned work). `flops` predicts the cost; cheap work runs inline. A panic of `work` is
/// re-raised on the calling thread.
pub fn run<I, R, F>(flops: f64, input: I, work: F) -> Result<R>
where
    I: Send + 'static,
    R: Send + 'static,
    F: FnOnce(I) -> Result<R> + Send + 'static,
{
    if !worth_offloading(flops) {
        return work(input);
    }
    interrupt::check()?;
    let threads = rayon::current_num_threads();
    let Ok(pool) = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("bearingrs-offload-{i}"))
        .build()
    else {
        return work(input); // no thread can be started: no worse than before
    };
    let cancel = Arc::new(Flag::new());
    // 0 running, 1 finished, 2 abandoned by its caller.
    let state = Arc::new(AtomicUsize::new(0));
    let (tx, rx) = mpsc::sync_channel(1);
    {
        let (cancel, state) = (cancel.clone(), state.clone());
        // A spawned job keeps its pool's threads alive until it ends, after the pool handle
        // below is dropped; a panic must not reach rayon (which would abort): it is caught and
        // sent to the caller.
        pool.spawn(move || {
            let out = catch_unwind(AssertUnwindSafe(|| {
                interrupt::with_interrupt(&*cancel, || work(input))
            }));
            if state
                .compare_exchange(0, 1, Ordering::AcqRel, Ordering::Acquire)
                .is_err()
            {
                ABANDONED.fetch_sub(1, Ordering::AcqRel);
            }
            let _ = tx.send(out); // the caller may have left
        });
    }
    drop(pool);
    loop {
        match rx.recv_timeout(POLL) {
            Ok(Ok(result)) => return result,
            Ok(Err(panic)) => resume_unwind(panic),
            Err(mpsc::RecvTimeoutError::Timeout) => {
                if interrupt::interrupted() {
                    cancel.set();
                    if state
                        .compare_exchange(0, 2, Ordering::AcqRel, Ordering::Acquire)
                        .is_ok()
                    {
                        ABANDONED.fetch_add(1, Ordering::AcqRel);
                    }
                    return Err(BearingError::Interrupted);
                }
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                return Err(BearingError::numerical(
                    "an offloaded decomposition ended without a result",
                ))
            }
        }
    }
}

/// [`run`] on a matrix: copied only when the work is offloaded (`work` sees the same values
/// either way).
pub fn dense<R, F>(flops: f64, a: MatRef<'_, f64>, work: F) -> Result<R>
where
    R: Send + 'static,
    F: FnOnce(MatRef<'_, f64>) -> Result<R> + Send + 'static,
{
    if !worth_offloading(flops) {
        return work(a);
    }
    run(flops, a.to_owned(), move |m: Mat<f64>| work(m.as_ref()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::interrupt::{with_interrupt, Flag};
    use std::sync::atomic::AtomicBool;
    use std::time::Instant;

    #[test]
    fn runs_inline_without_a_token_or_below_the_threshold() {
        let here = std::thread::current().id();
        let r = run(1e15, (), move |_| Ok(std::thread::current().id() == here));
        assert!(r.unwrap());
        let stop = Flag::new();
        let r = with_interrupt(&stop, || {
            run(1.0, (), move |_| Ok(std::thread::current().id() == here))
        });
        assert!(r.unwrap());
        let r = with_interrupt(&stop, || {
            run(1e15, (), move |_| Ok(std::thread::current().id() == here))
        });
        assert!(!r.unwrap());
    }

    #[test]
    fn an_uninterruptible_call_is_abandoned_promptly_and_cancelled_at_its_next_checkpoint() {
        let stop = Arc::new(Flag::new());
        let setter = {
            let stop = stop.clone();
            std::thread::spawn(move || {
                std::thread::sleep(Duration::from_millis(100));
                stop.set();
            })
        };
        let finished = Arc::new(AtomicBool::new(false));
        let cancelled = Arc::new(AtomicBool::new(false));
        let t0 = Instant::now();
        let r = {
            let (finished, cancelled) = (finished.clone(), cancelled.clone());
            with_interrupt(&*stop, move || {
                run(1e15, 7u32, move |x| {
                    // One "faer call" of 1.5 s without checkpoints, then a checkpoint.
                    std::thread::sleep(Duration::from_millis(1500));
                    let checked = interrupt::check();
                    cancelled.store(checked.is_err(), Ordering::Release);
                    finished.store(true, Ordering::Release);
                    checked.map(|_| x)
                })
            })
        };
        let latency = t0.elapsed();
        setter.join().unwrap();
        assert!(matches!(r, Err(BearingError::Interrupted)));
        assert!(latency < Duration::from_millis(900), "{latency:?}");
        assert!(
            !finished.load(Ordering::Acquire),
            "returned before the work ended"
        );
        // Meanwhile another offloaded call is not blocked by the abandoned one.
        let fresh = Flag::new();
        let t1 = Instant::now();
        let other = with_interrupt(&fresh, || run(1e15, 2u32, |x| Ok(x * 21)));
        assert_eq!(other.unwrap(), 42);
        assert!(t1.elapsed() < Duration::from_millis(900));
        // The abandoned work ends and sees the cancellation at its checkpoint.
        let deadline = Instant::now() + Duration::from_secs(20);
        while !finished.load(Ordering::Acquire) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(20));
        }
        assert!(finished.load(Ordering::Acquire));
        assert!(cancelled.load(Ordering::Acquire));
    }

    #[test]
    fn errors_and_panics_of_the_work_reach_the_caller() {
        let stop = Flag::new();
        let e = with_interrupt(&stop, || {
            run(1e15, (), |_| -> Result<()> {
                Err(BearingError::numerical("no convergence"))
            })
        });
        assert!(format!("{}", e.unwrap_err()).contains("no convergence"));
        let p = catch_unwind(|| {
            with_interrupt(&stop, || {
                run(1e15, (), |_| -> Result<()> { panic!("boom") })
            })
        });
        assert!(p.is_err());
    }

    #[test]
    fn offloaded_decompositions_equal_inline_ones_bit_for_bit() {
        let m = Mat::<f64>::from_fn(300, 120, |i, j| ((i * 31 + j * 17) % 23) as f64 - 11.0);
        let svd = |a: MatRef<'_, f64>| -> Result<(Vec<f64>, Mat<f64>)> {
            let s = a.thin_svd().unwrap();
            Ok((
                s.S().column_vector().iter().copied().collect(),
                s.V().to_owned(),
            ))
        };
        let inline = dense(svd_flops(300, 120), m.as_ref(), svd).unwrap();
        let stop = Flag::new();
        let offloaded =
            with_interrupt(&stop, || dense(svd_flops(300, 120), m.as_ref(), svd)).unwrap();
        assert!(!worth_offloading(1e15) && svd_flops(300, 120) > OFFLOAD_MIN_FLOPS);
        assert_eq!(inline.0, offloaded.0);
        assert_eq!(inline.1, offloaded.1);
    }
}
