//! The OpenVDB side of the command line (feature `vdb`): reading `.vdb` caches and colliders,
//! the level sets and meshes written per frame, and the subcommands `info`, `preview` and
//! `convert`.

use super::error::{CliError, Exit};
use crate::vdb::mesh;
use crate::vdb::shim::{self, LevelSet, Mesh};
use crate::vdb::worker::ReadError;
use crate::vdb::{self as bridge, WriteError};
use clap::Args;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;
use upres::io::atomic::{ensure_not_input, write_atomic};
use upres::io::pattern::FramePattern;
use upres::io::ply::{read_coarse_ply, read_surface_ply, write_coarse_ply};
use upres::levelset::{LevelSetSettings, NarrowBand};
use upres::obstacles::{Sdf, Solids};
use upres::Resolved;
use upres::{CoarseFrame, SurfaceFrame};

/// A read failure as a CLI error (66 missing, 65 unusable or damaged, 70 internal).
pub(crate) fn read_err(e: ReadError) -> CliError {
    let exit = match &e {
        ReadError::Missing(_) | ReadError::Os(_) => Exit::NoInput,
        ReadError::Unusable(_) | ReadError::Corrupt(_) => Exit::DataErr,
        ReadError::Internal(_) => Exit::Software,
    };
    CliError::new(exit, e)
}

