//! Tests of the engine through its internals (the public API is tested in `tests/`).

mod engine;
mod levelset;
mod longrun;

/// The items come in the order of `k`, however the work is split between threads.
#[test]
fn par_append_keeps_the_order_of_the_items() {
    let items = |k: usize, out: &mut Vec<u64>| {
        for j in 0..(k * 7919 % 5) {
            out.push((k as u64) << 8 | j as u64);
        }
    };
    let mut expected = Vec::new();
    for k in 0..20_000 {
        items(k, &mut expected);
    }
    for threads in [1, 2, 3] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let got = pool.install(|| {
            super::par_append(20_000, |k, calls: &mut usize, out| {
                *calls += 1;
                items(k, out)
            })
        });
        assert_eq!(got, expected, "{threads} threads");
    }
}
