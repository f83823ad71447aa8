#!/usr/bin/env python3
"""Sub-pixel centre estimators on the frames of tests/clients/cv_webcam_render.py, against the
renderer's true projected centres (px): the detector's chroma coverage centroid (a numpy copy
of host-sdk/vision/src/detect.rs `coverage_centroid`) and the luma and model-fit refinements
evaluated for JPEG q85 4:2:0, and a numpy copy of the model of the file's chroma coding
(docs/vision.md, "Webcam formats"; given the true area, so without the Rust model's sizing of
its disc by the measured coverage). Frames are decoded by OpenCV
(libjpeg, fancy upsampling). Each estimator starts from the chroma coverage centroid of a start
0.86 px off the true centre (as a threshold centroid is), with the marker's area 33 px.

  jpeg_centre_refine.py DIR [DIR...]      (DIR: cv_webcam_render.py --out DIR)
  jpeg_centre_refine.py --encodings DIR   the chroma coverage centroid on the PNGs re-encoded
                                          by OpenCV at other JPEG qualities and subsamplings

1 px is about 7.7 mm on the floor (4 m, f 520 px).
"""
import json
import sys

import cv2
import numpy as np
from scipy.optimize import least_squares


def cbcr(rgb):
    r, g, b = (rgb[..., i].astype(np.float64) for i in range(3))
    return np.stack([-0.168736 * r - 0.331264 * g + 0.5 * b, 0.5 * r - 0.418688 * g - 0.081312 * b], -1)


def luma(rgb):
    r, g, b = (rgb[..., i].astype(np.float64) for i in range(3))
    return (0.299 * r + 0.587 * g + 0.114 * b)[..., None]


def coverage_centroid(feat, start, area, iters=3, rw_add=1.0, plane=False):
    """Each pixel within r0 + rw_add of the centre weighted by its feature projected from the
    ring's (r_w + 0.5 .. r_w + 4; plane: a fitted plane) to the interior's, re-centred."""
    h, w, _ = feat.shape
    r0 = np.sqrt(area / np.pi)
    r_in = np.clip(r0 - 1.5, 0.75, 1.5)
    r_w = r0 + rw_add
    rb0, rb1 = r_w + 0.5, r_w + 4.0
    c = np.array(start, float)
    for _ in range(iters):
        xa, xb = int(max(np.floor(c[0] - rb1), 0)), int(min(np.ceil(c[0] + rb1), w - 1))
        ya, yb = int(max(np.floor(c[1] - rb1), 0)), int(min(np.ceil(c[1] + rb1), h - 1))
        yy, xx = np.mgrid[ya : yb + 1, xa : xb + 1]
        d = np.hypot(xx - c[0], yy - c[1])
        f = feat[ya : yb + 1, xa : xb + 1]
        fg = f[d < r_in].mean(0)
        ring = (d > rb0) & (d <= rb1)
        if plane:
            a = np.stack([np.ones(ring.sum()), xx[ring] - c[0], yy[ring] - c[1]], 1)
            k = np.linalg.lstsq(a, f[ring], rcond=None)[0]
            bgmap = k[0] + (xx - c[0])[..., None] * k[1] + (yy - c[1])[..., None] * k[2]
            bgc = k[0]
        else:
            bgc = f[ring].mean(0)
            bgmap = bgc
        dirv = fg - bgc
        wgt = np.clip(((f - bgmap) @ dirv) / (dirv @ dirv), 0, 1) * (d <= r_w)
        c = np.array([(wgt * xx).sum() / wgt.sum(), (wgt * yy).sum() / wgt.sum()])
    return c


def fancy_up(c, axis):
    """libjpeg's h2v2 fancy upsampling along one axis (3/4 nearer sample, 1/4 the other)."""
    c = np.moveaxis(c, axis, 0)
    prev = np.concatenate([c[:1], c[:-1]])
    nxt = np.concatenate([c[1:], c[-1:]])
    out = np.empty((2 * c.shape[0],) + c.shape[1:])
    out[0::2] = 0.75 * c + 0.25 * prev
    out[1::2] = 0.75 * c + 0.25 * nxt
    return np.moveaxis(out, 0, axis)


