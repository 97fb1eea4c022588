//! Reading untrusted `.vdb` files in a child process.
//!
//! OpenVDB 10.0.1 (Debian's) can corrupt its heap and abort on damaged files, even with eager
//! loading, and a bogus size can make it allocate without bound. So every read of a file that
//! comes from outside (caches, colliders, preview input, `upres info`) runs in a child process
//! of the same binary (`upres __vdb-worker JOB`, hidden) with an address-space limit
//! (RLIMIT_AS) and a timeout. The child sends the decoded data back on stdout in a small
//! length-checked format; the parent turns a signal death, a non-zero exit, a malformed or
//! truncated reply and a timeout into a clear "corrupt or unreadable VDB file" error, and
//! validates what it receives (finite values, matching counts, unique ids).
//!
//! This module is the parent's side: the jobs, the limits, running a job and the typed reads.
//! The child's side is `child`, the reply format `wire`, the process supervision `supervise`
//! and the decoding of replies `decode`.

use super::decode::{decode_dense, decode_points, DenseLevelSet, PointsData};
use super::shim;
use super::supervise::{signal_name, supervise};
use super::wire::{parse_reply, Reply, ERROR_PREFIX};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};
use upres::io::bytes::u32_at;

/// Name of the hidden subcommand.
pub(crate) const WORKER_COMMAND: &str = "__vdb-worker";
/// Environment variable: the child's address-space limit in MiB.
pub(crate) const ENV_MEMORY: &str = "UPRES_VDB_MEMORY_MB";
/// Environment variable: the child's time limit in seconds.
pub(crate) const ENV_TIMEOUT: &str = "UPRES_VDB_TIMEOUT";
/// Default time limit of one read.
pub(crate) const DEFAULT_TIMEOUT_S: f64 = 600.0;

/// What the child does.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(tag = "job", rename_all = "snake_case")]
pub(crate) enum Job {
    /// Read a point grid: P (world), v and id when present, the named float / vec3 attributes
    /// (which must exist unless listed in `optional`).
    Points {
        path: PathBuf,
        grid: Option<String>,
        floats: Vec<String>,
        vec3s: Vec<String>,
        optional: Vec<String>,
    },
    /// Read a float level set as a dense block around its active voxels, its band widened
    /// to hold the distance `reach` (world units) from the surface.
    Collider {
        path: PathBuf,
        grid: Option<String>,
        pad: u32,
        reach: f64,
        max_voxels: u64,
    },
    /// Describe every grid (and check level sets).
    Info { path: PathBuf, check: bool },
    /// Render a level set.
    Render {
        path: PathBuf,
        grid: Option<String>,
        width: u32,
        height: u32,
        #[serde(default)]
        camera: shim::Camera,
    },
}

impl Job {
    fn path(&self) -> &Path {
        match self {
            Job::Points { path, .. }
            | Job::Collider { path, .. }
            | Job::Info { path, .. }
            | Job::Render { path, .. } => path,
        }
    }
}

/// Why a read failed.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum ReadError {
    /// The file does not exist.
    Missing(String),
    /// The file exists but cannot be opened (permissions, ...).
    Os(String),
    /// The file cannot be used: missing grid/attribute, unsupported type (a clean error).
    Unusable(String),
    /// The file is damaged or the reader failed (crash, timeout, bogus reply, bad values).
    Corrupt(String),
    /// The worker could not be started (a problem of this installation).
    Internal(String),
}

impl std::fmt::Display for ReadError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ReadError::Missing(m)
            | ReadError::Os(m)
            | ReadError::Unusable(m)
            | ReadError::Corrupt(m)
            | ReadError::Internal(m) => f.write_str(m),
        }
    }
}

fn corrupt(path: &Path, why: impl std::fmt::Display) -> ReadError {
    ReadError::Corrupt(format!(
        "corrupt or unreadable VDB file {}: {why}",
        path.display()
    ))
}

// ---------------------------------------------------------------------------------------------
// Limits

