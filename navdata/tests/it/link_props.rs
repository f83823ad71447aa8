//! Property tests of the ADIS link (`navdata::link`), and the test vector of
//! docs/protocol/link.md checked against the code.
#![allow(
    clippy::unwrap_used,
    clippy::indexing_slicing,
    clippy::panic,
    clippy::expect_used
)]

use std::collections::HashSet;
use std::net::SocketAddr;

use navdata::link::session::{Delivery, Endpoint, Sent};
use navdata::link::{
    mac, open, seal, AckResult, Action, CameraDetections, Command, CommandAck, DebugValue,
    Failsafe, FlightPhase, FloorDetection, Header, Hello, Kind, LinkError, LinkKey, MarkerFix,
    Message, PositionFix, RefuseReason, Refused, RejectReason, ServerCapture, Telemetry, TimeReply,
    TimeRequest, Welcome, HEADER_LEN, MAC_LEN, MAGIC, MAX_DATAGRAM, MAX_DETECTIONS, MAX_PAYLOAD,
    REPLAY_WINDOW, VERSION,
};
use proptest::prelude::*;

/// The lab key of the tests and the documented vector: bytes 0, 1, ..., 31.
fn key() -> LinkKey {
    LinkKey::from_bytes(core::array::from_fn(|i| i as u8))
}

/// Any `f32`, NaNs (with any payload) and infinities included, by its bits.
fn any_f32() -> BoxedStrategy<f32> {
    prop_oneof![
        any::<u32>().prop_map(f32::from_bits),
        Just(f32::NAN),
        Just(-0.0f32),
        Just(f32::INFINITY),
        (-10.0f32..=10.0f32),
    ]
    .boxed()
}

/// Finite `f32`s only, so that `PartialEq` compares messages.
fn finite_f32() -> BoxedStrategy<f32> {
    prop_oneof![
        any::<u32>()
            .prop_map(f32::from_bits)
            .prop_filter("finite", |f| f.is_finite()),
        Just(-0.0f32),
        (-10.0f32..=10.0f32),
    ]
    .boxed()
}

/// As many whole characters of `s` as fit `N` bytes.
fn fit<const N: usize>(s: &str) -> heapless::String<N> {
    let mut out = heapless::String::new();
    for c in s.chars() {
        if out.push(c).is_err() {
            break;
        }
    }
    out
}

fn text<const N: usize>() -> impl Strategy<Value = heapless::String<N>> {
    // Up to N characters (some multi-byte), cut to N bytes.
    proptest::string::string_regex(&format!("\\PC{{0,{N}}}"))
        .unwrap()
        .prop_map(|s| fit::<N>(&s))
}

fn f3(f: &BoxedStrategy<f32>) -> impl Strategy<Value = [f32; 3]> {
    proptest::array::uniform3(f.clone())
}

fn marker(f: BoxedStrategy<f32>) -> impl Strategy<Value = MarkerFix> {
    (
        any::<u16>(),
        any::<u64>(),
        f3(&f),
        f3(&f),
        f.clone(),
        any::<u16>(),
        f.clone(),
        proptest::array::uniform2(f.clone()),
    )
        .prop_map(
            |(marker_id, timestamp_us, p, v, quality, camera_id, h, floor)| MarkerFix {
                marker_id,
                timestamp_us,
                position_world_m: p,
                velocity_world_m_s: v,
                quality,
                camera_id,
                camera_height_m: h,
                camera_floor_point_m: floor,
            },
        )
}

fn position_fix(f: BoxedStrategy<f32>) -> impl Strategy<Value = Message> {
    proptest::collection::vec(marker(f), 0..=24).prop_map(|v| {
        Message::PositionFix(PositionFix {
            markers: heapless::Vec::from_slice(&v).unwrap(),
        })
    })
}

fn phase() -> impl Strategy<Value = FlightPhase> {
    prop_oneof![
        Just(FlightPhase::Landed),
        Just(FlightPhase::TakingOff),
        Just(FlightPhase::Flying),
        Just(FlightPhase::Landing),
        Just(FlightPhase::Emergency),
    ]
}

