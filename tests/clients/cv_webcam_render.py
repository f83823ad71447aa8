#!/usr/bin/env python3
"""An independent ceiling webcam: OpenCV's own camera model renders pink floor markers.

Not ADIS code: the lens is cv2.projectPoints with (k1, k2, p1, p2, k3), each 5 cm disc a
128-gon of projected floor points filled by cv2.fillPoly on an 8x supersampled canvas and
box-filtered down (cv2.resize INTER_AREA), on a textured floor under uneven light with sensor
noise. Each frame is written as a webcam streams it:

  NAME.png        lossless (the reference)
  NAME_q85.jpg    cv2.imwrite JPEG quality 85, 4:2:0 chroma (a webcam's MJPEG mode)
  NAME_q85_decoded.png  that JPEG as OpenCV (libjpeg) decodes it
  NAME.yuyv       packed YUYV 4:2:2, BT.601 limited range, chroma averaged over each pixel
                  pair (a webcam's uncompressed mode), raw bytes, width*height*2

  cv_webcam_render.py --out DIR [--frames 3] [--markers 50] [--seed 1]
                      [--speed-m-s 1.0 --exposure-ms 15 --subframes 32]

With --speed-m-s every marker moves along +x during the exposure: the frame is the mean of
--subframes renders spread evenly over the exposure (motion blur), and the truth is the
position at mid-exposure. DIR/camera.toml is the true camera as an ADIS camera file
(intrinsics, distortion, floor homography K [r1 r2 t]); DIR/truth.json lists, per frame, the
markers' floor positions (m) and their projected centres (px).
"""
import argparse
import json
import os

import cv2
import numpy as np

W, H = 640, 480
SS = 8  # supersampling factor per axis
DIAMETER_M = 0.05
K = np.array([[520.0, 0, 323.5], [0, 521.0, 238.2], [0, 0, 1]])
DIST = np.array([-0.14, 0.06, 0.0008, -0.0006, 0.0])
HEIGHT_M = 4.0


def pose(rng):
    """World (floor x, y; z up) to camera: looking down, tilted a little, 4 m up."""
    down = np.array([np.pi, 0.0, 0.0])
    tilt = rng.uniform(-0.03, 0.03, 3)
    r_down, _ = cv2.Rodrigues(down)
    r_tilt, _ = cv2.Rodrigues(tilt)
    r = r_tilt @ r_down
    centre = np.array([0.05, -0.03, HEIGHT_M])
    t = -r @ centre
    return r, t


