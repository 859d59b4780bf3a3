//! KITTI 2015 / 2012 stereo benchmarks, and our synthetic sets (same layout, more folders).

use super::list_files;
use crate::sample::out_of_range;
use crate::synth::writer::{SynthManifest, MANIFEST_FILE, MANIFEST_FORMAT};
use crate::{DataError, StereoDataset, StereoSample};
use std::path::{Path, PathBuf};
use stereodnn_core::StereoCalibration;
use stereodnn_io::{calib, masks};

/// Which KITTI stereo benchmark.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KittiVersion {
    /// KITTI 2015 (scene flow): `image_2`, `image_3`, `disp_occ_0`, `disp_noc_0`, `obj_map`,
    /// calibration `calib_cam_to_cam/NNNNNN.txt`.
    Kitti2015,
    /// KITTI 2012: `colored_0`, `colored_1`, `disp_occ`, `disp_noc`, calibration `calib/NNNNNN.txt`.
    Kitti2012,
}

/// `training/` (with truth) or `testing/` (images only).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KittiSplit {
    /// 200 (2015) / 194 (2012) pairs with truth.
    Training,
    /// Images only.
    Testing,
}

impl KittiSplit {
    fn folder(self) -> &'static str {
        match self {
            KittiSplit::Training => "training",
            KittiSplit::Testing => "testing",
        }
    }
}

struct Folders {
    left: &'static str,
    right: &'static str,
    occ: &'static str,
    noc: &'static str,
    calib: &'static str,
}

impl KittiVersion {
    fn folders(self) -> Folders {
        match self {
            KittiVersion::Kitti2015 => Folders {
                left: "image_2",
                right: "image_3",
                occ: "disp_occ_0",
                noc: "disp_noc_0",
                calib: "calib_cam_to_cam",
            },
            KittiVersion::Kitti2012 => Folders {
                left: "colored_0",
                right: "colored_1",
                occ: "disp_occ",
                noc: "disp_noc",
                calib: "calib",
            },
        }
    }
}

/// The reference frames (`NNNNNN_10.png`) of a KITTI stereo split.
///
/// `root` may be the extracted archive (holding `training/` and `testing/`) or the split folder
/// itself. Calibration is looked up in `<split>/calib_cam_to_cam/` (2015, as the separate
/// calibration archive extracts) or `<split>/calib/` (2012), and `<root>/<split>/…` next to it.
/// Besides the official folders, `disp_occ_right`, `lidar_left` and `lidar_right` (written by
/// `stereodnn synth`) are read when present.
#[derive(Debug, Clone)]
pub struct KittiStereo {
    name: String,
    split_dir: PathBuf,
    calib_dirs: Vec<PathBuf>,
    version: KittiVersion,
    frames: Vec<String>,
    calib_override: Option<StereoCalibration>,
}

impl KittiStereo {
    /// Lists the frames of `split` under `root`.
    pub fn open(root: &Path, version: KittiVersion, split: KittiSplit) -> Result<Self, DataError> {
        let f = version.folders();
        let dataset = match version {
            KittiVersion::Kitti2015 => "KITTI 2015",
            KittiVersion::Kitti2012 => "KITTI 2012",
        };
        let split_dir = if root.join(split.folder()).join(f.left).is_dir() {
            root.join(split.folder())
        } else if root.join(f.left).is_dir() {
            root.to_path_buf()
        } else {
            return Err(DataError::layout(
                dataset,
                root,
                format!("neither {0}/{1}/ nor {1}/ exists", split.folder(), f.left),
            ));
        };
        let frames: Vec<String> = list_files(&split_dir.join(f.left), |n| n.ends_with("_10.png"))?
            .iter()
            .filter_map(|p| p.file_name()?.to_str()?.strip_suffix("_10.png").map(str::to_string))
            .collect();
        if frames.is_empty() {
            return Err(DataError::layout(dataset, &split_dir, format!("no NNNNNN_10.png in {}/", f.left)));
        }
        let calib_dirs =
            vec![split_dir.join(f.calib), root.join(split.folder()).join(f.calib), root.join(f.calib)];
        let name = format!("{}/{}", dataset.to_lowercase().replace(' ', ""), split.folder());
        Ok(Self { name, split_dir, calib_dirs, version, frames, calib_override: None })
    }

    /// Frame ids (`000000`, …) in index order.
    pub fn frames(&self) -> &[String] {
        &self.frames
    }

    fn calibration(&self, frame: &str) -> Result<Option<StereoCalibration>, DataError> {
        if let Some(c) = self.calib_override {
            return Ok(Some(c));
        }
        for dir in &self.calib_dirs {
            let p = dir.join(format!("{frame}.txt"));
            if p.is_file() {
                let c = calib::read_kitti_cam_to_cam(&p)?;
                return Ok(Some(calib::kitti_stereo_calibration(&c)?));
            }
        }
        Ok(None)
    }
}

