//! A manual-clock test harness for controllers: the real [`FlightCore`] flying a small drone
//! model on a virtual clock, so a test flies a controller in a few lines and a few
//! milliseconds of CPU, deterministically.
//!
//! ```
//! use drone_fw::controller::*;
//! use drone_fw::testing::{Harness, Seconds};
//!
//! /// Flies to the set-point with a PD law on position.
//! #[derive(Debug, Default)]
//! struct Pd;
//! impl Controller for Pd {
//!     fn name(&self) -> &'static str { "pd" }
//!     fn update(&mut self, _t: Tick, s: &State, sp: &Setpoint, _p: &Params, _d: &mut Debug) -> Command {
//!         let Some(p) = s.position_world_m else { return Command::Hover };
//!         let v = s.velocity_world_m_s;
//!         let a = |i: usize| 1.0 * (sp.position_world_m[i] - p[i]) - 2.0 * v[i];
//!         let pitch = (a(0) / 9.81).clamp(-0.19, 0.19); // yaw 0: world x is forward
//!         let roll = (-a(1) / 9.81).clamp(-0.19, 0.19); // world y is left
//!         Command::Move { roll_rad: roll, pitch_rad: pitch, vz_m_s: 0.0, yaw_rate_rad_s: 0.0 }
//!     }
//! }
//!
//! let mut sim = Harness::new(Pd);
//! sim.take_off();                        // on the floor at (0, 0), up to 1 m, then `start pd`
//! sim.set_setpoint([1.0, 0.0, 1.0]);
//! let trace = sim.run_for(Seconds(8.0)); // 8 s of virtual time
//! assert!(trace.max_x() < 1.1, "overshoot");
//! assert!((trace.last().position_m[0] - 1.0).abs() < 0.05, "arrived");
//! ```
//!
//! # What runs
//! The flight core is the one the drone runs ([`FlightCore`]: the navdata handshake, the 30 Hz
//! deadlines, the command checks, the failsafes, the flight volume, panics caught); the harness
//! only plays `program.elf` and the localization server for it, on a clock that advances in
//! 1 ms steps:
//!
//! * **navdata**: a packet with the demo option (attitude, altitude, body velocity, battery,
//!   control state) every 5 ms with full navdata (the default), every 66.7 ms in demo mode, once
//!   the core has woken the stream up; parsed by [`navdata::Navdata::parse`] as onboard;
//! * **AT commands**: the core's datagrams, parsed by [`navdata::at::parse`]: `REF` (take-off,
//!   land, the emergency toggle) and `PCMD`;
//! * **fixes**: a camera `camera_height_m` (3 m) above `camera_floor_point_m` reports the
//!   marker every `fix_period_us` (33.3 ms) as the lab's would (the true position projected to the
//!   floor: paper eq. 8 in reverse, the core corrects it), with the true velocity, arriving
//!   `fix_latency_us` (33 ms) after its capture; optional Gaussian noise and loss
//!   ([`FixParams`]).
//!
//! # The drone model ([`ModelParams`])
//! The simplest one that has the AR.Drone's basic response, after the model identified for
//! tum_ardrone (Engel, Sturm, Cremers, "Camera-based navigation of a low-cost quadrocopter",
//! IROS 2012), per axis:
//!
//! * roll and pitch approach their command (the PCMD fraction times `euler_angle_max`) at
//!   `tilt_rate_per_s` = 10 /s (first order);
//! * horizontal acceleration, along the heading's forward and left axes:
//!   `dv/dt = drag_per_s * (speed_per_tilt_m_s * sin(tilt) - v)` with 0.58 /s and 17.8 m/s
//!   (10.3 m/s² per radian of tilt, a terminal speed of 3.7 m/s at 12°);
//! * vertical speed approaches its command (fraction times `control_vz_max`) at
//!   `vz_rate_per_s` = 1.4 /s; yaw rate approaches its command at `yaw_rate_per_s` = 10 /s;
//! * every PCMD takes effect `control_delay_us` (60 ms) after it was sent (Wi-Fi or local UDP,
//!   program.elf's own loop);
//! * a PCMD without the progressive flag (hover) is the drone's own hover loop: it tilts
//!   against its velocity (`hover_brake_rad_per_m_s`, 0.1 rad per m/s) and holds its height;
//! * take-off climbs at 0.5 m/s to `takeoff_height_m` (1 m) and hovers (about 2 s); landing
//!   descends at 0.5 m/s; an emergency cuts the motors (the drone is on the floor at once);
//! * no wind, no sensor noise, no bias; the battery drains at `battery_drain_per_s`.
//!
//! It is no simulator of the drone (that is `adis-sim`, host side, with wind, noise, the
//! stock firmware's network behaviour): a controller that flies well here should be flown in
//! `adis sim` before a real drone. The harness is plain code that nothing in `adis-fw` calls,
//! so the linker leaves it out of the firmware.

