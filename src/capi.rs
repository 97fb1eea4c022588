//! The C ABI of upres (`libupres.so`, header `include/upres.h` generated from this file by
//! cbindgen; every doc comment here ends up in the header).
//!
//! Conventions (modelled on rustls-ffi):
//! - Opaque handles are created by `_new`/`_load` functions and destroyed by `_free`.
//! - Every fallible function returns an [`upres_status`]; results go through out-parameters,
//!   which are written only when the call returns `UPRES_OK`.
//! - After a failed call, [`upres_last_error_length`] / [`upres_last_error_message`] give a
//!   human-readable explanation (thread-local, replaced by the next call on the same thread).
//! - Every pointer argument is checked for NULL, every size for consistency and overflow.
//! - No panic crosses the ABI: each entry point runs under `catch_unwind`; a panic comes back
//!   as `UPRES_PANIC` with its message, and the process keeps running.
//! - A handle must not be used from two threads at the same time; distinct handles are
//!   independent. The engine uses a rayon thread pool internally (`RAYON_NUM_THREADS` limits
//!   it); results do not depend on the thread count.

#![allow(non_camel_case_types)]
#![allow(clippy::missing_safety_doc)]

use crate::frame::{CoarseFrame, SurfaceFrame};
use crate::math::Vec3;
use crate::obstacles::{GridSdf, ObstacleSpec, Sdf};
use crate::params::Params;
use crate::state::State;
use crate::upres::Engine;
use crate::UpresError;
use std::cell::RefCell;
use std::ffi::{c_char, CStr};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;
use std::sync::Arc;

/// Major version of the library (matches Cargo.toml; checked at compile time).
pub const UPRES_VERSION_MAJOR: u32 = 0;
/// Minor version of the library (matches Cargo.toml; checked at compile time).
pub const UPRES_VERSION_MINOR: u32 = 1;
/// Patch version of the library (matches Cargo.toml; checked at compile time).
pub const UPRES_VERSION_PATCH: u32 = 0;
/// Version of the C ABI described by this header. It changes whenever a function is added or
/// its signature, a struct layout or the meaning of a status code changes; compare it with
/// `upres_abi_version()` of the library actually loaded.
pub const UPRES_ABI_VERSION: u32 = 3;

const fn parse_u32(s: &str) -> u32 {
    let b = s.as_bytes();
    let mut i = 0;
    let mut v = 0u32;
    while i < b.len() {
        v = v * 10 + (b[i] - b'0') as u32;
        i += 1;
    }
    v
}
const _: () = assert!(parse_u32(env!("CARGO_PKG_VERSION_MAJOR")) == UPRES_VERSION_MAJOR);
const _: () = assert!(parse_u32(env!("CARGO_PKG_VERSION_MINOR")) == UPRES_VERSION_MINOR);
const _: () = assert!(parse_u32(env!("CARGO_PKG_VERSION_PATCH")) == UPRES_VERSION_PATCH);

/// Result of every fallible call. On anything but `UPRES_OK`, the out-parameters are left
/// untouched and `upres_last_error_message` explains what happened.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum upres_status {
    /// Success.
    UPRES_OK = 0,
    /// A required pointer argument was NULL.
    UPRES_NULL_ARGUMENT = 1,
    /// The caller's data is unusable: inconsistent sizes or counts (including overflow of
    /// `count * 3`), misaligned arrays, non-finite positions, duplicate ids, a bad collider,
    /// a path that is not UTF-8, an unknown attribute, or a surface beyond
    /// `max_surface_points`.
    UPRES_INVALID_INPUT = 2,
    /// A parameter is out of range or inconsistent, or the JSON parameters do not parse
    /// (the message names the parameter).
    UPRES_INVALID_PARAMETER = 3,
    /// A caller buffer is too small; the message says how large it must be (the matching
    /// size query gives the number).
    UPRES_BUFFER_TOO_SMALL = 4,
    /// A file could not be read or written (the message has the path and the OS error).
    UPRES_IO = 5,
    /// A checkpoint is not an upres checkpoint, is damaged, or is of an unsupported version.
    UPRES_STATE = 6,
    /// An internal error (a panic) was caught at the ABI boundary. The engine that was
    /// stepping has been reset to an empty state (its next step starts a new surface); the
    /// process and every other handle are unaffected. Please report it with the message.
    UPRES_PANIC = 7,
}

use upres_status::*;

