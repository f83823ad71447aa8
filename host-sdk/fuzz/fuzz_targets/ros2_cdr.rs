//! No DDS sample panics the bridge's CDR reader (the set-points and commands any ROS 2 peer on
//! the network may send); what decodes re-encodes to bytes that decode to the same message,
//! and a decoded set-point is forwarded inside the flight volume or refused.
#![no_main]
use adis_ros2::msg::{PoseStamped, RosMessage, StringMsg, TfMessage};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(p) = PoseStamped::decode(data) {
        let again = PoseStamped::decode(&p.encode()).expect("re-decodes");
        assert!(
            again == p
                || p.pose.position_m.iter().any(|v| v.is_nan())
                || p.pose.orientation_xyzw.iter().any(|v| v.is_nan())
        );
        let volume = adis_common::volume::FlightVolume::default();
        let core = adis_ros2::BridgeCore::new(Default::default(), vec![1], volume);
        if let Ok(s) = core.setpoint(1, &p) {
            if let navdata::link::Action::SetSetpoint {
                position_world_m, ..
            } = s.action
            {
                assert!(volume.contains(position_world_m));
            }
        }
    }
    if let Ok(s) = StringMsg::decode(data) {
        let _ = adis_ros2::parse_command(&s.data);
    }
    let _ = TfMessage::decode(data);
});
