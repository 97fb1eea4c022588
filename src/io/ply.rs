//! PLY particle files: coarse input frames and up-resed surface frames.
//!
//! # Reading
//!
//! ASCII, `binary_little_endian` and `binary_big_endian` files are accepted. The header is
//! parsed with the `ply-rs-bw` crate after a light pre-scan (which bounds the header size,
//! rejects duplicate element / property names that the crate would silently merge, and checks
//! the numbers the crate would otherwise panic on). The payload is decoded here rather than
//! through the crate's element-wise reader, which clones a `String` key per property of every
//! vertex (about 7× slower than the bulk record decoder below for 1M vertices with a custom
//! `PropertyAccess`). Decoding here also checks the declared sizes against the file size
//! before allocating anything. Elements other than `vertex` are skipped;
//! elements after it are not read at all.
//!
//! Every malformed input — truncated at any byte, garbage, wrong types, a header that claims
//! more data than the file holds — is reported as an [`IoError`] naming the file; nothing here
//! panics on bad input. As a safety net against panics inside `ply-rs-bw` (its header grammar
//! unwraps integer parses, which our pre-scan guards against), the call into it is wrapped in
//! [`std::panic::catch_unwind`] and a panic is converted into an error.
//!
//! Values are not checked for NaN or infinity here; that is the engine's job.
//!
//! # Writing
//!
//! Output is always `binary_little_endian`, written atomically (see
//! [`write_atomic`]), with the header produced by `ply-rs-bw`.

use std::collections::HashSet;
use std::fs::File;
use std::io::{self, BufRead, BufReader, Read, Write};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;

use ply_rs_bw::parser::Parser;
use ply_rs_bw::ply::{
    Addable, DefaultElement, ElementDef, Encoding, Header, PropertyDef, PropertyType, ScalarType,
};
use ply_rs_bw::writer::Writer;

use super::atomic::write_atomic;
use super::bytes::PutLe;
use super::IoError;
use crate::frame::{CoarseFrame, SurfaceFrame};
use crate::math::Vec3;

/// The header may not be longer than this (it is text; real headers are a few hundred bytes).
const MAX_HEADER_BYTES: u64 = 1 << 20;

/// Approximate size of the chunks in which binary payloads are read and decoded.
const CHUNK_BYTES: usize = 1 << 19;

/// Buffer size of the file reader.
const READ_BUFFER_BYTES: usize = 1 << 20;

/// Name of the element holding the particles / surface points.
const VERTEX: &str = "vertex";

// ------------------------------------------------------------------------------------------
// Public API
// ------------------------------------------------------------------------------------------

/// Reads one coarse particle frame from a PLY file.
///
/// The element `vertex` must have the scalar properties `x y z` (any numeric type; converted to
/// `f32`). Optional: `vx vy vz` (velocity, any numeric type, all three or none), `id` (any
/// integer type) and, when `mask_attr` is given, the named mask property (any numeric type; an
/// error if it is missing). Other properties and elements are ignored.
pub fn read_coarse_ply(path: &Path, mask_attr: Option<&str>) -> Result<CoarseFrame, IoError> {
    use Want::{Float, Integer};
    let pos = Some(": particle positions need the properties x, y and z");
    let mut requests = vec![
        ("x", Float, pos),
        ("y", Float, pos),
        ("z", Float, pos),
        ("vx", Float, None),
        ("vy", Float, None),
        ("vz", Float, None),
        ("id", Integer, None),
    ];
    if let Some(m) = mask_attr {
        requests.push((m, Float, Some(": it was requested as the mask attribute")));
    }
    let mut data = read_vertex_columns(path, &requests)?;
    let positions = zip_vec3(
        data.require_f32(0)?,
        data.require_f32(1)?,
        data.require_f32(2)?,
    );

    let velocities = match (data.take_f32(3), data.take_f32(4), data.take_f32(5)) {
        (None, None, None) => None,
        (Some(vx), Some(vy), Some(vz)) => Some(zip_vec3(vx, vy, vz)),
        (vx, vy, vz) => {
            let name = |present: bool, n: &'static str| present.then_some(n);
            let have: Vec<&str> = [
                name(vx.is_some(), "vx"),
                name(vy.is_some(), "vy"),
                name(vz.is_some(), "vz"),
            ]
            .into_iter()
            .flatten()
            .collect();
            let lack: Vec<&str> = ["vx", "vy", "vz"]
                .into_iter()
                .filter(|n| !have.contains(n))
                .collect();
            return Err(IoError::ply(
                path,
                format!(
                    "element 'vertex' has the velocity property {} but not {}; velocities need \
                     all of vx, vy and vz (or none)",
                    have.join(", "),
                    lack.join(", ")
                ),
            ));
        }
    };
    let ids = data.take_i64(6);
    let mask = match mask_attr {
        Some(_) => Some(data.require_f32(7)?),
        None => None,
    };
    Ok(CoarseFrame {
        positions,
        velocities,
        ids,
        mask,
    })
}

