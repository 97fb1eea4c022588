//! The C ABI (`libupres.so`, `include/upres.h`) tested from the outside: header drift, the
//! library's dynamic dependencies and symbols, a C program built with the system compiler,
//! and real CPython driving the ctypes package in `houdini_scripts/`.

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn generated_header() -> String {
    let root = root();
    let config = cbindgen::Config::from_file(root.join("cbindgen.toml")).expect("cbindgen.toml");
    let mut out = Vec::new();
    cbindgen::Builder::new()
        .with_config(config)
        .with_src(root.join("src/capi.rs"))
        .generate()
        .expect("cbindgen generates the header")
        .write(&mut out);
    String::from_utf8(out).expect("UTF-8 header")
}

#[test]
fn header_is_up_to_date() {
    let fresh = generated_header();
    let path = root().join("include/upres.h");
    if std::env::var_os("UPRES_BLESS_HEADER").is_some() {
        std::fs::write(&path, &fresh).unwrap();
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed == fresh,
        "include/upres.h differs from what cbindgen generates from src/capi.rs; regenerate it \
         with `UPRES_BLESS_HEADER=1 cargo test --test capi header` and commit it"
    );
}

/// The panic hook is a test-only feature (`test-hooks`): the public header does not name it.
#[test]
fn header_leaves_out_the_test_panic_hook() {
    let header = std::fs::read_to_string(root().join("include/upres.h")).unwrap();
    assert!(
        !header.contains(upres::capi::UPRES_TEST_PANIC_ENV) && !header.contains("UPRES_TEST_"),
        "include/upres.h mentions the test-only panic hook"
    );
}

