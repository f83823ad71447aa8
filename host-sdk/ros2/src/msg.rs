//! The ROS 2 standard messages ADIS speaks, with their CDR encoding ([`crate::cdr`]) and their
//! `ros2msg` definitions (what a ROS 2 bag's MCAP schema holds: the message's definition, then
//! each type it uses after a line of 80 `=` and `MSG: package/Type`).

use crate::cdr::{CdrError, Reader, Writer};

/// A ROS 2 message type.
pub trait RosMessage: Sized {
    /// Its ROS name, `package/msg/Type`.
    const ROS_NAME: &'static str;
    /// Its DDS type name, `package::msg::dds_::Type_`.
    const DDS_NAME: &'static str;
    /// Its `ros2msg` definition with those of the types it uses.
    fn schema() -> String;
    /// Its CDR bytes (encapsulation header included).
    fn encode(&self) -> Vec<u8>;
    /// Reads one from CDR bytes.
    fn decode(bytes: &[u8]) -> Result<Self, CdrError>;
}

const SEP: &str =
    "\n================================================================================\nMSG: ";

const TIME: (&str, &str) = ("builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n");
const HEADER: (&str, &str) = (
    "std_msgs/Header",
    "builtin_interfaces/Time stamp\nstring frame_id\n",
);
const POINT: (&str, &str) = ("geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z\n");
const VECTOR3: (&str, &str) = ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n");
const QUATERNION: (&str, &str) = (
    "geometry_msgs/Quaternion",
    "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
);
const POSE: (&str, &str) = (
    "geometry_msgs/Pose",
    "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
);
const POSE_COV: (&str, &str) = (
    "geometry_msgs/PoseWithCovariance",
    "geometry_msgs/Pose pose\nfloat64[36] covariance\n",
);
const TWIST: (&str, &str) = (
    "geometry_msgs/Twist",
    "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n",
);
const TWIST_COV: (&str, &str) = (
    "geometry_msgs/TwistWithCovariance",
    "geometry_msgs/Twist twist\nfloat64[36] covariance\n",
);
const TRANSFORM: (&str, &str) = (
    "geometry_msgs/Transform",
    "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n",
);
const TRANSFORM_STAMPED: (&str, &str) = (
    "geometry_msgs/TransformStamped",
    "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n",
);

