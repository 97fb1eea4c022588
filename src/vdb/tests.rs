//! Unit tests of the bridge that call the shim in-process on files they write themselves
//! (the CLI-level tests, with the isolated reader, are in tests/vdb.rs).

use super::mesh::{flip, signed_volume};
use super::shim::{self, AttrData, AttrKind, LevelSet, Mesh, Points, PointsOut, PosCodec, Status};
use super::*;
use std::collections::HashMap;
use upres::test_support::TestRng;
use upres::Vec3;

fn surface_frame(n: usize, offset: Vec3) -> SurfaceFrame {
    let mut r = TestRng::new(42);
    let mut s = SurfaceFrame::default();
    for i in 0..n {
        let p = offset + Vec3::new(r.unit(), r.unit(), r.unit()) * 2.0;
        let nrm = Vec3::new(r.unit() - 0.5, r.unit() - 0.5, r.unit() - 0.5).normalize();
        s.positions.push(p);
        s.rest.push(p - 0.01 * nrm);
        s.normals.push(nrm);
        s.wave.push(r.unit() - 0.5);
        s.curvature.push(r.unit() * 10.0);
        s.amp.push(r.unit() * 0.1);
        s.ids.push(1000 + 7 * i as u64);
    }
    s
}

/// Tolerance of a position stored voxel-relative with `quantum` (in voxels).
fn tol(x: f32, voxel: f64, quantum: f64) -> f32 {
    (quantum * voxel) as f32 + 4.0 * x.abs().max(1.0) * f32::EPSILON
}

#[test]
fn surface_points_round_trip_matched_by_id() {
    let d = tempfile::tempdir().unwrap();
    let path = d.path().join("surf.vdb");
    let s = surface_frame(5000, Vec3::new(0.3, -1.7, 12.5));
    let voxel = write_surface_points(&path, &s, standard_meta(Some(7))).unwrap();
    assert!(voxel > 0.0 && voxel < 2.0, "voxel {voxel}");
    let p = Points::read(&path, None).unwrap();
    assert_eq!(p.grid_name(), "points");
    assert_eq!(p.len(), s.len());
    for (name, kind) in [
        ("P", AttrKind::Vec3),
        ("rest", AttrKind::Vec3),
        ("N", AttrKind::Vec3),
        ("wave", AttrKind::Float),
        ("curvature", AttrKind::Float),
        ("amp", AttrKind::Float),
        ("id", AttrKind::Int64),
    ] {
        assert_eq!(p.attr_kind(name).0, kind, "{name}");
    }
    let pos = p.positions().unwrap();
    let rest = p.attr_vec3("rest").unwrap();
    let n = p.attr_vec3("N").unwrap();
    let wave = p.attr_f32("wave").unwrap();
    let curv = p.attr_f32("curvature").unwrap();
    let amp = p.attr_f32("amp").unwrap();
    let ids = p.attr_int("id").unwrap();
    let index: HashMap<u64, usize> = s.ids.iter().enumerate().map(|(k, &i)| (i, k)).collect();
    let mut seen = vec![false; s.len()];
    let mut reordered = false;
    for (k, &id) in ids.iter().enumerate() {
        let j = index[&(id as u64)];
        assert!(!seen[j], "id {id} twice");
        seen[j] = true;
        reordered |= j != k;
        for (&a, &b) in pos[k].iter().zip(s.positions[j].iter()) {
            // fxpt16: truncation to 1/65535 of a voxel.
            assert!(
                (a - b).abs() <= tol(b, voxel, 1.0 / 65535.0),
                "P {a} vs {b}"
            );
        }
        assert_eq!(rest[k], s.rest[j]);
        assert_eq!(n[k], s.normals[j]);
        assert_eq!(
            (wave[k], curv[k], amp[k]),
            (s.wave[j], s.curvature[j], s.amp[j])
        );
    }
    assert!(seen.iter().all(|&x| x));
    assert!(reordered, "OpenVDB orders points by voxel");
}

#[test]
fn null_codec_positions_are_float_exact_up_to_the_voxel_offset() {
    let d = tempfile::tempdir().unwrap();
    let path = d.path().join("p.vdb");
    let s = surface_frame(2000, Vec3::new(-3.0, 0.5, 7.0));
    let ids: Vec<i32> = (0..s.len() as i32).collect();
    shim::write_points(
        &path,
        &PointsOut {
            grid_name: "flip",
            positions: &s.positions,
            codec: PosCodec::Null,
            voxel_size: Some(0.0173),
            points_per_voxel: 8,
            translation: [0.3, -1.7, 12.5],
            attrs: vec![("id", AttrData::I32(&ids))],
            meta: vec![],
        },
    )
    .unwrap();
    let p = Points::read(&path, Some("flip")).unwrap();
    assert_eq!(p.attr_kind("id").0, AttrKind::Int32);
    let pos = p.positions().unwrap();
    for (k, id) in p.attr_int("id").unwrap().into_iter().enumerate() {
        let b = s.positions[id as usize];
        for c in 0..3 {
            assert!(
                (pos[k][c] - b[c]).abs() <= tol(b[c], 0.0173, 0.0),
                "{pos:?}"
            );
        }
    }
}

