//! Tests of the PLY reader and writer, including files written by another implementation
//! (ply-rs-bw, a dev-dependency) and damaged files of every kind.

use super::header::{MAX_HEADER_BYTES, VERTEX};
use super::*;
use crate::frame::{CoarseFrame, SurfaceFrame};
use crate::hash::TestRng;
use crate::io::IoError;
use crate::math::Vec3;
use ply_rs_bw::ply::{
    Addable, DefaultElement, ElementDef, Encoding, Ply, Property, PropertyDef, PropertyType,
    ScalarType,
};
use ply_rs_bw::writer::Writer;
use std::fs;
use std::path::{Path, PathBuf};

fn put(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    fs::write(&p, bytes).unwrap();
    p
}

/// A random coordinate in [-1000, 1000).
fn coord(r: &mut TestRng) -> f32 {
    r.range(-1000.0, 1000.0)
}

fn sample_coarse(n: usize, seed: u64) -> CoarseFrame {
    let mut r = TestRng::new(seed);
    let mut v = |_| Vec3::new(coord(&mut r), coord(&mut r), coord(&mut r));
    let positions: Vec<Vec3> = (0..n).map(&mut v).collect();
    let velocities: Vec<Vec3> = (0..n).map(&mut v).collect();
    CoarseFrame {
        positions,
        velocities: Some(velocities),
        ids: Some((0..n as i64).map(|i| i * 7 - 3).collect()),
        mask: Some((0..n).map(|i| (i % 5) as f32 * 0.25).collect()),
    }
}

fn sample_surface(n: usize) -> SurfaceFrame {
    let mut r = TestRng::new(99);
    let mut v = || Vec3::new(coord(&mut r), coord(&mut r), coord(&mut r));
    SurfaceFrame {
        positions: (0..n).map(|_| v()).collect(),
        rest: (0..n).map(|_| v()).collect(),
        normals: (0..n).map(|_| v()).collect(),
        wave: (0..n).map(|i| i as f32 * 0.5).collect(),
        curvature: (0..n).map(|i| -(i as f32)).collect(),
        amp: (0..n).map(|i| 1.0 / (i as f32 + 1.0)).collect(),
        ids: (0..n as u64).map(|i| i * 1000).collect(),
    }
}

fn bits3(v: &[Vec3]) -> Vec<[u32; 3]> {
    v.iter()
        .map(|p| [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()])
        .collect()
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn coarse_round_trip_is_bit_exact() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = sample_coarse(257, 1);
    // Special values survive bit for bit.
    c.positions[0] = Vec3::new(-0.0, f32::MIN_POSITIVE / 3.0, f32::INFINITY);
    c.positions[1] = Vec3::new(f32::from_bits(0x7fc0_1234), f32::MAX, f32::MIN);
    c.ids.as_mut().unwrap()[2] = i64::from(i32::MIN);
    c.ids.as_mut().unwrap()[3] = i64::from(i32::MAX);
    let p = dir.path().join("c.ply");
    write_coarse_ply(&p, &c).unwrap();
    let back = read_coarse_ply(&p, Some("mask")).unwrap();
    assert_eq!(bits3(&back.positions), bits3(&c.positions));
    assert_eq!(
        bits3(back.velocities.as_ref().unwrap()),
        bits3(c.velocities.as_ref().unwrap())
    );
    assert_eq!(back.ids, c.ids);
    assert_eq!(
        bits(back.mask.as_ref().unwrap()),
        bits(c.mask.as_ref().unwrap())
    );

    // Without asking for the mask it is ignored.
    let back = read_coarse_ply(&p, None).unwrap();
    assert!(back.mask.is_none());
    assert_eq!(back.ids, c.ids);
}

#[test]
fn coarse_positions_only_and_empty() {
    let dir = tempfile::tempdir().unwrap();
    let c = CoarseFrame::from_positions(vec![Vec3::new(1.0, 2.0, 3.0); 3]);
    let p = dir.path().join("c.ply");
    write_coarse_ply(&p, &c).unwrap();
    assert_eq!(read_coarse_ply(&p, None).unwrap(), c);

    let empty = CoarseFrame::default();
    write_coarse_ply(&p, &empty).unwrap();
    assert_eq!(read_coarse_ply(&p, None).unwrap(), empty);
}

