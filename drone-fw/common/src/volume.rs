//! The lab's flight volume: an axis-aligned box in world metres that every set-point must lie
//! in (the flight core refuses the others) and that the core's supervisor keeps a flying drone
//! in (it hovers at the edge rather than cross it). One type for the firmware's configuration
//! (`[flight_volume]` of `adis-fw.toml`) and the lab file's (`[flight_volume]` of `lab.toml`),
//! so the host refuses early with the same rule the drone applies.

/// An axis-aligned box, world frame, metres. The bounds are inclusive: a set-point exactly on a
/// face is inside. A NaN or infinite coordinate is never inside.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlightVolume {
    /// Smallest x, m.
    pub x_min_m: f32,
    /// Largest x, m.
    pub x_max_m: f32,
    /// Smallest y, m.
    pub y_min_m: f32,
    /// Largest y, m.
    pub y_max_m: f32,
    /// Lowest set-point height, m (the floor: 0).
    pub z_min_m: f32,
    /// Highest set-point height, m (below the cameras and the ceiling).
    pub z_max_m: f32,
}

impl Default for FlightVolume {
    /// 8 x 8 m around the world origin, up to 2.5 m: larger than any lab's camera coverage we
    /// know (the simulated labs' cameras cover less than 5 x 3 m) and below a 3 m ceiling
    /// camera. A lab sets its own in `[flight_volume]`.
    fn default() -> Self {
        FlightVolume {
            x_min_m: -4.0,
            x_max_m: 4.0,
            y_min_m: -4.0,
            y_max_m: 4.0,
            z_min_m: 0.0,
            z_max_m: 2.5,
        }
    }
}

/// Why a [`FlightVolume`] is not a box.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VolumeError {
    /// A bound is NaN or infinite.
    NotFinite,
    /// A minimum is not below its maximum (`x`, `y` or `z`).
    Empty(char),
    /// `z_max_m` is not above the floor.
    NoHeight,
}

impl core::fmt::Display for VolumeError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            VolumeError::NotFinite => f.write_str("every bound must be a finite number"),
            VolumeError::Empty(axis) => write!(f, "{axis}_min_m must be below {axis}_max_m"),
            VolumeError::NoHeight => f.write_str("z_max_m must be above 0"),
        }
    }
}

impl FlightVolume {
    /// Checks that the box is one: finite bounds, each minimum below its maximum, room above
    /// the floor.
    pub fn validate(&self) -> Result<(), VolumeError> {
        let all = [
            self.x_min_m,
            self.x_max_m,
            self.y_min_m,
            self.y_max_m,
            self.z_min_m,
            self.z_max_m,
        ];
        if !all.iter().all(|v| v.is_finite()) {
            return Err(VolumeError::NotFinite);
        }
        for (axis, lo, hi) in [
            ('x', self.x_min_m, self.x_max_m),
            ('y', self.y_min_m, self.y_max_m),
            ('z', self.z_min_m, self.z_max_m),
        ] {
            if lo >= hi {
                return Err(VolumeError::Empty(axis));
            }
        }
        if self.z_max_m <= 0.0 {
            return Err(VolumeError::NoHeight);
        }
        Ok(())
    }

    /// Whether `p` is inside (faces included). False for any NaN or infinite coordinate.
    pub fn contains(&self, p: [f32; 3]) -> bool {
        // Written so that a NaN compares false and so is outside.
        (p[0] >= self.x_min_m && p[0] <= self.x_max_m)
            && (p[1] >= self.y_min_m && p[1] <= self.y_max_m)
            && (p[2] >= self.z_min_m && p[2] <= self.z_max_m)
    }

    /// The centre of the box at mid-height.
    pub fn centre(&self) -> [f32; 3] {
        [
            0.5 * (self.x_min_m + self.x_max_m),
            0.5 * (self.y_min_m + self.y_max_m),
            0.5 * (self.z_min_m + self.z_max_m),
        ]
    }

    /// The nearest point of the box to `p`; a NaN coordinate becomes the centre's.
    pub fn clamp(&self, p: [f32; 3]) -> [f32; 3] {
        let c = self.centre();
        let one = |v: f32, lo: f32, hi: f32, mid: f32| {
            if v.is_nan() {
                mid
            } else {
                v.clamp(lo, hi)
            }
        };
        [
            one(p[0], self.x_min_m, self.x_max_m, c[0]),
            one(p[1], self.y_min_m, self.y_max_m, c[1]),
            one(p[2], self.z_min_m, self.z_max_m, c[2]),
        ]
    }

