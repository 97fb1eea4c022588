use upres::{scene, Engine, Params};
fn main() {
    let frames = scene::pool_and_drop(1.0, 48, 24.0);
    let mut p = Params::with_lambda_c(1.0);
    p.upres_factor = Some(4.0);
    let mut e = Engine::new(p).unwrap();
    for (i, f) in frames.iter().enumerate() {
        let s = e.step(f).unwrap();
        let r = e.resolved();
        let hi: Vec<f32> = s
            .curvature
            .iter()
            .zip(&s.wave)
            .filter(|(c, _)| c.abs() > r.curvature_min)
            .map(|(_, d)| d.abs())
            .collect();
        let lo: Vec<f32> = s
            .curvature
            .iter()
            .zip(&s.wave)
            .filter(|(c, _)| c.abs() <= r.curvature_min)
            .map(|(_, d)| d.abs())
            .collect();
        let m = |v: &[f32]| v.iter().sum::<f32>() / v.len().max(1) as f32;
        if i % 4 == 3 {
            println!("frame {i}: {} pts, max|d| {:.4}, mean|d| curved {:.5} ({}), flat {:.5} ({}), amp max {:.4}, {:.2}s",
                s.len(), s.wave.iter().map(|d| d.abs()).fold(0.0, f32::max), m(&hi), hi.len(), m(&lo), lo.len(),
                s.amp.iter().cloned().fold(0.0, f32::max), e.stats().total);
        }
    }
}
