//! The hidden `__vdb-fixture` subcommand (cargo feature `test-hooks`, on only in test
//! builds): writes the VDB fixtures of `tests/vdb.rs` through the OpenVDB bridge.

use super::error::{CliError, Exit};
use super::formats::vdb::write_err;
use crate::vdb as bridge;
use crate::vdb::shim::{self, LevelSet};
use clap::{Args, ValueEnum};
use std::path::PathBuf;
use upres::io::ply::read_coarse_ply;
use upres::levelset::NarrowBand;
use upres::Vec3;

/// Fixture kinds of `__vdb-fixture` (tests only).
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum FixtureKind {
    /// Houdini-style VDB points from a PLY (--from): see [`fixture`].
    HoudiniPoints,
    /// The first point grid of --from with attribute --attr renamed to `<attr>_renamed`
    /// (e.g. a grid without `P`).
    RenameAttr,
    /// The first point grid of --from plus a vec3i attribute --attr.
    AddVec3i,
    /// The first point grid of --from plus a float attribute --attr of a codec OpenVDB does
    /// not register by default ("float_fxpt16").
    AddUnregistered,
    /// A narrow-band sphere level set (grid `surface`) computed analytically.
    Sphere,
}

/// Arguments of the hidden `__vdb-fixture`.
#[derive(Args, Debug, Clone)]
pub(crate) struct FixtureArgs {
    /// What to write.
    #[arg(value_enum)]
    pub(crate) kind: FixtureKind,
    /// Output file.
    pub(crate) out: PathBuf,
    /// Source file.
    #[arg(long)]
    pub(crate) from: Option<PathBuf>,
    /// Attribute name.
    #[arg(long)]
    pub(crate) attr: Option<String>,
    /// Voxel size.
    #[arg(long, default_value_t = 0.05)]
    pub(crate) voxel: f64,
    /// Sphere radius.
    #[arg(long, default_value_t = 1.0)]
    pub(crate) radius: f32,
    /// Sphere centre "x,y,z".
    #[arg(long, default_value = "0,0,0")]
    pub(crate) center: String,
    /// Half-width in voxels.
    #[arg(long, default_value_t = 3.0)]
    pub(crate) half_width: f32,
    /// Position codec of houdini-points (fxpt16, fxpt8 or null).
    #[arg(long, default_value = "fxpt16")]
    pub(crate) codec: String,
}

/// The narrow band of a sphere, computed analytically: voxels within `half_width` voxels of
/// the surface, signed distance |x − c| − r (inside negative).
pub(crate) fn sphere_band(center: Vec3, radius: f32, voxel: f32, half_width: f32) -> NarrowBand {
    let bg = half_width * voxel;
    let reach = ((radius + bg) / voxel).ceil() as i32 + 1;
    let c = center / voxel;
    let (ci, cj, ck) = (c.x.round() as i32, c.y.round() as i32, c.z.round() as i32);
    let mut voxels = Vec::new();
    for i in ci - reach..=ci + reach {
        for j in cj - reach..=cj + reach {
            for k in ck - reach..=ck + reach {
                let x = Vec3::new(i as f32, j as f32, k as f32) * voxel;
                let d = (x - center).norm() - radius;
                if d.abs() < bg {
                    voxels.push(([i, j, k], d));
                }
            }
        }
    }
    NarrowBand::from_voxels(voxel, half_width, voxels).expect("unique voxels within the band")
}

/// `__vdb-fixture` (tests only). `houdini-points` mirrors what Houdini's "Convert VDB Points"
/// SOP writes from a FLIP cache with its defaults: one PointDataGrid named `points`, `P`
/// compressed with 16-bit fixed point (`fxpt16`), `v` as `vec3s` and `pscale` as `float`
/// without value compression (codec `null`), `id` as `int32`; here with a given voxel size
/// (Houdini's "voxel size only" mode) and a translated transform so that index and world
/// space differ.
pub(crate) fn fixture(a: &FixtureArgs) -> Result<(), CliError> {
    let bad = |m: String| CliError::new(Exit::Usage, m);
    let fail = |e: shim::VdbError| CliError::new(Exit::DataErr, e);
    let from = || {
        a.from
            .clone()
            .ok_or_else(|| bad("--from is required".into()))
    };
    let attr = || {
        a.attr
            .clone()
            .ok_or_else(|| bad("--attr is required".into()))
    };
    match a.kind {
        FixtureKind::HoudiniPoints => {
            let c = read_coarse_ply(&from()?, None).map_err(CliError::read)?;
            let v = c
                .velocities
                .clone()
                .unwrap_or_else(|| vec![Vec3::zeros(); c.len()]);
            let ids: Vec<i32> = match &c.ids {
                Some(ids) => ids.iter().map(|&i| i as i32).collect(),
                None => (0..c.len() as i32).collect(),
            };
            let pscale: Vec<f32> = (0..c.len()).map(|i| 0.5 + 0.001 * i as f32).collect();
            let codec = match a.codec.as_str() {
                "null" => shim::PosCodec::Null,
                "fxpt8" => shim::PosCodec::Fxpt8,
                "fxpt16" => shim::PosCodec::Fxpt16,
                c => return Err(bad(format!("unknown codec {c}"))),
            };
            bridge::write_vdb_atomic(&a.out, |tmp| {
                shim::write_points(
                    tmp,
                    &shim::PointsOut {
                        grid_name: "points",
                        positions: &c.positions,
                        codec,
                        voxel_size: Some(a.voxel),
                        points_per_voxel: 8,
                        translation: [0.3, -1.7, 12.5],
                        attrs: vec![
                            ("v", shim::AttrData::Vec3(&v)),
                            ("id", shim::AttrData::I32(&ids)),
                            ("pscale", shim::AttrData::F32(&pscale)),
                        ],
                        meta: Vec::new(),
                    },
                )
                .map(|_| ())
            })
            .map_err(write_err)
        }
        FixtureKind::RenameAttr => {
            let name = attr()?;
            shim::rename_attribute(&from()?, &name, &format!("{name}_renamed"), &a.out)
                .map_err(fail)
        }
        FixtureKind::AddVec3i => {
            shim::add_vec3i_attribute(&from()?, &attr()?, &a.out).map_err(fail)
        }
        FixtureKind::AddUnregistered => {
            shim::add_unregistered_attribute(&from()?, &attr()?, &a.out).map_err(fail)
        }
        FixtureKind::Sphere => {
            let c: Vec<f32> = a
                .center
                .split(',')
                .map(|s| s.trim().parse::<f32>())
                .collect::<Result<_, _>>()
                .map_err(|e| bad(format!("--center: {e}")))?;
            if c.len() != 3 {
                return Err(bad("--center needs x,y,z".into()));
            }
            let band = sphere_band(
                Vec3::new(c[0], c[1], c[2]),
                a.radius,
                a.voxel as f32,
                a.half_width,
            );
            let mut ls = LevelSet::from_band(a.voxel, &band).map_err(fail)?;
            ls.set_meta("upres_half_width", &a.half_width.to_string())
                .map_err(fail)?;
            bridge::write_levelsets(&a.out, &[&ls], &bridge::standard_meta(None)).map_err(write_err)
        }
    }
}
