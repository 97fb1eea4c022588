//! `upres convert` (feature `vdb`): a particle file from PLY to VDB points or back.

use super::error::CliError;
use super::formats;
use clap::Args;
use std::path::PathBuf;
use std::time::Instant;
use upres::io::atomic::ensure_not_input;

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
