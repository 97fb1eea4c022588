//! The OpenVDB bridge end to end through the `upres` binary: VDB points in and out, level
//! sets read back by OpenVDB's own Python bindings, meshes, previews, colliders, `upres info`
//! and damaged files. Fixtures are written by the binary's hidden `__vdb-fixture` command
//! (feature `test-hooks`, which the tests turn on; through the same shim as every other output).

#![cfg(feature = "vdb")]

mod common;

use common::{code, ok, s, stderr, stdout, upres, upres_env, write_frames, FAST};
use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;
use upres::io::ply::{read_coarse_ply, read_surface_ply, write_coarse_ply};
use upres::test_support::TestRng;
use upres::{scene, CoarseFrame, Vec3};

/// A coarse particle file with ids, velocities and a translated position range.
fn particles_ply(dir: &Path) -> (PathBuf, CoarseFrame) {
    // ~17k particles at spacing 0.025.
    let mut c = scene::ball(Vec3::new(0.4, -1.2, 12.9), 0.4, 0.05);
    c.velocities = Some(
        c.positions
            .iter()
            .map(|p| Vec3::new(p.y, -p.x, 0.5 * p.z))
            .collect(),
    );
    c.ids = Some((0..c.len() as i64).map(|i| 10 + 3 * i).collect());
    let p = dir.join("particles.ply");
    write_coarse_ply(&p, &c).unwrap();
    (p, c)
}

/// `__vdb-fixture houdini-points`: see `src/cli/vdb_fixture.rs` for how it mirrors
/// Houdini's "Convert VDB Points" output (grid `points`, P fxpt16, v vec3s, id int32,
/// pscale float, here voxel size 0.05 and a transform translated by (0.3, -1.7, 12.5)).
fn houdini_points(dir: &Path, from: &Path, name: &str, codec: &str) -> PathBuf {
    let out = dir.join(name);
    ok(&upres(&[
        "__vdb-fixture",
        "houdini-points",
        &s(&out),
        "--from",
        &s(from),
        "--voxel",
        "0.05",
        "--codec",
        codec,
    ]));
    out
}

fn by_id(c: &CoarseFrame) -> HashMap<i64, usize> {
    c.ids
        .as_ref()
        .unwrap()
        .iter()
        .enumerate()
        .map(|(k, &i)| (i, k))
        .collect()
}

/// Tolerance of a position stored voxel-relative with `quantum` (voxels): codec quantum ·
/// voxel + float rounding of |x|.
fn tol(x: f32, voxel: f32, quantum: f32) -> f32 {
    quantum * voxel + 4.0 * x.abs().max(1.0) * f32::EPSILON
}

fn assert_same_particles(a: &CoarseFrame, b: &CoarseFrame, voxel: f32, quantum: f32) {
    assert_eq!(a.len(), b.len());
    let ia = by_id(a);
    let mut reordered = false;
    for (k, id) in b.ids.as_ref().unwrap().iter().enumerate() {
        let j = ia[id];
        reordered |= j != k;
        for c in 0..3 {
            let (x, y) = (a.positions[j][c], b.positions[k][c]);
            assert!(
                (x - y).abs() <= tol(x, voxel, quantum),
                "id {id}: {x} vs {y} (voxel {voxel})"
            );
        }
        assert_eq!(
            a.velocities.as_ref().unwrap()[j],
            b.velocities.as_ref().unwrap()[k],
            "v of id {id}"
        );
    }
    assert!(
        reordered,
        "OpenVDB stores points by voxel: the order must change"
    );
}

#[test]
fn houdini_style_points_are_read_with_their_transform() {
    let d = tempfile::tempdir().unwrap();
    let (ply, truth) = particles_ply(d.path());
    for codec in ["fxpt16", "null"] {
        let vdb = houdini_points(d.path(), &ply, &format!("h_{codec}.vdb"), codec);
        let info = upres(&["info", &s(&vdb)]);
        ok(&info);
        let text = stdout(&info);
        for want in [
            "grid 'points': PointDataGrid",
            &format!("points: {}", truth.len()),
            "index origin at (0.3, -1.7, 12.5)",
            &format!("attribute P            vec3s    codec {codec}"),
            "attribute v            vec3s    codec null",
            "attribute id           int32    codec null",
            "attribute pscale       float    codec null",
        ] {
            assert!(text.contains(want), "missing '{want}' in:\n{text}");
        }
        let back = d.path().join(format!("back_{codec}.ply"));
        ok(&upres(&["convert", &s(&vdb), &s(&back)]));
        let b = read_coarse_ply(&back, None).unwrap();
        let q = if codec == "null" { 0.0 } else { 1.0 / 65535.0 };
        assert_same_particles(&truth, &b, 0.05, q);
    }
    // OpenVDB's own tool reads the point file.
    let t = vdb_print(&d.path().join("h_fxpt16.vdb"));
    assert!(
        t.contains("voxel size: 0.05") && t.contains("[0.3, -1.7, 12.5, 1]"),
        "{t}"
    );
}

