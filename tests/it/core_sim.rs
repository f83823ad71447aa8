//! The flight core flies the simulated drone on a manual clock: the same code as onboard, with
//! fixes made from the simulator's ground truth the way a ceiling camera would see them (eq. 8
//! in reverse, 1 cm noise, 33 ms latency, 10 % loss). Fast and deterministic; the real-time
//! tests with the `adis-fw` binary are in sil.rs.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use adis_common::rng::Rng;
use adis_sim::{Phase as SimPhase, SimDrone, SimParams, Truth};
use drone_fw::controller::{Command, Controller, Debug, Params, Setpoint, State, Tick};
use drone_fw::core::{CoreConfig, FlightCore, LinkState};
use drone_fw::registry::Registry;
use navdata::link::{AckResult, Action, Failsafe, MarkerFix, RejectReason};
use navdata::Navdata;
use std::collections::VecDeque;

/// A camera 3 m above the floor point (0.5, -0.5).
const CAM_H: f32 = 3.0;
const CAM_XY: [f32; 2] = [0.5, -0.5];

struct NanCtl;
impl Controller for NanCtl {
    fn name(&self) -> &'static str {
        "nan"
    }
    fn update(&mut self, _: Tick, _: &State, _: &Setpoint, p: &Params, _: &mut Debug) -> Command {
        Command::Move {
            roll_rad: p.get_or("roll", f32::NAN),
            pitch_rad: 0.0,
            vz_m_s: 0.0,
            yaw_rate_rad_s: 0.0,
        }
    }
}

struct Lab {
    sim: SimDrone,
    core: FlightCore,
    t: u64,
    rng: Rng,
    pending: VecDeque<(u64, MarkerFix)>,
    fixes_on: bool,
    navdata_on: bool,
    truth: Vec<Truth>,
    buf: Vec<u8>,
    loss: f64,
    /// For each fix, the time until the tick that used it, us.
    fix_waits: Vec<u64>,
    fix_pending: Option<u64>,
}

impl Lab {
    fn new(sim: SimParams, cfg: CoreConfig) -> Lab {
        let mut reg = Registry::new();
        adis_controllers::register_all(&mut reg);
        reg.register("nan", "emits NaN", || Box::new(NanCtl));
        Lab {
            sim: SimDrone::new(sim),
            core: FlightCore::new(cfg, reg, 0),
            t: 0,
            rng: Rng::new(99),
            pending: VecDeque::new(),
            fixes_on: true,
            navdata_on: true,
            truth: Vec::new(),
            buf: vec![0u8; 4096],
            loss: 0.10,
            fix_waits: Vec::new(),
            fix_pending: None,
        }
    }

    /// What the camera reports for the drone's marker now.
    fn camera_fix(&mut self) -> MarkerFix {
        let tr = self.sim.truth();
        let h = tr.position_world_m[2] as f32;
        let k = CAM_H / (CAM_H - h);
        let x1 = CAM_XY[0]
            + (tr.position_world_m[0] as f32 - CAM_XY[0]) * k
            + self.rng.gauss(0.01) as f32;
        let y1 = CAM_XY[1]
            + (tr.position_world_m[1] as f32 - CAM_XY[1]) * k
            + self.rng.gauss(0.01) as f32;
        let v = tr.velocity_world_m_s;
        MarkerFix {
            marker_id: 1,
            timestamp_us: self.t,
            position_world_m: [x1, y1, 0.0],
            velocity_world_m_s: [
                (v[0] + self.rng.gauss(0.02)) as f32,
                (v[1] + self.rng.gauss(0.02)) as f32,
                f32::NAN,
            ],
            quality: 1.0,
            camera_id: 0,
            camera_height_m: CAM_H,
            camera_floor_point_m: CAM_XY,
        }
    }

    fn run(&mut self, secs: f64) {
        let end = self.t + (secs * 1e6) as u64;
        while self.t < end {
            self.t += 1000;
            let t = self.t;
            while let Some(n) = self.sim.poll_navdata(t, &mut self.buf) {
                if self.navdata_on {
                    let nav = Navdata::parse(&self.buf[..n]).unwrap();
                    self.core.on_navdata(t, &nav);
                }
            }
            if t % 33_000 == 0 && self.fixes_on && self.rng.uniform() >= self.loss {
                let f = self.camera_fix();
                self.pending.push_back((t + 33_000, f));
            }
            while self.pending.front().is_some_and(|(due, _)| *due <= t) {
                let (_, f) = self.pending.pop_front().unwrap();
                self.core.on_fix(t, &f);
                self.fix_pending = Some(t);
            }
            if t >= self.core.next_deadline() {
                if let Some(a) = self.fix_pending.take() {
                    self.fix_waits.push(t - a);
                }
                let out = self.core.poll(t);
                if out.wakeup && self.navdata_on {
                    self.sim.on_navdata_wakeup(t);
                }
                if !out.at.is_empty() {
                    self.sim.on_at_datagram(t, out.at.as_bytes());
                }
            }
            if t % 10_000 == 0 {
                self.truth.push(self.sim.truth());
            }
        }
    }

