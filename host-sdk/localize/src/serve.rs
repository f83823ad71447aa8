//! The server's cycle output, sans-IO: the drones' telemetry altitudes that set their
//! markers' heights, the pipeline's fixes as link markers, and who gets which (each drone
//! the fixes of the markers it carries, each subscriber every marker's), in datagrams of at
//! most [`MAX_MARKERS`].

use crate::config::{Drone, Lab};
use crate::pipeline::Fix;
use crate::schedule::ServerTime;
use navdata::link::{MarkerFix, Telemetry, MAX_MARKERS};
use std::collections::HashMap;
use std::net::SocketAddr;
use std::time::Duration;

/// How long a drone's telemetry altitude is used after it arrived (telemetry comes at about
/// 10 Hz: a few lost datagrams do not matter; a drone gone silent is taken at the floor again).
pub const ALTITUDE_FRESH: Duration = Duration::from_millis(600);

/// Fixes as link markers, each stamped with the capture time of its newest measurement
/// ([`Fix::timestamp_us`], microseconds on the server's clock).
pub fn marker_fixes(fixes: &[Fix]) -> Vec<MarkerFix> {
    fixes
        .iter()
        .map(|f| {
            // A marker tracked at its live height goes out as its camera sees it, for the
            // drone's eq. 8 (z 0: an apparent floor point).
            let p = f.apparent_position_m();
            let z = if f.live_height_m.is_some() {
                0.0
            } else {
                f.assumed_height_m
            };
            MarkerFix {
                marker_id: f.track.id,
                timestamp_us: f.timestamp_us,
                position_world_m: [p[0] as f32, p[1] as f32, z as f32],
                velocity_world_m_s: [
                    f.track.velocity_m_s[0] as f32,
                    f.track.velocity_m_s[1] as f32,
                    f32::NAN,
                ],
                quality: if f.seen {
                    1.0
                } else {
                    (0.8 - 0.1 * f.track.misses as f32).max(0.1)
                },
                camera_id: f.camera_ids.first().copied().unwrap_or(0),
                camera_height_m: f.camera_height_m as f32,
                camera_floor_point_m: [
                    f.camera_floor_point_m[0] as f32,
                    f.camera_floor_point_m[1] as f32,
                ],
            }
        })
        .collect()
}

/// The drones' newest telemetry altitudes.
#[derive(Debug, Clone, Default)]
pub struct Altitudes {
    /// Drone id: altitude (m) and when it arrived.
    by_drone: HashMap<u16, (f64, ServerTime)>,
}

impl Altitudes {
    /// No altitudes yet.
    pub fn new() -> Altitudes {
        Altitudes::default()
    }

    /// A drone's telemetry, arrived at `now`: false (refused) if its altitude is not finite.
    pub fn telemetry(&mut self, now: ServerTime, t: &Telemetry) -> bool {
        if !t.altitude_m.is_finite() {
            return false;
        }
        self.by_drone
            .insert(t.drone_id, (f64::from(t.altitude_m), now));
        true
    }

    /// The height of each of `drones`' markers at `now`: its drone's altitude plus the
    /// markers' offset (at least 0) while the telemetry is fresh ([`ALTITUDE_FRESH`]), None
    /// (unknown) otherwise.
    pub fn marker_heights(&self, now: ServerTime, drones: &[Drone]) -> Vec<(u16, Option<f64>)> {
        let mut out = Vec::new();
        for d in drones {
            let h = self
                .by_drone
                .get(&d.id)
                .filter(|(_, at)| now.saturating_since(*at) <= ALTITUDE_FRESH)
                .map(|(h, _)| (h + d.marker_height_m).max(0.0));
            out.extend(d.markers.iter().map(|m| (*m, h)));
        }
        out
    }
}

/// One datagram's worth of fixes and where it goes.
#[derive(Debug, Clone, PartialEq)]
pub struct Outgoing {
    /// The destination.
    pub to: SocketAddr,
    /// Its link receiver id: the drone's id, or `navdata::link::ANY_RECEIVER` for a
    /// subscriber (whoever listens there).
    pub receiver: u16,
    /// The fixes, at most [`MAX_MARKERS`].
    pub markers: heapless::Vec<MarkerFix, MAX_MARKERS>,
}

