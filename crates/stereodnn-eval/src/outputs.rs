//! What is written for every image: colour disparity, KITTI error map, raw prediction, and the
//! KITTI benchmark's submission files.

use crate::result::ImageResult;
use crate::EvalError;
use std::path::{Path, PathBuf};
use stereodnn_core::DisparityMap;
use stereodnn_data::StereoSample;
use stereodnn_viz::Colormap;

/// Receives every evaluated image with its prediction (at the sample's resolution, exactly as
/// scored).
pub trait ImageSink {
    /// Called once per image, after scoring.
    fn image(
        &mut self,
        sample: &StereoSample,
        prediction_px: &DisparityMap,
        result: &ImageResult,
    ) -> Result<(), EvalError>;
}

/// A sample name as a file name: characters other than ASCII letters, digits, `.`, `-` and `_`
/// become `_` (SceneFlow and KITTI raw names hold `/`).
pub fn file_stem_for(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '_') { c } else { '_' })
        .collect();
    if s.is_empty() || s.starts_with('.') {
        format!("_{s}")
    } else {
        s
    }
}

pub(crate) fn create_dir(dir: &Path) -> Result<(), EvalError> {
    std::fs::create_dir_all(dir).map_err(|source| EvalError::File { path: dir.to_path_buf(), source })
}

/// Writes, per image, into one folder: `<name>_disp.png` (KITTI colour map, the same scale for
/// every image), `<name>_error.png` (the devkit's log-colour error map, when there is truth;
/// darker where the pixel is occluded) and, on request, `pred/<name>.pfm` (the scored
/// prediction, lossless).
#[derive(Debug, Clone)]
pub struct ImageWriter {
    dir: PathBuf,
    colour_max_disp_px: f32,
    save_predictions: bool,
}

impl ImageWriter {
    /// A writer into `dir` (created); disparities are coloured on `[0, colour_max_disp_px]`.
    pub fn new(dir: &Path, colour_max_disp_px: f32, save_predictions: bool) -> Result<Self, EvalError> {
        create_dir(dir)?;
        if save_predictions {
            create_dir(&dir.join("pred"))?;
        }
        Ok(Self { dir: dir.to_path_buf(), colour_max_disp_px, save_predictions })
    }

    /// The colour disparity file of an image.
    pub fn disparity_file(name: &str) -> String {
        format!("{}_disp.png", file_stem_for(name))
    }

    /// The error map file of an image.
    pub fn error_file(name: &str) -> String {
        format!("{}_error.png", file_stem_for(name))
    }

    /// The left image file of an image (written for the index page's worst images).
    pub fn left_file(name: &str) -> String {
        format!("{}_left.png", file_stem_for(name))
    }

    /// The raw prediction file of an image, relative to the folder.
    pub fn prediction_file(name: &str) -> String {
        format!("pred/{}.pfm", file_stem_for(name))
    }
}

impl ImageSink for ImageWriter {
    fn image(
        &mut self,
        sample: &StereoSample,
        prediction_px: &DisparityMap,
        _result: &ImageResult,
    ) -> Result<(), EvalError> {
        let (w, h) = (prediction_px.width(), prediction_px.height());
        let rgb = stereodnn_viz::colorize(prediction_px, Colormap::Kitti, self.colour_max_disp_px);
        stereodnn_io::write_rgb_png(&self.dir.join(Self::disparity_file(&sample.name)), w, h, &rgb)?;
        if let Some(gt) = &sample.disp_left {
            let rgb = stereodnn_viz::kitti_error_image(prediction_px, gt, sample.noc_mask.as_deref(), false);
            stereodnn_io::write_rgb_png(&self.dir.join(Self::error_file(&sample.name)), w, h, &rgb)?;
        }
        if self.save_predictions {
            stereodnn_io::pfm::write_pfm(&self.dir.join(Self::prediction_file(&sample.name)), prediction_px)?;
        }
        Ok(())
    }
}

