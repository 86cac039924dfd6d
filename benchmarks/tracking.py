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

Times are CPU times of this single-threaded process (``cv2.setNumThreads(1)``), taken
*interleaved*: each of ``--rounds`` rounds decodes every frame, then runs every method
(and the detection baselines) once, so that a neighbour's load on the shared machine
falls on the decode and the tracking alike. Each round gives each method its ratio to
that round's decode; the table prints the median over the rounds with the spread
(smallest and largest ratio). Three earlier best-of runs, decode and tracking timed
apart, gave 0.48x, 0.65x and 0.72x for the same code.
Bar (issue 14): tracking adds at most 0.5x the decode time for the default method
(quintic IC-GN; issue 5's bar was 0.3x for the cubic, now the ``order=3`` option).
Run: ``python benchmarks/tracking.py [--rounds 7] [--profile]``.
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


def cpu(fn):
    """CPU time of one call of ``fn`` in this process, and its result."""
    t0 = time.process_time()
    out = fn()
    return time.process_time() - t0, out


def interleaved(bufs, frames, start, trackers, detectors, n_rounds):
    """Time decode, tracking and detection in rounds, each round all of them once.

    Returns the decode time per frame of each round, and per method the time per frame
    of each round, the setup times (trackers), the ratios to the same round's decode and
    the targets not tracked in the last round (trackers).
    """
    dec, per, setup, ratio = [], {k: [] for k in trackers}, {k: [] for k in trackers}, {}
    lost = {}
    for _ in range(n_rounds):
        # one round: decode every frame, then every method once, all in the same minute
        t_dec = np.median(
            [cpu(lambda b=b: cv2.imdecode(b, cv2.IMREAD_GRAYSCALE))[0] for b in bufs]
        )
        dec.append(t_dec)
        for name, tr in trackers.items():
            t1, session = cpu(lambda tr=tr: tr.session(frames[0], start))
            t, ds = cpu(lambda s=session: s.advance(frames[1:]))
            setup[name].append(t1)
            per[name].append(t / (len(frames) - 1))
            ratio.setdefault(name, []).append(per[name][-1] / t_dec)
            lost[name] = int((ds.status.values != 0).sum())
        for name, fn in detectors.items():
            t, _ = cpu(fn)
            per.setdefault(name, []).append(t)
            ratio.setdefault(name, []).append(t / t_dec)
    return dec, per, setup, ratio, lost


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--rounds", type=int, default=7, help="interleaved timing rounds")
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
    frames = [cv2.imdecode(b, cv2.IMREAD_GRAYSCALE) for b in bufs]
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
    variants = (
        ("icgn", {}),
        ("icgn", {"ptv": "always"}),  # the PTV step for every target, every frame
        ("icgn", {"order": 3}),  # the fast option
        ("biquadratic", {}),
    )
    trackers = {}
    for method, kw in variants:
        opts = ",".join(f"{k}={v}" for k, v in kw.items())
        name = method + (f"({opts})" if opts else "")
        trackers[name] = HybridTracker(method, progress=False, **kw)
        trackers[name].session(frames[0], start).advance(frames[1:2])  # compile, warm up
    img = frames[1]

    def cv_detect():
        b = cv2.adaptiveThreshold(
            img, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY, 151, -15
        )
        return cv2.connectedComponentsWithStats(b, connectivity=8)

    def fb_detect():
        from stereotriax.targets import find_blobs

        return find_blobs(img, dot_diameter=2 * R_DOT)

    detectors = {"cv2 adaptive+CC": cv_detect, "targets.find_blobs": fb_detect}
    dec, per, setup, ratio, lost = interleaved(
        bufs, frames, start, trackers, detectors, args.rounds
    )
    dec = np.array(dec)
    print(
        f"\nJPEG decode per frame: median {np.median(dec) * 1e3:.1f} ms "
        f"({dec.min() * 1e3:.1f}-{dec.max() * 1e3:.1f} over {args.rounds} rounds)"
    )
    print(
        "\nper frame after the first (ms) and as a ratio to the same round's decode: "
        f"median (smallest-largest) over {args.rounds} interleaved rounds"
    )
    print(
        f"  {'method':22s} {'ms':>8s} {'x decode':>9s} {'spread':>12s} {'setup ms':>9s} "
        f"{'not tracked':>12s}"
    )
    for name, r in ratio.items():
        r = np.array(r)
        su = f"{np.median(setup[name]) * 1e3:9.1f}" if name in setup else " " * 9
        lo = f"{lost[name]:12d}" if name in lost else ""
        print(
            f"  {name:22s} {np.median(per[name]) * 1e3:8.1f} {np.median(r):9.2f} "
            f"{f'{r.min():.2f}-{r.max():.2f}':>12s} {su} {lo}"
        )
    default = np.array(ratio["icgn"])
    verdict = "meets" if np.median(default) <= 0.5 else "misses"
    print(
        f"\nbar: default method adds {np.median(default):.2f}x decode (median; "
        f"{default.min():.2f}-{default.max():.2f}), {verdict} the 0.5x bar"
    )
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
