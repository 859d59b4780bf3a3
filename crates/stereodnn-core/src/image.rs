use crate::CoreError;

/// A planar RGB image with `f32` samples in `[0, 1]`, stored channel-major (`[3, H, W]`).
#[derive(Debug, Clone, PartialEq)]
pub struct ImageRgb {
    width: usize,
    height: usize,
    data: Vec<f32>,
}

impl ImageRgb {
    /// Builds an image from planar data (`R` plane, then `G`, then `B`).
    pub fn from_planar(width: usize, height: usize, data: Vec<f32>) -> Result<Self, CoreError> {
        if width == 0 || height == 0 {
            return Err(CoreError::Empty { what: "RGB image", width, height });
        }
        let expected = 3 * width * height;
        if data.len() != expected {
            return Err(CoreError::BufferSize {
                what: "RGB image",
                width,
                height,
                expected,
                actual: data.len(),
            });
        }
        Ok(Self { width, height, data })
    }

    /// An image filled with one colour.
    pub fn filled(width: usize, height: usize, rgb: [f32; 3]) -> Result<Self, CoreError> {
        let n = width * height;
        let mut data = Vec::with_capacity(3 * n);
        for c in rgb {
            data.extend(std::iter::repeat_n(c, n));
        }
        Self::from_planar(width, height, data)
    }

    /// Builds an image from interleaved 8-bit RGB (`[H, W, 3]`).
    pub fn from_interleaved_u8(width: usize, height: usize, rgb: &[u8]) -> Result<Self, CoreError> {
        let n = width * height;
        if rgb.len() != 3 * n {
            return Err(CoreError::BufferSize {
                what: "interleaved RGB8 image",
                width,
                height,
                expected: 3 * n,
                actual: rgb.len(),
            });
        }
        let mut data = vec![0.0f32; 3 * n];
        for (i, px) in rgb.chunks_exact(3).enumerate() {
            for c in 0..3 {
                data[c * n + i] = f32::from(px[c]) / 255.0;
            }
        }
        Self::from_planar(width, height, data)
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Planar samples, `[3, H, W]`.
    pub fn data(&self) -> &[f32] {
        &self.data
    }

    /// Mutable planar samples, `[3, H, W]`.
    pub fn data_mut(&mut self) -> &mut [f32] {
        &mut self.data
    }

    /// Consumes the image and returns its planar samples.
    pub fn into_data(self) -> Vec<f32> {
        self.data
    }

    /// One channel plane (`0` = R, `1` = G, `2` = B), `[H, W]`.
    pub fn plane(&self, channel: usize) -> &[f32] {
        let n = self.width * self.height;
        &self.data[channel * n..(channel + 1) * n]
    }

    /// The sample of channel `c` at `(x, y)`.
    #[inline]
    pub fn get(&self, c: usize, x: usize, y: usize) -> f32 {
        self.data[(c * self.height + y) * self.width + x]
    }

    /// Sets the sample of channel `c` at `(x, y)`.
    #[inline]
    pub fn set(&mut self, c: usize, x: usize, y: usize, v: f32) {
        self.data[(c * self.height + y) * self.width + x] = v;
    }

    /// The image mirrored left-right (column `x` ↔ `W − 1 − x`). Mirroring both images of a
    /// rectified pair and swapping them gives a rectified pair again.
    pub fn mirrored(&self) -> ImageRgb {
        let mut data = self.data.clone();
        for row in data.chunks_exact_mut(self.width) {
            row.reverse();
        }
        ImageRgb { width: self.width, height: self.height, data }
    }

    /// The image with its last column repeated `extra_px` times on the right (edge replication).
    pub fn extended_right(&self, extra_px: usize) -> ImageRgb {
        let w = self.width + extra_px;
        let mut data = Vec::with_capacity(3 * self.height * w);
        for row in self.data.chunks_exact(self.width) {
            data.extend_from_slice(row);
            data.extend(std::iter::repeat_n(row[self.width - 1], extra_px));
        }
        ImageRgb { width: w, height: self.height, data }
    }

    /// Luma (ITU-R BT.601 weights), `[H, W]`.
    pub fn luma(&self) -> Vec<f32> {
        let (r, g, b) = (self.plane(0), self.plane(1), self.plane(2));
        r.iter().zip(g).zip(b).map(|((r, g), b)| 0.299 * r + 0.587 * g + 0.114 * b).collect()
    }

    /// Interleaved 8-bit RGB (`[H, W, 3]`), rounding and clamping to `[0, 255]`.
    pub fn to_interleaved_u8(&self) -> Vec<u8> {
        let n = self.width * self.height;
        let mut out = vec![0u8; 3 * n];
        for i in 0..n {
            for c in 0..3 {
                out[3 * i + c] = (self.data[c * n + i].clamp(0.0, 1.0) * 255.0).round() as u8;
            }
        }
        out
    }
}

/// A rectified stereo pair: left and right images of the same size.
#[derive(Debug, Clone, PartialEq)]
pub struct StereoPair {
    left: ImageRgb,
    right: ImageRgb,
}

impl StereoPair {
    /// Pairs two images, refusing images of different sizes.
    pub fn new(left: ImageRgb, right: ImageRgb) -> Result<Self, CoreError> {
        if left.width() != right.width() || left.height() != right.height() {
            return Err(CoreError::SizeMismatch {
                what: "stereo pair (left vs right)",
                a_width: left.width(),
                a_height: left.height(),
                b_width: right.width(),
                b_height: right.height(),
            });
        }
        Ok(Self { left, right })
    }

