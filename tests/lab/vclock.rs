//! The lab harness on the virtual clock ([`adis::vlab`]): one simulated drone, its flight
//! core (the code of `adis-fw` and `adis fly`), a localization server with one synthetic
//! ceiling camera, and the host's reliable commands, stepped by one clock. The same flights
//! as the real-time [`super::Lab`] with the strict pass rules of their figures (RMS, sample
//! and message counts, latencies): they are exact here, whatever the machine's load.
//! Nothing is bound: the addresses are names (127.0.73.x).

use adis::vlab::{LinkProfile, NetParams, VirtualLab, VirtualTime, VlabConfig, VlabDrone};
use adis_sim::SimParams;
use navdata::link::{self, AckResult, Action, Message, Telemetry};
use std::net::SocketAddr;

/// The harness's Wi-Fi profile ([`super::Wifi`]) as a virtual network segment.
pub fn profile(w: super::Wifi) -> LinkProfile {
    LinkProfile {
        delay_us: (w.delay_ms * 1000.0) as u64,
        jitter_us: (w.jitter_ms * 1000.0) as u64,
        loss: w.loss,
    }
}

/// What the server sees and who listens, besides the drone.
#[derive(Debug, Clone)]
pub struct Scene {
    /// Synthetic ceiling cameras: floor point and height, m (looking straight down, 640x480).
    pub cameras: Vec<([f64; 2], f64)>,
    /// Their focal length, px.
    pub focal_px: f64,
    /// The server takes the drone's telemetry (its altitude) on 127.0.73.3:5578.
    pub telemetry_listen: bool,
}

impl Scene {
    /// One camera 3 m over the origin, wide enough for the figure-8 (250 px focal length).
    pub fn one_camera() -> Scene {
        Scene {
            cameras: vec![([0.0, 0.0], 3.0)],
            focal_px: 250.0,
            telemetry_listen: false,
        }
    }
}

/// The host's subscriber port: every fix of the server ([`VLab::subscriber_fixes`]).
pub const SUBSCRIBER: &str = "127.0.73.3:5576";

/// One drone, its firmware, the cameras, the server, the host.
pub struct VLab {
    pub lab: VirtualLab,
    /// The ground truth at 100 Hz of simulated time since the start.
    pub truth: Vec<[f64; 3]>,
    /// The drone's telemetry as the host got it.
    pub telemetry: Vec<Telemetry>,
    /// Fix datagrams the host's subscriber port got (every fix of the server).
    pub subscriber_fixes: u64,
    pub label: String,
}

const SAMPLE_US: u64 = 10_000;

impl VLab {
    /// Drone 7 (marker 3) from `sim`, its firmware configured with `extra_config` lines, the
    /// firmware-to-drone link through `onboard` (loopback for `adis-fw`, Wi-Fi for `adis fly`).
    pub fn start(tag: &str, sim: SimParams, extra_config: &str, onboard: LinkProfile) -> VLab {
        Self::start_in(tag, sim, extra_config, onboard, &Scene::one_camera())
    }

    /// [`VLab::start`] with the cameras and listeners of `scene`.
    pub fn start_in(
        tag: &str,
        sim: SimParams,
        extra_config: &str,
        onboard: LinkProfile,
        scene: &Scene,
    ) -> VLab {
        Self::start_registry(
            tag,
            sim,
            extra_config,
            onboard,
            scene,
            &adis_controllers::registry(),
        )
    }