#[test]
fn coarse_write_rejects_bad_data() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("c.ply");
    let mut c = sample_coarse(4, 2);
    c.ids.as_mut().unwrap()[1] = i64::from(i32::MAX) + 1;
    let e = write_coarse_ply(&p, &c).unwrap_err().to_string();
    assert!(e.contains("c.ply") && e.contains("2147483648"), "{e}");
    let mut c = sample_coarse(4, 2);
    c.mask.as_mut().unwrap().pop();
    let e = write_coarse_ply(&p, &c).unwrap_err().to_string();
    assert!(e.contains("mask"), "{e}");
    let mut c = sample_coarse(4, 2);
    c.velocities.as_mut().unwrap().push(Vec3::zeros());
    assert!(write_coarse_ply(&p, &c).is_err());
    assert!(!p.exists());
    assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 0);
}

#[test]
fn surface_round_trip_is_bit_exact() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = sample_surface(1000);
    s.ids[0] = u64::from(u32::MAX);
    s.wave[1] = -0.0;
    let p = dir.path().join("s.ply");
    write_surface_ply(&p, &s).unwrap();
    let back = read_surface_ply(&p).unwrap();
    assert_eq!(back, s);
    assert_eq!(bits(&back.wave), bits(&s.wave));

    // Header layout as documented.
    let bytes = fs::read(&p).unwrap();
    let text = String::from_utf8_lossy(&bytes[..400]);
    let expected = "format binary_little_endian 1.0\ncomment upres surface frame\n\
        element vertex 1000\nproperty float x\nproperty float y\nproperty float z\n\
        property float rx\nproperty float ry\nproperty float rz\nproperty float nx\n\
        property float ny\nproperty float nz\nproperty float wave\n\
        property float curvature\nproperty float amp\nproperty uint id\nend_header\n";
    assert!(text.starts_with(&format!("ply\n{expected}")), "{text}");
    let header_len = 4 + expected.len();
    assert_eq!(bytes.len(), header_len + 1000 * 52);

    // The surface file is also readable as coarse particles (positions + ids).
    let c = read_coarse_ply(&p, Some("amp")).unwrap();
    assert_eq!(c.positions, s.positions);
    assert_eq!(c.mask.unwrap(), s.amp);
    assert_eq!(
        c.ids.unwrap(),
        s.ids.iter().map(|&i| i as i64).collect::<Vec<_>>()
    );
}

#[test]
fn surface_write_rejects_bad_data() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("s.ply");
    let mut s = sample_surface(10);
    s.ids[7] = u64::from(u32::MAX) + 1;
    let e = write_surface_ply(&p, &s).unwrap_err();
    assert!(matches!(e, IoError::InvalidData { .. }));
    let msg = e.to_string();
    assert!(msg.contains("s.ply") && msg.contains("4294967296"), "{msg}");
    let mut s = sample_surface(10);
    s.normals.pop();
    let msg = write_surface_ply(&p, &s).unwrap_err().to_string();
    assert!(msg.contains("normals"), "{msg}");
    assert!(!p.exists());
}

#[test]
fn surface_read_needs_all_properties() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("c.ply");
    write_coarse_ply(&p, &sample_coarse(3, 3)).unwrap();
    let e = read_surface_ply(&p).unwrap_err();
    match &e {
        IoError::MissingProperty { property, .. } => assert_eq!(property, "rx"),
        other => panic!("{other}"),
    }
    let negative = put(
        dir.path(),
        "neg.ply",
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
          property float z\nproperty float rx\nproperty float ry\nproperty float rz\n\
          property float nx\nproperty float ny\nproperty float nz\nproperty float wave\n\
          property float curvature\nproperty float amp\nproperty int id\nend_header\n\
          0 0 0 0 0 0 0 0 1 0 0 0 -4\n",
    );
    let msg = read_surface_ply(&negative).unwrap_err().to_string();
    assert!(msg.contains("negative id -4"), "{msg}");
}

/// The expected content of the hand-written / crate-written test files below.
fn expected_three() -> CoarseFrame {
    CoarseFrame {
        positions: vec![
            Vec3::new(0.5, -1.25, 2.0),
            Vec3::new(1e-3, 3.0, -4.5),
            Vec3::new(100.0, 0.0, -0.0),
        ],
        velocities: Some(vec![
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, -2.0, 0.0),
            Vec3::new(0.0, 0.0, 3.5),
        ]),
        ids: Some(vec![10, -20, 30]),
        mask: Some(vec![0.0, 0.5, 1.0]),
    }
}

