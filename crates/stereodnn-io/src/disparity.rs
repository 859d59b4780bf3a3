//! One entry point for every disparity format: [`read_disparity`] picks the reader from the
//! file's content (magic bytes), falling back to its extension only to word the error.
//!
//! - PNG, 16-bit grey → KITTI (`d = I/256`, `0` invalid);
//! - PNG, 8-bit grey → Middlebury 2006 (`d = I / middlebury_scale`, `0` invalid);
//! - `Pf` → PFM (`inf`/NaN invalid); `\x93NUMPY` → NPY float32 (non-finite invalid).

use crate::{image_io, kitti_png, middlebury_png, npy, pfm, IoError};
use std::io::Read;
use std::path::Path;
use stereodnn_core::DisparityMap;

/// What [`read_disparity`] needs to know that a file cannot say.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DisparityHint {
    /// Factor an 8-bit Middlebury PNG's values carry (`value = d · scale`); 1 for full size.
    pub middlebury_scale: f32,
}

impl Default for DisparityHint {
    fn default() -> Self {
        Self { middlebury_scale: 1.0 }
    }
}

/// The format a disparity file was read as.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DisparityFormat {
    /// 16-bit PNG, `d = I/256`.
    KittiPng,
    /// 8-bit PNG, `d = I/scale`.
    MiddleburyPng,
    /// Portable float map.
    Pfm,
    /// NumPy float32.
    Npy,
}

impl std::fmt::Display for DisparityFormat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::KittiPng => "KITTI 16-bit PNG",
            Self::MiddleburyPng => "Middlebury 8-bit PNG",
            Self::Pfm => "PFM",
            Self::Npy => "NPY",
        })
    }
}

pub(crate) fn sniff(path: &Path) -> Result<Vec<u8>, IoError> {
    let mut head = Vec::with_capacity(8);
    let f = std::fs::File::open(path).map_err(|e| IoError::io(path, e))?;
    f.take(8).read_to_end(&mut head).map_err(|e| IoError::io(path, e))?;
    Ok(head)
}

/// Reads a disparity map in any supported format; see the module doc for the rules.
pub fn read_disparity(path: &Path, hint: DisparityHint) -> Result<DisparityMap, IoError> {
    read_disparity_with_format(path, hint).map(|(d, _)| d)
}

/// Like [`read_disparity`], also telling which format the file was read as.
pub fn read_disparity_with_format(
    path: &Path,
    hint: DisparityHint,
) -> Result<(DisparityMap, DisparityFormat), IoError> {
    let head = sniff(path)?;
    if head.starts_with(b"\x89PNG") {
        let img = image_io::decode(path)?;
        return match img.color() {
            image::ColorType::L16 => Ok((kitti_png::kitti_from_image(path, img)?, DisparityFormat::KittiPng)),
            image::ColorType::L8 | image::ColorType::Rgb8 => Ok((
                middlebury_png::middlebury_from_image(path, img, hint.middlebury_scale)?,
                DisparityFormat::MiddleburyPng,
            )),
            other => Err(IoError::format(
                path,
                format!(
                    "PNG of colour type {other:?} is not a disparity map (expected 16-bit or 8-bit grey)"
                ),
            )),
        };
    }
    if head.starts_with(b"Pf") || head.starts_with(b"PF") {
        return Ok((pfm::read_pfm(path)?, DisparityFormat::Pfm));
    }
    if head.starts_with(b"\x93NUMPY") {
        return Ok((npy::read_npy(path)?, DisparityFormat::Npy));
    }
    let ext = path.extension().map(|e| e.to_string_lossy().to_lowercase()).unwrap_or_default();
    let what = match ext.as_str() {
        "png" => "has a .png name but is not a PNG",
        "pfm" => "has a .pfm name but does not start with Pf",
        "npy" => "has a .npy name but does not start with \\x93NUMPY",
        _ => "is not a disparity file (expected KITTI/Middlebury PNG, PFM or NPY)",
    };
    Err(IoError::format(path, what))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{kitti_png::write_kitti_disparity, npy::write_npy, pfm::write_pfm};

    #[test]
    fn picks_the_reader_by_content() {
        let dir = tempfile::tempdir().unwrap();
        let d = DisparityMap::new(2, 1, vec![1.5, 0.0], vec![true, false]).unwrap();
        let (k, p, n) = (dir.path().join("k.png"), dir.path().join("p.pfm"), dir.path().join("n.bin"));
        write_kitti_disparity(&k, &d).unwrap();
        write_pfm(&p, &d).unwrap();
        write_npy(&n, &d).unwrap();
        for (path, fmt) in
            [(&k, DisparityFormat::KittiPng), (&p, DisparityFormat::Pfm), (&n, DisparityFormat::Npy)]
        {
            let (back, got) = read_disparity_with_format(path, DisparityHint::default()).unwrap();
            assert_eq!((back, got), (d.clone(), fmt));
        }
        let m = dir.path().join("m.png");
        image::GrayImage::from_raw(2, 1, vec![6, 0]).unwrap().save(&m).unwrap();
        let (back, fmt) = read_disparity_with_format(&m, DisparityHint { middlebury_scale: 4.0 }).unwrap();
        assert_eq!(fmt, DisparityFormat::MiddleburyPng);
        assert_eq!(back, d);
    }

    #[test]
    fn unknown_content_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.pfm");
        std::fs::write(&p, b"P6 not a pfm").unwrap();
        let err = read_disparity(&p, DisparityHint::default()).unwrap_err().to_string();
        assert!(err.contains("x.pfm") && err.contains("does not start with Pf"), "{err}");
        let e = dir.path().join("empty.txt");
        std::fs::write(&e, b"").unwrap();
        let err = read_disparity(&e, DisparityHint::default()).unwrap_err().to_string();
        assert!(err.contains("not a disparity file"), "{err}");
        let c = dir.path().join("c.png");
        image::RgbaImage::from_raw(1, 1, vec![1, 2, 3, 4]).unwrap().save(&c).unwrap();
        let err = read_disparity(&c, DisparityHint::default()).unwrap_err().to_string();
        assert!(err.contains("Rgba8"), "{err}");
    }
}
