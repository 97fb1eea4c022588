//! The engine's [`State`] between frames and its versioned binary checkpoint (so long runs
//! can resume).
//!
//! Layout (little endian): magic `UPRESST\0`, format version `u32`, the parameters as JSON
//! (`u64` length + bytes), `frames_done u64`, `time f64`, `next_id u64`, the surface points
//! (`u64` count, then x, n as f32 triples, d, v, a, c, mask as f32, id as u64, and since
//! version 3 the band level as f32), the previous
//! coarse frame's particles near the surface (presence byte, kept count, positions, optional
//! velocities, optional ids, then — since version 2 — the whole frame's particle count and
//! the kept particles' indices as u32), and a CRC-32 of everything before it. Version 1
//! files (the whole previous frame, no indices) still load. Loading checks magic, version, lengths against the file
//! size, finiteness and the checksum, so a damaged or truncated checkpoint is an error, never
//! a wrong resume.

use crate::error::{Result, UpresError};
use crate::io::bytes::{self, ByteReader, PutLe};
use crate::math::Vec3;
use crate::params::Params;
use crate::surface::advect::PrevFrame;
use crate::surface::points::SurfacePoints;
use std::path::Path;

/// What persists between frames.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct State {
    /// Frames processed so far.
    pub frames_done: u64,
    /// Simulation time (seconds) at the end of the last processed frame.
    pub time: f64,
    /// Next fresh point id.
    pub next_id: u64,
    /// The surface points with their wave state.
    pub(crate) points: SurfacePoints,
    /// What advection needs of the previous coarse frame (its particles near the surface).
    pub(crate) prev: Option<PrevFrame>,
}

impl State {
    /// The number of surface points.
    pub fn surface_points(&self) -> usize {
        self.points.len()
    }
}

const MAGIC: &[u8; 8] = b"UPRESST\0";
/// Current checkpoint format version.
pub const FORMAT_VERSION: u32 = 3;

/// The checkpoint reader: [`ByteReader`] with errors naming what is damaged.
struct R<'a>(ByteReader<'a>);

fn corrupt(what: &str) -> UpresError {
    UpresError::State(format!("checkpoint is damaged or truncated ({what})"))
}

impl<'a> R<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8]> {
        self.0.take(n).ok_or_else(|| corrupt(what))
    }
    fn u8(&mut self, what: &str) -> Result<u8> {
        self.0.u8().ok_or_else(|| corrupt(what))
    }
    fn u32(&mut self, what: &str) -> Result<u32> {
        self.0.u32().ok_or_else(|| corrupt(what))
    }
    fn u64(&mut self, what: &str) -> Result<u64> {
        self.0.u64().ok_or_else(|| corrupt(what))
    }
    fn f64(&mut self, what: &str) -> Result<f64> {
        self.0.f64().ok_or_else(|| corrupt(what))
    }
    /// A count whose elements take `elem` bytes each; bounded by what is left in the file.
    fn count(&mut self, elem: usize, what: &str) -> Result<usize> {
        let n = self.u64(what)?;
        let left = self.0.remaining() as u64;
        if n.checked_mul(elem as u64).is_none_or(|b| b > left) {
            return Err(corrupt(what));
        }
        Ok(n as usize)
    }
    fn f32s(&mut self, n: usize, what: &str) -> Result<Vec<f32>> {
        let v = bytes::f32s(self.take(n * 4, what)?);
        if v.iter().any(|x| !x.is_finite()) {
            return Err(corrupt(&format!("{what}: non-finite value")));
        }
        Ok(v)
    }
    fn v3s(&mut self, n: usize, what: &str) -> Result<Vec<Vec3>> {
        let f = self.f32s(n * 3, what)?;
        Ok(f.chunks_exact(3)
            .map(|c| Vec3::new(c[0], c[1], c[2]))
            .collect())
    }
    fn u32s(&mut self, n: usize, what: &str) -> Result<Vec<u32>> {
        let s = self.take(n.checked_mul(4).ok_or_else(|| corrupt(what))?, what)?;
        Ok(bytes::u32s(s))
    }
    fn u64s(&mut self, n: usize, what: &str) -> Result<Vec<u64>> {
        Ok(bytes::u64s(self.take(n * 8, what)?))
    }
}

