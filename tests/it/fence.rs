//! The flight volume and controller faults with the real firmware (docs/security.md): a
//! controller that panics in flight is caught (the drone hovers, `ControllerFault`, the
//! console says why, another controller starts); set-points outside the volume are refused
//! with `OutsideFlightVolume` on every path and the drone stays put; a controller flying at
//! the wall is held inside. On the virtual clock (the flight core with the runtime's glue),
//! with the host `adis-fw` binary, and with the ARM binary of the USB image under qemu-arm
//! (the proof that the firmware's `fw` profile unwinds and catches).
//!
//! Real-time labs bind only 127.0.94.0/24 (and ephemeral ports on 127.0.0.1).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use adis_common::io::retry_interrupted;
use adis_sim::SimParams;
use adis_tests::lab::vclock::{profile, Scene, VLab};
use adis_tests::lab::{Lab, Wifi};
use drone_fw::registry::Registry;
use navdata::link::{AckResult, Action, Failsafe, RejectReason};
use std::time::{Duration, Instant};

const OUTSIDE: AckResult = AckResult::Rejected(RejectReason::OutsideFlightVolume);

fn registry() -> Registry {
    let mut r = adis_controllers::registry();
    adis_controllers::register_testing(&mut r);
    r
}

fn vlab(tag: &str, extra: &str) -> VLab {
    VLab::start_registry(
        tag,
        SimParams::default(),
        extra,
        profile(Wifi::NONE),
        &Scene::one_camera(),
        &registry(),
    )
}

fn sp(p: [f32; 3]) -> Action {
    Action::SetSetpoint {
        position_world_m: p,
        yaw_rad: 0.0,
    }
}

fn start(name: &str) -> Action {
    Action::StartController {
        name: name.try_into().unwrap(),
    }
}

fn param(name: &str, value: f32) -> Action {
    Action::SetParam {
        name: name.try_into().unwrap(),
        value,
    }
}

#[test]
fn virtual_panicking_controller_hovers_and_another_starts() {
    let mut lab = vlab("fence-panic", "");
    lab.act_ok(param("panic_at", 90.0));
    lab.takeoff("test-panic", [0.0, 0.0, 1.0]);
    // It flies the hover law until its tick 90 (3 s), then panics.
    let after = lab.wait_for_failsafe(Failsafe::ControllerFault, 10.0);
    assert!(after > 2.0, "the fault came after {after} s");
    let core = lab.lab.core(0).unwrap();
    let fault = core.last_fault().cloned().unwrap();
    assert_eq!(
        (fault.controller, fault.during, fault.tick),
        ("test-panic", "update", 90)
    );
    assert_eq!(fault.message, "test-panic: deliberate panic at tick 90");
    assert_eq!(core.controller_name(), None);
    // The loop goes on: the drone hovers on its own loop (the simulator's HOVERING), telemetry
    // says ControllerFault with no controller, for 5 s.
    let from = lab.telemetry.len();
    let truth_from = lab.truth.len();
    lab.run(5.0);
    let tel = &lab.telemetry[from..];
    assert!(tel.len() >= 45, "{} telemetry messages in 5 s", tel.len());
    assert!(tel
        .iter()
        .all(|t| t.failsafe == Failsafe::ControllerFault && t.controller.is_empty()));
    assert!(tel.iter().all(|t| t
        .debug
        .iter()
        .any(|d| d.name == "panic_tick" && d.value == 90.0)));
    assert_eq!(lab.state(), "HOVERING");
    assert!(
        lab.truth[truth_from..].iter().all(|p| p[2] > 0.6),
        "it stayed up"
    );
    // A new controller starts and flies; the fault clears.
    lab.act_ok(start("hover"));
    lab.run(3.0);
    assert_eq!(lab.telemetry.last().unwrap().failsafe, Failsafe::None);
    assert_eq!(lab.telemetry.last().unwrap().controller.as_str(), "hover");
    assert_eq!(lab.state(), "FLYING");
    // The one that panicked can be started again (and panics again).
    lab.act_ok(start("test-panic"));
    lab.wait_for_failsafe(Failsafe::ControllerFault, 10.0);
    assert_eq!(lab.lab.core(0).unwrap().counters().controller_panics, 2);
    lab.act_ok(Action::Land);
    lab.wait_for_state("LANDED", 10.0);
}

