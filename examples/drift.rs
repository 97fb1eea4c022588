use std::collections::HashMap;
use upres::{scene, Engine, Params, Vec3};
fn main() {
    env_logger::init();
    let f = scene::ball(Vec3::zeros(), 3.0, 1.0);
    let mut p = Params::with_lambda_c(1.0);
    p.upres_factor = Some(4.0);
    if let Ok(v) = std::env::var("TS") {
        p.tangent_strength = v.parse().unwrap();
    }
    if let Ok(v) = std::env::var("NS") {
        p.normal_strength = v.parse().unwrap();
    }
    let mut e = Engine::new(p).unwrap();
    let mut prev = e.step(&f).unwrap();
    for fr in 0..15 {
        let s = e.step(&f).unwrap();
        let a: HashMap<u64, Vec3> = prev
            .ids
            .iter()
            .copied()
            .zip(prev.rest.iter().copied())
            .collect();
        let (mut rad, mut tan, mut n, mut rot) = (0.0, 0.0, 0, Vec3::zeros());
        for (id, x) in s.ids.iter().zip(&s.rest) {
            if let Some(y) = a.get(id) {
                let d = x - y;
                let r = y.normalize();
                rad += d.dot(&r);
                tan += (d - r * d.dot(&r)).norm();
                n += 1;
                rot += y.cross(&d);
            }
        }
        println!(
            "frame {fr}: radial {:.5} tangential {:.5} rot {:?} n {}",
            rad / n as f32,
            tan / n as f32,
            rot / n as f32,
            s.len()
        );
        prev = s;
    }
}