    fn act(&mut self, a: Action) -> AckResult {
        let r = self.core.on_action(self.t, &a);
        let out = self.core.poll(self.t);
        if !out.at.is_empty() {
            self.sim.on_at_datagram(self.t, out.at.as_bytes());
        }
        r
    }

    fn start(&mut self, name: &str) {
        assert_eq!(
            self.act(Action::StartController {
                name: name.try_into().unwrap()
            }),
            AckResult::Ok
        );
    }

    fn takeoff_to_hover(&mut self, setpoint: [f32; 3]) {
        self.run(1.0);
        assert_eq!(
            self.core.link_state(),
            LinkState::Streaming,
            "handshake done in 1 s"
        );
        assert_eq!(
            self.act(Action::SetSetpoint {
                position_world_m: setpoint,
                yaw_rad: 0.0
            }),
            AckResult::Ok
        );
        assert_eq!(self.act(Action::Takeoff), AckResult::Ok);
        self.run(6.0);
        assert_eq!(
            self.sim.phase(),
            SimPhase::Hovering,
            "{:?}",
            self.sim.truth()
        );
    }
}

fn rms_error(truth: &[Truth], sp: [f32; 3]) -> f64 {
    let s: f64 = truth
        .iter()
        .map(|t| {
            (0..3)
                .map(|i| (t.position_world_m[i] - f64::from(sp[i])).powi(2))
                .sum::<f64>()
        })
        .sum();
    (s / truth.len() as f64).sqrt()
}

#[test]
fn hover_controller_holds_within_10_cm_rms_for_60_s() {
    let mut lab = Lab::new(
        SimParams {
            start_position_world_m: [0.3, 0.2],
            ..SimParams::default()
        },
        CoreConfig::default(),
    );
    lab.takeoff_to_hover([0.0, 0.0, 1.0]);
    lab.start("hover");
    lab.run(8.0); // converge from the start point
    lab.truth.clear();
    lab.run(60.0);
    let rms = rms_error(&lab.truth, [0.0, 0.0, 1.0]);
    eprintln!("hover RMS error over 60 s: {:.3} m", rms);
    assert!(rms < 0.10, "RMS {rms}");
    assert_eq!(lab.core.failsafe(), Failsafe::None);
}

#[test]
fn pid_holds_against_wind() {
    let wind = adis_sim::Wind {
        mean_world_m_s: [0.6, 0.0, 0.0],
        gust_sigma_m_s: 0.2,
        gust_tau_s: 2.0,
    };
    let mut lab = Lab::new(
        SimParams {
            wind: Some(wind),
            ..SimParams::default()
        },
        CoreConfig::default(),
    );
    lab.takeoff_to_hover([0.0, 0.0, 1.0]);
    lab.start("pid");
    lab.run(15.0);
    lab.truth.clear();
    lab.run(30.0);
    let rms = rms_error(&lab.truth, [0.0, 0.0, 1.0]);
    let n = lab.truth.len() as f64;
    let mean: Vec<f64> = (0..3)
        .map(|i| lab.truth.iter().map(|t| t.position_world_m[i]).sum::<f64>() / n)
        .collect();
    eprintln!(
        "pid RMS error in 0.6 m/s wind: {:.3} m, mean position {mean:?}",
        rms
    );
    assert!(rms < 0.10, "RMS {rms}");
}

#[test]
fn height_correction_is_applied() {
    // Without eq. 8 a marker 1 m up under a 3 m camera appears 50 % further from the camera
    // axis; the hover would settle far from the set-point.
    let mut lab = Lab::new(SimParams::default(), CoreConfig::default());
    lab.takeoff_to_hover([1.5, 1.0, 1.0]);
    lab.start("hover");
    lab.run(20.0);
    let p = lab.sim.truth().position_world_m;
    assert!(
        (p[0] - 1.5).abs() < 0.1 && (p[1] - 1.0).abs() < 0.1,
        "{p:?}"
    );
    let s = lab.core.state(lab.t).position_world_m.unwrap();
    assert!(
        (s[0] - 1.5).abs() < 0.1,
        "the core's corrected estimate {s:?}"
    );
}

