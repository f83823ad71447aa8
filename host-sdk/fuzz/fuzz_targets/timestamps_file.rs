//! No input panics the `timestamps.txt` parser of recorded cameras
//! (`adis_vision::stamp::parse_timestamps`); what it accepts has one time per image, never
//! going backwards, and writes back (`format_timestamp`) to text that parses to the same times.
#![no_main]
use adis_vision::stamp::{format_timestamp, parse_timestamps};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let lines = text.lines().count();
    for images in [0, lines / 2, lines] {
        if let Ok(times) = parse_timestamps(text, images) {
            assert_eq!(times.len(), images);
            assert!(times.windows(2).all(|w| w[0] <= w[1]));
            let again: String = times.iter().map(|t| format_timestamp(*t) + "\n").collect();
            assert_eq!(parse_timestamps(&again, images).ok(), Some(times));
        }
    }
});
