//! The software-in-the-loop flights of the real processes, shared by the onboard tests
//! (it/sil.rs: `adis-fw`) and the host ones (it/fly_sil.rs: `adis fly` over a Wi-Fi-like
//! link), so that both modes pass exactly the same rules. Each takes how to start its lab
//! from simulator parameters and extra configuration lines.
//!
//! These run on the wall clock of a shared machine: they check what needs the real
//! processes and sockets (the binary starts, takes commands over the link, flies on the
//! camera's fixes, reports telemetry, its failsafes fire, it lands), with bounds a loaded
//! machine cannot break. The figures of the flights (RMS over 60 s, sample and message
//! counts at their rates, failsafe and emergency times) are asserted exactly on the virtual
//! clock, in the same code paths: [`super::vclock::rules`] (it/vclock_sil.rs).
#![allow(dead_code, clippy::unwrap_used, clippy::indexing_slicing)]

use super::{rms, Lab};
use adis_sim::SimParams;
use navdata::link::{self, AckResult, Action};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

pub fn hover(start: &dyn Fn(SimParams, &str) -> Lab) {
    let mut lab = start(
        SimParams {
            start_position_world_m: [0.4, 0.3],
            ..SimParams::default()
        },
        "",
    );
    lab.takeoff("hover", [0.0, 0.0, 1.0]);
    // It hovers: 2 s to settle, 10 s watched (60 s and 10 cm: vclock::rules::hover).
    std::thread::sleep(Duration::from_secs(2));
    let samples = lab.record(10.0);
    let e = rms(&samples, [0.0, 0.0, 1.0]);
    eprintln!(
        "{} hover: RMS {e:.3} m over {} samples (10 s)",
        lab.label,
        samples.len()
    );
    // 1000 truth samples at 100 Hz on an idle machine; 200 seen at load 12 (exactly 6000 in
    // 60 s on the virtual clock).
    assert!(samples.len() > 50, "truth at 100 Hz: {}", samples.len());
    assert!(e < 0.30, "RMS {e}");
    let tel = lab.telemetry.lock().unwrap().clone();
    assert!(tel.len() > 20, "telemetry at 10 Hz: {}", tel.len());
    let last = tel.last().unwrap();
    assert_eq!(last.drone_id, 7);
    assert_eq!(last.controller.as_str(), "hover");
    assert_eq!(last.failsafe, link::Failsafe::None);
    assert!(
        last.debug.iter().any(|d| d.name == "err_x"),
        "controller debug values reach the host"
    );
    // A 30 Hz loop, however loaded the machine (33 333 us to the us: vclock::rules::hover).
    assert!(
        (20_000..=100_000).contains(&last.loop_period_us_p50),
        "{}",
        last.loop_period_us_p50
    );
    lab.act_ok(Action::Land);
    lab.wait_for_state("LANDED", 8.0);
    let log = lab.stop();
    assert!(log.contains("drone 7 markers [3]"), "{log}");
}

pub fn pid(start: &dyn Fn(SimParams, &str) -> Lab) {
    let mut lab = start(
        SimParams {
            start_position_world_m: [-0.5, 0.5],
            ..SimParams::default()
        },
        "controller = \"pid\"",
    );
    lab.act_ok(Action::SetSetpoint {
        position_world_m: [0.5, -0.2, 1.2],
        yaw_rad: 0.5,
    });
    lab.act_ok(Action::Takeoff);
    lab.wait_for_states(&["HOVERING", "FLYING"], 8.0); // up (HOVERING can last a few ms)
                                                       // It goes there: 6 s, then 4 s watched (20 s and 10 cm: vclock::rules::pid).
    std::thread::sleep(Duration::from_secs(6));
    let samples = lab.record(4.0);
    let e = rms(&samples, [0.5, -0.2, 1.2]);
    eprintln!("{} pid: RMS {e:.3} m", lab.label);
    assert!(e < 0.30, "RMS {e}");
    let yaw = lab.latest()["yaw_rad"].as_f64().unwrap();
    assert!((yaw - 0.5).abs() < 0.3, "yaw set-point: {yaw}");
    lab.stop();
}

pub fn figure8(start: &dyn Fn(SimParams, &str) -> Lab) {
    let mut lab = start(SimParams::default(), "");
    lab.takeoff("figure8", [0.0, 0.0, 1.0]);
    // It flies the figure: 3 s into it, then one 12 s lap watched (two laps, 5 % beyond
    // 15 cm: vclock::rules::figure8).
    std::thread::sleep(Duration::from_secs(3));
    let samples = lab.record(12.0);
    let path: Vec<[f32; 2]> = (0..2000)
        .map(|i| adis_controllers::Figure8::reference([0.0, 0.0], 12.0, i as f32 * 0.006).0)
        .collect();
    let far = samples
        .iter()
        .filter(|p| {
            path.iter()
                .map(|q| ((p[0] as f32 - q[0]).powi(2) + (p[1] as f32 - q[1]).powi(2)).sqrt())
                .fold(f32::INFINITY, f32::min)
                > 0.15
        })
        .count();
    let frac = far as f64 / samples.len() as f64;
    eprintln!(
        "{} figure-8: {:.1} % of {} samples beyond 0.15 m",
        lab.label,
        100.0 * frac,
        samples.len()
    );
    assert!(samples.len() > 50, "truth at 100 Hz: {}", samples.len());
    assert!(frac <= 0.30, "{frac}");
    lab.stop();
}