#[test]
fn reads_ascii_with_extras() {
    let dir = tempfile::tempdir().unwrap();
    let text = "ply\r\nformat ascii 1.0\r\ncomment made by hand\r\nobj_info test\r\n\
        element vertex 3\r\nproperty double x\r\nproperty float y\r\nproperty float z\r\n\
        property uchar red\r\nproperty list uchar int idx\r\nproperty float vx\r\n\
        property float vy\r\nproperty float vz\r\nproperty short id\r\n\
        property float density\r\nelement face 1\r\nproperty list uchar int vertex_indices\r\n\
        end_header\r\n\
        0.5 -1.25 2 255 2 7 8 1 0 0 10 0\r\n\
        1e-3 3.0 -4.5 0 0 0 -2 0 -20 0.5\r\n\
        \t100 0 -0 1 1 9  0 0 3.5 30 1\r\n\
        3 0 1 2\r\n";
    let p = put(dir.path(), "a.ply", text.as_bytes());
    let c = read_coarse_ply(&p, Some("density")).unwrap();
    assert_eq!(c, expected_three());
    assert_eq!(c.positions[2].z.to_bits(), (-0.0f32).to_bits());
    // An integer property may serve as the mask too.
    let c = read_coarse_ply(&p, Some("red")).unwrap();
    assert_eq!(c.mask.unwrap(), vec![255.0, 0.0, 1.0]);
    // Even the id itself.
    let c = read_coarse_ply(&p, Some("id")).unwrap();
    assert_eq!(c.mask.unwrap(), vec![10.0, -20.0, 30.0]);
}

/// Writes `expected_three()` with ply-rs-bw's own writer (x y z as double, a face element
/// first, list properties in both elements) in the given encoding.
///
/// ply-rs-bw 1.0.0's binary writer stores the element count instead of the list length as
/// the length of every list, so all lists here are given exactly that many items to keep the
/// binary output valid.
fn crate_written(encoding: Encoding) -> Vec<u8> {
    let c = expected_three();
    let mut ply = Ply::<DefaultElement>::new();
    ply.header.encoding = encoding;
    let mut face = ElementDef::new("face".into());
    face.properties.add(PropertyDef::new(
        "vertex_indices".into(),
        PropertyType::List(ScalarType::UShort, ScalarType::Int),
    ));
    face.properties.add(PropertyDef::new(
        "flag".into(),
        PropertyType::Scalar(ScalarType::Char),
    ));
    ply.header.elements.add(face);
    let mut vertex = ElementDef::new(VERTEX.into());
    let scalar = |n: &str, t: ScalarType| PropertyDef::new(n.into(), PropertyType::Scalar(t));
    for n in ["x", "y", "z"] {
        vertex.properties.add(scalar(n, ScalarType::Double));
    }
    vertex.properties.add(PropertyDef::new(
        "tags".into(),
        PropertyType::List(ScalarType::UChar, ScalarType::Short),
    ));
    for n in ["vx", "vy", "vz"] {
        vertex.properties.add(scalar(n, ScalarType::Float));
    }
    vertex.properties.add(scalar("id", ScalarType::Int));
    vertex.properties.add(scalar("m", ScalarType::Double));
    ply.header.elements.add(vertex);

    let faces: Vec<DefaultElement> = (0..2)
        .map(|k| {
            let mut f = DefaultElement::new();
            f.insert("vertex_indices".into(), Property::ListInt(vec![1, k]));
            f.insert("flag".into(), Property::Char(-1));
            f
        })
        .collect();
    ply.payload.insert("face".into(), faces);
    let v = c.velocities.as_ref().unwrap();
    let vertices: Vec<DefaultElement> = (0..3)
        .map(|i| {
            let mut e = DefaultElement::new();
            let p = c.positions[i];
            e.insert("x".into(), Property::Double(p.x.into()));
            e.insert("y".into(), Property::Double(p.y.into()));
            e.insert("z".into(), Property::Double(p.z.into()));
            e.insert("tags".into(), Property::ListShort(vec![i as i16; 3]));
            e.insert("vx".into(), Property::Float(v[i].x));
            e.insert("vy".into(), Property::Float(v[i].y));
            e.insert("vz".into(), Property::Float(v[i].z));
            e.insert(
                "id".into(),
                Property::Int(c.ids.as_ref().unwrap()[i] as i32),
            );
            e.insert(
                "m".into(),
                Property::Double(c.mask.as_ref().unwrap()[i].into()),
            );
            e
        })
        .collect();
    ply.payload.insert(VERTEX.into(), vertices);
    let mut out = Vec::new();
    Writer::new().write_ply(&mut out, &mut ply).unwrap();
    out
}

