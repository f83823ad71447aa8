//! Flight logs: every run's position fixes, telemetry and commands in one MCAP file
//! (<https://mcap.dev>) that Foxglove opens as it is.
//!
//! Messages are JSON (message encoding `json`) with a JSON Schema per message type (schema
//! encoding `jsonschema`), the encoding Foxglove reads without plug-ins; chunks are zstd
//! compressed, and the file ends with the summary and indexes Foxglove uses to seek. Topics
//! ([`topic`]): `/fixes` (every PositionFix), `/telemetry/drone-<id>` (one per drone),
//! `/commands` and `/command_acks`, `/camera_detections`, and in simulated labs
//! `/truth/drone-<id>` (the simulator's ground truth). [`recorder`] writes a log from a running
//! program without blocking it.
//!
//! The API takes time as an argument and never reads a clock: [`FlightLog::record`] writes
//! one value at a log time the caller gives (nanoseconds since the UNIX epoch, the convention
//! of MCAP and Foxglove). [`read`] is the other way round, for `adis plot` and the tests.
#![cfg_attr(not(test), warn(unused_crate_dependencies))]

pub mod plot;
pub mod recorder;
pub mod schema;

pub use recorder::{Recorder, Tap};

use navdata::link::{Header, Message};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::io::{Seek, Write};

/// Topic names.
pub mod topic {
    /// Every PositionFix.
    pub const FIXES: &str = "/fixes";
    /// Commands to drones.
    pub const COMMANDS: &str = "/commands";
    /// The drones' answers to commands.
    pub const COMMAND_ACKS: &str = "/command_acks";
    /// Remote camera nodes' detections.
    pub const CAMERA_DETECTIONS: &str = "/camera_detections";
    /// Prefix of the telemetry topics.
    pub const TELEMETRY_PREFIX: &str = "/telemetry/drone-";
    /// Which drone carries which marker (recorded once at the start of a run).
    pub const CARRIERS: &str = "/carriers";
    /// Prefix of the ground-truth topics (simulated labs).
    pub const TRUTH_PREFIX: &str = "/truth/drone-";

    /// The ground-truth topic of a simulated drone.
    pub fn truth(drone_id: u16) -> String {
        format!("{TRUTH_PREFIX}{drone_id}")
    }

    /// The telemetry topic of a drone.
    pub fn telemetry(drone_id: u16) -> String {
        format!("{TELEMETRY_PREFIX}{drone_id}")
    }
}

/// What can go wrong writing or reading a flight log.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LogError {
    /// The MCAP writer or reader failed (I/O, or the file is damaged).
    #[error("MCAP: {0}")]
    Mcap(mcap::McapError),
    /// The value does not serialize to JSON.
    #[error("cannot encode a message for {topic}: {source}")]
    Encode {
        /// The topic.
        topic: String,
        /// Why.
        source: serde_json::Error,
    },
    /// Not an MCAP file (wrong magic bytes).
    #[error("not an MCAP file (it does not start with the MCAP magic bytes)")]
    NotMcap,
    /// The file ends before its first complete chunk (its writer was killed early).
    #[error("the log ends before its first complete chunk of messages (the program writing it was killed?)")]
    Truncated,
    /// A Channel or Message record too short for its fields.
    #[error("a damaged {0} record")]
    BadRecord(&'static str),
    /// A message on a channel that was not declared before it.
    #[error("a message on channel {0}, which the file does not declare")]
    UnknownChannel(u16),
    /// A message that is not JSON.
    #[error("message {index} on {topic} is not JSON: {source}")]
    Decode {
        /// Its place in the file.
        index: usize,
        /// Its topic.
        topic: String,
        /// Why.
        source: serde_json::Error,
    },
}

/// Uncompressed bytes per chunk: a chunk reaches the file when it is full, so a run that
/// dies without [`FlightLog::finish`] (SIGKILL, power) loses at most this much, about 7 s of
/// 30 Hz fixes of 4 markers. mcap's default, 768 KiB, would be minutes.
pub const CHUNK_BYTES: u64 = 64 * 1024;

