//! Frames (8-bit RGB images) and the one trait every frame source implements: V4L2 webcams
//! ([`super::v4l`]), image files and sequences ([`ImageFiles`]) and the synthetic ceiling
//! camera ([`super::synthetic::SyntheticSource`]).
//!
//! Decoding is sans-IO: [`decode_image`], [`yuyv_to_frame`] and [`mjpeg_to_frame`] take bytes;
//! only [`ImageFiles`] and the V4L2 source touch the file system or a device.

use super::stamp::CaptureStamp;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// An 8-bit RGB image, rows top to bottom, 3 bytes per pixel, no padding.
/// Invariant: `rgb.len() == 3 * width_px * height_px`, both sides nonzero.
#[derive(Clone, PartialEq, Eq)]
pub struct Frame {
    width_px: u32,
    height_px: u32,
    rgb: Vec<u8>,
}

impl std::fmt::Debug for Frame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Frame({}x{} RGB)", self.width_px, self.height_px)
    }
}

/// Why bytes are not a frame.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FrameError {
    /// Width or height zero, or above 65536.
    #[error("bad frame size {width_px}x{height_px}")]
    BadSize {
        /// Width, px.
        width_px: u32,
        /// Height, px.
        height_px: u32,
    },
    /// The buffer does not hold exactly one frame of that size.
    #[error("frame buffer holds {got} bytes, {width_px}x{height_px} needs {needed}")]
    BadLength {
        /// Width, px.
        width_px: u32,
        /// Height, px.
        height_px: u32,
        /// Bytes needed.
        needed: usize,
        /// Bytes given.
        got: usize,
    },
    /// The image decoder refused the bytes (not an image, truncated, unsupported format).
    #[error("cannot decode image: {0}")]
    Decode(String),
    /// The image's header gives a size above the limit: refused before anything is decoded.
    #[error(
        "image is {width_px}x{height_px}: above the limit of {max_side_px} px a side ({max_alloc_mib} MiB decoded); refused before decoding"
    )]
    TooLarge {
        /// Width in the header, px.
        width_px: u32,
        /// Height in the header, px.
        height_px: u32,
        /// [`MAX_IMAGE_SIDE_PX`].
        max_side_px: u32,
        /// [`MAX_IMAGE_ALLOC_BYTES`] in MiB.
        max_alloc_mib: u64,
    },
    /// The file ends before the image does (a copy cut short, a frame lost part-way): its
    /// decoders would fill the missing part in silently.
    #[error("truncated {format}: {what}")]
    Truncated {
        /// "PNG" or "JPEG".
        format: &'static str,
        /// What is missing.
        what: &'static str,
    },
}

/// The largest image side decoded, px (a 4K webcam is 3840x2160).
pub const MAX_IMAGE_SIDE_PX: u32 = 8192;
/// The most the decoder may allocate for one image, bytes.
pub const MAX_IMAGE_ALLOC_BYTES: u64 = 512 << 20;

/// Why a frame source could not give a frame.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SourceError {
    /// Reading a file failed.
    #[error("{path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A file or device frame did not decode.
    #[error("{what}")]
    Frame {
        /// The file or device.
        what: String,
        /// Why.
        source: FrameError,
    },
    /// A recording's `timestamps.txt` cannot be used (malformed, a count mismatch, times that
    /// go backwards): the source does not open.
    #[error("{path}: {source}")]
    Timestamps {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        source: super::stamp::TimestampsError,
    },
    /// The capture device could not be opened or configured, or stopped streaming.
    #[error("{device}: {reason}")]
    Device {
        /// The device path.
        device: String,
        /// What failed.
        reason: String,
    },
}

impl Frame {
    /// A frame from packed RGB bytes.
    pub fn from_rgb(width_px: u32, height_px: u32, rgb: Vec<u8>) -> Result<Frame, FrameError> {
        let needed = checked_len(width_px, height_px)?;
        if rgb.len() != needed {
            return Err(FrameError::BadLength {
                width_px,
                height_px,
                needed,
                got: rgb.len(),
            });
        }
        Ok(Frame {
            width_px,
            height_px,
            rgb,
        })
    }

