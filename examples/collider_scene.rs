//! A dam break in a shallow pool running into a static sphere, simulated by the built-in
//! solver, for checking the level set's contact line at a solid given two ways: as an
//! obstacle of the parameter file, or as a VDB collider.
//!
//! `cargo run --release --example collider_scene -- OUT_DIR [RESOLUTION] [FRAMES]`
//! (defaults 32 and 120) writes `OUT_DIR/coarse/coarse.NNNN.ply` (frame 1 is the initial
//! state), `OUT_DIR/params_solid.json` (the tank and the sphere as obstacles) and
//! `OUT_DIR/params_collider.json` (the tank only: give the sphere as `--colliders`), and
//! prints the sphere. Then, in OUT_DIR (λc = 1/32 at resolution 32, level-set voxel λc/8):
//!
//! ```text
//! /usr/bin/python3 -c "import pyopenvdb as v; v.write('col.vdb', grids=[v.createLevelSetSphere(
//!     radius=0.16, center=(0.6, 0.18, 0.5), voxelSize=0.00390625, halfWidth=3.0)])"
//! upres run 'coarse/coarse.$F4.ply' --params params_collider.json --colliders col.vdb \
//!     --levelset-out 'vdb/ls.$F4.vdb'
//! upres run 'coarse/coarse.$F4.ply' --params params_solid.json --levelset-out 'solid/ls.$F4.vdb'
//! ```

use std::path::PathBuf;
use upres::obstacles::ObstacleSpec;
use upres::sim::{Liquid, SceneSpec, Settings, Solver, DEFAULT_FPS};
use upres::Params;

/// The sphere: partly submerged in the pool, in the path of the dam break's wave.
pub const CENTER: [f32; 3] = [0.6, 0.18, 0.5];
/// Its radius.
pub const RADIUS: f32 = 0.16;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let out = PathBuf::from(
        args.first()
            .ok_or("usage: collider_scene OUT_DIR [RES] [FRAMES]")?,
    );
    let res: usize = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(32);
    let frames: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(120);
    let spec = SceneSpec {
        domain_min: [0.0; 3],
        domain_max: [1.0, 0.6, 1.0],
        resolution: res,
        liquid: vec![
            Liquid::Box {
                min: [0.0; 3],
                max: [1.0, 0.12, 1.0],
                velocity: [0.0; 3],
            },
            Liquid::Box {
                min: [0.0; 3],
                max: [0.25, 0.45, 1.0],
                velocity: [0.0; 3],
            },
        ],
        solids: vec![ObstacleSpec::Sphere {
            center: CENTER,
            radius: RADIUS,
        }],
        settings: Settings::default(),
    };
    let mut solver = Solver::new(spec)?;
    let dir = out.join("coarse");
    std::fs::create_dir_all(&dir)?;
    let mut params = Params::with_lambda_c(solver.cell_size());
    params.fps = DEFAULT_FPS;
    params.obstacles = solver.obstacles().to_vec();
    std::fs::write(
        out.join("params_solid.json"),
        serde_json::to_string_pretty(&params)?,
    )?;
    params
        .obstacles
        .retain(|o| matches!(o, ObstacleSpec::Domain { .. }));
    std::fs::write(
        out.join("params_collider.json"),
        serde_json::to_string_pretty(&params)?,
    )?;
    println!(
        "grid {:?}, λc {}, {} particles; sphere centre {CENTER:?} radius {RADIUS}",
        solver.grid_size(),
        solver.cell_size(),
        solver.len()
    );
    for f in 1..=frames {
        let c = if f == 1 {
            solver.frame()
        } else {
            solver.step_frame(1.0 / DEFAULT_FPS)?
        };
        upres::io::ply::write_coarse_ply(&dir.join(format!("coarse.{f:04}.ply")), &c)?;
    }
    println!("{frames} frames in {}", dir.display());
    Ok(())
}
