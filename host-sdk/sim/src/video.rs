//! The simulated front camera and its video stream (TCP 5555), sans-IO.
//!
//! A real AR.Drone 2.0 streams H.264 from its front camera, each frame behind a PaVE header
//! ([`navdata::pave`]). [`VideoCore`] does the same from the simulated pose: it renders a
//! synthetic view ([`render`]: a checkered floor 0.5 m a tile and striped walls seen through a
//! pinhole camera with the drone's height, roll, pitch and yaw, and the frame number written in
//! the top row as 32 white or black 16 x 16 squares, most significant bit first), encodes it
//! with `less-avc` (pure Rust, H.264 baseline, every frame an IDR picture of lossless PCM
//! macroblocks: valid for every decoder, about 355 kB a 640 x 360 frame) and frames it in PaVE.
//!
//! The mode follows the configuration as on the drone: `video:video_codec` 131 (H264_720P)
//! streams 1280 x 720, any other value 640 x 360 (H264_360P, the default 129);
//! `video:codec_fps` (15..=30, default 30) sets the rate. [`super::net`] drives it from its
//! clock and fans the frames out to at most [`MAX_VIDEO_CLIENTS`] connections, dropping frames
//! (never queueing more than [`CLIENT_QUEUE_FRAMES`]) for a client that reads too slowly.

use super::config::ConfigStore;
use super::drone::Truth;
use navdata::pave::{self, PaveHeader};

/// Video connections served at once per drone; more are closed on accept.
pub const MAX_VIDEO_CLIENTS: usize = 4;
/// Frames waiting for one client at most; a newer frame is dropped while the queue is full.
pub const CLIENT_QUEUE_FRAMES: usize = 2;
/// `video:video_codec` of the 360p H.264 stream (the firmware's default, H264_360P_CODEC).
pub const H264_360P_CODEC: u32 = 0x81;
/// `video:video_codec` of the 720p H.264 stream (H264_720P_CODEC).
pub const H264_720P_CODEC: u32 = 0x83;
/// Diagonal field of view of the front camera, degrees (the AR.Drone 2.0's 92 degree lens).
pub const DIAGONAL_FOV_DEG: f64 = 92.0;
/// Side of the floor's checker tiles, m.
pub const TILE_M: f64 = 0.5;
/// Side of one bit square of the frame counter, pixels.
pub const COUNTER_CELL_PX: usize = 16;
/// Bits of the frame counter.
pub const COUNTER_BITS: u32 = 32;

/// Why a frame could not be produced.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum VideoError {
    /// The encoder refused the picture.
    #[error("H.264 encoder: {0}")]
    Encode(String),
    /// A parameter set does not fit the PaVE header's one-byte size fields.
    #[error("H.264 parameter set of {0} bytes does not fit a PaVE header")]
    ParameterSet(usize),
    /// The PaVE header could not be written.
    #[error("PaVE header: {0}")]
    Pave(#[from] pave::PaveError),
}

/// What the stream is configured to: size and rate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VideoMode {
    /// `video:video_codec` as configured.
    pub codec: u32,
    /// Display width, pixels.
    pub width_px: u16,
    /// Display height, pixels.
    pub height_px: u16,
    /// Frames per second of simulated time.
    pub fps: u32,
}

impl VideoMode {
    /// The mode of a drone's configuration (`video:video_codec`, `video:codec_fps`).
    pub fn from_config(cfg: &ConfigStore) -> VideoMode {
        let codec = cfg
            .get("video:video_codec")
            .and_then(|v| v.trim().parse::<u32>().ok())
            .unwrap_or(H264_360P_CODEC);
        let fps = cfg.f64("video:codec_fps", 30.0).round().clamp(15.0, 30.0) as u32;
        let (width_px, height_px) = if codec == H264_720P_CODEC {
            (1280, 720)
        } else {
            (640, 360)
        };
        VideoMode {
            codec,
            width_px,
            height_px,
            fps,
        }
    }

