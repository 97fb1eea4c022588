//! Farm-grade stops: SIGINT / SIGTERM sent to `upres run` and `upres surface` at several
//! moments of a frame (reading, engine, level set, mesh), a second signal, SIGKILL litter,
//! stale temporaries of dead processes, and `surface --skip-existing`. After every stop the
//! output folder holds no temporary file and no reader process is left; a resume (or a
//! `--skip-existing` re-run) then gives files bit-identical to an uninterrupted run.

#![cfg(feature = "vdb")]

mod common;

use common::{ok, s, stderr, upres_command as bin};
use std::collections::BTreeMap;
use std::fs;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::Instant;
use upres::io::ply::write_coarse_ply;
use upres::CoarseFrame;

const FRAMES: i64 = 5;

/// Settings for a scene whose stages take some tens of milliseconds each.
const FAST: &[&str] = &[
    "--lambda-c",
    "1",
    "--upres-factor",
    "4",
    "--set",
    "iterations_first=10",
    "--set",
    "iterations=3",
    "--threads",
    "2",
];

/// Coarse frame `f`: a ball of ~7k particles moving along +x.
fn ball_frame(f: i64) -> CoarseFrame {
    common::moving_ball(f, 6.0)
}

fn upres(args: &[String]) -> Output {
    bin().args(args).output().unwrap()
}

/// The input frames as VDB points (so that reading goes through the reader processes).
fn inputs() -> &'static Path {
    static DIR: std::sync::OnceLock<tempfile::TempDir> = std::sync::OnceLock::new();
    DIR.get_or_init(|| {
        let d = tempfile::tempdir().unwrap();
        for f in 1..=FRAMES {
            let ply = d.path().join(format!("in.{f:04}.ply"));
            write_coarse_ply(&ply, &ball_frame(f)).unwrap();
            let vdb = d.path().join(format!("in.{f:04}.vdb"));
            ok(&upres(&["convert".into(), s(&ply), s(&vdb)]));
            fs::remove_file(&ply).unwrap();
        }
        d
    })
    .path()
}

/// `upres run` writing points, level sets, meshes and checkpoints into `out`.
fn run_args(out: &Path, extra: &[&str]) -> Vec<String> {
    run_args_from(inputs(), out, extra)
}

/// [`run_args`] reading the frames in `input_dir`.
fn run_args_from(input_dir: &Path, out: &Path, extra: &[&str]) -> Vec<String> {
    let mut a: Vec<String> = vec![
        "run".into(),
        s(&input_dir.join("in.$F4.vdb")),
        "--points-out".into(),
        s(&out.join("surf/s.$F4.ply")),
        "--levelset-out".into(),
        s(&out.join("ls/l.$F4.vdb")),
        "--mesh-out".into(),
        s(&out.join("mesh/m.$F4.obj")),
        "--state".into(),
        s(&out.join("state")),
    ];
    a.extend(FAST.iter().chain(extra).map(|x| x.to_string()));
    a
}

/// Every file under `dir` (relative path → contents).
fn files(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(root: &Path, d: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for e in fs::read_dir(d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                out.insert(
                    p.strip_prefix(root).unwrap().to_path_buf(),
                    fs::read(&p).unwrap(),
                );
            }
        }
    }
    let mut m = BTreeMap::new();
    walk(dir, dir, &mut m);
    m
}

fn temporaries(dir: &Path) -> Vec<PathBuf> {
    files(dir)
        .into_keys()
        .filter(|p| {
            let n = p.file_name().unwrap().to_string_lossy();
            n.starts_with('.') && n.contains(".tmp.")
        })
        .collect()
}

/// Reader processes still alive whose job names a file under `dir`.
fn readers_of(dir: &Path) -> Vec<String> {
    let needle = s(dir);
    let mut v = Vec::new();
    for e in fs::read_dir("/proc").unwrap().flatten() {
        if let Ok(cmd) = fs::read(e.path().join("cmdline")) {
            let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
            if cmd.contains("__vdb-worker") && cmd.contains(&needle) {
                v.push(cmd);
            }
        }
    }
    v
}

/// The uninterrupted run, once.
fn reference() -> &'static BTreeMap<PathBuf, Vec<u8>> {
    static REF: std::sync::OnceLock<(tempfile::TempDir, BTreeMap<PathBuf, Vec<u8>>)> =
        std::sync::OnceLock::new();
    &REF.get_or_init(|| {
        let d = tempfile::tempdir().unwrap();
        ok(&upres(&run_args(d.path(), &[])));
        let f = files(d.path());
        assert_eq!(f.len(), 4 * FRAMES as usize, "{:?}", f.keys());
        (d, f)
    })
    .1
}

