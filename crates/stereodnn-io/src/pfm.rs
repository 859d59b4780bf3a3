//! Portable Float Map (PFM), the format of Middlebury 2014 / MiddEval3 and SceneFlow disparities.
//!
//! Layout: `Pf` (1 channel) or `PF` (3 channels), whitespace, `W H`, whitespace, a scale whose
//! sign gives the byte order (negative = little-endian), exactly one whitespace byte, then
//! `W·H·C` `f32` samples with the **bottom row first**.
//!
//! As a disparity map: `inf` (either sign) and NaN are unknown pixels; every finite value,
//! negative ones included, is kept as a valid value unchanged (some conventions store the
//! right-view disparity as negative numbers; the reader does not second-guess them). Writing
//! stores invalid pixels as `+inf`, little-endian, scale `-1.0`.

use crate::{atomic, image_io::MAX_IMAGE_PIXELS, IoError};
use std::path::Path;
use stereodnn_core::DisparityMap;

/// Byte order of the samples of a PFM file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Endian {
    /// Negative scale in the header.
    Little,
    /// Positive scale in the header.
    Big,
}

/// A decoded PFM image, rows stored **top row first** (the file's order reversed).
#[derive(Debug, Clone, PartialEq)]
pub struct PfmImage {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// 1 (`Pf`) or 3 (`PF`).
    pub channels: usize,
    /// Absolute value of the header's scale.
    pub scale: f32,
    /// Byte order the file used.
    pub endian: Endian,
    /// Samples, `[H, W, C]` interleaved, top row first.
    pub data: Vec<f32>,
}

fn is_space(b: u8) -> bool {
    matches!(b, b' ' | b'\t' | b'\n' | b'\r')
}

/// Reads the next whitespace-delimited token starting at `*pos` (skipping leading whitespace).
fn token<'a>(path: &Path, bytes: &'a [u8], pos: &mut usize, what: &str) -> Result<&'a str, IoError> {
    while *pos < bytes.len() && is_space(bytes[*pos]) {
        *pos += 1;
    }
    let start = *pos;
    while *pos < bytes.len() && !is_space(bytes[*pos]) && *pos - start < 64 {
        *pos += 1;
    }
    if start == *pos {
        return Err(IoError::format(path, format!("PFM header truncated: missing {what}")));
    }
    std::str::from_utf8(&bytes[start..*pos])
        .map_err(|_| IoError::format(path, format!("PFM header: {what} is not text")))
}

/// Reads a PFM file of 1 or 3 channels.
pub fn read_pfm_image(path: &Path) -> Result<PfmImage, IoError> {
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    decode_pfm(path, &bytes)
}

/// [`read_pfm_image`] of bytes in memory (`path` only names them in messages).
pub fn decode_pfm(path: &Path, bytes: &[u8]) -> Result<PfmImage, IoError> {
    let mut pos = 0usize;
    let magic = token(path, bytes, &mut pos, "magic `Pf`/`PF`")?;
    let channels = match magic {
        "Pf" => 1,
        "PF" => 3,
        other => {
            return Err(IoError::format(
                path,
                format!("not a PFM file: magic is {other:?}, expected \"Pf\" or \"PF\""),
            ))
        }
    };
    let parse_dim = |s: &str, what: &str| -> Result<u64, IoError> {
        s.parse::<u64>()
            .map_err(|_| IoError::format(path, format!("PFM header: {what} {s:?} is not a whole number")))
    };
    let width = parse_dim(token(path, bytes, &mut pos, "width")?, "width")?;
    let height = parse_dim(token(path, bytes, &mut pos, "height")?, "height")?;
    let scale_text = token(path, bytes, &mut pos, "scale")?;
    let scale: f32 = scale_text
        .parse()
        .map_err(|_| IoError::format(path, format!("PFM header: scale {scale_text:?} is not a number")))?;
    if !scale.is_finite() || scale == 0.0 {
        return Err(IoError::format(
            path,
            format!("PFM header: scale must be finite and non-zero, got {scale}"),
        ));
    }
    if width == 0 || height == 0 {
        return Err(IoError::format(path, format!("PFM: empty image ({width}×{height})")));
    }
    if width.saturating_mul(height) > MAX_IMAGE_PIXELS {
        return Err(IoError::TooLarge {
            path: path.to_path_buf(),
            width,
            height,
            limit_pixels: MAX_IMAGE_PIXELS,
        });
    }
    // Exactly one whitespace byte separates the header from the samples.
    if pos >= bytes.len() || !is_space(bytes[pos]) {
        return Err(IoError::format(path, "PFM header truncated: no newline after the scale"));
    }
    pos += 1;
    let (w, h) = (width as usize, height as usize);
    let n = w * h * channels;
    let need = n * 4;
    let body = &bytes[pos..];
    if body.len() < need {
        return Err(IoError::format(
            path,
            format!(
                "PFM truncated: {w}×{h}×{channels} samples need {need} bytes after the header, file has {}",
                body.len()
            ),
        ));
    }
    let endian = if scale < 0.0 { Endian::Little } else { Endian::Big };
    let mut data = vec![0.0f32; n];
    let row_len = w * channels;
    for (file_row, chunk) in body[..need].chunks_exact(row_len * 4).enumerate() {
        let y = h - 1 - file_row;
        let out = &mut data[y * row_len..(y + 1) * row_len];
        for (o, b) in out.iter_mut().zip(chunk.chunks_exact(4)) {
            let b = [b[0], b[1], b[2], b[3]];
            *o = match endian {
                Endian::Little => f32::from_le_bytes(b),
                Endian::Big => f32::from_be_bytes(b),
            };
        }
    }
    check_byte_order(path, &body[..need], endian)?;
    Ok(PfmImage { width: w, height: h, channels, scale: scale.abs(), endian, data })
}

