#!/usr/bin/env python3
"""Independent oracle for calibration tests: OpenCV's camera model renders the pattern, and
OpenCV's calibrateCamera fits the same points.

  calib_render.py render SPECS.json
      SPECS: a list of frames, each {"out": PNG path, "width", "height", "K": [fx, fy, cx, cy], "dist": [k1, k2, p1, p2, k3],
             "rvec": [3], "tvec": [3] (floor to camera, OpenCV's convention),
             "points_m": [[x, y], ...] (floor, z = 0), "diameter_m", "hide": [indices], "seed",
             "crop_left_px" (columns cut off the left after rendering, to cut markers)}
      Draws each visible disc of the pattern as the polygon of 64 boundary points projected by
      cv2.projectPoints (lens distortion included), 4x supersampled, pink on a textured grey floor
      with uneven light and noise. Prints JSON: {"pixels_px": [[u, v] or null, ...]} with the
      projection of each disc's centre (null: hidden or outside the image), one line per frame.
  calib_render.py calibrate POINTS.json
      POINTS: {"width", "height", "K": [fx, fy, cx, cy] (start), "points_m", "pixels_px"}.
      cv2.calibrateCamera on the one view (CALIB_USE_INTRINSIC_GUESS; k1 k2 p1 p2 k3), prints
      {"K": [...], "dist": [...], "rms_px"}.
"""
import json
import sys

import cv2
import numpy as np


def render(spec, out):
    w, h = spec["width"], spec["height"]
    fx, fy, cx, cy = spec["K"]
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], np.float64)
    dist = np.array(spec["dist"], np.float64)
    rvec = np.array(spec["rvec"], np.float64)
    tvec = np.array(spec["tvec"], np.float64)
    pts = np.array(spec["points_m"], np.float64)
    r = spec.get("diameter_m", 0.05) / 2
    hide = set(spec.get("hide", []))
    rng = np.random.default_rng(spec.get("seed", 1))
    ss = 4
    # Floor: grey, a smooth light gradient, fine texture.
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    light = 0.75 + 0.25 * np.cos((xx - 0.3 * w) / w * 2.0) * np.cos((yy - 0.6 * h) / h * 1.5)
    grey = np.clip(130 * light + rng.normal(0, 6, (h, w)).astype(np.float32), 0, 255)
    centres, _ = cv2.projectPoints(
        np.hstack([pts, np.zeros((len(pts), 1))]), rvec, tvec, K, dist)
    centres = centres.reshape(-1, 2)
    a = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    pixels, polys = [], []
    for k, (p, c) in enumerate(zip(pts, centres)):
        inside = 0 <= c[0] <= w - 1 and 0 <= c[1] <= h - 1
        if k in hide or not inside:
            pixels.append(None)
            continue
        ring = np.stack([p[0] + r * np.cos(a), p[1] + r * np.sin(a), np.zeros_like(a)], axis=-1)
        proj, _ = cv2.projectPoints(ring, rvec, tvec, K, dist)
        polys.append(np.round((proj.reshape(-1, 2) + 0.5) * ss - 0.5).astype(np.int32))
        pixels.append([float(c[0]), float(c[1])])
    # Each pixel blends floor and marker by the disc's coverage (the mask 4x supersampled).
    mask = np.zeros((h * ss, w * ss), np.uint8)
    cv2.fillPoly(mask, polys, 255)
    cover = cv2.resize(mask.astype(np.float32) / 255, (w, h), interpolation=cv2.INTER_AREA)
    pink = np.array([230, 60, 200], np.float32)[None, None, :] * (0.85 + 0.15 * light)[:, :, None]
    img = grey[:, :, None] * (1 - cover[:, :, None]) + pink * cover[:, :, None]
    small = np.clip(img + rng.normal(0, 1.5, img.shape), 0, 255).astype(np.uint8)
    crop = spec.get("crop_left_px", 0)
    if crop:
        small = np.ascontiguousarray(small[:, crop:])
        pixels = [None if p is None or p[0] - crop < 0 else [p[0] - crop, p[1]] for p in pixels]
    cv2.imwrite(out, cv2.cvtColor(small, cv2.COLOR_RGB2BGR))
    print(json.dumps({"pixels_px": pixels}))


def calibrate(spec):
    obj = np.array([[p[0], p[1], 0.0] for p in spec["points_m"]], np.float32)
    img = np.array(spec["pixels_px"], np.float32)
    fx, fy, cx, cy = spec["K"]
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], np.float64)
    rms, K, dist, _, _ = cv2.calibrateCamera(
        [obj], [img], (spec["width"], spec["height"]), K, np.zeros(5),
        flags=cv2.CALIB_USE_INTRINSIC_GUESS)
    print(json.dumps({"K": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]],
                      "dist": [float(d) for d in dist.ravel()], "rms_px": rms}))


def main():
    if len(sys.argv) == 3 and sys.argv[1] == "render":
        with open(sys.argv[2]) as f:
            for spec in json.load(f):
                render(spec, spec["out"])
    elif len(sys.argv) == 3 and sys.argv[1] == "calibrate":
        with open(sys.argv[2]) as f:
            calibrate(json.load(f))
    else:
        print(__doc__, file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
