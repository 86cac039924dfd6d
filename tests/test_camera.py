"""PinholeCamera: conventions, projection, rays, DLT calibration, refinement, exchange.

Ground truth comes from the cameras we construct (known K, R, t), from OpenCV on
the same input, or from statistics of the noise we add.
"""

import dataclasses
import json

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from scipy.spatial.transform import Rotation

from stereotriax.camera import CalibrationReport, PinholeCamera, _project_kernel
from stereotriax.errors import CalibrationError, GeometryError

DIST = np.array([-0.12, 0.05, 4e-4, -6e-4, -0.01])  # a plausible compact-camera lens


def random_camera(rng, *, f=3000.0, aspect=1.0, skew=0.0, distance=250.0, dist=None):
    """A camera at a random pose whose centre is ``distance`` from a random target."""
    R = Rotation.random(random_state=rng).as_matrix()
    target = rng.uniform(-20, 20, 3)
    centre = target - distance * R[2]  # optical axis (R[2]) points at the target
    return PinholeCamera(
        fx=f,
        fy=f * aspect,
        cx=2000 + rng.uniform(-50, 50),
        cy=1500 + rng.uniform(-50, 50),
        skew=skew,
        R=R,
        t=-R @ centre,
        dist=dist,
        size=(4000, 3000),
    )


def cloud_in_view(rng, cam, n, *, depth=(0.6, 1.4), half_fov=0.4):
    """``n`` world points in front of ``cam``, spread in depth around the world origin.

    Depths span ``depth`` times the origin's depth ``t_z`` (about the camera distance),
    and the points fill a field of view of +-``half_fov`` in normalised coordinates.
    """
    d0 = cam.t[2]
    z = rng.uniform(depth[0] * d0, depth[1] * d0, n)
    xc = np.column_stack(
        [z * rng.uniform(-half_fov, half_fov, n), z * rng.uniform(-half_fov, half_fov, n), z]
    )
    return (xc - cam.t) @ cam.R  # R^T (x_cam - t)


# --- construction and validation ----------------------------------------------------


def test_rejects_invalid_parameters():
    good = {"fx": 1000.0, "fy": 1000.0, "cx": 500.0, "cy": 400.0, "R": np.eye(3), "t": [0, 0, 100]}
    PinholeCamera(**good)
    with pytest.raises(ValueError, match="orthonormal"):
        PinholeCamera(**{**good, "R": np.eye(3) * 1.01})
    with pytest.raises(ValueError, match="det -1"):
        PinholeCamera(**{**good, "R": np.diag([1.0, 1.0, -1.0])})
    with pytest.raises(ValueError, match="positive focal"):
        PinholeCamera(**{**good, "fy": -1000.0})
    with pytest.raises(ValueError, match="finite"):
        PinholeCamera(**{**good, "cx": np.nan})
    with pytest.raises(ValueError, match="NaN or inf"):
        PinholeCamera(**{**good, "t": [0, np.inf, 100]})
    with pytest.raises(ValueError, match="shape"):
        PinholeCamera(**{**good, "t": [0, 100]})
    with pytest.raises(ValueError, match="k1, k2, p1, p2"):
        PinholeCamera(**{**good, "dist": [0.1, 0.2, 0.3]})
    with pytest.raises(ValueError, match="width, height"):
        PinholeCamera(**{**good, "size": (100, -3)})


def test_arrays_are_read_only_and_inputs_not_aliased():
    R = np.eye(3)
    cam = PinholeCamera(fx=1.0, fy=1.0, cx=0, cy=0, R=R, t=np.zeros(3))
    R[0, 0] = 5.0
    assert cam.R[0, 0] == 1.0
    with pytest.raises(ValueError, match="read-only"):
        cam.t[0] = 1.0


