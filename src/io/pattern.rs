//! Frame-sequence file patterns and frame ranges, written the way FX artists write them.
//!
//! # Frame tokens
//!
//! A [`FramePattern`] is a path containing (at most) one frame token in its file name:
//!
//! | token            | meaning                          | frame 7   | frame −7  |
//! |------------------|----------------------------------|-----------|-----------|
//! | `$F`, `${F}`     | unpadded (Houdini)               | `7`       | `-7`      |
//! | `$F4`, `${F4}`   | zero-padded to 4 digits          | `0007`    | `-0007`   |
//! | `####`           | one `#` per digit (4 digits)     | `0007`    | `-0007`   |
//! | `%d`             | unpadded (printf)                | `7`       | `-7`      |
//! | `%04d`           | zero-padded to 4 digits          | `0007`    | `-0007`   |
//!
//! Conventions chosen here:
//! * A run of `#` means one digit per `#` (Nuke style): `#` is unpadded, `####` is 4 digits.
//!   (Some packages read a single `#` as four digits; this tool does not.)
//! * The padding counts digits only; a negative frame gets its `-` in front of the padded digits,
//!   so frame −5 with 4 digits is `-0005` for every token, `%04d` included (C's printf would
//!   give `-005`).
//! * `$F` or `$F<n>` directly followed by a letter or `_` is rejected as ambiguous (Houdini
//!   would read `$FF` or `$F4x` as other variables); write `${F}` / `${F4}` there.
//! * Everything else is literal, including a `$` not followed by `F` or `{` and a `%` not
//!   followed by `d` or `<digits>d`. A `${` must form `${F}` or `${F<n>}`, and `%<n>d` without
//!   a leading zero (space padding) is rejected.
//! * The token must be in the file name, not in a directory component, and there can be only
//!   one. A pattern without a token is valid (a single file), see [`FramePattern::has_token`].
//! * [`FramePattern::discover`] accepts more digits than the padding (frame 12345 for `$F4`) and
//!   leading zeros for unpadded tokens, but never fewer digits than the padding.
//!
//! # Frame ranges
//!
//! A [`FrameRange`] is a comma-separated list of inclusive items: `42`, `1-100`, `1001-1100x5`
//! (every 5th frame starting at 1001), negative frames `-10-5` (−10 to 5) and `-10--5`.

use std::collections::BTreeMap;
use std::fmt;
use std::fs;
use std::path::{is_separator, Path, PathBuf};
use std::str::FromStr;

use super::IoError;

/// The largest supported padding width (an `i64` has at most 19 digits).
const MAX_PADDING: usize = 19;

/// The largest number of frames a [`FrameRange`] may expand to.
pub const MAX_RANGE_FRAMES: u64 = 10_000_000;

/// A path pattern for a sequence of per-frame files, e.g. `cache/particles.$F4.ply`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FramePattern {
    source: String,
    /// Directory part of the pattern including its trailing separator (may be empty).
    dir: String,
    /// File-name text before the token (the whole file name when there is no token).
    name_prefix: String,
    /// File-name text after the token.
    name_suffix: String,
    /// Minimum number of digits, `None` when the pattern has no frame token.
    padding: Option<usize>,
}

impl FramePattern {
    /// Parses a pattern; see the [module documentation](self) for the syntax.
    pub fn parse(s: &str) -> Result<FramePattern, IoError> {
        let err = |message: String| IoError::InvalidPattern {
            pattern: s.to_string(),
            message,
        };
        if s.is_empty() {
            return Err(err("the pattern is empty".into()));
        }

        // Scan for tokens: (byte start, byte end, padding, token text).
        let mut found: Option<(usize, usize, usize)> = None;
        let bytes = s.as_bytes();
        let mut i = 0;
        while i < bytes.len() {
            let token = match bytes[i] {
                b'$' => scan_dollar(s, i).map_err(err)?,
                b'#' => {
                    let run = bytes[i..].iter().take_while(|&&b| b == b'#').count();
                    Some((i + run, run))
                }
                b'%' => scan_percent(s, i).map_err(err)?,
                _ => None,
            };
            match token {
                Some((end, padding)) => {
                    if padding == 0 || padding > MAX_PADDING {
                        return Err(err(format!(
                            "padding width {padding} of '{}' is outside 1..={MAX_PADDING}",
                            &s[i..end]
                        )));
                    }
                    if let Some((a, b, _)) = found {
                        return Err(err(format!(
                            "more than one frame token ('{}' and '{}'); use exactly one",
                            &s[a..b],
                            &s[i..end]
                        )));
                    }
                    found = Some((i, end, padding));
                    i = end;
                }
                None => i += 1,
            }
        }

        let (prefix, suffix, padding) = match found {
            Some((a, b, pad)) => (&s[..a], &s[b..], Some(pad)),
            None => (s, "", None),
        };
        if suffix.chars().any(is_separator) {
            return Err(err(
                "the frame token must be in the file name, not in a directory name".into(),
            ));
        }
        let split = prefix
            .char_indices()
            .rev()
            .find(|&(_, c)| is_separator(c))
            .map_or(0, |(k, c)| k + c.len_utf8());
        let (dir, name_prefix) = prefix.split_at(split);
        if padding.is_none() && name_prefix.is_empty() {
            return Err(err("the pattern does not name a file".into()));
        }
        Ok(FramePattern {
            source: s.to_string(),
            dir: dir.to_string(),
            name_prefix: name_prefix.to_string(),
            name_suffix: suffix.to_string(),
            padding,
        })
    }

