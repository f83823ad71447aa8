//! The flight core: every decision of the firmware, sans-IO.
//!
//! The `adis-fw` binary (and `adis fly` on a host, and the simulator tests) feed it navdata
//! packets, verified position fixes, host commands and the time, and send what [`FlightCore::poll`]
//! returns: AT commands for `program.elf`, a wake-up datagram for its navdata port, telemetry
//! for the host. It never reads a clock or touches a socket, so a test runs exactly the loop the
//! drone runs.
//!
//! ```text
//! navdata (5554) --on_navdata-->  +------------+ --poll--> AT batch (5556), wake-up (5554)
//! fixes (link)   --on_fix------>  | FlightCore | --poll--> telemetry (link)
//! commands       --on_action--->  +------------+ <-- 30 Hz deadlines (no drift)
//! ```
//!
//! Failsafes (each reported in telemetry): while a controller runs, a fix older than 500 ms
//! means hover in place and older than 2 s means land; navdata silent 500 ms means re-request
//! it (wake-up and configuration again), 2 s means land; battery below the threshold means
//! land; a NaN, infinite or out-of-range controller command means hover for that tick; a
//! controller that panics is caught, stopped and reported (the drone hovers, `ControllerFault`);
//! a command that would carry the drone out of its flight volume is replaced by hover for that
//! tick. An emergency request goes out in the very next poll, whatever else is happening.
//!
//! The flight volume ([`CoreConfig::flight_volume`]) bounds every set-point: one outside it, or
//! not finite, is refused with `OutsideFlightVolume`, whatever path it came by (console, link,
//! boot configuration).

use crate::controller::{
    to_pcmd, Command as CtlCommand, Controller, Debug, Limits, Params, Phase, Setpoint, State, Tick,
};
use crate::fixtime::{AgeMode, AltitudeHistory, FixClock, ServerClock};
use crate::height;
use crate::registry::Registry;
pub use adis_common::volume::{FlightVolume, Horizon};

/// Telemetry lists the compiled-in controllers in one message of this many (and the first).
pub const CONTROLLERS_EVERY: u64 = 10;
use crate::stats::LoopStats;
use navdata::at::{AtCommand, Batch, Command, CtrlMode, Pcmd, PcmdFlags, RefFlags, Sequencer};
use navdata::link::{
    AckResult, Action, Failsafe, FlightPhase, MarkerFix, RejectReason, Telemetry, TimeReply,
    TimeRequest,
};
use navdata::options::ControlState;
use navdata::si::{self, AttitudeFlu};
use navdata::{DroneState, Navdata};

/// Microseconds on the caller's monotonic clock.
pub type Micros = u64;

/// The core's configuration (from the firmware's config file).
#[derive(Debug, Clone, PartialEq)]
pub struct CoreConfig {
    /// This drone's id in telemetry.
    pub drone_id: u16,
    /// Marker ids this drone carries; fixes for other ids are ignored.
    pub marker_ids: heapless::Vec<u16, 8>,
    /// Height of the marker above the altimeter's zero, m.
    pub marker_height_m: f32,
    /// Added to the drone's yaw to get the world yaw, rad.
    pub yaw_offset_rad: f32,
    /// Command limits (the drone's euler_angle_max, control_vz_max, control_yaw).
    pub limits: Limits,
    /// Ask for full 200 Hz navdata (else 15 Hz demo).
    pub full_navdata: bool,
    /// Loop period, us (33 333: 30 Hz).
    pub tick_us: Micros,
    /// Fix age beyond which a running controller is replaced by hover, us.
    pub fix_hover_after_us: Micros,
    /// Fix age beyond which the drone lands, us.
    pub fix_land_after_us: Micros,
    /// Navdata silence after which it is re-requested, us.
    pub navdata_rerequest_after_us: Micros,
    /// Navdata silence after which the drone lands, us.
    pub navdata_land_after_us: Micros,
    /// Battery charge below which the drone lands, percent.
    pub battery_land_percent: f32,
    /// Telemetry every this many ticks (3: 10 Hz).
    pub telemetry_every: u32,
    /// A fix that arrives more than this much later than the fastest recent fix is refused
    /// (held up on the network or replayed from a queue: [`crate::fixtime`]), us.
    pub fix_max_delay_us: Micros,
    /// With an estimate of the server's clock (the link's time exchange,
    /// [`crate::fixtime::ServerClock`]), a fix older than this (now − its capture time mapped
    /// to the core's clock) is refused, us; the relative bound above is then not used.
    pub fix_max_age_us: Micros,
    /// Lock the tick's phase to the fix stream, so that a fix reaches the controller
    /// [`CoreConfig::fix_lock_after_us`] after it arrives instead of waiting up to a period.
    pub fix_phase_lock: bool,
    /// Where the locked tick runs after a fix's arrival, us (room for a little jitter).
    pub fix_lock_after_us: Micros,
    /// With the lock, a fix that comes within a period / [`PHASE_SLEW_DIVISOR`] before its
    /// tick's slot runs that tick at once ([`FlightCore::next_deadline`]).
    pub fix_early_tick: bool,
    /// The box every set-point must lie in and the supervisor keeps the drone in.
    pub flight_volume: FlightVolume,
}

/// How far ahead the supervisor looks to keep a flying drone in its flight volume: the
/// command acts for 0.15 s (a tick, the fix's age, the link, and the drone's own 50 ms from a
/// PCMD to its effect: tum_ardrone's identified delay), then the drone keeps its speed
/// for 0.8 s (its own hover loop taking over, the attitude's response) and brakes at
/// 1.5 m/s² (the AR.Drone's hover tilts up to its 12 degree limit, about 2 m/s²; taken lower
/// to stay short of the wall).
pub const FENCE_HORIZON: Horizon = Horizon {
    cmd_s: 0.15,
    stop_s: 0.8,
    brake_m_s2: 1.5,
};

/// The longest panic message a controller fault keeps, bytes.
pub const MAX_FAULT_MESSAGE: usize = 160;

/// A controller that panicked: what the console's `status` shows (telemetry says
/// `Failsafe::ControllerFault`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ControllerFault {
    /// The controller's name.
    pub controller: &'static str,
    /// Where it panicked: `start` (constructor or `reset`) or `update`.
    pub during: &'static str,
    /// Its tick number then ([`Tick::n`]).
    pub tick: u64,
    /// The core's time then, us.
    pub at_us: Micros,
    /// The panic message, at most [`MAX_FAULT_MESSAGE`] bytes (cut at a character boundary).
    pub message: String,
}

impl core::fmt::Display for ControllerFault {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "controller {} panicked in {} at tick {} (t = {:.3} s): {}",
            self.controller,
            self.during,
            self.tick,
            self.at_us as f64 * 1e-6,
            self.message
        )
    }
}

/// The message of a caught panic, bounded.
fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    let text = if let Some(s) = payload.downcast_ref::<&'static str>() {
        s
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.as_str()
    } else {
        "(a panic without a message)"
    };
    let mut end = text.len().min(MAX_FAULT_MESSAGE);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    text.get(..end).unwrap_or("").to_string()
}

/// Runs `f` (a call into controller code), catching a panic: its message on `Err`. The same
/// in the simulator and on the drone (the firmware's profile unwinds: docs/decisions.md).
fn guarded<R>(f: impl FnOnce() -> R) -> Result<R, String> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).map_err(|p| panic_message(&*p))
}

/// Drops a controller, catching a panic in its `Drop` (there is nothing left to stop).
fn drop_guarded(c: Box<dyn Controller>) {
    let _ = guarded(move || drop(c));
}

/// The most the phase lock moves one tick's slot, as a fraction of the period, and how long
/// before its slot a fresh fix may run the tick (1/8: a 30 Hz loop's periods stay within
/// 29.2-41.7 ms while it locks, and within 29.2-37.5 ms once locked).
pub const PHASE_SLEW_DIVISOR: Micros = 8;

/// The fix stream the tick locks to must run at the loop's rate within 1/20 (5 %).
pub const LOCK_RATE_TOLERANCE_DIVISOR: i64 = 20;

impl Default for CoreConfig {
    fn default() -> Self {
        CoreConfig {
            drone_id: 1,
            marker_ids: heapless::Vec::from_slice(&[1]).unwrap_or_default(),
            marker_height_m: 0.0,
            yaw_offset_rad: 0.0,
            limits: Limits::default(),
            full_navdata: true,
            tick_us: 33_333,
            fix_hover_after_us: 500_000,
            fix_land_after_us: 2_000_000,
            navdata_rerequest_after_us: 500_000,
            navdata_land_after_us: 2_000_000,
            battery_land_percent: 10.0,
            telemetry_every: 3,
            fix_max_delay_us: 150_000,
            fix_max_age_us: 150_000,
            fix_phase_lock: true,
            fix_lock_after_us: 1_000,
            fix_early_tick: true,
            flight_volume: FlightVolume::default(),
        }
    }
}

/// The navdata handshake with `program.elf`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkState {
    /// No navdata yet: send wake-ups.
    Waiting,
    /// Navdata arrives in bootstrap mode (or was lost): send the navdata_demo configuration.
    Configuring,
    /// The drone acknowledged: send AT*CTRL=5 until the ack bit clears.
    Acking,
    /// Configured navdata flows.
    Streaming,
}

