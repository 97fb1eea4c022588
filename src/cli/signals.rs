//! SIGINT and SIGTERM for `upres run` and `upres surface`.
//!
//! The first signal asks for a stop: the VDB reader processes are killed at once, and the
//! frame loop stops at its next safe point (see [`check`]; the frame in flight is abandoned
//! unless all its outputs are written). A second signal exits at once: every temporary file
//! of the process is removed (an output under its final name is always complete, see
//! `upres::io::atomic`), the readers are killed, and the process exits 130 (SIGINT) or 143
//! (SIGTERM).
//!
//! signal-hook's handler only wakes a thread (a self-pipe), which does the work outside
//! signal context.

use super::error::{CliError, Exit};
use signal_hook::consts::{SIGINT, SIGTERM};
use signal_hook::iterator::Signals;
use std::io::Write;
#[cfg(feature = "vdb")]
use std::process::{Child, Command, ExitStatus};
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};
use std::sync::{Mutex, MutexGuard, Once};

/// The first stop signal the signal thread saw (0: none).
static STOP: AtomicI32 = AtomicI32::new(0);
/// Set by the handlers themselves, before the signal thread wakes: a VDB reader killed by the
/// same Ctrl-C (the terminal signals the whole process group) then reads as a stop, not as a
/// damaged file.
static GOT_INT: AtomicBool = AtomicBool::new(false);
static GOT_TERM: AtomicBool = AtomicBool::new(false);
static INSTALL: Once = Once::new();

/// Reader processes alive now (pids), and whether new ones may start.
struct Children {
    stopping: bool,
    pids: Vec<u32>,
}

static CHILDREN: Mutex<Children> = Mutex::new(Children {
    stopping: false,
    pids: Vec::new(),
});

fn children() -> MutexGuard<'static, Children> {
    CHILDREN.lock().unwrap_or_else(|e| e.into_inner())
}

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

fn kill_children() -> usize {
    let mut c = children();
    c.stopping = true;
    for &pid in &c.pids {
        // SAFETY: kill(2) on a child that has not been reaped yet (reaping happens under this
        // lock, see `try_wait`), so the pid cannot belong to another process.
        unsafe {
            libc::kill(pid as libc::pid_t, libc::SIGKILL);
        }
    }
    c.pids.len()
}

/// What the signal thread does for the `count`-th stop signal `sig`.
fn on_stop_signal(sig: i32, count: usize) {
    if count == 1 {
        let _ = STOP.compare_exchange(0, sig, Ordering::SeqCst, Ordering::SeqCst);
        let readers = kill_children();
        log::debug!("{}: {readers} VDB reader(s) killed", name(sig));
        eprint_now(&format!(
            "\nupres: {} received: stopping at the next safe point (send it again to exit at \
             once)\n",
            name(sig)
        ));
    } else {
        let removed = upres::io::atomic::remove_all_temporaries();
        kill_children();
        // Reaped before the exit, so that none outlives this process even for a moment. The
        // lock stays held: no other thread reaps (or starts) a reader from now on.
        let c = children();
        for &pid in &c.pids {
            // SAFETY: waitpid(2) on a child killed above and not reaped yet (see `try_wait`).
            unsafe {
                libc::waitpid(pid as libc::pid_t, std::ptr::null_mut(), 0);
            }
        }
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

#[cfg(feature = "vdb")]
/// Starts a reader process, registered so that a stop kills it. Fails (Interrupted) once a
/// stop was asked for.
pub(crate) fn spawn_child(cmd: &mut Command) -> std::io::Result<Child> {
    let mut c = children();
    if c.stopping {
        return Err(std::io::Error::new(
            std::io::ErrorKind::Interrupted,
            "upres is stopping",
        ));
    }
    let child = cmd.spawn()?;
    c.pids.push(child.id());
    Ok(child)
}

#[cfg(feature = "vdb")]
/// `child.try_wait()`, reaping under the registry's lock (so that a pid being killed is
/// never one the system has already given to another process).
pub(crate) fn try_wait(child: &mut Child) -> std::io::Result<Option<ExitStatus>> {
    let mut c = children();
    let r = child.try_wait();
    if !matches!(r, Ok(None)) {
        let pid = child.id();
        c.pids.retain(|&p| p != pid);
    }
    r
}

#[cfg(feature = "vdb")]
/// `child.wait()` after a kill, deregistering it.
pub(crate) fn wait(child: &mut Child) -> std::io::Result<ExitStatus> {
    let mut c = children();
    let r = child.wait();
    let pid = child.id();
    c.pids.retain(|&p| p != pid);
    r
}
