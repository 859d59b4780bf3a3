//! The runtime's weights reader (`stereodnn infer`'s default engine).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(net) = stereodnn_runtime::Network::from_bytes(data, None) {
        assert!(net.max_disp() >= 2 && net.max_disp() % 2 == 0);
        let _ = net.weight_bytes();
    }
});
