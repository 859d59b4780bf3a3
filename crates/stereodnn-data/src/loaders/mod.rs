//! Readers of the published dataset layouts, each behind [`crate::StereoDataset`].
//!
//! | reader | layout |
//! |---|---|
//! | [`KittiStereo`] (2015) | `training/{image_2,image_3,disp_occ_0,disp_noc_0,obj_map}/NNNNNN_10.png`, `calib_cam_to_cam/NNNNNN.txt` |
//! | [`KittiStereo`] (2012) | `training/{colored_0,colored_1,disp_occ,disp_noc}/NNNNNN_10.png`, `calib/NNNNNN.txt` |
//! | [`KittiRaw`] | `DATE/DATE_drive_XXXX_sync/{image_02,image_03}/data/*.png`, `velodyne_points/data/*.bin`, `DATE/calib_{cam_to_cam,velo_to_cam}.txt`; or a MonoDepth split list |
//! | [`Middlebury`] | 2014 scenes (`im0.png im1.png disp0.pfm disp1.pfm calib.txt`) and MiddEval3 (`disp0GT.pfm mask0nocc.png`) |
//! | [`SceneFlow`] | FlyingThings3D `frames_{cleanpass,finalpass}/TRAIN/A/0000/{left,right}/0006.png`, `disparity/…/0006.pfm` |
//! | [`PairFolder`] | `*_left.png` + `*_right.png`, or `left/` and `right/` matched by name (no truth) |
//! | [`SynthFolder`] | a folder written by `stereodnn synth` (KITTI 2015 layout plus right truth and LIDAR) |
//!
//! [`open_dataset`] opens any of them by name.

mod folder;
mod kitti;
mod kitti_raw;
mod middlebury;
mod sceneflow;

pub use folder::PairFolder;
pub use kitti::{KittiSplit, KittiStereo, KittiVersion, SynthFolder};
pub use kitti_raw::{project_velodyne, read_velodyne_bin, KittiRaw, RawCalibration};
pub use middlebury::Middlebury;
pub use sceneflow::{SceneFlow, SceneFlowPass};

use crate::{DataError, StereoDataset};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Files of `dir` (not recursive) whose name satisfies `keep`, sorted by name.
pub(crate) fn list_files(dir: &Path, keep: impl Fn(&str) -> bool) -> Result<Vec<PathBuf>, DataError> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| DataError::file(dir, e))? {
        let entry = entry.map_err(|e| DataError::file(dir, e))?;
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        if path.is_file() && keep(&name) {
            out.push(path);
        }
    }
    out.sort();
    Ok(out)
}

/// Sub-folders of `dir`, sorted by name.
pub(crate) fn list_dirs(dir: &Path) -> Result<Vec<PathBuf>, DataError> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| DataError::file(dir, e))? {
        let entry = entry.map_err(|e| DataError::file(dir, e))?;
        if entry.path().is_dir() {
            out.push(entry.path());
        }
    }
    out.sort();
    Ok(out)
}

/// Whether `name` ends with one of the image extensions we read.
pub(crate) fn is_image(name: &str) -> bool {
    let lower = name.to_ascii_lowercase();
    lower.ends_with(".png") || lower.ends_with(".jpg") || lower.ends_with(".jpeg")
}

/// `path` if it exists, else the same path with `.png` and `.jpg` swapped (MonoDepth lists name
/// `.jpg` files of KITTI raw, whose originals are `.png`).
pub(crate) fn with_image_fallback(path: &Path) -> Option<PathBuf> {
    if path.is_file() {
        return Some(path.to_path_buf());
    }
    let ext = path.extension()?.to_string_lossy().to_ascii_lowercase();
    let alternatives: &[&str] = match ext.as_str() {
        "jpg" | "jpeg" => &["png"],
        "png" => &["jpg", "jpeg"],
        _ => &[],
    };
    alternatives.iter().map(|a| path.with_extension(a)).find(|p| p.is_file())
}

/// The datasets [`open_dataset`] knows, with their names.
pub const DATASET_KINDS: [&str; 9] = [
    "kitti2015",
    "kitti2015-testing",
    "kitti2012",
    "kitti2012-testing",
    "kitti-raw",
    "middlebury",
    "sceneflow",
    "folder",
    "synth",
];