/// A write failure as a CLI error (73 cannot create, 74 I/O, 70 for data OpenVDB refused).
pub(crate) fn write_err(e: WriteError) -> CliError {
    match e {
        WriteError::Io(e) => CliError::write(e),
        WriteError::Vdb(v) => {
            let exit = match v.status {
                shim::Status::Io => Exit::CantCreat,
                _ => Exit::Software,
            };
            CliError::new(exit, v)
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Inputs

/// Reads one coarse frame from a PLY or a VDB points file (by extension).
pub(crate) fn read_coarse_frame(
    path: &Path,
    points_grid: Option<&str>,
    mask: Option<&str>,
) -> Result<CoarseFrame, CliError> {
    if bridge::is_vdb(path) {
        bridge::read_coarse_points(path, points_grid, mask).map_err(read_err)
    } else {
        read_coarse_ply(path, mask).map_err(CliError::read)
    }
}

/// Reads surface points (positions and normals required) from a PLY written by `upres run`
/// or a VDB point grid with `N` (and optionally `rest`, `wave`, `curvature`, `amp`, `id`).
pub(crate) fn read_surface_frame(
    path: &Path,
    points_grid: Option<&str>,
) -> Result<SurfaceFrame, CliError> {
    if !bridge::is_vdb(path) {
        return read_surface_ply(path).map_err(CliError::read);
    }
    bridge::read_surface_points(path, points_grid).map_err(read_err)
}

/// Colliders of a run: none, one static level set, or one per frame.
pub(crate) enum Colliders {
    /// No VDB collider.
    None,
    /// One file for every frame.
    Static(Arc<dyn Sdf>, PathBuf),
    /// A file per frame.
    PerFrame(FramePattern),
}

impl Colliders {
    /// From `--colliders`: a pattern with a frame token, or one file.
    pub(crate) fn from_arg(arg: Option<&str>) -> Result<Colliders, CliError> {
        let Some(a) = arg else {
            return Ok(Colliders::None);
        };
        let pat = FramePattern::parse(a).map_err(CliError::read)?;
        if pat.has_token() {
            return Ok(Colliders::PerFrame(pat));
        }
        let p = PathBuf::from(a);
        require_vdb(&p, "--colliders")?;
        let t = Instant::now();
        let sdf =
            bridge::read_collider(&p, None).map_err(|e| read_err(e).context("--colliders"))?;
        log::info!(
            "static collider {} read in {:.2} s",
            p.display(),
            t.elapsed().as_secs_f64()
        );
        Ok(Colliders::Static(sdf, p))
    }

    /// The colliders of `frame` (empty with none).
    pub(crate) fn for_frame(&self, frame: i64) -> Result<Vec<Arc<dyn Sdf>>, CliError> {
        match self {
            Colliders::None => Ok(Vec::new()),
            Colliders::Static(s, _) => Ok(vec![s.clone()]),
            Colliders::PerFrame(p) => {
                let path = p.format(frame);
                require_vdb(&path, "--colliders")?;
                let sdf = bridge::read_collider(&path, None)
                    .map_err(|e| read_err(e).context(format!("frame {frame}: collider")))?;
                Ok(vec![sdf])
            }
        }
    }

    /// The collider files (to keep outputs off them).
    pub(crate) fn paths(&self, frames: &[i64]) -> Vec<PathBuf> {
        match self {
            Colliders::PerFrame(p) => frames.iter().map(|&f| p.format(f)).collect(),
            Colliders::Static(_, p) => vec![p.clone()],
            Colliders::None => Vec::new(),
        }
    }
}

fn require_vdb(p: &Path, flag: &str) -> Result<(), CliError> {
    if bridge::is_vdb(p) {
        Ok(())
    } else {
        Err(CliError::usage(format!(
            "{flag} {}: expected a .vdb file",
            p.display()
        )))
    }
}

// ---------------------------------------------------------------------------------------------
// The coarse surface, meshes and the level-set construction

/// Spheres of the coarse surface: the middle of the band the up-resed surface lives in
/// (between the inner and outer radii r and R), so before and after differ by detail, not
/// by size.
pub(crate) fn coarse_radius(res: &Resolved) -> f32 {
    0.5 * (res.inner + res.outer)
}

/// Gaussian passes of [`coarse_surface`].
pub(crate) const COARSE_SMOOTH_PASSES: u32 = 1;

/// The coarse particles' surface (grid `coarse`, the demo's "before"), made as an artist makes
/// one from a FLIP cache (VDB from Particles, dilate, erode, smooth): OpenVDB's particle
/// rasterization with spheres of [`coarse_radius`] + λc/4 (λc at the default radii),
/// redistanced and eroded by λc/4 back to the radius (a closing: the dents between particles
/// fill), then one Gaussian pass of its LevelSetFilter.
pub(crate) fn coarse_surface(
    positions: &[upres::Vec3],
    res: &Resolved,
    voxel: f32,
    half_width: f32,
) -> Result<LevelSet, shim::VdbError> {
    let dilation = 0.25 * res.lambda_c;
    let radius = coarse_radius(res).max(1.5 * voxel - dilation);
    LevelSet::from_particles_smooth(
        positions,
        radius,
        dilation,
        COARSE_SMOOTH_PASSES,
        voxel as f64,
        half_width,
    )
}

/// Meshes a level set with outward-facing (counter-clockwise seen from outside) faces and
/// outward unit vertex normals.
pub(crate) fn mesh_of(ls: &LevelSet, adaptivity: f64) -> Result<Mesh, CliError> {
    let mut m = ls
        .mesh(adaptivity)
        .map_err(|e| CliError::new(Exit::Software, format!("mesh: {e}")))?;
    // OpenVDB's faces wind clockwise seen from outside the level set (inside negative).
    mesh::orient_outward(&mut m);
    Ok(m)
}

/// The level-set settings of a run: `res`'s defaults with the run's obstacles and the
/// frame's colliders, the voxel size and the half-width.
pub(crate) fn band_settings(
    res: &Resolved,
    obstacles: &[upres::obstacles::ObstacleSpec],
    colliders: &Solids,
    voxel: f32,
    half_width: f32,
) -> LevelSetSettings {
    LevelSetSettings {
        obstacles: obstacles.to_vec(),
        colliders: colliders.clone(),
        voxel_size: voxel,
        half_width,
        ..LevelSetSettings::from_resolved(res)
    }
}

/// The one call into the level-set construction of the library (`upres::levelset`): the
/// narrow band of the displaced surface, closed with the coarse particles where given.
pub(crate) fn build_band(
    surface: &SurfaceFrame,
    coarse: Option<&CoarseFrame>,
    settings: &LevelSetSettings,
) -> Result<NarrowBand, CliError> {
    let mut settings = settings.clone();
    if surface.rest.len() != surface.len() {
        settings.displaced_normals = false;
    }
    let (band, stats) = upres::levelset::build_level_set_with_stats(surface, coarse, &settings)
        .map_err(|e| CliError::engine(e).context("level set"))?;
    log::debug!(
        "level set: {} voxels from {} surface points and {} coarse samples in {:.2} s",
        stats.voxels,
        stats.surface_points,
        stats.coarse_samples,
        stats.seconds_total
    );
    if stats.specks_removed > 0 || stats.bubbles_filled > 0 {
        log::info!(
            "level set: removed {} specks and filled {} bubbles (components of inside or \
             enclosed outside under half a coarse particle; --keep-specks keeps them)",
            stats.specks_removed,
            stats.bubbles_filled
        );
    }
    Ok(band)
}

// ---------------------------------------------------------------------------------------------
// upres info

/// Arguments of `upres info`.
#[derive(Args, Debug, Clone)]
pub(crate) struct InfoArgs {
    /// A .vdb file.
    #[arg(value_name = "FILE")]
    pub(crate) file: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    pub(crate) json: bool,
    /// Run OpenVDB's level set diagnostics (tools::checkLevelSet) on level-set grids.
    #[arg(long)]
    pub(crate) check: bool,
}

/// A length for display: the shortest decimal of its f32 (voxel sizes are f32 quantities).
fn num(x: f64) -> String {
    format!("{}", x as f32)
}

fn fmt_v3(v: [f64; 3]) -> String {
    if v[0] == v[1] && v[1] == v[2] {
        num(v[0])
    } else {
        format!("({}, {}, {})", num(v[0]), num(v[1]), num(v[2]))
    }
}

/// Text report of a file's grids.
pub(crate) fn info_text(path: &Path, grids: &[shim::GridInfo]) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{}: {} grid{} (read with OpenVDB {})",
        path.display(),
        grids.len(),
        if grids.len() == 1 { "" } else { "s" },
        shim::openvdb_version()
    );
    for g in grids {
        let kind = if g.points.is_some() {
            "PointDataGrid"
        } else if g.background.is_some() {
            "FloatGrid"
        } else {
            "grid"
        };
        let _ = writeln!(s, "grid '{}': {kind} ({})", g.name, g.grid_type);
        let _ = writeln!(s, "  class: {}", g.grid_class);
        let _ = writeln!(
            s,
            "  voxel size: {}{}, index origin at {}",
            fmt_v3(g.voxel_size),
            if g.linear {
                ""
            } else {
                " (non-linear transform)"
            },
            format_args!(
                "({}, {}, {})",
                num(g.origin[0]),
                num(g.origin[1]),
                num(g.origin[2])
            )
        );
        match g.bbox {
            Some((lo, hi)) => {
                let _ = writeln!(
                    s,
                    "  active voxels: {} in index box [{}, {}, {}] .. [{}, {}, {}]",
                    g.active_voxels, lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]
                );
            }
            None => {
                let _ = writeln!(s, "  active voxels: 0 (empty)");
            }
        }
        if let Some(b) = g.background {
            let _ = writeln!(s, "  background: {b}");
        }
        if let Some(n) = g.points {
            let _ = writeln!(s, "  points: {n}");
            for a in &g.attributes {
                let _ = writeln!(
                    s,
                    "  attribute {:<12} {:<8} codec {}{}",
                    a.name,
                    a.value_type,
                    a.codec,
                    match a.kind {
                        shim::AttrKind::Other => " (not readable by upres)",
                        shim::AttrKind::Skipped => {
                            " (skipped: a codec OpenVDB does not know, not read)"
                        }
                        _ => "",
                    }
                );
            }
            let has = |n: &str| g.attributes.iter().any(|a| a.name == n);
            if !has("v") && has(crate::vdb::wire::BLENDER_VELOCITY) {
                let _ = writeln!(
                    s,
                    "  Blender liquid cache: velocities '{}' in mantaflow units, read as \
                     world units per second (x voxel size x 2.5); λc = the voxel size {}",
                    crate::vdb::wire::BLENDER_VELOCITY,
                    num(g.voxel_size[0])
                );
            }
        }
        if let Some(c) = &g.levelset_check {
            let _ = writeln!(
                s,
                "  level set check: {}",
                if c.is_empty() { "valid" } else { c.as_str() }
            );
        }
        let _ = writeln!(s, "  memory: {:.1} MB", g.memory_bytes as f64 / 1e6);
    }
    s
}

