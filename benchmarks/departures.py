"""Departures of the laboratory from its configuration: what each does, what is found.

Run: ``python benchmarks/departures.py [--scales 0.25 1] [--seeds 40] [--quick]``

The user types the nominal cell (the paper's: radii 133/115 mm, acrylic 1.49, water
1.33, its axis where the calibration sheet was wrapped); the synthetic laboratory
renders an actual cell that departs from it, one departure at a time at its typical
magnitude, then all together, then at the guard's bounds (1 mm, 0.5 degree), then two
faults the guard must still stop (swapped photos, another pair's calibration file).

1. **Rendered, through the workflow** (1/4 scale; ``--scales`` containing 0.25): the
   front pair photographs the calibration sheet once (in air, the nominal set-up) and
   ``stereotriax calibrate`` calibrates it; each laboratory then photographs an
   undrained compression (3 photos at rest, then 0.01, 0.2 and 2 % axial strain) and
   ``stereotriax run`` measures it with the nominal cell typed (and, where the log
   carries them, the water temperature and the cell pressure). Printed: the 3D RMS error
   of the specimen's dots in the first frame (mm), the largest errors of the
   face-averaged axial (regression) and radial strain at the three strains, the E_sec
   error at 0.2 and 2 %, the guard's first-frame median ratio through the typed cell and
   through the refined one, the refined pose against the truth (error / standard error),
   and what the run flagged (stopped, points flagged large_miss_distance).
2. **Projected pixels plus noise** (each scale, full scale included; labelled
   ``projected``): the same laboratories without rendering (full-scale renders cost
   minutes a frame): the true cameras, the specimen's dots projected through the actual
   cell with Gaussian noise of ``--noise`` px per target, the same in every frame (the
   tracker measures displacements from the first frame), plus a fifth of it per frame;
   the pose refined from the first frame, every frame triangulated through the refined
   cell (with the log's temperature and pressure where the case logs them), strains and
   E_sec as ``run`` computes them.
3. **Coverage of the standard errors**: ``--seeds`` seeds of noise on projected pixels
   (true cameras) of the typical re-seated cell at each scale: the fraction of seeds with
   |error| <= 2 standard errors per parameter and the RMS of error / standard error, with
   the data-only standard error (what one pair observes) beside it.
4. **A band of the sheet's dots on the cell** (projected, in air): what a second source
   would give for the offset toward the cameras that one pair cannot see.

The laboratory is built by :func:`laboratory` (a departed
:class:`~stereotriax.refraction.RefractiveCell` in the paper's rig): the hook where the
synthetic ``Laboratory`` of :mod:`stereotriax.synthetic` plugs in (every departure of a
real laboratory, not only the cell's).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import xarray as xr

from stereotriax import cellfit, demo, io, media, synthetic
from stereotriax.cellfit import PARAMETERS, fit_cell
from stereotriax.config import calibrate_config, run_config
from stereotriax.errors import StereoConsistencyError
from stereotriax.rig import Face, Measurement, check_stereo, regression_strains
from stereotriax.strain import StrainMesh
from stereotriax.synthetic.noise import CameraNoise
from stereotriax.synthetic.rig import paper_rig
from stereotriax.synthetic.stages import ground_truth
from stereotriax.triangulate import triangulate

#: The strains at which the errors are read (fractions).
LEVELS = (1e-4, 2e-3, 2e-2)
N_REST = 3
TYPED = {"outer_radius": 133.0, "inner_radius": 115.0}  # what test.toml says
LAW = synthetic.ModifiedHyperbola.kasaoka()


@dataclass(frozen=True)
class Case:
    """One laboratory: the actual cell's departures from the typed one, and the log.

    ``pose`` (offset_x, offset_z mm at mid-height; tilt_x, tilt_z degree; the front
    pair looks from -z, ``theta = pi``: toward it is -z), ``cell``
    (other RefractiveCell fields of the actual cell), ``temperature`` (degC, logged when
    ``log_temperature``), ``pressure`` (kPa: the wall's expansion, corrected when
    ``expand``), ``fault`` ("swapped" photos or "other" calibration file).
    """

    name: str
    pose: tuple = (0.0, 0.0, 0.0, 0.0)
    cell: dict = field(default_factory=dict)
    temperature: float | None = None
    log_temperature: bool = False
    pressure: float = 0.0
    expand: bool = False
    fault: str | None = None


def _water(t):
    return float(media.water_index(t))


CASES = (
    Case("ideal (the typed cell)"),
    Case("re-seated 0.5 mm sideways", pose=(0.5, 0, 0, 0)),
    Case("re-seated 0.3 mm toward the cameras", pose=(0, -0.3, 0, 0)),
    Case("tilted 0.2 deg in the image plane", pose=(0, 0, 0.2, 0)),
    Case("tilted 0.2 deg toward the cameras", pose=(0, 0, 0, -0.2)),
    Case("water 20 degC (1.3330), 1.33 typed", cell={"n_water": _water(20.0)}),
    Case("water 23 degC, 1.33 typed", cell={"n_water": _water(23.0)}),
    Case(
        "water 23 degC, logged",
        cell={"n_water": _water(23.0)},
        temperature=23.0,
        log_temperature=True,
    ),
    Case("outer radius +0.2 mm", cell={"outer_radius": 133.2}),
    Case("cell pressure 450 kPa (Lame wall)", pressure=450.0),
    Case("cell pressure 450 kPa, expand_cell", pressure=450.0, expand=True),
    Case(
        "typical: all of the above, uncorrected",
        pose=(0.5, 0.3, 0.1, 0.1),
        cell={"n_water": _water(23.0), "outer_radius": 133.2},
        pressure=450.0,
    ),
    Case(
        "typical, temperature logged, expand_cell",
        pose=(0.5, 0.3, 0.1, 0.1),
        cell={"n_water": _water(23.0), "outer_radius": 133.2},
        temperature=23.0,
        log_temperature=True,
        pressure=450.0,
        expand=True,
    ),
    Case("guard bound: 1 mm sideways, 0.5 deg both ways", pose=(1.0, 0, 0.5, 0.5)),
    Case("guard bound: 1 mm toward the cameras", pose=(0, -1.0, 0, 0)),
    Case("fault: photos swapped", fault="swapped"),
    Case("fault: another pair's calibration file", fault="other"),
)


def actual_cell(case: Case, nominal):
    """The cell the laboratory renders: the typed one departed as ``case`` says."""
    ox, oz, tx, tz = case.pose
    d = np.array([np.tan(np.radians(tx)), 1.0, np.tan(np.radians(tz))])
    cell = dataclasses.replace(
        nominal, axis_point=(ox, 75.0, oz), axis_direction=tuple(d), **case.cell
    )
    if case.pressure:
        r = media.lame_radii(cell.outer_radius, cell.inner_radius, case.pressure)
        cell = dataclasses.replace(cell, outer_radius=float(r.outer), inner_radius=float(r.inner))
    return cell


def laboratory(case: Case, rig):
    """The laboratory to render for ``case``: the rig looking through the actual cell.

    The hook for :mod:`stereotriax.synthetic`'s Laboratory: it returns what the
    renderer photographs (cameras, cell; with the Laboratory also distortion, blur,
    lighting, the log's faults). Today only the cell departs, so the calibration sheet is
    photographed once by the rig's own cameras (:func:`rendered`); a Laboratory whose
    cameras distort photographs it through them too.
    """
    return rig.with_cell(actual_cell(case, rig.cell))


def stage():
    """Undrained homogeneous compression, photos at 0.01, 0.2 and 2 % (and one beyond).

    Homogeneous (``case="uniform"``): no barrelling and no drift of the axis, so that the
    radial strain's error is the cell's.
    """
    return synthetic.monotonic_undrained(
        LAW,
        eps_max=0.0201,
        intervals=((1e-4, 60.0), (2e-3, 1140.0), (2e-2, 10800.0), (0.0201, 60.0)),
        height=150.0,
        radius=37.5,
        case="uniform",
    )


def truth_pose(cell, height):
    p, d = np.asarray(cell.axis_point), np.asarray(cell.axis_direction)
    q = p + (height - p[1]) / d[1] * d
    return np.array([q[0], q[2], *np.degrees(np.arctan(d[[0, 2]] / d[1]))])


# --- 1. rendered, through calibrate and run -----------------------------------------------


def _patch_project(case_dir: Path, case: Case, cameras_file: Path, rig) -> None:
    """The case's test.toml and log: the typed cell, its options, the faults."""
    toml = (case_dir / "test.toml").read_text()
    toml = toml.replace("time_offset = 0.0 ", "max_gap = 1e6\ntime_offset = 0.0 ")
    if case.expand:
        toml = toml.replace("max_gap = 1e6\n", "max_gap = 1e6\nexpand_cell = true\n")
    if case.log_temperature:
        toml = toml.replace('dV_mm3"\n', 'dV_mm3"\ncell_temperature = "water_C"\n')
        log = pd.read_csv(case_dir / "log.csv")
        log["water_C"] = case.temperature
        log.to_csv(case_dir / "log.csv", index=False)
    if case.fault == "swapped":
        a, b = rig.cameras
        toml = toml.replace(f'"photos/{a}"', "@A@").replace(f'"photos/{b}"', f'"photos/{a}"')
        toml = toml.replace("@A@", f'"photos/{b}"')
    (case_dir / "test.toml").write_text(toml)
    if case.fault == "other":  # a closer, wider pair's cameras with this file's facts
        other = paper_rig(scale=rig.scale, faces=("front",), distance=200.0, stereo_angle=60.0)
        io.save_cameras(
            case_dir / "cameras.json",
            dict(other.cameras),
            calibration=io.load_calibration_info(cameras_file),
        )
    else:
        shutil.copy(cameras_file, case_dir / "cameras.json")


def _score(m: Measurement, truth_pts: xr.Dataset, st, cell_true) -> dict:
    """The measured results against the truth."""
    times = m.points["time"].values
    t_stage = np.clip(times - N_REST * 10.0, 0.0, None)  # the stage clock (rest before)
    eps_a = np.interp(t_stage, st.times, st.truth["eps_a"].values)
    eps_r = np.interp(t_stage, st.times, st.truth["eps_r"].values)
    out = {}
    p0, t0 = m.points.isel(time=0, face=0), truth_pts.isel(time=0, face=0)
    rc = zip(t0["face_row"].values, t0["face_col"].values, strict=True)
    key = {(int(r), int(c)): i for i, (r, c) in enumerate(rc)}
    labels = zip(p0.row.values, p0.col.values, strict=True)
    idx = [key.get((int(r), int(c)), -1) for r, c in labels]
    ok = np.array(idx) >= 0
    xyz = np.stack([p0[a].values[ok] for a in "xyz"], -1)
    true = np.stack([t0[a].values[np.array(idx)[ok]] for a in "xyz"], -1)
    out["rms3d"] = float(np.sqrt(np.nanmean(np.sum((xyz - true) ** 2, -1))))
    ea = m.average["eps_a_regression"].sel(domain="whole").values
    er = m.average["eps_r"].values
    E = m.stiffness["E_sec"].sel(source="local_whole").values
    for lv in LEVELS:
        k = int(np.argmin(np.abs(eps_a - lv)))
        out[f"ea{lv}"] = float(ea[k] - eps_a[k])
        out[f"er{lv}"] = float(er[k] - eps_r[k])
        out[f"E{lv}"] = float(100 * (E[k] / LAW.secant(eps_a[k]) - 1)) if lv >= 2e-3 else np.nan
    out["rest_ea"] = float(np.max(np.abs(ea[:N_REST])))
    c = m.cell.isel(face=0)
    out["ratio0"], out["ratio"] = float(c["miss_ratio_nominal"]), float(c["miss_ratio"])
    if int(c["cell_fit_status"]) == 0:
        est = np.array([float(c[f"cell_{p}"]) for p in PARAMETERS])
        sd = np.array([float(c[f"cell_{p}_stderr"]) for p in PARAMETERS])
        out["pose_err"] = est - truth_pose(cell_true, float(c["cell_reference_height"]))
        out["pose_sd"] = sd
    out["flagged"] = int((m.points["status"] == 5).sum())  # large_miss_distance
    return out


def rendered(scale: float, seed: int, cases) -> list:
    rig = paper_rig(scale=scale, faces=("front",))
    rng = np.random.default_rng(seed)
    noise = CameraNoise()
    st = stage()
    delay = N_REST * 10.0
    times = np.concatenate([np.arange(N_REST) * 10.0, delay + st.times[1:]])
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        demo.write_calibration(base / "cal", rig, rng=rng, noise=noise)
        cameras_file = calibrate_config(base / "cal" / "calibrate.toml")["cameras"]
        centre = max(
            np.linalg.norm(c.center - rig.cameras[n].center)
            for n, c in io.load_cameras(cameras_file).items()
        )
        print(f"calibration (rendered, nominal set-up): camera centres within {centre:.4f} mm")
        specimen = synthetic.Specimen()
        deformation = demo._delayed(st.deformation, delay)
        truth_pts = ground_truth(specimen, deformation, times, ("front",))
        for case in cases:
            t0 = time.perf_counter()
            d = base / f"case{len(rows)}"
            lab = laboratory(case, rig)
            demo.write_test(
                d, lab, specimen, st, times, rng=rng, noise=noise, delay=delay, n_stationary=N_REST
            )
            _patch_project(d, case, cameras_file, rig)
            try:
                m = Measurement.open(run_config(d / "test.toml", progress=False))
                row = _score(m, truth_pts, st, lab.cell)
            except StereoConsistencyError as exc:
                row = {"stopped": type(exc).__name__ + ": " + str(exc)[:90]}
            row["case"], row["seconds"] = case.name, time.perf_counter() - t0
            rows.append(row)
            _print_row(row)
            shutil.rmtree(d)
    return rows


# --- 2. projected pixels plus noise ------------------------------------------------------


def projected(scale: float, case: Case, noise_px: float, rng) -> dict:
    """A laboratory's photos replaced by projected pixels with Gaussian noise."""
    rig = paper_rig(scale=scale, faces=("front",))
    cams = list(rig.cameras.values())
    actual = actual_cell(case, rig.cell)
    typed = rig.cell
    st = stage()
    truth = ground_truth(synthetic.Specimen(), st.deformation, st.times, ("front",))
    f = truth.isel(face=0)
    xyz = np.stack([f[a].values for a in "xyz"], -1)  # (T, n, 3)
    seen = np.isfinite(xyz).all(-1).all(0)
    xyz = xyz[:, seen]
    uv = np.stack([actual.project(c, xyz)[0] for c in cams])  # (camera, time, target, 2)
    # a target's position error persists from frame to frame (the tracker measures
    # displacements from the first frame); each frame adds a fifth of it
    uv = uv + rng.normal(0.0, noise_px, (uv.shape[0], 1, *uv.shape[2:]))
    uv = uv + rng.normal(0.0, noise_px / 5, uv.shape)
    face = Face(
        name="front", cameras=rig.cameras, cell=typed, rms_px=dict.fromkeys(rig.cameras, 0.05)
    )
    rows, cols = f["face_row"].values[seen], f["face_col"].values[seen]
    first = {n: _as_detection(uv[k, 0], rows, cols) for k, n in enumerate(rig.cameras)}
    out = {"case": case.name}
    if case.fault is not None:
        return out
    out["ratio0"] = check_stereo(face, first, limit=np.inf)["median_ratio"]
    states = None
    if case.log_temperature or case.expand:
        states = cellfit.cell_states(
            typed,
            st.times,
            temperature=[case.temperature] * len(st.times) if case.log_temperature else None,
            pressure=[case.pressure] * len(st.times) if case.expand else None,
        )
    cell0 = cellfit.state_at(typed, states, 0)
    fit = fit_cell([(cams, uv[:, 0])], cell0)
    out["ratio"] = check_stereo(dataclasses.replace(face, cell=fit.cell), first, limit=np.inf)[
        "median_ratio"
    ]
    out["pose_err"] = np.array([fit.values[p] for p in PARAMETERS]) - truth_pose(
        actual, fit.reference_height
    )
    out["pose_sd"] = np.array([fit.stderr[p] for p in PARAMETERS])
    tri = cellfit.triangulate_states(cams, uv, fit.cell, states)
    out["rms3d"] = float(np.sqrt(np.nanmean(np.sum((tri.points[0] - xyz[0]) ** 2, -1))))
    pts = xr.Dataset(
        {a: (("time", "face", "target"), tri.points[:, None, :, i]) for i, a in enumerate("xyz")},
        coords={"time": st.times, "row": ("target", rows), "col": ("target", cols)},
    )
    pts["status"] = (("time", "face", "target"), tri.status[:, None].astype(np.int8))
    first = pts.isel(time=0).drop_vars("time")
    pts = pts.assign_coords(
        face=["front"], Y0=first["y"], theta0=np.arctan2(first["x"], first["z"])
    )
    axis = {"front": (typed.axis_point, typed.axis_direction)}  # the base's, as run does
    strains = StrainMesh.from_grid(pts).strains(pts, axis="cell", cell_axis=axis)
    m = Measurement(points=pts, strains=strains, axial=regression_strains(pts))
    m = m.analyse(test_log=st.log, height=150.0, diameter=75.0)
    ea = m.average["eps_a_regression"].sel(domain="whole").values
    er = m.average["eps_r"].values
    E = m.stiffness["E_sec"].sel(source="local_whole").values
    eps_a, eps_r = st.truth["eps_a"].values, st.truth["eps_r"].values
    for lv in LEVELS:
        k = int(np.argmin(np.abs(eps_a - lv)))
        out[f"ea{lv}"] = float(ea[k] - eps_a[k])
        out[f"er{lv}"] = float(er[k] - eps_r[k])
        out[f"E{lv}"] = float(100 * (E[k] / LAW.secant(eps_a[k]) - 1)) if lv >= 2e-3 else np.nan
    out["position_sd"] = fit.position_stderr
    return out


def _as_detection(uv, rows, cols):
    return xr.Dataset(
        {
            "u": ("target", uv[:, 0]),
            "v": ("target", uv[:, 1]),
            "status": ("target", np.zeros(len(uv), dtype=np.int8)),
        },
        coords={"row": ("target", rows), "col": ("target", cols)},
    )


# --- 3. coverage -------------------------------------------------------------------------


def coverage(scale: float, seeds: int, noise_px: float) -> None:
    rig = paper_rig(scale=scale, faces=("front",))
    cams = list(rig.cameras.values())
    case = CASES[11]  # the typical re-seated cell (its pose)
    actual = actual_cell(dataclasses.replace(case, cell={}, pressure=0.0), rig.cell)
    truth = ground_truth(synthetic.Specimen(), synthetic.Identity(), [0.0], ("front",))
    truth = truth.isel(time=0, face=0)
    X = np.stack([truth[a].values for a in "xyz"], -1)
    X = X[np.isfinite(X).all(-1)]  # the dots facing the front pair
    uv0 = np.stack([actual.project(c, X)[0] for c in cams])
    z, err, data_sd, sd = [], [], [], []
    for seed in range(seeds):
        noise = np.random.default_rng(1000 + seed).normal(0.0, noise_px, uv0.shape)
        fit = fit_cell([(cams, uv0 + noise)], rig.cell)
        e = np.array([fit.values[p] for p in PARAMETERS])
        e = e - truth_pose(actual, fit.reference_height)
        s = np.array([fit.stderr[p] for p in PARAMETERS])
        z.append(e / s)
        err.append(e)
        sd.append(s)
        data_sd.append([fit.data_stderr[p] for p in PARAMETERS])
    z, err = np.array(z), np.array(err)
    print(
        f"\ncoverage, projected pixels + {noise_px} px noise, scale {scale:g}, {seeds} seeds, "
        f"pose {case.pose}"
    )
    print(
        f"{'parameter':<10} {'|err|<=2sd':>10} {'rms z':>6} {'rms err':>9} {'mean sd':>9} "
        f"{'data sd':>9}  observable"
    )
    for i, p in enumerate(PARAMETERS):
        u = "mm" if i < 2 else "deg"
        ds = np.mean(np.array(data_sd)[:, i])
        obs = ds <= cellfit.OBSERVABLE[p]
        inside, rms_z = np.mean(np.abs(z[:, i]) <= 2), np.sqrt(np.mean(z[:, i] ** 2))
        print(
            f"{p:<10} {inside:10.0%} {rms_z:6.2f} "
            f"{np.sqrt(np.mean(err[:, i] ** 2)):9.4f} {np.mean(np.array(sd)[:, i]):9.4f} "
            f"{ds:9.4f}  {'yes' if obs else 'no'} ({u})"
        )


# --- 4. what a band of the sheet's dots on the cell would see (projected) ------------------


def band(scale: float, seeds: int, noise_px: float) -> None:
    """The second source for the offset toward the cameras, measured on projected pixels.

    A band of the calibration sheet's dots left on the cell's outer surface, two rows
    at y = 0 and 10 mm and two at 140 and 150 mm (where the lines of sight pass below and
    above the specimen's image), 10 mm apart round the face: seen in air (no
    refraction), triangulated, and a cylinder of the typed outer radius fitted to them
    gives the axis. Printed: the RMS error of the four
    parameters over the seeds. Not in the pipeline: the renderer draws no such band into
    a test photo, and the detection would have to tell its dots from the specimen's.
    """
    from scipy.optimize import least_squares

    rig = paper_rig(scale=scale, faces=("front",))
    cams = list(rig.cameras.values())
    actual = actual_cell(CASES[11], rig.cell)
    p0, d0 = np.asarray(actual.axis_point), np.asarray(actual.axis_direction)
    d0 = d0 / np.linalg.norm(d0)
    toward = np.mean([c.center for c in cams], 0) - p0  # the cameras' side of the cell
    e2 = toward - (toward @ d0) * d0
    e2 /= np.linalg.norm(e2)
    e1 = np.cross(d0, e2)
    th = np.arange(-25, 26, 10 / actual.outer_radius * 180 / np.pi) * np.pi / 180
    y = np.array([0.0, 10.0, 140.0, 150.0]) - 75.0  # seen past the specimen's ends
    T, Y = np.meshgrid(th, y)
    R = actual.outer_radius
    radial = np.sin(T).reshape(-1, 1) * e1 + np.cos(T).reshape(-1, 1) * e2  # facing them
    pts = p0 + Y.reshape(-1, 1) * d0 + R * radial
    uv0 = np.stack([c.project(pts) for c in cams])
    w, h = cams[0].size
    seen = ((uv0 >= 0) & (uv0 < [w, h])).all(-1).all(0)
    uv0, pts = uv0[:, seen], pts[seen]

    def residual(q, X):
        point = np.array([q[0], 75.0, q[1]])
        d = np.array([np.tan(np.radians(q[2])), 1.0, np.tan(np.radians(q[3]))])
        d /= np.linalg.norm(d)
        v = X - point
        return np.linalg.norm(v - (v @ d)[:, None] * d, axis=-1) - R

    truth = truth_pose(actual, 75.0)
    errs = []
    for seed in range(seeds):
        uv = uv0 + np.random.default_rng(2000 + seed).normal(0.0, noise_px, uv0.shape)
        X = triangulate(cams, uv).points
        errs.append(least_squares(residual, np.zeros(4), args=(X,)).x - truth)
    rms = np.sqrt(np.mean(np.square(errs), axis=0))
    print(f"\nband of the sheet's dots on the cell (projected, in air, {seen.sum()} dots, "
          f"{noise_px} px noise, scale {scale:g}, {seeds} seeds): RMS error "
          + ", ".join(f"{p} {v:.4f}" for p, v in zip(PARAMETERS, rms, strict=True))
          + " (mm, mm, deg, deg)")  # fmt: skip


# --- printing ----------------------------------------------------------------------------


def _print_header(label: str) -> None:
    print(f"\n{label}")
    print(
        f"{'laboratory':<45} {'3D RMS':>7} {'eps_a err (1e-6) at':>22} "
        f"{'eps_r err (1e-6) at':>22} {'E_sec err %':>12} {'ratio':>12}  "
        f"pose error / sd (x mm, z mm, tilt_x deg, tilt_z deg)"
    )
    print(
        f"{'':<45} {'(mm)':>7} {'0.01%':>7}{'0.2%':>7}{'2%':>8} {'0.01%':>7}{'0.2%':>7}"
        f"{'2%':>8} {'0.2%':>6}{'2%':>6} {'typed':>6}{'fit':>6}"
    )


def _print_row(r: dict) -> None:
    if "stopped" in r:
        print(f"{r['case']:<45} STOPPED ({r['stopped']})")
        return
    if "rms3d" not in r:
        print(f"{r['case']:<45} (not projected: a fault of the photos or the files)")
        return
    ea = "".join(f"{1e6 * r[f'ea{lv}']:7.1f}" for lv in LEVELS)
    er = "".join(f"{1e6 * r[f'er{lv}']:7.1f}" for lv in LEVELS)
    E = "".join(f"{r[f'E{lv}']:6.2f}" for lv in LEVELS[1:])
    pose = ""
    if "pose_err" in r:
        pose = ", ".join(
            f"{e:+.4f}/{e / s:+.1f}" for e, s in zip(r["pose_err"], r["pose_sd"], strict=True)
        )
    flag = f"  [{r['flagged']} flagged]" if r.get("flagged") else ""
    print(
        f"{r['case']:<45} {r['rms3d']:7.4f} {ea} {er} {E} {r['ratio0']:6.2f}{r['ratio']:6.2f}  "
        f"{pose}{flag}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scales", type=float, nargs="+", default=[0.25, 1.0])
    ap.add_argument("--seeds", type=int, default=40, help="coverage seeds")
    ap.add_argument("--noise", type=float, default=0.02, help="projected pixels' noise (px)")
    ap.add_argument("--seed", type=int, default=21)
    ap.add_argument("--quick", action="store_true", help="a few cases, 8 coverage seeds")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    cases = CASES if not args.quick else (CASES[0], CASES[1], CASES[11], CASES[15])
    seeds = 8 if args.quick else args.seeds
    print(__doc__.split("\n\n")[0])
    for scale in args.scales:
        if scale == 0.25:
            _print_header(
                f"1. rendered, scale {scale:g}, through calibrate and run (CameraNoise(), JPEG 95)"
            )
            rendered(scale, args.seed, cases)
        _print_header(
            f"2. projected pixels + {args.noise} px noise (labelled: not rendered), "
            f"scale {scale:g}, true cameras"
        )
        rng = np.random.default_rng(args.seed)
        for case in cases:
            _print_row(projected(scale, case, args.noise, rng))
    for scale in args.scales:
        coverage(scale, seeds, args.noise)
    for scale in args.scales:
        band(scale, seeds, args.noise)


if __name__ == "__main__":
    main()