/// Writes the KITTI stereo benchmark's submission: `DIR/disp_0/<name>.png` (e.g.
/// `000000_10.png`), 16-bit grey PNG at the image's original size, `I = max(round(d · 256), 1)`,
/// 0 = no estimate (the server fills those by background interpolation).
#[derive(Debug, Clone)]
pub struct KittiSubmission {
    dir: PathBuf,
    written: usize,
}

impl KittiSubmission {
    /// A submission folder (`DIR/disp_0/` is created).
    pub fn new(dir: &Path) -> Result<Self, EvalError> {
        create_dir(&dir.join("disp_0"))?;
        Ok(Self { dir: dir.to_path_buf(), written: 0 })
    }

    /// The file of an image.
    pub fn file(&self, name: &str) -> PathBuf {
        self.dir.join("disp_0").join(format!("{}.png", file_stem_for(name)))
    }

    /// Files written so far.
    pub fn written(&self) -> usize {
        self.written
    }
}

impl ImageSink for KittiSubmission {
    fn image(
        &mut self,
        sample: &StereoSample,
        prediction_px: &DisparityMap,
        _result: &ImageResult,
    ) -> Result<(), EvalError> {
        if (prediction_px.width(), prediction_px.height()) != (sample.width(), sample.height()) {
            return Err(EvalError::Config(format!(
                "{}: prediction is {}×{}, the image {}×{}",
                sample.name,
                prediction_px.width(),
                prediction_px.height(),
                sample.width(),
                sample.height()
            )));
        }
        stereodnn_io::write_kitti_disparity(&self.file(&sample.name), prediction_px)?;
        self.written += 1;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stereodnn_core::ImageRgb;

    #[test]
    fn file_names_are_safe() {
        assert_eq!(file_stem_for("000012_10"), "000012_10");
        assert_eq!(file_stem_for("TRAIN/A/0000/0006"), "TRAIN_A_0000_0006");
        assert_eq!(file_stem_for(""), "_");
        assert_eq!(file_stem_for("../x"), "_.._x");
    }

    #[test]
    fn writers_write_what_they_promise() {
        let dir = tempfile::tempdir().unwrap();
        let img = ImageRgb::filled(4, 2, [0.2; 3]).unwrap();
        let mut s = StereoSample::from_images("000003_10", img.clone(), img);
        let pred =
            DisparityMap::new(4, 2, vec![1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 200.0], vec![true; 8]).unwrap();
        let result = ImageResult {
            index: 0,
            name: s.name.clone(),
            width: 4,
            height: 2,
            time_ms: 1.0,
            max_disp_px: None,
            summary: None,
            counts: None,
            photometric: Default::default(),
        };
        let mut w = ImageWriter::new(&dir.path().join("m"), 8.0, true).unwrap();
        w.image(&s, &pred, &result).unwrap();
        assert!(dir.path().join("m/000003_10_disp.png").is_file());
        assert!(!dir.path().join("m/000003_10_error.png").exists());
        s.disp_left = Some(pred.clone());
        w.image(&s, &pred, &result).unwrap();
        let err = image::open(dir.path().join("m/000003_10_error.png")).unwrap().to_rgb8();
        assert_eq!(err.get_pixel(0, 0).0, [49, 54, 149]); // zero error: the first colour
        let back = stereodnn_io::pfm::read_pfm(&dir.path().join("m/pred/000003_10.pfm")).unwrap();
        assert_eq!(back.values_px(), pred.values_px());

        let mut sub = KittiSubmission::new(&dir.path().join("sub")).unwrap();
        sub.image(&s, &pred, &result).unwrap();
        let back = stereodnn_io::read_kitti_disparity(&dir.path().join("sub/disp_0/000003_10.png")).unwrap();
        assert_eq!(back.values_px(), pred.values_px());
        assert_eq!(sub.written(), 1);
        let small = DisparityMap::from_dense(2, 1, vec![1.0; 2]).unwrap();
        assert!(sub.image(&s, &small, &result).is_err());
    }
}