/// The child's address-space limit in bytes: $UPRES_VDB_MEMORY_MB, else 3/4 of the physical
/// memory (at least 2 GiB).
pub(crate) fn memory_limit() -> u64 {
    if let Some(mb) = std::env::var(ENV_MEMORY)
        .ok()
        .and_then(|s| s.trim().parse::<u64>().ok())
    {
        return mb.max(64) << 20;
    }
    let total = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("MemTotal:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
        })
        .map(|kb| kb * 1024)
        .unwrap_or(8 << 30);
    (total / 4 * 3).max(2 << 30)
}

/// The time limit of one read: $UPRES_VDB_TIMEOUT seconds, else 600 s.
pub(crate) fn timeout() -> Duration {
    let s = std::env::var(ENV_TIMEOUT)
        .ok()
        .and_then(|s| s.trim().parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s > 0.0)
        .unwrap_or(DEFAULT_TIMEOUT_S);
    Duration::from_secs_f64(s)
}

/// The binary the reader processes run: on Linux the running image itself (`/proc/self/exe`),
/// which stays executable when the file is replaced or deleted during a run (a redeploy in the
/// middle of a farm job) and always speaks this build's reply format; elsewhere the path the
/// process was started from.
fn own_executable() -> std::io::Result<std::path::PathBuf> {
    let image = std::path::Path::new("/proc/self/exe");
    if cfg!(target_os = "linux") && std::fs::symlink_metadata(image).is_ok() {
        return Ok(image.to_path_buf());
    }
    std::env::current_exe()
}

/// Runs `job` in a child process and returns its parsed reply.
pub(crate) fn run(job: &Job) -> Result<Reply, ReadError> {
    let path = job.path();
    match std::fs::File::open(path) {
        Ok(_) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(ReadError::Missing(format!(
                "{}: no such file",
                path.display()
            )))
        }
        Err(e) => {
            return Err(ReadError::Os(format!(
                "{}: cannot open file for reading: {e}",
                path.display()
            )))
        }
    }
    if path.is_dir() {
        return Err(ReadError::Os(format!("{}: is a directory", path.display())));
    }
    let exe = own_executable()
        .map_err(|e| ReadError::Internal(format!("cannot find the upres executable: {e}")))?;
    let json = serde_json::to_string(job).map_err(|e| ReadError::Internal(e.to_string()))?;
    let mut cmd = Command::new(&exe);
    cmd.arg(WORKER_COMMAND).arg(json);
    // The child only reports errors; its log level follows RUST_LOG.
    cmd.env_remove("RAYON_NUM_THREADS");
    let mem = memory_limit();
    let limit = timeout();
    let t = Instant::now();
    let o = supervise(cmd, mem, limit, mem).map_err(|e| {
        ReadError::Internal(format!(
            "cannot start the VDB reader process {}: {e}",
            exe.display()
        ))
    })?;
    log::debug!(
        "VDB reader for {}: {:.3} s, exit {:?}, signal {:?}, {} bytes",
        path.display(),
        t.elapsed().as_secs_f64(),
        o.code,
        o.signal,
        o.stdout.len()
    );
    let mut protocol_error = None;
    for line in o.stderr.lines() {
        if let Some(m) = line.strip_prefix(ERROR_PREFIX) {
            protocol_error = Some(m.to_string());
        } else if !line.trim().is_empty() {
            log::debug!("VDB reader: {line}");
        }
    }
    if o.timed_out {
        return Err(corrupt(
            path,
            format!(
                "the reader did not finish within {:.0} s (set {ENV_TIMEOUT} to allow more)",
                limit.as_secs_f64()
            ),
        ));
    }
    if let Some(s) = o.signal {
        let hint = if s == libc::SIGKILL {
            format!(
                " (memory limit {} MiB, set {ENV_MEMORY} to change it)",
                mem >> 20
            )
        } else {
            String::new()
        };
        return Err(corrupt(
            path,
            format!(
                "the reader crashed on it (signal {s}, {}){hint}",
                signal_name(s)
            ),
        ));
    }
    if o.overflow {
        return Err(corrupt(path, "the reader's reply exceeds the memory limit"));
    }
    match o.code {
        Some(0) => parse_reply(&o.stdout).map_err(|m| corrupt(path, m)),
        Some(code) => {
            let msg = protocol_error.unwrap_or_else(|| {
                let tail: String = o
                    .stderr
                    .lines()
                    .rev()
                    .find(|l| !l.trim().is_empty())
                    .unwrap_or("no message")
                    .chars()
                    .take(500)
                    .collect();
                format!("the reader exited with code {code}: {tail}")
            });
            // "STATUS: message"
            let (status, text) = msg.split_once(": ").unwrap_or(("Other", msg.as_str()));
            match status {
                "Key" | "Type" | "Value" => Err(ReadError::Unusable(format!(
                    "VDB file {}: {text}",
                    path.display()
                ))),
                _ => Err(corrupt(path, text)),
            }
        }
        None => Err(corrupt(path, "the reader ended abnormally")),
    }
}

