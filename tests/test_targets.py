"""TargetGrid: detection kernel, colour references, numbering, markers (paper Figs. 2-4, 6).

Ground truth: dots drawn with OpenCV (anti-aliased ``fillPoly`` with sub-pixel
shift) at ``PinholeCamera.project`` (or ``RefractiveCell.project``) of dot outlines on
a cylinder of the paper's specimen radius; the reference is OpenCV's own adaptive
threshold; the real DICe dot plate photographs.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from numpy.testing import assert_allclose

from stereotriax.camera import PinholeCamera
from stereotriax.errors import DetectionError
from stereotriax.targets import (
    TargetGrid,
    adaptive_threshold,
    find_blobs,
    opencv_gaussian_sigma,
)
from stereotriax.vocabulary import TARGET_KINDS

R_SPEC = 37.5  # mm, the paper's specimen radius
DOT_D = 2.5  # mm
MEMBRANE = (0.12, 0.12, 0.12)
DOT = (0.92, 0.92, 0.92)
RED = (0.85, 0.12, 0.10)
GREEN = (0.10, 0.75, 0.20)


# --- synthetic images ------------------------------------------------------------------


def cylinder_grid(layout="square", *, pitch_c=4.9, pitch_v=7.5, n_rows=19, n_cols=25, y0=75.0):
    """Rows, cols, theta, Y of a grid on the Front face (theta = pi)."""
    i = np.arange(n_rows) - n_rows // 2
    j = np.arange(n_cols) - n_cols // 2
    rows, cols = (a.ravel() for a in np.meshgrid(i, j, indexing="ij"))
    shift = 0.5 * (rows % 2) if layout == "staggered" else 0.0
    theta = math.pi + (cols + shift) * pitch_c / R_SPEC
    return rows, cols, theta, y0 + rows * pitch_v


def pair(scale=1.0, *, angle=22.5, dist=262.0, f_px=3300.0, y0=75.0):
    """The paper's pair: 45 degrees apart, ~225 mm to the specimen, 17.7 MP."""
    size = (round(4864 * scale), round(3648 * scale))
    cams = []
    for s in (-1, 1):
        a = math.pi + math.radians(s * angle)
        eye = (dist * math.sin(a), y0, dist * math.cos(a))
        cams.append(
            PinholeCamera.look_at(eye=eye, target=(0, y0, 0), f_px=f_px * scale, size=size)
        )
    return cams


def draw_cylinder(
    camera,
    rows,
    cols,
    theta,
    Y,
    *,
    cell=None,
    hidden=None,
    spurious=0,
    rng=None,
    noise=2.0,
    colour=True,
    n_edge=96,
):
    """Render dots on the cylinder; returns image, rendered centroids, centres, visible."""
    w, h = camera.size
    img = np.empty((h, w, 3), np.uint8)
    img[:] = np.round(np.array(MEMBRANE) * 255).astype(np.uint8)
    phi = np.linspace(0, 2 * np.pi, n_edge, endpoint=False)
    r = DOT_D / 2
    th = theta[:, None] + (r / R_SPEC) * np.cos(phi)[None]
    yy = Y[:, None] + r * np.sin(phi)[None]
    edge = np.stack([R_SPEC * np.sin(th), yy, R_SPEC * np.cos(th)], -1)
    centre = np.stack([R_SPEC * np.sin(theta), Y, R_SPEC * np.cos(theta)], -1)
    normal = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], -1)
    view = camera.center[None] - centre
    cosv = (normal * view).sum(-1) / np.linalg.norm(view, axis=-1)
    if cell is None:
        uv_e, uv_c = camera.project(edge), camera.project(centre)
    else:
        uv_e, _ = cell.project(camera, edge)
        uv_c, _ = cell.project(camera, centre)
    vis = (cosv > 0.5) & np.isfinite(uv_e).all(axis=(1, 2)) & np.isfinite(uv_c).all(axis=1)
    m = 0.03 * w
    vis &= (uv_c[:, 0] > m) & (uv_c[:, 0] < w - m) & (uv_c[:, 1] > m) & (uv_c[:, 1] < h - m)
    if hidden is not None:
        vis &= ~hidden
    kind = np.where(
        (rows == 0) & (cols == 0), 3, np.where(rows == 0, 1, np.where(cols == 0, 2, 0))
    )
    cmap = {0: DOT, 1: RED, 2: GREEN, 3: GREEN}
    for k in np.flatnonzero(vis):
        c = tuple(round(255 * x) for x in cmap[int(kind[k])])
        cv2.fillPoly(img, [np.round(uv_e[k] * 16).astype(np.int32)], c, cv2.LINE_AA, 4)
    # the rendered blob's centroid (polygon centroid of the projected outline)
    x, y = uv_e[..., 0], uv_e[..., 1]
    x1, y1 = np.roll(x, -1, 1), np.roll(y, -1, 1)
    cr = x * y1 - x1 * y
    area = cr.sum(1) / 2
    cen = np.stack([((x + x1) * cr).sum(1), ((y + y1) * cr).sum(1)], 1) / (6 * area[:, None])
    placed = 0
    while placed < spurious:  # distinct blobs, clear of the dots (not merged with one)
        u, v = rng.uniform(0.05 * w, 0.95 * w), rng.uniform(0.05 * h, 0.95 * h)
        rad = rng.uniform(0.15, 0.6) * 40 * w / 4864
        if vis.any() and np.hypot(*(uv_c[vis] - (u, v)).T).min() < rad + 35 * w / 4864:
            continue
        placed += 1
        cv2.circle(img, (int(u * 16), int(v * 16)), int(rad * 16), (235,) * 3, -1, cv2.LINE_AA, 4)
    if noise:
        img = _add_noise(img, noise, rng)
    if not colour:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    return img, cen, uv_c, vis


