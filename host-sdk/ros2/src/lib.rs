//! ROS 2 interop, sans-IO: what `adis ros2` (and `adis demo --ros2`) put on DDS and take from
//! it, and what the flight log writes in ROS 2 encoding (docs/ros2.md).
//!
//! - [`cdr`]: plain CDR, the encoding of ROS 2 messages on DDS and in bags;
//! - [`msg`]: the standard messages (PoseStamped, Odometry, BatteryState, String, TFMessage)
//!   with their CDR and their `ros2msg` schemas;
//! - this module: the topic names and QoS, the server-clock to UNIX-time stamp mapping, and
//!   [`BridgeCore`]: fixes and telemetry in, messages out; ROS commands and set-points in,
//!   ADIS link actions out (set-points clamped to the lab's flight volume).
//!
//! Times are arguments (`now_unix_ns`): the IO shell reads the clock.

pub mod cdr;
pub mod msg;

use adis_common::volume::FlightVolume;
use msg::{
    quaternion_rpy, yaw_of, BatteryState, Header, Odometry, Pose, PoseStamped, StringMsg, Time,
    TransformStamped,
};
use navdata::link::{Action, Failsafe, FlightPhase, MarkerFix, Telemetry, MAX_CONTROLLER_NAME};
use std::collections::{BTreeMap, VecDeque};

/// The world frame: the lab's floor frame (x, y on the floor, z up, metres), as the
/// localization server's fixes.
pub const WORLD_FRAME: &str = "world";

/// ROS topic of marker `id`'s pose.
pub fn marker_pose_topic(id: u16) -> String {
    format!("/adis/marker_{id}/pose")
}

/// ROS topic of drone `id`'s `leaf` (`odom`, `battery`, `state`, `setpoint`, `command`).
pub fn drone_topic(id: u16, leaf: &str) -> String {
    format!("/adis/drone_{id}/{leaf}")
}

/// The TF topic.
pub const TF_TOPIC: &str = "/tf";

/// The frame of drone `id`.
pub fn drone_frame(id: u16) -> String {
    format!("drone_{id}")
}

/// The DDS topic name of a ROS topic (ROS 2's `rt` prefix).
pub fn dds_topic(ros_topic: &str) -> String {
    format!("rt{ros_topic}")
}

/// The UDP ports DDS uses on ROS domain `domain`, first and last: the RTPS well-known ports
/// (port base 7400, domain gain 250; multicast discovery and user traffic at +0 and +1, each
/// participant's unicast pair from +10), so the whole block of 250 from 7400 + 250 x domain,
/// cut at 65535.
pub fn dds_ports(domain: u16) -> (u16, u16) {
    let first = 7400u32 + 250 * u32::from(domain);
    let last = first + 249;
    (first.min(65535) as u16, last.min(65535) as u16)
}

/// An nftables rule set (for `nft -f -`) that drops DDS traffic of ROS domain `domain`
/// arriving on any interface but loopback and `interfaces` (their names): the hard boundary
/// for a bridge confined to those interfaces (docs/ros2.md "Who may command").
pub fn nft_ruleset(domain: u16, interfaces: &[String]) -> String {
    let (first, last) = dds_ports(domain);
    let mut names = vec!["\"lo\"".to_string()];
    for n in interfaces {
        let q = format!("\"{n}\"");
        if !names.contains(&q) {
            names.push(q);
        }
    }
    format!(
        "# adis ros2: DDS of ROS domain {domain} (UDP {first}-{last}) only on {}\n\
         table inet adis_ros2_d{domain} {{\n\
         \tchain input {{\n\
         \t\ttype filter hook input priority filter; policy accept;\n\
         \t\tiifname != {{ {} }} udp dport {first}-{last} drop\n\
         \t}}\n\
         }}\n",
        names.join(", "),
        names.join(", "),
    )
}

/// The QoS of a topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Qos {
    /// Best effort, keep last 1, volatile: poses, odometry, tf, battery, state (the next
    /// sample replaces a lost one).
    BestEffortLast1,
    /// Reliable, keep last `depth`, volatile: commands and set-points.
    Reliable {
        /// History depth.
        depth: u16,
    },
}

