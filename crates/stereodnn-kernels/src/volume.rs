//! The one activation layout of the runtime: a zero-padded, channels-last volume.
//!
//! A `Volume` holds `c` channels over a `d × h × w` grid (2D maps have `d = 1`, `pad_d = 0`) stored as
//! `[d + 2·pad_d][h + 2·pad_hw][w + 2·pad_hw][cs]` (row-major, channels fastest, `cs ≥ c` a multiple of
//! the kernel tile width; channels `c..cs` stay zero). The border is zero and never written by the
//! kernels, so a 3×3×3 convolution with padding 1 reads its zero padding straight from memory and a tap
//! is just a pointer offset. The allocation carries `slack` extra zeros at the end because kernel
//! tiles may read a few positions past the end of the last row.
//!
//! # Slabs
//! A volume too large to hold can be run through some layers a run of planes at a time. A *slab*
//! of such a volume is a `Volume` whose interior holds the planes `first .. first + d` of it and
//! whose depth padding holds its neighbouring planes `first − 1` and `first + d` (zeros past the
//! large volume's ends) instead of zeros: a convolution that reads its depth padding from memory
//! then computes exactly the large volume's output planes of the slab. [`Volume::set_pad_d`]
//! regroups the same memory as `d + 2` interior planes and no depth padding, so one kernel call can
//! write the slab's planes and its halo together.

use rayon::prelude::*;

use crate::simd::MAX_MR;

/// Padded channels-last activation volume (see the module docs for the layout).
#[derive(Clone, Debug)]
pub struct Volume {
    pub(crate) d: usize,
    pub(crate) h: usize,
    pub(crate) w: usize,
    pub(crate) c: usize,
    pub(crate) cs: usize,
    pub(crate) pad_d: usize,
    pub(crate) pad_hw: usize,
    pub(crate) data: Vec<f32>,
}

/// Extra zero floats at the end of every volume for tiles that read past the last position.
fn slack(cs: usize) -> usize {
    // A tile reads ≤ MAX_MR positions at stride ≤ 2·cs past the last output plus up to 2 taps per axis.
    (MAX_MR + 4) * 2 * cs.max(32)
}

/// The shape of a [`Volume`]: its grid, channels and zero padding.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct VolumeShape {
    /// Depth (planes; 1 for a 2D map).
    pub d: usize,
    /// Height.
    pub h: usize,
    /// Width.
    pub w: usize,
    /// Logical channels.
    pub c: usize,
    /// Stored channels per position (`≥ c`; a multiple of the consuming kernel's tile width).
    pub cs: usize,
    /// Zero planes before and after the grid (0 for a 2D map).
    pub pad_d: usize,
    /// Zero rows and columns around each plane.
    pub pad_hw: usize,
}

impl VolumeShape {
    /// Floats a volume of this shape allocates (padding and slack included).
    pub fn stored_len(&self) -> usize {
        let VolumeShape { d, h, w, cs, pad_d, pad_hw, .. } = *self;
        (d + 2 * pad_d) * (h + 2 * pad_hw) * (w + 2 * pad_hw) * cs + slack(cs)
    }
}

impl Volume {
    /// A zero volume of `shape`.
    ///
    /// Panics if `shape.cs < shape.c` (a channel would overlap the next position's).
    pub fn zeros(shape: VolumeShape) -> Self {
        assert!(shape.cs >= shape.c, "volume of {} channels stored in {}", shape.c, shape.cs);
        let VolumeShape { d, h, w, c, cs, pad_d, pad_hw } = shape;
        Volume { d, h, w, c, cs, pad_d, pad_hw, data: zeroed(shape.stored_len()) }
    }

    /// A zero volume of `shape` whose buffer holds at least `len` floats, so that
    /// [`Volume::relayout`] can later lay it out as any shape of up to `len` stored floats (a
    /// buffer that several activations share in turn).
    pub fn zeros_with_len(shape: VolumeShape, len: usize) -> Self {
        assert!(shape.cs >= shape.c, "volume of {} channels stored in {}", shape.c, shape.cs);
        let VolumeShape { d, h, w, c, cs, pad_d, pad_hw } = shape;
        Volume { d, h, w, c, cs, pad_d, pad_hw, data: zeroed(len.max(shape.stored_len())) }
    }

