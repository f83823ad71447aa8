//! The flight core flies the simulated drone on a manual clock: the same code as onboard, with
//! fixes made from the simulator's ground truth the way a ceiling camera would see them (eq. 8
//! in reverse, 1 cm noise, 33 ms latency, 10 % loss). Fast and deterministic; the real-time
//! tests with the `adis-fw` binary are in sil.rs. The clock, the camera and the wiring are
//! `drone_fw::testing::Harness`'s (what a controller's author uses, with its small model); the
//! drone here is `adis-sim`'s full simulator.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use adis_sim::{Phase as SimPhase, SimDrone, SimParams};
use drone_fw::controller::{Command, Controller, Debug, Params, Setpoint, State, Tick};
use drone_fw::core::{CoreConfig, LinkState, Micros};
use drone_fw::registry::Registry;
use drone_fw::testing::{Body, FixParams, Harness, ModelPhase, Sample, Seconds, SimulatedDrone};
use navdata::link::{AckResult, Action, Failsafe, RejectReason};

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

/// adis-sim's drone, flown by the harness.
struct Sim(SimDrone);

impl SimulatedDrone for Sim {
    fn advance(&mut self, now: Micros) {
        self.0.advance(now);
    }
    fn on_navdata_wakeup(&mut self, now: Micros) {
        self.0.on_navdata_wakeup(now);
    }
    fn on_at_datagram(&mut self, now: Micros, datagram: &[u8]) {
        self.0.on_at_datagram(now, datagram);
    }
    fn poll_navdata(&mut self, now: Micros, out: &mut [u8]) -> Option<usize> {
        self.0.poll_navdata(now, out)
    }
    fn body(&self) -> Body {
        let t = self.0.truth();
        let f = |v: [f64; 3]| v.map(|x| x as f32);
        Body {
            position_m: f(t.position_world_m),
            velocity_m_s: f(t.velocity_world_m_s),
            roll_rad: t.roll_rad as f32,
            pitch_rad: t.pitch_rad as f32,
            yaw_rad: t.yaw_rad as f32,
            yaw_rate_rad_s: 0.0,
            battery_percent: t.battery_percent as f32,
            phase: match self.0.phase() {
                SimPhase::Landed => ModelPhase::Landed,
                SimPhase::TakingOff => ModelPhase::TakingOff,
                SimPhase::Hovering => ModelPhase::Hovering,
                SimPhase::Flying => ModelPhase::Flying,
                SimPhase::Landing => ModelPhase::Landing,
                SimPhase::Emergency => ModelPhase::Emergency,
            },
        }
    }
}

type Lab = Harness<Sim>;

/// The example controllers and `nan` over `sim`; a camera 3 m above the floor point
/// (0.5, -0.5) at 30.3 Hz, 1 cm and 2 cm/s of noise, 33 ms latency, 10 % loss.
fn lab(sim: SimParams, cfg: CoreConfig) -> Lab {
    let mut reg = Registry::new();
    adis_controllers::register_all(&mut reg);
    reg.register("nan", "emits NaN", || Box::new(NanCtl));
    let fixes = FixParams {
        camera_height_m: 3.0,
        camera_floor_point_m: [0.5, -0.5],
        fix_period_us: 33_000,
        fix_latency_us: 33_000,
        noise_m: 0.01,
        velocity_noise_m_s: 0.02,
        loss: 0.10,
        seed: 99,
    };
    Harness::with_drone(Sim(SimDrone::new(sim)), reg, None, cfg, fixes)
}

fn phase(lab: &Lab) -> SimPhase {
    lab.drone().0.phase()
}

fn takeoff_to_hover(lab: &mut Lab, setpoint: [f32; 3]) {
    lab.run_for(Seconds(1.0));
    assert_eq!(
        lab.core().link_state(),
        LinkState::Streaming,
        "handshake done in 1 s"
    );
    lab.set_setpoint(setpoint);
    lab.take_off();
    assert_eq!(phase(lab), SimPhase::Hovering, "{:?}", lab.truth());
}