/// Reads a surface frame as written by [`write_surface_ply`].
///
/// All of `x y z rx ry rz nx ny nz wave curvature amp id` are required (any numeric type for
/// the floats, any integer type for `id`; negative ids are an error).
pub fn read_surface_ply(path: &Path) -> Result<SurfaceFrame, IoError> {
    use Want::{Float, Integer};
    let all = Some(": surface files need x y z rx ry rz nx ny nz wave curvature amp id");
    let requests = [
        ("x", Float, all),
        ("y", Float, all),
        ("z", Float, all),
        ("rx", Float, all),
        ("ry", Float, all),
        ("rz", Float, all),
        ("nx", Float, all),
        ("ny", Float, all),
        ("nz", Float, all),
        ("wave", Float, all),
        ("curvature", Float, all),
        ("amp", Float, all),
        ("id", Integer, all),
    ];
    let mut data = read_vertex_columns(path, &requests)?;
    let mut f = |k: usize| data.require_f32(k);
    let positions = zip_vec3(f(0)?, f(1)?, f(2)?);
    let rest = zip_vec3(f(3)?, f(4)?, f(5)?);
    let normals = zip_vec3(f(6)?, f(7)?, f(8)?);
    let wave = f(9)?;
    let curvature = f(10)?;
    let amp = f(11)?;
    let raw_ids = data.require_i64(12)?;
    let mut ids = Vec::with_capacity(raw_ids.len());
    for (i, id) in raw_ids.into_iter().enumerate() {
        let id = u64::try_from(id)
            .map_err(|_| IoError::ply(path, format!("vertex {i} has a negative id {id}")))?;
        ids.push(id);
    }
    Ok(SurfaceFrame {
        positions,
        rest,
        normals,
        wave,
        curvature,
        amp,
        ids,
    })
}

/// Writes a surface frame as a binary little-endian PLY file, atomically.
///
/// Element `vertex` with the properties, in order: `x y z` (displaced positions), `rx ry rz`
/// (rest positions), `nx ny nz`, `wave`, `curvature`, `amp` (all `float`) and `id` (`uint`).
///
/// PLY has no 64-bit integer type, so ids are written as `uint`; an id above `u32::MAX` is an
/// error (nothing is written). All arrays of `s` must have the same length.
pub fn write_surface_ply(path: &Path, s: &SurfaceFrame) -> Result<(), IoError> {
    let n = s.positions.len();
    check_len(path, "rest", s.rest.len(), n)?;
    check_len(path, "normals", s.normals.len(), n)?;
    check_len(path, "wave", s.wave.len(), n)?;
    check_len(path, "curvature", s.curvature.len(), n)?;
    check_len(path, "amp", s.amp.len(), n)?;
    check_len(path, "ids", s.ids.len(), n)?;
    let ids = s
        .ids
        .iter()
        .enumerate()
        .map(|(i, &id)| {
            u32::try_from(id).map_err(|_| {
                IoError::data(
                    path,
                    format!(
                        "surface point {i} has id {id}, which does not fit the PLY 'uint' id \
                         property (maximum {})",
                        u32::MAX
                    ),
                )
            })
        })
        .collect::<Result<Vec<u32>, IoError>>()?;

    let float = ScalarType::Float;
    let props = [
        ("x", float.clone()),
        ("y", float.clone()),
        ("z", float.clone()),
        ("rx", float.clone()),
        ("ry", float.clone()),
        ("rz", float.clone()),
        ("nx", float.clone()),
        ("ny", float.clone()),
        ("nz", float.clone()),
        ("wave", float.clone()),
        ("curvature", float.clone()),
        ("amp", float),
        ("id", ScalarType::UInt),
    ];
    let header = header_bytes(path, "upres surface frame", n, &props)?;
    write_atomic(path, |w| {
        let werr = |e| IoError::os(path, "write the PLY file", e);
        w.write_all(&header).map_err(werr)?;
        let mut rec = Vec::with_capacity(13 * 4);
        for (i, id) in ids.iter().enumerate() {
            rec.clear();
            rec.put_f32s(s.positions[i].as_slice());
            rec.put_f32s(s.rest[i].as_slice());
            rec.put_f32s(s.normals[i].as_slice());
            rec.put_f32(s.wave[i]);
            rec.put_f32(s.curvature[i]);
            rec.put_f32(s.amp[i]);
            rec.put_u32(*id);
            w.write_all(&rec).map_err(werr)?;
        }
        Ok(())
    })
}

/// Writes a coarse particle frame as a binary little-endian PLY file, atomically.
///
/// Element `vertex` with `x y z`, then `vx vy vz` if velocities are present, `id` (`int`) if
/// ids are present and `mask` (`float`) if a mask is present — the layout [`read_coarse_ply`]
/// reads back with `mask_attr = Some("mask")`. Ids outside the `i32` range and optional arrays
/// whose length differs from the number of positions are errors (nothing is written).
pub fn write_coarse_ply(path: &Path, c: &CoarseFrame) -> Result<(), IoError> {
    let n = c.positions.len();
    if let Some(v) = &c.velocities {
        check_len(path, "velocities", v.len(), n)?;
    }
    if let Some(m) = &c.mask {
        check_len(path, "mask", m.len(), n)?;
    }
    let ids = match &c.ids {
        None => None,
        Some(ids) => {
            check_len(path, "ids", ids.len(), n)?;
            let mut out = Vec::with_capacity(n);
            for (i, &id) in ids.iter().enumerate() {
                out.push(i32::try_from(id).map_err(|_| {
                    IoError::data(
                        path,
                        format!(
                            "particle {i} has id {id}, which does not fit the PLY 'int' id \
                             property (range {}..={})",
                            i32::MIN,
                            i32::MAX
                        ),
                    )
                })?);
            }
            Some(out)
        }
    };

    let mut props = vec![
        ("x", ScalarType::Float),
        ("y", ScalarType::Float),
        ("z", ScalarType::Float),
    ];
    if c.velocities.is_some() {
        props.push(("vx", ScalarType::Float));
        props.push(("vy", ScalarType::Float));
        props.push(("vz", ScalarType::Float));
    }
    if ids.is_some() {
        props.push(("id", ScalarType::Int));
    }
    if c.mask.is_some() {
        props.push(("mask", ScalarType::Float));
    }
    let header = header_bytes(path, "upres coarse particles", n, &props)?;
    write_atomic(path, |w| {
        let werr = |e| IoError::os(path, "write the PLY file", e);
        w.write_all(&header).map_err(werr)?;
        let mut rec = Vec::with_capacity(props.len() * 4);
        for i in 0..n {
            rec.clear();
            rec.put_f32s(c.positions[i].as_slice());
            if let Some(v) = &c.velocities {
                rec.put_f32s(v[i].as_slice());
            }
            if let Some(ids) = &ids {
                rec.put_i32(ids[i]);
            }
            if let Some(m) = &c.mask {
                rec.put_f32(m[i]);
            }
            w.write_all(&rec).map_err(werr)?;
        }
        Ok(())
    })
}