/// Whether `v` looks like a value of a real PFM: ±inf (unknown), zero, or a normal float of
/// magnitude below 1e7. Bytes read in the wrong order mostly give subnormals, NaNs or huge values.
fn plausible(v: f32) -> bool {
    v.is_infinite() || v == 0.0 || (v.is_normal() && v.abs() < 1e7)
}

/// Refuses a file whose scale sign (the byte order) contradicts its data: fewer than half of the
/// samples plausible as declared while nearly all are in the other order.
fn check_byte_order(path: &Path, body: &[u8], endian: Endian) -> Result<(), IoError> {
    let (mut as_declared, mut swapped, mut n) = (0usize, 0usize, 0usize);
    // Look at up to 4096 samples spread over the file.
    let samples = body.len() / 4;
    let step = samples.div_ceil(4096).max(1);
    for i in (0..samples).step_by(step) {
        let b = [body[4 * i], body[4 * i + 1], body[4 * i + 2], body[4 * i + 3]];
        let (le, be) = (f32::from_le_bytes(b), f32::from_be_bytes(b));
        let (decl, other) = match endian {
            Endian::Little => (le, be),
            Endian::Big => (be, le),
        };
        as_declared += usize::from(plausible(decl));
        swapped += usize::from(plausible(other));
        n += 1;
    }
    if n > 0 && 2 * as_declared < n && 10 * swapped >= 9 * n {
        let (declared, sign, other) = match endian {
            Endian::Little => ("little-endian (negative scale)", "positive", "big"),
            Endian::Big => ("big-endian (positive scale)", "negative", "little"),
        };
        return Err(IoError::format(
            path,
            format!(
                "PFM byte order: the header says {declared}, but {} of {n} sampled values are only \
                 plausible as {other}-endian; the writer probably got the scale's sign wrong \
                 (rewrite the scale as {sign})",
                swapped
            ),
        ));
    }
    Ok(())
}

/// Reads a 1-channel PFM disparity map; `±inf` and NaN are invalid. A 3-channel `PF` file is
/// refused (it is a colour image, not a disparity map).
pub fn read_pfm(path: &Path) -> Result<DisparityMap, IoError> {
    let img = read_pfm_image(path)?;
    pfm_to_disparity(path, img)
}

/// The disparity map of a decoded PFM (1 channel; non-finite values are invalid pixels).
pub fn pfm_to_disparity(path: &Path, img: PfmImage) -> Result<DisparityMap, IoError> {
    if img.channels != 1 {
        return Err(IoError::format(
            path,
            "3-channel PFM (\"PF\") cannot be a disparity map; expected a 1-channel \"Pf\" file",
        ));
    }
    DisparityMap::from_dense(img.width, img.height, img.data).map_err(|e| IoError::core(path, e))
}

/// Encodes a disparity map as PFM bytes (invalid = `+inf`) in the given byte order.
pub fn encode_pfm(disp: &DisparityMap, endian: Endian) -> Vec<u8> {
    let (w, h) = (disp.width(), disp.height());
    let scale = match endian {
        Endian::Little => "-1.0",
        Endian::Big => "1.0",
    };
    let header = format!("Pf\n{w} {h}\n{scale}\n");
    let mut out = Vec::with_capacity(header.len() + 4 * w * h);
    out.extend_from_slice(header.as_bytes());
    let (values, valid) = (disp.values_px(), disp.valid());
    for y in (0..h).rev() {
        for x in 0..w {
            let i = y * w + x;
            let v = if valid[i] { values[i] } else { f32::INFINITY };
            match endian {
                Endian::Little => out.extend_from_slice(&v.to_le_bytes()),
                Endian::Big => out.extend_from_slice(&v.to_be_bytes()),
            }
        }
    }
    out
}

/// Writes a disparity map as a little-endian 1-channel PFM (invalid = `+inf`), atomically.
pub fn write_pfm(path: &Path, disp: &DisparityMap) -> Result<(), IoError> {
    write_pfm_with_endian(path, disp, Endian::Little)
}

