//! Small helpers for the tests: a deterministic generator and an error measure.

/// Deterministic uniform values in `[-1, 1)` (the bench's SplitMix64 generator).
pub(crate) fn rand_vec(n: usize, seed: u64) -> Vec<f32> {
    stereodnn_kernels::reference::splitmix_values(n, seed)
}

/// Largest absolute difference.
pub(crate) fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "length mismatch");
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}
