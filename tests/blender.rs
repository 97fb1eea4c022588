//! Blender's liquid caches as upres input, with a real headless Blender: each test bakes a
//! tiny liquid (a few frames at low resolution, seconds) with `tests/blender/bake_liquid.py`
//! and reads the bake. When `blender` is not on the PATH the tests print why and pass
//! without checking anything (`scripts/setup-debian.sh` installs Blender).

#![cfg(feature = "vdb")]

mod common;

use common::{ok, s, upres};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use upres::io::ply::read_coarse_ply;
use upres::Vec3;

/// `blender` on the PATH, or None after printing that the test is skipped.
fn blender(test: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    let found = std::env::split_paths(&path)
        .map(|d| d.join("blender"))
        .find(|p| p.is_file());
    if found.is_none() {
        eprintln!(
            "SKIPPED {test}: `blender` is not on the PATH (apt-get install blender, see \
             scripts/setup-debian.sh)"
        );
    }
    found
}

/// Runs `blender -b --factory-startup --python SCRIPT -- ARGS`; panics with its output on
/// failure (a Python exception exits with 1).
pub fn run_blender(blender: &Path, script: &Path, args: &[&str], env: &[(&str, &Path)]) -> Output {
    let mut c = Command::new(blender);
    c.args([
        "-b",
        "--factory-startup",
        "--python-exit-code",
        "1",
        "--python",
    ])
    .arg(script)
    .arg("--")
    .args(args)
    .stdin(Stdio::null());
    for (k, v) in env {
        c.env(k, v);
    }
    let o = c.output().expect("run blender");
    assert!(
        o.status.success(),
        "blender {} failed ({:?}):\n{}\n{}",
        script.display(),
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/blender")
        .join(name)
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

const RES: &str = "20";
/// The domain of bake_liquid.py: a 2 m cube.
const DOMAIN: f32 = 2.0;

fn centroid(p: &[Vec3]) -> Vec3 {
    p.iter().fold(Vec3::zeros(), |a, x| a + x) / p.len() as f32
}

#[test]
fn blender_liquid_caches_are_read_with_velocities_in_world_units() {
    let Some(b) = blender("blender_liquid_caches_are_read_with_velocities_in_world_units") else {
        return;
    };
    let d = tempfile::tempdir().unwrap();
    run_blender(
        &b,
        &script("bake_liquid.py"),
        &[
            &s(d.path()),
            "--resolution",
            RES,
            "--frames",
            "1",
            "6",
            "--scene",
            "drop",
        ],
        &[],
    );
    let data = d.path().join("cache/data");
    let f = |n: i64| data.join(format!("fluid_data_{n:04}.vdb"));
    assert!(
        f(6).is_file(),
        "the bake wrote no cache/data/fluid_data_0006.vdb"
    );

    // Plain OpenVDB refuses the file (Blender's own flag codec); upres lists it all.
    let vp = Command::new("/usr/bin/vdb_print")
        .arg(f(3))
        .output()
        .unwrap();
    assert!(
        text(&vp.stdout).contains("unregistered type int32_trnc"),
        "vdb_print now reads Blender caches: {}",
        text(&vp.stdout)
    );
    let info = upres(&["info", &s(&f(3))]);
    ok(&info);
    let t = text(&info.stdout);
    let voxel = DOMAIN / RES.parse::<f32>().unwrap();
    for want in [
        "grid 'particles': PointDataGrid",
        "attribute P            vec3s    codec trnc",
        "attribute U            int32    codec trnc",
        "attribute particles_velocity vec3s    codec trnc",
        "grid 'velocity'",
        &format!("voxel size: {voxel}"),
        "Blender liquid cache: velocities 'particles_velocity' in mantaflow units",
        &format!("λc = the voxel size {voxel}"),
    ] {
        assert!(t.contains(want), "missing '{want}' in:\n{t}");
    }
    assert!(!t.contains("skipped"), "{t}");

    // Converted: the particles of each frame, no ids (Blender stores none), velocities in
    // world units per second: v/fps is the motion to the next frame. Checked on the
    // centroid of the freely falling block, whose velocity is the mean particle velocity.
    let mut frames = Vec::new();
    for n in 3..=6 {
        let ply = d.path().join(format!("f{n}.ply"));
        let o = upres(&["convert", &s(&f(n)), &s(&ply)]);
        ok(&o);
        assert!(!text(&o.stderr).contains("WARN"), "{}", text(&o.stderr));
        frames.push(read_coarse_ply(&ply, None).unwrap());
    }
    for c in &frames {
        assert!(c.ids.is_none());
        assert!(c.len() > 1000, "{} particles", c.len());
        // Inside the domain (the cache's frame: its corner at the origin).
        for p in &c.positions {
            assert!(
                p.iter().all(|&x| (-0.01..DOMAIN + 0.01).contains(&x)),
                "{p:?}"
            );
        }
    }
    for k in 0..frames.len() - 1 {
        let (a, b) = (&frames[k], &frames[k + 1]);
        let moved = centroid(&b.positions) - centroid(&a.positions);
        let v = centroid(a.velocities.as_ref().unwrap()) / 24.0;
        eprintln!(
            "frame {}: centroid moves {moved:?}, mean v/fps {v:?}",
            k + 3
        );
        assert!(
            moved.norm() > 0.2 * voxel,
            "the liquid does not move: {moved:?}"
        );
        assert!(
            (moved - v).norm() < 0.1 * moved.norm() + 0.02 * voxel,
            "frame {}: centroid moves {moved:?}, v/fps {v:?}",
            k + 3
        );
    }

    // Up-res the bake as the README shows it: no ids, so correspondence by velocity.
    let out = d.path().join("out");
    let o = upres(&[
        "run",
        &s(&data.join("fluid_data_$F4.vdb")),
        "--points-out",
        &s(&out.join("points.$F4.ply")),
        "--mesh-out",
        &s(&out.join("mesh.$F4.obj")),
        "--lambda-c",
        &voxel.to_string(),
        "--frames",
        "1-4",
        "-v",
    ]);
    ok(&o);
    let e = text(&o.stderr);
    assert!(e.contains("4 frames (1-4)"), "{e}");
    assert!(!e.contains("cannot be matched"), "{e}");
    for n in 1..=4 {
        assert!(out.join(format!("mesh.{n:04}.obj")).is_file());
    }
}

#[test]
fn the_blender_add_on_upreses_a_bake_and_renders_it() {
    let Some(b) = blender("the_blender_add_on_upreses_a_bake_and_renders_it") else {
        return;
    };
    let d = tempfile::tempdir().unwrap();
    let blend = d.path().join("scene.blend");
    // A dam break against an obstacle, in a moved, rotated and scaled domain, with Blender's
    // own liquid mesh to compare with.
    run_blender(
        &b,
        &script("bake_liquid.py"),
        &[
            &s(d.path()),
            "--resolution",
            RES,
            "--frames",
            "1",
            "5",
            "--obstacle",
            "--mesh",
            "--domain-scale",
            "1.5",
            "--blend",
            &s(&blend),
        ],
        &[],
    );
    let zip = d.path().join("upres_blender.zip");
    let o = Command::new("/usr/bin/python3")
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("blender_addon/make_zip.py"))
        .arg(&zip)
        .output()
        .unwrap();
    ok(&o);
    // Blender's user folders in the test's directory: the add-on installs there.
    let (scripts, config) = (d.path().join("scripts"), d.path().join("config"));
    let png = d.path().join("render.png");
    let mut c = Command::new(&b);
    c.args(["-b", "--factory-startup"])
        .arg(&blend)
        .args(["--python-exit-code", "1", "--python"])
        .arg(script("addon_test.py"))
        .arg("--")
        .arg(&zip)
        .arg(env!("CARGO_BIN_EXE_upres"))
        .arg(&png)
        .env("BLENDER_USER_SCRIPTS", &scripts)
        .env("BLENDER_USER_CONFIG", &config)
        .stdin(Stdio::null());
    let o = c.output().unwrap();
    let out = text(&o.stdout);
    assert!(
        o.status.success(),
        "the add-on test failed ({:?}):\n{out}\n{}",
        o.status,
        text(&o.stderr)
    );
    let line = out
        .lines()
        .find_map(|l| l.strip_prefix("UPRES_ADDON_RESULT "))
        .unwrap_or_else(|| panic!("no result line:\n{out}"));
    eprintln!("add-on result: {line}");
    let r: serde_json::Value = serde_json::from_str(line).unwrap();
    for k in ["error_program", "error_no_bake", "error_format"] {
        let e = r[k].as_str().unwrap();
        assert!(!e.contains("Traceback"), "{k}: {e}");
    }
    assert!(png.is_file());
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
}
