"""Refraction through the triaxial cell wall and through flat windows.

A camera outside the cell sees the specimen through air, the acrylic wall and the
cell water. :class:`RefractiveCell` models the wall as two coaxial cylinders whose
axis is a free line; :class:`FlatWindow` models planar layers (air | glass | water),
the multimedia set-up of glass-walled tanks (Maas's model, as in OpenPTV).

Both offer the same operations:

* ``trace(origins, directions)``: rays in air -> rays in the water (closed form,
  vector Snell's law at each surface);
* ``trace_pixels(camera, uv)``: the same from pixels of a camera;
* ``project(camera, xyz)``: the inverse, points in the water -> pixels, by Newton's
  method from the pinhole guess.

Per-ray failures (a ray that misses the cell, that only crosses the wall, that
reflects totally) are NaN plus an int8 flag of ``vocabulary.STATUS["ray"]``.

The kernels are private and pure NumPy. ``_refract``, ``_intersect_cylinder``
(free axis), ``_cylinder_normal`` and ``_intersect_plane`` work on ``(..., 3)``
arrays in any frame; ``_cell_kernel`` and ``_window_kernel`` are the same algebra
written out per component in the geometry's local frame (cell axis along ``y``,
window normal along ``z``), which the classes use for speed. The classes add
validation, cache-sized chunking, the local frames and the status flags.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from stereotriax._validation import as_points
from stereotriax.errors import GeometryError
from stereotriax.vocabulary import STATUS

__all__ = ["FlatWindow", "RefractiveCell"]

_RAY = STATUS["ray"]
_OK = np.int8(_RAY.ok)
_MISSED = np.int8(_RAY.missed_cell)
_TIR = np.int8(_RAY.total_internal_reflection)
_NOT_CONVERGED = np.int8(_RAY.not_converged)
_INVALID = np.int8(_RAY.invalid_input)

#: rays processed per block: keeps the temporaries of a block in cache
_CHUNK = 1 << 14


# --- kernels -----------------------------------------------------------------------


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product, ``(..., 3), (..., 3) -> (...,)``."""
    return np.einsum("...i,...i->...", a, b)


def _normalize(v: np.ndarray) -> np.ndarray:
    """Unit vectors along ``v``, ``(..., 3) -> (..., 3)``; zero vectors give NaN."""
    norm = np.sqrt(_dot(v, v))
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / norm[..., None]


def _refract(d: np.ndarray, n: np.ndarray, eta) -> tuple[np.ndarray, np.ndarray]:
    """Vector form of Snell's law.

    Parameters
    ----------
    d : (..., 3) array
        Unit incident directions.
    n : (..., 3) array
        Unit surface normals facing the incoming ray (``n . d <= 0``).
    eta : float or (...,) array
        Ratio ``n1 / n2`` of the refractive indices before and after the surface.

    Returns
    -------
    t : (..., 3) array
        Unit refracted directions; NaN where the ray reflects totally.
    tir : (...,) bool array
        True where ``k < 0``: total internal reflection.

    Notes
    -----
    Eq. 6; :doc:`/algorithms`, "Refraction": ``cos_i = -n . d``,
    ``k = 1 - eta^2 (1 - cos_i^2)``, ``t = eta d + (eta cos_i - sqrt(k)) n``.
    The refracted ray lies in the plane of ``d`` and ``n`` and satisfies
    ``n1 sin(theta_i) = n2 sin(theta_t)``.
    """
    eta = np.asarray(eta, dtype=np.float64)
    cos_i = -_dot(n, d)
    k = 1.0 - eta * eta * (1.0 - cos_i * cos_i)
    tir = k < 0.0
    with np.errstate(invalid="ignore"):
        coef = eta * cos_i - np.sqrt(k)
    t = eta[..., None] * d + coef[..., None] * n
    return t, tir


