//! Exit codes (sysexits) and the classification of errors into them.

use std::fmt::Display;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::Mutex;
use upres::io::IoError;
use upres::UpresError;

/// Process exit codes (a subset of BSD sysexits; 2 is clap's usage error).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub(crate) enum Exit {
    /// A parameter or argument value is invalid (EX_USAGE).
    Usage = 64,
    /// The input data is invalid (EX_DATAERR).
    DataErr = 65,
    /// An input is missing (EX_NOINPUT).
    NoInput = 66,
    /// A bug (EX_SOFTWARE).
    Software = 70,
    /// An output file cannot be created (EX_CANTCREAT).
    CantCreat = 73,
    /// Another I/O error (EX_IOERR).
    IoErr = 74,
    /// Stopped by SIGINT (128 + 2, as a shell reports it).
    Interrupted = 130,
    /// Stopped by SIGTERM (128 + 15).
    Terminated = 143,
}

/// An error with the exit code it maps to.
#[derive(Debug)]
pub(crate) struct CliError {
    /// The exit code.
    pub(crate) exit: Exit,
    /// The error chain (printed with `{:#}`).
    pub(crate) error: anyhow::Error,
}

impl CliError {
    /// The error chain joined with ": ", leaving out a cause whose text the message before
    /// it already ends with (an I/O error that quotes its OS error, then that OS error).
    pub(crate) fn message(&self) -> String {
        let mut out = String::new();
        for cause in self.error.chain() {
            let text = cause.to_string();
            if out.ends_with(&text) {
                continue;
            }
            if !out.is_empty() {
                out.push_str(": ");
            }
            out.push_str(&text);
        }
        out
    }

    /// An error with a message.
    pub(crate) fn new(exit: Exit, msg: impl Display) -> CliError {
        CliError {
            exit,
            error: anyhow::anyhow!("{msg}"),
        }
    }

    /// Adds context in front of the message (keeps the exit code).
    pub(crate) fn context(self, ctx: impl Display + Send + Sync + 'static) -> CliError {
        CliError {
            exit: self.exit,
            error: self.error.context(ctx),
        }
    }

    /// A bad parameter / argument value (64).
    pub(crate) fn usage(msg: impl Display) -> CliError {
        CliError::new(Exit::Usage, msg)
    }

    /// An I/O-layer error while reading inputs.
    pub(crate) fn read(e: IoError) -> CliError {
        let exit = match &e {
            IoError::Os { source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
                Exit::NoInput
            }
            IoError::Os { .. } => Exit::IoErr,
            IoError::InvalidPly { .. }
            | IoError::MissingProperty { .. }
            | IoError::InvalidData { .. } => Exit::DataErr,
            IoError::WouldOverwriteInput { .. }
            | IoError::InvalidPattern { .. }
            | IoError::InvalidFrameRange { .. } => Exit::Usage,
        };
        CliError {
            exit,
            error: e.into(),
        }
    }

    /// An I/O-layer error while writing outputs.
    pub(crate) fn write(e: IoError) -> CliError {
        use std::io::ErrorKind as K;
        let exit = match &e {
            IoError::Os { source, action, .. } => {
                if matches!(
                    source.kind(),
                    K::PermissionDenied | K::NotFound | K::ReadOnlyFilesystem | K::AlreadyExists
                ) || action.contains("create")
                    || action.contains("move")
                {
                    Exit::CantCreat
                } else {
                    Exit::IoErr
                }
            }
            // Data the engine produced that the format cannot hold (e.g. ids ≥ 2³²): a bug or
            // a limit of the tool, not of the user's input.
            IoError::InvalidData { .. } => Exit::Software,
            IoError::InvalidPly { .. } | IoError::MissingProperty { .. } => Exit::Software,
            IoError::WouldOverwriteInput { .. }
            | IoError::InvalidPattern { .. }
            | IoError::InvalidFrameRange { .. } => Exit::Usage,
        };
        CliError {
            exit,
            error: e.into(),
        }
    }

    /// An engine error.
    pub(crate) fn engine(e: UpresError) -> CliError {
        let exit = match &e {
            UpresError::Param(_) => Exit::Usage,
            UpresError::InvalidInput(_) => Exit::DataErr,
            UpresError::State(_) => Exit::DataErr,
            UpresError::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
                Exit::NoInput
            }
            UpresError::Io { .. } => Exit::IoErr,
        };
        CliError {
            exit,
            error: e.into(),
        }
    }
}

