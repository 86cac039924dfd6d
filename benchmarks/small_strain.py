"""Where the image path's small-strain bias comes from (axial strain 1e-5 to 3e-4).

A front stereo pair at 1/4 of the paper's resolution photographs the specimen through
the water-filled cell: ``N_STILL`` photos at rest, then uniform (lubricated) axial
strains of 1e-5, 3e-5, 1e-4 and 3e-4. Each noise seed draws its own calibration-sheet
photos (the cameras are calibrated from them, as ``stereotriax calibrate`` does) and
its own test photos; the test is measured through :meth:`stereotriax.rig.Test.measure`
with the nominal cell, and scored on the stiffness's axial strain increment (the
regression axial strain over ``H0``, :meth:`stereotriax.rig.Measurement.analyse`), as
``stereotriax run`` computes it. The table
gives the strain error (measured - truth, in 1e-6) per strain level as mean +/- sd
over the seeds: the mean is the bias a seed does not change, the sd the noise.

The variants (each seed's photos are shared by all of them, so their differences are
paired):

``baseline``
    calibrated cameras, the dots' eccentricity corrected (``dot_diameter=2.5``),
    strains counted from the first photo, quintic IC-GN (the tracker's default).
``reference = mean of N rest photos``
    the same run, strains counted from the mean of the first N photos at rest
    (``Measurement.analyse(reference_frames=N)``).
``true cameras``
    the synthetic truth's cameras instead of the calibrated ones (diagnosis only).
``no eccentricity correction``
    ``dot_diameter=None``.
``noise-free first photo``
    the first photo without sensor noise (still JPEG): the reference's noise removed.
``tracker order=3``
    the cubic B-spline interpolant of the IC-GN (``HybridTracker(order=3)``).
``photos with a 0.6 px optical blur``
    ``CameraNoise(psf_sigma=0.6)`` on sheet and test photos (the demo's have none).
``photos pre-smoothed 0.8 px``
    a Gaussian (sigma 0.8 px) on every grey frame before tracking (a pre-filter).
``noise-free: ...``
    no sensor noise and no JPEG anywhere (8-bit only; ``JPEG``: the test photos
    compressed as the noisy ones are); one run each; ``in air``: the specimen
    rendered and measured without the cell (refraction out of the path). Without
    noise to dither it, the 8-bit rounding locks shifts of a few thousandths of a
    pixel: their 1e-5 and 3e-5 columns are not a tracker bias.

``noise-free: ..., rendered supersample 16``: the test photos rendered with 16 x 16
sub-samples per edge pixel instead of the default 4 x 4 (the renderer's own share).

A second table runs the baseline alone over more seeds (``--reference-seeds``) to tell
how much of the noise the first photo carries: the sd of the strain error when strains
are counted from the mean of N rest photos, against the sd from the first photo alone.

Then the tracker alone: the gain of the tracked image displacements along ``v``
against the renderer's true ones (``image_truth``), per camera and strain level.

The rendered cell is the nominal one (``RefractiveCell()`` equals
``demo.NOMINAL_CELL``), which the script checks: refraction enters only through the
model, not through a wrong cell.

Run: ``python benchmarks/small_strain.py`` (about 3 minutes on one core;
``--seeds 2`` for a quick look).
"""

from __future__ import annotations

import argparse
import logging
import math
import time

import cv2
import numpy as np
import xarray as xr
from scipy.spatial import cKDTree

from stereotriax import demo, synthetic
from stereotriax.calibrate import calibrate_camera_from_photos
from stereotriax.refraction import RefractiveCell
from stereotriax.rig import Face, Test
from stereotriax.sheet import CalibrationSheet
from stereotriax.synthetic import (
    CameraNoise,
    Lubricated,
    RenderOptions,
    TimeSeries,
    ground_truth,
    image_truth,
    paper_rig,
    render,
)
from stereotriax.synthetic.rig import calibration_sheet
from stereotriax.targets import TargetGrid
from stereotriax.tracking import HybridTracker

SCALE = 0.25
N_STILL = 4
LEVELS = (1e-5, 3e-5, 1e-4, 3e-4)
H0, D0 = demo.NOMINAL_SPECIMEN["height"], demo.NOMINAL_SPECIMEN["diameter"]
DOT = 2.5  # mm, the membrane's dots (test.toml's [specimen] dot_diameter)