    /// [`VLab::start_in`] with the firmware's controllers from `registry` (the tests' own).
    pub fn start_registry(
        tag: &str,
        sim: SimParams,
        extra_config: &str,
        onboard: LinkProfile,
        scene: &Scene,
        registry: &drone_fw::registry::Registry,
    ) -> VLab {
        let dir = std::env::temp_dir().join(format!("adis-vclock-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("lab.key"), format!("{}\n", super::KEY_HEX)).unwrap();
        let (sim_ip, fw_ip, host) = ("127.0.73.1", "127.0.73.2", "127.0.73.3");
        let [sx, sy] = sim.start_position_world_m;
        let mut cams = String::new();
        for (i, ([x, y], h)) in scene.cameras.iter().enumerate() {
            cams.push_str(&format!(
                "\n[[camera]]\nid = {}\nsource = \"synthetic\"\nfloor_point_m = [{x:.3}, {y:.3}]\nheight_m = {h:.3}\nyaw_deg = 0.0\nfocal_px = {:.1}\nsize_px = [640, 480]\n",
                i + 1,
                scene.focal_px
            ));
        }
        let telemetry_listen = if scene.telemetry_listen {
            format!("telemetry_listen = \"{host}:5578\"\n")
        } else {
            String::new()
        };
        let lab_text = format!(
            "[server]\nkey_file = \"lab.key\"\nrate_hz = 30\nsubscribers = [\"{SUBSCRIBER}\"]\n{telemetry_listen}\n[[colour]]\nname = \"pink\"\nhue_deg = 300\nmarker_height_m = 0.0\n{cams}\n\
             [[marker]]\nid = 3\ncolour = \"pink\"\nstart_m = [{sx:.2}, {sy:.2}]\ntruth = \"{sim_ip}:5560\"\n\n\
             [[drone]]\nid = 7\nfixes_to = \"{fw_ip}:5570\"\nmarkers = [3]\n"
        );
        let lab_path = dir.join("lab.toml");
        std::fs::write(&lab_path, lab_text).unwrap();
        let lab = adis_localize::config::load(&lab_path).unwrap();
        let more_telemetry = if scene.telemetry_listen {
            format!(", \"{host}:5578\"")
        } else {
            String::new()
        };
        let fw_text = format!(
            "drone_id = 7\nmarker_ids = [3]\n{extra_config}\n[drone]\naddress = \"{sim_ip}\"\n[link]\nkey_file = \"lab.key\"\nfixes_listen = \"{fw_ip}:5570\"\ncommands_listen = \"{fw_ip}:5572\"\ntelemetry_to = [\"{host}:5571\"{more_telemetry}]\n[console]\nlisten = \"{fw_ip}:2323\"\n"
        );
        let fw = drone_fw::runtime::config::parse(&fw_text, &dir).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        let sa = |ip: &str, port: u16| SocketAddr::new(ip.parse().unwrap(), port);
        let cfg = VlabConfig {
            lab,
            drones: vec![VlabDrone {
                sim,
                sim_ip: sim_ip.parse().unwrap(),
                fw,
                boot_at_us: 0,
            }],
            net: NetParams {
                onboard,
                ..NetParams::default()
            },
            server_start_us: 0,
            server_addr: sa(host, 5579),
            host_commands_addr: sa(host, 5573),
            host_listen: vec![sa(host, 5571), SUBSCRIBER.parse().unwrap()],
            host_sender_id: 0x8100,
            policy: navdata::reliable::RetryPolicy::default(),
        };
        VLab {
            lab: VirtualLab::new(cfg, registry).unwrap(),
            truth: Vec::new(),
            telemetry: Vec::new(),
            subscriber_fixes: 0,
            label: format!("virtual {tag}"),
        }
    }

    /// Runs `secs` of virtual time: the truth sampled at 100 Hz, the telemetry collected.
    pub fn run(&mut self, secs: f64) {
        let end = self.lab.now().plus_us((secs * 1e6) as u64);
        while self.lab.now() < end {
            let next =
                VirtualTime::from_us((self.lab.now().as_us() / SAMPLE_US + 1) * SAMPLE_US).min(end);
            self.lab.run_until(next).unwrap();
            if next.as_us() % SAMPLE_US == 0 {
                self.truth.push(self.lab.truth(0).unwrap().position_world_m);
            }
            for r in self.lab.take_inbox() {
                match r.message {
                    Message::PositionFix(_) if r.to.port() == 5576 => self.subscriber_fixes += 1,
                    Message::Telemetry(t) => self.telemetry.push(t),
                    _ => {}
                }
            }
        }
    }

    /// The simulated drone's control state now (as the harness's truth stream names it).
    pub fn state(&self) -> &'static str {
        self.lab.truth(0).unwrap().control_state
    }

    /// Sends `a` as `adis command` does and waits for the answer (6 s at most).
    pub fn act(&mut self, a: Action) -> AckResult {
        self.lab
            .command_wait(7, a.clone(), 6_000_000)
            .unwrap()
            .unwrap_or_else(|| panic!("{a:?}: no acknowledgement"))
    }

    /// Sends `a` and waits for its outcome (6 s at most): the answer and the datagrams sent.
    pub fn act_outcome(&mut self, a: Action) -> adis::vlab::CommandOutcome {
        let id = self.lab.command(7, a.clone()).unwrap();
        let until = self.lab.now().plus_us(6_000_000);
        loop {
            if let Some(o) = self.lab.take_outcomes().into_iter().find(|o| o.id == id) {
                return o;
            }
            assert!(self.lab.now() < until, "{a:?}: no outcome");
            self.run(0.001);
        }
    }

    /// [`VLab::act`], retrying a `Busy` answer (the navdata handshake) for 5 s.
    pub fn act_ok(&mut self, a: Action) {
        let mut r = self.act(a.clone());
        let until = self.lab.now().plus_us(5_000_000);
        while r == AckResult::Rejected(link::RejectReason::Busy) && self.lab.now() < until {
            self.run(0.2);
            r = self.act(a.clone());
        }
        assert_eq!(r, AckResult::Ok, "{a:?}");
    }

    /// Runs until the drone's control state is `state`; the virtual seconds it took.
    pub fn wait_for_state(&mut self, state: &str, secs: f64) -> f64 {
        let t0 = self.lab.now();
        let end = t0.plus_us((secs * 1e6) as u64);
        while self.state() != state {
            assert!(
                self.lab.now() < end,
                "not {state} after {secs} s: {}",
                self.state()
            );
            self.run(0.001);
        }
        (self.lab.now().as_us() - t0.as_us()) as f64 * 1e-6
    }

    /// Runs until the last telemetry reports `f`; the virtual seconds it took.
    pub fn wait_for_failsafe(&mut self, f: link::Failsafe, secs: f64) -> f64 {
        let t0 = self.lab.now();
        let end = t0.plus_us((secs * 1e6) as u64);
        while self.telemetry.last().map(|t| t.failsafe) != Some(f) {
            assert!(
                self.lab.now() < end,
                "telemetry never reported {f:?}: last {:?}",
                self.telemetry.last().map(|t| t.failsafe)
            );
            self.run(0.001);
        }
        (self.lab.now().as_us() - t0.as_us()) as f64 * 1e-6
    }

    /// Runs until the firmware's telemetry reports `phase` (its own view of the drone, from
    /// navdata, trails the simulator's state by a navdata period).
    pub fn wait_for_phase(&mut self, phase: link::FlightPhase, secs: f64) {
        let end = self.lab.now().plus_us((secs * 1e6) as u64);
        while self.telemetry.last().map(|t| t.phase) != Some(phase) {
            assert!(
                self.lab.now() < end,
                "the firmware never reported {phase:?}"
            );
            self.run(0.001);
        }
    }

    /// Set-point, controller, take-off, then the drone hovering (8 s at most).
    pub fn takeoff(&mut self, controller: &str, setpoint: [f32; 3]) {
        self.run(0.3);
        self.act_ok(Action::SetSetpoint {
            position_world_m: setpoint,
            yaw_rad: 0.0,
        });
        self.act_ok(Action::StartController {
            name: controller.try_into().unwrap(),
        });
        self.act_ok(Action::Takeoff);
        self.wait_for_state("HOVERING", 8.0);
    }

    /// The truth over the next `secs` (100 Hz samples).
    pub fn record(&mut self, secs: f64) -> Vec<[f64; 3]> {
        let start = self.truth.len();
        self.run(secs);
        self.truth.get(start..).unwrap_or(&[]).to_vec()
    }
}

/// The pass rules of the flights, on the virtual clock: the figures the real-time
/// scenarios ([`super::scenarios`]) asserted before they ran on a shared machine's clock.
/// Each takes the firmware-to-drone segment: loopback (`adis-fw`) or Wi-Fi (`adis fly`).
pub mod rules {
    use super::super::{rms, Wifi};
    use super::{profile, VLab};
    use adis_sim::SimParams;
    use navdata::link::{self, AckResult, Action};

