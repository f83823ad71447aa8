//! The `Controller` SDK: what a control law sees and what it may ask for.
//!
//! # Frames and units
//! Everything is SI. The **world** frame is the localization system's: x and y on the floor,
//! z up, origin and axes where the cameras were calibrated. The **body** frame follows ROS
//! REP-103 (x forward, y left, z up): roll is positive with the right side down, pitch positive
//! nose down, yaw positive counter-clockwise seen from above, measured from world x.
//!
//! ```text
//!        world y
//!          ^        the drone, seen from above, yaw = 30 deg:
//!          |            nose
//!          |           /
//!          +------> world x      (yaw counter-clockwise from world x)
//! ```
//! A forward acceleration needs the nose down: `Command::Move { pitch_rad > 0 }`; a move to the
//! left needs the left side down: `roll_rad < 0`.

use navdata::link::DebugValue;
pub use navdata::si::AttitudeFlu;

/// Flight phase, from the drone's own control state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// On the floor, motors off.
    Landed,
    /// Climbing after take-off.
    TakingOff,
    /// In the air (hovering or moving).
    Flying,
    /// Descending to land.
    Landing,
    /// Motors cut.
    Emergency,
}

/// One tick of the 30 Hz loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    /// Tick number since the controller started (0 on the first update).
    pub n: u64,
    /// Nominal period, s (1/30).
    pub dt_s: f32,
}

/// What the controller knows about the drone.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    /// Height-corrected world position from the localization system (paper eq. 8), m; `None`
    /// before the first fix.
    pub position_world_m: Option<[f32; 3]>,
    /// Age of that position, s (infinite before the first fix).
    pub fix_age_s: f32,
    /// World velocity, m/s: the localization system's estimate when a fix carries one, else the
    /// drone's own estimate rotated into the world frame.
    pub velocity_world_m_s: [f32; 3],
    /// The drone's own velocity estimate in the body frame, m/s.
    pub velocity_body_m_s: [f32; 3],
    /// Attitude; yaw in the world frame (the drone's heading plus the configured offset).
    pub attitude: AttitudeFlu,
    /// Height above the floor from the ultrasound altimeter, m.
    pub altitude_m: f32,
    /// Battery charge, percent.
    pub battery_percent: f32,
    /// Flight phase.
    pub phase: Phase,
    /// The drone's command limits (a [`Command::Move`] beyond them is refused).
    pub limits: Limits,
}

/// What the host asks for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    /// Target position, world frame, m.
    pub position_world_m: [f32; 3],
    /// Target heading, world frame, rad.
    pub yaw_rad: f32,
}

/// Named parameters set from the host (`set KEY VALUE`), read by controllers.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Params {
    entries: heapless::Vec<(heapless::String<16>, f32), 16>,
}

impl Params {
    /// A parameter's value.
    pub fn get(&self, name: &str) -> Option<f32> {
        self.entries
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| *v)
    }

    /// A parameter's value, or `default`.
    pub fn get_or(&self, name: &str, default: f32) -> f32 {
        self.get(name).unwrap_or(default)
    }

    /// Sets a parameter; false if the name is too long (16 bytes) or the table is full (16).
    pub fn set(&mut self, name: &str, value: f32) -> bool {
        if let Some(e) = self.entries.iter_mut().find(|(k, _)| k == name) {
            e.1 = value;
            return true;
        }
        let Ok(k) = heapless::String::try_from(name) else {
            return false;
        };
        self.entries.push((k, value)).is_ok()
    }

    /// Every parameter.
    pub fn iter(&self) -> impl Iterator<Item = (&str, f32)> {
        self.entries.iter().map(|(k, v)| (k.as_str(), *v))
    }
}

/// Named values a controller publishes each tick; they reach the host in telemetry.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Debug {
    values: heapless::Vec<DebugValue, 16>,
}

impl Debug {
    /// Publishes `value` under `name` (up to 16 values of names up to 16 bytes; more are
    /// dropped).
    pub fn publish(&mut self, name: &str, value: f32) {
        if let Some(v) = self.values.iter_mut().find(|v| v.name == name) {
            v.value = value;
            return;
        }
        if let Ok(name) = heapless::String::try_from(name) {
            let _ = self.values.push(DebugValue { name, value });
        }
    }

    /// The published values.
    pub fn values(&self) -> &[DebugValue] {
        &self.values
    }

    /// Clears the values (the core does it before each update).
    pub fn clear(&mut self) {
        self.values.clear();
    }
}

/// What a controller asks of the drone for one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// Hold position with the drone's own hover loop (PCMD without the progressive flag).
    Hover,
    /// Tilt, climb and turn (body frame, REP-103 signs), converted to PCMD fractions of the
    /// drone's `euler_angle_max`, `control_vz_max` and `control_yaw`.
    Move {
        /// Roll, rad (right side down +).
        roll_rad: f32,
        /// Pitch, rad (nose down +: accelerates forward).
        pitch_rad: f32,
        /// Vertical speed, m/s (up +).
        vz_m_s: f32,
        /// Yaw rate, rad/s (counter-clockwise +).
        yaw_rate_rad_s: f32,
    },
    /// Land now.
    Land,
}

