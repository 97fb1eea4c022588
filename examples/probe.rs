use upres::{scene, Engine, Params, Vec3};
fn main() {
    let lc = 1.0;
    let k: f32 = std::env::args()
        .nth(1)
        .map(|s| s.parse().unwrap())
        .unwrap_or(4.0);
    let f = scene::ball(Vec3::zeros(), 3.0, lc);
    let mut p = Params::with_lambda_c(lc);
    p.upres_factor = Some(k);
    let mut e = Engine::new(p).unwrap();
    for i in 0..4 {
        let s = e.step(&f).unwrap();
        let st = e.stats();
        println!("frame {i}: coarse {} surface {} total {:.3}s adv {:.3} reg {:.3} curv {:.3} lap {:.3} waves {:.3} sub {} nnz {}",
          st.coarse_particles, st.surface_points, st.total, st.advection, st.regularization, st.curvature, st.laplacian, st.waves, st.substeps, st.laplacian_nnz);
        // nn stats
        let g = upres::grid::Grid::build(&s.rest, 0.5);
        let mut nn = Vec::new();
        for (i, x) in s.rest.iter().enumerate() {
            let mut best = f32::MAX;
            g.for_each_within(x, 2.0 / k, |j, d2| {
                if j as usize != i {
                    best = best.min(d2.sqrt())
                }
            });
            nn.push(best);
        }
        let m = nn.iter().sum::<f32>() / nn.len() as f32;
        let sd = (nn.iter().map(|v| (v - m) * (v - m)).sum::<f32>() / nn.len() as f32).sqrt();
        let r: Vec<f32> = s.rest.iter().map(|x| x.norm()).collect();
        let rm = r.iter().sum::<f32>() / r.len() as f32;
        let cm = s.curvature.iter().sum::<f32>() / r.len() as f32;
        println!("   nn mean {:.4} (λf {:.4}) cv {:.3}; radius mean {:.3} min {:.3} max {:.3}; curv mean {:.4}; max |d| {:.2e}", m, lc/k, sd/m, rm,
            r.iter().cloned().fold(f32::MAX, f32::min), r.iter().cloned().fold(0.0, f32::max), cm,
            s.wave.iter().map(|d| d.abs()).fold(0.0, f32::max));
    }
}