    fn start(tag: &str, sim: SimParams, extra: &str, wifi: Wifi) -> VLab {
        VLab::start(tag, sim, extra, profile(wifi))
    }

    /// Hover: settle 6 s, then 60 s measured: RMS under 10 cm, every 100 Hz truth sample,
    /// 10 Hz telemetry with the controller's debug values, the 30 Hz loop period.
    pub fn hover(tag: &str, wifi: Wifi) {
        hover_in(
            tag,
            wifi,
            SimParams {
                start_position_world_m: [0.4, 0.3],
                ..SimParams::default()
            },
        );
    }

    /// [`hover`] with the simulator's parameters `sim` (wind, noise).
    pub fn hover_in(tag: &str, wifi: Wifi, sim: SimParams) {
        let mut lab = start(tag, sim, "", wifi);
        lab.takeoff("hover", [0.0, 0.0, 1.0]);
        lab.run(6.0);
        let tel_before = lab.telemetry.len();
        let samples = lab.record(60.0);
        let e = rms(&samples, [0.0, 0.0, 1.0]);
        eprintln!(
            "{} hover: RMS {e:.4} m over {} samples (60 s)",
            lab.label,
            samples.len()
        );
        assert_eq!(samples.len(), 6000, "truth at 100 Hz");
        assert!(e < 0.10, "RMS {e}");
        // 10 Hz telemetry; over Wi-Fi 5 % of it is lost.
        let tel = lab.telemetry.len() - tel_before;
        let floor = if wifi.loss > 0.0 { 540 } else { 599 };
        assert!(
            (floor..=601).contains(&tel),
            "telemetry at 10 Hz: {tel} in 60 s"
        );
        let last = lab.telemetry.last().unwrap().clone();
        assert_eq!(last.drone_id, 7);
        assert_eq!(last.controller.as_str(), "hover");
        assert_eq!(last.failsafe, link::Failsafe::None);
        assert!(
            last.debug.iter().any(|d| d.name == "err_x"),
            "controller debug values reach the host"
        );
        // The deadline loop on a clock nobody else uses: the period is the tick, to the us.
        assert!(
            (33_000..=33_700).contains(&last.loop_period_us_p50),
            "{}",
            last.loop_period_us_p50
        );
        lab.act_ok(Action::Land);
        lab.wait_for_state("LANDED", 8.0);
    }

