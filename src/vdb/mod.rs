//! The OpenVDB bridge of the `upres` program (feature `vdb`).
//!
//! - [`ffi`]: bindgen bindings of the C++ shim (`ffi/upres_vdb.h`).
//! - [`shim`]: safe wrappers (RAII handles, Rust errors).
//! - [`worker`]: reads of untrusted files in a child process with limits, validated.
//! - [`mesh`]: OBJ / PLY writers for meshes.
//! - [`readers`]: the reader processes alive now, which a stop kills.
//! - this module: the frame-level operations the command line uses (VDB points in and out,
//!   level sets and meshes out, colliders in), all outputs atomic.
//!
//! This code lives in the binary only: the library (and libupres.so) never links OpenVDB.

pub(crate) mod child;
pub(crate) mod decode;
pub(crate) mod ffi;
pub(crate) mod mesh;
pub(crate) mod readers;
pub(crate) mod shim;
pub(crate) mod supervise;
pub(crate) mod wire;
pub(crate) mod worker;

#[cfg(test)]
mod tests;

use shim::{AttrData, LevelSet, PointsOut, PosCodec, VdbError};
use std::path::Path;
use std::sync::Arc;
use upres::io::atomic::write_atomic;
use upres::io::IoError;
use upres::obstacles::{GridSdf, Sdf};
use upres::{CoarseFrame, SurfaceFrame};
use worker::ReadError;

/// True when `path` names a `.vdb` file (case-insensitive extension).
pub(crate) fn is_vdb(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("vdb"))
}

/// An error of writing a VDB output.
#[derive(Debug)]
pub(crate) enum WriteError {
    /// Creating / moving the file failed.
    Io(IoError),
    /// OpenVDB refused the data or could not write.
    Vdb(VdbError),
}

impl std::fmt::Display for WriteError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            WriteError::Io(e) => write!(f, "{e}"),
            WriteError::Vdb(e) => write!(f, "{e}"),
        }
    }
}

impl From<IoError> for WriteError {
    fn from(e: IoError) -> Self {
        WriteError::Io(e)
    }
}

/// Writes a VDB file atomically: OpenVDB writes (by path) the temporary file that
/// [`write_atomic`] created, which is then synced and renamed over `path`.
pub(crate) fn write_vdb_atomic<F>(path: &Path, write: F) -> Result<(), WriteError>
where
    F: FnOnce(&Path) -> Result<(), VdbError>,
{
    write_atomic(path, |w: &mut std::io::BufWriter<std::fs::File>| {
        use std::os::unix::io::AsRawFd;
        // OpenVDB's io::File takes a path: give it the temporary file through its descriptor
        // (it truncates and rewrites the same inode).
        let fd_path = format!("/proc/self/fd/{}", w.get_ref().as_raw_fd());
        write(Path::new(&fd_path)).map_err(|e| {
            WriteError::Vdb(VdbError::new(
                e.status,
                format!("{}: cannot write VDB file: {}", path.display(), e.message),
            ))
        })?;
        set_content_uuid(w.get_ref(), Path::new(&fd_path))
            .map_err(|e| WriteError::Io(IoError::os(path, "set the VDB file's UUID", e)))
    })
}

/// Where OpenVDB's file header keeps the archive UUID: after the magic (8 bytes), the file
/// format version and the library's major and minor versions (4 bytes each) and the
/// has-grid-offsets flag (1 byte), as 36 ASCII characters.
const UUID_AT: usize = 21;
const UUID_LEN: usize = 36;

/// Replaces the random UUID OpenVDB writes into every file with one derived from the file's
/// other bytes, so that the same grids always give the same file (a resumed or re-run frame is
/// bit-identical to the first run's). It stays a valid UUID (version 8, RFC 9562) and keeps
/// its meaning for OpenVDB: files with equal UUIDs hold the same data.
fn set_content_uuid(file: &std::fs::File, fd_path: &Path) -> std::io::Result<()> {
    use std::io::Read;
    use std::os::unix::fs::FileExt;
    let mut r = std::fs::File::open(fd_path)?;
    let mut head = [0u8; UUID_AT + UUID_LEN];
    r.read_exact(&mut head)?;
    let magic = i64::from_le_bytes(head[..8].try_into().expect("8 bytes"));
    let ascii_uuid = head[UUID_AT..]
        .iter()
        .all(|b| b.is_ascii_hexdigit() || *b == b'-');
    if magic != 0x5644_4220 || !ascii_uuid {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            "not the header of an OpenVDB file with a UUID",
        ));
    }
    let mut h = ContentHash::new();
    h.update(&head[..UUID_AT]);
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = r.read(&mut buf)?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    file.write_all_at(format_uuid(h.finish()).as_bytes(), UUID_AT as u64)
}

