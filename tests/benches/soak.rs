//! Soak benchmark of the `adis-fw` binary (issue 4's figures): the PID controller holds a
//! hover over the simulator in real time for SECS seconds (default 600) with realistic fixes;
//! prints the loop period p50/p99, the lateness against the 30 Hz deadlines, overruns, the
//! hover error, and the firmware's resident memory at the start and the end.
//!
//! `cargo bench -p drone-fw --bench soak -- 600` (any argument that parses as a number is the
//! duration in seconds).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use adis_tests::lab;

use adis_sim::SimParams;
use navdata::link::Action;
use std::time::{Duration, Instant};

fn rss_kb(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
        })
        .unwrap_or(0)
}

fn console(ip: &str, cmd: &str) -> String {
    let s = std::net::TcpStream::connect((ip, 2323)).unwrap();
    let key = navdata::link::LinkKey::from_hex(lab::KEY_HEX).unwrap();
    lab::console_session(s, &key, cmd)
}

fn main() {
    let secs: f64 = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(600.0);
    let mut lab = lab::Lab::start(
        91,
        SimParams {
            battery_life_s: 7200.0,
            ..SimParams::default()
        },
        "controller = \"pid\"",
    );
    lab.act_ok(Action::SetSetpoint {
        position_world_m: [0.0, 0.0, 1.0],
        yaw_rad: 0.0,
    });
    lab.act_ok(Action::Takeoff);
    lab.wait_for_states(&["HOVERING", "FLYING"], 8.0);
    std::thread::sleep(Duration::from_secs(5));
    let pid = lab.fw.id();
    let rss0 = rss_kb(pid);
    let t0 = Instant::now();
    let mut rss_max = rss0;
    let mut errs = Vec::new();
    eprintln!("soak: {secs:.0} s of PID hover in real time");
    while t0.elapsed().as_secs_f64() < secs {
        std::thread::sleep(Duration::from_secs(10));
        rss_max = rss_max.max(rss_kb(pid));
        let v = lab.latest();
        let p = &v["position_world_m"];
        errs.push([
            p[0].as_f64().unwrap(),
            p[1].as_f64().unwrap(),
            p[2].as_f64().unwrap(),
        ]);
        eprintln!(
            "  {:5.0} s: rss {} kB, position ({:.3}, {:.3}, {:.3})",
            t0.elapsed().as_secs_f64(),
            rss_kb(pid),
            errs.last().unwrap()[0],
            errs.last().unwrap()[1],
            errs.last().unwrap()[2]
        );
    }
    let status = console(&lab.fw_ip, "status");
    let rss1 = rss_kb(pid);
    let tel = lab.telemetry.lock().unwrap().last().cloned().unwrap();
    let hover = lab.record(10.0);
    let line = status
        .lines()
        .find(|l| l.contains("loop:"))
        .unwrap_or("")
        .trim()
        .trim_start_matches("adis> ")
        .to_string();
    println!("adis-fw soak, {secs:.0} s real time, PID hover at 30 Hz");
    println!("  {line}");
    println!(
        "  telemetry: period p50 {} us, p99 {} us, overruns {}",
        tel.loop_period_us_p50, tel.loop_period_us_p99, tel.loop_overruns
    );
    println!("  resident memory: {rss0} kB after take-off, {rss_max} kB max, {rss1} kB at the end");
    println!(
        "  hover error over the last 10 s: {:.3} m RMS",
        lab::rms(&hover, [0.0, 0.0, 1.0])
    );
    lab.stop();
}
