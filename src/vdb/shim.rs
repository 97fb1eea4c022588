//! Safe wrappers over the C shim: RAII handles, Rust errors, slices instead of pointers.
//!
//! Everything here runs OpenVDB in this process. Reading files that may be damaged must go
//! through the `worker` module (a child process) instead: OpenVDB 10 can corrupt its heap on some
//! damaged files.

use super::ffi;
use std::ffi::{CStr, CString};
use std::fmt;
use std::path::Path;
use std::ptr::NonNull;
use upres::levelset::NarrowBand;
use upres::Vec3;

/// Kind of a shim failure.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Status {
    /// Cannot open / read / write, or not a VDB file.
    Io,
    /// Missing grid or attribute.
    Key,
    /// Unsupported grid or attribute type / class.
    Type,
    /// Invalid argument or value.
    Value,
    /// Allocation failure (a bogus size in a damaged file).
    Memory,
    /// Damaged or inconsistent file content.
    Corrupt,
    /// Anything else.
    Other,
}

/// An error of the shim with OpenVDB's (or the shim's) message.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct VdbError {
    /// What kind of failure.
    pub(crate) status: Status,
    /// The message.
    pub(crate) message: String,
}

impl fmt::Display for VdbError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for VdbError {}

impl VdbError {
    /// An error raised on the Rust side of the bridge.
    pub(crate) fn new(status: Status, message: impl Into<String>) -> VdbError {
        VdbError {
            status,
            message: message.into(),
        }
    }
}

fn last_error() -> String {
    // SAFETY: uv_last_error returns a valid NUL-terminated thread-local string.
    unsafe { CStr::from_ptr(ffi::uv_last_error()) }
        .to_string_lossy()
        .into_owned()
}

fn check(s: ffi::UvStatus) -> Result<(), VdbError> {
    let status = match s {
        ffi::UvStatus::UV_OK => return Ok(()),
        ffi::UvStatus::UV_ERR_IO => Status::Io,
        ffi::UvStatus::UV_ERR_KEY => Status::Key,
        ffi::UvStatus::UV_ERR_TYPE => Status::Type,
        ffi::UvStatus::UV_ERR_VALUE => Status::Value,
        ffi::UvStatus::UV_ERR_MEMORY => Status::Memory,
        ffi::UvStatus::UV_ERR_CORRUPT => Status::Corrupt,
        _ => Status::Other,
    };
    let mut message = last_error();
    if message.is_empty() {
        message = format!("OpenVDB shim error {}", s.0);
    }
    Err(VdbError { status, message })
}

fn cstring(s: &str, what: &str) -> Result<CString, VdbError> {
    CString::new(s).map_err(|_| VdbError::new(Status::Value, format!("{what} contains a NUL byte")))
}

fn cpath(p: &Path) -> Result<CString, VdbError> {
    use std::os::unix::ffi::OsStrExt;
    CString::new(p.as_os_str().as_bytes()).map_err(|_| {
        VdbError::new(
            Status::Value,
            format!("{}: path contains a NUL byte", p.display()),
        )
    })
}

fn opt_cstring(s: Option<&str>, what: &str) -> Result<Option<CString>, VdbError> {
    s.map(|s| cstring(s, what)).transpose()
}

fn ptr_or_null(c: &Option<CString>) -> *const std::os::raw::c_char {
    c.as_ref().map_or(std::ptr::null(), |c| c.as_ptr())
}

fn str_of(p: *const std::os::raw::c_char) -> String {
    if p.is_null() {
        return String::new();
    }
    // SAFETY: the shim hands out NUL-terminated strings that live as long as their handle.
    unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
}

/// Flat f32 view of positions (nalgebra's Vector3<f32> is three contiguous f32).
fn flat(v: &[Vec3]) -> &[f32] {
    const _: () = assert!(std::mem::size_of::<Vec3>() == 12);
    // SAFETY: Vector3<f32> is repr(C) storage of [f32; 3] without padding (checked above).
    unsafe { std::slice::from_raw_parts(v.as_ptr() as *const f32, v.len() * 3) }
}

fn to_vec3(v: Vec<f32>) -> Vec<Vec3> {
    v.chunks_exact(3)
        .map(|c| Vec3::new(c[0], c[1], c[2]))
        .collect()
}

/// The OpenVDB version the program was built against, e.g. "10.0.1 (ABI 10)".
pub(crate) fn openvdb_version() -> String {
    // SAFETY: returns a static NUL-terminated string.
    str_of(unsafe { ffi::uv_openvdb_version() })
}

// ---------------------------------------------------------------------------------------------
// Points

