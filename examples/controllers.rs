//! Example controllers, compiled into `adis-fw` (`start hover`, `start toward`, `start pid`,
//! `start waypoints`, `start figure8`).
//!
//! To add your own: write a type that implements [`Controller`] (in this file or a new one next
//! to it, with `#[path]`-free `mod` lines below), then add one line to [`register_all`]:
//! ```text
//! r.register("mine", "what it does", || Box::new(Mine::default()));
//! ```
//! Every controller here flies the simulator in the software-in-the-loop tests.
#![cfg_attr(not(test), warn(unused_crate_dependencies))]

// So that code written for this crate from outside (`adis_controllers::accel_to_command`, as
// in the README) also compiles when pasted in here.
extern crate self as adis_controllers;

use drone_fw::controller::{Command, Controller, Debug, Limits, Params, Setpoint, State, Tick};
use drone_fw::registry::Registry;

// The README's example controller ("Writing a controller"), exactly as the README shows it
// (examples/tests/it/readme_controller.rs checks that the two are the same bytes).
#[rustfmt::skip]
mod toward;
pub use toward::Toward;

/// Standard gravity, m/s².
const G: f32 = 9.806_65;

/// Registers every example controller.
pub fn register_all(r: &mut Registry) {
    r.register("hover", "hold the set-point with a PD law", || {
        Box::new(HoverAt)
    });
    r.register(
        "toward",
        "fly to the set-point, PD on position (param k, 0.5-3)",
        || Box::new(Toward),
    );
    r.register("pid", "PID position hold (params kp, ki, kd, kz)", || {
        Box::new(Pid::default())
    });
    r.register(
        "waypoints",
        "fly a 1 m square around the set-point, then land",
        || Box::new(Waypoints::default()),
    );
    r.register(
        "figure8",
        "track a 1.0 x 0.5 m figure-8 around the set-point (param period_s)",
        || Box::new(Figure8),
    );
}

/// Registers the controllers that exist only to test the firmware (names start with `test-`):
/// `test-panic`. Not in [`registry`]: `adis-fw` adds them only when the environment variable
/// `ADIS_FW_TEST_CONTROLLERS` is `1` (the image tests run the shipped ARM binary with it), and
/// the tests add them to their own registries.
pub fn register_testing(r: &mut Registry) {
    r.register(
        "test-panic",
        "TESTING ONLY: hovers at the set-point, then panics at tick `panic_at` (param, default 60)",
        || Box::new(testing::PanicAt),
    );
}

/// Controllers for testing the firmware, not for flying ([`register_testing`]).
pub mod testing {
    use super::HoverAt;
    use drone_fw::controller::{Command, Controller, Debug, Params, Setpoint, State, Tick};

    /// Flies as [`HoverAt`], then panics at its tick `panic_at` (a parameter, default 60: 2 s),
    /// as a bug in a control law would: the firmware must catch it and hover.
    #[derive(Debug, Default)]
    pub struct PanicAt;

    impl Controller for PanicAt {
        fn name(&self) -> &'static str {
            "test-panic"
        }

        fn update(
            &mut self,
            t: Tick,
            s: &State,
            sp: &Setpoint,
            p: &Params,
            d: &mut Debug,
        ) -> Command {
            let at = p.get_or("panic_at", 60.0);
            if t.n as f32 >= at {
                panic!("test-panic: deliberate panic at tick {}", t.n);
            }
            HoverAt.update(t, s, sp, p, d)
        }
    }
}

/// A registry with every example.
pub fn registry() -> Registry {
    let mut r = Registry::new();
    register_all(&mut r);
    r
}

fn wrap(a: f32) -> f32 {
    adis_common::angle::wrap_pi(a)
}

