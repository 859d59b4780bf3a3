//! Datasets built from other datasets: several sources mixed into one training set (synthetic
//! pairs with truth next to real pairs for photometric fine-tuning), and a source seen at another
//! scale.

use crate::augment::resize_sample;
use crate::sample::out_of_range;
use crate::{DataError, StereoDataset, StereoSample};
use std::sync::Arc;

/// The samples of several datasets one after the other, each part repeated `repeat` times, so a
/// small source (13 real pairs) can weigh as much per epoch as it should next to a large one
/// (3000 synthetic pairs). The batch loader's epoch permutation then interleaves them.
pub struct MixedDataset {
    name: String,
    /// (dataset, repeat, first index of the part in the mix).
    parts: Vec<(Arc<dyn StereoDataset>, usize, usize)>,
    len: usize,
}

impl MixedDataset {
    /// Mixes `parts` (dataset, times its samples appear per epoch).
    pub fn new(parts: Vec<(Arc<dyn StereoDataset>, usize)>) -> Result<Self, DataError> {
        if parts.is_empty() {
            return Err(DataError::Config { setting: "mixed dataset", message: "no sources".into() });
        }
        let mut names = Vec::with_capacity(parts.len());
        let mut placed = Vec::with_capacity(parts.len());
        let mut start = 0usize;
        for (ds, repeat) in parts {
            if repeat == 0 || ds.is_empty() {
                return Err(DataError::Config {
                    setting: "mixed dataset",
                    message: format!(
                        "source {} has {} samples × repeat {repeat}: nothing to mix",
                        ds.name(),
                        ds.len()
                    ),
                });
            }
            names.push(if repeat == 1 { ds.name().to_string() } else { format!("{}×{repeat}", ds.name()) });
            let n = ds.len() * repeat;
            placed.push((ds, repeat, start));
            start += n;
        }
        Ok(Self { name: format!("mix[{}]", names.join(" + ")), parts: placed, len: start })
    }

    /// Which part sample `i` of the mix comes from, and its index there.
    pub fn locate(&self, i: usize) -> Option<(usize, usize)> {
        if i >= self.len {
            return None;
        }
        // The last part that starts at or before i.
        let k = self.parts.partition_point(|(_, _, start)| *start <= i) - 1;
        let (ds, _, start) = &self.parts[k];
        Some((k, (i - start) % ds.len()))
    }
}

impl StereoDataset for MixedDataset {
    fn name(&self) -> &str {
        &self.name
    }
    fn len(&self) -> usize {
        self.len
    }
    fn get(&self, i: usize) -> Result<StereoSample, DataError> {
        let (k, j) = self.locate(i).ok_or_else(|| out_of_range(&self.name, i, self.len))?;
        self.parts[k].0.get(j)
    }
}

/// Another dataset resized by one factor on load (images, truth and LIDAR, disparities scaled with
/// the width, calibration following): for sources whose disparities exceed the network's range at
/// their native size, such as 640×480 pairs of a close-range indoor rig.
pub struct RescaledDataset {
    name: String,
    inner: Arc<dyn StereoDataset>,
    factor: f32,
}

impl RescaledDataset {
    /// `inner` at `factor` times its size (`0 < factor ≤ 4`).
    pub fn new(inner: Arc<dyn StereoDataset>, factor: f32) -> Result<Self, DataError> {
        if !(factor.is_finite() && factor > 0.0 && factor <= 4.0) {
            return Err(DataError::Config {
                setting: "dataset scale",
                message: format!("{factor} for {}: expected a factor in (0, 4]", inner.name()),
            });
        }
        Ok(Self { name: format!("{}@{factor}", inner.name()), inner, factor })
    }
}

impl StereoDataset for RescaledDataset {
    fn name(&self) -> &str {
        &self.name
    }
    fn len(&self) -> usize {
        self.inner.len()
    }
    fn get(&self, i: usize) -> Result<StereoSample, DataError> {
        let s = self.inner.get(i)?;
        let size = |n: usize| ((n as f32 * self.factor).round() as usize).max(1);
        resize_sample(&s, size(s.width()), size(s.height()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::InMemoryDataset;
    use stereodnn_core::{DisparityMap, ImageRgb};

    fn set(name: &str, n: usize, w: usize, h: usize) -> Arc<dyn StereoDataset> {
        let samples = (0..n)
            .map(|k| {
                let img = ImageRgb::filled(w, h, [k as f32 / 10.0; 3]).unwrap();
                StereoSample::from_images(format!("{name}{k}"), img.clone(), img)
            })
            .collect();
        Arc::new(InMemoryDataset::new(name, samples).unwrap())
    }

    #[test]
    fn mixed_dataset_repeats_each_part_in_order() {
        let mix = MixedDataset::new(vec![(set("a", 3, 4, 2), 1), (set("b", 2, 4, 2), 3)]).unwrap();
        assert_eq!(mix.len(), 3 + 2 * 3);
        assert_eq!(mix.name(), "mix[a + b×3]");
        let names: Vec<String> = (0..mix.len()).map(|i| mix.get(i).unwrap().name).collect();
        assert_eq!(names, ["a0", "a1", "a2", "b0", "b1", "b0", "b1", "b0", "b1"]);
        let err = mix.get(9).unwrap_err().to_string();
        assert!(err.contains("sample 9 out of range"), "{err}");
    }

    #[test]
    fn mixed_dataset_refuses_empty_parts_naming_them() {
        let err = MixedDataset::new(vec![(set("a", 3, 4, 2), 1), (set("empty", 0, 4, 2), 2)]).err().unwrap();
        assert!(err.to_string().contains("empty has 0 samples"), "{err}");
        let err = MixedDataset::new(vec![(set("a", 3, 4, 2), 0)]).err().unwrap();
        assert!(err.to_string().contains("repeat 0"), "{err}");
        assert!(MixedDataset::new(vec![]).is_err());
    }

    #[test]
    fn rescaled_dataset_scales_sizes_and_disparities() {
        let img = ImageRgb::filled(8, 6, [0.5; 3]).unwrap();
        let mut s = StereoSample::from_images("x", img.clone(), img);
        s.disp_left = Some(DisparityMap::new(8, 6, vec![4.0; 48], vec![true; 48]).unwrap());
        let inner: Arc<dyn StereoDataset> = Arc::new(InMemoryDataset::new("m", vec![s]).unwrap());
        let half = RescaledDataset::new(inner.clone(), 0.5).unwrap();
        let r = half.get(0).unwrap();
        assert_eq!((r.width(), r.height()), (4, 3));
        let d = r.disp_left.unwrap();
        assert!(d.values_px().iter().all(|v| (*v - 2.0).abs() < 1e-6), "{:?}", d.values_px());
        assert_eq!(half.name(), "m@0.5");
        for bad in [0.0, -1.0, 5.0, f32::NAN] {
            let err = RescaledDataset::new(inner.clone(), bad).err().unwrap().to_string();
            assert!(err.contains("expected a factor in (0, 4]"), "{err}");
        }
    }
}
