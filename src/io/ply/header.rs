//! The PLY header: its types, the reader (through `end_header`) and the writer.

use super::super::IoError;
use std::collections::HashSet;
use std::io::{BufRead, Read};
use std::path::Path;

/// The header may not be longer than this (it is text; real headers are a few hundred bytes).
pub(super) const MAX_HEADER_BYTES: u64 = 1 << 20;

/// Name of the element holding the particles / surface points.
pub(super) const VERTEX: &str = "vertex";

/// The encoding of a PLY payload.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Encoding {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

impl Encoding {
    fn of(s: &str) -> Option<Encoding> {
        match s {
            "ascii" => Some(Encoding::Ascii),
            "binary_little_endian" => Some(Encoding::BinaryLittleEndian),
            "binary_big_endian" => Some(Encoding::BinaryBigEndian),
            _ => None,
        }
    }
}

/// One header line, as the PLY grammar has it.
enum Line<'a> {
    Magic,
    EndHeader,
    /// The encoding and the version (major, minor).
    Format(Encoding, (u64, u64)),
    /// `comment` and `obj_info` lines.
    Comment,
    Element(&'a str, usize),
    Property(&'a str, Kind),
}

/// A name of an element or property: a letter or `_`, then letters, digits, `_` or `-`.
fn is_ident(s: &str) -> bool {
    let mut c = s.bytes();
    c.next()
        .is_some_and(|b| b.is_ascii_alphabetic() || b == b'_')
        && c.all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

fn is_digits(s: &str) -> bool {
    !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit())
}

/// Parses one header line (with its line break). Fields are separated by spaces or tabs; the
/// line may end in spaces or tabs but not start with them. `None` when it is not a header line.
fn parse_line(line: &str) -> Option<Line<'_>> {
    let body = line
        .strip_suffix("\r\n")
        .or_else(|| line.strip_suffix(['\n', '\r']))
        .unwrap_or(line);
    if body.contains(['\n', '\r']) || body.starts_with([' ', '\t']) {
        return None;
    }
    let body = body.trim_end_matches([' ', '\t']);
    let t: Vec<&str> = body.split([' ', '\t']).filter(|s| !s.is_empty()).collect();
    let line = match t.as_slice() {
        ["ply"] => Line::Magic,
        ["end_header"] => Line::EndHeader,
        ["format", enc, version] => {
            let (major, minor) = version.split_once('.')?;
            if !(is_digits(major) && is_digits(minor)) {
                return None;
            }
            let v = (major.parse().ok()?, minor.parse().ok()?);
            Line::Format(Encoding::of(enc)?, v)
        }
        [k, ..] if *k == "comment" || *k == "obj_info" => Line::Comment,
        ["element", name, count] if is_ident(name) && is_digits(count) => {
            Line::Element(name, count.parse().ok()?)
        }
        ["property", ty, name] if is_ident(name) => {
            Line::Property(name, Kind::Scalar(Scalar::named(ty)?))
        }
        ["property", "list", len, item, name] if is_ident(name) => Line::Property(
            name,
            Kind::List {
                len: Scalar::named(len)?,
                item: Scalar::named(item)?,
            },
        ),
        _ => return None,
    };
    Some(line)
}