#[test]
fn point_read_errors_name_grid_and_attribute() {
    let d = tempfile::tempdir().unwrap();
    let e = Points::read(&d.path().join("missing.vdb"), None)
        .err()
        .unwrap();
    assert_eq!(e.status, Status::Io);
    let path = d.path().join("p.vdb");
    let s = surface_frame(100, Vec3::zeros());
    write_surface_points(&path, &s, vec![]).unwrap();
    let e = Points::read(&path, Some("flip")).err().unwrap();
    assert_eq!(e.status, Status::Key);
    assert!(
        e.message.contains("'flip'") && e.message.contains("'points'"),
        "{e}"
    );
    let p = Points::read(&path, None).unwrap();
    let e = p.attr_f32("pscale").unwrap_err();
    assert!(
        e.status == Status::Key && e.message.contains("'pscale'"),
        "{e}"
    );
    let e = p.attr_f32("N").unwrap_err();
    assert!(
        e.status == Status::Type && e.message.contains("vec3s"),
        "{e}"
    );
    let e = p.attr_int("wave").unwrap_err();
    assert_eq!(e.status, Status::Type);

    let no_p = d.path().join("nop.vdb");
    shim::rename_attribute(&path, "P", "Pold", &no_p).unwrap();
    let e = Points::read(&no_p, None).err().unwrap();
    assert!(e.status == Status::Key && e.message.contains("'P'"), "{e}");

    let v3i = d.path().join("v3i.vdb");
    shim::add_vec3i_attribute(&path, "v", &v3i).unwrap();
    let p = Points::read(&v3i, None).unwrap();
    assert_eq!(p.attr_kind("v"), (AttrKind::Other, "vec3i".to_string()));
    assert_eq!(p.attr_vec3("v").unwrap_err().status, Status::Type);

    let ls = sphere(1.0, 0.1);
    let lsf = d.path().join("ls.vdb");
    write_levelsets(&lsf, &[&ls], &[]).unwrap();
    let e = Points::read(&lsf, None).err().unwrap();
    assert!(
        e.status == Status::Key && e.message.contains("no point data grid"),
        "{e}"
    );
    let e = Points::read(&lsf, Some("surface")).err().unwrap();
    assert_eq!(e.status, Status::Type);
}

#[test]
fn a_failed_write_leaves_no_file() {
    let d = tempfile::tempdir().unwrap();
    let path = d.path().join("bad.vdb");
    let s = surface_frame(10, Vec3::zeros());
    let short = [1.0f32; 3];
    let r = write_vdb_atomic(&path, |tmp| {
        shim::write_points(
            tmp,
            &PointsOut {
                grid_name: "points",
                positions: &s.positions,
                codec: PosCodec::Fxpt16,
                voxel_size: None,
                points_per_voxel: 8,
                translation: [0.0; 3],
                attrs: vec![("w", AttrData::F32(&short))],
                meta: vec![],
            },
        )
        .map(|_| ())
    });
    assert!(r.is_err());
    assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 0);
}

/// The level set of a sphere of radius `r` at the origin, from its analytic narrow band.
fn sphere(r: f32, voxel: f32) -> LevelSet {
    let band = crate::cli::vdb_fixture::sphere_band(Vec3::zeros(), r, voxel, 3.0);
    LevelSet::from_band(voxel as f64, &band).unwrap()
}

fn closed_edges(m: &Mesh) -> Result<(), String> {
    let mut edges: HashMap<(u32, u32), i32> = HashMap::new();
    let faces = m
        .tris
        .iter()
        .map(|t| t.to_vec())
        .chain(m.quads.iter().map(|q| q.to_vec()));
    for f in faces {
        for k in 0..f.len() {
            let (a, b) = (f[k], f[(k + 1) % f.len()]);
            *edges.entry((a.min(b), a.max(b))).or_default() += 1;
        }
    }
    match edges.iter().find(|(_, &c)| c != 2) {
        Some((e, c)) => Err(format!("edge {e:?} has {c} faces")),
        None => Ok(()),
    }
}