use crate::controller::{Controller, Phase};
use crate::core::{CoreConfig, FlightCore, LinkState, Micros};
use crate::registry::Registry;
use adis_common::rng::Rng;
use navdata::at::{self, Command as At, Pcmd, PcmdFlags};
use navdata::link::{AckResult, Action, Failsafe, MarkerFix};
use navdata::options::{ControlState, Demo};
use navdata::{DroneState, NavOption, Navdata, NavdataBuilder};
use std::collections::VecDeque;

/// A duration of virtual time, s.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd)]
pub struct Seconds(pub f32);

impl Seconds {
    fn as_micros(self) -> Micros {
        (f64::from(self.0.max(0.0)) * 1e6).round() as Micros
    }
}

/// The drone model's numbers (module documentation: what each means).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelParams {
    /// Roll and pitch approach their command at this rate, 1/s (10).
    pub tilt_rate_per_s: f32,
    /// Horizontal drag, 1/s (0.58).
    pub drag_per_s: f32,
    /// Terminal speed per unit sine of tilt, m/s (17.8).
    pub speed_per_tilt_m_s: f32,
    /// Vertical speed approaches its command at this rate, 1/s (1.4).
    pub vz_rate_per_s: f32,
    /// Yaw rate approaches its command at this rate, 1/s (10).
    pub yaw_rate_per_s: f32,
    /// From a PCMD's sending to its effect, µs (60 000).
    pub control_delay_us: Micros,
    /// The drone's own hover loop: tilt against the velocity, rad per m/s (0.1).
    pub hover_brake_rad_per_m_s: f32,
    /// Take-off climbs to this height, m (1.0).
    pub takeoff_height_m: f32,
    /// Take-off climb and landing descent speed, m/s (0.5).
    pub climb_m_s: f32,
    /// Where the drone stands at the start, world m.
    pub start_position_m: [f32; 2],
    /// Its heading at the start, world rad.
    pub start_yaw_rad: f32,
    /// Battery at the start, percent (100).
    pub battery_percent: f32,
    /// Battery drain in flight, percent per second (0).
    pub battery_drain_per_s: f32,
}

impl Default for ModelParams {
    fn default() -> Self {
        ModelParams {
            tilt_rate_per_s: 10.0,
            drag_per_s: 0.58,
            speed_per_tilt_m_s: 17.8,
            vz_rate_per_s: 1.4,
            yaw_rate_per_s: 10.0,
            control_delay_us: 60_000,
            hover_brake_rad_per_m_s: 0.1,
            takeoff_height_m: 1.0,
            climb_m_s: 0.5,
            start_position_m: [0.0, 0.0],
            start_yaw_rad: 0.0,
            battery_percent: 100.0,
            battery_drain_per_s: 0.0,
        }
    }
}

/// The position fixes the harness's camera makes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixParams {
    /// The camera's height above the floor, m (3).
    pub camera_height_m: f32,
    /// The floor point under it, world m ((0, 0)).
    pub camera_floor_point_m: [f32; 2],
    /// Time between fixes, µs (33 333: 30 Hz).
    pub fix_period_us: Micros,
    /// From capture to arrival at the core, µs (33 000).
    pub fix_latency_us: Micros,
    /// Position noise, standard deviation, m (0).
    pub noise_m: f32,
    /// Velocity noise, standard deviation, m/s (0).
    pub velocity_noise_m_s: f32,
    /// Fraction of fixes lost, 0-1 (0).
    pub loss: f32,
    /// Seed of the noise and loss.
    pub seed: u64,
}

impl Default for FixParams {
    fn default() -> Self {
        FixParams {
            camera_height_m: 3.0,
            camera_floor_point_m: [0.0, 0.0],
            fix_period_us: 33_333,
            fix_latency_us: 33_000,
            noise_m: 0.0,
            velocity_noise_m_s: 0.0,
            loss: 0.0,
            seed: 1,
        }
    }
}

/// Everything a [`Harness`] is made of.
#[derive(Debug, Clone, Default)]
pub struct HarnessConfig {
    /// The flight core's configuration (its `limits` are the model's too).
    pub core: CoreConfig,
    /// The drone model.
    pub model: ModelParams,
    /// The camera.
    pub fixes: FixParams,
}

/// What the model's drone is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModelPhase {
    /// On the floor, motors off.
    Landed,
    /// Climbing to the take-off height.
    TakingOff,
    /// Hovering (PCMD hover).
    Hovering,
    /// Flying progressive commands.
    Flying,
    /// Descending to land.
    Landing,
    /// Motors cut.
    Emergency,
}

