//! Colour images: PNG (8/16 bit) and JPEG in, 8-bit PNG out.

use crate::{atomic, IoError};
use image::{ImageDecoder, ImageReader};
use std::path::Path;
use stereodnn_core::{ImageRgb, StereoPair};

/// Largest image the readers accept, in pixels (about 16k × 16k); a header that claims more is
/// refused before any allocation.
pub const MAX_IMAGE_PIXELS: u64 = 1 << 28;

pub(crate) fn decode(path: &Path) -> Result<image::DynamicImage, IoError> {
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    decode_image_bytes(path, &bytes)
}

/// Checks that a JPEG's marker structure reaches its end-of-image marker: the JPEG decoder fills a
/// truncated file's missing part with grey and reports success, which would hide a cut-off file.
/// Segments are skipped by their lengths (so an EXIF thumbnail's markers are not mistaken for
/// the image's), entropy-coded data up to the next marker.
pub fn check_jpeg_complete(bytes: &[u8]) -> Result<(), String> {
    let n = bytes.len();
    if n < 2 || bytes[0] != 0xFF || bytes[1] != 0xD8 {
        return Err("no JPEG start-of-image marker".into());
    }
    let truncated =
        |at: usize| format!("truncated JPEG: no end-of-image marker ({n} bytes, cut at byte {at})");
    let mut i = 2;
    loop {
        if i + 1 >= n {
            return Err(truncated(n));
        }
        if bytes[i] != 0xFF {
            return Err(format!("corrupt JPEG: expected a marker at byte {i}"));
        }
        let marker = bytes[i + 1];
        match marker {
            0xFF => i += 1, // fill byte
            0xD9 => return Ok(()),
            0x01 | 0xD0..=0xD8 => i += 2,
            _ => {
                if i + 3 >= n {
                    return Err(truncated(i));
                }
                let len = usize::from(u16::from_be_bytes([bytes[i + 2], bytes[i + 3]]));
                if len < 2 {
                    return Err(format!("corrupt JPEG: segment of length {len} at byte {i}"));
                }
                i += 2 + len;
                if marker == 0xDA {
                    // Entropy-coded data: runs to the next marker that is not a stuffed 0xFF00 or a
                    // restart marker.
                    while i + 1 < n {
                        if bytes[i] == 0xFF && bytes[i + 1] != 0x00 && !(0xD0..=0xD7).contains(&bytes[i + 1])
                        {
                            break;
                        }
                        i += 1;
                    }
                }
            }
        }
    }
}

/// Decodes an image held in memory as the file readers do (same size limit and errors); `path`
/// only names it in messages. For fuzzing and for callers that already hold the bytes.
pub fn decode_image_bytes(path: &Path, bytes: &[u8]) -> Result<image::DynamicImage, IoError> {
    let reader = ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| IoError::io(path, e))?;
    if reader.format() == Some(image::ImageFormat::Jpeg) {
        check_jpeg_complete(bytes).map_err(|message| IoError::Image { path: path.to_path_buf(), message })?;
    }
    decode_reader(path, reader, bytes.len() as u64)
}

/// Most bytes of decoded pixels one byte of a PNG or JPEG can give (deflate's limit is about
/// 1032:1; JPEG's, with 4:2:0 chroma, about 500:1), with margin.
pub const MAX_EXPANSION: u64 = 2048;

fn decode_reader<R: std::io::BufRead + std::io::Seek>(
    path: &Path,
    reader: ImageReader<R>,
    file_bytes: u64,
) -> Result<image::DynamicImage, IoError> {
    if reader.format().is_none() {
        return Err(IoError::Image { path: path.to_path_buf(), message: "unknown image format".into() });
    }
    let decoder = reader
        .into_decoder()
        .map_err(|e| IoError::Image { path: path.to_path_buf(), message: e.to_string() })?;
    let (w, h) = decoder.dimensions();
    if u64::from(w) * u64::from(h) > MAX_IMAGE_PIXELS {
        return Err(IoError::TooLarge {
            path: path.to_path_buf(),
            width: u64::from(w),
            height: u64::from(h),
            limit_pixels: MAX_IMAGE_PIXELS,
        });
    }
    if w == 0 || h == 0 {
        return Err(IoError::format(path, format!("empty image ({w}×{h})")));
    }
    // A header may claim more pixels than the file can hold: refuse before the decoder allocates
    // them (a 71-byte PNG asked for 1.5 GB in fuzzing).
    let decoded = decoder.total_bytes();
    if decoded > MAX_EXPANSION.saturating_mul(file_bytes).saturating_add(1 << 20) {
        return Err(IoError::format(
            path,
            format!(
                "header claims {w}×{h} pixels ({:.0} MB decoded) but the file has only {file_bytes} bytes: \
                 truncated or corrupt",
                decoded as f64 / 1e6
            ),
        ));
    }
    image::DynamicImage::from_decoder(decoder)
        .map_err(|e| IoError::Image { path: path.to_path_buf(), message: e.to_string() })
}

/// Reads a PNG (8 or 16 bit) or JPEG as RGB in `[0, 1]`; grey images are promoted to three
/// equal channels, alpha is dropped.
pub fn read_image(path: &Path) -> Result<ImageRgb, IoError> {
    rgb_from_dynamic(path, decode(path)?)
}

