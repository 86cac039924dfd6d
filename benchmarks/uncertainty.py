"""Does every reported uncertainty hold? Normalised errors against the synthetic truth.

The synthetic laboratory at 1/4 of the paper's resolution: the front stereo pair
photographs the specimen through the water-filled cell. ``--laboratory typical``
(default) renders the photos of parts 1 and 2 in
:meth:`~stereotriax.synthetic.Laboratory.typical`: the actual cameras' lens distortion,
the re-seated cell with its actual radii, wall index and warm water, vignetting, the
room light, the lamp's highlight band on the wall, the paper's camera noise with
0.8 px of blur and JPEG 92 (its camera drift, 0.004 px over these 5 minutes, left
out: a common motion, not the photos' noise); ``--laboratory nominal`` the nominal
rig with ``CameraNoise(psf_sigma=0.8)``. The measurement is
:meth:`stereotriax.rig.Test.measure` with ``uncertainty=...`` and
:meth:`~stereotriax.rig.Measurement.analyse`; the truth only scores.

For a quantity ``q`` with a predicted standard uncertainty ``s``, the normalised error
is ``z = (q_measured - q_true) / s``; an honest ``s`` gives ``sd(z) = 1`` (the bar:
1 +/- 0.1).

1. **Random part** (``--seeds`` photo-noise seeds; diagnosis only: the measurement is
   given the actual cameras and the actual cell, with ``fit_cell=False``, so that
   nothing systematic enters): 2 photos at rest, then homogeneous compression to 5e-4, 1e-3
   and 2e-3 (``eps_r = -eps_a / 2``). Scored: the 3D points' displacements from the
   first photo (each axis), the element strains (``eps_a``, ``eps_theta``, ``eps_r``),
   the regression axial strains (whole height and middle third) and ``E_sec`` (a
   linear-elastic log ``q = E eps`` with a stated load resolution whose noise is
   drawn into the log).
2. **Stationary series** (the paper's Fig. 7 as prediction against observation): the
   specimen at rest, ``--stationary-frames`` photos; per target and axis, the
   predicted standard deviation of the scatter (the current photo's share of the
   random part: the reference photo's share is common to every frame) over the
   observed one. Bars: median 0.9-1.1, 90 % of the targets within 0.75-1.33.
3. **Systematic part** (``--calibration-seeds`` seeds of the sheet photos' noise, each
   calibrated as ``stereotriax calibrate`` does): the truth's points projected
   exactly into the true cameras through the true cell (diagnosis only: the photos'
   errors are removed, the calibration's alone remains), triangulated with the
   calibrated cameras and the nominal cell. Scored: absolute positions, displacements
   from the first state and the element and regression strains of a 2e-3
   compression, against the systematic part the calibrations' covariances predict;
   and how much of it cancels (displacement and strain against absolute position).
4. **Cost**: tracking 17.7 MP frames of ``benchmarks/tracking.py`` with and without
   the covariance, and a whole ``stereotriax run`` of the demo project with
   ``[test] uncertainty`` on and off, interleaved in this process (CPU time, median of
   the repeats).

Run: ``python benchmarks/uncertainty.py`` (``--quick`` for a look: fewer seeds).
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_v, "1")  # one core: CPU time is the work, whatever the load
# ruff: noqa: E402  (the thread limits must be set before numpy is imported)

import argparse
import logging
import math
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import xarray as xr

from stereotriax import demo, synthetic
from stereotriax.calibrate import calibrate_camera_from_photos
from stereotriax.refraction import RefractiveCell
from stereotriax.rig import Face, Test, regression_strains
from stereotriax.sheet import CalibrationSheet
from stereotriax.strain import StrainMesh
from stereotriax.synthetic import CameraNoise, HomogeneousStrain, TimeSeries, ground_truth, render
from stereotriax.synthetic.rig import calibration_sheet, paper_rig
from stereotriax.targets import TargetGrid
from stereotriax.tracking import HybridTracker
from stereotriax.triangulate import triangulate
from stereotriax.uncertainty import (
    FaceViews,
    LogUncertainty,
    SystematicInputs,
    points_uncertainty,
    regression_uncertainty,
    strains_uncertainty,
)

SCALE = 0.25
LEVELS = (0.0, 0.0, 0.0, 5e-4, 1e-3, 2e-3)  # frame 0 (reference), 2 at rest, 3 loaded
E_TRUE = 100.0  # MPa, the linear-elastic log
LOAD_RESOLUTION = 0.002  # kN, the stated (and drawn) resolution of the load cell
H0, D0 = demo.NOMINAL_SPECIMEN["height"], demo.NOMINAL_SPECIMEN["diameter"]
NOISE = CameraNoise(psf_sigma=0.8)


def scene(laboratory: str = "typical"):
    """The rig, specimen, deformation and every noise-free rendering (drawn once).

    With a laboratory the renderings are of its actual cameras through its actual cell
    of each frame, lit as it says; ``cameras`` and ``cell`` are those actual ones (what
    the random part's diagnosis measures with), ``noise`` its camera noise.
    """
    rig = paper_rig(scale=SCALE, faces=("front",))
    nominal = RefractiveCell(**demo.NOMINAL_CELL)  # refraction enters through the model only
    assert rig.cell == nominal, (rig.cell, nominal)
    lab = None if laboratory == "nominal" else synthetic.Laboratory.named(laboratory)
    specimen = synthetic.Specimen()
    eps = np.asarray(LEVELS)
    times = 60.0 * np.arange(eps.size)
    deformation = HomogeneousStrain(
        eps_a=TimeSeries(times, eps), eps_r=TimeSeries(times, -0.5 * eps)
    )
    cameras = {n: c if lab is None else lab.camera(n, c) for n, c in rig.cameras.items()}
    shown = times[[0, 3, 4, 5]]
    cells = [nominal if lab is None else lab.test_cell(nominal, t) for t in shown]
    clean = {
        n: [
            _photo(lab, cam, specimen, deformation, t, c)
            for t, c in zip(shown, cells, strict=True)
        ]
        for n, cam in cameras.items()
    }
    series = {n: [c[0], c[0], c[0], *c[1:]] for n, c in clean.items()}  # rest frames shared
    truth = ground_truth(specimen, deformation, times, ["front"])
    return {
        "lab": lab,
        "cameras": cameras,
        "actual_cell": cells[0],
        "noise": NOISE if lab is None else lab.camera_noise,  # drift: only when rendering
        "rig": rig,
        "specimen": specimen,
        "eps": eps,
        "times": times,
        "series": series,
        "truth": truth,
        "cell": nominal,
        "deformation": deformation,
    }


def _photo(lab, cam, specimen, deformation, t, cell):
    """A noise-free rendering, lit by the laboratory (if any)."""
    clean = render(cam, specimen, deformation, t, cell=cell)
    return clean if lab is None else lab.light(clean, cam, t, cell=cell)


def shots(frames, rng, noise=NOISE):
    """Noisy RGB photos of clean renderings and their greyscale versions."""
    rgb = [noise.apply(f, rng=rng) for f in frames]
    return rgb, [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in rgb]


def truth_points(sc, points):
    """The truth's ``x, y, z`` (T, n, 3) at the measured targets (by their labels)."""
    tr = sc["truth"]
    vis = tr["visible"].isel(face=0).values
    key = pd.MultiIndex.from_arrays(
        [tr["face_row"].isel(face=0).values[vis], tr["face_col"].isel(face=0).values[vis]]
    )
    idx = key.get_indexer(pd.MultiIndex.from_arrays([points.row.values, points.col.values]))
    pos = np.flatnonzero(vis)[np.maximum(idx, 0)]
    xyz = np.stack([tr[v].isel(face=0).values[:, pos] for v in "xyz"], -1)
    xyz[:, idx < 0] = np.nan
    return xyz


def _table(title: str, zs: dict) -> None:
    print(title)
    for k, v in zs.items():
        print(f"{k:>14}: {z_stats(v)}")


def z_stats(z) -> str:
    z = np.asarray(z, dtype=float).ravel()
    z = z[np.isfinite(z)]
    return f"sd {z.std(ddof=1):.3f}  mean {z.mean():+.3f}  n {z.size}"


# --- 1. the random part -----------------------------------------------------------------


def random_part(sc, seeds: int):
    """Normalised errors of points, element strains, regression strains and E_sec."""
    face = Face(name="front", cameras=dict(sc["cameras"]), cell=sc["actual_cell"])
    grid = TargetGrid(layout="square")
    tracker = HybridTracker(progress=False)
    test = Test([face], grid=grid, tracker=tracker, uncertainty=True, fit_cell=False)
    eps, times = sc["eps"], sc["times"]
    lu = LogUncertainty({"axial_load": {"resolution": LOAD_RESOLUTION}})
    area = math.pi * D0**2 / 4.0
    zs = {
        k: []
        for k in ("x", "y", "z", "eps_a", "eps_theta", "eps_r", "whole", "middle_third", "E_sec")
    }
    for seed in range(seeds):
        rng = np.random.default_rng(1000 + seed)
        photos = {n: shots(f, rng, sc["noise"]) for n, f in sc["series"].items()}
        m = test.measure(
            {n: g for n, (_, g) in photos.items()},
            times=times,
            first={n: r[0] for n, (r, _) in photos.items()},
        )
        p = m.points.isel(face=0)
        truth = truth_points(sc, p)
        meas = np.stack([p[v].values for v in "xyz"], -1)
        err = (meas - meas[0]) - (truth - truth[0])
        sd = np.stack([p[f"{v}_random_error"].values for v in "xyz"], -1)
        for i, v in enumerate("xyz"):  # one loaded frame per seed: independent targets
            zs[v].append(err[3 + seed % 3, :, i] / sd[3 + seed % 3, :, i])
        s = m.strains.isel(face=0)
        k = 3 + seed % 3
        for v, tv in (("eps_a", eps), ("eps_theta", -0.5 * eps), ("eps_r", -0.5 * eps)):
            zs[v].append((s[v].values[k] - tv[k]) / s[f"{v}_random_error"].values[k])
        # the log: q = E eps (kPa), its load read at a stated resolution
        load = E_TRUE * 1000.0 * eps * area / 1e6
        load = load + rng.uniform(-0.5, 0.5, load.size) * LOAD_RESOLUTION
        log = xr.Dataset({"axial_load": ("time", load)}, coords={"time": times})
        a = m.analyse(test_log=log, height=H0, diameter=D0, log_uncertainty=lu)
        for dom in ("whole", "middle_third"):
            r = a.average["eps_a_regression"].sel(domain=dom).values
            rs = a.average["eps_a_regression_random_error"].sel(domain=dom).values
            zs[dom].append((r[k] - eps[k]) / rs[k])
        st = a.stiffness.sel(source="local_whole")
        zs["E_sec"].append((st["E_sec"].values[k] - E_TRUE) / st["E_sec_random_error"].values[k])
    return {k: np.concatenate([np.ravel(x) for x in v]) for k, v in zs.items()}


# --- 2. the stationary series -------------------------------------------------------------


def stationary(sc, n_frames: int):
    """Predicted over observed per-target scatter of a specimen at rest (3D, per axis)."""
    cell = sc["actual_cell"]
    clean = {
        n: _photo(sc["lab"], cam, sc["specimen"], None, 0.0, cell)
        for n, cam in sc["cameras"].items()
    }
    rng = np.random.default_rng(7)
    photos = {n: shots([c] * n_frames, rng, sc["noise"]) for n, c in clean.items()}
    face = Face(name="front", cameras=dict(sc["cameras"]), cell=cell)
    test = Test(
        [face],
        grid=TargetGrid(layout="square"),
        tracker=HybridTracker(progress=False),
        uncertainty=True,
        fit_cell=False,
    )
    m = test.measure(
        {n: g for n, (_, g) in photos.items()}, first={n: r[0] for n, (r, _) in photos.items()}
    )
    p = m.points.isel(face=0, time=slice(1, None))  # frame 0 is the reference photo
    out = {}
    for v in "xyz":
        obs = p[v].std("time", ddof=1).values
        # the scatter about the series' mean: the current photos' share of the variance
        pred = np.sqrt(0.5 * (p[f"{v}_random_error"] ** 2).mean("time")).values
        r = pred / obs
        out[v] = r[np.isfinite(r)]
    return out, m


# --- 3. the systematic part ---------------------------------------------------------------


def systematic_part(sc, seeds: int):
    """Normalised systematic errors over calibration seeds (exact pixels of the truth)."""
    rig, cell = sc["rig"], sc["cell"]
    c = np.mean([cam.center for cam in rig.cameras.values()], axis=0)
    sheet = CalibrationSheet(
        outer_radius=demo.NOMINAL_CELL["outer_radius"], reference_angle=math.atan2(c[0], c[2])
    )
    surface = calibration_sheet(sheet=sheet)
    opts = synthetic.RenderOptions(platen_extent=0.0)
    clean = {
        n: render(cam, surface, None, 0.0, cell=None, options=opts)
        for n, cam in rig.cameras.items()
    }
    truth = sc["truth"].isel(time=[0, 5])  # at rest and at 2e-3
    vis = truth["visible"].isel(face=0).values
    pts = np.stack([truth[v].isel(face=0).values[:, vis] for v in "xyz"], -1)  # (2, n, 3)
    names = list(rig.cameras)
    uv = np.stack([cell.project(rig.cameras[n], pts)[0] for n in names])  # exact pixels
    rows = truth["face_row"].isel(face=0).values[vis]
    cols = truth["face_col"].isel(face=0).values[vis]
    labels = pd.MultiIndex.from_arrays([rows, cols], names=["row", "col"])
    zs = {
        k: []
        for k in (
            "abs_x",
            "abs_y",
            "abs_z",
            "disp_x",
            "disp_y",
            "disp_z",
            "eps_a",
            "eps_theta",
            "whole",
        )
    }
    ratio = {"absolute": [], "displacement": [], "eps_a": []}
    for seed in range(seeds):
        rng = np.random.default_rng(5000 + seed)
        cal = {
            n: calibrate_camera_from_photos(
                [NOISE.apply(clean[n], rng=rng)],
                sheet.known_xyz(),
                name=n,
                dot_diameter=sheet.dot_diameter,
            )
            for n in names
        }
        cams = {n: cal[n].camera for n in names}
        tri = triangulate(list(cams.values()), uv, cell)
        points = xr.Dataset(
            {
                v: (("time", "face", "target"), tri.points[:, None, :, i])
                for i, v in enumerate("xyz")
            },
            coords={
                "time": [0.0, 1.0],
                "face": ["front"],
                "target": np.arange(len(rows)),
                "row": ("target", rows),
                "col": ("target", cols),
            },
        )
        nan = np.full((2, 2, len(rows), 2, 2), np.nan)
        fv = FaceViews(
            "front", cams, cell, labels, uv, np.where(np.isfinite(uv[..., None]), 0.0, nan)
        )
        inputs = SystematicInputs(cameras={n: cal[n].covariance for n in names})
        p, prop = points_uncertainty(points, [fv], inputs)
        err = tri.points - pts
        for i, v in enumerate("xyz"):
            zs[f"abs_{v}"].append(err[1, :, i] / p[f"{v}_systematic_error"].values[1, 0, :])
            de = err[1, :, i] - err[0, :, i]
            zs[f"disp_{v}"].append(de / p[f"d{v}_systematic_error"].values[1, 0, :])
        exact = points.assign(
            {v: (("time", "face", "target"), pts[:, None, :, i]) for i, v in enumerate("xyz")}
        )
        mesh = StrainMesh.from_grid(points)
        s, prop = strains_uncertainty(mesh.strains(points, axis="cell"), p, mesh, prop)
        true_s = mesh.strains(exact, axis="cell")
        for v in ("eps_a", "eps_theta"):
            e = (s[v] - true_s[v]).isel(time=1, face=0).values
            zs[v].append(e / s[f"{v}_systematic_error"].isel(time=1, face=0).values)
        ax, _ = regression_uncertainty(regression_strains(points, height=H0), p, prop)
        e = (ax["eps_a"] - regression_strains(exact, height=H0)["eps_a"]).sel(domain="whole")
        zs["whole"].append(
            e.isel(time=1, face=0).values
            / ax["eps_a_systematic_error"].sel(domain="whole").isel(time=1, face=0).values
        )
        ratio["absolute"].append(np.nanmedian(p["y_systematic_error"].values[1]))
        ratio["displacement"].append(np.nanmedian(p["dy_systematic_error"].values[1]))
        ratio["eps_a"].append(np.nanmedian(s["eps_a_systematic_error"].isel(time=1).values))
    return {k: np.concatenate([np.ravel(x) for x in v]) for k, v in zs.items()}, ratio


# --- 4. cost ----------------------------------------------------------------------------


def tracking_cost(repeats: int = 3, frames: int = 6):
    """CPU time per frame and of the set-up, covariance on over off, 17.7 MP frames."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "bench_tracking", Path(__file__).with_name("tracking.py")
    )
    bt = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bt)
    rng = np.random.default_rng(1)
    rr, cc = np.mgrid[0 : bt.ROWS, 0 : bt.COLS]
    base = np.stack([300 + rr.ravel() * bt.PITCH, 300 + cc.ravel() * bt.PITCH], 1).astype(float)
    steps = [base + np.array([0.13, 0.27]) * k for k in range(frames + 1)]
    imgs = [bt.render(c, rng) for c in steps]
    start = xr.Dataset(
        {
            "u": ("target", base[:, 1]),
            "v": ("target", base[:, 0]),
            "area": ("target", np.full(len(base), math.pi * bt.R_DOT**2)),
        }
    )
    times = {(c, part): [] for c in (False, True) for part in ("set-up", "frames", "total")}
    for _ in range(repeats):
        for cov in (False, True):
            tr = HybridTracker(progress=False, covariance=cov)
            t0 = time.process_time()
            s = tr.session(imgs[0], start)
            s.advance(imgs[1:2])  # the first frame measured: the noise's estimate, once
            t1 = time.process_time()
            s.advance(imgs[2:])
            t2 = time.process_time()
            times[cov, "set-up"].append(t1 - t0)
            times[cov, "frames"].append((t2 - t1) / (frames - 1))
            times[cov, "total"].append(t2 - t0)
    return {k: float(np.median(v)) for k, v in times.items()}, frames


def demo_cost(folder: Path, repeats: int = 2):
    """CPU time of ``stereotriax run`` on the demo project, uncertainty on and off."""
    from stereotriax.config import calibrate_config, run_config

    if not (folder / "test.toml").exists():
        demo.make_project(folder)
        calibrate_config(folder / "calibrate.toml")
    text = (folder / "test.toml").read_text()
    times = {False: [], True: []}
    for _ in range(repeats):
        for on in (False, True):
            t = text.replace("chunk = 25\n", f"chunk = 25\nuncertainty = {str(on).lower()}\n")
            (folder / "test-u.toml").write_text(t)
            t0 = time.process_time()
            run_config(folder / "test-u.toml", progress=False)
            times[on].append(time.process_time() - t0)
    return {k: float(np.median(v)) for k, v in times.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=200, help="photo-noise seeds (random part)")
    ap.add_argument("--calibration-seeds", type=int, default=40)
    ap.add_argument("--stationary-frames", type=int, default=60)
    ap.add_argument("--quick", action="store_true", help="10 seeds, 8 calibrations, 30 frames")
    ap.add_argument(
        "--skip", nargs="*", default=(), choices=("random", "stationary", "systematic", "cost")
    )
    ap.add_argument("--demo-folder", default="stereotriax-uncertainty-demo")
    ap.add_argument(
        "--laboratory", default="typical", choices=("typical", "ideal", "nominal"),
        help="the photos of parts 1-2: Laboratory.typical(), .ideal() or the nominal rig "
        "with CameraNoise(psf_sigma=0.8)",
    )  # fmt: skip
    args = ap.parse_args(argv)
    if args.quick:
        args.seeds, args.calibration_seeds, args.stationary_frames = 10, 8, 30
    logging.getLogger("stereotriax").setLevel(logging.ERROR)
    clock = time.perf_counter()
    sc = scene(args.laboratory)
    print("# uncertainty: normalised errors z = (measured - truth) / predicted")
    print(f"# bar sd(z) = 1 +/- 0.1; 1/4 scale, front pair; parts 1-2 in laboratory "
          f"{args.laboratory!r}, part 3 on the nominal rig\n")  # fmt: skip
    if "random" not in args.skip:
        z = random_part(sc, args.seeds)
        _table(f"## random part ({args.seeds} seeds, true cameras; one loaded frame per seed)", z)
    if "stationary" not in args.skip:
        r, _ = stationary(sc, args.stationary_frames)
        print(
            f"\n## stationary series ({args.stationary_frames} photos): predicted / observed "
            "scatter per target"
        )
        for v, x in r.items():
            inside = np.mean((x >= 0.75) & (x <= 1.33))
            lo, hi = np.percentile(x, [5, 95])
            print(
                f"{v:>14}: median {np.median(x):.3f}, {100 * inside:.1f} % of {x.size} "
                f"targets in 0.75-1.33 (5-95 %: {lo:.2f}-{hi:.2f})"
            )
    if "systematic" not in args.skip:
        z, ratio = systematic_part(sc, args.calibration_seeds)
        head = f"\n## systematic part ({args.calibration_seeds} calibration seeds; the points of a"
        _table(head + " seed share one calibration error)", z)
        a, d, e = (np.median(ratio[k]) for k in ("absolute", "displacement", "eps_a"))
        print(
            f"  what cancels (medians, y at 2e-3): absolute {1e3 * a:.2f} um, "
            f"displacement {1e3 * d:.4f} um ({100 * d / a:.2f} %), "
            f"element eps_a {1e6 * e:.3f}e-6"
        )
    if "cost" not in args.skip:
        t, n = tracking_cost()
        print("\n## cost (CPU time, medians of 3 interleaved repeats)")
        for part, what in (("set-up", "first frame + 1st tracked"), ("frames", "per later frame"),
                           ("total", f"{n} frames + set-up")):  # fmt: skip
            off, on = t[False, part], t[True, part]
            print(
                f"tracking 17.7 MP, {what}: {off:.3f} s off, {on:.3f} s on, ratio {on / off:.3f}"
            )
        d = demo_cost(Path(args.demo_folder))
        print(
            f"stereotriax run of the demo project: {d[False]:.1f} s off, {d[True]:.1f} s on, "
            f"ratio {d[True] / d[False]:.3f}"
        )
    print(f"\n# {time.perf_counter() - clock:.0f} s")


if __name__ == "__main__":
    main()