/// Parameters for `upres_engine_new`: the main knobs of the method. Fill it with
/// `upres_params_default`, then set at least `lambda_c`. Every other parameter of the method
/// keeps its default; use `upres_engine_new_from_json` to reach all of them. Lengths marked
/// "× λc" are multiples of `lambda_c`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct upres_params {
    /// Coarse length λc (world units): the FLIP cell size. Required (> 0); default 0.
    pub lambda_c: f32,
    /// Fine spacing λf (world units); 0 = derive it from `upres_factor`. Set `upres_factor`
    /// to 0 when you give `lambda_f`. Default 0.
    pub lambda_f: f32,
    /// Up-res factor λc/λf (> 1, ≤ 64); used when `lambda_f` is 0. Default 4.
    pub upres_factor: f32,
    /// Wave speed (× λc per second). Default 8.
    pub wave_speed: f32,
    /// Wave damping (1/s). Default 1.
    pub wave_damping: f32,
    /// Maximum oscillator (seeding) amplitude (× λc). Default 0.125.
    pub seed_amplitude: f32,
    /// Maximum displayed wave height (× λc). Default 0.25.
    pub max_wave: f32,
    /// Wavelength of the base seeding octave (× λf). Default 8.
    pub seed_wavelength: f32,
    /// Number of seeding octaves (1..=8). Default 2.
    pub octaves: u32,
    /// Surface maintenance iterations per frame (1..=1000). Default 5.
    pub iterations: u32,
    /// Maintenance iterations on the first frame (1..=1000). Default 30.
    pub iterations_first: u32,
    /// Frames per second of the input; `upres_engine_step` with `dt == 0` advances by
    /// 1/fps. Default 24.
    pub fps: f32,
    /// A frame whose surface would exceed this many points fails with
    /// `UPRES_INVALID_INPUT` instead of exhausting memory (about 300–400 bytes per point).
    /// Default 50 000 000.
    pub max_surface_points: u64,
}

/// A solid half-space: the liquid side is where `normal` points.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct upres_plane {
    /// A point on the plane.
    pub point: [f32; 3],
    /// Normal pointing from the solid into the liquid (need not be unit, must not be zero).
    pub normal: [f32; 3],
}

/// A solid sphere.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct upres_sphere {
    /// Centre.
    pub center: [f32; 3],
    /// Radius (> 0).
    pub radius: f32,
}

/// A solid axis-aligned box.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct upres_box {
    /// Minimum corner.
    pub min: [f32; 3],
    /// Maximum corner (greater than `min` on every axis).
    pub max: [f32; 3],
}

/// A dense signed distance grid of a solid: positive in the liquid (free space), negative
/// inside the solid (the sign convention of Houdini's SDF volumes and OpenVDB level sets).
/// Sample `(x, y, z)` sits at `origin + voxel_size * (x, y, z)` and is stored at
/// `values[x + dims[0] * (y + dims[1] * z)]` (x fastest). Sampled trilinearly; outside the
/// grid the solid is absent. The values are copied by `upres_engine_set_colliders`.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct upres_sdf_grid {
    /// World position of sample (0, 0, 0).
    pub origin: [f32; 3],
    /// Distance between neighbouring samples (> 0, world units).
    pub voxel_size: f32,
    /// Samples per axis (each ≥ 2).
    pub dims: [usize; 3],
    /// `dims[0] * dims[1] * dims[2]` finite floats.
    pub values: *const f32,
}

/// What the last step did (see `upres_engine_stats`).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct upres_stats {
    /// Frames processed by this engine (including frames of a loaded checkpoint).
    pub frames_done: u64,
    /// Simulation time (seconds) at the end of the last frame.
    pub time: f64,
    /// Surface points now.
    pub surface_points: u64,
    /// Coarse particles of the last frame.
    pub coarse_particles: u64,
    /// 1 when the last frame started a new surface (first frame, or the surface had
    /// vanished), else 0.
    pub initialized: u32,
    /// Maintenance iterations of the last frame.
    pub iterations: u32,
    /// Wave substeps of the last frame.
    pub substeps: u32,
    /// Wall-clock seconds of the last frame.
    pub seconds: f64,
}

/// Percentiles of a per-point measure (see `upres_qa`).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct upres_percentiles {
    /// 1st percentile.
    pub p1: f32,
    /// 10th percentile.
    pub p10: f32,
    /// Median.
    pub p50: f32,
    /// 90th percentile.
    pub p90: f32,
    /// 99th percentile.
    pub p99: f32,
    /// Largest value.
    pub max: f32,
    /// Mean of the finite values.
    pub mean: f32,
}

/// The quality measures of the last frame (see `upres_engine_qa`; the same as the `upres run
/// --report` fields, docs/qa.md). Lengths in λc unless named `_lf` (λf); fractions of the
/// surface points.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct upres_qa {
    /// Surface points at the end of the frame.
    pub points: u64,
    /// Points born during the frame.
    pub births: u64,
    /// Points deleted during the frame.
    pub deletions: u64,
    /// Distance from each rest point to its nearest coarse particle (+∞ beyond 2λc).
    pub coarse_distance: upres_percentiles,
    /// Fraction of the points closer than 0.4 λc to a particle.
    pub closer_than_0_4: f64,
    /// Fraction of the points farther than 1.5 λc from every particle.
    pub farther_than_1_5: f64,
    /// The band value φ at the rest points (0 inner, 1 outer boundary).
    pub phi: upres_percentiles,
    /// Mean nearest-neighbour spacing (λf).
    pub spacing_mean_lf: f32,
    /// Coefficient of variation of the nearest-neighbour spacing.
    pub spacing_cv: f32,
    /// Root mean square of |d|.
    pub wave_rms: f32,
    /// 99th percentile of |d|.
    pub wave_p99: f32,
    /// Fraction of the points at the wave-height clamp.
    pub at_wave_clamp: f64,
    /// Fraction of the points above half the clamp.
    pub above_half_clamp: f64,
    /// Fraction of the points at the wave-velocity clamp.
    pub at_velocity_clamp: f64,
    /// Fraction of the points with a non-zero seeding amplitude.
    pub seeded: f64,
    /// Largest |mean d| over the points of a 4 λc cube (cubes with at least 32 points).
    pub patch_offset: f32,
}

