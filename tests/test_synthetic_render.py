"""Rendering through the cell, camera noise and the rendered series' ground truth.

The reference for every dot position is computed independently of the renderer:
the dot's outline (a circle on the unrolled membrane) is deformed, projected point
by point (``camera.project`` in air, ``RefractiveCell.project`` through the cell)
and the polygon's exact box-filtered centroid is computed by clipping it against
pixel strips (or its area centroid, at full resolution where pixelisation is
negligible).
"""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from stereotriax import io
from stereotriax.synthetic import Barrelling, HomogeneousStrain, RigidMotion, Specimen
from stereotriax.synthetic.noise import CameraNoise, jpeg_round_trip
from stereotriax.synthetic.render import (
    RenderOptions,
    calibration_truth,
    render,
    render_calibration,
    render_series,
    surface_hits,
)
from stereotriax.synthetic.rig import calibration_sheet, paper_rig

#: the stated bound: rendered intensity centroid vs exact image centroid, pixels
BOUND = 0.005

# --- independent references ----------------------------------------------------------


def _outline(camera, cell, radius, dot_diameter, theta0, Y0, deformation=None, n=3000):
    """Projected outline (n, 2) of a dot of the unrolled membrane."""
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = dot_diameter / 2
    th = theta0 + r * np.cos(phi) / radius
    Y = Y0 + r * np.sin(phi)
    xyz = np.stack([radius * np.sin(th), Y, radius * np.cos(th)], -1)
    if deformation is not None:
        xyz = deformation(xyz, 0.0)
    if cell is None:
        return camera.project(xyz)
    uv, status = cell.project(camera, xyz)
    assert (status == 0).all()
    return uv


def _area_left_of(x, y, a):
    """Area of the closed polygon (x, y) clipped to x <= a (Sutherland-Hodgman)."""
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    in0, in1 = x <= a, x1 <= a
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (a - x) / (x1 - x)
    cross = in0 != in1
    px = np.stack([np.where(in0, x, np.nan), np.where(cross, a, np.nan)], -1).ravel()
    py = np.stack([np.where(in0, y, np.nan), np.where(cross, y + t * (y1 - y), np.nan)], -1)
    py = py.ravel()
    keep = ~np.isnan(px)
    px, py = px[keep], py[keep]
    if px.size < 3:
        return 0.0
    return 0.5 * np.sum(px * np.roll(py, -1) - np.roll(px, -1) * py)


