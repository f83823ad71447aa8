//! Property tests of every vision parser: the camera file, the pattern file, the scenario file
//! and image decoding. No input panics; valid files round-trip; damaged ones are refused with a
//! typed error.
use adis_vision::calib::Pattern;
use adis_vision::frame::{
    decode_image, jpeg_chroma_quant_tables, jpeg_chroma_subsampling, yuyv_to_frame,
};
use adis_vision::synthetic::{webcam_lens, Rig, Scenario};
use adis_vision::{Camera, CameraFileError, Distortion, Intrinsics, Lens};
use proptest::prelude::*;

fn camera_strategy() -> impl Strategy<Value = Camera> {
    (
        (16u32..4000, 16u32..4000),
        (
            100.0f64..3000.0,
            100.0f64..3000.0,
            -50.0f64..2000.0,
            -50.0f64..2000.0,
        ),
        prop::array::uniform5(-1.0f64..1.0),
        (
            -0.5f64..0.5,
            -0.5f64..0.5,
            0.0f64..std::f64::consts::TAU,
            1.0f64..10.0,
        ),
    )
        .prop_map(|((w, h), (fx, fy, cx, cy), d, (tu, tv, yaw, height))| {
            let lens = Lens {
                width_px: w,
                height_px: h,
                intrinsics: Intrinsics {
                    fx_px: fx,
                    fy_px: fy,
                    cx_px: cx,
                    cy_px: cy,
                },
                distortion: Distortion {
                    k1: d[0],
                    k2: d[1],
                    p1: d[2] / 10.0,
                    p2: d[3] / 10.0,
                    k3: d[4],
                },
            };
            let rig = Rig::ceiling(lens, [0.3, -0.2, height], yaw, tu, tv);
            Camera::new(lens, rig.floor_homography(), None).expect("a valid camera")
        })
}

fn valid_camera_text() -> String {
    let rig = Rig::ceiling(webcam_lens(), [0.0, 0.0, 4.0], 0.01, 0.0, 0.0);
    Camera::new(rig.lens, rig.floor_homography(), None)
        .unwrap()
        .to_toml()
}

/// A JPEG's start: SOI, `app` APPn segments of random bytes, then a baseline SOF0 of three
/// components sampled (h0, v0), (h1, v1), (h1, v1).
fn jpeg_head(app: &[Vec<u8>], h0: u8, v0: u8, h1: u8, v1: u8) -> Vec<u8> {
    let mut b = vec![0xFF, 0xD8];
    for (k, seg) in app.iter().enumerate() {
        b.extend_from_slice(&[0xFF, 0xE0 + (k % 16) as u8]);
        b.extend_from_slice(&((seg.len() + 2) as u16).to_be_bytes());
        b.extend_from_slice(seg);
    }
    b.extend_from_slice(&[0xFF, 0xC0, 0, 17, 8, 1, 0xE0, 2, 0x80, 3]);
    b.extend_from_slice(&[
        1,
        (h0 << 4) | v0,
        0,
        2,
        (h1 << 4) | v1,
        1,
        3,
        (h1 << 4) | v1,
        1,
    ]);
    b.extend_from_slice(&[0xFF, 0xDA]);
    b
}

/// JPEG's zig-zag order: the natural index of the k-th stored coefficient (ITU T.81 figure 5).
const ZIGZAG: [usize; 64] = [
    0, 1, 8, 16, 9, 2, 3, 10, 17, 24, 32, 25, 18, 11, 4, 5, 12, 19, 26, 33, 40, 48, 41, 34, 27, 20,
    13, 6, 7, 14, 21, 28, 35, 42, 49, 56, 57, 50, 43, 36, 29, 22, 15, 23, 30, 37, 44, 51, 58, 59,
    52, 45, 38, 31, 39, 46, 53, 60, 61, 54, 47, 55, 62, 63,
];

