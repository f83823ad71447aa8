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
///
/// A frame decoded from a format that stores colour at a lower resolution than brightness
/// ([`yuyv_to_frame`], [`mjpeg_to_frame_with_chroma_grid`]) also carries its [`ChromaGrid`]:
/// the colour as the camera measured it, one sample per chroma block, which
/// [`super::detect::Detector::detect_on_chroma_grid`] thresholds instead of the interpolated
/// full-resolution colour.
#[derive(Clone, PartialEq, Eq)]
pub struct Frame {
    width_px: u32,
    height_px: u32,
    rgb: Vec<u8>,
    chroma: Option<Box<ChromaGrid>>,
    /// Pixels per chroma sample across and down of the format the frame was decoded from.
    subsampling: Option<(u8, u8)>,
    /// A JPEG's quantization tables of Cb and Cr (natural order), from its header.
    chroma_quant: Option<Box<JpegChromaQuant>>,
    /// The JPEG the pixels were decoded from, whole, while they are unchanged: what a recording
    /// writes instead of re-encoding them ([`Frame::source_jpeg`]).
    source_jpeg: Option<std::sync::Arc<[u8]>>,
}

/// The quantization tables a JPEG's two chroma components were coded with, in natural (row
/// major) order, one step per DCT coefficient: what [`super::detect::Detector::detect`] needs
/// to model how the file's coding moved a small marker's chroma.
pub type JpegChromaQuant = [[u16; 64]; 2];

/// The colour of a chroma-subsampled frame at its chroma resolution: one RGB sample per block
/// of `sub_x_px` x `sub_y_px` pixels, made of the block's mean luma and the block's own chroma
/// sample (block-centred siting, as JPEG's JFIF and the pair average of YUYV). Blocks cut by the
/// right or bottom edge average the pixels they have.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChromaGrid {
    sub_x_px: u8,
    sub_y_px: u8,
    samples: Frame,
}

impl ChromaGrid {
    /// Pixels per chroma sample across (1 or 2).
    pub fn sub_x_px(&self) -> u8 {
        self.sub_x_px
    }

    /// Pixels per chroma sample down (1 or 2).
    pub fn sub_y_px(&self) -> u8 {
        self.sub_y_px
    }

    /// The samples, as an RGB image of `ceil(width / sub_x)` x `ceil(height / sub_y)`.
    pub fn samples(&self) -> &Frame {
        &self.samples
    }

