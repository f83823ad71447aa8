//! The simulator's sans-IO core against the stock firmware's documented behaviour, on a manual
//! clock (no sockets, no sleeping).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use adis_sim::{Phase, SimDrone, SimEvent, SimParams};
use navdata::at::{AtCommand, Batch, Command, CtrlMode, Pcmd, PcmdFlags, RefFlags, Sequencer};
use navdata::options::ControlState;
use navdata::Navdata;

/// What a test looks at in the last packet (owned, so the client can go on).
struct Snapshot {
    state: navdata::DroneState,
    demo: Option<navdata::options::Demo>,
    raw: Option<navdata::options::RawMeasures>,
    tags: Vec<u16>,
}

impl Snapshot {
    fn demo(&self) -> Option<&navdata::options::Demo> {
        self.demo.as_ref()
    }
    fn raw_measures(&self) -> Option<&navdata::options::RawMeasures> {
        self.raw.as_ref()
    }
}

/// Drives one simulated drone like a client at 30 Hz.
struct Client {
    sim: SimDrone,
    t_us: u64,
    seq: Sequencer,
    packets: Vec<Vec<u8>>,
}

impl Client {
    fn new(params: SimParams) -> Self {
        Client {
            sim: SimDrone::new(params),
            t_us: 0,
            seq: Sequencer::new(),
            packets: Vec::new(),
        }
    }

    fn send(&mut self, cmds: &[Command<'_>]) {
        let mut b = Batch::new();
        for c in cmds {
            b.push(&AtCommand {
                seq: self.seq.next(),
                command: *c,
            })
            .unwrap();
        }
        self.sim.on_at_datagram(self.t_us, b.as_bytes());
    }

    /// Advances to `t_us`, collecting navdata.
    fn run_to(&mut self, t_us: u64) {
        let mut out = vec![0u8; 4096];
        while self.t_us < t_us {
            self.t_us = (self.t_us + 1000).min(t_us);
            while let Some(n) = self.sim.poll_navdata(self.t_us, &mut out) {
                self.packets.push(out[..n].to_vec());
            }
        }
    }

    /// Runs `secs`, sending `cmds` every 30 ms.
    fn fly(&mut self, secs: f64, cmds: &[Command<'_>]) {
        let end = self.t_us + (secs * 1e6) as u64;
        while self.t_us < end {
            self.send(cmds);
            let t = (self.t_us + 30_000).min(end);
            self.run_to(t);
        }
    }

    fn last(&self) -> Snapshot {
        let n = Navdata::parse(self.packets.last().unwrap()).unwrap();
        Snapshot {
            state: n.state,
            demo: n.demo(),
            raw: n.raw_measures(),
            tags: n.options().map(|o| o.tag()).collect(),
        }
    }

    fn handshake(&mut self, demo: bool) {
        self.sim.on_navdata_wakeup(self.t_us);
        self.run_to(self.t_us + 100_000);
        assert!(self.last().state.navdata_bootstrap());
        self.send(&[Command::Config {
            key: "general:navdata_demo",
            value: if demo { "TRUE" } else { "FALSE" },
        }]);
        self.run_to(self.t_us + 100_000);
        assert!(self.last().state.command_ack());
        self.send(&[Command::Ctrl {
            mode: CtrlMode::ACK,
            arg: 0,
        }]);
        self.run_to(self.t_us + 100_000);
        assert!(!self.last().state.command_ack());
    }
}

const HOVER: Command<'static> = Command::Pcmd(Pcmd {
    flags: PcmdFlags::HOVER,
    roll: 0.0,
    pitch: 0.0,
    gaz: 0.0,
    yaw: 0.0,
});

fn takeoff(c: &mut Client) {
    c.fly(6.0, &[Command::Ref(RefFlags::TAKEOFF), HOVER]);
}