/// What one poll asks the binary to send.
#[derive(Debug, Clone, Default)]
pub struct Output {
    /// AT commands for the drone's port 5556 (empty: send nothing).
    pub at: Batch,
    /// Send a wake-up datagram (`01 00 00 00`) to the drone's port 5554.
    pub wakeup: bool,
    /// Telemetry for the host.
    pub telemetry: Option<Telemetry>,
    /// A `TimeRequest` for the server's fix socket (where the fixes come from), in the
    /// session held with it.
    pub time_request: Option<TimeRequest>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Fix {
    position_world_m: [f32; 3],
    velocity_world_m_s: [f32; 3],
    t_us: Micros,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct NavSnapshot {
    state: DroneState,
    control: ControlState,
    altitude_m: f32,
    attitude: AttitudeFlu,
    velocity_body_m_s: [f32; 3],
    battery_percent: f32,
}

/// Counters of what the core saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CoreCounters {
    /// Navdata packets taken in.
    pub navdata: u64,
    /// Fixes used.
    pub fixes: u64,
    /// Fixes for another drone's markers.
    pub fixes_foreign: u64,
    /// Fixes that could not be height-corrected.
    pub fixes_rejected: u64,
    /// Fixes refused as too late (more than `fix_max_delay_us` behind the fastest).
    pub fixes_late: u64,
    /// Fixes refused as too old by the server clock's estimate (older than
    /// `fix_max_age_us`).
    pub fixes_old: u64,
    /// Fixes judged by the server clock's estimate (the rest: relatively).
    pub fixes_absolute: u64,
    /// `TimeReply`s taken into the clock estimate, and refused by it.
    pub time_samples: [u64; 2],
    /// Controller commands refused (NaN, infinite, out of range).
    pub controller_faults: u64,
    /// Controller panics caught (each stopped its controller).
    pub controller_panics: u64,
    /// Set-points refused as outside the flight volume.
    pub setpoints_outside: u64,
    /// Ticks whose controller command was replaced by hover at the flight volume's edge.
    pub fence_holds: u64,
    /// Navdata re-requests.
    pub rerequests: u64,
}

/// The flight core.
pub struct FlightCore {
    cfg: CoreConfig,
    registry: Registry,
    seq: Sequencer,
    link: LinkState,
    last_nav_us: Option<Micros>,
    link_since_us: Micros,
    nav: Option<NavSnapshot>,
    altitudes: AltitudeHistory,
    fix: Option<Fix>,
    fix_clock: FixClock,
    server_clock: ServerClock,
    /// When the last fix (of any marker) arrived: the server is asked for the time while its
    /// fixes come (for [`ServerClock::ASK_WHILE_US`] after the last).
    last_fix_seen_us: Option<Micros>,
    /// The tick deadline the phase lock last set (it moves each tick at most once).
    locked_deadline: Option<Micros>,
    /// When the last fix that the lock saw arrived.
    last_fix_arrival_us: Option<Micros>,
    /// When the oldest fix that no tick has used yet arrived (the early tick's trigger, and
    /// [`LoopStats`]' fix wait).
    fix_unused_since_us: Option<Micros>,
    /// How far the fix stream's period is from the loop's, us per period: a running mean
    /// over about 8 fixes (single arrivals jitter; their mean tells the stream's rate).
    stream_period_error_us: i64,
    /// Intervals that went into it (the lock waits for 8).
    stream_intervals: u32,
    /// The smoothed time the next fix is expected (core time, us): the stream's phase.
    stream_next_us: Option<i64>,
    /// Running mean of how far arrivals fall from that expectation, us (their jitter).
    stream_jitter_us: i64,
    want_fly: bool,
    emergency_since: Option<(Micros, bool)>,
    trim: bool,
    controller: Option<Box<dyn Controller>>,
    /// The running controller's name, read once when it started.
    controller_label: Option<&'static str>,
    controller_ticks: u64,
    /// The last controller panic.
    last_fault: Option<ControllerFault>,
    /// The axes the supervisor held the drone on at the last tick (bit 0 x, 1 y, 2 z).
    fence_axes: u8,
    setpoint: Setpoint,
    params: Params,
    debug: Debug,
    failsafe: Failsafe,
    next_tick_us: Micros,
    ticks: u64,
    /// Telemetry messages produced (every [`CONTROLLERS_EVERY`]th lists the controllers).
    telemetry_sent: u64,
    stats: LoopStats,
    /// Period p50/p99 for telemetry, refreshed once a second (a percentile scans the histogram).
    period_pct_us: (u32, u32),
    counters: CoreCounters,
}

impl core::fmt::Debug for FlightCore {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("FlightCore")
            .field("link", &self.link)
            .field("phase", &self.phase())
            .field("controller", &self.controller_name())
            .field("failsafe", &self.failsafe)
            .finish_non_exhaustive()
    }
}

/// Standard gravity, m/s².
const G: f32 = 9.806_65;

/// The world acceleration a [`CtlCommand::Move`] asks for (x, y from the tilt at the drone's
/// heading, z: the vertical speed's sign is enough for the supervisor), m/s².
fn command_accel(state: &State, roll_rad: f32, pitch_rad: f32, vz_m_s: f32) -> [f32; 3] {
    // Nose down (pitch +) accelerates forward, right side down (roll +) to the right.
    let fwd = G * libm::tanf(pitch_rad);
    let left = -G * libm::tanf(roll_rad);
    let yaw = state.attitude.yaw_rad;
    let (s, c) = (libm::sinf(yaw), libm::cosf(yaw));
    [c * fwd - s * left, s * fwd + c * left, vz_m_s]
}

fn flight_phase(p: Phase) -> FlightPhase {
    match p {
        Phase::Landed => FlightPhase::Landed,
        Phase::TakingOff => FlightPhase::TakingOff,
        Phase::Flying => FlightPhase::Flying,
        Phase::Landing => FlightPhase::Landing,
        Phase::Emergency => FlightPhase::Emergency,
    }
}

impl FlightCore {
    /// A core whose first tick is at `now`.
    pub fn new(cfg: CoreConfig, registry: Registry, now: Micros) -> Self {
        // The first set-point: 1 m over the origin, moved into the volume if it is not in.
        let home = cfg.flight_volume.clamp([0.0, 0.0, 1.0]);
        FlightCore {
            cfg,
            registry,
            seq: Sequencer::new(),
            link: LinkState::Waiting,
            last_nav_us: None,
            link_since_us: now,
            nav: None,
            altitudes: AltitudeHistory::new(),
            fix: None,
            fix_clock: FixClock::new(),
            server_clock: ServerClock::new(),
            last_fix_seen_us: None,
            locked_deadline: None,
            last_fix_arrival_us: None,
            fix_unused_since_us: None,
            stream_period_error_us: 0,
            stream_intervals: 0,
            stream_next_us: None,
            stream_jitter_us: 0,
            want_fly: false,
            emergency_since: None,
            trim: false,
            controller: None,
            controller_label: None,
            controller_ticks: 0,
            last_fault: None,
            fence_axes: 0,
            setpoint: Setpoint {
                position_world_m: home,
                yaw_rad: 0.0,
            },
            params: Params::default(),
            debug: Debug::default(),
            failsafe: Failsafe::None,
            next_tick_us: now,
            ticks: 0,
            telemetry_sent: 0,
            stats: LoopStats::default(),
            period_pct_us: (0, 0),
            counters: CoreCounters::default(),
        }
    }

    /// The navdata handshake state.
    pub fn link_state(&self) -> LinkState {
        self.link
    }

    /// The active failsafe.
    pub fn failsafe(&self) -> Failsafe {
        self.failsafe
    }

