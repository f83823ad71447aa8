//! No command line panics the simulated drone's FTP parser or session, and no path a client
//! gives resolves outside /data/video.
#![no_main]
use adis_sim::ftp::{self, Action, Session};
use adis_sim::vfs::Vfs;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = ftp::parse_command(data);
    let mut v = Vfs::drone();
    let mut s = Session::new();
    for line in data.split(|b| *b == b'\n').take(64) {
        if let Action::Receive { path, .. } = s.handle(&mut v, line) {
            assert!(path.starts_with("/data/video/"));
        }
    }
    if let Ok(t) = std::str::from_utf8(data) {
        if let Some(p) = s.real_path(t) {
            assert!(p == ftp::ROOT || p.starts_with("/data/video/"));
        }
    }
});