#[test]
fn virtual_setpoints_outside_the_volume_are_refused_and_the_drone_stays_put() {
    let mut lab = vlab("fence-setpoints", "");
    lab.takeoff("hover", [0.2, -0.1, 1.0]);
    lab.run(4.0);
    let truth_from = lab.truth.len();
    for p in [
        [3e38, 0.0, 1.0],
        [f32::NAN, 0.0, 1.0],
        [0.0, 0.0, 50.0],
        [0.0, f32::INFINITY, 1.0],
        [4.01, 0.0, 1.0],
    ] {
        assert_eq!(lab.act(sp(p)), OUTSIDE, "{p:?}");
    }
    lab.run(3.0);
    assert_eq!(
        lab.telemetry.last().unwrap().setpoint_world_m,
        [0.2, -0.1, 1.0]
    );
    for p in &lab.truth[truth_from..] {
        let d = ((p[0] - 0.2).powi(2) + (p[1] + 0.1).powi(2)).sqrt();
        assert!(d < 0.15 && (p[2] - 1.0).abs() < 0.15, "moved: {p:?}");
    }
    // On the boundary (the default volume's corner, 2.5 m up): accepted.
    assert_eq!(lab.act(sp([4.0, -4.0, 2.5])), AckResult::Ok);
    assert_eq!(lab.act(sp([0.0, 0.0, 1.0])), AckResult::Ok);
    lab.act_ok(Action::Land);
}

/// A set-point on the wall of a small volume with a figure-8 around it (half of it outside):
/// the supervisor holds the drone at the edge; it never crosses.
#[test]
fn virtual_figure8_at_the_wall_stays_inside() {
    let extra = "[flight_volume]\nx_min_m = -1.0\nx_max_m = 0.3\ny_min_m = -1.0\ny_max_m = 1.0\nz_max_m = 2.0";
    let mut lab = vlab("fence-wall", extra);
    lab.takeoff("hover", [0.0, 0.0, 1.0]);
    lab.run(3.0);
    lab.act_ok(param("period_s", 8.0));
    assert_eq!(lab.act(sp([0.31, 0.0, 1.0])), OUTSIDE);
    lab.act_ok(sp([0.3, 0.0, 1.0]));
    lab.act_ok(start("figure8"));
    let from = lab.truth.len();
    lab.run(24.0);
    let max_x = lab.truth[from..]
        .iter()
        .map(|p| p[0])
        .fold(f64::MIN, f64::max);
    let holds = lab.lab.core(0).unwrap().counters().fence_holds;
    eprintln!("figure-8 at the wall x = 0.3: max x {max_x:.3} m, {holds} ticks held");
    assert!(holds > 30, "{holds}");
    assert!(max_x <= 0.3, "crossed the wall: x = {max_x:.3}");
    // It still flew the inside half of the figure.
    let min_x = lab.truth[from..]
        .iter()
        .map(|p| p[0])
        .fold(f64::MAX, f64::min);
    assert!(min_x < -0.1, "{min_x}");
    lab.act_ok(Action::Land);
}

