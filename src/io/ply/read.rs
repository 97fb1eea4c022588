//! Reading PLY vertex data: the requested properties of element `vertex`, decoded in bulk
//! from ASCII or binary payloads, checked against the file size before anything is allocated.

use super::header::{
    read_header, ElementLayout, Encoding, Kind, PlyHeader, PropLayout, Scalar, VERTEX,
};
use crate::frame::{CoarseFrame, SurfaceFrame};
use crate::io::bytes::{Big, ByteOrder, ByteReader, Little};
use crate::io::IoError;
use crate::math::Vec3;
use std::fs::File;
use std::io::{self, BufRead, BufReader, Read};
use std::path::Path;

/// Approximate size of the chunks in which binary payloads are read and decoded.
const CHUNK_BYTES: usize = 1 << 19;

/// Buffer size of the file reader.
const READ_BUFFER_BYTES: usize = 1 << 20;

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

/// Reads a surface frame as written by `write_surface_ply`.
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

    fn reserve_exact(&mut self, n: usize) {
        match self {
            Column::F32(v) => v.reserve_exact(n),
            Column::I64(v) => v.reserve_exact(n),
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
    let vi = vertex_element(path, &header)?;
    let vertex = &header.elements[vi];
    let (targets, mut columns) = plan(path, vertex, requests)?;
    let reserve = vertices_in_file(path, &header, vi, file_len)?;
    for c in columns.iter_mut().flatten() {
        c.reserve_exact(reserve);
    }
    let mut ctx = Ctx {
        path,
        line: header.lines,
    };
    ctx.read_payload(&mut reader, &header, vi, &targets, &mut columns)?;
    for (c, &(name, _, _)) in columns.iter().zip(requests) {
        if let Some(c) = c {
            if c.len() != vertex.count {
                return Err(IoError::ply(
                    path,
                    format!(
                        "property '{name}' has {} values but the header declares {} vertices",
                        c.len(),
                        vertex.count
                    ),
                ));
            }
        }
    }
    Ok(VertexData {
        path,
        names: requests.iter().map(|r| r.0.to_string()).collect(),
        columns,
    })
}

/// The index of element `vertex` in the header.
fn vertex_element(path: &Path, header: &PlyHeader) -> Result<usize, IoError> {
    header
        .elements
        .iter()
        .position(|e| e.name == VERTEX)
        .ok_or_else(|| {
            let names: Vec<&str> = header.elements.iter().map(|e| e.name.as_str()).collect();
            IoError::ply(
                path,
                format!(
                    "there is no element 'vertex' (elements: {})",
                    if names.is_empty() {
                        "none".to_string()
                    } else {
                        names.join(", ")
                    }
                ),
            )
        })
}

/// Which property of `vertex` fills which request slot, with the types checked; and the
/// request slots' columns (`None` for a missing optional property), empty.
fn plan(
    path: &Path,
    vertex: &ElementLayout,
    requests: &[Request<'_>],
) -> Result<(Vec<Target>, Vec<Option<Column>>), IoError> {
    let bad = |m: String| IoError::ply(path, m);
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
    Ok((targets, columns))
}

/// How many vertices the columns can hold before the payload is read: at most as many as the
/// rest of the file can encode. A binary file too short for the declared elements up to
/// `vertex` (element `vi`) is an error here.
fn vertices_in_file(
    path: &Path,
    header: &PlyHeader,
    vi: usize,
    file_len: u64,
) -> Result<usize, IoError> {
    let vertex = &header.elements[vi];
    let remaining = file_len.saturating_sub(header.len_bytes);
    let count = vertex.count;
    if header.encoding == Encoding::Ascii {
        // Each ASCII value takes at least one character and one separator.
        let min_line = (2 * vertex.props.len()).max(1) as u64;
        return Ok(count.min(usize::try_from(remaining / min_line).unwrap_or(usize::MAX)));
    }
    // Everything up to the end of the vertex element must be in the file.
    let mut needed: u64 = 0;
    for e in &header.elements[..=vi] {
        let bytes = (e.count as u64).checked_mul(e.min_size() as u64);
        needed = bytes
            .and_then(|b| needed.checked_add(b))
            .unwrap_or(u64::MAX);
    }
    if needed > remaining {
        return Err(IoError::ply(
            path,
            format!(
                "the header declares {count} vertices, which need at least {needed} bytes of \
                 binary data{}, but only {remaining} bytes follow the header; the file is \
                 truncated or its header is wrong",
                if vi > 0 {
                    " (including the elements before 'vertex')"
                } else {
                    ""
                }
            ),
        ));
    }
    Ok(count)
}

/// Why the record reads below cannot fail: the plan's offsets come from the record layout, so
/// every property lies inside its record.
const INSIDE_RECORD: &str = "a PLY property lies inside its record";

/// Value of type `ty` at byte `off` of record `r` as an integer (floats are truncated; the
/// planner only requests integers from integer properties).
fn int_at<E: ByteOrder>(ty: Scalar, r: &[u8], off: usize) -> i64 {
    let mut b = ByteReader::<E>::at(r, off);
    let v = match ty {
        Scalar::I8 => b.u8().map(|v| i64::from(v as i8)),
        Scalar::U8 => b.u8().map(i64::from),
        Scalar::I16 => b.u16().map(|v| i64::from(v as i16)),
        Scalar::U16 => b.u16().map(i64::from),
        Scalar::I32 => b.u32().map(|v| i64::from(v as i32)),
        Scalar::U32 => b.u32().map(i64::from),
        Scalar::F32 => b.f32().map(|v| v as i64),
        Scalar::F64 => b.f64().map(|v| v as i64),
    };
    v.expect(INSIDE_RECORD)
}

/// Value of type `ty` at byte `off` of record `r` as `f32`.
fn float_at<E: ByteOrder>(ty: Scalar, r: &[u8], off: usize) -> f32 {
    match ty {
        Scalar::F32 => ByteReader::<E>::at(r, off).f32().expect(INSIDE_RECORD),
        Scalar::F64 => ByteReader::<E>::at(r, off).f64().expect(INSIDE_RECORD) as f32,
        _ => int_at::<E>(ty, r, off) as f32,
    }
}

/// Decodes whole records of `rec` bytes into the target columns.
fn decode_records<E: ByteOrder>(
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
                    v.extend(
                        records.map(|r| ByteReader::<E>::at(r, off).f32().expect(INSIDE_RECORD)),
                    );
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
    fn list_len<E: ByteOrder, R: Read>(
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
        let v = int_at::<E>(len, &b[..n], 0);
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

    fn skip_binary<E: ByteOrder, R: BufRead>(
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

    fn read_binary<E: ByteOrder, R: BufRead>(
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

    /// Skips the elements before `vertex` (element `vi`) and reads the targets of `vertex`.
    fn read_payload<R: BufRead>(
        &mut self,
        r: &mut R,
        header: &PlyHeader,
        vi: usize,
        targets: &[Target],
        columns: &mut [Option<Column>],
    ) -> Result<(), IoError> {
        for e in &header.elements[..vi] {
            match header.encoding {
                Encoding::Ascii => self.skip_ascii(r, e)?,
                Encoding::BinaryLittleEndian => self.skip_binary::<Little, _>(r, e)?,
                Encoding::BinaryBigEndian => self.skip_binary::<Big, _>(r, e)?,
            }
        }
        let vertex = &header.elements[vi];
        match header.encoding {
            Encoding::Ascii => self.read_ascii(r, vertex, targets, columns),
            Encoding::BinaryLittleEndian => {
                self.read_binary::<Little, _>(r, vertex, targets, columns)
            }
            Encoding::BinaryBigEndian => self.read_binary::<Big, _>(r, vertex, targets, columns),
        }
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