    /// The running controller's name.
    pub fn controller_name(&self) -> Option<&'static str> {
        self.controller.as_ref().and(self.controller_label)
    }

    /// The last controller panic caught (kept after a new controller starts, for `status`).
    pub fn last_fault(&self) -> Option<&ControllerFault> {
        self.last_fault.as_ref()
    }

    /// The axes the supervisor held the drone on at the edge of its flight volume at the last
    /// tick: bit 0 x, bit 1 y, bit 2 z (0: none).
    pub fn fence_axes(&self) -> u8 {
        self.fence_axes
    }

    /// Records a panic of the running controller `name` and stops it: the drone hovers.
    fn controller_panicked(
        &mut self,
        now: Micros,
        name: &'static str,
        during: &'static str,
        message: String,
    ) {
        self.counters.controller_panics += 1;
        self.failsafe = Failsafe::ControllerFault;
        self.debug.clear();
        if let Some(c) = self.controller.take() {
            drop_guarded(c);
        }
        self.controller_label = None;
        let tick = self.controller_ticks.saturating_sub(1);
        // Telemetry has no text field: its debug values carry the tick of the panic (until a
        // controller runs again); the message is in `status`.
        self.debug.publish("panic_tick", tick as f32);
        self.last_fault = Some(ControllerFault {
            controller: name,
            during,
            tick,
            at_us: now,
            message,
        });
    }

    /// The compiled-in controllers.
    pub fn registry(&self) -> &Registry {
        &self.registry
    }

    /// Loop timing statistics.
    pub fn stats(&self) -> &LoopStats {
        &self.stats
    }

    /// Counters.
    pub fn counters(&self) -> CoreCounters {
        self.counters
    }

    /// The parameters set from the host.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// The current set-point.
    pub fn setpoint(&self) -> Setpoint {
        self.setpoint
    }

    /// The configuration.
    pub fn config(&self) -> &CoreConfig {
        &self.cfg
    }

    /// The flight phase from the drone's control state (landed before any navdata).
    pub fn phase(&self) -> Phase {
        let Some(n) = self.nav else {
            return Phase::Landed;
        };
        if n.state.emergency() {
            return Phase::Emergency;
        }
        match n.control {
            ControlState::TransTakeoff => Phase::TakingOff,
            ControlState::Flying
            | ControlState::Hovering
            | ControlState::TransGotofix
            | ControlState::TransLooping => Phase::Flying,
            ControlState::TransLanding => Phase::Landing,
            _ if n.state.flying() => Phase::Flying,
            _ => Phase::Landed,
        }
    }

    /// When the next tick is due: its slot, or sooner for a fresh fix ([`FlightCore::early_tick_at`]).
    pub fn next_deadline(&self) -> Micros {
        match self.early_tick_at() {
            Some(t) => t.min(self.next_tick_us),
            None => self.next_tick_us,
        }
    }

    /// Whether the tick is locked to the fix stream: the lock is on and the stream runs at the
    /// loop's rate (8 intervals seen, within 1/[`LOCK_RATE_TOLERANCE_DIVISOR`]).
    fn stream_locked(&self) -> bool {
        let t = self.cfg.tick_us as i64;
        self.cfg.fix_phase_lock
            && self.stream_intervals >= 8
            && self.stream_period_error_us.abs() <= t / LOCK_RATE_TOLERANCE_DIVISOR
    }

    /// When the locked tick runs for a fix that no tick has used yet: at once, if the fix came
    /// in the last period / [`PHASE_SLEW_DIVISOR`] before the tick's slot (its window), else
    /// when that window opens; never sooner than a period minus the window after the last tick,
    /// so the periods stay within 7/8 and 9/8 of the nominal one and there is one tick per slot.
    /// A fix that came more than half a period before the slot (it was late for the previous
    /// tick) does not move it: the next fix of the stream is on its way. `None`: the slot.
    fn early_tick_at(&self) -> Option<Micros> {
        let arrived = self.fix_unused_since_us?;
        if !self.cfg.fix_early_tick || !self.stream_locked() {
            return None;
        }
        let (slot, t) = (self.next_tick_us, self.cfg.tick_us);
        if arrived.saturating_add(t / 2) < slot {
            return None;
        }
        let window = t / PHASE_SLEW_DIVISOR;
        let opens = slot
            .saturating_sub(window)
            .max(self.stats.last_tick_us().map_or(0, |l| l + t - window));
        Some(opens.max(arrived))
    }

    /// A navdata packet from `program.elf`.
    pub fn on_navdata(&mut self, now: Micros, nav: &Navdata<'_>) {
        self.counters.navdata += 1;
        self.last_nav_us = Some(now);
        let st = nav.state;
        let prev = self.nav;
        let mut snap = prev.unwrap_or(NavSnapshot {
            state: st,
            control: ControlState::Landed,
            altitude_m: 0.0,
            attitude: AttitudeFlu::default(),
            velocity_body_m_s: [0.0; 3],
            battery_percent: 100.0,
        });
        snap.state = st;
        if let Some(d) = nav.demo() {
            let s = si::demo(&d);
            snap.control = d.control_state();
            snap.altitude_m = s.altitude_m;
            snap.attitude = s.attitude;
            snap.velocity_body_m_s = s.velocity_body_flu_m_s;
            snap.battery_percent = s.battery_percent;
        }
        self.nav = Some(snap);
        self.altitudes.record(now, snap.altitude_m);
        // The handshake.
        self.link = match self.link {
            _ if st.navdata_bootstrap() => LinkState::Configuring,
            LinkState::Waiting => {
                if self.demo_mode_matches(st) {
                    LinkState::Streaming
                } else {
                    LinkState::Configuring
                }
            }
            LinkState::Configuring if st.command_ack() => LinkState::Acking,
            LinkState::Acking if !st.command_ack() => LinkState::Streaming,
            l => l,
        };
        if let Some((_, was)) = self.emergency_since {
            if st.emergency() != was {
                self.emergency_since = None; // the toggle took effect
            }
        }
        if matches!(self.failsafe, Failsafe::NavdataStaleRerequest) {
            self.failsafe = Failsafe::None;
        }
    }

    fn demo_mode_matches(&self, st: DroneState) -> bool {
        st.navdata_demo() != self.cfg.full_navdata
    }

    /// A verified position fix for one marker (from the localization server), arrived at
    /// `now`. Its capture time is estimated on the core's clock ([`crate::fixtime`]): a fix
    /// too late is refused, eq. 8 takes the altitude the drone had at the capture time, the
    /// fix's age counts from it, and the tick's phase moves towards the fix stream.
    pub fn on_fix(&mut self, now: Micros, fix: &MarkerFix) {
        self.last_fix_seen_us = Some(now);
        if !self.cfg.marker_ids.contains(&fix.marker_id) {
            self.counters.fixes_foreign += 1;
            return;
        }
        let restarts = self.fix_clock.restarts();
        let timing = self
            .fix_clock
            .observe(now, fix.timestamp_us, self.cfg.fix_max_delay_us);
        if self.fix_clock.restarts() != restarts {
            // The server's clock jumped back: a new server, whose clock the estimate is not.
            self.server_clock.reset();
        }
        let captured_us = match self.server_clock.to_core(now, fix.timestamp_us) {
            Some(captured) => {
                // Absolute: the capture time on the core's clock by the time exchange (one
                // mapped into the future, within the estimate's error, is taken as now).
                self.counters.fixes_absolute += 1;
                if now.saturating_sub(captured) > self.cfg.fix_max_age_us {
                    self.counters.fixes_old += 1;
                    return;
                }
                captured.min(now)
            }
            None => {
                if timing.excess_delay_us > self.cfg.fix_max_delay_us {
                    self.counters.fixes_late += 1;
                    return;
                }
                timing.captured_us
            }
        };
        let timing = crate::fixtime::FixTiming {
            captured_us,
            excess_delay_us: timing.excess_delay_us,
        };
        let altitude = self
            .altitudes
            .at(timing.captured_us)
            .unwrap_or_else(|| self.nav.map_or(0.0, |n| n.altitude_m));
        let h = altitude + self.cfg.marker_height_m;
        let p1 = [fix.position_world_m[0], fix.position_world_m[1]];
        match height::correct(p1, h, fix.camera_height_m, fix.camera_floor_point_m) {
            Ok([x, y]) => {
                self.counters.fixes += 1;
                self.fix = Some(Fix {
                    position_world_m: [x, y, altitude],
                    velocity_world_m_s: fix.velocity_world_m_s,
                    t_us: timing.captured_us,
                });
                if matches!(self.failsafe, Failsafe::FixStaleHover) {
                    self.failsafe = Failsafe::None;
                }
                self.fix_unused_since_us.get_or_insert(now);
                self.lock_phase(now);
            }
            Err(_) => self.counters.fixes_rejected += 1,
        }
    }

    /// Moves the next tick towards `fix_lock_after_us` (plus the stream's jitter) after the
    /// fix stream's expected arrival, for a fix that arrived at `now`, by
    /// at most a period / [`PHASE_SLEW_DIVISOR`], once per tick, the shorter way round (a fix
    /// just after a tick delays the next one a little rather than pulling it a period early).
    ///
    /// Only a stream at the loop's rate moves it: the times between fixes, counted in whole
    /// periods (fixes get lost), must on average be the loop's period within
    /// [`LOCK_RATE_TOLERANCE_DIVISOR`]; a lab streaming at another rate leaves the loop on its
    /// own grid.
    fn lock_phase(&mut self, now: Micros) {
        let d = self.next_tick_us;
        let t = self.cfg.tick_us as i64;
        if t <= 0 {
            return;
        }
        // Several fixes of one datagram arrive together: the first one counts.
        if let Some(prev) = self.last_fix_arrival_us {
            let gap = now.saturating_sub(prev) as i64;
            if gap < t / 2 {
                return;
            }
            let periods = (gap + t / 2) / t;
            // A gap of many periods (the stream paused) says nothing of its rate.
            if periods <= 4 {
                let e = (gap - periods * t) / periods;
                self.stream_intervals = self.stream_intervals.saturating_add(1);
                // The first 8 intervals: their plain mean; then a running one.
                let k = i64::from(self.stream_intervals.min(8));
                self.stream_period_error_us += (e - self.stream_period_error_us) / k;
            }
        }
        self.last_fix_arrival_us = Some(now);
        // The stream's phase: where this fix was expected (the previous expectation moved by
        // whole periods to the nearest), smoothed over about 8 fixes, so one late or early
        // arrival does not drag the tick; and the arrivals' spread around it.
        let a = now as i64;
        // The stream's own period (a 30.3 Hz camera is not the loop's 30 Hz).
        let tp = (t + self.stream_period_error_us).max(1);
        let expected = match self.stream_next_us {
            Some(p) => {
                let k = (a - p + tp / 2).div_euclid(tp);
                let p = p + k * tp;
                let dev = a - p;
                self.stream_jitter_us += (dev.abs() - self.stream_jitter_us) / 8;
                p + dev / 8
            }
            None => a,
        };
        self.stream_next_us = Some(expected + tp);
        if !self.stream_locked() || self.locked_deadline == Some(d) || d <= now {
            return;
        }
        let slew = t / PHASE_SLEW_DIVISOR as i64;
        // The tick runs `fix_lock_after_us` plus twice the arrivals' spread after the
        // expected arrival (at most a quarter period): a fix a little late still makes it.
        let lead = (self.cfg.fix_lock_after_us as i64 + 2 * self.stream_jitter_us).min(t / 4);
        let mut err = (d as i64 - (expected + lead)).rem_euclid(t);
        if err > t / 2 {
            err -= t;
        }
        let shift = err.clamp(-slew, slew);
        let moved = (d as i64 - shift).max(now as i64);
        self.next_tick_us = u64::try_from(moved).unwrap_or(d);
        self.locked_deadline = Some(self.next_tick_us);
    }

    /// The fix-clock estimate (offset of the server's clock, restarts).
    pub fn fix_clock(&self) -> &FixClock {
        &self.fix_clock
    }

    /// The time exchange's estimate of the server's clock.
    pub fn server_clock(&self) -> &ServerClock {
        &self.server_clock
    }

    /// How fixes are judged at `now`: by the time exchange's estimate, or relatively.
    pub fn fix_age_mode(&self, now: Micros) -> AgeMode {
        if self.server_clock.estimate(now).is_some() {
            AgeMode::Absolute
        } else {
            AgeMode::Relative
        }
    }

    /// A `TimeReply` from the server's fix socket (an answer of the session held with it:
    /// `Delivery::Reply`), of the server run `epoch` (the reply header's), arrived at `now`.
    pub fn on_time_reply(&mut self, now: Micros, epoch: u64, reply: &TimeReply) {
        match self.server_clock.reply(now, epoch, reply) {
            Ok(()) => self.counters.time_samples[0] += 1,
            Err(_) => self.counters.time_samples[1] += 1,
        }
    }

    /// A command from the host or the console; the answer goes back to its sender.
    pub fn on_action(&mut self, now: Micros, action: &Action) -> AckResult {
        let phase = self.phase();
        match action {
            Action::Emergency => {
                let was = self.nav.is_some_and(|n| n.state.emergency());
                self.emergency_since = Some((now, was));
                self.want_fly = false;
                self.next_tick_us = self.next_tick_us.min(now);
                AckResult::Ok
            }
            Action::Takeoff => {
                if phase != Phase::Landed {
                    return AckResult::Rejected(RejectReason::NotLanded);
                }
                if self.link != LinkState::Streaming {
                    return AckResult::Rejected(RejectReason::Busy);
                }
                self.want_fly = true;
                if matches!(
                    self.failsafe,
                    Failsafe::BatteryLowLanding
                        | Failsafe::FixLostLanding
                        | Failsafe::NavdataLostLanding
                ) {
                    self.failsafe = Failsafe::None;
                }
                AckResult::Ok
            }
            Action::Land => {
                self.want_fly = false;
                AckResult::Ok
            }
            Action::StartController { name } => {
                if !self.registry.list().any(|(n, _)| n == name.as_str()) {
                    return AckResult::Rejected(RejectReason::UnknownController);
                }
                // Controller code (constructor, name, reset) runs guarded: a panic there is a
                // fault like one in `update`, and the controller does not start.
                let state = self.state(now);
                let registry = &self.registry;
                let started = guarded(|| {
                    registry.create(name).map(|mut c| {
                        let label = c.name();
                        c.reset(&state);
                        (c, label)
                    })
                });
                match started {
                    Ok(Some((c, label))) => {
                        if let Some(old) = self.controller.replace(c) {
                            drop_guarded(old);
                        }
                        self.controller_label = Some(label);
                        self.controller_ticks = 0;
                        if self.failsafe == Failsafe::ControllerFault {
                            self.failsafe = Failsafe::None;
                        }
                        AckResult::Ok
                    }
                    Ok(None) => AckResult::Rejected(RejectReason::UnknownController),
                    Err(message) => {
                        let label = self
                            .registry
                            .list()
                            .find(|(n, _)| *n == name.as_str())
                            .map_or("?", |(n, _)| n);
                        self.controller_ticks = 1; // reported as tick 0
                        self.controller_panicked(now, label, "start", message);
                        AckResult::Rejected(RejectReason::BadValue)
                    }
                }
            }
            Action::StopController => {
                if let Some(c) = self.controller.take() {
                    drop_guarded(c);
                }
                self.controller_label = None;
                self.debug.clear();
                if self.failsafe == Failsafe::ControllerFault {
                    self.failsafe = Failsafe::None;
                }
                AckResult::Ok
            }
            Action::SetSetpoint {
                position_world_m,
                yaw_rad,
            } => {
                // Outside the box, NaN and infinity included (they compare false).
                if !self.cfg.flight_volume.contains(*position_world_m) {
                    self.counters.setpoints_outside += 1;
                    return AckResult::Rejected(RejectReason::OutsideFlightVolume);
                }
                if !yaw_rad.is_finite() {
                    return AckResult::Rejected(RejectReason::BadValue);
                }
                self.setpoint = Setpoint {
                    position_world_m: *position_world_m,
                    yaw_rad: *yaw_rad,
                };
                AckResult::Ok
            }
            Action::SetParam { name, value } => {
                if !value.is_finite() {
                    return AckResult::Rejected(RejectReason::BadValue);
                }
                if self.params.set(name, *value) {
                    AckResult::Ok
                } else {
                    AckResult::Rejected(RejectReason::UnknownParam)
                }
            }
            Action::Trim => {
                if phase != Phase::Landed {
                    return AckResult::Rejected(RejectReason::NotLanded);
                }
                self.trim = true;
                AckResult::Ok
            }
        }
    }

    /// What a controller would see now.
    pub fn state(&self, now: Micros) -> State {
        let n = self.nav;
        let mut attitude = n.map_or(AttitudeFlu::default(), |n| n.attitude);
        attitude.yaw_rad = si::wrap_pi(attitude.yaw_rad + self.cfg.yaw_offset_rad);
        let vb = n.map_or([0.0; 3], |n| n.velocity_body_m_s);
        let (sy, cy) = (libm::sinf(attitude.yaw_rad), libm::cosf(attitude.yaw_rad));
        let v_rot = [cy * vb[0] - sy * vb[1], sy * vb[0] + cy * vb[1], vb[2]];
        let fresh = self
            .fix
            .filter(|f| now.saturating_sub(f.t_us) <= self.cfg.fix_hover_after_us);
        State {
            // The fix predicted to now with the navdata velocities (the drone's own
            // optical-flow estimate, fresh at 15-200 Hz), at most for the hover bound; the
            // height is the altimeter's now.
            position_world_m: self.fix.map(|f| {
                let dt_s =
                    now.saturating_sub(f.t_us).min(self.cfg.fix_hover_after_us) as f32 * 1e-6;
                let p = f.position_world_m;
                let z = n.map_or(p[2], |n| n.altitude_m);
                if v_rot.iter().all(|v| v.is_finite()) {
                    [p[0] + v_rot[0] * dt_s, p[1] + v_rot[1] * dt_s, z]
                } else {
                    [p[0], p[1], z]
                }
            }),
            fix_age_s: self
                .fix
                .map_or(f32::INFINITY, |f| now.saturating_sub(f.t_us) as f32 * 1e-6),
            velocity_world_m_s: match fresh {
                Some(f) if f.velocity_world_m_s.iter().all(|v| v.is_finite()) => {
                    [f.velocity_world_m_s[0], f.velocity_world_m_s[1], vb[2]]
                }
                _ => v_rot,
            },
            velocity_body_m_s: vb,
            attitude,
            altitude_m: n.map_or(0.0, |n| n.altitude_m),
            battery_percent: n.map_or(0.0, |n| n.battery_percent),
            phase: self.phase(),
            limits: self.cfg.limits,
        }
    }

    fn push(&mut self, out: &mut Output, command: Command<'_>) {
        let _ = out.at.push(&AtCommand {
            seq: self.seq.next(),
            command,
        });
    }

    /// Runs the tick due at `now` (if any) and returns what to send. Call it at
    /// [`FlightCore::next_deadline`], and right after [`FlightCore::on_action`] (an emergency
    /// goes out at once).
    pub fn poll(&mut self, now: Micros) -> Output {
        let mut out = Output::default();
        let emergency_now = self
            .emergency_since
            .is_some_and(|(t, _)| t + self.cfg.tick_us > now);
        let due = self.next_deadline();
        if now < due && !emergency_now {
            return out;
        }
        // Deadline scheduling on a fixed grid of slots: late ticks do not shift later ones, and
        // a tick run early for a fresh fix is its slot's.
        let deadline = self.next_tick_us;
        if now >= due {
            self.stats.record(now, due);
            let behind = now.saturating_sub(deadline) / self.cfg.tick_us;
            if behind > 0 {
                self.stats.overruns += behind;
            }
            self.next_tick_us = deadline + (behind + 1) * self.cfg.tick_us;
            self.ticks += 1;
            if let Some(a) = self.fix_unused_since_us.take() {
                self.stats.record_fix_wait(now.saturating_sub(a));
            }
        }
        if self
            .last_fix_seen_us
            .is_some_and(|t| now.saturating_sub(t) <= ServerClock::ASK_WHILE_US)
        {
            out.time_request = self
                .server_clock
                .request_due(now)
                .map(|t1_us| TimeRequest { t1_us });
        }
        let phase = self.phase();
        let silent = now.saturating_sub(self.last_nav_us.unwrap_or(self.link_since_us));

        // Navdata handshake and watchdog.
        match self.link {
            LinkState::Waiting => {
                out.wakeup = self.ticks % 6 == 1 || self.ticks == 1;
            }
            LinkState::Configuring => {
                if self.ticks % 3 == 0 {
                    let value = if self.cfg.full_navdata {
                        "FALSE"
                    } else {
                        "TRUE"
                    };
                    self.push(
                        &mut out,
                        Command::Config {
                            key: "general:navdata_demo",
                            value,
                        },
                    );
                }
            }
            LinkState::Acking => self.push(
                &mut out,
                Command::Ctrl {
                    mode: CtrlMode::ACK,
                    arg: 0,
                },
            ),
            LinkState::Streaming => {}
        }
        if self.last_nav_us.is_some() && silent > self.cfg.navdata_rerequest_after_us {
            if self.ticks % 6 == 0 {
                out.wakeup = true;
                self.counters.rerequests += 1;
            }
            if self.failsafe == Failsafe::None {
                self.failsafe = Failsafe::NavdataStaleRerequest;
            }
            if silent > self.cfg.navdata_land_after_us && self.want_fly {
                self.want_fly = false;
                self.failsafe = Failsafe::NavdataLostLanding;
            }
        }

        // Battery.
        let airborne = matches!(phase, Phase::TakingOff | Phase::Flying);
        if airborne
            && self
                .nav
                .is_some_and(|n| n.battery_percent < self.cfg.battery_land_percent)
        {
            self.want_fly = false;
            self.failsafe = Failsafe::BatteryLowLanding;
        }

        // The control law.
        let mut pcmd = Pcmd::hover();
        self.fence_axes = 0;
        if phase == Phase::Flying && self.want_fly && self.controller.is_some() {
            let state = self.state(now);
            let age = self.fix.map_or(Micros::MAX, |f| now.saturating_sub(f.t_us));
            if age > self.cfg.fix_land_after_us {
                self.want_fly = false;
                self.failsafe = Failsafe::FixLostLanding;
            } else if age > self.cfg.fix_hover_after_us {
                self.failsafe = Failsafe::FixStaleHover;
            } else {
                self.debug.clear();
                let tick = Tick {
                    n: self.controller_ticks,
                    dt_s: self.cfg.tick_us as f32 * 1e-6,
                };
                self.controller_ticks += 1;
                let (setpoint, params, debug) = (&self.setpoint, &self.params, &mut self.debug);
                let command = match self.controller.as_mut() {
                    Some(ctl) => guarded(|| ctl.update(tick, &state, setpoint, params, debug)),
                    None => Ok(CtlCommand::Hover),
                };
                match command {
                    Err(message) => {
                        // Stopped: the drone hovers (`pcmd` stays hover) until a new
                        // controller starts.
                        let name = self.controller_label.unwrap_or("?");
                        self.controller_panicked(now, name, "update", message);
                    }
                    Ok(CtlCommand::Hover) => {}
                    Ok(CtlCommand::Land) => self.want_fly = false,
                    Ok(CtlCommand::Move {
                        roll_rad,
                        pitch_rad,
                        vz_m_s,
                        yaw_rate_rad_s,
                    }) => {
                        match to_pcmd(
                            &self.cfg.limits,
                            roll_rad,
                            pitch_rad,
                            vz_m_s,
                            yaw_rate_rad_s,
                        ) {
                            Ok([roll, pitch, gaz, yaw]) => {
                                pcmd = Pcmd {
                                    flags: PcmdFlags::PROGRESSIVE,
                                    roll,
                                    pitch,
                                    gaz,
                                    yaw,
                                };
                                if self.failsafe == Failsafe::ControllerFault {
                                    self.failsafe = Failsafe::None;
                                }
                                // The supervisor: a command that would carry the drone
                                // out of its flight volume becomes hover (the drone's own
                                // hover loop brakes); it may always come back in.
                                let a = command_accel(&state, roll_rad, pitch_rad, vz_m_s);
                                if let Some(p) = state.position_world_m {
                                    let axes = self.cfg.flight_volume.leaving(
                                        p,
                                        state.velocity_world_m_s,
                                        a,
                                        FENCE_HORIZON,
                                    );
                                    if axes != 0 {
                                        pcmd = Pcmd::hover();
                                        self.fence_axes = axes;
                                        self.counters.fence_holds += 1;
                                        self.debug.publish("fence", f32::from(axes));
                                    }
                                }
                            }
                            Err(_) => {
                                self.counters.controller_faults += 1;
                                self.failsafe = Failsafe::ControllerFault;
                            }
                        }
                    }
                }
            }
        }

        // AT commands: REF first (emergency and take-off/land), then PCMD, keep-alive, trim.
        let mut r = if self.want_fly {
            RefFlags::TAKEOFF
        } else {
            RefFlags::LAND
        };
        if let Some((since, _)) = self.emergency_since {
            if now.saturating_sub(since) < 1_000_000 {
                r = RefFlags(r.0 | RefFlags::EMERGENCY_BIT);
            } else {
                self.emergency_since = None;
            }
        }
        self.push(&mut out, Command::Ref(r));
        if self.link != LinkState::Waiting || self.want_fly {
            self.push(&mut out, Command::Pcmd(pcmd));
        }
        if self.nav.is_some_and(|n| n.state.com_watchdog()) {
            self.push(&mut out, Command::Comwdg);
        }
        if std::mem::take(&mut self.trim) {
            self.push(&mut out, Command::Ftrim);
        }
        if self.ticks % 30 == 1 {
            self.period_pct_us = (
                self.stats.period_percentile_us(0.5),
                self.stats.period_percentile_us(0.99),
            );
        }
        if self.cfg.telemetry_every > 0 && self.ticks % u64::from(self.cfg.telemetry_every) == 0 {
            let mut t = self.telemetry(now);
            if self.telemetry_sent % CONTROLLERS_EVERY == 0 {
                t.controllers = self.controller_names();
            }
            self.telemetry_sent += 1;
            out.telemetry = Some(t);
        }
        out
    }

    /// The names of the compiled-in controllers, as telemetry lists them (the first
    /// [`navdata::link::MAX_CONTROLLERS`]).
    pub fn controller_names(
        &self,
    ) -> heapless::Vec<
        heapless::String<{ navdata::link::MAX_CONTROLLER_NAME }>,
        { navdata::link::MAX_CONTROLLERS },
    > {
        let mut names = heapless::Vec::new();
        for (n, _) in self.registry.list() {
            if let Ok(n) = heapless::String::try_from(n) {
                if names.push(n).is_err() {
                    break;
                }
            }
        }
        names
    }

    /// The telemetry message of this instant (without the controller list: see [`Self::poll`]).
    pub fn telemetry(&self, now: Micros) -> Telemetry {
        let s = self.state(now);
        let mut controller = heapless::String::new();
        if let Some(n) = self.controller_name() {
            let _ = controller.push_str(n);
        }
        let mut debug = heapless::Vec::new();
        for v in self.debug.values() {
            let _ = debug.push(v.clone());
        }
        Telemetry {
            drone_id: self.cfg.drone_id,
            time_us: now,
            phase: flight_phase(s.phase),
            failsafe: self.failsafe,
            controller,
            position_world_m: s.position_world_m.unwrap_or([f32::NAN; 3]),
            velocity_world_m_s: s.velocity_world_m_s,
            attitude_rad: [
                s.attitude.roll_rad,
                s.attitude.pitch_rad,
                s.attitude.yaw_rad,
            ],
            altitude_m: s.altitude_m,
            battery_percent: s.battery_percent,
            fix_age_ms: if s.fix_age_s.is_finite() {
                (s.fix_age_s * 1000.0) as u32
            } else {
                u32::MAX
            },
            setpoint_world_m: self.setpoint.position_world_m,
            setpoint_yaw_rad: self.setpoint.yaw_rad,
            loop_period_us_p50: self.period_pct_us.0,
            loop_period_us_p99: self.period_pct_us.1,
            loop_overruns: u32::try_from(self.stats.overruns).unwrap_or(u32::MAX),
            debug,
            controllers: heapless::Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fix(timestamp_us: u64) -> MarkerFix {
        MarkerFix {
            marker_id: 1,
            timestamp_us,
            position_world_m: [1.0, 2.0, 0.0],
            velocity_world_m_s: [0.0; 3],
            quality: 1.0,
            camera_id: 1,
            camera_height_m: 3.0,
            camera_floor_point_m: [0.0, 0.0],
        }
    }

    /// Fixes every 33 333 us arriving `phase_us` after the core's first tick, for `secs`
    /// seconds, on a manual clock: for each fix, how long until the next tick ran, and the
    /// tick times.
    fn fly(lock: bool, phase_us: u64, secs: u64) -> (Vec<u64>, Vec<u64>) {
        fly_every(lock, phase_us, 33_333, secs)
    }

    /// [`fly`] with fixes every `every_us`.
    fn fly_every(lock: bool, phase_us: u64, every_us: u64, secs: u64) -> (Vec<u64>, Vec<u64>) {
        fly_jittered(lock, phase_us, every_us, 0, secs)
    }

    /// [`fly_every`] with each fix late by a uniform 0..`jitter_us` (seeded).
    fn fly_jittered(
        lock: bool,
        phase_us: u64,
        every_us: u64,
        jitter_us: u64,
        secs: u64,
    ) -> (Vec<u64>, Vec<u64>) {
        let cfg = CoreConfig {
            fix_phase_lock: lock,
            ..CoreConfig::default()
        };
        fly_with(cfg, phase_us, every_us, jitter_us, 0.0, secs)
    }

    /// [`fly_jittered`] with the core's configuration `cfg`, a fraction `loss` of the fixes lost.
    fn fly_with(
        cfg: CoreConfig,
        phase_us: u64,
        every_us: u64,
        jitter_us: u64,
        loss: f64,
        secs: u64,
    ) -> (Vec<u64>, Vec<u64>) {
        let mut rng = adis_common::rng::Rng::new(7);
        let mut core = FlightCore::new(cfg, Registry::new(), 0);
        let (mut waits, mut ticks) = (Vec::new(), Vec::new());
        let mut grid = phase_us;
        let mut next_fix = phase_us;
        let mut pending: Option<u64> = None;
        let end = secs * 1_000_000;
        loop {
            let t = core.next_deadline().min(next_fix);
            if t > end {
                break;
            }
            if t == next_fix {
                if rng.uniform() >= loss {
                    core.on_fix(t, &fix(t + 1));
                    pending = pending.or(Some(t));
                }
                grid += every_us;
                next_fix = grid + (rng.uniform() * jitter_us as f64) as u64;
            }
            if t >= core.next_deadline() {
                let out = core.poll(t);
                assert!(!out.at.is_empty(), "a tick sends REF at {t}");
                ticks.push(t);
                if let Some(a) = pending.take() {
                    waits.push(t - a);
                }
            }
        }
        (waits, ticks)
    }

    #[test]
    fn the_tick_locks_to_the_fix_stream_and_keeps_its_rate() {
        for phase in [3_000, 20_000, 32_000] {
            let (waits, ticks) = fly(true, phase, 10);
            // Locked within the first second: every later fix waits about 1 ms.
            let settled = &waits[30..];
            assert!(
                settled.iter().all(|w| *w <= 2_000),
                "phase {phase}: {:?}",
                &settled[..10]
            );
            // 30 Hz all along: 300 ticks in 10 s, no period shorter than 7/8 of one.
            assert!((299..=301).contains(&ticks.len()), "{}", ticks.len());
            let shortest = ticks.windows(2).map(|w| w[1] - w[0]).min().unwrap_or(0);
            assert!(shortest >= 33_333 - 33_333 / 8, "{shortest}");
        }
        // Arrivals jittered by 0-5 ms (a loaded server, a busy Wi-Fi): most fixes still
        // reach the controller within a few ms; on the fixed grid, half a period.
        let p50 = |lock| {
            let (mut w, ticks) = fly_jittered(lock, 20_000, 33_333, 5_000, 20);
            assert!((599..=601).contains(&ticks.len()), "{}", ticks.len());
            w.sort_unstable();
            w[w.len() / 2]
        };
        let (locked, grid) = (p50(true), p50(false));
        assert!(locked <= 5_000 && grid >= 10_000, "{locked} {grid}");
        // A stream at another rate (25 Hz) leaves the loop on its grid.
        let (_, ticks) = fly_every(true, 20_000, 40_000, 10);
        assert_eq!(ticks.len(), 301);
        assert!(ticks.windows(2).all(|w| w[1] - w[0] == 33_333));
        // Without the lock a fix waits for the fixed grid: 13.3 ms at this phase.
        let (waits, ticks) = fly(false, 20_000, 10);
        assert!(waits[30..].iter().all(|w| (13_000..14_000).contains(w)));
        assert_eq!(ticks.len(), 301);
    }

    #[test]
    fn a_fresh_fix_runs_its_tick_at_once_and_the_loop_keeps_its_rate() {
        let t = 33_333;
        let pct = |w: &[u64], q: f64| {
            let mut w = w.to_vec();
            w.sort_unstable();
            w[((w.len() - 1) as f64 * q) as usize]
        };
        for (jitter, loss) in [(0, 0.0), (2_000, 0.0), (5_000, 0.1)] {
            let run = |early| {
                let cfg = CoreConfig {
                    fix_early_tick: early,
                    ..CoreConfig::default()
                };
                let (w, ticks) = fly_with(cfg, 20_000, t, jitter, loss, 20);
                // Settled: after the first 2 s.
                (w[60..].to_vec(), ticks)
            };
            let (early, ticks) = run(true);
            let (slot, _) = run(false);
            let (p50, p95) = (pct(&early, 0.5), pct(&early, 0.95));
            // A fix reaches the controller in the tick it arrives in, not 1 ms + twice the
            // spread later (the slot's lead).
            assert!(
                p50 == 0 && p95 <= 3_000,
                "jitter {jitter}: early {p50} / {p95} us"
            );
            assert!(
                pct(&slot, 0.5) >= 1_000,
                "jitter {jitter}: slot {}",
                pct(&slot, 0.5)
            );
            // One tick per slot: 30 Hz, and no period outside 7/8..9/8 of the nominal one
            // once locked.
            assert!((599..=601).contains(&ticks.len()), "{}", ticks.len());
            let periods: Vec<u64> = ticks[60..].windows(2).map(|w| w[1] - w[0]).collect();
            let (lo, hi) = (
                periods.iter().min().copied().unwrap_or(0),
                periods.iter().max().copied().unwrap_or(0),
            );
            assert!(
                lo >= t - t / 8 && hi <= t + t / 8,
                "jitter {jitter}: {lo}..{hi}"
            );
        }
        // A stream at another rate (25 Hz) does not pull the tick: the grid stays.
        let (_, ticks) = fly_with(CoreConfig::default(), 20_000, 40_000, 0, 0.0, 10);
        assert!(ticks.windows(2).all(|w| w[1] - w[0] == t));
    }

    #[test]
    fn a_late_fix_is_refused_and_age_counts_from_capture() {
        let mut core = FlightCore::new(CoreConfig::default(), Registry::new(), 0);
        // Fixes 20 ms after their capture (server clock 7 s behind).
        for k in 1..=30u64 {
            let ts = k * 33_333;
            core.on_fix(ts + 7_020_000, &fix(ts));
        }
        assert_eq!(core.counters().fixes, 30);
        // One held 300 ms: refused; one held 100 ms: used, 100 ms old on arrival.
        core.on_fix(31 * 33_333 + 7_320_000, &fix(31 * 33_333));
        assert_eq!((core.counters().fixes, core.counters().fixes_late), (30, 1));
        let now = 32 * 33_333 + 7_120_000;
        core.on_fix(now, &fix(32 * 33_333));
        assert_eq!(core.counters().fixes, 31);
        let age = core.state(now).fix_age_s;
        assert!((age - 0.1).abs() < 1e-3, "{age}");
    }

    /// The server's clock runs 7 s behind the core's; every datagram takes `path_us` one way
    /// (fixes and the time exchange alike). Fixes every 33 333 us for 2 s, the core polled at
    /// its deadlines; with `exchange`, its `TimeRequest`s are answered (t2 = t3, the server's
    /// fix socket answers at once). Returns the core at the end, the last fix's arrival and
    /// the fixes sent.
    fn constant_path(path_us: u64, exchange: bool) -> (FlightCore, Micros, u64) {
        const SERVER_BEHIND_US: u64 = 7_000_000;
        let mut core = FlightCore::new(CoreConfig::default(), Registry::new(), 0);
        let mut replies: Vec<(Micros, TimeReply)> = Vec::new();
        let (mut last, mut sent) = (0, 0);
        let mut t: Micros = SERVER_BEHIND_US;
        let end = SERVER_BEHIND_US + 2_000_000;
        let mut next_fix = SERVER_BEHIND_US + path_us;
        while t < end {
            // The next event: a tick, a fix, a reply.
            let next_reply = replies.iter().map(|r| r.0).min().unwrap_or(Micros::MAX);
            t = core.next_deadline().min(next_fix).min(next_reply);
            if t >= end {
                // Nothing at or after the end (the count of fixes is the schedule's).
                break;
            }
            if t == next_fix {
                // Captured path_us ago, on the server's clock.
                core.on_fix(t, &fix(t - path_us - SERVER_BEHIND_US));
                last = t;
                sent += 1;
                next_fix += 33_333;
            }
            if t == next_reply {
                let i = replies.iter().position(|r| r.0 == t).unwrap();
                let (_, rep) = replies.swap_remove(i);
                core.on_time_reply(t, 42, &rep);
            }
            if t >= core.next_deadline() {
                let out = core.poll(t);
                if let (Some(q), true) = (out.time_request, exchange) {
                    let at_server = t + path_us - SERVER_BEHIND_US;
                    replies.push((
                        t + 2 * path_us,
                        TimeReply {
                            t1_us: q.t1_us,
                            t2_us: at_server,
                            t3_us: at_server,
                        },
                    ));
                }
            }
        }
        (core, last, sent)
    }

    #[test]
    fn a_constant_path_delay_is_refused_with_the_servers_clock_and_not_without() {
        // 300 ms on every datagram: the relative rule sees nothing (every fix as late as the
        // fastest) and takes them all as fresh; this is what the firmware did before.
        let (core, last, sent) = constant_path(300_000, false);
        let c = core.counters();
        assert_eq!(sent, 52);
        assert_eq!((c.fixes, c.fixes_late, c.fixes_old), (sent, 0, 0));
        assert_eq!(core.fix_age_mode(last), AgeMode::Relative);
        assert!(core.state(last).fix_age_s < 1e-3);
        // With the time exchange: every fix after the first reply (a round trip of 600 ms
        // after the first fix) is refused as 300 ms old.
        let (core, last, sent) = constant_path(300_000, true);
        let c = core.counters();
        assert_eq!(core.fix_age_mode(last), AgeMode::Absolute);
        let e = core.server_clock().estimate(last).unwrap();
        // Symmetric paths: the offset exactly; its bound is half the round trip's delay
        // (and the drift allowance).
        assert_eq!(e.offset_us, -7_000_000);
        assert!((300_000..=301_000).contains(&e.error_us), "{e:?}");
        assert_eq!(c.fixes_absolute, c.fixes_old);
        assert_eq!(c.fixes + c.fixes_old, sent);
        // The first reply comes 600 ms after the first fix: 18 or 19 fixes before it.
        assert!((17..=19).contains(&c.fixes), "{c:?}");
        // A normal path (20 ms): every fix used, and 20 ms old (not 0) on arrival.
        let (core, last, sent) = constant_path(20_000, true);
        let c = core.counters();
        assert_eq!((c.fixes, c.fixes_old, c.fixes_late), (sent, 0, 0));
        assert!(c.fixes_absolute + 3 >= sent, "{c:?}");
        let age = core.state(last).fix_age_s;
        assert!((age - 0.02).abs() < 1e-4, "{age}");
    }

    #[test]
    fn without_replies_the_core_keeps_asking_and_judges_relatively() {
        let mut core = FlightCore::new(CoreConfig::default(), Registry::new(), 0);
        let mut asked = 0;
        for k in 0..300u64 {
            let t = k * 33_333;
            core.on_fix(t, &fix(t + 1));
            if core.poll(t).time_request.is_some() {
                asked += 1;
            }
        }
        // 10 s: 4 a second (at the next tick) while the filter is short of its window.
        assert!((37..=40).contains(&asked), "{asked}");
        assert_eq!(core.fix_age_mode(300 * 33_333), AgeMode::Relative);
        assert_eq!(core.counters().fixes, 300);
        // The fixes stop: asked on for 2 s, then no more.
        let mut after = 0;
        for k in 300..600u64 {
            if core.poll(k * 33_333).time_request.is_some() {
                after += 1;
            }
        }
        assert!((7..=9).contains(&after), "{after}");
    }

    #[test]
    fn a_restarted_server_drops_the_estimate() {
        let (mut core, last, sent) = constant_path(20_000, true);
        assert_eq!(core.fix_age_mode(last), AgeMode::Absolute);
        // The server restarts: its clock starts near 0 again; the old estimate would call
        // its fixes 9 s old. The fix is judged relatively, and used.
        core.on_fix(last + 33_333, &fix(1_000));
        assert_eq!(core.fix_age_mode(last + 33_333), AgeMode::Relative);
        assert_eq!(core.counters().fixes, sent + 1);
    }

    // ---- A drone on a manual clock: flying navdata, a fix at every tick, the core's PCMD. ----

    use crate::controller::{Debug as CtlDebug, Params as CtlParams};
    use navdata::options::{Demo, NavOption};
    use navdata::NavdataBuilder;

    /// Panics at its tick 10 (with the tick in the message); tilts a little before.
    struct Boom;
    impl Controller for Boom {
        fn name(&self) -> &'static str {
            "boom"
        }
        fn update(
            &mut self,
            t: Tick,
            _: &State,
            _: &Setpoint,
            _: &CtlParams,
            d: &mut CtlDebug,
        ) -> CtlCommand {
            d.publish("n", t.n as f32);
            if t.n == 10 {
                let v: Vec<u8> = Vec::new();
                let i = t.n as usize;
                // An index out of bounds, as a real bug would (its message names the index).
                return CtlCommand::Move {
                    roll_rad: f32::from(v[i]),
                    pitch_rad: 0.0,
                    vz_m_s: 0.0,
                    yaw_rate_rad_s: 0.0,
                };
            }
            CtlCommand::Move {
                roll_rad: 0.01,
                pitch_rad: 0.0,
                vz_m_s: 0.0,
                yaw_rate_rad_s: 0.0,
            }
        }
    }

    /// Pitches nose down (accelerates forward, +x at yaw 0) as hard as it may, for ever.
    struct Forward;
    impl Controller for Forward {
        fn name(&self) -> &'static str {
            "forward"
        }
        fn update(
            &mut self,
            _: Tick,
            s: &State,
            _: &Setpoint,
            _: &CtlParams,
            _: &mut CtlDebug,
        ) -> CtlCommand {
            CtlCommand::Move {
                roll_rad: 0.0,
                pitch_rad: s.limits.euler_angle_max_rad * 0.95,
                vz_m_s: 0.0,
                yaw_rate_rad_s: 0.0,
            }
        }
    }

    fn test_registry() -> Registry {
        let mut r = Registry::new();
        r.register("boom", "panics at tick 10", || Box::new(Boom));
        r.register("forward", "full pitch forward", || Box::new(Forward));
        r.register("steady", "a small tilt", || Box::new(Steady));
        r
    }

    struct Steady;
    impl Controller for Steady {
        fn name(&self) -> &'static str {
            "steady"
        }
        fn update(
            &mut self,
            _: Tick,
            _: &State,
            _: &Setpoint,
            _: &CtlParams,
            _: &mut CtlDebug,
        ) -> CtlCommand {
            CtlCommand::Move {
                roll_rad: 0.01,
                pitch_rad: 0.0,
                vz_m_s: 0.0,
                yaw_rate_rad_s: 0.0,
            }
        }
    }

    /// A point-mass drone: PCMD progressive tilts accelerate it, hover brakes it (tau 0.5 s).
    struct FakeDrone {
        core: FlightCore,
        t: u64,
        p: [f32; 3],
        v: [f32; 3],
        flying: bool,
        /// The flag field of the last AT*PCMD (0 hover, 1 progressive) and its pitch.
        last_pcmd: Option<(u32, f32)>,
        max_x: f32,
    }

    impl FakeDrone {
        fn new(cfg: CoreConfig) -> FakeDrone {
            let mut d = FakeDrone {
                core: FlightCore::new(cfg, test_registry(), 0),
                t: 0,
                p: [0.0, 0.0, 1.0],
                v: [0.0; 3],
                flying: false,
                last_pcmd: None,
                max_x: f32::MIN,
            };
            d.step(); // landed navdata: the link streams
            d
        }

        fn navdata(&self) -> Vec<u8> {
            let control = if self.flying {
                ControlState::Flying
            } else {
                ControlState::Landed
            };
            let mut b = NavdataBuilder::new(DroneState(u32::from(self.flying)), 1);
            b.push(NavOption::Demo(Demo {
                ctrl_state: control.to_ctrl_state(0),
                battery_percent: 80,
                altitude_mm: if self.flying { 1000 } else { 0 },
                ..Demo::default()
            }))
            .unwrap();
            let mut out = vec![0u8; b.buffer_len()];
            b.emit(&mut out).unwrap();
            out
        }

        /// One tick: navdata, a fix (camera straight above: no height correction), poll.
        fn step(&mut self) -> Output {
            self.t += 33_333;
            let t = self.t;
            let bytes = self.navdata();
            self.core.on_navdata(t, &Navdata::parse(&bytes).unwrap());
            let f = MarkerFix {
                marker_id: 1,
                timestamp_us: t,
                position_world_m: [self.p[0], self.p[1], 0.0],
                velocity_world_m_s: self.v,
                quality: 1.0,
                camera_id: 1,
                camera_height_m: 3.0,
                camera_floor_point_m: [self.p[0], self.p[1]],
            };
            self.core.on_fix(t, &f);
            let out = self.core.poll(t);
            self.last_pcmd = pcmd_of(&out);
            if let Some((flag, pitch)) = self.last_pcmd.filter(|_| self.flying) {
                let dt = 0.033_333;
                // PCMD pitch - is nose down: forward (+x at yaw 0).
                let ax = if flag == 1 {
                    -pitch * 9.8 * libm::tanf(self.core.config().limits.euler_angle_max_rad)
                } else {
                    -self.v[0] / 0.5
                };
                self.v[0] += ax * dt;
                self.p[0] += self.v[0] * dt;
                self.max_x = self.max_x.max(self.p[0]);
            }
            out
        }

        fn fly(&mut self) {
            assert_eq!(self.core.link_state(), LinkState::Streaming);
            assert_eq!(self.core.on_action(self.t, &Action::Takeoff), AckResult::Ok);
            self.flying = true;
            self.step();
            assert_eq!(self.core.phase(), Phase::Flying);
        }

        fn start(&mut self, name: &str) -> AckResult {
            let a = Action::StartController {
                name: name.try_into().unwrap(),
            };
            self.core.on_action(self.t, &a)
        }
    }

    /// The flag and pitch of the batch's AT*PCMD (`AT*PCMD=seq,flag,roll,pitch,gaz,yaw`,
    /// the floats as their i32 bit patterns).
    fn pcmd_of(out: &Output) -> Option<(u32, f32)> {
        let text = core::str::from_utf8(out.at.as_bytes()).ok()?;
        let rest = text.split("AT*PCMD=").nth(1)?;
        let fields: Vec<&str> = rest.split('\r').next()?.split(',').collect();
        let flag = fields.get(1)?.parse().ok()?;
        let pitch: i32 = fields.get(3)?.parse().ok()?;
        Some((flag, f32::from_bits(pitch as u32)))
    }

    #[test]
    fn a_panicking_controller_is_caught_the_drone_hovers_and_another_starts() {
        let mut d = FakeDrone::new(CoreConfig::default());
        assert_eq!(d.start("boom"), AckResult::Ok);
        d.fly();
        // Ticks 0-9 fly the controller's command.
        for _ in 0..9 {
            d.step();
            assert_eq!(d.last_pcmd.map(|p| p.0), Some(1));
            assert_eq!(d.core.failsafe(), Failsafe::None);
        }
        // Tick 10 panics: caught, this very tick hovers.
        let out = d.step();
        assert_eq!(d.last_pcmd.map(|p| p.0), Some(0), "hover after the panic");
        assert_eq!(d.core.failsafe(), Failsafe::ControllerFault);
        assert_eq!(d.core.controller_name(), None, "the controller is stopped");
        assert_eq!(d.core.counters().controller_panics, 1);
        let fault = d.core.last_fault().cloned().unwrap();
        assert_eq!(
            (fault.controller, fault.during, fault.tick),
            ("boom", "update", 10)
        );
        assert!(
            fault.message.contains("index out of bounds"),
            "{}",
            fault.message
        );
        assert!(fault.message.len() <= MAX_FAULT_MESSAGE);
        assert!(fault
            .to_string()
            .contains("controller boom panicked in update at tick 10"));
        let _ = out;
        // The loop keeps ticking: hover, the reason in telemetry, for seconds.
        let ticks = d.core.stats().ticks;
        let mut telemetry = Vec::new();
        for _ in 0..60 {
            if let Some(t) = d.step().telemetry {
                telemetry.push(t);
            }
            assert_eq!(d.last_pcmd.map(|p| p.0), Some(0));
        }
        assert_eq!(d.core.stats().ticks, ticks + 60);
        assert!(telemetry.len() >= 19);
        assert!(telemetry
            .iter()
            .all(|t| t.failsafe == Failsafe::ControllerFault && t.controller.is_empty()));
        assert!(telemetry.iter().all(|t| t.debug.len() == 1
            && t.debug[0].name == "panic_tick"
            && t.debug[0].value == 10.0));
        assert_eq!(d.core.phase(), Phase::Flying, "still in the air");
        // A new controller starts and flies; the fault stays on record for `status`.
        assert_eq!(d.start("steady"), AckResult::Ok);
        d.step();
        assert_eq!(d.last_pcmd.map(|p| p.0), Some(1));
        assert_eq!(d.core.failsafe(), Failsafe::None);
        assert_eq!(d.core.controller_name(), Some("steady"));
        assert_eq!(d.core.last_fault(), Some(&fault));
        // And the one that panicked can be started again (and panics again at its tick 10).
        assert_eq!(d.start("boom"), AckResult::Ok);
        for _ in 0..11 {
            d.step();
        }
        assert_eq!(d.core.counters().controller_panics, 2);
        assert_eq!(d.core.failsafe(), Failsafe::ControllerFault);
    }

    #[test]
    fn panic_messages_are_bounded_at_a_character_boundary() {
        let long = "é".repeat(500);
        let m = panic_message(&long);
        assert!(
            m.len() <= MAX_FAULT_MESSAGE && m.chars().all(|c| c == 'é'),
            "{m}"
        );
        assert_eq!(panic_message(&"static"), "static");
        assert_eq!(panic_message(&42u8), "(a panic without a message)");
    }

    #[test]
    fn setpoints_outside_the_flight_volume_are_refused_and_the_drone_stays_put() {
        let mut d = FakeDrone::new(CoreConfig::default());
        let before = d.core.setpoint();
        let sp = |p: [f32; 3]| Action::SetSetpoint {
            position_world_m: p,
            yaw_rad: 0.0,
        };
        // The console's words, through the console's own parser.
        for line in [
            "goto 3e38 0 1",
            "goto 0 0 50",
            "setpoint -4.01 0 1",
            "goto 0 0 -0.5",
        ] {
            let Ok(crate::console::ConsoleCommand::Action(a)) = crate::console::parse(line) else {
                panic!("{line} parses");
            };
            assert_eq!(
                d.core.on_action(d.t, &a),
                AckResult::Rejected(RejectReason::OutsideFlightVolume),
                "{line}"
            );
        }
        // NaN and infinity (the console's parser refuses them first; a link command may not).
        for p in [[f32::NAN, 0.0, 1.0], [0.0, f32::NEG_INFINITY, 1.0]] {
            assert_eq!(
                d.core.on_action(d.t, &sp(p)),
                AckResult::Rejected(RejectReason::OutsideFlightVolume)
            );
        }
        assert_eq!(d.core.setpoint(), before, "nothing applied");
        assert_eq!(d.core.counters().setpoints_outside, 6);
        // On the boundary: accepted.
        for p in [[4.0, -4.0, 2.5], [-4.0, 4.0, 0.0]] {
            assert_eq!(d.core.on_action(d.t, &sp(p)), AckResult::Ok, "{p:?}");
            assert_eq!(d.core.setpoint().position_world_m, p);
        }
        // A configured volume: its own bounds; the first set-point moved into it.
        let cfg = CoreConfig {
            flight_volume: FlightVolume {
                x_min_m: 1.0,
                x_max_m: 3.0,
                ..FlightVolume::default()
            },
            ..CoreConfig::default()
        };
        let mut d = FakeDrone::new(cfg);
        assert_eq!(d.core.setpoint().position_world_m, [1.0, 0.0, 1.0]);
        assert_eq!(
            d.core.on_action(d.t, &sp([0.5, 0.0, 1.0])),
            AckResult::Rejected(RejectReason::OutsideFlightVolume)
        );
        assert_eq!(d.core.on_action(d.t, &sp([3.0, 0.0, 1.0])), AckResult::Ok);
    }

    #[test]
    fn a_controller_flying_at_the_wall_is_held_inside() {
        let cfg = CoreConfig {
            flight_volume: FlightVolume {
                x_max_m: 2.0,
                ..FlightVolume::default()
            },
            ..CoreConfig::default()
        };
        let mut d = FakeDrone::new(cfg);
        assert_eq!(d.start("forward"), AckResult::Ok);
        d.fly();
        let mut progressive = 0;
        for _ in 0..(30 * 20) {
            d.step();
            progressive += usize::from(d.last_pcmd.is_some_and(|p| p.0 == 1));
        }
        // It flew (most ticks), was held at the edge many times, and never crossed.
        // It flew towards the wall, was held at its edge (hovering there, as its command
        // would push it out), and never crossed.
        assert!(progressive > 20, "{progressive}");
        assert!(
            d.core.counters().fence_holds > 400,
            "{:?}",
            d.core.counters()
        );
        assert!(d.max_x <= 2.0, "crossed: x = {}", d.max_x);
        assert!(d.max_x > 1.7, "it got near: x = {}", d.max_x);
        assert_eq!(d.core.fence_axes(), 0b001);
        assert_eq!(d.core.failsafe(), Failsafe::None);
        // Without the supervisor (a volume far away) the same controller crosses x = 2.
        let cfg = CoreConfig {
            flight_volume: FlightVolume {
                x_max_m: 100.0,
                ..FlightVolume::default()
            },
            ..CoreConfig::default()
        };
        let mut d = FakeDrone::new(cfg);
        assert_eq!(d.start("forward"), AckResult::Ok);
        d.fly();
        for _ in 0..(30 * 20) {
            d.step();
        }
        assert!(d.max_x > 2.0, "{}", d.max_x);
    }
}