def _intersect_cylinder(
    o: np.ndarray,
    d: np.ndarray,
    axis_point: np.ndarray,
    axis_direction: np.ndarray,
    radius: float,
) -> np.ndarray:
    """Distance along each ray to where it enters a cylinder.

    Parameters
    ----------
    o, d : (..., 3) arrays
        Ray origins and directions (``d`` need not be unit; the distance is in
        units of ``|d|``).
    axis_point : (3,) array
        A point on the cylinder axis.
    axis_direction : (3,) array
        Unit direction of the axis (any orientation: the axis is a free line).
    radius : float
        Cylinder radius.

    Returns
    -------
    s : (...,) array
        The smallest ``s >= 0`` with ``|o + s d|`` on the cylinder, for rays that start
        outside (or on) the cylinder and move into it; NaN for rays that miss it, that
        move away from it, that run parallel to the axis or that start inside.

    Notes
    -----
    With ``w = o - p`` and ``_perp`` the part orthogonal to the axis,
    ``A s^2 + 2 B s + C = 0`` with ``A = |d_perp|^2``, ``B = w_perp . d_perp``,
    ``C = |w_perp|^2 - r^2``. The entering root is written ``C / (-B + sqrt(B^2 - AC))``,
    which does not cancel when the origin lies near the surface.
    """
    w = o - axis_point
    wa = w @ axis_direction
    da = d @ axis_direction
    wp = w - wa[..., None] * axis_direction
    dp = d - da[..., None] * axis_direction
    a = _dot(dp, dp)
    b = _dot(wp, dp)
    c = _dot(wp, wp) - radius * radius
    disc = b * b - a * c
    hit = (disc >= 0.0) & (b < 0.0) & (c >= 0.0) & (a > 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = c / (np.sqrt(disc) - b)
    return np.where(hit, s, np.nan)


def _cylinder_normal(
    x: np.ndarray, axis_point: np.ndarray, axis_direction: np.ndarray
) -> np.ndarray:
    """Outward unit normal of a cylinder at points ``x`` on it, ``(..., 3) -> (..., 3)``."""
    w = x - axis_point
    wp = w - (w @ axis_direction)[..., None] * axis_direction
    return _normalize(wp)


def _intersect_plane(
    o: np.ndarray, d: np.ndarray, point: np.ndarray, normal: np.ndarray
) -> np.ndarray:
    """Distance along each ray to a plane, ``(..., 3), (..., 3) -> (...,)``.

    ``s = (p - o) . n / (d . n)`` in units of ``|d|``; NaN for rays parallel to the
    plane or pointing away from it (``s < 0``).
    """
    den = d @ normal
    with np.errstate(invalid="ignore", divide="ignore"):
        s = ((point - o) @ normal) / den
    return np.where(s >= 0.0, s, np.nan)


def _local_basis(axis: np.ndarray, along: int) -> np.ndarray:
    """Rows of a right-handed orthonormal basis whose row ``along`` is the unit ``axis``.

    Row ``(along + 1) % 3`` is the world axis of that index made orthogonal to
    ``axis`` (the next one if nearly parallel), row ``(along + 2) % 3`` their cross
    product. A world-aligned ``axis`` gives the identity, so default geometries are
    traced in world coordinates without rounding.
    """
    eye = np.eye(3)
    ref = eye[(along + 1) % 3]
    if abs(ref @ axis) > 0.9:
        ref = eye[(along + 2) % 3]
    b1 = ref - (ref @ axis) * axis
    b1 /= np.linalg.norm(b1)
    basis = np.empty((3, 3))
    basis[along] = axis
    basis[(along + 1) % 3] = b1
    basis[(along + 2) % 3] = np.cross(axis, b1)
    return basis


def _cylinder_step(ox, oy, oz, dx, dy, dz, r, eta, *, from_outside: bool):
    """One cylindrical interface of :func:`_cell_kernel`, radius ``r`` about ``e_y``.

    Rays ``o + s d`` (components, as the kernel's) meet the cylinder moving inwards;
    ``from_outside`` also requires them to start outside it (the outer surface, rays
    from the camera; the inner one is reached from the outer hit points). ``eta`` is
    the ratio of refractive indices before / after the interface (``eta1``, ``eta2``).
    Returns the hit point ``(px, py, pz)``, the refracted direction ``(tx, ty, tz)``, and
    boolean arrays ``miss`` (no hit in front) and ``tir`` (total internal reflection).
    """
    a = dx * dx + dz * dz
    b = ox * dx + oz * dz
    c = ox * ox + oz * oz - r * r
    disc = b * b - a * c
    hit = (disc >= 0.0) & (b < 0.0)
    if from_outside:
        hit = hit & (c >= 0.0)
    s = c / (np.sqrt(disc) - b)
    px = ox + s * dx
    py = oy + s * dy
    pz = oz + s * dz
    nx = px / r
    nz = pz / r
    cos_i = -(nx * dx + nz * dz)
    k = 1.0 - eta * eta * (1.0 - cos_i * cos_i)
    coef = eta * cos_i - np.sqrt(k)
    return px, py, pz, eta * dx + coef * nx, eta * dy, eta * dz + coef * nz, ~hit, k < 0.0


def _cell_kernel(ox, oy, oz, dx, dy, dz, r_out, r_in, eta1, eta2):
    """Trace unit rays through a cylindrical wall, in the cell's local frame.

    The local frame has the axis along ``y`` through the origin. Inputs are
    components (1-D arrays, or scalars for a common origin); returns the components
    ``(px, py, pz)`` of the exit point on the inner surface, ``(tx, ty, tz)`` of the
    unit direction in the water and an int8 status array. Failed rays carry NaN.

    Notes
    -----
    The kernel of :meth:`RefractiveCell.trace`: :func:`_intersect_cylinder` and
    :func:`_refract` written out for the axis ``e_y``, where the outward normal at a
    point ``p`` on a cylinder of radius ``r`` is ``(p_x, 0, p_z) / r``, and the
    axial component is scaled by ``eta`` only (``n d_y`` is conserved).
    """
    # outer surface, air -> wall; inner surface, wall -> water
    p1x, p1y, p1z, ex, ey, ez, miss, tir = _cylinder_step(
        ox, oy, oz, dx, dy, dz, r_out, eta1, from_outside=True
    )
    px, py, pz, tx, ty, tz, miss_in, tir2 = _cylinder_step(
        p1x, p1y, p1z, ex, ey, ez, r_in, eta2, from_outside=False
    )
    status = np.zeros(np.shape(px), dtype=np.int8)
    status[tir2] = _TIR
    status[miss_in] = _MISSED
    status[tir] = _TIR
    status[miss] = _MISSED
    return px, py, pz, tx, ty, tz, status


def _window_kernel(ox, oy, oz, dx, dy, dz, thickness, eta1, eta2):
    """Trace unit rays through a planar slab, in the window's local frame.

    The local frame has the air-side surface at ``z = 0`` with the normal ``+z``
    toward the air and the water-side surface at ``z = -thickness``; components in,
    components and int8 status out, as :func:`_cell_kernel`.

    Notes
    -----
    :func:`_intersect_plane` and :func:`_refract` written out for the normal ``e_z``:
    the tangential components scale by ``eta`` (``n sin(theta)`` conserved).
    """
    away = (oz < 0.0) | (dz >= 0.0)
    s = -oz / dz
    p1x = ox + s * dx
    p1y = oy + s * dy
    k = 1.0 - eta1 * eta1 * (1.0 - dz * dz)
    tir = k < 0.0
    ex = eta1 * dx
    ey = eta1 * dy
    ez = -np.sqrt(k)  # eta dz + (eta cos_i - sqrt(k)) with cos_i = -dz
    s = -thickness / ez
    px = p1x + s * ex
    py = p1y + s * ey
    pz = np.full(np.shape(px), -thickness)
    k = 1.0 - eta2 * eta2 * (1.0 - ez * ez)
    tir2 = k < 0.0
    tx = eta2 * ex
    ty = eta2 * ey
    tz = -np.sqrt(k)
    status = np.zeros(np.shape(px), dtype=np.int8)
    status[tir2] = _TIR
    status[tir] = _TIR
    status[np.broadcast_to(away, status.shape)] = _MISSED
    return px, py, pz, tx, ty, tz, status


@dataclass(frozen=True)
class _Medium:
    """A traced geometry in its local frame: ``x_local = basis @ (x - origin)``."""

    kernel: Callable[..., tuple]
    params: tuple
    basis: np.ndarray
    origin: np.ndarray


def _trace_world(medium: _Medium, o: np.ndarray, d: np.ndarray):
    """Trace world rays ``(n, 3), (n, 3)`` (``d`` unit) -> points, directions, status."""
    B = medium.basis
    identity = np.array_equal(B, np.eye(3))
    w = o - medium.origin
    if identity:
        comps = (w[:, 0], w[:, 1], w[:, 2], d[:, 0], d[:, 1], d[:, 2])
    else:
        # explicit products, not BLAS matrix-vector calls (slow when threads contend)
        comps = tuple(
            v[:, 0] * B[i, 0] + v[:, 1] * B[i, 1] + v[:, 2] * B[i, 2]
            for v in (w, d)
            for i in range(3)
        )
    with np.errstate(invalid="ignore", divide="ignore"):
        px, py, pz, tx, ty, tz, st = medium.kernel(*comps, *medium.params)
    p = np.stack(np.broadcast_arrays(px, py, pz), axis=-1)
    t = np.stack(np.broadcast_arrays(tx, ty, tz), axis=-1)
    bad = st != _OK
    if bad.any():
        p[bad] = np.nan
        t[bad] = np.nan
    if not identity:
        p = p @ B
        t = t @ B
    return p + medium.origin, t, st


def _chunked_trace(
    medium: _Medium, origins, directions
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate, broadcast, normalise and trace in cache-sized blocks."""
    o = as_points("origins", origins, 3, allow_nan=True)
    d = as_points("directions", directions, 3, allow_nan=True)
    try:
        o, d = np.broadcast_arrays(o, d)
    except ValueError as exc:
        raise ValueError(
            f"origins {o.shape} and directions {d.shape} do not broadcast to one shape"
        ) from exc
    shape = o.shape[:-1]
    o = o.reshape(-1, 3)
    d = d.reshape(-1, 3)
    n = o.shape[0]
    p_out = np.empty((n, 3))
    d_out = np.empty((n, 3))
    st_out = np.empty(n, dtype=np.int8)
    for i in range(0, n, _CHUNK):
        sl = slice(i, min(i + _CHUNK, n))
        oc = o[sl]
        dc = _normalize(d[sl])
        invalid = ~(np.isfinite(oc).all(axis=-1) & np.isfinite(dc).all(axis=-1))
        p, t, st = _trace_world(medium, oc, dc)
        if invalid.any():
            st[invalid] = _INVALID
            p[invalid] = np.nan
            t[invalid] = np.nan
        p_out[sl] = p
        d_out[sl] = t
        st_out[sl] = st
    return p_out.reshape(*shape, 3), d_out.reshape(*shape, 3), st_out.reshape(shape)


def _camera_frame(camera) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """``(R, t, centre, fx, fy)`` of a pinhole camera as float arrays."""
    _check_camera(camera)
    R = np.asarray(camera.R, dtype=np.float64)
    t = np.asarray(camera.t, dtype=np.float64)
    return R, t, -R.T @ t, float(camera.fx), float(camera.fy)


def _newton_block(medium, M, c, ab, X, m, e1, e2, *, h, fx, fy, tol, max_iter):
    """Newton iterations on one block of points, in the medium's local frame.

    ``ab`` (k, 2) start values, overwritten with the solution where converged;
    ``X, m, e1, e2``: tuples of three (k,) component arrays (point, line of sight,
    residual basis). Returns a (k,) bool array of converged points.

    Points stay in the working set after they converge (one more Newton step does no
    harm) until a third of the set is finished; then the set is compacted, so that the
    bookkeeping costs little beside the traces.
    """
    kernel, params = medium.kernel, medium.params
    cx, cy, cz = c
    m00, m01, m02 = M[0]
    m10, m11, m12 = M[1]
    m20, m21, m22 = M[2]

    def residual(a, b, X_, m_, e1_, e2_):
        dx = m00 * a + m01 * b + m02
        dy = m10 * a + m11 * b + m12
        dz = m20 * a + m21 * b + m22
        inv = 1.0 / np.sqrt(dx * dx + dy * dy + dz * dz)
        px, py, pz, tx, ty, tz, _ = kernel(cx, cy, cz, dx * inv, dy * inv, dz * inv, *params)
        wx = X_[0] - px
        wy = X_[1] - py
        wz = X_[2] - pz
        s = (wx * m_[0] + wy * m_[1] + wz * m_[2]) / (tx * m_[0] + ty * m_[1] + tz * m_[2])
        qx = s * tx - wx
        qy = s * ty - wy
        qz = s * tz - wz
        return (qx * e1_[0] + qy * e1_[1] + qz * e1_[2], qx * e2_[0] + qy * e2_[1] + qz * e2_[2])

    k_all = ab.shape[0]
    converged = np.zeros(k_all, dtype=bool)
    idx = np.arange(k_all)  # working set -> block index
    geo = (X, m, e1, e2)
    a = ab[:, 0].copy()
    b = ab[:, 1].copy()
    sa = np.zeros(k_all)
    sb = np.zeros(k_all)
    j00 = np.full(k_all, np.nan)
    j01, j10, j11 = j00.copy(), j00.copy(), j00.copy()
    done = np.zeros(k_all, dtype=bool)
    for it in range(max_iter):
        r1, r2 = residual(a, b, *geo)
        if it < 2 or it % 4 == 0:
            # forward-difference Jacobian (columns d r / d a, d r / d b), inverted
            ra1, ra2 = residual(a + h, b, *geo)
            rb1, rb2 = residual(a, b + h, *geo)
            ja1, ja2 = (ra1 - r1) / h, (ra2 - r2) / h
            jb1, jb2 = (rb1 - r1) / h, (rb2 - r2) / h
            det = ja1 * jb2 - jb1 * ja2
            fine = np.isfinite(det) & (det != 0.0)  # else keep the last Jacobian
            j00 = np.where(fine, jb2 / det, j00)
            j01 = np.where(fine, -jb1 / det, j01)
            j10 = np.where(fine, -ja2 / det, j10)
            j11 = np.where(fine, ja1 / det, j11)
        failed = ~(np.isfinite(r1) & np.isfinite(r2))
        da = -(j00 * r1 + j01 * r2)
        db = -(j10 * r1 + j11 * r2)
        if failed.any():
            # the trace failed at this iterate: back off half the last step
            da = np.where(failed, -0.5 * sa, da)
            db = np.where(failed, -0.5 * sb, db)
        a += da
        b += db
        sa = np.where(failed, 0.5 * sa, da)
        sb = np.where(failed, 0.5 * sb, db)
        step_px = np.hypot(fx * sa, fy * sb)
        newly = ~done & ~failed & (step_px < tol)
        if newly.any():
            hit = idx[newly]
            converged[hit] = True
            ab[hit, 0] = a[newly]
            ab[hit, 1] = b[newly]
        # lost: no usable Jacobian, or backed off to nothing from a failed trace
        lost = ~np.isfinite(step_px) | (failed & (step_px < tol))
        done |= newly | lost
        n_done = np.count_nonzero(done)
        if n_done == done.size:
            break
        if n_done * 3 > done.size:
            keep = ~done
            idx = idx[keep]
            a, b, sa, sb = a[keep], b[keep], sa[keep], sb[keep]
            j00, j01, j10, j11 = j00[keep], j01[keep], j10[keep], j11[keep]
            geo = tuple(tuple(comp[keep] for comp in vec) for vec in geo)
            done = done[keep]
    return converged


def _solve_project(
    medium: _Medium,
    camera,
    xyz: np.ndarray,
    status: np.ndarray,
    *,
    tol: float,
    max_iter: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Newton solve for the pixel whose traced ray passes through each point.

    Parameters
    ----------
    medium : _Medium
        The traced geometry (kernel, parameters and local frame).
    camera : PinholeCamera
        Uses ``R``, ``t``, ``fx``, ``fy`` and ``project``.
    xyz : (N, 3) array
        Points in the water (finite where ``status == ok``).
    status : (N,) int8 array
        Entry status (points already flagged are skipped); updated in place.
    tol : float
        Convergence tolerance on the pixel step.
    max_iter : int
        Iteration limit.

    Returns
    -------
    uv : (N, 2) array
        Pixels, NaN where the status is not ok.
    status : (N,) int8 array

    Notes
    -----
    The unknowns are the normalised image coordinates ``(a, b)`` of the ray in the
    camera frame (undistorted), so the camera ray is ``R^T [a, b, 1]`` and distortion
    enters only through the final ``camera.project``. The residual is the miss of the
    traced water ray in the plane through ``X`` normal to the line of sight
    ``m = (X - C) / |X - C|``, in a basis ``(e1, e2)`` of that plane. The 2x2 Jacobian
    is a forward difference (step 1e-3 px) at the first two iterations (and every
    fourth after); the others reuse the last Jacobian (chord steps, one trace each),
    which converge at a rate of the relative change of the Jacobian between iterates.
    The pixel step is ``|(fx da, fy db)|``; a point converges when it is below ``tol``.
    Blocks of points are solved in turn to keep the temporaries in cache.
    """
    R, t, centre, fx, fy = _camera_frame(camera)
    B, origin = medium.basis, medium.origin
    M = B @ R.T  # camera frame -> local frame
    c = B @ (centre - origin)
    n_pts = xyz.shape[0]
    uv = np.full((n_pts, 2), np.nan)
    todo = np.flatnonzero(status == _OK)
    X = xyz[todo]
    h = 1e-3 / max(fx, fy)
    ab = np.empty((todo.size, 2))
    converged = np.zeros(todo.size, dtype=bool)
    behind = np.zeros(todo.size, dtype=bool)
    block = _CHUNK // 2
    with np.errstate(invalid="ignore", divide="ignore"):
        for lo in range(0, todo.size, block):
            # per block, so that every temporary stays in cache
            sl = slice(lo, lo + block)
            x0, x1, x2 = (np.ascontiguousarray(X[sl, i]) for i in range(3))
            zc = R[2, 0] * x0 + R[2, 1] * x1 + R[2, 2] * x2 + t[2]
            behind[sl] = zc <= 0.0
            ab_b = ab[sl]
            ab_b[:, 0] = (R[0, 0] * x0 + R[0, 1] * x1 + R[0, 2] * x2 + t[0]) / zc
            ab_b[:, 1] = (R[1, 0] * x0 + R[1, 1] * x1 + R[1, 2] * x2 + t[1]) / zc
            w0, w1, w2 = x0 - origin[0], x1 - origin[1], x2 - origin[2]
            XL = tuple(B[i, 0] * w0 + B[i, 1] * w1 + B[i, 2] * w2 for i in range(3))
            m = [XL[i] - c[i] for i in range(3)]
            inv = 1.0 / np.sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2])
            m = tuple(mi * inv for mi in m)
            proj = M[0, 0] * m[0] + M[1, 0] * m[1] + M[2, 0] * m[2]
            e1 = [M[i, 0] - proj * m[i] for i in range(3)]
            inv = 1.0 / np.sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2])
            e1 = tuple(ei * inv for ei in e1)
            e2 = (
                m[1] * e1[2] - m[2] * e1[1],
                m[2] * e1[0] - m[0] * e1[2],
                m[0] * e1[1] - m[1] * e1[0],
            )
            converged[sl] = _newton_block(
                medium, M, c, ab_b, XL, m, e1, e2, h=h, fx=fx, fy=fy, tol=tol, max_iter=max_iter
            )
    converged &= ~behind
    status[todo[behind]] = _MISSED
    status[todo[~converged & ~behind]] = _NOT_CONVERGED
    idx = np.flatnonzero(converged)
    if idx.size:
        pts = centre + ab[idx] @ R[:2] + R[2]  # R^T [a, b, 1]: Eq. (5) with R^T
        uv[todo[idx]] = camera.project(pts)
    return uv, status


