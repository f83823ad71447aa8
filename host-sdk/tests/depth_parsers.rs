//! Property tests of the depth image decoder: no input panics it; frames round-trip through
//! 16-bit PNG; a real PNG corrupted anywhere is refused or decoded, never a panic.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use host_sdk::vision::depth::{decode_depth_png, DepthFrame};
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        let _ = decode_depth_png(&bytes);
        let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
        png.extend_from_slice(&bytes);
        let _ = decode_depth_png(&png);
    }

    #[test]
    fn frames_round_trip(w in 1u32..40, h in 1u32..30, seed in any::<u64>()) {
        let mut s = seed;
        let vals: Vec<u16> = (0..w * h)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                (s >> 48) as u16
            })
            .collect();
        let d = DepthFrame::from_mm(w, h, vals).unwrap();
        let png = d.to_png16().unwrap();
        prop_assert_eq!(decode_depth_png(&png).unwrap(), d);
    }

    #[test]
    fn corrupted_pngs_never_panic(pos in any::<prop::sample::Index>(), byte in any::<u8>(), cut in any::<prop::sample::Index>()) {
        let d = DepthFrame::from_mm(16, 8, (0..128).map(|i| i * 77).collect()).unwrap();
        let mut png = d.to_png16().unwrap();
        let i = pos.index(png.len());
        png[i] = byte;
        let _ = decode_depth_png(&png);
        let n = cut.index(png.len());
        let _ = decode_depth_png(&png[..n]);
    }
}