/// The model drone's true state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Body {
    /// Position, world m (z up, 0 on the floor).
    pub position_m: [f32; 3],
    /// Velocity, world m/s.
    pub velocity_m_s: [f32; 3],
    /// Roll, rad (right side down +).
    pub roll_rad: f32,
    /// Pitch, rad (nose down +).
    pub pitch_rad: f32,
    /// Heading, world rad (counter-clockwise from x).
    pub yaw_rad: f32,
    /// Yaw rate, rad/s.
    pub yaw_rate_rad_s: f32,
    /// Battery, percent.
    pub battery_percent: f32,
    /// Phase.
    pub phase: ModelPhase,
}

/// The harness's model drone ([module documentation](self)): what [`Harness::new`] flies.
pub struct Model {
    p: ModelParams,
    limits: crate::controller::Limits,
    full_navdata: bool,
    yaw_offset_rad: f32,
    body: Body,
    /// PCMDs sent, not yet in effect: (effective at, command).
    pending: VecDeque<(Micros, Pcmd)>,
    pcmd: Pcmd,
    last_ref_emergency: bool,
    streaming: bool,
    next_nav_us: Micros,
    nav_seq: u32,
    t_us: Micros,
}

impl core::fmt::Debug for Model {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Model").field("body", &self.body).finish()
    }
}

impl Model {
    /// A model drone of `p`, configured as `core` expects (its limits, navdata mode, yaw
    /// offset).
    pub fn new(p: ModelParams, core: &CoreConfig) -> Model {
        Model {
            p,
            limits: core.limits,
            full_navdata: core.full_navdata,
            yaw_offset_rad: core.yaw_offset_rad,
            body: Body {
                position_m: [p.start_position_m[0], p.start_position_m[1], 0.0],
                velocity_m_s: [0.0; 3],
                roll_rad: 0.0,
                pitch_rad: 0.0,
                yaw_rad: p.start_yaw_rad,
                yaw_rate_rad_s: 0.0,
                battery_percent: p.battery_percent,
                phase: ModelPhase::Landed,
            },
            pending: VecDeque::new(),
            pcmd: Pcmd::hover(),
            last_ref_emergency: false,
            streaming: false,
            next_nav_us: 0,
            nav_seq: 0,
            t_us: 0,
        }
    }

    fn airborne(&self) -> bool {
        matches!(
            self.body.phase,
            ModelPhase::TakingOff | ModelPhase::Hovering | ModelPhase::Flying | ModelPhase::Landing
        )
    }

    fn on_at(&mut self, now: Micros, datagram: &[u8]) {
        for c in at::parse(datagram).flatten() {
            match c.command {
                At::Ref(r) => {
                    let edge = r.emergency() && !self.last_ref_emergency;
                    self.last_ref_emergency = r.emergency();
                    let b = &mut self.body;
                    if edge {
                        b.phase = if b.phase == ModelPhase::Emergency {
                            ModelPhase::Landed
                        } else {
                            b.position_m[2] = 0.0;
                            b.velocity_m_s = [0.0; 3];
                            ModelPhase::Emergency
                        };
                    } else if r.takeoff() {
                        if b.phase == ModelPhase::Landed && b.battery_percent >= 15.0 {
                            b.phase = ModelPhase::TakingOff;
                        }
                    } else if matches!(
                        b.phase,
                        ModelPhase::TakingOff | ModelPhase::Hovering | ModelPhase::Flying
                    ) {
                        b.phase = ModelPhase::Landing;
                    }
                }
                At::Pcmd(p) => self.pending.push_back((now + self.p.control_delay_us, p)),
                _ => {}
            }
        }
    }

    /// Physics up to `now`, in steps of at most 1 ms.
    fn advance_to(&mut self, now: Micros) {
        while self.t_us < now {
            let to = (self.t_us + 1_000).min(now);
            let dt = (to - self.t_us) as f32 * 1e-6;
            self.step(to, dt);
        }
    }