    /// True when the pattern contains a frame token (false: it names a single file).
    pub fn has_token(&self) -> bool {
        self.padding.is_some()
    }

    /// Minimum number of frame digits (1 for unpadded tokens), `None` without a token.
    pub fn padding(&self) -> Option<usize> {
        self.padding
    }

    /// The pattern text as given to [`FramePattern::parse`].
    pub fn as_str(&self) -> &str {
        &self.source
    }

    /// The file path of `frame` (the pattern itself when it has no token).
    pub fn format(&self, frame: i64) -> PathBuf {
        let mut s = String::with_capacity(self.source.len() + 8);
        s.push_str(&self.dir);
        s.push_str(&self.name_prefix);
        if let Some(width) = self.padding {
            if frame < 0 {
                s.push('-');
            }
            s.push_str(&format!("{:0width$}", frame.unsigned_abs()));
        }
        s.push_str(&self.name_suffix);
        PathBuf::from(s)
    }

    /// Lists the pattern's directory once and returns the existing frames, sorted by frame.
    ///
    /// A file matches when its whole name is the pattern's prefix, an optional `-`, a run of
    /// digits and the pattern's suffix; padded tokens require at least their number of digits
    /// (more are accepted, e.g. frame 12345 for `$F4`), unpadded tokens accept any number
    /// (including leading zeros). Directories and names that are not valid UTF-8 are skipped.
    /// Two files that denote the same frame (e.g. `p.1.ply` and `p.01.ply` for `p.$F.ply`) are
    /// an error, as is a pattern without a frame token.
    pub fn discover(&self) -> Result<Vec<(i64, PathBuf)>, IoError> {
        let Some(width) = self.padding else {
            return Err(IoError::InvalidPattern {
                pattern: self.source.clone(),
                message: "the pattern has no frame token, so there is no sequence to discover"
                    .into(),
            });
        };
        let dir = if self.dir.is_empty() {
            Path::new(".")
        } else {
            Path::new(&self.dir)
        };
        let entries = fs::read_dir(dir)
            .map_err(|e| IoError::os(dir, "list the directory of the frame pattern", e))?;

        let mut frames: BTreeMap<i64, PathBuf> = BTreeMap::new();
        for entry in entries {
            let entry = entry
                .map_err(|e| IoError::os(dir, "list the directory of the frame pattern", e))?;
            let name = entry.file_name();
            let Some(name) = name.to_str() else { continue };
            let Some(frame) = self.match_name(name, width) else {
                continue;
            };
            let path = PathBuf::from(format!("{}{}", self.dir, name));
            if !fs::metadata(&path).map(|m| m.is_file()).unwrap_or(false) {
                continue;
            }
            if let Some(previous) = frames.insert(frame, path.clone()) {
                return Err(IoError::InvalidPattern {
                    pattern: self.source.clone(),
                    message: format!(
                        "frame {frame} is ambiguous: both '{}' and '{}' match",
                        previous.display(),
                        path.display()
                    ),
                });
            }
        }
        Ok(frames.into_iter().collect())
    }