def front_pair(scale=SCALE):
    """The demo's front stereo pair through the nominal cell: ``rig, nominal cell,
    specimen, sheet`` and the noise-free sheet photo of each camera (in air)."""
    rig = paper_rig(scale=scale, faces=("front",))
    nominal = RefractiveCell(**demo.NOMINAL_CELL)
    if rig.cell != nominal:
        raise SystemExit(f"the rendered cell {rig.cell} is not the nominal one {nominal}")
    c = np.mean([cam.center for cam in rig.cameras.values()], axis=0)
    sheet = CalibrationSheet(
        outer_radius=demo.NOMINAL_CELL["outer_radius"], reference_angle=math.atan2(c[0], c[2])
    )
    surface = calibration_sheet(sheet=sheet)
    opts = RenderOptions(platen_extent=0.0)
    sheet_clean = {
        n: render(cam, surface, None, 0.0, cell=None, options=opts)
        for n, cam in rig.cameras.items()
    }
    return rig, nominal, synthetic.Specimen(), sheet, sheet_clean


def scene():
    """The rig, the sheet, and every noise-free rendering (each drawn once)."""
    rig, nominal, specimen, sheet, sheet_clean = front_pair()
    # frame i of the series is at time i: at rest, then the strain levels
    eps = np.concatenate([np.zeros(N_STILL), LEVELS])
    times = np.arange(eps.size, dtype=float)
    deformation = Lubricated(eps_a=TimeSeries(times, eps))
    # the rest frames share one rendering (nothing moves); only their noise differs
    states = np.concatenate([[0.0], times[N_STILL:]])
    clean = {
        n: [render(cam, specimen, deformation, t, cell=rig.cell) for t in states]
        for n, cam in rig.cameras.items()
    }
    series = {n: [c[0]] * N_STILL + c[1:] for n, c in clean.items()}
    air = {
        n: [render(cam, specimen, deformation, t, cell=None) for t in states]
        for n, cam in rig.cameras.items()
    }
    series_air = {n: [c[0]] * N_STILL + c[1:] for n, c in air.items()}
    fine = RenderOptions(supersample=16)
    sharp = {
        n: [render(cam, specimen, deformation, t, cell=rig.cell, options=fine) for t in states]
        for n, cam in rig.cameras.items()
    }
    series_fine = {n: [c[0]] * N_STILL + c[1:] for n, c in sharp.items()}
    truth = image_truth(rig, ground_truth(specimen, deformation, times, ["front"]))
    return {
        "rig": rig,
        "sheet": sheet,
        "sheet_clean": sheet_clean,
        "series": series,
        "series_air": series_air,
        "series_fine": series_fine,
        "eps": eps,
        "times": times,
        "truth": truth,
        "cell": nominal,
    }


def photographs(sc, rng, noise, *, clean_first=False, series="series"):
    """Sheet photos and test photos (RGB uint8) of every camera, drawn from ``rng``."""
    none = CameraNoise(full_well=math.inf, read_noise=0.0, jpeg_quality=noise.jpeg_quality)
    sheet = {n: noise.apply(img, rng=rng) for n, img in sc["sheet_clean"].items()}
    test = {}
    for n, frames in sc[series].items():
        test[n] = [
            (none if (clean_first and i == 0) else noise).apply(img, rng=rng, time=t)
            for i, (img, t) in enumerate(zip(frames, sc["times"], strict=True))
        ]
    return sheet, test


def calibrate(sc, sheet_photos):
    """Each camera calibrated from its sheet photo, as ``stereotriax calibrate`` does."""
    return {
        n: calibrate_camera_from_photos(
            [sheet_photos[n]], sc["sheet"].known_xyz(), name=n,
            dot_diameter=sc["sheet"].dot_diameter,
        ).camera
        for n in sc["rig"].cameras
    }  # fmt: skip


def measure(sc, cameras, photos, *, dot_diameter=DOT, order=5, blur=0.0, cell=True):
    """The run's Measurement (points, element and regression strains).

    ``order``: the tracker's B-spline order; ``blur``: a Gaussian of this sigma (px)
    applied to the grey frames before tracking (a pre-filter, for diagnosis);
    ``cell=False``: photos taken in air.
    """
    face = Face(name="front", cameras=cameras, cell=sc["cell"] if cell else None)
    test = Test(
        [face],
        grid=TargetGrid(layout="square"),
        tracker=HybridTracker(method="icgn", order=order, progress=False),
        dot_diameter=dot_diameter,
    )

    def grey(f):
        g = cv2.cvtColor(f, cv2.COLOR_RGB2GRAY)
        return cv2.GaussianBlur(g, (0, 0), blur) if blur else g

    frames = {n: [grey(f) for f in fr] for n, fr in photos.items()}
    m = test.measure(frames, times=sc["times"], first={n: fr[0] for n, fr in photos.items()})
    return m


def strain_error(m, eps, reference_frames=1):
    """The stiffness's axial strain increment (regression over H0) minus truth, per frame.

    Counted from the mean of the first ``reference_frames`` photos
    (``Measurement.analyse(reference_frames=...)``); the test log is the truth's
    ``q = E eps`` (any ``q`` serves: only the strain increments are scored).
    """
    log = xr.Dataset({"deviator_stress": ("time", 1e5 * eps)}, coords={"time": m.points["time"]})
    st = m.analyse(test_log=log, height=H0, diameter=D0, reference_frames=reference_frames)
    return st.stiffness["eps_a"].sel(source="local_whole").values - eps