    /// The left image.
    pub fn left(&self) -> &ImageRgb {
        &self.left
    }

    /// The right image.
    pub fn right(&self) -> &ImageRgb {
        &self.right
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.left.width()
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.left.height()
    }

    /// Splits the pair into its images.
    pub fn into_parts(self) -> (ImageRgb, ImageRgb) {
        (self.left, self.right)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn planar_layout_and_u8_round_trip() {
        let rgb: Vec<u8> = (0..2 * 3 * 3).map(|v| (v * 10) as u8).collect();
        let img = ImageRgb::from_interleaved_u8(3, 2, &rgb).unwrap();
        assert_eq!(img.get(0, 1, 0), 30.0 / 255.0);
        assert_eq!(img.get(2, 2, 1), 170.0 / 255.0);
        assert_eq!(img.to_interleaved_u8(), rgb);
    }

    #[test]
    fn extended_right_repeats_the_last_column_of_each_row_and_channel() {
        let rgb: Vec<u8> = (0..2 * 3 * 3).map(|v| (v * 10) as u8).collect();
        let img = ImageRgb::from_interleaved_u8(3, 2, &rgb).unwrap();
        let e = img.extended_right(2);
        assert_eq!((e.width(), e.height()), (5, 2));
        for c in 0..3 {
            for y in 0..2 {
                for x in 0..5 {
                    assert_eq!(e.get(c, x, y), img.get(c, x.min(2), y), "c {c} x {x} y {y}");
                }
            }
        }
        assert_eq!(img.extended_right(0), img);
    }

    #[test]
    fn mirrored_reverses_each_row_of_each_channel() {
        let rgb: Vec<u8> = (0..2 * 3 * 3).map(|v| (v * 10) as u8).collect();
        let img = ImageRgb::from_interleaved_u8(3, 2, &rgb).unwrap();
        let m = img.mirrored();
        for c in 0..3 {
            for y in 0..2 {
                for x in 0..3 {
                    assert_eq!(m.get(c, x, y), img.get(c, 2 - x, y), "c {c} x {x} y {y}");
                }
            }
        }
        assert_eq!(m.mirrored(), img);
    }

    #[test]
    fn rejects_wrong_buffer_and_empty() {
        assert!(matches!(
            ImageRgb::from_planar(2, 2, vec![0.0; 11]),
            Err(CoreError::BufferSize { expected: 12, actual: 11, .. })
        ));
        assert!(matches!(ImageRgb::from_planar(0, 2, vec![]), Err(CoreError::Empty { .. })));
    }

    #[test]
    fn pair_rejects_size_mismatch() {
        let a = ImageRgb::filled(4, 3, [0.0; 3]).unwrap();
        let b = ImageRgb::filled(4, 2, [0.0; 3]).unwrap();
        let err = StereoPair::new(a, b).unwrap_err();
        assert!(err.to_string().contains("4×3 vs 4×2"), "{err}");
    }
}