/// A control law stepped at 30 Hz by the flight core. Deterministic: no I/O, no clock reads.
/// It cannot fail: the core checks every command (NaN, infinite or beyond the drone's limits
/// means hover this tick and a reported fault), holds the drone at the edge of its flight
/// volume when a command would carry it out, and catches a panic (the controller is stopped,
/// the drone hovers, `ControllerFault`, the message in the console's `status`:
/// docs/security.md).
pub trait Controller: Send {
    /// The name `start NAME` selects it by.
    fn name(&self) -> &'static str;
    /// Called when the controller starts, with the state at that moment.
    fn reset(&mut self, _state: &State) {}
    /// One tick.
    fn update(
        &mut self,
        tick: Tick,
        state: &State,
        setpoint: &Setpoint,
        params: &Params,
        debug: &mut Debug,
    ) -> Command;
}

/// The drone's command limits, from its configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// `control:euler_angle_max`, rad (default 0.2094 = 12 deg).
    pub euler_angle_max_rad: f32,
    /// `control:control_vz_max`, m/s (default 0.7).
    pub vz_max_m_s: f32,
    /// `control:control_yaw`, rad/s (default 1.745).
    pub yaw_rate_max_rad_s: f32,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            euler_angle_max_rad: 0.209_439_52,
            vz_max_m_s: 0.7,
            yaw_rate_max_rad_s: 1.745_329_3,
        }
    }
}

/// Why a command was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandFault {
    /// A NaN or infinite value.
    NotFinite,
    /// A value beyond the drone's limits.
    OutOfRange,
}

/// The one conversion from a [`Command::Move`] to AT*PCMD fractions `(roll, pitch, gaz, yaw)`,
/// each in [-1, 1]. PCMD signs: roll + = right side down, pitch - = nose down, gaz + = up,
/// yaw + = clockwise; so pitch and yaw flip from the REP-103 body convention.
///
/// Values within 0.1 % beyond a limit are clamped (rounding in the controller); further out,
/// or not finite, are refused.
pub fn to_pcmd(
    limits: &Limits,
    roll_rad: f32,
    pitch_rad: f32,
    vz_m_s: f32,
    yaw_rate_rad_s: f32,
) -> Result<[f32; 4], CommandFault> {
    let frac = |v: f32, max: f32| -> Result<f32, CommandFault> {
        if !v.is_finite() || !max.is_finite() || max <= 0.0 {
            return Err(CommandFault::NotFinite);
        }
        let f = v / max;
        if f.abs() > 1.001 {
            return Err(CommandFault::OutOfRange);
        }
        Ok(f.clamp(-1.0, 1.0))
    };
    Ok([
        frac(roll_rad, limits.euler_angle_max_rad)?,
        -frac(pitch_rad, limits.euler_angle_max_rad)?,
        frac(vz_m_s, limits.vz_max_m_s)?,
        -frac(yaw_rate_rad_s, limits.yaw_rate_max_rad_s)?,
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pcmd_signs_and_scales() {
        let l = Limits::default();
        let p = to_pcmd(&l, 0.1, 0.1, 0.35, 0.5).unwrap();
        assert!(
            (p[0] - 0.1 / 0.209_439_52).abs() < 1e-6,
            "roll right stays +"
        );
        assert!(
            (p[1] + 0.1 / 0.209_439_52).abs() < 1e-6,
            "nose down is PCMD pitch -"
        );
        assert!((p[2] - 0.5).abs() < 1e-6, "up is gaz +");
        assert!(
            (p[3] + 0.5 / 1.745_329_3).abs() < 1e-6,
            "counter-clockwise is PCMD yaw -"
        );
        assert_eq!(
            to_pcmd(&l, 0.2096, 0.0, 0.0, 0.0).unwrap()[0],
            1.0,
            "0.1 % beyond: clamped"
        );
        assert_eq!(
            to_pcmd(&l, f32::NAN, 0.0, 0.0, 0.0),
            Err(CommandFault::NotFinite)
        );
        assert_eq!(
            to_pcmd(&l, 0.0, 0.0, f32::INFINITY, 0.0),
            Err(CommandFault::NotFinite)
        );
        assert_eq!(
            to_pcmd(&l, 0.0, 0.5, 0.0, 0.0),
            Err(CommandFault::OutOfRange)
        );
    }

    #[test]
    fn params_and_debug_are_bounded() {
        let mut p = Params::default();
        assert!(p.set("kp", 1.0));
        assert!(p.set("kp", 2.0));
        assert_eq!(p.get("kp"), Some(2.0));
        assert!(!p.set("a_name_longer_than_16", 1.0));
        for i in 0..15 {
            assert!(p.set(&format!("p{i}"), 0.0));
        }
        assert!(!p.set("one_too_many", 0.0));
        let mut d = Debug::default();
        d.publish("ex", 1.0);
        d.publish("ex", 2.0);
        assert_eq!(d.values().len(), 1);
        assert_eq!(d.values()[0].value, 2.0);
    }
}