/// Turns a desired world acceleration (horizontal) into tilt, plus vertical speed and yaw rate,
/// within the drone's limits. The shared last stage of the examples.
pub fn accel_to_command(
    state: &State,
    limits: &Limits,
    accel_world_m_s2: [f32; 2],
    vz_m_s: f32,
    yaw_target_rad: f32,
) -> Command {
    let yaw = state.attitude.yaw_rad;
    let (s, c) = (libm::sinf(yaw), libm::cosf(yaw));
    // World to heading frame (forward, left).
    let fwd = c * accel_world_m_s2[0] + s * accel_world_m_s2[1];
    let left = -s * accel_world_m_s2[0] + c * accel_world_m_s2[1];
    let max = limits.euler_angle_max_rad * 0.95;
    let pitch = libm::atanf(fwd / G).clamp(-max, max); // nose down accelerates forward
    let roll = (-libm::atanf(left / G)).clamp(-max, max); // left side down accelerates left
    let yaw_rate = (1.5 * wrap(yaw_target_rad - yaw)).clamp(
        -limits.yaw_rate_max_rad_s * 0.9,
        limits.yaw_rate_max_rad_s * 0.9,
    );
    Command::Move {
        roll_rad: roll,
        pitch_rad: pitch,
        vz_m_s: vz_m_s.clamp(-limits.vz_max_m_s * 0.9, limits.vz_max_m_s * 0.9),
        yaw_rate_rad_s: yaw_rate,
    }
}

/// Hover at the set-point: PD on position.
#[derive(Debug, Default)]
pub struct HoverAt;

impl Controller for HoverAt {
    fn name(&self) -> &'static str {
        "hover"
    }

    fn update(&mut self, _t: Tick, s: &State, sp: &Setpoint, p: &Params, d: &mut Debug) -> Command {
        let Some(pos) = s.position_world_m else {
            return Command::Hover;
        };
        let (kp, kd) = (p.get_or("kp", 1.2), p.get_or("kd", 1.6));
        let e = [
            sp.position_world_m[0] - pos[0],
            sp.position_world_m[1] - pos[1],
        ];
        let v = s.velocity_world_m_s;
        let a = [kp * e[0] - kd * v[0], kp * e[1] - kd * v[1]];
        d.publish("err_x", e[0]);
        d.publish("err_y", e[1]);
        let vz = p.get_or("kz", 1.0) * (sp.position_world_m[2] - s.altitude_m);
        accel_to_command(s, &s.limits, a, vz, sp.yaw_rad)
    }
}

/// PID position hold with anti-windup (integral clamped, frozen while saturated).
#[derive(Debug, Default)]
pub struct Pid {
    integral: [f32; 2],
}

impl Controller for Pid {
    fn name(&self) -> &'static str {
        "pid"
    }

    fn reset(&mut self, _s: &State) {
        self.integral = [0.0; 2];
    }

    fn update(&mut self, t: Tick, s: &State, sp: &Setpoint, p: &Params, d: &mut Debug) -> Command {
        let Some(pos) = s.position_world_m else {
            return Command::Hover;
        };
        let (kp, ki, kd) = (
            p.get_or("kp", 2.5),
            p.get_or("ki", 0.8),
            p.get_or("kd", 2.4),
        );
        let e = [
            sp.position_world_m[0] - pos[0],
            sp.position_world_m[1] - pos[1],
        ];
        let v = s.velocity_world_m_s;
        let mut a = [0.0; 2];
        for i in 0..2 {
            let unsat = kp * e[i] + ki * self.integral[i] - kd * v[i];
            let sat_limit = G * libm::tanf(s.limits.euler_angle_max_rad * 0.95);
            if unsat.abs() < sat_limit {
                self.integral[i] = (self.integral[i] + e[i] * t.dt_s).clamp(-2.0, 2.0);
            }
            a[i] = kp * e[i] + ki * self.integral[i] - kd * v[i];
        }
        d.publish("err_x", e[0]);
        d.publish("err_y", e[1]);
        d.publish("int_x", self.integral[0]);
        d.publish("int_y", self.integral[1]);
        let vz = p.get_or("kz", 1.0) * (sp.position_world_m[2] - s.altitude_m);
        accel_to_command(s, &s.limits, a, vz, sp.yaw_rad)
    }
}

