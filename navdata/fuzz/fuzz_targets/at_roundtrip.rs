//! Every command the parser accepts encodes back to bytes that parse to the same command, and
//! batches of them stay within one datagram.
#![no_main]
use libfuzzer_sys::fuzz_target;
use navdata::at::{self, Batch};

fuzz_target!(|data: &[u8]| {
    let mut batch = Batch::new();
    for c in at::parse(data).flatten() {
        let mut out = [0u8; 1024];
        let n = c.encode(&mut out).expect("encode of a parsed command");
        let back =
            at::parse_command(out[..n].strip_suffix(b"\r").expect("terminator")).expect("re-parse");
        assert!(back.bits_eq(&c), "round trip changed {c:?} into {back:?}");
        if batch.push(&c).is_err() {
            assert!(batch.len() + c.encoded_len() > at::MAX_DATAGRAM);
        }
        assert!(batch.len() <= at::MAX_DATAGRAM);
    }
    let parsed: usize = at::parse(batch.as_bytes()).filter(|r| r.is_ok()).count();
    assert_eq!(parsed, batch.count());
});