/// Value kinds of point attributes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub(crate) enum AttrKind {
    /// Absent.
    None,
    /// float (or double).
    Float,
    /// vec3s (or vec3d).
    Vec3,
    /// int32.
    Int32,
    /// int64.
    Int64,
    /// Anything this bridge cannot read.
    Other,
    /// A type or codec OpenVDB does not know (not registered): read past, values unknown.
    Skipped,
}

impl AttrKind {
    fn from_ffi(k: ffi::UvAttrKind) -> AttrKind {
        match k {
            ffi::UvAttrKind::UV_ATTR_NONE => AttrKind::None,
            ffi::UvAttrKind::UV_ATTR_FLOAT => AttrKind::Float,
            ffi::UvAttrKind::UV_ATTR_VEC3F => AttrKind::Vec3,
            ffi::UvAttrKind::UV_ATTR_INT32 => AttrKind::Int32,
            ffi::UvAttrKind::UV_ATTR_INT64 => AttrKind::Int64,
            ffi::UvAttrKind::UV_ATTR_SKIPPED => AttrKind::Skipped,
            _ => AttrKind::Other,
        }
    }
}

/// A PointDataGrid read from a file.
pub(crate) struct Points(NonNull<ffi::UvPoints>);

impl Drop for Points {
    fn drop(&mut self) {
        // SAFETY: the handle is owned and freed once.
        unsafe { ffi::uv_points_free(self.0.as_ptr()) }
    }
}

impl Points {
    /// Reads the point grid `grid` (default: the first PointDataGrid) of `path`.
    pub(crate) fn read(path: &Path, grid: Option<&str>) -> Result<Points, VdbError> {
        let p = cpath(path)?;
        let g = opt_cstring(grid, "grid name")?;
        let mut out = std::ptr::null_mut();
        // SAFETY: valid C strings and an out pointer.
        check(unsafe { ffi::uv_points_read(p.as_ptr(), ptr_or_null(&g), &mut out) })?;
        NonNull::new(out)
            .map(Points)
            .ok_or_else(|| VdbError::new(Status::Other, "null handle"))
    }

    /// The grid's name.
    pub(crate) fn grid_name(&self) -> String {
        // SAFETY: live handle.
        str_of(unsafe { ffi::uv_points_grid_name(self.0.as_ptr()) })
    }

    /// Number of points.
    pub(crate) fn len(&self) -> usize {
        // SAFETY: live handle.
        unsafe { ffi::uv_points_count(self.0.as_ptr()) as usize }
    }

    /// Kind and value type name of an attribute.
    pub(crate) fn attr_kind(&self, name: &str) -> (AttrKind, String) {
        let Ok(c) = CString::new(name) else {
            return (AttrKind::None, String::new());
        };
        let mut t = std::ptr::null();
        // SAFETY: live handle, valid C string, out pointer.
        let k = unsafe { ffi::uv_points_attr_kind(self.0.as_ptr(), c.as_ptr(), &mut t) };
        (AttrKind::from_ffi(k), str_of(t))
    }

    /// Voxel size of the grid's transform (x axis).
    pub(crate) fn voxel_size(&self) -> f64 {
        // SAFETY: live handle.
        unsafe { ffi::uv_points_voxel_size(self.0.as_ptr()) }
    }

    /// The grid's attributes, in the descriptor's order.
    pub(crate) fn attributes(&self) -> Result<Vec<AttrInfo>, VdbError> {
        // SAFETY: live handle.
        let n = unsafe { ffi::uv_points_attr_count(self.0.as_ptr()) };
        (0..n)
            .map(|i| {
                let mut ai = ffi::UvAttrInfo::default();
                // SAFETY: live handle, index in range, out struct; the strings live as long
                // as the handle and are copied at once.
                check(unsafe { ffi::uv_points_attr_info(self.0.as_ptr(), i, &mut ai) })?;
                Ok(AttrInfo::from_ffi(&ai))
            })
            .collect()
    }

    /// World positions.
    pub(crate) fn positions(&self) -> Result<Vec<Vec3>, VdbError> {
        let n = self.len();
        let mut v = vec![0f32; 3 * n];
        // SAFETY: the buffer holds 3n floats.
        check(unsafe { ffi::uv_points_positions(self.0.as_ptr(), v.as_mut_ptr(), n as u64) })?;
        Ok(to_vec3(v))
    }

    /// A float attribute.
    pub(crate) fn attr_f32(&self, name: &str) -> Result<Vec<f32>, VdbError> {
        let n = self.len();
        let c = cstring(name, "attribute name")?;
        let mut v = vec![0f32; n];
        // SAFETY: the buffer holds n floats.
        check(unsafe {
            ffi::uv_points_attr_float(self.0.as_ptr(), c.as_ptr(), 1, v.as_mut_ptr(), n as u64)
        })?;
        Ok(v)
    }