impl From<crate::qa::Percentiles> for upres_percentiles {
    fn from(p: crate::qa::Percentiles) -> upres_percentiles {
        upres_percentiles {
            p1: p.p1,
            p10: p.p10,
            p50: p.p50,
            p90: p.p90,
            p99: p.p99,
            max: p.max,
            mean: p.mean,
        }
    }
}

/// Selects a float attribute for `upres_engine_copy_attribute` (one of the
/// `UPRES_ATTRIBUTE_*` values).
pub type upres_attribute = u32;
/// Displaced positions `rest + wave * normal`, 3 floats per point.
pub const UPRES_ATTRIBUTE_POSITION: upres_attribute = 0;
/// Rest positions (the regularized surface without waves), 3 floats per point.
pub const UPRES_ATTRIBUTE_REST: upres_attribute = 1;
/// Unit outward normals, 3 floats per point.
pub const UPRES_ATTRIBUTE_NORMAL: upres_attribute = 2;
/// Displayed wave height, 1 float per point.
pub const UPRES_ATTRIBUTE_WAVE: upres_attribute = 3;
/// Curvature (eq 13 of the paper, world length units), 1 float per point.
pub const UPRES_ATTRIBUTE_CURVATURE: upres_attribute = 4;
/// Seeding amplitude after the mask, 1 float per point.
pub const UPRES_ATTRIBUTE_AMP: upres_attribute = 5;

/// An up-res engine: parameters, colliders, the state carried from frame to frame and the
/// surface of the last frame. Opaque; create with `upres_engine_new*` or
/// `upres_engine_load_*`, destroy with `upres_engine_free`.
pub struct upres_engine {
    engine: Engine,
    surface: SurfaceFrame,
}

/// Environment variable of the test-only panic hook (cargo feature `test-hooks`): when it is
/// set to `1` at the time of an `upres_engine_step`, the step panics inside the engine's
/// thread pool, to prove that panics come back as `UPRES_PANIC`.
#[cfg(feature = "test-hooks")]
pub const UPRES_TEST_PANIC_ENV: &str = "UPRES_TEST_PANIC_IN_STEP";

// ----------------------------------------------------------------------------------------
// Errors and the panic boundary

thread_local! {
    static LAST_ERROR: RefCell<Option<String>> = const { RefCell::new(None) };
}

fn set_last_error(msg: String) {
    LAST_ERROR.with(|e| *e.borrow_mut() = Some(msg));
}

fn clear_last_error() {
    LAST_ERROR.with(|e| *e.borrow_mut() = None);
}

/// A failed call: its status and message.
struct Failure {
    status: upres_status,
    message: String,
}

type Res<T> = std::result::Result<T, Failure>;

fn fail(status: upres_status, message: impl Into<String>) -> Failure {
    Failure {
        status,
        message: message.into(),
    }
}

impl From<UpresError> for Failure {
    fn from(e: UpresError) -> Failure {
        let status = match &e {
            UpresError::Param(_) => UPRES_INVALID_PARAMETER,
            UpresError::InvalidInput(_) => UPRES_INVALID_INPUT,
            UpresError::State(_) => UPRES_STATE,
            UpresError::Io { .. } => UPRES_IO,
        };
        fail(status, e.to_string())
    }
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "(no message)".to_string()
    }
}

/// Runs an entry point: clears the last error, catches panics, records failures.
fn guard<F: FnOnce() -> Res<()>>(f: F) -> upres_status {
    clear_last_error();
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(())) => UPRES_OK,
        Ok(Err(e)) => {
            set_last_error(e.message);
            e.status
        }
        Err(payload) => {
            set_last_error(format!(
                "internal error (panic) in libupres: {}",
                panic_message(payload.as_ref())
            ));
            UPRES_PANIC
        }
    }
}

// ----------------------------------------------------------------------------------------
// Argument checks

fn null(name: &str) -> Failure {
    fail(UPRES_NULL_ARGUMENT, format!("`{name}` is NULL"))
}

fn engine_ref<'a>(p: *const upres_engine) -> Res<&'a upres_engine> {
    // SAFETY: the caller passes a handle from upres_engine_new* (or NULL, checked here).
    unsafe { p.as_ref() }.ok_or_else(|| null("engine"))
}

fn engine_mut<'a>(p: *mut upres_engine) -> Res<&'a mut upres_engine> {
    // SAFETY: as engine_ref; the handle is not used concurrently (documented).
    unsafe { p.as_mut() }.ok_or_else(|| null("engine"))
}

/// `count * per`, refusing overflow and sizes no allocation can have.
fn elements(count: usize, per: usize, name: &str) -> Res<usize> {
    count
        .checked_mul(per)
        .filter(|n| n.checked_mul(8).is_some_and(|b| b <= isize::MAX as usize))
        .ok_or_else(|| {
            fail(
                UPRES_INVALID_INPUT,
                format!("`{name}`: {count} × {per} elements is beyond any possible array"),
            )
        })
}