// ------------------------------------------------------------------------------------------
// Writing helpers
// ------------------------------------------------------------------------------------------

fn check_len(path: &Path, what: &str, len: usize, expected: usize) -> Result<(), IoError> {
    if len == expected {
        Ok(())
    } else {
        Err(IoError::data(
            path,
            format!("{what} has {len} entries but there are {expected} positions"),
        ))
    }
}

/// A binary little-endian header with one `vertex` element, produced by `ply-rs-bw`.
fn header_bytes(
    path: &Path,
    comment: &str,
    count: usize,
    props: &[(&str, ScalarType)],
) -> Result<Vec<u8>, IoError> {
    let mut header = Header::new();
    header.encoding = Encoding::BinaryLittleEndian;
    header.comments.push(comment.to_string());
    let mut element = ElementDef::new(VERTEX.to_string());
    element.count = count;
    for (name, ty) in props {
        element.properties.add(PropertyDef::new(
            name.to_string(),
            PropertyType::Scalar(ty.clone()),
        ));
    }
    header.elements.add(element);
    let mut out = Vec::new();
    Writer::<DefaultElement>::new()
        .write_header(&mut out, &header)
        .map_err(|e| IoError::os(path, "format the PLY header", e))?;
    Ok(out)
}

// ------------------------------------------------------------------------------------------
// Header
// ------------------------------------------------------------------------------------------

/// A PLY scalar type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn of(t: &ScalarType) -> Scalar {
        match t {
            ScalarType::Char => Scalar::I8,
            ScalarType::UChar => Scalar::U8,
            ScalarType::Short => Scalar::I16,
            ScalarType::UShort => Scalar::U16,
            ScalarType::Int => Scalar::I32,
            ScalarType::UInt => Scalar::U32,
            ScalarType::Float => Scalar::F32,
            ScalarType::Double => Scalar::F64,
        }
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn is_integer(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }

    /// Inclusive value range of an integer type.
    fn int_range(self) -> (i64, i64) {
        match self {
            Scalar::I8 => (i8::MIN.into(), i8::MAX.into()),
            Scalar::U8 => (0, u8::MAX.into()),
            Scalar::I16 => (i16::MIN.into(), i16::MAX.into()),
            Scalar::U16 => (0, u16::MAX.into()),
            Scalar::I32 => (i32::MIN.into(), i32::MAX.into()),
            Scalar::U32 => (0, u32::MAX.into()),
            Scalar::F32 | Scalar::F64 => (i64::MIN, i64::MAX),
        }
    }

    fn name(self) -> &'static str {
        match self {
            Scalar::I8 => "char",
            Scalar::U8 => "uchar",
            Scalar::I16 => "short",
            Scalar::U16 => "ushort",
            Scalar::I32 => "int",
            Scalar::U32 => "uint",
            Scalar::F32 => "float",
            Scalar::F64 => "double",
        }
    }
}

/// Type of one property.
#[derive(Clone, Copy, Debug)]
enum Kind {
    Scalar(Scalar),
    List { len: Scalar, item: Scalar },
}

#[derive(Clone, Debug)]
struct PropLayout {
    name: String,
    kind: Kind,
}

#[derive(Clone, Debug)]
struct ElementLayout {
    name: String,
    count: usize,
    props: Vec<PropLayout>,
}

impl ElementLayout {
    /// Bytes per binary record when there are no list properties.
    fn fixed_size(&self) -> Option<usize> {
        self.props.iter().try_fold(0, |acc, p| match p.kind {
            Kind::Scalar(s) => Some(acc + s.size()),
            Kind::List { .. } => None,
        })
    }

    /// Smallest possible binary record (lists empty).
    fn min_size(&self) -> usize {
        self.props
            .iter()
            .map(|p| match p.kind {
                Kind::Scalar(s) => s.size(),
                Kind::List { len, .. } => len.size(),
            })
            .sum()
    }
}

#[derive(Debug)]
struct PlyHeader {
    encoding: Encoding,
    elements: Vec<ElementLayout>,
    /// Bytes from the start of the file to the first payload byte.
    len_bytes: u64,
    /// Number of header lines.
    lines: usize,
}