def _add_noise(img, sigma, rng):
    """Gaussian read noise, float32 (a 17.7 MP RGB frame is 53 M samples)."""
    out = img.astype(np.float32)
    out += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(sigma)
    return np.clip(out, 0, 255, out=out).astype(np.uint8)


def plane_dots(shape=(1200, 1600), pitch=80.0, radius=14.0, *, dark=True, rng=None):
    """A flat square grid of dots with uneven illumination; returns image, centres."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w]
    base = 150 + 50 * np.sin(xx / w * 2.5) * np.cos(yy / h * 2.0)
    img = base.astype(np.uint8)
    us = np.arange(pitch, w - pitch / 2, pitch)
    vs = np.arange(pitch, h - pitch / 2, pitch)
    U, V = np.meshgrid(us, vs)
    jit = rng.uniform(-0.5, 0.5, (2, *U.shape))
    U, V = U + jit[0], V + jit[1]
    level = 30 if dark else 250
    for u, v in zip(U.ravel(), V.ravel(), strict=True):
        cv2.circle(
            img, (round(u * 256), round(v * 256)), round(radius * 256), level, -1, cv2.LINE_AA, 8
        )
    return _add_noise(img, 2.0, rng), np.stack([U.ravel(), V.ravel()], 1)


def match_truth(ds, rows, cols, vis):
    """Index into the truth arrays of each detected (row, col); -1 if not a true site."""
    table = {(int(r), int(c)): k for k, (r, c) in enumerate(zip(rows, cols, strict=True))}
    pairs = zip(ds.row.values, ds.col.values, strict=True)
    out = np.array([table.get((int(r), int(c)), -1) for r, c in pairs])
    return np.where((out >= 0) & vis[np.maximum(out, 0)], out, -1)


# --- the detection kernel --------------------------------------------------------------


def test_sigma_is_opencvs():
    for block in (51, 151, 251):  # (OpenCV tabulates kernels of <= 7 taps)
        k = cv2.getGaussianKernel(block, 0).ravel()
        x = np.arange(block) - block // 2
        g = np.exp(-0.5 * (x / opencv_gaussian_sigma(block)) ** 2)
        assert_allclose(k, g / g.sum(), rtol=0, atol=1e-6)


@pytest.mark.parametrize("dark", [True, False])
def test_fast_threshold_matches_opencv(rng, dark):
    img, _ = plane_dots(dark=dark, rng=rng)
    block, offset = 141, 15
    pol = "dark" if dark else "light"
    ref = adaptive_threshold(img, block, offset, polarity=pol, method="opencv")
    fast = adaptive_threshold(img, block, offset, polarity=pol)
    assert ref.dtype == np.uint8 and set(np.unique(ref)) <= {0, 255}
    diff = np.count_nonzero(ref != fast) / ref.size
    assert diff < 2e-4, diff
    # and the mask selects the dots
    assert 0.05 < np.count_nonzero(fast) / fast.size < 0.15


@pytest.mark.parametrize("dark", [True, False])
def test_find_blobs_same_blobs_as_opencv(rng, dark):
    img, centres = plane_dots(dark=dark, rng=rng)
    kw = {"dot_diameter": 28.0, "polarity": "dark" if dark else "light"}
    fast = find_blobs(img, **kw)
    ref = find_blobs(img, method="opencv", **kw)
    assert fast.sizes["target"] == ref.sizes["target"] == len(centres)
    pf = np.stack([fast.u, fast.v], 1)
    pr = np.stack([ref.u, ref.v], 1)
    d = np.hypot(pf[:, None, 0] - pr[None, :, 0], pf[:, None, 1] - pr[None, :, 1])
    assert_allclose(d.min(axis=1), 0, rtol=0, atol=0.05)
    # both find the drawn centres (binary centroid of a 28 px disk, noise sigma 2,
    # illumination gradient)
    dt = np.hypot(pf[:, None, 0] - centres[None, :, 0], pf[:, None, 1] - centres[None, :, 1])
    assert_allclose(dt.min(axis=1), 0, rtol=0, atol=0.2)
    assert fast["u"].attrs["units"] == "pixel" and fast["area"].attrs["units"] == "pixel2"


def test_auto_polarity_and_diameter(rng):
    for dark in (True, False):
        img, centres = plane_dots(dark=dark, rng=rng)
        ds = find_blobs(img)
        assert ds.attrs["polarity"] == ("dark" if dark else "light")
        assert ds.sizes["target"] == len(centres)
        assert 26 < ds.attrs["dot_diameter"] < 30
        assert_allclose(ds.circularity, 0.93, rtol=0, atol=0.08)


def test_noise_rejected_by_size_and_shape(rng):
    img, centres = plane_dots(rng=rng)
    for _ in range(30):  # specks, lines and blotches
        u, v = rng.uniform(50, 1550), rng.uniform(50, 1150)
        cv2.circle(img, (int(u), int(v)), int(rng.integers(1, 4)), 20, -1)
    for _ in range(5):
        u, v = rng.uniform(50, 1400), rng.uniform(50, 1000)
        cv2.line(img, (int(u), int(v)), (int(u + 120), int(v + 30)), 20, 3)
    cv2.circle(img, (800, 600), 70, 20, -1)
    ds = find_blobs(img, dot_diameter=28.0, polarity="dark")
    P = np.stack([ds.u, ds.v], 1)
    d = np.hypot(P[:, None, 0] - centres[None, :, 0], P[:, None, 1] - centres[None, :, 1])
    assert (d.min(axis=1) < 2.0).all()  # every blob kept is a dot (some touched by specks)
    assert ds.sizes["target"] >= len(centres) - 12  # (the blotch and lines cover a few)


# --- numbering on the cylinder -----------------------------------------------------------


def _check_numbering(ds, rows, cols, cen, vis, *, min_found=0.97, atol=0.3):
    idx = match_truth(ds, rows, cols, vis)
    P = np.stack([ds.u.values, ds.v.values], 1)
    # a label is right when the blob sits on that dot's rendered centroid
    ok = idx >= 0
    err = np.full(len(idx), np.inf)
    err[ok] = np.hypot(*(P[ok] - cen[idx[ok]]).T)
    assert ok.all(), f"{(~ok).sum()} labels are not dots of the grid"
    assert_allclose(err, 0, rtol=0, atol=atol)
    assert len(idx) >= min_found * vis.sum(), (len(idx), vis.sum())
    return idx


@pytest.mark.parametrize("layout", ["square", "staggered"])
@pytest.mark.parametrize("scale", [pytest.param(1.0, marks=pytest.mark.slow), 0.5])
def test_numbering_cylinder_in_air(rng, layout, scale):
    rows, cols, theta, Y = cylinder_grid(layout)
    hidden = rng.random(rows.size) < 0.03
    hidden[(rows == 0) & (abs(cols) <= 1)] = False  # keep the origin and its row
    hidden[(cols == 0) & (abs(rows) <= 1)] = False
    labels = []
    for cam in pair(scale):
        img, cen, _, vis = draw_cylinder(
            cam, rows, cols, theta, Y, hidden=hidden, spurious=20, rng=rng
        )
        ds = TargetGrid(layout=layout).detect(img)
        idx = _check_numbering(ds, rows, cols, cen, vis)
        kinds = ds.kind.values
        assert kinds[(ds.row == 0) & (ds.col == 0)][0] == TARGET_KINDS.origin
        assert (
            kinds[(ds.row.values == 0) & (ds.col.values != 0)] == TARGET_KINDS.row_reference
        ).all()
        assert (
            kinds[(ds.col.values == 0) & (ds.row.values != 0)] == TARGET_KINDS.column_reference
        ).all()
        assert (kinds[(ds.row.values != 0) & (ds.col.values != 0)] == TARGET_KINDS.plain).all()
        labels.append({(int(rows[k]), int(cols[k])) for k in idx})
    # the stereo match: both cameras number the dots they share identically
    assert len(labels[0] & labels[1]) > 100


def test_weighted_centroid_closer(rng):
    rows, cols, theta, Y = cylinder_grid()
    cam = pair(0.5)[0]
    img, cen, _, vis = draw_cylinder(cam, rows, cols, theta, Y, rng=rng)
    rms = {}
    for kind in ("binary", "weighted"):
        ds = TargetGrid(centroid=kind).detect(img)
        idx = _check_numbering(ds, rows, cols, cen, vis, atol=0.5)  # right labels
        err = np.stack([ds.u.values, ds.v.values], 1) - cen[idx]
        rms[kind] = float(np.sqrt(np.mean(np.sum(err**2, axis=1))))
    # both run on the same image and are scored on the rendered centroids: the
    # intensity-weighted centroid is closer than the binary one, by a clear margin
    assert rms["weighted"] < 0.2
    assert rms["weighted"] < 0.75 * rms["binary"], rms


@pytest.mark.parametrize("layout", ["square", "staggered"])
def test_numbering_through_cell(rng, layout):
    refraction = pytest.importorskip("stereotriax.refraction")
    cell = refraction.RefractiveCell()
    rows, cols, theta, Y = cylinder_grid(layout)
    hidden = rng.random(rows.size) < 0.03
    hidden[(abs(rows) <= 1) & (abs(cols) <= 1)] = False
    for cam in pair(0.5):
        img, cen, _, vis = draw_cylinder(
            cam, rows, cols, theta, Y, cell=cell, hidden=hidden, spurious=20, rng=rng
        )
        assert vis.sum() > 150
        ds = TargetGrid(layout=layout).detect(img)
        _check_numbering(ds, rows, cols, cen, vis)


def test_numbering_crosses_hidden_strip(rng):
    rows, cols, theta, Y = cylinder_grid()
    hidden = np.isin(cols, [-4, -3]) | ((cols == 1) & (rows > 2))  # a strip and a tube
    cam = pair(0.5)[0]
    img, cen, _, vis = draw_cylinder(cam, rows, cols, theta, Y, hidden=hidden, rng=rng)
    ds = TargetGrid().detect(img)
    _check_numbering(ds, rows, cols, cen, vis)
    assert (ds.col.values < -4).sum() > 40  # the far side of the strip is numbered


def test_colour_cast_and_white_balance(rng):
    rows, cols, theta, Y = cylinder_grid()
    cam = pair(0.5)[1]
    img, cen, _, vis = draw_cylinder(cam, rows, cols, theta, Y, rng=rng)
    cast = np.clip((img / 255.0) ** 0.8 * np.array([1.25, 1.0, 0.7]) * 255, 0, 255)
    ds = TargetGrid().detect(cast.astype(np.uint8))
    _check_numbering(ds, rows, cols, cen, vis)
    assert (ds.kind.values == TARGET_KINDS.row_reference).sum() >= 10
    assert (ds.kind.values == TARGET_KINDS.column_reference).sum() >= 10


def test_greyscale_needs_a_seed(rng):
    rows, cols, theta, Y = cylinder_grid()
    cam = pair(0.5)[0]
    img, cen, uv_c, vis = draw_cylinder(cam, rows, cols, theta, Y, rng=rng, colour=False)
    with pytest.raises(DetectionError, match="origin="):
        TargetGrid().detect(img)
    o = uv_c[(rows == 0) & (cols == 0)][0] + 3.0
    ds = TargetGrid().detect(img, origin=tuple(o))
    _check_numbering(ds, rows, cols, cen, vis)
    # a seed with directions: col to the left, row downward -> labels mirrored
    ds2 = TargetGrid().detect(img, origin=tuple(o), directions=((-1, 0), (0, 1)))
    m = {(r, c): u for r, c, u in zip(ds.row.values, ds.col.values, ds.u.values, strict=False)}
    for r, c, u in zip(ds2.row.values[:50], ds2.col.values[:50], ds2.u.values[:50], strict=False):
        assert m[(-r, -c)] == u


def test_empty_image_warns():
    img = np.full((400, 500), 128, np.uint8)
    with pytest.warns(UserWarning, match="no dot"):
        ds = TargetGrid(dot_diameter=20.0).detect(img, origin=(10, 10))
    assert ds.sizes["target"] == 0
    for name in ("u", "v", "area", "circularity", "kind", "status"):
        assert name in ds
    assert ds["u"].attrs["units"] == "pixel"


def test_errors():
    with pytest.raises(ValueError, match="layout"):
        TargetGrid(layout="hex")
    with pytest.raises(ValueError, match="polarity"):
        TargetGrid(polarity="bright")
    with pytest.raises(TypeError, match="dtype"):
        TargetGrid().detect(np.zeros((50, 50), dtype=complex), origin=(1, 1))
    with pytest.raises(ValueError, match="shape"):
        TargetGrid().detect(np.zeros((50, 50, 2), np.uint8), origin=(1, 1))
    with pytest.raises(ValueError, match="red"):
        TargetGrid(row_colour="crimson")
    with pytest.raises(ValueError, match="block"):
        adaptive_threshold(np.zeros((50, 50), np.uint8), 10)
    with pytest.raises(ValueError, match="NaN"):
        find_blobs(np.full((50, 50), np.nan))


def test_dataset_contract(rng):
    rows, cols, theta, Y = cylinder_grid()
    img, *_ = draw_cylinder(pair(0.5)[0], rows, cols, theta, Y, spurious=5, rng=rng)
    ds = TargetGrid().detect(img, keep_unlabelled=True)
    assert ds["row"].dtype == np.int64 and ds["kind"].dtype == np.int8
    assert ds["kind"].attrs["flag_meanings"].split()[:4] == [
        "plain",
        "row_reference",
        "column_reference",
        "origin",
    ]
    assert ds["circularity"].attrs["units"] == "1"
    assert (ds.target.values == np.arange(ds.sizes["target"])).all()
    lab = ds.status.values == 0
    assert lab.sum() > 250
    pairs = zip(ds.row.values[lab], ds.col.values[lab], strict=True)
    assert len(set(pairs)) == lab.sum()


# --- the real DICe dot plate ---------------------------------------------------------------

DICE_MARKERS = ((0, 0), (5, 0), (0, 3))  # stereo_marker_dots_input.xml: 6 and 4 dots incl.


@pytest.mark.realdata
@pytest.mark.slow
def test_dice_plate_numbering(shared_data):
    folder = shared_data / "dice-dot-plate"
    grid = TargetGrid(markers=DICE_MARKERS)
    for i in range(1, 14):
        views = []
        for s in (0, 1):
            img = cv2.imread(str(folder / f"CalB-sys2-{i:04d}_{s}.jpeg"), cv2.IMREAD_GRAYSCALE)
            ds = grid.detect(img)
            used = (ds.col >= -2) & (ds.col <= 7) & (ds.row >= -2) & (ds.row <= 5)
            ds = ds.where(used, drop=True)
            kinds = ds.kind.values.astype(int)
            assert kinds[(ds.row.values == 0) & (ds.col.values == 0)] == TARGET_KINDS.origin
            marks = {
                (int(c), int(r))
                for c, r, k in zip(ds.col.values, ds.row.values, kinds, strict=False)
                if k in (TARGET_KINDS.origin, TARGET_KINDS.marker)
            }
            assert marks == set(DICE_MARKERS)
            # the labels form a lattice: the plate is planar, so a homography from
            # (col, row) to pixels fits every labelled dot to a pixel
            src = np.stack([ds.col.values, -ds.row.values], 1).astype(np.float64)
            dst = np.stack([ds.u.values, ds.v.values], 1)
            H, _ = cv2.findHomography(src, dst, 0)
            pred = cv2.perspectiveTransform(src[:, None], H)[:, 0]
            assert np.hypot(*(pred - dst).T).max() < 3.0  # distortion; a slip is ~200 px
            assert ds.sizes["target"] >= 72  # 80 used dots; column -2 leaves view 1
            views.append(ds)
        # left and right: the same physical dots get the same labels, so the
        # plate-to-plate homography between the views maps label to label
        a, b = views
        la = {
            (int(r), int(c)): (u, v)
            for r, c, u, v in zip(a.row.values, a.col.values, a.u.values, a.v.values, strict=False)
        }
        lb = {
            (int(r), int(c)): (u, v)
            for r, c, u, v in zip(b.row.values, b.col.values, b.u.values, b.v.values, strict=False)
        }
        common = sorted(set(la) & set(lb))
        assert len(common) >= 72
        pa = np.array([la[k] for k in common])
        pb = np.array([lb[k] for k in common])
        H, _ = cv2.findHomography(pa, pb, 0)
        pred = cv2.perspectiveTransform(pa[:, None], H)[:, 0]
        assert np.hypot(*(pred - pb).T).max() < 3.0  # lens distortion; a slip is ~200 px


# --- the synthetic laboratory (ray-traced rendering through the cell) ---------------------


def _to_uint8(linear):
    """Linear RGB in [0, 1] -> display uint8 (gamma 1/2.2)."""
    return np.clip(np.rint(255 * np.clip(linear, 0, 1) ** (1 / 2.2)), 0, 255).astype(np.uint8)


def _spacing(k, dr, dc, where, fr, fc, u, v, nn):
    """Pixel distance from dot k to the dot (dr, dc) sites away, per site."""
    out = []
    for sgn in (1, -1):
        j = where.get((int(fr[k]) + sgn * dr, int(fc[k]) + sgn * dc))
        if j is not None:
            out.append(np.hypot(u[j] - u[k], v[j] - v[k]) / max(dr, dc))
    return min(out) if out else nn[k]


def _rendered_case(scale, layout, in_cell, rng):
    synthetic = pytest.importorskip("stereotriax.synthetic")
    rig_mod = pytest.importorskip("stereotriax.synthetic.rig")
    render_mod = pytest.importorskip("stereotriax.synthetic.render")
    stages = pytest.importorskip("stereotriax.synthetic.stages")
    from scipy.spatial import cKDTree

    rig = rig_mod.paper_rig(scale=scale, faces=("front",), cell=in_cell)
    if layout == "staggered":  # the paper's: eight filter-paper strips and the tube
        sp = synthetic.Specimen.paper()
    else:
        sp = synthetic.Specimen(grid="square", strip_angles=(math.pi - math.pi / 8,))
    pts = stages.ground_truth(
        sp, synthetic.Identity(), times=[0.0], faces=("front",), half_angle=math.radians(88)
    )
    truth = render_mod.image_truth(rig, pts, specimen=sp, centroids=True)
    fr = truth["face_row"].values[0]
    fc = truth["face_col"].values[0]
    xyz = np.stack([pts[k].values[0, 0] for k in ("x", "y", "z")], axis=-1)
    normal = xyz * np.array([1.0, 0.0, 1.0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    labels = []
    for c, name in enumerate(truth["camera"].values):
        cam = rig.cameras[name]
        img = _to_uint8(render_mod.render(cam, sp, cell=rig.cell))
        u, v = truth["u"].values[0, c], truth["v"].values[0, c]
        uc, vc = truth["u_centroid"].values[0, c], truth["v_centroid"].values[0, c]
        seen = np.isfinite(u) & np.isfinite(uc)
        # obliquity at the dot, on the ray's last leg (in the water)
        if rig.cell is None:
            d = xyz - cam.center
        else:
            _, d, _ = rig.cell.trace_pixels(cam, np.stack([np.nan_to_num(u), np.nan_to_num(v)], 1))
        cos = -(d * normal).sum(1) / np.linalg.norm(d, axis=1)
        P = np.stack([u, v], 1)
        nn = np.full(u.size, np.nan)
        nn[seen] = cKDTree(P[seen]).query(P[seen], k=2)[0][:, 1]
        # 3 % of the dots hidden (painted over with the membrane around them, an
        # ellipse of 0.45 of the local row and column spacings)
        hide = seen & (rng.random(u.size) < 0.03) & ~((abs(fr) <= 1) & (abs(fc) <= 1))
        where = {
            (int(a), int(b)): k for k, (a, b) in enumerate(zip(fr, fc, strict=True)) if seen[k]
        }

        for k in np.flatnonzero(hide):
            # dot radius: 0.26 of the column spacing, 0.17 of the row spacing
            a = 0.45 * _spacing(k, 0, 1, where, fr, fc, u, v, nn)
            b = 0.35 * _spacing(k, 2, 0, where, fr, fc, u, v, nn)
            x0, y0, rr = int(u[k]), int(v[k]), int(max(a, b)) + 2
            patch = img[y0 - rr : y0 + rr, x0 - rr : x0 + rr].reshape(-1, 3)
            dark = patch[patch.sum(1) <= np.percentile(patch.sum(1), 30)]
            memb = tuple(int(x) for x in np.median(dark, axis=0))
            cv2.ellipse(
                img,
                (int(u[k] * 16), int(v[k] * 16)),
                (int(a * 16), int(b * 16)),
                0,
                0,
                360,
                memb,
                -1,
                cv2.LINE_AA,
                4,
            )
        # 20 spurious light blobs, clear of the dots
        h, w = img.shape[:2]
        pitch = float(np.nanmedian(nn))
        placed = 0
        while placed < 20:
            x, y = rng.uniform(0.05 * w, 0.95 * w), rng.uniform(0.05 * h, 0.95 * h)
            rad = rng.uniform(0.1, 0.3) * pitch
            if np.nanmin(np.hypot(u - x, v - y)) < rad + 0.5 * pitch:
                continue
            cv2.circle(
                img, (int(x * 16), int(y * 16)), int(rad * 16), (230,) * 3, -1, cv2.LINE_AA, 4
            )
            placed += 1
        img = _add_noise(img, 1.5, rng)
        ds = TargetGrid(layout=layout).detect(img)
        table = {
            (int(a), int(b)): k for k, (a, b) in enumerate(zip(fr, fc, strict=True)) if seen[k]
        }
        idx = np.array(
            [
                table.get((int(r), int(q)), -1)
                for r, q in zip(ds.row.values, ds.col.values, strict=True)
            ]
        )
        assert (idx >= 0).all(), f"{name}: {(idx < 0).sum()} labels are not dots of the face"
        assert not hide[idx].any()
        err = np.hypot(ds.u.values - uc[idx], ds.v.values - vc[idx])
        assert_allclose(err, 0, rtol=0, atol=0.3)  # the paper's PTV level
        expected = seen & ~hide & (cos > 0.5)
        found = np.isin(np.flatnonzero(expected), idx)
        miss = np.flatnonzero(expected)[~found]
        assert found.mean() >= 0.97, [
            (int(fr[k]), int(fc[k]), round(float(cos[k]), 2)) for k in miss
        ]
        labels.append({(int(fr[k]), int(fc[k])) for k in idx})
    assert len(labels[0] & labels[1]) >= 100  # both cameras: one numbering


@pytest.mark.slow
@pytest.mark.parametrize(
    ("scale", "layout", "in_cell"),
    [
        (0.5, "square", True),
        (0.5, "staggered", True),
        (0.5, "staggered", False),
        (1.0, "staggered", True),
        (1.0, "square", False),
    ],
)
def test_rendered_laboratory(rng, scale, layout, in_cell):
    _rendered_case(scale, layout, in_cell, rng)