def match_truth(track, truth, camera, *, centroids=False):
    """The tracked targets of ``camera`` matched to the truth by their first-frame
    position (within 1 px): ``hit (target,) bool`` (tracked targets matched), ``idx``
    (their truth index) and the truth's ``u, v (time, truth target)`` (the projected
    centres, or with ``centroids`` the dot-outline centroids)."""
    sfx = "_centroid" if centroids else ""
    gu = truth[f"u{sfx}"].sel(camera=camera).values
    gv = truth[f"v{sfx}"].sel(camera=camera).values
    tu, tv = track["u"].values[0], track["v"].values[0]
    ok0 = np.isfinite(gu[0]) & np.isfinite(gv[0])
    tree = cKDTree(np.c_[gu[0][ok0], gv[0][ok0]])
    d, j = tree.query(np.c_[np.nan_to_num(tu, nan=-1e9), np.nan_to_num(tv, nan=-1e9)])
    hit = d < 1.0
    return hit, np.flatnonzero(ok0)[j[hit]], gu, gv


def tracker_gain(sc, m):
    """Tracked over true image displacement (v, then u), per camera, per loaded frame.

    Targets are matched to the truth by their first-frame position (within 1 px); the
    gain is the least-squares slope through the origin of tracked on true
    displacement over the matched targets.
    """
    out = {}
    for n, tr in m.tracks.items():
        tu, tv = tr["u"].values, tr["v"].values  # (time, target)
        hit, idx, gu, gv = match_truth(tr, sc["truth"], n)
        gains = []
        for k in range(N_STILL, tu.shape[0]):
            row = []
            for meas, true in ((tv, gv), (tu, gu)):
                dm = meas[k, hit] - meas[0, hit]
                dt = true[k, idx] - true[0, idx]
                use = np.isfinite(dm) & np.isfinite(dt)
                row.append(float(np.sum(dm[use] * dt[use]) / np.sum(dt[use] ** 2)))
            gains.append(row)
        out[n] = np.array(gains)
    return out