#[test]
fn nothing_is_sent_before_a_wakeup_and_bootstrap_until_configured() {
    let mut c = Client::new(SimParams::default());
    c.run_to(1_000_000);
    assert!(c.packets.is_empty());
    c.sim.on_navdata_wakeup(c.t_us);
    c.run_to(2_000_000);
    // 15 Hz bootstrap packets with only the checksum option.
    assert!((14..=16).contains(&c.packets.len()), "{}", c.packets.len());
    let p = c.last();
    assert!(p.state.navdata_bootstrap() && p.tags.is_empty());
    assert_eq!(c.packets[0].len(), 24);
}

#[test]
fn demo_mode_is_15_hz_with_navdata_options_and_full_mode_is_200_hz_with_everything() {
    let mut c = Client::new(SimParams::default());
    c.handshake(true);
    let n0 = c.packets.len();
    c.fly(2.0, &[Command::Comwdg]);
    let rate = (c.packets.len() - n0) as f64 / 2.0;
    assert!((14.0..=16.0).contains(&rate), "demo rate {rate}");
    let p = c.last();
    assert!(p.state.navdata_demo());
    let tags = p.tags.clone();
    assert_eq!(
        tags,
        [0, 16],
        "default navdata_options = DEMO + VISION_DETECT"
    );
    // navdata_options selects the options.
    c.send(&[Command::Config {
        key: "general:navdata_options",
        value: &((1u32 << 0) | (1 << 2) | (1 << 10)).to_string(),
    }]);
    c.fly(0.5, &[Command::Comwdg]);
    let tags = c.last().tags;
    assert_eq!(tags, [0, 2, 10]);

    let mut c = Client::new(SimParams::default());
    c.handshake(false);
    let n0 = c.packets.len();
    c.fly(1.0, &[Command::Comwdg]);
    let rate = c.packets.len() - n0;
    assert!((195..=205).contains(&rate), "full rate {rate}");
    let p = c.last();
    assert!(!p.state.navdata_demo());
    let tags = p.tags.clone();
    assert_eq!(tags, (0..=27).collect::<Vec<u16>>());
    assert_eq!(
        c.packets.last().unwrap().len(),
        1916,
        "the size of a real full packet"
    );
    // Sequence numbers increase by one, checksums verify (parse succeeded for every packet).
    for w in c.packets.windows(2) {
        let (a, b) = (
            Navdata::parse(&w[0]).unwrap(),
            Navdata::parse(&w[1]).unwrap(),
        );
        assert_eq!(b.sequence, a.sequence + 1);
    }
}

#[test]
fn takeoff_climbs_to_about_a_metre_and_hovers_then_lands() {
    let mut c = Client::new(SimParams::default());
    c.handshake(true);
    let mut states = vec![c.last().demo().unwrap().control_state()];
    let end = c.t_us + 8_000_000;
    while c.t_us < end {
        c.send(&[Command::Ref(RefFlags::TAKEOFF), HOVER]);
        c.run_to(c.t_us + 30_000);
        let d = *c.last().demo().unwrap();
        if states.last() != Some(&d.control_state()) {
            states.push(d.control_state());
        }
    }
    assert_eq!(
        states,
        [
            ControlState::Landed,
            ControlState::TransTakeoff,
            ControlState::Hovering
        ]
    );
    let p = c.last();
    assert!(p.state.flying());
    let alt = p.demo().unwrap().altitude_mm;
    assert!((900..=1100).contains(&alt), "altitude {alt} mm");
    let z = c.sim.truth().position_world_m[2];
    assert!((z - 1.0).abs() < 0.08, "{z}");
    // Progressive PCMD: FLYING; hover: HOVERING.
    c.fly(
        1.0,
        &[
            Command::Ref(RefFlags::TAKEOFF),
            Command::Pcmd(Pcmd::progressive(0.0, -0.2, 0.0, 0.0)),
        ],
    );
    assert_eq!(
        c.last().demo().unwrap().control_state(),
        ControlState::Flying
    );
    assert!(
        c.sim.truth().position_world_m[0] > 0.1,
        "pitch -0.2 flies forward: {:?}",
        c.sim.truth()
    );
    c.fly(3.0, &[Command::Ref(RefFlags::TAKEOFF), HOVER]);
    assert_eq!(
        c.last().demo().unwrap().control_state(),
        ControlState::Hovering
    );
    let v = c.sim.truth().velocity_world_m_s;
    assert!(v[0].abs() < 0.15, "hover damps the velocity: {v:?}");
    // Land.
    let mut saw_landing = false;
    let end = c.t_us + 6_000_000;
    while c.t_us < end {
        c.send(&[Command::Ref(RefFlags::LAND)]);
        c.run_to(c.t_us + 30_000);
        saw_landing |= c.last().demo().unwrap().control_state() == ControlState::TransLanding;
    }
    assert!(saw_landing);
    let p = c.last();
    assert_eq!(p.demo().unwrap().control_state(), ControlState::Landed);
    assert!(!p.state.flying());
    assert_eq!(p.demo().unwrap().altitude_mm, 0);
}

