//! NPY reader: any bytes give a map or an error, never a panic or a huge allocation.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    if let Ok(d) = stereodnn_io::npy::decode_npy(Path::new("fuzz.npy"), data) {
        assert_eq!(d.values_px().len(), d.width() * d.height());
        let bytes = stereodnn_io::npy::encode_npy(&d);
        let back = stereodnn_io::npy::decode_npy(Path::new("back.npy"), &bytes).expect("own output");
        assert_eq!(back.valid(), d.valid());
    }
});