    /// One physics step of `dt` seconds ending at `now`.
    fn step(&mut self, now: Micros, dt: f32) {
        let limits = self.limits;
        self.t_us = now;
        while self.pending.front().is_some_and(|(at, _)| *at <= now) {
            if let Some((_, p)) = self.pending.pop_front() {
                self.pcmd = p;
            }
        }
        let p = self.p;
        let b = &mut self.body;
        let progressive = self.pcmd.flags.contains(PcmdFlags::PROGRESSIVE);
        let max = limits.euler_angle_max_rad;
        let (s, c) = (libm::sinf(b.yaw_rad), libm::cosf(b.yaw_rad));
        let v = b.velocity_m_s;
        // Targets: tilt, vertical speed, yaw rate.
        let (roll_t, pitch_t, vz_t, yaw_rate_t) = match b.phase {
            ModelPhase::Hovering | ModelPhase::Flying if progressive => {
                b.phase = ModelPhase::Flying;
                (
                    self.pcmd.roll.clamp(-1.0, 1.0) * max,
                    -self.pcmd.pitch.clamp(-1.0, 1.0) * max,
                    self.pcmd.gaz.clamp(-1.0, 1.0) * limits.vz_max_m_s,
                    -self.pcmd.yaw.clamp(-1.0, 1.0) * limits.yaw_rate_max_rad_s,
                )
            }
            ModelPhase::Landed | ModelPhase::Emergency => (0.0, 0.0, 0.0, 0.0),
            phase => {
                if phase == ModelPhase::Flying {
                    b.phase = ModelPhase::Hovering;
                }
                // The drone's own hover loop: tilt against the velocity (heading frame).
                let fwd = c * v[0] + s * v[1];
                let left = -s * v[0] + c * v[1];
                let k = p.hover_brake_rad_per_m_s;
                let vz = match phase {
                    ModelPhase::TakingOff => p.climb_m_s,
                    ModelPhase::Landing => -p.climb_m_s,
                    _ => 0.0,
                };
                (
                    (k * left).clamp(-max, max),
                    (-k * fwd).clamp(-max, max),
                    vz,
                    0.0,
                )
            }
        };
        if matches!(b.phase, ModelPhase::Landed | ModelPhase::Emergency) {
            b.velocity_m_s = [0.0; 3];
            b.roll_rad = 0.0;
            b.pitch_rad = 0.0;
            b.yaw_rate_rad_s = 0.0;
            return;
        }
        let first = |x: f32, target: f32, rate: f32| x + (target - x) * (rate * dt).min(1.0);
        b.roll_rad = first(b.roll_rad, roll_t, p.tilt_rate_per_s);
        b.pitch_rad = first(b.pitch_rad, pitch_t, p.tilt_rate_per_s);
        b.yaw_rate_rad_s = first(b.yaw_rate_rad_s, yaw_rate_t, p.yaw_rate_per_s);
        // Climb and descent during take-off and landing are the drone's own: at once.
        b.velocity_m_s[2] = match b.phase {
            ModelPhase::TakingOff | ModelPhase::Landing => vz_t,
            _ => first(v[2], vz_t, p.vz_rate_per_s),
        };
        let gain = p.drag_per_s * p.speed_per_tilt_m_s;
        let a_fwd = gain * libm::sinf(b.pitch_rad);
        let a_left = -gain * libm::sinf(b.roll_rad);
        let a = [
            c * a_fwd - s * a_left - p.drag_per_s * v[0],
            s * a_fwd + c * a_left - p.drag_per_s * v[1],
        ];
        for (i, ai) in a.iter().enumerate() {
            b.velocity_m_s[i] += ai * dt;
            b.position_m[i] += b.velocity_m_s[i] * dt;
        }
        b.position_m[2] += b.velocity_m_s[2] * dt;
        b.yaw_rad = adis_common::angle::wrap_pi(b.yaw_rad + b.yaw_rate_rad_s * dt);
        b.battery_percent = (b.battery_percent - p.battery_drain_per_s * dt).max(0.0);
        match b.phase {
            ModelPhase::TakingOff if b.position_m[2] >= p.takeoff_height_m => {
                b.phase = ModelPhase::Hovering;
                b.velocity_m_s[2] = 0.0;
            }
            ModelPhase::Landing if b.position_m[2] <= 0.0 => b.phase = ModelPhase::Landed,
            _ => {}
        }
        if b.position_m[2] <= 0.0 {
            b.position_m[2] = 0.0;
            b.velocity_m_s[2] = b.velocity_m_s[2].max(0.0);
            if b.phase == ModelPhase::Landed {
                b.velocity_m_s = [0.0; 3];
            }
        }
    }

