//! `upres info` (feature `vdb`): the grids of a `.vdb` file.

use super::error::{CliError, Exit};
use super::formats::vdb::{read_err, require_vdb};
use crate::vdb::shim;
use clap::Args;
use std::path::{Path, PathBuf};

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