fn failsafe() -> impl Strategy<Value = Failsafe> {
    prop_oneof![
        Just(Failsafe::None),
        Just(Failsafe::FixStaleHover),
        Just(Failsafe::FixLostLanding),
        Just(Failsafe::NavdataStaleRerequest),
        Just(Failsafe::NavdataLostLanding),
        Just(Failsafe::BatteryLowLanding),
        Just(Failsafe::ControllerFault),
    ]
}

fn telemetry(f: BoxedStrategy<f32>) -> impl Strategy<Value = Message> {
    let debug = proptest::collection::vec(
        (text::<16>(), f.clone()).prop_map(|(name, value)| DebugValue { name, value }),
        0..=16,
    );
    let controllers = proptest::collection::vec(text::<24>(), 0..=navdata::link::MAX_CONTROLLERS);
    (
        (
            any::<u16>(),
            any::<u64>(),
            phase(),
            failsafe(),
            text::<24>(),
        ),
        (f3(&f), f3(&f), f3(&f), f.clone(), f.clone()),
        (any::<u32>(), f3(&f), f.clone()),
        (any::<u32>(), any::<u32>(), any::<u32>(), debug, controllers),
    )
        .prop_map(
            |(
                (drone_id, time_us, phase, failsafe, controller),
                (p, v, att, altitude_m, battery_percent),
                (fix_age_ms, sp, sp_yaw),
                (p50, p99, overruns, debug, controllers),
            )| {
                Message::Telemetry(Telemetry {
                    drone_id,
                    time_us,
                    phase,
                    failsafe,
                    controller,
                    position_world_m: p,
                    velocity_world_m_s: v,
                    attitude_rad: att,
                    altitude_m,
                    battery_percent,
                    fix_age_ms,
                    setpoint_world_m: sp,
                    setpoint_yaw_rad: sp_yaw,
                    loop_period_us_p50: p50,
                    loop_period_us_p99: p99,
                    loop_overruns: overruns,
                    debug: heapless::Vec::from_slice(&debug).unwrap(),
                    controllers: heapless::Vec::from_slice(&controllers).unwrap(),
                })
            },
        )
}

fn action(f: BoxedStrategy<f32>) -> impl Strategy<Value = Action> {
    prop_oneof![
        Just(Action::Takeoff),
        Just(Action::Land),
        Just(Action::Emergency),
        text::<24>().prop_map(|name| Action::StartController { name }),
        Just(Action::StopController),
        (f3(&f), f.clone()).prop_map(|(p, yaw_rad)| Action::SetSetpoint {
            position_world_m: p,
            yaw_rad
        }),
        (text::<16>(), f.clone()).prop_map(|(name, value)| Action::SetParam { name, value }),
        Just(Action::Trim),
    ]
}

fn reason() -> impl Strategy<Value = RejectReason> {
    prop_oneof![
        Just(RejectReason::UnknownController),
        Just(RejectReason::UnknownParam),
        Just(RejectReason::BadValue),
        Just(RejectReason::NotLanded),
        Just(RejectReason::NotFlying),
        Just(RejectReason::Busy),
        Just(RejectReason::OutsideFlightVolume),
    ]
}

fn camera_detections(f: BoxedStrategy<f32>) -> impl Strategy<Value = Message> {
    let det = (any::<u8>(), f.clone(), f.clone(), f.clone(), f).prop_map(|(colour, x, y, u, v)| {
        FloorDetection {
            colour,
            position_floor_m: [x, y],
            pixel_px: [u, v],
        }
    });
    (
        any::<u16>(),
        any::<u32>(),
        any::<u64>(),
        any::<u32>(),
        proptest::option::of((any::<u64>(), any::<u32>())),
        proptest::collection::vec(det, 0..=MAX_DETECTIONS),
    )
        .prop_map(
            |(camera_id, frame_seq, timestamp_us, capture_to_send_us, mapped, v)| {
                let mut detections = heapless::Vec::new();
                for d in v {
                    detections.push(d).unwrap();
                }
                Message::CameraDetections(CameraDetections {
                    camera_id,
                    frame_seq,
                    timestamp_us,
                    capture_to_send_us,
                    server_capture: mapped.map(|(capture_us, error_us)| ServerCapture {
                        capture_us,
                        error_us,
                    }),
                    detections,
                })
            },
        )
}

