//! The worker's side: the hidden `__vdb-worker JOB` subcommand reads a file with OpenVDB and
//! writes the reply on stdout.

use super::shim::{self, AttrKind, LevelSet, Points, Status, VdbError};
use super::wire::{Out, BLENDER_VELOCITY, ERROR_PREFIX, MAGIC, VERSION};
use super::worker::Job;
use std::io::Write;
use std::path::Path;
use std::process::ExitCode;
use upres::io::bytes::{f32_bytes, vec3_bytes, PutLe};

fn job_points<W: Write>(
    out: &mut Out<W>,
    path: &Path,
    grid: Option<&str>,
    floats: &[String],
    vec3_attrs: &[String],
    optional: &[String],
) -> Result<(), VdbError> {
    let p = Points::read(path, grid)?;
    let name = p.grid_name();
    let n = p.len();
    out.record(b"NAME", name.as_bytes()).map_err(io_err)?;
    out.record(b"NPTS", &(n as u64).to_le_bytes())
        .map_err(io_err)?;
    out.record(b"P   ", &vec3_bytes(&p.positions()?))
        .map_err(io_err)?;
    let vel_attr = match p.attr_kind("v") {
        (AttrKind::None, _) if p.attr_kind(BLENDER_VELOCITY).0 == AttrKind::Vec3 => {
            Some(BLENDER_VELOCITY)
        }
        (AttrKind::None, _) => None,
        (AttrKind::Vec3, _) => Some("v"),
        (_, t) => {
            return Err(VdbError::new(
                Status::Type,
                format!("grid '{name}': velocity attribute 'v' has type {t}, expected vec3s"),
            ))
        }
    };
    if let Some(a) = vel_attr {
        out.record(b"V   ", &vec3_bytes(&p.attr_vec3(a)?))
            .map_err(io_err)?;
        out.record(b"VATR", a.as_bytes()).map_err(io_err)?;
    }
    out.record(b"VOXL", &p.voxel_size().to_le_bytes())
        .map_err(io_err)?;
    let skipped: Vec<shim::AttrInfo> = p
        .attributes()?
        .into_iter()
        .filter(|a| a.kind == AttrKind::Skipped)
        .collect();
    if !skipped.is_empty() {
        let j = serde_json::to_vec(&skipped)
            .map_err(|e| VdbError::new(Status::Other, e.to_string()))?;
        out.record(b"SKIP", &j).map_err(io_err)?;
    }
    match p.attr_kind("id") {
        (AttrKind::None, _) => {}
        (AttrKind::Int32 | AttrKind::Int64, _) => {
            let ids = p.attr_int("id")?;
            let mut rec = Vec::with_capacity(8 * ids.len());
            ids.iter().for_each(|&x| rec.put_i64(x));
            out.record(b"ID  ", &rec).map_err(io_err)?
        }
        (_, t) => {
            return Err(VdbError::new(
                Status::Type,
                format!("grid '{name}': attribute 'id' has type {t}, expected int32 or int64"),
            ))
        }
    }
    for (names, comps) in [(floats, 1u32), (vec3_attrs, 3u32)] {
        for a in names {
            if optional.contains(a) && p.attr_kind(a).0 == AttrKind::None {
                continue;
            }
            let data = if comps == 1 {
                f32_bytes(&p.attr_f32(a)?)
            } else {
                vec3_bytes(&p.attr_vec3(a)?)
            };
            let mut rec = Vec::with_capacity(8 + a.len() + data.len());
            rec.put_u32(a.len() as u32);
            rec.extend_from_slice(a.as_bytes());
            rec.put_u32(comps);
            rec.extend_from_slice(&data);
            out.record(b"ATTR", &rec).map_err(io_err)?;
        }
    }
    Ok(())
}

fn io_err(e: std::io::Error) -> VdbError {
    VdbError::new(Status::Other, format!("cannot send the data: {e}"))
}

/// Reads the level set a collider / preview uses, with the checks both need.
/// Without a grid name: the grid `surface` when there is one, else the first level set.
fn read_levelset(
    path: &Path,
    grid: Option<&str>,
) -> Result<(LevelSet, shim::LevelSetInfo), VdbError> {
    let ls = match grid {
        Some(g) => LevelSet::read(path, Some(g))?,
        None => match LevelSet::read(path, Some("surface")) {
            Ok(ls) => ls,
            Err(e) if e.status == Status::Key || e.status == Status::Type => {
                LevelSet::read(path, None)?
            }
            Err(e) => return Err(e),
        },
    };
    let info = ls.info()?;
    let name = ls.name();
    if !info.is_level_set {
        return Err(VdbError::new(
            Status::Type,
            format!("grid '{name}' is a float grid but not of class level set"),
        ));
    }
    if info.bbox.is_none() {
        return Err(VdbError::new(
            Status::Value,
            format!("level set '{name}' has no active voxels"),
        ));
    }
    Ok((ls, info))
}

