//! Recording cameras for later replay: each camera's frames as image files named by the
//! source's frame index in its own folder, and a `timestamps.txt` beside them with each frame's
//! capture time in seconds, so that the folder replays as a `files` source unchanged
//! (docs/localization.md). A frame decoded from a JPEG (a webcam's MJPEG, a `files` source of
//! JPEGs) is written as that JPEG, byte for byte (`frame_NNNNNNNN.jpg`): its replay decodes the
//! same pixels, chroma subsampling and quantization tables, so the detector measures exactly
//! what it measured live. Other frames (YUYV, PNG files, renders) are written as PNG
//! (`frame_NNNNNNNN.png`), lossless.
//!
//! The times are in the recording's domain: the earliest frame of all the recording's cameras
//! is 0 s, and every camera counts from that same origin, so cameras recorded together replay
//! in step. They come from the frames' capture stamps when every camera stamps in the same
//! clock domain with a time ([`CaptureStamp::Monotonic`], `Recording`, `Simulated`), else from
//! the capture instants on the recorder's clock ([`StampMapper`]).
//!
//! Bounded: frames wait for the writer thread in a queue of [`FrameRecorder::start`]'s
//! `queue_frames`; when the disk is slower than the cameras the queue is full and a frame is
//! dropped and counted ([`RecordStatus::dropped`]), never buffered without limit. A dropped
//! frame leaves no file and no line, so the folder stays consistent. `timestamps.txt` is
//! written when the recording finishes ([`FrameRecorder::finish`], or when it is dropped).

use super::frame::Frame;
use super::stamp::{format_timestamp, CaptureStamp, ReplayPacing, StampMapper, TIMESTAMPS_FILE};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Why a recording cannot start or finish.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecordError {
    /// A folder cannot be created, read or written.
    #[error("{path}: {source}")]
    Io {
        /// The folder or file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A folder already holds a recording (images or a `timestamps.txt`): refusing to mix two.
    #[error(
        "{path} already holds a recording (images or timestamps.txt): give an empty or new folder"
    )]
    NotEmpty {
        /// The folder.
        path: PathBuf,
    },
    /// The writer thread could not start or died.
    #[error("the recording's writer thread {0}")]
    Writer(String),
}

/// What a recording has done so far, per camera (in the order of the folders given).
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct RecordStatus {
    /// Frames written.
    pub written: Vec<u64>,
    /// Frames dropped because the writer was behind (a slow disk).
    pub dropped: Vec<u64>,
    /// Frames that could not be encoded or written.
    pub errors: u64,
    /// The last write error.
    pub last_error: Option<String>,
}

struct Job {
    camera: usize,
    frame_index: u64,
    stamp: CaptureStamp,
    at: Instant,
    frame: Arc<Frame>,
}

struct Counts {
    written: Vec<AtomicU64>,
    dropped: Vec<AtomicU64>,
    errors: AtomicU64,
    last_error: Mutex<Option<String>>,
}

/// One written frame: its camera, stamp and capture instant.
type Written = (usize, CaptureStamp, Instant);

/// Writes frame `index` into `dir`: the JPEG it was decoded from as it is
/// (`frame_NNNNNNNN.jpg`, [`Frame::source_jpeg`]), else its pixels as a PNG
/// (`frame_NNNNNNNN.png`).
fn write_frame(dir: &Path, index: u64, frame: &Frame) -> Result<(), String> {
    let (path, bytes) = match frame.source_jpeg() {
        Some(jpeg) => (
            dir.join(format!("frame_{index:08}.jpg")),
            std::borrow::Cow::Borrowed(jpeg),
        ),
        None => (
            dir.join(format!("frame_{index:08}.png")),
            std::borrow::Cow::Owned(frame.to_png().map_err(|e| e.to_string())?),
        ),
    };
    std::fs::write(&path, bytes).map_err(|e| format!("{}: {e}", path.display()))
}

/// A running recording of one or more cameras.
pub struct FrameRecorder {
    dirs: Vec<PathBuf>,
    tx: Option<SyncSender<Job>>,
    thread: Option<std::thread::JoinHandle<Vec<Written>>>,
    counts: Arc<Counts>,
    mapper: StampMapper,
}

impl std::fmt::Debug for FrameRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrameRecorder")
            .field("dirs", &self.dirs)
            .finish_non_exhaustive()
    }
}

fn holds_recording(dir: &Path) -> Result<bool, RecordError> {
    let io = |source| RecordError::Io {
        path: dir.to_path_buf(),
        source,
    };
    if !dir.exists() {
        return Ok(false);
    }
    for e in std::fs::read_dir(dir).map_err(io)? {
        let p = e.map_err(io)?.path();
        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
        let ext = p
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        if name == TIMESTAMPS_FILE || matches!(ext.as_deref(), Some("png" | "jpg" | "jpeg")) {
            return Ok(true);
        }
    }
    Ok(false)
}

