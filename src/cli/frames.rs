//! What the frame-sequence commands (`run`, `surface`) share: the compact list of frames for
//! messages, the check that no output overwrites an input, the command line that continues a
//! stopped run, and the removal of stale temporaries.

use super::error::CliError;
use std::collections::HashSet;
use std::path::{Path, PathBuf};
use upres::io::pattern::FramePattern;

/// Compact list of frames, e.g. "3, 7-9, 12".
pub(crate) fn compact(frames: &[i64]) -> String {
    let mut parts = Vec::new();
    let mut i = 0;
    while i < frames.len() {
        let mut j = i;
        while j + 1 < frames.len() && frames[j + 1] == frames[j] + 1 {
            j += 1;
        }
        parts.push(if i == j {
            frames[i].to_string()
        } else {
            format!("{}-{}", frames[i], frames[j])
        });
        i = j + 1;
        if parts.len() >= 8 && i < frames.len() {
            parts.push("…".into());
            break;
        }
    }
    parts.join(", ")
}

/// Fails when an output path of the run designates one of its inputs.
pub(crate) fn check_outputs(frames: &[(i64, PathBuf)], out: &FramePattern) -> Result<(), CliError> {
    let canon: HashSet<PathBuf> = frames
        .iter()
        .filter_map(|(_, p)| std::fs::canonicalize(p).ok())
        .collect();
    #[cfg(unix)]
    let inodes: HashSet<(u64, u64)> = {
        use std::os::unix::fs::MetadataExt;
        frames
            .iter()
            .filter_map(|(_, p)| std::fs::metadata(p).ok())
            .map(|m| (m.dev(), m.ino()))
            .collect()
    };
    for (f, input) in frames {
        let o = out.format(*f);
        let Ok(c) = std::fs::canonicalize(&o) else {
            continue;
        };
        #[cfg(unix)]
        let same_inode = {
            use std::os::unix::fs::MetadataExt;
            std::fs::metadata(&c)
                .map(|m| inodes.contains(&(m.dev(), m.ino())))
                .unwrap_or(false)
        };
        #[cfg(not(unix))]
        let same_inode = false;
        if canon.contains(&c) || same_inode {
            return Err(CliError::usage(format!(
                "frame {f}: refusing to write {}: it is an input file of this run ({} is read \
                 for frame {f}); choose another output pattern",
                o.display(),
                input.display()
            )));
        }
    }
    Ok(())
}

/// The command line of this process with `extra` appended (unless already there), quoted for
/// a POSIX shell: how to continue after a stop.
pub(crate) fn command_line_with(extra: &str) -> String {
    let quote = |s: &str| {
        if !s.is_empty()
            && s.bytes()
                .all(|b| b.is_ascii_alphanumeric() || b"-_./=:,@+%".contains(&b))
        {
            s.to_string()
        } else {
            format!("'{}'", s.replace('\'', "'\\''"))
        }
    };
    let mut args: Vec<String> = std::env::args().collect();
    if let Some(first) = args.first_mut() {
        // The program as the user would type it when it is on the PATH.
        if let Some(name) = Path::new(first.as_str()).file_name() {
            if name == "upres" {
                *first = "upres".into();
            }
        }
    }
    if !args.iter().any(|x| x == extra) {
        args.push(extra.to_string());
    }
    args.iter().map(|x| quote(x)).collect::<Vec<_>>().join(" ")
}

/// Removes the temporaries that dead writers of `targets` left (logged one by one).
pub(crate) fn clean_stale(targets: Vec<PathBuf>) {
    for p in upres::io::atomic::remove_stale_temporaries(targets) {
        log::info!(
            "removed {}: a temporary file left by an upres process that no longer exists",
            p.display()
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compact_lists() {
        assert_eq!(compact(&[1, 2, 3, 5, 7, 8]), "1-3, 5, 7-8");
        assert_eq!(compact(&[]), "");
    }
}