/// A decoded image as [`read_image`] gives it (RGB in `[0, 1]`, grey promoted, alpha dropped), for
/// callers that hold pixels already (the Python package's arrays): the same conversion, to the bit.
/// `path` only names the image in messages.
pub fn rgb_from_dynamic(path: &Path, img: image::DynamicImage) -> Result<ImageRgb, IoError> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let rgb = img.into_rgb32f();
    let n = w * h;
    let mut planar = vec![0.0f32; 3 * n];
    for (i, px) in rgb.as_raw().chunks_exact(3).enumerate() {
        for c in 0..3 {
            planar[c * n + i] = px[c].clamp(0.0, 1.0);
        }
    }
    ImageRgb::from_planar(w, h, planar).map_err(|e| IoError::core(path, e))
}

/// Reads a left and a right image and checks they have the same size.
pub fn read_stereo_pair(left: &Path, right: &Path) -> Result<StereoPair, IoError> {
    let l = read_image(left)?;
    let r = read_image(right)?;
    StereoPair::new(l, r).map_err(|e| IoError::core(right, e))
}

/// Writes interleaved 8-bit RGB (`[H, W, 3]`) as a PNG, atomically.
pub fn write_rgb_png(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<(), IoError> {
    if rgb.len() != width * height * 3 {
        return Err(IoError::format(path, format!("RGB buffer of {} bytes for {width}×{height}", rgb.len())));
    }
    let mut bytes = Vec::new();
    let enc = image::codecs::png::PngEncoder::new(&mut bytes);
    image::ImageEncoder::write_image(enc, rgb, width as u32, height as u32, image::ExtendedColorType::Rgb8)
        .map_err(|e| IoError::Image { path: path.to_path_buf(), message: e.to_string() })?;
    atomic::write_atomic(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trip_and_grey_promotion() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.png");
        let rgb: Vec<u8> = (0..4 * 2 * 3).map(|v| (v * 9) as u8).collect();
        write_rgb_png(&p, 4, 2, &rgb).unwrap();
        let img = read_image(&p).unwrap();
        assert_eq!((img.width(), img.height()), (4, 2));
        assert_eq!(img.to_interleaved_u8(), rgb);

        let g = dir.path().join("g.png");
        image::GrayImage::from_raw(2, 1, vec![0, 255]).unwrap().save(&g).unwrap();
        let img = read_image(&g).unwrap();
        assert_eq!(img.get(0, 1, 0), 1.0);
        assert_eq!(img.get(2, 1, 0), 1.0);
        assert_eq!(img.get(1, 0, 0), 0.0);
    }

    #[test]
    fn header_claiming_more_than_the_file_holds_is_refused() {
        // The fuzzer's find: IHDR of 21×12386307 RGB16 (within the pixel limit, 1.56 GB decoded).
        let crc = |b: &[u8]| {
            let mut c = 0xFFFF_FFFFu32;
            for x in b {
                c ^= u32::from(*x);
                for _ in 0..8 {
                    c = if c & 1 != 0 { (c >> 1) ^ 0xEDB8_8320 } else { c >> 1 };
                }
            }
            !c
        };
        let mut ihdr = b"IHDR".to_vec();
        ihdr.extend_from_slice(&21u32.to_be_bytes());
        ihdr.extend_from_slice(&12_386_307u32.to_be_bytes());
        ihdr.extend_from_slice(&[16, 2, 0, 0, 0]);
        let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
        png.extend_from_slice(&13u32.to_be_bytes());
        png.extend_from_slice(&ihdr);
        png.extend_from_slice(&crc(&ihdr).to_be_bytes());
        let idat = b"IDAT\x78\x9c\x63\x61\x61\x61\x61\x76";
        png.extend_from_slice(&((idat.len() - 4) as u32).to_be_bytes());
        png.extend_from_slice(idat);
        png.extend_from_slice(&crc(idat).to_be_bytes());
        png.extend_from_slice(&[0, 0, 0, 0, b'I', b'E', b'N', b'D', 0xAE, 0x42, 0x60, 0x82]);
        let err = decode_image_bytes(Path::new("claim.png"), &png).unwrap_err().to_string();
        assert!(
            err.contains("claim.png") && err.contains("21×12386307") && err.contains("truncated"),
            "{err}"
        );
    }

    #[test]
    fn truncated_jpeg_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.jpg");
        let img = image::RgbImage::from_fn(16, 8, |x, y| image::Rgb([(x * 16) as u8, (y * 30) as u8, 7]));
        img.save(&p).unwrap();
        assert_eq!(read_image(&p).unwrap().width(), 16);
        let bytes = std::fs::read(&p).unwrap();
        assert!(check_jpeg_complete(&bytes).is_ok());
        // Trailing bytes after the end marker are allowed.
        let mut trailing = bytes.clone();
        trailing.extend_from_slice(b"camera junk");
        assert!(check_jpeg_complete(&trailing).is_ok());
        for cut in [bytes.len() - 2, bytes.len() / 2, 4] {
            std::fs::write(&p, &bytes[..cut]).unwrap();
            let err = read_image(&p).unwrap_err().to_string();
            assert!(err.contains("a.jpg") && err.contains("truncated JPEG"), "{cut}: {err}");
        }
    }

    #[test]
    fn non_image_and_missing_files_name_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("notes.png");
        std::fs::write(&p, b"hello, not an image").unwrap();
        let err = read_image(&p).unwrap_err().to_string();
        assert!(err.contains("notes.png"), "{err}");
        let err = read_image(&dir.path().join("missing.png")).unwrap_err().to_string();
        assert!(err.contains("missing.png"), "{err}");
    }
}