/// `upres info`.
pub(crate) fn info(a: &InfoArgs) -> Result<(), CliError> {
    require_vdb(&a.file, "upres info")?;
    let grids = crate::vdb::worker::read_info(&a.file, a.check).map_err(read_err)?;
    if a.json {
        let j = serde_json::json!({ "file": a.file, "grids": grids });
        println!(
            "{}",
            serde_json::to_string_pretty(&j).map_err(|e| CliError::new(Exit::Software, e))?
        );
    } else {
        print!("{}", info_text(&a.file, &grids));
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// upres preview

const CAMERA: &str = "Camera";

/// The camera options of `upres preview` and `upres demo`.
#[derive(Args, Debug, Clone, Default)]
pub(crate) struct CameraArgs {
    /// Camera position, world units (default: in front, to the right and above, far enough
    /// to show the whole surface).
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_point, allow_hyphen_values = true,
          help_heading = CAMERA)]
    pub(crate) eye: Option<[f64; 3]>,
    /// The point the camera looks at (default: the centre of the surface's bounding box).
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_point, allow_hyphen_values = true,
          help_heading = CAMERA)]
    pub(crate) look_at: Option<[f64; 3]>,
    /// Horizontal field of view in degrees, between 1 and 170 (default 44.8, a 50 mm lens on
    /// a 35 mm back).
    #[arg(long, value_name = "DEG", value_parser = parse_fov, help_heading = CAMERA)]
    pub(crate) fov: Option<f64>,
}

