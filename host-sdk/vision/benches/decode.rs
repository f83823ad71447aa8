//! Decoding plus detection per webcam frame, the cost before a frame reaches the server's
//! loop: the `image` crate's JPEG decoder against zune-jpeg's (`mjpeg_to_frame`, with the
//! chroma grid), YUYV conversion, then detection and the floor mapping. Frames from
//! tests/clients/cv_webcam_render.py (`bench/vision/decode.sh` renders them and runs OpenCV's
//! imdecode + pipeline on the same files). Prints one JSON object per row.
//!
//! `cargo bench -p adis-vision --bench decode -- DIR [REPEATS]`
use adis_vision::frame::{
    jpeg_to_frame_image_crate, mjpeg_to_frame, mjpeg_to_frame_with_chroma_grid, yuyv_to_frame,
};
use adis_vision::{pixel_to_floor, Camera, Detector, DetectorConfig, Frame};
use std::path::PathBuf;
use std::time::Instant;

fn median_ms(mut t: Vec<f64>) -> f64 {
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let Some(dir) = args.first().map(PathBuf::from) else {
        eprintln!("usage: decode DIR [REPEATS] (DIR from tests/clients/cv_webcam_render.py)");
        std::process::exit(2);
    };
    let reps: usize = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(200);
    let camera =
        Camera::from_toml(&std::fs::read_to_string(dir.join("camera.toml")).unwrap()).unwrap();
    let jpegs: Vec<Vec<u8>> = (0..)
        .map(|k| dir.join(format!("frame_{k:02}_q85.jpg")))
        .take_while(|p| p.exists())
        .map(|p| std::fs::read(p).unwrap())
        .collect();
    let yuyvs: Vec<Vec<u8>> = (0..jpegs.len())
        .map(|k| std::fs::read(dir.join(format!("frame_{k:02}.yuyv"))).unwrap())
        .collect();
    assert!(
        !jpegs.is_empty(),
        "no frame_NN_q85.jpg in {}",
        dir.display()
    );
    let mut det = Detector::new(DetectorConfig::default());
    let mut run = |name: &str, decode: &dyn Fn(usize) -> Frame| {
        let (mut t_dec, mut t_all) = (Vec::new(), Vec::new());
        let mut markers = 0;
        for r in 0..reps + 1 {
            let k = r % jpegs.len();
            let t0 = Instant::now();
            let f = decode(k);
            let t1 = Instant::now();
            let n = det
                .detect(&f)
                .iter()
                .filter_map(|b| pixel_to_floor(&camera, b.u_px, b.v_px).ok())
                .count();
            let t2 = Instant::now();
            if r == 0 {
                continue; // warm-up
            }
            markers = n;
            t_dec.push((t1 - t0).as_secs_f64() * 1e3);
            t_all.push((t2 - t0).as_secs_f64() * 1e3);
        }
        println!(
            "{{\"bench\":\"{name}\",\"markers\":{markers},\"decode_ms\":{:.4},\"decode_detect_floor_ms\":{:.4}}}",
            median_ms(t_dec),
            median_ms(t_all)
        );
    };
    run("jpeg_q85_420 image crate", &|k| {
        jpeg_to_frame_image_crate(&jpegs[k]).unwrap()
    });
    run("jpeg_q85_420 zune-jpeg (mjpeg_to_frame)", &|k| {
        mjpeg_to_frame(&jpegs[k]).unwrap()
    });
    // The same frames as plain RGB (no chroma subsampling known): detection without the luma
    // refinement of 4:2:0 frames, as before it; the copy is in the decode column.
    run("jpeg_q85_420 zune-jpeg, no luma refinement", &|k| {
        let f = mjpeg_to_frame(&jpegs[k]).unwrap();
        Frame::from_rgb(f.width_px(), f.height_px(), f.rgb().to_vec()).unwrap()
    });
    // 4:2:0 known but not the file's quantization tables: the luma refinement without the
    // correction for the chroma coding (the detector before it).
    run("jpeg_q85_420 zune-jpeg, no chroma coding model", &|k| {
        let f = mjpeg_to_frame(&jpegs[k]).unwrap();
        Frame::from_rgb(f.width_px(), f.height_px(), f.rgb().to_vec())
            .unwrap()
            .with_chroma_subsampling(2, 2)
    });
    run("jpeg_q85_420 zune-jpeg + chroma grid", &|k| {
        mjpeg_to_frame_with_chroma_grid(&jpegs[k]).unwrap()
    });
    run("yuyv (yuyv_to_frame)", &|k| {
        yuyv_to_frame(640, 480, &yuyvs[k]).unwrap()
    });
}
