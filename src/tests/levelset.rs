//! The level set of surfaces made by the engine itself (issue 3, the level-set part).

use crate::levelset::{build_level_set_with_stats, LevelSetSettings, NarrowBand};
use crate::obstacles::ObstacleSpec;
use crate::scene;
use crate::surface::band::CoarseField;
use crate::{CoarseFrame, Engine, Params, SurfaceFrame, Vec3};

fn params() -> Params {
    let mut p = Params::with_lambda_c(1.0);
    p.upres_factor = Some(4.0);
    p.seed_amplitude = 0.0; // waves off
    p
}

/// One engine frame: the coarse frame and the surface it gives.
fn engine_frame(coarse: &CoarseFrame, p: Params) -> (SurfaceFrame, LevelSetSettings) {
    let mut e = Engine::new(p).unwrap();
    let s = e.step(coarse).unwrap();
    let settings = LevelSetSettings::from_resolved(e.resolved());
    (s, settings)
}

fn centre(b: &NarrowBand, ijk: [i32; 3]) -> Vec3 {
    Vec3::new(ijk[0] as f32, ijk[1] as f32, ijk[2] as f32) * b.voxel_size
}

/// Flood fill over the band's padded box; returns it after checking it has no leak.
fn closed(b: &NarrowBand) -> crate::levelset::FloodFill {
    let (lo, hi) = b.bounds().unwrap();
    let ff = b
        .flood_fill(
            [lo[0] - 2, lo[1] - 2, lo[2] - 2],
            [hi[0] + 2, hi[1] + 2, hi[2] + 2],
            40_000_000,
        )
        .unwrap();
    assert_eq!(ff.leaks, 0, "leak near {:?}", ff.example);
    assert_eq!(
        ff.open_to_outside, 0,
        "inside open to the outside near {:?}",
        ff.example
    );
    ff
}

/// Voxels where the coarse band is clearly inside (φ < `lo`) must be negative, clearly
/// outside (φ > `hi`) positive. Returns how many voxels were checked.
fn signs_follow_the_coarse_field(
    b: &NarrowBand,
    ff: &crate::levelset::FloodFill,
    coarse: &CoarseFrame,
    res: &crate::params::Resolved,
    lo: f32,
    hi: f32,
) -> usize {
    let field = CoarseField::new(&coarse.positions, res);
    let mut checked = 0;
    for i in 0..ff.dims[0] as i32 {
        for j in 0..ff.dims[1] as i32 {
            for k in 0..ff.dims[2] as i32 {
                let ijk = [ff.lo[0] + i, ff.lo[1] + j, ff.lo[2] + k];
                // Every other voxel per axis keeps the test short.
                if (i | j | k) & 1 == 1 {
                    continue;
                }
                let phi = field.eval(&centre(b, ijk)).phi;
                let s = ff.sign_at(ijk);
                if phi < lo {
                    assert_eq!(s, -1, "voxel {ijk:?} with φ = {phi} is outside");
                    checked += 1;
                } else if phi > hi {
                    assert_eq!(s, 1, "voxel {ijk:?} with φ = {phi} is inside");
                    checked += 1;
                }
                assert_eq!(
                    b.value_at(ijk) < 0.0,
                    s < 0,
                    "value_at vs flood fill at {ijk:?}"
                );
            }
        }
    }
    checked
}

#[test]
fn an_engine_blob_with_and_without_coarse_particles() {
    let coarse = scene::ball(Vec3::new(0.3, 0.1, -0.2), 2.0, 1.0);
    let (surf, settings) = engine_frame(&coarse, params());
    let h = settings.voxel_size;
    let (with, st) = build_level_set_with_stats(&surf, Some(&coarse), &settings).unwrap();
    let (without, st0) = build_level_set_with_stats(&surf, None, &settings).unwrap();
    eprintln!("blob: {} points, {st:?}", surf.len());
    eprintln!("blob without coarse: {st0:?}");
    with.check().unwrap();
    without.check().unwrap();
    // The zero crossing passes through the displaced points.
    let worst = surf
        .positions
        .iter()
        .map(|p| with.sample(p).abs())
        .fold(0.0f32, f32::max);
    eprintln!("worst |level set| at the points: {} voxels", worst / h);
    assert!(worst < 0.5 * h);
    // Closed and signed like the coarse liquid: deep inside negative, outside positive.
    for b in [&with, &without] {
        let ff = closed(b);
        assert_eq!(ff.inside_regions, 1);
        let n = signs_follow_the_coarse_field(b, &ff, &coarse, &settings.band, -0.3, 1.3);
        assert!(n > 1000, "{n} voxels checked");
        assert!((b.sample(&Vec3::new(0.3, 0.1, -0.2)) + b.background).abs() < 1e-6);
        assert!((b.sample(&Vec3::new(6.0, 0.0, 0.0)) - b.background).abs() < 1e-6);
    }
    // A closed surface needs no coarse samples: both bands agree.
    assert!(
        st.coarse_samples * 100 < surf.len(),
        "{} coarse samples",
        st.coarse_samples
    );
    let mut diff = 0.0f32;
    let mut missing = 0;
    for (c, v) in with.iter() {
        match without.get(c) {
            Some(w) => diff = diff.max((v - w).abs()),
            None => missing += 1,
        }
    }
    eprintln!(
        "with vs without coarse: max diff {} voxels, {missing} voxels only with",
        diff / h
    );
    assert!(diff < 0.1 * h && missing * 100 < with.len());
    assert!(without.len().abs_diff(with.len()) * 100 < with.len());
}