impl CameraArgs {
    /// The camera, checked: the eye and the look-at point must differ.
    pub(crate) fn camera(&self) -> Result<shim::Camera, CliError> {
        if let (Some(e), Some(l)) = (self.eye, self.look_at) {
            if e == l {
                return Err(CliError::usage(format!(
                    "--eye and --look-at are the same point ({},{},{}): the camera needs a \
                     direction to look in",
                    e[0], e[1], e[2]
                )));
            }
        }
        Ok(shim::Camera {
            eye: self.eye,
            look_at: self.look_at,
            fov: self.fov,
        })
    }
}

/// Parses "X,Y,Z" (three finite numbers).
fn parse_point(s: &str) -> Result<[f64; 3], String> {
    let bad = || format!("expected three finite numbers X,Y,Z (e.g. 0.5,0.2,-1), got '{s}'");
    let v: Vec<f64> = s
        .split(',')
        .map(|c| c.trim().parse::<f64>().map_err(|_| bad()))
        .collect::<Result<_, _>>()?;
    match v[..] {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok([x, y, z]),
        _ => Err(bad()),
    }
}

/// Parses a field of view in degrees, within (1, 170).
fn parse_fov(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(f) if f.is_finite() && f > 1.0 && f < 170.0 => Ok(f),
        _ => Err(format!(
            "expected a field of view in degrees between 1 and 170 (exclusive), got '{s}'"
        )),
    }
}

/// Arguments of `upres preview`.
#[derive(Args, Debug, Clone)]
pub(crate) struct PreviewArgs {
    /// A .vdb file with a level set.
    #[arg(value_name = "FILE")]
    pub(crate) file: PathBuf,
    /// Output PNG.
    #[arg(long, short = 'o', value_name = "PNG")]
    pub(crate) out: PathBuf,
    /// Level set grid to render (default: `surface`, else the first level set).
    #[arg(long, value_name = "NAME")]
    pub(crate) grid: Option<String>,
    /// Image size.
    #[arg(long, value_name = "WxH", default_value = "640x480")]
    pub(crate) size: String,
    #[command(flatten)]
    pub(crate) camera: CameraArgs,
}