fn optional_disparity(path: &Path) -> Result<Option<stereodnn_core::DisparityMap>, DataError> {
    if path.is_file() {
        Ok(Some(stereodnn_io::read_kitti_disparity(path)?))
    } else {
        Ok(None)
    }
}

impl StereoDataset for KittiStereo {
    fn name(&self) -> &str {
        &self.name
    }
    fn len(&self) -> usize {
        self.frames.len()
    }
    fn get(&self, i: usize) -> Result<StereoSample, DataError> {
        let frame = self.frames.get(i).ok_or_else(|| out_of_range(&self.name, i, self.frames.len()))?;
        let f = self.version.folders();
        let file = format!("{frame}_10.png");
        let d = &self.split_dir;
        let pair = stereodnn_io::read_stereo_pair(&d.join(f.left).join(&file), &d.join(f.right).join(&file))?;
        let (left, right) = pair.into_parts();
        let mut s = StereoSample::from_images(format!("{frame}_10"), left, right);
        s.disp_left = optional_disparity(&d.join(f.occ).join(&file))?;
        let noc = d.join(f.noc).join(&file);
        if noc.is_file() {
            s.noc_mask = Some(masks::read_noc_mask(&noc)?.2);
        }
        let obj = d.join("obj_map").join(&file);
        if obj.is_file() {
            s.obj_map = Some(masks::read_obj_map(&obj)?.2);
        }
        s.disp_right = optional_disparity(&d.join("disp_occ_right").join(&file))?;
        s.lidar_left = optional_disparity(&d.join("lidar_left").join(&file))?;
        s.lidar_right = optional_disparity(&d.join("lidar_right").join(&file))?;
        s.calib = self.calibration(frame)?;
        s.validate()?;
        Ok(s)
    }
}

/// A dataset written by `stereodnn synth` ([`crate::synth::write_dataset`]): the KITTI 2015
/// layout under `training/` with the right-view truth and LIDAR of both views, and the
/// calibration and settings in `synth.json`.
#[derive(Debug, Clone)]
pub struct SynthFolder {
    inner: KittiStereo,
    manifest: SynthManifest,
}

impl SynthFolder {
    /// Opens the folder `root` (the one holding `synth.json`).
    pub fn open(root: &Path) -> Result<Self, DataError> {
        let path = root.join(MANIFEST_FILE);
        let text = std::fs::read_to_string(&path).map_err(|e| DataError::file(&path, e))?;
        let manifest: SynthManifest =
            serde_json::from_str(&text).map_err(|e| DataError::format(&path, e.to_string()))?;
        if manifest.format != MANIFEST_FORMAT {
            return Err(DataError::format(
                &path,
                format!("format {:?} is not {MANIFEST_FORMAT:?}", manifest.format),
            ));
        }
        let mut inner = KittiStereo::open(root, KittiVersion::Kitti2015, KittiSplit::Training)?;
        inner.calib_override = Some(manifest.calibration);
        inner.name = format!("synth:{}", root.display());
        Ok(Self { inner, manifest })
    }

    /// How the dataset was made.
    pub fn manifest(&self) -> &SynthManifest {
        &self.manifest
    }
}