/// What the program is doing, for the message of an internal error (e.g. "frame 3 (p.3.ply)").
static DOING: Mutex<String> = Mutex::new(String::new());
/// The message and location of the last panic, recorded by the panic hook.
static PANIC: Mutex<Option<String>> = Mutex::new(None);

/// Records what is being done (shown if a panic happens).
pub(crate) fn set_doing(s: impl Into<String>) {
    if let Ok(mut d) = DOING.lock() {
        *d = s.into();
    }
}

/// Runs `f`, turning a panic into an internal error (exit 70) instead of a crash.
pub(crate) fn catch_internal<F: FnOnce() -> Result<(), CliError>>(f: F) -> Result<(), CliError> {
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(|info| {
        let msg = if let Some(s) = info.payload().downcast_ref::<&str>() {
            s.to_string()
        } else if let Some(s) = info.payload().downcast_ref::<String>() {
            s.clone()
        } else {
            "unknown panic".to_string()
        };
        let loc = info
            .location()
            .map(|l| format!(" at {}:{}", l.file(), l.line()))
            .unwrap_or_default();
        if let Ok(mut p) = PANIC.lock() {
            // Keep the first panic: later ones are usually consequences.
            if p.is_none() {
                *p = Some(format!("{msg}{loc}"));
            }
        }
    }));
    let r = catch_unwind(AssertUnwindSafe(f));
    std::panic::set_hook(previous);
    match r {
        Ok(r) => r,
        Err(_) => {
            let msg = PANIC
                .lock()
                .ok()
                .and_then(|mut p| p.take())
                .unwrap_or_else(|| "unknown panic".into());
            let doing = DOING.lock().map(|d| d.clone()).unwrap_or_default();
            let place = if doing.is_empty() {
                String::new()
            } else {
                format!(" while processing {doing}")
            };
            Err(CliError::new(
                Exit::Software,
                format!("internal error{place}: {msg}"),
            ))
        }
    }
}

/// An I/O-layer error inside an atomic write is a write error ([`CliError::write`]).
impl From<IoError> for CliError {
    fn from(e: IoError) -> Self {
        CliError::write(e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn panics_become_internal_errors() {
        set_doing("frame 7 (x.ply)");
        let e = catch_internal(|| panic!("boom")).unwrap_err();
        assert_eq!(e.exit, Exit::Software);
        let m = format!("{:#}", e.error);
        assert!(m.contains("boom") && m.contains("frame 7"), "{m}");
        set_doing("");
        assert!(catch_internal(|| Ok(())).is_ok());
    }

    #[test]
    fn an_os_error_is_printed_once() {
        let nf = IoError::Os {
            path: "a.ply".into(),
            action: "open the PLY file",
            source: std::io::Error::from_raw_os_error(2),
        };
        let m = CliError::read(nf).context("frame 3").message();
        assert_eq!(m.matches("os error 2").count(), 1, "{m}");
        assert!(
            m.starts_with("frame 3: a.ply: cannot open the PLY file: "),
            "{m}"
        );
    }

    #[test]
    fn io_errors_are_classified() {
        let nf = IoError::Os {
            path: "a".into(),
            action: "open file for reading",
            source: std::io::Error::from(std::io::ErrorKind::NotFound),
        };
        assert_eq!(CliError::read(nf).exit, Exit::NoInput);
        let bad = IoError::InvalidPly {
            path: "a".into(),
            message: "x".into(),
        };
        assert_eq!(CliError::read(bad).exit, Exit::DataErr);
        let denied = IoError::Os {
            path: "a".into(),
            action: "create a temporary output file",
            source: std::io::Error::from(std::io::ErrorKind::PermissionDenied),
        };
        assert_eq!(CliError::write(denied).exit, Exit::CantCreat);
        let full = IoError::Os {
            path: "a".into(),
            action: "write the temporary output file",
            source: std::io::Error::other("disk full"),
        };
        assert_eq!(CliError::write(full).exit, Exit::IoErr);
        assert_eq!(
            CliError::engine(UpresError::InvalidInput("x".into())).exit,
            Exit::DataErr
        );
    }
}