def _area_centroid(uv):
    x, y = uv[:, 0], uv[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cr = x * y1 - x1 * y
    A = cr.sum() / 2
    return np.array([((x + x1) * cr).sum() / (6 * A), ((y + y1) * cr).sum() / (6 * A)])


def _box_centroid(uv):
    """Exact intensity centroid of the polygon imaged by square box-filter pixels.

    ``sum_p p * area(shape & pixel_p) / area``: along u it only needs the areas in
    the vertical pixel strips ``k - 1/2 <= u < k + 1/2`` (likewise along v).
    """
    x, y = uv[:, 0], uv[:, 1]
    A = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    out = []
    for a, b, sign in ((x, y, 1.0), (y, x, -1.0)):  # swapping axes flips orientation
        ks = np.arange(np.floor(a.min()) - 1, np.ceil(a.max()) + 2)
        left = np.array([_area_left_of(a, b, k + 0.5) for k in ks]) * sign * np.sign(A)
        strips = np.diff(np.concatenate([[0.0], left]))
        out.append(np.sum(ks * strips) / abs(A))
    return np.array(out)


def _rendered_centroid(img, uv, membrane, dot, margin=2):
    """Intensity centroid of a dot: grey level above the membrane, in a box."""
    u0 = int(np.floor(uv[:, 0].min())) - margin
    u1 = int(np.ceil(uv[:, 0].max())) + margin + 1
    v0 = int(np.floor(uv[:, 1].min())) - margin
    v1 = int(np.ceil(uv[:, 1].max())) + margin + 1
    w = (img[v0:v1, u0:u1].astype(np.float64).mean(-1) - membrane) / (dot - membrane)
    V, U = np.mgrid[v0:v1, u0:u1]
    return np.array([(w * U).sum() / w.sum(), (w * V).sum() / w.sum()])


def _sparse_specimen(**kw):
    # well separated dots so that a dot's box never contains a neighbour
    return Specimen(n_columns=24, vertical_pitch=10.0, **kw)


def _dots_in_view(sp, camera_theta, max_angle_deg):
    tg = sp.targets()
    ang = np.abs((tg.theta0.values - camera_theta + np.pi) % (2 * np.pi) - np.pi)
    keep = (np.degrees(ang) < max_angle_deg) & (tg.kind.values == 0)
    return tg.theta0.values[keep], tg.Y0.values[keep]


def _camera_theta(name):
    face, side = name.split("_")
    from stereotriax.synthetic import FACE_THETA

    return FACE_THETA[face] + (1 if side == "right" else -1) * math.pi / 8


# --- rendering error -------------------------------------------------------------------


@pytest.mark.parametrize("cell", [True, False], ids=["cell", "air"])
def test_dot_centroids_match_exact_image_centroid(cell):
    rig = paper_rig(scale=0.125, faces=("front",), cell=cell)
    name = "front_left"
    cam = rig.cameras[name]
    sp = _sparse_specimen()
    img = render(cam, sp, cell=rig.cell)
    assert img.shape == (608, 456, 3) and img.dtype == np.float32
    th, Y = _dots_in_view(sp, _camera_theta(name), 60)
    assert th.size > 40
    m, d = np.mean(sp.membrane_colour), np.mean(sp.dot_colour)
    err, ecc = [], []
    for t0, y0 in zip(th, Y, strict=True):
        uv = _outline(cam, rig.cell, sp.radius, sp.dot_diameter, t0, y0)
        got = _rendered_centroid(img, uv, m, d)
        err.append(got - _box_centroid(uv))
        xyz = [sp.radius * np.sin(t0), y0, sp.radius * np.cos(t0)]
        centre = cam.project(xyz) if rig.cell is None else rig.cell.project(cam, xyz)[0]
        ecc.append(_area_centroid(uv) - centre)
    assert np.abs(err).max() < BOUND
    # the projected centre is not the image centroid (eccentricity): a test that
    # compared against it would fail, so the reference above matters
    assert np.abs(ecc).max() > 2 * BOUND


def test_dot_centroids_full_resolution_through_cell():
    rig = paper_rig(faces=("front",))
    name = "front_right"
    cam = rig.cameras[name]
    sp = Specimen()
    m, d = np.mean(sp.membrane_colour), np.mean(sp.dot_colour)
    th, Y = _dots_in_view(sp, _camera_theta(name), 55)
    pick = np.linspace(0, th.size - 1, 5).astype(int)
    errs, eccs = [], []
    for k in pick:
        uv = _outline(cam, rig.cell, sp.radius, sp.dot_diameter, th[k], Y[k])
        lo = np.floor(uv.min(0)).astype(int) - 4
        hi = np.ceil(uv.max(0)).astype(int) + 5
        crop = render(cam, sp, cell=rig.cell, window=(lo[0], lo[1], hi[0], hi[1]))
        assert 40 < hi[0] - lo[0] < 120  # dots of about 50 px
        full = np.zeros((hi[1], hi[0], 3), np.float32)
        full[lo[1] :, lo[0] :] = crop
        got = _rendered_centroid(full, uv, m, d)
        errs.append(got - _area_centroid(uv))
        xyz = [sp.radius * np.sin(th[k]), Y[k], sp.radius * np.cos(th[k])]
        eccs.append(_area_centroid(uv) - rig.cell.project(cam, xyz)[0])
    assert np.abs(errs).max() < BOUND
    assert np.abs(eccs).max() > 10 * BOUND


def test_deformed_specimen_dots_where_geometry_says():
    rig = paper_rig(scale=0.125, faces=("front",))
    name = "front_left"
    cam = rig.cameras[name]
    sp = _sparse_specimen()
    deform = Barrelling(eps_a=0.10).then(
        RigidMotion(translation=(0.8, -1.0, 0.5), rotation=(0.0, 0.03, 0.01), centre=(0, 75, 0))
    )
    img = render(cam, sp, deform, cell=rig.cell)
    m, d = np.mean(sp.membrane_colour), np.mean(sp.dot_colour)
    th, Y = _dots_in_view(sp, _camera_theta(name), 55)
    err = []
    for t0, y0 in zip(th, Y, strict=True):
        uv = _outline(cam, rig.cell, sp.radius, sp.dot_diameter, t0, y0, deformation=deform)
        err.append(_rendered_centroid(img, uv, m, d) - _box_centroid(uv))
    assert np.abs(err).max() < BOUND


def test_interpolated_pixels_match_exact_tracing():
    rig = paper_rig(scale=0.125, faces=("front",))
    cam = rig.cameras["front_left"]
    sp = Specimen()
    smooth = HomogeneousStrain(eps_a=0.05).then(
        RigidMotion(translation=(1.0, 0.0, -0.5), rotation=(0.02, 0.0, 0.01), centre=(0, 75, 0))
    )
    barrel = Barrelling(eps_a=0.05)  # its radius profile has a kink at the platens
    for deform in (smooth, barrel):
        win = (0, 0, 456, 608)
        if deform is barrel:  # compare between the first and last rows of dots
            v = rig.cell.project(cam, deform([[0.0, 5.0, -37.5], [0.0, 145.0, -37.5]]))[0]
            win = (0, int(v[1, 1]), 456, int(v[0, 1]))
        fast = render(cam, sp, deform, cell=rig.cell, window=win)
        exact = render(
            cam, sp, deform, cell=rig.cell, window=win, options=RenderOptions(exact=True)
        )
        # same image up to the Catmull-Rom interpolation error: < 0.5 % of the
        # contrast on an edge, i.e. an edge displaced by < 0.005 px
        assert np.abs(fast - exact).max() < 2e-3


def test_surface_hits_against_analytic_intersection():
    # in air and undeformed, a ray meets the cylinder where |o + s d|_xz = R
    rig = paper_rig(scale=0.125, faces=("front",), cell=False)
    cam = rig.cameras["front_left"]
    sp = Specimen()
    uv = np.array([[228.0, 300.0], [200.0, 150.0], [260.0, 420.0], [10.0, 10.0]])
    th, Y, hit = surface_hits(cam, sp, uv)
    o, d = cam.rays(uv)
    a = d[:, 0] ** 2 + d[:, 2] ** 2
    b = o[:, 0] * d[:, 0] + o[:, 2] * d[:, 2]
    c = o[:, 0] ** 2 + o[:, 2] ** 2 - sp.radius**2
    disc = b * b - a * c
    assert_array_equal(hit, disc > 0)
    s = (-b[hit] - np.sqrt(disc[hit])) / a[hit]
    p = o[hit] + s[:, None] * d[hit]
    assert_allclose(th[hit], np.arctan2(p[:, 0], p[:, 2]), rtol=0, atol=1e-9)
    assert_allclose(Y[hit], p[:, 1], rtol=0, atol=1e-7)


def test_surface_hits_invert_cell_projection():
    rig = paper_rig(scale=0.25, faces=("rear",))
    cam = rig.cameras["rear_right"]
    sp = Specimen()
    deform = Barrelling(eps_a=0.12, end_ratio=0.2)
    th0 = np.array([0.1, -0.3, 0.6, 0.0])
    Y0 = np.array([20.0, 75.0, 130.0, 140.0])
    ref = np.stack([sp.radius * np.sin(th0), Y0, sp.radius * np.cos(th0)], -1)
    uv, status = rig.cell.project(cam, deform(ref))
    assert (status == 0).all()
    th, Y, hit = surface_hits(cam, sp, uv, deform, cell=rig.cell)
    assert hit.all()
    assert_allclose(th, th0, rtol=0, atol=1e-7)
    assert_allclose(Y, Y0, rtol=0, atol=1e-5)


def test_colours_reference_row_and_column_visible():
    rig = paper_rig(scale=0.125, faces=("front",))
    sp = Specimen()
    img = render(rig.cameras["front_left"], sp, cell=rig.cell)
    red = (img[..., 0] > 0.6) & (img[..., 1] < 0.3)
    green = (img[..., 1] > 0.6) & (img[..., 0] < 0.3)
    white = img.min(-1) > 0.8
    assert red.sum() > 100 and green.sum() > 100 and white.sum() > 1000
    # the red row is horizontal, the green column vertical
    rv, _ = np.nonzero(red)
    _, gu = np.nonzero(green)
    assert np.ptp(rv) < 40 < np.ptp(np.nonzero(green)[0])
    # most green pixels in one column (the Front one; the Left face's shows at the limb)
    assert np.mean(np.abs(gu - np.median(gu)) < 6) > 0.7


def test_render_rejects_bad_input():
    rig = paper_rig(scale=0.125, faces=("front",))
    cam = rig.cameras["front_left"]
    with pytest.raises(ValueError, match="window"):
        render(cam, Specimen(), window=(0, 0, 10_000, 10))
    with pytest.raises(ValueError, match="supersample"):
        RenderOptions(supersample=0)


# --- the laboratory's departures: lenses and the re-seated cell -----------------------


def test_distorted_render_agrees_with_opencv_projection():
    """The renderer traces pixels through the lens (camera.rays undistorts); OpenCV's
    projectPoints distorts forward: the dots land where OpenCV puts them."""
    import cv2

    from stereotriax.synthetic import Laboratory

    rig = paper_rig(scale=0.125, faces=("front",), cell=False)
    name = "front_left"
    cam = Laboratory.typical().camera(name, rig.cameras[name])
    assert cam.dist is not None and cam.dist[0] < 0
    K, dist, rvec, tvec = cam.to_opencv()
    sp = _sparse_specimen()
    img = render(cam, sp)
    th, Y = _dots_in_view(sp, _camera_theta(name), 55)
    m, d = np.mean(sp.membrane_colour), np.mean(sp.dot_colour)
    phi = np.linspace(0, 2 * np.pi, 3000, endpoint=False)
    r = sp.dot_diameter / 2
    err, err_pinhole = [], []
    for t0, y0 in zip(th, Y, strict=True):
        # the dot's outline (as _outline draws it) through OpenCV's camera model
        tt, yy = t0 + r * np.cos(phi) / sp.radius, y0 + r * np.sin(phi)
        pts = np.stack([sp.radius * np.sin(tt), yy, sp.radius * np.cos(tt)], -1)
        uv = cv2.projectPoints(pts, rvec, tvec, K, dist)[0].reshape(-1, 2)
        got = _rendered_centroid(img, uv, m, d)
        err.append(got - _box_centroid(uv))
        pinhole = _outline(rig.cameras[name], None, sp.radius, sp.dot_diameter, t0, y0)
        err_pinhole.append(got - _box_centroid(pinhole))
        assert_allclose(cam.project(pts[:50]), uv[:50], rtol=0, atol=1e-6)
    assert len(err) > 40
    assert np.abs(err).max() < BOUND
    # without the lens's distortion the reference would be far off
    assert np.abs(err_pinhole).max() > 40 * BOUND


def test_reseated_cell_moves_the_dots_as_its_projection_predicts():
    """Dots rendered through the re-seated, tilted cell of a laboratory sit where the
    forward projection (Newton, checked against Fermat's principle in
    test_refraction) through that cell puts them, not where the nominal cell would."""
    from stereotriax.synthetic import Laboratory

    lab = Laboratory(cell_offset=(1.0, -1.0), cell_tilt=(0.3, 0.2))
    rig = paper_rig(scale=0.125, faces=("front",))
    cell = lab.test_cell(rig.cell)
    assert cell.axis_point == (1.0, 0.0, -1.0)
    name = "front_right"
    cam = rig.cameras[name]
    sp = _sparse_specimen()
    img = render(cam, sp, cell=cell)
    th, Y = _dots_in_view(sp, _camera_theta(name), 55)
    m, d = np.mean(sp.membrane_colour), np.mean(sp.dot_colour)
    err, moved = [], []
    for t0, y0 in zip(th, Y, strict=True):
        uv = _outline(cam, cell, sp.radius, sp.dot_diameter, t0, y0)
        err.append(_rendered_centroid(img, uv, m, d) - _box_centroid(uv))
        nominal = _outline(cam, rig.cell, sp.radius, sp.dot_diameter, t0, y0, n=64)
        moved.append(np.linalg.norm(uv.mean(0) - nominal.mean(0)))
    assert np.abs(err).max() < BOUND
    assert min(moved) > 0.1 and max(moved) > 0.3  # pixels at 1/8 scale


# --- calibration sheet -------------------------------------------------------------------


def test_calibration_photos_refuse_a_camera_not_in_the_rig():
    rig = paper_rig(scale=0.125, faces=("left",))
    with pytest.raises(ValueError, match=r"'left_lft' is not in the rig.*left_left"):
        render_calibration(
            rig, calibration_sheet(rig.cell), rng=np.random.default_rng(0), cameras=["left_lft"]
        )


def test_calibration_sheet_targets_land_at_camera_projection():
    rig = paper_rig(scale=0.125, faces=("left",))
    sheet = calibration_sheet(rig.cell)
    res = render_calibration(rig, sheet, rng=np.random.default_rng(0))
    truth = res.truth
    assert_allclose(np.hypot(truth.x, truth.z), rig.cell.outer_radius, rtol=0, atol=1e-9)
    name = "left_right"
    cam = rig.cameras[name]
    img = res.frames[name][0]
    u = truth.u.sel(camera=name).values
    seen = np.flatnonzero(np.isfinite(u) & (truth.kind.values == 0))
    assert seen.size > 100
    m, d = 255 * np.mean(sheet.membrane_colour), 255 * np.mean(sheet.dot_colour)
    xyz = np.stack([truth[k].values for k in "xyz"], -1)
    th0 = np.arctan2(xyz[:, 0], xyz[:, 2])
    cam_theta = _camera_theta(name)
    off = []
    for k in seen[::4]:
        ang = abs((th0[k] - cam_theta + np.pi) % (2 * np.pi) - np.pi)
        if np.degrees(ang) > 50:
            continue
        uv = _outline(cam, None, sheet.radius, sheet.dot_diameter, th0[k], xyz[k, 1])
        if uv.min() < 4 or (uv.max(0) > np.array(cam.size) - 5).any():
            continue  # cut by the image border
        got = _rendered_centroid(img, uv, m, d)
        # 8-bit quantisation of a noise-free frame: within 0.01 px of the exact
        # box-filtered centroid, and within the eccentricity of camera.project(xyz)
        assert_allclose(got, _box_centroid(uv), rtol=0, atol=0.01)
        off.append(got - [truth.u.sel(camera=name).values[k], truth.v.sel(camera=name).values[k]])
    assert len(off) > 20
    assert np.abs(off).max() < 0.1


def test_calibration_truth_uses_air_projection():
    rig = paper_rig(scale=0.125, faces=("front",))
    sheet = calibration_sheet(rig.cell)
    tr = calibration_truth(rig, sheet)
    cam = rig.cameras["front_right"]
    xyz = np.stack([tr[k].values for k in "xyz"], -1)
    u = tr.u.sel(camera="front_right").values
    ok = np.isfinite(u)
    assert_allclose(u[ok], cam.project(xyz[ok])[:, 0], rtol=0, atol=1e-9)


# --- series, noise and files -------------------------------------------------------------


def _tiny_rig():
    return paper_rig(scale=1 / 16, faces=("front",))


def test_series_same_seed_same_frames_different_seed_differs():
    rig = _tiny_rig()
    sp = Specimen()
    noise = CameraNoise.paper()
    deform = Barrelling(eps_a=lambda t: 1e-4 * t)
    kw = {"noise": noise, "cameras": ["front_left"]}
    a = render_series(rig, sp, deform, [0.0, 60.0], rng=np.random.default_rng(5), **kw)
    b = render_series(rig, sp, deform, [0.0, 60.0], rng=np.random.default_rng(5), **kw)
    c = render_series(rig, sp, deform, [0.0, 60.0], rng=np.random.default_rng(6), **kw)
    fa, fb, fc = (r.frames["front_left"] for r in (a, b, c))
    assert fa.shape == (2, 304, 228, 3) and fa.dtype == np.uint8
    assert_array_equal(fa, fb)
    assert np.abs(fa.astype(int) - fc.astype(int)).mean() > 0.2
    with pytest.raises(TypeError, match="Generator"):
        render_series(rig, sp, deform, [0.0], rng=5)


def test_series_truth_projects_ground_truth():
    rig = _tiny_rig()
    sp = Specimen()
    deform = Barrelling(eps_a=lambda t: 1e-3 * t)
    res = render_series(rig, sp, deform, [0.0, 50.0], rng=np.random.default_rng(0))
    tr = res.truth
    assert set(tr["u"].dims) == {"time", "camera", "target"}
    assert tr["u"].attrs["units"] == "pixel"
    cam = rig.cameras["front_right"]
    xyz = np.stack([tr[k].sel(face="front").isel(time=1).values for k in "xyz"], -1)
    ok = np.isfinite(xyz).all(-1)
    uv, _ = rig.cell.project(cam, xyz[ok])
    got = np.stack([tr[k].sel(camera="front_right").isel(time=1).values for k in "uv"], -1)
    assert_allclose(got[ok], uv, rtol=0, atol=1e-6)
    # the dots move down as the specimen shortens
    dv = tr.v.sel(camera="front_right").diff("time").values
    assert np.nanmean(dv) > 0.5


def test_series_jpeg_exif_round_trip(tmp_path):
    rig = _tiny_rig()
    sp = Specimen()
    times = [0.0, 30.5, 61.0]
    start = np.datetime64("2026-03-01T10:00:00")
    res = render_series(
        rig,
        sp,
        None,
        times,
        rng=np.random.default_rng(1),
        out_dir=tmp_path,
        start=start,
        noise=CameraNoise.paper(jpeg_quality=92),
        keep_frames=True,
    )
    for name in rig.cameras:
        series = io.ImageSeries.from_folder(tmp_path / name)
        assert len(series) == 3
        expect = start + (np.array(times) * 1000).astype("timedelta64[ms]")
        assert_array_equal(series.times, expect.astype("datetime64[ns]"))
        assert_array_equal(res.truth["datetime"].values, expect.astype("datetime64[ns]"))
        grey = series[1]
        assert grey.shape == (304, 228)
        colour = io.read_image(series.paths[1], grey=False)
        assert_array_equal(colour, res.frames[name][1])


def test_noise_statistics_match_the_model(rng):
    noise = CameraNoise(full_well=5000.0, read_noise=10.0, jpeg_quality=None, quantise=False)
    flat = np.full((200, 200), 0.4, np.float32)
    out = noise.apply(flat, rng=rng)
    dn = 0.4 * 255
    expect = math.sqrt(dn * 255 / 5000 + (10 * 255 / 5000) ** 2)
    assert out.std() == pytest.approx(expect, rel=0.03)
    assert out.mean() == pytest.approx(dn, abs=0.05)


def test_flicker_psf_quantisation_and_jpeg(rng):
    flat = np.full((32, 32, 3), 0.5, np.float32)
    flick = CameraNoise(
        full_well=math.inf, read_noise=0, flicker=0.02, quantise=False, jpeg_quality=None
    )
    means = [flick.apply(flat, rng=rng).mean() for _ in range(400)]
    assert np.std(means) / (0.5 * 255) == pytest.approx(0.02, rel=0.15)
    edge = np.zeros((16, 32), np.float32)
    edge[:, 16:] = 1.0
    blur = CameraNoise(full_well=math.inf, psf_sigma=1.5, jpeg_quality=None, quantise=False)
    b = blur.apply(edge, rng=rng)[8]
    assert_allclose(b[16] - b[15], 255 * (math.erf(0.5 / (1.5 * math.sqrt(2)))), atol=2.0)
    q = CameraNoise.none().apply(flat, rng=rng)
    assert q.dtype == np.uint8 and (q == 128).all()
    img = (rng.random((64, 64, 3)) * 255).astype(np.uint8)
    j = jpeg_round_trip(img, 90)
    assert j.shape == img.shape and j.dtype == np.uint8 and not np.array_equal(j, img)


def test_drift_shifts_the_principal_point_exactly():
    noise = CameraNoise(drift_rate=(0.2, -0.1))
    cam = _tiny_rig().cameras["front_left"]
    moved = noise.drifted(cam, 7200.0)
    xyz = np.array([[0.0, 75.0, -37.5], [10.0, 20.0, -30.0]])
    assert_allclose(moved.project(xyz) - cam.project(xyz), [[0.4, -0.2]] * 2, atol=1e-12)


def test_noise_rejects_bad_parameters():
    with pytest.raises(ValueError, match="read_noise"):
        CameraNoise(read_noise=-1)
    with pytest.raises(ValueError, match="jpeg_quality"):
        CameraNoise(jpeg_quality=0)
    with pytest.raises(TypeError, match="Generator"):
        CameraNoise().apply(np.zeros((4, 4)), rng=1)


@pytest.mark.parametrize("shift", [0.1, 0.25, 0.5])
def test_shift_image_moves_a_blob_by_exactly_the_drift(shift, rng):
    yy, xx = np.mgrid[0:64, 0:64].astype(float)
    blob = np.exp(-((xx - 31.3) ** 2 + (yy - 30.8) ** 2) / (2 * 2.0**2))
    noise = CameraNoise(
        full_well=np.inf,
        read_noise=0.0,
        quantise=False,
        jpeg_quality=None,
        drift_rate=(shift * 3600.0, -shift * 3600.0),
    )
    out = noise.apply(blob, rng=rng, time=1.0, shift_image=True) / 255.0

    def centroid(img):
        return (img * xx).sum() / img.sum(), (img * yy).sum() / img.sum()

    (u0, v0), (u1, v1) = centroid(blob), centroid(out)
    assert abs((u1 - u0) - shift) < 2e-3 and abs((v1 - v0) + shift) < 2e-3