fn start(lab: &mut Lab, name: &str) {
    lab.start(name);
}

fn rms_error(truth: &[Sample], sp: [f32; 3]) -> f64 {
    let s: f64 = truth
        .iter()
        .map(|t| {
            (0..3)
                .map(|i| f64::from(t.position_m[i] - sp[i]).powi(2))
                .sum::<f64>()
        })
        .sum();
    (s / truth.len() as f64).sqrt()
}

#[test]
fn hover_controller_holds_within_10_cm_rms_for_60_s() {
    let mut lab = lab(
        SimParams {
            start_position_world_m: [0.3, 0.2],
            ..SimParams::default()
        },
        CoreConfig::default(),
    );
    takeoff_to_hover(&mut lab, [0.0, 0.0, 1.0]);
    start(&mut lab, "hover");
    lab.run_for(Seconds(8.0)); // converge from the start point
    let t = lab.run_for(Seconds(60.0));
    let rms = rms_error(&t.samples, [0.0, 0.0, 1.0]);
    eprintln!("hover RMS error over 60 s: {:.3} m", rms);
    assert!(rms < 0.10, "RMS {rms}");
    assert_eq!(lab.core().failsafe(), Failsafe::None);
}

#[test]
fn pid_holds_against_wind() {
    let wind = adis_sim::Wind {
        mean_world_m_s: [0.6, 0.0, 0.0],
        gust_sigma_m_s: 0.2,
        gust_tau_s: 2.0,
    };
    let mut lab = lab(
        SimParams {
            wind: Some(wind),
            ..SimParams::default()
        },
        CoreConfig::default(),
    );
    takeoff_to_hover(&mut lab, [0.0, 0.0, 1.0]);
    start(&mut lab, "pid");
    lab.run_for(Seconds(15.0));
    let t = lab.run_for(Seconds(30.0));
    let rms = rms_error(&t.samples, [0.0, 0.0, 1.0]);
    let n = t.samples.len() as f32;
    let mean: Vec<f32> = (0..3)
        .map(|i| t.samples.iter().map(|s| s.position_m[i]).sum::<f32>() / n)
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
    let mut lab = lab(SimParams::default(), CoreConfig::default());
    takeoff_to_hover(&mut lab, [1.5, 1.0, 1.0]);
    start(&mut lab, "hover");
    lab.run_for(Seconds(20.0));
    let p = lab.truth().position_m;
    assert!(
        (p[0] - 1.5).abs() < 0.1 && (p[1] - 1.0).abs() < 0.1,
        "{p:?}"
    );
    let s = lab.core().state(lab.now_us()).position_world_m.unwrap();
    assert!(
        (s[0] - 1.5).abs() < 0.1,
        "the core's corrected estimate {s:?}"
    );
}

#[test]
fn stale_fix_hovers_then_lost_fix_lands() {
    let mut lab = lab(SimParams::default(), CoreConfig::default());
    takeoff_to_hover(&mut lab, [0.0, 0.0, 1.0]);
    start(&mut lab, "hover");
    lab.run_for(Seconds(3.0));
    lab.set_fixes(false);
    lab.run_for(Seconds(0.8));
    assert_eq!(lab.core().failsafe(), Failsafe::FixStaleHover);
    assert_eq!(
        phase(&lab),
        SimPhase::Hovering,
        "PCMD hover while the fix is stale"
    );
    lab.set_fixes(true);
    lab.run_for(Seconds(0.5));
    assert_eq!(
        lab.core().failsafe(),
        Failsafe::None,
        "fixes back: the controller resumes"
    );
    lab.set_fixes(false);
    lab.run_for(Seconds(2.5));
    assert_eq!(lab.core().failsafe(), Failsafe::FixLostLanding);
    lab.run_for(Seconds(4.0));
    assert_eq!(phase(&lab), SimPhase::Landed);
}

