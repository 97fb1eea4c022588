//! Crash-safe file output.
//!
//! [`write_atomic`] never leaves a partially written file at the target path: the data goes to a
//! hidden temporary file next to the target, which is flushed, `fsync`ed and then renamed over
//! the target in one step. A reader (or a render farm picking up frames) therefore sees either
//! the old file or the complete new one. [`ensure_not_input`] guards against an output path that
//! designates one of the inputs.
//!
//! Every temporary file of the process is registered while it exists, so that a signal
//! handler can remove them all before the process exits ([`remove_all_temporaries`]), and
//! temporaries left by processes that died (SIGKILL, power loss) can be told apart from those
//! of live ones ([`remove_stale_temporaries`]).
//!
//! Written here rather than with `tempfile::NamedTempFile::persist`: its files are created
//! with mode 0600 (the outputs would lose the umask's permissions), its random names do not
//! carry the pid that tells a dead writer's leftovers from a live one's, it does not sync the
//! directory, and its own delete-on-drop would race the registry's removal.

use std::collections::{BTreeSet, HashMap, HashSet};
use std::ffi::{OsStr, OsString};
use std::fs::{self, File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard};

use super::IoError;

/// Buffer size of the writer handed to the closure of [`write_atomic`].
const WRITE_BUFFER_BYTES: usize = 1 << 20;

/// Makes temporary names unique between concurrent writes of one process.
static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// The temporary files of this process that exist now.
struct Registry {
    /// Set by [`remove_all_temporaries`]: no new temporary file may be created.
    closed: bool,
    live: BTreeSet<PathBuf>,
}

static REGISTRY: Mutex<Registry> = Mutex::new(Registry {
    closed: false,
    live: BTreeSet::new(),
});

fn registry() -> MutexGuard<'static, Registry> {
    // The registry holds plain data: a panic elsewhere cannot leave it inconsistent.
    REGISTRY.lock().unwrap_or_else(|e| e.into_inner())
}

/// The temporary name of `file_name` for process `pid`: `.<file name>.tmp.<pid>.<counter>`.
fn temp_name(file_name: &OsStr, pid: u32, counter: u64) -> OsString {
    let mut name = OsString::from(".");
    name.push(file_name);
    name.push(format!(".tmp.{pid}.{counter}"));
    name
}

/// Splits a temporary name `.<file name>.tmp.<pid>.<counter>` into file name and pid.
fn parse_temp_name(name: &str) -> Option<(&str, u32)> {
    let rest = name.strip_prefix('.')?;
    let (rest, counter) = rest.rsplit_once('.')?;
    let (rest, pid) = rest.rsplit_once('.')?;
    let target = rest.strip_suffix(".tmp")?;
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    if target.is_empty() || !digits(counter) || !digits(pid) {
        return None;
    }
    Some((target, pid.parse().ok()?))
}

/// Removes every temporary file this process has open for writing and refuses new ones from
/// then on (a [`write_atomic`] that has not created its file yet fails). For a process that
/// is about to exit (a second SIGINT / SIGTERM): no incomplete file is left behind, and none
/// can appear under a final name, since a temporary file removed here can no longer be
/// renamed. Returns how many files were removed.
pub fn remove_all_temporaries() -> usize {
    let mut r = registry();
    r.closed = true;
    let mut n = 0;
    for p in std::mem::take(&mut r.live) {
        if fs::remove_file(&p).is_ok() {
            n += 1;
        }
    }
    n
}

/// True when a process with this id exists on this machine (including one of another user).
#[cfg(unix)]
fn process_alive(pid: u32) -> bool {
    let Ok(pid) = libc::pid_t::try_from(pid) else {
        return false;
    };
    if pid <= 0 {
        return false;
    }
    // SAFETY: signal 0 only checks that the process exists and may be signalled.
    let r = unsafe { libc::kill(pid, 0) };
    r == 0 || std::io::Error::last_os_error().raw_os_error() != Some(libc::ESRCH)
}

#[cfg(not(unix))]
fn process_alive(_pid: u32) -> bool {
    true
}

