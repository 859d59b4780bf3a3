//! The Burn model's weights reader (`--engine burn`, training resume, ONNX export).
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let device = stereodnn_model::device_from_name("cpu").expect("cpu device");
    let _ = stereodnn_model::weights::from_bytes(data, &device, Path::new("fuzz.safetensors"));
});
