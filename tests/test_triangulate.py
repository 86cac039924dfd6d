"""triangulate: exact recovery, missing views, parallel rays, OpenCV, through a cell.

Ground truth: the points we project (with the camera model or the refraction
model), closed-form ray geometry, and cv2.triangulatePoints.
"""

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from scipy.spatial.transform import Rotation

from stereotriax.camera import PinholeCamera
from stereotriax.triangulate import Triangulation, triangulate
from stereotriax.vocabulary import STATUS

FLAGS = STATUS["triangulation"]
DIST = np.array([-0.08, 0.02, 3e-4, -2e-4, 0.0])


def ring_cameras(n, *, radius=250.0, dist_on=(1,)):
    """Cameras on a horizontal ring around the y axis, 45 degrees apart, looking in."""
    angles = np.deg2rad([-22.5, 22.5, 67.5, -67.5])[:n]
    return [
        PinholeCamera.look_at(
            eye=(radius * np.sin(a), 15.0 * (-1) ** i, radius * np.cos(a)),
            target=(0.0, 0.0, 0.0),
            f_px=3600.0,
            size=(3648, 4864),
            dist=DIST if i in dist_on else None,
        )
        for i, a in enumerate(angles)
    ]


def specimen_points(rng, n, *, radius=37.5):
    """Points on the front of a cylinder of ``radius`` about the y axis (mm)."""
    th = rng.uniform(-0.6, 0.6, n)
    y = rng.uniform(-70.0, 70.0, n)
    r = radius + rng.uniform(-2.0, 2.0, n)
    return np.column_stack([r * np.sin(th), y, r * np.cos(th)])


@pytest.mark.parametrize("n_cams", [2, 3, 4])
@pytest.mark.parametrize("refine", [False, True])
def test_exact_projections_triangulate_back(rng, n_cams, refine):
    cams = ring_cameras(n_cams)
    X = specimen_points(rng, 400)
    uv = np.stack([c.project(X) for c in cams])
    out = triangulate(cams, uv, refine=refine)
    assert isinstance(out, Triangulation)
    assert np.all(out.status == FLAGS.ok)
    assert_allclose(out.points, X, rtol=0, atol=1e-6)  # mm
    assert np.all(out.n_views == n_cams)
    assert out.miss_distance.max() < 1e-6
    assert out.status.dtype == np.int8


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_cams=st.integers(2, 5),
    distance=st.floats(150.0, 1500.0),
    spread_deg=st.floats(10.0, 120.0),
)
def test_property_random_rigs_recover_points(seed, n_cams, distance, spread_deg):
    # random camera poses around a random cloud: any rig whose rays are not parallel
    # gives the points back from exact pixels (linear and refined)
    rng = np.random.default_rng(seed)
    centre = rng.uniform(-50, 50, 3)
    axis = Rotation.random(random_state=rng)
    cams = []
    for k in range(n_cams):
        a = np.deg2rad(spread_deg) * (k / max(n_cams - 1, 1) - 0.5)
        eye = centre + axis.apply(distance * np.array([np.sin(a), 0.1 * k, np.cos(a)]))
        up = axis.apply([0.0, 1.0, 0.0])
        dist = DIST if k % 2 else None
        cams.append(
            PinholeCamera.look_at(
                eye=eye, target=centre, up=up, f_px=rng.uniform(1000, 6000), size=(4000, 3000),
                dist=dist,
            )
        )  # fmt: skip
    X = centre + rng.uniform(-0.1, 0.1, (50, 3)) * distance
    uv = np.stack([c.project(X) for c in cams])
    assert np.isfinite(uv).all()
    for refine in (False, True):
        out = triangulate(cams, uv, refine=refine)
        assert np.all(out.status == FLAGS.ok)
        assert_allclose(out.points, X, rtol=0, atol=1e-6)