#[test]
fn sphere_level_set_is_valid_meshes_closed_and_renders() {
    let (r, voxel) = (1.0f32, 0.05f32);
    let mut ls = sphere(r, voxel);
    let info = ls.info().unwrap();
    assert!(info.is_level_set && info.axis_aligned);
    assert!((info.background - 0.15).abs() < 1e-6);
    assert_eq!(ls.name(), "surface");
    assert_eq!(ls.check().unwrap(), None, "checkLevelSet");
    let s = ls
        .sample(&[
            Vec3::zeros(),
            Vec3::new(0.3, -0.2, 0.1),
            Vec3::new(3.0, 0.0, 0.0),
            Vec3::new(0.0, r, 0.0),
            Vec3::new(0.0, 0.0, r + 0.05),
        ])
        .unwrap();
    assert_eq!(
        s[0], -info.background,
        "deep inside: -background (flood fill)"
    );
    assert_eq!(s[1], -info.background);
    assert_eq!(s[2], info.background, "far outside: +background");
    assert!(s[3].abs() < 0.01 * voxel, "on the sphere: {}", s[3]);
    assert!((s[4] - 0.05).abs() < 0.05 * voxel, "{}", s[4]);

    let raw = ls.mesh(0.0).unwrap();
    closed_edges(&raw).unwrap();
    let n = raw.positions.len() as f32;
    // About one vertex per surface voxel face: area / voxel².
    let expect = 4.0 * std::f32::consts::PI * r * r / (voxel * voxel);
    assert!(
        n > 0.7 * expect && n < 1.5 * expect,
        "{n} vertices, ~{expect}"
    );
    for p in &raw.positions {
        let d = Vec3::new(p[0], p[1], p[2]).norm();
        assert!((d - r).abs() < 0.1 * voxel, "vertex at radius {d}");
    }
    let vol = signed_volume(&raw);
    let want = 4.0 / 3.0 * std::f64::consts::PI;
    // OpenVDB winds its faces clockwise seen from outside (negative volume); the CLI flips.
    assert!((vol + want).abs() < 0.01 * want, "raw mesh volume {vol}");
    let mut m = raw.clone();
    flip(&mut m);
    assert!((signed_volume(&m) - want).abs() < 0.01 * want);

    let (w, h) = (64u32, 48u32);
    let img = ls.render(w, h, None, &shim::Camera::default()).unwrap();
    assert_eq!(img.len(), (w * h * 3) as usize);
    let px = |x: u32, y: u32| {
        let i = ((y * w + x) * 3) as usize;
        [img[i], img[i + 1], img[i + 2]]
    };
    assert_eq!(px(0, 0), [33, 33, 38], "background colour in the corner");
    let c = px(w / 2, h / 2);
    assert!(
        c[2] > 100 && c != px(0, 0),
        "lit sphere in the centre: {c:?}"
    );
    // Dense copy agrees with the sampler at voxel centres.
    let dense = ls.dense([-2, -2, -2], [5, 5, 5]).unwrap();
    assert!(dense.iter().all(|&v| v == -info.background));
}

#[test]
fn particles_rasterize_dilated_smoothed_and_eroded_to_a_closed_coarse_level_set() {
    // A 5×5×5 block of particles 0.1 apart.
    let pts: Vec<Vec3> = (0..125)
        .map(|i| Vec3::new((i % 5) as f32, ((i / 5) % 5) as f32, (i / 25) as f32) * 0.1)
        .collect();
    let e = LevelSet::from_particles_smooth(&pts, 0.01, 0.0, 0, 0.01, 3.0)
        .err()
        .unwrap();
    assert_eq!(e.status, Status::Value);
    assert!(e.message.contains("below 1.5 voxels"), "{}", e.message);
    let mut ls = LevelSet::from_particles_smooth(&pts, 0.1, 0.05, 2, 0.025, 3.0).unwrap();
    assert_eq!(ls.name(), "coarse");
    assert_eq!(ls.check().unwrap(), None, "OpenVDB's checkLevelSet");
    let info = ls.info().unwrap();
    assert!((info.background - 0.075).abs() < 1e-6, "3 voxels: {info:?}");
    // Rasterized at 0.15, eroded back to 0.1: 0.07 below the bottom layer is inside, 0.13
    // below outside (it would be inside the dilated spheres).
    let s = ls
        .sample(&[
            Vec3::new(0.2, 0.2, 0.2),
            Vec3::new(0.2, 0.2, -0.07),
            Vec3::new(0.2, 0.2, -0.13),
            Vec3::new(2.0, 2.0, 2.0),
        ])
        .unwrap();
    assert!(
        s[0] < 0.0 && s[1] < 0.0 && s[2] > 0.0 && s[3] > 0.0,
        "{s:?}"
    );
    // The flat face sits at the radius, 0.1 below the bottom layer, within a voxel.
    let face = ls.sample(&[Vec3::new(0.2, 0.2, -0.1)]).unwrap()[0];
    assert!(face.abs() < 0.025, "{face}");
    ls.set_name("c2").unwrap();
    assert_eq!(ls.name(), "c2");
    closed_edges(&ls.mesh(0.0).unwrap()).unwrap();
}

