//! No datagram panics `link::open` or a `link::Receiver`: neither raw bytes (which stop at the
//! MAC) nor the same bytes given a valid header and MAC, which reach the payload decoder.
#![no_main]
use libfuzzer_sys::fuzz_target;
use navdata::link::{self, LinkError, LinkKey, Receiver, MAC_LEN, MAGIC, MAX_DATAGRAM, VERSION};

fuzz_target!(|data: &[u8]| {
    let key = LinkKey::from_bytes([7; 32]);
    if let Ok((header, msg)) = link::open(&key, data) {
        assert_eq!(header.kind, msg.kind());
    }

    // data = kind, sender (2), seq (4), payload...: authenticated, so decoding is reached.
    let mut d = [0u8; MAX_DATAGRAM + 64];
    let (head, payload) = data.split_at(data.len().min(7));
    let mut h = [0u8; 7];
    h[..head.len()].copy_from_slice(head);
    d[..4].copy_from_slice(&MAGIC);
    d[4] = VERSION;
    d[5..12].copy_from_slice(&h);
    let n = (12 + payload.len()).min(d.len() - MAC_LEN);
    d[12..n].copy_from_slice(&payload[..n - 12]);
    let tag = link::mac(&key, &d[..n]);
    d[n..n + MAC_LEN].copy_from_slice(&tag);
    let datagram = &d[..n + MAC_LEN];

    let mut rx = Receiver::<4>::new(key);
    let first = rx.receive(datagram);
    match &first {
        Ok((header, msg)) => {
            assert_eq!(header.kind, msg.kind());
            assert!(datagram.len() <= MAX_DATAGRAM);
            assert!(matches!(
                rx.receive(datagram),
                Err(LinkError::Replay { .. })
            ));
        }
        Err(e) => assert!(
            !matches!(e, LinkError::BadMac { .. }),
            "valid MAC refused: {e}"
        ),
    }
    assert_eq!(rx.counters().total(), if first.is_ok() { 2 } else { 1 });
});