    /// The navdata packet due at `now`, if one is, into `out`.
    fn navdata(&mut self, now: Micros, out: &mut [u8]) -> Option<usize> {
        let (full, yaw_offset_rad) = (self.full_navdata, self.yaw_offset_rad);
        if !self.streaming || now < self.next_nav_us {
            return None;
        }
        self.next_nav_us += if full { 5_000 } else { 66_667 };
        self.nav_seq = self.nav_seq.wrapping_add(1);
        let b = self.body;
        let airborne = self.airborne();
        let state = DroneState(
            DroneState::ALTITUDE | DroneState::NAVDATA_THREAD_ON | DroneState::ATCODEC_THREAD_ON,
        )
        .with(DroneState::FLY, airborne)
        .with(DroneState::NAVDATA_DEMO, !full)
        .with(DroneState::EMERGENCY, b.phase == ModelPhase::Emergency);
        let control = match b.phase {
            ModelPhase::Landed | ModelPhase::Emergency => ControlState::Landed,
            ModelPhase::TakingOff => ControlState::TransTakeoff,
            ModelPhase::Hovering => ControlState::Hovering,
            ModelPhase::Flying => ControlState::Flying,
            ModelPhase::Landing => ControlState::TransLanding,
        };
        let (s, c) = (libm::sinf(b.yaw_rad), libm::cosf(b.yaw_rad));
        let v = b.velocity_m_s;
        let (fwd, left) = (c * v[0] + s * v[1], -s * v[0] + c * v[1]);
        let mdeg = 180_000.0 / core::f32::consts::PI;
        let demo = Demo {
            ctrl_state: control.to_ctrl_state(0),
            battery_percent: b.battery_percent.round() as u32,
            theta_mdeg: -b.pitch_rad * mdeg,
            phi_mdeg: b.roll_rad * mdeg,
            psi_mdeg: -adis_common::angle::wrap_pi(b.yaw_rad - yaw_offset_rad) * mdeg,
            altitude_mm: if airborne {
                (b.position_m[2] * 1000.0).round() as i32
            } else {
                0
            },
            vx_mm_s: fwd * 1000.0,
            vy_mm_s: -left * 1000.0,
            vz_mm_s: -v[2] * 1000.0,
            ..Demo::default()
        };
        let mut nav = NavdataBuilder::new(state, self.nav_seq);
        nav.push(NavOption::Demo(demo)).ok()?;
        nav.emit(out).ok()
    }
}

/// What a [`Harness`] flies: a drone as `program.elf` presents it on the network, sans-IO.
/// [`Model`] is the harness's own; a host test may plug in a fuller simulator (the tests of
/// `tests/it/core_sim.rs` fly `adis-sim`'s `SimDrone` so).
pub trait SimulatedDrone {
    /// Runs the drone up to `now`, µs.
    fn advance(&mut self, now: Micros);
    /// A datagram arrived on its navdata port: it streams navdata to the sender.
    fn on_navdata_wakeup(&mut self, now: Micros);
    /// A datagram of AT commands arrived.
    fn on_at_datagram(&mut self, now: Micros, datagram: &[u8]);
    /// The next navdata packet due by `now`, into `out` (4096 bytes); call until `None`.
    fn poll_navdata(&mut self, now: Micros, out: &mut [u8]) -> Option<usize>;
    /// Its true state.
    fn body(&self) -> Body;
}

impl SimulatedDrone for Model {
    fn advance(&mut self, now: Micros) {
        self.advance_to(now);
    }
    fn on_navdata_wakeup(&mut self, now: Micros) {
        if !self.streaming {
            self.streaming = true;
            self.next_nav_us = now;
        }
    }
    fn on_at_datagram(&mut self, now: Micros, datagram: &[u8]) {
        self.on_at(now, datagram);
    }
    fn poll_navdata(&mut self, now: Micros, out: &mut [u8]) -> Option<usize> {
        self.navdata(now, out)
    }
    fn body(&self) -> Body {
        self.body
    }
}

/// One sample of a [`Trace`]: the model's true state at a tick of the core.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Virtual time since the harness started, s.
    pub t_s: f32,
    /// True position, world m.
    pub position_m: [f32; 3],
    /// True velocity, world m/s.
    pub velocity_m_s: [f32; 3],
    /// True roll, pitch (REP-103) and heading, rad.
    pub attitude_rad: [f32; 3],
    /// The model's phase.
    pub phase: ModelPhase,
    /// The core's failsafe after the tick.
    pub failsafe: Failsafe,
}

/// The samples of a [`Harness::run_for`], one per tick of the core (30 Hz).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Trace {
    /// The samples, in time order.
    pub samples: Vec<Sample>,
}

impl Trace {
    /// The largest `f` of the samples (−∞ for none).
    pub fn max_of(&self, f: impl Fn(&Sample) -> f32) -> f32 {
        self.samples.iter().map(f).fold(f32::NEG_INFINITY, f32::max)
    }

    /// The smallest `f` of the samples (+∞ for none).
    pub fn min_of(&self, f: impl Fn(&Sample) -> f32) -> f32 {
        self.samples.iter().map(f).fold(f32::INFINITY, f32::min)
    }

    /// The largest x, m.
    pub fn max_x(&self) -> f32 {
        self.max_of(|s| s.position_m[0])
    }

    /// The smallest x, m.
    pub fn min_x(&self) -> f32 {
        self.min_of(|s| s.position_m[0])
    }

    /// The largest y, m.
    pub fn max_y(&self) -> f32 {
        self.max_of(|s| s.position_m[1])
    }

    /// The smallest y, m.
    pub fn min_y(&self) -> f32 {
        self.min_of(|s| s.position_m[1])
    }