    /// A frame of one colour.
    pub fn filled(width_px: u32, height_px: u32, rgb: [u8; 3]) -> Result<Frame, FrameError> {
        let n = checked_len(width_px, height_px)?;
        let mut v = Vec::with_capacity(n);
        for _ in 0..n / 3 {
            v.extend_from_slice(&rgb);
        }
        Frame::from_rgb(width_px, height_px, v)
    }

    /// Width, px.
    pub fn width_px(&self) -> u32 {
        self.width_px
    }

    /// Height, px.
    pub fn height_px(&self) -> u32 {
        self.height_px
    }

    /// Packed RGB bytes.
    pub fn rgb(&self) -> &[u8] {
        &self.rgb
    }

    /// Mutable packed RGB bytes (the length cannot change).
    pub fn rgb_mut(&mut self) -> &mut [u8] {
        &mut self.rgb
    }

    /// The pixel at (x, y), if inside.
    pub fn pixel(&self, x: u32, y: u32) -> Option<[u8; 3]> {
        if x >= self.width_px || y >= self.height_px {
            return None;
        }
        let i = 3 * (y as usize * self.width_px as usize + x as usize);
        Some([self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]])
    }

    /// Encodes as PNG.
    pub fn to_png(&self) -> Result<Vec<u8>, FrameError> {
        let mut out = std::io::Cursor::new(Vec::new());
        image::write_buffer_with_format(
            &mut out,
            &self.rgb,
            self.width_px,
            self.height_px,
            image::ExtendedColorType::Rgb8,
            image::ImageFormat::Png,
        )
        .map_err(|e| FrameError::Decode(e.to_string()))?;
        Ok(out.into_inner())
    }
}

fn checked_len(width_px: u32, height_px: u32) -> Result<usize, FrameError> {
    if width_px == 0 || height_px == 0 || width_px > 65_536 || height_px > 65_536 {
        return Err(FrameError::BadSize {
            width_px,
            height_px,
        });
    }
    Ok(3 * width_px as usize * height_px as usize)
}

/// Decodes a PNG or JPEG file's bytes (any colour type: converted to RGB8). The size in the
/// header is checked first ([`MAX_IMAGE_SIDE_PX`]; the decoder is also held to
/// [`MAX_IMAGE_ALLOC_BYTES`]), and a file cut short (a PNG without its IEND chunk, a JPEG
/// without its end-of-image marker) is refused rather than decoded with its end filled in.
pub fn decode_image(bytes: &[u8]) -> Result<Frame, FrameError> {
    decode_limited(bytes, None)
}

/// Decodes one MJPEG frame (a JPEG image) as webcams send it, with [`decode_image`]'s checks.
pub fn mjpeg_to_frame(bytes: &[u8]) -> Result<Frame, FrameError> {
    decode_limited(bytes, Some(image::ImageFormat::Jpeg))
}