#[test]
fn pcmd_axes_follow_the_sdk_conventions() {
    // Each (roll, pitch, gaz, yaw) command moves the drone the documented way.
    type Check = fn(&adis_sim::Truth) -> bool;
    let cases: [(Pcmd, Check); 5] = [
        (Pcmd::progressive(0.3, 0.0, 0.0, 0.0), |t| {
            t.position_world_m[1] < -0.3
        }), // right
        (Pcmd::progressive(0.0, 0.3, 0.0, 0.0), |t| {
            t.position_world_m[0] < -0.3
        }), // backwards
        (Pcmd::progressive(0.0, 0.0, 0.5, 0.0), |t| {
            t.position_world_m[2] > 1.25
        }), // up
        (Pcmd::progressive(0.0, 0.0, -0.5, 0.0), |t| {
            t.position_world_m[2] < 0.6
        }), // down
        (Pcmd::progressive(0.0, 0.0, 0.0, 0.5), |t| t.yaw_rad < -0.5), // spin right
    ];
    for (p, ok) in cases {
        let mut c = Client::new(SimParams::default());
        c.handshake(true);
        takeoff(&mut c);
        c.fly(1.5, &[Command::Ref(RefFlags::TAKEOFF), Command::Pcmd(p)]);
        let t = c.sim.truth();
        assert!(ok(&t), "{p:?}: {t:?}");
    }
}

#[test]
fn at_sequence_rules() {
    let mut c = Client::new(SimParams::default());
    c.handshake(true);
    c.seq = Sequencer::new();
    for _ in 0..99 {
        c.seq.next();
    }
    c.send(&[Command::Comwdg]); // seq 100
    let before = c.sim.counters();
    // Lower than the last: ignored (a take-off that must not happen).
    let mut b = Batch::new();
    b.push(&AtCommand {
        seq: 50,
        command: Command::Ref(RefFlags::TAKEOFF),
    })
    .unwrap();
    c.sim.on_at_datagram(c.t_us, b.as_bytes());
    c.run_to(c.t_us + 500_000);
    assert_eq!(c.sim.counters().stale, before.stale + 1);
    assert_eq!(c.sim.phase(), Phase::Landed);
    // Sequence 1 resets the counter: accepted.
    let mut b = Batch::new();
    b.push(&AtCommand {
        seq: 1,
        command: Command::Ref(RefFlags::TAKEOFF),
    })
    .unwrap();
    c.sim.on_at_datagram(c.t_us, b.as_bytes());
    c.run_to(c.t_us + 100_000);
    assert_eq!(c.sim.phase(), Phase::TakingOff);
}

