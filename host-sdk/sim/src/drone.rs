//! One simulated AR.Drone 2.0, sans-IO: datagrams and time in, datagrams and events out.
//!
//! It reproduces what the stock firmware (`program.elf`) does on the network: navdata to
//! whoever sent the wake-up datagram, bootstrap mode until `general:navdata_demo` is set, 15 Hz
//! demo packets (options of `general:navdata_options`) or 200 Hz full packets, the
//! command-ack bit and its `AT*CTRL=5` reset, AT sequence numbers (lower ignored, 1 resets),
//! the 50 ms COM_WATCHDOG bit and the `general:com_watchdog` landing, REF take-off / land /
//! emergency toggle, FTRIM, CALIB, the config dump, battery drain and VBAT_LOW; and flies the
//! body of [`super::physics`] at 200 Hz with noisy sensors.
//!
//! Deterministic: with the same [`SimParams`] (seed) and the same inputs at the same times, the
//! navdata bytes are identical.

use super::config::ConfigStore;
use super::physics::{self, Body, Params, Profile, Setpoint};
use adis_common::rng::Rng;
use navdata::at::{self, AtError, Command, CtrlMode, Pcmd, PcmdFlags};
use navdata::options::{
    Altitude, ControlState, Demo, EulerAngles, GyrosOffsets, HdvideoStream, KalmanPressure,
    Magneto, PhysMeasures, Pwm, RawMeasures, References, Time, Trims, VisionDetect, Wifi,
    Zimmu3000,
};
use navdata::{DroneState, NavOption, NavdataBuilder};
use std::collections::VecDeque;

/// Physics step, microseconds (200 Hz).
pub const PHYSICS_DT_US: u64 = 5_000;
/// Demo and bootstrap navdata period, microseconds (15 Hz).
pub const DEMO_PERIOD_US: u64 = 66_667;
/// Full navdata period, microseconds (200 Hz).
pub const FULL_PERIOD_US: u64 = 5_000;
/// COM_WATCHDOG is raised after this long without an AT command, microseconds.
pub const COM_WATCHDOG_BIT_US: u64 = 50_000;
/// Height the take-off climbs to, m.
pub const TAKEOFF_HEIGHT_M: f64 = 1.0;
/// What the ultrasound reads when the drone sits on the floor, mm (fixture: 243).
pub const ULTRASOUND_GROUND_MM: f64 = 243.0;
/// Most PCMD commands waiting for their actuation delay (a full queue applies its oldest now).
pub const MAX_PENDING_PCMD: usize = 64;
/// Physics steps of sensor history kept for the navdata delays (5 ms each: 315 ms).
const HISTORY_LEN: usize = 64;
/// Earth's field where the lab is, body-independent: horizontal and downward, milligauss
/// (World Magnetic Model 2020 for central Europe: about 200 mG north, 440 mG down).
const EARTH_FIELD_MG: [f64; 2] = [200.0, 440.0];

/// Optional wind: a mean plus gusts (a first-order Gauss-Markov process).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wind {
    /// Mean wind in the world frame, m/s.
    pub mean_world_m_s: [f64; 3],
    /// Gust standard deviation per axis, m/s.
    pub gust_sigma_m_s: f64,
    /// Gust correlation time, s.
    pub gust_tau_s: f64,
}

/// Everything that makes one simulated drone differ from another.
#[derive(Debug, Clone, PartialEq)]
pub struct SimParams {
    /// Seed of every noise source.
    pub seed: u64,
    /// Where the drone sits at start, world frame, m.
    pub start_position_world_m: [f64; 2],
    /// Heading at start, rad (counter-clockwise from world x).
    pub start_yaw_rad: f64,
    /// Battery charge at start, percent.
    pub battery_percent: f64,
    /// Full-flight battery life, s (about 12 minutes with the 1000 mAh pack).
    pub battery_life_s: f64,
    /// Wind and gusts, if any.
    pub wind: Option<Wind>,
    /// Sensor noise standard deviations: ultrasound, m.
    pub ultrasound_sigma_m: f64,
    /// Velocity estimate noise, m/s.
    pub velocity_sigma_m_s: f64,
    /// Velocity estimate bias per axis, drawn once, standard deviation, m/s.
    pub velocity_bias_sigma_m_s: f64,
    /// Attitude estimate noise, rad.
    pub attitude_sigma_rad: f64,
    /// Whether the magnetometer starts uncalibrated (state bit 18). The real captures
    /// (navdata-bootstrap.bin, navdata-full-fw2.bin) have bit 18 clear, so the default is false.
    pub magneto_needs_calib: bool,
    /// Physical parameters.
    pub physics: Params,
    /// The profile these parameters were made from (for logs).
    pub profile: Profile,
    /// From a PCMD's arrival to the start of its effect, µs (the drone's own part of
    /// tum_ardrone's control delay: 50 ms; the network's part is the network's).
    pub command_delay_us: u64,
    /// How much older the navdata's velocity and altitude are than its attitude, µs
    /// (tum_ardrone: 40 ms).
    pub navdata_xyz_delay_us: u64,
    /// How much older a video frame is than the navdata's attitude, µs (tum_ardrone: 75 ms);
    /// for the video stream.
    pub video_delay_us: u64,
    /// Ultrasound update period, µs (25 Hz: 40 000; 0 = a new reading every packet).
    pub ultrasound_period_us: u64,
    /// Velocity noise growth with height (optical flow measures speed over height), m/s per m.
    pub velocity_sigma_per_m: f64,
    /// Magnetometer noise per axis, milligauss.
    pub magneto_sigma_mg: f64,
    /// Gyro heading drift, a random walk, rad per square-root second.
    pub heading_drift_rad_per_sqrt_s: f64,
    /// Barometric altitude noise, m.
    pub pressure_sigma_m: f64,
    /// Barometric altitude drift, a random walk, m per square-root second.
    pub pressure_drift_m_per_sqrt_s: f64,
    /// Battery drain grows as thrust-over-weight to this power (rotor power goes as thrust^1.5).
    pub battery_load_exponent: f64,
}

