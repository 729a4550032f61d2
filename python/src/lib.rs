//! Python bindings of delayrl: the Rust core behind the `delayrl` Python package.
//!
//! The package's Python layer (`python/delayrl/`) builds the Gymnasium classes on the
//! objects here; every delay semantic, planner and reference is the core crate's own, so
//! Python and the command line cannot drift apart.
//!
//! - [`env`]: delayrl's tasks behind the delay wrapper (`delayrl.make`).
//! - [`adapter`]: the same wrapper around any Python environment (`delayrl.wrappers`).
//! - [`vector`]: many delayed tasks stepped in Rust threads (`delayrl.vector`).
//! - [`agents`]: training and loading runs.
//! - [`planner`]: SMBS over Python callables.
//! - [`references`]: the exact belief and optimal policies of the tabular tasks.
//!
//! Every entry point runs inside [`guard`], so a Rust panic reaches Python as a
//! `RuntimeError`, never as a crash.

mod adapter;
mod agents;
mod convert;
mod env;
mod planner;
mod references;
mod vector;

use std::panic::{AssertUnwindSafe, catch_unwind};

use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;

/// Runs `f`, turning a panic into a `RuntimeError` that asks for a bug report.
pub(crate) fn guard<T>(f: impl FnOnce() -> PyResult<T>) -> PyResult<T> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(result) => result,
        Err(payload) => {
            let what = payload
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            Err(PyRuntimeError::new_err(format!("delayrl internal error (please report it): {what}")))
        }
    }
}

/// Takes an object's lock without blocking. A second thread that calls in while the first
/// is inside (perhaps in the user's Python code, with the GIL released) gets an error
/// instead of a deadlock; a lock poisoned by a caught panic says the object is unusable.
pub(crate) fn lock<T>(m: &std::sync::Mutex<T>) -> PyResult<std::sync::MutexGuard<'_, T>> {
    m.try_lock().map_err(|e| match e {
        std::sync::TryLockError::WouldBlock => PyRuntimeError::new_err(
            "this delayrl object is in use by another call (another thread, or a callback into it)",
        ),
        std::sync::TryLockError::Poisoned(_) => PyRuntimeError::new_err(
            "this delayrl object was left inconsistent by an earlier internal error; create a new one",
        ),
    })
}

/// A core error as Python's `ValueError`, with the command line's one-line message.
pub(crate) fn value_err(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(format!("{e}").replace('\n', " "))
}

/// An `anyhow`-style chain as one line, as the CLI prints it (`{e:#}`).
pub(crate) fn chain_err(e: delayrl::error::Error) -> PyErr {
    value_err(anyhow_like(&e))
}

fn anyhow_like(e: &delayrl::error::Error) -> String {
    let mut out = e.to_string();
    let mut source = std::error::Error::source(e);
    while let Some(s) = source {
        let text = s.to_string();
        if !out.contains(&text) {
            out.push_str(": ");
            out.push_str(&text);
        }
        source = s.source();
    }
    out
}

/// An environment error: stepping a finished episode is a `RuntimeError` (a call made at
/// the wrong time), everything else a `ValueError` (a bad argument).
pub(crate) fn env_err(e: delayrl::env::EnvError) -> PyErr {
    match e {
        delayrl::env::EnvError::NeedsReset => PyRuntimeError::new_err(e.to_string()),
        other => value_err(other),
    }
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("ATARI", cfg!(feature = "atari"))?;
    m.add_function(wrap_pyfunction!(_panic_for_tests, m)?)?;
    env::register(m)?;
    adapter::register(m)?;
    vector::register(m)?;
    agents::register(m)?;
    planner::register(m)?;
    references::register(m)?;
    Ok(())
}

/// Panics inside [`guard`]: the test that a Rust panic reaches Python as a `RuntimeError`.
#[pyfunction]
fn _panic_for_tests() -> PyResult<()> {
    guard(|| panic!("a deliberate panic"))
}
