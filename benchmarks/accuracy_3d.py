"""Absolute 3D accuracy of the specimen's dots, before and after the eccentricity correction.

The synthetic laboratory at 1/4 and full resolution: the paper's front stereo pair
through the water-filled cell, the calibration sheet on the cell's outer surface
(4 mm dots, 10 mm pitch) and a stationary specimen (2.5 mm dots), both photographed
through ``CameraNoise.paper()``. The cameras are

* ``true``: the rig's own cameras;
* ``sheet``: calibrated from the rendered sheet with the plain centroids
  (``calibrate_from_targets``), which carries the sheet dots' eccentricity into the
  cameras;
* ``sheet, corrected``: calibrated with corrected centroids until the camera stops
  moving (``stereotriax.eccentricity.calibrate_corrected``).

Each set measures the specimen through the pipeline (``Test.measure``, detection,
IC-GN tracking of two frames, triangulation through the cell) without and with the
first-frame correction (``Test(dot_diameter=2.5)``). Printed: the RMS and largest 3D
error of the dots against the truth (mm), as a ratio to the baseline measured in the
same process (true cameras, no correction), and each calibration's camera-centre
error (mm).

Goals (issue 14), at 1/4 scale: 3D RMS error <= 0.01 mm with the true cameras and
<= 0.02 mm with cameras calibrated from the sheet; camera centres within 0.05 mm.

Usage::

    python benchmarks/accuracy_3d.py [--scales 0.25 1] [--seed N] [--no-noise]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from stereotriax.calibrate import calibrate_from_targets
from stereotriax.eccentricity import calibrate_corrected
from stereotriax.rig import Face, Test
from stereotriax.synthetic import Specimen
from stereotriax.synthetic.noise import CameraNoise
from stereotriax.synthetic.render import render_calibration, render_series
from stereotriax.synthetic.rig import calibration_sheet, paper_rig
from stereotriax.targets import TargetGrid
from stereotriax.tracking import HybridTracker


def sheet_coordinates(sheet, face="front"):
    """{(row, col): (x, y, z)} of the sheet's dots in the face's numbering."""
    tg, lab = sheet.targets(), sheet.labels_for_face(face, half_angle=np.radians(80))
    ok = ~tg["hidden"].values
    rows, cols = lab.face_row.values[ok].tolist(), lab.face_col.values[ok].tolist()
    xyz = np.stack([tg[c].values[ok] for c in "xyz"], axis=-1).tolist()
    return {(r, c): tuple(p) for r, c, p in zip(rows, cols, xyz, strict=True)}


def calibrations(rig, noise, rng):
    """Camera sets {name: {camera: PinholeCamera}} and centre errors {(set, camera): mm}."""
    sheet = calibration_sheet(rig.cell)
    photos = render_calibration(rig, sheet, rng=rng, noise=noise)
    known = sheet_coordinates(sheet)
    grid = TargetGrid(layout="square")
    sets = {"true": dict(rig.cameras), "sheet": {}, "sheet, corrected": {}}
    centre = {}
    for name, cam in rig.cameras.items():
        det = grid.detect(photos.frames[name][0])
        plain, _ = calibrate_from_targets(det, known)
        fixed, _, info = calibrate_corrected(det, known, dot_diameter=sheet.dot_diameter)
        sets["sheet"][name] = plain
        sets["sheet, corrected"][name] = fixed
        centre[("sheet", name)] = float(np.linalg.norm(plain.center - cam.center))
        centre[("sheet, corrected", name)] = float(np.linalg.norm(fixed.center - cam.center))
        centre[("iterations", name)] = info.n_iterations
    return sets, centre


def specimen_errors(rig, sets, noise, rng):
    """{(set, corrected): (rms, max, n)} of the specimen's dots at frame 0, mm."""
    specimen = Specimen()
    series = render_series(rig, specimen, None, [0.0, 1.0], rng=rng, noise=noise)
    truth = series.truth
    vis = truth["visible"].values[0]
    rows, cols = truth["face_row"].values[0].tolist(), truth["face_col"].values[0].tolist()
    key = {rc: i for i, rc in enumerate(zip(rows, cols, strict=True)) if vis[i]}
    grey = {
        n: [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in fr] for n, fr in series.frames.items()
    }
    first = {n: fr[0] for n, fr in series.frames.items()}
    grid = TargetGrid(layout=specimen.grid, row_colour="red", column_colour="green")
    out = {}
    for set_name, cams in sets.items():
        face = Face(name="front", cameras=cams, cell=rig.cell)
        for d in (None, specimen.dot_diameter):
            test = Test([face], grid=grid, tracker=HybridTracker(progress=False), dot_diameter=d)
            p = test.measure(grey, first=first).points.isel(face=0, time=0)
            idx = [key[(int(r), int(c))] for r, c in zip(p.row.values, p.col.values, strict=True)]
            xyz = np.stack([p[a].values for a in "xyz"], axis=-1)
            true = np.stack([truth[a].values[0, 0, idx] for a in "xyz"], axis=-1)
            err = np.linalg.norm(xyz - true, axis=-1)
            err = err[np.isfinite(err)]
            out[(set_name, d is not None)] = (
                float(np.sqrt(np.mean(err**2))),
                float(err.max()),
                int(err.size),
            )
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scales", type=float, nargs="+", default=[0.25, 1.0])
    ap.add_argument("--seed", type=int, default=14)
    ap.add_argument("--no-noise", action="store_true", help="noise-free photographs")
    args = ap.parse_args()
    noise = None if args.no_noise else CameraNoise.paper()
    print(__doc__.split("\n\n")[0])
    print(f"noise: {'none' if noise is None else 'CameraNoise.paper()'}, seed {args.seed}\n")
    for scale in args.scales:
        t0 = time.perf_counter()
        rng = np.random.default_rng(args.seed)
        rig = paper_rig(scale=scale, faces=("front",))
        sets, centre = calibrations(rig, noise, rng)
        errors = specimen_errors(rig, sets, noise, rng)
        base = errors[("true", False)][0]
        w, h = rig.cameras["front_left"].size
        print(f"scale {scale:g} ({w} x {h} px), {time.perf_counter() - t0:.0f} s")
        print(
            f"{'cameras':<18} {'correction':<11} {'RMS (mm)':>9} {'max (mm)':>9} "
            f"{'ratio':>6} {'dots':>5}"
        )
        for (set_name, corrected), (rms, mx, n) in errors.items():
            print(
                f"{set_name:<18} {'yes' if corrected else 'no':<11} {rms:9.4f} {mx:9.4f} "
                f"{rms / base:6.2f} {n:5d}"
            )
        print("camera-centre error of the calibrations (mm):")
        for name in rig.cameras:
            print(
                f"  {name:<12} sheet {centre[('sheet', name)]:.4f}   sheet, corrected "
                f"{centre[('sheet, corrected', name)]:.4f}   "
                f"({centre[('iterations', name)]} corrected calibrations)"
            )
        print()


if __name__ == "__main__":
    main()