    /// A vec3 attribute.
    pub(crate) fn attr_vec3(&self, name: &str) -> Result<Vec<Vec3>, VdbError> {
        let n = self.len();
        let c = cstring(name, "attribute name")?;
        let mut v = vec![0f32; 3 * n];
        // SAFETY: the buffer holds 3n floats.
        check(unsafe {
            ffi::uv_points_attr_float(self.0.as_ptr(), c.as_ptr(), 3, v.as_mut_ptr(), n as u64)
        })?;
        Ok(to_vec3(v))
    }

    /// An int32 or int64 attribute.
    pub(crate) fn attr_int(&self, name: &str) -> Result<Vec<i64>, VdbError> {
        let n = self.len();
        let c = cstring(name, "attribute name")?;
        let mut v = vec![0i64; n];
        // SAFETY: the buffer holds n int64.
        check(unsafe {
            ffi::uv_points_attr_int(self.0.as_ptr(), c.as_ptr(), v.as_mut_ptr(), n as u64)
        })?;
        Ok(v)
    }
}

/// Data of one point attribute to write.
#[derive(Clone, Copy, Debug)]
pub(crate) enum AttrData<'a> {
    /// float.
    F32(&'a [f32]),
    /// vec3s.
    Vec3(&'a [Vec3]),
    /// int32 (the tests' fixtures).
    #[cfg(any(test, feature = "test-hooks"))]
    I32(&'a [i32]),
    /// int64.
    I64(&'a [i64]),
}

impl AttrData<'_> {
    fn len(&self) -> usize {
        match self {
            AttrData::F32(v) => v.len(),
            AttrData::Vec3(v) => v.len(),
            #[cfg(any(test, feature = "test-hooks"))]
            AttrData::I32(v) => v.len(),
            AttrData::I64(v) => v.len(),
        }
    }
}

/// Position codec of written point grids.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum PosCodec {
    /// 16-bit fixed point (Houdini's default).
    Fxpt16,
    /// Full float (the tests' fixtures).
    #[cfg(any(test, feature = "test-hooks"))]
    Null,
    /// 8-bit fixed point (the tests' fixtures).
    #[cfg(any(test, feature = "test-hooks"))]
    Fxpt8,
}

/// A point grid to write.
#[derive(Clone, Debug)]
pub(crate) struct PointsOut<'a> {
    /// Grid name ("points" is Houdini's convention).
    pub(crate) grid_name: &'a str,
    /// World positions.
    pub(crate) positions: &'a [Vec3],
    /// Position codec.
    pub(crate) codec: PosCodec,
    /// Voxel size; None: OpenVDB's computeVoxelSize for `points_per_voxel`.
    pub(crate) voxel_size: Option<f64>,
    /// Target points per voxel of the automatic voxel size.
    pub(crate) points_per_voxel: u32,
    /// Translation of the transform.
    pub(crate) translation: [f64; 3],
    /// Further attributes, each as long as `positions`.
    pub(crate) attrs: Vec<(&'a str, AttrData<'a>)>,
    /// Grid metadata (strings).
    pub(crate) meta: Vec<(String, String)>,
}