def test_shapes_broadcast(rng):
    cams = ring_cameras(2)
    X = specimen_points(rng, 12).reshape(3, 4, 3)
    uv = np.stack([c.project(X) for c in cams])
    out = triangulate(cams, uv)
    assert out.points.shape == (3, 4, 3)
    assert out.miss_distance.shape == out.n_views.shape == out.status.shape == (3, 4)
    assert_allclose(out.points, X, rtol=0, atol=1e-6)


def test_missing_views_are_skipped(rng):
    cams = ring_cameras(3)
    X = specimen_points(rng, 30)
    uv = np.stack([c.project(X) for c in cams])
    uv[0, :10] = np.nan  # one view missing: two remain
    uv[1, 5:10, 0] = np.nan  # and a second one for 5 of them: only one remains
    out = triangulate(cams, uv)
    assert_allclose(out.n_views, [2] * 5 + [1] * 5 + [3] * 20)
    assert np.all(out.status[5:10] == FLAGS.too_few_views)
    assert np.isnan(out.points[5:10]).all() and np.isnan(out.miss_distance[5:10]).all()
    ok = np.r_[0:5, 10:30]
    assert np.all(out.status[ok] == FLAGS.ok)
    assert_allclose(out.points[ok], X[ok], rtol=0, atol=1e-6)


def test_many_points_across_chunks(rng):
    cams = ring_cameras(3)
    X = specimen_points(rng, 20_000)  # more than one internal chunk of 8192
    uv = np.stack([c.project(X) for c in cams])
    drop = rng.random((3, 20_000)) < 0.3
    uv[drop] = np.nan
    out = triangulate(cams, uv)
    assert_allclose(out.n_views, 3 - drop.sum(axis=0))
    ok = out.n_views >= 2
    assert np.all(out.status[ok] == FLAGS.ok)
    assert np.all(out.status[~ok] == FLAGS.too_few_views)
    assert_allclose(out.points[ok], X[ok], rtol=0, atol=1e-6)


def test_parallel_rays_are_flagged(rng):
    a = PinholeCamera.look_at(eye=(0, 0, 250.0), target=(0, 0, 0), f_px=3600, size=(3648, 4864))
    b = PinholeCamera.look_at(eye=(1e-3, 0, 250.0), target=(0, 0, 0), f_px=3600, size=(3648, 4864))
    X = specimen_points(rng, 10)
    uv = np.stack([a.project(X), b.project(X)])
    out = triangulate([a, b], uv)
    assert np.all(out.status == FLAGS.parallel_rays)  # 1 um baseline: 4e-6 rad
    assert np.isnan(out.points).all()
    # a wide pair is fine, and min_angle is honoured
    c = ring_cameras(2)
    uv = np.stack([cam.project(X) for cam in c])
    assert np.all(triangulate(c, uv).status == FLAGS.ok)
    assert np.all(triangulate(c, uv, min_angle=60.0).status == FLAGS.parallel_rays)


def test_agrees_with_opencv_two_views(rng):
    cams = ring_cameras(2, dist_on=())
    X = specimen_points(rng, 500)
    exact = np.stack([c.project(X) for c in cams])
    h = cv2.triangulatePoints(cams[0].P, cams[1].P, exact[0].T.copy(), exact[1].T.copy())
    ref = (h[:3] / h[3]).T
    assert_allclose(triangulate(cams, exact).points, ref, rtol=0, atol=1e-6)
    # with 0.1 px noise both linear estimators err by ~0.05 mm; they weight the four
    # equations slightly differently, so they agree to a small fraction of that error
    noisy = exact + rng.normal(0.0, 0.1, exact.shape)
    h = cv2.triangulatePoints(cams[0].P, cams[1].P, noisy[0].T.copy(), noisy[1].T.copy())
    ref = (h[:3] / h[3]).T
    got = triangulate(cams, noisy).points
    err = np.linalg.norm(ref - X, axis=1)
    assert np.median(err) > 5e-3
    assert np.max(np.linalg.norm(got - ref, axis=1)) < 0.05 * np.median(err)
    rms_got = np.sqrt(np.mean(np.sum((got - X) ** 2, axis=1)))
    assert rms_got == pytest.approx(np.sqrt(np.mean(err**2)), rel=0.01)


