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
//! Reply format (little endian): `b"UPVW"`, u32 version, then records `[u8; 4] tag`,
//! `u64 length`, `length` bytes, ending with the record `END!` of length 0 and nothing after it.
//! On failure the child prints one line `upres-worker-error: STATUS: message` on stderr and
//! exits with code 65.

use super::shim::{self, AttrKind, LevelSet, Points, Status, VdbError};
use serde::{Deserialize, Serialize};
use std::collections::HashSet;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::time::{Duration, Instant};
use upres::Vec3;

/// The particle velocity attribute of Blender's liquid caches (mantaflow's `pVel`), read
/// when a grid has no `v`; in mantaflow's units (see [`crate::vdb::read_coarse_points`]).
pub const BLENDER_VELOCITY: &str = "particles_velocity";

/// Name of the hidden subcommand.
pub const WORKER_COMMAND: &str = "__vdb-worker";
const MAGIC: &[u8; 4] = b"UPVW";
const VERSION: u32 = 1;
const ERROR_PREFIX: &str = "upres-worker-error: ";
/// Environment variable: the child's address-space limit in MiB.
pub const ENV_MEMORY: &str = "UPRES_VDB_MEMORY_MB";
/// Environment variable: the child's time limit in seconds.
pub const ENV_TIMEOUT: &str = "UPRES_VDB_TIMEOUT";
/// Default time limit of one read.
pub const DEFAULT_TIMEOUT_S: f64 = 600.0;