    /// Lay this volume's buffer out as `shape`, for an output that a kernel is about to overwrite:
    /// the buffer is kept (it must hold `shape.stored_len()` floats; any floats past that stay as
    /// they are and are never read), the new layout's border, padded channels and slack are zeroed,
    /// and its interior holds whatever the buffer held (stale but initialised floats). Costs about
    /// the border's size, plus one pass over the interior when `shape.cs > shape.c`.
    ///
    /// Panics if the buffer is too short or `shape.cs < shape.c`.
    pub fn relayout(&mut self, shape: VolumeShape) {
        assert!(shape.cs >= shape.c, "volume of {} channels stored in {}", shape.c, shape.cs);
        let len = shape.stored_len();
        assert!(len <= self.data.len(), "relayout to {len} floats in a buffer of {}", self.data.len());
        let VolumeShape { d, h, w, c, cs, pad_d, pad_hw } = shape;
        (self.d, self.h, self.w, self.c, self.cs, self.pad_d, self.pad_hw) = (d, h, w, c, cs, pad_d, pad_hw);
        let (plane, row) = (self.plane_stride(), self.row_stride());
        let planes = d + 2 * pad_d;
        let data = &mut self.data[..len];
        let (body, slack) = data.split_at_mut(planes * plane);
        slack.fill(0.0);
        body.par_chunks_mut(plane).enumerate().for_each(|(z, p)| {
            if z < pad_d || z >= pad_d + d {
                p.fill(0.0);
                return;
            }
            for (y, r) in p.chunks_mut(row).enumerate() {
                if y < pad_hw || y >= pad_hw + h {
                    r.fill(0.0);
                    continue;
                }
                r[..pad_hw * cs].fill(0.0);
                r[(pad_hw + w) * cs..].fill(0.0);
                if c < cs {
                    for position in r[pad_hw * cs..(pad_hw + w) * cs].chunks_mut(cs) {
                        position[c..].fill(0.0);
                    }
                }
            }
        });
    }

    /// Regroup the stored planes with `pad_d` planes of depth padding: the `d + 2·pad_d` stored
    /// planes stay where they are, those that were padding become interior planes or the reverse
    /// (`d` changes by twice the difference). Nothing is written: a slab (module docs) widened to
    /// `pad_d = 0` exposes its halo planes as interior ones for a kernel to write, and narrowed
    /// back it is a slab again.
    ///
    /// Panics if fewer than one interior plane would remain.
    pub fn set_pad_d(&mut self, pad_d: usize) {
        let stored = self.d + 2 * self.pad_d;
        assert!(stored > 2 * pad_d, "{stored} planes cannot keep {pad_d} padding planes on each side");
        self.d = stored - 2 * pad_d;
        self.pad_d = pad_d;
    }

    /// Copy stored plane `from` onto stored plane `to` (interior indices; the padding planes are
    /// −1 … −pad_d and d … d + pad_d − 1), borders included.
    pub fn copy_plane(&mut self, from: isize, to: isize) {
        let plane = self.plane_stride();
        let (a, b) = (self.stored_plane(from) * plane, self.stored_plane(to) * plane);
        self.data.copy_within(a..a + plane, b);
    }

    /// Stored planes `z .. z + n` (interior indices as in [`Volume::copy_plane`]), borders
    /// included, as one slice of `n` plane strides.
    pub fn planes(&self, z: isize, n: usize) -> &[f32] {
        let (a, plane) = (self.stored_plane(z) * self.plane_stride(), self.plane_stride());
        if n > 0 {
            self.stored_plane(z + n as isize - 1);
        }
        &self.data[a..a + n * plane]
    }

    /// [`Volume::planes`], for writing: keep the border and the padded channels zero.
    pub fn planes_mut(&mut self, z: isize, n: usize) -> &mut [f32] {
        let (a, plane) = (self.stored_plane(z) * self.plane_stride(), self.plane_stride());
        if n > 0 {
            self.stored_plane(z + n as isize - 1);
        }
        &mut self.data[a..a + n * plane]
    }

    /// Zero stored plane `z` (an interior index as in [`Volume::copy_plane`]), borders included.
    pub fn zero_plane(&mut self, z: isize) {
        let plane = self.plane_stride();
        let a = self.stored_plane(z) * plane;
        self.data[a..a + plane].fill(0.0);
    }

    /// Index among the stored planes of interior plane `z` (which may lie in the padding).
    fn stored_plane(&self, z: isize) -> usize {
        let s = z + self.pad_d as isize;
        assert!(
            s >= 0 && (s as usize) < self.d + 2 * self.pad_d,
            "plane {z} outside the {} stored planes",
            self.d + 2 * self.pad_d
        );
        s as usize
    }