#[test]
fn com_watchdog_bit_after_50_ms_and_landing_after_2_s() {
    let mut c = Client::new(SimParams::default());
    c.handshake(false); // 200 Hz packets: the bit is visible at 5 ms resolution
    takeoff(&mut c);
    c.send(&[HOVER]);
    let t0 = c.t_us;
    c.run_to(t0 + 40_000);
    assert!(!c.sim.truth().control_state.is_empty());
    let st = |c: &Client| c.last().state;
    // Within 50 ms of the last command, the bit is clear.
    assert!(
        !st(&c).com_watchdog(),
        "bit set too early: {:?}",
        c.sim.counters()
    );
    c.run_to(t0 + 120_000);
    assert!(st(&c).com_watchdog(), "bit not set after 120 ms of silence");
    // Still flying at 1.9 s, landing after 2 s.
    c.run_to(t0 + 1_900_000);
    assert_eq!(c.sim.phase(), Phase::Hovering);
    c.run_to(t0 + 2_100_000);
    assert_eq!(c.sim.phase(), Phase::Landing);
    let ev: Vec<SimEvent> = c.sim.drain_events().collect();
    assert!(ev.contains(&SimEvent::ComWatchdogLanding));
    // A command clears the bit.
    c.send(&[Command::Comwdg]);
    c.run_to(c.t_us + 10_000);
    assert!(!st(&c).com_watchdog());
}

#[test]
fn emergency_toggles_on_the_rising_edge() {
    let mut c = Client::new(SimParams::default());
    c.handshake(true);
    takeoff(&mut c);
    // Held bit 8 (as node-ar-drone sends it): one toggle, motors cut, the drone falls.
    c.fly(2.0, &[Command::Ref(RefFlags::EMERGENCY)]);
    let p = c.last();
    assert!(p.state.emergency());
    assert!(!p.state.flying());
    assert!(
        c.sim.truth().position_world_m[2] < 1e-6,
        "fell to the floor"
    );
    // Take-off is refused in emergency.
    c.fly(1.0, &[Command::Ref(RefFlags::TAKEOFF)]);
    assert_eq!(c.sim.phase(), Phase::Emergency);
    // Released, then a new rising edge clears it.
    c.fly(0.2, &[Command::Ref(RefFlags::LAND)]);
    c.fly(0.2, &[Command::Ref(RefFlags::EMERGENCY)]);
    assert!(!c.last().state.emergency());
    assert_eq!(c.sim.phase(), Phase::Landed);
}

#[test]
fn calib_yaws_360_degrees_in_flight_and_ftrim_on_the_ground() {
    let mut c = Client::new(SimParams {
        magneto_needs_calib: true,
        ..SimParams::default()
    });
    c.handshake(true);
    c.send(&[Command::Ftrim]);
    assert!(c.sim.drain_events().any(|e| e == SimEvent::FlatTrim));
    takeoff(&mut c);
    assert!(c.last().state.magneto_needs_calib());
    c.send(&[Command::Calib { device: 0 }]);
    let mut yaw_total = 0.0;
    let mut last = c.sim.truth().yaw_rad;
    for _ in 0..300 {
        c.fly(0.03, &[Command::Ref(RefFlags::TAKEOFF), HOVER]);
        let y = c.sim.truth().yaw_rad;
        let mut d = y - last;
        if d > std::f64::consts::PI {
            d -= 2.0 * std::f64::consts::PI;
        }
        if d < -std::f64::consts::PI {
            d += 2.0 * std::f64::consts::PI;
        }
        yaw_total += d;
        last = y;
    }
    assert!(
        (yaw_total.abs() - 2.0 * std::f64::consts::PI).abs() < 0.3,
        "yawed {yaw_total} rad"
    );
    assert!(!c.last().state.magneto_needs_calib());
}