#[test]
fn coarse_particles_close_a_pool_against_walls() {
    // The engine deletes surface points inside obstacles: a pool in a box has points on its
    // free surface only, and its level set is closed by the coarse particles.
    let size = 8.0;
    let coarse = scene::slab(Vec3::zeros(), Vec3::new(size, 2.5, size), 1.0);
    let mut p = params();
    p.obstacles = vec![ObstacleSpec::Domain {
        min: [0.0, 0.0, 0.0],
        max: [size, 10.0 * size, size],
    }];
    let (surf, settings) = engine_frame(&coarse, p);
    let h = settings.voxel_size;
    assert!(
        surf.rest.iter().all(|x| x.y > 1.5),
        "points only on the free surface"
    );
    let (open, _) = build_level_set_with_stats(&surf, None, &settings).unwrap();
    let (lo, hi) = open.bounds().unwrap();
    let ff = open
        .flood_fill(
            [lo[0] - 2, lo[1] - 30, lo[2] - 2],
            [hi[0] + 2, hi[1] + 2, hi[2] + 2],
            40_000_000,
        )
        .unwrap();
    assert!(
        ff.leaks + ff.open_to_outside > 0,
        "the free surface alone is open"
    );

    let (b, st) = build_level_set_with_stats(&surf, Some(&coarse), &settings).unwrap();
    eprintln!("pool: {} points, {st:?}", surf.len());
    // Bit for bit the same with one and two threads.
    for threads in [1, 2] {
        let again = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| {
                build_level_set_with_stats(&surf, Some(&coarse), &settings)
                    .unwrap()
                    .0
            });
        assert_eq!(again.leaf_origins(), b.leaf_origins(), "{threads} threads");
        assert_eq!(again.leaf_masks(), b.leaf_masks(), "{threads} threads");
        assert!(again
            .values()
            .iter()
            .zip(b.values())
            .all(|(x, y)| x.to_bits() == y.to_bits()));
    }
    b.check().unwrap();
    assert!(
        st.coarse_samples > surf.len() / 2,
        "walls and floor sampled"
    );
    let ff = closed(&b);
    assert_eq!(ff.inside_regions, 1);
    let n = signs_follow_the_coarse_field(&b, &ff, &coarse, &settings.band, -0.3, 1.3);
    assert!(n > 1000);
    let deep = Vec3::new(0.5 * size, 1.0, 0.5 * size);
    assert!((b.sample(&deep) + b.background).abs() < 1e-6);
    for q in [
        Vec3::new(0.5 * size, 4.0, 0.5 * size),
        Vec3::new(0.5 * size, -1.5, 0.5 * size),
        Vec3::new(-1.5, 1.0, 0.5 * size),
    ] {
        assert!(
            (b.sample(&q) - b.background).abs() < 1e-6,
            "{q:?}: {}",
            b.sample(&q)
        );
    }
    // Away from the walls the zero crossing is the displaced surface.
    let worst = surf
        .positions
        .iter()
        .filter(|x| x.x > 1.5 && x.z > 1.5 && x.x < size - 1.5 && x.z < size - 1.5)
        .map(|x| b.sample(x).abs())
        .fold(0.0f32, f32::max);
    eprintln!(
        "pool: worst |level set| at interior points {} voxels",
        worst / h
    );
    assert!(worst < 0.5 * h);
}

#[test]
fn coarse_particles_alone_give_a_closed_level_set() {
    let c = Vec3::new(-0.4, 0.2, 0.7);
    let coarse = scene::ball(c, 1.5, 1.0);
    let settings = LevelSetSettings::from_params(&params()).unwrap();
    let (b, st) =
        build_level_set_with_stats(&SurfaceFrame::default(), Some(&coarse), &settings).unwrap();
    eprintln!("coarse only: {st:?}");
    b.check().unwrap();
    assert!((st.coarse_level - 0.5).abs() < 1e-6);
    let ff = closed(&b);
    assert_eq!(ff.inside_regions, 1);
    signs_follow_the_coarse_field(&b, &ff, &coarse, &settings.band, 0.2, 0.8);
    // The zero crossing is the φ = 0.5 level of the coarse field.
    let field = CoarseField::new(&coarse.positions, &settings.band);
    for (cd, v) in b.iter() {
        let phi = field.eval(&centre(&b, cd)).phi;
        if v.abs() < 0.25 * b.voxel_size {
            assert!((phi - 0.5).abs() < 0.25, "φ = {phi} at value {v}");
        }
    }
}
