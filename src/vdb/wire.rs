//! The worker's reply format and the names both sides of it agree on.
//!
//! Reply format (little endian): `b"UPVW"`, u32 version, then records `[u8; 4] tag`,
//! `u64 length`, `length` bytes, ending with the record `END!` of length 0 and nothing after it.
//! On failure the child prints one line `upres-worker-error: STATUS: message` on stderr and
//! exits with code 65.

use std::io::Write;
use upres::io::bytes::ByteReader;
#[cfg(test)]
use upres::io::bytes::PutLe;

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
    let mut r = ByteReader::new(buf);
    let (Some(magic), Some(version)) = (r.take(4), r.u32()) else {
        return Err(not_a_reply(buf));
    };
    if magic != MAGIC {
        return Err(not_a_reply(buf));
    }
    if version != VERSION {
        return Err(format!("reply version {version}, expected {VERSION}"));
    }
    let mut records = Vec::new();
    loop {
        let (Some(tag), Some(len)) = (r.array::<4>(), r.u64()) else {
            return Err("the reader's reply is truncated".into());
        };
        let Some(data) = usize::try_from(len).ok().and_then(|n| r.take(n)) else {
            return Err(format!(
                "a record of the reader's reply claims {len} bytes, {} are left",
                r.remaining()
            ));
        };
        if &tag == b"END!" {
            if !data.is_empty() || r.remaining() != 0 {
                return Err("data after the end of the reader's reply".into());
            }
            return Ok(Reply { records });
        }
        records.push((tag, data.to_vec()));
    }
}

fn not_a_reply(buf: &[u8]) -> String {
    format!(
        "the reader's reply is not in the expected format ({} bytes)",
        buf.len()
    )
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

/// A reply made of `records` (with the magic and version, no end record unless listed).
#[cfg(test)]
pub(crate) fn reply(records: &[(&[u8; 4], &[u8])]) -> Vec<u8> {
    let mut v = MAGIC.to_vec();
    v.put_u32(VERSION);
    for (t, d) in records {
        v.extend_from_slice(*t);
        v.put_u64(d.len() as u64);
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