impl FrameRecorder {
    /// Starts recording camera k into `dirs[k]` (created; refused if it already holds a
    /// recording), with at most `queue_frames` frames waiting for the disk. `mapper` maps
    /// stamps onto instants when the cameras' domains differ.
    pub fn start(
        dirs: Vec<PathBuf>,
        queue_frames: usize,
        mapper: StampMapper,
    ) -> Result<FrameRecorder, RecordError> {
        for d in &dirs {
            if holds_recording(d)? {
                return Err(RecordError::NotEmpty { path: d.clone() });
            }
            std::fs::create_dir_all(d).map_err(|source| RecordError::Io {
                path: d.clone(),
                source,
            })?;
        }
        let n = dirs.len();
        let counts = Arc::new(Counts {
            written: (0..n).map(|_| AtomicU64::new(0)).collect(),
            dropped: (0..n).map(|_| AtomicU64::new(0)).collect(),
            errors: AtomicU64::new(0),
            last_error: Mutex::new(None),
        });
        let (tx, rx) = sync_channel::<Job>(queue_frames.max(1));
        let (wdirs, wcounts) = (dirs.clone(), counts.clone());
        let thread = std::thread::Builder::new()
            .name("frame-recorder".into())
            .spawn(move || {
                let mut written = Vec::new();
                for job in rx {
                    let Some(dir) = wdirs.get(job.camera) else {
                        continue;
                    };
                    let r = write_frame(dir, job.frame_index, &job.frame);
                    match r {
                        Ok(()) => {
                            if let Some(c) = wcounts.written.get(job.camera) {
                                c.fetch_add(1, Ordering::Relaxed);
                            }
                            written.push((job.camera, job.stamp, job.at));
                        }
                        Err(e) => {
                            wcounts.errors.fetch_add(1, Ordering::Relaxed);
                            if let Ok(mut l) = wcounts.last_error.lock() {
                                *l = Some(e);
                            }
                        }
                    }
                }
                written
            })
            .map_err(|e| RecordError::Writer(format!("cannot start: {e}")))?;
        Ok(FrameRecorder {
            dirs,
            tx: Some(tx),
            thread: Some(thread),
            counts,
            mapper,
        })
    }

    /// A recorder whose mapper has no replay clock (recording live cameras or renders).
    pub fn start_live(
        dirs: Vec<PathBuf>,
        queue_frames: usize,
    ) -> Result<FrameRecorder, RecordError> {
        FrameRecorder::start(
            dirs,
            queue_frames,
            StampMapper::new(None, ReplayPacing::Speed(1.0)),
        )
    }

    /// The folders, by camera.
    pub fn dirs(&self) -> &[PathBuf] {
        &self.dirs
    }

    /// Offers camera `camera`'s frame (its source's `frame_index`, capture `stamp`, arrival
    /// `arrived`). Never waits: a full queue drops the frame (counted). True if queued.
    pub fn offer(
        &mut self,
        camera: usize,
        frame_index: u64,
        stamp: CaptureStamp,
        arrived: Instant,
        frame: Arc<Frame>,
    ) -> bool {
        let Some(tx) = &self.tx else {
            return false;
        };
        if camera >= self.dirs.len() {
            return false;
        }
        let at = self.mapper.capture_instant(stamp, arrived);
        match tx.try_send(Job {
            camera,
            frame_index,
            stamp,
            at,
            frame,
        }) {
            Ok(()) => true,
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                if let Some(c) = self.counts.dropped.get(camera) {
                    c.fetch_add(1, Ordering::Relaxed);
                }
                false
            }
        }
    }

    /// What it has done so far.
    pub fn status(&self) -> RecordStatus {
        let c = &self.counts;
        RecordStatus {
            written: c
                .written
                .iter()
                .map(|v| v.load(Ordering::Relaxed))
                .collect(),
            dropped: c
                .dropped
                .iter()
                .map(|v| v.load(Ordering::Relaxed))
                .collect(),
            errors: c.errors.load(Ordering::Relaxed),
            last_error: c.last_error.lock().ok().and_then(|l| l.clone()),
        }
    }

    /// Writes the queued frames, then the `timestamps.txt` of each folder that got frames.
    pub fn finish(mut self) -> Result<RecordStatus, RecordError> {
        self.finish_in_place()
    }

    /// [`FrameRecorder::finish`] through a shared handle (frames offered later are refused);
    /// a second call writes nothing more.
    pub fn finish_in_place(&mut self) -> Result<RecordStatus, RecordError> {
        if self.tx.is_none() && self.thread.is_none() {
            return Ok(self.status());
        }
        self.tx = None;
        let written = match self.thread.take().map(|t| t.join()) {
            Some(Ok(w)) => w,
            Some(Err(_)) => return Err(RecordError::Writer("panicked".into())),
            None => Vec::new(),
        };
        let times = recording_seconds(&written, self.dirs.len());
        for (dir, t) in self.dirs.iter().zip(&times) {
            if t.is_empty() {
                // No frame: the folder stays free for the next recording.
                continue;
            }
            let mut text = String::new();
            for d in t {
                text.push_str(&format_timestamp(*d));
                text.push('\n');
            }
            let path = dir.join(TIMESTAMPS_FILE);
            std::fs::write(&path, text).map_err(|source| RecordError::Io { path, source })?;
        }
        Ok(self.status())
    }
}

