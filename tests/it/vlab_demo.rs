//! `adis demo` on the virtual clock (`adis::demo::run_virtual`, `adis demo --virtual-clock`):
//! the demo's lab, drones, goals and summary, with the simulator, the synthetic cameras, the
//! server and the flight cores stepped by one clock. The flight goals and the figures of a
//! working lab, exact here whatever the machine's load (the real-time demo, demo_cli.rs,
//! checks the processes and the sockets): every goal met, 30 Hz fixes with centimetre
//! errors, the server's 30 Hz cycles with none late, its fix and datagram counts; two runs
//! print the same summary and exchange the same bytes; a lossy, jittery network still meets
//! the goals; a network that loses everything does not.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use adis::demo::{self, VirtualOptions, VirtualReport};
use adis::vlab::{LinkProfile, NetParams};

fn run(tag: &str, duration_s: f64, network: NetParams) -> Result<VirtualReport, String> {
    let dir = std::env::temp_dir().join(format!("adis-vlab-demo-{tag}-{}", std::process::id()));
    let r = demo::run_virtual(&VirtualOptions {
        net: 92,
        duration_s,
        workdir: dir.clone(),
        status_every_s: None,
        network,
        profile: adis_sim::physics::Profile::Realistic,
    });
    let _ = std::fs::remove_dir_all(&dir);
    r.map_err(|e| format!("{e:#}"))
}

#[test]
fn virtual_demo_meets_every_flight_goal_identically_twice() {
    let a = run("a", 30.0, NetParams::default()).unwrap();
    let summary = a.report.summary();
    eprintln!("{summary}{}", a.clock_line());
    let r = &a.report;
    assert!(r.passed(), "{summary}");
    assert_eq!(r.duration_s, 30.0, "{summary}");
    for d in &r.drones {
        // 30 Hz cameras, each drone seen by one of them at least: a fix every cycle.
        assert!((29.5..=30.5).contains(&d.fix_rate_hz), "{summary}");
        assert!(d.fix_error_rms_m.unwrap() < 0.03, "{summary}");
        assert!(d.estimate_error_rms_m.unwrap() < 0.05, "{summary}");
        assert!(d.fix_age_p50_ms.unwrap() < 100, "{summary}");
        // 30 s less the take-off (about 3 s: the realistic profile's vertical speed follows
        // its set-point at 1.4 /s) and the 4 s settling: about 23 s judged, at 50 Hz.
        assert!(d.evaluated_s >= 22.5, "{} s: {summary}", d.evaluated_s);
    }
    assert!(r.drones[0].goal_figure.unwrap() <= 0.10, "{summary}");
    assert!(r.drones[1].goal_figure.unwrap() <= 0.05, "{summary}");
    let s = &r.server;
    assert!((29.9..=30.1).contains(&s.rate_hz), "{s:?}");
    assert_eq!(s.late_cycles, 0, "{s:?}");
    // One cycle every 33.3 ms from the server's start to the drones' landing; once both
    // tracks are confirmed (the first few cycles), each sends the two markers' fixes: one
    // datagram to each drone's firmware (its marker), one to each subscriber (both).
    let cycles = s.cycles as f64;
    assert!(
        (cycles - a.virtual_s * 30.0).abs() <= 2.0,
        "{s:?} over {} s",
        a.virtual_s
    );
    // Three destinations answer (the two firmwares and the monitor); the dashboard's fix port
    // has no one in the virtual lab, so it gets the server's Hellos, never a fix.
    assert_eq!(s.datagrams % 3, 0, "{s:?}");
    assert!(s.cycles - s.datagrams / 3 <= 5, "{s:?}");
    assert_eq!(3 * s.fixes, 4 * s.datagrams, "{s:?}");
    assert_eq!(s.births, 2, "{s:?}");
    assert_eq!(s.handovers, 0, "{s:?}");
    assert_eq!(a.net.lost + a.net.overflow, 0, "{:?}", a.net);
    // The same run again: the same summary, the same bytes at the same virtual times.
    let b = run("b", 30.0, NetParams::default()).unwrap();
    assert_eq!(b.report.summary(), summary);
    assert_eq!(b.digest, a.digest);
    assert_eq!(b.net, a.net);
}

#[test]
fn virtual_demo_meets_its_goals_through_a_lossy_jittery_network_and_not_without_one() {
    let lossy = NetParams {
        lab: LinkProfile {
            delay_us: 5_000,
            jitter_us: 15_000,
            loss: 0.10,
        },
        seed: 7,
        ..NetParams::default()
    };
    let r = run("lossy", 20.0, lossy).unwrap();
    let summary = r.report.summary();
    eprintln!("{summary}{}", r.clock_line());
    assert!(r.report.passed(), "{summary}");
    assert!(r.net.lost > 0, "{:?}", r.net);
    // 10 % of the fixes lost on their way to the monitor too.
    for d in &r.report.drones {
        assert!((25.0..29.5).contains(&d.fix_rate_hz), "{summary}");
    }
    // Nothing gets through: the take-off is never acknowledged, and the demo says so.
    let cut = NetParams {
        lab: LinkProfile {
            loss: 1.0,
            ..LinkProfile::IDEAL
        },
        ..NetParams::default()
    };
    let e = run("cut", 20.0, cut).unwrap_err();
    assert!(
        e.contains("no telemetry from every drone's firmware"),
        "{e}"
    );
}