#[test]
fn reads_files_written_by_ply_rs_in_all_encodings() {
    let dir = tempfile::tempdir().unwrap();
    for (k, enc) in [
        Encoding::Ascii,
        Encoding::BinaryBigEndian,
        Encoding::BinaryLittleEndian,
    ]
    .into_iter()
    .enumerate()
    {
        let p = put(dir.path(), &format!("f{k}.ply"), &crate_written(enc));
        let c = read_coarse_ply(&p, Some("m")).unwrap();
        assert_eq!(c, expected_three(), "{enc:?}");
    }
}

#[test]
fn reads_big_endian_fixed_records_and_int_positions() {
    let dir = tempfile::tempdir().unwrap();
    let mut bytes = b"ply\nformat binary_big_endian 1.0\nelement vertex 2\n\
        property int x\nproperty short y\nproperty uchar z\nproperty uint id\nend_header\n"
        .to_vec();
    for (x, y, z, id) in [(-7i32, 300i16, 255u8, 4_000_000_000u32), (1, -2, 3, 0)] {
        bytes.extend_from_slice(&x.to_be_bytes());
        bytes.extend_from_slice(&y.to_be_bytes());
        bytes.push(z);
        bytes.extend_from_slice(&id.to_be_bytes());
    }
    let p = put(dir.path(), "be.ply", &bytes);
    let c = read_coarse_ply(&p, None).unwrap();
    assert_eq!(
        c.positions,
        vec![Vec3::new(-7.0, 300.0, 255.0), Vec3::new(1.0, -2.0, 3.0)]
    );
    assert_eq!(c.ids, Some(vec![4_000_000_000, 0]));
    assert!(c.velocities.is_none());
}