/// Like [`write_pfm`] with a chosen byte order.
pub fn write_pfm_with_endian(path: &Path, disp: &DisparityMap, endian: Endian) -> Result<(), IoError> {
    atomic::write_atomic(path, &encode_pfm(disp, endian))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> DisparityMap {
        DisparityMap::new(
            3,
            2,
            vec![1.0, 2.5, -3.0, 4.0, 0.0, 6.25],
            vec![true, true, true, true, false, true],
        )
        .unwrap()
    }

    #[test]
    fn round_trip_both_endians() {
        let dir = tempfile::tempdir().unwrap();
        for endian in [Endian::Little, Endian::Big] {
            let p = dir.path().join(format!("{endian:?}.pfm"));
            write_pfm_with_endian(&p, &sample(), endian).unwrap();
            let img = read_pfm_image(&p).unwrap();
            assert_eq!(img.endian, endian);
            let back = read_pfm(&p).unwrap();
            assert_eq!(back, sample());
            // Negative finite values stay valid.
            assert_eq!(back.get(2, 0), Some(-3.0));
        }
    }

    #[test]
    fn rows_are_bottom_first_in_the_file() {
        // Hand-made big-endian 1×2 file: the first sample in the file is the bottom row.
        let mut bytes = b"Pf\n1 2\n1.0\n".to_vec();
        bytes.extend_from_slice(&7.0f32.to_be_bytes());
        bytes.extend_from_slice(&f32::INFINITY.to_be_bytes());
        let img = decode_pfm(Path::new("x.pfm"), &bytes).unwrap();
        let d = pfm_to_disparity(Path::new("x.pfm"), img).unwrap();
        assert_eq!(d.get(0, 1), Some(7.0));
        assert_eq!(d.get(0, 0), None);
        // Our encoder writes the bottom row first too.
        let enc = encode_pfm(&d, Endian::Big);
        assert_eq!(enc, bytes);
    }

    #[test]
    fn nan_and_negative_infinity_are_invalid() {
        let mut bytes = b"Pf 2 1 -1\n".to_vec();
        bytes.extend_from_slice(&f32::NAN.to_le_bytes());
        bytes.extend_from_slice(&f32::NEG_INFINITY.to_le_bytes());
        let img = decode_pfm(Path::new("x.pfm"), &bytes).unwrap();
        let d = pfm_to_disparity(Path::new("x.pfm"), img).unwrap();
        assert_eq!(d.valid_count(), 0);
    }

    #[test]
    fn wrong_byte_order_is_refused() {
        // Scale 1.0 says big-endian, the data is little-endian.
        let mut bytes = b"Pf\n4 2\n1.0\n".to_vec();
        for v in [1.0f32, 2.5, 3.0, 47.25, f32::INFINITY, 12.0, 0.5, 100.0] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        let err = decode_pfm(Path::new("w.pfm"), &bytes).unwrap_err().to_string();
        assert!(err.contains("w.pfm") && err.contains("byte order"), "{err}");
        // The same values big-endian are fine, and so is a file of zeros and infinities.
        let mut ok = b"Pf\n4 2\n1.0\n".to_vec();
        for v in [1.0f32, 2.5, 3.0, 47.25, f32::INFINITY, 12.0, 0.5, 100.0] {
            ok.extend_from_slice(&v.to_be_bytes());
        }
        assert!(decode_pfm(Path::new("w.pfm"), &ok).is_ok());
        let mut zeros = b"Pf\n2 1\n-1\n".to_vec();
        zeros.extend_from_slice(&[0u8; 8]);
        assert!(decode_pfm(Path::new("z.pfm"), &zeros).is_ok());
    }

    #[test]
    fn bad_files_give_clear_errors() {
        let p = Path::new("bad.pfm");
        let cases: Vec<(Vec<u8>, &str)> = vec![
            (b"P6\n1 1\n255\n".to_vec(), "magic"),
            (b"Pf\n2 x\n-1\n".to_vec(), "height"),
            (b"Pf\n2 2\nabc\n".to_vec(), "scale"),
            (b"Pf\n2 2\n0\n".to_vec(), "non-zero"),
            (b"Pf\n2 2\n-1\n\0\0\0\0".to_vec(), "truncated"),
            (b"Pf\n2".to_vec(), "missing height"),
            (b"Pf\n100000 100000\n-1\n".to_vec(), "exceeds"),
            (b"Pf\n0 3\n-1\n".to_vec(), "empty"),
        ];
        for (bytes, needle) in cases {
            let err = decode_pfm(p, &bytes).unwrap_err().to_string();
            assert!(err.contains("bad.pfm") && err.contains(needle), "{err} (wanted {needle})");
        }
        let mut colour = b"PF\n1 1\n-1\n".to_vec();
        colour.extend_from_slice(&[0u8; 12]);
        let img = decode_pfm(p, &colour).unwrap();
        assert_eq!(img.channels, 3);
        let err = pfm_to_disparity(p, img).unwrap_err().to_string();
        assert!(err.contains("3-channel"), "{err}");
    }
}
