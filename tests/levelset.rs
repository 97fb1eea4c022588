//! The level set written by `upres surface`, read back with OpenVDB's Python bindings.

mod common;

/// The level set of a bumpy ball written by `upres surface` and read back with OpenVDB's
/// Python bindings (scripts/levelset_quality.py) is smooth across voxels: the normal turns by
/// at most 0.3° on average (0.6° at the 90th percentile) across the zero crossing, and |∇φ|
/// is within [0.9, 1.1] at 99.5% of the crossing voxels (the targets of issue 23).
#[cfg(feature = "vdb")]
#[test]
fn a_level_set_written_by_upres_surface_is_smooth_across_voxels() {
    use std::process::Command;
    use upres::{SurfaceFrame, Vec3};
    let dir = tempfile::tempdir().unwrap();
    // λc = 0.25, λf = 0.0625: a ball of radius 1 with bumps of 0.05 (1.6 voxels high, about 30
    // voxels long), its points at spacing λf with the exact normals.
    let dirs = upres::scene::fibonacci_sphere(4000, 0.3);
    let bump = |d: &Vec3| 0.05 * (6.0 * d.x).sin() * (5.0 * d.y).cos();
    let mut s = SurfaceFrame::default();
    for d in &dirs {
        // Normal of r(d) = 1 + b(d) by finite differences on the sphere.
        let r = 1.0 + bump(d);
        let t1 = d.cross(&Vec3::new(0.3, 0.5, 0.8)).normalize();
        let t2 = d.cross(&t1);
        let e = 1e-3;
        let p = |u: f32, v: f32| {
            let q = (d + t1 * u + t2 * v).normalize();
            q * (1.0 + bump(&q))
        };
        let n = (p(e, 0.0) - p(-e, 0.0))
            .cross(&(p(0.0, e) - p(0.0, -e)))
            .normalize();
        let n = if n.dot(d) < 0.0 { -n } else { n };
        s.positions.push(d * r);
        s.rest.push(d * r);
        s.normals.push(n);
    }
    let n = s.positions.len();
    (s.wave, s.curvature, s.amp) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    s.ids = (0..n as u64).collect();
    let input = dir.path().join("ball.0001.ply");
    upres::io::ply::write_surface_ply(&input, &s).unwrap();
    let pattern = dir.path().join("ball.$F4.ply");
    let out = dir.path().join("ls.$F4.vdb");
    let o = Command::new(env!("CARGO_BIN_EXE_upres"))
        .args(["surface", "-q", "--lambda-c", "0.25", "--levelset-out"])
        .arg(&out)
        .arg(&pattern)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (ok, text) = common::meets_smoothness_targets(&dir.path().join("ls.0001.vdb"), &[]);
    eprintln!("{text}");
    assert!(ok, "{text}");
}

/// `levelset_quality.py --obstacle I` measures only the voxels nearest to the parameter
/// file's I-th obstacle: on a ball between a wall and a small sphere, the voxels near each
/// add up to those near either, and a wrong index or a missing parameter file is an error.
#[cfg(feature = "vdb")]
#[test]
fn levelset_quality_measures_near_one_obstacle() {
    use std::process::Command;
    let dir = tempfile::tempdir().unwrap();
    let ls = dir.path().join("ball.vdb");
    let make = Command::new(common::python())
        .arg("-c")
        .arg(
            "import sys, pyopenvdb as v\n\
             g = v.createLevelSetSphere(radius=0.5, center=(0, 0, 0), voxelSize=0.01, halfWidth=3)\n\
             g.name = 'surface'\n\
             v.write(sys.argv[1], grids=[g])",
        )
        .arg(&ls)
        .output()
        .unwrap();
    assert!(
        make.status.success(),
        "{}",
        String::from_utf8_lossy(&make.stderr)
    );
    let params = dir.path().join("params.json");
    std::fs::write(
        &params,
        r#"{"obstacles": [
            {"type": "plane", "point": [0.45, 0, 0], "normal": [-1, 0, 0]},
            {"type": "sphere", "center": [-0.8, 0, 0], "radius": 0.25}]}"#,
    )
    .unwrap();
    let run = |extra: &[&str]| common::levelset_quality(&ls, ["--json"].iter().chain(extra));
    let count = |extra: &[&str]| {
        let mut args = vec!["--params", params.to_str().unwrap(), "--near", "2,12"];
        args.extend_from_slice(extra);
        let o = run(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        r["crossing_voxels"].as_u64().unwrap()
    };
    let (all, wall, sphere) = (
        count(&[]),
        count(&["--obstacle", "0"]),
        count(&["--obstacle", "1"]),
    );
    eprintln!("near either: {all}, the wall: {wall}, the sphere: {sphere}");
    assert!(wall > 100 && sphere > 100);
    assert_eq!(wall + sphere, all);
    let bad = run(&["--params", params.to_str().unwrap(), "--obstacle", "2"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("2 obstacles"));
    assert_eq!(run(&["--obstacle", "0"]).status.code(), Some(2));
}