def disc_fit(C, Y, start, area, half=6, bgdeg=2, use_c=True, use_l=True):
    """Least-squares fit of a disc (centre, radius; pixel coverage clamp(r - d + 0.5, 0, 1)):
    chroma = plane + delta * upsample(2x2 mean(coverage)) (the 4:2:0 forward model), luma =
    polynomial floor of degree bgdeg * (1 - coverage) + marker luma * coverage."""
    u0, v0 = start
    x0, y0 = int(round(u0)) - half, int(round(v0)) - half
    x0 -= x0 % 2
    y0 -= y0 % 2
    n = 2 * half + 2
    yy, xx = np.mgrid[y0 : y0 + n, x0 : x0 + n]
    dx, dy = (xx - u0).ravel() / half, (yy - v0).ravel() / half
    bg = [np.ones(n * n)]
    if bgdeg >= 1:
        bg += [dx, dy]
    if bgdeg >= 2:
        bg += [dx * dx, dx * dy, dy * dy]
    if bgdeg >= 3:
        bg += [dx**3, dx * dx * dy, dx * dy * dy, dy**3]
    oc = C[y0 : y0 + n, x0 : x0 + n].reshape(-1, 2)
    ol = Y[y0 : y0 + n, x0 : x0 + n].reshape(-1)

    def residual(p):
        u, v, r = p
        m = np.clip(r - np.hypot(xx - u, yy - v) + 0.5, 0, 1)
        out = []
        if use_c:
            mc = fancy_up(fancy_up(m.reshape(n // 2, 2, n // 2, 2).mean((1, 3)), 0), 1).ravel()
            a = np.stack([np.ones(n * n), dx, dy, mc], 1)
            out.append((a @ np.linalg.lstsq(a, oc, rcond=None)[0] - oc).ravel())
        if use_l:
            a = np.stack([b * (1 - m.ravel()) for b in bg] + [m.ravel()], 1)
            out.append(a @ np.linalg.lstsq(a, ol, rcond=None)[0] - ol)
        return np.concatenate(out)

    return least_squares(residual, [u0, v0, np.sqrt(area / np.pi)], diff_step=1e-3).x[:2]


def bilinear(img, x, y):
    x0 = np.clip(np.floor(x).astype(int), 0, img.shape[1] - 2)
    y0 = np.clip(np.floor(y).astype(int), 0, img.shape[0] - 2)
    fx, fy = x - x0, y - y0
    return (img[y0, x0] * (1 - fx) * (1 - fy) + img[y0, x0 + 1] * fx * (1 - fy)
            + img[y0 + 1, x0] * (1 - fx) * fy + img[y0 + 1, x0 + 1] * fx * fy)


def luma_edge(Y, start, area, rays=32, step=0.125):
    """A numpy copy of detect.rs `luma_edge_centre`: along 32 rays, the edge distance is the
    area under the luma profile normalized between 1..2 px inside and 1..2 px outside the
    radius; a contrast²-weighted fit of r + a cos + b sin moves the centre, twice. Returns the
    centre and the median contrast."""
    Y = Y[..., 0]
    r0 = np.sqrt(area / np.pi)
    c = np.array(start, float)
    th = np.arange(rays) * 2 * np.pi / rays
    cs, sn = np.cos(th), np.sin(th)
    t = r0 - 2 + step * np.arange(33)
    for _ in range(2):
        prof = bilinear(Y, c[0] + cs[:, None] * t, c[1] + sn[:, None] * t)
        lin, lout = prof[:, :9].mean(1), prof[:, 24:].mean(1)
        con = lin - lout
        den = np.where(np.abs(con) < 1e-6, 1e-6, con)
        e = r0 - 1 + np.clip((prof[:, 9:24] - lout[:, None]) / den[:, None], -0.5, 1.5).sum(1) * step
        med = np.median(con)
        w = np.sqrt(np.maximum(np.sign(med) * con, 0) ** 2)
        a = np.stack([np.ones(rays), cs, sn], 1)
        k = np.linalg.lstsq(a * w[:, None], e * w, rcond=None)[0]
        c = c + k[1:]
    return c, abs(med)


ZIGZAG = np.array([0, 1, 8, 16, 9, 2, 3, 10, 17, 24, 32, 25, 18, 11, 4, 5, 12, 19, 26, 33, 40, 48,
                   41, 34, 27, 20, 13, 6, 7, 14, 21, 28, 35, 42, 49, 56, 57, 50, 43, 36, 29, 22,
                   15, 23, 30, 37, 44, 51, 58, 59, 52, 45, 38, 31, 39, 46, 53, 60, 61, 54, 47, 55,
                   62, 63])
# The current frame's chroma quantization table (natural order), set by main for each JPEG.
QTABLE = None


def chroma_qtable(path):
    """The quantization table of a JPEG's second component (Cb), natural order, from its DQT
    and SOF segments (8-bit tables)."""
    b = open(path, "rb").read()
    i, tables, cb = 2, {}, None
    while i + 4 <= len(b) and b[i] == 0xFF and b[i + 1] != 0xDA:
        m, n = b[i + 1], b[i + 2] * 256 + b[i + 3]
        seg = b[i + 4 : i + 2 + n]
        if m == 0xDB:
            j = 0
            while j < len(seg):
                t = np.zeros(64)
                t[ZIGZAG] = np.frombuffer(seg[j + 1 : j + 65], np.uint8)
                tables[seg[j] & 15] = t.reshape(8, 8)
                j += 65
        elif 0xC0 <= m <= 0xCF and m not in (0xC4, 0xC8, 0xCC):
            cb = seg[6 + 3 + 2]
        i += 2 + n
    return tables[cb]


def code_420(plane, q):
    """A chroma plane (window on the 16 px block grid) coded as a 4:2:0 JPEG codes it: 2x2 mean,
    8x8 DCT rounded to the steps q, inverse DCT, libjpeg's fancy upsampling."""
    from scipy.fft import dctn, idctn
    h, w = plane.shape
    s = plane.reshape(h // 2, 2, w // 2, 2).mean((1, 3))
    out = np.empty_like(s)
    for by in range(0, s.shape[0], 8):
        for bx in range(0, s.shape[1], 8):
            c = dctn(s[by : by + 8, bx : bx + 8], norm="ortho")
            out[by : by + 8, bx : bx + 8] = idctn(np.round(c / q) * q, norm="ortho")
    return fancy_up(fancy_up(out, 0), 1)


def coding_model(C, Y, s, a):
    """A numpy copy of jpeg_model.rs `JpegChromaModel::corrected`: a disc of the marker's area
    and measured chroma coded as the file coded it; the centre whose coded centroid is the
    measured one (3 passes, the last averaged over contrasts 0.8-1.2), from the chroma coverage
    centroid `s`."""
    r0 = np.sqrt(a / np.pi)
    yy, xx = np.mgrid[0 : C.shape[0], 0 : C.shape[1]]
    d = np.hypot(xx - s[0], yy - s[1])
    r_in, r_w = np.clip(r0 - 1.5, 0.75, 1.5), r0 + 1
    fg, bg = C[d < r_in].mean(0), C[(d > r_w + 0.5) & (d <= r_w + 4)].mean(0)
    reach = r0 + 6
    x0, y0 = np.floor((s[0] - reach) / 16) * 16, np.floor((s[1] - reach) / 16) * 16
    w = int(np.ceil((s[0] + reach) / 16) * 16 - x0)
    h = int(np.ceil((s[1] + reach) / 16) * 16 - y0)
    wy, wx = np.mgrid[0:h, 0:w]
    origin = np.array([x0, y0])

    def coded(pos, amp, start):
        cov = np.clip(r0 + 0.5 - np.hypot(wx - pos[0], wy - pos[1]), 0, 1)
        sim = np.stack([code_420(bg[k] + amp[k] * cov, QTABLE) for k in range(2)], -1)
        return coverage_centroid(sim, start, a, iters=8)

    amp = fg - bg
    c = np.asarray(s, float) - origin
    m = coded(c, amp, c)
    dd = np.hypot(wx - m[0], wy - m[1])
    sim = np.stack([code_420(bg[k] + amp[k] * np.clip(r0 + 0.5 - np.hypot(wx - c[0], wy - c[1]), 0, 1), QTABLE) for k in range(2)], -1)
    got = sim[dd < r_in].mean(0) - bg
    amp = amp * np.clip((fg - bg) @ (fg - bg) / max(got @ (fg - bg), 1e-9), 0.5, 2.0)
    shift, est = m - c, c.copy()
    for p in range(3):
        scales = [0.8, 0.9, 1.0, 1.1, 1.2] if p == 2 else [1.0]
        shift = np.mean([coded(est, k * amp, est + shift) - est for k in scales], 0)
        est = c - shift
    return est + origin


def blend(C, Y, s, a, half_levels=15.0, agreement_px=None):
    """detect.rs `luma_edge_blend`: the luma edge centre weighted c² / (c² + 15²), and with
    `agreement_px` (ADIS: 0.5) divided by 1 + (d / agreement_px)² for the distance d between the
    two estimates."""
    e, con = luma_edge(Y, s, a)
    k = con**2 / (con**2 + half_levels**2)
    if agreement_px is not None:
        k /= 1 + (np.hypot(*(e - s)) / agreement_px) ** 2
    return s + k * (e - s)


METHODS = {
    "chroma coverage centroid (ADIS)": lambda C, Y, s, a: s,
    "  same, window r0 + 1.5 px": lambda C, Y, s, a: coverage_centroid(C, s, a, rw_add=1.5),
    "  same, window r0 + 2 px": lambda C, Y, s, a: coverage_centroid(C, s, a, rw_add=2.0),
    "luma coverage centroid, ring mean": lambda C, Y, s, a: coverage_centroid(Y, s, a),
    "luma coverage centroid, ring plane": lambda C, Y, s, a: coverage_centroid(Y, s, a, plane=True),
    "luma disc fit, quadratic floor": lambda C, Y, s, a: disc_fit(C, Y, s, a, use_c=False),
    "luma disc fit, cubic floor, 16 px": lambda C, Y, s, a: disc_fit(C, Y, s, a, half=7, bgdeg=3, use_c=False),
    "chroma disc fit, 4:2:0 model": lambda C, Y, s, a: disc_fit(C, Y, s, a, half=8, use_l=False),
    "chroma + luma disc fit": lambda C, Y, s, a: disc_fit(C, Y, s, a),
    "luma edge, 32 rays": lambda C, Y, s, a: luma_edge(Y, s, a)[0],
    "chroma centroid + luma edge, blended (before the coding model)": blend,
    "chroma centroid, coding model": coding_model,
    "coding model + luma edge, blended (before the agreement weight)": lambda C, Y, s, a: blend(C, Y, coding_model(C, Y, s, a), a),
    "coding model + luma edge, blended, agreement weight (ADIS, 4:2:0)": lambda C, Y, s, a: blend(
        C, Y, coding_model(C, Y, s, a), a, agreement_px=0.5
    ),
}

ENCODINGS = {
    "q85 4:2:0": (85, "420"),
    "q85 4:2:2": (85, "422"),
    "q85 4:4:4": (85, "444"),
    "q95 4:2:0": (95, "420"),
}


def encodings(d):
    truth = json.load(open(d + "/truth.json"))
    sub = {"420": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420, "422": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_422,
           "444": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444}
    for name, (q, s) in ENCODINGS.items():
        e = []
        for t in truth["frames"]:
            bgr = cv2.imread(f"{d}/{t['frame']}.png")
            ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, q, cv2.IMWRITE_JPEG_SAMPLING_FACTOR, sub[s]])
            C = cbcr(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1])
            for mk in t["markers"]:
                true = np.array([mk["u_px"], mk["v_px"]])
                e.append(np.hypot(*(coverage_centroid(C, true + np.array([0.7, -0.5]), 33.0) - true)))
        e = np.array(e)
        print(f"{d} {name}: chroma coverage centroid max {e.max():.3f} px  mean {e.mean():.3f} px", flush=True)


def main():
    if sys.argv[1:2] == ["--encodings"]:
        for d in sys.argv[2:]:
            encodings(d)
        return
    for d in sys.argv[1:]:
        truth = json.load(open(d + "/truth.json"))
        contrast = []
        for fmt, suffix in [("PNG", ".png"), ("JPEG q85 4:2:0", "_q85.jpg")]:
            errs = {m: [] for m in METHODS}
            for t in truth["frames"]:
                global QTABLE
                QTABLE = chroma_qtable(f"{d}/{t['frame']}_q85.jpg")
                rgb = cv2.imread(f"{d}/{t['frame']}{suffix}")[..., ::-1]
                C, Y = cbcr(rgb), luma(rgb)
                yy, xx = np.mgrid[0 : rgb.shape[0], 0 : rgb.shape[1]]
                for mk in t["markers"]:
                    true = np.array([mk["u_px"], mk["v_px"]])
                    start = coverage_centroid(C, true + np.array([0.7, -0.5]), 33.0)
                    for name, f in METHODS.items():
                        errs[name].append(np.hypot(*(f(C, Y, start, 33.0) - true)))
                    if fmt == "PNG":
                        dd = np.hypot(xx - true[0], yy - true[1])
                        contrast.append(Y[dd < 2].mean() - Y[(dd > 5) & (dd < 8)].mean())
            for name in METHODS:
                e = np.array(errs[name])
                print(f"{d} {fmt:>15} {name:38} max {e.max():.3f} px  mean {e.mean():.3f} px", flush=True)
        c = np.array(contrast)
        print(f"{d} luma marker - floor ring (PNG): min {c.min():.1f}, median {np.median(c):.1f}, max {c.max():.1f} levels")


if __name__ == "__main__":
    main()