def test_look_at_conventions():
    eye = np.array([30.0, 40.0, 250.0])
    cam = PinholeCamera.look_at(eye=eye, target=(0, 0, 0), f_px=2000, size=(1001, 801))
    assert_allclose(cam.center, eye, rtol=0, atol=1e-12)
    assert_allclose(cam.optical_axis, -eye / np.linalg.norm(eye), rtol=0, atol=1e-15)
    # the target lands on the principal point, the image centre with integer pixel centres
    assert_allclose(cam.project([0, 0, 0]), [500.0, 400.0], rtol=0, atol=1e-9)
    up, down = cam.project([[0, 10, 0], [0, -10, 0]])
    assert up[1] < 400.0 < down[1]  # v runs down the image, against world y
    # looking along -z with y up, world +x is to the right of the image
    right = cam.project([10, 0, 0])
    assert right[0] > 500.0
    assert np.linalg.det(cam.R) == pytest.approx(1.0, abs=1e-12)
    with pytest.raises(ValueError, match="parallel"):
        PinholeCamera.look_at(eye=(0, 100, 0), target=(0, 0, 0), f_px=1, size=(10, 10))


def test_P_is_normalised_and_agrees_with_projection(rng):
    cam = random_camera(rng, skew=1.5)
    X = cloud_in_view(rng, cam, 50)
    P = cam.P
    assert P[2, 3] == pytest.approx(1.0, abs=1e-15)
    h = np.column_stack([X, np.ones(len(X))]) @ P.T
    assert_allclose(h[:, :2] / h[:, 2:], cam.project(X), rtol=0, atol=1e-9)
    assert_allclose(cam.center, -cam.R.T @ cam.t, rtol=0, atol=1e-12)
    assert_allclose(P @ np.append(cam.center, 1.0), 0.0, rtol=0, atol=1e-9)  # null vector


def test_P_undefined_when_origin_in_principal_plane():
    cam = PinholeCamera(fx=1000, fy=1000, cx=0, cy=0, R=np.eye(3), t=[1.0, 2.0, 0.0])
    with pytest.raises(GeometryError, match="principal plane"):
        _ = cam.P


def test_project_nan_behind_camera_and_broadcast_shapes(rng):
    cam = random_camera(rng)
    X = cloud_in_view(rng, cam, 20).reshape(4, 5, 3)
    uv = cam.project(X)
    assert uv.shape == (4, 5, 2)
    assert np.isfinite(uv).all()
    behind = cam.center - 50.0 * cam.optical_axis
    assert np.isnan(cam.project(behind)).all()
    assert np.isnan(cam.project([np.nan, 0, 0])).all()
    assert cam.project([1.0, 2.0, 3.0]).shape == (2,)


def test_project_agrees_with_opencv_with_distortion(rng):
    cam = random_camera(rng, f=3200.0, aspect=1.02, dist=DIST)
    X = cloud_in_view(rng, cam, 500)
    K, dist, rvec, tvec = cam.to_opencv()
    ref, _ = cv2.projectPoints(X.reshape(-1, 1, 3), rvec, tvec, K, dist)
    assert_allclose(cam.project(X), ref.reshape(-1, 2), rtol=0, atol=1e-9)


def test_kernel_matches_opencv_for_four_coefficients(rng):
    xc = np.column_stack([rng.uniform(-0.3, 0.3, (100, 2)) * 200, np.full(100, 200.0)])
    d4 = DIST[:4]
    ref, _ = cv2.projectPoints(
        xc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), np.diag([1500.0, 1400.0, 1.0]), d4
    )
    d5 = np.append(d4, 0.0)
    got = _project_kernel(xc, 1500.0, 1400.0, 0.0, 0.0, 0.0, d5)
    assert_allclose(got, ref.reshape(-1, 2), rtol=0, atol=1e-9)


# --- rays ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "dist", [None, DIST, np.array([0.3, -0.2, 1e-3, 2e-3]), np.array([-0.35, 0.15, 0, 0, -0.03])]
)
def test_rays_pass_through_projected_points(rng, dist):
    cam = random_camera(rng, dist=dist, skew=0.7)
    X = cloud_in_view(rng, cam, 2000, half_fov=0.5)
    o, d = cam.rays(cam.project(X))
    assert_allclose(np.linalg.norm(d, axis=-1), 1.0, rtol=0, atol=1e-14)
    assert_allclose(o, np.broadcast_to(cam.center, o.shape), rtol=0, atol=0)
    v = X - o
    along = np.sum(v * d, axis=-1)
    assert np.all(along > 0)  # the ray points forward, towards the target
    miss = np.linalg.norm(v - along[:, None] * d, axis=-1)
    assert miss.max() < 1e-9  # mm


