//! Evaluation masks: non-occlusion masks and KITTI object maps.

use crate::{disparity, image_io, IoError};
use std::path::Path;

/// Reads a non-occlusion mask (`true` = the pixel is visible in both views):
/// - 16-bit PNG: a KITTI `disp_noc_0` disparity file, `true` where its value is non-zero;
/// - 8-bit PNG: a Middlebury `mask0nocc.png`, `true` where the value is 255 (128 = occluded,
///   0 = unknown);
/// - PFM / NPY: `true` where the disparity is finite.
pub fn read_noc_mask(path: &Path) -> Result<(usize, usize, Vec<bool>), IoError> {
    let head = disparity::sniff(path)?;
    if head.starts_with(b"\x89PNG") {
        let img = image_io::decode(path)?;
        let (w, h) = (img.width() as usize, img.height() as usize);
        return match img {
            image::DynamicImage::ImageLuma16(g) => Ok((w, h, g.into_raw().iter().map(|v| *v > 0).collect())),
            image::DynamicImage::ImageLuma8(g) => {
                Ok((w, h, g.into_raw().iter().map(|v| *v == 255).collect()))
            }
            other => Err(IoError::format(
                path,
                format!("non-occlusion mask must be an 8- or 16-bit grey PNG, found {:?}", other.color()),
            )),
        };
    }
    let d = disparity::read_disparity(path, disparity::DisparityHint::default())?;
    Ok((d.width(), d.height(), d.valid().to_vec()))
}

/// Reads a KITTI `obj_map` PNG (`0` = background, `> 0` = foreground object); 16-bit values
/// above 255 and colour (palette) maps count as foreground where any channel is non-zero.
pub fn read_obj_map(path: &Path) -> Result<(usize, usize, Vec<u8>), IoError> {
    let img = image_io::decode(path)?;
    let (w, h) = (img.width() as usize, img.height() as usize);
    let values = match img {
        image::DynamicImage::ImageLuma8(g) => g.into_raw(),
        image::DynamicImage::ImageLuma16(g) => g.into_raw().iter().map(|v| (*v).min(255) as u8).collect(),
        other => other.into_rgb8().into_raw().chunks_exact(3).map(|p| p[0].max(p[1]).max(p[2])).collect(),
    };
    Ok((w, h, values))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noc_mask_conventions() {
        let dir = tempfile::tempdir().unwrap();
        let m8 = dir.path().join("mask0nocc.png");
        image::GrayImage::from_raw(3, 1, vec![255, 128, 0]).unwrap().save(&m8).unwrap();
        assert_eq!(read_noc_mask(&m8).unwrap(), (3, 1, vec![true, false, false]));
        let m16 = dir.path().join("disp_noc_0.png");
        image::ImageBuffer::<image::Luma<u16>, _>::from_raw(2, 1, vec![0u16, 700])
            .unwrap()
            .save(&m16)
            .unwrap();
        assert_eq!(read_noc_mask(&m16).unwrap(), (2, 1, vec![false, true]));
        let obj = dir.path().join("obj.png");
        image::GrayImage::from_raw(2, 1, vec![0, 3]).unwrap().save(&obj).unwrap();
        assert_eq!(read_obj_map(&obj).unwrap(), (2, 1, vec![0, 3]));
        assert!(read_obj_map(&dir.path().join("none.png")).unwrap_err().to_string().contains("none.png"));
    }
}
