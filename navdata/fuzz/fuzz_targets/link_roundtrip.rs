//! Every message the decoder accepts (from authenticated fuzz payloads) seals back to the very
//! same datagram, opens again to the same bits, and fits MAX_DATAGRAM; any single changed byte
//! of it is refused.
#![no_main]
use libfuzzer_sys::fuzz_target;
use navdata::link::{self, Header, Kind, LinkKey, HEADER_LEN, MAC_LEN, MAX_DATAGRAM, MAX_PAYLOAD};

fuzz_target!(|data: &[u8]| {
    let Some((&kind_byte, payload)) = data.split_first() else {
        return;
    };
    if payload.len() > MAX_PAYLOAD {
        return;
    }
    let key = LinkKey::from_bytes([0x5a; 32]);
    // Kind chosen by the first byte; the payload gets the matching variant index so that the
    // fuzzer rarely wastes inputs on a kind mismatch.
    let kind = Kind::from_byte(kind_byte % 10 + 1).unwrap();
    let mut d = [0u8; MAX_DATAGRAM];
    let header = Header::new(kind, 0x1234, 0x0bcd, 0x1111, 5, 77);
    d[..HEADER_LEN].copy_from_slice(&header.to_bytes());
    let mut n = HEADER_LEN;
    if kind_byte < 128 {
        d[n] = kind.byte() - 1;
        n += 1;
    }
    let take = payload.len().min(MAX_DATAGRAM - MAC_LEN - n);
    d[n..n + take].copy_from_slice(&payload[..take]);
    n += take;
    let tag = link::mac(&key, &d[..n]);
    d[n..n + MAC_LEN].copy_from_slice(&tag);
    let datagram = &d[..n + MAC_LEN];

    let Ok((header, msg)) = link::open(&key, datagram) else {
        return;
    };
    assert_eq!(header.kind, kind);
    let mut out = [0u8; MAX_DATAGRAM];
    let len = link::seal(&key, &header, &msg, &mut out).expect("re-seal");
    assert!(len <= MAX_DATAGRAM);
    assert_eq!(len, msg.sealed_len());
    assert_eq!(&out[..len], datagram, "seal(open(d)) != d for {msg:?}");
    let (_, again) = link::open(&key, &out[..len]).expect("re-open");
    let mut twice = [0u8; MAX_DATAGRAM];
    let len2 = link::seal(&key, &header, &again, &mut twice).expect("seal");
    assert_eq!(&twice[..len2], &out[..len]);
    // One changed byte, anywhere, is refused.
    let i = usize::from(kind_byte) * 7 % len;
    out[i] ^= 0x01;
    assert!(link::open(&key, &out[..len]).is_err());
});