/// A JPEG header with quantization tables `tables` (natural order; 16-bit steps where `wide`),
/// defined in one DQT segment each, then a frame header whose Cb and Cr use tables `cb` and `cr`.
fn jpeg_with_tables(tables: &[([u16; 64], bool)], cb: u8, cr: u8) -> Vec<u8> {
    let mut b = vec![0xFF, 0xD8];
    for (id, (t, wide)) in tables.iter().enumerate() {
        let mut seg = vec![(u8::from(*wide) << 4) | id as u8];
        for &nat in &ZIGZAG {
            if *wide {
                seg.extend_from_slice(&t[nat].to_be_bytes());
            } else {
                seg.push(t[nat] as u8);
            }
        }
        b.extend_from_slice(&[0xFF, 0xDB]);
        b.extend_from_slice(&((seg.len() + 2) as u16).to_be_bytes());
        b.extend_from_slice(&seg);
    }
    b.extend_from_slice(&[0xFF, 0xC0, 0, 17, 8, 1, 0xE0, 2, 0x80, 3]);
    b.extend_from_slice(&[1, 0x22, 0, 2, 0x11, cb, 3, 0x11, cr]);
    b.extend_from_slice(&[0xFF, 0xDA]);
    b
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn jpeg_chroma_tables_are_read_in_natural_order(
        raw in prop::collection::vec((prop::collection::vec(1u16..=u16::MAX, 64), any::<bool>()), 1..4),
        (cb, cr) in (0u8..4, 0u8..4),
        cut in any::<prop::sample::Index>(),
    ) {
        let tables: Vec<([u16; 64], bool)> = raw
            .iter()
            .map(|(v, wide)| {
                let mut t = [0u16; 64];
                for (k, q) in v.iter().enumerate() {
                    t[k] = if *wide { *q } else { (*q % 255) + 1 };
                }
                (t, *wide)
            })
            .collect();
        let b = jpeg_with_tables(&tables, cb, cr);
        let expect = (usize::from(cb.max(cr)) < tables.len())
            .then(|| [tables[usize::from(cb)].0, tables[usize::from(cr)].0]);
        prop_assert_eq!(jpeg_chroma_quant_tables(&b), expect);
        // Cut anywhere before its scan: no answer, no panic.
        let n = cut.index(b.len() - 2);
        prop_assert_eq!(jpeg_chroma_quant_tables(&b[..n]), None);
    }

    #[test]
    fn any_bytes_after_soi_do_not_panic_the_table_reader(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
        let mut b = vec![0xFF, 0xD8];
        b.extend_from_slice(&bytes);
        if let Some(t) = jpeg_chroma_quant_tables(&b) {
            prop_assert!(t.iter().flatten().all(|&q| q > 0));
        }
    }

    #[test]
    fn jpeg_subsampling_is_read_from_the_frame_header(
        app in prop::collection::vec(prop::collection::vec(any::<u8>(), 0..300), 0..4),
        (h0, v0, h1, v1) in (1u8..=4, 1u8..=4, 1u8..=4, 1u8..=4),
        cut in any::<prop::sample::Index>(),
    ) {
        let b = jpeg_head(&app, h0, v0, h1, v1);
        let expect = (h0 % h1 == 0 && v0 % v1 == 0 && h0 >= h1 && v0 >= v1).then(|| (h0 / h1, v0 / v1));
        prop_assert_eq!(jpeg_chroma_subsampling(&b), expect);
        // Cut anywhere before its end: no answer, no panic.
        let n = cut.index(b.len() - 2);
        prop_assert_eq!(jpeg_chroma_subsampling(&b[..n]), None);
    }

    #[test]
    fn any_bytes_after_soi_do_not_panic_the_subsampling_reader(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
        let mut b = vec![0xFF, 0xD8];
        b.extend_from_slice(&bytes);
        let r = jpeg_chroma_subsampling(&b);
        prop_assert!(r.is_none_or(|(x, y)| x >= 1 && y >= 1 && x <= 15 && y <= 15));
    }

    #[test]
    fn camera_files_round_trip(cam in camera_strategy()) {
        let back = Camera::from_toml(&cam.to_toml()).expect("parses its own output");
        prop_assert_eq!(back.lens, cam.lens);
        for (a, b) in back.floor_to_px.iter().zip(cam.floor_to_px.iter()) {
            prop_assert!((a - b).abs() <= 1e-12 * b.abs().max(1e-300));
        }
    }

    #[test]
    fn any_text_is_not_a_panic(text in "\\PC*") {
        let _ = Camera::from_toml(&text);
        let _ = Pattern::from_toml(&text);
        let _ = Scenario::from_toml(&text);
    }

    #[test]
    fn toml_shaped_noise_is_not_a_panic(
        lines in prop::collection::vec(
            prop_oneof![
                Just("format = 1".to_string()),
                Just("[image]".to_string()), Just("[intrinsics]".to_string()), Just("[distortion]".to_string()), Just("[floor]".to_string()),
                Just("[[marker]]".to_string()), Just("rows = 3".to_string()), Just("cols = 2".to_string()),
                "[a-z_]{1,12} = -?[0-9]{1,6}(\\.[0-9]{1,4})?",
                "[a-z_]{1,12} = \\[[-0-9., ]{0,30}\\]",
                Just("homography = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]]".to_string()),
                Just("fx_px = nan".to_string()), Just("k1 = inf".to_string()), Just("width_px = 0".to_string()),
            ],
            0..24,
        )
    ) {
        let text = lines.join("\n");
        let _ = Camera::from_toml(&text);
        let _ = Pattern::from_toml(&text);
        let _ = Scenario::from_toml(&text);
    }

    #[test]
    fn a_camera_file_missing_any_line_is_refused_or_still_valid(drop in 0usize..40) {
        let text = valid_camera_text();
        let lines: Vec<&str> = text.lines().collect();
        let k = drop % lines.len();
        let damaged: String = lines.iter().enumerate().filter(|(i, _)| *i != k).map(|(_, l)| format!("{l}\n")).collect();
        let line = lines[k].trim();
        match Camera::from_toml(&damaged) {
            // Only comments, blank lines and the optional [calibration] table may go.
            Ok(_) => prop_assert!(line.is_empty() || line.starts_with('#'), "dropping {:?} was accepted", line),
            Err(e) => {
                let typed = matches!(e, CameraFileError::Syntax(_) | CameraFileError::Invalid { .. } | CameraFileError::Format { .. });
                prop_assert!(typed, "{}", e);
            }
        }
    }

    #[test]
    fn any_bytes_are_not_an_image_panic(bytes in prop::collection::vec(any::<u8>(), 0..2048)) {
        let _ = decode_image(&bytes);
        let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
        png.extend_from_slice(&bytes);
        let _ = decode_image(&png);
        let mut jpeg = vec![0xFF, 0xD8, 0xFF];
        jpeg.extend_from_slice(&bytes);
        let _ = decode_image(&jpeg);
    }

    #[test]
    fn yuyv_of_any_size_is_not_a_panic(w in 0u32..64, h in 0u32..64, bytes in prop::collection::vec(any::<u8>(), 0..9000)) {
        match yuyv_to_frame(w, h, &bytes) {
            Ok(f) => prop_assert_eq!(f.rgb().len(), 3 * (w * h) as usize),
            Err(_) => prop_assert!(w == 0 || h == 0 || w % 2 == 1 || bytes.len() < (2 * w * h) as usize),
        }
    }

    #[test]
    fn grid_patterns_parse(rows in 2u32..30, cols in 2u32..30, x in -10.0f64..10.0, y in -10.0f64..10.0, step in 0.05f64..2.0) {
        let text = format!("rows = {rows}\ncols = {cols}\nfirst_m = [{x:?}, {y:?}]\nright_m = [{step:?}, 0.0]\ndown_m = [0.0, {:?}]\n", -step);
        let p = Pattern::from_toml(&text).expect("valid grid");
        prop_assert_eq!(p.points_m.len(), (rows * cols) as usize);
        prop_assert!((p.points_m[1][0] - p.points_m[0][0] - step).abs() < 1e-9);
        let back = Pattern::from_toml(&p.to_toml()).expect("its own output parses");
        prop_assert_eq!(back, p);
    }
}

