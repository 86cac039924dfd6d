"""Speed benchmark: tracking a 17.7 MP frame with ~300 targets, against JPEG decode.

A synthetic 4864 x 3648 frame (the paper's camera) with a 15 x 20 grid of dots of
radius 26 px (about 2100 px per blob, "a few thousand" as in the paper), erf edges,
Gaussian noise, 8-bit, JPEG quality 95, moved by sub-pixel steps between frames.
In the same run:

* decode: ``cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)`` of the encoded frames;
* tracking: a ``HybridTracker(...).session`` set up on the first decoded frame (the
  templates, timed apart as "setup") and ``advance``-d through the others, per frame
  (a whole ``track`` call is this setup plus these frames);
* full-frame detection: ``cv2.adaptiveThreshold`` (mean, block 151) +
  ``cv2.connectedComponentsWithStats``, and ``stereotriax.targets.find_blobs`` when
  present: what re-detecting every frame would cost.

Times are best-of CPU times of this single-threaded process (``cv2.setNumThreads(1)``).
Bar (issue 14): tracking adds at most 0.5x the decode time for the default method
(quintic IC-GN; issue 5's bar was 0.3x for the cubic, now the ``order=3`` option).
Run: ``python benchmarks/tracking.py [--profile]``.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_v, "1")  # single-threaded: CPU time = the work of one core
# ruff: noqa: E402  (the thread limits must be set before numpy is imported)

import argparse
import time

import cv2
import numpy as np
import xarray as xr
from scipy.special import erfc

from stereotriax.tracking import HybridTracker

W, H = 4864, 3648
R_DOT, PITCH = 26.0, 180.0
ROWS, COLS = 15, 20


def render(centers, rng, *, blur=1.2, noise=2.0, nodes=4):
    img = np.full((H, W), 50.0)
    x, wq = np.polynomial.legendre.leggauss(nodes)
    qr, qc = np.meshgrid(0.5 * x, 0.5 * x, indexing="ij")
    qw = np.outer(0.5 * wq, 0.5 * wq)
    ext = int(R_DOT + 5 * blur + 2)
    for cr, cc in centers:
        r0, c0 = int(cr) - ext, int(cc) - ext
        rr, ccg = np.mgrid[r0 : r0 + 2 * ext + 1, c0 : c0 + 2 * ext + 1]
        rho = np.hypot(rr[..., None, None] + qr - cr, ccg[..., None, None] + qc - cc)
        prof = (0.5 * erfc((rho - R_DOT) / (np.sqrt(2) * blur)) * qw).sum((-1, -2))
        img[r0 : r0 + 2 * ext + 1, c0 : c0 + 2 * ext + 1] += 150 * prof
    img += rng.normal(0, noise, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def best_of(fn, repeat=3):
    """Best-of CPU time of this process (single-threaded: the machine is shared, and
    wall-clock time there measures the neighbours' load as much as ours)."""
    best = np.inf
    out = None
    for _ in range(repeat):
        t0 = time.process_time()
        out = fn()
        best = min(best, time.process_time() - t0)
    return best, out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--profile", action="store_true", help="pyinstrument profile of tracking")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)  # one core for everything: decode, detection and tracking
    rng = np.random.default_rng(1)
    rr, cc = np.mgrid[0:ROWS, 0:COLS]
    pos = np.stack([rr.ravel(), cc.ravel()], 1) * PITCH + [
        (H - (ROWS - 1) * PITCH) / 2,
        (W - (COLS - 1) * PITCH) / 2,
    ]
    pos = pos + rng.uniform(-0.5, 0.5, pos.shape)
    n = len(pos)
    t0 = time.perf_counter()
    bufs = []
    for t in range(args.frames):
        img = render(pos + t * np.array([0.37, -0.23]), rng)
        _, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
        bufs.append(buf)
    print(
        f"{n} targets, {W}x{H} frames, {args.frames} frames rendered in "
        f"{time.perf_counter() - t0:.1f} s; JPEG {np.mean([b.size for b in bufs]) / 1e6:.2f} MB"
    )
    dec_times = []
    frames = []
    for b in bufs:
        dt, img = best_of(lambda b=b: cv2.imdecode(b, cv2.IMREAD_GRAYSCALE))
        dec_times.append(dt)
        frames.append(img)
    t_dec = float(np.median(dec_times))
    start = xr.Dataset(
        {
            "u": ("target", pos[:, 1]),
            "v": ("target", pos[:, 0]),
            "area": ("target", np.full(n, np.pi * R_DOT**2)),
        },
        coords={
            "target": np.arange(n),
            "row": ("target", rr.ravel()),
            "col": ("target", cc.ravel()),
        },
    )
    print(f"\nJPEG decode per frame: {t_dec * 1e3:.1f} ms")
    rows = []
    for method, kw in (
        ("icgn", {}),
        ("icgn", {"ptv": "always"}),  # the PTV step for every target, every frame
        ("icgn", {"order": 3}),  # the fast option
        ("biquadratic", {}),
    ):
        tr = HybridTracker(method, progress=False, **kw)
        t1, _ = best_of(lambda tr=tr: tr.session(frames[0], start), repeat=2)
        # the frames after the first, timed on their own: a session set up on frame 0
        # (templates, untimed) advanced through the rest; the difference of two whole
        # runs instead would carry the setup's timing noise into the per-frame figure
        best = np.inf
        for _ in range(3):
            session = tr.session(frames[0], start)
            t0 = time.process_time()
            ds = session.advance(frames[1:])
            best = min(best, time.process_time() - t0)
        per = best / (len(frames) - 1)
        lost = int((ds.status.values != 0).sum())
        opts = ",".join(f"{k}={v}" for k, v in kw.items())
        name = method + (f"({opts})" if opts else "")
        rows.append((name, per, t1, lost))
    # full-frame detection baselines
    img = frames[1]

    def cv_detect():
        b = cv2.adaptiveThreshold(
            img, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY, 151, -15
        )
        return cv2.connectedComponentsWithStats(b, connectivity=8)

    t_cv, _ = best_of(cv_detect)
    t_fb = None
    try:
        from stereotriax.targets import find_blobs

        t_fb, _ = best_of(lambda: find_blobs(img, dot_diameter=2 * R_DOT), repeat=2)
    except Exception as exc:  # the module is written concurrently: optional
        print(f"stereotriax.targets.find_blobs unavailable: {exc!r}")
    print("\nper frame after the first (ms), and as a ratio to the decode:")
    print(f"  {'method':22s} {'ms':>8s} {'x decode':>9s} {'setup ms':>9s} {'not tracked':>12s}")
    for name, per, t1, lost in rows:
        print(f"  {name:22s} {per * 1e3:8.1f} {per / t_dec:9.2f} {t1 * 1e3:9.1f} {lost:12d}")
    print(f"  {'cv2 adaptive+CC':22s} {t_cv * 1e3:8.1f} {t_cv / t_dec:9.2f}")
    if t_fb is not None:
        print(f"  {'targets.find_blobs':22s} {t_fb * 1e3:8.1f} {t_fb / t_dec:9.2f}")
    default = rows[0]
    verdict = "meets" if default[1] <= 0.5 * t_dec else "misses"
    print(f"\nbar: default method adds {default[1] / t_dec:.2f}x decode ({verdict} the 0.5x bar)")
    if args.profile:
        from pyinstrument import Profiler

        prof = Profiler(interval=0.001)
        session = HybridTracker(progress=False).session(frames[0], start)
        prof.start()
        session.advance(frames[1:])
        prof.stop()
        print("pyinstrument (wall clock), default tracker on the frames after the first:")
        print("(time inside the compiled kernels shows as their own root entries)")
        print(prof.output_text(unicode=False, color=False, show_all=False))


if __name__ == "__main__":
    main()
