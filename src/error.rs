//! The crate's error type for everything above the environment core.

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
    /// A configuration value is invalid; the message names the key and the allowed range.
    #[error("{0}")]
    Config(String),
    /// A file could not be read or written.
    #[error("{path}: {err}")]
    Io {
        /// The file.
        path: String,
        /// The underlying error.
        err: std::io::Error,
    },
}

impl From<candle_core::Error> for Error {
    fn from(e: candle_core::Error) -> Self {
        Error::Nn(NnError::Candle(e))
    }
}

/// Shorthand for results with [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

/// A config error, `key = value: why`.
pub fn config_err(key: &str, why: impl std::fmt::Display) -> Error {
    Error::Config(format!("{key}: {why}"))
}