/// Removes the temporary files that earlier writers of `targets` left behind when they died
/// (SIGKILL, power loss): the files `.<name>.tmp.<pid>.<n>` next to each target whose process
/// `pid` no longer exists. Those of live processes are kept, and so are those of this process
/// that are in use (a file named with this process's id that is not in use was left by an
/// earlier process that had the same id, e.g. before a reboot). Returns the removed paths.
///
/// The check of liveness is local: two machines must not write the same files at once over a
/// shared file system (a farm scheduler never runs one task twice at the same time).
pub fn remove_stale_temporaries<I, P>(targets: I) -> Vec<PathBuf>
where
    I: IntoIterator<Item = P>,
    P: AsRef<Path>,
{
    let mut by_dir: HashMap<PathBuf, HashSet<OsString>> = HashMap::new();
    for t in targets {
        let t = t.as_ref();
        let Some(name) = t.file_name() else { continue };
        let dir = match t.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        by_dir.entry(dir).or_default().insert(name.to_os_string());
    }
    let me = std::process::id();
    let mut removed = Vec::new();
    for (dir, names) in by_dir {
        let Ok(entries) = fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            let name = e.file_name();
            let Some((target, pid)) = name.to_str().and_then(parse_temp_name) else {
                continue;
            };
            if !names.contains(OsStr::new(target)) {
                continue;
            }
            let path = dir.join(&name);
            let stale = if pid == me {
                !registry().live.contains(&path)
            } else {
                !process_alive(pid)
            };
            if stale && e.file_type().is_ok_and(|t| t.is_file()) && fs::remove_file(&path).is_ok() {
                removed.push(path);
            }
        }
    }
    removed.sort();
    removed
}

/// Writes a file atomically.
///
/// `write` receives a buffered writer on a temporary file `.<file name>.tmp.<pid>.<counter>` in
/// the target's directory (created, with its parents, if missing). When `write` succeeds, the
/// data is flushed and synced to disk and the temporary file is renamed over `path`. When
/// anything fails — including a panic inside `write` — the temporary file is removed and `path`
/// is left untouched.
///
/// The error type of the closure is free as long as it can absorb an [`IoError`] (for example
/// `IoError` itself or `anyhow::Error`).
pub fn write_atomic<E, F>(path: &Path, write: F) -> Result<(), E>
where
    F: FnOnce(&mut BufWriter<File>) -> Result<(), E>,
    E: From<IoError>,
{
    let file_name = path
        .file_name()
        .ok_or_else(|| IoError::data(path, "the output path does not name a file"))?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    fs::create_dir_all(&dir).map_err(|e| IoError::os(&dir, "create the output directory", e))?;
    if path.is_dir() {
        return Err(IoError::data(path, "the output path is a directory").into());
    }

    let temp_path = dir.join(temp_name(
        file_name,
        std::process::id(),
        TEMP_COUNTER.fetch_add(1, Ordering::Relaxed),
    ));
    // Created and registered under the registry's lock, so that remove_all_temporaries sees
    // every file that exists.
    let (file, temp) = {
        let mut r = registry();
        if r.closed {
            return Err(
                IoError::data(path, "the process is stopping: no new file is written").into(),
            );
        }
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&temp_path)
            .map_err(|e| IoError::os(&temp_path, "create a temporary output file", e))?;
        r.live.insert(temp_path.clone());
        (
            file,
            TempFile {
                path: temp_path,
                keep: false,
            },
        )
    };
    let mut writer = BufWriter::with_capacity(WRITE_BUFFER_BYTES, file);
    write(&mut writer)?;
    writer
        .flush()
        .map_err(|e| IoError::os(&temp.path, "write the temporary output file", e))?;
    let file = writer.into_inner().map_err(|e| {
        IoError::os(
            &temp.path,
            "write the temporary output file",
            e.into_error(),
        )
    })?;
    file.sync_all()
        .map_err(|e| IoError::os(&temp.path, "sync the temporary output file to disk", e))?;
    drop(file);

    fs::rename(&temp.path, path)
        .map_err(|e| IoError::os(path, "move the temporary output file into place", e))?;
    temp.keep();
    sync_directory(&dir);
    Ok(())
}

/// Fails with [`IoError::WouldOverwriteInput`] when `output` is the same file as one of `inputs`.
///
/// Paths are compared after canonicalization (so `./a/../x.ply` and symlinks are resolved); on
/// Unix, hard links to an input are caught as well by comparing device and inode numbers. Paths
/// that do not exist cannot coincide with anything and are ignored.
pub fn ensure_not_input<I, P>(output: &Path, inputs: I) -> Result<(), IoError>
where
    I: IntoIterator<Item = P>,
    P: AsRef<Path>,
{
    let Ok(out_canon) = fs::canonicalize(output) else {
        return Ok(());
    };
    let out_meta = fs::metadata(&out_canon).ok();
    for input in inputs {
        let input = input.as_ref();
        let Ok(in_canon) = fs::canonicalize(input) else {
            continue;
        };
        let same = in_canon == out_canon
            || match (&out_meta, fs::metadata(&in_canon).ok()) {
                (Some(a), Some(b)) => same_inode(a, &b),
                _ => false,
            };
        if same {
            return Err(IoError::WouldOverwriteInput {
                path: output.to_path_buf(),
                input: input.to_path_buf(),
            });
        }
    }
    Ok(())
}