fn message(f: BoxedStrategy<f32>) -> impl Strategy<Value = Message> {
    prop_oneof![
        camera_detections(f.clone()),
        position_fix(f.clone()),
        telemetry(f.clone()),
        (any::<u32>(), action(f)).prop_map(|(id, action)| Message::Command(Command { id, action })),
        (
            any::<u32>(),
            prop_oneof![Just(AckResult::Ok), reason().prop_map(AckResult::Rejected)]
        )
            .prop_map(|(id, result)| Message::CommandAck(CommandAck { id, result })),
        any::<u64>().prop_map(|nonce| Message::Hello(Hello { nonce })),
        any::<u64>().prop_map(|nonce| Message::Welcome(Welcome { nonce })),
        prop_oneof![
            Just(RefuseReason::OtherEpoch),
            Just(RefuseReason::Superseded),
            Just(RefuseReason::Forgotten)
        ]
        .prop_map(|reason| Message::Refused(Refused { reason })),
        any::<u64>().prop_map(|t1_us| Message::TimeRequest(TimeRequest { t1_us })),
        (any::<u64>(), any::<u64>(), any::<u64>()).prop_map(|(t1_us, t2_us, t3_us)| {
            Message::TimeReply(TimeReply {
                t1_us,
                t2_us,
                t3_us,
            })
        }),
    ]
}

/// The header of the tests and the documented vector, but for sender and sequence number:
/// receiver 7, epoch 0x0102030405060708, grant 3.
fn header(sender: u16, seq: u64) -> Header {
    Header::new(Kind::PositionFix, sender, 7, 0x0102_0304_0506_0708, 3, seq)
}

fn sealed(msg: &Message, sender: u16, seq: u64) -> Vec<u8> {
    let mut out = [0u8; MAX_DATAGRAM];
    let n = seal(&key(), &header(sender, seq), msg, &mut out).unwrap();
    out[..n].to_vec()
}