    /// The grid of `frame` for subsampling `sub_x_px` x `sub_y_px`, each sample the mean RGB of
    /// its block (RGB is linear in Y, Cb, Cr, so this is the block's mean luma with its mean
    /// chroma: for a decoded JPEG, the chroma sample the encoder stored, smoothed by the
    /// decoder's upsampling). `None` unless both factors are 1 or 2 and one of them is 2.
    pub fn block_means(frame: &Frame, sub_x_px: u8, sub_y_px: u8) -> Option<ChromaGrid> {
        if !matches!((sub_x_px, sub_y_px), (2, 1) | (1, 2) | (2, 2)) {
            return None;
        }
        let (w, h) = (frame.width_px as usize, frame.height_px as usize);
        let (sx, sy) = (usize::from(sub_x_px), usize::from(sub_y_px));
        let (cw, ch) = (w.div_ceil(sx), h.div_ceil(sy));
        let mut out = vec![0u8; 3 * cw * ch];
        let mut acc = vec![0u32; 4 * cw];
        for cy in 0..ch {
            acc.fill(0);
            for y in cy * sy..((cy + 1) * sy).min(h) {
                let row = &frame.rgb[3 * y * w..3 * (y + 1) * w];
                for (x, px) in row.chunks_exact(3).enumerate() {
                    let a = &mut acc[4 * (x / sx)..4 * (x / sx) + 4];
                    a[0] += u32::from(px[0]);
                    a[1] += u32::from(px[1]);
                    a[2] += u32::from(px[2]);
                    a[3] += 1;
                }
            }
            for (a, o) in acc
                .chunks_exact(4)
                .zip(out[3 * cy * cw..3 * (cy + 1) * cw].chunks_exact_mut(3))
            {
                let n = a[3].max(1);
                for k in 0..3 {
                    o[k] = ((a[k] + n / 2) / n) as u8;
                }
            }
        }
        let samples = Frame::from_rgb(cw as u32, ch as u32, out).ok()?;
        Some(ChromaGrid {
            sub_x_px,
            sub_y_px,
            samples,
        })
    }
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
            chroma: None,
            subsampling: None,
            chroma_quant: None,
            source_jpeg: None,
        })
    }

    /// The frame with its colour's chroma grid (see [`ChromaGrid`]).
    pub fn with_chroma(mut self, grid: ChromaGrid) -> Frame {
        self.subsampling = Some((grid.sub_x_px, grid.sub_y_px));
        self.chroma = Some(Box::new(grid));
        self
    }

    /// The frame without its chroma grid: the detector then thresholds every pixel's colour
    /// (the frame keeps its [`Frame::chroma_subsampling`]).
    pub fn without_chroma(mut self) -> Frame {
        self.chroma = None;
        self
    }

    /// The frame, said to be decoded from a format of `sub_x_px` x `sub_y_px` pixels per chroma
    /// sample (what [`mjpeg_to_frame`] reads from the JPEG's header).
    pub fn with_chroma_subsampling(mut self, sub_x_px: u8, sub_y_px: u8) -> Frame {
        self.subsampling = Some((sub_x_px, sub_y_px));
        self
    }

    /// Pixels per chroma sample across and down of the format the frame was decoded from ((2, 2)
    /// for a 4:2:0 JPEG, (2, 1) for YUYV), if known. The detector refines the centres of a
    /// 4:2:0 frame's markers on luma ([`super::detect::Detector::detect`]).
    pub fn chroma_subsampling(&self) -> Option<(u8, u8)> {
        self.subsampling
    }

    /// The frame, said to be decoded from a JPEG whose chroma was quantized with `tables` (what
    /// [`mjpeg_to_frame`] reads from the header: [`jpeg_chroma_quant_tables`]).
    pub fn with_jpeg_chroma_quant(mut self, tables: JpegChromaQuant) -> Frame {
        self.chroma_quant = Some(Box::new(tables));
        self
    }

    /// The quantization tables of the JPEG the frame was decoded from, for its Cb and Cr, if
    /// known.
    pub fn jpeg_chroma_quant(&self) -> Option<&JpegChromaQuant> {
        self.chroma_quant.as_deref()
    }

    /// The JPEG file or MJPEG frame these pixels were decoded from, byte for byte, if they were
    /// decoded from one ([`mjpeg_to_frame`], [`decode_image`]) and not changed since
    /// ([`Frame::rgb_mut`] drops it). A recording writes it as it is (`frame_NNNNNNNN.jpg`):
    /// the replay then decodes the same pixels with the same chroma subsampling and
    /// quantization tables as the live camera did, where a PNG of the decoded pixels would lose
    /// them (and costs an encoding).
    pub fn source_jpeg(&self) -> Option<&[u8]> {
        self.source_jpeg.as_deref()
    }

    /// The colour at the camera's chroma resolution, for frames decoded from subsampled
    /// formats.
    pub fn chroma_grid(&self) -> Option<&ChromaGrid> {
        self.chroma.as_deref()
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

    /// Mutable packed RGB bytes (the length cannot change). Drops the chroma grid and the
    /// source JPEG, which would no longer describe the pixels.
    pub fn rgb_mut(&mut self) -> &mut [u8] {
        self.chroma = None;
        self.subsampling = None;
        self.chroma_quant = None;
        self.source_jpeg = None;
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
    if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        return mjpeg_to_frame(bytes);
    }
    decode_limited(bytes, None)
}

/// Decodes one MJPEG frame (a JPEG image) as webcams send it, with [`decode_image`]'s checks:
/// the header's size first, then the end-of-image marker, then the pixels (zune-jpeg, straight
/// to RGB). No chroma grid: see [`mjpeg_to_frame_with_chroma_grid`].
pub fn mjpeg_to_frame(bytes: &[u8]) -> Result<Frame, FrameError> {
    mjpeg_decode(bytes, false)
}

/// [`mjpeg_to_frame`], and a 4:2:0 or 4:2:2 frame also carries its [`ChromaGrid`] (for
/// [`super::detect::Detector::detect_on_chroma_grid`]; it costs a pass over the frame).
pub fn mjpeg_to_frame_with_chroma_grid(bytes: &[u8]) -> Result<Frame, FrameError> {
    mjpeg_decode(bytes, true)
}

