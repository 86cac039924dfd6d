"""Eccentricity of dot targets: predicted offsets against rendered dots and a conic.

Ground truth: the intensity centroid of dots rendered by ``stereotriax.synthetic``
(ray-traced, in air and through the cell), the centre of the image conic of a flat
circle (closed form), and the true cameras of the synthetic rig.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import ndimage

from stereotriax.calibrate import calibrate_from_targets
from stereotriax.camera import PinholeCamera
from stereotriax.eccentricity import (
    MAX_OBLIQUITY,
    calibrate_corrected,
    correct_first_frame,
    correct_pixels,
    cylinder_normals,
    dot_offsets,
)
from stereotriax.targets import TargetGrid
from stereotriax.vocabulary import STATUS

synthetic = pytest.importorskip("stereotriax.synthetic")
render = pytest.importorskip("stereotriax.synthetic.render")
rigmod = pytest.importorskip("stereotriax.synthetic.rig")

FLAGS = STATUS["eccentricity"]


# --- closed form: a flat circle images as an ellipse (a conic) ------------------------


def _conic_centre(camera, centre, t1, t2, r):
    """Image of a flat circle: the centre of the conic ``H^-T diag(1, 1, -r^2) H^-1``."""
    H = camera.K @ np.column_stack([camera.R @ t1, camera.R @ t2, camera.R @ centre + camera.t])
    Hi = np.linalg.inv(H)
    Q = Hi.T @ np.diag([1.0, 1.0, -(r**2)]) @ Hi
    return np.linalg.solve(Q[:2, :2], -Q[:2, 2])


def test_flat_dot_centroid_is_the_conic_centre():
    cam = PinholeCamera.look_at(
        eye=(40.0, 10.0, 250.0), target=(0, 0, 0), f_px=3700.0, size=(3648, 4864)
    )
    rng = np.random.default_rng(4)
    C = np.column_stack([rng.uniform(-30, 30, 12), rng.uniform(-30, 30, 12), np.zeros(12)])
    tilts = np.radians(np.linspace(0, 75, 12))
    view = cam.center - C
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    side = np.cross(view, [0.0, 1.0, 0.0])
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    N = np.cos(tilts)[:, None] * view + np.sin(tilts)[:, None] * side  # tilted from the view
    up = np.cross(N, side)
    off = dot_offsets(cam, C, N, 4.0, axis_direction=(0.0, 1.0, 0.0), max_obliquity=90)
    fine = dot_offsets(cam, C, N, 4.0, max_obliquity=90, n_outline=1024)
    assert_allclose(off.obliquity, np.degrees(tilts), rtol=0, atol=1e-5)
    for k in range(C.shape[0]):
        axial = up[k] - (up[k] @ N[k]) * N[k]
        t2 = axial / np.linalg.norm(axial)
        t1 = np.cross(t2, N[k])
        expect = _conic_centre(cam, C[k], t1, t2, 2.0)
        assert_allclose(off.centroid_uv[k], expect, rtol=0, atol=1e-4)  # px, 256 points
        assert_allclose(fine.centroid_uv[k], expect, rtol=0, atol=2e-6)  # converges
    assert_allclose(off.offset, off.centroid_uv - cam.project(C), rtol=0, atol=1e-12)
    # perspective alone moves the centroid of the oblique dots by tenths of a pixel
    assert np.abs(off.offset).max() > 0.1


def test_outline_converges_and_curvature_has_its_flat_limit():
    cam = PinholeCamera.look_at(
        eye=(0.0, 80.0, 260.0), target=(0, 75, 0), f_px=3700.0, size=(3648, 4864)
    )
    th = np.radians([-40.0, -20.0, 0.0, 25.0, 35.0])
    C = np.column_stack([133 * np.sin(th), np.full(5, 70.0), 133 * np.cos(th)])
    N, R = cylinder_normals(C)
    assert_allclose(R, 133.0, rtol=0, atol=1e-12)
    size = 4.0 * cam.fx / np.linalg.norm(cam.center - C, axis=1)
    assert size.max() > 110  # px: the sheet's dots at full resolution
    coarse = dot_offsets(cam, C, N, 4.0, radius=R).offset  # 256 outline points
    fine = dot_offsets(cam, C, N, 4.0, radius=R, n_outline=4096).offset
    assert_allclose(coarse, fine, rtol=0, atol=5e-5)
    flat = dot_offsets(cam, C, N, 4.0, radius=np.inf).offset
    near_flat = dot_offsets(cam, C, N, 4.0, radius=1e9).offset
    assert_allclose(near_flat, flat, rtol=0, atol=1e-6)
    # the sheet's curvature matters at the 0.1 px level
    assert np.isfinite(fine).all() and np.abs(fine - flat).max() > 0.1


# --- against rendered dots ----------------------------------------------------------


def _intensity_centroid(image, lo, membrane):
    """Centroid of a window's excess over the membrane, in the dot nearest the middle."""
    w = image.mean(axis=-1).astype(np.float64) - float(np.mean(membrane))
    lab, n = ndimage.label(w > 0.5 * w.max())
    sizes = ndimage.sum(np.ones_like(w), lab, range(1, n + 1))
    mask = ndimage.binary_dilation(lab == 1 + int(np.argmax(sizes)), iterations=3)
    w = np.where(mask, np.clip(w, 0.0, None), 0.0)
    vv, uu = np.mgrid[lo[1] : lo[1] + w.shape[0], lo[0] : lo[0] + w.shape[1]]
    return np.array([(w * uu).sum(), (w * vv).sum()]) / w.sum()


