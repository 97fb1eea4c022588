//! SIGINT and SIGTERM for `upres run` and `upres surface`.
//!
//! The first signal asks for a stop: the VDB reader processes (`crate::vdb::readers`) are
//! killed at once, and the frame loop stops at its next safe point (see [`check`]; the frame
//! in flight is abandoned unless all its outputs are written). A second signal exits at once:
//! every temporary file of the process is removed (an output under its final name is always
//! complete, see `upres::io::atomic`), the readers are killed and reaped, and the process
//! exits 130 (SIGINT) or 143 (SIGTERM).
//!
//! signal-hook's handler only wakes a thread (a self-pipe), which does the work outside
//! signal context.

use super::error::{CliError, Exit};
use super::formats::vdb::readers;
use signal_hook::consts::{SIGINT, SIGTERM};
use signal_hook::iterator::Signals;
use std::io::Write;
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};
use std::sync::Once;

/// The first stop signal the signal thread saw (0: none).
static STOP: AtomicI32 = AtomicI32::new(0);
/// Set by the handlers themselves, before the signal thread wakes: a VDB reader killed by the
/// same Ctrl-C (the terminal signals the whole process group) then reads as a stop, not as a
/// damaged file.
static GOT_INT: AtomicBool = AtomicBool::new(false);
static GOT_TERM: AtomicBool = AtomicBool::new(false);
static INSTALL: Once = Once::new();

/// The exit code of a stop by `sig`: 128 + the signal number (130 SIGINT, 143 SIGTERM).
pub(crate) fn exit_code(sig: i32) -> Exit {
    if sig == SIGINT {
        Exit::Interrupted
    } else {
        Exit::Terminated
    }
}

/// The signal's name.
pub(crate) fn name(sig: i32) -> &'static str {
    match sig {
        SIGINT => "SIGINT",
        SIGTERM => "SIGTERM",
        _ => "a signal",
    }
}

/// Writes to stderr at once, unbuffered.
fn eprint_now(msg: &str) {
    let _ = std::io::stderr().write_all(msg.as_bytes());
}

/// What the signal thread does for the `count`-th stop signal `sig`.
fn on_stop_signal(sig: i32, count: usize) {
    if count == 1 {
        let _ = STOP.compare_exchange(0, sig, Ordering::SeqCst, Ordering::SeqCst);
        let killed = readers::kill_all();
        log::debug!("{}: {killed} VDB reader(s) killed", name(sig));
        eprint_now(&format!(
            "\nupres: {} received: stopping at the next safe point (send it again to exit at \
             once)\n",
            name(sig)
        ));
    } else {
        let removed = upres::io::atomic::remove_all_temporaries();
        readers::kill_and_reap_for_exit();
        eprint_now(&format!(
            "\nupres: second {}: exiting at once ({removed} temporary file(s) removed; the \
             outputs under their final names are complete)\n",
            name(sig)
        ));
        // SAFETY: _exit(2) ends the process without running atexit handlers or destructors:
        // other threads may be inside OpenVDB or hold locks, and nothing is left to flush.
        unsafe { libc::_exit(exit_code(sig) as i32) };
    }
}

/// Installs the handling of SIGINT and SIGTERM (once per process): signal-hook's handler
/// wakes a thread, which does the work outside signal context.
pub(crate) fn install() {
    INSTALL.call_once(|| {
        let flags = [(SIGINT, &GOT_INT), (SIGTERM, &GOT_TERM)];
        let registered = flags
            .into_iter()
            .try_for_each(|(sig, f)| signal_hook::flag::register(sig, f).map(drop));
        let mut signals = match registered.and_then(|_| Signals::new([SIGINT, SIGTERM])) {
            Ok(s) => s,
            Err(e) => {
                log::warn!("cannot install the SIGINT/SIGTERM handlers: {e}");
                return;
            }
        };
        let spawned = std::thread::Builder::new()
            .name("upres-signals".into())
            .spawn(move || {
                for (k, sig) in signals.forever().enumerate() {
                    on_stop_signal(sig, k + 1);
                }
            });
        if let Err(e) = spawned {
            log::warn!("cannot start the signal thread ({e}): SIGINT/SIGTERM are not handled");
        }
    });
}

/// The signal that asked for a stop, if any.
pub(crate) fn stop_requested() -> Option<i32> {
    match STOP.load(Ordering::SeqCst) {
        0 if GOT_INT.load(Ordering::SeqCst) => Some(SIGINT),
        0 if GOT_TERM.load(Ordering::SeqCst) => Some(SIGTERM),
        0 => None,
        s => Some(s),
    }
}

/// A safe point: fails when a stop was asked for. The caller turns the error into the stop
/// report (see `run::stopped`); its text is never shown.
pub(crate) fn check() -> Result<(), CliError> {
    match stop_requested() {
        None => Ok(()),
        Some(s) => Err(CliError::new(
            exit_code(s),
            format!("stopped by {}", name(s)),
        )),
    }
}
