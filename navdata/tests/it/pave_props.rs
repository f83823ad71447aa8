//! Property tests of the PaVE codec (`navdata::pave`), and the header checked field by field
//! against the offsets of the SDK's `parrot_video_encapsulation_t` (read here independently).
#![allow(clippy::unwrap_used, clippy::indexing_slicing, clippy::panic)]

use navdata::pave::{split_frame, PaveError, PaveHeader, HEADER_LEN, MAX_HEADER_LEN};
use proptest::prelude::*;

fn any_header() -> impl Strategy<Value = PaveHeader> {
    (
        (
            any::<u8>(),
            any::<u8>(),
            64u16..=1024,
            any::<u32>(),
            any::<[u16; 4]>(),
        ),
        (
            any::<u32>(),
            any::<u32>(),
            any::<[u8; 4]>(),
            any::<u64>(),
            any::<u16>(),
        ),
        (any::<[u8; 4]>(), any::<u32>()),
    )
        .prop_map(
            |((v, c, hs, ps, wh), (fnum, ts, ch, pos, sid), (sl, adv))| PaveHeader {
                version: v,
                video_codec: c,
                header_size: hs,
                payload_size: ps,
                encoded_width_px: wh[0],
                encoded_height_px: wh[1],
                display_width_px: wh[2],
                display_height_px: wh[3],
                frame_number: fnum,
                timestamp_ms: ts,
                total_chunks: ch[0],
                chunk_index: ch[1],
                frame_type: ch[2],
                control: ch[3],
                stream_byte_position: pos,
                stream_id: sid,
                total_slices: sl[0],
                slice_index: sl[1],
                header1_size: sl[2],
                header2_size: sl[3],
                advertised_size: adv,
            },
        )
}

fn le16(b: &[u8], o: usize) -> u16 {
    u16::from_le_bytes([b[o], b[o + 1]])
}
fn le32(b: &[u8], o: usize) -> u32 {
    u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]])
}

proptest! {
    /// parse(emit(h)) == h, and every field sits at the SDK struct's offset.
    #[test]
    fn roundtrip_and_offsets(h in any_header()) {
        let mut b = [0u8; HEADER_LEN];
        prop_assert_eq!(h.emit(&mut b).unwrap(), HEADER_LEN);
        prop_assert_eq!(PaveHeader::parse(&b).unwrap(), h);
        prop_assert_eq!(&b[..4], b"PaVE");
        prop_assert_eq!(b[4], h.version);
        prop_assert_eq!(b[5], h.video_codec);
        prop_assert_eq!(le16(&b, 6), h.header_size);
        prop_assert_eq!(le32(&b, 8), h.payload_size);
        prop_assert_eq!(le16(&b, 12), h.encoded_width_px);
        prop_assert_eq!(le16(&b, 14), h.encoded_height_px);
        prop_assert_eq!(le16(&b, 16), h.display_width_px);
        prop_assert_eq!(le16(&b, 18), h.display_height_px);
        prop_assert_eq!(le32(&b, 20), h.frame_number);
        prop_assert_eq!(le32(&b, 24), h.timestamp_ms);
        prop_assert_eq!(b[30], h.frame_type);
        prop_assert_eq!(u64::from(le32(&b, 36)) << 32 | u64::from(le32(&b, 32)), h.stream_byte_position);
        prop_assert_eq!(le16(&b, 40), h.stream_id);
        prop_assert_eq!(b[44], h.header1_size);
        prop_assert_eq!(b[45], h.header2_size);
        prop_assert_eq!(le32(&b, 48), h.advertised_size);
        prop_assert!(b[46..48].iter().chain(&b[52..64]).all(|x| *x == 0));
    }

    /// Arbitrary bytes never panic the parsers; what they accept is consistent.
    #[test]
    fn arbitrary_bytes(mut b in proptest::collection::vec(any::<u8>(), 0..200), sig in any::<bool>(), max in 0usize..300) {
        if sig && b.len() >= 4 {
            b[..4].copy_from_slice(b"PaVE");
        }
        match PaveHeader::parse(&b) {
            Ok(h) => {
                prop_assert!(usize::from(h.header_size) >= HEADER_LEN);
                prop_assert!(usize::from(h.header_size) <= MAX_HEADER_LEN);
            }
            Err(PaveError::Truncated { needed, got }) => prop_assert!(got < needed),
            Err(_) => {}
        }
        if let Ok(Some(f)) = split_frame(&b, max) {
            prop_assert!(f.total_len <= b.len());
            prop_assert!(f.total_len - f.payload_start <= max);
        }
    }

    /// A stream of frames cut anywhere: the splitter waits for the rest, then yields each
    /// frame's exact payload, in order.
    #[test]
    fn split_stream(payloads in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..100), 1..5), extra in 0u16..8, cut in any::<prop::sample::Index>()) {
        let mut stream = Vec::new();
        for (i, p) in payloads.iter().enumerate() {
            let h = PaveHeader { header_size: 64 + extra, payload_size: p.len() as u32, frame_number: i as u32, ..Default::default() };
            let mut b = vec![0u8; 64 + usize::from(extra)];
            h.emit(&mut b).unwrap();
            stream.extend_from_slice(&b);
            stream.extend_from_slice(p);
        }
        let c = cut.index(stream.len());
        let mut got = Vec::new();
        let mut buf: Vec<u8> = stream[..c].to_vec();
        let mut rest = &stream[c..];
        loop {
            match split_frame(&buf, 100).unwrap() {
                Some(f) => {
                    got.push(buf[f.payload_start..f.total_len].to_vec());
                    prop_assert_eq!(f.header.frame_number as usize, got.len() - 1);
                    buf.drain(..f.total_len);
                }
                None if rest.is_empty() => break,
                None => { buf.extend_from_slice(rest); rest = &[]; }
            }
        }
        prop_assert!(buf.is_empty());
        prop_assert_eq!(got, payloads);
    }
}

#[test]
fn rejects_what_is_not_pave() {
    let mut b = [0u8; 64];
    let h = PaveHeader {
        header_size: 64,
        payload_size: 10,
        ..Default::default()
    };
    h.emit(&mut b).unwrap();
    assert_eq!(split_frame(&b[..3], 10), Ok(None));
    assert!(matches!(
        split_frame(b"PaVx", 10),
        Err(PaveError::BadSignature { .. })
    ));
    assert_eq!(
        split_frame(&b, 9),
        Err(PaveError::PayloadTooLarge { size: 10, max: 9 })
    );
    b[6] = 63;
    assert_eq!(
        PaveHeader::parse(&b),
        Err(PaveError::BadHeaderSize { size: 63 })
    );
}
