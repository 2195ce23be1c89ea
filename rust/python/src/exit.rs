//! Long calls at interpreter exit. When the main thread ends, CPython stops every daemon thread
//! that next takes the GIL by unwinding it (`pthread_exit`); a Rust frame on that stack (the
//! pyfunction's panic guard) cannot let that unwind pass, and the process aborts ("FATAL:
//! exception not rethrown"). So an `atexit` hook, which runs before that point, asks every long
//! call to stop and waits, the GIL released, until each has left Rust.

use crate::errors;
use pyo3::prelude::*;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

static STOPPING: AtomicBool = AtomicBool::new(false);
static ACTIVE: AtomicUsize = AtomicUsize::new(0);

/// How long the exit hook waits for the calls to stop [s]: one evaluation of a user's residual
/// function, or one epoch, should take less.
pub const EXIT_WAIT_S: f64 = 10.0;

fn stopping() -> bool {
    STOPPING.load(Ordering::SeqCst)
}

/// A call that can run long, counted while it lives when it runs outside the main thread (the
/// main thread runs the exit hook, so it is never inside such a call then). Create and drop it
/// with the GIL held, so the hook sees it gone only once the thread has left Rust.
pub struct LongCall {
    stop_at_exit: bool,
}

impl LongCall {
    /// Refused (`SystemExit`) in a thread other than the main one once the interpreter exits.
    pub fn start(py: Python<'_>) -> PyResult<Self> {
        let threading = py.import("threading")?;
        let main = threading.call_method0("main_thread")?.getattr("ident")?;
        let stop_at_exit = !main.eq(threading.call_method0("get_ident")?)?;
        let call = LongCall { stop_at_exit };
        if stop_at_exit {
            call.check()?;
            ACTIVE.fetch_add(1, Ordering::SeqCst);
        }
        Ok(call)
    }

    /// Whether to stop now: the interpreter is exiting and this call is in another thread.
    pub fn should_stop(&self) -> bool {
        self.stop_at_exit && stopping()
    }

    /// `Err(SystemExit)` when [`LongCall::should_stop`].
    pub fn check(&self) -> PyResult<()> {
        if self.should_stop() {
            Err(errors::shutting_down())
        } else {
            Ok(())
        }
    }
}

impl Drop for LongCall {
    fn drop(&mut self) {
        if self.stop_at_exit {
            ACTIVE.fetch_sub(1, Ordering::SeqCst);
        }
    }
}

/// The `atexit` hook: ask every long call to stop and wait up to `timeout` [s] for them to end
/// (Ctrl-C ends the wait).
#[pyfunction]
pub fn _stop_long_calls(py: Python<'_>, timeout: f64) -> PyResult<()> {
    STOPPING.store(true, Ordering::SeqCst);
    let deadline = Instant::now() + Duration::from_secs_f64(timeout.clamp(0.0, 3600.0));
    while ACTIVE.load(Ordering::SeqCst) > 0 && Instant::now() < deadline {
        py.detach(|| std::thread::sleep(Duration::from_millis(1)));
        py.check_signals()?;
    }
    Ok(())
}

/// Register the hook (at module import).
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(_stop_long_calls, m)?)?;
    let hook = m.getattr("_stop_long_calls")?;
    m.py().import("atexit")?.call_method1("register", (hook, EXIT_WAIT_S))?;
    Ok(())
}