impl SimParams {
    /// What a lab's drone does: tum_ardrone's identified dynamics and delays, sensor rates
    /// and noise (docs/protocol/sim.md, each with its source).
    pub fn realistic() -> Self {
        SimParams {
            seed: 1,
            start_position_world_m: [0.0, 0.0],
            start_yaw_rad: 0.0,
            battery_percent: 100.0,
            battery_life_s: 720.0,
            wind: None,
            ultrasound_sigma_m: 0.005,
            velocity_sigma_m_s: 0.02,
            velocity_bias_sigma_m_s: 0.01,
            attitude_sigma_rad: 0.0015,
            magneto_needs_calib: false,
            physics: Params::realistic(),
            profile: Profile::Realistic,
            command_delay_us: 50_000,
            navdata_xyz_delay_us: 40_000,
            video_delay_us: 75_000,
            ultrasound_period_us: 40_000,
            velocity_sigma_per_m: 0.02,
            magneto_sigma_mg: 5.0,
            heading_drift_rad_per_sqrt_s: 0.05f64.to_radians(),
            pressure_sigma_m: 0.1,
            pressure_drift_m_per_sqrt_s: 0.01,
            battery_load_exponent: 1.5,
        }
    }

    /// The simulator's first model: immediate, stiff loops and light noise.
    pub fn ideal() -> Self {
        SimParams {
            ultrasound_sigma_m: 0.004,
            velocity_sigma_m_s: 0.015,
            physics: Params::ideal(),
            profile: Profile::Ideal,
            command_delay_us: 0,
            navdata_xyz_delay_us: 0,
            video_delay_us: 0,
            ultrasound_period_us: 0,
            velocity_sigma_per_m: 0.0,
            magneto_sigma_mg: 0.0,
            heading_drift_rad_per_sqrt_s: 0.0,
            pressure_sigma_m: 0.0,
            pressure_drift_m_per_sqrt_s: 0.0,
            battery_load_exponent: 1.0,
            ..Self::realistic()
        }
    }

    /// The parameters of `profile`.
    pub fn of(profile: Profile) -> Self {
        match profile {
            Profile::Realistic => Self::realistic(),
            Profile::Ideal => Self::ideal(),
        }
    }
}

impl Default for SimParams {
    fn default() -> Self {
        Self::realistic()
    }
}

/// One physics step's sensor truth, for the navdata delays.
#[derive(Debug, Clone, Copy, Default)]
struct Sample {
    velocity_heading_m_s: [f64; 3],
    height_m: f64,
}

/// The flight phase as the firmware's control state reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// On the floor, motors off.
    Landed,
    /// Climbing to the take-off height.
    TakingOff,
    /// Holding position (PCMD without the progressive flag, or no PCMD yet).
    Hovering,
    /// Following progressive PCMD commands.
    Flying,
    /// Descending to the floor.
    Landing,
    /// Motors cut by the emergency toggle.
    Emergency,
}

impl Phase {
    fn control_state(self) -> ControlState {
        match self {
            Phase::Landed => ControlState::Landed,
            Phase::TakingOff => ControlState::TransTakeoff,
            Phase::Hovering => ControlState::Hovering,
            Phase::Flying => ControlState::Flying,
            Phase::Landing => ControlState::TransLanding,
            Phase::Emergency => ControlState::Default,
        }
    }

    fn airborne(self) -> bool {
        matches!(
            self,
            Phase::TakingOff | Phase::Hovering | Phase::Flying | Phase::Landing
        )
    }
}

