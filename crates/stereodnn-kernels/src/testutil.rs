//! Small helpers for the tests: a deterministic generator and an error measure.

/// Deterministic uniform values in `[-1, 1)` (SplitMix64).
pub(crate) fn rand_vec(n: usize, seed: u64) -> Vec<f32> {
    crate::reference::splitmix_values(n, seed)
}

/// Largest absolute difference.
pub(crate) fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "length mismatch");
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// A 3×3×3 convolution's spec, padding 1 on every axis, stride `stride` on every axis.
pub(crate) fn conv3_spec<'a>(
    weight: &'a [f32],
    bias: &'a [f32],
    (ci, co): (usize, usize),
    stride: usize,
) -> crate::conv::ConvSpec<'a> {
    crate::conv::ConvSpec {
        name: "t",
        weight,
        bias,
        co,
        ci,
        kernel: [3, 3, 3],
        stride_d: stride,
        stride_hw: stride,
        pad_d: 1,
        pad_hw: 1,
    }
}
