"""Frames of markers drawn by OpenCV (not by ADIS's renderer), for the tests of
`adis locate --explain` and `adis colour`. Writes PNGs into OUT_DIR and prints, as JSON, what
each frame holds: the blobs and the verdict the detector should give them, and the colours
as OpenCV's cvtColor measures them.

usage: marker_frames.py [--clean] OUT_DIR   (--clean: without sensor noise, for pictures)
"""
import json
import sys

import cv2
import numpy as np

W, H = 640, 480


CLEAN = "--clean" in sys.argv


def floor(rng, level=120):
    # A grey floor with a little texture and sensor noise.
    img = np.full((H, W, 3), level, np.float32)
    if not CLEAN:
        img += rng.normal(0, 3, (H, W, 1))
    return img


def finish(img, rng):
    if not CLEAN:
        img = img + rng.normal(0, 1.5, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def hsv_of(rgb):
    h, s, v = cv2.cvtColor(np.uint8([[rgb]]), cv2.COLOR_RGB2HSV)[0, 0]
    return {"hue_deg": float(h) * 2.0, "sat": int(s), "val": int(v)}


def main():
    out = [a for a in sys.argv[1:] if a != "--clean"][0]
    rng = np.random.default_rng(7)
    pink = (230, 70, 215)
    green = (40, 190, 70)
    # 1. One blob of each verdict.
    img = floor(rng)
    blobs = []

    def disc(c, r, rgb, verdict):
        cv2.circle(img, c, r, rgb, -1, cv2.LINE_AA)
        blobs.append({"u_px": c[0], "v_px": c[1], "verdict": verdict})

    disc((200, 240), 10, pink, "kept")
    disc((420, 150), 10, pink, "kept")
    disc((320, 100), 1, pink, "too_small")
    cv2.ellipse(img, (450, 320), (34, 4), 20, 0, 360, pink, -1, cv2.LINE_AA)
    blobs.append({"u_px": 450, "v_px": 320, "verdict": "not_round"})
    disc((100, 380), 10, green, "wrong_colour")
    disc((3, 200), 10, pink, "kept_touches_border")
    cv2.imwrite(f"{out}/explain.png", cv2.cvtColor(finish(img, rng), cv2.COLOR_RGB2BGR))
    # 2. Markers of known colours, large enough to have an interior.
    img = floor(rng, 100)
    colours = [(230, 70, 215), (200, 120, 60), (60, 90, 210), (150, 200, 80)]
    known = []
    for k, rgb in enumerate(colours):
        c = (100 + 140 * k, 240)
        cv2.circle(img, c, 18, rgb, -1, cv2.LINE_AA)
        known.append({"u_px": c[0], "v_px": c[1], **hsv_of(rgb)})
    cv2.imwrite(f"{out}/hsv.png", cv2.cvtColor(finish(img, rng), cv2.COLOR_RGB2BGR))
    # 3. Pale pink markers under light that dims from right to left: the default thresholds
    # (saturation >= 90, value >= 70) miss the paler and the darker ones.
    img = floor(rng, 70)
    light = np.linspace(0.45, 1.0, W, dtype=np.float32)[None, :, None]
    dim = []
    for j in range(3):
        for i in range(5):
            c = (70 + 125 * i, 100 + 140 * j)
            sat = 0.30 + 0.06 * j  # 76..107 in OpenCV units
            base = np.array([235, 235 * (1 - sat), 235 * (1 - 0.1 * sat)], np.float32)
            cv2.circle(img, c, 9, tuple(float(x) for x in base), -1, cv2.LINE_AA)
            dim.append({"u_px": c[0], "v_px": c[1]})
    img = img * light
    cv2.imwrite(f"{out}/dim.png", cv2.cvtColor(finish(img, rng), cv2.COLOR_RGB2BGR))
    print(json.dumps({"explain": blobs, "hsv": known, "dim": dim}))


main()