/// A caller array of `n` elements as a slice (an empty slice when `n == 0`, whatever `p`).
fn input<'a, T>(p: *const T, n: usize, name: &str) -> Res<&'a [T]> {
    if n == 0 {
        return Ok(&[]);
    }
    if p.is_null() {
        return Err(fail(
            UPRES_NULL_ARGUMENT,
            format!("`{name}` is NULL but {n} elements were announced"),
        ));
    }
    if (p as usize) % std::mem::align_of::<T>() != 0 {
        return Err(fail(
            UPRES_INVALID_INPUT,
            format!("`{name}` is not aligned for its element type"),
        ));
    }
    // A count whose size in bytes overflows cannot be a real array (e.g. a wrapped-around
    // size computation in the caller): refused before any read.
    let bytes = n.checked_mul(std::mem::size_of::<T>());
    if bytes.is_none_or(|b| b > isize::MAX as usize) {
        return Err(fail(
            UPRES_INVALID_INPUT,
            format!("`{name}`: {n} elements is beyond any possible array"),
        ));
    }
    // SAFETY: non-null, aligned, and the caller promises `n` readable elements; the size in
    // bytes fits isize (checked above).
    Ok(unsafe { std::slice::from_raw_parts(p, n) })
}

/// An optional caller array: NULL means absent.
fn optional<'a, T>(p: *const T, n: usize, name: &str) -> Res<Option<&'a [T]>> {
    if p.is_null() {
        Ok(None)
    } else {
        input(p, n, name).map(Some)
    }
}

/// A caller output buffer of capacity `len` that must hold `need` elements.
fn output<'a, T>(p: *mut T, len: usize, need: usize, name: &str) -> Res<&'a mut [T]> {
    if need == 0 {
        return Ok(&mut []);
    }
    if p.is_null() {
        return Err(null(name));
    }
    if len < need {
        return Err(fail(
            UPRES_BUFFER_TOO_SMALL,
            format!("`{name}` holds {len} elements, {need} are needed"),
        ));
    }
    if (p as usize) % std::mem::align_of::<T>() != 0 {
        return Err(fail(
            UPRES_INVALID_INPUT,
            format!("`{name}` is not aligned for its element type"),
        ));
    }
    // SAFETY: non-null, aligned, the caller promises `len ≥ need` writable elements.
    Ok(unsafe { std::slice::from_raw_parts_mut(p, need) })
}

fn c_str<'a>(p: *const c_char, name: &str) -> Res<&'a str> {
    if p.is_null() {
        return Err(null(name));
    }
    // SAFETY: non-null; the caller passes a NUL-terminated string.
    unsafe { CStr::from_ptr(p) }
        .to_str()
        .map_err(|_| fail(UPRES_INVALID_INPUT, format!("`{name}` is not valid UTF-8")))
}

fn out_ptr<'a, T>(p: *mut T, name: &str) -> Res<&'a mut T> {
    // SAFETY: non-null checked by as_mut; the caller passes a writable T.
    unsafe { p.as_mut() }.ok_or_else(|| null(name))
}

fn vec3s(flat: &[f32]) -> Vec<Vec3> {
    flat.chunks_exact(3)
        .map(|c| Vec3::new(c[0], c[1], c[2]))
        .collect()
}

fn new_handle(engine: Engine, out: &mut *mut upres_engine) {
    let surface = engine.surface();
    *out = Box::into_raw(Box::new(upres_engine { engine, surface }));
}

// ----------------------------------------------------------------------------------------
// Version and errors

/// The library version ("MAJOR.MINOR.PATCH", static storage, never NULL).
#[no_mangle]
pub extern "C" fn upres_version() -> *const c_char {
    static VERSION: &str = concat!(env!("CARGO_PKG_VERSION"), "\0");
    VERSION.as_ptr().cast()
}

/// The ABI version of the loaded library; compare with `UPRES_ABI_VERSION`.
#[no_mangle]
pub extern "C" fn upres_abi_version() -> u32 {
    UPRES_ABI_VERSION
}

/// The name of a status code ("UPRES_OK", ...; "UPRES_UNKNOWN_STATUS" for other values),
/// static storage, never NULL.
#[no_mangle]
pub extern "C" fn upres_status_name(status: i32) -> *const c_char {
    let s: &'static str = match status {
        0 => "UPRES_OK\0",
        1 => "UPRES_NULL_ARGUMENT\0",
        2 => "UPRES_INVALID_INPUT\0",
        3 => "UPRES_INVALID_PARAMETER\0",
        4 => "UPRES_BUFFER_TOO_SMALL\0",
        5 => "UPRES_IO\0",
        6 => "UPRES_STATE\0",
        7 => "UPRES_PANIC\0",
        _ => "UPRES_UNKNOWN_STATUS\0",
    };
    s.as_ptr().cast()
}

/// Bytes needed to hold the last error message of this thread, including the terminating
/// NUL; 0 when the last call on this thread succeeded. Does not change the last error.
#[no_mangle]
pub extern "C" fn upres_last_error_length() -> usize {
    catch_unwind(|| LAST_ERROR.with(|e| e.borrow().as_ref().map_or(0, |m| m.len() + 1)))
        .unwrap_or(0)
}

