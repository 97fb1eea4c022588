//! File input/output: PLY particle files, frame-sequence patterns, atomic writes and the
//! little-endian byte codec.
//!
//! Every fallible function in this module returns [`IoError`], whose messages always name the
//! file (or pattern / range string) involved and say what is wrong with it, so they can be shown
//! to an artist unchanged.

pub mod atomic;
// Public for the `upres` binary's VDB worker, not part of the documented API.
#[doc(hidden)]
pub mod bytes;
pub mod pattern;
pub mod ply;

use std::path::PathBuf;

/// Errors of the I/O layer.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// An operating-system level failure (open, read, write, rename, ...).
    #[error("{}: cannot {action}: {source}", path.display())]
    Os {
        /// The file or directory involved.
        path: PathBuf,
        /// What was being attempted, e.g. "open file for reading".
        action: &'static str,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },

    /// A file is not a valid PLY file (bad header, truncated payload, unparsable value, ...).
    #[error("{}: invalid PLY file: {message}", path.display())]
    InvalidPly {
        /// The offending file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },

    /// A PLY file lacks a property that is required.
    #[error("{}: element '{element}' has no property '{property}'{hint}", path.display())]
    MissingProperty {
        /// The offending file.
        path: PathBuf,
        /// The element that was searched ("vertex").
        element: String,
        /// The missing property.
        property: String,
        /// Extra context (starts with a separator, may be empty).
        hint: String,
    },

    /// Data handed to a writer cannot be represented in the output format.
    #[error("{}: cannot write: {message}", path.display())]
    InvalidData {
        /// The file that was to be written.
        path: PathBuf,
        /// What is wrong with the data.
        message: String,
    },

    /// An output path designates one of the input files.
    #[error(
        "{}: refusing to write: this output path is the input file {}",
        path.display(),
        input.display()
    )]
    WouldOverwriteInput {
        /// The requested output path.
        path: PathBuf,
        /// The input it coincides with.
        input: PathBuf,
    },

    /// A frame-sequence pattern is malformed.
    #[error("invalid frame pattern '{pattern}': {message}")]
    InvalidPattern {
        /// The pattern as given.
        pattern: String,
        /// What is wrong.
        message: String,
    },

    /// A frame range string is malformed.
    #[error("invalid frame range '{range}': {message}")]
    InvalidFrameRange {
        /// The range as given.
        range: String,
        /// What is wrong.
        message: String,
    },
}

impl IoError {
    /// Builds an [`IoError::Os`].
    pub fn os(path: impl Into<PathBuf>, action: &'static str, source: std::io::Error) -> Self {
        IoError::Os {
            path: path.into(),
            action,
            source,
        }
    }

    /// Builds an [`IoError::InvalidPly`].
    pub fn ply(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        IoError::InvalidPly {
            path: path.into(),
            message: message.into(),
        }
    }

    /// Builds an [`IoError::InvalidData`].
    pub fn data(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        IoError::InvalidData {
            path: path.into(),
            message: message.into(),
        }
    }
}