#[test]
fn stale_fix_hovers_then_lost_fix_lands() {
    let mut lab = Lab::new(SimParams::default(), CoreConfig::default());
    lab.takeoff_to_hover([0.0, 0.0, 1.0]);
    lab.start("hover");
    lab.run(3.0);
    lab.fixes_on = false;
    lab.run(0.8);
    assert_eq!(lab.core.failsafe(), Failsafe::FixStaleHover);
    assert_eq!(
        lab.sim.phase(),
        SimPhase::Hovering,
        "PCMD hover while the fix is stale"
    );
    lab.fixes_on = true;
    lab.run(0.5);
    assert_eq!(
        lab.core.failsafe(),
        Failsafe::None,
        "fixes back: the controller resumes"
    );
    lab.fixes_on = false;
    lab.run(2.5);
    assert_eq!(lab.core.failsafe(), Failsafe::FixLostLanding);
    lab.run(4.0);
    assert_eq!(lab.sim.phase(), SimPhase::Landed);
}

#[test]
fn silent_navdata_is_rerequested_then_lands() {
    let mut lab = Lab::new(SimParams::default(), CoreConfig::default());
    lab.takeoff_to_hover([0.0, 0.0, 1.0]);
    lab.navdata_on = false;
    lab.run(0.7);
    assert_eq!(lab.core.failsafe(), Failsafe::NavdataStaleRerequest);
    assert!(lab.core.counters().rerequests >= 1);
    lab.navdata_on = true;
    lab.run(0.5);
    assert_eq!(lab.core.failsafe(), Failsafe::None);
    lab.navdata_on = false;
    lab.run(2.5);
    assert_eq!(lab.core.failsafe(), Failsafe::NavdataLostLanding);
    lab.run(4.0);
    assert_eq!(
        lab.sim.phase(),
        SimPhase::Landed,
        "REF land reached the drone"
    );
}

#[test]
fn low_battery_lands() {
    let mut lab = Lab::new(
        SimParams {
            battery_percent: 70.0,
            battery_life_s: 60.0,
            ..SimParams::default()
        },
        CoreConfig {
            battery_land_percent: 50.0,
            ..CoreConfig::default()
        },
    );
    lab.takeoff_to_hover([0.0, 0.0, 1.0]);
    lab.run(10.0);
    assert_eq!(lab.core.failsafe(), Failsafe::BatteryLowLanding);
    assert_eq!(lab.sim.phase(), SimPhase::Landed);
    assert_eq!(
        lab.act(Action::Takeoff),
        AckResult::Ok,
        "a new take-off is the operator's call"
    );
}

#[test]
fn nan_and_out_of_range_commands_hover_and_are_reported() {
    let mut lab = Lab::new(SimParams::default(), CoreConfig::default());
    lab.takeoff_to_hover([0.0, 0.0, 1.0]);
    lab.start("nan");
    lab.run(1.0);
    assert_eq!(lab.core.failsafe(), Failsafe::ControllerFault);
    assert!(lab.core.counters().controller_faults >= 25);
    assert_eq!(lab.sim.phase(), SimPhase::Hovering);
    assert_eq!(
        lab.act(Action::SetParam {
            name: "roll".try_into().unwrap(),
            value: 1.0
        }),
        AckResult::Ok
    );
    lab.run(1.0);
    assert_eq!(
        lab.core.failsafe(),
        Failsafe::ControllerFault,
        "1 rad is beyond euler_angle_max"
    );
    assert_eq!(
        lab.act(Action::SetParam {
            name: "roll".try_into().unwrap(),
            value: 0.05
        }),
        AckResult::Ok
    );
    lab.run(0.5);
    assert_eq!(lab.core.failsafe(), Failsafe::None);
    assert_eq!(lab.sim.phase(), SimPhase::Flying);
}

#[test]
fn emergency_reaches_the_drone_within_one_tick() {
    let mut lab = Lab::new(SimParams::default(), CoreConfig::default());
    lab.takeoff_to_hover([0.0, 0.0, 1.0]);
    lab.start("hover");
    lab.run(0.5);
    let t0 = lab.t;
    assert_eq!(lab.act(Action::Emergency), AckResult::Ok);
    // The AT datagram went out in the same call: the drone is in emergency immediately.
    assert_eq!(lab.sim.phase(), SimPhase::Emergency);
    lab.run(2.0);
    assert_eq!(lab.sim.phase(), SimPhase::Emergency, "one toggle only");
    assert!(lab.sim.truth().position_world_m[2] < 1e-6);
    let _ = t0;
    // Commands that need a landed, configured drone are refused in emergency.
    assert_eq!(
        lab.act(Action::Takeoff),
        AckResult::Rejected(RejectReason::NotLanded)
    );
    assert_eq!(lab.act(Action::Emergency), AckResult::Ok);
    lab.run(0.5);
    assert_eq!(lab.sim.phase(), SimPhase::Landed);
}