/// A datagram with a valid header and MAC around any payload.
fn forged(kind: u8, sender: u16, seq: u64, payload: &[u8]) -> Vec<u8> {
    let mut d = header(sender, seq).to_bytes().to_vec();
    d[5] = kind;
    assert_eq!(d[..5], [MAGIC[0], MAGIC[1], MAGIC[2], MAGIC[3], VERSION]);
    d.extend_from_slice(payload);
    let m = mac(&key(), &d);
    d.extend_from_slice(&m);
    d
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn arbitrary_bytes_never_panic_open(bytes in proptest::collection::vec(any::<u8>(), 0..1600)) {
        let _ = open(&key(), &bytes);
        // With a valid magic and version too, to reach the MAC check.
        let mut d = MAGIC.to_vec();
        d.push(VERSION);
        d.extend_from_slice(&bytes);
        prop_assert!(open(&key(), &d).is_err());
    }

    #[test]
    fn authenticated_garbage_never_panics_and_what_opens_reseals(
        kind in 0u8..10,
        sender in any::<u16>(),
        seq in any::<u64>(),
        payload in proptest::collection::vec(any::<u8>(), 0..=MAX_PAYLOAD),
    ) {
        let d = forged(kind, sender, seq, &payload);
        if let Ok((h, msg)) = open(&key(), &d) {
            prop_assert_eq!(h.kind.byte(), kind);
            prop_assert_eq!(sealed(&msg, sender, seq), d);
        }
    }

    #[test]
    fn authenticated_mutations_of_real_payloads_are_decoded_strictly(
        msg in message(any_f32()),
        at in any::<prop::sample::Index>(),
        byte in any::<u8>(),
        cut in 0usize..4,
    ) {
        let d = sealed(&msg, 5, 6);
        let mut payload = d[HEADER_LEN..d.len() - MAC_LEN].to_vec();
        let i = at.index(payload.len());
        payload[i] = byte;
        payload.truncate(payload.len() - cut.min(payload.len()));
        let forged = forged(d[5], 5, 6, &payload);
        if let Ok((h, back)) = open(&key(), &forged) {
            prop_assert_eq!(h.kind, back.kind());
            prop_assert_eq!(sealed(&back, 5, 6), forged);
        }
    }

    #[test]
    fn any_message_round_trips_bit_for_bit(
        msg in message(any_f32()),
        sender in any::<u16>(),
        seq in any::<u64>(),
    ) {
        let d = sealed(&msg, sender, seq);
        prop_assert!(d.len() <= MAX_DATAGRAM);
        prop_assert_eq!(d.len(), msg.sealed_len());
        let (h, back) = open(&key(), &d).unwrap();
        prop_assert_eq!((h.version, h.kind, h.sender, h.seq), (VERSION, msg.kind(), sender, seq));
        // Floats may be NaN: compare the re-sealed bytes, which hold every float's bits.
        prop_assert_eq!(sealed(&back, sender, seq), d);
        if let (Message::PositionFix(a), Message::PositionFix(b)) = (&msg, &back) {
            for (x, y) in a.markers.iter().zip(b.markers.iter()) {
                prop_assert_eq!(x.position_world_m.map(f32::to_bits), y.position_world_m.map(f32::to_bits));
                prop_assert_eq!(x.quality.to_bits(), y.quality.to_bits());
            }
            prop_assert_eq!(a.markers.len(), b.markers.len());
        }
    }

    #[test]
    fn finite_messages_round_trip_equal(msg in message(finite_f32()), seq in any::<u64>()) {
        let (_, back) = open(&key(), &sealed(&msg, 1, seq)).unwrap();
        prop_assert_eq!(back, msg);
    }

    #[test]
    fn any_single_byte_change_is_rejected(
        msg in message(any_f32()),
        at in any::<prop::sample::Index>(),
        xor in 1u8..=255,
    ) {
        let mut d = sealed(&msg, 3, 77);
        let i = at.index(d.len());
        d[i] ^= xor;
        let e = open(&key(), &d).unwrap_err();
        match i {
            0..=3 => prop_assert!(matches!(e, LinkError::BadMagic { .. }), "{}", e),
            4 => prop_assert!(matches!(e, LinkError::BadVersion { .. }), "{}", e),
            _ => prop_assert!(matches!(e, LinkError::BadMac { .. }), "{}", e),
        }
    }

    #[test]
    fn cut_or_extended_datagrams_are_rejected(
        msg in message(any_f32()),
        cut in any::<prop::sample::Index>(),
        extra in proptest::collection::vec(any::<u8>(), 1..8),
    ) {
        let d = sealed(&msg, 3, 77);
        prop_assert!(open(&key(), &d[..cut.index(d.len())]).is_err());
        let mut longer = d.clone();
        longer.extend_from_slice(&extra);
        prop_assert!(open(&key(), &longer).is_err());
    }

    #[test]
    fn a_shuffled_window_is_accepted_exactly_once(
        skip in 0u64..500,
        order in Just((0u64..64).collect::<Vec<_>>()).prop_shuffle(),
        repeats in proptest::collection::vec(0u64..64, 1..32),
    ) {
        let (mut tx, mut rx, to) = pair();
        for i in 0..skip {
            let _ = send(&mut tx, to, i);
        }
        let window: Vec<Vec<u8>> = (0..64).map(|i| send(&mut tx, to, skip + i)).collect();
        for &i in &order {
            prop_assert!(matches!(receive(&mut rx, &window[i as usize]), Ok(Delivery::Data(..))));
        }
        for &i in order.iter().chain(&repeats) {
            let r = receive(&mut rx, &window[i as usize]);
            prop_assert!(matches!(r, Err(LinkError::Replay { sender: 1, .. })), "{:?}", r);
        }
        let newer = send(&mut tx, to, 1_000);
        prop_assert!(receive(&mut rx, &newer).is_ok());
        let r = receive(&mut rx, &window[0]);
        prop_assert!(matches!(r, Err(LinkError::Stale { sender: 1, .. })), "{:?}", r);
        prop_assert_eq!(REPLAY_WINDOW, 64);
    }

    /// Any interleaving of datagrams of two sender runs (the second a restart), duplicated,
    /// reordered and of a receiver restart: nothing is accepted twice, nothing of the first run
    /// after the second was accepted, nothing from before the receiver restarted.
    #[test]
    fn sessions_match_a_model(
        events in proptest::collection::vec((0u8..4, any::<prop::sample::Index>()), 0..300),
    ) {
        let key = key();
        let to: SocketAddr = "127.0.0.1:5570".parse().unwrap();
        let mut rx = Endpoint::<4, 4>::new(key.clone(), 7, [0xaa; 32]);
        let mut runs = [
            Endpoint::<4, 4>::new(key.clone(), 1, [1; 32]),
            Endpoint::<4, 4>::new(key.clone(), 1, [2; 32]),
        ];
        // Every data datagram sealed so far, with (run, receiver run, seq).
        let mut sent: Vec<(Vec<u8>, usize, u32, u64)> = Vec::new();
        let mut accepted: HashSet<(usize, u32, u64)> = HashSet::new();
        let mut rx_run = 0u32;
        // Receiver runs in which a datagram of the sender's second run was accepted.
        let mut restarted_seen: HashSet<u32> = HashSet::new();
        // The first run is dead once the second has sent anything.
        let mut second_started = false;
        let mut epochs = vec![rx.epoch()];
        let mut now = 0u64;
        for (what, pick) in events {
            now += 1_000;
            match what {
                // A run sends (handshaking through if needed).
                0 | 1 => {
                    let run = if what == 1 || second_started { 1 } else { 0 };
                    second_started |= run == 1;
                    let tx = &mut runs[run];
                    let mut out = [0u8; MAX_DATAGRAM];
                    let msg = Message::PositionFix(PositionFix::default());
                    match tx.send(to, 7, &msg, now, &mut out).unwrap() {
                        Sent::Data(n) => {
                            let h = open(&key, &out[..n]).unwrap().0;
                            // The receiver run whose session it was sealed in.
                            let made_in = epochs.iter().position(|e| *e == h.epoch).unwrap() as u32;
                            sent.push((out[..n].to_vec(), run, made_in, h.seq));
                        }
                        Sent::Hello(n) => {
                            let mut ans = [0u8; MAX_DATAGRAM];
                            let r = rx.receive(&out[..n], now, &mut ans);
                            if let Some(a) = r.answer {
                                let _ = tx.receive(&ans[..a], now, &mut out);
                            }
                        }
                        Sent::Waiting => {}
                    }
                }
                // A recorded datagram is delivered (again, or late).
                2 if !sent.is_empty() => {
                    let (d, run, made_in, seq) = sent[pick.index(sent.len())].clone();
                    let mut ans = [0u8; MAX_DATAGRAM];
                    let r = rx.receive(&d, now, &mut ans);
                    let fresh = !accepted.contains(&(run, made_in, seq));
                    let allowed = fresh
                        && made_in == rx_run
                        && (run == 1 || !restarted_seen.contains(&rx_run));
                    if let Ok(Delivery::Data(..)) = r.outcome {
                        prop_assert!(allowed, "accepted run {} seq {} (fresh {}, receiver run {} of {})", run, seq, fresh, made_in, rx_run);
                        accepted.insert((run, made_in, seq));
                        if run == 1 {
                            restarted_seen.insert(rx_run);
                        }
                    } else {
                        // Refused only for a reason: seen, another receiver run, superseded, or
                        // too far behind the window.
                        let behind = sent.iter().filter(|(_, r2, m2, s2)| *r2 == run && *m2 == made_in && *s2 > seq + 63).count() > 0;
                        prop_assert!(!allowed || behind, "refused a fresh datagram: run {} seq {}: {:?}", run, seq, r.outcome);
                    }
                    if let Some(a) = r.answer {
                        let mut out = [0u8; MAX_DATAGRAM];
                        let _ = runs[run].receive(&ans[..a], now, &mut out);
                    }
                }
                // The receiver restarts.
                3 => {
                    rx_run += 1;
                    let mut seed = [0u8; 32];
                    seed[..4].copy_from_slice(&rx_run.to_le_bytes());
                    rx = Endpoint::new(key.clone(), 7, seed);
                    epochs.push(rx.epoch());
                }
                _ => {}
            }
        }
    }
}

