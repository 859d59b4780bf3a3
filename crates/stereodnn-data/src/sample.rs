//! One stereo sample with whatever truth its dataset has, and the dataset trait.

use crate::DataError;
use stereodnn_core::{DisparityMap, ImageRgb, StereoCalibration};

/// A rectified stereo pair with the truth its dataset provides.
///
/// Every map has the size of `left` (checked by [`StereoSample::validate`]); disparities are in
/// pixels of this sample's resolution, with `left(x, y) ≈ right(x − disp_left(x, y), y)` and
/// `right(x, y) ≈ left(x + disp_right(x, y), y)`.
#[derive(Debug, Clone, PartialEq)]
pub struct StereoSample {
    /// Name unique within its dataset (e.g. `000012_10` or `2011_09_26_drive_0001_sync/0000000005`).
    pub name: String,
    /// Left image, RGB in `[0, 1]`.
    pub left: ImageRgb,
    /// Right image, RGB in `[0, 1]`.
    pub right: ImageRgb,
    /// Dense or semi-dense truth of the left view (KITTI `disp_occ_0`).
    pub disp_left: Option<DisparityMap>,
    /// Dense or semi-dense truth of the right view.
    pub disp_right: Option<DisparityMap>,
    /// Sparse LIDAR disparity of the left view, px.
    pub lidar_left: Option<DisparityMap>,
    /// Sparse LIDAR disparity of the right view, px.
    pub lidar_right: Option<DisparityMap>,
    /// Left pixels visible in the right view (KITTI `disp_noc_0` validity), row-major.
    pub noc_mask: Option<Vec<bool>>,
    /// Object map, row-major: 0 = background, > 0 = foreground object.
    pub obj_map: Option<Vec<u8>>,
    /// Calibration of the rectified rig at this sample's resolution.
    pub calib: Option<StereoCalibration>,
}

impl StereoSample {
    /// A sample with images only.
    pub fn from_images(name: impl Into<String>, left: ImageRgb, right: ImageRgb) -> Self {
        Self {
            name: name.into(),
            left,
            right,
            disp_left: None,
            disp_right: None,
            lidar_left: None,
            lidar_right: None,
            noc_mask: None,
            obj_map: None,
            calib: None,
        }
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.left.width()
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.left.height()
    }

    /// Checks that the right image and every map have the size of the left image.
    pub fn validate(&self) -> Result<(), DataError> {
        let (w, h) = (self.width(), self.height());
        let bad = |what: &str, ww: usize, hh: usize| DataError::Sample {
            name: self.name.clone(),
            message: format!("{what} is {ww}×{hh} but the left image is {w}×{h}"),
        };
        if (self.right.width(), self.right.height()) != (w, h) {
            return Err(bad("right image", self.right.width(), self.right.height()));
        }
        let maps = [
            ("left disparity", &self.disp_left),
            ("right disparity", &self.disp_right),
            ("left LIDAR", &self.lidar_left),
            ("right LIDAR", &self.lidar_right),
        ];
        for (what, map) in maps {
            if let Some(m) = map {
                if (m.width(), m.height()) != (w, h) {
                    return Err(bad(what, m.width(), m.height()));
                }
            }
        }
        let n = w * h;
        if let Some(m) = &self.noc_mask {
            if m.len() != n {
                return Err(DataError::Sample {
                    name: self.name.clone(),
                    message: format!("noc mask has {} values, {w}×{h} needs {n}", m.len()),
                });
            }
        }
        if let Some(m) = &self.obj_map {
            if m.len() != n {
                return Err(DataError::Sample {
                    name: self.name.clone(),
                    message: format!("object map has {} values, {w}×{h} needs {n}", m.len()),
                });
            }
        }
        Ok(())
    }

    /// The left truth restricted to non-occluded pixels (KITTI `disp_noc_0`), if both exist.
    pub fn disp_left_noc(&self) -> Option<DisparityMap> {
        let d = self.disp_left.as_ref()?;
        let m = self.noc_mask.as_ref()?;
        d.masked(m).ok()
    }
}

/// A dataset of stereo samples, random access by index.
///
/// Readers only find files and decode them; augmentation lives in [`crate::augment`] and
/// batching in [`crate::BatchLoader`].
pub trait StereoDataset: Send + Sync {
    /// A short name for messages and reports (e.g. `kitti2015/training`).
    fn name(&self) -> &str;
    /// Number of samples.
    fn len(&self) -> usize;
    /// Loads sample `i` (`0 ≤ i < len`).
    fn get(&self, i: usize) -> Result<StereoSample, DataError>;
    /// Whether the dataset has no samples.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The error for an index past the end of `dataset`.
pub(crate) fn out_of_range(dataset: &str, index: usize, len: usize) -> DataError {
    DataError::OutOfRange { dataset: dataset.to_string(), index, len }
}

/// A dataset of samples held in memory (tests, small validation sets).
#[derive(Debug, Clone)]
pub struct InMemoryDataset {
    name: String,
    samples: Vec<StereoSample>,
}

impl InMemoryDataset {
    /// Wraps `samples` after checking each one.
    pub fn new(name: impl Into<String>, samples: Vec<StereoSample>) -> Result<Self, DataError> {
        for s in &samples {
            s.validate()?;
        }
        Ok(Self { name: name.into(), samples })
    }
}

impl StereoDataset for InMemoryDataset {
    fn name(&self) -> &str {
        &self.name
    }
    fn len(&self) -> usize {
        self.samples.len()
    }
    fn get(&self, i: usize) -> Result<StereoSample, DataError> {
        self.samples.get(i).cloned().ok_or_else(|| out_of_range(&self.name, i, self.samples.len()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validate_names_the_mismatching_part() {
        let l = ImageRgb::filled(4, 3, [0.5; 3]).unwrap();
        let mut s = StereoSample::from_images("a", l.clone(), l);
        assert!(s.validate().is_ok());
        s.lidar_right = Some(DisparityMap::invalid(4, 2).unwrap());
        let err = s.validate().unwrap_err().to_string();
        assert!(err.contains("right LIDAR is 4×2"), "{err}");
        s.lidar_right = None;
        s.obj_map = Some(vec![0; 11]);
        assert!(s.validate().unwrap_err().to_string().contains("object map"));
    }

    #[test]
    fn in_memory_dataset_reports_out_of_range() {
        let l = ImageRgb::filled(2, 2, [0.0; 3]).unwrap();
        let ds = InMemoryDataset::new("mem", vec![StereoSample::from_images("x", l.clone(), l)]).unwrap();
        assert_eq!(ds.len(), 1);
        assert!(ds.get(0).is_ok());
        let err = ds.get(3).unwrap_err().to_string();
        assert!(err.contains("sample 3 out of range"), "{err}");
    }
}
