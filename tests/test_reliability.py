"""Bad input on every public entry point: a clear error or a flagged result, never a
silent wrong number.

Each case asserts the exception type AND a fragment of the message that names the
argument or the fix, or the NaN + status flag of a per-item failure. The table in
``docs/reliability.md`` lists every case tried here. Property tests (hypothesis) run
over the geometry (invariants of projection, refraction and triangulation that do not
depend on the code under test) and over malformed arrays.
"""

import errno
import importlib
import math

import numpy as np
import pandas as pd
import pytest
import xarray as xr
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from numpy.testing import assert_allclose

from stereotriax import io, triaxial
from stereotriax.assess import displacements, precision
from stereotriax.camera import PinholeCamera
from stereotriax.errors import (
    CalibrationError,
    ConfigurationError,
    DetectionError,
    GeometryError,
    ImageReadError,
    ResultsReadError,
    SeriesError,
    TrackingError,
)
from stereotriax.refraction import FlatWindow, RefractiveCell
from stereotriax.strain import StrainMesh, regression_axial_strain
from stereotriax.triangulate import triangulate
from stereotriax.vocabulary import STATUS

RAY = STATUS["ray"]
TRI = STATUS["triangulation"]
TRK = STATUS["tracking"]
FRAME = STATUS["frame"]
ALIGN = STATUS["alignment"]

PROPS = settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)


# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------


def _pair():
    """Two cameras 250 mm from the origin, 40 degrees apart, in air."""
    return [
        PinholeCamera.look_at(
            eye=(250 * math.sin(a), 0.0, 250 * math.cos(a)),
            target=(0, 0, 0),
            f_px=1000.0,
            size=(800, 600),
        )
        for a in np.deg2rad([-20.0, 20.0])
    ]


def _cell_pair():
    """Two cameras outside the default cell, looking at its axis."""
    return [
        PinholeCamera.look_at(
            eye=(260 * math.sin(a), 0.0, 260 * math.cos(a)),
            target=(0, 0, 0),
            f_px=1000.0,
            size=(800, 600),
        )
        for a in np.deg2rad([-22.5, 22.5])
    ]


def _cube(rng, n=20, half=50.0):
    return rng.uniform(-half, half, (n, 3))


# --------------------------------------------------------------------------------------
# camera.py
# --------------------------------------------------------------------------------------

GOOD = {"fx": 1000.0, "fy": 1000.0, "cx": 400.0, "cy": 300.0, "R": np.eye(3), "t": [0, 0, 300]}


@pytest.mark.parametrize(
    ("change", "exc", "fragment"),
    [
        ({"fx": np.nan}, ValueError, "fx must be finite"),
        ({"fy": -1000.0}, ValueError, "fy must be a positive focal length"),
        ({"cx": "left"}, TypeError, "cx must be a real number"),
        ({"R": np.ones((3, 3))}, ValueError, "R must be orthonormal"),
        ({"R": -np.eye(3)}, ValueError, "reflection"),
        ({"R": np.eye(2)}, ValueError, "R must be a (3, 3)"),
        ({"t": [0, 0]}, ValueError, "t must have shape (3,)"),
        ({"t": [0, 0, np.inf]}, ValueError, "t contains NaN or inf"),
        ({"dist": [0.1, 0.0, 0.0]}, ValueError, "dist must be OpenCV's"),
        ({"dist": [np.nan, 0, 0, 0]}, ValueError, "dist contains NaN"),
        ({"size": (-800, 600)}, ValueError, "size must be positive"),
        ({"size": "big"}, TypeError, "size must be (width, height)"),
    ],
)
def test_camera_rejects_bad_parameters(change, exc, fragment):
    with pytest.raises(exc, match=fragment.replace("(", r"\(").replace(")", r"\)")):
        PinholeCamera(**{**GOOD, **change})


@pytest.mark.parametrize(
    ("xyz", "exc", "fragment"),
    [
        (np.zeros((4, 2)), ValueError, r"xyz must have shape \(\.\.\., 3\)"),
        (np.float64(1.0), ValueError, r"xyz must have shape"),
        ("points", TypeError, "xyz must be numeric"),
        ([[np.inf, 0, 0]], ValueError, "xyz contains inf"),
        ([[1, 2, 3], [4, 5]], TypeError, "xyz must be numeric"),
    ],
)
def test_project_rejects_malformed_points(xyz, exc, fragment):
    cam = _pair()[0]
    with pytest.raises(exc, match=fragment):
        cam.project(xyz)


def test_project_flags_nan_and_points_behind_the_camera():
    cam = _pair()[0]
    behind = cam.center + 10.0 * (cam.center - np.zeros(3)) / 250.0  # beyond the eye
    uv = cam.project([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0], behind, cam.center])
    assert np.isfinite(uv[0]).all()
    assert np.isnan(uv[1:]).all()  # NaN in, behind, on the centre: NaN out


def test_project_of_no_points_is_empty():
    assert _pair()[0].project(np.zeros((0, 3))).shape == (0, 2)


def test_rays_reject_inf_and_wrong_width():
    cam = _pair()[0]
    with pytest.raises(ValueError, match="uv contains inf"):
        cam.rays([[np.inf, 1.0]])
    with pytest.raises(ValueError, match=r"uv must have shape \(\.\.\., 2\)"):
        cam.rays([[1.0, 2.0, 3.0]])


def test_look_at_degenerate_geometry():
    with pytest.raises(ValueError, match="eye and target coincide"):
        PinholeCamera.look_at(eye=(0, 0, 1), target=(0, 0, 1), f_px=1000, size=(8, 6))
    with pytest.raises(ValueError, match="up is parallel"):
        PinholeCamera.look_at(eye=(0, 100, 0), target=(0, 0, 0), f_px=1000, size=(8, 6))


@pytest.mark.parametrize(
    ("case", "fragment"),
    [
        ("five", "at least 6 targets"),
        ("coplanar", "coplanar"),
        ("collinear", "collinear"),
        ("coincide", "collinear \\(or coincide\\)"),
        ("nan", "contain NaN or inf \\(indices \\[3\\]\\)"),
        ("mismatch", "uv has 10 points but xyz has 20"),
        ("width", r"xyz must have shape \(n, 3\)"),
    ],
)
def test_from_dlt_rejects_bad_calibration_points(rng, case, fragment):
    cam = _pair()[0]
    X = _cube(rng)
    if case == "coplanar":
        X[:, 2] = 0.3 * X[:, 0] - 0.2 * X[:, 1] + 5.0  # a tilted plane
    elif case == "collinear":
        X = np.outer(np.linspace(-1, 1, 20), [10.0, 20.0, 5.0])
    elif case == "coincide":
        X = np.repeat(X[:1], 20, axis=0)
    uv = cam.project(X)
    if case == "five":
        uv, X = uv[:5], X[:5]
    elif case == "nan":
        uv[3, 0] = np.nan
    elif case == "mismatch":
        uv = uv[:10]
    elif case == "width":
        X = X[:, :2]
    with pytest.raises(CalibrationError, match=fragment):
        PinholeCamera.from_dlt(uv, X)


