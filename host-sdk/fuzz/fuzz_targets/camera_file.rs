//! No input panics the camera file parser (nor the pattern and scenario parsers, which share
//! its TOML front end); whatever parses as a camera re-emits to a file that parses to the same
//! camera.
#![no_main]
use adis_vision::calib::Pattern;
use adis_vision::synthetic::Scenario;
use adis_vision::Camera;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(cam) = Camera::from_toml(text) {
        let again = Camera::from_toml(&cam.to_toml()).expect("a parsed camera re-parses");
        assert_eq!(again.lens, cam.lens);
        // Using it must not panic either.
        let _ = adis_vision::pixel_to_floor(&cam, 320.0, 240.0);
        let _ = cam.floor_to_pixel(0.5, -0.5);
    }
    let _ = Pattern::from_toml(text);
    let _ = Scenario::from_toml(text);
});