    /// The last sample. Panics on an empty trace (a run of less than a tick).
    pub fn last(&self) -> Sample {
        match self.samples.last() {
            Some(s) => *s,
            None => panic!("an empty trace"),
        }
    }

    /// The overshoot of a step from `from` to `to` (world m), as a fraction of the step: how far
    /// the drone went beyond `to` along the step's direction, at most (0 if never beyond).
    pub fn overshoot(&self, from: [f32; 3], to: [f32; 3]) -> f32 {
        let d = [to[0] - from[0], to[1] - from[1], to[2] - from[2]];
        let len = libm::sqrtf(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
        if len <= 0.0 {
            return 0.0;
        }
        let beyond = self.max_of(|s| {
            (0..3)
                .map(|i| (s.position_m[i] - to[i]) * d[i] / len)
                .sum::<f32>()
        });
        (beyond / len).max(0.0)
    }

    /// Seconds from the trace's first sample until the drone stays within `tol_m` of `to`
    /// (3-D distance) to the end of the trace; `None` if it is not within it at the end.
    pub fn settling_time_s(&self, to: [f32; 3], tol_m: f32) -> Option<f32> {
        let far = |s: &Sample| {
            let e: f32 = (0..3).map(|i| (s.position_m[i] - to[i]).powi(2)).sum();
            libm::sqrtf(e) > tol_m
        };
        let t0 = self.samples.first()?.t_s;
        match self.samples.iter().rposition(far) {
            None => Some(0.0),
            Some(i) if i + 1 < self.samples.len() => Some(self.samples[i + 1].t_s - t0),
            Some(_) => None,
        }
    }
}

/// The flight core, a model drone and a camera on a virtual clock ([module documentation](self)).
pub struct Harness<D: SimulatedDrone = Model> {
    core: FlightCore,
    drone: D,
    fixes: FixParams,
    controller: Option<&'static str>,
    t_us: Micros,
    rng: Rng,
    next_fix_us: Micros,
    in_flight: VecDeque<(Micros, MarkerFix)>,
    fixes_on: bool,
    navdata_on: bool,
    buf: Vec<u8>,
    fix_arrived: Option<Micros>,
    fix_waits_us: Vec<Micros>,
}

impl<D: SimulatedDrone> core::fmt::Debug for Harness<D> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Harness")
            .field("t_us", &self.t_us)
            .field("body", &self.drone.body())
            .field("core", &self.core)
            .finish()
    }
}

/// A registry entry's constructor for a controller type.
fn make<C: Controller + Default + 'static>() -> Box<dyn Controller> {
    Box::new(C::default())
}

impl Harness<Model> {
    /// A harness flying `controller` (registered under its name; [`Harness::take_off`] starts
    /// it), with the default [`HarnessConfig`]. Its type gives the core a fresh instance
    /// (`Default`) at every start, as `start NAME` does onboard.
    pub fn new<C: Controller + Default + 'static>(controller: C) -> Harness {
        let name = controller.name();
        let mut r = Registry::new();
        r.register(name, "the controller under test", make::<C>);
        Harness::with_registry(r, Some(name), HarnessConfig::default())
    }

    /// A harness with the controllers of `registry` (`adis_controllers::registry()`, say), of which
    /// [`Harness::take_off`] starts `controller` (none: the drone hovers on its own loop).
    pub fn with_registry(
        registry: Registry,
        controller: Option<&'static str>,
        cfg: HarnessConfig,
    ) -> Harness {
        let drone = Model::new(cfg.model, &cfg.core);
        Harness::with_drone(drone, registry, controller, cfg.core, cfg.fixes)
    }
}

impl<D: SimulatedDrone> Harness<D> {
    /// A harness flying `drone` (a [`Model`], or a simulator of one's own) with a core of
    /// `core` and the controllers of `registry`, of which [`Harness::take_off`] starts
    /// `controller`; the camera makes `fixes`.
    pub fn with_drone(
        drone: D,
        registry: Registry,
        controller: Option<&'static str>,
        core: CoreConfig,
        fixes: FixParams,
    ) -> Harness<D> {
        Harness {
            core: FlightCore::new(core, registry, 0),
            drone,
            rng: Rng::new(fixes.seed),
            fixes,
            controller,
            t_us: 0,
            next_fix_us: 0,
            in_flight: VecDeque::new(),
            fixes_on: true,
            navdata_on: true,
            buf: vec![0u8; 4096],
            fix_arrived: None,
            fix_waits_us: Vec::new(),
        }
    }

    /// The drone.
    pub fn drone(&self) -> &D {
        &self.drone
    }

    /// The drone, to change it during a test.
    pub fn drone_mut(&mut self) -> &mut D {
        &mut self.drone
    }