    /// Period of the frames, simulated us.
    pub fn period_us(&self) -> u64 {
        1_000_000 / u64::from(self.fps.max(1))
    }

    /// The encoded size: the display size rounded up to whole 16 x 16 macroblocks (640 x 368
    /// for 360p, as the drone's PaVE headers say).
    pub fn encoded_px(&self) -> (u16, u16) {
        (
            self.width_px.div_ceil(16) * 16,
            self.height_px.div_ceil(16) * 16,
        )
    }
}

/// A YUV 4:2:0 picture with planes of whole macroblocks.
#[derive(Debug, Clone)]
pub struct Picture {
    /// Luma, `stride_px` x encoded height.
    pub y: Vec<u8>,
    /// Cb, half the luma's stride and height.
    pub u: Vec<u8>,
    /// Cr.
    pub v: Vec<u8>,
    /// Luma row stride (the encoded width), pixels.
    pub stride_px: usize,
    /// Luma rows (the encoded height).
    pub rows: usize,
}

impl Picture {
    fn new(w: usize, h: usize) -> Picture {
        Picture {
            y: vec![0; w * h],
            u: vec![128; w * h / 4],
            v: vec![128; w * h / 4],
            stride_px: w,
            rows: h,
        }
    }
}

/// Luma of a floor tile (dark, light), of the wall stripes (dark, light), of the counter's bits.
const FLOOR_Y: [u8; 2] = [70, 180];
const WALL_Y: [u8; 2] = [110, 150];
const BIT_Y: [u8; 2] = [16, 235];