#[test]
fn camera_file_errors_name_the_problem() {
    let text = valid_camera_text();
    let no_k1: String = text
        .lines()
        .filter(|l| !l.starts_with("k1"))
        .map(|l| format!("{l}\n"))
        .collect();
    let e = Camera::from_toml(&no_k1).unwrap_err().to_string();
    assert!(e.contains("missing field `k1`"), "{e}");
    let e = Camera::from_toml(&text.replace("format = 1", "format = 7")).unwrap_err();
    assert_eq!(
        e,
        CameraFileError::Format {
            found: 7,
            supported: 1
        }
    );
    let fx = text.lines().find(|l| l.starts_with("fx_px")).unwrap();
    let e = Camera::from_toml(&text.replace(fx, "fx_px = -3.0")).unwrap_err();
    assert!(
        matches!(
            e,
            CameraFileError::Invalid {
                field: "intrinsics",
                ..
            }
        ),
        "{e}"
    );
    let e = Camera::from_toml(&format!("{text}\nextra = 1\n"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("unknown field"), "{e}");
}

#[test]
fn scenario_and_pattern_errors_name_the_problem() {
    assert!(Scenario::from_toml("[[marker]]\nid = 1\nx_m = 0.0\n")
        .unwrap_err()
        .to_string()
        .contains("missing field `y_m`"));
    assert!(
        Scenario::from_toml("[[marker]]\nid = 1\nx_m = 0.0\ny_m = 0.0\ndiameter_m = -1.0\n")
            .unwrap_err()
            .to_string()
            .contains("diameter_m")
    );
    let s = Scenario::from_toml(
        "[[marker]]\nid = 1\nx_m = 0.5\ny_m = -0.5\nvelocity_m_s = [0.1, 0.0]\n",
    )
    .unwrap();
    assert_eq!(s.len(), 1);
    assert!(Pattern::from_toml("rows = 3\ncols = 3\n")
        .unwrap_err()
        .to_string()
        .contains("points_m"));
    assert!(Pattern::from_toml(
        "row_lengths = [2, 3]\npoints_m = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]\n"
    )
    .unwrap_err()
    .to_string()
    .contains("one point per marker"));
    let p = Pattern::from_toml("row_lengths = [2, 3]\npoints_m = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [2.0, 1.0]]\n").unwrap();
    assert_eq!(p.row_lengths, vec![2, 3]);
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in bytes {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

fn png_chunk(kind: &[u8; 4], data: &[u8]) -> Vec<u8> {
    let mut out = (data.len() as u32).to_be_bytes().to_vec();
    let mut body = kind.to_vec();
    body.extend_from_slice(data);
    out.extend_from_slice(&body);
    out.extend_from_slice(&crc32(&body).to_be_bytes());
    out
}

/// A test card: gradients and a few bright squares, so a cut JPEG loses something.
fn card() -> adis_vision::frame::Frame {
    let (w, h) = (320u32, 240u32);
    let mut rgb = Vec::with_capacity((3 * w * h) as usize);
    for y in 0..h {
        for x in 0..w {
            let sq = (x / 40 + y / 40) % 2 == 0;
            rgb.extend_from_slice(&[(x % 256) as u8, (y % 256) as u8, if sq { 230 } else { 20 }]);
        }
    }
    adis_vision::frame::Frame::from_rgb(w, h, rgb).unwrap()
}

#[test]
fn a_huge_png_header_is_refused_before_decoding() {
    // A valid PNG header claiming 10000x10000 RGB (300 MB decoded), with a few bytes of data.
    let mut png = vec![0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A];
    let mut ihdr = 10_000u32.to_be_bytes().to_vec();
    ihdr.extend_from_slice(&10_000u32.to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]); // 8 bit, RGB
    png.extend(png_chunk(b"IHDR", &ihdr));
    png.extend(png_chunk(
        b"IDAT",
        &[0x78, 0x9C, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01],
    ));
    png.extend(png_chunk(b"IEND", &[]));
    assert!(png.len() < 100);
    let e = decode_image(&png).unwrap_err();
    // The header's error, not a decoder's: nothing was allocated for the pixels.
    assert!(
        matches!(
            e,
            adis_vision::frame::FrameError::TooLarge {
                width_px: 10_000,
                height_px: 10_000,
                ..
            }
        ),
        "{e:?}"
    );
    let text = e.to_string();
    assert!(
        text.contains("10000x10000")
            && text.contains("limit of 8192 px")
            && text.contains("refused before decoding"),
        "{text}"
    );
}

#[test]
fn truncated_pngs_and_jpegs_are_refused_by_name() {
    let frame = card();
    let png = frame.to_png().unwrap();
    assert_eq!(decode_image(&png).unwrap(), frame);
    let e = decode_image(&png[..png.len() / 2]).unwrap_err();
    assert!(
        e.to_string().starts_with("truncated PNG: no IEND chunk"),
        "{e}"
    );

    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90)
        .encode(
            frame.rgb(),
            frame.width_px(),
            frame.height_px(),
            image::ExtendedColorType::Rgb8,
        )
        .unwrap();
    assert!(decode_image(&jpeg).is_ok());
    // Webcams pad MJPEG frames with zeros: still complete.
    let mut padded = jpeg.clone();
    padded.extend_from_slice(&[0; 64]);
    assert!(adis_vision::frame::mjpeg_to_frame(&padded).is_ok());
    let half = &jpeg[..jpeg.len() / 2];
    for e in [
        decode_image(half).unwrap_err(),
        adis_vision::frame::mjpeg_to_frame(half).unwrap_err(),
    ] {
        assert!(
            e.to_string()
                .starts_with("truncated JPEG: no end-of-image marker (FF D9)"),
            "{e}"
        );
    }
}

#[test]
fn a_camera_files_capture_section_round_trips_and_bad_values_are_refused() {
    let text = valid_camera_text();
    let with = format!("{text}\n[capture]\nexposure_ms = 4.0\ngain = 10\nwhite_balance_k = 4500\n");
    let cam = Camera::from_toml(&with).unwrap();
    let c = cam.capture.unwrap();
    assert_eq!(
        (c.exposure_ms, c.gain, c.white_balance_k),
        (Some(4.0), Some(10), Some(4500))
    );
    assert_eq!(
        Camera::from_toml(&cam.to_toml()).unwrap().capture,
        cam.capture
    );
    assert_eq!(Camera::from_toml(&text).unwrap().capture, None);
    let bad = format!("{text}\n[capture]\nexposure_ms = -1.0\n");
    let e = Camera::from_toml(&bad).unwrap_err().to_string();
    assert!(e.contains("capture.exposure_ms"), "{e}");
    let unknown = format!("{text}\n[capture]\nshutter = 3\n");
    let e = Camera::from_toml(&unknown).unwrap_err().to_string();
    assert!(e.contains("shutter"), "{e}");
}
