//! How every binding runs core work: on bearingrs' own, fork-safe thread pool, with the GIL
//! released, and (for the long calls) interruptible by Ctrl-C.
//!
//! Fork safety. A process forked while rayon's global pool exists has no worker threads in the
//! child, but the pool's state says they exist: the first parallel call in the child queues a job
//! nobody runs and hangs (multiprocessing's "fork" context). bearingrs therefore never uses the
//! global pool: [`pool`] returns a pool built for the current process id, rebuilding it when the
//! id changed (the child of a fork), and every core call of a binding runs inside it through
//! [`detach`] or [`run`]. faer's `Par::rayon` and its `spindle` scheduler use the *current*
//! rayon pool, so they run there too. The parent's pool is leaked in the child (its threads do
//! not exist there; dropping it could wait on them).
//!
//! Ctrl-C. [`run`] runs the work as a job of the pool under an interrupt token
//! (`crate::interrupt`); the calling thread keeps the GIL released and every
//! [`SIGNAL_POLL`] takes it for `check_signals` (Python runs its signal handlers only on the
//! main thread; elsewhere the call is a no-op). When a handler raises (KeyboardInterrupt), the
//! token is set, the work stops at its next checkpoint (`interrupt::check`), and the handler's
//! exception is raised. A long dense decomposition (one faer call, no checkpoint inside) runs
//! through `crate::offload`, which returns at once when the token is set and abandons the
//! decomposition to its own pool (see there for its cost).

use crate::interrupt::{with_interrupt, Flag};
use pyo3::prelude::*;
use rayon::{ThreadPool, ThreadPoolBuilder};
use std::sync::atomic::{AtomicPtr, Ordering};
use std::sync::{Condvar, Mutex};
use std::time::Duration;

/// How often the calling thread looks for a pending signal while `run` works.
pub(crate) const SIGNAL_POLL: Duration = Duration::from_millis(50);

struct PoolEntry {
    pid: u32,
    pool: ThreadPool,
}

static POOL: AtomicPtr<PoolEntry> = AtomicPtr::new(std::ptr::null_mut());

/// bearingrs' thread pool for this process (built on first use and again after a fork). Same
/// size as rayon's global default: `RAYON_NUM_THREADS`, else the available parallelism.
pub(crate) fn pool() -> &'static ThreadPool {
    let pid = std::process::id();
    let current = POOL.load(Ordering::Acquire);
    // SAFETY: entries are leaked, never freed, so every pointer ever stored stays valid.
    if let Some(entry) = unsafe { current.as_ref() } {
        if entry.pid == pid {
            return &entry.pool;
        }
    }
    let built = ThreadPoolBuilder::new()
        .thread_name(|i| format!("bearingrs-{i}"))
        .build()
        .or_else(|_| ThreadPoolBuilder::new().num_threads(1).build())
        .expect("bearingrs cannot start a worker thread");
    let fresh = Box::into_raw(Box::new(PoolEntry { pid, pool: built }));
    match POOL.compare_exchange(current, fresh, Ordering::AcqRel, Ordering::Acquire) {
        // The old entry (another process's pool, or null) is leaked on purpose.
        Ok(_) => unsafe { &(*fresh).pool },
        Err(winner) => {
            // Another thread of this process installed its pool first: use that one. Ours
            // has no jobs; leak it too rather than join its threads here.
            std::mem::forget(unsafe { Box::from_raw(fresh) });
            let winner = unsafe { &*winner };
            if winner.pid == pid {
                &winner.pool
            } else {
                pool()
            }
        }
    }
}

/// `py.detach(f)` on bearingrs' pool: for the short calls (well under a second).
pub(crate) fn detach<T, F>(py: Python<'_>, f: F) -> T
where
    F: FnOnce() -> T + Send,
    T: Send,
{
    py.detach(|| pool().install(f))
}

/// Signals `Done` when dropped (also when the work panics, so the poller never waits forever).
struct DoneGuard<'a>(&'a (Mutex<bool>, Condvar));

impl Drop for DoneGuard<'_> {
    fn drop(&mut self) {
        let (lock, cvar) = self.0;
        *lock.lock().unwrap_or_else(|e| e.into_inner()) = true;
        cvar.notify_all();
    }
}

/// Runs a long core call interruptibly: on bearingrs' pool, GIL released, its checkpoints
/// (`crate::interrupt::check`) failing once a signal handler raised on the calling thread; that
/// exception (normally KeyboardInterrupt) is then returned instead of the work's result. A
/// signal that arrives after the work's last checkpoint is still raised, when the work returns.
pub(crate) fn run<T, F>(py: Python<'_>, f: F) -> PyResult<T>
where
    F: FnOnce() -> T + Send,
    T: Send,
{
    if rayon::current_thread_index().is_some() {
        // Already on a pool worker (a Python callback of a running call, e.g. explore's
        // progress, calling bearingrs again): blocking this worker on a job queued behind it
        // could deadlock a small pool, so run inline; the outer call polls the signals.
        return Ok(py.detach(f));
    }
    let token = Flag::new();
    let done = (Mutex::new(false), Condvar::new());
    let mut out: Option<T> = None;
    let mut raised: Option<PyErr> = None;
    py.detach(|| {
        pool().in_place_scope(|scope| {
            let (token, done, out) = (&token, &done, &mut out);
            scope.spawn(move |_| {
                let _done = DoneGuard(done);
                *out = Some(with_interrupt(token, f));
            });
            let (lock, cvar) = done;
            let mut finished = lock.lock().unwrap_or_else(|e| e.into_inner());
            while !*finished {
                let (g, timeout) = cvar
                    .wait_timeout(finished, SIGNAL_POLL)
                    .unwrap_or_else(|e| e.into_inner());
                finished = g;
                if *finished || !timeout.timed_out() || raised.is_some() {
                    continue;
                }
                drop(finished);
                if let Err(e) = Python::attach(|py| py.check_signals()) {
                    raised = Some(e);
                    token.set();
                }
                finished = lock.lock().unwrap_or_else(|e| e.into_inner());
            }
        });
    });
    if raised.is_none() {
        // A signal between the last poll and the end of the work.
        py.check_signals()?;
    }
    match (raised, out) {
        (Some(e), _) => Err(e),
        (None, Some(v)) => Ok(v),
        (None, None) => unreachable!("the scope joins the job, or re-raises its panic"),
    }
}