#[test]
fn level_set_band_values_are_checked() {
    let one = [1u64, 0, 0, 0, 0, 0, 0, 0];
    let leaf = |v: &[f32]| LevelSet::from_leaves(0.1, 0.3, &[[0, 0, 0]], &[one], v);
    assert!(leaf(&[0.1]).is_ok());
    for bad in [0.5, f32::NAN] {
        assert_eq!(leaf(&[bad]).err().unwrap().status, Status::Value, "{bad}");
    }
    // Mask and values disagree.
    assert!(leaf(&[]).is_err());
    assert!(leaf(&[0.1, 0.1]).is_err());
    let off = |origins: &[[i32; 3]], masks: &[[u64; 8]], v: &[f32]| {
        LevelSet::from_leaves(0.1, 0.3, origins, masks, v)
            .err()
            .map(|e| e.status)
    };
    // An origin off the 8-voxel lattice, leaves out of order, two origins for one mask.
    assert_eq!(off(&[[4, 0, 0]], &[one], &[0.1]), Some(Status::Value));
    assert_eq!(
        off(&[[8, 0, 0], [0, 0, 0]], &[one, one], &[0.1, 0.1]),
        Some(Status::Value)
    );
    assert_eq!(
        off(&[[0, 0, 0], [0, 0, 0]], &[one, one], &[0.1, 0.1]),
        Some(Status::Value)
    );
    assert_eq!(
        off(&[[0, 0, 0], [8, 0, 0]], &[one], &[0.1]),
        Some(Status::Value)
    );
    assert!(LevelSet::from_leaves(0.0, 0.3, &[], &[], &[]).is_err());
}

#[test]
fn file_info_lists_grids_attributes_and_checks() {
    let d = tempfile::tempdir().unwrap();
    let path = d.path().join("two.vdb");
    let a = sphere(1.0, 0.1);
    let mut b = sphere(0.5, 0.1);
    b.set_name("small").unwrap();
    write_levelsets(&path, &[&a, &b], &standard_meta(Some(3))).unwrap();
    let g = shim::file_info(&path, true).unwrap();
    // OpenVDB lists grids by name.
    let g: Vec<_> = ["small", "surface"]
        .iter()
        .map(|n| g.iter().find(|x| x.name == *n).unwrap().clone())
        .collect();
    let g = [g[1].clone(), g[0].clone()];
    assert_eq!(g[0].grid_class, "level set");
    assert_eq!(g[0].levelset_check.as_deref(), Some(""));
    assert!((g[0].voxel_size[0] - 0.1).abs() < 1e-7);
    assert_eq!(g[0].background, Some(0.3));
    assert!(g[0].points.is_none());

    let pts = d.path().join("p.vdb");
    write_surface_points(&pts, &surface_frame(300, Vec3::zeros()), vec![]).unwrap();
    let g = shim::file_info(&pts, false).unwrap();
    assert_eq!(g[0].points, Some(300));
    let attrs: Vec<(&str, &str, &str)> = g[0]
        .attributes
        .iter()
        .map(|a| (a.name.as_str(), a.value_type.as_str(), a.codec.as_str()))
        .collect();
    assert_eq!(attrs[0], ("P", "vec3s", "fxpt16"));
    assert!(attrs.contains(&("id", "int64", "null")), "{attrs:?}");
    assert!(attrs.contains(&("wave", "float", "null")), "{attrs:?}");
}

#[test]
fn bindings_report_the_openvdb_version() {
    assert!(
        shim::openvdb_version().starts_with("10."),
        "{}",
        shim::openvdb_version()
    );
}