/// Reads the header (through `end_header`) from the start of `reader`.
fn read_header<R: BufRead>(path: &Path, reader: &mut R) -> Result<PlyHeader, IoError> {
    let bad = |m: String| IoError::ply(path, m);
    let mut text: Vec<u8> = Vec::new();
    let mut lines = 0usize;
    let mut line = Vec::new();
    loop {
        line.clear();
        let budget = MAX_HEADER_BYTES - text.len() as u64;
        let n = reader
            .by_ref()
            .take(budget)
            .read_until(b'\n', &mut line)
            .map_err(|e| IoError::os(path, "read the PLY file", e))?;
        if n == 0 {
            return Err(bad(if lines == 0 {
                "the file is empty".into()
            } else if budget == 0 {
                format!(
                    "no 'end_header' line within the first {MAX_HEADER_BYTES} bytes; the header is \
                     corrupt or this is not a PLY file"
                )
            } else {
                "the file ends inside the header (no 'end_header' line); it is truncated".into()
            }));
        }
        text.extend_from_slice(&line);
        lines += 1;
        let trimmed = trim_ascii(&line);
        if lines == 1 && trimmed != b"ply" {
            return Err(bad("not a PLY file: the first line is not 'ply'".into()));
        }
        if trimmed == b"end_header" {
            break;
        }
    }
    let len_bytes = text.len() as u64;
    // A PLY header is ASCII; stray bytes (in comments, say) are replaced rather than rejected.
    let text = String::from_utf8_lossy(&text).into_owned();
    let expected = prescan_header(&text).map_err(bad)?;

    // The crate's header grammar unwraps integer parses; `prescan_header` rejects the numbers
    // that could make it panic, and any other panic is turned into an error here.
    let parsed = catch_unwind(AssertUnwindSafe(|| {
        Parser::<DefaultElement>::new().read_header(&mut text.as_bytes())
    }));
    let header = match parsed {
        Ok(Ok(h)) => h,
        Ok(Err(e)) => {
            return Err(bad(format!(
                "malformed header: {}",
                one_line(&e.to_string())
            )))
        }
        Err(_) => return Err(bad("malformed header (the header parser failed)".into())),
    };

    let mut elements = Vec::with_capacity(header.elements.len());
    for (_, e) in &header.elements {
        let mut props = Vec::with_capacity(e.properties.len());
        for (_, p) in &e.properties {
            let kind = match &p.data_type {
                PropertyType::Scalar(s) => Kind::Scalar(Scalar::of(s)),
                PropertyType::List(len, item) => {
                    let len = Scalar::of(len);
                    if !len.is_integer() {
                        return Err(bad(format!(
                            "the list property '{}' of element '{}' has a non-integer length \
                             type '{}'",
                            p.name,
                            e.name,
                            len.name()
                        )));
                    }
                    Kind::List {
                        len,
                        item: Scalar::of(item),
                    }
                }
            };
            props.push(PropLayout {
                name: p.name.clone(),
                kind,
            });
        }
        elements.push(ElementLayout {
            name: e.name.clone(),
            count: e.count,
            props,
        });
    }
    let got: Vec<(String, usize)> = elements
        .iter()
        .map(|e| (e.name.clone(), e.props.len()))
        .collect();
    if got != expected {
        return Err(bad(
            "the header could not be interpreted consistently (malformed element or property \
             lines)"
                .into(),
        ));
    }
    Ok(PlyHeader {
        encoding: header.encoding,
        elements,
        len_bytes,
        lines,
    })
}

/// Checks what `ply-rs-bw` does not: duplicate names (which it would merge silently) and
/// numbers it would panic on. Returns the element names with their number of properties.
fn prescan_header(text: &str) -> Result<Vec<(String, usize)>, String> {
    let mut elements: Vec<(String, usize)> = Vec::new();
    let mut element_names = HashSet::new();
    let mut prop_names: HashSet<String> = HashSet::new();
    for (k, line) in text.lines().enumerate() {
        let tokens: Vec<&str> = line.split_ascii_whitespace().collect();
        let lineno = k + 1;
        match tokens.first().copied() {
            Some("element") => {
                let count_ok = tokens
                    .get(2)
                    .and_then(|c| c.parse::<u64>().ok())
                    .is_some_and(|c| usize::try_from(c).is_ok());
                if tokens.len() != 3 || !count_ok {
                    return Err(format!(
                        "header line {lineno}: malformed element declaration '{}' (expected \
                         'element <name> <count>')",
                        line.trim()
                    ));
                }
                let name = tokens[1].to_string();
                if !element_names.insert(name.clone()) {
                    return Err(format!(
                        "header line {lineno}: element '{name}' is declared twice"
                    ));
                }
                prop_names.clear();
                elements.push((name, 0));
            }
            Some("property") => {
                if let (Some(name), Some(last)) = (tokens.last(), elements.last_mut()) {
                    if tokens.len() >= 3 {
                        if !prop_names.insert(name.to_string()) {
                            return Err(format!(
                                "header line {lineno}: element '{}' declares property '{name}' \
                                 twice",
                                last.0
                            ));
                        }
                        last.1 += 1;
                    }
                }
            }
            Some("format") => {
                let version_ok = tokens.get(2).is_some_and(|v| {
                    v.split_once('.')
                        .is_some_and(|(a, b)| a.parse::<u64>().is_ok() && b.parse::<u64>().is_ok())
                });
                if tokens.len() != 3 || !version_ok {
                    return Err(format!(
                        "header line {lineno}: malformed format line '{}' (expected e.g. \
                         'format binary_little_endian 1.0')",
                        line.trim()
                    ));
                }
            }
            _ => {}
        }
    }
    Ok(elements)
}