    /// The PID controller started at boot: 10 s to reach the set-point, then 20 s measured:
    /// RMS under 10 cm, the yaw set-point within 0.1 rad.
    pub fn pid(tag: &str, wifi: Wifi) {
        let mut lab = start(
            tag,
            SimParams {
                start_position_world_m: [-0.5, 0.5],
                ..SimParams::default()
            },
            "controller = \"pid\"",
            wifi,
        );
        lab.run(0.3);
        lab.act_ok(Action::SetSetpoint {
            position_world_m: [0.5, -0.2, 1.2],
            yaw_rad: 0.5,
        });
        lab.act_ok(Action::Takeoff);
        lab.wait_for_state("HOVERING", 8.0);
        lab.run(10.0);
        let samples = lab.record(20.0);
        let e = rms(&samples, [0.5, -0.2, 1.2]);
        eprintln!("{} pid: RMS {e:.4} m", lab.label);
        assert_eq!(samples.len(), 2000);
        assert!(e < 0.10, "RMS {e}");
        let yaw = lab.lab.truth(0).unwrap().yaw_rad;
        assert!((yaw - 0.5).abs() < 0.1, "yaw set-point: {yaw}");
    }

    /// The figure-8: 3 s into the figure, then 24 s (two laps): at most 5 % of the samples
    /// beyond 15 cm of the curve.
    pub fn figure8(tag: &str, wifi: Wifi) {
        let mut lab = start(tag, SimParams::default(), "", wifi);
        lab.takeoff("figure8", [0.0, 0.0, 1.0]);
        lab.run(3.0);
        let samples = lab.record(24.0);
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
        assert_eq!(samples.len(), 2400);
        assert!(frac <= 0.05, "{frac}");
    }

    /// The waypoint mission: near each of its first four points (15 cm), then landed.
    pub fn waypoints(tag: &str, wifi: Wifi) {
        let mut lab = start(tag, SimParams::default(), "", wifi);
        lab.takeoff("waypoints", [0.0, 0.0, 1.0]);
        lab.wait_for_state("LANDED", 50.0);
        for off in &adis_controllers::Waypoints::OFFSETS[..4] {
            let near = lab.truth.iter().any(|p| {
                ((p[0] as f32 - off[0]).powi(2) + (p[1] as f32 - off[1]).powi(2)).sqrt() < 0.15
            });
            assert!(near, "never near {off:?}");
        }
    }