def test_rays_nan_and_shapes(rng):
    cam = random_camera(rng, dist=DIST)
    uv = np.full((3, 4, 2), 1000.0)
    uv[1, 2] = np.nan
    o, d = cam.rays(uv)
    assert o.shape == d.shape == (3, 4, 3)
    assert np.isnan(d[1, 2]).all()
    assert np.isfinite(np.delete(d.reshape(-1, 3), 6, axis=0)).all()


def test_pixels_beyond_the_fold_of_a_barrel_lens_give_nan():
    # k1 = -0.5: r_d = r (1 - 0.5 r^2) peaks at r = sqrt(2/3), r_d = 0.544; a pixel at
    # r_d = 0.6 has no undistorted preimage and must not get a silent direction
    cam = PinholeCamera(
        fx=1000, fy=1000, cx=0, cy=0, R=np.eye(3), t=[0, 0, 0], dist=[-0.5, 0, 0, 0]
    )
    _, d = cam.rays([[300.0, 0.0], [600.0, 0.0]])
    assert np.isfinite(d[0]).all()
    assert np.isnan(d[1]).all()
    assert np.isnan(cam.undistort_pixels([600.0, 0.0])).all()


def test_undistort_pixels_inverts_opencv_distortion(rng):
    cam = random_camera(rng, dist=DIST)
    ideal_cam = dataclasses.replace(cam, dist=None)
    X = cloud_in_view(rng, cam, 300)
    assert_allclose(cam.undistort_pixels(cam.project(X)), ideal_cam.project(X), rtol=0, atol=1e-9)


# --- DLT ----------------------------------------------------------------------------


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    f=st.floats(500.0, 8000.0),
    aspect=st.floats(0.9, 1.1),
    skew=st.floats(-3.0, 3.0),
    distance=st.floats(100.0, 2000.0),
    n=st.integers(6, 60),
)
def test_dlt_recovers_exact_camera(seed, f, aspect, skew, distance, n):
    rng = np.random.default_rng(seed)
    cam = random_camera(rng, f=f, aspect=aspect, skew=skew, distance=distance)
    X = cloud_in_view(rng, cam, n)
    est = PinholeCamera.from_dlt(cam.project(X), X)
    tol = 1e-8
    assert_allclose(est.K, cam.K, rtol=0, atol=tol * cam.fx)
    assert_allclose(est.R, cam.R, rtol=0, atol=tol)
    assert_allclose(est.t, cam.t, rtol=0, atol=tol * np.linalg.norm(cam.t))
    assert_allclose(est.center, cam.center, rtol=0, atol=tol * np.linalg.norm(cam.center))
    assert np.linalg.det(est.R) > 0


def test_dlt_noise_gives_rms_at_the_noise_level(rng):
    # With i.i.d. Gaussian noise sigma per coordinate, a least-squares fit of 11
    # parameters to 2n coordinates leaves E|e|^2 = 2 sigma^2 (1 - 11 / (2n)) per point,
    # so the RMS point error is sigma sqrt(2 (1 - 11/(2n))). The RMS of a chi-square with
    # 2n - 11 = 389 dof has a relative spread 1/sqrt(2 * 389) = 3.6 %: +-15 % is > 4 sigma.
    # (The DLT minimises an algebraic error, not the geometric one, but with Hartley
    # normalisation and a 250 mm set-up it is within a percent of it.)
    sigma, n = 0.05, 200
    cam = random_camera(rng)
    X = cloud_in_view(rng, cam, n)
    uv = cam.project(X) + rng.normal(0.0, sigma, (n, 2))
    est = PinholeCamera.from_dlt(uv, X)
    rms = np.sqrt(np.mean(est.reprojection_error(uv, X) ** 2))
    expected = sigma * np.sqrt(2 * (1 - 11 / (2 * n)))
    assert 0.85 < rms / expected < 1.15
    rms_truth = np.sqrt(np.mean(cam.reprojection_error(uv, X) ** 2))
    assert rms < rms_truth  # the fit absorbs some noise; the truth cannot


