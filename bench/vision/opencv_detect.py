#!/usr/bin/env python3
"""OpenCV reference marker detector: cvtColor + inRange + findContours + moments.

The baseline ADIS's detector (host-sdk/vision/src/detect.rs) is measured and checked against.
Not a runtime dependency: benchmarks and tests only (opencv-python-headless, numpy).

  opencv_detect.py FRAME.png... [--json] [--repeat N] [--hsv LO_H,LO_S,LO_V,HI_H,HI_S,HI_V]
      Detects the markers of each frame. --json prints one object per frame with, per marker,
      the contour-moments centroid (cv2.moments of the external contour, the classic pipeline)
      and the pixel centroid (cv2.connectedComponentsWithStats, 8-connected: the moments of the
      thresholded pixels). --repeat times the pipeline (median ms per frame, one thread).
  opencv_detect.py --decode-repeat N FRAME.jpg...
      Times cv2.imdecode of each file's bytes + the pipeline over all the files in turn (N
      frames, median ms of decode alone and of decode + pipeline; one thread).
  opencv_detect.py --hsv-table OUT
      Writes cv2.cvtColor(COLOR_RGB2HSV) of all 2^24 colours (R major, then G, then B) as raw
      bytes to OUT, for an exact comparison with ADIS's HSV.
"""
import argparse
import json
import statistics
import sys
import time

import cv2
import numpy as np


def detect(bgr, lo, hi, min_area):
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    mask = cv2.inRange(hsv, lo, hi)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    out = []
    for c in contours:
        m = cv2.moments(c)
        if m["m00"] <= 0:
            continue
        out.append((m["m10"] / m["m00"], m["m01"] / m["m00"], m["m00"]))
    return mask, [o for o in out if o[2] >= min_area * 0.5]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("frames", nargs="*")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--repeat", type=int, default=0)
    ap.add_argument("--hsv", default="138,90,70,162,255,255")
    ap.add_argument("--min-area", type=int, default=12)
    ap.add_argument("--hsv-table")
    ap.add_argument("--decode-repeat", type=int, default=0)
    a = ap.parse_args()
    cv2.setNumThreads(1)
    if a.decode_repeat > 0:
        q = [int(x) for x in a.hsv.split(",")]
        lo, hi = np.array(q[:3], np.uint8), np.array(q[3:], np.uint8)
        blobs = [np.frombuffer(open(p, "rb").read(), np.uint8) for p in a.frames]
        t_dec, t_all, n = [], [], 0
        for r in range(a.decode_repeat + 1):
            buf = blobs[r % len(blobs)]
            t0 = time.perf_counter()
            bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
            t1 = time.perf_counter()
            _, markers = detect(bgr, lo, hi, a.min_area)
            t2 = time.perf_counter()
            if r > 0:
                t_dec.append((t1 - t0) * 1e3)
                t_all.append((t2 - t0) * 1e3)
                n = len(markers)
        print(json.dumps({"bench": "opencv imdecode + cvtColor/inRange/findContours/moments", "version": cv2.__version__,
                          "markers": n, "decode_ms": statistics.median(t_dec), "decode_detect_ms": statistics.median(t_all)}))
        return 0
    if a.hsv_table:
        v = np.arange(256, dtype=np.uint8)
        r, g, b = np.meshgrid(v, v, v, indexing="ij")
        rgb = np.stack([r, g, b], axis=-1).reshape(4096, 4096, 3)
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        with open(a.hsv_table, "wb") as f:
            f.write(hsv.tobytes())
        return 0
    q = [int(x) for x in a.hsv.split(",")]
    lo, hi = np.array(q[:3], np.uint8), np.array(q[3:], np.uint8)
    for path in a.frames:
        bgr = cv2.imread(path, cv2.IMREAD_COLOR)
        if bgr is None:
            print(f"error: cannot read {path}", file=sys.stderr)
            return 1
        mask, markers = detect(bgr, lo, hi, a.min_area)
        rec = {"frame": path, "width": bgr.shape[1], "height": bgr.shape[0], "version": cv2.__version__}
        if a.json:
            n, _, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
            rec["contour"] = [{"u_px": u, "v_px": v, "area_px": ar} for (u, v, ar) in markers]
            rec["pixels"] = [
                {"u_px": float(cents[k][0]), "v_px": float(cents[k][1]), "area_px": int(stats[k][cv2.CC_STAT_AREA])}
                for k in range(1, n)
                if stats[k][cv2.CC_STAT_AREA] >= a.min_area
            ]
        if a.repeat > 0:
            detect(bgr, lo, hi, a.min_area)  # warm
            times = []
            for _ in range(a.repeat):
                t0 = time.perf_counter()
                detect(bgr, lo, hi, a.min_area)
                times.append((time.perf_counter() - t0) * 1e3)
            rec["median_ms"] = statistics.median(times)
            rec["min_ms"] = min(times)
            rec["markers"] = len(markers)
        print(json.dumps(rec))
    return 0


if __name__ == "__main__":
    sys.exit(main())