fn send(child: &Child, sig: i32) {
    // SAFETY: kill(2) on our own child, which has not been reaped.
    assert_eq!(unsafe { libc::kill(child.id() as i32, sig) }, 0);
}

/// Starts `args` with -vv and sends `signals[0]` as soon as the `nth` stderr line containing
/// `trigger` appears; each further signal as soon as upres has acknowledged the first one
/// (two equal signals pending at once would merge into one). Returns the exit code and stderr.
fn interrupt(args: &[String], trigger: &str, nth: usize, signals: &[i32]) -> (Option<i32>, String) {
    let mut child = bin()
        .arg("-vv")
        .args(args)
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let err = child.stderr.take().unwrap();
    let mut log = String::new();
    let mut seen = 0;
    let mut sent = 0;
    for line in BufReader::new(err).lines() {
        let line = line.unwrap();
        log.push_str(&line);
        log.push('\n');
        let next = if sent == 0 {
            seen += line.contains(trigger) as usize;
            line.contains(trigger) && seen == nth
        } else {
            sent < signals.len() && line.contains("received: stopping at the next safe point")
        };
        if next {
            send(&child, signals[sent]);
            sent += 1;
        }
    }
    let status = child.wait().unwrap();
    assert_eq!(
        sent,
        signals.len(),
        "`{trigger}` #{nth}: not every signal was sent:\n{log}"
    );
    (status.code(), log)
}

/// The frame a stop report says the run stopped after.
fn stopped_after(log: &str) -> Option<i64> {
    let at = log.find("after frame ")? + "after frame ".len();
    log[at..]
        .split(|c: char| !c.is_ascii_digit())
        .next()?
        .parse()
        .ok()
}

/// One interrupted run, then `--resume`: the stop is reported, nothing is left behind, and
/// the resumed output equals the uninterrupted one byte for byte.
fn stop_and_resume(trigger: &str, nth: usize, signals: &[i32]) {
    let expect = reference();
    let d = tempfile::tempdir().unwrap();
    // A copy of the inputs of its own: the reader processes of this run are then those whose
    // job names it (tests run in parallel).
    let src = tempfile::tempdir().unwrap();
    for e in fs::read_dir(inputs()).unwrap().flatten() {
        fs::copy(e.path(), src.path().join(e.file_name())).unwrap();
    }
    let args = run_args_from(src.path(), d.path(), &[]);
    let t = Instant::now();
    let (code, log) = interrupt(&args, trigger, nth, signals);
    let last = *signals.last().unwrap();
    let want = 128 + last;
    assert_eq!(code, Some(want), "{log}");
    assert!(
        temporaries(d.path()).is_empty(),
        "{:?}\n{log}",
        temporaries(d.path())
    );
    assert!(
        readers_of(src.path()).is_empty(),
        "{:?}",
        readers_of(src.path())
    );
    let name = if last == libc::SIGINT {
        "SIGINT"
    } else {
        "SIGTERM"
    };
    if signals.len() == 1 {
        // Stopped at a safe point: the report says where and how to go on.
        let after = stopped_after(&log).unwrap_or_else(|| panic!("no stop report:\n{log}"));
        assert!(
            log.contains(&format!("upres: stopped by {name} after frame {after}")),
            "{log}"
        );
        assert!(log.contains("--resume"), "{log}");
        assert!((1..FRAMES).contains(&after), "{log}");
        // The checkpoint of that frame is kept, none of a later one exists.
        let state = d.path().join("state");
        assert!(
            state.join(format!("state.{after:06}.upst")).is_file(),
            "{log}"
        );
        assert!(!state.join(format!("state.{:06}.upst", after + 1)).exists());
        println!(
            "{name} at `{trigger}` #{nth}: stopped after frame {after} in {:.2} s",
            t.elapsed().as_secs_f64()
        );
    } else {
        assert!(
            log.contains(&format!("second {name}: exiting at once")),
            "{log}"
        );
        println!(
            "{name} twice at `{trigger}` #{nth}: exited in {:.2} s",
            t.elapsed().as_secs_f64()
        );
    }
    // Every file under a final name is complete: the resume takes up and ends identical.
    let r = upres(&run_args_from(src.path(), d.path(), &["--resume"]));
    ok(&r);
    let got = files(d.path());
    assert_eq!(
        got.keys().collect::<Vec<_>>(),
        expect.keys().collect::<Vec<_>>()
    );
    for (k, v) in expect {
        assert!(got[k] == *v, "{} differs after the resume", k.display());
    }
}