def _check_index(name: str, value) -> float:
    value = float(value)
    if not math.isfinite(value) or value < 1.0:
        raise ValueError(f"{name} must be a finite refractive index >= 1; got {value!r}")
    return value


def _check_vector(name: str, value, *, unit: bool) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.isfinite(arr).all():
        raise ValueError(f"{name} must be 3 finite numbers; got {value!r}")
    if unit:
        norm = float(np.linalg.norm(arr))
        if norm == 0.0:
            raise ValueError(f"{name} must be a non-zero vector; got {value!r}")
        arr = arr / norm
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _check_project_args(tol: float, max_iter: int) -> None:
    if not (tol > 0 and math.isfinite(tol)):
        raise ValueError(f"tol must be a positive number of pixels; got {tol!r}")
    if int(max_iter) != max_iter or max_iter < 1:
        raise ValueError(f"max_iter must be a positive integer; got {max_iter!r}")


def _check_camera(camera) -> None:
    if not all(hasattr(camera, a) for a in ("R", "t", "fx", "fy", "rays", "project")):
        raise TypeError(
            f"camera must be a PinholeCamera (stereotriax.camera); got {type(camera).__name__}"
        )


def _camera_rays(camera, uv) -> tuple[np.ndarray, np.ndarray]:
    _check_camera(camera)
    uv = as_points("uv", uv, 2, allow_nan=True)
    return camera.rays(uv)