/// Reads a point grid in a child process (see the module doc) and validates it.
pub(crate) fn read_points(
    path: &Path,
    grid: Option<&str>,
    float_attrs: &[&str],
    vec3_attrs: &[&str],
    optional: &[&str],
) -> Result<PointsData, ReadError> {
    let strings = |v: &[&str]| v.iter().map(|s| s.to_string()).collect();
    let job = Job::Points {
        path: path.to_path_buf(),
        grid: grid.map(str::to_string),
        floats: strings(float_attrs),
        vec3s: strings(vec3_attrs),
        optional: strings(optional),
    };
    let r = run(&job)?;
    decode_points(&r).map_err(|m| corrupt(path, m))
}

/// Largest dense collider block by default (voxels; 1 GiB of floats).
pub(crate) const MAX_COLLIDER_VOXELS: u64 = 1 << 28;

/// Reads a float level set in a child process as a dense block padded by `pad` voxels around
/// its active voxels, its band first widened to hold the distance `reach` from the surface.
pub(crate) fn read_collider(
    path: &Path,
    grid: Option<&str>,
    pad: u32,
    reach: f64,
    max_voxels: u64,
) -> Result<DenseLevelSet, ReadError> {
    let job = Job::Collider {
        path: path.to_path_buf(),
        grid: grid.map(str::to_string),
        pad,
        reach,
        max_voxels,
    };
    let r = run(&job)?;
    decode_dense(&r).map_err(|m| corrupt(path, m))
}

/// Describes every grid of a file (in a child process).
pub(crate) fn read_info(path: &Path, check: bool) -> Result<Vec<shim::GridInfo>, ReadError> {
    let r = run(&Job::Info {
        path: path.to_path_buf(),
        check,
    })?;
    let j = r
        .get(b"JSON")
        .ok_or_else(|| corrupt(path, "no grid list in the reply"))?;
    serde_json::from_slice(j).map_err(|e| corrupt(path, format!("bad grid list: {e}")))
}

/// Renders a level set of a file (in a child process) with `camera` (its defaults framed on
/// the grid): (grid name, RGB8 rows).
pub(crate) fn render(
    path: &Path,
    grid: Option<&str>,
    width: u32,
    height: u32,
    camera: &shim::Camera,
) -> Result<(String, Vec<u8>), ReadError> {
    let r = run(&Job::Render {
        path: path.to_path_buf(),
        grid: grid.map(str::to_string),
        width,
        height,
        camera: *camera,
    })?;
    let name = String::from_utf8_lossy(
        r.get(b"NAME")
            .ok_or_else(|| corrupt(path, "no grid name in the reply"))?,
    )
    .into_owned();
    let img = r
        .get(b"IMG ")
        .ok_or_else(|| corrupt(path, "no image in the reply"))?;
    let (w, h) = (u32_at(img, 0), u32_at(img, 4));
    if w != Some(width)
        || h != Some(height)
        || img.len() != 8 + width as usize * height as usize * 3
    {
        return Err(corrupt(path, "the rendered image has the wrong size"));
    }
    Ok((name, img[8..].to_vec()))
}
