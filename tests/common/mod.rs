//! Helpers shared by the test files (`mod common;`): the `upres` binary, `libupres.so`,
//! Python, small coarse scenes and process output.

// Each test file uses a part of these.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use upres::io::ply::write_coarse_ply;
use upres::{scene, CoarseFrame, Vec3};

/// The repository's root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Fast settings for tiny scenes: λc = 1, up-res factor 3, few iterations.
pub const FAST: &[&str] = &[
    "--lambda-c",
    "1",
    "--upres-factor",
    "3",
    "--set",
    "iterations_first=10",
    "--set",
    "iterations=3",
];

/// The `upres` binary of this build, with the variables that change its logging, threads or
/// OpenVDB reader limits cleared, and no stdin.
pub fn upres_command() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_upres"));
    c.env_remove("RUST_LOG")
        .env_remove("RAYON_NUM_THREADS")
        .env_remove("UPRES_VDB_MEMORY_MB")
        .env_remove("UPRES_VDB_TIMEOUT")
        .stdin(Stdio::null());
    c
}

/// `upres ARGS` with `env` set (see [`upres_command`]).
pub fn upres_env(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut c = upres_command();
    c.args(args);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().unwrap()
}

/// `upres ARGS` (see [`upres_command`]).
pub fn upres(args: &[&str]) -> Output {
    upres_env(args, &[])
}

/// A process's standard error.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A process's standard output.
pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// A process's exit code (-1 when a signal ended it).
pub fn code(o: &Output) -> i32 {
    o.status.code().unwrap_or(-1)
}

/// Asserts that a process exited with 0.
pub fn ok(o: &Output) {
    assert_eq!(code(o), 0, "stderr: {}", stderr(o));
}

/// A path as a string argument.
pub fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

/// Runs `cmd`: (success, stdout, stderr).
pub fn run(cmd: &mut Command) -> (bool, String, String) {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("cannot run {cmd:?}: {e}"));
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Coarse frame `f` of a ball of radius `radius` (λc = 1) moving along +x at 2.4 λc per
/// second (0.1 λc per frame at 24 fps), with ids and velocities.
pub fn moving_ball(f: i64, radius: f32) -> CoarseFrame {
    let v = Vec3::new(2.4, 0.0, 0.0);
    let mut c = scene::ball(Vec3::zeros(), radius, 1.0);
    let t = f as f32 / 24.0;
    for p in &mut c.positions {
        *p += v * t;
    }
    c.velocities = Some(vec![v; c.len()]);
    c
}

/// Coarse frame `f` of a small ball (~500 particles) moving along +x, with ids and velocities.
pub fn ball_frame(f: i64) -> CoarseFrame {
    moving_ball(f, 2.5)
}

/// Writes frames `frames` of the small ball to `dir/in.NNNN.ply`.
pub fn write_frames(dir: &Path, frames: &[i64]) {
    for &f in frames {
        write_coarse_ply(&dir.join(format!("in.{f:04}.ply")), &ball_frame(f)).unwrap();
    }
}

// ---------------------------------------------------------------------------------------------
// libupres.so

/// Newest modification time of the files the library is built from.
fn newest_source() -> std::time::SystemTime {
    fn walk(dir: &Path, newest: &mut std::time::SystemTime) {
        for e in std::fs::read_dir(dir).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(&p, newest);
            } else if let Ok(t) = e.metadata().and_then(|m| m.modified()) {
                *newest = (*newest).max(t);
            }
        }
    }
    let mut newest = std::fs::metadata(root().join("Cargo.toml"))
        .and_then(|m| m.modified())
        .unwrap();
    walk(&root().join("src"), &mut newest);
    newest
}

