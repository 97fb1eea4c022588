//! The Houdini package (`houdini_scripts/`) without Houdini: the SOP's glue against a stand-in
//! for `hou` (tests/python/fake_hou.py) over the real library and ctypes binding, the scripts
//! compile, and the installed package finds its library.

mod common;

use common::{library, python, root, run, run_python};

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
