//! Rigid-body quadrotor with the stock firmware's inner loops, as the simulator flies it.
//!
//! Frames: world x, y on the floor, z up (ENU-like, the localization system's frame); body
//! x forward, y left, z up (FLU). Attitude as roll (right side down +), pitch (nose down +), yaw
//! (counter-clockwise seen from above +), composed as `R = Rz(yaw) Ry(pitch) Rx(roll)`.
//!
//! Model (`program.elf`'s 200 Hz loops as first-order lags; [`Params::realistic`] takes the
//! rates of the model identified from real AR.Drone flights by tum_ardrone, [`Params::ideal`]
//! the stiffer loops the simulator had first; docs/protocol/sim.md gives each number's source):
//! - roll and pitch follow their set-points with time constant [`Params::tau_attitude_s`];
//! - the yaw rate follows its set-point with [`Params::tau_yaw_s`];
//! - the altitude loop commands thrust to track a vertical speed set-point, so
//!   `T = m (g + k_vz (vz_sp - vz) [+ b_z vz / m]) / (cos roll cos pitch)`, clamped to the
//!   motors' range (the bracket with [`Params::compensate_vz_drag`]: the vertical speed then
//!   approaches its set-point at exactly `k_vz`, as the identified model has it);
//! - translation: `m a = T z_body - m g z_world - b (v - wind)` (linear drag `b`);
//! - the floor stops the body; motors off means no thrust.

/// Standard gravity, m/s².
pub const G_M_S2: f64 = 9.806_65;

/// Physical parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    /// Mass with the indoor hull, kg (third-party measurement: 0.436 kg).
    pub mass_kg: f64,
    /// Attitude response time constant, s.
    pub tau_attitude_s: f64,
    /// Yaw-rate response time constant, s.
    pub tau_yaw_s: f64,
    /// Vertical-speed loop gain, 1/s.
    pub k_vz_per_s: f64,
    /// Linear drag coefficient, N per m/s (horizontal).
    pub drag_n_per_m_s: f64,
    /// Linear drag coefficient, N per m/s (vertical).
    pub drag_z_n_per_m_s: f64,
    /// Largest thrust over weight.
    pub max_thrust_to_weight: f64,
    /// Whether the altitude loop cancels the vertical drag (no steady-state speed error).
    pub compensate_vz_drag: bool,
    /// A downward PCMD gaz commands this many times the upward speed per unit (the drone sinks
    /// faster than it climbs).
    pub vz_down_gain: f64,
    /// Take-off climb: vertical speed set-point per metre below the take-off height, 1/s.
    pub takeoff_gain_per_s: f64,
}

/// Which dynamics a simulated drone flies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Profile {
    /// The rates and delays identified from real AR.Drone flights (tum_ardrone), the sensors'
    /// update rates and noise: what a lab's drone does.
    #[default]
    Realistic,
    /// Stiff, immediate loops and light sensor noise: the simulator's first model.
    Ideal,
}

impl Profile {
    /// The profile's name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Profile::Realistic => "realistic",
            Profile::Ideal => "ideal",
        }
    }
}

impl std::str::FromStr for Profile {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "realistic" => Ok(Profile::Realistic),
            "ideal" => Ok(Profile::Ideal),
            _ => Err(format!("unknown profile {s:?}: realistic or ideal")),
        }
    }
}

/// tum_ardrone's identified horizontal drag c1, 1/s (DroneKalmanFilter.cpp).
pub const TUM_DRAG_PER_S: f64 = 0.58;
/// tum_ardrone's identified roll/pitch rate c3, 1/s.
pub const TUM_TILT_RATE_PER_S: f64 = 10.0;
/// tum_ardrone's identified yaw-rate rate c5, 1/s.
pub const TUM_YAW_RATE_PER_S: f64 = 10.0;
/// tum_ardrone's identified vertical-speed rate c7, 1/s.
pub const TUM_VZ_RATE_PER_S: f64 = 1.4;
/// tum_ardrone's horizontal speed per unit sine of tilt c2, m/s.
pub const TUM_SPEED_PER_TILT_M_S: f64 = 17.8;

impl Params {
    /// The model identified from real flights (tum_ardrone's prediction model): roll and pitch
    /// at 10 /s, yaw rate at 10 /s, vertical speed at 1.4 /s (twice the command downward),
    /// horizontal drag 0.58 /s.
    pub fn realistic() -> Self {
        let mass_kg = 0.436;
        Params {
            mass_kg,
            tau_attitude_s: 1.0 / TUM_TILT_RATE_PER_S,
            tau_yaw_s: 1.0 / TUM_YAW_RATE_PER_S,
            k_vz_per_s: TUM_VZ_RATE_PER_S,
            drag_n_per_m_s: TUM_DRAG_PER_S * mass_kg,
            drag_z_n_per_m_s: 0.35,
            max_thrust_to_weight: 2.0,
            compensate_vz_drag: true,
            vz_down_gain: 2.0,
            takeoff_gain_per_s: 0.7,
        }
    }