fn trim_ascii(s: &[u8]) -> &[u8] {
    let start = s
        .iter()
        .position(|b| !b.is_ascii_whitespace())
        .unwrap_or(s.len());
    let end = s
        .iter()
        .rposition(|b| !b.is_ascii_whitespace())
        .map_or(start, |e| e + 1);
    &s[start..end]
}

/// Collapses a multi-line message from `ply-rs-bw` into one line.
fn one_line(s: &str) -> String {
    s.split(['\n', '\r', '\t'])
        .map(str::trim)
        .filter(|p| !p.is_empty())
        .collect::<Vec<_>>()
        .join("; ")
}

// ------------------------------------------------------------------------------------------
// Payload
// ------------------------------------------------------------------------------------------

/// Target representation of a requested property.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Want {
    /// Any numeric type, converted to `f32`.
    Float,
    /// Any integer type, widened to `i64`.
    Integer,
}

#[derive(Debug)]
enum Column {
    F32(Vec<f32>),
    I64(Vec<i64>),
}

impl Column {
    fn len(&self) -> usize {
        match self {
            Column::F32(v) => v.len(),
            Column::I64(v) => v.len(),
        }
    }
}

/// A requested vertex property: name, representation and, for required ones, a hint for the
/// error message when it is missing.
type Request<'a> = (&'a str, Want, Option<&'a str>);

/// The requested vertex properties of one file.
struct VertexData<'a> {
    path: &'a Path,
    names: Vec<String>,
    columns: Vec<Option<Column>>,
}

impl VertexData<'_> {
    fn take_f32(&mut self, k: usize) -> Option<Vec<f32>> {
        match self.columns.get_mut(k).and_then(Option::take) {
            Some(Column::F32(v)) => Some(v),
            _ => None,
        }
    }

    fn take_i64(&mut self, k: usize) -> Option<Vec<i64>> {
        match self.columns.get_mut(k).and_then(Option::take) {
            Some(Column::I64(v)) => Some(v),
            _ => None,
        }
    }

    /// Error for a required column that is absent; [`read_vertex_columns`] already reports
    /// missing required properties, so this only guards against a caller's slot mix-up.
    fn absent(&self, k: usize) -> IoError {
        IoError::MissingProperty {
            path: self.path.to_path_buf(),
            element: VERTEX.to_string(),
            property: self.names.get(k).cloned().unwrap_or_default(),
            hint: String::new(),
        }
    }

    fn require_f32(&mut self, k: usize) -> Result<Vec<f32>, IoError> {
        self.take_f32(k).ok_or_else(|| self.absent(k))
    }

    fn require_i64(&mut self, k: usize) -> Result<Vec<i64>, IoError> {
        self.take_i64(k).ok_or_else(|| self.absent(k))
    }
}

fn zip_vec3(x: Vec<f32>, y: Vec<f32>, z: Vec<f32>) -> Vec<Vec3> {
    x.into_iter()
        .zip(y)
        .zip(z)
        .map(|((x, y), z)| Vec3::new(x, y, z))
        .collect()
}

/// Where a requested property is found: its index in the element and the request slot.
#[derive(Clone, Copy, Debug)]
struct Target {
    prop: usize,
    ty: Scalar,
    slot: usize,
}

