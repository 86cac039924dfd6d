"""Calibration from targets, chessboards and dot plates.

Ground truth: OpenCV's published calibration of its stereo chessboard sample, DICe's
RMS bar on its dot plate, and a calibration sheet on the cell's outer surface drawn
with OpenCV at ``PinholeCamera.project`` of known points.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from numpy.testing import assert_allclose

from stereotriax.calibrate import (
    calibrate_from_targets,
    calibrate_intrinsics_opencv,
    calibrate_planar_views,
    detections_to_views,
    pattern_points,
)
from stereotriax.camera import PinholeCamera
from stereotriax.errors import CalibrationError
from stereotriax.targets import TargetGrid

R_CELL = 133.0  # mm, the cell's outer surface (paper Fig. 3c)


def sheet(n_rows=10, n_cols=16, pitch=5.0, y0=75.0):
    """Known (row, col) -> xyz of a dot sheet wrapped on the cell (centred at theta = pi)."""
    i, j = np.meshgrid(
        np.arange(-n_rows, n_rows + 1), np.arange(-n_cols, n_cols + 1), indexing="ij"
    )
    i, j = i.ravel(), j.ravel()
    theta = math.pi + j * pitch / R_CELL
    xyz = np.stack([R_CELL * np.sin(theta), y0 + i * pitch, R_CELL * np.cos(theta)], 1)
    return i, j, theta, xyz


def draw_sheet(camera, rng, *, dot_d=1.2, pitch=5.0):
    i, j, theta, xyz = sheet(pitch=pitch)
    w, h = camera.size
    img = np.full((h, w), 215, np.uint8)
    phi = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    r = dot_d / 2
    th = theta[:, None] + (r / R_CELL) * np.cos(phi)
    yy = xyz[:, 1:2] + r * np.sin(phi)
    edge = np.stack([R_CELL * np.sin(th), yy, R_CELL * np.cos(th)], -1)
    uv_e = camera.project(edge)
    uv = camera.project(xyz)
    m = 40
    vis = np.isfinite(uv_e).all(axis=(1, 2))
    vis &= (uv_e[..., 0].min(1) > m) & (uv_e[..., 0].max(1) < w - m)
    vis &= (uv_e[..., 1].min(1) > m) & (uv_e[..., 1].max(1) < h - m)
    for k in np.flatnonzero(vis):
        cv2.fillPoly(img, [np.round(uv_e[k] * 16).astype(np.int32)], 35, cv2.LINE_AA, 4)
    normal = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], 1)
    view = camera.center - xyz
    vis &= (normal * view).sum(1) / np.linalg.norm(view, axis=1) > 0.5
    img = np.clip(img + rng.normal(0, 1.5, img.shape), 0, 255).astype(np.uint8)
    return img, {(int(a), int(b)): p for a, b, p in zip(i, j, xyz, strict=True)}, uv, (i, j), vis


def camera_true():
    a = math.pi - math.radians(22.5)
    eye = (262 * math.sin(a), 80.0, 262 * math.cos(a))
    return PinholeCamera.look_at(eye=eye, target=(0, 75, 0), f_px=3300.0, size=(4864, 3648))


def test_pattern_points():
    p = pattern_points("chessboard", (9, 6), 25.0)
    assert p.shape == (54, 3)
    assert_allclose(p[1] - p[0], [25.0, 0, 0], rtol=0, atol=0)
    assert_allclose(p[9] - p[0], [0, 25.0, 0], rtol=0, atol=0)
    a = pattern_points("asymmetric_circles", (4, 11), 10.0)
    assert_allclose(a[4], [10.0, 10.0, 0], rtol=0, atol=0)  # odd rows shifted
    with pytest.raises(ValueError, match="kind"):
        pattern_points("ring", (3, 3), 1.0)


@pytest.mark.realdata
def test_chessboard_reproduces_opencv(shared_data):
    folder = shared_data / "opencv-chessboard" / "images"
    images = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in sorted(folder.glob("left*.jpg"))]
    assert len(images) == 13
    cal = calibrate_intrinsics_opencv(images, ("chessboard", (9, 6), 25.0))
    assert len(cal.used) == 13
    # OpenCV's published fx = fy = 535.916 (CALIB_FIX_ASPECT_RATIO), RMS 0.393 px
    assert abs(cal.K[0, 0] / 535.916 - 1) < 0.005
    assert cal.K[0, 0] == cal.K[1, 1]
    assert_allclose(cal.K[:2, 2], [342.283, 235.571], rtol=0, atol=2.0)
    assert 0.36 < cal.rms < 0.45
    assert_allclose(cal.dist[:2], [-0.26637, -0.038589], rtol=0, atol=0.02)
    # each view's camera reprojects its own corners at the RMS level
    assert np.median(cal.per_view_rms) < 0.3 and np.all(cal.per_view_rms < 1.5)


@pytest.mark.realdata
@pytest.mark.slow
def test_dice_dot_plate_calibration(shared_data):
    folder = shared_data / "dice-dot-plate"
    grid = TargetGrid(markers=((0, 0), (5, 0), (0, 3)))

    def known(rows, cols):  # 3.5 mm pitch, y up along the plate's rows
        return np.stack([3.5 * cols, 3.5 * rows, np.zeros(rows.size)], 1).astype(float)

    for s in (0, 1):
        dets = []
        for i in range(1, 14):
            img = cv2.imread(str(folder / f"CalB-sys2-{i:04d}_{s}.jpeg"), cv2.IMREAD_GRAYSCALE)
            ds = grid.detect(img)
            used = (ds.col >= -2) & (ds.col <= 7) & (ds.row >= -2) & (ds.row <= 5)
            dets.append(ds.where(used, drop=True))
        uvs, xyzs = detections_to_views(dets, known)
        cal = calibrate_planar_views(uvs, xyzs, size=(2448, 2048), flags=("fix_k3",))
        # DICe's own test requires its stereo calibration RMS <= 0.75 px
        assert cal.rms <= 0.75, cal
        assert cal.n_points >= 13 * 72


def test_calibrate_from_sheet_on_the_cell(rng):
    cam = camera_true()
    img, known, uv_true, (i, j), vis = draw_sheet(cam, rng)
    o = uv_true[(i == 0) & (j == 0)][0]
    ds = TargetGrid(polarity="dark").detect(img, origin=tuple(o))
    # every dot seen at less than 60 degrees obliquity (grazing ones are noise)
    assert ds.sizes["target"] >= 0.97 * vis.sum()
    truth = {(int(a), int(b)): p for a, b, p in zip(i, j, uv_true, strict=True)}
    for r, c, u, v in zip(ds.row.values, ds.col.values, ds.u.values, ds.v.values, strict=True):
        assert np.hypot(*(truth[(int(r), int(c))] - (u, v))) < 0.5
    est, report = calibrate_from_targets(ds, known)
    assert report.rms <= 0.1, report
    assert np.linalg.norm(est.center - cam.center) <= 0.5
    assert_allclose([est.fx, est.fy], [3300.0, 3300.0], rtol=2e-3, atol=0)
    # the same with a Dataset of known coordinates and known intrinsics
    import xarray as xr

    keys = list(known)
    kds = xr.Dataset(
        {
            "x": ("target", [known[k][0] for k in keys]),
            "y": ("target", [known[k][1] for k in keys]),
            "z": ("target", [known[k][2] for k in keys]),
        },
        coords={"row": ("target", [k[0] for k in keys]), "col": ("target", [k[1] for k in keys])},
    )
    est2, rep2 = calibrate_from_targets(ds, kds, intrinsics=cam)
    assert rep2.rms <= 0.1
    assert np.linalg.norm(est2.center - cam.center) <= 0.5


def test_calibration_errors(rng):
    cam = camera_true()
    img, _known, uv_true, (i, j), _ = draw_sheet(cam, rng)
    o = uv_true[(i == 0) & (j == 0)][0]
    ds = TargetGrid(polarity="dark").detect(img, origin=tuple(o))
    with pytest.raises(CalibrationError, match="numbering"):
        calibrate_from_targets(ds, {(100, 100): (0.0, 0.0, 0.0)})
    with pytest.raises(TypeError, match="known_xyz"):
        calibrate_from_targets(ds, 3.0)
    with pytest.raises(CalibrationError, match="3 views"):
        calibrate_planar_views([np.zeros((10, 2))], [np.zeros((10, 3))], size=(100, 100))
    with pytest.raises(CalibrationError, match="found in 0"):
        calibrate_intrinsics_opencv([np.zeros((60, 80), np.uint8)] * 3)


@pytest.mark.parametrize("scale", [0.5, pytest.param(1.0, marks=pytest.mark.slow)])
def test_calibrate_from_rendered_sheet(rng, scale):
    """The synthetic laboratory's calibration sheet on the cell (paper Fig. 3c)."""
    rig_mod = pytest.importorskip("stereotriax.synthetic.rig")
    render_mod = pytest.importorskip("stereotriax.synthetic.render")
    rig = rig_mod.paper_rig(scale=scale, faces=("front",))
    sheet = rig_mod.calibration_sheet()
    lab = sheet.labels_for_face("front")
    tg = sheet.targets()
    known = {
        (int(r), int(c)): (float(x), float(y), float(z))
        for r, c, x, y, z in zip(
            lab.face_row.values,
            lab.face_col.values,
            tg.x.values,
            tg.y.values,
            tg.z.values,
            strict=True,
        )
    }
    for name, cam in rig.cameras.items():
        linear = render_mod.render(cam, sheet)
        img = np.clip(255 * np.clip(linear, 0, 1) ** (1 / 2.2), 0, 255).astype(np.float32)
        img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(1.5)
        ds = TargetGrid().detect(np.clip(img, 0, 255).astype(np.uint8))
        assert ds.sizes["target"] >= 150, name
        est, report = calibrate_from_targets(ds, known)
        assert report.rms <= 0.1, (name, report)
        assert np.linalg.norm(est.center - cam.center) <= 0.5, name
