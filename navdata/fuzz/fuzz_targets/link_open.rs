//! No datagram panics `link::open` or a `session::Endpoint`: neither raw bytes (which stop at
//! the MAC) nor the same bytes given a valid MAC, which reach the payload decoder and the
//! session rules.
#![no_main]
use libfuzzer_sys::fuzz_target;
use navdata::link::session::{Delivery, Endpoint};
use navdata::link::{self, LinkError, LinkKey, HEADER_LEN, MAC_LEN, MAGIC, MAX_DATAGRAM, VERSION};

fuzz_target!(|data: &[u8]| {
    let key = LinkKey::from_bytes([7; 32]);
    if let Ok((header, msg)) = link::open(&key, data) {
        assert_eq!(header.kind, msg.kind());
    }

    // data = the header after the version (29 bytes: kind, sender, receiver, epoch, grant,
    // seq), payload...: authenticated, so decoding and the session rules are reached.
    let mut d = [0u8; MAX_DATAGRAM + 64];
    let (head, payload) = data.split_at(data.len().min(HEADER_LEN - 5));
    d[..4].copy_from_slice(&MAGIC);
    d[4] = VERSION;
    d[5..5 + head.len()].copy_from_slice(head);
    let n = (HEADER_LEN + payload.len()).min(d.len() - MAC_LEN);
    d[HEADER_LEN..n].copy_from_slice(&payload[..n - HEADER_LEN]);
    let tag = link::mac(&key, &d[..n]);
    d[n..n + MAC_LEN].copy_from_slice(&tag);
    let datagram = &d[..n + MAC_LEN];

    let mut ep = Endpoint::<4, 4>::new(key, 7, [3; 32]);
    let mut out = [0u8; MAX_DATAGRAM];
    let first = ep.receive(datagram, 0, &mut out);
    match &first.outcome {
        Ok(Delivery::Data(header, msg)) | Ok(Delivery::Reply(header, msg)) => {
            assert_eq!(header.kind, msg.kind());
        }
        Ok(Delivery::Control(_)) => {}
        Err(e) => assert!(
            !matches!(e, LinkError::BadMac { .. }),
            "valid MAC refused: {e}"
        ),
    }
    if let Some(a) = first.answer {
        assert!(a <= MAX_DATAGRAM);
        // The answer is itself a valid datagram.
        assert!(link::open(ep.key(), &out[..a]).is_ok());
    }
    assert_eq!(ep.counters().received(), 1);
});
