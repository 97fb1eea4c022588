//! The level sets and meshes of a frame: the coarse surface, the narrow band of the surface
//! points, OpenVDB's grid and mesh of it, and their files.

use super::errors::write_err;
use crate::cli::error::{CliError, Exit};
use crate::cli::surfacing::{Closure, LevelSetTargets, OutputTimes};
use crate::vdb::shim::{self, LevelSet, Mesh};
use crate::vdb::{self as bridge, mesh};
use std::path::Path;
use std::time::Instant;
use upres::io::atomic::ensure_not_input;
use upres::levelset::{LevelSetSettings, NarrowBand};
use upres::obstacles::Solids;
use upres::Resolved;
use upres::{CoarseFrame, SurfaceFrame};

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
        "level set: {} voxels from {} surface points ({} on seams) and {} coarse samples in \
         {:.2} s",
        stats.voxels,
        stats.surface_points,
        stats.seam_points,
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

/// The level-set and mesh outputs of a frame: the band of `surface` closed and cut by
/// `closure`, as an OpenVDB level set, written to `targets.levelset` and meshed to
/// `targets.mesh`; `inputs` are never overwritten.
pub(crate) fn write_levelset_outputs(
    targets: LevelSetTargets<'_>,
    frame: i64,
    surface: &SurfaceFrame,
    closure: &Closure,
    res: &Resolved,
    inputs: &[&Path],
    t: &mut OutputTimes,
) -> Result<(), CliError> {
    let o = targets.opts;
    let ctx = |e: CliError| e.context(format!("frame {frame}"));
    let t0 = Instant::now();
    let (voxel, half_width) = o.band_size(res);
    let settings = LevelSetSettings {
        keep_specks: o.keep_specks,
        ..band_settings(res, &o.obstacles, closure.colliders, voxel, half_width)
    };
    let band = build_band(surface, closure.coarse, &settings).map_err(ctx)?;
    if o.measure_offset {
        t.surface_offset = closure.coarse.filter(|c| !c.is_empty()).map(|c| {
            upres::qa::surface_offset(&band, c, res.lambda_c, &o.obstacles, closure.colliders)
        });
    }
    let t_grid = Instant::now();
    let mut ls = LevelSet::from_band(voxel as f64, &band)
        .map_err(|e| ctx(CliError::new(Exit::Software, format!("level set: {e}"))))?;
    log::debug!(
        "frame {frame}: band {:.2} s, OpenVDB grid (set voxels, flood fill, prune) {:.2} s",
        t_grid.duration_since(t0).as_secs_f64(),
        t_grid.elapsed().as_secs_f64()
    );
    ls.set_meta("upres_half_width", &half_width.to_string())
        .map_err(|e| ctx(CliError::new(Exit::Software, e)))?;
    t.levelset = t0.elapsed().as_secs_f64();
    // Safe points for SIGINT / SIGTERM (the frame is abandoned).
    crate::cli::signals::check()?;
    if let Some(p) = targets.levelset {
        let out = p.format(frame);
        let t1 = Instant::now();
        ensure_not_input(&out, inputs.iter().copied()).map_err(|e| ctx(CliError::write(e)))?;
        let coarse_ls = match closure.coarse.filter(|_| o.coarse_grid) {
            Some(c) if !c.is_empty() => Some(
                coarse_surface(&c.positions, res, voxel, half_width).map_err(|e| {
                    ctx(CliError::new(
                        Exit::Software,
                        format!("coarse level set: {e}"),
                    ))
                })?,
            ),
            _ => None,
        };
        let mut grids = vec![&ls];
        if let Some(c) = &coarse_ls {
            grids.push(c);
        }
        bridge::write_levelsets(&out, &grids, &bridge::standard_meta(Some(frame)))
            .map_err(|e| ctx(write_err(e)))?;
        t.write += t1.elapsed().as_secs_f64();
        log::debug!(
            "frame {frame}: level set file {:.2} s",
            t1.elapsed().as_secs_f64()
        );
    }
    if let Some(p) = targets.mesh {
        crate::cli::signals::check()?;
        let out = p.format(frame);
        let t1 = Instant::now();
        ensure_not_input(&out, inputs.iter().copied()).map_err(|e| ctx(CliError::write(e)))?;
        let m = mesh_of(&ls, o.adaptivity).map_err(ctx)?;
        t.mesh = t1.elapsed().as_secs_f64();
        let t2 = Instant::now();
        mesh::write_mesh(&out, &m).map_err(|e| ctx(CliError::write(e)))?;
        t.write += t2.elapsed().as_secs_f64();
        log::debug!(
            "frame {frame}: mesh {} vertices, {} quads, {} triangles: volumeToMesh {:.2} s, \
             file {:.2} s",
            m.positions.len(),
            m.quads.len(),
            m.tris.len(),
            t.mesh,
            t2.elapsed().as_secs_f64()
        );
    }
    Ok(())
}
