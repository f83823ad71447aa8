//! No byte stream panics the PaVE header parser or the frame splitter, and what the splitter
//! accepts stays inside the buffer and the payload bound.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = navdata::pave::PaveHeader::parse(data);
    let mut rest = data;
    while let Ok(Some(f)) = navdata::pave::split_frame(rest, 4096) {
        assert!(f.total_len <= rest.len() && f.payload_start <= f.total_len);
        assert!(f.total_len - f.payload_start <= 4096);
        match rest.get(f.total_len..) {
            Some(r) if !r.is_empty() && f.total_len > 0 => rest = r,
            _ => break,
        }
    }
});
