"""Why the demo's strain map is striped: element-strain scatter against strain, by cause.

The demo (``stereotriax demo``) photographs the specimen at 1/4 of the paper's
resolution through the water-filled cell, rendered without optical blur and with
``4 x 4`` sub-samples per edge pixel; at 2 % axial strain its element strains scatter
about the face mean more than at rest, in bands along the rows. Dots of one row share
one sub-pixel phase after a uniform vertical motion, so an error of the tracker that
follows the phase (a phase-locked bias) becomes an error shared by a row: a stripe.

This script renders the demo's front stereo pair under uniform (lubricated) axial
strain, ``N_STILL`` photos at rest and then 0.5, 1 and 2 % (the truth is uniform: every
element's scatter about the face mean is error), calibrates the cameras from rendered
sheet photos (as ``stereotriax calibrate`` does) and measures every variant through
:meth:`stereotriax.rig.Test.measure` with the nominal cell. Per variant it prints:

* the element axial-strain scatter (SD about the face mean, %) at rest (the rest
  photos after the first, pooled) and at each strain, its ratio to the rest, and the
  share of its variance that the row means carry (1: pure stripes; about 1 / elements
  per row, ~0.1, for independent errors), from noisy photos (the demo's
  ``CameraNoise()``, ``--seeds`` noise seeds pooled);
* the tracker alone, on the noise-free photos of the same renders (8-bit, no JPEG):
  the RMS error of the tracked image displacement along ``v`` against the renderer's
  dot-outline centroids (:func:`stereotriax.synthetic.image_truth`), the share of it
  the image rows carry, and the bias per sub-pixel phase of the true displacement (mean
  error over the targets whose true ``v`` displacement has that fractional part).

Variants: the camera as the demo renders it (``supersample`` 4, no blur) with the
default tracker, with ``subset_pixels="all"``, with ``order=3``, and with every grey
frame smoothed by a Gaussian of 0.6 px before tracking (what a pre-filter in the
tracker would do; diagnosis); the same scene rendered with
``supersample=16`` (the renderer's own share); with an optical blur of 0.6 px
(``CameraNoise(psf_sigma=0.6)``, a lens at f/8, as ``CameraNoise.paper()``); and
``supersample=16`` with that blur. The synthetic truth only scores; the measurement
sees photos, the calibrated cameras and the nominal cell.

Measured (2 seeds; docs/algorithms.md, "Strain maps at rest and under load"): with the
demo's camera the scatter is 0.0083 % at rest and 0.013-0.014 % (1.6-1.7x) at 0.5, 1
and 2 %, whatever the tracker's option; rendered 16 x 16 the same; with a 0.6 px
optical blur 1.3x at 2 % (1.18x with 16 x 16 too), the scatter at rest 0.0105 %; frames
pre-smoothed 0.6 px 1.27x, at rest 0.0086 %. The tracker's error without noise goes
from 0.0048 px RMS (the demo's camera) to 0.0029-0.0033 px (blurred or pre-smoothed).

Run: ``python benchmarks/strain_stripes.py [--seeds 2]`` (about 5 minutes on one core);
``--demo DIR`` prints the same scatter for the results of ``stereotriax demo --out DIR``
(the demo's loading is not uniform: its scatter holds the true variation too).
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
# ruff: noqa: E402  (the thread limits must be set before numpy is imported)

import argparse
import logging
import math
import time
from pathlib import Path

import cv2
import numpy as np
import xarray as xr
from small_strain import front_pair, match_truth  # beside this script

from stereotriax import demo
from stereotriax.calibrate import calibrate_camera_from_photos
from stereotriax.rig import Face, Test
from stereotriax.synthetic import (
    CameraNoise,
    Lubricated,
    RenderOptions,
    TimeSeries,
    ground_truth,
    image_truth,
    render,
)
from stereotriax.targets import TargetGrid
from stereotriax.tracking import HybridTracker

SCALE = 0.25
N_STILL = 4
LEVELS = (0.005, 0.01, 0.02)
DOT = 2.5  # mm, the membrane's dots (test.toml's [specimen] dot_diameter)
PHASES = 10


def scene(supersamples):
    """The rig, the sheet photos' renders and the test renders per supersampling."""
    rig, nominal, specimen, sheet, sheet_clean = front_pair(SCALE)
    eps = np.concatenate([np.zeros(N_STILL), LEVELS])
    times = np.arange(eps.size, dtype=float)
    deformation = Lubricated(eps_a=TimeSeries(times, eps))
    states = np.concatenate([[0.0], times[N_STILL:]])  # the rest photos share a render
    series = {}
    for ss in supersamples:
        ro = RenderOptions(supersample=ss)
        clean = {
            n: [render(cam, specimen, deformation, t, cell=rig.cell, options=ro) for t in states]
            for n, cam in rig.cameras.items()
        }
        series[ss] = {n: [c[0]] * N_STILL + c[1:] for n, c in clean.items()}
    truth = image_truth(
        rig,
        ground_truth(specimen, deformation, times, ["front"]),
        specimen=specimen,
        deformation=deformation,
        centroids=True,
    )
    return {
        "rig": rig, "sheet": sheet, "sheet_clean": sheet_clean, "series": series,
        "eps": eps, "times": times, "truth": truth, "cell": nominal,
    }  # fmt: skip