/// What the child does.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(tag = "job", rename_all = "snake_case")]
pub enum Job {
    /// Read a point grid: P (world), v and id when present, the named float / vec3 attributes
    /// (which must exist unless listed in `optional`).
    Points {
        path: PathBuf,
        grid: Option<String>,
        floats: Vec<String>,
        vec3s: Vec<String>,
        optional: Vec<String>,
    },
    /// Read a float level set as a dense block around its active voxels.
    Collider {
        path: PathBuf,
        grid: Option<String>,
        pad: u32,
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
pub enum ReadError {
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
pub fn memory_limit() -> u64 {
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
pub fn timeout() -> Duration {
    let s = std::env::var(ENV_TIMEOUT)
        .ok()
        .and_then(|s| s.trim().parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s > 0.0)
        .unwrap_or(DEFAULT_TIMEOUT_S);
    Duration::from_secs_f64(s)
}

// ---------------------------------------------------------------------------------------------
// Parent side

/// What a child process did.
#[derive(Debug)]
pub struct ChildOutcome {
    /// Exit code, None when killed by a signal.
    pub code: Option<i32>,
    /// Signal that ended the child.
    pub signal: Option<i32>,
    /// Its stdout (at most the cap).
    pub stdout: Vec<u8>,
    /// True when stdout exceeded the cap (the child was killed).
    pub overflow: bool,
    /// Its stderr (the first 64 KiB).
    pub stderr: String,
    /// True when the time limit ended it.
    pub timed_out: bool,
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
pub fn supervise(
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
    // Registered, so that SIGINT / SIGTERM kill it (crate::cli::signals).
    let mut child = crate::cli::signals::spawn_child(&mut cmd)?;
    let out = child.stdout.take().expect("piped stdout");
    let err = child.stderr.take().expect("piped stderr");
    let t_out = std::thread::spawn(move || read_capped(out, stdout_cap));
    let t_err = std::thread::spawn(move || read_capped(err, 64 << 10));
    let start = Instant::now();
    let mut timed_out = false;
    let status = loop {
        if let Some(s) = crate::cli::signals::try_wait(&mut child)? {
            break s;
        }
        if start.elapsed() > limit {
            timed_out = true;
            let _ = child.kill();
            break crate::cli::signals::wait(&mut child)?;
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

fn signal_name(s: i32) -> &'static str {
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

/// A parsed reply: records in order.
pub struct Reply {
    records: Vec<([u8; 4], Vec<u8>)>,
}

impl Reply {
    fn get(&self, tag: &[u8; 4]) -> Option<&[u8]> {
        self.records
            .iter()
            .find(|(t, _)| t == tag)
            .map(|(_, b)| b.as_slice())
    }

    fn all<'a>(&'a self, tag: &'a [u8; 4]) -> impl Iterator<Item = &'a [u8]> + 'a {
        self.records
            .iter()
            .filter(move |(t, _)| t == tag)
            .map(|(_, b)| b.as_slice())
    }
}

/// Parses a reply; any inconsistency is an error.
pub fn parse_reply(buf: &[u8]) -> Result<Reply, String> {
    if buf.len() < 8 || &buf[..4] != MAGIC {
        return Err(format!(
            "the reader's reply is not in the expected format ({} bytes)",
            buf.len()
        ));
    }
    let version = u32::from_le_bytes(buf[4..8].try_into().expect("4 bytes"));
    if version != VERSION {
        return Err(format!("reply version {version}, expected {VERSION}"));
    }
    let mut records = Vec::new();
    let mut at = 8usize;
    loop {
        if buf.len() - at < 12 {
            return Err("the reader's reply is truncated".into());
        }
        let tag: [u8; 4] = buf[at..at + 4].try_into().expect("4 bytes");
        let len = u64::from_le_bytes(buf[at + 4..at + 12].try_into().expect("8 bytes"));
        at += 12;
        if len > (buf.len() - at) as u64 {
            return Err(format!(
                "a record of the reader's reply claims {len} bytes, {} are left",
                buf.len() - at
            ));
        }
        let len = len as usize;
        if &tag == b"END!" {
            if len != 0 || at != buf.len() {
                return Err("data after the end of the reader's reply".into());
            }
            return Ok(Reply { records });
        }
        records.push((tag, buf[at..at + len].to_vec()));
        at += len;
    }
}

/// Runs `job` in a child process and returns its parsed reply.
pub fn run(job: &Job) -> Result<Reply, ReadError> {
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
    let exe = std::env::current_exe()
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

// ---------------------------------------------------------------------------------------------
// Typed results

fn floats(b: &[u8]) -> Vec<f32> {
    b.chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
        .collect()
}

fn vec3s(b: &[u8]) -> Vec<Vec3> {
    b.chunks_exact(12)
        .map(|c| {
            let f = |k: usize| f32::from_le_bytes(c[k..k + 4].try_into().expect("4 bytes"));
            Vec3::new(f(0), f(4), f(8))
        })
        .collect()
}

fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

fn f64_at(b: &[u8], at: usize) -> Option<f64> {
    Some(f64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

/// A point grid as read by the worker, validated.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointsData {
    /// Name of the grid read.
    pub grid: String,
    /// World positions (finite).
    pub positions: Vec<Vec3>,
    /// `v` when the grid has it, else Blender's [`BLENDER_VELOCITY`] (finite), as stored.
    pub velocities: Option<Vec<Vec3>>,
    /// The attribute the velocities were read from.
    pub velocity_attr: Option<String>,
    /// Voxel size of the point grid's transform.
    pub voxel_size: f64,
    /// Attributes of a type or codec OpenVDB does not know, read past.
    pub skipped: Vec<shim::AttrInfo>,
    /// `id` when the grid has it (unique).
    pub ids: Option<Vec<i64>>,
    /// The requested float attributes (finite).
    pub floats: Vec<(String, Vec<f32>)>,
    /// The requested vec3 attributes (finite).
    pub vec3s: Vec<(String, Vec<Vec3>)>,
}

/// Reads a point grid in a child process (see the module doc) and validates it.
pub fn read_points(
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

fn decode_points(r: &Reply) -> Result<PointsData, String> {
    let grid =
        String::from_utf8_lossy(r.get(b"NAME").ok_or("no grid name in the reply")?).into_owned();
    let g = format!("grid '{grid}'");
    let n = u64_at(r.get(b"NPTS").ok_or("no point count in the reply")?, 0)
        .ok_or("bad point count record")?;
    let p = r.get(b"P   ").ok_or("no positions in the reply")?;
    if p.len() as u64 != n.saturating_mul(12) {
        return Err(format!(
            "{g}: {} bytes of positions for {n} points",
            p.len()
        ));
    }
    let n = n as usize;
    let positions = vec3s(p);
    if let Some(i) = positions
        .iter()
        .position(|x| !x.iter().all(|c| c.is_finite()))
    {
        return Err(format!(
            "{g}: point {i} has a non-finite position {:?}",
            positions[i].as_slice()
        ));
    }
    let velocities = match r.get(b"V   ") {
        None => None,
        Some(b) => {
            if b.len() != n * 12 {
                return Err(format!(
                    "{g}: {} bytes of velocities for {n} points",
                    b.len()
                ));
            }
            let v = vec3s(b);
            if let Some(i) = v.iter().position(|x| !x.iter().all(|c| c.is_finite())) {
                return Err(format!("{g}: point {i} has a non-finite velocity 'v'"));
            }
            Some(v)
        }
    };
    let ids = match r.get(b"ID  ") {
        None => None,
        Some(b) => {
            if b.len() != n * 8 {
                return Err(format!("{g}: {} bytes of ids for {n} points", b.len()));
            }
            let ids: Vec<i64> = b
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect();
            let mut seen = HashSet::with_capacity(ids.len());
            if let Some(i) = ids.iter().position(|id| !seen.insert(*id)) {
                return Err(format!(
                    "{g}: duplicate id {} (point {i}): ids must be unique",
                    ids[i]
                ));
            }
            Some(ids)
        }
    };
    let mut floats_out = Vec::new();
    let mut vec3s_out = Vec::new();
    for a in r.all(b"ATTR") {
        let nl = u32_at(a, 0).ok_or("bad attribute record")? as usize;
        let name = a.get(4..4 + nl).ok_or("bad attribute record")?;
        let name = String::from_utf8_lossy(name).into_owned();
        let comps = u32_at(a, 4 + nl).ok_or("bad attribute record")?;
        let data = &a[8 + nl..];
        if !(comps == 1 || comps == 3) || data.len() != n * 4 * comps as usize {
            return Err(format!(
                "{g}: attribute '{name}': {} bytes for {n} points",
                data.len()
            ));
        }
        let f = floats(data);
        if let Some(i) = f.iter().position(|v| !v.is_finite()) {
            return Err(format!(
                "{g}: attribute '{name}' is not finite at point {}",
                i / comps as usize
            ));
        }
        if comps == 1 {
            floats_out.push((name, f));
        } else {
            vec3s_out.push((
                name,
                f.chunks_exact(3)
                    .map(|c| Vec3::new(c[0], c[1], c[2]))
                    .collect(),
            ));
        }
    }
    let velocity_attr = match (r.get(b"VATR"), &velocities) {
        (Some(a), Some(_)) => Some(String::from_utf8_lossy(a).into_owned()),
        (None, None) => None,
        _ => {
            return Err(format!(
                "{g}: velocities without their attribute name, or the reverse"
            ))
        }
    };
    let voxel_size = r.get(b"VOXL").and_then(|b| f64_at(b, 0)).unwrap_or(0.0);
    if velocity_attr.as_deref() == Some(BLENDER_VELOCITY)
        && !(voxel_size.is_finite() && voxel_size > 0.0)
    {
        return Err(format!("{g}: invalid voxel size {voxel_size}"));
    }
    let skipped = match r.get(b"SKIP") {
        None => Vec::new(),
        Some(j) => serde_json::from_slice(j)
            .map_err(|e| format!("{g}: bad list of skipped attributes: {e}"))?,
    };
    Ok(PointsData {
        grid,
        positions,
        velocities,
        velocity_attr,
        voxel_size,
        skipped,
        ids,
        floats: floats_out,
        vec3s: vec3s_out,
    })
}

/// A level set as a dense block (for colliders), validated.
#[derive(Clone, Debug, PartialEq)]
pub struct DenseLevelSet {
    /// Name of the grid read.
    pub grid: String,
    /// Voxel size.
    pub voxel_size: f32,
    /// World position of the first sample.
    pub origin: Vec3,
    /// Samples per axis.
    pub dims: [usize; 3],
    /// Values, x fastest (finite).
    pub values: Vec<f32>,
    /// Background of the grid.
    pub background: f32,
}

/// Largest dense collider block by default (voxels; 1 GiB of floats).
pub const MAX_COLLIDER_VOXELS: u64 = 1 << 28;

/// Reads a float level set in a child process as a dense block padded by `pad` voxels around
/// its active voxels.
pub fn read_collider(
    path: &Path,
    grid: Option<&str>,
    pad: u32,
    max_voxels: u64,
) -> Result<DenseLevelSet, ReadError> {
    let job = Job::Collider {
        path: path.to_path_buf(),
        grid: grid.map(str::to_string),
        pad,
        max_voxels,
    };
    let r = run(&job)?;
    decode_dense(&r).map_err(|m| corrupt(path, m))
}

fn decode_dense(r: &Reply) -> Result<DenseLevelSet, String> {
    let grid =
        String::from_utf8_lossy(r.get(b"NAME").ok_or("no grid name in the reply")?).into_owned();
    let h = r.get(b"DHDR").ok_or("no dense header in the reply")?;
    let bad = || "bad dense header".to_string();
    let voxel = f64_at(h, 0).ok_or_else(bad)?;
    let o = [
        f64_at(h, 8).ok_or_else(bad)?,
        f64_at(h, 16).ok_or_else(bad)?,
        f64_at(h, 24).ok_or_else(bad)?,
    ];
    let background = f32::from_bits(u32_at(h, 32).ok_or_else(bad)?);
    let dims = [
        u32_at(h, 36).ok_or_else(bad)? as usize,
        u32_at(h, 40).ok_or_else(bad)? as usize,
        u32_at(h, 44).ok_or_else(bad)? as usize,
    ];
    if !(voxel.is_finite() && voxel > 0.0) || o.iter().any(|v| !v.is_finite()) {
        return Err(format!("grid '{grid}': invalid transform"));
    }
    let d = r.get(b"DENS").ok_or("no dense values in the reply")?;
    let n = dims[0]
        .checked_mul(dims[1])
        .and_then(|v| v.checked_mul(dims[2]))
        .ok_or("dense dimensions overflow")?;
    if d.len() != n.saturating_mul(4) {
        return Err(format!(
            "grid '{grid}': {} bytes of values for {n} voxels",
            d.len()
        ));
    }
    let values = floats(d);
    if values.iter().any(|v| !v.is_finite()) {
        return Err(format!("grid '{grid}' has non-finite values"));
    }
    Ok(DenseLevelSet {
        grid,
        voxel_size: voxel as f32,
        origin: Vec3::new(o[0] as f32, o[1] as f32, o[2] as f32),
        dims,
        values,
        background,
    })
}

/// Describes every grid of a file (in a child process).
pub fn read_info(path: &Path, check: bool) -> Result<Vec<shim::GridInfo>, ReadError> {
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
pub fn render(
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

// ---------------------------------------------------------------------------------------------
// Child side

struct Out<W: Write> {
    w: W,
}

impl<W: Write> Out<W> {
    fn record(&mut self, tag: &[u8; 4], data: &[u8]) -> std::io::Result<()> {
        self.w.write_all(tag)?;
        self.w.write_all(&(data.len() as u64).to_le_bytes())?;
        self.w.write_all(data)
    }
}

fn bytes_f32(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn bytes_vec3(v: &[Vec3]) -> Vec<u8> {
    v.iter()
        .flat_map(|x| [x.x, x.y, x.z])
        .flat_map(|x| x.to_le_bytes())
        .collect()
}

fn job_points<W: Write>(
    out: &mut Out<W>,
    path: &Path,
    grid: Option<&str>,
    floats: &[String],
    vec3_attrs: &[String],
    optional: &[String],
) -> Result<(), VdbError> {
    let p = Points::read(path, grid)?;
    let name = p.grid_name();
    let n = p.len();
    out.record(b"NAME", name.as_bytes()).map_err(io_err)?;
    out.record(b"NPTS", &(n as u64).to_le_bytes())
        .map_err(io_err)?;
    out.record(b"P   ", &bytes_vec3(&p.positions()?))
        .map_err(io_err)?;
    let vel_attr = match p.attr_kind("v") {
        (AttrKind::None, _) if p.attr_kind(BLENDER_VELOCITY).0 == AttrKind::Vec3 => {
            Some(BLENDER_VELOCITY)
        }
        (AttrKind::None, _) => None,
        (AttrKind::Vec3, _) => Some("v"),
        (_, t) => {
            return Err(VdbError::new(
                Status::Type,
                format!("grid '{name}': velocity attribute 'v' has type {t}, expected vec3s"),
            ))
        }
    };
    if let Some(a) = vel_attr {
        out.record(b"V   ", &bytes_vec3(&p.attr_vec3(a)?))
            .map_err(io_err)?;
        out.record(b"VATR", a.as_bytes()).map_err(io_err)?;
    }
    out.record(b"VOXL", &p.voxel_size().to_le_bytes())
        .map_err(io_err)?;
    let skipped: Vec<shim::AttrInfo> = p
        .attributes()?
        .into_iter()
        .filter(|a| a.kind == AttrKind::Skipped)
        .collect();
    if !skipped.is_empty() {
        let j = serde_json::to_vec(&skipped)
            .map_err(|e| VdbError::new(Status::Other, e.to_string()))?;
        out.record(b"SKIP", &j).map_err(io_err)?;
    }
    match p.attr_kind("id") {
        (AttrKind::None, _) => {}
        (AttrKind::Int32 | AttrKind::Int64, _) => {
            let ids = p.attr_int("id")?;
            out.record(
                b"ID  ",
                &ids.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<_>>(),
            )
            .map_err(io_err)?
        }
        (_, t) => {
            return Err(VdbError::new(
                Status::Type,
                format!("grid '{name}': attribute 'id' has type {t}, expected int32 or int64"),
            ))
        }
    }
    for (names, comps) in [(floats, 1u32), (vec3_attrs, 3u32)] {
        for a in names {
            if optional.contains(a) && p.attr_kind(a).0 == AttrKind::None {
                continue;
            }
            let data = if comps == 1 {
                bytes_f32(&p.attr_f32(a)?)
            } else {
                bytes_vec3(&p.attr_vec3(a)?)
            };
            let mut rec = Vec::with_capacity(8 + a.len() + data.len());
            rec.extend_from_slice(&(a.len() as u32).to_le_bytes());
            rec.extend_from_slice(a.as_bytes());
            rec.extend_from_slice(&comps.to_le_bytes());
            rec.extend_from_slice(&data);
            out.record(b"ATTR", &rec).map_err(io_err)?;
        }
    }
    Ok(())
}

fn io_err(e: std::io::Error) -> VdbError {
    VdbError::new(Status::Other, format!("cannot send the data: {e}"))
}

/// Reads the level set a collider / preview uses, with the checks both need.
/// Without a grid name: the grid `surface` when there is one, else the first level set.
fn read_levelset(
    path: &Path,
    grid: Option<&str>,
) -> Result<(LevelSet, shim::LevelSetInfo), VdbError> {
    let ls = match grid {
        Some(g) => LevelSet::read(path, Some(g))?,
        None => match LevelSet::read(path, Some("surface")) {
            Ok(ls) => ls,
            Err(e) if e.status == Status::Key || e.status == Status::Type => {
                LevelSet::read(path, None)?
            }
            Err(e) => return Err(e),
        },
    };
    let info = ls.info()?;
    let name = ls.name();
    if !info.is_level_set {
        return Err(VdbError::new(
            Status::Type,
            format!("grid '{name}' is a float grid but not of class level set"),
        ));
    }
    if info.bbox.is_none() {
        return Err(VdbError::new(
            Status::Value,
            format!("level set '{name}' has no active voxels"),
        ));
    }
    Ok((ls, info))
}

fn job_collider<W: Write>(
    out: &mut Out<W>,
    path: &Path,
    grid: Option<&str>,
    pad: u32,
    max_voxels: u64,
) -> Result<(), VdbError> {
    let (ls, info) = read_levelset(path, grid)?;
    let name = ls.name();
    if !info.axis_aligned {
        return Err(VdbError::new(
            Status::Type,
            format!(
                "level set '{name}' has a rotated, sheared, non-uniform or non-linear transform: \
                 colliders need an axis-aligned uniform voxel grid"
            ),
        ));
    }
    let (lo, hi) = info.bbox.expect("checked");
    let pad = pad as i64;
    let min: [i64; 3] = std::array::from_fn(|k| lo[k] as i64 - pad);
    let dims: [u64; 3] = std::array::from_fn(|k| (hi[k] as i64 + pad - min[k] + 1) as u64);
    let total = dims[0].saturating_mul(dims[1]).saturating_mul(dims[2]);
    if total > max_voxels || min.iter().any(|&m| m < i32::MIN as i64) {
        return Err(VdbError::new(
            Status::Value,
            format!(
                "level set '{name}' spans {}x{}x{} voxels ({total}), more than the {max_voxels} a \
                 dense collider may have: use a coarser voxel size for the collider",
                dims[0], dims[1], dims[2]
            ),
        ));
    }
    let min32 = [min[0] as i32, min[1] as i32, min[2] as i32];
    let dims32 = [dims[0] as u32, dims[1] as u32, dims[2] as u32];
    let values = ls.dense(min32, dims32)?;
    let vs = info.voxel_size;
    let mut h = Vec::with_capacity(48);
    h.extend_from_slice(&vs.to_le_bytes());
    for (o, m) in info.origin.iter().zip(min) {
        h.extend_from_slice(&(o + vs * m as f64).to_le_bytes());
    }
    h.extend_from_slice(&info.background.to_bits().to_le_bytes());
    for d in dims32 {
        h.extend_from_slice(&d.to_le_bytes());
    }
    out.record(b"NAME", name.as_bytes()).map_err(io_err)?;
    out.record(b"DHDR", &h).map_err(io_err)?;
    out.record(b"DENS", &bytes_f32(&values)).map_err(io_err)
}

fn job_render<W: Write>(
    out: &mut Out<W>,
    path: &Path,
    grid: Option<&str>,
    width: u32,
    height: u32,
    camera: &shim::Camera,
) -> Result<(), VdbError> {
    let (ls, _) = read_levelset(path, grid)?;
    let rgb = ls.render(width, height, None, camera)?;
    let mut img = Vec::with_capacity(8 + rgb.len());
    img.extend_from_slice(&width.to_le_bytes());
    img.extend_from_slice(&height.to_le_bytes());
    img.extend_from_slice(&rgb);
    out.record(b"NAME", ls.name().as_bytes()).map_err(io_err)?;
    out.record(b"IMG ", &img).map_err(io_err)
}

fn execute<W: Write>(job: &Job, w: W) -> Result<(), VdbError> {
    let mut out = Out { w };
    out.w.write_all(MAGIC).map_err(io_err)?;
    out.w.write_all(&VERSION.to_le_bytes()).map_err(io_err)?;
    match job {
        Job::Points {
            path,
            grid,
            floats,
            vec3s,
            optional,
        } => job_points(&mut out, path, grid.as_deref(), floats, vec3s, optional)?,
        Job::Collider {
            path,
            grid,
            pad,
            max_voxels,
        } => job_collider(&mut out, path, grid.as_deref(), *pad, *max_voxels)?,
        Job::Info { path, check } => {
            let info = shim::file_info(path, *check)?;
            let j = serde_json::to_vec(&info)
                .map_err(|e| VdbError::new(Status::Other, e.to_string()))?;
            out.record(b"JSON", &j).map_err(io_err)?;
        }
        Job::Render {
            path,
            grid,
            width,
            height,
            camera,
        } => job_render(&mut out, path, grid.as_deref(), *width, *height, camera)?,
    }
    out.record(b"END!", &[]).map_err(io_err)?;
    out.w.flush().map_err(io_err)
}

/// Entry point of the hidden `__vdb-worker JOB` subcommand (JOB is JSON).
pub fn worker_main(job_json: &str) -> ExitCode {
    let job: Job = match serde_json::from_str(job_json) {
        Ok(j) => j,
        Err(e) => {
            eprintln!("{ERROR_PREFIX}Value: bad worker job: {e}");
            return ExitCode::from(64);
        }
    };
    // Nothing may reach stdout before the reply: the reply goes to a buffered stdout lock.
    let stdout = std::io::stdout();
    let w = std::io::BufWriter::with_capacity(1 << 20, stdout.lock());
    match execute(&job, w) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let one_line = e.message.replace('\n', " ");
            eprintln!("{ERROR_PREFIX}{:?}: {one_line}", e.status);
            ExitCode::from(65)
        }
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

    fn reply(records: &[(&[u8; 4], &[u8])]) -> Vec<u8> {
        let mut v = MAGIC.to_vec();
        v.extend_from_slice(&VERSION.to_le_bytes());
        for (t, d) in records {
            v.extend_from_slice(*t);
            v.extend_from_slice(&(d.len() as u64).to_le_bytes());
            v.extend_from_slice(d);
        }
        v
    }

    #[test]
    fn replies_are_length_checked() {
        let good = reply(&[(b"NAME", b"points"), (b"END!", b"")]);
        assert!(parse_reply(&good).is_ok());
        assert!(parse_reply(&good[..good.len() - 1]).is_err());
        let mut trailing = good.clone();
        trailing.push(0);
        assert!(parse_reply(&trailing).is_err());
        let mut bogus = reply(&[(b"NAME", b"points")]);
        bogus[12..20].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(parse_reply(&bogus).is_err());
        assert!(parse_reply(b"junk").is_err());
    }

    #[test]
    fn decoded_points_are_validated() {
        let p = bytes_vec3(&[Vec3::new(1.0, 2.0, 3.0), Vec3::new(0.0, 0.0, 0.0)]);
        let ids: Vec<u8> = [7i64, 7].iter().flat_map(|x| x.to_le_bytes()).collect();
        let two = 2u64.to_le_bytes();
        let r = parse_reply(&reply(&[
            (b"NAME", b"points"),
            (b"NPTS", &two),
            (b"P   ", &p),
            (b"ID  ", &ids),
            (b"END!", b""),
        ]))
        .unwrap();
        let e = decode_points(&r).unwrap_err();
        assert!(e.contains("duplicate id 7"), "{e}");
        let three = 3u64.to_le_bytes();
        let r = parse_reply(&reply(&[
            (b"NAME", b"points"),
            (b"NPTS", &three),
            (b"P   ", &p),
            (b"END!", b""),
        ]))
        .unwrap();
        assert!(decode_points(&r)
            .unwrap_err()
            .contains("bytes of positions"));
        let nan = bytes_vec3(&[Vec3::new(f32::NAN, 0.0, 0.0), Vec3::zeros()]);
        let r = parse_reply(&reply(&[
            (b"NAME", b"points"),
            (b"NPTS", &two),
            (b"P   ", &nan),
            (b"END!", b""),
        ]))
        .unwrap();
        assert!(decode_points(&r).unwrap_err().contains("non-finite"));
    }
}
