"""The camera's private kernels: pure NumPy, vectorised over points.

Distortion and its Newton inverse, projection, normalised coordinates and ray
directions, the RQ split and Hartley normalisation of the DLT, rotation checks: the
numerics behind :class:`stereotriax.camera.PinholeCamera` (conventions there).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

# Undistortion: Newton's method on the 2x2 Brown-Conrady map, converged to this
# residual in normalised image coordinates (1e-15 at 1 m depth is 1e-12 mm).
_UNDISTORT_TOL = 1e-15
_UNDISTORT_MAXITER = 30


# --- private kernels (pure NumPy, vectorised over points) ---------------------------


def _dist5(dist: np.ndarray | None) -> np.ndarray | None:
    """Pad OpenCV coefficients to ``(k1, k2, p1, p2, k3)``; None stays None."""
    if dist is None:
        return None
    out = np.zeros(5)
    out[: dist.size] = dist
    return out


def _distort(x: np.ndarray, y: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Brown-Conrady distortion of normalised coordinates, OpenCV's direction.

    ``(...,), (...,) -> (...,), (...,)`` with ``dist = (k1, k2, p1, p2, k3)``.
    """
    k1, k2, p1, p2, k3 = dist
    xy = x * y
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * xy
    return xd, yd


def _undistort(
    xd: np.ndarray, yd: np.ndarray, dist: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Invert :func:`_distort` by Newton's method with the analytic 2x2 Jacobian.

    ``(...,), (...,) -> (...,), (...,), converged (...,) bool``. Starts from one
    fixed-point step ``x = xd / radial(xd)``; entries whose residual does not reach
    ``1e2 * _UNDISTORT_TOL`` (1e-13, i.e. 1e-10 mm at 1 m) are returned NaN with
    ``converged`` False (e.g. beyond the fold of a strongly barrelled lens).
    """
    k1, k2, p1, p2, k3 = dist
    r2 = xd * xd + yd * yd
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    with np.errstate(divide="ignore", invalid="ignore"):
        x = xd / radial
        y = yd / radial
    ex = ey = None
    for _ in range(_UNDISTORT_MAXITER + 1):
        x2 = x * x
        y2 = y * y
        xy = x * y
        r2 = x2 + y2
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        ex = x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2) - xd
        ey = y * radial + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy - yd
        if not np.any(np.abs(ex) + np.abs(ey) > _UNDISTORT_TOL):  # NaN compares False
            break
        dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
        j11 = radial + 2.0 * x2 * dradial + 2.0 * p1 * y + 6.0 * p2 * x
        j12 = 2.0 * xy * dradial + 2.0 * p1 * x + 2.0 * p2 * y  # symmetric: j21 == j12
        j22 = radial + 2.0 * y2 * dradial + 6.0 * p1 * y + 2.0 * p2 * x
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            det = j11 * j22 - j12 * j12
            x = x - (j22 * ex - j12 * ey) / det
            y = y - (j11 * ey - j12 * ex) / det
    tol = 1e2 * _UNDISTORT_TOL
    converged = (np.abs(ex) <= tol) & (np.abs(ey) <= tol)
    x = np.where(converged, x, np.nan)
    y = np.where(converged, y, np.nan)
    return x, y, converged


def _project_kernel(
    xc: np.ndarray,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    skew: float,
    dist: np.ndarray | None,
    *,
    behind_nan: bool = True,
) -> np.ndarray:
    """Project camera-frame points to pixels, with optional distortion.

    ``(..., 3) -> (..., 2)``. ``dist`` is ``(k1, k2, p1, p2, k3)`` or None. Points
    with ``z <= 0`` (behind the camera) give NaN when ``behind_nan``.
    """
    z = xc[..., 2]
    if behind_nan:
        z = np.where(z > 0.0, z, np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = xc[..., 0] / z
        y = xc[..., 1] / z
    if dist is not None:
        x, y = _distort(x, y, dist)
    out = np.empty((*xc.shape[:-1], 2))
    out[..., 0] = fx * x + skew * y + cx
    out[..., 1] = fy * y + cy
    return out


def _pixels_to_normalised(
    uv: np.ndarray, fx: float, fy: float, cx: float, cy: float, skew: float, dist
) -> tuple[np.ndarray, np.ndarray]:
    """Pixels to undistorted normalised coordinates ``(..., 2) -> (...,), (...,)``."""
    yd = (uv[..., 1] - cy) / fy
    xd = (uv[..., 0] - cx - skew * yd) / fx
    if dist is None:
        return xd, yd
    x, y, _ = _undistort(xd, yd, dist)
    return x, y


def _rq_split(P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split a 3x4 projection matrix into ``K`` (K33 = 1), ``R`` (det +1), ``t``.

    Notes
    -----
    Eq. 3; :doc:`/algorithms`, "Calibration": ``M = P[:, :3]``; negate all of ``P`` if
    ``det(M) < 0``; RQ; ``D = diag(sign(diag K))``, ``K <- K D``, ``R <- D R``;
    ``t = K^-1 p4`` before dividing K by K33.
    """
    P = np.array(P, dtype=float)
    if np.linalg.det(P[:, :3]) < 0:
        P = -P
    K, R = scipy.linalg.rq(P[:, :3])
    D = np.diag(np.sign(np.diag(K)))
    K = K @ D
    R = D @ R
    t = np.linalg.solve(K, P[:, 3])
    K = K / K[2, 2]
    return K, R, t


def _hartley_2d(uv: np.ndarray) -> np.ndarray:
    """3x3 similarity moving ``uv`` to centroid 0, mean distance sqrt(2)."""
    c = uv.mean(axis=0)
    s = np.sqrt(2.0) / np.mean(np.linalg.norm(uv - c, axis=1))
    return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])