fn pair() -> (Endpoint<4, 4>, Endpoint<4, 4>, SocketAddr) {
    let to: SocketAddr = "127.0.0.1:5570".parse().unwrap();
    let mut tx = Endpoint::new(key(), 1, [1; 32]);
    let mut rx = Endpoint::new(key(), 7, [2; 32]);
    let mut out = [0u8; MAX_DATAGRAM];
    let mut ans = [0u8; MAX_DATAGRAM];
    let msg = Message::PositionFix(PositionFix::default());
    let n = tx.send(to, 7, &msg, 0, &mut out).unwrap().bytes().unwrap();
    let a = rx.receive(&out[..n], 0, &mut ans).answer.unwrap();
    assert!(tx.receive(&ans[..a], 0, &mut out).outcome.is_ok());
    (tx, rx, to)
}

fn send(tx: &mut Endpoint<4, 4>, to: SocketAddr, now: u64) -> Vec<u8> {
    let mut out = [0u8; MAX_DATAGRAM];
    let msg = Message::PositionFix(PositionFix::default());
    match tx.send(to, 7, &msg, now, &mut out).unwrap() {
        Sent::Data(n) => out[..n].to_vec(),
        other => panic!("{other:?}"),
    }
}

fn receive(rx: &mut Endpoint<4, 4>, d: &[u8]) -> Result<Delivery, LinkError> {
    let mut ans = [0u8; MAX_DATAGRAM];
    rx.receive(d, 0, &mut ans).outcome
}