/// Serializes the state and its parameters.
pub fn to_bytes(state: &State, params: &Params) -> Vec<u8> {
    encode(state, params, FORMAT_VERSION)
}

/// The checkpoint in format `version` (older ones for the tests of their loading).
fn encode(state: &State, params: &Params, version: u32) -> Vec<u8> {
    let mut w: Vec<u8> = Vec::new();
    w.extend_from_slice(MAGIC);
    w.put_u32(version);
    let pj = serde_json::to_vec(params).unwrap_or_default();
    w.put_u64(pj.len() as u64);
    w.extend_from_slice(&pj);
    w.put_u64(state.frames_done);
    w.put_f64(state.time);
    w.put_u64(state.next_id);
    let p = &state.points;
    w.put_u64(p.len() as u64);
    w.put_vec3s(&p.x);
    w.put_vec3s(&p.n);
    w.put_f32s(&p.d);
    w.put_f32s(&p.v);
    w.put_f32s(&p.a);
    w.put_f32s(&p.c);
    w.put_f32s(&p.mask);
    for id in &p.id {
        w.put_u64(*id);
    }
    if version >= 3 {
        w.put_f32s(&p.level);
    }
    match &state.prev {
        None => w.put_u8(0),
        Some(f) => {
            w.put_u8(1);
            w.put_u64(f.len() as u64);
            w.put_vec3s(&f.positions);
            match &f.velocities {
                Some(v) => {
                    w.put_u8(1);
                    w.put_vec3s(v);
                }
                None => w.put_u8(0),
            }
            match &f.ids {
                Some(ids) => {
                    w.put_u8(1);
                    for id in ids {
                        w.put_u64(*id as u64);
                    }
                }
                None => w.put_u8(0),
            }
            if version >= 2 {
                w.put_u64(f.count as u64);
                for k in &f.index {
                    w.put_u32(*k);
                }
            }
        }
    }
    let crc = crc32fast::hash(&w);
    w.put_u32(crc);
    w
}

/// Parses a checkpoint; returns the state and the parameters it was made with.
pub fn from_bytes(b: &[u8]) -> Result<(State, Params)> {
    if b.len() < MAGIC.len() + 8 || &b[..8] != MAGIC {
        return Err(UpresError::State(
            "not an upres checkpoint (bad magic)".into(),
        ));
    }
    let body = &b[..b.len() - 4];
    let mut crc = [0u8; 4];
    crc.copy_from_slice(&b[b.len() - 4..]);
    let mut r = R(ByteReader::new(body));
    r.take(MAGIC.len(), "magic")?;
    let version = r.u32("version")?;
    if !(1..=FORMAT_VERSION).contains(&version) {
        return Err(UpresError::State(format!(
            "checkpoint format version {version} is not supported (this build reads {FORMAT_VERSION})"
        )));
    }
    if crc32fast::hash(body) != u32::from_le_bytes(crc) {
        return Err(corrupt("checksum mismatch"));
    }
    let plen = r.count(1, "parameters")?;
    let params: Params = serde_json::from_slice(r.take(plen, "parameters")?)
        .map_err(|e| corrupt(&format!("parameters: {e}")))?;
    let frames_done = r.u64("header")?;
    let time = r.f64("header")?;
    let next_id = r.u64("header")?;
    if !time.is_finite() {
        return Err(corrupt("time"));
    }
    let n = r.count(4 * 11 + 8, "surface points")?;
    let points = SurfacePoints {
        x: r.v3s(n, "positions")?,
        n: r.v3s(n, "normals")?,
        d: r.f32s(n, "waves")?,
        v: r.f32s(n, "wave velocities")?,
        a: r.f32s(n, "amplitudes")?,
        c: r.f32s(n, "curvature")?,
        mask: r.f32s(n, "mask")?,
        id: r.u64s(n, "ids")?,
        // Older checkpoints have no levels: the resumed frame sets them.
        level: if version >= 3 {
            r.f32s(n, "band levels")?
        } else {
            vec![f32::NAN; n]
        },
    };
    let mut sorted_ids = points.id.clone();
    sorted_ids.sort_unstable();
    if sorted_ids.windows(2).any(|w| w[0] == w[1])
        || sorted_ids.last().is_some_and(|&m| m >= next_id)
    {
        return Err(corrupt("duplicate or out-of-range point ids"));
    }
    let prev = match r.u8("previous frame")? {
        0 => None,
        1 => {
            let m = r.count(12, "previous frame")?;
            let positions = r.v3s(m, "previous positions")?;
            let velocities = match r.u8("previous velocities")? {
                0 => None,
                1 => Some(r.v3s(m, "previous velocities")?),
                _ => return Err(corrupt("previous velocities flag")),
            };
            let ids = match r.u8("previous ids")? {
                0 => None,
                1 => Some(
                    r.u64s(m, "previous ids")?
                        .into_iter()
                        .map(|v| v as i64)
                        .collect(),
                ),
                _ => return Err(corrupt("previous ids flag")),
            };
            let (count, index) = if version == 1 {
                (m, (0..m as u32).collect())
            } else {
                let count = r.u64("previous frame count")?;
                let index = r.u32s(m, "previous indices")?;
                if count > u32::MAX as u64
                    || index.windows(2).any(|w| w[0] >= w[1])
                    || index.last().is_some_and(|&k| k as u64 >= count)
                {
                    return Err(corrupt("previous indices"));
                }
                (count as usize, index)
            };
            Some(PrevFrame {
                count,
                index,
                positions,
                velocities,
                ids,
            })
        }
        _ => return Err(corrupt("previous frame flag")),
    };
    if r.0.remaining() != 0 {
        return Err(corrupt("trailing bytes"));
    }
    Ok((
        State {
            frames_done,
            time,
            next_id,
            points,
            prev,
        },
        params,
    ))
}