/// Renders the front camera's view from `truth` into `pic` (display size `w` x `h` inside the
/// encoded planes; the padding rows repeat the last one), with `frame_number` in the top row.
///
/// The scene is sampled once per 8 x 8 block (a few thousand rays a frame, cheap in a debug
/// build): the camera looks along the body's x axis from its height (at least 2 cm), the image
/// rotates with the roll and the horizon moves with the pitch (nose down: the horizon rises).
pub fn render(truth: &Truth, frame_number: u32, w: usize, h: usize, pic: &mut Picture) {
    const B: usize = 8;
    let stride = pic.stride_px;
    let diag = ((w * w + h * h) as f64).sqrt();
    let f_px = 0.5 * diag / (0.5 * DIAGONAL_FOV_DEG.to_radians()).tan();
    let z = truth.position_world_m[2].max(0.02);
    let [px, py, _] = truth.position_world_m;
    let (sy, cy) = truth.yaw_rad.sin_cos();
    let tan_roll = truth.roll_rad.tan().clamp(-10.0, 10.0);
    let pitch = truth.pitch_rad;
    let (cx, cyc) = (w as f64 / 2.0, h as f64 / 2.0);
    let mut block_row: Vec<(u8, u8, u8)> = Vec::with_capacity(w.div_ceil(B));
    let (mut line_y, mut line_u, mut line_v) = (vec![0u8; w], vec![0u8; w / 2], vec![0u8; w / 2]);
    for by in (0..h).step_by(B) {
        block_row.clear();
        let v = (by + B / 2) as f64 - cyc;
        for bx in (0..w).step_by(B) {
            let u = (bx + B / 2) as f64 - cx;
            // Roll turns the image: undo it, then the ray's angle below the horizon.
            let v_eff = v + u * tan_roll;
            let below = (v_eff / f_px).atan() + pitch;
            block_row.push(if below > 1e-3 {
                // The floor: forward distance d, lateral (right) offset l.
                let d = z / below.tan();
                let l = d * u / f_px.hypot(v_eff);
                let x = px + d * cy + l * sy;
                let yw = py + d * sy - l * cy;
                let t = ((x / TILE_M).floor() as i64 + (yw / TILE_M).floor() as i64) & 1;
                (FLOOR_Y[t as usize], 110u8, 150u8)
            } else {
                // The walls: 10 degree stripes of azimuth, fixed in the world.
                let az = truth.yaw_rad - (u / f_px).atan();
                let s = ((az.to_degrees() / 10.0).floor() as i64) & 1;
                (WALL_Y[s as usize], 150u8, 115u8)
            });
        }
        // One row of each plane per block row, then copied (memcpy) into its rows.
        for (px, b) in line_y.chunks_mut(B).zip(&block_row) {
            px.fill(b.0);
        }
        for (px, b) in line_u.chunks_mut(B / 2).zip(&block_row) {
            px.fill(b.1);
        }
        for (px, b) in line_v.chunks_mut(B / 2).zip(&block_row) {
            px.fill(b.2);
        }
        for r in by..(by + B).min(h) {
            if let Some(row) = pic.y.get_mut(r * stride..r * stride + w) {
                row.copy_from_slice(&line_y);
            }
        }
        let cs = stride / 2;
        for r in by / 2..((by + B) / 2).min(h / 2) {
            if let Some(row) = pic.u.get_mut(r * cs..r * cs + w / 2) {
                row.copy_from_slice(&line_u);
            }
            if let Some(row) = pic.v.get_mut(r * cs..r * cs + w / 2) {
                row.copy_from_slice(&line_v);
            }
        }
    }
    // The frame counter, 32 squares from the top left (as many as fit).
    let cells = (w / COUNTER_CELL_PX).min(COUNTER_BITS as usize);
    for k in 0..cells {
        let bit = (frame_number >> (COUNTER_BITS as usize - 1 - k)) & 1;
        for r in 0..COUNTER_CELL_PX.min(h) {
            let row = r * stride + k * COUNTER_CELL_PX;
            if let Some(s) = pic.y.get_mut(row..row + COUNTER_CELL_PX) {
                s.fill(BIT_Y[bit as usize]);
            }
        }
        for r in 0..COUNTER_CELL_PX / 2 {
            let row = r * (stride / 2) + k * COUNTER_CELL_PX / 2;
            for p in [&mut pic.u, &mut pic.v] {
                if let Some(s) = p.get_mut(row..row + COUNTER_CELL_PX / 2) {
                    s.fill(128);
                }
            }
        }
    }
    // Padding rows below the display area repeat its last row (they are cropped by the SPS).
    for (plane, st, hh, rows) in [
        (&mut pic.y, stride, h, pic.rows),
        (&mut pic.u, stride / 2, h / 2, pic.rows / 2),
        (&mut pic.v, stride / 2, h / 2, pic.rows / 2),
    ] {
        if hh == 0 {
            continue;
        }
        let last = (hh - 1) * st;
        for r in hh..rows {
            plane.copy_within(last..last + st, r * st);
        }
    }
}

/// The video of one drone, sans-IO: which frame is due when, and its bytes.
#[derive(Debug)]
pub struct VideoCore {
    mode: Option<VideoMode>,
    pic: Picture,
    next_frame_us: u64,
    frame_number: u32,
    stream_bytes: u64,
}

impl Default for VideoCore {
    fn default() -> Self {
        Self::new()
    }
}

impl VideoCore {
    /// A stream whose first frame is due at simulated time 0, frame number 0.
    pub fn new() -> VideoCore {
        VideoCore {
            mode: None,
            pic: Picture::new(0, 0),
            next_frame_us: 0,
            frame_number: 0,
            stream_bytes: 0,
        }
    }

    /// When the next frame is due, simulated us.
    pub fn next_frame_us(&self) -> u64 {
        self.next_frame_us
    }

    /// Frames produced so far (the next frame's number).
    pub fn frames(&self) -> u32 {
        self.frame_number
    }

