"""N-view triangulation, in air (linear DLT) or through a refracting cell (ray least squares).

Per-point failures are data: NaN points with an int8 status flag from
``vocabulary.STATUS["triangulation"]`` (``ok``, ``too_few_views``,
``parallel_rays``, ``not_converged``).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from stereotriax.camera import PinholeCamera, _ray_directions
from stereotriax.vocabulary import STATUS

__all__ = ["Triangulation", "triangulate"]

logger = logging.getLogger(__name__)

_FLAGS = STATUS["triangulation"]
_RAY_OK = STATUS["ray"].ok
_CHUNK = 8192  # points per pass: keeps the working arrays in the CPU cache


class Triangulation(NamedTuple):
    """Result of :func:`triangulate`.

    Attributes
    ----------
    points : ndarray, shape (..., 3)
        Triangulated world points (mm); NaN where ``status != ok``.
    miss_distance : ndarray, shape (...,)
        RMS distance of the point to the rays of the views used (mm).
    n_views : ndarray of int, shape (...,)
        Number of views used.
    status : ndarray of int8, shape (...,)
        ``vocabulary.STATUS["triangulation"]`` flags.
    """

    points: np.ndarray
    miss_distance: np.ndarray
    n_views: np.ndarray
    status: np.ndarray


# --- private kernels ----------------------------------------------------------------


def _solve_sym(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve stacked symmetric 3x3 systems given as components.

    ``A (6, n)`` = (a00, a01, a02, a11, a12, a22), ``b (3, n)`` ``-> (3, n)``, by the
    adjugate (Cramer); singular systems give inf/NaN (callers mask them).
    """
    a, b_, c, d, e, f = A
    c00 = d * f - e * e
    c01 = c * e - b_ * f
    c02 = b_ * e - c * d
    c11 = a * f - c * c
    c12 = b_ * c - a * e
    c22 = a * d - b_ * b_
    out = np.empty((3, A.shape[1]))
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / (a * c00 + b_ * c01 + c * c02)
        out[0] = (c00 * b[0] + c01 * b[1] + c02 * b[2]) * inv
        out[1] = (c01 * b[0] + c11 * b[1] + c12 * b[2]) * inv
        out[2] = (c02 * b[0] + c12 * b[1] + c22 * b[2]) * inv
    return out