/// Writes a checkpoint atomically (temporary file, then rename).
pub fn save(path: &Path, state: &State, params: &Params) -> Result<()> {
    let bytes = to_bytes(state, params);
    crate::io::atomic::write_atomic(path, |w| {
        use std::io::Write;
        w.write_all(&bytes)
            .map_err(|e| crate::io::IoError::os(path, "write the checkpoint", e))
    })
    .map_err(|e: crate::io::IoError| {
        UpresError::State(format!("cannot write {}: {e}", path.display()))
    })
}

/// Reads a checkpoint.
pub fn load(path: &Path) -> Result<(State, Params)> {
    let b = std::fs::read(path).map_err(|e| UpresError::Io {
        context: format!("cannot read checkpoint {}", path.display()),
        source: e,
    })?;
    from_bytes(&b).map_err(|e| match e {
        UpresError::State(m) => UpresError::State(format!("{}: {m}", path.display())),
        other => other,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::CoarseFrame;

    fn state_with_prev() -> (State, Params) {
        let mut frame =
            CoarseFrame::from_positions((0..10).map(|i| Vec3::new(i as f32, 0.5, -1.0)).collect());
        frame.ids = Some((100..110).collect());
        let mut points = SurfacePoints::default();
        points.push(
            Vec3::new(1.0, 2.0, 3.0),
            Vec3::y(),
            (0.1, 0.2, 0.3),
            1.0,
            7,
            0.5,
        );
        let state = State {
            frames_done: 3,
            time: 0.125,
            next_id: 8,
            points,
            prev: Some(PrevFrame::whole(&frame)),
        };
        (state, Params::with_lambda_c(1.0))
    }

    #[test]
    fn older_checkpoints_still_load() {
        let (state, params) = state_with_prev();
        assert_eq!(from_bytes(&to_bytes(&state, &params)).unwrap().0, state);
        // Versions 1 and 2 have no band levels (the resumed frame sets them: NaN until then);
        // version 1 has no frame count and indices (the whole previous frame was kept).
        for version in [1, 2] {
            let (mut back, _) = from_bytes(&encode(&state, &params, version)).unwrap();
            assert!(
                back.points.level.iter().all(|l| l.is_nan()),
                "version {version}"
            );
            back.points.level = state.points.level.clone();
            assert_eq!(back, state, "version {version}");
        }
    }

    #[test]
    fn inconsistent_indices_are_refused() {
        let (mut state, params) = state_with_prev();
        let prev = state.prev.as_mut().unwrap();
        prev.index.swap(2, 3);
        assert!(from_bytes(&to_bytes(&state, &params)).is_err());
        let prev = state.prev.as_mut().unwrap();
        prev.index.swap(2, 3);
        prev.count = 5;
        assert!(from_bytes(&to_bytes(&state, &params)).is_err());
    }
}