/// The QoS of commands and set-points.
pub const COMMAND_QOS: Qos = Qos::Reliable { depth: 10 };
/// The QoS of everything the bridge publishes.
pub const STREAM_QOS: Qos = Qos::BestEffortLast1;

/// How many recent fixes [`StampClock`] keeps.
pub const STAMP_WINDOW: usize = 64;

/// A sender's clock that goes back by more than this has restarted (a localization server or
/// a drone's firmware started again): its offset is measured anew, ns. Smaller steps back are
/// the order of the messages (fixes of one output come from frames of different capture
/// times).
pub const CLOCK_RESTART_NS: i128 = 1_000_000_000;

/// Maps a sender's clock onto UNIX time: the localization server's (a fix's `timestamp_us`,
/// µs since the server started) or a drone's (a telemetry message's `time_us`, the
/// firmware's clock). The smallest (arrival − sender time) of the recent messages is taken as
/// the clocks' offset (the fastest message's network and processing delay is counted as zero,
/// as the firmware's `FixClock` does); a message's stamp is its sender time plus that offset.
/// A sender time more than [`CLOCK_RESTART_NS`] before the last one starts the offset anew.
#[derive(Debug, Clone, Default)]
pub struct StampClock {
    offsets_ns: VecDeque<i128>,
    last_ns: Option<i128>,
}

impl StampClock {
    /// A message of sender time `timestamp_us` arrived at `arrival_unix_ns`: its sender time
    /// in UNIX ns.
    pub fn stamp(&mut self, timestamp_us: u64, arrival_unix_ns: u64) -> u64 {
        let t_ns = timestamp_us as i128 * 1000;
        if self
            .last_ns
            .is_some_and(|last| t_ns + CLOCK_RESTART_NS < last)
        {
            self.offsets_ns.clear();
        }
        self.last_ns = Some(t_ns);
        if self.offsets_ns.len() == STAMP_WINDOW {
            self.offsets_ns.pop_front();
        }
        self.offsets_ns.push_back(arrival_unix_ns as i128 - t_ns);
        let off = self.offsets_ns.iter().copied().min().unwrap_or(0);
        (t_ns + off).clamp(0, u64::MAX as i128) as u64
    }
}

/// Who carries a marker, for its height (paper eq. 8).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarkerInfo {
    /// The drone that carries it and how far above its altimeter's zero (from the lab file).
    pub carrier: Option<(u16, f64)>,
    /// The height of its colour (0: on the floor or unknown).
    pub colour_height_m: f64,
}

/// A drone's altitude is used for its markers' height this long after its telemetry, ns.
pub const ALTITUDE_FRESH_NS: u64 = 500_000_000;

/// Fixes and telemetry in, ROS messages out; commands from ROS in, link actions out.
#[derive(Debug, Clone)]
pub struct BridgeCore {
    markers: BTreeMap<u16, MarkerInfo>,
    drones: Vec<u16>,
    volume: FlightVolume,
    altitude: BTreeMap<u16, (f64, u64)>,
    clock: StampClock,
    /// Each lab drone's clock (its telemetry's `time_us`) onto UNIX time.
    drone_clocks: BTreeMap<u16, StampClock>,
}

/// What a fix or a telemetry message becomes.
#[derive(Debug, Clone, PartialEq)]
pub enum Out {
    /// On [`marker_pose_topic`].
    MarkerPose(u16, PoseStamped),
    /// On `drone_topic(id, "odom")`.
    Odom(u16, Odometry),
    /// On `drone_topic(id, "battery")`.
    Battery(u16, BatteryState),
    /// On `drone_topic(id, "state")`.
    State(u16, StringMsg),
    /// On [`TF_TOPIC`] (one transform).
    Tf(TransformStamped),
}