#[test]
fn non_ascii_header_comment_does_not_shift_the_payload() {
    let dir = tempfile::tempdir().unwrap();
    let mut bytes = b"ply\nformat binary_little_endian 1.0\ncomment caf\xe9 \xff\xfe\n\
        element vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
        .to_vec();
    for v in [1.0f32, 2.0, 3.0] {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    let p = put(dir.path(), "latin1.ply", &bytes);
    let c = read_coarse_ply(&p, None).unwrap();
    assert_eq!(c.positions, vec![Vec3::new(1.0, 2.0, 3.0)]);
}

#[test]
fn reads_double_positions_binary() {
    let dir = tempfile::tempdir().unwrap();
    let mut bytes = b"ply\nformat binary_little_endian 1.0\nelement vertex 2\n\
        property double x\nproperty double y\nproperty double z\nend_header\n"
        .to_vec();
    for v in [0.1f64, 0.2, 0.3, -1e10, 1e-40, 5.0] {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    let p = put(dir.path(), "d.ply", &bytes);
    let c = read_coarse_ply(&p, None).unwrap();
    assert_eq!(
        c.positions,
        vec![
            Vec3::new(0.1, 0.2, 0.3),
            Vec3::new(-1e10, 1e-40f64 as f32, 5.0)
        ]
    );
}

fn header_with(props: &str, count: usize) -> String {
    format!("ply\nformat ascii 1.0\nelement vertex {count}\n{props}end_header\n")
}

#[test]
fn missing_x_names_file_and_property() {
    let dir = tempfile::tempdir().unwrap();
    let text = header_with("property float y\nproperty float z\n", 1) + "1 2\n";
    let p = put(dir.path(), "nox.ply", text.as_bytes());
    let e = read_coarse_ply(&p, None).unwrap_err();
    assert!(
        matches!(&e, IoError::MissingProperty { property, .. } if property == "x"),
        "{e}"
    );
    let msg = e.to_string();
    assert!(
        msg.contains("nox.ply") && msg.contains("'x'") && msg.contains("y z"),
        "{msg}"
    );
}

#[test]
fn partial_velocity_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let text = header_with(
        "property float x\nproperty float y\nproperty float z\nproperty float vx\n\
         property float vz\n",
        1,
    ) + "1 2 3 4 5\n";
    let p = put(dir.path(), "v.ply", text.as_bytes());
    let msg = read_coarse_ply(&p, None).unwrap_err().to_string();
    assert!(
        msg.contains("v.ply") && msg.contains("vx, vz but not vy"),
        "{msg}"
    );
}

#[test]
fn type_errors() {
    let dir = tempfile::tempdir().unwrap();
    let xyz = "property float x\nproperty float y\nproperty float z\n";
    let cases = [
        (
            format!("{xyz}property float id\n"),
            "1 2 3 4\n",
            "integer type",
        ),
        (
            "property list uchar float x\nproperty float y\nproperty float z\n".into(),
            "1 1 2 3\n",
            "is a list",
        ),
        (
            format!("{xyz}property uchar id\n"),
            "1 2 3 256\n",
            "as uchar",
        ),
        (format!("{xyz}property int id\n"), "1 2 3 1.5\n", "as int"),
        (xyz.into(), "1 2 abc\n", "cannot read 'abc'"),
        (xyz.into(), "1 2\n", "too few values"),
        (xyz.into(), "1 2 3 4\n", "more values"),
        (xyz.into(), "\n", "too few values"),
        (format!("{xyz}property float x\n"), "1 2 3 4\n", "twice"),
        (
            format!("{xyz}property list float int l\n"),
            "1 2 3 0\n",
            "non-integer length",
        ),
        (
            format!("{xyz}property list uchar int l\n"),
            "1 2 3 2 5\n",
            "items of list",
        ),
    ];
    for (k, (props, body, want)) in cases.iter().enumerate() {
        let text = header_with(props, 1) + body;
        let p = put(dir.path(), &format!("t{k}.ply"), text.as_bytes());
        let msg = read_coarse_ply(&p, None).unwrap_err().to_string();
        assert!(
            msg.contains(want) && msg.contains(&format!("t{k}.ply")),
            "{k}: {msg}"
        );
    }
}

#[test]
fn mask_attribute_present_and_missing() {
    let dir = tempfile::tempdir().unwrap();
    let text = header_with(
        "property float x\nproperty float y\nproperty float z\nproperty float foam\n",
        2,
    ) + "1 2 3 0.25\n4 5 6 0.75\n";
    let p = put(dir.path(), "m.ply", text.as_bytes());
    let c = read_coarse_ply(&p, Some("foam")).unwrap();
    assert_eq!(c.mask, Some(vec![0.25, 0.75]));
    let e = read_coarse_ply(&p, Some("mask")).unwrap_err();
    assert!(matches!(&e, IoError::MissingProperty { property, .. } if property == "mask"));
    let msg = e.to_string();
    assert!(
        msg.contains("m.ply") && msg.contains("mask attribute"),
        "{msg}"
    );
}

#[test]
fn empty_missing_and_garbage_files() {
    let dir = tempfile::tempdir().unwrap();
    let p = put(dir.path(), "empty.ply", b"");
    let msg = read_coarse_ply(&p, None).unwrap_err().to_string();
    assert!(msg.contains("empty.ply") && msg.contains("empty"), "{msg}");

    let missing = dir.path().join("missing.ply");
    let e = read_coarse_ply(&missing, None).unwrap_err();
    assert!(matches!(e, IoError::Os { .. }));
    assert!(e.to_string().contains("missing.ply"));

    let mut r = TestRng::new(5);
    for len in [1usize, 3, 4, 10, 100, 5000] {
        let junk: Vec<u8> = (0..len).map(|_| r.u64() as u8).collect();
        let p = put(dir.path(), "junk.ply", &junk);
        assert!(read_coarse_ply(&p, None).is_err());
        let mut with_magic = b"ply\n".to_vec();
        with_magic.extend_from_slice(&junk);
        let p = put(dir.path(), "junk2.ply", &with_magic);
        assert!(read_coarse_ply(&p, None).is_err());
    }
    let p = put(dir.path(), "text.ply", b"hello world\n");
    let msg = read_coarse_ply(&p, None).unwrap_err().to_string();
    assert!(msg.contains("not a PLY file"), "{msg}");

    // Valid header, garbage ASCII payload.
    let text = header_with("property float x\nproperty float y\nproperty float z\n", 2)
        + "1 2 3\n\u{1}\u{2}\u{3}\n";
    let p = put(dir.path(), "g.ply", text.as_bytes());
    let msg = read_coarse_ply(&p, None).unwrap_err().to_string();
    assert!(msg.contains("line 9"), "{msg}");
    let mut bytes =
        header_with("property float x\nproperty float y\nproperty float z\n", 2).into_bytes();
    bytes.extend_from_slice(b"1 2 3\n\xff\xfe 1\n");
    let p = put(dir.path(), "g2.ply", &bytes);
    assert!(read_coarse_ply(&p, None).is_err());

    // Garbage binary payload of the right size decodes (values are not validated here).
    let mut bytes = b"ply\nformat binary_little_endian 1.0\nelement vertex 100\n\
        property float x\nproperty float y\nproperty float z\nproperty uchar id\nend_header\n"
        .to_vec();
    bytes.extend((0..1300).map(|_| r.u64() as u8));
    let p = put(dir.path(), "gb.ply", &bytes);
    assert_eq!(read_coarse_ply(&p, None).unwrap().len(), 100);
}

#[test]
fn header_problems() {
    let dir = tempfile::tempdir().unwrap();
    let xyz = "property float x\nproperty float y\nproperty float z\n";
    // Header lines after "ply\nformat ascii 1.0\n" (or replacing the format line).
    let ascii = |rest: &str| format!("ply\nformat ascii 1.0\n{rest}");
    let big = "99999999999999999999999";
    let max = u64::MAX;
    let cases: Vec<(String, &str)> = vec![
        (
            format!("ply\nelement vertex 0\n{xyz}end_header\n"),
            "format",
        ),
        (
            ascii(&format!("element vertex {big}\n{xyz}end_header\n")),
            "malformed element",
        ),
        (
            format!("ply\nformat ascii {big}.0\nelement vertex 1\n{xyz}end_header\n"),
            "malformed format",
        ),
        (
            format!(
                "ply\nformat binary_little_endian 1.0\nelement vertex {max}\n{xyz}end_header\n"
            ),
            "18446744073709551615 vertices",
        ),
        (ascii(&format!("element vertex 1\n{xyz}")), "truncated"),
        (
            ascii(&format!("element face 1\n{xyz}end_header\n1 2 3\n")),
            "no element 'vertex'",
        ),
        (
            ascii(&format!(
                "element vertex 1\n{xyz}element vertex 1\nend_header\n"
            )),
            "declared twice",
        ),
        (
            ascii("element vertex 1\nproperty floot x\nend_header\n"),
            "malformed header",
        ),
        (ascii("property float x\nend_header\n"), "malformed header"),
        (
            ascii("format binary_big_endian 1.0\nend_header\n"),
            "malformed header",
        ),
    ];
    for (k, (text, want)) in cases.iter().enumerate() {
        let p = put(dir.path(), &format!("h{k}.ply"), text.as_bytes());
        let msg = read_coarse_ply(&p, None).unwrap_err().to_string();
        assert!(
            msg.contains(want) && msg.contains(&format!("h{k}.ply")),
            "{k}: {msg}"
        );
    }
    // An over-long header.
    let mut text = "ply\nformat ascii 1.0\n".to_string();
    while text.len() <= MAX_HEADER_BYTES as usize {
        text.push_str("comment padding padding padding padding padding padding\n");
    }
    let p = put(dir.path(), "long.ply", text.as_bytes());
    let msg = read_coarse_ply(&p, None).unwrap_err().to_string();
    assert!(msg.contains("no 'end_header'"), "{msg}");
}

#[test]
fn header_claiming_more_vertices_than_present() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("src.ply");
    write_coarse_ply(&src, &sample_coarse(10, 4)).unwrap();
    let bytes = fs::read(&src).unwrap();
    let text = String::from_utf8_lossy(&bytes).into_owned();
    let pos = text.find("element vertex 10\n").unwrap();
    let mut forged = bytes[..pos].to_vec();
    forged.extend_from_slice(b"element vertex 11\n");
    forged.extend_from_slice(&bytes[pos + "element vertex 10\n".len()..]);
    let p = put(dir.path(), "more.ply", &forged);
    let msg = read_coarse_ply(&p, None).unwrap_err().to_string();
    assert!(
        msg.contains("more.ply") && msg.contains("11 vertices"),
        "{msg}"
    );

    let ascii =
        header_with("property float x\nproperty float y\nproperty float z\n", 3) + "1 2 3\n4 5 6\n";
    let p = put(dir.path(), "more_ascii.ply", ascii.as_bytes());
    let msg = read_coarse_ply(&p, None).unwrap_err().to_string();
    assert!(
        msg.contains("number 2 of 3") && msg.contains("truncated"),
        "{msg}"
    );
}