#[test]
fn unknown_controller_and_bad_values_are_refused() {
    let mut lab = Lab::new(SimParams::default(), CoreConfig::default());
    lab.run(1.0);
    assert_eq!(
        lab.act(Action::StartController {
            name: "nope".try_into().unwrap()
        }),
        AckResult::Rejected(RejectReason::UnknownController)
    );
    // A NaN position is outside every flight volume; a NaN heading is a bad value.
    assert_eq!(
        lab.act(Action::SetSetpoint {
            position_world_m: [f32::NAN, 0.0, 1.0],
            yaw_rad: 0.0
        }),
        AckResult::Rejected(RejectReason::OutsideFlightVolume)
    );
    assert_eq!(
        lab.act(Action::SetSetpoint {
            position_world_m: [0.0, 0.0, 1.0],
            yaw_rad: f32::NAN
        }),
        AckResult::Rejected(RejectReason::BadValue)
    );
    assert_eq!(
        lab.act(Action::SetParam {
            name: "kp".try_into().unwrap(),
            value: f32::INFINITY
        }),
        AckResult::Rejected(RejectReason::BadValue)
    );
    assert_eq!(lab.act(Action::Trim), AckResult::Ok);
}

#[test]
fn loop_is_deadline_scheduled_without_drift() {
    // On its own grid (this lab's camera runs at 30.3 Hz: the phase lock would follow it).
    let cfg = CoreConfig {
        fix_phase_lock: false,
        ..CoreConfig::default()
    };
    let mut lab = Lab::new(SimParams::default(), cfg);
    lab.run(10.0);
    let st = lab.core.stats();
    // 1 ms polling resolution: every tick within 1 ms of its deadline, 300 ticks in 10 s.
    assert!((299..=301).contains(&st.ticks), "{}", st.ticks);
    assert!(st.max_lateness_us <= 1000, "{}", st.max_lateness_us);
    let p50 = st.period_percentile_us(0.5);
    assert!((33_000..=34_000).contains(&p50), "{p50}");
}

#[test]
fn a_fix_reaches_the_controller_within_a_few_ms_of_its_arrival() {
    let p50 = |lock: bool| {
        let cfg = CoreConfig {
            fix_phase_lock: lock,
            ..CoreConfig::default()
        };
        let mut lab = Lab::new(SimParams::default(), cfg);
        lab.takeoff_to_hover([0.0, 0.0, 1.0]);
        lab.fix_waits.clear();
        lab.run(20.0);
        let mut w = lab.fix_waits.clone();
        w.sort_unstable();
        assert!(w.len() > 500, "{} fixes", w.len());
        (w[w.len() / 2], lab.core.stats().ticks)
    };
    // The lab's camera streams at 30.3 Hz: locked, the loop follows it (1 ms polling here).
    let (locked, ticks) = p50(true);
    assert!(locked <= 2_000, "locked p50 {locked} us");
    // On the fixed grid the camera's phase drifts through the period: half a period.
    let (grid, _) = p50(false);
    assert!(grid >= 10_000, "fixed grid p50 {grid} us");
    assert!(ticks > 0);
}

#[test]
fn figure8_tracks_within_15_cm_for_95_percent_of_samples() {
    let mut lab = Lab::new(SimParams::default(), CoreConfig::default());
    lab.takeoff_to_hover([0.0, 0.0, 1.0]);
    lab.start("figure8");
    lab.run(3.0);
    lab.truth.clear();
    lab.run(36.0); // three periods of 12 s
    let path: Vec<[f32; 2]> = (0..2000)
        .map(|i| adis_controllers::Figure8::reference([0.0, 0.0], 12.0, i as f32 * 12.0 / 2000.0).0)
        .collect();
    let far = lab
        .truth
        .iter()
        .filter(|t| {
            let d = path
                .iter()
                .map(|p| {
                    ((t.position_world_m[0] as f32 - p[0]).powi(2)
                        + (t.position_world_m[1] as f32 - p[1]).powi(2))
                    .sqrt()
                })
                .fold(f32::INFINITY, f32::min);
            d > 0.15
        })
        .count();
    let frac = far as f64 / lab.truth.len() as f64;
    eprintln!(
        "figure-8: {:.1} % of {} samples beyond 0.15 m of the path",
        100.0 * frac,
        lab.truth.len()
    );
    assert!(frac <= 0.05, "{frac}");
}

#[test]
fn waypoint_mission_visits_every_corner_and_lands() {
    let mut lab = Lab::new(SimParams::default(), CoreConfig::default());
    lab.takeoff_to_hover([0.0, 0.0, 1.0]);
    lab.start("waypoints");
    lab.run(45.0);
    for off in &adis_controllers::Waypoints::OFFSETS[..4] {
        let near = lab.truth.iter().any(|t| {
            ((t.position_world_m[0] as f32 - off[0]).powi(2)
                + (t.position_world_m[1] as f32 - off[1]).powi(2))
            .sqrt()
                < 0.15
        });
        assert!(near, "never within 0.15 m of {off:?}");
    }
    assert_eq!(
        lab.sim.phase(),
        SimPhase::Landed,
        "the mission ends with a landing"
    );
}