/// Writes a file with one PointDataGrid (non-atomically: see `vdb::write_vdb_atomic`);
/// returns the voxel size used.
pub(crate) fn write_points(path: &Path, d: &PointsOut<'_>) -> Result<f64, VdbError> {
    let n = d.positions.len();
    for (name, a) in &d.attrs {
        if a.len() != n {
            return Err(VdbError::new(
                Status::Value,
                format!("attribute '{name}' has {} values for {n} points", a.len()),
            ));
        }
    }
    let p = cpath(path)?;
    let gname = cstring(d.grid_name, "grid name")?;
    let names: Vec<CString> = d
        .attrs
        .iter()
        .map(|(n, _)| cstring(n, "attribute name"))
        .collect::<Result<_, _>>()?;
    let attrs: Vec<ffi::UvAttrIn> = d
        .attrs
        .iter()
        .zip(&names)
        .map(|((_, a), name)| {
            let (kind, data) = match a {
                AttrData::F32(v) => (ffi::UvAttrKind::UV_ATTR_FLOAT, v.as_ptr() as *const _),
                AttrData::Vec3(v) => (ffi::UvAttrKind::UV_ATTR_VEC3F, v.as_ptr() as *const _),
                #[cfg(any(test, feature = "test-hooks"))]
                AttrData::I32(v) => (ffi::UvAttrKind::UV_ATTR_INT32, v.as_ptr() as *const _),
                AttrData::I64(v) => (ffi::UvAttrKind::UV_ATTR_INT64, v.as_ptr() as *const _),
            };
            ffi::UvAttrIn {
                name: name.as_ptr(),
                kind,
                data,
            }
        })
        .collect();
    let meta_c: Vec<(CString, CString)> = d
        .meta
        .iter()
        .map(|(k, v)| Ok((cstring(k, "metadata key")?, cstring(v, "metadata value")?)))
        .collect::<Result<_, VdbError>>()?;
    let meta: Vec<ffi::UvMeta> = meta_c
        .iter()
        .map(|(k, v)| ffi::UvMeta {
            key: k.as_ptr(),
            value: v.as_ptr(),
        })
        .collect();
    let desc = ffi::UvPointsOut {
        grid_name: gname.as_ptr(),
        count: n as u64,
        positions: flat(d.positions).as_ptr(),
        codec: match d.codec {
            PosCodec::Fxpt16 => ffi::UvPosCodec::UV_POS_FXPT16,
            #[cfg(any(test, feature = "test-hooks"))]
            PosCodec::Null => ffi::UvPosCodec::UV_POS_NULL,
            #[cfg(any(test, feature = "test-hooks"))]
            PosCodec::Fxpt8 => ffi::UvPosCodec::UV_POS_FXPT8,
        },
        voxel_size: d.voxel_size.unwrap_or(0.0),
        points_per_voxel: d.points_per_voxel,
        translation: d.translation,
        attrs: attrs.as_ptr(),
        attr_count: attrs.len(),
        meta: meta.as_ptr(),
        meta_count: meta.len(),
    };
    let mut vs = 0f64;
    // SAFETY: every pointer in `desc` points into buffers alive for this call, with the lengths
    // the header documents (checked above).
    check(unsafe { ffi::uv_points_write(p.as_ptr(), &desc, &mut vs) })?;
    Ok(vs)
}

/// Test fixtures: copies the first point grid of `src` to `dst` with attribute `name` renamed
/// to `new_name`.
#[cfg(any(test, feature = "test-hooks"))]
pub(crate) fn rename_attribute(
    src: &Path,
    name: &str,
    new_name: &str,
    dst: &Path,
) -> Result<(), VdbError> {
    let (s, n, m, d) = (
        cpath(src)?,
        cstring(name, "name")?,
        cstring(new_name, "name")?,
        cpath(dst)?,
    );
    // SAFETY: valid C strings.
    check(unsafe {
        ffi::uv_points_rename_attribute(s.as_ptr(), n.as_ptr(), m.as_ptr(), d.as_ptr())
    })
}

/// Test fixtures: copies the first point grid of `src` to `dst` with a vec3i attribute `name`.
#[cfg(any(test, feature = "test-hooks"))]
pub(crate) fn add_vec3i_attribute(src: &Path, name: &str, dst: &Path) -> Result<(), VdbError> {
    let (s, n, d) = (cpath(src)?, cstring(name, "name")?, cpath(dst)?);
    // SAFETY: valid C strings.
    check(unsafe { ffi::uv_points_add_vec3i_attribute(s.as_ptr(), n.as_ptr(), d.as_ptr()) })
}

/// Test fixtures: copies the first point grid of `src` to `dst` with a float attribute `name`
/// of a codec OpenVDB does not register by default (so other processes cannot decode it).
#[cfg(any(test, feature = "test-hooks"))]
pub(crate) fn add_unregistered_attribute(
    src: &Path,
    name: &str,
    dst: &Path,
) -> Result<(), VdbError> {
    let (s, n, d) = (cpath(src)?, cstring(name, "name")?, cpath(dst)?);
    // SAFETY: valid C strings.
    check(unsafe { ffi::uv_points_add_unregistered_attribute(s.as_ptr(), n.as_ptr(), d.as_ptr()) })
}

// ---------------------------------------------------------------------------------------------
// File inventory

/// One attribute of a point grid.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub(crate) struct AttrInfo {
    /// Name.
    pub(crate) name: String,
    /// OpenVDB value type ("vec3s", "float", "int32", ...).
    pub(crate) value_type: String,
    /// Codec ("fxpt16", "null", ...).
    pub(crate) codec: String,
    /// How this bridge reads it.
    pub(crate) kind: AttrKind,
}

impl AttrInfo {
    fn from_ffi(ai: &ffi::UvAttrInfo) -> AttrInfo {
        AttrInfo {
            name: str_of(ai.name),
            value_type: str_of(ai.value_type),
            codec: str_of(ai.codec),
            kind: AttrKind::from_ffi(ai.kind),
        }
    }

    /// "name (value_codec)", as OpenVDB names the type.
    pub(crate) fn label(&self) -> String {
        format!("'{}' ({}_{})", self.name, self.value_type, self.codec)
    }
}