/// Something worth telling the operator.
#[derive(Debug, Clone, PartialEq)]
pub enum SimEvent {
    /// A navdata client woke the stream up.
    NavdataClient,
    /// The navdata mode changed.
    NavdataMode(&'static str),
    /// The flight phase changed.
    Phase(Phase, Phase),
    /// A configuration key was set.
    Config(String, String),
    /// A malformed AT command (the error).
    Malformed(AtError),
    /// The com watchdog landed the drone.
    ComWatchdogLanding,
    /// The battery landed the drone.
    BatteryLanding,
    /// Flat trim done.
    FlatTrim,
    /// Magnetometer calibration started.
    Calibration,
    /// A LED or flight animation was requested.
    Animation(&'static str, i32),
    /// The configuration dump was requested (AT*CTRL=4).
    ConfigDump,
    /// An AT*CONFIG was ignored: a session is active and no matching CONFIG_IDS preceded it.
    ConfigIgnored(String),
}

impl std::fmt::Display for SimEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SimEvent::NavdataClient => write!(f, "navdata client connected"),
            SimEvent::NavdataMode(m) => write!(f, "navdata mode: {m}"),
            SimEvent::Phase(a, b) => write!(f, "flight phase {a:?} -> {b:?}"),
            SimEvent::Config(k, v) => write!(f, "config {k} = {v}"),
            SimEvent::Malformed(e) => write!(f, "malformed AT command: {e}"),
            SimEvent::ComWatchdogLanding => {
                write!(f, "no AT command for general:com_watchdog: landing")
            }
            SimEvent::BatteryLanding => write!(f, "battery empty: landing"),
            SimEvent::FlatTrim => write!(f, "flat trim"),
            SimEvent::Calibration => write!(f, "magnetometer calibration: yawing 360 degrees"),
            SimEvent::Animation(k, n) => write!(f, "{k} animation {n}"),
            SimEvent::ConfigDump => write!(f, "configuration dump requested"),
            SimEvent::ConfigIgnored(k) => {
                write!(f, "config {k} ignored: no CONFIG_IDS of the active session")
            }
        }
    }
}

/// Counters of what arrived.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    /// AT commands executed.
    pub at_commands: u64,
    /// AT commands ignored for a stale sequence number.
    pub stale: u64,
    /// Malformed AT commands (any parse error).
    pub malformed: u64,
    /// Navdata packets sent.
    pub navdata_sent: u64,
    /// Wake-up datagrams received.
    pub wakeups: u64,
    /// AT*CONFIG commands ignored for want of the active session's CONFIG_IDS.
    pub config_ignored: u64,
}

/// The drone's true state, for cameras and test assertions.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Truth {
    /// Simulation time, s.
    pub t_s: f64,
    /// Position, world frame (x, y on the floor, z up), m.
    pub position_world_m: [f64; 3],
    /// Velocity, world frame, m/s.
    pub velocity_world_m_s: [f64; 3],
    /// Roll (right side down +), rad.
    pub roll_rad: f64,
    /// Pitch (nose down +), rad.
    pub pitch_rad: f64,
    /// Yaw (counter-clockwise from world x), rad.
    pub yaw_rad: f64,
    /// The control state the drone reports.
    pub control_state: &'static str,
    /// Battery charge, percent.
    pub battery_percent: f64,
}

/// A simulated drone.
#[derive(Debug)]
pub struct SimDrone {
    params: SimParams,
    cfg: ConfigStore,
    rng: Rng,
    body: Body,
    t_us: u64,
    phase: Phase,
    pcmd: Pcmd,
    last_ref_emergency: bool,
    last_seq: Option<u32>,
    last_at_us: Option<u64>,
    ack: bool,
    bootstrap: bool,
    demo: bool,
    streaming: bool,
    nav_seq: u32,
    next_nav_us: u64,
    battery: f64,
    velocity_bias: [f64; 3],
    wind_gust: [f64; 3],
    calib_remaining_rad: f64,
    magneto_needs_calib: bool,
    dump_requested: bool,
    config_ids: Option<(String, String, String)>,
    counters: Counters,
    events: VecDeque<SimEvent>,
    pending_pcmd: VecDeque<(u64, Pcmd)>,
    history: [Sample; HISTORY_LEN],
    history_head: usize,
    ultrasound_m: f64,
    next_ultrasound_us: u64,
    heading_drift_rad: f64,
    pressure_drift_m: f64,
}

impl SimDrone {
    /// A landed drone at its start position, configured as a fresh firmware 2.3.3.
    pub fn new(params: SimParams) -> Self {
        let magneto_needs_calib = params.magneto_needs_calib;
        let mut rng = Rng::new(params.seed);
        let velocity_bias = [
            rng.gauss(params.velocity_bias_sigma_m_s),
            rng.gauss(params.velocity_bias_sigma_m_s),
            0.0,
        ];
        let body = Body {
            position_world_m: [
                params.start_position_world_m[0],
                params.start_position_world_m[1],
                0.0,
            ],
            yaw_rad: physics::wrap_pi(params.start_yaw_rad),
            ..Body::default()
        };
        SimDrone {
            battery: params.battery_percent.clamp(0.0, 100.0),
            params,
            cfg: ConfigStore::default(),
            rng,
            body,
            t_us: 0,
            phase: Phase::Landed,
            pcmd: Pcmd::hover(),
            last_ref_emergency: false,
            last_seq: None,
            last_at_us: None,
            ack: false,
            bootstrap: true,
            demo: false,
            streaming: false,
            nav_seq: 0,
            next_nav_us: 0,
            velocity_bias,
            wind_gust: [0.0; 3],
            calib_remaining_rad: 0.0,
            magneto_needs_calib,
            dump_requested: false,
            config_ids: None,
            counters: Counters::default(),
            events: VecDeque::new(),
            pending_pcmd: VecDeque::with_capacity(MAX_PENDING_PCMD),
            history: [Sample::default(); HISTORY_LEN],
            history_head: 0,
            ultrasound_m: 0.0,
            next_ultrasound_us: 0,
            heading_drift_rad: 0.0,
            pressure_drift_m: 0.0,
        }
    }

    /// The parameters this drone was made with.
    pub fn params(&self) -> &SimParams {
        &self.params
    }

