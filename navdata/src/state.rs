//! The 32-bit drone state word of every navdata packet (SDK `Soft/Common/config.h`,
//! `def_ardrone_state_mask_t`).

/// The drone state bit field, bit by bit as the SDK names them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
#[cfg_attr(feature = "serde", serde(transparent))]
pub struct DroneState(pub u32);

macro_rules! state_bits {
    ($( $bit:literal $konst:ident $getter:ident $name:literal : $doc:literal ;)*) => {
        impl DroneState {
            $(
                #[doc = concat!("Bit ", stringify!($bit), ": ", $doc)]
                pub const $konst: u32 = 1 << $bit;
                #[doc = concat!("Bit ", stringify!($bit), ": ", $doc)]
                #[inline]
                pub const fn $getter(self) -> bool { self.0 & Self::$konst != 0 }
            )*
            /// Every bit with its SDK-derived snake_case name, bit 0 first.
            pub const BITS: [(u8, &'static str); 32] = [$(($bit, $name)),*];
        }
    };
}

state_bits! {
    0 FLY flying "flying": "(1) flying, (0) landed.";
    1 VIDEO video_enabled "video_enabled": "video enabled.";
    2 VISION vision_enabled "vision_enabled": "vision enabled.";
    3 CONTROL angular_speed_control "angular_speed_control": "(0) euler-angle control, (1) angular-speed control.";
    4 ALTITUDE altitude_control "altitude_control": "altitude control active.";
    5 USER_FEEDBACK_START user_feedback_start "user_feedback_start": "start button state.";
    6 COMMAND command_ack "command_ack": "a control command (AT*CONFIG) was acknowledged; cleared by AT*CTRL=seq,5,0.";
    7 CAMERA camera_ready "camera_ready": "camera ready.";
    8 TRAVELLING travelling "travelling": "travelling enabled.";
    9 USB usb_ready "usb_ready": "USB key ready.";
    10 NAVDATA_DEMO navdata_demo "navdata_demo": "(1) demo navdata only, (0) all options.";
    11 NAVDATA_BOOTSTRAP navdata_bootstrap "navdata_bootstrap": "(1) bootstrap: no options sent until configured.";
    12 MOTORS motors_problem "motors_problem": "motor problem.";
    13 COM_LOST com_lost "com_lost": "communication lost.";
    14 SOFTWARE_FAULT software_fault "software_fault": "software fault: land as soon as possible.";
    15 VBAT_LOW vbat_low "vbat_low": "battery too low.";
    16 USER_EL user_emergency_landing "user_emergency_landing": "user emergency landing on.";
    17 TIMER_ELAPSED timer_elapsed "timer_elapsed": "timer elapsed.";
    18 MAGNETO_NEEDS_CALIB magneto_needs_calib "magneto_needs_calib": "magnetometer needs calibration.";
    19 ANGLES_OUT_OF_RANGE angles_out_of_range "angles_out_of_range": "angles out of range.";
    20 WIND too_much_wind "too_much_wind": "too much wind.";
    21 ULTRASOUND ultrasound_deaf "ultrasound_deaf": "ultrasound sensor deaf.";
    22 CUTOUT cutout "cutout": "cutout system detection.";
    23 PIC_VERSION pic_version_ok "pic_version_ok": "PIC version number OK.";
    24 ATCODEC_THREAD_ON atcodec_thread_on "atcodec_thread_on": "AT codec thread on.";
    25 NAVDATA_THREAD_ON navdata_thread_on "navdata_thread_on": "navdata thread on.";
    26 VIDEO_THREAD_ON video_thread_on "video_thread_on": "video thread on.";
    27 ACQ_THREAD_ON acquisition_thread_on "acquisition_thread_on": "acquisition thread on.";
    28 CTRL_WATCHDOG ctrl_watchdog "ctrl_watchdog": "control loop delayed (> 5 ms).";
    29 ADC_WATCHDOG adc_watchdog "adc_watchdog": "ADC (uart2) delayed (> 5 ms).";
    30 COM_WATCHDOG com_watchdog "com_watchdog": "communication watchdog: no AT command for more than 50 ms.";
    31 EMERGENCY emergency "emergency": "emergency (motors cut).";
}

impl DroneState {
    /// Whether bit `bit` (0-31) is set; false for bits above 31.
    #[inline]
    pub const fn bit(self, bit: u8) -> bool {
        bit < 32 && self.0 & (1u32 << bit) != 0
    }

    /// Returns this state with `mask` set or cleared.
    #[inline]
    #[must_use]
    pub const fn with(self, mask: u32, on: bool) -> Self {
        if on {
            DroneState(self.0 | mask)
        } else {
            DroneState(self.0 & !mask)
        }
    }

    /// Names of the bits that are set, bit 0 first.
    pub fn set_names(self) -> impl Iterator<Item = &'static str> {
        Self::BITS
            .into_iter()
            .filter(move |(b, _)| self.bit(*b))
            .map(|(_, n)| n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bootstrap_fixture_bits() {
        // navdata-bootstrap.bin: state 0x4f800c10 = bits 4, 10, 11, 23-27, 30.
        let s = DroneState(0x4f80_0c10);
        let set: heapless::Vec<u8, 32> = DroneState::BITS
            .iter()
            .filter(|(b, _)| s.bit(*b))
            .map(|(b, _)| *b)
            .collect();
        assert_eq!(set.as_slice(), &[4, 10, 11, 23, 24, 25, 26, 27, 30]);
        assert!(s.navdata_bootstrap() && s.com_watchdog() && !s.flying() && !s.emergency());
    }

    #[test]
    fn names_are_unique_and_ordered() {
        for (i, (b, n)) in DroneState::BITS.iter().enumerate() {
            assert_eq!(usize::from(*b), i);
            assert!(DroneState::BITS.iter().filter(|(_, m)| m == n).count() == 1);
        }
        assert_eq!(DroneState::EMERGENCY, 1 << 31);
        assert!(!DroneState(u32::MAX).bit(32));
    }
}