fn decode_limited(bytes: &[u8], format: Option<image::ImageFormat>) -> Result<Frame, FrameError> {
    let decode_err = |e: image::ImageError| FrameError::Decode(e.to_string());
    let reader = || -> Result<image::ImageReader<std::io::Cursor<&[u8]>>, FrameError> {
        let r = image::ImageReader::new(std::io::Cursor::new(bytes));
        match format {
            Some(f) => {
                let mut r = r;
                r.set_format(f);
                Ok(r)
            }
            None => r
                .with_guessed_format()
                .map_err(|e| FrameError::Decode(e.to_string())),
        }
    };
    let r = reader()?;
    let fmt = r.format();
    // The header only: no pixel is decoded before the size is known to be acceptable.
    let (w, h) = r.into_dimensions().map_err(decode_err)?;
    if w > MAX_IMAGE_SIDE_PX
        || h > MAX_IMAGE_SIDE_PX
        || 4 * u64::from(w) * u64::from(h) > MAX_IMAGE_ALLOC_BYTES
    {
        return Err(FrameError::TooLarge {
            width_px: w,
            height_px: h,
            max_side_px: MAX_IMAGE_SIDE_PX,
            max_alloc_mib: MAX_IMAGE_ALLOC_BYTES >> 20,
        });
    }
    match fmt {
        Some(image::ImageFormat::Png) if !png_is_complete(bytes) => {
            return Err(FrameError::Truncated {
                format: "PNG",
                what: "no IEND chunk at its end (the file was cut short)",
            })
        }
        Some(image::ImageFormat::Jpeg) if !jpeg_is_complete(bytes) => {
            return Err(FrameError::Truncated {
                format: "JPEG",
                what: "no end-of-image marker (FF D9) at its end (the file was cut short)",
            })
        }
        _ => {}
    }
    let mut r = reader()?;
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_IMAGE_SIDE_PX);
    limits.max_image_height = Some(MAX_IMAGE_SIDE_PX);
    limits.max_alloc = Some(MAX_IMAGE_ALLOC_BYTES);
    r.limits(limits);
    let img = r.decode().map_err(decode_err)?;
    let rgb = img.to_rgb8();
    let (w, h) = rgb.dimensions();
    Frame::from_rgb(w, h, rgb.into_raw())
}

/// Whether a PNG ends with its IEND chunk (trailing zero padding allowed).
fn png_is_complete(bytes: &[u8]) -> bool {
    let end = bytes.iter().rposition(|&b| b != 0).map_or(0, |i| i + 1);
    bytes[..end].ends_with(&[b'I', b'E', b'N', b'D', 0xAE, 0x42, 0x60, 0x82])
}

/// Whether a JPEG ends with its end-of-image marker (trailing zero padding allowed, as some
/// webcams pad their MJPEG frames).
fn jpeg_is_complete(bytes: &[u8]) -> bool {
    let end = bytes.iter().rposition(|&b| b != 0).map_or(0, |i| i + 1);
    bytes[..end].ends_with(&[0xFF, 0xD9])
}

/// Converts a packed YUYV 4:2:2 frame (BT.601, limited range, as UVC webcams send) to RGB.
/// Width must be even.
pub fn yuyv_to_frame(width_px: u32, height_px: u32, yuyv: &[u8]) -> Result<Frame, FrameError> {
    let n_rgb = checked_len(width_px, height_px)?;
    if width_px % 2 != 0 {
        return Err(FrameError::BadSize {
            width_px,
            height_px,
        });
    }
    let needed = 2 * width_px as usize * height_px as usize;
    // Drivers may pad the buffer; a short one is an error.
    if yuyv.len() < needed {
        return Err(FrameError::BadLength {
            width_px,
            height_px,
            needed,
            got: yuyv.len(),
        });
    }
    let mut rgb = vec![0u8; n_rgb];
    for (src, dst) in yuyv[..needed].chunks_exact(4).zip(rgb.chunks_exact_mut(6)) {
        let (y0, u, y1, v) = (src[0], src[1], src[2], src[3]);
        let d = i32::from(u) - 128;
        let e = i32::from(v) - 128;
        for (k, y) in [y0, y1].into_iter().enumerate() {
            let c = 298 * (i32::from(y) - 16);
            let r = (c + 409 * e + 128) >> 8;
            let g = (c - 100 * d - 208 * e + 128) >> 8;
            let b = (c + 516 * d + 128) >> 8;
            dst[3 * k] = r.clamp(0, 255) as u8;
            dst[3 * k + 1] = g.clamp(0, 255) as u8;
            dst[3 * k + 2] = b.clamp(0, 255) as u8;
        }
    }
    Frame::from_rgb(width_px, height_px, rgb)
}