    /// For each fix since the last call, the time from its arrival to the core's tick that
    /// used it, µs (how fresh the controller's position is).
    pub fn take_fix_waits_us(&mut self) -> Vec<Micros> {
        core::mem::take(&mut self.fix_waits_us)
    }

    /// Virtual time, µs since the harness started.
    pub fn now_us(&self) -> Micros {
        self.t_us
    }

    /// The flight core (its failsafe, counters, state, ...).
    pub fn core(&self) -> &FlightCore {
        &self.core
    }

    /// The flight core, to feed it what the harness does not.
    pub fn core_mut(&mut self) -> &mut FlightCore {
        &mut self.core
    }

    /// The drone's true state.
    pub fn truth(&self) -> Body {
        self.drone.body()
    }

    /// Whether the camera's fixes reach the core (to test the fix failsafes).
    pub fn set_fixes(&mut self, on: bool) {
        self.fixes_on = on;
    }

    /// Whether navdata reaches the core (to test the navdata failsafes).
    pub fn set_navdata(&mut self, on: bool) {
        self.navdata_on = on;
    }

    /// Sends `action` to the core as the host would, now; the core's answer.
    pub fn act(&mut self, action: &Action) -> AckResult {
        let r = self.core.on_action(self.t_us, action);
        // An emergency goes out in the very next poll, as onboard.
        let out = self.core.poll(self.t_us);
        if !out.at.is_empty() {
            self.drone.on_at_datagram(self.t_us, out.at.as_bytes());
        }
        r
    }

    fn must(&mut self, action: Action) {
        let r = self.act(&action);
        assert_eq!(
            r,
            AckResult::Ok,
            "{action:?} refused at t = {} us",
            self.t_us
        );
    }

    /// Takes off from the floor and starts the controller once the drone hovers (within 10 s
    /// of virtual time: about 3 s). Panics if the core refuses or the drone does not get up.
    pub fn take_off(&mut self) {
        let deadline = self.t_us + 10_000_000;
        while self.core.link_state() != LinkState::Streaming {
            assert!(self.t_us < deadline, "no navdata handshake in 10 s");
            self.step();
        }
        self.must(Action::Takeoff);
        while self.drone.body().phase != ModelPhase::Hovering || self.core.phase() != Phase::Flying
        {
            assert!(
                self.t_us < deadline,
                "not hovering 10 s after take-off: {:?}",
                self.drone.body()
            );
            self.step();
        }
        if let Some(name) = self.controller {
            self.start(name);
        }
    }

    /// `start NAME`. Panics if refused.
    pub fn start(&mut self, name: &str) {
        let name = heapless::String::try_from(name).unwrap_or_default();
        self.must(Action::StartController { name });
    }

    /// `setpoint X Y Z` (heading 0). Panics if refused (outside the flight volume).
    pub fn set_setpoint(&mut self, position_world_m: [f32; 3]) {
        self.set_setpoint_yaw(position_world_m, 0.0);
    }

    /// `setpoint X Y Z YAW`. Panics if refused.
    pub fn set_setpoint_yaw(&mut self, position_world_m: [f32; 3], yaw_rad: f32) {
        self.must(Action::SetSetpoint {
            position_world_m,
            yaw_rad,
        });
    }

    /// `set NAME VALUE`: a parameter for the controller. Panics if refused.
    pub fn set_param(&mut self, name: &str, value: f32) {
        let name = heapless::String::try_from(name).unwrap_or_default();
        self.must(Action::SetParam { name, value });
    }

    /// `land`.
    pub fn land(&mut self) {
        self.must(Action::Land);
    }

    /// Runs `d` of virtual time; the true state at every tick of the core.
    pub fn run_for(&mut self, d: Seconds) -> Trace {
        let end = self.t_us + d.as_micros();
        let mut trace = Trace::default();
        while self.t_us < end {
            if self.step() {
                let b = self.drone.body();
                trace.samples.push(Sample {
                    t_s: self.t_us as f32 * 1e-6,
                    position_m: b.position_m,
                    velocity_m_s: b.velocity_m_s,
                    attitude_rad: [b.roll_rad, b.pitch_rad, b.yaw_rad],
                    phase: b.phase,
                    failsafe: self.core.failsafe(),
                });
            }
        }
        trace
    }

