//! Cooperative cancellation: the one seam through which a long computation of the core can be
//! stopped (Ctrl-C in Python, a deadline, a GUI's cancel button) without the core knowing who
//! asks.
//!
//! A caller runs a computation under a token with [`with_interrupt`]; long loops of the core call
//! [`check`] between chunks of work (every ~0.1 s of work or less), which returns
//! `Err(BearingError::Interrupted)` once the token says stop, and is a no-op (one thread-local
//! read) when no token is installed. The core never polls signals itself: the binding layer
//! (`python/guard.rs`) installs a token and, on the calling thread, polls
//! `Python::check_signals` while the work runs on the thread pool, then sets the token.
//!
//! The token is ambient (a thread-local of the thread that runs the computation) so that the long
//! loops need no new parameter. Rule for placing checkpoints: call [`check`] in the *sequential*
//! part of an algorithm (the thread that entered [`with_interrupt`]), not inside a rayon closure:
//! there it is a no-op on the other workers, and on a worker that stole the job from another
//! computation it would read that computation's token. The one exception is [`join`], which
//! runs both of its closures under the caller's token (two long tasks side by side, each with
//! its own checkpoints).
//!
//! ```
//! use bearingrs::interrupt::{check, with_interrupt, Flag};
//! let stop = Flag::new();
//! let r = with_interrupt(&stop, || -> bearingrs::Result<u32> {
//!     let mut s = 0;
//!     for i in 0..10 {
//!         check()?;
//!         if i == 3 {
//!             stop.set(); // in real use another thread sets it
//!         }
//!         s += i;
//!     }
//!     Ok(s)
//! });
//! assert!(matches!(r, Err(bearingrs::BearingError::Interrupted)));
//! assert!(check().is_ok()); // outside a token, checkpoints never fail
//! ```

use crate::error::{BearingError, Result};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, Ordering};

/// Something that can ask a computation to stop. Must be cheap: [`check`] calls it in loops.
pub trait Interrupt: Sync {
    fn interrupted(&self) -> bool;
}

/// A token that is never interrupted.
pub struct Never;

impl Interrupt for Never {
    fn interrupted(&self) -> bool {
        false
    }
}

/// A token set once from any thread (e.g. by the thread that polls Python's signals).
#[derive(Default)]
pub struct Flag(AtomicBool);

impl Flag {
    pub fn new() -> Self {
        Flag(AtomicBool::new(false))
    }
    pub fn set(&self) {
        self.0.store(true, Ordering::Release);
    }
}

impl Interrupt for Flag {
    fn interrupted(&self) -> bool {
        self.0.load(Ordering::Acquire)
    }
}

impl<F: Fn() -> bool + Sync> Interrupt for F {
    fn interrupted(&self) -> bool {
        self()
    }
}

