//! Small helpers for the tests: a deterministic generator, error measures, and images and maps
//! drawn from a function of the pixel.

use stereodnn_core::{DisparityMap, ImageRgb};

/// Deterministic uniform values in `[-1, 1)` (the bench's SplitMix64 generator).
pub(crate) fn rand_vec(n: usize, seed: u64) -> Vec<f32> {
    crate::bench::splitmix(n, seed)
}

/// Largest absolute difference.
pub(crate) fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "length mismatch");
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// A grey image of `w × h`, its level at `(x, y)` in [0, 1] from `level` (all channels alike).
pub(crate) fn grey(w: usize, h: usize, level: impl Fn(usize, usize) -> f32) -> ImageRgb {
    let mut img = ImageRgb::filled(w, h, [0.0; 3]).unwrap();
    for y in 0..h {
        for x in 0..w {
            for c in 0..3 {
                img.set(c, x, y, level(x, y));
            }
        }
    }
    img
}

/// A dense disparity map of `w × h` with `d(x, y)` px at each pixel.
pub(crate) fn map(w: usize, h: usize, d: impl Fn(usize, usize) -> f32) -> DisparityMap {
    DisparityMap::from_dense(w, h, (0..w * h).map(|i| d(i % w, i / w)).collect()).unwrap()
}