/// One grid of a file.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub(crate) struct GridInfo {
    /// Grid name.
    pub(crate) name: String,
    /// OpenVDB grid type.
    pub(crate) grid_type: String,
    /// Value type.
    pub(crate) value_type: String,
    /// Grid class ("level set", "fog volume", ...).
    pub(crate) grid_class: String,
    /// Voxel size per axis.
    pub(crate) voxel_size: [f64; 3],
    /// World position of index (0,0,0).
    pub(crate) origin: [f64; 3],
    /// Linear transform.
    pub(crate) linear: bool,
    /// Active voxels.
    pub(crate) active_voxels: u64,
    /// Index bounding box of the active voxels (None when empty).
    pub(crate) bbox: Option<([i32; 3], [i32; 3])>,
    /// Bytes in memory.
    pub(crate) memory_bytes: u64,
    /// For point grids: the point count.
    pub(crate) points: Option<u64>,
    /// For point grids: the attributes.
    pub(crate) attributes: Vec<AttrInfo>,
    /// For float grids: the background value.
    pub(crate) background: Option<f32>,
    /// For float grids checked with tools::checkLevelSet: "" when valid, else the problem.
    pub(crate) levelset_check: Option<String>,
}

/// Reads every grid of a file (eagerly) and describes them; `check` runs
/// tools::checkLevelSet on level-set float grids.
pub(crate) fn file_info(path: &Path, check_levelsets: bool) -> Result<Vec<GridInfo>, VdbError> {
    struct File(*mut ffi::UvFile);
    impl Drop for File {
        fn drop(&mut self) {
            // SAFETY: owned handle (or null, accepted).
            unsafe { ffi::uv_file_free(self.0) }
        }
    }
    let p = cpath(path)?;
    let mut h = std::ptr::null_mut();
    // SAFETY: valid C string and out pointer.
    check(unsafe { ffi::uv_file_open(p.as_ptr(), &mut h) })?;
    let f = File(h);
    // SAFETY: live handle.
    let count = unsafe { ffi::uv_file_grid_count(f.0) };
    let mut out = Vec::with_capacity(count);
    for i in 0..count {
        let mut g = ffi::UvGridInfo::default();
        // SAFETY: live handle, index in range, out struct.
        check(unsafe { ffi::uv_file_grid_info(f.0, i, &mut g) })?;
        let mut attributes = Vec::new();
        for a in 0..g.attribute_count as usize {
            let mut ai = ffi::UvAttrInfo::default();
            // SAFETY: live handle, indices in range.
            check(unsafe { ffi::uv_file_attr_info(f.0, i, a, &mut ai) })?;
            attributes.push(AttrInfo::from_ffi(&ai));
        }
        let class = str_of(g.grid_class);
        let levelset_check = if check_levelsets && g.is_float != 0 && class == "level set" {
            let mut r = std::ptr::null();
            // SAFETY: live handle, float grid index.
            check(unsafe { ffi::uv_file_check_levelset(f.0, i, &mut r) })?;
            Some(str_of(r).trim().to_string())
        } else {
            None
        };
        let empty = (0..3).any(|k| g.bbox_min[k] > g.bbox_max[k]);
        out.push(GridInfo {
            name: str_of(g.name),
            grid_type: str_of(g.type_),
            value_type: str_of(g.value_type),
            grid_class: class,
            voxel_size: g.voxel_size,
            origin: g.origin,
            linear: g.linear != 0,
            active_voxels: g.active_voxels,
            bbox: (!empty).then_some((g.bbox_min, g.bbox_max)),
            memory_bytes: g.memory_bytes,
            points: (g.is_points != 0).then_some(g.point_count),
            attributes,
            background: (g.is_float != 0).then_some(g.background),
            levelset_check,
        });
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Level sets

/// Summary of a level set grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct LevelSetInfo {
    /// Voxel size (x axis).
    pub(crate) voxel_size: f64,
    /// World position of index (0,0,0).
    pub(crate) origin: [f64; 3],
    /// Background value.
    pub(crate) background: f32,
    /// Class is "level set".
    pub(crate) is_level_set: bool,
    /// Linear, uniformly scaled, not rotated.
    pub(crate) axis_aligned: bool,
    /// Active voxels.
    pub(crate) active_voxels: u64,
    /// Index bounding box of the active voxels (None when empty).
    pub(crate) bbox: Option<([i32; 3], [i32; 3])>,
}

/// A world-space box (min corner, max corner).
pub(crate) type WorldBox = ([f64; 3], [f64; 3]);

/// The camera of a rendered preview; `None` parts take the defaults of the framing camera
/// (front right, above, far enough to show the framing box; looking at its centre; 44.8°).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub(crate) struct Camera {
    /// Position of the camera (world).
    pub(crate) eye: Option<[f64; 3]>,
    /// The point the camera looks at (world).
    pub(crate) look_at: Option<[f64; 3]>,
    /// Horizontal field of view in degrees, in (1, 170).
    pub(crate) fov: Option<f64>,
}