    /// The axes on which a drone at `p` (m) moving at `v` (m/s) and accelerating at `a`
    /// (m/s², what its command asks, for `cmd_s` seconds) would leave the box through a side
    /// or the top, given that it then needs `stop_s` seconds of its speed plus a braking at
    /// `brake_m_s2` to stop: bit 0 x, bit 1 y, bit 2 z (the floor is not guarded: landing
    /// goes there). An axis counts only if the drone is moving or pushing outwards on it, so a
    /// drone at the edge may always come back in. A NaN input counts as leaving on that axis.
    pub fn leaving(&self, p: [f32; 3], v: [f32; 3], a: [f32; 3], horizon: Horizon) -> u8 {
        let Horizon {
            cmd_s,
            stop_s,
            brake_m_s2,
        } = horizon;
        let brake = if brake_m_s2 > 0.0 { brake_m_s2 } else { 1.0 };
        let mut out = 0u8;
        let faces = [
            (Some(self.x_min_m), self.x_max_m),
            (Some(self.y_min_m), self.y_max_m),
            (None, self.z_max_m),
        ];
        for (i, (lo, hi)) in faces.into_iter().enumerate() {
            let (pi, vi, ai) = (p[i], v[i], a[i]);
            if !(pi.is_finite() && vi.is_finite() && ai.is_finite()) {
                out |= 1 << i;
                continue;
            }
            // Where it would stop: the command for `cmd_s`, that speed for `stop_s`, braking.
            let ve = vi + ai * cmd_s;
            let stop = pi + vi * cmd_s + ve * stop_s + ve * ve.abs() / (2.0 * brake);
            let up = stop > hi && (vi > 0.0 || ai > 0.0);
            let down = lo.is_some_and(|lo| stop < lo && (vi < 0.0 || ai < 0.0));
            if up || down {
                out |= 1 << i;
            }
        }
        out
    }
}

/// How far ahead [`FlightVolume::leaving`] looks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Horizon {
    /// How long the command acts before the drone brakes, s (a tick and the link's delay).
    pub cmd_s: f32,
    /// How long the drone keeps its speed once told to hover, s (its attitude's response).
    pub stop_s: f32,
    /// Its braking then, m/s².
    pub brake_m_s2: f32,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inside_outside_and_the_faces() {
        let v = FlightVolume::default();
        assert!(v.validate().is_ok());
        assert!(v.contains([0.0, 0.0, 1.0]));
        // The faces are inside.
        assert!(v.contains([4.0, -4.0, 2.5]));
        assert!(v.contains([-4.0, 4.0, 0.0]));
        for p in [
            [3e38, 0.0, 1.0],
            [f32::NAN, 0.0, 1.0],
            [0.0, f32::INFINITY, 1.0],
            [0.0, 0.0, 50.0],
            [0.0, 0.0, -0.01],
            [4.001, 0.0, 1.0],
        ] {
            assert!(!v.contains(p), "{p:?}");
        }
        assert_eq!(v.clamp([9.0, f32::NAN, -1.0]), [4.0, 0.0, 0.0]);
        let bad = FlightVolume {
            x_min_m: 1.0,
            x_max_m: 1.0,
            ..v
        };
        assert_eq!(bad.validate(), Err(VolumeError::Empty('x')));
        let bad = FlightVolume {
            z_max_m: f32::NAN,
            ..v
        };
        assert_eq!(bad.validate(), Err(VolumeError::NotFinite));
    }

    const H: Horizon = Horizon {
        cmd_s: 0.1,
        stop_s: 0.5,
        brake_m_s2: 2.0,
    };

    #[test]
    fn leaving_counts_only_outward_motion() {
        let v = FlightVolume::default();
        // 1 m/s towards x = 4 from 3.5 m: it would stop beyond the wall.
        assert_eq!(v.leaving([3.5, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0; 3], H), 1);
        // The same speed away from the wall, or standing still: free.
        assert_eq!(v.leaving([3.5, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0; 3], H), 0);
        assert_eq!(v.leaving([3.9, 0.0, 1.0], [0.0; 3], [0.0; 3], H), 0);
        // At the wall, pushing out: held; beyond it, coming back: free.
        assert_eq!(v.leaving([4.0, 0.0, 1.0], [0.0; 3], [1.0, 0.0, 0.0], H), 1);
        assert_eq!(
            v.leaving([4.2, 0.0, 1.0], [-0.1, 0.0, 0.0], [-1.0, 0.0, 0.0], H),
            0
        );
        // y's low side and the ceiling.
        assert_eq!(
            v.leaving([0.0, -3.8, 2.4], [0.0, -0.5, 0.3], [0.0; 3], H),
            0b110
        );
        // The floor is not guarded.
        assert_eq!(v.leaving([0.0, 0.0, 0.1], [0.0, 0.0, -1.0], [0.0; 3], H), 0);
    }
}