#[test]
fn battery_drains_and_vbat_low_lands() {
    let mut c = Client::new(SimParams {
        battery_percent: 25.0,
        battery_life_s: 120.0,
        ..SimParams::default()
    });
    c.handshake(false);
    let v0 = c.last().raw_measures().unwrap().vbat_raw_mv;
    takeoff(&mut c);
    assert!(!c.last().state.vbat_low());
    c.fly(10.0, &[Command::Ref(RefFlags::TAKEOFF), HOVER]);
    let p = c.last();
    assert!(p.state.vbat_low(), "{}", p.demo().unwrap().battery_percent);
    assert!(p.demo().unwrap().battery_percent < 15);
    assert!(p.raw_measures().unwrap().vbat_raw_mv < v0);
    // Below 5 % the firmware lands by itself.
    c.fly(10.0, &[Command::Ref(RefFlags::TAKEOFF), HOVER]);
    assert!(c.sim.drain_events().any(|e| e == SimEvent::BatteryLanding));
    c.fly(5.0, &[Command::Ref(RefFlags::TAKEOFF), HOVER]);
    assert_eq!(c.sim.phase(), Phase::Landed);
    // And refuses to take off again.
    c.fly(1.0, &[Command::Ref(RefFlags::TAKEOFF)]);
    assert_eq!(c.sim.phase(), Phase::Landed);
}

#[test]
fn ultrasound_reads_243_mm_on_the_ground_and_altitude_max_holds() {
    let mut c = Client::new(SimParams::default());
    c.handshake(false);
    let p = c.last();
    assert_eq!(p.demo().unwrap().altitude_mm, 0);
    assert_eq!(p.raw_measures().unwrap().alt_temp_raw_mm, 243);
    c.send(&[Command::Config {
        key: "control:altitude_max",
        value: "1500",
    }]);
    takeoff(&mut c);
    c.fly(
        6.0,
        &[
            Command::Ref(RefFlags::TAKEOFF),
            Command::Pcmd(Pcmd::progressive(0.0, 0.0, 1.0, 0.0)),
        ],
    );
    let z = c.sim.truth().position_world_m[2];
    assert!((1.4..=1.56).contains(&z), "altitude_max 1500 mm, z {z}");
}

#[test]
fn config_dump_after_ctrl_4() {
    let mut c = Client::new(SimParams::default());
    c.send(&[Command::Config {
        key: "control:euler_angle_max",
        value: "0.25",
    }]);
    assert!(c.sim.take_config_dump().is_none());
    c.send(&[Command::Ctrl {
        mode: CtrlMode::CFG_GET,
        arg: 0,
    }]);
    let dump = c.sim.take_config_dump().unwrap();
    assert_eq!(dump.last(), Some(&0));
    let text = std::str::from_utf8(&dump[..dump.len() - 1]).unwrap();
    assert!(text.contains("control:euler_angle_max = 0.25\n"));
    assert!(text.contains("control:control_vz_max = 7.0000000e+02\n"));
    assert!(text.contains("general:navdata_options = 65537\n"));
}

#[test]
fn malformed_commands_are_counted_not_fatal() {
    let mut c = Client::new(SimParams::default());
    c.sim
        .on_at_datagram(0, b"AT*REF=1\rgarbage\rAT*PCMD=2,1,x,0,0,0\rAT*COMWDG=3\r");
    let k = c.sim.counters();
    assert_eq!(k.malformed, 3);
    assert_eq!(k.at_commands, 1);
    c.sim.on_at_datagram(0, &[0xff; 2000]);
    assert_eq!(c.sim.counters().malformed, 4);
}

#[test]
fn same_seed_same_inputs_give_byte_identical_navdata() {
    let run = |seed: u64| {
        let mut c = Client::new(SimParams {
            seed,
            wind: Some(adis_sim::Wind {
                mean_world_m_s: [0.3, 0.0, 0.0],
                gust_sigma_m_s: 0.5,
                gust_tau_s: 2.0,
            }),
            ..SimParams::default()
        });
        c.handshake(false);
        takeoff(&mut c);
        c.fly(
            3.0,
            &[
                Command::Ref(RefFlags::TAKEOFF),
                Command::Pcmd(Pcmd::progressive(0.1, -0.1, 0.1, 0.2)),
            ],
        );
        c.packets
    };
    let a = run(42);
    let b = run(42);
    assert!(a.len() > 1500, "{}", a.len());
    assert_eq!(a, b);
    assert_ne!(a, run(43));
}