_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def _linear_dlt(Ps: np.ndarray, xy: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Linear N-view triangulation, the paper's Eq. 4 generalised.

    ``Ps (N, 3, 4)``; coordinates ``xy (N, 2, n)``, component-major: ideal pixels, or
    undistorted normalised coordinates with ``P = [R | t]``; weights ``w (N, n)``
    (0 drops a view; its coordinates must still be finite) ``-> X (3, n)``.

    Each view gives the rows ``u p3 - p1`` and ``v p3 - p2`` (``r[:3] . X = -r[3]``),
    solved in the least-squares sense by the 3x3 normal equations. Each row is scaled
    to unit norm of its 3-vector part, so that its residual is the distance (mm) of X
    from the plane through the camera centre and the pixel's image line, whatever
    the scale of P.
    """
    n = xy.shape[2]
    A = np.zeros((6, n))
    b = np.zeros((3, n))
    for k in range(Ps.shape[0]):  # loop over views (few), vectorised over points
        p3 = Ps[k, 2]
        for row in (0, 1):
            coord = xy[k, row]
            p = Ps[k, row]
            r = [coord * p3[j] - p[j] for j in range(4)]
            with np.errstate(divide="ignore", invalid="ignore"):
                s = w[k] / (r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
            sr = [s * r[j] for j in range(3)]
            for m, (i, j) in enumerate(_PAIRS):
                A[m] += sr[i] * r[j]
            for i in range(3):
                b[i] -= sr[i] * r[3]
    return _solve_sym(A, b)


def _ray_least_squares(c: np.ndarray, d: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Point nearest to N rays, the paper's Eq. 6 in its projector form.

    Origins ``c (N, 3, n)`` and unit directions ``d (N, 3, n)``, component-major and
    zero where unused, weights ``w (N, n)`` ``-> X (3, n)``:
    ``X = [sum w (I - d d^T)]^-1 sum w (I - d d^T) c`` (Eq. 6; :doc:`/algorithms`).
    """
    n = c.shape[2]
    A = np.zeros((6, n))
    b = np.zeros((3, n))
    for k in range(c.shape[0]):
        wk = w[k]
        dk, ck = d[k], c[k]
        dc = dk[0] * ck[0] + dk[1] * ck[1] + dk[2] * ck[2]
        wd = [wk * dk[i] for i in range(3)]
        for m, (i, j) in enumerate(_PAIRS):
            A[m] -= wd[i] * dk[j]  # - w d d^T
            if i == j:
                A[m] += wk  # + w I
        for i in range(3):
            b[i] += wk * ck[i] - wd[i] * dc  # w (I - d d^T) c
    return _solve_sym(A, b)


def _miss_distance(X: np.ndarray, c: np.ndarray, d: np.ndarray, w: np.ndarray) -> np.ndarray:
    """RMS distance of ``X (3, n)`` to the rays ``c, d (N, 3, n)`` weighted by ``w (N, n)``."""
    total = np.zeros(X.shape[1])
    for k in range(c.shape[0]):
        v = [X[i] - c[k, i] for i in range(3)]
        dk = d[k]
        along = v[0] * dk[0] + v[1] * dk[1] + v[2] * dk[2]
        perp = [v[i] - along * dk[i] for i in range(3)]  # no |v|^2 - along^2 cancellation
        total += w[k] * (perp[0] * perp[0] + perp[1] * perp[1] + perp[2] * perp[2])
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(total / w.sum(axis=0))


def _finite3(a: np.ndarray, axis: int = -1) -> np.ndarray:
    """All three components along ``axis`` finite (cheaper than np.all(np.isfinite))."""
    a = np.moveaxis(a, axis, 0)
    with np.errstate(invalid="ignore", over="ignore"):  # inf - inf is NaN: not finite
        return np.isfinite(a[0] + a[1] + a[2])


def _max_sin_angle(d: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Largest sine of the angle between two used rays, ``(N, 3, n) -> (n,)``."""
    N = d.shape[0]
    best = np.zeros(d.shape[2])
    for i in range(N):  # loop over view pairs (N is small), vectorised over points
        a = d[i]
        for j in range(i + 1, N):
            e = d[j]
            cx = a[1] * e[2] - a[2] * e[1]
            cy = a[2] * e[0] - a[0] * e[2]
            cz = a[0] * e[1] - a[1] * e[0]
            s2 = (cx * cx + cy * cy + cz * cz) * (w[i] * w[j])
            np.maximum(best, s2, out=best)
    return np.sqrt(best)


# --- public -------------------------------------------------------------------------


def triangulate(
    cameras: Sequence[PinholeCamera],
    uv,
    cell=None,
    *,
    refine: bool = False,
    min_angle: float = 0.1,
    max_iter: int = 5,
) -> Triangulation:
    """Triangulate points seen by two or more cameras, with or without refraction.

    Parameters
    ----------
    cameras : sequence of PinholeCamera, length N >= 2
    uv : array_like, shape (N, ..., 2)
        Pixel coordinates of each point in each camera; NaN marks a missing view.
    cell : RefractiveCell, FlatWindow, sequence of N of them, or None
        Any object with ``trace_pixels(camera, uv) -> (origins, directions, status)``
        (and ``project(camera, xyz) -> (uv, status)`` for ``refine=True``). One
        object serves all cameras; a sequence gives one per camera.
    refine : bool
        After the linear/ray solution, minimise the reprojection error (through the
        cell if given) by Gauss-Newton over each point (numerical Jacobian).
    min_angle : float
        Smallest angle in degrees between two rays for a point to be triangulated;
        below it the point is NaN with status ``parallel_rays``.
    max_iter : int
        Gauss-Newton iterations for ``refine`` (it stops earlier when the step is
        below 1e-10 mm).

    Returns
    -------
    Triangulation
        ``points (..., 3)`` mm, ``miss_distance (...,)`` mm (RMS distance of the
        point to its rays), ``n_views (...,)`` int, ``status (...,)`` int8 flags
        ``vocabulary.STATUS["triangulation"]``.

    Notes
    -----
    Without a cell: the linear form of the paper's Eq. 4 generalised to N views
    (rows ``u p3 - p1``, ``v p3 - p2`` on distortion-free coordinates, each row scaled
    to unit norm), solved as 3x3 normal equations. With a cell: the ray least squares of Eq. 6,
    ``X = [sum(I - d d^T)]^-1 sum (I - d d^T) c`` with unit ``d`` (:doc:`/algorithms`).
    Views with NaN pixels or rays whose status is not ``ok`` are skipped while two
    or more remain; otherwise the point is NaN with status ``too_few_views``.
    A point that lies behind a camera (or, through a cell, before a ray enters the
    water) is NaN with status ``behind_camera``: rays are half-lines.

    Examples
    --------
    >>> from stereotriax.camera import PinholeCamera
    >>> cams = [PinholeCamera.look_at(eye=(x, 0, 250), target=(0, 0, 0), f_px=3600,
    ...                               size=(3648, 4864)) for x in (-100, 100)]
    >>> X = np.array([[1.0, 2.0, 3.0], [-5.0, 20.0, 7.5]])
    >>> uv = np.stack([c.project(X) for c in cams])
    >>> out = triangulate(cams, uv)
    >>> out.points.round(9).tolist(), out.status.tolist()
    ([[1.0, 2.0, 3.0], [-5.0, 20.0, 7.5]], [0, 0])
    """
    cameras = list(cameras)
    N = len(cameras)
    if N < 2:
        raise ValueError(f"triangulate needs at least 2 cameras; got {N}")
    for i, cam in enumerate(cameras):
        if not isinstance(cam, PinholeCamera):
            raise TypeError(f"cameras[{i}] must be a PinholeCamera; got {type(cam).__name__}")
    try:
        uv = np.asarray(uv, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError("uv must be a numeric array of shape (N, ..., 2)") from exc
    if uv.ndim < 2 or uv.shape[0] != N or uv.shape[-1] != 2:
        raise ValueError(f"uv must have shape (N, ..., 2) with N = {N} cameras; got {uv.shape}")
    if np.isinf(uv).any():
        raise ValueError("uv contains inf; mark missing views with NaN")
    if not min_angle > 0:
        raise ValueError(f"min_angle must be positive (degrees); got {min_angle}")
    if isinstance(cell, (list, tuple)):
        if len(cell) != N:
            raise ValueError(f"cell must be one object or a sequence of {N}; got {len(cell)}")
        cells = list(cell)
    else:
        cells = [cell] * N
    for i, cl in enumerate(cells):
        if cl is not None and not hasattr(cl, "trace_pixels"):
            raise TypeError(
                f"cell[{i}] must have trace_pixels(camera, uv) (a RefractiveCell or "
                f"FlatWindow); got {type(cl).__name__}"
            )
    shape = uv.shape[1:-1]
    flat = uv.reshape(N, -1, 2)
    n = flat.shape[1]
    points = np.empty((n, 3))
    miss = np.empty(n)
    n_views = np.empty(n, dtype=np.int64)
    status = np.empty(n, dtype=np.int8)
    for start in range(0, n, _CHUNK):  # chunks that stay in cache: ~2x faster than one pass
        sl = slice(start, min(start + _CHUNK, n))
        points[sl], miss[sl], n_views[sl], status[sl] = _triangulate_chunk(
            cameras, cells, flat[:, sl], refine=refine, min_angle=min_angle, max_iter=max_iter
        )
    return Triangulation(
        points=points.reshape((*shape, 3)),
        miss_distance=miss.reshape(shape),
        n_views=n_views.reshape(shape),
        status=status.reshape(shape),
    )


def _triangulate_chunk(cameras, cells, flat, *, refine, min_angle, max_iter):
    """:func:`triangulate` on ``flat (N, n, 2)`` -> points, miss, n_views, status."""
    N, n = flat.shape[:2]
    # component-major working arrays (contiguous per component: faster kernels)
    origins = np.zeros((N, 3, n))
    dirs = np.zeros((N, 3, n))
    ok = np.isfinite(flat[..., 0] + flat[..., 1])  # (N, n)
    no_cell = all(cl is None for cl in cells)
    xy = np.zeros((N, 2, n))  # undistorted normalised coordinates (views without a cell)
    for k, (cam, cl) in enumerate(zip(cameras, cells, strict=True)):
        if cl is None:
            x, y = cam._normalised(flat[k])
            ok[k] &= np.isfinite(x + y)
            xy[k, 0] = x
            xy[k, 1] = y
            _ray_directions(cam.R, x, y, dirs[k])
            origins[k] = cam.center[:, None]
        else:
            o, d, st = cl.trace_pixels(cam, flat[k])
            o = np.asarray(o, dtype=float).reshape(n, 3).T
            d = np.asarray(d, dtype=float).reshape(n, 3).T
            ok[k] &= (np.asarray(st).reshape(n) == _RAY_OK) & _finite3(o, 0) & _finite3(d, 0)
            with np.errstate(invalid="ignore", divide="ignore"):
                d = d / np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])  # Eq. 6: unit d
            origins[k] = o
            dirs[k] = d
    bad = ~ok
    if bad.any():  # zero the unused views so that no NaN enters the sums
        xy[np.broadcast_to(bad[:, None, :], xy.shape)] = 0.0
        origins[np.broadcast_to(bad[:, None, :], origins.shape)] = 0.0
        dirs[np.broadcast_to(bad[:, None, :], dirs.shape)] = 0.0
    w = ok.astype(float)
    n_views = ok.sum(axis=0)

    if no_cell:
        # Eq. 4 on normalised coordinates with P = [R | t]: with unit-norm rows this is
        # the same system as on distortion-free pixels with P = K [R | t] (zero skew)
        Ps = np.stack([np.column_stack([cam.R, cam.t]) for cam in cameras])
        X = _linear_dlt(Ps, xy, w)
    else:
        X = _ray_least_squares(origins, dirs, w)

    status = np.full(n, _FLAGS.ok, dtype=np.int8)
    too_few = n_views < 2
    parallel = ~too_few & (_max_sin_angle(dirs, w) < np.sin(np.deg2rad(min_angle)))
    status[too_few] = _FLAGS.too_few_views
    status[parallel] = _FLAGS.parallel_rays
    singular = (status == _FLAGS.ok) & ~_finite3(X, 0)  # singular normal equations
    status[singular] = _FLAGS.parallel_rays
    # rays are half-lines: a point behind a camera (or before the ray's start in the
    # water) is no intersection of them, however small the miss distance
    with np.errstate(invalid="ignore"):
        ahead = np.einsum("kin,kin->kn", X[None] - origins, dirs)  # (N, n)
    status[(status == _FLAGS.ok) & np.any(ok & ~(ahead > 0), axis=0)] = _FLAGS.behind_camera

    if refine and np.any(status == _FLAGS.ok):
        good = status == _FLAGS.ok
        Xr, conv = _refine_points(cameras, cells, flat, ok, X.T.copy(), good, max_iter=max_iter)
        X = np.ascontiguousarray(Xr.T)
        status[good & ~conv] = _FLAGS.not_converged

    failed = status != _FLAGS.ok
    X[:, failed] = np.nan
    miss = _miss_distance(X, origins, dirs, w)
    miss[failed] = np.nan
    return X.T, miss, n_views, status


def _project_views(cameras, cells, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels of ``X (n, 3)`` in every view ``-> (N, n, 2)``, ok ``(N, n)``."""
    out = np.empty((len(cameras), X.shape[0], 2))
    ok = np.ones((len(cameras), X.shape[0]), dtype=bool)
    for k, (cam, cl) in enumerate(zip(cameras, cells, strict=True)):
        if cl is None:
            out[k] = cam.project(X)
        else:
            p, st = cl.project(cam, X)
            out[k] = np.asarray(p, dtype=float).reshape(-1, 2)
            ok[k] = np.asarray(st).reshape(-1) == _RAY_OK
    ok &= np.all(np.isfinite(out), axis=-1)
    return out, ok


def _refine_points(cameras, cells, uv, used, X0, good, *, max_iter: int):
    """Gauss-Newton on the reprojection error of each point (vectorised over points).

    ``uv (N, n, 2)``, views used ``(N, n)``, start ``X0 (n, 3)`` -> refined ``(n, 3)``
    and a converged mask ``(n,)``. Forward-difference Jacobian, step 1e-3 mm (relative
    error ~1e-6 from curvature, ~1e-3 from a 1e-6 px projection tolerance: it slows
    the convergence slightly but does not move the optimum). A point
    whose projection fails on the way, or whose final error is larger than at the
    start, keeps its start and is reported not converged.
    """
    X = X0.copy()
    idx = np.flatnonzero(good)
    Xa = X[idx]
    uva = uv[:, idx]
    wa = used[:, idx]
    h = 1e-3
    failed = np.zeros(idx.size, dtype=bool)
    step = np.zeros_like(Xa)
    cost0 = None
    for _ in range(max_iter):
        p0, ok0 = _project_views(cameras, cells, Xa)
        J = np.empty((*p0.shape, 3))  # (N, m, 2, 3)
        okJ = ok0.copy()
        for j in range(3):
            e = np.zeros(3)
            e[j] = h
            pp, okp = _project_views(cameras, cells, Xa + e)
            J[..., j] = (pp - p0) / h
            okJ &= okp
        failed |= np.any(wa & ~okJ, axis=0)  # a view in use stopped projecting
        wv = (wa & okJ).astype(float)
        r = np.where(wv[..., None] > 0, p0 - uva, 0.0)  # (N, m, 2)
        if cost0 is None:
            cost0 = np.sum(r * r, axis=(0, 2))
        J = np.where(wv[..., None, None] > 0, J, 0.0)
        A = np.stack([np.einsum("kma,kma->m", J[..., i], J[..., j]) for i, j in _PAIRS])
        g = np.einsum("kmai,kma->im", J, r)
        step = -_solve_sym(A, g).T
        failed |= ~_finite3(step)
        step[failed] = 0.0
        Xa = Xa + step
        if np.all(np.linalg.norm(step, axis=-1) < 1e-10 * np.maximum(1.0, np.abs(Xa).max(-1))):
            break
    p1, ok1 = _project_views(cameras, cells, Xa)
    failed |= np.any(wa & ~ok1, axis=0)
    r1 = np.where(wa[..., None], p1 - uva, 0.0)
    cost1 = np.sum(r1 * r1, axis=(0, 2))
    failed |= cost1 > cost0 * (1 + 1e-9) + 1e-18
    # converged: the last step is below 1e-6 mm (the cell's projection tolerance,
    # 1e-6 px, limits it to about that)
    conv = ~failed & (np.linalg.norm(step, axis=-1) < 1e-6)
    Xa[failed] = X0[idx][failed]
    X[idx] = Xa
    out_conv = np.zeros(X.shape[0], dtype=bool)
    out_conv[idx] = conv
    return X, out_conv