/// Opens a dataset by kind (one of [`DATASET_KINDS`], or `auto` to recognise the layout).
///
/// For `kitti-raw`, a file `root` is read as a MonoDepth split list whose paths are relative to
/// the list's folder; use [`KittiRaw::from_split_file`] to give another root.
pub fn open_dataset(kind: &str, root: &Path) -> Result<Arc<dyn StereoDataset>, DataError> {
    let kind = if kind == "auto" { detect_kind(root)? } else { kind };
    Ok(match kind {
        "kitti2015" => Arc::new(KittiStereo::open(root, KittiVersion::Kitti2015, KittiSplit::Training)?),
        "kitti2015-testing" => {
            Arc::new(KittiStereo::open(root, KittiVersion::Kitti2015, KittiSplit::Testing)?)
        }
        "kitti2012" => Arc::new(KittiStereo::open(root, KittiVersion::Kitti2012, KittiSplit::Training)?),
        "kitti2012-testing" => {
            Arc::new(KittiStereo::open(root, KittiVersion::Kitti2012, KittiSplit::Testing)?)
        }
        "kitti-raw" if root.is_file() => {
            let base = root.parent().unwrap_or(Path::new("."));
            Arc::new(KittiRaw::from_split_file(base, root)?)
        }
        "kitti-raw" => Arc::new(KittiRaw::open(root)?),
        "middlebury" => Arc::new(Middlebury::open(root)?),
        "sceneflow" => Arc::new(SceneFlow::open(root, "TRAIN", SceneFlowPass::Clean)?),
        "folder" => Arc::new(PairFolder::open(root)?),
        "synth" => Arc::new(SynthFolder::open(root)?),
        other => {
            return Err(DataError::config(
                "dataset kind",
                format!("{other:?} is not one of auto, {}", DATASET_KINDS.join(", ")),
            ))
        }
    })
}

/// Recognises a dataset layout from the files at `root`.
pub fn detect_kind(root: &Path) -> Result<&'static str, DataError> {
    let has = |p: &str| root.join(p).exists();
    let kind = if root.is_file() {
        "kitti-raw"
    } else if has(crate::synth::writer::MANIFEST_FILE) {
        "synth"
    } else if has("training/image_2") || has("image_2") {
        "kitti2015"
    } else if has("training/colored_0") || has("colored_0") {
        "kitti2012"
    } else if has("frames_cleanpass") || has("frames_finalpass") {
        "sceneflow"
    } else if has("im0.png") || list_dirs(root)?.iter().any(|d| d.join("im0.png").is_file()) {
        "middlebury"
    } else if list_dirs(root)?.iter().any(|d| d.join("calib_cam_to_cam.txt").is_file()) {
        "kitti-raw"
    } else {
        "folder"
    };
    Ok(kind)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn open_dataset_recognises_layouts() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = crate::synth::SynthConfig { width: 32, height: 16, max_disp: 8.0, ..Default::default() };
        crate::synth::write_dataset(dir.path(), &cfg, 1, 1, &|| {}).unwrap();
        assert_eq!(detect_kind(dir.path()).unwrap(), "synth");
        let ds = open_dataset("auto", dir.path()).unwrap();
        assert_eq!(ds.len(), 1);
        assert!(ds.get(0).unwrap().lidar_right.is_some());
        // The same folder read as plain KITTI 2015 (no synth.json calibration needed).
        let k = open_dataset("kitti2015", dir.path()).unwrap();
        assert_eq!(
            k.get(0).unwrap().calib,
            ds.get(0).unwrap().calib.map(|c| {
                // The KITTI text has 7 significant digits.
                let k = k.get(0).unwrap().calib.unwrap();
                assert!((k.focal_px - c.focal_px).abs() < 1e-3 && (k.baseline_m - c.baseline_m).abs() < 1e-6);
                k
            })
        );
        let err = open_dataset("kitti2099", dir.path()).err().unwrap().to_string();
        assert!(err.contains("kitti2099"), "{err}");
        assert!(with_image_fallback(&dir.path().join("training/image_2/000000_10.jpg")).is_some());
    }
}
