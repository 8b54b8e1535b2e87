//! Helpers shared by the integration tests: synthetic episodes whose every value is a known formula.
#![allow(dead_code)]

use lodac_data::Episode;

/// Pixel value of episode `e`, row `t`, at `(y, x, c)`.
pub fn pixel(e: usize, t: usize, y: usize, x: usize, c: usize) -> u8 {
    ((7 * t + y + 2 * x + 50 * c + 31 * e) % 256) as u8
}

/// Action entry `i` of row `t >= 1`: encodes the episode and row, so a sampled value tells where it came from.
pub fn action_value(e: usize, t: usize, i: usize) -> f32 {
    e as f32 * 1000.0 + t as f32 + i as f32 / 100.0
}

/// Clean reward of row `t >= 1`.
pub fn reward_value(e: usize, t: usize) -> f32 {
    ((e * 13 + t * 7) % 10) as f32 / 10.0
}

/// A synthetic episode `e` of `len` rows, `h x h` frames, `a`-dim actions, `s`-dim state (0 = none) and
/// 2-dim physics if `physics`; it ends in a terminal if `terminal`.
pub fn episode(
    e: usize,
    len: usize,
    h: usize,
    a: usize,
    s: usize,
    physics: bool,
    terminal: bool,
) -> Episode {
    let frame = |t: usize| {
        let mut f = Vec::with_capacity(h * h * 3);
        for y in 0..h {
            for x in 0..h {
                for c in 0..3 {
                    f.push(pixel(e, t, y, x, c));
                }
            }
        }
        f
    };
    let state = |t: usize| {
        (0..s)
            .map(|i| (e * 100 + t) as f32 + i as f32 * 0.5)
            .collect::<Vec<_>>()
    };
    let phys = |t: usize| vec![e as f64 + t as f64 * 1e-3, -(t as f64) / 3.0];
    let mut ep = Episode::start(
        h,
        h,
        a,
        &frame(0),
        (s > 0).then(|| state(0)).as_deref(),
        physics.then(|| phys(0)).as_deref(),
    );
    for t in 1..len {
        let action: Vec<f32> = (0..a).map(|i| action_value(e, t, i)).collect();
        let last = t == len - 1;
        ep.push(
            &action,
            reward_value(e, t),
            &frame(t),
            (s > 0).then(|| state(t)).as_deref(),
            physics.then(|| phys(t)).as_deref(),
            last && terminal,
            last,
        );
    }
    ep
}
