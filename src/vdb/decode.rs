//! The parent's decoding of the worker's replies into validated points and dense level sets.

use super::shim;
use super::wire::{Reply, BLENDER_VELOCITY};
use std::collections::HashSet;
use upres::io::bytes::{f32s as floats, f64_at, i64s, u32_at, u64_at, vec3s};
use upres::Vec3;

/// A point grid as read by the worker, validated.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct PointsData {
    /// Name of the grid read.
    pub(crate) grid: String,
    /// World positions (finite).
    pub(crate) positions: Vec<Vec3>,
    /// `v` when the grid has it, else Blender's [`BLENDER_VELOCITY`] (finite), as stored.
    pub(crate) velocities: Option<Vec<Vec3>>,
    /// The attribute the velocities were read from.
    pub(crate) velocity_attr: Option<String>,
    /// Voxel size of the point grid's transform.
    pub(crate) voxel_size: f64,
    /// Attributes of a type or codec OpenVDB does not know, read past.
    pub(crate) skipped: Vec<shim::AttrInfo>,
    /// `id` when the grid has it (unique).
    pub(crate) ids: Option<Vec<i64>>,
    /// The requested float attributes (finite).
    pub(crate) floats: Vec<(String, Vec<f32>)>,
    /// The requested vec3 attributes (finite).
    pub(crate) vec3s: Vec<(String, Vec<Vec3>)>,
}

pub(super) fn decode_points(r: &Reply) -> Result<PointsData, String> {
    let grid =
        String::from_utf8_lossy(r.get(b"NAME").ok_or("no grid name in the reply")?).into_owned();
    let g = format!("grid '{grid}'");
    let n = u64_at(r.get(b"NPTS").ok_or("no point count in the reply")?, 0)
        .ok_or("bad point count record")?;
    let p = r.get(b"P   ").ok_or("no positions in the reply")?;
    if p.len() as u64 != n.saturating_mul(12) {
        return Err(format!(
            "{g}: {} bytes of positions for {n} points",
            p.len()
        ));
    }
    let n = n as usize;
    let positions = vec3s(p);
    if let Some(i) = positions
        .iter()
        .position(|x| !x.iter().all(|c| c.is_finite()))
    {
        return Err(format!(
            "{g}: point {i} has a non-finite position {:?}",
            positions[i].as_slice()
        ));
    }
    let velocities = match r.get(b"V   ") {
        None => None,
        Some(b) => {
            if b.len() != n * 12 {
                return Err(format!(
                    "{g}: {} bytes of velocities for {n} points",
                    b.len()
                ));
            }
            let v = vec3s(b);
            if let Some(i) = v.iter().position(|x| !x.iter().all(|c| c.is_finite())) {
                return Err(format!("{g}: point {i} has a non-finite velocity 'v'"));
            }
            Some(v)
        }
    };
    let ids = match r.get(b"ID  ") {
        None => None,
        Some(b) => {
            if b.len() != n * 8 {
                return Err(format!("{g}: {} bytes of ids for {n} points", b.len()));
            }
            let ids = i64s(b);
            let mut seen = HashSet::with_capacity(ids.len());
            if let Some(i) = ids.iter().position(|id| !seen.insert(*id)) {
                return Err(format!(
                    "{g}: duplicate id {} (point {i}): ids must be unique",
                    ids[i]
                ));
            }
            Some(ids)
        }
    };
    let mut floats_out = Vec::new();
    let mut vec3s_out = Vec::new();
    for a in r.all(b"ATTR") {
        let nl = u32_at(a, 0).ok_or("bad attribute record")? as usize;
        let name = a.get(4..4 + nl).ok_or("bad attribute record")?;
        let name = String::from_utf8_lossy(name).into_owned();
        let comps = u32_at(a, 4 + nl).ok_or("bad attribute record")?;
        let data = &a[8 + nl..];
        if !(comps == 1 || comps == 3) || data.len() != n * 4 * comps as usize {
            return Err(format!(
                "{g}: attribute '{name}': {} bytes for {n} points",
                data.len()
            ));
        }
        let f = floats(data);
        if let Some(i) = f.iter().position(|v| !v.is_finite()) {
            return Err(format!(
                "{g}: attribute '{name}' is not finite at point {}",
                i / comps as usize
            ));
        }
        if comps == 1 {
            floats_out.push((name, f));
        } else {
            vec3s_out.push((
                name,
                f.chunks_exact(3)
                    .map(|c| Vec3::new(c[0], c[1], c[2]))
                    .collect(),
            ));
        }
    }
    let velocity_attr = match (r.get(b"VATR"), &velocities) {
        (Some(a), Some(_)) => Some(String::from_utf8_lossy(a).into_owned()),
        (None, None) => None,
        _ => {
            return Err(format!(
                "{g}: velocities without their attribute name, or the reverse"
            ))
        }
    };
    let voxel_size = r.get(b"VOXL").and_then(|b| f64_at(b, 0)).unwrap_or(0.0);
    if velocity_attr.as_deref() == Some(BLENDER_VELOCITY)
        && !(voxel_size.is_finite() && voxel_size > 0.0)
    {
        return Err(format!("{g}: invalid voxel size {voxel_size}"));
    }
    let skipped = match r.get(b"SKIP") {
        None => Vec::new(),
        Some(j) => serde_json::from_slice(j)
            .map_err(|e| format!("{g}: bad list of skipped attributes: {e}"))?,
    };
    Ok(PointsData {
        grid,
        positions,
        velocities,
        velocity_attr,
        voxel_size,
        skipped,
        ids,
        floats: floats_out,
        vec3s: vec3s_out,
    })
}