#[test]
fn the_same_grids_give_the_same_file_bytes() {
    let d = tempfile::tempdir().unwrap();
    let write = |name: &str, r: f32| {
        let p = d.path().join(name);
        write_levelsets(&p, &[&sphere(r, 0.1)], &standard_meta(Some(3))).unwrap();
        std::fs::read(&p).unwrap()
    };
    let (a, b, c) = (
        write("a.vdb", 1.0),
        write("b.vdb", 1.0),
        write("c.vdb", 0.9),
    );
    assert!(a == b, "two writes of one level set differ");
    let uuid = |f: &[u8]| String::from_utf8(f[UUID_AT..UUID_AT + UUID_LEN].to_vec()).unwrap();
    assert_ne!(uuid(&a), uuid(&c));
    // A version-8, RFC 9562 variant UUID.
    let u = uuid(&a);
    let groups: Vec<usize> = u.split('-').map(str::len).collect();
    assert_eq!(groups, [8, 4, 4, 4, 12], "{u}");
    assert_eq!(&u[14..15], "8", "{u}");
    assert!("89ab".contains(&u[19..20]), "{u}");
    // OpenVDB reads the file (and the points writer goes through the same path).
    assert_eq!(
        shim::file_info(&d.path().join("a.vdb"), true)
            .unwrap()
            .len(),
        1
    );
    let pts = |name: &str| {
        let p = d.path().join(name);
        write_surface_points(&p, &surface_frame(300, Vec3::zeros()), vec![]).unwrap();
        std::fs::read(&p).unwrap()
    };
    assert!(pts("p.vdb") == pts("q.vdb"));
}

#[test]
fn the_content_hash_does_not_depend_on_how_the_bytes_arrive() {
    let data: Vec<u8> = (0..1000u32).map(|i| (i * 7 + i / 13) as u8).collect();
    let whole = {
        let mut h = ContentHash::new();
        h.update(&data);
        h.finish()
    };
    for split in [1, 3, 8, 9, 500, 999] {
        let mut h = ContentHash::new();
        for c in data.chunks(split) {
            h.update(c);
        }
        assert_eq!(h.finish(), whole, "chunks of {split}");
    }
    let mut h = ContentHash::new();
    h.update(&data[..999]);
    assert_ne!(h.finish(), whole);
    let mut other = data.clone();
    other[500] ^= 1;
    let mut h = ContentHash::new();
    h.update(&other);
    assert_ne!(h.finish(), whole);
}

/// The collider's dense copy (what `job_collider` hands the engine) of a level set.
fn dense_sdf(ls: &LevelSet) -> upres::obstacles::GridSdf {
    let info = ls.info().unwrap();
    let (lo, hi) = info.bbox.unwrap();
    let min = lo.map(|v| v - COLLIDER_PAD as i32);
    let dims: [u32; 3] = std::array::from_fn(|k| (hi[k] - min[k]) as u32 + COLLIDER_PAD + 1);
    let values = ls.dense(min, dims).unwrap();
    let vs = info.voxel_size as f32;
    let origin = Vec3::new(min[0] as f32, min[1] as f32, min[2] as f32) * vs;
    upres::obstacles::GridSdf::new(origin, vs, dims.map(|d| d as usize), values).unwrap()
}

/// A collider's narrow band (3 voxels, OpenVDB's default) is widened to the reach the engine
/// and the level set ask: there its distances and gradients are the sphere's. Unwidened, it
/// says "far" beyond its band (no distance, no mirror images: the level set's coarse closure
/// then wraps round along the solid).
#[test]
fn a_collider_band_is_widened_to_the_reach() {
    use upres::obstacles::Sdf;
    let (r, h) = (1.0f32, 0.05f32);
    let mut ls = sphere(r, h);
    let narrow = dense_sdf(&ls);
    let reach = 0.6;
    ls.widen(reach as f64).unwrap();
    let wide = dense_sdf(&ls);
    let dirs = upres::scene::fibonacci_sphere(500, 0.1);
    let (mut err, mut turn) = (0.0f32, 0.0f32);
    for d in &dirs {
        for k in -12..=12 {
            let s = k as f32 * 0.05 * reach;
            let (v, g) = wide.eval(&(d * (r + s)));
            err = err.max((v - s).abs() / h);
            turn = turn.max(g.dot(d).clamp(-1.0, 1.0).acos().to_degrees());
        }
        assert_eq!(narrow.eval(&(d * (r + 0.3))).0, f32::MAX);
    }
    eprintln!("widened: largest distance error {err:.3} voxel, gradient turn {turn:.2}°");
    assert!(err < 0.25 && turn < 3.0, "{err} voxel, {turn}°");
    // A band already that wide stays as it is.
    let n = ls.info().unwrap().active_voxels;
    ls.widen(0.5 * reach as f64).unwrap();
    assert_eq!(ls.info().unwrap().active_voxels, n);
    assert!(ls.widen(f64::NAN).is_err());
}
