//! Middlebury 2014 scene folders and MiddEval3.

use super::list_dirs;
use crate::sample::out_of_range;
use crate::{DataError, StereoDataset, StereoSample};
use std::path::{Path, PathBuf};
use stereodnn_io::{calib, masks, pfm};

/// Middlebury scenes: 2014 (`im0.png im1.png disp0.pfm disp1.pfm calib.txt`) and MiddEval3
/// (`im0.png im1.png disp0GT.pfm mask0nocc.png calib.txt`, e.g. `trainingQ/Adirondack/`).
///
/// `root` is one scene folder or a folder of scene folders (such as `trainingQ/`). Truth files
/// are optional (test scenes have none); `mask0nocc.png` (255 = non-occluded) becomes the noc
/// mask; the calibration comes from `calib.txt` (`doffs` kept).
#[derive(Debug, Clone)]
pub struct Middlebury {
    name: String,
    scenes: Vec<PathBuf>,
}

impl Middlebury {
    /// Lists the scenes at `root`.
    pub fn open(root: &Path) -> Result<Self, DataError> {
        let scenes = if root.join("im0.png").is_file() {
            vec![root.to_path_buf()]
        } else {
            list_dirs(root)?
                .into_iter()
                .filter(|d| d.join("im0.png").is_file() && d.join("im1.png").is_file())
                .collect()
        };
        if scenes.is_empty() {
            return Err(DataError::layout("Middlebury", root, "no scene folder with im0.png and im1.png"));
        }
        Ok(Self { name: format!("middlebury:{}", root.display()), scenes })
    }
}

fn first_existing(dir: &Path, names: &[&str]) -> Option<PathBuf> {
    names.iter().map(|n| dir.join(n)).find(|p| p.is_file())
}

impl StereoDataset for Middlebury {
    fn name(&self) -> &str {
        &self.name
    }
    fn len(&self) -> usize {
        self.scenes.len()
    }
    fn get(&self, i: usize) -> Result<StereoSample, DataError> {
        let dir = self.scenes.get(i).ok_or_else(|| out_of_range(&self.name, i, self.scenes.len()))?;
        let (left, right) =
            stereodnn_io::read_stereo_pair(&dir.join("im0.png"), &dir.join("im1.png"))?.into_parts();
        let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let mut s = StereoSample::from_images(name, left, right);
        if let Some(p) = first_existing(dir, &["disp0GT.pfm", "disp0.pfm"]) {
            s.disp_left = Some(pfm::read_pfm(&p)?);
        }
        if let Some(p) = first_existing(dir, &["disp1GT.pfm", "disp1.pfm"]) {
            s.disp_right = Some(pfm::read_pfm(&p)?);
        }
        if let Some(p) = first_existing(dir, &["mask0nocc.png"]) {
            s.noc_mask = Some(masks::read_noc_mask(&p)?.2);
        }
        if let Some(p) = first_existing(dir, &["calib.txt"]) {
            s.calib = Some(calib::read_middlebury_calib(&p)?.stereo_calibration()?);
        }
        s.validate()?;
        Ok(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stereodnn_core::DisparityMap;

    fn write_scene(dir: &Path, gt_name: &str, with_mask: bool) {
        std::fs::create_dir_all(dir).unwrap();
        for im in ["im0.png", "im1.png"] {
            stereodnn_io::write_rgb_png(&dir.join(im), 5, 3, &[100; 45]).unwrap();
        }
        let mut d = DisparityMap::from_dense(5, 3, (0..15).map(|v| 10.0 + v as f32).collect()).unwrap();
        d.set(4, 2, None); // inf in the file = unknown
        pfm::write_pfm(&dir.join(gt_name), &d).unwrap();
        if with_mask {
            let mask: Vec<u8> = (0..15).map(|i| if i < 5 { 128 } else { 255 }).collect();
            image::GrayImage::from_raw(5, 3, mask).unwrap().save(dir.join("mask0nocc.png")).unwrap();
        }
        std::fs::write(
            dir.join("calib.txt"),
            "cam0=[3997.684 0 1176.728; 0 3997.684 1011.728; 0 0 1]\n\
             cam1=[3997.684 0 1307.839; 0 3997.684 1011.728; 0 0 1]\n\
             doffs=131.111\nbaseline=193.001\nwidth=5\nheight=3\nndisp=280\nisint=0\nvmin=31\nvmax=257\n\
             dyavg=0.918\ndymax=1.516\n",
        )
        .unwrap();
    }

    #[test]
    fn middleval3_scene_folder_list() {
        let dir = tempfile::tempdir().unwrap();
        write_scene(&dir.path().join("Adirondack"), "disp0GT.pfm", true);
        write_scene(&dir.path().join("Jadeplant"), "disp0GT.pfm", false);
        std::fs::create_dir_all(dir.path().join("not_a_scene")).unwrap();
        let ds = Middlebury::open(dir.path()).unwrap();
        assert_eq!(ds.len(), 2);
        let s = ds.get(0).unwrap();
        assert_eq!(s.name, "Adirondack");
        let d = s.disp_left.as_ref().unwrap();
        // PFM rows are stored bottom first; the reader must put row 0 at the top.
        assert_eq!(d.get(0, 0), Some(10.0));
        assert_eq!(d.get(3, 2), Some(23.0));
        assert_eq!(d.get(4, 2), None);
        assert_eq!(s.noc_mask.as_ref().unwrap().iter().filter(|v| !**v).count(), 5);
        let c = s.calib.unwrap();
        assert!((c.baseline_m - 0.193001).abs() < 1e-9 && (c.doffs_px - 131.111).abs() < 1e-9);
        assert!(ds.get(1).unwrap().noc_mask.is_none());
    }

    #[test]
    fn middlebury2014_single_scene_with_both_views() {
        let dir = tempfile::tempdir().unwrap();
        write_scene(dir.path(), "disp0.pfm", false);
        let d1 = DisparityMap::from_dense(5, 3, vec![7.0; 15]).unwrap();
        pfm::write_pfm(&dir.path().join("disp1.pfm"), &d1).unwrap();
        let ds = Middlebury::open(dir.path()).unwrap();
        assert_eq!(ds.len(), 1);
        let s = ds.get(0).unwrap();
        assert_eq!(s.disp_right.unwrap().get(2, 1), Some(7.0));
        assert!(s.disp_left.is_some());
        let empty = tempfile::tempdir().unwrap();
        assert!(Middlebury::open(empty.path()).unwrap_err().to_string().contains("im0.png"));
    }
}
