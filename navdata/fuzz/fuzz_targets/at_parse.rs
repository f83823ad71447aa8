//! No datagram panics the strict AT command parser.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    for c in navdata::at::parse(data) {
        let _ = c;
    }
    let _ = navdata::at::parse_command(data);
});