/// A 128-bit hash of a byte stream: two 64-bit multiply-rotate lanes over little-endian
/// words, each finished with the SplitMix64 finalizer. Stable across builds and platforms;
/// it tells contents apart, it is not cryptographic.
struct ContentHash {
    lanes: [u64; 2],
    pending: Vec<u8>,
    len: u64,
}

impl ContentHash {
    const MUL: [u64; 2] = [0x9e37_79b9_7f4a_7c15, 0xc2b2_ae3d_27d4_eb4f];

    fn new() -> ContentHash {
        ContentHash {
            lanes: [0x243f_6a88_85a3_08d3, 0x1319_8a2e_0370_7344],
            pending: Vec::with_capacity(8),
            len: 0,
        }
    }

    fn word(&mut self, w: u64) {
        for (lane, m) in self.lanes.iter_mut().zip(Self::MUL) {
            *lane = (*lane ^ w).wrapping_mul(m).rotate_left(29);
        }
    }

    fn update(&mut self, mut data: &[u8]) {
        self.len += data.len() as u64;
        if !self.pending.is_empty() {
            let take = (8 - self.pending.len()).min(data.len());
            self.pending.extend_from_slice(&data[..take]);
            data = &data[take..];
            if self.pending.len() < 8 {
                return;
            }
            let w = u64::from_le_bytes(self.pending[..].try_into().expect("8 bytes"));
            self.pending.clear();
            self.word(w);
        }
        let mut words = data.chunks_exact(8);
        for c in &mut words {
            self.word(u64::from_le_bytes(c.try_into().expect("8 bytes")));
        }
        self.pending.extend_from_slice(words.remainder());
    }

    fn finish(mut self) -> u128 {
        let mut tail = [0u8; 8];
        tail[..self.pending.len()].copy_from_slice(&self.pending);
        let (tail, len) = (u64::from_le_bytes(tail), self.len);
        self.word(tail);
        self.word(len);
        let mix = |mut z: u64| {
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            z ^ (z >> 31)
        };
        ((mix(self.lanes[0]) as u128) << 64) | mix(self.lanes[1] ^ self.lanes[0]) as u128
    }
}

/// `h` as a version-8 UUID string (8-4-4-4-12 lowercase hex digits).
fn format_uuid(h: u128) -> String {
    let v = (h & !(0xf << 76) & !(0x3 << 62)) | (0x8 << 76) | (0x2 << 62);
    let x = format!("{v:032x}");
    format!(
        "{}-{}-{}-{}-{}",
        &x[..8],
        &x[8..12],
        &x[12..16],
        &x[16..20],
        &x[20..]
    )
}

/// Grid metadata written with every upres output.
pub(crate) fn standard_meta(frame: Option<i64>) -> Vec<(String, String)> {
    let mut m = vec![(
        "creator".to_string(),
        format!("upres {}", env!("CARGO_PKG_VERSION")),
    )];
    if let Some(f) = frame {
        m.push(("upres_frame".to_string(), f.to_string()));
    }
    m
}