fn mjpeg_decode(bytes: &[u8], with_grid: bool) -> Result<Frame, FrameError> {
    use zune_core::bytestream::ZCursor;
    use zune_core::colorspace::ColorSpace;
    use zune_core::options::DecoderOptions;
    let opts = DecoderOptions::default()
        .set_strict_mode(false)
        .set_max_width(usize::MAX)
        .set_max_height(usize::MAX)
        .jpeg_set_out_colorspace(ColorSpace::RGB);
    let mut dec = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(bytes), opts);
    let decode_err = |e: zune_jpeg::errors::DecodeErrors| FrameError::Decode(e.to_string());
    dec.decode_headers().map_err(decode_err)?;
    let info = dec
        .info()
        .ok_or_else(|| FrameError::Decode("JPEG header not decoded".into()))?;
    let (w, h) = (u32::from(info.width), u32::from(info.height));
    check_decoded_size(w, h)?;
    if !jpeg_is_complete(bytes) {
        return Err(FrameError::Truncated {
            format: "JPEG",
            what: "no end-of-image marker (FF D9) at its end (the file was cut short)",
        });
    }
    if !matches!(
        dec.input_colorspace(),
        Some(ColorSpace::YCbCr | ColorSpace::Luma)
    ) {
        // CMYK, YCCK, RGB-coded JPEGs: the image crate's conversions.
        return decode_limited(bytes, Some(image::ImageFormat::Jpeg));
    }
    let rgb = dec.decode().map_err(decode_err)?;
    let subsampling = jpeg_chroma_subsampling(bytes);
    let mut frame = Frame::from_rgb(w, h, rgb)?;
    frame.subsampling = subsampling;
    frame.chroma_quant = jpeg_chroma_quant_tables(bytes).map(Box::new);
    frame.source_jpeg = Some(std::sync::Arc::from(bytes));
    if !with_grid {
        return Ok(frame);
    }
    let grid = subsampling.and_then(|(sx, sy)| ChromaGrid::block_means(&frame, sx, sy));
    Ok(match grid {
        Some(g) => frame.with_chroma(g),
        None => frame,
    })
}

/// Decodes a JPEG with the `image` crate, as ADIS did before [`mjpeg_to_frame`] used zune-jpeg
/// directly (kept for comparisons; no chroma grid).
pub fn jpeg_to_frame_image_crate(bytes: &[u8]) -> Result<Frame, FrameError> {
    decode_limited(bytes, Some(image::ImageFormat::Jpeg))
}

fn check_decoded_size(w: u32, h: u32) -> Result<(), FrameError> {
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
    Ok(())
}

/// A JPEG's chroma subsampling from its start-of-frame header: `(sub_x, sub_y)`, pixels per
/// chroma sample across and down ((2, 2) for 4:2:0, (2, 1) for 4:2:2, (1, 1) for 4:4:4).
/// `None` when no frame header comes before the scan, the image has not three components, the
/// two chroma components differ, or luma is not the most sampled component. Never panics; each
/// step moves forward, so it ends.
pub fn jpeg_chroma_subsampling(bytes: &[u8]) -> Option<(u8, u8)> {
    let mut out = None;
    walk_jpeg_header(bytes, |marker, seg| {
        if !is_start_of_frame(marker) {
            return true;
        }
        out = (|| {
            // Precision, height, width, component count, then (id, HV, table) per component.
            if *seg.get(5)? != 3 {
                return None;
            }
            let hv = |k: usize| seg.get(7 + 3 * k).map(|b| (b >> 4, b & 15));
            let ((h0, v0), (h1, v1), (h2, v2)) = (hv(0)?, hv(1)?, hv(2)?);
            if (h1, v1) != (h2, v2) || h1 == 0 || v1 == 0 || h0 < h1 || v0 < v1 {
                return None;
            }
            if h0 % h1 != 0 || v0 % v1 != 0 {
                return None;
            }
            Some((h0 / h1, v0 / v1))
        })();
        false
    })?;
    out
}

/// Whether `marker` starts a frame header (SOF0-SOF15 but DHT, JPG and DAC).
fn is_start_of_frame(marker: u8) -> bool {
    matches!(marker, 0xC0..=0xCF) && !matches!(marker, 0xC4 | 0xC8 | 0xCC)
}

/// Walks the marker segments of a JPEG's header from its SOI to its first scan, giving each
/// segment's marker and payload to `visit` until it returns `false`. `None` when the bytes do
/// not start with SOI, a segment is cut short or has no length, an SOI or EOI comes before the
/// scan, or the bytes end first. Never panics; each step moves forward, so it ends.
fn walk_jpeg_header(bytes: &[u8], mut visit: impl FnMut(u8, &[u8]) -> bool) -> Option<()> {
    if bytes.get(..2)? != [0xFF, 0xD8] {
        return None;
    }
    let mut i = 2usize;
    loop {
        if *bytes.get(i)? != 0xFF {
            return None;
        }
        let marker = *bytes.get(i + 1)?;
        i += 2;
        match marker {
            // Fill byte: the marker follows.
            0xFF => {
                i -= 1;
                continue;
            }
            0x01 | 0xD0..=0xD7 => continue,
            0xD8 | 0xD9 => return None,
            0xDA => return Some(()),
            _ => {}
        }
        let len = usize::from(u16::from_be_bytes([*bytes.get(i)?, *bytes.get(i + 1)?]));
        if len < 2 {
            return None;
        }
        let seg = bytes.get(i + 2..i + len)?;
        if !visit(marker, seg) {
            return Some(());
        }
        i += len;
    }
}