#[cfg(unix)]
fn same_inode(a: &fs::Metadata, b: &fs::Metadata) -> bool {
    use std::os::unix::fs::MetadataExt;
    a.dev() == b.dev() && a.ino() == b.ino()
}

#[cfg(not(unix))]
fn same_inode(_a: &fs::Metadata, _b: &fs::Metadata) -> bool {
    false
}

/// Makes a rename durable by syncing the directory entry (best effort, Unix only).
fn sync_directory(dir: &Path) {
    #[cfg(unix)]
    if let Ok(d) = File::open(dir) {
        // Failure here only weakens durability after a power loss; the data is already in place.
        let _ = d.sync_all();
    }
    #[cfg(not(unix))]
    let _ = dir;
}

/// A temporary file that is deleted on drop unless [`TempFile::keep`] was called.
struct TempFile {
    path: PathBuf,
    keep: bool,
}

impl TempFile {
    /// The file has been renamed into place; do not delete anything.
    fn keep(mut self) {
        self.keep = true;
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        let mut r = registry();
        r.live.remove(&self.path);
        if !self.keep {
            // Nothing sensible can be done if the removal fails; the name shows it is temporary.
            let _ = fs::remove_file(&self.path);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names_in(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn writes_and_replaces() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.txt");
        write_atomic::<IoError, _>(&p, |w| {
            w.write_all(b"first")
                .map_err(|e| IoError::os(&p, "write", e))
        })
        .unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"first");
        write_atomic::<IoError, _>(&p, |w| {
            w.write_all(b"second")
                .map_err(|e| IoError::os(&p, "write", e))
        })
        .unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"second");
        assert_eq!(names_in(dir.path()), vec!["out.txt".to_string()]);
    }

    #[test]
    fn failure_leaves_target_and_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.txt");
        fs::write(&p, b"old").unwrap();
        let r = write_atomic::<IoError, _>(&p, |w| {
            w.write_all(b"partial data").unwrap();
            Err(IoError::data(&p, "simulated failure"))
        });
        assert!(r.is_err());
        assert_eq!(fs::read(&p).unwrap(), b"old");
        assert_eq!(names_in(dir.path()), vec!["out.txt".to_string()]);