    /// A volume of `shape` in `buffer`'s memory, for an output that a kernel overwrites: the
    /// interior holds whatever `buffer` held (stale but initialised floats), the border and the
    /// padded channels are not zero. Only for outputs whose interior is written whole and whose
    /// border is never read (the training step's per-call outputs in `ncdhw`).
    pub(crate) fn overwritten(shape: VolumeShape, mut buffer: Vec<f32>) -> Self {
        let len = shape.stored_len();
        if buffer.len() < len {
            buffer.resize(len, 0.0);
        } else {
            buffer.truncate(len);
        }
        let VolumeShape { d, h, w, c, cs, pad_d, pad_hw } = shape;
        Volume { d, h, w, c, cs, pad_d, pad_hw, data: buffer }
    }

    /// Its shape.
    pub fn shape(&self) -> VolumeShape {
        let Volume { d, h, w, c, cs, pad_d, pad_hw, .. } = *self;
        VolumeShape { d, h, w, c, cs, pad_d, pad_hw }
    }

    /// The stored floats, `[d + 2·pad_d][h + 2·pad_hw][w + 2·pad_hw][cs]` then the slack.
    pub fn data(&self) -> &[f32] {
        &self.data
    }

    /// The stored floats, for writing in place (their number is fixed by the shape). Keep the
    /// border and the padded channels zero: the kernels read them as the convolutions' padding.
    pub fn data_mut(&mut self) -> &mut [f32] {
        &mut self.data
    }

    /// `(d, h, w, c)`.
    pub fn dims(&self) -> (usize, usize, usize, usize) {
        (self.d, self.h, self.w, self.c)
    }

    /// Stored row length (floats between consecutive y).
    pub fn row_stride(&self) -> usize {
        (self.w + 2 * self.pad_hw) * self.cs
    }

    /// Stored plane length (floats between consecutive d).
    pub fn plane_stride(&self) -> usize {
        (self.h + 2 * self.pad_hw) * self.row_stride()
    }

    /// Offset of interior position `(d, y, x)`, channel 0. Coordinates may be negative down to `-pad`.
    #[inline]
    pub fn offset(&self, d: isize, y: isize, x: isize) -> usize {
        self.geom().offset(d, y, x)
    }

    /// The addressing of this volume, detached from its data.
    pub fn geom(&self) -> Geom {
        Geom {
            pad_d: self.pad_d as isize,
            pad_hw: self.pad_hw as isize,
            plane: self.plane_stride(),
            row: self.row_stride(),
            cs: self.cs,
        }
    }

    /// Value at interior position `(d, y, x)`, channel `c`.
    pub fn get(&self, d: usize, y: usize, x: usize, c: usize) -> f32 {
        self.data[self.offset(d as isize, y as isize, x as isize) + c]
    }

    /// Set interior position `(d, y, x)`, channel `c`.
    pub(crate) fn set(&mut self, d: usize, y: usize, x: usize, c: usize, v: f32) {
        let o = self.offset(d as isize, y as isize, x as isize) + c;
        self.data[o] = v;
    }

    /// Build from a planar `[c][d][h][w]` array, channel stride `cs ≥ c`, the given zero padding.
    pub fn from_planar(
        planar: &[f32],
        (d, h, w, c): (usize, usize, usize, usize),
        cs: usize,
        pad_d: usize,
        pad_hw: usize,
    ) -> Self {
        let mut v = Volume::zeros(VolumeShape { d, h, w, c, cs, pad_d, pad_hw });
        for ci in 0..c {
            for z in 0..d {
                for y in 0..h {
                    for x in 0..w {
                        v.set(z, y, x, ci, planar[((ci * d + z) * h + y) * w + x]);
                    }
                }
            }
        }
        v
    }

    /// Copy out as planar `[c][d][h][w]`.
    pub fn to_planar(&self) -> Vec<f32> {
        let (d, h, w, c) = self.dims();
        let mut out = vec![0.0; c * d * h * w];
        for ci in 0..c {
            for z in 0..d {
                for y in 0..h {
                    for x in 0..w {
                        out[((ci * d + z) * h + y) * w + x] = self.get(z, y, x, ci);
                    }
                }
            }
        }
        out
    }

