"""Every target to large axial strain: the tracker's template policies compared.

A rendered series of ``stereotriax.synthetic`` at 1/4 of the paper's resolution: the
front face seen by its stereo pair through the water-filled cell, the specimen under
homogeneous strain (``HomogeneousStrain``, axial ``ea`` from 0 to ``--max-strain``,
radial ``er = -ea / 2``), camera noise (shot and read noise, JPEG quality 95). The
targets are detected on frame 0 by ``TargetGrid.detect`` (colours classified, so the
red reference row and green reference column are known), matched to the renderer's
truth (the projected dot centres) by position, and tracked by ``HybridTracker`` with
``template="reference"``, ``"previous"`` and ``"auto"``, on two series cut from the
same frames: steps of ``--step`` (default 1 %) and every ``--coarse`` frames (2 % and
5 % steps by default). Between frames 5 % apart the dots at the ends of the view jump
by more than half the dot pitch, from a standstill at the first step: no local
tracker can tell which dot is which then (a detection of the frame, the coarse pass
of ``stereotriax.rig``'s chunks, is the remedy); the series shows where that begins.

Printed per camera, series and policy: targets not measured (not ``tracked`` or
``corrected``) per stage, split into plain and coloured (reference row, column and
origin) dots, the RMS and largest error of the measured displacements from frame 0
(pixel; the truth's displacement of the projected centre, so the growing difference
between a dot's image centroid and the image of its centre is part of the error), the
smallest ZNCC, and the tracking time per frame.

Run: ``python benchmarks/large_strain.py [--max-strain 0.2] [--step 0.01]``
(rendering takes a few minutes on one core; ``--frames-cache FILE`` keeps the frames).
"""

from __future__ import annotations

import argparse
import importlib
import time
from pathlib import Path

import cv2
import numpy as np
import xarray as xr
from scipy.spatial import cKDTree

from stereotriax import synthetic
from stereotriax.synthetic.noise import CameraNoise
from stereotriax.targets import TargetGrid
from stereotriax.tracking import HybridTracker

render = importlib.import_module("stereotriax.synthetic.render")
rigmod = importlib.import_module("stereotriax.synthetic.rig")
SCALE = 0.25
POLICIES = ("reference", "previous", "auto")
MEASURED = (0, 4)  # STATUS["tracking"]: tracked, corrected


def render_frames(eps, *, seed=1):
    """Frames per camera ``(T, H, W, 3)`` and the truth Dataset, ``ea = eps``."""
    specimen = synthetic.Specimen()
    rig = rigmod.paper_rig(scale=SCALE, faces=("front",))
    times = 60.0 * np.arange(len(eps))
    dfm = synthetic.HomogeneousStrain(
        eps_a=synthetic.TimeSeries(times, eps), eps_r=synthetic.TimeSeries(times, -0.5 * eps)
    )
    series = render.render_series(
        rig, specimen, dfm, times, rng=np.random.default_rng(seed), noise=CameraNoise()
    )
    return series.frames, series.truth, specimen


def start_and_truth(rgb0, grid, tu0, tv0):
    """Detected start (targets matched to a visible truth dot) and their truth index."""
    start = grid.detect(rgb0)
    ok = np.isfinite(tu0)
    d, j = cKDTree(np.stack([tu0[ok], tv0[ok]], 1)).query(
        np.stack([start.u.values, start.v.values], 1)
    )
    keep = np.flatnonzero(d < 1.0)
    return start.isel(target=keep), np.flatnonzero(ok)[j[keep]]