/// Reads the requested properties of element `vertex`. Missing optional properties give `None`
/// columns; missing required ones and present ones of an unsuitable type are an error (reported
/// before the payload is read).
fn read_vertex_columns<'a>(
    path: &'a Path,
    requests: &[Request<'_>],
) -> Result<VertexData<'a>, IoError> {
    let file = File::open(path).map_err(|e| IoError::os(path, "open the PLY file", e))?;
    let file_len = file
        .metadata()
        .map_err(|e| IoError::os(path, "read the metadata of the PLY file", e))?
        .len();
    let mut reader = BufReader::with_capacity(READ_BUFFER_BYTES, file);
    let header = read_header(path, &mut reader)?;
    let bad = |m: String| IoError::ply(path, m);

    let Some(vi) = header.elements.iter().position(|e| e.name == VERTEX) else {
        let names: Vec<&str> = header.elements.iter().map(|e| e.name.as_str()).collect();
        return Err(bad(format!(
            "there is no element 'vertex' (elements: {})",
            if names.is_empty() {
                "none".to_string()
            } else {
                names.join(", ")
            }
        )));
    };
    let vertex = &header.elements[vi];

    // Plan which property fills which request slot, checking types.
    let mut targets = Vec::new();
    let mut columns: Vec<Option<Column>> = Vec::with_capacity(requests.len());
    for (slot, &(name, want, required)) in requests.iter().enumerate() {
        let Some(prop) = vertex.props.iter().position(|p| p.name == name) else {
            if let Some(hint) = required {
                let available: Vec<&str> = vertex.props.iter().map(|p| p.name.as_str()).collect();
                return Err(IoError::MissingProperty {
                    path: path.to_path_buf(),
                    element: VERTEX.to_string(),
                    property: name.to_string(),
                    hint: format!("{hint} (it has: {})", available.join(" ")),
                });
            }
            columns.push(None);
            continue;
        };
        let ty = match vertex.props[prop].kind {
            Kind::Scalar(s) => s,
            Kind::List { .. } => {
                return Err(bad(format!(
                    "property '{name}' of element 'vertex' is a list; expected a single number"
                )))
            }
        };
        if want == Want::Integer && !ty.is_integer() {
            return Err(bad(format!(
                "property '{name}' of element 'vertex' has type '{}'; it must have an integer \
                 type (char, uchar, short, ushort, int or uint)",
                ty.name()
            )));
        }
        targets.push(Target { prop, ty, slot });
        columns.push(Some(match want {
            Want::Float => Column::F32(Vec::new()),
            Want::Integer => Column::I64(Vec::new()),
        }));
    }

    let remaining = file_len.saturating_sub(header.len_bytes);
    let count = vertex.count;
    let reserve = match header.encoding {
        Encoding::Ascii => {
            // Each ASCII value takes at least one character and one separator.
            let min_line = (2 * vertex.props.len()).max(1) as u64;
            count.min(usize::try_from(remaining / min_line).unwrap_or(usize::MAX))
        }
        _ => {
            // Everything up to the end of the vertex element must be in the file.
            let mut needed: u64 = 0;
            for e in &header.elements[..=vi] {
                let bytes = (e.count as u64).checked_mul(e.min_size() as u64);
                needed = bytes
                    .and_then(|b| needed.checked_add(b))
                    .unwrap_or(u64::MAX);
            }
            if needed > remaining {
                return Err(bad(format!(
                    "the header declares {count} vertices, which need at least {needed} bytes \
                     of binary data{}, but only {remaining} bytes follow the header; the file is \
                     truncated or its header is wrong",
                    if vi > 0 {
                        " (including the elements before 'vertex')"
                    } else {
                        ""
                    }
                )));
            }
            count
        }
    };
    for c in columns.iter_mut().flatten() {
        match c {
            Column::F32(v) => v.reserve_exact(reserve),
            Column::I64(v) => v.reserve_exact(reserve),
        }
    }

    let mut ctx = Ctx {
        path,
        line: header.lines,
    };
    for e in &header.elements[..vi] {
        match header.encoding {
            Encoding::Ascii => ctx.skip_ascii(&mut reader, e)?,
            Encoding::BinaryLittleEndian => ctx.skip_binary::<Little, _>(&mut reader, e)?,
            Encoding::BinaryBigEndian => ctx.skip_binary::<Big, _>(&mut reader, e)?,
        }
    }
    match header.encoding {
        Encoding::Ascii => ctx.read_ascii(&mut reader, vertex, &targets, &mut columns)?,
        Encoding::BinaryLittleEndian => {
            ctx.read_binary::<Little, _>(&mut reader, vertex, &targets, &mut columns)?
        }
        Encoding::BinaryBigEndian => {
            ctx.read_binary::<Big, _>(&mut reader, vertex, &targets, &mut columns)?
        }
    }

    for (c, &(name, _, _)) in columns.iter().zip(requests) {
        if let Some(c) = c {
            if c.len() != count {
                return Err(bad(format!(
                    "property '{name}' has {} values but the header declares {count} vertices",
                    c.len()
                )));
            }
        }
    }
    Ok(VertexData {
        path,
        names: requests.iter().map(|r| r.0.to_string()).collect(),
        columns,
    })
}

/// Byte order of a binary payload.
trait Endian {
    fn u16(b: [u8; 2]) -> u16;
    fn u32(b: [u8; 4]) -> u32;
    fn u64(b: [u8; 8]) -> u64;
}

struct Little;
struct Big;

impl Endian for Little {
    fn u16(b: [u8; 2]) -> u16 {
        u16::from_le_bytes(b)
    }
    fn u32(b: [u8; 4]) -> u32 {
        u32::from_le_bytes(b)
    }
    fn u64(b: [u8; 8]) -> u64 {
        u64::from_le_bytes(b)
    }
}

impl Endian for Big {
    fn u16(b: [u8; 2]) -> u16 {
        u16::from_be_bytes(b)
    }
    fn u32(b: [u8; 4]) -> u32 {
        u32::from_be_bytes(b)
    }
    fn u64(b: [u8; 8]) -> u64 {
        u64::from_be_bytes(b)
    }
}

/// `N` bytes at `off` of a record. Offsets come from the record layout, so they are in bounds.
fn bytes_at<const N: usize>(r: &[u8], off: usize) -> [u8; N] {
    let mut a = [0u8; N];
    a.copy_from_slice(&r[off..off + N]);
    a
}

/// Value of type `ty` at `off` of a record as an integer (floats are truncated; the planner
/// only requests integers from integer properties).
fn int_at<E: Endian>(ty: Scalar, r: &[u8], off: usize) -> i64 {
    match ty {
        Scalar::I8 => i64::from(r[off] as i8),
        Scalar::U8 => i64::from(r[off]),
        Scalar::I16 => i64::from(E::u16(bytes_at(r, off)) as i16),
        Scalar::U16 => i64::from(E::u16(bytes_at(r, off))),
        Scalar::I32 => i64::from(E::u32(bytes_at(r, off)) as i32),
        Scalar::U32 => i64::from(E::u32(bytes_at(r, off))),
        Scalar::F32 => f32::from_bits(E::u32(bytes_at(r, off))) as i64,
        Scalar::F64 => f64::from_bits(E::u64(bytes_at(r, off))) as i64,
    }
}

/// Value of type `ty` at `off` of a record as `f32`.
fn float_at<E: Endian>(ty: Scalar, r: &[u8], off: usize) -> f32 {
    match ty {
        Scalar::F32 => f32::from_bits(E::u32(bytes_at(r, off))),
        Scalar::F64 => f64::from_bits(E::u64(bytes_at(r, off))) as f32,
        _ => int_at::<E>(ty, r, off) as f32,
    }
}