    /// Mirror the interior along x (position `x` ↔ `w − 1 − x`, all stored channels of each
    /// position move together); the border stays where it is, so it stays zero.
    pub fn mirror_w(&mut self) {
        let (w, cs, pad) = (self.w, self.cs, self.pad_hw);
        let row = self.row_stride();
        let rows = (self.d + 2 * self.pad_d) * (self.h + 2 * pad);
        // Border rows are zero, so reversing them too is harmless and keeps the loop plain.
        self.data[..rows * row].par_chunks_mut(row).for_each(|r| {
            let interior = &mut r[pad * cs..(pad + w) * cs];
            for x in 0..w / 2 {
                let (front, back) = interior.split_at_mut((w - 1 - x) * cs);
                front[x * cs..(x + 1) * cs].swap_with_slice(&mut back[..cs]);
            }
        });
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.data.len() * 4
    }

    /// Whether every padding position (border, padded channels, slack) is still zero (tests; a
    /// buffer longer than the layout's is checked over the layout's floats).
    #[cfg(test)]
    pub(crate) fn border_is_zero(&self) -> bool {
        let mut inside = vec![false; self.shape().stored_len()];
        for z in 0..self.d {
            for y in 0..self.h {
                for x in 0..self.w {
                    let o = self.offset(z as isize, y as isize, x as isize);
                    for c in 0..self.c {
                        inside[o + c] = true;
                    }
                }
            }
        }
        self.data.iter().zip(&inside).all(|(v, i)| *i || *v == 0.0)
    }
}

/// Strides of a [`Volume`] (copyable, so parallel tasks can address a volume they write through a
/// raw pointer).
#[derive(Clone, Copy, Debug)]
pub struct Geom {
    pub(crate) pad_d: isize,
    pub(crate) pad_hw: isize,
    pub(crate) plane: usize,
    pub(crate) row: usize,
    pub(crate) cs: usize,
}

impl Geom {
    /// Offset of interior position `(d, y, x)`, channel 0.
    #[inline]
    pub fn offset(&self, d: isize, y: isize, x: isize) -> usize {
        let dd = (d + self.pad_d) as usize;
        let yy = (y + self.pad_hw) as usize;
        let xx = (x + self.pad_hw) as usize;
        dd * self.plane + yy * self.row + xx * self.cs
    }
}

/// Round `n` up to a multiple of `m`.
pub fn round_up(n: usize, m: usize) -> usize {
    n.div_ceil(m) * m
}

/// `len` zero floats; a buffer of several MB is backed by transparent huge pages where the
/// kernel offers them on request (Linux `madvise` mode, the common default): a 640×480 pair at
/// D = 128 touches about 2 GB of fresh activations, whose 4 KB page faults alone cost a few
/// hundred ms, and the 3D kernels' strided reads miss the TLB less on 2 MB pages.
pub fn zeroed(len: usize) -> Vec<f32> {
    let v = vec![0.0f32; len];
    advise_huge_pages(&v);
    v
}