// Triggers, with -vv: the info line "frame F: N coarse -> ..." ends frame F (reading of the
// next one starts); "band densities prepared" comes early in the engine step (the surface
// maintenance follows); "level set: N voxels from ..." ends the band (OpenVDB grid and file
// follow); "level set file" ends that file (the mesh follows).

#[test]
fn sigterm_while_reading() {
    stop_and_resume(" coarse -> ", 2, &[libc::SIGTERM]);
}

#[test]
fn sigint_while_reading() {
    stop_and_resume(" coarse -> ", 3, &[libc::SIGINT]);
}

#[test]
fn sigterm_during_the_engine_step() {
    stop_and_resume("band densities prepared", 3, &[libc::SIGTERM]);
}

#[test]
fn sigint_during_the_engine_step() {
    stop_and_resume("band densities prepared", 2, &[libc::SIGINT]);
}

#[test]
fn sigterm_during_the_level_set() {
    stop_and_resume("voxels from", 3, &[libc::SIGTERM]);
}

#[test]
fn sigint_during_the_level_set() {
    stop_and_resume("voxels from", 2, &[libc::SIGINT]);
}

#[test]
fn sigterm_while_writing_the_mesh() {
    stop_and_resume("level set file", 2, &[libc::SIGTERM]);
}

#[test]
fn sigint_while_writing_the_mesh() {
    stop_and_resume("level set file", 3, &[libc::SIGINT]);
}

#[test]
fn second_signal_exits_at_once() {
    // Sent early in the first frame's engine step (its ten iterations take tenths of a second
    // without a safe point), so that the second signal comes before the first stop.
    stop_and_resume(
        "band densities prepared",
        1,
        &[libc::SIGTERM, libc::SIGTERM],
    );
    stop_and_resume("band densities prepared", 1, &[libc::SIGINT, libc::SIGINT]);
    stop_and_resume("band densities prepared", 1, &[libc::SIGTERM, libc::SIGINT]);
}

/// A pid that no longer exists.
fn dead_pid() -> u32 {
    let mut c = Command::new("true").spawn().unwrap();
    let pid = c.id();
    c.wait().unwrap();
    pid
}

#[test]
fn stale_temporaries_of_dead_runs_are_removed_on_resume_and_fresh_runs() {
    let expect = reference();
    let d = tempfile::tempdir().unwrap();
    // A run killed with SIGKILL in the middle of frame 3's level set leaves its litter.
    let args = run_args(d.path(), &[]);
    let (code, log) = interrupt(&args, "voxels from", 3, &[libc::SIGKILL]);
    assert_eq!(code, None, "{log}");
    // Plus the temporaries of other killed writers (a dead process), one of a live process
    // (this test), and one of a dead process for a file this run does not write.
    let dead = dead_pid();
    let me = std::process::id();
    let plant = |rel: &str| {
        let p = d.path().join(rel);
        fs::create_dir_all(p.parent().unwrap()).unwrap();
        fs::write(&p, b"partial").unwrap();
        p
    };
    let stale = [
        plant(&format!("ls/.l.0004.vdb.tmp.{dead}.7")),
        plant(&format!("surf/.s.0005.ply.tmp.{dead}.1")),
        plant(&format!("state/.state.000004.upst.tmp.{dead}.3")),
    ];
    let live = plant(&format!("mesh/.m.0004.obj.tmp.{me}.2"));
    let other = plant(&format!("ls/.l.0099.vdb.tmp.{dead}.9"));
    let before = temporaries(d.path());
    assert!(before.len() >= 5, "{before:?}");

    let r = upres(&{
        let mut a = run_args(d.path(), &["--resume"]);
        a.insert(0, "-v".into());
        a
    });
    ok(&r);
    let log = stderr(&r);
    for p in &stale {
        assert!(!p.exists(), "{} left", p.display());
        assert!(log.contains(&format!("removed {}", p.display())), "{log}");
    }
    assert!(live.exists() && other.exists());
    let mut left = temporaries(d.path());
    left.sort();
    let mut want = vec![
        live.strip_prefix(d.path()).unwrap().to_path_buf(),
        other.strip_prefix(d.path()).unwrap().to_path_buf(),
    ];
    want.sort();
    assert_eq!(
        left, want,
        "the SIGKILLed run's litter is gone, the rest stays"
    );
    fs::remove_file(&live).unwrap();
    fs::remove_file(&other).unwrap();
    assert!(files(d.path()) == *expect, "the resumed run differs");

    // A fresh run cleans up too.
    let f = tempfile::tempdir().unwrap();
    let p = f
        .path()
        .join("surf")
        .join(format!(".s.0001.ply.tmp.{dead}.4"));
    fs::create_dir_all(p.parent().unwrap()).unwrap();
    fs::write(&p, b"x").unwrap();
    ok(&upres(&run_args(f.path(), &["--frames", "1-2"])));
    assert!(!p.exists());
    assert!(temporaries(f.path()).is_empty());
}

