//! Typed navdata options: every option of SDK 2.0 (tags 0-27), the firmware 2.4.x GPS layout of
//! tag 27, and a raw fallback for everything else.
//!
//! Layouts are those of the SDK's `Soft/Common/navdata_common.h` (all structs `packed`, `bool_t`
//! is 4 bytes). Each struct's encoded size is checked against the SDK size at compile time.
//! Field names keep the vendor's units as suffixes (`_mdeg`, `_mm`, `_mm_s`, `_mv`); where the SDK
//! leaves a unit unstated the name carries none. Conversion to SI lives only in [`crate::si`].

use crate::bytes::{Reader, Wire, Writer};

/// Size of an option header (u16 tag, u16 size).
pub const OPTION_HEADER_LEN: usize = 4;
/// Tag of the checksum option that ends every packet.
pub const CHECKSUM_TAG: u16 = 0xFFFF;

/// A fixed-layout navdata option.
pub trait OptionLayout: Sized {
    /// The option's tag.
    const TAG: u16;
    /// Encoded size in bytes, including the 4-byte option header, as the size field says it.
    const SIZE: usize;
    /// The option's name (SDK name without the `navdata_` prefix and `_t` suffix).
    const NAME: &'static str;
}

macro_rules! wire_struct {
    (
        $(#[$meta:meta])*
        pub struct $name:ident ($tag:expr, $size:expr, $sname:literal) {
            $( $(#[$fmeta:meta])* pub $field:ident : $ty:ty, )*
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Default)]
        #[cfg_attr(feature = "serde", derive(serde::Serialize))]
        pub struct $name {
            $( $(#[$fmeta])* pub $field: $ty, )*
        }

        impl OptionLayout for $name {
            const TAG: u16 = $tag;
            const SIZE: usize = $size;
            const NAME: &'static str = $sname;
        }

        impl Wire for $name {
            const SIZE: usize = 0 $( + <$ty as Wire>::SIZE )*;
            #[inline]
            fn read(r: &mut Reader<'_>) -> Self {
                $name { $( $field: r.get(), )* }
            }
            #[inline]
            fn write(&self, w: &mut Writer<'_>) {
                $( w.put(&self.$field); )*
            }
        }

        // The payload plus the option header must be exactly the SDK's struct size.
        const _: () = assert!(<$name as Wire>::SIZE + OPTION_HEADER_LEN == $size);
    };
}

wire_struct! {
    /// Tag 0, `navdata_demo_t`: the minimal navdata sent at 15 Hz in demo mode.
    pub struct Demo (0, 148, "demo") {
        /// Control state: major state in the high 16 bits ([`ControlState`]), minor in the low 16.
        pub ctrl_state: u32,
        /// Battery charge in percent (the SDK comment says mV; the drone sends percent).
        pub battery_percent: u32,
        /// Pitch in millidegrees (drone frame, nose up positive).
        pub theta_mdeg: f32,
        /// Roll in millidegrees (right wing down positive).
        pub phi_mdeg: f32,
        /// Yaw in millidegrees (clockwise seen from above positive).
        pub psi_mdeg: f32,
        /// Altitude in millimetres (the SDK comment says cm; it is mm).
        pub altitude_mm: i32,
        /// Estimated velocity along the body x axis (forward), mm/s.
        pub vx_mm_s: f32,
        /// Estimated velocity along the body y axis (right), mm/s.
        pub vy_mm_s: f32,
        /// Estimated velocity along the body z axis (down), mm/s.
        pub vz_mm_s: f32,
        /// Streamed frame index (unused by the firmware).
        pub num_frames: u32,
        /// Deprecated detection camera rotation (row-major 3x3).
        pub detection_camera_rot: [f32; 9],
        /// Deprecated detection camera translation.
        pub detection_camera_trans: [f32; 3],
        /// Deprecated detection tag index.
        pub detection_tag_index: u32,
        /// Type of tag searched in detection.
        pub detection_camera_type: u32,
        /// Deprecated drone camera rotation (row-major 3x3).
        pub drone_camera_rot: [f32; 9],
        /// Deprecated drone camera translation.
        pub drone_camera_trans: [f32; 3],
    }
}

wire_struct! {
    /// Tag 1, `navdata_time_t`: the drone's clock.
    pub struct Time (1, 8, "time") {
        /// Top 11 bits seconds, low 21 bits microseconds.
        pub time: u32,
    }
}

wire_struct! {
    /// Tag 2, `navdata_raw_measures_t`: raw sensor readings.
    pub struct RawMeasures (2, 52, "raw_measures") {
        /// Filtered accelerometers (x, y, z), ADC LSB.
        pub raw_accs: [u16; 3],
        /// Filtered gyrometers (x, y, z), ADC LSB.
        pub raw_gyros: [i16; 3],
        /// Gyrometers x/y, 110 deg/s range, ADC LSB.
        pub raw_gyros_110: [i16; 2],
        /// Battery voltage, mV.
        pub vbat_raw_mv: u32,
        /// Ultrasound echo start.
        pub us_debut_echo: u16,
        /// Ultrasound echo end.
        pub us_fin_echo: u16,
        /// Ultrasound echo association.
        pub us_association_echo: u16,
        /// Ultrasound echo distance.
        pub us_distance_echo: u16,
        /// Ultrasound curve time.
        pub us_courbe_temps: u16,
        /// Ultrasound curve value.
        pub us_courbe_valeur: u16,
        /// Ultrasound curve reference.
        pub us_courbe_ref: u16,
        /// Initial echo flag.
        pub flag_echo_ini: u16,
        /// Number of echoes.
        pub nb_echo: u16,
        /// Sum of echoes.
        pub sum_echo: u32,
        /// Raw ultrasound altitude, mm (about 243 mm when landed).
        pub alt_temp_raw_mm: i32,
        /// Gradient.
        pub gradient: i16,
    }
}

wire_struct! {
    /// Tag 3, `navdata_phys_measures_t`: calibrated inertial measurements.
    pub struct PhysMeasures (3, 46, "phys_measures") {
        /// Accelerometer temperature.
        pub accs_temp: f32,
        /// Gyrometer temperature.
        pub gyro_temp: u16,
        /// Accelerations (x, y, z), milli-g.
        pub phys_accs_mg: [f32; 3],
        /// Angular rates (x, y, z), deg/s.
        pub phys_gyros_deg_s: [f32; 3],
        /// 3.3 V supply, ADC LSB.
        pub alim3v3: u32,
        /// Epson gyro reference voltage, ADC LSB.
        pub vref_epson: u32,
        /// IDG gyro reference voltage, ADC LSB.
        pub vref_idg: u32,
    }
}

wire_struct! {
    /// Tag 4, `navdata_gyros_offsets_t`.
    pub struct GyrosOffsets (4, 16, "gyros_offsets") {
        /// Gyro offsets (x, y, z).
        pub offset_g: [f32; 3],
    }
}

wire_struct! {
    /// Tag 5, `navdata_euler_angles_t`: angles from the accelerometers.
    pub struct EulerAngles (5, 12, "euler_angles") {
        /// Pitch from the accelerometers.
        pub theta_a: f32,
        /// Roll from the accelerometers.
        pub phi_a: f32,
    }
}

wire_struct! {
    /// Tag 6, `navdata_references_t`: the attitude controller's references.
    pub struct References (6, 88, "references") {
        /// Pitch reference.
        pub ref_theta: i32,
        /// Roll reference.
        pub ref_phi: i32,
        /// Pitch integral reference.
        pub ref_theta_i: i32,
        /// Roll integral reference.
        pub ref_phi_i: i32,
        /// Pitch command reference.
        pub ref_pitch: i32,
        /// Roll command reference.
        pub ref_roll: i32,
        /// Yaw command reference.
        pub ref_yaw: i32,
        /// Heading reference.
        pub ref_psi: i32,
        /// Velocity x reference.
        pub vx_ref: f32,
        /// Velocity y reference.
        pub vy_ref: f32,
        /// Pitch modulation.
        pub theta_mod: f32,
        /// Roll modulation.
        pub phi_mod: f32,
        /// Velocity gain x.
        pub k_v_x: f32,
        /// Velocity gain y.
        pub k_v_y: f32,
        /// Gain mode.
        pub k_mode: u32,
        /// User-interface time.
        pub ui_time: f32,
        /// User-interface pitch.
        pub ui_theta: f32,
        /// User-interface roll.
        pub ui_phi: f32,
        /// User-interface heading.
        pub ui_psi: f32,
        /// User-interface heading accuracy.
        pub ui_psi_accuracy: f32,
        /// User-interface sequence number.
        pub ui_seq: i32,
    }
}

wire_struct! {
    /// Tag 7, `navdata_trims_t`.
    pub struct Trims (7, 16, "trims") {
        /// Angular-rate trim r.
        pub angular_rates_trim_r: f32,
        /// Pitch trim.
        pub euler_angles_trim_theta: f32,
        /// Roll trim.
        pub euler_angles_trim_phi: f32,
    }
}

wire_struct! {
    /// Tag 8, `navdata_rc_references_t`.
    pub struct RcReferences (8, 24, "rc_references") {
        /// Pitch.
        pub rc_ref_pitch: i32,
        /// Roll.
        pub rc_ref_roll: i32,
        /// Yaw.
        pub rc_ref_yaw: i32,
        /// Gaz.
        pub rc_ref_gaz: i32,
        /// ag.
        pub rc_ref_ag: i32,
    }
}

wire_struct! {
    /// Tag 9, `navdata_pwm_t`: motor commands.
    pub struct Pwm (9, 76, "pwm") {
        /// Motor PWM 1-4.
        pub motor: [u8; 4],
        /// Saturated motor PWM 1-4.
        pub sat_motor: [u8; 4],
        /// Gaz feed-forward.
        pub gaz_feed_forward: f32,
        /// Gaz altitude.
        pub gaz_altitude: f32,
        /// Altitude integral.
        pub altitude_integral: f32,
        /// Vertical speed reference.
        pub vz_ref: f32,
        /// Pitch command.
        pub u_pitch: i32,
        /// Roll command.
        pub u_roll: i32,
        /// Yaw command.
        pub u_yaw: i32,
        /// Yaw integral.
        pub yaw_u_i: f32,
        /// Planned pitch command.
        pub u_pitch_planif: i32,
        /// Planned roll command.
        pub u_roll_planif: i32,
        /// Planned yaw command.
        pub u_yaw_planif: i32,
        /// Planned gaz command.
        pub u_gaz_planif: f32,
        /// Motor currents 1-4.
        pub current_motor: [u16; 4],
        /// Altitude proportional term.
        pub altitude_prop: f32,
        /// Altitude derivative term.
        pub altitude_der: f32,
    }
}

wire_struct! {
    /// Tag 10, `navdata_altitude_t`.
    pub struct Altitude (10, 56, "altitude") {
        /// Altitude from vision, mm.
        pub altitude_vision_mm: i32,
        /// Vertical speed, mm/s.
        pub altitude_vz_mm_s: f32,
        /// Altitude reference, mm.
        pub altitude_ref_mm: i32,
        /// Raw altitude, mm.
        pub altitude_raw_mm: i32,
        /// Observer vertical acceleration.
        pub obs_acc_z: f32,
        /// Observer altitude.
        pub obs_alt: f32,
        /// Observer state vector.
        pub obs_x: [f32; 3],
        /// Observer state.
        pub obs_state: u32,
        /// Estimated body velocity.
        pub est_vb: [f32; 2],
        /// Estimator state.
        pub est_state: u32,
    }
}

wire_struct! {
    /// Tag 11, `navdata_vision_raw_t`.
    pub struct VisionRaw (11, 16, "vision_raw") {
        /// Raw vision translation x.
        pub vision_tx_raw: f32,
        /// Raw vision translation y.
        pub vision_ty_raw: f32,
        /// Raw vision translation z.
        pub vision_tz_raw: f32,
    }
}

wire_struct! {
    /// Tag 12, `navdata_vision_of_t`: optical flow.
    pub struct VisionOf (12, 44, "vision_of") {
        /// Flow x.
        pub of_dx: [f32; 5],
        /// Flow y.
        pub of_dy: [f32; 5],
    }
}

wire_struct! {
    /// Tag 13, `navdata_vision_t`.
    pub struct Vision (13, 92, "vision") {
        /// Vision state.
        pub vision_state: u32,
        /// Miscellaneous.
        pub vision_misc: i32,
        /// Roll trim.
        pub vision_phi_trim: f32,
        /// Roll reference (proportional).
        pub vision_phi_ref_prop: f32,
        /// Pitch trim.
        pub vision_theta_trim: f32,
        /// Pitch reference (proportional).
        pub vision_theta_ref_prop: f32,
        /// New raw picture.
        pub new_raw_picture: i32,
        /// Pitch at capture.
        pub theta_capture: f32,
        /// Roll at capture.
        pub phi_capture: f32,
        /// Yaw at capture.
        pub psi_capture: f32,
        /// Altitude at capture.
        pub altitude_capture: i32,
        /// Capture time (TSECDEC format: 11 bits seconds, 21 bits microseconds).
        pub time_capture: u32,
        /// Body velocity.
        pub body_v: [f32; 3],
        /// Roll delta.
        pub delta_phi: f32,
        /// Pitch delta.
        pub delta_theta: f32,
        /// Yaw delta.
        pub delta_psi: f32,
        /// Gold defined.
        pub gold_defined: u32,
        /// Gold reset.
        pub gold_reset: u32,
        /// Gold x.
        pub gold_x: f32,
        /// Gold y.
        pub gold_y: f32,
    }
}

wire_struct! {
    /// Tag 14, `navdata_vision_perf_t`: vision timing.
    pub struct VisionPerf (14, 108, "vision_perf") {
        /// SZO time.
        pub time_szo: f32,
        /// Corners time.
        pub time_corners: f32,
        /// Compute time.
        pub time_compute: f32,
        /// Tracking time.
        pub time_tracking: f32,
        /// Translation time.
        pub time_trans: f32,
        /// Update time.
        pub time_update: f32,
        /// Custom times.
        pub time_custom: [f32; 20],
    }
}

wire_struct! {
    /// Tag 15, `navdata_trackers_send_t`: 30 vision trackers (6 x 5).
    pub struct TrackersSend (15, 364, "trackers_send") {
        /// Tracker locked flags.
        pub locked: [i32; 30],
        /// Tracker screen points (x, y).
        pub point: [[i32; 2]; 30],
    }
}

wire_struct! {
    /// Tag 16, `navdata_vision_detect_t`: up to 4 detected tags.
    pub struct VisionDetect (16, 328, "vision_detect") {
        /// Number of detections.
        pub nb_detected: u32,
        /// Detection types.
        pub kind: [u32; 4],
        /// Centre x.
        pub xc: [u32; 4],
        /// Centre y.
        pub yc: [u32; 4],
        /// Width.
        pub width: [u32; 4],
        /// Height.
        pub height: [u32; 4],
        /// Distance.
        pub dist: [u32; 4],
        /// Orientation angles.
        pub orientation_angle: [f32; 4],
        /// Rotations (row-major 3x3 each).
        pub rotation: [[f32; 9]; 4],
        /// Translations.
        pub translation: [[f32; 3]; 4],
        /// Camera sources.
        pub camera_source: [u32; 4],
    }
}

wire_struct! {
    /// Tag 17, `navdata_watchdog_t`.
    pub struct Watchdog (17, 8, "watchdog") {
        /// Watchdog value.
        pub watchdog: i32,
    }
}

wire_struct! {
    /// Tag 18, `navdata_adc_data_frame_t`.
    pub struct AdcDataFrame (18, 40, "adc_data_frame") {
        /// Version.
        pub version: u32,
        /// Raw ADC frame.
        pub data_frame: [u8; 32],
    }
}

wire_struct! {
    /// Tag 19, `navdata_video_stream_t`.
    pub struct VideoStream (19, 65, "video_stream") {
        /// Quantizer reference used to encode the frame (1-31).
        pub quant: u8,
        /// Frame size, bytes.
        pub frame_size: u32,
        /// Frame index.
        pub frame_number: u32,
        /// AT*REF sequence number.
        pub atcmd_ref_seq: u32,
        /// Mean time between two consecutive AT*REF, ms.
        pub atcmd_mean_ref_gap_ms: u32,
        /// Variance of that gap.
        pub atcmd_var_ref_gap: f32,
        /// Estimated AT link quality.
        pub atcmd_ref_quality: u32,
        /// Measured output throughput of the video socket.
        pub out_bitrate: u32,
        /// Last frame size generated by the encoder.
        pub desired_bitrate: u32,
        /// Temporary data.
        pub data: [i32; 5],
        /// TCP queue level.
        pub tcp_queue_level: u32,
        /// FIFO queue level.
        pub fifo_queue_level: u32,
    }
}

wire_struct! {
    /// Tag 20, `navdata_games_t`.
    pub struct Games (20, 12, "games") {
        /// Double-tap counter.
        pub double_tap_counter: u32,
        /// Finish-line counter.
        pub finish_line_counter: u32,
    }
}

wire_struct! {
    /// Tag 21, `navdata_pressure_raw_t`.
    pub struct PressureRaw (21, 18, "pressure_raw") {
        /// Uncompensated pressure.
        pub up: i32,
        /// Uncompensated temperature.
        pub ut: i16,
        /// Temperature measurement.
        pub temperature_meas: i32,
        /// Pressure measurement.
        pub pression_meas: i32,
    }
}

wire_struct! {
    /// Tag 22, `navdata_magneto_t`.
    pub struct Magneto (22, 75, "magneto") {
        /// Raw magnetometer x.
        pub mx: i16,
        /// Raw magnetometer y.
        pub my: i16,
        /// Raw magnetometer z.
        pub mz: i16,
        /// Magnetic field in the body frame, mG.
        pub magneto_raw_mg: [f32; 3],
        /// Rectified field.
        pub magneto_rectified: [f32; 3],
        /// Offset.
        pub magneto_offset: [f32; 3],
        /// Unwrapped heading.
        pub heading_unwrapped: f32,
        /// Unwrapped gyro heading.
        pub heading_gyro_unwrapped: f32,
        /// Unwrapped fused heading.
        pub heading_fusion_unwrapped: f32,
        /// Calibration OK (a C `char`).
        pub magneto_calibration_ok: u8,
        /// Magnetometer state.
        pub magneto_state: u32,
        /// Radius.
        pub magneto_radius: f32,
        /// Mean error.
        pub error_mean: f32,
        /// Error variance.
        pub error_var: f32,
    }
}

wire_struct! {
    /// Tag 23, `navdata_wind_speed_t`.
    pub struct WindSpeed (23, 56, "wind_speed") {
        /// Wind speed.
        pub wind_speed: f32,
        /// Wind angle.
        pub wind_angle: f32,
        /// Pitch compensation.
        pub wind_compensation_theta: f32,
        /// Roll compensation.
        pub wind_compensation_phi: f32,
        /// Estimator states x1-x6.
        pub state_x: [f32; 6],
        /// Magnetometer debug values.
        pub magneto_debug: [f32; 3],
    }
}

wire_struct! {
    /// Tag 24, `navdata_kalman_pressure_t` (its booleans are 4-byte `bool_t`).
    pub struct KalmanPressure (24, 72, "kalman_pressure") {
        /// Pressure offset.
        pub offset_pressure: f32,
        /// Estimated altitude.
        pub est_z: f32,
        /// Estimated vertical speed.
        pub est_zdot: f32,
        /// Estimated PWM bias.
        pub est_bias_pwm: f32,
        /// Estimated pressure bias.
        pub est_biais_pression: f32,
        /// Ultrasound offset.
        pub offset_us: f32,
        /// Ultrasound prediction.
        pub prediction_us: f32,
        /// Altitude covariance.
        pub cov_alt: f32,
        /// PWM covariance.
        pub cov_pwm: f32,
        /// Speed covariance.
        pub cov_vitesse: f32,
        /// Ground effect (bool_t).
        pub bool_effet_sol: u32,
        /// Innovation sum.
        pub somme_inno: f32,
        /// Ultrasound rejected (bool_t).
        pub flag_rejet_us: u32,
        /// Multisine input.
        pub u_multisinus: f32,
        /// Gaz altitude.
        pub gaz_altitude: f32,
        /// Multisine flag (bool_t).
        pub flag_multisinus: u32,
        /// Multisine start flag (bool_t).
        pub flag_multisinus_debut: u32,
    }
}

wire_struct! {
    /// Tag 25, `navdata_hdvideo_stream_t`.
    pub struct HdvideoStream (25, 32, "hdvideo_stream") {
        /// HD video state bits.
        pub hdvideo_state: u32,
        /// Storage FIFO packets.
        pub storage_fifo_nb_packets: u32,
        /// Storage FIFO size.
        pub storage_fifo_size: u32,
        /// USB key size, kB (0 without key).
        pub usbkey_size_kb: u32,
        /// USB key free space, kB (0 without key).
        pub usbkey_freespace_kb: u32,
        /// PaVE frame number of the frame being encoded.
        pub frame_number: u32,
        /// Remaining recording time, s.
        pub usbkey_remaining_time_s: u32,
    }
}

wire_struct! {
    /// Tag 26, `navdata_wifi_t`.
    pub struct Wifi (26, 8, "wifi") {
        /// Link quality.
        pub link_quality: u32,
    }
}

wire_struct! {
    /// Tag 27 as SDK 2.0 defines it, `navdata_zimmu_3000_t` (12 bytes).
    pub struct Zimmu3000 (27, 12, "zimmu_3000") {
        /// vzimmu LSB.
        pub vzimmu_lsb: i32,
        /// vzfind.
        pub vzfind: f32,
    }
}

wire_struct! {
    /// Tag 27 as firmware 2.4.x (2.4.8) reuses it: GPS (216 bytes), the layout ardrone_autonomy
    /// and the Flight Recorder community decode. Other sizes of tag 27 (480 bytes on 2.4.7) stay
    /// raw.
    pub struct Gps (27, 216, "gps") {
        /// Latitude, degrees.
        pub latitude_deg: f64,
        /// Longitude, degrees.
        pub longitude_deg: f64,
        /// Elevation, m.
        pub elevation_m: f64,
        /// Horizontal dilution of precision.
        pub hdop: f64,
        /// Data available.
        pub data_available: u32,
        /// Zero validated (bool_t).
        pub zero_validated: u32,
        /// Waypoint validated (bool_t).
        pub wpt_validated: u32,
        /// Reference latitude.
        pub lat0: f64,
        /// Reference longitude.
        pub lon0: f64,
        /// Fused latitude.
        pub lat_fuse: f64,
        /// Fused longitude.
        pub lon_fuse: f64,
        /// GPS state.
        pub gps_state: u32,
        /// Trajectory x.
        pub x_traj: f32,
        /// Reference x.
        pub x_ref: f32,
        /// Trajectory y.
        pub y_traj: f32,
        /// Reference y.
        pub y_ref: f32,
        /// Pitch P term.
        pub theta_p: f32,
        /// Roll P term.
        pub phi_p: f32,
        /// Pitch I term.
        pub theta_i: f32,
        /// Roll I term.
        pub phi_i: f32,
        /// Pitch D term.
        pub theta_d: f32,
        /// Roll D term.
        pub phi_d: f32,
        /// Vertical dilution of precision.
        pub vdop: f64,
        /// Position dilution of precision.
        pub pdop: f64,
        /// Speed.
        pub speed: f32,
        /// Last frame timestamp.
        pub last_frame_timestamp: u32,
        /// Course, degrees.
        pub degree: f32,
        /// Magnetic course, degrees.
        pub degree_magnetic: f32,
        /// Estimated horizontal position error.
        pub ehpe: f32,
        /// Estimated horizontal velocity error.
        pub ehve: f32,
        /// Signal-to-noise ratio (mean of the four best satellites).
        pub c_n0: f32,
        /// Number of acquired satellites.
        pub nbsat: u32,
        /// Channels: (satellite, C/N0) for 12 channels.
        pub channels: [[u8; 2]; 12],
        /// GPS plugged (bool_t).
        pub is_gps_plugged: u32,
        /// Ephemeris status.
        pub ephemeris_status: u32,
        /// Trajectory velocity x.
        pub vx_traj: f32,
        /// Trajectory velocity y.
        pub vy_traj: f32,
        /// GPS firmware status.
        pub firmware_status: u32,
    }
}

/// The major control state (high 16 bits of [`Demo::ctrl_state`]), SDK `CTRL_STATES`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
#[non_exhaustive]
pub enum ControlState {
    /// CTRL_DEFAULT.
    Default,
    /// CTRL_INIT.
    Init,
    /// CTRL_LANDED.
    Landed,
    /// CTRL_FLYING.
    Flying,
    /// CTRL_HOVERING.
    Hovering,
    /// CTRL_TEST.
    Test,
    /// CTRL_TRANS_TAKEOFF.
    TransTakeoff,
    /// CTRL_TRANS_GOTOFIX.
    TransGotofix,
    /// CTRL_TRANS_LANDING.
    TransLanding,
    /// CTRL_TRANS_LOOPING.
    TransLooping,
    /// A value the SDK does not define.
    Other(u16),
}

impl ControlState {
    /// Decodes a major state number.
    pub const fn from_major(major: u16) -> Self {
        match major {
            0 => Self::Default,
            1 => Self::Init,
            2 => Self::Landed,
            3 => Self::Flying,
            4 => Self::Hovering,
            5 => Self::Test,
            6 => Self::TransTakeoff,
            7 => Self::TransGotofix,
            8 => Self::TransLanding,
            9 => Self::TransLooping,
            n => Self::Other(n),
        }
    }

    /// The major state number.
    pub const fn major(self) -> u16 {
        match self {
            Self::Default => 0,
            Self::Init => 1,
            Self::Landed => 2,
            Self::Flying => 3,
            Self::Hovering => 4,
            Self::Test => 5,
            Self::TransTakeoff => 6,
            Self::TransGotofix => 7,
            Self::TransLanding => 8,
            Self::TransLooping => 9,
            Self::Other(n) => n,
        }
    }

    /// The SDK's name without the `CTRL_` prefix (`"LANDED"`), or `"UNKNOWN"`.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Default => "DEFAULT",
            Self::Init => "INIT",
            Self::Landed => "LANDED",
            Self::Flying => "FLYING",
            Self::Hovering => "HOVERING",
            Self::Test => "TEST",
            Self::TransTakeoff => "TRANS_TAKEOFF",
            Self::TransGotofix => "TRANS_GOTOFIX",
            Self::TransLanding => "TRANS_LANDING",
            Self::TransLooping => "TRANS_LOOPING",
            Self::Other(_) => "UNKNOWN",
        }
    }

    /// Packs this major state with a minor state into a `ctrl_state` word.
    pub const fn to_ctrl_state(self, minor: u16) -> u32 {
        ((self.major() as u32) << 16) | minor as u32
    }
}

impl Demo {
    /// The major control state.
    pub const fn control_state(&self) -> ControlState {
        ControlState::from_major((self.ctrl_state >> 16) as u16)
    }

    /// The minor control state (meaning depends on the major state).
    pub const fn control_minor(&self) -> u16 {
        (self.ctrl_state & 0xFFFF) as u16
    }
}

impl Time {
    /// Whole seconds (top 11 bits).
    pub const fn seconds(&self) -> u32 {
        self.time >> 21
    }

    /// Microseconds within the second (low 21 bits).
    pub const fn microseconds(&self) -> u32 {
        self.time & 0x1F_FFFF
    }

    /// Builds a time word; seconds wrap at 2048, microseconds are masked to 21 bits.
    pub const fn from_parts(seconds: u32, microseconds: u32) -> Self {
        Time {
            time: (seconds << 21) | (microseconds & 0x1F_FFFF),
        }
    }
}

/// An option this crate has no typed layout for (an unknown tag, or a known tag with an
/// unexpected size), kept as its tag and payload bytes so it can be inspected and re-emitted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct RawOption<'a> {
    /// The option's tag.
    pub tag: u16,
    /// The payload, without the 4-byte option header.
    pub data: &'a [u8],
}

macro_rules! option_table {
    ($( $variant:ident ( $ty:ident ) $getter:ident ; )*) => {
        /// One navdata option, typed where its layout is known.
        #[derive(Debug, Clone, Copy, PartialEq)]
        #[cfg_attr(feature = "serde", derive(serde::Serialize))]
        #[non_exhaustive]
        pub enum NavOption<'a> {
            $(
                #[doc = concat!("[`", stringify!($ty), "`]")]
                $variant($ty),
            )*
            /// An option kept as raw bytes.
            Raw(RawOption<'a>),
        }

        impl<'a> NavOption<'a> {
            /// Decodes an option from its tag and payload (the bytes after the 4-byte header).
            /// A known tag whose payload has exactly the SDK size is typed; anything else is
            /// [`NavOption::Raw`]. Never fails.
            pub fn decode(tag: u16, payload: &'a [u8]) -> Self {
                let len = payload.len() + OPTION_HEADER_LEN;
                $(
                    if tag == <$ty as OptionLayout>::TAG && len == <$ty as OptionLayout>::SIZE {
                        let mut r = Reader::new(payload);
                        let v: $ty = r.get();
                        if !r.overrun {
                            return NavOption::$variant(v);
                        }
                    }
                )*
                NavOption::Raw(RawOption { tag, data: payload })
            }

            /// The option's tag.
            pub fn tag(&self) -> u16 {
                match self {
                    $( NavOption::$variant(_) => <$ty as OptionLayout>::TAG, )*
                    NavOption::Raw(r) => r.tag,
                }
            }

            /// The option's name: the SDK name (`"demo"`), or `"raw"`.
            pub fn name(&self) -> &'static str {
                match self {
                    $( NavOption::$variant(_) => <$ty as OptionLayout>::NAME, )*
                    NavOption::Raw(_) => "raw",
                }
            }

            /// Encoded length including the 4-byte option header.
            pub fn encoded_len(&self) -> usize {
                match self {
                    $( NavOption::$variant(_) => <$ty as OptionLayout>::SIZE, )*
                    NavOption::Raw(r) => r.data.len() + OPTION_HEADER_LEN,
                }
            }

            /// Writes the payload (without the header).
            pub(crate) fn write_payload(&self, w: &mut Writer<'_>) {
                match self {
                    $( NavOption::$variant(v) => w.put(v), )*
                    NavOption::Raw(r) => w.bytes(r.data),
                }
            }
        }

        $(
            impl From<$ty> for NavOption<'_> {
                fn from(v: $ty) -> Self {
                    NavOption::$variant(v)
                }
            }
        )*

        impl<'a> crate::packet::Navdata<'a> {
            $(
                #[doc = concat!("The first [`", stringify!($ty), "`] option, decoded, if the packet has one.")]
                pub fn $getter(&self) -> Option<$ty> {
                    self.get::<$ty>()
                }
            )*
        }
    };
}