/// Regression: a caller polling every 33 ms used to get one full packet per poll (30 Hz
/// instead of 200 Hz) because the simulator resynchronised instead of catching up.
#[test]
fn coarse_polling_gets_every_packet() {
    let mut sim = SimDrone::new(SimParams::default());
    sim.on_navdata_wakeup(0);
    sim.on_at_datagram(0, b"AT*CONFIG=1,\"general:navdata_demo\",\"FALSE\"\r");
    let mut out = vec![0u8; 4096];
    let mut seqs = Vec::new();
    for k in 1..=30u64 {
        let t = k * 33_333; // up to 0.99999 s
        sim.on_at_datagram(t, format!("AT*COMWDG={}\r", k + 1).as_bytes());
        while let Some(n) = sim.poll_navdata(t, &mut out) {
            seqs.push(Navdata::parse(&out[..n]).unwrap().sequence);
        }
    }
    // One packet every 5 ms from t = 0: 200 in [0, 1 s).
    assert_eq!(seqs.len(), 200, "{} packets in 1 s", seqs.len());
    assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1));
}

#[test]
fn multiconfiguration_needs_the_active_sessions_config_ids() {
    let mut c = Client::new(SimParams::default());
    // No session: a CONFIG counts as it is.
    c.send(&[Command::Config {
        key: "control:altitude_max",
        value: "2000",
    }]);
    assert_eq!(c.sim.config().get("control:altitude_max"), Some("2000"));
    // Open a session (the SDK's way: CONFIG_IDS with the new ids, then the id keys).
    let ids = Command::ConfigIds {
        session: "ad1efdac",
        user: "992f7f4f",
        application: "510acf97",
    };
    c.send(&[
        ids,
        Command::Config {
            key: "custom:session_id",
            value: "ad1efdac",
        },
    ]);
    c.send(&[
        ids,
        Command::Config {
            key: "custom:profile_id",
            value: "992f7f4f",
        },
    ]);
    c.send(&[
        ids,
        Command::Config {
            key: "custom:application_id",
            value: "510acf97",
        },
    ]);
    assert_eq!(c.sim.config().get("custom:session_id"), Some("ad1efdac"));
    // Now a CONFIG without (or with other) ids is ignored...
    c.send(&[
        Command::ConfigIds {
            session: "00000000",
            user: "992f7f4f",
            application: "510acf97",
        },
        Command::Config {
            key: "control:altitude_max",
            value: "1000",
        },
    ]);
    assert_eq!(c.sim.config().get("control:altitude_max"), Some("2000"));
    assert_eq!(c.sim.counters().config_ignored, 1);
    // ...and one after the session's ids is applied.
    c.send(&[
        ids,
        Command::Config {
            key: "control:altitude_max",
            value: "1000",
        },
    ]);
    assert_eq!(c.sim.config().get("control:altitude_max"), Some("1000"));
}

#[test]
fn a_land_during_take_off_lands() {
    // The SDK (ardrone_tool_input / ardrone_control): a REF without the take-off bit while the
    // drone is in TRANS_TAKEOFF is a land request; the firmware goes to TRANS_LANDING and back
    // to LANDED, it does not finish the climb.
    let mut c = Client::new(SimParams::default());
    c.handshake(true);
    c.fly(0.5, &[Command::Ref(RefFlags::TAKEOFF), HOVER]);
    assert_eq!(c.sim.phase(), Phase::TakingOff);
    let z_at_land = c.sim.truth().position_world_m[2];
    assert!(z_at_land > 0.05, "climbing: z {z_at_land}");
    let mut states = vec![c.last().demo().unwrap().control_state()];
    let mut z_max = z_at_land;
    let end = c.t_us + 4_000_000;
    while c.t_us < end {
        c.send(&[Command::Ref(RefFlags::LAND)]);
        c.run_to(c.t_us + 30_000);
        z_max = z_max.max(c.sim.truth().position_world_m[2]);
        let s = c.last().demo().unwrap().control_state();
        if states.last() != Some(&s) {
            states.push(s);
        }
    }
    assert_eq!(
        states,
        [
            ControlState::TransTakeoff,
            ControlState::TransLanding,
            ControlState::Landed
        ]
    );
    assert!(z_max < z_at_land + 0.15, "no climb to 1 m: max {z_max}");
    assert!(c.sim.truth().position_world_m[2] < 1e-6);
    assert!(!c.last().state.flying());
}