/// Why a command from ROS is not forwarded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CommandError {
    /// Not one of the commands the bridge forwards.
    #[error("unknown command {0:?} (takeoff, land, emergency, start NAME, stop)")]
    Unknown(String),
    /// A controller name longer than the link takes.
    #[error("controller name longer than {MAX_CONTROLLER_NAME} bytes")]
    NameTooLong,
    /// A set-point in another frame than `world`.
    #[error("set-point in frame {0:?}, not \"world\"")]
    Frame(String),
    /// A set-point that is not finite.
    #[error("set-point is not finite")]
    NotFinite,
    /// A topic of no drone of the lab.
    #[error("no drone {0} in the lab")]
    UnknownDrone(u16),
}

/// A set-point after the flight volume.
#[derive(Debug, Clone, PartialEq)]
pub struct Setpoint {
    /// The link action.
    pub action: Action,
    /// Whether the position was moved into the volume.
    pub clamped: bool,
}

fn phase_name(p: FlightPhase) -> &'static str {
    match p {
        FlightPhase::Landed => "landed",
        FlightPhase::TakingOff => "taking_off",
        FlightPhase::Flying => "flying",
        FlightPhase::Landing => "landing",
        FlightPhase::Emergency => "emergency",
    }
}

fn failsafe_name(f: Failsafe) -> &'static str {
    match f {
        Failsafe::None => "none",
        Failsafe::FixStaleHover => "fix_stale_hover",
        Failsafe::FixLostLanding => "fix_lost_landing",
        Failsafe::NavdataStaleRerequest => "navdata_stale_rerequest",
        Failsafe::NavdataLostLanding => "navdata_lost_landing",
        Failsafe::BatteryLowLanding => "battery_low_landing",
        Failsafe::ControllerFault => "controller_fault",
    }
}

/// The `state` text of a telemetry message: `phase=P failsafe=F controller=NAME`.
pub fn state_text(t: &Telemetry) -> String {
    format!(
        "phase={} failsafe={} controller={}",
        phase_name(t.phase),
        failsafe_name(t.failsafe),
        if t.controller.is_empty() {
            "-"
        } else {
            t.controller.as_str()
        }
    )
}

/// A command's text (`takeoff`, `land`, `emergency`, `start NAME`, `stop`) as a link action.
pub fn parse_command(text: &str) -> Result<Action, CommandError> {
    let words: Vec<&str> = text.split_whitespace().collect();
    match words.as_slice() {
        ["takeoff"] => Ok(Action::Takeoff),
        ["land"] => Ok(Action::Land),
        ["emergency"] => Ok(Action::Emergency),
        ["stop"] => Ok(Action::StopController),
        ["start", name] => Ok(Action::StartController {
            name: heapless::String::try_from(*name).map_err(|_| CommandError::NameTooLong)?,
        }),
        _ => Err(CommandError::Unknown(text.chars().take(64).collect())),
    }
}

impl BridgeCore {
    /// A bridge for these markers and drones, commands kept in `volume`.
    pub fn new(
        markers: BTreeMap<u16, MarkerInfo>,
        drones: Vec<u16>,
        volume: FlightVolume,
    ) -> BridgeCore {
        BridgeCore {
            markers,
            drones,
            volume,
            altitude: BTreeMap::new(),
            clock: StampClock::default(),
            drone_clocks: BTreeMap::new(),
        }
    }

    /// The drones' ids.
    pub fn drones(&self) -> &[u16] {
        &self.drones
    }

