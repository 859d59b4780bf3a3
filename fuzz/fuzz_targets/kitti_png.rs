//! KITTI 16-bit PNG reader (and the image decoding under every image reader).
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let path = Path::new("fuzz.png");
    if let Ok(d) = stereodnn_io::kitti_png::decode_kitti_disparity(path, data) {
        assert_eq!(d.values_px().len(), d.width() * d.height());
        for (v, ok) in d.values_px().iter().zip(d.valid()) {
            assert!(!ok || (*v > 0.0 && *v < 256.0));
        }
    }
});