def test_refine_rejects_coplanar_targets(rng):
    """Fixed: a single view of a plane left fx against the distance undetermined and
    refine reported a wrong camera as converged at RMS 1e-14 px."""
    import dataclasses

    cam = _pair()[0]
    X = _cube(rng, 30)
    X[:, 2] = 0.0
    start = dataclasses.replace(cam, fx=1100.0, fy=1100.0)
    with pytest.raises(CalibrationError, match=r"coplanar .* do not determine"):
        start.refine(cam.project(X), X)


def test_refine_bad_options_and_too_few_points(rng):
    cam = _pair()[0]
    X = _cube(rng)
    uv = cam.project(X)
    with pytest.raises(ValueError, match="distortion must be one of"):
        cam.refine(uv, X, distortion="fisheye")
    with pytest.raises(CalibrationError, match="add targets"):
        cam.refine(uv[:7], X[:7], distortion="brown")
    with pytest.raises(CalibrationError, match="contain NaN or inf"):
        cam.refine(np.full_like(uv, np.nan), X)


def test_camera_from_bad_dict():
    with pytest.raises(ValueError, match="camera dictionary lacks"):
        PinholeCamera.from_dict({"fx": 1.0})


# --------------------------------------------------------------------------------------
# refraction.py
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"outer_radius": 100.0, "inner_radius": 120.0}, "must be smaller than outer_radius"),
        ({"n_wall": 0.5}, "n_wall must be a finite refractive index >= 1"),
        ({"n_water": np.nan}, "n_water must be a finite refractive index"),
        ({"inner_radius": -1.0}, "inner_radius must be a positive finite length"),
        ({"axis_direction": (0, 0, 0)}, "axis_direction must be a non-zero vector"),
    ],
)
def test_cell_rejects_bad_parameters(kwargs, fragment):
    with pytest.raises(ValueError, match=fragment):
        RefractiveCell(**kwargs)


def test_trace_flags_misses_inside_nan_and_tir():
    cell = RefractiveCell()
    o = np.array([[500.0, 0, 400], [0, 0, 0], [np.nan, 0, 400], [0, 0, 400], [0, 0, 400]])
    d = np.array([[0.0, 0, -1], [0, 0, -1], [0, 0, -1], [0, 0, 0], [0, 0, 1]])
    p, w, status = cell.trace(o, d)
    expected = [RAY.missed_cell, RAY.missed_cell, RAY.invalid_input, RAY.invalid_input]
    assert status.tolist() == [*expected, RAY.missed_cell]
    assert np.isnan(p).all() and np.isnan(w).all()
    # a ray that only crosses the wall (misses the inner cylinder): with the default
    # indices every ray is bent inside 133 / 1.49 < 115 mm, so use a wall of n = 1
    _, _, s = RefractiveCell(n_wall=1.0).trace([[125.0, 0, 400]], [[0.0, 0, -1]])
    assert s.tolist() == [RAY.missed_cell]
    # total internal reflection at the wall -> water surface when water is optically
    # thinner than the wall (n_water = 1): a grazing ray in the wall cannot leave it
    _, _, s = RefractiveCell(n_water=1.0).trace([[120.0, 0, 400]], [[0.0, 0, -1]])
    assert s.tolist() == [RAY.total_internal_reflection]


def test_trace_rejects_inf_and_wrong_shape():
    cell = RefractiveCell()
    with pytest.raises(ValueError, match="origins contains inf"):
        cell.trace([[np.inf, 0, 400]], [[0, 0, -1.0]])
    with pytest.raises(ValueError, match=r"origins must have shape \(\.\.\., 3\)"):
        cell.trace(np.zeros((3, 2)), np.zeros((3, 2)))


def test_cell_project_flags_and_errors():
    cell = RefractiveCell()
    cam = _cell_pair()[0]
    uv, s = cell.project(cam, [[0.0, 0, 0], [0, 0, 120.0], [np.nan, 0, 0], [0, 0, 400.0]])
    assert s.tolist() == [RAY.ok, RAY.missed_cell, RAY.invalid_input, RAY.missed_cell]
    assert np.isfinite(uv[0]).all() and np.isnan(uv[1:]).all()
    inside = PinholeCamera.look_at(eye=(0, 0, 50), target=(0, 0, 0), f_px=1000, size=(8, 6))
    with pytest.raises(GeometryError, match="inside the cell's outer cylinder"):
        cell.project(inside, [[0.0, 0, 0]])
    with pytest.raises(ValueError, match="xyz contains inf"):
        cell.project(cam, [[np.inf, 0, 0]])
    with pytest.raises(ValueError, match="tol must be a positive number of pixels"):
        cell.project(cam, [[0.0, 0, 0]], tol=-1)


@pytest.mark.parametrize("cell", [RefractiveCell(), FlatWindow(thickness=5.0)])
def test_cell_rejects_a_non_camera(cell):
    """Fixed: a wrong object gave AttributeError: 'str' object has no attribute 'R'."""
    with pytest.raises(TypeError, match="camera must be a PinholeCamera"):
        cell.project("front_left", [[0.0, 0, 0]])
    with pytest.raises(TypeError, match="camera must be a PinholeCamera"):
        cell.trace_pixels("front_left", [[0.0, 0]])


# --------------------------------------------------------------------------------------
# triangulate.py
# --------------------------------------------------------------------------------------


def test_triangulate_rejects_bad_arguments(rng):
    cams = _pair()
    uv = np.stack([c.project(_cube(rng)) for c in cams])
    with pytest.raises(ValueError, match="at least 2 cameras"):
        triangulate(cams[:1], uv[:1])
    with pytest.raises(ValueError, match=r"uv must have shape \(N, \.\.\., 2\) with N = 2"):
        triangulate(cams, uv[:1])
    with pytest.raises(ValueError, match="uv must have shape"):
        triangulate(cams, uv[..., :1])
    with pytest.raises(ValueError, match="mark missing views with NaN"):
        triangulate(cams, np.full_like(uv, np.inf))
    with pytest.raises(TypeError, match="uv must be a numeric array"):
        triangulate(cams, "uv")
    with pytest.raises(TypeError, match=r"cameras\[1\] must be a PinholeCamera"):
        triangulate([cams[0], "cam"], uv)
    with pytest.raises(ValueError, match="one object or a sequence of 2"):
        triangulate(cams, uv, [RefractiveCell()])
    with pytest.raises(TypeError, match=r"cell\[0\] must have trace_pixels"):
        triangulate(cams, uv, "cell")
    with pytest.raises(ValueError, match="min_angle must be positive"):
        triangulate(cams, uv, min_angle=0)


def test_triangulate_flags_missing_views_and_parallel_rays(rng):
    cams = _pair()
    X = _cube(rng)
    uv = np.stack([c.project(X) for c in cams])
    uv[0, :3] = np.nan
    out = triangulate(cams, uv)
    assert (out.status[:3] == TRI.too_few_views).all() and np.isnan(out.points[:3]).all()
    assert (out.status[3:] == TRI.ok).all()
    same = triangulate([cams[0], cams[0]], np.stack([uv[0], uv[0]]))
    assert (same.status[3:] == TRI.parallel_rays).all() and np.isnan(same.points).all()


