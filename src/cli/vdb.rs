//! The OpenVDB subcommands of the command line (feature `vdb`): `info`, `preview` and
//! `convert`.

use super::error::{CliError, Exit};
use super::formats::{
    self,
    vdb::{read_err, require_vdb},
};
use crate::vdb::shim;
use clap::Args;
use std::path::{Path, PathBuf};
use std::time::Instant;
use upres::io::atomic::{ensure_not_input, write_atomic};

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
    let c = formats::for_path(&a.input)?.read_coarse(&a.input, a.points_grid.as_deref(), None)?;
    let read = t.elapsed().as_secs_f64();
    formats::for_path(&a.output)?.write_coarse(&a.output, &c)?;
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
