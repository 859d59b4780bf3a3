//! Device selection by name.
//!
//! `cpu` is Burn's flex backend and always present. `wgpu` (cargo feature `wgpu`) is Burn's
//! wgpu backend on whichever adapter wgpu prefers: a Vulkan, Metal or DX12 GPU, or Mesa's software
//! Vulkan driver (lavapipe) on a machine without one. `cuda` needs the `cuda` feature. `auto` takes
//! a real GPU where the build and the machine have one and the CPU otherwise: a software adapter
//! is slower than flex, so `auto` never picks it.

use burn::prelude::Device;

use crate::error::ModelError;

/// The device names [`device_from_name`] accepts, for messages and `--help`.
pub const DEVICE_NAMES: &str = "cpu, wgpu, cuda, cuda:N or auto";

/// `"cpu"` (or `"flex"`): Burn's pure-Rust flex backend. `"wgpu"`: the wgpu backend's default
/// adapter (only with the `wgpu` cargo feature). `"cuda"` / `"cuda:N"`: CUDA device N (only with
/// the `cuda` feature). `"auto"`: CUDA device 0, else a wgpu GPU (not a software adapter), else
/// the CPU.
///
/// A GPU that is compiled in but absent is an error (not a panic), so a caller can fall back or
/// say so.
pub fn device_from_name(name: &str) -> Result<Device, ModelError> {
    let lower = name.trim().to_ascii_lowercase();
    match lower.as_str() {
        "cpu" | "flex" => Ok(Device::flex()),
        "wgpu" => wgpu_device(name),
        "auto" => Ok(auto_device()),
        _ if lower == "cuda" || lower.starts_with("cuda:") => cuda_device(name, &lower),
        _ => Err(ModelError::UnknownDevice {
            name: name.to_string(),
            reason: format!("expected {DEVICE_NAMES}"),
        }),
    }
}

/// Whether `name` is one of [`DEVICE_NAMES`] (whether this build and machine have it or not).
pub fn is_device_name(name: &str) -> bool {
    let lower = name.trim().to_ascii_lowercase();
    matches!(lower.as_str(), "cpu" | "flex" | "wgpu" | "cuda" | "auto")
        || lower.strip_prefix("cuda:").is_some_and(|n| n.parse::<usize>().is_ok())
}

/// Whether `device` (with or without autodiff) is Burn's CPU backend, flex.
pub fn is_cpu(device: &Device) -> bool {
    device.clone().inner() == Device::flex()
}

/// A short description of `device` for logs: `cpu (flex)`, or the adapter's own name.
pub fn device_label(device: &Device) -> String {
    if is_cpu(device) {
        return "cpu (flex)".to_string();
    }
    gpu_label(device)
}

#[cfg(any(feature = "wgpu", feature = "cuda"))]
fn gpu_label(device: &Device) -> String {
    match device.identity() {
        Some(id) if id.physical.is_none() => format!("{} (software)", id.name),
        Some(id) => id.name,
        None => format!("{device:?}"),
    }
}

#[cfg(not(any(feature = "wgpu", feature = "cuda")))]
fn gpu_label(device: &Device) -> String {
    format!("{device:?}")
}

/// Whether `device` is a software rasterizer (lavapipe, llvmpipe, WARP) rather than a GPU.
#[cfg(feature = "wgpu")]
pub fn is_software_adapter(device: &Device) -> bool {
    !is_cpu(device) && device.identity().is_some_and(|id| id.physical.is_none())
}

/// The largest single buffer (tensor) `device` can hold, bytes, where the backend states one: on
/// wgpu the device's storage-binding limit (128 MiB on lavapipe), `None` elsewhere. Burn's wgpu
/// backend panics on a larger tensor, so callers check their largest one against it first.
pub fn max_buffer_bytes(device: &Device) -> Option<u64> {
    #[cfg(feature = "wgpu")]
    if let Some(Ok((wgpu, limit))) = WGPU.get() {
        if device.clone().inner() == *wgpu {
            return Some(*limit);
        }
    }
    let _ = device;
    None
}

/// The wgpu device and its largest buffer, bytes (or why there is none). The wgpu runtime can be
/// initialised once per process: the first call's outcome is kept and later calls get the same
/// device (or the same error).
#[cfg(feature = "wgpu")]
static WGPU: std::sync::OnceLock<Result<(Device, u64), String>> = std::sync::OnceLock::new();

#[cfg(feature = "wgpu")]
fn wgpu_device(name: &str) -> Result<Device, ModelError> {
    WGPU.get_or_init(|| {
        let (device, setup) = Device::wgpu_options().init_with_setup().map_err(|e| e.to_string())?;
        // What the runtime itself takes as its largest allocation (cubecl-wgpu's max page size).
        let limits = setup.device.limits();
        let limit = limits.max_storage_buffer_binding_size.min(limits.max_buffer_size);
        Ok((device, limit))
    })
    .clone()
    .map(|(device, _)| device)
    .map_err(|reason| ModelError::UnknownDevice {
            name: name.to_string(),
            reason: format!("no usable wgpu adapter ({reason}); on Linux without a GPU, Mesa's software Vulkan driver (Debian: mesa-vulkan-drivers) provides one"),
        })
}

#[cfg(not(feature = "wgpu"))]
fn wgpu_device(name: &str) -> Result<Device, ModelError> {
    Err(ModelError::UnknownDevice {
        name: name.to_string(),
        reason: "this build has no wgpu support (build with the cargo feature `wgpu`)".to_string(),
    })
}

fn auto_device() -> Device {
    #[cfg(feature = "cuda")]
    {
        if !Device::enumerate(burn::tensor::DeviceType::Cuda).is_empty() {
            return Device::cuda(0);
        }
    }
    #[cfg(feature = "wgpu")]
    {
        if let Ok(device) = wgpu_device("auto") {
            if !is_software_adapter(&device) {
                return device;
            }
        }
    }
    Device::flex()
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
    let found = Device::enumerate(burn::tensor::DeviceType::Cuda).len();
    if index >= found {
        return Err(ModelError::UnknownDevice {
            name: name.to_string(),
            reason: format!("this machine has {found} CUDA device(s)"),
        });
    }
    Ok(Device::cuda(index))
}

#[cfg(not(feature = "cuda"))]
fn cuda_device(name: &str, _lower: &str) -> Result<Device, ModelError> {
    Err(ModelError::UnknownDevice {
        name: name.to_string(),
        reason: "this build has no CUDA support (build with the cargo feature `cuda`)".to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names() {
        assert!(device_from_name("cpu").is_ok());
        assert!(is_cpu(&device_from_name(" Flex ").unwrap()));
        assert!(device_from_name("tpu").is_err());
        assert!(is_device_name("cuda:1") && is_device_name("WGPU") && !is_device_name("cuda:x"));
        assert_eq!(device_label(&Device::flex().autodiff()), "cpu (flex)");
        #[cfg(not(feature = "cuda"))]
        assert!(matches!(device_from_name("cuda"), Err(ModelError::UnknownDevice { .. })));
        #[cfg(not(feature = "wgpu"))]
        assert!(matches!(device_from_name("wgpu"), Err(ModelError::UnknownDevice { .. })));
        #[cfg(not(any(feature = "wgpu", feature = "cuda")))]
        assert!(is_cpu(&device_from_name("auto").unwrap()));
    }
}