    /// At simulated time `now_us`: if a frame is due, renders `truth` in `mode` and returns it,
    /// PaVE header and payload (SPS, PPS, IDR slice in Annex B form), stamped with its slot
    /// (a multiple of the period since the last one). A host that falls behind skips the frames
    /// it missed (their numbers too, as the drone's encoder does).
    pub fn poll(
        &mut self,
        now_us: u64,
        truth: &Truth,
        mode: VideoMode,
    ) -> Option<Result<Vec<u8>, VideoError>> {
        if now_us < self.next_frame_us {
            return None;
        }
        let period = mode.period_us();
        let missed = (now_us - self.next_frame_us) / period;
        self.frame_number = self.frame_number.wrapping_add(missed as u32);
        // The frame's time is its slot on the camera's clock (what the timestamp reports).
        let slot_us = self.next_frame_us + missed * period;
        self.next_frame_us = slot_us + period;
        let out = self.frame(slot_us, truth, mode);
        self.frame_number = self.frame_number.wrapping_add(1);
        Some(out)
    }

    fn frame(
        &mut self,
        now_us: u64,
        truth: &Truth,
        mode: VideoMode,
    ) -> Result<Vec<u8>, VideoError> {
        let (ew, eh) = mode.encoded_px();
        let (ew, eh) = (usize::from(ew), usize::from(eh));
        if self.mode.map(|m| m.encoded_px()) != Some(mode.encoded_px()) {
            self.pic = Picture::new(ew, eh);
        }
        self.mode = Some(mode);
        let (w, h) = (usize::from(mode.width_px), usize::from(mode.height_px));
        render(truth, self.frame_number, w, h, &mut self.pic);
        let payload = encode_idr(&self.pic, w, h)?;
        let (sps, pps) = (payload.sps_len, payload.pps_len);
        let header = PaveHeader {
            version: pave::VERSION,
            video_codec: pave::CODEC_MPEG4_AVC,
            header_size: pave::HEADER_LEN as u16,
            payload_size: payload.bytes.len() as u32,
            encoded_width_px: ew as u16,
            encoded_height_px: eh as u16,
            display_width_px: mode.width_px,
            display_height_px: mode.height_px,
            frame_number: self.frame_number,
            timestamp_ms: (now_us / 1000) as u32,
            total_chunks: 1,
            chunk_index: 0,
            frame_type: pave::FRAME_TYPE_IDR,
            control: pave::CONTROL_DATA,
            stream_byte_position: self.stream_bytes,
            stream_id: 0,
            total_slices: 1,
            slice_index: 0,
            header1_size: u8::try_from(sps).map_err(|_| VideoError::ParameterSet(sps))?,
            header2_size: u8::try_from(pps).map_err(|_| VideoError::ParameterSet(pps))?,
            advertised_size: 0,
        };
        self.stream_bytes += payload.bytes.len() as u64;
        let mut out = vec![0u8; pave::HEADER_LEN + payload.bytes.len()];
        header.emit(&mut out)?;
        if let Some(p) = out.get_mut(pave::HEADER_LEN..) {
            p.copy_from_slice(&payload.bytes);
        }
        Ok(out)
    }
}

/// An encoded picture: SPS, PPS and the IDR slice, each with a 4-byte start code.
#[derive(Debug)]
pub struct Encoded {
    /// The Annex B bytes.
    pub bytes: Vec<u8>,
    /// Bytes of the SPS (with its start code) at the start.
    pub sps_len: usize,
    /// Bytes of the PPS after it.
    pub pps_len: usize,
}

