//! The VDB reader processes alive now: started through [`spawn`] (by `supervise`) so that a
//! stop (SIGINT or SIGTERM, handled by the program) kills them, and reaped through
//! [`try_wait`] and [`wait`].
//!
//! Reaping happens under the registry's lock, and so does killing: a pid being killed is
//! never one the system has already given to another process.

use std::process::{Child, Command, ExitStatus};
use std::sync::{Mutex, MutexGuard};

/// Reader processes alive now (pids), and whether new ones may start.
struct Readers {
    stopping: bool,
    pids: Vec<u32>,
}

static READERS: Mutex<Readers> = Mutex::new(Readers {
    stopping: false,
    pids: Vec::new(),
});

fn readers() -> MutexGuard<'static, Readers> {
    READERS.lock().unwrap_or_else(|e| e.into_inner())
}

/// Sends SIGKILL to every registered reader.
fn kill(r: &Readers) {
    for &pid in &r.pids {
        // SAFETY: kill(2) on a child that has not been reaped yet (reaping happens under the
        // lock the caller holds, see `try_wait`), so the pid cannot belong to another process.
        unsafe {
            libc::kill(pid as libc::pid_t, libc::SIGKILL);
        }
    }
}

/// Starts a reader process, registered so that a stop kills it. Fails (Interrupted) once a
/// stop was asked for.
pub(crate) fn spawn(cmd: &mut Command) -> std::io::Result<Child> {
    let mut r = readers();
    if r.stopping {
        return Err(std::io::Error::new(
            std::io::ErrorKind::Interrupted,
            "upres is stopping",
        ));
    }
    let child = cmd.spawn()?;
    r.pids.push(child.id());
    Ok(child)
}

/// `child.try_wait()`, reaping under the registry's lock.
pub(crate) fn try_wait(child: &mut Child) -> std::io::Result<Option<ExitStatus>> {
    let mut r = readers();
    let status = child.try_wait();
    if !matches!(status, Ok(None)) {
        let pid = child.id();
        r.pids.retain(|&p| p != pid);
    }
    status
}

/// `child.wait()` after a kill, deregistering it.
pub(crate) fn wait(child: &mut Child) -> std::io::Result<ExitStatus> {
    let mut r = readers();
    let status = child.wait();
    let pid = child.id();
    r.pids.retain(|&p| p != pid);
    status
}

/// For a stop: kills the readers alive now and refuses new ones. Returns how many were killed.
pub(crate) fn kill_all() -> usize {
    let mut r = readers();
    r.stopping = true;
    kill(&r);
    r.pids.len()
}

/// For an exit at once: kills the readers and reaps them, so that none outlives this process
/// even for a moment. The registry stays locked for good, so no other thread reaps (or starts)
/// a reader before the caller exits.
pub(crate) fn kill_and_reap_for_exit() {
    kill_all();
    let r = readers();
    for &pid in &r.pids {
        // SAFETY: waitpid(2) on a child killed above and not reaped yet (see `try_wait`).
        unsafe {
            libc::waitpid(pid as libc::pid_t, std::ptr::null_mut(), 0);
        }
    }
    std::mem::forget(r);
}