def run(grey, start, tid, tu, tv, policy):
    tracker = HybridTracker(template=policy, progress=False)
    t0 = time.process_time()
    ds = tracker.track(grey, start)
    per = (time.process_time() - t0) / max(len(grey) - 1, 1)
    st = ds.status.values
    meas = np.isin(st, MEASURED)
    du = (ds.u.values - ds.u.values[:1]) - (tu[:, tid] - tu[:1, tid])
    dv = (ds.v.values - ds.v.values[:1]) - (tv[:, tid] - tv[:1, tid])
    err = np.where(meas, np.hypot(du, dv), np.nan)
    visible = np.isfinite(tu[:, tid])
    return {
        "missed": visible & ~meas,
        "err": err,
        "zncc": np.nanmin(np.where(meas, ds.zncc.values, np.nan)),
        "per": per,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-strain", type=float, default=0.20)
    ap.add_argument("--step", type=float, default=0.01)
    ap.add_argument("--frames-cache", type=Path, help="npz file to keep the rendered frames")
    ap.add_argument(
        "--coarse", type=int, nargs="*", default=[2, 5], help="also every n-th frame only"
    )
    args = ap.parse_args(argv)
    eps = np.round(np.arange(0.0, args.max_strain + 1e-9, args.step), 6)
    t0 = time.perf_counter()
    cache = args.frames_cache
    if cache is not None and cache.exists() and cache.with_suffix(".nc").exists():
        data = np.load(cache)
        frames = {k: data[k] for k in data.files}
        truth = xr.open_dataset(cache.with_suffix(".nc")).load()
        specimen = synthetic.Specimen()
    else:
        frames, truth, specimen = render_frames(eps)
        if cache is not None:
            np.savez_compressed(cache, **frames)
            truth.drop_vars("datetime").to_netcdf(cache.with_suffix(".nc"))
    print(
        f"{len(eps)} frames per camera to {eps[-1]:.0%} axial strain (er = -ea/2), "
        f"scale {SCALE}, through the cell; rendered in {time.perf_counter() - t0:.0f} s"
    )
    grid = TargetGrid(layout=specimen.grid, row_colour="red", column_colour="green")
    for cam, rgb in frames.items():
        grey_all = np.stack([cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in rgb])
        tu_all = truth.u.sel(camera=cam).values
        tv_all = truth.v.sel(camera=cam).values
        start, tid = start_and_truth(rgb[0], grid, tu_all[0], tv_all[0])
        coloured = start.kind.values != 0  # row/column reference, origin
        for policy in POLICIES:  # compile the kernels outside the timings
            HybridTracker(template=policy, progress=False).track(grey_all[:2], start)
        series = [(f"steps of {args.step:.0%}", np.arange(len(eps)))] + [
            (f"steps of {c * args.step:.0%}", np.arange(0, len(eps), c)) for c in args.coarse
        ]
        for label, idx in series:
            grey, tu, tv = grey_all[idx], tu_all[idx], tv_all[idx]
            stages = [i for i, e in enumerate(eps[idx]) if e > 0 and round(e * 100) % 5 == 0]
            print(f"\n=== {cam}, {label}: {len(tid)} targets ({int(coloured.sum())} coloured) ===")
            head = " ".join(f"{eps[idx][i]:>5.0%}" for i in stages)
            print(f"  {'template':10s} not measured (plain/coloured) at {head}")
            rows = []
            for policy in POLICIES:
                r = run(grey, start, tid, tu, tv, policy)
                m = r["missed"]
                miss = " ".join(
                    f"{int(m[i, ~coloured].sum()):>3d}/{int(m[i, coloured].sum()):<2d}"
                    for i in stages
                )
                print(f"  {policy:10s} {miss}")
                rows.append((policy, r))
            print(f"  {'template':10s} RMS / max displacement error (px) at {head}")
            for policy, r in rows:
                errs = " ".join(
                    f"{np.sqrt(np.nanmean(r['err'][i] ** 2)):.3f}/{np.nanmax(r['err'][i]):.2f}"
                    for i in stages
                )
                print(f"  {policy:10s} {errs}")
            print(f"  {'template':10s} {'min ZNCC':>9s} {'ms/frame':>9s} {'all measured':>13s}")
            for policy, r in rows:
                every = "yes" if not r["missed"].any() else f"no ({int(r['missed'].sum())})"
                print(f"  {policy:10s} {r['zncc']:9.4f} {r['per'] * 1e3:9.1f} {every:>13s}")
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
