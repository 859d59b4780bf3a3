//! Calibration readers: KITTI cam-to-cam / velo-to-cam and Middlebury calib.txt.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;
use stereodnn_io::calib;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let path = Path::new("fuzz.txt");
    if let Ok(c) = calib::parse_stereo_calibration(path, text) {
        // What is accepted is usable: finite, positive focal length and baseline.
        assert!(c.focal_px.is_finite() && c.focal_px > 0.0, "{c:?}");
        assert!(c.baseline_m.is_finite() && c.baseline_m > 0.0, "{c:?}");
        let _ = c.depth_m(1.0);
    }
    let _ = calib::parse_kitti_cam_to_cam(path, text);
    let _ = calib::parse_kitti_velo_to_cam(path, text);
    let _ = calib::parse_middlebury_calib(path, text).map(|m| m.stereo_calibration());
});