impl Camera {
    fn to_ffi(self) -> ffi::UvCamera {
        ffi::UvCamera {
            has_eye: self.eye.is_some() as i32,
            eye: self.eye.unwrap_or_default(),
            has_look_at: self.look_at.is_some() as i32,
            look_at: self.look_at.unwrap_or_default(),
            fov_deg: self.fov.unwrap_or(0.0),
        }
    }
}

/// A FloatGrid level set.
pub(crate) struct LevelSet(NonNull<ffi::UvLevelSet>);

// SAFETY: the handle owns its grid; it is used from one thread at a time (&mut for writes,
// and the read-only calls do not mutate shared state).
unsafe impl Send for LevelSet {}

impl Drop for LevelSet {
    fn drop(&mut self) {
        // SAFETY: owned handle, freed once.
        unsafe { ffi::uv_levelset_free(self.0.as_ptr()) }
    }
}

fn wrap_ls(h: *mut ffi::UvLevelSet) -> Result<LevelSet, VdbError> {
    NonNull::new(h)
        .map(LevelSet)
        .ok_or_else(|| VdbError::new(Status::Other, "null handle"))
}

/// A polygon mesh.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct Mesh {
    /// Vertex positions (world).
    pub(crate) positions: Vec<[f32; 3]>,
    /// Unit vertex normals, outward (empty, or one per position).
    pub(crate) normals: Vec<[f32; 3]>,
    /// Triangles (vertex indices).
    pub(crate) tris: Vec<[u32; 3]>,
    /// Quads (vertex indices).
    pub(crate) quads: Vec<[u32; 4]>,
}

impl LevelSet {
    /// A level set from a narrow band (index space: voxel (i,j,k) at world
    /// (i,j,k)·voxel_size), signed flood filled and pruned; named "surface".
    pub(crate) fn from_band(voxel_size: f64, band: &NarrowBand) -> Result<LevelSet, VdbError> {
        LevelSet::from_leaves(
            voxel_size,
            band.background,
            band.leaf_origins(),
            band.leaf_masks(),
            band.values(),
        )
    }

    /// [`LevelSet::from_band`] from the band's arrays: leaf origins, their masks and the
    /// active values (the shim checks their consistency).
    pub(crate) fn from_leaves(
        voxel_size: f64,
        background: f32,
        origins: &[[i32; 3]],
        masks: &[[u64; 8]],
        values: &[f32],
    ) -> Result<LevelSet, VdbError> {
        if origins.len() != masks.len() {
            return Err(VdbError::new(
                Status::Value,
                format!(
                    "narrow band has {} leaf origins and {} masks",
                    origins.len(),
                    masks.len()
                ),
            ));
        }
        let mut h = std::ptr::null_mut();
        // SAFETY: [i32; 3] and [u64; 8] slices are 3 and 8 contiguous words per leaf; values
        // has values.len() floats; the shim reads no further than those counts.
        check(unsafe {
            ffi::uv_levelset_from_leaves(
                voxel_size,
                background,
                origins.as_ptr() as *const i32,
                masks.as_ptr() as *const u64,
                origins.len() as u64,
                values.as_ptr(),
                values.len() as u64,
                &mut h,
            )
        })?;
        wrap_ls(h)
    }

    /// A smoothed particle surface (named "coarse"): spheres of `radius + dilation`,
    /// redistanced, eroded by `dilation`, then `passes` Gaussian passes of OpenVDB's
    /// LevelSetFilter.
    pub(crate) fn from_particles_smooth(
        points: &[Vec3],
        radius: f32,
        dilation: f32,
        passes: u32,
        voxel_size: f64,
        half_width: f32,
    ) -> Result<LevelSet, VdbError> {
        let mut h = std::ptr::null_mut();
        // SAFETY: 3n contiguous floats.
        check(unsafe {
            ffi::uv_levelset_from_particles_smooth(
                flat(points).as_ptr(),
                points.len() as u64,
                radius,
                dilation,
                passes,
                voxel_size,
                half_width,
                &mut h,
            )
        })?;
        wrap_ls(h)
    }