def test_triangulate_flags_points_behind_the_cameras():
    """Fixed: rays extended backwards met behind both cameras and the point came out
    with status ok and a miss distance of 1e-13 mm."""
    cams = _pair()
    X_behind = np.array([[0.0, 20.0, 600.0]])  # behind both cameras (they are at z~235)
    # the pixels where the backward extension of the ray to X_behind crosses the image
    uv = np.stack([c.project(2 * c.center - X_behind) for c in cams])
    assert np.isfinite(uv).all()
    for refine in (False, True):
        out = triangulate(cams, uv, refine=refine)
        assert out.status.tolist() == [TRI.behind_camera], refine
        assert np.isnan(out.points).all()


def test_triangulate_rays_missing_the_cell(rng):
    cams = _cell_pair()
    X = rng.uniform(-30, 30, (5, 3))
    cell = RefractiveCell()
    uv = np.stack([cell.project(c, X)[0] for c in cams])
    uv[1, :2] += [2000.0, 0.0]  # far off the cell
    out = triangulate(cams, uv, cell)
    assert (out.status[:2] == TRI.too_few_views).all() and np.isnan(out.points[:2]).all()
    assert_allclose(out.points[2:], X[2:], rtol=0, atol=1e-6)  # mm


# --------------------------------------------------------------------------------------
# property tests over the geometry
# --------------------------------------------------------------------------------------

angles = st.floats(-60.0, 60.0)
heights = st.floats(-60.0, 60.0)
coord = st.floats(-40.0, 40.0)
point = st.tuples(coord, coord, coord)


def _camera_at(azimuth, height, distance=260.0):
    a = math.radians(azimuth)
    return PinholeCamera.look_at(
        eye=(distance * math.sin(a), height, distance * math.cos(a)), target=(0, 0, 0),
        f_px=1200.0, size=(1000, 800),
    )  # fmt: skip


@PROPS
@given(azimuth=angles, height=heights, X=st.lists(point, min_size=1, max_size=8))
def test_property_rays_pass_through_the_projected_point(azimuth, height, X):
    cam = _camera_at(azimuth, height)
    X = np.asarray(X)
    o, d = cam.rays(cam.project(X))
    assert_allclose(np.linalg.norm(d, axis=-1), 1.0, rtol=0, atol=1e-12)
    off = np.linalg.norm(np.cross(X - o, d), axis=-1)  # distance of X to its ray
    assert off.max() < 1e-9  # mm
    assert np.all(np.einsum("ij,ij->i", X - o, d) > 0)  # and ahead of the camera


@PROPS
@given(az=st.floats(-40, 40), sep=st.floats(10, 60), X=st.lists(point, min_size=1, max_size=8))
def test_property_triangulation_recovers_points_and_flags_mirrors(az, sep, X):
    cams = [_camera_at(az - sep / 2, 10.0), _camera_at(az + sep / 2, -10.0)]
    X = np.asarray(X)
    uv = np.stack([c.project(X) for c in cams])
    out = triangulate(cams, uv)
    assert (out.status == TRI.ok).all()
    assert_allclose(out.points, X, rtol=0, atol=1e-7)  # mm
    # the same rays reversed through the camera centres meet behind both cameras
    mirror = np.stack([c.project(2 * c.center - X) for c in cams])
    back = triangulate(cams, mirror)
    assert (back.status != TRI.ok).all() and np.isnan(back.points).all()


@PROPS
@given(
    azimuth=st.floats(-180, 180),
    height=st.floats(-30, 30),
    du=st.floats(-400, 400),
    dv=st.floats(-300, 300),
    n_water=st.floats(1.0, 1.6),
)
def test_property_cylinder_refraction_invariants(azimuth, height, du, dv, n_water):
    """Snell at surfaces whose normals are perpendicular to the axis conserves
    ``n d_axial`` and ``n (r x d)_axial`` (the skew invariant of a cylinder)."""
    cell = RefractiveCell(n_water=n_water)
    cam = _camera_at(azimuth, height)
    uv = np.array([[cam.cx + du, cam.cy + dv]])
    o, d = cam.rays(uv)
    p, w, status = cell.trace_pixels(cam, uv)
    if status[0] != RAY.ok:
        assert np.isnan(p).all() and np.isnan(w).all()
        assert status[0] in (RAY.missed_cell, RAY.total_internal_reflection)
        return
    r = np.hypot(p[0, 0], p[0, 2])
    assert_allclose(r, cell.inner_radius, rtol=0, atol=1e-9)
    assert_allclose(np.linalg.norm(w), 1.0, rtol=0, atol=1e-12)
    assert_allclose(cell.n_water * w[0, 1], cell.n_air * d[0, 1], rtol=0, atol=1e-12)
    skew_in = np.cross(o[0], d[0])[1] * cell.n_air
    skew_out = np.cross(p[0], w[0])[1] * cell.n_water
    assert_allclose(skew_out, skew_in, rtol=0, atol=1e-9)  # mm


@PROPS
@given(azimuth=st.floats(-180, 180), X=st.lists(point, min_size=1, max_size=6))
def test_property_projection_through_the_cell_is_traced_back(azimuth, X):
    cell = RefractiveCell()
    cam = _camera_at(azimuth, 20.0)
    X = np.asarray(X)
    uv, status = cell.project(cam, X)
    ok = status == RAY.ok
    assert np.isnan(uv[~ok]).all() and np.isfinite(uv[ok]).all()
    if ok.any():
        p, w, s = cell.trace_pixels(cam, uv[ok])
        assert (s == RAY.ok).all()
        off = np.linalg.norm(np.cross(X[ok] - p, w), axis=-1)
        assert off.max() < 1e-3  # mm; tol 1e-6 px ~ 1e-7 mm at this range


# --------------------------------------------------------------------------------------
# property tests over malformed inputs
# --------------------------------------------------------------------------------------

shapes = hnp.array_shapes(min_dims=1, max_dims=3, min_side=0, max_side=4)
floats = st.floats(allow_nan=True, allow_infinity=True, width=64)


@PROPS
@given(arr=hnp.arrays(np.float64, shapes, elements=floats))
def test_property_project_never_returns_a_silent_number(arr):
    cam = _pair()[0]
    try:
        uv = cam.project(arr)
    except ValueError as exc:
        assert "xyz" in str(exc)
        assert arr.shape[-1] != 3 or np.isinf(arr).any()
        return
    assert arr.shape[-1] == 3 and not np.isinf(arr).any()
    assert uv.shape == (*arr.shape[:-1], 2)
    bad = np.isnan(arr).any(axis=-1)
    assert np.isnan(uv[bad]).all()
    good = np.isfinite(uv).all(axis=-1)
    assert not (good & bad).any()


@PROPS
@given(
    arr=hnp.arrays(
        np.float64, hnp.array_shapes(min_dims=2, max_dims=4, max_side=3), elements=floats
    )
)
def test_property_triangulate_never_returns_a_silent_number(arr):
    cams = _pair()
    try:
        out = triangulate(cams, arr)
    except ValueError as exc:
        assert "uv" in str(exc)
        assert arr.shape[0] != 2 or arr.shape[-1] != 2 or np.isinf(arr).any()
        return
    flagged = out.status != TRI.ok
    assert np.isnan(out.points[flagged]).all()
    assert np.isfinite(out.points[~flagged]).all()
    # a point with a NaN pixel in one of two views has too few views
    assert (out.status[np.isnan(arr).any(axis=(0, -1))] == TRI.too_few_views).all()