#[test]
fn silent_navdata_is_rerequested_then_lands() {
    let mut lab = lab(SimParams::default(), CoreConfig::default());
    takeoff_to_hover(&mut lab, [0.0, 0.0, 1.0]);
    lab.set_navdata(false);
    lab.run_for(Seconds(0.7));
    assert_eq!(lab.core().failsafe(), Failsafe::NavdataStaleRerequest);
    assert!(lab.core().counters().rerequests >= 1);
    lab.set_navdata(true);
    lab.run_for(Seconds(0.5));
    assert_eq!(lab.core().failsafe(), Failsafe::None);
    lab.set_navdata(false);
    lab.run_for(Seconds(2.5));
    assert_eq!(lab.core().failsafe(), Failsafe::NavdataLostLanding);
    lab.run_for(Seconds(4.0));
    assert_eq!(phase(&lab), SimPhase::Landed, "REF land reached the drone");
}

#[test]
fn low_battery_lands() {
    let mut lab = lab(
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
    takeoff_to_hover(&mut lab, [0.0, 0.0, 1.0]);
    // 20 % of a 60 s battery after the take-off, and the landing.
    lab.run_for(Seconds(14.0));
    assert_eq!(lab.core().failsafe(), Failsafe::BatteryLowLanding);
    assert_eq!(phase(&lab), SimPhase::Landed);
    assert_eq!(
        lab.act(&Action::Takeoff),
        AckResult::Ok,
        "a new take-off is the operator's call"
    );
}

#[test]
fn nan_and_out_of_range_commands_hover_and_are_reported() {
    let mut lab = lab(SimParams::default(), CoreConfig::default());
    takeoff_to_hover(&mut lab, [0.0, 0.0, 1.0]);
    start(&mut lab, "nan");
    lab.run_for(Seconds(1.0));
    assert_eq!(lab.core().failsafe(), Failsafe::ControllerFault);
    assert!(lab.core().counters().controller_faults >= 25);
    assert_eq!(phase(&lab), SimPhase::Hovering);
    lab.set_param("roll", 1.0);
    lab.run_for(Seconds(1.0));
    assert_eq!(
        lab.core().failsafe(),
        Failsafe::ControllerFault,
        "1 rad is beyond euler_angle_max"
    );
    lab.set_param("roll", 0.05);
    lab.run_for(Seconds(0.5));
    assert_eq!(lab.core().failsafe(), Failsafe::None);
    assert_eq!(phase(&lab), SimPhase::Flying);
}

#[test]
fn emergency_reaches_the_drone_within_one_tick() {
    let mut lab = lab(SimParams::default(), CoreConfig::default());
    takeoff_to_hover(&mut lab, [0.0, 0.0, 1.0]);
    start(&mut lab, "hover");
    lab.run_for(Seconds(0.5));
    assert_eq!(lab.act(&Action::Emergency), AckResult::Ok);
    // The AT datagram went out in the same call: the drone is in emergency immediately.
    assert_eq!(phase(&lab), SimPhase::Emergency);
    lab.run_for(Seconds(2.0));
    assert_eq!(phase(&lab), SimPhase::Emergency, "one toggle only");
    assert!(lab.truth().position_m[2] < 1e-6);
    // Commands that need a landed, configured drone are refused in emergency.
    assert_eq!(
        lab.act(&Action::Takeoff),
        AckResult::Rejected(RejectReason::NotLanded)
    );
    assert_eq!(lab.act(&Action::Emergency), AckResult::Ok);
    lab.run_for(Seconds(0.5));
    assert_eq!(phase(&lab), SimPhase::Landed);
}

#[test]
fn unknown_controller_and_bad_values_are_refused() {
    let mut lab = lab(SimParams::default(), CoreConfig::default());
    lab.run_for(Seconds(1.0));
    assert_eq!(
        lab.act(&Action::StartController {
            name: "nope".try_into().unwrap()
        }),
        AckResult::Rejected(RejectReason::UnknownController)
    );
    // A NaN position is outside every flight volume; a NaN heading is a bad value.
    assert_eq!(
        lab.act(&Action::SetSetpoint {
            position_world_m: [f32::NAN, 0.0, 1.0],
            yaw_rad: 0.0
        }),
        AckResult::Rejected(RejectReason::OutsideFlightVolume)
    );
    assert_eq!(
        lab.act(&Action::SetSetpoint {
            position_world_m: [0.0, 0.0, 1.0],
            yaw_rad: f32::NAN
        }),
        AckResult::Rejected(RejectReason::BadValue)
    );
    assert_eq!(
        lab.act(&Action::SetParam {
            name: "kp".try_into().unwrap(),
            value: f32::INFINITY
        }),
        AckResult::Rejected(RejectReason::BadValue)
    );
    assert_eq!(lab.act(&Action::Trim), AckResult::Ok);
}

#[test]
fn loop_is_deadline_scheduled_without_drift() {
    // On its own grid (this lab's camera runs at 30.3 Hz: the phase lock would follow it).
    let cfg = CoreConfig {
        fix_phase_lock: false,
        ..CoreConfig::default()
    };
    let mut lab = lab(SimParams::default(), cfg);
    lab.run_for(Seconds(10.0));
    let st = lab.core().stats();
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
        let mut lab = lab(SimParams::default(), cfg);
        takeoff_to_hover(&mut lab, [0.0, 0.0, 1.0]);
        lab.take_fix_waits_us();
        lab.run_for(Seconds(20.0));
        let mut w = lab.take_fix_waits_us();
        w.sort_unstable();
        assert!(w.len() > 500, "{} fixes", w.len());
        (w[w.len() / 2], lab.core().stats().ticks)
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
    let mut lab = lab(SimParams::default(), CoreConfig::default());
    takeoff_to_hover(&mut lab, [0.0, 0.0, 1.0]);
    start(&mut lab, "figure8");
    lab.run_for(Seconds(3.0));
    let t = lab.run_for(Seconds(36.0)); // three periods of 12 s
    let path: Vec<[f32; 2]> = (0..2000)
        .map(|i| adis_controllers::Figure8::reference([0.0, 0.0], 12.0, i as f32 * 12.0 / 2000.0).0)
        .collect();
    let far = t
        .samples
        .iter()
        .filter(|s| {
            let d = path
                .iter()
                .map(|p| {
                    ((s.position_m[0] - p[0]).powi(2) + (s.position_m[1] - p[1]).powi(2)).sqrt()
                })
                .fold(f32::INFINITY, f32::min);
            d > 0.15
        })
        .count();
    let frac = far as f64 / t.samples.len() as f64;
    eprintln!(
        "figure-8: {:.1} % of {} samples beyond 0.15 m of the path",
        100.0 * frac,
        t.samples.len()
    );
    assert!(frac <= 0.05, "{frac}");
}

#[test]
fn waypoint_mission_visits_every_corner_and_lands() {
    let mut lab = lab(SimParams::default(), CoreConfig::default());
    takeoff_to_hover(&mut lab, [0.0, 0.0, 1.0]);
    start(&mut lab, "waypoints");
    let t = lab.run_for(Seconds(45.0));
    for off in &adis_controllers::Waypoints::OFFSETS[..4] {
        let near = t.samples.iter().any(|s| {
            ((s.position_m[0] - off[0]).powi(2) + (s.position_m[1] - off[1]).powi(2)).sqrt() < 0.15
        });
        assert!(near, "never within 0.15 m of {off:?}");
    }
    assert_eq!(
        phase(&lab),
        SimPhase::Landed,
        "the mission ends with a landing"
    );
}