/// Anything that yields frames: a webcam, image files, the synthetic camera.
pub trait FrameSource {
    /// The next frame; `Ok(None)` at the end of a finite source.
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError>;
    /// What this source is, for messages ("/dev/video0 640x480 MJPG", "frame_0001.png").
    fn describe(&self) -> String;
    /// A name for the frame the next call returns (a file name), if the source has one.
    fn next_name(&self) -> Option<String> {
        None
    }
    /// The depth image registered to the frame the last call returned, for RGB-D sources
    /// (a Kinect, recorded RGB-D pairs, the synthetic Kinect); taken once.
    fn take_depth(&mut self) -> Option<super::depth::DepthFrame> {
        None
    }
    /// The source's own number of the frame the last call returned (file index in file-name
    /// order, device sequence) and its capture time; `None`: the source knows neither (the
    /// capture thread then counts frames and stamps them [`CaptureStamp::Arrival`]).
    fn last_capture(&self) -> Option<(u64, CaptureStamp)> {
        None
    }
    /// Whether the source replays a recording (its frames wait for their time on the shared
    /// replay clock, [`super::replay`], instead of being paced by the source).
    fn is_recording(&self) -> bool {
        false
    }
    /// A recording's time of the frame the next call returns (`None` at its end, and for
    /// sources that are not recordings).
    fn next_recording_time(&self) -> Option<Duration> {
        None
    }
}

/// Reads and decodes one image file.
pub fn read_image(path: &Path) -> Result<Frame, SourceError> {
    let bytes = std::fs::read(path).map_err(|source| SourceError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    decode_image(&bytes).map_err(|source| SourceError::Frame {
        what: path.display().to_string(),
        source,
    })
}

/// Image files (PNG, JPEG) read in order: a list of files, or every image in a directory
/// sorted by name (an image sequence).
#[derive(Debug, Clone)]
pub struct ImageFiles {
    paths: Vec<PathBuf>,
    next: usize,
}

impl ImageFiles {
    /// The given files, in order.
    pub fn new(paths: Vec<PathBuf>) -> ImageFiles {
        ImageFiles { paths, next: 0 }
    }

    /// Every `.png`, `.jpg`, `.jpeg` in `dir`, sorted by file name.
    pub fn sequence(dir: &Path) -> Result<ImageFiles, SourceError> {
        let io = |source| SourceError::Io {
            path: dir.to_path_buf(),
            source,
        };
        let mut paths = Vec::new();
        for entry in std::fs::read_dir(dir).map_err(io)? {
            let p = entry.map_err(io)?.path();
            let ext = p
                .extension()
                .and_then(|e| e.to_str())
                .map(str::to_ascii_lowercase);
            if matches!(ext.as_deref(), Some("png" | "jpg" | "jpeg")) {
                paths.push(p);
            }
        }
        paths.sort();
        Ok(ImageFiles::new(paths))
    }

    /// The files, in order.
    pub fn paths(&self) -> &[PathBuf] {
        &self.paths
    }
}

impl FrameSource for ImageFiles {
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        let Some(path) = self.paths.get(self.next).cloned() else {
            return Ok(None);
        };
        self.next += 1;
        read_image(&path).map(Some)
    }

    fn next_name(&self) -> Option<String> {
        self.paths.get(self.next).map(|p| p.display().to_string())
    }

    fn describe(&self) -> String {
        match self.paths.len() {
            1 => self.paths[0].display().to_string(),
            n => format!("{n} image files"),
        }
    }
}

/// The images a `files` source plays: the PNG/JPEG sequence of a folder, or one file. The error
/// says what is wrong in the words of the lab and camera files (`files: ...`).
pub fn image_paths(p: &Path) -> Result<Vec<PathBuf>, String> {
    let paths = if p.is_dir() {
        ImageFiles::sequence(p)
            .map_err(|e| format!("files: {e}"))?
            .paths()
            .to_vec()
    } else if p.is_file() {
        vec![p.to_path_buf()]
    } else {
        return Err(format!("files: {} does not exist", p.display()));
    };
    if paths.is_empty() {
        return Err(format!("files: no .png or .jpg images in {}", p.display()));
    }
    Ok(paths)
}
