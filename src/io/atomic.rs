//! Crash-safe file output.
//!
//! [`write_atomic`] never leaves a partially written file at the target path: the data goes to a
//! hidden temporary file next to the target, which is flushed, `fsync`ed and then renamed over
//! the target in one step. A reader (or a render farm picking up frames) therefore sees either
//! the old file or the complete new one. [`ensure_not_input`] guards against an output path that
//! designates one of the inputs.

use std::ffi::OsString;
use std::fs::{self, File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use super::IoError;

/// Buffer size of the writer handed to the closure of [`write_atomic`].
const WRITE_BUFFER_BYTES: usize = 1 << 20;

/// Makes temporary names unique between concurrent writes of one process.
static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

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

    let mut temp_name = OsString::from(".");
    temp_name.push(file_name);
    temp_name.push(format!(
        ".tmp.{}.{}",
        std::process::id(),
        TEMP_COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let temp = TempFile {
        path: dir.join(temp_name),
        keep: false,
    };

    let file = OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&temp.path)
        .map_err(|e| IoError::os(&temp.path, "create a temporary output file", e))?;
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