def test_refine_reduces_reprojection_error(rng):
    cams = ring_cameras(3)
    X = specimen_points(rng, 200)
    uv = np.stack([c.project(X) for c in cams]) + rng.normal(0.0, 0.2, (3, 200, 2))

    def sse(points):
        return sum(np.sum(c.reprojection_error(uv[k], points) ** 2) for k, c in enumerate(cams))

    lin = triangulate(cams, uv)
    opt = triangulate(cams, uv, refine=True)
    assert np.all(opt.status == FLAGS.ok)
    assert sse(opt.points) < sse(lin.points)
    # at the optimum the gradient of the reprojection error vanishes: a small move of
    # any point in any direction cannot reduce its error
    for e in np.eye(3) * 1e-4:
        assert sse(opt.points + e) > sse(opt.points) - 1e-9
        assert sse(opt.points - e) > sse(opt.points) - 1e-9


class _FakeCell:
    """A 'cell' that returns given rays: checks the Eq. 6 path in closed form."""

    def __init__(self, origins, directions, status):
        self.o, self.d, self.s = origins, directions, status

    def trace_pixels(self, camera, uv):
        k = int(uv[0, 0])  # the pixel carries the camera index
        return self.o[k], self.d[k], self.s[k]


def test_ray_least_squares_is_the_midpoint_of_the_common_perpendicular(rng):
    n = 50
    mid = rng.uniform(-30, 30, (n, 3))
    d0 = rng.normal(size=(n, 3))
    d0 /= np.linalg.norm(d0, axis=1, keepdims=True)
    d1 = np.cross(d0, rng.normal(size=(n, 3))) + d0  # some angle to d0
    d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
    perp = np.cross(d0, d1)
    perp /= np.linalg.norm(perp, axis=1, keepdims=True)
    gap = rng.uniform(0.0, 0.2, n)
    # two skew lines whose common perpendicular has its midpoint at `mid`
    c0 = mid + 0.5 * gap[:, None] * perp - 100.0 * d0
    c1 = mid - 0.5 * gap[:, None] * perp - 80.0 * d1
    status = np.zeros((2, n), dtype=np.int8)
    status[1, :3] = STATUS["ray"].total_internal_reflection
    cell = _FakeCell(np.stack([c0, c1]), np.stack([d0, d1]), status)
    cams = ring_cameras(2, dist_on=())
    uv = np.stack([np.zeros((n, 2)), np.ones((n, 2))])
    out = triangulate(cams, uv, cell)
    assert np.all(out.status[:3] == FLAGS.too_few_views)
    assert_allclose(out.points[3:], mid[3:], rtol=0, atol=1e-9)
    assert_allclose(out.miss_distance[3:], gap[3:] / 2, rtol=0, atol=1e-9)  # RMS of gap/2


class _FailingProjectionCell(_FakeCell):
    """Traces rays, but its forward projection never converges."""

    def project(self, camera, xyz):
        xyz = np.asarray(xyz)
        return (
            np.full((*xyz.shape[:-1], 2), np.nan),
            np.full(xyz.shape[:-1], STATUS["ray"].not_converged, dtype=np.int8),
        )


def test_refine_failure_is_flagged_not_silent(rng):
    n = 5
    X = rng.uniform(-10, 10, (n, 3))
    c = np.stack([np.full((n, 3), [-100.0, 0, 200]), np.full((n, 3), [100.0, 0, 200])])
    d = X[None] - c
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    cell = _FailingProjectionCell(c, d, np.zeros((2, n), dtype=np.int8))
    cams = ring_cameras(2, dist_on=())
    uv = np.stack([np.zeros((n, 2)), np.ones((n, 2))])
    plain = triangulate(cams, uv, cell)
    assert_allclose(plain.points, X, rtol=0, atol=1e-9)
    out = triangulate(cams, uv, cell, refine=True)
    assert np.all(out.status == FLAGS.not_converged)
    assert np.isnan(out.points).all()