#[test]
fn skips_fixed_size_elements_before_vertex() {
    let dir = tempfile::tempdir().unwrap();
    let mut bytes = b"ply\nformat binary_little_endian 1.0\nelement camera 10\n\
        property int a\nproperty double b\nelement vertex 1\nproperty float x\n\
        property float y\nproperty float z\nend_header\n"
        .to_vec();
    bytes.extend_from_slice(&[7u8; 120]);
    for v in [4.0f32, 5.0, 6.0] {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    let p = put(dir.path(), "cam.ply", &bytes);
    let c = read_coarse_ply(&p, None).unwrap();
    assert_eq!(c.positions, vec![Vec3::new(4.0, 5.0, 6.0)]);
    let header_len = bytes.len() - 132;
    let p = put(dir.path(), "cam_cut.ply", &bytes[..header_len + 40]);
    let msg = read_coarse_ply(&p, None).unwrap_err().to_string();
    assert!(msg.contains("before 'vertex'"), "{msg}");
}

#[test]
fn binary_truncated_at_every_offset() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("src.ply");
    write_coarse_ply(&src, &sample_coarse(40, 6)).unwrap();
    let full = fs::read(&src).unwrap();
    let p = dir.path().join("cut.ply");
    for cut in 0..full.len() {
        fs::write(&p, &full[..cut]).unwrap();
        let r = read_coarse_ply(&p, Some("mask"));
        assert!(
            r.is_err(),
            "truncation at {cut} of {} was accepted",
            full.len()
        );
    }
    // The variable-size path (lists), big endian, truncated everywhere.
    let full = crate_written(Encoding::BinaryBigEndian);
    for cut in 0..full.len() {
        fs::write(&p, &full[..cut]).unwrap();
        assert!(read_coarse_ply(&p, Some("m")).is_err(), "cut at {cut}");
    }
    fs::write(&p, &full).unwrap();
    assert!(read_coarse_ply(&p, Some("m")).is_ok());
}