/// Writes an up-resed surface as a PointDataGrid `points` (Houdini's convention): `P`
/// (displaced, fxpt16), `rest`, `N`, `wave`, `curvature`, `amp`, `id` (int64), about 8 points
/// per voxel, Blosc-compressed. Returns the voxel size used.
pub(crate) fn write_surface_points(
    path: &Path,
    s: &SurfaceFrame,
    meta: Vec<(String, String)>,
) -> Result<f64, WriteError> {
    let ids = ids_i64(path, &s.ids)?;
    let mut voxel = 0.0;
    write_vdb_atomic(path, |tmp| {
        voxel = shim::write_points(
            tmp,
            &PointsOut {
                grid_name: "points",
                positions: &s.positions,
                codec: PosCodec::Fxpt16,
                voxel_size: None,
                points_per_voxel: 8,
                translation: [0.0; 3],
                attrs: vec![
                    ("rest", AttrData::Vec3(&s.rest)),
                    ("N", AttrData::Vec3(&s.normals)),
                    ("wave", AttrData::F32(&s.wave)),
                    ("curvature", AttrData::F32(&s.curvature)),
                    ("amp", AttrData::F32(&s.amp)),
                    ("id", AttrData::I64(&ids)),
                ],
                meta,
            },
        )?;
        Ok(())
    })?;
    Ok(voxel)
}

fn ids_i64(path: &Path, ids: &[u64]) -> Result<Vec<i64>, WriteError> {
    ids.iter()
        .map(|&i| {
            i64::try_from(i).map_err(|_| {
                WriteError::Io(IoError::data(
                    path,
                    format!("id {i} does not fit the int64 'id' attribute"),
                ))
            })
        })
        .collect()
}

/// Writes coarse particles as a PointDataGrid `points`: `P` (fxpt16), `v` when present, `id`
/// (int64) when present, plus the mask as float `mask`.
pub(crate) fn write_coarse_points(
    path: &Path,
    c: &CoarseFrame,
    meta: Vec<(String, String)>,
) -> Result<f64, WriteError> {
    let mut attrs = Vec::new();
    if let Some(v) = &c.velocities {
        attrs.push(("v", AttrData::Vec3(v)));
    }
    if let Some(id) = &c.ids {
        attrs.push(("id", AttrData::I64(id)));
    }
    if let Some(m) = &c.mask {
        attrs.push(("mask", AttrData::F32(m)));
    }
    let mut voxel = 0.0;
    write_vdb_atomic(path, |tmp| {
        voxel = shim::write_points(
            tmp,
            &PointsOut {
                grid_name: "points",
                positions: &c.positions,
                codec: PosCodec::Fxpt16,
                voxel_size: None,
                points_per_voxel: 8,
                translation: [0.0; 3],
                attrs,
                meta,
            },
        )?;
        Ok(())
    })?;
    Ok(voxel)
}

/// Mantaflow time units per second of animation in Blender (its frame length is
/// 0.1 · 25/fps · time scale units), at time scale 1.
pub(crate) const BLENDER_TIME_UNITS_PER_SECOND: f64 = 2.5;

/// Reads coarse particles (`P`, `v`, `id`, and the float attribute `mask_attr` when given)
/// from a point grid of a VDB file, in a child process, validated.
///
/// A Blender liquid cache (grid `particles`, no `v`) has its velocities in
/// [`wire::BLENDER_VELOCITY`], in mantaflow's units: grid cells per mantaflow time unit.
/// They are converted to world units per second of animation, `v · voxel · 2.5` (for a bake
/// with Blender's Time Scale s, multiply by s: `upres run --velocity-scale s`), so that
/// `v/fps` is the motion over one frame. Blender stores no ids. Attributes of unknown types
/// are skipped with one warning per grid layout.
pub(crate) fn read_coarse_points(
    path: &Path,
    grid: Option<&str>,
    mask_attr: Option<&str>,
) -> Result<CoarseFrame, ReadError> {
    let floats: Vec<&str> = mask_attr.into_iter().collect();
    let d = worker::read_points(path, grid, &floats, &[], &[])?;
    warn_skipped(path, &d.grid, &d.skipped);
    let mask = d.floats.into_iter().next().map(|(_, v)| v);
    let mut velocities = d.velocities;
    if d.velocity_attr.as_deref() == Some(wire::BLENDER_VELOCITY) {
        let k = (d.voxel_size * BLENDER_TIME_UNITS_PER_SECOND) as f32;
        for v in velocities.iter_mut().flatten() {
            *v *= k;
        }
    }
    Ok(CoarseFrame {
        positions: d.positions,
        velocities,
        ids: d.ids,
        mask,
    })
}