impl Drop for FrameRecorder {
    /// A recording dropped unfinished (its run failed) is finished: what was written stays
    /// replayable.
    fn drop(&mut self) {
        let _ = self.finish_in_place();
    }
}

/// Each camera's capture times since the recording's origin (its earliest frame), in the
/// order written: from the stamps when all share one domain with a time, else from the
/// instants; never going backwards within a camera.
fn recording_seconds(written: &[Written], cameras: usize) -> Vec<Vec<Duration>> {
    let domain = written.first().map(|w| w.1.domain());
    let same_domain = written
        .iter()
        .all(|w| Some(w.1.domain()) == domain && w.1.time().is_some());
    let mut out = vec![Vec::new(); cameras];
    if same_domain {
        let origin = written
            .iter()
            .filter_map(|w| w.1.time())
            .min()
            .unwrap_or_default();
        for w in written {
            if let (Some(v), Some(t)) = (out.get_mut(w.0), w.1.time()) {
                v.push(t.saturating_sub(origin));
            }
        }
    } else if let Some(origin) = written.iter().map(|w| w.2).min() {
        for w in written {
            if let Some(v) = out.get_mut(w.0) {
                v.push(w.2.saturating_duration_since(origin));
            }
        }
    }
    for v in &mut out {
        for k in 1..v.len() {
            if v[k] < v[k - 1] {
                v[k] = v[k - 1];
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{decode_image, FrameSource, ImageFiles};

    /// A frame decoded from a JPEG is recorded as that JPEG, byte for byte, and replays with the
    /// same pixels and quantization tables; a frame whose pixels changed since is a PNG of them.
    #[test]
    fn a_jpeg_frame_is_recorded_as_its_own_jpeg() {
        let dir = std::env::temp_dir().join(format!("adis-record-jpeg-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let (w, h) = (64u32, 48u32);
        let rgb: Vec<u8> = (0..w * h)
            .flat_map(|i| {
                let (x, y) = ((i % w) as u8, (i / w) as u8);
                [
                    x.wrapping_mul(4),
                    y.wrapping_mul(5),
                    200u8.wrapping_sub(x ^ y),
                ]
            })
            .collect();
        // Coded by the image crate's encoder (a file as any tool writes it).
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 85)
            .encode(&rgb, w, h, image::ExtendedColorType::Rgb8)
            .unwrap();
        let live = Arc::new(decode_image(&jpeg).unwrap());
        assert_eq!(live.source_jpeg(), Some(&jpeg[..]));
        let mut edited = (*live).clone();
        edited.rgb_mut()[0] ^= 0xff;
        assert!(edited.source_jpeg().is_none());
        let mut rec = FrameRecorder::start_live(vec![dir.clone()], 4).unwrap();
        let t = |ms| CaptureStamp::Simulated(Duration::from_millis(ms));
        let now = Instant::now();
        assert!(rec.offer(0, 7, t(0), now, live.clone()));
        assert!(rec.offer(0, 8, t(33), now, Arc::new(edited.clone())));
        let status = rec.finish().unwrap();
        assert_eq!((status.written, status.errors), (vec![2], 0));
        assert_eq!(std::fs::read(dir.join("frame_00000007.jpg")).unwrap(), jpeg);
        assert!(!dir.join("frame_00000007.png").exists());
        // The folder replays as a `files` source: the JPEG as live, the PNG as edited.
        let mut files = ImageFiles::sequence(&dir).unwrap();
        let first = files.next_frame().unwrap().unwrap();
        assert_eq!(first.rgb(), live.rgb());
        assert_eq!(first.jpeg_chroma_quant(), live.jpeg_chroma_quant());
        assert_eq!(first.chroma_subsampling(), live.chroma_subsampling());
        let second = files.next_frame().unwrap().unwrap();
        assert_eq!(second.rgb(), edited.rgb());
        assert!(files.next_frame().unwrap().is_none());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn times_share_one_origin_across_cameras() {
        let base = Instant::now();
        let w = |c, ms: u64| {
            (
                c,
                CaptureStamp::Simulated(Duration::from_millis(1000 + ms)),
                base + Duration::from_millis(ms),
            )
        };
        let written = vec![w(0, 10), w(1, 0), w(0, 43), w(1, 40)];
        let t = recording_seconds(&written, 2);
        assert_eq!(
            t[0],
            vec![Duration::from_millis(10), Duration::from_millis(43)]
        );
        assert_eq!(t[1], vec![Duration::ZERO, Duration::from_millis(40)]);
        // Mixed domains: the instants.
        let mixed = vec![
            (0, CaptureStamp::Arrival, base + Duration::from_millis(5)),
            (
                1,
                CaptureStamp::Simulated(Duration::from_secs(9)),
                base + Duration::from_millis(7),
            ),
        ];
        let t = recording_seconds(&mixed, 2);
        assert_eq!(t[0], vec![Duration::ZERO]);
        assert_eq!(t[1], vec![Duration::from_millis(2)]);
    }
}