/// Copies the last error message of this thread (UTF-8, NUL-terminated; "" after a
/// successful call) into `buf` of `len` bytes. Returns `UPRES_BUFFER_TOO_SMALL` (writing
/// nothing) when `len < upres_last_error_length()`, `UPRES_NULL_ARGUMENT` for a NULL `buf`.
/// Does not change the last error.
#[no_mangle]
pub unsafe extern "C" fn upres_last_error_message(buf: *mut c_char, len: usize) -> upres_status {
    catch_unwind(AssertUnwindSafe(|| {
        if buf.is_null() {
            return UPRES_NULL_ARGUMENT;
        }
        LAST_ERROR.with(|e| {
            let e = e.borrow();
            let msg = e.as_deref().unwrap_or("");
            if len < msg.len() + 1 {
                return UPRES_BUFFER_TOO_SMALL;
            }
            // SAFETY: buf is non-null with `len ≥ msg.len() + 1` writable bytes.
            unsafe {
                std::ptr::copy_nonoverlapping(msg.as_ptr(), buf.cast::<u8>(), msg.len());
                *buf.add(msg.len()) = 0;
            }
            UPRES_OK
        })
    }))
    .unwrap_or(UPRES_PANIC)
}

// ----------------------------------------------------------------------------------------
// Creation

/// Fills `out` with the default parameters (`lambda_c` is 0 and must be set).
#[no_mangle]
pub unsafe extern "C" fn upres_params_default(out: *mut upres_params) -> upres_status {
    guard(|| {
        let out = out_ptr(out, "out")?;
        let d = Params::default();
        *out = upres_params {
            lambda_c: d.lambda_c,
            lambda_f: 0.0,
            upres_factor: crate::params::DEFAULT_UPRES_FACTOR,
            wave_speed: d.wave_speed,
            wave_damping: d.wave_damping,
            seed_amplitude: d.seed_amplitude,
            max_wave: d.max_wave,
            seed_wavelength: d.seed_wavelength,
            octaves: d.octaves,
            iterations: d.iterations,
            iterations_first: d.iterations_first,
            fps: d.fps,
            max_surface_points: d.max_surface_points,
        };
        Ok(())
    })
}

/// The engine parameters a `upres_params` stands for (every other parameter at its default).
pub(crate) fn params_from_c(p: &upres_params) -> Params {
    Params {
        lambda_c: p.lambda_c,
        lambda_f: (p.lambda_f != 0.0).then_some(p.lambda_f),
        upres_factor: (p.upres_factor != 0.0).then_some(p.upres_factor),
        wave_speed: p.wave_speed,
        wave_damping: p.wave_damping,
        seed_amplitude: p.seed_amplitude,
        max_wave: p.max_wave,
        seed_wavelength: p.seed_wavelength,
        octaves: p.octaves,
        iterations: p.iterations,
        iterations_first: p.iterations_first,
        fps: p.fps,
        max_surface_points: p.max_surface_points,
        ..Params::default()
    }
}

/// Creates an engine from `params` (validated: `UPRES_INVALID_PARAMETER` names the bad one)
/// and stores it in `*out`. Free it with `upres_engine_free`.
#[no_mangle]
pub unsafe extern "C" fn upres_engine_new(
    params: *const upres_params,
    out: *mut *mut upres_engine,
) -> upres_status {
    guard(|| {
        // SAFETY: non-null checked; the caller passes a valid struct.
        let p = unsafe { params.as_ref() }.ok_or_else(|| null("params"))?;
        let out = out_ptr(out, "out")?;
        let engine = Engine::new(params_from_c(p))?;
        new_handle(engine, out);
        Ok(())
    })
}

/// Creates an engine from a JSON object with any of the engine's parameters (the keys of a
/// `upres run --params` file, e.g. `{"lambda_c": 0.1, "upres_factor": 4, "obstacles":
/// [{"type": "plane", "point": [0,0,0], "normal": [0,1,0]}]}`; unknown keys are errors) and
/// stores it in `*out`. Free it with `upres_engine_free`.
#[no_mangle]
pub unsafe extern "C" fn upres_engine_new_from_json(
    json: *const c_char,
    out: *mut *mut upres_engine,
) -> upres_status {
    guard(|| {
        let text = c_str(json, "json")?;
        let out = out_ptr(out, "out")?;
        let params: Params = serde_json::from_str(text).map_err(|e| {
            fail(
                UPRES_INVALID_PARAMETER,
                format!("invalid JSON parameters: {e}"),
            )
        })?;
        let engine = Engine::new(params)?;
        new_handle(engine, out);
        Ok(())
    })
}

/// Destroys an engine. NULL is a no-op. The handle must not be used afterwards.
#[no_mangle]
pub unsafe extern "C" fn upres_engine_free(engine: *mut upres_engine) {
    if engine.is_null() {
        return;
    }
    let _ = catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: the handle came from Box::into_raw in new_handle and is freed once.
        drop(unsafe { Box::from_raw(engine) });
    }));
}

// ----------------------------------------------------------------------------------------
// Colliders and stepping