    /// Fixes stop: hover after 500 ms, land after 2 s (telemetry says so within its 100 ms);
    /// then an emergency cuts the motors within 150 ms of the command.
    pub fn failsafes_and_emergency(tag: &str, wifi: Wifi) {
        let mut lab = start(tag, SimParams::default(), "", wifi);
        lab.takeoff("hover", [0.0, 0.0, 1.0]);
        lab.run(2.0);
        let fixes = lab.lab.fixes_addr(0).unwrap();
        lab.lab.cut(fixes, true);
        let t = lab.wait_for_failsafe(link::Failsafe::FixStaleHover, 1.5);
        // 500 ms after the last fix, which was taken up to a cycle (33 ms) before the cut and
        // may be dated by its capture or by its arrival (the firmware's choice).
        assert!((0.45..0.7).contains(&t), "stale-fix hover after {t} s");
        lab.wait_for_state("HOVERING", 0.5);
        lab.wait_for_state("TRANS_LANDING", 3.0);
        lab.wait_for_failsafe(link::Failsafe::FixLostLanding, 0.5);
        lab.wait_for_state("LANDED", 6.0);
        lab.wait_for_phase(link::FlightPhase::Landed, 1.0);
        lab.lab.cut(fixes, false);
        lab.act_ok(Action::Takeoff);
        lab.wait_for_state("HOVERING", 8.0);
        let t0 = lab.lab.now();
        assert_eq!(lab.act(Action::Emergency), AckResult::Ok);
        lab.wait_for_state("DEFAULT", 1.0);
        let dt_ms = (lab.lab.now().as_us() - t0.as_us()) as f64 / 1000.0;
        eprintln!(
            "{} emergency: command to motors cut in {dt_ms:.1} ms",
            lab.label
        );
        // The command's trip (and its ack's), then the next poll: the emergency goes out at
        // once. Wi-Fi: 10-20 ms each way, an emergency sent 3 times at once.
        assert!(dt_ms < 150.0, "{dt_ms} ms");
    }

    /// Navdata cut 0.6 s: re-requested, then back; cut for good: landed; battery below the
    /// threshold: landed at 40-56 %.
    pub fn navdata_and_battery_failsafes(tag: &str, wifi: Wifi) {
        let mut lab = start(
            tag,
            SimParams {
                battery_percent: 80.0,
                battery_life_s: 90.0,
                ..SimParams::default()
            },
            "[failsafe]\nbattery_land_percent = 55",
            wifi,
        );
        lab.takeoff("hover", [0.0, 0.0, 1.0]);
        lab.run(1.0);
        let nav = lab.lab.navdata_addrs(0).unwrap();
        let cut = |lab: &mut VLab, c: bool| nav.iter().for_each(|a| lab.lab.cut(*a, c));
        cut(&mut lab, true);
        lab.wait_for_failsafe(link::Failsafe::NavdataStaleRerequest, 1.0);
        cut(&mut lab, false);
        lab.wait_for_failsafe(link::Failsafe::None, 1.0);
        let state = lab.state();
        assert!(
            state == "FLYING" || state == "HOVERING",
            "still in the air under the controller: {state}"
        );
        cut(&mut lab, true);
        lab.wait_for_state("TRANS_LANDING", 3.5);
        lab.wait_for_state("LANDED", 6.0);
        cut(&mut lab, false);
        lab.wait_for_failsafe(link::Failsafe::NavdataLostLanding, 1.0);
        lab.wait_for_phase(link::FlightPhase::Landed, 1.0);
        lab.act_ok(Action::Takeoff);
        lab.wait_for_state("HOVERING", 8.0);
        lab.wait_for_failsafe(link::Failsafe::BatteryLowLanding, 30.0);
        lab.wait_for_state("LANDED", 8.0);
        let b = lab.lab.truth(0).unwrap().battery_percent;
        assert!((40.0..56.0).contains(&b), "{b}");
    }
    fn hover_start(at: [f64; 2]) -> SimParams {
        SimParams {
            start_position_world_m: at,
            ..SimParams::default()
        }
    }

    /// The server's fixes through 20 % loss on their way to the drone (it/localize_sil.rs's
    /// flight): 5 s to settle, 20 s measured: hover within 10 cm, the server sending 30 fixes
    /// a second to the drone and to a subscriber, 21-27 a second reaching the drone, one
    /// track, no failsafe.
    pub fn localize_hover_through_loss(tag: &str) {
        localize_hover_through(tag, 0.2);
    }