/// The real captures (navdata/tests/fixtures, copies of shared/fixtures).
const REAL_BOOTSTRAP: &[u8] =
    include_bytes!("../../../../navdata/tests/fixtures/navdata-bootstrap.bin");
const REAL_FULL: &[u8] = include_bytes!("../../../../navdata/tests/fixtures/navdata-full-fw2.bin");

#[test]
fn first_packets_state_bits_are_the_real_bootstrap_packets() {
    let real = Navdata::parse(REAL_BOOTSTRAP).unwrap();
    let mut c = Client::new(SimParams::default());
    c.sim.on_navdata_wakeup(0);
    c.run_to(200_000);
    let first = Navdata::parse(&c.packets[0]).unwrap();
    assert_eq!(
        first.state.0, real.state.0,
        "first packet state {:#010x}, real bootstrap {:#010x}",
        first.state.0, real.state.0
    );
    assert_eq!(c.packets[0].len(), REAL_BOOTSTRAP.len());
    assert_eq!(first.sequence, real.sequence);
    assert_eq!(first.vision_defined, real.vision_defined);
}

#[test]
fn on_the_ground_the_full_packet_matches_the_real_capture() {
    let real = Navdata::parse(REAL_FULL).unwrap();
    let mut c = Client::new(SimParams::default());
    c.sim.on_navdata_wakeup(0);
    c.run_to(100_000);
    // The capture was taken with the command ack still set and no AT traffic for > 50 ms:
    // navdata_demo FALSE, no AT*CTRL=5, then 100 ms of silence.
    c.send(&[Command::Config {
        key: "general:navdata_demo",
        value: "FALSE",
    }]);
    c.run_to(c.t_us + 100_000);
    let sim_packet = c.packets.last().unwrap().clone();
    let sim = Navdata::parse(&sim_packet).unwrap();
    assert_eq!(
        sim.state.0, real.state.0,
        "sim state {:#010x}, real {:#010x}",
        sim.state.0, real.state.0
    );
    assert_eq!(sim_packet.len(), REAL_FULL.len());
    let (rd, sd) = (real.demo().unwrap(), sim.demo().unwrap());
    assert_eq!(sd.control_state(), rd.control_state());
    assert_eq!(sd.altitude_mm, rd.altitude_mm);
    assert_eq!(sd.drone_camera_trans[2], rd.drone_camera_trans[2]);
    let (rr, sr) = (real.raw_measures().unwrap(), sim.raw_measures().unwrap());
    assert_eq!(sr.alt_temp_raw_mm, rr.alt_temp_raw_mm);
    let (ra, sa) = (real.altitude().unwrap(), sim.altitude().unwrap());
    assert_eq!(sa.altitude_vision_mm, ra.altitude_vision_mm);
    assert_eq!(sa.altitude_raw_mm, ra.altitude_raw_mm);
    assert_eq!(sa.altitude_ref_mm, ra.altitude_ref_mm);
}

#[test]
fn an_emergency_fall_reports_the_ultrasound_until_the_floor() {
    let mut c = Client::new(SimParams::default());
    c.handshake(true);
    takeoff(&mut c);
    c.send(&[Command::Ref(RefFlags::EMERGENCY)]);
    c.run_to(c.t_us + 200_000);
    let z = c.sim.truth().position_world_m[2];
    assert!(z > 0.3, "still falling: z {z}");
    let alt = c.last().demo().unwrap().altitude_mm;
    assert!(
        alt > 250,
        "falling from 1 m: demo altitude {alt} mm at z {z}"
    );
    c.fly(2.0, &[Command::Ref(RefFlags::EMERGENCY)]);
    assert_eq!(c.last().demo().unwrap().altitude_mm, 0);
}