    /// The frame number encoded in the file name `name`, if it matches.
    fn match_name(&self, name: &str, width: usize) -> Option<i64> {
        let middle = name
            .strip_prefix(self.name_prefix.as_str())?
            .strip_suffix(self.name_suffix.as_str())?;
        let (negative, digits) = match middle.strip_prefix('-') {
            Some(d) => (true, d),
            None => (false, middle),
        };
        if digits.len() < width.max(1) || !digits.bytes().all(|b| b.is_ascii_digit()) {
            return None;
        }
        let value: i64 = digits.parse().ok()?;
        Some(if negative { -value } else { value })
    }
}

impl fmt::Display for FramePattern {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.source)
    }
}

impl FromStr for FramePattern {
    type Err = IoError;
    fn from_str(s: &str) -> Result<Self, IoError> {
        FramePattern::parse(s)
    }
}

/// Scans a `$` token at byte `i`: `Some((end, padding))`, `None` for a literal `$`.
fn scan_dollar(s: &str, i: usize) -> Result<Option<(usize, usize)>, String> {
    let rest = &s[i + 1..];
    if let Some(after) = rest.strip_prefix('F') {
        let ndig = count_digits(after);
        let end = i + 2 + ndig;
        if let Some(c) = s[end..].chars().next() {
            if c.is_alphanumeric() || c == '_' {
                return Err(format!(
                    "'{}' is ambiguous: the frame token is followed by '{c}'; write ${{F}} or \
                     ${{F<n>}} to separate it from the following text",
                    &s[i..end]
                ));
            }
        }
        Ok(Some((end, parse_width(&after[..ndig])?)))
    } else if let Some(after) = rest.strip_prefix('{') {
        let bad = || {
            format!(
                "malformed token starting at '{}': expected ${{F}} or ${{F<n>}}",
                &s[i..]
            )
        };
        let inner = after.strip_prefix('F').ok_or_else(bad)?;
        let ndig = count_digits(inner);
        if !inner[ndig..].starts_with('}') {
            return Err(bad());
        }
        Ok(Some((i + 3 + ndig + 1, parse_width(&inner[..ndig])?)))
    } else {
        Ok(None)
    }
}

/// Scans a `%` token at byte `i`: `Some((end, padding))`, `None` for a literal `%`.
fn scan_percent(s: &str, i: usize) -> Result<Option<(usize, usize)>, String> {
    let rest = &s[i + 1..];
    let ndig = count_digits(rest);
    if !rest[ndig..].starts_with('d') {
        return Ok(None);
    }
    let digits = &rest[..ndig];
    let end = i + 1 + ndig + 1;
    if digits.is_empty() {
        return Ok(Some((end, 1)));
    }
    match digits.strip_prefix('0') {
        Some(w) if !w.is_empty() => Ok(Some((end, parse_width(w)?))),
        _ => Err(format!(
            "'{}' is not supported: use %d or zero padding %0<n>d",
            &s[i..end]
        )),
    }
}

fn count_digits(s: &str) -> usize {
    s.bytes().take_while(u8::is_ascii_digit).count()
}

/// Padding width from its digits; empty means unpadded (width 1). Range is checked by the caller.
fn parse_width(digits: &str) -> Result<usize, String> {
    if digits.is_empty() {
        return Ok(1);
    }
    digits
        .parse::<usize>()
        .map_err(|_| format!("padding width '{digits}' is too large"))
}

/// An inclusive set of frames such as `1-100`, `1001-1100x5` or `1-10,20-30`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FrameRange {
    spans: Vec<Span>,
}

/// `start..=end` in steps of `step` (> 0), with `start <= end`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Span {
    start: i64,
    end: i64,
    step: i64,
}

impl Span {
    fn count(&self) -> u64 {
        // start <= end and step > 0, so the quotient is in 0..2^64.
        ((i128::from(self.end) - i128::from(self.start)) / i128::from(self.step)) as u64 + 1
    }

    fn contains(&self, f: i64) -> bool {
        f >= self.start
            && f <= self.end
            && (i128::from(f) - i128::from(self.start)) % i128::from(self.step) == 0
    }
}