#[test]
fn version_macros_match_cargo_toml() {
    use upres::capi::*;
    let v = format!("{UPRES_VERSION_MAJOR}.{UPRES_VERSION_MINOR}.{UPRES_VERSION_PATCH}");
    assert_eq!(v, env!("CARGO_PKG_VERSION"));
    // SAFETY: a static NUL-terminated string.
    let lib = unsafe { std::ffi::CStr::from_ptr(upres_version()) };
    assert_eq!(lib.to_str().unwrap(), env!("CARGO_PKG_VERSION"));
    assert_eq!(upres_abi_version(), UPRES_ABI_VERSION);
    // The header carries the same numbers (it is generated, and checked for drift above).
    let header = std::fs::read_to_string(root().join("include/upres.h")).unwrap();
    for (name, value) in [
        ("UPRES_VERSION_MAJOR", UPRES_VERSION_MAJOR),
        ("UPRES_VERSION_MINOR", UPRES_VERSION_MINOR),
        ("UPRES_VERSION_PATCH", UPRES_VERSION_PATCH),
        ("UPRES_ABI_VERSION", UPRES_ABI_VERSION),
    ] {
        assert!(
            header.contains(&format!("#define {name} {value}\n")),
            "{name} {value} not in the header"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// The built library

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
fn library() -> &'static Path {
    static LIB: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    LIB.get_or_init(|| {
        let exe = std::env::current_exe().unwrap();
        // target/<profile>/deps/capi-<hash>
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
        let mut cmd = std::process::Command::new(cargo);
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

fn run(cmd: &mut std::process::Command) -> (bool, String, String) {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("cannot run {cmd:?}: {e}"));
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Shared libraries of the C runtime, all `libupres.so` may depend on.
const SYSTEM_C_LIBS: &[&str] = &[
    "libc.so.6",
    "libm.so.6",
    "libgcc_s.so.1",
    "ld-linux-x86-64.so.2",
    "ld-linux-aarch64.so.1",
    "libpthread.so.0",
    "libdl.so.2",
    "librt.so.1",
];

/// Checks one built `libupres.so`: no OpenVDB/TBB/C++ runtime in its NEEDED entries, no C++
/// symbols among its undefined dynamic symbols, and exactly the header's functions exported.
fn check_library(lib: &Path) {
    let (ok, dynamic, err) = run(std::process::Command::new("readelf").arg("-d").arg(lib));
    assert!(ok, "readelf -d failed: {err}");
    let needed: Vec<String> = dynamic
        .lines()
        .filter(|l| l.contains("(NEEDED)"))
        .filter_map(|l| Some(l.split('[').nth(1)?.trim_end_matches(']').to_string()))
        .collect();
    assert!(
        !needed.is_empty(),
        "no NEEDED entries parsed from:\n{dynamic}"
    );
    for n in &needed {
        let lower = n.to_ascii_lowercase();
        for bad in [
            "openvdb", "tbb", "stdc++", "c++", "boost", "blosc", "imath", "half",
        ] {
            assert!(!lower.contains(bad), "{} depends on {n}", lib.display());
        }
        assert!(
            SYSTEM_C_LIBS.contains(&n.as_str()),
            "{} depends on {n}, which is not a C runtime library: a host such as Houdini \
             must be able to load libupres.so without it",
            lib.display()
        );
    }

    let (ok, undefined, err) = run(std::process::Command::new("nm")
        .args(["-D", "--undefined-only"])
        .arg(lib));
    assert!(ok, "nm failed: {err}");
    for sym in undefined.split_whitespace().filter(|s| s.len() > 1) {
        let sym = sym.split('@').next().unwrap();
        assert!(
            !sym.starts_with("_Z"),
            "{} needs the C++-mangled symbol {sym}",
            lib.display()
        );
        assert!(
            !(sym.starts_with("__cxa_") || sym.starts_with("__gxx_"))
                || sym == "__cxa_finalize"
                || sym == "__cxa_thread_atexit_impl",
            "{} needs the C++ runtime symbol {sym}",
            lib.display()
        );
    }

    let (ok, defined, err) = run(std::process::Command::new("nm")
        .args(["-D", "--defined-only"])
        .arg(lib));
    assert!(ok, "nm failed: {err}");
    let mut exported: Vec<&str> = defined
        .lines()
        .filter_map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            (f.len() == 3 && f[1] == "T").then_some(f[2])
        })
        .collect();
    exported.sort_unstable();
    let header = std::fs::read_to_string(root().join("include/upres.h")).unwrap();
    // Every identifier directly followed by `(`.
    let mut declared: Vec<&str> = header
        .split('(')
        .filter_map(|before| {
            let start = before
                .rfind(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
                .map_or(0, |i| i + 1);
            Some(&before[start..]).filter(|w| w.starts_with("upres_"))
        })
        .collect();
    declared.sort_unstable();
    declared.dedup();
    assert_eq!(
        exported, declared,
        "the functions exported by libupres.so and declared in include/upres.h differ"
    );
}

#[test]
fn library_has_no_openvdb_tbb_or_cxx_dependencies() {
    let lib = library();
    check_library(lib);
    // A release build made earlier in the same target directory must pass too.
    let exe = std::env::current_exe().unwrap();
    let target_dir = exe.ancestors().nth(3).unwrap(); // target/<profile>/deps/capi-<hash>
    let release = target_dir.join("release/libupres.so");
    if release.is_file() && release != lib {
        check_library(&release);
    }
    println!(
        "checked {} (and a release build: {})",
        lib.display(),
        release.is_file()
    );
}

#[test]
fn the_dependency_check_rejects_a_cxx_library() {
    // The check above must be able to fail: a small C++ shared library (std::string, so it
    // needs libstdc++ and C++-mangled symbols) is refused.
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("cxx.cpp");
    std::fs::write(
        &src,
        "#include <string>\nextern \"C\" unsigned long upres_version() { \
         static std::string s(\"x\"); s += \"y\"; return s.size(); }\n",
    )
    .unwrap();
    let so = dir.path().join("libcxx.so");
    let cxx = std::env::var("CXX").unwrap_or_else(|_| "c++".into());
    let (ok, out, err) = run(std::process::Command::new(&cxx)
        .args(["-shared", "-fPIC", "-o"])
        .arg(&so)
        .arg(&src));
    assert!(ok, "{cxx} failed:\n{out}\n{err}");
    let verdict = std::panic::catch_unwind(|| check_library(&so));
    let msg = verdict.expect_err("a C++ library passed the check");
    let msg = msg.downcast_ref::<String>().cloned().unwrap_or_default();
    assert!(msg.contains("libstdc++"), "{msg}");
}

// ---------------------------------------------------------------------------------------------
// The C program

fn compile_c_test(dir: &Path) -> PathBuf {
    compile_c_program(dir, &[])
}

/// tests/c/capi_test.c built with the system C compiler (and `extra` flags) against this
/// build's libupres.so.
fn compile_c_program(dir: &Path, extra: &[&str]) -> PathBuf {
    let lib_dir = library().parent().unwrap();
    let exe = dir.join(if extra.is_empty() {
        "capi_test"
    } else {
        "capi_test_sanitized"
    });
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    let (ok, out, err) = run(std::process::Command::new(&cc)
        .args([
            "-std=c99",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-pedantic",
            "-O1",
            "-pthread",
        ])
        .arg(format!(
            "-DUPRES_TEST_PANIC_ENV=\"{}\"",
            upres::capi::UPRES_TEST_PANIC_ENV
        ))
        .args(extra)
        .arg("-I")
        .arg(root().join("include"))
        .arg(root().join("tests/c/capi_test.c"))
        .arg("-o")
        .arg(&exe)
        .arg("-L")
        .arg(lib_dir)
        .arg(format!("-Wl,-rpath,{}", lib_dir.display()))
        // DT_RPATH, which the loader searches before LD_LIBRARY_PATH: cargo test's
        // LD_LIBRARY_PATH holds target/<profile>, where a plain `cargo build` leaves a
        // libupres.so without the test hook.
        .arg("-Wl,--disable-new-dtags")
        .args(["-lupres", "-lm"]));
    assert!(ok, "{cc} failed:\n{out}\n{err}");
    exe
}

#[test]
fn c_program_runs_a_scene_and_gets_status_codes() {
    let dir = tempfile::tempdir().unwrap();
    let exe = compile_c_test(dir.path());
    let t = std::time::Instant::now();
    let (ok, out, err) = run(std::process::Command::new(&exe)
        .arg("scene")
        .arg(dir.path()));
    println!("{out}");
    assert!(ok, "C test failed:\n{out}\n{err}");
    assert!(out.contains(&format!("version {} abi", env!("CARGO_PKG_VERSION"))));
    for what in [
        "ok creation errors",
        "ok step and collider errors",
        "ok output errors",
        "ok checkpoints",
        "ok scene",
    ] {
        assert!(out.contains(what), "missing `{what}` in:\n{out}");
    }
    assert_eq!(out.matches("\nframe ").count(), 5, "{out}");
    println!("C scene: {:.2} s", t.elapsed().as_secs_f64());
}

#[test]
fn c_program_sees_a_panic_as_upres_panic_and_keeps_running() {
    let dir = tempfile::tempdir().unwrap();
    let exe = compile_c_test(dir.path());
    let (ok, out, err) = run(std::process::Command::new(&exe)
        .arg("panic")
        .env_remove(upres::capi::UPRES_TEST_PANIC_ENV));
    println!("{out}");
    assert!(ok, "C panic test failed:\n{out}\n{err}");
    assert!(out.contains("panic message: internal error (panic) in libupres: test-only panic hook"));
    assert!(out.contains("ok panic"), "{out}");
}

#[test]
fn c_program_refuses_damaged_checkpoints_and_frees_after_errors() {
    let dir = tempfile::tempdir().unwrap();
    let exe = compile_c_test(dir.path());
    let (ok, out, err) = run(std::process::Command::new(&exe)
        .arg("states")
        .arg(dir.path()));
    println!("{out}");
    assert!(ok, "C states test failed:\n{out}\n{err}");
    assert!(
        out.contains("ok damaged checkpoints (100 truncated, 100 edited, all refused)"),
        "{out}"
    );
    assert!(out.contains("ok checkpoint of other parameters"), "{out}");
    assert!(out.contains("ok free after errors"), "{out}");
}

#[test]
fn c_program_drives_two_engines_from_two_threads() {
    let dir = tempfile::tempdir().unwrap();
    let exe = compile_c_test(dir.path());
    let (ok, out, err) = run(std::process::Command::new(&exe).arg("threads"));
    println!("{out}");
    assert!(ok, "C threads test failed:\n{out}\n{err}");
    assert!(out.contains("ok two engines in two threads"), "{out}");
}

/// Every mode of the C program built with AddressSanitizer (with its leak checker) and
/// UndefinedBehaviorSanitizer: any report fails the run.
#[test]
fn c_program_is_clean_under_address_and_undefined_sanitizers() {
    let dir = tempfile::tempdir().unwrap();
    let exe = compile_c_program(
        dir.path(),
        &[
            "-fsanitize=address,undefined",
            "-fno-sanitize-recover=all",
            "-fno-omit-frame-pointer",
            "-g",
        ],
    );
    let modes: [&[&str]; 4] = [&["scene"], &["panic"], &["states"], &["threads"]];
    for mode in modes {
        let mut cmd = std::process::Command::new(&exe);
        cmd.args(mode)
            .env(
                "ASAN_OPTIONS",
                "detect_leaks=1:abort_on_error=0:exitcode=86",
            )
            .env(
                "UBSAN_OPTIONS",
                "print_stacktrace=1:halt_on_error=1:exitcode=87",
            )
            .env_remove(upres::capi::UPRES_TEST_PANIC_ENV);
        if mode[0] != "panic" && mode[0] != "threads" {
            cmd.arg(dir.path());
        }
        let (ok, out, err) = run(&mut cmd);
        println!(
            "{}: {}",
            mode[0],
            out.lines().filter(|l| l.starts_with("ok ")).count()
        );
        assert!(
            ok,
            "capi_test {} under the sanitizers:\n{out}\n{err}",
            mode[0]
        );
        assert!(!err.contains("Sanitizer"), "{err}");
        assert!(out.contains("ok "), "{out}");
    }
}

#[test]
fn header_compiles_as_cxx() {
    let cxx = std::env::var("CXX").unwrap_or_else(|_| "c++".into());
    let (ok, out, err) = run(std::process::Command::new(&cxx)
        .args([
            "-x",
            "c++",
            "-std=c++11",
            "-fsyntax-only",
            "-Wall",
            "-Wextra",
            "-Werror",
        ])
        .arg(root().join("include/upres.h")));
    assert!(ok, "{cxx} rejects include/upres.h:\n{out}\n{err}");
}

// ---------------------------------------------------------------------------------------------
// Real CPython through the ctypes package in houdini_scripts/python

fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("UPRES_TEST_PYTHON") {
        return p.into();
    }
    // Debian's interpreter comes with Debian's numpy (python3-numpy, scripts/setup-debian.sh).
    if Path::new("/usr/bin/python3").is_file() {
        return "/usr/bin/python3".into();
    }
    "python3".into()
}

/// Runs `tests/python/<script>` with the package on PYTHONPATH and this build's library.
fn run_python(script: &str, args: &[&std::ffi::OsStr]) -> String {
    let py = python();
    let paths = std::env::join_paths([
        root().join("houdini_scripts/python"),
        root().join("tests/python"),
    ])
    .unwrap();
    let t = std::time::Instant::now();
    let (ok, out, err) = run(std::process::Command::new(&py)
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

fn write_f32s(path: &Path, v: impl IntoIterator<Item = f32>) {
    let b: Vec<u8> = v.into_iter().flat_map(f32::to_le_bytes).collect();
    std::fs::write(path, b).unwrap();
}

fn surface_bytes(s: &upres::SurfaceFrame) -> Vec<u8> {
    let mut b = (s.len() as u64).to_le_bytes().to_vec();
    for v in [&s.positions, &s.rest, &s.normals] {
        b.extend(
            v.iter()
                .flat_map(|x| x.iter().flat_map(|c| c.to_le_bytes())),
        );
    }
    for v in [&s.wave, &s.curvature, &s.amp] {
        b.extend(v.iter().flat_map(|x| x.to_le_bytes()));
    }
    b.extend(s.ids.iter().flat_map(|x| x.to_le_bytes()));
    b
}

#[test]
fn python_binding_matches_the_rust_api_bit_for_bit() {
    use std::sync::Arc;
    use upres::obstacles::{BoxSolid, GridSdf, Plane, SphereSolid};
    use upres::Vec3;

    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let lc = 0.1f32;
    let frames = 4usize;
    // Only upres_params fields, so that both the JSON and the struct route can take them.
    let params_json = r#"{"lambda_c": 0.1, "upres_factor": 3.0, "iterations_first": 10,
        "wave_speed": 6.0, "seed_amplitude": 0.2, "octaves": 3, "fps": 30.0}"#;
    std::fs::write(d.join("params.json"), params_json).unwrap();
    std::fs::write(d.join("meta.json"), format!("{{\"frames\": {frames}}}")).unwrap();
    // Colliders: a floor, a sphere and a box beside the liquid, and an SDF grid of a lower
    // floor (positive above y = -0.6).
    let (nx, ny, nz) = (11usize, 8usize, 11usize);
    let (origin, voxel) = ([-0.5f32, -0.7, -0.5], 0.1f32);
    let mut sdf = Vec::with_capacity(nx * ny * nz);
    for _z in 0..nz {
        for y in 0..ny {
            for _x in 0..nx {
                sdf.push(origin[1] + voxel * y as f32 + 0.6);
            }
        }
    }
    write_f32s(&d.join("sdf.f32"), sdf.iter().copied());
    std::fs::write(
        d.join("colliders.json"),
        format!(
            r#"{{"planes": [{{"point": [0, -0.45, 0], "normal": [0, 1, 0]}}],
                "spheres": [{{"center": [0.5, 0, 0], "radius": 0.15}}],
                "boxes": [{{"min": [-0.8, -0.2, -0.2], "max": [-0.4, 0.2, 0.2]}}],
                "sdf": {{"origin": {origin:?}, "voxel": {voxel}, "dims": [{nx}, {ny}, {nz}],
                         "file": "sdf.f32"}}}}"#
        ),
    )
    .unwrap();

    // A ball falling and drifting sideways, with ids and velocities.
    let base = upres::scene::ball(Vec3::zeros(), 0.3, lc);
    let vel = Vec3::new(0.3, -1.2, 0.0);
    let coarse: Vec<upres::CoarseFrame> = (0..frames)
        .map(|k| {
            let mut f = upres::scene::translated(&base, vel * (k as f32 / 30.0));
            f.velocities = Some(vec![vel; f.len()]);
            f
        })
        .collect();
    for (k, f) in coarse.iter().enumerate() {
        write_f32s(
            &d.join(format!("pos_{k}.f32")),
            f.positions.iter().flat_map(|p| [p.x, p.y, p.z]),
        );
        write_f32s(
            &d.join(format!("vel_{k}.f32")),
            f.velocities
                .as_ref()
                .unwrap()
                .iter()
                .flat_map(|p| [p.x, p.y, p.z]),
        );
        let ids: Vec<u8> = f
            .ids
            .as_ref()
            .unwrap()
            .iter()
            .flat_map(|i| i.to_le_bytes())
            .collect();
        std::fs::write(d.join(format!("ids_{k}.i64")), ids).unwrap();
    }

    // The Rust API on the same frames.
    let t = std::time::Instant::now();
    let params: upres::Params = serde_json::from_str(params_json).unwrap();
    let mut engine = upres::Engine::new(params).unwrap();
    engine.set_colliders(vec![
        Arc::new(Plane::new(
            Vec3::new(0.0, -0.45, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
        )),
        Arc::new(SphereSolid {
            center: Vec3::new(0.5, 0.0, 0.0),
            radius: 0.15,
        }),
        Arc::new(BoxSolid {
            min: Vec3::new(-0.8, -0.2, -0.2),
            max: Vec3::new(-0.4, 0.2, 0.2),
        }),
        Arc::new(GridSdf::new(Vec3::from(origin), voxel, [nx, ny, nz], sdf).unwrap()),
    ]);
    let mut rust = Vec::new();
    let mut counts = Vec::new();
    for f in &coarse {
        let s = engine.step(f).unwrap();
        counts.push(s.len());
        rust.extend(surface_bytes(&s));
    }
    println!(
        "Rust API: {:.2} s, points {counts:?}",
        t.elapsed().as_secs_f64()
    );
    assert!(counts.iter().all(|&n| n > 500), "{counts:?}");

    for mode in ["json", "struct"] {
        let out = d.join(format!("python_{mode}.bin"));
        run_python(
            "drive_engine.py",
            &[d.as_os_str(), out.as_os_str(), mode.as_ref()],
        );
        let py = std::fs::read(&out).unwrap();
        if let Some(at) = py.iter().zip(&rust).position(|(a, b)| a != b) {
            panic!("{mode}: Python output differs from Rust's at byte {at}");
        }
        assert_eq!(py.len(), rust.len(), "{mode}: output lengths differ");
    }
}

#[test]
fn python_binding_raises_errors_and_survives_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let out = run_python(
        "test_binding.py",
        &[dir.path().as_os_str(), env!("CARGO_PKG_VERSION").as_ref()],
    );
    assert!(out.contains("panic: internal error (panic) in libupres: test-only panic hook"));
    assert!(out.contains("ok binding"), "{out}");
}

#[test]
fn sop_glue_against_a_hou_stand_in() {
    // tests/python/fake_hou.py stands in for the `hou` calls of upres/sop.py; the library,
    // the ctypes package and numpy below it are real.
    let out = run_python("test_sop.py", &[]);
    assert!(
        out.contains("ok colliders") && out.contains("ok sop"),
        "{out}"
    );
}

#[test]
fn houdini_scripts_compile() {
    // The hython HDA builder cannot run without Houdini; it must at least be valid Python.
    let (ok, out, err) = run(std::process::Command::new(python())
        .args([
            "-c",
            "import sys\nfor f in sys.argv[1:]: compile(open(f).read(), f, 'exec')",
        ])
        .arg(root().join("houdini_scripts/tools/make_hda.py"))
        .arg(root().join("houdini_scripts/python/upres/sop.py"))
        .env("PYTHONDONTWRITEBYTECODE", "1"));
    assert!(ok, "{out}\n{err}");
    let package: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(root().join("houdini_scripts/upres.json")).unwrap(),
    )
    .expect("houdini_scripts/upres.json is JSON");
    assert!(
        package.to_string().contains("$HOUDINI_PACKAGE_PATH"),
        "{package}"
    );
}

#[test]
fn installed_package_finds_its_library() {
    // scripts/install-houdini.sh lays out the package; the binding then finds libupres.so
    // beside itself, without UPRES_LIBRARY.
    let dir = tempfile::tempdir().unwrap();
    let dest = dir.path().join("upres houdini"); // a space in the path, as artists' paths have
    let (ok, out, err) = run(std::process::Command::new("bash")
        .arg(root().join("scripts/install-houdini.sh"))
        .arg(&dest)
        .arg("--lib")
        .arg(library()));
    assert!(ok, "install failed:\n{out}\n{err}");
    for f in [
        "upres.json",
        "python/upres/__init__.py",
        "python/upres/binding.py",
        "python/upres/sop.py",
        "python/upres/lib/libupres.so",
        "tools/make_hda.py",
    ] {
        assert!(dest.join(f).is_file(), "{f} not installed");
    }
    let (ok, out, err) = run(std::process::Command::new(python())
        .args([
            "-c",
            "import upres; e = upres.Engine(lambda_c=0.1); print(upres.library_path()); \
             print(upres.version()); e.close()",
        ])
        .env("PYTHONPATH", dest.join("python"))
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .env_remove("UPRES_LIBRARY"));
    assert!(ok, "{out}\n{err}");
    assert!(
        out.contains(&format!(
            "{}\n{}",
            dest.join("python/upres/lib/libupres.so").display(),
            env!("CARGO_PKG_VERSION")
        )),
        "{out}"
    );
}

/// Not a test: measures a step through the C ABI (copy in, step, copy every attribute out)
/// against the Rust API on the same frames. Run it with
/// `cargo test --test capi measure -- --ignored --nocapture`.
#[test]
#[ignore]
fn measure_c_abi_overhead() {
    use upres::capi::*;
    let lc = 0.1f32;
    let frames = 6usize;
    let base = upres::scene::ball(upres::Vec3::zeros(), 1.2, lc);
    let vel = upres::Vec3::new(0.0, -1.0, 0.0);
    let coarse: Vec<upres::CoarseFrame> = (0..frames)
        .map(|k| {
            let mut f = upres::scene::translated(&base, vel * (k as f32 / 24.0));
            f.velocities = Some(vec![vel; f.len()]);
            f
        })
        .collect();
    let mut p = upres::Params::with_lambda_c(lc);
    p.upres_factor = Some(4.0);

    let mut engine = upres::Engine::new(p).unwrap();
    let mut rust = Vec::new();
    for f in &coarse {
        let t = std::time::Instant::now();
        let s = engine.step(f).unwrap();
        rust.push((t.elapsed().as_secs_f64(), s.len()));
    }

    let mut c = Vec::new();
    // SAFETY: every pointer is to live local storage of the announced size.
    unsafe {
        let mut cp = std::mem::MaybeUninit::<upres_params>::uninit();
        assert_eq!(
            upres_params_default(cp.as_mut_ptr()),
            upres_status::UPRES_OK
        );
        let mut cp = cp.assume_init();
        cp.lambda_c = lc;
        let mut e = std::ptr::null_mut();
        assert_eq!(upres_engine_new(&cp, &mut e), upres_status::UPRES_OK);
        for f in &coarse {
            let flat = |v: &[upres::Vec3]| -> Vec<f32> {
                v.iter().flat_map(|v| [v.x, v.y, v.z]).collect()
            };
            let pos = flat(&f.positions);
            let vel = flat(f.velocities.as_ref().unwrap());
            let ids = f.ids.as_ref().unwrap();
            let t = std::time::Instant::now();
            let st = upres_engine_step(
                e,
                pos.as_ptr(),
                vel.as_ptr(),
                ids.as_ptr(),
                std::ptr::null(),
                f.len(),
                0.0,
            );
            assert_eq!(st, upres_status::UPRES_OK);
            let t_step = t.elapsed().as_secs_f64();
            let mut n = 0usize;
            upres_engine_point_count(e, &mut n);
            let mut buf3 = vec![0f32; 3 * n];
            let mut buf1 = vec![0f32; n];
            let mut idb = vec![0u64; n];
            let t2 = std::time::Instant::now();
            for a in [
                UPRES_ATTRIBUTE_POSITION,
                UPRES_ATTRIBUTE_REST,
                UPRES_ATTRIBUTE_NORMAL,
            ] {
                upres_engine_copy_attribute(e, a, buf3.as_mut_ptr(), buf3.len());
            }
            for a in [
                UPRES_ATTRIBUTE_WAVE,
                UPRES_ATTRIBUTE_CURVATURE,
                UPRES_ATTRIBUTE_AMP,
            ] {
                upres_engine_copy_attribute(e, a, buf1.as_mut_ptr(), buf1.len());
            }
            upres_engine_copy_ids(e, idb.as_mut_ptr(), n);
            c.push((t_step, t2.elapsed().as_secs_f64(), n));
        }
        // The ABI layer alone: a step refused for its dt after the arrays were checked and
        // copied in (the engine stops at its first check).
        let f = &coarse[0];
        let flat =
            |v: &[upres::Vec3]| -> Vec<f32> { v.iter().flat_map(|v| [v.x, v.y, v.z]).collect() };
        let (pos, vel) = (flat(&f.positions), flat(f.velocities.as_ref().unwrap()));
        let ids = f.ids.as_ref().unwrap();
        let mut best = f64::MAX;
        for _ in 0..20 {
            let t = std::time::Instant::now();
            let st = upres_engine_step(
                e,
                pos.as_ptr(),
                vel.as_ptr(),
                ids.as_ptr(),
                std::ptr::null(),
                f.len(),
                -1.0,
            );
            best = best.min(t.elapsed().as_secs_f64());
            assert_eq!(st, upres_status::UPRES_INVALID_INPUT);
        }
        println!(
            "C ABI layer (checks + copy-in of {} particles): {:.5} s (best of 20)",
            f.len(),
            best
        );
        upres_engine_free(e);
    }
    println!("frame  particles  points  rust_step_s  c_step_s  c_copy_out_s");
    for k in 0..frames {
        println!(
            "{k:5}  {:9}  {:6}  {:11.4}  {:8.4}  {:12.5}",
            coarse[k].len(),
            rust[k].1,
            rust[k].0,
            c[k].0,
            c[k].1
        );
        assert_eq!(rust[k].1, c[k].2);
    }
    let r: f64 = rust.iter().skip(1).map(|x| x.0).sum();
    let cs: f64 = c.iter().skip(1).map(|x| x.0).sum();
    let co: f64 = c.iter().skip(1).map(|x| x.1).sum();
    println!(
        "frames 1..: Rust {r:.4} s, C step {cs:.4} s + copy-out {co:.5} s: (C step + copy-out) / Rust = {:.3}",
        (cs + co) / r
    );
}