    /// One millisecond; whether the core ticked.
    fn step(&mut self) -> bool {
        const STEP_US: Micros = 1_000;
        self.t_us += STEP_US;
        let t = self.t_us;
        self.drone.advance(t);
        while let Some(n) = self.drone.poll_navdata(t, &mut self.buf) {
            if self.navdata_on {
                if let Some(nav) = self.buf.get(..n).and_then(|b| Navdata::parse(b).ok()) {
                    self.core.on_navdata(t, &nav);
                }
            }
        }
        let f = self.fixes;
        if t >= self.next_fix_us {
            // On the camera's own grid (no drift with the 1 ms steps).
            self.next_fix_us =
                self.next_fix_us.max(t.saturating_sub(f.fix_period_us)) + f.fix_period_us.max(1);
            if self.fixes_on && self.rng.uniform() >= f64::from(f.loss) {
                let fix = self.camera_fix(t);
                self.in_flight.push_back((t + f.fix_latency_us, fix));
            }
        }
        while self.in_flight.front().is_some_and(|(due, _)| *due <= t) {
            if let Some((_, fix)) = self.in_flight.pop_front() {
                self.core.on_fix(t, &fix);
                self.fix_arrived = Some(t);
            }
        }
        if t < self.core.next_deadline() {
            return false;
        }
        if let Some(a) = self.fix_arrived.take() {
            self.fix_waits_us.push(t - a);
        }
        let out = self.core.poll(t);
        if out.wakeup && self.navdata_on {
            self.drone.on_navdata_wakeup(t);
        }
        if !out.at.is_empty() {
            self.drone.on_at_datagram(t, out.at.as_bytes());
        }
        true
    }

    /// What the camera reports of the marker at `t`: its floor projection (eq. 8 in reverse).
    fn camera_fix(&mut self, t: Micros) -> MarkerFix {
        let f = self.fixes;
        let cfg = self.core.config();
        let (marker_height, marker) = (
            cfg.marker_height_m,
            cfg.marker_ids.first().copied().unwrap_or(1),
        );
        let b = self.drone.body();
        let h = b.position_m[2] + marker_height;
        let k = f.camera_height_m / (f.camera_height_m - h);
        let c = f.camera_floor_point_m;
        let mut noise = |sigma: f32| {
            if sigma > 0.0 {
                self.rng.gauss(f64::from(sigma)) as f32
            } else {
                0.0
            }
        };
        let x = c[0] + (b.position_m[0] - c[0]) * k + noise(f.noise_m);
        let y = c[1] + (b.position_m[1] - c[1]) * k + noise(f.noise_m);
        let vx = b.velocity_m_s[0] + noise(f.velocity_noise_m_s);
        let vy = b.velocity_m_s[1] + noise(f.velocity_noise_m_s);
        MarkerFix {
            marker_id: marker,
            timestamp_us: t,
            position_world_m: [x, y, 0.0],
            velocity_world_m_s: [vx, vy, f32::NAN],
            quality: 1.0,
            camera_id: 0,
            camera_height_m: f.camera_height_m,
            camera_floor_point_m: c,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::{Command, Debug, Params, Setpoint, State, Tick};

    #[derive(Debug, Default)]
    struct Hold;
    impl Controller for Hold {
        fn name(&self) -> &'static str {
            "hold"
        }
        fn update(
            &mut self,
            _: Tick,
            _: &State,
            _: &Setpoint,
            _: &Params,
            _: &mut Debug,
        ) -> Command {
            Command::Move {
                roll_rad: 0.0,
                pitch_rad: 0.1,
                vz_m_s: 0.0,
                yaw_rate_rad_s: 0.0,
            }
        }
    }

    #[test]
    fn a_constant_tilt_reaches_the_models_terminal_speed() {
        let mut r = Registry::new();
        r.register("hold", "", make::<Hold>);
        let mut cfg = HarnessConfig::default();
        cfg.core.flight_volume.x_max_m = 100.0; // no fence in the way
        let mut h = Harness::with_registry(r, Some("hold"), cfg);
        h.take_off();
        assert_eq!(h.core().controller_name(), Some("hold"));
        let t = h.run_for(Seconds(10.0));
        // 17.8 sin(0.1) = 1.78 m/s after 10 s at 0.58 /s: within 1 %.
        let v = t.last().velocity_m_s[0];
        assert!((v - 17.8 * libm::sinf(0.1)).abs() < 0.03, "{v}");
        assert!(
            t.samples.len() >= 299 && t.samples.len() <= 301,
            "{}",
            t.samples.len()
        );
        assert_eq!(t.last().phase, ModelPhase::Flying);
    }

    #[test]
    fn no_fixes_hover_then_land_through_the_cores_failsafes() {
        let mut h = Harness::new(Hold);
        h.take_off();
        h.run_for(Seconds(0.5));
        h.set_fixes(false);
        let t = h.run_for(Seconds(1.0));
        assert!(t
            .samples
            .iter()
            .any(|s| s.failsafe == Failsafe::FixStaleHover));
        let t = h.run_for(Seconds(5.0));
        assert_eq!(h.core().failsafe(), Failsafe::FixLostLanding);
        assert_eq!(t.last().phase, ModelPhase::Landed);
    }
}
