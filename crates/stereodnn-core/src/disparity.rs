use crate::CoreError;

/// Which image of a rectified pair a disparity map (or the cost volume it comes from) belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum View {
    /// The left image's: left pixel `x` matches right pixel `x − d` (the right features slide right).
    Left,
    /// The right image's: right pixel `x` matches left pixel `x + d` (the left features slide left).
    Right,
}

/// A disparity map in pixels with an explicit validity mask.
///
/// Invalid pixels (no measurement, occluded, unknown) carry `valid = false`; their value is
/// kept at `0.0` so that buffers stay finite.
#[derive(Debug, Clone, PartialEq)]
pub struct DisparityMap {
    width: usize,
    height: usize,
    disparity_px: Vec<f32>,
    valid: Vec<bool>,
}

impl DisparityMap {
    /// Builds a map from values and a validity mask of the same length. Non-finite values are
    /// marked invalid.
    pub fn new(
        width: usize,
        height: usize,
        disparity_px: Vec<f32>,
        valid: Vec<bool>,
    ) -> Result<Self, CoreError> {
        if width == 0 || height == 0 {
            return Err(CoreError::Empty { what: "disparity map", width, height });
        }
        let expected = width * height;
        for (what, len) in [("disparity map values", disparity_px.len()), ("disparity map mask", valid.len())]
        {
            if len != expected {
                return Err(CoreError::BufferSize { what, width, height, expected, actual: len });
            }
        }
        let mut map = Self { width, height, disparity_px, valid };
        map.sanitize();
        Ok(map)
    }

    /// Builds a dense map where every finite value is valid.
    pub fn from_dense(width: usize, height: usize, disparity_px: Vec<f32>) -> Result<Self, CoreError> {
        let valid = disparity_px.iter().map(|d| d.is_finite()).collect();
        Self::new(width, height, disparity_px, valid)
    }

    /// A map with every pixel invalid.
    pub fn invalid(width: usize, height: usize) -> Result<Self, CoreError> {
        Self::new(width, height, vec![0.0; width * height], vec![false; width * height])
    }

    fn sanitize(&mut self) {
        for (d, v) in self.disparity_px.iter_mut().zip(self.valid.iter_mut()) {
            if !d.is_finite() {
                *v = false;
            }
            if !*v {
                *d = 0.0;
            }
        }
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Values in pixels, row-major; `0.0` where invalid.
    pub fn values_px(&self) -> &[f32] {
        &self.disparity_px
    }

    /// Validity mask, row-major.
    pub fn valid(&self) -> &[bool] {
        &self.valid
    }

    /// The value at `(x, y)` if valid.
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> Option<f32> {
        let i = y * self.width + x;
        self.valid[i].then_some(self.disparity_px[i])
    }

    /// Sets `(x, y)` to a valid value (or invalid when `None` or non-finite).
    #[inline]
    pub fn set(&mut self, x: usize, y: usize, value_px: Option<f32>) {
        let i = y * self.width + x;
        match value_px {
            Some(d) if d.is_finite() => {
                self.disparity_px[i] = d;
                self.valid[i] = true;
            }
            _ => {
                self.disparity_px[i] = 0.0;
                self.valid[i] = false;
            }
        }
    }

    /// The map mirrored left-right (column `x` ↔ `W − 1 − x`), values unchanged: the right
    /// view's disparity of a mirrored, swapped pair mirrored back is a left-view disparity.
    pub fn mirrored(&self) -> DisparityMap {
        let mut out = self.clone();
        for row in out.disparity_px.chunks_exact_mut(self.width) {
            row.reverse();
        }
        for row in out.valid.chunks_exact_mut(self.width) {
            row.reverse();
        }
        out
    }

    /// The map's first `width` columns (`width` ≤ the map's; the whole map otherwise).
    pub fn first_columns(&self, width: usize) -> DisparityMap {
        let width = width.clamp(1, self.width);
        let take = |v: &[f32]| v.chunks_exact(self.width).flat_map(|r| &r[..width]).copied().collect();
        let valid = self.valid.chunks_exact(self.width).flat_map(|r| &r[..width]).copied().collect();
        DisparityMap { width, height: self.height, disparity_px: take(&self.disparity_px), valid }
    }

    /// Number of valid pixels.
    pub fn valid_count(&self) -> usize {
        self.valid.iter().filter(|v| **v).count()
    }

    /// Multiplies every valid value by `factor` (e.g. after resizing an image by that factor).
    pub fn scale_values(&mut self, factor: f32) {
        for (d, v) in self.disparity_px.iter_mut().zip(&self.valid) {
            if *v {
                *d *= factor;
            }
        }
    }

    /// Largest valid value, if any.
    pub fn max_valid(&self) -> Option<f32> {
        self.disparity_px.iter().zip(&self.valid).filter(|(_, v)| **v).map(|(d, _)| *d).reduce(f32::max)
    }

    /// Keeps only pixels where `mask` is true (others become invalid).
    pub fn masked(&self, mask: &[bool]) -> Result<Self, CoreError> {
        if mask.len() != self.valid.len() {
            return Err(CoreError::BufferSize {
                what: "disparity mask",
                width: self.width,
                height: self.height,
                expected: self.valid.len(),
                actual: mask.len(),
            });
        }
        let valid = self.valid.iter().zip(mask).map(|(a, b)| *a && *b).collect();
        Self::new(self.width, self.height, self.disparity_px.clone(), valid)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_values_become_invalid() {
        let m = DisparityMap::from_dense(3, 1, vec![1.0, f32::NAN, f32::INFINITY]).unwrap();
        assert_eq!(m.get(0, 0), Some(1.0));
        assert_eq!(m.get(1, 0), None);
        assert_eq!(m.get(2, 0), None);
        assert_eq!(m.values_px(), &[1.0, 0.0, 0.0]);
        assert_eq!(m.valid_count(), 1);
    }

    #[test]
    fn first_columns_keeps_the_left_part_of_each_row() {
        let m = DisparityMap::new(
            3,
            2,
            vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
            vec![true, false, true, true, true, false],
        )
        .unwrap();
        let f = m.first_columns(2);
        assert_eq!((f.width(), f.height()), (2, 2));
        assert_eq!(f.values_px(), &[1.0, 0.0, 4.0, 5.0]);
        assert_eq!(f.valid(), &[true, false, true, true]);
        assert_eq!(m.first_columns(3), m);
        assert_eq!(m.first_columns(9), m);
    }

    #[test]
    fn mirrored_reverses_values_and_mask_by_row() {
        let m = DisparityMap::new(
            3,
            2,
            vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
            vec![true, false, true, true, true, false],
        )
        .unwrap();
        let f = m.mirrored();
        assert_eq!(f.values_px(), &[3.0, 0.0, 1.0, 0.0, 5.0, 4.0]);
        assert_eq!(f.valid(), &[true, false, true, false, true, true]);
        assert_eq!(f.mirrored(), m);
    }

    #[test]
    fn scale_and_mask() {
        let mut m = DisparityMap::new(2, 1, vec![2.0, 3.0], vec![true, false]).unwrap();
        m.scale_values(0.5);
        assert_eq!(m.get(0, 0), Some(1.0));
        let masked = m.masked(&[false, true]).unwrap();
        assert_eq!(masked.valid_count(), 0);
        assert!(m.masked(&[true]).is_err());
    }
}