# --- what the cell and the window share (bound in both class bodies, so documented there)


def _trace_pixels(self, camera, uv) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Trace the rays of pixels into the water, ``(..., 2) -> (..., 3) x 2, (...,)``.

    ``camera.rays(uv)`` (distortion removed, Eq. (5) with ``R^T``) followed by
    :meth:`trace`; same returns.
    """
    return self.trace(*_camera_rays(camera, uv))


def _project(
    self, camera, xyz, *, tol: float = 1e-6, max_iter: int = 20
) -> tuple[np.ndarray, np.ndarray]:
    """Pixels of points in the water, seen through the wall or the window.

    The inverse of :meth:`trace_pixels`: the ray traced back from each returned pixel
    passes through its point.

    Parameters
    ----------
    camera : PinholeCamera
        A camera on the air side (outside a cell's outer cylinder).
    xyz : (..., 3) array_like
        Points in the water (inside a cell's inner cylinder, beyond a window's glass),
        mm. NaN allowed.
    tol : float, optional
        Convergence tolerance on the pixel step (default 1e-6 px).
    max_iter : int, optional
        Iteration limit (typically 3-5 are used).

    Returns
    -------
    uv : (..., 2) ndarray
        Pixels ``(u, v)``; NaN where the status is not ok.
    status : (...,) int8 ndarray
        ``STATUS["ray"]``: ``ok``; ``missed_cell`` for points not in the water or
        behind the camera; ``not_converged`` (also for points that no ray from the
        camera reaches: near a cell's side walls, beyond the view the cell's lens
        effect leaves); ``invalid_input`` for NaN.

    Raises
    ------
    GeometryError
        If the camera centre is not on the air side (inside a cell's outer cylinder,
        on the water side of a window).

    Notes
    -----
    Forward projection has no closed form; Newton's method on the two normalised
    image coordinates from the pinhole guess (:doc:`/algorithms`, "Refraction"), see
    ``_solve_project``.
    """
    _, _, centre, _, _ = _camera_frame(camera)
    self._check_camera_side(centre)
    return _project_points(
        self._medium, camera, xyz, self._not_in_water, tol=tol, max_iter=max_iter
    )


def _from_dict(cls, d: dict[str, Any]):
    """Rebuild from :meth:`to_dict` output (unknown keys raise ``TypeError``)."""
    return cls(**d)


def _to_dict(self) -> dict[str, Any]:
    """JSON-safe dictionary of the fields (inverse: :meth:`from_dict`)."""
    out = {}
    for f in dataclasses.fields(self):
        v = getattr(self, f.name)
        out[f.name] = list(v) if isinstance(v, tuple | list | np.ndarray) else v
    return out


# --- public classes ----------------------------------------------------------------


def _project_points(medium, camera, xyz, outside, *, tol, max_iter):
    """Forward projection shared by the cell and the window: checks, flags, Newton.

    ``outside(X) -> bool`` marks points not in the water (flagged ``missed_cell``).
    """
    _check_project_args(tol, max_iter)
    X = as_points("xyz", xyz, 3, allow_nan=True)
    shape = X.shape[:-1]
    X = X.reshape(-1, 3)
    status = np.zeros(X.shape[0], dtype=np.int8)
    finite = np.isfinite(X).all(axis=-1)
    status[~finite] = _INVALID
    with np.errstate(invalid="ignore"):
        status[finite & outside(X)] = _MISSED
    uv, status = _solve_project(medium, camera, X, status, tol=tol, max_iter=max_iter)
    return uv.reshape(*shape, 2), status.reshape(shape)


@dataclass(frozen=True, kw_only=True)
class RefractiveCell:
    """A cylindrical cell wall between air and water (two coaxial cylinders).

    Parameters
    ----------
    outer_radius, inner_radius : float
        Radii of the wall's outer and inner surfaces in mm (defaults: the paper's
        cell, 266 mm outer diameter and an 18 mm wall).
    n_air, n_wall, n_water : float
        Absolute refractive indices (defaults 1.00, 1.49 for acrylic, 1.33).
    axis_point : (3,) array_like
        A point on the cell axis, mm (default the world origin).
    axis_direction : (3,) array_like
        Direction of the axis; normalised on construction (default world ``y``).
        The axis is a free line: neither vertical nor centred is assumed.

    Notes
    -----
    Change a field with :func:`dataclasses.replace` (e.g. a wall expanded under
    cell pressure); the new cell is validated again. Vectors are stored as tuples of
    floats, so cells compare and hash by value.

    The paper's section "Stereo-matching and 3D reconstruction" traces the ray
    ``i0`` of Eq. (5) through the two interfaces (``i1``, ``i2``) with Snell's law;
    the water ray ``(X_w2, i2)`` then enters Eq. (6). See :doc:`/algorithms`,
    "Refraction".

    Examples
    --------
    >>> cell = RefractiveCell()
    >>> p, d, status = cell.trace([0.0, 0.0, 300.0], [0.1, 0.0, -1.0])
    >>> bool(status == 0), round(float(np.hypot(p[0], p[2])), 9)
    (True, 115.0)
    """

    outer_radius: float = 133.0
    inner_radius: float = 115.0
    n_air: float = 1.00
    n_wall: float = 1.49
    n_water: float = 1.33
    axis_point: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis_direction: tuple[float, float, float] = (0.0, 1.0, 0.0)

    trace_pixels = _trace_pixels
    project = _project
    from_dict = classmethod(_from_dict)
    to_dict = _to_dict

    def __post_init__(self) -> None:
        for name in ("outer_radius", "inner_radius"):
            value = float(getattr(self, name))
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f"{name} must be a positive finite length in mm; got {value!r}")
            object.__setattr__(self, name, value)
        if not self.inner_radius < self.outer_radius:
            raise ValueError(
                f"inner_radius ({self.inner_radius}) must be smaller than outer_radius "
                f"({self.outer_radius}); swap them or check the wall thickness"
            )
        for name in ("n_air", "n_wall", "n_water"):
            object.__setattr__(self, name, _check_index(name, getattr(self, name)))
        object.__setattr__(
            self, "axis_point", _check_vector("axis_point", self.axis_point, unit=False)
        )
        object.__setattr__(
            self,
            "axis_direction",
            _check_vector("axis_direction", self.axis_direction, unit=True),
        )

    # derived values
    @property
    def wall_thickness(self) -> float:
        """Wall thickness ``outer_radius - inner_radius`` in mm."""
        return self.outer_radius - self.inner_radius

    def radial_distance(self, xyz) -> np.ndarray:
        """Distance of points from the cell axis, ``(..., 3) -> (...,)`` in mm."""
        xyz = as_points("xyz", xyz, 3, allow_nan=True)
        a = np.asarray(self.axis_direction)
        w = xyz - np.asarray(self.axis_point)
        wp = w - (w @ a)[..., None] * a
        return np.sqrt(_dot(wp, wp))

    @property
    def _medium(self) -> _Medium:
        return _Medium(
            kernel=_cell_kernel,
            params=(
                self.outer_radius,
                self.inner_radius,
                self.n_air / self.n_wall,
                self.n_wall / self.n_water,
            ),
            basis=_local_basis(np.asarray(self.axis_direction), 1),
            origin=np.asarray(self.axis_point),
        )

    def trace(self, origins, directions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Trace rays from the air outside the cell into the water.

        Parameters
        ----------
        origins : (..., 3) array_like
            Ray origins in air outside the outer cylinder (e.g. camera centres), mm.
        directions : (..., 3) array_like
            Ray directions (need not be unit; they are normalised). Broadcasts
            against ``origins``.

        Returns
        -------
        points : (..., 3) ndarray
            Where each ray leaves the wall: its point on the inner surface, mm.
        directions : (..., 3) ndarray
            Unit directions of the rays in the water.
        status : (...,) int8 ndarray
            ``vocabulary.STATUS["ray"]``: ``ok``; ``missed_cell`` for rays that miss
            the outer cylinder, cross the wall only (miss the inner cylinder) or
            start inside the cell; ``total_internal_reflection``; ``invalid_input``
            for NaN or zero inputs. Points and directions are NaN where not ok.

        Notes
        -----
        Vector Snell's law at the outer (air -> wall) and the inner (wall -> water)
        surface, both with the outward radial normal (:doc:`/algorithms`). The paper's
        Eq. (5) omits the rotation of the pixel ray into the world frame (a
        misprint): the direction is ``R^T K^-1 [u v 1]^T``, which
        ``PinholeCamera.rays`` returns.
        """
        return _chunked_trace(self._medium, origins, directions)

    def _check_camera_side(self, centre: np.ndarray) -> None:
        if float(self.radial_distance(centre)) <= self.outer_radius:
            raise GeometryError(
                f"the camera centre {centre.round(3).tolist()} is inside the cell's outer "
                f"cylinder (radius {self.outer_radius} mm); move the camera or fix the cell axis"
            )

    def _not_in_water(self, xyz: np.ndarray) -> np.ndarray:
        return self.radial_distance(xyz) >= self.inner_radius


