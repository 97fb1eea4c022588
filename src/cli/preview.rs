//! `upres preview` (feature `vdb`): a level set rendered to a PNG with OpenVDB's ray tracer,
//! and the camera and PNG helpers `upres demo` shares.

use super::error::{CliError, Exit};
use super::formats::vdb::{read_err, require_vdb};
use crate::vdb::shim;
use clap::Args;
use std::path::{Path, PathBuf};
use std::time::Instant;
use upres::io::atomic::{ensure_not_input, write_atomic};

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