def _rendered_vs_predicted(camera, surface, cell, wanted):
    """(obliquity, measured - predicted, measured - centre image) for dots near ``wanted``."""
    tg = surface.targets()
    X = np.stack([tg[a].values for a in "xyz"], axis=-1)
    N, R = cylinder_normals(X)
    off = dot_offsets(camera, X, N, surface.dot_diameter, radius=R, cell=cell, max_obliquity=90)
    w, h = camera.size
    c = off.centre_uv
    # windows about 1.4 times the dot's image size
    halves = np.ceil(
        1.4 * surface.dot_diameter * camera.fx / np.linalg.norm(camera.center - X, axis=1)
    )
    m = halves + 2
    inside = np.isfinite(c).all(-1) & (c[:, 0] > m) & (c[:, 0] < w - m)
    inside &= (c[:, 1] > m) & (c[:, 1] < h - m) & ~tg["hidden"].values
    opts = render.RenderOptions(platen_extent=0.0)
    rows = []
    for target in wanted:
        cand = np.flatnonzero(inside & (np.abs(off.obliquity - target) < 3.0))
        assert cand.size, f"no dot near {target} degrees obliquity"
        i = cand[np.argmin(np.abs(off.obliquity[cand] - target))]
        half = int(halves[i])
        lo = np.round(c[i]).astype(int) - half
        img = render.render(
            camera,
            surface,
            cell=cell,
            window=(lo[0], lo[1], lo[0] + 2 * half + 1, lo[1] + 2 * half + 1),
            options=opts,
        )
        measured = _intensity_centroid(img, lo, surface.membrane_colour)
        rows.append((off.obliquity[i], measured - (c[i] + off.offset[i]), measured - c[i]))
    return rows


@pytest.mark.parametrize("medium", ["air", "air_distorted", "water"])
def test_offset_matches_rendered_dots_to_60_degrees(medium):
    """Full resolution (dots 50-115 px): the prediction within 0.01 px of the image."""
    rig = rigmod.paper_rig(scale=1.0, faces=("front",), cell=medium == "water")
    cam = rig.cameras["front_left"]
    if medium == "air_distorted":
        cam = dataclasses.replace(cam, dist=np.array([-0.08, 0.05, 4e-4, -3e-4, 0.0]))
    # 2.5 mm dots on the membrane in the water; 4 mm dots on the cell's outer surface
    surface = synthetic.Specimen() if medium == "water" else rigmod.calibration_sheet()
    rows = _rendered_vs_predicted(cam, surface, rig.cell, (0, 15, 30, 45, 58))
    obliquity = np.array([r[0] for r in rows])
    corrected = np.array([np.hypot(*r[1]) for r in rows])
    uncorrected = np.array([np.hypot(*r[2]) for r in rows])
    assert obliquity.max() > 55
    assert corrected.max() < 0.01, (obliquity, corrected)
    # the offsets are real: without the correction the image is off by far more
    assert uncorrected.max() > 0.2, uncorrected


