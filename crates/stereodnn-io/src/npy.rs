//! NumPy `.npy` disparity maps: `float32`, C order, shape `(H, W)`.
//!
//! Reading accepts format versions 1–3, dtype `<f4`, `>f4` or `=f4`/`|f4` (native = little),
//! and shapes `(H, W)` or `(1, …, 1, H, W)` (leading singleton axes, as a network's `[1, 1, H, W]`
//! output). Non-finite values are invalid pixels. Anything else (other dtypes, Fortran order,
//! other shapes) is refused with an error naming the file. Writing produces version 1.0, `<f4`,
//! shape `(H, W)`, invalid pixels stored as `+inf`.

use crate::{atomic, image_io::MAX_IMAGE_PIXELS, IoError};
use std::path::Path;
use stereodnn_core::DisparityMap;

const MAGIC: &[u8] = b"\x93NUMPY";

/// Finds the value text of `'key':` in a Python dict literal.
fn dict_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let pat_single = format!("'{key}'");
    let pat_double = format!("\"{key}\"");
    let at = header
        .find(&pat_single)
        .map(|i| i + pat_single.len())
        .or_else(|| header.find(&pat_double).map(|i| i + pat_double.len()))?;
    let rest = header[at..].trim_start();
    let rest = rest.strip_prefix(':')?;
    Some(rest.trim_start())
}

fn parse_header(path: &Path, header: &str) -> Result<(bool, Vec<u64>), IoError> {
    let descr =
        dict_value(header, "descr").ok_or_else(|| IoError::format(path, "NPY header has no 'descr' key"))?;
    let quote = descr.chars().next().unwrap_or(' ');
    if quote != '\'' && quote != '"' {
        return Err(IoError::format(path, format!("NPY header: 'descr' is not a string: {header}")));
    }
    let end = descr[1..]
        .find(quote)
        .ok_or_else(|| IoError::format(path, "NPY header: unterminated 'descr' string"))?;
    let dtype = &descr[1..1 + end];
    let big_endian = match dtype {
        "<f4" | "=f4" | "|f4" => false,
        ">f4" => true,
        other => {
            return Err(IoError::format(
                path,
                format!("NPY dtype {other:?} is not float32 (expected '<f4' or '>f4'); convert with .astype('float32')"),
            ))
        }
    };
    let fortran = dict_value(header, "fortran_order")
        .ok_or_else(|| IoError::format(path, "NPY header has no 'fortran_order' key"))?;
    if fortran.starts_with("True") {
        return Err(IoError::format(
            path,
            "NPY array is in Fortran order; save it in C order (np.ascontiguousarray)",
        ));
    }
    if !fortran.starts_with("False") {
        return Err(IoError::format(path, "NPY header: 'fortran_order' is neither True nor False"));
    }
    let shape =
        dict_value(header, "shape").ok_or_else(|| IoError::format(path, "NPY header has no 'shape' key"))?;
    let shape = shape
        .strip_prefix('(')
        .and_then(|s| s.find(')').map(|e| &s[..e]))
        .ok_or_else(|| IoError::format(path, "NPY header: 'shape' is not a tuple"))?;
    let mut dims = Vec::new();
    for part in shape.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let d = part.trim_end_matches('L').parse::<u64>().map_err(|_| {
            IoError::format(path, format!("NPY header: shape entry {part:?} is not a whole number"))
        })?;
        dims.push(d);
    }
    Ok((big_endian, dims))
}

/// A float32 array of any rank in C order, as `.npy` files hold it (also what crosses the process
/// boundary to ONNX Runtime).
#[derive(Clone, Debug, PartialEq)]
pub struct NpyArray {
    /// Shape, C order.
    pub shape: Vec<usize>,
    /// Values, `shape.iter().product()` of them.
    pub values: Vec<f32>,
}

/// Reads a float32 2D array as a disparity map; non-finite values are invalid.
pub fn read_npy(path: &Path) -> Result<DisparityMap, IoError> {
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    decode_npy(path, &bytes)
}

/// The header dict and where the data starts, of `.npy` bytes (versions 1–3).
fn split_header<'a>(path: &Path, bytes: &'a [u8]) -> Result<(&'a str, usize), IoError> {
    if bytes.len() < 10 || &bytes[..6] != MAGIC {
        return Err(IoError::format(path, "not a NumPy .npy file (magic \\x93NUMPY missing)"));
    }
    let major = bytes[6];
    let (header_len, header_start): (usize, usize) = match major {
        1 => (usize::from(u16::from_le_bytes([bytes[8], bytes[9]])), 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err(IoError::format(path, "NPY header truncated"));
            }
            (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12)
        }
        v => {
            return Err(IoError::format(path, format!("NPY format version {v} is not supported (1, 2 or 3)")))
        }
    };
    let header_end = header_start
        .checked_add(header_len)
        .filter(|e| *e <= bytes.len())
        .ok_or_else(|| IoError::format(path, "NPY header truncated"))?;
    let header = std::str::from_utf8(&bytes[header_start..header_end])
        .map_err(|_| IoError::format(path, "NPY header is not text"))?;
    Ok((header, header_end))
}