impl From<mcap::McapError> for LogError {
    fn from(e: mcap::McapError) -> Self {
        LogError::Mcap(e)
    }
}

/// A flight log being written. Call [`FlightLog::finish`] at the end: without it the file has
/// no summary (readers that stream, as ours and Foxglove's, still read what was written up
/// to the last complete chunk).
pub struct FlightLog<W: Write + Seek> {
    writer: mcap::Writer<W>,
    schemas: HashMap<&'static str, u16>,
    channels: HashMap<String, u16>,
    sequence: HashMap<u16, u32>,
    counts: BTreeMap<String, u64>,
}

impl<W: Write + Seek> std::fmt::Debug for FlightLog<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FlightLog")
            .field("counts", &self.counts)
            .finish_non_exhaustive()
    }
}

impl<W: Write + Seek> FlightLog<W> {
    /// Starts a log in `w`, with `metadata` (program, arguments, lab file...) as an MCAP
    /// metadata record named `adis`.
    pub fn new(w: W, metadata: &[(&str, String)]) -> Result<Self, LogError> {
        Self::with_profile(w, metadata, "")
    }

    /// [`FlightLog::new`] for a ROS 2 bag: MCAP profile `ros2`, for messages written with
    /// [`FlightLog::record_ros2`] only (ROS 2 bag readers refuse other profiles).
    pub fn new_ros2_bag(w: W, metadata: &[(&str, String)]) -> Result<Self, LogError> {
        Self::with_profile(w, metadata, "ros2")
    }

    fn with_profile(w: W, metadata: &[(&str, String)], profile: &str) -> Result<Self, LogError> {
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile(profile)
            .library(concat!("adis ", env!("CARGO_PKG_VERSION")))
            .chunk_size(Some(CHUNK_BYTES))
            .create(w)?;
        writer.write_metadata(&mcap::records::Metadata {
            name: "adis".into(),
            metadata: metadata
                .iter()
                .map(|(k, v)| ((*k).to_string(), v.clone()))
                .collect(),
        })?;
        Ok(FlightLog {
            writer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequence: HashMap::new(),
            counts: BTreeMap::new(),
        })
    }

