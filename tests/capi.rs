//! The C ABI (`libupres.so`, `include/upres.h`) tested from the outside: header drift, the
//! library's dynamic dependencies and symbols, and a C program built with the system compiler.
//! Python and Houdini: tests/python.rs, tests/houdini.rs.

mod common;

use common::{library, root, run};
use std::path::{Path, PathBuf};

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