/// A level set as a dense block (for colliders), validated.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct DenseLevelSet {
    /// Name of the grid read.
    pub(crate) grid: String,
    /// Voxel size.
    pub(crate) voxel_size: f32,
    /// World position of the first sample.
    pub(crate) origin: Vec3,
    /// Samples per axis.
    pub(crate) dims: [usize; 3],
    /// Values, x fastest (finite).
    pub(crate) values: Vec<f32>,
    /// Background of the grid.
    pub(crate) background: f32,
}

pub(super) fn decode_dense(r: &Reply) -> Result<DenseLevelSet, String> {
    let grid =
        String::from_utf8_lossy(r.get(b"NAME").ok_or("no grid name in the reply")?).into_owned();
    let h = r.get(b"DHDR").ok_or("no dense header in the reply")?;
    let bad = || "bad dense header".to_string();
    let voxel = f64_at(h, 0).ok_or_else(bad)?;
    let o = [
        f64_at(h, 8).ok_or_else(bad)?,
        f64_at(h, 16).ok_or_else(bad)?,
        f64_at(h, 24).ok_or_else(bad)?,
    ];
    let background = f32::from_bits(u32_at(h, 32).ok_or_else(bad)?);
    let dims = [
        u32_at(h, 36).ok_or_else(bad)? as usize,
        u32_at(h, 40).ok_or_else(bad)? as usize,
        u32_at(h, 44).ok_or_else(bad)? as usize,
    ];
    if !(voxel.is_finite() && voxel > 0.0) || o.iter().any(|v| !v.is_finite()) {
        return Err(format!("grid '{grid}': invalid transform"));
    }
    let d = r.get(b"DENS").ok_or("no dense values in the reply")?;
    let n = dims[0]
        .checked_mul(dims[1])
        .and_then(|v| v.checked_mul(dims[2]))
        .ok_or("dense dimensions overflow")?;
    if d.len() != n.saturating_mul(4) {
        return Err(format!(
            "grid '{grid}': {} bytes of values for {n} voxels",
            d.len()
        ));
    }
    let values = floats(d);
    if values.iter().any(|v| !v.is_finite()) {
        return Err(format!("grid '{grid}' has non-finite values"));
    }
    Ok(DenseLevelSet {
        grid,
        voxel_size: voxel as f32,
        origin: Vec3::new(o[0] as f32, o[1] as f32, o[2] as f32),
        dims,
        values,
        background,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vdb::wire::{parse_reply, reply};
    use upres::io::bytes::vec3_bytes as bytes_vec3;

    #[test]
    fn decoded_points_are_validated() {
        let p = bytes_vec3(&[Vec3::new(1.0, 2.0, 3.0), Vec3::new(0.0, 0.0, 0.0)]);
        let ids: Vec<u8> = [7i64, 7].iter().flat_map(|x| x.to_le_bytes()).collect();
        let two = 2u64.to_le_bytes();
        let r = parse_reply(&reply(&[
            (b"NAME", b"points"),
            (b"NPTS", &two),
            (b"P   ", &p),
            (b"ID  ", &ids),
            (b"END!", b""),
        ]))
        .unwrap();
        let e = decode_points(&r).unwrap_err();
        assert!(e.contains("duplicate id 7"), "{e}");
        let three = 3u64.to_le_bytes();
        let r = parse_reply(&reply(&[
            (b"NAME", b"points"),
            (b"NPTS", &three),
            (b"P   ", &p),
            (b"END!", b""),
        ]))
        .unwrap();
        assert!(decode_points(&r)
            .unwrap_err()
            .contains("bytes of positions"));
        let nan = bytes_vec3(&[Vec3::new(f32::NAN, 0.0, 0.0), Vec3::zeros()]);
        let r = parse_reply(&reply(&[
            (b"NAME", b"points"),
            (b"NPTS", &two),
            (b"P   ", &nan),
            (b"END!", b""),
        ]))
        .unwrap();
        assert!(decode_points(&r).unwrap_err().contains("non-finite"));
    }
}