@dataclass(frozen=True, kw_only=True)
class FlatWindow:
    """A planar window between air and water: air | glass (thickness) | water.

    Parameters
    ----------
    point : (3,) array_like
        A point on the air-side surface of the glass, mm.
    normal : (3,) array_like
        Normal of the window pointing toward the air (the camera side); normalised
        on construction.
    thickness : float
        Glass thickness in mm (0 allowed: a single air/water interface).
    n_air, n_glass, n_water : float
        Absolute refractive indices (defaults 1.00, 1.49, 1.33).

    Notes
    -----
    The multimedia model of Maas (1995) as in OpenPTV: rays refract at two parallel
    planes (vector Snell's law, :doc:`/algorithms`). ``trace`` returns the rays in the
    water starting on the water-side surface ``point - thickness * normal``.

    Examples
    --------
    >>> win = FlatWindow(point=(0, 0, 0), normal=(0, 0, 1), thickness=10.0)
    >>> p, d, status = win.trace([0.0, 0.0, 100.0], [0.0, 0.0, -1.0])
    >>> p.tolist(), d.tolist(), int(status)
    ([0.0, 0.0, -10.0], [0.0, 0.0, -1.0], 0)
    """

    point: tuple[float, float, float] = (0.0, 0.0, 0.0)
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    thickness: float = 0.0
    n_air: float = 1.00
    n_glass: float = 1.49
    n_water: float = 1.33

    trace_pixels = _trace_pixels
    project = _project
    from_dict = classmethod(_from_dict)
    to_dict = _to_dict

    def __post_init__(self) -> None:
        object.__setattr__(self, "point", _check_vector("point", self.point, unit=False))
        object.__setattr__(self, "normal", _check_vector("normal", self.normal, unit=True))
        thickness = float(self.thickness)
        if not math.isfinite(thickness) or thickness < 0.0:
            raise ValueError(f"thickness must be a finite length >= 0 in mm; got {thickness!r}")
        object.__setattr__(self, "thickness", thickness)
        for name in ("n_air", "n_glass", "n_water"):
            object.__setattr__(self, name, _check_index(name, getattr(self, name)))

    @property
    def _medium(self) -> _Medium:
        return _Medium(
            kernel=_window_kernel,
            params=(self.thickness, self.n_air / self.n_glass, self.n_glass / self.n_water),
            basis=_local_basis(np.asarray(self.normal), 2),
            origin=np.asarray(self.point),
        )

    def depth(self, xyz) -> np.ndarray:
        """Signed distance of points below the air-side surface, ``(..., 3) -> (...,)`` mm.

        Positive on the water side.
        """
        xyz = as_points("xyz", xyz, 3, allow_nan=True)
        return (np.asarray(self.point) - xyz) @ np.asarray(self.normal)

    def trace(self, origins, directions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Trace rays from the air side through the window into the water.

        Parameters
        ----------
        origins : (..., 3) array_like
            Ray origins on the air side, mm.
        directions : (..., 3) array_like
            Ray directions (normalised here); broadcast against ``origins``.

        Returns
        -------
        points : (..., 3) ndarray
            Points on the water-side surface, mm.
        directions : (..., 3) ndarray
            Unit directions in the water.
        status : (...,) int8 ndarray
            ``STATUS["ray"]``: ``missed_cell`` for rays starting on the water side,
            parallel to the window or pointing away from it;
            ``total_internal_reflection``; ``invalid_input``. NaN where not ok.
        """
        return _chunked_trace(self._medium, origins, directions)

    def _check_camera_side(self, centre: np.ndarray) -> None:
        if float(self.depth(centre)) >= 0.0:
            raise GeometryError(
                f"the camera centre {centre.round(3).tolist()} is not on the air side of "
                "the window; flip `normal` so that it points toward the camera"
            )

    def _not_in_water(self, xyz: np.ndarray) -> np.ndarray:
        return self.depth(xyz) <= self.thickness