/// Ask for huge pages over the 2 MB-aligned interior of `buf` (no effect elsewhere, or when
/// refused: the advice never changes the contents).
fn advise_huge_pages(buf: &[f32]) {
    #[cfg(target_os = "linux")]
    {
        const HUGE: usize = 2 << 20;
        let (start, end) = (buf.as_ptr() as usize, buf.as_ptr() as usize + std::mem::size_of_val(buf));
        let (lo, hi) = (start.next_multiple_of(HUGE), end / HUGE * HUGE);
        if hi >= lo + 2 * HUGE {
            // SAFETY: [lo, hi) lies inside `buf`'s allocation, which outlives the call;
            // MADV_HUGEPAGE only changes how the kernel backs the pages, never their contents,
            // and a refusal (an error return) leaves the mapping as it was.
            unsafe {
                libc::madvise(lo as *mut libc::c_void, hi - lo, libc::MADV_HUGEPAGE);
            }
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = buf;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn planar_round_trip_and_padding() {
        let dims = (2, 3, 5, 3);
        let planar: Vec<f32> = (0..90).map(|i| i as f32 + 1.0).collect();
        let v = Volume::from_planar(&planar, dims, 16, 1, 1);
        assert_eq!(v.to_planar(), planar);
        assert!(v.border_is_zero());
        assert_eq!(v.get(1, 2, 4, 2), planar[((2 * 2 + 1) * 3 + 2) * 5 + 4]);
        assert_eq!(v.data[v.offset(-1, -1, -1)], 0.0);
    }

    #[test]
    fn planes_are_the_stored_planes_with_their_borders() {
        let dims = (3, 2, 4, 2);
        let planar: Vec<f32> = (0..48).map(|i| i as f32 + 1.0).collect();
        let mut v = Volume::from_planar(&planar, dims, 16, 1, 1);
        let plane = v.plane_stride();
        // Interior planes 1 … 2 and the front padding plane −1.
        assert_eq!(v.planes(1, 2), &v.data[2 * plane..4 * plane]);
        assert!(v.planes(-1, 1).iter().all(|&x| x == 0.0));
        assert_eq!(v.planes(0, 1).iter().filter(|&&x| x != 0.0).count(), 2 * 4 * 2);
        v.planes_mut(2, 1).fill(7.0);
        assert_eq!(v.get(2, 1, 3, 1), 7.0);
        // Planar order [c][d][h][w]: channel 1, plane 1, row 1, column 3.
        assert_eq!(v.get(1, 1, 3, 1), planar[((3 + 1) * 2 + 1) * 4 + 3]);
        assert!(std::panic::catch_unwind(|| v.clone().planes(2, 3).len()).is_err(), "past the stored planes");
    }

    #[test]
    fn mirror_w_reverses_x_only() {
        for (dims, pad) in [((2, 3, 5, 3), (1, 1)), ((1, 2, 4, 2), (0, 2))] {
            let n = dims.0 * dims.1 * dims.2 * dims.3;
            let planar: Vec<f32> = (0..n).map(|i| i as f32 + 1.0).collect();
            let mut v = Volume::from_planar(&planar, dims, 16, pad.0, pad.1);
            let original = v.clone();
            v.mirror_w();
            let (d, h, w, c) = dims;
            for z in 0..d {
                for y in 0..h {
                    for x in 0..w {
                        for ci in 0..c {
                            assert_eq!(v.get(z, y, x, ci), original.get(z, y, w - 1 - x, ci));
                        }
                    }
                }
            }
            assert!(v.border_is_zero());
            v.mirror_w();
            assert_eq!(v.data, original.data);
        }
    }

    #[test]
    fn relayout_zeroes_the_new_border_and_keeps_the_interior() {
        let big = VolumeShape { d: 3, h: 4, w: 5, c: 16, cs: 16, pad_d: 1, pad_hw: 1 };
        let mut v = Volume::zeros(big);
        v.data.iter_mut().enumerate().for_each(|(i, x)| *x = i as f32 + 1.0);
        // Fewer channels than stored (the padded ones zeroed too), a wider border, one plane less.
        let small = VolumeShape { d: 2, h: 3, w: 2, c: 5, cs: 8, pad_d: 1, pad_hw: 2 };
        v.relayout(small);
        assert_eq!(v.shape(), small);
        assert!(v.border_is_zero());
        let tail = small.stored_len();
        assert_eq!(v.data[tail], tail as f32 + 1.0, "floats past the layout are left alone");
        let o = v.offset(1, 2, 1);
        assert_eq!(v.get(1, 2, 1, 4), (o + 4) as f32 + 1.0, "interior kept");
        v.relayout(big);
        assert!(v.border_is_zero());
        let mut w = Volume::zeros_with_len(small, big.stored_len());
        assert_eq!(w.data.len(), big.stored_len());
        w.relayout(big);
        assert!(w.data.iter().all(|&x| x == 0.0));
    }

    #[test]
    fn slabs_regroup_and_copy_planes() {
        let mut v = Volume::zeros(VolumeShape { d: 2, h: 2, w: 3, c: 4, cs: 4, pad_d: 1, pad_hw: 1 });
        let plane = v.plane_stride();
        v.set_pad_d(0);
        assert_eq!((v.d, v.pad_d), (4, 0));
        for z in 0..4 {
            for y in 0..2 {
                for x in 0..3 {
                    v.set(z, y, x, 1, (10 * z + y) as f32);
                }
            }
        }
        v.set_pad_d(1);
        assert_eq!((v.d, v.pad_d), (2, 1));
        assert_eq!(v.data[v.offset(-1, 1, 2) + 1], 1.0, "the first stored plane is the front halo");
        assert_eq!(v.get(1, 0, 0, 1), 20.0);
        v.copy_plane(1, -1);
        assert_eq!(v.data[..plane], v.data[2 * plane..3 * plane]);
        v.zero_plane(2);
        assert!(v.data[3 * plane..4 * plane].iter().all(|&x| x == 0.0));
    }

    #[test]
    fn zeroed_buffers_are_zero_small_and_large() {
        for len in [0, 1, 1000, 3 << 20] {
            let v = zeroed(len);
            assert_eq!(v.len(), len);
            assert!(v.iter().all(|&x| x == 0.0));
        }
    }
}