def fmt(errors):
    """``mean +/- sd`` in 1e-6 per strain level (rest frames pooled as the first)."""
    e = np.asarray(errors) * 1e6  # (seed, frame)
    cells = []
    rest = e[:, 1:N_STILL].ravel()
    cells.append(f"{rest.mean():+6.2f} +/- {rest.std(ddof=1):4.2f}" if rest.size > 1 else "")
    for k in range(N_STILL, e.shape[1]):
        col = e[:, k]
        sd = col.std(ddof=1) if col.size > 1 else float("nan")
        cells.append(f"{col.mean():+6.2f} +/- {sd:4.2f}")
    return cells


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=6, help="noise seeds (default 6)")
    parser.add_argument(
        "--reference-seeds", type=int, default=16,
        help="seeds of the baseline alone, for the reference-noise table (default 16)",
    )  # fmt: skip
    args = parser.parse_args()
    logging.getLogger("stereotriax").setLevel(logging.ERROR)  # "no global strains": no ram
    clock = time.perf_counter()
    sc = scene()
    noise = CameraNoise()
    eps, true_cams = sc["eps"], dict(sc["rig"].cameras)
    rows = {}
    refs = {}  # the baseline over more seeds: the reference's share of the noise

    def add(name, err):
        rows.setdefault(name, []).append(err)

    for seed in range(args.seeds):
        sheet, photos = photographs(sc, np.random.default_rng(seed), noise)
        cams = calibrate(sc, sheet)
        base = measure(sc, cams, photos)
        add("baseline (calibrated, ecc. corrected, ref photo 0)", strain_error(base, eps))
        for n_ref in (1, 2, N_STILL):
            refs.setdefault(n_ref, []).append(strain_error(base, eps, n_ref))
        for n_ref in (2, N_STILL):
            add(
                f"reference = mean of {n_ref} rest photos",
                strain_error(base, eps, n_ref),
            )
        add("true cameras (diagnosis only)", strain_error(measure(sc, true_cams, photos), eps))
        m = measure(sc, cams, photos, dot_diameter=None)
        add("no eccentricity correction", strain_error(m, eps))
        _, clean0 = photographs(sc, np.random.default_rng(seed), noise, clean_first=True)
        add("noise-free first photo (JPEG kept)", strain_error(measure(sc, cams, clean0), eps))
        m = measure(sc, cams, photos, order=3)
        add("tracker order=3 (cubic B-spline)", strain_error(m, eps))
        blurred = noise.replace(psf_sigma=0.6)
        sheet_b, photos_b = photographs(sc, np.random.default_rng(seed), blurred)
        m = measure(sc, calibrate(sc, sheet_b), photos_b)
        add("photos with a 0.6 px optical blur (PSF)", strain_error(m, eps))
        m = measure(sc, cams, photos, blur=0.8)
        add("photos pre-smoothed 0.8 px", strain_error(m, eps))
        if seed == 0:
            gains = {"noisy (seed 0)": tracker_gain(sc, base)}
    for seed in range(args.seeds, args.reference_seeds):
        sheet, photos = photographs(sc, np.random.default_rng(seed), noise)
        base = measure(sc, calibrate(sc, sheet), photos)
        for n_ref in (1, 2, N_STILL):
            refs.setdefault(n_ref, []).append(strain_error(base, eps, n_ref))
    # seed-independent: no noise, no JPEG (8-bit only)
    none = CameraNoise.none()
    sheet, photos = photographs(sc, np.random.default_rng(0), none)
    clean = measure(sc, calibrate(sc, sheet), photos)
    add("noise-free: calibrated", strain_error(clean, eps))
    clean_true = measure(sc, true_cams, photos)
    add("noise-free: true cameras", strain_error(clean_true, eps))
    m = measure(sc, true_cams, photos, order=3)
    add("noise-free: true cameras, tracker order=3", strain_error(m, eps))
    gains["noise-free, order=3"] = tracker_gain(sc, m)
    m = measure(sc, true_cams, photos, blur=0.8)
    add("noise-free: true cameras, photos pre-smoothed 0.8 px", strain_error(m, eps))
    gains["noise-free, pre-smoothed"] = tracker_gain(sc, m)
    _, photos_b = photographs(sc, np.random.default_rng(0), none.replace(psf_sigma=0.6))
    m = measure(sc, true_cams, photos_b)
    add("noise-free: true cameras, 0.6 px PSF", strain_error(m, eps))
    gains["noise-free, 0.6 px PSF"] = tracker_gain(sc, m)
    jpeg = none.replace(jpeg_quality=noise.jpeg_quality)
    _, photos_j = photographs(sc, np.random.default_rng(0), jpeg)
    m = measure(sc, true_cams, photos_j)
    add(f"noise-free: true cameras, JPEG {noise.jpeg_quality}", strain_error(m, eps))
    _, photos_f = photographs(sc, np.random.default_rng(0), none, series="series_fine")
    m = measure(sc, true_cams, photos_f)
    add("noise-free: true cameras, rendered supersample 16", strain_error(m, eps))
    gains["noise-free, supersample 16"] = tracker_gain(sc, m)
    _, photos_air = photographs(sc, np.random.default_rng(0), none, series="series_air")
    m = measure(sc, true_cams, photos_air, cell=False)
    add("noise-free: true cameras, in air (no cell)", strain_error(m, eps))
    gains["noise-free"] = tracker_gain(sc, clean_true)

    head = ["rest (ref 0)"] + [f"{lv:.0e}" for lv in LEVELS]
    print(
        f"strain error (measured - truth), 1e-6, mean +/- sd over {args.seeds} seeds "
        f"(noise-free rows: one run); scale {SCALE}, front pair through the nominal cell"
    )
    print(f"{'variant':54s}" + "".join(f"{h:>16s}" for h in head))
    for name, errs in rows.items():
        print(f"{name:54s}" + "".join(f"{c:>16s}" for c in fmt(errs)))
    n_seeds = len(refs[1])
    print(
        f"\nreference noise: the baseline over {n_seeds} seeds, strains from the mean of "
        "the first N rest photos; sd over seeds and loaded levels pooled, 1e-6, and its "
        "ratio to N = 1 (expected sqrt((1 + 1/N) / 2))"
    )
    sd1 = None
    for n_ref, errs in refs.items():
        e = np.asarray(errs)[:, N_STILL:] * 1e6
        sd = float(np.sqrt(np.mean(np.var(e, axis=0, ddof=1))))
        bias = e.mean(axis=0)
        sd1 = sd if sd1 is None else sd1
        print(
            f"  N = {n_ref}: sd {sd:.2f} (ratio {sd / sd1:.2f}, expected "
            f"{math.sqrt((1 + 1 / n_ref) / 2):.2f}); mean per level "
            + " ".join(f"{b:+.2f}" for b in bias)
        )
    print("\ntracker gain: tracked / true image displacement along v, per camera and level")
    for label, g in gains.items():
        for n, v in g.items():
            print(f"  {label:26s} {n:12s}" + "".join(f"{x:9.4f}" for x in v[:, 0]))
    print(f"\n{time.perf_counter() - clock:.0f} s")


if __name__ == "__main__":
    main()
