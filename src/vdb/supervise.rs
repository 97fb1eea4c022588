//! Supervision of the worker's child process: its memory limit, time limit and capped output.

use super::readers;
use std::io::Read;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// What a child process did.
#[derive(Debug)]
pub(crate) struct ChildOutcome {
    /// Exit code, None when killed by a signal.
    pub(crate) code: Option<i32>,
    /// Signal that ended the child.
    pub(crate) signal: Option<i32>,
    /// Its stdout (at most the cap).
    pub(crate) stdout: Vec<u8>,
    /// True when stdout exceeded the cap (the child was killed).
    pub(crate) overflow: bool,
    /// Its stderr (the first 64 KiB).
    pub(crate) stderr: String,
    /// True when the time limit ended it.
    pub(crate) timed_out: bool,
}

fn read_capped<R: Read>(mut r: R, cap: u64) -> (Vec<u8>, bool) {
    let mut out = Vec::new();
    let mut buf = vec![0u8; 1 << 16];
    let mut overflow = false;
    loop {
        match r.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => {
                if (out.len() + n) as u64 > cap {
                    overflow = true;
                    // Keep draining so the child is not blocked on a full pipe.
                    continue;
                }
                out.extend_from_slice(&buf[..n]);
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(_) => break,
        }
    }
    (out, overflow)
}

/// Runs `cmd` with an address-space limit, a timeout and captured output.
pub(crate) fn supervise(
    mut cmd: Command,
    memory: u64,
    limit: Duration,
    stdout_cap: u64,
) -> std::io::Result<ChildOutcome> {
    use std::os::unix::process::{CommandExt, ExitStatusExt};
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    // SAFETY: only async-signal-safe calls (setrlimit) between fork and exec.
    unsafe {
        cmd.pre_exec(move || {
            let as_limit = libc::rlimit {
                rlim_cur: memory as libc::rlim_t,
                rlim_max: memory as libc::rlim_t,
            };
            if libc::setrlimit(libc::RLIMIT_AS, &as_limit) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // A crashing reader must not leave core files behind.
            let no_core = libc::rlimit {
                rlim_cur: 0,
                rlim_max: 0,
            };
            libc::setrlimit(libc::RLIMIT_CORE, &no_core);
            // The reader dies with its parent (e.g. when the user interrupts upres).
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
            Ok(())
        });
    }
    // Registered, so that SIGINT / SIGTERM kill it.
    let mut child = readers::spawn(&mut cmd)?;
    let out = child.stdout.take().expect("piped stdout");
    let err = child.stderr.take().expect("piped stderr");
    let t_out = std::thread::spawn(move || read_capped(out, stdout_cap));
    let t_err = std::thread::spawn(move || read_capped(err, 64 << 10));
    let start = Instant::now();
    let mut timed_out = false;
    let status = loop {
        if let Some(s) = readers::try_wait(&mut child)? {
            break s;
        }
        if start.elapsed() > limit {
            timed_out = true;
            let _ = child.kill();
            break readers::wait(&mut child)?;
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    // After a kill, a grandchild may still hold the pipes open: do not wait for them.
    let (stdout, overflow) = if timed_out {
        (Vec::new(), false)
    } else {
        t_out.join().unwrap_or_default()
    };
    let stderr = if timed_out {
        Vec::new()
    } else {
        t_err.join().unwrap_or_default().0
    };
    Ok(ChildOutcome {
        code: status.code(),
        signal: status.signal(),
        stdout,
        overflow,
        stderr: String::from_utf8_lossy(&stderr).into_owned(),
        timed_out,
    })
}

pub(super) fn signal_name(s: i32) -> &'static str {
    match s {
        libc::SIGSEGV => "SIGSEGV, segmentation fault",
        libc::SIGABRT => "SIGABRT, abort (e.g. heap corruption detected)",
        libc::SIGBUS => "SIGBUS, bus error",
        libc::SIGKILL => "SIGKILL",
        libc::SIGFPE => "SIGFPE, arithmetic exception",
        libc::SIGILL => "SIGILL, illegal instruction",
        _ => "signal",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sh(script: &str) -> Command {
        let mut c = Command::new("/bin/sh");
        c.arg("-c").arg(script);
        c
    }

    #[test]
    fn supervisor_reports_signals_timeouts_and_overflow() {
        let o = supervise(
            sh("kill -SEGV $$"),
            1 << 30,
            Duration::from_secs(10),
            1 << 20,
        )
        .unwrap();
        assert_eq!(o.signal, Some(libc::SIGSEGV));
        let t = Instant::now();
        let o = supervise(sh("sleep 5"), 1 << 30, Duration::from_millis(200), 1 << 20).unwrap();
        assert!(o.timed_out && t.elapsed() < Duration::from_secs(4));
        let o = supervise(
            sh("head -c 100000 /dev/zero"),
            1 << 30,
            Duration::from_secs(10),
            1000,
        )
        .unwrap();
        assert!(o.overflow);
        let o = supervise(
            sh("echo hi; exit 3"),
            1 << 30,
            Duration::from_secs(10),
            1000,
        )
        .unwrap();
        assert_eq!((o.code, o.stdout.as_slice()), (Some(3), &b"hi\n"[..]));
    }

    #[test]
    fn memory_limit_applies_to_the_child() {
        // python/perl may be absent; use the shell's own allocation through `head -c` into a
        // variable: with 64 MiB of address space even /bin/sh's startup plus 200 MB fails.
        let o = supervise(
            sh("x=$(head -c 200000000 /dev/zero | tr '\\0' a); echo ${#x}"),
            64 << 20,
            Duration::from_secs(20),
            1000,
        )
        .unwrap();
        assert_ne!(o.code, Some(0), "{o:?}");
    }
}