/// Who gets which of a cycle's `markers`, in sending order: each drone of `lab` (lab order)
/// the fixes of its own markers (nothing if none), then each subscriber all of them.
pub fn route(lab: &Lab, markers: &[MarkerFix]) -> Vec<Outgoing> {
    let mut out = Vec::new();
    let mut chunks = |to: SocketAddr, receiver: u16, mine: &[MarkerFix]| {
        for chunk in mine.chunks(MAX_MARKERS) {
            let mut v = heapless::Vec::new();
            for m in chunk {
                let _ = v.push(*m);
            }
            out.push(Outgoing {
                to,
                receiver,
                markers: v,
            });
        }
    };
    for d in &lab.drones {
        let mine: Vec<MarkerFix> = markers
            .iter()
            .filter(|m| d.markers.contains(&m.marker_id))
            .cloned()
            .collect();
        chunks(d.fixes_to, d.id, &mine);
    }
    for s in &lab.subscribers {
        chunks(*s, navdata::link::ANY_RECEIVER, markers);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fuse::FusionParams;
    use crate::tracker::TrackerParams;

    fn drone(id: u16, markers: Vec<u16>, marker_height_m: f64) -> Drone {
        Drone {
            id,
            fixes_to: format!("127.0.8.{id}:5570").parse().unwrap(),
            markers,
            marker_height_m,
        }
    }

    fn telemetry(drone_id: u16, altitude_m: f32) -> Telemetry {
        Telemetry {
            drone_id,
            altitude_m,
            ..Telemetry::default()
        }
    }

    #[test]
    fn altitudes_hold_while_fresh() {
        let t = ServerTime::from_ms;
        let drones = [drone(1, vec![10, 11], 0.05), drone(2, vec![20], -2.0)];
        let mut a = Altitudes::new();
        assert_eq!(
            a.marker_heights(t(0), &drones),
            vec![(10, None), (11, None), (20, None)]
        );
        assert!(a.telemetry(t(100), &telemetry(1, 1.0)));
        assert!(!a.telemetry(t(100), &telemetry(2, f32::NAN)));
        assert!(a.telemetry(t(200), &telemetry(2, 1.5)));
        let h = |v: Vec<(u16, Option<f64>)>| -> Vec<Option<i64>> {
            v.into_iter()
                .map(|(_, h)| h.map(|h| (h * 1000.0).round() as i64))
                .collect()
        };
        // Drone 2's markers are below its altimeter's zero: the floor at most.
        assert_eq!(
            h(a.marker_heights(t(700), &drones)),
            vec![Some(1050), Some(1050), Some(0)]
        );
        // 600 ms after it came drone 1's altitude is stale.
        assert_eq!(
            h(a.marker_heights(t(701), &drones)),
            vec![None, None, Some(0)]
        );
        assert_eq!(h(a.marker_heights(t(801), &drones)), vec![None, None, None]);
    }

    #[test]
    fn each_drone_gets_its_markers_and_each_subscriber_all_in_chunks() {
        let sub: SocketAddr = "127.0.8.9:5575".parse().unwrap();
        let lab = Lab {
            key: navdata::link::LinkKey::from_bytes([7; 32]),
            rate_hz: 30.0,
            sender_id: 1,
            subscribers: vec![sub],
            camera_listen: None,
            telemetry_listen: None,
            tracker: TrackerParams::default(),
            fusion: FusionParams::default(),
            colours: Vec::new(),
            cameras: Vec::new(),
            markers: Vec::new(),
            drones: vec![drone(1, vec![1, 2], 0.0), drone(2, vec![99], 0.0)],
            replay: adis_vision::stamp::ReplayPacing::default(),
            flight_volume: None,
        };
        let markers: Vec<MarkerFix> = (1..=30)
            .map(|marker_id| MarkerFix {
                marker_id,
                ..MarkerFix::default()
            })
            .collect();
        let out = route(&lab, &markers);
        let got: Vec<(SocketAddr, Vec<u16>)> = out
            .iter()
            .map(|o| (o.to, o.markers.iter().map(|m| m.marker_id).collect()))
            .collect();
        let d1 = lab.drones[0].fixes_to;
        assert_eq!(
            got,
            vec![
                (d1, vec![1, 2]),
                (sub, (1..=24).collect()),
                (sub, (25..=30).collect()),
            ]
        );
        assert!(route(&lab, &[]).is_empty());
    }
}