    /// The markers' ids.
    pub fn markers(&self) -> impl Iterator<Item = u16> + '_ {
        self.markers.keys().copied()
    }

    /// The height of marker `id` at `now_unix_ns`, metres: its drone's altitude plus its
    /// offset while the drone's telemetry is fresh, else its colour's height.
    pub fn marker_height_m(&self, id: u16, now_unix_ns: u64) -> f64 {
        let Some(m) = self.markers.get(&id) else {
            return 0.0;
        };
        if let Some((drone, off)) = m.carrier {
            if let Some((alt, at)) = self.altitude.get(&drone) {
                if now_unix_ns.saturating_sub(*at) <= ALTITUDE_FRESH_NS {
                    return alt + off;
                }
            }
        }
        m.colour_height_m
    }

    /// One marker's fix, arrived at `now_unix_ns`: its pose in `world`, stamped with its
    /// capture time, the floor-plane position corrected by eq. 8 for the marker's height
    /// (its z; orientation unknown: identity).
    pub fn on_fix(&mut self, f: &MarkerFix, now_unix_ns: u64) -> Out {
        let stamp = self.clock.stamp(f.timestamp_us, now_unix_ns);
        let h = self.marker_height_m(f.marker_id, now_unix_ns);
        let floor = [f.position_world_m[0] as f64, f.position_world_m[1] as f64];
        let xy = adis_common::height::correct(
            floor,
            h,
            f.camera_height_m as f64,
            [
                f.camera_floor_point_m[0] as f64,
                f.camera_floor_point_m[1] as f64,
            ],
        )
        .unwrap_or(floor);
        let z = if h > 0.0 { h } else { 0.0 };
        Out::MarkerPose(
            f.marker_id,
            PoseStamped {
                header: Header {
                    stamp: Time::from_unix_ns(stamp),
                    frame_id: WORLD_FRAME.into(),
                },
                pose: Pose {
                    position_m: [xy[0], xy[1], z],
                    orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
                },
            },
        )
    }

    /// A drone's telemetry, arrived at `now_unix_ns`: odometry and tf (when its position is
    /// known), battery and state, stamped with the drone's time of the state (`time_us`, the
    /// firmware's clock, mapped onto UNIX time by a [`StampClock`] per drone of the lab; a
    /// drone that is not in the lab: the arrival).
    pub fn on_telemetry(&mut self, t: &Telemetry, now_unix_ns: u64) -> Vec<Out> {
        let id = t.drone_id;
        let mut out = Vec::with_capacity(4);
        if t.altitude_m.is_finite() {
            self.altitude.insert(id, (t.altitude_m as f64, now_unix_ns));
        }
        // Bounded: one clock per drone of the lab.
        let stamp = if self.drones.contains(&id) {
            self.drone_clocks
                .entry(id)
                .or_default()
                .stamp(t.time_us, now_unix_ns)
        } else {
            now_unix_ns
        };
        let header = Header {
            stamp: Time::from_unix_ns(stamp),
            frame_id: WORLD_FRAME.into(),
        };
        let p = t.position_world_m.map(|v| v as f64);
        let a = t.attitude_rad.map(|v| v as f64);
        let q = quaternion_rpy(a[0], a[1], a[2]);
        if p.iter().all(|v| v.is_finite()) && q.iter().all(|v| v.is_finite()) {
            let v = t
                .velocity_world_m_s
                .map(|v| if v.is_finite() { v as f64 } else { 0.0 });
            out.push(Out::Odom(
                id,
                Odometry {
                    header: header.clone(),
                    // The twist is in the world frame (the navdata velocities, rotated to it).
                    child_frame_id: WORLD_FRAME.into(),
                    pose: Pose {
                        position_m: p,
                        orientation_xyzw: q,
                    },
                    linear_m_s: v,
                    angular_rad_s: [0.0; 3],
                },
            ));
            out.push(Out::Tf(TransformStamped {
                header: header.clone(),
                child_frame_id: drone_frame(id),
                translation_m: p,
                rotation_xyzw: q,
            }));
        }
        out.push(Out::Battery(
            id,
            BatteryState {
                header: Header {
                    frame_id: drone_frame(id),
                    ..header
                },
                percentage: if t.battery_percent.is_finite() {
                    (t.battery_percent / 100.0).clamp(0.0, 1.0)
                } else {
                    f32::NAN
                },
                present: true,
            },
        ));
        out.push(Out::State(
            id,
            StringMsg {
                data: state_text(t),
            },
        ));
        out
    }

    /// A command for drone `id` from its `command` topic.
    pub fn command(&self, id: u16, text: &str) -> Result<Action, CommandError> {
        if !self.drones.contains(&id) {
            return Err(CommandError::UnknownDrone(id));
        }
        parse_command(text)
    }

    /// A set-point for drone `id` from its `setpoint` topic: in `world` (an empty frame id is
    /// taken as `world`), finite, clamped into the lab's flight volume; its yaw from the
    /// orientation (0 for a zero quaternion).
    pub fn setpoint(&self, id: u16, p: &PoseStamped) -> Result<Setpoint, CommandError> {
        if !self.drones.contains(&id) {
            return Err(CommandError::UnknownDrone(id));
        }
        let frame = p.header.frame_id.as_str();
        if !(frame.is_empty() || frame == WORLD_FRAME) {
            return Err(CommandError::Frame(frame.chars().take(64).collect()));
        }
        let pos = p.pose.position_m;
        if !pos.iter().all(|v| v.is_finite()) {
            return Err(CommandError::NotFinite);
        }
        let q = p.pose.orientation_xyzw;
        let yaw = if q.iter().all(|v| *v == 0.0) {
            0.0
        } else {
            let y = yaw_of(q);
            if !y.is_finite() {
                return Err(CommandError::NotFinite);
            }
            y
        };
        let want = pos.map(|v| v.clamp(-1e6, 1e6) as f32);
        let got = self.volume.clamp(want);
        Ok(Setpoint {
            clamped: got != want,
            action: Action::SetSetpoint {
                position_world_m: got,
                yaw_rad: yaw as f32,
            },
        })
    }
}