    /// [`localize_hover_through_loss`] with `loss` on the way to the drone (its rules are
    /// those of 20 %).
    pub fn localize_hover_through(tag: &str, loss: f64) {
        let scene = super::Scene {
            cameras: vec![([0.5, -0.5], 3.0)],
            focal_px: 500.0,
            telemetry_listen: false,
        };
        let mut lab = VLab::start_in(
            tag,
            hover_start([0.0, 0.0]),
            "",
            profile(Wifi::NONE),
            &scene,
        );
        let fixes = lab.lab.fixes_addr(0).unwrap();
        lab.lab.set_loss(fixes, Some(loss));
        lab.takeoff("hover", [0.0, 0.0, 1.0]);
        lab.run(5.0);
        let datagrams = |lab: &VLab| lab.lab.server_stats().unwrap().datagrams;
        let used = |lab: &VLab| lab.lab.core(0).unwrap().counters().fixes;
        let (d0, u0, s0, tel0) = (
            datagrams(&lab),
            used(&lab),
            lab.subscriber_fixes,
            lab.telemetry.len(),
        );
        let samples = lab.record(20.0);
        let e = rms(&samples, [0.0, 0.0, 1.0]);
        // Each cycle: one datagram to the drone, one to the subscriber.
        let sent_rate = (datagrams(&lab) - d0) as f64 / 2.0 / 20.0;
        let drone_rate = (used(&lab) - u0) as f64 / 20.0;
        let sub_rate = (lab.subscriber_fixes - s0) as f64 / 20.0;
        let stats = lab.lab.server_stats().unwrap().clone();
        eprintln!(
            "{}: to the drone {sent_rate:.2}/s sent, {drone_rate:.2}/s through the 20 % loss; subscriber {sub_rate:.2}/s; hover RMS {e:.4} m over 20 s",
            lab.label
        );
        assert!(e < 0.10, "hover RMS {e}");
        assert!(
            (29.9..=30.1).contains(&sent_rate),
            "server to drone {sent_rate}/s"
        );
        assert!(
            (21.0..=27.0).contains(&drone_rate),
            "through the loss {drone_rate}/s"
        );
        assert!((29.9..=30.1).contains(&sub_rate), "subscriber {sub_rate}/s");
        assert!(stats.births == 1 && stats.deaths == 0, "{stats:?}");
        assert!(
            lab.telemetry[tel0..]
                .iter()
                .all(|t| t.failsafe == link::Failsafe::None),
            "a failsafe fired"
        );
    }

    /// From one camera's view to the next (2.4 m apart, 3 m up), the server correcting the
    /// parallax with the drone's telemetry (it/localize_sil.rs's crossing): 4 s of hover,
    /// the set-point under the next camera, 10 s to cross, 5 s measured: within 10 cm, one
    /// track, no fix older than 150 ms, no failsafe.
    pub fn localize_camera_to_camera(tag: &str) {
        let scene = super::Scene {
            cameras: vec![([0.0, 0.0], 3.0), ([2.4, 0.0], 3.0)],
            focal_px: 500.0,
            telemetry_listen: true,
        };
        let mut lab = VLab::start_in(
            tag,
            hover_start([0.0, 0.0]),
            "",
            profile(Wifi::NONE),
            &scene,
        );
        lab.takeoff("hover", [0.0, 0.0, 1.0]);
        lab.run(4.0);
        let from = lab.telemetry.len();
        lab.act_ok(Action::SetSetpoint {
            position_world_m: [2.4, 0.0, 1.0],
            yaw_rad: 0.0,
        });
        lab.run(10.0);
        let samples = lab.record(5.0);
        let e = rms(&samples, [2.4, 0.0, 1.0]);
        let tel = lab.telemetry[from..].to_vec();
        let stats = lab.lab.server_stats().unwrap().clone();
        let worst_age = tel
            .iter()
            .map(|t| t.fix_age_ms)
            .filter(|a| *a != u32::MAX)
            .max()
            .unwrap_or(u32::MAX);
        let max_x = tel
            .iter()
            .map(|t| t.position_world_m[0])
            .fold(f32::MIN, f32::max);
        eprintln!(
            "{}: RMS {e:.4} m at the new set-point; worst fix age {worst_age} ms; births {} deaths {} handovers {}, {} telemetry datagrams",
            lab.label, stats.births, stats.deaths, stats.handovers, stats.telemetry
        );
        assert!(max_x > 2.2, "the drone did not cross: x up to {max_x}");
        assert!(e < 0.10, "RMS {e} m at (2.4, 0, 1)");
        assert!(
            tel.iter().all(|t| t.failsafe == link::Failsafe::None),
            "a failsafe fired"
        );
        assert!(worst_age < 150, "a fix gap of {worst_age} ms");
        assert!(stats.telemetry > 100, "{stats:?}");
        assert_eq!(
            (stats.births, stats.deaths, stats.handovers),
            (1, 0, 0),
            "one track: {stats:?}"
        );
    }