#[test]
fn attributes_of_unknown_codecs_are_skipped_and_named() {
    let d = tempfile::tempdir().unwrap();
    let (ply, truth) = particles_ply(d.path());
    let vdb = houdini_points(d.path(), &ply, "h.vdb", "fxpt16");
    // Two float attributes of type float_fxpt16, which OpenVDB supports but does not
    // register (the fixture process registers it; readers do not).
    let one = d.path().join("one.vdb");
    let two = d.path().join("two.vdb");
    for (out, from, name) in [(&one, &vdb, "weird"), (&two, &one, "odd")] {
        ok(&upres(&[
            "__vdb-fixture",
            "add-unregistered",
            &s(out),
            "--from",
            &s(from),
            "--attr",
            name,
        ]));
    }
    // Plain OpenVDB cannot read the file at all (vdb_print reports on stdout, exit 0).
    let o = Command::new("/usr/bin/vdb_print")
        .arg(&two)
        .output()
        .unwrap();
    let t = String::from_utf8_lossy(&o.stdout);
    assert!(
        t.contains("ERROR") && t.contains("unregistered type float_fxpt16"),
        "{t}"
    );
    // upres reads everything else, and says what it skipped.
    let back = d.path().join("back.ply");
    let o = upres(&["convert", &s(&two), &s(&back)]);
    ok(&o);
    let e = stderr(&o);
    assert!(
        e.contains("two.vdb")
            && e.contains("skipped attributes")
            && e.contains("'weird' (float_fxpt16)")
            && e.contains("'odd' (float_fxpt16)"),
        "{e}"
    );
    assert_same_particles(
        &truth,
        &read_coarse_ply(&back, None).unwrap(),
        0.05,
        1.0 / 65535.0,
    );
    let info = upres(&["info", &s(&two)]);
    ok(&info);
    let text = stdout(&info);
    for want in [
        "attribute weird        float    codec fxpt16 (skipped",
        "attribute odd          float    codec fxpt16 (skipped",
        "attribute pscale       float    codec null\n",
    ] {
        assert!(text.contains(want), "missing '{want}' in:\n{text}");
    }
    let j: serde_json::Value =
        serde_json::from_str(&stdout(&upres(&["info", "--json", &s(&two)]))).unwrap();
    let kinds: Vec<(String, String)> = j["grids"][0]["attributes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| {
            (
                a["name"].as_str().unwrap().to_string(),
                a["kind"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    assert!(
        kinds.contains(&("weird".into(), "Skipped".into())),
        "{kinds:?}"
    );
    assert!(kinds.contains(&("v".into(), "Vec3".into())), "{kinds:?}");
    // An unknown type where upres needs the values is a clear error.
    let no_p = d.path().join("nop.vdb");
    let bad_p = d.path().join("badp.vdb");
    ok(&upres(&[
        "__vdb-fixture",
        "rename-attr",
        &s(&no_p),
        "--from",
        &s(&vdb),
        "--attr",
        "P",
    ]));
    ok(&upres(&[
        "__vdb-fixture",
        "add-unregistered",
        &s(&bad_p),
        "--from",
        &s(&no_p),
        "--attr",
        "P",
    ]));
    let o = upres(&["convert", &s(&bad_p), &s(&back)]);
    let e = stderr(&o);
    assert_eq!(code(&o), 65, "{e}");
    assert!(
        e.contains("badp.vdb") && e.contains("'P'") && e.contains("float_fxpt16"),
        "{e}"
    );
}

/// `vdb_print -l` (libopenvdb-tools) on a point file: checks grid `points`, its type and the
/// Blosc compression, returns the listing.
fn vdb_print(vdb: &Path) -> String {
    let o = Command::new("/usr/bin/vdb_print")
        .arg("-l")
        .arg(vdb)
        .output()
        .expect("/usr/bin/vdb_print (scripts/setup-debian.sh installs libopenvdb-tools)");
    let t = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        t.contains("Name: points") && t.contains("Tree_ptdataidx32_5_4_3"),
        "{t}"
    );
    assert!(t.contains("file_compression: blosc"), "{t}");
    t
}

#[test]
fn convert_round_trips_ply_and_vdb_points() {
    let d = tempfile::tempdir().unwrap();
    let (ply, truth) = particles_ply(d.path());
    let vdb = d.path().join("c.vdb");
    ok(&upres(&["convert", &s(&ply), &s(&vdb)]));
    let j = upres(&["info", "--json", &s(&vdb)]);
    ok(&j);
    let v: serde_json::Value = serde_json::from_str(&stdout(&j)).unwrap();
    let g = &v["grids"][0];
    assert_eq!(g["name"], "points");
    assert_eq!(g["points"], truth.len() as u64);
    let voxel = g["voxel_size"][0].as_f64().unwrap() as f32;
    // About 8 points per voxel: voxel³ / spacing³ (spacing 0.025).
    let per_voxel = voxel.powi(3) / 0.025f32.powi(3);
    assert!(
        (3.0..20.0).contains(&per_voxel),
        "{per_voxel} points per voxel"
    );
    let back = d.path().join("back.ply");
    ok(&upres(&["convert", &s(&vdb), &s(&back)]));
    assert_same_particles(
        &truth,
        &read_coarse_ply(&back, None).unwrap(),
        voxel,
        1.0 / 65535.0,
    );
    // The output may not be the input.
    let o = upres(&["convert", &s(&vdb), &s(&vdb)]);
    assert_eq!(code(&o), 64, "{}", stderr(&o));
}

#[test]
fn bad_vdb_inputs_are_clear_errors_naming_file_and_grid() {
    let d = tempfile::tempdir().unwrap();
    let (ply, _) = particles_ply(d.path());
    let vdb = houdini_points(d.path(), &ply, "h.vdb", "fxpt16");
    let out = d.path().join("o.ply");
    let run = |input: &Path, extra: &[&str]| {
        let mut a = vec!["convert".to_string(), s(input), s(&out)];
        a.extend(extra.iter().map(|x| x.to_string()));
        let a: Vec<&str> = a.iter().map(|x| x.as_str()).collect();
        upres(&a)
    };
    // Missing grid.
    let o = run(&vdb, &["--points-grid", "flip"]);
    let e = stderr(&o);
    assert_eq!(code(&o), 65, "{e}");
    assert!(
        e.contains("h.vdb") && e.contains("'flip'") && e.contains("'points'"),
        "{e}"
    );
    // A grid without P.
    let no_p = d.path().join("nop.vdb");
    ok(&upres(&[
        "__vdb-fixture",
        "rename-attr",
        &s(&no_p),
        "--from",
        &s(&vdb),
        "--attr",
        "P",
    ]));
    let o = run(&no_p, &[]);
    let e = stderr(&o);
    assert_eq!(code(&o), 65, "{e}");
    assert!(
        e.contains("nop.vdb") && e.contains("'points'") && e.contains("'P'"),
        "{e}"
    );
    // v of an unknown (unsupported) type.
    let v3i = d.path().join("v3i.vdb");
    ok(&upres(&[
        "__vdb-fixture",
        "rename-attr",
        &s(&v3i),
        "--from",
        &s(&vdb),
        "--attr",
        "v",
    ]));
    let v3i2 = d.path().join("v3i2.vdb");
    ok(&upres(&[
        "__vdb-fixture",
        "add-vec3i",
        &s(&v3i2),
        "--from",
        &s(&v3i),
        "--attr",
        "v",
    ]));
    let o = run(&v3i2, &[]);
    let e = stderr(&o);
    assert_eq!(code(&o), 65, "{e}");
    assert!(
        e.contains("v3i2.vdb") && e.contains("'v'") && e.contains("vec3i"),
        "{e}"
    );
    // No point grid at all (a level set).
    let ls = d.path().join("ls.vdb");
    ok(&upres(&[
        "__vdb-fixture",
        "sphere",
        &s(&ls),
        "--voxel",
        "0.1",
    ]));
    let o = run(&ls, &[]);
    let e = stderr(&o);
    assert_eq!(code(&o), 65, "{e}");
    assert!(
        e.contains("ls.vdb") && e.contains("no point data grid") && e.contains("'surface'"),
        "{e}"
    );
    // Not a VDB file, and a missing one.
    let junk = d.path().join("junk.vdb");
    fs::write(&junk, b"this is not a vdb file at all, only text\n").unwrap();
    let o = run(&junk, &[]);
    let e = stderr(&o);
    assert_eq!(code(&o), 65, "{e}");
    assert!(
        e.contains("corrupt or unreadable VDB file") && e.contains("junk.vdb"),
        "{e}"
    );
    let o = run(&d.path().join("none.vdb"), &[]);
    assert_eq!(code(&o), 66, "{}", stderr(&o));
    assert!(!out.exists(), "no output after errors");
    // Through `upres run`, the error also names the frame.
    let seq = d.path().join("seq");
    fs::create_dir(&seq).unwrap();
    fs::copy(&no_p, seq.join("in.0001.vdb")).unwrap();
    let mut a = vec![
        "run".to_string(),
        s(&seq.join("in.$F4.vdb")),
        "-o".into(),
        s(&seq.join("out.$F4.ply")),
    ];
    a.extend(FAST.iter().map(|x| x.to_string()));
    let a: Vec<&str> = a.iter().map(|x| x.as_str()).collect();
    let o = upres(&a);
    let e = stderr(&o);
    assert_eq!(code(&o), 65, "{e}");
    assert!(
        e.contains("frame 1") && e.contains("in.0001.vdb") && e.contains("'P'"),
        "{e}"
    );
}

#[test]
fn reader_limits_turn_into_clear_errors() {
    let d = tempfile::tempdir().unwrap();
    let (ply, _) = particles_ply(d.path());
    let vdb = houdini_points(d.path(), &ply, "h.vdb", "fxpt16");
    let out = d.path().join("o.ply");
    let o = upres_env(
        &["convert", &s(&vdb), &s(&out)],
        &[("UPRES_VDB_TIMEOUT", "0.001")],
    );
    let e = stderr(&o);
    assert_eq!(code(&o), 65, "{e}");
    assert!(
        e.contains("corrupt or unreadable VDB file") && e.contains("did not finish within"),
        "{e}"
    );
    // 64 MiB of address space is too little to even load OpenVDB in the reader process.
    let o = upres_env(
        &["convert", &s(&vdb), &s(&out)],
        &[("UPRES_VDB_MEMORY_MB", "64")],
    );
    let e = stderr(&o);
    assert_eq!(code(&o), 65, "{e}");
    assert!(
        e.contains("corrupt or unreadable VDB file") && e.contains("h.vdb"),
        "{e}"
    );
    assert!(!out.exists());
}

/// The test frames `in.NNNN.ply` of `frames` and the same as VDB points `vin.NNNN.vdb`
/// (P fxpt16, v, id) through `upres convert`.
fn write_vdb_frames(dir: &Path, frames: &[i64]) {
    write_frames(dir, frames);
    for f in frames {
        let p = dir.join(format!("in.{f:04}.ply"));
        let v = dir.join(format!("vin.{f:04}.vdb"));
        ok(&upres(&["convert", &s(&p), &s(&v)]));
    }
}

#[test]
fn run_reads_vdb_caches_and_writes_vdb_points() {
    let d = tempfile::tempdir().unwrap();
    write_vdb_frames(d.path(), &[1, 2]);
    let run = |input: &str, out: &str| {
        let (i, o) = (s(&d.path().join(input)), s(&d.path().join(out)));
        let mut a = vec!["run", &i, "--points-out", &o];
        a.extend_from_slice(FAST);
        upres(&a)
    };
    ok(&run("in.$F4.ply", "ply.$F4.ply"));
    ok(&run("in.$F4.ply", "vdb.$F4.vdb"));
    let o = run("vin.$F4.vdb", "fromvdb.$F4.ply");
    ok(&o);
    vdb_print(&d.path().join("vdb.0002.vdb"));
    let info = upres(&["info", &s(&d.path().join("vdb.0002.vdb"))]);
    ok(&info);
    let t = stdout(&info);
    for a in ["P ", "rest", "N ", "wave", "curvature", "amp", "id"] {
        assert!(t.contains(&format!("attribute {a}")), "{a} in {t}");
    }
    // The VDB points hold the PLY's points (P within the fxpt16 quantum, same ids).
    let ply = read_surface_ply(&d.path().join("ply.0002.ply")).unwrap();
    let back = d.path().join("back.ply");
    ok(&upres(&[
        "convert",
        &s(&d.path().join("vdb.0002.vdb")),
        &s(&back),
    ]));
    let b = read_coarse_ply(&back, None).unwrap();
    assert_eq!(b.len(), ply.len());
    let v: serde_json::Value = serde_json::from_str(&stdout(&upres(&[
        "info",
        "--json",
        &s(&d.path().join("vdb.0002.vdb")),
    ])))
    .unwrap();
    let voxel = v["grids"][0]["voxel_size"][0].as_f64().unwrap() as f32;
    let index: HashMap<u64, usize> = ply.ids.iter().enumerate().map(|(k, &i)| (i, k)).collect();
    for (k, id) in b.ids.as_ref().unwrap().iter().enumerate() {
        let j = index[&(*id as u64)];
        for c in 0..3 {
            let (x, y) = (ply.positions[j][c], b.positions[k][c]);
            assert!((x - y).abs() <= tol(x, voxel, 1.0 / 65535.0), "{x} vs {y}");
        }
    }
    // A VDB cache gives (nearly) the same surface as its PLY: positions differ by the fxpt16
    // quantum only, so the surface point count stays close.
    let from_vdb = read_surface_ply(&d.path().join("fromvdb.0002.ply")).unwrap();
    let ratio = from_vdb.len() as f32 / ply.len() as f32;
    assert!(
        (0.9..1.1).contains(&ratio),
        "{} vs {}",
        from_vdb.len(),
        ply.len()
    );
}

/// Runs a Python script under the tests' interpreter (Debian's, which has pyopenvdb).
fn python(script: &str, args: &[&str]) -> String {
    let o = Command::new(common::python())
        .arg("-c")
        .arg(script)
        .args(args)
        .output()
        .expect("run /usr/bin/python3 (scripts/setup-debian.sh installs python3-openvdb)");
    assert!(
        o.status.success(),
        "python failed: {}\n{}",
        String::from_utf8_lossy(&o.stderr),
        String::from_utf8_lossy(&o.stdout)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

const PY_SPHERE: &str = r#"
import sys, math
import pyopenvdb as vdb
path, cx, cy, cz, r = sys.argv[1], *map(float, sys.argv[2:6])
g = vdb.read(path, "surface")
assert g.gridClass == vdb.GridClass.LEVEL_SET, g.gridClass
assert g.name == "surface", g.name
h = g.transform.voxelSize()[0]
bg = g.background
n = worst = 0
for it in g.citerOnValues():
    if it.count != 1:
        raise SystemExit("active tile in a narrow band")
    i, j, k = it.min
    d = math.sqrt((i*h - cx)**2 + (j*h - cy)**2 + (k*h - cz)**2) - r
    worst = max(worst, abs(it.value - d))
    n += 1
acc = g.getConstAccessor()
inside = acc.getValue((round(cx/h), round(cy/h), round(cz/h)))
outside = acc.getValue((round((cx + 3*r)/h), 0, 0))
print(f"voxel={h} background={bg} active={n} worst={worst} inside={inside} outside={outside}")
"#;

/// The deepest zero crossing of grid `surface` inside a solid sphere: the smallest signed
/// distance to the sphere of the voxels within half a voxel of zero.
const PY_DEEPEST: &str = r#"
import sys, math
import pyopenvdb as vdb
path, cx, cy, cz, r = sys.argv[1], *map(float, sys.argv[2:6])
g = vdb.read(path, "surface")
h = g.transform.voxelSize()[0]
deepest = math.inf
for it in g.citerOnValues():
    if abs(it.value) < 0.5 * h:
        i, j, k = it.min
        d = math.sqrt((i*h - cx)**2 + (j*h - cy)**2 + (k*h - cz)**2) - r
        deepest = min(deepest, d)
print(f"voxel={h} deepest={deepest}")
"#;

fn field(out: &str, key: &str) -> f64 {
    out.split_whitespace()
        .find_map(|w| w.strip_prefix(&format!("{key}=")))
        .unwrap_or_else(|| panic!("{key} in {out}"))
        .parse()
        .unwrap()
}

#[test]
fn level_set_files_read_back_by_pyopenvdb() {
    let d = tempfile::tempdir().unwrap();
    let ls = d.path().join("sphere.vdb");
    ok(&upres(&[
        "__vdb-fixture",
        "sphere",
        &s(&ls),
        "--radius",
        "1",
        "--center",
        "0.5,0.25,-0.3",
        "--voxel",
        "0.05",
        "--half-width",
        "3",
    ]));
    let out = python(PY_SPHERE, &[&s(&ls), "0.5", "0.25", "-0.3", "1"]);
    assert!((field(&out, "voxel") - 0.05).abs() < 1e-7, "{out}");
    assert!((field(&out, "background") - 0.15).abs() < 1e-6, "{out}");
    assert!(field(&out, "active") > 10_000.0, "{out}");
    assert!(
        field(&out, "worst") < 1e-5,
        "values are the sphere's distances: {out}"
    );
    assert!((field(&out, "inside") + 0.15).abs() < 1e-6, "{out}");
    assert!((field(&out, "outside") - 0.15).abs() < 1e-6, "{out}");
    let info = upres(&["info", "--check", &s(&ls)]);
    ok(&info);
    assert!(
        stdout(&info).contains("level set check: valid"),
        "{}",
        stdout(&info)
    );
}

const PY_RUN: &str = r#"
import sys, math
import pyopenvdb as vdb
path, pts = sys.argv[1], sys.argv[2]
g = vdb.read(path, "surface")
assert g.gridClass == vdb.GridClass.LEVEL_SET
h = g.transform.voxelSize()[0]
acc = g.getConstAccessor()
def sample(x, y, z):
    fx, fy, fz = x/h, y/h, z/h
    i, j, k = math.floor(fx), math.floor(fy), math.floor(fz)
    tx, ty, tz = fx - i, fy - j, fz - k
    v = 0.0
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                w = (tx if dx else 1 - tx) * (ty if dy else 1 - ty) * (tz if dz else 1 - tz)
                v += w * acc.getValue((i + dx, j + dy, k + dz))
    return v
worst = 0.0
n = 0
for line in open(pts):
    x, y, z = map(float, line.split())
    worst = max(worst, abs(sample(x, y, z)))
    n += 1
cx, cy, cz = map(float, sys.argv[3:6])
print(f"voxel={h} background={g.background} points={n} worst={worst} "
      f"center={sample(cx, cy, cz)} far={sample(cx + 50, cy, cz)}")
"#;

/// Vertex count, faces, closedness / components of a mesh, and how its vertex normals agree
/// with the faces' winding.
struct MeshStats {
    vertices: usize,
    faces: usize,
    open_edges: usize,
    components: usize,
    volume: f64,
    /// Vertex normals read (0 or `vertices`).
    normals: usize,
    /// Largest | |n| − 1 | over the normals.
    unit_error: f64,
    /// Fraction of the vertices whose normal has a positive dot product with the normal of
    /// every face around them (the face normal from the winding, counter-clockwise outward).
    agree: f64,
    /// Fraction of the vertices whose normal points away from the mesh's centroid (> 0.5 as
    /// cosine).
    radial: f64,
}

fn mesh_stats(verts: &[[f32; 3]], normals: &[[f32; 3]], faces: &[Vec<usize>]) -> MeshStats {
    let mut edges: HashMap<(usize, usize), (i32, i32)> = HashMap::new();
    let mut parent: Vec<usize> = (0..verts.len()).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    let mut volume = 0.0;
    let mut disagree = vec![false; verts.len()];
    for f in faces {
        for k in 0..f.len() {
            let (a, b) = (f[k], f[(k + 1) % f.len()]);
            let e = edges.entry((a.min(b), a.max(b))).or_default();
            if a < b {
                e.0 += 1
            } else {
                e.1 += 1
            }
            let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
            parent[ra] = rb;
        }
        let p = |i: usize| verts[i].map(|c| c as f64);
        let mut area = [0.0f64; 3];
        for k in 1..f.len() - 1 {
            let (a, b, c) = (p(f[0]), p(f[k]), p(f[k + 1]));
            volume += (a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
                + a[2] * (b[0] * c[1] - b[1] * c[0]))
                / 6.0;
            let (u, v) = (
                [b[0] - a[0], b[1] - a[1], b[2] - a[2]],
                [c[0] - a[0], c[1] - a[1], c[2] - a[2]],
            );
            area[0] += u[1] * v[2] - u[2] * v[1];
            area[1] += u[2] * v[0] - u[0] * v[2];
            area[2] += u[0] * v[1] - u[1] * v[0];
        }
        if !normals.is_empty() {
            for &i in f {
                let n = normals[i].map(|c| c as f64);
                if n[0] * area[0] + n[1] * area[1] + n[2] * area[2] <= 0.0 {
                    disagree[i] = true;
                }
            }
        }
    }
    // Closed and consistently oriented: each edge used once in each direction.
    let open_edges = edges.values().filter(|&&(f, b)| (f, b) != (1, 1)).count();
    let used: std::collections::HashSet<usize> = faces.iter().flatten().copied().collect();
    let roots: std::collections::HashSet<usize> =
        used.iter().map(|&v| find(&mut parent, v)).collect();
    let n = verts.len().max(1) as f64;
    let centroid: [f64; 3] =
        std::array::from_fn(|k| verts.iter().map(|v| v[k] as f64).sum::<f64>() / n);
    let radial = normals
        .iter()
        .zip(verts)
        .filter(|(nv, v)| {
            let r: [f64; 3] = std::array::from_fn(|k| v[k] as f64 - centroid[k]);
            let len = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
            (0..3).map(|k| nv[k] as f64 * r[k]).sum::<f64>() > 0.5 * len
        })
        .count() as f64
        / n;
    MeshStats {
        vertices: verts.len(),
        faces: faces.len(),
        open_edges,
        components: roots.len(),
        volume,
        normals: normals.len(),
        unit_error: normals
            .iter()
            .map(|v| ((v[0] as f64).hypot(v[1] as f64).hypot(v[2] as f64) - 1.0).abs())
            .fold(0.0, f64::max),
        agree: disagree.iter().filter(|&&d| !d).count() as f64 / n,
        radial,
    }
}

/// An OBJ with `v`, `vn` and faces `f a b c` or `f a//a b//b c//c` (vertex k has normal k).
fn read_obj(p: &Path) -> MeshStats {
    let t = fs::read_to_string(p).unwrap();
    let mut v = Vec::new();
    let mut n = Vec::new();
    let mut f = Vec::new();
    for l in t.lines() {
        let w: Vec<&str> = l.split_whitespace().collect();
        let xyz = |w: &[&str]| [w[1], w[2], w[3]].map(|x| x.parse::<f32>().unwrap());
        match w.first() {
            Some(&"v") => v.push(xyz(&w)),
            Some(&"vn") => n.push(xyz(&w)),
            Some(&"f") => f.push(
                w[1..]
                    .iter()
                    .map(|x| {
                        let (vi, ni) = x.split_once("//").unwrap_or((x, x));
                        assert_eq!(vi, ni, "vertex k has normal k: {l}");
                        vi.parse::<usize>().unwrap() - 1
                    })
                    .collect(),
            ),
            _ => {}
        }
    }
    mesh_stats(&v, &n, &f)
}

/// A binary little-endian PLY mesh with float vertex properties x y z [nx ny nz].
fn read_mesh_ply(p: &Path) -> MeshStats {
    let b = fs::read(p).unwrap();
    let end = b.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    let header = std::str::from_utf8(&b[..end]).unwrap();
    assert!(
        header.starts_with("ply\nformat binary_little_endian 1.0\n"),
        "{header}"
    );
    let count = |el: &str| -> usize {
        header
            .lines()
            .find_map(|l| l.strip_prefix(&format!("element {el} ")))
            .unwrap()
            .parse()
            .unwrap()
    };
    let vertex_props: Vec<&str> = header
        .split("element ")
        .find(|e| e.starts_with("vertex "))
        .unwrap()
        .lines()
        .filter_map(|l| l.strip_prefix("property float "))
        .collect();
    let with_n = match vertex_props[..] {
        ["x", "y", "z"] => false,
        ["x", "y", "z", "nx", "ny", "nz"] => true,
        _ => panic!("vertex properties {vertex_props:?}"),
    };
    let (nv, nf) = (count("vertex"), count("face"));
    let mut at = end;
    let f32_at = |at: usize| f32::from_le_bytes(b[at..at + 4].try_into().unwrap());
    let mut v = Vec::with_capacity(nv);
    let mut n = Vec::new();
    for _ in 0..nv {
        v.push([f32_at(at), f32_at(at + 4), f32_at(at + 8)]);
        at += 12;
        if with_n {
            n.push([f32_at(at), f32_at(at + 4), f32_at(at + 8)]);
            at += 12;
        }
    }
    let mut f = Vec::with_capacity(nf);
    for _ in 0..nf {
        let n = b[at] as usize;
        at += 1;
        let face: Vec<usize> = (0..n)
            .map(|k| i32::from_le_bytes(b[at + 4 * k..at + 4 * k + 4].try_into().unwrap()) as usize)
            .collect();
        at += 4 * n;
        f.push(face);
    }
    assert_eq!(at, b.len(), "trailing bytes in {}", p.display());
    mesh_stats(&v, &n, &f)
}

/// The vertex normals of a mesh of a ball: one per vertex, unit, agreeing with the winding
/// and pointing outward.
fn assert_ball_normals(m: &MeshStats, what: &str) {
    println!(
        "{what}: {} normals, unit error {:.2e}, agree {:.4}, radial {:.4}",
        m.normals, m.unit_error, m.agree, m.radial
    );
    assert_eq!(m.normals, m.vertices, "{what}: one normal per vertex");
    assert!(
        m.unit_error < 1e-4,
        "{what}: unit normals: {}",
        m.unit_error
    );
    assert!(
        m.agree > 0.99,
        "{what}: normals agree with the faces' winding at {:.4} of the vertices",
        m.agree
    );
    assert!(m.radial > 0.99, "{what}: outward at {:.4}", m.radial);
}

#[test]
fn run_writes_level_sets_and_closed_meshes() {
    let d = tempfile::tempdir().unwrap();
    write_frames(d.path(), &[1, 2]);
    let p = |x: &str| s(&d.path().join(x));
    let (i, o, l, m1) = (
        p("in.$F4.ply"),
        p("s.$F4.ply"),
        p("ls.$F4.vdb"),
        p("m.$F4.ply"),
    );
    let mut a = vec![
        "run",
        &i,
        "-o",
        &o,
        "--levelset-out",
        &l,
        "--mesh-out",
        &m1,
        "--voxel-size",
        "0.15",
        "--half-width",
        "3.5",
        "--coarse-grid",
    ];
    let report = p("qa.json");
    a.extend_from_slice(&["--report", &report]);
    a.extend_from_slice(FAST);
    let run = upres(&a);
    ok(&run);
    // The report has the level set's offset from the coarse particles' spheres of radius
    // λc/2: inside the band (0 to +0.5 λc), which the points sit in.
    let doc: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(&report).unwrap()).unwrap();
    for f in doc["frames"].as_array().unwrap() {
        let o = &f["surface_offset"];
        let (p10, p90) = (o["p10"].as_f64().unwrap(), o["p90"].as_f64().unwrap());
        assert!(p10 > 0.0 && p90 < 0.5, "{o}");
    }
    assert!(
        stderr(&run).contains("QA: level set's offset from the coarse surface: mean +"),
        "{}",
        stderr(&run)
    );
    // The displaced surface points of frame 2, as text for Python.
    let surf = read_surface_ply(&d.path().join("s.0002.ply")).unwrap();
    let pts = d.path().join("pts.txt");
    let text: String = surf
        .positions
        .iter()
        .map(|p| format!("{} {} {}\n", p.x, p.y, p.z))
        .collect();
    fs::write(&pts, text).unwrap();
    let c = Vec3::new(2.4 * 2.0 / 24.0, 0.0, 0.0); // ball centre at frame 2
    let out = python(
        PY_RUN,
        &[&p("ls.0002.vdb"), &s(&pts), &c.x.to_string(), "0", "0"],
    );
    assert!((field(&out, "voxel") - 0.15).abs() < 1e-6, "{out}");
    assert!(
        (field(&out, "background") - 0.525).abs() < 1e-6,
        "half-width × voxel: {out}"
    );
    assert_eq!(field(&out, "points") as usize, surf.len());
    assert!(
        field(&out, "worst") <= 0.5 * 0.15,
        "zero crossing within half a voxel: {out}"
    );
    assert!(
        (field(&out, "center") + 0.525).abs() < 1e-6,
        "inside: {out}"
    );
    assert!((field(&out, "far") - 0.525).abs() < 1e-6, "outside: {out}");
    let info = upres(&["info", "--check", &p("ls.0002.vdb")]);
    ok(&info);
    let t = stdout(&info);
    assert!(
        t.contains("grid 'coarse'") && t.contains("grid 'surface'"),
        "{t}"
    );
    // OpenVDB's level set diagnostics (tools::checkLevelSet) on the surface grid.
    let surface_part = &t[t.find("grid 'surface'").unwrap()..];
    let check = surface_part
        .lines()
        .find(|l| l.contains("level set check:"))
        .unwrap();
    assert!(check.ends_with("valid"), "{t}");

    let m = read_mesh_ply(&d.path().join("m.0002.ply"));
    // A ball of particles of radius 2.5 (its surface lies a little outside): the mesh's
    // volume gives its radius; volumeToMesh makes ~1.5 vertices per voxel² of a sphere.
    let r_eq = (m.volume * 3.0 / (4.0 * std::f64::consts::PI)).cbrt();
    assert!((2.5..3.3).contains(&r_eq), "equivalent radius {r_eq}");
    let per_area = m.vertices as f64 / (4.0 * std::f64::consts::PI * r_eq * r_eq / 0.15f64.powi(2));
    assert!(
        (1.1..2.0).contains(&per_area),
        "{} vertices: {per_area} per voxel²",
        m.vertices
    );
    assert_eq!(m.open_edges, 0, "closed, consistently oriented mesh");
    assert_eq!(m.components, 1);
    assert_ball_normals(&m, "PLY mesh");
    assert!(
        m.faces > 0 && m.volume > 0.0,
        "outward faces: volume {}",
        m.volume
    );

    // `upres surface` rebuilds the same level set from the points alone (no coarse
    // particles), each frame independently, and writes OBJ meshes.
    let (ms, ls2) = (p("sm.$F4.obj"), p("sls.$F4.vdb"));
    let mut a = vec![
        "surface",
        &o,
        "--frames",
        "2",
        "--mesh-out",
        &ms,
        "--levelset-out",
        &ls2,
        "--voxel-size",
        "0.15",
        "--half-width",
        "3.5",
    ];
    a.extend_from_slice(&FAST[..4]);
    ok(&upres(&a));
    assert!(!d.path().join("sm.0001.obj").exists());
    let m2 = read_obj(&d.path().join("sm.0002.obj"));
    // Deterministic: the same frame again (one worker thread) gives the same mesh file.
    let first = fs::read(d.path().join("sm.0002.obj")).unwrap();
    let mut again = a.clone();
    again.extend_from_slice(&["--threads", "1"]);
    ok(&upres(&again));
    assert!(
        fs::read(d.path().join("sm.0002.obj")).unwrap() == first,
        "mesh differs on rerun"
    );
    assert_eq!((m2.open_edges, m2.components), (0, 1));
    assert_ball_normals(&m2, "OBJ mesh");
    let rel = m2.vertices as f64 / m.vertices as f64;
    assert!(
        (0.8..1.25).contains(&rel),
        "{} vs {}",
        m2.vertices,
        m.vertices
    );
    let out2 = python(
        PY_RUN,
        &[&p("sls.0002.vdb"), &s(&pts), &c.x.to_string(), "0", "0"],
    );
    assert!(field(&out2, "worst") <= 0.5 * 0.15, "{out2}");
}

#[test]
fn surface_reads_vdb_points_with_normals() {
    let d = tempfile::tempdir().unwrap();
    write_frames(d.path(), &[1]);
    let p = |x: &str| s(&d.path().join(x));
    let (i, o) = (p("in.$F4.ply"), p("s.$F4.vdb"));
    let mut a = vec!["run", &i, "-o", &o];
    a.extend_from_slice(FAST);
    ok(&upres(&a));
    let ms = p("m.$F4.obj");
    let mut a = vec!["surface", &o, "--mesh-out", &ms];
    a.extend_from_slice(&FAST[..4]);
    ok(&upres(&a));
    let m = read_obj(&d.path().join("m.0001.obj"));
    assert_eq!((m.open_edges, m.components), (0, 1));
    assert!(
        m.volume > 4.0 / 3.0 * std::f64::consts::PI * 2.0f64.powi(3),
        "{}",
        m.volume
    );
    // Points without N cannot be surfaced.
    let bad = d.path().join("bad.0001.vdb");
    ok(&upres(&["convert", &p("in.0001.ply"), &s(&bad)]));
    let bp = p("bad.$F4.vdb");
    let mut a = vec!["surface", &bp, "--mesh-out", &ms];
    a.extend_from_slice(&FAST[..4]);
    let o = upres(&a);
    let e = stderr(&o);
    assert_eq!(code(&o), 65, "{e}");
    assert!(e.contains("bad.0001.vdb") && e.contains("'N'"), "{e}");
}

/// A level set of a sphere of radius 1 at the origin (voxel 0.05) in `dir`.
fn unit_sphere(dir: &Path) -> PathBuf {
    let ls = dir.join("sphere.vdb");
    ok(&upres(&[
        "__vdb-fixture",
        "sphere",
        &s(&ls),
        "--radius",
        "1",
        "--voxel",
        "0.05",
    ]));
    ls
}

/// RGB8 pixels of a PNG.
fn read_png(path: &Path) -> (u32, u32, Vec<u8>) {
    let dec = png::Decoder::new(std::io::BufReader::new(fs::File::open(path).unwrap()));
    let mut r = dec.read_info().unwrap();
    let mut buf = vec![0; r.output_buffer_size().unwrap()];
    let info = r.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    (info.width, info.height, buf)
}

/// The RGB of pixel (x, y) of an image `w` pixels wide.
fn rgb_at(buf: &[u8], w: u32, x: u32, y: u32) -> [u8; 3] {
    let i = ((y * w + x) * 3) as usize;
    [buf[i], buf[i + 1], buf[i + 2]]
}

#[test]
fn preview_renders_a_lit_disc() {
    let d = tempfile::tempdir().unwrap();
    let ls = unit_sphere(d.path());
    let png_path = d.path().join("p.png");
    let (w, h) = (120u32, 90u32);
    let o = upres(&[
        "preview",
        &s(&ls),
        "-o",
        &s(&png_path),
        "--size",
        &format!("{w}x{h}"),
    ]);
    ok(&o);
    let (pw, ph, buf) = read_png(&png_path);
    assert_eq!((pw, ph), (w, h));
    let px = |x: u32, y: u32| rgb_at(&buf, w, x, y);
    let bg = px(0, 0);
    let lit = |p: [u8; 3]| p != bg && p[2] > 60;
    // The camera frames the active bounding box (half-extent r + band); the sphere is a disc
    // of angular radius asin(r / distance) around the image centre.
    // Active voxels reach r + background (0.15), plus half a voxel.
    let (r, e) = (1.0f64, 1.0 + 0.15);
    let hfov = 2.0 * (0.5f64 * 41.2136 / 50.0).atan();
    let vfov = 2.0 * (0.5 * 41.2136 * h as f64 / w as f64 / 50.0).atan();
    let dist = 1.05 * 3f64.sqrt() * e / (0.5 * hfov.min(vfov)).sin();
    let f_px = 0.5 * w as f64 / (0.5 * hfov).tan();
    let rho = f_px * (r / dist).asin().tan();
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    for (dx, dy) in [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0), (0.7, 0.7)] {
        let at = |k: f64| px((cx + k * rho * dx) as u32, (cy + k * rho * dy) as u32);
        assert!(lit(at(0.8)), "inside the disc ({dx},{dy}): {:?}", at(0.8));
        assert_eq!(at(1.25), bg, "outside the disc ({dx},{dy})");
    }
    let lit_count = (0..w * h).filter(|&i| lit(px(i % w, i / w))).count() as f64;
    let disc = std::f64::consts::PI * rho * rho;
    assert!(
        (lit_count / disc - 1.0).abs() < 0.15,
        "{lit_count} lit pixels, disc {disc}"
    );
    // Errors: not a PNG name, a points file, a missing file.
    let o = upres(&["preview", &s(&ls), "-o", &s(&d.path().join("p.jpg"))]);
    assert_eq!(code(&o), 64);
    let o = upres(&["preview", &s(&ls), "-o", &s(&png_path), "--size", "0x10"]);
    assert_eq!(code(&o), 64);
    let (ply, _) = particles_ply(d.path());
    let pts = d.path().join("pts.vdb");
    ok(&upres(&["convert", &s(&ply), &s(&pts)]));
    let o = upres(&["preview", &s(&pts), "-o", &s(&d.path().join("q.png"))]);
    assert_eq!(code(&o), 65, "{}", stderr(&o));
    assert!(stderr(&o).contains("no float grid"), "{}", stderr(&o));
    assert!(!d.path().join("q.png").exists());
}

#[test]
fn preview_camera_places_the_disc_where_the_lens_says() {
    let d = tempfile::tempdir().unwrap();
    let ls = unit_sphere(d.path());
    let (w, h) = (160u32, 120u32);
    let size = format!("{w}x{h}");
    let png_path = d.path().join("p.png");
    // A pinhole at (0, 0, 8) with a 30° horizontal field of view, looking at `look_x` on the
    // x axis: the sphere's silhouette is (nearly) a disc of angular radius asin(1/8) around
    // the direction of the origin, which projects at f·tan(angle) from the image centre.
    let f_px = 0.5 * w as f64 / (15f64.to_radians()).tan();
    for look_x in [0.0f64, 0.8] {
        let look = format!("{look_x},0,0");
        ok(&upres(&[
            "preview",
            &s(&ls),
            "-o",
            &s(&png_path),
            "--size",
            &size,
            "--eye",
            "0,0,8",
            "--look-at",
            &look,
            "--fov",
            "30",
        ]));
        let (_, _, buf) = read_png(&png_path);
        let px = |x: u32, y: u32| rgb_at(&buf, w, x, y);
        let bg = [33, 33, 38];
        let lit: Vec<(u32, u32)> = (0..w * h)
            .map(|i| (i % w, i / w))
            .filter(|&(x, y)| px(x, y) != bg)
            .collect();
        let n = lit.len() as f64;
        let mx = lit.iter().map(|p| p.0 as f64 + 0.5).sum::<f64>() / n;
        let my = lit.iter().map(|p| p.1 as f64 + 0.5).sum::<f64>() / n;
        // The origin seen from the camera: at angle atan(look_x / 8) to the left of the axis.
        let want_x = 0.5 * w as f64 - f_px * (look_x / 8.0).atan().tan();
        let rho = f_px * (1f64 / 8.0).asin().tan();
        println!("look-at x {look_x}: {n} lit pixels, centroid ({mx:.1}, {my:.1}), want x {want_x:.1}, radius {rho:.1}");
        assert!(
            (mx - want_x).abs() < 0.03 * w as f64,
            "centroid x {mx} vs {want_x}"
        );
        assert!(
            (my - 0.5 * h as f64).abs() < 0.03 * h as f64,
            "centroid y {my}"
        );
        let disc = std::f64::consts::PI * rho * rho;
        assert!((n / disc - 1.0).abs() < 0.1, "{n} lit pixels, disc {disc}");
    }
    // The light comes from above: the top of the disc is brighter than its bottom.
    let (_, _, buf) = read_png(&png_path);
    let blue = |x: u32, y: u32| buf[((y * w + x) * 3 + 2) as usize] as i32;
    let cx = (0.5 * w as f64 - f_px * (0.8f64 / 8.0).atan().tan()) as u32;
    let r = (f_px * 0.125f64.asin().tan()) as u32;
    assert!(
        blue(cx, h / 2 - r / 2) > blue(cx, h / 2 + r / 2),
        "{} vs {}",
        blue(cx, h / 2 - r / 2),
        blue(cx, h / 2 + r / 2)
    );

    // Bad camera values are usage errors that name the option.
    for (flag, value, says) in [
        ("--eye", "1,2", "three finite numbers"),
        ("--eye", "1,2,inf", "three finite numbers"),
        ("--look-at", "a,b,c", "three finite numbers"),
        ("--fov", "1", "between 1 and 170"),
        ("--fov", "170", "between 1 and 170"),
        ("--fov", "nan", "between 1 and 170"),
    ] {
        let o = upres(&["preview", &s(&ls), "-o", &s(&png_path), flag, value]);
        let e = stderr(&o);
        assert_eq!(code(&o), 2, "{flag} {value}: {e}");
        assert!(e.contains(flag) && e.contains(says), "{flag} {value}: {e}");
    }
    let o = upres(&[
        "preview",
        &s(&ls),
        "-o",
        &s(&png_path),
        "--eye",
        "1,1,1",
        "--look-at",
        "1,1,1",
    ]);
    assert_eq!(code(&o), 64, "{}", stderr(&o));
    assert!(stderr(&o).contains("same point"), "{}", stderr(&o));
    // An eye at the default look-at point (the centre of the sphere's box).
    let o = upres(&["preview", &s(&ls), "-o", &s(&png_path), "--eye", "0,0,0"]);
    assert_eq!(code(&o), 65, "{}", stderr(&o));
    assert!(stderr(&o).contains("coincide"), "{}", stderr(&o));
}

#[test]
fn vdb_colliders_remove_points_inside_the_solid() {
    let d = tempfile::tempdir().unwrap();
    write_frames(d.path(), &[1, 2]);
    let p = |x: &str| s(&d.path().join(x));
    // A solid sphere of radius 1.5 centred on the ball's surface.
    let (cc, rc) = (Vec3::new(2.5, 0.0, 0.0), 1.5f32);
    let col = d.path().join("col.vdb");
    ok(&upres(&[
        "__vdb-fixture",
        "sphere",
        &s(&col),
        "--radius",
        "1.5",
        "--center",
        "2.5,0,0",
        "--voxel",
        "0.1",
    ]));
    for f in [1, 2] {
        fs::copy(&col, d.path().join(format!("col.{f:04}.vdb"))).unwrap();
    }
    let i = p("in.$F4.ply");
    let inside = |out: &str| {
        let s = read_surface_ply(&d.path().join(out)).unwrap();
        s.positions
            .iter()
            .filter(|x| (*x - cc).norm() < rc - 0.1)
            .count()
    };
    let mut a = vec!["run", &i, "-o", "X"];
    a.extend_from_slice(FAST);
    // `run` writing the output `flag` to `out`, with the collider `col`.
    let with = |flag: &str, out: &str, col: Option<&str>| {
        let o = p(out);
        let mut a = a.clone();
        a[2] = flag;
        a[3] = &o;
        let c;
        if let Some(x) = col {
            c = p(x);
            a.extend_from_slice(&["--colliders", &c]);
        }
        upres(&a)
    };
    ok(&with("-o", "free.$F4.ply", None));
    ok(&with("-o", "static.$F4.ply", Some("col.vdb")));
    ok(&with("-o", "perframe.$F4.ply", Some("col.$F4.vdb")));
    assert!(inside("free.0002.ply") > 20, "{}", inside("free.0002.ply"));
    assert_eq!(inside("static.0002.ply"), 0);
    assert_eq!(inside("perframe.0002.ply"), 0);
    // The level set is cut at the collider as at an obstacle: its zero crossing goes no
    // deeper into the solid than the contact depth (1.5 voxels) and a voxel. Without the
    // collider the coarse particles' closure runs through the solid.
    let depth_in_collider = |col: Option<&str>| {
        let ls = format!("ls{}.$F4.vdb", col.is_some() as u8);
        ok(&with("--levelset-out", &ls, col));
        let out = python(
            PY_DEEPEST,
            &[&p(&ls.replace("$F4", "0002")), "2.5", "0", "0", "1.5"],
        );
        (field(&out, "deepest"), field(&out, "voxel"))
    };
    let (cut, h) = depth_in_collider(Some("col.vdb"));
    assert!(
        cut > -2.5 * h,
        "deepest crossing {cut} inside the collider (voxel {h})"
    );
    let (free, _) = depth_in_collider(None);
    assert!(free < -0.3, "deepest crossing {free} without the collider");
    // A missing per-frame collider, and a points file as collider.
    fs::remove_file(d.path().join("col.0002.vdb")).unwrap();
    let o = with("-o", "x.$F4.ply", Some("col.$F4.vdb"));
    let e = stderr(&o);
    assert_eq!(code(&o), 66, "{e}");
    assert!(e.contains("col.0002.vdb") && e.contains("frame 2"), "{e}");
    let pts = d.path().join("pts.vdb");
    ok(&upres(&["convert", &p("in.0001.ply"), &s(&pts)]));
    let o = with("-o", "y.$F4.ply", Some("pts.vdb"));
    let e = stderr(&o);
    assert_eq!(code(&o), 65, "{e}");
    assert!(e.contains("pts.vdb") && e.contains("no float grid"), "{e}");
}

#[test]
fn damaged_files_never_take_the_process_down() {
    let d = tempfile::tempdir().unwrap();
    let (ply, _) = particles_ply(d.path());
    let points = houdini_points(d.path(), &ply, "h.vdb", "fxpt16");
    let ls = d.path().join("ls.vdb");
    ok(&upres(&[
        "__vdb-fixture",
        "sphere",
        &s(&ls),
        "--radius",
        "0.5",
        "--voxel",
        "0.05",
    ]));
    let work = d.path().join("work");
    fs::create_dir(&work).unwrap();
    let mut rng = TestRng::new(7);
    let mut tally: HashMap<&str, usize> = HashMap::new();
    for (base, reader) in [(&points, "convert"), (&ls, "preview")] {
        let bytes = fs::read(base).unwrap();
        let mut variants: Vec<Vec<u8>> = Vec::new();
        for k in 0..10 {
            // Truncations spread over the file, including inside the header.
            let at = match k {
                0 => 4,
                1 => 40,
                _ => (bytes.len() as u64 * k / 10) as usize + rng.below(97) as usize,
            };
            variants.push(bytes[..at.min(bytes.len() - 1)].to_vec());
        }
        for _ in 0..20 {
            let mut b = bytes.clone();
            for _ in 0..1 + rng.below(4) {
                let at = rng.below(b.len() as u64) as usize;
                b[at] = rng.u64() as u8;
            }
            variants.push(b);
        }
        for (k, v) in variants.iter().enumerate() {
            let input = work.join(format!("v{k}.vdb"));
            fs::write(&input, v).unwrap();
            let (out, o) = if reader == "convert" {
                let out = work.join(format!("v{k}.ply"));
                (out.clone(), upres(&["convert", &s(&input), &s(&out)]))
            } else {
                let out = work.join(format!("v{k}.png"));
                let o = upres(&["preview", &s(&input), "-o", &s(&out), "--size", "32x24"]);
                (out.clone(), o)
            };
            let e = stderr(&o);
            assert!(
                o.status.code().is_some(),
                "the main process died on variant {k} of {}: {:?}",
                base.display(),
                o.status
            );
            match code(&o) {
                0 => {
                    *tally.entry("read ok").or_default() += 1;
                    if reader == "convert" {
                        let c = read_coarse_ply(&out, None).unwrap();
                        assert!(c.positions.iter().all(|p| p.iter().all(|x| x.is_finite())));
                    } else {
                        assert!(out.exists());
                    }
                    fs::remove_file(&out).unwrap();
                }
                65 => {
                    assert!(
                        e.contains("VDB file") && e.contains(&format!("v{k}.vdb")),
                        "{e}"
                    );
                    assert!(!out.exists(), "no output after an error");
                    if e.contains("crashed") {
                        *tally.entry("reader crashed").or_default() += 1;
                    } else {
                        *tally.entry("clean error").or_default() += 1;
                    }
                }
                c => panic!("variant {k} of {}: exit {c}: {e}", base.display()),
            }
        }
    }
    println!("damaged files: {tally:?}");
    // No temporary files are left behind.
    let left: Vec<_> = fs::read_dir(&work)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

// The cdylib check (no OpenVDB, TBB or C++ runtime in libupres.so) lives in tests/capi.rs,
// which builds the library itself; `cargo test` alone does not produce target/*/libupres.so.

/// The VDB reader processes run the binary's own image: deleting (or replacing) the
/// executable while `upres run` works through a VDB sequence, as a redeploy in the middle of
/// a farm job does, does not stop the run.
#[test]
fn a_run_survives_its_executable_being_deleted() {
    let d = tempfile::tempdir().unwrap();
    let frames: Vec<i64> = (1..=12).collect();
    write_vdb_frames(d.path(), &frames);
    let exe = d.path().join("upres-copy");
    fs::copy(env!("CARGO_BIN_EXE_upres"), &exe).unwrap();
    let out = |f: i64| d.path().join(format!("out.{f:04}.ply"));
    let mut args = vec![
        "run".to_string(),
        s(&d.path().join("vin.$F4.vdb")),
        "--points-out".to_string(),
        s(&d.path().join("out.$F4.ply")),
        "-q".to_string(),
    ];
    args.extend(FAST.iter().map(|a| a.to_string()));
    // Another test thread forking while the copy was open for writing leaves its child holding
    // the file until it execs, and executing the copy then fails with "text file busy" for a
    // moment: try again.
    let mut tries = 0;
    let child = loop {
        match Command::new(&exe)
            .args(&args)
            .env_remove("RUST_LOG")
            .stderr(std::process::Stdio::piped())
            .spawn()
        {
            Err(e) if e.kind() == std::io::ErrorKind::ExecutableFileBusy && tries < 200 => {
                tries += 1;
                std::thread::sleep(std::time::Duration::from_millis(10));
            }
            r => break r.unwrap(),
        }
    };
    let t = std::time::Instant::now();
    while !out(1).exists() {
        assert!(t.elapsed().as_secs() < 120, "no first frame written");
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    fs::remove_file(&exe).unwrap();
    assert!(
        !out(12).exists(),
        "the run finished before its executable was deleted: the test proves nothing"
    );
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in &frames {
        assert!(out(*f).exists(), "frame {f} missing");
    }
}

/// Contact measures of grid `surface` of a file at a solid sphere (y up), against the same
/// frame's level set with the sphere given another way (`ref`). Prints `key=value` pairs:
/// - `cut`: where the liquid covers the sphere (one and two coarse cells out are well inside
///   it), the largest |φ| on the sphere moved 1.5 voxels in (the cut), in voxels; `gap`: how
///   many of those places have outside between the liquid and the solid;
/// - `into`: how deep into the sphere the free surface's crossing voxels go near the
///   waterline (voxels: the contact depth, 1.5, give or take half a voxel);
/// - `step`: on vertical lines from the sphere's outline at the pool's level to 1.5 λc out, a
///   quarter voxel apart, on 72 azimuths, the largest change of the top crossing's height
///   between neighbouring lines beyond the profile's median change, in λc (inf when a line
///   has no crossing: the waterline is broken);
/// - `diff`: the largest |φ − φ_ref| at the voxels within a voxel of either surface, from
///   1.5 voxels inside the sphere to 2 λc out, in λc.
const PY_CONTACT: &str = r#"
import sys
import numpy as np
import pyopenvdb as vdb
path, ref = sys.argv[1], sys.argv[2]
cx, cy, cz, R, lc = map(float, sys.argv[3:8])
c = np.array([cx, cy, cz])
def dense(p):
    g = vdb.read(p, "surface")
    lo, hi = g.evalActiveVoxelBoundingBox()
    lo = np.array(lo) - 3
    a = np.empty(tuple(np.array(hi) + 3 - lo + 1), np.float32)
    g.copyToArray(a, ijk=tuple(int(v) for v in lo))
    return g, a, lo
g, a, lo = dense(path)
h, bg = g.transform.voxelSize()[0], g.background
def sample(w, a=a, lo=lo):
    p = w / h - lo
    b = np.floor(p).astype(int)
    t = p - b
    ok = np.all((b >= 0) & (b < np.array(a.shape) - 1), axis=1)
    b = np.where(ok[:, None], b, 0)
    out = np.zeros(len(w))
    for k in range(8):
        o = np.array([(k >> 2) & 1, (k >> 1) & 1, k & 1])
        i = b + o
        out += np.prod(np.where(o == 1, t, 1 - t), axis=1) * a[i[:, 0], i[:, 1], i[:, 2]]
    return np.where(ok, out, bg)
n = 4000
k = np.arange(n) + 0.5
el, az = np.arccos(1 - 2 * k / n), np.pi * (1 + 5 ** 0.5) * k
u = np.stack([np.cos(az) * np.sin(el), np.cos(el), np.sin(az) * np.sin(el)], 1)
at = lambda s: sample(c + u * (R + s))
wet = (at(lc) < -0.5 * bg) & (at(2 * lc) < -0.5 * bg)
cut = np.abs(at(-1.5 * h)[wet]).max() / h
gap = int((wet & ((at(0.0) > 0) | (at(h) > 0) | (at(2 * h) > 0))).sum())
ys = np.arange(cy, cy + R + 2 * lc, 0.25 * h)
def top(x, z):
    v = sample(np.stack([np.full_like(ys, x), ys, np.full_like(ys, z)], 1))
    s = np.where((v[:-1] < 0) & (v[1:] >= 0))[0]
    return np.nan if len(s) == 0 else ys[s[-1]] + v[s[-1]] / (v[s[-1]] - v[s[-1] + 1]) * 0.25 * h
azs = np.arange(72) * 2 * np.pi / 72
far = R + 2 * lc
level = np.nanmedian([top(cx + far * np.cos(t), cz + far * np.sin(t)) for t in azs])
rim = np.sqrt(max(R * R - (level - cy) ** 2, 0.0))
ds = np.arange(0.0, 1.5 * lc + 1e-9, 0.25 * h)
step = 0.0
for t in azs:
    z = np.array([top(cx + (rim + d) * np.cos(t), cz + (rim + d) * np.sin(t)) for d in ds])
    dz = np.diff(z)
    step = max(step, np.inf if np.isnan(z).any() else np.abs(dz - np.median(dz)).max() / lc)
idx = np.argwhere(np.abs(a) < 0.5 * h) + lo
s = np.linalg.norm(idx * h - c, axis=1) - R
into = -s[np.abs(idx[:, 1] * h - level) < lc].min() / h
_, b, lob = dense(ref)
near = []
for arr, o in ((a, lo), (b, lob)):
    idx = np.argwhere(np.abs(arr) < h) + o
    s = np.linalg.norm(idx * h - c, axis=1) - R
    near.append(idx[(s > -1.5 * h) & (s < 2 * lc)])
pts = np.unique(np.concatenate(near), axis=0) * h
diff = np.abs(sample(pts) - sample(pts, b, lob)).max() / lc
print(f"wet={int(wet.sum())} cut={cut} gap={gap} into={into} step={step} diff={diff}")
"#;

/// Issue 23, item 2 at a VDB collider: a pool at rest (λc = 1) around a sphere given as a
/// level set written by OpenVDB itself (pyopenvdb's createLevelSetSphere, the usual 3-voxel
/// band), at the level set's voxel size and at half of it. Under the liquid the surface is
/// the sphere moved 1.5 voxels in, with no outside between; the free surface runs into the
/// sphere to that depth without a step; the closure next to the sphere is as smooth as item
/// 1 asks; and the level set is the one of the same run with the sphere as an analytic
/// obstacle of the parameter file (the tank walls' path). A collider is asked its distance
/// up to 2 λc out (the coarse particles' mirror images), far beyond its band: read as it is,
/// the coarse closure wrapped round along the sphere (cut off by 3 voxels, the waterline
/// broken, 0.4 λc from the obstacle's level set).
#[test]
fn the_contact_line_at_a_vdb_collider_is_that_of_an_obstacle() {
    let d = tempfile::tempdir().unwrap();
    let p = |x: &str| s(&d.path().join(x));
    let (c, r) = (Vec3::new(5.0, 2.6, 5.0), 2.0f32);
    // Coarse particles on the FLIP lattice of a 10 × 3 × 10 pool, none within a quarter cell
    // of the sphere.
    let mut pos = Vec::new();
    for i in 0..20 {
        for j in 0..6 {
            for k in 0..20 {
                let x = Vec3::new(i as f32, j as f32, k as f32) * 0.5 + Vec3::repeat(0.25);
                if (x - c).norm() > r + 0.25 {
                    pos.push(x);
                }
            }
        }
    }
    let frame = CoarseFrame::from_positions(pos);
    for f in [1, 2] {
        write_coarse_ply(&d.path().join(format!("pool.{f:04}.ply")), &frame).unwrap();
    }
    let domain = r#"{"type": "domain", "min": [0, 0, 0], "max": [10, 20, 10]}"#;
    let sphere = r#"{"type": "sphere", "center": [5, 2.6, 5], "radius": 2}"#;
    for (name, obstacles) in [
        ("tank.json", domain.to_string()),
        ("solid.json", format!("{domain}, {sphere}")),
        ("sphere.json", sphere.to_string()),
    ] {
        let json = format!(r#"{{"lambda_c": 1, "obstacles": [{obstacles}]}}"#);
        fs::write(d.path().join(name), json).unwrap();
    }
    let run = |params: &str, out: &str, collider: Option<&str>| {
        let (i, o, pf) = (p("pool.$F4.ply"), p(out), p(params));
        let mut a = vec!["run", &i, "--levelset-out", &o, "--params", &pf];
        a.extend_from_slice(&FAST[2..]);
        let c;
        if let Some(x) = collider {
            c = p(x);
            a.extend_from_slice(&["--colliders", &c]);
        }
        ok(&upres(&a));
    };
    run("solid.json", "solid.$F4.vdb", None);
    // λf = 1/3: level-set voxels of 1/6.
    for voxel in ["1/6", "1/12"] {
        let col = format!("col{}.vdb", &voxel[2..]);
        python(
            "import sys, pyopenvdb as vdb\n\
             g = vdb.createLevelSetSphere(radius=2.0, center=(5, 2.6, 5), \
             voxelSize=eval(sys.argv[2]), halfWidth=3.0)\n\
             vdb.write(sys.argv[1], grids=[g])",
            &[&p(&col), voxel],
        );
        let out = format!("col{}.$F4.vdb", &voxel[2..]);
        run("tank.json", &out, Some(&col));
        let ls = p(&out.replace("$F4", "0002"));
        let m = python(
            PY_CONTACT,
            &[&ls, &p("solid.0002.vdb"), "5", "2.6", "5", "2", "1"],
        );
        eprintln!("collider voxel {voxel}: {m}");
        let f = |k: &str| field(&m, k);
        assert!(f("wet") > 1000.0, "{m}");
        assert!(
            f("cut") < 0.25 && f("gap") == 0.0,
            "collider voxel {voxel}: {m}"
        );
        assert!(
            (1.0..=2.5).contains(&f("into")),
            "collider voxel {voxel}: {m}"
        );
        assert!(f("step") < 0.05, "collider voxel {voxel}: {m}");
        assert!(f("diff") < 0.1, "collider voxel {voxel}: {m}");
        let sphere = p("sphere.json");
        let (ok, text) = common::meets_smoothness_targets(
            ls.as_ref(),
            &["--params", &sphere, "--near", "2,12"].map(std::ffi::OsStr::new),
        );
        eprintln!("{text}");
        assert!(ok, "collider voxel {voxel}: {text}");
    }
}
