//! The crate's error type for everything above the environment core. Every variant names
//! the input at fault (a key, a file, a run) so the command line can print one line.

use crate::env::EnvError;
use crate::nn::NnError;

/// Anything that can go wrong in learning, planning, or their files. Every variant comes
/// from input (configs, checkpoints, actions, files), so none of them is a panic.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An environment rejected an action, state or parameter.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// A network operation or checkpoint failed.
    #[error(transparent)]
    Nn(#[from] NnError),
    /// A configuration value is invalid.
    #[error("{key}: {why}")]
    Config {
        /// The key or flag (`ddqn.learning_rate`, `--out`, …).
        key: String,
        /// What is wrong and what is allowed.
        why: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {err}")]
    Io {
        /// The file.
        path: String,
        /// The underlying error.
        err: std::io::Error,
    },
    /// A data file (JSON, CSV, TOML) does not parse or does not serialise.
    #[error("{path}: {why}")]
    Format {
        /// The file.
        path: String,
        /// The parser's message.
        why: String,
    },
    /// A figure could not be drawn.
    #[error("plot {path}: {why}")]
    Plot {
        /// The figure's path without extension.
        path: String,
        /// The backend's message.
        why: String,
    },
    /// A state, batch of paths or input has the wrong kind or shape for what receives it.
    #[error("{0}")]
    Mismatch(String),
    /// The emulator failed (feature `atari`).
    #[error("{0}")]
    Emulator(String),
    /// Runs of a sweep or experiment failed; the others finished.
    #[error("{} run(s) failed: {}", .failures.len(), .failures.join("; "))]
    RunsFailed {
        /// `id: error` of each failed run.
        failures: Vec<String>,
    },
    /// A learner produced a non-finite value: training stopped.
    #[error("{learner} diverged at step {step}: {quantity} is not finite; lower the learning rate or clip gradients")]
    Diverged {
        /// What diverged (`q`, `gaussian model`, …).
        learner: String,
        /// The agent step at which it was caught (0 when not known yet).
        step: usize,
        /// The non-finite quantity (`loss`, `weights`, …).
        quantity: String,
    },
    /// Another process holds the output directory.
    #[error("{dir} is in use by process {pid} (lock file {dir}/.lock); wait for it or choose another --out")]
    Locked {
        /// The directory.
        dir: String,
        /// The holder's process id, as it wrote it.
        pid: String,
    },
    /// A sweep run elsewhere (on Slurm) has runs that are not finished yet.
    #[error("{missing} of {total} runs are not finished in {dir}")]
    Incomplete {
        /// Runs without a finished result.
        missing: usize,
        /// Runs in the grid.
        total: usize,
        /// The sweep directory.
        dir: String,
    },
    /// Something an experiment needs is missing from its output directory.
    #[error("{what} is missing from {dir}")]
    Missing {
        /// What is missing.
        what: String,
        /// The directory.
        dir: String,
    },
}

impl Error {
    /// The process exit code for this error: 2 for bad input (flags, configs, checkpoints,
    /// files that do not parse — clap's convention for usage errors), 1 for a failure at
    /// run time (I/O, divergence, failed runs, the emulator, a held lock).
    pub fn exit_code(&self) -> u8 {
        match self {
            Error::Env(_)
            | Error::Config { .. }
            | Error::Format { .. }
            | Error::Mismatch(_)
            | Error::Missing { .. } => 2,
            Error::Nn(NnError::Checkpoint { .. } | NnError::Shape(_)) => 2,
            Error::Nn(NnError::Candle(_))
            | Error::Io { .. }
            | Error::Plot { .. }
            | Error::Emulator(_)
            | Error::RunsFailed { .. }
            | Error::Incomplete { .. }
            | Error::Diverged { .. }
            | Error::Locked { .. } => 1,
        }
    }

    /// The same error with the agent step filled in, where it records one.
    pub fn at_step(self, at: usize) -> Self {
        match self {
            Error::Diverged { learner, quantity, .. } => Error::Diverged { learner, step: at, quantity },
            e => e,
        }
    }
}

/// `Ok(())` when `value` is finite, else the divergence of `learner` in `quantity`.
pub fn check_finite(value: f64, learner: &str, quantity: &str) -> Result<()> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(Error::Diverged { learner: learner.into(), step: 0, quantity: quantity.into() })
    }
}

impl From<candle_core::Error> for Error {
    fn from(e: candle_core::Error) -> Self {
        Error::Nn(NnError::Candle(e))
    }
}

/// Shorthand for results with [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

/// A config error, `key: why`.
pub fn config_err(key: &str, why: impl std::fmt::Display) -> Error {
    Error::Config { key: key.to_string(), why: why.to_string() }
}

/// A data-file error, `path: why`.
pub fn format_err(path: &std::path::Path, why: impl std::fmt::Display) -> Error {
    Error::Format { path: path.display().to_string(), why: why.to_string().replace('\n', " ") }
}

/// A kind or shape mismatch, in words.
pub fn mismatch(why: impl std::fmt::Display) -> Error {
    Error::Mismatch(why.to_string())
}