/// The float32 values of a `.npy` body that `shape_text` says holds `count` of them.
fn body_values(
    path: &Path,
    body: &[u8],
    count: u64,
    big_endian: bool,
    shape_text: &str,
) -> Result<Vec<f32>, IoError> {
    let need = count
        .checked_mul(4)
        .filter(|n| *n <= usize::MAX as u64)
        .ok_or_else(|| IoError::format(path, format!("NPY shape {shape_text} is too large")))?
        as usize;
    if body.len() < need {
        return Err(IoError::format(
            path,
            format!("NPY data truncated: shape {shape_text} needs {need} bytes, file has {}", body.len()),
        ));
    }
    if body.len() > need {
        return Err(IoError::format(
            path,
            format!("NPY data has {} bytes but shape {shape_text} needs {need}", body.len()),
        ));
    }
    Ok(body
        .chunks_exact(4)
        .map(|b| {
            let b = [b[0], b[1], b[2], b[3]];
            if big_endian {
                f32::from_be_bytes(b)
            } else {
                f32::from_le_bytes(b)
            }
        })
        .collect())
}

/// [`read_npy`] of bytes in memory (`path` only names them in messages).
pub fn decode_npy(path: &Path, bytes: &[u8]) -> Result<DisparityMap, IoError> {
    let (header, header_end) = split_header(path, bytes)?;
    let (big_endian, dims) = parse_header(path, header)?;
    let shape_text = format!("{dims:?}");
    if dims.len() < 2 || dims[..dims.len() - 2].iter().any(|d| *d != 1) {
        return Err(IoError::format(
            path,
            format!("NPY shape {shape_text} is not 2D (expected (H, W) or leading axes of size 1)"),
        ));
    }
    let (height, width) = (dims[dims.len() - 2], dims[dims.len() - 1]);
    if width == 0 || height == 0 {
        return Err(IoError::format(path, format!("NPY: empty array of shape {shape_text}")));
    }
    if width.saturating_mul(height) > MAX_IMAGE_PIXELS {
        return Err(IoError::TooLarge {
            path: path.to_path_buf(),
            width,
            height,
            limit_pixels: MAX_IMAGE_PIXELS,
        });
    }
    let values = body_values(path, &bytes[header_end..], width * height, big_endian, &shape_text)?;
    DisparityMap::from_dense(width as usize, height as usize, values).map_err(|e| IoError::core(path, e))
}

/// A float32 array of any shape from `.npy` bytes (`path` only names them in messages).
pub fn decode_npy_array(path: &Path, bytes: &[u8]) -> Result<NpyArray, IoError> {
    let (header, header_end) = split_header(path, bytes)?;
    let (big_endian, dims) = parse_header(path, header)?;
    let shape_text = format!("{dims:?}");
    let count = dims
        .iter()
        .try_fold(1u64, |n, d| n.checked_mul(*d))
        .ok_or_else(|| IoError::format(path, format!("NPY shape {shape_text} is too large")))?;
    let values = body_values(path, &bytes[header_end..], count, big_endian, &shape_text)?;
    let shape = dims.iter().map(|d| *d as usize).collect();
    Ok(NpyArray { shape, values })
}

