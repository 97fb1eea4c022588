//! Real CPython driving the ctypes binding (`houdini_scripts/python/upres`) on this build's
//! `libupres.so`: the same output as the Rust API bit for bit, errors as exceptions, and a
//! panic survived.

mod common;

use common::run_python;
use std::path::Path;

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