    /// The configuration.
    pub fn config(&self) -> &ConfigStore {
        &self.cfg
    }

    /// The flight phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Counters of received and sent traffic.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// Takes the events raised since the last call.
    pub fn drain_events(&mut self) -> impl Iterator<Item = SimEvent> + '_ {
        self.events.drain(..)
    }

    /// Simulation time, microseconds.
    pub fn now_us(&self) -> u64 {
        self.t_us
    }

    /// The true state.
    pub fn truth(&self) -> Truth {
        Truth {
            t_s: self.t_us as f64 * 1e-6,
            position_world_m: self.body.position_world_m,
            velocity_world_m_s: self.body.velocity_world_m_s,
            roll_rad: self.body.roll_rad,
            pitch_rad: self.body.pitch_rad,
            yaw_rad: self.body.yaw_rad,
            control_state: self.phase.control_state().name(),
            battery_percent: self.battery,
        }
    }

    /// A datagram arrived on the navdata port: the stream starts (or restarts) towards its sender.
    pub fn on_navdata_wakeup(&mut self, now_us: u64) {
        self.advance(now_us);
        self.counters.wakeups += 1;
        if !self.streaming {
            self.streaming = true;
            self.next_nav_us = self.t_us;
            self.events.push_back(SimEvent::NavdataClient);
        }
    }

    /// A datagram arrived on the AT port.
    pub fn on_at_datagram(&mut self, now_us: u64, datagram: &[u8]) {
        self.advance(now_us);
        for cmd in at::parse(datagram) {
            match cmd {
                Ok(c) => self.on_command(c.seq, c.command),
                Err(e) => {
                    self.counters.malformed += 1;
                    self.events.push_back(SimEvent::Malformed(e));
                }
            }
        }
    }

    fn on_command(&mut self, seq: u32, command: Command<'_>) {
        // Sequence rules: 1 resets, a lower number than the last is ignored.
        match self.last_seq {
            Some(last) if seq != 1 && seq < last => {
                self.counters.stale += 1;
                return;
            }
            _ => self.last_seq = Some(seq),
        }
        self.counters.at_commands += 1;
        self.last_at_us = Some(self.t_us);
        match command {
            Command::Ref(r) => {
                let emergency_edge = r.emergency() && !self.last_ref_emergency;
                self.last_ref_emergency = r.emergency();
                if emergency_edge {
                    if self.phase == Phase::Emergency {
                        self.set_phase(Phase::Landed);
                    } else {
                        self.set_phase(Phase::Emergency);
                    }
                } else if r.takeoff() {
                    if self.phase == Phase::Landed && self.battery >= 15.0 {
                        self.set_phase(Phase::TakingOff);
                    }
                } else if matches!(
                    self.phase,
                    Phase::TakingOff | Phase::Hovering | Phase::Flying
                ) {
                    self.set_phase(Phase::Landing);
                }
            }
            Command::Pcmd(p) => self.queue_pcmd(p),
            Command::PcmdMag(p) => self.queue_pcmd(Pcmd {
                flags: p.flags,
                roll: p.roll,
                pitch: p.pitch,
                gaz: p.gaz,
                yaw: p.yaw,
            }),
            Command::Ftrim => {
                if self.phase == Phase::Landed {
                    self.events.push_back(SimEvent::FlatTrim);
                }
            }
            Command::Calib { device } => {
                if device == at::CALIB_MAGNETOMETER && self.phase.airborne() {
                    self.calib_remaining_rad = 2.0 * std::f64::consts::PI;
                    self.events.push_back(SimEvent::Calibration);
                }
            }
            Command::Config { key, value } => {
                // Multiconfiguration: once a session is active (custom:session_id set to other
                // than 00000000), a CONFIG counts only after a CONFIG_IDS naming the active
                // session, profile and application; the id keys themselves take the ids of the
                // CONFIG_IDS before them (that is how a client opens a session).
                let active = |k: &str| self.cfg.get(k).unwrap_or("00000000").to_string();
                let session = active("custom:session_id");
                let is_id_key = matches!(
                    key,
                    "custom:session_id" | "custom:profile_id" | "custom:application_id"
                );
                if session != "00000000" && !is_id_key {
                    let ok = self.config_ids.as_ref().is_some_and(|(s, p, a)| {
                        *s == session
                            && *p == active("custom:profile_id")
                            && *a == active("custom:application_id")
                    });
                    if !ok {
                        self.counters.config_ignored += 1;
                        self.events
                            .push_back(SimEvent::ConfigIgnored(key.to_string()));
                        return;
                    }
                }
                self.cfg.set(key, value);
                self.ack = true;
                self.events
                    .push_back(SimEvent::Config(key.to_string(), value.to_string()));
                if key == "general:navdata_demo" {
                    self.bootstrap = false;
                    self.demo = value.eq_ignore_ascii_case("TRUE");
                    self.next_nav_us = self.t_us;
                    self.events.push_back(SimEvent::NavdataMode(if self.demo {
                        "demo (15 Hz)"
                    } else {
                        "full (200 Hz)"
                    }));
                }
            }
            Command::ConfigIds {
                session,
                user,
                application,
            } => {
                self.config_ids = Some((
                    session.to_string(),
                    user.to_string(),
                    application.to_string(),
                ));
            }
            Command::Ctrl { mode, .. } => match mode {
                CtrlMode::ACK => self.ack = false,
                CtrlMode::CFG_GET | CtrlMode::CUSTOM_CFG_GET => {
                    self.dump_requested = true;
                    self.ack = true;
                    self.events.push_back(SimEvent::ConfigDump);
                }
                _ => {}
            },
            Command::Comwdg => {}
            Command::Led { animation, .. } => {
                self.events.push_back(SimEvent::Animation("LED", animation))
            }
            Command::Anim { animation, .. } => self
                .events
                .push_back(SimEvent::Animation("flight", animation)),
        }
    }

    /// A PCMD acts after the command delay (at once without one); the queue is bounded.
    fn queue_pcmd(&mut self, p: Pcmd) {
        if self.params.command_delay_us == 0 {
            self.pcmd = p;
            return;
        }
        if self.pending_pcmd.len() >= MAX_PENDING_PCMD {
            if let Some((_, old)) = self.pending_pcmd.pop_front() {
                self.pcmd = old;
            }
        }
        self.pending_pcmd
            .push_back((self.t_us + self.params.command_delay_us, p));
    }

    /// Takes the pending configuration dump (for TCP 5559), if `AT*CTRL=4` asked for one.
    pub fn take_config_dump(&mut self) -> Option<Vec<u8>> {
        if std::mem::take(&mut self.dump_requested) {
            Some(self.cfg.dump())
        } else {
            None
        }
    }

    fn set_phase(&mut self, to: Phase) {
        if to != self.phase {
            self.events.push_back(SimEvent::Phase(self.phase, to));
            self.phase = to;
        }
    }

    /// When the next packet is due, microseconds; physics runs lazily on every call, so a
    /// runner needs to wake only for this (or for its own outputs).
    pub fn next_deadline_us(&self) -> u64 {
        if self.streaming {
            self.next_nav_us.max(self.t_us)
        } else {
            self.t_us + 100_000
        }
    }

    /// Runs physics up to `now_us` in fixed 5 ms steps.
    pub fn advance(&mut self, now_us: u64) {
        while self.t_us + PHYSICS_DT_US <= now_us {
            self.physics_step();
            self.t_us += PHYSICS_DT_US;
        }
    }

    fn physics_step(&mut self) {
        let dt = PHYSICS_DT_US as f64 * 1e-6;
        while let Some(&(due, p)) = self.pending_pcmd.front() {
            if due > self.t_us {
                break;
            }
            self.pcmd = p;
            self.pending_pcmd.pop_front();
        }
        let euler_max = self.cfg.f64("control:euler_angle_max", 0.209_439_5);
        let vz_max = self.cfg.f64("control:control_vz_max", 700.0) * 1e-3;
        let yaw_max = self.cfg.f64("control:control_yaw", 1.745_329_3);
        let alt_max = self.cfg.f64("control:altitude_max", 3000.0) * 1e-3;
        let watchdog_us = (self.cfg.f64("general:com_watchdog", 2.0) * 1e6) as u64;

        // Safety behaviours of the firmware.
        if self.phase.airborne() && self.phase != Phase::Landing {
            let silent = self
                .last_at_us
                .map_or(u64::MAX, |t| self.t_us.saturating_sub(t));
            if silent > watchdog_us {
                self.events.push_back(SimEvent::ComWatchdogLanding);
                self.set_phase(Phase::Landing);
            } else if self.battery < 5.0 {
                self.events.push_back(SimEvent::BatteryLanding);
                self.set_phase(Phase::Landing);
            }
        }
        let progressive = self.pcmd.flags.contains(PcmdFlags::PROGRESSIVE);
        if matches!(self.phase, Phase::Hovering | Phase::Flying) {
            self.set_phase(if progressive {
                Phase::Flying
            } else {
                Phase::Hovering
            });
        }

        // Inner-loop set-points.
        let v_est = self.velocity_estimate();
        let hold = |v: [f64; 3]| -> (f64, f64) {
            // Velocity damping on the estimate: nose up against forward speed, roll away from
            // sideways speed.
            let k = 0.18;
            (
                (k * v[1]).clamp(-euler_max, euler_max),
                (-k * v[0]).clamp(-euler_max, euler_max),
            )
        };
        let z = self.body.position_world_m[2];
        let mut sp = Setpoint {
            motors_on: self.phase.airborne(),
            ..Setpoint::default()
        };
        match self.phase {
            Phase::Landed | Phase::Emergency => {}
            Phase::TakingOff => {
                (sp.roll_rad, sp.pitch_rad) = hold(v_est);
                let k = self.params.physics.takeoff_gain_per_s;
                sp.vz_m_s = (k * (TAKEOFF_HEIGHT_M - z)).clamp(0.0, 0.8);
                if z >= TAKEOFF_HEIGHT_M - 0.05 {
                    self.set_phase(if progressive {
                        Phase::Flying
                    } else {
                        Phase::Hovering
                    });
                }
            }
            Phase::Hovering => {
                (sp.roll_rad, sp.pitch_rad) = hold(v_est);
            }
            Phase::Flying => {
                let c = |x: f32| f64::from(x).clamp(-1.0, 1.0);
                let c = |x: f32| if x.is_finite() { c(x) } else { 0.0 };
                sp.roll_rad = c(self.pcmd.roll) * euler_max;
                sp.pitch_rad = -c(self.pcmd.pitch) * euler_max;
                let gaz = c(self.pcmd.gaz);
                let down = if gaz < 0.0 {
                    self.params.physics.vz_down_gain
                } else {
                    1.0
                };
                sp.vz_m_s = gaz * vz_max * down;
                sp.yaw_rate_rad_s = -c(self.pcmd.yaw) * yaw_max;
            }
            Phase::Landing => {
                (sp.roll_rad, sp.pitch_rad) = hold(v_est);
                sp.vz_m_s = -0.5;
                if self.body.on_ground() {
                    self.set_phase(Phase::Landed);
                    sp.motors_on = false;
                }
            }
        }
        if z >= alt_max && sp.vz_m_s > 0.0 {
            sp.vz_m_s = (alt_max - z) * 2.0;
        }
        if self.calib_remaining_rad > 0.0 && sp.motors_on {
            let step = 1.0 * dt;
            sp.yaw_rate_rad_s += 1.0;
            self.calib_remaining_rad -= step;
            if self.calib_remaining_rad <= 0.0 {
                self.magneto_needs_calib = false;
            }
        }
        let wind = self.wind_step(dt);
        self.body.step(&self.params.physics, &sp, wind, dt);

        // Battery: full drain over battery_life_s in hover, faster under load (rotor power as
        // thrust^exponent), a twentieth of that on the floor.
        let rate = 100.0 / self.params.battery_life_s.max(1.0);
        let rate = if sp.motors_on {
            rate * self
                .body
                .thrust_ratio
                .max(0.5)
                .powf(self.params.battery_load_exponent.clamp(0.0, 3.0))
        } else {
            rate / 20.0
        };
        self.battery = (self.battery - rate * dt).max(0.0);
        self.sensor_step(dt);
    }

    /// Sensor state of one physics step: the history for the navdata delays, the ultrasound's
    /// sample-and-hold, the drifts.
    fn sensor_step(&mut self, dt: f64) {
        self.history_head = (self.history_head + 1) % HISTORY_LEN;
        let now = Sample {
            velocity_heading_m_s: self.velocity_estimate(),
            height_m: self.body.position_world_m[2],
        };
        if let Some(h) = self.history.get_mut(self.history_head) {
            *h = now;
        }
        let sq = dt.sqrt();
        let hd = self.params.heading_drift_rad_per_sqrt_s * sq;
        if hd > 0.0 && self.phase.airborne() {
            self.heading_drift_rad += self.rng.gauss(hd);
        }
        let pd = self.params.pressure_drift_m_per_sqrt_s * sq;
        if pd > 0.0 {
            self.pressure_drift_m += self.rng.gauss(pd);
        }
        let period = self.params.ultrasound_period_us;
        if period > 0 && self.t_us + PHYSICS_DT_US >= self.next_ultrasound_us {
            let z = self.delayed().height_m;
            self.ultrasound_m = z + self.rng.gauss(self.params.ultrasound_sigma_m);
            self.next_ultrasound_us = self.t_us + PHYSICS_DT_US + period;
        }
    }

    /// The sensor sample `navdata_xyz_delay_us` old.
    fn delayed(&self) -> Sample {
        let back =
            ((self.params.navdata_xyz_delay_us / PHYSICS_DT_US) as usize).min(HISTORY_LEN - 1);
        let i = (self.history_head + HISTORY_LEN - back) % HISTORY_LEN;
        self.history.get(i).copied().unwrap_or_default()
    }

    fn wind_step(&mut self, dt: f64) -> [f64; 3] {
        let Some(w) = self.params.wind else {
            return [0.0; 3];
        };
        let a = (-dt / w.gust_tau_s.max(1e-3)).exp();
        let s = w.gust_sigma_m_s * (1.0 - a * a).sqrt();
        let mut out = w.mean_world_m_s;
        for (i, g) in self.wind_gust.iter_mut().enumerate() {
            *g = a * *g + self.rng.gauss(s);
            if i < 2 {
                out[i] += *g;
            }
        }
        out
    }

    /// The firmware's velocity estimate in the heading frame (forward, left, up), with its bias.
    fn velocity_estimate(&self) -> [f64; 3] {
        let v = self.body.velocity_heading_m_s();
        [
            v[0] + self.velocity_bias[0],
            v[1] + self.velocity_bias[1],
            v[2],
        ]
    }

    fn state_word(&self) -> DroneState {
        let silent = self
            .last_at_us
            .is_none_or(|t| self.t_us.saturating_sub(t) > COM_WATCHDOG_BIT_US);
        let base = DroneState::ALTITUDE
            | DroneState::PIC_VERSION
            | DroneState::ATCODEC_THREAD_ON
            | DroneState::NAVDATA_THREAD_ON
            | DroneState::VIDEO_THREAD_ON
            | DroneState::ACQ_THREAD_ON;
        DroneState(base)
            .with(DroneState::FLY, self.phase.airborne())
            .with(DroneState::CAMERA, !self.bootstrap)
            .with(DroneState::COMMAND, self.ack)
            .with(DroneState::NAVDATA_DEMO, self.demo || self.bootstrap)
            .with(DroneState::NAVDATA_BOOTSTRAP, self.bootstrap)
            .with(DroneState::VBAT_LOW, self.battery < 15.0)
            .with(DroneState::MAGNETO_NEEDS_CALIB, self.magneto_needs_calib)
            .with(DroneState::COM_WATCHDOG, silent)
            .with(DroneState::EMERGENCY, self.phase == Phase::Emergency)
    }

    /// If a navdata packet is due at `now_us`, writes it into `out` and returns its length;
    /// call again until it returns `None` (a caller polling coarsely gets every packet that fell
    /// due, each built at its scheduled time). `out` must hold
    /// [`navdata::packet::MAX_PACKET_LEN`] bytes.
    pub fn poll_navdata(&mut self, now_us: u64, out: &mut [u8]) -> Option<usize> {
        if !self.streaming || now_us < self.next_nav_us {
            self.advance(now_us);
            return None;
        }
        // A host stalled for over a second drops the backlog instead of bursting it.
        if now_us - self.next_nav_us > 1_000_000 {
            self.next_nav_us = now_us;
        }
        self.advance(self.next_nav_us);
        let period = if self.bootstrap || self.demo {
            DEMO_PERIOD_US
        } else {
            FULL_PERIOD_US
        };
        self.next_nav_us += period;
        self.nav_seq = self.nav_seq.wrapping_add(1);
        let n = self.build_navdata(out)?;
        self.counters.navdata_sent += 1;
        Some(n)
    }

    fn build_navdata(&mut self, out: &mut [u8]) -> Option<usize> {
        let mut nav = NavdataBuilder::new(self.state_word(), self.nav_seq);
        if self.bootstrap {
            return nav.emit(out).ok();
        }
        nav.vision_defined = 1;
        let b = self.body;
        let g = |r: &mut Rng, s: f64| r.gauss(s);
        let att_s = self.params.attitude_sigma_rad;
        let roll = b.roll_rad + g(&mut self.rng, att_s);
        let pitch = b.pitch_rad + g(&mut self.rng, att_s);
        let yaw = physics::wrap_pi(b.yaw_rad + g(&mut self.rng, att_s));
        let d = if self.params.navdata_xyz_delay_us > 0 {
            self.delayed()
        } else {
            Sample {
                velocity_heading_m_s: self.velocity_estimate(),
                height_m: b.position_world_m[2],
            }
        };
        let v = d.velocity_heading_m_s;
        let vs =
            self.params.velocity_sigma_m_s + self.params.velocity_sigma_per_m * d.height_m.max(0.0);
        let (vx, vy, vz) = if self.phase.airborne() {
            (
                v[0] + g(&mut self.rng, vs),
                v[1] + g(&mut self.rng, vs),
                v[2] + g(&mut self.rng, vs),
            )
        } else {
            (0.0, 0.0, 0.0)
        };
        let z = d.height_m;
        let us_m = if self.params.ultrasound_period_us > 0 {
            self.ultrasound_m
        } else {
            z + g(&mut self.rng, self.params.ultrasound_sigma_m)
        };
        let us_mm = (us_m * 1000.0).max(ULTRASOUND_GROUND_MM);
        let yaw = physics::wrap_pi(yaw + self.heading_drift_rad);
        let mdeg = 180_000.0 / std::f64::consts::PI;
        let demo = Demo {
            ctrl_state: self.phase.control_state().to_ctrl_state(0),
            battery_percent: self.battery.round() as u32,
            theta_mdeg: (-pitch * mdeg) as f32,
            phi_mdeg: (roll * mdeg) as f32,
            psi_mdeg: (-yaw * mdeg) as f32,
            // 0 on the floor with the motors off (navdata-full-fw2.bin: LANDED, demo altitude
            // 0 while the ultrasound reads 243 mm); the ultrasound otherwise, also while an
            // emergency cut falls.
            altitude_mm: if self.phase.airborne() || !b.on_ground() {
                us_mm.round() as i32
            } else {
                0
            },
            vx_mm_s: (vx * 1000.0) as f32,
            vy_mm_s: (-vy * 1000.0) as f32,
            vz_mm_s: (-vz * 1000.0) as f32,
            detection_camera_type: 3,
            drone_camera_rot: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            drone_camera_trans: [0.0, 0.0, -(us_mm as f32)],
            ..Demo::default()
        };
        let vbat_mv = (9_000.0 + 3_600.0 * self.battery / 100.0
            - if self.phase.airborne() { 300.0 } else { 0.0 })
        .max(0.0) as u32;
        let secs = self.t_us / 1_000_000;
        let micros = (self.t_us % 1_000_000) as u32;
        let f = b.specific_force_body_m_s2;
        let mg = 1000.0 / physics::G_M_S2;
        let deg = 180.0 / std::f64::consts::PI;
        let motor = (b.thrust_ratio * 170.0).clamp(0.0, 255.0) as u8;
        let magneto = self.magneto(demo.psi_mdeg);
        let baro_z = b.position_world_m[2]
            + self.pressure_drift_m
            + g(&mut self.rng, self.params.pressure_sigma_m);
        let all: [NavOption<'static>; 16] = [
            NavOption::Demo(demo),
            NavOption::Time(Time::from_parts(secs as u32, micros)),
            NavOption::RawMeasures(RawMeasures {
                raw_accs: [2048, 2048, 2528],
                vbat_raw_mv: vbat_mv,
                alt_temp_raw_mm: us_mm.round() as i32,
                ..RawMeasures::default()
            }),
            NavOption::PhysMeasures(PhysMeasures {
                accs_temp: 43.0,
                gyro_temp: 380,
                // FRD body frame on the wire: y and z flip from FLU.
                phys_accs_mg: [(f[0] * mg) as f32, (-f[1] * mg) as f32, (-f[2] * mg) as f32],
                phys_gyros_deg_s: [
                    (b.rates_rad_s[0] * deg) as f32,
                    (-b.rates_rad_s[1] * deg) as f32,
                    (-b.rates_rad_s[2] * deg) as f32,
                ],
                ..PhysMeasures::default()
            }),
            NavOption::GyrosOffsets(GyrosOffsets::default()),
            NavOption::EulerAngles(EulerAngles {
                theta_a: demo.theta_mdeg,
                phi_a: demo.phi_mdeg,
            }),
            NavOption::References(References::default()),
            NavOption::Trims(Trims::default()),
            NavOption::Pwm(Pwm {
                motor: [motor; 4],
                ..Pwm::default()
            }),
            NavOption::Altitude(Altitude {
                altitude_vision_mm: us_mm.round() as i32,
                altitude_vz_mm_s: (-vz * 1000.0) as f32,
                altitude_raw_mm: us_mm.round() as i32,
                ..Altitude::default()
            }),
            NavOption::VisionDetect(VisionDetect::default()),
            NavOption::Magneto(magneto),
            NavOption::KalmanPressure(KalmanPressure {
                est_z: baro_z as f32,
                est_zdot: vz as f32,
                ..KalmanPressure::default()
            }),
            NavOption::HdvideoStream(HdvideoStream::default()),
            NavOption::Wifi(Wifi { link_quality: 1 }),
            NavOption::Zimmu3000(Zimmu3000::default()),
        ];
        if self.demo {
            let mask = self.cfg.f64("general:navdata_options", 65537.0) as u32;
            for o in all
                .iter()
                .filter(|o| o.tag() < 32 && mask & (1 << o.tag()) != 0)
            {
                nav.push(*o).ok()?;
            }
        } else {
            for tag in 0..=27u16 {
                match all.iter().find(|o| o.tag() == tag) {
                    Some(o) => nav.push(*o).ok()?,
                    None => nav.push(default_option(tag)?).ok()?,
                }
            }
        }
        nav.emit(out).ok()
    }
}

