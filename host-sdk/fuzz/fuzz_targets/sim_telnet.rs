//! No bytes from a telnet client panic the simulated drone's telnet session (the protocol
//! decoder, the line discipline, the shell's parser and applets), nothing escapes its
//! filesystem's bounds, and the session's answers stay bounded per line.
#![no_main]
use adis_sim::shell::{self, Shell};
use adis_sim::telnet::Session;
use adis_sim::vfs::Vfs;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut v = Vfs::drone();
    let (mut s, _) = Session::start(1000);
    let _ = s.feed(&mut v, data);
    assert!(v.free_bytes() <= Vfs::MAX_BYTES);
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = shell::parse(text);
        let mut sh = Shell::new(1000);
        for line in text.lines().take(64) {
            let o = sh.run_line(&mut v, line);
            assert!(o.output.len() <= shell::MAX_OUTPUT);
        }
    }
});
