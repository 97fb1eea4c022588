//! Runs a built-in solver scene through the engine and prints the per-frame quality measures.
//!
//! `cargo run --release --example longrun -- SCENE RESOLUTION FRAMES [KEY=VALUE ...]`
//! (SCENE: double-drop, dam-break or pool-drop; KEY=VALUE sets a parameter, JSON values).

use upres::sim::{Preset, SceneSpec, Solver};
use upres::{Engine, Params};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let scene: Preset = args
        .first()
        .map(|s| s.parse().expect("scene"))
        .unwrap_or(Preset::DoubleDrop);
    let res: usize = args
        .get(1)
        .map(|s| s.parse().expect("resolution"))
        .unwrap_or(32);
    let frames: usize = args
        .get(2)
        .map(|s| s.parse().expect("frames"))
        .unwrap_or(100);
    let mut solver = Solver::new(SceneSpec::preset(scene, res)).expect("scene");
    let mut params = Params::with_lambda_c(solver.cell_size());
    params.upres_factor = Some(2.5);
    params.fps = upres::sim::DEFAULT_FPS;
    params.obstacles = solver.obstacles().to_vec();
    let mut v = serde_json::to_value(&params).expect("params");
    for kv in args.iter().skip(3) {
        let (k, val) = kv.split_once('=').expect("KEY=VALUE");
        v[k] = serde_json::from_str(val).unwrap_or(serde_json::Value::String(val.into()));
    }
    let params: Params = serde_json::from_value(v).expect("params");
    let mut engine = Engine::new(params).expect("engine");
    println!(
        "frame points births deaths | dist p1 p10 p50 mean | <0.4 >1.5 | phi p10 p50 p90 | sp cv | rms p99 clamp half vclamp seeded patch"
    );
    for k in 1..=frames {
        let coarse = if k == 1 {
            solver.frame()
        } else {
            solver
                .step_frame(1.0 / upres::sim::DEFAULT_FPS)
                .expect("sim")
        };
        engine.step(&coarse).expect("step");
        let q = engine.qa(&coarse);
        println!(
            "{k:4} {:6} {:5} {:5} | {:.3} {:.3} {:.3} {:.3} | {:.4} {:.4} | {:.3} {:.3} {:.3} | {:.3} {:.3} | {:.4} {:.4} {:.4} {:.4} {:.4} {:.3} {:.4}",
            q.points,
            q.births,
            q.deletions,
            q.coarse_distance.p1,
            q.coarse_distance.p10,
            q.coarse_distance.p50,
            q.coarse_distance.mean,
            q.closer_than_0_4,
            q.farther_than_1_5,
            q.phi.p10,
            q.phi.p50,
            q.phi.p90,
            q.spacing_mean_lf,
            q.spacing_cv,
            q.wave_rms,
            q.wave_p99,
            q.at_wave_clamp,
            q.above_half_clamp,
            q.at_velocity_clamp,
            q.seeded,
            q.patch_offset
        );
    }
}