/// The real-time flight of [`virtual_panicking_controller_hovers_and_restarts`] with a
/// firmware process: `command` (with `ADIS_FW_TEST_CONTROLLERS=1`) on 127.0.94.`k`-`k+2`.
fn process_survives_a_panicking_controller(k: u8, command: &[&str]) {
    let ips = [
        format!("127.0.94.{k}"),
        format!("127.0.94.{}", k + 1),
        format!("127.0.94.{}", k + 2),
    ];
    let mut env = vec!["env", "ADIS_FW_TEST_CONTROLLERS=1"];
    env.extend_from_slice(command);
    let mut lab = Lab::start_on(
        k,
        [&ips[0], &ips[1], &ips[2]],
        SimParams::default(),
        "",
        &env,
    );
    lab.wait_for_link(60.0);
    // It panics once it holds its set-point 1 m up (not at a fixed tick: on a loaded machine
    // the climb can take longer than the 2 s of tick 60, and the hover would then be low).
    lab.act_ok(param("panic_at", 1e9));
    lab.takeoff("test-panic", [0.0, 0.0, 1.0]);
    let t = Instant::now();
    while lab.latest()["position_world_m"][2].as_f64().unwrap_or(0.0) < 0.8 {
        assert!(
            t.elapsed() < Duration::from_secs(20),
            "{}: no climb",
            lab.label
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    lab.act_ok(param("panic_at", 0.0));
    lab.wait_for_failsafe(Failsafe::ControllerFault, 20.0);
    // The firmware lives and says why.
    assert!(
        lab.fw.try_wait().unwrap().is_none(),
        "{}: exited",
        lab.label
    );
    let status = lab.console("status");
    assert!(
        status.contains("failsafe ControllerFault")
            && status.contains("last fault: controller test-panic panicked in update at tick ")
            && status.contains("test-panic: deliberate panic at tick "),
        "{status}"
    );
    // Hovering, not falling, for 3 s.
    std::thread::sleep(Duration::from_secs(3));
    let z = lab.latest()["position_world_m"][2].as_f64().unwrap();
    assert!(
        z > 0.6,
        "{}: z = {z}: {}\n{}",
        lab.label,
        lab.latest(),
        lab.diagnostics()
    );
    assert_eq!(lab.latest()["control_state"], "HOVERING");
    // Set-points outside, on the console and on the link: refused with the reason.
    let out =
        lab.console("goto 3e38 0 1\r\ngoto 0 0 50\r\ngoto nan 0 1\r\ngoto 4 -4 2.5\r\ngoto 0 0 1");
    assert_eq!(
        out.matches("refused: OutsideFlightVolume").count(),
        2,
        "{out}"
    );
    assert!(out.contains("\"nan\" is not a finite number"), "{out}");
    assert_eq!(out.matches("adis> ok\r\n").count(), 2, "{out}");
    assert_eq!(lab.act(sp([9.0, 0.0, 1.0])), OUTSIDE);
    assert_eq!(lab.act(sp([f32::NAN, 0.0, 1.0])), OUTSIDE);
    // Another controller flies it again.
    lab.act_ok(start("hover"));
    let t = Instant::now();
    while lab.telemetry.lock().unwrap().last().map(|t| t.failsafe) != Some(Failsafe::None) {
        assert!(
            t.elapsed() < Duration::from_secs(10),
            "the fault did not clear"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    lab.wait_for_state("FLYING", 5.0);
    lab.act_ok(Action::Land);
    lab.wait_for_state("LANDED", 10.0);
    let label = lab.label.clone();
    let log = lab.stop();
    assert!(log.contains("deliberate panic at tick "), "{log}");
    for l in log.lines().filter(|l| l.contains("panic")) {
        eprintln!("{label}: {l}");
    }
}

#[test]
fn host_binary_survives_a_panicking_controller() {
    process_survives_a_panicking_controller(1, &[adis_tests::lab::adis_fw()]);
}

/// The same with the static ARM binary taken out of the USB image (chroot-image/build.sh),
/// under `qemu-arm -r 2.6.32`: its `fw` profile unwinds, so the core catches the panic.
#[test]
fn arm_binary_survives_a_panicking_controller_under_qemu() {
    let img = adis_tests::common::usb_image();
    let qemu = std::process::Command::new("qemu-arm")
        .arg("-version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !(img.is_file() && qemu) {
        assert!(
            std::env::var("ADIS_REQUIRE_EXTERNAL").as_deref() != Ok("1"),
            "qemu-arm or chroot-image/out/adis-usb-1.img missing (run chroot-image/build.sh)"
        );
        eprintln!("SKIPPED: qemu-arm or chroot-image/out/adis-usb-1.img missing");
        return;
    }
    let dir = std::env::temp_dir().join(format!("adis-fence-arm-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bin = dir.join("adis-fw");
    let out = std::process::Command::new("debugfs")
        .args(["-R", &format!("dump /bin/adis-fw {}", bin.display())])
        .arg(adis_tests::common::usb_image_fs(&img))
        .output()
        .unwrap();
    assert!(bin.is_file(), "{}", String::from_utf8_lossy(&out.stderr));
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&bin, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    let bin = bin.to_str().unwrap().to_string();
    process_survives_a_panicking_controller(11, &["qemu-arm", "-r", "2.6.32", &bin]);
    // The soft-float build (build.sh --soft-float) unwinds too, when it is there.
    let soft = img.with_file_name("soft-float").join("adis-fw");
    if soft.is_file() {
        let soft = soft.to_str().unwrap().to_string();
        process_survives_a_panicking_controller(21, &["qemu-arm", "-r", "2.6.32", &soft]);
    }
}

/// A UDP socket on 127.0.94.`k` standing for a drone's command port: what reached it.
fn listening_drone(k: u8) -> (std::net::UdpSocket, std::net::SocketAddr) {
    let s = std::net::UdpSocket::bind(format!("127.0.94.{k}:0")).unwrap();
    s.set_read_timeout(Some(Duration::from_millis(300)))
        .unwrap();
    let a = s.local_addr().unwrap();
    (s, a)
}

/// Whether nothing but link `Hello`s (kind 6: a commander asking for a session, which the
/// dashboard does for every drone as it starts) reached `s` within its read timeout.
fn nothing_arrived(s: &std::net::UdpSocket) -> bool {
    let mut b = [0u8; 2048];
    // The Hellos keep coming (nobody answers them here): look for 600 ms.
    let t0 = std::time::Instant::now();
    while t0.elapsed() < Duration::from_millis(600) {
        if let Ok((n, _)) = retry_interrupted(|| s.recv_from(&mut b)) {
            if b[..n].get(5) != Some(&6) {
                return false;
            }
        }
    }
    true
}

/// `adis command --lab` refuses a set-point outside the lab file's `[flight_volume]` before
/// sending it (the drone's words, exit 1); NaN fails the grammar first.
#[test]
fn adis_command_with_the_lab_refuses_outside_setpoints_without_sending() {
    let dir = std::env::temp_dir().join(format!("adis-fence-cmd-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("lab.key"),
        format!("{}\n", adis_tests::lab::KEY_HEX),
    )
    .unwrap();
    std::fs::write(
        dir.join("lab.toml"),
        "[server]\nkey_file = \"lab.key\"\n\n[[colour]]\nname = \"pink\"\n\n[[camera]]\nid = 1\nsource = \"synthetic\"\nfloor_point_m = [0.0, 0.0]\nheight_m = 3.0\n\n[[marker]]\nid = 1\ncolour = \"pink\"\ntruth = \"127.0.94.41:5560\"\n\n[flight_volume]\nx_min_m = -1.0\nx_max_m = 2.0\ny_min_m = -1.5\ny_max_m = 1.5\nz_max_m = 2.0\n",
    )
    .unwrap();
    let (drone, addr) = listening_drone(41);
    let run = |words: &[&str]| {
        let out = std::process::Command::new(adis_tests::common::adis_bin())
            .args(["command", "--drone", &addr.to_string(), "--key"])
            .arg(dir.join("lab.key"))
            .arg("--lab")
            .arg(dir.join("lab.toml"))
            .args(["--timeout", "0.5"])
            .args(words)
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stdout).into_owned()
                + &String::from_utf8_lossy(&out.stderr),
        )
    };
    for (words, want) in [
        (&["setpoint", "3e38", "0", "1"][..], "setpoint 3e38 0 1: refused: OutsideFlightVolume (by the lab's flight volume x -1..2 m, y -1.5..1.5 m, z 0..2 m; not sent)"),
        (&["setpoint", "0", "0", "50"][..], "refused: OutsideFlightVolume"),
        (&["goto", "2.01", "0", "1"][..], "refused: OutsideFlightVolume"),
    ] {
        let (code, text) = run(words);
        assert_eq!(code, Some(1), "{words:?}: {text}");
        assert!(text.contains(want), "{words:?}: {text}");
    }
    let (code, text) = run(&["setpoint", "nan", "0", "1"]);
    assert!(
        code != Some(0) && text.contains("not a finite number"),
        "{text}"
    );
    assert!(nothing_arrived(&drone), "a refused set-point was sent");
    // On the boundary it goes out (no drone answers here: exit 3; what went out is the Hello
    // that asks this address for a link session, the command's first step).
    let (code, text) = run(&["setpoint", "2", "1.5", "2"]);
    assert_eq!(code, Some(3), "{text}");
    let mut b = [0u8; 2048];
    assert!(
        retry_interrupted(|| drone.recv_from(&mut b)).is_ok_and(|(n, _)| b[..n].get(5) == Some(&6)),
        "the boundary set-point was not sent"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The dashboard refuses a set-point outside the lab's volume itself: 200 with
/// `refused: OutsideFlightVolume`, 0 datagrams, nothing at the drone; the layout shows it.
#[test]
fn the_dashboard_refuses_outside_setpoints_without_sending() {
    use adis::viz::{self, DroneEntry, Layout, VizConfig};
    use std::io::{Read, Write};
    let (drone, addr) = listening_drone(42);
    let free = || {
        std::net::UdpSocket::bind("127.0.94.42:0")
            .unwrap()
            .local_addr()
            .unwrap()
    };
    let cfg = VizConfig {
        http: "127.0.94.42:0".parse().unwrap(),
        fixes_listen: free(),
        telemetry_listen: free(),
        key: navdata::link::LinkKey::from_hex(adis_tests::lab::KEY_HEX).unwrap(),
        sender_id: viz::DEFAULT_SENDER_ID,
        layout: Layout {
            cameras: vec![],
            zones: vec![],
            drones: vec![DroneEntry {
                id: 1,
                markers: vec![1],
                commands_to: addr,
            }],
            title: "fence".into(),
            flight_volume: Some(adis_common::volume::FlightVolume::default().into()),
        },
        policy: navdata::reliable::RetryPolicy {
            deadline_us: 500_000,
            ..Default::default()
        },
        tap: adis_flightlog::Tap::none(),
        allowed_hosts: vec![],
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    let (stop, rx) = tokio::sync::watch::channel(false);
    let v = rt.block_on(viz::bind(cfg)).unwrap();
    let http = v.http_addr().unwrap();
    rt.spawn(v.run(rx));
    let request = |req: String| {
        let mut s = std::net::TcpStream::connect(http).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        s.write_all(req.as_bytes()).unwrap();
        let _ = s.shutdown(std::net::Shutdown::Write);
        let mut out = String::new();
        let _ = s.read_to_string(&mut out);
        out
    };
    let post = |words: &str| {
        let body = format!("{{\"drone\": 1, \"command\": \"{words}\"}}");
        request(format!(
            "POST /api/command HTTP/1.1\r\nHost: {http}\r\nOrigin: http://{http}\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
            body.len()
        ))
    };
    for words in ["setpoint 3e38 0 1", "setpoint 0 0 50", "goto 4.5 0 1 0"] {
        let out = post(words);
        assert!(
            out.starts_with("HTTP/1.1 200")
                && out.contains("\"result\":\"refused: OutsideFlightVolume\"")
                && out.contains("\"attempts\":0"),
            "{words}: {out}"
        );
    }
    assert!(post("setpoint nan 0 1").starts_with("HTTP/1.1 400"));
    assert!(nothing_arrived(&drone), "a refused set-point was sent");
    let layout = request(format!("GET /api/layout HTTP/1.1\r\nHost: {http}\r\n\r\n"));
    assert!(
        layout.contains("\"flight_volume\":{\"x_min_m\":-4.0"),
        "{layout}"
    );
    // Inside: sent (the fake drone does not answer).
    let body = "{\"drone\": 1, \"command\": \"setpoint 1 1 1\"}";
    let req = format!(
        "POST /api/command HTTP/1.1\r\nHost: {http}\r\nOrigin: http://{http}\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    let _ = std::thread::spawn(move || {
        let mut s = std::net::TcpStream::connect(http).unwrap();
        s.write_all(req.as_bytes()).unwrap();
        let mut out = String::new();
        let _ = s.read_to_string(&mut out);
    });
    let mut b = [0u8; 2048];
    drone
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    assert!(
        retry_interrupted(|| drone.recv_from(&mut b)).is_ok(),
        "an inside set-point was not sent"
    );
    let _ = stop.send(true);
}