/// A square mission of four waypoints around the set-point, 1 s of dwell at each within
/// 0.15 m, then land.
#[derive(Debug, Default)]
pub struct Waypoints {
    index: usize,
    dwell_ticks: u32,
    pid: Pid,
}

impl Waypoints {
    /// The mission's waypoints relative to the set-point, m.
    pub const OFFSETS: [[f32; 2]; 5] = [
        [0.5, 0.5],
        [-0.5, 0.5],
        [-0.5, -0.5],
        [0.5, -0.5],
        [0.0, 0.0],
    ];
}

impl Controller for Waypoints {
    fn name(&self) -> &'static str {
        "waypoints"
    }

    fn reset(&mut self, s: &State) {
        *self = Waypoints::default();
        self.pid.reset(s);
    }

    fn update(&mut self, t: Tick, s: &State, sp: &Setpoint, p: &Params, d: &mut Debug) -> Command {
        let Some(off) = Self::OFFSETS.get(self.index) else {
            return Command::Land;
        };
        let target = Setpoint {
            position_world_m: [
                sp.position_world_m[0] + off[0],
                sp.position_world_m[1] + off[1],
                sp.position_world_m[2],
            ],
            yaw_rad: sp.yaw_rad,
        };
        if let Some(pos) = s.position_world_m {
            let dist = libm::hypotf(
                target.position_world_m[0] - pos[0],
                target.position_world_m[1] - pos[1],
            );
            d.publish("dist", dist);
            if dist < 0.15 {
                self.dwell_ticks += 1;
                if self.dwell_ticks >= 30 {
                    self.index += 1;
                    self.dwell_ticks = 0;
                }
            } else {
                self.dwell_ticks = 0;
            }
        }
        d.publish("waypoint", self.index as f32);
        self.pid.update(t, s, &target, p, d)
    }
}

/// Tracks a figure-8 (a lemniscate of Gerono, 1.0 m wide and 0.5 m tall) around the set-point
/// with feed-forward acceleration and PD feedback.
#[derive(Debug, Default)]
pub struct Figure8;

impl Figure8 {
    /// The reference position, velocity and acceleration at time `t_s` for a period `period_s`
    /// and centre `c`: x = c + a sin(wt), y = c + (a/2) sin(2wt).
    /// ([`adis_common::trajectory::figure8`], which the simulated lab judges against.)
    pub fn reference(c: [f32; 2], period_s: f32, t_s: f32) -> ([f32; 2], [f32; 2], [f32; 2]) {
        adis_common::trajectory::figure8(c, period_s, t_s)
    }
}

impl Controller for Figure8 {
    fn name(&self) -> &'static str {
        "figure8"
    }

    fn update(&mut self, t: Tick, s: &State, sp: &Setpoint, p: &Params, d: &mut Debug) -> Command {
        let Some(pos) = s.position_world_m else {
            return Command::Hover;
        };
        let period = p.get_or("period_s", 12.0).max(4.0);
        let time = t.n as f32 * t.dt_s;
        let c = [sp.position_world_m[0], sp.position_world_m[1]];
        let (r, rv, ra) = Self::reference(c, period, time);
        let (kp, kd) = (p.get_or("kp", 2.0), p.get_or("kd", 2.2));
        let v = s.velocity_world_m_s;
        let a = [
            ra[0] + kp * (r[0] - pos[0]) + kd * (rv[0] - v[0]),
            ra[1] + kp * (r[1] - pos[1]) + kd * (rv[1] - v[1]),
        ];
        d.publish("ref_x", r[0]);
        d.publish("ref_y", r[1]);
        d.publish("err", libm::hypotf(r[0] - pos[0], r[1] - pos[1]));
        let vz = p.get_or("kz", 1.0) * (sp.position_world_m[2] - s.altitude_m);
        accel_to_command(s, &s.limits, a, vz, sp.yaw_rad)
    }
}