def floor_texture(rng):
    base = rng.normal(0, 1, (H // 8 + 2, W // 8 + 2, 3)).astype(np.float32)
    base = cv2.resize(base, (W, H), interpolation=cv2.INTER_CUBIC)
    fine = rng.normal(0, 1, (H, W, 3)).astype(np.float32)
    fine = cv2.GaussianBlur(fine, (0, 0), 1.2)
    grey = 118 + 14 * base.mean(axis=2, keepdims=True) + 8 * fine.mean(axis=2, keepdims=True)
    tint = np.array([1.02, 1.0, 0.94], np.float32)  # warm floor, RGB
    return grey * tint + 4 * base


def light():
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    g = 0.8 + 0.35 * (xx / W) - 0.15 * (yy / H)
    r2 = ((xx - W / 2) ** 2 + (yy - H / 2) ** 2) / (W / 2) ** 2
    return (g * (1 - 0.18 * r2))[..., None]


def coverage(markers_m, r, t, shift_m=0.0):
    """Per-pixel coverage (0..1) of the discs at markers_m shifted by shift_m along x."""
    canvas = np.zeros((H * SS, W * SS), np.uint8)
    rvec, _ = cv2.Rodrigues(r)
    ang = np.linspace(0, 2 * np.pi, 128, endpoint=False)
    polys = []
    for x, y in markers_m:
        pts = np.stack(
            [x + shift_m + DIAMETER_M / 2 * np.cos(ang), y + DIAMETER_M / 2 * np.sin(ang), np.zeros_like(ang)],
            axis=1,
        )
        img, _ = cv2.projectPoints(pts, rvec, t, K, DIST)
        # fillPoly with 4 fractional bits at SS x resolution; pixel centres at integer coords.
        p = (img.reshape(-1, 2) * SS + (SS - 1) / 2.0) * 16
        polys.append(np.round(p).astype(np.int32))
    cv2.fillPoly(canvas, polys, 255, lineType=cv2.LINE_8, shift=4)
    return cv2.resize(canvas.astype(np.float32) / 255.0, (W, H), interpolation=cv2.INTER_AREA)


def yuyv_bytes(rgb):
    f = rgb.astype(np.float64)
    y = 16 + (65.481 * f[..., 0] + 128.553 * f[..., 1] + 24.966 * f[..., 2]) / 255
    cb = 128 + (-37.797 * f[..., 0] - 74.203 * f[..., 1] + 112.0 * f[..., 2]) / 255
    cr = 128 + (112.0 * f[..., 0] - 93.786 * f[..., 1] - 18.214 * f[..., 2]) / 255
    cb2 = (cb[:, 0::2] + cb[:, 1::2]) / 2
    cr2 = (cr[:, 0::2] + cr[:, 1::2]) / 2
    out = np.empty((H, W // 2, 4), np.float64)
    out[..., 0] = y[:, 0::2]
    out[..., 1] = cb2
    out[..., 2] = y[:, 1::2]
    out[..., 3] = cr2
    return np.clip(np.round(out), 0, 255).astype(np.uint8).tobytes()


def camera_toml(r, t):
    h = K @ np.column_stack([r[:, 0], r[:, 1], t])
    h = h / h[2, 2]
    rows = ", ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in h)
    k1, k2, p1, p2, k3 = (float(v) for v in DIST)
    return (
        "# The true camera of tests/clients/cv_webcam_render.py\nformat = 1\n\n"
        f"[image]\nwidth_px = {W}\nheight_px = {H}\n\n"
        f"[intrinsics]\nfx_px = {float(K[0,0])!r}\nfy_px = {float(K[1,1])!r}\ncx_px = {float(K[0,2])!r}\ncy_px = {float(K[1,2])!r}\n\n"
        f"[distortion]\nk1 = {k1!r}\nk2 = {k2!r}\np1 = {p1!r}\np2 = {p2!r}\nk3 = {k3!r}\n\n"
        f"[floor]\nhomography = [{rows}]\n"
    )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--markers", type=int, default=50)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--speed-m-s", type=float, default=0.0)
    ap.add_argument("--exposure-ms", type=float, default=15.0)
    ap.add_argument("--subframes", type=int, default=32)
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    rng = np.random.default_rng(a.seed)
    r, t = pose(rng)
    rvec, _ = cv2.Rodrigues(r)
    with open(os.path.join(a.out, "camera.toml"), "w") as f:
        f.write(camera_toml(r, t))
    pink = np.array([236, 72, 206], np.float32)  # RGB under full light
    exposure_m = a.speed_m_s * a.exposure_ms / 1000.0
    truth = []
    for k in range(a.frames):
        # Markers on a jittered grid inside the view (10 px clear of the border, blur included).
        markers = []
        while len(markers) < a.markers:
            u, v = rng.uniform(16, W - 16 - exposure_m * 130), rng.uniform(16, H - 16)
            und = cv2.undistortPoints(np.array([[[u, v]]], np.float64), K, DIST).reshape(2)
            ray = r.T @ np.array([und[0], und[1], 1.0])
            c = -r.T @ t
            s = -c[2] / ray[2]
            x, y = c[0] + s * ray[0], c[1] + s * ray[1]
            if all(np.hypot(x - mx, y - my) > 0.15 for mx, my in markers):
                markers.append((float(x), float(y)))
        n_sub = a.subframes if a.speed_m_s > 0 else 1
        cov = np.zeros((H, W), np.float32)
        for j in range(n_sub):
            shift = exposure_m * ((j + 0.5) / n_sub - 0.5) if n_sub > 1 else 0.0
            cov += coverage(markers, r, t, shift)
        cov /= n_sub
        floor = floor_texture(rng)
        lit = light()
        rgb = (floor * (1 - cov[..., None]) + pink * cov[..., None]) * lit
        rgb += rng.normal(0, 2.0, rgb.shape)
        rgb = np.clip(np.round(rgb), 0, 255).astype(np.uint8)
        name = f"frame_{k:02}"
        bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        cv2.imwrite(os.path.join(a.out, name + ".png"), bgr)
        cv2.imwrite(
            os.path.join(a.out, name + "_q85.jpg"),
            bgr,
            [cv2.IMWRITE_JPEG_QUALITY, 85, cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420],
        )
        # OpenCV's (libjpeg's) decoding of that JPEG, the reference for ADIS's decoder.
        cv2.imwrite(os.path.join(a.out, name + "_q85_decoded.png"), cv2.imread(os.path.join(a.out, name + "_q85.jpg")))
        with open(os.path.join(a.out, name + ".yuyv"), "wb") as f:
            f.write(yuyv_bytes(rgb))
        pts = np.array([[x, y, 0.0] for x, y in markers])
        img, _ = cv2.projectPoints(pts, rvec, t, K, DIST)
        truth.append(
            {
                "frame": name,
                "markers": [
                    {"x_m": x, "y_m": y, "u_px": float(p[0]), "v_px": float(p[1])}
                    for (x, y), p in zip(markers, img.reshape(-1, 2))
                ],
            }
        )
    with open(os.path.join(a.out, "truth.json"), "w") as f:
        json.dump({"width": W, "height": H, "speed_m_s": a.speed_m_s, "exposure_ms": a.exposure_ms, "frames": truth}, f)


if __name__ == "__main__":
    main()
