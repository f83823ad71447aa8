#!/usr/bin/env bash
# Webcam frame decoding + detection, ADIS vs OpenCV on the same JPEG files, one run.
# 1. tests/clients/cv_webcam_render.py renders 10 frames (640x480, 20 markers, OpenCV's camera
#    model) as JPEG q85 4:2:0 and YUYV into target/bench-decode/;
# 2. `cargo bench -p adis-vision --bench decode` times the image crate's and zune-jpeg's JPEG
#    decoding and the YUYV conversion, each followed by detection + pixel to floor (median);
# 3. bench/vision/opencv_detect.py --decode-repeat times cv2.imdecode + its pipeline.
# Needs the venv of scripts/setup.sh (target/pyclients with opencv-python-headless).
set -euo pipefail
cd "$(dirname "$0")/../.."
py=target/pyclients/bin/python
out=target/bench-decode
"$py" tests/clients/cv_webcam_render.py --out "$out" --frames 10 --markers 20
cargo bench -p adis-vision --bench decode --locked -- "$PWD/$out" 300 2>/dev/null | grep '^{'
"$py" bench/vision/opencv_detect.py --decode-repeat 300 "$out"/frame_*_q85.jpg