    /// Reads a float grid (default: the first level set) of `path` in this process.
    pub(crate) fn read(path: &Path, grid: Option<&str>) -> Result<LevelSet, VdbError> {
        let p = cpath(path)?;
        let g = opt_cstring(grid, "grid name")?;
        let mut h = std::ptr::null_mut();
        // SAFETY: valid strings, out pointer.
        check(unsafe { ffi::uv_levelset_read(p.as_ptr(), ptr_or_null(&g), &mut h) })?;
        wrap_ls(h)
    }

    /// The grid name.
    pub(crate) fn name(&self) -> String {
        // SAFETY: live handle.
        str_of(unsafe { ffi::uv_levelset_name(self.0.as_ptr()) })
    }

    /// Renames the grid.
    #[cfg(test)]
    pub(crate) fn set_name(&mut self, name: &str) -> Result<(), VdbError> {
        let c = cstring(name, "grid name")?;
        // SAFETY: live handle, valid string.
        check(unsafe { ffi::uv_levelset_set_name(self.0.as_ptr(), c.as_ptr()) })
    }

    /// Adds string metadata to the grid.
    pub(crate) fn set_meta(&mut self, key: &str, value: &str) -> Result<(), VdbError> {
        let (k, v) = (
            cstring(key, "metadata key")?,
            cstring(value, "metadata value")?,
        );
        // SAFETY: live handle, valid strings.
        check(unsafe { ffi::uv_levelset_set_meta(self.0.as_ptr(), k.as_ptr(), v.as_ptr()) })
    }

    /// Summary.
    pub(crate) fn info(&self) -> Result<LevelSetInfo, VdbError> {
        let mut i = ffi::UvLevelSetInfo::default();
        // SAFETY: live handle, out struct.
        check(unsafe { ffi::uv_levelset_info(self.0.as_ptr(), &mut i) })?;
        let empty = (0..3).any(|k| i.bbox_min[k] > i.bbox_max[k]);
        Ok(LevelSetInfo {
            voxel_size: i.voxel_size,
            origin: i.origin,
            background: i.background,
            is_level_set: i.is_level_set != 0,
            axis_aligned: i.axis_aligned != 0,
            active_voxels: i.active_voxels,
            bbox: (!empty).then_some((i.bbox_min, i.bbox_max)),
        })
    }

    /// Widens the narrow band so that it holds the signed distance at least `width` (world
    /// units) from the surface on both sides (OpenVDB's fast sweeping, `tools::dilateSdf`);
    /// the background becomes the largest distance. A band already that wide is unchanged.
    pub(crate) fn widen(&mut self, width: f64) -> Result<(), VdbError> {
        // SAFETY: live handle.
        check(unsafe { ffi::uv_levelset_widen(self.0.as_ptr(), width) })
    }

    /// OpenVDB's tools::checkLevelSet: None when valid, else the problem (`upres info
    /// --check` runs it on files, in the reader process).
    #[cfg(test)]
    pub(crate) fn check(&mut self) -> Result<Option<String>, VdbError> {
        let mut r = std::ptr::null();
        // SAFETY: live handle, out pointer.
        check(unsafe { ffi::uv_levelset_check(self.0.as_ptr(), &mut r) })?;
        let s = str_of(r);
        Ok((!s.is_empty()).then_some(s))
    }

    /// Trilinear samples at world positions.
    #[cfg(test)]
    pub(crate) fn sample(&self, points: &[Vec3]) -> Result<Vec<f32>, VdbError> {
        let mut out = vec![0f32; points.len()];
        // SAFETY: 3n floats in, n floats out.
        check(unsafe {
            ffi::uv_levelset_sample(
                self.0.as_ptr(),
                flat(points).as_ptr(),
                points.len() as u64,
                out.as_mut_ptr(),
            )
        })?;
        Ok(out)
    }

    /// Dense copy of the index box `min .. min + dims` (x fastest).
    pub(crate) fn dense(&self, min: [i32; 3], dims: [u32; 3]) -> Result<Vec<f32>, VdbError> {
        let n = (dims[0] as usize)
            .checked_mul(dims[1] as usize)
            .and_then(|v| v.checked_mul(dims[2] as usize))
            .ok_or_else(|| VdbError::new(Status::Value, "dense box too large"))?;
        let mut out = vec![0f32; n];
        // SAFETY: the buffer holds dims[0]*dims[1]*dims[2] floats.
        check(unsafe {
            ffi::uv_levelset_dense(
                self.0.as_ptr(),
                min.as_ptr(),
                dims.as_ptr(),
                out.as_mut_ptr(),
            )
        })?;
        Ok(out)
    }