def _hartley_3d(xyz: np.ndarray) -> np.ndarray:
    """4x4 similarity moving ``xyz`` to centroid 0, mean distance sqrt(3)."""
    c = xyz.mean(axis=0)
    s = np.sqrt(3.0) / np.mean(np.linalg.norm(xyz - c, axis=1))
    T = np.eye(4) * s
    T[3, 3] = 1.0
    T[:3, 3] = -s * c
    return T


def _as_rotation(name: str, R) -> np.ndarray:
    R = np.array(R, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"{name} must be a (3, 3) rotation matrix; got shape {R.shape}")
    if not np.all(np.isfinite(R)):
        raise ValueError(f"{name} contains NaN or inf")
    err = np.max(np.abs(R @ R.T - np.eye(3)))
    if err > 1e-8:
        raise ValueError(
            f"{name} must be orthonormal (R @ R.T == I); max deviation is {err:.3g}. "
            "Re-orthonormalise it (e.g. via scipy.spatial.transform.Rotation.from_matrix)"
        )
    if np.linalg.det(R) < 0:
        raise ValueError(
            f"{name} has det -1 (a reflection, not a rotation); the camera frame must be "
            "right-handed: x right, y down the image, z along the optical axis"
        )
    return R


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _ray_directions(R: np.ndarray, x: np.ndarray, y: np.ndarray, out: np.ndarray) -> None:
    """Unit world directions ``R^T [x, y, 1] / |.|`` written into ``out``, ``(3, ...)``.

    ``x``, ``y`` normalised image coordinates (...,); ``out`` may be a view (e.g. a
    ``(..., 3)`` array with its last axis moved first).
    """
    inv = 1.0 / np.sqrt(x * x + y * y + 1.0)  # |R^T [x, y, 1]| = |[x, y, 1]|
    xs = x * inv
    ys = y * inv
    for i in range(3):  # component by component: cheaper than a (..., 3) matmul
        out[i] = xs * R[0, i] + ys * R[1, i] + inv * R[2, i]