def calibrated_cameras(sc, rng):
    """Each camera calibrated from one noisy sheet photo, as ``stereotriax calibrate``."""
    noise = CameraNoise()
    return {
        n: calibrate_camera_from_photos(
            [noise.apply(img, rng=rng)], sc["sheet"].known_xyz(), name=n,
            dot_diameter=sc["sheet"].dot_diameter,
        ).camera
        for n, img in sc["sheet_clean"].items()
    }  # fmt: skip


def photos(sc, supersample, noise, rng):
    return {
        n: [noise.apply(img, rng=rng, time=t) for img, t in zip(fr, sc["times"], strict=True)]
        for n, fr in sc["series"][supersample].items()
    }


def measure(sc, cameras, photo_set, tracker, smooth=0.0):
    """The run's Measurement; ``smooth``: a Gaussian of this sigma (px) on every grey
    frame before tracking (what a pre-filter in the tracker would do; diagnosis)."""
    face = Face(name="front", cameras=cameras, cell=sc["cell"])
    test = Test([face], grid=TargetGrid(layout="square"), tracker=tracker, dot_diameter=DOT)

    def grey(f):
        g = cv2.cvtColor(f, cv2.COLOR_RGB2GRAY)
        return cv2.GaussianBlur(g.astype(np.float32), (0, 0), smooth) if smooth else g

    frames = {n: [grey(f) for f in fr] for n, fr in photo_set.items()}
    return test.measure(frames, times=sc["times"], first={n: f[0] for n, f in photo_set.items()})


def row_share(values, rows):
    """Share of the variance of ``values`` (about their mean) that the row means carry."""
    ok = np.isfinite(values)
    x, r = values[ok] - values[ok].mean(), rows[ok]
    if x.size < 2 or not np.any(x):
        return math.nan
    means = {k: x[r == k].mean() for k in np.unique(r)}
    return float(np.sum([means[k] ** 2 for k in r]) / np.sum(x**2))


def element_scatter(m):
    """Per frame: SD of eps_a about the face mean (fraction), and its row share."""
    e = m.strains["eps_a"]
    if "face" in e.dims:
        e = e.sel(face="front")
    rows = np.asarray(e["row"].values if "row" in e.coords else np.zeros(e.sizes["element"]))
    vals = e.transpose("time", "element").values
    sd = np.array([np.nanstd(v) for v in vals])
    share = np.array([row_share(v, rows) for v in vals])
    return sd, share


def tracker_errors(sc, m):
    """Noise-free tracker error along v per camera: (errors (frame, target), rows,
    true displacement (frame, target)), matched to the truth's centroids within 1 px."""
    out = []
    for n, tr in m.tracks.items():
        tv = tr["v"].values
        hit, idx, _, gv = match_truth(tr, sc["truth"], n, centroids=True)
        dm = tv[N_STILL:, hit] - tv[0, hit]
        dt = gv[N_STILL:, idx] - gv[0, idx]
        rows = tr["row"].values[hit] if "row" in tr.coords else np.zeros(hit.sum())
        out.append((dm - dt, rows, dt))
    return out


def summarise_tracker(errs):
    e = np.concatenate([x.ravel() for x, _, _ in errs])
    rms = float(np.sqrt(np.nanmean(e**2)))
    share = np.nanmean([row_share(x[k], r) for x, r, _ in errs for k in range(x.shape[0])])
    ph = np.concatenate([np.mod(t, 1.0).ravel() for _, _, t in errs])
    b = np.clip(np.rint(ph * PHASES).astype(int) % PHASES, 0, PHASES - 1)
    bias = np.array([np.nanmean(e[b == i]) if np.any(b == i) else np.nan for i in range(PHASES)])
    return rms, share, bias