def test_dlt_split_agrees_with_opencv_decomposition(rng):
    cam = random_camera(rng, skew=2.0, aspect=0.97)
    X = cloud_in_view(rng, cam, 30)
    est = PinholeCamera.from_dlt(cam.project(X), X)
    K, R, C = cv2.decomposeProjectionMatrix(cam.P)[:3]
    K = K / K[2, 2]
    assert_allclose(est.K, K, rtol=0, atol=1e-8 * cam.fx)
    assert_allclose(est.R, R, rtol=0, atol=1e-9)
    assert_allclose(est.center, (C[:3] / C[3]).ravel(), rtol=0, atol=1e-7)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_from_P_fixes_signs(rng, sign):
    cam = random_camera(rng, skew=1.0)
    est = PinholeCamera.from_P(sign * 3.7 * cam.P)  # any scale, either sign
    assert_allclose(est.K, cam.K, rtol=0, atol=1e-9 * cam.fx)
    assert_allclose(est.R, cam.R, rtol=0, atol=1e-12)
    assert_allclose(est.t, cam.t, rtol=0, atol=1e-9 * np.linalg.norm(cam.t))


def test_dlt_when_world_origin_is_in_the_principal_plane(rng):
    # the p34 = 1 least-squares form breaks here (ALGORITHMS.md); the homogeneous DLT
    # does not, and P (normalised to p34 = 1) says why it is undefined
    cam0 = random_camera(rng)
    cam = dataclasses.replace(cam0, t=np.array([cam0.t[0], cam0.t[1], 0.0]))
    X = cloud_in_view(rng, cam0, 40) + cam.center - cam0.center  # same view of the points
    est = PinholeCamera.from_dlt(cam.project(X), X)
    assert_allclose(est.K, cam.K, rtol=0, atol=1e-8 * cam.fx)
    assert_allclose(est.R, cam.R, rtol=0, atol=1e-9)
    assert_allclose(est.center, cam.center, rtol=0, atol=1e-7)
    with pytest.raises(GeometryError, match="principal plane"):
        _ = est.P


def test_dlt_rejects_coplanar_points(rng):
    cam = random_camera(rng)
    X = cloud_in_view(rng, cam, 40)
    n = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])
    Xp = X - np.outer((X - X[0]) @ n, n)  # project onto a tilted plane through X[0]
    with pytest.raises(CalibrationError, match=r"coplanar.*needs depth"):
        PinholeCamera.from_dlt(cam.project(Xp), Xp)


def test_dlt_rejects_collinear_points(rng):
    cam = random_camera(rng)
    X0 = cloud_in_view(rng, cam, 2)
    s = np.linspace(0, 1, 10)[:, None]
    X = X0[0] + s * (X0[1] - X0[0])
    with pytest.raises(CalibrationError, match="collinear"):
        PinholeCamera.from_dlt(cam.project(X), X)


def test_dlt_rejects_bad_input(rng):
    cam = random_camera(rng)
    X = cloud_in_view(rng, cam, 10)
    uv = cam.project(X)
    with pytest.raises(CalibrationError, match="at least 6"):
        PinholeCamera.from_dlt(uv[:5], X[:5])
    bad = uv.copy()
    bad[3, 1] = np.nan
    with pytest.raises(CalibrationError, match=r"NaN.*\[3\]"):
        PinholeCamera.from_dlt(bad, X)
    bad = X.copy()
    bad[2, 0] = np.inf
    with pytest.raises(CalibrationError, match="NaN or inf"):
        PinholeCamera.from_dlt(uv, bad)
    with pytest.raises(CalibrationError, match="uv has 9 points but xyz has 10"):
        PinholeCamera.from_dlt(uv[:9], X)
    with pytest.raises(CalibrationError, match=r"shape \(n, 3\)"):
        PinholeCamera.from_dlt(uv, X[:, :2])