    /// Meshes the zero crossing with OpenVDB's volumeToMesh.
    pub(crate) fn mesh(&self, adaptivity: f64) -> Result<Mesh, VdbError> {
        struct M(*mut ffi::UvMesh);
        impl Drop for M {
            fn drop(&mut self) {
                // SAFETY: owned handle (or null).
                unsafe { ffi::uv_mesh_free(self.0) }
            }
        }
        let mut h = std::ptr::null_mut();
        // SAFETY: live handle, out pointer.
        check(unsafe { ffi::uv_levelset_mesh(self.0.as_ptr(), 0.0, adaptivity, &mut h) })?;
        let m = M(h);
        let (mut np, mut nt, mut nq) = (0u64, 0u64, 0u64);
        // SAFETY: live mesh handle; the arrays have the counts returned.
        unsafe {
            ffi::uv_mesh_counts(m.0, &mut np, &mut nt, &mut nq);
            let copy = |p: *const f32, n: usize| -> Vec<f32> {
                if n == 0 || p.is_null() {
                    Vec::new()
                } else {
                    std::slice::from_raw_parts(p, n).to_vec()
                }
            };
            let copy_u = |p: *const u32, n: usize| -> Vec<u32> {
                if n == 0 || p.is_null() {
                    Vec::new()
                } else {
                    std::slice::from_raw_parts(p, n).to_vec()
                }
            };
            let pts = copy(ffi::uv_mesh_points(m.0), 3 * np as usize);
            let normals = copy(ffi::uv_mesh_normals(m.0), 3 * np as usize);
            let tris = copy_u(ffi::uv_mesh_tris(m.0), 3 * nt as usize);
            let quads = copy_u(ffi::uv_mesh_quads(m.0), 4 * nq as usize);
            Ok(Mesh {
                positions: pts.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
                normals: normals
                    .chunks_exact(3)
                    .map(|c| [c[0], c[1], c[2]])
                    .collect(),
                tris: tris.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
                quads: quads
                    .chunks_exact(4)
                    .map(|c| [c[0], c[1], c[2], c[3]])
                    .collect(),
            })
        }
    }

    /// Renders the level set (ray traced): RGB8 rows from the top. The default camera parts
    /// frame the world box `frame` (default: the grid's active bounding box), so several grids
    /// can be shown from the same view.
    pub(crate) fn render(
        &self,
        width: u32,
        height: u32,
        frame: Option<WorldBox>,
        camera: &Camera,
    ) -> Result<Vec<u8>, VdbError> {
        let mut rgb = vec![0u8; width as usize * height as usize * 3];
        let (lo, hi) = match &frame {
            Some((lo, hi)) => (lo.as_ptr(), hi.as_ptr()),
            None => (std::ptr::null(), std::ptr::null()),
        };
        let cam = camera.to_ffi();
        // SAFETY: the buffer holds width*height*3 bytes; the boxes are three doubles each (or
        // null), the camera lives for the call.
        check(unsafe {
            ffi::uv_levelset_render_view(
                self.0.as_ptr(),
                width,
                height,
                lo,
                hi,
                &cam,
                rgb.as_mut_ptr(),
            )
        })?;
        Ok(rgb)
    }

    /// World bounding box of the active voxels (None when empty).
    pub(crate) fn world_bbox(&self) -> Result<Option<WorldBox>, VdbError> {
        let i = self.info()?;
        Ok(i.bbox.map(|(a, b)| {
            let w = |c: i32, k: usize, d: f64| i.origin[k] + (c as f64 + d) * i.voxel_size;
            (
                [w(a[0], 0, -0.5), w(a[1], 1, -0.5), w(a[2], 2, -0.5)],
                [w(b[0], 0, 0.5), w(b[1], 1, 0.5), w(b[2], 2, 0.5)],
            )
        }))
    }
}

/// Writes level sets (by their names) into one file (non-atomically: see
/// `vdb::write_vdb_atomic`).
pub(crate) fn write_levelsets(
    path: &Path,
    grids: &[&LevelSet],
    meta: &[(String, String)],
) -> Result<(), VdbError> {
    let p = cpath(path)?;
    let ptrs: Vec<*const ffi::UvLevelSet> =
        grids.iter().map(|g| g.0.as_ptr() as *const _).collect();
    let meta_c: Vec<(CString, CString)> = meta
        .iter()
        .map(|(k, v)| Ok((cstring(k, "metadata key")?, cstring(v, "metadata value")?)))
        .collect::<Result<_, VdbError>>()?;
    let m: Vec<ffi::UvMeta> = meta_c
        .iter()
        .map(|(k, v)| ffi::UvMeta {
            key: k.as_ptr(),
            value: v.as_ptr(),
        })
        .collect();
    // SAFETY: live handles for the duration of the call, valid strings.
    check(unsafe {
        ffi::uv_levelset_write(p.as_ptr(), ptrs.as_ptr(), ptrs.len(), m.as_ptr(), m.len())
    })
}
