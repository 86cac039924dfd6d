"""Full-frame target detection on a 17.7 MP frame against OpenCV's Gaussian adaptive threshold.

Run:  python benchmarks/detect.py [--repeat 5]

Draws a 4864x3648 frame (the paper's camera) with ~300 anti-aliased dots of 40-60 px
diameter on an unevenly lit membrane with noise, then times in the same process:

* baseline: ``cv2.adaptiveThreshold(ADAPTIVE_THRESH_GAUSSIAN_C, block 251, C 15)`` +
  ``cv2.connectedComponentsWithStats`` (+ the same size window to count dots);
* ``find_blobs`` (fast local mean, components, perimeter, holes, noise rejection;
  binary and weighted centroids);
* ``TargetGrid.detect`` (the above + numbering from a seed).

Prints per-frame times (best of the repeats: the machine is shared), the speed-up,
the number of targets each found and the largest centroid difference between the
matched sets.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from stereotriax.targets import TargetGrid, find_blobs


def frame(rng):
    h, w = 3648, 4864
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    img = (170 + 40 * np.sin(xx / w * 3.0) * np.cos(yy / h * 2.0)).astype(np.float32)
    pts = []
    for r in range(15):
        for c in range(20):
            u = 500 + c * 200 + 30 * np.sin(r / 3) + rng.normal(0, 2)
            v = 350 + r * 200 + 20 * np.cos(c / 4) + rng.normal(0, 2)
            d = 40 + 20 * (c / 19)  # 40-60 px diameter across the frame
            pts.append((u, v, d))
    img = img.astype(np.uint8)
    for u, v, d in pts:
        cv2.circle(img, (round(u * 16), round(v * 16)), round(d / 2 * 16), 45, -1, cv2.LINE_AA, 4)
    noise = rng.normal(0, 2.0, img.shape).astype(np.float32)
    img = np.clip(img + noise, 0, 255).astype(np.uint8)
    return img, np.array(pts)


def baseline(img, block, offset, d_expected):
    mask = cv2.adaptiveThreshold(
        img, 255, cv2.ADAPTIVE_THRESH_GAUSSIAN_C, cv2.THRESH_BINARY_INV, block, offset
    )
    _n, _, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    area = stats[1:, cv2.CC_STAT_AREA]
    a0 = np.pi * d_expected**2 / 4
    keep = (area > a0 / 4) & (area < a0 * 4)
    return cents[1:][keep]


def timeit(fn, repeat):
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return float(np.min(times)), out


def match(a, b):
    d = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
    return d.min(axis=1)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    rng = np.random.default_rng(1)
    img, pts = frame(rng)
    d, block, offset = 50.0, 251, 15
    print(f"frame {img.shape[1]}x{img.shape[0]} ({img.size / 1e6:.1f} MP), {len(pts)} dots")
    cv2.setNumThreads(cv2.getNumThreads())
    t_base, c_base = timeit(lambda: baseline(img, block, offset, d), args.repeat)
    kw = {"dot_diameter": d, "block": block, "offset": offset, "polarity": "dark"}
    t_bin, ds_bin = timeit(lambda: find_blobs(img, **kw), args.repeat)
    t_w, ds_w = timeit(lambda: find_blobs(img, centroid="weighted", **kw), args.repeat)
    grid = TargetGrid(dot_diameter=d, polarity="dark", offset=offset, block_factor=block / d)
    o = tuple(pts[7 * 20 + 10, :2])
    t_det, ds_det = timeit(lambda: grid.detect(img, origin=o), args.repeat)
    p_bin = np.stack([ds_bin.u, ds_bin.v], 1)
    p_w = np.stack([ds_w.u, ds_w.v], 1)
    dd = match(p_bin, c_base)
    truth = pts[:, :2]
    print(f"{'method':58s} {'s/frame':>8s} {'speed-up':>8s} {'targets':>8s}")
    print(
        f"{'cv2.adaptiveThreshold(GAUSSIAN_C, 251) + CCWithStats':58s} {t_base:8.3f} "
        f"{1.0:8.2f} {len(c_base):8d}"
    )
    print(
        f"{'find_blobs (binary centroid)':58s} {t_bin:8.3f} {t_base / t_bin:8.2f} "
        f"{ds_bin.sizes['target']:8d}"
    )
    print(
        f"{'find_blobs (weighted centroid)':58s} {t_w:8.3f} {t_base / t_w:8.2f} "
        f"{ds_w.sizes['target']:8d}"
    )
    print(
        f"{'TargetGrid.detect (weighted, + numbering from a seed)':58s} {t_det:8.3f} "
        f"{t_base / t_det:8.2f} {ds_det.sizes['target']:8d}"
    )
    print(
        f"same targets: every fast blob within {dd.max():.4f} px of a baseline blob "
        f"(median {np.median(dd):.4f} px); baseline count {len(c_base)}, fast {len(p_bin)}"
    )
    print(
        f"vs drawn centres: binary max {match(p_bin, truth).max():.3f} px, "
        f"weighted max {match(p_w, truth).max():.3f} px"
    )


if __name__ == "__main__":
    main()