pub fn waypoints(start: &dyn Fn(SimParams, &str) -> Lab) {
    let mut lab = start(SimParams::default(), "");
    lab.takeoff("waypoints", [0.0, 0.0, 1.0]);
    lab.wait_for_state("LANDED", 50.0);
    let truth = lab.truth.lock().unwrap().clone();
    for off in &adis_controllers::Waypoints::OFFSETS[..4] {
        let near = truth.iter().any(|v| {
            let p = &v["position_world_m"];
            ((p[0].as_f64().unwrap() as f32 - off[0]).powi(2)
                + (p[1].as_f64().unwrap() as f32 - off[1]).powi(2))
            .sqrt()
                < 0.40 // 15 cm: vclock::rules::waypoints
        });
        assert!(near, "never near {off:?}");
    }
    lab.stop();
}

pub fn failsafes_and_emergency(start: &dyn Fn(SimParams, &str) -> Lab) {
    let mut lab = start(SimParams::default(), "");
    lab.takeoff("hover", [0.0, 0.0, 1.0]);
    // The scenario: 2 s of hover on fixes before they stop.
    std::thread::sleep(Duration::from_secs(2));
    // Fixes stop: hover after 500 ms, land after 2 s.
    lab.fixes_on.store(false, Ordering::Relaxed);
    // The order of events; their times (0.5 s, 2 s, the telemetry within 100 ms) are
    // checked on the virtual clock (vclock::rules::failsafes_and_emergency).
    lab.wait_for_failsafe(link::Failsafe::FixStaleHover, 4.0);
    lab.wait_for_state("HOVERING", 2.0);
    lab.wait_for_state("TRANS_LANDING", 6.0);
    lab.wait_for_failsafe(link::Failsafe::FixLostLanding, 3.0);
    lab.wait_for_state("LANDED", 10.0);
    // Fixes back, take off again, then an emergency: motors cut within a tick.
    lab.fixes_on.store(true, Ordering::Relaxed);
    lab.act_ok(Action::Takeoff);
    lab.wait_for_states(&["HOVERING", "FLYING"], 8.0); // up (HOVERING can last a few ms)
    let t = Instant::now();
    assert_eq!(lab.act(Action::Emergency), AckResult::Ok);
    lab.wait_for_state("DEFAULT", 3.0);
    let dt = t.elapsed();
    eprintln!(
        "{} emergency: command to motors cut in {:.1} ms (truth stream at 100 Hz)",
        lab.label,
        dt.as_secs_f64() * 1000.0
    );
    // Measured about 20 ms on an idle machine; < 150 ms is checked on the virtual clock
    // (2 ms onboard, 13 ms over Wi-Fi). Here: the motors are cut, promptly.
    assert!(dt < Duration::from_secs(2), "{dt:?}");
    lab.stop();
}

pub fn navdata_and_battery_failsafes(start: &dyn Fn(SimParams, &str) -> Lab) {
    let mut lab = start(
        SimParams {
            battery_percent: 80.0,
            battery_life_s: 90.0,
            ..SimParams::default()
        },
        "[failsafe]\nbattery_land_percent = 55",
    );
    lab.takeoff("hover", [0.0, 0.0, 1.0]);
    // The scenario: 1 s of hover before the navdata is cut.
    std::thread::sleep(Duration::from_secs(1));
    lab.navdata_on.store(false, Ordering::Relaxed);
    lab.wait_for_failsafe(link::Failsafe::NavdataStaleRerequest, 3.0);
    lab.navdata_on.store(true, Ordering::Relaxed);
    lab.wait_for_failsafe(link::Failsafe::None, 3.0);
    let state = lab.latest()["control_state"].as_str().unwrap().to_string();
    assert!(
        state == "FLYING" || state == "HOVERING",
        "still in the air under the controller: {state}"
    );
    lab.navdata_on.store(false, Ordering::Relaxed);
    lab.wait_for_state("TRANS_LANDING", 6.0);
    lab.wait_for_state("LANDED", 10.0);
    lab.navdata_on.store(true, Ordering::Relaxed);
    lab.wait_for_failsafe(link::Failsafe::NavdataLostLanding, 3.0);
    // Battery: 80 % drains at about 1.1 %/s in flight; below 55 % the firmware lands.
    lab.act_ok(Action::Takeoff);
    lab.wait_for_states(&["HOVERING", "FLYING"], 8.0); // up (HOVERING can last a few ms)
    lab.wait_for_failsafe(link::Failsafe::BatteryLowLanding, 45.0);
    lab.wait_for_state("LANDED", 12.0);
    let b = lab.latest()["battery_percent"].as_f64().unwrap();
    assert!((40.0..56.0).contains(&b), "{b}");
    lab.stop();
}