impl StereoDataset for SynthFolder {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn len(&self) -> usize {
        self.inner.len()
    }
    fn get(&self, i: usize) -> Result<StereoSample, DataError> {
        self.inner.get(i)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stereodnn_core::DisparityMap;

    fn write_rgb(path: &Path, w: usize, h: usize, seed: u8) {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i as u8).wrapping_mul(seed)).collect();
        stereodnn_io::write_rgb_png(path, w, h, &rgb).unwrap();
    }

    fn write_disp(path: &Path, w: usize, h: usize, value: f32, valid_every: usize) {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        let values = vec![value; w * h];
        let valid = (0..w * h).map(|i| i % valid_every == 0).collect();
        stereodnn_io::write_kitti_disparity(path, &DisparityMap::new(w, h, values, valid).unwrap()).unwrap();
    }

    #[test]
    fn kitti2015_training_with_calibration_and_masks() {
        let dir = tempfile::tempdir().unwrap();
        let t = dir.path().join("training");
        for id in ["000000", "000001"] {
            write_rgb(&t.join("image_2").join(format!("{id}_10.png")), 8, 4, 3);
            write_rgb(&t.join("image_3").join(format!("{id}_10.png")), 8, 4, 5);
            // The second frame of the scene-flow pair must be ignored.
            write_rgb(&t.join("image_2").join(format!("{id}_11.png")), 8, 4, 7);
            write_disp(&t.join("disp_occ_0").join(format!("{id}_10.png")), 8, 4, 12.5, 1);
            write_disp(&t.join("disp_noc_0").join(format!("{id}_10.png")), 8, 4, 12.5, 2);
        }
        let obj: Vec<u8> = (0..32).map(|i| u8::from(i >= 16)).collect();
        std::fs::create_dir_all(t.join("obj_map")).unwrap();
        image::GrayImage::from_raw(8, 4, obj.clone()).unwrap().save(t.join("obj_map/000001_10.png")).unwrap();
        std::fs::create_dir_all(t.join("calib_cam_to_cam")).unwrap();
        let c = StereoCalibration::new(721.5377, 609.5593, 172.854, 0.5327, 0.0).unwrap();
        let text = crate::synth::writer::kitti_cam_to_cam_text(8, 4, &c);
        std::fs::write(t.join("calib_cam_to_cam/000001.txt"), text).unwrap();

        let ds = KittiStereo::open(dir.path(), KittiVersion::Kitti2015, KittiSplit::Training).unwrap();
        assert_eq!(ds.len(), 2);
        assert_eq!(ds.name(), "kitti2015/training");
        let s0 = ds.get(0).unwrap();
        assert_eq!(s0.name, "000000_10");
        assert_eq!(s0.disp_left.as_ref().unwrap().get(3, 1), Some(12.5));
        assert_eq!(s0.noc_mask.as_ref().unwrap().iter().filter(|v| **v).count(), 16);
        assert!(s0.calib.is_none() && s0.obj_map.is_none() && s0.lidar_left.is_none());
        let s1 = ds.get(1).unwrap();
        assert_eq!(s1.obj_map.as_ref().unwrap(), &obj);
        let cal = s1.calib.unwrap();
        assert!((cal.baseline_m - 0.5327).abs() < 1e-6 && (cal.focal_px - 721.5377).abs() < 1e-6);
        assert!(ds.get(2).is_err());
        // Pointing at the split folder itself works too; testing/ is missing here.
        assert_eq!(KittiStereo::open(&t, KittiVersion::Kitti2015, KittiSplit::Training).unwrap().len(), 2);
        let err = KittiStereo::open(dir.path(), KittiVersion::Kitti2015, KittiSplit::Testing).unwrap_err();
        assert!(err.to_string().contains("testing/image_2"), "{err}");
    }

    #[test]
    fn kitti2012_uses_colored_folders() {
        let dir = tempfile::tempdir().unwrap();
        let t = dir.path().join("training");
        write_rgb(&t.join("colored_0/000007_10.png"), 6, 3, 3);
        write_rgb(&t.join("colored_1/000007_10.png"), 6, 3, 9);
        write_disp(&t.join("disp_occ/000007_10.png"), 6, 3, 40.0, 1);
        write_disp(&t.join("disp_noc/000007_10.png"), 6, 3, 40.0, 3);
        std::fs::create_dir_all(t.join("calib")).unwrap();
        // KITTI 2012 calibration uses the P0..P3 keys.
        let p = |tx: f64| format!("7.070912e+02 0 6.018873e+02 {tx} 0 7.070912e+02 1.831104e+02 0 0 0 1 0");
        let text = format!("P0: {}\nP1: {}\nP2: {}\nP3: {}\n", p(0.0), p(-379.8145), p(46.88), p(-333.0));
        std::fs::write(t.join("calib/000007.txt"), text + "R0_rect: 1 0 0 0 1 0 0 0 1\n").unwrap();
        let ds = KittiStereo::open(dir.path(), KittiVersion::Kitti2012, KittiSplit::Training).unwrap();
        let s = ds.get(0).unwrap();
        assert_eq!(s.disp_left.unwrap().get(5, 2), Some(40.0));
        assert_eq!(s.noc_mask.unwrap().iter().filter(|v| **v).count(), 6);
        let b = s.calib.unwrap().baseline_m;
        assert!((b - (46.88 + 333.0) / 707.0912).abs() < 1e-9, "{b}");
    }

    #[test]
    fn synth_folder_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = crate::synth::SynthConfig { width: 48, height: 24, max_disp: 12.0, ..Default::default() };
        crate::synth::write_dataset(dir.path(), &cfg, 9, 2, &|| {}).unwrap();
        let ds = SynthFolder::open(dir.path()).unwrap();
        assert_eq!(ds.len(), 2);
        let s = ds.get(1).unwrap();
        let g = crate::synth::generate(&cfg, 9, 1).unwrap();
        // Images are 8-bit in memory too, so they survive PNG exactly.
        assert_eq!(s.left, g.left);
        assert_eq!(s.right, g.right);
        assert_eq!(s.obj_map, g.obj_map);
        assert_eq!(s.noc_mask, g.noc_mask);
        assert_eq!(s.calib, g.calib);
        for (a, b) in
            [(&s.disp_left, &g.disp_left), (&s.disp_right, &g.disp_right), (&s.lidar_left, &g.lidar_left)]
        {
            let (a, b) = (a.as_ref().unwrap(), b.as_ref().unwrap());
            assert_eq!(a.valid(), b.valid());
            assert!(a
                .values_px()
                .iter()
                .zip(b.values_px())
                .all(|(x, y)| (x - y).abs() <= 1.0 / 512.0 + 1e-6));
        }
        assert!(s.lidar_right.is_some());
        let readme = std::fs::read_to_string(dir.path().join("README.md")).unwrap();
        assert!(readme.contains("disp_occ_right") && readme.contains("lidar_left"));
        assert_eq!(ds.manifest().count, 2);
    }
}