def test_input_errors():
    cams = ring_cameras(2)
    with pytest.raises(ValueError, match="at least 2 cameras"):
        triangulate(cams[:1], np.zeros((1, 3, 2)))
    with pytest.raises(ValueError, match="N = 2"):
        triangulate(cams, np.zeros((3, 3, 2)))
    with pytest.raises(TypeError, match="PinholeCamera"):
        triangulate([cams[0], "camera"], np.zeros((2, 3, 2)))
    with pytest.raises(ValueError, match="sequence of 2"):
        triangulate(cams, np.zeros((2, 3, 2)), [None])
    with pytest.raises(TypeError, match="trace_pixels"):
        triangulate(cams, np.zeros((2, 3, 2)), object())


# --- through the cell (stereotriax.refraction) --------------------------------------


def cell_cameras(n):
    # the paper's set-up: about 225 mm from the cell wall, 45 degrees apart
    return ring_cameras(n, radius=360.0, dist_on=(1,))


def water_points(rng, n):
    return specimen_points(rng, n)  # the specimen surface, in the water


@pytest.mark.parametrize("n_cams", [2, 3, 4])
@pytest.mark.parametrize("refine", [False, True])
def test_through_refractive_cell(rng, n_cams, refine):
    refraction = pytest.importorskip("stereotriax.refraction")
    cell = refraction.RefractiveCell()
    cams = cell_cameras(n_cams)
    X = water_points(rng, 300)
    uv = []
    for c in cams:
        p, st = cell.project(c, X)
        assert np.all(st == 0)
        uv.append(p)
    uv = np.stack(uv)
    out = triangulate(cams, uv, cell, refine=refine)
    assert np.all(out.status == FLAGS.ok)
    assert_allclose(out.points, X, rtol=0, atol=1e-6)
    assert out.miss_distance.max() < 1e-6
    # the straight (in-air) solution is wrong by millimetres: the cell matters
    naive = triangulate(cams, uv)
    assert np.nanmedian(np.linalg.norm(naive.points - X, axis=1)) > 1.0


def test_through_cell_sequence_and_flat_window(rng):
    refraction = pytest.importorskip("stereotriax.refraction")
    cams = cell_cameras(2)
    X = water_points(rng, 100)
    # one FlatWindow per camera, each facing its camera, 10 mm glass 150 mm from the axis
    windows = [
        refraction.FlatWindow(
            point=tuple(150.0 * c.center / np.linalg.norm(c.center)),
            normal=tuple(c.center / np.linalg.norm(c.center)),
            thickness=10.0,
        )
        for c in cams
    ]
    uv = np.stack([w.project(c, X)[0] for w, c in zip(windows, cams, strict=True)])
    for refine in (False, True):
        out = triangulate(cams, uv, windows, refine=refine)
        assert np.all(out.status == FLAGS.ok)
        assert_allclose(out.points, X, rtol=0, atol=1e-6)


def test_through_cell_missing_views(rng):
    refraction = pytest.importorskip("stereotriax.refraction")
    cell = refraction.RefractiveCell()
    cams = cell_cameras(3)
    X = water_points(rng, 20)
    uv = np.stack([cell.project(c, X)[0] for c in cams])
    uv[2, :5] = np.nan
    uv[1, :3] = np.nan
    out = triangulate(cams, uv, cell, refine=True)
    assert np.all(out.status[:3] == FLAGS.too_few_views)
    assert_allclose(out.n_views, [1] * 3 + [2] * 2 + [3] * 15)
    assert_allclose(out.points[3:], X[3:], rtol=0, atol=1e-6)
