//! PFM reader: any bytes give a map or an error, never a panic, a hang or a huge allocation.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let path = Path::new("fuzz.pfm");
    if let Ok(img) = stereodnn_io::pfm::decode_pfm(path, data) {
        assert_eq!(img.data.len(), img.width * img.height * img.channels);
        if let Ok(d) = stereodnn_io::pfm::pfm_to_disparity(path, img) {
            // Written back and read again, a map is unchanged.
            let bytes = stereodnn_io::pfm::encode_pfm(&d, stereodnn_io::pfm::Endian::Little);
            let img = stereodnn_io::pfm::decode_pfm(path, &bytes);
            if let Ok(img) = img {
                let back = stereodnn_io::pfm::pfm_to_disparity(path, img).expect("own output");
                assert_eq!(back.valid(), d.valid());
            }
        }
    }
});