/// Decodes whole records of `rec` bytes into the target columns.
fn decode_records<E: Endian>(
    chunk: &[u8],
    rec: usize,
    plan: &[(usize, Scalar, usize)],
    columns: &mut [Option<Column>],
) {
    if rec == 0 {
        return;
    }
    for &(off, ty, slot) in plan {
        let records = chunk.chunks_exact(rec);
        match columns.get_mut(slot) {
            Some(Some(Column::F32(v))) => {
                if ty == Scalar::F32 {
                    // The common case, kept free of the type dispatch.
                    v.extend(records.map(|r| f32::from_bits(E::u32(bytes_at(r, off)))));
                } else {
                    v.extend(records.map(|r| float_at::<E>(ty, r, off)));
                }
            }
            Some(Some(Column::I64(v))) => v.extend(records.map(|r| int_at::<E>(ty, r, off))),
            _ => {}
        }
    }
}

/// Reads into `buf` until it is full or the input ends; returns the number of bytes read.
fn read_full<R: Read>(r: &mut R, buf: &mut [u8]) -> io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

/// Payload reading state: the file (for messages) and the current line (ASCII).
struct Ctx<'a> {
    path: &'a Path,
    /// Number of lines consumed so far (ASCII payloads).
    line: usize,
}

impl Ctx<'_> {
    fn os(&self, e: io::Error) -> IoError {
        IoError::os(self.path, "read the PLY file", e)
    }

    fn truncated(&self, e: &ElementLayout, index: usize) -> IoError {
        IoError::ply(
            self.path,
            format!(
                "the file ends inside element '{}' number {index} of {}; it is truncated",
                e.name, e.count
            ),
        )
    }

    /// Skips up to `n` bytes; returns how many there were.
    fn skip_bytes<R: BufRead>(&self, r: &mut R, n: u64) -> Result<u64, IoError> {
        io::copy(&mut r.by_ref().take(n), &mut io::sink()).map_err(|e| self.os(e))
    }

    /// Reads the length of a list property.
    fn list_len<E: Endian, R: Read>(
        &self,
        r: &mut R,
        e: &ElementLayout,
        index: usize,
        p: &PropLayout,
        len: Scalar,
    ) -> Result<u64, IoError> {
        let mut b = [0u8; 8];
        let n = len.size();
        if read_full(r, &mut b[..n]).map_err(|e| self.os(e))? < n {
            return Err(self.truncated(e, index));
        }
        let v = int_at::<E>(len, &b, 0);
        u64::try_from(v).map_err(|_| {
            IoError::ply(
                self.path,
                format!(
                    "element '{}' number {index}: list '{}' has a negative length {v}",
                    e.name, p.name
                ),
            )
        })
    }

    fn skip_binary<E: Endian, R: BufRead>(
        &mut self,
        r: &mut R,
        e: &ElementLayout,
    ) -> Result<(), IoError> {
        if let Some(size) = e.fixed_size() {
            let total = (e.count as u64).saturating_mul(size as u64);
            let skipped = self.skip_bytes(r, total)?;
            if skipped < total {
                let index = skipped / size as u64; // size > 0 since total > 0
                return Err(self.truncated(e, usize::try_from(index).unwrap_or(e.count)));
            }
            return Ok(());
        }
        for i in 0..e.count {
            for p in &e.props {
                let n = match p.kind {
                    Kind::Scalar(s) => s.size() as u64,
                    Kind::List { len, item } => self
                        .list_len::<E, _>(r, e, i, p, len)?
                        .saturating_mul(item.size() as u64),
                };
                if self.skip_bytes(r, n)? < n {
                    return Err(self.truncated(e, i));
                }
            }
        }
        Ok(())
    }

    fn read_binary<E: Endian, R: BufRead>(
        &mut self,
        r: &mut R,
        e: &ElementLayout,
        targets: &[Target],
        columns: &mut [Option<Column>],
    ) -> Result<(), IoError> {
        // Offsets of the scalar properties within a record that holds only the scalars.
        let mut offsets = Vec::with_capacity(e.props.len());
        let mut rec = 0;
        for p in &e.props {
            offsets.push(rec);
            if let Kind::Scalar(s) = p.kind {
                rec += s.size();
            }
        }
        let plan: Vec<(usize, Scalar, usize)> = targets
            .iter()
            .map(|t| (offsets[t.prop], t.ty, t.slot))
            .collect();
        let chunk_records = (CHUNK_BYTES / rec.max(1)).clamp(1, e.count.max(1));

        if e.fixed_size().is_some() {
            if rec == 0 {
                // Records without properties occupy no bytes.
                return Ok(());
            }
            let mut buf = vec![0u8; rec * chunk_records];
            let mut done = 0;
            while done < e.count {
                let n = (e.count - done).min(chunk_records);
                let bytes = &mut buf[..n * rec];
                let got = read_full(r, bytes).map_err(|err| self.os(err))?;
                if got < bytes.len() {
                    return Err(self.truncated(e, done + got / rec.max(1)));
                }
                decode_records::<E>(bytes, rec, &plan, columns);
                done += n;
            }
            return Ok(());
        }

        // Records with lists: gather the scalars of each record, skip the lists.
        let mut chunk: Vec<u8> = Vec::with_capacity(rec * chunk_records);
        for i in 0..e.count {
            for p in &e.props {
                match p.kind {
                    Kind::Scalar(s) => {
                        let start = chunk.len();
                        chunk.resize(start + s.size(), 0);
                        let got = read_full(r, &mut chunk[start..]).map_err(|err| self.os(err))?;
                        if got < s.size() {
                            return Err(self.truncated(e, i));
                        }
                    }
                    Kind::List { len, item } => {
                        let n = self
                            .list_len::<E, _>(r, e, i, p, len)?
                            .saturating_mul(item.size() as u64);
                        if self.skip_bytes(r, n)? < n {
                            return Err(self.truncated(e, i));
                        }
                    }
                }
            }
            if chunk.len() >= rec * chunk_records {
                decode_records::<E>(&chunk, rec, &plan, columns);
                chunk.clear();
            }
        }
        decode_records::<E>(&chunk, rec, &plan, columns);
        Ok(())
    }

    /// Reads the next ASCII line into `line`; false at the end of the file.
    fn next_line<R: BufRead>(&mut self, r: &mut R, line: &mut Vec<u8>) -> Result<bool, IoError> {
        line.clear();
        let n = r.read_until(b'\n', line).map_err(|e| self.os(e))?;
        self.line += 1;
        Ok(n > 0)
    }

    fn skip_ascii<R: BufRead>(&mut self, r: &mut R, e: &ElementLayout) -> Result<(), IoError> {
        let mut line = Vec::new();
        for i in 0..e.count {
            if !self.next_line(r, &mut line)? {
                return Err(self.truncated(e, i));
            }
        }
        Ok(())
    }

    fn read_ascii<R: BufRead>(
        &mut self,
        r: &mut R,
        e: &ElementLayout,
        targets: &[Target],
        columns: &mut [Option<Column>],
    ) -> Result<(), IoError> {
        // Request slots per property (a property may feed several requests).
        let mut slots: Vec<Vec<(usize, Scalar)>> = vec![Vec::new(); e.props.len()];
        for t in targets {
            slots[t.prop].push((t.slot, t.ty));
        }
        let mut line = Vec::new();
        for i in 0..e.count {
            if !self.next_line(r, &mut line)? {
                return Err(self.truncated(e, i));
            }
            let bad = |m: String| {
                IoError::ply(
                    self.path,
                    format!("line {} (element '{}' number {i}): {m}", self.line, e.name),
                )
            };
            let text = std::str::from_utf8(&line).map_err(|_| bad("not valid text".into()))?;
            let mut tokens = text.split_ascii_whitespace();
            // `what` and `name` describe the missing value; the message is only built on error.
            let mut next = |what: &str, name: &str| {
                tokens.next().ok_or_else(|| {
                    bad(format!(
                        "too few values (expected {} properties, missing {what}'{name}')",
                        e.props.len()
                    ))
                })
            };
            for (p, wanted) in e.props.iter().zip(&slots) {
                match p.kind {
                    Kind::Scalar(_) => {
                        let tok = next("", &p.name)?;
                        for &(slot, ty) in wanted {
                            if let Some(Some(col)) = columns.get_mut(slot) {
                                push_ascii(col, ty, tok).ok_or_else(|| {
                                    bad(format!(
                                        "cannot read '{tok}' as {} for property '{}'",
                                        ty.name(),
                                        p.name
                                    ))
                                })?;
                            }
                        }
                    }
                    Kind::List { .. } => {
                        let tok = next("the length of list ", &p.name)?;
                        let n: usize = tok.parse().map_err(|_| {
                            bad(format!("invalid length '{tok}' of list '{}'", p.name))
                        })?;
                        for _ in 0..n {
                            next("items of list ", &p.name)?;
                        }
                    }
                }
            }
            if tokens.next().is_some() {
                return Err(bad(format!(
                    "more values than the {} declared properties",
                    e.props.len()
                )));
            }
        }
        Ok(())
    }
}

