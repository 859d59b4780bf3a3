//! Device selection by name.

use burn::prelude::Device;

use crate::error::ModelError;

/// `"cpu"` (or `"flex"`): Burn's pure-Rust flex backend. `"cuda"` / `"cuda:N"`: CUDA device N
/// (only with the `cuda` cargo feature).
pub fn device_from_name(name: &str) -> Result<Device, ModelError> {
    let lower = name.trim().to_ascii_lowercase();
    match lower.as_str() {
        "cpu" | "flex" => Ok(Device::flex()),
        _ if lower == "cuda" || lower.starts_with("cuda:") => cuda_device(name, &lower),
        _ => Err(ModelError::UnknownDevice {
            name: name.to_string(),
            reason: "expected \"cpu\", \"cuda\" or \"cuda:N\"".to_string(),
        }),
    }
}

#[cfg(feature = "cuda")]
fn cuda_device(name: &str, lower: &str) -> Result<Device, ModelError> {
    let index = match lower.strip_prefix("cuda:") {
        None => 0,
        Some(n) => n.parse::<usize>().map_err(|_| ModelError::UnknownDevice {
            name: name.to_string(),
            reason: format!("{n:?} is not a device index"),
        })?,
    };
    Ok(Device::cuda(index))
}

#[cfg(not(feature = "cuda"))]
fn cuda_device(name: &str, _lower: &str) -> Result<Device, ModelError> {
    Err(ModelError::UnknownDevice {
        name: name.to_string(),
        reason: "this build has no CUDA support (build stereodnn-model with the `cuda` feature)".to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names() {
        assert!(device_from_name("cpu").is_ok());
        assert!(device_from_name("tpu").is_err());
        #[cfg(not(feature = "cuda"))]
        assert!(matches!(device_from_name("cuda"), Err(ModelError::UnknownDevice { .. })));
    }
}
