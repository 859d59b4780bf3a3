//! A folder of rectified pairs without truth.

use super::{is_image, list_files};
use crate::sample::out_of_range;
use crate::{DataError, StereoDataset, StereoSample};
use std::path::{Path, PathBuf};

/// Rectified pairs without truth: `NAME_left.png` + `NAME_right.png` (or `.jpg`) in one
/// folder, or `left/NAME.png` + `right/NAME.png` matched by file name.
#[derive(Debug, Clone)]
pub struct PairFolder {
    name: String,
    pairs: Vec<(String, PathBuf, PathBuf)>,
}

impl PairFolder {
    /// Lists the pairs at `root`.
    pub fn open(root: &Path) -> Result<Self, DataError> {
        if root.join("left").is_dir() && root.join("right").is_dir() {
            return Self::from_folders(&root.join("left"), &root.join("right"))
                .map(|f| Self { name: format!("folder:{}", root.display()), ..f });
        }
        let mut pairs = Vec::new();
        for left in list_files(root, is_image)? {
            let Some(file) = left.file_name().and_then(|f| f.to_str()) else { continue };
            let Some(pos) = file.rfind("_left.") else { continue };
            let (stem, ext) = (&file[..pos], &file[pos + "_left.".len()..]);
            let right = root.join(format!("{stem}_right.{ext}"));
            if right.is_file() {
                pairs.push((stem.to_string(), left.clone(), right));
            }
        }
        if pairs.is_empty() {
            return Err(DataError::layout(
                "folder of pairs",
                root,
                "no NAME_left.png/NAME_right.png pairs and no left/ + right/ folders with matching names",
            ));
        }
        Ok(Self { name: format!("folder:{}", root.display()), pairs })
    }

    /// Pairs of a folder of left images and a folder of right images, matched by file name
    /// (`left/0001.png` with `right/0001.png`), in name order; images without a partner are left out.
    pub fn from_folders(left_dir: &Path, right_dir: &Path) -> Result<Self, DataError> {
        let mut pairs = Vec::new();
        for left in list_files(left_dir, is_image)? {
            let Some(file) = left.file_name() else { continue };
            let right = right_dir.join(file);
            if right.is_file() {
                let stem = left.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
                pairs.push((stem, left, right));
            }
        }
        if pairs.is_empty() {
            return Err(DataError::layout(
                "folders of left and right images",
                left_dir,
                format!("no image here has a file of the same name in {}", right_dir.display()),
            ));
        }
        Ok(Self { name: format!("folders:{}+{}", left_dir.display(), right_dir.display()), pairs })
    }

    /// The pairs: name (the left file's stem), left file, right file.
    pub fn pairs(&self) -> &[(String, PathBuf, PathBuf)] {
        &self.pairs
    }
}

impl StereoDataset for PairFolder {
    fn name(&self) -> &str {
        &self.name
    }
    fn len(&self) -> usize {
        self.pairs.len()
    }
    fn get(&self, i: usize) -> Result<StereoSample, DataError> {
        let (name, l, r) = self.pairs.get(i).ok_or_else(|| out_of_range(&self.name, i, self.pairs.len()))?;
        let (left, right) = stereodnn_io::read_stereo_pair(l, r)?.into_parts();
        Ok(StereoSample::from_images(name.clone(), left, right))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn img(p: &Path) {
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        stereodnn_io::write_rgb_png(p, 3, 2, &[50; 18]).unwrap();
    }

    #[test]
    fn suffix_pairs_and_left_right_folders() {
        let dir = tempfile::tempdir().unwrap();
        img(&dir.path().join("desk_left.png"));
        img(&dir.path().join("desk_right.png"));
        img(&dir.path().join("lonely_left.png"));
        let ds = PairFolder::open(dir.path()).unwrap();
        assert_eq!(ds.len(), 1);
        let s = ds.get(0).unwrap();
        assert_eq!(s.name, "desk");
        assert!(s.disp_left.is_none() && s.calib.is_none());

        let dir = tempfile::tempdir().unwrap();
        img(&dir.path().join("left/a.png"));
        img(&dir.path().join("right/a.png"));
        img(&dir.path().join("left/b.png"));
        assert_eq!(PairFolder::open(dir.path()).unwrap().len(), 1);
        let named = PairFolder::from_folders(&dir.path().join("left"), &dir.path().join("right")).unwrap();
        assert_eq!(named.pairs().len(), 1);
        assert_eq!(named.pairs()[0].0, "a");
        assert!(PairFolder::from_folders(&dir.path().join("right"), &dir.path().join("missing")).is_err());
        let empty = tempfile::tempdir().unwrap();
        assert!(PairFolder::open(empty.path()).is_err());
    }

    #[test]
    fn reads_the_oakd_folder_when_present() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/oakd-unlabeled");
        if !root.is_dir() {
            return; // the shared data is not part of every checkout
        }
        let ds = PairFolder::open(&root).unwrap();
        assert_eq!(ds.len(), 12);
        assert_eq!(ds.get(0).unwrap().width(), 640);
    }
}