/// Replaces the colliders used from the next step on (in addition to obstacles given in the
/// JSON parameters): `n_planes` planes, `n_spheres` spheres, `n_boxes` boxes (each array may
/// be NULL only when its count is 0) and an optional dense SDF grid (`grid` NULL = none).
/// All counts 0 and `grid` NULL removes every collider. On failure the previous colliders
/// stay in place. A grid whose outside is clamped nearer than the engine looks (a narrow band
/// converted to a volume, its background everywhere beyond the band) is continued as
/// distances across the grid.
#[no_mangle]
pub unsafe extern "C" fn upres_engine_set_colliders(
    engine: *mut upres_engine,
    planes: *const upres_plane,
    n_planes: usize,
    spheres: *const upres_sphere,
    n_spheres: usize,
    boxes: *const upres_box,
    n_boxes: usize,
    grid: *const upres_sdf_grid,
) -> upres_status {
    guard(|| {
        let e = engine_mut(engine)?;
        let planes = input(planes, n_planes, "planes")?;
        let spheres = input(spheres, n_spheres, "spheres")?;
        let boxes = input(boxes, n_boxes, "boxes")?;
        let mut specs = Vec::with_capacity(planes.len() + spheres.len() + boxes.len());
        specs.extend(planes.iter().map(|p| ObstacleSpec::Plane {
            point: p.point,
            normal: p.normal,
        }));
        specs.extend(spheres.iter().map(|s| ObstacleSpec::Sphere {
            center: s.center,
            radius: s.radius,
        }));
        specs.extend(boxes.iter().map(|b| ObstacleSpec::Box {
            min: b.min,
            max: b.max,
        }));
        let mut sdfs: Vec<Arc<dyn Sdf>> = Vec::new();
        for (i, s) in specs.iter().enumerate() {
            s.validate()
                .map_err(|m| fail(UPRES_INVALID_INPUT, format!("collider {i}: {m}")))?;
            sdfs.extend(s.build());
        }
        // SAFETY: NULL allowed (no grid); otherwise the caller passes a valid struct.
        if let Some(g) = unsafe { grid.as_ref() } {
            let n = g.dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
            let n = n
                .and_then(|n| elements(n, 1, "grid.values").ok())
                .ok_or_else(|| {
                    fail(
                        UPRES_INVALID_INPUT,
                        format!("SDF grid dimensions {:?} overflow", g.dims),
                    )
                })?;
            let values = input(g.values, n, "grid.values")?.to_vec();
            let sdf = GridSdf::new(
                Vec3::new(g.origin[0], g.origin[1], g.origin[2]),
                g.voxel_size,
                g.dims,
                values,
            )
            .map_err(|m| fail(UPRES_INVALID_INPUT, m))?
            // A volume converted from a narrow-band VDB knows its distance 3 voxels out.
            .widened(e.engine.resolved().solid_reach());
            sdfs.push(Arc::new(sdf));
        }
        e.engine.set_colliders(sdfs);
        Ok(())
    })
}

#[cfg(feature = "test-hooks")]
fn test_panic_hook() {
    if std::env::var_os(UPRES_TEST_PANIC_ENV).is_some_and(|v| v == "1") {
        use rayon::prelude::*;
        (0..64u32).into_par_iter().for_each(|i| {
            if i == 63 {
                panic!("test-only panic hook ({UPRES_TEST_PANIC_ENV}=1) fired inside the engine");
            }
        });
    }
}

/// Processes one coarse frame of `count` particles (`count > 0`): `positions` has
/// `3 * count` floats (x y z per particle); `velocities` (`3 * count` floats, world units
/// per second), `ids` (`count` stable, unique particle ids) and `mask` (`count` floats
/// scaling the wave seeding, 0 = no waves) are optional (NULL = absent). `dt` is the time
/// since the previous frame in seconds; 0 means 1/fps. The arrays are copied; the new
/// surface is then available through `upres_engine_point_count` and
/// `upres_engine_copy_*`. On failure the engine stays usable: input errors leave its state
/// unchanged; a surface beyond `max_surface_points` or a panic resets it (the next frame
/// starts a new surface).
#[no_mangle]
pub unsafe extern "C" fn upres_engine_step(
    engine: *mut upres_engine,
    positions: *const f32,
    velocities: *const f32,
    ids: *const i64,
    mask: *const f32,
    count: usize,
    dt: f32,
) -> upres_status {
    let mut reset: *mut upres_engine = std::ptr::null_mut();
    let status = guard(|| {
        let e = engine_mut(engine)?;
        let n3 = elements(count, 3, "positions")?;
        if count == 0 {
            return Err(fail(UPRES_INVALID_INPUT, "the frame has no particles"));
        }
        let pos = input(positions, n3, "positions")?;
        let vel = optional(velocities, n3, "velocities")?;
        let ids = optional(ids, count, "ids")?;
        let mask = optional(mask, count, "mask")?;
        let frame = CoarseFrame {
            positions: vec3s(pos),
            velocities: vel.map(vec3s),
            ids: ids.map(<[i64]>::to_vec),
            mask: mask.map(<[f32]>::to_vec),
        };
        let dt = if dt == 0.0 {
            e.engine.resolved().frame_time
        } else {
            dt
        };
        reset = engine;
        #[cfg(feature = "test-hooks")]
        test_panic_hook();
        match e.engine.step_owned(frame, dt) {
            Ok(s) => {
                e.surface = s;
                Ok(())
            }
            Err(err) => {
                // Keep the copy-out view consistent with the engine's state.
                e.surface = e.engine.surface();
                Err(err.into())
            }
        }
    });
    if status == UPRES_PANIC && !reset.is_null() {
        // The engine may be half-way through a frame: start over from an empty state.
        let _ = catch_unwind(AssertUnwindSafe(|| {
            // SAFETY: `reset` is the caller's live handle (checked non-null above).
            let e = unsafe { &mut *reset };
            let fresh = Engine::with_state(e.engine.params().clone(), State::default());
            if let Ok(fresh) = fresh {
                e.engine = fresh;
            }
            e.surface = SurfaceFrame::default();
        }));
    }
    status
}