    /// Writes `value` as JSON on `topic` at `log_time_ns` (since the UNIX epoch), declaring
    /// the topic with `schema` the first time.
    pub fn record<T: Serialize + ?Sized>(
        &mut self,
        log_time_ns: u64,
        topic: &str,
        schema: &schema::Schema,
        value: &T,
    ) -> Result<(), LogError> {
        let data = serde_json::to_vec(value).map_err(|source| LogError::Encode {
            topic: topic.to_string(),
            source,
        })?;
        let channel_id = match self.channels.get(topic) {
            Some(&id) => id,
            None => {
                let schema_id = match self.schemas.get(schema.name) {
                    Some(&id) => id,
                    None => {
                        let id = self.writer.add_schema(
                            schema.name,
                            "jsonschema",
                            schema.json_schema.as_bytes(),
                        )?;
                        self.schemas.insert(schema.name, id);
                        id
                    }
                };
                let id = self
                    .writer
                    .add_channel(schema_id, topic, "json", &BTreeMap::new())?;
                self.channels.insert(topic.to_string(), id);
                id
            }
        };
        let seq = self.sequence.entry(channel_id).or_insert(0);
        *seq = seq.wrapping_add(1);
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                sequence: *seq,
                log_time: log_time_ns,
                publish_time: log_time_ns,
            },
            &data,
        )?;
        *self.counts.entry(topic.to_string()).or_insert(0) += 1;
        Ok(())
    }

    /// Writes a ROS 2 message on `topic` at `log_time_ns` in ROS 2 bag encoding: message
    /// encoding `cdr`, schema encoding `ros2msg` named `package/msg/Type` (what `ros2 bag`'s
    /// MCAP storage writes, so ROS 2 bag readers decode it).
    pub fn record_ros2<M: adis_ros2::msg::RosMessage>(
        &mut self,
        log_time_ns: u64,
        topic: &str,
        message: &M,
    ) -> Result<(), LogError> {
        let channel_id = match self.channels.get(topic) {
            Some(&id) => id,
            None => {
                let schema_id = match self.schemas.get(M::ROS_NAME) {
                    Some(&id) => id,
                    None => {
                        let id = self.writer.add_schema(
                            M::ROS_NAME,
                            "ros2msg",
                            M::schema().as_bytes(),
                        )?;
                        self.schemas.insert(M::ROS_NAME, id);
                        id
                    }
                };
                let id = self
                    .writer
                    .add_channel(schema_id, topic, "cdr", &BTreeMap::new())?;
                self.channels.insert(topic.to_string(), id);
                id
            }
        };
        let seq = self.sequence.entry(channel_id).or_insert(0);
        *seq = seq.wrapping_add(1);
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                sequence: *seq,
                log_time: log_time_ns,
                publish_time: log_time_ns,
            },
            &message.encode(),
        )?;
        *self.counts.entry(topic.to_string()).or_insert(0) += 1;
        Ok(())
    }

    /// Writes a link message on its topic, with the datagram's sender, receiver and sequence
    /// number (the link's handshakes are not written).
    pub fn record_link(
        &mut self,
        log_time_ns: u64,
        header: &Header,
        message: &Message,
    ) -> Result<(), LogError> {
        let (topic, schema, body) = match message {
            Message::PositionFix(f) => (
                topic::FIXES.to_string(),
                &schema::POSITION_FIX,
                serde_json::to_value(f),
            ),
            Message::Telemetry(t) => (
                topic::telemetry(t.drone_id),
                &schema::TELEMETRY,
                serde_json::to_value(t),
            ),
            Message::Command(c) => (
                topic::COMMANDS.to_string(),
                &schema::COMMAND,
                serde_json::to_value(c),
            ),
            Message::CommandAck(a) => (
                topic::COMMAND_ACKS.to_string(),
                &schema::COMMAND_ACK,
                serde_json::to_value(a),
            ),
            Message::CameraDetections(d) => (
                topic::CAMERA_DETECTIONS.to_string(),
                &schema::CAMERA_DETECTIONS,
                serde_json::to_value(d),
            ),
            // The link's handshakes and clock exchanges are not flight data.
            Message::Hello(_)
            | Message::Welcome(_)
            | Message::Refused(_)
            | Message::TimeRequest(_)
            | Message::TimeReply(_) => return Ok(()),
        };
        let mut body = body.map_err(|source| LogError::Encode {
            topic: topic.clone(),
            source,
        })?;
        if let serde_json::Value::Object(m) = &mut body {
            m.insert("sender".into(), header.sender.into());
            m.insert("receiver".into(), header.receiver.into());
            m.insert("seq".into(), header.seq.into());
        }
        self.record(log_time_ns, &topic, schema, &body)
    }

    /// Messages written so far, per topic.
    pub fn counts(&self) -> &BTreeMap<String, u64> {
        &self.counts
    }

    /// Writes the summary and indexes, and returns the sink.
    pub fn finish(mut self) -> Result<W, LogError> {
        self.writer.finish()?;
        Ok(self.writer.into_inner())
    }
}

/// One message read back.
#[derive(Debug, Clone, PartialEq)]
pub struct Logged {
    /// Its topic.
    pub topic: String,
    /// Its log time, ns since the UNIX epoch.
    pub log_time_ns: u64,
    /// Its JSON value.
    pub value: serde_json::Value,
}

/// The largest record or chunk [`read`] accepts. mcap's own `MessageStream` trusts a chunk's
/// length fields and allocates what a damaged one says (found by tests/flightlog_props.rs:
/// an abort on a 72 PB allocation), so [`read`] drives mcap's sans-IO reader with this limit
/// and checks each chunk's CRC before it parses its records.
pub const MAX_RECORD_BYTES: usize = 256 * 1024 * 1024;