fn surface_args(points: &Path, out: &Path, extra: &[&str]) -> Vec<String> {
    let mut a: Vec<String> = vec![
        "surface".into(),
        s(&points.join("surf/s.$F4.ply")),
        "--levelset-out".into(),
        s(&out.join("l.$F4.vdb")),
        "--mesh-out".into(),
        s(&out.join("m.$F4.ply")),
        "--lambda-c".into(),
        "1".into(),
        "--upres-factor".into(),
        "4".into(),
        "--frames".into(),
        format!("1-{FRAMES}"),
    ];
    a.extend(extra.iter().map(|x| x.to_string()));
    a
}

#[test]
fn surface_chunks_stop_cleanly_and_skip_complete_frames() {
    // The surface points of an uninterrupted run.
    let pts = tempfile::tempdir().unwrap();
    ok(&upres(&run_args(pts.path(), &[])));
    let full = tempfile::tempdir().unwrap();
    ok(&upres(&surface_args(pts.path(), full.path(), &[])));
    let expect = files(full.path());
    assert_eq!(expect.len(), 2 * FRAMES as usize);

    for sig in [libc::SIGTERM, libc::SIGINT] {
        let d = tempfile::tempdir().unwrap();
        let args = surface_args(pts.path(), d.path(), &[]);
        let (code, log) = interrupt(&args, "voxels from", 3, &[sig]);
        assert_eq!(code, Some(128 + sig), "{log}");
        assert!(log.contains("--skip-existing"), "{log}");
        let after = stopped_after(&log).unwrap_or_else(|| panic!("no stop report:\n{log}"));
        assert!(temporaries(d.path()).is_empty());
        let done = files(d.path());
        assert!(done.len() >= 2 * after as usize, "{log}");
        // A re-run with --skip-existing does only what is missing.
        let r = upres(&{
            let mut a = surface_args(pts.path(), d.path(), &["--skip-existing"]);
            a.insert(0, "-v".into());
            a
        });
        ok(&r);
        let log2 = stderr(&r);
        assert!(
            log2.contains(&format!("skipping {after} frames")) || after == 0,
            "{log2}"
        );
        assert!(
            files(d.path()) == expect,
            "the chunk differs after the re-run"
        );
    }

    // A damaged output is redone; complete ones are skipped.
    let d = tempfile::tempdir().unwrap();
    ok(&upres(&surface_args(pts.path(), d.path(), &[])));
    let ls = d.path().join("l.0002.vdb");
    let len = fs::metadata(&ls).unwrap().len();
    let f = fs::OpenOptions::new().write(true).open(&ls).unwrap();
    f.set_len(len / 2).unwrap();
    drop(f);
    let mesh = d.path().join("m.0004.ply");
    let len = fs::metadata(&mesh).unwrap().len();
    let f = fs::OpenOptions::new().write(true).open(&mesh).unwrap();
    f.set_len(len - 3).unwrap();
    drop(f);
    fs::remove_file(d.path().join("m.0005.ply")).unwrap();
    let r = upres(&{
        let mut a = surface_args(pts.path(), d.path(), &["--skip-existing"]);
        a.insert(0, "-v".into());
        a
    });
    ok(&r);
    let log = stderr(&r);
    assert!(log.contains("l.0002.vdb is not complete"), "{log}");
    assert!(log.contains("m.0004.ply is not complete"), "{log}");
    assert!(
        log.contains("skipping 2 frames whose outputs are complete: 1, 3"),
        "{log}"
    );
    assert!(log.contains("3 frames surfaced (2 skipped"), "{log}");
    assert!(files(d.path()) == expect);
}