def test_dlt_rejects_points_on_a_twisted_cubic_through_the_centre(rng):
    # Points on a twisted cubic through the camera centre leave the DLT a null space of
    # dimension 2 (Hartley & Zisserman, sec. 7.1) although they are neither coplanar
    # nor collinear: the null-space check must catch it.
    cam = random_camera(rng)
    s = np.linspace(0.5, 1.5, 15)
    xc = np.column_stack([60.0 * s**2, 50.0 * s**3, 250.0 * s])  # through C at s = 0
    X = (xc - cam.t) @ cam.R
    with pytest.raises(CalibrationError, match="null space"):
        PinholeCamera.from_dlt(cam.project(X), X)


# --- refine -------------------------------------------------------------------------


def _distorted_scene(rng, n=300, sigma=0.05, dist=DIST):
    cam = random_camera(rng, f=3000.0, aspect=1.01, dist=dist)
    X = cloud_in_view(rng, cam, n, half_fov=0.6)
    uv = cam.project(X) + rng.normal(0.0, sigma, (n, 2))
    return cam, X, uv


def test_refine_recovers_distortion_with_honest_standard_errors(rng):
    true_dist = np.array([-0.12, 0.05, 0.0, 0.0, 0.0])
    cam, X, uv = _distorted_scene(rng, dist=true_dist)
    start = PinholeCamera.from_dlt(uv, X)
    assert np.sqrt(np.mean(start.reprojection_error(uv, X) ** 2)) > 1.0  # lens is visible
    est, rep = start.refine(uv, X, distortion="k1k2", loss="linear")
    assert isinstance(rep, CalibrationReport)
    assert rep.converged
    assert rep.parameter_names == (
        "fx", "fy", "cx", "cy", "k1", "k2", "rx", "ry", "rz", "tx", "ty", "tz",
    )  # fmt: skip
    assert rep.residuals.shape == (300, 2)
    assert_allclose(rep.errors, np.linalg.norm(rep.residuals, axis=1), rtol=0, atol=0)
    assert_allclose(rep.errors, est.reprojection_error(uv, X), rtol=0, atol=1e-9)
    # RMS at the noise level: sigma sqrt(2 (1 - p / 2n))
    expected = 0.05 * np.sqrt(2 * (1 - 12 / 600))
    assert 0.85 < rep.rms / expected < 1.15
    truth = dict(
        fx=cam.fx, fy=cam.fy, cx=cam.cx, cy=cam.cy, k1=true_dist[0], k2=true_dist[1],
        **dict(zip(("rx", "ry", "rz"), Rotation.from_matrix(cam.R).as_rotvec(), strict=True)),
        **dict(zip(("tx", "ty", "tz"), cam.t, strict=True)),
    )  # fmt: skip
    for name, (value, se) in rep.parameters().items():
        assert 0 < se < np.inf, name
        assert abs(value - truth[name]) < 4 * se, (name, value, truth[name], se)
    assert abs(est.dist[0] - true_dist[0]) < 0.01  # k1 to ~10 % (physically: <0.1 px at edge)


def test_refine_standard_errors_match_the_scatter(rng):
    # Monte Carlo: the reported standard error predicts the scatter over noise draws.
    true_dist = np.array([-0.12, 0.0, 0.0, 0.0, 0.0])
    cam = random_camera(rng, f=3000.0, dist=true_dist)
    X = cloud_in_view(rng, cam, 150, half_fov=0.6)
    start = dataclasses.replace(cam, dist=None)
    values, ses = [], []
    for _ in range(25):
        uv = cam.project(X) + rng.normal(0.0, 0.05, X[:, :2].shape)
        _, rep = start.refine(uv, X, distortion="k1", loss="linear")
        values.append(rep.values)
        ses.append(rep.standard_errors)
    ratio = np.std(values, axis=0, ddof=1) / np.mean(ses, axis=0)
    # 25 draws: the sample std has a relative spread of ~15 %; the model is not linear
    # so allow 0.5-1.6
    assert np.all((ratio > 0.5) & (ratio < 1.6)), ratio