// ----------------------------------------------------------------------------------------
// Output

/// Writes the number of surface points of the last frame to `*out`.
#[no_mangle]
pub unsafe extern "C" fn upres_engine_point_count(
    engine: *const upres_engine,
    out: *mut usize,
) -> upres_status {
    guard(|| {
        let e = engine_ref(engine)?;
        *out_ptr(out, "out")? = e.surface.len();
        Ok(())
    })
}

/// Number of floats per point of an attribute (3 or 1), 0 for an unknown attribute.
#[no_mangle]
pub extern "C" fn upres_attribute_components(attribute: upres_attribute) -> usize {
    match attribute {
        UPRES_ATTRIBUTE_POSITION | UPRES_ATTRIBUTE_REST | UPRES_ATTRIBUTE_NORMAL => 3,
        UPRES_ATTRIBUTE_WAVE | UPRES_ATTRIBUTE_CURVATURE | UPRES_ATTRIBUTE_AMP => 1,
        _ => 0,
    }
}

/// Copies a float attribute of the last frame's surface into `out`, which holds `len`
/// floats: `point_count * upres_attribute_components(attribute)` floats are written (3 per
/// point interleaved x y z for vectors). `out` may be NULL when nothing is to be written.
#[no_mangle]
pub unsafe extern "C" fn upres_engine_copy_attribute(
    engine: *const upres_engine,
    attribute: upres_attribute,
    out: *mut f32,
    len: usize,
) -> upres_status {
    guard(|| {
        let e = engine_ref(engine)?;
        let s = &e.surface;
        let comps = upres_attribute_components(attribute);
        if comps == 0 {
            return Err(fail(
                UPRES_INVALID_INPUT,
                format!("unknown attribute {attribute}"),
            ));
        }
        let need = elements(s.len(), comps, "out")?;
        let dst = output(out, len, need, "out")?;
        let vectors = match attribute {
            UPRES_ATTRIBUTE_POSITION => Some(&s.positions),
            UPRES_ATTRIBUTE_REST => Some(&s.rest),
            UPRES_ATTRIBUTE_NORMAL => Some(&s.normals),
            _ => None,
        };
        if let Some(v) = vectors {
            for (d, x) in dst.chunks_exact_mut(3).zip(v) {
                d.copy_from_slice(x.as_slice());
            }
        } else {
            let src = match attribute {
                UPRES_ATTRIBUTE_WAVE => &s.wave,
                UPRES_ATTRIBUTE_CURVATURE => &s.curvature,
                _ => &s.amp,
            };
            dst.copy_from_slice(src);
        }
        Ok(())
    })
}

/// Copies the stable point ids of the last frame's surface (`point_count` values) into
/// `out`, which holds `len` values. A point keeps its id from frame to frame; new points get
/// fresh ids. `out` may be NULL when there are no points.
#[no_mangle]
pub unsafe extern "C" fn upres_engine_copy_ids(
    engine: *const upres_engine,
    out: *mut u64,
    len: usize,
) -> upres_status {
    guard(|| {
        let e = engine_ref(engine)?;
        let dst = output(out, len, e.surface.len(), "out")?;
        dst.copy_from_slice(&e.surface.ids);
        Ok(())
    })
}

/// Writes statistics of the last frame to `*out`.
#[no_mangle]
pub unsafe extern "C" fn upres_engine_stats(
    engine: *const upres_engine,
    out: *mut upres_stats,
) -> upres_status {
    guard(|| {
        let e = engine_ref(engine)?;
        let out = out_ptr(out, "out")?;
        let st = e.engine.stats();
        let state = e.engine.state();
        *out = upres_stats {
            frames_done: state.frames_done,
            time: state.time,
            surface_points: e.surface.len() as u64,
            coarse_particles: st.coarse_particles as u64,
            initialized: st.initialized as u32,
            iterations: st.iterations,
            substeps: st.substeps,
            seconds: st.total,
        };
        Ok(())
    })
}