thread_local! {
    // A lifetime-erased pointer to the token of the innermost `with_interrupt` on this thread.
    static CURRENT: Cell<Option<*const (dyn Interrupt + 'static)>> = const { Cell::new(None) };
}

/// Restores the previous token when `with_interrupt` returns or unwinds.
struct Restore(Option<*const (dyn Interrupt + 'static)>);

impl Drop for Restore {
    fn drop(&mut self) {
        CURRENT.with(|c| c.set(self.0));
    }
}

/// Runs `f` with `token` as the current thread's interrupt token (nested calls stack; the
/// previous token is restored afterwards, also on panic).
pub fn with_interrupt<R>(token: &dyn Interrupt, f: impl FnOnce() -> R) -> R {
    // SAFETY: the pointer is only dereferenced by `check` on this thread while `f` runs, i.e.
    // while `token` is borrowed; `Restore` removes it before the borrow ends.
    let erased: *const (dyn Interrupt + '_) = token;
    let erased = unsafe {
        std::mem::transmute::<*const (dyn Interrupt + '_), *const (dyn Interrupt + 'static)>(erased)
    };
    let _restore = Restore(CURRENT.with(|c| c.replace(Some(erased))));
    f()
}

/// The current thread's token, to be installed on another thread for the duration of a
/// closure that the current thread waits for ([`join`]).
#[derive(Clone, Copy)]
struct Carried(Option<*const (dyn Interrupt + 'static)>);

// SAFETY: the token itself is `Sync`; `join` only hands the pointer to closures that end before
// it returns, i.e. while the caller's `with_interrupt` (and so the token's borrow) still runs.
unsafe impl Send for Carried {}
unsafe impl Sync for Carried {}

impl Carried {
    fn run<R>(self, f: impl FnOnce() -> R) -> R {
        let _restore = Restore(CURRENT.with(|c| c.replace(self.0)));
        f()
    }
}

/// `rayon::join(a, b)` with both closures under the calling thread's token, whichever worker
/// runs them: `b` may be stolen by another worker, where a plain `rayon::join` would leave its
/// checkpoints deaf (no token) or reading the token of the computation that worker came from.
pub fn join<A, B, RA, RB>(a: A, b: B) -> (RA, RB)
where
    A: FnOnce() -> RA + Send,
    B: FnOnce() -> RB + Send,
    RA: Send,
    RB: Send,
{
    let token = Carried(CURRENT.with(|c| c.get()));
    rayon::join(move || token.run(a), move || token.run(b))
}

/// True when the current thread runs under a token (whether or not it asks to stop): work can
/// be interrupted here, so it is worth making long calls interruptible (`crate::offload`).
pub fn active() -> bool {
    CURRENT.with(|c| c.get().is_some())
}

/// True when the current thread runs under a token that asks to stop.
pub fn interrupted() -> bool {
    CURRENT.with(|c| match c.get() {
        // SAFETY: see `with_interrupt`.
        Some(p) => unsafe { (*p).interrupted() },
        None => false,
    })
}

/// The checkpoint: `Err(BearingError::Interrupted)` when the current token asks to stop.
#[inline]
pub fn check() -> Result<()> {
    if interrupted() {
        Err(BearingError::Interrupted)
    } else {
        Ok(())
    }
}

/// A checkpoint that also bounds how often the token is read: `every` calls per read (for the
/// innermost loops, where even a thread-local read per iteration shows up).
pub struct Every {
    every: u32,
    left: Cell<u32>,
}

impl Every {
    pub fn new(every: u32) -> Self {
        let every = every.max(1);
        Every {
            every,
            left: Cell::new(every),
        }
    }
    #[inline]
    pub fn check(&self) -> Result<()> {
        let left = self.left.get() - 1;
        if left == 0 {
            self.left.set(self.every);
            check()
        } else {
            self.left.set(left);
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nested_tokens_stack_and_restore() {
        let outer = Flag::new();
        let inner = Never;
        with_interrupt(&outer, || {
            outer.set();
            assert!(check().is_err());
            with_interrupt(&inner, || assert!(check().is_ok()));
            assert!(check().is_err());
        });
        assert!(check().is_ok());
    }

    #[test]
    fn restores_on_panic() {
        let t = Flag::new();
        t.set();
        let r = std::panic::catch_unwind(|| with_interrupt(&t, || panic!("boom")));
        assert!(r.is_err());
        assert!(check().is_ok());
    }

    #[test]
    fn join_runs_a_stolen_closure_under_the_callers_token() {
        use std::sync::atomic::AtomicBool;
        use std::time::{Duration, Instant};
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let stop = Flag::new();
        stop.set();
        let b_started = AtomicBool::new(false);
        let (a_thread, (b_thread, b_check)) = pool.install(|| {
            with_interrupt(&stop, || {
                join(
                    || {
                        // Hold the calling thread until the other worker has stolen `b`, so
                        // that `b` provably runs on another thread.
                        let deadline = Instant::now() + Duration::from_secs(20);
                        while !b_started.load(Ordering::Acquire) && Instant::now() < deadline {
                            std::thread::yield_now();
                        }
                        std::thread::current().id()
                    },
                    || {
                        b_started.store(true, Ordering::Release);
                        (std::thread::current().id(), check())
                    },
                )
            })
        });
        assert_ne!(
            a_thread, b_thread,
            "b was not stolen: the test proves nothing"
        );
        assert!(matches!(b_check, Err(BearingError::Interrupted)));
        // Neither worker keeps the token afterwards.
        let after = pool.broadcast(|_| check().is_ok());
        assert!(after.iter().all(|&ok| ok));
        // Without a token, join's closures see none either.
        let (x, y) = join(check, check);
        assert!(x.is_ok() && y.is_ok());
    }

    #[test]
    fn closures_and_every() {
        let calls = std::sync::atomic::AtomicUsize::new(0);
        let token = || calls.fetch_add(1, Ordering::Relaxed) >= 2;
        with_interrupt(&token, || {
            let e = Every::new(10);
            let mut failed_at = None;
            for i in 0..100 {
                if e.check().is_err() {
                    failed_at = Some(i);
                    break;
                }
            }
            // Reads at calls 10, 20, 30: the third read (i = 29) fails.
            assert_eq!(failed_at, Some(29));
        });
    }
}