impl FrameRange {
    /// Parses a comma-separated list of `N`, `A-B` or `A-BxS` items (inclusive, `S > 0`).
    ///
    /// Whitespace around items is ignored. The range may expand to at most
    /// [`MAX_RANGE_FRAMES`] frames.
    pub fn parse(s: &str) -> Result<FrameRange, IoError> {
        let err = |message: String| IoError::InvalidFrameRange {
            range: s.to_string(),
            message,
        };
        if s.trim().is_empty() {
            return Err(err("the range is empty".into()));
        }
        let mut spans = Vec::new();
        let mut total: u64 = 0;
        for item in s.split(',') {
            let item = item.trim();
            let span = parse_span(item).map_err(|m| {
                if item.is_empty() {
                    err("empty item in the list".into())
                } else {
                    err(format!("item '{item}': {m}"))
                }
            })?;
            total = total.saturating_add(span.count());
            if total > MAX_RANGE_FRAMES {
                return Err(err(format!(
                    "the range has more than {MAX_RANGE_FRAMES} frames"
                )));
            }
            spans.push(span);
        }
        Ok(FrameRange { spans })
    }

    /// All frames of the range, sorted, without duplicates.
    pub fn frames(&self) -> Vec<i64> {
        let mut out = Vec::new();
        for span in &self.spans {
            let mut f = span.start;
            loop {
                out.push(f);
                match f.checked_add(span.step) {
                    Some(next) if next <= span.end => f = next,
                    _ => break,
                }
            }
        }
        out.sort_unstable();
        out.dedup();
        out
    }

    /// True when `frame` belongs to the range.
    pub fn contains(&self, frame: i64) -> bool {
        self.spans.iter().any(|s| s.contains(frame))
    }
}

impl FromStr for FrameRange {
    type Err = IoError;
    fn from_str(s: &str) -> Result<Self, IoError> {
        FrameRange::parse(s)
    }
}

/// Parses one item `N`, `A-B` or `A-BxS`.
fn parse_span(item: &str) -> Result<Span, String> {
    let mut rest = item;
    let start = take_int(&mut rest).ok_or("expected a frame number")?;
    let mut end = start;
    let mut step = 1;
    let mut is_range = false;
    if let Some(r) = rest.strip_prefix('-') {
        rest = r;
        end = take_int(&mut rest).ok_or("expected a frame number after '-'")?;
        is_range = true;
    }
    if let Some(r) = rest.strip_prefix(['x', 'X']) {
        if !is_range {
            return Err("a step ('x') needs a range like 1-100x5".into());
        }
        rest = r;
        step = take_int(&mut rest).ok_or("expected a step after 'x'")?;
        if step <= 0 {
            return Err(format!("the step must be positive, got {step}"));
        }
    }
    if !rest.is_empty() {
        return Err(format!("unexpected text '{rest}'"));
    }
    if start > end {
        return Err(format!("the start {start} is after the end {end}"));
    }
    Ok(Span { start, end, step })
}

