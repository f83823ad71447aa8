//! Whatever `Navdata::parse` accepts re-emits byte for byte and parses back to the same value.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // Give the fuzzer a head start: fix up the checksum so mutations reach the options.
    let mut buf = [0u8; 4096];
    let Some(dst) = buf.get_mut(..data.len()) else {
        return;
    };
    dst.copy_from_slice(data);
    let n = data.len();
    if n >= 24 {
        let body = n - 8;
        let sum = buf[..body]
            .iter()
            .fold(0u32, |a, &b| a.wrapping_add(u32::from(b)));
        buf[body..body + 2].copy_from_slice(&0xFFFFu16.to_le_bytes());
        buf[body + 2..body + 4].copy_from_slice(&8u16.to_le_bytes());
        buf[body + 4..n].copy_from_slice(&sum.to_le_bytes());
    }
    for input in [data, &buf[..n]] {
        if let Ok(nav) = navdata::Navdata::parse(input) {
            let mut out = [0u8; 4096];
            let len = nav.emit(&mut out).expect("emit of a parsed packet");
            assert_eq!(&out[..len], input, "emit(parse(x)) != x");
            let again = navdata::Navdata::parse(&out[..len]).expect("re-parse");
            assert_eq!(again.len(), nav.len());
            // Typed decoding and re-encoding is lossless (NaN payloads included: compare bytes,
            // not floats).
            let b = nav.to_builder();
            let mut typed = [0u8; 4096];
            let n = b.emit(&mut typed).expect("emit of the typed options");
            assert_eq!(&typed[..n], input, "typed round trip changed the bytes");
            assert_eq!(again.sequence, nav.sequence);
        }
    }
});
