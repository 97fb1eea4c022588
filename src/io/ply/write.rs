//! Writing PLY frames: binary little-endian, atomically.

use super::header::{vertex_header, Scalar};
use crate::frame::{CoarseFrame, SurfaceFrame};
use crate::io::atomic::write_atomic;
use crate::io::bytes::PutLe;
use crate::io::IoError;
use std::io::Write;
use std::path::Path;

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

    let float = Scalar::F32;
    let props = [
        ("x", float),
        ("y", float),
        ("z", float),
        ("rx", float),
        ("ry", float),
        ("rz", float),
        ("nx", float),
        ("ny", float),
        ("nz", float),
        ("wave", float),
        ("curvature", float),
        ("amp", float),
        ("id", Scalar::U32),
    ];
    let header = vertex_header("upres surface frame", n, &props);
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
/// ids are present and `mask` (`float`) if a mask is present — the layout `read_coarse_ply`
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

    let mut props = vec![("x", Scalar::F32), ("y", Scalar::F32), ("z", Scalar::F32)];
    if c.velocities.is_some() {
        props.push(("vx", Scalar::F32));
        props.push(("vy", Scalar::F32));
        props.push(("vz", Scalar::F32));
    }
    if ids.is_some() {
        props.push(("id", Scalar::I32));
    }
    if c.mask.is_some() {
        props.push(("mask", Scalar::F32));
    }
    let header = vertex_header("upres coarse particles", n, &props);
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
