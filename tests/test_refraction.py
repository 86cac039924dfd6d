"""Tests of stereotriax.refraction: Snell's law, path invariants, projection round trips,
Fermat's principle, closed-form planar interfaces and OpenPTV's multimedia model."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose, assert_array_equal
from scipy.optimize import minimize, root

from stereotriax.camera import PinholeCamera
from stereotriax.errors import GeometryError
from stereotriax.refraction import (
    FlatWindow,
    RefractiveCell,
    _intersect_cylinder,
    _intersect_plane,
    _local_basis,
    _refract,
)
from stereotriax.vocabulary import STATUS

RAY = STATUS["ray"]
SIZE = (4864, 3648)  # the paper's images
F_PX = 8500.0  # ~9 mm lens on a 1-inch 20 MP sensor
R_SPECIMEN = 37.5
CAM_DISTANCE = R_SPECIMEN + 225.0  # camera ~225 mm from the specimen surface


# --- helpers (independent of the code under test) ----------------------------------


def unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def axial_frame(axis):
    """Two unit vectors orthogonal to ``axis`` (independent of refraction._local_basis)."""
    axis = unit(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    e1 = unit(np.cross(axis, helper))
    return e1, np.cross(axis, e1)


def radial(x, p, a):
    """Radial vector of points ``x`` from the axis line (p, a)."""
    w = np.asarray(x) - p
    return w - (w @ a)[..., None] * a


def sin_angle(d, n):
    return np.linalg.norm(np.cross(d, n), axis=-1)


def camera_at(theta, *, distance=CAM_DISTANCE, height=0.0, centre=(0.0, 0.0, 0.0), dist=None):
    """A camera at angle ``theta`` about the world y axis looking at ``centre``."""
    centre = np.asarray(centre, dtype=float)
    eye = centre + np.array([distance * np.sin(theta), height, distance * np.cos(theta)])
    return PinholeCamera.look_at(eye=eye, target=centre, f_px=F_PX, size=SIZE, dist=dist)


def specimen_points(rng, n, *, theta_c, axis_point=(0, 0, 0), axis=(0, 1, 0), half=0.6):
    """Points on a 37.5 mm cylinder about the cell axis, facing a camera at ``theta_c``.

    ``theta = atan2(x, z)`` in a frame of the axis close to the world frame.
    """
    a = unit(axis)
    ez = unit(np.array([0.0, 0.0, 1.0]) - a[2] * a)
    ex = np.cross(a, ez)
    th = theta_c + rng.uniform(-half, half, n)
    y = rng.uniform(-60.0, 60.0, n)
    return (
        np.asarray(axis_point, dtype=float)
        + y[:, None] * a
        + R_SPECIMEN * (np.sin(th)[:, None] * ex + np.cos(th)[:, None] * ez)
    )


def miss_distance(p, d, x):
    w = x - p
    return np.linalg.norm(w - np.sum(w * d, axis=-1)[..., None] * d, axis=-1)


# --- the kernels ---------------------------------------------------------------------


def test_refract_obeys_snell_and_flags_tir(rng):
    d = unit(rng.normal(size=(500, 3)))
    n = unit(rng.normal(size=(500, 3)))
    n = np.where((np.sum(n * d, -1) > 0)[:, None], -n, n)  # normal faces the ray
    for n1, n2 in [(1.0, 1.49), (1.49, 1.33), (1.33, 1.0)]:
        t, tir = _refract(d, n, n1 / n2)
        sin_i = sin_angle(d, n)
        expect_tir = n1 * sin_i > n2
        assert_array_equal(tir, expect_tir)
        ok = ~tir
        assert_allclose(np.linalg.norm(t[ok], axis=-1), 1.0, rtol=0, atol=1e-14)
        assert_allclose(n2 * sin_angle(t[ok], n[ok]), n1 * sin_i[ok], rtol=0, atol=1e-13)
        # coplanar with d and n, and transmitted (forward, through the surface)
        assert_allclose(np.linalg.det(np.stack([d, n, t], -2)[ok]), 0, rtol=0, atol=1e-13)
        assert np.all(np.sum(t[ok] * n[ok], -1) < 0)
        # angle from the closed form asin(n1 sin i / n2)
        theta_t = np.arcsin(n1 * sin_i[ok] / n2)
        assert_allclose(np.arccos(-np.sum(t[ok] * n[ok], -1)), theta_t, rtol=0, atol=1e-7)


def test_intersect_cylinder_free_axis(rng):
    p = np.array([3.0, -5.0, 2.0])
    a = unit([0.1, 1.0, -0.2])
    o = p + 300.0 * unit(rng.normal(size=(400, 3)) * [1, 0.2, 1])
    d = unit(p + rng.normal(scale=60.0, size=(400, 3)) - o) * rng.uniform(0.5, 3.0, (400, 1))
    s = _intersect_cylinder(o, d, p, a, 100.0)
    hit = np.isfinite(s)
    assert 50 < hit.sum() < 400
    x = o + s[:, None] * d
    assert_allclose(np.linalg.norm(radial(x[hit], p, a), axis=-1), 100.0, rtol=0, atol=1e-10)
    # the entering root: just before it the ray is still outside
    before = o + (s - 1e-3)[:, None] * d
    assert np.all(np.linalg.norm(radial(before[hit], p, a), axis=-1) > 100.0)
    # misses: the closest approach of the line to the axis is beyond the radius
    closest = []
    for oi, di in zip(o[~hit], d[~hit], strict=True):
        ts = np.linspace(0, 1000, 20001)
        closest.append(np.linalg.norm(radial(oi + ts[:, None] * di, p, a), axis=-1).min())
    assert np.min(closest) > 100.0 - 1e-6
    # rays moving away and rays parallel to the axis miss
    assert np.isnan(_intersect_cylinder(o[:5], -d[:5], p, a, 100.0)).all()
    assert np.isnan(_intersect_cylinder(o[:5], np.broadcast_to(a, (5, 3)), p, a, 100.0)).all()


def test_intersect_plane(rng):
    point = np.array([1.0, 2.0, 3.0])
    normal = unit([0.2, -0.1, 1.0])
    o = rng.normal(scale=50.0, size=(100, 3)) + 200.0 * normal
    d = -normal + rng.normal(scale=0.3, size=(100, 3))
    s = _intersect_plane(o, d, point, normal)
    x = o + s[:, None] * d
    assert_allclose((x - point) @ normal, 0.0, rtol=0, atol=1e-10)
    assert np.isnan(_intersect_plane(o, -d, point, normal)).all()


@pytest.mark.parametrize("along", [1, 2])
def test_local_basis_is_a_rotation(rng, along):
    for axis in [*unit(rng.normal(size=(20, 3))), np.eye(3)[along], np.eye(3)[(along + 1) % 3]]:
        B = _local_basis(axis, along)
        assert_allclose(B @ B.T, np.eye(3), rtol=0, atol=1e-14)
        assert np.linalg.det(B) == pytest.approx(1.0, abs=1e-14)
        assert_allclose(B[along], axis, rtol=0, atol=0)
    assert_array_equal(_local_basis(np.eye(3)[along], along), np.eye(3))


# --- RefractiveCell.trace -----------------------------------------------------------


def check_path(cell, o, d0, p2, d2):
    """Snell at both surfaces and the two invariants, from the outputs alone."""
    pa = np.asarray(cell.axis_point)
    a = np.asarray(cell.axis_direction)
    # entry point by an independent kernel and the wall ray from the two points
    s1 = _intersect_cylinder(o, d0, pa, a, cell.outer_radius)
    p1 = o + s1[:, None] * d0
    d1 = unit(p2 - p1)
    n1 = unit(radial(p1, pa, a))
    n2 = unit(radial(p2, pa, a))
    assert_allclose(np.linalg.norm(radial(p2, pa, a), axis=-1), cell.inner_radius, atol=1e-9)
    # Snell: n sin(theta) equal across each surface, rays coplanar with the normal
    assert_allclose(
        cell.n_air * sin_angle(d0, n1), cell.n_wall * sin_angle(d1, n1), rtol=0, atol=1e-10
    )
    assert_allclose(
        cell.n_wall * sin_angle(d1, n2), cell.n_water * sin_angle(d2, n2), rtol=0, atol=1e-10
    )
    assert_allclose(np.linalg.det(np.stack([d0, n1, d1], -2)), 0, rtol=0, atol=1e-10)
    assert_allclose(np.linalg.det(np.stack([d1, n2, d2], -2)), 0, rtol=0, atol=1e-10)
    assert np.all(np.sum(d1 * n1, -1) < 0) and np.all(np.sum(d2 * n2, -1) < 0)
    # invariants along the whole path: n d_axial and n (r x d)_axial
    assert_allclose(cell.n_water * (d2 @ a), cell.n_air * (d0 @ a), rtol=0, atol=1e-12)
    m0 = cell.n_air * (np.cross(o - pa, d0) @ a)
    m2 = cell.n_water * (np.cross(p2 - pa, d2) @ a)
    assert_allclose(m2, m0, rtol=0, atol=1e-9)


def test_trace_paper_geometry_snell_and_invariants(rng):
    cell = RefractiveCell()
    cam = camera_at(np.deg2rad(22.5))
    uv = rng.uniform([0, 0], SIZE, size=(2000, 2))
    o, d0 = cam.rays(uv)
    p2, d2, status = cell.trace_pixels(cam, uv)
    assert status.dtype == np.int8
    ok = status == RAY.ok
    assert ok.all()  # the whole image sees through the wall into the water
    assert_allclose(np.linalg.norm(d2, axis=-1), 1.0, rtol=0, atol=1e-14)
    check_path(cell, o, d0, p2, d2)
    # NaN pixels are flagged, not traced
    _, _, st_nan = cell.trace_pixels(cam, [[np.nan, 10.0], [100.0, 200.0]])
    assert_array_equal(st_nan, [RAY.invalid_input, RAY.ok])
    # the same through trace() with non-unit directions
    p2b, d2b, _ = cell.trace(o, 7.5 * d0)
    assert_allclose(p2b, p2, rtol=0, atol=1e-12)
    assert_allclose(d2b, d2, rtol=0, atol=1e-15)


@settings(max_examples=25, deadline=None)
@given(
    tilt=st.floats(0.0, 0.25),
    azimuth=st.floats(0.0, 2 * np.pi),
    offset=st.tuples(*[st.floats(-15.0, 15.0)] * 3),
    theta=st.floats(-np.pi, np.pi),
    seed=st.integers(0, 2**32 - 1),
)
def test_trace_tilted_offcentre_axis(tilt, azimuth, offset, theta, seed):
    rng = np.random.default_rng(seed)
    axis = [np.sin(tilt) * np.cos(azimuth), np.cos(tilt), np.sin(tilt) * np.sin(azimuth)]
    cell = RefractiveCell(axis_point=offset, axis_direction=axis)
    cam = camera_at(theta, centre=offset)
    uv = rng.uniform([0, 0], SIZE, size=(300, 2))
    o, d0 = cam.rays(uv)
    p2, d2, status = cell.trace(o, d0)
    ok = status == RAY.ok
    assert ok.mean() > 0.9
    check_path(cell, o[ok], d0[ok], p2[ok], d2[ok])


def test_equal_indices_give_the_straight_ray(rng):
    cell = RefractiveCell(n_air=1.2, n_wall=1.2, n_water=1.2, axis_direction=(0.05, 1, 0))
    cam = camera_at(0.7)
    o, d0 = cam.rays(rng.uniform([0, 0], SIZE, size=(500, 2)))
    p2, d2, status = cell.trace(o, d0)
    assert (status == RAY.ok).all()
    assert_allclose(d2, d0, rtol=0, atol=1e-14)
    assert_allclose(miss_distance(o, d0, p2), 0.0, rtol=0, atol=1e-10)
    assert np.all(np.sum((p2 - o) * d0, -1) > 0)


def test_trace_flags_misses_and_total_internal_reflection():
    cell = RefractiveCell()
    o = np.array([0.0, 0.0, 400.0])
    # horizontal rays along -z at impact parameter b (distance of the line from the axis)
    b = np.array([0.0, 50.0, 132.9, 133.1, 200.0])
    origins = np.stack([b, np.zeros_like(b), np.full_like(b, 400.0)], -1)
    p, d, status = cell.trace(origins, [0.0, 0.0, -1.0])
    assert_array_equal(status, [RAY.ok, RAY.ok, RAY.ok, RAY.missed_cell, RAY.missed_cell])
    assert np.isnan(p[3:]).all() and np.isnan(d[3:]).all()
    assert np.isfinite(p[:3]).all()
    # pointing away, starting inside the cell, NaN or zero direction
    p, d, status = cell.trace(
        [o, [0.0, 0.0, 50.0], o, o], [[0, 0, 1.0], [0, 0, -1.0], [np.nan, 0, -1], [0, 0, 0]]
    )
    assert_array_equal(
        status, [RAY.missed_cell, RAY.missed_cell, RAY.invalid_input, RAY.invalid_input]
    )
    assert np.isnan(p).all() and np.isnan(d).all()
    # through the wall only: with n_wall = n_air, 115 < b < 133 misses the inner cylinder
    glassless = dataclasses.replace(cell, n_wall=1.0)
    _, _, status = glassless.trace([[125.0, 0, 400], [110.0, 0, 400]], [0, 0, -1.0])
    assert_array_equal(status, [RAY.missed_cell, RAY.ok])
    # TIR at the inner surface of an air-filled cell: n_wall sin(i) = b / r_in > 1
    dry = dataclasses.replace(cell, n_water=1.0)
    p, d, status = dry.trace([[120.0, 0, 400], [114.0, 0, 400]], [0, 0, -1.0])
    assert_array_equal(status, [RAY.total_internal_reflection, RAY.ok])
    assert np.isnan(p[0]).all() and np.isfinite(p[1]).all()


def test_trace_broadcasts_and_keeps_shapes(rng):
    cell = RefractiveCell()
    d = unit(np.array([0.0, 0.0, -1.0]) + rng.normal(scale=0.1, size=(4, 5, 3)))
    p, t, status = cell.trace([0.0, 10.0, 300.0], d)
    assert p.shape == (4, 5, 3) and t.shape == (4, 5, 3) and status.shape == (4, 5)
    p1, t1, s1 = cell.trace(np.broadcast_to([0.0, 10.0, 300.0], (20, 3)), d.reshape(20, 3))
    assert_array_equal(p.reshape(20, 3), p1)
    assert_array_equal(t.reshape(20, 3), t1)
    assert_array_equal(status.reshape(20), s1)
    with pytest.raises(ValueError, match="directions"):
        cell.trace([0.0, 0.0, 300.0], [[1.0, 0.0]])


# --- RefractiveCell.project ---------------------------------------------------------


@pytest.mark.parametrize("distortion", [None, (-0.08, 0.05, 2e-4, -3e-4, 0.0)])
def test_project_round_trip_paper_geometry(rng, distortion):
    cell = RefractiveCell()
    theta_c = np.deg2rad(22.5)
    cam = camera_at(theta_c, dist=distortion)
    X = specimen_points(rng, 3000, theta_c=theta_c)
    uv, status = cell.project(cam, X)
    assert (status == RAY.ok).all()
    # through the wall the image is displaced by tens to hundreds of pixels
    assert np.nanmax(np.linalg.norm(uv - cam.project(X), axis=-1)) > 50.0
    p, d, st_ = cell.trace_pixels(cam, uv)
    assert (st_ == RAY.ok).all()
    assert_allclose(miss_distance(p, d, X), 0.0, rtol=0, atol=1e-6)
    # the point lies ahead on the water ray
    assert np.all(np.sum((X - p) * d, -1) > 0)


@settings(max_examples=20, deadline=None)
@given(
    tilt=st.floats(0.0, 0.2),
    azimuth=st.floats(0.0, 2 * np.pi),
    offset=st.tuples(st.floats(-10.0, 10.0), st.floats(-10.0, 10.0), st.floats(-10.0, 10.0)),
    theta=st.floats(-np.pi, np.pi),
    seed=st.integers(0, 2**32 - 1),
)
def test_project_round_trip_tilted_axis(tilt, azimuth, offset, theta, seed):
    rng = np.random.default_rng(seed)
    axis = [np.sin(tilt) * np.cos(azimuth), np.cos(tilt), np.sin(tilt) * np.sin(azimuth)]
    cell = RefractiveCell(axis_point=offset, axis_direction=axis)
    cam = camera_at(theta, centre=offset)
    # points inside the water, within ~40 mm of the axis, in front of the axis
    X = np.asarray(offset) + rng.uniform(-40, 40, size=(200, 3))
    uv, status = cell.project(cam, X)
    assert (status == RAY.ok).all()
    p, d, _ = cell.trace_pixels(cam, uv)
    assert_allclose(miss_distance(p, d, X), 0.0, rtol=0, atol=1e-6)


def fermat_pixel(cell, cam, X):
    """Pixel of X by minimising the optical path over the two surface points."""
    pa = np.asarray(cell.axis_point)
    a = np.asarray(cell.axis_direction)
    e1, e2 = axial_frame(a)
    C = cam.center
    na, nw, nq = cell.n_air, cell.n_wall, cell.n_water
    ro, ri = cell.outer_radius, cell.inner_radius

    def point(r, arc, y):
        phi = arc / r
        return pa + y * a + r * (np.cos(phi) * e1 + np.sin(phi) * e2), phi

    def opl(q):
        p1, phi1 = point(ro, q[0], q[1])
        p2, phi2 = point(ri, q[2], q[3])
        v0, v1, v2 = p1 - C, p2 - p1, X - p2
        l0, l1, l2 = (np.linalg.norm(v) for v in (v0, v1, v2))
        f = na * l0 + nw * l1 + nq * l2
        g1 = na * v0 / l0 - nw * v1 / l1  # dOPL/dP1
        g2 = nw * v1 / l1 - nq * v2 / l2  # dOPL/dP2
        t1 = -np.sin(phi1) * e1 + np.cos(phi1) * e2  # d P / d arc
        t2 = -np.sin(phi2) * e1 + np.cos(phi2) * e2
        return f, np.array([g1 @ t1, g1 @ a, g2 @ t2, g2 @ a])

    def start(r):
        # where the straight line C -> X crosses the cylinder (closest crossing to C)
        ts = np.linspace(0.0, 1.0, 200001)
        line = C + ts[:, None] * (X - C)
        rad = np.linalg.norm(radial(line, pa, a), axis=-1)
        q = line[np.argmax(rad < r)] - pa
        return r * np.arctan2(q @ e2, q @ e1), q @ a

    q0 = np.array([*start(ro), *start(ri)])
    res = minimize(opl, q0, jac=True, method="BFGS", options={"gtol": 1e-12, "maxiter": 500})
    # BFGS stalls near 1e-8 (the path length has ~1e-13 resolution); polish the
    # stationarity condition grad OPL = 0 with a root finder
    sol = root(lambda q: opl(q)[1], res.x, method="hybr", options={"xtol": 1e-15})
    assert np.abs(opl(sol.x)[1]).max() < 1e-11, sol
    assert opl(sol.x)[0] <= res.fun + 1e-9  # still the minimum
    p1, _ = point(ro, sol.x[0], sol.x[1])
    return cam.project(p1)


@pytest.mark.parametrize(
    ("axis_point", "axis_direction"),
    [((0, 0, 0), (0, 1, 0)), ((4.0, -3.0, 6.0), (0.08, 1.0, -0.05))],
)
def test_project_agrees_with_fermat(rng, axis_point, axis_direction):
    cell = RefractiveCell(axis_point=axis_point, axis_direction=axis_direction)
    theta_c = np.deg2rad(-22.5)
    cam = camera_at(theta_c, centre=axis_point)
    X = specimen_points(rng, 8, theta_c=theta_c, axis_point=axis_point, axis=axis_direction)
    uv, status = cell.project(cam, X)
    assert (status == RAY.ok).all()
    ref = np.array([fermat_pixel(cell, cam, x) for x in X])
    assert_allclose(uv, ref, rtol=0, atol=1e-4)


def test_project_flags(rng):
    cell = RefractiveCell()
    cam = camera_at(0.3)
    X = np.array(
        [
            [0.0, 0.0, 30.0],  # ok
            [0.0, 0.0, 120.0],  # in the wall: outside the inner radius
            [0.0, 0.0, 150.0],  # in the air
            [np.nan, 0.0, 0.0],  # missing
        ]
    )
    uv, status = cell.project(cam, X)
    assert_array_equal(status, [RAY.ok, RAY.missed_cell, RAY.missed_cell, RAY.invalid_input])
    assert np.isfinite(uv[0]).all() and np.isnan(uv[1:]).all()
    # one iteration cannot reach 1e-6 px from the pinhole guess
    uv1, status1 = cell.project(cam, specimen_points(rng, 5, theta_c=0.3), max_iter=1)
    assert (status1 == RAY.not_converged).all() and np.isnan(uv1).all()
    with pytest.raises(GeometryError, match="inside the cell"):
        cell.project(camera_at(0.0, distance=100.0), X)
    with pytest.raises(ValueError, match="tol"):
        cell.project(cam, X, tol=0.0)


def test_project_keeps_shapes_and_empty_input(rng):
    cell = RefractiveCell()
    cam = camera_at(0.0)
    X = specimen_points(rng, 12, theta_c=0.0).reshape(3, 4, 3)
    uv, status = cell.project(cam, X)
    assert uv.shape == (3, 4, 2) and status.shape == (3, 4)
    uv_flat, _ = cell.project(cam, X.reshape(12, 3))
    assert_allclose(uv.reshape(12, 2), uv_flat, rtol=0, atol=1e-9)
    uv0, st0 = cell.project(cam, np.empty((0, 3)))
    assert uv0.shape == (0, 2) and st0.shape == (0,)


# --- RefractiveCell as a value object ------------------------------------------------


def test_cell_validation_and_replace():
    cell = RefractiveCell(axis_direction=(0, 2.0, 0))
    assert cell.axis_direction == (0.0, 1.0, 0.0)
    assert cell == RefractiveCell() and hash(cell) == hash(RefractiveCell())
    assert cell.wall_thickness == pytest.approx(18.0)
    wider = dataclasses.replace(cell, outer_radius=133.5, inner_radius=115.4)
    assert wider.inner_radius == 115.4
    tilted = dataclasses.replace(cell, axis_direction=(0, 0, 3.0))
    assert tilted.axis_direction == (0.0, 0.0, 1.0)
    assert RefractiveCell.from_dict(json.loads(json.dumps(cell.to_dict()))) == cell
    with pytest.raises(ValueError, match="inner_radius"):
        RefractiveCell(inner_radius=140.0)
    with pytest.raises(ValueError, match="n_wall"):
        RefractiveCell(n_wall=0.9)
    with pytest.raises(ValueError, match="n_water"):
        RefractiveCell(n_water=float("nan"))
    with pytest.raises(ValueError, match="axis_direction"):
        RefractiveCell(axis_direction=(0, 0, 0))
    with pytest.raises(ValueError, match="axis_point"):
        RefractiveCell(axis_point=(0, np.inf, 0))
    with pytest.raises(ValueError, match="outer_radius"):
        RefractiveCell(outer_radius=-1.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cell.n_water = 1.0  # type: ignore[misc]


# --- FlatWindow ---------------------------------------------------------------------


def window_camera(normal, *, height=300.0, look=(20.0, -10.0)):
    """A camera on the air side of a window through the origin with ``normal``."""
    normal = unit(normal)
    e1, e2 = axial_frame(normal)
    target = look[0] * e1 + look[1] * e2 - 60.0 * normal
    eye = height * normal + 15.0 * e1
    up = e2 if abs(e2 @ unit(target - eye)) < 0.9 else e1
    return PinholeCamera.look_at(eye=eye, target=target, up=up, f_px=F_PX, size=SIZE)


@pytest.mark.parametrize(
    ("thickness", "n_glass", "normal"),
    [(0.0, 1.49, (0, 0, 1)), (12.0, 1.0, (0, 0, 1)), (12.0, 1.49, (0.2, -0.3, 1.0))],
)
def test_flat_window_matches_closed_form(rng, thickness, n_glass, normal):
    """Build X from a chosen entry point with asin() angles; project() must find it."""
    win = FlatWindow(point=(0, 0, 0), normal=normal, thickness=thickness, n_glass=n_glass)
    nrm = unit(normal)
    cam = window_camera(normal)
    C = cam.center
    e1, e2 = axial_frame(nrm)
    P1 = rng.uniform(-80, 80, (50, 1)) * e1 + rng.uniform(-80, 80, (50, 1)) * e2
    inc = unit(P1 - C)
    sin_a = sin_angle(inc, nrm)
    tangential = unit(inc - (inc @ nrm)[:, None] * nrm)
    th_g = np.arcsin(win.n_air * sin_a / win.n_glass)
    th_w = np.arcsin(win.n_air * sin_a / win.n_water)
    depth = rng.uniform(5.0, 150.0, 50)
    shift = thickness * np.tan(th_g) + depth * np.tan(th_w)
    X = P1 + shift[:, None] * tangential - (thickness + depth)[:, None] * nrm
    uv, status = win.project(cam, X)
    assert (status == RAY.ok).all()
    assert_allclose(uv, cam.project(P1), rtol=0, atol=1e-6)
    # and the traced rays pass through X
    p, d, _ = win.trace_pixels(cam, uv)
    assert_allclose(miss_distance(p, d, X), 0.0, rtol=0, atol=1e-6)


@settings(max_examples=25, deadline=None)
@given(
    normal=st.tuples(st.floats(-0.4, 0.4), st.floats(-0.4, 0.4)),
    thickness=st.floats(0.0, 30.0),
    n_glass=st.floats(1.0, 1.9),
    n_water=st.floats(1.0, 1.6),
    seed=st.integers(0, 2**32 - 1),
)
def test_flat_window_round_trip(normal, thickness, n_glass, n_water, seed):
    rng = np.random.default_rng(seed)
    nrm = unit([normal[0], normal[1], 1.0])
    win = FlatWindow(
        point=(3.0, -2.0, 1.0), normal=nrm, thickness=thickness, n_glass=n_glass, n_water=n_water
    )
    cam = window_camera(nrm)
    e1, e2 = axial_frame(nrm)
    X = (
        np.asarray(win.point)
        + rng.uniform(-60, 60, (100, 1)) * e1
        + rng.uniform(-60, 60, (100, 1)) * e2
        - (thickness + rng.uniform(1.0, 150.0, (100, 1))) * nrm
    )
    uv, status = win.project(cam, X)
    assert (status == RAY.ok).all()
    p, d, _ = win.trace_pixels(cam, uv)
    assert_allclose(miss_distance(p, d, X), 0.0, rtol=0, atol=1e-6)


def test_flat_window_apparent_depth():
    """Near the normal, a point at depth D looks like one at D n_air / n_water in air."""
    win = FlatWindow(point=(0, 0, 0), normal=(0, 0, 1), thickness=0.0)
    H, D = 250.0, 80.0
    cam = PinholeCamera.look_at(eye=(0, 0, H), target=(0, 0, 0), f_px=F_PX, size=SIZE)
    delta = np.array([[0.05, 0.0], [0.0, -0.08], [0.03, 0.04]])
    X = np.column_stack([delta, np.full(3, -D)])
    apparent = np.column_stack([delta, np.full(3, -D * win.n_air / win.n_water)])
    uv, status = win.project(cam, X)
    assert (status == RAY.ok).all()
    # paraxial error ~ f theta^3 with theta ~ 3e-4: < 1e-7 px
    assert_allclose(uv, cam.project(apparent), rtol=0, atol=1e-6)


def test_flat_window_snell_per_surface(rng):
    win = FlatWindow(point=(5, -3, 10), normal=(0.1, 0.0, 1.0), thickness=8.0)
    cam = window_camera(win.normal, height=250.0)
    o, d0 = cam.rays(rng.uniform([0, 0], SIZE, size=(500, 2)))
    p2, d2, status = win.trace(o, d0)
    assert (status == RAY.ok).all()
    nrm = np.asarray(win.normal)
    pt = np.asarray(win.point)
    assert_allclose((p2 - pt) @ nrm, -win.thickness, rtol=0, atol=1e-10)
    p1 = o + _intersect_plane(o, d0, pt, nrm)[:, None] * d0
    d1 = unit(p2 - p1)
    n = np.broadcast_to(nrm, d0.shape)
    assert_allclose(win.n_air * sin_angle(d0, n), win.n_glass * sin_angle(d1, n), atol=1e-10)
    assert_allclose(win.n_glass * sin_angle(d1, n), win.n_water * sin_angle(d2, n), atol=1e-10)
    assert_allclose(np.linalg.det(np.stack([d0, n, d2], -2)), 0, rtol=0, atol=1e-12)
    assert_allclose(np.linalg.det(np.stack([d0, n, d1], -2)), 0, rtol=0, atol=1e-10)


def test_flat_window_flags():
    win = FlatWindow(point=(0, 0, 0), normal=(0, 0, 1), thickness=5.0)
    o = [0.0, 0.0, 100.0]
    p, d, status = win.trace(
        [o, o, o, [0, 0, -10.0]], [[0, 0.1, -1], [0, 0.1, 1], [1, 0, 0], [0, 0, -1]]
    )
    assert_array_equal(status, [RAY.ok, RAY.missed_cell, RAY.missed_cell, RAY.missed_cell])
    assert np.isnan(p[1:]).all() and np.isnan(d[1:]).all()
    # TIR at the glass -> "water" surface when the outer medium is denser
    dense = dataclasses.replace(win, n_air=1.33, n_water=1.0)
    steep, shallow = unit([1.5, 0, -1.0]), unit([0.3, 0, -1.0])  # 1.33 sin = 1.11, 0.38
    _, _, status = dense.trace([o, o], [steep, shallow])
    assert_array_equal(status, [RAY.total_internal_reflection, RAY.ok])
    cam = window_camera((0, 0, 1))
    uv, status = win.project(cam, [[0, 0, -20.0], [0, 0, -2.0], [0, 0, 10.0]])
    assert_array_equal(status, [RAY.ok, RAY.missed_cell, RAY.missed_cell])
    assert np.isfinite(uv[0]).all() and np.isnan(uv[1:]).all()
    below = PinholeCamera.look_at(eye=(0, 0, -50), target=(0, 0, -100), f_px=F_PX, size=SIZE)
    with pytest.raises(GeometryError, match="air side"):
        win.project(below, [[0, 0, -80.0]])
    with pytest.raises(ValueError, match="thickness"):
        FlatWindow(thickness=-1.0)
    with pytest.raises(ValueError, match="n_glass"):
        FlatWindow(n_glass=0.5)
    assert FlatWindow.from_dict(json.loads(json.dumps(win.to_dict()))) == win


def test_flat_window_agrees_with_openptv(rng):
    """OpenPTV's multimedia model (Maas), same set-up: liboptv iterates to 1e-3 mm."""
    pytest.importorskip("optv")
    from optv.calibration import Calibration
    from optv.imgcoord import flat_image_coordinates
    from optv.parameters import MultimediaParams

    cc, d0 = 60.0, 8.0  # principal distance (mm on the sensor), glass thickness
    for pos, angles, glass in [
        ((0.0, 0.0, 400.0), (0.0, 0.0, 0.0), (0.0, 0.0, 50.0)),
        ((30.0, -20.0, 420.0), (0.05, -0.08, 0.1), (0.0, 0.0, 40.0)),
        ((80.0, 10.0, 380.0), (0.02, 0.2, -0.05), (3.0, -2.0, 45.0)),
    ]:
        cal = Calibration()
        cal.set_pos(np.array(pos))
        cal.set_angles(np.array(angles))
        cal.set_primary_point(np.array([0.0, 0.0, cc]))
        cal.set_radial_distortion(np.zeros(3))
        cal.set_decentering(np.zeros(2))
        cal.set_affine_trans(np.array([1.0, 0.0]))
        cal.set_glass_vec(np.array(glass))
        mm = MultimediaParams(n1=1.0, n2=[1.49], n3=1.33, d=[d0])
        X = np.column_stack(
            [rng.uniform(-60, 60, 30), rng.uniform(-60, 60, 30), rng.uniform(-120, 20, 30)]
        )
        xy = flat_image_coordinates(X, cal, mm)
        # optv: x = -cc q_x / q_z with q = dm^T (X - X0); ours: v down, z forward
        R = np.diag([1.0, -1.0, -1.0]) @ cal.get_rotation_matrix().T
        cam = PinholeCamera(fx=cc, fy=cc, cx=0.0, cy=0.0, R=R, t=-R @ np.asarray(pos))
        g = np.asarray(glass)
        # optv: water-side glass surface at |G| along G, air side |G| + d0 further out
        win = FlatWindow(point=(np.linalg.norm(g) + d0) * unit(g), normal=unit(g), thickness=d0)
        uv, status = win.project(cam, X)
        assert (status == RAY.ok).all()
        # 1e-3 mm at the object, seen from ~450 mm with cc = 60 mm: ~1.3e-4 mm on the sensor
        assert_allclose(uv * [1.0, -1.0], xy, rtol=0, atol=2e-4)
        # and far from the straight (air) projection
        assert np.abs(cam.project(X) * [1, -1] - xy).max() > 0.1