option_table! {
    Demo(Demo) demo;
    Time(Time) time;
    RawMeasures(RawMeasures) raw_measures;
    PhysMeasures(PhysMeasures) phys_measures;
    GyrosOffsets(GyrosOffsets) gyros_offsets;
    EulerAngles(EulerAngles) euler_angles;
    References(References) references;
    Trims(Trims) trims;
    RcReferences(RcReferences) rc_references;
    Pwm(Pwm) pwm;
    Altitude(Altitude) altitude;
    VisionRaw(VisionRaw) vision_raw;
    VisionOf(VisionOf) vision_of;
    Vision(Vision) vision;
    VisionPerf(VisionPerf) vision_perf;
    TrackersSend(TrackersSend) trackers_send;
    VisionDetect(VisionDetect) vision_detect;
    Watchdog(Watchdog) watchdog;
    AdcDataFrame(AdcDataFrame) adc_data_frame;
    VideoStream(VideoStream) video_stream;
    Games(Games) games;
    PressureRaw(PressureRaw) pressure_raw;
    Magneto(Magneto) magneto;
    WindSpeed(WindSpeed) wind_speed;
    KalmanPressure(KalmanPressure) kalman_pressure;
    HdvideoStream(HdvideoStream) hdvideo_stream;
    Wifi(Wifi) wifi;
    Zimmu3000(Zimmu3000) zimmu_3000;
    Gps(Gps) gps;
}

/// Mask bit for `general:navdata_options` (sum of `1 << tag`).
pub const fn option_mask(tag: u16) -> u32 {
    if tag < 32 {
        1 << tag
    } else {
        0
    }
}

/// The default `general:navdata_options` of the stock firmware: DEMO + VISION_DETECT (65537).
pub const DEFAULT_NAVDATA_OPTIONS: u32 = option_mask(Demo::TAG) | option_mask(VisionDetect::TAG);
