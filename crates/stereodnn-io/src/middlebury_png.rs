//! Middlebury 2001–2006 disparity PNG: 8-bit grey, `value = disparity_px · scale`, `0` = unknown.
//!
//! The 2006 sets store full-size disparities with scale 1, half size with 2 and third size
//! with 3 (so that the integer values keep sub-pixel steps). An RGB PNG whose three channels are
//! equal everywhere is accepted as grey; any other colour or bit depth is refused.

use crate::{image_io, IoError};
use std::path::Path;
use stereodnn_core::DisparityMap;

/// Reads an 8-bit Middlebury disparity PNG; `d = value / scale`, value `0` is invalid.
pub fn read_middlebury_disparity(path: &Path, scale: f32) -> Result<DisparityMap, IoError> {
    let img = image_io::decode(path)?;
    middlebury_from_image(path, img, scale)
}

pub(crate) fn middlebury_from_image(
    path: &Path,
    img: image::DynamicImage,
    scale: f32,
) -> Result<DisparityMap, IoError> {
    if !(scale.is_finite() && scale > 0.0) {
        return Err(IoError::format(path, format!("Middlebury disparity scale must be > 0, got {scale}")));
    }
    let (w, h) = (img.width() as usize, img.height() as usize);
    let grey: Vec<u8> = match img {
        image::DynamicImage::ImageLuma8(g) => g.into_raw(),
        image::DynamicImage::ImageRgb8(rgb) => {
            let raw = rgb.into_raw();
            if raw.chunks_exact(3).any(|p| p[0] != p[1] || p[1] != p[2]) {
                return Err(IoError::format(
                    path,
                    "Middlebury disparity must be grey; this RGB PNG has colours",
                ));
            }
            raw.chunks_exact(3).map(|p| p[0]).collect()
        }
        other => {
            return Err(IoError::format(
                path,
                format!("Middlebury disparity must be an 8-bit grey PNG, found {:?}", other.color()),
            ))
        }
    };
    let valid: Vec<bool> = grey.iter().map(|v| *v > 0).collect();
    let values: Vec<f32> = grey.iter().map(|v| f32::from(*v) / scale).collect();
    DisparityMap::new(w, h, values, valid).map_err(|e| IoError::core(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scale_and_unknown() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("disp.png");
        image::GrayImage::from_raw(3, 1, vec![0, 3, 255]).unwrap().save(&p).unwrap();
        let d = read_middlebury_disparity(&p, 3.0).unwrap();
        assert_eq!(d.get(0, 0), None);
        assert_eq!(d.get(1, 0), Some(1.0));
        assert_eq!(d.get(2, 0), Some(85.0));
        let err = read_middlebury_disparity(&p, 0.0).unwrap_err().to_string();
        assert!(err.contains("scale"), "{err}");
    }

    #[test]
    fn refuses_16_bit_and_colour() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d16.png");
        image::ImageBuffer::<image::Luma<u16>, _>::from_raw(1, 1, vec![300u16]).unwrap().save(&p).unwrap();
        let err = read_middlebury_disparity(&p, 1.0).unwrap_err().to_string();
        assert!(err.contains("8-bit") && err.contains("d16.png"), "{err}");
        let c = dir.path().join("c.png");
        image::RgbImage::from_raw(1, 1, vec![1, 2, 3]).unwrap().save(&c).unwrap();
        let err = read_middlebury_disparity(&c, 1.0).unwrap_err().to_string();
        assert!(err.contains("colours"), "{err}");
        let g = dir.path().join("g.png");
        image::RgbImage::from_raw(1, 1, vec![9, 9, 9]).unwrap().save(&g).unwrap();
        assert_eq!(read_middlebury_disparity(&g, 1.0).unwrap().get(0, 0), Some(9.0));
    }
}