/// A PLY scalar type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Scalar {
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
    /// The type of a header's type name (either spelling: `float` or `float32`, ...).
    fn named(s: &str) -> Option<Scalar> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    pub(super) fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    pub(super) fn is_integer(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }

    /// Inclusive value range of an integer type.
    pub(super) fn int_range(self) -> (i64, i64) {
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

    pub(super) fn name(self) -> &'static str {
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
pub(super) enum Kind {
    Scalar(Scalar),
    List { len: Scalar, item: Scalar },
}

#[derive(Clone, Debug)]
pub(super) struct PropLayout {
    pub(super) name: String,
    pub(super) kind: Kind,
}

#[derive(Clone, Debug)]
pub(super) struct ElementLayout {
    pub(super) name: String,
    pub(super) count: usize,
    pub(super) props: Vec<PropLayout>,
}

impl ElementLayout {
    /// Bytes per binary record when there are no list properties.
    pub(super) fn fixed_size(&self) -> Option<usize> {
        self.props.iter().try_fold(0, |acc, p| match p.kind {
            Kind::Scalar(s) => Some(acc + s.size()),
            Kind::List { .. } => None,
        })
    }

    /// Smallest possible binary record (lists empty).
    pub(super) fn min_size(&self) -> usize {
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
pub(super) struct PlyHeader {
    pub(super) encoding: Encoding,
    pub(super) elements: Vec<ElementLayout>,
    /// Bytes from the start of the file to the first payload byte.
    pub(super) len_bytes: u64,
    /// Number of header lines.
    pub(super) lines: usize,
}

/// Reads the header (through `end_header`) from the start of `reader`.
pub(super) fn read_header<R: BufRead>(path: &Path, reader: &mut R) -> Result<PlyHeader, IoError> {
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
    prescan_header(&text).map_err(bad)?;

    let mut format: Option<(Encoding, (u16, u8))> = None;
    let mut elements: Vec<ElementLayout> = Vec::new();
    for (k, line) in text.split_inclusive('\n').enumerate() {
        let malformed = |what: &str| {
            bad(format!(
                "malformed header: line {}: {what}: '{}'",
                k + 1,
                line.trim_end()
            ))
        };
        match parse_line(line) {
            None => return Err(malformed("not a header line")),
            Some(Line::Magic) if k == 0 => {}
            Some(Line::Magic) => return Err(malformed("a second 'ply' line")),
            Some(_) if k == 0 => return Err(malformed("expected 'ply'")),
            Some(Line::EndHeader) => break,
            Some(Line::Format(encoding, (major, minor))) => {
                // The version is compared as the PLY reference reads it (u16.u8).
                let f = (encoding, (major as u16, minor as u8));
                match format {
                    None => format = Some(f),
                    Some(g) if g != f => {
                        return Err(malformed("a format line contradicting the first"))
                    }
                    Some(_) => {}
                }
            }
            Some(Line::Comment) => {}
            Some(Line::Element(name, count)) => elements.push(ElementLayout {
                name: name.to_string(),
                count,
                props: Vec::new(),
            }),
            Some(Line::Property(name, kind)) => {
                let Some(e) = elements.last_mut() else {
                    return Err(malformed("a property before any element"));
                };
                e.props.push(PropLayout {
                    name: name.to_string(),
                    kind,
                });
            }
        }
    }
    let Some((encoding, _)) = format else {
        return Err(bad("malformed header: no format line".into()));
    };
    for e in &elements {
        for p in &e.props {
            if let Kind::List { len, .. } = p.kind {
                if !len.is_integer() {
                    return Err(bad(format!(
                        "the list property '{}' of element '{}' has a non-integer length type \
                         '{}'",
                        p.name,
                        e.name,
                        len.name()
                    )));
                }
            }
        }
    }
    Ok(PlyHeader {
        encoding,
        elements,
        len_bytes,
        lines,
    })
}

/// Checks the header's names and numbers first, for clear messages: duplicate element or
/// property names, and element counts and format versions that are not numbers in range.
fn prescan_header(text: &str) -> Result<(), String> {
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
    Ok(())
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

/// A binary little-endian header with one `vertex` element of `count` records with the
/// scalar properties `props`.
pub(super) fn vertex_header(comment: &str, count: usize, props: &[(&str, Scalar)]) -> Vec<u8> {
    let mut h = format!(
        "ply\nformat binary_little_endian 1.0\ncomment {comment}\nelement {VERTEX} {count}\n"
    );
    for (name, ty) in props {
        h.push_str(&format!("property {} {name}\n", ty.name()));
    }
    h.push_str("end_header\n");
    h.into_bytes()
}

#[cfg(test)]
mod tests {
    use super::*;
    use ply_rs_bw::parser::Parser;
    use ply_rs_bw::ply::DefaultElement;

    /// The header lines this reader accepts are those the ply-rs-bw crate accepts.
    #[test]
    fn header_lines_agree_with_ply_rs_bw() {
        let parser = Parser::<DefaultElement>::new();
        let lines = [
            "ply",
            "ply ",
            "ply\t\r\n",
            " ply",
            "plyx",
            "ply x",
            "end_header",
            "end_header  ",
            "end_headers",
            "format ascii 1.0",
            "format binary_little_endian 1.0",
            "format binary_big_endian 10.25",
            "format\tascii\t1.0",
            "format ascii 1",
            "format ascii .0",
            "format ascii 1.0 x",
            "format asci 1.0",
            "format ascii 1.-0",
            "comment",
            "comment ",
            "comment hello world",
            "comment\tx",
            "commentx",
            "obj_info",
            "obj_info a b",
            "obj_infox",
            "element vertex 10",
            "element vertex  10 ",
            "element v-1_a 0",
            "element _x 3",
            "element 1x 3",
            "element vertex",
            "element vertex -1",
            "element vertex 1 2",
            "element vertex 1.5",
            "property float x",
            "property float32 x",
            "property int8 a",
            "property uint8 a",
            "property int16 a",
            "property uint16 a",
            "property int32 a",
            "property uint32 a",
            "property float64 a",
            "property char a",
            "property uchar a",
            "property short a",
            "property ushort a",
            "property int a",
            "property uint a",
            "property double a",
            "property int64 a",
            "property floot x",
            "property float",
            "property float x y",
            "property float 1x",
            "property float x-y",
            "property float x.y",
            "property list uchar int idx",
            "property list uchar int",
            "property list float int idx",
            "property list uchar idx",
            "property list x y z",
            "property float list",
            "property list",
            "element\tvertex\t3",
            "",
            "\t",
            "x",
            "comment\r\r",
            "ply\rx",
            "property float x\r",
        ];
        for l in lines {
            for ending in ["", "\n", "\r\n", "\r"] {
                let line = format!("{l}{ending}");
                let ours = parse_line(&line).is_some();
                let theirs = parser.read_header_line(&line).is_ok();
                assert_eq!(ours, theirs, "{line:?}");
            }
        }
    }
}