/// Consumes an optionally negative decimal integer from the front of `s`.
fn take_int(s: &mut &str) -> Option<i64> {
    let text: &str = s;
    let negative = text.starts_with('-');
    let body = if negative { &text[1..] } else { text };
    let n = count_digits(body);
    if n == 0 {
        return None;
    }
    let len = n + usize::from(negative);
    let value = text[..len].parse::<i64>().ok()?;
    *s = &text[len..];
    Some(value)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pat(s: &str) -> FramePattern {
        FramePattern::parse(s).unwrap()
    }

    #[test]
    fn token_kinds_format() {
        let cases = [
            ("p.$F.ply", 7, "p.7.ply"),
            ("p.$F4.ply", 7, "p.0007.ply"),
            ("p.${F}.ply", 7, "p.7.ply"),
            ("p.${F4}.ply", 7, "p.0007.ply"),
            ("p.${F4}x.ply", 7, "p.0007x.ply"),
            ("p.####.ply", 7, "p.0007.ply"),
            ("p.#.ply", 7, "p.7.ply"),
            ("p.%d.ply", 7, "p.7.ply"),
            ("p.%04d.ply", 7, "p.0007.ply"),
            ("p.$F4.ply", 12345, "p.12345.ply"),
            ("p_$F", 3, "p_3"),
            ("$F3.bgeo", 3, "003.bgeo"),
            ("dir/sub/p.$F2.ply", 3, "dir/sub/p.03.ply"),
        ];
        for (p, f, want) in cases {
            let fp = pat(p);
            assert!(fp.has_token(), "{p}");
            assert_eq!(fp.format(f), PathBuf::from(want), "{p}");
            assert_eq!(fp.as_str(), p);
            assert_eq!(fp.to_string(), p);
        }
        assert_eq!(pat("p.$F4.ply").padding(), Some(4));
        assert_eq!(pat("p.$F.ply").padding(), Some(1));
    }

    #[test]
    fn negative_frames_format() {
        assert_eq!(pat("p.$F4.ply").format(-5), PathBuf::from("p.-0005.ply"));
        assert_eq!(pat("p.%04d.ply").format(-5), PathBuf::from("p.-0005.ply"));
        assert_eq!(pat("p.####.ply").format(-5), PathBuf::from("p.-0005.ply"));
        assert_eq!(pat("p.$F.ply").format(-5), PathBuf::from("p.-5.ply"));
        assert_eq!(
            pat("p.$F.ply").format(i64::MIN),
            PathBuf::from("p.-9223372036854775808.ply")
        );
    }

    #[test]
    fn no_token_and_literals() {
        let fp = pat("cache/particles.ply");
        assert!(!fp.has_token());
        assert_eq!(fp.padding(), None);
        assert_eq!(fp.format(12), PathBuf::from("cache/particles.ply"));
        assert!(fp.discover().is_err());
        // Literal '$' and '%'.
        let fp = pat("$HOME/100%/a.ply");
        assert!(!fp.has_token());
        assert_eq!(fp.format(1), PathBuf::from("$HOME/100%/a.ply"));
        let fp = pat("$HOME/p.%03d.ply");
        assert_eq!(fp.format(1), PathBuf::from("$HOME/p.001.ply"));
    }

    #[test]
    fn pattern_errors() {
        for bad in [
            "",
            "p.$F4.####.ply", // two tokens
            "p.$F.$F.ply",    // two tokens, same kind
            "p.%d.$F.ply",
            "$F4/p.ply",                  // token in a directory
            "p.${F.ply",                  // unterminated
            "p.${G}.ply",                 // not F
            "p.${}.ply",                  // empty
            "p.$FF.ply",                  // ambiguous
            "p.$F4x.ply",                 // ambiguous
            "p.%4d.ply",                  // space padding
            "p.$F0.ply",                  // zero width
            "p.%00d.ply",                 // zero width
            "p.$F99.ply",                 // too wide
            "p.####################.ply", // 20 digits
            "dir/",                       // no file name
        ] {
            let e = FramePattern::parse(bad);
            assert!(e.is_err(), "{bad:?} should be rejected");
            let msg = e.unwrap_err().to_string();
            assert!(msg.contains(bad), "message should quote the pattern: {msg}");
        }
        let msg = FramePattern::parse("a.$F4.####.ply")
            .unwrap_err()
            .to_string();
        assert!(msg.contains("$F4") && msg.contains("####"), "{msg}");
    }

    fn touch(dir: &Path, names: &[&str]) {
        for n in names {
            fs::write(dir.join(n), b"").unwrap();
        }
    }

    #[test]
    fn discover_padded_anchored() {
        let dir = tempfile::tempdir().unwrap();
        touch(
            dir.path(),
            &[
                "particles.0001.ply",
                "particles.0010.ply",
                "particles.0002.ply",
                "particles.-0003.ply",
                "particles.12345.ply",
                "xparticles.0001.ply",
                "particles.0001.ply.bak",
                "particles.001.ply", // too few digits for $F4
                "particles.00a1.ply",
                "particles..ply",
                "particles.+0001.ply",
                "particles.0001.PLY",
            ],
        );
        fs::create_dir(dir.path().join("particles.0004.ply")).unwrap(); // a directory
        let p = format!("{}/particles.$F4.ply", dir.path().display());
        let found = pat(&p).discover().unwrap();
        let frames: Vec<i64> = found.iter().map(|(f, _)| *f).collect();
        assert_eq!(frames, vec![-3, 1, 2, 10, 12345]);
        for (f, path) in &found {
            assert!(path.is_file());
            if *f != 12345 {
                assert_eq!(path, &pat(&p).format(*f));
            }
        }
    }

    #[test]
    fn discover_unpadded_accepts_any_digits() {
        let dir = tempfile::tempdir().unwrap();
        touch(
            dir.path(),
            &["f1.ply", "f0002.ply", "f30.ply", "f.ply", "f-4.ply"],
        );
        let p = format!("{}/f$F.ply", dir.path().display());
        let frames: Vec<i64> = pat(&p).discover().unwrap().iter().map(|x| x.0).collect();
        assert_eq!(frames, vec![-4, 1, 2, 30]);
        // "%d" and "#" behave the same.
        let p = format!("{}/f%d.ply", dir.path().display());
        assert_eq!(pat(&p).discover().unwrap().len(), 4);
        let p = format!("{}/f#.ply", dir.path().display());
        assert_eq!(pat(&p).discover().unwrap().len(), 4);
    }

    #[test]
    fn discover_ambiguous_and_missing_dir() {
        let dir = tempfile::tempdir().unwrap();
        touch(dir.path(), &["f1.ply", "f01.ply"]);
        let p = format!("{}/f$F.ply", dir.path().display());
        let msg = pat(&p).discover().unwrap_err().to_string();
        assert!(msg.contains("ambiguous"), "{msg}");

        let p = format!("{}/nope/f$F.ply", dir.path().display());
        let msg = pat(&p).discover().unwrap_err().to_string();
        assert!(msg.contains("nope"), "{msg}");
    }

    #[test]
    fn discover_relative_pattern_returns_relative_paths() {
        // The token is in the name; without a directory the current directory is listed.
        let fp = pat("upres-test-surely-absent.$F4.ply");
        assert_eq!(fp.discover().unwrap(), vec![]);
        assert_eq!(
            fp.format(3),
            PathBuf::from("upres-test-surely-absent.0003.ply")
        );
    }

    #[test]
    fn match_name_rules() {
        let fp = pat("particles.$F4.ply");
        assert_eq!(fp.match_name("particles.0001.ply", 4), Some(1));
        assert_eq!(fp.match_name("xparticles.0001.ply", 4), None);
        assert_eq!(fp.match_name("particles.0001.ply.bak", 4), None);
        assert_eq!(fp.match_name("particles.-0001.ply", 4), Some(-1));
        assert_eq!(fp.match_name("particles.--0001.ply", 4), None);
        assert_eq!(fp.match_name("particles.ply", 4), None);
        // Overflowing numbers do not match.
        assert_eq!(fp.match_name("particles.99999999999999999999.ply", 4), None);
    }

    fn range(s: &str) -> Vec<i64> {
        FrameRange::parse(s).unwrap().frames()
    }

    #[test]
    fn frame_ranges() {
        assert_eq!(range("42"), vec![42]);
        assert_eq!(range("1-5"), vec![1, 2, 3, 4, 5]);
        assert_eq!(range("1001-1020x5"), vec![1001, 1006, 1011, 1016]);
        assert_eq!(range("1-3,7-8"), vec![1, 2, 3, 7, 8]);
        assert_eq!(range("5-7, 1-6"), vec![1, 2, 3, 4, 5, 6, 7]);
        assert_eq!(range("-3-2"), vec![-3, -2, -1, 0, 1, 2]);
        assert_eq!(range("-10--8"), vec![-10, -9, -8]);
        assert_eq!(range("-4"), vec![-4]);
        assert_eq!(range("3-3"), vec![3]);
        assert_eq!(range("0-10X5"), vec![0, 5, 10]);
        assert_eq!(range("1-100").len(), 100);
        let big = FrameRange::parse("9223372036854775806-9223372036854775807x5").unwrap();
        assert_eq!(big.frames(), vec![9223372036854775806]);
    }

    #[test]
    fn frame_range_contains() {
        let r = FrameRange::parse("1001-1100x5,-10--5,42").unwrap();
        assert!(r.contains(1001));
        assert!(r.contains(1096));
        assert!(!r.contains(1100));
        assert!(!r.contains(1002));
        assert!(r.contains(-7));
        assert!(!r.contains(-4));
        assert!(r.contains(42));
        assert!(!r.contains(0));
        for f in r.frames() {
            assert!(r.contains(f));
        }
        let r: FrameRange = "-9223372036854775808--9223372036854775800x2"
            .parse()
            .unwrap();
        assert!(r.contains(i64::MIN));
        assert!(!r.contains(i64::MIN + 1));
        assert_eq!(r.frames().len(), 5);
    }

    #[test]
    fn frame_range_errors() {
        for bad in [
            "",
            " ",
            "5-1",
            "1-10x0",
            "1-10x-2",
            "abc",
            "1-",
            "-",
            "1-2-3",
            "1,,2",
            "1-10x",
            "42x5",
            "1..10",
            "1-10y2",
            "1 - 10",
            "99999999999999999999",
            "0-100000000",
        ] {
            let e = FrameRange::parse(bad);
            assert!(e.is_err(), "{bad:?} should be rejected");
            let msg = e.unwrap_err().to_string();
            assert!(msg.contains(bad), "message should quote the range: {msg}");
        }
    }
}