fn job_collider<W: Write>(
    out: &mut Out<W>,
    path: &Path,
    grid: Option<&str>,
    pad: u32,
    reach: f64,
    max_voxels: u64,
) -> Result<(), VdbError> {
    let (mut ls, info) = read_levelset(path, grid)?;
    let name = ls.name();
    if !info.axis_aligned {
        return Err(VdbError::new(
            Status::Type,
            format!(
                "level set '{name}' has a rotated, sheared, non-uniform or non-linear transform: \
                 colliders need an axis-aligned uniform voxel grid"
            ),
        ));
    }
    // A narrow band knows the distance only within it: widened to `reach`.
    ls.widen(reach)?;
    let info = ls.info()?;
    let (lo, hi) = info.bbox.expect("checked");
    let pad = pad as i64;
    let min: [i64; 3] = std::array::from_fn(|k| lo[k] as i64 - pad);
    let dims: [u64; 3] = std::array::from_fn(|k| (hi[k] as i64 + pad - min[k] + 1) as u64);
    let total = dims[0].saturating_mul(dims[1]).saturating_mul(dims[2]);
    if total > max_voxels || min.iter().any(|&m| m < i32::MIN as i64) {
        return Err(VdbError::new(
            Status::Value,
            format!(
                "level set '{name}' spans {}x{}x{} voxels ({total}), more than the {max_voxels} a \
                 dense collider may have: use a coarser voxel size for the collider",
                dims[0], dims[1], dims[2]
            ),
        ));
    }
    let min32 = [min[0] as i32, min[1] as i32, min[2] as i32];
    let dims32 = [dims[0] as u32, dims[1] as u32, dims[2] as u32];
    let values = ls.dense(min32, dims32)?;
    let vs = info.voxel_size;
    let mut h = Vec::with_capacity(48);
    h.put_f64(vs);
    for (o, m) in info.origin.iter().zip(min) {
        h.put_f64(o + vs * m as f64);
    }
    h.put_u32(info.background.to_bits());
    for d in dims32 {
        h.put_u32(d);
    }
    out.record(b"NAME", name.as_bytes()).map_err(io_err)?;
    out.record(b"DHDR", &h).map_err(io_err)?;
    out.record(b"DENS", &f32_bytes(&values)).map_err(io_err)
}

fn job_render<W: Write>(
    out: &mut Out<W>,
    path: &Path,
    grid: Option<&str>,
    width: u32,
    height: u32,
    camera: &shim::Camera,
) -> Result<(), VdbError> {
    let (ls, _) = read_levelset(path, grid)?;
    let rgb = ls.render(width, height, None, camera)?;
    let mut img = Vec::with_capacity(8 + rgb.len());
    img.put_u32(width);
    img.put_u32(height);
    img.extend_from_slice(&rgb);
    out.record(b"NAME", ls.name().as_bytes()).map_err(io_err)?;
    out.record(b"IMG ", &img).map_err(io_err)
}

fn execute<W: Write>(job: &Job, w: W) -> Result<(), VdbError> {
    let mut out = Out { w };
    out.w.write_all(MAGIC).map_err(io_err)?;
    out.w.write_all(&VERSION.to_le_bytes()).map_err(io_err)?;
    match job {
        Job::Points {
            path,
            grid,
            floats,
            vec3s,
            optional,
        } => job_points(&mut out, path, grid.as_deref(), floats, vec3s, optional)?,
        Job::Collider {
            path,
            grid,
            pad,
            reach,
            max_voxels,
        } => job_collider(&mut out, path, grid.as_deref(), *pad, *reach, *max_voxels)?,
        Job::Info { path, check } => {
            let info = shim::file_info(path, *check)?;
            let j = serde_json::to_vec(&info)
                .map_err(|e| VdbError::new(Status::Other, e.to_string()))?;
            out.record(b"JSON", &j).map_err(io_err)?;
        }
        Job::Render {
            path,
            grid,
            width,
            height,
            camera,
        } => job_render(&mut out, path, grid.as_deref(), *width, *height, camera)?,
    }
    out.record(b"END!", &[]).map_err(io_err)?;
    out.w.flush().map_err(io_err)
}

/// Entry point of the hidden `__vdb-worker JOB` subcommand (JOB is JSON).
pub(crate) fn worker_main(job_json: &str) -> ExitCode {
    let job: Job = match serde_json::from_str(job_json) {
        Ok(j) => j,
        Err(e) => {
            eprintln!("{ERROR_PREFIX}Value: bad worker job: {e}");
            return ExitCode::from(64);
        }
    };
    // Nothing may reach stdout before the reply: the reply goes to a buffered stdout lock.
    let stdout = std::io::stdout();
    let w = std::io::BufWriter::with_capacity(1 << 20, stdout.lock());
    match execute(&job, w) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let one_line = e.message.replace('\n', " ");
            eprintln!("{ERROR_PREFIX}{:?}: {one_line}", e.status);
            ExitCode::from(65)
        }
    }
}