    /// `adis localize` over a landed drone for 3 s (it/localize_cli.rs and flightlog_cli.rs
    /// count its cycles and fixes): 30 cycles a second from the start, every one with the
    /// marker's fix once its track is confirmed, one track, its fixes where the drone sits.
    pub fn localize_counts(tag: &str) {
        let mut lab = VLab::start(tag, hover_start([0.0, 0.0]), "", profile(Wifi::NONE));
        // 3 s, and 10 ms for the last cycle's datagrams to arrive (no cycle before 3033 ms).
        lab.run(3.01);
        let stats = lab.lab.server_stats().unwrap().clone();
        eprintln!(
            "{}: {stats:?}; {} fixes to the subscriber",
            lab.label, lab.subscriber_fixes
        );
        // The first cycle a period after the start: 33.3 ms, ..., 3000 ms.
        assert_eq!(stats.cycles, 90, "{stats:?}");
        assert_eq!(stats.late_cycles, 0);
        assert!((29.9..=30.1).contains(&stats.rate_hz), "{stats:?}");
        // The track is confirmed within its first cycles; from then on every cycle's fix.
        assert!(
            (85..=90).contains(&lab.subscriber_fixes),
            "{}",
            lab.subscriber_fixes
        );
        assert_eq!(stats.datagrams, 2 * lab.subscriber_fixes, "{stats:?}");
        assert_eq!((stats.births, stats.deaths), (1, 0), "{stats:?}");
        let used = lab.lab.core(0).unwrap().counters().fixes;
        assert_eq!(used, lab.subscriber_fixes, "every fix reached the firmware");
    }
    /// Reliable commands through 30 % loss each way (it/sil.rs's command test): 20 set-points
    /// each acknowledged and applied exactly once, some of them retried; 6 emergencies on the
    /// ground, each toggling the drone's emergency state once (a copy applied twice would
    /// toggle it back), each at the drone within 150 ms.
    pub fn commands_through_loss(tag: &str) {
        let mut lab = start(tag, SimParams::default(), "", Wifi::NONE);
        lab.run(1.0);
        let to_drone = "127.0.73.2:5572".parse().unwrap();
        let to_host = "127.0.73.3:5573".parse().unwrap();
        lab.lab.set_loss(to_drone, Some(0.3));
        lab.lab.set_loss(to_host, Some(0.3));
        let mut retried = 0;
        for i in 0..20 {
            let o = lab.act_outcome(Action::SetSetpoint {
                position_world_m: [0.1 * i as f32, -0.05 * i as f32, 1.0 + 0.01 * i as f32],
                yaw_rad: 0.0,
            });
            assert_eq!(o.result, Some(AckResult::Ok), "{o:?}");
            retried += usize::from(o.attempts > 1);
        }
        assert_eq!(
            lab.lab.applied_commands(0),
            20,
            "each command applied exactly once"
        );
        assert!(retried > 0, "the loss exercised the retries");
        let mut worst_ms = 0.0f64;
        for k in 0..6 {
            let want = if k % 2 == 0 { "DEFAULT" } else { "LANDED" };
            let id = lab.lab.command(7, Action::Emergency).unwrap();
            let at_drone_ms = lab.wait_for_state(want, 1.0) * 1000.0;
            worst_ms = worst_ms.max(at_drone_ms);
            // Its ack, through the loss too.
            let until = lab.lab.now().plus_us(2_000_000);
            let o = loop {
                if let Some(o) = lab.lab.take_outcomes().into_iter().find(|o| o.id == id) {
                    break o;
                }
                assert!(lab.lab.now() < until, "emergency {k}: no ack");
                lab.run(0.001);
            };
            assert_eq!(o.result, Some(AckResult::Ok), "{o:?}");
            // No late copy toggles it back.
            lab.run(0.3);
            assert_eq!(lab.state(), want, "emergency {k}");
        }
        eprintln!("{}: emergency over 30 % loss at the drone within {worst_ms:.1} ms (worst of 6), {retried} of 20 set-points retried", lab.label);
        assert!(worst_ms < 150.0, "{worst_ms} ms");
        assert_eq!(lab.lab.applied_commands(0), 26);
    }
}
