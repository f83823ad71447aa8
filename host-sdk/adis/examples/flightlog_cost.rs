//! What a flight log costs: time per recorded message and bytes per message on disk, for the
//! fixes of 4 markers and for a drone's telemetry, over 10 minutes of a 30 Hz run (18 000
//! cycles). `cargo run --release -p adis --example flightlog_cost`
#![allow(clippy::unwrap_used)]

use adis_flightlog::{self as flightlog, FlightLog};
use navdata::link::{DebugValue, Header, Kind, MarkerFix, Message, PositionFix, Telemetry};
use std::time::Instant;

fn main() {
    let cycles = 18_000u64;
    let mut log = FlightLog::new(std::io::Cursor::new(Vec::new()), &[]).unwrap();
    let mut fix_ns = 0u128;
    let mut tele_ns = 0u128;
    let mut x = 0.0f32;
    for k in 0..cycles {
        x += 0.001;
        let mut f = PositionFix::default();
        for id in 1..=4u16 {
            f.markers
                .push(MarkerFix {
                    marker_id: id,
                    timestamp_us: k * 33_333,
                    position_world_m: [x + f32::from(id), x.sin(), 0.05],
                    velocity_world_m_s: [0.3, x.cos(), f32::NAN],
                    quality: 1.0,
                    camera_id: 1,
                    camera_height_m: 3.0,
                    camera_floor_point_m: [0.0, 0.0],
                })
                .unwrap();
        }
        let h = Header::new(Kind::PositionFix, 1, 7, 1, 1, k);
        let t0 = Instant::now();
        log.record_link(k * 33_333_333, &h, &Message::PositionFix(f))
            .unwrap();
        fix_ns += t0.elapsed().as_nanos();
        let mut t = Telemetry {
            drone_id: 7,
            time_us: k * 33_333,
            controller: "figure8".try_into().unwrap(),
            position_world_m: [x, x.sin(), 1.0],
            setpoint_world_m: [x, x.sin() + 0.01, 1.0],
            battery_percent: 80.0,
            ..Telemetry::default()
        };
        for name in ["ax", "ay", "ex", "ey"] {
            t.debug
                .push(DebugValue {
                    name: name.try_into().unwrap(),
                    value: x,
                })
                .unwrap();
        }
        let h = Header::new(Kind::Telemetry, 7, 0x8100, 1, 1, k);
        let t0 = Instant::now();
        log.record_link(k * 33_333_333 + 1, &h, &Message::Telemetry(t))
            .unwrap();
        tele_ns += t0.elapsed().as_nanos();
    }
    let t0 = Instant::now();
    let bytes = log.finish().unwrap().into_inner();
    let finish_ms = t0.elapsed().as_secs_f64() * 1e3;
    let t0 = Instant::now();
    let back = flightlog::read(&bytes).unwrap();
    let read_ms = t0.elapsed().as_secs_f64() * 1e3;
    assert_eq!(back.len() as u64, 2 * cycles);
    let json_bytes: usize = back
        .iter()
        .map(|m| serde_json::to_vec(&m.value).unwrap().len())
        .sum();
    println!(
        "{} messages (10 min at 30 Hz: fixes of 4 markers + 1 drone's telemetry): record {:.2} us per fix message, {:.2} us per telemetry message; finish {finish_ms:.1} ms",
        back.len(),
        fix_ns as f64 / cycles as f64 / 1e3,
        tele_ns as f64 / cycles as f64 / 1e3
    );
    println!(
        "file {:.2} MB ({:.0} bytes per message; JSON {:.0} bytes per message, zstd ratio {:.1}), {:.2} MB per hour; read back in {read_ms:.0} ms",
        bytes.len() as f64 / 1e6,
        bytes.len() as f64 / back.len() as f64,
        json_bytes as f64 / back.len() as f64,
        json_bytes as f64 / bytes.len() as f64,
        bytes.len() as f64 / 1e6 * 6.0
    );
}