/// The all-zero option of a tag (full mode sends every option).
impl SimDrone {
    /// The magnetometer: Earth's field in the body frame (FRD on the wire), with noise; the
    /// headings in degrees, the fused one from the navdata's yaw.
    fn magneto(&mut self, psi_mdeg: f32) -> Magneto {
        let b = self.body;
        // North along world x.
        let field_world = [EARTH_FIELD_MG[0], 0.0, -EARTH_FIELD_MG[1]];
        let f = b.world_to_body(field_world);
        let s = self.params.magneto_sigma_mg;
        let mut m = [0.0f32; 3];
        for (o, v) in m.iter_mut().zip([f[0], -f[1], -f[2]]) {
            *o = (v + self.rng.gauss(s)) as f32;
        }
        // The magnetic heading (clockwise, as the navdata's psi): the true one with the
        // heading noise the field noise gives.
        let true_heading_deg = -b.yaw_rad.to_degrees();
        let noise_deg = if s > 0.0 {
            (s / EARTH_FIELD_MG[0]).to_degrees()
        } else {
            0.0
        };
        Magneto {
            mx: (m[0] / 2.0) as i16,
            my: (m[1] / 2.0) as i16,
            mz: (m[2] / 2.0) as i16,
            magneto_raw_mg: m,
            magneto_rectified: m,
            heading_unwrapped: (true_heading_deg + self.rng.gauss(noise_deg)) as f32,
            heading_gyro_unwrapped: psi_mdeg / 1000.0,
            heading_fusion_unwrapped: psi_mdeg / 1000.0,
            magneto_calibration_ok: u8::from(!self.magneto_needs_calib),
            ..Magneto::default()
        }
    }
}

fn default_option(tag: u16) -> Option<NavOption<'static>> {
    use navdata::options as o;
    Some(match tag {
        8 => NavOption::RcReferences(o::RcReferences::default()),
        11 => NavOption::VisionRaw(o::VisionRaw::default()),
        12 => NavOption::VisionOf(o::VisionOf::default()),
        13 => NavOption::Vision(o::Vision::default()),
        14 => NavOption::VisionPerf(o::VisionPerf::default()),
        15 => NavOption::TrackersSend(o::TrackersSend::default()),
        17 => NavOption::Watchdog(o::Watchdog::default()),
        18 => NavOption::AdcDataFrame(o::AdcDataFrame::default()),
        19 => NavOption::VideoStream(o::VideoStream::default()),
        20 => NavOption::Games(o::Games::default()),
        21 => NavOption::PressureRaw(o::PressureRaw::default()),
        23 => NavOption::WindSpeed(o::WindSpeed::default()),
        _ => return None,
    })
}
