//! SceneFlow FlyingThings3D.

use super::{list_dirs, list_files};
use crate::sample::out_of_range;
use crate::{DataError, StereoDataset, StereoSample};
use std::path::{Path, PathBuf};
use stereodnn_io::pfm;

/// Which rendering of FlyingThings3D.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SceneFlowPass {
    /// `frames_cleanpass` (no motion blur or defocus).
    Clean,
    /// `frames_finalpass`.
    Final,
}

impl SceneFlowPass {
    fn folder(self) -> &'static str {
        match self {
            SceneFlowPass::Clean => "frames_cleanpass",
            SceneFlowPass::Final => "frames_finalpass",
        }
    }
}

#[derive(Debug, Clone)]
struct Frame {
    name: String,
    left: PathBuf,
    right: PathBuf,
    disp_left: PathBuf,
    disp_right: PathBuf,
}

/// FlyingThings3D: `frames_cleanpass/TRAIN/A/0000/{left,right}/0006.png` and
/// `disparity/TRAIN/A/0000/{left,right}/0006.pfm` (960×540, positive disparity of each view).
#[derive(Debug, Clone)]
pub struct SceneFlow {
    name: String,
    frames: Vec<Frame>,
}

impl SceneFlow {
    /// Lists the frames of `split` (`TRAIN` or `TEST`) of one pass under `root` (the folder
    /// holding `frames_cleanpass/` and `disparity/`).
    pub fn open(root: &Path, split: &str, pass: SceneFlowPass) -> Result<Self, DataError> {
        let frames_root = root.join(pass.folder()).join(split);
        if !frames_root.is_dir() {
            return Err(DataError::layout(
                "SceneFlow FlyingThings3D",
                root,
                format!("{}/{split}/ does not exist", pass.folder()),
            ));
        }
        let disp_root = root.join("disparity").join(split);
        let mut frames = Vec::new();
        for letter in list_dirs(&frames_root)? {
            for seq in list_dirs(&letter)? {
                let left_dir = seq.join("left");
                if !left_dir.is_dir() {
                    continue;
                }
                for left in list_files(&left_dir, |n| n.ends_with(".png"))? {
                    let Some(file) = left.file_name() else { continue };
                    let right = seq.join("right").join(file);
                    let rel = seq.strip_prefix(&frames_root).unwrap_or(&seq).to_path_buf();
                    let stem = left.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
                    let pfm_name = format!("{stem}.pfm");
                    if right.is_file() {
                        frames.push(Frame {
                            name: format!("{}/{stem}", rel.display()),
                            left: left.clone(),
                            right,
                            disp_left: disp_root.join(&rel).join("left").join(&pfm_name),
                            disp_right: disp_root.join(&rel).join("right").join(&pfm_name),
                        });
                    }
                }
            }
        }
        if frames.is_empty() {
            return Err(DataError::layout(
                "SceneFlow FlyingThings3D",
                root,
                format!("no left/right frames under {}", frames_root.display()),
            ));
        }
        Ok(Self { name: format!("sceneflow/{split}/{}", pass.folder()), frames })
    }
}

impl StereoDataset for SceneFlow {
    fn name(&self) -> &str {
        &self.name
    }
    fn len(&self) -> usize {
        self.frames.len()
    }
    fn get(&self, i: usize) -> Result<StereoSample, DataError> {
        let f = self.frames.get(i).ok_or_else(|| out_of_range(&self.name, i, self.frames.len()))?;
        let (left, right) = stereodnn_io::read_stereo_pair(&f.left, &f.right)?.into_parts();
        let mut s = StereoSample::from_images(f.name.clone(), left, right);
        if f.disp_left.is_file() {
            s.disp_left = Some(pfm::read_pfm(&f.disp_left)?);
        }
        if f.disp_right.is_file() {
            s.disp_right = Some(pfm::read_pfm(&f.disp_right)?);
        }
        s.validate()?;
        Ok(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stereodnn_core::DisparityMap;

    #[test]
    fn flyingthings_layout() {
        let dir = tempfile::tempdir().unwrap();
        for (letter, seq, frame) in [("A", "0000", "0006"), ("A", "0000", "0007"), ("B", "0003", "0010")] {
            for view in ["left", "right"] {
                let img = dir.path().join("frames_cleanpass/TRAIN").join(letter).join(seq).join(view);
                std::fs::create_dir_all(&img).unwrap();
                stereodnn_io::write_rgb_png(&img.join(format!("{frame}.png")), 4, 2, &[9; 24]).unwrap();
                let disp = dir.path().join("disparity/TRAIN").join(letter).join(seq).join(view);
                std::fs::create_dir_all(&disp).unwrap();
                let v = if view == "left" { 12.5 } else { 3.0 };
                pfm::write_pfm(
                    &disp.join(format!("{frame}.pfm")),
                    &DisparityMap::from_dense(4, 2, vec![v; 8]).unwrap(),
                )
                .unwrap();
            }
        }
        let ds = SceneFlow::open(dir.path(), "TRAIN", SceneFlowPass::Clean).unwrap();
        assert_eq!(ds.len(), 3);
        let s = ds.get(2).unwrap();
        assert_eq!(s.name, "B/0003/0010");
        assert_eq!(s.disp_left.unwrap().get(3, 1), Some(12.5));
        assert_eq!(s.disp_right.unwrap().get(0, 0), Some(3.0));
        let err = SceneFlow::open(dir.path(), "TEST", SceneFlowPass::Final).unwrap_err().to_string();
        assert!(err.contains("frames_finalpass/TEST"), "{err}");
    }
}