/// Reads every message of an MCAP flight log, in file order. A file cut short (the program
/// was killed before [`FlightLog::finish`]) reads up to its last complete chunk. No input
/// panics or allocates more than [`MAX_RECORD_BYTES`] at once.
pub fn read(bytes: &[u8]) -> Result<Vec<Logged>, LogError> {
    use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(LogError::NotMcap);
    }
    let limit = MAX_RECORD_BYTES.min(bytes.len().saturating_mul(64).max(1 << 20));
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_record_length_limit(limit)
            .with_validate_chunk_crcs(true)
            .with_prevalidate_chunk_crcs(true),
    );
    let mut topics: HashMap<u16, String> = HashMap::new();
    let mut out = Vec::new();
    let mut pos = 0usize;
    let truncated = |out: Vec<Logged>| {
        if out.is_empty() {
            Err(LogError::Truncated)
        } else {
            Ok(out)
        }
    };
    while let Some(event) = reader.next_event() {
        let event = match event {
            Ok(e) => e,
            // A log cut short (its writer was killed in the middle of a chunk): keep what
            // came before.
            Err(
                mcap::McapError::UnexpectedEof
                | mcap::McapError::UnexpectedEoc
                | mcap::McapError::BadChunkLength { .. },
            ) => return truncated(out),
            Err(e) => return Err(e.into()),
        };
        let request = match event {
            LinearReadEvent::ReadRequest(n) => n,
            LinearReadEvent::Record { data, opcode } => {
                // Channel and Message records are parsed here, with every length checked:
                // mcap's `parse_record` reserves whatever a string's length prefix says (a
                // fuzzed Metadata record made it ask for 2.8 GB), and nothing else is needed.
                match opcode {
                    mcap::records::op::CHANNEL => {
                        if let Some((id, topic)) = channel_record(data) {
                            topics.insert(id, topic);
                        } else {
                            return Err(LogError::BadRecord("channel"));
                        }
                    }
                    mcap::records::op::MESSAGE => {
                        let Some((channel_id, log_time_ns, payload)) = message_record(data) else {
                            return Err(LogError::BadRecord("message"));
                        };
                        let topic = topics
                            .get(&channel_id)
                            .cloned()
                            .ok_or(LogError::UnknownChannel(channel_id))?;
                        let value =
                            serde_json::from_slice(payload).map_err(|source| LogError::Decode {
                                index: out.len(),
                                topic: topic.clone(),
                                source,
                            })?;
                        out.push(Logged {
                            topic,
                            log_time_ns,
                            value,
                        });
                    }
                    _ => {}
                }
                continue;
            }
        };
        let rest = bytes.get(pos..).unwrap_or(&[]);
        if rest.is_empty() {
            return truncated(out);
        }
        let want = request.clamp(1, rest.len());
        let buf = reader.insert(want);
        let n = buf.len().min(want);
        if let (Some(dst), Some(src)) = (buf.get_mut(..n), rest.get(..n)) {
            dst.copy_from_slice(src);
        }
        reader.notify_read(n);
        pos += n;
    }
    Ok(out)
}

fn le_u16(b: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_le_bytes(b.get(at..at + 2)?.try_into().ok()?))
}

fn le_u32(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

fn le_u64(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

/// A Channel record's id and topic (MCAP spec: id u16, schema_id u16, topic string, ...).
fn channel_record(b: &[u8]) -> Option<(u16, String)> {
    let id = le_u16(b, 0)?;
    let len = le_u32(b, 4)? as usize;
    let topic = b.get(8..8usize.checked_add(len)?)?;
    Some((id, String::from_utf8(topic.to_vec()).ok()?))
}

/// A Message record's channel id, log time and data (channel_id u16, sequence u32, log_time
/// u64, publish_time u64, data).
fn message_record(b: &[u8]) -> Option<(u16, u64, &[u8])> {
    Some((le_u16(b, 0)?, le_u64(b, 6)?, b.get(22..)?))
}

/// The `/carriers` message: which drone carries which markers.
pub fn carriers_value<'a>(drones: impl IntoIterator<Item = (u16, &'a [u16])>) -> serde_json::Value {
    serde_json::json!({
        "drones": drones
            .into_iter()
            .map(|(id, markers)| serde_json::json!({"drone_id": id, "marker_ids": markers}))
            .collect::<Vec<_>>()
    })
}