VARIANTS = (
    # name, supersample, optical blur (px), tracker options, pre-smoothing (px)
    ("demo camera (ss 4, no blur)", 4, 0.0, {}, 0.0),
    ("demo camera, subset_pixels=all", 4, 0.0, {"subset_pixels": "all"}, 0.0),
    ("demo camera, tracker order=3", 4, 0.0, {"order": 3}, 0.0),
    ("demo camera, pre-smoothed 0.6 px", 4, 0.0, {}, 0.6),
    ("rendered supersample 16", 16, 0.0, {}, 0.0),
    ("0.6 px optical blur (ss 4)", 4, 0.6, {}, 0.0),
    ("supersample 16 + 0.6 px blur", 16, 0.6, {}, 0.0),
)


def demo_table(folder):
    """The same scatter on a demo's own results (``stereotriax demo --out folder``)."""
    e = xr.open_dataset(Path(folder) / "results.nc", group="strains")["eps_a"]
    e = e.sel(face="front") if "face" in e.dims else e
    vals = e.transpose("time", "element").values
    rows = e["row"].values
    mean = np.nanmean(vals, axis=1)
    n_rest = demo.DemoSettings().n_stationary
    sd = np.nanstd(vals, axis=1)
    rest = float(np.sqrt(np.mean(sd[1:n_rest] ** 2)))
    print(f"{folder}: element eps_a scatter about the face mean, % (ratio to rest; row share)")
    print(f"  rest (photos 1-{n_rest - 1} against photo 0): {rest * 100:.4f} %")
    for level in LEVELS:
        k = int(np.argmin(np.abs(mean - level)))
        print(
            f"  frame {k:2d}, face mean {mean[k]:.3%}: {sd[k] * 100:.4f} % "
            f"{sd[k] / rest:4.2f}x ({row_share(vals[k], rows):.2f})"
        )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=2, help="noise seeds pooled (default 2)")
    ap.add_argument("--demo", help="only print the scatter of this demo folder's results")
    args = ap.parse_args(argv)
    if args.demo:
        demo_table(args.demo)
        return
    logging.getLogger("stereotriax").setLevel(logging.ERROR)
    clock = time.perf_counter()
    sc = scene(sorted({v[1] for v in VARIANTS}))
    cams = calibrated_cameras(sc, np.random.default_rng(99))
    print(
        f"scale {SCALE}, front pair through the nominal cell, uniform axial strain "
        f"{', '.join(f'{x:.1%}' for x in LEVELS)} after {N_STILL} photos at rest; "
        f"{args.seeds} noise seeds; cameras calibrated from one sheet photo each"
    )
    head = "".join(f"{f'{x:.1%}':>16s}" for x in LEVELS)
    print("\nelement eps_a scatter about the face mean, % (ratio to rest; row share)")
    print(f"  {'variant':34s} {'rest':>14s}{head}")
    tracked = {}
    for name, ss, blur, kw, smooth in VARIANTS:
        noise = CameraNoise(psf_sigma=blur) if blur else CameraNoise()
        tracker = HybridTracker(progress=False, **kw)
        sds, shares = [], []
        for seed in range(args.seeds):
            pset = photos(sc, ss, noise, np.random.default_rng(seed))
            m = measure(sc, cams, pset, tracker, smooth)
            sd, share = element_scatter(m)
            sds.append(sd)
            shares.append(share)
        sd, share = np.array(sds), np.array(shares)
        rest = float(np.sqrt(np.mean(sd[:, 1:N_STILL] ** 2)))
        rest_share = float(np.nanmean(share[:, 1:N_STILL]))
        cells = f"{rest * 100:8.4f} ({rest_share:.2f})"
        for k in range(N_STILL, sd.shape[1]):
            s = float(np.sqrt(np.mean(sd[:, k] ** 2)))
            cells += f"  {s * 100:.4f} {s / rest:4.2f}x ({np.nanmean(share[:, k]):.2f})"
        print(f"  {name:34s} {cells}")
        none = CameraNoise.none().replace(psf_sigma=blur) if blur else CameraNoise.none()
        m0 = measure(sc, cams, photos(sc, ss, none, np.random.default_rng(0)), tracker, smooth)
        tracked[name] = summarise_tracker(tracker_errors(sc, m0))
    print(
        "\ntracker alone, noise-free photos: error of the v displacement against the true "
        "dot centroids, px"
    )
    print(
        f"  {'variant':34s} {'RMS':>8s} {'row share':>9s}   bias per phase of the true "
        "v displacement " + " ".join(f"{p / PHASES:.1f}" for p in range(PHASES))
    )
    for name, (rms, share, bias) in tracked.items():
        print(f"  {name:34s} {rms:8.5f} {share:9.2f}   " + " ".join(f"{b:+.4f}" for b in bias))
    print(f"\n{time.perf_counter() - clock:.0f} s")


if __name__ == "__main__":
    main()