/// Writes the quality measures of the last frame to `*out`, measured against that frame's
/// coarse particles: `positions` holds the `3 * count` floats given to the last
/// `upres_engine_step` (the engine keeps no copy). It costs about a tenth of a step; call it
/// only when the measures are wanted.
#[no_mangle]
pub unsafe extern "C" fn upres_engine_qa(
    engine: *const upres_engine,
    positions: *const f32,
    count: usize,
    out: *mut upres_qa,
) -> upres_status {
    guard(|| {
        let e = engine_ref(engine)?;
        let out = out_ptr(out, "out")?;
        let n3 = elements(count, 3, "positions")?;
        let pos = input(positions, n3, "positions")?;
        if count == 0 {
            return Err(fail(UPRES_INVALID_INPUT, "the frame has no particles"));
        }
        if let Some(k) = pos.iter().position(|v| !v.is_finite()) {
            return Err(fail(
                UPRES_INVALID_INPUT,
                format!("particle {} has a non-finite position", k / 3),
            ));
        }
        let frame = CoarseFrame::from_positions(vec3s(pos));
        let q = e.engine.qa(&frame);
        *out = upres_qa {
            points: q.points as u64,
            births: q.births as u64,
            deletions: q.deletions as u64,
            coarse_distance: q.coarse_distance.into(),
            closer_than_0_4: q.closer_than_0_4,
            farther_than_1_5: q.farther_than_1_5,
            phi: q.phi.into(),
            spacing_mean_lf: q.spacing_mean_lf,
            spacing_cv: q.spacing_cv,
            wave_rms: q.wave_rms,
            wave_p99: q.wave_p99,
            at_wave_clamp: q.at_wave_clamp,
            above_half_clamp: q.above_half_clamp,
            at_velocity_clamp: q.at_velocity_clamp,
            seeded: q.seeded,
            patch_offset: q.patch_offset,
        };
        Ok(())
    })
}

// ----------------------------------------------------------------------------------------
// Checkpoints

fn io_failure(path: &Path, action: &str, e: std::io::Error) -> Failure {
    fail(UPRES_IO, format!("cannot {action} {}: {e}", path.display()))
}

/// Writes the engine's state and parameters to the checkpoint file `path` (UTF-8), through a
/// temporary file renamed into place (a failed write leaves an existing file intact).
#[no_mangle]
pub unsafe extern "C" fn upres_engine_save_file(
    engine: *const upres_engine,
    path: *const c_char,
) -> upres_status {
    guard(|| {
        let e = engine_ref(engine)?;
        let path = Path::new(c_str(path, "path")?);
        let bytes = crate::state::to_bytes(e.engine.state(), e.engine.params());
        crate::io::atomic::write_atomic(path, |w| {
            use std::io::Write;
            w.write_all(&bytes)
                .map_err(|err| crate::io::IoError::os(path, "write the checkpoint", err))
        })
        .map_err(|err: crate::io::IoError| fail(UPRES_IO, err.to_string()))
    })
}

/// Writes the size in bytes of the engine's checkpoint (as `upres_engine_save_bytes` writes
/// it now) to `*out`.
#[no_mangle]
pub unsafe extern "C" fn upres_engine_state_size(
    engine: *const upres_engine,
    out: *mut usize,
) -> upres_status {
    guard(|| {
        let e = engine_ref(engine)?;
        let out = out_ptr(out, "out")?;
        *out = crate::state::to_bytes(e.engine.state(), e.engine.params()).len();
        Ok(())
    })
}

/// Serializes the engine's state and parameters into `buf` of `len` bytes and writes the
/// number of bytes used to `*out_written`. `UPRES_BUFFER_TOO_SMALL` when `len` is less than
/// `upres_engine_state_size`.
#[no_mangle]
pub unsafe extern "C" fn upres_engine_save_bytes(
    engine: *const upres_engine,
    buf: *mut u8,
    len: usize,
    out_written: *mut usize,
) -> upres_status {
    guard(|| {
        let e = engine_ref(engine)?;
        let out_written = out_ptr(out_written, "out_written")?;
        let bytes = crate::state::to_bytes(e.engine.state(), e.engine.params());
        let dst = output(buf, len, bytes.len(), "buf")?;
        dst.copy_from_slice(&bytes);
        *out_written = bytes.len();
        Ok(())
    })
}

fn restore(bytes: &[u8], out: *mut *mut upres_engine) -> Res<()> {
    let out = out_ptr(out, "out")?;
    let (state, params) = crate::state::from_bytes(bytes)?;
    let engine = Engine::with_state(params, state)?;
    new_handle(engine, out);
    Ok(())
}

/// Creates an engine from a checkpoint file (written by `upres_engine_save_file` or the
/// command-line program): its parameters and state; the next step continues the sequence.
/// Colliders are not part of a checkpoint: set them again. `UPRES_IO` when the file cannot
/// be read, `UPRES_STATE` when it is not a valid checkpoint.
#[no_mangle]
pub unsafe extern "C" fn upres_engine_load_file(
    path: *const c_char,
    out: *mut *mut upres_engine,
) -> upres_status {
    guard(|| {
        let path = Path::new(c_str(path, "path")?);
        if out.is_null() {
            return Err(null("out"));
        }
        let bytes = std::fs::read(path).map_err(|e| io_failure(path, "read the checkpoint", e))?;
        restore(&bytes, out).map_err(|mut f| {
            f.message = format!("{}: {}", path.display(), f.message);
            f
        })
    })
}

/// Creates an engine from a checkpoint held in memory (`len` bytes at `buf`, as written by
/// `upres_engine_save_bytes`). `UPRES_STATE` when the bytes are not a valid checkpoint.
#[no_mangle]
pub unsafe extern "C" fn upres_engine_load_bytes(
    buf: *const u8,
    len: usize,
    out: *mut *mut upres_engine,
) -> upres_status {
    guard(|| {
        let bytes = input(buf, len, "buf")?;
        restore(bytes, out)
    })
}