fn schema(main: &str, deps: &[(&str, &str)]) -> String {
    let mut s = main.to_string();
    for (name, def) in deps {
        s.push_str(SEP);
        s.push_str(name);
        s.push('\n');
        s.push_str(def);
    }
    s
}

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Time {
    /// Seconds since the UNIX epoch.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

impl Time {
    /// The time `ns` nanoseconds after the UNIX epoch (saturating in 2038).
    pub fn from_unix_ns(ns: u64) -> Time {
        Time {
            sec: (ns / 1_000_000_000).min(i32::MAX as u64) as i32,
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }

    /// Nanoseconds since the UNIX epoch (0 before it).
    pub fn unix_ns(&self) -> u64 {
        (self.sec.max(0) as u64) * 1_000_000_000 + self.nanosec as u64
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Header {
    /// When.
    pub stamp: Time,
    /// The frame the data is in.
    pub frame_id: String,
}

impl Header {
    fn write(&self, w: &mut Writer) {
        w.i32(self.stamp.sec);
        w.u32(self.stamp.nanosec);
        w.string(&self.frame_id);
    }
    fn read(r: &mut Reader) -> Result<Header, CdrError> {
        Ok(Header {
            stamp: Time {
                sec: r.i32()?,
                nanosec: r.u32()?,
            },
            frame_id: r.string()?,
        })
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose {
    /// Position, metres.
    pub position_m: [f64; 3],
    /// Orientation quaternion x, y, z, w.
    pub orientation_xyzw: [f64; 4],
}

impl Pose {
    fn write(&self, w: &mut Writer) {
        for v in self.position_m.iter().chain(&self.orientation_xyzw) {
            w.f64(*v);
        }
    }
    fn read(r: &mut Reader) -> Result<Pose, CdrError> {
        let mut p = Pose::default();
        for v in p.position_m.iter_mut().chain(p.orientation_xyzw.iter_mut()) {
            *v = r.f64()?;
        }
        Ok(p)
    }
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PoseStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The pose.
    pub pose: Pose,
}

impl RosMessage for PoseStamped {
    const ROS_NAME: &'static str = "geometry_msgs/msg/PoseStamped";
    const DDS_NAME: &'static str = "geometry_msgs::msg::dds_::PoseStamped_";
    fn schema() -> String {
        schema(
            "std_msgs/Header header\ngeometry_msgs/Pose pose\n",
            &[HEADER, TIME, POSE, POINT, QUATERNION],
        )
    }
    fn encode(&self) -> Vec<u8> {
        let mut w = Writer::new();
        self.header.write(&mut w);
        self.pose.write(&mut w);
        w.finish()
    }
    fn decode(bytes: &[u8]) -> Result<Self, CdrError> {
        let mut r = Reader::new(bytes)?;
        Ok(PoseStamped {
            header: Header::read(&mut r)?,
            pose: Pose::read(&mut r)?,
        })
    }
}

/// `nav_msgs/msg/Odometry` (both covariances written as zeros: not estimated).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Odometry {
    /// Stamp and the pose's frame (`world`).
    pub header: Header,
    /// The twist's frame.
    pub child_frame_id: String,
    /// The pose.
    pub pose: Pose,
    /// Linear velocity, m/s.
    pub linear_m_s: [f64; 3],
    /// Angular velocity, rad/s.
    pub angular_rad_s: [f64; 3],
}

impl RosMessage for Odometry {
    const ROS_NAME: &'static str = "nav_msgs/msg/Odometry";
    const DDS_NAME: &'static str = "nav_msgs::msg::dds_::Odometry_";
    fn schema() -> String {
        schema(
            "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n",
            &[HEADER, TIME, POSE_COV, POSE, POINT, QUATERNION, TWIST_COV, TWIST, VECTOR3],
        )
    }
    fn encode(&self) -> Vec<u8> {
        let mut w = Writer::new();
        self.header.write(&mut w);
        w.string(&self.child_frame_id);
        self.pose.write(&mut w);
        for _ in 0..36 {
            w.f64(0.0);
        }
        for v in self.linear_m_s.iter().chain(&self.angular_rad_s) {
            w.f64(*v);
        }
        for _ in 0..36 {
            w.f64(0.0);
        }
        w.finish()
    }
    fn decode(bytes: &[u8]) -> Result<Self, CdrError> {
        let mut r = Reader::new(bytes)?;
        let header = Header::read(&mut r)?;
        let child_frame_id = r.string()?;
        let pose = Pose::read(&mut r)?;
        for _ in 0..36 {
            r.f64()?;
        }
        let mut o = Odometry {
            header,
            child_frame_id,
            pose,
            ..Odometry::default()
        };
        for v in o.linear_m_s.iter_mut().chain(o.angular_rad_s.iter_mut()) {
            *v = r.f64()?;
        }
        for _ in 0..36 {
            r.f64()?;
        }
        Ok(o)
    }
}

/// `sensor_msgs/msg/BatteryState`, with what an AR.Drone reports: the charge (the rest NaN,
/// unknown, as the message's definition asks).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BatteryState {
    /// Stamp and frame.
    pub header: Header,
    /// Charge, 0 to 1.
    pub percentage: f32,
    /// Whether a battery is present.
    pub present: bool,
}

impl RosMessage for BatteryState {
    const ROS_NAME: &'static str = "sensor_msgs/msg/BatteryState";
    const DDS_NAME: &'static str = "sensor_msgs::msg::dds_::BatteryState_";
    fn schema() -> String {
        schema(
            "std_msgs/Header header\nfloat32 voltage\nfloat32 temperature\nfloat32 current\nfloat32 charge\nfloat32 capacity\nfloat32 design_capacity\nfloat32 percentage\nuint8 power_supply_status\nuint8 power_supply_health\nuint8 power_supply_technology\nbool present\nfloat32[] cell_voltage\nfloat32[] cell_temperature\nstring location\nstring serial_number\n",
            &[HEADER, TIME],
        )
    }
    fn encode(&self) -> Vec<u8> {
        let mut w = Writer::new();
        self.header.write(&mut w);
        // voltage, temperature, current, charge, capacity, design_capacity: unknown.
        for _ in 0..6 {
            w.f32(f32::NAN);
        }
        w.f32(self.percentage);
        // status, health, technology: unknown (0); LiPo would be 3 but is not reported.
        w.u8(0);
        w.u8(0);
        w.u8(0);
        w.u8(self.present as u8);
        w.count(0);
        w.count(0);
        w.string("");
        w.string("");
        w.finish()
    }
    fn decode(bytes: &[u8]) -> Result<Self, CdrError> {
        let mut r = Reader::new(bytes)?;
        let header = Header::read(&mut r)?;
        for _ in 0..6 {
            r.f32()?;
        }
        let percentage = r.f32()?;
        for _ in 0..3 {
            r.u8()?;
        }
        let present = r.u8()? != 0;
        Ok(BatteryState {
            header,
            percentage,
            present,
        })
    }
}

/// `std_msgs/msg/String`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StringMsg {
    /// The text.
    pub data: String,
}

impl RosMessage for StringMsg {
    const ROS_NAME: &'static str = "std_msgs/msg/String";
    const DDS_NAME: &'static str = "std_msgs::msg::dds_::String_";
    fn schema() -> String {
        "string data\n".into()
    }
    fn encode(&self) -> Vec<u8> {
        let mut w = Writer::new();
        w.string(&self.data);
        w.finish()
    }
    fn decode(bytes: &[u8]) -> Result<Self, CdrError> {
        let mut r = Reader::new(bytes)?;
        Ok(StringMsg { data: r.string()? })
    }
}

/// `geometry_msgs/msg/TransformStamped`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TransformStamped {
    /// Stamp and parent frame.
    pub header: Header,
    /// Child frame.
    pub child_frame_id: String,
    /// Translation, metres.
    pub translation_m: [f64; 3],
    /// Rotation quaternion x, y, z, w.
    pub rotation_xyzw: [f64; 4],
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TfMessage {
    /// The transforms.
    pub transforms: Vec<TransformStamped>,
}

/// Transforms a [`TfMessage`] reader takes at most.
pub const MAX_TRANSFORMS: usize = 64;

impl RosMessage for TfMessage {
    const ROS_NAME: &'static str = "tf2_msgs/msg/TFMessage";
    const DDS_NAME: &'static str = "tf2_msgs::msg::dds_::TFMessage_";
    fn schema() -> String {
        schema(
            "geometry_msgs/TransformStamped[] transforms\n",
            &[
                TRANSFORM_STAMPED,
                HEADER,
                TIME,
                TRANSFORM,
                VECTOR3,
                QUATERNION,
            ],
        )
    }
    fn encode(&self) -> Vec<u8> {
        let mut w = Writer::new();
        w.count(self.transforms.len());
        for t in &self.transforms {
            t.header.write(&mut w);
            w.string(&t.child_frame_id);
            for v in t.translation_m.iter().chain(&t.rotation_xyzw) {
                w.f64(*v);
            }
        }
        w.finish()
    }
    fn decode(bytes: &[u8]) -> Result<Self, CdrError> {
        let mut r = Reader::new(bytes)?;
        let n = r.u32()? as usize;
        if n > MAX_TRANSFORMS {
            return Err(CdrError::Truncated);
        }
        let mut transforms = Vec::with_capacity(n);
        for _ in 0..n {
            let header = Header::read(&mut r)?;
            let child_frame_id = r.string()?;
            let mut t = TransformStamped {
                header,
                child_frame_id,
                ..TransformStamped::default()
            };
            for v in t.translation_m.iter_mut().chain(t.rotation_xyzw.iter_mut()) {
                *v = r.f64()?;
            }
            transforms.push(t);
        }
        Ok(TfMessage { transforms })
    }
}

/// The quaternion (x, y, z, w) of roll, pitch, yaw (REP 103: fixed axes x, y, z).
pub fn quaternion_rpy(roll_rad: f64, pitch_rad: f64, yaw_rad: f64) -> [f64; 4] {
    let (sr, cr) = (roll_rad / 2.0).sin_cos();
    let (sp, cp) = (pitch_rad / 2.0).sin_cos();
    let (sy, cy) = (yaw_rad / 2.0).sin_cos();
    [
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ]
}

/// The yaw (about z, counter-clockwise from x) of a quaternion (x, y, z, w); need not be
/// normalised. NaN for a zero or non-finite quaternion.
pub fn yaw_of(q: [f64; 4]) -> f64 {
    let [x, y, z, w] = q;
    let n = x * x + y * y + z * z + w * w;
    if !(n.is_finite() && n > 1e-12) {
        return f64::NAN;
    }
    (2.0 * (w * z + x * y)).atan2(w * w + x * x - y * y - z * z)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_stamped_bytes_are_rclcpp_s() {
        // A PoseStamped {stamp 1.5 s, frame "world", position (1, 2, 3), identity} as ROS 2
        // (Fast DDS / Cyclone) serialises it: header 00 01 00 00, sec, nanosec, string of
        // length 6, padding to 8, seven doubles.
        let m = PoseStamped {
            header: Header {
                stamp: Time {
                    sec: 1,
                    nanosec: 500_000_000,
                },
                frame_id: "world".into(),
            },
            pose: Pose {
                position_m: [1.0, 2.0, 3.0],
                orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            },
        };
        let b = m.encode();
        assert_eq!(&b[..4], &[0, 1, 0, 0]);
        assert_eq!(&b[4..8], &1i32.to_le_bytes());
        assert_eq!(&b[8..12], &500_000_000u32.to_le_bytes());
        assert_eq!(&b[12..16], &6u32.to_le_bytes());
        assert_eq!(&b[16..22], b"world\0");
        assert_eq!(&b[22..28], &[0; 6]);
        assert_eq!(&b[28..36], &1.0f64.to_le_bytes());
        assert_eq!(b.len(), 28 + 7 * 8);
        assert_eq!(PoseStamped::decode(&b).unwrap(), m);
    }

    #[test]
    fn quaternions_round_trip_yaw() {
        for yaw in [-3.0, -1.0, 0.0, 0.5, 2.0, 3.1] {
            let q = quaternion_rpy(0.0, 0.0, yaw);
            assert!((yaw_of(q) - yaw).abs() < 1e-9, "{yaw}");
        }
        assert!(yaw_of([0.0; 4]).is_nan());
    }

    #[test]
    fn schemas_name_every_type_they_use() {
        let s = Odometry::schema();
        for t in [
            "std_msgs/Header",
            "geometry_msgs/Twist",
            "geometry_msgs/Vector3",
        ] {
            assert!(s.contains(&format!("MSG: {t}\n")), "{t}");
        }
    }
}