/// The quantization tables of a JPEG's Cb and Cr components (the second and third of its
/// frame header), in natural order: read from the DQT segments before the first scan, 8- or
/// 16-bit steps. `None` when the header is not that of a three-component JPEG, a component
/// names a table that was not defined, a step is 0, or the header is cut before its scan.
/// Never panics.
pub fn jpeg_chroma_quant_tables(bytes: &[u8]) -> Option<JpegChromaQuant> {
    /// The zig-zag order: the natural index of the k-th coefficient stored.
    const ZIGZAG: [u8; 64] = [
        0, 1, 8, 16, 9, 2, 3, 10, 17, 24, 32, 25, 18, 11, 4, 5, 12, 19, 26, 33, 40, 48, 41, 34, 27,
        20, 13, 6, 7, 14, 21, 28, 35, 42, 49, 56, 57, 50, 43, 36, 29, 22, 15, 23, 30, 37, 44, 51,
        58, 59, 52, 45, 38, 31, 39, 46, 53, 60, 61, 54, 47, 55, 62, 63,
    ];
    /// The tables of one DQT segment into `tables`; `None` if it is malformed.
    fn read_dqt(seg: &[u8], tables: &mut [Option<[u16; 64]>; 4]) -> Option<()> {
        let mut j = 0;
        while j < seg.len() {
            let (pq, tq) = (seg[j] >> 4, usize::from(seg[j] & 15));
            j += 1;
            let wide = match pq {
                0 => false,
                1 => true,
                _ => return None,
            };
            let n = if wide { 128 } else { 64 };
            let raw = seg.get(j..j + n)?;
            let mut t = [0u16; 64];
            for (k, &nat) in ZIGZAG.iter().enumerate() {
                t[usize::from(nat)] = if wide {
                    u16::from_be_bytes([raw[2 * k], raw[2 * k + 1]])
                } else {
                    u16::from(raw[k])
                };
            }
            *tables.get_mut(tq)? = Some(t);
            j += n;
        }
        Some(())
    }
    let mut tables: [Option<[u16; 64]>; 4] = [None; 4];
    let mut components: Option<[u8; 2]> = None;
    let mut malformed = false;
    walk_jpeg_header(bytes, |marker, seg| {
        if marker == 0xDB {
            malformed = read_dqt(seg, &mut tables).is_none();
        } else if is_start_of_frame(marker) {
            match (seg.get(5), seg.get(6 + 3 + 2), seg.get(6 + 6 + 2)) {
                (Some(&3), Some(&cb), Some(&cr)) => components = Some([cb, cr]),
                _ => malformed = true,
            }
        }
        !malformed
    })?;
    if malformed {
        return None;
    }
    let [cb, cr] = components?;
    let table = |tq: u8| {
        let t = (*tables.get(usize::from(tq))?)?;
        t.iter().all(|&q| q > 0).then_some(t)
    };
    Some([table(cb)?, table(cr)?])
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
    check_decoded_size(w, h)?;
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
    // The chroma grid: each pair's own U and V with the pair's mean luma.
    let mut grid = vec![0u8; n_rgb / 2];
    for (src, dst) in yuyv[..needed].chunks_exact(4).zip(grid.chunks_exact_mut(3)) {
        let y = (u32::from(src[0]) + u32::from(src[2])).div_ceil(2) as u8;
        dst.copy_from_slice(&yuv601_limited_to_rgb(y, src[1], src[3]));
    }
    let samples = Frame::from_rgb(width_px / 2, height_px, grid)?;
    Ok(
        Frame::from_rgb(width_px, height_px, rgb)?.with_chroma(ChromaGrid {
            sub_x_px: 2,
            sub_y_px: 1,
            samples,
        }),
    )
}

/// One BT.601 limited-range YCbCr colour to RGB (the integer formula of [`yuyv_to_frame`]).
fn yuv601_limited_to_rgb(y: u8, u: u8, v: u8) -> [u8; 3] {
    let d = i32::from(u) - 128;
    let e = i32::from(v) - 128;
    let c = 298 * (i32::from(y) - 16);
    let r = (c + 409 * e + 128) >> 8;
    let g = (c - 100 * d - 208 * e + 128) >> 8;
    let b = (c + 516 * d + 128) >> 8;
    [
        r.clamp(0, 255) as u8,
        g.clamp(0, 255) as u8,
        b.clamp(0, 255) as u8,
    ]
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
