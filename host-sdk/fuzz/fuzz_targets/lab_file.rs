//! No input panics the localization server's lab-file parser, and whatever it accepts builds a
//! pipeline that runs a cycle. The key file is `lab.key` in a temporary folder (seeds in
//! seeds/lab_file use that name), so accepted files get as far as the key.
#![no_main]
use adis_localize::{config, pipeline};
use libfuzzer_sys::fuzz_target;
use std::sync::OnceLock;

fn dir() -> &'static std::path::PathBuf {
    static DIR: OnceLock<std::path::PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = std::env::temp_dir().join(format!("adis-fuzz-lab-{}", std::process::id()));
        std::fs::create_dir_all(&d).expect("temp dir");
        std::fs::write(d.join("lab.key"), "ab".repeat(32)).expect("key file");
        d
    })
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(lab) = config::parse(text, &dir().join("lab.toml")) {
        let mut p = pipeline::Pipeline::for_lab(&lab);
        let _ = p.step(0, &[]);
    }
});