    /// The simulator's first, stiffer model (`--profile ideal`).
    pub fn ideal() -> Self {
        Params {
            mass_kg: 0.436,
            tau_attitude_s: 0.12,
            tau_yaw_s: 0.10,
            k_vz_per_s: 4.0,
            drag_n_per_m_s: 0.26,
            drag_z_n_per_m_s: 0.35,
            max_thrust_to_weight: 2.0,
            compensate_vz_drag: false,
            vz_down_gain: 1.0,
            takeoff_gain_per_s: 1.5,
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

impl Default for Params {
    fn default() -> Self {
        Self::realistic()
    }
}

/// What the inner loops are asked to do this step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Setpoint {
    /// Motors on.
    pub motors_on: bool,
    /// Roll set-point, rad.
    pub roll_rad: f64,
    /// Pitch set-point, rad.
    pub pitch_rad: f64,
    /// Yaw-rate set-point, rad/s.
    pub yaw_rate_rad_s: f64,
    /// Vertical-speed set-point, m/s (up +).
    pub vz_m_s: f64,
}

/// The body's true state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Body {
    /// Position in the world frame, m.
    pub position_world_m: [f64; 3],
    /// Velocity in the world frame, m/s.
    pub velocity_world_m_s: [f64; 3],
    /// Roll, rad.
    pub roll_rad: f64,
    /// Pitch, rad.
    pub pitch_rad: f64,
    /// Yaw, rad in (-pi, pi].
    pub yaw_rad: f64,
    /// Body angular rates (roll, pitch, yaw), rad/s.
    pub rates_rad_s: [f64; 3],
    /// Specific force in the body frame (what accelerometers measure), m/s².
    pub specific_force_body_m_s2: [f64; 3],
    /// Thrust over weight this step (for the PWM option).
    pub thrust_ratio: f64,
}

pub use adis_common::angle::wrap_pi_f64 as wrap_pi;

impl Body {
    /// World-frame body z axis (thrust direction).
    pub fn z_body_world(&self) -> [f64; 3] {
        let (sr, cr) = self.roll_rad.sin_cos();
        let (sp, cp) = self.pitch_rad.sin_cos();
        let (sy, cy) = self.yaw_rad.sin_cos();
        [cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr]
    }

    /// Velocity in the yaw-only (heading) frame: (forward, left, up), m/s.
    pub fn velocity_heading_m_s(&self) -> [f64; 3] {
        let (sy, cy) = self.yaw_rad.sin_cos();
        let [vx, vy, vz] = self.velocity_world_m_s;
        [cy * vx + sy * vy, -sy * vx + cy * vy, vz]
    }

    /// Whether the body rests on the floor.
    pub fn on_ground(&self) -> bool {
        self.position_world_m[2] <= 1e-9
    }

    /// Advances by `dt_s` under `sp`, with the air moving at `wind_world_m_s`.
    pub fn step(&mut self, p: &Params, sp: &Setpoint, wind_world_m_s: [f64; 3], dt_s: f64) {
        let a_att = (dt_s / p.tau_attitude_s).min(1.0);
        let a_yaw = (dt_s / p.tau_yaw_s).min(1.0);
        let (roll_sp, pitch_sp, yaw_rate_sp) = if sp.motors_on {
            (sp.roll_rad, sp.pitch_rad, sp.yaw_rate_rad_s)
        } else {
            (0.0, 0.0, 0.0)
        };
        let old = (self.roll_rad, self.pitch_rad);
        if sp.motors_on || !self.on_ground() {
            self.roll_rad += (roll_sp - self.roll_rad) * a_att;
            self.pitch_rad += (pitch_sp - self.pitch_rad) * a_att;
        } else {
            self.roll_rad = 0.0;
            self.pitch_rad = 0.0;
        }
        let yaw_rate = self.rates_rad_s[2] + (yaw_rate_sp - self.rates_rad_s[2]) * a_yaw;
        let yaw_rate = if sp.motors_on { yaw_rate } else { 0.0 };
        self.yaw_rad = wrap_pi(self.yaw_rad + yaw_rate * dt_s);
        self.rates_rad_s = [
            (self.roll_rad - old.0) / dt_s,
            (self.pitch_rad - old.1) / dt_s,
            yaw_rate,
        ];

        let m = p.mass_kg;
        let tilt = (self.roll_rad.cos() * self.pitch_rad.cos()).max(0.3);
        let thrust_n = if sp.motors_on {
            let vz = self.velocity_world_m_s[2];
            let ff = if p.compensate_vz_drag {
                p.drag_z_n_per_m_s / m * vz
            } else {
                0.0
            };
            let a_z = G_M_S2 + p.k_vz_per_s * (sp.vz_m_s - vz) + ff;
            (m * a_z / tilt).clamp(0.0, p.max_thrust_to_weight * m * G_M_S2)
        } else {
            0.0
        };
        self.thrust_ratio = thrust_n / (m * G_M_S2);
        let zb = self.z_body_world();
        let mut acc = [0.0; 3];
        for (i, a) in acc.iter_mut().enumerate() {
            let b = if i == 2 {
                p.drag_z_n_per_m_s
            } else {
                p.drag_n_per_m_s
            };
            let rel = self.velocity_world_m_s[i] - wind_world_m_s[i];
            *a = thrust_n / m * zb[i] - b / m * rel;
        }
        acc[2] -= G_M_S2;

        let grounded = self.on_ground() && acc[2] <= 0.0;
        if grounded {
            self.velocity_world_m_s = [0.0; 3];
            self.position_world_m[2] = 0.0;
        } else {
            for (i, a) in acc.iter().enumerate() {
                self.velocity_world_m_s[i] += a * dt_s;
                self.position_world_m[i] += self.velocity_world_m_s[i] * dt_s;
            }
            if self.position_world_m[2] < 0.0 {
                // Touch-down: the floor absorbs the vertical speed and, with it, the slide.
                self.position_world_m[2] = 0.0;
                self.velocity_world_m_s = [0.0; 3];
            }
        }
        // Accelerometers measure specific force (acceleration minus gravity) in the body frame.
        let f_world = if grounded {
            [0.0, 0.0, G_M_S2]
        } else {
            [acc[0], acc[1], acc[2] + G_M_S2]
        };
        self.specific_force_body_m_s2 = self.world_to_body(f_world);
    }