/// Encodes `pic` (display size `w` x `h`) as one IDR access unit with its parameter sets.
pub fn encode_idr(pic: &Picture, w: usize, h: usize) -> Result<Encoded, VideoError> {
    use less_avc::ycbcr_image::{DataPlane, Planes, YCbCrImage};
    fn plane(data: &[u8], stride: usize) -> DataPlane<'_> {
        DataPlane {
            data,
            stride,
            bit_depth: less_avc::BitDepth::Depth8,
        }
    }
    let img = YCbCrImage {
        planes: Planes::YCbCr((
            plane(&pic.y, pic.stride_px),
            plane(&pic.u, pic.stride_px / 2),
            plane(&pic.v, pic.stride_px / 2),
        )),
        width: w as u32,
        height: h as u32,
    };
    let (units, _) =
        less_avc::LessEncoder::new(&img).map_err(|e| VideoError::Encode(e.to_string()))?;
    let sps = units.sps.to_annex_b_data();
    let pps = units.pps.to_annex_b_data();
    let slice = units.frame.to_annex_b_data();
    let mut bytes = Vec::with_capacity(sps.len() + pps.len() + slice.len());
    bytes.extend_from_slice(&sps);
    bytes.extend_from_slice(&pps);
    bytes.extend_from_slice(&slice);
    Ok(Encoded {
        bytes,
        sps_len: sps.len(),
        pps_len: pps.len(),
    })
}

/// Frames held back at most by a [`DelayLine`] (75 ms at 30 fps holds 3; a longer delay or a
/// faster stream drops the oldest).
pub const DELAY_LINE_FRAMES: usize = 8;

/// The camera-to-client delay of the drone's video (capture, encoding, its Wi-Fi queue:
/// tum_ardrone's 75 ms, [`crate::drone::SimParams::video_delay_us`]), sans-IO: a frame
/// rendered at its capture time goes out `delay_us` later on the simulation's clock.
#[derive(Debug)]
pub struct DelayLine<T> {
    delay_us: u64,
    held: std::collections::VecDeque<(u64, T)>,
    dropped: u64,
}

impl<T> DelayLine<T> {
    /// A line that holds each frame `delay_us`.
    pub fn new(delay_us: u64) -> DelayLine<T> {
        DelayLine {
            delay_us,
            held: std::collections::VecDeque::with_capacity(DELAY_LINE_FRAMES),
            dropped: 0,
        }
    }

    /// A frame captured at `captured_us`; when the line is full its oldest frame is dropped.
    pub fn push(&mut self, captured_us: u64, frame: T) {
        if self.held.len() >= DELAY_LINE_FRAMES {
            self.held.pop_front();
            self.dropped += 1;
        }
        self.held
            .push_back((captured_us.saturating_add(self.delay_us), frame));
    }

    /// When the next held frame is due out, simulated us.
    pub fn next_release_us(&self) -> Option<u64> {
        self.held.front().map(|(t, _)| *t)
    }

    /// The next frame due out by `now_us`, oldest first.
    pub fn pop_due(&mut self, now_us: u64) -> Option<T> {
        match self.held.front() {
            Some((t, _)) if *t <= now_us => self.held.pop_front().map(|(_, f)| f),
            _ => None,
        }
    }

