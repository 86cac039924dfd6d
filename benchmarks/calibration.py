"""The calibration's share of the 3D error: each route a user can follow, on distorting lenses.

The calibration sheet and its photos are written for the typical laboratory's cameras
(:meth:`stereotriax.synthetic.Laboratory.typical`: barrel and decentring distortion,
0.8 px blur, camera noise, JPEG, vignetting; with ``--sheet`` also the sheet wrapped on
an outer radius 0.2 mm larger than its CSV says, and ``--print-scale`` a printer's
scale) by :func:`stereotriax.demo.write_calibration`, and calibrated as ``stereotriax
calibrate`` does (:func:`stereotriax.config.calibrate_config`) with what a user types
in ``calibrate.toml`` for each route:

* ``none``, ``k1``, ``k1k2``, ``k1k2p1p2``, ``brown``: ``distortion`` fitted from the one
  sheet photo (a route ``stereotriax calibrate`` refuses is scored all the same, as
  :func:`stereotriax.calibrate.calibrate_camera_from_photos` fits it, and marked
  "refused");
* ``k1k2p1p2 + radius``: the same with ``[calibration.sheet] fit = "radius"`` (the wrap
  radius fitted with both cameras, :mod:`stereotriax.sheetfit`);
* ``chessboard`` (``+ radius``): OpenCV intrinsics from nine photos of a chessboard in
  air per camera (:mod:`stereotriax.synthetic.chessboard`, ``[calibration.cameras.
  intrinsics]``, ``fix_aspect_ratio`` and ``fix_k3``), the pose from the sheet.

Scored against the synthetic truth, the calibration's share only: the specimen's front
dots are projected through the true cell (its actual radii, the true pose) by the true
cameras, and triangulated through the same true cell with the calibrated cameras (no
image noise on the specimen: what remains is the calibration's). Printed per route,
the median over the seeds and the range in brackets:

* ``centre``: largest camera-centre error, mm;
* ``k1``, ``k2``, ``p1``, ``p2``: largest error of the fitted coefficient against the
  camera's truth;
* ``RMS px``: largest reprojection RMS of the sheet;
* ``3D RMS``: RMS 3D error of the specimen's dots, mm (the issue's goal: <= 0.015 mm);
* ``radius``: the fitted wrap radius minus the CSV's, mm, with its standard error.

Usage::

    python benchmarks/calibration.py [--scale 0.25] [--seeds 0 1 2] [--sheet]
        [--print-scale 1.002 [--typed-scale 1.002]] [--routes k1k2p1p2 ...]

About 15 s a seed and route at 1/4 scale on two cores (the chessboard routes 30 s).
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import tempfile
from pathlib import Path

import numpy as np

from stereotriax import demo, io
from stereotriax.calibrate import calibrate_camera_from_photos
from stereotriax.config import calibrate_config, load_calibration_config
from stereotriax.errors import StereotriaxError
from stereotriax.synthetic import Laboratory, Specimen
from stereotriax.synthetic.chessboard import Chessboard, board_poses, render_board_photos
from stereotriax.synthetic.rig import paper_rig
from stereotriax.triangulate import triangulate

CAMERAS = ("distortion", "blur", "camera_noise", "jpeg", "vignetting")
ROUTES = {
    "none": ("none", "none", False),
    "k1": ("k1", "none", False),
    "k1k2": ("k1k2", "none", False),
    "k1k2p1p2": ("k1k2p1p2", "none", False),
    "brown": ("brown", "none", False),
    "k1k2p1p2 + radius": ("k1k2p1p2", "radius", False),
    "chessboard": ("none", "none", True),
    "chessboard + radius": ("none", "radius", True),
}
COEFFICIENTS = ("k1", "k2", "p1", "p2")


def laboratory(sheet: bool, print_scale: float) -> Laboratory:
    """The typical laboratory's cameras (and with ``sheet`` its wrapped sheet)."""
    lab = Laboratory.typical()
    lab = lab.only(*CAMERAS, "cell_radii") if sheet else lab.only(*CAMERAS)
    return dataclasses.replace(lab, print_scale=print_scale)


def _toml(path: Path, distortion: str, fit: str, typed_scale: float, boards) -> None:
    """``calibrate.toml`` as the demo wrote it, with the route's keys."""
    text = path.read_text()
    text = re.sub(r'^distortion = "\w+"', f'distortion = "{distortion}"', text, flags=re.M)
    sheet = f"\nfit = {fit!r}\nscale = {typed_scale!r}\n".replace("'", '"')
    text = text.replace('csv = "sheet/sheet.csv"', 'csv = "sheet/sheet.csv"' + sheet, 1)
    if boards:
        for name, folder in boards.items():
            block = (
                f'name = "{name}"\nphotos = ["calibration/{name}"]\n\n'
                f'[calibration.cameras.intrinsics]\nimages = ["{folder}"]\n'
                'pattern = "chessboard"\ncolumns = 8\nrows = 11\nspacing = 20.0\n'
                'flags = ["fix_aspect_ratio", "fix_k3"]\n'
            )
            text = re.sub(
                rf'name = "{name}"\nphotos = \["calibration/{name}"\][^\n]*\n', block, text
            )
    path.write_text(text)


