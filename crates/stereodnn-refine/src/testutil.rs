//! Images and maps drawn from a function of the pixel, for the tests.

use stereodnn_core::{DisparityMap, ImageRgb};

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