    /// Rotates a world vector into the body frame (`R^T v`).
    pub fn world_to_body(&self, v: [f64; 3]) -> [f64; 3] {
        let (sr, cr) = self.roll_rad.sin_cos();
        let (sp, cp) = self.pitch_rad.sin_cos();
        let (sy, cy) = self.yaw_rad.sin_cos();
        // Rows of R^T are the columns of R = Rz Ry Rx.
        let x = [cy * cp, sy * cp, -sp];
        let y = [cy * sp * sr - sy * cr, sy * sp * sr + cy * cr, cp * sr];
        let z = [cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr];
        let dot = |a: [f64; 3]| a[0] * v[0] + a[1] * v[1] + a[2] * v[2];
        [dot(x), dot(y), dot(z)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(body: &mut Body, sp: Setpoint, secs: f64) {
        let p = Params::ideal();
        for _ in 0..(secs * 200.0) as usize {
            body.step(&p, &sp, [0.0; 3], 0.005);
        }
    }

    #[test]
    fn hover_thrust_holds_altitude() {
        let mut b = Body {
            position_world_m: [0.0, 0.0, 1.0],
            ..Body::default()
        };
        run(
            &mut b,
            Setpoint {
                motors_on: true,
                ..Setpoint::default()
            },
            5.0,
        );
        assert!((b.position_world_m[2] - 1.0).abs() < 1e-6);
        assert!((b.thrust_ratio - 1.0).abs() < 1e-6);
        assert!((b.specific_force_body_m_s2[2] - G_M_S2).abs() < 1e-6);
    }

    #[test]
    fn pitch_nose_down_moves_forward_and_roll_right_moves_right() {
        let mut b = Body {
            position_world_m: [0.0, 0.0, 1.0],
            ..Body::default()
        };
        run(
            &mut b,
            Setpoint {
                motors_on: true,
                pitch_rad: 0.1,
                ..Setpoint::default()
            },
            2.0,
        );
        assert!(b.position_world_m[0] > 0.5, "{:?}", b.position_world_m);
        assert!(b.position_world_m[1].abs() < 1e-9);
        assert!((b.position_world_m[2] - 1.0).abs() < 0.02);
        let mut b = Body {
            position_world_m: [0.0, 0.0, 1.0],
            yaw_rad: std::f64::consts::PI / 2.0,
            ..Body::default()
        };
        run(
            &mut b,
            Setpoint {
                motors_on: true,
                roll_rad: 0.1,
                ..Setpoint::default()
            },
            2.0,
        );
        // Facing +y, right is +x.
        assert!(b.position_world_m[0] > 0.5, "{:?}", b.position_world_m);
    }

    #[test]
    fn attitude_is_first_order() {
        let mut b = Body {
            position_world_m: [0.0, 0.0, 1.0],
            ..Body::default()
        };
        let p = Params::ideal();
        run(
            &mut b,
            Setpoint {
                motors_on: true,
                roll_rad: 0.2,
                ..Setpoint::default()
            },
            p.tau_attitude_s,
        );
        // After one time constant about 63 % of the step.
        let frac = b.roll_rad / 0.2;
        assert!((frac - 0.63).abs() < 0.03, "{frac}");
    }

    #[test]
    fn drag_limits_speed_and_motors_off_falls() {
        let mut b = Body {
            position_world_m: [0.0, 0.0, 2.0],
            ..Body::default()
        };
        run(
            &mut b,
            Setpoint {
                motors_on: true,
                pitch_rad: 0.2,
                ..Setpoint::default()
            },
            20.0,
        );
        let v = b.velocity_world_m_s[0];
        let terminal = 0.436 * G_M_S2 * 0.2f64.tan() / 0.26;
        assert!((v - terminal).abs() / terminal < 0.05, "{v} vs {terminal}");
        run(&mut b, Setpoint::default(), 2.0);
        assert!(b.on_ground());
        assert_eq!(b.velocity_world_m_s, [0.0; 3]);
    }
}