def test_refine_brown_model_and_robust_loss_ignores_outliers(rng):
    cam, X, uv = _distorted_scene(rng)
    uv = uv.copy()
    uv[:8] += rng.choice([-1, 1], (8, 2)) * 25.0  # gross mismatches
    start = PinholeCamera.from_dlt(uv[8:], X[8:])
    est, rep = start.refine(uv, X, distortion="brown", loss="soft_l1", f_scale=0.1)
    assert rep.converged
    clean = est.reprojection_error(uv[8:], X[8:])
    assert np.sqrt(np.mean(clean**2)) < 0.05 * np.sqrt(2) * 1.15
    assert np.all(rep.errors[:8] > 15.0)  # the outliers stand out in the report
    assert_allclose(est.center, cam.center, rtol=0, atol=0.5)  # mm at 250 mm
    assert_allclose(est.dist[2:4], DIST[2:4], rtol=0, atol=3e-4)


def test_refine_fix_aspect_and_options(rng):
    _cam, X, uv = _distorted_scene(rng, dist=None)
    start = PinholeCamera.from_dlt(uv, X)
    est, rep = start.refine(uv, X, fix_aspect=True)
    assert est.fx == est.fy
    assert est.dist is None
    assert rep.parameter_names[0] == "f"
    assert est.skew == 0.0
    est, rep = start.refine(uv, X, fit_skew=True)
    assert "skew" in rep.parameter_names
    with pytest.raises(ValueError, match="brown"):
        start.refine(uv, X, distortion="fisheye")
    with pytest.raises(ValueError, match="soft_l1"):
        start.refine(uv, X, loss="l2")
    with pytest.raises(CalibrationError, match="add targets"):
        start.refine(uv[:7], X[:7], distortion="brown")


def test_refine_reports_divergence(rng):
    cam, X, uv = _distorted_scene(rng, dist=None)
    # a start looking the other way: every target is behind it
    flip = Rotation.from_rotvec([0.0, np.pi, 0.0]).as_matrix()
    backwards = dataclasses.replace(cam, R=flip @ cam.R, t=flip @ cam.t)
    assert np.isnan(backwards.project(X)).all()
    with pytest.raises(CalibrationError, match=r"diverged.*behind the camera.*from_dlt"):
        backwards.refine(uv, X, loss="linear")


# --- exchange -----------------------------------------------------------------------


@pytest.mark.parametrize("dist", [None, DIST, DIST[:4]])
def test_dict_round_trip_is_exact_through_json(rng, dist):
    cam = random_camera(rng, skew=0.3, dist=dist)
    d = cam.to_dict()
    back = PinholeCamera.from_dict(json.loads(json.dumps(d)))
    assert back == cam
    assert hash(back) == hash(cam)
    assert back != dataclasses.replace(cam, cx=cam.cx + 1e-9)
    assert back.to_dict() == d
    with pytest.raises(ValueError, match="unknown camera keys"):
        PinholeCamera.from_dict({**d, "focal": 3})


def test_opencv_round_trip(rng):
    cam = random_camera(rng, dist=DIST)
    K, dist, rvec, tvec = cam.to_opencv()
    assert_allclose(cv2.Rodrigues(rvec)[0], cam.R, rtol=0, atol=1e-14)
    back = PinholeCamera.from_opencv(K, dist, rvec, tvec, size=cam.size)
    assert_allclose(back.R, cam.R, rtol=0, atol=1e-14)
    assert_allclose(back.t, cam.t, rtol=0, atol=0)
    assert_allclose(back.K, cam.K, rtol=0, atol=0)
    assert_allclose(back.dist, cam.dist, rtol=0, atol=0)
    _, _, r2, _ = back.to_opencv()
    assert_allclose(r2, rvec, rtol=0, atol=1e-14)
    # an OpenCV calibration as it comes: dist (1, 5), rvec from cv2.Rodrigues
    rv = cv2.Rodrigues(cam.R)[0]
    c2 = PinholeCamera.from_opencv(K, dist.reshape(1, 5), rv, tvec)
    assert_allclose(c2.R, cam.R, rtol=0, atol=1e-12)
    assert PinholeCamera.from_opencv(K, np.zeros((1, 0)), rv, tvec).dist is None
