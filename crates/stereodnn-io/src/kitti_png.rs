//! KITTI disparity PNG: 16-bit grey, `d = I / 256`, `I = 0` invalid.

use crate::{atomic, image_io, IoError};
use std::path::Path;
use stereodnn_core::DisparityMap;

/// Reads a KITTI 16-bit disparity PNG. An 8-bit PNG is refused: its values cannot be KITTI
/// disparities (use the Middlebury reader with a scale).
pub fn read_kitti_disparity(path: &Path) -> Result<DisparityMap, IoError> {
    let img = image_io::decode(path)?;
    kitti_from_image(path, img)
}

/// [`read_kitti_disparity`] of bytes in memory (`path` only names them in messages).
pub fn decode_kitti_disparity(path: &Path, bytes: &[u8]) -> Result<DisparityMap, IoError> {
    kitti_from_image(path, image_io::decode_image_bytes(path, bytes)?)
}

pub(crate) fn kitti_from_image(path: &Path, img: image::DynamicImage) -> Result<DisparityMap, IoError> {
    let luma = match img {
        image::DynamicImage::ImageLuma16(g) => g,
        other => {
            return Err(IoError::format(
                path,
                format!("KITTI disparity must be a 16-bit grey PNG, found {:?}", other.color()),
            ))
        }
    };
    let (w, h) = (luma.width() as usize, luma.height() as usize);
    let raw = luma.into_raw();
    let valid: Vec<bool> = raw.iter().map(|v| *v > 0).collect();
    let values: Vec<f32> = raw.iter().map(|v| f32::from(*v) / 256.0).collect();
    DisparityMap::new(w, h, values, valid).map_err(|e| IoError::core(path, e))
}

/// Encodes a disparity map as KITTI 16-bit values: `max(round(d·256), 1)` for valid pixels
/// (clamped to 65535), 0 otherwise.
pub fn encode_kitti_values(disp: &DisparityMap) -> Vec<u16> {
    disp.values_px()
        .iter()
        .zip(disp.valid())
        .map(|(d, v)| if *v { (d * 256.0).round().clamp(1.0, 65535.0) as u16 } else { 0 })
        .collect()
}

/// Writes a disparity map as a KITTI 16-bit PNG, atomically.
pub fn write_kitti_disparity(path: &Path, disp: &DisparityMap) -> Result<(), IoError> {
    write_u16_png(path, disp.width(), disp.height(), &encode_kitti_values(disp))
}

/// Writes 16-bit grey values as a PNG, atomically.
pub fn write_u16_png(path: &Path, width: usize, height: usize, values: &[u16]) -> Result<(), IoError> {
    if values.len() != width * height {
        return Err(IoError::format(path, format!("{} values for {width}×{height}", values.len())));
    }
    let buf = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(
        width as u32,
        height as u32,
        values.to_vec(),
    )
    .ok_or_else(|| IoError::format(path, "16-bit buffer does not match its size"))?;
    let mut bytes = std::io::Cursor::new(Vec::new());
    image::DynamicImage::ImageLuma16(buf)
        .write_to(&mut bytes, image::ImageFormat::Png)
        .map_err(|e| IoError::Image { path: path.to_path_buf(), message: e.to_string() })?;
    let bytes = bytes.into_inner();
    atomic::write_atomic(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_keeps_quarter_pixel_values_and_validity() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.png");
        let d = DisparityMap::new(
            3,
            2,
            vec![0.0, 1.5, 100.25, 0.001, 255.99, 7.0],
            vec![true, true, true, true, true, false],
        )
        .unwrap();
        write_kitti_disparity(&p, &d).unwrap();
        let back = read_kitti_disparity(&p).unwrap();
        // Valid zero and tiny values clamp to the smallest code, 1/256 px, so they stay valid.
        assert_eq!(back.get(0, 0), Some(1.0 / 256.0));
        assert_eq!(back.get(1, 0), Some(1.5));
        assert_eq!(back.get(2, 0), Some(100.25));
        assert_eq!(back.get(0, 1), Some(1.0 / 256.0));
        assert_eq!(back.get(1, 1), Some((255.99f32 * 256.0).round() / 256.0));
        assert_eq!(back.get(2, 1), None);
    }

    #[test]
    fn refuses_8_bit_png() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d8.png");
        image::GrayImage::from_raw(2, 1, vec![3, 4]).unwrap().save(&p).unwrap();
        let err = read_kitti_disparity(&p).unwrap_err().to_string();
        assert!(err.contains("16-bit"), "{err}");
    }
}