/// Parses an ASCII value of PLY type `ty` into `col`; `None` if it is not a valid `ty`.
fn push_ascii(col: &mut Column, ty: Scalar, tok: &str) -> Option<()> {
    let int = |tok: &str| -> Option<i64> {
        let v: i64 = tok.parse().ok()?;
        let (lo, hi) = ty.int_range();
        (lo..=hi).contains(&v).then_some(v)
    };
    match col {
        Column::F32(v) => v.push(match ty {
            Scalar::F32 => tok.parse::<f32>().ok()?,
            Scalar::F64 => tok.parse::<f64>().ok()? as f32,
            _ => int(tok)? as f32,
        }),
        Column::I64(v) => v.push(int(tok)?),
    }
    Some(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use ply_rs_bw::ply::{Ply, Property};
    use std::fs;
    use std::path::PathBuf;

    fn put(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
        let p = dir.join(name);
        fs::write(&p, bytes).unwrap();
        p
    }

    /// Deterministic pseudo-random numbers for test data.
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> u64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            self.0 >> 11
        }
        fn f32(&mut self) -> f32 {
            (self.next() % 2_000_001) as f32 / 1000.0 - 1000.0
        }
    }

    fn sample_coarse(n: usize, seed: u64) -> CoarseFrame {
        let mut r = Lcg(seed);
        let mut v = |_| Vec3::new(r.f32(), r.f32(), r.f32());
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
        let mut r = Lcg(99);
        let mut v = || Vec3::new(r.f32(), r.f32(), r.f32());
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

        let mut r = Lcg(5);
        for len in [1usize, 3, 4, 10, 100, 5000] {
            let junk: Vec<u8> = (0..len).map(|_| r.next() as u8).collect();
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
        bytes.extend((0..1300).map(|_| r.next() as u8));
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

        let ascii = header_with("property float x\nproperty float y\nproperty float z\n", 3)
            + "1 2 3\n4 5 6\n";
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
}
