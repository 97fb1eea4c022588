use upres::{scene, Engine, Params, Vec3};
fn cpu() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap();
    let f: Vec<&str> = s.rsplit(')').next().unwrap().split_whitespace().collect();
    (f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap()) / 100.0
}
fn main() {
    env_logger::init();
    let side: f32 = std::env::args()
        .nth(1)
        .map(|s| s.parse().unwrap())
        .unwrap_or(36.0);
    let k: f32 = std::env::args()
        .nth(2)
        .map(|s| s.parse().unwrap())
        .unwrap_or(2.65);
    let frames: usize = std::env::args()
        .nth(3)
        .map(|s| s.parse().unwrap())
        .unwrap_or(3);
    let f0 = scene::slab(Vec3::zeros(), Vec3::repeat(side), 1.0);
    let mut p = Params::with_lambda_c(1.0);
    p.upres_factor = Some(k);
    if let Ok(v) = std::env::var("IT1") {
        p.iterations_first = v.parse().unwrap();
    }
    let mut e = Engine::new(p).unwrap();
    for i in 0..frames {
        let f = scene::translated(&f0, Vec3::new(0.05 * i as f32, 0.0, 0.0));
        let t = std::time::Instant::now();
        let c0 = cpu();
        e.step(&f).unwrap();
        println!("cpu seconds {:.2}", cpu() - c0);
        let st = e.stats();
        println!("frame {i}: coarse {} surface {} total {:.3}s adv {:.3} reg {:.3} curv {:.3} lap {:.3} waves {:.3} sub {} ({:.3})",
          st.coarse_particles, st.surface_points, st.total, st.advection, st.regularization, st.curvature, st.laplacian, st.waves, st.substeps, t.elapsed().as_secs_f64());
    }
    let s = std::fs::read_to_string("/proc/self/status").unwrap();
    for l in s.lines() {
        if l.starts_with("VmHWM") {
            println!("{l}");
        }
    }
}