/// `libupres.so` of this build with the test hook (feature `test-hooks`, which the panic tests
/// need): the cdylib that cargo built together with the rlib this test links (same target
/// directory, same profile). `cargo test` leaves it in `deps/` (only `cargo build` copies it
/// up to `target/<profile>/`); a plain `cargo build` writes the same file names without the
/// hook. When no copy is at least as new as the sources and has the hook, `cargo build --lib
/// --features test-hooks` brings one up to date.
pub fn library() -> &'static Path {
    static LIB: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    LIB.get_or_init(|| {
        let exe = std::env::current_exe().unwrap();
        // target/<profile>/deps/<test>-<hash>
        let deps = exe.parent().unwrap();
        let profile_dir = deps.parent().unwrap();
        let newest = newest_source();
        let fresh = |p: &Path| {
            std::fs::metadata(p)
                .and_then(|m| m.modified())
                .is_ok_and(|t| t >= newest)
        };
        // The hook reads this variable: its name is in the library only with the feature.
        let hooked = |p: &Path| {
            std::fs::read(p).is_ok_and(|b| {
                b.windows(b"UPRES_TEST_PANIC_IN_STEP".len())
                    .any(|w| w == b"UPRES_TEST_PANIC_IN_STEP")
            })
        };
        let candidates = [deps.join("libupres.so"), profile_dir.join("libupres.so")];
        if let Some(lib) = candidates.iter().find(|p| fresh(p) && hooked(p)) {
            return lib.clone();
        }
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        // The panic tests need the test hook, which `cargo test` turns on.
        cmd.args([
            "build",
            "--lib",
            "--features",
            "test-hooks",
            "--manifest-path",
        ])
        .arg(root().join("Cargo.toml"))
        .env("CARGO_TARGET_DIR", profile_dir.parent().unwrap());
        if profile_dir.file_name().is_some_and(|n| n == "release") {
            cmd.arg("--release");
        }
        let st = cmd.status().expect("run cargo build --lib");
        assert!(st.success(), "cargo build --lib failed");
        let lib = profile_dir.join("libupres.so");
        assert!(
            fresh(&lib) && hooked(&lib),
            "{} was not built",
            lib.display()
        );
        lib
    })
}

// ---------------------------------------------------------------------------------------------
// Python

/// The Python interpreter of the tests: `UPRES_TEST_PYTHON`, else Debian's `/usr/bin/python3`
/// (with Debian's numpy and pyopenvdb, scripts/setup-debian.sh), else `python3`.
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("UPRES_TEST_PYTHON") {
        return p.into();
    }
    if Path::new("/usr/bin/python3").is_file() {
        return "/usr/bin/python3".into();
    }
    "python3".into()
}

/// Runs `scripts/levelset_quality.py` on grid `surface` of `ls` with the arguments `args`.
pub fn levelset_quality<I, S>(ls: &Path, args: I) -> Output
where
    I: IntoIterator<Item = S>,
    S: AsRef<std::ffi::OsStr>,
{
    Command::new(python())
        .arg(root().join("scripts/levelset_quality.py"))
        .arg(ls)
        .args(["--grid", "surface"])
        .args(args)
        .output()
        .unwrap()
}

/// Runs `scripts/levelset_quality.py` on grid `surface` of `ls` with issue 23's smoothness
/// limits (mean normal turn at most 0.3°, p90 at most 0.6°, |∇φ| in [0.9, 1.1] at 99.5% of the
/// crossing voxels) and the `extra` arguments; returns whether the limits are met and the
/// script's output.
pub fn meets_smoothness_targets(ls: &Path, extra: &[&std::ffi::OsStr]) -> (bool, String) {
    let limits = [
        "--max-mean",
        "0.3",
        "--max-p90",
        "0.6",
        "--min-unit",
        "99.5",
    ];
    let args = limits
        .iter()
        .map(std::ffi::OsStr::new)
        .chain(extra.iter().copied());
    let q = levelset_quality(ls, args);
    let text = String::from_utf8_lossy(&q.stdout).to_string() + &String::from_utf8_lossy(&q.stderr);
    (q.status.success(), text)
}

/// Runs `tests/python/<script>` with the ctypes package of `houdini_scripts/python` on
/// PYTHONPATH and this build's library.
pub fn run_python(script: &str, args: &[&std::ffi::OsStr]) -> String {
    let py = python();
    let paths = std::env::join_paths([
        root().join("houdini_scripts/python"),
        root().join("tests/python"),
    ])
    .unwrap();
    let t = std::time::Instant::now();
    let (ok, out, err) = run(Command::new(&py)
        .arg(root().join("tests/python").join(script))
        .args(args)
        .env("UPRES_LIBRARY", library())
        .env("PYTHONPATH", paths)
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .env_remove(upres::capi::UPRES_TEST_PANIC_ENV));
    println!("{script} ({:.2} s):\n{out}", t.elapsed().as_secs_f64());
    assert!(
        ok,
        "{} {script} failed (python3 with numpy is installed by scripts/setup-debian.sh; \
         UPRES_TEST_PYTHON picks another interpreter):\n{out}\n{err}",
        py.display()
    );
    out
}