#[test]
fn ascii_truncated_at_every_offset() {
    let dir = tempfile::tempdir().unwrap();
    let full = crate_written(Encoding::Ascii);
    let text = String::from_utf8(full.clone()).unwrap();
    // The vertex element comes last; a cut inside its last line may still parse.
    let last_line = text.trim_end().rfind('\n').unwrap() + 1;
    let p = dir.path().join("cut.ply");
    for cut in 0..full.len() {
        fs::write(&p, &full[..cut]).unwrap();
        match read_coarse_ply(&p, Some("m")) {
            Err(_) => {}
            Ok(c) => {
                assert!(cut > last_line, "truncation at {cut} was accepted");
                assert_eq!(c.len(), 3);
            }
        }
    }
}

#[test]
fn corrupted_headers_never_panic() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("src.ply");
    write_coarse_ply(&src, &sample_coarse(5, 8)).unwrap();
    let full = fs::read(&src).unwrap();
    let header_len = String::from_utf8_lossy(&full).find("end_header\n").unwrap() + 11;
    let p = dir.path().join("bad.ply");
    for pos in 0..header_len {
        for b in [b'9', b' ', b'\n', 0xff, b'x', 0] {
            let mut bytes = full.clone();
            bytes[pos] = b;
            fs::write(&p, &bytes).unwrap();
            // Any outcome but a panic is fine; most of these are errors.
            let _ = read_coarse_ply(&p, Some("mask"));
        }
    }
}