def test_status_flags_and_correction():
    cam = PinholeCamera.look_at(
        eye=(0.0, 0.0, 250.0), target=(0, 0, 0), f_px=3000.0, size=(3648, 4864)
    )
    C = np.array([[0.0, 0, 0], [5, 0, 0], [0, 0, 0], [np.nan, 0, 0], [0, 0, 400.0]])
    N = np.array([[0.0, 0, 1], [1, 0, 1], [0, 0, -1], [0, 0, 1], [0, 0, 1]])
    off = dot_offsets(cam, C, N, 2.0, max_obliquity=40)
    assert off.status.tolist() == [
        FLAGS.ok,
        FLAGS.too_oblique,
        FLAGS.facing_away,
        FLAGS.invalid_input,
        FLAGS.projection_failed,  # behind the camera
    ]
    assert np.isfinite(off.offset[0]).all() and np.isnan(off.offset[1:]).all()
    assert_allclose(off.offset[0], 0.0, rtol=0, atol=1e-9)  # a dot facing the camera
    assert off.obliquity[1] == pytest.approx(45.0, abs=1.5)
    uv = np.arange(30.0).reshape(3, 5, 2)  # (time, target, 2)
    kept = correct_pixels(uv, off)
    dropped = correct_pixels(uv, off, oblique="drop")
    assert_allclose(kept[:, 1:], uv[:, 1:], rtol=0, atol=0)
    assert np.isnan(dropped[:, 1:]).all() and np.isfinite(dropped[:, 0]).all()
    assert MAX_OBLIQUITY == 70.0
    with pytest.raises(ValueError, match="oblique"):
        correct_pixels(uv, off, oblique="ignore")
    with pytest.raises(ValueError, match="targets"):
        correct_pixels(uv[:, :3], off)


def test_bad_arguments_are_named():
    cam = PinholeCamera.look_at(
        eye=(0.0, 0.0, 250.0), target=(0, 0, 0), f_px=3000.0, size=(3648, 4864)
    )
    C, N = np.zeros((2, 3)), np.tile([0.0, 0, 1], (2, 1))
    with pytest.raises(ValueError, match="dot_diameter"):
        dot_offsets(cam, C, N, 0.0)
    with pytest.raises(ValueError, match="normals"):
        dot_offsets(cam, C, N[:1], 1.0)
    with pytest.raises(ValueError, match="radius"):
        dot_offsets(cam, C, N, 1.0, radius=-1.0)
    with pytest.raises(ValueError, match="max_obliquity"):
        dot_offsets(cam, C, N, 1.0, max_obliquity=120)
    with pytest.raises(TypeError, match="PinholeCamera"):
        dot_offsets("camera", C, N, 1.0)
    with pytest.raises(ValueError, match="n_camera"):
        correct_first_frame([cam, cam], np.zeros((3, 1, 2, 2)), dot_diameter=1.0)


# --- calibration and the pipeline ---------------------------------------------------


def _sheet_known(sheet, face="front"):
    tg, lab = sheet.targets(), sheet.labels_for_face(face, half_angle=np.radians(80))
    ok = ~tg["hidden"].values
    return {
        (int(r), int(c)): (float(x), float(y), float(z))
        for r, c, x, y, z in zip(
            lab.face_row.values[ok],
            lab.face_col.values[ok],
            tg.x.values[ok],
            tg.y.values[ok],
            tg.z.values[ok],
            strict=True,
        )
    }