/// The datagram given in docs/protocol/link.md is what `seal` builds, and its MAC is the
/// BLAKE3 keyed hash computed here directly.
#[test]
fn documented_test_vector() {
    let doc = include_str!("../../../docs/protocol/link.md");
    let block = doc
        .split("<!-- test-vector -->")
        .nth(1)
        .expect("test vector marker in docs/protocol/link.md")
        .split("```")
        .nth(1)
        .expect("fenced test vector");
    let hex: String = block
        .lines()
        .skip(1)
        .filter(|l| !l.starts_with("key "))
        .flat_map(|l| l.split_whitespace().skip(1)) // each line: offset, then bytes
        .collect();
    let datagram: Vec<u8> = (0..hex.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap())
        .collect();

    let mut markers = heapless::Vec::new();
    markers
        .push(MarkerFix {
            marker_id: 7,
            timestamp_us: 1_000_000,
            position_world_m: [1.5, -2.25, 0.0],
            velocity_world_m_s: [0.5, 0.0, -0.125],
            quality: 0.875,
            camera_id: 2,
            camera_height_m: 3.0,
            camera_floor_point_m: [1.0, 2.0],
        })
        .unwrap();
    let msg = Message::PositionFix(PositionFix { markers });
    assert_eq!(sealed(&msg, 1, 42), datagram);

    let n = datagram.len() - MAC_LEN;
    let lab: [u8; 32] = core::array::from_fn(|i| i as u8);
    let mut h = blake3::Hasher::new_keyed(&blake3::derive_key("ADIS link v2 datagram MAC", &lab));
    h.update(&datagram[..n]);
    assert_eq!(datagram[n..], h.finalize().as_bytes()[..MAC_LEN]);
    assert_eq!(
        datagram[..HEADER_LEN],
        *b"ADIS\x02\x01\x01\x00\x07\x00\x08\x07\x06\x05\x04\x03\x02\x01\x03\0\0\0\0\0\0\0\x2a\0\0\0\0\0\0\0"
    );
    let (header, back) = open(&key(), &datagram).unwrap();
    assert_eq!(
        (
            header.kind,
            header.sender,
            header.receiver,
            header.grant,
            header.seq
        ),
        (Kind::PositionFix, 1, 7, 3, 42)
    );
    assert_eq!(back, msg);

    let key_line = doc
        .lines()
        .find(|l| l.starts_with("key "))
        .expect("key line in the test vector");
    let key_hex = key_line.trim_start_matches("key ").trim().trim_matches('`');
    let k = LinkKey::from_hex(key_hex).unwrap();
    assert_eq!(format!("{k:?}"), format!("{:?}", key()));
}