    /// Frames dropped because the line was full.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth(z: f64, pitch: f64, yaw: f64) -> Truth {
        Truth {
            t_s: 0.0,
            position_world_m: [0.1, 0.2, z],
            velocity_world_m_s: [0.0; 3],
            roll_rad: 0.0,
            pitch_rad: pitch,
            yaw_rad: yaw,
            control_state: "CTRL_HOVERING",
            battery_percent: 100.0,
        }
    }

    /// The first luma row (display column 320) below the counter that shows the floor.
    fn horizon_row(pic: &Picture) -> usize {
        (COUNTER_CELL_PX..360)
            .find(|r| {
                let y = pic.y[r * pic.stride_px + 320];
                FLOOR_Y.contains(&y)
            })
            .unwrap()
    }

    #[test]
    fn the_delay_line_holds_each_frame_its_delay_in_order() {
        let mut d = DelayLine::new(75_000);
        assert_eq!(d.next_release_us(), None);
        for k in 0..3u64 {
            d.push(k * 33_333, k);
        }
        // Nothing leaves before its capture time + 75 ms.
        assert_eq!(d.pop_due(74_999), None);
        assert_eq!(d.next_release_us(), Some(75_000));
        assert_eq!(d.pop_due(75_000), Some(0));
        assert_eq!(d.pop_due(75_000), None);
        assert_eq!(d.pop_due(200_000), Some(1));
        assert_eq!(d.pop_due(200_000), Some(2));
        assert_eq!(d.pop_due(u64::MAX), None);
        // Bounded: the oldest goes when it is full.
        for k in 0..(DELAY_LINE_FRAMES as u64 + 2) {
            d.push(k, k);
        }
        assert_eq!(d.dropped(), 2);
        assert_eq!(d.pop_due(u64::MAX), Some(2));
        // No delay (the ideal profile): out at once.
        let mut d = DelayLine::new(0);
        d.push(10, "f");
        assert_eq!(d.pop_due(10), Some("f"));
    }

    #[test]
    fn the_view_moves_with_the_pose() {
        let mut a = Picture::new(640, 368);
        render(&truth(1.0, 0.0, 0.0), 5, 640, 360, &mut a);
        let level = horizon_row(&a);
        assert!(
            (172..=188).contains(&level),
            "level horizon mid-image: {level}"
        );
        let mut b = Picture::new(640, 368);
        render(&truth(1.0, 0.2, 0.0), 5, 640, 360, &mut b);
        assert!(horizon_row(&b) + 40 < level, "nose down: the horizon rises");
        render(&truth(1.0, 0.0, 0.3), 5, 640, 360, &mut b);
        assert_ne!(a.y, b.y, "yaw turns the view");
        render(&truth(1.0, 0.0, 0.0), 6, 640, 360, &mut b);
        assert_ne!(a.y[..16 * 640], b.y[..16 * 640], "the counter changes");
        assert_eq!(
            a.y[16 * 640..],
            b.y[16 * 640..],
            "the same pose, the same scene"
        );
        // The counter: frame 5 is ...101 in the last three cells.
        let cell = |p: &Picture, k: usize| p.y[8 * 640 + k * 16 + 8];
        assert_eq!(
            [cell(&a, 28), cell(&a, 29), cell(&a, 30), cell(&a, 31)],
            [16, 235, 16, 235]
        );
    }

    #[test]
    fn frames_follow_the_configured_rate_and_size() {
        let mut cfg = ConfigStore::default();
        let m = VideoMode::from_config(&cfg);
        assert_eq!(
            (m.width_px, m.height_px, m.fps, m.codec),
            (640, 360, 30, 129)
        );
        assert_eq!(m.encoded_px(), (640, 368));
        cfg.set("video:codec_fps", "15");
        cfg.set("video:video_codec", "131");
        let m720 = VideoMode::from_config(&cfg);
        assert_eq!((m720.width_px, m720.height_px, m720.fps), (1280, 720, 15));
        cfg.set("video:codec_fps", "1000");
        assert_eq!(VideoMode::from_config(&cfg).fps, 30);

        let mut core = VideoCore::new();
        let t = truth(0.0, 0.0, 0.0);
        let mut got = Vec::new();
        for now in (0..1_000_000u64).step_by(5_000) {
            if let Some(f) = core.poll(now, &t, m) {
                got.push(PaveHeader::parse(&f.unwrap()).unwrap());
            }
        }
        assert_eq!(got.len(), 30, "30 frames in a second");
        let h = got[0];
        assert_eq!(
            &[h.video_codec, h.frame_type, h.header_size as u8],
            &[4, 1, 64]
        );
        assert_eq!((h.display_width_px, h.display_height_px), (640, 360));
        assert_eq!((h.encoded_width_px, h.encoded_height_px), (640, 368));
        assert!(h.header1_size > 0 && h.header2_size > 0);
        assert!(got
            .windows(2)
            .all(|w| w[1].frame_number == w[0].frame_number + 1));
        // A host that stalls skips frames rather than bursting them.
        assert!(core.poll(5_000_000, &t, m).is_some());
        assert!(core.poll(5_000_001, &t, m).is_none());
        assert_eq!(core.frames(), 151);
    }
}
