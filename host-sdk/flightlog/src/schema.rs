//! The JSON Schemas of the logged messages (schema encoding `jsonschema`): what Foxglove uses
//! to offer the fields in its plot and table panels. They describe the JSON that serde makes of
//! the link messages (docs/protocol/link.md), plus `sender`, `receiver` and `seq` from the datagram header.

/// A named JSON Schema.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Schema {
    /// The schema name shown in Foxglove.
    pub name: &'static str,
    /// The JSON Schema text.
    pub json_schema: &'static str,
}

/// `adis.PositionFix` on /fixes.
pub const POSITION_FIX: Schema = Schema {
    name: "adis.PositionFix",
    json_schema: r#"{"title":"adis.PositionFix","description":"Tracked markers of one localization cycle (ADIS link kind 1)","type":"object","properties":{
"sender":{"type":"integer"},"receiver":{"type":"integer"},"seq":{"type":"integer"},
"markers":{"type":"array","items":{"type":"object","properties":{
"marker_id":{"type":"integer"},"timestamp_us":{"type":"integer","description":"capture time of the fix's newest measurement, us on the server's clock (since it started)"},
"position_world_m":{"type":"array","items":{"type":["number","null"]},"minItems":3,"maxItems":3},
"velocity_world_m_s":{"type":"array","items":{"type":["number","null"]},"minItems":3,"maxItems":3},
"quality":{"type":"number"},"camera_id":{"type":"integer"},"camera_height_m":{"type":"number"},
"camera_floor_point_m":{"type":"array","items":{"type":"number"},"minItems":2,"maxItems":2},
"frame":{"type":"object","description":"the frame of the fix's newest measurement (logs of adis localize; absent in older logs)","properties":{"camera_id":{"type":"integer"},"index":{"type":"integer"},"capture_time_us":{"type":"integer","description":"capture time, us on the server's clock"},"clock_error_us":{"type":"integer","description":"a camera node's frame dated by its clock estimate: the capture time's error bound, us (absent: a local camera, or a node's frame dated by its arrival)"}}}}}}}}"#,
};

/// `adis.Telemetry` on /telemetry/drone-ID.
pub const TELEMETRY: Schema = Schema {
    name: "adis.Telemetry",
    json_schema: r#"{"title":"adis.Telemetry","description":"A drone's onboard state (ADIS link kind 2)","type":"object","properties":{
"sender":{"type":"integer"},"receiver":{"type":"integer"},"seq":{"type":"integer"},"drone_id":{"type":"integer"},"time_us":{"type":"integer"},
"phase":{"type":"string"},"failsafe":{"type":"string"},"controller":{"type":"string"},
"position_world_m":{"type":"array","items":{"type":["number","null"]}},
"velocity_world_m_s":{"type":"array","items":{"type":["number","null"]}},
"attitude_rad":{"type":"array","items":{"type":["number","null"]}},
"altitude_m":{"type":["number","null"]},"battery_percent":{"type":["number","null"]},"fix_age_ms":{"type":"integer"},
"setpoint_world_m":{"type":"array","items":{"type":["number","null"]}},"setpoint_yaw_rad":{"type":["number","null"]},
"loop_period_us_p50":{"type":"integer"},"loop_period_us_p99":{"type":"integer"},"loop_overruns":{"type":"integer"},
"debug":{"type":"array","items":{"type":"object","properties":{"name":{"type":"string"},"value":{"type":["number","null"]}}}}}}"#,
};

/// `adis.Command` on /commands.
pub const COMMAND: Schema = Schema {
    name: "adis.Command",
    json_schema: r#"{"title":"adis.Command","description":"A command to a drone's onboard controller (ADIS link kind 3); action is a string (Takeoff, Land, Emergency, StopController, Trim) or an object (StartController, SetSetpoint, SetParam)","type":"object","properties":{
"sender":{"type":"integer"},"receiver":{"type":"integer"},"seq":{"type":"integer"},"id":{"type":"integer"},"action":{"type":["string","object"]}}}"#,
};

/// `adis.CommandAck` on /command_acks.
pub const COMMAND_ACK: Schema = Schema {
    name: "adis.CommandAck",
    json_schema: r#"{"title":"adis.CommandAck","description":"A drone's answer to a command (ADIS link kind 4)","type":"object","properties":{
"sender":{"type":"integer"},"receiver":{"type":"integer"},"seq":{"type":"integer"},"id":{"type":"integer"},"result":{"type":["string","object"]}}}"#,
};

/// `adis.CameraDetections` on /camera_detections.
pub const CAMERA_DETECTIONS: Schema = Schema {
    name: "adis.CameraDetections",
    json_schema: r#"{"title":"adis.CameraDetections","description":"One frame's marker detections of a remote camera node (ADIS link kind 5; floor points in metres, pixels)","type":"object","properties":{
"sender":{"type":"integer"},"receiver":{"type":"integer"},"seq":{"type":"integer"},"camera_id":{"type":"integer"},"detections":{"type":"array"}}}"#,
};

/// `adis.GroundTruth` on /truth/drone-ID: the simulator's true state (simulated labs only).
pub const GROUND_TRUTH: Schema = Schema {
    name: "adis.GroundTruth",
    json_schema: r#"{"title":"adis.GroundTruth","description":"A simulated drone's true state (adis demo; no real lab has it)","type":"object","properties":{
"drone_id":{"type":"integer"},
"position_world_m":{"type":"array","items":{"type":"number"},"minItems":3,"maxItems":3},
"velocity_world_m_s":{"type":"array","items":{"type":"number"},"minItems":3,"maxItems":3},
"yaw_rad":{"type":"number"}}}"#,
};

/// `adis.Carriers` on /carriers: which drone carries which markers.
pub const CARRIERS: Schema = Schema {
    name: "adis.Carriers",
    json_schema: r#"{"title":"adis.Carriers","description":"Which drone carries which markers (from the lab file or the drones' configurations)","type":"object","properties":{
"drones":{"type":"array","items":{"type":"object","properties":{"drone_id":{"type":"integer"},"marker_ids":{"type":"array","items":{"type":"integer"}}}}}}}"#,
};

#[cfg(test)]
mod tests {
    #[test]
    fn schemas_are_json() {
        for s in [
            super::POSITION_FIX,
            super::TELEMETRY,
            super::CAMERA_DETECTIONS,
            super::COMMAND,
            super::COMMAND_ACK,
            super::GROUND_TRUTH,
            super::CARRIERS,
        ] {
            let v: serde_json::Value = serde_json::from_str(s.json_schema).unwrap();
            assert_eq!(v["title"], s.name);
        }
    }
}