/// Parses "WxH".
pub(crate) fn parse_size(s: &str) -> Result<(u32, u32), CliError> {
    let bad = || {
        CliError::usage(format!(
            "--size '{s}': expected WIDTHxHEIGHT, e.g. 640x480, each between 1 and 16384"
        ))
    };
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let w: u32 = w.trim().parse().map_err(|_| bad())?;
    let h: u32 = h.trim().parse().map_err(|_| bad())?;
    if !(1..=16384).contains(&w) || !(1..=16384).contains(&h) {
        return Err(bad());
    }
    Ok((w, h))
}

/// Encodes RGB8 rows as a PNG file, atomically.
pub(crate) fn write_png(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<(), CliError> {
    write_atomic(path, |w| {
        let mut enc = png::Encoder::new(w, width, height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut wr = enc
            .write_header()
            .map_err(|e| CliError::new(Exit::IoErr, format!("{}: {e}", path.display())))?;
        wr.write_image_data(rgb)
            .map_err(|e| CliError::new(Exit::IoErr, format!("{}: {e}", path.display())))?;
        wr.finish()
            .map_err(|e| CliError::new(Exit::IoErr, format!("{}: {e}", path.display())))
    })
}

impl From<upres::io::IoError> for CliError {
    fn from(e: upres::io::IoError) -> Self {
        CliError::write(e)
    }
}

/// `upres preview`.
pub(crate) fn preview(a: &PreviewArgs, quiet: bool) -> Result<(), CliError> {
    let (w, h) = parse_size(&a.size)?;
    let camera = a.camera.camera()?;
    require_vdb(&a.file, "upres preview")?;
    let ext = a.out.extension().and_then(|e| e.to_str()).unwrap_or("");
    if !ext.eq_ignore_ascii_case("png") {
        return Err(CliError::usage(format!(
            "-o {}: the preview is a PNG file (.png)",
            a.out.display()
        )));
    }
    ensure_not_input(&a.out, [&a.file]).map_err(CliError::write)?;
    let t = Instant::now();
    let (grid, rgb) =
        crate::vdb::worker::render(&a.file, a.grid.as_deref(), w, h, &camera).map_err(read_err)?;
    write_png(&a.out, w, h, &rgb)?;
    if !quiet {
        eprintln!(
            "upres: rendered grid '{grid}' of {} to {} ({w}x{h}) in {:.2} s",
            a.file.display(),
            a.out.display(),
            t.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// upres convert

/// Arguments of `upres convert`.
#[derive(Args, Debug, Clone)]
pub(crate) struct ConvertArgs {
    /// Particle file (.ply with x y z [vx vy vz] [id], or .vdb points with P [v] [id]).
    #[arg(value_name = "IN")]
    pub(crate) input: PathBuf,
    /// Output (.ply or .vdb): the same particles, P/v/id (VDB: grid `points`, P fxpt16).
    #[arg(value_name = "OUT")]
    pub(crate) output: PathBuf,
    /// Point grid of a .vdb input (default: the first PointDataGrid).
    #[arg(long, value_name = "NAME")]
    pub(crate) points_grid: Option<String>,
}

/// `upres convert`.
pub(crate) fn convert(a: &ConvertArgs, quiet: bool) -> Result<(), CliError> {
    let out_ext = a
        .output
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase());
    if !matches!(out_ext.as_deref(), Some("ply" | "vdb")) {
        return Err(CliError::usage(format!(
            "{}: the output must end in .ply or .vdb",
            a.output.display()
        )));
    }
    ensure_not_input(&a.output, [&a.input]).map_err(CliError::write)?;
    let t = Instant::now();
    let c = read_coarse_frame(&a.input, a.points_grid.as_deref(), None)?;
    let read = t.elapsed().as_secs_f64();
    if bridge::is_vdb(&a.output) {
        bridge::write_coarse_points(&a.output, &c, bridge::standard_meta(None))
            .map_err(write_err)?;
    } else {
        write_coarse_ply(&a.output, &c).map_err(CliError::write)?;
    }
    if !quiet {
        let total = t.elapsed().as_secs_f64();
        eprintln!(
            "upres: {} particles from {} to {} in {total:.3} s (read {read:.3} s, write {:.3} s)",
            c.len(),
            a.input.display(),
            a.output.display(),
            total - read
        );
    }
    Ok(())
}
