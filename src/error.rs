//! Errors of the engine.

use thiserror::Error;

/// Everything that can go wrong in the engine.
#[derive(Debug, Error)]
pub enum UpresError {
    /// A parameter is invalid.
    #[error(transparent)]
    Param(#[from] crate::params::ParamError),
    /// The input frame is unusable (message says what and where).
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// A state file could not be read or written, or is damaged.
    #[error("state: {0}")]
    State(String),
    /// An I/O error with context.
    #[error("{context}: {source}")]
    Io {
        /// What was being done, and on which file.
        context: String,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
}

/// Result alias.
pub type Result<T> = std::result::Result<T, UpresError>;
