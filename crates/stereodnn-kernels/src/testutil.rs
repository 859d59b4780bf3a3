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

/// A slab (`volume` module docs) of `full`: its planes `first .. first + d` as interior, planes
/// `first − 1` and `first + d` as depth padding (zeros outside `full`), the rest of the layout
/// `full`'s.
pub(crate) fn slab_of(full: &crate::Volume, first: isize, d: usize) -> crate::Volume {
    let mut s = crate::Volume::zeros(crate::VolumeShape { d, pad_d: 1, ..full.shape() });
    let plane = s.plane_stride();
    assert_eq!(plane, full.plane_stride());
    for z in -1..=d as isize {
        let g = first + z;
        if g >= 0 && (g as usize) < full.d {
            let from = (g as usize + full.pad_d) * plane;
            let to = (z + 1) as usize * plane;
            s.data[to..to + plane].copy_from_slice(&full.data[from..from + plane]);
        }
    }
    s
}

/// The bits of the interior values of planes `planes` of `v` (logical channels only), `[d][y][x][c]`.
pub(crate) fn plane_bits(v: &crate::Volume, planes: std::ops::Range<isize>) -> Vec<u32> {
    let (_, h, w, c) = v.dims();
    let mut out = Vec::new();
    for z in planes {
        for y in 0..h {
            for x in 0..w {
                let o = v.offset(z, y as isize, x as isize);
                out.extend(v.data()[o..o + c].iter().map(|f| f.to_bits()));
            }
        }
    }
    out
}
