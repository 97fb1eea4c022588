//! The worker's reply format and the names both sides of it agree on.
//!
//! Reply format (little endian): `b"UPVW"`, u32 version, then records `[u8; 4] tag`,
//! `u64 length`, `length` bytes, ending with the record `END!` of length 0 and nothing after it.
//! On failure the child prints one line `upres-worker-error: STATUS: message` on stderr and
//! exits with code 65.

use std::io::Write;
use upres::Vec3;

/// The particle velocity attribute of Blender's liquid caches (mantaflow's `pVel`), read
/// when a grid has no `v`; in mantaflow's units (see [`crate::vdb::read_coarse_points`]).
pub(crate) const BLENDER_VELOCITY: &str = "particles_velocity";

pub(super) const MAGIC: &[u8; 4] = b"UPVW";
pub(super) const VERSION: u32 = 1;
pub(super) const ERROR_PREFIX: &str = "upres-worker-error: ";

/// A parsed reply: records in order.
pub(crate) struct Reply {
    records: Vec<([u8; 4], Vec<u8>)>,
}

impl Reply {
    pub(super) fn get(&self, tag: &[u8; 4]) -> Option<&[u8]> {
        self.records
            .iter()
            .find(|(t, _)| t == tag)
            .map(|(_, b)| b.as_slice())
    }

    pub(super) fn all<'a>(&'a self, tag: &'a [u8; 4]) -> impl Iterator<Item = &'a [u8]> + 'a {
        self.records
            .iter()
            .filter(move |(t, _)| t == tag)
            .map(|(_, b)| b.as_slice())
    }
}

/// Parses a reply; any inconsistency is an error.
pub(crate) fn parse_reply(buf: &[u8]) -> Result<Reply, String> {
    if buf.len() < 8 || &buf[..4] != MAGIC {
        return Err(format!(
            "the reader's reply is not in the expected format ({} bytes)",
            buf.len()
        ));
    }
    let version = u32::from_le_bytes(buf[4..8].try_into().expect("4 bytes"));
    if version != VERSION {
        return Err(format!("reply version {version}, expected {VERSION}"));
    }
    let mut records = Vec::new();
    let mut at = 8usize;
    loop {
        if buf.len() - at < 12 {
            return Err("the reader's reply is truncated".into());
        }
        let tag: [u8; 4] = buf[at..at + 4].try_into().expect("4 bytes");
        let len = u64::from_le_bytes(buf[at + 4..at + 12].try_into().expect("8 bytes"));
        at += 12;
        if len > (buf.len() - at) as u64 {
            return Err(format!(
                "a record of the reader's reply claims {len} bytes, {} are left",
                buf.len() - at
            ));
        }
        let len = len as usize;
        if &tag == b"END!" {
            if len != 0 || at != buf.len() {
                return Err("data after the end of the reader's reply".into());
            }
            return Ok(Reply { records });
        }
        records.push((tag, buf[at..at + len].to_vec()));
        at += len;
    }
}

// ---------------------------------------------------------------------------------------------
// Child side

pub(super) struct Out<W: Write> {
    pub(super) w: W,
}

impl<W: Write> Out<W> {
    pub(super) fn record(&mut self, tag: &[u8; 4], data: &[u8]) -> std::io::Result<()> {
        self.w.write_all(tag)?;
        self.w.write_all(&(data.len() as u64).to_le_bytes())?;
        self.w.write_all(data)
    }
}

pub(super) fn bytes_f32(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

pub(super) fn bytes_vec3(v: &[Vec3]) -> Vec<u8> {
    v.iter()
        .flat_map(|x| [x.x, x.y, x.z])
        .flat_map(|x| x.to_le_bytes())
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Typed results

pub(super) fn floats(b: &[u8]) -> Vec<f32> {
    b.chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
        .collect()
}

pub(super) fn vec3s(b: &[u8]) -> Vec<Vec3> {
    b.chunks_exact(12)
        .map(|c| {
            let f = |k: usize| f32::from_le_bytes(c[k..k + 4].try_into().expect("4 bytes"));
            Vec3::new(f(0), f(4), f(8))
        })
        .collect()
}

pub(super) fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

pub(super) fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

pub(super) fn f64_at(b: &[u8], at: usize) -> Option<f64> {
    Some(f64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

/// A reply made of `records` (with the magic and version, no end record unless listed).
#[cfg(test)]
pub(crate) fn reply(records: &[(&[u8; 4], &[u8])]) -> Vec<u8> {
    let mut v = MAGIC.to_vec();
    v.extend_from_slice(&VERSION.to_le_bytes());
    for (t, d) in records {
        v.extend_from_slice(*t);
        v.extend_from_slice(&(d.len() as u64).to_le_bytes());
        v.extend_from_slice(d);
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replies_are_length_checked() {
        let good = reply(&[(b"NAME", b"points"), (b"END!", b"")]);
        assert!(parse_reply(&good).is_ok());
        assert!(parse_reply(&good[..good.len() - 1]).is_err());
        let mut trailing = good.clone();
        trailing.push(0);
        assert!(parse_reply(&trailing).is_err());
        let mut bogus = reply(&[(b"NAME", b"points")]);
        bogus[12..20].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(parse_reply(&bogus).is_err());
        assert!(parse_reply(b"junk").is_err());
    }
}