@PROPS
@given(t=st.lists(st.floats(-1e6, 1e6), min_size=2, max_size=12))
def test_property_log_times_must_increase(t):
    n = len(t)
    frame = pd.DataFrame({"time": t, **{c: np.zeros(n) for c in triaxial.LOG_COLUMNS}})
    increasing = bool(np.all(np.diff(t) > 0))
    if increasing:
        assert triaxial.read_test_log(frame).sizes["time"] == n
    else:
        with pytest.raises(ValueError, match="strictly increasing"):
            triaxial.read_test_log(frame)


@PROPS
@given(
    log_t=st.lists(st.floats(0, 1000), min_size=2, max_size=10, unique=True),
    photo_t=st.lists(st.floats(-100, 1100), min_size=1, max_size=10, unique=True),
    max_gap=st.floats(1.0, 500.0),
)
def test_property_align_flags_every_photo_it_cannot_interpolate(log_t, photo_t, max_gap):
    tl = np.sort(log_t)
    tp = np.sort(photo_t)
    frame = pd.DataFrame({"time": tl, **dict.fromkeys(triaxial.LOG_COLUMNS, tl * 2.0)})
    out = triaxial.align(triaxial.read_test_log(frame), tp, max_gap=max_gap)
    s = out["status"].values
    outside = (tp < tl[0]) | (tp > tl[-1])
    assert (s[outside] == ALIGN.outside_log).all()
    k = np.clip(np.searchsorted(tl, tp, side="right") - 1, 0, tl.size - 2)
    # a photo at a logged row is no gap, at either end of a long step (the log's last too)
    in_gap = ~outside & (np.diff(tl)[k] > max_gap) & (tl[k] != tp) & (tl[k + 1] != tp)
    assert (s[in_gap] == ALIGN.gap).all()
    ok = s == ALIGN.ok
    assert ok.sum() == (~outside & ~in_gap).sum()
    # where ok the (linear) log is interpolated exactly; elsewhere NaN, never a number
    assert_allclose(out["axial_load"].values[ok], 2.0 * tp[ok], rtol=1e-12, atol=1e-9)
    assert np.isnan(out["axial_load"].values[~ok]).all()


# --------------------------------------------------------------------------------------
# calibrate.py
# --------------------------------------------------------------------------------------


def _planar_views(rotations, distances=(300.0, 300.0, 300.0)):
    from scipy.spatial.transform import Rotation

    g = np.stack(np.meshgrid(np.arange(9) * 10.0, np.arange(6) * 10.0), -1).reshape(-1, 2)
    xyz = np.column_stack([g - g.mean(0), np.zeros(len(g))])
    cams = [
        PinholeCamera(
            fx=1000.0,
            fy=1000.0,
            cx=400.0,
            cy=300.0,
            R=Rotation.from_rotvec(rv).as_matrix(),
            t=[0.0, 0.0, tz],
        )
        for rv, tz in zip(rotations, distances, strict=True)
    ]
    return [c.project(xyz) for c in cams], [xyz] * len(cams)


def test_planar_calibration_rejects_bad_views():
    from stereotriax.calibrate import calibrate_planar_views

    uv, xyz = _planar_views([[0.3, 0, 0], [0, 0.3, 0], [0.2, 0.2, 0.1]])
    with pytest.raises(CalibrationError, match="at least 3 views"):
        calibrate_planar_views(uv[:2], xyz[:2], size=(800, 600))
    with pytest.raises(ValueError, match=r"uv_views\[0\] contains NaN"):
        calibrate_planar_views([uv[0] * np.nan, *uv[1:]], xyz, size=(800, 600))
    with pytest.raises(CalibrationError, match="view 0 has 5 points"):
        calibrate_planar_views([uv[0][:5], *uv[1:]], [xyz[0][:5], *xyz[1:]], size=(800, 600))
    with pytest.raises(CalibrationError, match="needs target points with z = 0"):
        calibrate_planar_views(uv, [x + np.array([0.0, 0.0, 1.0]) for x in xyz], size=(800, 600))


def test_planar_calibration_rejects_bad_size():
    from stereotriax.calibrate import calibrate_planar_views

    uv, xyz = _planar_views([[0.3, 0, 0], [0, 0.3, 0], [0.2, 0.2, 0.1]])
    with pytest.raises(ValueError, match="size must be"):
        calibrate_planar_views(uv, xyz, size=(0, 0))


def test_intrinsics_from_blank_photos():
    from stereotriax.calibrate import calibrate_intrinsics_opencv, pattern_points

    with pytest.raises(CalibrationError, match=r"found in 0 of 3 images; need 3"):
        calibrate_intrinsics_opencv([np.full((60, 80), 128, np.uint8)] * 3)
    with pytest.raises(ValueError, match="kind must be one of"):
        pattern_points("hexagons", (9, 6), 25.0)


# --------------------------------------------------------------------------------------
# io.py
# --------------------------------------------------------------------------------------


@pytest.fixture
def jpeg(tmp_path, rng):
    img = rng.integers(0, 256, (40, 50), dtype=np.uint8)
    path = io.write_jpeg(tmp_path / "a.jpg", img)
    return path