/// `.npy` bytes (version 1.0, `<f4`, C order) of `values` with `shape`.
fn encode_values(shape: &[usize], values: impl ExactSizeIterator<Item = f32>) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let dict = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape}, }}");
    // Total header (magic + version + length + dict + padding + newline) is a multiple of 64.
    let unpadded = MAGIC.len() + 2 + 2 + dict.len() + 1;
    let pad = (64 - unpadded % 64) % 64;
    let header_len = dict.len() + pad + 1;
    let mut out = Vec::with_capacity(unpadded + pad + 4 * values.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&(header_len as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out.extend(std::iter::repeat_n(b' ', pad));
    out.push(b'\n');
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// Encodes `array` as `.npy` bytes (version 1.0, `<f4`, C order).
pub fn encode_npy_array(array: &NpyArray) -> Vec<u8> {
    encode_values(&array.shape, array.values.iter().copied())
}

/// Encodes a disparity map as `.npy` bytes (version 1.0, `<f4`, shape `(H, W)`, invalid = `+inf`).
pub fn encode_npy(disp: &DisparityMap) -> Vec<u8> {
    let values =
        disp.values_px().iter().zip(disp.valid()).map(|(v, ok)| if *ok { *v } else { f32::INFINITY });
    encode_values(&[disp.height(), disp.width()], values)
}

/// Writes a disparity map as `.npy` (float32, C order, `(H, W)`, invalid = `+inf`), atomically.
pub fn write_npy(path: &Path, disp: &DisparityMap) -> Result<(), IoError> {
    atomic::write_atomic(path, &encode_npy(disp))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy_bytes(dict: &str, body: &[u8]) -> Vec<u8> {
        let mut out = MAGIC.to_vec();
        out.extend_from_slice(&[1, 0]);
        out.extend_from_slice(&((dict.len() + 1) as u16).to_le_bytes());
        out.extend_from_slice(dict.as_bytes());
        out.push(b'\n');
        out.extend_from_slice(body);
        out
    }

    #[test]
    fn arrays_of_any_rank_round_trip_with_aligned_headers() {
        for shape in [vec![5], vec![1, 1, 2, 3], vec![0, 4]] {
            let n = shape.iter().product();
            let a = NpyArray { shape: shape.clone(), values: (0..n).map(|i| i as f32 - 0.5).collect() };
            let bytes = encode_npy_array(&a);
            let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
            assert_eq!((10 + header_len) % 64, 0);
            assert_eq!(decode_npy_array(Path::new("t"), &bytes).unwrap(), a);
        }
        let mut bytes = encode_npy_array(&NpyArray { shape: vec![2], values: vec![1.0, 2.0] });
        bytes.pop();
        assert!(decode_npy_array(Path::new("t"), &bytes).is_err());
        assert!(decode_npy_array(Path::new("t"), b"nonsense!!!!").is_err());
    }

    #[test]
    fn round_trip_and_header_alignment() {
        let d = DisparityMap::new(
            3,
            2,
            vec![1.0, 2.0, 3.0, 4.5, 0.0, -1.0],
            vec![true, true, true, true, false, true],
        )
        .unwrap();
        let bytes = encode_npy(&d);
        let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert_eq!((10 + header_len) % 64, 0);
        assert_eq!(bytes.len(), 10 + header_len + 6 * 4);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.npy");
        write_npy(&p, &d).unwrap();
        assert_eq!(read_npy(&p).unwrap(), d);
    }

    #[test]
    fn big_endian_and_leading_unit_axes() {
        let mut body = Vec::new();
        for v in [1.0f32, f32::NAN, 3.0, 4.0] {
            body.extend_from_slice(&v.to_be_bytes());
        }
        let bytes = npy_bytes("{'descr': '>f4', 'fortran_order': False, 'shape': (1, 1, 2, 2), }", &body);
        let d = decode_npy(Path::new("a.npy"), &bytes).unwrap();
        assert_eq!((d.width(), d.height()), (2, 2));
        assert_eq!(d.get(0, 0), Some(1.0));
        assert_eq!(d.get(1, 0), None);
        assert_eq!(d.get(1, 1), Some(4.0));
    }

    #[test]
    fn refuses_other_dtypes_orders_shapes_and_truncation() {
        let p = Path::new("bad.npy");
        let f4 = [0u8; 16];
        let cases: Vec<(Vec<u8>, &str)> = vec![
            (npy_bytes("{'descr': '<f8', 'fortran_order': False, 'shape': (2, 2), }", &[0; 32]), "float32"),
            (npy_bytes("{'descr': '<u2', 'fortran_order': False, 'shape': (2, 2), }", &[0; 8]), "float32"),
            (npy_bytes("{'descr': '<f4', 'fortran_order': True, 'shape': (2, 2), }", &f4), "Fortran"),
            (npy_bytes("{'descr': '<f4', 'fortran_order': False, 'shape': (4,), }", &f4), "not 2D"),
            (npy_bytes("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 2, 1), }", &f4), "not 2D"),
            (npy_bytes("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }", &f4), "truncated"),
            (npy_bytes("{'descr': '<f4', 'fortran_order': False, 'shape': (1, 2), }", &f4), "needs 8"),
            (npy_bytes("{'descr': '<f4', 'fortran_order': False, 'shape': (x, 2), }", &f4), "whole number"),
            (
                npy_bytes("{'descr': '<f4', 'fortran_order': False, 'shape': (99999, 99999), }", &f4),
                "exceeds",
            ),
            (npy_bytes("{'fortran_order': False, 'shape': (2, 2), }", &f4), "descr"),
            (b"PK\x03\x04 this is a zip".to_vec(), "magic"),
        ];
        for (bytes, needle) in cases {
            let err = decode_npy(p, &bytes).unwrap_err().to_string();
            assert!(err.contains("bad.npy") && err.contains(needle), "{err} (wanted {needle})");
        }
    }
}