def test_corrected_calibration_recovers_the_camera_centre(rng):
    """1/4 scale, the rendered sheet on the cell: centre within 0.05 mm (goal)."""
    rig = rigmod.paper_rig(scale=0.25, faces=("front",))
    sheet = rigmod.calibration_sheet(rig.cell)
    cam = rig.cameras["front_left"]
    linear = render.render(cam, sheet, options=render.RenderOptions(platen_extent=0.0))
    img = 255 * np.clip(linear, 0, 1) ** (1 / 2.2) + rng.normal(0, 1.0, linear.shape)
    det = TargetGrid().detect(np.clip(img, 0, 255).astype(np.uint8))
    known = _sheet_known(sheet)
    plain, _ = calibrate_from_targets(det, known)
    est, report, info = calibrate_corrected(det, known, dot_diameter=sheet.dot_diameter)
    err_plain = np.linalg.norm(plain.center - cam.center)
    err = np.linalg.norm(est.center - cam.center)
    assert err_plain > 0.08  # mm: the sheet's eccentricity moves a plain calibration
    assert err < 0.05 and err < 0.3 * err_plain, (err, err_plain)
    assert info.converged and 1 <= info.n_iterations <= 6
    assert np.linalg.norm(info.initial.center - plain.center) < 1e-9
    assert report.rms < 0.05
    off = info.offsets
    assert off.sizes["target"] == report.n_points + int((off.status != 0).sum())
    assert off["u_offset"].attrs["units"] == "pixel"
    with pytest.raises(ValueError, match="dot_diameter"):
        calibrate_corrected(det, known, dot_diameter=-4.0)
    with pytest.raises(TypeError, match="normals"):
        calibrate_corrected(det, known, dot_diameter=4.0, normals="radial")


def test_measure_corrects_first_frame_positions():
    """Through the cell at 1/4 scale: 3D error of the specimen's dots <= 0.01 mm (goal)."""
    from stereotriax.rig import Face, Test
    from stereotriax.synthetic.noise import CameraNoise
    from stereotriax.tracking import HybridTracker

    rig = rigmod.paper_rig(scale=0.25, faces=("front",))
    specimen = synthetic.Specimen()
    motion = synthetic.RigidMotion(translation=lambda t: (0.3 * t, -0.2 * t, 0.1 * t))
    series = render.render_series(
        rig,
        specimen,
        motion,
        [0.0, 1.0],
        rng=np.random.default_rng(3),
        noise=CameraNoise.paper(),
    )
    face = Face(name="front", cameras=dict(rig.cameras), cell=rig.cell)
    grid = TargetGrid(layout=specimen.grid, row_colour="red", column_colour="green")
    grey = {
        n: [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in fr] for n, fr in series.frames.items()
    }
    first = {n: fr[0] for n, fr in series.frames.items()}
    truth = series.truth
    vis = truth["visible"].values[0]
    key = {
        (int(r), int(c)): i
        for i, (r, c) in enumerate(
            zip(truth["face_row"].values[0], truth["face_col"].values[0], strict=True)
        )
        if vis[i]
    }
    out = {}
    for d in (None, specimen.dot_diameter):
        test = Test([face], grid=grid, tracker=HybridTracker(progress=False), dot_diameter=d)
        m = test.measure(grey, first=first)
        p = m.points.isel(face=0)
        idx = [key[(int(r), int(c))] for r, c in zip(p.row.values, p.col.values, strict=True)]
        xyz = np.stack([p[a].values for a in "xyz"], axis=-1)
        true = np.stack([truth[a].values[:, 0][:, idx] for a in "xyz"], axis=-1)
        out[d] = (xyz, np.sqrt(np.nanmean(np.sum((xyz - true) ** 2, axis=-1), axis=1)), m)
    xyz0, rms0, m0 = out[None]
    xyz1, rms1, m1 = out[specimen.dot_diameter]
    assert np.all(rms0 > 0.012), rms0  # mm: the eccentricity, uncorrected
    assert np.all(rms1 <= 0.006), rms1  # the goal is 0.01 mm
    # displacements are unchanged (to well below the 1e-3 mm precision)
    assert_allclose(xyz1[1] - xyz1[0], xyz0[1] - xyz0[0], rtol=0, atol=2e-4)
    # the tracks stay the measured centroids; the points say they were corrected
    for n in rig.cameras:
        assert_allclose(m1.tracks[n]["u"], m0.tracks[n]["u"], rtol=0, atol=0)
    assert m0.points.attrs["eccentricity"] == "none"
    assert "2.5 mm" in m1.points.attrs["eccentricity"]
    with pytest.raises(ValueError, match="dot_diameter"):
        Test([face], grid=grid, dot_diameter=0)