#[cfg(test)]
mod firewall_tests {
    use super::*;

    #[test]
    fn the_ports_are_the_rtps_well_known_block_of_the_domain() {
        // Domain 0: SPDP multicast 7400, user multicast 7401, participant 0 unicast 7410/7411.
        assert_eq!(dds_ports(0), (7400, 7649));
        assert_eq!(dds_ports(103), (33150, 33399));
        // ROS's largest domain id: the block is cut at the last port.
        assert_eq!(dds_ports(232), (65400, 65535));
        assert_eq!(dds_ports(u16::MAX), (65535, 65535));
    }

    #[test]
    fn the_rule_set_drops_the_domain_on_every_other_interface() {
        let r = nft_ruleset(103, &["eth1".to_string()]);
        assert!(r.contains("table inet adis_ros2_d103 {"), "{r}");
        assert!(
            r.contains("iifname != { \"lo\", \"eth1\" } udp dport 33150-33399 drop"),
            "{r}"
        );
        assert!(r.contains("type filter hook input priority filter; policy accept;"));
        // Loopback once, whatever the caller names.
        let r = nft_ruleset(
            0,
            &["lo".to_string(), "eth1".to_string(), "eth1".to_string()],
        );
        assert!(r.contains("{ \"lo\", \"eth1\" }"), "{r}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn core() -> BridgeCore {
        let mut m = BTreeMap::new();
        m.insert(
            1,
            MarkerInfo {
                carrier: Some((1, 0.0)),
                colour_height_m: 0.0,
            },
        );
        BridgeCore::new(m, vec![1], FlightVolume::default())
    }

    #[test]
    fn names_are_ros_2_s() {
        assert_eq!(dds_topic(&marker_pose_topic(1)), "rt/adis/marker_1/pose");
        assert_eq!(drone_topic(2, "odom"), "/adis/drone_2/odom");
    }

    #[test]
    fn stamps_take_the_fastest_fix() {
        let mut c = StampClock::default();
        assert_eq!(c.stamp(1_000, 10_000_000), 10_000_000);
        // 2 ms slower: stamped at the first fix's offset.
        assert_eq!(c.stamp(2_000, 13_000_000), 11_000_000);
        // A little out of order (another frame's fix): the same offset.
        assert_eq!(c.stamp(1_500, 12_000_000), 10_500_000);
    }

    #[test]
    fn a_restarted_sender_is_mapped_anew() {
        let mut c = StampClock::default();
        // A server up for 100 s, its fixes 1 ms on the way.
        let s = 1_000_000_000_000u64; // UNIX ns of its start
        assert_eq!(
            c.stamp(100_000_000, s + 100_001_000_000),
            s + 100_001_000_000
        );
        // It restarts 10 s later: its clock is at 0.5 s. Stamped from its new offset, not
        // 100 s in the past by the old one.
        let restart = s + 110_000_000_000;
        let got = c.stamp(500_000, restart + 500_000_000 + 2_000_000);
        assert_eq!(got, restart + 502_000_000);
    }

    #[test]
    fn telemetry_is_stamped_with_the_drones_time() {
        let mut c = core();
        let t = |time_us| Telemetry {
            drone_id: 1,
            time_us,
            position_world_m: [0.0, 0.0, 1.0],
            ..Telemetry::default()
        };
        let odom_stamp = |out: Vec<Out>| {
            out.into_iter()
                .find_map(|o| match o {
                    Out::Odom(_, m) => Some(m.header.stamp),
                    _ => None,
                })
                .unwrap()
        };
        let base = 5_000_000_000u64;
        // The drone's state at 2.0 s arrives 1 ms later; the next, at 2.1 s, 40 ms later
        // (Wi-Fi): stamped at 2.1 s on the first one's offset, not at its arrival.
        assert_eq!(
            odom_stamp(c.on_telemetry(&t(2_000_000), base + 1_000_000)),
            Time::from_unix_ns(base + 1_000_000)
        );
        assert_eq!(
            odom_stamp(c.on_telemetry(&t(2_100_000), base + 140_000_000)),
            Time::from_unix_ns(base + 101_000_000)
        );
        // A drone that is not in the lab: its arrival.
        let stranger = Telemetry {
            drone_id: 77,
            ..t(9)
        };
        assert_eq!(
            odom_stamp(c.on_telemetry(&stranger, base + 7)),
            Time::from_unix_ns(base + 7)
        );
    }

    #[test]
    fn a_flying_marker_is_corrected_by_its_altitude() {
        let mut c = core();
        let mut t = Telemetry {
            drone_id: 1,
            altitude_m: 1.0,
            ..Telemetry::default()
        };
        t.position_world_m = [1.0, 0.0, 1.0];
        let outs = c.on_telemetry(&t, 1_000);
        assert_eq!(outs.len(), 4);
        // Camera 3 m above (0, 0) sees a marker 1 m up at x = 1 on the floor at x = 1.5.
        let f = MarkerFix {
            marker_id: 1,
            timestamp_us: 1,
            position_world_m: [1.5, 0.0, 0.0],
            camera_height_m: 3.0,
            ..MarkerFix::default()
        };
        let Out::MarkerPose(1, p) = c.on_fix(&f, 2_000) else {
            panic!()
        };
        assert!((p.pose.position_m[0] - 1.0).abs() < 1e-6);
        assert_eq!(p.pose.position_m[2], 1.0);
        assert_eq!(p.header.frame_id, "world");
        // Stale telemetry: on the floor again.
        let Out::MarkerPose(1, p) = c.on_fix(&f, 2_000 + ALTITUDE_FRESH_NS) else {
            panic!()
        };
        assert!((p.pose.position_m[0] - 1.5).abs() < 1e-6);
    }

    #[test]
    fn commands_and_setpoints() {
        let c = core();
        assert_eq!(c.command(1, " takeoff "), Ok(Action::Takeoff));
        assert!(matches!(
            c.command(1, "start figure8"),
            Ok(Action::StartController { .. })
        ));
        assert!(c.command(1, "setpoint 1 2 3").is_err());
        assert_eq!(c.command(2, "land"), Err(CommandError::UnknownDrone(2)));
        let mut p = PoseStamped::default();
        p.pose.position_m = [100.0, 0.0, 1.0];
        p.header.frame_id = "world".into();
        let s = c.setpoint(1, &p).unwrap();
        assert!(s.clamped);
        let Action::SetSetpoint {
            position_world_m, ..
        } = s.action
        else {
            panic!()
        };
        assert!(FlightVolume::default().contains(position_world_m));
        p.header.frame_id = "map".into();
        assert!(matches!(c.setpoint(1, &p), Err(CommandError::Frame(_))));
        p.header.frame_id = "world".into();
        p.pose.position_m[0] = f64::NAN;
        assert_eq!(c.setpoint(1, &p), Err(CommandError::NotFinite));
    }
}

#[cfg(test)]
mod props {
    use super::msg::*;
    use proptest::prelude::*;