/// The kind 5 example of docs/protocol/link.md is what `seal` puts in the payload.
#[test]
fn documented_camera_detections_example() {
    let doc = include_str!("../../../docs/protocol/link.md");
    let mut detections = heapless::Vec::new();
    detections
        .push(FloorDetection {
            colour: 1,
            position_floor_m: [1.5, -2.25],
            pixel_px: [320.0, 240.5],
        })
        .unwrap();
    let msg = Message::CameraDetections(CameraDetections {
        camera_id: 5,
        frame_seq: 300,
        timestamp_us: 1000,
        capture_to_send_us: 700,
        server_capture: None,
        detections,
    });
    let d = sealed(&msg, 1, 2);
    assert_eq!(d[5], Kind::CameraDetections.byte());
    let hex: Vec<String> = d[HEADER_LEN..d.len() - MAC_LEN]
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    let text = format!("`{}`", hex.join(" "));
    let flat = doc.replace('\n', " ");
    assert!(flat.contains(&text), "docs/protocol/link.md lacks {text}");
    assert_eq!(open(&key(), &d).unwrap().1, msg);
}

/// The soak of the restart rule: a localization server that ran for an hour at 120 datagrams
/// a second (two drones, two subscribers: 432 000 datagrams, the v1 link locked a restarted
/// server out for ~0.73 of its uptime) restarts; its first fix after one round trip is taken,
/// and nothing of the hour before is, whatever the sequence numbers. No party reads a
/// calendar: the same holds on any date (v1's wall-clock first sequence number wrapped in
/// February 2028).
#[test]
fn a_server_restarted_after_an_hour_is_back_after_one_round_trip() {
    let key = key();
    let drone: SocketAddr = "127.0.0.1:5570".parse().unwrap();
    let mut server = Endpoint::<4, 4>::new(key.clone(), 1, [1; 32]);
    let mut fw = Endpoint::<4, 4>::new(key.clone(), 11, [2; 32]);
    let mut out = [0u8; MAX_DATAGRAM];
    let mut ans = [0u8; MAX_DATAGRAM];
    let fix = Message::PositionFix(PositionFix::default());
    let hour_us = 3_600_000_000u64;
    let n = 432_000u64;
    let mut kept = Vec::new();
    let mut accepted = 0u64;
    for k in 0..n {
        let now = k * hour_us / n;
        match server.send(drone, 11, &fix, now, &mut out).unwrap() {
            Sent::Data(len) => {
                if fw.receive(&out[..len], now, &mut ans).outcome.is_ok() {
                    accepted += 1;
                }
                if k % 10_000 == 0 {
                    kept.push(out[..len].to_vec());
                }
            }
            Sent::Hello(len) => {
                let r = fw.receive(&out[..len], now, &mut ans);
                let a = r.answer.unwrap();
                assert!(server.receive(&ans[..a], now, &mut out).outcome.is_ok());
            }
            Sent::Waiting => unreachable!("answered at once"),
        }
    }
    assert_eq!(
        accepted,
        n - 1,
        "every datagram but the first (the Hello's turn)"
    );
    // The restart, 3 s later.
    let t = hour_us + 3_000_000;
    let mut server = Endpoint::<4, 4>::new(key, 1, [3; 32]);
    let hello = server.send(drone, 11, &fix, t, &mut out).unwrap();
    let r = fw.receive(&out[..hello.bytes().unwrap()], t + 500, &mut ans);
    assert!(server
        .receive(&ans[..r.answer.unwrap()], t + 1_000, &mut out)
        .outcome
        .is_ok());
    let Sent::Data(len) = server.send(drone, 11, &fix, t + 33_333, &mut out).unwrap() else {
        panic!("no session after the Welcome");
    };
    assert!(
        matches!(
            fw.receive(&out[..len], t + 34_000, &mut ans).outcome,
            Ok(Delivery::Data(..))
        ),
        "the restarted server's first fix is taken 34 ms after it started"
    );
    for d in &kept {
        assert!(
            fw.receive(d, t + 40_000, &mut ans).outcome.is_err(),
            "an hour-old fix was taken"
        );
    }
}