def _score(cams, truth_cams, cell) -> float:
    """RMS 3D error of the front dots, mm, triangulated through the true cell."""
    t = Specimen().targets()
    xyz = np.stack([t[a].values for a in "xyz"], -1)
    th = np.arctan2(xyz[:, 0], xyz[:, 2])
    xyz = xyz[np.abs(np.abs(th) - np.pi) < np.radians(40)]
    names = list(truth_cams)
    uv = np.stack([cell.project(truth_cams[n], xyz)[0] for n in names])
    ok = np.isfinite(uv).all(axis=(0, 2))
    tri = triangulate([cams[n] for n in names], uv[:, ok], cell)
    err = np.linalg.norm(tri.points - xyz[ok], axis=1)
    return float(np.sqrt(np.nanmean(err**2)))


def _as_fitted(toml):
    """What a refused route's cameras are, fitted as ``calibrate`` fitted them."""
    cc = load_calibration_config(toml)
    results = {
        n: calibrate_camera_from_photos(
            c["photos"],
            cc.known_xyz,
            name=n,
            grid=cc.grid,
            distortion=c["distortion"],
            min_points=cc.min_points,
            dot_diameter=cc.dot_diameter,
        )
        for n, c in cc.cameras.items()
    }
    return {"results": results, "sheet": {"radius_change_mm": 0.0, "standard_error": np.nan}}


def measure(route, lab, *, scale, seed, typed_scale):
    """One route on one seed: a dict of the figures (or ``stopped``)."""
    distortion, fit, chess = ROUTES[route]
    rig = paper_rig(scale=scale, faces=("front",))
    true = lab.actual_rig(rig)
    cell = lab.test_cell(rig.cell, 0.0, 0.0)
    row = {}
    with tempfile.TemporaryDirectory(prefix="stereotriax-cal-") as tmp:
        out = Path(tmp)
        rng = np.random.default_rng(seed)
        (toml,) = demo.write_calibration(out, rig, rng=rng, laboratory=lab)
        boards = {}
        if chess:
            board = Chessboard()
            for n, cam in true.cameras.items():
                render_board_photos(
                    cam, board, board_poses(cam, board), rng=rng, laboratory=lab,
                    out_dir=out / "boards" / n, name=n,
                )  # fmt: skip
                boards[n] = f"boards/{n}"
        _toml(toml, distortion, fit, typed_scale, boards)
        try:
            cal = calibrate_config(toml)
            cams = io.load_cameras(cal["cameras"])
        except StereotriaxError as exc:
            text = " ".join(str(exc).split())
            i = text.find("Fit distortion")
            row["stopped"] = text[i : i + 40] if i >= 0 else text[:60]
            if fit != "none" or chess:
                return row
            cal = _as_fitted(toml)
            cams = {n: r.camera for n, r in cal["results"].items()}
    row["centre"] = max(float(np.linalg.norm(cams[n].center - c.center))
                        for n, c in true.cameras.items())  # fmt: skip
    for k, name in enumerate(COEFFICIENTS):
        fitted = [0.0 if cams[n].dist is None else float(np.ravel(cams[n].dist)[k]) for n in cams]
        actual = [float(np.ravel(c.dist)[k]) for c in true.cameras.values()]
        row[name] = max(abs(a - b) for a, b in zip(fitted, actual, strict=True))
    row["rms_px"] = max(r.rms_px for r in cal["results"].values())
    row["rms3d"] = _score(cams, true.cameras, cell)
    sheet = cal["sheet"]
    row["radius"] = (sheet["radius_change_mm"], sheet["standard_error"])
    return row


def _fmt(values, spec):
    v = np.asarray(values, float)
    med = np.median(v)
    if v.size == 1:
        return format(med, spec)
    return f"{format(med, spec)} [{format(v.min(), spec)}-{format(v.max(), spec)}]"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=float, default=0.25)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--sheet", action="store_true", help="the sheet on the actual radius")
    ap.add_argument("--print-scale", type=float, default=1.0, help="the printer's scale")
    ap.add_argument("--typed-scale", type=float, default=1.0, help="[calibration.sheet] scale")
    ap.add_argument("--routes", nargs="*", default=list(ROUTES), choices=list(ROUTES))
    args = ap.parse_args()
    lab = laboratory(args.sheet, args.print_scale)
    print(__doc__.splitlines()[0])
    print(
        f"scale {args.scale:g}, seeds {args.seeds}; departures {lab.departures()}, print "
        f"scale {args.print_scale:g} (typed {args.typed_scale:g})\n"
    )
    head = (
        f"{'route':<20} {'centre mm':>22} {'k1':>8} {'k2':>8} {'p1':>8} {'p2':>8} "
        f"{'RMS px':>7} {'3D RMS mm':>24} {'radius mm':>16}"
    )
    print(head)
    print("-" * len(head))
    for route in args.routes:
        rows = [measure(route, lab, scale=args.scale, seed=s, typed_scale=args.typed_scale)
                for s in args.seeds]  # fmt: skip
        stopped = [r["stopped"] for r in rows if "stopped" in r]
        if stopped:
            print(f"{route:<20} refused in {len(stopped)}/{len(rows)}: {stopped[0]}", flush=True)
            if "rms3d" not in rows[0]:
                continue
        radius = ""
        if not np.isnan(rows[0]["radius"][1]):
            radius = f"{np.median([r['radius'][0] for r in rows]):+.3f} +- " + format(
                np.median([r["radius"][1] for r in rows]), ".3f"
            )
        coef = " ".join(f"{np.median([r[c] for r in rows]):8.1e}" for c in COEFFICIENTS)
        print(
            f"{route:<20} {_fmt([r['centre'] for r in rows], '.4f'):>22} {coef} "
            f"{np.median([r['rms_px'] for r in rows]):7.4f} "
            f"{_fmt([r['rms3d'] for r in rows], '.4f'):>24} {radius:>16}",
            flush=True,
        )


if __name__ == "__main__":
    main()