def test_read_image_bad_files(tmp_path, jpeg):
    data = jpeg.read_bytes()
    (tmp_path / "trunc.jpg").write_bytes(data[: len(data) // 2])
    (tmp_path / "corrupt.jpg").write_bytes(data[:200] + b"\0" * (len(data) - 202) + b"\xff\xd9")
    (tmp_path / "empty.jpg").write_bytes(b"")
    (tmp_path / "text.png").write_text("not an image")
    cases = {
        "trunc.jpg": "is truncated",
        "corrupt.jpg": "not an image or corrupt",
        "empty.jpg": "is empty",
        "text.png": "not an image or corrupt",
        "missing.jpg": "cannot read image",
    }
    for name, fragment in cases.items():
        with pytest.raises(ImageReadError, match=fragment):
            io.read_image(tmp_path / name)


def test_write_jpeg_rejects_non_images(tmp_path):
    with pytest.raises(ValueError, match=r"uint8 of shape \(h, w\) or \(h, w, 3\)"):
        io.write_jpeg(tmp_path / "f.jpg", np.zeros((4, 4)))
    # fixed: an RGBA array reached PIL and failed with "cannot write mode RGBA as JPEG"
    with pytest.raises(ValueError, match=r"uint8 of shape \(h, w\) or \(h, w, 3\)"):
        io.write_jpeg(tmp_path / "f.jpg", np.zeros((4, 4, 4), np.uint8))
    assert not list(tmp_path.iterdir())


def test_duplicated_and_out_of_order_exif_times(tmp_path, rng):
    img = rng.integers(0, 256, (20, 20), dtype=np.uint8)
    t0 = np.datetime64("2026-01-01T00:00:00.000")
    for i, ms in enumerate([0, 1000, 1000, 3000]):
        io.write_jpeg(tmp_path / f"img{i}.jpg", img, time=t0 + np.timedelta64(ms, "ms"))
    series = io.ImageSeries.from_folder(tmp_path)
    with pytest.raises(SeriesError, match=r"\(duplicated\): img1\.jpg .* img2\.jpg"):
        _ = series.times
    for i, ms in enumerate([0, 2000, 1000]):
        io.write_jpeg(tmp_path / f"img{i}.jpg", img, time=t0 + np.timedelta64(ms, "ms"))
    (tmp_path / "img3.jpg").unlink()
    with pytest.raises(ValueError, match="remove duplicates or sort the files"):
        _ = io.ImageSeries.from_folder(tmp_path).times


def test_image_series_and_folders(tmp_path, jpeg):
    with pytest.raises(ValueError, match="paths is empty"):
        io.ImageSeries(paths=[])
    with pytest.raises(ValueError, match="clock_offset must be finite"):
        io.ImageSeries(paths=[jpeg], clock_offset=float("nan"))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        io.list_images(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no images"):
        io.list_images(tmp_path / "empty")


def test_bad_results_calibration_and_config_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        io.open_results(tmp_path / "x.nc")
    (tmp_path / "junk.nc").write_text("junk")
    # fixed: was a bare OSError "file signature not found"
    with pytest.raises(ResultsReadError, match="corrupt or not written by write_results"):
        io.open_results(tmp_path / "junk.nc")
    with pytest.raises(ValueError, match="format must be 'netcdf' or 'zarr'"):
        io.write_results(xr.Dataset(), tmp_path / "x.nc", format="csv")
    (tmp_path / "a.json").write_text("{")
    with pytest.raises(ConfigurationError, match="cannot read calibration file"):
        io.load_cameras(tmp_path / "a.json")
    (tmp_path / "b.json").write_text('{"format": "stereotriax-cameras"}')
    # fixed: was KeyError: 'cameras'
    with pytest.raises(ConfigurationError, match="has no 'cameras' table"):
        io.load_cameras(tmp_path / "b.json")
    (tmp_path / "c.json").write_text("{}")
    with pytest.raises(ConfigurationError, match="not a stereotriax calibration file"):
        io.load_cameras(tmp_path / "c.json")
    (tmp_path / "bad.toml").write_text("[output\n")
    with pytest.raises(ConfigurationError, match="is not valid TOML"):
        io.read_config(tmp_path / "bad.toml")
    with pytest.raises(ConfigurationError, match="does not exist"):
        io.read_config(tmp_path / "none.toml")


def test_atomic_write_leaves_no_partial_file(tmp_path):
    target = tmp_path / "result.txt"
    target.write_text("old")
    with pytest.raises(OSError, match="No space left"), io.atomic_path(target) as tmp:
        tmp.write_text("half of the new")
        raise OSError(errno.ENOSPC, "No space left on device")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.txt"]


# --------------------------------------------------------------------------------------
# triaxial.py: test logs
# --------------------------------------------------------------------------------------


def _log(t, **cols):
    n = len(t)
    base = {c: np.linspace(0.0, 1.0, n) for c in triaxial.LOG_COLUMNS}
    return pd.DataFrame({"time": t, **base, **cols})


@pytest.mark.parametrize(
    ("frame", "fragment"),
    [
        (_log([0.0, 1, 2, 2, 3]), r"strictly increasing; it goes from .*2\.0.* to .*2\.0"),
        (_log([0.0, 2, 1, 3]), "Sort it or drop duplicates"),
        (_log([0.0, 1, np.nan, 3]), "contains NaN/NaT times"),
        (_log([0.0, 1, 2], axial_load=[0, np.inf, 1]), r"'axial_load' .*contains inf"),
        (_log([0.0, 1, 2], axial_load=["a", 1, 2]), "'axial_load' .* is not numeric"),
        (_log([0.0, 1, 2]).drop(columns="axial_load"), "lacks the columns"),
        (_log([]), "has 0 row"),
        (_log([0.0]), "has 1 row"),
    ],
)
def test_read_test_log_rejects_bad_logs(frame, fragment):
    with pytest.raises(ValueError, match=fragment):
        triaxial.read_test_log(frame)


def test_read_test_log_keeps_missing_readings_as_nan():
    log = triaxial.read_test_log(_log([0.0, 1, 2], axial_load=[0, np.nan, 1]))
    assert np.isnan(log["axial_load"].values[1])


def test_align_flags_gaps_and_photos_outside_the_log(caplog):
    log = triaxial.read_test_log(_log([0.0, 1, 2, 100, 101]))
    out = triaxial.align(log, [-1.0, 0.5, 50.0, 100.5, 200.0])
    assert out["status"].values.tolist() == [
        ALIGN.outside_log, ALIGN.ok, ALIGN.gap, ALIGN.ok, ALIGN.outside_log,
    ]  # fmt: skip
    assert np.isnan(out["axial_load"].values[[0, 2, 4]]).all()
    assert "outside the log or in a gap" in caplog.text


@pytest.mark.parametrize(
    ("times", "kwargs", "exc", "fragment"),
    [
        ([0.5, 0.5], {}, ValueError, "times must be strictly increasing"),
        ([1.0, 0.5], {}, ValueError, "times must be strictly increasing"),
        ([0.5, np.nan], {}, ValueError, "times contains NaN"),
        ([[0.5]], {}, ValueError, "one-dimensional"),
        (np.array(["2026-01-01"], "M8[ns]"), {}, TypeError, "both be datetime64 or both float"),
        ([0.5], {"max_gap": -1.0}, ValueError, "max_gap must be a positive time"),
        ([0.5], {"max_gap": float("nan")}, ValueError, "max_gap must be a positive time"),
    ],
)
def test_align_rejects_bad_photo_times(times, kwargs, exc, fragment):
    log = triaxial.read_test_log(_log([0.0, 1, 2]))
    with pytest.raises(exc, match=fragment):
        triaxial.align(log, times, **kwargs)


def test_stresses_and_moduli_of_degenerate_data():
    with pytest.raises(ValueError, match="area must be a positive finite cross-section"):
        triaxial.q(1.0, 0.0)
    with pytest.raises(ValueError, match="area must be a positive finite cross-section"):
        triaxial.q([1.0, 2.0], [4417.0, -1.0])
    assert np.isnan(triaxial.q(1.0, np.nan))
    with pytest.raises(ValueError, match="H0 must be a positive length"):
        triaxial.global_strains(triaxial.read_test_log(_log([0.0, 1])), H0=0, D0=75)
    zero = xr.DataArray(np.zeros(6), dims="time")
    sec = triaxial.secant_modulus(xr.DataArray(np.arange(6.0), dims="time"), zero)
    assert np.isnan(sec["E_sec"]).all()
    zero = xr.DataArray(np.zeros(10), dims="time")
    tan = triaxial.tangent_modulus(xr.DataArray(np.arange(10.0), dims="time"), zero)
    assert np.isnan(tan["E_tan"]).all() and (tan["status"] != 0).all()
    with pytest.raises(ValueError, match="more than 3 finite points"):
        triaxial.fit_modified_hyperbola(np.array([1e-4, 1e-3, np.nan, 1e-2]), np.ones(4))


# --------------------------------------------------------------------------------------
# strain.py and assess.py
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def truth():
    from stereotriax import synthetic
    from stereotriax.synthetic import stages

    eps = synthetic.TimeSeries([0.0, 10.0], [0.0, 0.01])
    rad = synthetic.TimeSeries([0.0, 10.0], [0.0, -0.005])
    d = synthetic.HomogeneousStrain(eps_a=eps, eps_r=rad)
    return stages.ground_truth(synthetic.Specimen(), d, times=[0.0, 5.0, 10.0], faces=("front",))


def test_strains_reject_bad_points(truth):
    mesh = StrainMesh.from_grid(truth, layout="square")
    with pytest.raises(ValueError, match=r"lacks the variables \['x'\]"):
        mesh.strains(truth.drop_vars("x"))
    with pytest.raises(ValueError, match=r"must have dims .*expand_dims"):
        mesh.strains(truth.isel(face=0))
    bad = truth.copy(deep=True)
    bad["x"][1, 0, 5] = np.inf
    # fixed: inf went through as a number
    with pytest.raises(ValueError, match=r"points\['x'\] contains inf; mark .* with NaN"):
        mesh.strains(bad)
    with pytest.raises(ValueError, match="axis must be one of"):
        mesh.strains(truth, axis="vertical")
    with pytest.raises(ValueError, match="reference=10 is out of range"):
        mesh.strains(truth, reference=10)
    with pytest.raises(ValueError, match="layout must be one of"):
        StrainMesh.from_grid(truth, layout="hexagonal")
    with pytest.raises(ValueError, match="labels must be unique"):
        StrainMesh.from_grid(truth.assign_coords(row=truth.row * 0, col=truth.col * 0))
    with pytest.raises(TypeError, match="integer grid labels"):
        StrainMesh.from_grid(truth.assign_coords(row=truth.row + 0.5))


def test_strains_flag_a_lost_frame(truth):
    mesh = StrainMesh.from_grid(truth, layout="square")
    lost = truth.copy(deep=True)
    lost["x"][1] = np.nan  # one frame with no target (a flash)
    out = mesh.strains(lost)
    frame = out.isel(time=1)
    assert np.isnan(frame["eps_a"]).all()
    assert (frame["status"] == STATUS["strain"].missing_node).all()
    good = out.isel(time=2)
    assert_allclose(float(good["eps_a"].median()), 0.01, rtol=0, atol=1e-9)


def test_regression_strain_of_no_targets_is_nan(truth):
    out = regression_axial_strain(truth.assign(y=truth.y * np.nan))  # fixed: warned
    assert np.isnan(out["eps_a"]).all() and (out["n_targets"] == 0).all()
    with pytest.raises(ValueError, match="domain must be one of"):
        regression_axial_strain(truth, domain="half")


def test_precision_needs_enough_frames(truth):
    with pytest.raises(ValueError, match=r"more frames than the longest window \(5\); got 3"):
        precision(truth)
    with pytest.raises(ValueError, match="windows must be positive integers"):
        precision(truth, windows=(0,))
    with pytest.raises(IndexError, match=r"reference_time 7 is outside 0\.\.2"):
        displacements(truth, reference_time=7)


def test_synthetic_inputs():
    from stereotriax import synthetic

    with pytest.raises(ValueError, match="times and values must be finite"):  # fixed
        synthetic.TimeSeries([0.0, np.nan], [0.0, 1.0])
    with pytest.raises(ValueError, match="non-decreasing"):
        synthetic.TimeSeries([0.0, 2.0, 1.0], [0.0, 1.0, 2.0])
    with pytest.raises(ValueError, match="radius must be a positive finite number"):
        synthetic.Specimen(radius=-1)
    with pytest.raises(ValueError, match="grid must be one of"):
        synthetic.Specimen(grid="hexagonal")


# --------------------------------------------------------------------------------------
# images: detection, tracking and the pipeline on a tiny rendered series
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """Two frames of the front stereo pair at 1/4 resolution (about 6 s)."""
    from stereotriax import synthetic

    render = importlib.import_module("stereotriax.synthetic.render")
    rigmod = importlib.import_module("stereotriax.synthetic.rig")
    out = tmp_path_factory.mktemp("reliability")
    rig = rigmod.paper_rig(scale=0.25, faces=("front",))
    times = np.array([0.0, 60.0])
    ea = synthetic.TimeSeries(times, [0.0, 1e-3])
    er = synthetic.TimeSeries(times, [0.0, -5e-4])
    series = render.render_series(
        rig, synthetic.Specimen(), synthetic.HomogeneousStrain(eps_a=ea, eps_r=er), times,
        rng=np.random.default_rng(7), out_dir=out,
    )  # fmt: skip
    return {"rig": rig, "paths": series.paths, "times": times, "out": out}


@pytest.fixture(scope="module")
def grid():
    from stereotriax.targets import TargetGrid

    return TargetGrid(layout="square", row_colour="red", column_colour="green")


@pytest.fixture(scope="module")
def left(lab, grid):
    paths = lab["paths"]["front_left"]
    colour = io.read_image(paths[0], grey=False)
    return {
        "paths": paths,
        "colour": colour,
        "grey": [io.read_image(p) for p in paths],
        "start": grid.detect(colour),
    }


@pytest.fixture(scope="module")
def tracker():
    from stereotriax.tracking import HybridTracker

    return HybridTracker(progress=False)


def test_detect_bad_images(grid, left):
    colour, grey = left["colour"], left["grey"][0]
    with pytest.raises(DetectionError, match=r"greyscale image .* pass origin=\(u, v\)"):
        grid.detect(grey)  # colour and greyscale mixed up
    with pytest.raises(DetectionError, match=r"found 0 row-reference .*TargetGrid\(row_colour="):
        grid.detect(colour[..., ::-1].copy())  # BGR passed as RGB: red and blue swapped
    with pytest.raises(ValueError, match="image contains NaN or inf"):
        grid.detect(np.where(np.arange(colour.shape[1])[None, :, None] == 5, np.nan, colour))
    with pytest.raises(ValueError, match=r"image is too small \(\(0, 0\)\)"):
        grid.detect(np.zeros((0, 0, 3), np.uint8))
    with pytest.raises(DetectionError, match="no dot-like blob found"):
        grid.detect(np.full_like(colour, 128))  # a constant (flash or lens-cap) image
    with pytest.raises(ValueError, match=r"greyscale \(h, w\) or RGB"):
        grid.detect(np.zeros(10, np.uint8))
    with pytest.raises(TypeError, match="numeric image array"):
        grid.detect("image.jpg")
    with pytest.raises(ValueError, match="origin must be a finite pixel position"):
        grid.detect(colour, origin=(np.nan, 3.0))


def test_detect_other_dtypes_give_the_same_targets(grid, left):
    ref = left["start"]
    for img in (left["colour"].astype(float), left["colour"].astype(np.uint16) * 257):
        got = grid.detect(img)
        assert got.sizes["target"] == ref.sizes["target"]
        assert_allclose(got["u"].values, ref["u"].values, rtol=0, atol=0.05)  # pixel


def test_track_bad_frames(tracker, left):
    g, start = left["grey"], left["start"]
    with pytest.raises(ValueError, match="frames must be 2D greyscale images"):
        tracker.track([g[0], left["colour"]], start)  # colour frame in a grey series
    with pytest.raises(TrackingError, match="all frames of a series must have the same size"):
        tracker.track([g[0], g[1][:-10]], start)
    with pytest.raises(ValueError, match=r"times must have shape \(3,\)"):
        tracker.track(g + g[:1], start, times=[0, 1])
    with pytest.raises(ValueError, match="frames is empty"):
        tracker.track([], start)
    with pytest.raises(ValueError, match="start has no targets"):
        tracker.track(g, start.isel(target=[]))
    with pytest.raises(ValueError, match="start u, v contain NaN"):
        tracker.track(g, start.assign(u=start.u * np.nan))
    with pytest.raises(ImageReadError, match="frame 1: cannot read image"):
        tracker.track([left["paths"][0], left["paths"][0].with_name("missing.jpg")], start)


def test_track_flags_flash_and_dark_frames(tracker, left):
    g, start = left["grey"], left["start"]
    flash = np.full_like(g[0], 255)
    dark = (g[0] * 0.05).astype(np.uint8)
    out = tracker.track([g[0], flash, dark, np.full(g[0].shape, np.nan), g[1]], start)
    # fixed: the all-NaN float frame had every target lost but frame_status ok
    assert out["frame_status"].values.tolist() == [
        FRAME.ok, FRAME.flash, FRAME.dark, FRAME.no_data, FRAME.ok
    ]  # fmt: skip
    for k in (1, 2, 3):
        assert (out["status"].values[k] == TRK.lost).all()
        assert np.isnan(out["u"].values[k]).all()
    # tracking picks up again on the next good frame
    assert (out["status"].values[4] == TRK.tracked).mean() > 0.95


def test_track_flags_targets_leaving_the_image(tracker, left):
    """A window sliding right over the frame: the scene moves 4 px left per frame,
    exactly, and the targets at the left edge leave the image."""
    g, start = left["grey"][0], left["start"]
    x0 = int(start["u"].min()) - 20
    frames = [g[:, x0 + 4 * k : x0 + 4 * k + 500] for k in range(6)]
    out = tracker.track(frames, start.assign(u=start["u"] - x0))
    s, u = out["status"].values, out["u"].values
    gone = s == TRK.out_of_view
    assert gone[-1].sum() >= 10 and np.isnan(u[gone]).all()
    # they are the ones whose true position left the image (margin: the subset radius)
    true_u = (start["u"].values - x0)[None] - 4.0 * np.arange(6)[:, None]
    assert (true_u[gone] < 20).all()
    ok = s == TRK.tracked
    assert_allclose(u[ok], true_u[ok], rtol=0, atol=0.05)  # pixel


def test_track_flags_hidden_targets(tracker, left):
    g, start = left["grey"], left["start"]
    hidden = g[1].copy()
    hidden[:, :450] = np.median(g[1])  # the left half covered (a hand, a cable)
    out = tracker.track([g[0], hidden], start)
    covered = start["u"].values < 440
    s = out["status"].values[1]
    assert (s[covered] != TRK.tracked).all()
    assert np.isnan(out["u"].values[1][covered & (s != TRK.predicted)]).all()
    assert (s[~covered & (start["u"].values > 470)] == TRK.tracked).mean() > 0.9


def test_track_refuses_a_truncated_jpeg(tracker, left, tmp_path):
    data = left["paths"][1].read_bytes()
    trunc = tmp_path / "frame1.jpg"
    trunc.write_bytes(data[: len(data) // 3])
    with pytest.raises(ImageReadError, match="truncated"):
        tracker.track([left["paths"][0], trunc], left["start"])


def _test(lab, grid, tracker):
    from stereotriax.rig import Face, Test

    rig = lab["rig"]
    face = Face(name="front", cameras=dict(rig.cameras), cell=rig.cell)
    return Test([face], grid=grid, tracker=tracker, chunk=2)


def test_measure_rejects_bad_series(lab, grid, tracker):
    test = _test(lab, grid, tracker)
    p = lab["paths"]
    with pytest.raises(ValueError, match=r"different numbers of frames: .*'front_left': 1"):
        test.measure({"front_left": p["front_left"][:1], "front_right": p["front_right"]})
    with pytest.raises(ValueError, match=r"images has no frames for camera\(s\) \['front_right'"):
        test.measure({"front_left": p["front_left"]})
    with pytest.raises(ValueError, match=r"times must have shape \(2,\)"):
        test.measure(p, times=[0.0, 1.0, 2.0])
    with pytest.raises(ValueError, match="chunk must be an integer >= 2"):
        type(test)(test.faces, grid=grid, chunk=1)


def test_config_rejects_a_different_number_of_frames_per_camera(lab):
    from stereotriax.config import _frame_times

    series = {c: io.ImageSeries(paths=p, camera=c) for c, p in lab["paths"].items()}
    series["front_right"] = io.ImageSeries(paths=lab["paths"]["front_right"][:1])
    with pytest.raises(ConfigurationError, match="different numbers of images"):
        _frame_times(series)


def test_measure_rejects_duplicated_times(lab, grid, tracker):
    with pytest.raises(ValueError, match="times must be strictly increasing"):
        _test(lab, grid, tracker).measure(lab["paths"], times=[0.0, 0.0])


def _config(lab, tmp_path, *, camera="front_right", images=None, test="chunk = 2", offset=0.0):
    io.save_cameras(tmp_path / "cameras.json", lab["rig"].cameras)
    images = images or str(lab["out"] / "front_right")
    text = f"""
[output]
path = "results.nc"

[grid]
layout = "square"
row_colour = "red"
column_colour = "green"

[test]
{test}

[[faces]]
name = "front"
calibration = "cameras.json"

[[faces.cameras]]
name = "front_left"
images = "{lab["out"] / "front_left"}"

[[faces.cameras]]
name = "{camera}"
images = "{images}"
clock_offset = {offset}
"""
    cfg = tmp_path / "run.toml"
    cfg.write_text(text)
    return cfg


def test_cli_and_config_errors_name_the_key(lab, tmp_path, capsys):
    from stereotriax.cli import main
    from stereotriax.config import load_config, run_config

    assert main(["run", str(tmp_path / "missing.toml"), "--quiet"]) == 2
    assert "stereotriax: error: configuration file" in capsys.readouterr().err
    cases = [
        ({"camera": "front_centre"}, r"cameras\[1\]: camera 'front_centre' is not in"),
        (
            {"images": str(tmp_path / "nope")},
            r"faces\[0\]\.cameras\[1\]\.images: .*does not exist",
        ),
        ({"test": "chunk = 1"}, r"\[test\]\.chunk = 1 \(an integer\): expected an integer >= 2"),
        ({"test": "stationary = 3"}, r"\[test\]\.stationary = 3 .*expected a list of 2"),
        ({"test": "chunks = 2"}, r"\[test\] has unknown key\(s\) \[.chunks.\]; valid keys"),
    ]
    for kwargs, fragment in cases:
        with pytest.raises(ConfigurationError, match=fragment):
            load_config(_config(lab, tmp_path, **kwargs))
    with pytest.raises(ConfigurationError, match="workers must be an integer >= 1"):
        run_config(_config(lab, tmp_path), workers=0, progress=False)
    # one camera's clock 100 s off (frames are 60 s apart): the offset is named
    with pytest.raises(ConfigurationError, match=r"'front_right' is 100\.0 s off .*clock_offset"):
        run_config(_config(lab, tmp_path, offset=100.0), progress=False)


def test_complex_points_are_refused_not_cast():
    from stereotriax._validation import as_points

    with pytest.raises(TypeError, match="must be real"):
        as_points("xyz", np.array([[1 + 1j, 2, 3]]), 3)


def test_measurement_open_names_a_corrupt_file(tmp_path):
    from stereotriax.errors import ResultsReadError
    from stereotriax.rig import Measurement

    bad = tmp_path / "results.nc"
    bad.write_bytes(b"not a netCDF file at all")
    # fixed: was an ImageReadError, as if a photo were at fault
    with pytest.raises(ResultsReadError, match=r"results file .*results\.nc.* corrupt") as info:
        Measurement.open(bad)
    assert not isinstance(info.value, ImageReadError) and isinstance(info.value, OSError)


# --- photo series checked before tracking (io.check_series, io.align_series) ---------------


def _photos(tmp_path, n=5, camera="cam_a", size=(40, 48)):
    rng = np.random.default_rng(5)
    t0 = np.datetime64("2026-02-01T08:00:00", "ms")
    return [
        io.write_jpeg(
            tmp_path / f"p{i}.jpg",
            rng.integers(0, 256, size, dtype=np.uint8),
            time=t0 + np.timedelta64(2 * i, "s"),
            camera=camera,
        )
        for i in range(n)
    ]


def test_check_series_flags_each_bad_photo(tmp_path):
    paths = _photos(tmp_path)
    data = paths[1].read_bytes()
    paths[1].write_bytes(data[: len(data) // 2])  # truncated JPEG
    io.write_jpeg(paths[2], np.zeros((40, 40), np.uint8), time=io.exif_time(paths[2]),
                  camera="cam_a")  # fmt: skip  # another size
    io.write_jpeg(paths[3], np.zeros((40, 48), np.uint8), time=io.exif_time(paths[3]),
                  camera="cam_b")  # fmt: skip  # another camera
    paths[4].write_bytes(b"")  # empty file
    checked = io.check_series([*paths, None], camera="cam_a")
    assert checked.flags == (None, "unreadable", "wrong_size", "wrong_camera", "unreadable",
                             "missing")  # fmt: skip
    # decoding a checked series gives the flag, never an exception or a number
    assert isinstance(checked[0], np.ndarray)
    for i, flag in enumerate(checked.flags):
        if flag is not None:
            assert checked[i] == io.FrameFlag(status=flag, reason=checked[i].reason)
    # a photo whose pixels turn out corrupt only when decoded is flagged then
    bad = tmp_path / "late.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 100)
    late = io.ImageSeries(paths=[paths[0], bad], flags=[None, None])
    assert late[1].status == "unreadable"


def test_check_series_refuses_a_bad_first_photo_and_bad_times(tmp_path):
    paths = _photos(tmp_path)
    (tmp_path / "junk.jpg").write_bytes(b"x")
    with pytest.raises(SeriesError, match="frame 0, the reference, is unreadable"):
        io.check_series([tmp_path / "junk.jpg", *paths])
    with pytest.raises(SeriesError, match=r"not increasing \(out of order\): p2\.jpg .* p1\.jpg"):
        io.check_series([paths[0], paths[2], paths[1]])
    with pytest.raises(SeriesError, match=r"not increasing \(duplicated\)"):
        io.check_series([paths[0], paths[1], paths[1]])
    with pytest.raises(ImageReadError, match="cannot read frame 0"):
        io.check_series([tmp_path / "nope.jpg", paths[0]])


def test_align_series_fills_a_photo_missing_from_one_camera(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = _photos(tmp_path / "a", camera="a")
    b = _photos(tmp_path / "b", camera="b")
    b[2].unlink()
    series = {c: io.ImageSeries.from_folder(tmp_path / c, camera=c) for c in "ab"}
    aligned, times = io.align_series(series)
    assert aligned["a"].paths == tuple(a)
    assert aligned["b"].paths == (b[0], b[1], None, b[3], b[4])
    expected = io.exif_time(a[0]) + np.arange(5) * np.timedelta64(2, "s")
    np.testing.assert_array_equal(times, expected.astype("M8[ns]"))
    assert io.check_series(aligned["b"]).flags[2] == "missing"
    b[3].write_bytes(b"junk")  # no EXIF time next to the gap: which frame is it?
    with pytest.raises(SeriesError, match="photo 2 carries no EXIF time and its frame"):
        io.align_series({c: io.ImageSeries.from_folder(tmp_path / c, camera=c) for c in "ab"})
    io.write_jpeg(b[3], np.zeros((40, 48), np.uint8), time=io.exif_time(a[3]), camera="b")
    a[3].write_bytes(b"junk")  # one free frame between its timed neighbours: that one
    aligned, _ = io.align_series(
        {c: io.ImageSeries.from_folder(tmp_path / c, camera=c) for c in "ab"}
    )
    assert aligned["a"].paths == tuple(a)


def test_radial_strain_is_about_the_cells_axis(truth):
    """A specimen centred on a cell axis at x = 7, z = -4 mm: the same strains as the
    centred specimen about x = z = 0 (fixed: radii were taken about x = z = 0)."""
    mesh = StrainMesh.from_grid(truth, layout="square")
    centred = mesh.strains(truth, axis="cell")
    moved = truth.assign(x=truth["x"] + 7.0, z=truth["z"] - 4.0)
    cell = RefractiveCell(axis_point=(7.0, 50.0, -4.0))
    about_cell = mesh.strains(moved, axis="cell", cell_axis=cell)
    assert_allclose(about_cell["eps_r"], centred["eps_r"], rtol=0, atol=1e-12)
    # the analytic answer: the homogeneous radial strain, 0.5 % extension at t = 10
    last = about_cell["eps_r"].isel(time=-1).values
    last = last[np.isfinite(last)]  # elements the face sees
    assert last.size > 20
    assert_allclose(last, -0.005, rtol=0, atol=1e-9)
    per_face = mesh.strains(moved, axis="cell", cell_axis={"front": ((7, 0, -4), (0, 2, 0))})
    assert_allclose(per_face["eps_r"], centred["eps_r"], rtol=0, atol=1e-12)
    # about x = z = 0 the off-centre specimen shows a spurious radial strain
    wrong = mesh.strains(moved, axis="cell")
    assert float(np.nanmax(np.abs(wrong["eps_r"].isel(time=-1).values + 0.005))) > 1e-4
    with pytest.raises(ValueError, match="cell_axis has no axis for face"):
        mesh.strains(moved, cell_axis={"rear": cell})
    with pytest.raises(ValueError, match="non-zero finite direction"):
        mesh.strains(moved, cell_axis=((0, 0, 0), (0, 0, 0)))


def test_the_pipeline_takes_radii_about_the_faces_cell_axis():
    from stereotriax.rig import Face, Test
    from stereotriax.targets import TargetGrid

    cam = PinholeCamera.look_at(eye=(0, 0, 300), target=(0, 0, 0), f_px=1000, size=(64, 64))
    cam2 = PinholeCamera.look_at(eye=(50, 0, 300), target=(0, 0, 0), f_px=1000, size=(64, 64))
    cell = RefractiveCell(axis_point=(3.0, 0.0, -2.0), axis_direction=(0.0, 1.0, 0.0))
    test = Test([Face(name="front", cameras={"a": cam, "b": cam2}, cell=cell)],
                grid=TargetGrid())  # fmt: skip
    point, direction = test._cell_axes()["front"]
    assert_allclose(point, (3.0, 0.0, -2.0), rtol=0, atol=0)
    assert_allclose(direction, (0.0, 1.0, 0.0), rtol=0, atol=0)