/// Where a logged fix came from: the frame of its newest measurement.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FixFrame {
    /// The frame's capture time, microseconds on the localization server's clock (the fix's
    /// `timestamp_us`).
    pub capture_time_us: u64,
    /// The frame's camera (lab id).
    pub camera_id: u16,
    /// The frame's index in its camera.
    pub frame_index: u64,
    /// A camera node's frame dated by its clock estimate: the capture time's error bound, µs
    /// (`None`: a local camera's frame, or a node's dated by its arrival).
    pub clock_error_us: Option<u32>,
}

/// The `/fixes` message of one output of the localization server: `sender`, and each
/// marker's fix with the frame it came from (`"frame": {"camera_id", "index",
/// "capture_time_us"}`, and `"clock_error_us"` for a camera node's frame dated by its clock
/// estimate; a fix without a frame is logged without it, as logs before it were).
pub fn fixes_value(
    sender: u16,
    markers: &[navdata::link::MarkerFix],
    frames: impl IntoIterator<Item = FixFrame>,
) -> serde_json::Value {
    let mut frames = frames.into_iter();
    let markers: Vec<serde_json::Value> = markers
        .iter()
        .map(|m| {
            let mut v = serde_json::to_value(m).unwrap_or(serde_json::Value::Null);
            if let (Some(f), Some(o)) = (frames.next(), v.as_object_mut()) {
                let mut frame = serde_json::json!({
                    "camera_id": f.camera_id,
                    "index": f.frame_index,
                    "capture_time_us": f.capture_time_us,
                });
                if let (Some(e), Some(fo)) = (f.clock_error_us, frame.as_object_mut()) {
                    fo.insert("clock_error_us".into(), e.into());
                }
                o.insert("frame".into(), frame);
            }
            v
        })
        .collect();
    serde_json::json!({ "sender": sender, "markers": markers })
}