        // A new file that fails is not created at all.
        let q = dir.path().join("new.txt");
        let r = write_atomic::<IoError, _>(&q, |_| Err(IoError::data(&q, "nope")));
        assert!(r.is_err());
        assert!(!q.exists());
        assert_eq!(names_in(dir.path()), vec!["out.txt".to_string()]);
    }

    #[test]
    fn panic_in_writer_removes_temp() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.txt");
        let r = std::panic::catch_unwind(|| {
            let _ = write_atomic::<IoError, _>(&p, |w| {
                w.write_all(b"x").unwrap();
                panic!("boom");
            });
        });
        assert!(r.is_err());
        assert!(names_in(dir.path()).is_empty());
    }

    #[test]
    fn creates_parent_directories() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a").join("b").join("out.txt");
        write_atomic::<IoError, _>(&p, |w| {
            w.write_all(b"x").map_err(|e| IoError::os(&p, "write", e))
        })
        .unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"x");
    }

    #[test]
    fn works_with_anyhow_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.txt");
        let r: anyhow::Result<()> = write_atomic(&p, |w| {
            w.write_all(b"ok")?;
            Ok(())
        });
        r.unwrap();
        let r: anyhow::Result<()> = write_atomic(&p, |_| anyhow::bail!("failed"));
        assert!(r.is_err());
        assert_eq!(fs::read(&p).unwrap(), b"ok");
    }

    #[test]
    fn directory_target_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let r = write_atomic::<IoError, _>(dir.path(), |_| Ok(()));
        assert!(r.is_err());
        let sub = dir.path().join("sub");
        fs::create_dir(&sub).unwrap();
        let e = write_atomic::<IoError, _>(&sub, |_| Ok(())).unwrap_err();
        assert!(e.to_string().contains("directory"), "{e}");
        assert!(sub.is_dir());
    }

    #[test]
    fn temporary_names_parse_back() {
        let n = temp_name(OsStr::new("ls.0007.vdb"), 25669, 22);
        assert_eq!(n, ".ls.0007.vdb.tmp.25669.22");
        assert_eq!(
            parse_temp_name(".ls.0007.vdb.tmp.25669.22"),
            Some(("ls.0007.vdb", 25669))
        );
        assert_eq!(
            parse_temp_name(".a.tmp.1.2.tmp.3.4"),
            Some(("a.tmp.1.2", 3))
        );
        for bad in [
            "ls.0007.vdb.tmp.1.2",
            ".ls.0007.vdb.tmp.1.",
            ".ls.0007.vdb.tmp..2",
            ".ls.0007.vdb.tmp.x.2",
            ".ls.0007.vdb.1.2",
            "..tmp.1.2",
            ".ls.vdb",
        ] {
            assert_eq!(parse_temp_name(bad), None, "{bad}");
        }
    }

    /// The id of a process that has exited (and been reaped).
    fn dead_pid() -> u32 {
        let mut c = std::process::Command::new("true").spawn().unwrap();
        let pid = c.id();
        c.wait().unwrap();
        assert!(!process_alive(pid));
        pid
    }

    #[test]
    fn stale_temporaries_of_dead_processes_are_removed_live_ones_kept() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let target = d.join("l.0007.vdb");
        let dead = dead_pid();
        let me = std::process::id();
        // A live process other than this one: this process's parent.
        let live = std::os::unix::process::parent_id();
        assert!(process_alive(live));
        let touch = |name: &str| fs::write(d.join(name), b"partial").unwrap();
        touch(&format!(".l.0007.vdb.tmp.{dead}.3"));
        touch(&format!(".l.0007.vdb.tmp.{live}.4"));
        // This process's id but not a file it writes: left by an earlier holder of the id.
        touch(&format!(".l.0007.vdb.tmp.{me}.999999"));
        // Temporaries of other outputs and unrelated files are not touched.
        touch(&format!(".l.0008.vdb.tmp.{dead}.5"));
        touch("l.0007.vdb");
        touch(&format!("l.0007.vdb.tmp.{dead}.6"));

        let removed = remove_stale_temporaries([&target]);
        let mut expect = vec![
            d.join(format!(".l.0007.vdb.tmp.{dead}.3")),
            d.join(format!(".l.0007.vdb.tmp.{me}.999999")),
        ];
        expect.sort();
        assert_eq!(removed, expect);
        let mut left = vec![
            format!(".l.0007.vdb.tmp.{live}.4"),
            format!(".l.0008.vdb.tmp.{dead}.5"),
            "l.0007.vdb".to_string(),
            format!("l.0007.vdb.tmp.{dead}.6"),
        ];
        left.sort();
        assert_eq!(names_in(d), left);
        // A missing directory is no error.
        assert!(remove_stale_temporaries([d.join("no/such/x.ply")]).is_empty());
    }

    #[test]
    fn a_temporary_in_use_by_this_process_is_kept() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.ply");
        let mut seen = Vec::new();
        write_atomic::<IoError, _>(&p, |w| {
            w.write_all(b"data").unwrap();
            // Another writer of the same output cleaning up while this one is writing.
            assert!(remove_stale_temporaries([&p]).is_empty());
            seen = names_in(dir.path());
            Ok(())
        })
        .unwrap();
        assert_eq!(seen.len(), 1);
        assert!(seen[0].starts_with(".out.ply.tmp."), "{seen:?}");
        assert_eq!(fs::read(&p).unwrap(), b"data");
        assert_eq!(names_in(dir.path()), vec!["out.ply".to_string()]);
    }

    #[test]
    fn refuses_to_overwrite_inputs() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("in.ply");
        fs::write(&input, b"data").unwrap();
        let other = dir.path().join("other.ply");

        // Same path, spelled differently.
        let spelled = dir.path().join(".").join("in.ply");
        let e = ensure_not_input(&spelled, [&input]).unwrap_err();
        assert!(matches!(e, IoError::WouldOverwriteInput { .. }));
        assert!(e.to_string().contains("in.ply"), "{e}");

        // Non-existing output and unrelated existing output are fine.
        ensure_not_input(&other, [&input]).unwrap();
        fs::write(&other, b"x").unwrap();
        ensure_not_input(&other, [&input]).unwrap();
        ensure_not_input(&other, Vec::<PathBuf>::new()).unwrap();

        #[cfg(unix)]
        {
            let link = dir.path().join("link.ply");
            std::os::unix::fs::symlink(&input, &link).unwrap();
            assert!(ensure_not_input(&link, [&input]).is_err());
            let hard = dir.path().join("hard.ply");
            fs::hard_link(&input, &hard).unwrap();
            assert!(ensure_not_input(&hard, [&input]).is_err());
        }
    }
}