    fn text() -> impl Strategy<Value = String> {
        "[a-z_0-9 ]{0,40}"
    }

    fn header() -> impl Strategy<Value = Header> {
        (any::<i32>(), 0u32..1_000_000_000, text()).prop_map(|(sec, nanosec, frame_id)| Header {
            stamp: Time { sec, nanosec },
            frame_id,
        })
    }

    fn pose() -> impl Strategy<Value = Pose> {
        (
            prop::array::uniform3(-1e6f64..1e6),
            prop::array::uniform4(-1.0f64..1.0),
        )
            .prop_map(|(position_m, orientation_xyzw)| Pose {
                position_m,
                orientation_xyzw,
            })
    }

    proptest! {
        // The reader takes any bytes without panicking (an error or a message).
        #[test]
        fn any_bytes_decode_or_fail_cleanly(b in prop::collection::vec(any::<u8>(), 0..300)) {
            let _ = PoseStamped::decode(&b);
            let _ = StringMsg::decode(&b);
            let _ = Odometry::decode(&b);
            let _ = BatteryState::decode(&b);
            let _ = TfMessage::decode(&b);
        }

        #[test]
        fn messages_round_trip(h in header(), p in pose(), s in text(), pct in 0.0f32..1.0) {
            let ps = PoseStamped { header: h.clone(), pose: p };
            prop_assert_eq!(PoseStamped::decode(&ps.encode()).unwrap(), ps.clone());
            let o = Odometry { header: h.clone(), child_frame_id: s.clone(), pose: p, linear_m_s: p.position_m, angular_rad_s: [1.0, 2.0, 3.0] };
            prop_assert_eq!(Odometry::decode(&o.encode()).unwrap(), o);
            let b = BatteryState { header: h.clone(), percentage: pct, present: true };
            prop_assert_eq!(BatteryState::decode(&b.encode()).unwrap(), b);
            let m = StringMsg { data: s.clone() };
            prop_assert_eq!(StringMsg::decode(&m.encode()).unwrap(), m);
            let t = TfMessage { transforms: vec![TransformStamped { header: h, child_frame_id: s, translation_m: p.position_m, rotation_xyzw: p.orientation_xyzw }; 2] };
            prop_assert_eq!(TfMessage::decode(&t.encode()).unwrap(), t);
        }

        // A truncated message is an error, never a shorter message.
        #[test]
        fn truncation_is_an_error(h in header(), p in pose(), cut in 1usize..60) {
            let b = PoseStamped { header: h, pose: p }.encode();
            let n = b.len().saturating_sub(cut);
            prop_assert!(PoseStamped::decode(&b[..n]).is_err());
        }

        // Every set-point that decodes is forwarded inside the flight volume, or refused.
        #[test]
        fn setpoints_stay_in_the_volume(b in prop::collection::vec(any::<u8>(), 0..120), x in -1e9f64..1e9, y in -1e9f64..1e9, z in -1e9f64..1e9) {
            let c = super::tests_core();
            let mut cands = vec![PoseStamped { header: Header { frame_id: "world".into(), ..Header::default() }, pose: Pose { position_m: [x, y, z], orientation_xyzw: [0.0, 0.0, 0.0, 1.0] } }];
            if let Ok(p) = PoseStamped::decode(&b) { cands.push(p); }
            for p in cands {
                if let Ok(s) = c.setpoint(1, &p) {
                    let navdata::link::Action::SetSetpoint { position_world_m, yaw_rad } = s.action else { panic!() };
                    prop_assert!(adis_common::volume::FlightVolume::default().contains(position_world_m));
                    prop_assert!(yaw_rad.is_finite());
                }
            }
        }
    }
}

#[cfg(test)]
fn tests_core() -> BridgeCore {
    let mut m = BTreeMap::new();
    m.insert(
        1,
        MarkerInfo {
            carrier: Some((1, 0.0)),
            colour_height_m: 0.0,
        },
    );
    BridgeCore::new(m, vec![1], FlightVolume::default())
}