/// Nanoseconds since the UNIX epoch now (for the IO shells; the log itself never reads it).
pub fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// `logs/<program>-YYYYMMDD-HHMMSS.mcap` for a UNIX time: the default log file of a run.
pub fn default_path(program: &str, unix_s: u64) -> std::path::PathBuf {
    let days = (unix_s / 86_400) as i64;
    let secs = unix_s % 86_400;
    // Howard Hinnant's civil_from_days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    std::path::PathBuf::from("logs").join(format!(
        "{program}-{y:04}{m:02}{d:02}-{:02}{:02}{:02}.mcap",
        secs / 3600,
        secs / 60 % 60,
        secs % 60
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use navdata::link::{Action, Command, Kind, MarkerFix, PositionFix, Telemetry};

    #[test]
    fn each_logged_fix_carries_its_frame() {
        let m = |id| MarkerFix {
            marker_id: id,
            timestamp_us: 40_000,
            ..MarkerFix::default()
        };
        let frame = FixFrame {
            capture_time_us: 40_000,
            camera_id: 2,
            frame_index: 17,
            clock_error_us: Some(420),
        };
        let v = fixes_value(1, &[m(3), m(4)], [frame]);
        assert_eq!(v["sender"], 1);
        let f = &v["markers"][0]["frame"];
        assert_eq!(
            (&f["camera_id"], &f["index"], &f["capture_time_us"]),
            (&2.into(), &17.into(), &40_000.into())
        );
        assert_eq!(f["clock_error_us"], 420);
        assert_eq!(v["markers"][0]["marker_id"], 3);
        // A fix with no frame is logged as before.
        assert!(v["markers"][1].get("frame").is_none());
        assert_eq!(v["markers"][1]["timestamp_us"], 40_000);
    }

    #[test]
    fn writes_and_reads_back() {
        let mut log = FlightLog::new(
            std::io::Cursor::new(Vec::new()),
            &[("program", "test".into())],
        )
        .unwrap();
        let h = |kind, seq| Header::new(kind, 7, 1, 1, 1, seq);
        let mut fix = PositionFix::default();
        fix.markers
            .push(MarkerFix {
                marker_id: 3,
                position_world_m: [1.0, 2.0, 0.5],
                velocity_world_m_s: [0.0, 0.0, f32::NAN],
                ..MarkerFix::default()
            })
            .unwrap();
        log.record_link(1_000, &h(Kind::PositionFix, 1), &Message::PositionFix(fix))
            .unwrap();
        let t = Telemetry {
            drone_id: 2,
            ..Telemetry::default()
        };
        log.record_link(2_000, &h(Kind::Telemetry, 2), &Message::Telemetry(t))
            .unwrap();
        log.record_link(
            3_000,
            &h(Kind::Command, 3),
            &Message::Command(Command {
                id: 9,
                action: Action::Takeoff,
            }),
        )
        .unwrap();
        assert_eq!(log.counts().len(), 3);
        let bytes = log.finish().unwrap().into_inner();
        let msgs = read(&bytes).unwrap();
        let topics: Vec<&str> = msgs.iter().map(|m| m.topic.as_str()).collect();
        assert_eq!(topics, ["/fixes", "/telemetry/drone-2", "/commands"]);
        assert_eq!(msgs[0].value["markers"][0]["position_world_m"][1], 2.0);
        assert!(msgs[0].value["markers"][0]["velocity_world_m_s"][2].is_null());
        assert_eq!(msgs[0].value["sender"], 7);
        assert_eq!(msgs[2].value["action"], "Takeoff");
        assert_eq!(msgs[1].log_time_ns, 2_000);
        // Not MCAP: a clear error.
        assert!(matches!(read(b"hello"), Err(LogError::NotMcap)));
    }

    /// A sink the test keeps a handle on after the log is gone.
    #[derive(Clone, Default)]
    struct Shared(std::rc::Rc<std::cell::RefCell<std::io::Cursor<Vec<u8>>>>);

    impl Write for Shared {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.borrow_mut().write(b)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl Seek for Shared {
        fn seek(&mut self, p: std::io::SeekFrom) -> std::io::Result<u64> {
            self.0.borrow_mut().seek(p)
        }
    }

    #[test]
    fn a_killed_run_keeps_its_complete_chunks() {
        let sink = Shared::default();
        let mut log = FlightLog::new(sink.clone(), &[]).unwrap();
        let n = 3000u64;
        for k in 0..n {
            let t = Telemetry {
                drone_id: 1,
                time_us: k,
                ..Telemetry::default()
            };
            let h = Header::new(Kind::Telemetry, 1, 0x8000, 1, 1, k);
            log.record_link(k, &h, &Message::Telemetry(t)).unwrap();
        }
        // SIGKILL: no finish, no Drop.
        std::mem::forget(log);
        let bytes = sink.0.borrow().get_ref().clone();
        let msgs = read(&bytes).unwrap();
        assert!(
            !msgs.is_empty() && (msgs.len() as u64) < n,
            "{} of {n}",
            msgs.len()
        );
        // Each lost message is in the last, unfinished chunk.
        let lost_bytes =
            (n - msgs.len() as u64) * serde_json::to_vec(&msgs[0].value).unwrap().len() as u64;
        assert!(lost_bytes <= CHUNK_BYTES + 1024, "{lost_bytes} bytes lost");
        assert!(msgs
            .iter()
            .enumerate()
            .all(|(i, m)| m.log_time_ns == i as u64));
    }

    #[test]
    fn default_paths_are_dated() {
        assert_eq!(
            default_path("localize", 1_765_584_000 + 3_723)
                .to_str()
                .unwrap(),
            "logs/localize-20251213-010203.mcap"
        );
        assert_eq!(
            default_path("x", 0).to_str().unwrap(),
            "logs/x-19700101-000000.mcap"
        );
        assert_eq!(
            default_path("x", 951_782_400).to_str().unwrap(),
            "logs/x-20000229-000000.mcap"
        );
    }
}