/// Warns once per run and grid layout about attributes read past.
fn warn_skipped(path: &Path, grid: &str, skipped: &[shim::AttrInfo]) {
    use std::collections::HashSet;
    use std::sync::Mutex;
    static SEEN: Mutex<Option<HashSet<String>>> = Mutex::new(None);
    if skipped.is_empty() {
        return;
    }
    let list = skipped
        .iter()
        .map(|a| a.label())
        .collect::<Vec<_>>()
        .join(", ");
    let key = format!("{grid}: {list}");
    let mut seen = SEEN.lock().unwrap_or_else(|e| e.into_inner());
    if seen.get_or_insert_with(HashSet::new).insert(key) {
        log::warn!(
            "{}: grid '{grid}': skipped attributes of a type or codec OpenVDB does not know: \
             {list} (the rest of the grid was read)",
            path.display()
        );
    }
}

/// Reads surface points from a VDB point grid: `P` and `N` required; `rest` (default: `P`),
/// `wave`, `curvature`, `amp` (default 0) and `id` (default: the point index) when present —
/// the layout [`write_surface_points`] writes.
pub(crate) fn read_surface_points(
    path: &Path,
    grid: Option<&str>,
) -> Result<SurfaceFrame, ReadError> {
    let d = worker::read_points(
        path,
        grid,
        &["wave", "curvature", "amp"],
        &["N", "rest"],
        &["wave", "curvature", "amp", "rest"],
    )?;
    warn_skipped(path, &d.grid, &d.skipped);
    let n = d.positions.len();
    let take_f = |name: &str| {
        d.floats
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.clone())
    };
    let take_v = |name: &str| {
        d.vec3s
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.clone())
    };
    let normals = take_v("N").ok_or_else(|| {
        ReadError::Corrupt(format!("{}: no normals in the reply", path.display()))
    })?;
    let ids = match &d.ids {
        Some(ids) => ids
            .iter()
            .map(|&i| {
                u64::try_from(i).map_err(|_| {
                    ReadError::Unusable(format!(
                        "VDB file {}: grid '{}': negative id {i}",
                        path.display(),
                        d.grid
                    ))
                })
            })
            .collect::<Result<Vec<_>, _>>()?,
        None => (0..n as u64).collect(),
    };
    Ok(SurfaceFrame {
        rest: take_v("rest").unwrap_or_else(|| d.positions.clone()),
        normals,
        wave: take_f("wave").unwrap_or_else(|| vec![0.0; n]),
        curvature: take_f("curvature").unwrap_or_else(|| vec![0.0; n]),
        amp: take_f("amp").unwrap_or_else(|| vec![0.0; n]),
        ids,
        positions: d.positions,
    })
}

/// Samples of padding around a collider's active voxels.
pub(crate) const COLLIDER_PAD: u32 = 2;

/// Reads a collider: a FloatGrid level set (inside negative = inside the solid), copied into a
/// dense [`GridSdf`] (trilinear sampling) so the engine stays OpenVDB-free. The engine and the
/// level set ask a solid's distance up to `reach` (world units) from it, farther than a usual
/// narrow band (3 voxels) holds: OpenVDB's fast sweeping first widens the band to `reach`.
pub(crate) fn read_collider(
    path: &Path,
    grid: Option<&str>,
    reach: f32,
) -> Result<Arc<dyn Sdf>, ReadError> {
    let d = worker::read_collider(
        path,
        grid,
        COLLIDER_PAD,
        reach as f64,
        worker::MAX_COLLIDER_VOXELS,
    )?;
    log::debug!(
        "collider {} grid '{}': {}x{}x{} samples, voxel {}",
        path.display(),
        d.grid,
        d.dims[0],
        d.dims[1],
        d.dims[2],
        d.voxel_size
    );
    let g = GridSdf::new(d.origin, d.voxel_size, d.dims, d.values).map_err(|m| {
        ReadError::Corrupt(format!(
            "corrupt or unreadable VDB file {}: grid '{}': {m}",
            path.display(),
            d.grid
        ))
    })?;
    Ok(Arc::new(g))
}

/// Writes level sets (grids named by their names, e.g. `surface` and `coarse`) atomically.
pub(crate) fn write_levelsets(
    path: &Path,
    grids: &[&LevelSet],
    meta: &[(String, String)],
) -> Result<(), WriteError> {
    write_vdb_atomic(path, |tmp| shim::write_levelsets(tmp, grids, meta))
}
